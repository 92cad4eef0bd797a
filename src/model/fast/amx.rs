//! Few-row products on the AMX tiles, for products repeated many times over the same weights:
//! an LSTM's recurrent steps (`h W_hh`), 1-16 rows each (more rows run in blocks of 16), in
//! inference. (Training keeps the recurrence in f32: trained with it on the tiles, forward
//! and backward `dz W_hh^T`, the IN-biLSTM ended 0.9 points worse at convergence. The
//! transposed layout that the backward read stays, tested; no product reads it now.)
//!
//! oneDNN pays microseconds of set-up per call, which the recurrent steps' 4 x 64 x 256
//! products (0.07 MFLOP) cannot carry: in training they stayed on the f32 four-row kernel
//! (1.18-1.34 us each). Here the weights wait in the tiles' pair layout ([`Pairs`], made on
//! first use after each optimiser step), the rows are rounded to bf16 per call, and
//! TDPBF16PS accumulates in f32: 0.26-0.40 us a product (`scripts/probes/amx_few_rows.rs`).
//!
//! The kernel is written with `asm!` (Rust's AMX intrinsics are nightly-only). Tiles 0-3 hold
//! 64 output columns (m rows of 16 f32), tiles 4-5 the rows' 32-value chunks, tiles 6-7 the
//! weights' 16 pair rows of 16 columns. A thread loads the tile configuration when the rows
//! per block change, and again after each oneDNN product (which loads its own and may release
//! the tiles: [`tiles_changed`]), so that neither depends on what the other left configured.

use std::cell::{Cell, RefCell};

use super::bf16::{self, AlignedBf16, Bf16Path, Precision};
use super::ops::Start;

/// A `k x n` matrix of bf16 in the pair layout of TDPBF16PS and VDPBF16PS: element
/// `(2p + i, j)` at `(p * n + j) * 2 + i` (`k` even).
#[derive(Clone, PartialEq, Eq, Debug)]
pub struct Pairs {
    k: usize,
    n: usize,
    data: AlignedBf16,
}

impl Pairs {
    /// `op(w)` in pair layout, where `w` is row-major `rows x cols` and `op(w)` is `w`
    /// (`k = rows`, `n = cols`) or, when `transposed`, `w^T` (`k = cols`, `n = rows`).
    /// Panics if `op(w)` has an odd number of rows.
    pub fn of(w: &[f32], rows: usize, cols: usize, transposed: bool) -> Pairs {
        assert!(
            w.len() >= rows * cols,
            "Pairs::of: {rows}x{cols} from {} values",
            w.len()
        );
        let (k, n) = if transposed {
            (cols, rows)
        } else {
            (rows, cols)
        };
        assert!(k.is_multiple_of(2), "Pairs::of: {k} rows do not pair up");
        let mut data = AlignedBf16::zeroed(k * n);
        if transposed {
            // Element (r, j) of w^T is w[j][r]: each of w's rows gives column j's pairs,
            // contiguous in the row.
            for j in 0..n {
                let row = &w[j * cols..(j + 1) * cols];
                for (p, pair) in row.chunks_exact(2).enumerate() {
                    let at = (p * n + j) * 2;
                    data[at] = bf16::to_bf16(pair[0]);
                    data[at + 1] = bf16::to_bf16(pair[1]);
                }
            }
        } else {
            for p in 0..k / 2 {
                let (r0, r1) = (&w[2 * p * cols..][..cols], &w[(2 * p + 1) * cols..][..cols]);
                let dst = &mut data[p * n * 2..(p + 1) * n * 2];
                for (j, d) in dst.chunks_exact_mut(2).enumerate() {
                    d[0] = bf16::to_bf16(r0[j]);
                    d[1] = bf16::to_bf16(r1[j]);
                }
            }
        }
        Pairs { k, n, data }
    }

    /// `(k, n)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.k, self.n)
    }

    /// Element `(r, j)`.
    fn at(&self, r: usize, j: usize) -> u16 {
        self.data[((r / 2) * self.n + j) * 2 + r % 2]
    }

    /// Whether three spot checks (first, middle, last) find `op(w)` still rounding to this
    /// copy: a copy made before the values were written is caught where it is read.
    pub(crate) fn matches(&self, w: &[f32], rows: usize, cols: usize, transposed: bool) -> bool {
        let (k, n) = if transposed {
            (cols, rows)
        } else {
            (rows, cols)
        };
        if (k, n) != (self.k, self.n) || k * n == 0 {
            return (k, n) == (self.k, self.n);
        }
        [(0, 0), (k / 2, n / 2), (k - 1, n - 1)]
            .iter()
            .all(|&(r, j)| {
                let v = if transposed {
                    w[j * cols + r]
                } else {
                    w[r * cols + j]
                };
                bf16::to_bf16(v) == self.at(r, j)
            })
    }
}

