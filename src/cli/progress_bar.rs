//! Progress events drawn as terminal progress bars (stderr), for the CLI.

use std::sync::mpsc::Receiver;
use std::thread::JoinHandle;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::progress::Event;

/// A second listener of the same events (e.g. a recorder).
pub(crate) type Listener = Box<dyn FnMut(&Event) + Send>;

/// Forwards events to `listener` as well as drawing them.
pub(crate) fn spawn_with(
    rx: Receiver<Event>,
    quiet: bool,
    mut listener: Listener,
) -> JoinHandle<()> {
    let (tx, rx2) = std::sync::mpsc::channel();
    let drawer = spawn(rx2, quiet);
    std::thread::spawn(move || {
        for ev in rx {
            listener(&ev);
            let _ = tx.send(ev);
        }
        drop(tx);
        let _ = drawer.join();
    })
}

/// Draws events from `rx` until the sender is dropped. Returns the drawing thread.
pub fn spawn(rx: Receiver<Event>, quiet: bool) -> JoinHandle<()> {
    use std::io::IsTerminal;
    if !quiet && !std::io::stderr().is_terminal() {
        return spawn_plain(rx);
    }
    std::thread::spawn(move || {
        let target = || {
            if quiet {
                ProgressDrawTarget::hidden()
            } else {
                ProgressDrawTarget::stderr()
            }
        };
        let style =
            ProgressStyle::with_template("{msg:<28} [{bar:30}] {pos}/{len} ({elapsed}, eta {eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> ");
        let mut bar: Option<ProgressBar> = None;
        for ev in rx {
            match ev {
                Event::Stage { label, total } => {
                    if let Some(b) = bar.take() {
                        b.finish();
                    }
                    let b = ProgressBar::with_draw_target(Some(total), target());
                    b.set_style(style.clone());
                    b.set_message(label);
                    bar = Some(b);
                }
                Event::Progress { done, total } => {
                    if let Some(b) = &bar {
                        b.set_length(total);
                        b.set_position(done);
                    }
                }
                Event::Epoch(r) => {
                    let line = epoch_line(&r);
                    match &bar {
                        Some(b) => b.println(line),
                        None if !quiet => eprintln!("{line}"),
                        None => {}
                    }
                }
                Event::Log { line } => match &bar {
                    Some(b) => b.println(line),
                    None if !quiet => eprintln!("{line}"),
                    None => {}
                },
                Event::Finished { summary } => {
                    if let Some(b) = bar.take() {
                        b.finish();
                    }
                    if !quiet {
                        eprintln!("{summary}");
                    }
                }
            }
        }
        if let Some(b) = bar.take() {
            b.finish();
        }
    })
}

fn epoch_line(r: &crate::progress::EpochReport) -> String {
    format!(
        "epoch {:>3}/{}  train {:.5}  val {:.5}  val median rel {:.2} %  {:.0} samples/s  eta {:.0} s",
        r.epoch,
        r.epochs,
        r.train_loss,
        r.val_loss,
        100.0 * r.val_median_rel,
        r.samples_per_s,
        r.eta_s
    )
}

/// Without a terminal (logs, pipes): one line per stage, epoch and log line, no bars.
fn spawn_plain(rx: Receiver<Event>) -> JoinHandle<()> {
    std::thread::spawn(move || {
        for ev in rx {
            match ev {
                Event::Stage { label, total } => eprintln!("{label} ({total})"),
                Event::Progress { .. } => {}
                Event::Epoch(r) => eprintln!("{}", epoch_line(&r)),
                Event::Log { line } => eprintln!("{line}"),
                Event::Finished { summary } => eprintln!("{summary}"),
            }
        }
    })
}
