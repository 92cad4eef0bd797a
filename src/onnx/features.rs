//! The input side of an exported model, as graph nodes: the paper's row up to the move
//! becomes the whitened input groups of a representation, as [`crate::features`] computes
//! them (its rotation conversions, move forms and cable forms, then the training split's
//! whitening).

use super::graph::Graph;
use crate::features::batch::Whitening;
use crate::features::{Cable, Features, Move, Representation, Rotation};

/// Columns of the exported model's input row: `R_l_0` (9, row-major), `R_r_0` (9), `t_l_0`
/// (3), `s_0` (64 x 3), `R_l_1` (9), `R_r_1` (9), `t_l_1` (3).
pub const ROW: usize = 9 + 9 + 3 + 192 + 9 + 9 + 3;

/// The input groups a network reads (names of graph values), each already whitened except
/// the move vector, which never is.
#[derive(Debug, Clone)]
pub struct Groups {
    /// `[N, 4 rot_dim]`: `R_l_0`, `R_r_0`, left move, right move.
    pub rot: String,
    /// `[N, 6]`: `t_l_0` and the move translation.
    pub trans: String,
    /// `[N, 192]`: the cable in the representation's form.
    pub cable: String,
    /// `[N, 63, 3]`: the edges of the current state.
    pub edges: String,
    /// `[N, 2 rot_dim + 3]`, float.
    pub move_vec: String,
    /// `[N, 192]`: the current state as given (not scaled, the input's type), to which the
    /// displacement is added.
    pub state: String,
}

/// The rotation entries `m[i][j]` of a flattened `[N, 9]` matrix, each `[N, 1]`.
fn entries(g: &mut Graph, m9: &str) -> [[String; 3]; 3] {
    std::array::from_fn(|i| {
        std::array::from_fn(|j| g.slice(m9, 1, (3 * i + j) as i64, (3 * i + j + 1) as i64))
    })
}

/// Shepperd's method, as [`crate::geometry::Quat::from_matrix`]: the quaternion `[N, 4]`
/// (x, y, z, w) of a flattened rotation `[N, 9]`, pivoting on the largest of w, x, y, z,
/// normalised and with `w >= 0`.
fn quaternion(g: &mut Graph, m9: &str) -> String {
    let m = entries(g, m9);
    let m = |i: usize, j: usize| m[i][j].clone();
    let tr0 = g.add(&m(0, 0), &m(1, 1));
    let tr = g.add(&tr0, &m(2, 2));
    let one = g.fscalar("one", 1.0);
    // The four candidates; each is `[x, y, z, w]` with `s = 2 sqrt(1 + ...)`.
    let candidate =
        |g: &mut Graph, radicand: String, pivot: usize, others: [(String, String, bool); 3]| {
            let r = g.add(&one, &radicand);
            let sq = g.unary("Sqrt", &r);
            let s = g.fmul_scalar(&sq, 2.0);
            let p = g.fmul_scalar(&s, 0.25);
            let mut parts: Vec<String> = Vec::new();
            let mut k = 0;
            for slot in 0..4 {
                if slot == pivot {
                    parts.push(p.clone());
                } else {
                    let (a, b, plus) = &others[k];
                    k += 1;
                    let num = if *plus { g.add(a, b) } else { g.sub(a, b) };
                    parts.push(g.div(&num, &s));
                }
            }
            let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
            g.concat(&refs, 1)
        };
    // Slots: 0 = x, 1 = y, 2 = z, 3 = w.
    let qa = candidate(
        g,
        tr.clone(),
        3,
        [
            (m(2, 1), m(1, 2), false),
            (m(0, 2), m(2, 0), false),
            (m(1, 0), m(0, 1), false),
        ],
    );
    let rb0 = g.sub(&m(0, 0), &m(1, 1));
    let rb = g.sub(&rb0, &m(2, 2));
    let qb = candidate(
        g,
        rb,
        0,
        [
            (m(0, 1), m(1, 0), true),
            (m(0, 2), m(2, 0), true),
            (m(2, 1), m(1, 2), false),
        ],
    );
    let rc0 = g.sub(&m(1, 1), &m(0, 0));
    let rc = g.sub(&rc0, &m(2, 2));
    let qc = candidate(
        g,
        rc,
        1,
        [
            (m(0, 1), m(1, 0), true),
            (m(1, 2), m(2, 1), true),
            (m(0, 2), m(2, 0), false),
        ],
    );
    let rd0 = g.sub(&m(2, 2), &m(0, 0));
    let rd = g.sub(&rd0, &m(1, 1));
    let qd = candidate(
        g,
        rd,
        2,
        [
            (m(0, 2), m(2, 0), true),
            (m(1, 2), m(2, 1), true),
            (m(1, 0), m(0, 1), false),
        ],
    );
    // The branch conditions of `Quat::from_matrix`, in its order.
    let ge = |g: &mut Graph, a: &str, b: &str| g.op("GreaterOrEqual", &[a, b], vec![]);
    let a1 = ge(g, &tr, &m(0, 0));
    let a2 = ge(g, &tr, &m(1, 1));
    let a3 = ge(g, &tr, &m(2, 2));
    let a12 = g.op("And", &[&a1, &a2], vec![]);
    let cond_a = g.op("And", &[&a12, &a3], vec![]);
    let b1 = ge(g, &m(0, 0), &m(1, 1));
    let b2 = ge(g, &m(0, 0), &m(2, 2));
    let cond_b = g.op("And", &[&b1, &b2], vec![]);
    let cond_c = ge(g, &m(1, 1), &m(2, 2));
    let cd = g.select(&cond_c, &qc, &qd);
    let bcd = g.select(&cond_b, &qb, &cd);
    let q = g.select(&cond_a, &qa, &bcd);
    // Normalised, then canonical (w >= 0).
    let sq = g.mul(&q, &q);
    let n2 = g.sum_keep(&sq, 1);
    let n = g.unary("Sqrt", &n2);
    let qn = g.div(&q, &n);
    let w = g.slice(&qn, 1, 3, 4);
    let zero = g.fscalar("zero", 0.0);
    let negative = g.op("Less", &[&w, &zero], vec![]);
    let minus = g.fscalar("minus_one", -1.0);
    let sign = g.select(&negative, &minus, &one);
    g.mul(&qn, &sign)
}

