//! Running sweep cells as Slurm job arrays: one array task per cell, each running
//! `dlo sweep cell SPEC --index I`, which writes the same atomic `done` marker as the local
//! runner, so local and cluster runs mix and no cell is counted twice.
//!
//! Assumptions: the runs folder is on storage every node sees at the same path, and the
//! `dlo` binary is reachable from the nodes at the path given (default: this executable).
//! Cells that need another cell's result (transfer's pretrained cells, planning) go in a
//! later array that starts after the earlier one ends (`--dependency=afterany`).

use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use super::runner::{self, CellState, RunOptions, cell_dir};
use super::spec::ExperimentSpec;
use crate::progress::Reporter;

/// Resources asked of Slurm per task.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    /// `HH:MM:SS`
    pub time: Option<String>,
    pub cpus_per_task: Option<usize>,
    pub mem: Option<String>,
    pub gres: Option<String>,
    /// The `dlo` the nodes run (default: this executable).
    pub dlo: Option<PathBuf>,
}

/// One submitted array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submission {
    pub wave: usize,
    pub job_id: String,
    /// Cell indices (the array's task ids) and ids.
    pub cells: Vec<(usize, String)>,
    pub script: PathBuf,
}

fn slurm_dir(sweep: &Path) -> PathBuf {
    sweep.join("slurm")
}

/// The spec file the nodes read: the sweep's stored spec as TOML.
pub(crate) fn node_spec(sweep: &Path) -> PathBuf {
    sweep.join("spec.toml")
}

/// Cell indices grouped in waves: a cell goes one wave after the last of the cells it needs.
pub(crate) fn waves(spec: &ExperimentSpec, only: &[usize]) -> Vec<Vec<usize>> {
    let cells = spec.cells();
    let mut depth = vec![0usize; cells.len()];
    for (i, c) in cells.iter().enumerate() {
        for n in c.needs() {
            if let Some(j) = cells.iter().position(|x| x.id == n) {
                depth[i] = depth[i].max(depth[j] + 1);
            }
        }
    }
    let max = depth.iter().copied().max().unwrap_or(0);
    (0..=max)
        .map(|w| {
            (0..cells.len())
                .filter(|i| depth[*i] == w && only.contains(i))
                .collect::<Vec<_>>()
        })
        .filter(|v| !v.is_empty())
        .collect()
}

/// The sbatch script of one wave.
pub fn script(
    spec: &ExperimentSpec,
    runs: &Path,
    sweep: &Path,
    wave: usize,
    indices: &[usize],
    quick: bool,
    o: &SlurmOptions,
) -> String {
    let dlo = o
        .dlo
        .clone()
        .or_else(|| std::env::current_exe().ok())
        .unwrap_or_else(|| PathBuf::from("dlo"));
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!("#SBATCH --job-name=dlo-{}-w{wave}\n", spec.name));
    s.push_str(&format!(
        "#SBATCH --array={}\n",
        indices
            .iter()
            .map(|i| i.to_string())
            .collect::<Vec<_>>()
            .join(",")
    ));
    s.push_str(&format!(
        "#SBATCH --output={}/%A_%a.out\n",
        abs(&slurm_dir(sweep)).display()
    ));
    if let Some(p) = &o.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(t) = &o.time {
        s.push_str(&format!("#SBATCH --time={t}\n"));
    }
    if let Some(c) = o.cpus_per_task {
        s.push_str(&format!("#SBATCH --cpus-per-task={c}\n"));
    }
    if let Some(m) = &o.mem {
        s.push_str(&format!("#SBATCH --mem={m}\n"));
    }
    if let Some(g) = &o.gres {
        s.push_str(&format!("#SBATCH --gres={g}\n"));
    }
    s.push_str("set -e\n");
    s.push_str(&format!(
        "exec {} --runs {} sweep cell {} --index \"$SLURM_ARRAY_TASK_ID\"{}\n",
        abs(&dlo).display(),
        abs(runs).display(),
        abs(&node_spec(sweep)).display(),
        if quick { " --quick" } else { "" }
    ));
    s
}

/// Errors of the Slurm front end.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SlurmError {
    #[error(transparent)]
    Sweep(#[from] runner::SweepError),
    #[error("{command}: {message}")]
    Command { command: String, message: String },
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
}

