//! The fast path (hand-written forward and backward) equals the candle models (the
//! readable reference): outputs and every parameter's gradient, for every model and a spread
//! of representations.

mod common;

use candle_core::Device;
use dlo::features::{Features, Representation};
use dlo::model::fast::FastModel;
use dlo::model::fast::bf16::{self, Precision};
use dlo::model::fast::{FastNet, FlatParams, Inputs};
use dlo::model::{Model, ModelKind, ModelSpec, l1_loss};

fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().map(|v| v.abs()).fold(0.0f32, f32::max).max(1e-6);
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
        / scale
}

/// Elementwise closeness: the first index where `|a - b| > atol + rtol |b|`, with the values.
fn first_far(a: &[f32], b: &[f32], atol: f32, rtol: f32) -> Option<(usize, f32, f32)> {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .enumerate()
        .find(|(_, (x, y))| !((*x - *y).abs() <= atol + rtol * y.abs()))
        .map(|(i, (x, y))| (i, *x, *y))
}

/// The largest `|a - b| / (atol + rtol |b|)` (at most 1 where [`first_far`] finds nothing).
fn worst_ratio(a: &[f32], b: &[f32], atol: f32, rtol: f32) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / (atol + rtol * y.abs()))
        .fold(0.0, f32::max)
}

/// The representations the comparison covers: every model's paper representation, and all
/// twelve for the MLP (whose inputs take every representation's groups unchanged).
fn covered() -> Vec<(ModelKind, Representation)> {
    let mut v: Vec<(ModelKind, Representation)> = Representation::all()
        .into_iter()
        .map(|r| (ModelKind::Mlp, r))
        .collect();
    for kind in [
        ModelKind::Transformer,
        ModelKind::Jacmlp,
        ModelKind::Inbilstm,
    ] {
        v.push((kind, kind.paper_representation()));
    }
    // The paper's representation of the others with the MLP is among the twelve; one more
    // non-paper representation per other model exercises their other input widths.
    v.push((ModelKind::Transformer, Representation::all()[2]));
    v.push((ModelKind::Jacmlp, Representation::all()[9]));
    v.push((ModelKind::Inbilstm, Representation::all()[1]));
    v
}

/// Output tolerance: f32 sums of a few hundred terms in another order (the largest error
/// seen was 6 % of it).
const OUT_ATOL: f32 = 1e-7;
const OUT_RTOL: f32 = 1e-5;
/// Gradient tolerance, elementwise: `GRAD_RTOL` of the value, plus `GRAD_ATOL` of the
/// tensor's largest entry for the entries that are sums of many cancelling terms (the largest
/// error seen was 41 % of it).
const GRAD_RTOL: f32 = 2e-4;
const GRAD_ATOL: f32 = 2e-6;

#[test]
fn fast_path_equals_candle_in_outputs_and_gradients_on_one_and_two_threads() {
    let samples = common::synthetic_samples(6, 4);
    for (kind, rep) in covered() {
        let features = Features::fit(rep, &samples);
        let model = common::perturbed_model(kind, &features, 7);
        let table = features.table(&samples);
        let idx: Vec<usize> = (0..samples.len()).collect();
        let batch = table.batch(&idx, &Device::Cpu).unwrap();
        let pred = model.forward(&batch).unwrap();
        let loss = l1_loss(&pred, &batch.target).unwrap();
        let grads = loss.backward().unwrap();
        let want_out = pred.flatten_all().unwrap().to_vec1::<f32>().unwrap();

        let fast = FastModel::of(&model).unwrap();
        let x = Inputs::gather(&table, &idx);
        let out = fast.forward(&x);
        if let Some((i, a, b)) = first_far(&out, &want_out, OUT_ATOL, OUT_RTOL) {
            panic!("{kind} {rep}: output {i} is {a}, the reference {b}");
        }
        let cl = loss.to_scalar::<f32>().unwrap();
        // One thread, and the batch split over two as training does (the parts' gradients
        // summed by the optimiser).
        for threads in [1, 2] {
            let mut parts = Vec::new();
            let (fast_loss, used) = fast.loss_and_grad(&x, threads, &mut parts);
            assert_eq!(used, threads);
            assert!(
                (fast_loss - cl).abs() <= 1e-5 * cl.abs(),
                "{kind} {rep}, {threads} threads: loss {fast_loss} vs {cl}"
            );
            let mut g = parts[0].clone();
            for part in &parts[1..] {
                g.add(part);
            }
            let mut worst = 0.0f32;
            for (name, gv) in g.names.iter().zip(&g.values) {
                let want = grads
                    .get(&model.params.vars[name])
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap();
                let largest = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                assert!(largest > 0.0, "{kind} {rep}: {name} has a zero gradient");
                worst = worst.max(worst_ratio(gv, &want, GRAD_ATOL * largest, GRAD_RTOL));
                if let Some((i, a, b)) = first_far(gv, &want, GRAD_ATOL * largest, GRAD_RTOL) {
                    panic!(
                        "{kind} {rep}, {threads} threads: gradient {i} of {name} is {a}, the reference {b} (largest {largest})"
                    );
                }
            }
            println!(
                "{kind} {rep}, {threads} threads: outputs at {:.2}, gradients at {worst:.2} of their tolerance",
                worst_ratio(&out, &want_out, OUT_ATOL, OUT_RTOL)
            );
        }
    }
}

