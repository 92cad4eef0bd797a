//! The workbench never waits for Slurm: the sweep list, whose Slurm states come from `squeue`
//! and `sacct`, is read on a worker thread. Here both commands are stand-ins that block
//! until the test lets them go; the app keeps answering keys meanwhile and takes the list in
//! when it arrives. (Its own test binary: it puts the stand-ins first on PATH.)

use std::os::unix::fs::PermissionsExt;
use std::time::{Duration, Instant};

use dlo::tui::app::{App, Tab};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

#[test]
fn a_slurm_that_does_not_answer_does_not_block_the_workbench() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let bin = dir.path().join("bin");
    let release = dir.path().join("release");
    std::fs::create_dir_all(&bin).unwrap();
    for tool in ["squeue", "sacct"] {
        let p = bin.join(tool);
        // Gives up after about 30 s, so that a workbench that waited for it fails the test
        // instead of hanging it.
        std::fs::write(&p, format!("#!/bin/sh\ni=0\nwhile [ ! -e '{}' ] && [ $i -lt 600 ]; do sleep 0.05; i=$((i+1)); done\n", release.display())).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    // SAFETY: this binary's only test sets PATH before it starts any thread of its own.
    unsafe {
        std::env::set_var(
            "PATH",
            format!(
                "{}:{}",
                bin.display(),
                std::env::var("PATH").unwrap_or_default()
            ),
        )
    };
    // A sweep submitted to Slurm: its states are asked of squeue and sacct.
    let sweep = runs.join("experiments/sl");
    std::fs::create_dir_all(sweep.join("slurm")).unwrap();
    let spec = dlo::experiment::ExperimentSpec::parse(
        "name = \"sl\"\nkind = \"timing\"\nmodels = [\"mlp\"]\n",
    )
    .unwrap();
    std::fs::write(
        sweep.join("spec.json"),
        serde_json::to_string_pretty(&spec).unwrap(),
    )
    .unwrap();
    std::fs::write(
        sweep.join("slurm/jobs.json"),
        r#"[{"wave": 0, "job_id": "42", "cells": [[0, "timing-mlp"]], "script": "x.sh"}]"#,
    )
    .unwrap();

    let mut app = App::new(&runs);
    assert!(
        app.scanning(),
        "the sweeps are being read off the UI thread"
    );
    // Slurm does not answer: keys still work, and the list is not there yet.
    for _ in 0..20 {
        app.on_key(KeyEvent::new(KeyCode::Tab, KeyModifiers::NONE));
        app.take_scan();
    }
    assert!(app.scanning() && app.experiments.is_empty());
    // Slurm answers: the list comes in.
    std::fs::write(&release, "").unwrap();
    let start = Instant::now();
    while app.scanning() {
        app.take_scan();
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the scan never finished"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(app.experiments.len(), 1);
    assert_eq!(app.experiments[0].name, "sl");
    app.tab = Tab::Experiments;
    assert_eq!(app.selection(), 0);
}
