//! The building blocks the four networks share: a parameter store with seeded initialisation,
//! dense layers, layer norm, multi-head attention, an LSTM, and a vectorised tanh.
//!
//! Everything here is differentiable: candle 0.11's fused layer norm and `softmax_last_dim`
//! have no backward pass, so layer norm is written from mean and variance, and softmax is
//! `candle_nn::ops::softmax` (which has one). `tests/model_gradients.rs` checks that every
//! parameter of every network receives a gradient.

use std::collections::BTreeMap;

use candle_core::{
    CpuStorage, CustomOp1, D, DType, Device, Layout, Module, Result, Shape, Tensor, Var,
};

use crate::rng::Rng;

/// Named trainable parameters, created with seeded Glorot-uniform (kernels), zeros (biases),
/// ones (norm scales) or orthogonal (recurrent kernels) initialisation. The names are the
/// safetensors keys of a checkpoint: a file format, so keep them stable.
///
/// Layers take a [`Scope`] (`store.pp("mlp").pp("trunk")`, as candle's `VarBuilder::pp`) and
/// add their own leaf names to it; each layer keeps its scope's path, from which the fast
/// path finds its parameters ([`Dense::kernel_name`] and the like), so that every name is
/// written once.
#[derive(Debug, Clone)]
pub struct ParamStore {
    pub vars: BTreeMap<String, Var>,
    seed: u64,
    device: Device,
}

/// How a parameter starts.
#[derive(Debug, Clone, Copy)]
pub enum Init {
    Glorot,
    /// Glorot uniform scaled by a factor (output layers: see [`Dense::output`]).
    GlorotScaled(f64),
    Zeros,
    Ones,
    Orthogonal,
    Constant(f32),
}

fn name_hash(name: &str) -> u64 {
    // FNV-1a: stable across runs and platforms.
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

impl ParamStore {
    pub fn new(seed: u64, device: &Device) -> ParamStore {
        ParamStore {
            vars: BTreeMap::new(),
            seed,
            device: device.clone(),
        }
    }

    pub(crate) fn device(&self) -> &Device {
        &self.device
    }

    /// A new parameter `name` of `shape` (2-D shapes are `[fan_in, fan_out]`).
    pub fn get(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let mut rng = Rng::stream(self.seed, name_hash(name));
        let data: Vec<f32> = match init {
            Init::Zeros => vec![0.0; n],
            Init::Ones => vec![1.0; n],
            Init::Constant(c) => vec![c; n],
            Init::Glorot | Init::GlorotScaled(_) => {
                let (fan_in, fan_out) = if shape.len() >= 2 {
                    (shape[0], shape[shape.len() - 1])
                } else {
                    (n, n)
                };
                let k = if let Init::GlorotScaled(k) = init {
                    k
                } else {
                    1.0
                };
                let limit = k * (6.0 / (fan_in + fan_out) as f64).sqrt();
                (0..n).map(|_| rng.range(-limit, limit) as f32).collect()
            }
            Init::Orthogonal => orthogonal(shape[0], n / shape[0], &mut rng),
        };
        let var = Var::from_tensor(&Tensor::from_vec(data, shape, &self.device)?)?;
        let t = var.as_tensor().clone();
        self.vars.insert(name.to_string(), var);
        Ok(t)
    }

    /// A new parameter with given values.
    pub(crate) fn get_data(
        &mut self,
        name: &str,
        shape: &[usize],
        data: Vec<f32>,
    ) -> Result<Tensor> {
        let var = Var::from_tensor(&Tensor::from_vec(data, shape, &self.device)?)?;
        let t = var.as_tensor().clone();
        self.vars.insert(name.to_string(), var);
        Ok(t)
    }

    /// The scope `name` (parameters named `name.…`).
    pub(crate) fn pp(&mut self, name: impl std::fmt::Display) -> Scope<'_> {
        Scope {
            path: name.to_string(),
            store: self,
        }
    }

    pub fn all_vars(&self) -> Vec<Var> {
        self.vars.values().cloned().collect()
    }

    /// Number of trainable numbers.
    pub fn parameter_count(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// The parameters as named tensors (for safetensors).
    pub fn tensors(&self) -> BTreeMap<String, Tensor> {
        self.vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect()
    }

    /// Overwrites every parameter from `tensors`, which must have exactly the same names and
    /// shapes.
    pub fn load(
        &self,
        tensors: &std::collections::HashMap<String, Tensor>,
    ) -> std::result::Result<(), String> {
        for (name, var) in &self.vars {
            let t = tensors
                .get(name)
                .ok_or_else(|| format!("parameter {name} is missing"))?;
            if t.dims() != var.dims() {
                return Err(format!(
                    "parameter {name} has shape {:?}, the model needs {:?}",
                    t.dims(),
                    var.dims()
                ));
            }
            let t = t.to_dtype(DType::F32).map_err(|e| e.to_string())?;
            var.set(&t).map_err(|e| e.to_string())?;
        }
        if let Some(extra) = tensors.keys().find(|k| !self.vars.contains_key(*k)) {
            return Err(format!("parameter {extra} does not belong to this model"));
        }
        Ok(())
    }
}

/// A prefix of parameter names in a [`ParamStore`]: `pp` goes one level down, `get` creates
/// the parameter `path.leaf`.
#[derive(Debug)]
pub struct Scope<'a> {
    store: &'a mut ParamStore,
    path: String,
}

