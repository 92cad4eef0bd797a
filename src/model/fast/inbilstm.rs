//! IN-biLSTM on the fast path (see `model/inbilstm.rs` for the network), with an LSTM whose
//! backward pass is back-propagation through time.

use std::collections::HashMap;

use super::bf16::{Precision, with_precision};
use super::ops::{Elementwise, Start, matmul, matmul_repeated};
use super::spare::{scratch, spare};
use super::transformer::exp_f32;
use super::{
    DenseRef, FastArchitecture, FastNetwork, FlatParams, Inputs, StackCache, StackRef, param,
};
use crate::model::ModelError;
use crate::model::layers::{Lstm, tanh_f32};
use crate::model::{InBiLstm, InBiLstmSpec};
use crate::par::par2;

const T: usize = 64;

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp_f32(-x))
}

/// One sample's LSTM cell update at one time step: gate pre-activations `z` (i, f, g, o)
/// in, gates after their activations, cell state, its tanh and the output out.
struct Cell<'a> {
    z: &'a [f32],
    gates: &'a mut [f32],
    c: &'a mut [f32],
    tc: &'a mut [f32],
    h: &'a mut [f32],
    c_prev: &'a mut [f32],
    h_prev: &'a mut [f32],
}

impl Elementwise for Cell<'_> {
    #[inline(always)]
    fn scalar(self) {
        let u = self.c.len();
        // Every slice cut to `u` up front, so the loop carries no bounds checks and vectorises.
        let (zi, rest) = self.z.split_at(u);
        let (zf, rest) = rest.split_at(u);
        let (zg, zo) = rest.split_at(u);
        let zo = &zo[..u];
        let (gi, rest) = self.gates.split_at_mut(u);
        let (gf, rest) = rest.split_at_mut(u);
        let (gg, go) = rest.split_at_mut(u);
        let go = &mut go[..u];
        let (tcs, hs, c_prev, h_prev) = (
            &mut self.tc[..u],
            &mut self.h[..u],
            &mut self.c_prev[..u],
            &mut self.h_prev[..u],
        );
        let cs = &mut self.c[..u];
        cell_loop(
            [zi, zf, zg, zo],
            [gi, gf, gg, go],
            [cs, tcs, hs, c_prev, h_prev],
        );
    }
}

/// One unit's gates (i, f, g, o after their activations), cell state and its tanh from its
/// gate pre-activations and previous cell state.
#[inline(always)]
fn gate_math(zi: f32, zf: f32, zg: f32, zo: f32, c_prev: f32) -> [f32; 6] {
    let i = sigmoid(zi);
    let f = sigmoid(zf);
    let g = tanh_f32(zg);
    let o = sigmoid(zo);
    let c = f * c_prev + i * g;
    [i, f, g, o, c, tanh_f32(c)]
}

/// The cell update over equal-length slices. The slices are arguments (not fields of a
/// struct) so the compiler knows they do not overlap and vectorises without run-time checks.
#[inline(always)]
fn cell_loop(
    [zi, zf, zg, zo]: [&[f32]; 4],
    [gi, gf, gg, go]: [&mut [f32]; 4],
    [cs, tcs, hs, c_prev, h_prev]: [&mut [f32]; 5],
) {
    let u = cs.len();
    let (zi, zf, zg, zo) = (&zi[..u], &zf[..u], &zg[..u], &zo[..u]);
    let (gi, gf, gg, go) = (&mut gi[..u], &mut gf[..u], &mut gg[..u], &mut go[..u]);
    let (tcs, hs, c_prev, h_prev) = (
        &mut tcs[..u],
        &mut hs[..u],
        &mut c_prev[..u],
        &mut h_prev[..u],
    );
    {
        for j in 0..u {
            let [i, f, g, o, c, tc] = gate_math(zi[j], zf[j], zg[j], zo[j], c_prev[j]);
            gi[j] = i;
            gf[j] = f;
            gg[j] = g;
            go[j] = o;
            cs[j] = c;
            tcs[j] = tc;
            hs[j] = o * tc;
            c_prev[j] = c;
            h_prev[j] = o * tc;
        }
    }
}

