//! ONNX export: a checkpoint as one self-contained ONNX model that ONNX Runtime, TensorRT,
//! OpenVINO or tract run without the workbench.
//!
//! The model's input `row` `[batch, 234]` is the paper's row up to the move: `R_l_0` (9,
//! row-major), `R_r_0` (9), `t_l_0` (3), `s_0` (64 x 3), `R_l_1` (9), `R_r_1` (9), `t_l_1`
//! (3), all in the right gripper's frame, metres. Its output `s_1` `[batch, 64, 3]` is the
//! predicted next state. Everything between is in the graph: the checkpoint's representation
//! (rotation matrices to quaternions or rotation vectors, end pose or difference, points or
//! edges), the whitening with the training split's statistics, the network, and the move back
//! to points (`s_0` plus the displacement; the displacement targets are not whitened, so
//! nothing is un-whitened). With a length to scale to, the test-time length scaling is part of
//! the graph too: positions scaled by `training length / length`, the displacement divided by
//! it.
//!
//! The protobuf is written with the types prost generated from `onnx.proto` (`tract_onnx::pb`).
//! Before the file is placed, tract loads it back and runs it on rows of a dataset, and its
//! predictions are compared with the workbench's own ([`check`]).

pub mod features;
pub mod graph;
pub mod networks;

use std::path::{Path, PathBuf};

use prost::Message;
use tract_onnx::pb;

use crate::dataset::{Sample, State};
use crate::model::Model;
use crate::train::checkpoint::Manifest;
use graph::{Graph, MAX_OPSET, MIN_OPSET, tensor_type};

/// The input's name.
pub const INPUT: &str = "row";
/// The output's name.
pub const OUTPUT: &str = "s_1";
/// The opset written unless another is asked for.
pub const DEFAULT_OPSET: i64 = 17;
/// The largest difference [m] between tract's predictions and the workbench's that an
/// export accepts.
pub const TOLERANCE_M: f64 = 1e-5;

/// What goes wrong exporting.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("--opset {0}: the exporter writes opsets {MIN_OPSET} to {MAX_OPSET}")]
    Opset(i64),
    #[error("--scale-to-length: {0}")]
    Scale(String),
    #[error("{0}")]
    Model(String),
    #[error("{}: exists (give --force to replace it)", .0.display())]
    Exists(PathBuf),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the exported model does not run in tract: {0}")]
    Runtime(String),
    #[error(
        "the exported model's predictions differ from the workbench's by {diff:.3e} m (row {row}), more than {TOLERANCE_M:.0e} m; nothing was written"
    )]
    Mismatch { diff: f64, row: usize },
}

/// The type of the model's input and output.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum InputType {
    /// double: the representation conversions run in double, as in the workbench, so that
    /// predictions match it to float rounding.
    F64,
    /// float, for runtimes without double (TensorRT): the conversions run in float. A
    /// difference move's `R_0^T R_1 - I` then loses digits to cancellation.
    F32,
}

impl InputType {
    /// The element type as ONNX names it.
    pub fn onnx_name(self) -> &'static str {
        match self {
            InputType::F64 => "double",
            InputType::F32 => "float",
        }
    }
}

impl std::fmt::Display for InputType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            InputType::F64 => "f64",
            InputType::F32 => "f32",
        })
    }
}

/// How to export.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// Bake test-time length scaling to a cable of this length [m] into the graph.
    pub scale_to_length: Option<f64>,
    pub opset: i64,
    pub input: InputType,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            scale_to_length: None,
            opset: DEFAULT_OPSET,
            input: InputType::F64,
        }
    }
}

