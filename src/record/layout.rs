//! Default viewer layouts (Rerun blueprints), one per kind of recording, written into the
//! recording itself so that it opens ready to read: the rig in 3D with the sample's text
//! below it, the per-sample metrics and the training curves as time series, a sweep's
//! figures as bar charts.

use rerun::RecordingStream;
use rerun::blueprint::{
    BarChartView, Blueprint, BlueprintActivation, ContainerLike, Grid, Horizontal, Spatial3DView,
    TextLogView, TimeSeriesView, Vertical,
};

use super::{RecordError, rr};

/// The kind of a recording: what its layout shows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Layout {
    /// Dataset samples: the rig and both cables, the motion per sample, the descriptions.
    Dataset,
    /// An evaluation: as a dataset, with the prediction and its errors.
    Eval,
    /// A training run: its curves, and the recorded samples' cables.
    Train,
    /// Planning and shaping: the rig with CEM's candidates, the errors per target.
    Plan,
    /// A sweep's figures, one bar chart each.
    Sweep(Vec<String>),
}

impl Layout {
    /// The layout of the application `app` (`dlo_dataset`, `dlo_eval`, ...), if it has one.
    pub fn of_app(app: &str) -> Option<Layout> {
        Some(match app {
            "dlo_dataset" => Layout::Dataset,
            "dlo_eval" => Layout::Eval,
            "dlo_train" => Layout::Train,
            "dlo_plan" => Layout::Plan,
            _ => return None,
        })
    }

    /// The blueprint: its views and their contents.
    pub fn blueprint(&self) -> Blueprint {
        let rig = |name: &str| -> ContainerLike {
            Spatial3DView::new(name)
                .with_origin("/")
                .with_contents(["/world/**", "/plan/**"])
                .into()
        };
        let text = || -> ContainerLike {
            TextLogView::new("samples")
                .with_origin("/sample")
                .with_contents(["/sample/**"])
                .into()
        };
        let series = |name: &str, contents: &[&str]| -> ContainerLike {
            TimeSeriesView::new(name)
                .with_contents(contents.iter().map(|c| c.to_string()))
                .into()
        };
        let root: ContainerLike = match self {
            Layout::Dataset => Vertical::new([
                Horizontal::new([
                    rig("rig"),
                    series("motion L3(s1,s0) [cm]", &["/metrics/**"]),
                ])
                .with_column_shares([3.0, 1.0])
                .into(),
                text(),
            ])
            .with_row_shares([3.0, 1.0])
            .into(),
            Layout::Eval => Vertical::new([
                Horizontal::new([
                    rig("rig: s0, s1 and the prediction"),
                    Vertical::new([
                        series("L3 [cm]", &["/metrics/l3_cm"]),
                        series("relative error", &["/metrics/relative_error"]),
                    ])
                    .into(),
                ])
                .with_column_shares([3.0, 1.0])
                .into(),
                text(),
            ])
            .with_row_shares([3.0, 1.0])
            .into(),
            Layout::Train => Vertical::new([
                Horizontal::new([
                    series("loss", &["/train/loss", "/train/val_loss"]),
                    series(
                        "validation median relative error",
                        &["/train/val_median_rel"],
                    ),
                ])
                .into(),
                Horizontal::new([rig("recorded samples"), text()])
                    .with_column_shares([3.0, 1.0])
                    .into(),
            ])
            .into(),
            Layout::Plan => Vertical::new([
                Horizontal::new([
                    rig("rig: desired, executed and CEM's candidates"),
                    series("L3 [cm]", &["/metrics/**"]),
                ])
                .with_column_shares([3.0, 1.0])
                .into(),
                text(),
            ])
            .with_row_shares([3.0, 1.0])
            .into(),
            Layout::Sweep(figures) => Grid::new(figures.iter().map(|f| -> ContainerLike {
                BarChartView::new(f.as_str())
                    .with_origin(format!("/figures/{f}"))
                    .into()
            }))
            .into(),
        };
        Blueprint::new(root)
    }

    /// Writes the layout into `rec` as its default.
    pub fn send(&self, rec: &RecordingStream) -> Result<(), RecordError> {
        rr(self.blueprint().send(rec, BlueprintActivation::default()))
    }
}
