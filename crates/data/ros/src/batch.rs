//! Several bags into one data set (`wmwatch dataset import-rosbag`): each bag's episode id (its
//! name) and label (the same for every bag, or a labels CSV line per bag), all checked before
//! anything is written; and the text summary of one bag's import.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use wmwatch_dataset::{Dataset, Label};
use wmwatch_proto::{EpisodeId, IdError};

use crate::bag::{Bag, BagError};
use crate::import::{EpisodeLabel, ImportReport};

/// Why a label is not one an episode can have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LabelError {
    /// Neither `nominal` nor `failure`.
    #[error("label {label:?}: expected nominal or failure")]
    Label {
        /// The text given.
        label: String,
    },
    /// A nominal bag given a fault mode.
    #[error("a nominal bag has fault_mode none, not {mode:?}")]
    NominalFault {
        /// The fault mode given.
        mode: String,
    },
    /// A fault mode that is not a valid id.
    #[error("fault_mode {mode:?}")]
    FaultMode {
        /// The fault mode given.
        mode: String,
        /// Why.
        source: IdError,
    },
}

/// An episode label from its parts, checked as the episode metadata checks it: a nominal bag's
/// fault mode is `none`, a failure's defaults to `failure`.
pub fn episode_label(
    label: &str,
    fault_mode: Option<&str>,
    fault_onset_step: Option<u64>,
    success: Option<bool>,
) -> Result<EpisodeLabel, LabelError> {
    let label = Label::parse(label).ok_or_else(|| LabelError::Label { label: label.into() })?;
    let fault_mode = match (label, fault_mode) {
        (Label::Nominal, None | Some("none")) => "none".to_string(),
        (Label::Nominal, Some(m)) => return Err(LabelError::NominalFault { mode: m.into() }),
        (Label::Failure, None | Some("none")) => "failure".to_string(),
        (Label::Failure, Some(m)) => {
            EpisodeId::new(m).map_err(|source| LabelError::FaultMode { mode: m.into(), source })?;
            m.to_string()
        }
    };
    Ok(EpisodeLabel { label, fault_mode, fault_onset_step, success })
}

/// A labels CSV row.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelRow {
    /// Its line, from 1.
    pub line: usize,
    /// Its label.
    pub label: EpisodeLabel,
}

/// The columns a labels CSV may have.
pub const LABEL_COLUMNS: [&str; 5] = ["bag", "label", "fault_mode", "fault_onset_step", "success"];

/// Why a labels CSV does not parse; each names the file and the line.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LabelsError {
    /// No header.
    #[error("{}: empty labels CSV", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A column the format does not have.
    #[error("{}: line 1: unknown column {column:?} (columns: {})", path.display(), LABEL_COLUMNS.join(","))]
    UnknownColumn {
        /// The file.
        path: PathBuf,
        /// The column.
        column: String,
    },
    /// The header lacks `bag` or `label`.
    #[error("{}: line 1: the header must name at least the columns bag and label", path.display())]
    MissingColumns {
        /// The file.
        path: PathBuf,
    },
    /// A line with another number of cells than the header.
    #[error("{}: line {line}: {found} cells, the header has {expected}", path.display())]
    Cells {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// Cells found.
        found: usize,
        /// The header's.
        expected: usize,
    },
    /// An empty bag or label cell.
    #[error("{}: line {line}: empty {column}", path.display())]
    EmptyCell {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// `bag` or `label`.
        column: &'static str,
    },
    /// An onset that is not a step number.
    #[error("{}: line {line}: fault_onset_step {value:?}", path.display())]
    Onset {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// The cell.
        value: String,
        /// Why.
        source: std::num::ParseIntError,
    },
    /// A success cell other than `true` or `false`.
    #[error("{}: line {line}: success {value:?}: expected true or false", path.display())]
    Success {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// The cell.
        value: String,
    },
    /// A label that is not one an episode can have.
    #[error("{}: line {line}", path.display())]
    Label {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// Why.
        source: LabelError,
    },
    /// A bag listed twice.
    #[error("{}: line {line}: bag {bag:?} is listed twice", path.display())]
    Twice {
        /// The file.
        path: PathBuf,
        /// The line.
        line: usize,
        /// The bag.
        bag: String,
    },
}

