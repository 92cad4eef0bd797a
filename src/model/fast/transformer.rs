//! The Transformer on the fast path (see `model/transformer.rs` for the network).

use std::collections::HashMap;

use super::bf16::AlignedBf16;
use super::dnnl::{Batched, matmul_bf16_batched};
use super::ops::{Elementwise, layer_norm, layer_norm_backward, matmul, matmul_packed};
use super::spare::{scratch, scratch16, spare, spare16};
use super::{DenseRef, FastArchitecture, FastNetwork, FlatParams, Inputs, param};
use crate::model::ModelError;
use crate::model::layers::{LAYER_NORM_EPS, LayerNorm};
use crate::model::transformer::positional_encoding;
use crate::model::{Transformer, TransformerSpec};
use crate::par::par2;

const T: usize = 64;

#[derive(Debug, Clone)]
struct NormRef {
    gamma: usize,
    beta: usize,
}

impl NormRef {
    fn of(idx: &HashMap<String, usize>, n: &LayerNorm) -> Result<NormRef, ModelError> {
        Ok(NormRef {
            gamma: param(idx, &n.gamma_name())?,
            beta: param(idx, &n.beta_name())?,
        })
    }
}

#[derive(Debug, Clone)]
struct LayerRef {
    q: DenseRef,
    /// The key projection (no bias).
    k: usize,
    v: DenseRef,
    o: DenseRef,
    norm1: NormRef,
    cv: DenseRef,
    co: DenseRef,
    norm2: NormRef,
    ff1: DenseRef,
    ff2: DenseRef,
    norm3: NormRef,
}

#[derive(Debug, Clone)]
pub struct FastTransformer {
    c1: DenseRef,
    c2: DenseRef,
    embed: DenseRef,
    layers: Vec<LayerRef>,
    head: DenseRef,
    d: usize,
    heads: usize,
    dk: usize,
    pe: Vec<f32>,
}

/// Activations of one decoder layer kept for the backward pass.
#[derive(Debug, Clone, Default)]
struct LayerCache {
    x: Vec<f32>,
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    p: Vec<f32>,
    /// The bf16 copies of `q`, `k`, `v` and `p` that the batched attention multiplied (none
    /// where it did not run), for its backward pass to multiply again.
    bf16: Option<AttentionBf16>,
    o: Vec<f32>,
    h1: Vec<f32>,
    inv1: Vec<f32>,
    x1: Vec<f32>,
    cv: Vec<f32>,
    h2: Vec<f32>,
    inv2: Vec<f32>,
    x2: Vec<f32>,
    f1: Vec<f32>,
    h3: Vec<f32>,
    inv3: Vec<f32>,
}

/// The large buffers go back to this thread's spares when a pass is done with them.
impl Drop for LayerCache {
    fn drop(&mut self) {
        for v in [
            &mut self.q,
            &mut self.k,
            &mut self.v,
            &mut self.p,
            &mut self.o,
            &mut self.f1,
        ] {
            spare(std::mem::take(v));
        }
    }
}

#[derive(Debug, Clone)]
pub struct TransformerCache {
    ctx_in: Vec<f32>,
    c1: Vec<f32>,
    ctx: Vec<f32>,
    layers: Vec<LayerCache>,
    last: Vec<f32>,
}

/// `exp` for `f32` by range reduction and a degree-6 polynomial (Cephes' `expf`), vectorisable;
/// relative error about 2e-7 on the softmax range.
#[inline(always)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E).round();
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let p = 1.987_569_1e-4f32;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 5e-1;
    let y = p * r * r + r + 1.0;
    // 2^n from the bits: n + 127 lies in [1, 254] (x is clamped), so adding 2^23 puts it
    // exactly in the low mantissa bits. The same number as `((n as i32 + 127) as u32) << 23`,
    // without the saturating float-to-int cast that keeps the loop from vectorising.
    let biased = (n + (127.0 + 8_388_608.0)).to_bits() & 0x7f_ffff;
    y * f32::from_bits(biased << 23)
}

/// One attention head for `m` queries: `pm = softmax(q k^T / sqrt(dk))` (`m x T`) and
/// `o = pm v` (`m x dk`, row stride `ldo`); `q`, `k`, `v` start at the head's columns, with
/// row stride `ld`.
#[allow(clippy::too_many_arguments)]
fn attend(
    m: usize,
    dk: usize,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    ld: usize,
    pm: &mut [f32],
    o: &mut [f32],
    ldo: usize,
) {
    let inv_sqrt_dk = 1.0 / (dk as f32).sqrt();
    matmul(m, T, dk, q, ld, false, k, ld, true, pm, T, false);
    softmax_rows(pm, T, inv_sqrt_dk);
    matmul(m, dk, T, pm, T, false, v, ld, false, o, ldo, false);
}

/// The layouts of batched attention over `b` samples and `h` heads of width `dk`: the
/// per-head blocks of a `[b T, h dk]` matrix (`heads`), the same blocks transposed
/// (`heads_t`), dense `[b, h, T, T]` weights (`square`) and their transposes (`square_t`).
struct AttentionLayouts {
    b: usize,
    h: usize,
    dk: usize,
}

