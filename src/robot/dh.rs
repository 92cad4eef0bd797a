//! UR3 Denavit-Hartenberg kinematics, written independently of the URDF: the published DH
//! table, forward kinematics by the DH product, and the closed-form inverse kinematics of the
//! UR family (after Hawkins, "Analytic Inverse Kinematics for the Universal Robots UR-5/UR-10
//! Arms", 2013, re-derived for the convention below).
//!
//! Convention: `T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`, flange = `T_1 ... T_6`.

use nalgebra::{Isometry3, Matrix4, Vector3};

use super::Joints;

/// UR3 DH parameters [m, rad] (Universal Robots' published table).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhParams {
    pub d: [f64; 6],
    pub a: [f64; 6],
    pub alpha: [f64; 6],
}

pub const UR3: DhParams = DhParams {
    d: [0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819],
    a: [0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0],
    alpha: [
        std::f64::consts::FRAC_PI_2,
        0.0,
        0.0,
        std::f64::consts::FRAC_PI_2,
        -std::f64::consts::FRAC_PI_2,
        0.0,
    ],
};

/// One DH link transform as a 4x4 matrix.
pub(crate) fn dh_link(theta: f64, d: f64, a: f64, alpha: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    Matrix4::new(
        ct,
        -st * ca,
        st * sa,
        a * ct, //
        st,
        ct * ca,
        -ct * sa,
        a * st, //
        0.0,
        sa,
        ca,
        d, //
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

/// Flange pose in the DH base frame by the DH product (4x4 homogeneous).
pub fn fk_matrix(p: &DhParams, q: &Joints) -> Matrix4<f64> {
    (0..6).fold(Matrix4::identity(), |t, i| {
        t * dh_link(q[i], p.d[i], p.a[i], p.alpha[i])
    })
}

/// Analytic IK: up to eight joint solutions for a flange pose in the DH base frame, each in
/// `(-pi, pi]`. Branches that cannot reach the pose are left out. At the wrist singularity
/// (`sin theta5 ~ 0`) `theta6` is free and `theta6_hint` is used.
pub fn ik_analytic(p: &DhParams, target: &Isometry3<f64>, theta6_hint: f64) -> Vec<Joints> {
    let (d1, a2, a3, d4, d5, d6) = (p.d[0], p.a[1], p.a[2], p.d[3], p.d[4], p.d[5]);
    let r06 = target.rotation.to_rotation_matrix().into_inner();
    let p6 = target.translation.vector;
    let z6 = r06.column(2).into_owned();
    let p5 = p6 - z6 * d6;
    let mut out = Vec::with_capacity(8);
    let rxy = (p5.x * p5.x + p5.y * p5.y).sqrt();
    if rxy < d4.abs() {
        return out;
    }
    let phi = p5.y.atan2(p5.x);
    let beta = (d4 / rxy).asin();
    for theta1 in [phi + beta, phi + std::f64::consts::PI - beta] {
        let (s1, c1) = theta1.sin_cos();
        // z1 = (sin t1, -cos t1, 0): joints 2-4 turn about it; cos t5 = (p6 . z1 - d4) / d6.
        let c5 = (p6.x * s1 - p6.y * c1 - d4) / d6;
        if c5.abs() > 1.0 + 1e-9 {
            continue;
        }
        let t5abs = c5.clamp(-1.0, 1.0).acos();
        for theta5 in [t5abs, -t5abs] {
            let s5 = theta5.sin();
            // z1 seen from frame 6: (sin t5 cos t6, -sin t5 sin t6, cos t5).
            let z1 = Vector3::new(s1, -c1, 0.0);
            let v = r06.transpose() * z1;
            let theta6 = if s5.abs() < 1e-10 {
                theta6_hint
            } else {
                (-v.y / s5).atan2(v.x / s5)
            };
            // Frame 4 from the flange: T04 = T06 (T45 T56)^-1, then seen from frame 1.
            let t45 = dh_link(theta5, d5, 0.0, p.alpha[4]);
            let t56 = dh_link(theta6, d6, 0.0, p.alpha[5]);
            let t06 = target.to_homogeneous();
            let Some(inv456) = (t45 * t56).try_inverse() else {
                continue;
            };
            let t04 = t06 * inv456;
            let t01 = dh_link(theta1, d1, 0.0, p.alpha[0]);
            let Some(inv01) = t01.try_inverse() else {
                continue;
            };
            let t14 = inv01 * t04;
            let (px, py) = (t14[(0, 3)], t14[(1, 3)]);
            let c3 = (px * px + py * py - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
            if c3.abs() > 1.0 + 1e-9 {
                continue;
            }
            let t3abs = c3.clamp(-1.0, 1.0).acos();
            for theta3 in [t3abs, -t3abs] {
                let theta2 = py.atan2(px) - (a3 * theta3.sin()).atan2(a2 + a3 * theta3.cos());
                let theta234 = t14[(1, 0)].atan2(t14[(0, 0)]);
                let theta4 = theta234 - theta2 - theta3;
                out.push([theta1, theta2, theta3, theta4, theta5, theta6].map(wrap_pi));
            }
        }
    }
    out
}

/// Angle wrapped to `(-pi, pi]`.
pub fn wrap_pi(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    // `a % two_pi` is `a` itself inside (-2 pi, 2 pi), where nearly every angle is: skip the
    // division (the result is the same, bit for bit).
    let mut x = if a.abs() < two_pi { a } else { a % two_pi };
    if x <= -std::f64::consts::PI {
        x += two_pi;
    } else if x > std::f64::consts::PI {
        x -= two_pi;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

    fn iso(m: &Matrix4<f64>) -> Isometry3<f64> {
        let r: Matrix3<f64> = m.fixed_slice::<3, 3>(0, 0).into_owned();
        Isometry3::from_parts(
            Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    }

    #[test]
    fn home_pose_is_the_stretched_arm() {
        // All zeros: the arm lies along -x; flange at (a2 + a3, -(d4 + d6), d1 - d5).
        let t = fk_matrix(&UR3, &[0.0; 6]);
        assert!((t[(0, 3)] - (-0.24365 - 0.21325)).abs() < 1e-12);
        assert!((t[(1, 3)] - (-(0.11235 + 0.0819))).abs() < 1e-12);
        assert!((t[(2, 3)] - (0.1519 - 0.08535)).abs() < 1e-12);
    }

    #[test]
    fn analytic_ik_reproduces_the_pose_on_every_branch() {
        let configs = [
            [0.3, -1.2, 1.4, -0.5, 1.1, 0.7],
            [-2.0, -0.4, -1.9, 2.5, -0.8, -3.0],
            [1.0, -2.2, 0.6, -1.5, 2.2, 0.1],
        ];
        for (k, q) in configs.iter().enumerate() {
            let target = iso(&fk_matrix(&UR3, q));
            let sols = ik_analytic(&UR3, &target, 0.0);
            // A pose well inside the workspace has all eight; others fewer.
            if k == 0 {
                assert_eq!(
                    sols.len(),
                    8,
                    "eight branches for a pose inside the workspace"
                );
            }
            let mut found = false;
            for s in &sols {
                let t = fk_matrix(&UR3, s);
                let err = (t - target.to_homogeneous()).abs().max();
                assert!(err < 1e-9, "branch {s:?} misses the pose by {err}");
                found |= s.iter().zip(q).all(|(a, b)| wrap_pi(a - b).abs() < 1e-7);
            }
            assert!(found, "the original configuration is among the branches");
        }
    }
}
