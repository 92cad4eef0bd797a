//! CEM planning: with the simulator itself as the model it finds a move that really works;
//! with a learned model the CLI plans, executes in the simulator, and records it all.

mod common;

use std::process::Command;

use dlo::plan::{CemSpec, Move, Problem, SimPredictor, execute, plan, relative_exact};
use dlo::robot::rig::RigPose;
use dlo::robot::{ArmSide, Rig};
use dlo::sim::{Cable, Grip, preset};

/// The benchmarks' start: TCPs 40 cm apart, and the joints that reach them.
fn start_pose(rig: &Rig) -> (nalgebra::Isometry3<f64>, nalgebra::Isometry3<f64>, RigPose) {
    let (right, left) = rig.standard_poses(0.4);
    let seed = dlo::robot::HOME_JOINTS;
    (
        right,
        left,
        RigPose {
            right: rig.ik_tcp(ArmSide::Right, &right, &seed).unwrap(),
            left: rig.ik_tcp(ArmSide::Left, &left, &seed).unwrap(),
        },
    )
}

/// The two-wire 50 cable at rest between these TCP poses.
fn settled(rig: &Rig, right: nalgebra::Isometry3<f64>, left: nalgebra::Isometry3<f64>) -> Cable {
    Cable::settle(
        &preset("two-wire-50").unwrap(),
        Grip::along(rig.cable_direction),
        right,
        left,
    )
    .unwrap()
}

#[test]
fn with_the_simulator_as_the_model_cem_finds_a_move_that_works() {
    let rig = Rig::builtin();
    let (right, left, joints) = start_pose(&rig);
    let cable = settled(&rig, right, left);
    // The target: what a known move does to the cable.
    let truth = Move {
        left_translation: [0.02, -0.03, 0.015],
        left_rotation: [0.15, 0.0, 0.1],
        right_rotation: [0.0, 0.1, -0.1],
    };
    let (r1, l1) = truth.apply(&right, &left);
    let mut moved = cable.clone();
    moved.move_to(&r1, &l1).unwrap();
    let problem = Problem {
        right,
        left,
        joints,
        state: relative_exact(&cable),
        desired: relative_exact(&moved),
        cable_length: 0.5,
    };
    let no_motion = dlo::geometry::l3(&problem.desired, &problem.state);
    let spec = CemSpec {
        samples: 32,
        elites: 4,
        iterations: 8,
        ..Default::default()
    };
    let mut sim = SimPredictor {
        cable: cable.clone(),
    };
    let mut iterations = 0;
    // A slow observer (a recording, say) is not part of the plan's time.
    let observer_sleep = std::time::Duration::from_millis(20);
    let wall = std::time::Instant::now();
    let p = plan(
        &mut sim,
        &rig,
        &problem,
        &spec,
        Some(&mut |_| {
            iterations += 1;
            std::thread::sleep(observer_sleep);
        }),
    )
    .expect("an executable move");
    let wall = wall.elapsed().as_secs_f64();
    assert_eq!(iterations, 8);
    assert!(
        p.seconds > 0.0 && p.seconds <= wall - 8.0 * observer_sleep.as_secs_f64(),
        "plan {:.3} s of {wall:.3} s",
        p.seconds
    );
    let (_, executed) = execute(&cable, &p).unwrap();
    let err = dlo::geometry::l3(&problem.desired, &executed);
    assert!(
        err < 0.004,
        "executed L3 {:.2} mm (the move itself is {:.1} mm)",
        1e3 * err,
        1e3 * no_motion
    );
    assert!(no_motion > 0.03);
    // The plan is executable: its joints reach its TCP poses.
    let r = rig.tcp_world(ArmSide::Right, &p.joints_right);
    assert!(
        (r.translation.vector
            - dlo::geometry::pose_from_array(&p.right_tcp)
                .translation
                .vector)
            .norm()
            < 1e-9
    );
}

fn dlo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .args(args)
        .output()
        .expect("run dlo")
}