impl Scope<'_> {
    /// The scope `self.path.name`.
    pub(crate) fn pp(&mut self, name: impl std::fmt::Display) -> Scope<'_> {
        Scope {
            path: format!("{}.{name}", self.path),
            store: self.store,
        }
    }

    /// This scope's prefix (`"mlp.trunk"`).
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The full name of the leaf `leaf` here.
    pub fn name(&self, leaf: &str) -> String {
        format!("{}.{leaf}", self.path)
    }

    pub(crate) fn device(&self) -> &Device {
        self.store.device()
    }

    /// A new parameter `path.leaf` (see [`ParamStore::get`]).
    pub fn get(&mut self, leaf: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        let name = self.name(leaf);
        self.store.get(&name, shape, init)
    }

    /// A new parameter `path.leaf` with given values.
    pub(crate) fn get_data(
        &mut self,
        leaf: &str,
        shape: &[usize],
        data: Vec<f32>,
    ) -> Result<Tensor> {
        let name = self.name(leaf);
        self.store.get_data(&name, shape, data)
    }
}

/// `rows x cols` with orthonormal rows or columns (QR of a Gaussian matrix).
fn orthogonal(rows: usize, cols: usize, rng: &mut Rng) -> Vec<f32> {
    let (m, n) = (rows.max(cols), rows.min(cols));
    let a = nalgebra::DMatrix::from_fn(m, n, |_, _| rng.normal());
    let q = a.qr().q(); // m x n, orthonormal columns
    let mut out = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            out[r * cols + c] = if rows >= cols { q[(r, c)] } else { q[(c, r)] } as f32;
        }
    }
    out
}

/// Scale of the output layers' initial weights relative to Glorot.
pub(crate) const OUTPUT_INIT_SCALE: f64 = 0.01;

/// `y = x W + b` over the last axis.
#[derive(Debug, Clone)]
pub struct Dense {
    pub kernel: Tensor,
    pub bias: Tensor,
    /// The scope's path: the parameters are `name.kernel` and `name.bias`.
    pub name: String,
}

impl Dense {
    const KERNEL: &str = "kernel";
    const BIAS: &str = "bias";

    pub fn new(s: Scope, fan_in: usize, fan_out: usize) -> Result<Dense> {
        Dense::with_init(s, fan_in, fan_out, Init::Glorot)
    }

    fn with_init(mut s: Scope, fan_in: usize, fan_out: usize, init: Init) -> Result<Dense> {
        Ok(Dense {
            kernel: s.get(Dense::KERNEL, &[fan_in, fan_out], init)?,
            bias: s.get(Dense::BIAS, &[fan_out], Init::Zeros)?,
            name: s.path,
        })
    }

    pub(crate) fn kernel_name(&self) -> String {
        format!("{}.{}", self.name, Dense::KERNEL)
    }

