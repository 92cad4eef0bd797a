//! `dlo record dataset|eval` and the `--rrd` / `--connect` options of the other commands.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::Globals;
use crate::dataset::{Dataset, Split, registry};
use crate::record::views::{percentile_indices, record_dataset, record_samples};
use crate::record::{DEFAULT_VIEWER, Recorder};

/// Where a command writes its Rerun recording (`--rrd`, `--no-rrd`, `--connect`).
#[derive(Debug, clap::Args, Clone, Default)]
pub struct RrdArgs {
    /// Recording file (default: in the run's folder).
    #[arg(long)]
    pub rrd: Option<PathBuf>,
    /// Write no recording.
    #[arg(long, conflicts_with = "rrd")]
    pub no_rrd: bool,
    /// Also stream the recording to a running viewer (default rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, num_args = 0..=1)]
    pub connect: Option<Option<String>>,
}

impl RrdArgs {
    /// No recording.
    pub fn none() -> RrdArgs {
        RrdArgs {
            no_rrd: true,
            ..Default::default()
        }
    }

    /// `(path, viewer)` of the recording, `None` for none (path `None`: the command's default).
    pub fn target(&self) -> Option<(Option<PathBuf>, Option<String>)> {
        (!self.no_rrd).then(|| (self.rrd.clone(), connect_url(&self.connect)))
    }
}

