//! Mixed precision: matrix products with bf16 inputs and f32 accumulation, on the CPU's
//! matrix unit where it has one.
//!
//! [`Precision::Bf16`] turns the fast path's products (`ops::matmul`) of at least
//! [`MIN_BF16_MACS`] multiply-adds into bf16 products: both operands are rounded to bf16
//! (round to nearest even) and multiplied with f32 accumulation. Everything else stays f32:
//! master weights, Adam, the loss, tanh, softmax, layer norm, the LSTM gates, residual sums,
//! and the few-row products of batch-1 inference, which read their weights once and are bound
//! by memory, not arithmetic.
//!
//! The path is chosen at run time, in this order ([`Bf16Path`]):
//! 1. AMX tiles (TDPBF16PS), through oneDNN's `brg:avx512_core_amx_bf16` kernel, when the CPU
//!    reports amx-bf16 and amx-tile, Linux grants the tile state (`arch_prctl`
//!    `ARCH_REQ_XCOMP_PERM`) and `libdnnl.so.2` (Debian's `libdnnl2`) can be loaded;
//! 2. AVX-512 BF16 (VDPBF16PS), a kernel of our own, when the CPU reports avx512bf16;
//! 3. f32: the products stay the f32 ones, and [`describe`] says why.
//!
//! `DLO_BF16_PATH=amx|avx512-bf16|f32` forces a path (a forced path the machine lacks falls
//! to the next one), so that the paths other machines take run here too; [`with_path`] does
//! the same for one thread (tests).

use std::cell::Cell;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

/// The arithmetic of the matrix products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    /// f32 throughout (the exact path, bit for bit the candle reference's arithmetic order
    /// aside).
    #[default]
    F32,
    /// bf16 products with f32 accumulation; everything else f32.
    Bf16,
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            _ => Err(format!("unknown precision {s:?} (f32, bf16)")),
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        })
    }
}

/// Which unit runs the bf16 products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Bf16Path {
    /// AMX tiles through oneDNN.
    Amx,
    /// AVX-512 BF16 dot products (our kernel).
    Avx512Bf16,
    /// No bf16 unit: the f32 products.
    F32,
}

impl Bf16Path {
    pub fn name(self) -> &'static str {
        match self {
            Bf16Path::Amx => "amx",
            Bf16Path::Avx512Bf16 => "avx512-bf16",
            Bf16Path::F32 => "f32",
        }
    }
}

/// Products smaller than this many multiply-adds stay f32 in bf16 mode: converting their
/// operands costs more than the unit saves.
pub(crate) const MIN_BF16_MACS: usize = 1 << 19;

/// The same for a product repeated over the same weights (`ops::matmul_repeated`: an LSTM's
/// recurrent steps), whose weights are converted once per optimiser step: at inference's
/// micro-batches of 16 its 16 x 64 x 256 products (2^18) gain on the tiles (IN-biLSTM at
/// batch 512: 92-93 -> 86-87 ms).
pub(crate) const MIN_BF16_REPEATED_MACS: usize = 1 << 17;

thread_local! {
    static PRECISION: Cell<Precision> = const { Cell::new(Precision::F32) };
    static FORCED: Cell<Option<Bf16Path>> = const { Cell::new(None) };
}

/// The precision of this thread's products.
pub fn current() -> Precision {
    PRECISION.with(|p| p.get())
}

/// Runs `f` with this thread's products in precision `p` (restored afterwards). Worker
/// threads that a product's caller starts take the caller's precision and forced path (its
/// [`settings`] are passed on by the fast path's row splits).
pub fn with_precision<R>(p: Precision, f: impl FnOnce() -> R) -> R {
    let before = PRECISION.with(|c| c.replace(p));
    let out = f();
    PRECISION.with(|c| c.set(before));
    out
}

/// Runs `f` with this thread's bf16 products on `path` (or the next one the machine has).
pub fn with_path<R>(path: Bf16Path, f: impl FnOnce() -> R) -> R {
    let before = FORCED.with(|c| c.replace(Some(path)));
    let out = f();
    FORCED.with(|c| c.set(before));
    out
}

/// A thread's precision and forced path ([`with_precision`], [`with_path`]), for the worker
/// threads it hands work to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settings {
    precision: Precision,
    forced: Option<Bf16Path>,
}

/// This thread's [`Settings`].
pub fn settings() -> Settings {
    Settings {
        precision: current(),
        forced: FORCED.with(|f| f.get()),
    }
}

/// Runs `f` with this thread's products in `s` (a caller's [`settings`]; restored
/// afterwards).
pub fn with_settings<R>(s: Settings, f: impl FnOnce() -> R) -> R {
    let before = FORCED.with(|c| c.replace(s.forced));
    let out = with_precision(s.precision, f);
    FORCED.with(|c| c.set(before));
    out
}

