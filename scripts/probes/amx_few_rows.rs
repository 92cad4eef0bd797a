//! Probe behind the README's note on the IN-biLSTM's recurrent products (built as the
//! crate's example `amx_few_rows`; x86_64 Linux with AMX-BF16 and AVX-512 BF16):
//!
//!     cargo run --release --example amx_few_rows
//!
//! It prints the time of one `m x 64 x 256` product (c += a b, the recurrent step's shape)
//! with a hand-written AMX tile kernel (bf16 inputs, f32 accumulation), with and without the
//! tile configuration per call, against the f32 4-row AVX-512 kernel the fast path uses;
//! checks the AMX result against an f64 sum of the same bf16 inputs; at 4 rows, times the
//! same product with both operands split into two bf16 parts (`x = hi + lo`, three tile
//! products `hi hi + lo hi + hi lo`, the rounding close to f32's) and checks it and the f32
//! kernel against an f64 product of the f32 inputs; and compares the
//! throughput of VDPBF16PS with that of FMA in a loop of 12 independent accumulators.
use std::arch::asm;
use std::arch::x86_64::*;
use std::time::Instant;

#[repr(C, align(64))]
struct Cfg([u8; 64]);

/// Palette 1: tiles 0-3 C (m rows x 16 f32), 4-5 A (m rows x 32 bf16), 6-7 B (16 pair rows).
fn cfg(m: usize) -> Cfg {
    let mut c = [0u8; 64];
    c[0] = 1;
    for t in 0..8 {
        let rows = if t <= 5 { m as u8 } else { 16 };
        c[16 + 2 * t..16 + 2 * t + 2].copy_from_slice(&64u16.to_le_bytes());
        c[48 + t] = rows;
    }
    Cfg(c)
}

/// `c (m x n, row stride ldc) += a (m x 64 bf16) b` with `b` in pair layout `[32][n][2]`.
unsafe fn amx<const CONFIGURE: bool>(
    m: usize,
    n: usize,
    a: &[u16],
    bv: &[u16],
    c: &mut [f32],
    ldc: usize,
) {
    assert!(
        m <= 16
            && n.is_multiple_of(64)
            && a.len() >= m * 64
            && bv.len() >= 64 * n
            && c.len() >= (m - 1) * ldc + n
    );
    let cf = cfg(m);
    unsafe {
        if CONFIGURE {
            asm!("ldtilecfg [{0}]", in(reg) cf.0.as_ptr());
        }
        let sa = 128usize;
        asm!("tileloadd tmm4, [{p} + {s}*1]", p = in(reg) a.as_ptr(), s = in(reg) sa);
        asm!("tileloadd tmm5, [{p} + {s}*1]", p = in(reg) a.as_ptr().add(32), s = in(reg) sa);
        let (sb, sc) = (n * 4, ldc * 4);
        let mut j = 0;
        while j < n {
            let cp = c.as_mut_ptr().add(j);
            asm!("tileloadd tmm0, [{p} + {s}*1]", p = in(reg) cp, s = in(reg) sc);
            asm!("tileloadd tmm1, [{p} + {s}*1]", p = in(reg) cp.add(16), s = in(reg) sc);
            asm!("tileloadd tmm2, [{p} + {s}*1]", p = in(reg) cp.add(32), s = in(reg) sc);
            asm!("tileloadd tmm3, [{p} + {s}*1]", p = in(reg) cp.add(48), s = in(reg) sc);
            for ks in 0..2 {
                let bp = bv.as_ptr().add(16 * ks * n * 2 + j * 2);
                asm!("tileloadd tmm6, [{p} + {s}*1]", p = in(reg) bp, s = in(reg) sb);
                asm!("tileloadd tmm7, [{p} + {s}*1]", p = in(reg) bp.add(32), s = in(reg) sb);
                if ks == 0 {
                    asm!("tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm1, tmm4, tmm7");
                } else {
                    asm!("tdpbf16ps tmm0, tmm5, tmm6", "tdpbf16ps tmm1, tmm5, tmm7");
                }
                asm!("tileloadd tmm6, [{p} + {s}*1]", p = in(reg) bp.add(64), s = in(reg) sb);
                asm!("tileloadd tmm7, [{p} + {s}*1]", p = in(reg) bp.add(96), s = in(reg) sb);
                if ks == 0 {
                    asm!("tdpbf16ps tmm2, tmm4, tmm6", "tdpbf16ps tmm3, tmm4, tmm7");
                } else {
                    asm!("tdpbf16ps tmm2, tmm5, tmm6", "tdpbf16ps tmm3, tmm5, tmm7");
                }
            }
            asm!("tilestored [{p} + {s}*1], tmm0", p = in(reg) cp, s = in(reg) sc);
            asm!("tilestored [{p} + {s}*1], tmm1", p = in(reg) cp.add(16), s = in(reg) sc);
            asm!("tilestored [{p} + {s}*1], tmm2", p = in(reg) cp.add(32), s = in(reg) sc);
            asm!("tilestored [{p} + {s}*1], tmm3", p = in(reg) cp.add(48), s = in(reg) sc);
            j += 64;
        }
        if CONFIGURE {
            asm!("tilerelease");
        }
    }
}

