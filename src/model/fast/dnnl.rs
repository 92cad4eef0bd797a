//! oneDNN's bf16 matrix product (its AMX kernel), loaded at run time from `libdnnl.so.2`
//! (Debian's `libdnnl2`, oneDNN 2.x), so that the binary starts without it and falls back.
//!
//! One product shape is one oneDNN primitive, created once per thread and reused (creation
//! takes far longer than execution). Each thread has its own stream and runs oneDNN's OpenMP
//! with one thread: the fast path splits batches over its own threads.

use std::cell::RefCell;
use std::collections::HashMap;
use std::ffi::{c_char, c_int, c_void};
use std::sync::OnceLock;

type Status = c_int;
type Handle = *mut c_void;
type Dims = [i64; 12];

const SUCCESS: Status = 0;
const ENGINE_CPU: c_int = 1;
const STREAM_DEFAULT: u32 = 1;
const DT_BF16: c_int = 2;
const DT_F32: c_int = 3;
const ARG_SRC: c_int = 1;
const ARG_DST: c_int = 17;
const ARG_WEIGHTS: c_int = 33;
const QUERY_IMPL_INFO_STR: c_int = 8;
/// `sizeof(dnnl_memory_desc_t)` and `sizeof(dnnl_matmul_desc_t)` in oneDNN 2.6 are 696 and
/// 2800 bytes; these buffers leave room for other 2.x releases.
const MEMORY_DESC_BYTES: usize = 2048;
const MATMUL_DESC_BYTES: usize = 8192;

#[repr(C)]
struct ExecArg {
    arg: c_int,
    memory: Handle,
}

#[repr(C, align(64))]
struct Blob<const N: usize>([u8; N]);

impl<const N: usize> Blob<N> {
    fn boxed() -> Box<Blob<N>> {
        Box::new(Blob([0u8; N]))
    }
    fn ptr(&mut self) -> *mut c_void {
        self.0.as_mut_ptr() as *mut c_void
    }
}

/// The functions of the C API this module calls.
pub(crate) struct Library {
    _lib: libloading::Library,
    _gomp: Option<libloading::Library>,
    engine_create: unsafe extern "C" fn(*mut Handle, c_int, usize) -> Status,
    stream_create: unsafe extern "C" fn(*mut Handle, Handle, u32) -> Status,
    stream_wait: unsafe extern "C" fn(Handle) -> Status,
    md_init_by_strides:
        unsafe extern "C" fn(*mut c_void, c_int, *const i64, c_int, *const i64) -> Status,
    matmul_desc_init: unsafe extern "C" fn(
        *mut c_void,
        *const c_void,
        *const c_void,
        *const c_void,
        *const c_void,
    ) -> Status,
    attr_create: unsafe extern "C" fn(*mut Handle) -> Status,
    attr_destroy: unsafe extern "C" fn(Handle) -> Status,
    post_ops_create: unsafe extern "C" fn(*mut Handle) -> Status,
    post_ops_destroy: unsafe extern "C" fn(Handle) -> Status,
    post_ops_append_sum: unsafe extern "C" fn(Handle, f32) -> Status,
    attr_set_post_ops: unsafe extern "C" fn(Handle, Handle) -> Status,
    pd_create: unsafe extern "C" fn(*mut Handle, *const c_void, Handle, Handle, Handle) -> Status,
    pd_query: unsafe extern "C" fn(Handle, c_int, c_int, *mut c_void) -> Status,
    pd_destroy: unsafe extern "C" fn(Handle) -> Status,
    primitive_create: unsafe extern "C" fn(*mut Handle, Handle) -> Status,
    primitive_execute: unsafe extern "C" fn(Handle, Handle, c_int, *const ExecArg) -> Status,
    memory_create: unsafe extern "C" fn(*mut Handle, *const c_void, Handle, *mut c_void) -> Status,
    memory_set_data_handle: unsafe extern "C" fn(Handle, *mut c_void) -> Status,
    omp_set_num_threads: Option<unsafe extern "C" fn(c_int)>,
    engine: usize,
    /// "oneDNN 2.6.3, kernel brg:avx512_core_amx_bf16".
    pub version: String,
}

