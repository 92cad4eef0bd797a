//! The clamps are second order: a heavy cable clamped horizontally at both ends converges to
//! the continuum solution (the planar heavy elastica, solved here independently by shooting)
//! with an observed order of about 2 in the edge length, and the generator's resolution of 80
//! edges per metre lands within 0.5 % of it.

use dlo::sim::rod::{End, Rod, RodParams, SolveOptions};
use nalgebra::{Unit, Vector3};

/// The case: EI 5e-3 N m^2, 0.5 N/m, a 0.5 m cable with its ends 0.35 m apart.
const EI: f64 = 5e-3;
const W: f64 = 0.5;
const LENGTH: f64 = 0.5;
const SPAN: f64 = 0.35;
const G: f64 = 9.81;

/// The planar heavy elastica from the left clamp to the middle, by RK4 in arc length `s`:
/// `theta' = kappa`, `EI kappa' = H sin(theta) - w (s - L/2) cos(theta)`, `x' = cos`,
/// `z' = sin`, where `(H, w (s - L/2))` is the force the cable beyond `s` exerts on the cable
/// before it (its vertical part vanishes at the middle by symmetry). Returns `(s, x, z)` at
/// every step and the end state `(theta, kappa, x, z)`.
fn shoot(kappa0: f64, h: f64, steps: usize) -> (Vec<[f64; 3]>, [f64; 4]) {
    let ds = 0.5 * LENGTH / steps as f64;
    let f = |s: f64, y: [f64; 4]| -> [f64; 4] {
        let (sin, cos) = y[0].sin_cos();
        [
            y[1],
            (h * sin - W * (s - 0.5 * LENGTH) * cos) / EI,
            cos,
            sin,
        ]
    };
    let add =
        |y: [f64; 4], k: [f64; 4], a: f64| -> [f64; 4] { std::array::from_fn(|i| y[i] + a * k[i]) };
    let mut y = [0.0, kappa0, 0.0, 0.0];
    let mut out = vec![[0.0, 0.0, 0.0]];
    for i in 0..steps {
        let s = i as f64 * ds;
        let k1 = f(s, y);
        let k2 = f(s + 0.5 * ds, add(y, k1, 0.5 * ds));
        let k3 = f(s + 0.5 * ds, add(y, k2, 0.5 * ds));
        let k4 = f(s + ds, add(y, k3, ds));
        y = std::array::from_fn(|j| y[j] + ds / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]));
        out.push([s + ds, y[2], y[3]]);
    }
    (out, y)
}

/// The continuum solution: Newton on the clamp curvature and the horizontal force so that the
/// cable is horizontal at the middle, at half the span. Starts from `guess`.
fn heavy_elastica(guess: (f64, f64), steps: usize) -> Vec<[f64; 3]> {
    let residual = |k: f64, h: f64| {
        let (_, y) = shoot(k, h, steps);
        [y[0], y[2] - 0.5 * SPAN]
    };
    let (mut k, mut h) = guess;
    for _ in 0..50 {
        let r = residual(k, h);
        if r[0].abs() < 1e-13 && r[1].abs() < 1e-14 {
            return shoot(k, h, steps).0;
        }
        let e = 1e-7;
        let (rk, rh) = (residual(k + e, h), residual(k, h + e));
        let j = [
            [(rk[0] - r[0]) / e, (rh[0] - r[0]) / e],
            [(rk[1] - r[1]) / e, (rh[1] - r[1]) / e],
        ];
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        k -= (j[1][1] * r[0] - j[0][1] * r[1]) / det;
        h -= (j[0][0] * r[1] - j[1][0] * r[0]) / det;
    }
    panic!("the shooting method did not converge from {guess:?}");
}