fn write(path: &Path, text: &str) -> Result<(), SlurmError> {
    crate::fsutil::write_atomic_bytes(path, text.as_bytes()).map_err(|e| SlurmError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Submissions recorded so far.
pub(crate) fn submissions(sweep: &Path) -> Vec<Submission> {
    std::fs::read_to_string(slurm_dir(sweep).join("jobs.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default()
}

/// Prepares the sweep (its folder, stored spec, datasets) and writes the scripts; submits
/// them with sbatch unless `dry_run`. With `missing`, only cells that are not done (and not
/// pending or running in Slurm). Returns the scripts and, when submitted, the submissions.
pub fn submit(
    spec: &ExperimentSpec,
    runs: &Path,
    quick: bool,
    o: &SlurmOptions,
    dry_run: bool,
    missing: bool,
    reporter: &Reporter,
) -> Result<(Vec<String>, Vec<Submission>), SlurmError> {
    let sweep = runner::sweep_dir(runs, &spec.name);
    if !dry_run {
        runner::prepare(spec, runs, &RunOptions { jobs: 1, quick }, reporter)?;
        let toml = toml::to_string(spec).map_err(|e| SlurmError::File {
            path: node_spec(&sweep),
            message: e.to_string(),
        })?;
        write(&node_spec(&sweep), &toml)?;
        std::fs::create_dir_all(slurm_dir(&sweep)).map_err(|e| SlurmError::File {
            path: slurm_dir(&sweep),
            message: e.to_string(),
        })?;
    }
    let cells = spec.cells();
    let live = slurm_states(&sweep);
    let todo: Vec<usize> = (0..cells.len())
        .filter(|&i| {
            let st = runner::cell_state(&sweep, &cells[i].id);
            if !missing {
                return true;
            }
            st != CellState::Done
                && !matches!(
                    live.get(&cells[i].id).map(|s| s.as_str()),
                    Some("PENDING") | Some("RUNNING") | Some("REQUEUED") | Some("CONFIGURING")
                )
        })
        .collect();
    let mut scripts = Vec::new();
    let mut subs = submissions(&sweep);
    let mut previous: Option<String> = None;
    for (w, idx) in waves(spec, &todo).into_iter().enumerate() {
        let text = script(spec, runs, &sweep, w, &idx, quick, o);
        scripts.push(text.clone());
        if dry_run {
            continue;
        }
        let path = slurm_dir(&sweep).join(format!("wave-{w}-{}.sbatch", subs.len()));
        write(&path, &text)?;
        let mut cmd = Command::new("sbatch");
        cmd.arg("--parsable");
        if let Some(p) = &previous {
            cmd.arg(format!("--dependency=afterany:{p}"));
        }
        let out = cmd.arg(&path).output().map_err(|e| SlurmError::Command {
            command: "sbatch".into(),
            message: format!("{e} (is Slurm installed and is sbatch on PATH?)"),
        })?;
        if !out.status.success() {
            return Err(SlurmError::Command {
                command: format!("sbatch {}", path.display()),
                message: String::from_utf8_lossy(&out.stderr).trim().to_string(),
            });
        }
        let id = String::from_utf8_lossy(&out.stdout)
            .trim()
            .split(';')
            .next()
            .unwrap_or("")
            .to_string();
        reporter.log(format!(
            "submitted wave {w} as job {id}: {} cells",
            idx.len()
        ));
        previous = Some(id.clone());
        subs.push(Submission {
            wave: w,
            job_id: id,
            cells: idx.iter().map(|&i| (i, cells[i].id.clone())).collect(),
            script: path,
        });
    }
    if !dry_run {
        let path = slurm_dir(&sweep).join("jobs.json");
        let text = serde_json::to_string_pretty(&subs).map_err(|e| SlurmError::File {
            path: path.clone(),
            message: e.to_string(),
        })?;
        write(&path, &text)?;
    }
    Ok((scripts, subs))
}

/// The scheduler's state of each submitted cell (latest submission wins): `PENDING`,
/// `RUNNING`, `COMPLETED`, `FAILED`, `TIMEOUT`, `CANCELLED`, ... from `squeue` and `sacct`
/// when they are on PATH.
pub(crate) fn slurm_states(sweep: &Path) -> std::collections::HashMap<String, String> {
    let mut out = std::collections::HashMap::new();
    for sub in submissions(sweep) {
        let mut task_state: std::collections::HashMap<usize, String> =
            std::collections::HashMap::new();
        if let Ok(o) = Command::new("sacct")
            .args(["-n", "-P", "-X", "--format=JobID,State", "-j", &sub.job_id])
            .output()
        {
            for line in String::from_utf8_lossy(&o.stdout).lines() {
                let mut parts = line.split('|');
                let (Some(id), Some(st)) = (parts.next(), parts.next()) else {
                    continue;
                };
                if let Some(task) = id.split('_').nth(1).and_then(|t| t.parse::<usize>().ok()) {
                    task_state.insert(task, st.split_whitespace().next().unwrap_or(st).to_string());
                }
            }
        }
        if let Ok(o) = Command::new("squeue")
            .args(["-h", "-r", "-o", "%i|%T", "-j", &sub.job_id])
            .output()
        {
            for line in String::from_utf8_lossy(&o.stdout).lines() {
                let mut parts = line.split('|');
                let (Some(id), Some(st)) = (parts.next(), parts.next()) else {
                    continue;
                };
                if let Some(task) = id.split('_').nth(1).and_then(|t| t.parse::<usize>().ok()) {
                    task_state.insert(task, st.to_string());
                }
            }
        }
        for (i, id) in &sub.cells {
            if let Some(st) = task_state.get(i) {
                out.insert(id.clone(), st.clone());
            }
        }
    }
    out
}

/// The log file of a cell's latest array task.
pub(crate) fn task_log(sweep: &Path, cell: &str) -> Option<PathBuf> {
    submissions(sweep).iter().rev().find_map(|s| {
        s.cells
            .iter()
            .find(|(_, id)| id == cell)
            .map(|(i, _)| slurm_dir(sweep).join(format!("{}_{i}.out", s.job_id)))
    })
}

/// `dlo sweep cell`: runs cell `index` of the sweep if it is not done.
pub(crate) fn run_one(
    spec: &ExperimentSpec,
    runs: &Path,
    index: usize,
    quick: bool,
    reporter: &Reporter,
) -> Result<CellState, String> {
    let cells = spec.cells();
    let cell = cells.get(index).ok_or_else(|| {
        format!(
            "--index {index}: the sweep has {} cells (0 to {})",
            cells.len(),
            cells.len().saturating_sub(1)
        )
    })?;
    let sweep = runner::sweep_dir(runs, &spec.name);
    let _ = cell_dir(&sweep, &cell.id);
    runner::run_single(spec, runs, cell, &RunOptions { jobs: 1, quick }, reporter)
        .map_err(|e| e.to_string())
}
