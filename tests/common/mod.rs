//! Shared test fixtures.
#![allow(dead_code)]

pub mod archive;

use std::path::PathBuf;
use std::sync::OnceLock;

use dlo::dataset::{Dataset, Sample};
use dlo::rng::Rng;

/// A plausible random sample: a sagging cable between two grippers, moved a little.
pub fn synthetic_sample(rng: &mut Rng) -> Sample {
    dlo::measure::synthetic_sample(rng)
}

pub fn synthetic_samples(n: usize, seed: u64) -> Vec<Sample> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| synthetic_sample(&mut rng)).collect()
}

/// CEM's candidates: `n` synthetic samples that all share the first one's current state
/// (cable and both grippers) and differ in their moves.
pub fn shared_start_samples(n: usize, seed: u64) -> Vec<Sample> {
    let mut samples = synthetic_samples(n, seed);
    let first = samples[0].clone();
    for s in samples.iter_mut() {
        (s.state_0, s.r_left_0, s.r_right_0, s.t_left_0) = (
            first.state_0,
            first.r_left_0,
            first.r_right_0,
            first.t_left_0,
        );
    }
    samples
}

/// A tiny simulated two-wire 50 dataset (generated once per test binary).
pub fn tiny_dataset() -> &'static Dataset {
    static DS: OnceLock<Dataset> = OnceLock::new();
    DS.get_or_init(|| {
        let dir: PathBuf =
            std::env::temp_dir().join(format!("dlo-test-tiny-{}", std::process::id()));
        let mut spec = dlo::sim::generate::GeneratorSpec::new(
            dlo::sim::preset("two-wire-50").unwrap(),
            Default::default(),
            1.0,
            1,
        )
        .unwrap();
        spec.split_sizes = [256, 64, 64];
        spec.moves.moves_per_sequence = 8;
        let rig = dlo::robot::Rig::builtin();
        let _ = std::fs::remove_dir_all(&dir);
        dlo::sim::generate::generate(
            &spec,
            &rig,
            &dir,
            2,
            true,
            &dlo::progress::Reporter::silent(),
        )
        .expect("tiny dataset");
        Dataset::load(&dir).expect("loads")
    })
}

/// A model whose every parameter is moved off its initial value: kernels by 30 % of their
/// spread, and biases, layer-norm scales and shifts and LSTM biases (which start at 0 or 1)
/// by about 0.1, so that a fast path that ignored or mis-indexed any of them would differ.
pub fn perturbed_model(
    kind: dlo::model::ModelKind,
    features: &dlo::features::Features,
    seed: u64,
) -> dlo::model::Model {
    let model = dlo::model::Model::new(
        dlo::model::ModelSpec::paper(kind),
        features.clone(),
        seed,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let mut p = dlo::model::fast::FlatParams::from_store(&model.params).unwrap();
    let mut rng = Rng::new(seed ^ 0x5eed);
    for v in p.values.iter_mut() {
        let rms = (v.iter().map(|x| (x * x) as f64).sum::<f64>() / v.len() as f64).sqrt();
        let is_unit_scale = v.iter().all(|x| *x == 1.0);
        let spread = if is_unit_scale || rms == 0.0 {
            0.1
        } else {
            0.3 * rms
        };
        v.iter_mut()
            .for_each(|x| *x += (spread * rng.normal()) as f32);
    }
    p.write_to(&model.params).unwrap();
    model
}

/// The workbench drawn into a `w` x `h` TestBackend, as text.
pub fn screen(app: &dlo::tui::app::App, w: u16, h: u16) -> String {
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| dlo::tui::ui::draw(f, app)).unwrap();
    let buf = t.backend().buffer().clone();
    let mut s = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            s.push_str(buf[(x, y)].symbol());
        }
        s.push('\n');
    }
    s
}
