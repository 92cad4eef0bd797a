//! ONNX export (`dlo export`): every architecture on its paper representation and the MLP on
//! all 12 representations, from perturbed weights, pass the ONNX checker and run in ONNX
//! Runtime (Python's `onnx` and `onnxruntime`, installed by scripts/test into its virtual
//! environment) and in tract, at
//! batch 1 and 64 on the 256 rows of a generated set's training split, must match the
//! workbench's predictions to 1e-5 m. The Python example's
//! median is `dlo eval`'s. Bad inputs are refused and leave nothing behind.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use dlo::features::{Cable, Move, Representation, Rotation};
use dlo::model::ModelKind;
use dlo::onnx::InputType::{self, F32, F64};
use dlo::train::checkpoint::{self, Manifest};

const TOL_M: f64 = 1e-5;
/// Rows of the tiny set's training split each model runs on (all 256 of them).
const ROWS: usize = 256;

fn dlo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_dlo"))
        .args(args)
        .output()
        .expect("run dlo")
}

fn ok(o: &std::process::Output) -> String {
    assert!(
        o.status.success(),
        "dlo failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn err(o: &std::process::Output) -> String {
    assert!(
        !o.status.success(),
        "dlo succeeded: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A checkpoint of `kind` on `rep`: trained one epoch on the tiny set (for its folder, manifest
/// and whitening), then given the weights the fast-path tests use (`common::perturbed_model`:
/// kernels moved by 30 % of their spread, biases, layer-norm parameters and LSTM biases by
/// about 0.1), its manifest updated to them.
fn perturbed_checkpoint(dir: &Path, kind: ModelKind, rep: Representation, seed: u64) -> PathBuf {
    let ds = common::tiny_dataset();
    let ck = dir.join(format!(
        "{kind}-{}-{}-{}",
        rep.rotation, rep.move_, rep.cable
    ));
    let (r, m, c) = (
        rep.rotation.to_string(),
        rep.move_.to_string(),
        rep.cable.to_string(),
    );
    ok(&dlo(&[
        "train",
        "--dataset",
        ds.dir.to_str().unwrap(),
        "--model",
        kind.name(),
        "--rotation",
        &r,
        "--move",
        &m,
        "--cable",
        &c,
        "--epochs",
        "1",
        "--batch-size",
        "128",
        "--out",
        ck.to_str().unwrap(),
        "--quiet",
        "--no-rrd",
    ]));
    let man_path = ck.join("manifest.json");
    let mut man: Manifest =
        serde_json::from_str(&std::fs::read_to_string(&man_path).unwrap()).unwrap();
    // The perturbed weights of common::perturbed_model (a model with the checkpoint's
    // whitening), written in place of the trained ones.
    let model = common::perturbed_model(kind, &man.features, seed);
    let w = ck.join(&man.weights.file);
    let out: std::collections::HashMap<_, _> = model.params.tensors().into_iter().collect();
    man.weights = checkpoint::write_tensors(&w, &out).unwrap();
    std::fs::write(&man_path, serde_json::to_string_pretty(&man).unwrap()).unwrap();
    ck
}

/// The workbench's predictions (`dlo eval`'s predictions.tsv) of the tiny set's training
/// split, as `[n, 192]`.
fn dlo_predictions(ck: &Path, scale_to: Option<&str>) -> Vec<f64> {
    let ds = common::tiny_dataset();
    let out = ck.join(format!("eval-{}", scale_to.unwrap_or("plain")));
    let mut args = vec![
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--dataset",
        ds.dir.to_str().unwrap(),
        "--split",
        "train",
        "--out",
        out.to_str().unwrap(),
        "--no-rrd",
    ];
    if let Some(l) = scale_to {
        args.extend(["--scale-to-length", l]);
    }
    ok(&dlo(&args));
    let rows = dlo::dataset::tsv::read_split(&out.join("predictions.tsv")).unwrap();
    rows.iter()
        .flat_map(|s| {
            s.state_1
                .iter()
                .flat_map(|p| [p.x, p.y, p.z])
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The workbench's predictions of the rows rounded to float.
fn rounded_predictions(ck: &Path) -> Vec<f64> {
    let (model, _) = checkpoint::load(ck).unwrap();
    let rows = dlo::onnx::rounded_to_f32(&common::tiny_dataset().train[..ROWS]);
    model
        .predict_states(&rows, 64)
        .unwrap()
        .iter()
        .flat_map(|s| s.iter().flat_map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>())
        .collect()
}

/// `dlo export` of `ck` to `onnx` with `extra` options.
fn run_export(ck: &Path, onnx: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "export",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--onnx",
        onnx.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    dlo(&args)
}

/// An export that must succeed: its stdout.
fn export(ck: &Path, onnx: &Path, extra: &[&str]) -> String {
    ok(&run_export(ck, onnx, extra))
}

/// An export that must fail: its stderr.
fn refused(ck: &Path, onnx: &Path, extra: &[&str]) -> String {
    err(&run_export(ck, onnx, extra))
}

/// Checks each model with the ONNX checker (`onnx.checker`, with shape inference) and runs it in
/// ONNX Runtime on the same rows at batch 1 and at batch 64 (one Python process); returns, per
/// model, the two outputs `[n, 192]`.
fn onnxruntime(models: &[PathBuf], rows: &[f64], dir: &Path) -> Vec<(Vec<f64>, Vec<f64>)> {
    let input = dir.join("rows.f64");
    std::fs::write(
        &input,
        rows.iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>(),
    )
    .unwrap();
    let script = r#"
import sys, numpy as np, onnx, onnxruntime as ort
rows64 = np.fromfile(sys.argv[1], dtype=np.float64).reshape(-1, 234)
for path in sys.argv[2:]:
    # The ONNX checker first, with shape inference (full_check): the file follows the spec.
    onnx.checker.check_model(onnx.load(path), full_check=True)
    s = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    dtype = np.float64 if s.get_inputs()[0].type == "tensor(double)" else np.float32
    rows = rows64.astype(dtype)
    one = np.concatenate([s.run(["s_1"], {"row": rows[i:i + 1]})[0] for i in range(len(rows))])
    many = np.concatenate([s.run(["s_1"], {"row": rows[i:i + 64]})[0] for i in range(0, len(rows), 64)])
    one.astype(np.float64).tofile(path + ".b1")
    many.astype(np.float64).tofile(path + ".b64")
"#;
    let mut cmd = Command::new("python3");
    cmd.arg("-c").arg(script).arg(&input).args(models);
    let o = cmd.output().expect(
        "python3 with onnxruntime is needed for this test: pip install onnxruntime onnx numpy (scripts/test installs them)",
    );
    assert!(
        o.status.success(),
        "the ONNX checker or ONNX Runtime failed (scripts/test installs them: pip install onnxruntime onnx numpy): {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let read = |p: PathBuf| -> Vec<f64> {
        std::fs::read(&p)
            .unwrap()
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
            .collect()
    };
    models
        .iter()
        .map(|m| {
            let b = m.to_str().unwrap();
            (
                read(PathBuf::from(format!("{b}.b1"))),
                read(PathBuf::from(format!("{b}.b64"))),
            )
        })
        .collect()
}

fn largest(a: &[f64], b: &[f64]) -> (f64, usize) {
    assert_eq!(a.len(), b.len(), "{} outputs against {}", a.len(), b.len());
    a.iter()
        .zip(b)
        .enumerate()
        .map(|(i, (x, y))| ((x - y).abs(), i))
        .fold((0.0, 0), |w, d| if !(d.0 <= w.0) { d } else { w })
}

fn test_rows() -> Vec<f64> {
    let ds = common::tiny_dataset();
    dlo::onnx::input_rows(&ds.train[..ROWS])
}

/// Each case: a label, the ONNX file, the workbench's predictions `[n, 192]` of the test rows
/// (rounded to float for a float model) and the model's input type.
type Case = (String, PathBuf, Vec<f64>, InputType);

fn check_all(cases: &[Case], dir: &Path) {
    let rows = test_rows();
    let models: Vec<PathBuf> = cases.iter().map(|c| c.1.clone()).collect();
    let ort = onnxruntime(&models, &rows, dir);
    for ((label, onnx, want, input), (b1, b64)) in cases.iter().zip(&ort) {
        let bytes = std::fs::read(onnx).unwrap();
        let tract = dlo::onnx::run_tract(&bytes, &rows, *input).unwrap();
        eprintln!(
            "{label}: largest difference from dlo [m]: ONNX Runtime {:.1e} (batch 1), {:.1e} (batch 64); tract {:.1e}",
            largest(b1, want).0,
            largest(b64, want).0,
            largest(&tract, want).0
        );
        for (batch, got) in [("1", b1), ("64", b64)] {
            let (d, i) = largest(got, want);
            assert!(
                d <= TOL_M,
                "{label}: ONNX Runtime at batch {batch} differs from dlo by {d:e} m (output {i})"
            );
        }
        let (d, i) = largest(&tract, want);
        assert!(
            d <= TOL_M,
            "{label}: tract differs from dlo by {d:e} m (output {i})"
        );
        let one = dlo::onnx::run_tract(&bytes, &rows[..234], *input).unwrap();
        let (d, _) = largest(&one, &want[..192]);
        assert!(
            d <= TOL_M,
            "{label}: tract at batch 1 differs from dlo by {d:e} m"
        );
    }
}

#[test]
fn every_architecture_on_its_paper_representation() {
    let dir = tempfile::tempdir().unwrap();
    let mut cases = Vec::new();
    for (i, &kind) in ModelKind::learned().iter().enumerate() {
        let rep = kind.paper_representation();
        let ck = perturbed_checkpoint(dir.path(), kind, rep, 11 + i as u64);
        let onnx = dir.path().join(format!("{kind}.onnx"));
        let said = export(&ck, &onnx, &[]);
        assert!(said.contains("checked in tract"), "{said}");
        cases.push((
            format!("{kind} {rep}"),
            onnx,
            dlo_predictions(&ck, None),
            F64,
        ));
        // The same with length scaling baked in (to a 40 cm cable).
        let scaled = dir.path().join(format!("{kind}-scaled.onnx"));
        let said = export(&ck, &scaled, &["--scale-to-length", "0.4"]);
        assert!(said.contains("length-scaled by"), "{said}");
        cases.push((
            format!("{kind} {rep} scaled to 0.4 m"),
            scaled,
            dlo_predictions(&ck, Some("0.4")),
            F64,
        ));
        // With a float input, against the workbench on the rows rounded to float.
        let float = dir.path().join(format!("{kind}-f32.onnx"));
        export(&ck, &float, &["--input", "f32"]);
        cases.push((
            format!("{kind} {rep}, float input"),
            float,
            rounded_predictions(&ck),
            F32,
        ));
    }
    // The Transformer below opset 17, where layer norm is written out, and at the newest opset.
    let ck = dir.path().join(format!(
        "transformer-{}",
        ModelKind::Transformer
            .paper_representation()
            .to_string()
            .replace('/', "-")
    ));
    let old = dir.path().join("transformer-opset13.onnx");
    export(&ck, &old, &["--opset", "13"]);
    cases.push((
        "transformer, opset 13".into(),
        old,
        dlo_predictions(&ck, None),
        F64,
    ));
    let new = dir.path().join("transformer-opset21.onnx");
    export(&ck, &new, &["--opset", "21"]);
    cases.push((
        "transformer, opset 21".into(),
        new,
        dlo_predictions(&ck, None),
        F64,
    ));
    check_all(&cases, dir.path());
}

#[test]
fn the_mlp_on_all_twelve_representations() {
    let dir = tempfile::tempdir().unwrap();
    let mut cases = Vec::new();
    for (i, rep) in Representation::all().into_iter().enumerate() {
        let ck = perturbed_checkpoint(dir.path(), ModelKind::Mlp, rep, 100 + i as u64);
        let onnx = dir.path().join(format!("mlp-{i}.onnx"));
        export(&ck, &onnx, &[]);
        cases.push((format!("mlp {rep}"), onnx, dlo_predictions(&ck, None), F64));
    }
    check_all(&cases, dir.path());
}

/// The metadata carries the manifest's facts; the input and output are named and dynamic in
/// the batch.
#[test]
fn metadata_names_and_shapes() {
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let rep = Representation {
        rotation: Rotation::Quat,
        move_: Move::Difference,
        cable: Cable::Edges,
    };
    let ck = perturbed_checkpoint(dir.path(), ModelKind::Jacmlp, rep, 5);
    let onnx = dir.path().join("j.onnx");
    export(&ck, &onnx, &["--scale-to-length", "0.45"]);
    let m = tract_onnx::pb::ModelProto::decode(std::fs::read(&onnx).unwrap().as_slice()).unwrap();
    let meta: std::collections::BTreeMap<String, String> = m
        .metadata_props
        .iter()
        .map(|e| (e.key.clone(), e.value.clone()))
        .collect();
    let man: Manifest =
        serde_json::from_str(&std::fs::read_to_string(ck.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(meta["dlo.model"], "JacMLP");
    assert_eq!(meta["dlo.representation"], "quat/difference/edges");
    assert_eq!(meta["dlo.dataset"], man.dataset.name);
    assert_eq!(meta["dlo.scaled_to_length_m"], "0.45");
    assert_eq!(
        meta["dlo.val_median_relative_error"]
            .parse::<f64>()
            .unwrap(),
        man.val.unwrap().median_rel
    );
    assert_eq!(meta["dlo.exporter_commit"], dlo::provenance::commit());
    assert_eq!(meta["dlo.crate_version"], env!("CARGO_PKG_VERSION"));
    let g = m.graph.unwrap();
    assert_eq!(g.input.len(), 1);
    assert_eq!(g.input[0].name, "row");
    assert_eq!(g.output[0].name, "s_1");
    assert_eq!(m.opset_import[0].version, 17);
    let dims = |v: &tract_onnx::pb::ValueInfoProto| -> Vec<String> {
        match &v.r#type.as_ref().unwrap().value {
            Some(tract_onnx::pb::type_proto::Value::TensorType(t)) => t
                .shape
                .as_ref()
                .unwrap()
                .dim
                .iter()
                .map(|d| format!("{:?}", d.value.as_ref().unwrap()))
                .collect(),
            _ => panic!("not a tensor"),
        }
    };
    assert_eq!(dims(&g.input[0]), ["DimParam(\"batch\")", "DimValue(234)"]);
    assert_eq!(
        dims(&g.output[0]),
        ["DimParam(\"batch\")", "DimValue(64)", "DimValue(3)"]
    );
}

/// The Python example prints what `dlo eval` prints for the same checkpoint and split.
#[test]
fn the_python_example_prints_dlo_evals_median() {
    let ds = common::tiny_dataset();
    let dir = tempfile::tempdir().unwrap();
    let ck = perturbed_checkpoint(
        dir.path(),
        ModelKind::Mlp,
        ModelKind::Mlp.paper_representation(),
        3,
    );
    let onnx = dir.path().join("mlp.onnx");
    export(&ck, &onnx, &[]);
    let eval = ok(&dlo(&[
        "eval",
        "--checkpoint",
        ck.to_str().unwrap(),
        "--dataset",
        ds.dir.to_str().unwrap(),
        "--no-rrd",
    ]));
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/predict_onnx.py");
    let o = Command::new("python3")
        .arg(&example)
        .args([
            "--onnx",
            onnx.to_str().unwrap(),
            "--dataset",
            ds.dir.to_str().unwrap(),
        ])
        .output()
        .expect("python3 (scripts/test installs onnxruntime and numpy into its environment)");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let py = String::from_utf8_lossy(&o.stdout);
    let line = |text: &str, what: &str| -> String {
        text.lines()
            .find(|l| l.trim_start().starts_with(what))
            .unwrap_or_else(|| panic!("no {what:?} line in:\n{text}"))
            .trim()
            .to_string()
    };
    // The whole line: median, mean and the quantiles to the printed digits.
    assert_eq!(
        line(&py, "relative error [%]"),
        line(&eval, "relative error [%]"),
        "python:\n{py}\ndlo eval:\n{eval}"
    );
    assert_eq!(line(&py, "L3 [cm]"), line(&eval, "L3 [cm]"));
}

#[test]
fn bad_inputs_are_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let onnx = dir.path().join("out.onnx");
    let not_ck = dir.path().join("not-a-checkpoint");
    std::fs::create_dir_all(&not_ck).unwrap();
    let e = refused(&not_ck, &onnx, &[]);
    assert!(
        e.contains("not a checkpoint folder") && e.contains("manifest.json"),
        "{e}"
    );
    assert!(!onnx.exists());

    let ck = perturbed_checkpoint(
        dir.path(),
        ModelKind::Mlp,
        ModelKind::Mlp.paper_representation(),
        1,
    );
    // --scale-to-length 0, and an opset outside 13..=21.
    let e = refused(&ck, &onnx, &["--scale-to-length", "0"]);
    assert!(
        e.contains("--scale-to-length") && e.contains("positive"),
        "{e}"
    );
    let e = refused(&ck, &onnx, &["--opset", "9"]);
    assert!(e.contains("--opset"), "{e}");
    assert!(!onnx.exists(), "a refused export wrote its file");

    // An existing file is kept without --force, replaced with it.
    std::fs::write(&onnx, b"precious").unwrap();
    let e = refused(&ck, &onnx, &[]);
    assert!(e.contains("exists") && e.contains("--force"), "{e}");
    assert_eq!(std::fs::read(&onnx).unwrap(), b"precious");
    export(&ck, &onnx, &["--force"]);
    assert_ne!(std::fs::read(&onnx).unwrap(), b"precious");

    // A checkpoint without its weights.
    let weights = ck.join("model.safetensors");
    std::fs::remove_file(&weights).unwrap();
    let other = dir.path().join("other.onnx");
    let e = refused(&ck, &other, &[]);
    assert!(
        e.contains("model.safetensors") && e.contains("no weights"),
        "{e}"
    );
    assert!(!other.exists());
    // Nothing but the file itself was left in the folder (no temporary siblings).
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("onnx"))
        .collect();
    assert_eq!(left, ["out.onnx"], "{left:?}");
}

/// The comparison an export runs before writing sees a model that predicts otherwise than
/// the workbench: one weight of the graph changed by 0.5.
#[test]
fn the_check_sees_a_model_that_disagrees() {
    let ds = common::tiny_dataset();
    let dir = tempfile::tempdir().unwrap();
    let a = perturbed_checkpoint(
        dir.path(),
        ModelKind::Mlp,
        ModelKind::Mlp.paper_representation(),
        21,
    );
    let (model, manifest) = checkpoint::load(&a).unwrap();
    let mut proto = dlo::onnx::model_proto(&model, &manifest, &Default::default()).unwrap();
    // Change one weight of the written graph: the comparison must see it.
    let g = proto.graph.as_mut().unwrap();
    let w = g
        .initializer
        .iter_mut()
        .find(|t| t.name.starts_with("kernel"))
        .unwrap();
    let first = f32::from_le_bytes(w.raw_data[..4].try_into().unwrap());
    w.raw_data[..4].copy_from_slice(&(first + 0.5).to_le_bytes());
    let bytes = prost::Message::encode_to_vec(&proto);
    let got = dlo::onnx::run_tract(&bytes, &dlo::onnx::input_rows(&ds.test[..8]), F64).unwrap();
    let want = model.predict_states(&ds.test[..8], 8).unwrap();
    let (d, _) = dlo::onnx::largest_difference(&want, &got);
    assert!(d > TOL_M, "a changed weight went unnoticed ({d:e} m)");
}
