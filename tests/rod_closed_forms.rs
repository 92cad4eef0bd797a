//! The elastic rod against closed-form mechanics: a cantilever's sag, pure bending into an
//! arc, the catenary, uniform twist and its end torque, axial stretching; exact derivatives;
//! monotone line search.

use dlo::sim::rod::{End, EndMoment, Rod, RodParams, SolveOptions};
use nalgebra::{Unit, Vector3};

fn params(length: f64, edges: usize, ei: f64, gj: f64, ea: f64, density: f64, g: f64) -> RodParams {
    RodParams {
        length,
        edges,
        bending_stiffness: ei,
        twisting_stiffness: gj,
        stretching_stiffness: ea,
        linear_density: density,
        gravity: [0.0, 0.0, -g],
        yield_curvature: None,
        hardening: 1.0,
    }
}

/// Tolerances near round-off for these stiffnesses (EA = 1e4 N over 5 mm edges: forces carry ~1e-10 N of round-off).
fn tight() -> SolveOptions {
    SolveOptions {
        force_tolerance: 1e-9,
        torque_tolerance: 1e-9,
        max_iterations: 200,
    }
}

fn clamp(position: Vector3<f64>, direction: Vector3<f64>, material: Vector3<f64>) -> End {
    End::Clamped {
        position,
        direction: Unit::new_normalize(direction),
        material,
    }
}

#[test]
fn cantilever_tip_sag_is_w_l4_over_8_ei() {
    // L = 1 m from the clamp to the tip, EI = 1 N m^2, w = 8e-3 N/m: sag 1e-3 m (small
    // deflection: the large-deflection correction is of order (sag / L)^2 = 1e-6).
    let (l, ei, w, n) = (1.0, 1.0, 8e-3, 200);
    let g = 9.81;
    let p = params(
        RodParams::length_for_held(l, n, 1),
        n,
        ei,
        ei,
        1e4,
        w / g,
        g,
    );
    let mut rod = Rod::straight(
        p,
        Vector3::new(-0.5 * l / (n as f64 - 0.5), 0.0, 0.0),
        Vector3::x_axis(),
        Vector3::y(),
    );
    rod.set_ends(
        clamp(Vector3::zeros(), Vector3::x(), Vector3::y()),
        End::Free,
    );
    let rep = rod.solve(&tight()).expect("equilibrium");
    let tip = rod.nodes().last().unwrap();
    let want = w * l.powi(4) / (8.0 * ei);
    let sag = -tip.z;
    println!(
        "cantilever: sag {sag:.9e} m, closed form {want:.9e} m, relative {:.2e}",
        (sag - want) / want
    );
    // Discretisation error O((h / L)^2) = 2.5e-5 at 200 edges.
    assert!(
        (sag - want).abs() < 5e-5 * want,
        "tip sag {sag:.6e} m, closed form {want:.6e} m ({:.2e} relative)",
        (sag - want) / want
    );
    assert!(rep.max_force <= 1e-9);
    // The clamp carries the whole weight.
    let (f, _) = rod.end_forces();
    let weight = rod.params.linear_density * g * rod.params.length;
    assert!(
        (f.z - weight).abs() < 1e-9 && f.x.abs() < 1e-9,
        "clamp force {f:?} against the weight {weight}"
    );
}

