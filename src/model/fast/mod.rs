//! The fast path: the same four networks as the candle models, with hand-written forward
//! and backward passes over flat `f32` buffers. Used for training (the backward pass) and
//! for inference (no graph, no per-op tensors). It reads and writes the same named
//! parameters, so checkpoints are shared; `tests/fast_path.rs` checks that its outputs and
//! gradients equal the candle models' (which stay the readable reference).

pub mod amx;
pub mod bf16;
mod dnnl;
pub mod inbilstm;
pub mod mlp;
pub mod ops;
mod spare;
pub mod transformer;

use std::borrow::Cow;
use std::collections::HashMap;
use std::sync::OnceLock;

use super::layers::ParamStore;
use super::layers::{Dense, Stack};
use super::{Model, ModelError};
use crate::features::batch::{FeatureTable, gather_rows};

/// Parameters (or their gradients) as flat vectors in the order of the names.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatParams {
    pub names: Vec<String>,
    pub shapes: Vec<Vec<usize>>,
    pub values: Vec<Vec<f32>>,
    /// bf16 copies of the 2-D tensors (empty where none), made by
    /// [`FlatParams::pack_bf16`] and refreshed by the optimiser after each update, so that
    /// bf16 products convert their weights once per step instead of on every call.
    packed: Vec<bf16::AlignedBf16>,
    /// Pair-layout copies of weights that the tiles' few-row products read
    /// ([`FlatParams::pairs`]), made on first use after [`FlatParams::pack_bf16`] and after
    /// each optimiser step.
    pairs: PairCache,
}

/// `op(w)` and `op(w^T)` of each tensor in pair layout, once asked for: a cache of the
/// values, so equal whatever it holds.
#[derive(Debug, Clone, Default)]
struct PairCache(Vec<[OnceLock<amx::Pairs>; 2]>);

impl PartialEq for PairCache {
    fn eq(&self, _: &PairCache) -> bool {
        true
    }
}