/// The manifest's facts, as the model's metadata (`metadata_props`), in a fixed order.
pub fn metadata(
    manifest: &Manifest,
    scale: Option<(f64, f64)>,
    input: InputType,
) -> Vec<(String, String)> {
    let mut m = vec![
        (
            "dlo.model".to_string(),
            manifest.model.kind().label().to_string(),
        ),
        (
            "dlo.model_spec".into(),
            serde_json::to_string(&manifest.model).unwrap_or_default(),
        ),
        (
            "dlo.representation".into(),
            manifest.representation.to_string(),
        ),
        ("dlo.dataset".into(), manifest.dataset.name.clone()),
        ("dlo.dataset_path".into(), manifest.dataset.path.clone()),
        (
            "dlo.cable".into(),
            manifest.dataset.cable.clone().unwrap_or_default(),
        ),
        (
            "dlo.cable_length_m".into(),
            format!("{}", manifest.dataset.length_m),
        ),
        ("dlo.epoch".into(), manifest.epoch.to_string()),
        ("dlo.seed".into(), manifest.seed.to_string()),
        ("dlo.precision".into(), manifest.precision.to_string()),
        (
            "dlo.augment".into(),
            serde_json::to_string(&manifest.augment).unwrap_or_default(),
        ),
        ("dlo.crate_version".into(), manifest.crate_version.clone()),
        (
            "dlo.trained_by_commit".into(),
            manifest
                .provenance
                .as_ref()
                .map(|p| p.git_commit.clone())
                .unwrap_or_else(|| "unknown".into()),
        ),
        ("dlo.exporter_version".into(), crate::provenance::version()),
        ("dlo.input_type".into(), input.onnx_name().into()),
        ("dlo.exporter_commit".into(), crate::provenance::commit()),
        (
            "dlo.input".into(),
            format!(
                "{INPUT} [batch, {}] {}: R_l_0 (9, row-major), R_r_0 (9), t_l_0 (3), s_0 (64 x 3), R_l_1 (9), R_r_1 (9), t_l_1 (3); right gripper's frame, metres",
                features::ROW,
                input.onnx_name()
            ),
        ),
        (
            "dlo.output".into(),
            format!(
                "{OUTPUT} [batch, 64, 3] {}: the predicted next state, metres",
                input.onnx_name()
            ),
        ),
    ];
    if let Some(v) = &manifest.val {
        m.push((
            "dlo.val_median_relative_error".into(),
            format!("{}", v.median_rel),
        ));
        m.push((
            "dlo.val_mean_relative_error".into(),
            format!("{}", v.mean_rel),
        ));
        m.push(("dlo.val_loss_m".into(), format!("{}", v.loss)));
    }
    if let Some((length, k)) = scale {
        m.push(("dlo.scaled_to_length_m".into(), format!("{length}")));
        m.push(("dlo.length_scale".into(), format!("{k}")));
    }
    m
}

/// The length scaling factor of `options` for a model trained on `manifest`'s cable.
fn scale_of(
    manifest: &Manifest,
    options: &ExportOptions,
) -> Result<Option<(f64, f64)>, ExportError> {
    options
        .scale_to_length
        .map(|l| {
            crate::features::length_scale(manifest.dataset.length_m, l)
                .map(|k| (l, k))
                .map_err(ExportError::Scale)
        })
        .transpose()
}

