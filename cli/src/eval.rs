//! `wmwatch calibrate` and `wmwatch eval`: conformal thresholds and the paper's Table I.

use std::path::PathBuf;

use anyhow::Context;
use wmwatch_baselines::{Method, NonConformity};
use wmwatch_conformal::detector::DetectorSpec;
use wmwatch_conformal::thresholds::ThresholdsFile;
use wmwatch_conformal::{self as conformal, FilterSpec, FilterStart};
use wmwatch_dataset::{Label, Split};
use wmwatch_eval::{EpisodeScores, EvalSet, EvalSettings, Report, SCORES_FILE, ScoreFile, plots};
use wmwatch_pipeline::baselines::{Loaded, add_scores, load_all};
use wmwatch_pipeline::{model_hash, score_dataset};

use crate::Bars;
use crate::train::NominalArgs;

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
    /// A baseline's method directory (`wmwatch baseline train`), repeatable: it scores every
    /// episode through its streaming path (from the same latent cache, or the data set's frames
    /// for ae-recon and ae-zsim), and its score (e.g. `logpzo`) is calibrated and evaluated like
    /// the world model's.
    #[arg(long = "baseline", value_name = "DIR")]
    pub baselines: Vec<PathBuf>,
    /// Where the deployment detector's reference nominal episodes come from (its
    /// standardisation): the train split of this data set (default: DATASET itself, whose
    /// train split then must hold the model's nominal data).
    #[arg(long, value_name = "DIR")]
    pub reference: Option<PathBuf>,
    /// The latent cache of --reference (default: --cache).
    #[arg(long, value_name = "DIR")]
    pub reference_cache: Option<PathBuf>,
}

impl Inputs {
    /// The detector's reference episodes: the train split's nominal episodes of --reference,
    /// scored with the model (and the baselines).
    fn reference_scores(&self, baselines: &[Loaded]) -> anyhow::Result<Vec<EpisodeScores>> {
        let dataset = self.reference.as_deref().unwrap_or(&self.dataset);
        let cache = self.reference_cache.as_deref().unwrap_or(&self.cache);
        let mut file = score_dataset(dataset, &self.model, cache, &[Split::Train], &Bars::default())?;
        add_scores(&mut file, baselines, dataset, cache, &Bars::default())?;
        Ok(file.episodes.into_iter().filter(|e| e.label == Label::Nominal).collect())
    }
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

/// Flags of `wmwatch calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    #[command(flatten)]
    pub inputs: Inputs,
    /// Output thresholds file.
    #[arg(long, default_value = "thresholds.json")]
    pub out: PathBuf,
    /// Scores to calibrate with the paper's rule (a threshold on the filtered score; the
    /// alerter raises alarms on each), or `all` for every score the model and the `--baseline`
    /// methods provide. Without it, only the deployment detector is calibrated.
    #[arg(long, value_delimiter = ',')]
    pub scores: Vec<String>,
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// Calibrate from the series of a `wmwatch score` output (its calibration split's nominal
    /// episodes) instead of scoring the data set again; its model must be --model. Repeatable:
    /// the calibration episodes of every file are pooled (e.g. a recording of nominal runs for
    /// calibration only, `wmwatch dataset split DIR --weights 0:0:1:0`, beside the data set's own).
    #[arg(long, value_name = "FILE", conflicts_with = "baselines")]
    pub scores_file: Vec<PathBuf>,
    /// With --scores-file: the detector's reference series (the train split's nominal episodes
    /// of this scores.json, e.g. `wmwatch score REF --splits train`).
    #[arg(long, value_name = "FILE", requires = "scores_file")]
    pub reference_scores: Option<PathBuf>,
    /// The deployment detector's thresholds with a training-conditional guarantee: with this
    /// probability over the draw of the calibration set, the fitted detector's own false-alarm
    /// rate is at most alpha (e.g. 0.9). Without it, the marginal guarantee of split conformal
    /// (the paper's): at most alpha on average over calibration draws, which one set of
    /// thresholds may miss. Needs more calibration episodes: at least
    /// ln(1 - confidence') / ln(1 - alpha / J) for J channels and confidence' = 1 - (1 -
    /// confidence) / J (2,972 for alpha 0.01, confidence 0.9 and the seven default channels).
    #[arg(long, value_name = "C")]
    pub confidence: Option<f64>,
}

