//! The episode index: which episodes a data set has, how long each is, and where its table
//! rows and video frames are.
//!
//! - v2.x: `meta/episodes.jsonl`, one JSON object per line (`episode_index`, `tasks`,
//!   `length`); episode i's rows are the whole file `data_path(i)`, its frames the whole video
//!   `video_path(key, i)`, starting at time 0.
//! - v3.0: `meta/episodes/chunk-XXX/file-YYY.parquet`, one row per episode: `episode_index`,
//!   `length`, `tasks`, `data/chunk_index`, `data/file_index`, `dataset_from_index`,
//!   `dataset_to_index` (the episode's rows, by the global `index` column) and per video key
//!   `videos/<key>/chunk_index`, `file_index`, `from_timestamp`, `to_timestamp` (the
//!   episode's span inside a video holding several episodes back to back).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::info::{Info, Version};
use crate::table::{CellReader, Table, TableError};

/// Path of the v2.x episode list.
pub const EPISODES_JSONL: &str = "meta/episodes.jsonl";
/// Folder of the v3.0 episode tables.
pub const EPISODES_DIR: &str = "meta/episodes";

/// Where one camera's frames of an episode are.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoLocation {
    /// The mp4, relative to the data set folder.
    pub file: PathBuf,
    /// Video time of the episode's first frame, seconds (0 in v2.x).
    pub from_timestamp: f64,
    /// Video time where the episode ends, seconds, if recorded.
    pub to_timestamp: Option<f64>,
}

/// One episode of the index.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    /// `episode_index`.
    pub index: u64,
    /// Rows (frames) in the episode.
    pub length: u64,
    /// Task descriptions.
    pub tasks: Vec<String>,
    /// The parquet file holding its rows, relative to the data set folder.
    pub data_file: PathBuf,
    /// v3.0: its rows' global `index` range `[from, to)`.
    pub index_range: Option<(u64, u64)>,
    /// Video key -> where its frames are.
    pub videos: BTreeMap<String, VideoLocation>,
}

/// Why the episode index could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodesError {
    /// The index file or folder does not exist.
    #[error("{}: not found (a LeRobot {version} data set lists its episodes there)", file.display())]
    Missing {
        /// The file or folder.
        file: PathBuf,
        /// The data set's version.
        version: &'static str,
    },
    /// It could not be read.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A line of `episodes.jsonl` is not a valid episode record.
    #[error("{}: line {line}: {reason}", file.display())]
    Line {
        /// The file.
        file: PathBuf,
        /// Line number (1-based).
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A v3.0 episode table could not be read.
    #[error(transparent)]
    Table(#[from] TableError),
    /// A path template could not be filled.
    #[error("{}: {field}: {reason}", file.display())]
    Template {
        /// info.json.
        file: PathBuf,
        /// `data_path` or `video_path`.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Two records have the same `episode_index`.
    #[error("{}: episode_index {index} appears twice", file.display())]
    Duplicate {
        /// The file.
        file: PathBuf,
        /// The index.
        index: u64,
    },
}

#[derive(serde::Deserialize)]
struct JsonlEpisode {
    episode_index: u64,
    #[serde(default)]
    tasks: Vec<String>,
    length: u64,
}

/// Reads the episode index of the data set in `root`, sorted by `episode_index`.
pub fn read_episodes(root: &Path, info: &Info) -> Result<Vec<EpisodeRecord>, EpisodesError> {
    let mut episodes = match info.version {
        Version::V2_0 | Version::V2_1 => read_jsonl(root, info)?,
        Version::V3_0 => read_v3(root, info)?,
    };
    episodes.sort_by_key(|e| e.index);
    Ok(episodes)
}

fn video_keys(info: &Info) -> Vec<&str> {
    info.features.iter().filter(|(_, f)| f.dtype == "video").map(|(k, _)| k.as_str()).collect()
}

fn template<'a>(info: &'a Info, field: &'static str) -> impl Fn(String) -> EpisodesError + 'a {
    move |reason| EpisodesError::Template { file: info.file.clone(), field, reason }
}

fn read_jsonl(root: &Path, info: &Info) -> Result<Vec<EpisodeRecord>, EpisodesError> {
    let file = root.join(EPISODES_JSONL);
    let text = match std::fs::read_to_string(&file) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(EpisodesError::Missing { file, version: info.version.as_str() });
        }
        Err(source) => return Err(EpisodesError::Io { file, source }),
    };
    let mut seen = BTreeSet::new();
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let e: JsonlEpisode = serde_json::from_str(line).map_err(|err| EpisodesError::Line {
            file: file.clone(),
            line: i + 1,
            reason: err.to_string(),
        })?;
        if !seen.insert(e.episode_index) {
            return Err(EpisodesError::Duplicate { file, index: e.episode_index });
        }
        let data_file = info.data_file(e.episode_index, 0, 0).map_err(template(info, "data_path"))?;
        let mut videos = BTreeMap::new();
        for key in video_keys(info) {
            if let Some(path) = info.video_file(key, e.episode_index, 0, 0) {
                let path = path.map_err(template(info, "video_path"))?;
                videos.insert(key.to_string(), VideoLocation { file: path, from_timestamp: 0.0, to_timestamp: None });
            }
        }
        out.push(EpisodeRecord {
            index: e.episode_index,
            length: e.length,
            tasks: e.tasks,
            data_file,
            index_range: None,
            videos,
        });
    }
    Ok(out)
}

