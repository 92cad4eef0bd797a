//! The workbench's views rendered into ratatui's TestBackend over a fixture runs folder, key
//! handling, forms, and a job run end to end through the app.

mod common;

use common::screen;

use std::path::Path;

use dlo::tui::app::{App, Mode, Tab};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

fn key(c: KeyCode) -> KeyEvent {
    KeyEvent::new(c, KeyModifiers::NONE)
}

/// A runs folder with one dataset, one checkpoint and one finished sweep.
fn fixture(runs: &Path) {
    let ds = common::tiny_dataset();
    let dst = runs.join("datasets/tiny-set");
    std::fs::create_dir_all(&dst).unwrap();
    for f in ["train.tsv", "val.tsv", "test.tsv", "meta.json"] {
        std::fs::copy(ds.dir.join(f), dst.join(f)).unwrap();
    }
    let mut spec = dlo::train::TrainSpec::paper(
        dst.clone(),
        dlo::model::ModelSpec::paper(dlo::model::ModelKind::Mlp),
        dlo::model::ModelKind::Mlp.paper_representation(),
        dlo::train::Augment::None,
    );
    spec.epochs = 1;
    dlo::train::train(
        &spec,
        &runs.join("checkpoints/mlp-fixture"),
        &dlo::progress::Reporter::silent(),
    )
    .unwrap();
    quick_sweep(
        runs,
        "name = \"timing-fixture\"\nkind = \"timing\"\nmodels = [\"mlp\"]\n",
    );
}

/// Runs the sweep of spec text `spec` in quick mode into `runs` and writes its report, as
/// `dlo sweep run` and the TUI's sweep job do.
fn quick_sweep(runs: &Path, spec: &str) {
    let spec = dlo::experiment::ExperimentSpec::parse(spec).unwrap();
    dlo::experiment::run(
        &spec,
        runs,
        &dlo::experiment::RunOptions {
            jobs: 1,
            quick: true,
        },
        &dlo::progress::Reporter::silent(),
    )
    .unwrap();
    dlo::experiment::report::write(runs, &spec.name).unwrap();
}