/// `c (rows as configured, row stride ldc) += ah bh + al bh + ah bl`: both operands split into
/// two bf16 parts (`ah`, `al`: rows x 64; `bh`, `bl`: pair layout `[32][n][2]`).
unsafe fn amx_split(
    n: usize,
    ah: &[u16],
    al: &[u16],
    bh: &[u16],
    bl: &[u16],
    c: &mut [f32],
    ldc: usize,
) {
    unsafe {
        let sa = 128usize;
        let (sb, sc) = (n * 4, ldc * 4);
        let mut j = 0;
        while j < n {
            let cp = c.as_mut_ptr().add(j);
            asm!("tileloadd tmm0, [{p} + {s}*1]", p = in(reg) cp, s = in(reg) sc);
            asm!("tileloadd tmm1, [{p} + {s}*1]", p = in(reg) cp.add(16), s = in(reg) sc);
            asm!("tileloadd tmm2, [{p} + {s}*1]", p = in(reg) cp.add(32), s = in(reg) sc);
            asm!("tileloadd tmm3, [{p} + {s}*1]", p = in(reg) cp.add(48), s = in(reg) sc);
            for ks in 0..2 {
                asm!("tileloadd tmm4, [{p} + {s}*1]", p = in(reg) ah.as_ptr().add(32 * ks), s = in(reg) sa);
                asm!("tileloadd tmm5, [{p} + {s}*1]", p = in(reg) al.as_ptr().add(32 * ks), s = in(reg) sa);
                for half in 0..2 {
                    let off = 16 * ks * n * 2 + j * 2 + 64 * half;
                    let (ph, pl) = (bh.as_ptr().add(off), bl.as_ptr().add(off));
                    asm!("tileloadd tmm6, [{p} + {s}*1]", p = in(reg) ph, s = in(reg) sb);
                    asm!("tileloadd tmm7, [{p} + {s}*1]", p = in(reg) ph.add(32), s = in(reg) sb);
                    if half == 0 {
                        asm!(
                            "tdpbf16ps tmm0, tmm4, tmm6",
                            "tdpbf16ps tmm1, tmm4, tmm7",
                            "tdpbf16ps tmm0, tmm5, tmm6",
                            "tdpbf16ps tmm1, tmm5, tmm7"
                        );
                    } else {
                        asm!(
                            "tdpbf16ps tmm2, tmm4, tmm6",
                            "tdpbf16ps tmm3, tmm4, tmm7",
                            "tdpbf16ps tmm2, tmm5, tmm6",
                            "tdpbf16ps tmm3, tmm5, tmm7"
                        );
                    }
                    asm!("tileloadd tmm6, [{p} + {s}*1]", p = in(reg) pl, s = in(reg) sb);
                    asm!("tileloadd tmm7, [{p} + {s}*1]", p = in(reg) pl.add(32), s = in(reg) sb);
                    if half == 0 {
                        asm!("tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm1, tmm4, tmm7");
                    } else {
                        asm!("tdpbf16ps tmm2, tmm4, tmm6", "tdpbf16ps tmm3, tmm4, tmm7");
                    }
                }
            }
            asm!("tilestored [{p} + {s}*1], tmm0", p = in(reg) cp, s = in(reg) sc);
            asm!("tilestored [{p} + {s}*1], tmm1", p = in(reg) cp.add(16), s = in(reg) sc);
            asm!("tilestored [{p} + {s}*1], tmm2", p = in(reg) cp.add(32), s = in(reg) sc);
            asm!("tilestored [{p} + {s}*1], tmm3", p = in(reg) cp.add(48), s = in(reg) sc);
            j += 64;
        }
    }
}

