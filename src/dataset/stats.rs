//! What `dlo dataset info` prints: sample counts, cable length and motion size, so a set can be
//! compared with the paper's (reference facts, section 6).

use serde::{Deserialize, Serialize};

use super::folder::{Dataset, Split};
use super::sample::Sample;
use crate::geometry::{l3, polyline_length};
use crate::stats::Summary;

/// Motion of the real two-wire 50 test set, `L3(s_1, s_0)` [cm]: p5, p25, median, p75, p95.
pub const PAPER_TWO_WIRE_50_MOTION_CM: [f64; 5] = [1.45, 2.84, 4.45, 6.61, 10.9];

/// Statistics of one split.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SplitInfo {
    pub split: Split,
    pub samples: usize,
    /// Arc length of the 64-point states `s_0` and `s_1` [m].
    pub cable_length_m: Summary,
    /// Motion size `L3(s_1, s_0)` [cm].
    pub motion_cm: Summary,
}

/// Statistics of a dataset.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DatasetInfo {
    pub name: String,
    pub splits: Vec<SplitInfo>,
    /// All splits together.
    pub all: SplitInfo,
}

/// Arc lengths of both states of every sample [m].
pub(crate) fn cable_lengths(samples: &[Sample]) -> Vec<f64> {
    samples
        .iter()
        .flat_map(|s| [polyline_length(&s.state_0), polyline_length(&s.state_1)])
        .collect()
}

/// `L3(s_1, s_0)` of every sample [m].
pub(crate) fn motions(samples: &[Sample]) -> Vec<f64> {
    samples.iter().map(|s| l3(&s.state_1, &s.state_0)).collect()
}

pub fn median_cable_length(samples: &[Sample]) -> f64 {
    crate::stats::median(&cable_lengths(samples))
}

fn split_info(split: Split, samples: &[Sample]) -> SplitInfo {
    SplitInfo {
        split,
        samples: samples.len(),
        cable_length_m: Summary::of(&cable_lengths(samples)),
        motion_cm: Summary::of(&motions(samples)).scaled(100.0),
    }
}

impl DatasetInfo {
    pub fn of(ds: &Dataset) -> DatasetInfo {
        let splits: Vec<SplitInfo> = Split::ALL
            .iter()
            .map(|s| split_info(*s, ds.split(*s)))
            .collect();
        let all: Vec<Sample> = Split::ALL
            .iter()
            .flat_map(|s| ds.split(*s).iter().cloned())
            .collect();
        let mut all_info = split_info(Split::Train, &all);
        all_info.samples = all.len();
        DatasetInfo {
            name: ds.name(),
            splits,
            all: all_info,
        }
    }

    /// The printed report.
    pub fn render(&self, meta: Option<&super::Meta>) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "dataset {}", self.name);
        if let Some(m) = meta {
            let _ = writeln!(
                s,
                "  cable {} ({:?}), length {:.1} cm, diameter {:.1} mm{}",
                m.cable,
                m.origin,
                m.length_m * 100.0,
                m.diameter_m * 1000.0,
                m.seed.map(|x| format!(", seed {x}")).unwrap_or_default()
            );
        }
        let _ = writeln!(
            s,
            "  {:<6} {:>8}   {:>31}   {:>39}",
            "split",
            "samples",
            "cable length [cm] min/med/max",
            "motion L3(s1,s0) [cm] p5/p25/med/p75/p95"
        );
        for i in self.splits.iter().chain(std::iter::once(&self.all)) {
            let name = if std::ptr::eq(i, &self.all) {
                "all"
            } else {
                i.split.name()
            };
            let c = i.cable_length_m.scaled(100.0);
            let m = &i.motion_cm;
            let _ = writeln!(
                s,
                "  {:<6} {:>8}   {:>9.2} {:>9.2} {:>9.2}     {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2}",
                name, i.samples, c.min, c.median, c.max, m.p5, m.p25, m.median, m.p75, m.p95
            );
        }
        let p = PAPER_TWO_WIRE_50_MOTION_CM;
        let _ = writeln!(
            s,
            "  {:<6} {:>8}   {:>31}     {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2}",
            "paper", 6200, "(real two-wire 50, test split)", p[0], p[1], p[2], p[3], p[4]
        );
        s
    }
}
