//! The networks of the paper's Fig. 2 behind one type: each predicts the displacement
//! `s_1 - s_0` of the 64 points from a [`Batch`]. A "no motion" baseline predicts zero, the
//! floor of every report.

pub mod fast;
pub mod inbilstm;
pub mod jacmlp;
pub mod layers;
pub mod mlp;
pub mod transformer;

use candle_core::{DType, Device, Result, Tensor};
use serde::{Deserialize, Serialize};

use crate::dataset::{Sample, State};
use crate::features::{Batch, Cable, Features, Move, Representation, Rotation};
use layers::ParamStore;

pub use inbilstm::{InBiLstm, InBiLstmSpec};
pub use jacmlp::{JacMlp, JacMlpSpec};
pub use mlp::{Mlp, MlpSpec};
pub use transformer::{Transformer, TransformerSpec};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    Mlp,
    Transformer,
    Jacmlp,
    Inbilstm,
    NoMotion,
}

impl ModelKind {
    pub const LEARNED: [ModelKind; 4] = [
        ModelKind::Mlp,
        ModelKind::Transformer,
        ModelKind::Jacmlp,
        ModelKind::Inbilstm,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Mlp => "mlp",
            ModelKind::Transformer => "transformer",
            ModelKind::Jacmlp => "jacmlp",
            ModelKind::Inbilstm => "inbilstm",
            ModelKind::NoMotion => "no-motion",
        }
    }

    /// The paper's display name.
    pub fn label(self) -> &'static str {
        match self {
            ModelKind::Mlp => "MLP",
            ModelKind::Transformer => "Transformer",
            ModelKind::Jacmlp => "JacMLP",
            ModelKind::Inbilstm => "IN-biLSTM",
            ModelKind::NoMotion => "no motion",
        }
    }

    /// The best representation the paper found for each model (section V-A).
    pub fn paper_representation(self) -> Representation {
        let (rotation, move_, cable) = match self {
            ModelKind::Transformer => (Rotation::AxisAngle, Move::Difference, Cable::Edges),
            ModelKind::Inbilstm => (Rotation::AxisAngle, Move::EndPose, Cable::Points),
            ModelKind::Mlp | ModelKind::NoMotion => {
                (Rotation::Rotmat, Move::EndPose, Cable::Points)
            }
            ModelKind::Jacmlp => (Rotation::Rotmat, Move::Difference, Cable::Edges),
        };
        Representation {
            rotation,
            move_,
            cable,
        }
    }
}

