//! The bimanual rig: two UR3 arms with the same base orientation, the gripper (TCP offset and
//! the direction in which the cable leaves it), a camera, and the workspace limits.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::Deserialize;

use super::arm::ArmModel;
use super::ik::{IkOptions, solve_flange};
use super::{Joints, RobotError};
use crate::geometry::rotation::rot_z;

/// The rig description shipped with the workbench (`robots/rig.toml`).
pub(crate) const DEFAULT_RIG_TOML: &str = include_str!("../../robots/rig.toml");
/// The UR3 URDF shipped with the workbench (`robots/ur3.urdf`).
pub(crate) const DEFAULT_UR3_URDF: &str = include_str!("../../robots/ur3.urdf");

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ArmSide {
    Right,
    Left,
}

impl ArmSide {
    pub fn name(self) -> &'static str {
        match self {
            ArmSide::Right => "right",
            ArmSide::Left => "left",
        }
    }
}

impl std::str::FromStr for ArmSide {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "right" | "r" => Ok(ArmSide::Right),
            "left" | "l" => Ok(ArmSide::Left),
            _ => Err(format!("unknown arm {s:?} (left or right)")),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct BaseSpec {
    base_xyz: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct GripperSpec {
    tcp_xyz: [f64; 3],
    cable_direction: [f64; 3],
    radius: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSpec {
    position: [f64; 3],
    look_at: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct WorkspaceSpec {
    min_height: f64,
    min_clearance: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    urdf: String,
    right: BaseSpec,
    left: BaseSpec,
    gripper: GripperSpec,
    camera: CameraSpec,
    workspace: WorkspaceSpec,
}

/// A pinhole camera pose: where it is and where it looks (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub position: Vector3<f64>,
    pub look_at: Vector3<f64>,
}

impl Camera {
    /// Unit viewing ray from the camera through `p`.
    pub(crate) fn ray(&self, p: &Vector3<f64>) -> Vector3<f64> {
        (p - self.position).normalize()
    }

    /// Camera pose: z along the optical axis, x to the right in the image, y down (OpenCV).
    pub fn pose(&self) -> Isometry3<f64> {
        let z = (self.look_at - self.position).normalize();
        let up = Vector3::z();
        let x = z.cross(&up).normalize();
        let y = z.cross(&x);
        let r = Matrix3::from_columns(&[x, y, z]);
        Isometry3::from_parts(
            Translation3::from(self.position),
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r)),
        )
    }
}

/// Joint values of both arms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigPose {
    pub right: Joints,
    pub left: Joints,
}

/// Why a pair of arm configurations is not allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Infeasible {
    #[error("{0}")]
    Limits(String),
    #[error("{arm} arm point {index} is {height:.3} m above the table (minimum {min:.3} m)")]
    TooLow {
        arm: &'static str,
        index: usize,
        height: f64,
        min: f64,
    },
    #[error("the arms come {distance:.3} m close (minimum {min:.3} m)")]
    Collision { distance: f64, min: f64 },
}

/// The two-arm rig.
#[derive(Debug, Clone)]
pub struct Rig {
    pub arm: ArmModel,
    /// Base positions in the world frame (dataset convention, same orientation for both).
    pub right_base: Vector3<f64>,
    pub left_base: Vector3<f64>,
    /// TCP in the flange frame [m].
    pub tcp_offset: Vector3<f64>,
    /// Direction in which the cable leaves the gripper, in the TCP frame.
    pub cable_direction: Unit<Vector3<f64>>,
    /// Radius of the gripper body around the flange-TCP axis [m].
    pub gripper_radius: f64,
    pub camera: Camera,
    pub min_height: f64,
    pub min_clearance: f64,
    /// Where it was read from (None for the built-in default).
    pub source: Option<PathBuf>,
}

/// Radius of the link capsules used for collision checks [m] (UR3 joints are 64-91 mm wide).
const LINK_RADIUS: f64 = 0.04;

