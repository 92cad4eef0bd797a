//! The UR3 URDF against an independent DH computation; IK round trips; feasibility checks.

use dlo::rng::Rng;
use dlo::robot::dh::{UR3, fk_matrix};
use dlo::robot::rig::Infeasible;
use dlo::robot::{ArmModel, ArmSide, Rig, RigPose, RobotError};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::path::Path;

fn arm() -> ArmModel {
    ArmModel::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur3.urdf"))
        .expect("URDF loads")
}

fn random_joints(rng: &mut Rng) -> [f64; 6] {
    std::array::from_fn(|_| rng.range(-std::f64::consts::PI, std::f64::consts::PI))
}

#[test]
fn urdf_forward_kinematics_equals_the_dh_table() {
    let arm = arm();
    let mut rng = Rng::new(11);
    for _ in 0..500 {
        let q = random_joints(&mut rng);
        let urdf = arm.fk_flange(&q).to_homogeneous();
        let dh = fk_matrix(&UR3, &q);
        let dp = (urdf.fixed_slice::<3, 1>(0, 3) - dh.fixed_slice::<3, 1>(0, 3)).norm();
        let dr = (urdf.fixed_slice::<3, 3>(0, 0) - dh.fixed_slice::<3, 3>(0, 0))
            .abs()
            .max();
        assert!(
            dp < 1e-6 && dr < 1e-6,
            "q = {q:?}: position {dp:e} m, rotation {dr:e}"
        );
    }
}

#[test]
fn flat_forward_kinematics_equals_k_and_its_jacobian_equals_finite_differences() {
    let arm = arm();
    let mut rng = Rng::new(12);
    for _ in 0..200 {
        let q = random_joints(&mut rng);
        let (fast, reference) = (arm.fk_flange(&q), arm.fk_flange_k(&q));
        assert!(
            (fast.translation.vector - reference.translation.vector).norm() < 1e-12,
            "q = {q:?}"
        );
        assert!(
            fast.rotation.angle_to(&reference.rotation) < 1e-12,
            "q = {q:?}"
        );
        for (a, b) in arm.skeleton(&q).iter().zip(arm.skeleton_k(&q)) {
            assert!((a - b).norm() < 1e-12, "skeleton at q = {q:?}");
        }
        assert_eq!(arm.skeleton(&q).len(), arm.skeleton_k(&q).len());
        let (flange, j) = arm.fk_jacobian(&q).expect("the UR3 URDF is a serial chain");
        assert!((flange.translation.vector - reference.translation.vector).norm() < 1e-12);
        // Column i: the flange's linear and angular velocity per unit speed of joint i.
        let h = 1e-6;
        for i in 0..6 {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (p, m) = (arm.fk_flange_k(&qp), arm.fk_flange_k(&qm));
            let v = (p.translation.vector - m.translation.vector) / (2.0 * h);
            let w = (p.rotation * m.rotation.inverse()).scaled_axis() / (2.0 * h);
            for r in 0..3 {
                assert!(
                    (j[(r, i)] - v[r]).abs() < 1e-7,
                    "dp/dq{i} at q = {q:?}: {} vs {}",
                    j[(r, i)],
                    v[r]
                );
                assert!((j[(r + 3, i)] - w[r]).abs() < 1e-7, "dw/dq{i} at q = {q:?}");
            }
        }
    }
}

#[test]
fn urdf_has_the_ur_names_limits_and_visuals() {
    let arm = arm();
    for name in [
        "base_link",
        "shoulder_link",
        "upper_arm_link",
        "forearm_link",
        "wrist_1_link",
        "wrist_2_link",
        "wrist_3_link",
        "tool0",
    ] {
        assert!(arm.link_names().iter().any(|l| l == name), "link {name}");
    }
    assert!(
        arm.limits()
            .iter()
            .all(|(lo, hi)| (*lo + 2.0 * std::f64::consts::PI).abs() < 1e-9
                && (*hi - 2.0 * std::f64::consts::PI).abs() < 1e-9)
    );
    assert!(arm.visuals().len() >= 8, "every moving link is drawable");
    let err = arm
        .check_limits(&[0.0, 0.0, 7.0, 0.0, 0.0, 0.0])
        .expect_err("outside limits");
    assert!(
        matches!(err, RobotError::OutOfLimit { ref joint, .. } if joint == "elbow_joint"),
        "{err}"
    );
}

