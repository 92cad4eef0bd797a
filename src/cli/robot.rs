//! `dlo robot fk|ik`.

use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::geometry::rotation::rot_z;
use crate::robot::rig::dh_to_dataset_rotation;
use crate::robot::{ArmSide, Joints, Rig};

/// Parses `"x y z qx qy qz qw"` (spaces or commas).
pub(crate) fn parse_pose(text: &str, what: &str) -> Result<Isometry3<f64>> {
    let v: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .enumerate()
        .map(|(i, s)| {
            s.parse::<f64>()
                .with_context(|| format!("{what}: field {} ({s:?}) is not a number", i + 1))
        })
        .collect::<Result<_>>()?;
    if v.len() != 7 {
        bail!(
            "{what}: expected 7 numbers \"x y z qx qy qz qw\", got {}",
            v.len()
        );
    }
    let q = nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]);
    let n = q.norm();
    if !(n.is_finite() && (n - 1.0).abs() < 1e-3) {
        bail!(
            "{what}: quaternion ({}, {}, {}, {}) has norm {n:.6}, not 1",
            v[3],
            v[4],
            v[5],
            v[6]
        );
    }
    Ok(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

fn pose_json(p: &Isometry3<f64>) -> serde_json::Value {
    let t = p.translation.vector;
    let q = p.rotation.quaternion().coords;
    serde_json::json!({ "position": [t.x, t.y, t.z], "quaternion_xyzw": [q.x, q.y, q.z, q.w] })
}

fn pose_line(p: &Isometry3<f64>) -> String {
    let t = p.translation.vector;
    let q = p.rotation.quaternion().coords;
    format!(
        "position [m] {:>9.5} {:>9.5} {:>9.5}   quaternion (x y z w) {:>8.5} {:>8.5} {:>8.5} {:>8.5}",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w
    )
}

/// A pose in the DH base frame seen from the dataset base frame (turned 180 degrees about z).
fn to_dataset(p: &Isometry3<f64>) -> Isometry3<f64> {
    let rz = rot_z(std::f64::consts::PI);
    let r = dh_to_dataset_rotation(&p.rotation.to_rotation_matrix().into_inner());
    Isometry3::from_parts(
        Translation3::from(rz * p.translation.vector),
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r)),
    )
}

fn from_dataset(p: &Isometry3<f64>) -> Isometry3<f64> {
    // The turn by 180 degrees about z is its own inverse.
    to_dataset(p)
}

#[derive(Debug, Clone, clap::Subcommand)]
/// `dlo robot …`.
pub enum RobotCmd {
    /// Flange and TCP pose for joint values.
    Fk {
        /// Which arm: left or right.
        #[arg(long)]
        arm: ArmSide,
        /// Six joint values [rad], base to wrist 3.
        #[arg(long, num_args = 6, allow_hyphen_values = true)]
        joints: Vec<f64>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Joint values for a TCP (or flange) pose in the arm's base frame.
    Ik {
        /// Which arm: left or right.
        #[arg(long)]
        arm: ArmSide,
        /// Target pose "x y z qx qy qz qw".
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        /// The pose is in the dataset's base frame (default: the controller's DH base frame).
        #[arg(long)]
        dataset_frame: bool,
        /// The pose is the flange's, not the TCP's.
        #[arg(long)]
        flange: bool,
        /// Joint values [rad] to start from and stay close to (six, base to wrist 3).
        #[arg(long, num_args = 6, allow_hyphen_values = true)]
        start_joints: Option<Vec<f64>>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

impl RobotCmd {
    pub fn run(self, g: &super::Globals) -> Result<()> {
        match self {
            RobotCmd::Fk { arm, joints, json } => fk(&g.rig()?, arm, &joints, json),
            RobotCmd::Ik {
                arm,
                pose,
                dataset_frame,
                flange,
                start_joints,
                json,
            } => ik(
                &g.rig()?,
                arm,
                &pose,
                dataset_frame,
                flange,
                start_joints.as_deref(),
                json,
            ),
        }
    }
}

/// `dlo robot fk`.
pub fn fk(rig: &Rig, side: ArmSide, joints: &[f64], json: bool) -> Result<()> {
    let q: Joints = joints
        .try_into()
        .map_err(|_| anyhow::anyhow!("--joints needs 6 values, got {}", joints.len()))?;
    rig.arm.check_limits(&q)?;
    let flange = rig.arm.fk_flange(&q);
    let tcp = flange * rig.flange_to_tcp();
    if json {
        let v = serde_json::json!({
            "arm": side.name(),
            "joints": q,
            "dh_base": { "flange": pose_json(&flange), "tcp": pose_json(&tcp) },
            "dataset_base": { "flange": pose_json(&to_dataset(&flange)), "tcp": pose_json(&to_dataset(&tcp)) },
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("{} arm, joints [rad] {:?}", side.name(), q);
        println!("in the arm's base frame, UR controller (DH) convention:");
        println!("  flange  {}", pose_line(&flange));
        println!("  tcp     {}", pose_line(&tcp));
        println!("in the dataset's base frame (the DH base turned 180 degrees about z):");
        println!("  flange  {}", pose_line(&to_dataset(&flange)));
        println!("  tcp     {}", pose_line(&to_dataset(&tcp)));
    }
    Ok(())
}

/// `dlo robot ik`.
pub fn ik(
    rig: &Rig,
    side: ArmSide,
    pose: &str,
    dataset_frame: bool,
    flange: bool,
    seed: Option<&[f64]>,
    json: bool,
) -> Result<()> {
    let target = parse_pose(pose, "--pose")?;
    let target = if dataset_frame {
        from_dataset(&target)
    } else {
        target
    };
    let flange_target = if flange {
        target
    } else {
        target * rig.flange_to_tcp().inverse()
    };
    let seed: Joints = match seed {
        Some(s) => s
            .try_into()
            .map_err(|_| anyhow::anyhow!("--seed needs 6 values, got {}", s.len()))?,
        None => crate::robot::HOME_JOINTS,
    };
    let q = crate::robot::ik::solve_flange(
        &rig.arm,
        &flange_target,
        &seed,
        &Default::default(),
        side.name(),
    )?;
    let check = rig.arm.fk_flange(&q);
    let err = crate::robot::ik::pose_error(&flange_target, &check);
    let (ep, er) = (
        Vector3::new(err[0], err[1], err[2]).norm(),
        Vector3::new(err[3], err[4], err[5]).norm(),
    );
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "arm": side.name(), "joints": q, "position_error_m": ep, "rotation_error_rad": er })
            )?
        );
    } else {
        println!(
            "{} arm joints [rad]: {}",
            side.name(),
            q.iter()
                .map(|v| format!("{v:.6}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        println!(
            "forward kinematics check: position error {ep:.2e} m, rotation error {er:.2e} rad"
        );
    }
    Ok(())
}
