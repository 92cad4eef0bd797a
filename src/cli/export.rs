//! `dlo export`: a checkpoint as an ONNX model ([`crate::onnx`]).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::Globals;
use crate::dataset::{Dataset, Sample, Split, registry};
use crate::onnx::{ExportOptions, ExportReport};
use crate::train::checkpoint;

/// Rows the export runs in tract before writing.
pub const CHECK_ROWS: usize = 64;

/// The options of `dlo export`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportCli {
    /// Checkpoint folder (runs/checkpoints/...).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The ONNX file to write.
    #[arg(long, value_name = "PATH")]
    pub onnx: PathBuf,
    /// Bake test-time length scaling to a cable of this length [m] into the model (from the
    /// checkpoint's training length).
    #[arg(long, value_parser = super::values::positive)]
    pub scale_to_length: Option<f64>,
    /// The ONNX opset to write (13 to 21; below 17 layer norm is written out).
    #[arg(long, default_value_t = crate::onnx::DEFAULT_OPSET, value_parser = clap::value_parser!(i64).range(crate::onnx::graph::MIN_OPSET..=crate::onnx::graph::MAX_OPSET))]
    pub opset: i64,
    /// The type of the input row and the output: f64 (double, as the workbench computes), or
    /// f32 for runtimes without double (TensorRT).
    #[arg(long, value_enum, default_value_t = crate::onnx::InputType::F64)]
    pub input: crate::onnx::InputType,
    /// Replace the file if it exists.
    #[arg(long)]
    pub force: bool,
    /// The dataset whose rows the export is checked on (folder or name under runs/datasets/;
    /// default the checkpoint's training set, or synthetic samples where that is not here).
    #[arg(long)]
    pub dataset: Option<String>,
    /// The split of --dataset to check on.
    #[arg(long, default_value = "test")]
    pub split: Split,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The rows to check an export on, and what they are.
fn check_rows(runs: &Path, a: &ExportCli, trained_on: &str) -> Result<(Vec<Sample>, String)> {
    let from = |name: &str| -> Result<(Vec<Sample>, String)> {
        let dir = registry::resolve(name, runs);
        let ds = Dataset::load(&dir)?;
        let rows = ds.split(a.split);
        if rows.is_empty() {
            bail!("{}: the {} split is empty", dir.display(), a.split);
        }
        let n = rows.len().min(CHECK_ROWS);
        Ok((
            rows[..n].to_vec(),
            format!("{} {} ({n} rows)", ds.name(), a.split),
        ))
    };
    if let Some(d) = &a.dataset {
        return from(d).with_context(|| format!("--dataset {d}"));
    }
    if Path::new(trained_on).join("train.tsv").exists()
        && let Ok(found) = from(trained_on)
    {
        return Ok(found);
    }
    let mut rng = crate::rng::Rng::new(0);
    let rows = (0..CHECK_ROWS)
        .map(|_| crate::measure::synthetic_sample(&mut rng))
        .collect();
    Ok((
        rows,
        format!("{CHECK_ROWS} synthetic samples (the training set {trained_on} is not here)"),
    ))
}

/// Refuses what is not a checkpoint with weights, naming the file.
fn check_checkpoint(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        bail!("{}: no such checkpoint folder", dir.display());
    }
    let manifest = dir.join(checkpoint::MANIFEST);
    if !manifest.is_file() {
        bail!(
            "{}: not a checkpoint folder (it has no {})",
            dir.display(),
            checkpoint::MANIFEST
        );
    }
    let m = checkpoint::read_manifest(dir)?;
    let weights = dir.join(&m.weights.file);
    if !weights.is_file() {
        bail!(
            "{}: the checkpoint has no weights (its manifest names this file)",
            weights.display()
        );
    }
    Ok(())
}

impl ExportCli {
    /// The export a form or a script describes: the checkpoint to `onnx`, checked on the
    /// default rows, without length scaling unless given.
    pub fn new(checkpoint: &Path, onnx: &Path) -> ExportCli {
        ExportCli {
            checkpoint: checkpoint.to_path_buf(),
            onnx: onnx.to_path_buf(),
            scale_to_length: None,
            opset: crate::onnx::DEFAULT_OPSET,
            input: crate::onnx::InputType::F64,
            force: false,
            dataset: None,
            split: Split::Test,
            json: false,
        }
    }

    /// Does the export (nothing printed): the report and the checkpoint's manifest.
    pub fn export(&self, runs: &Path) -> Result<(ExportReport, checkpoint::Manifest)> {
        check_checkpoint(&self.checkpoint)?;
        if self.onnx.exists() && !self.force {
            bail!(
                "{}: exists (give --force to replace it)",
                self.onnx.display()
            );
        }
        let (model, manifest) = checkpoint::load(&self.checkpoint)?;
        let (rows, against) = check_rows(runs, self, &manifest.dataset.path)?;
        let options = ExportOptions {
            scale_to_length: self.scale_to_length,
            opset: self.opset,
            input: self.input,
        };
        let report = crate::onnx::export(
            &model, &manifest, &options, &self.onnx, self.force, &rows, &against,
        )
        .with_context(|| format!("exporting {}", self.checkpoint.display()))?;
        Ok((report, manifest))
    }

    /// One line of what an export wrote.
    pub fn describe(report: &ExportReport, manifest: &checkpoint::Manifest) -> String {
        format!(
            "{} ({}) -> {}: {} nodes, opset {}, {} input, {:.1} kB{}",
            manifest.model.kind().label(),
            manifest.representation,
            report.onnx.display(),
            report.nodes,
            report.opset,
            report.input.onnx_name(),
            report.bytes as f64 / 1e3,
            report
                .scale
                .map(|k| format!(", length-scaled by {k:.4}"))
                .unwrap_or_default()
        )
    }

    pub fn run(&self, g: &Globals) -> Result<ExportReport> {
        let (report, manifest) = self.export(&g.runs)?;
        if self.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            println!("{}", ExportCli::describe(&report, &manifest));
            println!(
                "  checked in tract on {}: largest difference from dlo {:.2e} m",
                report.checked_against, report.largest_difference_m
            );
        }
        Ok(report)
    }
}