/// Parses a labels CSV `text` read from `path` (`bag,label,fault_mode,fault_onset_step,success`,
/// header first, columns in any order, all but bag and label optional; blank lines and `#`
/// comments skipped; no quoting: the values are ids, numbers and booleans), by bag name.
pub fn parse_labels(path: &Path, text: &str) -> Result<BTreeMap<String, LabelRow>, LabelsError> {
    let path_buf = || path.to_path_buf();
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (_, header) = lines.next().ok_or_else(|| LabelsError::Empty { path: path_buf() })?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if let Some(c) = cols.iter().find(|c| !LABEL_COLUMNS.contains(c)) {
        return Err(LabelsError::UnknownColumn { path: path_buf(), column: c.to_string() });
    }
    if !(cols.contains(&"bag") && cols.contains(&"label")) {
        return Err(LabelsError::MissingColumns { path: path_buf() });
    }
    let mut out = BTreeMap::new();
    for (i, text) in lines {
        let line = i + 1;
        let cells: Vec<&str> = text.split(',').map(str::trim).collect();
        if cells.len() != cols.len() {
            return Err(LabelsError::Cells { path: path_buf(), line, found: cells.len(), expected: cols.len() });
        }
        let get = |c: &str| cols.iter().position(|x| *x == c).map(|i| cells[i]).filter(|v| !v.is_empty());
        let need = |column| get(column).ok_or_else(|| LabelsError::EmptyCell { path: path_buf(), line, column });
        let (bag, label) = (need("bag")?, need("label")?);
        let onset = get("fault_onset_step")
            .map(|v| {
                v.parse::<u64>().map_err(|source| LabelsError::Onset {
                    path: path_buf(),
                    line,
                    value: v.into(),
                    source,
                })
            })
            .transpose()?;
        let success = get("success")
            .map(|v| match v {
                "true" => Ok(true),
                "false" => Ok(false),
                _ => Err(LabelsError::Success { path: path_buf(), line, value: v.into() }),
            })
            .transpose()?;
        let label = episode_label(label, get("fault_mode"), onset, success).map_err(|source| LabelsError::Label {
            path: path_buf(),
            line,
            source,
        })?;
        if out.insert(bag.to_string(), LabelRow { line, label }).is_some() {
            return Err(LabelsError::Twice { path: path_buf(), line, bag: bag.into() });
        }
    }
    Ok(out)
}

/// Why the bags cannot be imported together.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// A bag does not open.
    #[error(transparent)]
    Bag(#[from] BagError),
    /// A bag's name, made an id, is not one.
    #[error("{}: bag name {name:?} as an episode id", path.display())]
    Id {
        /// The bag.
        path: PathBuf,
        /// Its name.
        name: String,
        /// Why.
        source: IdError,
    },
    /// Two bags with the same id.
    #[error("{}: a second bag named {id}", path.display())]
    SameName {
        /// The second bag.
        path: PathBuf,
        /// The id.
        id: EpisodeId,
    },
    /// A bag the labels CSV does not list.
    #[error("{}: bag {name:?} has no line in the labels CSV", path.display())]
    Unlabelled {
        /// The bag.
        path: PathBuf,
        /// Its name.
        name: String,
    },
    /// A bag whose episode the data set holds already.
    #[error("{}: episode {id} is already in {}; remove it there or rename the bag", path.display(), dataset.display())]
    InDataset {
        /// The bag.
        path: PathBuf,
        /// The episode.
        id: EpisodeId,
        /// The data set.
        dataset: PathBuf,
    },
}

/// The episode id of a bag: its name, with characters an id cannot hold turned into `_`.
pub fn episode_id(bag: &Bag) -> Result<EpisodeId, PlanError> {
    let id: String = bag
        .name
        .trim_start_matches(['.', '-'])
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_') { c } else { '_' })
        .collect();
    EpisodeId::new(id.as_str()).map_err(|source| PlanError::Id {
        path: bag.path.clone(),
        name: bag.name.clone(),
        source,
    })
}

