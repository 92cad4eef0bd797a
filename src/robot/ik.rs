//! Inverse kinematics of one arm: the closed-form UR solution on all eight branches, each
//! polished by Newton steps on the URDF's own forward kinematics, filtered by joint limits and
//! verified; a damped least-squares search from several restarts covers URDFs that deviate
//! from the DH table. A failure is reported, never a wrong pose.

use nalgebra::{Isometry3, Matrix6, Vector3, Vector6};

use super::arm::ArmModel;
use super::dh::{self, wrap_pi};
use super::{Joints, RobotError};
use crate::geometry::AxisAngle;

#[derive(Debug, Clone, Copy)]
pub struct IkOptions {
    /// Largest accepted position error of the solution [m].
    pub position_tol: f64,
    /// Largest accepted orientation error of the solution [rad].
    pub rotation_tol: f64,
    /// Restarts of the numerical fallback.
    pub restarts: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            position_tol: 1e-9,
            rotation_tol: 1e-9,
            restarts: 8,
        }
    }
}

/// Pose error `(position, rotation vector)` of `actual` relative to `target`, in the base frame.
pub(crate) fn pose_error(target: &Isometry3<f64>, actual: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - actual.translation.vector;
    let dr = target.rotation.to_rotation_matrix().into_inner()
        * actual
            .rotation
            .to_rotation_matrix()
            .into_inner()
            .transpose();
    let w = AxisAngle::from_matrix(&dr).0;
    Vector6::new(dp.x, dp.y, dp.z, w.x, w.y, w.z)
}

fn error_norms(e: &Vector6<f64>) -> (f64, f64) {
    (
        Vector3::new(e[0], e[1], e[2]).norm(),
        Vector3::new(e[3], e[4], e[5]).norm(),
    )
}

/// Geometric Jacobian of the URDF forward kinematics: in closed form from the joint frames,
/// or by central differences when the URDF is not a plain serial chain.
fn jacobian(arm: &ArmModel, q: &Joints) -> Matrix6<f64> {
    if let Some((_, j)) = arm.fk_jacobian(q) {
        return j;
    }
    let h = 1e-7;
    let mut j = Matrix6::zeros();
    let base = arm.fk_flange(q);
    for i in 0..6 {
        let mut qp = *q;
        let mut qm = *q;
        qp[i] += h;
        qm[i] -= h;
        let ep = pose_error(&arm.fk_flange(&qp), &base);
        let em = pose_error(&arm.fk_flange(&qm), &base);
        j.set_column(i, &((ep - em) / (2.0 * h)));
    }
    j
}

/// Damped Newton iterations on the pose error. Returns the joints and the final error.
fn refine(
    arm: &ArmModel,
    target: &Isometry3<f64>,
    q0: Joints,
    iters: usize,
    damping: f64,
) -> (Joints, Vector6<f64>) {
    let mut q = q0;
    let mut e = pose_error(target, &arm.fk_flange(&q));
    for _ in 0..iters {
        let (ep, er) = error_norms(&e);
        if ep < 1e-13 && er < 1e-13 {
            break;
        }
        let jm = jacobian(arm, &q);
        let jt = jm.transpose();
        let a = jm * jt + Matrix6::identity() * (damping * damping);
        let Some(step) = a.lu().solve(&e).map(|y| jt * y) else {
            break;
        };
        let mut qn = q;
        for i in 0..6 {
            qn[i] += step[i];
        }
        let en = pose_error(target, &arm.fk_flange(&qn));
        if en.norm() < e.norm() {
            q = qn;
            e = en;
        } else {
            break;
        }
    }
    (q, e)
}

/// The representative of `q` (adding multiples of 2 pi per joint) within limits that is
/// closest to `seed`, if any.
fn closest_within_limits(arm: &ArmModel, q: &Joints, seed: &Joints) -> Option<Joints> {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut out = [0.0; 6];
    let limits = arm.limits();
    for i in 0..6 {
        let (lo, hi) = limits[i];
        let base = seed[i] + wrap_pi(q[i] - seed[i]);
        let mut best: Option<f64> = None;
        for k in -2..=2 {
            let v = base + k as f64 * two_pi;
            if v >= lo && v <= hi && best.is_none_or(|b| (v - seed[i]).abs() < (b - seed[i]).abs())
            {
                best = Some(v);
            }
        }
        out[i] = best?;
    }
    Some(out)
}

fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    // Wrist joints move cheaply; weight the big joints more, as a motion planner would.
    const W: [f64; 6] = [3.0, 3.0, 2.0, 1.0, 1.0, 1.0];
    a.iter()
        .zip(b)
        .zip(W)
        .map(|((x, y), w)| w * (x - y) * (x - y))
        .sum()
}

/// IK for the flange pose `target` (DH base frame): the solution within joint limits closest
/// to `seed`. `arm_name` is used in the error.
pub fn solve_flange(
    arm: &ArmModel,
    target: &Isometry3<f64>,
    seed: &Joints,
    opts: &IkOptions,
    arm_name: &str,
) -> Result<Joints, RobotError> {
    let accept = |e: &Vector6<f64>| {
        let (ep, er) = error_norms(e);
        ep <= opts.position_tol && er <= opts.rotation_tol
    };
    let mut best: Option<(f64, Joints)> = None;
    let mut reached_outside_limits = false;
    let mut consider = |q: Joints, e: &Vector6<f64>, best: &mut Option<(f64, Joints)>| {
        if !accept(e) {
            return;
        }
        match closest_within_limits(arm, &q, seed) {
            Some(ql) => {
                let d = joint_distance(&ql, seed);
                if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                    *best = Some((d, ql));
                }
            }
            None => reached_outside_limits = true,
        }
    };
    let branches = dh::ik_analytic(&dh::UR3, target, seed[5]);
    // Nearest branch first. `sqrt(joint_distance)` is a weighted Euclidean norm, so a branch
    // whose closed-form joints lie farther from the seed than the best polished solution by
    // more than polishing moves joints (estimated as twice the largest correction seen so far) cannot win and is
    // not polished: with the UR3 URDF, which matches the DH table, one branch is polished.
    let mut order: Vec<(f64, Joints)> = branches
        .iter()
        .map(|q| {
            (
                closest_within_limits(arm, q, seed)
                    .map_or(f64::INFINITY, |ql| joint_distance(&ql, seed)),
                *q,
            )
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut moved = 0.0f64;
    for (d, q0) in &order {
        if best
            .as_ref()
            .is_some_and(|(bd, _)| d.sqrt() > bd.sqrt() + 2.0 * moved + 1e-6)
        {
            break;
        }
        let (q, e) = refine(arm, target, *q0, 4, 0.0);
        moved = moved.max(joint_distance(&q, q0).sqrt());
        consider(q, &e, &mut best);
    }
    // An arm that is exactly the DH table is out of reach where the closed form finds no
    // branch; a search would only spend time (most rejected CEM candidates end here).
    let out_of_reach = branches.is_empty() && arm.matches_dh();
    if best.is_none() && !out_of_reach {
        // Numerical fallback: from the seed and from deterministic restarts spread over the
        // joint ranges (a fixed low-discrepancy pattern keeps results reproducible).
        for r in 0..=opts.restarts {
            let start: Joints = if r == 0 {
                *seed
            } else {
                std::array::from_fn(|i| {
                    let u = ((r as f64) * (0.618_033_988_75 + 0.1 * i as f64)).fract();
                    -std::f64::consts::PI + 2.0 * std::f64::consts::PI * u
                })
            };
            let (q, _) = refine(arm, target, start, 60, 1e-3);
            // Undamped steps finish the convergence (refine never accepts a worse step).
            let (q, e) = refine(arm, target, q, 6, 0.0);
            consider(q, &e, &mut best);
            if best.is_some() {
                break;
            }
        }
    }
    match best {
        Some((_, q)) => Ok(q),
        None => {
            let reason = if reached_outside_limits {
                "the pose is reachable only outside the joint limits".to_string()
            } else if branches.is_empty() {
                format!(
                    "the flange position ({:.4}, {:.4}, {:.4}) m is out of reach",
                    target.translation.x, target.translation.y, target.translation.z
                )
            } else {
                "no branch converged to the pose".to_string()
            };
            Err(RobotError::Unreachable {
                arm: arm_name.into(),
                reason,
            })
        }
    }
}
