//! The import: each LeRobot episode becomes one wmwatch episode (MCAP), appended to a wmwatch
//! data set with its manifest updated.
//!
//! Per episode: its table rows are read (sorted by `frame_index`) and checked, each video is
//! decoded forward and matched to the rows by time ([`crate::video`]), images stored in the
//! table are decoded from PNG, and every row that has a finite state and action and a frame
//! for every camera becomes one step, stamped with its `timestamp`. A row that fails is
//! skipped and counted by reason; an episode that cannot be read at all is refused with an
//! error naming its file, and the import goes on with the next.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use wmwatch_dataset::manifest::{MANIFEST_FILE, entry};
use wmwatch_dataset::writer::WriteError;
use wmwatch_dataset::{Dataset, DatasetError, EpisodeMeta, EpisodeWriter, Label};
use wmwatch_proto::{EpisodeId, IdError};

use crate::episodes::EpisodeRecord;
use crate::image::decode_png_rgb;
use crate::plan::{CameraKind, ImportOptions, LerobotDataset, Plan, SUCCESS_KEY};
use crate::table::{CellReader, Table, TableError};
use crate::video::{DecodeError, FrameStream, Match, VideoCursor, VideoError};

/// Why a row was not imported as a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SkipReason {
    /// NaN or infinity in the state or the action.
    NonFinite,
    /// A null state, action or image cell.
    Null,
    /// A timestamp that is negative, not finite, or not after the previous row's.
    Timestamp,
    /// No video frame within half a frame period of the row's time.
    NoFrame,
    /// An image cell that is not a decodable PNG.
    Image,
}

impl SkipReason {
    /// The label counted in the summary.
    pub fn as_str(self) -> &'static str {
        match self {
            SkipReason::NonFinite => "non_finite",
            SkipReason::Null => "null",
            SkipReason::Timestamp => "timestamp",
            SkipReason::NoFrame => "no_frame",
            SkipReason::Image => "image",
        }
    }
}

/// How many skipped rows an episode's report describes in full.
pub const PROBLEMS_KEPT: usize = 3;

/// What importing one episode did.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeReport {
    /// `episode_index`.
    pub index: u64,
    /// The wmwatch episode id.
    pub id: EpisodeId,
    /// Rows in the LeRobot episode.
    pub rows: u64,
    /// Steps written.
    pub steps: u64,
    /// Rows skipped, by reason.
    pub skipped: BTreeMap<SkipReason, u64>,
    /// The first [`PROBLEMS_KEPT`] skipped rows, described.
    pub problems: Vec<String>,
    /// The label written.
    pub label: Label,
    /// Its fault mode.
    pub fault_mode: String,
    /// The episode file.
    pub file: PathBuf,
}