/// Every `*.parquet` under `dir`, sorted.
fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>, EpisodesError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let io = |source| EpisodesError::Io { file: d.clone(), source };
        for entry in std::fs::read_dir(&d).map_err(io)? {
            let path = entry.map_err(io)?.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|x| x == "parquet") {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

fn read_v3(root: &Path, info: &Info) -> Result<Vec<EpisodeRecord>, EpisodesError> {
    let dir = root.join(EPISODES_DIR);
    if !dir.is_dir() {
        return Err(EpisodesError::Missing { file: dir, version: info.version.as_str() });
    }
    let keys = video_keys(info);
    let mut columns: Vec<String> =
        ["episode_index", "length", "data/chunk_index", "data/file_index", "dataset_from_index", "dataset_to_index"]
            .map(String::from)
            .to_vec();
    for k in &keys {
        for c in ["chunk_index", "file_index", "from_timestamp"] {
            columns.push(format!("videos/{k}/{c}"));
        }
    }
    let mut seen = BTreeSet::new();
    let mut out = Vec::new();
    let files = parquet_files(&dir)?;
    if files.is_empty() {
        return Err(EpisodesError::Missing {
            file: dir.join("chunk-000/file-000.parquet"),
            version: info.version.as_str(),
        });
    }
    for file in files {
        let table = Table::open(&file)?;
        // Optional columns: read when present.
        let mut cols: Vec<&str> = columns.iter().map(String::as_str).collect();
        if table.has("tasks") {
            cols.push("tasks");
        }
        let to_cols: Vec<String> = keys.iter().map(|k| format!("videos/{k}/to_timestamp")).collect();
        cols.extend(to_cols.iter().filter(|c| table.has(c)).map(String::as_str));
        for cells in table.rows(&cols)? {
            // The cell of column `name`, if it was asked for (optional columns may not be).
            let cell = |name: &str| {
                let i = cols.iter().position(|c| *c == name)?;
                Some((CellReader { file: &file, column: cols[i], row: cells.row }, &cells.fields[i]))
            };
            let index_of = |name: &str| {
                let (r, f) = cell(name).expect("a required column, asked for above");
                r.index(f)
            };
            let index = index_of("episode_index")?;
            if !seen.insert(index) {
                return Err(EpisodesError::Duplicate { file: file.clone(), index });
            }
            let data_file = info
                .data_file(index, index_of("data/chunk_index")?, index_of("data/file_index")?)
                .map_err(template(info, "data_path"))?;
            let mut videos = BTreeMap::new();
            for k in &keys {
                let (chunk, file_index) =
                    (index_of(&format!("videos/{k}/chunk_index"))?, index_of(&format!("videos/{k}/file_index"))?);
                let (r, f) = cell(&format!("videos/{k}/from_timestamp")).expect("a required column, asked for above");
                let from = r.number(f)?;
                let to = cell(&format!("videos/{k}/to_timestamp")).map(|(r, f)| r.number(f)).transpose()?;
                if let Some(path) = info.video_file(k, index, chunk, file_index) {
                    let path = path.map_err(template(info, "video_path"))?;
                    videos.insert(k.to_string(), VideoLocation { file: path, from_timestamp: from, to_timestamp: to });
                }
            }
            let tasks = cell("tasks").map(|(r, f)| r.strings(f)).transpose()?.unwrap_or_default();
            out.push(EpisodeRecord {
                index,
                length: index_of("length")?,
                tasks,
                data_file,
                index_range: Some((index_of("dataset_from_index")?, index_of("dataset_to_index")?)),
                videos,
            });
        }
    }
    Ok(out)
}

/// Parses an episode selection: comma-separated indices and inclusive ranges, `0,3,5-9`.
pub fn parse_selection(s: &str) -> Result<BTreeSet<u64>, String> {
    let mut out = BTreeSet::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num =
            |t: &str| t.trim().parse::<u64>().map_err(|_| format!("{part:?} is not an episode index or a range A-B"));
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(format!("range {part:?} runs backwards"));
                }
                out.extend(a..=b);
            }
            None => {
                out.insert(num(part)?);
            }
        }
    }
    if out.is_empty() {
        return Err(format!("{s:?} selects no episodes"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test
    use super::*;

    #[test]
    fn selections_parse_or_say_why() {
        assert_eq!(parse_selection("0,3,5-7").unwrap().into_iter().collect::<Vec<_>>(), vec![0, 3, 5, 6, 7]);
        assert!(parse_selection("4-2").unwrap_err().contains("backwards"));
        assert!(parse_selection("x").unwrap_err().contains("\"x\""));
        assert!(parse_selection(",").is_err());
    }

    #[test]
    fn v21_jsonl_gives_one_file_per_episode() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("meta")).unwrap();
        let info = r#"{"codebase_version": "v2.1", "fps": 10, "chunks_size": 1000,
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            "features": {"observation.images.top": {"dtype": "video", "shape": [8, 8, 3]}}}"#;
        std::fs::write(dir.path().join("meta/info.json"), info).unwrap();
        std::fs::write(
            dir.path().join(EPISODES_JSONL),
            "{\"episode_index\": 1, \"tasks\": [\"b\"], \"length\": 7}\n{\"episode_index\": 0, \"tasks\": [\"a\"], \"length\": 5}\n",
        )
        .unwrap();
        let info = Info::open(dir.path()).unwrap();
        let eps = read_episodes(dir.path(), &info).unwrap();
        assert_eq!(eps.iter().map(|e| (e.index, e.length)).collect::<Vec<_>>(), vec![(0, 5), (1, 7)]);
        assert_eq!(eps[1].data_file, PathBuf::from("data/chunk-000/episode_000001.parquet"));
        assert_eq!(
            eps[1].videos["observation.images.top"].file,
            PathBuf::from("videos/chunk-000/observation.images.top/episode_000001.mp4")
        );
        std::fs::write(dir.path().join(EPISODES_JSONL), "{\"episode_index\": 0}\n").unwrap();
        let e = read_episodes(dir.path(), &info).unwrap_err().to_string();
        assert!(e.contains("episodes.jsonl: line 1:") && e.contains("length"), "{e}");
    }
}
