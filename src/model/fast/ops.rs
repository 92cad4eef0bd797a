//! Dense kernels of the fast path: matrix products (the `gemm` crate for large ones, an
//! FMA-vectorised loop for the few-row products of small batches), activations and layer
//! norm, each with its backward pass. Row-major `f32` throughout.

use std::sync::atomic::{AtomicUsize, Ordering};

use gemm::Parallelism;

use crate::par::par2;

/// Threads a large matrix product may use (1: none). Products smaller than
/// [`PARALLEL_MIN_MACS`] always run on the calling thread: handing them off costs more than
/// it saves.
static MATMUL_THREADS: AtomicUsize = AtomicUsize::new(1);
pub(crate) const PARALLEL_MIN_MACS: usize = 1 << 21;

pub fn set_matmul_threads(n: usize) {
    MATMUL_THREADS.store(n.max(1), Ordering::Relaxed);
}

/// What the products cost, for the benchmarks: multiply-adds and the threads' time inside
/// the products, counted only while [`product_counters::start`] has switched them on (one
/// relaxed load per product otherwise).
pub mod product_counters {
    use std::collections::HashMap;
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};
    use std::time::Instant;

    static ON: AtomicBool = AtomicBool::new(false);
    static MACS: AtomicU64 = AtomicU64::new(0);
    static NANOS: AtomicU64 = AtomicU64::new(0);
    /// Calls and nanoseconds per shape, while on.
    static SHAPES: Mutex<Option<HashMap<Shape, (u64, u64)>>> = Mutex::new(None);

    /// A product as the counters group it: its shape and the kernel that ran it.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub struct Shape {
        /// Products in one call (a batched product's batch; 1 otherwise).
        pub batch: usize,
        pub m: usize,
        pub n: usize,
        pub k: usize,
        /// `a` stored transposed (`k x m`).
        pub ta: bool,
        /// `b` stored transposed (`n x k`).
        pub tb: bool,
        /// Added to the output instead of overwriting it.
        pub acc: bool,
        pub kernel: &'static str,
    }

    impl Shape {
        /// A single product's shape.
        pub fn of(m: usize, n: usize, k: usize, ta: bool, tb: bool, acc: bool) -> Shape {
            Shape {
                batch: 1,
                m,
                n,
                k,
                ta,
                tb,
                acc,
                kernel: "",
            }
        }

        pub fn macs(&self) -> u64 {
            (self.batch * self.m * self.n * self.k) as u64
        }

        /// Whether its kernel computes in f32 in a bf16 thread by design (the few-row and
        /// short-sum products, the IN-biLSTM's training recurrence), not for want of a
        /// bf16 unit.
        pub fn runs_in_f32(&self) -> bool {
            matches!(self.kernel, "f32" | "row updates")
        }
    }

    /// `[batch x] (m x k)[^T] (k x n)[^T] [+=], kernel`.
    impl std::fmt::Display for Shape {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            if self.batch > 1 {
                write!(f, "{} x ", self.batch)?;
            }
            let t = |b: bool| if b { "^T" } else { "" };
            write!(
                f,
                "{}x{}{} . {}x{}{}{}, {}",
                self.m,
                self.k,
                t(self.ta),
                self.k,
                self.n,
                t(self.tb),
                if self.acc { " +=" } else { "" },
                self.kernel
            )
        }
    }

    /// What the products of one shape cost between [`start`] and [`stop`].
    #[derive(Debug, Clone, Copy)]
    pub struct ShapeCost {
        pub shape: Shape,
        pub calls: u64,
        /// Thread time inside them.
        pub seconds: f64,
    }

    /// Zeroes the counters and switches them on.
    pub fn start() {
        MACS.store(0, Relaxed);
        NANOS.store(0, Relaxed);
        *SHAPES.lock().unwrap_or_else(|e| e.into_inner()) = Some(HashMap::new());
        ON.store(true, Relaxed);
    }

    /// Switches them off: (multiply-adds, seconds of thread time inside products).
    pub fn stop() -> (u64, f64) {
        ON.store(false, Relaxed);
        (MACS.load(Relaxed), NANOS.load(Relaxed) as f64 * 1e-9)
    }

    /// The products counted between the last [`start`] and [`stop`] by shape and kernel, the
    /// costliest first.
    pub fn by_shape() -> Vec<ShapeCost> {
        let shapes = SHAPES.lock().unwrap_or_else(|e| e.into_inner());
        let mut v: Vec<ShapeCost> = shapes
            .iter()
            .flatten()
            .map(|(shape, &(calls, nanos))| ShapeCost {
                shape: *shape,
                calls,
                seconds: nanos as f64 * 1e-9,
            })
            .collect();
        v.sort_by(|a, b| b.seconds.total_cmp(&a.seconds));
        v
    }

    /// `f`, a product of this shape, counted when the counters are on.
    pub(crate) fn count<R>(shape: Shape, f: impl FnOnce() -> R) -> R {
        if !ON.load(Relaxed) {
            return f();
        }
        let t = Instant::now();
        let r = f();
        let nanos = t.elapsed().as_nanos() as u64;
        NANOS.fetch_add(nanos, Relaxed);
        MACS.fetch_add(shape.macs(), Relaxed);
        if let Some(m) = SHAPES.lock().unwrap_or_else(|e| e.into_inner()).as_mut() {
            let e = m.entry(shape).or_default();
            e.0 += 1;
            e.1 += nanos;
        }
        r
    }
}

/// `c (m x n, row stride ldc) = [c +] op(a) op(b)` where `op(a)` is `m x k` and `op(b)` is
/// `k x n`; `a` is stored `m x k` with row stride `lda` (or `k x m` if `ta`), `b` likewise.
///
/// In this thread's precision ([`super::bf16::current`]): with bf16, products of at least
/// [`super::bf16::MIN_BF16_MACS`] multiply-adds and more than four rows take bf16 inputs.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    ta: bool,
    b: &[f32],
    ldb: usize,
    tb: bool,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    matmul_packed(m, n, k, a, lda, ta, b, ldb, tb, None, c, ldc, acc)
}

/// [`matmul`] with `b`'s bf16 copy (`b16`: the whole of `b`, dense, as
/// [`super::FlatParams::pack_bf16`] keeps it) for a bf16 product to read instead of converting
/// `b` again; the same numbers.
#[allow(clippy::too_many_arguments)]
pub fn matmul_packed(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    ta: bool,
    b: &[f32],
    ldb: usize,
    tb: bool,
    b16: Option<&[u16]>,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    product(
        super::bf16::MIN_BF16_MACS,
        m,
        n,
        k,
        a,
        lda,
        ta,
        b,
        ldb,
        tb,
        b16,
        c,
        ldc,
        acc,
    )
}

/// What [`matmul_repeated`] adds its product to.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// Nothing: `c = a op(b)`.
    Zero,
    /// The output's own values: `c += a op(b)`.
    Output,
    /// Another matrix's rows (`m x n`, row stride given): `c = s + a op(b)`. The tiles read
    /// them in the same pass (an LSTM's input part of the gates, at its stride `T 4u`); the
    /// other products copy them into `c` first.
    From(&'a [f32], usize),
}

/// [`matmul_packed`] for a product repeated many times over the same weights (an LSTM's
/// recurrent steps), added to `start`. With `pairs` (`op(b)` in the tiles' pair layout), in a
/// bf16 thread on the AMX path ([`super::amx::takes`]), it runs on the tiles at any number of
/// rows; otherwise in bf16 from [`super::bf16::MIN_BF16_REPEATED_MACS`] multiply-adds on,
/// whether or not the weights' dense copy `b16` is given (so that the copy changes no bits).
#[allow(clippy::too_many_arguments)]
pub fn matmul_repeated(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    tb: bool,
    b16: Option<&[u16]>,
    pairs: Option<&super::amx::Pairs>,
    start: Start,
    c: &mut [f32],
    ldc: usize,
) {
    if let Some(pairs) = pairs.filter(|_| super::amx::takes(m, n, k)) {
        let shape = product_counters::Shape {
            kernel: "own tiles",
            ..product_counters::Shape::of(m, n, k, false, tb, !matches!(start, Start::Zero))
        };
        product_counters::count(shape, || {
            super::amx::product(m, n, k, a, lda, pairs, start, c, ldc)
        });
        return;
    }
    if let Start::From(s, lds) = start {
        for r in 0..m {
            c[r * ldc..r * ldc + n].copy_from_slice(&s[r * lds..r * lds + n]);
        }
    }
    product(
        super::bf16::MIN_BF16_REPEATED_MACS,
        m,
        n,
        k,
        a,
        lda,
        false,
        b,
        ldb,
        tb,
        b16,
        c,
        ldc,
        !matches!(start, Start::Zero),
    )
}

