//! The Cross-Entropy Method over bimanual moves (the paper's section V-D): draw moves from a
//! Gaussian around the current pose, predict each move's cable with a model (all candidates
//! of an iteration in one batch), score against the desired cable (mean absolute point
//! difference), refit the Gaussian to the elites, repeat.
//!
//! A move is 9 numbers: the left TCP's translation [m] and rotation (axis-angle [rad]) and
//! the right wrist's rotation, all in the world frame (the right TCP stays where it is: the
//! dataset's frame is attached to it). Candidates the two UR3s cannot execute — no IK within
//! joint limits, grippers too far apart for the cable or colliding — are rejected.

use nalgebra::{Isometry3, Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::dataset::{N_POINTS, Sample, State};
use crate::rng::Rng;
use crate::robot::rig::RigPose;
use crate::robot::{ArmSide, Rig};

/// CEM settings (defaults: the paper's 64 samples, 8 elites, 10 iterations).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CemSpec {
    pub samples: usize,
    pub elites: usize,
    pub iterations: usize,
    /// Initial standard deviation of the left TCP translation [m] and of both rotations [rad].
    pub init_translation: f64,
    pub init_rotation: f64,
    /// Floors of the standard deviations, so the search never collapses to a point.
    pub min_translation: f64,
    pub min_rotation: f64,
    /// Largest TCP distance as a fraction of the cable length (never taut).
    pub max_distance: f64,
    pub seed: u64,
}

impl Default for CemSpec {
    fn default() -> Self {
        CemSpec {
            samples: 64,
            elites: 8,
            iterations: 10,
            init_translation: 0.04,
            init_rotation: 0.3,
            min_translation: 0.001,
            min_rotation: 0.01,
            max_distance: 0.95,
            seed: 0,
        }
    }
}

/// A bimanual move: left translation, left rotation, right rotation (world axes).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Move {
    pub left_translation: [f64; 3],
    pub left_rotation: [f64; 3],
    pub right_rotation: [f64; 3],
}

impl Move {
    pub fn to_vec(&self) -> [f64; 9] {
        let (a, b, c) = (
            self.left_translation,
            self.left_rotation,
            self.right_rotation,
        );
        [a[0], a[1], a[2], b[0], b[1], b[2], c[0], c[1], c[2]]
    }

    pub(crate) fn from_vec(v: &[f64; 9]) -> Move {
        Move {
            left_translation: [v[0], v[1], v[2]],
            left_rotation: [v[3], v[4], v[5]],
            right_rotation: [v[6], v[7], v[8]],
        }
    }

    /// The TCP poses after this move from `(right, left)`.
    pub fn apply(
        &self,
        right: &Isometry3<f64>,
        left: &Isometry3<f64>,
    ) -> (Isometry3<f64>, Isometry3<f64>) {
        let rl = UnitQuaternion::from_scaled_axis(Vector3::from(self.left_rotation));
        let rr = UnitQuaternion::from_scaled_axis(Vector3::from(self.right_rotation));
        (
            Isometry3::from_parts(right.translation, rr * right.rotation),
            Isometry3::from_parts(
                (left.translation.vector + Vector3::from(self.left_translation)).into(),
                rl * left.rotation,
            ),
        )
    }
}

/// Something that predicts the cable after moves: a learned model, or the simulator itself.
pub trait Predictor {
    /// For each sample (`state_1` is ignored), the predicted state after its move.
    fn predict(&mut self, samples: &[Sample]) -> Vec<State>;

    /// Whether `predict` runs on this thread and the matmul helper alone. A plan then keeps
    /// the helper awake from one call (or feasibility check) to the next; a predictor with
    /// threads of its own (rayon, candle) leaves it free to sleep and give them the core.
    fn uses_helper_only(&self) -> bool {
        false
    }
}

/// A planning problem: where the grippers and the cable are, and the desired cable.
#[derive(Debug, Clone)]
pub struct Problem {
    /// TCP poses in the world frame and the arms' joints now.
    pub right: Isometry3<f64>,
    pub left: Isometry3<f64>,
    pub joints: RigPose,
    /// The current cable, relative to the right TCP (the dataset's frame).
    pub state: State,
    pub desired: State,
    pub cable_length: f64,
}

impl Problem {
    /// The sample of a move from this problem's current pose (its `state_1` is the current
    /// state: a placeholder the predictor ignores).
    pub fn sample_of(&self, mv: &Move) -> Sample {
        let mut s = Sample {
            r_left_0: rotation_matrix(&self.left),
            r_right_0: rotation_matrix(&self.right),
            t_left_0: self.left.translation.vector - self.right.translation.vector,
            state_0: self.state,
            r_left_1: Matrix3::identity(),
            r_right_1: Matrix3::identity(),
            t_left_1: Vector3::zeros(),
            state_1: self.state,
        };
        self.set_move(&mut s, mv);
        s
    }