impl FlatParams {
    pub fn from_store(store: &ParamStore) -> candle_core::Result<FlatParams> {
        let mut p = FlatParams {
            names: vec![],
            shapes: vec![],
            values: vec![],
            packed: vec![],
            pairs: PairCache::default(),
        };
        for (name, var) in &store.vars {
            p.names.push(name.clone());
            p.shapes.push(var.dims().to_vec());
            p.values
                .push(var.as_tensor().flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(p)
    }

    /// Zeros of the same shapes (a gradient buffer).
    pub(crate) fn zeros_like(&self) -> FlatParams {
        FlatParams {
            names: self.names.clone(),
            shapes: self.shapes.clone(),
            values: self.values.iter().map(|v| vec![0.0; v.len()]).collect(),
            packed: vec![],
            pairs: PairCache::default(),
        }
    }

    /// Keeps bf16 copies of the 2-D tensors (the weights) for the bf16 products to read. The
    /// optimiser refreshes them after each update; whoever else writes `values` afterwards
    /// must call this again (a stale copy is caught where it is read).
    pub fn pack_bf16(&mut self) {
        self.packed = self
            .values
            .iter()
            .zip(&self.shapes)
            .map(|(v, s)| {
                if s.len() == 2 {
                    bf16::AlignedBf16::of(v)
                } else {
                    bf16::AlignedBf16::default()
                }
            })
            .collect();
        self.pairs = PairCache(self.values.iter().map(|_| Default::default()).collect());
    }

    /// Whether [`FlatParams::pack_bf16`] copies are kept.
    pub fn is_packed(&self) -> bool {
        !self.packed.is_empty()
    }

    /// The bf16 copy of tensor `i`, if kept. Panics if it no longer matches the values (they
    /// were written without packing again): three spot checks, first, middle and last.
    pub(crate) fn packed(&self, i: usize) -> Option<&[u16]> {
        let p = self.packed.get(i).filter(|p| !p.is_empty())?;
        let v = &self.values[i];
        for j in [0, v.len() / 2, v.len().saturating_sub(1)] {
            assert!(
                bf16::to_bf16(v[j]) == p[j],
                "the bf16 copy of {} is stale: pack_bf16 after writing the values",
                self.names[i]
            );
        }
        Some(p)
    }

    /// The 2-D tensor `i` (`rows x cols`), or its transpose, in the tiles' pair layout: kept
    /// from its first use until the optimiser next writes the values where bf16 copies are
    /// kept ([`FlatParams::pack_bf16`]), made for the caller otherwise (the same bits). Panics
    /// if a kept copy no longer matches the values.
    pub(crate) fn pairs(&self, i: usize, transposed: bool) -> Cow<'_, amx::Pairs> {
        let (rows, cols) = (self.shapes[i][0], self.shapes[i][1]);
        let v = &self.values[i];
        match self.pairs.0.get(i) {
            Some(cells) => {
                let p = cells[transposed as usize]
                    .get_or_init(|| amx::Pairs::of(v, rows, cols, transposed));
                assert!(
                    p.matches(v, rows, cols, transposed),
                    "the pair-layout copy of {} is stale: pack_bf16 after writing the values",
                    self.names[i]
                );
                Cow::Borrowed(p)
            }
            None => Cow::Owned(amx::Pairs::of(v, rows, cols, transposed)),
        }
    }

    /// The values and their bf16 copies (`None` where none is kept), for the optimiser.
    /// The pair-layout copies are dropped, to be made again from the new values.
    pub(crate) fn values_and_packed(&mut self) -> (&mut [Vec<f32>], Vec<Option<&mut [u16]>>) {
        for cell in self.pairs.0.iter_mut().flatten() {
            cell.take();
        }
        let n = self.values.len();
        let packed: Vec<Option<&mut [u16]>> = if self.packed.is_empty() {
            (0..n).map(|_| None).collect()
        } else {
            self.packed
                .iter_mut()
                .map(|p| (!p.is_empty()).then_some(&mut p[..]))
                .collect()
        };
        (&mut self.values, packed)
    }

    pub fn index(&self) -> HashMap<String, usize> {
        self.names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.clone(), i))
            .collect()
    }

    pub fn clear(&mut self) {
        self.values
            .iter_mut()
            .for_each(|v| v.iter_mut().for_each(|x| *x = 0.0));
    }

    /// `self += other`.
    pub fn add(&mut self, other: &FlatParams) {
        for (a, b) in self.values.iter_mut().zip(&other.values) {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        }
    }

    /// Copies the values into the candle parameters of `store` (same names).
    pub fn write_to(&self, store: &ParamStore) -> candle_core::Result<()> {
        for ((name, shape), v) in self.names.iter().zip(&self.shapes).zip(&self.values) {
            if let Some(var) = store.vars.get(name) {
                var.set(&candle_core::Tensor::from_slice(
                    v,
                    shape.as_slice(),
                    &candle_core::Device::Cpu,
                )?)?;
            }
        }
        Ok(())
    }
}

/// A batch of inputs as flat rows (`B` samples).
#[derive(Debug, Clone)]
pub struct Inputs {
    pub batch: usize,
    pub rot_width: usize,
    pub move_width: usize,
    pub rot: Vec<f32>,
    pub trans: Vec<f32>,
    pub cable: Vec<f32>,
    pub edges: Vec<f32>,
    pub move_vec: Vec<f32>,
    pub target: Vec<f32>,
}

impl Inputs {
    /// Rows `idx` of a feature table.
    pub fn gather(t: &FeatureTable, idx: &[usize]) -> Inputs {
        let g = |src: &[f32], w: usize| gather_rows(src, w, idx);
        Inputs {
            batch: idx.len(),
            rot_width: t.rot_width,
            move_width: t.move_width,
            rot: g(&t.rot, t.rot_width),
            trans: g(&t.trans, 6),
            cable: g(&t.cable, 192),
            edges: g(&t.edges, 189),
            move_vec: g(&t.move_vec, t.move_width),
            target: g(&t.target, 192),
        }
    }

    /// A whole feature table, without copying.
    pub fn from_table(t: FeatureTable) -> Inputs {
        Inputs {
            batch: t.len,
            rot_width: t.rot_width,
            move_width: t.move_width,
            rot: t.rot,
            trans: t.trans,
            cable: t.cable,
            edges: t.edges,
            move_vec: t.move_vec,
            target: t.target,
        }
    }

    /// Rows `lo..hi`.
    pub(crate) fn slice(&self, lo: usize, hi: usize) -> Inputs {
        let s = |v: &[f32], w: usize| v[lo * w..hi * w].to_vec();
        Inputs {
            batch: hi - lo,
            rot_width: self.rot_width,
            move_width: self.move_width,
            rot: s(&self.rot, self.rot_width),
            trans: s(&self.trans, 6),
            cable: s(&self.cable, 192),
            edges: s(&self.edges, 189),
            move_vec: s(&self.move_vec, self.move_width),
            target: s(&self.target, 192),
        }
    }
}