impl std::str::FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "mlp" => Ok(ModelKind::Mlp),
            "transformer" => Ok(ModelKind::Transformer),
            "jacmlp" => Ok(ModelKind::Jacmlp),
            "inbilstm" | "in-bilstm" => Ok(ModelKind::Inbilstm),
            "no-motion" | "nomotion" => Ok(ModelKind::NoMotion),
            _ => Err(format!(
                "unknown model {s:?} (mlp, transformer, jacmlp, inbilstm, no-motion)"
            )),
        }
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A network's architecture; layer sizes default to the paper's (reference facts, section 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ModelSpec {
    Mlp(MlpSpec),
    Transformer(TransformerSpec),
    Jacmlp(JacMlpSpec),
    Inbilstm(InBiLstmSpec),
    NoMotion,
}

impl ModelSpec {
    pub fn paper(kind: ModelKind) -> ModelSpec {
        match kind {
            ModelKind::Mlp => ModelSpec::Mlp(MlpSpec::default()),
            ModelKind::Transformer => ModelSpec::Transformer(TransformerSpec::default()),
            ModelKind::Jacmlp => ModelSpec::Jacmlp(JacMlpSpec::default()),
            ModelKind::Inbilstm => ModelSpec::Inbilstm(InBiLstmSpec::default()),
            ModelKind::NoMotion => ModelSpec::NoMotion,
        }
    }

    pub fn kind(&self) -> ModelKind {
        match self {
            ModelSpec::Mlp(_) => ModelKind::Mlp,
            ModelSpec::Transformer(_) => ModelKind::Transformer,
            ModelSpec::Jacmlp(_) => ModelKind::Jacmlp,
            ModelSpec::Inbilstm(_) => ModelKind::Inbilstm,
            ModelSpec::NoMotion => ModelKind::NoMotion,
        }
    }
}

#[derive(Debug, Clone)]
enum Net {
    Mlp(Mlp),
    Transformer(Transformer),
    Jacmlp(JacMlp),
    Inbilstm(InBiLstm),
    NoMotion,
}

/// A network with its representation, whitening and parameters.
#[derive(Debug, Clone)]
pub struct Model {
    pub spec: ModelSpec,
    pub features: Features,
    pub params: ParamStore,
    net: Net,
}

impl Model {
    /// A freshly initialised model (parameters drawn from `seed`).
    pub fn new(spec: ModelSpec, features: Features, seed: u64, device: &Device) -> Result<Model> {
        let mut params = ParamStore::new(seed, device);
        let rep = features.representation;
        let net = match &spec {
            ModelSpec::Mlp(s) => Net::Mlp(Mlp::new(s, &rep, &mut params)?),
            ModelSpec::Transformer(s) => Net::Transformer(Transformer::new(s, &rep, &mut params)?),
            ModelSpec::Jacmlp(s) => Net::Jacmlp(JacMlp::new(s, &rep, &mut params)?),
            ModelSpec::Inbilstm(s) => Net::Inbilstm(InBiLstm::new(s, &rep, &mut params)?),
            ModelSpec::NoMotion => Net::NoMotion,
        };
        Ok(Model {
            spec,
            features,
            params,
            net,
        })
    }

    pub fn kind(&self) -> ModelKind {
        self.spec.kind()
    }

    /// Predicted displacement `[B, 64, 3]` [m].
    pub fn forward(&self, b: &Batch) -> Result<Tensor> {
        match &self.net {
            Net::Mlp(m) => m.forward(b),
            Net::Transformer(m) => m.forward(b),
            Net::Jacmlp(m) => m.forward(b),
            Net::Inbilstm(m) => m.forward(b),
            Net::NoMotion => Tensor::zeros(b.target.dims(), DType::F32, b.target.device()),
        }
    }

    /// Predicted next states of samples (their `state_0` plus the predicted displacement), in
    /// batches of `batch`, on the fast path.
    pub fn predict_states(&self, samples: &[Sample], batch: usize) -> Result<Vec<State>> {
        let fast = fast::FastModel::of(self).map_err(candle_core::Error::Msg)?;
        let mut out = Vec::with_capacity(samples.len());
        for chunk in samples.chunks(batch.max(1)) {
            let d = fast.forward(&fast::Inputs::from_table(self.features.table(chunk)));
            out.extend(next_states(chunk, &d, 1.0));
        }
        Ok(out)
    }
}

/// Each sample's `state_0` plus its predicted displacement (rows of `d`, `[B, 192]`) divided
/// by `unscale` (test-time length scaling; 1 without).
pub fn next_states(samples: &[Sample], d: &[f32], unscale: f64) -> Vec<State> {
    assert!(
        d.len() >= 192 * samples.len(),
        "{} displacements for {} samples",
        d.len() / 192,
        samples.len()
    );
    samples
        .iter()
        .zip(d.chunks_exact(192))
        .map(|(s, d)| {
            let mut state = s.state_0;
            for (p, d) in state.iter_mut().zip(d.chunks_exact(3)) {
                let step = nalgebra::Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64);
                // Dividing by 1 is the identity: skip its division (12 k per CEM population).
                *p += if unscale == 1.0 { step } else { step / unscale };
            }
            state
        })
        .collect()
}

/// The paper's loss: mean over the points of the summed absolute x/y/z error.
pub fn l1_loss(pred: &Tensor, target: &Tensor) -> Result<Tensor> {
    (pred - target)?
        .abs()?
        .sum(candle_core::D::Minus1)?
        .mean_all()
}