    pub(crate) fn bias_name(&self) -> String {
        format!("{}.{}", self.name, Dense::BIAS)
    }

    /// An output layer: Glorot at 1/100 scale, so that a fresh network predicts almost no
    /// motion. (With Keras' plain Glorot a fresh network predicts displacements of about a
    /// metre, two orders of magnitude above the data, and spends its first hundreds of steps
    /// shrinking them; measured in `tests/model_training.rs`.)
    pub fn output(s: Scope, fan_in: usize, fan_out: usize) -> Result<Dense> {
        Dense::with_init(s, fan_in, fan_out, Init::GlorotScaled(OUTPUT_INIT_SCALE))
    }

    pub fn fan_in(&self) -> usize {
        self.kernel.dims()[0]
    }

    pub fn fan_out(&self) -> usize {
        self.kernel.dims()[1]
    }
}

impl Module for Dense {
    /// `[..., fan_in] -> [..., fan_out]`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let last = dims[dims.len() - 1];
        let rows = x.elem_count() / last;
        let y = x
            .reshape((rows, last))?
            .matmul(&self.kernel)?
            .broadcast_add(&self.bias)?;
        let mut out = dims;
        *out.last_mut().unwrap_or(&mut 0) = self.fan_out();
        y.reshape(out)
    }
}

/// Dense layers applied in turn, each followed by `act` (the last one too unless
/// `linear_last`).
#[derive(Debug, Clone)]
pub struct Stack {
    pub layers: Vec<Dense>,
    pub act: Activation,
    pub linear_last: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Tanh,
    Relu,
    None,
}

impl Activation {
    pub fn apply(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Tanh => tanh(x),
            Activation::Relu => x.relu(),
            Activation::None => Ok(x.clone()),
        }
    }
}

impl Stack {
    /// Layers `name.0`, `name.1`, … of the widths `sizes` (in, hidden…, out).
    pub fn new(s: Scope, sizes: &[usize], act: Activation, linear_last: bool) -> Result<Stack> {
        Stack::build(s, sizes, act, linear_last, false)
    }

    /// A stack whose last layer is an output layer ([`Dense::output`]).
    pub(crate) fn with_output(
        s: Scope,
        sizes: &[usize],
        act: Activation,
        linear_last: bool,
    ) -> Result<Stack> {
        Stack::build(s, sizes, act, linear_last, true)
    }

    fn build(
        mut s: Scope,
        sizes: &[usize],
        act: Activation,
        linear_last: bool,
        output_last: bool,
    ) -> Result<Stack> {
        let n = sizes.len() - 1;
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                if output_last && i + 1 == n {
                    Dense::output(s.pp(i), w[0], w[1])
                } else {
                    Dense::new(s.pp(i), w[0], w[1])
                }
            })
            .collect::<Result<_>>()?;
        Ok(Stack {
            layers,
            act,
            linear_last,
        })
    }
}

impl Module for Stack {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let n = self.layers.len();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if !(self.linear_last && i + 1 == n) {
                h = self.act.apply(&h)?;
            }
        }
        Ok(h)
    }
}

/// Layer normalisation over the last axis (eps 1e-3, as Keras), written from mean and
/// variance so that it has a backward pass.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    pub gamma: Tensor,
    pub beta: Tensor,
    /// The scope's path: the parameters are `name.gamma` and `name.beta`.
    pub name: String,
}

pub(crate) const LAYER_NORM_EPS: f64 = 1e-3;

impl LayerNorm {
    const GAMMA: &str = "gamma";
    const BETA: &str = "beta";

    pub fn new(mut s: Scope, dim: usize) -> Result<LayerNorm> {
        Ok(LayerNorm {
            gamma: s.get(LayerNorm::GAMMA, &[dim], Init::Ones)?,
            beta: s.get(LayerNorm::BETA, &[dim], Init::Zeros)?,
            name: s.path,
        })
    }

    pub(crate) fn gamma_name(&self) -> String {
        format!("{}.{}", self.name, LayerNorm::GAMMA)
    }