impl AttentionLayouts {
    fn heads(&self) -> [usize; 4] {
        [T * self.h * self.dk, self.dk, self.h * self.dk, 1]
    }
    fn heads_t(&self) -> [usize; 4] {
        [T * self.h * self.dk, self.dk, 1, self.h * self.dk]
    }
    fn square(&self) -> [usize; 4] {
        [self.h * T * T, T * T, T, 1]
    }
    fn square_t(&self) -> [usize; 4] {
        [self.h * T * T, T * T, 1, T]
    }
    /// `[T x T] = heads x heads^T` (scores: q k^T; dP: dO v^T).
    fn scores(&self) -> Batched {
        Batched {
            batch: [self.b, self.h],
            m: T,
            n: T,
            k: self.dk,
            a: self.heads(),
            b: self.heads_t(),
            c: self.square(),
            acc: false,
        }
    }
    /// `[T x dk] = square x heads` (outputs: P v; dQ: dS k).
    fn mix(&self) -> Batched {
        Batched {
            batch: [self.b, self.h],
            m: T,
            n: self.dk,
            k: T,
            a: self.square(),
            b: self.heads(),
            c: self.heads(),
            acc: false,
        }
    }
    /// `[T x dk] = square^T x heads` (dV: P^T dO; dK: dS^T q).
    fn mix_t(&self) -> Batched {
        Batched {
            a: self.square_t(),
            ..self.mix()
        }
    }
    /// Whether this thread computes in bf16 on AMX and oneDNN has its AMX kernel for all
    /// three layouts.
    fn on_amx(&self) -> bool {
        super::bf16::current() == super::bf16::Precision::Bf16
            && super::bf16::path() == super::bf16::Bf16Path::Amx
            && [self.scores(), self.mix(), self.mix_t()]
                .iter()
                .all(super::dnnl::batched_on_amx)
    }
}

/// Samples per batched attention call: their weights (`CHUNK x h x 64 x 64` f32, 256 kB for
/// the paper's 8 heads) stay in the core's L2 cache between the products and the softmax.
const CHUNK: usize = 2;

/// Whether [`attend_batched`] runs for `b` samples: this thread computes in bf16 on AMX, and
/// oneDNN has its AMX kernel for the chunks' layouts (the full ones and the last).
fn batched_ready(b: usize, h: usize, dk: usize) -> bool {
    b > 0
        && [CHUNK.min(b), b % CHUNK]
            .into_iter()
            .filter(|&n| n > 0)
            .all(|n| AttentionLayouts { b: n, h, dk }.on_amx())
}

/// One batched product on oneDNN's AMX kernel ([`batched_ready`] has checked that it has one).
fn run(shape: &Batched, a: &[u16], b: &[u16], c: &mut [f32]) {
    let counted = super::ops::product_counters::Shape {
        batch: shape.batch[0] * shape.batch[1],
        kernel: "oneDNN AMX, batched",
        ..super::ops::product_counters::Shape::of(
            shape.m,
            shape.n,
            shape.k,
            shape.a[3] != 1,
            shape.b[3] != 1,
            shape.acc,
        )
    };
    super::ops::product_counters::count(counted, || {
        matmul_bf16_batched(shape, a, b, c).expect("oneDNN has this layout's AMX kernel")
    })
}

/// `f(first sample, samples)` over `b` samples in chunks of [`CHUNK`].
fn chunks(b: usize, mut f: impl FnMut(usize, usize)) {
    let mut s = 0;
    while s < b {
        let n = CHUNK.min(b - s);
        f(s, n);
        s += n;
    }
}

/// The bf16 operands of a batched attention's products, kept for its backward pass.
#[derive(Debug, Clone)]
struct AttentionBf16 {
    q: AlignedBf16,
    k: AlignedBf16,
    v: AlignedBf16,
    p: AlignedBf16,
}

/// Its buffers go back to this thread's spares when a pass is done with them.
impl Drop for AttentionBf16 {
    fn drop(&mut self) {
        for v in [&mut self.q, &mut self.k, &mut self.v, &mut self.p] {
            spare16(std::mem::take(v));
        }
    }
}

/// Attention of `b` samples over all heads at once on the matrix unit (bf16 inputs, f32
/// accumulation; softmax in f32), a few samples per call, where this thread computes in bf16
/// on AMX: writes the weights `p` (`[b, h, T, T]`) and the heads' outputs `o` (`[b T, h dk]`)
/// and returns the bf16 operands. Elsewhere it writes nothing and returns `None` (the
/// per-head f32 products do it).
#[allow(clippy::too_many_arguments)]
fn attend_batched(
    b: usize,
    h: usize,
    dk: usize,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    p: &mut [f32],
    o: &mut [f32],
) -> Option<AttentionBf16> {
    if !batched_ready(b, h, dk) {
        return None;
    }
    let inner = h * dk;
    let scale = 1.0 / (dk as f32).sqrt();
    // Converted into this thread's spare buffers (each written whole), given back when the
    // backward pass is done with them.
    let convert = |x: &[f32]| {
        let mut y = scratch16(x.len());
        super::bf16::to_bf16_into(x, &mut y);
        y
    };
    let (q16, k16, v16) = (convert(q), convert(k), convert(v));
    let mut p16 = scratch16(p.len());
    chunks(b, |s, n| {
        let lay = AttentionLayouts { b: n, h, dk };
        let rows = s * T * inner..(s + n) * T * inner;
        let pr = s * h * T * T..(s + n) * h * T * T;
        let p = &mut p[pr.clone()];
        run(&lay.scores(), &q16[rows.clone()], &k16[rows.clone()], p);
        softmax_rows(p, T, scale);
        let p16 = &mut p16[pr];
        super::bf16::to_bf16_into(p, p16);
        run(&lay.mix(), p16, &v16[rows.clone()], &mut o[rows]);
    });
    Some(AttentionBf16 {
        q: q16,
        k: k16,
        v: v16,
        p: p16,
    })
}

