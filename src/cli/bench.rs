//! `dlo bench …`.

use std::path::PathBuf;

use anyhow::Result;

use super::Globals;

/// `dlo bench …`: the benchmarks of [`crate::bench`], as text or JSON.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum BenchCmd {
    /// Write and read a synthetic split of the given size.
    Io {
        /// Size of the synthetic split [MB].
        #[arg(long, default_value_t = 30.0, value_parser = crate::cli::values::positive)]
        megabytes: f64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Training throughput (samples/s) of a model at batch 128.
    Train {
        /// Architecture: mlp, transformer, jacmlp or inbilstm.
        #[arg(long, default_value = "mlp")]
        model: crate::model::ModelKind,
        /// Timed optimiser steps.
        #[arg(long, default_value_t = 100, value_parser = crate::cli::values::at_least_one)]
        steps: usize,
        /// Threads a step is split over.
        #[arg(long, default_value_t = 2, value_parser = crate::cli::values::at_least_one)]
        threads: usize,
        /// f32, or bf16 (which also runs f32 in the same process and prints the ratio).
        #[arg(long, default_value = "f32")]
        precision: crate::model::fast::bf16::Precision,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Inference time per call of each model at batch 1, 16, 128, 512.
    Infer {
        /// One model (default: all four).
        #[arg(long)]
        model: Option<crate::model::ModelKind>,
        /// Threads a call is split over (at batch 1 and from batch 16).
        #[arg(long, default_value_t = 2, value_parser = crate::cli::values::at_least_one)]
        threads: usize,
        /// f32, or bf16 (which also times f32 in the same process and prints the ratio).
        #[arg(long, default_value = "f32")]
        precision: crate::model::fast::bf16::Precision,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// CEM plan time with an MLP at the paper's settings.
    Plan {
        /// Timed plans.
        #[arg(long, default_value_t = 50, value_parser = crate::cli::values::at_least_one)]
        plans: usize,
        /// A trained MLP checkpoint (default: an untrained one of the same size).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// f32, or bf16 (which also times f32 in the same process and prints the ratio).
        #[arg(long, default_value = "f32")]
        precision: crate::model::fast::bf16::Precision,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Equilibrium solves of the two-wire 50 cable from a warm start.
    Sim {
        /// Timed solves.
        #[arg(long, default_value_t = 200, value_parser = crate::cli::values::at_least_one)]
        solves: usize,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

impl BenchCmd {
    pub fn run(self, g: &Globals) -> Result<()> {
        let out = match self {
            BenchCmd::Io { megabytes, json } => (crate::bench::dataset_io(megabytes)?, json),
            BenchCmd::Train {
                model,
                steps,
                threads,
                precision,
                json,
            } => (
                crate::bench::train_throughput(model, steps, threads, precision)?,
                json,
            ),
            BenchCmd::Infer {
                model,
                threads,
                precision,
                json,
            } => {
                let kinds = model
                    .map(|m| vec![m])
                    .unwrap_or_else(crate::model::ModelKind::learned);
                (crate::bench::inference(&kinds, threads, precision)?, json)
            }
            BenchCmd::Plan {
                plans,
                checkpoint,
                precision,
                json,
            } => (
                crate::bench::plan_time(plans, checkpoint.as_deref(), precision)?,
                json,
            ),
            BenchCmd::Sim { solves, json } => (crate::bench::sim_solve(&g.rig()?, solves)?, json),
        };
        match out {
            (out, true) => println!("{}", serde_json::to_string_pretty(&out.json)?),
            (out, false) => print!("{}", out.text),
        }
        Ok(())
    }
}
