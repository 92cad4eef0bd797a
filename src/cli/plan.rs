//! `dlo plan` and `dlo shape`.

use std::path::PathBuf;

use super::Globals;
use crate::dataset::{Dataset, Split, State, registry};
use crate::plan::summary::{PlanSummary, summarize};
use crate::plan::{CemSpec, model_predictor, scenario, shape};
use crate::record::Recorder;
use crate::record::scene::{self, CableRole};
use anyhow::{Context, Result};

/// Options shared by `plan` and `shape`.
pub struct PlanArgs {
    pub checkpoint: PathBuf,
    pub dataset: String,
    pub split: Split,
    pub indices: Vec<usize>,
    pub cem: CemSpec,
    pub rounds: usize,
    pub threshold: f64,
    pub scale_to_length: Option<f64>,
    pub out: Option<PathBuf>,
    pub rrd: Option<(Option<PathBuf>, Option<String>)>,
    pub json: bool,
    /// The arithmetic of the model's products.
    pub precision: crate::model::fast::bf16::Precision,
}

/// The options of `dlo plan` and `dlo shape` (the closed loop's `--rounds` and
/// `--threshold` matter to `shape` only).
#[derive(Debug, Clone, clap::Args)]
pub struct PlanCli {
    /// The model's checkpoint folder (runs/checkpoints/...).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Dataset folder, or the name of one under runs/datasets/ (its samples are the targets).
    #[arg(long)]
    pub dataset: String,
    /// Split the targets come from: train, val or test.
    #[arg(long, default_value = "test")]
    pub split: crate::dataset::Split,
    /// Targets: the s_1 of these samples (start: their s_0); indices or ranges that include
    /// their end, as bash's {0..99} does (`0..99` is 100 targets; `0..<99` leaves 99 out).
    #[arg(long, num_args = 1.., required = true, value_parser = crate::cli::values::indices)]
    pub indices: Vec<Vec<usize>>,
    /// CEM population.
    #[arg(long, default_value_t = 64, value_parser = crate::cli::values::at_least_one)]
    pub samples: usize,
    /// CEM elites: the best candidates the next iteration's distribution is fitted to.
    #[arg(long, default_value_t = 8, value_parser = crate::cli::values::at_least_one)]
    pub elites: usize,
    /// CEM iterations per plan.
    #[arg(long, default_value_t = 10, value_parser = crate::cli::values::at_least_one)]
    pub iterations: usize,
    /// Random seed of the CEM sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Closed loop (`shape`): most plans per target.
    #[arg(long, default_value_t = 5, value_parser = crate::cli::values::at_least_one)]
    pub rounds: usize,
    /// Closed loop: stop when the executed L3 is below this [m].
    #[arg(long, default_value_t = 0.01, value_parser = crate::cli::values::positive)]
    pub threshold: f64,
    /// Test-time length scaling to a cable of this length [m].
    #[arg(long, value_parser = crate::cli::values::positive)]
    pub scale_to_length: Option<f64>,
    /// Output folder (default runs/plans/<checkpoint>-<dataset>-<split>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// The arithmetic of the model's products: f32, or bf16 (bf16 inputs, f32 accumulation).
    #[arg(long, default_value = "f32")]
    pub precision: crate::model::fast::bf16::Precision,
    #[command(flatten)]
    pub rrd: super::record::RrdArgs,
}

impl PlanCli {
    /// What `plan` (`closed_loop` false) or `shape` runs.
    pub fn args(self, closed_loop: bool) -> PlanArgs {
        PlanArgs {
            checkpoint: self.checkpoint,
            dataset: self.dataset,
            split: self.split,
            indices: self.indices.concat(),
            cem: crate::plan::CemSpec {
                samples: self.samples,
                elites: self.elites,
                iterations: self.iterations,
                seed: self.seed,
                ..Default::default()
            },
            rounds: if closed_loop { self.rounds } else { 1 },
            threshold: self.threshold,
            scale_to_length: self.scale_to_length,
            out: self.out,
            rrd: self.rrd.target(),
            json: self.json,
            precision: self.precision,
        }
    }
}

fn pts(v: &[[f64; 3]]) -> State {
    std::array::from_fn(|i| nalgebra::Vector3::from(v[i]))
}