/// The backward pass of [`attend_batched`] from its bf16 operands `c` and the weights `p`:
/// from `d_o` (the loss gradient of the heads' outputs) the gradients of `q`, `k` and `v`.
#[allow(clippy::too_many_arguments)]
fn attend_batched_backward(
    b: usize,
    h: usize,
    dk: usize,
    c: &AttentionBf16,
    p: &[f32],
    d_o: &[f32],
    dq: &mut [f32],
    dkk: &mut [f32],
    dv: &mut [f32],
) {
    let inner = h * dk;
    let scale = 1.0 / (dk as f32).sqrt();
    // Each chunk's part written whole (by the products, by the conversions) before it is read.
    let mut dp = scratch(CHUNK * h * T * T);
    let mut ds16 = scratch16(CHUNK * h * T * T);
    let mut do16 = scratch16(d_o.len());
    super::bf16::to_bf16_into(d_o, &mut do16);
    chunks(b, |s, n| {
        let lay = AttentionLayouts { b: n, h, dk };
        let rows = s * T * inner..(s + n) * T * inner;
        let pr = s * h * T * T..(s + n) * h * T * T;
        let (p, p16) = (&p[pr.clone()], &c.p[pr]);
        let dp = &mut dp[..n * h * T * T];
        let do16 = &do16[rows.clone()];
        // dP = dO V^T, dV = P^T dO
        run(&lay.scores(), do16, &c.v[rows.clone()], dp);
        run(&lay.mix_t(), p16, do16, &mut dv[rows.clone()]);
        // dS = P (dP - rowsum(dP P)) / sqrt(dk)
        softmax_backward_rows(dp, p, T, scale);
        let ds16 = &mut ds16[..n * h * T * T];
        super::bf16::to_bf16_into(dp, ds16);
        // dQ = dS K, dK = dS^T Q
        run(&lay.mix(), ds16, &c.k[rows.clone()], &mut dq[rows.clone()]);
        run(&lay.mix_t(), ds16, &c.q[rows.clone()], &mut dkk[rows]);
    });
    spare(dp);
    spare16(ds16);
    spare16(do16);
}

/// Row-wise softmax of `scale` times `rows x n`, in place (the scores scaled as the maximum is
/// taken: the same numbers as scaling them first), compiled for the widest vector unit
/// ([`Elementwise`]: the same numbers on every path).
fn softmax_rows(s: &mut [f32], n: usize, scale: f32) {
    Softmax { s, n, scale }.run()
}

struct Softmax<'a> {
    s: &'a mut [f32],
    n: usize,
    scale: f32,
}

impl Elementwise for Softmax<'_> {
    #[inline(always)]
    fn scalar(self) {
        softmax_rows_scalar(self.s, self.n, self.scale)
    }
}

/// The softmax's backward pass over rows of `n`, in place: `dp` becomes
/// `p (dp - rowsum(dp p)) scale`. The row sums run over [`LANES`] interleaved partial sums
/// (another order than one running sum, so bf16's batched attention only: the per-head f32
/// path keeps the reference's order).
fn softmax_backward_rows(dp: &mut [f32], p: &[f32], n: usize, scale: f32) {
    SoftmaxBackward { dp, p, n, scale }.run()
}

struct SoftmaxBackward<'a> {
    dp: &'a mut [f32],
    p: &'a [f32],
    n: usize,
    scale: f32,
}

impl Elementwise for SoftmaxBackward<'_> {
    #[inline(always)]
    fn scalar(self) {
        let n = self.n;
        for (dr, pr) in self.dp.chunks_mut(n).zip(self.p.chunks(n)) {
            let body = n - n % LANES;
            let mut acc = [0.0f32; LANES];
            for (a, b) in dr[..body]
                .chunks_exact(LANES)
                .zip(pr[..body].chunks_exact(LANES))
            {
                for i in 0..LANES {
                    acc[i] += a[i] * b[i];
                }
            }
            let dot = dr[body..]
                .iter()
                .zip(&pr[body..])
                .fold(fold_lanes(acc, |a, b| a + b), |s, (a, b)| s + a * b);
            dr.iter_mut()
                .zip(pr)
                .for_each(|(a, b)| *a = b * (*a - dot) * self.scale);
        }
    }
}

/// Lanes of the row reductions: the maximum and the sum run over 16 interleaved partial
/// results (so they vectorise instead of waiting on one accumulator), then fold pairwise.
const LANES: usize = 16;

#[inline(always)]
fn fold_lanes(mut acc: [f32; LANES], f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut w = LANES;
    while w > 1 {
        w /= 2;
        for i in 0..w {
            acc[i] = f(acc[i], acc[i + w]);
        }
    }
    acc[0]
}

#[inline(always)]
fn softmax_rows_scalar(s: &mut [f32], n: usize, scale: f32) {
    for row in s.chunks_mut(n) {
        let (body, tail) = row.split_at_mut(n - n % LANES);
        let mut mx = [f32::NEG_INFINITY; LANES];
        for c in body.chunks_exact_mut(LANES) {
            for i in 0..LANES {
                c[i] *= scale;
                mx[i] = mx[i].max(c[i]);
            }
        }
        tail.iter_mut().for_each(|v| *v *= scale);
        let m = tail.iter().fold(fold_lanes(mx, f32::max), |a, v| a.max(*v));
        row.iter_mut().for_each(|v| *v = exp_f32(*v - m));
        let (body, tail) = row.split_at(n - n % LANES);
        let mut acc = [0.0f32; LANES];
        for c in body.chunks_exact(LANES) {
            for i in 0..LANES {
                acc[i] += c[i];
            }
        }
        let sum = tail
            .iter()
            .fold(fold_lanes(acc, |a, b| a + b), |a, v| a + v);
        let inv = 1.0 / sum;
        row.iter_mut().for_each(|v| *v *= inv);
    }
}

