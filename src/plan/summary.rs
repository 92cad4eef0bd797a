//! Summaries of planning runs: the distribution of executed errors, success rates, plan
//! times.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{CemSpec, PlanError, ShapeOutcome, model_predictor, scenario, shape};
use crate::dataset::{Dataset, Split};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlanSummary {
    pub checkpoint: String,
    pub dataset: String,
    pub split: Split,
    pub targets: usize,
    pub rounds: usize,
    pub cem: CemSpec,
    /// Medians over the targets [cm].
    pub median_no_motion_cm: f64,
    pub median_predicted_cm: f64,
    pub median_executed_first_cm: Option<f64>,
    pub p95_executed_first_cm: Option<f64>,
    pub median_executed_final_cm: Option<f64>,
    pub p95_executed_final_cm: Option<f64>,
    /// Shares of targets whose final executed L3 is under 1 / 1.5 / 2 cm.
    pub success_1cm: Option<f64>,
    pub success_1_5cm: Option<f64>,
    pub success_2cm: Option<f64>,
    pub median_plan_ms: f64,
    /// Targets whose last plan the simulator refused to execute ([`ShapeOutcome::refused`]).
    #[serde(default)]
    pub refused: usize,
    pub outcomes: Vec<ShapeOutcome>,
}

pub fn summarize(
    checkpoint: &str,
    dataset: &str,
    split: Split,
    rounds: usize,
    cem: CemSpec,
    outcomes: Vec<ShapeOutcome>,
) -> PlanSummary {
    use crate::stats::{median, percentile};
    let cm = |v: Vec<f64>| v.into_iter().map(|x| 100.0 * x).collect::<Vec<_>>();
    let first: Vec<f64> = cm(outcomes
        .iter()
        .filter_map(|o| o.executed_l3.first().copied())
        .collect());
    let last: Vec<f64> = cm(outcomes
        .iter()
        .filter_map(|o| o.executed_l3.last().copied())
        .collect());
    let share = |lim: f64| {
        (!last.is_empty())
            .then(|| last.iter().filter(|v| **v < lim).count() as f64 / last.len() as f64)
    };
    let times: Vec<f64> = outcomes
        .iter()
        .flat_map(|o| o.plan_seconds.iter().map(|s| 1e3 * s))
        .collect();
    PlanSummary {
        checkpoint: checkpoint.into(),
        dataset: dataset.into(),
        split,
        targets: outcomes.len(),
        rounds,
        cem,
        median_no_motion_cm: median(&cm(outcomes.iter().map(|o| o.no_motion_l3).collect())),
        median_predicted_cm: median(&cm(outcomes.iter().map(|o| o.predicted_l3).collect())),
        median_executed_first_cm: (!first.is_empty()).then(|| median(&first)),
        p95_executed_first_cm: (!first.is_empty()).then(|| percentile(&first, 95.0)),
        median_executed_final_cm: (!last.is_empty()).then(|| median(&last)),
        p95_executed_final_cm: (!last.is_empty()).then(|| percentile(&last, 95.0)),
        success_1cm: share(1.0),
        success_1_5cm: share(1.5),
        success_2cm: share(2.0),
        median_plan_ms: median(&times),
        refused: outcomes.iter().filter(|o| o.refused.is_some()).count(),
        outcomes,
    }
}

impl PlanSummary {
    pub fn render(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:>6} {:>12} {:>12} {:>12} {:>12} {:>8}",
            "target", "no motion", "predicted", "executed 1", "executed", "plan ms"
        );
        for o in &self.outcomes {
            let f = |v: Option<&f64>| {
                v.map(|x| format!("{:.2}", 100.0 * x))
                    .unwrap_or_else(|| "-".into())
            };
            let _ = writeln!(
                s,
                "{:>6} {:>12.2} {:>12.2} {:>12} {:>12} {:>8.1}",
                o.index,
                100.0 * o.no_motion_l3,
                100.0 * o.predicted_l3,
                f(o.executed_l3.first()),
                f(o.executed_l3.last()),
                1e3 * o.plan_seconds.first().copied().unwrap_or(f64::NAN)
            );
            if let Some(why) = &o.refused {
                let _ = writeln!(s, "{:>6} not executed, {why}", "");
            }
        }
        let opt = |v: Option<f64>| {
            v.map(|x| format!("{x:.2}"))
                .unwrap_or_else(|| "n/a (no simulator for this dataset)".into())
        };
        let pct = |v: Option<f64>| {
            v.map(|x| format!("{:.0} %", 100.0 * x))
                .unwrap_or_else(|| "-".into())
        };
        let _ = writeln!(
            s,
            "{} targets, L3 [cm]: no motion median {:.2}; predicted median {:.2}; executed after one plan median {} (p95 {}); after up to {} rounds median {} (p95 {}); under 1 / 1.5 / 2 cm: {} / {} / {}; plan time median {:.1} ms{}",
            self.targets,
            self.median_no_motion_cm,
            self.median_predicted_cm,
            opt(self.median_executed_first_cm),
            opt(self.p95_executed_first_cm),
            self.rounds,
            opt(self.median_executed_final_cm),
            opt(self.p95_executed_final_cm),
            pct(self.success_1cm),
            pct(self.success_1_5cm),
            pct(self.success_2cm),
            self.median_plan_ms,
            match self.refused {
                0 => String::new(),
                n => format!("; {n} targets ended on a plan the simulator refused"),
            }
        );
        s
    }
}

/// Plans (closed loop with `rounds > 1`) for the targets `indices` of a split, without
/// recording: the planning experiment's work.
pub(crate) fn plan_targets(
    checkpoint: &Path,
    ds: &Dataset,
    split: Split,
    indices: &[usize],
    cem: &CemSpec,
    rounds: usize,
    threshold: f64,
) -> Result<PlanSummary, PlanError> {
    let rig = crate::robot::Rig::builtin();
    let mut predictor = model_predictor(checkpoint, None)?;
    let sensing = super::sensing_of(ds);
    let mut outcomes = Vec::new();
    for &i in indices {
        let sc = scenario(&rig, ds, split, i)?;
        outcomes.push(
            shape(
                &mut predictor,
                &rig,
                &sc,
                cem,
                rounds,
                threshold,
                &sensing,
                None,
                &mut |_, _, _| {},
            )
            .map_err(|e| PlanError::Target {
                index: i,
                source: Box::new(e),
            })?,
        );
    }
    Ok(summarize(
        &checkpoint.display().to_string(),
        &ds.name(),
        split,
        rounds,
        *cem,
        outcomes,
    ))
}
