//! `wmwatch calibrate` and `wmwatch eval`: conformal thresholds and the paper's Table I.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use wmwatch_conformal::thresholds::{Threshold, ThresholdsFile};
use wmwatch_conformal::{
    self as conformal, FilterSpec, FilterStart, JackknifeConfig, MeanStd, SplitMix64, TriangularFilter,
};
use wmwatch_dataset::{Label, Split};
use wmwatch_plot::{Axes, Bar, BarGroup, Marker, PALETTE, Series, bar_chart, histograms, line_chart};

use crate::train::{EpisodeScores, ScoreFile, model_hash};

/// Flags shared by `calibrate` and `eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct Inputs {
    /// Data set folder.
    pub dataset: PathBuf,
    /// Model folder.
    #[arg(long)]
    pub model: PathBuf,
    /// Latent cache of the data set.
    #[arg(long)]
    pub cache: PathBuf,
    /// Miscoverage level alpha (the paper: 0.15 on its bimanual data).
    #[arg(long, default_value_t = 0.15)]
    pub alpha: f64,
    /// Triangular filter window (the paper: 50).
    #[arg(long, default_value_t = conformal::DEFAULT_WINDOW)]
    pub window: usize,
    /// How the filter starts an episode: `zero-padded` (a plain causal convolution, the
    /// paper's) or `renormalised` (the first filtered value is the first score).
    #[arg(long, value_enum, default_value_t = StartArg::ZeroPadded)]
    pub filter_start: StartArg,
}

/// `--filter-start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StartArg {
    /// Steps before the episode's first count as 0.
    ZeroPadded,
    /// The weights of the samples that exist are renormalised.
    Renormalised,
}

impl Inputs {
    /// The filter the flags ask for.
    pub fn filter(&self) -> FilterSpec {
        let start = match self.filter_start {
            StartArg::ZeroPadded => FilterStart::ZeroPadded,
            StartArg::Renormalised => FilterStart::Renormalised,
        };
        FilterSpec { window: self.window, start }
    }
}

/// The scores the default thresholds (and so the alerter) use: the first the model provides.
/// The phase-normalised WM uncertainty where the model has a step profile (it detects on the
/// Push-T data sets, docs/pusht/ablation.md), else the paper's WM uncertainty.
pub const DEFAULT_SCORES: [&str; 2] = ["wm_uncertainty_phase", "wm_uncertainty"];

/// Flags of `wmwatch calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub inputs: Inputs,
    /// Output thresholds file.
    #[arg(long, default_value = "thresholds.json")]
    pub out: PathBuf,
    /// Scores to calibrate (the alerter raises alarms on each), or `all` for every score the
    /// model provides. Default: `wm_uncertainty_phase` where the model provides it, else the
    /// paper's `wm_uncertainty`.
    #[arg(long, value_delimiter = ',')]
    pub scores: Vec<String>,
}

/// Flags of `wmwatch eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub inputs: Inputs,
    /// Jackknife permutations (the paper: 32).
    #[arg(long, default_value_t = 32)]
    pub folds: usize,
    /// Seed of the permutations and of the Random baseline.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Report folder (JSON, Markdown, PNGs).
    #[arg(long)]
    pub out: PathBuf,
}

/// A score series without its missing steps.
fn present(series: &[Option<f64>]) -> Vec<f64> {
    series.iter().flatten().copied().collect()
}

fn statistic(e: &EpisodeScores, score: &str, filter: FilterSpec) -> Option<f64> {
    e.scores.get(score).map(|s| conformal::trajectory_statistic(filter, &present(s)))
}

fn scores_for(i: &Inputs) -> anyhow::Result<ScoreFile> {
    crate::train::compute_scores(&i.dataset, &i.model, &i.cache, &[Split::Calibration, Split::Evaluation])
}

