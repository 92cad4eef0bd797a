//! Orientation representations and exact conversions between them.
//!
//! All rotations are proper (orthonormal, det +1) and act on column vectors:
//! `v_world = R * v_body`. The representations the paper compares (section III-A) are
//! the quaternion `(x, y, z, w)`, the 3x3 rotation matrix (row-major when flattened) and the
//! axis-angle (rotation) vector; Euler angles are provided for people typing poses by hand.
//!
//! Conversions are written for accuracy at the two hard places: near the identity (small-angle
//! series instead of `0 / 0`) and near 180 degrees (Shepperd's method for matrix to quaternion,
//! `atan2` for the angle), so round trips are exact to ~1e-12.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Unit quaternion stored as `(x, y, z, w)`, the order used by ROS and the dataset tools.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quat {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// Rotation vector: direction = axis, norm = angle [rad], angle in `[0, pi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisAngle(pub Vector3<f64>);

/// Extrinsic x-y-z Euler angles [rad]: `R = Rz(z) * Ry(y) * Rx(x)` (roll, pitch, yaw about the
/// fixed axes; the same as scipy's lowercase `"xyz"` convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EulerXyz {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Quat {
    pub const IDENTITY: Quat = Quat {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    pub fn new(x: f64, y: f64, z: f64, w: f64) -> Self {
        Quat { x, y, z, w }
    }

    pub fn norm(&self) -> f64 {
        (self.x * self.x + self.y * self.y + self.z * self.z + self.w * self.w).sqrt()
    }

    /// Scales to unit norm. A zero quaternion is returned unchanged (callers validate).
    pub(crate) fn normalized(&self) -> Quat {
        let n = self.norm();
        if n == 0.0 {
            return *self;
        }
        Quat {
            x: self.x / n,
            y: self.y / n,
            z: self.z / n,
            w: self.w / n,
        }
    }

    /// The same rotation with `w >= 0` (q and -q are one rotation).
    pub(crate) fn canonical(&self) -> Quat {
        if self.w < 0.0 {
            Quat {
                x: -self.x,
                y: -self.y,
                z: -self.z,
                w: -self.w,
            }
        } else {
            *self
        }
    }

    pub fn to_array(&self) -> [f64; 4] {
        [self.x, self.y, self.z, self.w]
    }

    /// Rotation matrix of a unit quaternion (normalised first).
    pub fn to_matrix(&self) -> Matrix3<f64> {
        let q = self.normalized();
        let (x, y, z, w) = (q.x, q.y, q.z, q.w);
        let (xx, yy, zz) = (x * x, y * y, z * z);
        let (xy, xz, yz) = (x * y, x * z, y * z);
        let (wx, wy, wz) = (w * x, w * y, w * z);
        Matrix3::new(
            1.0 - 2.0 * (yy + zz),
            2.0 * (xy - wz),
            2.0 * (xz + wy),
            2.0 * (xy + wz),
            1.0 - 2.0 * (xx + zz),
            2.0 * (yz - wx),
            2.0 * (xz - wy),
            2.0 * (yz + wx),
            1.0 - 2.0 * (xx + yy),
        )
    }

    /// Shepperd's method: pivots on the largest of `w, x, y, z` so it stays accurate near
    /// 180 degrees. Returns the canonical quaternion (`w >= 0`).
    pub fn from_matrix(m: &Matrix3<f64>) -> Quat {
        let tr = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
        let q = if tr >= m[(0, 0)] && tr >= m[(1, 1)] && tr >= m[(2, 2)] {
            let s = 2.0 * (1.0 + tr).sqrt();
            Quat {
                w: 0.25 * s,
                x: (m[(2, 1)] - m[(1, 2)]) / s,
                y: (m[(0, 2)] - m[(2, 0)]) / s,
                z: (m[(1, 0)] - m[(0, 1)]) / s,
            }
        } else if m[(0, 0)] >= m[(1, 1)] && m[(0, 0)] >= m[(2, 2)] {
            let s = 2.0 * (1.0 + m[(0, 0)] - m[(1, 1)] - m[(2, 2)]).sqrt();
            Quat {
                w: (m[(2, 1)] - m[(1, 2)]) / s,
                x: 0.25 * s,
                y: (m[(0, 1)] + m[(1, 0)]) / s,
                z: (m[(0, 2)] + m[(2, 0)]) / s,
            }
        } else if m[(1, 1)] >= m[(2, 2)] {
            let s = 2.0 * (1.0 - m[(0, 0)] + m[(1, 1)] - m[(2, 2)]).sqrt();
            Quat {
                w: (m[(0, 2)] - m[(2, 0)]) / s,
                x: (m[(0, 1)] + m[(1, 0)]) / s,
                y: 0.25 * s,
                z: (m[(1, 2)] + m[(2, 1)]) / s,
            }
        } else {
            let s = 2.0 * (1.0 - m[(0, 0)] - m[(1, 1)] + m[(2, 2)]).sqrt();
            Quat {
                w: (m[(1, 0)] - m[(0, 1)]) / s,
                x: (m[(0, 2)] + m[(2, 0)]) / s,
                y: (m[(1, 2)] + m[(2, 1)]) / s,
                z: 0.25 * s,
            }
        };
        q.normalized().canonical()
    }

    /// Hamilton product `self * other` (apply `other` first).
    pub fn mul(&self, o: &Quat) -> Quat {
        Quat {
            w: self.w * o.w - self.x * o.x - self.y * o.y - self.z * o.z,
            x: self.w * o.x + self.x * o.w + self.y * o.z - self.z * o.y,
            y: self.w * o.y - self.x * o.z + self.y * o.w + self.z * o.x,
            z: self.w * o.z + self.x * o.y - self.y * o.x + self.z * o.w,
        }
    }

    pub fn conjugate(&self) -> Quat {
        Quat {
            x: -self.x,
            y: -self.y,
            z: -self.z,
            w: self.w,
        }
    }

    /// Rotation vector of this quaternion, angle in `[0, pi]`.
    pub fn to_axis_angle(&self) -> AxisAngle {
        let q = self.normalized().canonical();
        let v = Vector3::new(q.x, q.y, q.z);
        let s = v.norm();
        // angle = 2 atan2(s, w); rotvec = v * angle / s, with the series 2 / w for tiny s.
        let scale = if s < 1e-8 {
            2.0 / q.w
        } else {
            2.0 * s.atan2(q.w) / s
        };
        AxisAngle(v * scale)
    }

    pub(crate) fn from_axis_angle(r: &AxisAngle) -> Quat {
        let angle = r.0.norm();
        let half = 0.5 * angle;
        // sin(half) / angle, with its Taylor series near zero.
        let k = if angle < 1e-6 {
            0.5 - angle * angle / 48.0
        } else {
            half.sin() / angle
        };
        Quat {
            x: r.0.x * k,
            y: r.0.y * k,
            z: r.0.z * k,
            w: half.cos(),
        }
    }
}

