//! Poses as flat arrays, the form files and plans store them in.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// A pose as `[x, y, z, qx, qy, qz, qw]`.
pub type PoseArray = [f64; 7];

pub fn pose_to_array(p: &Isometry3<f64>) -> PoseArray {
    let t = p.translation.vector;
    let q = p.rotation.quaternion().coords;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

pub fn pose_from_array(a: &PoseArray) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(a[0], a[1], a[2]),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(a[6], a[3], a[4], a[5])),
    )
}
