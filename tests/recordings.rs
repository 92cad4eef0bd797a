//! Recordings are checked with the real Rerun command-line tool of the same version
//! (`pip install rerun-sdk==0.36.3`): `rerun rrd verify`, and `rerun rrd print` for the
//! entity paths and timelines.

mod common;

use std::path::Path;
use std::process::Command;

use dlo::robot::{ArmSide, Rig};

fn rerun(args: &[&str]) -> String {
    let out = Command::new("rerun").args(args).env("RERUN_ANALYTICS", "false").output().expect(
        "the `rerun` command-line tool is needed for these tests: pip install rerun-sdk==0.36.3 (the CI script installs it)",
    );
    assert!(
        out.status.success(),
        "rerun {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// Verifies a recording and returns (entity listing, verbose listing).
fn check(path: &Path) -> (String, String) {
    let p = path.to_str().unwrap();
    let v = rerun(&["rrd", "verify", p]);
    assert!(v.contains("verified without error"), "{v}");
    (
        rerun(&["rrd", "print", p]),
        rerun(&["rrd", "print", "-vv", p]),
    )
}

fn dlo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .args(args)
        .output()
        .expect("run dlo")
}

/// The recording carries its default layout: a blueprint store with a viewport and these
/// views (their names are in the most verbose listing only).
fn assert_layout(path: &Path, views: &[&str]) {
    let all = rerun(&["rrd", "print", "-vvv", path.to_str().unwrap()]);
    assert!(all.contains("Blueprint"), "no blueprint store");
    assert_has(&all, &["/viewport", "ViewportBlueprint:root_container"]);
    assert_has(&all, views);
}

fn assert_has(listing: &str, items: &[&str]) {
    for i in items {
        assert!(
            listing.contains(i),
            "{i} missing from the recording:\n{}",
            &listing[..listing.len().min(3000)]
        );
    }
}

#[test]
fn dataset_recording_has_arms_cables_scalars_on_the_sample_timeline() {
    let ds = common::tiny_dataset();
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("d.rrd");
    let o = dlo(&[
        "record",
        "dataset",
        ds.dir.to_str().unwrap(),
        "--split",
        "test",
        "--indices",
        "0",
        "3",
        "5",
        "--rrd",
        rrd.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (list, verbose) = check(&rrd);
    assert_has(
        &list,
        &[
            "/world/robots/right/links/tool0",
            "/world/robots/left/links/upper_arm_link",
            "/world/robots/left/links/forearm_link/visual_",
            "/world/grippers/right",
            "/world/grippers/left/axes",
            "/world/cable/initial",
            "/world/cable/ground_truth",
            "/metrics/l3_cm",
            "/sample/description",
            "Cylinders3D",
            "LineStrips3D",
            // +Z up at the 3D views' origin (the root), not only below it.
            "- / - data columns: [ViewCoordinates:xyz]",
        ],
    );
    assert_has(&verbose, &["index_name: sample"]);
    assert_layout(&rrd, &["motion L3(s1,s0) [cm]", "samples"]);
    // The 3D view's eye: out on the built-in camera's line to the workspace, +Z up.
    let all = rerun(&["rrd", "print", "-vvv", rrd.to_str().unwrap()]);
    assert_has(
        &all,
        &[
            "/EyeControls3D",
            "[[1.725, 0.35, 0.725]]",
            "[[0.3, 0.35, 0.2]]",
            "[[0.0, 0.0, 1.0]]",
        ],
    );
    assert!(
        !dir.path().read_dir().unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .contains(".tmp-")),
        "no temporary file left"
    );
}

#[test]
fn training_and_evaluation_recordings() {
    let ds = common::tiny_dataset();
    let dir = tempfile::tempdir().unwrap();
    let ck = dir.path().join("ck");
    let o = dlo(&[
        "train",
        "--dataset",
        ds.dir.to_str().unwrap(),
        "--model",
        "mlp",
        "--epochs",
        "2",
        "--batch-size",
        "64",
        "--out",
        ck.to_str().unwrap(),
        "--quiet",
        "--record-samples",
        "3",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (list, verbose) = check(&ck.join("train.rrd"));
    assert_has(
        &list,
        &[
            "/train/loss",
            "/train/val_loss",
            "/train/val_median_rel",
            "/world/cable/prediction",
            "/metrics/relative_error",
        ],
    );
    assert_has(
        &verbose,
        &[
            "index_name: epoch",
            "index_name: step",
            "index_name: sample",
        ],
    );
    assert_layout(
        &ck.join("train.rrd"),
        &["validation median relative error", "recorded samples"],
    );

    let eval_dir = dir.path().join("eval");
    let o = dlo(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--dataset",
        ds.dir.to_str().unwrap(),
        "--out",
        eval_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (list, _) = check(&eval_dir.join("eval.rrd"));
    assert_layout(
        &eval_dir.join("eval.rrd"),
        &[
            "rig: s0, s1 and the prediction",
            "relative error",
            "L3 [cm]",
        ],
    );
    assert_has(
        &list,
        &[
            "/world/cable/prediction",
            "/world/cable/ground_truth",
            "/metrics/relative_error",
            "/world/robots/right/links/tool0",
        ],
    );
    let o = dlo(&[
        "record",
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--dataset",
        ds.dir.to_str().unwrap(),
        "--indices",
        "1",
        "--rrd",
        dir.path().join("e.rrd").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("5th / 50th / 95th percentile"));
    check(&dir.path().join("e.rrd"));
}

#[test]
fn logged_arm_geometry_sits_where_forward_kinematics_says() {
    let rig = Rig::builtin();
    let q = [0.4, -1.1, 1.3, -1.9, -1.4, 0.6];
    for side in [ArmSide::Right, ArmSide::Left] {
        let logged = dlo::record::arm_link_transforms(&rig, side, &q);
        let tool0 = logged
            .iter()
            .find(|(p, _)| p.ends_with("/links/tool0"))
            .expect("tool0 is logged")
            .1;
        let fk = rig.flange_world(side, &q);
        assert!((tool0.translation.vector - fk.translation.vector).norm() < 1e-12);
        assert!(tool0.rotation.angle_to(&fk.rotation) < 1e-12);
        // The base stays at the rig's base; the shoulder sits d1 = 0.1519 m above it.
        let base = logged
            .iter()
            .find(|(p, _)| p.ends_with("/links/base_link"))
            .unwrap()
            .1;
        let shoulder = logged
            .iter()
            .find(|(p, _)| p.ends_with("/links/shoulder_link"))
            .unwrap()
            .1;
        assert!((base.translation.vector - rig.dh_base(side).translation.vector).norm() < 1e-12);
        assert!(((shoulder.translation.vector - base.translation.vector).z - 0.1519).abs() < 1e-12);
        assert!(
            logged
                .iter()
                .all(|(p, _)| p.starts_with(&format!("world/robots/{}/links/", side.name())))
        );
    }
}
