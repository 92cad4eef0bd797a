//! MLP (the paper's Fig. 2a): three embeddings, each Dense(256, tanh) — the rotations (all
//! four orientations), the translations (`t_l_0` and the move), the flattened cable —
//! concatenated, then 3 x Dense(256, tanh) and Dense(192) reshaped to the 64 x 3 displacement.

use candle_core::{Module, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::fast::FlatParams;
use super::fast::mlp::FastMlp;
use super::layers::{Activation, Dense, Scope, Stack, tanh};
use super::{Architecture, ModelError};
use crate::features::{Batch, Cable, Move, Representation, Rotation};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpSpec {
    #[serde(default = "default_hidden")]
    pub hidden: usize,
    /// Dense layers after the concatenation.
    #[serde(default = "default_layers")]
    pub layers: usize,
}

fn default_hidden() -> usize {
    256
}

fn default_layers() -> usize {
    3
}

impl Default for MlpSpec {
    fn default() -> Self {
        MlpSpec {
            hidden: default_hidden(),
            layers: default_layers(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct Mlp {
    pub rot: Dense,
    pub trans: Dense,
    pub cable: Dense,
    pub trunk: Stack,
    pub head: Dense,
}

impl Mlp {
    /// The network with its parameters in the scope `p` (`mlp`).
    pub fn new(spec: &MlpSpec, rep: &Representation, mut p: Scope) -> Result<Mlp> {
        let h = spec.hidden;
        Ok(Mlp {
            rot: Dense::new(p.pp("rot_embed"), rep.rot_features(), h)?,
            trans: Dense::new(p.pp("trans_embed"), Representation::TRANS_FEATURES, h)?,
            cable: Dense::new(p.pp("cable_embed"), Representation::CABLE_FEATURES, h)?,
            trunk: Stack::new(
                p.pp("trunk"),
                &[vec![3 * h], vec![h; spec.layers]].concat(),
                Activation::Tanh,
                false,
            )?,
            head: Dense::output(p.pp("head"), h, Representation::CABLE_FEATURES)?,
        })
    }

    /// `-> [B, 64, 3]`.
    pub fn forward(&self, b: &Batch) -> Result<Tensor> {
        let (n, _, _) = b.cable.dims3()?;
        let r = tanh(&self.rot.forward(&b.rot)?)?;
        let t = tanh(&self.trans.forward(&b.trans)?)?;
        let c = tanh(&self.cable.forward(&b.cable.reshape((n, 192))?)?)?;
        let h = self.trunk.forward(&Tensor::cat(&[r, t, c], 1)?)?;
        self.head.forward(&h)?.reshape((n, 64, 3))
    }
}

impl Architecture for Mlp {
    type Spec = MlpSpec;
    type Fast = FastMlp;
    const NAME: &'static str = "mlp";
    const LABEL: &'static str = "MLP";

    fn paper_representation() -> Representation {
        Representation {
            rotation: Rotation::Rotmat,
            move_: Move::EndPose,
            cable: Cable::Points,
        }
    }

    fn new(spec: &MlpSpec, rep: &Representation, p: Scope) -> Result<Mlp> {
        Mlp::new(spec, rep, p)
    }

    fn forward(&self, b: &Batch) -> Result<Tensor> {
        Mlp::forward(self, b)
    }

    fn fast(&self, _spec: &MlpSpec, p: &FlatParams) -> std::result::Result<FastMlp, ModelError> {
        FastMlp::of(&p.index(), p, self)
    }
}