#[test]
fn end_moment_bends_into_an_arc_of_curvature_m_over_ei() {
    let (l, ei, m) = (1.0, 0.5, 0.6); // curvature 1.2 /m, total turn 1.2 rad
    let p = params(l, 100, ei, ei, 1e4, 0.0, 0.0);
    let mut rod = Rod::straight(
        p,
        Vector3::new(-0.005, 0.0, 0.0),
        Vector3::x_axis(),
        Vector3::y(),
    );
    rod.set_ends(
        clamp(Vector3::zeros(), Vector3::x(), Vector3::y()),
        End::Free,
    );
    // Load continuation: the elastic equilibrium does not depend on the path.
    for k in 1..=12 {
        let moment = m * k as f64 / 12.0;
        rod.set_end_moment(Some(EndMoment {
            axis: Vector3::z_axis(),
            reference: Vector3::x_axis(),
            magnitude: moment,
        }));
        rod.solve(&tight()).expect("equilibrium");
    }
    let want = m / ei;
    let x = rod.nodes();
    let mut worst = 0.0f64;
    for k in 1..x.len() - 1 {
        // Circumscribed circle of three consecutive nodes: curvature 2 sin(angle) / chord.
        let (a, b, c) = (x[k - 1], x[k], x[k + 1]);
        let cross = (b - a).cross(&(c - b)).norm();
        let curvature = 2.0 * cross / ((b - a).norm() * (c - b).norm() * (c - a).norm());
        worst = worst.max((curvature - want).abs() / want);
        assert!(x[k].z.abs() < 1e-9, "stays in the plane");
    }
    println!("arc: largest relative curvature error {worst:.2e}");
    // The discrete curvature 2 tan(phi / 2) / l against the circle's 2 sin(phi) / chord, phi =
    // kappa l: equal to O((kappa l)^2) = 1.4e-4, and the edges' strain (1e-4 at most).
    assert!(worst < 2e-4, "largest relative curvature error {worst:.2e}");
}

/// `a` with `2 a sinh(D / 2a) = L` (bisection; the left side decreases in `a`).
fn catenary_parameter(span: f64, length: f64) -> f64 {
    let (mut lo, mut hi) = (1e-3, 1e3);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if 2.0 * mid * (span / (2.0 * mid)).sinh() > length {
            lo = mid
        } else {
            hi = mid
        }
    }
    0.5 * (lo + hi)
}

/// Largest deviation [m] of a pinned, nearly inextensible rod of `n` edges from the catenary.
fn catenary_deviation(n: usize) -> (f64, f64) {
    let (l, span) = (1.0, 0.8);
    let p = params(l, n, 1e-7, 1e-7, 1e5, 0.1, 9.81);
    // Start from the circular arc of length L through both ends (sagging down).
    let (mut lo, mut hi) = (1e-6, std::f64::consts::PI);
    for _ in 0..200 {
        // half-angle phi with chord/arc = sin(phi)/phi = span/l
        let mid = 0.5 * (lo + hi);
        if mid.sin() / mid > span / l {
            lo = mid
        } else {
            hi = mid
        }
    }
    let phi = 0.5 * (lo + hi);
    let radius = l / (2.0 * phi);
    let pts: Vec<Vector3<f64>> = (0..=n)
        .map(|i| {
            let a = -phi + 2.0 * phi * i as f64 / n as f64;
            Vector3::new(
                span / 2.0 + radius * a.sin(),
                0.0,
                radius * phi.cos() - radius * a.cos(),
            )
        })
        .collect();
    let mut rod = Rod::from_polyline(p, pts, Vector3::y());
    rod.set_ends(
        End::Pinned {
            position: Vector3::zeros(),
        },
        End::Pinned {
            position: Vector3::new(span, 0.0, 0.0),
        },
    );
    rod.solve(&SolveOptions {
        force_tolerance: 1e-9,
        torque_tolerance: 1e-9,
        max_iterations: 400,
    })
    .expect("equilibrium");
    assert!(rod.max_strain() < 1e-4, "nearly inextensible");
    let a = catenary_parameter(span, l);
    let worst = rod
        .nodes()
        .iter()
        .map(|p| {
            let u = p.x - span / 2.0;
            let z = a * (u / a).cosh() - a * (span / (2.0 * a)).cosh();
            (p.z - z).abs()
        })
        .fold(0.0, f64::max);
    let sag = a * (span / (2.0 * a)).cosh() - a;
    (worst, sag)
}

#[test]
fn slack_inextensible_rod_hangs_as_a_catenary() {
    // A chain of straight links whose nodes lie on the catenary up to O(h^2) (and the tiny
    // bending stiffness and strain): 100 edges on a 1 m rod, 1.7e-5 m measured on a 27 cm sag.
    let (worst, sag) = catenary_deviation(100);
    assert!(
        worst < 5e-5,
        "largest deviation from the catenary {worst:.3e} m on a {sag:.3} m sag"
    );
    // Halving the edges multiplies the deviation by about four (second order).
    let (coarse, _) = catenary_deviation(50);
    println!(
        "catenary: largest deviation {worst:.3e} m at 100 edges, {coarse:.3e} m at 50, sag {sag:.4} m"
    );
    assert!(
        coarse > 2.5 * worst && coarse < 6.0 * worst,
        "deviation {coarse:.3e} m at 50 edges, {worst:.3e} m at 100"
    );
}