// SAFETY: the library's functions may be called from any thread; the engine is thread-safe
// in oneDNN (streams and primitives are kept per thread here).
unsafe impl Send for Library {}
unsafe impl Sync for Library {}

/// The loaded library, or why it could not be loaded (checked once).
pub fn library() -> Result<&'static Library, String> {
    static LIB: OnceLock<Result<Library, String>> = OnceLock::new();
    LIB.get_or_init(load).as_ref().map_err(|e| e.clone())
}

fn load() -> Result<Library, String> {
    // SAFETY: loading oneDNN runs its initialisers, which have no preconditions; the symbols
    // are declared with the C API's signatures of oneDNN 2.x.
    unsafe {
        let lib = libloading::Library::new("libdnnl.so.2").map_err(|e| {
            format!("libdnnl.so.2 could not be loaded ({e}); on Debian: apt-get install libdnnl2")
        })?;
        macro_rules! sym {
            ($name:literal) => {
                *lib.get(concat!($name, "\0").as_bytes())
                    .map_err(|e| format!("libdnnl.so.2 has no {}: {e}", $name))?
            };
        }
        let version: unsafe extern "C" fn() -> *const [u32; 3] = sym!("dnnl_version");
        let gomp = libloading::Library::new("libgomp.so.1").ok();
        let omp_set_num_threads = gomp.as_ref().and_then(|g| {
            g.get::<unsafe extern "C" fn(c_int)>(b"omp_set_num_threads\0")
                .ok()
                .map(|s| *s)
        });
        let mut l = Library {
            engine_create: sym!("dnnl_engine_create"),
            stream_create: sym!("dnnl_stream_create"),
            stream_wait: sym!("dnnl_stream_wait"),
            md_init_by_strides: sym!("dnnl_memory_desc_init_by_strides"),
            matmul_desc_init: sym!("dnnl_matmul_desc_init"),
            attr_create: sym!("dnnl_primitive_attr_create"),
            attr_destroy: sym!("dnnl_primitive_attr_destroy"),
            post_ops_create: sym!("dnnl_post_ops_create"),
            post_ops_destroy: sym!("dnnl_post_ops_destroy"),
            post_ops_append_sum: sym!("dnnl_post_ops_append_sum"),
            attr_set_post_ops: sym!("dnnl_primitive_attr_set_post_ops"),
            pd_create: sym!("dnnl_primitive_desc_create"),
            pd_query: sym!("dnnl_primitive_desc_query"),
            pd_destroy: sym!("dnnl_primitive_desc_destroy"),
            primitive_create: sym!("dnnl_primitive_create"),
            primitive_execute: sym!("dnnl_primitive_execute"),
            memory_create: sym!("dnnl_memory_create"),
            memory_set_data_handle: sym!("dnnl_memory_set_data_handle"),
            omp_set_num_threads,
            engine: 0,
            version: String::new(),
            _gomp: gomp,
            _lib: lib,
        };
        let mut engine: Handle = std::ptr::null_mut();
        check(
            (l.engine_create)(&mut engine, ENGINE_CPU, 0),
            "dnnl_engine_create",
        )?;
        l.engine = engine as usize;
        // Build one product to learn which kernel oneDNN picks: only its AMX kernel is
        // worth the conversions.
        let probe = Primitive::new(&l, 64, 64, 64, false, false, 64, false)?;
        let kernel = probe.kernel.clone();
        if !kernel.contains("amx") {
            return Err(format!(
                "oneDNN picks {kernel} for bf16 products, not an AMX kernel"
            ));
        }
        let v = version();
        let v = if v.is_null() { [0; 3] } else { *v };
        l.version = format!("{}.{}.{}, kernel {kernel}", v[0], v[1], v[2]);
        Ok(l)
    }
}

