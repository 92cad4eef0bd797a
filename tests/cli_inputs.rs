//! Bad numbers on the command line: every one reaches its option's check (negative numbers
//! too, which clap would otherwise take for flags), fails with a message naming the option
//! and the allowed range, exits non-zero, and writes nothing.

use std::process::Command;

fn dlo(runs: &std::path::Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .arg("--runs")
        .arg(runs)
        .args(args)
        .output()
        .expect("run dlo")
}

#[test]
fn out_of_range_numbers_name_their_option_and_range() {
    let runs = tempfile::tempdir().unwrap();
    let cases: &[(&[&str], &str, &str)] = &[
        (
            &[
                "eval",
                "--no-motion",
                "--dataset",
                "x",
                "--scale-to-length",
                "0",
            ],
            "--scale-to-length",
            "positive",
        ),
        (
            &[
                "eval",
                "--no-motion",
                "--dataset",
                "x",
                "--scale-to-length",
                "-0.4",
            ],
            "--scale-to-length",
            "positive",
        ),
        (
            &[
                "eval",
                "--no-motion",
                "--dataset",
                "x",
                "--scale-to-length",
                "inf",
            ],
            "--scale-to-length",
            "not a finite number",
        ),
        (
            &[
                "plan",
                "--checkpoint",
                "c",
                "--dataset",
                "x",
                "--indices",
                "0",
                "--scale-to-length",
                "nan",
            ],
            "--scale-to-length",
            "not a finite number",
        ),
        (
            &["dataset", "generate", "--scale", "-1"],
            "--scale",
            "positive",
        ),
        (
            &["dataset", "generate", "--length", "-0.5"],
            "--length",
            "positive",
        ),
        (
            &["dataset", "generate", "--hardening", "1.5"],
            "--hardening",
            "[0, 1]",
        ),
        (
            &["dataset", "generate", "--yield-curvature", "-2"],
            "--yield-curvature",
            "at least 0",
        ),
        (
            &[
                "sim",
                "solve",
                "--right-tcp",
                "0 0 0 0 0 0 1",
                "--left-tcp",
                "0 0.3 0 0 0 0 1",
                "--bending-stiffness",
                "-3e-3",
            ],
            "--bending-stiffness",
            "positive",
        ),
        (
            &[
                "train",
                "--dataset",
                "x",
                "--model",
                "mlp",
                "--learning-rate",
                "nan",
            ],
            "--learning-rate",
            "not a finite number",
        ),
        (
            &[
                "train",
                "--dataset",
                "x",
                "--model",
                "mlp",
                "--learning-rate",
                "-5e-4",
            ],
            "--learning-rate",
            "positive",
        ),
        (
            &[
                "train",
                "--dataset",
                "x",
                "--model",
                "mlp",
                "--train-fraction",
                "0",
            ],
            "--train-fraction",
            "(0, 1]",
        ),
        (
            &[
                "train",
                "--dataset",
                "x",
                "--model",
                "mlp",
                "--batch-size",
                "-128",
            ],
            "--batch-size",
            "at least 1",
        ),
        (
            &[
                "train",
                "--dataset",
                "x",
                "--model",
                "mlp",
                "--time-limit",
                "-5",
            ],
            "--time-limit",
            "at least 0",
        ),
        (
            &[
                "shape",
                "--checkpoint",
                "c",
                "--dataset",
                "x",
                "--indices",
                "0",
                "--threshold",
                "-0.01",
            ],
            "--threshold",
            "positive",
        ),
        (
            &[
                "shape",
                "--checkpoint",
                "c",
                "--dataset",
                "x",
                "--indices",
                "5..2",
            ],
            "--indices",
            "empty range",
        ),
        (
            &["bench", "train", "--threads", "0"],
            "--threads",
            "at least 1",
        ),
    ];
    for (args, option, range) in cases {
        let out = dlo(runs.path(), args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        let first = err.lines().next().unwrap_or_default();
        assert!(
            first.contains(&format!("for '{option} ")) && first.contains(range),
            "{args:?}: {first}"
        );
    }
    assert_eq!(
        std::fs::read_dir(runs.path()).unwrap().count(),
        0,
        "nothing was written"
    );
}

#[test]
fn index_ranges_parse_for_planning_and_recording() {
    // The README's shaping example: a range that includes its end; the error is about the
    // missing checkpoint, so the indices were accepted.
    let runs = tempfile::tempdir().unwrap();
    let out = dlo(
        runs.path(),
        &[
            "shape",
            "--checkpoint",
            "none-such",
            "--dataset",
            "none-such",
            "--indices",
            "0..99",
            "--no-rrd",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("--indices"), "{err}");
}
