//! The elastic rod against closed-form mechanics: a cantilever's sag, pure bending into an
//! arc, the catenary, uniform twist; exact derivatives; monotone line search.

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
    SolveOptions { force_tolerance: 1e-9, torque_tolerance: 1e-9, max_iterations: 200 }
}

fn clamp(position: Vector3<f64>, direction: Vector3<f64>, material: Vector3<f64>) -> End {
    End::Clamped { position, direction: Unit::new_normalize(direction), material }
}

#[test]
fn cantilever_tip_sag_is_w_l4_over_8_ei() {
    // L = 1 m, EI = 1 N m^2, w = 8e-3 N/m: sag 1e-3 m (small-deflection regime).
    let (l, ei, w) = (1.0, 1.0, 8e-3);
    let g = 9.81;
    let p = params(l, 200, ei, ei, 1e4, w / g, g);
    let mut rod = Rod::straight(p, Vector3::zeros(), Vector3::x_axis(), Vector3::y());
    rod.set_ends(clamp(Vector3::zeros(), Vector3::x(), Vector3::y()), End::Free);
    let rep = rod.solve(&tight()).expect("equilibrium");
    let tip = rod.nodes().last().unwrap();
    let want = w * l.powi(4) / (8.0 * ei);
    let sag = -tip.z;
    assert!((sag - want).abs() < 0.02 * want, "tip sag {sag:.6e} m, closed form {want:.6e} m");
    assert!(rep.max_force <= 1e-9);
}

#[test]
fn end_moment_bends_into_an_arc_of_curvature_m_over_ei() {
    let (l, ei, m) = (1.0, 0.5, 0.6); // curvature 1.2 /m, total turn 1.2 rad
    let p = params(l, 100, ei, ei, 1e4, 0.0, 0.0);
    let mut rod = Rod::straight(p, Vector3::zeros(), Vector3::x_axis(), Vector3::y());
    rod.set_ends(clamp(Vector3::zeros(), Vector3::x(), Vector3::y()), End::Free);
    // Load continuation: the elastic equilibrium does not depend on the path.
    for k in 1..=12 {
        let moment = m * k as f64 / 12.0;
        rod.set_end_moment(Some(EndMoment { axis: Vector3::z_axis(), reference: Vector3::x_axis(), magnitude: moment }));
        rod.solve(&tight()).expect("equilibrium");
    }
    let want = m / ei;
    let x = rod.nodes();
    for k in 1..x.len() - 1 {
        // Circumscribed circle of three consecutive nodes: curvature 2 sin(angle) / chord.
        let (a, b, c) = (x[k - 1], x[k], x[k + 1]);
        let cross = (b - a).cross(&(c - b)).norm();
        let curvature = 2.0 * cross / ((b - a).norm() * (c - b).norm() * (c - a).norm());
        assert!((curvature - want).abs() < 0.01 * want, "node {k}: curvature {curvature} vs {want}");
        assert!(x[k].z.abs() < 1e-9, "stays in the plane");
    }
}

