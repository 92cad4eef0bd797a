//! Measuring, below the benchmarks and the experiments that both use it: a median wall time,
//! a model's inference times, and synthetic samples to time them on. Nothing here prints.

use std::time::Instant;

use nalgebra::Vector3;

use crate::dataset::Sample;
use crate::geometry::EulerXyz;

/// Median of `f`'s wall time over `reps` runs after `warmup` runs [s].
pub(crate) fn median_time<F: FnMut()>(warmup: usize, reps: usize, mut f: F) -> f64 {
    for _ in 0..warmup {
        f();
    }
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

/// A synthetic sample that looks like the paper's: a sagging cable between two grippers,
/// moved a little.
pub fn synthetic_sample(rng: &mut crate::rng::Rng) -> Sample {
    let rot = |rng: &mut crate::rng::Rng| {
        EulerXyz::new(rng.normal() * 0.3, rng.normal() * 0.3, rng.normal() * 0.3).to_matrix()
    };
    let t0 = Vector3::new(
        rng.normal() * 0.02,
        0.4 + rng.normal() * 0.02,
        rng.normal() * 0.02,
    );
    let t1 = t0 + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.02;
    let sag0 = 0.1 + rng.normal() * 0.01;
    let sag1 = sag0 + rng.normal() * 0.02;
    let state = |t: Vector3<f64>, sag: f64| {
        std::array::from_fn(|i| {
            let s = i as f64 / 63.0;
            t * s + Vector3::new(0.0, 0.0, -sag * (std::f64::consts::PI * s).sin())
        })
    };
    Sample {
        r_left_0: rot(rng),
        r_right_0: rot(rng),
        t_left_0: t0,
        state_0: state(t0, sag0),
        r_left_1: rot(rng),
        r_right_1: rot(rng),
        t_left_1: t1,
        state_1: state(t1, sag1),
    }
}

/// `n` [`synthetic_sample`]s drawn from `seed`.
pub fn synthetic_samples(n: usize, seed: u64) -> Vec<Sample> {
    let mut rng = crate::rng::Rng::new(seed);
    (0..n).map(|_| synthetic_sample(&mut rng)).collect()
}

/// Median time per call [ms] of a model (the paper's size, untrained) on the fast path at
/// each batch size; `reps` calls per size after warm-up (0: chosen by size).
pub(crate) fn inference_times(
    kind: crate::model::ModelKind,
    batches: &[usize],
    reps: usize,
) -> anyhow::Result<Vec<(usize, f64)>> {
    use crate::features::Features;
    use crate::model::fast::{FastModel, Inputs};
    use crate::model::{Model, ModelSpec};
    let n = batches.iter().copied().max().unwrap_or(1);
    let samples = synthetic_samples(n, 3);
    let f = Features::fit(kind.paper_representation(), &samples);
    let model = Model::new(
        ModelSpec::paper(kind),
        f.clone(),
        0,
        &candle_core::Device::Cpu,
    )?;
    let fast = FastModel::of(&model)?;
    let table = f.table(&samples);
    let mut out = Vec::new();
    for &b in batches {
        let x = Inputs::gather(&table, &(0..b).collect::<Vec<_>>());
        let r = if reps > 0 {
            reps
        } else {
            (2000 / b.max(1)).clamp(3, 200)
        };
        let t = if b == 1 || b >= 16 { 2 } else { 1 };
        out.push((
            b,
            1e3 * median_time(2, r, || {
                std::hint::black_box(fast.forward_parallel(&x, t));
            }),
        ));
    }
    Ok(out)
}