/// One inference step's cell update for all `b` rows of a micro-batch in one call: only what
/// the next step and the output read (the cell state and the output), not the gates and the
/// state's tanh that training keeps for the backward pass. The same operations in the same
/// order as [`cell_loop`], so the same numbers.
struct CellsInfer<'a> {
    /// Gate pre-activations `[b, 4u]`.
    z: &'a [f32],
    /// The layer's outputs `[b, T, u]`; this step writes step `t`'s rows.
    h: &'a mut [f32],
    t: usize,
    u: usize,
    /// The running cell states and outputs, `[b, u]`.
    c_prev: &'a mut [f32],
    h_prev: &'a mut [f32],
}

impl Elementwise for CellsInfer<'_> {
    #[inline(always)]
    fn scalar(self) {
        let u = self.u;
        for s in 0..self.c_prev.len() / u {
            let z = &self.z[s * 4 * u..(s + 1) * 4 * u];
            let (zi, rest) = z.split_at(u);
            let (zf, rest) = rest.split_at(u);
            let (zg, zo) = rest.split_at(u);
            let hb = (s * T + self.t) * u;
            infer_loop(
                [zi, zf, zg, &zo[..u]],
                [
                    &mut self.c_prev[s * u..(s + 1) * u],
                    &mut self.h_prev[s * u..(s + 1) * u],
                    &mut self.h[hb..hb + u],
                ],
            );
        }
    }
}

/// [`cell_loop`] without the values only the backward pass reads.
#[inline(always)]
fn infer_loop([zi, zf, zg, zo]: [&[f32]; 4], [c_prev, h_prev, hs]: [&mut [f32]; 3]) {
    let u = c_prev.len();
    let (zi, zf, zg, zo) = (&zi[..u], &zf[..u], &zg[..u], &zo[..u]);
    let (h_prev, hs) = (&mut h_prev[..u], &mut hs[..u]);
    for j in 0..u {
        let [_, _, _, o, c, tc] = gate_math(zi[j], zf[j], zg[j], zo[j], c_prev[j]);
        c_prev[j] = c;
        hs[j] = o * tc;
        h_prev[j] = o * tc;
    }
}

/// One sample's step of back-propagation through time: from the gradient reaching its
/// output (`dh_out` from above, `dh_next` from the next step) and its cell state
/// (`dc_next`), the gradients of its gate pre-activations `dz` (i, f, g, o); `dc_next` becomes
/// the previous step's. `c_prev` is zero before the first step.
struct CellGrad<'a> {
    gates: &'a [f32],
    tc: &'a [f32],
    c_prev: &'a [f32],
    dh_out: &'a [f32],
    dh_next: &'a [f32],
    dc_next: &'a mut [f32],
    dz: &'a mut [f32],
}

impl Elementwise for CellGrad<'_> {
    #[inline(always)]
    fn scalar(self) {
        let u = self.dc_next.len();
        let (gi, rest) = self.gates.split_at(u);
        let (gf, rest) = rest.split_at(u);
        let (gg, go) = rest.split_at(u);
        let (dzi, rest) = self.dz.split_at_mut(u);
        let (dzf, rest) = rest.split_at_mut(u);
        let (dzg, dzo) = rest.split_at_mut(u);
        cell_grad_loop(
            [gi, gf, gg, &go[..u]],
            [self.tc, self.c_prev, self.dh_out, self.dh_next],
            [dzi, dzf, dzg, &mut dzo[..u]],
            self.dc_next,
        );
    }
}

/// [`CellGrad`]'s update over equal-length slices (arguments, so that the compiler knows
/// they do not overlap and vectorises).
#[inline(always)]
fn cell_grad_loop(
    [gi, gf, gg, go]: [&[f32]; 4],
    [tcs, c_prev, dh_out, dh_next]: [&[f32]; 4],
    [dzi, dzf, dzg, dzo]: [&mut [f32]; 4],
    dc_next: &mut [f32],
) {
    let u = dc_next.len();
    let (gi, gf, gg, go) = (&gi[..u], &gf[..u], &gg[..u], &go[..u]);
    let (tcs, c_prev, dh_out, dh_next) = (&tcs[..u], &c_prev[..u], &dh_out[..u], &dh_next[..u]);
    let (dzi, dzf, dzg, dzo) = (&mut dzi[..u], &mut dzf[..u], &mut dzg[..u], &mut dzo[..u]);
    for j in 0..u {
        let (i, f, g, o) = (gi[j], gf[j], gg[j], go[j]);
        let tc = tcs[j];
        let dh = dh_out[j] + dh_next[j];
        let d_o = dh * tc;
        let dc = dh * o * (1.0 - tc * tc) + dc_next[j];
        let di = dc * g;
        let dg = dc * i;
        let df = dc * c_prev[j];
        dc_next[j] = dc * f;
        dzi[j] = di * i * (1.0 - i);
        dzf[j] = df * f * (1.0 - f);
        dzg[j] = dg * (1.0 - g * g);
        dzo[j] = d_o * o * (1.0 - o);
    }
}