/// The comparison above fails on a fast path that ignores one bias or scale: its tolerance is
/// tight enough to see a single parameter left at its initial value.
#[test]
fn the_comparison_sees_a_single_parameter_left_at_its_initial_value() {
    let samples = common::synthetic_samples(6, 4);
    // (model, a part of the parameter's name, how it ends, its initial value)
    let cases = [
        (ModelKind::Transformer, "norm2", "beta", 0.0),
        (ModelKind::Transformer, "norm1", "gamma", 1.0),
        (ModelKind::Inbilstm, "lstm", ".bias", 0.0),
        (ModelKind::Mlp, "", ".bias", 0.0),
    ];
    for (kind, part, end, initial) in cases {
        let pick = |n: &str| n.contains(part) && n.ends_with(end);
        let features = Features::fit(kind.paper_representation(), &samples);
        let model = common::perturbed_model(kind, &features, 7);
        let table = features.table(&samples);
        let idx: Vec<usize> = (0..samples.len()).collect();
        let want = model
            .forward(&table.batch(&idx, &Device::Cpu).unwrap())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let x = Inputs::gather(&table, &idx);
        let mut fast = FastModel::of(&model).unwrap();
        assert!(first_far(&fast.forward(&x), &want, OUT_ATOL, OUT_RTOL).is_none());
        let i = fast
            .params
            .names
            .iter()
            .position(|n| pick(n))
            .unwrap_or_else(|| panic!("{kind}: no such parameter in {:?}", fast.params.names));
        fast.params.values[i].iter_mut().for_each(|v| *v = initial);
        assert!(
            first_far(&fast.forward(&x), &want, OUT_ATOL, OUT_RTOL).is_some(),
            "{kind}: {} reset, and the outputs still agree",
            fast.params.names[i]
        );
    }
}

#[test]
fn parallel_inference_gives_the_same_numbers_as_one_thread() {
    let samples = common::synthetic_samples(40, 9);
    for kind in ModelKind::learned() {
        let features = Features::fit(kind.paper_representation(), &samples);
        let model = Model::new(ModelSpec::paper(kind), features.clone(), 3, &Device::Cpu).unwrap();
        let fast = FastModel::of(&model).unwrap();
        let table = features.table(&samples);
        for batch in [1usize, 3, 40] {
            let x = Inputs::gather(&table, &(0..batch).collect::<Vec<_>>());
            let one = fast.forward(&x);
            // Batch 1 splits each matrix-vector product by columns; larger ones split the batch.
            for _ in 0..3 {
                assert_eq!(
                    fast.forward_parallel(&x, 2),
                    one,
                    "{kind:?} at batch {batch}"
                );
            }
        }
    }
}

