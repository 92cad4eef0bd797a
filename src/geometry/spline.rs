//! Cubic B-splines: least-squares fit to an ordered point list, evaluation, and resampling at
//! points equidistant in arc length.
//!
//! This is how the paper turns a tracked cable into a state (section IV-A): a B-spline is
//! fitted to the cable points plus both TCPs and `N` points equally spaced along it are taken.
//! The fit follows Piegl & Tiller, *The NURBS Book*, section 9.4.1: chord-length parameters,
//! knots by the averaging rule (every knot span holds data, so the normal equations are
//! non-singular) and end points interpolated exactly.

use nalgebra::{DMatrix, Vector3};

use super::GeometryError;

/// Default number of control points of a fitted cable spline.
pub(crate) const DEFAULT_CONTROL_POINTS: usize = 16;
/// Default number of points of a cable state.
pub const DEFAULT_STATE_POINTS: usize = 64;
/// Number of chords used to tabulate arc length when resampling.
const ARC_TABLE_CHORDS: usize = 2048;

const DEGREE: usize = 3;

/// A clamped cubic B-spline curve in 3D, parameter `u` in `[0, 1]`.
#[derive(Debug, Clone)]
pub struct BSpline {
    knots: Vec<f64>,
    control: Vec<Vector3<f64>>,
}

impl BSpline {
    /// Builds a spline from a clamped knot vector and control points (`knots.len() ==
    /// control.len() + 4`).
    pub fn new(knots: Vec<f64>, control: Vec<Vector3<f64>>) -> Result<Self, GeometryError> {
        if control.len() < DEGREE + 1 || knots.len() != control.len() + DEGREE + 1 {
            return Err(GeometryError::BadSpline {
                reason: format!("{} knots for {} control points", knots.len(), control.len()),
            });
        }
        Ok(BSpline { knots, control })
    }

    pub fn control_points(&self) -> &[Vector3<f64>] {
        &self.control
    }

    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// Least-squares fit with `n_ctrl` control points to `points`, which must be ordered along
    /// the curve. The first and last points are interpolated exactly.
    pub fn fit(points: &[Vector3<f64>], n_ctrl: usize) -> Result<Self, GeometryError> {
        if n_ctrl < DEGREE + 1 {
            return Err(GeometryError::BadSpline {
                reason: format!("{n_ctrl} control points, a cubic needs at least 4"),
            });
        }
        if points.len() < n_ctrl {
            return Err(GeometryError::TooFewPoints {
                got: points.len(),
                need: n_ctrl,
            });
        }
        let params = chord_length_params(points)?;
        let knots = averaging_knots(&params, n_ctrl);
        let m = points.len() - 1;
        let n = n_ctrl - 1;
        let first = points[0];
        let last = points[m];
        // Unknowns: control points 1 ..= n-1. Rows: data points 1 ..= m-1.
        let unknowns = n - 1;
        let rows = m - 1;
        let mut a = DMatrix::<f64>::zeros(rows, unknowns);
        let mut rhs = DMatrix::<f64>::zeros(rows, 3);
        for (row, k) in (1..m).enumerate() {
            let span = find_span(&knots, n_ctrl, params[k]);
            let basis = basis_functions(&knots, span, params[k]);
            let mut r = points[k];
            for (j, b) in basis.iter().enumerate() {
                let idx = span - DEGREE + j;
                if idx == 0 {
                    r -= first * *b;
                } else if idx == n {
                    r -= last * *b;
                } else {
                    a[(row, idx - 1)] += *b;
                }
            }
            for c in 0..3 {
                rhs[(row, c)] = r[c];
            }
        }
        let ata = a.transpose() * &a;
        let atb = a.transpose() * rhs;
        let chol = ata.cholesky().ok_or_else(|| GeometryError::BadSpline {
            reason: "singular least-squares system (points too unevenly spread)".into(),
        })?;
        let sol = chol.solve(&atb);
        let mut control = Vec::with_capacity(n_ctrl);
        control.push(first);
        for i in 0..unknowns {
            control.push(Vector3::new(sol[(i, 0)], sol[(i, 1)], sol[(i, 2)]));
        }
        control.push(last);
        BSpline::new(knots, control)
    }

    /// Point at parameter `u` (clamped to `[0, 1]`).
    pub fn eval(&self, u: f64) -> Vector3<f64> {
        let u = u.clamp(0.0, 1.0);
        let span = find_span(&self.knots, self.control.len(), u);
        let basis = basis_functions(&self.knots, span, u);
        let mut p = Vector3::zeros();
        for (j, b) in basis.iter().enumerate() {
            p += self.control[span - DEGREE + j] * *b;
        }
        p
    }