/// The rotation vector `[N, 3]` of a flattened rotation, as
/// [`crate::geometry::Quat::to_axis_angle`]: `v * 2 atan2(|v|, w) / |v|` of the canonical
/// quaternion (`v` its vector part), `v * 2 / w` where `|v| < 1e-8`.
fn axis_angle(g: &mut Graph, m9: &str) -> String {
    let q = quaternion(g, m9);
    let v = g.slice(&q, 1, 0, 3);
    let w = g.slice(&q, 1, 3, 4);
    let v2 = g.mul(&v, &v);
    let s2 = g.sum_keep(&v2, 1);
    let s = g.unary("Sqrt", &s2);
    let angle_half = atan2_nonnegative(g, &s, &w);
    let two_angle = g.fmul_scalar(&angle_half, 2.0);
    let scale_big = g.div(&two_angle, &s);
    let two = g.fscalar("two", 2.0);
    let scale_small = g.div(&two, &w);
    let tiny = g.fscalar("tiny", 1e-8);
    let is_tiny = g.op("Less", &[&s, &tiny], vec![]);
    let scale = g.select(&is_tiny, &scale_small, &scale_big);
    g.mul(&v, &scale)
}

/// `atan2(y, x)` for `y, x >= 0`, not both zero (ONNX has no `Atan2`).
///
/// In float: `atan(y / x)` where `x >= y`, else `pi/2 - atan(x / y)`; both quotients are at
/// most 1 where they are used. In double, where ONNX Runtime has no `Atan` kernel, by three
/// half-angle steps `atan2(y, x) = 2 atan(y / (x + hypot(x, y)))`, then
/// `atan(u) = 2 atan(u / (1 + sqrt(1 + u^2)))` twice, to an argument below tan(pi/16) ~ 0.2,
/// and the Taylor series of `atan` to `u^23` there (its first omitted term is below 1e-17).
fn atan2_nonnegative(g: &mut Graph, y: &str, x: &str) -> String {
    if !g.double {
        let yx = g.div(y, x);
        let at_yx = g.unary("Atan", &yx);
        let xy = g.div(x, y);
        let at_xy = g.unary("Atan", &xy);
        let half_pi = g.fscalar("half_pi", std::f64::consts::FRAC_PI_2);
        let other = g.sub(&half_pi, &at_xy);
        let x_ge_y = g.op("GreaterOrEqual", &[x, y], vec![]);
        return g.select(&x_ge_y, &at_yx, &other);
    }
    let xx = g.mul(x, x);
    let yy = g.mul(y, y);
    let r2 = g.add(&xx, &yy);
    let r = g.unary("Sqrt", &r2);
    let den = g.add(x, &r);
    let mut u = g.div(y, &den);
    let one = g.fscalar("one", 1.0);
    for _ in 0..2 {
        let uu = g.mul(&u, &u);
        let q = g.add(&one, &uu);
        let sq = g.unary("Sqrt", &q);
        let d = g.add(&one, &sq);
        u = g.div(&u, &d);
    }
    // atan(u) = u (c_0 + u^2 (c_1 + u^2 (...))), c_n = (-1)^n / (2n + 1), n = 0..=11.
    let uu = g.mul(&u, &u);
    let mut acc = g.fscalar("atan_c", -1.0 / 23.0);
    for n in (0..11).rev() {
        let c = (if n % 2 == 0 { 1.0 } else { -1.0 }) / (2 * n + 1) as f64;
        let t = g.mul(&acc, &uu);
        let cn = g.fscalar("atan_c", c);
        acc = g.add(&t, &cn);
    }
    let at = g.mul(&u, &acc);
    g.fmul_scalar(&at, 8.0)
}