/// The product behind [`matmul_packed`] and [`matmul_repeated`]: in bf16 (in a bf16 thread)
/// from `min_bf16_macs` multiply-adds and five rows on; counted by [`product_counters`].
#[allow(clippy::too_many_arguments)]
fn product(
    min_bf16_macs: usize,
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    ta: bool,
    b: &[f32],
    ldb: usize,
    tb: bool,
    b16: Option<&[u16]>,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    let shape = |kernel| product_counters::Shape {
        kernel,
        ..product_counters::Shape::of(m, n, k, ta, tb, acc)
    };
    let bf16 = super::bf16::current() == super::bf16::Precision::Bf16;
    if bf16 && m > 4 && n > 0 && k > 0 && m * n * k >= min_bf16_macs {
        let kernel = match super::bf16::path() {
            super::bf16::Bf16Path::Amx => "oneDNN AMX",
            super::bf16::Bf16Path::Avx512Bf16 => "VDPBF16PS",
            super::bf16::Bf16Path::F32 => "f32 (no bf16 unit)",
        };
        return product_counters::count(shape(kernel), || {
            super::bf16::matmul(m, n, k, a, lda, ta, b, ldb, tb, b16, c, ldc, acc)
        });
    }
    // A sum over at most four terms (a dense layer's weight gradient from a micro-batch of
    // two context rows, the 3-wide input of the cable's points): row updates, where gemm's
    // set-up would cost more than the arithmetic. bf16 threads only (f32 keeps gemm's
    // order, the reference's).
    if bf16 && k <= SMALL_K && !tb && m > 4 {
        let rows = SmallK {
            m,
            n,
            k,
            a,
            lda,
            ta,
            b,
            ldb,
            c,
            ldc,
            acc,
        };
        return product_counters::count(shape("row updates"), || rows.run());
    }
    // One row against weights kept in bf16: the product reads half the bytes (what bounds a
    // matrix-vector product).
    #[cfg(target_arch = "x86_64")]
    if bf16 && m == 1 {
        // Which one-row kernel this thread's path takes, decided once for the product.
        let dots = super::bf16::one_row_dots();
        if let Some(w) = b16.filter(|w| {
            !ta && !tb
                && ldb == n
                && w.len() == k * n
                && n * k >= one_row_bf16_min(dots)
                && widening_kernel()
        }) {
            return product_counters::count(shape("one row, bf16 weights"), || {
                one_row_bf16(dots, n, k, a, w, c, acc)
            });
        }
    }
    product_counters::count(shape("f32"), || {
        matmul_f32(m, n, k, a, lda, ta, b, ldb, tb, c, ldc, acc)
    })
}

/// The longest sums that [`SmallK`] takes.
const SMALL_K: usize = 4;

/// `c (m x n) = [c +] op(a) b` for `k <= SMALL_K` (b not transposed): each output row the
/// sum of `k` scaled rows of `b`, in the order of `p`.
struct SmallK<'a> {
    m: usize,
    n: usize,
    k: usize,
    a: &'a [f32],
    lda: usize,
    ta: bool,
    b: &'a [f32],
    ldb: usize,
    c: &'a mut [f32],
    ldc: usize,
    acc: bool,
}

impl Elementwise for SmallK<'_> {
    #[inline(always)]
    fn scalar(self) {
        let (n, k) = (self.n, self.k);
        let brows: [&[f32]; SMALL_K] = std::array::from_fn(|p| {
            if p < k {
                &self.b[p * self.ldb..p * self.ldb + n]
            } else {
                &[]
            }
        });
        for i in 0..self.m {
            let row = &mut self.c[i * self.ldc..i * self.ldc + n];
            if !self.acc {
                row.fill(0.0);
            }
            for (p, br) in brows[..k].iter().enumerate() {
                let s = if self.ta {
                    self.a[p * self.lda + i]
                } else {
                    self.a[i * self.lda + p]
                };
                for (c, b) in row.iter_mut().zip(&br[..n]) {
                    *c += s * b;
                }
            }
        }
    }
}

/// The fewest weights for which a one-row product reads their bf16 copy: VDPBF16PS
/// (`dots`: [`super::bf16::one_row_dots`]) gains from [`ONE_ROW_BF16_DOT_MIN`] on; widening the
/// weights to f32 costs as many instructions as the bytes it saves, and gains only where the
/// f32 weights would not stay in L2 ([`ONE_ROW_WIDE_MIN`]).
fn one_row_bf16_min(dots: bool) -> usize {
    if dots {
        ONE_ROW_BF16_DOT_MIN
    } else {
        ONE_ROW_WIDE_MIN
    }
}

/// See [`one_row_bf16_min`] (`dlo bench infer --model jacmlp --precision bf16`).
const ONE_ROW_BF16_DOT_MIN: usize = 1 << 15;

/// `c[..n] = [c +] a[..k] w` with `w` a dense `k x n` bf16 matrix, split by columns with the
/// helper thread when splitting is on (as the f32 one-row product is): VDPBF16PS with the
/// row rounded to bf16 where `dots` (the thread's bf16 path has it,
/// [`super::bf16::one_row_dots`]), otherwise the weights widened to f32 against the f32 row.
#[cfg(target_arch = "x86_64")]
fn one_row_bf16(dots: bool, n: usize, k: usize, a: &[f32], w: &[u16], c: &mut [f32], acc: bool) {
    // A block of `cols` of the columns of `w` (row stride n) into `c`.
    let kernel = |cols: usize, w: &[u16], c: &mut [f32]| {
        if dots {
            super::bf16::one_row_dot(cols, k, a, w, n, c, acc)
        } else if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            unsafe { one_row_bf16_avx512(cols, k, a, w, n, c, acc) }
        } else {
            // SAFETY: the caller checked `widening_kernel`: without AVX-512F, AVX2 and FMA.
            unsafe { one_row_bf16_avx2(cols, k, a, w, n, c, acc) }
        }
    };
    if n * k >= SPLIT_MIN_MACS && n >= 128 && crate::par::column_split_on() {
        let half = (n / 2).div_ceil(64) * 64;
        let (left, right) = c[..n].split_at_mut(half);
        par2(
            || kernel(half, w, left),
            || kernel(n - half, &w[half..], right),
        );
        return;
    }
    kernel(n, w, c)
}

/// Whether this CPU has a kernel that widens bf16 weights to f32 as it loads them (AVX-512F,
/// or AVX2 with FMA): a one-row product against bf16 weights then reads half the bytes even
/// where the CPU has no bf16 arithmetic, in the same order of summation as the f32 kernels.
pub fn widening_kernel() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            || (std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// [`one_row_bf16_avx512`] for AVX2: 64 columns a step in eight 8-lane sums, each column's
/// sum in the same order (one fused multiply-add per row, from the first), so both give the
/// same bits.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn one_row_bf16_avx2(
    n: usize,
    k: usize,
    a: &[f32],
    b: &[u16],
    ldb: usize,
    c: &mut [f32],
    acc: bool,
) {
    use std::arch::x86_64::*;
    assert!(a.len() >= k && b.len() >= (k - 1) * ldb + n && c.len() >= n);
    let (ap, bp, cp) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
    // 8 bf16 at `p` as 8 f32 (a bf16 is the upper half of its f32).
    #[inline(always)]
    unsafe fn load(p: *const u16) -> __m256 {
        // SAFETY: the caller keeps the 16 bytes at p in range.
        unsafe {
            _mm256_castsi256_ps(_mm256_slli_epi32(
                _mm256_cvtepu16_epi32(_mm_loadu_si128(p as *const __m128i)),
                16,
            ))
        }
    }
    let mut j = 0;
    // SAFETY: j + 64 <= n keeps every load and store inside c and the rows of b.
    unsafe {
        while j + 64 <= n {
            let mut v = [_mm256_setzero_ps(); 8];
            if acc {
                for (q, x) in v.iter_mut().enumerate() {
                    *x = _mm256_loadu_ps(cp.add(j + 8 * q));
                }
            }
            for i in 0..k {
                let x = _mm256_set1_ps(*ap.add(i));
                let br = bp.add(i * ldb + j);
                for (q, acc) in v.iter_mut().enumerate() {
                    *acc = _mm256_fmadd_ps(x, load(br.add(8 * q)), *acc);
                }
            }
            for (q, x) in v.into_iter().enumerate() {
                _mm256_storeu_ps(cp.add(j + 8 * q), x);
            }
            j += 64;
        }
    }
    // The last columns, in the same order of summation.
    one_row_bf16_scalar(j, n, k, a, b, ldb, c, acc);
}

