//! Evaluation: per-sample L3 and relative error of a model on a split, the summary the paper
//! reports (median and mean relative error, median L3), and the predictions as a dataset file
//! in the paper's 426-column layout with `s_1` replaced by the prediction.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dataset::{Sample, Split, State};
use crate::features::scale_sample;
use crate::geometry::l3;
use crate::model::Model;
use crate::stats::Summary;

/// One sample's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SampleResult {
    pub index: usize,
    /// `L3(gt, pred)` [m].
    pub l3: f64,
    /// `L3(gt, pred) / L3(gt, s_0)`.
    pub rel: f64,
    /// `L3(gt, s_0)` [m]: how far the cable moved.
    pub motion: f64,
}

/// The printed and saved summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    pub checkpoint: String,
    pub model: String,
    pub representation: String,
    pub dataset: String,
    pub split: Split,
    pub samples: usize,
    /// Test-time length scaling factor (training length / test length), if any.
    pub scale: Option<f64>,
    /// Relative error (fractions).
    pub rel: Summary,
    /// L3 [cm].
    pub l3_cm: Summary,
    /// The precision of the model's products (summaries written before it was: f32).
    #[serde(default)]
    pub precision: crate::model::fast::bf16::Precision,
}

impl EvalSummary {
    pub fn render(&self) -> String {
        let r = self.rel.scaled(100.0);
        format!(
            "{} ({}) on {} {} ({} samples{})\n  relative error [%]: median {:.2}  mean {:.2}  p5 {:.2}  p25 {:.2}  p75 {:.2}  p95 {:.2}\n  L3 [cm]: median {:.3}  mean {:.3}\n",
            self.model,
            self.representation,
            self.dataset,
            self.split,
            self.samples,
            self.scale
                .map(|k| format!(", length-scaled by {k:.4}"))
                .unwrap_or_default(),
            r.median,
            r.mean,
            r.p5,
            r.p25,
            r.p75,
            r.p95,
            self.l3_cm.median,
            self.l3_cm.mean
        )
    }
}

/// Predicted next states of samples, with test-time length scaling by `scale` (inputs
/// multiplied by it, predictions divided by it).
pub fn predict(
    model: &Model,
    samples: &[Sample],
    scale: Option<f64>,
) -> candle_core::Result<Vec<State>> {
    match scale {
        None => model.predict_states(samples, 512),
        Some(k) => {
            let scaled: Vec<Sample> = samples.iter().map(|s| scale_sample(s, k)).collect();
            Ok(model
                .predict_states(&scaled, 512)?
                .into_iter()
                .map(|st| st.map(|p| p / k))
                .collect())
        }
    }
}

/// Per-sample results of predictions.
pub fn results(samples: &[Sample], predictions: &[State]) -> Vec<SampleResult> {
    samples
        .iter()
        .zip(predictions)
        .enumerate()
        .map(|(index, (s, p))| {
            let err = l3(&s.state_1, p);
            let motion = l3(&s.state_1, &s.state_0);
            SampleResult {
                index,
                l3: err,
                rel: err / motion,
                motion,
            }
        })
        .collect()
}

pub fn summarize(results: &[SampleResult]) -> (Summary, Summary) {
    let rel: Vec<f64> = results.iter().map(|r| r.rel).collect();
    let l3cm: Vec<f64> = results.iter().map(|r| 100.0 * r.l3).collect();
    (Summary::of(&rel), Summary::of(&l3cm))
}

/// Writes `per_sample.csv`, `summary.json` and `predictions.tsv` into `dir` (each atomically).
pub(crate) fn write_outputs(
    dir: &Path,
    summary: &EvalSummary,
    results: &[SampleResult],
    samples: &[Sample],
    predictions: &[State],
) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let csv = dir.join("per_sample.csv");
    crate::fsutil::write_atomic(&csv, |w| {
        writeln!(w, "index,l3_m,relative_error,motion_m")?;
        for r in results {
            writeln!(w, "{},{:.9e},{:.9e},{:.9e}", r.index, r.l3, r.rel, r.motion)?;
        }
        Ok(())
    })?;
    let json = dir.join("summary.json");
    crate::fsutil::write_atomic_bytes(
        &json,
        format!("{}\n", serde_json::to_string_pretty(summary)?).as_bytes(),
    )?;
    let tsv = dir.join("predictions.tsv");
    let rows = samples.iter().zip(predictions).map(|(s, p)| {
        Sample {
            state_1: *p,
            ..s.clone()
        }
        .to_row()
    });
    crate::dataset::tsv::write_rows(&tsv, rows).map_err(std::io::Error::other)?;
    Ok(vec![csv, json, tsv])
}