/// Flags of the deployment detector, shared by `calibrate` and `eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct DetectorArgs {
    /// Calibrate the deployment detector (`wm_event`) too when --scores is given (it is the
    /// default without --scores): channels standardised in the robot's motion context, each
    /// with its own conformal threshold at alpha / channels. Its standardisation is fitted on
    /// the train split's nominal episodes, its thresholds on the calibration split's.
    #[arg(long)]
    pub detector: bool,
    /// The detector's channels: `SCORE:spike`, `SCORE:cusumDRIFT`, `stillness` (default:
    /// stillness, wm_surprise:spike, wm_surprise:cusum2, wm_disagreement:cusum2,
    /// latent_motion:spike, wm_surprise:cusum1, wm_disagreement:cusum1; channels whose score the
    /// model lacks are left out).
    #[arg(long, value_delimiter = ',', value_name = "CHANNEL,...")]
    pub channels: Vec<String>,
}

impl DetectorArgs {
    /// The detector to fit at `alpha`, its channels checked against the scores `provided`.
    pub fn spec(&self, alpha: f64, provided: &[String]) -> anyhow::Result<DetectorSpec> {
        wmwatch_eval::detector_spec(alpha, provided, &self.channels).context("--channels")
    }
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
    /// `all`: every row of the paper's Table I, i.e. the world model's scores, every baseline
    /// (sparc, pca-kmeans, logpzo, ae-recon, ae-zsim) and Random. Each baseline is loaded from
    /// `--baseline-dir`/<method>, and trained there first, with its default settings, where that
    /// folder holds none (ae-zsim then shares ae-recon's autoencoder). A comma list of
    /// baselines (e.g. `logpzo,sparc`) does the same for those only.
    #[arg(long, value_delimiter = ',', value_name = "all|METHOD,...")]
    pub methods: Vec<String>,
    /// Where `--methods` finds and trains its method directories (default: `<out>/baselines`).
    #[arg(long, value_name = "DIR")]
    pub baseline_dir: Option<PathBuf>,
    /// Leave the deployment detector out (it needs the reference's train split scored).
    #[arg(long)]
    pub no_detector: bool,
    /// The deployment detector's channels (as `wmwatch calibrate --channels`).
    #[arg(long, value_delimiter = ',', value_name = "CHANNEL,...")]
    pub channels: Vec<String>,
    /// Evaluate the series of a `wmwatch score` output (its scores.json, with the calibration
    /// and evaluation splits, baselines included) instead of scoring the data set again: for
    /// several alphas or detectors over one scoring run.
    #[arg(long, value_name = "FILE")]
    pub scores_file: Option<PathBuf>,
    /// With --scores-file: the detector's reference series (a scores.json with the reference's
    /// train split, e.g. `wmwatch score REF --splits train`).
    #[arg(long, value_name = "FILE", requires = "scores_file")]
    pub reference_scores: Option<PathBuf>,
    /// Judge the data set with a thresholds file fitted elsewhere (e.g. the shipped
    /// `models/pusht-wm/thresholds.json`) instead of calibrating: no Table I, only the event
    /// table of each of its rules over every nominal episode outside a calibration split and
    /// every failure episode, whatever its split. For fresh sets: other seeds, start delays, paces.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["methods", "baselines"])]
    pub thresholds: Option<PathBuf>,
}