#[test]
fn plan_and_shape_with_a_trained_model_execute_and_record() {
    let ds = common::tiny_dataset();
    let d = ds.dir.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("mlp");
    let o = dlo(&[
        "train",
        "--dataset",
        d,
        "--model",
        "mlp",
        "--augment",
        "zero-motion",
        "--epochs",
        "15",
        "--batch-size",
        "32",
        "--out",
        ck.to_str().unwrap(),
        "--quiet",
        "--no-rrd",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.path().join("shape");
    let o = dlo(&[
        "shape",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--dataset",
        d,
        "--indices",
        "0",
        "7",
        "--rounds",
        "2",
        "--iterations",
        "4",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["targets"], 2);
    for t in v["outcomes"].as_array().unwrap() {
        let ex = t["executed_l3"].as_array().unwrap();
        assert!(
            !ex.is_empty() && ex.len() <= 2,
            "executed in the simulator: {t}"
        );
        assert!(ex.iter().all(|e| e.as_f64().unwrap().is_finite()));
    }
    assert!(
        v["median_executed_final_cm"].as_f64().unwrap()
            < v["median_no_motion_cm"].as_f64().unwrap(),
        "planning beats standing still"
    );
    let rrd = out.join("plan.rrd");
    let list = String::from_utf8_lossy(
        &Command::new("rerun")
            .args(["rrd", "print", rrd.to_str().unwrap()])
            .output()
            .expect("rerun CLI")
            .stdout,
    )
    .into_owned();
    for e in [
        "/plan/candidates",
        "/plan/elites",
        "/plan/mean",
        "/plan/chosen",
        "/world/cable/desired",
        "/world/cable/executed",
        "/world/robots/left/links/tool0",
    ] {
        assert!(list.contains(e), "{e} missing");
    }
    let verbose = String::from_utf8_lossy(
        &Command::new("rerun")
            .args(["rrd", "print", "-vv", rrd.to_str().unwrap()])
            .output()
            .unwrap()
            .stdout,
    )
    .into_owned();
    assert!(verbose.contains("index_name: iteration") && verbose.contains("index_name: sample"));
    // Its default layout (the names are in the most verbose listing).
    let all = String::from_utf8_lossy(
        &Command::new("rerun")
            .args(["rrd", "print", "-vvv", rrd.to_str().unwrap()])
            .output()
            .unwrap()
            .stdout,
    )
    .into_owned();
    assert!(
        all.contains("/viewport") && all.contains("rig: desired, executed and CEM's candidates"),
        "no plan layout"
    );
}

#[test]
fn a_candidate_sample_reused_for_another_move_is_that_moves_sample() {
    // CEM writes each iteration's moves into the samples of the previous one.
    let rig = Rig::builtin();
    let (right, left, joints) = start_pose(&rig);
    let state = common::synthetic_samples(1, 3)[0].state_0;
    let problem = Problem {
        right,
        left,
        joints,
        state,
        desired: state,
        cable_length: 0.5,
    };
    let a = Move {
        left_translation: [0.02, -0.03, 0.015],
        left_rotation: [0.15, 0.0, 0.1],
        right_rotation: [0.0, 0.1, -0.1],
    };
    let b = Move {
        left_translation: [-0.01, 0.0, 0.03],
        left_rotation: [0.0, -0.2, 0.05],
        right_rotation: [0.3, 0.0, 0.0],
    };
    let mut s = problem.sample_of(&a);
    assert_ne!(s, problem.sample_of(&b));
    problem.set_move(&mut s, &b);
    assert_eq!(s, problem.sample_of(&b));
}

#[test]
fn the_plan_benchmark_runs_and_prints_its_floor() {
    // Timings are not checked (that is the benchmark's job), only that every line is there.
    let out = dlo::bench::plan_time(2, None, dlo::model::fast::bf16::Precision::Bf16).unwrap();
    for line in [
        "median",
        "with the candle reference network",
        "one model call on a population of 64",
        "its largest product alone on one core",
        "plan in bf16 (precision bf16",
        "f32 / bf16",
    ] {
        assert!(out.contains(line), "no '{line}' in:\n{out}");
    }
}

#[test]
fn the_planners_two_half_populations_give_the_numbers_of_one_batch() {
    use dlo::features::Features;
    use dlo::model::fast::{FastModel, Inputs};
    use dlo::model::{Model, ModelKind, ModelSpec};
    use dlo::plan::{ModelPredictor, Predictor};
    // CEM's candidates: one current state (cable and grippers), many moves.
    let samples = common::shared_start_samples(41, 21);
    for kind in [ModelKind::Mlp, ModelKind::Jacmlp] {
        let features = Features::fit(
            kind.paper_representation(),
            &common::synthetic_samples(40, 11),
        );
        let model = Model::new(
            ModelSpec::paper(kind),
            features.clone(),
            5,
            &candle_core::Device::Cpu,
        )
        .unwrap();
        let fast = FastModel::of(&model).unwrap();
        for scale in [None, Some(0.9)] {
            let mut predictor =
                ModelPredictor::new(FastModel::of(&model).unwrap(), features.clone(), scale);
            for n in [1, 2, 41] {
                let s = &samples[..n];
                // One batch, split by rows inside the forward pass.
                let scaled: Vec<_> = s
                    .iter()
                    .map(|x| scale.map_or(x.clone(), |k| dlo::features::scale_sample(x, k)))
                    .collect();
                let x = Inputs::from_table(features.table_shared_start(&scaled));
                let part = fast.shared_part(&x).unwrap();
                let one_batch = dlo::model::next_states(
                    s,
                    &fast.forward_shared(&x, &part, 2),
                    scale.unwrap_or(1.0),
                );
                assert_eq!(
                    predictor.predict(s),
                    one_batch,
                    "{kind:?}, scale {scale:?}, {n} candidates"
                );
            }
        }
    }
}

/// A predictor that promises the target the further apart the grippers end up, so CEM plans
/// a move that pulls the cable taut: the simulator refuses it, and the target ends there
/// with the error of where it stands instead of failing the whole run.
#[test]
fn a_plan_the_cable_cannot_follow_ends_its_target_instead_of_the_run() {
    struct Apart;
    impl dlo::plan::Predictor for Apart {
        fn predict(&mut self, samples: &[dlo::dataset::Sample]) -> Vec<dlo::dataset::State> {
            samples
                .iter()
                .map(|s| {
                    let shift = nalgebra::Vector3::new(10.0 * s.t_left_1.norm(), 0.0, 0.0);
                    s.state_0.map(|p| p + shift)
                })
                .collect()
        }
    }
    let rig = Rig::builtin();
    let (right, left, joints) = start_pose(&rig);
    let cable = settled(&rig, right, left);
    let state = relative_exact(&cable);
    let desired = state.map(|p| p + nalgebra::Vector3::new(10.0, 0.0, 0.0));
    let problem = Problem {
        right,
        left,
        joints,
        state,
        desired,
        cable_length: 0.5,
    };
    let sample = dlo::dataset::Sample {
        r_left_0: nalgebra::Matrix3::identity(),
        r_right_0: nalgebra::Matrix3::identity(),
        t_left_0: nalgebra::Vector3::zeros(),
        state_0: state,
        r_left_1: nalgebra::Matrix3::identity(),
        r_right_1: nalgebra::Matrix3::identity(),
        t_left_1: nalgebra::Vector3::zeros(),
        state_1: desired,
    };
    let sc = dlo::plan::Scenario {
        index: 7,
        problem,
        cable: Some(cable),
        sample,
    };
    let spec = CemSpec {
        max_distance: 0.999,
        ..Default::default()
    };
    let no_motion = dlo::geometry::l3(&sc.problem.desired, &sc.problem.state);
    let o = dlo::plan::shape(
        &mut Apart,
        &rig,
        &sc,
        &spec,
        3,
        0.01,
        &Default::default(),
        None,
        &mut |_, _, _| {},
    )
    .expect("a refused plan ends the target, not the run");
    let why = o.refused.as_deref().expect("the taut plan is refused");
    assert!(
        why.starts_with("round 1: ") && why.contains("taut"),
        "{why}"
    );
    assert_eq!(o.executed_l3, vec![no_motion]);
    let s = dlo::plan::summary::summarize("c", "d", dlo::dataset::Split::Test, 3, spec, vec![o]);
    assert_eq!(s.refused, 1);
    assert!(
        s.render()
            .contains("1 targets ended on a plan the simulator refused")
    );
}
