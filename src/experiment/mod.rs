//! Experiments: sweep specs, their cells, the resumable runner, reports and figures.

pub mod figures;
pub mod paper;
pub mod report;
pub mod results_page;
pub mod runner;
pub mod slurm;
pub mod spec;

pub use runner::{CellState, RunOptions, cell_state, run, sweep_dir};
pub use spec::{Cell, CellWork, ExperimentSpec, Kind};

/// The example specs shipped in `experiments/` (compiled in, so the workbench offers them
/// wherever it runs).
pub(crate) const SHIPPED: [(&str, &str); 7] = [
    (
        "baseline-paper",
        include_str!("../../experiments/baseline-paper.toml"),
    ),
    (
        "baseline-full",
        include_str!("../../experiments/baseline-full.toml"),
    ),
    ("length", include_str!("../../experiments/length.toml")),
    ("transfer", include_str!("../../experiments/transfer.toml")),
    ("timing", include_str!("../../experiments/timing.toml")),
    ("planning", include_str!("../../experiments/planning.toml")),
    (
        "sim-to-real",
        include_str!("../../experiments/sim-to-real.toml"),
    ),
];