/// Why an episode was refused (nothing of it is written).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeError {
    /// Its parquet table could not be read.
    #[error("episode {episode}: {source}")]
    Table {
        /// `episode_index`.
        episode: u64,
        /// The cause (names the file, column and row).
        source: TableError,
    },
    /// The table has another number of rows than the episode index says.
    #[error("episode {episode}: {} has {found} rows of it, the episode index says length {length}", file.display())]
    Length {
        /// `episode_index`.
        episode: u64,
        /// The parquet file.
        file: PathBuf,
        /// Rows found.
        found: u64,
        /// `length` in the index.
        length: u64,
    },
    /// The index names no video for a camera.
    #[error("episode {episode}: the episode index has no location for video {key:?}")]
    NoVideoLocation {
        /// `episode_index`.
        episode: u64,
        /// The video key.
        key: String,
    },
    /// Its video file does not exist.
    #[error("episode {episode}: video {key:?}: {} does not exist", file.display())]
    MissingVideo {
        /// `episode_index`.
        episode: u64,
        /// The video key.
        key: String,
        /// The missing file.
        file: PathBuf,
    },
    /// The video could not be opened.
    #[error("episode {episode}: video {key:?}: {source}")]
    OpenVideo {
        /// `episode_index`.
        episode: u64,
        /// The video key.
        key: String,
        /// The decoder's error (names the file).
        source: DecodeError,
    },
    /// Decoding failed part-way.
    #[error("episode {episode}: video {key:?}: {source}")]
    Decode {
        /// `episode_index`.
        episode: u64,
        /// The video key.
        key: String,
        /// The cause.
        source: VideoError,
    },
    /// The video ends before the episode's last row.
    #[error(
        "episode {episode}: video {key:?}: {} is shorter than the episode: its last frame is at {} s, \
         row {row} (frame_index {frame_index}) needs {needs_s:.3} s",
        file.display(), last_s.map_or("-".to_string(), |s| format!("{s:.3}"))
    )]
    VideoTooShort {
        /// `episode_index`.
        episode: u64,
        /// The video key.
        key: String,
        /// The video.
        file: PathBuf,
        /// Video time of its last frame, seconds.
        last_s: Option<f64>,
        /// The row (0-based, in frame order) that found no frame.
        row: u64,
        /// Its `frame_index`.
        frame_index: u64,
        /// Video time it needed, seconds.
        needs_s: f64,
    },
    /// Every row was skipped.
    #[error("episode {episode}: no row could be imported ({summary}); first: {first}")]
    NoSteps {
        /// `episode_index`.
        episode: u64,
        /// Skipped rows by reason.
        summary: String,
        /// The first problem.
        first: String,
    },
    /// The target data set already has an episode of this id.
    #[error("episode {episode}: {} already lists an episode {id}; import with another --id-prefix", file.display())]
    Exists {
        /// `episode_index`.
        episode: u64,
        /// The id.
        id: String,
        /// The manifest.
        file: PathBuf,
    },
    /// The id prefix gives an invalid id.
    #[error("episode {episode}: {source}")]
    Id {
        /// `episode_index`.
        episode: u64,
        /// The cause.
        source: IdError,
    },
    /// Writing the wmwatch episode failed.
    #[error("episode {episode}: {source}")]
    Write {
        /// `episode_index`.
        episode: u64,
        /// The cause.
        source: WriteError,
    },
}

impl EpisodeError {
    /// The reason label counted in the summary.
    pub fn reason(&self) -> &'static str {
        match self {
            EpisodeError::Table { source: TableError::Missing { .. }, .. } => "missing_table",
            EpisodeError::Table { source: TableError::Shape { .. }, .. } => "shape",
            EpisodeError::Table { .. } => "table",
            EpisodeError::Length { .. } => "length",
            EpisodeError::NoVideoLocation { .. } | EpisodeError::MissingVideo { .. } => "missing_video",
            EpisodeError::OpenVideo { .. } | EpisodeError::Decode { .. } => "video",
            EpisodeError::VideoTooShort { .. } => "video_too_short",
            EpisodeError::NoSteps { .. } => "no_steps",
            EpisodeError::Exists { .. } => "exists",
            EpisodeError::Id { .. } => "id",
            EpisodeError::Write { .. } => "write",
        }
    }
}

/// Why the import as a whole could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImportError {
    /// The target data set could not be opened, created or saved.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

/// What the import did.
#[derive(Debug, Default)]
pub struct ImportSummary {
    /// Episodes written.
    pub imported: Vec<EpisodeReport>,
    /// Episodes refused.
    pub refused: Vec<EpisodeError>,
}

/// One table row, as read.
#[derive(Debug, Clone, PartialEq)]
struct FrameRow {
    frame_index: u64,
    timestamp: f64,
    state: Option<Vec<f32>>,
    action: Option<Vec<f32>>,
    /// PNG bytes per image camera (in the plan's order of image cameras).
    images: Vec<Option<Vec<u8>>>,
    success: Option<bool>,
}

/// Opens a video as a stream of frames at a size.
pub type VideoOpener = Box<dyn FnMut(&Path, u32, u32) -> Result<FrameStream, DecodeError>>;

/// The GStreamer decoder of `wmwatch-gst`.
pub fn gst_opener() -> VideoOpener {
    Box::new(|path, w, h| {
        let video = wmwatch_gst::VideoFile::open(path, w, h)?;
        let frames = video
            .map(|f| f.map(|f| crate::video::DecodedFrame { pts_ns: f.pts_ns, rgb: f.rgb }).map_err(DecodeError::from));
        Ok(Box::new(frames) as FrameStream)
    })
}