/// `t (cols x rows) = m^T` for a row-major `m (rows x cols)`, eight rows at a time (each
/// output row gets eight contiguous values; the reads stream along eight rows).
fn transpose(m: &[f32], rows: usize, cols: usize, t: &mut [f32]) {
    assert!(m.len() >= rows * cols && t.len() >= rows * cols);
    let mut r0 = 0;
    while r0 + 8 <= rows {
        let src: [&[f32]; 8] = std::array::from_fn(|q| &m[(r0 + q) * cols..(r0 + q + 1) * cols]);
        for (j, dst) in t.chunks_exact_mut(rows).take(cols).enumerate() {
            let dst = &mut dst[r0..r0 + 8];
            for q in 0..8 {
                dst[q] = src[q][j];
            }
        }
        r0 += 8;
    }
    for r in r0..rows {
        for j in 0..cols {
            t[j * rows + r] = m[r * cols + j];
        }
    }
}

#[derive(Debug, Clone)]
struct LstmRef {
    kernel: usize,
    recurrent: usize,
    bias: usize,
    input: usize,
    units: usize,
}

#[derive(Debug, Clone, Default)]
struct LstmCache {
    /// Gates after their activations, `[B, T, 4u]` (i, f, g, o), in time order.
    gates: Vec<f32>,
    /// Cell states and their tanh, `[B, T, u]`.
    c: Vec<f32>,
    tc: Vec<f32>,
    /// Outputs `[B, T, u]`.
    h: Vec<f32>,
}

/// Its buffers go back to this thread's spares when a pass is done with them.
impl Drop for LstmCache {
    fn drop(&mut self) {
        for v in [&mut self.gates, &mut self.c, &mut self.tc, &mut self.h] {
            spare(std::mem::take(v));
        }
    }
}

impl LstmRef {
    fn of(idx: &HashMap<String, usize>, p: &FlatParams, l: &Lstm) -> Result<LstmRef, ModelError> {
        let kernel = param(idx, &l.kernel_name())?;
        Ok(LstmRef {
            kernel,
            recurrent: param(idx, &l.recurrent_name())?,
            bias: param(idx, &l.bias_name())?,
            input: p.shapes[kernel][0],
            units: p.shapes[kernel][1] / 4,
        })
    }

