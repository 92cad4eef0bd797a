//! bf16 products (AMX through oneDNN, AVX-512 BF16, and the f32 fallback) against an f64
//! reference within the bound that bf16 rounding of the inputs gives, and every network's
//! bf16 outputs and gradients against its f32 fast path.

mod common;

use candle_core::Device;
use dlo::features::Features;
use dlo::model::fast::bf16::{self, Bf16Path, Precision};
use dlo::model::fast::{FastModel, Inputs, ops};
use dlo::model::{Model, ModelKind, ModelSpec};
use dlo::rng::Rng;

/// The paths this machine has (forcing one it lacks falls to the next, which is then
/// compared twice).
fn paths() -> Vec<Bf16Path> {
    let mut v = Vec::new();
    for p in [Bf16Path::Amx, Bf16Path::Avx512Bf16, Bf16Path::F32] {
        let got = bf16::with_path(p, bf16::path);
        if !v.contains(&got) {
            v.push(got);
        }
    }
    v
}

fn random(n: usize, rng: &mut Rng) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

#[test]
fn bf16_rounding_is_to_nearest_even() {
    assert_eq!(bf16::from_bf16(bf16::to_bf16(1.0)), 1.0);
    // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties go to the even 1.
    assert_eq!(bf16::from_bf16(bf16::to_bf16(1.0 + 1.0 / 256.0)), 1.0);
    assert_eq!(
        bf16::from_bf16(bf16::to_bf16(1.0 + 3.0 / 256.0)),
        1.0 + 4.0 / 256.0
    );
    for x in [3.1f32, -7.7e-5, 1234.5, 0.333] {
        let r = bf16::from_bf16(bf16::to_bf16(x));
        assert!(((r - x) / x).abs() <= 1.0 / 256.0, "{x} -> {r}");
    }
    assert!(bf16::from_bf16(bf16::to_bf16(f32::NAN)).is_nan());
}

#[test]
fn every_bf16_path_is_within_the_rounding_bound_of_an_f64_product() {
    let mut rng = Rng::new(5);
    // (m, n, k, transposed a, transposed b, accumulate): odd sizes, both transposes, the
    // backward pass's shapes (x^T dy, dy W^T) and row strides wider than the matrix.
    let cases = [
        (64, 64, 64, false, false, false),
        (37, 129, 61, false, false, true),
        (96, 40, 257, true, false, true),
        (200, 33, 48, false, true, false),
        (65, 300, 7, true, true, false),
        // Sums of at most four terms: row updates in bf16 threads.
        (512, 64, 2, true, false, true),
        (128, 64, 3, false, false, false),
        (9, 33, 1, true, false, false),
        (512, 192, 256, false, false, false),
    ];
    for path in paths() {
        for &(m, n, k, ta, tb, acc) in &cases {
            let (lda, ldb, ldc) = (
                if ta { m + 3 } else { k + 5 },
                if tb { k + 1 } else { n + 2 },
                n + 4,
            );
            let a = random(if ta { k * lda } else { m * lda }, &mut rng);
            let b = random(if tb { n * ldb } else { k * ldb }, &mut rng);
            let c0 = random(m * ldc, &mut rng);
            let mut c = c0.clone();
            bf16::with_path(path, || {
                bf16::with_precision(Precision::Bf16, || {
                    ops::matmul(m, n, k, &a, lda, ta, &b, ldb, tb, &mut c, ldc, acc)
                })
            });
            let at = |i: usize, p: usize| if ta { a[p * lda + i] } else { a[i * lda + p] } as f64;
            let bt = |p: usize, j: usize| if tb { b[j * ldb + p] } else { b[p * ldb + j] } as f64;
            let mut worst = 0.0f64;
            for i in 0..m {
                for j in 0..n {
                    let (mut want, mut mag) = (if acc { c0[i * ldc + j] as f64 } else { 0.0 }, 0.0);
                    for p in 0..k {
                        want += at(i, p) * bt(p, j);
                        mag += (at(i, p) * bt(p, j)).abs();
                    }
                    // Each input rounded to bf16 (relative 2^-8, so 2^-7 per product), the
                    // sum in f32 (k 2^-24 of the magnitude), and the accumulated value's own
                    // rounding.
                    let rounding = if path == Bf16Path::F32 {
                        0.0
                    } else {
                        2f64.powi(-7)
                    };
                    let bound = (rounding + (k as f64 + 2.0) * 2f64.powi(-24))
                        * (mag + (c0[i * ldc + j] as f64).abs());
                    let err = (c[i * ldc + j] as f64 - want).abs();
                    worst = worst.max(err / bound.max(1e-30));
                    assert!(
                        err <= bound,
                        "{path:?} {m}x{k}x{n} ta {ta} tb {tb} acc {acc}: ({i}, {j}) is {} against {want} (bound {bound:.3e})",
                        c[i * ldc + j]
                    );
                }
                // Columns past n are left alone.
                for j in n..ldc {
                    assert_eq!(
                        c[i * ldc + j],
                        c0[i * ldc + j],
                        "{path:?}: column {j} of the stride was written"
                    );
                }
            }
            println!("{path:?} {m}x{k}x{n}: largest error {worst:.3} of the bound");
        }
    }
}

