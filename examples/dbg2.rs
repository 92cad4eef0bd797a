use std::time::Instant;
use dlo::model::fast::{FastModel, Inputs};
fn med(mut f: impl FnMut()) -> f64 {
    for _ in 0..50 { f(); }
    let mut ts: Vec<f64> = (0..500).map(|_| { let t = Instant::now(); f(); t.elapsed().as_secs_f64() * 1e3 }).collect();
    ts.sort_by(|a, b| a.total_cmp(b));
    ts[ts.len() / 2]
}
fn main() {
    let ck = std::path::Path::new("runs/checkpoints/tw50-mlp-zero-motion");
    let (model, _man) = dlo::train::checkpoint::load(ck).unwrap();
    let fast = FastModel::of(&model).unwrap();
    let f = model.features.clone();
    let mut samples = dlo::bench::synthetic_samples(64, 3);
    let s0 = samples[0].clone();
    for s in samples.iter_mut() { s.state_0 = s0.state_0; s.r_left_0 = s0.r_left_0; s.r_right_0 = s0.r_right_0; s.t_left_0 = s0.t_left_0; }
    if std::env::args().nth(1).as_deref() == Some("loop") {
        let x = Inputs::from_table(f.table(&samples));
        let sh = fast.shared_part(&x).unwrap();
        for _ in 0..20000 { std::hint::black_box(fast.forward_shared(&x, &sh, 1)); }
        return;
    }
    println!("table {:.4} ms", med(|| { std::hint::black_box(f.table(&samples)); }));
    println!("table_shared_start {:.4} ms", med(|| { std::hint::black_box(f.table_shared_start(&samples)); }));
    let (t1, t2) = (f.table(&samples), f.table_shared_start(&samples));
    assert!(t1.rot == t2.rot && t1.cable == t2.cable && t1.edges == t2.edges && t1.trans == t2.trans && t1.move_vec == t2.move_vec && t1.target == t2.target);
    let x = Inputs::from_table(f.table(&samples));
    println!("shared_part {:.4} ms", med(|| { std::hint::black_box(fast.shared_part(&x)); }));
    let sh = fast.shared_part(&x).unwrap();
    println!("forward_shared {:.4} ms", med(|| { std::hint::black_box(fast.forward_shared(&x, &sh, 2)); }));
    println!("forward_shared 1 thread {:.4} ms", med(|| { std::hint::black_box(fast.forward_shared(&x, &sh, 1)); }));
    println!("forward_parallel {:.4} ms", med(|| { std::hint::black_box(fast.forward_parallel(&x, 2)); }));
    println!("forward 1 thread {:.4} ms", med(|| { std::hint::black_box(fast.forward_parallel(&x, 1)); }));
    let d = fast.forward_parallel(&x, 2);
    println!("next_states {:.4} ms", med(|| { std::hint::black_box(dlo::model::next_states(&samples, &d, 1.0)); }));
    let a = fast.forward_shared(&x, &sh, 2);
    let md = a.iter().zip(&d).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    println!("max diff shared vs full {md:e}");
}
#[allow(dead_code)]
fn unused() {}
