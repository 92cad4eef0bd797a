//! IN-biLSTM (the paper's Fig. 2d: Yan et al.'s interaction network with a bidirectional
//! LSTM, adapted): latent 128, tanh. Edges and reversed edges share a 4 x Dense(128) edge
//! encoder. The left move (left orientations and the translations) and the right move (right
//! orientations) each pass 2 x Dense(128). Relation tokens, one per point: [first reversed
//! edge + right move, reversed edge k + edge k-1 for the inner points, last edge + left move],
//! then 2 bidirectional LSTM layers (64 units each way, concatenated). Points pass a
//! 4 x Dense(128) encoder; concatenated with the LSTM output they pass 3 x Dense(128) and
//! Dense(3, tanh) per point.

use candle_core::{Module, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::fast::FlatParams;
use super::fast::inbilstm::FastInBiLstm;
use super::layers::{Activation, Lstm, Scope, Stack};
use super::{Architecture, ModelError};
use crate::features::{Batch, Cable, Move, Representation, Rotation};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InBiLstmSpec {
    #[serde(default = "latent")]
    pub latent: usize,
    /// Units per LSTM direction.
    #[serde(default = "lstm_units")]
    pub lstm_units: usize,
    #[serde(default = "lstm_layers")]
    pub lstm_layers: usize,
}

fn latent() -> usize {
    128
}
fn lstm_units() -> usize {
    64
}
fn lstm_layers() -> usize {
    2
}

impl Default for InBiLstmSpec {
    fn default() -> Self {
        InBiLstmSpec {
            latent: latent(),
            lstm_units: lstm_units(),
            lstm_layers: lstm_layers(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct InBiLstm {
    pub edge_encoder: Stack,
    pub left_move: Stack,
    pub right_move: Stack,
    pub lstm: Vec<(Lstm, Lstm)>,
    pub point_encoder: Stack,
    pub head: Stack,
    pub rot_dim: usize,
}

impl InBiLstm {
    /// The network with its parameters in the scope `p` (`inbilstm`).
    pub fn new(spec: &InBiLstmSpec, rep: &Representation, mut p: Scope) -> Result<InBiLstm> {
        let l = spec.latent;
        let rd = rep.rot_dim();
        let mut lstm = Vec::new();
        let mut input = l;
        for i in 0..spec.lstm_layers {
            let mut layers = p.pp("lstm");
            let mut layer = layers.pp(i);
            lstm.push((
                Lstm::new(layer.pp("forward"), input, spec.lstm_units)?,
                Lstm::new(layer.pp("backward"), input, spec.lstm_units)?,
            ));
            input = 2 * spec.lstm_units;
        }
        Ok(InBiLstm {
            edge_encoder: Stack::new(
                p.pp("edge_encoder"),
                &[3, l, l, l, l],
                Activation::Tanh,
                false,
            )?,
            left_move: Stack::new(
                p.pp("left_move"),
                &[2 * rd + 6, l, l],
                Activation::Tanh,
                false,
            )?,
            right_move: Stack::new(p.pp("right_move"), &[2 * rd, l, l], Activation::Tanh, false)?,
            lstm,
            point_encoder: Stack::new(
                p.pp("point_encoder"),
                &[3, l, l, l, l],
                Activation::Tanh,
                false,
            )?,
            head: Stack::with_output(
                p.pp("head"),
                &[input + l, l, l, l, 3],
                Activation::Tanh,
                false,
            )?,
            rot_dim: rd,
        })
    }

    /// `-> [B, 64, 3]`.
    pub fn forward(&self, b: &Batch) -> Result<Tensor> {
        let rd = self.rot_dim;
        let n_edges = b.edges.dim(1)?;
        // Left: R_l_0, left move rotation, translations. Right: R_r_0, right move rotation.
        let left_in = Tensor::cat(
            &[
                b.rot.narrow(1, 0, rd)?,
                b.rot.narrow(1, 2 * rd, rd)?,
                b.trans.clone(),
            ],
            1,
        )?;
        let right_in = Tensor::cat(&[b.rot.narrow(1, rd, rd)?, b.rot.narrow(1, 3 * rd, rd)?], 1)?;
        let left = self.left_move.forward(&left_in)?.unsqueeze(1)?;
        let right = self.right_move.forward(&right_in)?.unsqueeze(1)?;
        let e = self.edge_encoder.forward(&b.edges)?;
        let r = self.edge_encoder.forward(&b.edges.neg()?)?;
        let tokens = Tensor::cat(
            &[
                (r.narrow(1, 0, 1)? + right)?,
                (r.narrow(1, 1, n_edges - 1)? + e.narrow(1, 0, n_edges - 1)?)?,
                (e.narrow(1, n_edges - 1, 1)? + left)?,
            ],
            1,
        )?;
        let mut h = tokens;
        for (fwd, bwd) in &self.lstm {
            h = Tensor::cat(&[fwd.forward(&h, false)?, bwd.forward(&h, true)?], 2)?;
        }
        let pts = self.point_encoder.forward(&b.cable)?;
        self.head.forward(&Tensor::cat(&[h, pts], 2)?)
    }
}

impl Architecture for InBiLstm {
    type Spec = InBiLstmSpec;
    type Fast = FastInBiLstm;
    const NAME: &'static str = "inbilstm";
    const LABEL: &'static str = "IN-biLSTM";
    const ALIASES: &'static [&'static str] = &["in-bilstm"];

    fn paper_representation() -> Representation {
        Representation {
            rotation: Rotation::AxisAngle,
            move_: Move::EndPose,
            cable: Cable::Points,
        }
    }

    fn new(spec: &InBiLstmSpec, rep: &Representation, p: Scope) -> Result<InBiLstm> {
        InBiLstm::new(spec, rep, p)
    }

    fn forward(&self, b: &Batch) -> Result<Tensor> {
        InBiLstm::forward(self, b)
    }

    fn fast(
        &self,
        spec: &InBiLstmSpec,
        p: &FlatParams,
    ) -> std::result::Result<FastInBiLstm, ModelError> {
        FastInBiLstm::of(&p.index(), p, self, spec)
    }
}