/// Runs `wmwatch calibrate`.
pub fn calibrate(a: CalibrateArgs) -> anyhow::Result<()> {
    let i = &a.inputs;
    anyhow::ensure!(i.alpha > 0.0 && i.alpha < 1.0, "--alpha {} must be in (0, 1)", i.alpha);
    // Only the calibration split is scored: the threshold sees nothing else.
    let file = crate::train::compute_scores(&i.dataset, &i.model, &i.cache, &[Split::Calibration])?;
    let cal: Vec<&EpisodeScores> =
        file.episodes.iter().filter(|e| e.split == Some(Split::Calibration) && e.label == Label::Nominal).collect();
    let provided: Vec<String> = cal.first().map(|e| e.scores.keys().cloned().collect()).unwrap_or_default();
    let names: Vec<String> = if a.scores.iter().any(|n| n == "all") {
        provided
    } else if a.scores.is_empty() {
        let first = DEFAULT_SCORES.iter().find(|n| provided.iter().any(|p| p == *n));
        vec![first.ok_or_else(|| anyhow::anyhow!("the model provides none of {DEFAULT_SCORES:?}"))?.to_string()]
    } else {
        for n in &a.scores {
            anyhow::ensure!(
                provided.contains(n),
                "--scores {n}: the model does not provide it (it has {})",
                provided.join(", ")
            );
        }
        a.scores.clone()
    };
    let mut thresholds = Vec::new();
    for name in names {
        let stats: Vec<f64> = cal.iter().filter_map(|e| statistic(e, &name, i.filter())).collect();
        let threshold =
            conformal::conformal_threshold(&stats, i.alpha).map_err(|e| anyhow::anyhow!("score {name}: {e}"))?;
        thresholds.push(Threshold {
            score: name,
            alpha: i.alpha,
            threshold,
            n: stats.len(),
            window: i.window,
            start: i.filter().start,
        });
    }
    let t = ThresholdsFile {
        format_version: 1,
        dataset: i.dataset.display().to_string(),
        model: i.model.display().to_string(),
        model_hash: model_hash(&i.model)?,
        thresholds,
    };
    std::fs::write(&a.out, serde_json::to_string_pretty(&t)? + "\n")?;
    for th in &t.thresholds {
        println!(
            "{:<22} alpha {:.3}  threshold {:.6}  (n = {} calibration trajectories)",
            th.score, th.alpha, th.threshold, th.n
        );
    }
    println!("-> {}", a.out.display());
    Ok(())
}

/// One method's row of Table I.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MethodReport {
    /// Score name.
    pub score: String,
    /// Nominal accuracy over folds.
    pub nominal: MeanStd,
    /// Failure accuracy over folds.
    pub failure: MeanStd,
    /// Count-weighted accuracy over folds.
    pub weighted: MeanStd,
    /// Threshold over folds.
    pub fold_threshold: MeanStd,
    /// Threshold fitted on the whole calibration split (used for delays and plots).
    pub calibration_threshold: f64,
    /// Per fault mode: fraction of the mode's episodes flagged, averaged over folds.
    pub detection_rate: BTreeMap<String, f64>,
    /// Per fault mode: AUROC of the trajectory statistic against all held-out nominals.
    pub auroc: BTreeMap<String, f64>,
    /// Per fault mode: median steps from onset to the first filtered score above the
    /// calibration threshold, over detected episodes (crossings before the onset count as 0).
    pub median_delay_steps: BTreeMap<String, Option<f64>>,
    /// The same in seconds.
    pub median_delay_seconds: BTreeMap<String, Option<f64>>,
}

/// The whole report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// The command that made it.
    pub command: String,
    /// Inputs.
    pub dataset: String,
    /// Model folder.
    pub model: String,
    /// Model hash.
    pub model_hash: String,
    /// alpha.
    pub alpha: f64,
    /// Jackknife folds.
    pub folds: usize,
    /// Filter window.
    pub window: usize,
    /// How the filter starts an episode.
    pub filter_start: FilterStart,
    /// Held-out nominal trajectories (calibration + evaluation splits).
    pub n_nominal: usize,
    /// Failure trajectories, per mode.
    pub n_failure: BTreeMap<String, usize>,
    /// One row per method.
    pub methods: Vec<MethodReport>,
    /// What is not in this report.
    pub notes: Vec<String>,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// Adds the Random baseline: a uniform [0, 1) score per step, seeded per episode.
fn add_random(file: &mut ScoreFile, seed: u64) {
    for (k, e) in file.episodes.iter_mut().enumerate() {
        let n = e.scores.values().map(Vec::len).max().unwrap_or(0);
        // Streams 2^32 draws apart: splitmix64 seeds that differ by a multiple of its increment
        // would give shifted copies of one sequence.
        let mut rng = SplitMix64::new(seed.wrapping_add((k as u64) << 32));
        e.scores.insert("random".into(), (0..n).map(|_| Some(rng.next_f64())).collect());
    }
}