#[test]
fn twisting_one_end_gives_a_uniform_twist_rate_and_an_end_torque_of_gj_phi_over_l() {
    let (l, n, gj) = (1.0, 50, 0.8);
    // L between the clamp points, each clamp holding the midpoint of its end edge.
    let p = params(
        RodParams::length_for_held(l, n, 2),
        n,
        1.0,
        gj,
        1e4,
        0.0,
        0.0,
    );
    let h = p.length / n as f64;
    let mut rod = Rod::straight(
        p,
        Vector3::new(-0.5 * h, 0.0, 0.0),
        Vector3::x_axis(),
        Vector3::y(),
    );
    let start = clamp(Vector3::zeros(), Vector3::x(), Vector3::y());
    let end_at = |phi: f64| {
        clamp(
            Vector3::new(l, 0.0, 0.0),
            -Vector3::x(),
            Vector3::new(0.0, phi.cos(), phi.sin()),
        )
    };
    // 6 rad (almost a full turn) in three steps, so the angle is followed past pi.
    let mut phi = 0.0;
    for _ in 0..3 {
        phi += 2.0;
        rod.set_ends(start, end_at(phi));
        rod.solve(&tight()).expect("equilibrium");
        let rates = rod.twist_rates();
        let want = phi / l;
        for r in &rates {
            assert!((r - want).abs() < 1e-6 * want, "twist rate {r} vs {want}");
        }
        // The clamp that turned holds GJ phi / L; the other one the opposite.
        let (t0, t1) = rod.end_twist_torques();
        let torque = gj * phi / l;
        assert!(
            (t1 - torque).abs() < 1e-6 * torque && (t0 + torque).abs() < 1e-6 * torque,
            "end torques {t0}, {t1} against {torque}"
        );
    }
    // Still straight.
    assert!(
        rod.nodes()
            .iter()
            .all(|p| p.y.abs() < 1e-9 && p.z.abs() < 1e-9)
    );
}

#[test]
fn stretching_a_straight_rod_by_dl_takes_an_axial_force_of_ea_dl_over_l() {
    let (l, n, ea, dl) = (0.5, 40, 5e3, 1e-4);
    let p = params(l, n, 3e-3, 2.4e-3, ea, 0.0, 0.0);
    let mut rod = Rod::straight(p.clone(), Vector3::zeros(), Vector3::x_axis(), Vector3::y());
    rod.set_ends(
        End::Pinned {
            position: Vector3::zeros(),
        },
        End::Pinned {
            position: Vector3::new(l + dl, 0.0, 0.0),
        },
    );
    rod.solve(&tight()).expect("equilibrium");
    let (f0, f1) = rod.end_forces();
    let want = ea * dl / l;
    assert!(
        (f1.x - want).abs() < 1e-9 * want.max(1.0) && (f0.x + want).abs() < 1e-9 * want.max(1.0),
        "end forces {f0:?}, {f1:?} against {want} N"
    );
    assert!(f1.y.abs() < 1e-12 && f1.z.abs() < 1e-12);
    // Clamped, the half edges between each clamp point and its neighbouring node are held
    // rigidly with the clamp: the stretched length is L - h.
    let pc = params(
        RodParams::length_for_held(l, n, 2),
        n,
        3e-3,
        2.4e-3,
        ea,
        0.0,
        0.0,
    );
    let h = pc.length / n as f64;
    let mut rod = Rod::straight(
        pc,
        Vector3::new(-0.5 * h, 0.0, 0.0),
        Vector3::x_axis(),
        Vector3::y(),
    );
    rod.set_ends(
        clamp(Vector3::zeros(), Vector3::x(), Vector3::y()),
        clamp(Vector3::new(l + dl, 0.0, 0.0), -Vector3::x(), Vector3::y()),
    );
    rod.solve(&tight()).expect("equilibrium");
    let (_, f1) = rod.end_forces();
    let want = ea * dl / (l - h);
    assert!(
        (f1.x - want).abs() < 1e-9 * want.max(1.0),
        "clamped: end force {f1:?} against {want} N"
    );
}

