//! Benchmarks that print numbers (`dlo bench ...`). Tests never assert timings; these do not
//! assert anything, they measure.

use std::time::Instant;

use nalgebra::Vector3;

use crate::dataset::tsv::{read_split, write_split};
use crate::dataset::{COLUMNS, Sample};
use crate::geometry::EulerXyz;
use crate::measure::{median_time, synthetic_samples};

fn synthetic_sample(k: usize) -> Sample {
    let f = |i: usize| (((i * 2654435761 + k * 40503) % 100_000) as f64) / 100_000.0 - 0.5;
    let state = |o: usize| {
        std::array::from_fn(|i| {
            Vector3::new(
                f(o + 3 * i) * 0.5,
                f(o + 3 * i + 1) * 0.2,
                f(o + 3 * i + 2) * 0.2,
            )
        })
    };
    Sample {
        r_left_0: EulerXyz::new(f(1), f(2), f(3)).to_matrix(),
        r_right_0: EulerXyz::new(f(4), f(5), f(6)).to_matrix(),
        t_left_0: Vector3::new(f(7), f(8), f(9)),
        state_0: state(10),
        r_left_1: EulerXyz::new(f(11), f(12), f(13)).to_matrix(),
        r_right_1: EulerXyz::new(f(14), f(15), f(16)).to_matrix(),
        t_left_1: Vector3::new(f(17), f(18), f(19)),
        state_1: state(300),
    }
}

/// What a benchmark printed, and its figures for `--json` (a `Deref` to the text).
#[derive(Debug, Clone)]
pub struct BenchOutput {
    /// The lines `dlo bench` prints.
    pub text: String,
    /// The same figures as one JSON object (times in ms unless a key says otherwise).
    pub json: serde_json::Value,
}

impl std::ops::Deref for BenchOutput {
    type Target = String;
    fn deref(&self) -> &String {
        &self.text
    }
}

impl std::fmt::Display for BenchOutput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

fn cpu_json() -> serde_json::Value {
    serde_json::json!({
        "cpu": crate::provenance::cpu_model(),
        "git_commit": crate::provenance::commit(),
    })
}

fn with_machine(mut v: serde_json::Value) -> serde_json::Value {
    if let (Some(o), serde_json::Value::Object(m)) = (v.as_object_mut(), cpu_json()) {
        o.extend(m);
    }
    v
}

