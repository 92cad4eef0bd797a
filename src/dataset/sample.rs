//! One sample of the paper's prepared datasets: the grippers and the cable before and after a
//! move, with the 426-column layout of the published `.tsv` files (reference facts, section 1).

use nalgebra::{Matrix3, Vector3};

use crate::geometry::rotation::{matrix_from_row_major, matrix_to_row_major};

/// Points in a cable state.
pub const N_POINTS: usize = 64;
/// Columns of one half (before or after the move) of a row: 9 + 9 + 3 + 192.
pub(crate) const HALF_COLUMNS: usize = 9 + 9 + 3 + 3 * N_POINTS;
/// Columns of a dataset row.
pub const COLUMNS: usize = 2 * HALF_COLUMNS;

/// A cable state: 64 points [m] in the frame at the right TCP with the axes of the right arm's
/// base frame, ordered from the right gripper to the left gripper.
pub type State = [Vector3<f64>; N_POINTS];

/// One move of the two grippers and the cable's response.
///
/// Frames as in the paper's files: rotations are flange orientations, each in its own arm's
/// base frame (the robot base turned 180 degrees about z); `t_left_*` is the left TCP minus the
/// right TCP in the right arm's base axes; states are relative to the right TCP.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub r_left_0: Matrix3<f64>,
    pub r_right_0: Matrix3<f64>,
    pub t_left_0: Vector3<f64>,
    pub state_0: State,
    pub r_left_1: Matrix3<f64>,
    pub r_right_1: Matrix3<f64>,
    pub t_left_1: Vector3<f64>,
    pub state_1: State,
}

/// The named blocks of a row, in file order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Block {
    RLeft0,
    RRight0,
    TLeft0,
    State0,
    RLeft1,
    RRight1,
    TLeft1,
    State1,
}

impl Block {
    pub const ALL: [Block; 8] = [
        Block::RLeft0,
        Block::RRight0,
        Block::TLeft0,
        Block::State0,
        Block::RLeft1,
        Block::RRight1,
        Block::TLeft1,
        Block::State1,
    ];

    /// Field name in [`Sample`].
    pub fn name(self) -> &'static str {
        match self {
            Block::RLeft0 => "r_left_0",
            Block::RRight0 => "r_right_0",
            Block::TLeft0 => "t_left_0",
            Block::State0 => "state_0",
            Block::RLeft1 => "r_left_1",
            Block::RRight1 => "r_right_1",
            Block::TLeft1 => "t_left_1",
            Block::State1 => "state_1",
        }
    }

    /// First column and width.
    pub fn columns(self) -> (usize, usize) {
        let (off, half) = match self {
            Block::RLeft0 => (0, 0),
            Block::RRight0 => (9, 0),
            Block::TLeft0 => (18, 0),
            Block::State0 => (21, 0),
            Block::RLeft1 => (0, HALF_COLUMNS),
            Block::RRight1 => (9, HALF_COLUMNS),
            Block::TLeft1 => (18, HALF_COLUMNS),
            Block::State1 => (21, HALF_COLUMNS),
        };
        let width = match off {
            0 | 9 => 9,
            18 => 3,
            _ => 3 * N_POINTS,
        };
        (off + half, width)
    }

    pub(crate) fn is_rotation(self) -> bool {
        self.columns().1 == 9
    }

    /// The block holding a column (`col < COLUMNS`).
    pub(crate) fn of_column(col: usize) -> Block {
        *Block::ALL
            .iter()
            .find(|b| {
                let (start, w) = b.columns();
                col >= start && col < start + w
            })
            .unwrap_or(&Block::State1)
    }
}

/// Human-readable name of a column, e.g. `r_left_0[1][2]`, `t_left_1.z`, `state_0[17].y`.
pub(crate) fn column_name(col: usize) -> String {
    let block = Block::of_column(col);
    let (start, width) = block.columns();
    let k = col - start;
    const AXES: [&str; 3] = ["x", "y", "z"];
    match width {
        9 => format!("{}[{}][{}]", block.name(), k / 3, k % 3),
        3 => format!("{}.{}", block.name(), AXES[k]),
        _ => format!("{}[{}].{}", block.name(), k / 3, AXES[k % 3]),
    }
}

