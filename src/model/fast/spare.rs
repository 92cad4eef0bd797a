//! Spare buffers: the large activation buffers of a finished pass, kept per thread for the
//! next micro-batch's passes, so that they need not zero fresh allocations a product is about
//! to overwrite.

thread_local! {
    /// Buffers of finished passes on this thread, for the next micro-batch's ([`scratch`]).
    static SPARES: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Spare buffers kept per thread: a micro-batch's passes use a few dozen.
const MAX_SPARES: usize = 64;

/// A buffer of `n` values for a caller that overwrites it whole (a product's output, the
/// attention's weights and outputs) before reading it: the smallest spare one that is large
/// enough, its old values left in place (never read), or a new one. A micro-batch's passes
/// would otherwise zero a few MB of fresh allocations that the products then overwrite.
/// A spare that already holds `n` values goes first, if it is at most twice the size of the
/// smallest that fits (one with fewer is topped up with zeros: the micro-batches of a step ask
/// for the same sizes, so after the first the top-ups mostly stop).
pub(crate) fn scratch(n: usize) -> Vec<f32> {
    let spare = SPARES.with(|s| {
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
        Some(mut v) => {
            if v.len() >= n {
                v.truncate(n);
            } else {
                v.resize(n, 0.0);
            }
            v
        }
        None => vec![0.0; n],
    }
}

/// Gives `v` back to this thread's spares (where they are full, in place of the smallest if
/// it is larger; dropped while the thread ends).
pub(crate) fn spare(v: Vec<f32>) {
    if v.capacity() == 0 {
        return;
    }
    let _ = SPARES.try_with(|s| {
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
