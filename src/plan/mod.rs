//! Shaping a cable: CEM planning with a learned model (or any [`cem::Predictor`]), the
//! execution check in the simulator, and closed-loop shaping.

pub mod cem;
pub mod summary;

use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, Sample, Split, State};
use crate::features::{Features, scale_sample};
use crate::geometry::l3;
use crate::geometry::pose_from_array;
use crate::model::fast::{FastModel, Inputs, SharedPart};
use crate::robot::rig::RigPose;
use crate::robot::{ArmSide, Rig};
use crate::sim::Cable;
use crate::sim::generate::{GeneratorSpec, replay_state};
use crate::sim::sensing::{SensingParams, exact_state, sensed_state};
pub use cem::{CemSpec, Move, Plan, Predictor, Problem, plan};

/// What goes wrong setting up, planning or shaping a target.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    #[error("sample {index}: the {split} split has {len} samples")]
    NoSample {
        index: usize,
        split: Split,
        len: usize,
    },
    #[error(
        "{}: simulated with physics revision {found}, this workbench has revision {ours}: its physical start states cannot be replayed (generate the dataset again)",
        path.display()
    )]
    OtherPhysics {
        path: std::path::PathBuf,
        found: u32,
        ours: u32,
    },
    #[error("provenance of sample {0} is missing")]
    NoProvenance(usize),
    /// Replaying the generator to the sample's physical start state.
    #[error(transparent)]
    Replay(#[from] crate::sim::generate::GenerateError),
    /// A pose the arms cannot reach.
    #[error(transparent)]
    Robot(#[from] crate::robot::RobotError),
    /// The simulator refused a move.
    #[error(transparent)]
    Move(#[from] crate::sim::MoveError),
    /// Observing the cable.
    #[error(transparent)]
    Geometry(#[from] crate::geometry::GeometryError),
    #[error("no executable move was found")]
    NoExecutableMove,
    #[error(transparent)]
    Checkpoint(#[from] crate::train::checkpoint::CheckpointError),
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    #[error("{0}")]
    Scale(String),
    #[error("target {index}: {source}")]
    Target {
        index: usize,
        #[source]
        source: Box<PlanError>,
    },
}

/// A learned model as a predictor: all candidates in one batch on the fast path, with
/// test-time length scaling when `scale` is set. Candidates that share their current state
/// (CEM's always do) reuse what the network computes from that state alone
/// ([`FastModel::shared_part`]), computed once per state.
pub struct ModelPredictor {
    model: FastModel,
    features: Features,
    scale: Option<f64>,
    /// The shared part and the sample whose current state it was computed from (valid while
    /// the model, features and scale stay as they are: they are private for that reason).
    shared: Option<(Sample, SharedPart)>,
}

/// Whether two samples have the same current state (cable and both gripper poses).
fn same_start(a: &Sample, b: &Sample) -> bool {
    a.state_0 == b.state_0
        && a.r_left_0 == b.r_left_0
        && a.r_right_0 == b.r_right_0
        && a.t_left_0 == b.t_left_0
}

impl ModelPredictor {
    pub fn new(model: FastModel, features: Features, scale: Option<f64>) -> ModelPredictor {
        ModelPredictor {
            model,
            features,
            scale,
            shared: None,
        }
    }
}

impl Predictor for ModelPredictor {
    fn predict(&mut self, samples: &[Sample]) -> Vec<State> {
        // The forward pass splits the batch with the helper thread: wake it while the inputs
        // are prepared (between CEM's iterations it has gone to sleep).
        crate::par::nudge_helper();
        let k = self.scale.unwrap_or(1.0);
        let scaled: Option<Vec<Sample>> = self
            .scale
            .map(|k| samples.iter().map(|s| scale_sample(s, k)).collect());
        let inputs = scaled.as_deref().unwrap_or(samples);
        let shared = samples
            .first()
            .filter(|first| samples.iter().all(|s| same_start(s, first)));
        if let Some(first) = shared.filter(|_| self.model.shares_state()) {
            // Only the moves differ: their groups per sample, the state's once.
            if !self
                .shared
                .as_ref()
                .is_some_and(|(s, _)| same_start(s, first))
            {
                let x0 = Inputs::from_table(self.features.move_table(&inputs[..1]));
                self.shared = self.model.shared_part(&x0).map(|p| (first.clone(), p));
            }
            if let Some((_, part)) = &self.shared {
                let run = |rows: std::ops::Range<usize>| {
                    let x = Inputs::from_table(self.features.move_table(&inputs[rows.clone()]));
                    crate::model::next_states(
                        &samples[rows],
                        &self.model.forward_shared(&x, part, 1),
                        k,
                    )
                };
                let n = samples.len();
                if n < 2 || !self.model.halves_population() {
                    return run(0..n);
                }
                // The population in two halves, the second on the helper thread, each from
                // its features to its next states (the same numbers as one batch split by
                // rows inside the forward pass, with less left to this thread alone).
                let (mut a, mut b) = (Vec::new(), Vec::new());
                crate::par::with_column_split(|| {
                    crate::par::par2(|| a = run(0..n / 2), || b = run(n / 2..n))
                });
                a.extend(b);
                return a;
            }
        }
        let table = if shared.is_some() {
            self.features.table_shared_start(inputs)
        } else {
            self.features.table(inputs)
        };
        crate::model::next_states(
            samples,
            &self.model.forward_parallel(&Inputs::from_table(table), 2),
            k,
        )
    }

    /// The model says (the MLP's shared-start forward splits its batch with the helper
    /// thread, and the JacMLP's runs on this thread; the others use rayon's pool).
    fn uses_helper_only(&self) -> bool {
        self.model.uses_helper_only()
    }
}

/// The sensing model a generated dataset was made with (the default for other datasets):
/// what planning applies to the executed cable to observe it as the dataset's states were.
pub(crate) fn sensing_of(ds: &Dataset) -> crate::sim::sensing::SensingParams {
    ds.meta
        .as_ref()
        .and_then(|m| m.generator.as_ref())
        .and_then(|g| serde_json::from_value(g["spec"]["sensing"].clone()).ok())
        .unwrap_or_default()
}

/// The simulator as a predictor (each candidate executed from a copy of the start cable):
/// exact, and far too slow for real planning, but the truth a learned model approximates.
pub struct SimPredictor {
    pub cable: Cable,
}

impl Predictor for SimPredictor {
    fn predict(&mut self, samples: &[Sample]) -> Vec<State> {
        let right = *self.cable.right_tcp();
        samples
            .iter()
            .map(|s| {
                let (r1, l1) = s.world_tcps(&right.translation.vector, false);
                let mut c = self.cable.clone();
                match c.move_to(&r1, &l1) {
                    Ok(_) => relative_exact(&c),
                    Err(_) => s.state_0.map(|p| p + Vector3::new(1.0, 1.0, 1.0)),
                }
            })
            .collect()
    }
}

/// The cable's noise-free state relative to its right TCP.
pub fn relative_exact(c: &Cable) -> State {
    let o = c.right_tcp().translation.vector;
    exact_state(&c.nodes(), 16)
        .map(|s| s.map(|p| p - o))
        .unwrap_or([Vector3::zeros(); 64])
}

/// A planning scenario from a dataset sample: start at its `s_0`, aim at its `s_1`. For a
/// generated dataset the physical start is replayed exactly (`cable` is set); for recorded
/// data the right TCP sits at the nominal pose and there is no simulator to execute in.
pub struct Scenario {
    pub index: usize,
    pub problem: Problem,
    pub cable: Option<Cable>,
    pub sample: Sample,
}

/// What watches a closed-loop shaping run: called with the round, each CEM iteration and the
/// problem of that round.
pub(crate) type ShapeObserver<'a> = dyn FnMut(usize, &cem::Iteration, &Problem) + 'a;

/// Builds the scenario of sample `index` of `split`.
pub(crate) fn scenario(
    rig: &Rig,
    ds: &Dataset,
    split: Split,
    index: usize,
) -> Result<Scenario, PlanError> {
    let s = ds
        .split(split)
        .get(index)
        .ok_or_else(|| PlanError::NoSample {
            index,
            split,
            len: ds.split(split).len(),
        })?
        .clone();
    let length = ds.cable_length();
    let spec: Option<GeneratorSpec> = ds
        .meta
        .as_ref()
        .and_then(|m| m.generator.as_ref())
        .and_then(|g| serde_json::from_value(g["spec"].clone()).ok());
    let prov = crate::dataset::folder::read_provenance(&ds.dir, split);
    if let (Some(spec), Some(prov)) = (spec, prov) {
        if spec.physics_revision != crate::sim::PHYSICS_REVISION {
            return Err(PlanError::OtherPhysics {
                path: ds.dir.clone(),
                found: spec.physics_revision,
                ours: crate::sim::PHYSICS_REVISION,
            });
        }
        let (seq, i, _) = *prov.get(index).ok_or(PlanError::NoProvenance(index))?;
        let (cable, joints) = replay_state(&spec, rig, seq, i)?;
        let problem = Problem {
            right: *cable.right_tcp(),
            left: *cable.left_tcp(),
            joints,
            state: s.state_0,
            desired: s.state_1,
            cable_length: length,
        };
        return Ok(Scenario {
            index,
            problem,
            cable: Some(cable),
            sample: s,
        });
    }
    let origin = Vector3::from(crate::record::scene::NOMINAL_RIGHT_TCP);
    let (right, left) = s.world_tcps(&origin, true);
    let seed = crate::robot::HOME_JOINTS;
    let qr = rig.ik_tcp(ArmSide::Right, &right, &seed)?;
    let ql = rig.ik_tcp(ArmSide::Left, &left, &seed)?;
    let problem = Problem {
        right,
        left,
        joints: RigPose {
            right: qr,
            left: ql,
        },
        state: s.state_0,
        desired: s.state_1,
        cable_length: length,
    };
    Ok(Scenario {
        index,
        problem,
        cable: None,
        sample: s,
    })
}

/// Applies a plan in the simulator: the cable after the planned move (noise-free, relative
/// to the right TCP).
pub fn execute(cable: &Cable, plan: &Plan) -> Result<(Cable, State), crate::sim::MoveError> {
    let mut c = cable.clone();
    c.move_to(
        &pose_from_array(&plan.right_tcp),
        &pose_from_array(&plan.left_tcp),
    )?;
    let st = relative_exact(&c);
    Ok((c, st))
}

/// The outcome of shaping one target.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ShapeOutcome {
    pub index: usize,
    /// L3 between the desired cable and the start (what no motion leaves) [m].
    pub no_motion_l3: f64,
    /// L3 between the desired cable and the model's prediction of the first plan [m].
    pub predicted_l3: f64,
    /// L3 between the desired cable and the executed result after each plan [m].
    pub executed_l3: Vec<f64>,
    pub plan_seconds: Vec<f64>,
    pub rejected: usize,
    /// Why the simulator refused to execute the last plan (the cable would be pulled taut,
    /// say): the cable stayed where it was, and the last executed L3 is that of the state
    /// the plan started from. The target ends there and counts with that error.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refused: Option<String>,
}

/// Plans, executes, observes and repeats up to `rounds` times or until the executed L3 is
/// below `threshold` [m]. Observations after the first round are sensed with `sensing`.
#[allow(clippy::too_many_arguments)]
pub fn shape(
    predictor: &mut dyn Predictor,
    rig: &Rig,
    sc: &Scenario,
    spec: &CemSpec,
    rounds: usize,
    threshold: f64,
    sensing: &SensingParams,
    mut observe: Option<&mut ShapeObserver>,
    executed: &mut dyn FnMut(usize, &Plan, Option<&State>),
) -> Result<ShapeOutcome, PlanError> {
    let mut problem = sc.problem.clone();
    let mut cable = sc.cable.clone();
    let mut out = ShapeOutcome {
        index: sc.index,
        no_motion_l3: l3(&problem.desired, &problem.state),
        predicted_l3: f64::NAN,
        executed_l3: vec![],
        plan_seconds: vec![],
        rejected: 0,
        refused: None,
    };
    let mut noise = crate::rng::Rng::stream(spec.seed ^ 0x0b5e, sc.index as u64);
    for round in 0..rounds.max(1) {
        let round_spec = CemSpec {
            seed: spec.seed.wrapping_add(round as u64 * 7919),
            ..*spec
        };
        let now = &problem;
        let mut seen = observe
            .as_mut()
            .map(|o| move |it: &cem::Iteration| o(round, it, now));
        let p = plan(
            predictor,
            rig,
            now,
            &round_spec,
            seen.as_mut().map(|o| o as &mut dyn FnMut(&cem::Iteration)),
        )
        .ok_or(PlanError::NoExecutableMove)?;
        out.plan_seconds.push(p.seconds);
        out.rejected += p.rejected;
        let predicted: State = std::array::from_fn(|i| Vector3::from(p.predicted[i]));
        if round == 0 {
            out.predicted_l3 = l3(&problem.desired, &predicted);
        }
        let Some(c) = &cable else {
            executed(round, &p, None);
            break;
        };
        let (c2, st) = match execute(c, &p) {
            Ok(done) => done,
            Err(e) => {
                // A plan the cable cannot follow: it is not executed, and the target ends
                // with the error of where it stands.
                out.executed_l3.push(l3(&problem.desired, &problem.state));
                out.refused = Some(format!("round {}: {e}", round + 1));
                break;
            }
        };
        let err = l3(&problem.desired, &st);
        out.executed_l3.push(err);
        executed(round, &p, Some(&st));
        if err < threshold || round + 1 == rounds {
            break;
        }
        // Observe: the tracker's view of the new state, then plan again from there.
        let o = c2.right_tcp().translation.vector;
        let exact = exact_state(&c2.nodes(), 16)?;
        let seen = sensed_state(&exact, &rig.camera, sensing, &mut noise)?;
        problem.state = seen.map(|pt| pt - o);
        problem.right = *c2.right_tcp();
        problem.left = *c2.left_tcp();
        problem.joints = RigPose {
            right: p.joints_right,
            left: p.joints_left,
        };
        cable = Some(c2);
    }
    Ok(out)
}

/// Loads a checkpoint as a predictor for a dataset (length-scaled when `scale_to_length`).
pub(crate) fn model_predictor(
    checkpoint: &Path,
    scale_to_length: Option<f64>,
) -> Result<ModelPredictor, PlanError> {
    let (model, man) = crate::train::checkpoint::load(checkpoint)?;
    let fast = FastModel::of(&model)?;
    let scale = scale_to_length
        .map(|l| crate::features::length_scale(man.dataset.length_m, l))
        .transpose()
        .map_err(PlanError::Scale)?;
    Ok(ModelPredictor::new(fast, model.features.clone(), scale))
}