fn check(s: Status, what: &str) -> Result<(), String> {
    if s == SUCCESS {
        Ok(())
    } else {
        Err(format!("{what} returned status {s}"))
    }
}

/// One product shape: `[m x k] bf16 x [k x n] bf16 -> [m x n] f32` with row stride `ldc`,
/// accumulating into the output when `acc`.
struct Primitive {
    primitive: Handle,
    src: Handle,
    weights: Handle,
    dst: Handle,
    kernel: String,
}

impl Primitive {
    /// `ta` / `tb`: the operand is stored transposed (`a` as `k x m`, `b` as `n x k`, dense).
    #[allow(clippy::too_many_arguments)]
    fn new(
        l: &Library,
        m: usize,
        n: usize,
        k: usize,
        ta: bool,
        tb: bool,
        ldc: usize,
        acc: bool,
    ) -> Result<Primitive, String> {
        let a_strides = if ta { [1, m] } else { [k, 1] };
        let b_strides = if tb { [1, k] } else { [n, 1] };
        Primitive::with_layouts(
            l,
            &[
                (&[m, k], &a_strides),
                (&[k, n], &b_strides),
                (&[m, n], &[ldc, 1]),
            ],
            acc,
        )
    }

    /// A product of operands with any dimensions (batch dimensions first, then rows and
    /// columns) and element strides: `layouts` are those of the source, the weights and the
    /// destination, in that order.
    fn with_layouts(
        l: &Library,
        layouts: &[(&[usize], &[usize]); 3],
        acc: bool,
    ) -> Result<Primitive, String> {
        let engine = l.engine as Handle;
        let mut smd = Blob::<MEMORY_DESC_BYTES>::boxed();
        let mut wmd = Blob::<MEMORY_DESC_BYTES>::boxed();
        let mut dmd = Blob::<MEMORY_DESC_BYTES>::boxed();
        let mut desc = Blob::<MATMUL_DESC_BYTES>::boxed();
        let dims = |v: &[usize]| -> Dims {
            let mut d = [0i64; 12];
            for (o, x) in d.iter_mut().zip(v) {
                *o = *x as i64;
            }
            d
        };
        let nd = layouts[0].0.len();
        if nd > 12
            || layouts
                .iter()
                .any(|(d, st)| d.len() != nd || st.len() != nd)
        {
            return Err("operands of different ranks".into());
        }
        // SAFETY: every pointer is to a live buffer at least as large as the struct oneDNN
        // writes or reads there; handles come from oneDNN's own constructors.
        unsafe {
            for ((md, (d, st)), (dt, what)) in [&mut smd, &mut wmd, &mut dmd]
                .into_iter()
                .zip(layouts)
                .zip([(DT_BF16, "src"), (DT_BF16, "weights"), (DT_F32, "dst")])
            {
                check(
                    (l.md_init_by_strides)(
                        md.ptr(),
                        nd as c_int,
                        dims(d).as_ptr(),
                        dt,
                        dims(st).as_ptr(),
                    ),
                    what,
                )?;
            }
            check(
                (l.matmul_desc_init)(
                    desc.ptr(),
                    smd.ptr(),
                    wmd.ptr(),
                    std::ptr::null(),
                    dmd.ptr(),
                ),
                "dnnl_matmul_desc_init",
            )?;
            let mut attr: Handle = std::ptr::null_mut();
            check((l.attr_create)(&mut attr), "dnnl_primitive_attr_create")?;
            let mut post: Handle = std::ptr::null_mut();
            if acc {
                check((l.post_ops_create)(&mut post), "dnnl_post_ops_create")?;
                check(
                    (l.post_ops_append_sum)(post, 1.0),
                    "dnnl_post_ops_append_sum",
                )?;
                check(
                    (l.attr_set_post_ops)(attr, post),
                    "dnnl_primitive_attr_set_post_ops",
                )?;
            }
            let mut pd: Handle = std::ptr::null_mut();
            let made = check(
                (l.pd_create)(&mut pd, desc.ptr(), attr, engine, std::ptr::null_mut()),
                "dnnl_primitive_desc_create",
            );
            if !post.is_null() {
                (l.post_ops_destroy)(post);
            }
            (l.attr_destroy)(attr);
            made?;
            let mut info: *const c_char = std::ptr::null();
            let kernel = if (l.pd_query)(
                pd,
                QUERY_IMPL_INFO_STR,
                0,
                &mut info as *mut *const c_char as *mut c_void,
            ) == SUCCESS
                && !info.is_null()
            {
                std::ffi::CStr::from_ptr(info)
                    .to_string_lossy()
                    .into_owned()
            } else {
                "?".into()
            };
            let mut primitive: Handle = std::ptr::null_mut();
            let created = check(
                (l.primitive_create)(&mut primitive, pd),
                "dnnl_primitive_create",
            );
            (l.pd_destroy)(pd);
            created?;
            let mem = |md: &mut Blob<MEMORY_DESC_BYTES>| -> Result<Handle, String> {
                let mut h: Handle = std::ptr::null_mut();
                // A null handle: the data pointer is set before each execution.
                check(
                    (l.memory_create)(&mut h, md.ptr(), engine, std::ptr::null_mut()),
                    "dnnl_memory_create",
                )?;
                Ok(h)
            };
            Ok(Primitive {
                primitive,
                src: mem(&mut smd)?,
                weights: mem(&mut wmd)?,
                dst: mem(&mut dmd)?,
                kernel,
            })
        }
    }
}

