//! Jobs the workbench runs in the background: the same specs the CLI builds, run on worker
//! threads that report through the progress events; their logs go to `runs/jobs/<id>/`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::Receiver;

use serde::{Deserialize, Serialize};

use crate::experiment::{ExperimentSpec, RunOptions};
use crate::progress::{EpochReport, Event, Reporter};
use crate::sim::generate::GeneratorSpec;
use crate::train::TrainSpec;

/// What a job does: the CLI's own specs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "job", rename_all = "kebab-case")]
pub enum JobSpec {
    Generate {
        spec: GeneratorSpec,
        out: PathBuf,
    },
    Train {
        spec: TrainSpec,
        out: PathBuf,
    },
    Eval {
        checkpoint: PathBuf,
        dataset: PathBuf,
    },
    Sweep {
        spec: ExperimentSpec,
        quick: bool,
        jobs: usize,
    },
    /// Submit a sweep's missing cells to Slurm.
    SlurmSubmit {
        spec: ExperimentSpec,
        quick: bool,
    },
    /// Download and install the paper's real recordings (`dlo dataset fetch paper`).
    FetchPaper,
    /// Export a checkpoint as an ONNX model (`dlo export`).
    Export {
        checkpoint: PathBuf,
        onnx: PathBuf,
        scale_to_length: Option<f64>,
        opset: i64,
        input: crate::onnx::InputType,
        force: bool,
    },
}

impl JobSpec {
    pub(crate) fn label(&self) -> String {
        match self {
            JobSpec::Generate { spec, out } => format!(
                "generate {} -> {}",
                spec.cable.name,
                out.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            ),
            JobSpec::Train { spec, out } => format!(
                "train {} -> {}",
                spec.model.kind().label(),
                out.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            ),
            JobSpec::Eval { checkpoint, .. } => format!(
                "eval {}",
                checkpoint
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            ),
            JobSpec::Sweep { spec, quick, .. } => format!(
                "sweep {}{}",
                spec.name,
                if *quick { " (quick)" } else { "" }
            ),
            JobSpec::SlurmSubmit { spec, .. } => format!("submit {} to Slurm", spec.name),
            JobSpec::FetchPaper => "fetch the paper's recordings".into(),
            JobSpec::Export {
                checkpoint, onnx, ..
            } => format!(
                "export {} -> {}",
                checkpoint
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                onnx.display()
            ),
        }
    }