/// Imports episodes of one LeRobot data set into one wmwatch data set.
pub struct Importer<'a> {
    ds: &'a LerobotDataset,
    plan: &'a Plan,
    opts: &'a ImportOptions,
    open_video: VideoOpener,
    /// The last parquet file read, its rows by episode (a v3.0 file holds many).
    rows: Option<(PathBuf, BTreeMap<u64, Vec<FrameRow>>)>,
    /// Open videos by key, kept across episodes that share a file.
    videos: BTreeMap<String, VideoCursor>,
}

impl std::fmt::Debug for Importer<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Importer").field("root", &self.ds.root).field("plan", &self.plan).finish()
    }
}

impl<'a> Importer<'a> {
    /// An importer decoding videos with `open_video` (see [`gst_opener`]).
    pub fn new(ds: &'a LerobotDataset, plan: &'a Plan, opts: &'a ImportOptions, open_video: VideoOpener) -> Self {
        Self { ds, plan, opts, open_video, rows: None, videos: BTreeMap::new() }
    }

    /// The rows of episode `rec`, reading its parquet file unless it is the one read last.
    fn rows_of(&mut self, rec: &EpisodeRecord) -> Result<Vec<FrameRow>, EpisodeError> {
        let file = self.ds.root.join(&rec.data_file);
        if self.rows.as_ref().is_none_or(|(f, _)| *f != file) {
            let by_episode =
                read_rows(&file, self.plan).map_err(|source| EpisodeError::Table { episode: rec.index, source })?;
            self.rows = Some((file.clone(), by_episode));
        }
        let rows = self.rows.as_mut().and_then(|(_, m)| m.remove(&rec.index)).unwrap_or_default();
        if rows.len() as u64 != rec.length {
            return Err(EpisodeError::Length {
                episode: rec.index,
                file,
                found: rows.len() as u64,
                length: rec.length,
            });
        }
        Ok(rows)
    }

    /// A cursor on `file` for `key` that can still serve time `t`.
    fn cursor(
        &mut self,
        key: &str,
        file: &Path,
        t: f64,
        tol: f64,
        episode: u64,
    ) -> Result<&mut VideoCursor, EpisodeError> {
        let reuse = self.videos.get(key).is_some_and(|c| c.file() == file && !c.is_past(t, tol));
        if !reuse {
            self.videos.remove(key);
            let stream = (self.open_video)(file, self.plan.width, self.plan.height)
                .map_err(|source| EpisodeError::OpenVideo { episode, key: key.into(), source })?;
            self.videos.insert(key.to_string(), VideoCursor::new(file, stream));
        }
        Ok(self.videos.get_mut(key).expect("inserted above"))
    }

