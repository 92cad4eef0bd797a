//! Reading and writing the paper's split files (`train.tsv`, `val.tsv`, `test.tsv`).
//!
//! The authors wrote them with `numpy.savetxt(path, rows, delimiter="\t")`, whose default
//! format is `%.18e`. We write exactly that format, so a file we write is byte-identical to
//! what numpy writes for the same numbers, and 19 significant digits round-trip every `f64`
//! bit for bit. Reading accepts any decimal or exponent notation, tab-separated (or, for files
//! saved with numpy's default space delimiter, whitespace-separated); blank lines and `#`
//! comment lines are skipped as `numpy.loadtxt` does.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use super::error::DatasetError;
use super::sample::{Block, COLUMNS, Sample, column_name};
use crate::geometry::rotation::{matrix_from_row_major, rotation_defect};

/// Largest accepted `|R^T R - I|` entry and `|det R - 1|` of a rotation block.
pub(crate) const ROTATION_TOLERANCE: f64 = 1e-3;

/// Reads and validates one split file.
pub fn read_split(path: &Path) -> Result<Vec<Sample>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    parse_split(&text, path)
}

/// Parses and validates the text of a split file; `path` is used in error messages.
pub(crate) fn parse_split(text: &str, path: &Path) -> Result<Vec<Sample>, DatasetError> {
    let mut samples = Vec::with_capacity(text.len() / (COLUMNS * 20) + 1);
    let mut row = vec![0.0f64; COLUMNS];
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim_end_matches('\r');
        let content = line.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        parse_row(line, &mut row, path, line_no)?;
        validate_rotations(&row, path, line_no)?;
        samples.push(Sample::from_row(&row));
    }
    if samples.is_empty() {
        return Err(DatasetError::EmptySplit {
            path: path.to_path_buf(),
        });
    }
    Ok(samples)
}

fn parse_row(line: &str, row: &mut [f64], path: &Path, line_no: usize) -> Result<(), DatasetError> {
    let found = count_fields(line);
    if found != COLUMNS {
        return Err(DatasetError::ColumnCount {
            path: path.to_path_buf(),
            line: line_no,
            found,
            expected: COLUMNS,
            hint: separator_hint(line),
        });
    }
    for (col, field) in fields(line).enumerate() {
        let text = field.trim();
        let value: f64 = text.parse().map_err(|_| DatasetError::NotANumber {
            path: path.to_path_buf(),
            line: line_no,
            column: col + 1,
            field: column_name(col),
            text: text.to_string(),
        })?;
        if !value.is_finite() {
            return Err(DatasetError::NonFinite {
                path: path.to_path_buf(),
                line: line_no,
                column: col + 1,
                field: column_name(col),
                value,
            });
        }
        row[col] = value;
    }
    Ok(())
}

/// Fields of a line: tab-separated when it holds a tab, else whitespace-separated.
fn fields(line: &str) -> Box<dyn Iterator<Item = &str> + '_> {
    if line.contains('\t') {
        Box::new(line.trim_end().split('\t'))
    } else {
        Box::new(line.split_ascii_whitespace())
    }
}

/// What a row with the wrong number of fields is separated by, when that may be why: commas
/// or semicolons (a CSV export), or spaces where the format has tabs.
pub(crate) fn separator_hint(line: &str) -> String {
    let has_tab = line.contains('\t');
    for (sep, name) in [(',', "commas"), (';', "semicolons")] {
        if line.contains(sep) {
            return format!(
                " (the row holds {name}: the format separates its numbers by tabs, as numpy.savetxt(..., delimiter=\"\\t\") writes them)"
            );
        }
    }
    if !has_tab && line.trim().contains(' ') {
        return " (the row is separated by spaces, not tabs)".to_string();
    }
    String::new()
}

fn count_fields(line: &str) -> usize {
    fields(line).count()
}

fn validate_rotations(row: &[f64], path: &Path, line_no: usize) -> Result<(), DatasetError> {
    for block in Block::ALL.iter().filter(|b| b.is_rotation()) {
        let (start, width) = block.columns();
        let m = matrix_from_row_major(&row[start..start + width]);
        let (defect, det) = rotation_defect(&m);
        if defect > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
            return Err(DatasetError::NotARotation {
                path: path.to_path_buf(),
                line: line_no,
                first: start + 1,
                last: start + width,
                field: block.name().to_string(),
                defect,
                det,
                tolerance: ROTATION_TOLERANCE,
            });
        }
    }
    Ok(())
}

/// Appends `x` formatted as C's `%.18e` (numpy's default): `-1.234500000000000000e-01`.
pub(crate) fn push_numpy_e18(out: &mut String, x: f64) {
    let start = out.len();
    // Rust's `{:.18e}` is correctly rounded like glibc's printf; only the exponent differs
    // (`e-1` instead of `e-01`).
    let _ = write!(out, "{x:.18e}");
    let Some(epos) = out[start..].find('e').map(|p| p + start) else {
        return;
    };
    let exp: i32 = out[epos + 1..].parse().unwrap_or(0);
    out.truncate(epos);
    let sign = if exp < 0 { '-' } else { '+' };
    let _ = write!(out, "e{sign}{:02}", exp.abs());
}

/// Formats one row as a line (tab-separated, `%.18e`, trailing newline).
pub(crate) fn format_row(row: &[f64], out: &mut String) {
    for (i, v) in row.iter().enumerate() {
        if i > 0 {
            out.push('\t');
        }
        push_numpy_e18(out, *v);
    }
    out.push('\n');
}

/// Writes a split file atomically.
pub fn write_split(path: &Path, samples: &[Sample]) -> Result<(), DatasetError> {
    write_rows(path, samples.iter().map(|s| s.to_row()))
}

/// Writes rows (each `COLUMNS` numbers) atomically in the split-file format.
pub fn write_rows<I>(path: &Path, rows: I) -> Result<(), DatasetError>
where
    I: IntoIterator<Item = Vec<f64>>,
{
    crate::fsutil::write_atomic(path, |w| {
        let mut line = String::with_capacity(COLUMNS * 26);
        for row in rows {
            line.clear();
            format_row(&row, &mut line);
            w.write_all(line.as_bytes())?;
        }
        Ok(())
    })
    .map_err(|e| DatasetError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numpy_format_matches_printf() {
        // Expected strings are what `numpy.savetxt` writes (`'%.18e' % x` in Python).
        let cases = [
            (0.0, "0.000000000000000000e+00"),
            (-0.0, "-0.000000000000000000e+00"),
            (1.0, "1.000000000000000000e+00"),
            (0.1, "1.000000000000000056e-01"),
            (-123.456, "-1.234560000000000031e+02"),
            (1e-300, "1.000000000000000025e-300"),
            (6.02214076e23, "6.022140759999999870e+23"),
        ];
        for (x, want) in cases {
            let mut s = String::new();
            push_numpy_e18(&mut s, x);
            assert_eq!(s, want, "{x}");
        }
    }
}