/// Whether this thread's product of `m` rows against `k x n` weights runs on the tiles:
/// bf16 precision on the AMX path, `n` a multiple of 64 and `k` of 32 (whole tiles; other
/// shapes take the other products).
pub fn takes(m: usize, n: usize, k: usize) -> bool {
    m > 0
        && n > 0
        && k > 0
        && n.is_multiple_of(64)
        && k.is_multiple_of(32)
        && bf16::current() == Precision::Bf16
        && bf16::path() == Bf16Path::Amx
}

/// Rows per tile.
const TILE_ROWS: usize = 16;

thread_local! {
    /// This thread's rows in bf16 (grown, never shrunk).
    static ROWS: RefCell<AlignedBf16> = RefCell::new(AlignedBf16::default());
    /// The rows of the tile configuration this thread loaded last (0: none, or another's).
    static CONFIGURED: Cell<usize> = const { Cell::new(0) };
}

/// Something else (oneDNN) ran on this thread's tiles: the next block loads its
/// configuration again.
pub(crate) fn tiles_changed() {
    CONFIGURED.with(|c| c.set(0));
}

/// `c (m x n, row stride ldc) = start + a b` with `a` (`m x k`, row stride `lda`) rounded to
/// bf16 and `b` in pair layout, f32 accumulation on the tiles. Only where [`takes`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn product(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &Pairs,
    start: Start,
    c: &mut [f32],
    ldc: usize,
) {
    assert!(takes(m, n, k), "amx::product {m}x{k}x{n}: not on the tiles");
    assert!(
        b.shape() == (k, n),
        "amx::product: weights {:?}, not {k}x{n}",
        b.shape()
    );
    assert!(
        lda >= k && a.len() >= (m - 1) * lda + k,
        "amx::product: rows too short"
    );
    assert!(
        ldc >= n && c.len() >= (m - 1) * ldc + n,
        "amx::product: output too short"
    );
    if let Start::From(s, lds) = start {
        assert!(
            lds >= n && s.len() >= (m - 1) * lds + n,
            "amx::product: start too short"
        );
    }
    ROWS.with(|rows| {
        let mut rows = rows.borrow_mut();
        if rows.len() < m * k {
            *rows = AlignedBf16::zeroed(m * k);
        }
        if lda == k {
            bf16::to_bf16_into(&a[..m * k], &mut rows[..m * k]);
        } else {
            for r in 0..m {
                bf16::to_bf16_into(&a[r * lda..r * lda + k], &mut rows[r * k..(r + 1) * k]);
            }
        }
        let mut r0 = 0;
        while r0 < m {
            let mr = TILE_ROWS.min(m - r0);
            #[cfg(not(target_arch = "x86_64"))]
            unreachable!("the AMX path is x86_64 only");
            let out = c[r0 * ldc..].as_mut_ptr();
            let from = match start {
                Start::Zero => None,
                Start::Output => Some((out as *const f32, ldc)),
                Start::From(s, lds) => Some((s[r0 * lds..].as_ptr(), lds)),
            };
            // SAFETY: the path is AMX (checked by `takes`): the CPU has AMX-BF16 and Linux
            // granted the tile state. The block's rows `r0..r0 + mr` of the bf16 rows
            // (`k` values each), of `b` (`k x n`), of `c` (row stride `ldc >= n`) and of the
            // start (its row stride `>= n`) are in their slices (checked above);
            // `n.is_multiple_of(64)`, `k.is_multiple_of(32)`.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                block(mr, n, k, rows[r0 * k..].as_ptr(), b, from, out, ldc)
            };
            r0 += mr;
        }
    })
}

/// The tile configuration (palette 1): tiles 0-5 of `m` rows, 6-7 of 16, all 64 bytes wide.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

impl TileConfig {
    fn rows(m: usize) -> TileConfig {
        let mut c = [0u8; 64];
        c[0] = 1;
        for t in 0..8 {
            c[16 + 2 * t..18 + 2 * t].copy_from_slice(&64u16.to_le_bytes());
            c[48 + t] = if t <= 5 { m as u8 } else { TILE_ROWS as u8 };
        }
        TileConfig(c)
    }
}

