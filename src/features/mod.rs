//! Input representations (the paper's section III-A): how a sample becomes network inputs.
//!
//! - rotation: quaternion (x, y, z, w; w >= 0), rotation matrix (9, row-major), axis-angle (3);
//! - move: the end pose (`R_l_1`, `R_r_1`, `t_l_1`) or the difference (`R_l_0^T R_l_1`,
//!   `R_r_0^T R_r_1`, `t_l_1 - t_l_0`);
//! - cable: the 64 points, or "edges": the first point followed by the 63 differences.
//!
//! Everything is already in the right gripper's frame (the dataset's frame). Inputs are
//! whitened per feature with the training split's mean and standard deviation (+ 1e-8; a
//! feature with a standard deviation under [`batch::MIN_STD`] is only centred); targets (the displacement `s_1 - s_0` [m]) are not.

pub mod batch;

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

use crate::dataset::{N_POINTS, Sample};
use crate::geometry::rotation::{matrix_to_row_major, relative_rotation};
use crate::geometry::{AxisAngle, Quat};

pub use batch::{Batch, FeatureStats, Features};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rotation {
    Quat,
    Rotmat,
    AxisAngle,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Move {
    EndPose,
    Difference,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Cable {
    Points,
    Edges,
}

macro_rules! parse_enum {
    ($t:ty, $($s:literal => $v:expr),+) => {
        impl std::str::FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($s => Ok($v),)+
                    _ => Err(format!("unknown value {s:?} (one of {})", [$($s),+].join(", "))),
                }
            }
        }
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                let name = match self { $(x if *x == $v => $s,)+ _ => "?" };
                f.write_str(name)
            }
        }
    };
}

parse_enum!(Rotation, "quat" => Rotation::Quat, "rotmat" => Rotation::Rotmat, "axis-angle" => Rotation::AxisAngle);
parse_enum!(Move, "end-pose" => Move::EndPose, "difference" => Move::Difference);
parse_enum!(Cable, "points" => Cable::Points, "edges" => Cable::Edges);

/// A representation: one of the paper's 12 combinations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Representation {
    pub rotation: Rotation,
    #[serde(rename = "move")]
    pub move_: Move,
    pub cable: Cable,
}

impl std::fmt::Display for Representation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}/{}", self.rotation, self.move_, self.cable)
    }
}

impl Representation {
    /// All 12 combinations.
    pub fn all() -> Vec<Representation> {
        let mut v = Vec::new();
        for rotation in [Rotation::Quat, Rotation::Rotmat, Rotation::AxisAngle] {
            for move_ in [Move::EndPose, Move::Difference] {
                for cable in [Cable::Points, Cable::Edges] {
                    v.push(Representation {
                        rotation,
                        move_,
                        cable,
                    });
                }
            }
        }
        v
    }

    /// Numbers per orientation.
    pub(crate) fn rot_dim(&self) -> usize {
        match self.rotation {
            Rotation::Quat => 4,
            Rotation::Rotmat => 9,
            Rotation::AxisAngle => 3,
        }
    }

    /// Width of the rotation group: `R_l_0`, `R_r_0`, left move, right move.
    pub(crate) fn rot_features(&self) -> usize {
        4 * self.rot_dim()
    }

    /// Width of the translation group: `t_l_0` and the move.
    pub(crate) const TRANS_FEATURES: usize = 6;

    /// Width of the flattened cable.
    pub(crate) const CABLE_FEATURES: usize = 3 * N_POINTS;

    /// Width of the move vector a Jacobian multiplies: left rotation change, right rotation
    /// change, left translation change (zero for no move).
    pub(crate) fn move_dim(&self) -> usize {
        2 * self.rot_dim() + 3
    }