/// The fast path's f32 kernel for 4 rows (`ops::rows_avx512::<4>`): 64 columns at a time.
#[target_feature(enable = "avx512f")]
unsafe fn rows4(n: usize, k: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    assert!(a.len() >= 4 * k && b.len() >= k * n && c.len() >= 4 * n && n.is_multiple_of(64));
    let mut j = 0;
    unsafe {
        while j < n {
            let mut t = [[_mm512_setzero_ps(); 4]; 4];
            for r in 0..4 {
                for q in 0..4 {
                    t[r][q] = _mm512_loadu_ps(c.as_ptr().add(r * n + j + 16 * q));
                }
            }
            for i in 0..k {
                let br = b.as_ptr().add(i * n + j);
                let w = [
                    _mm512_loadu_ps(br),
                    _mm512_loadu_ps(br.add(16)),
                    _mm512_loadu_ps(br.add(32)),
                    _mm512_loadu_ps(br.add(48)),
                ];
                for r in 0..4 {
                    let x = _mm512_set1_ps(*a.as_ptr().add(r * k + i));
                    for q in 0..4 {
                        t[r][q] = _mm512_fmadd_ps(x, w[q], t[r][q]);
                    }
                }
            }
            for r in 0..4 {
                for q in 0..4 {
                    _mm512_storeu_ps(c.as_mut_ptr().add(r * n + j + 16 * q), t[r][q]);
                }
            }
            j += 64;
        }
    }
}

#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn dots(n: usize) -> f32 {
    let mut a = [_mm512_setzero_ps(); 12];
    let x: __m512bh = unsafe { std::mem::transmute(_mm512_set1_epi32(0x3f80_3f80)) };
    for _ in 0..n {
        for v in a.iter_mut() {
            *v = _mm512_dpbf16_ps(*v, x, x);
        }
    }
    a.iter().map(|v| _mm512_reduce_add_ps(*v)).sum()
}

#[target_feature(enable = "avx512f,fma")]
unsafe fn fmas(n: usize) -> f32 {
    let mut a = [_mm512_setzero_ps(); 12];
    let (x, y) = (_mm512_set1_ps(1.0001), _mm512_set1_ps(0.9999));
    for _ in 0..n {
        for v in a.iter_mut() {
            *v = _mm512_fmadd_ps(x, y, *v);
        }
    }
    a.iter().map(|v| _mm512_reduce_add_ps(*v)).sum()
}

