//! Whole recordings: dataset samples, evaluation examples, training curves.

use std::path::Path;

use nalgebra::Vector3;

use super::scene::{self, ArmPoses, NOMINAL_RIGHT_TCP};
use super::{RecordError, Recorder};
use crate::dataset::{Dataset, Split, State};
use crate::robot::{ArmSide, Joints, Rig};

const SEED: Joints = crate::robot::HOME_JOINTS;

/// Arms and the right TCP's world position for sample `i`: from the dataset's joint file
/// when it has one, else by IK with the right TCP at the nominal position.
fn arms_for(
    rig: &Rig,
    ds: &Dataset,
    joints: &Option<Vec<[f64; 24]>>,
    split: Split,
    i: usize,
    seed: &mut (Joints, Joints),
) -> (ArmPoses, Vector3<f64>) {
    let s = &ds.split(split)[i];
    if let Some(q) = joints.as_ref().and_then(|j| j.get(i)) {
        let right: Joints = std::array::from_fn(|k| q[k]);
        let left: Joints = std::array::from_fn(|k| q[6 + k]);
        let origin = rig.tcp_world(ArmSide::Right, &right).translation.vector;
        return (ArmPoses::Known { right, left }, origin);
    }
    let origin = Vector3::from(NOMINAL_RIGHT_TCP);
    let (r, l) = s.world_tcps(&origin, true);
    let arms = scene::solve_arms(rig, &r, &l, seed);
    if let ArmPoses::Known { right, left } = &arms {
        *seed = (*right, *left);
    }
    (arms, origin)
}

/// Samples `indices` of a split: arms, `s_0`, `s_1` (and `predictions` when given), one
/// `sample` index each.
pub fn record_samples(
    rec: &Recorder,
    rig: &Rig,
    ds: &Dataset,
    split: Split,
    indices: &[usize],
    predictions: Option<&[State]>,
    label: &dyn Fn(usize) -> String,
) -> Result<usize, RecordError> {
    scene::log_robot_geometry(&rec.rec, rig)?;
    let joints = crate::dataset::folder::read_joints(&ds.dir, split);
    let mut seed = (SEED, SEED);
    let mut unreachable = 0;
    for (k, &i) in indices.iter().enumerate() {
        rec.rec.set_time_sequence("sample", k as i64);
        let (arms, origin) = arms_for(rig, ds, &joints, split, i, &mut seed);
        if matches!(arms, ArmPoses::Unreachable(_)) {
            unreachable += 1;
        }
        let s = &ds.split(split)[i];
        scene::log_sample(
            &rec.rec,
            rig,
            s,
            &arms,
            &origin,
            predictions.map(|p| &p[k]),
            &label(i),
        )?;
    }
    Ok(unreachable)
}

/// `dlo record dataset`.
pub(crate) fn record_dataset(
    rig: &Rig,
    ds: &Dataset,
    split: Split,
    indices: &[usize],
    path: &Path,
    connect: Option<&str>,
) -> Result<(std::path::PathBuf, usize), RecordError> {
    let rec = Recorder::create("dlo_dataset", path, connect)?;
    let name = ds.name();
    let n = record_samples(&rec, rig, ds, split, indices, None, &|i| {
        let s = &ds.split(split)[i];
        format!(
            "{name} {split} sample {i}: the cable moved {:.2} cm (L3)",
            100.0 * crate::geometry::l3(&s.state_1, &s.state_0)
        )
    })?;
    Ok((rec.finish()?, n))
}

/// Indices of the samples at percentiles `ps` of `values`.
pub(crate) fn percentile_indices(values: &[f64], ps: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|a, b| values[*a].total_cmp(&values[*b]));
    ps.iter()
        .map(|p| order[(((values.len().saturating_sub(1)) as f64) * p / 100.0).round() as usize])
        .collect()
}