/// What the machine offers, detected once.
struct Capabilities {
    amx: Result<(), String>,
    avx512_bf16: bool,
    forced: Option<Bf16Path>,
}

fn capabilities() -> &'static Capabilities {
    static CAPS: OnceLock<Capabilities> = OnceLock::new();
    CAPS.get_or_init(|| {
        let forced = match std::env::var("DLO_BF16_PATH").as_deref() {
            Ok("amx") => Some(Bf16Path::Amx),
            Ok("avx512-bf16") => Some(Bf16Path::Avx512Bf16),
            Ok("f32") => Some(Bf16Path::F32),
            _ => None,
        };
        Capabilities {
            amx: amx_available(),
            avx512_bf16: cpu::avx512_bf16(),
            forced,
        }
    })
}

fn amx_available() -> Result<(), String> {
    if !cpu::amx_bf16() {
        return Err("the CPU reports no amx-bf16 / amx-tile".into());
    }
    cpu::request_tile_permission()?;
    super::dnnl::library().map(|_| ())
}

/// The path this thread's bf16 products take.
pub fn path() -> Bf16Path {
    let caps = capabilities();
    let wanted = FORCED
        .with(|f| f.get())
        .or(caps.forced)
        .unwrap_or(Bf16Path::Amx);
    let order = [Bf16Path::Amx, Bf16Path::Avx512Bf16, Bf16Path::F32];
    let start = order.iter().position(|p| *p == wanted).unwrap_or(0);
    for p in &order[start..] {
        match p {
            Bf16Path::Amx if caps.amx.is_ok() => return Bf16Path::Amx,
            Bf16Path::Avx512Bf16 if caps.avx512_bf16 => return Bf16Path::Avx512Bf16,
            Bf16Path::F32 => return Bf16Path::F32,
            _ => {}
        }
    }
    Bf16Path::F32
}

/// The vector unit that this CPU's f32 products run on (the widest that the `gemm` crate and
/// our own kernels take).
fn f32_unit() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "AVX-512 FMA";
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return "AVX2 FMA";
        }
        "SSE2, no FMA"
    }
    #[cfg(not(target_arch = "x86_64"))]
    "this CPU's vector unit"
}

/// One line on what runs the products in `precision`, with the reason for any fallback.
pub fn describe(precision: Precision) -> String {
    if precision == Precision::F32 {
        return format!("precision f32: f32 products (gemm, {})", f32_unit());
    }
    let caps = capabilities();
    let why_not_amx = caps
        .amx
        .as_ref()
        .err()
        .map(|e| format!(" (no AMX: {e})"))
        .unwrap_or_default();
    match path() {
        Bf16Path::Amx => format!(
            "precision bf16: bf16 products with f32 accumulation on the AMX tiles (oneDNN {})",
            super::dnnl::library()
                .map(|l| l.version.clone())
                .unwrap_or_default()
        ),
        Bf16Path::Avx512Bf16 => format!(
            "precision bf16: bf16 products with f32 accumulation on AVX-512 BF16 (VDPBF16PS){why_not_amx}"
        ),
        Bf16Path::F32 => format!(
            "precision bf16 requested, but this machine has no bf16 unit{why_not_amx}{}: f32 products",
            if caps.avx512_bf16 {
                ""
            } else {
                ", no avx512bf16"
            }
        ),
    }
}

/// `x` rounded to the nearest bf16 (ties to even), as its 16 bits. NaN stays NaN; a subnormal
/// `x` becomes a zero of its sign, as VCVTNE2PS2BF16 makes it (the vector conversion treats
/// subnormal inputs as zero), so that the scalar and the vector conversion give the same bits
/// (a weight decayed to a subnormal value once failed the stale-copy check between them).
#[inline]
pub fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) | 0x40) as u16;
    }
    if x.is_subnormal() {
        return ((b >> 16) & 0x8000) as u16;
    }
    let round = 0x7fff + ((b >> 16) & 1);
    (b.wrapping_add(round) >> 16) as u16
}

/// The f32 value of a bf16.
#[inline]
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// `op(x)` (`rows x cols`, stored with row stride `ld`, transposed when `t`) as a dense
/// row-major bf16 matrix whose rows are padded with zeros to `width` (>= cols).
pub(crate) fn pack(
    rows: usize,
    cols: usize,
    x: &[f32],
    ld: usize,
    t: bool,
    width: usize,
) -> Vec<u16> {
    let mut out = vec![0u16; rows * width];
    if t {
        // x is stored cols x rows: element (r, c) at x[c * ld + r].
        for c in 0..cols {
            let src = &x[c * ld..c * ld + rows];
            for (r, v) in src.iter().enumerate() {
                out[r * width + c] = to_bf16(*v);
            }
        }
    } else {
        for r in 0..rows {
            let src = &x[r * ld..r * ld + cols];
            let dst = &mut out[r * width..r * width + cols];
            convert_row(src, dst);
        }
    }
    out
}

