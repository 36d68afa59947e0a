//! Replay of recordings: an episode file, or every episode of a data set (optionally one
//! split), in order, as one robot stream.
//!
//! Bad input never stops a replay: an episode that cannot be opened, a step that is malformed
//! (wrong image size, NaN in a state, corrupt message) and the tail of a truncated file are
//! each reported as one dropped input naming the file, channel and message index; the replay
//! goes on with the next step or episode.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use wmwatch_dataset::{Dataset, EpisodeError, EpisodeReader, Split, Step};
use wmwatch_proto::EpisodeId;
use wmwatch_proto::shm::{FrameShape, FrameWriter, write_bytes};
use wmwatch_shm::frames::FrameMeta;

use crate::source::{BoxError, FrameSource, SourceError};

/// Why a replay cannot start.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The data set's manifest is unreadable.
    #[error(transparent)]
    Dataset(#[from] wmwatch_dataset::DatasetError),
    /// No episode to replay.
    #[error("{}: no episodes to replay{}", path.display(), split.map(|s| format!(" in split {}", s.as_str())).unwrap_or_default())]
    Empty {
        /// The path.
        path: PathBuf,
        /// The split asked for.
        split: Option<Split>,
    },
    /// No episode could be opened to learn the frame shape.
    #[error("{}: none of the episodes can be read; first error: {first}", path.display())]
    Unreadable {
        /// The path.
        path: PathBuf,
        /// The first episode's error.
        first: EpisodeError,
    },
}

/// Frames from recorded episodes.
#[derive(Debug)]
pub struct ReplaySource {
    files: Vec<PathBuf>,
    next_file: usize,
    repeat: bool,
    shape: FrameShape,
    fps: f64,
    current: Option<(EpisodeId, VecDeque<Result<Step, EpisodeError>>)>,
    pass: u64,
}

/// Episode files of a path: the file itself, a data set's manifest (one split or all), or
/// every `*.mcap` under `episodes/` or the folder itself.
pub fn episode_files(path: &Path, split: Option<Split>) -> Result<Vec<PathBuf>, ReplayError> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if path.join(wmwatch_dataset::manifest::MANIFEST_FILE).exists() {
        let ds = Dataset::open(path)?;
        return Ok(ds
            .manifest
            .episodes
            .iter()
            .filter(|e| split.is_none() || e.split == split)
            .map(|e| ds.path_of(e))
            .collect());
    }
    let dir = if path.join(wmwatch_dataset::manifest::EPISODES_DIR).is_dir() {
        path.join("episodes")
    } else {
        path.to_path_buf()
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|source| wmwatch_dataset::DatasetError::Io { file: dir.clone(), source })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    Ok(files)
}

/// The frame shape an episode's metadata describes.
fn shape_of(m: &wmwatch_dataset::EpisodeMeta) -> FrameShape {
    FrameShape {
        views: m.cameras.len() as u32,
        height: m.image_height,
        width: m.image_width,
        state_dim: m.state_dim,
        action_dim: m.action_dim,
    }
}

impl ReplaySource {
    /// Opens a replay; the frame shape and rate come from the first readable episode.
    pub fn open(path: &Path, split: Option<Split>, repeat: bool) -> Result<Self, BoxError> {
        let files = episode_files(path, split)?;
        if files.is_empty() {
            return Err(ReplayError::Empty { path: path.to_path_buf(), split }.into());
        }
        let mut first_err = None;
        for f in &files {
            match EpisodeReader::open(f) {
                Ok(r) => {
                    let m = r.meta();
                    let shape = shape_of(m);
                    return Ok(Self { files, next_file: 0, repeat, shape, fps: m.fps, current: None, pass: 0 });
                }
                Err(e) => {
                    first_err.get_or_insert(e);
                }
            }
        }
        Err(ReplayError::Unreadable { path: path.to_path_buf(), first: first_err.expect("files is not empty") }.into())
    }

    /// Loads the next episode; `Ok(false)` at the end.
    fn advance(&mut self) -> Result<bool, SourceError> {
        if self.next_file == self.files.len() {
            if !self.repeat {
                return Ok(false);
            }
            self.next_file = 0;
            self.pass += 1;
        }
        let file = self.files[self.next_file].clone();
        self.next_file += 1;
        let reader =
            EpisodeReader::open(&file).map_err(|e| SourceError::BadInput { reason: e.reason(), source: e.into() })?;
        let m = reader.meta();
        let shape = shape_of(m);
        if shape != self.shape {
            return Err(SourceError::BadInput {
                reason: "shape_mismatch",
                source: format!(
                    "{}: episode shape {shape:?} differs from the replay's {:?}; skipped",
                    file.display(),
                    self.shape
                )
                .into(),
            });
        }
        // A repeated pass gets fresh episode ids so that downstream state resets.
        let id = if self.pass == 0 { m.episode_id.clone() } else { suffixed(&m.episode_id, self.pass) };
        let steps: VecDeque<_> = reader.steps().collect();
        self.current = Some((id, steps));
        Ok(true)
    }
}

