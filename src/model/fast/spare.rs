//! Spare buffers: the large activation buffers of a finished pass, kept per thread for the
//! next micro-batch's passes, so that they need not zero fresh allocations a product is about
//! to overwrite.

use std::cell::RefCell;
use std::thread::LocalKey;

use super::bf16::AlignedBf16;

thread_local! {
    /// Buffers of finished passes on this thread, for the next micro-batch's ([`scratch`]).
    static SPARES: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
    /// The same for bf16 operands ([`scratch16`]).
    static SPARES16: RefCell<Vec<AlignedBf16>> = const { RefCell::new(Vec::new()) };
}

/// Spare buffers kept per thread and kind: a micro-batch's passes use a few dozen.
const MAX_SPARES: usize = 64;

/// A buffer kind kept spare.
trait Buffer: Sized + 'static {
    fn capacity(&self) -> usize;
    fn len(&self) -> usize;
    /// `n` values long: cut, or topped up with zeros.
    fn fit(self, n: usize) -> Self;
    fn zeroed(n: usize) -> Self;
    fn pool() -> &'static LocalKey<RefCell<Vec<Self>>>;
}

impl Buffer for Vec<f32> {
    fn capacity(&self) -> usize {
        Vec::capacity(self)
    }
    fn len(&self) -> usize {
        Vec::len(self)
    }
    fn fit(mut self, n: usize) -> Self {
        if self.len() >= n {
            self.truncate(n);
        } else {
            self.resize(n, 0.0);
        }
        self
    }
    fn zeroed(n: usize) -> Self {
        vec![0.0; n]
    }
    fn pool() -> &'static LocalKey<RefCell<Vec<Self>>> {
        &SPARES
    }
}

impl Buffer for AlignedBf16 {
    fn capacity(&self) -> usize {
        AlignedBf16::capacity(self)
    }
    fn len(&self) -> usize {
        <[u16]>::len(self)
    }
    fn fit(mut self, n: usize) -> Self {
        self.set_len(n);
        self
    }
    fn zeroed(n: usize) -> Self {
        AlignedBf16::zeroed(n)
    }
    fn pool() -> &'static LocalKey<RefCell<Vec<Self>>> {
        &SPARES16
    }
}

/// A buffer of `n` values for a caller that overwrites it whole (a product's output, the
/// attention's weights and outputs) before reading it: the smallest spare one that is large
/// enough, its old values left in place (never read), or a new one. A micro-batch's passes
/// would otherwise zero a few MB of fresh allocations that the products then overwrite.
/// A spare that already holds `n` values goes first, if it is at most twice the size of the
/// smallest that fits (one with fewer is topped up with zeros: the micro-batches of a step ask
/// for the same sizes, so after the first the top-ups mostly stop).
pub(crate) fn scratch(n: usize) -> Vec<f32> {
    take(n)
}

/// [`scratch`] for bf16 values (the batched attention's operands).
pub(crate) fn scratch16(n: usize) -> AlignedBf16 {
    take(n)
}

/// Gives `v` back to this thread's spares (where they are full, in place of the smallest if
/// it is larger; dropped while the thread ends).
pub(crate) fn spare(v: Vec<f32>) {
    give(v)
}

/// [`spare`] for bf16 values.
pub(crate) fn spare16(v: AlignedBf16) {
    give(v)
}

fn take<B: Buffer>(n: usize) -> B {
    let spare = B::pool().with(|s| {
        let mut s = s.borrow_mut();
        let fits = || (0..s.len()).filter(|&i| s[i].capacity() >= n);
        let smallest = fits().min_by_key(|&i| s[i].capacity())?;
        // One that holds `n` values already, unless it is more than twice as large (a large
        // buffer taken for a small request leaves the next large one a fresh allocation).
        let i = fits()
            .filter(|&i| s[i].len() >= n && s[i].capacity() <= 2 * s[smallest].capacity())
            .min_by_key(|&i| s[i].capacity())
            .unwrap_or(smallest);
        Some(s.swap_remove(i))
    });
    match spare {
        Some(v) => v.fit(n),
        None => B::zeroed(n),
    }
}

fn give<B: Buffer>(v: B) {
    if v.capacity() == 0 {
        return;
    }
    let _ = B::pool().try_with(|s| {
        let mut s = s.borrow_mut();
        if s.len() < MAX_SPARES {
            s.push(v);
            return;
        }
        // Full: it takes the place of the smallest spare, if it is larger.
        if let Some(i) = (0..s.len()).min_by_key(|&i| s[i].capacity())
            && s[i].capacity() < v.capacity()
        {
            s[i] = v;
        }
    });
}