    /// `x [B, T, input]` -> cache with outputs `[B, T, u]`. Without `keep` (inference) only
    /// the outputs are kept: a step's cell ([`CellsInfer`], all rows in one call) writes no
    /// gates and no cell states beyond the running ones (the same numbers, a fraction of the
    /// memory traffic).
    fn forward(&self, p: &FlatParams, x: &[f32], b: usize, reverse: bool, keep: bool) -> LstmCache {
        let u = self.units;
        let g4 = 4 * u;
        // Written whole: zx by the product, the cache's rows by the steps.
        let mut zx = scratch(b * T * g4);
        let dense = DenseRef {
            w: self.kernel,
            b: self.bias,
            fan_in: self.input,
            fan_out: g4,
        };
        dense.forward(p, x, self.input, b * T, &mut zx, g4);
        // Without `keep` nothing but the outputs (no spare taken for an empty buffer).
        let kept = |n: usize| if keep { scratch(n) } else { Vec::new() };
        let mut cache = LstmCache {
            gates: kept(b * T * g4),
            c: kept(b * T * u),
            tc: kept(b * T * u),
            h: scratch(b * T * u),
        };
        let mut h_prev = vec![0.0; b * u];
        let mut c_prev = vec![0.0; b * u];
        let mut z = vec![0.0; b * g4];
        // The recurrence. In inference its products run in this thread's precision, on the
        // tiles where they take them (W_hh in their pair layout). Training keeps them in f32:
        // trained with the bf16 recurrence on the tiles, the IN-biLSTM stopped earlier and
        // ended 0.9 points worse over two seeds (experiments/measured/bf16-equivalence.md).
        let mut steps = || {
            let w_pairs = super::amx::takes(b, g4, u).then(|| p.pairs(self.recurrent, false));
            for step in 0..T {
                let t = if reverse { T - 1 - step } else { step };
                // z = zx[:, t] + h_prev W_hh (in a buffer of its own: oneDNN's products are slower
                // into zx's rows in place, at their stride of T 4u; the tiles read zx's rows as
                // they load the sum, the other products copy them first)
                matmul_repeated(
                    b,
                    g4,
                    u,
                    &h_prev,
                    u,
                    &p.values[self.recurrent],
                    g4,
                    false,
                    p.packed(self.recurrent),
                    w_pairs.as_deref(),
                    Start::From(&zx[t * g4..], T * g4),
                    &mut z,
                    g4,
                );
                if !keep {
                    CellsInfer {
                        z: &z,
                        h: &mut cache.h,
                        t,
                        u,
                        c_prev: &mut c_prev,
                        h_prev: &mut h_prev,
                    }
                    .run();
                    continue;
                }
                for s in 0..b {
                    let kt = s * T + t;
                    let (base, cb, hb) = (kt * g4, kt * u, (s * T + t) * u);
                    let cell = Cell {
                        z: &z[s * g4..(s + 1) * g4],
                        gates: &mut cache.gates[base..base + g4],
                        c: &mut cache.c[cb..cb + u],
                        tc: &mut cache.tc[cb..cb + u],
                        h: &mut cache.h[hb..hb + u],
                        c_prev: &mut c_prev[s * u..(s + 1) * u],
                        h_prev: &mut h_prev[s * u..(s + 1) * u],
                    };
                    cell.run();
                }
            }
        };
        if keep {
            with_precision(Precision::F32, steps);
        } else {
            steps();
        }
        spare(zx);
        cache
    }

    /// Back-propagation through time from `dh [B, T, u]`; returns `dx [B, T, input]`.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &[f32],
        b: usize,
        reverse: bool,
        c: &LstmCache,
        dh_out: &[f32],
    ) -> Vec<f32> {
        let u = self.units;
        let g4 = 4 * u;
        // Every step writes its rows: the gate gradients, which the step's product reads in
        // place (row stride T 4u).
        let mut dzx = scratch(b * T * g4);
        let mut dh_next = vec![0.0; b * u];
        let mut dc_next = vec![0.0; b * u];
        let zeros = vec![0.0; u];
        // The steps' products `dz W_hh^T` in f32, as the forward pass's in training, against
        // an f32 copy of W_hh^T (the few-row kernel).
        let w = &p.values[self.recurrent];
        let mut wt = scratch(g4 * u);
        transpose(w, u, g4, &mut wt);
        let steps = || {
            for step in (0..T).rev() {
                let t = if reverse { T - 1 - step } else { step };
                let tp = if reverse { t + 1 } else { t.wrapping_sub(1) };
                let has_prev = step > 0;
                for s in 0..b {
                    let base = (s * T + t) * g4;
                    let cb = (s * T + t) * u;
                    CellGrad {
                        gates: &c.gates[base..base + g4],
                        tc: &c.tc[cb..cb + u],
                        c_prev: if has_prev {
                            &c.c[(s * T + tp) * u..(s * T + tp + 1) * u]
                        } else {
                            &zeros
                        },
                        dh_out: &dh_out[cb..cb + u],
                        dh_next: &dh_next[s * u..(s + 1) * u],
                        dc_next: &mut dc_next[s * u..(s + 1) * u],
                        dz: &mut dzx[base..base + g4],
                    }
                    .run();
                }
                // dh_next = dz W_hh^T (dW_hh after the loop, in one product)
                matmul(
                    b,
                    u,
                    g4,
                    &dzx[t * g4..],
                    T * g4,
                    false,
                    &wt,
                    u,
                    false,
                    &mut dh_next,
                    u,
                    false,
                );
            }
        };
        with_precision(Precision::F32, steps);
        spare(wt);
        // Each step's previous state (zero before the first), for dW_hh: the outputs shifted
        // by one step against the direction of the pass.
        let mut h_prev = scratch(b * T * u);
        for s in 0..b {
            let hs = &c.h[s * T * u..(s + 1) * T * u];
            let ps = &mut h_prev[s * T * u..(s + 1) * T * u];
            if reverse {
                ps[..(T - 1) * u].copy_from_slice(&hs[u..]);
                ps[(T - 1) * u..].fill(0.0);
            } else {
                ps[u..].copy_from_slice(&hs[..(T - 1) * u]);
                ps[..u].fill(0.0);
            }
        }
        // The gates' gradients are read by three products (dW_hh here, dW and dx in the
        // dense backward): converted to bf16 once where they run in bf16.
        let dx = super::bf16::sharing(&dzx, || self.weight_grads(p, g, x, b, &dzx, &h_prev));
        spare(dzx);
        spare(h_prev);
        dx
    }

    /// The gradients of `W_hh` (from the steps' previous states `h_prev`), of the input
    /// kernel and bias, and the input's, from the gates' gradients `dzx`.
    fn weight_grads(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &[f32],
        b: usize,
        dzx: &[f32],
        h_prev: &[f32],
    ) -> Vec<f32> {
        let (u, g4) = (self.units, 4 * self.units);
        // dW_hh += sum over the steps of h_prev^T dz: one product over all of them (the same
        // sum as one per step, in another order).
        matmul(
            u,
            g4,
            b * T,
            h_prev,
            u,
            true,
            dzx,
            g4,
            false,
            &mut g.values[self.recurrent],
            g4,
            true,
        );
        let dense = DenseRef {
            w: self.kernel,
            b: self.bias,
            fan_in: self.input,
            fan_out: g4,
        };
        // Written whole by the product.
        let mut dx = scratch(b * T * self.input);
        dense.backward(
            p,
            g,
            x,
            self.input,
            b * T,
            dzx,
            g4,
            Some((&mut dx, self.input)),
        );
        dx
    }
}

