//! `dlo`: command-line entry point. Parses arguments and calls the library; nothing else.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use dlo::cli::{self, Globals};

#[derive(Parser)]
#[command(
    name = "dlo",
    version = dlo::provenance::version(),
    about = "Workbench for learned quasi-static 3D cable models held by two robot arms"
)]
struct Args {
    /// Folder for everything the workbench writes (datasets, checkpoints, experiments, .rrd).
    #[arg(long, global = true, env = "DLO_RUNS", default_value = "runs")]
    runs: PathBuf,
    /// Rig description (TOML) instead of the built-in robots/rig.toml.
    #[arg(long, global = true)]
    rig: Option<PathBuf>,
    /// Without a command: the terminal workbench.
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// The terminal workbench (also what `dlo` without a command opens).
    Tui,
    /// The main job: simulate the two-wire 50 cm dataset, train the paper's MLP on it, evaluate it against no motion and the paper (each step once).
    Demo,
    /// Dataset files in the paper's format.
    #[command(subcommand)]
    Dataset(cli::dataset::DatasetCmd),
    /// The cable simulation.
    #[command(subcommand)]
    Sim(cli::sim::SimCmd),
    /// The UR3 arms: forward and inverse kinematics.
    #[command(subcommand)]
    Robot(cli::robot::RobotCmd),
    /// Train a model on a dataset (resumes an interrupted run in the same folder).
    Train(cli::learn::TrainArgs),
    /// Evaluate a checkpoint (or the no-motion baseline) on a split.
    Eval(cli::learn::EvalArgs),
    /// Export a checkpoint as an ONNX model (in: the paper's row up to the move; out: the predicted s_1), checked in tract before it is written.
    Export(cli::export::ExportCli),
    /// Predict one sample with a checkpoint.
    Predict(cli::learn::PredictArgs),
    /// Plan gripper moves that bring the cable to targets (CEM with a model), executed in the simulator.
    Plan(cli::plan::PlanCli),
    /// Closed-loop shaping: plan, execute, observe, repeat until close to the target.
    Shape(cli::plan::PlanCli),
    /// Experiment sweeps: run (resumable), status, report.
    #[command(subcommand)]
    Sweep(cli::sweep::SweepCmd),
    /// Rerun recordings (.rrd) of dataset samples and evaluations.
    #[command(subcommand)]
    Record(cli::record::RecordCmd),
    /// Open a recording: in Rerun's viewer where there is a display, otherwise (and with
    /// --web) in Rerun's web viewer served on local ports, with the ssh line that forwards
    /// them to your laptop. Needs the `rerun` tool (pip install rerun-sdk==0.36.3).
    View {
        /// The recording (.rrd).
        file: PathBuf,
        /// Serve the web viewer even where there is a display.
        #[arg(long)]
        web: bool,
        /// The web viewer's HTTP port.
        #[arg(long, default_value_t = 9090)]
        web_port: u16,
        /// The gRPC port the web viewer reads the recording from.
        #[arg(long, default_value_t = 9876)]
        grpc_port: u16,
    },
    /// Metrics, for checking by hand.
    #[command(subcommand)]
    Metric(cli::MetricCmd),
    /// Benchmarks that print timings.
    #[command(subcommand)]
    Bench(cli::bench::BenchCmd),
    /// Shell completions for bash, zsh or fish, generated from this command tree.
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
    /// The manual page (roff), generated from this command tree: `dlo man | man -l -`.
    Man {
        /// Write one page per command (dlo.1, dlo-train.1, ...) into this folder instead of
        /// printing the top page.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Pages generated from the repository's committed files.
    #[command(subcommand)]
    Docs(DocsCmd),
}

#[derive(Subcommand)]
enum DocsCmd {
    /// docs/results.md's tables and README.md's results at a glance, from the committed
    /// experiments/measured/*/results.csv (and the command table from this command tree).
    Results {
        /// The repository's root.
        #[arg(long, default_value = ".")]
        root: PathBuf,
        /// Write nothing; fail when a committed page differs from what would be generated.
        #[arg(long)]
        check: bool,
    },
}

fn run(args: Args) -> anyhow::Result<()> {
    let g = Globals {
        runs: args.runs,
        rig: args.rig,
    };
    let Some(command) = args.command else {
        return dlo::tui::run(&g.runs);
    };
    match command {
        Command::Tui => dlo::tui::run(&g.runs),
        Command::View {
            file,
            web,
            web_port,
            grpc_port,
        } => cli::record::view(
            &file,
            &dlo::record::view::ViewOptions {
                web,
                web_port,
                grpc_port,
            },
        ),
        Command::Demo => cli::demo::demo(&g, &g.rig()?),
        Command::Dataset(d) => d.run(&g),
        Command::Sim(s) => s.run(&g),
        Command::Robot(r) => r.run(&g),
        Command::Train(t) => cli::learn::train_cmd(&g, &t),
        Command::Eval(e) => cli::learn::eval_cmd(&g, &e).map(|_| ()),
        Command::Sweep(s) => s.run(&g),
        Command::Plan(p) => cli::plan::run(&g, &p.args(false)).map(|_| ()),
        Command::Shape(p) => cli::plan::run(&g, &p.args(true)).map(|_| ()),
        Command::Record(r) => r.run(&g),
        Command::Export(e) => e.run(&g).map(|_| ()),
        Command::Predict(p) => p.run(&g),
        Command::Metric(cli::MetricCmd::L3 { a, b, json }) => cli::metric_l3(&a, &b, json),
        Command::Bench(b) => b.run(&g),
        Command::Completions { shell } => {
            clap_complete::generate(shell, &mut command_tree(), "dlo", &mut std::io::stdout());
            Ok(())
        }
        Command::Man { out } => man_pages(out.as_deref()),
        Command::Docs(DocsCmd::Results { root, check }) => {
            let commands = command_table();
            cli::docs::results(&root, &commands, check)
        }
    }
}

/// The whole command tree, as `dlo` parses it.
fn command_tree() -> clap::Command {
    use clap::CommandFactory;
    cli::values::allow_negative_numbers(Args::command())
}

/// `dlo man`: the top page on stdout, or a page per command into a folder.
fn man_pages(out: Option<&std::path::Path>) -> anyhow::Result<()> {
    let cmd = command_tree();
    match out {
        None => {
            clap_mangen::Man::new(cmd).render(&mut std::io::stdout())?;
        }
        Some(dir) => {
            std::fs::create_dir_all(dir)?;
            clap_mangen::generate_to(cmd, dir)?;
            println!("{}", dir.display());
        }
    }
    Ok(())
}

/// The README's command table: each command (and subcommand) with its one-line help, from
/// the command tree, so that it lists every command there is.
fn command_table() -> String {
    let mut rows = String::from("| command | what it does |\n|---|---|\n");
    fn walk(cmd: &clap::Command, prefix: &str, rows: &mut String) {
        for sub in cmd.get_subcommands() {
            if sub.is_hide_set() || sub.get_name() == "help" {
                continue;
            }
            let name = format!("{prefix} {}", sub.get_name());
            if sub.has_subcommands() {
                walk(sub, &name, rows);
            } else {
                let about = sub.get_about().map(|a| a.to_string()).unwrap_or_default();
                let first = about.lines().next().unwrap_or("").replace('|', "\\|");
                rows.push_str(&format!("| `{}` | {first} |\n", name.trim()));
            }
        }
    }
    walk(&command_tree(), "dlo", &mut rows);
    rows
}

fn main() -> ExitCode {
    dlo::tune_allocator();
    use clap::{CommandFactory, FromArgMatches};
    let matches = cli::values::allow_negative_numbers(Args::command()).get_matches();
    let args = Args::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", dlo::cli::error_line(&e));
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_tree_is_consistent() {
        command_tree().debug_assert();
    }

    /// Every option and positional argument of every command says what it is.
    #[test]
    fn every_flag_has_help_text() {
        fn walk(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) {
            for a in cmd.get_arguments() {
                let id = a.get_id().as_str();
                if matches!(id, "help" | "version") {
                    continue;
                }
                if a.get_help().is_none() && a.get_long_help().is_none() {
                    missing.push(format!("{path} {id}"));
                }
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &format!("{path} {}", sub.get_name()), missing);
            }
        }
        let mut missing = Vec::new();
        walk(&command_tree(), "dlo", &mut missing);
        assert!(missing.is_empty(), "without help: {missing:?}");
    }

