//! Geometry: rotations and their representations, frames, cubic B-splines and the L3 metric.

pub mod l3;
pub mod pose;
pub mod rotation;
pub mod spline;

pub use l3::{l3, l3_ratio, polyline_length};
pub use pose::{PoseArray, pose_from_array, pose_to_array};
pub use rotation::{AxisAngle, EulerXyz, Quat, relative_rotation, rotation_defect};
pub use spline::{BSpline, resample_equidistant};

/// Errors of geometric constructions.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum GeometryError {
    #[error("spline fit needs at least {need} points, got {got}")]
    TooFewPoints { got: usize, need: usize },
    #[error("degenerate input: {reason}")]
    Degenerate { reason: String },
    #[error("invalid spline: {reason}")]
    BadSpline { reason: String },
}