/// What the product adds to in [`the_tiles_few_row_products_are_within_the_rounding_bound_of_an_f64_product`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Add {
    Nothing,
    Output,
    /// Another matrix, at this row stride.
    Other(usize),
}

/// The recurrent steps' products against weights in the tiles' pair layout
/// (`ops::matmul_repeated` with pairs): within the rounding bound of an f64 product on every
/// path (the tiles on the AMX path, the other products elsewhere), at the LSTM's shapes (1-16
/// rows, the backward step's rows read at a stride, the forward step's sum started from the
/// input part at its stride), past one tile of rows, and for a shape the tiles do not take
/// (48 columns). oneDNN's products before and after give their own results: the two kinds of
/// kernel each load their own tile configuration.
#[test]
fn the_tiles_few_row_products_are_within_the_rounding_bound_of_an_f64_product() {
    use dlo::model::fast::amx::Pairs;
    use ops::Start;
    let mut rng = Rng::new(9);
    // (m, n, k, row stride of a, transposed weights, what it adds to)
    let cases = [
        (4, 256, 64, 64, false, Add::Other(64 * 256)),
        (4, 256, 64, 64, false, Add::Output),
        (4, 64, 256, 64 * 256, true, Add::Nothing),
        (1, 256, 64, 64, false, Add::Other(256)),
        (16, 256, 64, 70, false, Add::Nothing),
        (16, 64, 256, 300, true, Add::Output),
        (37, 128, 96, 96, false, Add::Other(133)),
        (4, 48, 64, 64, false, Add::Other(50)),
    ];
    let (bm, bn, bk) = (64, 64, 64);
    let (ba, bb) = (random(bm * bk, &mut rng), random(bk * bn, &mut rng));
    let mut big_want = vec![0.0; bm * bn];
    let big = |out: &mut Vec<f32>| {
        bf16::with_precision(Precision::Bf16, || {
            ops::matmul(bm, bn, bk, &ba, bk, false, &bb, bn, false, out, bn, false)
        })
    };
    for path in paths() {
        bf16::with_path(path, || big(&mut big_want));
        for &(m, n, k, lda, transposed, add) in &cases {
            let ldc = n + 3;
            // The weights as stored: `k x n`, or `n x k` when the product reads their transpose.
            let (rows, cols) = if transposed { (n, k) } else { (k, n) };
            let w = random(rows * cols, &mut rng);
            let pairs = Pairs::of(&w, rows, cols, transposed);
            assert_eq!(pairs.shape(), (k, n));
            let a = random((m - 1) * lda + k, &mut rng);
            let c0 = random(m * ldc, &mut rng);
            let lds = if let Add::Other(l) = add { l } else { 0 };
            let other = random((m - 1) * lds + n, &mut rng);
            let start = || match add {
                Add::Nothing => Start::Zero,
                Add::Output => Start::Output,
                Add::Other(l) => Start::From(&other, l),
            };
            let added = |i: usize, j: usize| match add {
                Add::Nothing => 0.0,
                Add::Output => c0[i * ldc + j] as f64,
                Add::Other(l) => other[i * l + j] as f64,
            };
            let run = |pairs: Option<&Pairs>| {
                let mut c = c0.clone();
                bf16::with_path(path, || {
                    bf16::with_precision(Precision::Bf16, || {
                        ops::matmul_repeated(
                            m,
                            n,
                            k,
                            &a,
                            lda,
                            &w,
                            cols,
                            transposed,
                            None,
                            pairs,
                            start(),
                            &mut c,
                            ldc,
                        )
                    })
                });
                c
            };
            let c = run(Some(&pairs));
            let wt = |p: usize, j: usize| if transposed { w[j * cols + p] } else { w[p * cols + j] } as f64;
            for i in 0..m {
                for j in 0..n {
                    let (mut want, mut mag) = (added(i, j), added(i, j).abs());
                    for p in 0..k {
                        want += a[i * lda + p] as f64 * wt(p, j);
                        mag += (a[i * lda + p] as f64 * wt(p, j)).abs();
                    }
                    let rounding = if path == Bf16Path::F32 {
                        0.0
                    } else {
                        2f64.powi(-7)
                    };
                    let bound = (rounding + (k as f64 + 2.0) * 2f64.powi(-24)) * mag;
                    let err = (c[i * ldc + j] as f64 - want).abs();
                    assert!(
                        err <= bound,
                        "{path:?} {m}x{k}x{n} transposed {transposed} {add:?}: ({i}, {j}) is {} against {want} (bound {bound:.3e})",
                        c[i * ldc + j]
                    );
                }
                for j in n..ldc {
                    assert_eq!(
                        c[i * ldc + j],
                        c0[i * ldc + j],
                        "{path:?}: column {j} written"
                    );
                }
            }
            // The tiles ran exactly where they take the shape (their rounding differs from
            // the f32 products' at four rows and fewer), and oneDNN's next product is
            // unchanged.
            let on_tiles = bf16::with_path(path, || {
                bf16::with_precision(Precision::Bf16, || dlo::model::fast::amx::takes(m, n, k))
            });
            assert_eq!(
                on_tiles,
                path == Bf16Path::Amx && n % 64 == 0,
                "{path:?} {m}x{k}x{n}"
            );
            if on_tiles && m <= 4 {
                assert_ne!(c, run(None), "{m}x{k}x{n}: the tiles did not run");
            }
            let mut big_again = vec![0.0; bm * bn];
            bf16::with_path(path, || big(&mut big_again));
            assert_eq!(
                big_again, big_want,
                "{path:?}: a large product after {m}x{k}x{n}"
            );
        }
    }
}