/// A dense layer addressed in [`FlatParams`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct DenseRef {
    pub w: usize,
    pub b: usize,
    pub fan_in: usize,
    pub fan_out: usize,
}

/// The position of the parameter `name` in `p`'s order ([`FlatParams::index`]).
pub(crate) fn param(idx: &HashMap<String, usize>, name: &str) -> Result<usize, ModelError> {
    idx.get(name)
        .copied()
        .ok_or_else(|| ModelError::MissingParameter(name.to_string()))
}

impl DenseRef {
    /// The reference layer `d`'s parameters in `p`.
    pub fn of(
        idx: &HashMap<String, usize>,
        p: &FlatParams,
        d: &Dense,
    ) -> Result<DenseRef, ModelError> {
        let w = param(idx, &d.kernel_name())?;
        Ok(DenseRef {
            w,
            b: param(idx, &d.bias_name())?,
            fan_in: p.shapes[w][0],
            fan_out: p.shapes[w][1],
        })
    }

    /// `y (rows x fan_out, row stride ldy) = x (rows x fan_in, row stride ldx) W + b`.
    pub fn forward(
        &self,
        p: &FlatParams,
        x: &[f32],
        ldx: usize,
        rows: usize,
        y: &mut [f32],
        ldy: usize,
    ) {
        ops::matmul_packed(
            rows,
            self.fan_out,
            self.fan_in,
            x,
            ldx,
            false,
            &p.values[self.w],
            self.fan_out,
            false,
            p.packed(self.w),
            y,
            ldy,
            false,
        );
        ops::add_bias(y, rows, self.fan_out, ldy, &p.values[self.b]);
    }

    /// Accumulates `dW += x^T dy`, `db += sum dy`; writes `dx = dy W^T` when asked.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &[f32],
        ldx: usize,
        rows: usize,
        dy: &[f32],
        ldy: usize,
        dx: Option<(&mut [f32], usize)>,
    ) {
        // dy is read by both products: converted to bf16 once where they run in bf16.
        bf16::sharing(dy, || {
            ops::matmul(
                self.fan_in,
                self.fan_out,
                rows,
                x,
                ldx,
                true,
                dy,
                ldy,
                false,
                &mut g.values[self.w],
                self.fan_out,
                true,
            );
            ops::bias_grad(dy, rows, self.fan_out, ldy, &mut g.values[self.b]);
            if let Some((dx, lddx)) = dx {
                ops::matmul_packed(
                    rows,
                    self.fan_in,
                    self.fan_out,
                    dy,
                    ldy,
                    false,
                    &p.values[self.w],
                    self.fan_out,
                    true,
                    p.packed(self.w),
                    dx,
                    lddx,
                    false,
                );
            }
        })
    }
}

/// A stack of tanh dense layers (all activated unless `linear_last`).
#[derive(Debug, Clone)]
pub(crate) struct StackRef {
    pub layers: Vec<DenseRef>,
    pub linear_last: bool,
}

/// Activations of a [`StackRef`]: the input and each layer's output.
#[derive(Debug, Clone, Default)]
pub(crate) struct StackCache {
    pub outs: Vec<Vec<f32>>,
}

/// Its buffers go back to this thread's spares when a pass is done with them.
impl Drop for StackCache {
    fn drop(&mut self) {
        for v in self.outs.drain(..) {
            spare::spare(v);
        }
    }
}

impl StackCache {
    /// The last layer's output (empty for a stack without layers).
    pub fn last(&self) -> &[f32] {
        self.outs.last().map(|v| &v[..]).unwrap_or(&[])
    }
}

impl StackRef {
    /// The reference stack `s`'s layers in `p` (a stack of tanh layers).
    pub fn of(
        idx: &HashMap<String, usize>,
        p: &FlatParams,
        s: &Stack,
    ) -> Result<StackRef, ModelError> {
        if s.act != super::layers::Activation::Tanh {
            return Err(ModelError::Unsupported(format!(
                "the fast path has tanh stacks only, not {:?} ({})",
                s.act,
                s.layers.first().map(|l| l.name.as_str()).unwrap_or("empty")
            )));
        }
        let layers = s
            .layers
            .iter()
            .map(|l| DenseRef::of(idx, p, l))
            .collect::<Result<_, _>>()?;
        Ok(StackRef {
            layers,
            linear_last: s.linear_last,
        })
    }

