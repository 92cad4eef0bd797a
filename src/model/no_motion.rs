//! The "no motion" baseline: it predicts that the cable does not move, the floor of every
//! report. No parameters; its fast twin is here too.

use candle_core::{DType, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::fast::{FastArchitecture, FastNetwork, FlatParams, Inputs};
use super::layers::Scope;
use super::{Architecture, ModelError};
use crate::features::{Batch, Cable, Move, Representation, Rotation};

/// No layer sizes (stored as `{"kind": "no-motion"}`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct NoMotionSpec {}

#[derive(Debug, Clone)]
pub struct NoMotion;

impl Architecture for NoMotion {
    type Spec = NoMotionSpec;
    type Fast = NoMotion;
    const NAME: &'static str = "no-motion";
    const LABEL: &'static str = "no motion";
    const ALIASES: &'static [&'static str] = &["nomotion"];
    const LEARNED: bool = false;

    /// Any representation does (none is read); the MLP's.
    fn paper_representation() -> Representation {
        Representation {
            rotation: Rotation::Rotmat,
            move_: Move::EndPose,
            cable: Cable::Points,
        }
    }

    fn new(_spec: &NoMotionSpec, _rep: &Representation, _p: Scope) -> Result<NoMotion> {
        Ok(NoMotion)
    }

    fn forward(&self, b: &Batch) -> Result<Tensor> {
        Tensor::zeros(b.target.dims(), DType::F32, b.target.device())
    }

    fn fast(
        &self,
        _spec: &NoMotionSpec,
        _p: &FlatParams,
    ) -> std::result::Result<NoMotion, ModelError> {
        Ok(NoMotion)
    }
}

impl FastNetwork for NoMotion {
    type Cache = ();

    fn forward(&self, _p: &FlatParams, x: &Inputs) -> (Vec<f32>, ()) {
        (vec![0.0; x.batch * 192], ())
    }

    fn backward(&self, _p: &FlatParams, _g: &mut FlatParams, _x: &Inputs, _c: &(), _d: Vec<f32>) {}
}

impl FastArchitecture for NoMotion {}