/// `a` with `2 a sinh(D / 2a) = L` (bisection; the left side decreases in `a`).
fn catenary_parameter(span: f64, length: f64) -> f64 {
    let (mut lo, mut hi) = (1e-3, 1e3);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if 2.0 * mid * (span / (2.0 * mid)).sinh() > length { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

#[test]
fn slack_inextensible_rod_hangs_as_a_catenary() {
    let (l, span, n): (f64, f64, usize) = (1.0, 0.8, 100);
    let p = params(l, n, 1e-7, 1e-7, 1e4, 0.1, 9.81);
    // Start from the circular arc of length L through both ends (sagging down).
    let (mut lo, mut hi) = (1e-6, std::f64::consts::PI);
    for _ in 0..200 {
        // half-angle phi with chord/arc = sin(phi)/phi = span/l
        let mid = 0.5 * (lo + hi);
        if mid.sin() / mid > span / l { lo = mid } else { hi = mid }
    }
    let phi = 0.5 * (lo + hi);
    let radius = l / (2.0 * phi);
    let pts: Vec<Vector3<f64>> = (0..=n)
        .map(|i| {
            let a = -phi + 2.0 * phi * i as f64 / n as f64;
            Vector3::new(span / 2.0 + radius * a.sin(), 0.0, radius * phi.cos() - radius * a.cos())
        })
        .collect();
    let mut rod = Rod::from_polyline(p, pts, Vector3::y());
    rod.set_ends(End::Pinned { position: Vector3::zeros() }, End::Pinned { position: Vector3::new(span, 0.0, 0.0) });
    rod.solve(&SolveOptions { force_tolerance: 1e-9, torque_tolerance: 1e-9, max_iterations: 400 }).expect("equilibrium");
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
    assert!(worst < 0.01 * span, "largest deviation from the catenary {worst:.3e} m");
    assert!(rod.max_strain() < 1e-4, "nearly inextensible");
}

#[test]
fn twisting_one_end_gives_a_uniform_twist_rate() {
    let (l, n) = (1.0, 50);
    let p = params(l, n, 1.0, 0.8, 1e4, 0.0, 0.0);
    let mut rod = Rod::straight(p, Vector3::zeros(), Vector3::x_axis(), Vector3::y());
    let start = clamp(Vector3::zeros(), Vector3::x(), Vector3::y());
    let end_at = |phi: f64| clamp(Vector3::new(l, 0.0, 0.0), -Vector3::x(), Vector3::new(0.0, phi.cos(), phi.sin()));
    // The clamped edges' frames sit at their midpoints: the twisted length is L - l_e.
    let twisted_length = l - l / n as f64;
    // 6 rad (almost a full turn) in three steps, so the angle is followed past pi.
    let mut phi = 0.0;
    for _ in 0..3 {
        phi += 2.0;
        rod.set_ends(start, end_at(phi));
        rod.solve(&tight()).expect("equilibrium");
        let rates = rod.twist_rates();
        let want = phi / twisted_length;
        for r in &rates {
            assert!((r - want).abs() < 1e-6 * want, "twist rate {r} vs {want}");
        }
    }
    // Still straight.
    assert!(rod.nodes().iter().all(|p| p.y.abs() < 1e-9 && p.z.abs() < 1e-9));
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
            Vector3::new(0.4 * s, 0.08 * (3.0 * s).sin(), -0.05 * (5.0 * s).cos() + 0.01 * s * s)
        })
        .collect();
    let mut rod = Rod::from_polyline(p, pts, Vector3::z());
    rod.set_ends(
        clamp(Vector3::zeros(), Vector3::new(1.0, 0.2, 0.0), Vector3::z()),
        clamp(Vector3::new(0.38, 0.05, -0.03), Vector3::new(-1.0, 0.1, 0.3), Vector3::new(0.0, 0.6, 0.8)),
    );
    // Give it plastic memory and twist, then perturb away from the construction state.
    let _ = rod.solve(&SolveOptions { max_iterations: 3, ..SolveOptions::default() });
    rod.plastic_update();
    let q: Vec<f64> = rod.unknowns().iter().enumerate().map(|(i, v)| v + 1e-3 * ((i * 37 % 11) as f64 - 5.0) * if i % 4 == 3 { 50.0 } else { 1.0 }).collect();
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
        assert!((fd - g[i]).abs() < 1e-6 * gscale + 1e-7, "gradient {i}: analytic {} vs fd {fd}", g[i]);
        let mut rp = rod.clone();
        rp.set_unknowns(&qp);
        let mut rm = rod.clone();
        rm.set_unknowns(&qm);
        let (gp, gm) = (rp.gradient(), rm.gradient());
        for j in 0..q0.len() {
            let fdh = (gp[j] - gm[j]) / (2.0 * step);
            let scale = h[i][i].abs().max(h[j][j].abs()).sqrt() * h[i][i].abs().min(h[j][j].abs()).sqrt();
            assert!((fdh - h[j][i]).abs() < 1e-5 * scale.max(1e-3) + 1e-6, "hessian ({j}, {i}): {} vs fd {fdh}", h[j][i]);
        }
    }
}

#[test]
fn energy_never_increases_along_the_line_search() {
    let mut rod = messy_rod();
    let rep = rod.solve(&SolveOptions::default()).expect("equilibrium");
    assert!(rep.energy_history.len() >= 3, "took several steps: {:?}", rep.energy_history);
    for w in rep.energy_history.windows(2) {
        assert!(w[1] <= w[0] + 1e-15 * w[0].abs().max(1.0), "energy rose from {} to {}", w[0], w[1]);
    }
    assert!(rep.max_force <= 1e-6 && rep.max_torque <= 1e-8);
}