/// Runs `wmwatch eval`.
pub fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let i = &a.inputs;
    anyhow::ensure!(i.alpha > 0.0 && i.alpha < 1.0, "--alpha {} must be in (0, 1)", i.alpha);
    std::fs::create_dir_all(&a.out)?;
    let mut file = scores_for(i)?;
    std::fs::write(a.out.join("scores.json"), serde_json::to_vec(&file)?)?;
    add_random(&mut file, a.seed);
    let nominal: Vec<&EpisodeScores> = file.episodes.iter().filter(|e| e.label == Label::Nominal).collect();
    let failures: Vec<&EpisodeScores> =
        file.episodes.iter().filter(|e| e.label == Label::Failure && e.split == Some(Split::Evaluation)).collect();
    let calibration: Vec<&EpisodeScores> =
        nominal.iter().copied().filter(|e| e.split == Some(Split::Calibration)).collect();
    anyhow::ensure!(!failures.is_empty(), "no failure episodes in the evaluation split");
    let mut modes: Vec<String> = failures.iter().map(|e| e.fault_mode.clone()).collect();
    modes.sort();
    modes.dedup();
    // Rows of the per-mode tables: each fault mode, and where a mode starts at more than one
    // onset, each `mode@onset` too.
    let at = |e: &EpisodeScores| format!("{}@{}", e.fault_mode, e.fault_onset_step.unwrap_or(0));
    let mut groups = modes.clone();
    for m in &modes {
        let mut onsets: Vec<String> = failures.iter().filter(|e| &e.fault_mode == m).map(|e| at(e)).collect();
        onsets.sort_by_key(|g| g.rsplit('@').next().and_then(|n| n.parse::<u64>().ok()));
        onsets.dedup();
        if onsets.len() > 1 {
            groups.extend(onsets);
        }
    }
    let in_group = |e: &EpisodeScores, g: &str| e.fault_mode == g || at(e) == g;
    // Every score the model provides, in the scorer's order, then Random.
    let names: Vec<&str> = crate::train::SCORE_NAMES
        .iter()
        .copied()
        .filter(|n| file.episodes.iter().all(|e| e.scores.contains_key(*n)))
        .chain(["random"])
        .collect();
    let mut methods = Vec::new();
    for name in names {
        let nom: Vec<f64> = nominal.iter().filter_map(|e| statistic(e, name, i.filter())).collect();
        let fail: Vec<f64> = failures.iter().filter_map(|e| statistic(e, name, i.filter())).collect();
        let jk = conformal::jackknife(&nom, &fail, JackknifeConfig { folds: a.folds, alpha: i.alpha, seed: a.seed })
            .map_err(|e| anyhow::anyhow!("score {name}: {e}"))?;
        let cal: Vec<f64> = calibration.iter().filter_map(|e| statistic(e, name, i.filter())).collect();
        let cal_threshold = conformal::conformal_threshold(&cal, i.alpha)
            .map_err(|e| anyhow::anyhow!("score {name}, calibration split: {e}"))?;
        let mut detection_rate = BTreeMap::new();
        let mut auroc = BTreeMap::new();
        let (mut delay_steps, mut delay_seconds) = (BTreeMap::new(), BTreeMap::new());
        for m in &groups {
            let idx: Vec<usize> = (0..failures.len()).filter(|&k| in_group(failures[k], m)).collect();
            detection_rate
                .insert(m.clone(), idx.iter().map(|&k| jk.failure_flag_rate[k]).sum::<f64>() / idx.len() as f64);
            auroc.insert(m.clone(), conformal::auroc(&nom, &idx.iter().map(|&k| fail[k]).collect::<Vec<_>>()));
            let mut steps = vec![];
            let mut secs = vec![];
            for &k in &idx {
                let e = failures[k];
                let series = present(&e.scores[name]);
                // Steps of `series` are episode steps shifted by the missing leading ones.
                let offset = e.scores[name].iter().take_while(|v| v.is_none()).count();
                if let Some(t) = conformal::first_crossing(i.filter(), &series, cal_threshold) {
                    let d = (t + offset).saturating_sub(e.fault_onset_step.unwrap_or(0) as usize) as f64;
                    steps.push(d);
                    secs.push(d / e.fps);
                }
            }
            delay_steps.insert(m.clone(), median(steps));
            delay_seconds.insert(m.clone(), median(secs));
        }
        methods.push(MethodReport {
            score: name.into(),
            nominal: jk.nominal,
            failure: jk.failure,
            weighted: jk.weighted,
            fold_threshold: jk.threshold,
            calibration_threshold: cal_threshold,
            detection_rate,
            auroc,
            median_delay_steps: delay_steps,
            median_delay_seconds: delay_seconds,
        });
        plot_histograms(&a.out, name, &nominal, &failures, &modes, i.filter(), cal_threshold)?;
    }
    let mut n_failure = BTreeMap::new();
    for m in &groups {
        n_failure.insert(m.clone(), failures.iter().filter(|e| in_group(e, m)).count());
    }
    let report = Report {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        dataset: i.dataset.display().to_string(),
        model: i.model.display().to_string(),
        model_hash: file.model_hash.clone(),
        alpha: i.alpha,
        folds: a.folds,
        window: i.window,
        filter_start: i.filter().start,
        n_nominal: nominal.len(),
        n_failure,
        methods,
        notes: vec![
            "Baselines logpZO, AE reconstruction, AE z-sim, SPARC and PCA K-means are not implemented; Random is."
                .into(),
            "The reconstruction loss's pixel perceptual term was omitted in training (no decoder); see the model card."
                .into(),
        ],
    };
    plot_accuracy(&a.out, &report)?;
    plot_episode(&a.out, &report, &failures, i.filter())?;
    std::fs::write(a.out.join("report.json"), serde_json::to_string_pretty(&report)? + "\n")?;
    let md = markdown(&report);
    std::fs::write(a.out.join("report.md"), &md)?;
    print!("{md}");
    Ok(())
}

