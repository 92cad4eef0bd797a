//! Feature tables (a whole split turned into whitened numbers once) and batches (tensors).

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::Representation;
use crate::dataset::{N_POINTS, Sample};

/// Smallest spread [m, rad or unitless rotation entries] a feature needs to be scaled by its
/// standard deviation. A feature that is (nearly) constant in the training set, like the
/// first cable point of generated data, which is exactly the right TCP, gets scale 1 instead:
/// dividing by its `1e-8` standard deviation would multiply the input by 1e8, so that a
/// micrometre of sensing error elsewhere moved predictions by centimetres.
pub(crate) const MIN_STD: f64 = 1e-5;

/// Per-feature mean and standard deviation of one input group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Whitening {
    pub mean: Vec<f32>,
    /// The divisor of each feature: its standard deviation + 1e-8, or 1 where the standard
    /// deviation is below [`MIN_STD`].
    pub std: Vec<f32>,
    /// The features whose spread was below [`MIN_STD`] (scale 1); checkpoints written before
    /// this was recorded have none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub constant: Vec<usize>,
}

impl Whitening {
    /// Statistics of the columns of a row-major table of `width` columns (std + 1e-8, or 1
    /// for a feature whose standard deviation is below [`MIN_STD`]).
    fn of(table: &[f64], width: usize) -> Whitening {
        let n = (table.len() / width).max(1) as f64;
        let mut mean = vec![0.0f64; width];
        for row in table.chunks(width) {
            row.iter().zip(mean.iter_mut()).for_each(|(x, m)| *m += x);
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0.0f64; width];
        for row in table.chunks(width) {
            row.iter()
                .zip(&mean)
                .zip(var.iter_mut())
                .for_each(|((x, m), v)| *v += (x - m) * (x - m));
        }
        let sd: Vec<f64> = var.iter().map(|v| (v / n).sqrt()).collect();
        Whitening {
            mean: mean.iter().map(|m| *m as f32).collect(),
            std: sd
                .iter()
                .map(|s| if *s < MIN_STD { 1.0 } else { (s + 1e-8) as f32 })
                .collect(),
            constant: sd
                .iter()
                .enumerate()
                .filter(|(_, s)| **s < MIN_STD)
                .map(|(i, _)| i)
                .collect(),
        }
    }

    fn apply(&self, table: &[f64]) -> Vec<f32> {
        let mut out = Vec::with_capacity(table.len());
        for row in table.chunks(self.mean.len().max(1)) {
            out.extend(
                row.iter()
                    .zip(&self.mean)
                    .zip(&self.std)
                    .map(|((x, m), s)| ((*x as f32) - m) / s),
            );
        }
        out
    }
}

/// Whitening statistics of the training split, stored with the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    pub rot: Whitening,
    pub trans: Whitening,
    pub cable: Whitening,
    pub edges: Whitening,
}

/// A representation with its whitening: turns samples into network inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Features {
    pub representation: Representation,
    pub stats: FeatureStats,
}

/// Raw (not whitened) feature columns of a set of samples.
struct Raw {
    rot: Vec<f64>,
    trans: Vec<f64>,
    cable: Vec<f64>,
    edges: Vec<f64>,
    move_vec: Vec<f64>,
    target: Vec<f64>,
}

/// Which groups [`raw`] fills (the others stay empty).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Groups {
    All,
    /// Rotations, translations and the move vector.
    Moves,
}

/// The raw columns of `groups`.
fn raw(rep: &Representation, samples: &[Sample], groups: Groups) -> Raw {
    let n = samples.len();
    let mut r = Raw {
        rot: Vec::with_capacity(n * rep.rot_features()),
        trans: Vec::with_capacity(n * 6),
        cable: Vec::with_capacity(n * 192),
        edges: Vec::with_capacity(n * 189),
        move_vec: Vec::with_capacity(n * rep.move_dim()),
        target: Vec::with_capacity(n * 192),
    };
    for s in samples {
        rep.rotations(s, &mut r.rot);
        rep.translations(s, &mut r.trans);
        rep.move_vector(s, &mut r.move_vec);
        if groups == Groups::All {
            rep.cable_of(&s.state_0, &mut r.cable);
            push_differences(&mut r.edges, &s.state_0[1..], &s.state_0[..N_POINTS - 1]);
            push_differences(&mut r.target, &s.state_1, &s.state_0);
        }
    }
    r
}

/// Appends `a[i] - b[i]` for every point, x y z (a sized write: pushing each point through a
/// temporary had made this about a third of the cost of building a planning batch).
fn push_differences(
    out: &mut Vec<f64>,
    a: &[nalgebra::Vector3<f64>],
    b: &[nalgebra::Vector3<f64>],
) {
    let start = out.len();
    out.resize(start + 3 * a.len(), 0.0);
    for ((o, p), q) in out[start..].chunks_exact_mut(3).zip(a).zip(b) {
        o[0] = p.x - q.x;
        o[1] = p.y - q.y;
        o[2] = p.z - q.z;
    }
}

/// A split as whitened `f32` columns, ready to be cut into batches.
#[derive(Debug, Clone)]
pub struct FeatureTable {
    pub len: usize,
    pub rot_width: usize,
    pub move_width: usize,
    pub rot: Vec<f32>,
    pub trans: Vec<f32>,
    pub cable: Vec<f32>,
    pub edges: Vec<f32>,
    pub move_vec: Vec<f32>,
    pub target: Vec<f32>,
}