impl FastTransformer {
    /// The twin of `m`, reading the parameters `p`.
    pub fn of(
        idx: &HashMap<String, usize>,
        p: &FlatParams,
        m: &Transformer,
        spec: &TransformerSpec,
    ) -> Result<FastTransformer, ModelError> {
        let layers = m
            .layers
            .iter()
            .map(|l| {
                Ok(LayerRef {
                    q: DenseRef::of(idx, p, &l.self_attn.q)?,
                    k: param(idx, &l.self_attn.k_name)?,
                    v: DenseRef::of(idx, p, &l.self_attn.v)?,
                    o: DenseRef::of(idx, p, &l.self_attn.o)?,
                    norm1: NormRef::of(idx, &l.norm1)?,
                    cv: DenseRef::of(idx, p, &l.cross_value)?,
                    co: DenseRef::of(idx, p, &l.cross_output)?,
                    norm2: NormRef::of(idx, &l.norm2)?,
                    ff1: DenseRef::of(idx, p, &l.ff1)?,
                    ff2: DenseRef::of(idx, p, &l.ff2)?,
                    norm3: NormRef::of(idx, &l.norm3)?,
                })
            })
            .collect::<Result<_, ModelError>>()?;
        Ok(FastTransformer {
            c1: DenseRef::of(idx, p, &m.context1)?,
            c2: DenseRef::of(idx, p, &m.context2)?,
            embed: DenseRef::of(idx, p, &m.embed)?,
            layers,
            head: DenseRef::of(idx, p, &m.head)?,
            d: spec.model_dim,
            heads: spec.heads,
            dk: spec.key_dim,
            pe: positional_encoding(T, spec.model_dim),
        })
    }

