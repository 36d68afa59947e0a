//! `wmwatch clip`: look at an alarm clip (`wmwatch_clip`) without Foxglove: a PNG contact sheet
//! of its frames above the rules' statistics against their thresholds (`show`), or its
//! description and what each topic holds (`info`).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use wmwatch_clip::{Clip, ClipFrame};
use wmwatch_plot::sheet::{Panel, Sheet, Tile, View, contact_sheet};
use wmwatch_plot::{Marker, PALETTE, Rgb, Series};

/// The alarm's colour: its tile's outline and its line in the trace.
const ALARM: Rgb = [220, 20, 20];
/// Other alarms of the clip (a later one, a clear), in the trace.
const OTHER_ALARM: Rgb = [120, 120, 120];

/// `wmwatch clip ...`
#[derive(Debug, clap::Subcommand)]
pub enum ClipCommand {
    /// Draw a clip as a PNG contact sheet: frames evenly spaced over it (the alarm's outlined
    /// in red), each labelled with its step and its time from the alarm, above each rule's
    /// statistic against its threshold and the raw scores.
    Show(ShowArgs),
    /// Print a clip's description and how many messages each topic holds.
    Info {
        /// The clip (`<robot>/<alarm seq>.mcap`).
        file: PathBuf,
    },
}

/// Flags of `wmwatch clip show`.
#[derive(Debug, clap::Args)]
pub struct ShowArgs {
    /// The clip (`<robot>/<alarm seq>.mcap`).
    pub file: PathBuf,
    /// Where to write the PNG (default: FILE with the extension .png).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Frames on the sheet, evenly spaced over the clip, the alarm's among them.
    #[arg(long, default_value_t = 12, value_parser = clap::value_parser!(u32).range(1..=200))]
    pub frames: u32,
}

/// Runs a clip subcommand.
pub fn run(cmd: ClipCommand) -> anyhow::Result<()> {
    match cmd {
        ClipCommand::Show(a) => show(a),
        ClipCommand::Info { file } => info(&file),
    }
}

fn show(a: ShowArgs) -> anyhow::Result<()> {
    let clip = Clip::read(&a.file)?;
    let out = a.out.unwrap_or_else(|| a.file.with_extension("png"));
    let png = contact_sheet(&sheet(&clip, a.frames as usize));
    fs_err::write(&out, png)?;
    let picked = pick(clip.frames.len(), a.frames as usize, alarm_index(&clip)).len();
    println!("wrote {} ({picked} of {} frames)", out.display(), clip.frames.len());
    Ok(())
}

/// Index of the alarm's frame in the clip.
fn alarm_index(clip: &Clip) -> Option<usize> {
    let at = clip.alarm_frame()?;
    clip.frames.iter().position(|f| std::ptr::eq(f, at))
}

/// `want` of `n` frames evenly spaced from the first to the last, with `must` (the alarm's)
/// among them in place of the nearest: indices, ascending, each once.
fn pick(n: usize, want: usize, must: Option<usize>) -> Vec<usize> {
    if n == 0 || want == 0 {
        return Vec::new();
    }
    if want >= n {
        return (0..n).collect();
    }
    let mut picks: Vec<usize> =
        if want == 1 { vec![n / 2] } else { (0..want).map(|i| (i * (n - 1) + (want - 1) / 2) / (want - 1)).collect() };
    if let Some(m) = must.filter(|&m| m < n) {
        let nearest = (0..picks.len()).min_by_key(|&i| picks[i].abs_diff(m)).expect("picks is not empty");
        picks[nearest] = m;
    }
    picks.sort_unstable();
    picks.dedup();
    picks
}

/// Seconds from the alarm to `time_ns`.
fn from_alarm(clip: &Clip, time_ns: u64) -> f64 {
    (i128::from(time_ns) - i128::from(clip.meta.alarm_capture_ns)) as f64 / 1e9
}

/// `-3.2 s`, `+1.5 s`, `0.0 s` (no sign on what rounds to zero).
fn seconds(s: f64) -> String {
    let text = format!("{s:+.1} s");
    if text == "+0.0 s" || text == "-0.0 s" { "0.0 s".into() } else { text }
}

/// One rule's statistic and threshold over time (seconds from the alarm).
struct RuleTrace {
    rule: String,
    values: Vec<(f64, f64)>,
    thresholds: Vec<(f64, f64)>,
}