/// Runs `wmwatch calibrate`.
pub fn calibrate(a: CalibrateArgs) -> anyhow::Result<()> {
    let i = &a.inputs;
    anyhow::ensure!(i.alpha > 0.0 && i.alpha < 1.0, "--alpha {} must be in (0, 1)", i.alpha);
    let with_detector = a.detector.detector || a.scores.is_empty();
    // The calibration split sets the thresholds; the reference's train split (the world
    // model's own nominal data) the detector's standardisation. Nothing else is scored.
    let baselines = load_all(&i.baselines).context("--baseline")?;
    let hash = model_hash(&i.model)?;
    if let Some(c) = a.confidence {
        anyhow::ensure!(c > 0.0 && c < 1.0, "--confidence {c} must be in (0, 1)");
    }
    let files = if a.scores_file.is_empty() {
        let mut f = score_dataset(&i.dataset, &i.model, &i.cache, &[Split::Calibration], &Bars::default())?;
        add_scores(&mut f, &baselines, &i.dataset, &i.cache, &Bars::default())?;
        vec![f]
    } else {
        let mut files = Vec::new();
        let mut seen = std::collections::BTreeSet::new();
        for path in &a.scores_file {
            let canonical = path.canonicalize().with_context(|| format!("--scores-file {}", path.display()))?;
            anyhow::ensure!(
                seen.insert(canonical),
                "--scores-file {} is given twice: its episodes would count twice",
                path.display()
            );
            let f = ScoreFile::load(path)?;
            anyhow::ensure!(
                f.model_hash == hash,
                "{}: scores of model {}, not of --model {} ({hash})",
                path.display(),
                f.model_hash,
                i.model.display()
            );
            files.push(f);
        }
        files
    };
    let cal: Vec<&EpisodeScores> = files
        .iter()
        .flat_map(|f| &f.episodes)
        .filter(|e| e.split == Some(Split::Calibration) && e.label == Label::Nominal)
        .collect();
    let reference_scores = match (&a.reference_scores, with_detector) {
        (_, false) => Vec::new(),
        (Some(path), true) => train_nominal(path)?,
        (None, true) => i.reference_scores(&baselines)?,
    };
    let reference: Vec<&EpisodeScores> = reference_scores.iter().collect();
    let provided: Vec<String> = cal.first().map(|e| e.scores.keys().cloned().collect()).unwrap_or_default();
    let names = wmwatch_eval::rule_scores(&provided, &a.scores).context("--scores")?;
    let thresholds = wmwatch_eval::score_thresholds(&cal, &names, i.alpha, i.filter())?;
    let detectors = if with_detector {
        let spec = DetectorSpec { confidence: a.confidence, ..a.detector.spec(i.alpha, &provided)? };
        vec![wmwatch_eval::detector(&spec, &reference, &cal)?]
    } else {
        Vec::new()
    };
    let t = ThresholdsFile {
        format_version: 1,
        dataset: i.dataset.display().to_string(),
        model: i.model.display().to_string(),
        model_hash: hash,
        thresholds,
        detectors,
    };
    t.save(&a.out)?;
    for th in &t.thresholds {
        println!(
            "{:<22} alpha {:.3}  threshold {:.6}  (n = {} calibration trajectories)",
            th.score, th.alpha, th.threshold, th.n
        );
    }
    for d in &t.detectors {
        let guarantee = match d.confidence {
            Some(c) => format!(", false-alarm rate at most alpha with confidence {c} (training-conditional)"),
            None => ", false-alarm rate at most alpha on average over calibration draws (marginal)".into(),
        };
        println!(
            "{} alpha {:.3}: {} channels, standardised on {} train episodes in {} motion bins, thresholds on {} calibration episodes{guarantee}",
            d.name,
            d.alpha,
            d.channels.len(),
            d.reference,
            d.context.bins(),
            d.n
        );
        for c in &d.channels {
            println!("  {:<26} alpha {:.4}  threshold {:.4}", c.name, c.alpha, c.threshold);
        }
    }
    println!("-> {}", a.out.display());
    Ok(())
}