#[test]
fn ik_round_trips_fk_and_prefers_the_seed() {
    let rig = Rig::builtin();
    let mut rng = Rng::new(5);
    let mut solved = 0;
    for _ in 0..200 {
        let q = random_joints(&mut rng);
        let side = if rng.uniform() < 0.5 {
            ArmSide::Right
        } else {
            ArmSide::Left
        };
        let tcp = rig.tcp_world(side, &q);
        // From a different seed: some branch reaching the same pose.
        let other = rig
            .ik_tcp(side, &tcp, &[0.0; 6])
            .expect("reachable by construction");
        let back = rig.tcp_world(side, &other);
        assert!((back.translation.vector - tcp.translation.vector).norm() < 1e-9);
        assert!(back.rotation.angle_to(&tcp.rotation) < 1e-9);
        // Seeded with the answer: that very configuration.
        let same = rig.ik_tcp(side, &tcp, &q).expect("reachable");
        for (a, b) in same.iter().zip(&q) {
            assert!((a - b).abs() < 1e-7, "{same:?} vs {q:?}");
        }
        solved += 1;
    }
    assert_eq!(solved, 200);
}

#[test]
fn ik_answers_the_branch_nearest_the_seed() {
    use dlo::robot::dh::{ik_analytic, wrap_pi};
    use dlo::robot::ik::solve_flange;
    // The planner's weights: big joints cost more.
    const W: [f64; 6] = [3.0, 3.0, 2.0, 1.0, 1.0, 1.0];
    let arm = arm();
    let mut rng = Rng::new(6);
    for _ in 0..300 {
        let target = arm.fk_flange(&random_joints(&mut rng));
        let seed = random_joints(&mut rng);
        let q = solve_flange(
            &arm,
            &target,
            &seed,
            &dlo::robot::IkOptions::default(),
            "test",
        )
        .expect("reachable by construction");
        let dist = |q: &[f64; 6]| -> f64 {
            (0..6)
                .map(|i| {
                    let (lo, hi) = arm.limits()[i];
                    let base = seed[i] + wrap_pi(q[i] - seed[i]);
                    let v = (-2..=2)
                        .map(|k| base + k as f64 * 2.0 * std::f64::consts::PI)
                        .filter(|v| *v >= lo && *v <= hi)
                        .min_by(|a, b| (a - seed[i]).abs().total_cmp(&(b - seed[i]).abs()))
                        .expect("the UR3 joints turn +-2 pi");
                    W[i] * (v - seed[i]) * (v - seed[i])
                })
                .sum()
        };
        let nearest = ik_analytic(&UR3, &target, seed[5])
            .iter()
            .map(&dist)
            .fold(f64::INFINITY, f64::min);
        assert!(
            dist(&q) <= nearest + 1e-6,
            "answer at {} from the seed, a branch at {nearest}",
            dist(&q)
        );
    }
}

#[test]
fn only_an_arm_that_is_the_dh_table_skips_the_numerical_ik_search() {
    use dlo::robot::ik::solve_flange;
    let arm = arm();
    assert!(
        arm.matches_dh(),
        "the UR3 URDF is the DH table (deviation {:e})",
        arm.deviation_from_dh()
    );
    // The same arm with a forearm 1 mm longer: the closed form is now only a start.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/ur3.urdf");
    let text = std::fs::read_to_string(&path).unwrap();
    let longer = text.replacen(
        r#"<origin xyz="-0.21325 0 0.11235""#,
        r#"<origin xyz="-0.21425 0 0.11235""#,
        1,
    );
    assert_ne!(
        longer, text,
        "the wrist_1 joint origin is where this test expects it"
    );
    let other = ArmModel::from_urdf(&urdf_rs::read_from_string(&longer).unwrap(), &path).unwrap();
    assert!(!other.matches_dh());
    assert!(
        other.deviation_from_dh() > 5e-4,
        "{:e}",
        other.deviation_from_dh()
    );
    let mut rng = Rng::new(3);
    for _ in 0..50 {
        let q = random_joints(&mut rng);
        let target = other.fk_flange(&q);
        let seed: [f64; 6] = std::array::from_fn(|i| q[i] + 0.05);
        let sol = solve_flange(
            &other,
            &target,
            &seed,
            &dlo::robot::IkOptions::default(),
            "test",
        )
        .expect("reachable by construction");
        let reached = other.fk_flange(&sol);
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-8);
    }
    // Out of reach for both: an error either way (the exact arm without searching).
    let far = Isometry3::from_parts(Translation3::new(1.5, 0.0, 0.2), UnitQuaternion::identity());
    for a in [&arm, &other] {
        assert!(
            solve_flange(
                a,
                &far,
                &[0.0; 6],
                &dlo::robot::IkOptions::default(),
                "test"
            )
            .is_err()
        );
    }
}