impl AxisAngle {
    pub fn angle(&self) -> f64 {
        self.0.norm()
    }

    pub fn to_matrix(&self) -> Matrix3<f64> {
        Quat::from_axis_angle(self).to_matrix()
    }

    pub fn from_matrix(m: &Matrix3<f64>) -> AxisAngle {
        Quat::from_matrix(m).to_axis_angle()
    }
}

impl EulerXyz {
    pub fn new(x: f64, y: f64, z: f64) -> Self {
        EulerXyz { x, y, z }
    }

    pub fn to_matrix(&self) -> Matrix3<f64> {
        rot_z(self.z) * rot_y(self.y) * rot_x(self.x)
    }

    /// Angles with `y` in `[-pi/2, pi/2]`; at gimbal lock (`cos y == 0`) `x` is set to 0.
    pub fn from_matrix(m: &Matrix3<f64>) -> EulerXyz {
        let cy = (m[(0, 0)] * m[(0, 0)] + m[(1, 0)] * m[(1, 0)]).sqrt();
        let y = (-m[(2, 0)]).atan2(cy);
        if cy > 1e-12 {
            EulerXyz {
                x: m[(2, 1)].atan2(m[(2, 2)]),
                y,
                z: m[(1, 0)].atan2(m[(0, 0)]),
            }
        } else {
            // R = Rz(z) Ry(+-pi/2) Rx(0): the (0,1), (1,1) entries give z.
            EulerXyz {
                x: 0.0,
                y,
                z: (-m[(0, 1)]).atan2(m[(1, 1)]),
            }
        }
    }
}

/// Rotation about x by `a` [rad].
pub(crate) fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Rotation about y by `a` [rad].
pub(crate) fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about z by `a` [rad].
pub(crate) fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// The relative rotation `R_0^T R_1`: the move from `r0` to `r1` expressed in `r0`'s frame
/// (the paper's "difference" move representation).
pub fn relative_rotation(r0: &Matrix3<f64>, r1: &Matrix3<f64>) -> Matrix3<f64> {
    r0.transpose() * r1
}

/// Largest entry of `|R^T R - I|` and `det R`: how far a matrix is from a proper rotation.
pub fn rotation_defect(m: &Matrix3<f64>) -> (f64, f64) {
    let e = m.transpose() * m - Matrix3::identity();
    (e.abs().max(), m.determinant())
}

/// Row-major flattening, the layout of the dataset files.
pub(crate) fn matrix_to_row_major(m: &Matrix3<f64>) -> [f64; 9] {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

pub(crate) fn matrix_from_row_major(v: &[f64]) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}