thread_local! {
    /// Conversion buffers of this thread's products (grown, never shrunk).
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Default::default());
    /// The operand [`sharing`] designates on this thread: its address range.
    static SHARED: Cell<Option<(usize, usize)>> = const { Cell::new(None) };
}

/// A thread's conversion buffers: one per operand, and the shared operand's with what it
/// holds (address, rows, columns, row stride), valid while [`sharing`] runs.
#[derive(Default)]
struct Scratch {
    a: AlignedBf16,
    b: AlignedBf16,
    shared: AlignedBf16,
    holds: Option<(usize, usize, usize, usize)>,
}

/// Runs `f` with the AMX path's products converting `operand` once: a product that reads a
/// block of it already converted in this call (the same start, rows, columns and stride)
/// reads that conversion again (the same bits). A dense layer's backward pass reads its
/// output gradient in two products (`dW += x^T dy`, `dx = dy W^T`); an LSTM's reads its gates'
/// gradients in three. `operand` is borrowed for the whole call, so it cannot change under
/// the kept conversion. Nested calls for another operand hand the designation back after.
pub(crate) fn sharing<R>(operand: &[f32], f: impl FnOnce() -> R) -> R {
    let range = (operand.as_ptr() as usize, operand.len());
    let before = SHARED.with(|s| s.replace(Some(range)));
    if before != Some(range) {
        SCRATCH.with(|s| s.borrow_mut().holds = None);
    }
    let out = f();
    SHARED.with(|s| s.set(before));
    if before != Some(range) {
        SCRATCH.with(|s| s.borrow_mut().holds = None);
    }
    out
}

/// The `rows x cols` block of `x` (row stride `ld`) in bf16: from the shared buffer where `x`
/// lies in the operand [`sharing`] designates and the buffer is still free for this product
/// (converted there on first use), else converted into `own`.
fn operand<'s>(
    rows: usize,
    cols: usize,
    x: &[f32],
    ld: usize,
    own: &'s mut AlignedBf16,
    shared: &mut Option<&'s mut AlignedBf16>,
    holds: &mut Option<(usize, usize, usize, usize)>,
) -> &'s [u16] {
    let at = x.as_ptr() as usize;
    let inside = SHARED
        .with(|s| s.get())
        .is_some_and(|(start, len)| at >= start && at + x.len() * 4 <= start + len * 4);
    if inside && let Some(buf) = shared.take() {
        let key = (at, rows, cols, ld);
        if *holds != Some(key) {
            convert_block(rows, cols, x, ld, buf);
            *holds = Some(key);
        } else {
            #[cfg(test)]
            tests::REUSED.with(|r| r.set(r.get() + 1));
        }
        return &buf[..rows * cols];
    }
    convert_block(rows, cols, x, ld, own);
    &own[..rows * cols]
}

/// The `rows x cols` block of `x` (row stride `ld`) as dense bf16 rows in `buf[..rows * cols]`.
fn convert_block(rows: usize, cols: usize, x: &[f32], ld: usize, buf: &mut AlignedBf16) {
    buf.grow_to(rows * cols);
    if ld == cols {
        convert_row(&x[..rows * cols], &mut buf[..rows * cols]);
        return;
    }
    for r in 0..rows {
        convert_row(
            &x[r * ld..r * ld + cols],
            &mut buf[r * cols..(r + 1) * cols],
        );
    }
}

/// `c = a b` for square `n x n` operands already in bf16, on the unit this machine's bf16
/// path uses (the benchmarks' peak: no conversion in the timed part). False where the path
/// is not AMX (the other paths take f32 operands).
pub(crate) fn square_product_bf16(n: usize, a: &[u16], b: &[u16], c: &mut [f32]) -> bool {
    path() == Bf16Path::Amx
        && super::dnnl::matmul_bf16(n, n, n, a, false, b, false, c, n, false).is_ok()
}

/// bf16 values on whole 64-byte cache lines, so that a weight matrix whose rows hold a
/// multiple of 32 values has every row start on a line: the products' 64-byte loads then
/// touch one line each, not two (a `Vec<u16>` of weights starts 32 bytes into a line here:
/// reading the JacMLP's bf16 head once took 1.5-1.7 times as long, `dlo bench infer`).
#[derive(Clone, Default)]
pub struct AlignedBf16 {
    lines: Vec<Line>,
    len: usize,
}