/// `tileloadd tile, [ptr + stride]`.
macro_rules! load {
    ($tile:literal, $ptr:expr, $stride:expr) => {
        asm!(concat!("tileloadd ", $tile, ", [{p} + {s}*1]"), p = in(reg) $ptr, s = in(reg) $stride, options(nostack))
    };
}

/// `tilestored [ptr + stride], tile`.
macro_rules! store {
    ($tile:literal, $ptr:expr, $stride:expr) => {
        asm!(concat!("tilestored [{p} + {s}*1], ", $tile), p = in(reg) $ptr, s = in(reg) $stride, options(nostack))
    };
}

/// One k-chunk of 32 for the 64 columns in tiles 0-3: the rows' chunk into `$a`, the
/// weights' four 16-column tiles through tiles 6 and 7.
macro_rules! chunk {
    ($a:literal, $ap:expr, $sa:expr, $bp:expr, $sb:expr) => {
        load!($a, $ap, $sa);
        load!("tmm6", $bp, $sb);
        load!("tmm7", $bp.add(32), $sb);
        asm!(
            concat!("tdpbf16ps tmm0, ", $a, ", tmm6"),
            concat!("tdpbf16ps tmm1, ", $a, ", tmm7"),
            options(nostack)
        );
        load!("tmm6", $bp.add(64), $sb);
        load!("tmm7", $bp.add(96), $sb);
        asm!(
            concat!("tdpbf16ps tmm2, ", $a, ", tmm6"),
            concat!("tdpbf16ps tmm3, ", $a, ", tmm7"),
            options(nostack)
        );
    };
}

/// `c (m x n) = start + a b` for `m <= 16` bf16 rows `a` (`k` values each, dense) against
/// `b`, `start` the rows at `from` (row stride in values), or zero.
///
/// # Safety
/// The CPU has AMX-BF16 with the tile state granted; `a` holds `m * k` values, `c` and
/// `from` reach `(m - 1) * stride + n` values; `b` is `k x n`; `n.is_multiple_of(64)`,
/// `k.is_multiple_of(32)`, `1 <= m <= 16`.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
unsafe fn block(
    m: usize,
    n: usize,
    k: usize,
    a: *const u16,
    b: &Pairs,
    from: Option<(*const f32, usize)>,
    c: *mut f32,
    ldc: usize,
) {
    use std::arch::asm;
    debug_assert!((1..=TILE_ROWS).contains(&m) && n.is_multiple_of(64) && k.is_multiple_of(32));
    let (sa, sb, sc) = (k * 2, n * 4, ldc * 4);
    let w = b.data.as_ptr();
    // SAFETY (all blocks below): within the bounds the caller guarantees. The rows' chunk
    // `kc` starts at value `32 kc` of each row; the weights' pair rows `16 kc..16 kc + 16`
    // at value `16 kc * 2n`, columns `j..j + 64` at `2j` in each; the output's columns
    // `j..j + 64` of each of the `m` rows, and the same of the start's.
    unsafe {
        if CONFIGURED.with(|c| c.replace(m)) != m {
            let cfg = TileConfig::rows(m);
            asm!("ldtilecfg [{0}]", in(reg) cfg.0.as_ptr(), options(nostack));
        }
        let mut j = 0;
        while j < n {
            let cp = c.add(j);
            if let Some((s, lds)) = from {
                let (sp, ss) = (s.add(j), lds * 4);
                load!("tmm0", sp, ss);
                load!("tmm1", sp.add(16), ss);
                load!("tmm2", sp.add(32), ss);
                load!("tmm3", sp.add(48), ss);
            } else {
                asm!(
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    options(nostack)
                );
            }
            let mut kc = 0;
            while kc < k / 32 {
                let bp = w.add(16 * kc * 2 * n + 2 * j);
                let ap = a.add(32 * kc);
                // Two registers for the rows' chunks, so that one loads while the other's
                // products run.
                if kc % 2 == 0 {
                    chunk!("tmm4", ap, sa, bp, sb);
                } else {
                    chunk!("tmm5", ap, sa, bp, sb);
                }
                kc += 1;
            }
            store!("tmm0", cp, sc);
            store!("tmm1", cp.add(16), sc);
            store!("tmm2", cp.add(32), sc);
            store!("tmm3", cp.add(48), sc);
            j += 64;
        }
    }
}