#[test]
fn shared_start_path_equals_the_full_forward() {
    // CEM's candidates: one current state (cable and grippers), many moves.
    let samples = common::shared_start_samples(40, 10);
    for kind in ModelKind::learned() {
        for rep in [kind.paper_representation(), Representation::all()[5]] {
            let features = Features::fit(rep, &common::synthetic_samples(40, 11));
            let table = features.table(&samples);
            let shared_table = features.table_shared_start(&samples);
            assert!(
                table.rot == shared_table.rot
                    && table.trans == shared_table.trans
                    && table.cable == shared_table.cable,
                "{kind:?} {rep:?}: the table's input groups"
            );
            assert!(
                table.edges == shared_table.edges
                    && table.move_vec == shared_table.move_vec
                    && table.target == shared_table.target,
                "{kind:?} {rep:?}: the table's other groups"
            );
            let lean = features.move_table(&samples);
            assert!(
                lean.len == table.len
                    && lean.rot == table.rot
                    && lean.trans == table.trans
                    && lean.move_vec == table.move_vec,
                "{kind:?} {rep:?}: the lean table's move groups"
            );
            assert!(
                lean.cable == table.cable[..192]
                    && lean.edges == table.edges[..189]
                    && lean.target == table.target[..192],
                "{kind:?} {rep:?}: the lean table's state groups"
            );
            let model =
                Model::new(ModelSpec::paper(kind), features.clone(), 4, &Device::Cpu).unwrap();
            let fast = FastModel::of(&model).unwrap();
            for batch in [1usize, 7, 40] {
                let x = Inputs::gather(&table, &(0..batch).collect::<Vec<_>>());
                let full = fast.forward(&x);
                let shared = fast.shared_part(&x);
                // Only the MLP and the JacMLP have a part that depends on the state alone.
                assert_eq!(
                    shared.is_some(),
                    matches!(kind, ModelKind::Mlp | ModelKind::Jacmlp),
                    "{kind:?}"
                );
                assert_eq!(shared.is_some(), fast.shares_state(), "{kind:?}");
                if let Some(part) = shared {
                    // The lean table of the planner: the state groups of row 0 only.
                    let lean = Inputs::from_table(features.move_table(&samples[..batch]));
                    assert!(fast.shared_part(&lean).is_some(), "{kind:?}");
                    for threads in [1, 2] {
                        let out = fast.forward_shared(&x, &part, threads);
                        assert!(
                            max_rel(&out, &full) < 1e-5,
                            "{kind:?} {rep:?} batch {batch}: {}",
                            max_rel(&out, &full)
                        );
                        assert_eq!(
                            fast.forward_shared(&lean, &part, threads),
                            out,
                            "{kind:?} {rep:?} batch {batch}: from the lean table"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn inference_without_kept_activations_equals_the_training_forward() {
    // More samples than any network's inference micro-batch, and not a multiple of one.
    let samples = common::synthetic_samples(21, 12);
    for kind in ModelKind::learned() {
        let features = Features::fit(kind.paper_representation(), &samples);
        let model = Model::new(ModelSpec::paper(kind), features.clone(), 5, &Device::Cpu).unwrap();
        let p = FlatParams::from_store(&model.params).unwrap();
        let net = FastNet::of(&model, &p).unwrap();
        // Batch 1 too: the Transformer infers one sample on its own path.
        for batch in [samples.len(), 1] {
            let x = Inputs::gather(&features.table(&samples), &(0..batch).collect::<Vec<_>>());
            let training = net.as_dyn().training_forward(&p, &x);
            assert_eq!(
                net.as_dyn().infer(&p, &x),
                training,
                "{kind:?} at batch {batch}"
            );
        }
    }
}

/// Buffers reused from earlier passes on the same thread (their old values left in place)
/// give the bits of fresh ones: a pass on one batch, on a thread that has just run another
/// batch, equals the same pass on a new thread, in outputs and gradients.
#[test]
fn passes_on_reused_buffers_equal_passes_on_fresh_ones() {
    let samples = common::synthetic_samples(10, 21);
    for kind in ModelKind::learned() {
        let features = Features::fit(kind.paper_representation(), &samples);
        let model = common::perturbed_model(kind, &features, 9);
        let fast = FastModel::of(&model).unwrap();
        let table = features.table(&samples);
        let a = Inputs::gather(&table, &(0..5).collect::<Vec<_>>());
        let b = Inputs::gather(&table, &(5..10).collect::<Vec<_>>());
        let pass = |x: &Inputs| {
            let mut g = Vec::new();
            let (loss, _) = fast.loss_and_grad(x, 1, &mut g);
            (fast.forward(x), loss.to_bits(), g[0].values.clone())
        };
        // Both precisions: bf16 runs the Transformer's attention batched.
        for precision in [Precision::F32, Precision::Bf16] {
            let fresh = std::thread::scope(|s| {
                s.spawn(|| bf16::with_precision(precision, || pass(&a)))
                    .join()
                    .unwrap()
            });
            let reused = std::thread::scope(|s| {
                s.spawn(|| {
                    bf16::with_precision(precision, || {
                        pass(&b);
                        pass(&a)
                    })
                })
                .join()
                .unwrap()
            });
            assert!(
                fresh == reused,
                "{kind} ({precision}): a pass after another differs"
            );
        }
    }
}