/// Columns `from..n` of the one-row product against bf16 weights (row stride `ldb`), one
/// fused multiply-add per row in order: the sums of the vector kernels' columns.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
fn one_row_bf16_scalar(
    from: usize,
    n: usize,
    k: usize,
    a: &[f32],
    b: &[u16],
    ldb: usize,
    c: &mut [f32],
    acc: bool,
) {
    for col in from..n {
        let mut s = if acc { c[col] } else { 0.0 };
        for i in 0..k {
            s = a[i].mul_add(super::bf16::from_bf16(b[i * ldb + col]), s);
        }
        c[col] = s;
    }
}

/// [`one_row_avx512`] with bf16 weights (row stride `ldb`), widened to f32 as they are
/// loaded.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn one_row_bf16_avx512(
    n: usize,
    k: usize,
    a: &[f32],
    b: &[u16],
    ldb: usize,
    c: &mut [f32],
    acc: bool,
) {
    use std::arch::x86_64::*;
    assert!(a.len() >= k && b.len() >= (k - 1) * ldb + n && c.len() >= n);
    let (ap, bp, cp) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
    // 16 bf16 at `p` as 16 f32 (a bf16 is the upper half of its f32).
    #[inline(always)]
    unsafe fn load(p: *const u16) -> __m512 {
        // SAFETY: the caller keeps the 32 bytes at p in range.
        unsafe {
            _mm512_castsi512_ps(_mm512_slli_epi32(
                _mm512_cvtepu16_epi32(_mm256_loadu_si256(p as *const __m256i)),
                16,
            ))
        }
    }
    let mut j = 0;
    // SAFETY: j + 128 <= n keeps every load and store inside c and the rows of b.
    unsafe {
        while j + 128 <= n {
            let mut v = [_mm512_setzero_ps(); 8];
            if acc {
                for (q, x) in v.iter_mut().enumerate() {
                    *x = _mm512_loadu_ps(cp.add(j + 16 * q));
                }
            }
            for i in 0..k {
                let x = _mm512_set1_ps(*ap.add(i));
                let br = bp.add(i * ldb + j);
                for (q, acc) in v.iter_mut().enumerate() {
                    *acc = _mm512_fmadd_ps(x, load(br.add(16 * q)), *acc);
                }
            }
            for (q, x) in v.into_iter().enumerate() {
                _mm512_storeu_ps(cp.add(j + 16 * q), x);
            }
            j += 128;
        }
    }
    // The last columns, in the same order of summation.
    one_row_bf16_scalar(j, n, k, a, b, ldb, c, acc);
}

/// [`matmul`] in f32, whatever the thread's precision.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_f32(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    ta: bool,
    b: &[f32],
    ldb: usize,
    tb: bool,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !acc {
            for r in 0..m {
                c[r * ldc..r * ldc + n].iter_mut().for_each(|v| *v = 0.0);
            }
        }
        return;
    }
    if m <= 4 && !ta && !tb {
        small_rows(m, n, k, a, lda, b, ldb, c, ldc, acc);
        return;
    }
    // Batch-1 latency (splitting on): a many-row product (a sequence's tokens, a cable's
    // points) gives its lower half of rows to the helper thread.
    if m >= 32 && m * n * k >= SPLIT_MIN_ROW_MACS && crate::par::column_split_on() {
        let top = m / 2;
        let (c_top, c_bottom) = c.split_at_mut(top * ldc);
        let a_bottom = if ta { &a[top..] } else { &a[top * lda..] };
        par2(
            || matmul_local(top, n, k, a, lda, ta, b, ldb, tb, c_top, ldc, acc),
            || {
                matmul_local(
                    m - top,
                    n,
                    k,
                    a_bottom,
                    lda,
                    ta,
                    b,
                    ldb,
                    tb,
                    c_bottom,
                    ldc,
                    acc,
                )
            },
        );
        return;
    }
    matmul_local(m, n, k, a, lda, ta, b, ldb, tb, c, ldc, acc);
}

/// Many-row products at least this large are split by rows when splitting is on.
const SPLIT_MIN_ROW_MACS: usize = 1 << 18;

/// [`matmul`] on this thread (gemm, or the few-row kernel).
#[allow(clippy::too_many_arguments)]
fn matmul_local(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    ta: bool,
    b: &[f32],
    ldb: usize,
    tb: bool,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    if m <= 4 && !ta && !tb {
        small_rows_local(m, n, k, a, lda, b, ldb, c, ldc, acc);
        return;
    }
    let (a_rs, a_cs) = if ta {
        (1isize, lda as isize)
    } else {
        (lda as isize, 1isize)
    };
    let (b_rs, b_cs) = if tb {
        (1isize, ldb as isize)
    } else {
        (ldb as isize, 1isize)
    };
    // Bounds the pointers will touch (checked here so the unsafe call cannot read out of range).
    let a_need = if ta {
        (k - 1) * lda + m
    } else {
        (m - 1) * lda + k
    };
    let b_need = if tb {
        (n - 1) * ldb + k
    } else {
        (k - 1) * ldb + n
    };
    assert!(
        a.len() >= a_need && b.len() >= b_need && c.len() >= (m - 1) * ldc + n,
        "matmul operands too short"
    );
    // SAFETY: the strides and sizes above keep every access inside the three slices.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            ldc as isize,
            acc,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            if acc { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            parallelism(m * n * k),
        );
    }
}

fn parallelism(macs: usize) -> Parallelism {
    let t = MATMUL_THREADS.load(Ordering::Relaxed);
    if t > 1 && macs >= PARALLEL_MIN_MACS {
        Parallelism::Rayon(t)
    } else {
        Parallelism::None
    }
}

/// Few-row product: each output row accumulates scaled rows of `b` (vectorised by the
/// compiler; with AVX2 + FMA where the CPU has them).
#[allow(clippy::too_many_arguments)]
fn small_rows(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    // Batch-1 latency: with column splitting on (see [`crate::par::with_column_split`]) a large product
    // gives the right half of its columns to the helper thread, so each core streams half the
    // weights (from its own L2).
    // One row only: its two halves are disjoint slices.
    if m == 1 && n * k >= SPLIT_MIN_MACS && n >= 128 && crate::par::column_split_on() {
        let half = (n / 2).div_ceil(64) * 64;
        let (left, right) = c[..n].split_at_mut(half);
        par2(
            || small_rows_local(1, half, k, a, lda, b, ldb, left, ldc, acc),
            || small_rows_local(1, n - half, k, a, lda, &b[half..], ldb, right, ldc, acc),
        );
        return;
    }
    small_rows_local(m, n, k, a, lda, b, ldb, c, ldc, acc);
}

/// Products at least this large are split by columns when splitting is on.
const SPLIT_MIN_MACS: usize = 1 << 15;

#[allow(clippy::too_many_arguments)]
fn small_rows_local(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if m == 1
            && n * k >= ONE_ROW_WIDE_MIN
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the function is compiled for.
            unsafe { one_row_avx512(n, k, a, b, ldb, c, acc) };
            return;
        }
        if (2..=4).contains(&m)
            && n >= 64
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the functions are compiled for.
            unsafe {
                match m {
                    2 => rows_avx512::<2>(n, k, a, lda, b, ldb, c, ldc, acc),
                    3 => rows_avx512::<3>(n, k, a, lda, b, ldb, c, ldc, acc),
                    _ => rows_avx512::<4>(n, k, a, lda, b, ldb, c, ldc, acc),
                }
            };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the functions are compiled for.
            unsafe {
                if (2..=4).contains(&m) && n >= 16 {
                    rows_avx2(m, n, k, a, lda, b, ldb, c, ldc, acc)
                } else {
                    small_rows_avx2(m, n, k, a, lda, b, ldb, c, ldc, acc)
                }
            };
            return;
        }
    }
    small_rows_generic(m, n, k, a, lda, b, ldb, c, ldc, acc);
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn small_rows_generic(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    for r in 0..m {
        let row = &mut c[r * ldc..r * ldc + n];
        if !acc {
            row.iter_mut().for_each(|v| *v = 0.0);
        }
        let ar = &a[r * lda..r * lda + k];
        for (i, &x) in ar.iter().enumerate() {
            let br = &b[i * ldb..i * ldb + n];
            for (y, w) in row.iter_mut().zip(br) {
                *y = x.mul_add(*w, *y);
            }
        }
    }
}

