//! Default viewer layouts (Rerun blueprints), one per kind of recording, written into the
//! recording itself so that it opens ready to read: the rig in 3D with the sample's text
//! below it, the per-sample metrics and the training curves as time series, a sweep's
//! figures as bar charts.

use rerun::RecordingStream;
use rerun::blueprint::{
    BarChartView, Blueprint, BlueprintActivation, ContainerLike, Grid, Horizontal, Spatial3DView,
    TextLogView, TimeSeriesView, Vertical,
};
use rerun::external::re_log_types::BlueprintActivationCommand;
use rerun::log::LogMsg;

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

    /// Writes the layout into `rec` as its default, its 3D views looking at the rig from the
    /// built-in rig's camera side ([`rig_eye`]).
    pub fn send(&self, rec: &RecordingStream) -> Result<(), RecordError> {
        let (msgs, activation) = with_eye(blueprint_messages(&self.blueprint(), rec)?, &rig_eye())?;
        rec.send_blueprint(msgs, activation);
        Ok(())
    }
}

/// Where the 3D views' eye is and what it looks at (world frame, metres; +Z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eye {
    pub position: [f32; 3],
    pub look_at: [f32; 3],
}

/// The eye of the 3D views: on the line from the built-in rig's camera to what it looks at,
/// half as far again from it as the camera, so that both arms at full reach are in view (the
/// camera itself, 1 m from the workspace, frames the cable, not the arms).
pub fn rig_eye() -> Eye {
    let cam = crate::robot::Rig::builtin().camera;
    let p = cam.look_at + (cam.position - cam.look_at) * 1.5;
    let f = |v: nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    Eye {
        position: f(p),
        look_at: f(cam.look_at),
    }
}

/// The blueprint's messages for `rec`'s application (the viewer applies a blueprint to the
/// recordings of its application) as the SDK writes them, through a recording of its own in
/// memory; and its activation command.
fn blueprint_messages(
    blueprint: &Blueprint,
    rec: &RecordingStream,
) -> Result<(Vec<LogMsg>, BlueprintActivationCommand), RecordError> {
    let app = rec
        .store_info()
        .map(|info| info.application_id().clone())
        .ok_or_else(|| RecordError::Rerun("the recording has no application id".into()))?;
    let (tmp, storage) = rr(rerun::RecordingStreamBuilder::new(app).memory())?;
    rr(blueprint.send(&tmp, BlueprintActivation::default()))?;
    rr(tmp.flush_blocking())?;
    let mut msgs = Vec::new();
    let mut activation = None;
    for msg in storage.take() {
        match msg {
            LogMsg::BlueprintActivationCommand(cmd) => activation = Some(cmd),
            m if m.store_id().is_blueprint() => msgs.push(m),
            // The memory recording's own store.
            _ => {}
        }
    }
    let activation =
        activation.ok_or_else(|| RecordError::Rerun("the blueprint has no activation".into()))?;
    Ok((msgs, activation))
}