fn suffixed(id: &EpisodeId, pass: u64) -> EpisodeId {
    EpisodeId::suffixed(id.as_str(), &format!(".r{pass}")).expect("an id plus a suffix of valid characters")
}

impl FrameSource for ReplaySource {
    fn shape(&self) -> FrameShape {
        self.shape
    }

    fn native_fps(&self) -> f64 {
        self.fps
    }

    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        loop {
            let next = self.current.as_mut().and_then(|(id, steps)| steps.pop_front().map(|s| (id.clone(), s)));
            match next {
                Some((episode, Ok(step))) => {
                    for (v, img) in step.images.iter().enumerate() {
                        write_bytes(out.view_mut(v), img);
                    }
                    out.write_vectors(&step.state, &step.action);
                    return Ok(Some(FrameMeta {
                        episode,
                        step: step.index,
                        capture_time_ns: wmwatch_runtime::unix_time_ns(),
                    }));
                }
                Some((_, Err(e))) => return Err(SourceError::BadInput { reason: e.reason(), source: e.into() }),
                None => {
                    if !self.advance()? {
                        return Ok(None);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::mem::MaybeUninit;

    use wmwatch_dataset::{EpisodeMeta, EpisodeWriter, ImageEncoding, Label};

    use super::*;

    fn write_episode(path: &Path, id: &str, steps: u64) {
        let meta = EpisodeMeta {
            episode_id: id.parse().unwrap(),
            label: Label::Nominal,
            fault_mode: "none".into(),
            fault_onset_step: None,
            fault_strength: None,
            first_evidence_step: None,
            start_delay_steps: None,
            pace: None,
            seed: None,
            fps: 10.0,
            cameras: vec!["top".parse().unwrap()],
            image_width: 16,
            image_height: 16,
            state_dim: 2,
            action_dim: 2,
            success: None,
            robot: None,
            source: None,
        };
        let mut w = EpisodeWriter::create(path, &meta, ImageEncoding::Raw).unwrap();
        for s in 0..steps {
            w.write_step(s * 100_000_000, &[&vec![s as u8; 16 * 16 * 3]], &[s as f32, 0.0], &[0.0, 0.0]).unwrap();
        }
        w.finish().unwrap();
    }

    /// A folder with a good episode, a truncated one and a file that is not MCAP: the replay
    /// gives every readable step, reports the two bad inputs with their reasons, and goes on.
    #[test]
    fn corrupt_and_truncated_files_are_reported_and_skipped() {
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-replay-").tempdir().unwrap();
        let dir = scratch_dir.path().to_path_buf();
        write_episode(&dir.join("a-good.mcap"), "a-good", 5);
        write_episode(&dir.join("b-cut.mcap"), "b-cut", 2000);
        let bytes = std::fs::read(dir.join("b-cut.mcap")).unwrap();
        std::fs::write(dir.join("b-cut.mcap"), &bytes[..bytes.len() / 2]).unwrap();
        std::fs::write(dir.join("c-junk.mcap"), b"not an mcap file at all").unwrap();
        write_episode(&dir.join("d-good.mcap"), "d-good", 3);

        let mut src = ReplaySource::open(&dir, None, false).unwrap();
        assert_eq!(src.shape(), FrameShape { views: 1, height: 16, width: 16, state_dim: 2, action_dim: 2 });
        let mut buf = vec![MaybeUninit::<u8>::uninit(); src.shape().payload_len()];
        let (mut frames, mut errors) = (Vec::new(), Vec::new());
        loop {
            match src.fill(&mut FrameWriter::new(src.shape(), &mut buf)) {
                Ok(Some(m)) => frames.push((m.episode.to_string(), m.step)),
                Ok(None) => break,
                Err(SourceError::BadInput { reason, source }) => errors.push((reason, source.to_string())),
                Err(SourceError::Fatal { source }) => panic!("{source}"),
            }
        }
        let per = |id: &str| frames.iter().filter(|f| f.0 == id).count();
        assert_eq!((per("a-good"), per("d-good")), (5, 3));
        assert!(per("b-cut") > 100 && per("b-cut") < 2000, "{} steps of the cut file", per("b-cut"));
        let reasons: Vec<&str> = errors.iter().map(|e| e.0).collect();
        assert_eq!(reasons, vec!["truncated", "not_mcap"], "{errors:?}");
        assert!(errors[0].1.contains("b-cut.mcap") && errors[1].1.contains("c-junk.mcap"), "{errors:?}");
    }
}