/// One-row products with at least this many weights (1 MiB of `f32`, more than a core's L2
/// holds beside the rest of a network: the JacMLP's 4 MB Jacobian head at batch 1) take
/// [`one_row_avx512`]: its 512-byte reads of each row of `b` are twice the AVX2 kernel's
/// (`dlo bench infer --model jacmlp` prints the head's product next to the time to read it).
const ONE_ROW_WIDE_MIN: usize = 1 << 18;

/// `c (+)= a b` for one row `a`: 128 output columns at a time in eight AVX-512 registers
/// while the whole `k` loop runs (each row of `b` is read 512 contiguous bytes at a time);
/// the last fewer than 128 columns go to [`small_rows_avx2`]. Each output still sums over `k`
/// in order with fused multiply-adds, so the numbers are those of [`small_rows_avx2`].
/// `M` (2 to 4) rows at once: each 64-column block of `b` is read once for all of them (the
/// row-by-row kernel reads it `M` times), with `4 M` accumulators; the last fewer than 64
/// columns go to [`small_rows_avx2`]. Each output sums over `k` in order with fused
/// multiply-adds, so the numbers are those of [`small_rows_avx2`] (an LSTM's recurrent step
/// on a micro-batch of 4 samples is such a product, 64 times per direction).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn rows_avx512<const M: usize>(
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    use std::arch::x86_64::*;
    assert!(
        M >= 1
            && a.len() >= (M - 1) * lda + k
            && b.len() >= (k - 1) * ldb + n
            && c.len() >= (M - 1) * ldc + n
    );
    let mut j = 0;
    // SAFETY: j + 64 <= n keeps every load of b's rows and every load and store of c's M
    // rows inside the slices (asserted above); a's reads stay within its M rows of k.
    unsafe {
        while j + 64 <= n {
            let mut t = [[_mm512_setzero_ps(); 4]; M];
            if acc {
                for (r, tr) in t.iter_mut().enumerate() {
                    for (q, v) in tr.iter_mut().enumerate() {
                        *v = _mm512_loadu_ps(c.as_ptr().add(r * ldc + j + 16 * q));
                    }
                }
            }
            for i in 0..k {
                let br = b.as_ptr().add(i * ldb + j);
                let w = [
                    _mm512_loadu_ps(br),
                    _mm512_loadu_ps(br.add(16)),
                    _mm512_loadu_ps(br.add(32)),
                    _mm512_loadu_ps(br.add(48)),
                ];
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
            j += 64;
        }
    }
    if j < n {
        // SAFETY: the caller's CPU has AVX2 and FMA; the tail's columns are in range.
        unsafe { small_rows_avx2(M, n - j, k, a, lda, &b[j..], ldb, &mut c[j..], ldc, acc) };
    }
}

/// [`rows_avx2_block`] for `m` (2 to 4) rows, with the block width that keeps at least eight
/// accumulator chains (the FMA latency) and all of them in the sixteen AVX2 registers: 32,
/// 24 and 16 columns for 2, 3 and 4 rows.
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn rows_avx2(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    // SAFETY: the caller's CPU has AVX2 and FMA.
    unsafe {
        match m {
            2 => rows_avx2_block::<2, 4>(n, k, a, lda, b, ldb, c, ldc, acc),
            3 => rows_avx2_block::<3, 3>(n, k, a, lda, b, ldb, c, ldc, acc),
            4 => rows_avx2_block::<4, 2>(n, k, a, lda, b, ldb, c, ldc, acc),
            _ => small_rows_avx2(m, n, k, a, lda, b, ldb, c, ldc, acc),
        }
    }
}

/// [`rows_avx512`] for AVX2: `M` rows at once, `8 V` output columns a block in `M V`
/// accumulators, so each block of `b` is read once for all rows (the row-by-row kernel reads
/// it `M` times, from L2 where `b` does not fit L1: an LSTM's recurrent weights, 64 kB). The
/// last fewer than `8 V` columns go to [`small_rows_avx2`]. Each output sums over `k` in order
/// with fused multiply-adds, so the numbers are those of [`small_rows_avx2`].
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn rows_avx2_block<const M: usize, const V: usize>(
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    use std::arch::x86_64::*;
    assert!(
        M >= 1
            && a.len() >= (M - 1) * lda + k
            && b.len() >= (k - 1) * ldb + n
            && c.len() >= (M - 1) * ldc + n
    );
    let width = 8 * V;
    let mut j = 0;
    // SAFETY: j + width <= n keeps every load of b's rows and every load and store of c's M
    // rows inside the slices (asserted above); a's reads stay within its M rows of k.
    unsafe {
        while j + width <= n {
            let mut t = [[_mm256_setzero_ps(); V]; M];
            if acc {
                for (r, tr) in t.iter_mut().enumerate() {
                    for (q, v) in tr.iter_mut().enumerate() {
                        *v = _mm256_loadu_ps(c.as_ptr().add(r * ldc + j + 8 * q));
                    }
                }
            }
            for i in 0..k {
                let br = b.as_ptr().add(i * ldb + j);
                let mut w = [_mm256_setzero_ps(); V];
                for (q, wq) in w.iter_mut().enumerate() {
                    *wq = _mm256_loadu_ps(br.add(8 * q));
                }
                for (r, tr) in t.iter_mut().enumerate() {
                    let x = _mm256_set1_ps(*a.as_ptr().add(r * lda + i));
                    for (v, wq) in tr.iter_mut().zip(w) {
                        *v = _mm256_fmadd_ps(x, wq, *v);
                    }
                }
            }
            for (r, tr) in t.iter().enumerate() {
                for (q, v) in tr.iter().enumerate() {
                    _mm256_storeu_ps(c.as_mut_ptr().add(r * ldc + j + 8 * q), *v);
                }
            }
            j += width;
        }
    }
    if j < n {
        // SAFETY: the caller's CPU has AVX2 and FMA; the tail's columns are in range.
        unsafe { small_rows_avx2(M, n - j, k, a, lda, &b[j..], ldb, &mut c[j..], ldc, acc) };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn one_row_avx512(
    n: usize,
    k: usize,
    a: &[f32],
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    acc: bool,
) {
    use std::arch::x86_64::*;
    assert!(a.len() >= k && b.len() >= (k - 1) * ldb + n && c.len() >= n);
    let (ap, bp, cp) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
    let mut j = 0;
    // SAFETY: j + 128 <= n keeps every load and store inside c and the rows of b.
    unsafe {
        while j + 128 <= n {
            let mut v = [_mm512_setzero_ps(); 8];
            if acc {
                for (q, x) in v.iter_mut().enumerate() {
                    *x = _mm512_loadu_ps(cp.add(j + 16 * q));
                }
            }
            let [
                mut c0,
                mut c1,
                mut c2,
                mut c3,
                mut c4,
                mut c5,
                mut c6,
                mut c7,
            ] = v;
            for i in 0..k {
                let x = _mm512_set1_ps(*ap.add(i));
                let br = bp.add(i * ldb + j);
                c0 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br), c0);
                c1 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br.add(16)), c1);
                c2 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br.add(32)), c2);
                c3 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br.add(48)), c3);
                c4 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br.add(64)), c4);
                c5 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br.add(80)), c5);
                c6 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br.add(96)), c6);
                c7 = _mm512_fmadd_ps(x, _mm512_loadu_ps(br.add(112)), c7);
            }
            for (q, x) in [c0, c1, c2, c3, c4, c5, c6, c7].into_iter().enumerate() {
                _mm512_storeu_ps(cp.add(j + 16 * q), x);
            }
            j += 128;
        }
        if j < n {
            // SAFETY: the features are enabled here; the columns j..n of b and c are in range.
            small_rows_avx2(1, n - j, k, a, k, &b[j..], ldb, &mut c[j..], n - j, acc);
        }
    }
}

