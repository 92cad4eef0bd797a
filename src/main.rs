//! `dlo`: command-line entry point. Parses arguments and calls the library; nothing else.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args as ClapArgs, Parser, Subcommand};
use dlo::cli::{self, Globals};
use dlo::robot::ArmSide;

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
    Dataset(DatasetCmd),
    /// The cable simulation.
    #[command(subcommand)]
    Sim(SimCmd),
    /// The UR3 arms: forward and inverse kinematics.
    #[command(subcommand)]
    Robot(RobotCmd),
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

/// Cable parameters that override a preset's (SI units): one option per
/// [`dlo::sim::presets::PARAMETERS`] entry (`--bending-stiffness 4e-3`), checked against its
/// range.
#[derive(Clone, Default)]
struct CableOverrides(BTreeMap<String, f64>);

impl CableOverrides {
    fn map(&self) -> BTreeMap<String, f64> {
        self.0.clone()
    }

    fn parser(range: dlo::sim::presets::Range) -> fn(&str) -> Result<f64, String> {
        use dlo::sim::presets::Range;
        match range {
            Range::Positive => dlo::cli::values::positive,
            Range::NonNegative => dlo::cli::values::non_negative,
            Range::UnitInterval => dlo::cli::values::unit_interval,
        }
    }
}

impl clap::FromArgMatches for CableOverrides {
    fn from_arg_matches(m: &clap::ArgMatches) -> Result<Self, clap::Error> {
        let mut o = CableOverrides::default();
        o.update_from_arg_matches(m)?;
        Ok(o)
    }

    fn update_from_arg_matches(&mut self, m: &clap::ArgMatches) -> Result<(), clap::Error> {
        for p in dlo::sim::presets::PARAMETERS {
            if let Some(v) = m.get_one::<f64>(p.name) {
                self.0.insert(p.name.to_string(), *v);
            }
        }
        Ok(())
    }
}

impl ClapArgs for CableOverrides {
    fn augment_args(cmd: clap::Command) -> clap::Command {
        dlo::sim::presets::PARAMETERS.iter().fold(cmd, |cmd, p| {
            cmd.arg(
                clap::Arg::new(p.name)
                    .long(p.flag())
                    .value_name(p.name.to_uppercase())
                    .help(p.doc)
                    .value_parser(clap::builder::ValueParser::new(Self::parser(p.range))),
            )
        })
    }

    fn augment_args_for_update(cmd: clap::Command) -> clap::Command {
        Self::augment_args(cmd)
    }
}