#[derive(Debug, Clone)]
pub struct FastInBiLstm {
    edge_encoder: StackRef,
    left_move: StackRef,
    right_move: StackRef,
    lstm: Vec<(LstmRef, LstmRef)>,
    point_encoder: StackRef,
    head: StackRef,
    rot_dim: usize,
    latent: usize,
}

#[derive(Debug, Clone)]
pub struct InBiLstmCache {
    left_in: Vec<f32>,
    right_in: Vec<f32>,
    neg_edges: Vec<f32>,
    left: StackCache,
    right: StackCache,
    e: StackCache,
    r: StackCache,
    /// Inputs of each LSTM layer, and each layer's two directions.
    lstm_in: Vec<Vec<f32>>,
    lstm: Vec<(LstmCache, LstmCache)>,
    pts: StackCache,
    head_in: Vec<f32>,
    head: StackCache,
}

impl FastInBiLstm {
    /// The twin of `m`, reading the parameters `p`.
    pub fn of(
        idx: &HashMap<String, usize>,
        p: &FlatParams,
        m: &InBiLstm,
        spec: &InBiLstmSpec,
    ) -> Result<FastInBiLstm, ModelError> {
        let lstm = m
            .lstm
            .iter()
            .map(|(f, b)| Ok((LstmRef::of(idx, p, f)?, LstmRef::of(idx, p, b)?)))
            .collect::<Result<_, ModelError>>()?;
        Ok(FastInBiLstm {
            edge_encoder: StackRef::of(idx, p, &m.edge_encoder)?,
            left_move: StackRef::of(idx, p, &m.left_move)?,
            right_move: StackRef::of(idx, p, &m.right_move)?,
            lstm,
            point_encoder: StackRef::of(idx, p, &m.point_encoder)?,
            head: StackRef::of(idx, p, &m.head)?,
            rot_dim: m.rot_dim,
            latent: spec.latent,
        })
    }
}