/// AVX2 + FMA few-row product: 32 output columns at a time are held in four registers while
/// the whole `k` loop runs, so each multiply-add needs one load of `b` (the bound is the
/// bandwidth of streaming `b`, which small batches cannot avoid).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn small_rows_avx2(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) {
    // SAFETY: the bounds are asserted first; see the loop comments.
    unsafe {
        use std::arch::x86_64::*;
        assert!(
            a.len() >= (m - 1) * lda + k
                && b.len() >= (k - 1) * ldb + n
                && c.len() >= (m - 1) * ldc + n
        );
        for r in 0..m {
            let ar = a.as_ptr().add(r * lda);
            let cr = c.as_mut_ptr().add(r * ldc);
            let mut j = 0;
            // 64 columns: eight independent accumulator chains hide the FMA latency (four
            // chains leave the FMA units half idle). Each output still sums over `k` in order,
            // so the result does not depend on the block width.
            // SAFETY: j + 64 <= n keeps every load and store inside row r of c and rows of b.
            while j + 64 <= n {
                let mut acc8 = [_mm256_setzero_ps(); 8];
                if acc {
                    for (q, v) in acc8.iter_mut().enumerate() {
                        *v = _mm256_loadu_ps(cr.add(j + 8 * q));
                    }
                }
                let [
                    mut c0,
                    mut c1,
                    mut c2,
                    mut c3,
                    mut c4,
                    mut c5,
                    mut c6,
                    mut c7,
                ] = acc8;
                for i in 0..k {
                    let x = _mm256_set1_ps(*ar.add(i));
                    let br = b.as_ptr().add(i * ldb + j);
                    c0 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br), c0);
                    c1 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(8)), c1);
                    c2 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(16)), c2);
                    c3 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(24)), c3);
                    c4 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(32)), c4);
                    c5 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(40)), c5);
                    c6 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(48)), c6);
                    c7 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(56)), c7);
                }
                for (q, v) in [c0, c1, c2, c3, c4, c5, c6, c7].into_iter().enumerate() {
                    _mm256_storeu_ps(cr.add(j + 8 * q), v);
                }
                j += 64;
            }
            // SAFETY: j + 32 <= n keeps every load and store inside row r of c and rows of b.
            while j + 32 <= n {
                let (mut c0, mut c1, mut c2, mut c3) = if acc {
                    (
                        _mm256_loadu_ps(cr.add(j)),
                        _mm256_loadu_ps(cr.add(j + 8)),
                        _mm256_loadu_ps(cr.add(j + 16)),
                        _mm256_loadu_ps(cr.add(j + 24)),
                    )
                } else {
                    (
                        _mm256_setzero_ps(),
                        _mm256_setzero_ps(),
                        _mm256_setzero_ps(),
                        _mm256_setzero_ps(),
                    )
                };
                for i in 0..k {
                    let x = _mm256_set1_ps(*ar.add(i));
                    let br = b.as_ptr().add(i * ldb + j);
                    c0 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br), c0);
                    c1 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(8)), c1);
                    c2 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(16)), c2);
                    c3 = _mm256_fmadd_ps(x, _mm256_loadu_ps(br.add(24)), c3);
                }
                _mm256_storeu_ps(cr.add(j), c0);
                _mm256_storeu_ps(cr.add(j + 8), c1);
                _mm256_storeu_ps(cr.add(j + 16), c2);
                _mm256_storeu_ps(cr.add(j + 24), c3);
                j += 32;
            }
            while j + 8 <= n {
                let mut c0 = if acc {
                    _mm256_loadu_ps(cr.add(j))
                } else {
                    _mm256_setzero_ps()
                };
                for i in 0..k {
                    c0 = _mm256_fmadd_ps(
                        _mm256_set1_ps(*ar.add(i)),
                        _mm256_loadu_ps(b.as_ptr().add(i * ldb + j)),
                        c0,
                    );
                }
                _mm256_storeu_ps(cr.add(j), c0);
                j += 8;
            }
            for jj in j..n {
                let mut s = if acc { *cr.add(jj) } else { 0.0 };
                for i in 0..k {
                    s = (*ar.add(i)).mul_add(*b.as_ptr().add(i * ldb + jj), s);
                }
                *cr.add(jj) = s;
            }
        }
    }
}

/// `y[r] += bias` for each of `rows` rows of width `n` (row stride `ld`).
pub(crate) fn add_bias(y: &mut [f32], rows: usize, n: usize, ld: usize, bias: &[f32]) {
    for r in 0..rows {
        for (v, b) in y[r * ld..r * ld + n].iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// `db += column sums of dy` (`rows x n`, row stride `ld`).
pub(crate) fn bias_grad(dy: &[f32], rows: usize, n: usize, ld: usize, db: &mut [f32]) {
    for r in 0..rows {
        for (g, d) in db.iter_mut().zip(&dy[r * ld..r * ld + n]) {
            *g += d;
        }
    }
}

pub(crate) fn tanh_inplace(v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports the features the function is compiled for.
            unsafe { tanh_avx512(v) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports the features the function is compiled for.
            unsafe { tanh_avx2(v) };
            return;
        }
    }
    crate::model::layers::tanh_slice(v);
}

/// The same scalar code 16 lanes wide (no fused operations: the same numbers).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn tanh_avx512(v: &mut [f32]) {
    for x in v.iter_mut() {
        *x = crate::model::layers::tanh_f32(*x);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tanh_avx2(v: &mut [f32]) {
    for x in v.iter_mut() {
        *x = crate::model::layers::tanh_f32(*x);
    }
}

/// `dz = dy * (1 - y^2)` for `y = tanh(z)`, in place on `dy`.
pub(crate) fn tanh_backward(dy: &mut [f32], y: &[f32]) {
    for (d, t) in dy.iter_mut().zip(y) {
        *d *= 1.0 - t * t;
    }
}

pub fn sigmoid(x: f32) -> f32 {
    0.5 * (crate::model::layers::tanh_f32(0.5 * x) + 1.0)
}

/// A loop over elements (an LSTM step's, a layer norm's rows, a softmax's rows), compiled
/// for the widest vector unit the CPU has: the same scalar code, vectorised by the compiler
/// (no reassociation: the numbers are identical on every path).
pub(crate) trait Elementwise: Sized {
    /// The loop; inlined into each compiled version.
    fn scalar(self);

    fn run(self) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports the features the function is compiled for.
                unsafe { on_avx512(self) };
                return;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: the CPU supports the features the function is compiled for.
                unsafe { on_avx2(self) };
                return;
            }
        }
        self.scalar();
    }
}

/// [`Elementwise::scalar`] 16 lanes wide.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn on_avx512<E: Elementwise>(e: E) {
    e.scalar()
}

/// [`Elementwise::scalar`] compiled with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn on_avx2<E: Elementwise>(e: E) {
    e.scalar()
}

/// Layer norm over rows of width `n`: `y = (x - mean) / sqrt(var + eps) * gamma + beta`;
/// keeps the normalised values and the inverse deviations for the backward pass.
///
/// In a bf16 thread the rows' sums run over [`LANES`] interleaved partial sums (a row's two
/// sums of 64 values in one running sum each wait on every add: 7 % of the Transformer's
/// training); in f32 they keep the reference's order, one running sum.
#[allow(clippy::too_many_arguments)]
pub(crate) fn layer_norm(
    x: &[f32],
    n: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    y: &mut [f32],
    xhat: &mut [f32],
    inv: &mut [f32],
) {
    let rows = LayerNormRows {
        x,
        n,
        gamma,
        beta,
        eps,
        y,
        xhat,
        inv,
    };
    if lanes_wanted() {
        Lanes::<_, true>(rows).run()
    } else {
        Lanes::<_, false>(rows).run()
    }
}

/// Whether this thread's row sums take [`LANES`] partial sums: in bf16.
fn lanes_wanted() -> bool {
    super::bf16::current() == super::bf16::Precision::Bf16
}

/// Partial sums of the row reductions in bf16 threads.
const LANES: usize = 16;

/// A loop whose row sums run over [`LANES`] partial sums (`true`) or one running sum.
struct Lanes<L, const LANES_SUM: bool>(L);

/// A loop with row sums, in either order of summation.
trait RowSums {
    fn rows<const LANES_SUM: bool>(self);
}

impl<L: RowSums, const LANES_SUM: bool> Elementwise for Lanes<L, LANES_SUM> {
    #[inline(always)]
    fn scalar(self) {
        self.0.rows::<LANES_SUM>()
    }
}

