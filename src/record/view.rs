//! Opening a recording: in Rerun's native viewer where there is a display, otherwise by
//! serving Rerun's web viewer on local ports, with the `ssh -L` line that brings it to a
//! laptop. Both run the `rerun` command-line tool (the Python package `rerun-sdk` of the
//! version this workbench writes), found on PATH or named by `DLO_RERUN`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::children::ChildGroup;

/// The `rerun-sdk` version whose viewer reads what this workbench writes.
pub const RERUN_VERSION: &str = "0.36.3";

/// How to show a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewOptions {
    /// Serve the web viewer even where there is a display.
    pub web: bool,
    /// The web viewer's HTTP port.
    pub web_port: u16,
    /// The gRPC port the web viewer reads the recording from.
    pub grpc_port: u16,
}

impl Default for ViewOptions {
    fn default() -> Self {
        ViewOptions {
            web: false,
            web_port: 9090,
            grpc_port: 9876,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("{}: no such recording", .0.display())]
    Missing(PathBuf),
    #[error("{}: not a Rerun recording (expected a .rrd file)", .0.display())]
    NotRrd(PathBuf),
    #[error(
        "the Rerun viewer `{0}` is not installed here: install it with `pip install rerun-sdk=={RERUN_VERSION}` (or name it with DLO_RERUN)"
    )]
    NoViewer(String),
    #[error("starting `{program}`: {source}")]
    Start {
        program: String,
        source: std::io::Error,
    },
}

/// A viewer that was started: its process and what to tell the user.
#[derive(Debug)]
pub struct Viewer {
    /// The viewer's process group, ended when this is dropped or `dlo` ends by a signal.
    pub child: ChildGroup,
    /// Where to look (the URL, or that the native window opened).
    pub instructions: String,
    /// The web viewer's URL (web mode only).
    pub url: Option<String>,
}

/// Whether this session has a display for the native viewer.
pub fn has_display() -> bool {
    ["DISPLAY", "WAYLAND_DISPLAY"]
        .iter()
        .any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
}

/// The `rerun` program: `DLO_RERUN`, or `rerun` on PATH.
pub fn viewer_program() -> Result<PathBuf, ViewError> {
    if let Some(p) = std::env::var_os("DLO_RERUN").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(ViewError::NoViewer(p.display().to_string()))
        };
    }
    std::env::var_os("PATH")
        .and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|d| d.join("rerun"))
                .find(|p| p.is_file())
        })
        .ok_or_else(|| ViewError::NoViewer("rerun".into()))
}

/// The web viewer's address for a recording served on `grpc_port`.
pub fn web_url(opts: &ViewOptions) -> String {
    format!(
        "http://localhost:{}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{}%2Fproxy",
        opts.web_port, opts.grpc_port
    )
}

/// The line that forwards both ports from a laptop to this machine.
pub fn ssh_line(opts: &ViewOptions) -> String {
    let user = std::env::var("USER").unwrap_or_else(|_| "you".into());
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "this-machine".into());
    format!(
        "ssh -N -L {w}:localhost:{w} -L {g}:localhost:{g} {user}@{host}",
        w = opts.web_port,
        g = opts.grpc_port
    )
}

/// Starts the viewer on `rrd` (not waiting for it).
pub fn open(rrd: &Path, opts: &ViewOptions) -> Result<Viewer, ViewError> {
    if !rrd.is_file() {
        return Err(ViewError::Missing(rrd.to_path_buf()));
    }
    if rrd.extension().and_then(|e| e.to_str()) != Some("rrd") {
        return Err(ViewError::NotRrd(rrd.to_path_buf()));
    }
    let program = viewer_program()?;
    let start = |cmd: &mut Command| {
        ChildGroup::spawn(
            cmd.stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
        )
        .map_err(|source| ViewError::Start {
            program: program.display().to_string(),
            source,
        })
    };
    if !opts.web && has_display() {
        let child = start(Command::new(&program).arg(rrd))?;
        return Ok(Viewer {
            child,
            instructions: format!("opened {} in the Rerun viewer", rrd.display()),
            url: None,
        });
    }
    let child = start(
        Command::new(&program)
            .arg("--serve-web")
            .arg("--web-viewer-port")
            .arg(opts.web_port.to_string())
            .arg("--port")
            .arg(opts.grpc_port.to_string())
            .arg(rrd),
    )?;
    let url = web_url(opts);
    Ok(Viewer {
        child,
        instructions: format!(
            "serving {} in Rerun's web viewer: open {url}\nfrom another machine, first forward the ports: {}",
            rrd.display(),
            ssh_line(opts)
        ),
        url: Some(url),
    })
}

/// The newest recording under `dir` (three levels deep), if any.
pub fn newest_rrd(dir: &Path) -> Option<PathBuf> {
    fn walk(d: &Path, depth: usize, best: &mut Option<(std::time::SystemTime, PathBuf)>) {
        let Ok(rd) = std::fs::read_dir(d) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                if depth > 0 {
                    walk(&p, depth - 1, best);
                }
            } else if p.extension().and_then(|x| x.to_str()) == Some("rrd") {
                let t = e
                    .metadata()
                    .and_then(|m| m.modified())
                    .unwrap_or(std::time::UNIX_EPOCH);
                if best.as_ref().is_none_or(|(bt, _)| t > *bt) {
                    *best = Some((t, p));
                }
            }
        }
    }
    let mut best = None;
    walk(dir, 3, &mut best);
    best.map(|(_, p)| p)
}
