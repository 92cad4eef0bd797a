//! The resumable sweep runner. Each cell writes under `runs/experiments/<name>/cells/<id>/`:
//! its checkpoint, evaluations, `result.json` and, last and atomically, a `done` marker.
//! Re-running skips done cells and resumes interrupted trainings; a failed cell records its
//! error in `failed.json` and the sweep goes on.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use super::spec::{Cell, CellWork, EvalSpec, ExperimentSpec, Kind, Recipe};
use crate::dataset::{Dataset, Meta, Origin, registry};
use crate::progress::Reporter;
use crate::train::{TrainSpec, checkpoint};

/// How a sweep runs (not part of what it computes, except `quick`).
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Cells at once.
    pub jobs: usize,
    /// Tiny datasets and two epochs: a whole sweep in minutes (tests, CI).
    pub quick: bool,
}

/// Scale of the datasets of a quick sweep (two-wire 50: 116 / 28 / 19 samples).
pub(crate) const QUICK_SCALE: f64 = 0.003;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub dataset: String,
    pub scaled: bool,
    /// Training length / test length, when scaled.
    pub scale: Option<f64>,
    pub samples: usize,
    pub median_rel: f64,
    pub mean_rel: f64,
    pub p25_rel: f64,
    pub p75_rel: f64,
    pub median_l3_cm: f64,
    /// File with the per-sample relative errors (one per line).
    pub per_sample: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainInfo {
    pub epochs: usize,
    pub best_epoch: usize,
    pub stopped: String,
    pub val_median_rel: f64,
    pub train_samples: usize,
    pub seconds: f64,
    /// The precision of its matrix products (cells run before it was recorded: f32).
    #[serde(default)]
    pub precision: crate::model::fast::bf16::Precision,
}

/// What a done cell produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub id: String,
    pub work: CellWork,
    pub quick: bool,
    pub train: Option<TrainInfo>,
    #[serde(default)]
    pub evals: Vec<EvalResult>,
    /// Timing: (batch, ms per call).
    #[serde(default)]
    pub timing: Vec<(usize, f64)>,
    /// Planning summary.
    #[serde(default)]
    pub planning: Option<serde_json::Value>,
    pub seconds: f64,
}

/// The state of a cell on disk.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CellState {
    Done,
    Failed,
    Running,
    /// Started and stopped before finishing: the next run resumes it.
    Interrupted,
    Pending,
}

pub fn sweep_dir(runs: &Path, name: &str) -> PathBuf {
    runs.join("experiments").join(name)
}

pub(crate) fn cell_dir(sweep: &Path, id: &str) -> PathBuf {
    sweep.join("cells").join(id)
}

fn pid_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// Where a cell stands.
pub fn cell_state(sweep: &Path, id: &str) -> CellState {
    let d = cell_dir(sweep, id);
    if d.join("done").exists() {
        CellState::Done
    } else if d.join("failed.json").exists() {
        CellState::Failed
    } else if let Ok(pid) = std::fs::read_to_string(d.join("running")) {
        match pid.trim().parse::<u32>() {
            Ok(p) if pid_alive(p) && p != std::process::id() => CellState::Running,
            _ => CellState::Interrupted,
        }
    } else if d.exists() {
        CellState::Interrupted
    } else {
        CellState::Pending
    }
}

/// Errors of a sweep as a whole (a cell's failure is recorded, not returned).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SweepError {
    #[error("{}: {message}", path.display())]
    Spec { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("dataset {name}: {message}")]
    Dataset { name: String, message: String },
}