    /// Imports one episode into `out` (the file only; the caller adds the manifest entry).
    pub fn import_episode(
        &mut self,
        rec: &EpisodeRecord,
        out: &Dataset,
    ) -> Result<(EpisodeReport, EpisodeMeta), EpisodeError> {
        let episode = rec.index;
        let id_text = format!("{}{episode:06}", self.opts.id_prefix);
        let id = EpisodeId::new(id_text.clone()).map_err(|source| EpisodeError::Id { episode, source })?;
        if out.manifest.episodes.iter().any(|e| e.id == id_text) {
            return Err(EpisodeError::Exists { episode, id: id_text, file: out.dir().join(MANIFEST_FILE) });
        }
        let mut rows = self.rows_of(rec)?;
        rows.sort_by_key(|r| r.frame_index);
        let n = rows.len();
        let mut skip: Vec<Option<(SkipReason, String)>> = vec![None; n];
        let what =
            |i: usize, r: &FrameRow| format!("row {i} (frame_index {}, t = {:.3} s)", r.frame_index, r.timestamp);

        // Table checks.
        let mut last_t = f64::NEG_INFINITY;
        for (i, r) in rows.iter().enumerate() {
            let mut problem = None;
            if !(r.timestamp.is_finite() && r.timestamp >= 0.0 && r.timestamp > last_t) {
                problem =
                    Some((SkipReason::Timestamp, format!("timestamp is not after the previous row's ({last_t:.3} s)")));
            } else {
                last_t = r.timestamp;
            }
            for (v, plan) in [(&r.state, &self.plan.state), (&r.action, &self.plan.action)] {
                let Some(plan) = plan else { continue };
                match v {
                    None => problem = problem.or(Some((SkipReason::Null, format!("{} is null", plan.key)))),
                    Some(v) if v.iter().any(|x| !x.is_finite()) => {
                        problem =
                            problem.or(Some((SkipReason::NonFinite, format!("{} has NaN or infinity", plan.key))));
                    }
                    Some(_) => {}
                }
            }
            skip[i] = problem.map(|(reason, text)| (reason, format!("{}: {text}", what(i, r))));
        }

        // Frames, camera by camera.
        let mut images: Vec<Vec<Vec<u8>>> = vec![Vec::with_capacity(self.plan.cameras.len()); n];
        let mut image_slot = 0;
        for cam in &self.plan.cameras {
            match cam.kind {
                CameraKind::Video => {
                    let loc = rec
                        .videos
                        .get(&cam.key)
                        .ok_or_else(|| EpisodeError::NoVideoLocation { episode, key: cam.key.clone() })?;
                    let file = self.ds.root.join(&loc.file);
                    if !file.is_file() {
                        return Err(EpisodeError::MissingVideo { episode, key: cam.key.clone(), file });
                    }
                    let tol = 0.5 / cam.fps;
                    let start = loc.from_timestamp + rows.first().map_or(0.0, |r| r.timestamp);
                    let cursor = self.cursor(&cam.key, &file, start, tol, episode)?;
                    for (i, r) in rows.iter().enumerate() {
                        if matches!(skip[i], Some((SkipReason::Timestamp, _))) {
                            continue;
                        }
                        let t = loc.from_timestamp + r.timestamp;
                        let m = cursor.frame_at(t, tol).map_err(|source| EpisodeError::Decode {
                            episode,
                            key: cam.key.clone(),
                            source,
                        })?;
                        match m {
                            Match::Frame(rgb) => {
                                if skip[i].is_none() {
                                    images[i].push(rgb.to_vec());
                                }
                            }
                            Match::Missing { nearest_s } => {
                                if skip[i].is_none() {
                                    let near = nearest_s.map_or("none".to_string(), |s| format!("{s:.3} s"));
                                    skip[i] = Some((
                                        SkipReason::NoFrame,
                                        format!(
                                            "{}: video {:?} has no frame within {tol:.3} s of {t:.3} s (nearest: {near})",
                                            what(i, r),
                                            cam.key
                                        ),
                                    ));
                                }
                            }
                            Match::Ended { last_s } => {
                                return Err(EpisodeError::VideoTooShort {
                                    episode,
                                    key: cam.key.clone(),
                                    file,
                                    last_s: last_s.map(|s| s - loc.from_timestamp),
                                    row: i as u64,
                                    frame_index: r.frame_index,
                                    needs_s: r.timestamp,
                                });
                            }
                        }
                    }
                }
                CameraKind::Image => {
                    for (i, r) in rows.iter().enumerate() {
                        if skip[i].is_some() {
                            continue;
                        }
                        let decoded = match &r.images[image_slot] {
                            None => Err((SkipReason::Null, format!("{} is null", cam.key))),
                            Some(png) => decode_png_rgb(png, self.plan.width, self.plan.height)
                                .map_err(|e| (SkipReason::Image, format!("{}: {e}", cam.key))),
                        };
                        match decoded {
                            Ok(rgb) => images[i].push(rgb),
                            Err((reason, text)) => skip[i] = Some((reason, format!("{}: {text}", what(i, r)))),
                        }
                    }
                    image_slot += 1;
                }
            }
        }

        let mut skipped: BTreeMap<SkipReason, u64> = BTreeMap::new();
        let mut problems = Vec::new();
        for (reason, text) in skip.iter().flatten() {
            *skipped.entry(*reason).or_default() += 1;
            if problems.len() < PROBLEMS_KEPT {
                problems.push(text.clone());
            }
        }
        let kept: Vec<usize> = (0..n).filter(|&i| skip[i].is_none()).collect();
        if kept.is_empty() {
            return Err(EpisodeError::NoSteps {
                episode,
                summary: summary_text(&skipped),
                first: problems.first().cloned().unwrap_or_else(|| "the episode has no rows".into()),
            });
        }

        let label = self.opts.labels.of(episode);
        // The onset is a frame_index; in the wmwatch episode it is a step index.
        let fault_onset_step =
            label.fault_onset_frame.map(|f| kept.iter().filter(|&&i| rows[i].frame_index < f).count() as u64);
        let column_success = rows.iter().filter_map(|r| r.success).reduce(|a, b| a || b);
        let task = rec.tasks.first().map(|t| format!(": {t:?}")).unwrap_or_default();
        let meta = EpisodeMeta {
            episode_id: id.clone(),
            label: label.label,
            fault_mode: label.fault_mode.clone(),
            fault_onset_step,
            fault_strength: None,
            first_evidence_step: None,
            start_delay_steps: None,
            pace: None,
            seed: None,
            fps: self.plan.fps,
            cameras: self.plan.cameras.iter().map(|c| c.id.clone()).collect(),
            image_width: self.plan.width,
            image_height: self.plan.height,
            state_dim: self.plan.state.as_ref().map_or(0, |v| v.len as u32),
            action_dim: self.plan.action.as_ref().map_or(0, |v| v.len as u32),
            success: label.success.or(column_success),
            robot: None,
            source: Some(format!(
                "lerobot {} {} episode {episode}{task}",
                self.ds.info.version.as_str(),
                self.ds.root.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default()
            )),
        };
        let path = out.episode_path(id.as_str());
        let write = |source| EpisodeError::Write { episode, source };
        let mut w = EpisodeWriter::create(&path, &meta, self.opts.encoding).map_err(write)?;
        for &i in &kept {
            let r = &rows[i];
            // Timestamps are float32 seconds in LeRobot tables: round to the microsecond so
            // 0.1 s is 100000000 ns, not 100000001.
            let time_ns = (r.timestamp * 1e6).round() as u64 * 1000;
            let imgs: Vec<&[u8]> = images[i].iter().map(Vec::as_slice).collect();
            let empty = Vec::new();
            w.write_step(time_ns, &imgs, r.state.as_ref().unwrap_or(&empty), r.action.as_ref().unwrap_or(&empty))
                .map_err(write)?;
        }
        let file = w.finish().map_err(write)?;
        let report = EpisodeReport {
            index: episode,
            id,
            rows: n as u64,
            steps: kept.len() as u64,
            skipped,
            problems,
            label: meta.label,
            fault_mode: meta.fault_mode.clone(),
            file,
        };
        Ok((report, meta))
    }
}

