//! Two-way parallelism for latency: one helper thread per process that spins between jobs,
//! so that the halves of a batch-1 forward pass, of a CEM population or of its feasibility
//! checks run on both cores without the tens of microseconds a thread spawn or a sleeping
//! pool thread costs.
//!
//! - [`with_column_split`] turns splitting on for what it runs (the few-row matrix products
//!   then give half their columns to the helper, [`par2`] uses it).
//! - [`par2`] runs two closures, the second on the helper when splitting is on and the helper
//!   is free, and returns when both are done. It is safe: it borrows like
//!   `std::thread::scope`, and the one unsafe step (handing a borrowed closure to a
//!   `'static` thread) is sound because it never returns, or unwinds, before the helper has
//!   finished with it. `tests` below would catch an early return.
//! - [`HelperAwake`] keeps the helper spinning across gaps (a CEM plan's iterations).
//!
//! Rayon's pool serves the large batched work; this is for the microsecond-scale calls.

use std::sync::atomic::Ordering;

thread_local! {
    static SPLIT: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether this thread is inside [`with_column_split`] (the kernels split their few-row
/// products then).
pub(crate) fn column_split_on() -> bool {
    SPLIT.with(|s| s.get())
}

/// Runs `f` with few-row products on this thread split by columns with a helper thread
/// (one per process, started on first use). Each output is computed by one thread in the
/// same order as without splitting, so the results are identical.
pub(crate) fn with_column_split<R>(f: impl FnOnce() -> R) -> R {
    let before = SPLIT.with(|s| s.replace(true));
    let r = f();
    SPLIT.with(|s| s.set(before));
    r
}

/// Runs `a` here and `b` on the helper thread when splitting is on and the helper is free
/// (otherwise both here, `a` first); returns when both are done.
pub(crate) fn par2(a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
    if !SPLIT.with(|s| s.get()) {
        a();
        b();
        return;
    }
    let mut b = Some(b);
    // The helper computes in the caller's precision, on its path.
    let settings = crate::model::fast::bf16::settings();
    let mut call = || {
        if let Some(f) = b.take() {
            crate::model::fast::bf16::with_settings(settings, f);
        }
    };
    let dynb: &mut (dyn FnMut() + Send) = &mut call;
    // SAFETY: the closure outlives the job: `wait` returns only once the helper has run it
    // (or it was taken back and run here), and `call` lives until the end of this function.
    let ptr: *mut (dyn FnMut() + Send + 'static) =
        unsafe { std::mem::transmute(dynb as *mut (dyn FnMut() + Send)) };
    match helper().post(Work(ptr)) {
        Some(ticket) => {
            // The helper may be running `b` on this frame's data: wait for it even if `a`
            // panics, then go on unwinding.
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(a));
            helper().wait(ticket);
            if let Err(e) = r {
                std::panic::resume_unwind(e);
            }
        }
        None => {
            a();
            call();
        }
    }
}

/// Wakes the helper thread if it sleeps, without giving it work: it spins again for a while,
/// so a split that follows shortly (say after preparing the inputs) finds it awake.
pub(crate) fn nudge_helper() {
    helper().wake.notify_one();
}

/// Keeps the helper thread spinning (not asleep) while it lives, for work that posts to it
/// at short but irregular intervals, such as a CEM plan: the gaps between its model calls
/// and feasibility checks are longer than the helper's idle spin, and waking a sleeping
/// thread can take longer than the split work itself. Guards nest.
pub(crate) struct HelperAwake(());

static HELD: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

impl HelperAwake {
    pub(crate) fn hold() -> HelperAwake {
        HELD.fetch_add(1, Ordering::AcqRel);
        nudge_helper();
        HelperAwake(())
    }
}

impl Drop for HelperAwake {
    fn drop(&mut self) {
        HELD.fetch_sub(1, Ordering::AcqRel);
    }
}

/// What the helper runs: a closure of [`par2`].
#[derive(Clone, Copy)]
struct Work(*mut (dyn FnMut() + Send + 'static));

// SAFETY: the poster keeps the closure alive and untouched until `wait` returns; the closure
// is `Send`.
unsafe impl Send for Work {}

impl Work {
    /// # Safety
    /// The closure must still be borrowed by the poster.
    unsafe fn run(&self) {
        // SAFETY: the caller guarantees the closure is live.
        unsafe { (*self.0)() }
    }
}

struct Helper {
    /// The job and its ticket (the ticket counts posts).
    slot: std::sync::Mutex<(u64, Option<Work>)>,
    wake: std::sync::Condvar,
    posted: std::sync::atomic::AtomicU64,
    done: std::sync::atomic::AtomicU64,
    /// One poster at a time; others compute alone.
    busy: std::sync::atomic::AtomicBool,
    /// The last job panicked (the poster panics in turn instead of waiting forever).
    failed: std::sync::atomic::AtomicBool,
}

fn helper() -> &'static Helper {
    static HELPER: std::sync::OnceLock<&'static Helper> = std::sync::OnceLock::new();
    HELPER.get_or_init(|| {
        let h: &'static Helper = Box::leak(Box::new(Helper {
            slot: std::sync::Mutex::new((0, None)),
            wake: std::sync::Condvar::new(),
            posted: std::sync::atomic::AtomicU64::new(0),
            done: std::sync::atomic::AtomicU64::new(0),
            busy: std::sync::atomic::AtomicBool::new(false),
            failed: std::sync::atomic::AtomicBool::new(false),
        }));
        std::thread::Builder::new()
            .name("dlo-matmul-helper".into())
            .spawn(move || h.run())
            .expect("spawning the matmul helper thread");
        h
    })
}