/// Why a cell failed (written to its `failed.json`).
#[derive(Debug, thiserror::Error)]
pub(crate) enum CellError {
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Plan(#[from] crate::plan::PlanError),
    #[error("predicting: {0}")]
    Predict(#[from] candle_core::Error),
    #[error("timing: {0}")]
    Timing(anyhow::Error),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{0}")]
    Invalid(String),
}

fn cell_io(path: &Path) -> impl FnOnce(std::io::Error) -> CellError + '_ {
    move |source| CellError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn io<'a>(path: &'a Path) -> impl FnOnce(std::io::Error) -> SweepError + 'a {
    move |source| SweepError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Whether a dataset name is one of the paper's real recordings (`dlo dataset fetch paper`).
fn is_recorded(name: &str) -> bool {
    crate::dataset::recorded::KNOWN_SETS
        .iter()
        .any(|k| k.name == name)
}

/// A quick sweep's copy of a recorded set: the first rows of each split (as many as a quick
/// generated set has, at least 16), with its `meta.json`.
fn quick_copy(full: &Path, dir: &Path) -> Result<(), crate::dataset::DatasetError> {
    let ds = Dataset::load(full)?;
    let take = |v: &[crate::dataset::Sample]| {
        let n =
            ((v.len() as f64 * QUICK_SCALE * 10.0).ceil() as usize).clamp(16.min(v.len()), v.len());
        v[..n].to_vec()
    };
    let tmp = dir.with_extension("tmp");
    let _ = std::fs::remove_dir_all(&tmp);
    let copy = Dataset {
        dir: tmp.clone(),
        meta: ds.meta.clone(),
        train: take(&ds.train),
        val: take(&ds.val),
        test: take(&ds.test),
    };
    copy.write()?;
    std::fs::rename(&tmp, dir).map_err(|e| crate::dataset::DatasetError::Io {
        path: dir.to_path_buf(),
        source: e,
    })
}

/// Resolves (making it if needed) every dataset the sweep uses: name to folder.
pub(crate) fn prepare_datasets(
    spec: &ExperimentSpec,
    runs: &Path,
    sweep: &Path,
    quick: bool,
    reporter: &Reporter,
) -> Result<BTreeMap<String, PathBuf>, SweepError> {
    let mut out = BTreeMap::new();
    let rig = crate::robot::Rig::builtin();
    let union = (spec.kind == Kind::Length && spec.union).then(|| spec.union_name());
    // Recorded sets cannot be simulated: every one the sweep needs must be installed before
    // anything else runs.
    for name in spec.datasets_used() {
        let full = registry::datasets_dir(runs).join(&name);
        if is_recorded(&name)
            && !spec.datasets.contains_key(&name)
            && !full.join("test.tsv").exists()
        {
            return Err(SweepError::Dataset {
                name: name.clone(),
                message: format!(
                    "{name} is the paper's real recording and is not installed under {}: fetch it with `dlo dataset fetch paper` (or, without internet, `dlo dataset import ARCHIVE|DIR`)",
                    registry::datasets_dir(runs).display()
                ),
            });
        }
    }
    for name in spec.datasets_used() {
        if Some(&name) == union.as_ref() {
            continue;
        }
        let full = registry::datasets_dir(runs).join(&name);
        let dir = if quick {
            sweep.join("quick-data").join(&name)
        } else {
            full.clone()
        };
        if quick && is_recorded(&name) && !spec.datasets.contains_key(&name) {
            // A quick sweep takes the first rows of each split of the installed recording.
            if !dir.join("test.tsv").exists() {
                quick_copy(&full, &dir).map_err(|e| SweepError::Dataset {
                    name: name.clone(),
                    message: e.to_string(),
                })?;
            }
            out.insert(name, dir);
            continue;
        }
        if !dir.join("test.tsv").exists() {
            let recipe = spec.datasets.get(&name).cloned().unwrap_or_else(|| Recipe {
                preset: name.clone(),
                overrides: BTreeMap::new(),
            });
            let preset = crate::sim::preset(&recipe.preset).map_err(|m| SweepError::Dataset {
                name: name.clone(),
                message: format!(
                    "{} is not under {} and {m}; give a recipe in the spec's [datasets.{name}]",
                    name,
                    registry::datasets_dir(runs).display()
                ),
            })?;
            let gs = crate::sim::generate::GeneratorSpec::new(
                preset,
                recipe.overrides.clone(),
                if quick { QUICK_SCALE } else { 1.0 },
                0,
            )
            .map_err(|m| SweepError::Dataset {
                name: name.clone(),
                message: m,
            })?;
            reporter.log(format!("generating dataset {name} into {}", dir.display()));
            let jobs = std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2);
            crate::sim::generate::generate(&gs, &rig, &dir, jobs, false, reporter).map_err(
                |e| SweepError::Dataset {
                    name: name.clone(),
                    message: e.to_string(),
                },
            )?;
        }
        out.insert(name, dir);
    }
    if let Some(u) = union {
        let dir = sweep
            .join(if quick { "quick-data" } else { "data" })
            .join(&u);
        if !dir.join("test.tsv").exists() {
            let parts: Vec<Dataset> = spec
                .train_sets
                .iter()
                .map(|n| {
                    Dataset::load(&out[n]).map_err(|e| SweepError::Dataset {
                        name: n.clone(),
                        message: e.to_string(),
                    })
                })
                .collect::<Result<_, _>>()?;
            let lengths: Vec<f64> = parts.iter().map(|d| d.cable_length()).collect();
            let ds = Dataset {
                dir: dir.clone(),
                meta: Some(Meta {
                    cable: parts[0]
                        .meta
                        .as_ref()
                        .map(|m| m.cable.clone())
                        .unwrap_or_else(|| "mixed".into()),
                    length_m: crate::stats::mean(&lengths),
                    diameter_m: parts[0].meta.as_ref().map(|m| m.diameter_m).unwrap_or(0.0),
                    origin: Origin::Simulated,
                    generator: None,
                    seed: None,
                    source: None,
                    notes: Some(format!(
                        "union of {}; length_m is the mean of their lengths",
                        spec.train_sets.join(", ")
                    )),
                }),
                train: parts.iter().flat_map(|d| d.train.iter().cloned()).collect(),
                val: parts.iter().flat_map(|d| d.val.iter().cloned()).collect(),
                test: parts.iter().flat_map(|d| d.test.iter().cloned()).collect(),
            };
            ds.write().map_err(|e| SweepError::Dataset {
                name: u.clone(),
                message: e.to_string(),
            })?;
        }
        out.insert(u, dir);
    }
    Ok(out)
}