fn state_from(v: &[f64]) -> State {
    std::array::from_fn(|i| Vector3::new(v[3 * i], v[3 * i + 1], v[3 * i + 2]))
}

impl Sample {
    /// The world TCP poses (right, left) of the sample's state before its move (`before`) or
    /// after it, with the right TCP at `right_tcp`.
    pub(crate) fn world_tcps(
        &self,
        right_tcp: &Vector3<f64>,
        before: bool,
    ) -> (nalgebra::Isometry3<f64>, nalgebra::Isometry3<f64>) {
        let (rr, rl, t) = if before {
            (self.r_right_0, self.r_left_0, self.t_left_0)
        } else {
            (self.r_right_1, self.r_left_1, self.t_left_1)
        };
        let iso = |r: Matrix3<f64>, p: Vector3<f64>| {
            nalgebra::Isometry3::from_parts(
                p.into(),
                nalgebra::UnitQuaternion::from_rotation_matrix(
                    &nalgebra::Rotation3::from_matrix_unchecked(r),
                ),
            )
        };
        (iso(rr, *right_tcp), iso(rl, right_tcp + t))
    }

    /// Builds a sample from one row of `COLUMNS` numbers (no validation).
    pub(crate) fn from_row(row: &[f64]) -> Sample {
        assert_eq!(row.len(), COLUMNS);
        let h = HALF_COLUMNS;
        Sample {
            r_left_0: matrix_from_row_major(&row[0..9]),
            r_right_0: matrix_from_row_major(&row[9..18]),
            t_left_0: Vector3::new(row[18], row[19], row[20]),
            state_0: state_from(&row[21..h]),
            r_left_1: matrix_from_row_major(&row[h..h + 9]),
            r_right_1: matrix_from_row_major(&row[h + 9..h + 18]),
            t_left_1: Vector3::new(row[h + 18], row[h + 19], row[h + 20]),
            state_1: state_from(&row[h + 21..]),
        }
    }

    /// The row of `COLUMNS` numbers in file order.
    pub fn to_row(&self) -> Vec<f64> {
        let mut row = Vec::with_capacity(COLUMNS);
        for (r_l, r_r, t, s) in [
            (
                &self.r_left_0,
                &self.r_right_0,
                &self.t_left_0,
                &self.state_0,
            ),
            (
                &self.r_left_1,
                &self.r_right_1,
                &self.t_left_1,
                &self.state_1,
            ),
        ] {
            row.extend_from_slice(&matrix_to_row_major(r_l));
            row.extend_from_slice(&matrix_to_row_major(r_r));
            row.extend_from_slice(t.as_slice());
            for p in s.iter() {
                row.extend_from_slice(p.as_slice());
            }
        }
        row
    }

    /// The reversed move: after becomes before. The paper's samples include both directions.
    pub fn reversed(&self) -> Sample {
        Sample {
            r_left_0: self.r_left_1,
            r_right_0: self.r_right_1,
            t_left_0: self.t_left_1,
            state_0: self.state_1,
            r_left_1: self.r_left_0,
            r_right_1: self.r_right_0,
            t_left_1: self.t_left_0,
            state_1: self.state_0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_matches_the_reference() {
        assert_eq!(COLUMNS, 426);
        assert_eq!(Block::State0.columns(), (21, 192));
        assert_eq!(Block::RLeft1.columns(), (213, 9));
        assert_eq!(Block::TLeft1.columns(), (231, 3));
        assert_eq!(column_name(0), "r_left_0[0][0]");
        assert_eq!(column_name(14), "r_right_0[1][2]");
        assert_eq!(column_name(20), "t_left_0.z");
        assert_eq!(column_name(21 + 3 * 17 + 1), "state_0[17].y");
        assert_eq!(column_name(425), "state_1[63].z");
    }

    #[test]
    fn row_round_trip() {
        let row: Vec<f64> = (0..COLUMNS).map(|i| i as f64 * 0.5 - 3.0).collect();
        let s = Sample::from_row(&row);
        assert_eq!(s.r_left_0[(1, 2)], row[5]);
        assert_eq!(s.t_left_1.y, row[232]);
        assert_eq!(s.state_1[63].z, row[425]);
        assert_eq!(s.to_row(), row);
        assert_eq!(s.reversed().reversed(), s);
    }
}
