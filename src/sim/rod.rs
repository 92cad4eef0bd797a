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
    /// Position and orientation fixed (a gripper). The end edge is centred on `position` and
    /// lies along `direction` (into the rod): its outer node half an edge behind the clamp
    /// point (inside the gripper), its inner node half an edge in front; its material frame's
    /// `m1` is `material` projected perpendicular to `direction`.
    ///
    /// Centring the edge is the standard "ghost edge" clamp: the discrete tangent of the end
    /// edge is the central difference of the curve at the clamp point, so position and
    /// tangent are held to second order in the edge length. (Putting the end node itself at
    /// the clamp point holds the tangent half an edge away from it, a first-order error: the
    /// sag of a 50 cm cable at 40 edges was 1.6-2 % off.) The rod's material therefore runs
    /// half an edge beyond each clamp; [`RodParams::length_for_held`] sizes a rod for a given
    /// length between its holds, and [`Rod::held_polyline`] is the cable from clamp to clamp.
    Clamped {
        position: Vector3<f64>,
        direction: Unit<Vector3<f64>>,
        material: Vector3<f64>,
    },
    /// Only the end node's position is fixed.
    Pinned {
        position: Vector3<f64>,
    },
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
        self.stretching.abs()
            + self.bending.abs()
            + self.twisting.abs()
            + self.gravity.abs()
            + self.external.abs()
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

impl RodParams {
    /// The rod length that leaves `held` metres of cable between the holds when the rod has
    /// `edges` edges and `clamped_ends` (0, 1 or 2) of its ends are clamped: a clamp holds the
    /// midpoint of the end edge, so half of that edge lies inside the gripper.
    pub fn length_for_held(held: f64, edges: usize, clamped_ends: usize) -> f64 {
        held * edges as f64 / (edges as f64 - 0.5 * clamped_ends as f64)
    }
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            force_tolerance: 1e-6,
            torque_tolerance: 1e-8,
            max_iterations: 200,
        }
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

/// Tangent and reference frame `(t, a1, a2)` of an edge: the frame stored for the edge,
/// parallel-transported in time from its stored tangent `t0` to the edge's current tangent.
fn edge_basis<S: Scalar>(
    e: &V3<S>,
    t0: &Vector3<f64>,
    a10: &Vector3<f64>,
) -> (V3<S>, V3<S>, V3<S>) {
    let t = e.scale(S::cst(1.0) / e.norm());
    let a1 = transport(&V3::cst(t0), &t, &V3::cst(a10));
    let a2 = t.cross(&a1);
    (t, a1, a2)
}

/// Material frame `(m1, m2)` at twist angle `th` from the reference frame.
fn edge_material<S: Scalar>(a1: &V3<S>, a2: &V3<S>, th: S) -> (V3<S>, V3<S>) {
    let (s, c) = (th.sin(), th.cos());
    (a1.scale(c).add(&a2.scale(s)), a2.scale(c).sub(&a1.scale(s)))
}

/// Curvature binormal `kb = 2 te x tf / (1 + te . tf)` and reference twist of a node: the
/// angle from `a1e`, transported along the curve to edge f, to `a1f`, continuing the 2 pi
/// branch of the stored value `ref_twist0`.
fn binormal_and_reference_twist<S: Scalar>(
    te: &V3<S>,
    tf: &V3<S>,
    a1e: &V3<S>,
    a1f: &V3<S>,
    ref_twist0: f64,
) -> (V3<S>, S) {
    let kb = te.cross(tf).scale(S::cst(2.0) / (te.dot(tf) + 1.0));
    let u = transport(te, tf, a1e);
    let raw = u.cross(a1f).dot(tf).atan2(u.dot(a1f));
    let two_pi = 2.0 * std::f64::consts::PI;
    let wrap = ((ref_twist0 - raw.re()) / two_pi).round() * two_pi;
    (kb, raw + wrap)
}