/// Threads of each cell's training when `jobs` cells run at once.
fn cell_threads(jobs: usize) -> usize {
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2);
    (cores / jobs.max(1)).max(1)
}

/// The training spec of a train cell.
pub(crate) fn train_spec(
    spec: &ExperimentSpec,
    cell: &Cell,
    data: &BTreeMap<String, PathBuf>,
    sweep: &Path,
    opts: &RunOptions,
) -> Option<TrainSpec> {
    let CellWork::Train {
        dataset,
        model,
        representation,
        augment,
        seed,
        fraction,
        init_from,
        ..
    } = &cell.work
    else {
        return None;
    };
    let mut t = TrainSpec::paper(
        data[dataset].clone(),
        crate::model::ModelSpec::paper(*model),
        *representation,
        *augment,
    );
    t.seed = *seed;
    t.subset_seed = *seed;
    t.train_fraction = *fraction;
    t.threads = cell_threads(opts.jobs);
    t.precision = spec.budget.precision;
    t.init_from = init_from
        .as_ref()
        .map(|c| cell_dir(sweep, c).join("checkpoint"));
    if opts.quick {
        t.epochs = 2;
        t.patience = 2;
        t.batch_size = 32;
    } else {
        t.epochs = spec.budget.epochs;
        t.patience = spec.budget.patience;
        t.batch_size = spec.budget.batch_size;
        t.time_limit_s = spec.budget.time_limit_s;
        t.min_steps = spec.budget.min_steps;
    }
    Some(t)
}

fn evaluate(
    ck: &Path,
    e: &EvalSpec,
    data: &BTreeMap<String, PathBuf>,
    out: &Path,
) -> Result<EvalResult, CellError> {
    let (model, man) = checkpoint::load(ck)?;
    let ds = Dataset::load(&data[&e.dataset])?;
    let scale = e
        .scaled
        .then(|| crate::features::length_scale(man.dataset.length_m, ds.cable_length()))
        .transpose()
        .map_err(CellError::Invalid)?;
    let preds = crate::eval::predict(&model, &ds.test, scale)?;
    let res = crate::eval::results(&ds.test, &preds);
    let (rel, l3cm) = crate::eval::summarize(&res);
    let file = format!(
        "eval-{}{}.txt",
        e.dataset,
        if e.scaled { "-scaled" } else { "" }
    );
    let text: String = res.iter().map(|r| format!("{:.9e}\n", r.rel)).collect();
    let path = out.join(&file);
    crate::fsutil::write_atomic_bytes(&path, text.as_bytes()).map_err(cell_io(&path))?;
    Ok(EvalResult {
        dataset: e.dataset.clone(),
        scaled: e.scaled,
        scale,
        samples: res.len(),
        median_rel: rel.median,
        mean_rel: rel.mean,
        p25_rel: rel.p25,
        p75_rel: rel.p75,
        median_l3_cm: l3cm.median,
        per_sample: file,
    })
}

