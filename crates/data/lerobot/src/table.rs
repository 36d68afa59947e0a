//! Parquet tables through the `parquet` crate's record API (no arrow): opening a file,
//! reading the named columns of every row, and turning cells into numbers, vectors and bytes
//! with errors that name the file, the column and the row.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::{Field, Row};
use parquet::schema::types::Type;

/// Why a parquet table could not be read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TableError {
    /// The file does not exist.
    #[error("{}: not found", file.display())]
    Missing {
        /// The file.
        file: PathBuf,
    },
    /// The file could not be opened.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not parquet, or is corrupt.
    #[error("{}: {source}", file.display())]
    Parquet {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: parquet::errors::ParquetError,
    },
    /// A column the import needs is not in the file.
    #[error("{}: no column {column:?} (the file has: {have})", file.display())]
    MissingColumn {
        /// The file.
        file: PathBuf,
        /// The column.
        column: String,
        /// The columns it has, comma-separated.
        have: String,
    },
    /// A cell has another type than the column's feature declares.
    #[error("{}: column {column:?}, row {row}: expected {expected}, found {found}", file.display())]
    Type {
        /// The file.
        file: PathBuf,
        /// The column.
        column: String,
        /// Row in the file (0-based).
        row: u64,
        /// What was expected.
        expected: &'static str,
        /// What the cell holds.
        found: String,
    },
    /// A vector cell has another length than `meta/info.json` declares.
    #[error(
        "{}: column {column:?}, row {row}: {found} values, but meta/info.json declares shape [{expected}]",
        file.display()
    )]
    Shape {
        /// The file.
        file: PathBuf,
        /// The column.
        column: String,
        /// Row in the file (0-based).
        row: u64,
        /// Length declared by info.json.
        expected: usize,
        /// Length found.
        found: usize,
    },
}

/// An open parquet file.
pub struct Table {
    file: PathBuf,
    reader: SerializedFileReader<File>,
}

impl std::fmt::Debug for Table {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Table").field("file", &self.file).finish()
    }
}

impl Table {
    /// Opens `file` (its footer and schema; rows are read on demand).
    pub fn open(file: &Path) -> Result<Self, TableError> {
        let f = match File::open(file) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(TableError::Missing { file: file.to_path_buf() });
            }
            Err(source) => return Err(TableError::Io { file: file.to_path_buf(), source }),
        };
        let reader =
            SerializedFileReader::new(f).map_err(|source| TableError::Parquet { file: file.to_path_buf(), source })?;
        Ok(Self { file: file.to_path_buf(), reader })
    }

    /// The file.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// Rows in the file.
    pub fn num_rows(&self) -> u64 {
        u64::try_from(self.reader.metadata().file_metadata().num_rows()).unwrap_or(0)
    }

    fn fields(&self) -> &[Arc<Type>] {
        self.reader.metadata().file_metadata().schema().get_fields()
    }

    /// Top-level column names.
    pub fn column_names(&self) -> Vec<String> {
        self.fields().iter().map(|f| f.name().to_string()).collect()
    }

    /// Whether the file has a top-level column `name`.
    pub fn has(&self, name: &str) -> bool {
        self.fields().iter().any(|f| f.name() == name)
    }

    /// Reads every row's `columns` (top-level names, in that order), in file order.
    pub fn rows(&self, columns: &[&str]) -> Result<Vec<Cells>, TableError> {
        let mut picked = Vec::with_capacity(columns.len());
        for c in columns {
            let f = self.fields().iter().find(|f| f.name() == *c).ok_or_else(|| TableError::MissingColumn {
                file: self.file.clone(),
                column: (*c).to_string(),
                have: self.column_names().join(", "),
            })?;
            picked.push(Arc::clone(f));
        }
        let parquet = |source| TableError::Parquet { file: self.file.clone(), source };
        let root = self.reader.metadata().file_metadata().schema();
        let projection = Type::group_type_builder(root.name()).with_fields(picked).build().map_err(parquet)?;
        let iter = self.reader.get_row_iter(Some(projection)).map_err(parquet)?;
        let mut out = Vec::with_capacity(self.num_rows() as usize);
        for (i, row) in iter.enumerate() {
            let row = row.map_err(parquet)?;
            out.push(Cells { row: i as u64, fields: row.into_columns().into_iter().map(|(_, f)| f).collect() });
        }
        Ok(out)
    }
}

/// One row's cells, in the order of the columns asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct Cells {
    /// Row index in the file (0-based).
    pub row: u64,
    /// The cells.
    pub fields: Vec<Field>,
}

/// Reads cells with errors naming the file, column and row.
#[derive(Debug, Clone, Copy)]
pub struct CellReader<'a> {
    /// The file.
    pub file: &'a Path,
    /// The column.
    pub column: &'a str,
    /// The row.
    pub row: u64,
}

/// The type name of a cell, for error messages.
pub fn kind(f: &Field) -> String {
    match f {
        Field::Null => "null".into(),
        Field::Bool(_) => "a bool".into(),
        Field::Str(_) => "a string".into(),
        Field::Bytes(_) => "bytes".into(),
        Field::ListInternal(l) => format!("a list of {}", l.len()),
        Field::Group(_) => "a struct".into(),
        Field::MapInternal(_) => "a map".into(),
        f if as_f64(f).is_some() => "a number".into(),
        _ => "another type".into(),
    }
}

