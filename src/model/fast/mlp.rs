//! MLP and JacMLP on the fast path (see `model/mlp.rs`, `model/jacmlp.rs` for the networks).

use std::collections::HashMap;

use super::ops::{add_bias, matmul, matmul_packed, tanh_backward, tanh_inplace};
use super::{DenseRef, FastArchitecture, FastNetwork, FlatParams, Inputs, StackCache, StackRef};
use crate::model::ModelError;
use crate::model::layers::Dense;
use crate::model::{JacMlp, Mlp};
use crate::par::{par2, with_column_split};

/// The three tanh embeddings written side by side into one `[B, 3h]` buffer.
#[derive(Debug, Clone)]
struct Embeddings {
    rot: DenseRef,
    trans: DenseRef,
    cable: DenseRef,
}

impl Embeddings {
    fn of(
        idx: &HashMap<String, usize>,
        p: &FlatParams,
        [rot, trans, cable]: [&Dense; 3],
    ) -> Result<Embeddings, ModelError> {
        Ok(Embeddings {
            rot: DenseRef::of(idx, p, rot)?,
            trans: DenseRef::of(idx, p, trans)?,
            cable: DenseRef::of(idx, p, cable)?,
        })
    }

    fn width(&self) -> usize {
        self.rot.fan_out + self.trans.fan_out + self.cable.fan_out
    }

    /// Each embedding reads the first `fan_in` columns of its group (JacMLP's rotation and
    /// translation embeddings see only the current state: `R_l_0`, `R_r_0`, `t_l_0`).
    fn forward(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        let b = x.batch;
        let w = self.width();
        let mut h = vec![0.0; b * w];
        let (h1, h2) = (self.rot.fan_out, self.rot.fan_out + self.trans.fan_out);
        self.rot.forward(p, &x.rot, x.rot_width, b, &mut h, w);
        self.trans.forward(p, &x.trans, 6, b, &mut h[h1..], w);
        self.cable.forward(p, &x.cable, 192, b, &mut h[h2..], w);
        tanh_inplace(&mut h);
        h
    }

    /// `dh` is the gradient of the (activated) embeddings; no input gradients are needed.
    fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        h: &[f32],
        mut dh: Vec<f32>,
    ) {
        let b = x.batch;
        let w = self.width();
        tanh_backward(&mut dh, h);
        let (h1, h2) = (self.rot.fan_out, self.rot.fan_out + self.trans.fan_out);
        self.rot
            .backward(p, g, &x.rot, x.rot_width, b, &dh, w, None);
        self.trans
            .backward(p, g, &x.trans, 6, b, &dh[h1..], w, None);
        self.cable
            .backward(p, g, &x.cable, 192, b, &dh[h2..], w, None);
    }
}

#[derive(Debug, Clone)]
pub struct FastMlp {
    emb: Embeddings,
    trunk: StackRef,
    head: DenseRef,
}

#[derive(Debug, Clone)]
pub struct MlpCache {
    h: Vec<f32>,
    trunk: StackCache,
}

impl FastMlp {
    /// The twin of `m`, reading the parameters `p`.
    pub fn of(
        idx: &HashMap<String, usize>,
        p: &FlatParams,
        m: &Mlp,
    ) -> Result<FastMlp, ModelError> {
        Ok(FastMlp {
            emb: Embeddings::of(idx, p, [&m.rot, &m.trans, &m.cable])?,
            trunk: StackRef::of(idx, p, &m.trunk)?,
            head: DenseRef::of(idx, p, &m.head)?,
        })
    }

    /// What a batch whose samples share one cable needs only once: the first trunk layer's
    /// pre-activation share from the cable embedding of row 0, plus the layer's bias. `None`
    /// without trunk layers.
    fn cable_share(&self, p: &FlatParams, x: &Inputs) -> Option<Vec<f32>> {
        let l1 = self.trunk.layers.first()?;
        let (wrt, wc, n) = (
            self.emb.rot.fan_out + self.emb.trans.fan_out,
            self.emb.cable.fan_out,
            l1.fan_out,
        );
        let mut e = vec![0.0; wc];
        self.emb
            .cable
            .forward(p, &x.cable[..192], 192, 1, &mut e, wc);
        tanh_inplace(&mut e);
        let mut share = vec![0.0; n];
        matmul(
            1,
            n,
            wc,
            &e,
            wc,
            false,
            &p.values[l1.w][wrt * n..],
            n,
            false,
            &mut share,
            n,
            false,
        );
        add_bias(&mut share, 1, n, n, &p.values[l1.b]);
        Some(share)
    }

