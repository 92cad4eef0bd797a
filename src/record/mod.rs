//! Everything that writes Rerun data. No other module talks to rerun.
//!
//! World frame: the right arm's base frame in the dataset convention, Z up. Entity paths
//! (also listed in the README):
//!
//! | path | what |
//! |---|---|
//! | `world/robots/{right,left}/links/<link>` | UR3 link poses (Transform3D); their `visual_<i>` children are the URDF shapes |
//! | `world/grippers/{right,left}` | TCP frames (axes) and the gripper body |
//! | `world/cable/initial` | the state before the move, `s_0` (yellow) |
//! | `world/cable/ground_truth` | the state after the move, `s_1` (green) |
//! | `world/cable/prediction` | a model's prediction of `s_1` (light blue) |
//! | `world/cable/desired` | a planning target (dark blue) |
//! | `world/cable/executed` | the simulator's result of a planned move (magenta) |
//! | `plan/candidates`, `plan/elites`, `plan/mean`, `plan/chosen` | CEM: predicted cables of every candidate (coloured by cost), the elites, the mean and the chosen move |
//! | `metrics/l3_cm`, `metrics/relative_error` | per-sample scalars |
//! | `sample/description` | a text line per sample |
//! | `train/loss`, `train/val_loss`, `train/val_median_rel` | training curves |
//! | `figures/<name>` | bar charts of experiment figures |
//!
//! Timelines: `sample` (dataset and evaluation views, one index per planning target),
//! `epoch` and `step` (training), `iteration` (CEM).

pub mod layout;
pub mod scene;
pub mod view;
pub mod views;

use std::path::{Path, PathBuf};

use rerun::RecordingStream;

pub use scene::{ArmPoses, CableRole, arm_link_transforms};

/// Errors of recording.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    #[error("viewer address {url:?}: {message}")]
    Connect { url: String, message: String },
    #[error("rerun: {0}")]
    Rerun(String),
}

/// Default viewer address of `--connect` without a value.
pub(crate) const DEFAULT_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// A recording being written: to an `.rrd` file (complete once [`Recorder::finish`] renamed
/// it into place) and optionally streamed to a running viewer at the same time.
pub struct Recorder {
    pub rec: RecordingStream,
    tmp: PathBuf,
    path: PathBuf,
}

impl Recorder {
    /// Starts a recording of application `app` (`dlo_dataset`, `dlo_train`, ...) into
    /// `path`; `connect` streams it to a viewer as well.
    pub(crate) fn create(
        app: &'static str,
        path: &Path,
        connect: Option<&str>,
    ) -> Result<Recorder, RecordError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| RecordError::File {
                path: dir.to_path_buf(),
                message: e.to_string(),
            })?;
        }
        let tmp = crate::fsutil::temp_sibling(path);
        let file = rerun::sink::FileSink::new(&tmp).map_err(|e| RecordError::File {
            path: tmp.clone(),
            message: e.to_string(),
        })?;
        let builder = rerun::RecordingStreamBuilder::new(app);
        let rec = match connect {
            None => builder.set_sinks((file,)),
            Some(url) => {
                let uri: rerun::external::re_uri::ProxyUri =
                    url.parse().map_err(|e: rerun::external::re_uri::Error| {
                        RecordError::Connect {
                            url: url.into(),
                            message: e.to_string(),
                        }
                    })?;
                builder.set_sinks((file, rerun::sink::GrpcSink::new(uri)))
            }
        }
        .map_err(|e| RecordError::Rerun(e.to_string()))?;
        if let Some(l) = layout::Layout::of_app(app) {
            l.send(&rec)?;
        }
        scene::log_world(&rec)?;
        Ok(Recorder {
            rec,
            tmp,
            path: path.to_path_buf(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flushes and moves the file into place.
    pub(crate) fn finish(self) -> Result<PathBuf, RecordError> {
        self.rec
            .flush_blocking()
            .map_err(|e| RecordError::Rerun(e.to_string()))?;
        drop(self.rec);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| RecordError::File {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        Ok(self.path)
    }
}

pub(crate) fn rr<T, E: std::fmt::Display>(r: Result<T, E>) -> Result<T, RecordError> {
    r.map_err(|e| RecordError::Rerun(e.to_string()))
}
