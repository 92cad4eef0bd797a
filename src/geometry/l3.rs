//! The L3 distance between two polylines and the paper's relative error.
//!
//! Definition (reference facts, section 5; introduced in the DLOFTBs paper): parametrise each
//! polyline by normalised arc length in `[0, 1]`; for every vertex of one, take the distance to
//! the point of the other at the same normalised arc length (linear interpolation along its
//! segments); average over vertices; do it both ways and average the two means.
//!
//! Everything is `f64`: the ratio divides two small numbers and single precision would
//! visibly move the reported medians.

use nalgebra::Vector3;

/// Normalised cumulative arc length at each vertex. A polyline of zero length (all vertices
/// equal) gets uniform parameters so that the metric stays defined.
pub(crate) fn normalized_arc_params(p: &[Vector3<f64>]) -> Vec<f64> {
    let mut cum = Vec::with_capacity(p.len());
    let mut total = 0.0;
    cum.push(0.0);
    for w in p.windows(2) {
        total += (w[1] - w[0]).norm();
        cum.push(total);
    }
    if total > 0.0 {
        cum.iter_mut().for_each(|c| *c /= total);
    } else if p.len() > 1 {
        let n = (p.len() - 1) as f64;
        cum.iter_mut()
            .enumerate()
            .for_each(|(i, c)| *c = i as f64 / n);
    }
    cum
}

/// Arc length of a polyline [same unit as the points].
pub fn polyline_length(p: &[Vector3<f64>]) -> f64 {
    p.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// Mean over the vertices of `a` of the distance to `b` at the same normalised arc length.
fn one_way(a: &[Vector3<f64>], ta: &[f64], b: &[Vector3<f64>], tb: &[f64]) -> f64 {
    if b.len() == 1 {
        return a.iter().map(|p| (p - b[0]).norm()).sum::<f64>() / a.len() as f64;
    }
    let mut j = 0;
    let mut sum = 0.0;
    for (p, &t) in a.iter().zip(ta) {
        // Parameters of `a` increase, so the segment of `b` only moves forward.
        while j + 2 < tb.len() && tb[j + 1] < t {
            j += 1;
        }
        let seg = tb[j + 1] - tb[j];
        let f = if seg > 0.0 {
            ((t - tb[j]) / seg).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = b[j] + (b[j + 1] - b[j]) * f;
        sum += (p - q).norm();
    }
    sum / a.len() as f64
}

/// L3 distance between two polylines (each at least one vertex).
pub fn l3(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    assert!(!a.is_empty() && !b.is_empty(), "L3 of an empty polyline");
    let ta = normalized_arc_params(a);
    let tb = normalized_arc_params(b);
    0.5 * (one_way(a, &ta, b, &tb) + one_way(b, &tb, a, &ta))
}

/// The paper's relative error `L3(gt, pred) / L3(gt, s_0)`: the share of the actual motion the
/// prediction failed to capture. 0 for a perfect prediction, 1 for predicting no motion.
/// Infinite (or NaN) when the cable did not move, which the dataset filter excludes.
pub fn l3_ratio(gt: &[Vector3<f64>], pred: &[Vector3<f64>], s0: &[Vector3<f64>]) -> f64 {
    l3(gt, pred) / l3(gt, s0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    fn curve() -> Vec<Vector3<f64>> {
        (0..64)
            .map(|i| {
                let t = i as f64 / 63.0;
                v(0.5 * t, 0.1 * (3.0 * t).sin(), -0.05 * t * t)
            })
            .collect()
    }

    #[test]
    fn identical_curves_are_zero() {
        let c = curve();
        assert_eq!(l3(&c, &c), 0.0);
    }

    #[test]
    fn shifted_copy_is_the_shift() {
        let c = curve();
        let d = v(0.01, -0.02, 0.005);
        let s: Vec<_> = c.iter().map(|p| p + d).collect();
        assert!((l3(&c, &s) - d.norm()).abs() < 1e-15);
    }

    #[test]
    fn straight_segments_of_different_length() {
        // a: (0,0,0)-(1,0,0), two vertices at t = 0, 1.
        // b: vertices x = 0, 0.5, 2 (t = 0, 0.25, 1).
        // a -> b: at t=0 distance 0, at t=1 distance |1-2| = 1: mean 0.5.
        // b -> a: a at t = 0, 0.25, 1 is x = 0, 0.25, 1: distances 0, 0.25, 1: mean 1.25/3.
        let a = [v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0)];
        let b = [v(0.0, 0.0, 0.0), v(0.5, 0.0, 0.0), v(2.0, 0.0, 0.0)];
        let expected = 0.5 * (0.5 + 1.25 / 3.0);
        assert!((l3(&a, &b) - expected).abs() < 1e-15);
        assert!((l3(&b, &a) - expected).abs() < 1e-15, "symmetric");
    }

    #[test]
    fn ratio_of_perfect_and_no_motion() {
        let s0 = curve();
        let gt: Vec<_> = s0
            .iter()
            .enumerate()
            .map(|(i, p)| p + v(0.0, 0.0, 0.001 * i as f64))
            .collect();
        assert_eq!(l3_ratio(&gt, &gt, &s0), 0.0);
        assert_eq!(l3_ratio(&gt, &s0, &s0), 1.0);
        // Half the motion predicted: the remaining error is half (a uniform shift).
        let gt2: Vec<_> = s0.iter().map(|p| p + v(0.0, 0.02, 0.0)).collect();
        let half: Vec<_> = s0.iter().map(|p| p + v(0.0, 0.01, 0.0)).collect();
        assert!((l3_ratio(&gt2, &half, &s0) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn degenerate_polylines() {
        let p = [v(1.0, 1.0, 1.0); 3];
        let q = [v(1.0, 1.0, 2.0); 3];
        assert!((l3(&p, &q) - 1.0).abs() < 1e-15);
        assert!((l3(&[v(0.0, 0.0, 0.0)], &[v(3.0, 4.0, 0.0)]) - 5.0).abs() < 1e-15);
    }
}