    pub fn forward(&self, p: &FlatParams, x: &[f32], ldx: usize, rows: usize) -> StackCache {
        self.run(p, x, ldx, rows, true)
    }

    /// [`StackRef::forward`] keeping only the last output (inference): each layer's buffer is
    /// freed as soon as the next is computed.
    pub(crate) fn forward_last(
        &self,
        p: &FlatParams,
        x: &[f32],
        ldx: usize,
        rows: usize,
    ) -> StackCache {
        self.run(p, x, ldx, rows, false)
    }

    fn run(&self, p: &FlatParams, x: &[f32], ldx: usize, rows: usize, keep: bool) -> StackCache {
        let mut outs: Vec<Vec<f32>> = Vec::with_capacity(if keep { self.layers.len() } else { 1 });
        for (i, l) in self.layers.iter().enumerate() {
            // Written whole by the product.
            let mut y = spare::scratch(rows * l.fan_out);
            match outs.last() {
                None => l.forward(p, x, ldx, rows, &mut y, l.fan_out),
                Some(prev) => l.forward(p, prev, l.fan_in, rows, &mut y, l.fan_out),
            }
            if !(self.linear_last && i + 1 == self.layers.len()) {
                ops::tanh_inplace(&mut y);
            }
            if !keep {
                outs.drain(..).for_each(spare::spare);
            }
            outs.push(y);
        }
        StackCache { outs }
    }

    /// Backward from `dy` (gradient of the last output); returns `dx` if `want_dx`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        cache: &StackCache,
        x: &[f32],
        ldx: usize,
        rows: usize,
        mut dy: Vec<f32>,
        want_dx: bool,
    ) -> Option<Vec<f32>> {
        let n = self.layers.len();
        for i in (0..n).rev() {
            let l = &self.layers[i];
            if !(self.linear_last && i + 1 == n) {
                ops::tanh_backward(&mut dy, &cache.outs[i]);
            }
            let need_dx = i > 0 || want_dx;
            // Written whole by the product.
            let mut dx = if need_dx {
                spare::scratch(rows * l.fan_in)
            } else {
                Vec::new()
            };
            let (xin, ld) = if i == 0 {
                (x, ldx)
            } else {
                (&cache.outs[i - 1][..], l.fan_in)
            };
            l.backward(
                p,
                g,
                xin,
                ld,
                rows,
                &dy,
                l.fan_out,
                if need_dx {
                    Some((&mut dx[..], l.fan_in))
                } else {
                    None
                },
            );
            spare::spare(std::mem::replace(&mut dy, dx));
            if i == 0 {
                return want_dx.then_some(dy);
            }
        }
        None
    }
}

/// The fast twins of the registered architectures as one enum, [`FastNet`], with one arm per
/// architecture in each of its methods (expanded by `model::registry!` from its list, in
/// `model`, and re-exported here).
macro_rules! fast_net {
    ($($variant:ident => $fast:ty),* $(,)?) => {
        /// A network on the fast path.
        #[derive(Debug, Clone)]
        pub enum FastNet {
            $($variant($fast),)*
        }

        impl FastNet {
            /// The fast twin of a model, reading the parameters `p`.
            pub fn of(
                model: &$crate::model::Model,
                p: &$crate::model::fast::FlatParams,
            ) -> std::result::Result<FastNet, ModelError> {
                model.fast_net(p)
            }

            /// The network as the trait its methods come from.
            pub fn as_dyn(&self) -> &dyn $crate::model::fast::FastArchitectureDyn {
                match self {
                    $(FastNet::$variant(m) => m,)*
                }
            }
        }
    };
}
pub use super::FastNet;
pub(crate) use fast_net;

/// What every fast twin offers besides [`FastNetwork`]: the parts of a batch that shares its
/// current state, and how the planner's population is best split. The defaults are those of
/// a network that mixes the state with the move from its first layer on.
pub trait FastArchitecture: FastNetwork + Clone + std::fmt::Debug + Send + Sync {
    /// Whether [`FastArchitecture::shared_part`] gives a part.
    fn shares_state(&self) -> bool {
        false
    }

    /// What the network computes only once for a batch whose samples all share their
    /// current state (cable and gripper poses), computed from row 0 of `x`.
    fn shared_part(&self, _p: &FlatParams, _x: &Inputs) -> Option<Vec<f32>> {
        None
    }

