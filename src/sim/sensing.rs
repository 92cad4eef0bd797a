//! What an RGB-D cable tracker would report (the paper's section IV-A, emulated).
//!
//! The exact state is the paper's construction applied to the simulated cable: a cubic
//! B-spline through the rod's nodes (which include both TCPs) resampled at 64 points
//! equidistant in arc length. The sensed state perturbs the points the camera sees along its
//! viewing ray (depth noise, the dominant error of a time-of-flight camera on a thin object)
//! and across it (smaller lateral noise), ignores the measured depth of points near a gripper
//! (the paper neglects them and relies on the B-spline), and refits the spline through both
//! TCPs, which come from the robots' kinematics and are exact.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dataset::{N_POINTS, State};
use crate::geometry::GeometryError;
use crate::geometry::spline::{BSpline, DEFAULT_CONTROL_POINTS};
use crate::rng::Rng;
use crate::robot::rig::Camera;

/// Tracker noise model [m].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensingParams {
    /// Standard deviation of the error along the camera ray.
    pub depth_noise: f64,
    /// Standard deviation of the error across the ray (each of two directions).
    pub lateral_noise: f64,
    /// Points closer than this to a TCP are not measured; the spline interpolates them.
    pub gripper_blind_radius: f64,
    /// Control points of the fitted spline.
    pub control_points: usize,
}

impl Default for SensingParams {
    fn default() -> Self {
        SensingParams {
            depth_noise: 0.0025,
            lateral_noise: 0.0007,
            gripper_blind_radius: 0.03,
            control_points: DEFAULT_CONTROL_POINTS,
        }
    }
}

impl SensingParams {
    /// No noise: the sensed state equals the exact one.
    pub fn exact() -> Self {
        SensingParams {
            depth_noise: 0.0,
            lateral_noise: 0.0,
            gripper_blind_radius: 0.0,
            ..SensingParams::default()
        }
    }
}

fn to_state(points: &[Vector3<f64>]) -> State {
    std::array::from_fn(|i| points[i])
}

/// The exact state (world frame): spline through the nodes, 64 points equidistant in arc
/// length from the right TCP (`nodes[0]`) to the left TCP (last node).
pub fn exact_state(nodes: &[Vector3<f64>], control_points: usize) -> Result<State, GeometryError> {
    let pts = BSpline::fit(nodes, control_points.min(nodes.len()))?.resample_arc_length(N_POINTS);
    Ok(to_state(&pts))
}

/// The sensed state (world frame) of an exact state, with `rng` drawing the noise.
pub(crate) fn sensed_state(
    exact: &State,
    camera: &Camera,
    params: &SensingParams,
    rng: &mut Rng,
) -> Result<State, GeometryError> {
    if params.depth_noise == 0.0
        && params.lateral_noise == 0.0
        && params.gripper_blind_radius == 0.0
    {
        return Ok(*exact);
    }
    let (right, left) = (exact[0], exact[N_POINTS - 1]);
    let mut measured = vec![right];
    for p in exact.iter().take(N_POINTS - 1).skip(1) {
        // Draw for every point, seen or not, so the noise of one point does not depend on
        // which others were hidden.
        let (zd, z1, z2) = (rng.normal(), rng.normal(), rng.normal());
        if (p - right).norm() < params.gripper_blind_radius
            || (p - left).norm() < params.gripper_blind_radius
        {
            continue;
        }
        let ray = camera.ray(p);
        let side = if ray.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = ray.cross(&side).normalize();
        let v = ray.cross(&u);
        measured.push(
            p + ray * (zd * params.depth_noise)
                + u * (z1 * params.lateral_noise)
                + v * (z2 * params.lateral_noise),
        );
    }
    measured.push(left);
    let pts = BSpline::fit(&measured, params.control_points.min(measured.len()))?
        .resample_arc_length(N_POINTS);
    Ok(to_state(&pts))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{l3, polyline_length};

    fn arc_nodes() -> Vec<Vector3<f64>> {
        (0..=40)
            .map(|i| {
                let a = std::f64::consts::PI * i as f64 / 40.0;
                Vector3::new(0.3, 0.2 - 0.2 * a.cos(), -0.2 * a.sin() + 0.25)
            })
            .collect()
    }

    #[test]
    fn exact_state_keeps_ends_and_length() {
        let nodes = arc_nodes();
        let s = exact_state(&nodes, 16).unwrap();
        assert!((s[0] - nodes[0]).norm() < 1e-12 && (s[63] - nodes[40]).norm() < 1e-12);
        let want = std::f64::consts::PI * 0.2;
        assert!((polyline_length(&s) - want).abs() < 2e-3 * want);
    }

    #[test]
    fn noise_is_of_the_requested_size_and_ends_stay_exact() {
        let exact = exact_state(&arc_nodes(), 16).unwrap();
        let cam = Camera {
            position: Vector3::new(1.2, 0.2, 0.5),
            look_at: Vector3::new(0.3, 0.2, 0.1),
        };
        let params = SensingParams::default();
        let mut rng = Rng::new(3);
        let errs: Vec<f64> = (0..200)
            .map(|_| {
                l3(
                    &exact,
                    &sensed_state(&exact, &cam, &params, &mut rng).unwrap(),
                )
            })
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        // Spline smoothing averages ~4 points per control span: well under the raw 2.5 mm.
        assert!(mean > 2e-4 && mean < 2.5e-3, "mean sensing error {mean}");
        let s = sensed_state(&exact, &cam, &params, &mut rng).unwrap();
        assert!((s[0] - exact[0]).norm() < 1e-12 && (s[63] - exact[63]).norm() < 1e-12);
        assert_eq!(
            sensed_state(&exact, &cam, &SensingParams::exact(), &mut rng).unwrap(),
            exact
        );
    }
}