    /// The forward pass of rows `rows` of a batch whose samples all have the cable `share` was
    /// computed from (the same function as [`FastNetwork::forward`], summed in another order).
    pub(crate) fn forward_rows_shared(
        &self,
        p: &FlatParams,
        x: &Inputs,
        rows: std::ops::Range<usize>,
        share: &[f32],
    ) -> Vec<f32> {
        let b = rows.len();
        let (wr, w) = (
            self.emb.rot.fan_out,
            self.emb.rot.fan_out + self.emb.trans.fan_out,
        );
        let mut h = vec![0.0; b * w];
        self.emb.rot.forward(
            p,
            &x.rot[rows.start * x.rot_width..],
            x.rot_width,
            b,
            &mut h,
            w,
        );
        self.emb
            .trans
            .forward(p, &x.trans[rows.start * 6..], 6, b, &mut h[wr..], w);
        tanh_inplace(&mut h);
        let l1 = &self.trunk.layers[0];
        let n = l1.fan_out;
        let mut y = share.repeat(b);
        // The first w rows of the layer's kernel (and of its bf16 copy, if kept).
        matmul_packed(
            b,
            n,
            w,
            &h,
            w,
            false,
            &p.values[l1.w][..w * n],
            n,
            false,
            p.packed(l1.w).map(|k| &k[..w * n]),
            &mut y,
            n,
            true,
        );
        tanh_inplace(&mut y);
        for l in &self.trunk.layers[1..] {
            let mut next = vec![0.0; b * l.fan_out];
            l.forward(p, &y, l.fan_in, b, &mut next, l.fan_out);
            tanh_inplace(&mut next);
            y = next;
        }
        let mut out = vec![0.0; b * 192];
        self.head.forward(p, &y, self.head.fan_in, b, &mut out, 192);
        out
    }
}

impl FastArchitecture for FastMlp {
    /// There is a trunk layer to share.
    fn shares_state(&self) -> bool {
        !self.trunk.layers.is_empty()
    }

    fn shared_part(&self, p: &FlatParams, x: &Inputs) -> Option<Vec<f32>> {
        self.cable_share(p, x)
    }

    fn forward_shared(
        &self,
        p: &FlatParams,
        x: &Inputs,
        share: &[f32],
        threads: usize,
    ) -> Option<Vec<f32>> {
        Some(if x.batch == 1 {
            with_column_split(|| self.forward_rows_shared(p, x, 0..1, share))
        } else if threads >= 2 {
            // Two halves, the second on the helper thread (it spins between CEM's calls,
            // which rayon's pool does not).
            let half = x.batch / 2;
            let (mut a, mut b) = (Vec::new(), Vec::new());
            with_column_split(|| {
                par2(
                    || a = self.forward_rows_shared(p, x, 0..half, share),
                    || b = self.forward_rows_shared(p, x, half..x.batch, share),
                )
            });
            a.extend(b);
            a
        } else {
            self.forward_rows_shared(p, x, 0..x.batch, share)
        })
    }

    fn halves_population(&self) -> bool {
        true
    }

    fn uses_helper_only(&self) -> bool {
        true
    }
}

impl FastNetwork for FastMlp {
    type Cache = MlpCache;

    fn forward(&self, p: &FlatParams, x: &Inputs) -> (Vec<f32>, MlpCache) {
        let b = x.batch;
        let h = self.emb.forward(p, x);
        let trunk = self.trunk.forward(p, &h, self.emb.width(), b);
        let last = trunk.outs.last().map(|v| &v[..]).unwrap_or(&h);
        let mut out = vec![0.0; b * 192];
        self.head
            .forward(p, last, self.head.fan_in, b, &mut out, 192);
        (out, MlpCache { h, trunk })
    }

    fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        c: &MlpCache,
        dout: Vec<f32>,
    ) {
        let b = x.batch;
        let last = c.trunk.outs.last().map(|v| &v[..]).unwrap_or(&c.h);
        let mut dlast = vec![0.0; b * self.head.fan_in];
        self.head.backward(
            p,
            g,
            last,
            self.head.fan_in,
            b,
            &dout,
            192,
            Some((&mut dlast, self.head.fan_in)),
        );
        let dh = self
            .trunk
            .backward(p, g, &c.trunk, &c.h, self.emb.width(), b, dlast, true)
            .unwrap_or_default();
        self.emb.backward(p, g, x, &c.h, dh);
    }
}

/// JacMLP: embeddings of the current state only, a Jacobian head, displacement = J a.
#[derive(Debug, Clone)]
pub struct FastJacMlp {
    emb: Embeddings,
    trunk: StackRef,
    head: DenseRef,
    move_dim: usize,
}

#[derive(Debug, Clone)]
pub struct JacCache {
    h: Vec<f32>,
    trunk: StackCache,
}

