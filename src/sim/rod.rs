//! A discrete elastic rod (Bergou, Wardetzky, Robinson, Audoly, Grinspun, "Discrete Elastic
//! Rods", SIGGRAPH 2008) solved for quasi-static equilibrium.
//!
//! Unknowns: nodes `x_0 .. x_n` and one twist angle `theta_j` per edge, measured from a
//! reference frame `(a1_j, a2_j, t_j)` that is parallel-transported in time from the previous
//! equilibrium. Material frame: `m1 = cos(theta) a1 + sin(theta) a2`, `m2 = t x m1`.
//!
//! Energy = stretching + bending (with a rest curvature that plasticity changes) + twisting +
//! gravity (+ an optional end moment, for tests). The bending and twisting energy of an
//! interior node is one generic function of the node's two edges and two twist angles,
//! evaluated in `f64` for the energy and in [`D2`] for its exact gradient and Hessian.
//!
//! Equilibrium: Newton's method on the free unknowns with the banded Hessian (nodes and angles
//! interleaved, bandwidth 10), Levenberg-Marquardt shifts where it is not positive definite,
//! and a backtracking (Armijo) line search on the total energy, so the energy never increases.
//! Converged means the largest residual force and torque on free unknowns are below their
//! tolerances; anything else is an error carrying the numbers.

use nalgebra::{Unit, Vector3};
use serde::{Deserialize, Serialize};

use super::banded::BandMatrix;
use super::dual::{D2, Scalar, V3};

/// Physical and numerical parameters of a rod (SI units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RodParams {
    /// Rest length [m].
    pub length: f64,
    /// Number of edges.
    pub edges: usize,
    /// Bending stiffness EI [N m^2].
    pub bending_stiffness: f64,
    /// Twisting stiffness GJ [N m^2].
    pub twisting_stiffness: f64,
    /// Stretching stiffness EA [N].
    pub stretching_stiffness: f64,
    /// Mass per length [kg/m].
    pub linear_density: f64,
    /// Gravitational acceleration [m/s^2] in the world frame.
    pub gravity: [f64; 3],
    /// Plastic yield: the elastic part of the curvature cannot exceed this [1/m]; None for a
    /// purely elastic rod.
    pub yield_curvature: Option<f64>,
    /// Share of the curvature beyond yield that stays elastic, in [0, 1]: 0 = perfectly
    /// plastic flow, 1 = no plasticity.
    pub hardening: f64,
}

/// How one end of the rod is held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum End {
    /// Position and orientation fixed (a gripper): the end node, its neighbour at one edge
    /// length along `direction` (into the rod), and the end edge's material frame, whose `m1`
    /// is `material` projected perpendicular to `direction`.
    Clamped { position: Vector3<f64>, direction: Unit<Vector3<f64>>, material: Vector3<f64> },
    /// Only the end node's position is fixed.
    Pinned { position: Vector3<f64> },
    Free,
}

/// A constant moment on the last edge about `axis`, turning it from `reference` towards
/// `axis x reference` (potential `-M * angle`). For closed-form tests of pure bending.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndMoment {
    pub axis: Unit<Vector3<f64>>,
    pub reference: Unit<Vector3<f64>>,
    /// [N m]
    pub magnitude: f64,
}

/// Energy terms [J].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Energy {
    pub stretching: f64,
    pub bending: f64,
    pub twisting: f64,
    pub gravity: f64,
    pub external: f64,
}

impl Energy {
    pub fn total(&self) -> f64 {
        self.stretching + self.bending + self.twisting + self.gravity + self.external
    }
    fn scale(&self) -> f64 {
        self.stretching.abs() + self.bending.abs() + self.twisting.abs() + self.gravity.abs() + self.external.abs()
    }
}

/// Newton solver settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveOptions {
    /// Largest residual force on a free node at convergence [N].
    pub force_tolerance: f64,
    /// Largest residual torque on a free twist angle at convergence [N m].
    pub torque_tolerance: f64,
    pub max_iterations: usize,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions { force_tolerance: 1e-6, torque_tolerance: 1e-8, max_iterations: 200 }
    }
}

/// What a converged solve reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveReport {
    pub iterations: usize,
    pub energy: Energy,
    pub max_force: f64,
    pub max_torque: f64,
    /// Total energy after each accepted Newton step (never increasing), starting before the
    /// first step.
    pub energy_history: Vec<f64>,
}