/// Runs one cell (which must not be done) and records its outcome.
fn run_cell(
    spec: &ExperimentSpec,
    cell: &Cell,
    data: &BTreeMap<String, PathBuf>,
    sweep: &Path,
    opts: &RunOptions,
    reporter: &Reporter,
) -> Result<CellResult, CellError> {
    let dir = cell_dir(sweep, &cell.id);
    let t0 = std::time::Instant::now();
    let mut result = CellResult {
        id: cell.id.clone(),
        work: cell.work.clone(),
        quick: opts.quick,
        train: None,
        evals: vec![],
        timing: vec![],
        planning: None,
        seconds: 0.0,
    };
    match &cell.work {
        CellWork::Train { evals, .. } => {
            let ts = train_spec(spec, cell, data, sweep, opts)
                .ok_or_else(|| CellError::Invalid("not a train cell".into()))?;
            let ck = dir.join("checkpoint");
            let train_samples =
                crate::train::training_samples(&ts, &Dataset::load(&ts.dataset)?.train).len();
            let sub = Reporter::silent();
            let o = crate::train::train(&ts, &ck, &sub)?;
            result.train = Some(TrainInfo {
                epochs: o.epochs,
                best_epoch: o.best_epoch,
                stopped: o.stopped_detail(),
                val_median_rel: o.best.median_rel,
                train_samples,
                seconds: t0.elapsed().as_secs_f64(),
                precision: ts.precision,
            });
            for e in evals {
                result.evals.push(evaluate(&ck, e, data, &dir)?);
            }
        }
        CellWork::Timing { model } => {
            let batches = if opts.quick {
                vec![1, 16]
            } else {
                spec.batches.clone()
            };
            // In the budget's precision, as the report's figure labels it.
            result.timing = crate::model::fast::bf16::with_precision(spec.budget.precision, || {
                crate::measure::inference_times(*model, &batches, if opts.quick { 3 } else { 0 })
            })
            .map_err(CellError::Timing)?;
        }
        CellWork::Planning {
            checkpoint_cell,
            dataset,
            seed,
            ..
        } => {
            let ck = cell_dir(sweep, checkpoint_cell).join("checkpoint");
            let ds = Dataset::load(&data[dataset])?;
            let n = if opts.quick { 2 } else { spec.plan_targets }.min(ds.test.len());
            let step = (ds.test.len() / n.max(1)).max(1);
            let indices: Vec<usize> = (0..n).map(|k| k * step).collect();
            let cem = crate::plan::CemSpec {
                seed: *seed,
                iterations: if opts.quick { 3 } else { 10 },
                ..Default::default()
            };
            let summary = crate::plan::summary::plan_targets(
                &ck,
                &ds,
                crate::dataset::Split::Test,
                &indices,
                &cem,
                if opts.quick { 2 } else { spec.rounds },
                0.01,
            )?;
            result.planning =
                Some(
                    serde_json::to_value(&summary).map_err(|source| CellError::Json {
                        path: dir.join("result.json"),
                        source,
                    })?,
                );
        }
    }
    result.seconds = t0.elapsed().as_secs_f64();
    let _ = reporter;
    Ok(result)
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub done: usize,
    pub skipped: usize,
    pub failed: usize,
}

/// Sets the sweep's folder up (its stored spec and quick marker, refusing another spec or
/// another --quick setting under the same name) and resolves its datasets.
pub(crate) fn prepare(
    spec: &ExperimentSpec,
    runs: &Path,
    opts: &RunOptions,
    reporter: &Reporter,
) -> Result<BTreeMap<String, PathBuf>, SweepError> {
    let sweep = sweep_dir(runs, &spec.name);
    std::fs::create_dir_all(&sweep).map_err(io(&sweep))?;
    let spec_path = sweep.join("spec.json");
    let text = serde_json::to_string_pretty(spec).map_err(|e| SweepError::Spec {
        path: spec_path.clone(),
        message: e.to_string(),
    })?;
    match std::fs::read_to_string(&spec_path) {
        Ok(old) if old != text => {
            return Err(SweepError::Spec { path: spec_path, message: "a sweep of this name with another spec is here; rename the new one or remove the old folder".into() });
        }
        Ok(_) => {}
        Err(_) => crate::fsutil::write_atomic_bytes(&spec_path, text.as_bytes())
            .map_err(io(&spec_path))?,
    }
    let quick_marker = sweep.join("quick");
    match (
        opts.quick,
        quick_marker.exists(),
        sweep.join("cells").exists(),
    ) {
        (true, false, true) | (false, true, _) => {
            return Err(SweepError::Spec {
                path: sweep.clone(),
                message: "this sweep was started with another --quick setting".into(),
            });
        }
        (true, false, false) => crate::fsutil::write_atomic_bytes(&quick_marker, b"quick\n")
            .map_err(io(&quick_marker))?,
        _ => {}
    }
    prepare_datasets(spec, runs, &sweep, opts.quick, reporter)
}