impl FastJacMlp {
    /// The twin of `m`, reading the parameters `p`.
    pub fn of(
        idx: &HashMap<String, usize>,
        p: &FlatParams,
        m: &JacMlp,
    ) -> Result<FastJacMlp, ModelError> {
        Ok(FastJacMlp {
            emb: Embeddings::of(idx, p, [&m.rot, &m.trans, &m.cable])?,
            trunk: StackRef::of(idx, p, &m.trunk)?,
            head: DenseRef::of(idx, p, &m.head)?,
            move_dim: m.move_dim,
        })
    }

    /// The Jacobian `[192, m]` of row 0: it depends only on the current state, so a batch
    /// whose samples share it needs it once.
    fn jacobian_of_row0(&self, p: &FlatParams, x: &Inputs) -> Vec<f32> {
        let x0 = x.slice(0, 1);
        let h = self.emb.forward(p, &x0);
        let trunk = self.trunk.forward(p, &h, self.emb.width(), 1);
        let last = trunk.outs.last().map(|v| &v[..]).unwrap_or(&h);
        let mut jac = vec![0.0; 192 * self.move_dim];
        self.head
            .forward(p, last, self.head.fan_in, 1, &mut jac, 192 * self.move_dim);
        jac
    }

    /// Displacements `J a` of every sample's move with the shared Jacobian.
    fn apply_jacobian(&self, x: &Inputs, jac: &[f32]) -> Vec<f32> {
        let m = self.move_dim;
        let mut out = vec![0.0; x.batch * 192];
        matmul(
            x.batch,
            192,
            m,
            &x.move_vec,
            m,
            false,
            jac,
            m,
            true,
            &mut out,
            192,
            false,
        );
        out
    }
}

impl FastArchitecture for FastJacMlp {
    fn shares_state(&self) -> bool {
        true
    }

    fn shared_part(&self, p: &FlatParams, x: &Inputs) -> Option<Vec<f32>> {
        Some(with_column_split(|| self.jacobian_of_row0(p, x)))
    }

    fn forward_shared(
        &self,
        _p: &FlatParams,
        x: &Inputs,
        jac: &[f32],
        _threads: usize,
    ) -> Option<Vec<f32>> {
        Some(self.apply_jacobian(x, jac))
    }

    fn uses_helper_only(&self) -> bool {
        true
    }
}

impl FastNetwork for FastJacMlp {
    type Cache = JacCache;

    fn forward(&self, p: &FlatParams, x: &Inputs) -> (Vec<f32>, JacCache) {
        let b = x.batch;
        let m = self.move_dim;
        let h = self.emb.forward(p, x);
        let trunk = self.trunk.forward(p, &h, self.emb.width(), b);
        let last = trunk.outs.last().map(|v| &v[..]).unwrap_or(&h);
        let mut jac = vec![0.0; b * 192 * m];
        self.head
            .forward(p, last, self.head.fan_in, b, &mut jac, 192 * m);
        let mut out = vec![0.0; b * 192];
        for s in 0..b {
            // [192 x m] times [m]
            matmul(
                192,
                1,
                m,
                &jac[s * 192 * m..],
                m,
                false,
                &x.move_vec[s * m..],
                1,
                false,
                &mut out[s * 192..],
                1,
                false,
            );
        }
        (out, JacCache { h, trunk })
    }

    fn backward(
        &self,
        p: &FlatParams,
        g: &mut FlatParams,
        x: &Inputs,
        c: &JacCache,
        dout: Vec<f32>,
    ) {
        let b = x.batch;
        let m = self.move_dim;
        // dJ[s, i, j] = dout[s, i] a[s, j]
        let mut djac = vec![0.0; b * 192 * m];
        for s in 0..b {
            for i in 0..192 {
                let d = dout[s * 192 + i];
                let row = &mut djac[(s * 192 + i) * m..(s * 192 + i + 1) * m];
                for (r, a) in row.iter_mut().zip(&x.move_vec[s * m..(s + 1) * m]) {
                    *r = d * a;
                }
            }
        }
        let last = c.trunk.outs.last().map(|v| &v[..]).unwrap_or(&c.h);
        let mut dlast = vec![0.0; b * self.head.fan_in];
        self.head.backward(
            p,
            g,
            last,
            self.head.fan_in,
            b,
            &djac,
            192 * m,
            Some((&mut dlast, self.head.fan_in)),
        );
        let dh = self
            .trunk
            .backward(p, g, &c.trunk, &c.h, self.emb.width(), b, dlast, true)
            .unwrap_or_default();
        self.emb.backward(p, g, x, &c.h, dh);
    }
}
