//! The 3D scene: the two UR3 arms from their URDF, the grippers, cables, plans, scalars.

use nalgebra::{Isometry3, Vector3};

use super::{RecordError, rr};
use crate::dataset::{Sample, State};
use crate::robot::{ArmSide, Joints, Rig, VisualShape};
use rerun::RecordingStream;

/// Which cable a line strip shows; each has one colour everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CableRole {
    Initial,
    GroundTruth,
    Prediction,
    Desired,
    Executed,
}

impl CableRole {
    pub fn path(self) -> &'static str {
        match self {
            CableRole::Initial => "world/cable/initial",
            CableRole::GroundTruth => "world/cable/ground_truth",
            CableRole::Prediction => "world/cable/prediction",
            CableRole::Desired => "world/cable/desired",
            CableRole::Executed => "world/cable/executed",
        }
    }

    /// RGBA: the paper's figure colours where it has them (initial yellow, prediction light
    /// blue, desired dark blue).
    pub(crate) fn color(self) -> [u8; 4] {
        match self {
            CableRole::Initial => [235, 200, 40, 255],
            CableRole::GroundTruth => [40, 180, 80, 255],
            CableRole::Prediction => [110, 180, 255, 255],
            CableRole::Desired => [20, 50, 160, 255],
            CableRole::Executed => [220, 60, 200, 255],
        }
    }
}

/// Joint values of both arms for one picture, or why there are none.
#[derive(Debug, Clone, PartialEq)]
pub enum ArmPoses {
    Known {
        right: Joints,
        left: Joints,
    },
    /// The sample's TCP poses could not be reached by IK (the text is logged).
    Unreachable(String),
}

/// Where a dataset sample puts the right TCP in the world: the paper's files are relative to
/// it, so pictures of recorded data use the rig's standard pose.
pub(crate) const NOMINAL_RIGHT_TCP: [f64; 3] = [0.3, 0.15, 0.25];

/// +Z up, right-handed (the rig's frame), for the 3D views: at the root, which is their origin
/// (a view takes the orientation logged at its origin or above it, so one logged at `/world`
/// alone left them with the viewer's default up axis), and at `/world` for views of it.
pub(super) fn log_world(rec: &RecordingStream) -> Result<(), RecordError> {
    for path in ["/", "world"] {
        rr(rec.log_static(path, &rerun::ViewCoordinates::RIGHT_HAND_Z_UP()))?;
    }
    Ok(())
}

fn v3(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn transform(p: &Isometry3<f64>) -> rerun::Transform3D {
    let q = p.rotation.quaternion().coords;
    rerun::Transform3D::from_translation(v3(&p.translation.vector)).with_quaternion(
        rerun::Quaternion::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32]),
    )
}

/// World poses of every link of an arm at joints `q`, with their entity paths: the values
/// the recording logs (tested against forward kinematics).
pub fn arm_link_transforms(rig: &Rig, side: ArmSide, q: &Joints) -> Vec<(String, Isometry3<f64>)> {
    let base = rig.dh_base(side);
    rig.arm
        .link_poses(q)
        .into_iter()
        .map(|(name, pose)| {
            (
                format!("world/robots/{}/links/{name}", side.name()),
                base * pose,
            )
        })
        .collect()
}