/// `sum f(x_0[i], x_1[i], x_2[i])` over the rows' common length: one running sum from `init`
/// (`LANES_SUM` false), or [`LANES`] interleaved partial sums folded pairwise, then the tail.
/// Unused inputs are empty (`f` ignores them).
#[inline(always)]
fn row_sum<const LANES_SUM: bool>(
    n: usize,
    init: f32,
    [a, b, c]: [&[f32]; 3],
    f: impl Fn(f32, f32, f32) -> f32,
) -> f32 {
    let at = |x: &[f32], i: usize| if x.is_empty() { 0.0 } else { x[i] };
    if !LANES_SUM {
        return (0..n).fold(init, |s, i| s + f(at(a, i), at(b, i), at(c, i)));
    }
    let body = n - n % LANES;
    let lanes = |x: &[f32], c0: usize| -> [f32; LANES] {
        if x.is_empty() {
            [0.0; LANES]
        } else {
            x[c0..c0 + LANES].try_into().expect("LANES values")
        }
    };
    let mut acc = [0.0f32; LANES];
    for c0 in (0..body).step_by(LANES) {
        let (xa, xb, xc) = (lanes(a, c0), lanes(b, c0), lanes(c, c0));
        for l in 0..LANES {
            acc[l] += f(xa[l], xb[l], xc[l]);
        }
    }
    let mut w = LANES;
    while w > 1 {
        w /= 2;
        for l in 0..w {
            acc[l] += acc[l + w];
        }
    }
    (body..n).fold(acc[0], |s, i| s + f(at(a, i), at(b, i), at(c, i)))
}

/// The arguments of [`layer_norm`].
struct LayerNormRows<'a> {
    x: &'a [f32],
    n: usize,
    gamma: &'a [f32],
    beta: &'a [f32],
    eps: f32,
    y: &'a mut [f32],
    xhat: &'a mut [f32],
    inv: &'a mut [f32],
}

impl RowSums for LayerNormRows<'_> {
    #[inline(always)]
    fn rows<const LANES_SUM: bool>(self) {
        let n = self.n;
        let (gamma, beta) = (&self.gamma[..n], &self.beta[..n]);
        // `Iterator::sum`'s start, as the reference sums.
        let zero = [0.0f32; 0].iter().sum::<f32>();
        for (r, ((xr, yr), hr)) in self
            .x
            .chunks(n)
            .zip(self.y.chunks_mut(n))
            .zip(self.xhat.chunks_mut(n))
            .enumerate()
        {
            let (xr, yr, hr) = (&xr[..n], &mut yr[..n], &mut hr[..n]);
            let mean = row_sum::<LANES_SUM>(n, zero, [xr, &[], &[]], |x, _, _| x) / n as f32;
            let var =
                row_sum::<LANES_SUM>(n, zero, [xr, &[], &[]], |x, _, _| (x - mean) * (x - mean))
                    / n as f32;
            let s = 1.0 / (var + self.eps).sqrt();
            self.inv[r] = s;
            for i in 0..n {
                hr[i] = (xr[i] - mean) * s;
                yr[i] = hr[i] * gamma[i] + beta[i];
            }
        }
    }
}

/// Backward of [`layer_norm`]: `dx` from `dy`; accumulates `dgamma`, `dbeta` (the row sums as
/// in [`layer_norm`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn layer_norm_backward(
    dy: &[f32],
    xhat: &[f32],
    inv: &[f32],
    n: usize,
    gamma: &[f32],
    dx: &mut [f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    let rows = LayerNormBackRows {
        dy,
        xhat,
        inv,
        n,
        gamma,
        dx,
        dgamma,
        dbeta,
    };
    if lanes_wanted() {
        Lanes::<_, true>(rows).run()
    } else {
        Lanes::<_, false>(rows).run()
    }
}

/// The arguments of [`layer_norm_backward`].
struct LayerNormBackRows<'a> {
    dy: &'a [f32],
    xhat: &'a [f32],
    inv: &'a [f32],
    n: usize,
    gamma: &'a [f32],
    dx: &'a mut [f32],
    dgamma: &'a mut [f32],
    dbeta: &'a mut [f32],
}