/// A flattened rotation `[N, 9]` in the representation's rotation form.
fn encode(g: &mut Graph, rotation: Rotation, m9: &str) -> String {
    match rotation {
        Rotation::Rotmat => m9.to_string(),
        Rotation::Quat => quaternion(g, m9),
        Rotation::AxisAngle => axis_angle(g, m9),
    }
}

/// The relative rotation `R_0^T R_1` of two flattened rotations, flattened.
fn relative(g: &mut Graph, r0: &str, r1: &str) -> String {
    let a = g.reshape(r0, &[-1, 3, 3]);
    let b = g.reshape(r1, &[-1, 3, 3]);
    let at = g.transpose(&a, &[0, 2, 1]);
    let p = g.matmul(&at, &b);
    g.reshape(&p, &[-1, 9])
}

/// The representation of the identity, as a constant `[1, rot_dim]`.
fn identity(g: &mut Graph, rep: &Representation) -> String {
    let mut v = Vec::new();
    rep.encode_rotation(&nalgebra::Matrix3::identity(), &mut v);
    let n = v.len();
    g.fconstant("identity", &[1, n], v)
}

/// `(x - mean) / std` per feature, with the stored statistics (`[N, width]`), in float as
/// the workbench whitens (its features are computed in double and rounded first).
fn whiten(g: &mut Graph, x: &str, w: &Whitening) -> String {
    let x = &g.to_float(x);
    let n = w.mean.len();
    let m = g.constant("mean", &[n], w.mean.clone());
    let s = g.constant("std", &[n], w.std.clone());
    let c = g.sub(x, &m);
    g.div(&c, &s)
}