/// A product's shape: `(m, n, k, a transposed, b transposed, ldc, accumulate)`.
type Shape = (usize, usize, usize, bool, bool, usize, bool);

/// A batched product over two batch dimensions with element strides: for every `(i, j)` below
/// `batch`, `c[i, j] = [c[i, j] +] a[i, j] b[i, j]` with `a[i, j]` of `m x k`, `b[i, j]` of
/// `k x n`, `c[i, j]` of `m x n`. Each operand's strides are `[i, j, row, column]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) struct Batched {
    pub batch: [usize; 2],
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub a: [usize; 4],
    pub b: [usize; 4],
    pub c: [usize; 4],
    pub acc: bool,
}

impl Batched {
    /// The largest element offset each operand reaches, plus one.
    fn extents(&self) -> [usize; 3] {
        let ext = |st: &[usize; 4], rows: usize, cols: usize| {
            1 + (self.batch[0] - 1) * st[0]
                + (self.batch[1] - 1) * st[1]
                + (rows - 1) * st[2]
                + (cols - 1) * st[3]
        };
        [
            ext(&self.a, self.m, self.k),
            ext(&self.b, self.k, self.n),
            ext(&self.c, self.m, self.n),
        ]
    }
}

/// This thread's stream and primitives.
struct ThreadState {
    stream: Handle,
    primitives: HashMap<Shape, Primitive>,
    batched: HashMap<Batched, Option<Primitive>>,
}

/// Whether oneDNN runs `shape` on its AMX kernel (made once per thread and shape); products
/// it would run on another kernel are better left to the f32 path.
pub(crate) fn batched_on_amx(shape: &Batched) -> bool {
    let Ok(l) = library() else {
        return false;
    };
    with_state(l, |state| Ok(batched_primitive(l, state, shape)?.is_some())).unwrap_or(false)
}

fn batched_primitive<'s>(
    l: &Library,
    state: &'s mut ThreadState,
    shape: &Batched,
) -> Result<Option<&'s Primitive>, String> {
    let p = state.batched.entry(*shape).or_insert_with(|| {
        let [b0, b1] = shape.batch;
        Primitive::with_layouts(
            l,
            &[
                (&[b0, b1, shape.m, shape.k], &shape.a),
                (&[b0, b1, shape.k, shape.n], &shape.b),
                (&[b0, b1, shape.m, shape.n], &shape.c),
            ],
            shape.acc,
        )
        .ok()
        .filter(|p| p.kernel.contains("amx"))
    });
    Ok(p.as_ref())
}