impl Helper {
    /// Spin iterations of a waiting poster before it yields.
    const SPIN: u32 = 20_000;
    /// How long the idle helper spins before it sleeps: long enough that consecutive layers
    /// of one forward pass (and back-to-back calls) find it awake, short enough that it does
    /// not steal a core from batched work that follows (a pause instruction takes up to
    /// ~150 cycles, so the spin is bounded by time, not by a count).
    const IDLE_SPIN: std::time::Duration = std::time::Duration::from_micros(50);

    fn post(&self, job: Work) -> Option<u64> {
        if self.busy.swap(true, Ordering::Acquire) {
            return None;
        }
        let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        let ticket = slot.0 + 1;
        *slot = (ticket, Some(job));
        self.posted.store(ticket, Ordering::Release);
        drop(slot);
        self.wake.notify_one();
        Some(ticket)
    }

    /// Waits until the job of `ticket` is done; one the helper has not taken yet (asleep, or
    /// not scheduled on a busy machine) is taken back and run here.
    fn wait(&self, ticket: u64) {
        let untaken = {
            let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
            if slot.0 == ticket {
                slot.1.take()
            } else {
                None
            }
        };
        if let Some(j) = untaken {
            // SAFETY: as in `run`: the caller still holds the borrows.
            unsafe { j.run() };
            self.busy.store(false, Ordering::Release);
            return;
        }
        let mut spins = 0u32;
        while self.done.load(Ordering::Acquire) < ticket {
            spins = spins.saturating_add(1);
            if spins < Self::SPIN {
                std::hint::spin_loop()
            } else {
                std::thread::yield_now()
            }
        }
        let failed = self.failed.swap(false, Ordering::AcqRel);
        self.busy.store(false, Ordering::Release);
        assert!(!failed, "work handed to the matmul helper thread panicked");
    }

    fn run(&self) {
        let mut seen = 0u64;
        loop {
            let start = std::time::Instant::now();
            let mut spins = 0u32;
            while self.posted.load(Ordering::Acquire) == seen {
                std::hint::spin_loop();
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(64) && start.elapsed() > Self::IDLE_SPIN {
                    if HELD.load(Ordering::Acquire) == 0 {
                        break;
                    }
                    // Held awake: spin on, but let any other thread that wants this core have it.
                    std::thread::yield_now();
                }
            }
            let job = {
                let mut slot = self.slot.lock().unwrap_or_else(|e| e.into_inner());
                if slot.0 == seen {
                    slot = self.wake.wait(slot).unwrap_or_else(|e| e.into_inner());
                }
                if slot.0 == seen {
                    // Woken without a job (a nudge, or spuriously): spin again.
                    continue;
                }
                seen = slot.0;
                slot.1.take()
            };
            if let Some(j) = job {
                // SAFETY: the poster keeps the closure and what it borrows alive until it
                // sees `done` reach this ticket.
                let run = std::panic::AssertUnwindSafe(|| unsafe { j.run() });
                if std::panic::catch_unwind(run).is_err() {
                    self.failed.store(true, Ordering::Release);
                }
            }
            self.done.store(seen, Ordering::Release);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `par2` returns only when the helper's half is done, even when that half is slow and
    /// writes into the caller's frame: an early return (the misuse its one unsafe step must
    /// never allow) leaves the slot unwritten here.
    #[test]
    fn par2_returns_only_when_both_halves_are_done() {
        for round in 0..20 {
            let mut left = 0usize;
            let mut right = [0usize; 16];
            with_column_split(|| {
                par2(
                    || left = round + 1,
                    || {
                        std::thread::sleep(std::time::Duration::from_millis(2));
                        right.iter_mut().for_each(|v| *v = round + 1);
                    },
                )
            });
            assert_eq!(left, round + 1);
            assert!(right.iter().all(|&v| v == round + 1), "round {round}");
        }
    }

    /// A panic in the caller's half waits for the helper's half before unwinding, and a panic
    /// in the helper's half reaches the caller.
    #[test]
    fn par2_panics_wait_and_propagate() {
        let done = std::sync::atomic::AtomicBool::new(false);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            with_column_split(|| {
                par2(
                    || panic!("left half"),
                    || {
                        std::thread::sleep(std::time::Duration::from_millis(5));
                        done.store(true, Ordering::Release);
                    },
                )
            })
        }));
        assert!(r.is_err());
        assert!(
            done.load(Ordering::Acquire),
            "unwound before the helper finished"
        );
        let r =
            std::panic::catch_unwind(|| with_column_split(|| par2(|| (), || panic!("right half"))));
        assert!(r.is_err());
        // The helper still works after both.
        let mut x = 0;
        with_column_split(|| par2(|| (), || x = 7));
        assert_eq!(x, 7);
    }

    /// Without splitting both halves run here, in order.
    #[test]
    fn par2_without_splitting_runs_in_order() {
        let order = std::sync::Mutex::new(Vec::new());
        par2(
            || order.lock().unwrap().push(1),
            || order.lock().unwrap().push(2),
        );
        assert_eq!(*order.lock().unwrap(), vec![1, 2]);
        assert!(!column_split_on());
    }
}
