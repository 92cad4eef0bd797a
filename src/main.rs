//! `dlo`: command-line entry point. Parses arguments and calls the library; nothing else.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use dlo::cli::{self, Globals};

#[derive(Parser)]
#[command(name = "dlo", version, about = "Workbench for learned quasi-static 3D cable models held by two robot arms")]
struct Args {
    /// Folder for everything the workbench writes (datasets, checkpoints, experiments, .rrd).
    #[arg(long, global = true, env = "DLO_RUNS", default_value = "runs")]
    runs: PathBuf,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Dataset files in the paper's format.
    #[command(subcommand)]
    Dataset(DatasetCmd),
    /// Metrics, for checking by hand.
    #[command(subcommand)]
    Metric(MetricCmd),
    /// Benchmarks that print timings.
    #[command(subcommand)]
    Bench(BenchCmd),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Write and read a synthetic split of the given size.
    Io {
        #[arg(long, default_value_t = 30.0)]
        megabytes: f64,
    },
}

#[derive(Subcommand)]
enum DatasetCmd {
    /// Validate every split of a dataset folder; exits non-zero at the first bad file.
    Check {
        /// Dataset folder, or the name of one under runs/datasets/.
        dir: String,
    },
    /// Sample counts, cable length and motion statistics of a dataset.
    Info {
        dir: String,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Datasets under runs/datasets/ and any folders given.
    List { dirs: Vec<PathBuf> },
}

#[derive(Subcommand)]
enum MetricCmd {
    /// L3 distance between two point lists (files with one `x y z` per line).
    L3 { a: PathBuf, b: PathBuf },
}

fn run(args: Args) -> anyhow::Result<()> {
    let g = Globals { runs: args.runs };
    match args.command {
        Command::Dataset(DatasetCmd::Check { dir }) => cli::dataset_check(&g, &dir),
        Command::Dataset(DatasetCmd::Info { dir, json }) => cli::dataset_info(&g, &dir, json),
        Command::Dataset(DatasetCmd::List { dirs }) => cli::dataset_list(&g, &dirs),
        Command::Metric(MetricCmd::L3 { a, b }) => cli::metric_l3(&a, &b),
        Command::Bench(BenchCmd::Io { megabytes }) => {
            print!("{}", dlo::bench::dataset_io(megabytes)?);
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
