//! The robots: the UR3 loaded from its URDF, its kinematics, and the two-arm rig.
//!
//! Frames (see `robots/rig.toml`): each arm has the UR controller's base frame (DH convention,
//! the URDF's `base_link`) and the dataset's base frame, which is the former turned 180 degrees
//! about z. The world frame is the right arm's dataset base frame; both dataset base frames have
//! the same orientation, so rotations of the two arms are directly comparable.

pub mod arm;
pub mod dh;
pub mod ik;
pub mod rig;

pub use arm::{ArmModel, LinkVisual, VisualShape};
pub use ik::IkOptions;
pub use rig::{ArmSide, Rig, RigPose};

/// Joint values of one arm [rad], base to wrist 3.
pub(crate) type Joints = [f64; 6];

/// The joint values IK starts near when nothing better is known: the UR "home" pose as the
/// controller displays it, to four decimals (not exactly +-pi/2; kept as written so that
/// every IK result, and everything generated from it, stays the same).
#[allow(clippy::approx_constant)]
pub const HOME_JOINTS: Joints = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0];

/// Errors of robot models and kinematics.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RobotError {
    #[error("{}: {message}", path.display())]
    File {
        path: std::path::PathBuf,
        message: String,
    },
    #[error("{}: field {field}: {message}", path.display())]
    Field {
        path: std::path::PathBuf,
        field: String,
        message: String,
    },
    #[error("joint {joint}: {value:.6} rad is outside its limits [{min:.6}, {max:.6}]")]
    OutOfLimit {
        joint: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("no inverse kinematics solution for the {arm} arm: {reason}")]
    Unreachable { arm: String, reason: String },
}
