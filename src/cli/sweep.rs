//! `dlo sweep run|status|report`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::{Globals, progress_bar};
use crate::experiment::runner::{self, CellState, RunOptions};
use crate::experiment::{ExperimentSpec, report, sweep_dir};
use crate::progress::Reporter;

/// Reads a spec file; a name of a shipped spec (`length`, ...) that is not a file gives the
/// compiled-in copy of `experiments/<name>.toml`.
pub(crate) fn load_spec(path: &Path) -> Result<ExperimentSpec> {
    let shipped = crate::experiment::SHIPPED
        .iter()
        .find(|(n, _)| Path::new(n) == path && !path.exists());
    let text = match shipped {
        Some((_, text)) => text.to_string(),
        None => std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?,
    };
    ExperimentSpec::parse(&text).map_err(|m| anyhow::anyhow!("{}: {m}", path.display()))
}

/// `dlo sweep …`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum SweepCmd {
    /// Run every cell not done yet (interrupted cells resume); writes the report at the end.
    Run {
        /// Experiment spec (TOML; examples in experiments/).
        spec: PathBuf,
        /// Parallel work units: sweep cells run at once (each gets cores / jobs threads).
        #[arg(long, default_value_t = 1, value_parser = crate::cli::values::at_least_one)]
        jobs: usize,
        /// Tiny datasets and 2 epochs per cell: the whole sweep in minutes.
        #[arg(long)]
        quick: bool,
        /// No progress bars.
        #[arg(long)]
        quiet: bool,
    },
    /// Cells and their states: done, running, failed (with the error), interrupted, pending;
    /// merged with Slurm's view (squeue / sacct) for submitted cells.
    Status {
        /// The sweep's name, or its spec file.
        name: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Run exactly one cell (what each Slurm array task runs).
    Cell {
        /// Experiment spec (TOML).
        spec: PathBuf,
        /// The cell's index in the spec's cell list (0-based).
        #[arg(long)]
        index: usize,
        /// The --quick variant of the sweep.
        #[arg(long)]
        quick: bool,
    },
    /// Submit the cells as Slurm job arrays (one task per cell).
    Submit {
        /// Experiment spec (TOML).
        spec: PathBuf,
        /// Use Slurm (the only scheduler supported).
        #[arg(long, required = true)]
        slurm: bool,
        /// Slurm partition (sbatch --partition).
        #[arg(long)]
        partition: Option<String>,
        /// Time limit per task, HH:MM:SS.
        #[arg(long)]
        time: Option<String>,
        /// Cores per task (sbatch --cpus-per-task).
        #[arg(long, value_parser = crate::cli::values::at_least_one)]
        cpus_per_task: Option<usize>,
        /// Memory per task (sbatch --mem, e.g. 8G).
        #[arg(long)]
        mem: Option<String>,
        /// Generic resources per task (sbatch --gres).
        #[arg(long)]
        gres: Option<String>,
        /// The dlo binary the nodes run (default: this one).
        #[arg(long)]
        dlo: Option<PathBuf>,
        /// Print the scripts instead of submitting.
        #[arg(long)]
        dry_run: bool,
        /// Only cells that are not done, pending or running (after failures or timeouts).
        #[arg(long)]
        missing: bool,
        /// The --quick variant of the sweep.
        #[arg(long)]
        quick: bool,
    },
    /// Write report.md (and its tables as report.json), results.csv, figures/*.svg and sweep.rrd.
    Report {
        /// The sweep's name, or its spec file.
        name: String,
    },
}

impl SweepCmd {
    pub fn run(self, g: &Globals) -> Result<()> {
        match self {
            SweepCmd::Run {
                spec,
                jobs,
                quick,
                quiet,
            } => run(g, &spec, jobs, quick, quiet),
            SweepCmd::Status { name, json } => status(g, &name, json),
            SweepCmd::Cell { spec, index, quick } => cell(g, &spec, index, quick),
            SweepCmd::Submit {
                spec,
                slurm: _,
                partition,
                time,
                cpus_per_task,
                mem,
                gres,
                dlo,
                dry_run,
                missing,
                quick,
            } => submit(
                g,
                &spec,
                &SubmitArgs {
                    quick,
                    slurm: crate::experiment::slurm::SlurmOptions {
                        partition,
                        time,
                        cpus_per_task,
                        mem,
                        gres,
                        dlo,
                    },
                    dry_run,
                    missing,
                },
            ),
            SweepCmd::Report { name } => report(g, &name),
        }
    }
}

pub fn run(g: &Globals, spec_path: &Path, jobs: usize, quick: bool, quiet: bool) -> Result<()> {
    let spec = load_spec(spec_path)?;
    let (reporter, rx) = Reporter::channel();
    let drawer = progress_bar::spawn(rx, quiet);
    let res = runner::run(&spec, &g.runs, &RunOptions { jobs, quick }, &reporter);
    drop(reporter);
    let _ = drawer.join();
    let s = res?;
    println!(
        "sweep {}: {} cells done now, {} were done before, {} failed",
        spec.name, s.done, s.skipped, s.failed
    );
    let files = report::write(&g.runs, &spec.name)?;
    println!("report: {}", files.markdown.display());
    Ok(())
}

/// Options of `dlo sweep submit`.
pub struct SubmitArgs {
    pub quick: bool,
    pub slurm: crate::experiment::slurm::SlurmOptions,
    pub dry_run: bool,
    pub missing: bool,
}