/// Writes a synthetic split of about `megabytes` MB and times writing and reading it.
pub fn dataset_io(megabytes: f64) -> std::io::Result<BenchOutput> {
    let dir = std::env::temp_dir().join(format!("dlo-bench-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("train.tsv");
    // 426 numbers of 24-25 bytes each per line.
    let per_line = COLUMNS as f64 * 24.6;
    let n = ((megabytes * 1e6) / per_line).ceil() as usize;
    let samples: Vec<Sample> = (0..n).map(synthetic_sample).collect();
    let t_write = Instant::now();
    write_split(&path, &samples).map_err(std::io::Error::other)?;
    let write_s = t_write.elapsed().as_secs_f64();
    let size = std::fs::metadata(&path)?.len() as f64 / 1e6;
    let read_s = median_time(1, 5, || {
        let _ = read_split(&path);
    });
    let back = read_split(&path).map_err(std::io::Error::other)?;
    let _ = std::fs::remove_dir_all(&dir);
    let text = format!(
        "dataset io: {n} samples, {size:.1} MB split\n  write {write_s:.3} s ({:.0} MB/s)\n  read + validate (median of 5) {read_s:.3} s ({:.0} MB/s), {} samples read back\n",
        size / write_s,
        size / read_s,
        back.len()
    );
    let json = with_machine(serde_json::json!({
        "bench": "io",
        "samples": n,
        "megabytes": size,
        "write_s": write_s,
        "write_mb_per_s": size / write_s,
        "read_s": read_s,
        "read_mb_per_s": size / read_s,
        "read_back": back.len(),
    }));
    Ok(BenchOutput { text, json })
}

/// Median time of one equilibrium solve of the two-wire 50 cable from a warm start: the
/// cable is settled at a standard pose, then each solve follows a small random gripper
/// move (one continuation sub-step: up to 1 cm and 6 degrees).
pub fn sim_solve(rig: &crate::robot::Rig, solves: usize) -> anyhow::Result<BenchOutput> {
    use crate::sim::{Cable, Grip, preset};
    use nalgebra::{Isometry3, UnitQuaternion};
    let p = preset("two-wire-50").map_err(anyhow::Error::msg)?;
    let (right, left) = rig.standard_poses(0.4);
    let mut cable = Cable::settle(&p, Grip::along(rig.cable_direction), right, left)?;
    let mut rng = crate::rng::Rng::new(7);
    let mut times = Vec::with_capacity(solves);
    let mut iters = 0;
    for _ in 0..solves {
        // A move within one sub-step, around the standard pose.
        let dl = rng.unit_vector() * rng.range(0.0, 0.01);
        let rot =
            UnitQuaternion::from_scaled_axis(rng.unit_vector() * rng.range(0.0, 6f64.to_radians()));
        let l = Isometry3::from_parts(
            (cable.left_tcp().translation.vector + dl).into(),
            rot * cable.left_tcp().rotation,
        );
        let back = (l.translation.vector - left.translation.vector).norm() > 0.05;
        let l = if back { left } else { l };
        let r = *cable.right_tcp();
        let t = Instant::now();
        let stats = cable.move_to(&r, &l)?;
        times.push(t.elapsed().as_secs_f64() / stats.substeps as f64);
        iters += stats.newton_iterations;
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let median = times[times.len() / 2];
    let p90 = times[times.len() * 9 / 10];
    let text = format!(
        "sim: two-wire 50 ({} edges), {} warm-start solves\n  median {:.2} ms per solve (p90 {:.2} ms), {:.1} Newton iterations per solve (target <= 5 ms)\n",
        p.edges(),
        solves,
        median * 1e3,
        p90 * 1e3,
        iters as f64 / solves as f64
    );
    let json = with_machine(serde_json::json!({
        "bench": "sim",
        "edges": p.edges(),
        "solves": solves,
        "median_ms": median * 1e3,
        "p90_ms": p90 * 1e3,
        "newton_iterations_per_solve": iters as f64 / solves as f64,
    }));
    Ok(BenchOutput { text, json })
}

/// Training throughput (samples/s) of a model at batch 128 in `precision`; with bf16, the
/// f32 run in the same process first, the ratio between them, and the path that ran.
pub fn train_throughput(
    kind: crate::model::ModelKind,
    steps: usize,
    threads: usize,
    precision: crate::model::fast::bf16::Precision,
) -> anyhow::Result<BenchOutput> {
    use crate::features::Features;
    use crate::model::fast::bf16::{self, Precision};
    use crate::model::fast::ops::product_counters;
    use crate::model::fast::{FastModel, Inputs};
    use crate::model::{Model, ModelSpec};
    use crate::train::adam::{Adam, AdamParams};
    use candle_core::Device;
    let samples = synthetic_samples(128 * 16, 1);
    let f = Features::fit(kind.paper_representation(), &samples);
    let table = f.table(&samples);
    let model = Model::new(ModelSpec::paper(kind), f, 0, &Device::Cpu)?;
    let runs = std::cell::RefCell::new(Vec::new());
    let run = |p: Precision| -> anyhow::Result<(f64, String, StepCost)> {
        // As training makes it: in bf16 with the weights' bf16 copies.
        let mut fast = bf16::with_precision(p, || FastModel::of(&model))?;
        let mut opt = Adam::new(&fast.params, AdamParams::default());
        let mut grads = Vec::new();
        let (mut tg, mut to) = (0.0, 0.0);
        // One step before the clock starts: buffers, and the bf16 path's primitives.
        bf16::with_precision(p, || {
            let x = Inputs::gather(&table, &(0..128).collect::<Vec<_>>());
            let (_, parts) = fast.loss_and_grad(&x, threads, &mut grads);
            grads[..parts].iter_mut().for_each(|g| g.clear());
        });
        // The rate from steps with the product counters off (training runs without them:
        // their two clock reads a product cost the IN-biLSTM's 16 k small products per step
        // about 1 %), then what the products cost from a quarter as many counted steps.
        let step = |s: usize, grads: &mut Vec<_>, fast: &mut FastModel, opt: &mut Adam| {
            let idx: Vec<usize> = (0..128).map(|i| (s * 128 + i) % table.len).collect();
            let x = Inputs::gather(&table, &idx);
            let t = Instant::now();
            let (_, parts) = bf16::with_precision(p, || fast.loss_and_grad(&x, threads, grads));
            let tg = t.elapsed().as_secs_f64();
            let t = Instant::now();
            opt.step_sum(&mut fast.params, &mut grads[..parts]);
            (tg, t.elapsed().as_secs_f64())
        };
        let start = Instant::now();
        for s in 0..steps {
            let (g, o) = step(s, &mut grads, &mut fast, &mut opt);
            (tg, to) = (tg + g, to + o);
        }
        let total = start.elapsed().as_secs_f64();
        let counted = (steps / 4).max(1);
        product_counters::start();
        for s in steps..steps + counted {
            step(s, &mut grads, &mut fast, &mut opt);
        }
        let (macs, in_products) = product_counters::stop();
        let shapes = costliest_shapes(&product_counters::by_shape(), counted, "step", in_products);
        let per = |x: f64| 1e3 * x / steps as f64;
        let rate = (steps * 128) as f64 / total;
        // The products that stay f32 by design: their thread time and multiply-adds.
        let (f32_seconds, f32_macs) = product_counters::by_shape()
            .iter()
            .filter(|s| s.shape.runs_in_f32())
            .fold((0.0, 0.0), |(t, m), s| {
                (t + s.seconds, m + (s.shape.macs() * s.calls) as f64)
            });
        let cost = StepCost {
            flops: 2.0 * macs as f64 / counted as f64,
            in_products: in_products / counted as f64,
            in_f32_products: f32_seconds / counted as f64,
            in_f32_flops: 2.0 * f32_macs / counted as f64,
            wall: tg / steps as f64,
            adam: to / steps as f64,
            threads: threads.min(128) as f64,
        };
        let line = format!(
            "train {} ({p}): {rate:.0} samples/s (batch 128, {threads} threads, {steps} steps; per step: forward+backward {:.2} ms, Adam {:.2} ms)\n  products: {:.1} GFLOP per step at {:.0} GFLOP/s, {:.0} % of the threads' time\n",
            kind.label(),
            per(tg),
            per(to),
            cost.flops * 1e-9,
            cost.flops / cost.in_products.max(1e-12) * 1e-9,
            100.0 * cost.in_products / (cost.threads * cost.wall).max(1e-12),
        );
        runs.borrow_mut().push(serde_json::json!({
            "precision": p.to_string(),
            "samples_per_s": rate,
            "forward_backward_ms": per(tg),
            "adam_ms": per(to),
            "gflop_per_step": cost.flops * 1e-9,
            "products_gflops": cost.flops / cost.in_products.max(1e-12) * 1e-9,
            "products_share_of_threads_time": cost.in_products / (cost.threads * cost.wall).max(1e-12),
        }));
        Ok((rate, line + &shapes, cost))
    };
    let mut out = String::new();
    if precision == Precision::Bf16 {
        out.push_str(&format!("{}\n", bf16::describe(Precision::Bf16)));
        let (f32_rate, f32_line, _) = run(Precision::F32)?;
        let (bf_rate, bf_line, cost) = run(Precision::Bf16)?;
        out.push_str(&f32_line);
        out.push_str(&bf_line);
        out.push_str(&format!(
            "bf16 / f32, same process: {:.2}x\n",
            bf_rate / f32_rate
        ));
        out.push_str(&square_product_rates());
        let peak = square_bf16_peak_both_cores();
        out.push_str(&format!(
            "the unit's peak: a 1024^3 product of bf16 operands on each core at once, best of eight: {:.0} GFLOP/s together\n",
            peak * 1e-9
        ));
        if let Some(target) = train_target(kind) {
            // The floor: the bf16 products at the unit's peak, everything else as measured
            // (the products that stay f32 too, at their share of the step's wall time).
            let rest = ((cost.threads * cost.wall - cost.in_products) / cost.threads).max(0.0);
            let in_f32 = cost.in_f32_products / cost.threads;
            let at_peak = (cost.flops - cost.in_f32_flops).max(0.0) / peak;
            let floor = 128.0 / (at_peak + in_f32 + rest + cost.adam);
            let met = if bf_rate >= target { "met" } else { "missed" };
            out.push_str(&format!(
                "target {target:.0} samples/s: {met}. Floor with today's work outside the bf16 products: those at the unit's peak take {:.2} ms per step, the products kept in f32 {:.2} ms as measured, the rest {:.2} ms (elementwise work, softmax, norms, conversions, hand-offs) and Adam {:.2} ms: at most {floor:.0} samples/s\n",
                1e3 * at_peak,
                1e3 * in_f32,
                1e3 * rest,
                1e3 * cost.adam,
            ));
        }
    } else {
        out.push_str(&run(Precision::F32)?.1);
    }
    let json = with_machine(serde_json::json!({
        "bench": "train",
        "model": kind.label(),
        "batch": 128,
        "threads": threads,
        "steps": steps,
        "runs": runs.take(),
    }));
    Ok(BenchOutput { text: out, json })
}

/// The product shapes of `steps` counted steps (or calls: `per` names them), whose products
/// took `in_products` seconds of thread time, that took at least 1 % of that time, at most 12,
/// the costliest first, one line each: calls per step, time per call, rate, and share of the
/// products' time.
fn costliest_shapes(
    shapes: &[crate::model::fast::ops::product_counters::ShapeCost],
    steps: usize,
    per: &str,
    in_products: f64,
) -> String {
    let shown = shapes
        .iter()
        .take(12)
        .take_while(|s| s.seconds >= 0.01 * in_products);
    let mut out = format!(
        "  product shapes from 1 % of the products' time (of {}; calls per {per}, time per call, rate, share):\n",
        shapes.len()
    );
    for s in shown {
        let calls = s.calls.max(1) as f64;
        out.push_str(&format!(
            "    {}: {:.0} calls, {:.1} us each, {:.0} GFLOP/s, {:.1} %\n",
            s.shape,
            calls / steps.max(1) as f64,
            1e6 * s.seconds / calls,
            2.0 * s.shape.macs() as f64 * calls / s.seconds.max(1e-12) * 1e-9,
            100.0 * s.seconds / in_products.max(1e-12),
        ));
    }
    out
}

/// What one training step cost: its products' floating-point work, the threads' time
/// inside them (and inside those kept in f32, with their work), and the step's wall time
/// (forward and backward; Adam apart).
struct StepCost {
    flops: f64,
    in_products: f64,
    in_f32_products: f64,
    in_f32_flops: f64,
    wall: f64,
    adam: f64,
    threads: f64,
}

/// The learning issue's bf16 inference targets: (batch, ms per call).
fn bf16_inference_target(kind: crate::model::ModelKind) -> Option<(usize, f64)> {
    use crate::model::ModelKind;
    match kind {
        ModelKind::Transformer => Some((512, 120.0)),
        ModelKind::Inbilstm => Some((512, 70.0)),
        ModelKind::Jacmlp => Some((1, 0.050)),
        _ => None,
    }
}

/// The learning issue's bf16 training targets at batch 128 (samples/s).
fn train_target(kind: crate::model::ModelKind) -> Option<f64> {
    use crate::model::ModelKind;
    match kind {
        ModelKind::Transformer | ModelKind::Inbilstm => Some(2500.0),
        ModelKind::Mlp => Some(100_000.0),
        _ => None,
    }
}

/// The bf16 rate (FLOP/s) of both cores together, each multiplying its own 1024^3 product of
/// bf16 operands at the same time (the best of eight rounds, conversions outside the clock):
/// the unit's peak on this machine. Without the AMX path, the same with the products as the
/// bf16 path computes them (its conversions inside).
fn square_bf16_peak_both_cores() -> f64 {
    use crate::model::fast::bf16::{self, Precision};
    use crate::model::fast::ops;
    let n = 1024;
    let a = square_operand(n);
    // On whole cache lines, as the networks' bf16 operands are.
    let a16 = bf16::AlignedBf16::of(&a);
    let mut best = f64::INFINITY;
    for round in 0..9 {
        let t = Instant::now();
        std::thread::scope(|s| {
            for _ in 0..2 {
                s.spawn(|| {
                    let mut c = vec![0.0f32; n * n];
                    bf16::with_precision(Precision::Bf16, || {
                        if !bf16::square_product_bf16(n, &a16, &a16, &mut c) {
                            ops::matmul_packed(
                                n,
                                n,
                                n,
                                &a,
                                n,
                                false,
                                &a,
                                n,
                                false,
                                Some(&a16),
                                &mut c,
                                n,
                                false,
                            )
                        }
                    });
                });
            }
        });
        // The first round builds oneDNN's primitive.
        if round > 0 {
            best = best.min(t.elapsed().as_secs_f64());
        }
    }
    2.0 * 2.0 * (n * n * n) as f64 / best
}

/// The `n x n` operand of the square products that measure the units.
fn square_operand(n: usize) -> Vec<f32> {
    (0..n * n)
        .map(|i| ((i * 7919) % 1000) as f32 * 1e-3 - 0.5)
        .collect()
}

/// The rate of one large square product (1024^3) on one core in f32 and in bf16: what the
/// units give on a shape that suits them, next to the networks' own products.
pub(crate) fn square_product_rates() -> String {
    use crate::model::fast::bf16::{self, Precision};
    use crate::model::fast::ops;
    let n = 1024;
    let a = square_operand(n);
    let mut c = vec![0.0f32; n * n];
    let mut line = String::from("one 1024^3 product on one core:");
    for p in [Precision::F32, Precision::Bf16] {
        let mut times = Vec::new();
        for _ in 0..6 {
            let t = Instant::now();
            bf16::with_precision(p, || {
                ops::matmul(n, n, n, &a, n, false, &a, n, false, &mut c, n, false)
            });
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let rate = 2.0 * (n * n * n) as f64 / times[times.len() / 2] * 1e-9;
        line.push_str(&format!(" {p} {rate:.0} GFLOP/s"));
    }
    line.push_str(" (bf16 includes converting both operands)\n");
    line
}

/// Inference time per call of each model at batch 1, 16, 128 and 512 on the fast path
/// (median of many calls after warm-up), next to the candle reference path and the
/// targets of the learning issue.
pub fn inference(
    kinds: &[crate::model::ModelKind],
    threads: usize,
    precision: crate::model::fast::bf16::Precision,
) -> anyhow::Result<BenchOutput> {
    use crate::features::Features;
    use crate::model::fast::bf16::{self, Precision};
    use crate::model::fast::{FastModel, Inputs};
    use crate::model::{Model, ModelKind, ModelSpec};
    use candle_core::Device;
    use std::fmt::Write;
    let samples = synthetic_samples(512, 3);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "inference [ms per call], fast path ({threads} threads at batch 1 and from 16) vs the candle reference"
    );
    let bf = precision == Precision::Bf16;
    if bf {
        let _ = writeln!(out, "{}", bf16::describe(Precision::Bf16));
    }
    let _ = writeln!(
        out,
        "{:<12} {:>6} {:>10} {:>10} {:>8}{}   target (batch 1 / batch 512)",
        "model",
        "batch",
        "fast",
        "candle",
        "ratio",
        if bf { "       bf16  f32/bf16" } else { "" }
    );
    let mut peak: Option<f64> = None;
    let mut rows = Vec::new();
    for &kind in kinds {
        let f = Features::fit(kind.paper_representation(), &samples);
        let model = Model::new(ModelSpec::paper(kind), f.clone(), 0, &Device::Cpu)?;
        let fast = FastModel::of(&model)?;
        // The bf16 model as `dlo eval --precision bf16` makes it (its weights converted once).
        let fast_bf = if bf {
            Some(bf16::with_precision(Precision::Bf16, || {
                FastModel::of(&model)
            })?)
        } else {
            None
        };
        let table = f.table(&samples);
        let target = match kind {
            ModelKind::Mlp => "0.040 / 6",
            ModelKind::Jacmlp => "0.080 / 14",
            ModelKind::Transformer => "0.8 / 1200",
            ModelKind::Inbilstm => "0.8 / 480",
            // The issue set targets for the paper's four only.
            _ => "-",
        };
        for batch in [1usize, 16, 128, 512] {
            let idx: Vec<usize> = (0..batch).collect();
            let x = Inputs::gather(&table, &idx);
            let reps = match (kind, batch) {
                (ModelKind::Transformer | ModelKind::Inbilstm, b) if b >= 128 => 3,
                (ModelKind::Transformer | ModelKind::Inbilstm, _) => 20,
                (_, b) if b >= 128 => 30,
                _ => 300,
            };
            // Batch 1 splits its matrix-vector products by columns; batches from 16 up split the
            // batch; batches in between run on one thread.
            let t = if batch == 1 || batch >= 16 {
                threads
            } else {
                1
            };
            let fast_s = median_time(2, reps, || {
                std::hint::black_box(fast.forward_parallel(&x, t));
            });
            let b = table.batch(&idx, &Device::Cpu)?;
            let candle_reps = (reps / 3).max(2);
            let candle_s = median_time(1, candle_reps, || {
                std::hint::black_box(model.forward(&b).ok());
            });
            // bf16 in the same process, right after its f32 baseline.
            let mut bf_ms = None;
            let bf_col = if let Some(fb) = &fast_bf {
                let s = bf16::with_precision(Precision::Bf16, || {
                    median_time(2, reps, || {
                        std::hint::black_box(fb.forward_parallel(&x, t));
                    })
                });
                bf_ms = Some(s * 1e3);
                format!(" {:>10.4} {:>8.2}x", s * 1e3, fast_s / s)
            } else {
                String::new()
            };
            rows.push(serde_json::json!({
                "model": kind.label(),
                "batch": batch,
                "fast_ms": fast_s * 1e3,
                "candle_ms": candle_s * 1e3,
                "bf16_ms": bf_ms,
            }));
            let _ = writeln!(
                out,
                "{:<12} {:>6} {:>10.4} {:>10.4} {:>7.1}x{bf_col}   {}",
                kind.label(),
                batch,
                fast_s * 1e3,
                candle_s * 1e3,
                candle_s / fast_s,
                if batch == 1 || batch == 512 {
                    target
                } else {
                    ""
                }
            );
        }
        if let (Some(fb), Some((batch, target_ms))) = (&fast_bf, bf16_inference_target(kind)) {
            // The learning issue's bf16 target, and where it is missed what stops it: the
            // products at the unit's peak, everything else as measured.
            let idx: Vec<usize> = (0..batch).collect();
            let x = Inputs::gather(&table, &idx);
            // As the rows above: batch 1 splits its products with the helper thread.
            let t = threads;
            let calls = if batch == 1 { 300 } else { 3 };
            let (wall, (macs, in_products)) = bf16::with_precision(Precision::Bf16, || {
                std::hint::black_box(fb.forward_parallel(&x, t));
                let start = Instant::now();
                crate::model::fast::ops::product_counters::start();
                for _ in 0..calls {
                    std::hint::black_box(fb.forward_parallel(&x, t));
                }
                let c = crate::model::fast::ops::product_counters::stop();
                (start.elapsed().as_secs_f64() / calls as f64, c)
            });
            let peak = *peak.get_or_insert_with(square_bf16_peak_both_cores);
            let (flops, in_products) =
                (2.0 * macs as f64 / calls as f64, in_products / calls as f64);
            let rest = ((t as f64 * wall - in_products) / t as f64).max(0.0);
            let met = if wall * 1e3 <= target_ms {
                "met"
            } else {
                "missed"
            };
            if batch == 1 {
                // One sample is bound by reading the weights, not by the unit (see below). Its
                // products run on the calling thread (split with the helper inside them), so
                // their time is that thread's share of the call.
                let _ = writeln!(
                    out,
                    "{:<12} bf16 target at batch 1: {target_ms} ms, {met}: {:.4} ms per call, {:.4} ms of it inside the products",
                    "",
                    wall * 1e3,
                    in_products * 1e3
                );
            } else {
                let _ = writeln!(
                    out,
                    "{:<12} bf16 target at batch {batch}: {target_ms} ms, {met}: {:.4} ms per call; products {:.2} GFLOP at {:.0} GFLOP/s, {:.0} % of the threads' time; at the unit's peak ({:.0} GFLOP/s, both cores) they would take {:.4} ms and the rest {:.4} ms: at best {:.4} ms",
                    "",
                    wall * 1e3,
                    flops * 1e-9,
                    flops / in_products.max(1e-12) * 1e-9,
                    100.0 * in_products / (t as f64 * wall).max(1e-12),
                    peak * 1e-9,
                    1e3 * flops / peak,
                    1e3 * rest,
                    1e3 * (flops / peak + rest),
                );
            }
            out.push_str(&costliest_shapes(
                &crate::model::fast::ops::product_counters::by_shape(),
                calls,
                "model call",
                in_products * calls as f64,
            ));
        }
        if kind == ModelKind::Jacmlp && threads >= 2 {
            // What batch 1 cannot beat: each call reads every weight once, and here the weights
            // do not fit the cores' L2 caches.
            let all: Vec<&[f32]> = fast.params.values.iter().map(|v| &v[..]).collect();
            let hi = (0..all.len()).max_by_key(|&i| all[i].len()).unwrap_or(0);
            let head = [all[hi]];
            let mb = |t: &[&[f32]]| t.iter().map(|v| v.len()).sum::<usize>() as f64 * 4.0 / 1e6;
            // The head's product alone, as the batch-1 path computes it.
            let (k, n) = (fast.params.shapes[hi][0], fast.params.shapes[hi][1]);
            let hx: Vec<f32> = (0..k).map(|i| (i as f32 * 0.37).sin()).collect();
            let mut hy = vec![0.0f32; n];
            let product = median_time(20, 300, || {
                crate::par::with_column_split(|| {
                    crate::model::fast::ops::matmul(
                        1, n, k, &hx, k, false, head[0], n, false, &mut hy, n, false,
                    )
                });
                std::hint::black_box(&hy);
            });
            let _ = writeln!(
                out,
                "{:<12} memory floor at batch 1: reading the weights once, half on each core, takes {:.4} ms for all {:.1} MB and {:.4} ms for the Jacobian head's {:.1} MB (the head's product: {:.4} ms)",
                "",
                1e3 * read_time(&all),
                mb(&all),
                1e3 * read_time(&head),
                mb(&head),
                1e3 * product
            );
            if let Some(fb) = &fast_bf {
                // The same in bf16: half the bytes (read as f32 buffers of half the length), and
                // the head's product against its bf16 copy.
                let halves: Vec<Vec<f32>> = all.iter().map(|v| vec![0.0; v.len() / 2]).collect();
                let halves: Vec<&[f32]> = halves.iter().map(|v| &v[..]).collect();
                let head16 = [halves[hi]];
                let w16 = fb.params.packed(hi);
                let product16 = bf16::with_precision(Precision::Bf16, || {
                    median_time(20, 300, || {
                        crate::par::with_column_split(|| {
                            crate::model::fast::ops::matmul_packed(
                                1, n, k, &hx, k, false, head[0], n, false, w16, &mut hy, n, false,
                            )
                        });
                        std::hint::black_box(&hy);
                    })
                });
                let _ = writeln!(
                    out,
                    "{:<12} in bf16: {:.4} ms for all {:.1} MB and {:.4} ms for the head's {:.1} MB (the head's product: {:.4} ms, {})",
                    "",
                    1e3 * read_time(&halves),
                    mb(&halves),
                    1e3 * read_time(&head16),
                    mb(&head16),
                    1e3 * product16,
                    if bf16::with_precision(Precision::Bf16, bf16::one_row_dots) {
                        "VDPBF16PS, the row rounded to bf16"
                    } else if crate::model::fast::ops::widening_kernel() {
                        "the weights widened to f32"
                    } else {
                        "no kernel here widens bf16: the f32 weights"
                    }
                );
            }
        }
    }
    let json = with_machine(serde_json::json!({
        "bench": "infer",
        "threads": threads,
        "precision": precision.to_string(),
        "rows": rows,
    }));
    Ok(BenchOutput { text: out, json })
}

/// Median time to read `tensors` once, the first half of each on this thread and the second
/// on the matmul helper (as the batch-1 path splits its products).
fn read_time(tensors: &[&[f32]]) -> f64 {
    // Enough independent sums that the adds keep up with memory.
    #[inline(always)]
    fn sum_generic(v: &[f32]) -> f32 {
        let mut acc = [0.0f32; 64];
        let chunks = v.chunks_exact(64);
        let rest: f32 = chunks.remainder().iter().sum();
        for c in chunks {
            for (a, x) in acc.iter_mut().zip(c) {
                *a += *x;
            }
        }
        acc.iter().sum::<f32>() + rest
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn sum_avx512(v: &[f32]) -> f32 {
        sum_generic(v)
    }
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sum_avx2(v: &[f32]) -> f32 {
        sum_generic(v)
    }
    fn sum(v: &[f32]) -> f32 {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports the feature the function is compiled for.
            return unsafe { sum_avx512(v) };
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports the feature the function is compiled for.
            return unsafe { sum_avx2(v) };
        }
        sum_generic(v)
    }
    use crate::par::{par2, with_column_split};
    median_time(20, 300, || {
        let (mut first, mut second) = (0.0f32, 0.0f32);
        with_column_split(|| {
            par2(
                || first = tensors.iter().map(|t| sum(&t[..t.len() / 2])).sum(),
                || second = tensors.iter().map(|t| sum(&t[t.len() / 2..])).sum(),
            )
        });
        std::hint::black_box((first, second));
    })
}

/// Plan time of CEM with an MLP at the paper's settings (64 samples, 8 elites, 10
/// iterations), feasibility checks included, no recording: median over `plans` plans.
pub fn plan_time(
    plans: usize,
    checkpoint: Option<&std::path::Path>,
    precision: crate::model::fast::bf16::Precision,
) -> anyhow::Result<BenchOutput> {
    use crate::features::Features;
    use crate::model::fast::FastModel;
    use crate::model::fast::bf16::{self, Precision};
    use crate::model::{Model, ModelKind, ModelSpec};
    use crate::plan::{CemSpec, ModelPredictor, Problem, plan};
    use crate::robot::rig::RigPose;
    use crate::robot::{ArmSide, Rig};
    let rig = Rig::builtin();
    let (right, left) = rig.standard_poses(0.4);
    let seed = crate::robot::HOME_JOINTS;
    let joints = RigPose {
        right: rig.ik_tcp(ArmSide::Right, &right, &seed)?,
        left: rig.ik_tcp(ArmSide::Left, &left, &seed)?,
    };
    let cable = crate::sim::Cable::settle(
        &crate::sim::preset("two-wire-50").map_err(anyhow::Error::msg)?,
        crate::sim::Grip::along(rig.cable_direction),
        right,
        left,
    )?;
    let state = crate::plan::relative_exact(&cable);
    let (model, what) = match checkpoint {
        Some(c) => (
            crate::train::checkpoint::load(c)?.0,
            c.display().to_string(),
        ),
        None => {
            let samples = synthetic_samples(256, 5);
            let f = Features::fit(ModelKind::Mlp.paper_representation(), &samples);
            (
                Model::new(
                    ModelSpec::paper(ModelKind::Mlp),
                    f,
                    0,
                    &candle_core::Device::Cpu,
                )?,
                "an untrained MLP".to_string(),
            )
        }
    };
    let mut predictor = ModelPredictor::new(FastModel::of(&model)?, model.features.clone(), None);
    let desired = state.map(|p| p + Vector3::new(0.0, 0.01, 0.02 * (p.y * 8.0).sin()));
    let problem = Problem {
        right,
        left,
        joints,
        state,
        desired,
        cable_length: 0.5,
    };
    // Median plan time and mean prediction time over `n` plans (after two warm-up plans).
    let time_plans =
        |predictor: &mut dyn crate::plan::Predictor, n: usize| -> anyhow::Result<(f64, f64)> {
            let mut times = Vec::new();
            let mut predict_s = 0.0;
            for k in 0..n + 2 {
                let spec = CemSpec {
                    seed: k as u64,
                    ..CemSpec::default()
                };
                let t = Instant::now();
                let mut timed = Timed {
                    inner: predictor,
                    seconds: 0.0,
                };
                let p = plan(&mut timed, &rig, &problem, &spec, None);
                let s = t.elapsed().as_secs_f64();
                if k >= 2 {
                    times.push(s);
                    predict_s += timed.seconds;
                }
                anyhow::ensure!(p.is_some(), "no executable plan");
            }
            times.sort_by(|a, b| a.total_cmp(b));
            Ok((times[times.len() / 2], predict_s / n as f64))
        };
    let (fast, fast_predict) = time_plans(&mut predictor, plans)?;
    // The baseline in the same process: the same loop with the candle reference network.
    let (reference, _) = time_plans(&mut CandlePredictor { model: &model }, (plans / 5).max(3))?;
    let forward = forward_of_a_population(&model, &problem)?;
    let mut out = format!(
        "plan: CEM 64 samples / 8 elites / 10 iterations with {what}: median {:.2} ms per plan over {plans} plans (of which model predictions {:.2} ms; target <= 3 ms; the paper: < 100 ms); with the candle reference network {:.2} ms ({:.1}x)\n{forward}",
        1e3 * fast,
        1e3 * fast_predict,
        1e3 * reference,
        reference / fast
    );
    let mut json = serde_json::json!({
        "bench": "plan",
        "model": what,
        "plans": plans,
        "samples": 64,
        "elites": 8,
        "iterations": 10,
        "median_ms": 1e3 * fast,
        "predictions_ms": 1e3 * fast_predict,
        "candle_reference_ms": 1e3 * reference,
    });
    if precision == Precision::Bf16 {
        // The same plans with bf16 products, in the same process.
        // A model made for bf16 (its weights converted once), as `dlo plan --precision bf16`
        // makes it.
        let mut predictor = ModelPredictor::new(
            bf16::with_precision(Precision::Bf16, || FastModel::of(&model))?,
            model.features.clone(),
            None,
        );
        let (b, b_predict) =
            bf16::with_precision(Precision::Bf16, || time_plans(&mut predictor, plans))?;
        let forward = bf16::with_precision(Precision::Bf16, || {
            forward_of_a_population(&model, &problem)
        })?;
        out.push_str(&format!(
            "plan in bf16 ({}): median {:.2} ms per plan (model predictions {:.2} ms); f32 / bf16 {:.2}x\n{forward}",
            bf16::describe(Precision::Bf16),
            1e3 * b,
            1e3 * b_predict,
            fast / b
        ));
        json["bf16_median_ms"] = (1e3 * b).into();
        json["bf16_predictions_ms"] = (1e3 * b_predict).into();
    }
    Ok(BenchOutput {
        text: out,
        json: with_machine(json),
    })
}

/// The network's forward pass alone on one CEM population (64 candidates sharing the start,
/// as a plan calls it ten times), with its arithmetic rate for an MLP: the floor under the
/// plan time that no planner change can lower.
fn forward_of_a_population(
    model: &crate::model::Model,
    problem: &crate::plan::Problem,
) -> anyhow::Result<String> {
    use crate::model::fast::{FastModel, Inputs};
    let fast = FastModel::of(model)?;
    let mut rng = crate::rng::Rng::new(1);
    let candidates: Vec<Sample> = (0..64)
        .map(|_| {
            problem.sample_of(&crate::plan::Move::from_vec(&std::array::from_fn(
                |i| if i < 3 { 0.02 } else { 0.1 } * rng.normal(),
            )))
        })
        .collect();
    let x = Inputs::from_table(model.features.move_table(&candidates));
    let shared = fast.shared_part(&x);
    let seconds = {
        let _awake = crate::par::HelperAwake::hold();
        median_time(20, 300, || {
            std::hint::black_box(match &shared {
                Some(s) => fast.forward_shared(&x, s, 2),
                None => fast.forward_parallel(&x, 2),
            });
        })
    };
    // Multiply-adds per candidate of the MLP's shared-start forward: every layer but the
    // cable embedding and the cable's share of the first trunk layer.
    let p = &fast.params;
    let index = |name: String| p.names.iter().position(|n| *n == name);
    let mlp = model.net_as::<crate::model::Mlp>();
    let (rate, largest) = match (
        mlp.and_then(|m| index(m.cable.kernel_name())),
        mlp.and_then(|m| m.trunk.layers.first())
            .and_then(|l| index(l.kernel_name())),
    ) {
        (Some(cable), Some(first)) => {
            let ((ci, co), (k0, t0)) = (
                (p.shapes[cable][0], p.shapes[cable][1]),
                (p.shapes[first][0], p.shapes[first][1]),
            );
            let all: usize = p
                .names
                .iter()
                .zip(&p.shapes)
                .filter(|(n, s)| n.ends_with(".kernel") && s.len() == 2)
                .map(|(_, s)| s[0] * s[1])
                .sum();
            let macs = all - ci * co - co * t0;
            // The largest product of a half population (each core's share), alone on one
            // core: what the matrix-product kernel itself does on these shapes.
            let (m, k) = (32, k0 - co);
            let w = &p.values[first];
            let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
            let mut c = vec![0.0f32; m * t0];
            let t = median_time(20, 300, || {
                crate::model::fast::ops::matmul(
                    m, t0, k, &a, k, false, w, t0, false, &mut c, t0, false,
                )
            });
            (
                format!(
                    " ({:.0} GFLOP/s on two cores; {:.2} MFLOP per candidate)",
                    2.0 * (64 * macs) as f64 / seconds / 1e9,
                    2.0 * macs as f64 / 1e6
                ),
                format!(
                    "      its largest product alone on one core ({m} x {k} x {t0}, half a population's first trunk layer): {:.1} us, {:.0} GFLOP/s\n",
                    1e6 * t,
                    2.0 * (m * k * t0) as f64 / t / 1e9
                ),
            )
        }
        _ => (String::new(), String::new()),
    };
    Ok(format!(
        "      one model call on a population of 64: {:.3} ms{rate}; ten of them, as in a plan: {:.2} ms\n{largest}",
        1e3 * seconds,
        1e4 * seconds
    ))
}

/// The candle reference network as a predictor (the plan benchmark's baseline).
struct CandlePredictor<'a> {
    model: &'a crate::model::Model,
}

impl crate::plan::Predictor for CandlePredictor<'_> {
    fn predict(&mut self, samples: &[Sample]) -> Vec<crate::dataset::State> {
        let d = self
            .model
            .features
            .batch(samples, &candle_core::Device::Cpu)
            .and_then(|b| self.model.forward(&b))
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .expect("the candle reference forward pass");
        crate::model::next_states(samples, &d, 1.0)
    }
}

/// A predictor that times the one it wraps.
struct Timed<'a> {
    inner: &'a mut dyn crate::plan::Predictor,
    seconds: f64,
}

impl crate::plan::Predictor for Timed<'_> {
    fn predict(&mut self, samples: &[Sample]) -> Vec<crate::dataset::State> {
        let t = Instant::now();
        let r = self.inner.predict(samples);
        self.seconds += t.elapsed().as_secs_f64();
        r
    }

    fn uses_helper_only(&self) -> bool {
        self.inner.uses_helper_only()
    }
}
