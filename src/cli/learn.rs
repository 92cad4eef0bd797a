//! `dlo train`, `dlo eval`, `dlo predict`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::{Globals, progress_bar};
use crate::dataset::{Dataset, Split, registry};
use crate::eval::{EvalSummary, predict, results, summarize, write_outputs};
use crate::features::{Cable, Move, Representation, Rotation};
use crate::model::{ModelKind, ModelSpec};
use crate::progress::Reporter;
use crate::train::{Augment, TrainSpec, checkpoint, train};

/// Options of `dlo train`.
pub struct TrainArgs {
    pub dataset: String,
    pub model: ModelKind,
    pub rotation: Option<Rotation>,
    pub move_: Option<Move>,
    pub cable: Option<Cable>,
    pub augment: Augment,
    pub epochs: usize,
    pub patience: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    pub seed: u64,
    pub train_fraction: f64,
    pub time_limit_s: Option<f64>,
    /// The fewest optimiser steps before early stopping may end the run.
    pub min_steps: usize,
    pub init_from: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub quiet: bool,
    /// Print the final summary as JSON (on stdout; progress stays on stderr).
    pub json: bool,
    /// The arithmetic of the matrix products.
    pub precision: crate::model::fast::bf16::Precision,
    /// Validation samples drawn into the recording after training.
    pub record_samples: usize,
    /// `(path, viewer)` of the recording, if any (path default `<checkpoint>/train.rrd`).
    pub rrd: Option<(Option<PathBuf>, Option<String>)>,
}

/// The representation: the paper's best for the model, with any part overridden.
pub fn representation(
    model: ModelKind,
    rotation: Option<Rotation>,
    move_: Option<Move>,
    cable: Option<Cable>,
) -> Representation {
    let d = model.paper_representation();
    Representation {
        rotation: rotation.unwrap_or(d.rotation),
        move_: move_.unwrap_or(d.move_),
        cable: cable.unwrap_or(d.cable),
    }
}