    /// Makes `s`, a sample of this problem, the sample of `mv`: only its end poses change.
    pub fn set_move(&self, s: &mut Sample, mv: &Move) {
        let (r1, l1) = mv.apply(&self.right, &self.left);
        s.r_left_1 = rotation_matrix(&l1);
        s.r_right_1 = rotation_matrix(&r1);
        s.t_left_1 = l1.translation.vector - r1.translation.vector;
    }
}

fn rotation_matrix(p: &Isometry3<f64>) -> Matrix3<f64> {
    p.rotation.to_rotation_matrix().into_inner()
}

/// The paper's cost: mean absolute difference between predicted and desired points (over
/// the 64 points and x, y, z) [m].
pub fn cost(pred: &State, desired: &State) -> f64 {
    pred.iter()
        .zip(desired)
        .map(|(a, b)| (a - b).abs().sum())
        .sum::<f64>()
        / (3 * N_POINTS) as f64
}

/// One iteration, for recordings and reports.
#[derive(Debug, Clone)]
pub struct Iteration {
    pub index: usize,
    pub candidates: Vec<Move>,
    pub predictions: Vec<State>,
    pub costs: Vec<f64>,
    /// Indices of the elites among the candidates.
    pub elites: Vec<usize>,
    pub mean: Move,
    /// The predicted cable of the refitted mean move.
    pub mean_prediction: Option<State>,
    pub rejected: usize,
}

/// What a plan found.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plan {
    pub best: Move,
    /// The model's prediction for the best move and its cost.
    pub predicted: Vec<[f64; 3]>,
    pub cost: f64,
    /// Target TCP poses (world) and the joints that reach them.
    pub right_tcp: [f64; 7],
    pub left_tcp: [f64; 7],
    pub joints_right: [f64; 6],
    pub joints_left: [f64; 6],
    /// Candidates rejected as not executable.
    pub rejected: usize,
    /// Planning time, without the observer's (see [`plan`]).
    pub seconds: f64,
}

/// Whether the arms can execute the move from the problem's pose: both arms reach the new
/// TCP poses within joint limits (IK seeded with the current joints), the grippers stay
/// closer than `max_distance` of the cable length, and the arms keep clear of each other and
/// of the table. Returns the joints.
pub fn executable(rig: &Rig, p: &Problem, mv: &Move, max_distance: f64) -> Option<RigPose> {
    let (r1, l1) = mv.apply(&p.right, &p.left);
    let d = (l1.translation.vector - r1.translation.vector).norm();
    if d > max_distance * p.cable_length || d < 0.25 * p.cable_length {
        return None;
    }
    let qr = rig.ik_tcp(ArmSide::Right, &r1, &p.joints.right).ok()?;
    let ql = rig.ik_tcp(ArmSide::Left, &l1, &p.joints.left).ok()?;
    let pose = RigPose {
        right: qr,
        left: ql,
    };
    rig.check_feasible(&pose).ok()?;
    Some(pose)
}

/// [`executable`] for the candidates `which`, in order, the second half on the helper thread.
fn executable_all(
    rig: &Rig,
    p: &Problem,
    candidates: &[Move],
    which: &[usize],
    max_distance: f64,
) -> Vec<Option<RigPose>> {
    let check = |idx: &[usize]| -> Vec<Option<RigPose>> {
        idx.iter()
            .map(|&i| executable(rig, p, &candidates[i], max_distance))
            .collect()
    };
    if which.len() < 2 {
        return check(which);
    }
    let (first, second) = which.split_at(which.len().div_ceil(2));
    let (mut a, mut b) = (Vec::new(), Vec::new());
    crate::par::with_column_split(|| crate::par::par2(|| a = check(first), || b = check(second)));
    a.extend(b);
    a
}