/// The contact sheet of `clip` with `frames` frames.
fn sheet(clip: &Clip, frames: usize) -> Sheet<'_> {
    let m = &clip.meta;
    let alarm = alarm_index(clip);
    let tiles = pick(clip.frames.len(), frames, alarm)
        .into_iter()
        .map(|i| {
            let f: &ClipFrame = &clip.frames[i];
            let views = f.images.iter().map(|img| View { width: m.width, height: m.height, rgb: img }).collect();
            let label = format!("step {}  {}", f.step, seconds(from_alarm(clip, f.capture_time_ns)));
            Tile { views, label, outline: (Some(i) == alarm).then_some(ALARM) }
        })
        .collect();
    let window = match (clip.frames.first(), clip.frames.last()) {
        (Some(a), Some(b)) => format!(
            "steps {}..{} ({} to {})",
            a.step,
            b.step,
            seconds(from_alarm(clip, a.capture_time_ns)),
            seconds(from_alarm(clip, b.capture_time_ns))
        ),
        _ => "no frames".into(),
    };
    let title = vec![
        format!("{}  alarm {}  rule {}  episode {}", m.robot, m.alarm_seq, m.rule, m.episode),
        format!(
            "{}, step {}: {} {:.3} against threshold {:.3}",
            utc(m.alarm_capture_ns),
            m.alarm_step,
            m.rule,
            m.filtered,
            m.threshold
        ),
        format!(
            "{} frames of {} view(s) ({}), {window}; kept {} s before, {} s after{}",
            clip.frames.len(),
            m.cameras.len(),
            m.cameras.join(", "),
            m.pre_s,
            m.post_s,
            if m.complete { "" } else { " (incomplete: part of the window was not there)" }
        ),
    ];
    let mut events = vec![Marker { at: 0.0, label: format!("alarm {}", m.alarm_seq), color: ALARM }];
    for a in &clip.alarms {
        if a.seq != m.alarm_seq {
            let at = from_alarm(clip, a.capture_time_ns);
            events.push(Marker { at, label: format!("{} {}", a.kind.as_str(), a.seq), color: OTHER_ALARM });
        }
    }
    // Each rule's statistic and threshold, each raw score, by name in order of appearance.
    let mut rules: Vec<RuleTrace> = Vec::new();
    let mut raw: Vec<Series> = Vec::new();
    for s in &clip.scores {
        let t = from_alarm(clip, s.capture_time_ns);
        for f in &s.filtered {
            let i = rules.iter().position(|r| r.rule == f.rule).unwrap_or_else(|| {
                rules.push(RuleTrace { rule: f.rule.clone(), values: Vec::new(), thresholds: Vec::new() });
                rules.len() - 1
            });
            rules[i].values.push((t, f.value));
            rules[i].thresholds.push((t, f.threshold));
        }
        for (name, v) in &s.scores {
            let i = raw.iter().position(|r| &r.name == name).unwrap_or_else(|| {
                let color = PALETTE[raw.len() % PALETTE.len()];
                raw.push(Series { name: name.clone(), color, points: Vec::new() });
                raw.len() - 1
            });
            raw[i].points.push((t, *v));
        }
    }
    let color = |i: usize| PALETTE[i % PALETTE.len()];
    let mut panels = vec![Panel {
        title: "each rule's statistic against its threshold (dashed)".into(),
        y_label: "statistic".into(),
        series: rules
            .iter()
            .enumerate()
            .map(|(i, r)| Series { name: r.rule.clone(), color: color(i), points: r.values.clone() })
            .collect(),
        dashed: rules
            .into_iter()
            .enumerate()
            .map(|(i, r)| Series { name: format!("{} threshold", r.rule), color: color(i), points: r.thresholds })
            .collect(),
        events: events.clone(),
        height: 300,
    }];
    if !raw.is_empty() {
        panels.push(Panel {
            title: "raw scores".into(),
            y_label: "score".into(),
            series: raw,
            dashed: Vec::new(),
            events,
            height: 220,
        });
    }
    Sheet { title, tiles, tile_box: (240, 180), max_width: 1600, x_label: "time from the alarm (s)".into(), panels }
}

/// `2023-11-14 22:13:20.300 UTC` for a time in ns since the Unix epoch.
fn utc(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let (days, rest) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's `civil_from_days`).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02}.{:03} UTC",
        rest / 3600,
        rest % 3600 / 60,
        rest % 60,
        ns % 1_000_000_000 / 1_000_000
    )
}