    /// Arc length tabulated at `ARC_TABLE_CHORDS + 1` uniform parameters.
    fn arc_table(&self) -> (Vec<Vector3<f64>>, Vec<f64>) {
        let pts: Vec<Vector3<f64>> = (0..=ARC_TABLE_CHORDS)
            .map(|i| self.eval(i as f64 / ARC_TABLE_CHORDS as f64))
            .collect();
        let mut cum = Vec::with_capacity(pts.len());
        cum.push(0.0);
        for w in pts.windows(2) {
            let last = *cum.last().unwrap_or(&0.0);
            cum.push(last + (w[1] - w[0]).norm());
        }
        (pts, cum)
    }

    /// Arc length of the curve [same unit as the points].
    pub fn length(&self) -> f64 {
        *self.arc_table().1.last().unwrap_or(&0.0)
    }

    /// `n` points equidistant in arc length, from `eval(0)` to `eval(1)` inclusive.
    pub(crate) fn resample_arc_length(&self, n: usize) -> Vec<Vector3<f64>> {
        let (pts, cum) = self.arc_table();
        let total = *cum.last().unwrap_or(&0.0);
        if n == 1 {
            return vec![pts[0]];
        }
        let mut out = Vec::with_capacity(n);
        let mut j = 0;
        for i in 0..n {
            let s = total * i as f64 / (n - 1) as f64;
            while j + 1 < cum.len() - 1 && cum[j + 1] < s {
                j += 1;
            }
            let seg = cum[j + 1] - cum[j];
            let t = if seg > 0.0 {
                ((s - cum[j]) / seg).clamp(0.0, 1.0)
            } else {
                0.0
            };
            // Refine inside the chord by evaluating the curve itself, not the chord.
            let u = (j as f64 + t) / ARC_TABLE_CHORDS as f64;
            out.push(if i == 0 {
                pts[0]
            } else if i == n - 1 {
                pts[ARC_TABLE_CHORDS]
            } else {
                self.eval(u)
            });
        }
        out
    }
}

/// Fits a cubic B-spline with `n_ctrl` control points and resamples `n` points equidistant in
/// arc length: the paper's state extraction.
pub fn resample_equidistant(
    points: &[Vector3<f64>],
    n_ctrl: usize,
    n: usize,
) -> Result<Vec<Vector3<f64>>, GeometryError> {
    Ok(BSpline::fit(points, n_ctrl)?.resample_arc_length(n))
}

/// Normalised cumulative chord length of an ordered point list, in `[0, 1]`.
fn chord_length_params(points: &[Vector3<f64>]) -> Result<Vec<f64>, GeometryError> {
    let mut cum = Vec::with_capacity(points.len());
    cum.push(0.0);
    for w in points.windows(2) {
        let last = *cum.last().unwrap_or(&0.0);
        cum.push(last + (w[1] - w[0]).norm());
    }
    let total = *cum.last().unwrap_or(&0.0);
    if !(total > 0.0 && total.is_finite()) {
        return Err(GeometryError::Degenerate {
            reason: "all points coincide".into(),
        });
    }
    Ok(cum.into_iter().map(|c| c / total).collect())
}

/// Clamped knot vector by the averaging rule of The NURBS Book, eq. (9.68).
fn averaging_knots(params: &[f64], n_ctrl: usize) -> Vec<f64> {
    let m = params.len() - 1;
    let n = n_ctrl - 1;
    let mut knots = vec![0.0; n_ctrl + DEGREE + 1];
    let d = (m + 1) as f64 / (n - DEGREE + 1) as f64;
    for j in 1..=(n - DEGREE) {
        let jd = j as f64 * d;
        let i = jd.floor() as usize;
        let alpha = jd - i as f64;
        let lo = params[i.saturating_sub(1).min(m)];
        let hi = params[i.min(m)];
        knots[DEGREE + j] = (1.0 - alpha) * lo + alpha * hi;
    }
    for k in knots.iter_mut().skip(n + 1) {
        *k = 1.0;
    }
    knots
}