fn pct(m: &MeanStd) -> String {
    format!("{:.1} ± {:.1}", 100.0 * m.mean, 100.0 * m.std)
}

/// The report as Markdown.
pub fn markdown(r: &Report) -> String {
    let mut s = format!("# wmwatch evaluation\n\n`{}`\n\n", r.command);
    s.push_str(&format!(
        "Data set `{}`, model `{}` (weights {}), alpha = {}, {} jackknife folds, filter window {} ({:?} start); {} held-out nominal trajectories, failures: {}.\n\n",
        r.dataset,
        r.model,
        r.model_hash,
        r.alpha,
        r.folds,
        r.window,
        r.filter_start,
        r.n_nominal,
        r.n_failure.iter().map(|(m, n)| format!("{m} {n}")).collect::<Vec<_>>().join(", ")
    ));
    s.push_str(&format!(
        "The default thresholds (`wmwatch calibrate` without `--scores`, so the alerter of a default set-up) use the first of {} that the model provides.\n\n",
        DEFAULT_SCORES.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ")
    ));
    s.push_str("## Classification accuracy (%), mean ± std over folds\n\n| method | nominal | failure | weighted total |\n|---|---:|---:|---:|\n");
    for m in &r.methods {
        s.push_str(&format!("| {} | {} | {} | {} |\n", m.score, pct(&m.nominal), pct(&m.failure), pct(&m.weighted)));
    }
    let modes: Vec<&String> = r.n_failure.keys().collect();
    s.push_str("\n## Per fault mode\n\n| method | mode | AUROC | detected (%) | median delay (steps / s) |\n|---|---|---:|---:|---:|\n");
    for m in &r.methods {
        for mode in &modes {
            let delay = match (m.median_delay_steps[*mode], m.median_delay_seconds[*mode]) {
                (Some(a), Some(b)) => format!("{a:.0} / {b:.1}"),
                _ => "-".into(),
            };
            s.push_str(&format!(
                "| {} | {mode} | {:.3} | {:.1} | {delay} |\n",
                m.score,
                m.auroc[*mode],
                100.0 * m.detection_rate[*mode]
            ));
        }
    }
    s.push_str("\n![accuracy](accuracy.png)\n\n");
    for m in &r.methods {
        s.push_str(&format!("![{0} histograms](hist-{0}.png)\n", m.score));
    }
    s.push_str("\n![one episode](episode.png)\n\n## Notes\n\n");
    for n in &r.notes {
        s.push_str(&format!("- {n}\n"));
    }
    s
}

