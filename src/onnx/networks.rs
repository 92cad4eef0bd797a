//! The four networks as graph nodes, read from the reference networks' parameters
//! ([`crate::model`]): each turns the input groups into the displacement `[N, 192]` [m].

use candle_core::Tensor;

use super::features::Groups;
use super::graph::Graph;
use crate::model::layers::{Activation, Dense, LAYER_NORM_EPS, LayerNorm, Lstm, Stack};
use crate::model::transformer::positional_encoding;
use crate::model::{InBiLstm, JacMlp, Mlp, Model, ModelKind, Transformer};

/// A parameter's numbers, row-major.
fn values(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

fn dense(g: &mut Graph, x: &str, d: &Dense) -> candle_core::Result<String> {
    let dims = d.kernel.dims().to_vec();
    Ok(g.dense(x, (&dims, values(&d.kernel)?), values(&d.bias)?))
}

fn activation(g: &mut Graph, x: &str, a: Activation) -> String {
    match a {
        Activation::Tanh => g.unary("Tanh", x),
        Activation::Relu => g.unary("Relu", x),
        Activation::None => x.to_string(),
    }
}

fn stack(g: &mut Graph, x: &str, s: &Stack) -> candle_core::Result<String> {
    let mut h = x.to_string();
    let n = s.layers.len();
    for (i, l) in s.layers.iter().enumerate() {
        h = dense(g, &h, l)?;
        if !(s.linear_last && i + 1 == n) {
            h = activation(g, &h, s.act);
        }
    }
    Ok(h)
}

fn layer_norm(g: &mut Graph, x: &str, n: &LayerNorm) -> candle_core::Result<String> {
    Ok(g.layer_norm(
        x,
        values(&n.gamma)?,
        values(&n.beta)?,
        LAYER_NORM_EPS as f32,
    ))
}

/// The displacement `[N, 192]` of `model` from the input groups.
pub fn displacement(g: &mut Graph, model: &Model, x: &Groups) -> candle_core::Result<String> {
    let missing = || candle_core::Error::Msg(format!("{} has no network", model.kind().label()));
    match model.kind() {
        ModelKind::Mlp => mlp(g, model.net_as::<Mlp>().ok_or_else(missing)?, x),
        ModelKind::Jacmlp => jacmlp(g, model.net_as::<JacMlp>().ok_or_else(missing)?, x),
        ModelKind::Transformer => {
            transformer(g, model.net_as::<Transformer>().ok_or_else(missing)?, x)
        }
        ModelKind::Inbilstm => inbilstm(g, model.net_as::<InBiLstm>().ok_or_else(missing)?, x),
        ModelKind::NoMotion => Err(candle_core::Error::Msg(
            "the no-motion baseline has no network to export".into(),
        )),
    }
}

fn mlp(g: &mut Graph, m: &Mlp, x: &Groups) -> candle_core::Result<String> {
    let r0 = dense(g, &x.rot, &m.rot)?;
    let r = g.unary("Tanh", &r0);
    let t0 = dense(g, &x.trans, &m.trans)?;
    let t = g.unary("Tanh", &t0);
    let c0 = dense(g, &x.cable, &m.cable)?;
    let c = g.unary("Tanh", &c0);
    let cat = g.concat(&[&r, &t, &c], 1);
    let h = stack(g, &cat, &m.trunk)?;
    dense(g, &h, &m.head)
}

fn jacmlp(g: &mut Graph, m: &JacMlp, x: &Groups) -> candle_core::Result<String> {
    let rot0 = g.slice(&x.rot, 1, 0, 2 * m.rot_dim as i64);
    let r0 = dense(g, &rot0, &m.rot)?;
    let r = g.unary("Tanh", &r0);
    let t_l0 = g.slice(&x.trans, 1, 0, 3);
    let t0 = dense(g, &t_l0, &m.trans)?;
    let t = g.unary("Tanh", &t0);
    let c0 = dense(g, &x.cable, &m.cable)?;
    let c = g.unary("Tanh", &c0);
    let cat = g.concat(&[&r, &t, &c], 1);
    let h = stack(g, &cat, &m.trunk)?;
    let j = dense(g, &h, &m.head)?;
    // [N, 192, move_dim] x [N, move_dim, 1].
    let j = g.reshape(&j, &[-1, 192, m.move_dim as i64]);
    let mv = g.unsqueeze(&x.move_vec, 2);
    let d = g.matmul(&j, &mv);
    Ok(g.reshape(&d, &[-1, 192]))
}

fn transformer(g: &mut Graph, m: &Transformer, x: &Groups) -> candle_core::Result<String> {
    let d = m.model_dim;
    let ctx_in = g.concat(&[&x.rot, &x.trans], 1);
    let c1 = dense(g, &ctx_in, &m.context1)?;
    let c2 = dense(g, &c1, &m.context2)?;
    let ctx = g.unsqueeze(&c2, 1);
    let cable = g.reshape(&x.cable, &[-1, 64, 3]);
    let e = dense(g, &cable, &m.embed)?;
    let es = g.mul_scalar(&e, (d as f64).sqrt() as f32);
    let pe = g.constant("positions", &[1, 64, d], positional_encoding(64, d));
    let mut h = g.add(&es, &pe);
    for l in &m.layers {
        let a = &l.self_attn;
        let (heads, dk) = (a.heads as i64, a.key_dim as i64);
        let q = dense(g, &h, &a.q)?;
        let kw = g.constant("key", a.k.dims(), values(&a.k)?);
        let k = g.matmul(&h, &kw);
        let v = dense(g, &h, &a.v)?;
        // [N, 64, H dk] -> [N, H, 64, dk] (keys: [N, H, dk, 64]).
        let q4 = g.reshape(&q, &[0, 0, heads, dk]);
        let qh = g.transpose(&q4, &[0, 2, 1, 3]);
        let k4 = g.reshape(&k, &[0, 0, heads, dk]);
        let kt = g.transpose(&k4, &[0, 2, 3, 1]);
        let v4 = g.reshape(&v, &[0, 0, heads, dk]);
        let vh = g.transpose(&v4, &[0, 2, 1, 3]);
        let s0 = g.matmul(&qh, &kt);
        let root = g.scalar("sqrt_key_dim", (dk as f64).sqrt() as f32);
        let s = g.div(&s0, &root);
        let w = g.op("Softmax", &[&s], vec![super::graph::attr_int("axis", -1)]);
        let o4 = g.matmul(&w, &vh);
        let ot = g.transpose(&o4, &[0, 2, 1, 3]);
        let o = g.reshape(&ot, &[0, 0, heads * dk]);
        let att = dense(g, &o, &a.o)?;
        let r1 = g.add(&h, &att);
        h = layer_norm(g, &r1, &l.norm1)?;
        let cv = dense(g, &ctx, &l.cross_value)?;
        let cross = dense(g, &cv, &l.cross_output)?;
        let r2 = g.add(&h, &cross);
        h = layer_norm(g, &r2, &l.norm2)?;
        let f1 = dense(g, &h, &l.ff1)?;
        let f1r = g.unary("Relu", &f1);
        let f2 = dense(g, &f1r, &l.ff2)?;
        let r3 = g.add(&h, &f2);
        h = layer_norm(g, &r3, &l.norm3)?;
    }
    let out = dense(g, &h, &m.head)?;
    Ok(g.reshape(&out, &[-1, 192]))
}

/// One direction's weights in ONNX's gate order (i, o, f, c) from Keras' (i, f, c, o):
/// `[4 units, fan_in]` from a kernel `[fan_in, 4 units]`.
fn onnx_gates(kernel: &[f32], fan_in: usize, units: usize) -> Vec<f32> {
    // ONNX gate g reads Keras gate KERAS[g].
    const KERAS: [usize; 4] = [0, 3, 1, 2];
    let mut out = Vec::with_capacity(4 * units * fan_in);
    for keras in KERAS {
        for j in 0..units {
            for k in 0..fan_in {
                out.push(kernel[k * 4 * units + keras * units + j]);
            }
        }
    }
    out
}

/// A bidirectional LSTM layer with ONNX's `LSTM` over `x` `[T, N, in]` -> `[T, N, 2 units]`
/// (forward then backward units, as the reference concatenates them).
fn bilstm(g: &mut Graph, x: &str, fwd: &Lstm, bwd: &Lstm) -> candle_core::Result<String> {
    let u = fwd.units;
    let fan_in = fwd.kernel.dims()[0];
    let (mut w, mut r, mut b) = (Vec::new(), Vec::new(), Vec::new());
    for l in [fwd, bwd] {
        w.extend(onnx_gates(&values(&l.kernel)?, fan_in, u));
        r.extend(onnx_gates(&values(&l.recurrent)?, u, u));
        // One bias (Keras'), as W's; R's is zero.
        b.extend(onnx_gates(&values(&l.bias)?, 1, u));
        b.extend(std::iter::repeat_n(0.0, 4 * u));
    }
    let w = g.constant("lstm_w", &[2, 4 * u, fan_in], w);
    let r = g.constant("lstm_r", &[2, 4 * u, u], r);
    let b = g.constant("lstm_b", &[2, 8 * u], b);
    let y = g.op_n(
        "LSTM",
        &[x, &w, &r, &b],
        vec![
            super::graph::attr_int("hidden_size", u as i64),
            super::graph::attr_string("direction", "bidirectional"),
        ],
        1,
    );
    // Y: [T, 2, N, u] -> [T, N, 2, u] -> [T, N, 2u].
    let yt = g.transpose(&y[0], &[0, 2, 1, 3]);
    Ok(g.reshape(&yt, &[0, 0, 2 * u as i64]))
}

fn inbilstm(g: &mut Graph, m: &InBiLstm, x: &Groups) -> candle_core::Result<String> {
    let rd = m.rot_dim as i64;
    let r_l0 = g.slice(&x.rot, 1, 0, rd);
    let r_r0 = g.slice(&x.rot, 1, rd, 2 * rd);
    let m_l = g.slice(&x.rot, 1, 2 * rd, 3 * rd);
    let m_r = g.slice(&x.rot, 1, 3 * rd, 4 * rd);
    let left_in = g.concat(&[&r_l0, &m_l, &x.trans], 1);
    let right_in = g.concat(&[&r_r0, &m_r], 1);
    let left0 = stack(g, &left_in, &m.left_move)?;
    let left = g.unsqueeze(&left0, 1);
    let right0 = stack(g, &right_in, &m.right_move)?;
    let right = g.unsqueeze(&right0, 1);
    let e = stack(g, &x.edges, &m.edge_encoder)?;
    let neg = g.unary("Neg", &x.edges);
    let r = stack(g, &neg, &m.edge_encoder)?;
    let n_edges = 63;
    let r_first = g.slice(&r, 1, 0, 1);
    let t_first = g.add(&r_first, &right);
    let r_inner = g.slice(&r, 1, 1, n_edges);
    let e_inner = g.slice(&e, 1, 0, n_edges - 1);
    let t_inner = g.add(&r_inner, &e_inner);
    let e_last = g.slice(&e, 1, n_edges - 1, n_edges);
    let t_last = g.add(&e_last, &left);
    let tokens = g.concat(&[&t_first, &t_inner, &t_last], 1);
    // The LSTM reads time first: [N, 64, l] -> [64, N, l].
    let mut h = g.transpose(&tokens, &[1, 0, 2]);
    for (fwd, bwd) in &m.lstm {
        h = bilstm(g, &h, fwd, bwd)?;
    }
    let h = g.transpose(&h, &[1, 0, 2]);
    let cable = g.reshape(&x.cable, &[-1, 64, 3]);
    let pts = stack(g, &cable, &m.point_encoder)?;
    let cat = g.concat(&[&h, &pts], 2);
    let out = stack(g, &cat, &m.head)?;
    Ok(g.reshape(&out, &[-1, 192]))
}