pub fn submit(g: &Globals, spec_path: &Path, a: &SubmitArgs) -> Result<()> {
    let spec = load_spec(spec_path)?;
    let (reporter, rx) = Reporter::channel();
    let drawer = progress_bar::spawn(rx, a.dry_run);
    let res = crate::experiment::slurm::submit(
        &spec, &g.runs, a.quick, &a.slurm, a.dry_run, a.missing, &reporter,
    );
    drop(reporter);
    let _ = drawer.join();
    let (scripts, subs) = res?;
    if a.dry_run {
        for s in scripts {
            println!("{s}");
        }
        return Ok(());
    }
    if scripts.is_empty() {
        println!("nothing to submit: every cell is done, pending or running");
    }
    for s in subs.iter().rev().take(scripts.len()).rev() {
        println!(
            "submitted job {} (wave {}, {} cells): {}",
            s.job_id,
            s.wave,
            s.cells.len(),
            s.script.display()
        );
    }
    Ok(())
}

pub fn cell(g: &Globals, spec_path: &Path, index: usize, quick: bool) -> Result<()> {
    let spec = load_spec(spec_path)?;
    let (reporter, rx) = Reporter::channel();
    let drawer = progress_bar::spawn(rx, false);
    let res = crate::experiment::slurm::run_one(&spec, &g.runs, index, quick, &reporter);
    drop(reporter);
    let _ = drawer.join();
    let st = res.map_err(anyhow::Error::msg)?;
    let id = &spec.cells()[index].id;
    match st {
        CellState::Done => {
            println!("cell {index} ({id}): done");
            Ok(())
        }
        other => {
            let err = std::fs::read_to_string(
                runner::cell_dir(&sweep_dir(&g.runs, &spec.name), id).join("failed.json"),
            )
            .unwrap_or_default();
            anyhow::bail!("cell {index} ({id}): {other:?} {err}")
        }
    }
}

/// A sweep's name, given as its name or as the path of its spec file (`dlo sweep run` takes
/// the file; `status` and `report` take either).
fn sweep_name(name: &str) -> Result<String> {
    let p = Path::new(name);
    if name.ends_with(".toml") || p.is_file() {
        return Ok(load_spec(p)?.name);
    }
    Ok(name.to_string())
}

pub fn status(g: &Globals, name: &str, json: bool) -> Result<()> {
    let name = &sweep_name(name)?;
    let dir = sweep_dir(&g.runs, name);
    let spec = runner::stored_spec(&dir)?;
    let cells = spec.cells();
    let slurm = crate::experiment::slurm::slurm_states(&dir);
    let mut counts = std::collections::BTreeMap::new();
    let quick = dir.join("quick").exists();
    let mut rows = Vec::new();
    if !json {
        println!(
            "sweep {name} ({:?}{}), {} cells:",
            spec.kind,
            if quick { ", quick" } else { "" },
            cells.len()
        );
    }
    for c in &cells {
        let st = runner::cell_state(&dir, &c.id);
        // Merge the scheduler's view: a cell that is not done may be queued or running on
        // the cluster, or its task may have died (timeout, node failure) without a record.
        let label = match (&st, slurm.get(&c.id).map(|s| s.as_str())) {
            (CellState::Done, _) => "done".to_string(),
            (_, Some("PENDING")) | (_, Some("REQUEUED")) | (_, Some("CONFIGURING")) => {
                "pending".to_string()
            }
            (_, Some("RUNNING")) | (_, Some("COMPLETING")) => "running".to_string(),
            (
                _,
                Some(
                    s @ ("FAILED" | "TIMEOUT" | "CANCELLED" | "NODE_FAIL" | "OUT_OF_MEMORY"
                    | "PREEMPTED" | "BOOT_FAIL" | "DEADLINE"),
                ),
            ) => format!("failed ({})", s.to_lowercase()),
            (s, _) => format!("{s:?}").to_lowercase(),
        };
        let key = label.split(' ').next().unwrap_or("").to_string();
        *counts.entry(key.clone()).or_insert(0) += 1;
        let mut extra = match st {
            CellState::Failed => {
                std::fs::read_to_string(runner::cell_dir(&dir, &c.id).join("failed.json"))
                    .ok()
                    .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                    .and_then(|v| v["error"].as_str().map(|s| format!(": {s}")))
                    .unwrap_or_default()
            }
            _ => String::new(),
        };
        if (label.starts_with("failed") || slurm.contains_key(&c.id) && st != CellState::Done)
            && let Some(log) = crate::experiment::slurm::task_log(&dir, &c.id)
        {
            extra.push_str(&format!(" (log {})", log.display()));
        }
        if json {
            rows.push(serde_json::json!({
                "cell": c.id,
                "state": key,
                "label": label,
                "detail": extra.trim_start_matches([':', ' ']),
            }));
        } else {
            println!("  {label:<18} {}{extra}", c.id);
        }
    }
    if json {
        let v = serde_json::json!({
            "sweep": name,
            "kind": format!("{:?}", spec.kind).to_lowercase(),
            "quick": quick,
            "cells": rows,
            "counts": counts,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{}",
        counts
            .iter()
            .map(|(k, v)| format!("{v} {k}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

pub fn report(g: &Globals, name: &str) -> Result<()> {
    let f = report::write(&g.runs, &sweep_name(name)?)?;
    println!("{}\n{}", f.markdown.display(), f.csv.display());
    for p in &f.figures {
        println!("{}", p.display());
    }
    if let Some(r) = f.recording {
        println!("{}", r.display());
    }
    Ok(())
}