/// Runs CEM. `observe`, when given, sees every iteration (recordings) with the prediction of
/// its refitted mean (one more model call per iteration, skipped without an observer); the
/// plan's `seconds` leave out that call and the observer's own time.
pub fn plan(
    predictor: &mut dyn Predictor,
    rig: &Rig,
    problem: &Problem,
    spec: &CemSpec,
    mut observe: Option<&mut dyn FnMut(&Iteration)>,
) -> Option<Plan> {
    let t0 = std::time::Instant::now();
    // The feasibility checks, and the model calls of a predictor that says so, split their
    // work with the helper thread: then keep it awake between them.
    let _awake = predictor
        .uses_helper_only()
        .then(crate::par::HelperAwake::hold);
    let mut rng = Rng::new(spec.seed);
    let mut mean = [0.0f64; 9];
    let mut std = [
        spec.init_translation,
        spec.init_translation,
        spec.init_translation,
        spec.init_rotation,
        spec.init_rotation,
        spec.init_rotation,
        spec.init_rotation,
        spec.init_rotation,
        spec.init_rotation,
    ];
    let floor = |i: usize| {
        if i < 3 {
            spec.min_translation
        } else {
            spec.min_rotation
        }
    };
    let mut best: Option<(f64, Move, State, RigPose)> = None;
    let mut rejected_total = 0;
    let mut samples: Vec<Sample> = Vec::new();
    // What the observer costs (its extra model call and, say, a recording) is not planning.
    let mut observing = std::time::Duration::ZERO;
    for it in 0..spec.iterations {
        let mut candidates: Vec<Move> = (0..spec.samples)
            .map(|_| {
                let mut v = [0.0; 9];
                for i in 0..9 {
                    v[i] = mean[i] + std[i] * rng.normal();
                }
                Move::from_vec(&v)
            })
            .collect();
        // Keep the incumbent in the population so the best never gets lost (its joints are
        // known: it is not checked again).
        let incumbent = best.as_ref().map(|(_, mv, _, q)| {
            candidates[0] = *mv;
            *q
        });
        // The samples of the candidates: the start's parts (3 KB of states each) are written
        // once per plan, the moves' end poses per iteration.
        samples.resize_with(candidates.len(), || problem.sample_of(&Move::default()));
        for (s, m) in samples.iter_mut().zip(&candidates) {
            problem.set_move(s, m);
        }
        let predictions = predictor.predict(&samples);
        let costs: Vec<f64> = predictions
            .iter()
            .map(|p| cost(p, &problem.desired))
            .collect();
        let mut order: Vec<usize> = (0..candidates.len()).collect();
        order.sort_by(|a, b| costs[*a].total_cmp(&costs[*b]));
        // Elites: the cheapest executable candidates. Feasibility is checked lazily, in cost
        // order, so only the few that matter pay for IK: as many as elites are still missing
        // at a time, on both cores.
        let mut elites = Vec::with_capacity(spec.elites);
        let mut rejected = 0;
        let mut next = 0;
        while elites.len() < spec.elites && next < order.len() {
            let chunk = &order[next..(next + spec.elites - elites.len()).min(order.len())];
            next += chunk.len();
            let unknown: Vec<usize> = chunk
                .iter()
                .copied()
                .filter(|&i| !(i == 0 && incumbent.is_some()))
                .collect();
            let mut checked =
                executable_all(rig, problem, &candidates, &unknown, spec.max_distance).into_iter();
            let poses: Vec<Option<RigPose>> = chunk
                .iter()
                .map(|&i| {
                    if i == 0 && incumbent.is_some() {
                        incumbent
                    } else {
                        checked.next().flatten()
                    }
                })
                .collect();
            for (&i, q) in chunk.iter().zip(poses) {
                match q {
                    Some(q) => {
                        if best.as_ref().is_none_or(|(c, _, _, _)| costs[i] < *c) {
                            best = Some((costs[i], candidates[i], predictions[i], q));
                        }
                        elites.push(i);
                    }
                    None => rejected += 1,
                }
            }
        }
        rejected_total += rejected;
        if !elites.is_empty() {
            for d in 0..9 {
                let vals: Vec<f64> = elites.iter().map(|&i| candidates[i].to_vec()[d]).collect();
                let m = vals.iter().sum::<f64>() / vals.len() as f64;
                let var = vals.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / vals.len() as f64;
                mean[d] = m;
                std[d] = var.sqrt().max(floor(d));
            }
        } else {
            // Nothing executable: shrink towards the current pose.
            for d in 0..9 {
                mean[d] *= 0.5;
                std[d] = (std[d] * 0.5).max(floor(d));
            }
        }
        if let Some(observe) = observe.as_mut() {
            let t = std::time::Instant::now();
            let mean_move = Move::from_vec(&mean);
            let mean_prediction = predictor.predict(&[problem.sample_of(&mean_move)]).pop();
            observe(&Iteration {
                index: it,
                candidates,
                predictions,
                costs,
                elites,
                mean: mean_move,
                mean_prediction,
                rejected,
            });
            observing += t.elapsed();
        }
    }
    let (c, mv, pred, q) = best?;
    let (r1, l1) = mv.apply(&problem.right, &problem.left);
    Some(Plan {
        best: mv,
        predicted: pred.iter().map(|p| [p.x, p.y, p.z]).collect(),
        cost: c,
        right_tcp: crate::geometry::pose_to_array(&r1),
        left_tcp: crate::geometry::pose_to_array(&l1),
        joints_right: q.right,
        joints_left: q.left,
        rejected: rejected_total,
        seconds: t0.elapsed().saturating_sub(observing).as_secs_f64(),
    })
}