/// Opens every bag and gives each its id and label (`labels`' line for it where a labels CSV is
/// given, else `label`), refusing two bags of one id and a bag the CSV does not list. A CSV line
/// of a bag not given is only warned about.
pub fn plan(
    bags: &[PathBuf],
    label: &EpisodeLabel,
    labels: Option<&BTreeMap<String, LabelRow>>,
) -> Result<Vec<(Bag, EpisodeId, EpisodeLabel)>, PlanError> {
    let mut jobs = Vec::new();
    let mut seen = BTreeSet::new();
    for path in bags {
        let bag = Bag::open(path)?;
        let id = episode_id(&bag)?;
        if !seen.insert(id.clone()) {
            return Err(PlanError::SameName { path: path.clone(), id });
        }
        let label = match labels {
            Some(rows) => match rows.get(&bag.name) {
                Some(r) => r.label.clone(),
                None => return Err(PlanError::Unlabelled { path: path.clone(), name: bag.name.clone() }),
            },
            None => label.clone(),
        };
        jobs.push((bag, id, label));
    }
    for (name, row) in labels.into_iter().flatten() {
        if !jobs.iter().any(|(b, _, _)| &b.name == name) {
            tracing::warn!("labels CSV line {}: bag {name:?} is not among the bags given", row.line);
        }
    }
    Ok(jobs)
}

/// Refuses a bag of `jobs` whose episode `ds` holds already.
pub fn check_new(jobs: &[(Bag, EpisodeId, EpisodeLabel)], ds: &Dataset) -> Result<(), PlanError> {
    for (bag, id, _) in jobs {
        if ds.manifest.episodes.iter().any(|e| e.id == id.as_str()) {
            return Err(PlanError::InDataset { path: bag.path.clone(), id: id.clone(), dataset: ds.dir().into() });
        }
    }
    Ok(())
}