    /// The context token `[B, d]` and the embedded cable tokens `[B T, d]`.
    fn embed(&self, p: &FlatParams, x: &Inputs) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let b = x.batch;
        let d = self.d;
        let cw = x.rot_width + 6;
        let mut ctx_in = vec![0.0; b * cw];
        for s in 0..b {
            ctx_in[s * cw..s * cw + x.rot_width]
                .copy_from_slice(&x.rot[s * x.rot_width..(s + 1) * x.rot_width]);
            ctx_in[s * cw + x.rot_width..(s + 1) * cw]
                .copy_from_slice(&x.trans[s * 6..(s + 1) * 6]);
        }
        let mut c1 = vec![0.0; b * d];
        self.c1.forward(p, &ctx_in, cw, b, &mut c1, d);
        let mut ctx = vec![0.0; b * d];
        self.c2.forward(p, &c1, d, b, &mut ctx, d);
        let mut xs = vec![0.0; b * T * d];
        self.embed.forward(p, &x.cable, 3, b * T, &mut xs, d);
        let scale = (d as f32).sqrt();
        for (r, row) in xs.chunks_mut(d).enumerate() {
            let pe = &self.pe[(r % T) * d..(r % T + 1) * d];
            for (v, e) in row.iter_mut().zip(pe) {
                *v = *v * scale + e;
            }
        }
        (ctx_in, c1, ctx, xs)
    }

    /// One sample for inference (no activations kept), its 64 tokens in two halves on two
    /// threads ([`par2`]): per decoder layer the halves first project their own tokens to
    /// queries, keys and values, then each runs everything after (attention of its queries
    /// over all keys, the residuals, norms and feed-forward) on its own tokens. Two
    /// hand-offs per layer instead of one per product, and the row-wise work (norms,
    /// residuals) is split too. Every token's numbers are computed by the same operations in
    /// the same order as in [`FastNetwork::forward`].
    pub(crate) fn forward_one(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        assert_eq!(x.batch, 1, "forward_one takes one sample");
        let (d, inner) = (self.d, self.heads * self.dk);
        let (_, _, ctx, mut xs) = self.embed(p, x);
        let half = T / 2;
        for l in &self.layers {
            let (mut q, mut k, mut v) = (
                vec![0.0; T * inner],
                vec![0.0; T * inner],
                vec![0.0; T * inner],
            );
            {
                let (q_a, q_b) = q.split_at_mut(half * inner);
                let (k_a, k_b) = k.split_at_mut(half * inner);
                let (v_a, v_b) = v.split_at_mut(half * inner);
                let (x_a, x_b) = xs.split_at(half * d);
                let project =
                    |xr: &[f32], rows: usize, q: &mut [f32], k: &mut [f32], v: &mut [f32]| {
                        l.q.forward(p, xr, d, rows, q, inner);
                        matmul_packed(
                            rows,
                            inner,
                            d,
                            xr,
                            d,
                            false,
                            &p.values[l.k],
                            inner,
                            false,
                            p.packed(l.k),
                            k,
                            inner,
                            false,
                        );
                        l.v.forward(p, xr, d, rows, v, inner);
                    };
                par2(
                    || project(x_a, half, q_a, k_a, v_a),
                    || project(x_b, T - half, q_b, k_b, v_b),
                );
            }
            // Cross-attention to the one context token: the same row for every token.
            let mut cv = vec![0.0; inner];
            l.cv.forward(p, &ctx, d, 1, &mut cv, inner);
            let mut co = vec![0.0; d];
            l.co.forward(p, &cv, inner, 1, &mut co, d);
            let mut next = vec![0.0; T * d];
            {
                let (n_a, n_b) = next.split_at_mut(half * d);
                let (xs, q, k, v, co) = (&xs[..], &q[..], &k[..], &v[..], &co[..]);
                par2(
                    || self.layer_rows(l, p, 0, half, xs, q, k, v, co, n_a),
                    || self.layer_rows(l, p, half, T, xs, q, k, v, co, n_b),
                );
            }
            xs = next;
        }
        let mut out = vec![0.0; T * 3];
        self.head.forward(p, &xs, d, T, &mut out, 3);
        out
    }

    /// Tokens `r0..r1` of one sample through a decoder layer after the projections (see
    /// [`FastTransformer::forward_one`]); writes their outputs to `out`.
    #[allow(clippy::too_many_arguments)]
    fn layer_rows(
        &self,
        l: &LayerRef,
        p: &FlatParams,
        r0: usize,
        r1: usize,
        xs: &[f32],
        q: &[f32],
        k: &[f32],
        v: &[f32],
        co: &[f32],
        out: &mut [f32],
    ) {
        let (d, h, dk) = (self.d, self.heads, self.dk);
        let inner = h * dk;
        let m = r1 - r0;
        let eps = LAYER_NORM_EPS as f32;
        let mut o = vec![0.0; m * inner];
        let mut pm = vec![0.0; m * T];
        for hh in 0..h {
            let off = hh * dk;
            attend(
                m,
                dk,
                &q[r0 * inner + off..],
                &k[off..],
                &v[off..],
                inner,
                &mut pm,
                &mut o[off..],
                inner,
            );
        }
        let xr = &xs[r0 * d..r1 * d];
        let mut r = vec![0.0; m * d];
        l.o.forward(p, &o, inner, m, &mut r, d);
        r.iter_mut().zip(xr).for_each(|(a, x)| *a += x);
        let (mut hn, mut inv) = (vec![0.0; m * d], vec![0.0; m]);
        let mut x1 = vec![0.0; m * d];
        layer_norm(
            &r,
            d,
            &p.values[l.norm1.gamma],
            &p.values[l.norm1.beta],
            eps,
            &mut x1,
            &mut hn,
            &mut inv,
        );
        for row in x1.chunks_mut(d) {
            row.iter_mut().zip(co).for_each(|(a, v)| *a += v);
        }
        let mut x2 = vec![0.0; m * d];
        layer_norm(
            &x1,
            d,
            &p.values[l.norm2.gamma],
            &p.values[l.norm2.beta],
            eps,
            &mut x2,
            &mut hn,
            &mut inv,
        );
        let ff = l.ff1.fan_out;
        let mut f1 = vec![0.0; m * ff];
        l.ff1.forward(p, &x2, d, m, &mut f1, ff);
        f1.iter_mut().for_each(|v| *v = v.max(0.0));
        l.ff2.forward(p, &f1, ff, m, &mut r, d);
        r.iter_mut().zip(&x2).for_each(|(a, x)| *a += x);
        layer_norm(
            &r,
            d,
            &p.values[l.norm3.gamma],
            &p.values[l.norm3.beta],
            eps,
            out,
            &mut hn,
            &mut inv,
        );
    }
}

/// Nothing to share: its first layers mix the state with the move.
impl FastArchitecture for FastTransformer {
    /// A sample's activations are about 1.4 MB (its attention weights, queries, keys and
    /// values per layer); two samples at a time keep them in the core's 2 MB L2 cache, where
    /// a whole thread's part of a batch of 128 streamed 90 MB through memory. Training at
    /// batch 128: bf16 888 -> 1489 samples/s, f32 732 -> 916 (measured here against 64);
    /// inference at batch 512 in bf16: 265 -> 126-150 ms (2, 4 and 16 within the noise).
    fn micro_batch(&self, _training: bool) -> Option<usize> {
        Some(2)
    }
}

impl FastNetwork for FastTransformer {
    type Cache = TransformerCache;

    /// One sample: [`FastTransformer::forward_one`] (its two halves run on two threads when
    /// splitting is on); a batch: the training forward.
    fn infer(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        if x.batch == 1 {
            self.forward_one(p, x)
        } else {
            self.forward(p, x).0
        }
    }