/// Plans (and with `rounds > 1` shapes in closed loop) for the targets; writes the summary
/// and a recording.
pub fn run(g: &Globals, a: &PlanArgs) -> Result<PlanSummary> {
    if a.precision != crate::model::fast::bf16::Precision::F32 && !a.json {
        println!("{}", crate::model::fast::bf16::describe(a.precision));
    }
    crate::model::fast::bf16::with_precision(a.precision, || run_in_precision(g, a))
}

fn run_in_precision(g: &Globals, a: &PlanArgs) -> Result<PlanSummary> {
    let dir = registry::resolve(&a.dataset, &g.runs);
    let ds = Dataset::load(&dir)?;
    let rig = g.rig()?;
    let mut predictor = model_predictor(&a.checkpoint, a.scale_to_length)?;
    let sensing = crate::plan::sensing_of(&ds);
    let ck_name = a
        .checkpoint
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let out = a.out.clone().unwrap_or_else(|| {
        g.runs
            .join("plans")
            .join(format!("{ck_name}-{}-{}", ds.name(), a.split))
    });
    let recorder = match &a.rrd {
        Some((p, c)) => Some(Recorder::create(
            "dlo_plan",
            &p.clone().unwrap_or_else(|| out.join("plan.rrd")),
            c.as_deref(),
        )?),
        None => None,
    };
    if let Some(r) = &recorder {
        scene::log_robot_geometry(&r.rec, &rig)?;
    }
    let mut outcomes = Vec::new();
    for (k, &i) in a.indices.iter().enumerate() {
        let sc = scenario(&rig, &ds, a.split, i).with_context(|| format!("target {i}"))?;
        let origin = sc.problem.right.translation.vector;
        if let Some(r) = &recorder {
            r.rec.set_time_sequence("sample", k as i64);
            r.rec.set_time_sequence("iteration", 0);
            scene::log_arms(
                &r.rec,
                &rig,
                &sc.problem.joints.right,
                &sc.problem.joints.left,
            )?;
            scene::log_cable(&r.rec, CableRole::Initial, &sc.problem.state, &origin)?;
            scene::log_cable(&r.rec, CableRole::Desired, &sc.problem.desired, &origin)?;
        }
        let rec = recorder.as_ref().map(|r| &r.rec);
        let mut observe =
            |round: usize, it: &crate::plan::cem::Iteration, p: &crate::plan::Problem| {
                if let Some(rec) = rec {
                    let o = p.right.translation.vector;
                    let _ = scene::log_cem_iteration(
                        rec,
                        round * a.cem.iterations + it.index,
                        &it.predictions,
                        &it.costs,
                        &it.elites,
                        it.mean_prediction.as_ref(),
                        &o,
                    );
                }
            };
        let observe: Option<&mut crate::plan::ShapeObserver> = if rec.is_some() {
            Some(&mut observe)
        } else {
            None
        };
        let mut executed = |round: usize, p: &crate::plan::Plan, st: Option<&State>| {
            if let Some(rec) = rec {
                rec.set_time_sequence("iteration", ((round + 1) * a.cem.iterations) as i64);
                let _ = scene::log_chosen(rec, &pts(&p.predicted), &origin);
                let _ = scene::log_arms(rec, &rig, &p.joints_right, &p.joints_left);
                if let Some(st) = st {
                    let o = crate::geometry::pose_from_array(&p.right_tcp)
                        .translation
                        .vector;
                    let _ = scene::log_cable(rec, CableRole::Executed, st, &o);
                }
            }
        };
        let o = shape(
            &mut predictor,
            &rig,
            &sc,
            &a.cem,
            a.rounds,
            a.threshold,
            &sensing,
            observe,
            &mut executed,
        )
        .with_context(|| format!("target {i}"))?;
        if let Some(r) = &recorder {
            let _ = r.rec.log(
                "sample/description",
                &rerun::TextLog::new(format!(
                    "target {i}: executed L3 {:?} cm",
                    o.executed_l3
                        .iter()
                        .map(|v| format!("{:.2}", 100.0 * v))
                        .collect::<Vec<_>>()
                )),
            );
        }
        outcomes.push(o);
    }
    let summary = summarize(
        &a.checkpoint.display().to_string(),
        &ds.name(),
        a.split,
        a.rounds,
        a.cem,
        outcomes,
    );
    std::fs::create_dir_all(&out)?;
    crate::fsutil::write_atomic_bytes(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    if let Some(r) = recorder {
        let p = r.finish()?;
        if !a.json {
            println!("recording: {}", p.display());
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", summary.render());
        println!("written: {}", out.join("summary.json").display());
    }
    Ok(summary)
}