    /// The forward pass of a batch that shares the state `shared` was computed from (the
    /// same function, summed in another order), over `threads` threads; `None` where the
    /// network has no such pass.
    fn forward_shared(
        &self,
        _p: &FlatParams,
        _x: &Inputs,
        _shared: &[f32],
        _threads: usize,
    ) -> Option<Vec<f32>> {
        None
    }

    /// Whether a population that shares its state is best computed in two halves, from
    /// features to next states, the second on the helper thread (the MLP: its shared-state
    /// forward pass is short enough that the features are a large part of the work).
    fn halves_population(&self) -> bool {
        false
    }

    /// Whether its shared-state calls split their work with the helper thread only (not
    /// rayon's pool), so that a planner should keep that thread awake between them.
    fn uses_helper_only(&self) -> bool {
        false
    }

    /// The most samples a training step (`training`) or an inference call runs at once
    /// (`None`: all of a thread's part): networks whose activations per sample are large run
    /// in micro-batches whose activations stay in the core's cache. Each sample's numbers
    /// are the same either way; a training step's gradients are summed in another order.
    fn micro_batch(&self, _training: bool) -> Option<usize> {
        None
    }
}

/// [`FastNetwork`] and [`FastArchitecture`] as an object: what [`FastNet`] dispatches to.
pub trait FastArchitectureDyn: Send + Sync {
    fn infer(&self, p: &FlatParams, x: &Inputs) -> Vec<f32>;
    /// The outputs of the training forward pass (which keeps its activations), over the
    /// inference micro-batches: equal to [`FastArchitectureDyn::infer`]'s.
    fn training_forward(&self, p: &FlatParams, x: &Inputs) -> Vec<f32>;
    /// The L1 loss of a batch (normalised by `rows` samples, so that the gradients of the
    /// parts of a split batch add up to the whole batch's) with its gradient accumulated
    /// into `g`.
    fn loss_and_grad(&self, p: &FlatParams, g: &mut FlatParams, x: &Inputs, rows: usize) -> f32;
    fn shares_state(&self) -> bool;
    fn shared_part(&self, p: &FlatParams, x: &Inputs) -> Option<Vec<f32>>;
    fn forward_shared(
        &self,
        p: &FlatParams,
        x: &Inputs,
        shared: &[f32],
        threads: usize,
    ) -> Option<Vec<f32>>;
    fn halves_population(&self) -> bool;
    fn uses_helper_only(&self) -> bool;
    fn micro_batch(&self, training: bool) -> Option<usize>;
}

impl<N: FastArchitecture> FastArchitectureDyn for N {
    fn infer(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        let mut out = Vec::with_capacity(x.batch * 192);
        micro_batches(self, false, x, |part| {
            out.extend(FastNetwork::infer(self, p, part))
        });
        out
    }
    fn training_forward(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        let mut out = Vec::with_capacity(x.batch * 192);
        micro_batches(self, false, x, |part| {
            out.extend(FastNetwork::forward(self, p, part).0)
        });
        out
    }
    fn loss_and_grad(&self, p: &FlatParams, g: &mut FlatParams, x: &Inputs, rows: usize) -> f32 {
        let mut loss = 0.0;
        micro_batches(self, true, x, |part| {
            loss += train_step(self, p, g, part, rows)
        });
        loss
    }
    fn shares_state(&self) -> bool {
        FastArchitecture::shares_state(self)
    }
    fn shared_part(&self, p: &FlatParams, x: &Inputs) -> Option<Vec<f32>> {
        FastArchitecture::shared_part(self, p, x)
    }
    fn forward_shared(
        &self,
        p: &FlatParams,
        x: &Inputs,
        shared: &[f32],
        threads: usize,
    ) -> Option<Vec<f32>> {
        FastArchitecture::forward_shared(self, p, x, shared, threads)
    }
    fn halves_population(&self) -> bool {
        FastArchitecture::halves_population(self)
    }
    fn uses_helper_only(&self) -> bool {
        FastArchitecture::uses_helper_only(self)
    }
    fn micro_batch(&self, training: bool) -> Option<usize> {
        FastArchitecture::micro_batch(self, training)
    }
}