impl RowSums for LayerNormBackRows<'_> {
    #[inline(always)]
    fn rows<const LANES_SUM: bool>(self) {
        let n = self.n;
        let (gamma, dgamma, dbeta) = (
            &self.gamma[..n],
            &mut self.dgamma[..n],
            &mut self.dbeta[..n],
        );
        for (r, ((dyr, hr), dxr)) in self
            .dy
            .chunks(n)
            .zip(self.xhat.chunks(n))
            .zip(self.dx.chunks_mut(n))
            .enumerate()
        {
            let (dyr, hr, dxr) = (&dyr[..n], &hr[..n], &mut dxr[..n]);
            let sum_g = row_sum::<LANES_SUM>(n, 0.0, [dyr, gamma, &[]], |d, g, _| d * g);
            let sum_gh = row_sum::<LANES_SUM>(n, 0.0, [dyr, gamma, hr], |d, g, h| d * g * h);
            for i in 0..n {
                dgamma[i] += dyr[i] * hr[i];
                dbeta[i] += dyr[i];
            }
            let (mg, mgh) = (sum_g / n as f32, sum_gh / n as f32);
            for i in 0..n {
                dxr[i] = self.inv[r] * (dyr[i] * gamma[i] - mg - hr[i] * mgh);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// In f32 the layer norm and its backward give the bits of the reference's order (one
    /// running sum per row, as written out here); in a bf16 thread (partial sums) they stay
    /// within a few f32 roundings of them.
    #[test]
    fn layer_norm_keeps_the_reference_order_in_f32_and_its_values_in_bf16() {
        use super::super::bf16::{Precision, with_precision};
        let (rows, n) = (7, 70);
        let val = |i: usize, f: f32| (i as f32 * f).sin() + 0.3;
        let x: Vec<f32> = (0..rows * n).map(|i| val(i, 0.37)).collect();
        let dy: Vec<f32> = (0..rows * n).map(|i| val(i, 0.91)).collect();
        let gamma: Vec<f32> = (0..n).map(|i| 1.0 + val(i, 1.7) * 0.1).collect();
        let beta: Vec<f32> = (0..n).map(|i| val(i, 2.3) * 0.1).collect();
        let run = |p: Precision| {
            with_precision(p, || {
                let (mut y, mut h, mut inv) =
                    (vec![0.0; rows * n], vec![0.0; rows * n], vec![0.0; rows]);
                layer_norm(&x, n, &gamma, &beta, 1e-5, &mut y, &mut h, &mut inv);
                let (mut dx, mut dg, mut db) = (vec![0.0; rows * n], vec![0.0; n], vec![0.0; n]);
                layer_norm_backward(&dy, &h, &inv, n, &gamma, &mut dx, &mut dg, &mut db);
                [y, dx, dg, db]
            })
        };
        // The reference's order.
        let mut want = [
            vec![0.0; rows * n],
            vec![0.0; rows * n],
            vec![0.0; n],
            vec![0.0; n],
        ];
        for r in 0..rows {
            let xr = &x[r * n..(r + 1) * n];
            let mean = xr.iter().sum::<f32>() / n as f32;
            let var = xr.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n as f32;
            let s = 1.0 / (var + 1e-5).sqrt();
            let h: Vec<f32> = xr.iter().map(|v| (v - mean) * s).collect();
            let (mut sg, mut sgh) = (0.0f32, 0.0f32);
            for i in 0..n {
                want[0][r * n + i] = h[i] * gamma[i] + beta[i];
                let g = dy[r * n + i] * gamma[i];
                sg += g;
                sgh += g * h[i];
                want[2][i] += dy[r * n + i] * h[i];
                want[3][i] += dy[r * n + i];
            }
            for i in 0..n {
                want[1][r * n + i] =
                    s * (dy[r * n + i] * gamma[i] - sg / n as f32 - h[i] * (sgh / n as f32));
            }
        }
        assert_eq!(run(Precision::F32), want);
        let lanes = run(Precision::Bf16);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            assert_ne!(lanes, want, "the partial sums did not run");
        }
        for (got, w) in lanes.iter().zip(&want) {
            for (a, b) in got.iter().zip(w) {
                assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} against {b}");
            }
        }
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_few_row_avx2_kernel_gives_the_bits_of_the_row_by_row_one() {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            eprintln!("skipped: no AVX2 here");
            return;
        }
        let val = |i: usize| ((i * 7919 % 1009) as f32 - 504.0) * 1e-3;
        // Whole blocks only, blocks and a tail, fewer columns than a block, a long sum.
        for (m, n, k) in [
            (2, 64, 1),
            (3, 100, 17),
            (4, 256, 64),
            (4, 130, 5),
            (2, 20, 3),
            (3, 256, 256),
            (4, 64, 256),
        ] {
            let (lda, ldb, ldc) = (k + 3, n + 5, n + 7);
            let a: Vec<f32> = (0..m * lda).map(val).collect();
            let b: Vec<f32> = (0..k * ldb).map(|i| val(i + 11)).collect();
            for acc in [false, true] {
                let start: Vec<f32> = (0..m * ldc).map(|i| val(i + 29)).collect();
                let (mut want, mut got) = (start.clone(), start);
                // SAFETY: the CPU has the features (checked above).
                unsafe {
                    small_rows_avx2(m, n, k, &a, lda, &b, ldb, &mut want, ldc, acc);
                    rows_avx2(m, n, k, &a, lda, &b, ldb, &mut got, ldc, acc);
                }
                assert!(
                    want.iter()
                        .zip(&got)
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{m}x{n}x{k} acc {acc}"
                );
            }
        }
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_few_row_avx512_kernel_gives_the_bits_of_the_row_by_row_one() {
        if !(std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            eprintln!("skipped: no AVX-512 here");
            return;
        }
        let val = |i: usize| ((i * 7919 % 1009) as f32 - 504.0) * 1e-3;
        for (m, n, k) in [(2, 64, 1), (3, 100, 17), (4, 256, 64), (4, 130, 5)] {
            let (lda, ldb, ldc) = (k + 3, n + 5, n + 7);
            let a: Vec<f32> = (0..m * lda).map(val).collect();
            let b: Vec<f32> = (0..k * ldb).map(|i| val(i + 11)).collect();
            for acc in [false, true] {
                let start: Vec<f32> = (0..m * ldc).map(|i| val(i + 29)).collect();
                let (mut want, mut got) = (start.clone(), start);
                // SAFETY: the CPU has the features (checked above).
                unsafe {
                    small_rows_avx2(m, n, k, &a, lda, &b, ldb, &mut want, ldc, acc);
                    match m {
                        2 => rows_avx512::<2>(n, k, &a, lda, &b, ldb, &mut got, ldc, acc),
                        3 => rows_avx512::<3>(n, k, &a, lda, &b, ldb, &mut got, ldc, acc),
                        _ => rows_avx512::<4>(n, k, &a, lda, &b, ldb, &mut got, ldc, acc),
                    }
                }
                assert!(
                    want.iter()
                        .zip(&got)
                        .all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{m}x{n}x{k} acc {acc}"
                );
            }
        }
    }

    #[test]
    fn the_product_counters_count_a_product_only_while_on() {
        let (a, b) = (vec![0.5f32; 64 * 16], vec![0.25f32; 16 * 32]);
        let mut c = vec![0.0f32; 64 * 32];
        product_counters::start();
        matmul(64, 32, 16, &a, 16, false, &b, 32, false, &mut c, 32, false);
        matmul(64, 32, 16, &a, 16, false, &b, 32, false, &mut c, 32, true);
        let (macs, secs) = product_counters::stop();
        // Other tests' products may land in the same window: at least this one's.
        assert!(macs >= 2 * 64 * 32 * 16 && secs > 0.0, "{macs} {secs}");
        assert_eq!(c[0], 2.0 * 16.0 * 0.125);
        // Grouped by shape: each of the two once (this thread's precision is f32).
        let shapes = product_counters::by_shape();
        for acc in [false, true] {
            let want = product_counters::Shape {
                kernel: "f32",
                ..product_counters::Shape::of(64, 32, 16, false, false, acc)
            };
            let got = shapes.iter().find(|s| s.shape == want);
            assert!(
                got.is_some_and(|s| s.calls >= 1 && s.seconds > 0.0),
                "{want}: {got:?}"
            );
        }
        assert_eq!(
            product_counters::Shape {
                batch: 16,
                kernel: "oneDNN AMX",
                ..product_counters::Shape::of(64, 64, 64, false, true, true)
            }
            .to_string(),
            "16 x 64x64 . 64x64^T +=, oneDNN AMX"
        );
        // Off: nothing more is counted.
        let before = product_counters::by_shape();
        matmul(64, 32, 16, &a, 16, false, &b, 32, false, &mut c, 32, false);
        let after = product_counters::by_shape();
        let calls = |v: &[product_counters::ShapeCost]| v.iter().map(|s| s.calls).sum::<u64>();
        assert_eq!(calls(&before), calls(&after));
    }

    fn naive(m: usize, n: usize, k: usize, a: &[f32], b: &[f32]) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for l in 0..k {
                    c[i * n + j] += a[i * k + l] * b[l * n + j];
                }
            }
        }
        c
    }

    #[test]
    fn matmul_agrees_with_the_definition_in_every_layout() {
        for (m, n, k) in [(1, 7, 5), (3, 4, 9), (17, 13, 11)] {
            let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
            let want = naive(m, n, k, &a, &b);
            let mut c = vec![0.0; m * n];
            matmul(m, n, k, &a, k, false, &b, n, false, &mut c, n, false);
            assert!(c.iter().zip(&want).all(|(x, y)| (x - y).abs() < 1e-4));
            // Transposed operands: at (k x m) and bt (n x k).
            let at: Vec<f32> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
            let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            let mut c2 = vec![1.0; m * n];
            matmul(m, n, k, &at, m, true, &bt, k, true, &mut c2, n, true);
            assert!(
                c2.iter()
                    .zip(&want)
                    .all(|(x, y)| (x - 1.0 - y).abs() < 1e-4)
            );
        }
    }

    #[test]
    fn the_wide_one_row_kernel_gives_the_numbers_of_the_few_row_kernel() {
        if !(std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            eprintln!("skipped: needs AVX-512 and AVX2 + FMA");
            return;
        }
        // A tail below 128 columns (the AVX2 kernel's 64, 8 and scalar widths) and a row stride
        // wider than the product.
        let (n, k, ldb) = (4032 + 16 + 7, 70, 4100);
        let a: Vec<f32> = (0..k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * ldb).map(|i| (i as f32 * 0.011).cos()).collect();
        for acc in [false, true] {
            let start: Vec<f32> = (0..n).map(|i| (i as f32 * 0.5).sin()).collect();
            let (mut wide, mut few) = (start.clone(), start.clone());
            // SAFETY: the features were checked above.
            unsafe {
                one_row_avx512(n, k, &a, &b, ldb, &mut wide, acc);
                small_rows_avx2(1, n, k, &a, k, &b, ldb, &mut few, n, acc);
            }
            assert!(
                wide.iter()
                    .zip(&few)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "acc = {acc}"
            );
            let want = naive(
                1,
                n,
                k,
                &a,
                &b.chunks(ldb)
                    .flat_map(|r| r[..n].to_vec())
                    .collect::<Vec<_>>(),
            );
            let base = if acc { start.clone() } else { vec![0.0; n] };
            assert!(
                wide.iter()
                    .zip(&want)
                    .zip(&base)
                    .all(|((x, y), s)| (x - s - y).abs() < 1e-3)
            );
        }
    }

    /// One row against bf16 weights, in both kernels, equals the f64 product of the same
    /// rounded inputs to f32 accumulation; VDPBF16PS, which rounds the row too, is within
    /// that rounding's bound of the exact row's product. With and without the helper's
    /// column split, accumulating or not.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn one_row_against_bf16_weights_matches_f64() {
        if !widening_kernel() {
            eprintln!("skipped: no kernel widens bf16 here (AVX-512F, or AVX2 with FMA)");
            return;
        }
        use crate::model::fast::bf16::{Bf16Path, from_bf16, to_bf16, with_path};
        // Odd k (a zero partner for the last row pair) and columns past the last full block.
        for (k, n) in [(300, 2880 + 40), (301, 128 + 32 + 7)] {
            let a: Vec<f32> = (0..k)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
                .collect();
            let w: Vec<u16> = (0..k * n)
                .map(|i| to_bf16(((i * 7919 % 1013) as f32 - 506.0) / 300.0))
                .collect();
            // Exact sums in f64 of a (or a rounded to bf16) times the weights, and of |a w|.
            let sums = |round: bool| -> Vec<(f64, f64)> {
                (0..n)
                    .map(|j| {
                        (0..k).fold((0.0, 0.0), |(s, abs), i| {
                            let x = if round {
                                from_bf16(to_bf16(a[i]))
                            } else {
                                a[i]
                            };
                            let t = x as f64 * from_bf16(w[i * n + j]) as f64;
                            (s + t, abs + t.abs())
                        })
                    })
                    .collect()
            };
            let (exact, rounded) = (sums(false), sums(true));
            let f32_sum = k as f64 * f32::EPSILON as f64;
            // Widened weights against the f32 row (the f32 path's kernel): f32 rounding only.
            // VDPBF16PS (where the CPU has it): the row's rounding to bf16 (2^-8 relative per
            // term) against the exact row, f32 rounding against the rounded one.
            let mut kernels = vec![(Bf16Path::F32, false)];
            if crate::model::fast::bf16::cpu::avx512_bf16() {
                kernels.push((Bf16Path::Amx, true));
            }
            for (path, dots) in kernels {
                with_path(path, || {
                    assert_eq!(crate::model::fast::bf16::one_row_dots(), dots);
                    for split in [false, true] {
                        for acc in [false, true] {
                            let mut c = vec![if acc { 1.0 } else { 0.0 }; n];
                            if split {
                                crate::par::with_column_split(|| {
                                    one_row_bf16(dots, n, k, &a, &w, &mut c, acc)
                                });
                            } else {
                                one_row_bf16(dots, n, k, &a, &w, &mut c, acc);
                            }
                            let base = if acc { 1.0 } else { 0.0 };
                            for j in 0..n {
                                let got = c[j] as f64 - base;
                                let (e, abs) = exact[j];
                                let tight = if dots { rounded[j].0 } else { e };
                                let f32_bound = 2.0 * f32_sum * abs + 1e-6;
                                assert!(
                                    (got - tight).abs() <= f32_bound,
                                    "{path:?} k {k} col {j}: {got} against {tight}"
                                );
                                if dots {
                                    let bound = abs * 2f64.powi(-8) + f32_bound;
                                    assert!(
                                        (got - e).abs() <= bound,
                                        "k {k} col {j}: {got} against the exact {e} ({bound})"
                                    );
                                }
                            }
                        }
                    }
                });
            }
        }
    }

    /// What the README's account of f32 repeatability across machines rests on: the `gemm`
    /// crate sums each output in blocks, each one chain of fused multiply-adds in order, added
    /// in order; on AVX2 up to 512 terms are one chain. How long the blocks
    /// are depends on the machine (`gemm-common`'s `kernel_params` sizes them from the L1
    /// cache) and on the shape: on the AMD EPYC of the README, 4 032 terms are eight blocks of
    /// 504 in a 256-column product (the JacMLP's head) and blocks of 512 with a last of 448 in
    /// a 64-column one. The test finds the blocks among those two kinds (of any length) and
    /// prints them.
    #[test]
    fn gemm_sums_in_one_chain_up_to_512_terms_and_in_ordered_blocks_beyond() {
        let val = |i: usize| ((i * 7919 % 1009) as f32 - 504.0) * 1e-3;
        // Output (i, j) of a (m x k) b^T (n x k), summed in blocks of `block` terms (the last
        // may be shorter), each one ordered chain from zero, added in order.
        let blocked = |a: &[f32], b: &[f32], k: usize, block: usize, i: usize, j: usize| {
            let mut d = 0f32;
            let mut l0 = 0;
            while l0 < k {
                let s = (l0..(l0 + block).min(k))
                    .fold(0f32, |s, l| a[i * k + l].mul_add(b[j * k + l], s));
                d = if l0 == 0 { s } else { d + s };
                l0 += block;
            }
            d
        };
        // The shapes of the Transformer's attention and of the JacMLP's head.
        for (m, n) in [(64usize, 64usize), (64, 256)] {
            for k in [64, 300, 512, 4032] {
                let a: Vec<f32> = (0..m * k).map(val).collect();
                let b: Vec<f32> = (0..n * k).map(|i| val(i + 5)).collect();
                let mut c = vec![0f32; m * n];
                // `b` transposed, as the JacMLP's backward products read it.
                matmul_f32(m, n, k, &a, k, false, &b, k, true, &mut c, n, false);
                let matches = |block: usize| {
                    (0..m).all(|i| {
                        (0..n).all(|j| {
                            blocked(&a, &b, k, block, i, j).to_bits() == c[i * n + j].to_bits()
                        })
                    })
                };
                // One chain, blocks of a fixed length (a multiple of 64) with a shorter last,
                // or the sum split evenly: whichever this machine's `gemm` takes.
                let found = std::iter::once(k)
                    .chain((64..k).step_by(64))
                    .chain((2..=k.div_ceil(64)).map(|blocks| k.div_ceil(blocks)))
                    .find(|&block| matches(block));
                let block = found.unwrap_or_else(|| panic!("{m}x{n}x{k}: not in ordered blocks"));
                // Up to 512 terms, one chain: measured where `gemm` runs its AVX2 kernels (on
                // AVX-512 machines its blocks may differ; the test then only prints them).
                #[cfg(target_arch = "x86_64")]
                if k <= 512 && !std::arch::is_x86_feature_detected!("avx512f") {
                    assert_eq!(block, k, "{m}x{n}x{k}: not one ordered chain");
                }
                eprintln!("{m}x{n}x{k}: blocks of {block}");
            }
        }
    }

    /// Each kernel that widens bf16 weights as it loads them gives, column by column, the bits
    /// of one fused multiply-add per row in order (the scalar formula of their last columns):
    /// past and inside the 64- and 128-column blocks, at a row stride wider than the columns,
    /// accumulating or not.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_widening_kernels_give_the_bits_of_the_scalar_sum() {
        use crate::model::fast::bf16::{from_bf16, to_bf16};
        type Kernel = unsafe fn(usize, usize, &[f32], &[u16], usize, &mut [f32], bool);
        let mut kernels: Vec<(&str, Kernel)> = Vec::new();
        if std::arch::is_x86_feature_detected!("avx512f") {
            kernels.push(("AVX-512", one_row_bf16_avx512));
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            kernels.push(("AVX2", one_row_bf16_avx2));
        }
        if kernels.is_empty() {
            eprintln!("skipped: no kernel widens bf16 here");
            return;
        }
        for (k, n) in [(1, 64), (17, 200), (256, 4032), (3, 7)] {
            let ldb = n + 9;
            let a: Vec<f32> = (0..k)
                .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
                .collect();
            let w: Vec<u16> = (0..k * ldb)
                .map(|i| to_bf16(((i * 7919 % 1013) as f32 - 506.0) / 300.0))
                .collect();
            for acc in [false, true] {
                let start: Vec<f32> = (0..n).map(|j| (j % 13) as f32 * 0.25 - 1.0).collect();
                let want: Vec<f32> = (0..n)
                    .map(|j| {
                        (0..k).fold(if acc { start[j] } else { 0.0 }, |s, i| {
                            a[i].mul_add(from_bf16(w[i * ldb + j]), s)
                        })
                    })
                    .collect();
                for (name, kernel) in &kernels {
                    let mut c = start.clone();
                    // SAFETY: the CPU has the kernel's features (checked above).
                    unsafe { kernel(n, k, &a, &w, ldb, &mut c, acc) };
                    assert!(
                        c.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits()),
                        "{name} {k}x{n} acc {acc}"
                    );
                }
            }
        }
    }

    #[test]
    fn layer_norm_backward_matches_finite_differences() {
        let n = 6;
        let x: Vec<f32> = (0..2 * n).map(|i| (i as f32 * 0.7).sin() * 2.0).collect();
        let gamma: Vec<f32> = (0..n).map(|i| 0.5 + i as f32 * 0.1).collect();
        let beta = vec![0.1f32; n];
        let w: Vec<f32> = (0..2 * n).map(|i| (i as f32 * 1.3).cos()).collect();
        let f = |x: &[f32]| {
            let (mut y, mut h, mut inv) = (vec![0.0; 2 * n], vec![0.0; 2 * n], vec![0.0; 2]);
            layer_norm(x, n, &gamma, &beta, 1e-3, &mut y, &mut h, &mut inv);
            (
                y.iter().zip(&w).map(|(a, b)| (a * b) as f64).sum::<f64>(),
                h,
                inv,
            )
        };
        let (_, h, inv) = f(&x);
        let mut dx = vec![0.0; 2 * n];
        let (mut dg, mut db) = (vec![0.0; n], vec![0.0; n]);
        layer_norm_backward(&w, &h, &inv, n, &gamma, &mut dx, &mut dg, &mut db);
        for i in 0..2 * n {
            let mut xp = x.clone();
            let mut xm = x.clone();
            xp[i] += 1e-3;
            xm[i] -= 1e-3;
            let fd = (f(&xp).0 - f(&xm).0) / 2e-3;
            assert!((fd - dx[i] as f64).abs() < 1e-3, "{i}: {fd} vs {}", dx[i]);
        }
    }
}
