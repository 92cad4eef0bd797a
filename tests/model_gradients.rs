//! Every parameter of every network receives a gradient (catches silently detached layers,
//! e.g. candle ops without a backward pass), for every representation.

mod common;

use candle_core::Device;
use dlo::features::{Features, Representation};
use dlo::model::{Model, ModelKind, ModelSpec, l1_loss};

#[test]
fn every_parameter_of_every_model_gets_a_gradient() {
    let samples = common::synthetic_samples(8, 1);
    for kind in ModelKind::learned() {
        for rep in Representation::all() {
            let features = Features::fit(rep, &samples);
            let model =
                Model::new(ModelSpec::paper(kind), features.clone(), 3, &Device::Cpu).unwrap();
            let batch = features.batch(&samples, &Device::Cpu).unwrap();
            let loss = l1_loss(&model.forward(&batch).unwrap(), &batch.target).unwrap();
            let grads = loss.backward().unwrap();
            for (name, var) in &model.params.vars {
                let g = grads
                    .get(var)
                    .unwrap_or_else(|| panic!("{kind} {rep}: {name} has no gradient"));
                let m = g
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap();
                assert!(
                    m > 0.0 && m.is_finite(),
                    "{kind} {rep}: gradient of {name} is {m}"
                );
            }
        }
    }
}

#[test]
fn no_motion_predicts_zero_and_shapes_are_right() {
    let samples = common::synthetic_samples(5, 2);
    let features = Features::fit(ModelKind::Mlp.paper_representation(), &samples);
    let batch = features.batch(&samples, &Device::Cpu).unwrap();
    let m = Model::new(
        ModelSpec::paper(ModelKind::NoMotion),
        features.clone(),
        0,
        &Device::Cpu,
    )
    .unwrap();
    assert_eq!(
        m.forward(&batch)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
        0.0
    );
    for kind in ModelKind::learned() {
        let f = Features::fit(kind.paper_representation(), &samples);
        let b = f.batch(&samples, &Device::Cpu).unwrap();
        let m = Model::new(ModelSpec::paper(kind), f, 0, &Device::Cpu).unwrap();
        assert_eq!(m.forward(&b).unwrap().dims(), &[5, 64, 3], "{kind}");
    }
}
