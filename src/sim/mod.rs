//! The physics: a quasi-static discrete elastic rod held by two grippers, the cable presets,
//! the sensing model, and the dataset generator.

/// Revision of the cable physics, recorded in every generated dataset: a dataset of another
/// revision was simulated by other physics.
///
/// - 1: each clamp put the end node at the TCP (first-order error in the clamped tangent).
/// - 2: each clamp centres the end edge on the TCP (second order; the sag of two-wire 50 at
///   80 edges per metre moved by 1-2 %).
pub(crate) const PHYSICS_REVISION: u32 = 2;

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