    fn forward(&self, p: &FlatParams, x: &Inputs) -> (Vec<f32>, TransformerCache) {
        let b = x.batch;
        let (d, h, dk) = (self.d, self.heads, self.dk);
        let inner = h * dk;
        let rows = b * T;
        let (ctx_in, c1, ctx, mut xs) = self.embed(p, x);
        let eps = LAYER_NORM_EPS as f32;
        let mut caches = Vec::with_capacity(self.layers.len());
        for l in &self.layers {
            let mut c = LayerCache::default();
            c.x = xs.clone();
            // Written whole by the products and the attention below.
            c.q = scratch(rows * inner);
            c.k = scratch(rows * inner);
            c.v = scratch(rows * inner);
            l.q.forward(p, &xs, d, rows, &mut c.q, inner);
            matmul_packed(
                rows,
                inner,
                d,
                &xs,
                d,
                false,
                &p.values[l.k],
                inner,
                false,
                p.packed(l.k),
                &mut c.k,
                inner,
                false,
            );
            l.v.forward(p, &xs, d, rows, &mut c.v, inner);
            c.p = scratch(b * h * T * T);
            c.o = scratch(rows * inner);
            c.bf16 = attend_batched(b, h, dk, &c.q, &c.k, &c.v, &mut c.p, &mut c.o);
            for s in (0..b).filter(|_| c.bf16.is_none()) {
                for hh in 0..h {
                    let off = s * T * inner + hh * dk;
                    let pm = &mut c.p[(s * h + hh) * T * T..(s * h + hh + 1) * T * T];
                    attend(
                        T,
                        dk,
                        &c.q[off..],
                        &c.k[off..],
                        &c.v[off..],
                        inner,
                        pm,
                        &mut c.o[off..],
                        inner,
                    );
                }
            }
            let mut r1 = vec![0.0; rows * d];
            l.o.forward(p, &c.o, inner, rows, &mut r1, d);
            r1.iter_mut().zip(&xs).for_each(|(a, x)| *a += x);
            c.h1 = vec![0.0; rows * d];
            c.inv1 = vec![0.0; rows];
            c.x1 = vec![0.0; rows * d];
            layer_norm(
                &r1,
                d,
                &p.values[l.norm1.gamma],
                &p.values[l.norm1.beta],
                eps,
                &mut c.x1,
                &mut c.h1,
                &mut c.inv1,
            );
            // Cross-attention to the one context token: output(value(ctx)), per sample.
            c.cv = vec![0.0; b * inner];
            l.cv.forward(p, &ctx, d, b, &mut c.cv, inner);
            let mut co = vec![0.0; b * d];
            l.co.forward(p, &c.cv, inner, b, &mut co, d);
            let mut r2 = c.x1.clone();
            for (r, row) in r2.chunks_mut(d).enumerate() {
                row.iter_mut()
                    .zip(&co[(r / T) * d..(r / T + 1) * d])
                    .for_each(|(a, v)| *a += v);
            }
            c.h2 = vec![0.0; rows * d];
            c.inv2 = vec![0.0; rows];
            c.x2 = vec![0.0; rows * d];
            layer_norm(
                &r2,
                d,
                &p.values[l.norm2.gamma],
                &p.values[l.norm2.beta],
                eps,
                &mut c.x2,
                &mut c.h2,
                &mut c.inv2,
            );
            let ff = l.ff1.fan_out;
            c.f1 = scratch(rows * ff);
            l.ff1.forward(p, &c.x2, d, rows, &mut c.f1, ff);
            c.f1.iter_mut().for_each(|v| *v = v.max(0.0));
            let mut r3 = vec![0.0; rows * d];
            l.ff2.forward(p, &c.f1, ff, rows, &mut r3, d);
            r3.iter_mut().zip(&c.x2).for_each(|(a, x)| *a += x);
            c.h3 = vec![0.0; rows * d];
            c.inv3 = vec![0.0; rows];
            let mut x3 = vec![0.0; rows * d];
            layer_norm(
                &r3,
                d,
                &p.values[l.norm3.gamma],
                &p.values[l.norm3.beta],
                eps,
                &mut x3,
                &mut c.h3,
                &mut c.inv3,
            );
            xs = x3;
            caches.push(c);
        }
        let mut out = vec![0.0; rows * 3];
        self.head.forward(p, &xs, d, rows, &mut out, 3);
        (
            out,
            TransformerCache {
                ctx_in,
                c1,
                ctx,
                layers: caches,
                last: xs,
            },
        )
    }

    /// Its elementwise loops (residual sums, the ReLU's mask, the context's sums) compiled for
    /// the widest vector unit ([`Elementwise`]: the same numbers).
    fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        c: &TransformerCache,
        dout: Vec<f32>,
    ) {
        Backward {
            net: self,
            p,
            g,
            x,
            c,
            dout,
        }
        .run()
    }
}

/// The arguments of [`FastTransformer`]'s backward pass.
struct Backward<'a> {
    net: &'a FastTransformer,
    p: &'a FlatParams,
    g: &'a mut FlatParams,
    x: &'a Inputs,
    c: &'a TransformerCache,
    dout: Vec<f32>,
}

impl Elementwise for Backward<'_> {
    #[inline(always)]
    fn scalar(self) {
        self.net
            .backward_pass(self.p, self.g, self.x, self.c, self.dout)
    }
}

