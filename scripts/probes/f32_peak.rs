//! Probe behind the README's f32 peak of one core on a CPU without AVX-512 (built as the
//! crate's example `f32_peak`; x86_64 with AVX2 and FMA):
//!
//!     cargo build --release --example f32_peak
//!     taskset -c 0 target/release/examples/f32_peak
//!
//! Twelve independent chains of 256-bit fused multiply-adds on registers (no memory
//! traffic): enough chains to cover the FMA latency on both FMA units, so the rate is the
//! most f32 arithmetic one core gives with AVX2 (on the AMD EPYC of the README: 78-92
//! GFLOP/s, in two windows).
use std::arch::x86_64::*;
use std::time::Instant;

#[target_feature(enable = "avx2,fma")]
fn chains(iters: usize) -> f32 {
    let mut acc = [_mm256_set1_ps(0.0); 12];
    let (x, y) = (_mm256_set1_ps(1.000_000_1), _mm256_set1_ps(0.999_999_9));
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, x, y);
        }
    }
    // The sums keep the chains live.
    let mut s = 0.0;
    for a in acc {
        let mut t = [0f32; 8];
        // SAFETY: t holds 8 values.
        unsafe { _mm256_storeu_ps(t.as_mut_ptr(), a) };
        s += t.iter().sum::<f32>();
    }
    s
}

fn main() {
    assert!(
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
        "this probe needs AVX2 and FMA"
    );
    let iters = 50_000_000;
    for _ in 0..5 {
        let t = Instant::now();
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        let s = unsafe { chains(iters) };
        let secs = t.elapsed().as_secs_f64();
        // 12 chains x 8 lanes x 2 FLOP per iteration.
        let gflops = (iters * 12 * 16) as f64 / secs / 1e9;
        println!("{gflops:.1} GFLOP/s on one core (checksum {s:e})");
    }
}