/// Failure to reach equilibrium, with the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    #[error(
        "no equilibrium after {iterations} Newton iterations: largest residual force {max_force:.3e} N \
         (tolerance {force_tolerance:.1e}), torque {max_torque:.3e} N m (tolerance {torque_tolerance:.1e}), \
         energy {energy:.6e} J"
    )]
    NotConverged {
        iterations: usize,
        max_force: f64,
        max_torque: f64,
        force_tolerance: f64,
        torque_tolerance: f64,
        energy: f64,
    },
    #[error("the rod state became non-finite (a degenerate edge)")]
    NonFinite,
}

/// Per-node constants of the bending/twisting stencil.
#[derive(Debug, Clone, Copy)]
struct NodeConsts {
    te0: Vector3<f64>,
    a1e0: Vector3<f64>,
    tf0: Vector3<f64>,
    a1f0: Vector3<f64>,
    ref_twist0: f64,
    kappa_bar: [f64; 2],
    voronoi: f64,
    ei: f64,
    gj: f64,
}

/// Parallel transport of `w` by the rotation taking unit `u` to unit `v` about `u x v`:
/// `R w = c w + k x w + k (k . w) / (1 + c)`, `k = u x v`, `c = u . v`.
fn transport<S: Scalar>(u: &V3<S>, v: &V3<S>, w: &V3<S>) -> V3<S> {
    let k = u.cross(v);
    let c = u.dot(v);
    let kw = k.dot(w);
    w.scale(c).add(&k.cross(w)).add(&k.scale(kw / (c + 1.0)))
}

/// Material curvature `(kappa1, kappa2)` and reference twist of one interior node, from its
/// two edges and their twist angles (the generic stencil).
fn node_geometry<S: Scalar>(e: &V3<S>, f: &V3<S>, th_e: S, th_f: S, c: &NodeConsts) -> (S, S, S) {
    let te = e.scale(S::cst(1.0) / e.norm());
    let tf = f.scale(S::cst(1.0) / f.norm());
    let a1e = transport(&V3::cst(&c.te0), &te, &V3::cst(&c.a1e0));
    let a1f = transport(&V3::cst(&c.tf0), &tf, &V3::cst(&c.a1f0));
    let a2e = te.cross(&a1e);
    let a2f = tf.cross(&a1f);
    let (se, ce) = (th_e.sin(), th_e.cos());
    let (sf, cf) = (th_f.sin(), th_f.cos());
    let m1e = a1e.scale(ce).add(&a2e.scale(se));
    let m2e = a2e.scale(ce).sub(&a1e.scale(se));
    let m1f = a1f.scale(cf).add(&a2f.scale(sf));
    let m2f = a2f.scale(cf).sub(&a1f.scale(sf));
    // Curvature binormal kb = 2 te x tf / (1 + te . tf), in the mean material frame.
    let kb = te.cross(&tf).scale(S::cst(2.0) / (te.dot(&tf) + 1.0));
    let k1 = kb.dot(&m2e.add(&m2f)) * 0.5;
    let k2 = -(kb.dot(&m1e.add(&m1f)) * 0.5);
    // Reference twist: angle from a1e, transported along the curve to edge f, to a1f; the
    // 2 pi branch continues the previous value.
    let u = transport(&te, &tf, &a1e);
    let raw = u.cross(&a1f).dot(&tf).atan2(u.dot(&a1f));
    let two_pi = 2.0 * std::f64::consts::PI;
    let wrap = ((c.ref_twist0 - raw.re()) / two_pi).round() * two_pi;
    (k1, k2, raw + wrap)
}

