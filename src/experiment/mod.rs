//! Experiments: sweep specs, their cells, the resumable runner, reports and figures.

pub mod figures;
pub mod paper;
pub mod report;
pub mod runner;
pub mod spec;

pub use runner::{CellState, RunOptions, cell_state, run, sweep_dir};
pub use spec::{Cell, CellWork, ExperimentSpec, Kind};
