//! Plain point-list files: one `x y z` per line (whitespace- or tab-separated), blank lines and
//! `#` comments ignored. Used by `dlo metric l3` for checking the metric by hand.

use std::path::Path;

use nalgebra::Vector3;

use super::error::DatasetError;

pub(crate) fn read_points(path: &Path) -> Result<Vec<Vector3<f64>>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = t
            .split(|c: char| c.is_ascii_whitespace() || c == ',')
            .filter(|f| !f.is_empty())
            .collect();
        if fields.len() != 3 {
            return Err(DatasetError::ColumnCount {
                path: path.into(),
                line: i + 1,
                found: fields.len(),
                expected: 3,
                hint: String::new(),
            });
        }
        let mut v = [0.0; 3];
        for (c, f) in fields.iter().enumerate() {
            let field = ["x", "y", "z"][c].to_string();
            let x: f64 = f.parse().map_err(|_| DatasetError::NotANumber {
                path: path.into(),
                line: i + 1,
                column: c + 1,
                field: field.clone(),
                text: f.to_string(),
            })?;
            if !x.is_finite() {
                return Err(DatasetError::NonFinite {
                    path: path.into(),
                    line: i + 1,
                    column: c + 1,
                    field,
                    value: x,
                });
            }
            v[c] = x;
        }
        out.push(Vector3::new(v[0], v[1], v[2]));
    }
    if out.is_empty() {
        return Err(DatasetError::NoPoints { path: path.into() });
    }
    Ok(out)
}