#[test]
fn products_below_the_threshold_and_f32_precision_stay_exactly_f32() {
    let mut rng = Rng::new(6);
    let (m, n, k) = (64, 64, 64);
    let (a, b) = (random(m * k, &mut rng), random(k * n, &mut rng));
    let mut exact = vec![0.0; m * n];
    ops::matmul(m, n, k, &a, k, false, &b, n, false, &mut exact, n, false);
    let mut again = vec![0.0; m * n];
    bf16::with_precision(Precision::F32, || {
        ops::matmul(m, n, k, &a, k, false, &b, n, false, &mut again, n, false)
    });
    assert_eq!(exact, again);
    // Four rows (batch-1 inference's products) stay f32 in bf16 mode.
    let mut few = vec![0.0; 4 * n];
    let mut few_bf16 = vec![0.0; 4 * n];
    ops::matmul(4, n, k, &a, k, false, &b, n, false, &mut few, n, false);
    bf16::with_precision(Precision::Bf16, || {
        ops::matmul(4, n, k, &a, k, false, &b, n, false, &mut few_bf16, n, false)
    });
    assert_eq!(few, few_bf16);
}

/// `|| a - b || / || b ||` over a whole vector.
fn rel_norm(a: &[f32], b: &[f32]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let n: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (d / n.max(1e-300)).sqrt()
}

/// bf16 outputs within 0.2 % and gradients within 4 % (relative norms) of the f32 fast path's
/// on one thread and on two, for each path this machine has.
const OUT_TOL: f64 = 2e-3;
const GRAD_TOL: f64 = 4e-2;