fn plot_accuracy(dir: &Path, r: &Report) -> anyhow::Result<()> {
    let groups: Vec<BarGroup> = r
        .methods
        .iter()
        .map(|m| BarGroup {
            label: m.score.replace('_', " "),
            bars: [(&m.nominal, PALETTE[0]), (&m.failure, PALETTE[1]), (&m.weighted, PALETTE[2])]
                .iter()
                .map(|(v, c)| Bar { label: String::new(), value: v.mean, err: v.std, color: *c })
                .collect(),
        })
        .collect();
    let legend = vec![("nominal".into(), PALETTE[0]), ("failure".into(), PALETTE[1]), ("weighted".into(), PALETTE[2])];
    let title = format!("accuracy at alpha {} ({} folds)", r.alpha, r.folds);
    std::fs::write(
        dir.join("accuracy.png"),
        bar_chart(&Axes::new(&title, "method", "accuracy"), &groups, &legend, Some((0.0, 1.0))),
    )?;
    Ok(())
}

fn plot_histograms(
    dir: &Path,
    name: &str,
    nominal: &[&EpisodeScores],
    failures: &[&EpisodeScores],
    modes: &[String],
    window: FilterSpec,
    threshold: f64,
) -> anyhow::Result<()> {
    let mut groups = vec![(
        "nominal".to_string(),
        PALETTE[0],
        nominal.iter().filter_map(|e| statistic(e, name, window)).collect::<Vec<_>>(),
    )];
    for (k, m) in modes.iter().enumerate() {
        let vals = failures.iter().filter(|e| &e.fault_mode == m).filter_map(|e| statistic(e, name, window)).collect();
        groups.push((m.clone(), PALETTE[(k + 1) % PALETTE.len()], vals));
    }
    let marks = [Marker { at: threshold, label: "threshold".into(), color: [200, 0, 0] }];
    let axes = Axes::new(&format!("{name}: trajectory statistic"), "max of the filtered score", "fraction of episodes");
    std::fs::write(dir.join(format!("hist-{name}.png")), histograms(&axes, &groups, 30, &marks))?;
    Ok(())
}

fn plot_episode(dir: &Path, r: &Report, failures: &[&EpisodeScores], window: FilterSpec) -> anyhow::Result<()> {
    // The default thresholds' score (else the first).
    let default = DEFAULT_SCORES.iter().find_map(|n| r.methods.iter().find(|m| m.score == *n));
    let Some(m) = default.or(r.methods.first()) else { return Ok(()) };
    // The first failure with a mid-episode onset, else the first.
    let Some(e) = failures.iter().find(|e| e.fault_onset_step.unwrap_or(0) > 0).or(failures.first()) else {
        return Ok(());
    };
    let raw = &e.scores[&m.score];
    let offset = raw.iter().take_while(|v| v.is_none()).count();
    let series = present(raw);
    let filtered = TriangularFilter::apply(window, &series);
    let xs = |v: &[f64]| v.iter().enumerate().map(|(t, y)| ((t + offset) as f64, *y)).collect::<Vec<_>>();
    let mut vmarks = vec![];
    if let Some(onset) = e.fault_onset_step {
        vmarks.push(Marker { at: onset as f64, label: format!("{} onset", e.fault_mode), color: PALETTE[4] });
    }
    if let Some(t) = conformal::first_crossing(window, &series, m.calibration_threshold) {
        vmarks.push(Marker { at: (t + offset) as f64, label: "alarm".into(), color: [200, 0, 0] });
    }
    let lines = [
        Series { name: m.score.replace('_', " "), color: PALETTE[5], points: xs(&series) },
        Series { name: "filtered".into(), color: PALETTE[0], points: xs(&filtered) },
    ];
    let hmarks = [Marker { at: m.calibration_threshold, label: "threshold".into(), color: [200, 0, 0] }];
    let axes = Axes::new(&format!("episode {} ({})", e.id, e.fault_mode), "step", &m.score);
    std::fs::write(dir.join("episode.png"), line_chart(&axes, &lines, &vmarks, &hmarks))?;
    Ok(())
}