#[test]
fn views_render_their_rows_and_keys_work() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path();
    fixture(runs);
    let mut app = App::new(runs);
    // The sweeps arrive from a worker thread.
    while app.scanning() {
        app.take_scan();
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    assert_eq!(app.experiments.len(), 1, "the fixture's sweep is listed");
    let s = screen(&app, 80, 24);
    assert!(s.contains("1 Datasets") && s.contains("4 Jobs"), "{s}");
    assert!(s.contains("tiny-set") && s.contains("256/64/64"), "{s}");
    assert!(
        s.contains("g generate") && s.contains("q quit"),
        "footer: {s}"
    );
    // The statistics arrive from a background thread.
    for _ in 0..100 {
        if screen(&app, 120, 40).contains("real two-wire 50") {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(
        screen(&app, 120, 40).contains("real two-wire 50"),
        "dataset statistics shown: {}",
        screen(&app, 120, 40)
    );

    app.on_key(key(KeyCode::Char('2')));
    assert_eq!(app.tab, Tab::Checkpoints);
    let s = screen(&app, 80, 24);
    assert!(s.contains("mlp-fixture") && s.contains("MLP"), "{s}");
    app.on_key(key(KeyCode::Tab));
    assert_eq!(app.tab, Tab::Experiments);
    let s = screen(&app, 100, 30);
    assert!(
        s.contains("timing-fixture  1/1") && s.contains("done"),
        "{s}"
    );
    app.on_key(key(KeyCode::Tab));
    assert!(screen(&app, 80, 24).contains("No jobs yet"));

    // Forms open, edit and cancel.
    app.on_key(key(KeyCode::Char('1')));
    app.on_key(key(KeyCode::Char('g')));
    assert!(matches!(app.mode, Mode::Form(_)));
    assert!(screen(&app, 80, 24).contains("Generate a dataset"));
    app.on_key(key(KeyCode::Right));
    let Mode::Form(f) = &app.mode else { panic!() };
    assert_eq!(f.fields[0].value, "two-wire-45", "right cycles the preset");
    app.on_key(key(KeyCode::Esc));
    assert_eq!(app.mode, Mode::Normal);
    app.on_key(key(KeyCode::Char('t')));
    let Mode::Form(f) = &app.mode else {
        panic!("train form")
    };
    assert!(f.title.contains("tiny-set"));
    app.on_key(key(KeyCode::Esc));
    app.on_key(key(KeyCode::Char('?')));
    assert!(screen(&app, 80, 24).contains("any key closes this help"));
    app.on_key(key(KeyCode::Char('x')));
    assert_eq!(app.mode, Mode::Normal);
    // Selection moves and stays in range.
    app.on_key(key(KeyCode::Down));
    app.on_key(key(KeyCode::Down));
    assert_eq!(app.selection(), 0, "one dataset: the selection stays on it");
    app.on_key(key(KeyCode::Char('q')));
    assert!(app.quit);
}

#[test]
fn tiny_and_odd_terminals_do_not_panic() {
    let dir = tempfile::tempdir().unwrap();
    let mut app = App::new(dir.path());
    for (w, h) in [(80, 24), (40, 12), (20, 5), (9, 3), (1, 1), (200, 60)] {
        for t in 0..4 {
            app.tab = Tab::ALL[t];
            let _ = screen(&app, w, h);
        }
        app.on_key(key(KeyCode::Char('?')));
        let _ = screen(&app, w, h);
        app.on_key(key(KeyCode::Esc));
    }
    app.tab = Tab::Datasets;
    assert!(screen(&app, 80, 24).contains("Press g to generate"));
}

#[test]
fn a_job_started_from_a_form_runs_and_shows_in_the_jobs_view() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path();
    let mut app = App::new(runs);
    app.on_key(key(KeyCode::Char('g')));
    // scale: the second field; make it tiny.
    app.on_key(key(KeyCode::Down));
    for _ in 0..4 {
        app.on_key(key(KeyCode::Backspace));
    }
    for c in "0.003".chars() {
        app.on_key(key(KeyCode::Char(c)));
    }
    app.on_key(key(KeyCode::Enter));
    assert_eq!(app.tab, Tab::Jobs, "starting a job shows it");
    let start = std::time::Instant::now();
    while app.jobs[0].status == dlo::tui::jobs::JobStatus::Running {
        app.tick();
        let _ = screen(&app, 80, 24);
        assert!(start.elapsed().as_secs() < 120, "generation finishes");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    app.tick();
    let s = screen(&app, 100, 30);
    assert!(s.contains("[done] generate two-wire-50"), "{s}");
    assert!(runs.join("datasets/two-wire-50-x0.003/test.tsv").exists());
    assert!(
        runs.join("jobs").read_dir().unwrap().next().is_some(),
        "the job's log is in runs/jobs"
    );
    app.on_key(key(KeyCode::Char('1')));
    assert!(
        screen(&app, 80, 24).contains("two-wire-50-x0.003"),
        "the list was refreshed"
    );
}

/// The detail panes' tables fit their panes: at 80 x 24 and at 160 x 48 every row of the
/// split statistics, the checkpoint summary and the sweep's cells is whole on one line.
#[test]
fn tables_fit_at_80_and_160_columns() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path();
    fixture(runs);
    let mut app = App::new(runs);
    while app.scanning() {
        app.take_scan();
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    for _ in 0..200 {
        if matches!(app.dataset_view(), Some(Ok(_))) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    let view = app.dataset_view().unwrap().unwrap();
    let train = &view.info.splits[0];
    for (w, h) in [(80, 24), (160, 48)] {
        let s = screen(&app, w, h);
        // The train row: its name, its sample count and its median cable length on one line.
        let med = format!("{:.2}", 100.0 * train.cable_length_m.median);
        let motion = format!("{:.2}", train.motion_cm.median);
        let row = s
            .lines()
            .find(|l| l.contains("│train "))
            .unwrap_or_else(|| panic!("no train row at {w}x{h}:\n{s}"));
        assert!(
            row.contains(&train.samples.to_string()) && row.contains(&med) && row.contains(&motion),
            "train row at {w}x{h}: {row}"
        );
        let paper = s
            .lines()
            .find(|l| l.contains("│paper "))
            .unwrap_or_else(|| panic!("no paper row at {w}x{h}:\n{s}"));
        assert!(paper.contains("6200") && paper.contains("4.45"), "{paper}");
        if w >= 160 {
            // Wide: every percentile, and the cable picture below.
            assert!(paper.contains("1.45") && paper.contains("10.90"), "{paper}");
            assert!(
                s.contains("test sample 1/64") && s.contains("front (y right, z up)"),
                "{s}"
            );
        }
    }
    // Checkpoints: the summary's lines are whole, and the cable picture shows its prediction.
    app.on_key(key(KeyCode::Char('2')));
    for _ in 0..200 {
        if matches!(app.checkpoint_view(), Some(Ok(_))) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    for (w, h) in [(80, 24), (160, 48)] {
        let s = screen(&app, w, h);
        assert!(s.contains("MLP on tiny-set"), "{w}x{h}:\n{s}");
        if h >= 48 {
            assert!(s.contains("test sample 1/64: L3 "), "{s}");
            assert!(s.contains("predicted red"), "{s}");
        }
    }
    app.on_key(key(KeyCode::Char(']')));
    assert_eq!(app.sample, 1);
    assert!(screen(&app, 160, 48).contains("test sample 2/64"));
    app.on_key(key(KeyCode::Char('[')));
    app.on_key(key(KeyCode::Char('[')));
    assert_eq!(app.sample, 0);
    // Every view's footer fits 80 columns.
    for tab in ['1', '2', '3', '4'] {
        app.on_key(key(KeyCode::Char(tab)));
        let s = screen(&app, 80, 24);
        let footer = s.lines().last().unwrap_or("");
        assert!(
            footer.contains("q quit") && footer.contains("v view"),
            "{footer}"
        );
    }
    // A finished baseline sweep shows its main table, the paper beside it.
    quick_sweep(
        runs,
        "name = \"base-fixture\"\nkind = \"baseline\"\nmodels = [\"mlp\"]\naugment = [\"none\", \"zero-motion\"]\nseeds = [0]\n",
    );
    app.on_key(key(KeyCode::Char('r')));
    while app.scanning() {
        app.take_scan();
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    app.on_key(key(KeyCode::Char('3')));
    // Ours and the paper's in full, at 80 columns too.
    for (w, h) in [(80, 24), (160, 48)] {
        let s = screen(&app, w, h);
        let row = s
            .lines()
            .find(|l| l.contains("│MLP "))
            .unwrap_or_else(|| panic!("no main table:\n{s}"));
        assert!(
            row.contains("/19.13") && row.contains("/17.08") && row.contains("(1)"),
            "{w}x{h}: {row}"
        );
    }
    app.on_key(key(KeyCode::Down));
    // Any other finished sweep shows the main table of its report (here the timing sweep's,
    // with the paper's TensorFlow time beside ours), one line per row at both sizes.
    for (w, h) in [(80, 24), (160, 48)] {
        let s = screen(&app, w, h);
        assert!(s.contains("Inference time [ms per call]"), "{w}x{h}:\n{s}");
        let row = s
            .lines()
            .find(|l| l.contains("│MLP "))
            .unwrap_or_else(|| panic!("no timing table at {w}x{h}:\n{s}"));
        assert!(row.contains("(5)"), "{row}");
    }
    // Experiments: the cells as a table, one row each.
    app.on_key(key(KeyCode::Char('3')));
    for (w, h) in [(80, 24), (160, 48)] {
        let s = screen(&app, w, h);
        let row = s
            .lines()
            .find(|l| l.contains("│done "))
            .unwrap_or_else(|| panic!("no done cell at {w}x{h}:\n{s}"));
        assert!(row.contains("timing-mlp") || row.contains("mlp"), "{row}");
    }
}

/// `x` on a checkpoint opens the export form; Enter exports it to ONNX as a job (checked in
/// tract), and the file is where the form said.
#[test]
fn the_export_key_writes_an_onnx_model() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path();
    fixture(runs);
    let mut app = App::new(runs);
    while app.scanning() {
        app.take_scan();
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    app.on_key(key(KeyCode::Char('2')));
    app.on_key(key(KeyCode::Char('x')));
    let s = screen(&app, 80, 24);
    assert!(matches!(app.mode, Mode::Form(_)), "x opens a form:\n{s}");
    assert!(
        s.contains("Export mlp-fixture to ONNX") && s.contains("opset"),
        "{s}"
    );
    app.on_key(key(KeyCode::Enter));
    assert_eq!(app.tab, Tab::Jobs, "the export runs as a job");
    let start = std::time::Instant::now();
    while app.jobs[0].status == dlo::tui::jobs::JobStatus::Running {
        app.tick();
        assert!(start.elapsed().as_secs() < 120, "the export finishes");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    app.tick();
    let s = screen(&app, 120, 30);
    assert!(s.contains("[done] export mlp-fixture"), "{s}");
    let onnx = runs.join("checkpoints/mlp-fixture/model.onnx");
    assert!(onnx.exists());
    // A second export to the same file is refused unless the form says to replace it.
    app.on_key(key(KeyCode::Char('2')));
    app.on_key(key(KeyCode::Char('x')));
    app.on_key(key(KeyCode::Enter));
    let start = std::time::Instant::now();
    while app
        .jobs
        .iter()
        .any(|j| j.status == dlo::tui::jobs::JobStatus::Running)
    {
        app.tick();
        assert!(start.elapsed().as_secs() < 120);
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    app.tick();
    let s = screen(&app, 120, 30);
    assert!(
        s.contains("[failed] export mlp-fixture") && s.contains("exists"),
        "{s}"
    );
}