/// The ONNX model of a loaded checkpoint.
pub fn model_proto(
    model: &Model,
    manifest: &Manifest,
    options: &ExportOptions,
) -> Result<pb::ModelProto, ExportError> {
    if !(MIN_OPSET..=MAX_OPSET).contains(&options.opset) {
        return Err(ExportError::Opset(options.opset));
    }
    let scale = scale_of(manifest, options)?;
    let double = options.input == InputType::F64;
    let mut g = Graph::new(options.opset, double);
    let groups = features::groups(&mut g, INPUT, &model.features, scale.map(|(_, k)| k));
    let d = networks::displacement(&mut g, model, &groups)
        .map_err(|e| ExportError::Model(e.to_string()))?;
    // The displacement is float; the state it is added to has the input's type.
    let d = g.from_float(&d);
    let d = match scale {
        Some((_, k)) => {
            let k = g.fscalar("length_scale", k);
            g.div(&d, &k)
        }
        None => d,
    };
    let next = g.add(&groups.state, &d);
    let shape = g.ints("output_shape", &[-1, 64, 3]);
    g.nodes.push(pb::NodeProto {
        input: vec![next, shape],
        output: vec![OUTPUT.into()],
        name: "output".into(),
        op_type: "Reshape".into(),
        ..Default::default()
    });
    let doc = format!(
        "{} ({}) trained on {} ({} m cable) by the dlo workbench{}. Input {INPUT}: the paper's row up to the move; output {OUTPUT}: the predicted next state.",
        manifest.model.kind().label(),
        manifest.representation,
        manifest.dataset.name,
        manifest.dataset.length_m,
        scale
            .map(|(l, k)| format!(", length-scaled to {l} m (factor {k:.6})"))
            .unwrap_or_default()
    );
    let graph = pb::GraphProto {
        node: g.nodes,
        name: format!("dlo_{}", manifest.model.kind().name()),
        initializer: g.initializers,
        doc_string: doc.clone(),
        input: vec![pb::ValueInfoProto {
            name: INPUT.into(),
            r#type: Some(tensor_type(double, "batch", &[features::ROW as i64])),
            doc_string: "R_l_0 (9, row-major), R_r_0 (9), t_l_0 (3), s_0 (64 x 3), R_l_1 (9), R_r_1 (9), t_l_1 (3) [m]".into(),
        }],
        output: vec![pb::ValueInfoProto {
            name: OUTPUT.into(),
            r#type: Some(tensor_type(double, "batch", &[64, 3])),
            doc_string: "the predicted next state s_1 (64 x 3) [m]".into(),
        }],
        ..Default::default()
    };
    Ok(pb::ModelProto {
        // IR version 8: ONNX Runtime, tract and onnx.checker (full check) take it with every
        // opset from 13 to 21 (the tests export at 13, 17 and 21).
        ir_version: 8,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: options.opset,
        }],
        producer_name: "dlo".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        domain: "dlo.workbench".into(),
        model_version: manifest.epoch as i64,
        doc_string: doc,
        graph: Some(graph),
        metadata_props: metadata(manifest, scale, options.input)
            .into_iter()
            .map(|(key, value)| pb::StringStringEntryProto { key, value })
            .collect(),
        ..Default::default()
    })
}

/// The model's input rows of samples (`[n, 234]`, row-major).
pub fn input_rows(samples: &[Sample]) -> Vec<f64> {
    let h = crate::dataset::sample::HALF_COLUMNS;
    samples
        .iter()
        .flat_map(|s| {
            let row = s.to_row();
            let mut r = row[..h].to_vec();
            r.extend_from_slice(&row[h..h + 21]);
            r
        })
        .collect()
}

/// Samples with every input number rounded to float: what a float model's input holds.
pub fn rounded_to_f32(samples: &[Sample]) -> Vec<Sample> {
    let r = |v: &mut f64| *v = *v as f32 as f64;
    samples
        .iter()
        .map(|s| {
            let mut s = s.clone();
            for m in [
                &mut s.r_left_0,
                &mut s.r_right_0,
                &mut s.r_left_1,
                &mut s.r_right_1,
            ] {
                m.iter_mut().for_each(r);
            }
            s.t_left_0.iter_mut().for_each(r);
            s.t_left_1.iter_mut().for_each(r);
            s.state_0.iter_mut().for_each(|p| p.iter_mut().for_each(r));
            s
        })
        .collect()
}