/// `dlo record …`.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum RecordCmd {
    /// Dataset samples: both arms, s_0 and s_1.
    Dataset {
        #[command(flatten)]
        dataset: super::DatasetArg,
        /// Split: train, val or test.
        #[arg(long, default_value = "test")]
        split: crate::dataset::Split,
        /// The first N samples (default 20).
        #[arg(long, conflicts_with = "indices", value_parser = crate::cli::values::at_least_one)]
        samples: Option<usize>,
        /// These samples (indices or ranges that include their end, e.g. 0..9).
        #[arg(long, num_args = 1.., value_parser = crate::cli::values::indices)]
        indices: Vec<Vec<usize>>,
        /// Recording file (default: in the dataset's folder).
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Also stream the recording to a running viewer (default rerun+http://127.0.0.1:9876/proxy).
        #[arg(long, num_args = 0..=1)]
        connect: Option<Option<String>>,
    },
    /// The best, median and worst (5th / 50th / 95th percentile) samples of an evaluation.
    Eval {
        /// Checkpoint folder (runs/checkpoints/...).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Dataset folder, or the name of one under runs/datasets/.
        #[arg(long)]
        dataset: String,
        /// Split: train, val or test.
        #[arg(long, default_value = "test")]
        split: crate::dataset::Split,
        /// Further samples to include (indices or ranges that include their end).
        #[arg(long, num_args = 1.., value_parser = crate::cli::values::indices)]
        indices: Vec<Vec<usize>>,
        /// Recording file (default: in the checkpoint's folder).
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Also stream the recording to a running viewer (default rerun+http://127.0.0.1:9876/proxy).
        #[arg(long, num_args = 0..=1)]
        connect: Option<Option<String>>,
    },
}

impl RecordCmd {
    pub fn run(self, g: &Globals) -> Result<()> {
        match self {
            RecordCmd::Dataset {
                dataset,
                split,
                samples,
                indices,
                rrd,
                connect,
            } => record_dataset_cmd(
                g,
                &dataset.get(),
                split,
                samples,
                &indices.concat(),
                rrd,
                connect_url(&connect),
            ),
            RecordCmd::Eval {
                checkpoint,
                dataset,
                split,
                indices,
                rrd,
                connect,
            } => record_eval_cmd(
                g,
                &checkpoint,
                &dataset,
                split,
                &indices.concat(),
                rrd,
                connect_url(&connect),
                false,
            )
            .map(|_| ()),
        }
    }
}

/// `--connect` given without a value means the default viewer address.
pub fn connect_url(connect: &Option<Option<String>>) -> Option<String> {
    connect
        .as_ref()
        .map(|c| c.clone().unwrap_or_else(|| DEFAULT_VIEWER.to_string()))
}

/// The samples to draw: `--indices`, else the first `--samples`.
pub fn pick(n: usize, samples: Option<usize>, indices: &[usize]) -> Result<Vec<usize>> {
    if let Some(bad) = indices.iter().find(|i| **i >= n) {
        bail!("--indices {bad}: the split has {n} samples");
    }
    Ok(if indices.is_empty() {
        (0..samples.unwrap_or(20).min(n)).collect()
    } else {
        indices.to_vec()
    })
}

pub fn record_dataset_cmd(
    g: &Globals,
    dataset: &str,
    split: Split,
    samples: Option<usize>,
    indices: &[usize],
    rrd: Option<PathBuf>,
    connect: Option<String>,
) -> Result<()> {
    let dir = registry::resolve(dataset, &g.runs);
    let ds = Dataset::load(&dir)?;
    let idx = pick(ds.split(split).len(), samples, indices)?;
    let path = rrd.unwrap_or_else(|| {
        g.runs
            .join("recordings")
            .join(format!("{}-{split}.rrd", ds.name()))
    });
    let rig = g.rig()?;
    let (path, unreachable) = record_dataset(&rig, &ds, split, &idx, &path, connect.as_deref())?;
    println!(
        "{}: {} samples{}",
        path.display(),
        idx.len(),
        if unreachable > 0 {
            format!(" ({unreachable} without arms: their TCP poses are out of IK reach)")
        } else {
            String::new()
        }
    );
    Ok(())
}

/// Records the 5th / 50th / 95th percentile samples of an evaluation (the paper's figure of
/// examples) plus chosen indices, with predictions.
#[allow(clippy::too_many_arguments)]
pub fn record_eval_cmd(
    g: &Globals,
    checkpoint: &Path,
    dataset: &str,
    split: Split,
    indices: &[usize],
    rrd: Option<PathBuf>,
    connect: Option<String>,
    quiet: bool,
) -> Result<PathBuf> {
    let ds = Dataset::load(&registry::resolve(dataset, &g.runs))?;
    let (model, _) = crate::train::checkpoint::load(checkpoint)?;
    let samples = ds.split(split);
    let preds = model.predict_states(samples, 512)?;
    let res = crate::eval::results(samples, &preds);
    let rel: Vec<f64> = res.iter().map(|r| r.rel).collect();
    let mut idx = percentile_indices(&rel, &[5.0, 50.0, 95.0]);
    for i in pick(samples.len(), Some(0), indices)? {
        if !idx.contains(&i) {
            idx.push(i);
        }
    }
    let path = rrd.unwrap_or_else(|| {
        checkpoint
            .join("eval")
            .join(format!("{}-{split}.rrd", ds.name()))
    });
    let rec = Recorder::create("dlo_eval", &path, connect.as_deref())?;
    let picked: Vec<_> = idx.iter().map(|&i| preds[i]).collect();
    let n_pct = 3;
    let labels = ["5th percentile", "median", "95th percentile"];
    let order = idx.clone();
    record_samples(&rec, &g.rig()?, &ds, split, &idx, Some(&picked), &|i| {
        let k = order.iter().position(|&j| j == i).unwrap_or(0);
        let what = if k < n_pct {
            labels[k].to_string()
        } else {
            "chosen".into()
        };
        format!(
            "{} {split} sample {i} ({what}): L3 {:.2} cm, relative error {:.1} %",
            ds.name(),
            100.0 * res[i].l3,
            100.0 * res[i].rel
        )
    })
    .context("recording")?;
    let path = rec.finish()?;
    if !quiet {
        println!(
            "{}: samples {:?} (5th / 50th / 95th percentile of the relative error{})",
            path.display(),
            idx,
            if idx.len() > 3 {
                ", then the chosen ones"
            } else {
                ""
            }
        );
    }
    Ok(path)
}

/// `dlo view FILE`: starts the viewer, prints where to look, and waits until it ends (Ctrl-C
/// stops both).
pub fn view(file: &Path, opts: &crate::record::view::ViewOptions) -> Result<()> {
    let mut viewer = crate::record::view::open(file, opts)?;
    println!("{}", viewer.instructions);
    if viewer.url.is_some() {
        println!("(Ctrl-C stops serving)");
    }
    let status = viewer.child.wait().context("waiting for the viewer")?;
    if !status.success() {
        bail!(
            "the viewer ended with {status}{}",
            if viewer.url.is_some() {
                format!(
                    " (are ports {} and {} free? choose others with --web-port and --grpc-port)",
                    opts.web_port, opts.grpc_port
                )
            } else {
                String::new()
            }
        );
    }
    Ok(())
}