/// A network of the fast path: a forward pass keeping what its backward pass needs.
pub trait FastNetwork {
    type Cache;
    /// Predicted displacements `[B, 192]` and the activations for [`FastNetwork::backward`].
    fn forward(&self, p: &FlatParams, x: &Inputs) -> (Vec<f32>, Self::Cache);
    /// The forward pass for inference: the outputs only (networks that can skip keeping
    /// activations override it; the numbers are those of [`FastNetwork::forward`]).
    fn infer(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        self.forward(p, x).0
    }
    /// Accumulates the parameter gradients of `dout` (the loss gradient of the outputs).
    fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        c: &Self::Cache,
        dout: Vec<f32>,
    );
}

/// `f` over `x` in the network's micro-batches for training or inference
/// ([`FastArchitecture::micro_batch`]), in order; `x` itself where it is no larger than one.
fn micro_batches<N: FastArchitecture>(
    net: &N,
    training: bool,
    x: &Inputs,
    mut f: impl FnMut(&Inputs),
) {
    match net.micro_batch(training) {
        Some(mb) if x.batch > mb => {
            let mut s = 0;
            while s < x.batch {
                let e = (s + mb).min(x.batch);
                f(&x.slice(s, e));
                s = e;
            }
        }
        _ => f(x),
    }
}

/// Forward, L1 loss, backward: the loss, with the gradient accumulated into `g`.
fn train_step<N: FastNetwork>(
    m: &N,
    p: &FlatParams,
    g: &mut FlatParams,
    x: &Inputs,
    rows: usize,
) -> f32 {
    let (out, cache) = m.forward(p, x);
    let (loss, dout) = l1_and_grad(&out, &x.target, rows);
    m.backward(p, g, x, &cache, dout);
    loss
}

/// The paper's L1 loss (mean over `rows` samples and their 64 points of the summed absolute
/// xyz error) of `pred` against `target`, and its gradient.
pub(crate) fn l1_and_grad(pred: &[f32], target: &[f32], rows: usize) -> (f32, Vec<f32>) {
    let scale = 1.0 / (rows * 64) as f32;
    let mut loss = 0.0f64;
    let grad = pred
        .iter()
        .zip(target)
        .map(|(p, t)| {
            let d = p - t;
            loss += d.abs() as f64;
            if d > 0.0 {
                scale
            } else if d < 0.0 {
                -scale
            } else {
                0.0
            }
        })
        .collect();
    ((loss * scale as f64) as f32, grad)
}

/// What a network computes once for a batch that shares its current state (see
/// [`FastModel::shared_part`]): only the model that made it reads it.
#[derive(Debug, Clone)]
pub struct SharedPart(Vec<f32>);

/// A model's network with a snapshot of its parameters: the fast inference and training
/// path.
#[derive(Debug, Clone)]
pub struct FastModel {
    pub net: FastNet,
    pub params: FlatParams,
}

impl FastModel {
    /// The fast twin of `model` with a snapshot of its parameters; in a bf16 context (the
    /// calling thread's precision) with bf16 copies of its weights too.
    pub fn of(model: &Model) -> Result<FastModel, ModelError> {
        let mut params = FlatParams::from_store(&model.params)?;
        if bf16::current() == bf16::Precision::Bf16 {
            params.pack_bf16();
        }
        let net = model.fast_net(&params)?;
        Ok(FastModel { net, params })
    }

    /// Predicted displacements `[B, 192]`.
    pub fn forward(&self, x: &Inputs) -> Vec<f32> {
        self.net.as_dyn().infer(&self.params, x)
    }

    /// [`FastModel::forward`] with the batch split over `threads` threads (one sample: its
    /// matrix-vector products split by columns with a helper thread; the same numbers).
    pub fn forward_parallel(&self, x: &Inputs, threads: usize) -> Vec<f32> {
        if x.batch == 1 && threads > 1 {
            // One sample: its work split with the helper thread (large matrix-vector products
            // by columns, many-row ones by rows, the Transformer's tokens in two halves).
            return crate::par::with_column_split(|| self.forward(x));
        }
        // Rayon's pool: its threads outlive the call (spawning threads per call costs tens of
        // microseconds, as much as a small batch's forward pass).
        self.split_rows(x, threads, |part| self.forward(part))
    }

    /// Whether [`FastModel::shared_part`] gives a part (for a non-empty batch): the MLP with
    /// trunk layers and the JacMLP.
    pub fn shares_state(&self) -> bool {
        self.net.as_dyn().shares_state()
    }