/// `msgs` with an `EyeControls3D` property for each 3D view among them (at
/// `view/<id>/EyeControls3D`, where the SDK puts a view's properties; its Rust API cannot
/// attach this one). The rest unchanged.
fn with_eye(
    (mut msgs, activation): (Vec<LogMsg>, BlueprintActivationCommand),
    eye: &Eye,
) -> Result<(Vec<LogMsg>, BlueprintActivationCommand), RecordError> {
    use rerun::external::re_sdk_types::blueprint::archetypes::{EyeControls3D, ViewBlueprint};
    use rerun::log::Chunk;
    let class = ViewBlueprint::descriptor_class_identifier().component;
    let mut views = Vec::new();
    for msg in &msgs {
        let LogMsg::ArrowMsg(store, arrow) = msg else {
            continue;
        };
        // The SDK's own chunks; one it could not read back would only lose its view's eye.
        let Ok(chunk) = Chunk::from_arrow_msg(arrow) else {
            continue;
        };
        let path = chunk.entity_path();
        let parts = path.as_slice();
        let is_3d = chunk
            .iter_component::<rerun::blueprint::components::ViewClass>(class)
            .any(|c| c.as_slice().iter().any(|v| v.0.as_str() == "3D"));
        if parts.len() == 2 && parts[0].unescaped_str() == "view" && is_3d {
            views.push((store.clone(), path.clone()));
        }
    }
    let props = EyeControls3D::new()
        .with_position(eye.position)
        .with_look_target(eye.look_at)
        .with_eye_up([0.0, 0.0, 1.0]);
    let time = rerun::TimePoint::default().with(rerun::Timeline::new_sequence("blueprint"), 0);
    for (store, view) in views {
        let chunk = rr(Chunk::builder(view.join(&"EyeControls3D".into()))
            .with_archetype_auto_row(time.clone(), &props)
            .build())?;
        msgs.push(LogMsg::ArrowMsg(store, rr(chunk.to_arrow_msg())?));
    }
    Ok((msgs, activation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rerun::log::Chunk;

    /// Entity paths of the blueprint chunks in `msgs`.
    fn paths(msgs: &[LogMsg]) -> Vec<String> {
        msgs.iter()
            .filter_map(|m| match m {
                LogMsg::ArrowMsg(_, a) => Some(Chunk::from_arrow_msg(a).unwrap()),
                _ => None,
            })
            .map(|c| c.entity_path().to_string())
            .collect()
    }

    /// Each layout with a 3D view gets exactly one eye, on that view (not on its time series
    /// or text views), at the rig eye; the sweep layout (no 3D view) none; nothing else of
    /// the blueprint changes, and all of it goes to the recording's application.
    #[test]
    fn the_eye_goes_on_the_3d_view_only() {
        let (rec, _storage) = rerun::RecordingStreamBuilder::new("dlo_dataset")
            .memory()
            .unwrap();
        let eye = rig_eye();
        // The camera's line, 1.5 times as far out.
        let cam = crate::robot::Rig::builtin().camera;
        let want = cam.look_at + (cam.position - cam.look_at) * 1.5;
        for (i, v) in eye.position.iter().enumerate() {
            assert!((*v as f64 - want[i]).abs() < 1e-6);
        }
        for layout in [
            Layout::Dataset,
            Layout::Eval,
            Layout::Train,
            Layout::Plan,
            Layout::Sweep(vec!["a".into()]),
        ] {
            let (msgs, activation) = blueprint_messages(&layout.blueprint(), &rec).unwrap();
            assert!(msgs.iter().all(|m| m.store_id().is_blueprint()
                && m.store_id().application_id().as_str() == "dlo_dataset"));
            assert_eq!(activation.blueprint_id, *msgs[0].store_id());
            let before = paths(&msgs);
            let (with, _) = with_eye((msgs, activation), &eye).unwrap();
            let after = paths(&with);
            let added: Vec<&String> = after.iter().filter(|p| !before.contains(p)).collect();
            let n3d = if matches!(layout, Layout::Sweep(_)) {
                0
            } else {
                1
            };
            assert_eq!(added.len(), n3d, "{layout:?}: {added:?}");
            assert_eq!(after.len(), before.len() + n3d);
            for p in added {
                let view = p.strip_suffix("/EyeControls3D").expect("a view property");
                // The view it sits on is the 3D one.
                let chunk = with
                    .iter()
                    .filter_map(|m| match m {
                        LogMsg::ArrowMsg(_, a) => Some(Chunk::from_arrow_msg(a).unwrap()),
                        _ => None,
                    })
                    .find(|c| c.entity_path().to_string() == view)
                    .expect("the view's own chunk");
                let class = rerun::external::re_sdk_types::blueprint::archetypes::ViewBlueprint::descriptor_class_identifier().component;
                let classes: Vec<String> = chunk
                    .iter_component::<rerun::blueprint::components::ViewClass>(class)
                    .flat_map(|c| {
                        c.as_slice()
                            .iter()
                            .map(|v| v.0.to_string())
                            .collect::<Vec<_>>()
                    })
                    .collect();
                assert_eq!(classes, ["3D"], "{layout:?}");
            }
        }
    }
}