/// Equal values, whatever the lines past them hold (a spare buffer's earlier values).
impl PartialEq for AlignedBf16 {
    fn eq(&self, other: &AlignedBf16) -> bool {
        self[..] == other[..]
    }
}

impl Eq for AlignedBf16 {}

#[repr(C, align(64))]
#[derive(Clone, Copy, PartialEq, Eq)]
struct Line([u16; 32]);

impl AlignedBf16 {
    /// `len` zeros.
    pub fn zeroed(len: usize) -> AlignedBf16 {
        AlignedBf16 {
            lines: vec![Line([0; 32]); len.div_ceil(32)],
            len,
        }
    }

    /// `src` rounded to bf16.
    pub fn of(src: &[f32]) -> AlignedBf16 {
        let mut out = AlignedBf16::zeroed(src.len());
        convert_row(src, &mut out);
        out
    }

    /// Values it holds without reallocating.
    pub(crate) fn capacity(&self) -> usize {
        self.lines.len() * 32
    }

    /// Exactly `len` values long, for a caller that overwrites them: cut (the lines kept), or
    /// lengthened within the lines it has (the values past the old length are zeros or
    /// earlier values), or grown with zeros.
    pub(crate) fn set_len(&mut self, len: usize) {
        if len <= self.capacity() {
            self.len = len;
        } else {
            self.grow_to(len);
        }
    }

    /// At least `len` values long (the new ones zero; never shorter).
    fn grow_to(&mut self, len: usize) {
        if len > self.len {
            let old = self.len;
            let lines = self.lines.len().max(len.div_ceil(32));
            self.lines.resize(lines, Line([0; 32]));
            self.len = len;
            // Lines kept from a longer past (`set_len`) may hold earlier values.
            self[old..len].fill(0);
        }
    }
}

impl std::ops::Deref for AlignedBf16 {
    type Target = [u16];
    fn deref(&self) -> &[u16] {
        // SAFETY: the lines are `len.div_ceil(32)` arrays of 32 u16 laid out contiguously
        // (repr(C), no padding: 64 bytes each), so the first `len` u16 are initialised and in
        // the allocation.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr() as *const u16, self.len) }
    }
}

impl std::ops::DerefMut for AlignedBf16 {
    fn deref_mut(&mut self) -> &mut [u16] {
        // SAFETY: as in `deref`, borrowed mutably through `self`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr() as *mut u16, self.len) }
    }
}

impl std::fmt::Debug for AlignedBf16 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlignedBf16({} values)", self.len)
    }
}

/// `src` rounded to bf16 into `dst` (the same length).
pub(crate) fn to_bf16_into(src: &[f32], dst: &mut [u16]) {
    convert_row(src, dst);
}

fn convert_row(src: &[f32], dst: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    if cpu::avx512_bf16() {
        // SAFETY: the CPU has AVX-512 BF16 (checked above); the kernel stays within both
        // slices, which have the same length.
        unsafe { avx512::convert(src, dst) };
        return;
    }
    for (d, s) in dst.iter_mut().zip(src) {
        *d = to_bf16(*s);
    }
}

/// Whether this thread's one-row products against bf16 weights take [`one_row_dot`] (the
/// row rounded to bf16, VDPBF16PS): where its path is not f32 and the CPU has AVX-512 BF16.
/// Elsewhere they widen the weights to f32 and keep the row f32.
pub fn one_row_dots() -> bool {
    path() != Bf16Path::F32 && cpu::avx512_bf16()
}

/// `c[..n] = [c +] a[..k] b`, `b` a row-major `k x n` bf16 matrix (row stride `ldb`), with
/// `a` rounded to bf16 and f32 accumulation (VDPBF16PS). Only where [`one_row_dots`].
#[cfg(target_arch = "x86_64")]
pub(crate) fn one_row_dot(
    n: usize,
    k: usize,
    a: &[f32],
    b: &[u16],
    ldb: usize,
    c: &mut [f32],
    acc: bool,
) {
    assert!(cpu::avx512_bf16(), "one_row_dot needs AVX-512 BF16");
    // SAFETY: the CPU has AVX-512 BF16, F and BW (checked above); the kernel checks the
    // slices' lengths.
    unsafe { avx512::one_row(n, k, a, b, ldb, c, acc) }
}

