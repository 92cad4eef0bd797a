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
        let engine = l.engine as Handle;
        let mut smd = Blob::<MEMORY_DESC_BYTES>::boxed();
        let mut wmd = Blob::<MEMORY_DESC_BYTES>::boxed();
        let mut dmd = Blob::<MEMORY_DESC_BYTES>::boxed();
        let mut desc = Blob::<MATMUL_DESC_BYTES>::boxed();
        let dims = |a: usize, b: usize| -> Dims {
            let mut d = [0i64; 12];
            d[0] = a as i64;
            d[1] = b as i64;
            d
        };
        // SAFETY: every pointer is to a live buffer at least as large as the struct oneDNN
        // writes or reads there; handles come from oneDNN's own constructors.
        unsafe {
            let a_strides = if ta { dims(1, m) } else { dims(k, 1) };
            let b_strides = if tb { dims(1, k) } else { dims(n, 1) };
            check(
                (l.md_init_by_strides)(
                    smd.ptr(),
                    2,
                    dims(m, k).as_ptr(),
                    DT_BF16,
                    a_strides.as_ptr(),
                ),
                "memory desc (src)",
            )?;
            check(
                (l.md_init_by_strides)(
                    wmd.ptr(),
                    2,
                    dims(k, n).as_ptr(),
                    DT_BF16,
                    b_strides.as_ptr(),
                ),
                "memory desc (weights)",
            )?;
            check(
                (l.md_init_by_strides)(
                    dmd.ptr(),
                    2,
                    dims(m, n).as_ptr(),
                    DT_F32,
                    dims(ldc, 1).as_ptr(),
                ),
                "memory desc (dst)",
            )?;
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

/// This thread's stream and primitives.
struct ThreadState {
    stream: Handle,
    primitives: HashMap<Shape, Primitive>,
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
            });
        }
        let state = st.as_mut().expect("initialised above");
        let key = (m, n, k, ta, tb, ldc, acc);
        let p = match state.primitives.entry(key) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(Primitive::new(l, m, n, k, ta, tb, ldc, acc)?)
            }
        };
        // SAFETY: the three buffers are at least as large as the memory descriptors the
        // primitive was made with (asserted above) and live until the stream has finished.
        unsafe {
            check(
                (l.memory_set_data_handle)(p.src, a.as_ptr() as *mut c_void),
                "set src",
            )?;
            check(
                (l.memory_set_data_handle)(p.weights, b.as_ptr() as *mut c_void),
                "set weights",
            )?;
            check(
                (l.memory_set_data_handle)(p.dst, c.as_mut_ptr() as *mut c_void),
                "set dst",
            )?;
            let args = [
                ExecArg {
                    arg: ARG_SRC,
                    memory: p.src,
                },
                ExecArg {
                    arg: ARG_WEIGHTS,
                    memory: p.weights,
                },
                ExecArg {
                    arg: ARG_DST,
                    memory: p.dst,
                },
            ];
            check(
                (l.primitive_execute)(p.primitive, state.stream, 3, args.as_ptr()),
                "dnnl_primitive_execute",
            )?;
            check((l.stream_wait)(state.stream), "dnnl_stream_wait")
        }
    })
}