/// Runs the batched product `shape` on oneDNN's AMX kernel; an error where oneDNN has none
/// for it ([`batched_on_amx`] says so beforehand).
pub(crate) fn matmul_bf16_batched(
    shape: &Batched,
    a: &[u16],
    b: &[u16],
    c: &mut [f32],
) -> Result<(), String> {
    let l = library()?;
    let [ea, eb, ec] = shape.extents();
    assert!(
        a.len() >= ea && b.len() >= eb && c.len() >= ec,
        "batched bf16 product operands too short"
    );
    with_state(l, |state| {
        let stream = state.stream;
        let p = batched_primitive(l, state, shape)?
            .ok_or_else(|| format!("oneDNN has no AMX kernel for {shape:?}"))?;
        // SAFETY: the buffers reach every offset the descriptors address (asserted above).
        unsafe { p.run(l, stream, a.as_ptr(), b.as_ptr(), c.as_mut_ptr()) }
    })
}

/// `f` with this thread's stream and primitives (made on first use).
fn with_state<R>(
    l: &Library,
    f: impl FnOnce(&mut ThreadState) -> Result<R, String>,
) -> Result<R, String> {
    STATE.with(|st| {
        let mut st = st.borrow_mut();
        if st.is_none() {
            if let Some(set) = l.omp_set_num_threads {
                // SAFETY: sets this thread's OpenMP thread count; no other effect.
                unsafe { set(1) };
            }
            let mut stream: Handle = std::ptr::null_mut();
            // SAFETY: the engine is live for the process; the stream is kept by this thread.
            check(
                unsafe { (l.stream_create)(&mut stream, l.engine as Handle, STREAM_DEFAULT) },
                "dnnl_stream_create",
            )?;
            *st = Some(ThreadState {
                stream,
                primitives: HashMap::new(),
                batched: HashMap::new(),
            });
        }
        f(st.as_mut().expect("initialised above"))
    })
}

impl Primitive {
    /// Executes with these operands and waits for it.
    ///
    /// # Safety
    /// The pointers must address buffers covering the primitive's memory descriptors.
    unsafe fn run(
        &self,
        l: &Library,
        stream: Handle,
        a: *const u16,
        b: *const u16,
        c: *mut f32,
    ) -> Result<(), String> {
        // SAFETY: the caller guarantees the buffers; the handles are this primitive's own.
        unsafe {
            check(
                (l.memory_set_data_handle)(self.src, a as *mut c_void),
                "set src",
            )?;
            check(
                (l.memory_set_data_handle)(self.weights, b as *mut c_void),
                "set weights",
            )?;
            check(
                (l.memory_set_data_handle)(self.dst, c as *mut c_void),
                "set dst",
            )?;
            let args = [
                ExecArg {
                    arg: ARG_SRC,
                    memory: self.src,
                },
                ExecArg {
                    arg: ARG_WEIGHTS,
                    memory: self.weights,
                },
                ExecArg {
                    arg: ARG_DST,
                    memory: self.dst,
                },
            ];
            let run = check(
                (l.primitive_execute)(self.primitive, stream, 3, args.as_ptr()),
                "dnnl_primitive_execute",
            )
            .and_then(|_| check((l.stream_wait)(stream), "dnnl_stream_wait"));
            // Its kernels load their own tile configuration on this thread.
            super::amx::tiles_changed();
            run
        }
    }
}

thread_local! {
    static STATE: RefCell<Option<ThreadState>> = const { RefCell::new(None) };
}