    pub(crate) fn encode_rotation(&self, r: &Matrix3<f64>, out: &mut Vec<f64>) {
        match self.rotation {
            Rotation::Quat => out.extend_from_slice(&Quat::from_matrix(r).to_array()),
            Rotation::Rotmat => out.extend_from_slice(&matrix_to_row_major(r)),
            Rotation::AxisAngle => out.extend_from_slice(AxisAngle::from_matrix(r).0.as_slice()),
        }
    }

    /// The rotation group of a sample (before whitening).
    pub(crate) fn rotations(&self, s: &Sample, out: &mut Vec<f64>) {
        self.encode_rotation(&s.r_left_0, out);
        self.encode_rotation(&s.r_right_0, out);
        match self.move_ {
            Move::EndPose => {
                self.encode_rotation(&s.r_left_1, out);
                self.encode_rotation(&s.r_right_1, out);
            }
            Move::Difference => {
                self.encode_rotation(&relative_rotation(&s.r_left_0, &s.r_left_1), out);
                self.encode_rotation(&relative_rotation(&s.r_right_0, &s.r_right_1), out);
            }
        }
    }

    /// The translation group of a sample (before whitening).
    pub(crate) fn translations(&self, s: &Sample, out: &mut Vec<f64>) {
        out.extend_from_slice(s.t_left_0.as_slice());
        match self.move_ {
            Move::EndPose => out.extend_from_slice(s.t_left_1.as_slice()),
            Move::Difference => out.extend_from_slice((s.t_left_1 - s.t_left_0).as_slice()),
        }
    }

    /// The cable of a state (before whitening).
    pub(crate) fn cable_of(&self, state: &crate::dataset::State, out: &mut Vec<f64>) {
        match self.cable {
            Cable::Points => state
                .iter()
                .for_each(|p| out.extend_from_slice(p.as_slice())),
            Cable::Edges => {
                out.extend_from_slice(state[0].as_slice());
                for w in state.windows(2) {
                    out.extend_from_slice((w[1] - w[0]).as_slice());
                }
            }
        }
    }

    /// The move vector of a sample (never whitened): representation of the rotation change
    /// minus that of no change, for each arm, then the left translation change.
    pub(crate) fn move_vector(&self, s: &Sample, out: &mut Vec<f64>) {
        let id = Matrix3::identity();
        let (mut a, mut b) = (Vec::with_capacity(9), Vec::with_capacity(9));
        for (r0, r1) in [(&s.r_left_0, &s.r_left_1), (&s.r_right_0, &s.r_right_1)] {
            a.clear();
            b.clear();
            match self.move_ {
                Move::EndPose => {
                    self.encode_rotation(r1, &mut a);
                    self.encode_rotation(r0, &mut b);
                }
                Move::Difference => {
                    self.encode_rotation(&relative_rotation(r0, r1), &mut a);
                    self.encode_rotation(&id, &mut b);
                }
            }
            out.extend(a.iter().zip(&b).map(|(x, y)| x - y));
        }
        out.extend_from_slice((s.t_left_1 - s.t_left_0).as_slice());
    }
}

/// Zero-motion augmentation (the paper's section IV-B): the same sample with no move, whose
/// target state equals its current state.
pub fn zero_motion(s: &Sample) -> Sample {
    Sample {
        r_left_1: s.r_left_0,
        r_right_1: s.r_right_0,
        t_left_1: s.t_left_0,
        state_1: s.state_0,
        ..s.clone()
    }
}

/// The test-time length scaling factor `training length / test length` for a model trained
/// on a cable of `train_length` used on one of `test_length` [m]; an error naming the length
/// unless both are positive and finite.
pub(crate) fn length_scale(train_length: f64, test_length: f64) -> Result<f64, String> {
    if !(test_length.is_finite() && test_length > 0.0) {
        return Err(format!(
            "length to scale to {test_length} m: must be a positive, finite length in metres"
        ));
    }
    if !(train_length.is_finite() && train_length > 0.0) {
        return Err(format!(
            "training cable length {train_length} m: must be a positive, finite length in metres"
        ));
    }
    Ok(train_length / test_length)
}

