//! The physics: a quasi-static discrete elastic rod held by two grippers, the cable presets,
//! the sensing model, and the dataset generator.

pub mod banded;
pub mod dual;
pub mod rod;

pub use rod::{End, Energy, Rod, RodParams, SolveError, SolveOptions, SolveReport};
