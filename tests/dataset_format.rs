//! The paper's dataset format: exact round trips, numpy compatibility, and a precise error
//! for every way a split file can be wrong.

use std::path::{Path, PathBuf};
use std::process::Command;

use dlo::dataset::tsv::{read_split, write_split};
use dlo::dataset::{COLUMNS, Dataset, DatasetError, Meta, Origin, Sample, Split, check};
use dlo::geometry::EulerXyz;
use nalgebra::Vector3;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

/// A deterministic valid sample with awkward numbers (tiny, huge, negative, many digits).
fn sample(k: usize) -> Sample {
    let f = |i: usize| ((i * 7919 + k * 104729) % 1000) as f64 / 997.0 - 0.5;
    let state = |off: usize, scale: f64| {
        std::array::from_fn(|i| {
            Vector3::new(
                f(off + 3 * i) * scale,
                f(off + 3 * i + 1) * 1e-7,
                f(off + 3 * i + 2) * 123.456,
            )
        })
    };
    Sample {
        r_left_0: EulerXyz::new(f(1), f(2), f(3) * 6.0).to_matrix(),
        r_right_0: EulerXyz::new(f(4), f(5), std::f64::consts::PI - 1e-4).to_matrix(),
        t_left_0: Vector3::new(0.3 + f(6), f(7), f(8) * 1e-300),
        state_0: state(10, 1.0),
        r_left_1: EulerXyz::new(-f(11), std::f64::consts::FRAC_PI_2 - 1e-4, f(12)).to_matrix(),
        r_right_1: EulerXyz::new(f(13), f(14), f(15)).to_matrix(),
        t_left_1: Vector3::new(0.3 - f(16), -0.0, f(18) * 1e20),
        state_1: state(500, 0.33),
    }
}

fn write_valid_dataset(dir: &Path) {
    let ds = Dataset {
        dir: dir.to_path_buf(),
        meta: Some(Meta {
            cable: "two-wire".into(),
            length_m: 0.5,
            diameter_m: 0.0069,
            origin: Origin::Simulated,
            generator: Some(serde_json::json!({"preset": "test"})),
            seed: Some(7),
            notes: None,
            source: None,
        }),
        train: (0..5).map(sample).collect(),
        val: (5..7).map(sample).collect(),
        test: (7..10).map(sample).collect(),
    };
    ds.write().expect("write dataset");
}

#[test]
fn write_then_read_is_bit_exact() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("train.tsv");
    let samples: Vec<Sample> = (0..20).map(sample).collect();
    write_split(&path, &samples).expect("write");
    let back = read_split(&path).expect("read");
    assert_eq!(back.len(), samples.len());
    for (a, b) in samples.iter().zip(&back) {
        let (ra, rb) = (a.to_row(), b.to_row());
        for (x, y) in ra.iter().zip(&rb) {
            assert_eq!(x.to_bits(), y.to_bits(), "{x} read back as {y}");
        }
    }
    // Writing what was read gives the same bytes.
    let path2 = dir.path().join("again.tsv");
    write_split(&path2, &back).expect("write again");
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(&path2).unwrap()
    );
}

/// The rows of `tests/fixtures/make_numpy_fixture.py`, computed with the same IEEE operations.
fn numpy_fixture_rows() -> Vec<Vec<f64>> {
    let rots: [[f64; 9]; 4] = [
        [1., 0., 0., 0., 1., 0., 0., 0., 1.],
        [0., -1., 0., 1., 0., 0., 0., 0., 1.],
        [1., 0., 0., 0., -1., 0., 0., 0., -1.],
        [0., 0., 1., 1., 0., 0., 0., 1., 0.],
    ];
    (0..3usize)
        .map(|k| {
            let mut r = Vec::new();
            for half in 0..2usize {
                r.extend_from_slice(&rots[(k + 2 * half) % 4]);
                r.extend_from_slice(&rots[(k + 2 * half + 1) % 4]);
                r.extend_from_slice(&[0.3 + 0.01 * k as f64, -0.02 * half as f64, 0.1 / 3.0]);
                for i in 0..64usize {
                    let t = i as f64 * (0.5 / 63.0);
                    let i_f = i as f64;
                    r.extend_from_slice(&[
                        t,
                        0.001 * i_f * (k + 1) as f64 - 0.07 * half as f64,
                        -0.0001 * i_f * i_f,
                    ]);
                }
            }
            r
        })
        .collect()
}