#[test]
fn unreachable_poses_are_reported_not_guessed() {
    let rig = Rig::builtin();
    let far = Isometry3::from_parts(Translation3::new(1.5, 0.0, 0.2), UnitQuaternion::identity());
    let err = rig
        .ik_tcp(ArmSide::Right, &far, &[0.0; 6])
        .expect_err("1.5 m is out of a UR3's reach");
    assert!(
        err.to_string()
            .contains("no inverse kinematics solution for the right arm"),
        "{err}"
    );
}

#[test]
fn feasibility_rejects_collisions_and_the_table() {
    let rig = Rig::builtin();
    let (right, left) = rig.standard_poses(0.4);
    let seed = dlo::robot::HOME_JOINTS;
    let qr = rig.ik_tcp(ArmSide::Right, &right, &seed).unwrap();
    let ql = rig.ik_tcp(ArmSide::Left, &left, &seed).unwrap();
    rig.check_feasible(&RigPose {
        right: qr,
        left: ql,
    })
    .expect("the standard pose is feasible");
    // Both TCPs at the same point: the grippers collide.
    let meet = Isometry3::from_parts(Translation3::new(0.3, 0.35, 0.25), right.rotation);
    let meet_l = Isometry3::from_parts(Translation3::new(0.3, 0.36, 0.25), left.rotation);
    let qr = rig.ik_tcp(ArmSide::Right, &meet, &seed).unwrap();
    let ql = rig.ik_tcp(ArmSide::Left, &meet_l, &seed).unwrap();
    assert!(matches!(
        rig.check_feasible(&RigPose {
            right: qr,
            left: ql
        }),
        Err(Infeasible::Collision { .. })
    ));
    // A TCP under the table.
    let low = Isometry3::from_parts(Translation3::new(0.3, 0.15, -0.05), right.rotation);
    let qr = rig.ik_tcp(ArmSide::Right, &low, &seed).unwrap();
    let ql = rig.ik_tcp(ArmSide::Left, &left, &seed).unwrap();
    assert!(matches!(
        rig.check_feasible(&RigPose {
            right: qr,
            left: ql
        }),
        Err(Infeasible::TooLow { .. })
    ));
}

fn dlo(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_dlo"))
        .args(args)
        .output()
        .expect("run dlo")
}

#[test]
fn cli_fk_and_ik_agree() {
    let out = dlo(&[
        "robot", "fk", "--arm", "left", "--joints", "0.3", "-1.2", "1.4", "-0.5", "1.1", "0.7",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = &v["dh_base"]["tcp"];
    let pos: Vec<f64> = p["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let q: Vec<f64> = p["quaternion_xyzw"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    // Dataset convention: x and y negated, rotation turned by 180 degrees about z.
    let d = &v["dataset_base"]["tcp"]["position"];
    assert!(
        (d[0].as_f64().unwrap() + pos[0]).abs() < 1e-12
            && (d[1].as_f64().unwrap() + pos[1]).abs() < 1e-12
    );
    let pose = format!(
        "{} {} {} {} {} {} {}",
        pos[0], pos[1], pos[2], q[0], q[1], q[2], q[3]
    );
    let out = dlo(&[
        "robot",
        "ik",
        "--arm",
        "left",
        "--pose",
        &pose,
        "--start-joints",
        "0.3",
        "-1.2",
        "1.4",
        "-0.5",
        "1.1",
        "0.7",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let joints: Vec<f64> = v["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for (a, b) in joints.iter().zip([0.3, -1.2, 1.4, -0.5, 1.1, 0.7]) {
        assert!((a - b).abs() < 1e-6, "{joints:?}");
    }
    let out = dlo(&["robot", "ik", "--arm", "right", "--pose", "2 0 0 0 0 0 1"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no inverse kinematics solution"));
}