    /// What a network computes only once for a batch whose samples all share their current
    /// state (cable and gripper poses), as CEM's candidates do: computed from row 0. `None`
    /// for the networks that have nothing to share (their forward pass mixes the state with
    /// the move from the first layer on).
    pub fn shared_part(&self, x: &Inputs) -> Option<SharedPart> {
        if x.batch == 0 {
            return None;
        }
        self.net
            .as_dyn()
            .shared_part(&self.params, x)
            .map(SharedPart)
    }

    /// [`FastModel::forward_parallel`] for a batch that shares the current state `shared` was
    /// computed from: the same function, summed in another order (equal to rounding).
    pub fn forward_shared(&self, x: &Inputs, shared: &SharedPart, threads: usize) -> Vec<f32> {
        self.net
            .as_dyn()
            .forward_shared(&self.params, x, &shared.0, threads)
            .unwrap_or_else(|| self.forward_parallel(x, threads))
    }

    /// Whether a population that shares its state is best computed in two halves, from
    /// features to next states, the second on the helper thread ([`crate::par::par2`]).
    pub(crate) fn halves_population(&self) -> bool {
        self.net.as_dyn().halves_population()
    }

    /// Whether its shared-state calls use the helper thread only (keep it awake between
    /// them).
    pub(crate) fn uses_helper_only(&self) -> bool {
        self.net.as_dyn().uses_helper_only()
    }

    /// Samples per thread for `batch` samples on `threads` threads: a whole number of the
    /// network's micro-batches for training or inference (the last part takes the rest).
    fn part_size(&self, batch: usize, threads: usize, training: bool) -> usize {
        let per = batch.div_ceil(threads);
        match self.net.as_dyn().micro_batch(training) {
            Some(mb) if mb > 1 => per.div_ceil(mb) * mb,
            _ => per,
        }
    }

    /// `f` over the batch split into `threads` row blocks (rayon), outputs concatenated.
    fn split_rows(
        &self,
        x: &Inputs,
        threads: usize,
        f: impl Fn(&Inputs) -> Vec<f32> + Sync + Send,
    ) -> Vec<f32> {
        let threads = threads.clamp(1, x.batch.max(1));
        if threads == 1 {
            return f(x);
        }
        // Parts of whole inference micro-batches: each sample is computed in the same
        // micro-batch (the same product shapes, so the same numbers) on any number of threads.
        let per = self.part_size(x.batch, threads, false);
        let parts: Vec<Inputs> = (0..x.batch.div_ceil(per))
            .map(|t| x.slice(t * per, ((t + 1) * per).min(x.batch)))
            .collect();
        use rayon::prelude::*;
        // The workers compute in the caller's precision, on its path.
        let settings = bf16::settings();
        let outs: Vec<Vec<f32>> = parts
            .par_iter()
            .map(|part| bf16::with_settings(settings, || f(part)))
            .collect();
        outs.concat()
    }

    /// L1 loss and gradient of a batch, the batch split over `threads` threads: each part's
    /// gradient lands in `grads[t]`; their sum is the whole batch's (the optimiser adds them).
    /// Returns the loss and the number of parts used.
    pub fn loss_and_grad(
        &self,
        x: &Inputs,
        threads: usize,
        grads: &mut Vec<FlatParams>,
    ) -> (f32, usize) {
        let threads = threads.clamp(1, x.batch.max(1));
        // The buffers arrive zeroed: new, or zeroed by the optimiser that consumed them.
        while grads.len() < threads {
            grads.push(self.params.zeros_like());
        }
        if threads == 1 {
            return (
                self.net
                    .as_dyn()
                    .loss_and_grad(&self.params, &mut grads[0], x, x.batch),
                1,
            );
        }
        let per = self.part_size(x.batch, threads, true);
        let parts: Vec<Inputs> = (0..threads)
            .map(|t| x.slice((t * per).min(x.batch), ((t + 1) * per).min(x.batch)))
            .collect();
        use rayon::prelude::*;
        let settings = bf16::settings();
        let losses: Vec<f32> = parts
            .par_iter()
            .zip(grads.par_iter_mut())
            .map(|(part, g)| {
                if part.batch == 0 {
                    0.0
                } else {
                    bf16::with_settings(settings, || {
                        self.net
                            .as_dyn()
                            .loss_and_grad(&self.params, g, part, x.batch)
                    })
                }
            })
            .collect();
        (losses.iter().sum(), threads)
    }
}
