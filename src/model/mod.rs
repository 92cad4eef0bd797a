//! The networks of the paper's Fig. 2 behind one type: each predicts the displacement
//! `s_1 - s_0` of the 64 points from a [`Batch`]. A "no motion" baseline predicts zero, the
//! floor of every report.

pub mod fast;
pub mod inbilstm;
pub mod jacmlp;
pub mod layers;
pub mod mlp;
pub mod no_motion;
pub mod transformer;

use candle_core::{Device, Result, Tensor};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::dataset::{Sample, State};
use crate::features::{Batch, Features, Representation};
use fast::{FastArchitecture, FlatParams};
use layers::{ParamStore, Scope};

pub use inbilstm::{InBiLstm, InBiLstmSpec};
pub use jacmlp::{JacMlp, JacMlpSpec};
pub use mlp::{Mlp, MlpSpec};
pub use no_motion::{NoMotion, NoMotionSpec};
pub use transformer::{Transformer, TransformerSpec};

/// What goes wrong building a network's fast twin.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A parameter the network reads is not in the snapshot.
    #[error("no parameter {0}")]
    MissingParameter(String),
    /// A layer the fast path has no kernel for.
    #[error("{0}")]
    Unsupported(String),
    #[error("the network is a {net} but its spec is a {spec}")]
    KindMismatch {
        net: &'static str,
        spec: &'static str,
    },
    #[error("tensor error: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// One network architecture: everything the workbench needs of it, written once in its own
/// file (the reference model here, its fast twin under `fast/`) and registered with one line
/// in [`registry!`]'s list below.
pub trait Architecture: Sized + Clone + std::fmt::Debug + Send + Sync + 'static {
    /// Its layer sizes; `Default` is the paper's. Stored in checkpoint manifests and sweep
    /// specs under `kind = NAME`.
    type Spec: Clone + std::fmt::Debug + Default + PartialEq + Serialize + DeserializeOwned;
    /// The hand-written forward and backward passes that train and run it.
    type Fast: FastArchitecture;
    /// Its name on the command line, in files and as the prefix of its parameters. The
    /// registry's variant name must be this in kebab-case (`tests::names_are_the_file_format`).
    const NAME: &'static str;
    /// The paper's display name.
    const LABEL: &'static str;
    /// Other spellings the command line takes.
    const ALIASES: &'static [&'static str] = &[];
    /// Whether it has parameters to train (the "no motion" floor has none).
    const LEARNED: bool = true;

    /// The best representation the paper found for it (section V-A).
    fn paper_representation() -> Representation;
    /// A fresh network with its parameters created in `p` (the scope `NAME`).
    fn new(spec: &Self::Spec, rep: &Representation, p: Scope) -> Result<Self>;
    /// The reference forward pass (candle): the displacement `[B, 64, 3]`.
    fn forward(&self, b: &Batch) -> Result<Tensor>;
    /// Its fast twin, reading the parameters `p` (a snapshot of this network's own).
    fn fast(
        &self,
        spec: &Self::Spec,
        p: &FlatParams,
    ) -> std::result::Result<Self::Fast, ModelError>;
}