impl EpisodeReport {
    /// The episode's line in the import's output: index, id, rows, steps and label, then the
    /// rows skipped by reason and the first of them described, one per line.
    pub fn summary_line(&self) -> String {
        let label =
            if self.label == Label::Nominal { "nominal".to_string() } else { format!("failure ({})", self.fault_mode) };
        let mut line =
            format!("episode {:>6} -> {}: {} rows, {} steps, {label}", self.index, self.id, self.rows, self.steps);
        if !self.skipped.is_empty() {
            line.push_str(&format!("; skipped {}", summary_text(&self.skipped)));
            for p in &self.problems {
                line.push_str(&format!("\n    {p}"));
            }
        }
        line
    }
}

/// `2 non_finite, 1 no_frame`.
pub fn summary_text(skipped: &BTreeMap<SkipReason, u64>) -> String {
    if skipped.is_empty() {
        return "none".into();
    }
    skipped.iter().map(|(r, n)| format!("{n} {}", r.as_str())).collect::<Vec<_>>().join(", ")
}

/// Reads the rows of a parquet data file, grouped by `episode_index`.
fn read_rows(file: &Path, plan: &Plan) -> Result<BTreeMap<u64, Vec<FrameRow>>, TableError> {
    let table = Table::open(file)?;
    let mut cols: Vec<&str> = vec!["episode_index", "frame_index", "timestamp"];
    // (column position, declared length) of the state and the action.
    let state_at = plan.state.as_ref().map(|v| {
        cols.push(&v.key);
        (cols.len() - 1, v.len)
    });
    let action_at = plan.action.as_ref().map(|v| {
        cols.push(&v.key);
        (cols.len() - 1, v.len)
    });
    let image_first = cols.len();
    for c in plan.cameras.iter().filter(|c| c.kind == CameraKind::Image) {
        cols.push(&c.key);
    }
    let image_end = cols.len();
    let success_at = (plan.success_column && table.has(SUCCESS_KEY)).then(|| {
        cols.push(SUCCESS_KEY);
        cols.len() - 1
    });
    let mut out: BTreeMap<u64, Vec<FrameRow>> = BTreeMap::new();
    for cells in table.rows(&cols)? {
        let f = &cells.fields;
        let cell = |i: usize| CellReader { file, column: cols[i], row: cells.row };
        let vector = |at: Option<(usize, usize)>| -> Result<Option<Vec<f32>>, TableError> {
            at.map_or(Ok(None), |(i, len)| cell(i).vector(&f[i], len))
        };
        let row = FrameRow {
            frame_index: cell(1).index(&f[1])?,
            timestamp: cell(2).number(&f[2])?,
            state: vector(state_at)?,
            action: vector(action_at)?,
            images: (image_first..image_end).map(|i| cell(i).image_bytes(&f[i])).collect::<Result<_, _>>()?,
            success: success_at.map(|i| cell(i).flag(&f[i])).transpose()?.flatten(),
        };
        out.entry(cell(0).index(&f[0])?).or_default().push(row);
    }
    Ok(out)
}

