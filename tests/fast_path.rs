//! The fast path (hand-written forward and backward) equals the candle models (the
//! readable reference): outputs and every parameter's gradient, for every model and a spread
//! of representations.

mod common;

use candle_core::Device;
use dlo::features::{Features, Representation};
use dlo::model::fast::{FastNet, FlatParams, Inputs};
use dlo::model::{Model, ModelKind, ModelSpec, l1_loss};

fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().map(|v| v.abs()).fold(0.0f32, f32::max).max(1e-6);
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / scale
}

#[test]
fn fast_path_equals_candle_in_outputs_and_gradients() {
    let samples = common::synthetic_samples(6, 4);
    let reps = Representation::all();
    for kind in ModelKind::LEARNED {
        for (i, rep) in reps.iter().enumerate() {
            // Every model on 4 of the 12 representations, covering each option.
            if i % 3 != ModelKind::LEARNED.iter().position(|k| *k == kind).unwrap() % 3 {
                continue;
            }
            let features = Features::fit(*rep, &samples);
            let model = Model::new(ModelSpec::paper(kind), features.clone(), 7, &Device::Cpu).unwrap();
            let table = features.table(&samples);
            let idx: Vec<usize> = (0..samples.len()).collect();
            let batch = table.batch(&idx, &Device::Cpu).unwrap();
            let pred = model.forward(&batch).unwrap();
            let loss = l1_loss(&pred, &batch.target).unwrap();
            let grads = loss.backward().unwrap();
            let want_out = pred.flatten_all().unwrap().to_vec1::<f32>().unwrap();

            let p = FlatParams::from_store(&model.params).unwrap();
            let net = FastNet::of(&model, &p).unwrap();
            let x = Inputs::gather(&table, &idx);
            let out = net.forward(&p, &x);
            assert!(max_rel(&out, &want_out) < 1e-4, "{kind} {rep}: outputs differ by {}", max_rel(&out, &want_out));
            let mut g = p.zeros_like();
            let fast_loss = net.loss_and_grad(&p, &mut g, &x, samples.len());
            let cl = loss.to_scalar::<f32>().unwrap();
            assert!((fast_loss - cl).abs() < 1e-4 * cl.abs(), "{kind} {rep}: loss {fast_loss} vs {cl}");
            for (name, gv) in g.names.iter().zip(&g.values) {
                let want = grads.get(&model.params.vars[name]).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let e = max_rel(gv, &want);
                assert!(e < 2e-3, "{kind} {rep}: gradient of {name} differs by {e}");
            }
        }
    }
}

#[test]
fn parallel_inference_gives_the_same_numbers_as_one_thread() {
    use dlo::model::fast::FastModel;
    let samples = common::synthetic_samples(40, 9);
    for kind in ModelKind::LEARNED {
        let features = Features::fit(kind.paper_representation(), &samples);
        let model = Model::new(ModelSpec::paper(kind), features.clone(), 3, &Device::Cpu).unwrap();
        let fast = FastModel::of(&model).unwrap();
        let table = features.table(&samples);
        for batch in [1usize, 3, 40] {
            let x = Inputs::gather(&table, &(0..batch).collect::<Vec<_>>());
            let one = fast.forward(&x);
            // Batch 1 splits each matrix-vector product by columns; larger ones split the batch.
            for _ in 0..3 {
                assert_eq!(fast.forward_parallel(&x, 2), one, "{kind:?} at batch {batch}");
            }
        }
    }
}

#[test]
fn shared_start_path_equals_the_full_forward() {
    use dlo::model::fast::FastModel;
    // CEM's candidates: one current state (cable and grippers), many moves.
    let samples = common::shared_start_samples(40, 10);
    for kind in ModelKind::LEARNED {
        for rep in [kind.paper_representation(), Representation::all()[5]] {
            let features = Features::fit(rep, &common::synthetic_samples(40, 11));
            let table = features.table(&samples);
            let shared_table = features.table_shared_start(&samples);
            assert!(table.rot == shared_table.rot && table.trans == shared_table.trans && table.cable == shared_table.cable, "{kind:?} {rep:?}: the table's input groups");
            assert!(table.edges == shared_table.edges && table.move_vec == shared_table.move_vec && table.target == shared_table.target, "{kind:?} {rep:?}: the table's other groups");
            let lean = features.move_table(&samples);
            assert!(lean.len == table.len && lean.rot == table.rot && lean.trans == table.trans && lean.move_vec == table.move_vec, "{kind:?} {rep:?}: the lean table's move groups");
            assert!(lean.cable == table.cable[..192] && lean.edges == table.edges[..189] && lean.target == table.target[..192], "{kind:?} {rep:?}: the lean table's state groups");
            let model = Model::new(ModelSpec::paper(kind), features.clone(), 4, &Device::Cpu).unwrap();
            let fast = FastModel::of(&model).unwrap();
            for batch in [1usize, 7, 40] {
                let x = Inputs::gather(&table, &(0..batch).collect::<Vec<_>>());
                let full = fast.forward(&x);
                let shared = fast.shared_part(&x);
                // Only the MLP and the JacMLP have a part that depends on the state alone.
                assert_eq!(shared.is_some(), matches!(kind, ModelKind::Mlp | ModelKind::Jacmlp), "{kind:?}");
                assert_eq!(shared.is_some(), fast.shares_state(), "{kind:?}");
                if let Some(part) = shared {
                    // The lean table of the planner: the state groups of row 0 only.
                    let lean = Inputs::from_table(features.move_table(&samples[..batch]));
                    assert!(fast.shared_part(&lean).is_some(), "{kind:?}");
                    for threads in [1, 2] {
                        let out = fast.forward_shared(&x, &part, threads);
                        assert!(max_rel(&out, &full) < 1e-5, "{kind:?} {rep:?} batch {batch}: {}", max_rel(&out, &full));
                        assert_eq!(fast.forward_shared(&lean, &part, threads), out, "{kind:?} {rep:?} batch {batch}: from the lean table");
                    }
                }
            }
        }
    }
}

#[test]
fn inference_without_kept_activations_equals_the_training_forward() {
    use dlo::model::fast::FastNetwork;
    let samples = common::synthetic_samples(9, 12);
    for kind in ModelKind::LEARNED {
        let features = Features::fit(kind.paper_representation(), &samples);
        let model = Model::new(ModelSpec::paper(kind), features.clone(), 5, &Device::Cpu).unwrap();
        let p = FlatParams::from_store(&model.params).unwrap();
        let net = FastNet::of(&model, &p).unwrap();
        // Batch 1 too: the Transformer infers one sample on its own path.
        for batch in [samples.len(), 1] {
            let x = Inputs::gather(&features.table(&samples), &(0..batch).collect::<Vec<_>>());
            let training = match &net {
                FastNet::Mlp(m) => m.forward(&p, &x).0,
                FastNet::Jacmlp(m) => m.forward(&p, &x).0,
                FastNet::Transformer(m) => m.forward(&p, &x).0,
                FastNet::Inbilstm(m) => m.forward(&p, &x).0,
                FastNet::NoMotion => unreachable!("not a learned model"),
            };
            assert_eq!(net.forward(&p, &x), training, "{kind:?} at batch {batch}");
        }
    }
}