/// The input groups of `features` from the input row `row` (`[N, ROW]`), with the test-time
/// length scaling `scale` (positions multiplied by it) when given.
pub fn groups(g: &mut Graph, row: &str, features: &Features, scale: Option<f64>) -> Groups {
    let rep = &features.representation;
    let h = 213i64;
    let r_l0 = g.slice(row, 1, 0, 9);
    let r_r0 = g.slice(row, 1, 9, 18);
    let mut t_l0 = g.slice(row, 1, 18, 21);
    let state = g.slice(row, 1, 21, h);
    let r_l1 = g.slice(row, 1, h, h + 9);
    let r_r1 = g.slice(row, 1, h + 9, h + 18);
    let mut t_l1 = g.slice(row, 1, h + 18, h + 21);
    let mut s0 = state.clone();
    if let Some(k) = scale {
        t_l0 = g.fmul_scalar(&t_l0, k);
        t_l1 = g.fmul_scalar(&t_l1, k);
        s0 = g.fmul_scalar(&s0, k);
    }
    // Rotations: R_l_0, R_r_0, then the move of each arm.
    let (m_l, m_r) = match rep.move_ {
        Move::EndPose => (r_l1.clone(), r_r1.clone()),
        Move::Difference => (relative(g, &r_l0, &r_l1), relative(g, &r_r0, &r_r1)),
    };
    let e_l0 = encode(g, rep.rotation, &r_l0);
    let e_r0 = encode(g, rep.rotation, &r_r0);
    let e_ml = encode(g, rep.rotation, &m_l);
    let e_mr = encode(g, rep.rotation, &m_r);
    let rot = g.concat(&[&e_l0, &e_r0, &e_ml, &e_mr], 1);
    // Translations.
    let dt = g.sub(&t_l1, &t_l0);
    let t_move = match rep.move_ {
        Move::EndPose => t_l1.clone(),
        Move::Difference => dt.clone(),
    };
    let trans = g.concat(&[&t_l0, &t_move], 1);
    // The cable and its edges.
    let tail = g.slice(&s0, 1, 3, 192);
    let head = g.slice(&s0, 1, 0, 189);
    let edges = g.sub(&tail, &head);
    let cable = match rep.cable {
        Cable::Points => s0.clone(),
        Cable::Edges => {
            let first = g.slice(&s0, 1, 0, 3);
            g.concat(&[&first, &edges], 1)
        }
    };
    // The move vector: representation of the change minus that of no change, each arm, then
    // the left translation change.
    let (from_l, from_r) = match rep.move_ {
        Move::EndPose => (e_l0.clone(), e_r0.clone()),
        Move::Difference => {
            let id = identity(g, rep);
            (id.clone(), id)
        }
    };
    let mv_l = g.sub(&e_ml, &from_l);
    let mv_r = g.sub(&e_mr, &from_r);
    let move_vec = g.concat(&[&mv_l, &mv_r, &dt], 1);
    let move_vec = g.to_float(&move_vec);
    let st = &features.stats;
    let rot = whiten(g, &rot, &st.rot);
    let trans = whiten(g, &trans, &st.trans);
    let cable = whiten(g, &cable, &st.cable);
    let edges_w = whiten(g, &edges, &st.edges);
    let edges = g.reshape(&edges_w, &[-1, 63, 3]);
    Groups {
        rot,
        trans,
        cable,
        edges,
        move_vec,
        state,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{AxisAngle, EulerXyz, Quat};
    use crate::rng::Rng;
    use nalgebra::{Matrix3, Vector3};
    use prost::Message;
    use tract_onnx::pb;

    /// Runs `encode(rotation)` as a graph in tract on flattened rotations; `[n, rot_dim]`.
    fn run(rotation: Rotation, double: bool, ms: &[Matrix3<f64>]) -> Vec<f64> {
        use tract_onnx::prelude::*;
        let mut g = super::super::graph::Graph::new(17, double);
        let out = encode(&mut g, rotation, "m");
        let y = g.op("Identity", &[&out], vec![]);
        let model = pb::ModelProto {
            ir_version: 8,
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: 17,
            }],
            graph: Some(pb::GraphProto {
                node: g.nodes,
                initializer: g.initializers,
                input: vec![pb::ValueInfoProto {
                    name: "m".into(),
                    r#type: Some(super::super::graph::tensor_type(double, "n", &[9])),
                    doc_string: String::new(),
                }],
                output: vec![pb::ValueInfoProto {
                    name: y,
                    r#type: None,
                    doc_string: String::new(),
                }],
                ..Default::default()
            }),
            ..Default::default()
        };
        let bytes = model.encode_to_vec();
        let rows: Vec<f64> = ms
            .iter()
            .flat_map(crate::geometry::rotation::matrix_to_row_major)
            .collect();
        let n = ms.len();
        let input = if double {
            Tensor::from_shape(&[n, 9], &rows).unwrap()
        } else {
            let r: Vec<f32> = rows.iter().map(|v| *v as f32).collect();
            Tensor::from_shape(&[n, 9], &r).unwrap()
        };
        let fact = if double {
            f64::fact([n, 9])
        } else {
            f32::fact([n, 9])
        };
        let m = tract_onnx::onnx()
            .model_for_read(&mut std::io::Cursor::new(&bytes))
            .unwrap()
            .with_input_fact(0, fact.into())
            .unwrap()
            .into_optimized()
            .unwrap()
            .into_runnable()
            .unwrap();
        let out = m.run(tvec!(input.into())).unwrap();
        let out = out[0].cast_to::<f64>().unwrap();
        out.to_plain_array_view::<f64>()
            .unwrap()
            .iter()
            .copied()
            .collect()
    }

    /// Rotations that reach every branch of Shepperd's method and its boundaries: random
    /// ones, the identity, tiny angles, half turns about the axes and diagonals, turns just
    /// short of a half turn, and the third of a turn about (1, 1, 1) (trace 0 = every
    /// diagonal entry: the branches' ties).
    fn rotations() -> Vec<Matrix3<f64>> {
        let mut rng = Rng::new(4);
        let mut v: Vec<Matrix3<f64>> = (0..200)
            .map(|_| {
                EulerXyz::new(
                    rng.range(-std::f64::consts::PI, std::f64::consts::PI),
                    rng.range(-1.5, 1.5),
                    rng.range(-std::f64::consts::PI, std::f64::consts::PI),
                )
                .to_matrix()
            })
            .collect();
        v.push(Matrix3::identity());
        let pi = std::f64::consts::PI;
        for axis in [
            Vector3::x(),
            Vector3::y(),
            Vector3::z(),
            Vector3::new(1.0, 1.0, 0.0).normalize(),
            Vector3::new(0.0, -1.0, 1.0).normalize(),
            Vector3::new(1.0, 1.0, 1.0).normalize(),
        ] {
            for angle in [1e-9, 1e-6, 1e-3, 0.5, 2.0 * pi / 3.0, pi - 1e-6, pi] {
                v.push(AxisAngle(axis * angle).to_matrix());
                v.push(AxisAngle(-axis * angle).to_matrix());
            }
        }
        v
    }

    fn reference(rotation: Rotation, m: &Matrix3<f64>) -> Vec<f64> {
        match rotation {
            Rotation::Quat => Quat::from_matrix(m).to_array().to_vec(),
            Rotation::AxisAngle => AxisAngle::from_matrix(m).0.as_slice().to_vec(),
            Rotation::Rotmat => crate::geometry::rotation::matrix_to_row_major(m).to_vec(),
        }
    }

    /// In double the graph's quaternions and rotation vectors are the workbench's to 1e-12
    /// (at a half turn, where `q` and `-q` are both canonical, either sign); in float to 1e-6.
    #[test]
    fn conversions_match_the_workbench() {
        let ms = rotations();
        for rotation in [Rotation::Quat, Rotation::AxisAngle, Rotation::Rotmat] {
            for (double, tol) in [(true, 1e-12), (false, 2e-6)] {
                let got = run(rotation, double, &ms);
                let d = got.len() / ms.len();
                for (m, g) in ms.iter().zip(got.chunks_exact(d)) {
                    let want = reference(rotation, m);
                    let far = |w: &[f64]| w.iter().zip(g).any(|(a, b)| !((a - b).abs() <= tol));
                    let flipped: Vec<f64> = want.iter().map(|x| -x).collect();
                    let half_turn = match rotation {
                        Rotation::Quat => want[3].abs() < 1e-6,
                        // A half turn's rotation vector is pi times the axis, either way round.
                        Rotation::AxisAngle => {
                            (Vector3::from_column_slice(&want).norm() - std::f64::consts::PI).abs()
                                < 1e-5
                        }
                        Rotation::Rotmat => false,
                    };
                    assert!(
                        !far(&want) || (half_turn && !far(&flipped)),
                        "{rotation} ({}): {g:?}, the workbench {want:?} for {m}",
                        if double { "double" } else { "float" }
                    );
                }
            }
        }
    }
}