impl FastTransformer {
    #[inline(always)]
    fn backward_pass(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        c: &TransformerCache,
        dout: Vec<f32>,
    ) {
        let b = x.batch;
        let (d, h, dk) = (self.d, self.heads, self.dk);
        let inner = h * dk;
        let rows = b * T;
        let inv_sqrt_dk = 1.0 / (dk as f32).sqrt();
        let mut dx = vec![0.0; rows * d];
        self.head
            .backward(p, g, &c.last, d, rows, &dout, 3, Some((&mut dx, d)));
        let mut dctx = vec![0.0; b * d];
        for (l, lc) in self.layers.iter().zip(&c.layers).rev() {
            // LN3 and the feed-forward block.
            let mut dr3 = vec![0.0; rows * d];
            {
                let (gg, gb) = two_mut(&mut g.values, l.norm3.gamma, l.norm3.beta);
                layer_norm_backward(
                    &dx,
                    &lc.h3,
                    &lc.inv3,
                    d,
                    &p.values[l.norm3.gamma],
                    &mut dr3,
                    gg,
                    gb,
                );
            }
            let ff = l.ff1.fan_out;
            let mut df1 = scratch(rows * ff);
            l.ff2
                .backward(p, g, &lc.f1, ff, rows, &dr3, d, Some((&mut df1, ff)));
            // A select, not a branch: it vectorises (the same values, NaN kept as before).
            df1.iter_mut()
                .zip(&lc.f1)
                .for_each(|(g, f)| *g = if *f <= 0.0 { 0.0 } else { *g });
            let mut dx2 = vec![0.0; rows * d];
            l.ff1
                .backward(p, g, &lc.x2, d, rows, &df1, ff, Some((&mut dx2, d)));
            dx2.iter_mut().zip(&dr3).for_each(|(a, r)| *a += r);
            // LN2 and the cross-attention to the context.
            let mut dr2 = vec![0.0; rows * d];
            {
                let (gg, gb) = two_mut(&mut g.values, l.norm2.gamma, l.norm2.beta);
                layer_norm_backward(
                    &dx2,
                    &lc.h2,
                    &lc.inv2,
                    d,
                    &p.values[l.norm2.gamma],
                    &mut dr2,
                    gg,
                    gb,
                );
            }
            let mut dco = vec![0.0; b * d];
            for (r, row) in dr2.chunks(d).enumerate() {
                dco[(r / T) * d..(r / T + 1) * d]
                    .iter_mut()
                    .zip(row)
                    .for_each(|(a, v)| *a += v);
            }
            let mut dcv = vec![0.0; b * inner];
            l.co.backward(p, g, &lc.cv, inner, b, &dco, d, Some((&mut dcv, inner)));
            let mut dctx_l = vec![0.0; b * d];
            l.cv.backward(p, g, &c.ctx, d, b, &dcv, inner, Some((&mut dctx_l, d)));
            dctx.iter_mut().zip(&dctx_l).for_each(|(a, v)| *a += v);
            // LN1 and self-attention.
            let mut dr1 = vec![0.0; rows * d];
            {
                let (gg, gb) = two_mut(&mut g.values, l.norm1.gamma, l.norm1.beta);
                layer_norm_backward(
                    &dr2,
                    &lc.h1,
                    &lc.inv1,
                    d,
                    &p.values[l.norm1.gamma],
                    &mut dr1,
                    gg,
                    gb,
                );
            }
            let mut d_o = scratch(rows * inner);
            l.o.backward(p, g, &lc.o, inner, rows, &dr1, d, Some((&mut d_o, inner)));
            let mut dq = scratch(rows * inner);
            let mut dkk = scratch(rows * inner);
            let mut dv = scratch(rows * inner);
            let mut dp = vec![0.0; T * T];
            if let Some(c16) = &lc.bf16 {
                attend_batched_backward(b, h, dk, c16, &lc.p, &d_o, &mut dq, &mut dkk, &mut dv);
            }
            for s in (0..b).filter(|_| lc.bf16.is_none()) {
                for hh in 0..h {
                    let off = s * T * inner + hh * dk;
                    let pm = &lc.p[(s * h + hh) * T * T..(s * h + hh + 1) * T * T];
                    // dP = dO V^T, dV = P^T dO
                    matmul(
                        T,
                        T,
                        dk,
                        &d_o[off..],
                        inner,
                        false,
                        &lc.v[off..],
                        inner,
                        true,
                        &mut dp,
                        T,
                        false,
                    );
                    matmul(
                        T,
                        dk,
                        T,
                        pm,
                        T,
                        true,
                        &d_o[off..],
                        inner,
                        false,
                        &mut dv[off..],
                        inner,
                        false,
                    );
                    // dS = P (dP - rowsum(dP P)) / sqrt(dk)
                    for (dr, pr) in dp.chunks_mut(T).zip(pm.chunks(T)) {
                        let dot: f32 = dr.iter().zip(pr).map(|(a, b)| a * b).sum();
                        dr.iter_mut()
                            .zip(pr)
                            .for_each(|(a, b)| *a = b * (*a - dot) * inv_sqrt_dk);
                    }
                    // dQ = dS K, dK = dS^T Q
                    matmul(
                        T,
                        dk,
                        T,
                        &dp,
                        T,
                        false,
                        &lc.k[off..],
                        inner,
                        false,
                        &mut dq[off..],
                        inner,
                        false,
                    );
                    matmul(
                        T,
                        dk,
                        T,
                        &dp,
                        T,
                        true,
                        &lc.q[off..],
                        inner,
                        false,
                        &mut dkk[off..],
                        inner,
                        false,
                    );
                }
            }
            let mut dxin = dr1;
            let mut tmp = vec![0.0; rows * d];
            for (lay, dz) in [(&l.q, &dq), (&l.v, &dv)] {
                lay.backward(p, g, &lc.x, d, rows, dz, inner, Some((&mut tmp, d)));
                dxin.iter_mut().zip(&tmp).for_each(|(a, t)| *a += t);
            }
            // Keys: dW_k += x^T dK, dx += dK W_k^T.
            matmul(
                d,
                inner,
                rows,
                &lc.x,
                d,
                true,
                &dkk,
                inner,
                false,
                &mut g.values[l.k],
                inner,
                true,
            );
            matmul_packed(
                rows,
                d,
                inner,
                &dkk,
                inner,
                false,
                &p.values[l.k],
                inner,
                true,
                p.packed(l.k),
                &mut dxin,
                d,
                true,
            );
            dx = dxin;
            for v in [df1, d_o, dq, dkk, dv] {
                spare(v);
            }
        }
        // Embedding: x0 = (cable W + b) sqrt(d) + pe.
        let scale = (d as f32).sqrt();
        dx.iter_mut().for_each(|v| *v *= scale);
        self.embed.backward(p, g, &x.cable, 3, rows, &dx, d, None);
        // Context: ctx = (ctx_in W1 + b1) W2 + b2.
        let mut dc1 = vec![0.0; b * d];
        self.c2
            .backward(p, g, &c.c1, d, b, &dctx, d, Some((&mut dc1, d)));
        self.c1
            .backward(p, g, &c.ctx_in, x.rot_width + 6, b, &dc1, d, None);
    }
}