/// Imports the plan's episodes of `ds` into the wmwatch data set at `out_dir` (created if
/// need be, appended to otherwise; new episodes have no split), saving the manifest after each
/// episode so that an interrupted import leaves a usable data set. `progress` is called after
/// every episode, imported or refused.
pub fn import(
    ds: &LerobotDataset,
    plan: &Plan,
    opts: &ImportOptions,
    out_dir: &Path,
    open_video: VideoOpener,
    mut progress: impl FnMut(&Result<EpisodeReport, EpisodeError>),
) -> Result<ImportSummary, ImportError> {
    let mut out = Dataset::open_or_new(out_dir)?;
    let mut summary = ImportSummary::default();
    let mut importer = Importer::new(ds, plan, opts, open_video);
    for rec in ds.episodes.iter().filter(|e| plan.episodes.binary_search(&e.index).is_ok()) {
        let result = importer.import_episode(rec, &out);
        let result = match result {
            Ok((report, meta)) => {
                let rel = report.file.strip_prefix(out_dir).unwrap_or(&report.file).to_string_lossy().into_owned();
                out.manifest.episodes.push(entry(&meta, rel, report.steps));
                out.save()?;
                Ok(report)
            }
            Err(e) => Err(e),
        };
        progress(&result);
        match result {
            Ok(r) => summary.imported.push(r),
            Err(e) => summary.refused.push(e),
        }
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_lines_name_the_label_and_what_was_skipped() {
        let mut r = EpisodeReport {
            index: 2,
            id: EpisodeId::new("episode_000002").unwrap(),
            rows: 22,
            steps: 21,
            skipped: BTreeMap::from([(SkipReason::NonFinite, 1)]),
            problems: vec!["row 5: NaN".into()],
            label: Label::Nominal,
            fault_mode: "none".into(),
            file: PathBuf::from("episodes/episode_000002.mcap"),
        };
        assert_eq!(
            r.summary_line(),
            "episode      2 -> episode_000002: 22 rows, 21 steps, nominal; skipped 1 non_finite\n    row 5: NaN"
        );
        (r.label, r.fault_mode, r.skipped) = (Label::Failure, "slip".into(), BTreeMap::new());
        assert_eq!(r.summary_line(), "episode      2 -> episode_000002: 22 rows, 21 steps, failure (slip)");
    }
}
