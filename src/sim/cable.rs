//! A cable held by two grippers: the rod with both ends clamped by TCP poses, moved by
//! continuation so that it follows the physical path of a gripper move.

use nalgebra::{Isometry3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::presets::CablePreset;
use super::rod::{End, Energy, Rod, SolveError, SolveOptions};

/// How the cable sits in a gripper, in the TCP frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grip {
    /// Direction in which the cable leaves the gripper.
    pub direction: Unit<Vector3<f64>>,
    /// A direction perpendicular to it that the cable's material frame `m1` follows.
    pub material: Unit<Vector3<f64>>,
}

impl Grip {
    /// A grip leaving along `direction`, with the material axis the TCP frame axis most
    /// perpendicular to it.
    pub fn along(direction: Unit<Vector3<f64>>) -> Grip {
        let d = direction.into_inner();
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        let a = axes
            .iter()
            .min_by(|a, b| a.dot(&d).abs().total_cmp(&b.dot(&d).abs()))
            .copied()
            .unwrap_or(Vector3::x());
        Grip {
            direction,
            material: Unit::new_normalize(a - d * d.dot(&a)),
        }
    }

    fn end(&self, tcp: &Isometry3<f64>) -> End {
        End::Clamped {
            position: tcp.translation.vector,
            direction: Unit::new_normalize(tcp.rotation * self.direction.into_inner()),
            material: tcp.rotation * self.material.into_inner(),
        }
    }
}

/// Continuation step limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Continuation {
    /// Largest TCP translation per sub-step [m].
    pub max_translation: f64,
    /// Largest TCP rotation per sub-step [rad].
    pub max_rotation: f64,
    /// How many times a failed sub-step may be halved.
    pub max_bisections: usize,
}

impl Default for Continuation {
    fn default() -> Self {
        Continuation {
            max_translation: 0.01,
            max_rotation: 6f64.to_radians(),
            max_bisections: 6,
        }
    }
}

/// What a move cost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MoveStats {
    pub substeps: usize,
    pub newton_iterations: usize,
    pub bisections: usize,
}

/// Largest edge strain an equilibrium may have before the cable counts as pulled taut: the
/// presets' stretching stiffness keeps the strain of a hanging cable under 1e-4, so 1e-3 is
/// a cable that the grippers stretch.
pub const TAUT_STRAIN: f64 = 1e-3;

/// Why a move failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MoveError {
    #[error("sub-step {substep} of the move failed after {bisections} bisections: {source}")]
    Substep {
        substep: usize,
        bisections: usize,
        source: SolveError,
    },
    #[error(
        "the grippers are {distance:.3} m apart but the cable is {length:.3} m long: it cannot be held \
         without stretching it (keep the TCPs closer than the cable length)"
    )]
    TooFarApart { distance: f64, length: f64 },
    #[error(
        "the cable is pulled taut: with the grippers {distance:.3} m apart on a {length:.3} m cable its \
         largest strain is {strain:.2e} (more than {TAUT_STRAIN:.0e}); move the grippers closer"
    )]
    Taut {
        distance: f64,
        length: f64,
        strain: f64,
    },
}

/// A cable between two grippers at equilibrium.
#[derive(Debug, Clone)]
pub struct Cable {
    pub preset: CablePreset,
    rod: Rod,
    grip: Grip,
    right: Isometry3<f64>,
    left: Isometry3<f64>,
    pub solve: SolveOptions,
    pub continuation: Continuation,
    energy: Energy,
    max_force: f64,
}

/// `a` moved towards `b` by fraction `s` (translation lerp, rotation slerp).
pub(crate) fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a
        .rotation
        .try_slerp(&b.rotation, s, 1e-12)
        .unwrap_or(if s < 0.5 { a.rotation } else { b.rotation });
    Isometry3::from_parts(t.into(), r)
}

/// Distance between two TCPs [m].
fn tcp_distance(right: &Isometry3<f64>, left: &Isometry3<f64>) -> f64 {
    (left.translation.vector - right.translation.vector).norm()
}