/// Nothing to share: its relation tokens mix the state with the move.
impl FastArchitecture for FastInBiLstm {
    /// Micro-batches keep the activations in cache; smaller ones make the 64 recurrent
    /// steps' products too thin. Training at batch 128, bf16: 1364 samples/s at 64, 1460-1630
    /// at 4, 1300-1420 at 16, 1120 at 1 (f32 983 -> 1045 at 4); with the recurrent weights'
    /// gradient in one product, 1600-1810 at 4 against 1670-1710 at 8; with the backward step
    /// vectorised, 2210-2280 at 4 against 2170-2200 at 8 (alternating). Inference at batch
    /// 512, bf16: 125 ms whole, 140-190 ms at 4, 93-110 ms at 16 and 32.
    fn micro_batch(&self, training: bool) -> Option<usize> {
        Some(if training { 4 } else { 16 })
    }
}

impl FastNetwork for FastInBiLstm {
    type Cache = InBiLstmCache;

    fn forward(&self, p: &FlatParams, x: &Inputs) -> (Vec<f32>, InBiLstmCache) {
        self.run(p, x, true)
    }

    fn infer(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        self.run(p, x, false).0
    }

    fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        c: &InBiLstmCache,
        dout: Vec<f32>,
    ) {
        self.back(p, g, x, c, dout)
    }
}

impl FastInBiLstm {
    /// The forward pass; without `keep` the LSTMs keep only their outputs (inference).
    fn run(&self, p: &FlatParams, x: &Inputs, keep: bool) -> (Vec<f32>, InBiLstmCache) {
        let b = x.batch;
        let rd = self.rot_dim;
        let l = self.latent;
        let rw = x.rot_width;
        let mut left_in = Vec::with_capacity(b * (2 * rd + 6));
        let mut right_in = Vec::with_capacity(b * 2 * rd);
        for s in 0..b {
            let r = &x.rot[s * rw..(s + 1) * rw];
            left_in.extend_from_slice(&r[0..rd]);
            left_in.extend_from_slice(&r[2 * rd..3 * rd]);
            left_in.extend_from_slice(&x.trans[s * 6..(s + 1) * 6]);
            right_in.extend_from_slice(&r[rd..2 * rd]);
            right_in.extend_from_slice(&r[3 * rd..4 * rd]);
        }
        let stack = |s: &StackRef, x: &[f32], ldx: usize, rows: usize| {
            if keep {
                s.forward(p, x, ldx, rows)
            } else {
                s.forward_last(p, x, ldx, rows)
            }
        };
        let left = stack(&self.left_move, &left_in, 2 * rd + 6, b);
        let right = stack(&self.right_move, &right_in, 2 * rd, b);
        let ne = T - 1;
        let neg_edges: Vec<f32> = x.edges.iter().map(|v| -v).collect();
        let (mut e, mut r) = (StackCache::default(), StackCache::default());
        par2(
            || e = stack(&self.edge_encoder, &x.edges, 3, b * ne),
            || r = stack(&self.edge_encoder, &neg_edges, 3, b * ne),
        );
        let (eo, ro, lo, rgo) = (e.last(), r.last(), left.last(), right.last());
        let mut tokens = vec![0.0; b * T * l];
        for s in 0..b {
            for k in 0..T {
                let dst = &mut tokens[(s * T + k) * l..(s * T + k + 1) * l];
                let (a, bb): (&[f32], &[f32]) = if k == 0 {
                    (&ro[s * ne * l..(s * ne + 1) * l], &rgo[s * l..(s + 1) * l])
                } else if k == T - 1 {
                    (
                        &eo[(s * ne + ne - 1) * l..(s * ne + ne) * l],
                        &lo[s * l..(s + 1) * l],
                    )
                } else {
                    (
                        &ro[(s * ne + k) * l..(s * ne + k + 1) * l],
                        &eo[(s * ne + k - 1) * l..(s * ne + k) * l],
                    )
                };
                for ((d, x1), x2) in dst.iter_mut().zip(a).zip(bb) {
                    *d = x1 + x2;
                }
            }
        }
        let mut lstm_in = Vec::new();
        let mut lstm = Vec::new();
        let mut hcur = tokens;
        for (fw, bw) in &self.lstm {
            // The two directions are independent: at batch 1 the helper thread runs one.
            let (mut cf, mut cb) = (LstmCache::default(), LstmCache::default());
            par2(
                || cf = fw.forward(p, &hcur, b, false, keep),
                || cb = bw.forward(p, &hcur, b, true, keep),
            );
            let (uf, ub) = (fw.units, bw.units);
            let mut next = vec![0.0; b * T * (uf + ub)];
            for r in 0..b * T {
                next[r * (uf + ub)..r * (uf + ub) + uf]
                    .copy_from_slice(&cf.h[r * uf..(r + 1) * uf]);
                next[r * (uf + ub) + uf..(r + 1) * (uf + ub)]
                    .copy_from_slice(&cb.h[r * ub..(r + 1) * ub]);
            }
            lstm_in.push(hcur);
            lstm.push((cf, cb));
            hcur = next;
        }
        let pts = stack(&self.point_encoder, &x.cable, 3, b * T);
        let lw = hcur.len() / (b * T);
        let hw = lw + l;
        let po = pts.last();
        let mut head_in = vec![0.0; b * T * hw];
        for r in 0..b * T {
            head_in[r * hw..r * hw + lw].copy_from_slice(&hcur[r * lw..(r + 1) * lw]);
            head_in[r * hw + lw..(r + 1) * hw].copy_from_slice(&po[r * l..(r + 1) * l]);
        }
        let head = stack(&self.head, &head_in, hw, b * T);
        let out = head.outs.last().cloned().unwrap_or_default();
        (
            out,
            InBiLstmCache {
                left_in,
                right_in,
                neg_edges,
                left,
                right,
                e,
                r,
                lstm_in,
                lstm,
                pts,
                head_in,
                head,
            },
        )
    }