pub fn train_cmd(g: &Globals, a: &TrainArgs) -> Result<()> {
    if a.model == ModelKind::NoMotion {
        bail!(
            "the no-motion baseline has nothing to train; evaluate it with `dlo eval --model no-motion`"
        );
    }
    let dir = registry::resolve(&a.dataset, &g.runs);
    let rep = representation(a.model, a.rotation, a.move_, a.cable);
    let mut spec = TrainSpec::paper(dir.clone(), ModelSpec::paper(a.model), rep, a.augment);
    spec.epochs = a.epochs;
    spec.patience = a.patience;
    spec.batch_size = a.batch_size;
    spec.optimizer.learning_rate = a.learning_rate;
    spec.seed = a.seed;
    spec.train_fraction = a.train_fraction;
    spec.time_limit_s = a.time_limit_s;
    spec.min_steps = a.min_steps;
    spec.init_from = a.init_from.clone();
    spec.precision = a.precision;
    let out = a.out.clone().unwrap_or_else(|| {
        g.runs.join("checkpoints").join(crate::train::run_name(
            &dir.display().to_string(),
            a.model,
            &rep,
            a.augment,
            a.seed,
        ))
    });
    let (reporter, rx) = Reporter::channel();
    let recorder = match &a.rrd {
        Some((path, connect)) => {
            let p = path.clone().unwrap_or_else(|| out.join("train.rrd"));
            Some(std::sync::Arc::new(crate::record::Recorder::create(
                "dlo_train",
                &p,
                connect.as_deref(),
            )?))
        }
        None => None,
    };
    let drawer = match &recorder {
        Some(r) => {
            let r = r.clone();
            progress_bar::spawn_with(
                rx,
                a.quiet,
                Box::new(move |ev| {
                    if let crate::progress::Event::Epoch(report) = ev {
                        let _ = crate::record::scene::log_epoch(&r.rec, report);
                    }
                }),
            )
        }
        None => progress_bar::spawn(rx, a.quiet),
    };
    let res = train(&spec, &out, &reporter);
    drop(reporter);
    let _ = drawer.join();
    let o = res.with_context(|| format!("training into {}", out.display()))?;
    let mut recording = None;
    if let Some(r) = recorder {
        let rec =
            std::sync::Arc::try_unwrap(r).map_err(|_| anyhow::anyhow!("recorder still in use"))?;
        let ds = Dataset::load(&dir)?;
        let (model, _) = checkpoint::load(&out)?;
        let n = a.record_samples.min(ds.val.len());
        let idx: Vec<usize> = (0..n).collect();
        let val: Vec<_> = idx.iter().map(|&i| ds.val[i].clone()).collect();
        let preds = model.predict_states(&val, 64)?;
        crate::record::views::record_samples(
            &rec,
            &g.rig()?,
            &ds,
            Split::Val,
            &idx,
            Some(&preds),
            &|i| format!("validation sample {i}, best epoch {}", o.best_epoch),
        )?;
        let path = rec.finish()?;
        if !a.json {
            println!("recording: {}", path.display());
        }
        recording = Some(path);
    }
    if a.json {
        let summary = serde_json::json!({
            "checkpoint": o.dir,
            "epochs": o.epochs,
            "stopped": o.stopped_detail(),
            "best_epoch": o.best_epoch,
            "val_loss": o.best.loss,
            "val_median_rel": o.best.median_rel,
            "val_mean_rel": o.best.mean_rel,
            "samples_per_s": o.samples_per_s,
            "precision": a.precision.to_string(),
            "recording": recording,
        });
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!(
        "{}: {} epochs ({}), best epoch {} with val loss {:.5} and val median relative error {:.2} % (mean {:.2} %), {:.0} samples/s",
        o.dir.display(),
        o.epochs,
        o.stopped_detail(),
        o.best_epoch,
        o.best.loss,
        100.0 * o.best.median_rel,
        100.0 * o.best.mean_rel,
        o.samples_per_s
    );
    Ok(())
}

/// Options of `dlo eval`.
pub struct EvalArgs {
    pub checkpoint: Option<PathBuf>,
    /// Evaluate the no-motion baseline instead of a checkpoint.
    pub no_motion: bool,
    pub dataset: String,
    pub split: Split,
    pub scale_to_length: Option<f64>,
    pub out: Option<PathBuf>,
    pub json: bool,
    /// The arithmetic of the model's products.
    pub precision: crate::model::fast::bf16::Precision,
    /// `(path, viewer)` of a recording of the 5th / 50th / 95th percentile samples.
    pub rrd: Option<(Option<PathBuf>, Option<String>)>,
}

pub fn eval_cmd(g: &Globals, a: &EvalArgs) -> Result<EvalSummary> {
    let dir = registry::resolve(&a.dataset, &g.runs);
    let ds = Dataset::load(&dir)?;
    let samples = ds.split(a.split);
    let (model, train_length, ckpt_name) = match (&a.checkpoint, a.no_motion) {
        (Some(c), false) => {
            let (m, man) = checkpoint::load(c)?;
            (m, man.dataset.length_m, c.display().to_string())
        }
        (None, true) => {
            let rep = ModelKind::NoMotion.paper_representation();
            let f = crate::features::Features::fit(rep, &samples[..samples.len().min(16)]);
            (
                crate::model::Model::new(
                    ModelSpec::paper(ModelKind::NoMotion),
                    f,
                    0,
                    &candle_core::Device::Cpu,
                )?,
                ds.cable_length(),
                "no-motion".into(),
            )
        }
        _ => bail!("give either --checkpoint C or --no-motion"),
    };
    let scale = a
        .scale_to_length
        .map(|l| crate::features::length_scale(train_length, l))
        .transpose()
        .map_err(|e| anyhow::anyhow!("--scale-to-length: {e}"))?;
    if a.precision != crate::model::fast::bf16::Precision::F32 && !a.json {
        println!("{}", crate::model::fast::bf16::describe(a.precision));
    }
    let preds =
        crate::model::fast::bf16::with_precision(a.precision, || predict(&model, samples, scale))?;
    let res = results(samples, &preds);
    let (rel, l3_cm) = summarize(&res);
    let summary = EvalSummary {
        checkpoint: ckpt_name.clone(),
        model: model.kind().label().into(),
        representation: model.features.representation.to_string(),
        dataset: ds.name(),
        split: a.split,
        samples: samples.len(),
        scale,
        rel,
        l3_cm,
        precision: a.precision,
    };
    let out = a.out.clone().unwrap_or_else(|| {
        let base = a
            .checkpoint
            .clone()
            .unwrap_or_else(|| g.runs.join("no-motion"));
        base.join("eval").join(format!(
            "{}-{}{}{}",
            ds.name(),
            a.split,
            a.scale_to_length
                .map(|l| format!("-scaled-to-{l}"))
                .unwrap_or_default(),
            if a.precision == crate::model::fast::bf16::Precision::F32 {
                String::new()
            } else {
                format!("-{}", a.precision)
            }
        ))
    });
    let files = write_outputs(&out, &summary, &res, samples, &preds)?;
    if let (Some((path, connect)), Some(c)) = (&a.rrd, &a.checkpoint) {
        let p = path.clone().unwrap_or_else(|| out.join("eval.rrd"));
        let quiet = a.json;
        let recorded = super::record::record_eval_cmd(
            g,
            c,
            &a.dataset,
            a.split,
            &[],
            Some(p),
            connect.clone(),
            true,
        );
        if let Err(e) = recorded
            && !quiet
        {
            eprintln!("warning: no recording: {e:#}");
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", summary.render());
        println!(
            "  written: {}",
            files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(summary)
}

pub fn predict_cmd(
    g: &Globals,
    checkpoint_dir: &Path,
    dataset: &str,
    split: Split,
    index: usize,
    json: bool,
) -> Result<()> {
    let ds = Dataset::load(&registry::resolve(dataset, &g.runs))?;
    let samples = ds.split(split);
    let s = samples.get(index).with_context(|| {
        format!(
            "--index {index}: the {split} split has {} samples",
            samples.len()
        )
    })?;
    let (model, _) = checkpoint::load(checkpoint_dir)?;
    let p = model.predict_states(std::slice::from_ref(s), 1)?.remove(0);
    let err = crate::geometry::l3(&s.state_1, &p);
    let motion = crate::geometry::l3(&s.state_1, &s.state_0);
    if json {
        let pts: Vec<[f64; 3]> = p.iter().map(|v| [v.x, v.y, v.z]).collect();
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "index": index, "split": split, "prediction_m": pts, "l3_m": err, "relative_error": err / motion })
            )?
        );
    } else {
        println!(
            "{} sample {index}: L3 {:.3} cm, relative error {:.2} % (the cable moved {:.3} cm)",
            split,
            100.0 * err,
            100.0 * err / motion,
            100.0 * motion
        );
        for (i, v) in p.iter().enumerate() {
            println!("  {i:>2} {:>9.5} {:>9.5} {:>9.5}", v.x, v.y, v.z);
        }
    }
    Ok(())
}