/// `c (m x n, row stride ldc) = [c +] op(a) op(b)` with `a` dense bf16 `m x k` (`k x m` when
/// `ta`) and `b` dense bf16 `k x n` (`n x k` when `tb`), on oneDNN.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_bf16(
    m: usize,
    n: usize,
    k: usize,
    a: &[u16],
    ta: bool,
    b: &[u16],
    tb: bool,
    c: &mut [f32],
    ldc: usize,
    acc: bool,
) -> Result<(), String> {
    let l = library()?;
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= (m - 1) * ldc + n,
        "bf16 product operands too short"
    );
    with_state(l, |state| {
        let key = (m, n, k, ta, tb, ldc, acc);
        let stream = state.stream;
        let p = match state.primitives.entry(key) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(Primitive::new(l, m, n, k, ta, tb, ldc, acc)?)
            }
        };
        // SAFETY: the three buffers are at least as large as the memory descriptors the
        // primitive was made with (asserted above) and live until the stream has finished.
        unsafe { p.run(l, stream, a.as_ptr(), b.as_ptr(), c.as_mut_ptr()) }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::fast::bf16::{from_bf16, to_bf16};

    /// The three layouts of batched attention (queries against keys; weights against values;
    /// transposed weights against values) run on oneDNN's AMX kernel and agree with an f64
    /// product of the same bf16 inputs.
    #[test]
    fn attention_layouts_run_on_amx_and_match_f64() {
        if library().is_err() {
            eprintln!("skipped: no oneDNN with AMX here");
            return;
        }
        let (b, h, t, dk) = (3usize, 4usize, 64usize, 64usize);
        let inner = h * dk;
        let heads = [t * inner, dk, inner, 1];
        let heads_t = [t * inner, dk, 1, inner];
        let square = [h * t * t, t * t, t, 1];
        let square_t = [h * t * t, t * t, 1, t];
        let mut rng = crate::rng::Rng::new(5);
        let mut data =
            |n: usize| -> Vec<u16> { (0..n).map(|_| to_bf16(rng.normal() as f32)).collect() };
        let q = data(b * t * inner);
        let p = data(b * h * t * t);
        for (name, shape, a, bb) in [
            (
                "q k^T",
                Batched {
                    batch: [b, h],
                    m: t,
                    n: t,
                    k: dk,
                    a: heads,
                    b: heads_t,
                    c: square,
                    acc: false,
                },
                &q,
                &q,
            ),
            (
                "p v",
                Batched {
                    batch: [b, h],
                    m: t,
                    n: dk,
                    k: t,
                    a: square,
                    b: heads,
                    c: heads,
                    acc: false,
                },
                &p,
                &q,
            ),
            (
                "p^T v",
                Batched {
                    batch: [b, h],
                    m: t,
                    n: dk,
                    k: t,
                    a: square_t,
                    b: heads,
                    c: heads,
                    acc: false,
                },
                &p,
                &q,
            ),
        ] {
            assert!(batched_on_amx(&shape), "{name}: not on AMX");
            let [_, _, ec] = shape.extents();
            let mut c = vec![0.0f32; ec];
            matmul_bf16_batched(&shape, a, bb, &mut c).unwrap();
            let mut worst = 0.0f64;
            for i in 0..b {
                for j in 0..h {
                    for r in 0..shape.m {
                        for col in 0..shape.n {
                            let at = |st: &[usize; 4], x: usize, y: usize| {
                                i * st[0] + j * st[1] + x * st[2] + y * st[3]
                            };
                            let mut want = 0.0f64;
                            let mut scale = 0.0f64;
                            for kk in 0..shape.k {
                                let v = from_bf16(a[at(&shape.a, r, kk)]) as f64
                                    * from_bf16(bb[at(&shape.b, kk, col)]) as f64;
                                want += v;
                                scale += v.abs();
                            }
                            let got = c[at(&shape.c, r, col)] as f64;
                            // f32 accumulation of exact bf16 products.
                            worst = worst.max((got - want).abs() / (scale + 1e-30));
                        }
                    }
                }
            }
            assert!(worst < 1e-5, "{name}: relative error {worst:e}");
        }
    }
}
