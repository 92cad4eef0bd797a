//! Transformer (the paper's Fig. 2b, its proposed model). The context — rotations and
//! translations concatenated — passes two Dense(64) layers without activation and becomes a
//! single context token. Cable tokens: Dense(64) per point, times sqrt(64), plus a sinusoidal
//! positional encoding. Two decoder layers, each: self-attention over the cable tokens (8
//! heads, key dim 64) + residual + LayerNorm, cross-attention to the context token, residual
//! and LayerNorm, feed-forward Dense(256, relu) -> Dense(64) + residual + LayerNorm. No masking,
//! no dropout. A final Dense(3) per point gives the displacement.
//!
//! Attention to a single context token gives that token weight 1 whatever the query, so the
//! released model's cross-attention reduces exactly to its value and output projections of
//! the context; the query and key projections (which can never receive a gradient) are left
//! out.

use candle_core::{Module, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::fast::FlatParams;
use super::fast::transformer::FastTransformer;
use super::layers::{Attention, Dense, LayerNorm, Scope};
use super::{Architecture, ModelError};
use crate::dataset::N_POINTS;
use crate::features::{Batch, Cable, Move, Representation, Rotation};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformerSpec {
    #[serde(default = "d_model")]
    pub model_dim: usize,
    #[serde(default = "heads")]
    pub heads: usize,
    #[serde(default = "key_dim")]
    pub key_dim: usize,
    #[serde(default = "ff")]
    pub feed_forward: usize,
    #[serde(default = "layers")]
    pub layers: usize,
}

fn d_model() -> usize {
    64
}
fn heads() -> usize {
    8
}
fn key_dim() -> usize {
    64
}
fn ff() -> usize {
    256
}
fn layers() -> usize {
    2
}

impl Default for TransformerSpec {
    fn default() -> Self {
        TransformerSpec {
            model_dim: d_model(),
            heads: heads(),
            key_dim: key_dim(),
            feed_forward: ff(),
            layers: layers(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct DecoderLayer {
    pub self_attn: Attention,
    pub norm1: LayerNorm,
    /// Cross-attention to the single context token: `output(value(context))`.
    pub cross_value: Dense,
    pub cross_output: Dense,
    pub norm2: LayerNorm,
    pub ff1: Dense,
    pub ff2: Dense,
    pub norm3: LayerNorm,
}

#[derive(Debug, Clone)]
pub struct Transformer {
    pub context1: Dense,
    pub context2: Dense,
    pub embed: Dense,
    pub positions: Tensor,
    pub layers: Vec<DecoderLayer>,
    pub head: Dense,
    pub model_dim: usize,
}

/// Sinusoidal positional encoding `[n, d]` (Vaswani et al.): sin on even, cos on odd columns.
pub(crate) fn positional_encoding(n: usize, d: usize) -> Vec<f32> {
    let mut pe = vec![0.0f32; n * d];
    for pos in 0..n {
        for i in 0..d {
            let angle = pos as f64 / 10000f64.powf((2 * (i / 2)) as f64 / d as f64);
            pe[pos * d + i] = if i % 2 == 0 { angle.sin() } else { angle.cos() } as f32;
        }
    }
    pe
}

impl Transformer {
    /// The network with its parameters in the scope `p` (`transformer`).
    pub fn new(spec: &TransformerSpec, rep: &Representation, mut p: Scope) -> Result<Transformer> {
        let d = spec.model_dim;
        let inner = spec.heads * spec.key_dim;
        let ctx_in = rep.rot_features() + Representation::TRANS_FEATURES;
        let layers = (0..spec.layers)
            .map(|i| {
                let mut n = p.pp("decoder");
                let mut n = n.pp(i);
                let mut cross = n.pp("cross_attention");
                let (cross_value, cross_output) = (
                    Dense::new(cross.pp("value"), d, inner)?,
                    Dense::new(cross.pp("output"), inner, d)?,
                );
                Ok(DecoderLayer {
                    self_attn: Attention::new(n.pp("self_attention"), d, spec.heads, spec.key_dim)?,
                    norm1: LayerNorm::new(n.pp("norm1"), d)?,
                    cross_value,
                    cross_output,
                    norm2: LayerNorm::new(n.pp("norm2"), d)?,
                    ff1: Dense::new(n.pp("ff1"), d, spec.feed_forward)?,
                    ff2: Dense::new(n.pp("ff2"), spec.feed_forward, d)?,
                    norm3: LayerNorm::new(n.pp("norm3"), d)?,
                })
            })
            .collect::<Result<_>>()?;
        let mut context = p.pp("context");
        let (context1, context2) = (
            Dense::new(context.pp(0), ctx_in, d)?,
            Dense::new(context.pp(1), d, d)?,
        );
        Ok(Transformer {
            context1,
            context2,
            embed: Dense::new(p.pp("embed"), 3, d)?,
            positions: Tensor::from_vec(
                positional_encoding(N_POINTS, d),
                (1, N_POINTS, d),
                p.device(),
            )?,
            layers,
            head: Dense::output(p.pp("head"), d, 3)?,
            model_dim: d,
        })
    }

    /// `-> [B, 64, 3]`.
    pub fn forward(&self, b: &Batch) -> Result<Tensor> {
        // [B, 1, d]
        let ctx = self
            .context2
            .forward(
                &self
                    .context1
                    .forward(&Tensor::cat(&[&b.rot, &b.trans], 1)?)?,
            )?
            .unsqueeze(1)?;
        let mut x = (self.embed.forward(&b.cable)? * (self.model_dim as f64).sqrt())?
            .broadcast_add(&self.positions)?;
        for l in &self.layers {
            x = l.norm1.forward(&(&x + l.self_attn.forward(&x, &x)?)?)?;
            let cross = l.cross_output.forward(&l.cross_value.forward(&ctx)?)?;
            x = l.norm2.forward(&x.broadcast_add(&cross)?)?;
            let f = l.ff2.forward(&l.ff1.forward(&x)?.relu()?)?;
            x = l.norm3.forward(&(&x + f)?)?;
        }
        self.head.forward(&x)
    }
}

impl Architecture for Transformer {
    type Spec = TransformerSpec;
    type Fast = FastTransformer;
    const NAME: &'static str = "transformer";
    const LABEL: &'static str = "Transformer";

    fn paper_representation() -> Representation {
        Representation {
            rotation: Rotation::AxisAngle,
            move_: Move::Difference,
            cable: Cable::Edges,
        }
    }

    fn new(spec: &TransformerSpec, rep: &Representation, p: Scope) -> Result<Transformer> {
        Transformer::new(spec, rep, p)
    }

    fn forward(&self, b: &Batch) -> Result<Tensor> {
        Transformer::forward(self, b)
    }

    fn fast(
        &self,
        spec: &TransformerSpec,
        p: &FlatParams,
    ) -> std::result::Result<FastTransformer, ModelError> {
        FastTransformer::of(&p.index(), p, self, spec)
    }
}