    /// Every command that names a dataset takes `--dataset`.
    #[test]
    fn every_command_that_takes_a_dataset_takes_dash_dash_dataset() {
        fn walk(cmd: &clap::Command, path: &str, bad: &mut Vec<String>) {
            let names_dataset = cmd.get_arguments().any(|a| {
                a.get_value_names()
                    .is_some_and(|v| v.iter().any(|n| n.as_str() == "DATASET"))
                    || a.get_id().as_str() == "dataset"
            });
            let has_long = cmd.get_arguments().any(|a| a.get_long() == Some("dataset"));
            if names_dataset && !has_long {
                bad.push(path.to_string());
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &format!("{path} {}", sub.get_name()), bad);
            }
        }
        let mut bad = Vec::new();
        walk(&command_tree(), "dlo", &mut bad);
        assert!(bad.is_empty(), "no --dataset: {bad:?}");
        // The positional form still works where it was.
        for argv in [
            ["dlo", "dataset", "check", "D"],
            ["dlo", "dataset", "info", "D"],
        ] {
            let m = command_tree().try_get_matches_from(argv).unwrap();
            let a = Args::from_arg_matches(&m).unwrap();
            let Some(Command::Dataset(
                cli::dataset::DatasetCmd::Check { dataset, .. }
                | cli::dataset::DatasetCmd::Info { dataset, .. },
            )) = a.command
            else {
                panic!("{argv:?}");
            };
            assert_eq!(dataset.get(), "D");
        }
        let m = command_tree()
            .try_get_matches_from(["dlo", "dataset", "check", "--dataset", "E"])
            .unwrap();
        let Some(Command::Dataset(cli::dataset::DatasetCmd::Check { dataset, .. })) =
            Args::from_arg_matches(&m).unwrap().command
        else {
            panic!()
        };
        assert_eq!(dataset.get(), "E");
        assert!(
            command_tree()
                .try_get_matches_from(["dlo", "dataset", "check"])
                .is_err()
        );
    }

    /// `--seed` is a random seed wherever it appears: `robot ik`'s joint start is
    /// `--start-joints`.
    #[test]
    fn seed_is_a_random_seed_everywhere() {
        fn walk(cmd: &clap::Command, path: &str, bad: &mut Vec<String>) {
            for a in cmd.get_arguments() {
                if a.get_long() == Some("seed")
                    && a.get_num_args().is_some_and(|n| n.max_values() > 1)
                {
                    bad.push(path.to_string());
                }
            }
            for sub in cmd.get_subcommands() {
                walk(sub, &format!("{path} {}", sub.get_name()), bad);
            }
        }
        let mut bad = Vec::new();
        walk(&command_tree(), "dlo", &mut bad);
        assert!(bad.is_empty(), "--seed takes several values: {bad:?}");
    }

    use clap::FromArgMatches;
}