/// A numeric cell as f64 (None for non-numbers).
pub fn as_f64(f: &Field) -> Option<f64> {
    Some(match *f {
        Field::Byte(v) => v.into(),
        Field::Short(v) => v.into(),
        Field::Int(v) => v.into(),
        Field::Long(v) => v as f64,
        Field::UByte(v) => v.into(),
        Field::UShort(v) => v.into(),
        Field::UInt(v) => v.into(),
        Field::ULong(v) => v as f64,
        Field::Float16(v) => f64::from(v),
        Field::Float(v) => v.into(),
        Field::Double(v) => v,
        _ => return None,
    })
}

impl CellReader<'_> {
    fn type_error(&self, expected: &'static str, found: &Field) -> TableError {
        TableError::Type {
            file: self.file.to_path_buf(),
            column: self.column.to_string(),
            row: self.row,
            expected,
            found: kind(found),
        }
    }

    /// A non-negative integer cell.
    pub fn index(&self, f: &Field) -> Result<u64, TableError> {
        let v = match *f {
            Field::Long(v) => u64::try_from(v).ok(),
            Field::Int(v) => u64::try_from(v).ok(),
            Field::ULong(v) => Some(v),
            Field::UInt(v) => Some(v.into()),
            Field::Short(v) => u64::try_from(v).ok(),
            Field::UShort(v) => Some(v.into()),
            _ => None,
        };
        v.ok_or_else(|| self.type_error("a non-negative integer", f))
    }

    /// A number cell (NaN passes through; the caller decides).
    pub fn number(&self, f: &Field) -> Result<f64, TableError> {
        as_f64(f).ok_or_else(|| self.type_error("a number", f))
    }

    /// A vector of `expected` numbers (a list, or a bare number when `expected` is 1); `null`
    /// elements become NaN. `Ok(None)` for a null cell.
    pub fn vector(&self, f: &Field, expected: usize) -> Result<Option<Vec<f32>>, TableError> {
        let values: Vec<f32> = match f {
            Field::Null => return Ok(None),
            Field::ListInternal(list) => list
                .elements()
                .iter()
                .map(|e| match e {
                    Field::Null => Ok(f32::NAN),
                    e => as_f64(e).map(|v| v as f32).ok_or_else(|| self.type_error("a list of numbers", e)),
                })
                .collect::<Result<_, _>>()?,
            f => match as_f64(f) {
                Some(v) => vec![v as f32],
                None => return Err(self.type_error("a list of numbers", f)),
            },
        };
        if values.len() != expected {
            return Err(TableError::Shape {
                file: self.file.to_path_buf(),
                column: self.column.to_string(),
                row: self.row,
                expected,
                found: values.len(),
            });
        }
        Ok(Some(values))
    }

    /// A list of strings (`tasks`); a null cell is empty.
    pub fn strings(&self, f: &Field) -> Result<Vec<String>, TableError> {
        match f {
            Field::Null => Ok(Vec::new()),
            Field::Str(s) => Ok(vec![s.clone()]),
            Field::ListInternal(list) => list
                .elements()
                .iter()
                .map(|e| match e {
                    Field::Str(s) => Ok(s.clone()),
                    e => Err(self.type_error("a list of strings", e)),
                })
                .collect(),
            f => Err(self.type_error("a list of strings", f)),
        }
    }

    /// An optional bool (`next.success`).
    pub fn flag(&self, f: &Field) -> Result<Option<bool>, TableError> {
        match f {
            Field::Null => Ok(None),
            Field::Bool(b) => Ok(Some(*b)),
            Field::ListInternal(l) if l.len() == 1 => self.flag(&l.elements()[0]),
            f => Err(self.type_error("a bool", f)),
        }
    }

    /// The bytes of a Hugging Face `Image` cell, a struct `{bytes, path}`; an image stored
    /// only as a path is an error naming the path.
    pub fn image_bytes(&self, f: &Field) -> Result<Option<Vec<u8>>, TableError> {
        let Field::Group(row) = f else {
            return match f {
                Field::Null => Ok(None),
                Field::Bytes(b) => Ok(Some(b.data().to_vec())),
                f => Err(self.type_error("an image struct {bytes, path}", f)),
            };
        };
        let get =
            |row: &Row, name: &str| row.get_column_iter().find(|(n, _)| n.as_str() == name).map(|(_, v)| v.clone());
        match (get(row, "bytes"), get(row, "path")) {
            (Some(Field::Bytes(b)), _) => Ok(Some(b.data().to_vec())),
            (_, Some(Field::Str(p))) => Err(TableError::Type {
                file: self.file.to_path_buf(),
                column: self.column.to_string(),
                row: self.row,
                expected: "image bytes embedded in the table",
                found: format!("only a path ({p:?}); images kept as separate files are not read"),
            }),
            _ => Ok(None),
        }
    }
}
