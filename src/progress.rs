//! The one progress-event type every long job reports through.
//!
//! Jobs (generate, train, sweep, plan) never draw: they send [`Event`]s through a
//! [`Reporter`]. The CLI turns them into progress bars, the TUI into gauges and charts, the
//! recorder into Rerun scalars. The reporter also carries a shared cancel flag, so any front
//! end can stop a job cleanly between units of work.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;

use serde::{Deserialize, Serialize};

/// One epoch of training, as every front end shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochReport {
    pub epoch: usize,
    pub epochs: usize,
    /// Optimiser steps so far.
    pub step: u64,
    pub train_loss: f64,
    pub val_loss: f64,
    /// Median relative L3 error on the validation split (fraction, not %).
    pub val_median_rel: f64,
    /// Training samples this epoch went through (the whole set unless the time limit cut
    /// it; 0 in states written before this was recorded).
    #[serde(default)]
    pub samples: usize,
    pub samples_per_s: f64,
    /// Estimated seconds left.
    pub eta_s: f64,
}

/// What a job reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// A new phase of `total` units begins.
    Stage { label: String, total: u64 },
    /// `done` of `total` units of the current phase are finished.
    Progress { done: u64, total: u64 },
    /// A training epoch finished.
    Epoch(EpochReport),
    /// A line for the job's log.
    Log { line: String },
    /// The job finished; `summary` is one line.
    Finished { summary: String },
}

/// Where a job sends its events, and how it learns it should stop.
#[derive(Clone, Default)]
pub struct Reporter {
    tx: Option<mpsc::Sender<Event>>,
    cancel: Arc<AtomicBool>,
}

impl Reporter {
    /// A reporter nobody listens to (tests, library use).
    pub fn silent() -> Reporter {
        Reporter::default()
    }

    /// A reporter and the receiving end of its events.
    pub fn channel() -> (Reporter, mpsc::Receiver<Event>) {
        let (tx, rx) = mpsc::channel();
        (
            Reporter {
                tx: Some(tx),
                cancel: Arc::new(AtomicBool::new(false)),
            },
            rx,
        )
    }

    pub(crate) fn emit(&self, ev: Event) {
        if let Some(tx) = &self.tx {
            // A listener that went away is not the job's problem.
            let _ = tx.send(ev);
        }
    }

    pub(crate) fn stage(&self, label: impl Into<String>, total: u64) {
        self.emit(Event::Stage {
            label: label.into(),
            total,
        });
    }

    pub fn progress(&self, done: u64, total: u64) {
        self.emit(Event::Progress { done, total });
    }

    pub fn log(&self, line: impl Into<String>) {
        self.emit(Event::Log { line: line.into() });
    }

    /// Asks the job to stop at its next check.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
    }

    pub(crate) fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }

    /// The shared flag, e.g. for a Ctrl-C handler.
    pub fn cancel_flag(&self) -> Arc<AtomicBool> {
        self.cancel.clone()
    }
}