/// Network inputs of a batch. Shapes in the field comments; `B` = batch size.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[B, 4 rot_dim]`: `R_l_0`, `R_r_0`, left move, right move (whitened).
    pub rot: Tensor,
    /// `[B, 6]`: `t_l_0`, move translation (whitened).
    pub trans: Tensor,
    /// `[B, 64, 3]`: the cable in the representation's form (whitened).
    pub cable: Tensor,
    /// `[B, 63, 3]`: the edges of the current state (whitened).
    pub edges: Tensor,
    /// `[B, 2 rot_dim + 3]`: the move vector (not whitened, zero for no move).
    pub move_vec: Tensor,
    /// `[B, 64, 3]`: the displacement `s_1 - s_0` [m].
    pub target: Tensor,
}

impl Features {
    /// Computes the whitening statistics from the training samples.
    pub fn fit(representation: Representation, train: &[Sample]) -> Features {
        let r = raw(&representation, train, Groups::All);
        let stats = FeatureStats {
            rot: Whitening::of(&r.rot, representation.rot_features()),
            trans: Whitening::of(&r.trans, 6),
            cable: Whitening::of(&r.cable, 3 * N_POINTS),
            edges: Whitening::of(&r.edges, 3 * (N_POINTS - 1)),
        };
        Features {
            representation,
            stats,
        }
    }

    /// Whitened feature table of samples.
    pub fn table(&self, samples: &[Sample]) -> FeatureTable {
        let r = raw(&self.representation, samples, Groups::All);
        FeatureTable {
            len: samples.len(),
            rot_width: self.representation.rot_features(),
            move_width: self.representation.move_dim(),
            rot: self.stats.rot.apply(&r.rot),
            trans: self.stats.trans.apply(&r.trans),
            cable: self.stats.cable.apply(&r.cable),
            edges: self.stats.edges.apply(&r.edges),
            move_vec: r.move_vec.iter().map(|v| *v as f32).collect(),
            target: r.target.iter().map(|v| *v as f32).collect(),
        }
    }

    /// [`Features::table`] of samples that all have the current cable of the first (CEM's
    /// candidates): its cable and edge groups are computed once and repeated. The same numbers.
    pub fn table_shared_start(&self, samples: &[Sample]) -> FeatureTable {
        let mut t = self.move_table(samples);
        t.cable = t.cable.repeat(samples.len());
        t.edges = t.edges.repeat(samples.len());
        let mut target = Vec::with_capacity(192 * samples.len());
        for s in samples {
            push_differences(&mut target, &s.state_1, &s.state_0);
        }
        t.target = target.iter().map(|v| *v as f32).collect();
        t
    }

    /// What the shared-start forward passes read ([`crate::model::fast::FastModel::forward_shared`])
    /// of samples that all have the current state of the first: the move groups (rotations,
    /// translations, move vector) of every sample, the state groups (cable, edges, target) of
    /// the first only. The rows it has are those of [`Features::table`]; a network that read
    /// another state row would panic on the short group instead of reading a wrong one.
    pub fn move_table(&self, samples: &[Sample]) -> FeatureTable {
        let Some(first) = samples.first() else {
            return self.table(samples);
        };
        debug_assert!(
            samples.iter().all(|s| s.state_0 == first.state_0),
            "samples with different current cables"
        );
        let mut t = self.table(std::slice::from_ref(first));
        let r = raw(&self.representation, samples, Groups::Moves);
        t.len = samples.len();
        t.rot = self.stats.rot.apply(&r.rot);
        t.trans = self.stats.trans.apply(&r.trans);
        t.move_vec = r.move_vec.iter().map(|v| *v as f32).collect();
        t
    }

    /// A batch of samples, straight from the samples.
    pub fn batch(&self, samples: &[Sample], device: &Device) -> candle_core::Result<Batch> {
        let t = self.table(samples);
        t.batch(&(0..t.len).collect::<Vec<_>>(), device)
    }
}

/// Rows `idx` of a row-major table of `width` columns.
pub(crate) fn gather_rows(src: &[f32], width: usize, idx: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        out.extend_from_slice(&src[i * width..(i + 1) * width]);
    }
    out
}

impl FeatureTable {
    /// The batch of rows `idx`.
    pub fn batch(&self, idx: &[usize], device: &Device) -> candle_core::Result<Batch> {
        let b = idx.len();
        Ok(Batch {
            rot: Tensor::from_vec(
                gather_rows(&self.rot, self.rot_width, idx),
                (b, self.rot_width),
                device,
            )?,
            trans: Tensor::from_vec(gather_rows(&self.trans, 6, idx), (b, 6), device)?,
            cable: Tensor::from_vec(gather_rows(&self.cable, 192, idx), (b, N_POINTS, 3), device)?,
            edges: Tensor::from_vec(
                gather_rows(&self.edges, 189, idx),
                (b, N_POINTS - 1, 3),
                device,
            )?,
            move_vec: Tensor::from_vec(
                gather_rows(&self.move_vec, self.move_width, idx),
                (b, self.move_width),
                device,
            )?,
            target: Tensor::from_vec(
                gather_rows(&self.target, 192, idx),
                (b, N_POINTS, 3),
                device,
            )?,
        })
    }
}