/// Runs an encoded model in tract on `rows` (`[n, 234]`, given to the model as `input`): the
/// outputs `[n, 192]`.
pub fn run_tract(bytes: &[u8], rows: &[f64], input: InputType) -> Result<Vec<f64>, ExportError> {
    use tract_onnx::prelude::*;
    let n = rows.len() / features::ROW;
    let run = || -> TractResult<Vec<f64>> {
        let fact = match input {
            InputType::F64 => f64::fact([n, features::ROW]),
            InputType::F32 => f32::fact([n, features::ROW]),
        };
        let model = tract_onnx::onnx()
            .model_for_read(&mut std::io::Cursor::new(bytes))?
            .with_input_fact(0, fact.into())?
            .into_optimized()?
            .into_runnable()?;
        let input = match input {
            InputType::F64 => Tensor::from_shape(&[n, features::ROW], rows)?,
            InputType::F32 => Tensor::from_shape(
                &[n, features::ROW],
                &rows.iter().map(|v| *v as f32).collect::<Vec<_>>(),
            )?,
        };
        let out = model.run(tvec!(input.into()))?;
        let out = out[0].cast_to::<f64>()?;
        Ok(out.to_plain_array_view::<f64>()?.iter().copied().collect())
    };
    run().map_err(|e| ExportError::Runtime(format!("{e:#}")))
}

/// The largest elementwise difference between predicted states and flat outputs, with its row
/// (infinite where the outputs are not 192 a state).
pub fn largest_difference(want: &[State], got: &[f64]) -> (f64, usize) {
    if got.len() != 192 * want.len() {
        return (f64::INFINITY, 0);
    }
    let mut worst = (0.0f64, 0usize);
    for (i, (s, g)) in want.iter().zip(got.chunks_exact(192)).enumerate() {
        for (p, q) in s.iter().zip(g.chunks_exact(3)) {
            for k in 0..3 {
                let d = (p[k] - q[k]).abs();
                if !(d <= worst.0) {
                    worst = (d, i);
                }
            }
        }
    }
    worst
}

/// What [`export`] did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportReport {
    pub onnx: PathBuf,
    pub bytes: usize,
    pub nodes: usize,
    pub opset: i64,
    pub input: InputType,
    pub scale: Option<f64>,
    /// Rows tract ran, and the largest difference from the workbench's prediction [m].
    pub checked_rows: usize,
    pub checked_against: String,
    pub largest_difference_m: f64,
}

/// Exports the loaded checkpoint to `out`, after running the model in tract on `check`
/// (samples of `check_name`) and comparing with the workbench's predictions (of the samples
/// rounded to float, for a float model); nothing is written unless every prediction is
/// within [`TOLERANCE_M`]. The file is written atomically.
pub fn export(
    model: &Model,
    manifest: &Manifest,
    options: &ExportOptions,
    out: &Path,
    force: bool,
    check: &[Sample],
    check_name: &str,
) -> Result<ExportReport, ExportError> {
    if out.exists() && !force {
        return Err(ExportError::Exists(out.to_path_buf()));
    }
    let proto = model_proto(model, manifest, options)?;
    let nodes = proto.graph.as_ref().map(|g| g.node.len()).unwrap_or(0);
    let bytes = proto.encode_to_vec();
    let scale = scale_of(manifest, options)?.map(|(_, k)| k);
    let check = match options.input {
        InputType::F64 => check.to_vec(),
        InputType::F32 => rounded_to_f32(check),
    };
    let want = crate::eval::predict(model, &check, scale)
        .map_err(|e| ExportError::Model(e.to_string()))?;
    let got = run_tract(&bytes, &input_rows(&check), options.input)?;
    if got.len() != 192 * check.len() {
        return Err(ExportError::Runtime(format!(
            "{} outputs for {} rows, not 192 a row",
            got.len(),
            check.len()
        )));
    }
    let (diff, row) = largest_difference(&want, &got);
    if !(diff <= TOLERANCE_M) {
        return Err(ExportError::Mismatch { diff, row });
    }
    let io = |source| ExportError::Io {
        path: out.to_path_buf(),
        source,
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    crate::fsutil::write_atomic_bytes(out, &bytes).map_err(io)?;
    Ok(ExportReport {
        onnx: out.to_path_buf(),
        bytes: bytes.len(),
        nodes,
        opset: options.opset,
        input: options.input,
        scale,
        checked_rows: check.len(),
        checked_against: check_name.to_string(),
        largest_difference_m: diff,
    })
}