/// The summary of one bag's import, several lines: steps, file (relative to the data set
/// folder `dir`), per topic the messages used and skipped (with the first errors) and a camera's
/// change of resolution, the gaps and any file cut short.
pub fn summary(r: &ImportReport, dir: &Path) -> String {
    let rel = r.file.strip_prefix(dir).unwrap_or(&r.file);
    let mut s = format!(
        "{}: {} steps ({:.2} s from t0) -> {}; {} steps skipped in gaps",
        r.bag,
        r.steps,
        r.duration_s,
        rel.display(),
        r.gap_steps
    );
    for t in &r.topics {
        s.push_str(&format!("\n  {:<32} {:>7} messages {:>7} used", t.topic, t.messages, t.used));
        if t.bad() > 0 {
            let reasons: Vec<String> = t.skipped.iter().map(|(k, v)| format!("{k} {v}")).collect();
            s.push_str(&format!(", {} skipped ({})", t.bad(), reasons.join(", ")));
            for e in &t.first_errors {
                s.push_str(&format!("\n    {e}"));
            }
        }
        if let Some(c) = &t.resolution_change {
            s.push_str(&format!(
                "\n    {}: resolution changed at message {} from {}x{} to {}x{} ({} of {} messages at another size \
                 than the first; all resized to {}x{})",
                t.topic,
                c.index,
                c.first.0,
                c.first.1,
                c.to.0,
                c.to.1,
                c.messages,
                t.messages,
                r.meta.image_width,
                r.meta.image_height
            ));
        }
    }
    if r.other_messages > 0 {
        s.push_str(&format!("\n  {:<32} {:>7} messages (other topics, ignored)", "", r.other_messages));
    }
    for g in &r.gaps {
        s.push_str(&format!(
            "\n  gap: {} has no message within the max gap at {:.3}..{:.3} s after t0 (steps {}..={}, {} skipped)",
            g.topic,
            g.from_s,
            g.to_s,
            g.first_step,
            g.last_step,
            g.last_step - g.first_step + 1
        ));
    }
    for c in &r.cut_short {
        s.push_str(&format!("\n  {c}"));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An error with its causes, as the CLI prints it.
    fn chain(e: &dyn std::error::Error) -> String {
        let mut s = e.to_string();
        let mut cause = e.source();
        while let Some(c) = cause {
            s.push_str(&format!(": {c}"));
            cause = c.source();
        }
        s
    }

    #[test]
    fn labels_csv_parses_or_names_the_line() {
        let p = Path::new("labels.csv");
        let rows = parse_labels(
            p,
            "bag,label,fault_mode,fault_onset_step,success\nrun-1,nominal,,,true\nrun-2,failure,slip,12,false\n",
        )
        .unwrap();
        assert_eq!(rows["run-1"].label.fault_mode, "none");
        let r2 = &rows["run-2"].label;
        assert_eq!(
            (r2.label, r2.fault_mode.as_str(), r2.fault_onset_step, r2.success),
            (Label::Failure, "slip", Some(12), Some(false))
        );
        assert_eq!(rows["run-2"].line, 3);
        let rows = parse_labels(p, "label,bag\nfailure,run-3\n").unwrap();
        assert_eq!(rows["run-3"].label.fault_mode, "failure");
        for (text, want) in [
            ("", "labels.csv: empty labels CSV"),
            ("bag,label,colour\n", "unknown column \"colour\""),
            ("bag\n", "at least the columns bag and label"),
            ("bag,label\nrun-1,ok\n", "line 2: label \"ok\""),
            ("bag,label\nrun-1\n", "line 2: 1 cells"),
            ("bag,label\n,nominal\n", "line 2: empty bag"),
            ("bag,label,fault_mode\nrun-1,nominal,slip\n", "line 2: a nominal bag has fault_mode none"),
            ("bag,label\nrun-1,nominal\nrun-1,failure\n", "line 3: bag \"run-1\" is listed twice"),
            ("bag,label,success\nrun-1,nominal,yes\n", "success \"yes\""),
            ("bag,label,fault_onset_step\nrun-1,failure,-3\n", "line 2: fault_onset_step \"-3\": invalid digit"),
            ("bag,label,fault_mode\nrun-1,failure,bad mode\n", "line 2: fault_mode \"bad mode\""),
        ] {
            let e = chain(&parse_labels(p, text).unwrap_err());
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn each_bag_gets_its_id_and_label_or_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let bag = |name: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, b"").unwrap();
            path
        };
        let (a, b) = (bag("run 1.mcap"), bag(".run-2.mcap"));
        let nominal = episode_label("nominal", None, None, Some(true)).unwrap();
        let jobs = plan(&[a.clone(), b.clone()], &nominal, None).unwrap();
        let ids: Vec<&str> = jobs.iter().map(|(_, id, _)| id.as_str()).collect();
        assert_eq!(ids, ["run_1", "run-2"]);
        assert!(jobs.iter().all(|(_, _, l)| *l == nominal));

        let csv = parse_labels(Path::new("l.csv"), "bag,label,fault_onset_step\nrun 1,failure,4\n").unwrap();
        let jobs = plan(std::slice::from_ref(&a), &nominal, Some(&csv)).unwrap();
        assert_eq!((jobs[0].2.label, jobs[0].2.fault_onset_step), (Label::Failure, Some(4)));
        let e = plan(&[a.clone(), b.clone()], &nominal, Some(&csv)).unwrap_err();
        assert!(matches!(&e, PlanError::Unlabelled { name, .. } if name == ".run-2"), "{e}");
        let e = plan(&[a.clone(), a.clone()], &nominal, None).unwrap_err();
        assert!(e.to_string().ends_with("a second bag named run_1"), "{e}");

        let mut ds = Dataset::new(&dir.path().join("ds"));
        check_new(&plan(&[a.clone(), b.clone()], &nominal, None).unwrap(), &ds).unwrap();
        ds.manifest.episodes.push(wmwatch_dataset::EpisodeEntry {
            id: "run-2".into(),
            file: "episodes/run-2.mcap".into(),
            label: Label::Nominal,
            fault_mode: "none".into(),
            fault_onset_step: None,
            first_evidence_step: None,
            split: None,
            steps: 1,
            fps: 10.0,
            seed: None,
            success: None,
        });
        let e = check_new(&plan(&[a, b], &nominal, None).unwrap(), &ds).unwrap_err();
        assert!(e.to_string().contains("episode run-2 is already in"), "{e}");
    }

    #[test]
    fn flag_labels_are_checked_as_metadata() {
        let l = episode_label("failure", Some("none"), Some(3), None).unwrap();
        assert_eq!((l.fault_mode.as_str(), l.fault_onset_step), ("failure", Some(3)));
        assert_eq!(
            episode_label("nominal", Some("slip"), None, None),
            Err(LabelError::NominalFault { mode: "slip".into() })
        );
        assert!(matches!(episode_label("ok", None, None, None), Err(LabelError::Label { .. })));
    }
}