/// Two distinct elements of a vector mutably.
fn two_mut<T>(v: &mut [T], i: usize, j: usize) -> (&mut T, &mut T) {
    assert_ne!(i, j);
    if i < j {
        let (a, b) = v.split_at_mut(j);
        (&mut a[i], &mut b[0])
    } else {
        let (a, b) = v.split_at_mut(i);
        (&mut b[0], &mut a[j])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: &[f32], b: &[f32]) -> f64 {
        let d: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
        let n: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
        (d / n).sqrt()
    }

    /// Batched attention on the matrix unit (3 samples: a full chunk and a last partial one)
    /// against the per-head f32 products, forward and backward: within bf16 rounding.
    #[test]
    fn batched_bf16_attention_matches_the_per_head_f32_products() {
        let (b, h, dk) = (3usize, 8usize, 64usize);
        let inner = h * dk;
        let mut rng = crate::rng::Rng::new(7);
        let mut v = |n: usize| (0..n).map(|_| rng.normal() as f32).collect::<Vec<f32>>();
        let (q, k, vv, d_o) = (
            v(b * T * inner),
            v(b * T * inner),
            v(b * T * inner),
            v(b * T * inner),
        );
        let (mut p, mut o) = (vec![0.0; b * h * T * T], vec![0.0; b * T * inner]);
        for s in 0..b {
            for hh in 0..h {
                let off = s * T * inner + hh * dk;
                let pm = &mut p[(s * h + hh) * T * T..(s * h + hh + 1) * T * T];
                attend(
                    T,
                    dk,
                    &q[off..],
                    &k[off..],
                    &vv[off..],
                    inner,
                    pm,
                    &mut o[off..],
                    inner,
                );
            }
        }
        let bf = super::super::bf16::Precision::Bf16;
        let (mut pb, mut ob) = (vec![0.0; p.len()], vec![0.0; o.len()]);
        let ran = super::super::bf16::with_precision(bf, || {
            attend_batched(b, h, dk, &q, &k, &vv, &mut pb, &mut ob)
        });
        let Some(c16) = ran else {
            eprintln!("skipped: no AMX bf16 here");
            return;
        };
        assert!(
            rel(&pb, &p) < 2e-2 && rel(&ob, &o) < 2e-2,
            "{} {}",
            rel(&pb, &p),
            rel(&ob, &o)
        );
        // Backward: the batched pass against the same formulas per head in f64.
        let mut g = [vec![0.0; q.len()], vec![0.0; q.len()], vec![0.0; q.len()]];
        let [dq, dkk, dv] = &mut g;
        // From the batched forward's own operands and weights (the reference uses the f32
        // weights).
        super::super::bf16::with_precision(bf, || {
            attend_batched_backward(b, h, dk, &c16, &pb, &d_o, dq, dkk, dv)
        });
        let (mut wq, mut wk, mut wv) = (
            vec![0.0f32; q.len()],
            vec![0.0f32; q.len()],
            vec![0.0f32; q.len()],
        );
        let scale = 1.0 / (dk as f64).sqrt();
        for s in 0..b {
            for hh in 0..h {
                let at = |r: usize, c: usize| s * T * inner + r * inner + hh * dk + c;
                let pm = |i: usize, j: usize| p[(s * h + hh) * T * T + i * T + j] as f64;
                let mut ds = vec![0.0f64; T * T];
                for i in 0..T {
                    let dp: Vec<f64> = (0..T)
                        .map(|j| {
                            (0..dk)
                                .map(|c| d_o[at(i, c)] as f64 * vv[at(j, c)] as f64)
                                .sum()
                        })
                        .collect();
                    let dot: f64 = (0..T).map(|j| dp[j] * pm(i, j)).sum();
                    for j in 0..T {
                        ds[i * T + j] = pm(i, j) * (dp[j] - dot) * scale;
                    }
                }
                for r in 0..T {
                    for c in 0..dk {
                        wv[at(r, c)] =
                            (0..T).map(|i| pm(i, r) * d_o[at(i, c)] as f64).sum::<f64>() as f32;
                        wq[at(r, c)] = (0..T)
                            .map(|j| ds[r * T + j] * k[at(j, c)] as f64)
                            .sum::<f64>() as f32;
                        wk[at(r, c)] = (0..T)
                            .map(|i| ds[i * T + r] * q[at(i, c)] as f64)
                            .sum::<f64>() as f32;
                    }
                }
            }
        }
        for (name, got, want) in [("dq", &g[0], &wq), ("dk", &g[1], &wk), ("dv", &g[2], &wv)] {
            assert!(rel(got, want) < 2e-2, "{name}: {}", rel(got, want));
        }
    }

    #[test]
    fn fast_exp_is_accurate() {
        let mut worst = 0.0f32;
        for i in -8000..=1000 {
            let x = i as f32 * 0.01;
            worst = worst.max(((exp_f32(x) - x.exp()) / x.exp()).abs());
        }
        assert!(worst < 1e-6, "relative error {worst}");
    }
}