fn info(file: &Path) -> anyhow::Result<()> {
    let bytes = fs_err::read(file)?;
    let clip = Clip::from_bytes(file, &bytes)?;
    let m = &clip.meta;
    let mut out = String::new();
    let counts = topic_counts(&bytes).with_context(|| format!("{}: counting messages", file.display()))?;
    out += &format!("{} ({} bytes, clip format {})\n", file.display(), bytes.len(), m.format_version);
    out += &format!("  robot      {} (fleet {}), episode {}\n", m.robot, m.fleet, m.episode);
    out += &format!(
        "  alarm      {} by rule {} at step {}, {}\n",
        m.alarm_seq,
        m.rule,
        m.alarm_step,
        utc(m.alarm_capture_ns)
    );
    out += &format!("  statistic  {:.4} against threshold {:.4}\n", m.filtered, m.threshold);
    let span = match (clip.frames.first(), clip.frames.last()) {
        (Some(a), Some(b)) => format!(
            "steps {}..{}, {} to {}",
            a.step,
            b.step,
            seconds(from_alarm(&clip, a.capture_time_ns)),
            seconds(from_alarm(&clip, b.capture_time_ns))
        ),
        _ => "no frames".into(),
    };
    let complete = if m.complete { "complete" } else { "incomplete" };
    out += &format!("  window     {} s before, {} s after ({complete}): {span}\n", m.pre_s, m.post_s);
    out += &format!(
        "  frames     {}, {} view(s) ({}) of {}x{} px\n",
        m.frames,
        m.cameras.len(),
        m.cameras.join(", "),
        m.width,
        m.height
    );
    out += &format!("  state      {} values, action {} values\n", m.state_dim, m.action_dim);
    out += &format!("  scores     {} samples, model {:016x}\n", m.scores, m.model);
    let alarms: Vec<String> =
        clip.alarms.iter().map(|a| format!("{} {} ({})", a.kind.as_str(), a.seq, a.score)).collect();
    out += &format!("  alarms     {}\n", if alarms.is_empty() { "none".into() } else { alarms.join(", ") });
    out += "  topics     messages  schema\n";
    for (topic, (schema, n)) in &counts {
        out += &format!("    {topic:<28} {n:>6}  {schema}\n");
    }
    // Ended by a closed pipe (`| head`): what was read is all the reader wanted.
    match std::io::stdout().write_all(out.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// Messages per topic, with the topic's schema name: from the file's statistics record, or by
/// reading every message where a writer left the record out.
fn topic_counts(bytes: &[u8]) -> Result<BTreeMap<String, (String, u64)>, mcap::McapError> {
    let schema = |c: &mcap::Channel<'_>| c.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
    let mut counts = BTreeMap::new();
    match mcap::Summary::read(bytes)?.filter(|s| s.stats.is_some()) {
        Some(summary) => {
            let stats = summary.stats.as_ref().expect("filtered on");
            for (id, channel) in &summary.channels {
                let n = stats.channel_message_counts.get(id).copied().unwrap_or(0);
                counts.insert(channel.topic.clone(), (schema(channel), n));
            }
        }
        None => {
            for m in mcap::MessageStream::new(bytes)? {
                let m = m?;
                counts.entry(m.channel.topic.clone()).or_insert_with(|| (schema(&m.channel), 0)).1 += 1;
            }
        }
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_are_evenly_spaced_and_hold_the_alarm() {
        assert_eq!(pick(5, 12, Some(2)), vec![0, 1, 2, 3, 4]);
        // 0, 11 * 99 / 11 ... : 0, 9, 18, ..., 99 (rounded to the nearest).
        assert_eq!(pick(100, 12, None), vec![0, 9, 18, 27, 36, 45, 54, 63, 72, 81, 90, 99]);
        // The alarm at 50 replaces the nearest pick (54).
        assert_eq!(pick(100, 12, Some(50)), vec![0, 9, 18, 27, 36, 45, 50, 63, 72, 81, 90, 99]);
        assert_eq!(pick(100, 1, Some(7)), vec![7]);
        assert_eq!(pick(100, 1, None), vec![50]);
        assert_eq!(pick(0, 12, None), Vec::<usize>::new());
    }

    #[test]
    fn times_read_as_utc_and_seconds_from_the_alarm() {
        assert_eq!(utc(0), "1970-01-01 00:00:00.000 UTC");
        assert_eq!(utc(1_700_000_000_300_000_000), "2023-11-14 22:13:20.300 UTC");
        assert_eq!(utc(951_782_400_000_000_000), "2000-02-29 00:00:00.000 UTC");
        assert_eq!(utc(4_107_542_399_999_999_999), "2100-02-28 23:59:59.999 UTC");
        assert_eq!(
            (seconds(-3.21), seconds(1.5), seconds(-0.04), seconds(0.0)),
            ("-3.2 s".to_string(), "+1.5 s".to_string(), "0.0 s".to_string(), "0.0 s".to_string())
        );
    }
}