/// Bending and twisting energy of one interior node: `EI/(2l) |kappa - kappa_bar|^2` and
/// `GJ/(2l) m^2` with twist `m = theta_f - theta_e + reference twist`.
fn node_energy<S: Scalar>(e: &V3<S>, f: &V3<S>, th_e: S, th_f: S, c: &NodeConsts) -> (S, S) {
    let (k1, k2, mref) = node_geometry(e, f, th_e, th_f, c);
    let d1 = k1 - c.kappa_bar[0];
    let d2 = k2 - c.kappa_bar[1];
    let bend = (d1 * d1 + d2 * d2) * (c.ei / (2.0 * c.voronoi));
    let m = th_f - th_e + mref;
    let twist = m * m * (c.gj / (2.0 * c.voronoi));
    (bend, twist)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hessian {
    None,
    Exact,
    Newton,
}

/// Discrete elastic rod with its boundary conditions and plastic state.
#[derive(Debug, Clone)]
pub struct Rod {
    pub params: RodParams,
    rest_edge: f64,
    x: Vec<Vector3<f64>>,
    theta: Vec<f64>,
    ref_t: Vec<Vector3<f64>>,
    ref_a1: Vec<Vector3<f64>>,
    ref_twist: Vec<f64>,
    rest_kappa: Vec<[f64; 2]>,
    start: End,
    end: End,
    moment: Option<EndMoment>,
}

/// Any unit vector perpendicular to unit `t`.
fn perpendicular(t: &Vector3<f64>) -> Vector3<f64> {
    let trial = if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    (trial - t * t.dot(&trial)).normalize()
}

fn wrap_to_near(angle: f64, near: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    angle + ((near - angle) / two_pi).round() * two_pi
}

impl Rod {
    /// A rod through `points` (`edges + 1` of them) at rest when straight, with zero twist:
    /// reference frames are space-parallel along the polyline starting from `a1` (projected).
    pub fn from_polyline(params: RodParams, points: Vec<Vector3<f64>>, a1: Vector3<f64>) -> Rod {
        let n = params.edges;
        assert_eq!(points.len(), n + 1, "a rod of {n} edges needs {} points", n + 1);
        let rest_edge = params.length / n as f64;
        let ref_t: Vec<Vector3<f64>> = points.windows(2).map(|w| (w[1] - w[0]).normalize()).collect();
        let mut ref_a1 = Vec::with_capacity(n);
        let t0 = ref_t[0];
        let mut a = a1 - t0 * t0.dot(&a1);
        a = if a.norm() > 1e-9 { a.normalize() } else { perpendicular(&t0) };
        ref_a1.push(a);
        for j in 1..n {
            let prev = ref_a1[j - 1];
            let moved = transport(&V3::<f64>::cst(&ref_t[j - 1]), &V3::cst(&ref_t[j]), &V3::cst(&prev)).re();
            ref_a1.push((moved - ref_t[j] * ref_t[j].dot(&moved)).normalize());
        }
        Rod {
            rest_edge,
            x: points,
            theta: vec![0.0; n],
            ref_t,
            ref_a1,
            ref_twist: vec![0.0; n + 1],
            rest_kappa: vec![[0.0; 2]; n + 1],
            start: End::Free,
            end: End::Free,
            moment: None,
            params,
        }
    }

    /// A straight rod from `origin` along `direction`.
    pub fn straight(params: RodParams, origin: Vector3<f64>, direction: Unit<Vector3<f64>>, a1: Vector3<f64>) -> Rod {
        let n = params.edges;
        let l = params.length / n as f64;
        let pts = (0..=n).map(|i| origin + direction.into_inner() * (l * i as f64)).collect();
        Rod::from_polyline(params, pts, a1)
    }

    pub fn nodes(&self) -> &[Vector3<f64>] {
        &self.x
    }

    pub fn twist_angles(&self) -> &[f64] {
        &self.theta
    }

    pub fn rest_edge_length(&self) -> f64 {
        self.rest_edge
    }

    pub fn rest_curvature(&self) -> &[[f64; 2]] {
        &self.rest_kappa
    }

    /// Sets both ends' conditions; clamped ends move their nodes and set their twist at once.
    pub fn set_ends(&mut self, start: End, end: End) {
        self.start = start;
        self.end = end;
        self.apply_ends();
    }

    pub fn set_end_moment(&mut self, m: Option<EndMoment>) {
        self.moment = m;
    }

    /// Moves nodes by `dx` (a predictor before a solve); `dx.len() == nodes().len()`.
    pub fn displace(&mut self, dx: &[Vector3<f64>]) {
        for (x, d) in self.x.iter_mut().zip(dx) {
            *x += d;
        }
        self.apply_ends();
    }

    fn n(&self) -> usize {
        self.params.edges
    }

    fn dofs(&self) -> usize {
        4 * self.n() + 3
    }

    fn voronoi(&self, i: usize) -> f64 {
        if i == 0 || i == self.n() { 0.5 * self.rest_edge } else { self.rest_edge }
    }

    /// Sets the clamped nodes and the clamped edges' frames and twist angles.
    fn apply_ends(&mut self) {
        let n = self.n();
        let l = self.rest_edge;
        match self.start {
            End::Clamped { position, direction, material } => {
                self.x[0] = position;
                self.x[1] = position + direction.into_inner() * l;
                self.clamp_edge_frame(0, direction.into_inner(), material);
            }
            End::Pinned { position } => self.x[0] = position,
            End::Free => {}
        }
        match self.end {
            End::Clamped { position, direction, material } => {
                self.x[n] = position;
                self.x[n - 1] = position + direction.into_inner() * l;
                self.clamp_edge_frame(n - 1, -direction.into_inner(), material);
            }
            End::Pinned { position } => self.x[n] = position,
            End::Free => {}
        }
    }

    /// Transports the reference frame of edge `j` to tangent `t` and sets `theta_j` so that
    /// `m1` points along `material` (projected), continuing from the previous angle.
    fn clamp_edge_frame(&mut self, j: usize, t: Vector3<f64>, material: Vector3<f64>) {
        let a1 = transport(&V3::<f64>::cst(&self.ref_t[j]), &V3::cst(&t), &V3::cst(&self.ref_a1[j])).re();
        let a1 = (a1 - t * t.dot(&a1)).normalize();
        self.ref_t[j] = t;
        self.ref_a1[j] = a1;
        let m = material - t * t.dot(&material);
        let m = if m.norm() > 1e-12 { m.normalize() } else { a1 };
        let angle = a1.cross(&m).dot(&t).atan2(a1.dot(&m));
        self.theta[j] = wrap_to_near(angle, self.theta[j]);
    }

    fn node_consts(&self, i: usize) -> NodeConsts {
        NodeConsts {
            te0: self.ref_t[i - 1],
            a1e0: self.ref_a1[i - 1],
            tf0: self.ref_t[i],
            a1f0: self.ref_a1[i],
            ref_twist0: self.ref_twist[i],
            kappa_bar: self.rest_kappa[i],
            voronoi: self.voronoi(i),
            ei: self.params.bending_stiffness,
            gj: self.params.twisting_stiffness,
        }
    }

    /// Which unknowns the ends hold fixed.
    fn fixed_mask(&self) -> Vec<bool> {
        let n = self.n();
        let mut fixed = vec![false; self.dofs()];
        let fix_node = |k: usize, fixed: &mut Vec<bool>| (0..3).for_each(|c| fixed[4 * k + c] = true);
        match self.start {
            End::Clamped { .. } => {
                fix_node(0, &mut fixed);
                fix_node(1, &mut fixed);
                fixed[3] = true;
            }
            End::Pinned { .. } => fix_node(0, &mut fixed),
            End::Free => {}
        }
        match self.end {
            End::Clamped { .. } => {
                fix_node(n, &mut fixed);
                fix_node(n - 1, &mut fixed);
                fixed[4 * (n - 1) + 3] = true;
            }
            End::Pinned { .. } => fix_node(n, &mut fixed),
            End::Free => {}
        }
        // With no clamp the rod may spin about itself at no cost: fix that gauge.
        let clamped = |e: &End| matches!(e, End::Clamped { .. });
        if !clamped(&self.start) && !clamped(&self.end) {
            fixed[3] = true;
        }
        fixed
    }

    fn gravity(&self) -> Vector3<f64> {
        Vector3::from(self.params.gravity)
    }

    /// Energy of the configuration `(x, theta)` with this rod's reference frames.
    fn energy_of(&self, x: &[Vector3<f64>], theta: &[f64]) -> Energy {
        let n = self.n();
        let p = &self.params;
        let mut en = Energy::default();
        for j in 0..n {
            let strain = (x[j + 1] - x[j]).norm() / self.rest_edge - 1.0;
            en.stretching += 0.5 * p.stretching_stiffness * self.rest_edge * strain * strain;
        }
        for i in 1..n {
            let c = self.node_consts(i);
            let e = V3::<f64>::cst(&(x[i] - x[i - 1]));
            let f = V3::<f64>::cst(&(x[i + 1] - x[i]));
            let (b, t) = node_energy(&e, &f, theta[i - 1], theta[i], &c);
            en.bending += b;
            en.twisting += t;
        }
        let g = self.gravity();
        for (k, xk) in x.iter().enumerate() {
            en.gravity -= p.linear_density * self.voronoi(k) * g.dot(xk);
        }
        if let Some(m) = &self.moment {
            let t = (x[n] - x[n - 1]).normalize();
            let b = m.axis.cross(&m.reference);
            en.external -= m.magnitude * t.dot(&b).atan2(t.dot(&m.reference));
        }
        en
    }

    /// Current energy terms.
    pub fn energy(&self) -> Energy {
        self.energy_of(&self.x, &self.theta)
    }

    /// Energy, gradient over all unknowns (interleaved `x_k, theta_k`), and the banded
    /// Hessian. Fixed unknowns are left in; callers mask them.
    ///
    /// `Hessian::Newton` drops the negative transverse stretching term of compressed edges
    /// (`EA strain / |e| (I - t t^T)` with strain < 0): a compressed string is unstable on its
    /// own, and that term alone makes the Hessian of a slack, floppy rod indefinite. At an
    /// equilibrium under tension the two Hessians are the same.
    fn assemble(&self, hessian: Hessian) -> (Energy, Vec<f64>, Option<BandMatrix>) {
        let want_hessian = hessian != Hessian::None;
        let n = self.n();
        let p = &self.params;
        let mut g = vec![0.0; self.dofs()];
        let mut h = want_hessian.then(|| BandMatrix::zeros(self.dofs(), 10));
        let mut en = Energy::default();
        // Stretching, per edge, analytic.
        for j in 0..n {
            let e = self.x[j + 1] - self.x[j];
            let len = e.norm();
            let t = e / len;
            let strain = len / self.rest_edge - 1.0;
            en.stretching += 0.5 * p.stretching_stiffness * self.rest_edge * strain * strain;
            let force = t * (p.stretching_stiffness * strain);
            for c in 0..3 {
                g[4 * j + c] -= force[c];
                g[4 * (j + 1) + c] += force[c];
            }
            if let Some(h) = h.as_mut() {
                // d2E/de2 = EA/l t t^T + EA strain / |e| (I - t t^T)
                let a = p.stretching_stiffness / self.rest_edge;
                let b = p.stretching_stiffness * strain / len;
                let b = if hessian == Hessian::Newton { b.max(0.0) } else { b };
                for r in 0..3 {
                    for c in 0..3 {
                        let id = if r == c { 1.0 } else { 0.0 };
                        let v = a * t[r] * t[c] + b * (id - t[r] * t[c]);
                        let (jr, jc, kr, kc) = (4 * j + r, 4 * j + c, 4 * (j + 1) + r, 4 * (j + 1) + c);
                        if jr >= jc {
                            h.add(jr, jc, v);
                        }
                        if kr >= kc {
                            h.add(kr, kc, v);
                        }
                        h.add(kr, jc, -v);
                    }
                }
            }
        }
        // Bending and twisting, per interior node, by automatic differentiation.
        for i in 1..n {
            let c = self.node_consts(i);
            let ev = self.x[i] - self.x[i - 1];
            let fv = self.x[i + 1] - self.x[i];
            let e = V3([D2::<8>::var(ev.x, 0), D2::var(ev.y, 1), D2::var(ev.z, 2)]);
            let f = V3([D2::<8>::var(fv.x, 3), D2::var(fv.y, 4), D2::var(fv.z, 5)]);
            let (b, t) = node_energy(&e, &f, D2::var(self.theta[i - 1], 6), D2::var(self.theta[i], 7), &c);
            en.bending += b.v;
            en.twisting += t.v;
            let s = b + t;
            // Local unknowns: x_{i-1} (3), theta_{i-1}, x_i (3), theta_i, x_{i+1} (3), starting
            // at 4 (i - 1). Each is a linear combination of the reduced variables (e, f, th).
            let base = 4 * (i - 1);
            let mut bt = [[0.0f64; 8]; 11]; // d(reduced)/d(local)
            for c3 in 0..3 {
                bt[c3][c3] = -1.0;
                bt[4 + c3][c3] = 1.0;
                bt[4 + c3][3 + c3] = -1.0;
                bt[8 + c3][3 + c3] = 1.0;
            }
            bt[3][6] = 1.0;
            bt[7][7] = 1.0;
            for (l, row) in bt.iter().enumerate() {
                let gl: f64 = row.iter().zip(&s.g).map(|(a, b)| a * b).sum();
                g[base + l] += gl;
            }
            if let Some(h) = h.as_mut() {
                // H_local = B^T H8 B, with B^T = bt (11 x 8).
                let mut tmp = [[0.0f64; 8]; 11];
                for l in 0..11 {
                    for q in 0..8 {
                        let mut acc = 0.0;
                        for r in 0..8 {
                            acc += bt[l][r] * s.h[r][q];
                        }
                        tmp[l][q] = acc;
                    }
                }
                for l in 0..11 {
                    for m in 0..=l {
                        let mut acc = 0.0;
                        for q in 0..8 {
                            acc += tmp[l][q] * bt[m][q];
                        }
                        if acc != 0.0 {
                            h.add(base + l, base + m, acc);
                        }
                    }
                }
            }
        }
        // Gravity, linear.
        let gr = self.gravity();
        for k in 0..=n {
            let m = p.linear_density * self.voronoi(k);
            en.gravity -= m * gr.dot(&self.x[k]);
            for c in 0..3 {
                g[4 * k + c] -= m * gr[c];
            }
        }
        // End moment on the last edge, by automatic differentiation.
        if let Some(mo) = &self.moment {
            let ev = self.x[n] - self.x[n - 1];
            let e = V3([D2::<3>::var(ev.x, 0), D2::var(ev.y, 1), D2::var(ev.z, 2)]);
            let t = e.scale(D2::cst(1.0) / e.norm());
            let bref = mo.axis.cross(&mo.reference);
            let angle = t.dot(&V3::cst(&bref)).atan2(t.dot(&V3::cst(&mo.reference.into_inner())));
            let ext = angle * (-mo.magnitude);
            en.external += ext.v;
            let (a, b) = (4 * (n - 1), 4 * n);
            for c in 0..3 {
                g[a + c] -= ext.g[c];
                g[b + c] += ext.g[c];
            }
            if let Some(h) = h.as_mut() {
                for r in 0..3 {
                    for c in 0..3 {
                        let v = ext.h[r][c];
                        if r >= c {
                            h.add(a + r, a + c, v);
                            h.add(b + r, b + c, v);
                        }
                        h.add(b + r, a + c, -v);
                    }
                }
            }
        }
        (en, g, h)
    }

    /// Gradient of the total energy over all unknowns (for tests and diagnostics).
    pub fn gradient(&self) -> Vec<f64> {
        self.assemble(Hessian::None).1
    }

    /// Dense Hessian (for tests).
    pub fn hessian_dense(&self) -> Vec<Vec<f64>> {
        let h = self.assemble(Hessian::Exact).2.unwrap_or_else(|| BandMatrix::zeros(self.dofs(), 10));
        (0..self.dofs()).map(|i| (0..self.dofs()).map(|j| h.get(i, j)).collect()).collect()
    }

    /// The unknowns as one vector (interleaved `x_k, theta_k`).
    pub fn unknowns(&self) -> Vec<f64> {
        let mut q = vec![0.0; self.dofs()];
        for (k, x) in self.x.iter().enumerate() {
            q[4 * k..4 * k + 3].copy_from_slice(x.as_slice());
        }
        for (j, t) in self.theta.iter().enumerate() {
            q[4 * j + 3] = *t;
        }
        q
    }

    fn split(&self, q: &[f64]) -> (Vec<Vector3<f64>>, Vec<f64>) {
        let n = self.n();
        let x = (0..=n).map(|k| Vector3::new(q[4 * k], q[4 * k + 1], q[4 * k + 2])).collect();
        let th = (0..n).map(|j| q[4 * j + 3]).collect();
        (x, th)
    }

    /// Sets the unknowns from one vector (interleaved `x_k, theta_k`), keeping the reference
    /// frames: the inverse of [`Rod::unknowns`].
    pub fn set_unknowns(&mut self, q: &[f64]) {
        let (x, th) = self.split(q);
        self.x = x;
        self.theta = th;
    }

    /// Total energy at unknowns `q` with the current reference frames (for tests).
    pub fn energy_at(&self, q: &[f64]) -> f64 {
        let (x, th) = self.split(q);
        self.energy_of(&x, &th).total()
    }

    fn residuals(&self, g: &[f64], fixed: &[bool]) -> (f64, f64) {
        let (mut f, mut t) = (0.0f64, 0.0f64);
        for (i, v) in g.iter().enumerate() {
            if fixed[i] {
                continue;
            }
            if i % 4 == 3 { t = t.max(v.abs()) } else { f = f.max(v.abs()) }
        }
        (f, t)
    }

    /// Newton's method to equilibrium from the current state. On success the reference
    /// frames are moved to the new configuration; on failure the state is left where the
    /// iteration stopped.
    pub fn solve(&mut self, opts: &SolveOptions) -> Result<SolveReport, SolveError> {
        self.apply_ends();
        let fixed = self.fixed_mask();
        let nd = self.dofs();
        let mut lambda = 0.0f64;
        let mut history = Vec::new();
        let mut last = (f64::INFINITY, f64::INFINITY, 0.0);
        for iter in 0..=opts.max_iterations {
            let (en, mut g, h) = self.assemble(Hessian::Newton);
            let mut h = h.unwrap_or_else(|| BandMatrix::zeros(nd, 10));
            let total = en.total();
            if !total.is_finite() {
                return Err(SolveError::NonFinite);
            }
            if history.is_empty() {
                history.push(total);
            }
            let (fmax, tmax) = self.residuals(&g, &fixed);
            last = (fmax, tmax, total);
            if fmax <= opts.force_tolerance && tmax <= opts.torque_tolerance {
                self.rebase();
                return Ok(SolveReport { iterations: iter, energy: en, max_force: fmax, max_torque: tmax, energy_history: history });
            }
            if iter == opts.max_iterations {
                break;
            }
            for (i, fx) in fixed.iter().enumerate() {
                if *fx {
                    h.fix(i);
                    g[i] = 0.0;
                }
            }
            let diag: Vec<f64> = h.diagonal().iter().map(|d| d.abs().max(1e-12)).collect();
            let q0 = self.unknowns();
            let slope_scale = en.scale();
            let mut accepted = false;
            for _attempt in 0..40 {
                let shift: Vec<f64> = diag.iter().zip(&fixed).map(|(d, f)| if *f { 0.0 } else { lambda * d }).collect();
                let Some(chol) = h.cholesky_shifted(&shift) else {
                    lambda = if lambda == 0.0 { 1e-8 } else { lambda * 10.0 };
                    continue;
                };
                let neg: Vec<f64> = g.iter().map(|v| -v).collect();
                let d = chol.solve(&neg);
                let slope: f64 = d.iter().zip(&g).map(|(a, b)| a * b).sum();
                // Backtracking line search; a tiny allowance absorbs round-off in E.
                let round_off = 64.0 * f64::EPSILON * slope_scale;
                let mut alpha = 1.0;
                while alpha > 1e-10 {
                    let q: Vec<f64> = q0.iter().zip(&d).map(|(a, b)| a + alpha * b).collect();
                    let e_try = self.energy_at(&q);
                    if e_try.is_finite() && e_try <= total + 1e-4 * alpha * slope + round_off && e_try <= total + round_off {
                        let (x, th) = self.split(&q);
                        self.x = x;
                        self.theta = th;
                        history.push(e_try);
                        accepted = true;
                        break;
                    }
                    alpha *= 0.5;
                }
                if accepted {
                    if std::env::var("DLO_DEBUG_SOLVE").is_ok() { eprintln!("iter {iter} E {total:.12e} f {fmax:.3e} t {tmax:.3e} lambda {lambda:.1e} alpha {alpha}"); }
                    if alpha == 1.0 {
                        lambda = if lambda < 1e-7 { 0.0 } else { lambda * 0.1 };
                    }
                    break;
                }
                lambda = if lambda == 0.0 { 1e-8 } else { lambda * 10.0 };
                if lambda > 1e12 {
                    break;
                }
            }
            if !accepted {
                break;
            }
        }
        Err(SolveError::NotConverged {
            iterations: opts.max_iterations,
            max_force: last.0,
            max_torque: last.1,
            force_tolerance: opts.force_tolerance,
            torque_tolerance: opts.torque_tolerance,
            energy: last.2,
        })
    }

    /// Moves the reference frames to the current tangents (time-parallel transport) and
    /// stores the current reference twists. The energy is unchanged.
    fn rebase(&mut self) {
        let n = self.n();
        let twists: Vec<f64> = (1..n).map(|i| self.node_state(i).2).collect();
        for j in 0..n {
            let t = (self.x[j + 1] - self.x[j]).normalize();
            let a1 = transport(&V3::<f64>::cst(&self.ref_t[j]), &V3::cst(&t), &V3::cst(&self.ref_a1[j])).re();
            self.ref_a1[j] = (a1 - t * t.dot(&a1)).normalize();
            self.ref_t[j] = t;
        }
        for (i, tw) in (1..n).zip(twists) {
            self.ref_twist[i] = tw;
        }
    }

    /// Material curvature `(kappa1, kappa2)` (dimensionless, integrated over the Voronoi
    /// length), twist `m` [rad] and reference twist of interior node `i`.
    fn node_state(&self, i: usize) -> ([f64; 2], f64, f64) {
        let c = self.node_consts(i);
        let e = V3::<f64>::cst(&(self.x[i] - self.x[i - 1]));
        let f = V3::<f64>::cst(&(self.x[i + 1] - self.x[i]));
        let (k1, k2, mref) = node_geometry(&e, &f, self.theta[i - 1], self.theta[i], &c);
        let m = self.theta[i] - self.theta[i - 1] + mref;
        ([k1, k2], m, mref)
    }

    /// Curvature [1/m] at each interior node (`n - 1` values): |kappa| / Voronoi length.
    pub fn curvatures(&self) -> Vec<f64> {
        (1..self.n()).map(|i| {
            let (k, _, _) = self.node_state(i);
            (k[0] * k[0] + k[1] * k[1]).sqrt() / self.voronoi(i)
        }).collect()
    }

    /// Twist rate [rad/m] at each interior node.
    pub fn twist_rates(&self) -> Vec<f64> {
        (1..self.n()).map(|i| self.node_state(i).1 / self.voronoi(i)).collect()
    }

    /// Plastic update after an equilibrium: where the elastic curvature `kappa - kappa_bar`
    /// exceeds the yield curvature, the rest curvature moves towards the current one by the
    /// excess times `(1 - hardening)`. Returns the largest change of rest curvature [1/m].
    pub fn plastic_update(&mut self) -> f64 {
        let Some(ky) = self.params.yield_curvature else { return 0.0 };
        let flow = 1.0 - self.params.hardening.clamp(0.0, 1.0);
        let mut largest = 0.0f64;
        for i in 1..self.n() {
            let (k, _, _) = self.node_state(i);
            let l = self.voronoi(i);
            let kb = self.rest_kappa[i];
            let d = [k[0] - kb[0], k[1] - kb[1]];
            let mag = (d[0] * d[0] + d[1] * d[1]).sqrt();
            let excess = mag - ky * l;
            if excess > 0.0 {
                let s = flow * excess / mag;
                self.rest_kappa[i] = [kb[0] + s * d[0], kb[1] + s * d[1]];
                largest = largest.max(flow * excess / l);
            }
        }
        largest
    }

    /// Clears the plastic state (a straight rest shape).
    pub fn reset_rest_curvature(&mut self) {
        self.rest_kappa.iter_mut().for_each(|k| *k = [0.0, 0.0]);
    }

    /// Material frame `(m1, m2)` of edge `j`.
    pub fn material_frame(&self, j: usize) -> (Vector3<f64>, Vector3<f64>) {
        let t = (self.x[j + 1] - self.x[j]).normalize();
        let a1 = transport(&V3::<f64>::cst(&self.ref_t[j]), &V3::cst(&t), &V3::cst(&self.ref_a1[j])).re();
        let a2 = t.cross(&a1);
        let (s, c) = self.theta[j].sin_cos();
        (a1 * c + a2 * s, a2 * c - a1 * s)
    }

    /// Largest strain `|e| / l - 1` over the edges (how taut the rod is).
    pub fn max_strain(&self) -> f64 {
        self.x.windows(2).map(|w| (w[1] - w[0]).norm() / self.rest_edge - 1.0).fold(f64::MIN, f64::max)
    }
}