#[test]
fn numpy_written_file_reads_exactly_and_we_write_the_same_bytes() {
    let want = numpy_fixture_rows();
    for name in ["numpy_savetxt.tsv", "numpy_savetxt_spaces.txt"] {
        let got = read_split(&fixtures().join(name)).expect("numpy file reads");
        assert_eq!(got.len(), 3);
        for (s, w) in got.iter().zip(&want) {
            let row = s.to_row();
            assert_eq!(row.len(), COLUMNS);
            for (c, (x, y)) in row.iter().zip(w).enumerate() {
                assert_eq!(x.to_bits(), y.to_bits(), "{name} column {c}: {x} vs {y}");
            }
        }
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let ours = dir.path().join("ours.tsv");
    dlo::dataset::tsv::write_rows(&ours, want).expect("write");
    assert_eq!(
        std::fs::read(&ours).unwrap(),
        std::fs::read(fixtures().join("numpy_savetxt.tsv")).unwrap(),
        "byte-identical to numpy.savetxt(delimiter='\\t')"
    );
}

/// Replaces field `col` (0-based) of line `line` (1-based) of `path` with `text`.
fn tamper(path: &Path, line: usize, col: usize, text: &str) {
    let content = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = content.lines().map(String::from).collect();
    let mut fields: Vec<String> = lines[line - 1].split('\t').map(String::from).collect();
    fields[col] = text.to_string();
    lines[line - 1] = fields.join("\t");
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

fn error_of(path: &Path) -> (DatasetError, String) {
    let e = read_split(path).expect_err("must fail");
    let msg = e.to_string();
    (e, msg)
}

#[test]
fn wrong_column_count_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    write_valid_dataset(dir.path());
    let p = dir.path().join("train.tsv");
    let content = std::fs::read_to_string(&p).unwrap();
    let mut lines: Vec<&str> = content.lines().collect();
    let short: String = lines[2].rsplit_once('\t').unwrap().0.to_string();
    lines[2] = &short;
    std::fs::write(&p, lines.join("\n")).unwrap();
    let (e, msg) = error_of(&p);
    assert!(
        matches!(
            e,
            DatasetError::ColumnCount {
                line: 3,
                found: 425,
                expected: 426,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("train.tsv:3:") && msg.contains("expected 426 columns, found 425"),
        "{msg}"
    );
}

#[test]
fn comma_or_space_separated_rows_are_named_as_such() {
    let dir = tempfile::tempdir().unwrap();
    write_valid_dataset(dir.path());
    let p = dir.path().join("train.tsv");
    let content = std::fs::read_to_string(&p).unwrap();
    let mut lines: Vec<String> = content.lines().map(String::from).collect();
    lines[1] = lines[1].replace('\t', ",");
    std::fs::write(&p, lines.join("\n")).unwrap();
    let (e, msg) = error_of(&p);
    assert!(
        matches!(
            e,
            DatasetError::ColumnCount {
                line: 2,
                found: 1,
                expected: 426,
                ..
            }
        ),
        "{msg}"
    );
    assert!(msg.contains("train.tsv:2: expected 426 columns, found 1 (the row holds commas: the format separates its numbers by tabs"), "{msg}");
    // Spaces with a field missing: the count is wrong and the message says what separates them.
    let mut lines: Vec<String> = content.lines().map(String::from).collect();
    let short = lines[3].rsplit_once('\t').unwrap().0.replace('\t', " ");
    lines[3] = short;
    std::fs::write(&p, lines.join("\n")).unwrap();
    let (_, msg) = error_of(&p);
    assert!(msg.contains("train.tsv:4: expected 426 columns, found 425 (the row is separated by spaces, not tabs)"), "{msg}");
}

#[test]
fn non_number_names_line_column_and_field() {
    let dir = tempfile::tempdir().unwrap();
    write_valid_dataset(dir.path());
    let p = dir.path().join("val.tsv");
    // 0-based column 30 = state_0 point 3, x (21 + 9).
    tamper(&p, 2, 30, "0.12.3");
    let (e, msg) = error_of(&p);
    assert!(
        matches!(
            e,
            DatasetError::NotANumber {
                line: 2,
                column: 31,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("val.tsv:2: column 31 (state_0[3].x): \"0.12.3\" is not a number"),
        "{msg}"
    );
}

#[test]
fn nan_and_infinity_are_rejected() {
    for (text, col, field) in [
        ("nan", 19, "t_left_0.y"),
        ("-inf", 425, "state_1[63].z"),
        ("Infinity", 231, "t_left_1.x"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        write_valid_dataset(dir.path());
        let p = dir.path().join("test.tsv");
        tamper(&p, 3, col, text);
        let (e, msg) = error_of(&p);
        assert!(
            matches!(e, DatasetError::NonFinite { line: 3, .. }),
            "{msg}"
        );
        assert!(
            msg.contains(&format!("test.tsv:3: column {} ({field})", col + 1))
                && msg.contains("not finite"),
            "{msg}"
        );
    }
}

#[test]
fn non_orthonormal_and_reflected_rotations_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    write_valid_dataset(dir.path());
    let p = dir.path().join("train.tsv");
    // Stretch r_right_1 (columns 222..231): entry [0][0] off by 1e-2.
    let content = std::fs::read_to_string(&p).unwrap();
    let v: f64 = content
        .lines()
        .next()
        .unwrap()
        .split('\t')
        .nth(222)
        .unwrap()
        .parse()
        .unwrap();
    tamper(&p, 1, 222, &format!("{:e}", v + 1e-2));
    let (e, msg) = error_of(&p);
    assert!(
        matches!(
            e,
            DatasetError::NotARotation {
                line: 1,
                first: 223,
                last: 231,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("train.tsv:1: columns 223-231 (r_right_1): not a rotation matrix"),
        "{msg}"
    );

    // A reflection (det -1) is orthonormal but not a rotation: flip the sign of row 2 of r_left_0.
    write_valid_dataset(dir.path());
    let content = std::fs::read_to_string(&p).unwrap();
    let line: Vec<String> = content
        .lines()
        .nth(1)
        .unwrap()
        .split('\t')
        .map(String::from)
        .collect();
    for c in 6..9 {
        let x: f64 = line[c].parse().unwrap();
        tamper(&p, 2, c, &format!("{:e}", -x));
    }
    let (e, msg) = error_of(&p);
    assert!(
        matches!(
            e,
            DatasetError::NotARotation {
                line: 2,
                first: 1,
                last: 9,
                ..
            }
        ),
        "{msg}"
    );
    assert!(
        msg.contains("(r_left_0)") && msg.contains("det = -1.0"),
        "{msg}"
    );

    // Within tolerance (5e-4 off) is accepted.
    write_valid_dataset(dir.path());
    let v: f64 = content
        .lines()
        .next()
        .unwrap()
        .split('\t')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    tamper(&p, 1, 0, &format!("{:e}", v + 1e-4));
    read_split(&p).expect("small defects are tolerated");
}

#[test]
fn empty_and_missing_splits() {
    let dir = tempfile::tempdir().unwrap();
    write_valid_dataset(dir.path());
    std::fs::write(dir.path().join("val.tsv"), "\n\n").unwrap();
    let e = check(dir.path()).expect_err("empty split");
    assert!(matches!(e, DatasetError::EmptySplit { .. }));
    assert!(e.to_string().contains("val.tsv: empty split"), "{e}");

    std::fs::remove_file(dir.path().join("test.tsv")).unwrap();
    let e = check(dir.path()).expect_err("missing split");
    assert!(matches!(e, DatasetError::MissingSplit { .. }));
    assert!(e.to_string().contains("missing split test.tsv"), "{e}");
}

#[test]
fn dataset_folder_round_trip_with_meta() {
    let dir = tempfile::tempdir().unwrap();
    write_valid_dataset(dir.path());
    let ds = Dataset::load(dir.path()).expect("load");
    assert_eq!((ds.train.len(), ds.val.len(), ds.test.len()), (5, 2, 3));
    let meta = ds.meta.as_ref().expect("meta");
    assert_eq!(meta.cable, "two-wire");
    assert_eq!(meta.seed, Some(7));
    assert_eq!(ds.split(Split::Val)[1], sample(6));
    assert_eq!(ds.cable_length(), 0.5);

    std::fs::write(
        dir.path().join("meta.json"),
        "{\"cable\": \"x\", \"length_m\": \"long\"}",
    )
    .unwrap();
    let e = Dataset::load(dir.path()).expect_err("bad meta");
    assert!(e.to_string().contains("meta.json: line 1 column"), "{e}");
}

#[test]
fn registry_finds_runs_datasets_and_extra_folders() {
    let runs = tempfile::tempdir().unwrap();
    write_valid_dataset(&runs.path().join("datasets/b-set"));
    write_valid_dataset(&runs.path().join("datasets/a-set"));
    std::fs::create_dir_all(runs.path().join("datasets/not-a-dataset")).unwrap();
    let extra = tempfile::tempdir().unwrap();
    write_valid_dataset(extra.path());
    let found = dlo::dataset::registry::discover(runs.path(), &[extra.path().to_path_buf()]);
    let names: Vec<&str> = found.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(&names[..2], &["a-set", "b-set"]);
    assert_eq!(found.len(), 3);
    assert_eq!(found[0].lines, [Some(5), Some(2), Some(3)]);
    assert!(found.iter().all(|e| e.is_complete() && e.meta.is_some()));
}

fn dlo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .args(args)
        .output()
        .expect("run dlo")
}

#[test]
fn cli_check_info_and_metric() {
    let dir = tempfile::tempdir().unwrap();
    write_valid_dataset(dir.path());
    let d = dir.path().to_str().unwrap();

    let out = dlo(&["dataset", "check", d]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("train       5 samples") && text.contains("test        3 samples"),
        "{text}"
    );

    let out = dlo(&["dataset", "info", d]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("train") && text.contains("paper"), "{text}");

    let out = dlo(&["dataset", "info", d, "--json"]);
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(info["all"]["samples"], 10);

    tamper(&dir.path().join("val.tsv"), 2, 5, "x");
    let out = dlo(&["dataset", "check", d]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "one-line error: {err}");
    assert!(
        err.contains("val.tsv:2: column 6 (r_left_0[1][2])"),
        "{err}"
    );

    let a = dir.path().join("a.txt");
    let b = dir.path().join("b.txt");
    std::fs::write(&a, "0 0 0\n1 0 0\n").unwrap();
    std::fs::write(&b, "# three points\n0 0 0\n0.5 0 0\n2 0 0\n").unwrap();
    let out = dlo(&["metric", "l3", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(out.status.success());
    let v: f64 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    assert!((v - 0.5 * (0.5 + 1.25 / 3.0)).abs() < 1e-9, "{v}");

    std::fs::write(&b, "0 0 0\n0.5 zero 0\n").unwrap();
    let out = dlo(&["metric", "l3", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("b.txt:2: column 2 (y)"));
}