/// A bent, twisted rod with rest curvature and gravity: a configuration with every term active.
fn messy_rod() -> Rod {
    let n = 12;
    let mut p = params(0.5, n, 3e-3, 2e-3, 50.0, 0.04, 9.81);
    p.yield_curvature = Some(1.0);
    p.hardening = 0.5;
    let pts: Vec<Vector3<f64>> = (0..=n)
        .map(|i| {
            let s = i as f64 / n as f64;
            Vector3::new(
                0.4 * s,
                0.08 * (3.0 * s).sin(),
                -0.05 * (5.0 * s).cos() + 0.01 * s * s,
            )
        })
        .collect();
    let mut rod = Rod::from_polyline(p, pts, Vector3::z());
    rod.set_ends(
        clamp(Vector3::zeros(), Vector3::new(1.0, 0.2, 0.0), Vector3::z()),
        clamp(
            Vector3::new(0.38, 0.05, -0.03),
            Vector3::new(-1.0, 0.1, 0.3),
            Vector3::new(0.0, 0.6, 0.8),
        ),
    );
    // Give it plastic memory and twist, then perturb away from the construction state.
    let _ = rod.solve(&SolveOptions {
        max_iterations: 3,
        ..SolveOptions::default()
    });
    rod.plastic_update();
    let q: Vec<f64> = rod
        .unknowns()
        .iter()
        .enumerate()
        .map(|(i, v)| v + 1e-3 * ((i * 37 % 11) as f64 - 5.0) * if i % 4 == 3 { 50.0 } else { 1.0 })
        .collect();
    rod.set_unknowns(&q);
    rod
}

#[test]
fn analytic_gradient_and_hessian_match_finite_differences() {
    let rod = messy_rod();
    let q0 = rod.unknowns();
    let g = rod.gradient();
    let h = rod.hessian_dense();
    let step = 1e-6;
    let gscale = g.iter().map(|v| v.abs()).fold(0.0, f64::max);
    for i in 0..q0.len() {
        let mut qp = q0.clone();
        let mut qm = q0.clone();
        qp[i] += step;
        qm[i] -= step;
        let fd = (rod.energy_at(&qp) - rod.energy_at(&qm)) / (2.0 * step);
        assert!(
            (fd - g[i]).abs() < 1e-6 * gscale + 1e-7,
            "gradient {i}: analytic {} vs fd {fd}",
            g[i]
        );
        let mut rp = rod.clone();
        rp.set_unknowns(&qp);
        let mut rm = rod.clone();
        rm.set_unknowns(&qm);
        let (gp, gm) = (rp.gradient(), rm.gradient());
        for j in 0..q0.len() {
            let fdh = (gp[j] - gm[j]) / (2.0 * step);
            let scale =
                h[i][i].abs().max(h[j][j].abs()).sqrt() * h[i][i].abs().min(h[j][j].abs()).sqrt();
            assert!(
                (fdh - h[j][i]).abs() < 1e-5 * scale.max(1e-3) + 1e-6,
                "hessian ({j}, {i}): {} vs fd {fdh}",
                h[j][i]
            );
        }
    }
}

#[test]
fn energy_never_increases_along_the_line_search() {
    let mut rod = messy_rod();
    let rep = rod.solve(&SolveOptions::default()).expect("equilibrium");
    assert!(
        rep.energy_history.len() >= 3,
        "took several steps: {:?}",
        rep.energy_history
    );
    for w in rep.energy_history.windows(2) {
        assert!(
            w[1] <= w[0] + 1e-15 * w[0].abs().max(1.0),
            "energy rose from {} to {}",
            w[0],
            w[1]
        );
    }
    assert!(rep.max_force <= 1e-6 && rep.max_torque <= 1e-8);
}