/// `c (m x n, row stride ldc) = [c +] op(a) op(b)` with bf16 inputs and f32 accumulation on
/// this thread's [`path`] (the f32 product where it is [`Bf16Path::F32`]). `b16`, when given,
/// is `b` already converted (dense, all of it): the AMX path reads it instead of converting
/// `b` again (the same bits), where `b` is dense too.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(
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
    assert!(c.len() >= (m - 1) * ldc + n, "matmul output too short");
    match path() {
        Bf16Path::Amx => SCRATCH.with(|scratch| {
            // Each operand converted as it is stored (rows of contiguous values, vectorised);
            // oneDNN reads a transposed one through its strides.
            let Scratch {
                a: sa,
                b: sb,
                shared,
                holds,
            } = &mut *scratch.borrow_mut();
            let mut shared = Some(shared);
            let (ar, ac) = if ta { (k, m) } else { (m, k) };
            let (br, bc) = if tb { (n, k) } else { (k, n) };
            let aa = operand(ar, ac, a, lda, sa, &mut shared, holds);
            let bb: &[u16] = match b16.filter(|p| ldb == bc && p.len() == br * bc) {
                Some(p) => p,
                None => operand(br, bc, b, ldb, sb, &mut shared, holds),
            };
            if let Err(e) = super::dnnl::matmul_bf16(m, n, k, aa, ta, bb, tb, c, ldc, acc) {
                panic!("oneDNN's bf16 product {m}x{k}x{n} failed: {e}");
            }
        }),
        Bf16Path::Avx512Bf16 => {
            let k2 = k.div_ceil(2) * 2;
            let ap = pack(m, k, a, lda, ta, k2);
            let bp = pack(k, n, b, ldb, tb, n);
            let bv = vnni_pairs(k, n, &bp);
            // SAFETY: the path is only chosen when the CPU has AVX-512 BF16; the operands
            // were packed to the sizes the kernel reads.
            unsafe { avx512::matmul(m, n, k2 / 2, &ap, &bv, c, ldc, acc) };
        }
        Bf16Path::F32 => super::ops::matmul_f32(m, n, k, a, lda, ta, b, ldb, tb, c, ldc, acc),
    }
}

/// A row-major `k x n` bf16 matrix in the pair layout of VDPBF16PS and TDPBF16PS: element
/// `(2p + i, j)` at `(p * n + j) * 2 + i`, with a zero row appended when `k` is odd.
pub(crate) fn vnni_pairs(k: usize, n: usize, b: &[u16]) -> Vec<u16> {
    let pairs = k.div_ceil(2);
    let mut out = vec![0u16; pairs * n * 2];
    for p in 0..pairs {
        for i in 0..2 {
            let row = 2 * p + i;
            if row >= k {
                continue;
            }
            for j in 0..n {
                out[(p * n + j) * 2 + i] = b[row * n + j];
            }
        }
    }
    out
}

/// CPU feature detection (CPUID) and the Linux permission for AMX tile data.
pub(crate) mod cpu {
    #[cfg(target_arch = "x86_64")]
    fn leaf7(sub: u32) -> (u32, u32, u32, u32) {
        // CPUID is safe on every x86_64 CPU; leaf 7 is checked against the highest leaf.
        use std::arch::x86_64::__cpuid_count;
        if __cpuid_count(0, 0).eax < 7 {
            return (0, 0, 0, 0);
        }
        let r = __cpuid_count(7, sub);
        (r.eax, r.ebx, r.ecx, r.edx)
    }