/// Nearest rotation matrix (polar decomposition via SVD), for cleaning accumulated round-off.
pub fn orthonormalize(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        r = u2 * vt;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator for test angles (no external RNG in unit tests).
    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64) / ((1u64 << 53) as f64)
    }

    fn max_diff(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        (a - b).abs().max()
    }

    fn test_rotations() -> Vec<Matrix3<f64>> {
        let mut out = vec![Matrix3::identity()];
        let mut s = 7u64;
        let axes: Vec<Vector3<f64>> = (0..40)
            .map(|_| {
                Vector3::new(lcg(&mut s) - 0.5, lcg(&mut s) - 0.5, lcg(&mut s) - 0.5).normalize()
            })
            .collect();
        for (i, axis) in axes.iter().enumerate() {
            let pi = std::f64::consts::PI;
            let angle = match i % 5 {
                0 => 1e-9,             // near identity
                1 => 1e-5,             // small
                2 => pi - 1e-9,        // near 180 degrees
                3 => pi,               // exactly 180 degrees
                _ => lcg(&mut s) * pi, // anywhere
            };
            out.push(AxisAngle(axis * angle).to_matrix());
        }
        // Axis-aligned half turns, the classic failure of naive matrix-to-quaternion code.
        out.push(rot_x(std::f64::consts::PI));
        out.push(rot_y(std::f64::consts::PI));
        out.push(rot_z(std::f64::consts::PI));
        out
    }

    #[test]
    fn quaternion_of_known_rotation() {
        // 90 degrees about z: q = (0, 0, sin 45, cos 45), R maps x to y.
        let q = Quat::from_matrix(&rot_z(std::f64::consts::FRAC_PI_2));
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q.z - h).abs() < 1e-15 && (q.w - h).abs() < 1e-15 && q.x.abs() < 1e-15);
        let v = q.to_matrix() * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-15);
    }

    #[test]
    fn round_trips_are_exact() {
        for m in test_rotations() {
            let q = Quat::from_matrix(&m);
            assert!(max_diff(&q.to_matrix(), &m) < 1e-12, "quat round trip {m}");
            let aa = AxisAngle::from_matrix(&m);
            assert!(
                max_diff(&aa.to_matrix(), &m) < 1e-12,
                "axis-angle round trip {m}"
            );
            assert!(aa.angle() <= std::f64::consts::PI + 1e-12);
            let e = EulerXyz::from_matrix(&m);
            assert!(max_diff(&e.to_matrix(), &m) < 1e-12, "euler round trip {m}");
            // Representation to representation and back.
            let q2 = Quat::from_axis_angle(&aa);
            let same = (q2.to_array().iter().zip(q.to_array()))
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let opposite = (q2.to_array().iter().zip(q.to_array()))
                .map(|(a, b)| (a + b).abs())
                .fold(0.0, f64::max);
            assert!(same.min(opposite) < 1e-9, "quat from axis-angle {m}");
        }
    }

    #[test]
    fn small_angle_axis_angle_is_accurate() {
        let r = AxisAngle(Vector3::new(3e-10, -1e-10, 2e-10));
        let back = AxisAngle::from_matrix(&r.to_matrix());
        assert!((back.0 - r.0).norm() < 1e-18 + 1e-9 * r.0.norm());
    }

    #[test]
    fn euler_matches_definition_and_gimbal_lock() {
        let e = EulerXyz::new(0.3, -0.7, 2.1);
        let m = rot_z(2.1) * rot_y(-0.7) * rot_x(0.3);
        assert!(max_diff(&e.to_matrix(), &m) < 1e-15);
        let back = EulerXyz::from_matrix(&m);
        assert!(
            (back.x - 0.3).abs() < 1e-12
                && (back.y + 0.7).abs() < 1e-12
                && (back.z - 2.1).abs() < 1e-12
        );
        for y in [std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2] {
            let m = EulerXyz::new(0.4, y, -1.0).to_matrix();
            assert!(max_diff(&EulerXyz::from_matrix(&m).to_matrix(), &m) < 1e-12);
        }
    }

    #[test]
    fn relative_rotation_composes() {
        let r0 = EulerXyz::new(0.1, 0.2, 0.3).to_matrix();
        let d = EulerXyz::new(-0.5, 0.4, 1.3).to_matrix();
        let r1 = r0 * d;
        assert!(max_diff(&relative_rotation(&r0, &r1), &d) < 1e-14);
        assert!(max_diff(&relative_rotation(&r1, &r1), &Matrix3::identity()) < 1e-14);
    }

    #[test]
    fn defect_and_orthonormalize() {
        let m = EulerXyz::new(0.1, 0.2, 0.3).to_matrix();
        let (e, d) = rotation_defect(&m);
        assert!(e < 1e-15 && (d - 1.0).abs() < 1e-15);
        let noisy = m + Matrix3::from_element(1e-4);
        let (e2, _) = rotation_defect(&noisy);
        assert!(e2 > 1e-5);
        let clean = orthonormalize(&noisy);
        assert!(rotation_defect(&clean).0 < 1e-14 && max_diff(&clean, &m) < 1e-3);
        let reflection = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        assert!((rotation_defect(&reflection).1 + 1.0).abs() < 1e-15);
    }
}
