//! Launch forms: small forms prefilled with defaults that build the same job specs the CLI
//! builds.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ratatui::crossterm::event::{KeyCode, KeyEvent};

use super::jobs::JobSpec;
use crate::features::Representation;
use crate::model::{ModelKind, ModelSpec};
use crate::sim::generate::{GeneratorSpec, default_name};
use crate::train::{Augment, TrainSpec};

#[derive(Debug, Clone, PartialEq)]
pub enum FormKind {
    Generate,
    Train {
        dataset: PathBuf,
        init_from: Option<PathBuf>,
    },
    Eval {
        checkpoint: PathBuf,
    },
    Export {
        checkpoint: PathBuf,
    },
    Sweep,
}

/// A field: free text, or one of `choices` (cycled with left and right).
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub label: &'static str,
    pub value: String,
    pub choices: Vec<String>,
}

impl Field {
    fn text(label: &'static str, value: &str) -> Field {
        Field {
            label,
            value: value.into(),
            choices: vec![],
        }
    }

    fn choice(label: &'static str, choices: Vec<String>, value: &str) -> Field {
        let value = if choices.iter().any(|c| c == value) {
            value.to_string()
        } else {
            choices.first().cloned().unwrap_or_default()
        };
        Field {
            label,
            value,
            choices,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Form {
    pub kind: FormKind,
    pub title: String,
    pub fields: Vec<Field>,
    pub focus: usize,
}

pub enum FormResult {
    Editing,
    Submit,
    Cancel,
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

impl Form {
    pub fn generate() -> Form {
        let presets: Vec<String> = crate::sim::presets().into_iter().map(|p| p.name).collect();
        Form {
            kind: FormKind::Generate,
            title: "Generate a dataset".into(),
            fields: vec![
                Field::choice("preset", presets, "two-wire-50"),
                Field::text("scale", "0.02"),
                Field::text("seed", "0"),
            ],
            focus: 0,
        }
    }

    /// Training on `dataset`; from a checkpoint, its model and representation, starting from
    /// its weights.
    pub fn train(
        dataset: &Path,
        from: Option<(&Path, &crate::train::checkpoint::Manifest)>,
    ) -> Form {
        let models: Vec<String> = ModelKind::learned()
            .iter()
            .map(|m| m.name().to_string())
            .collect();
        let (model, rot, mv, cable, title, init_from) = match from {
            Some((dir, m)) => (
                m.model.kind().name().to_string(),
                m.representation.rotation.to_string(),
                m.representation.move_.to_string(),
                m.representation.cable.to_string(),
                format!(
                    "Train from {}",
                    dir.file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default()
                ),
                Some(dir.to_path_buf()),
            ),
            None => (
                "mlp".into(),
                "paper".into(),
                "paper".into(),
                "paper".into(),
                format!(
                    "Train on {}",
                    dataset
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default()
                ),
                None,
            ),
        };
        let fixed = |v: &str, all: &[&str]| {
            if init_from.is_some() {
                vec![v.to_string()]
            } else {
                strings(all)
            }
        };
        Form {
            kind: FormKind::Train {
                dataset: dataset.to_path_buf(),
                init_from: init_from.clone(),
            },
            title,
            fields: vec![
                Field::choice(
                    "model",
                    if init_from.is_some() {
                        vec![model.clone()]
                    } else {
                        models
                    },
                    &model,
                ),
                Field::choice(
                    "rotation",
                    fixed(&rot, &["paper", "quat", "rotmat", "axis-angle"]),
                    &rot,
                ),
                Field::choice(
                    "move",
                    fixed(&mv, &["paper", "end-pose", "difference"]),
                    &mv,
                ),
                Field::choice(
                    "cable",
                    fixed(&cable, &["paper", "points", "edges"]),
                    &cable,
                ),
                Field::choice("augment", strings(&["none", "zero-motion"]), "zero-motion"),
                Field::text("epochs", "20"),
                Field::text("time limit [s]", ""),
                Field::text("seed", "0"),
            ],
            focus: 0,
        }
    }

    pub fn eval(checkpoint: &Path, datasets: Vec<String>) -> Form {
        let first = datasets.first().cloned().unwrap_or_default();
        Form {
            kind: FormKind::Eval {
                checkpoint: checkpoint.to_path_buf(),
            },
            title: format!(
                "Evaluate {}",
                checkpoint
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            ),
            fields: vec![Field::choice("dataset", datasets, &first)],
            focus: 0,
        }
    }

    /// `dlo export` of a checkpoint: the file (default `model.onnx` in the checkpoint), an
    /// optional length to scale to, the opset, the input type, and whether to replace an
    /// existing file.
    pub fn export(checkpoint: &Path) -> Form {
        Form {
            kind: FormKind::Export {
                checkpoint: checkpoint.to_path_buf(),
            },
            title: format!(
                "Export {} to ONNX",
                checkpoint
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            ),
            fields: vec![
                Field::text("file", &checkpoint.join("model.onnx").display().to_string()),
                Field::text("scale to length [m]", ""),
                Field::text("opset", &crate::onnx::DEFAULT_OPSET.to_string()),
                Field::choice("input", strings(&["f64", "f32"]), "f64"),
                Field::choice("replace", strings(&["no", "yes"]), "no"),
            ],
            focus: 0,
        }
    }

    pub fn sweep() -> Form {
        let specs: Vec<String> = crate::experiment::SHIPPED
            .iter()
            .map(|(n, _)| n.to_string())
            .collect();
        Form {
            kind: FormKind::Sweep,
            title: "Start a sweep".into(),
            fields: vec![
                Field::choice("experiment", specs, "baseline-paper"),
                Field::choice("quick", strings(&["yes", "no"]), "yes"),
                Field::text("jobs", "1"),
            ],
            focus: 0,
        }
    }

    fn get(&self, label: &str) -> &str {
        self.fields
            .iter()
            .find(|f| f.label == label)
            .map(|f| f.value.as_str())
            .unwrap_or("")
    }

    pub fn on_key(&mut self, k: KeyEvent) -> FormResult {
        let n = self.fields.len();
        match k.code {
            KeyCode::Esc => return FormResult::Cancel,
            KeyCode::Enter => return FormResult::Submit,
            KeyCode::Down | KeyCode::Tab => self.focus = (self.focus + 1) % n.max(1),
            KeyCode::Up | KeyCode::BackTab => self.focus = (self.focus + n.max(1) - 1) % n.max(1),
            KeyCode::Left | KeyCode::Right => {
                if let Some(f) = self.fields.get_mut(self.focus)
                    && !f.choices.is_empty()
                {
                    let i = f.choices.iter().position(|c| *c == f.value).unwrap_or(0);
                    let m = f.choices.len();
                    let j = if k.code == KeyCode::Right {
                        (i + 1) % m
                    } else {
                        (i + m - 1) % m
                    };
                    f.value = f.choices[j].clone();
                }
            }
            KeyCode::Backspace => {
                if let Some(f) = self.fields.get_mut(self.focus)
                    && f.choices.is_empty()
                {
                    f.value.pop();
                }
            }
            KeyCode::Char(c) => {
                if let Some(f) = self.fields.get_mut(self.focus)
                    && f.choices.is_empty()
                {
                    f.value.push(c);
                }
            }
            _ => {}
        }
        FormResult::Editing
    }

    /// The job this form describes.
    pub(crate) fn to_job(&self, runs: &Path) -> Result<JobSpec, String> {
        let num = |label: &str| -> Result<f64, String> {
            self.get(label)
                .trim()
                .parse::<f64>()
                .map_err(|_| format!("{label}: {:?} is not a number", self.get(label)))
        };
        match &self.kind {
            FormKind::Generate => {
                let p = crate::sim::preset(self.get("preset"))?;
                let name = p.name.clone();
                let spec =
                    GeneratorSpec::new(p, BTreeMap::new(), num("scale")?, num("seed")? as u64)?;
                let out =
                    crate::dataset::registry::datasets_dir(runs).join(default_name(&spec, &name));
                if out.exists() {
                    return Err(format!("{} exists already", out.display()));
                }
                Ok(JobSpec::Generate { spec, out })
            }
            FormKind::Train { dataset, init_from } => {
                let model: ModelKind = self.get("model").parse()?;
                let d = model.paper_representation();
                let pick = |label: &str| -> Option<String> {
                    (self.get(label) != "paper").then(|| self.get(label).to_string())
                };
                let rep = Representation {
                    rotation: pick("rotation")
                        .map(|s| s.parse())
                        .transpose()?
                        .unwrap_or(d.rotation),
                    move_: pick("move")
                        .map(|s| s.parse())
                        .transpose()?
                        .unwrap_or(d.move_),
                    cable: pick("cable")
                        .map(|s| s.parse())
                        .transpose()?
                        .unwrap_or(d.cable),
                };
                let augment: Augment = self.get("augment").parse()?;
                let mut spec =
                    TrainSpec::paper(dataset.clone(), ModelSpec::paper(model), rep, augment);
                spec.epochs = num("epochs")? as usize;
                spec.seed = num("seed")? as u64;
                spec.time_limit_s = if self.get("time limit [s]").trim().is_empty() {
                    None
                } else {
                    Some(num("time limit [s]")?)
                };
                spec.init_from = init_from.clone();
                let mut name = crate::train::run_name(
                    &dataset.display().to_string(),
                    model,
                    &rep,
                    augment,
                    spec.seed,
                );
                if init_from.is_some() {
                    name.push_str("-finetuned");
                }
                Ok(JobSpec::Train {
                    spec,
                    out: runs.join("checkpoints").join(name),
                })
            }
            FormKind::Eval { checkpoint } => Ok(JobSpec::Eval {
                checkpoint: checkpoint.clone(),
                dataset: PathBuf::from(self.get("dataset")),
            }),
            FormKind::Export { checkpoint } => {
                let file = self.get("file").trim();
                if file.is_empty() {
                    return Err("file: give the ONNX file to write".into());
                }
                let scale_to_length = if self.get("scale to length [m]").trim().is_empty() {
                    None
                } else {
                    let l = num("scale to length [m]")?;
                    if !(l.is_finite() && l > 0.0) {
                        return Err(format!(
                            "scale to length [m]: must be a positive length, not {l}"
                        ));
                    }
                    Some(l)
                };
                let opset = num("opset")?;
                let range = crate::onnx::graph::MIN_OPSET..=crate::onnx::graph::MAX_OPSET;
                if opset.fract() != 0.0 || !range.contains(&(opset as i64)) {
                    return Err(format!(
                        "opset: {opset} is not one of {} to {}",
                        range.start(),
                        range.end()
                    ));
                }
                Ok(JobSpec::Export {
                    checkpoint: checkpoint.clone(),
                    onnx: PathBuf::from(file),
                    scale_to_length,
                    opset: opset as i64,
                    input: if self.get("input") == "f32" {
                        crate::onnx::InputType::F32
                    } else {
                        crate::onnx::InputType::F64
                    },
                    force: self.get("replace") == "yes",
                })
            }
            FormKind::Sweep => {
                let name = self.get("experiment");
                let text = crate::experiment::SHIPPED
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, t)| *t)
                    .ok_or("unknown experiment")?;
                let spec = crate::experiment::ExperimentSpec::parse(text)?;
                let quick = self.get("quick") == "yes";
                let spec = if quick {
                    crate::experiment::ExperimentSpec {
                        name: format!("{}-quick", spec.name),
                        ..spec
                    }
                } else {
                    spec
                };
                Ok(JobSpec::Sweep {
                    spec,
                    quick,
                    jobs: num("jobs")?.max(1.0) as usize,
                })
            }
        }
    }
}