    pub(crate) fn beta_name(&self) -> String {
        format!("{}.{}", self.name, LayerNorm::BETA)
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let xn = xc.broadcast_div(&(var + LAYER_NORM_EPS)?.sqrt()?)?;
        xn.broadcast_mul(&self.gamma)?.broadcast_add(&self.beta)
    }
}

/// Multi-head attention with separate query, key, value and output projections (candle 0.11
/// has no such module). `heads` heads of width `key_dim` each. The key projection has no
/// bias: a bias on the keys adds the same amount to all scores of a query, which the softmax
/// ignores, so it could never learn anything.
#[derive(Debug, Clone)]
pub struct Attention {
    pub q: Dense,
    pub k: Tensor,
    /// The name of `k`.
    pub k_name: String,
    pub v: Dense,
    pub o: Dense,
    pub heads: usize,
    pub key_dim: usize,
}

impl Attention {
    pub fn new(mut s: Scope, model_dim: usize, heads: usize, key_dim: usize) -> Result<Attention> {
        let inner = heads * key_dim;
        let mut key = s.pp("key");
        let k = key.get(Dense::KERNEL, &[model_dim, inner], Init::Glorot)?;
        let k_name = key.name(Dense::KERNEL);
        Ok(Attention {
            q: Dense::new(s.pp("query"), model_dim, inner)?,
            k,
            k_name,
            v: Dense::new(s.pp("value"), model_dim, inner)?,
            o: Dense::new(s.pp("output"), inner, model_dim)?,
            heads,
            key_dim,
        })
    }

    /// `query [B, Nq, d]`, `context [B, Nk, d]` -> `[B, Nq, d]`.
    pub fn forward(&self, query: &Tensor, context: &Tensor) -> Result<Tensor> {
        let (b, nq, _) = query.dims3()?;
        let nk = context.dim(1)?;
        let (h, dk) = (self.heads, self.key_dim);
        let split = |x: Tensor, n: usize| x.reshape((b, n, h, dk))?.transpose(1, 2)?.contiguous();
        let q = split(self.q.forward(query)?, nq)?;
        let k = split(
            context
                .reshape((b * nk, context.dim(2)?))?
                .matmul(&self.k)?,
            nk,
        )?;
        let v = split(self.v.forward(context)?, nk)?;
        let scores = (q.matmul(&k.transpose(2, 3)?.contiguous()?)? / (dk as f64).sqrt())?;
        let weights = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let out = weights
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, nq, h * dk))?;
        self.o.forward(&out)
    }
}

/// One LSTM direction (Keras gate order i, f, c, o; one bias with unit forget bias).
#[derive(Debug, Clone)]
pub struct Lstm {
    pub kernel: Tensor,
    pub recurrent: Tensor,
    pub bias: Tensor,
    pub units: usize,
    /// The scope's path: the parameters are `name.kernel`, `name.recurrent_kernel` and
    /// `name.bias`.
    pub name: String,
}

impl Lstm {
    const RECURRENT: &str = "recurrent_kernel";

    pub fn new(mut s: Scope, input: usize, units: usize) -> Result<Lstm> {
        let kernel = s.get(Dense::KERNEL, &[input, 4 * units], Init::Glorot)?;
        let recurrent = s.get(Lstm::RECURRENT, &[units, 4 * units], Init::Orthogonal)?;
        let mut b = vec![0.0f32; 4 * units];
        b[units..2 * units].iter_mut().for_each(|v| *v = 1.0);
        let bias = s.get_data(Dense::BIAS, &[4 * units], b)?;
        Ok(Lstm {
            kernel,
            recurrent,
            bias,
            units,
            name: s.path,
        })
    }

    pub(crate) fn kernel_name(&self) -> String {
        format!("{}.{}", self.name, Dense::KERNEL)
    }

    pub(crate) fn recurrent_name(&self) -> String {
        format!("{}.{}", self.name, Lstm::RECURRENT)
    }

    pub(crate) fn bias_name(&self) -> String {
        format!("{}.{}", self.name, Dense::BIAS)
    }