/// The rod of `edges` edges clamped horizontally at both ends, at equilibrium.
fn clamped_rod(edges: usize) -> Rod {
    let p = RodParams {
        length: RodParams::length_for_held(LENGTH, edges, 2),
        edges,
        bending_stiffness: EI,
        twisting_stiffness: EI,
        stretching_stiffness: 1e5,
        linear_density: W / G,
        gravity: [0.0, 0.0, -G],
        yield_curvature: None,
        hardening: 1.0,
    };
    let h = p.length / edges as f64;
    // Start from a sagging arc of the right length through both clamps.
    let pts: Vec<Vector3<f64>> = (0..=edges)
        .map(|i| {
            let s = (i as f64 - 0.5) * h / LENGTH; // 0 and 1 at the clamp points
            let a = std::f64::consts::PI * s;
            Vector3::new(SPAN * s, 0.0, -0.25 * LENGTH * a.sin())
        })
        .collect();
    let mut rod = Rod::from_polyline(p, pts, Vector3::y());
    let clamp = |x: f64, d: f64| End::Clamped {
        position: Vector3::new(x, 0.0, 0.0),
        direction: Unit::new_normalize(Vector3::new(d, 0.0, 0.0)),
        material: Vector3::y(),
    };
    rod.set_ends(clamp(0.0, 1.0), clamp(SPAN, -1.0));
    rod.solve(&SolveOptions {
        force_tolerance: 1e-9,
        torque_tolerance: 1e-10,
        max_iterations: 400,
    })
    .expect("equilibrium");
    rod
}

/// Sag at the middle (the middle node of an even number of edges) [m].
fn sag(rod: &Rod) -> f64 {
    let x = rod.held_polyline();
    -x[x.len() / 2].z
}

#[test]
fn clamped_heavy_cable_converges_at_second_order_to_the_heavy_elastica() {
    let n = 40; // 80 edges per metre, the generator's resolution
    let rods: Vec<Rod> = [n, 2 * n, 4 * n].iter().map(|&e| clamped_rod(e)).collect();
    let sags: Vec<f64> = rods.iter().map(sag).collect();
    let order = ((sags[0] - sags[1]) / (sags[1] - sags[2])).abs().log2();

    // The continuum reference, started from the finest rod's clamp curvature and horizontal
    // force (the force the clamp exerts is minus the cable's pull on it).
    let fine = &rods[2];
    let kappa0 = -fine.curvatures()[1];
    let h0 = -fine.end_forces().0.x;
    let reference = heavy_elastica((kappa0, h0), 20_000);
    let want = -reference.last().unwrap()[2];
    let errors: Vec<f64> = sags.iter().map(|s| (s - want) / want).collect();
    println!(
        "sags {sags:?}, reference {want}, relative errors {errors:?}, observed order {order:.3}"
    );
    assert!(order >= 1.8, "observed order {order:.3} (sags {sags:?})");
    assert!(
        errors[0].abs() < 0.005,
        "80 edges per metre: sag {} against {want} ({:.3} %)",
        sags[0],
        100.0 * errors[0]
    );
    // Each refinement divides the error by about four.
    assert!(
        errors[1].abs() < 0.35 * errors[0].abs() && errors[2].abs() < 0.35 * errors[1].abs(),
        "{errors:?}"
    );

    // The whole shape at 80 edges per metre: every node against the reference at its arc
    // length (the nodes of the held polyline sit at (k - 1/2) h from the clamp).
    let rod = &rods[0];
    let x = rod.held_polyline();
    let h = rod.rest_edge_length();
    let ds = reference[1][0];
    let mut worst = 0.0f64;
    for (k, p) in x.iter().enumerate().take(n / 2 + 1).skip(1) {
        let s = (k as f64 - 0.5) * h;
        let i = ((s / ds) as usize).min(reference.len() - 2);
        let t = (s - reference[i][0]) / ds;
        let (rx, rz) = (
            reference[i][1] * (1.0 - t) + reference[i + 1][1] * t,
            reference[i][2] * (1.0 - t) + reference[i + 1][2] * t,
        );
        worst = worst.max(((p.x - rx).powi(2) + (p.z - rz).powi(2)).sqrt());
    }
    println!("largest node deviation at 80 edges per metre: {worst:.3e} m");
    assert!(
        worst < 0.005 * want,
        "largest deviation from the heavy elastica {worst:.3e} m (sag {want:.4} m)"
    );
}