/// Material curvature `(kappa1, kappa2)`: `kb` in the mean material frame of the two edges.
fn material_curvature<S: Scalar>(
    kb: &V3<S>,
    m1e: &V3<S>,
    m2e: &V3<S>,
    m1f: &V3<S>,
    m2f: &V3<S>,
) -> (S, S) {
    (kb.dot(&m2e.add(m2f)) * 0.5, -(kb.dot(&m1e.add(m1f)) * 0.5))
}

/// Material curvature `(kappa1, kappa2)` and reference twist of one interior node, from its
/// two edges and their twist angles (the generic stencil).
fn node_geometry<S: Scalar>(e: &V3<S>, f: &V3<S>, th_e: S, th_f: S, c: &NodeConsts) -> (S, S, S) {
    let (te, a1e, a2e) = edge_basis(e, &c.te0, &c.a1e0);
    let (tf, a1f, a2f) = edge_basis(f, &c.tf0, &c.a1f0);
    let (m1e, m2e) = edge_material(&a1e, &a2e, th_e);
    let (m1f, m2f) = edge_material(&a1f, &a2f, th_f);
    let (kb, mref) = binormal_and_reference_twist(&te, &tf, &a1e, &a1f, c.ref_twist0);
    let (k1, k2) = material_curvature(&kb, &m1e, &m2e, &m1f, &m2f);
    (k1, k2, mref)
}

/// The same energy as [`node_energy`] with its gradient and Hessian in the node's eight
/// reduced variables `(e, f, theta_e, theta_f)`, each part differentiated in the variables it
/// depends on: edge frames in 3, material frames in 4, binormal and reference twist in 6.
fn node_energy_d2(e: &EdgeD2, f: &EdgeD2, c: &NodeConsts) -> (D2<8>, D2<8>) {
    const E6: [usize; 3] = [0, 1, 2];
    const F6: [usize; 3] = [3, 4, 5];
    let (te, tf) = (e.t.lift::<6>(E6), f.t.lift::<6>(F6));
    let (a1e, a1f) = (e.a1.lift::<6>(E6), f.a1.lift::<6>(F6));
    let (kb6, mref6) = binormal_and_reference_twist(&te, &tf, &a1e, &a1f, c.ref_twist0);
    let kb: V3<D2<8>> = kb6.lift([0, 1, 2, 3, 4, 5]);
    let mref: D2<8> = mref6.lift([0, 1, 2, 3, 4, 5]);
    const E8: [usize; 4] = [0, 1, 2, 6];
    const F8: [usize; 4] = [3, 4, 5, 7];
    let (m1e, m2e) = (e.m1.lift::<8>(E8), e.m2.lift::<8>(E8));
    let (m1f, m2f) = (f.m1.lift::<8>(F8), f.m2.lift::<8>(F8));
    let (k1, k2) = material_curvature(&kb, &m1e, &m2e, &m1f, &m2f);
    let (th_e, th_f) = (D2::<8>::var(e.theta, 6), D2::<8>::var(f.theta, 7));
    bend_twist(k1, k2, th_f - th_e + mref, c)
}

/// An edge's frames differentiated in its own unknowns: `t`, `a1` in the edge vector (3),
/// `m1`, `m2` in the edge vector and its twist angle (4).
struct EdgeD2 {
    theta: f64,
    t: V3<D2<3>>,
    a1: V3<D2<3>>,
    m1: V3<D2<4>>,
    m2: V3<D2<4>>,
}

impl EdgeD2 {
    fn new(e: &Vector3<f64>, theta: f64, t0: &Vector3<f64>, a10: &Vector3<f64>) -> EdgeD2 {
        let (t, a1, a2) = edge_basis(&V3::<D2<3>>::vars(e, 0), t0, a10);
        const M: [usize; 3] = [0, 1, 2];
        let (m1, m2) = edge_material(&a1.lift::<4>(M), &a2.lift::<4>(M), D2::<4>::var(theta, 3));
        EdgeD2 {
            theta,
            t,
            a1,
            m1,
            m2,
        }
    }
}