    /// `x [B, T, in]` -> hidden states `[B, T, units]`, running over time forwards or
    /// backwards (outputs stay aligned with their inputs).
    pub fn forward(&self, x: &Tensor, reverse: bool) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        let u = self.units;
        // All input projections at once.
        let xw = Dense {
            kernel: self.kernel.clone(),
            bias: self.bias.clone(),
            name: self.name.clone(),
        }
        .forward(x)?;
        let mut h = Tensor::zeros((b, u), DType::F32, x.device())?;
        let mut c = Tensor::zeros((b, u), DType::F32, x.device())?;
        let mut outs: Vec<Tensor> = Vec::with_capacity(t);
        for step in 0..t {
            let ti = if reverse { t - 1 - step } else { step };
            let z = (xw.narrow(1, ti, 1)?.squeeze(1)? + h.matmul(&self.recurrent)?)?;
            let i = candle_nn::ops::sigmoid(&z.narrow(1, 0, u)?)?;
            let f = candle_nn::ops::sigmoid(&z.narrow(1, u, u)?)?;
            let g = tanh(&z.narrow(1, 2 * u, u)?)?;
            let o = candle_nn::ops::sigmoid(&z.narrow(1, 3 * u, u)?)?;
            c = ((f * &c)? + (i * g)?)?;
            h = (o * tanh(&c)?)?;
            outs.push(h.clone());
        }
        if reverse {
            outs.reverse();
        }
        Tensor::stack(&outs, 1)
    }
}

/// `tanh` for `f32` by a rational approximation (Eigen's `generic_fast_tanh_float`), about
/// 20x faster than libm's scalar `tanhf`, within 1e-6 of it, with a backward pass.
pub(crate) fn tanh(x: &Tensor) -> Result<Tensor> {
    if x.dtype() != DType::F32 {
        return x.tanh();
    }
    x.contiguous()?.apply_op1(FastTanh)
}

struct FastTanh;

/// The approximation on a slice, in place.
pub(crate) fn tanh_slice(v: &mut [f32]) {
    for x in v.iter_mut() {
        *x = tanh_f32(*x);
    }
}

#[inline(always)]
pub(crate) fn tanh_f32(x: f32) -> f32 {
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347e-4;
    const B6: f32 = 1.198_258_4e-6;
    const CLAMP: f32 = 7.905_311;
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = x * (A1 + x2 * (A3 + x2 * (A5 + x2 * (A7 + x2 * (A9 + x2 * (A11 + x2 * A13))))));
    let q = B0 + x2 * (B2 + x2 * (B4 + x2 * B6));
    p / q
}

impl CustomOp1 for FastTanh {
    fn name(&self) -> &'static str {
        "fast-tanh"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = storage else {
            return Err(candle_core::Error::Msg("fast-tanh needs f32".into()));
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            return Err(candle_core::Error::Msg(
                "fast-tanh needs a contiguous tensor".into(),
            ));
        };
        let mut out = data[start..end].to_vec();
        tanh_slice(&mut out);
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        // d tanh = 1 - tanh^2
        let d = (res.sqr()?.neg()? + 1.0)?;
        Ok(Some(grad_res.mul(&d)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_matches_libm() {
        let mut worst = 0.0f32;
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            worst = worst.max((tanh_f32(x) - x.tanh()).abs());
        }
        for x in [-50.0f32, -9.0, 9.0, 50.0, f32::MAX] {
            worst = worst.max((tanh_f32(x) - x.tanh()).abs());
        }
        assert!(worst < 1e-6, "largest difference {worst}");
    }

    #[test]
    fn fast_tanh_gradient() -> Result<()> {
        let x = Var::new(&[-2.0f32, -0.5, 0.0, 0.3, 4.0], &Device::Cpu)?;
        let y = tanh(x.as_tensor())?.sum_all()?;
        let g = y
            .backward()?
            .get(&x)
            .cloned()
            .ok_or(candle_core::Error::Msg("no grad".into()))?;
        for (gi, xi) in g
            .to_vec1::<f32>()?
            .iter()
            .zip([-2.0f32, -0.5, 0.0, 0.3, 4.0])
        {
            let want = 1.0 - xi.tanh() * xi.tanh();
            assert!((gi - want).abs() < 1e-6);
        }
        Ok(())
    }
}