/// Test-time length scaling (the paper's section IV-C): cable points and left TCP positions
/// multiplied by `k` (= training length / test length, [`length_scale`]).
pub fn scale_sample(s: &Sample, k: f64) -> Sample {
    Sample {
        t_left_0: s.t_left_0 * k,
        t_left_1: s.t_left_1 * k,
        state_0: s.state_0.map(|p| p * k),
        state_1: s.state_1.map(|p| p * k),
        ..s.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::EulerXyz;
    use nalgebra::Vector3;

    pub(crate) fn sample() -> Sample {
        Sample {
            r_left_0: EulerXyz::new(0.1, 0.2, 0.3).to_matrix(),
            r_right_0: EulerXyz::new(-0.4, 0.1, 2.0).to_matrix(),
            t_left_0: Vector3::new(0.0, 0.4, 0.01),
            state_0: std::array::from_fn(|i| {
                Vector3::new(
                    0.0,
                    0.4 * i as f64 / 63.0,
                    -0.1 * (i as f64 / 63.0 * std::f64::consts::PI).sin(),
                )
            }),
            r_left_1: EulerXyz::new(0.3, 0.2, 0.1).to_matrix(),
            r_right_1: EulerXyz::new(-0.4, 0.3, 2.2).to_matrix(),
            t_left_1: Vector3::new(0.02, 0.38, 0.03),
            state_1: std::array::from_fn(|i| {
                Vector3::new(
                    0.01,
                    0.38 * i as f64 / 63.0,
                    -0.09 * (i as f64 / 63.0 * std::f64::consts::PI).sin(),
                )
            }),
        }
    }

    #[test]
    fn widths_and_zero_move() {
        let s = zero_motion(&sample());
        for r in Representation::all() {
            let mut rot = Vec::new();
            r.rotations(&s, &mut rot);
            assert_eq!(rot.len(), r.rot_features());
            let mut mv = Vec::new();
            r.move_vector(&s, &mut mv);
            assert_eq!(mv.len(), r.move_dim());
            assert!(
                mv.iter().all(|v| v.abs() < 1e-12),
                "{r}: no move is the zero move vector"
            );
            let mut c = Vec::new();
            r.cable_of(&s.state_0, &mut c);
            assert_eq!(c.len(), 192);
            if r.move_ == Move::Difference {
                // The relative rotation of no move is the identity in every representation.
                let mut id = Vec::new();
                r.encode_rotation(&Matrix3::identity(), &mut id);
                let d = r.rot_dim();
                assert!(
                    rot[2 * d..3 * d]
                        .iter()
                        .zip(&id)
                        .all(|(a, b)| (a - b).abs() < 1e-12),
                    "{r}"
                );
            }
        }
        assert_eq!(Representation::all().len(), 12);
    }

    #[test]
    fn edges_are_first_point_then_differences() {
        let s = sample();
        let r = Representation {
            rotation: Rotation::Quat,
            move_: Move::EndPose,
            cable: Cable::Edges,
        };
        let mut c = Vec::new();
        r.cable_of(&s.state_0, &mut c);
        assert_eq!(&c[0..3], s.state_0[0].as_slice());
        let d = s.state_0[5] - s.state_0[4];
        assert!((c[15] - d.x).abs() < 1e-15 && (c[17] - d.z).abs() < 1e-15);
        assert_eq!(
            "axis-angle".parse::<Rotation>().unwrap(),
            Rotation::AxisAngle
        );
        assert_eq!(Move::Difference.to_string(), "difference");
        assert!("euler".parse::<Rotation>().is_err());
    }

    #[test]
    fn scaling_then_unscaling_is_the_identity() {
        let s = sample();
        let back = scale_sample(&scale_sample(&s, 0.8), 1.0 / 0.8);
        for (a, b) in s.to_row().iter().zip(back.to_row()) {
            assert!((a - b).abs() < 1e-15);
        }
    }
}