    /// amx-bf16 and amx-tile (CPUID.(7,0):EDX bits 22 and 24).
    pub(crate) fn amx_bf16() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            let (_, _, _, edx) = leaf7(0);
            edx & (1 << 22) != 0 && edx & (1 << 24) != 0
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    }

    /// avx512bf16 (CPUID.(7,1):EAX bit 5), with avx512f and avx512bw; asked once (CPUID
    /// traps to the hypervisor in a virtual machine: microseconds a call).
    pub(crate) fn avx512_bf16() -> bool {
        static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *HAS.get_or_init(|| {
            #[cfg(target_arch = "x86_64")]
            {
                let (eax, _, _, _) = leaf7(1);
                eax & (1 << 5) != 0
                    && std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512bw")
            }
            #[cfg(not(target_arch = "x86_64"))]
            false
        })
    }

    /// Asks Linux for the AMX tile state (`arch_prctl(ARCH_REQ_XCOMP_PERM,
    /// XFEATURE_XTILEDATA)`); without it the first tile instruction faults.
    pub(crate) fn request_tile_permission() -> Result<(), String> {
        #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
        {
            const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
            const XFEATURE_XTILEDATA: libc::c_long = 18;
            // SAFETY: arch_prctl with these arguments only changes this process's permitted
            // extended state.
            let r = unsafe {
                libc::syscall(
                    libc::SYS_arch_prctl,
                    ARCH_REQ_XCOMP_PERM,
                    XFEATURE_XTILEDATA,
                )
            };
            if r == 0 {
                Ok(())
            } else {
                Err(format!(
                    "Linux refused the AMX tile state ({})",
                    std::io::Error::last_os_error()
                ))
            }
        }
        #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
        Err("AMX needs Linux on x86_64".into())
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// f32 to bf16, round to nearest even (VCVTNE2PS2BF16), 32 values a step.
    #[target_feature(enable = "avx512f,avx512bf16,avx512bw")]
    pub(crate) unsafe fn convert(src: &[f32], dst: &mut [u16]) {
        let n = src.len().min(dst.len());
        let mut i = 0;
        while i + 32 <= n {
            // SAFETY: i + 32 <= n keeps both loads and the store inside the slices.
            let lo = unsafe { _mm512_loadu_ps(src.as_ptr().add(i)) };
            let hi = unsafe { _mm512_loadu_ps(src.as_ptr().add(i + 16)) };
            let v = _mm512_cvtne2ps_pbh(hi, lo);
            // SAFETY: as above; __m512bh and __m512i are both 512 bits.
            unsafe {
                _mm512_storeu_si512(
                    dst.as_mut_ptr().add(i) as *mut __m512i,
                    std::mem::transmute::<__m512bh, __m512i>(v),
                )
            };
            i += 32;
        }
        for j in i..n {
            dst[j] = super::to_bf16(src[j]);
        }
    }

    /// `c[..n] = [c +] a[..k] b` for one row `a` (rounded to bf16 here) against `b`, a
    /// row-major `k x n` bf16 matrix with row stride `ldb`: VDPBF16PS on the rows of `b` as
    /// they are stored. Two rows of `b` are interleaved into column pairs by word unpacks
    /// (within each 128-bit lane), so the accumulators hold the columns in a fixed
    /// permutation that a final two-source permute undoes. Each weight is read once, 64 bytes
    /// a load: the bytes, not the arithmetic, bound it (as for any matrix-vector product).
    #[target_feature(enable = "avx512f,avx512bf16,avx512bw")]
    pub(crate) unsafe fn one_row(
        n: usize,
        k: usize,
        a: &[f32],
        b: &[u16],
        ldb: usize,
        c: &mut [f32],
        acc: bool,
    ) {
        assert!(a.len() >= k && c.len() >= n && (k == 0 || b.len() >= (k - 1) * ldb + n));
        let pairs = k.div_ceil(2);
        // The row as bf16 pairs (a zero partner for an odd last one), each broadcast per pair.
        let mut a16 = [0u16; 2 * 512];
        let mut heap = Vec::new();
        let a16: &mut [u16] = if 2 * pairs <= a16.len() {
            &mut a16[..2 * pairs]
        } else {
            heap.resize(2 * pairs, 0u16);
            &mut heap
        };
        // SAFETY: the CPU has AVX-512 BF16 (this function's features).
        unsafe { convert(&a[..k], &mut a16[..k]) };
        let a32 = a16.as_ptr() as *const i32;
        let bp = b.as_ptr() as *const i16;
        // Output columns 0..16 and 16..32 of a block of 32, from the unpacked low (index < 16)
        // and high (index >= 16) accumulators: lane L of `lo` holds columns 8L..8L+4, of `hi`
        // columns 8L+4..8L+8.
        let first = _mm512_setr_epi32(0, 1, 2, 3, 16, 17, 18, 19, 4, 5, 6, 7, 20, 21, 22, 23);
        let second =
            _mm512_setr_epi32(8, 9, 10, 11, 24, 25, 26, 27, 12, 13, 14, 15, 28, 29, 30, 31);
        // Rows 2p and 2p + 1 of `b`, columns j..j + 32 (masked to `mask`; the second row zero
        // past the last row).
        #[inline(always)]
        unsafe fn rows(
            bp: *const i16,
            ldb: usize,
            k: usize,
            p: usize,
            j: usize,
            mask: __mmask32,
        ) -> (__m512bh, __m512bh) {
            // SAFETY: the caller keeps the masked columns below n and 2p < k.
            unsafe {
                let x = _mm512_maskz_loadu_epi16(mask, bp.add(2 * p * ldb + j));
                let y = if 2 * p + 1 < k {
                    _mm512_maskz_loadu_epi16(mask, bp.add((2 * p + 1) * ldb + j))
                } else {
                    _mm512_setzero_si512()
                };
                (
                    std::mem::transmute::<__m512i, __m512bh>(_mm512_unpacklo_epi16(x, y)),
                    std::mem::transmute::<__m512i, __m512bh>(_mm512_unpackhi_epi16(x, y)),
                )
            }
        }
        // Stores the 32 columns at j (masked by `mask`) from one block's two accumulators.
        #[inline(always)]
        unsafe fn store(
            cp: *mut f32,
            j: usize,
            lo: __m512,
            hi: __m512,
            idx: (__m512i, __m512i),
            mask: __mmask32,
            acc: bool,
        ) {
            // SAFETY: register operations only (the caller has AVX-512F).
            let halves = unsafe {
                [
                    (_mm512_permutex2var_ps(lo, idx.0, hi), mask as __mmask16, 0),
                    (
                        _mm512_permutex2var_ps(lo, idx.1, hi),
                        (mask >> 16) as __mmask16,
                        16,
                    ),
                ]
            };
            for (v, m, off) in halves {
                // SAFETY: the caller keeps the masked columns below n.
                unsafe {
                    let out = cp.add(j + off);
                    let v = if acc {
                        _mm512_add_ps(v, _mm512_maskz_loadu_ps(m, out))
                    } else {
                        v
                    };
                    _mm512_mask_storeu_ps(out, m, v);
                }
            }
        }
        let cp = c.as_mut_ptr();
        let mut j = 0;
        // Blocks of 128 columns: eight independent accumulators.
        while j + 128 <= n {
            let mut s = [_mm512_setzero_ps(); 8];
            for p in 0..pairs {
                // SAFETY: p < pairs, so the pair is inside a16; the block's columns are below n.
                unsafe {
                    let va: __m512bh = std::mem::transmute(_mm512_set1_epi32(*a32.add(p)));
                    for q in 0..4 {
                        let (lo, hi) = rows(bp, ldb, k, p, j + 32 * q, !0);
                        s[2 * q] = _mm512_dpbf16_ps(s[2 * q], va, lo);
                        s[2 * q + 1] = _mm512_dpbf16_ps(s[2 * q + 1], va, hi);
                    }
                }
            }
            for q in 0..4 {
                // SAFETY: the block's columns are below n.
                unsafe {
                    store(
                        cp,
                        j + 32 * q,
                        s[2 * q],
                        s[2 * q + 1],
                        (first, second),
                        !0,
                        acc,
                    )
                };
            }
            j += 128;
        }
        // The rest, 32 columns (masked) at a time, in the same order of summation.
        while j < n {
            let w = (n - j).min(32);
            let mask: __mmask32 = if w == 32 { !0 } else { (1u32 << w) - 1 };
            let (mut lo_s, mut hi_s) = (_mm512_setzero_ps(), _mm512_setzero_ps());
            for p in 0..pairs {
                // SAFETY: as above, with the columns masked below n.
                unsafe {
                    let va: __m512bh = std::mem::transmute(_mm512_set1_epi32(*a32.add(p)));
                    let (lo, hi) = rows(bp, ldb, k, p, j, mask);
                    lo_s = _mm512_dpbf16_ps(lo_s, va, lo);
                    hi_s = _mm512_dpbf16_ps(hi_s, va, hi);
                }
            }
            // SAFETY: the masked columns are below n.
            unsafe { store(cp, j, lo_s, hi_s, (first, second), mask, acc) };
            j += w;
        }
    }

    /// `c = [c +] a b` with `a` row-major `m x 2 pairs` bf16 (rows of `pairs` u32 pairs) and
    /// `b` in pair layout (`pairs x n` u32 pairs): VDPBF16PS, four rows by 32 columns a block.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512bf16,avx512bw")]
    pub unsafe fn matmul(
        m: usize,
        n: usize,
        pairs: usize,
        a: &[u16],
        b: &[u16],
        c: &mut [f32],
        ldc: usize,
        acc: bool,
    ) {
        assert!(
            a.len() >= m * pairs * 2 && b.len() >= pairs * n * 2 && c.len() >= (m - 1) * ldc + n
        );
        let a32 = a.as_ptr() as *const u32;
        let b32 = b.as_ptr() as *const i32;
        let mut j = 0;
        while j < n {
            let w = (n - j).min(16);
            let mask: __mmask16 = if w == 16 { 0xffff } else { (1u16 << w) - 1 };
            let mut i = 0;
            while i < m {
                let rows = (m - i).min(4);
                let mut s = [_mm512_setzero_ps(); 4];
                for p in 0..pairs {
                    // SAFETY: p < pairs and j + w <= n keep the masked load in b; the rows
                    // read from a are below m.
                    unsafe {
                        let vb: __m512bh =
                            std::mem::transmute(_mm512_maskz_loadu_epi32(mask, b32.add(p * n + j)));
                        for r in 0..rows {
                            let va: __m512bh = std::mem::transmute(_mm512_set1_epi32(
                                *a32.add((i + r) * pairs + p) as i32,
                            ));
                            s[r] = _mm512_dpbf16_ps(s[r], va, vb);
                        }
                    }
                }
                for (r, sr) in s.iter().enumerate().take(rows) {
                    // SAFETY: the row is below m and the masked columns below n.
                    unsafe {
                        let out = c.as_mut_ptr().add((i + r) * ldc + j);
                        let v = if acc {
                            _mm512_add_ps(*sr, _mm512_maskz_loadu_ps(mask, out))
                        } else {
                            *sr
                        };
                        _mm512_mask_storeu_ps(out, mask, v);
                    }
                }
                i += rows;
            }
            j += w;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    thread_local! {
        /// Conversions of a shared operand read again.
        pub(super) static REUSED: Cell<usize> = const { Cell::new(0) };
    }

    /// The scalar and the vector conversion give the same bits for every kind of value:
    /// normal, tiny normal, subnormal (a zero of its sign), zero, infinite, NaN.
    #[test]
    fn scalar_and_vector_conversions_agree() {
        let kinds = [
            1.0f32,
            -3.7,
            1e-30,
            -1.9e-28,
            f32::MIN_POSITIVE,
            1e-39,
            -1e-40,
            f32::from_bits(1),
            0.0,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e38,
        ];
        let src: Vec<f32> = (0..64).map(|i| kinds[i % kinds.len()]).collect();
        let mut vector = vec![0u16; 64];
        to_bf16_into(&src, &mut vector);
        let scalar: Vec<u16> = src.iter().map(|x| to_bf16(*x)).collect();
        assert_eq!(vector, scalar);
        assert_eq!(to_bf16(1e-39), 0);
        assert_eq!(to_bf16(-1e-40), 0x8000);
    }

    /// Products inside [`sharing`] give the bits they give outside it: the shared operand
    /// read as either side, in blocks of other shapes (each converted for itself), next to
    /// operands outside it, and after a product that rewrote the scratch buffers.
    #[test]
    fn a_shared_operand_gives_the_same_bits() {
        if path() != Bf16Path::Amx {
            return;
        }
        let (rows, n, k) = (96, 64, 48);
        let val = |i: usize, f: f32| (i as f32 * f).sin() * 2.0;
        let dy: Vec<f32> = (0..rows * n).map(|i| val(i, 0.37)).collect();
        let x: Vec<f32> = (0..rows * k).map(|i| val(i, 0.71)).collect();
        let w: Vec<f32> = (0..k * n).map(|i| val(i, 1.13)).collect();
        let run = || {
            let mut dw = vec![0.0; k * n];
            let mut dx = vec![0.0; rows * k];
            let mut half = vec![0.0; rows / 2 * k];
            let mut other = vec![0.0; rows * n];
            with_precision(Precision::Bf16, || {
                // dW = x^T dy (dy as b), dx = dy W^T (dy as a), half of dy's rows, and a
                // product of other operands in between.
                matmul(
                    k, n, rows, &x, k, true, &dy, n, false, None, &mut dw, n, false,
                );
                matmul(
                    rows, n, k, &x, k, false, &w, n, false, None, &mut other, n, false,
                );
                matmul(
                    rows, k, n, &dy, n, false, &w, n, true, None, &mut dx, k, false,
                );
                matmul(
                    rows / 2,
                    k,
                    n,
                    &dy[n..],
                    2 * n,
                    false,
                    &w,
                    n,
                    true,
                    None,
                    &mut half,
                    k,
                    false,
                );
            });
            (dw, dx, half, other)
        };
        let reused = || REUSED.with(|r| r.get());
        let outside = run();
        assert_eq!(reused(), 0);
        let inside = sharing(&dy, run);
        assert_eq!(outside, inside);
        // The second whole-dy product read the first one's conversion.
        assert_eq!(reused(), 1);
        let nested = sharing(&x, || sharing(&dy, run));
        assert_eq!(outside, nested);
        assert_eq!(reused(), 2);
    }

    /// The aligned copy holds the values `to_bf16` gives, starts on a cache line (so rows
    /// of a multiple of 32 values do too), and writes through its slice.
    #[test]
    fn aligned_copies_hold_the_rounded_values_on_whole_lines() {
        for len in [0usize, 1, 31, 32, 33, 4032 * 3 + 5] {
            let v: Vec<f32> = (0..len).map(|i| (i as f32 * 0.731).sin() * 3.0).collect();
            let mut a = AlignedBf16::of(&v);
            let want: Vec<u16> = v.iter().map(|x| to_bf16(*x)).collect();
            assert_eq!(&a[..], &want[..], "length {len}");
            if len > 0 {
                assert_eq!(a.as_ptr() as usize % 64, 0, "length {len}");
                a[len - 1] = to_bf16(7.0);
                assert_eq!(from_bf16(a[len - 1]), 7.0);
            }
        }
    }
}
