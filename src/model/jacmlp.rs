//! JacMLP (the paper's Fig. 2c, after Yu et al. 2023): the MLP's embeddings of the current
//! state only (`R_l_0`, `R_r_0`, `t_l_0`, the cable), whose head outputs a Jacobian
//! `[64 x 3] x (3 + 2 rot_dim)`; the displacement is that Jacobian times the move vector
//! (left rotation change, right rotation change, left translation change), so no move gives
//! no displacement by construction.

use candle_core::{Module, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::fast::FlatParams;
use super::fast::mlp::FastJacMlp;
use super::layers::{Activation, Dense, Scope, Stack, tanh};
use super::{Architecture, ModelError};
use crate::features::{Batch, Cable, Move, Representation, Rotation};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JacMlpSpec {
    #[serde(default = "default_hidden")]
    pub hidden: usize,
    #[serde(default = "default_layers")]
    pub layers: usize,
}

fn default_hidden() -> usize {
    256
}

fn default_layers() -> usize {
    3
}

impl Default for JacMlpSpec {
    fn default() -> Self {
        JacMlpSpec {
            hidden: default_hidden(),
            layers: default_layers(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct JacMlp {
    pub rot: Dense,
    pub trans: Dense,
    pub cable: Dense,
    pub trunk: Stack,
    pub head: Dense,
    pub rot_dim: usize,
    pub move_dim: usize,
}

impl JacMlp {
    /// The network with its parameters in the scope `p` (`jacmlp`).
    pub fn new(spec: &JacMlpSpec, rep: &Representation, mut p: Scope) -> Result<JacMlp> {
        let h = spec.hidden;
        Ok(JacMlp {
            rot: Dense::new(p.pp("rot_embed"), 2 * rep.rot_dim(), h)?,
            trans: Dense::new(p.pp("trans_embed"), 3, h)?,
            cable: Dense::new(p.pp("cable_embed"), Representation::CABLE_FEATURES, h)?,
            trunk: Stack::new(
                p.pp("trunk"),
                &[vec![3 * h], vec![h; spec.layers]].concat(),
                Activation::Tanh,
                false,
            )?,
            head: Dense::output(
                p.pp("head"),
                h,
                Representation::CABLE_FEATURES * rep.move_dim(),
            )?,
            rot_dim: rep.rot_dim(),
            move_dim: rep.move_dim(),
        })
    }

    /// The Jacobian `[B, 192, move_dim]`.
    pub(crate) fn jacobian(&self, b: &Batch) -> Result<Tensor> {
        let (n, _, _) = b.cable.dims3()?;
        let r = tanh(&self.rot.forward(&b.rot.narrow(1, 0, 2 * self.rot_dim)?)?)?;
        let t = tanh(&self.trans.forward(&b.trans.narrow(1, 0, 3)?)?)?;
        let c = tanh(&self.cable.forward(&b.cable.reshape((n, 192))?)?)?;
        let h = self.trunk.forward(&Tensor::cat(&[r, t, c], 1)?)?;
        self.head.forward(&h)?.reshape((n, 192, self.move_dim))
    }

    /// `-> [B, 64, 3]`.
    pub fn forward(&self, b: &Batch) -> Result<Tensor> {
        let n = b.move_vec.dim(0)?;
        let j = self.jacobian(b)?;
        j.matmul(&b.move_vec.unsqueeze(2)?)?.reshape((n, 64, 3))
    }
}

impl Architecture for JacMlp {
    type Spec = JacMlpSpec;
    type Fast = FastJacMlp;
    const NAME: &'static str = "jacmlp";
    const LABEL: &'static str = "JacMLP";

    fn paper_representation() -> Representation {
        Representation {
            rotation: Rotation::Rotmat,
            move_: Move::Difference,
            cable: Cable::Edges,
        }
    }

    fn new(spec: &JacMlpSpec, rep: &Representation, p: Scope) -> Result<JacMlp> {
        JacMlp::new(spec, rep, p)
    }

    fn forward(&self, b: &Batch) -> Result<Tensor> {
        JacMlp::forward(self, b)
    }

    fn fast(
        &self,
        _spec: &JacMlpSpec,
        p: &FlatParams,
    ) -> std::result::Result<FastJacMlp, ModelError> {
        FastJacMlp::of(&p.index(), p, self)
    }
}