#[test]
fn every_network_in_bf16_is_close_to_its_f32_fast_path() {
    let samples = common::synthetic_samples(48, 8);
    for path in paths().into_iter().filter(|p| *p != Bf16Path::F32) {
        for kind in ModelKind::learned() {
            let features = Features::fit(kind.paper_representation(), &samples);
            let model = common::perturbed_model(kind, &features, 3);
            let fast = FastModel::of(&model).unwrap();
            let table = features.table(&samples);
            let x = Inputs::gather(&table, &(0..samples.len()).collect::<Vec<_>>());
            let want = fast.forward(&x);
            let mut wg = Vec::new();
            let (want_loss, _) = fast.loss_and_grad(&x, 1, &mut wg);
            for threads in [1, 2] {
                let (out, loss, grads) = bf16::with_path(path, || {
                    bf16::with_precision(Precision::Bf16, || {
                        let out = fast.forward_parallel(&x, threads);
                        let mut g = Vec::new();
                        let (loss, parts) = fast.loss_and_grad(&x, threads, &mut g);
                        let mut sum = g[0].clone();
                        for part in &g[1..parts] {
                            sum.add(part);
                        }
                        (out, loss, sum)
                    })
                });
                let e = rel_norm(&out, &want);
                assert!(
                    e < OUT_TOL && e > 0.0,
                    "{kind} {path:?} {threads} threads: outputs {e:.2e} from f32 (0 would mean bf16 did not run)"
                );
                assert!(
                    ((loss - want_loss) / want_loss).abs() < OUT_TOL as f32,
                    "{kind}: loss {loss} against {want_loss}"
                );
                let mut worst = 0.0f64;
                for ((name, g), w) in grads.names.iter().zip(&grads.values).zip(&wg[0].values) {
                    let e = rel_norm(g, w);
                    worst = worst.max(e);
                    assert!(
                        e < GRAD_TOL,
                        "{kind} {path:?} {threads} threads: gradient of {name} {e:.2e} from f32"
                    );
                }
                println!(
                    "{kind} {path:?} {threads} threads: outputs {e:.2e}, largest gradient {worst:.2e} from f32"
                );
            }
        }
    }
}

#[test]
fn the_path_that_runs_is_described() {
    let d = bf16::describe(Precision::Bf16);
    match bf16::path() {
        Bf16Path::Amx => assert!(d.contains("AMX") && d.contains("amx"), "{d}"),
        Bf16Path::Avx512Bf16 => assert!(d.contains("AVX-512 BF16"), "{d}"),
        Bf16Path::F32 => assert!(d.contains("no bf16 unit"), "{d}"),
    }
    let f32_line = bf16::describe(Precision::F32);
    assert!(f32_line.starts_with("precision f32"), "{f32_line}");
    // It names the vector unit this CPU has, not one it lacks.
    #[cfg(target_arch = "x86_64")]
    assert_eq!(
        f32_line.contains("AVX-512"),
        std::arch::is_x86_feature_detected!("avx512f"),
        "{f32_line}"
    );
    let _ = Model::new(
        ModelSpec::paper(ModelKind::Mlp),
        Features::fit(
            ModelKind::Mlp.paper_representation(),
            &common::synthetic_samples(4, 1),
        ),
        0,
        &Device::Cpu,
    )
    .unwrap();
}

