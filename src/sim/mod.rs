//! The physics: a quasi-static discrete elastic rod held by two grippers, the cable presets,
//! the sensing model, and the dataset generator.

pub mod banded;
pub mod cable;
pub mod dual;
pub mod presets;
pub mod rod;

pub use cable::{Cable, Continuation, Grip, MoveError, MoveStats};
pub use presets::{CablePreset, preset, presets};
pub use rod::{End, Energy, Rod, RodParams, SolveError, SolveOptions, SolveReport};
pub mod generate;
pub mod sensing;