/// Runs one cell: marks it running, does its work, writes `result.json` and `done` (or
/// `failed.json`). A done cell is left alone; a cell whose needs are not done fails.
pub fn execute(
    spec: &ExperimentSpec,
    cell: &Cell,
    data: &BTreeMap<String, PathBuf>,
    sweep: &Path,
    opts: &RunOptions,
    reporter: &Reporter,
) -> CellState {
    if cell_state(sweep, &cell.id) == CellState::Done {
        return CellState::Done;
    }
    let dir = cell_dir(sweep, &cell.id);
    let _ = std::fs::create_dir_all(&dir);
    if let Some(n) = cell
        .needs()
        .iter()
        .find(|n| cell_state(sweep, n) != CellState::Done)
    {
        let _ = record_failure(sweep, cell, &format!("needs cell {n}, which is not done"));
        return CellState::Failed;
    }
    let _ = std::fs::remove_file(dir.join("failed.json"));
    let _ = crate::fsutil::write_atomic_bytes(
        &dir.join("running"),
        format!("{}\n", std::process::id()).as_bytes(),
    );
    reporter.log(format!("cell {} started", cell.id));
    let state = match run_cell(spec, cell, data, sweep, opts, reporter) {
        Ok(r) => match write_done(&dir, &r) {
            Ok(()) => {
                reporter.log(format!("cell {} done in {:.0} s", cell.id, r.seconds));
                CellState::Done
            }
            Err(e) => {
                let _ = record_failure(sweep, cell, &e.to_string());
                CellState::Failed
            }
        },
        Err(e) if reporter.is_cancelled() => {
            reporter.log(format!("cell {} interrupted: {e}", cell.id));
            CellState::Interrupted
        }
        Err(e) => {
            reporter.log(format!("cell {} failed: {e}", cell.id));
            let _ = record_failure(sweep, cell, &e.to_string());
            CellState::Failed
        }
    };
    let _ = std::fs::remove_file(dir.join("running"));
    state
}

/// `dlo sweep cell`: one cell, after resolving (and if needed making) the datasets.
pub(crate) fn run_single(
    spec: &ExperimentSpec,
    runs: &Path,
    cell: &Cell,
    opts: &RunOptions,
    reporter: &Reporter,
) -> Result<CellState, SweepError> {
    let data = prepare(spec, runs, opts, reporter)?;
    Ok(execute(
        spec,
        cell,
        &data,
        &sweep_dir(runs, &spec.name),
        opts,
        reporter,
    ))
}