/// The arms' geometry (static, in link frames), once per recording.
pub(crate) fn log_robot_geometry(rec: &RecordingStream, rig: &Rig) -> Result<(), RecordError> {
    for side in [ArmSide::Right, ArmSide::Left] {
        for (i, v) in rig.arm.visuals().iter().enumerate() {
            let path = format!("world/robots/{}/links/{}/visual_{i}", side.name(), v.link);
            let color = rerun::Color::from_unmultiplied_rgba(
                (v.rgba[0] * 255.0) as u8,
                (v.rgba[1] * 255.0) as u8,
                (v.rgba[2] * 255.0) as u8,
                (v.rgba[3] * 255.0) as u8,
            );
            rr(rec.log_static(path.clone(), &transform(&v.origin)))?;
            match &v.shape {
                VisualShape::Cylinder { radius, length } => rr(rec.log_static(
                    path,
                    &rerun::Cylinders3D::from_lengths_and_radii([*length as f32], [*radius as f32])
                        .with_colors([color]),
                ))?,
                VisualShape::Capsule { radius, length } => rr(rec.log_static(
                    path,
                    &rerun::Capsules3D::from_lengths_and_radii([*length as f32], [*radius as f32])
                        .with_colors([color]),
                ))?,
                VisualShape::Box { size } => rr(rec.log_static(
                    path,
                    &rerun::Boxes3D::from_sizes([[size[0] as f32, size[1] as f32, size[2] as f32]])
                        .with_colors([color]),
                ))?,
                VisualShape::Sphere { radius } => rr(rec.log_static(
                    path,
                    &rerun::Ellipsoids3D::from_half_sizes([[*radius as f32; 3]])
                        .with_colors([color]),
                ))?,
                VisualShape::Mesh { filename } => rr(rec.log_static(
                    path,
                    &rerun::TextLog::new(format!("mesh {filename} not drawn")),
                ))?,
            }
        }
        // The gripper: a body from the flange to the TCP, in the TCP frame.
        let g = format!("world/grippers/{}", side.name());
        let len = rig.tcp_offset.norm() as f32;
        rr(rec.log_static(
            format!("{g}/body"),
            &rerun::Cylinders3D::from_lengths_and_radii([len], [rig.gripper_radius as f32 * 0.6])
                .with_centers([[0.0, 0.0, -len / 2.0]])
                .with_colors([rerun::Color::from_rgb(80, 80, 90)]),
        ))?;
        rr(rec.log_static(
            format!("{g}/axes"),
            &rerun::Arrows3D::from_vectors([
                [0.05f32, 0.0, 0.0],
                [0.0, 0.05, 0.0],
                [0.0, 0.0, 0.05],
            ])
            .with_colors([
                rerun::Color::from_rgb(230, 40, 40),
                rerun::Color::from_rgb(40, 200, 40),
                rerun::Color::from_rgb(40, 80, 230),
            ]),
        ))?;
    }
    Ok(())
}

/// Poses the arms (link transforms) and the grippers at the current time.
pub(crate) fn log_arms(
    rec: &RecordingStream,
    rig: &Rig,
    right: &Joints,
    left: &Joints,
) -> Result<(), RecordError> {
    for (side, q) in [(ArmSide::Right, right), (ArmSide::Left, left)] {
        for (path, pose) in arm_link_transforms(rig, side, q) {
            rr(rec.log(path, &transform(&pose)))?;
        }
        rr(rec.log(
            format!("world/grippers/{}", side.name()),
            &transform(&rig.tcp_world(side, q)),
        ))?;
    }
    Ok(())
}

/// A cable state (points relative to `origin`, the right TCP in the world) as a line strip
/// with its points.
pub(crate) fn log_cable(
    rec: &RecordingStream,
    role: CableRole,
    state: &State,
    origin: &Vector3<f64>,
) -> Result<(), RecordError> {
    let pts: Vec<[f32; 3]> = state.iter().map(|p| v3(&(p + origin))).collect();
    let c = role.color();
    let color = rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3]);
    rr(rec.log(
        role.path(),
        &rerun::LineStrips3D::new([pts.clone()])
            .with_colors([color])
            .with_radii([rerun::Radius::new_scene_units(0.0025)]),
    ))?;
    rr(rec.log(
        format!("{}/points", role.path()),
        &rerun::Points3D::new(pts)
            .with_colors([color])
            .with_radii([rerun::Radius::new_scene_units(0.003)]),
    ))?;
    Ok(())
}

pub fn clear(rec: &RecordingStream, path: &str) -> Result<(), RecordError> {
    rr(rec.log(path, &rerun::Clear::recursive()))
}

/// Joint values for a sample's TCP poses by IK (seeded near `seed`), or why not.
pub(crate) fn solve_arms(
    rig: &Rig,
    right: &Isometry3<f64>,
    left: &Isometry3<f64>,
    seed: &(Joints, Joints),
) -> ArmPoses {
    match (
        rig.ik_tcp(ArmSide::Right, right, &seed.0),
        rig.ik_tcp(ArmSide::Left, left, &seed.1),
    ) {
        (Ok(r), Ok(l)) => ArmPoses::Known { right: r, left: l },
        (Err(e), _) | (_, Err(e)) => ArmPoses::Unreachable(e.to_string()),
    }
}