/// The registry: one line per architecture, `Variant => Type`. It makes [`ModelKind`],
/// [`ModelSpec`], the reference network behind [`Model`] and the fast twin behind
/// [`fast::FastNet`], with every `match` over them.
macro_rules! registry {
    ($($variant:ident => $arch:ty),* $(,)?) => {
        /// Which architecture.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(rename_all = "kebab-case")]
        pub enum ModelKind {
            $($variant,)*
        }

        impl ModelKind {
            /// Every registered architecture, in the registry's order.
            pub const ALL: &'static [ModelKind] = &[$(ModelKind::$variant,)*];

            pub fn name(self) -> &'static str {
                match self {
                    $(ModelKind::$variant => <$arch as Architecture>::NAME,)*
                }
            }

            /// The paper's display name.
            pub(crate) fn label(self) -> &'static str {
                match self {
                    $(ModelKind::$variant => <$arch as Architecture>::LABEL,)*
                }
            }

            fn aliases(self) -> &'static [&'static str] {
                match self {
                    $(ModelKind::$variant => <$arch as Architecture>::ALIASES,)*
                }
            }

            /// Whether it has parameters to train.
            pub(crate) fn is_learned(self) -> bool {
                match self {
                    $(ModelKind::$variant => <$arch as Architecture>::LEARNED,)*
                }
            }

            /// The best representation the paper found for each model (section V-A).
            pub fn paper_representation(self) -> Representation {
                match self {
                    $(ModelKind::$variant => <$arch as Architecture>::paper_representation(),)*
                }
            }
        }

        /// A network's architecture; layer sizes default to the paper's (reference facts,
        /// section 3).
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(tag = "kind", rename_all = "kebab-case")]
        pub enum ModelSpec {
            $($variant(<$arch as Architecture>::Spec),)*
        }

        impl ModelSpec {
            pub fn paper(kind: ModelKind) -> ModelSpec {
                match kind {
                    $(ModelKind::$variant => ModelSpec::$variant(Default::default()),)*
                }
            }

            pub fn kind(&self) -> ModelKind {
                match self {
                    $(ModelSpec::$variant(_) => ModelKind::$variant,)*
                }
            }
        }

        #[derive(Debug, Clone)]
        enum Net {
            $($variant($arch),)*
        }

        impl Net {
            fn new(spec: &ModelSpec, rep: &Representation, p: &mut ParamStore) -> Result<Net> {
                Ok(match spec {
                    $(ModelSpec::$variant(s) => Net::$variant(<$arch as Architecture>::new(
                        s,
                        rep,
                        p.pp(<$arch as Architecture>::NAME),
                    )?),)*
                })
            }

            fn forward(&self, b: &Batch) -> Result<Tensor> {
                match self {
                    $(Net::$variant(m) => m.forward(b),)*
                }
            }

            fn as_any(&self) -> &dyn std::any::Any {
                match self {
                    $(Net::$variant(m) => m,)*
                }
            }

            fn fast(
                &self,
                spec: &ModelSpec,
                p: &FlatParams,
            ) -> std::result::Result<fast::FastNet, ModelError> {
                match (self, spec) {
                    $((Net::$variant(m), ModelSpec::$variant(s)) => {
                        Ok(fast::FastNet::$variant(m.fast(s, p)?))
                    })*
                    #[allow(unreachable_patterns)]
                    _ => Err(ModelError::KindMismatch {
                        net: self.kind().name(),
                        spec: spec.kind().name(),
                    }),
                }
            }

            fn kind(&self) -> ModelKind {
                match self {
                    $(Net::$variant(_) => ModelKind::$variant,)*
                }
            }
        }

        fast::fast_net!($($variant => <$arch as Architecture>::Fast),*);
    };
}

registry! {
    Mlp => Mlp,
    Transformer => Transformer,
    Jacmlp => JacMlp,
    Inbilstm => InBiLstm,
    NoMotion => NoMotion,
}

impl ModelKind {
    /// The architectures with parameters to train, in the registry's order.
    pub fn learned() -> Vec<ModelKind> {
        ModelKind::ALL
            .iter()
            .copied()
            .filter(|k| k.is_learned())
            .collect()
    }
}

impl std::str::FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let s = s.to_ascii_lowercase();
        ModelKind::ALL
            .iter()
            .copied()
            .find(|k| k.name() == s || k.aliases().contains(&s.as_str()))
            .ok_or_else(|| {
                let names: Vec<&str> = ModelKind::ALL.iter().map(|k| k.name()).collect();
                format!("unknown model {s:?} ({})", names.join(", "))
            })
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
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
        let net = Net::new(&spec, &features.representation, &mut params)?;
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
        self.net.forward(b)
    }

    /// The reference network, if it is an `A` (`model.net_as::<Mlp>()`).
    pub(crate) fn net_as<A: Architecture>(&self) -> Option<&A> {
        self.net.as_any().downcast_ref::<A>()
    }

    /// The fast twin of this network, reading the parameters `p` (a snapshot of its own).
    pub(crate) fn fast_net(
        &self,
        p: &FlatParams,
    ) -> std::result::Result<fast::FastNet, ModelError> {
        self.net.fast(&self.spec, p)
    }

    /// Predicted next states of samples (their `state_0` plus the predicted displacement), in
    /// batches of `batch`, on the fast path.
    pub fn predict_states(&self, samples: &[Sample], batch: usize) -> Result<Vec<State>> {
        let fast = fast::FastModel::of(self).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The registry's variant names are the file format's names (serde's kebab-case of the
    /// variant) and parse back.
    #[test]
    fn names_are_the_file_format() {
        for &k in ModelKind::ALL {
            assert_eq!(
                serde_json::to_string(&k).unwrap(),
                format!("\"{}\"", k.name())
            );
            assert_eq!(k.name().parse::<ModelKind>().unwrap(), k);
            let spec = serde_json::to_value(ModelSpec::paper(k)).unwrap();
            assert_eq!(spec["kind"], k.name());
        }
        assert_eq!(
            "in-bilstm".parse::<ModelKind>().unwrap(),
            ModelKind::Inbilstm
        );
        assert_eq!(
            "nomotion".parse::<ModelKind>().unwrap(),
            ModelKind::NoMotion
        );
        assert!("lstm".parse::<ModelKind>().is_err());
    }
}
