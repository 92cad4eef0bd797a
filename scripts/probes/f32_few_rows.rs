//! Probe behind the README's note on the IN-biLSTM's recurrent products in f32 (built as
//! the crate's example `f32_few_rows`; x86_64 with AVX-512F):
//!
//!     cargo build --release --example f32_few_rows
//!     taskset -c 0 target/release/examples/f32_few_rows
//!
//! It times, on one core with warm operands, the f32 few-row kernel of the fast path
//! (`ops::rows_avx512`: `M` rows, `16 W` output columns per block, each block of the weights
//! read once for all rows) at the recurrent steps' two shapes, `4 x 64 x 256` (`h W_hh`) and
//! `4 x 256 x 64` (`dz W_hh^T`), for `M = 4, W = 4` (what training runs, micro-batches of 4)
//! and for more rows per call, which a larger micro-batch would give. Its rates show how
//! close the 4-row kernel is to what f32 arithmetic allows on this core.
use std::arch::x86_64::*;
use std::time::Instant;

#[target_feature(enable = "avx512f,avx2,fma")]
/// `c += a b` for dense row-major `a` (`M x k`), `b` (`k x n`) and `c` (`M x n`).
unsafe fn rows<const M: usize, const W: usize>(
    n: usize,
    k: usize,
    a: &[f32],
    b: &[f32],
    c: &mut [f32],
) {
    let (lda, ldb, ldc) = (k, n, n);
    unsafe {
        let mut j = 0;
        while j + 16 * W <= n {
            let mut t = [[_mm512_setzero_ps(); W]; M];
            for (r, tr) in t.iter_mut().enumerate() {
                for (q, v) in tr.iter_mut().enumerate() {
                    *v = _mm512_loadu_ps(c.as_ptr().add(r * ldc + j + 16 * q));
                }
            }
            for i in 0..k {
                let br = b.as_ptr().add(i * ldb + j);
                let mut w = [_mm512_setzero_ps(); W];
                for (q, x) in w.iter_mut().enumerate() {
                    *x = _mm512_loadu_ps(br.add(16 * q));
                }
                for (r, tr) in t.iter_mut().enumerate() {
                    let x = _mm512_set1_ps(*a.as_ptr().add(r * lda + i));
                    for (v, wq) in tr.iter_mut().zip(w) {
                        *v = _mm512_fmadd_ps(x, wq, *v);
                    }
                }
            }
            for (r, tr) in t.iter().enumerate() {
                for (q, v) in tr.iter().enumerate() {
                    _mm512_storeu_ps(c.as_mut_ptr().add(r * ldc + j + 16 * q), *v);
                }
            }
            j += 16 * W;
        }
    }
}

fn time(it: usize, mut f: impl FnMut()) -> f64 {
    let mut best = f64::MAX;
    for _ in 0..7 {
        let t = Instant::now();
        for _ in 0..it {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() / it as f64);
    }
    best * 1e6
}

fn main() {
    assert!(
        is_x86_feature_detected!("avx512f"),
        "this probe needs AVX-512F (its kernel is the fast path's AVX-512 one)"
    );
    for &(k, n) in &[(64usize, 256usize), (256, 64)] {
        let a: Vec<f32> = (0..16 * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut c = vec![0f32; 16 * n];
        let it = 20000;
        let t44 = time(it, || unsafe { rows::<4, 4>(n, k, &a, &b, &mut c) });
        let t42 = time(it, || unsafe { rows::<4, 2>(n, k, &a, &b, &mut c) });
        let t82 = time(it, || unsafe { rows::<8, 2>(n, k, &a, &b, &mut c) });
        let t63 = time(it, || unsafe { rows::<6, 4>(n, k, &a, &b, &mut c) });
        let t16 = time(it, || unsafe { rows::<16, 1>(n, k, &a, &b, &mut c) });
        let fl = |m: usize, t: f64| 2.0 * (m * n * k) as f64 / t / 1e3;
        println!(
            "k {k} n {n}: M4xW4 {t44:.3} us ({:.0} GF/s); M4xW2 {t42:.3} ({:.0}); M8xW2 {t82:.3} ({:.0}); M6xW4 {t63:.3} ({:.0}); M16xW1 {t16:.3} ({:.0})",
            fl(4, t44),
            fl(4, t42),
            fl(8, t82),
            fl(6, t63),
            fl(16, t16)
        );
    }
}
