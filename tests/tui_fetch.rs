//! The TUI's `f` in the Datasets tab fetches the paper's recordings as a job with progress,
//! and the Datasets list marks recorded sets. Its own test binary: it points
//! `DLO_PAPER_DATA_URL` at a loopback server by setting this process's environment, which no
//! other test may read at the same time.

mod common;

use common::screen;

use common::archive::{ALL, Mode, archive, paper_sets, serve};
use dlo::tui::app::{App, Tab};
use dlo::tui::jobs::JobStatus;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

#[test]
fn f_fetches_the_recordings_as_a_job_and_the_list_marks_them() {
    let (url, _) = serve(archive(&paper_sets(), None), Mode::Serve);
    // SAFETY: the only test of this binary, before the job thread that reads it starts.
    unsafe {
        std::env::set_var("DLO_PAPER_DATA_URL", &url);
        // The loopback server is reached directly, whatever proxy the machine names.
        for v in [
            "ALL_PROXY",
            "HTTPS_PROXY",
            "HTTP_PROXY",
            "all_proxy",
            "https_proxy",
            "http_proxy",
        ] {
            std::env::remove_var(v);
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path();
    let mut app = App::new(runs);
    app.on_key(KeyEvent::new(KeyCode::Char('f'), KeyModifiers::NONE));
    assert_eq!(app.tab, Tab::Jobs, "starting a job shows it");
    let start = std::time::Instant::now();
    while app.jobs[0].status == JobStatus::Running {
        app.tick();
        let _ = screen(&app, 100, 30);
        assert!(start.elapsed().as_secs() < 120, "the fetch finishes");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    app.tick();
    let s = screen(&app, 120, 30);
    assert!(s.contains("[done] fetch the paper's recordings"), "{s}");
    for name in ALL {
        assert!(
            runs.join("datasets").join(name).join("meta.json").is_file(),
            "{name}"
        );
    }
    app.on_key(KeyEvent::new(KeyCode::Char('1'), KeyModifiers::NONE));
    while app.scanning() {
        app.take_scan();
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let s = screen(&app, 120, 30);
    assert!(
        s.contains("recorded-braided-50") && s.contains("recorded 3674/1042/1420"),
        "{s}"
    );
}