/// Runs `wmwatch eval`.
pub fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let i = &a.inputs;
    anyhow::ensure!(i.alpha > 0.0 && i.alpha < 1.0, "--alpha {} must be in (0, 1)", i.alpha);
    fs_err::create_dir_all(&a.out)?;
    if let Some(path) = &a.thresholds {
        return judge(&a, path);
    }
    let mut dirs = i.baselines.clone();
    dirs.extend(method_dirs(&a)?);
    let baselines = load_all(&dirs).context("--baseline")?;
    let (mut file, mut timings) = match &a.scores_file {
        Some(path) => {
            let mut f = ScoreFile::load(path)?;
            f.episodes.retain(|e| matches!(e.split, Some(Split::Calibration | Split::Evaluation)));
            (f, Default::default())
        }
        None => {
            let splits = [Split::Calibration, Split::Evaluation];
            let mut f = score_dataset(&i.dataset, &i.model, &i.cache, &splits, &Bars::default())?;
            let t = add_scores(&mut f, &baselines, &i.dataset, &i.cache, &Bars::default())?;
            (f, t)
        }
    };
    let (wm_params, wm_timing) = wmwatch_pipeline::wm_cost(&i.model, &i.cache, &file)?;
    file.save(&a.out.join(SCORES_FILE))?;
    // The detector's reference: the train split's nominal episodes of --reference (or of a
    // --reference-scores file).
    let reference = match (&a.reference_scores, a.no_detector) {
        (_, true) => Vec::new(),
        (Some(path), false) => train_nominal(path)?,
        (None, false) => i.reference_scores(&baselines)?,
    };
    wmwatch_eval::random::add_random(&mut file, a.seed);
    let set = EvalSet::new(&file)?;
    let settings = EvalSettings { alpha: i.alpha, folds: a.folds, seed: a.seed, filter: i.filter() };
    // Every score the model provides, in the scorer's order, then the baselines', then Random.
    let names: Vec<&str> = wmwatch_eval::common_scores(&file, &wmwatch_model::SCORE_NAMES)
        .into_iter()
        .chain(baselines.iter().map(|l| l.score_name()))
        .chain([wmwatch_eval::random::RANDOM])
        .collect();
    timings.insert(wmwatch_eval::random::RANDOM.to_string(), wmwatch_pipeline::random_timing());
    let mut methods = Vec::new();
    for name in names {
        let mut m = wmwatch_eval::evaluate_method(&set, name, &settings)?;
        if let Some(l) = baselines.iter().find(|l| l.score_name() == name) {
            m.param_count = Some(l.baseline.card().param_count);
        } else if name == wmwatch_eval::random::RANDOM {
            m.param_count = Some(0);
        } else {
            m.param_count = Some(wm_params);
        }
        m.seconds_per_step = timings.get(name).map_or(Some(wm_timing.seconds_per_step), |t| Some(t.seconds_per_step));
        let (t, hist) = (m.calibration_threshold, format!("hist-{name}.png"));
        let png = plots::statistic_histograms(name, &set.nominal, &set.failures, &set.modes, i.filter(), t);
        fs_err::write(a.out.join(hist), png)?;
        methods.push(m);
    }
    // Event level, beside Table I: every method at its calibration threshold, then the detector.
    let clear = wmwatch_eval::DEFAULT_CLEAR_AFTER_S;
    let mut events: Vec<wmwatch_eval::EventReport> = methods
        .iter()
        .map(|m| {
            let stat = |e: &EpisodeScores| wmwatch_eval::filtered_series(e, &m.score, i.filter());
            wmwatch_eval::evaluate_events(&set, &m.score, &stat, m.calibration_threshold, i.alpha, clear)
        })
        .collect();
    let mut detectors = Vec::new();
    let mut detector_note = None;
    if !a.no_detector {
        let provided: Vec<String> =
            set.calibration.first().map(|e| e.scores.keys().cloned().collect()).unwrap_or_default();
        let spec = DetectorArgs { detector: true, channels: a.channels.clone() }.spec(i.alpha, &provided)?;
        let refs: Vec<&EpisodeScores> = reference.iter().collect();
        match wmwatch_eval::detector_events(&set, &spec, &refs, clear)? {
            Ok((d, e)) => {
                events.insert(0, e);
                detectors.push(d);
            }
            // Too small a calibration split for alpha / J leaves the detector out, not Table I.
            Err(why) => {
                eprintln!("wmwatch: {why}");
                detector_note = Some(why);
            }
        }
    }
    let chance = wmwatch_eval::random::chance_note(&methods, set.nominal.len(), set.failures.len(), i.alpha);
    let report = Report {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        dataset: i.dataset.display().to_string(),
        model: i.model.display().to_string(),
        model_hash: file.model_hash.clone(),
        alpha: i.alpha,
        folds: a.folds,
        window: i.window,
        filter_start: i.filter().start,
        n_nominal: set.nominal.len(),
        n_failure: set.n_failure(),
        methods,
        events,
        detectors,
        notes: [wmwatch_pipeline::baselines::note(&baselines), chance]
            .into_iter()
            .chain(detector_note)
            .chain(baselines.iter().map(|l| {
                let card = l.baseline.card();
                format!("{} ({}): {}.", l.score_name(), l.dir.display(), card.departures.join("; "))
            }))
            .chain([
                "The reconstruction loss's pixel perceptual term was omitted in training (no decoder); see the model card."
                    .into(),
            ])
            .collect(),
    };
    fs_err::write(a.out.join("accuracy.png"), plots::accuracy(&report))?;
    fs_err::write(a.out.join("runtime.png"), plots::runtime(&report))?;
    if let Some(png) = plots::episode(&report, &set.failures, i.filter()) {
        fs_err::write(a.out.join("episode.png"), png)?;
    }
    fs_err::write(a.out.join("report.json"), serde_json::to_string_pretty(&report)? + "\n")?;
    let md = wmwatch_eval::markdown(&report);
    fs_err::write(a.out.join("report.md"), &md)?;
    print!("{md}");
    Ok(())
}