/// One sample: arms (given or by IK), cables, scalars and a description, at the current time.
#[allow(clippy::too_many_arguments)]
pub(crate) fn log_sample(
    rec: &RecordingStream,
    rig: &Rig,
    s: &Sample,
    arms: &ArmPoses,
    right_tcp: &Vector3<f64>,
    prediction: Option<&State>,
    description: &str,
) -> Result<(), RecordError> {
    match arms {
        ArmPoses::Known { right, left } => log_arms(rec, rig, right, left)?,
        ArmPoses::Unreachable(why) => {
            rr(rec.log(
                "sample/description",
                &rerun::TextLog::new(format!("arms not drawn: {why}"))
                    .with_level(rerun::TextLogLevel::WARN),
            ))?;
        }
    }
    log_cable(rec, CableRole::Initial, &s.state_0, right_tcp)?;
    log_cable(rec, CableRole::GroundTruth, &s.state_1, right_tcp)?;
    let motion = crate::geometry::l3(&s.state_1, &s.state_0);
    if let Some(p) = prediction {
        log_cable(rec, CableRole::Prediction, p, right_tcp)?;
        let err = crate::geometry::l3(&s.state_1, p);
        rr(rec.log("metrics/l3_cm", &rerun::Scalars::new([100.0 * err])))?;
        rr(rec.log(
            "metrics/relative_error",
            &rerun::Scalars::new([err / motion]),
        ))?;
    } else {
        rr(rec.log("metrics/l3_cm", &rerun::Scalars::new([100.0 * motion])))?;
    }
    rr(rec.log(
        "sample/description",
        &rerun::TextLog::new(description.to_string()),
    ))?;
    Ok(())
}

/// Training curves at the current epoch.
pub(crate) fn log_epoch(
    rec: &RecordingStream,
    r: &crate::progress::EpochReport,
) -> Result<(), RecordError> {
    rec.set_time_sequence("epoch", r.epoch as i64);
    rec.set_time_sequence("step", r.step as i64);
    rr(rec.log("train/loss", &rerun::Scalars::new([r.train_loss])))?;
    rr(rec.log("train/val_loss", &rerun::Scalars::new([r.val_loss])))?;
    rr(rec.log(
        "train/val_median_rel",
        &rerun::Scalars::new([r.val_median_rel]),
    ))?;
    Ok(())
}

/// One CEM iteration: every candidate's predicted cable coloured by cost (green = low, red =
/// high), the elites, the mean's prediction.
pub(crate) fn log_cem_iteration(
    rec: &RecordingStream,
    iteration: usize,
    candidates: &[State],
    costs: &[f64],
    elites: &[usize],
    mean: Option<&State>,
    right_tcp: &Vector3<f64>,
) -> Result<(), RecordError> {
    rec.set_time_sequence("iteration", iteration as i64);
    let strip = |s: &State| {
        s.iter()
            .map(|p| v3(&(p + right_tcp)))
            .collect::<Vec<[f32; 3]>>()
    };
    let (lo, hi) = costs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), c| {
            (a.min(*c), b.max(*c))
        });
    let colors: Vec<rerun::Color> = costs
        .iter()
        .map(|c| {
            let t = if hi > lo {
                ((c - lo) / (hi - lo)) as f32
            } else {
                0.0
            };
            rerun::Color::from_unmultiplied_rgba(
                (40.0 + 200.0 * t) as u8,
                (200.0 - 160.0 * t) as u8,
                60,
                110,
            )
        })
        .collect();
    rr(rec.log(
        "plan/candidates",
        &rerun::LineStrips3D::new(candidates.iter().map(strip))
            .with_colors(colors)
            .with_radii([rerun::Radius::new_scene_units(0.001)]),
    ))?;
    rr(rec.log(
        "plan/elites",
        &rerun::LineStrips3D::new(elites.iter().map(|&i| strip(&candidates[i])))
            .with_colors([rerun::Color::from_rgb(255, 255, 255)])
            .with_radii([rerun::Radius::new_scene_units(0.0015)]),
    ))?;
    if let Some(m) = mean {
        rr(rec.log(
            "plan/mean",
            &rerun::LineStrips3D::new([strip(m)])
                .with_colors([rerun::Color::from_rgb(255, 140, 0)])
                .with_radii([rerun::Radius::new_scene_units(0.002)]),
        ))?;
    }
    rr(rec.log("plan/best_cost", &rerun::Scalars::new([lo])))?;
    Ok(())
}

/// The chosen move's predicted cable.
pub(crate) fn log_chosen(
    rec: &RecordingStream,
    state: &State,
    right_tcp: &Vector3<f64>,
) -> Result<(), RecordError> {
    let pts: Vec<[f32; 3]> = state.iter().map(|p| v3(&(p + right_tcp))).collect();
    rr(rec.log(
        "plan/chosen",
        &rerun::LineStrips3D::new([pts])
            .with_colors([rerun::Color::from_rgb(255, 60, 60)])
            .with_radii([rerun::Radius::new_scene_units(0.0025)]),
    ))
}

/// A bar chart (an experiment figure).
pub(crate) fn log_bar_chart(
    rec: &RecordingStream,
    name: &str,
    values: &[f64],
) -> Result<(), RecordError> {
    rr(rec.log_static(
        format!("figures/{name}"),
        &rerun::BarChart::new(values.to_vec()),
    ))
}
