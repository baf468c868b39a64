//! Shared reader machinery: CSV columns by header name, typed fields with file:line errors.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use crate::error::{GeometryError, Result};

/// Opens a CSV file with trimmed fields and a header row.
pub(crate) fn open_csv(path: &Path) -> Result<csv::Reader<File>> {
    let file = File::open(path).map_err(|source| GeometryError::Io { path: path.to_owned(), source })?;
    Ok(csv::ReaderBuilder::new().has_headers(true).flexible(true).trim(csv::Trim::All).from_reader(file))
}

/// A csv error as a `Parse` error at its line.
pub(crate) fn csv_error(path: &Path, error: &csv::Error) -> GeometryError {
    let line = error.position().map_or(0, |p| p.line() as usize);
    GeometryError::Parse { path: path.to_owned(), line, message: format!("unreadable CSV: {error}") }
}

/// Column indices by header name.
pub(crate) struct Columns {
    path: PathBuf,
    index: HashMap<String, usize>,
    count: usize,
}

impl Columns {
    /// Reads the header and checks that every `required` column is present (all missing ones are listed).
    pub(crate) fn from_reader(path: &Path, reader: &mut csv::Reader<File>, required: &[&str]) -> Result<Self> {
        let headers = reader.headers().map_err(|e| csv_error(path, &e))?.clone();
        let mut index = HashMap::new();
        for (i, name) in headers.iter().enumerate() {
            index.entry(name.trim_start_matches('\u{feff}').to_owned()).or_insert(i);
        }
        let missing: Vec<&str> = required.iter().copied().filter(|c| !index.contains_key(*c)).collect();
        if !missing.is_empty() {
            return Err(GeometryError::Parse {
                path: path.to_owned(),
                line: 1,
                message: format!("missing column(s) {}", missing.join(", ")),
            });
        }
        Ok(Self { path: path.to_owned(), index, count: headers.len() })
    }

    /// Whether the header has a column.
    pub(crate) fn has(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    /// A view of one record, checked to have as many fields as the header.
    pub(crate) fn row<'a>(&'a self, record: &'a csv::StringRecord) -> Result<Row<'a>> {
        let line = record.position().map_or(0, |p| p.line() as usize);
        let row = Row { columns: self, record, line };
        if record.len() != self.count {
            return Err(row.error(format!("row has {} fields, the header has {}", record.len(), self.count)));
        }
        Ok(row)
    }
}

/// One CSV record with typed, named field access.
pub(crate) struct Row<'a> {
    columns: &'a Columns,
    record: &'a csv::StringRecord,
    line: usize,
}

impl Row<'_> {
    /// The 1-based line of the record.
    pub(crate) fn line(&self) -> usize {
        self.line
    }

    /// A `Parse` error on this row.
    pub(crate) fn error(&self, message: String) -> GeometryError {
        GeometryError::Parse { path: self.columns.path.clone(), line: self.line, message }
    }

    /// A typed error on this row, wrapped with file, line and record name.
    pub(crate) fn wrap(&self, record: String, error: GeometryError) -> GeometryError {
        GeometryError::InRecord { path: self.columns.path.clone(), line: self.line, record, error: Box::new(error) }
    }

    /// The raw text of a column (required columns were checked when the header was read).
    pub(crate) fn str(&self, name: &str) -> Result<&str> {
        self.columns
            .index
            .get(name)
            .and_then(|&i| self.record.get(i))
            .ok_or_else(|| self.error(format!("missing field {name}")))
    }

    /// A finite float.
    pub(crate) fn f64(&self, name: &str) -> Result<f64> {
        let text = self.str(name)?;
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(self.error(format!("{name}: expected a finite number, got {text:?}"))),
        }
    }

    /// An integer, also accepted when written as an integral float (`"3.0"`).
    pub(crate) fn i64(&self, name: &str) -> Result<i64> {
        let text = self.str(name)?;
        parse_integer(text).ok_or_else(|| self.error(format!("{name}: expected an integer, got {text:?}")))
    }
}

/// Parses `"42"` or an integral float such as `"42.0"` / `"4.2e1"`.
pub(crate) fn parse_integer(text: &str) -> Option<i64> {
    if let Ok(v) = text.parse::<i64>() {
        return Some(v);
    }
    let f = text.parse::<f64>().ok()?;
    (f.is_finite() && f.fract() == 0.0 && f.abs() < 9.0e15).then_some(f as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_accept_integral_floats_only() {
        assert_eq!(parse_integer("-1"), Some(-1));
        assert_eq!(parse_integer("17999.0"), Some(17999));
        assert_eq!(parse_integer("1.5"), None);
        assert_eq!(parse_integer("nan"), None);
        assert_eq!(parse_integer(""), None);
    }
}
