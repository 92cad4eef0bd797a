//! The terminal workbench (ratatui + crossterm): browse datasets, checkpoints and
//! experiments; launch and watch jobs. `app.rs` holds the state and keys, `ui.rs` draws it,
//! `forms.rs` builds job specs, `jobs.rs` runs them on worker threads.

pub mod app;
pub mod cable_view;
pub mod forms;
pub mod jobs;
pub mod ui;

use std::path::Path;
use std::time::Duration;

use ratatui::crossterm::event::{self, Event, KeyEventKind};

pub use app::{App, Tab};

/// Runs the workbench until `q` (or Ctrl-C). The terminal is restored on exit and on panic
/// (ratatui's hook); running jobs are cancelled and left resumable.
pub fn run(runs: &Path) -> anyhow::Result<()> {
    let mut terminal = ratatui::init();
    let mut app = App::new(runs);
    let result = (|| -> anyhow::Result<()> {
        let tick = Duration::from_millis(50);
        loop {
            terminal.draw(|f| ui::draw(f, &app))?;
            if event::poll(tick)?
                && let Event::Key(k) = event::read()?
                && k.kind == KeyEventKind::Press
            {
                app.on_key(k);
            }
            app.tick();
            // Other processes (a sweep in another shell, on Slurm) change the runs folder
            // too: its sweeps are read again off this thread.
            app.take_scan();
            if app.quit {
                break;
            }
        }
        Ok(())
    })();
    for j in &app.jobs {
        j.cancel();
    }
    app.close_viewer();
    ratatui::restore();
    result
}