impl Rig {
    /// The standard pose of the rig: grippers `distance` apart (centred at y = 35 cm), 30 cm in
    /// front of the right base, 25 cm high, facing each other.
    pub fn standard_poses(&self, distance: f64) -> (Isometry3<f64>, Isometry3<f64>) {
        let dir = Vector3::y();
        let face = |d: Vector3<f64>| {
            let z = d;
            let x = Vector3::x();
            let y = z.cross(&x);
            let frame =
                UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
                    nalgebra::Matrix3::from_columns(&[x, y, z]),
                ));
            frame
                * UnitQuaternion::rotation_between(
                    &self.cable_direction.into_inner(),
                    &Vector3::z(),
                )
                .unwrap_or_else(UnitQuaternion::identity)
        };
        (
            Isometry3::from_parts(
                Translation3::new(0.3, 0.35 - distance / 2.0, 0.25),
                face(dir),
            ),
            Isometry3::from_parts(
                Translation3::new(0.3, 0.35 + distance / 2.0, 0.25),
                face(-dir),
            ),
        )
    }

    /// The built-in rig (`robots/rig.toml` and `robots/ur3.urdf`, compiled in).
    pub fn builtin() -> Rig {
        let robot = urdf_rs::read_from_string(DEFAULT_UR3_URDF).expect("built-in URDF parses");
        let arm = ArmModel::from_urdf(&robot, Path::new("robots/ur3.urdf"))
            .expect("built-in URDF is a UR arm");
        Rig::from_toml(DEFAULT_RIG_TOML, Path::new("robots/rig.toml"), arm)
            .expect("built-in rig is valid")
    }

    /// Reads a rig TOML file; its `urdf` is resolved relative to the file.
    pub fn load(path: &Path) -> Result<Rig, RobotError> {
        let text = std::fs::read_to_string(path).map_err(|e| RobotError::File {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let file: RigFile = toml::from_str(&text).map_err(|e| RobotError::File {
            path: path.to_path_buf(),
            message: e.to_string().replace('\n', " "),
        })?;
        let urdf = path.parent().unwrap_or(Path::new(".")).join(&file.urdf);
        let arm = ArmModel::load(&urdf)?;
        let mut rig = Rig::from_toml(&text, path, arm)?;
        rig.source = Some(path.to_path_buf());
        Ok(rig)
    }

    fn from_toml(text: &str, path: &Path, arm: ArmModel) -> Result<Rig, RobotError> {
        let f: RigFile = toml::from_str(text).map_err(|e| RobotError::File {
            path: path.to_path_buf(),
            message: e.to_string().replace('\n', " "),
        })?;
        let dir = Vector3::from(f.gripper.cable_direction);
        if !(dir.norm() > 1e-9) {
            return Err(RobotError::Field {
                path: path.to_path_buf(),
                field: "gripper.cable_direction".into(),
                message: "must be a non-zero vector".into(),
            });
        }
        Ok(Rig {
            arm,
            right_base: Vector3::from(f.right.base_xyz),
            left_base: Vector3::from(f.left.base_xyz),
            tcp_offset: Vector3::from(f.gripper.tcp_xyz),
            cable_direction: Unit::new_normalize(dir),
            gripper_radius: f.gripper.radius,
            camera: Camera {
                position: Vector3::from(f.camera.position),
                look_at: Vector3::from(f.camera.look_at),
            },
            min_height: f.workspace.min_height,
            min_clearance: f.workspace.min_clearance,
            source: None,
        })
    }

    /// World pose of an arm's DH base frame: its position, turned 180 degrees about z.
    pub fn dh_base(&self, side: ArmSide) -> Isometry3<f64> {
        let p = match side {
            ArmSide::Right => self.right_base,
            ArmSide::Left => self.left_base,
        };
        Isometry3::from_parts(
            Translation3::from(p),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        )
    }

    /// Flange-to-TCP transform.
    pub(crate) fn flange_to_tcp(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.tcp_offset),
            UnitQuaternion::identity(),
        )
    }

    /// TCP pose in the world frame.
    pub fn tcp_world(&self, side: ArmSide, q: &Joints) -> Isometry3<f64> {
        self.dh_base(side) * self.arm.fk_flange(q) * self.flange_to_tcp()
    }

    /// Flange pose in the world frame.
    pub fn flange_world(&self, side: ArmSide, q: &Joints) -> Isometry3<f64> {
        self.dh_base(side) * self.arm.fk_flange(q)
    }

    /// IK for a world TCP pose, closest to `seed` within joint limits.
    pub fn ik_tcp(
        &self,
        side: ArmSide,
        tcp: &Isometry3<f64>,
        seed: &Joints,
    ) -> Result<Joints, RobotError> {
        let flange_dh = self.dh_base(side).inverse() * tcp * self.flange_to_tcp().inverse();
        solve_flange(
            &self.arm,
            &flange_dh,
            seed,
            &IkOptions::default(),
            side.name(),
        )
    }

    /// Joint origins, flange and TCP of one arm in the world frame.
    pub(crate) fn skeleton_world(&self, side: ArmSide, q: &Joints) -> Vec<Point3<f64>> {
        let base = self.dh_base(side);
        let mut pts: Vec<Point3<f64>> = self.arm.skeleton(q).iter().map(|p| base * p).collect();
        pts.push(self.tcp_world(side, q).translation.vector.into());
        pts
    }

    /// Checks joint limits, table clearance and the distance between the two arms.
    pub fn check_feasible(&self, pose: &RigPose) -> Result<(), Infeasible> {
        for q in [&pose.right, &pose.left] {
            self.arm
                .check_limits(q)
                .map_err(|e| Infeasible::Limits(e.to_string()))?;
        }
        let right = self.skeleton_world(ArmSide::Right, &pose.right);
        let left = self.skeleton_world(ArmSide::Left, &pose.left);
        for (arm, pts) in [("right", &right), ("left", &left)] {
            // Skip the shoulder joint (index 0), which sits on the base.
            for (i, p) in pts.iter().enumerate().skip(1) {
                if p.z < self.min_height {
                    return Err(Infeasible::TooLow {
                        arm,
                        index: i,
                        height: p.z,
                        min: self.min_height,
                    });
                }
            }
        }
        let min = self.min_clearance + 2.0 * LINK_RADIUS.max(self.gripper_radius);
        let mut closest = f64::INFINITY;
        for a in right.windows(2) {
            for b in left.windows(2) {
                closest = closest.min(segment_distance(&a[0], &a[1], &b[0], &b[1]));
            }
        }
        if closest < min {
            return Err(Infeasible::Collision {
                distance: closest,
                min,
            });
        }
        Ok(())
    }
}

/// Rotation of a flange in its arm's dataset base frame, from its rotation in the DH base
/// frame: the frame turned 180 degrees about z, `Rz(pi) R`.
pub(crate) fn dh_to_dataset_rotation(r_dh: &Matrix3<f64>) -> Matrix3<f64> {
    rot_z(std::f64::consts::PI) * r_dh
}

/// Shortest distance between segments `p0-p1` and `q0-q1` (Ericson, Real-Time Collision
/// Detection, 5.1.9).
pub(crate) fn segment_distance(
    p0: &Point3<f64>,
    p1: &Point3<f64>,
    q0: &Point3<f64>,
    q1: &Point3<f64>,
) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let (s, t);
    if a <= 1e-18 && e <= 1e-18 {
        return r.norm();
    }
    if a <= 1e-18 {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= 1e-18 {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > 1e-18 {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}