    fn back(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        c: &InBiLstmCache,
        dout: Vec<f32>,
    ) {
        let b = x.batch;
        let rd = self.rot_dim;
        let l = self.latent;
        let ne = T - 1;
        let hw = c.head_in.len() / (b * T);
        let lw = hw - l;
        let dhead = self
            .head
            .backward(p, g, &c.head, &c.head_in, hw, b * T, dout, true)
            .unwrap_or_default();
        let mut dl = vec![0.0; b * T * lw];
        let mut dpts = vec![0.0; b * T * l];
        for r in 0..b * T {
            dl[r * lw..(r + 1) * lw].copy_from_slice(&dhead[r * hw..r * hw + lw]);
            dpts[r * l..(r + 1) * l].copy_from_slice(&dhead[r * hw + lw..(r + 1) * hw]);
        }
        self.point_encoder
            .backward(p, g, &c.pts, &x.cable, 3, b * T, dpts, false);
        for ((fw, bw), ((cf, cb), xin)) in self.lstm.iter().zip(c.lstm.iter().zip(&c.lstm_in)).rev()
        {
            let (uf, ub) = (fw.units, bw.units);
            let mut dhf = vec![0.0; b * T * uf];
            let mut dhb = vec![0.0; b * T * ub];
            for r in 0..b * T {
                dhf[r * uf..(r + 1) * uf].copy_from_slice(&dl[r * (uf + ub)..r * (uf + ub) + uf]);
                dhb[r * ub..(r + 1) * ub]
                    .copy_from_slice(&dl[r * (uf + ub) + uf..(r + 1) * (uf + ub)]);
            }
            let dxf = fw.backward(p, g, xin, b, false, cf, &dhf);
            let dxb = bw.backward(p, g, xin, b, true, cb, &dhb);
            dl = dxf.iter().zip(&dxb).map(|(a, bb)| a + bb).collect();
            spare(dxf);
            spare(dxb);
        }
        // dl is now the gradient of the relation tokens [B, T, l].
        let mut de = vec![0.0; b * ne * l];
        let mut dr = vec![0.0; b * ne * l];
        let mut dleft = vec![0.0; b * l];
        let mut dright = vec![0.0; b * l];
        for s in 0..b {
            for k in 0..T {
                let src = &dl[(s * T + k) * l..(s * T + k + 1) * l];
                let add = |dst: &mut [f32]| dst.iter_mut().zip(src).for_each(|(a, v)| *a += v);
                if k == 0 {
                    add(&mut dr[s * ne * l..(s * ne + 1) * l]);
                    add(&mut dright[s * l..(s + 1) * l]);
                } else if k == T - 1 {
                    add(&mut de[(s * ne + ne - 1) * l..(s * ne + ne) * l]);
                    add(&mut dleft[s * l..(s + 1) * l]);
                } else {
                    add(&mut dr[(s * ne + k) * l..(s * ne + k + 1) * l]);
                    add(&mut de[(s * ne + k - 1) * l..(s * ne + k) * l]);
                }
            }
        }
        self.edge_encoder
            .backward(p, g, &c.e, &x.edges, 3, b * ne, de, false);
        self.edge_encoder
            .backward(p, g, &c.r, &c.neg_edges, 3, b * ne, dr, false);
        self.left_move
            .backward(p, g, &c.left, &c.left_in, 2 * rd + 6, b, dleft, false);
        self.right_move
            .backward(p, g, &c.right, &c.right_in, 2 * rd, b, dright, false);
    }
}