/// The method directories `--methods` names, trained first where missing.
fn method_dirs(a: &EvalArgs) -> anyhow::Result<Vec<PathBuf>> {
    let methods: Vec<Method> = if a.methods.iter().any(|m| m == "all") {
        Method::ALL.to_vec()
    } else {
        a.methods.iter().map(|m| m.parse::<Method>().context("--methods")).collect::<Result<_, _>>()?
    };
    let root = a.baseline_dir.clone().unwrap_or_else(|| a.out.join("baselines"));
    let inputs = NominalArgs { dataset: a.inputs.dataset.clone(), cache: a.inputs.cache.clone() };
    let mut open = || wmwatch_pipeline::NominalData::open(&inputs.dataset, &inputs.cache);
    let mut say = |method, nominal: &wmwatch_pipeline::NominalData, b: Option<&wmwatch_baselines::Baseline>| match b {
        None => println!("{method}: no method directory in {}; training one with the default settings", root.display()),
        Some(b) => crate::baseline::trained(method, nominal, b),
    };
    let dirs = wmwatch_pipeline::baselines::method_dirs(
        &methods,
        &root,
        &a.inputs.dataset,
        &mut open,
        &Bars::default(),
        &mut say,
    );
    Ok(dirs?)
}

/// `wmwatch eval --thresholds`: the event tables of a thresholds file's rules over a data set.
fn judge(a: &EvalArgs, path: &std::path::Path) -> anyhow::Result<()> {
    let i = &a.inputs;
    let th = ThresholdsFile::load(path)?;
    let file = match &a.scores_file {
        Some(scores) => ScoreFile::load(scores)?,
        None => score_dataset(&i.dataset, &i.model, &i.cache, &Split::ALL, &Bars::default())?,
    };
    anyhow::ensure!(
        file.model_hash == th.model_hash,
        "{}: thresholds of model {}, scores of model {} ({}): the alerter would refuse them",
        path.display(),
        th.model_hash,
        file.model_hash,
        i.model.display()
    );
    let events = wmwatch_eval::judge(&file, &th, wmwatch_eval::DEFAULT_CLEAR_AFTER_S)
        .with_context(|| format!("{} judged by {}", i.dataset.display(), path.display()))?;
    let md = format!(
        "# {} judged by {}\n\nCommand: `{}`\n{}",
        i.dataset.display(),
        path.display(),
        std::env::args().collect::<Vec<_>>().join(" "),
        wmwatch_eval::events_markdown(&events)
    );
    fs_err::write(a.out.join("events.md"), &md)?;
    fs_err::write(a.out.join("events.json"), serde_json::to_vec_pretty(&events)?)?;
    print!("{md}");
    println!("-> {}", a.out.display());
    Ok(())
}

/// The train split's nominal episodes of a scores file: a `--reference-scores` file.
fn train_nominal(path: &std::path::Path) -> anyhow::Result<Vec<EpisodeScores>> {
    Ok(ScoreFile::load(path)?.nominal_in(Split::Train))
}