/// Index of the knot span holding `u` (The NURBS Book, A2.1).
fn find_span(knots: &[f64], n_ctrl: usize, u: f64) -> usize {
    let n = n_ctrl - 1;
    if u >= knots[n + 1] {
        return n;
    }
    let (mut lo, mut hi) = (DEGREE, n + 1);
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if u < knots[mid] { hi = mid } else { lo = mid }
    }
    lo
}

/// The four non-zero cubic basis functions at `u` in `span` (The NURBS Book, A2.2).
fn basis_functions(knots: &[f64], span: usize, u: f64) -> [f64; DEGREE + 1] {
    let mut n = [0.0; DEGREE + 1];
    let mut left = [0.0; DEGREE + 1];
    let mut right = [0.0; DEGREE + 1];
    n[0] = 1.0;
    for j in 1..=DEGREE {
        left[j] = u - knots[span + 1 - j];
        right[j] = knots[span + j] - u;
        let mut saved = 0.0;
        for r in 0..j {
            let denom = right[r + 1] + left[j - r];
            let temp = if denom != 0.0 { n[r] / denom } else { 0.0 };
            n[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        n[j] = saved;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arc(radius: f64, sweep: f64, n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|i| {
                let a = sweep * i as f64 / (n - 1) as f64;
                Vector3::new(radius * a.cos(), radius * a.sin(), 0.3)
            })
            .collect()
    }

    #[test]
    fn basis_is_a_partition_of_unity() {
        let params: Vec<f64> = (0..40).map(|i| (i as f64 / 39.0).powf(1.3)).collect();
        let knots = averaging_knots(&params, 16);
        assert_eq!(knots.len(), 20);
        for i in 0..=100 {
            let u = i as f64 / 100.0;
            let span = find_span(&knots, 16, u);
            let b = basis_functions(&knots, span, u);
            assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-14);
            assert!(b.iter().all(|v| *v >= -1e-15));
        }
    }

    #[test]
    fn fit_reproduces_a_line_exactly_and_interpolates_ends() {
        let pts: Vec<Vector3<f64>> = (0..30)
            .map(|i| Vector3::new(0.1 * i as f64, -0.02 * i as f64, 1.0))
            .collect();
        let s = BSpline::fit(&pts, 8).expect("fit");
        assert!((s.eval(0.0) - pts[0]).norm() < 1e-12);
        assert!((s.eval(1.0) - pts[29]).norm() < 1e-12);
        let len = (pts[29] - pts[0]).norm();
        assert!((s.length() - len).abs() < 1e-9 * len);
    }

    #[test]
    fn circle_arc_resamples_onto_the_arc_equally_spaced() {
        let radius = 0.25;
        for sweep in [
            std::f64::consts::FRAC_PI_2,
            std::f64::consts::PI,
            1.5 * std::f64::consts::PI,
        ] {
            let pts = arc(radius, sweep, 100);
            let out = resample_equidistant(&pts, DEFAULT_CONTROL_POINTS, DEFAULT_STATE_POINTS)
                .expect("fit");
            assert_eq!(out.len(), 64);
            let mut spacing = Vec::new();
            for (i, p) in out.iter().enumerate() {
                let r = (p.x * p.x + p.y * p.y).sqrt();
                assert!(
                    (r - radius).abs() < 1e-4 * radius,
                    "point {i} off the arc by {}",
                    r - radius
                );
                assert!((p.z - 0.3).abs() < 1e-12);
                if i > 0 {
                    spacing.push((out[i] - out[i - 1]).norm());
                }
            }
            let max = spacing.iter().cloned().fold(0.0, f64::max);
            let min = spacing.iter().cloned().fold(f64::INFINITY, f64::min);
            let mean = spacing.iter().sum::<f64>() / spacing.len() as f64;
            assert!(
                (max - min) / mean < 0.01,
                "spacing spread {}",
                (max - min) / mean
            );
            // Chords of an arc: 63 equal chords of the whole sweep.
            let chord = 2.0 * radius * (sweep / 63.0 / 2.0).sin();
            assert!((mean - chord).abs() < 1e-4 * chord);
        }
    }

    #[test]
    fn too_few_or_coincident_points_are_errors() {
        let pts = arc(1.0, 1.0, 5);
        assert!(matches!(
            BSpline::fit(&pts, 16),
            Err(GeometryError::TooFewPoints { got: 5, need: 16 })
        ));
        let same = vec![Vector3::new(1.0, 2.0, 3.0); 20];
        assert!(matches!(
            BSpline::fit(&same, 16),
            Err(GeometryError::Degenerate { .. })
        ));
    }
}