#[cfg(test)]
mod tests {
    use super::super::bf16::{self, Bf16Path, Precision, with_precision};
    use super::*;

    /// A layer of 64 units on 64 inputs whose input part `x W + b` is exact in bf16 and in
    /// f32 alike (every input, weight and bias a small multiple of a power of two, every sum
    /// exact), so that the two precisions part only where the recurrence is rounded.
    fn exact_input_layer(b: usize) -> (LstmRef, FlatParams, Vec<f32>) {
        let (input, u) = (64, 64);
        let mut state = 12345u32;
        let mut next = move || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 16) as i32 % 17 - 8
        };
        let kernel: Vec<f32> = (0..input * 4 * u).map(|_| next() as f32 / 64.0).collect();
        let recurrent: Vec<f32> = (0..u * 4 * u)
            .map(|i| ((i as f32 * 0.618).sin() * 0.3).tanh() / 3.0)
            .collect();
        let bias: Vec<f32> = (0..4 * u).map(|_| next() as f32 / 16.0).collect();
        let x: Vec<f32> = (0..b * T * input)
            .map(|_| (next() % 3) as f32 / 2.0)
            .collect();
        let mut p = FlatParams {
            names: vec!["kernel".into(), "recurrent".into(), "bias".into()],
            shapes: vec![vec![input, 4 * u], vec![u, 4 * u], vec![4 * u]],
            values: vec![kernel, recurrent, bias],
            packed: vec![],
            pairs: Default::default(),
        };
        p.pack_bf16();
        let layer = LstmRef {
            kernel: 0,
            recurrent: 1,
            bias: 2,
            input,
            units: u,
        };
        (layer, p, x)
    }

    /// Training keeps the recurrence in f32 in a bf16 thread: with an exact input part, its
    /// forward pass and the gates' gradients (the bias gradient sums them) are the f32
    /// thread's bits. Inference rounds the recurrence on the tiles where they run.
    #[test]
    fn training_keeps_the_recurrence_in_f32_and_inference_runs_it_on_the_tiles() {
        let b = 4;
        let (layer, p, x) = exact_input_layer(b);
        let dh: Vec<f32> = (0..b * T * layer.units)
            .map(|i| (i as f32 * 0.37).cos() * 0.01)
            .collect();
        let pass = |precision: Precision, keep: bool| {
            with_precision(precision, || {
                let mut out = Vec::new();
                for reverse in [false, true] {
                    let cache = layer.forward(&p, &x, b, reverse, keep);
                    let mut g = p.zeros_like();
                    if keep {
                        layer.backward(&p, &mut g, &x, b, reverse, &cache, &dh);
                    }
                    out.push((cache.h.clone(), g.values[2].clone()));
                }
                out
            })
        };
        let f32_training = pass(Precision::F32, true);
        assert!(
            f32_training
                .iter()
                .all(|(_, db)| db.iter().any(|v| *v != 0.0))
        );
        assert!(
            pass(Precision::Bf16, true) == f32_training,
            "training's recurrence in a bf16 thread is not the f32 thread's"
        );
        let f32_inference = pass(Precision::F32, false);
        for ((h, _), (want, _)) in f32_inference.iter().zip(&f32_training) {
            assert!(h == want, "inference's outputs are not training's in f32");
        }
        if bf16::path() == Bf16Path::Amx {
            let tiles = pass(Precision::Bf16, false);
            for ((h, _), (want, _)) in tiles.iter().zip(&f32_inference) {
                assert!(h != want, "inference's recurrence did not run in bf16");
                let worst = h
                    .iter()
                    .zip(want)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f32::max);
                assert!(worst < 2e-2, "bf16 recurrence off by {worst}");
            }
        }
    }
}