fn bf(x: f32) -> u16 {
    let b = x.to_bits();
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

fn fb(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

fn per_call_us(it: usize, mut f: impl FnMut()) -> f64 {
    let t = Instant::now();
    for _ in 0..it {
        f();
    }
    t.elapsed().as_secs_f64() / it as f64 * 1e6
}

fn main() {
    // arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA): the tile state, as the workbench asks.
    let r: i64;
    unsafe {
        asm!("syscall", inlateout("rax") 158i64 => r, in("rdi") 0x1023i64, in("rsi") 18i64,
             lateout("rcx") _, lateout("r11") _);
    }
    assert_eq!(r, 0, "Linux refused the AMX tile state");
    let (n, k) = (256usize, 64usize);
    let b: Vec<f32> = (0..k * n)
        .map(|i| ((i * 53 % 97) as f32 - 48.0) / 48.0)
        .collect();
    let b16: Vec<u16> = b.iter().map(|&x| bf(x)).collect();
    let mut bv = vec![0u16; k * n];
    for p in 0..k / 2 {
        for i in 0..2 {
            for j in 0..n {
                bv[(p * n + j) * 2 + i] = b16[(2 * p + i) * n + j];
            }
        }
    }
    let it = 200_000;
    for m in [4usize, 8, 16] {
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
            .collect();
        let a16: Vec<u16> = a.iter().map(|&x| bf(x)).collect();
        let mut c = vec![1.0f32; m * n];
        unsafe { amx::<true>(m, n, &a16, &bv, &mut c, n) };
        let mut err = 0.0f64;
        for r in 0..m {
            for j in 0..n {
                let want = 1.0
                    + (0..k)
                        .map(|i| fb(a16[r * k + i]) as f64 * fb(b16[i * n + j]) as f64)
                        .sum::<f64>();
                err = err.max((want - c[r * n + j] as f64).abs());
            }
        }
        let with_cfg = per_call_us(it, || unsafe { amx::<true>(m, n, &a16, &bv, &mut c, n) });
        let cf = cfg(m);
        unsafe { asm!("ldtilecfg [{0}]", in(reg) cf.0.as_ptr()) };
        let without = per_call_us(it, || unsafe { amx::<false>(m, n, &a16, &bv, &mut c, n) });
        unsafe { asm!("tilerelease") };
        print!(
            "{m} x {k} x {n}: AMX {with_cfg:.3} us (configured per call), {without:.3} us (once); max error against f64 {err:.1e}"
        );
        if m == 4 {
            let mut c = vec![0.0f32; m * n];
            let f32_us = per_call_us(it, || unsafe {
                rows4(n, k, std::hint::black_box(&a), &b, &mut c)
            });
            print!("; f32 4-row kernel {f32_us:.3} us");
            // The split parts: hi = bf16(x), lo = bf16(x - hi).
            let lo = |x: f32, h: u16| bf(x - fb(h));
            let al16: Vec<u16> = a.iter().zip(&a16).map(|(&x, &h)| lo(x, h)).collect();
            let mut bl = vec![0u16; k * n];
            for p in 0..k / 2 {
                for i in 0..2 {
                    for j in 0..n {
                        let x = b[(2 * p + i) * n + j];
                        bl[(p * n + j) * 2 + i] = lo(x, b16[(2 * p + i) * n + j]);
                    }
                }
            }
            let cf = cfg(m);
            unsafe { asm!("ldtilecfg [{0}]", in(reg) cf.0.as_ptr()) };
            let mut cs = vec![0.0f32; m * n];
            unsafe { amx_split(n, &a16, &al16, &bv, &bl, &mut cs, n) };
            let mut serr = 0.0f64;
            let mut ferr = 0.0f64;
            let mut scale = 0.0f64;
            let mut cf32 = vec![0.0f32; m * n];
            unsafe { rows4(n, k, &a, &b, &mut cf32) };
            for r in 0..m {
                for j in 0..n {
                    let want: f64 = (0..k)
                        .map(|i| a[r * k + i] as f64 * b[i * n + j] as f64)
                        .sum();
                    let sc: f64 = (0..k)
                        .map(|i| (a[r * k + i] as f64 * b[i * n + j] as f64).abs())
                        .sum();
                    scale = scale.max(sc);
                    serr = serr.max((want - cs[r * n + j] as f64).abs() / sc);
                    ferr = ferr.max((want - cf32[r * n + j] as f64).abs() / sc);
                }
            }
            let split_us = per_call_us(it, || unsafe {
                amx_split(n, &a16, &al16, &bv, &bl, &mut cs, n)
            });
            unsafe { asm!("tilerelease") };
            print!("; split AMX {split_us:.3} us (rel. error {serr:.1e}, f32 kernel {ferr:.1e})");
        }
        println!();
    }
    let reps = 20_000_000;
    let t = Instant::now();
    let s1 = unsafe { fmas(reps) };
    let f = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let s2 = unsafe { dots(reps) };
    let d = t.elapsed().as_secs_f64();
    println!(
        "12 accumulators, {reps} rounds: FMA {f:.3} s, VDPBF16PS {d:.3} s; multiply-adds per second, VDPBF16PS / FMA: {:.2} ({s1:.0} {s2:.0})",
        2.0 * f / d
    );
}