/// `EI/(2l) |kappa - kappa_bar|^2` and `GJ/(2l) m^2`.
fn bend_twist<S: Scalar>(k1: S, k2: S, m: S, c: &NodeConsts) -> (S, S) {
    let d1 = k1 - c.kappa_bar[0];
    let d2 = k2 - c.kappa_bar[1];
    let bend = (d1 * d1 + d2 * d2) * (c.ei / (2.0 * c.voronoi));
    let twist = m * m * (c.gj / (2.0 * c.voronoi));
    (bend, twist)
}

/// Bending and twisting energy of one interior node: `EI/(2l) |kappa - kappa_bar|^2` and
/// `GJ/(2l) m^2` with twist `m = theta_f - theta_e + reference twist`.
fn node_energy<S: Scalar>(e: &V3<S>, f: &V3<S>, th_e: S, th_f: S, c: &NodeConsts) -> (S, S) {
    let (k1, k2, mref) = node_geometry(e, f, th_e, th_f, c);
    bend_twist(k1, k2, th_f - th_e + mref, c)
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
    let trial = if t.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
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
        assert_eq!(
            points.len(),
            n + 1,
            "a rod of {n} edges needs {} points",
            n + 1
        );
        let rest_edge = params.length / n as f64;
        let ref_t: Vec<Vector3<f64>> = points
            .windows(2)
            .map(|w| (w[1] - w[0]).normalize())
            .collect();
        let mut ref_a1 = Vec::with_capacity(n);
        let t0 = ref_t[0];
        let mut a = a1 - t0 * t0.dot(&a1);
        a = if a.norm() > 1e-9 {
            a.normalize()
        } else {
            perpendicular(&t0)
        };
        ref_a1.push(a);
        for j in 1..n {
            let prev = ref_a1[j - 1];
            let moved = transport(
                &V3::<f64>::cst(&ref_t[j - 1]),
                &V3::cst(&ref_t[j]),
                &V3::cst(&prev),
            )
            .re();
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
    pub fn straight(
        params: RodParams,
        origin: Vector3<f64>,
        direction: Unit<Vector3<f64>>,
        a1: Vector3<f64>,
    ) -> Rod {
        let n = params.edges;
        let l = params.length / n as f64;
        let pts = (0..=n)
            .map(|i| origin + direction.into_inner() * (l * i as f64))
            .collect();
        Rod::from_polyline(params, pts, a1)
    }

    pub fn nodes(&self) -> &[Vector3<f64>] {
        &self.x
    }

    /// The cable between its holds: the nodes, with the outer node of each clamped end
    /// replaced by the clamp point (the midpoint of the end edge). From a clamped start to a
    /// clamped end this is the polyline from one gripper's TCP to the other's.
    pub fn held_polyline(&self) -> Vec<Vector3<f64>> {
        let mut pts = self.x.clone();
        let n = self.n();
        if let End::Clamped { position, .. } = self.start {
            pts[0] = position;
        }
        if let End::Clamped { position, .. } = self.end {
            pts[n] = position;
        }
        pts
    }

    /// Force [N] that each hold exerts on the rod, `(start, end)`: the energy gradient summed
    /// over the hold's fixed nodes (what balances the internal and gravity forces
    /// `-dE/dx` there; zero for a free end). At an equilibrium the two balance the weight.
    pub fn end_forces(&self) -> (Vector3<f64>, Vector3<f64>) {
        let g = self.gradient();
        let n = self.n();
        let node = |k: usize| Vector3::new(g[4 * k], g[4 * k + 1], g[4 * k + 2]);
        let at = |end: &End, outer: usize, inner: usize| match end {
            End::Clamped { .. } => node(outer) + node(inner),
            End::Pinned { .. } => node(outer),
            End::Free => Vector3::zeros(),
        };
        (at(&self.start, 0, 1), at(&self.end, n, n - 1))
    }

    /// Torque [N m] about the end edge's axis that each clamp exerts on the rod, `(start,
    /// end)`: the energy gradient in the clamped edge's twist angle (zero where the end is not
    /// clamped).
    pub fn end_twist_torques(&self) -> (f64, f64) {
        let g = self.gradient();
        let n = self.n();
        let at = |end: &End, j: usize| {
            if matches!(end, End::Clamped { .. }) {
                g[4 * j + 3]
            } else {
                0.0
            }
        };
        (at(&self.start, 0), at(&self.end, n - 1))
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
    pub(crate) fn displace(&mut self, dx: &[Vector3<f64>]) {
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
        if i == 0 || i == self.n() {
            0.5 * self.rest_edge
        } else {
            self.rest_edge
        }
    }

    /// Sets the clamped nodes and the clamped edges' frames and twist angles.
    fn apply_ends(&mut self) {
        let n = self.n();
        let l = self.rest_edge;
        match self.start {
            End::Clamped {
                position,
                direction,
                material,
            } => {
                self.x[0] = position - direction.into_inner() * (0.5 * l);
                self.x[1] = position + direction.into_inner() * (0.5 * l);
                self.clamp_edge_frame(0, direction.into_inner(), material);
            }
            End::Pinned { position } => self.x[0] = position,
            End::Free => {}
        }
        match self.end {
            End::Clamped {
                position,
                direction,
                material,
            } => {
                self.x[n] = position - direction.into_inner() * (0.5 * l);
                self.x[n - 1] = position + direction.into_inner() * (0.5 * l);
                self.clamp_edge_frame(n - 1, -direction.into_inner(), material);
            }
            End::Pinned { position } => self.x[n] = position,
            End::Free => {}
        }
    }

    /// Transports the reference frame of edge `j` to tangent `t` and sets `theta_j` so that
    /// `m1` points along `material` (projected), continuing from the previous angle.
    fn clamp_edge_frame(&mut self, j: usize, t: Vector3<f64>, material: Vector3<f64>) {
        let a1 = transport(
            &V3::<f64>::cst(&self.ref_t[j]),
            &V3::cst(&t),
            &V3::cst(&self.ref_a1[j]),
        )
        .re();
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
        let fix_node =
            |k: usize, fixed: &mut Vec<bool>| (0..3).for_each(|c| fixed[4 * k + c] = true);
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
                let b = if hessian == Hessian::Newton {
                    b.max(0.0)
                } else {
                    b
                };
                for r in 0..3 {
                    for c in 0..3 {
                        let id = if r == c { 1.0 } else { 0.0 };
                        let v = a * t[r] * t[c] + b * (id - t[r] * t[c]);
                        let (jr, jc, kr, kc) =
                            (4 * j + r, 4 * j + c, 4 * (j + 1) + r, 4 * (j + 1) + c);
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
        // Bending and twisting, per interior node, by automatic differentiation; each edge's
        // frames are differentiated once and shared by its two nodes.
        let edges: Vec<EdgeD2> = (0..n)
            .map(|j| {
                EdgeD2::new(
                    &(self.x[j + 1] - self.x[j]),
                    self.theta[j],
                    &self.ref_t[j],
                    &self.ref_a1[j],
                )
            })
            .collect();
        for i in 1..n {
            let c = self.node_consts(i);
            let (b, t) = node_energy_d2(&edges[i - 1], &edges[i], &c);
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
            let angle = t
                .dot(&V3::cst(&bref))
                .atan2(t.dot(&V3::cst(&mo.reference.into_inner())));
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
        let h = self
            .assemble(Hessian::Exact)
            .2
            .unwrap_or_else(|| BandMatrix::zeros(self.dofs(), 10));
        (0..self.dofs())
            .map(|i| (0..self.dofs()).map(|j| h.get(i, j)).collect())
            .collect()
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
        let x = (0..=n)
            .map(|k| Vector3::new(q[4 * k], q[4 * k + 1], q[4 * k + 2]))
            .collect();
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
            if i % 4 == 3 {
                t = t.max(v.abs())
            } else {
                f = f.max(v.abs())
            }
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
                return Ok(SolveReport {
                    iterations: iter,
                    energy: en,
                    max_force: fmax,
                    max_torque: tmax,
                    energy_history: history,
                });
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
                let shift: Vec<f64> = diag
                    .iter()
                    .zip(&fixed)
                    .map(|(d, f)| if *f { 0.0 } else { lambda * d })
                    .collect();
                let Some(chol) = h.cholesky_shifted(&shift) else {
                    lambda = if lambda == 0.0 { 1e-8 } else { lambda * 10.0 };
                    continue;
                };
                let neg: Vec<f64> = g.iter().map(|v| -v).collect();
                let d = chol.solve(&neg);
                // First-order edge lengths after the step: the projection below keeps these
                // and removes only the second-order stretch of a linearised rotation.
                let lengths: Vec<(f64, f64)> = (0..self.n())
                    .map(|j| {
                        let e = self.x[j + 1] - self.x[j];
                        let de = Vector3::new(
                            d[4 * j + 4] - d[4 * j],
                            d[4 * j + 5] - d[4 * j + 1],
                            d[4 * j + 6] - d[4 * j + 2],
                        );
                        let len = e.norm();
                        (len, e.dot(&de) / len)
                    })
                    .collect();
                let slope: f64 = d.iter().zip(&g).map(|(a, b)| a * b).sum();
                // Backtracking line search; a tiny allowance absorbs round-off in E.
                let round_off = 64.0 * f64::EPSILON * slope_scale;
                // The plain step and the same step with its edge lengths projected back to first
                // order; whichever has the lower energy.
                let trial = |alpha: f64| -> (Vec<f64>, f64) {
                    let q: Vec<f64> = q0.iter().zip(&d).map(|(a, b)| a + alpha * b).collect();
                    let e = self.energy_at(&q);
                    let mut qp = q.clone();
                    let target: Vec<f64> =
                        lengths.iter().map(|(len, dl)| len + alpha * dl).collect();
                    self.project_lengths(&mut qp, &target, &fixed);
                    let ep = self.energy_at(&qp);
                    if ep < e || !e.is_finite() {
                        (qp, ep)
                    } else {
                        (q, e)
                    }
                };
                let mut alpha = 1.0;
                let mut best: Option<(Vec<f64>, f64)> = None;
                while alpha > 1e-10 {
                    let (q, e_try) = trial(alpha);
                    if e_try.is_finite()
                        && e_try <= total + 1e-4 * alpha * slope + round_off
                        && e_try <= total + round_off
                    {
                        best = Some((q, e_try));
                        break;
                    }
                    alpha *= 0.5;
                }
                // Along a soft mode the energy falls faster than the quadratic model says
                // (a full step gives more than half the predicted decrease): try longer steps.
                if alpha == 1.0
                    && let Some((_, e1)) = &best
                {
                    let mut e_best = *e1;
                    if e_best - total < 0.75 * slope {
                        let mut a = 2.0;
                        while a <= 8.0 {
                            let (q, e) = trial(a);
                            if !(e.is_finite() && e < e_best) {
                                break;
                            }
                            e_best = e;
                            best = Some((q, e));
                            a *= 2.0;
                        }
                    }
                }
                if let Some((q, e_try)) = best {
                    let (x, th) = self.split(&q);
                    self.x = x;
                    self.theta = th;
                    history.push(e_try);
                    accepted = true;
                }
                if accepted {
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

    /// Moves the free nodes of `q` (least squares, two Gauss-Newton steps on the length
    /// constraints) so that edge `j` has length `target[j]`. The constraint Jacobian couples
    /// neighbouring edges only, so each step is one tridiagonal solve.
    fn project_lengths(&self, q: &mut [f64], target: &[f64], fixed: &[bool]) {
        let n = self.n();
        let free: Vec<f64> = (0..=n)
            .map(|k| if fixed[4 * k] { 0.0 } else { 1.0 })
            .collect();
        let node = |q: &[f64], k: usize| Vector3::new(q[4 * k], q[4 * k + 1], q[4 * k + 2]);
        for _ in 0..2 {
            let t: Vec<Vector3<f64>> = (0..n)
                .map(|j| (node(q, j + 1) - node(q, j)).normalize())
                .collect();
            let c: Vec<f64> = (0..n)
                .map(|j| (node(q, j + 1) - node(q, j)).norm() - target[j])
                .collect();
            // Tridiagonal J J^T: diag = free_j + free_{j+1}, off(j, j+1) = -t_j . t_{j+1} free_{j+1}.
            // A small ridge keeps it definite when the edges are collinear (a taut rod, where
            // the lengths between two fixed nodes cannot all change).
            let mut diag: Vec<f64> = (0..n).map(|j| free[j] + free[j + 1] + 1e-6).collect();
            let mut rhs = c.clone();
            let off: Vec<f64> = (0..n.saturating_sub(1))
                .map(|j| -t[j].dot(&t[j + 1]) * free[j + 1])
                .collect();
            for j in 0..n {
                if free[j] + free[j + 1] == 0.0 {
                    diag[j] = 1.0;
                    rhs[j] = 0.0;
                }
            }
            // Thomas algorithm (the matrix is symmetric positive definite).
            let mut cp = vec![0.0; n];
            let mut dp = vec![0.0; n];
            for j in 0..n {
                let a = if j > 0 { off[j - 1] } else { 0.0 };
                let m = diag[j] - if j > 0 { a * cp[j - 1] } else { 0.0 };
                cp[j] = if j + 1 < n { off[j] / m } else { 0.0 };
                dp[j] = (rhs[j] - if j > 0 { a * dp[j - 1] } else { 0.0 }) / m;
            }
            let mut lam = vec![0.0; n];
            for j in (0..n).rev() {
                lam[j] = dp[j] - if j + 1 < n { cp[j] * lam[j + 1] } else { 0.0 };
            }
            if lam.iter().any(|v| !v.is_finite()) {
                return;
            }
            // dx = -J^T lambda: node k gets -lambda_{k-1} t_{k-1} + lambda_k t_k.
            for k in 0..=n {
                if free[k] == 0.0 {
                    continue;
                }
                let mut dx = Vector3::zeros();
                if k > 0 {
                    dx -= t[k - 1] * lam[k - 1];
                }
                if k < n {
                    dx += t[k] * lam[k];
                }
                for a in 0..3 {
                    q[4 * k + a] += dx[a];
                }
            }
        }
    }

    /// Moves the reference frames to the current tangents (time-parallel transport) and
    /// stores the current reference twists. The energy is unchanged.
    fn rebase(&mut self) {
        let n = self.n();
        let twists: Vec<f64> = (1..n).map(|i| self.node_state(i).2).collect();
        for j in 0..n {
            let t = (self.x[j + 1] - self.x[j]).normalize();
            let a1 = transport(
                &V3::<f64>::cst(&self.ref_t[j]),
                &V3::cst(&t),
                &V3::cst(&self.ref_a1[j]),
            )
            .re();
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
        (1..self.n())
            .map(|i| {
                let (k, _, _) = self.node_state(i);
                (k[0] * k[0] + k[1] * k[1]).sqrt() / self.voronoi(i)
            })
            .collect()
    }

    /// Twist rate [rad/m] at each interior node.
    pub fn twist_rates(&self) -> Vec<f64> {
        (1..self.n())
            .map(|i| self.node_state(i).1 / self.voronoi(i))
            .collect()
    }

    /// Plastic update after an equilibrium: where the elastic curvature `kappa - kappa_bar`
    /// exceeds the yield curvature, the rest curvature moves towards the current one by the
    /// excess times `(1 - hardening)`. Returns the largest change of rest curvature [1/m].
    pub fn plastic_update(&mut self) -> f64 {
        let Some(ky) = self.params.yield_curvature else {
            return 0.0;
        };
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
        let a1 = transport(
            &V3::<f64>::cst(&self.ref_t[j]),
            &V3::cst(&t),
            &V3::cst(&self.ref_a1[j]),
        )
        .re();
        let a2 = t.cross(&a1);
        let (s, c) = self.theta[j].sin_cos();
        (a1 * c + a2 * s, a2 * c - a1 * s)
    }

    /// Largest strain `|e| / l - 1` over the edges (how taut the rod is).
    pub fn max_strain(&self) -> f64 {
        self.x
            .windows(2)
            .map(|w| (w[1] - w[0]).norm() / self.rest_edge - 1.0)
            .fold(f64::MIN, f64::max)
    }
}