/// Runs the sweep: prepares its datasets, then every cell not done yet (`jobs` at a time,
/// each after the cells it needs).
pub fn run(
    spec: &ExperimentSpec,
    runs: &Path,
    opts: &RunOptions,
    reporter: &Reporter,
) -> Result<RunSummary, SweepError> {
    let sweep = sweep_dir(runs, &spec.name);
    let data = prepare(spec, runs, opts, reporter)?;
    let cells = spec.cells();
    let state: Arc<Mutex<HashMap<String, CellState>>> = Arc::new(Mutex::new(
        cells
            .iter()
            .map(|c| (c.id.clone(), cell_state(&sweep, &c.id)))
            .collect(),
    ));
    let summary = Arc::new(Mutex::new(RunSummary::default()));
    {
        let s = state.lock().map_err(|_| SweepError::Spec {
            path: sweep.clone(),
            message: "poisoned".into(),
        })?;
        let mut sm = summary.lock().map_err(|_| SweepError::Spec {
            path: sweep.clone(),
            message: "poisoned".into(),
        })?;
        sm.skipped = s.values().filter(|v| **v == CellState::Done).count();
    }
    let total = cells.len() as u64;
    reporter.stage(
        format!(
            "sweep {}{}",
            spec.name,
            if opts.quick { " (quick)" } else { "" }
        ),
        total,
    );
    let queue = Arc::new(Mutex::new(cells.clone()));
    let jobs = opts.jobs.max(1);
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let (queue, state, summary, sweep, data) = (
                queue.clone(),
                state.clone(),
                summary.clone(),
                sweep.clone(),
                &data,
            );
            scope.spawn(move || {
                loop {
                    if reporter.is_cancelled() {
                        return;
                    }
                    // Take the first cell that is not done and whose needs are done.
                    let next = {
                        let mut q = match queue.lock() {
                            Ok(q) => q,
                            Err(_) => return,
                        };
                        let st = match state.lock() {
                            Ok(s) => s,
                            Err(_) => return,
                        };
                        let mut pick = None;
                        let mut blocked = false;
                        for (i, c) in q.iter().enumerate() {
                            if st.get(&c.id) == Some(&CellState::Done) {
                                continue;
                            }
                            let needs = c.needs();
                            if needs.iter().all(|n| st.get(n) == Some(&CellState::Done)) {
                                pick = Some(i);
                                break;
                            }
                            if needs.iter().any(|n| {
                                matches!(
                                    st.get(n),
                                    Some(CellState::Running)
                                        | Some(CellState::Interrupted)
                                        | Some(CellState::Pending)
                                )
                            }) {
                                blocked = true;
                            }
                        }
                        match pick {
                            Some(i) => Some(q.remove(i)),
                            None => {
                                // Whatever is left waits on a running cell, or on a failed one.
                                let left: Vec<Cell> = q
                                    .drain(..)
                                    .filter(|c| st.get(&c.id) != Some(&CellState::Done))
                                    .collect();
                                if blocked && !left.is_empty() {
                                    q.extend(left);
                                    drop(st);
                                    drop(q);
                                    std::thread::sleep(std::time::Duration::from_millis(200));
                                    continue;
                                }
                                for c in left {
                                    let _ = record_failure(&sweep, &c, "a cell it needs failed");
                                    if let Ok(mut sm) = summary.lock() {
                                        sm.failed += 1;
                                    }
                                }
                                None
                            }
                        }
                    };
                    let Some(cell) = next else { return };
                    if let Ok(mut st) = state.lock() {
                        st.insert(cell.id.clone(), CellState::Running);
                    }
                    let final_state = execute(spec, &cell, data, &sweep, opts, reporter);
                    if let Ok(mut sm) = summary.lock() {
                        match final_state {
                            CellState::Done => sm.done += 1,
                            CellState::Failed => sm.failed += 1,
                            _ => {}
                        }
                    }
                    if let Ok(mut st) = state.lock() {
                        st.insert(cell.id.clone(), final_state);
                        let done = st.values().filter(|v| **v == CellState::Done).count() as u64;
                        reporter.progress(done, total);
                    }
                }
            });
        }
    });
    let s = summary.lock().map(|s| s.clone()).unwrap_or_default();
    Ok(s)
}

fn write_done(dir: &Path, r: &CellResult) -> Result<(), CellError> {
    let path = dir.join("result.json");
    let text = serde_json::to_string_pretty(r).map_err(|source| CellError::Json {
        path: path.clone(),
        source,
    })?;
    crate::fsutil::write_atomic_bytes(&path, text.as_bytes()).map_err(cell_io(&path))?;
    let done = dir.join("done");
    crate::fsutil::write_atomic_bytes(&done, b"done\n").map_err(cell_io(&done))
}

fn record_failure(sweep: &Path, cell: &Cell, error: &str) -> std::io::Result<()> {
    let dir = cell_dir(sweep, &cell.id);
    std::fs::create_dir_all(&dir)?;
    let v = serde_json::json!({ "id": cell.id, "error": error });
    crate::fsutil::write_atomic_bytes(&dir.join("failed.json"), v.to_string().as_bytes())
}

/// Results of the done cells.
pub fn results(sweep: &Path, spec: &ExperimentSpec) -> Vec<CellResult> {
    spec.cells()
        .iter()
        .filter(|c| cell_state(sweep, &c.id) == CellState::Done)
        .filter_map(|c| {
            std::fs::read_to_string(cell_dir(sweep, &c.id).join("result.json"))
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
        })
        .collect()
}

/// The spec stored with a sweep.
pub(crate) fn stored_spec(sweep: &Path) -> Result<ExperimentSpec, SweepError> {
    let p = sweep.join("spec.json");
    let text = std::fs::read_to_string(&p).map_err(io(&p))?;
    serde_json::from_str(&text).map_err(|e| SweepError::Spec {
        path: p,
        message: e.to_string(),
    })
}