    /// The recording a job writes, if any.
    pub fn rrd(&self) -> Option<PathBuf> {
        match self {
            JobSpec::Train { out, .. } => Some(out.join("train.rrd")),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobStatus {
    Running,
    Done,
    Failed(String),
    Cancelled,
}

/// A job and what it has reported so far.
pub struct Job {
    pub id: String,
    pub spec: JobSpec,
    pub status: JobStatus,
    pub stage: String,
    pub done: u64,
    pub total: u64,
    pub epochs: Vec<EpochReport>,
    pub log: Vec<String>,
    pub dir: PathBuf,
    pub started: std::time::Instant,
    reporter: Reporter,
    rx: Receiver<Event>,
    result: Receiver<Result<String, String>>,
}

const LOG_LINES: usize = 200;

impl Job {
    /// Starts `spec` on a worker thread.
    pub fn start(id: String, spec: JobSpec, runs: &Path) -> Job {
        let dir = runs.join("jobs").join(&id);
        let _ = std::fs::create_dir_all(&dir);
        // Best effort (the job runs without it), but never an empty file.
        if let Ok(text) = serde_json::to_string_pretty(&spec) {
            let _ = crate::fsutil::write_atomic_bytes(&dir.join("spec.json"), text.as_bytes());
        }
        let (reporter, rx) = Reporter::channel();
        let (tx, result) = std::sync::mpsc::channel();
        let worker_rep = reporter.clone();
        let worker_spec = spec.clone();
        let runs = runs.to_path_buf();
        std::thread::spawn(move || {
            let r =
                run_job(&worker_spec, &runs, &worker_rep).map_err(|e| crate::cli::error_line(&e));
            let _ = tx.send(r);
        });
        Job {
            id,
            spec,
            status: JobStatus::Running,
            stage: "starting".into(),
            done: 0,
            total: 0,
            epochs: vec![],
            log: vec![],
            dir,
            started: std::time::Instant::now(),
            reporter,
            rx,
            result,
        }
    }

    /// Takes in what the worker reported; true if anything changed.
    pub(crate) fn poll(&mut self) -> bool {
        let mut changed = false;
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join("log.jsonl"))
            .ok();
        while let Ok(ev) = self.rx.try_recv() {
            changed = true;
            if let (Some(f), Ok(line)) = (file.as_mut(), serde_json::to_string(&ev)) {
                let _ = writeln!(f, "{line}");
            }
            match ev {
                Event::Stage { label, total } => {
                    self.stage = label;
                    self.total = total;
                    self.done = 0;
                }
                Event::Progress { done, total } => {
                    self.done = done;
                    self.total = total;
                }
                Event::Epoch(r) => {
                    self.log.push(format!(
                        "epoch {} train {:.5} val {:.5} val median rel {:.1} %",
                        r.epoch,
                        r.train_loss,
                        r.val_loss,
                        100.0 * r.val_median_rel
                    ));
                    self.epochs.push(r);
                }
                Event::Log { line } => self.log.push(line),
                Event::Finished { summary } => self.log.push(summary),
            }
        }
        if self.status == JobStatus::Running
            && let Ok(r) = self.result.try_recv()
        {
            changed = true;
            self.status = match r {
                Ok(summary) => {
                    self.log.push(summary);
                    if self.reporter.is_cancelled() {
                        JobStatus::Cancelled
                    } else {
                        JobStatus::Done
                    }
                }
                Err(e) => {
                    self.log.push(format!("error: {e}"));
                    if self.reporter.is_cancelled() {
                        JobStatus::Cancelled
                    } else {
                        JobStatus::Failed(e)
                    }
                }
            };
            if let Some(f) = file.as_mut() {
                let _ = writeln!(
                    f,
                    "{}",
                    serde_json::json!({ "event": "status", "status": format!("{:?}", self.status) })
                );
            }
        }
        if self.log.len() > LOG_LINES {
            let cut = self.log.len() - LOG_LINES;
            self.log.drain(..cut);
        }
        changed
    }

    /// Asks the worker to stop at its next check (a training stops after its batch; the
    /// partial run stays resumable).
    pub fn cancel(&self) {
        self.reporter.cancel();
    }

    /// Share finished, in [0, 1].
    pub fn ratio(&self) -> f64 {
        match self.status {
            JobStatus::Done => 1.0,
            _ if self.total > 0 => (self.done as f64 / self.total as f64).clamp(0.0, 1.0),
            _ => 0.0,
        }
    }

    /// Estimated seconds left from the progress so far.
    pub(crate) fn eta_s(&self) -> Option<f64> {
        if let Some(e) = self.epochs.last() {
            return Some(e.eta_s);
        }
        let r = self.ratio();
        (self.status == JobStatus::Running && r > 0.0)
            .then(|| self.started.elapsed().as_secs_f64() * (1.0 - r) / r)
    }
}

/// The work of a job (no printing: everything goes through the reporter).
pub(crate) fn run_job(spec: &JobSpec, runs: &Path, reporter: &Reporter) -> anyhow::Result<String> {
    match spec {
        JobSpec::FetchPaper => {
            reporter.stage(
                format!("downloading {}", crate::dataset::recorded::paper_data_url()),
                0,
            );
            let mut staged = false;
            let f = crate::dataset::recorded::fetch_paper(runs, &[], false, &mut |done, total| {
                if let (false, Some(t)) = (staged, total) {
                    reporter.stage("downloading the paper's recordings [bytes]", t);
                    staged = true;
                }
                reporter.progress(done, total.unwrap_or(0));
            })?;
            let lines = crate::dataset::recorded::summary(&f.installed);
            for l in &lines {
                reporter.log(l.clone());
            }
            Ok(format!(
                "the paper's recordings: {} sets under {}",
                f.installed.sets.len(),
                crate::dataset::registry::datasets_dir(runs).display()
            ))
        }
        JobSpec::Generate { spec, out } => {
            let rig = crate::robot::Rig::builtin();
            let jobs = std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2);
            let s = crate::sim::generate::generate(spec, &rig, out, jobs, false, reporter)?;
            Ok(format!(
                "generated {}: {} / {} / {} samples",
                out.display(),
                s.samples[0],
                s.samples[1],
                s.samples[2]
            ))
        }
        JobSpec::Train { spec, out } => {
            let o = crate::train::train(spec, out, reporter)?;
            // The curves go into the run's recording once training is over.
            let rec = crate::record::Recorder::create("dlo_train", &out.join("train.rrd"), None)?;
            for r in &o.history {
                crate::record::scene::log_epoch(&rec.rec, r)?;
            }
            rec.finish()?;
            Ok(format!(
                "trained {}: {} epochs ({}), val median relative error {:.2} %",
                out.display(),
                o.epochs,
                o.stopped_detail(),
                100.0 * o.best.median_rel
            ))
        }
        JobSpec::Export {
            checkpoint,
            onnx,
            scale_to_length,
            opset,
            input,
            force,
        } => {
            reporter.stage("exporting to ONNX and checking it in tract", 1);
            let e = crate::cli::export::ExportCli {
                scale_to_length: *scale_to_length,
                opset: *opset,
                input: *input,
                force: *force,
                ..crate::cli::export::ExportCli::new(checkpoint, onnx)
            };
            let (report, manifest) = e.export(runs)?;
            reporter.progress(1, 1);
            reporter.log(format!(
                "checked in tract on {}: largest difference {:.2e} m",
                report.checked_against, report.largest_difference_m
            ));
            Ok(crate::cli::export::ExportCli::describe(&report, &manifest))
        }
        JobSpec::Eval {
            checkpoint,
            dataset,
        } => {
            reporter.stage("evaluating", 1);
            let (model, _) = crate::train::checkpoint::load(checkpoint)?;
            let ds = crate::dataset::Dataset::load(dataset)?;
            let preds = crate::eval::predict(&model, &ds.test, None)?;
            let res = crate::eval::results(&ds.test, &preds);
            let (rel, l3) = crate::eval::summarize(&res);
            reporter.progress(1, 1);
            Ok(format!(
                "{} on {} test: median relative error {:.2} %, mean {:.2} %, median L3 {:.2} cm",
                model.kind().label(),
                ds.name(),
                100.0 * rel.median,
                100.0 * rel.mean,
                l3.median
            ))
        }
        JobSpec::SlurmSubmit { spec, quick } => {
            let (scripts, subs) = crate::experiment::slurm::submit(
                spec,
                runs,
                *quick,
                &Default::default(),
                false,
                true,
                reporter,
            )?;
            let new: Vec<String> = subs
                .iter()
                .rev()
                .take(scripts.len())
                .map(|s| format!("{} ({} cells)", s.job_id, s.cells.len()))
                .collect();
            Ok(if new.is_empty() {
                "nothing to submit".into()
            } else {
                format!("submitted {}", new.join(", "))
            })
        }
        JobSpec::Sweep { spec, quick, jobs } => {
            let s = crate::experiment::run(
                spec,
                runs,
                &RunOptions {
                    jobs: *jobs,
                    quick: *quick,
                },
                reporter,
            )?;
            crate::experiment::report::write(runs, &spec.name)?;
            Ok(format!(
                "sweep {}: {} done now, {} before, {} failed",
                spec.name, s.done, s.skipped, s.failed
            ))
        }
    }
}