#[test]
fn training_and_evaluation_record_their_precision_and_bf16_evaluates_like_f32() {
    use dlo::progress::Reporter;
    use dlo::train::{Augment, TrainSpec, train};
    let ds = common::tiny_dataset();
    let out = tempfile::tempdir().unwrap();
    let mut spec = TrainSpec::paper(
        ds.dir.clone(),
        ModelSpec::paper(ModelKind::Mlp),
        ModelKind::Mlp.paper_representation(),
        Augment::None,
    );
    spec.epochs = 2;
    spec.batch_size = 32;
    spec.precision = Precision::Bf16;
    let ck = out.path().join("mlp-bf16");
    train(&spec, &ck, &Reporter::silent()).unwrap();
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ck.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["precision"], "bf16");
    assert_eq!(manifest["train"]["precision"], "bf16");
    let eval = |precision: &str| -> serde_json::Value {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_dlo"))
            .args([
                "eval",
                "--checkpoint",
                ck.to_str().unwrap(),
                "--dataset",
                ds.dir.to_str().unwrap(),
                "--json",
                "--no-rrd",
                "--precision",
                precision,
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let (a, b) = (eval("f32"), eval("bf16"));
    assert_eq!(
        (a["precision"].as_str(), b["precision"].as_str()),
        (Some("f32"), Some("bf16"))
    );
    let (ma, mb) = (
        a["rel"]["median"].as_f64().unwrap(),
        b["rel"]["median"].as_f64().unwrap(),
    );
    assert!(
        (ma - mb).abs() < 0.01 * ma,
        "median relative error {ma} in f32, {mb} in bf16"
    );
    // The two evaluations went to their own folders.
    assert!(ck.join("eval").read_dir().unwrap().count() >= 2);
}

/// `dlo bench infer --precision bf16` times both precisions in one process and names the
/// path that ran (timings themselves are the benchmark's business).
#[test]
fn the_inference_benchmark_prints_both_precisions() {
    let out = dlo::bench::inference(&[ModelKind::Mlp], 1, Precision::Bf16).unwrap();
    assert!(
        out.contains("precision bf16") && out.contains("f32/bf16"),
        "{out}"
    );
    let rows = out.lines().filter(|l| l.starts_with("MLP")).count();
    assert_eq!(rows, 4, "{out}");
}

/// For the JacMLP the inference benchmark also prints its batch-1 floor in both precisions:
/// reading its weights once (f32, and half the bytes for bf16) and its head's product, with
/// the kernel that ran it.
#[test]
fn the_jacmlp_benchmark_prints_its_batch_1_floor_in_both_precisions() {
    let out = dlo::bench::inference(&[ModelKind::Jacmlp], 2, Precision::Bf16).unwrap();
    let floor = out
        .lines()
        .find(|l| l.contains("memory floor at batch 1"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(floor.contains("the Jacobian head's"), "{floor}");
    let bf = out
        .lines()
        .find(|l| l.trim_start().starts_with("in bf16:"))
        .unwrap_or_else(|| panic!("{out}"));
    let kernel = if bf16::with_precision(Precision::Bf16, bf16::one_row_dots) {
        "VDPBF16PS"
    } else {
        "widened"
    };
    assert!(
        bf.contains("the head's product") && bf.contains(kernel),
        "{bf}"
    );
    // After its bf16 target line, what its products cost by shape, per model call.
    let lines: Vec<&str> = out.lines().collect();
    let at = lines
        .iter()
        .position(|l| l.contains("bf16 target at batch 1"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(
        lines[at + 1].contains("product shapes from 1 % of the products' time")
            && lines[at + 1].contains("calls per model call"),
        "{out}"
    );
    // Its one-row products among them (other tests' products may be listed beside them).
    let block = lines[at + 2..]
        .iter()
        .take_while(|l| l.starts_with("    ") && l.contains(" us each, "));
    assert!(block.clone().count() >= 1, "{out}");
    assert!(block.clone().any(|l| l.starts_with("    1x")), "{out}");
}

#[test]
fn the_training_benchmark_prints_what_the_products_cost_and_the_floor() {
    let out = dlo::bench::train_throughput(ModelKind::Mlp, 3, 2, Precision::Bf16).unwrap();
    assert!(out.contains("bf16 / f32, same process"), "{out}");
    // Both precisions: the products' work per step, their rate and share of the time.
    let costs: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("  products: "))
        .collect();
    assert_eq!(costs.len(), 2, "{out}");
    let gflop = |l: &str| -> f64 {
        l.trim_start_matches("  products: ")
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    // About 0.4 GFLOP per step of 128 samples for the paper's MLP, in both precisions (the
    // counters are the process's: other tests' products running meanwhile add to them, so
    // only the lower end is checked here).
    assert!(costs.iter().all(|c| gflop(c) > 0.2), "{out}");
    // And by shape, after each: calls per step, time per call, rate and share, with the
    // kernel that ran them (oneDNN's where the bf16 run took the AMX path). The MLP's
    // products in a thread's half of the batch have 64 rows or 64 terms (other tests'
    // products may be listed beside them).
    let headers = out
        .lines()
        .filter(|l| l.starts_with("  product shapes from 1 % of the products' time"))
        .count();
    assert_eq!(headers, 2, "{out}");
    let shape_lines: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("    ") && l.contains(" calls, ") && l.contains(" us each, "))
        .collect();
    assert!(shape_lines.len() >= 2, "{out}");
    assert!(shape_lines.iter().all(|l| l.ends_with(" %")), "{out}");
    assert!(shape_lines.iter().any(|l| l.contains("64x")), "{out}");
    assert!(shape_lines.iter().any(|l| l.contains(", f32: ")), "{out}");
    if bf16::path() == Bf16Path::Amx {
        assert!(
            shape_lines.iter().any(|l| l.contains(", oneDNN AMX: ")),
            "{out}"
        );
    }
    assert!(out.contains("the unit's peak"), "{out}");
    assert!(
        out.contains("target 100000 samples/s: ") && out.contains("at most "),
        "{out}"
    );
    // The floor counts the products kept in f32 (the MLP's listed above) as measured.
    assert!(out.contains("the products kept in f32 "), "{out}");
}

/// Weights converted once per step give the bits of weights converted on every call: a
/// training step in bf16 with the packed copies (refreshed by Adam) equals one without them,
/// for every network; and a copy left stale by writing the values is caught.
#[test]
fn packed_bf16_weights_give_the_same_bits_and_follow_the_optimiser() {
    use dlo::train::adam::{Adam, AdamParams};
    let samples = common::synthetic_samples(24, 4);
    for kind in ModelKind::learned() {
        let features = Features::fit(kind.paper_representation(), &samples);
        let model = common::perturbed_model(kind, &features, 5);
        let table = features.table(&samples);
        let x = Inputs::gather(&table, &(0..samples.len()).collect::<Vec<_>>());
        let mut plain = FastModel::of(&model).unwrap();
        let mut packed = plain.clone();
        packed.params.pack_bf16();
        assert!(packed.params.is_packed() && !plain.params.is_packed());
        let (mut op, mut oq) = (
            Adam::new(&plain.params, AdamParams::default()),
            Adam::new(&packed.params, AdamParams::default()),
        );
        for step in 0..2 {
            let run = |f: &FastModel| {
                bf16::with_precision(Precision::Bf16, || {
                    let mut g = Vec::new();
                    let (loss, parts) = f.loss_and_grad(&x, 1, &mut g);
                    (f.forward(&x), loss, g, parts)
                })
            };
            let (a_out, a_loss, mut a_g, a_parts) = run(&plain);
            let (b_out, b_loss, mut b_g, b_parts) = run(&packed);
            assert_eq!(a_out, b_out, "{kind} step {step}: outputs");
            assert_eq!(
                a_loss.to_bits(),
                b_loss.to_bits(),
                "{kind} step {step}: loss"
            );
            assert_eq!(
                a_g[0].values, b_g[0].values,
                "{kind} step {step}: gradients"
            );
            op.step_sum(&mut plain.params, &mut a_g[..a_parts]);
            oq.step_sum(&mut packed.params, &mut b_g[..b_parts]);
            assert_eq!(plain.params.values, packed.params.values);
        }
        // Adam kept the copies current: they equal a fresh packing.
        let mut fresh = packed.params.clone();
        fresh.pack_bf16();
        assert_eq!(fresh, packed.params, "{kind}: copies after two steps");
        // One sample against the bf16 weights (both threads, its products split by columns):
        // within bf16 rounding of f32, and different from it where the weights are read in
        // bf16: one-row products of at least 2^18 multiply-adds (the JacMLP's head) where a
        // kernel widens them (AVX-512F, or AVX2 with FMA), and from 2^15 on where VDPBF16PS
        // runs them (the MLP's trunk too).
        let x1 = Inputs::gather(&table, &[0]);
        let want = plain.forward(&x1);
        let got = bf16::with_precision(Precision::Bf16, || packed.forward_parallel(&x1, 2));
        let e = rel_norm(&got, &want);
        assert!(e < OUT_TOL, "{kind} batch 1: {e:.2e}");
        let dots = bf16::with_precision(Precision::Bf16, bf16::one_row_dots);
        if (kind == ModelKind::Jacmlp && ops::widening_kernel()) || (kind == ModelKind::Mlp && dots)
        {
            assert!(e > 0.0, "{kind} batch 1: the bf16 weights were not read");
        }
    }
    // Writing the values without packing again is caught where a copy is read.
    let features = Features::fit(ModelKind::Mlp.paper_representation(), &samples);
    let model = common::perturbed_model(ModelKind::Mlp, &features, 5);
    let mut stale = FastModel::of(&model).unwrap();
    stale.params.pack_bf16();
    stale
        .params
        .values
        .iter_mut()
        .for_each(|v| v.iter_mut().for_each(|x| *x += 0.5));
    let x = Inputs::gather(
        &features.table(&samples),
        &(0..samples.len()).collect::<Vec<_>>(),
    );
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        bf16::with_precision(Precision::Bf16, || stale.forward(&x))
    }));
    assert!(r.is_err(), "a stale copy went unnoticed");
}