fn rotation_angle(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

impl Cable {
    /// Lays the cable straight out of the right gripper with the left gripper holding its far
    /// end (a rest state), then moves the left gripper to `left` by continuation: the way a
    /// person puts a cable into two grippers.
    pub fn settle(
        preset: &CablePreset,
        grip: Grip,
        right: Isometry3<f64>,
        left: Isometry3<f64>,
    ) -> Result<Cable, MoveError> {
        let params = preset.rod_params();
        let dir = Unit::new_normalize(right.rotation * grip.direction.into_inner());
        let mat = right.rotation * grip.material.into_inner();
        // The clamp holds the middle of the first edge at the TCP: the rod starts half an
        // edge inside the gripper.
        let behind = right.translation.vector
            - dir.into_inner() * (0.5 * params.length / params.edges as f64);
        let rod = Rod::straight(params, behind, dir, mat);
        // The left gripper facing the right one along the straight cable with the same
        // material frame: its grip direction is -dir and its material axis is mat.
        let flip = UnitQuaternion::from_axis_angle(&grip.material, std::f64::consts::PI);
        let far = right.translation.vector + dir.into_inner() * preset.length;
        let left_rest = Isometry3::from_parts(far.into(), right.rotation * flip);
        let mut cable = Cable {
            preset: preset.clone(),
            rod,
            grip,
            right,
            left: left_rest,
            solve: SolveOptions::default(),
            continuation: Continuation::default(),
            energy: Energy::default(),
            max_force: 0.0,
        };
        cable.check_reach(&right, &left)?;
        cable.rod.set_ends(grip.end(&right), grip.end(&left_rest));
        let rep = cable
            .rod
            .solve(&cable.solve)
            .map_err(|source| MoveError::Substep {
                substep: 0,
                bisections: 0,
                source,
            })?;
        cable.energy = rep.energy;
        cable.max_force = rep.max_force;
        cable.move_to(&right, &left)?;
        Ok(cable)
    }

    pub fn right_tcp(&self) -> &Isometry3<f64> {
        &self.right
    }

    pub fn left_tcp(&self) -> &Isometry3<f64> {
        &self.left
    }

    pub fn rod(&self) -> &Rod {
        &self.rod
    }

    pub fn rod_mut(&mut self) -> &mut Rod {
        &mut self.rod
    }

    /// The cable from the right TCP to the left TCP: the rod's nodes between its clamps, the
    /// first and last being the two TCPs ([`Rod::held_polyline`]).
    pub fn nodes(&self) -> Vec<Vector3<f64>> {
        self.rod.held_polyline()
    }

    /// An error when grippers at `(right, left)` are at least the cable's length apart.
    fn check_reach(&self, right: &Isometry3<f64>, left: &Isometry3<f64>) -> Result<(), MoveError> {
        let distance = tcp_distance(right, left);
        if !(distance < self.preset.length) {
            return Err(MoveError::TooFarApart {
                distance,
                length: self.preset.length,
            });
        }
        Ok(())
    }

    /// An error when the current equilibrium, with the grippers at `(right, left)`, stretches
    /// the cable.
    fn check_slack(&self, right: &Isometry3<f64>, left: &Isometry3<f64>) -> Result<(), MoveError> {
        let strain = self.rod.max_strain();
        if strain > TAUT_STRAIN {
            return Err(MoveError::Taut {
                distance: tcp_distance(right, left),
                length: self.preset.length,
                strain,
            });
        }
        Ok(())
    }

    pub fn energy(&self) -> Energy {
        self.energy
    }

    /// Largest residual force of the last equilibrium [N].
    pub fn max_force(&self) -> f64 {
        self.max_force
    }

    /// Number of sub-steps a move from the current poses to `(right, left)` takes.
    fn substeps_for(&self, right: &Isometry3<f64>, left: &Isometry3<f64>) -> usize {
        let c = &self.continuation;
        let dt = (right.translation.vector - self.right.translation.vector)
            .norm()
            .max((left.translation.vector - self.left.translation.vector).norm());
        let dr = rotation_angle(&self.right.rotation, &right.rotation)
            .max(rotation_angle(&self.left.rotation, &left.rotation));
        ((dt / c.max_translation).max(dr / c.max_rotation).ceil() as usize).max(1)
    }

    /// Moves both grippers to new TCP poses, solving every sub-step to equilibrium (with a
    /// plastic update after each), and returns what it cost.
    ///
    /// Grippers at least the cable's length apart, or an equilibrium that stretches the cable
    /// beyond [`TAUT_STRAIN`], are errors ([`MoveError::TooFarApart`], [`MoveError::Taut`]);
    /// the cable then stays at the last sub-step it reached.
    pub fn move_to(
        &mut self,
        right: &Isometry3<f64>,
        left: &Isometry3<f64>,
    ) -> Result<MoveStats, MoveError> {
        self.check_reach(right, left)?;
        let steps = self.substeps_for(right, left);
        let (r0, l0) = (self.right, self.left);
        let mut stats = MoveStats::default();
        // Secant predictor: after two sub-steps of the move, extrapolate the last change.
        let mut history: Vec<Vec<f64>> = vec![self.rod.unknowns()];
        for k in 1..=steps {
            let s = k as f64 / steps as f64;
            let (r, l) = (interpolate(&r0, right, s), interpolate(&l0, left, s));
            let guess = match history.as_slice() {
                [.., a, b] => Some(
                    b.iter()
                        .zip(a)
                        .map(|(b, a)| 2.0 * b - a)
                        .collect::<Vec<f64>>(),
                ),
                _ => None,
            };
            self.substep(&r, &l, k, 0, guess.as_deref(), &mut stats)?;
            history.push(self.rod.unknowns());
            if history.len() > 2 {
                history.remove(0);
            }
        }
        // The last plastic update changed the rest shape: settle on it.
        if self.preset.yield_curvature > 0.0 {
            for _ in 0..3 {
                self.settle_here(steps, &mut stats)?;
                if self.rod.plastic_update() < 1e-3 {
                    self.settle_here(steps, &mut stats)?;
                    break;
                }
            }
        }
        Ok(stats)
    }

    /// Solves for the equilibrium at the current grippers (after sub-step `substep`), keeping
    /// its energy and residual.
    fn settle_here(&mut self, substep: usize, stats: &mut MoveStats) -> Result<(), MoveError> {
        let rep = self
            .rod
            .solve(&self.solve)
            .map_err(|source| MoveError::Substep {
                substep,
                bisections: 0,
                source,
            })?;
        stats.newton_iterations += rep.iterations;
        self.energy = rep.energy;
        self.max_force = rep.max_force;
        Ok(())
    }

    /// One sub-step to `(right, left)` from the current equilibrium, starting Newton from
    /// `guess` (unknowns) if given, else from the rigid-motion predictor.
    fn substep(
        &mut self,
        right: &Isometry3<f64>,
        left: &Isometry3<f64>,
        index: usize,
        depth: usize,
        guess: Option<&[f64]>,
        stats: &mut MoveStats,
    ) -> Result<(), MoveError> {
        let saved = self.rod.clone();
        let (r_prev, l_prev) = (self.right, self.left);
        match guess {
            Some(q) => self.rod.set_unknowns(q),
            None => self.predict(right, left),
        }
        self.rod.set_ends(self.grip.end(right), self.grip.end(left));
        match self.rod.solve(&self.solve) {
            Ok(rep) => {
                if let Err(e) = self.check_slack(right, left) {
                    self.rod = saved;
                    return Err(e);
                }
                stats.substeps += 1;
                stats.newton_iterations += rep.iterations;
                self.energy = rep.energy;
                self.max_force = rep.max_force;
                self.right = *right;
                self.left = *left;
                self.rod.plastic_update();
                Ok(())
            }
            Err(source) => {
                self.rod = saved;
                if depth >= self.continuation.max_bisections {
                    return Err(MoveError::Substep {
                        substep: index,
                        bisections: depth,
                        source,
                    });
                }
                stats.bisections += 1;
                let (rm, lm) = (
                    interpolate(&r_prev, right, 0.5),
                    interpolate(&l_prev, left, 0.5),
                );
                self.substep(&rm, &lm, index, depth + 1, None, stats)?;
                self.substep(right, left, index, depth + 1, None, stats)
            }
        }
    }

    /// Predictor: move each node by a blend of the two grippers' rigid motions, weighted by
    /// its position along the cable.
    fn predict(&mut self, right: &Isometry3<f64>, left: &Isometry3<f64>) {
        let dr = right * self.right.inverse();
        let dl = left * self.left.inverse();
        let x = self.rod.nodes();
        let n = x.len() - 1;
        let dx: Vec<Vector3<f64>> = x
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let s = k as f64 / n as f64;
                let pr = dr.transform_point(&(*p).into()).coords;
                let pl = dl.transform_point(&(*p).into()).coords;
                pr * (1.0 - s) + pl * s - p
            })
            .collect();
        self.rod.displace(&dx);
    }
}