// Parsed once per run: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum DatasetCmd {
    /// Validate every split of a dataset folder; exits non-zero at the first bad file.
    Check {
        #[command(flatten)]
        dataset: cli::DatasetArg,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Sample counts, cable length and motion statistics of a dataset.
    Info {
        #[command(flatten)]
        dataset: cli::DatasetArg,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Datasets under runs/datasets/ and any folders given.
    List {
        /// Further dataset folders to list.
        dirs: Vec<PathBuf>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Download the paper's real recordings and install each set under runs/datasets/
    /// (recorded-two-wire-50, ...): resumable, checked, atomic.
    Fetch {
        /// The archive: `paper` (the authors' recordings; DLO_PAPER_DATA_URL overrides the address).
        what: String,
        /// Install only these sets (e.g. recorded-two-wire-50); default all.
        #[arg(long, num_args = 1..)]
        only: Vec<String>,
        /// Download again and replace the sets already installed.
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Install the paper's sets from an archive or a folder copied by hand (no internet).
    Import {
        /// The zip archive, or a folder holding the sets' folders.
        path: PathBuf,
        /// Install only these sets (e.g. recorded-two-wire-50); default all.
        #[arg(long, num_args = 1..)]
        only: Vec<String>,
        /// Replace the sets already installed.
        #[arg(long)]
        force: bool,
    },
    /// Two datasets side by side: sizes, sequences, motion, TCP distance, sag, curvature, wrist
    /// rotations, and coverage (each val/test state's distance to the nearest training state).
    Compare {
        /// The first dataset (folder or name under runs/datasets/).
        a: String,
        /// The second dataset.
        b: String,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Also draw the distributions overlaid, as PATH.svg and PATH.png.
        #[arg(long)]
        figure: Option<PathBuf>,
    },
    /// Simulate a dataset of the paper's form (written atomically, resumable).
    Generate {
        /// Cable preset (see `dlo sim presets`).
        #[arg(long, default_value = "two-wire-50", conflicts_with = "all")]
        preset: String,
        /// All five presets.
        #[arg(long)]
        all: bool,
        /// Size factor on the paper's split sizes (1 = the paper's).
        #[arg(long, default_value_t = 1.0, value_parser = dlo::cli::values::positive)]
        scale: f64,
        /// Random seed of the generator (start states, moves, sensing noise).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output folder (default runs/datasets/<preset>[-x<scale>][-seed<seed>]).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Parallel work units: sequences simulated at once (default: all cores).
        #[arg(long, value_parser = dlo::cli::values::at_least_one)]
        jobs: Option<usize>,
        /// Replace an existing dataset or a partial run with other parameters.
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        #[command(flatten)]
        cable: CableOverrides,
    },
}

// Parsed once per run: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum SimCmd {
    /// The cable presets and their physical parameters.
    Presets {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Solve each preset at the standard pose and print its mid-span sag.
        #[arg(long)]
        sag: bool,
    },
    /// Equilibrium of a cable held at two TCP poses (right arm base frame, dataset convention).
    Solve {
        /// Cable preset (see `dlo sim presets`).
        #[arg(long, default_value = "two-wire-50")]
        preset: String,
        /// Right TCP pose "x y z qx qy qz qw".
        #[arg(long, allow_hyphen_values = true)]
        right_tcp: String,
        /// Left TCP pose "x y z qx qy qz qw".
        #[arg(long, allow_hyphen_values = true)]
        left_tcp: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        cable: CableOverrides,
    },
}

#[derive(Subcommand)]
enum RobotCmd {
    /// Flange and TCP pose for joint values.
    Fk {
        /// Which arm: left or right.
        #[arg(long)]
        arm: ArmSide,
        /// Six joint values [rad], base to wrist 3.
        #[arg(long, num_args = 6, allow_hyphen_values = true)]
        joints: Vec<f64>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Joint values for a TCP (or flange) pose in the arm's base frame.
    Ik {
        /// Which arm: left or right.
        #[arg(long)]
        arm: ArmSide,
        /// Target pose "x y z qx qy qz qw".
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        /// The pose is in the dataset's base frame (default: the controller's DH base frame).
        #[arg(long)]
        dataset_frame: bool,
        /// The pose is the flange's, not the TCP's.
        #[arg(long)]
        flange: bool,
        /// Joint values [rad] to start from and stay close to (six, base to wrist 3).
        #[arg(long, num_args = 6, allow_hyphen_values = true)]
        start_joints: Option<Vec<f64>>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

fn cores() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2)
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
        Command::Dataset(DatasetCmd::Check { dataset, json }) => {
            cli::dataset_check(&g, &dataset.get(), json)
        }
        Command::Dataset(DatasetCmd::Info { dataset, json }) => {
            cli::dataset_info(&g, &dataset.get(), json)
        }
        Command::Dataset(DatasetCmd::List { dirs, json }) => cli::dataset_list(&g, &dirs, json),
        Command::Dataset(DatasetCmd::Fetch {
            what,
            only,
            force,
            quiet,
        }) => cli::recorded::fetch(&g, &what, &only, force, quiet),
        Command::Dataset(DatasetCmd::Import { path, only, force }) => {
            cli::recorded::import(&g, &path, &only, force)
        }
        Command::Dataset(DatasetCmd::Compare { a, b, json, figure }) => {
            cli::recorded::compare(&g, &a, &b, json, figure.as_ref())
        }
        Command::Dataset(DatasetCmd::Generate {
            preset,
            all,
            scale,
            seed,
            out,
            jobs,
            force,
            quiet,
            cable,
        }) => {
            let presets = if all {
                dlo::sim::presets().into_iter().map(|p| p.name).collect()
            } else {
                vec![preset]
            };
            let a = cli::sim::GenerateArgs {
                presets,
                overrides: cable.map(),
                scale,
                seed,
                out,
                jobs: jobs.unwrap_or_else(cores),
                force,
                quiet,
            };
            cli::sim::dataset_generate(&g, &g.rig()?, &a).map(|_| ())
        }
        Command::Sim(SimCmd::Presets { json, sag }) => cli::sim::list_presets(&g.rig()?, json, sag),
        Command::Sim(SimCmd::Solve {
            preset,
            right_tcp,
            left_tcp,
            json,
            cable,
        }) => cli::sim::solve(
            &g.rig()?,
            &preset,
            &cable.map(),
            &right_tcp,
            &left_tcp,
            json,
        ),
        Command::Robot(RobotCmd::Fk { arm, joints, json }) => {
            cli::robot::fk(&g.rig()?, arm, &joints, json)
        }
        Command::Robot(RobotCmd::Ik {
            arm,
            pose,
            dataset_frame,
            flange,
            start_joints,
            json,
        }) => cli::robot::ik(
            &g.rig()?,
            arm,
            &pose,
            dataset_frame,
            flange,
            start_joints.as_deref(),
            json,
        ),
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

/// A benchmark's text, or its figures as JSON.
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
                DatasetCmd::Check { dataset, .. } | DatasetCmd::Info { dataset, .. },
            )) = a.command
            else {
                panic!("{argv:?}");
            };
            assert_eq!(dataset.get(), "D");
        }
        let m = command_tree()
            .try_get_matches_from(["dlo", "dataset", "check", "--dataset", "E"])
            .unwrap();
        let Some(Command::Dataset(DatasetCmd::Check { dataset, .. })) =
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
