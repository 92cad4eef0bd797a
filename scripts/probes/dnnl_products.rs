//! Probe behind the README's note on where oneDNN's products lose in the Transformer's bf16
//! training (built as the crate's example `dnnl_products`, loading oneDNN at run time; x86_64
//! Linux with Debian's libdnnl2, oneDNN 2.6, on a CPU with AMX-BF16):
//!
//!     cargo build --release --example dnnl_products
//!     OMP_NUM_THREADS=1 taskset -c 0 target/release/examples/dnnl_products
//!
//! On one core with warm operands it times:
//! - the batched attention products of one call (2 samples x 8 heads of 64 x 64 x 64) in the
//!   workbench's layouts (each head's rows strided through the `[b T, h dk]` matrix) and with
//!   each head's operands and output dense, and the dense output scattered back into the
//!   `[b T, h dk]` layout that the next products read;
//! - the products whose second operand is a weight, at a micro-batch's 128 rows, with that
//!   operand in the plain row-major layout the workbench passes (oneDNN repacks it on every
//!   call) and in the blocked layout oneDNN picks for itself (`format_tag::any`, reordered
//!   once), and with an output row stride wider than the output (which oneDNN 2.6 takes off
//!   its AMX kernel, onto `gemm:jit`); both layouts are checked to give the same numbers.
use std::ffi::{c_char, c_int, c_void};
use std::time::Instant;

type Handle = *mut c_void;

#[repr(C)]
struct ExecArg {
    arg: c_int,
    memory: Handle,
}

#[repr(C, align(64))]
struct Md([u8; 2048]);

/// oneDNN's functions, loaded at run time from `libdnnl.so.2` (as the workbench loads it), so
/// that the probe builds where oneDNN is not installed: each `fn` below becomes an `unsafe fn`
/// of the same name that calls through the loaded pointer.
macro_rules! dnnl_fns {
    ($( fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty; )*) => {
        #[allow(non_snake_case)]
        struct Lib {
            _lib: libloading::Library,
            $( $name: unsafe extern "C" fn($($ty),*) -> $ret, )*
        }
        fn lib() -> &'static Lib {
            static LIB: std::sync::OnceLock<Lib> = std::sync::OnceLock::new();
            LIB.get_or_init(|| {
                // SAFETY: loading oneDNN runs its initialisers, which have no preconditions;
                // each symbol is read with the signature oneDNN 2's headers give it.
                unsafe {
                    let lib = libloading::Library::new("libdnnl.so.2")
                        .expect("this probe needs oneDNN 2 (Debian's libdnnl2)");
                    $( let $name = *lib
                        .get::<unsafe extern "C" fn($($ty),*) -> $ret>(
                            concat!(stringify!($name), "\0").as_bytes(),
                        )
                        .expect(stringify!($name)); )*
                    Lib { _lib: lib, $($name,)* }
                }
            })
        }
        $(
            unsafe fn $name($($arg: $ty),*) -> $ret {
                // SAFETY: the caller upholds oneDNN's contract for this function.
                unsafe { (lib().$name)($($arg),*) }
            }
        )*
    };
}

dnnl_fns! {
    fn dnnl_engine_create(e: *mut Handle, kind: c_int, index: usize) -> c_int;
    fn dnnl_stream_create(s: *mut Handle, e: Handle, flags: u32) -> c_int;
    fn dnnl_stream_wait(s: Handle) -> c_int;
    fn dnnl_memory_desc_init_by_strides(
        md: *mut c_void,
        nd: c_int,
        dims: *const i64,
        dt: c_int,
        strides: *const i64,
    ) -> c_int;
    fn dnnl_memory_desc_init_by_tag(
        md: *mut c_void,
        nd: c_int,
        dims: *const i64,
        dt: c_int,
        tag: c_int,
    ) -> c_int;
    fn dnnl_memory_desc_get_size(md: *const c_void) -> usize;
    fn dnnl_matmul_desc_init(
        d: *mut c_void,
        s: *const c_void,
        w: *const c_void,
        b: *const c_void,
        dst: *const c_void,
    ) -> c_int;
    fn dnnl_primitive_desc_create(
        pd: *mut Handle,
        d: *const c_void,
        attr: Handle,
        e: Handle,
        hint: Handle,
    ) -> c_int;
    fn dnnl_primitive_desc_query(pd: Handle, what: c_int, i: c_int, r: *mut c_void) -> c_int;
    fn dnnl_primitive_desc_query_md(pd: Handle, what: c_int, i: c_int) -> *const c_void;
    fn dnnl_reorder_primitive_desc_create(
        pd: *mut Handle,
        src: *const c_void,
        se: Handle,
        dst: *const c_void,
        de: Handle,
        attr: Handle,
    ) -> c_int;
    fn dnnl_primitive_create(p: *mut Handle, pd: Handle) -> c_int;
    fn dnnl_primitive_execute(p: Handle, s: Handle, n: c_int, a: *const ExecArg) -> c_int;
    fn dnnl_memory_create(m: *mut Handle, md: *const c_void, e: Handle, h: *mut c_void) -> c_int;
}

const BF16: c_int = 2;
const F32: c_int = 3;
const ANY: c_int = 1;
const WEIGHTS_MD: c_int = 131;

fn ok(s: c_int, what: &str) {
    assert_eq!(s, 0, "{what}");
}

fn bf16(x: f32) -> u16 {
    let b = x.to_bits();
    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
}

struct Product {
    p: Handle,
    kernel: String,
    wmd: *const c_void,
    pd: Handle,
}

/// `[m x k] . [k x n]` (`[n x k]^T` when `tb`), weights plain or `any`.
unsafe fn product(
    e: Handle,
    m: usize,
    n: usize,
    k: usize,
    tb: bool,
    any: bool,
    ldc: usize,
) -> Product {
    unsafe {
        let mut s = Box::new(Md([0; 2048]));
        let mut w = Box::new(Md([0; 2048]));
        let mut d = Box::new(Md([0; 2048]));
        let mut desc = vec![0u8; 8192];
        let sd = [m as i64, k as i64];
        let wd = [k as i64, n as i64];
        let dd = [m as i64, n as i64];
        let ss = [k as i64, 1];
        let ws = if tb { [1, k as i64] } else { [n as i64, 1] };
        let ds = [ldc as i64, 1];
        let sp = s.0.as_mut_ptr() as *mut c_void;
        let wp = w.0.as_mut_ptr() as *mut c_void;
        let dp = d.0.as_mut_ptr() as *mut c_void;
        ok(
            dnnl_memory_desc_init_by_strides(sp, 2, sd.as_ptr(), BF16, ss.as_ptr()),
            "src",
        );
        if any {
            ok(
                dnnl_memory_desc_init_by_tag(wp, 2, wd.as_ptr(), BF16, ANY),
                "w any",
            );
        } else {
            ok(
                dnnl_memory_desc_init_by_strides(wp, 2, wd.as_ptr(), BF16, ws.as_ptr()),
                "w",
            );
        }
        ok(
            dnnl_memory_desc_init_by_strides(dp, 2, dd.as_ptr(), F32, ds.as_ptr()),
            "dst",
        );
        let dsc = desc.as_mut_ptr() as *mut c_void;
        ok(
            dnnl_matmul_desc_init(dsc, sp, wp, std::ptr::null(), dp),
            "desc",
        );
        let mut pd: Handle = std::ptr::null_mut();
        ok(
            dnnl_primitive_desc_create(&mut pd, dsc, std::ptr::null_mut(), e, std::ptr::null_mut()),
            "pd",
        );
        let mut info: *const c_char = std::ptr::null();
        dnnl_primitive_desc_query(pd, 8, 0, &mut info as *mut _ as *mut c_void);
        let kernel = std::ffi::CStr::from_ptr(info)
            .to_string_lossy()
            .into_owned();
        let mut p: Handle = std::ptr::null_mut();
        ok(dnnl_primitive_create(&mut p, pd), "primitive");
        let wmd = dnnl_primitive_desc_query_md(pd, WEIGHTS_MD, 0);
        std::mem::forget((s, w, d, desc));
        Product { p, kernel, wmd, pd }
    }
}

unsafe fn mem(e: Handle, md: *const c_void, data: *mut c_void) -> Handle {
    let mut h: Handle = std::ptr::null_mut();
    unsafe { ok(dnnl_memory_create(&mut h, md, e, data), "memory") };
    h
}

/// amx-bf16 and amx-tile (CPUID.(7,0):EDX bits 22 and 24), as the workbench asks.
fn amx_bf16() -> bool {
    use std::arch::x86_64::__cpuid_count;
    if __cpuid_count(0, 0).eax < 7 {
        return false;
    }
    let edx = __cpuid_count(7, 0).edx;
    edx & (1 << 22) != 0 && edx & (1 << 24) != 0
}

fn main() {
    assert!(
        amx_bf16(),
        "this probe needs a CPU with AMX-BF16 (oneDNN picks its bf16 kernels by the CPU)"
    );
    unsafe {
        let mut e: Handle = std::ptr::null_mut();
        ok(dnnl_engine_create(&mut e, 1, 0), "engine");
        let mut st: Handle = std::ptr::null_mut();
        ok(dnnl_stream_create(&mut st, e, 1), "stream");
        batched(e, st);
        println!("m x k . k x n (weights), one core, warm operands; us per call, best of 5 x 2000");
        for &(m, n, k, tb, ldc) in &[
            (128usize, 512usize, 64usize, false, 512usize),
            (128, 256, 64, false, 256),
            (128, 256, 64, false, 512),
            (128, 128, 64, false, 512),
            (128, 64, 512, false, 64),
            (128, 64, 512, true, 64),
            (128, 512, 64, true, 512),
            (128, 256, 64, true, 512),
            (512, 512, 64, false, 512),
            (512, 256, 64, false, 512),
        ] {
            let mut seed = 1u64;
            let mut rnd = || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                bf16(((seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5)
            };
            let a: Vec<u16> = (0..m * k).map(|_| rnd()).collect();
            let w: Vec<u16> = (0..k * n).map(|_| rnd()).collect();
            let mut outs = Vec::new();
            let mut line = format!(
                "{m}x{k} . {k}x{n}{} (ldc {ldc}):",
                if tb { "^T" } else { "" }
            );
            for any in [false, true] {
                let pr = product(e, m, n, k, tb, any, ldc);
                // The weights in the layout the product reads (reordered once when `any`).
                let mut packed: Vec<u8>;
                let wptr: *mut c_void = if any {
                    let mut plain = Box::new(Md([0; 2048]));
                    let wd = [k as i64, n as i64];
                    let ws = if tb { [1, k as i64] } else { [n as i64, 1] };
                    let pp = plain.0.as_mut_ptr() as *mut c_void;
                    ok(
                        dnnl_memory_desc_init_by_strides(pp, 2, wd.as_ptr(), BF16, ws.as_ptr()),
                        "plain",
                    );
                    packed = vec![0u8; dnnl_memory_desc_get_size(pr.wmd) + 64];
                    let off = packed.as_ptr().align_offset(64);
                    let dst = packed.as_mut_ptr().add(off) as *mut c_void;
                    let mut rpd: Handle = std::ptr::null_mut();
                    ok(
                        dnnl_reorder_primitive_desc_create(
                            &mut rpd,
                            pp,
                            e,
                            pr.wmd,
                            e,
                            std::ptr::null_mut(),
                        ),
                        "rpd",
                    );
                    let mut r: Handle = std::ptr::null_mut();
                    ok(dnnl_primitive_create(&mut r, rpd), "reorder");
                    let args = [
                        ExecArg {
                            arg: 1,
                            memory: mem(e, pp, w.as_ptr() as *mut c_void),
                        },
                        ExecArg {
                            arg: 17,
                            memory: mem(e, pr.wmd, dst),
                        },
                    ];
                    ok(
                        dnnl_primitive_execute(r, st, 2, args.as_ptr()),
                        "reorder run",
                    );
                    ok(dnnl_stream_wait(st), "wait");
                    dst
                } else {
                    packed = Vec::new();
                    w.as_ptr() as *mut c_void
                };
                let _ = &packed;
                let smd = dnnl_primitive_desc_query_md(pr.pd, 129, 0);
                let dmd = dnnl_primitive_desc_query_md(pr.pd, 133, 0);
                let mut c = vec![0f32; m * ldc];
                let args = [
                    ExecArg {
                        arg: 1,
                        memory: mem(e, smd, a.as_ptr() as *mut c_void),
                    },
                    ExecArg {
                        arg: 33,
                        memory: mem(e, pr.wmd, wptr),
                    },
                    ExecArg {
                        arg: 17,
                        memory: mem(e, dmd, c.as_mut_ptr() as *mut c_void),
                    },
                ];
                let mut best = f64::MAX;
                for _ in 0..5 {
                    let t = Instant::now();
                    for _ in 0..2000 {
                        ok(dnnl_primitive_execute(pr.p, st, 3, args.as_ptr()), "run");
                        ok(dnnl_stream_wait(st), "wait");
                    }
                    best = best.min(t.elapsed().as_secs_f64() / 2000.0);
                }
                let gf = 2.0 * (m * n * k) as f64 / best / 1e9;
                line += &format!(
                    "  {} {:.2} us ({gf:.0} GFLOP/s, {})",
                    if any { "blocked" } else { "plain" },
                    best * 1e6,
                    pr.kernel
                );
                outs.push(c);
            }
            let same = outs[0] == outs[1];
            println!("{line}  same numbers: {same}");
        }
    }
}

/// The Transformer's batched attention products (2 samples x 8 heads of 64 x 64 x 64), warm,
/// in the workbench's strided layouts and with each head's operands dense.
unsafe fn batched(e: Handle, st: Handle) {
    unsafe {
        let (b, h, t, dk) = (2usize, 8usize, 64usize, 64usize);
        let inner = h * dk;
        let heads = [t * inner, dk, inner, 1];
        let heads_t = [t * inner, dk, 1, inner];
        let square = [h * t * t, t * t, t, 1];
        let dense = [h * t * dk, t * dk, dk, 1];
        let padded = [t * (inner + 16), dk, inner + 16, 1];
        let dense_t = [h * t * dk, t * dk, 1, dk];
        for (name, sa, sb, sc) in [
            ("q k^T, strided heads", heads, heads_t, square),
            ("q k^T, dense heads", dense, dense_t, square),
            ("p v, strided heads", square, heads, heads),
            ("p v, dense heads", square, dense, dense),
            ("p v, dense v, strided o", square, dense, heads),
            ("p v, strided v, o padded to 528", square, heads, padded),
            ("p v, dense v, o padded to 528", square, dense, padded),
            (
                "p^T v, strided v, o padded to 528",
                [h * t * t, t * t, 1, t],
                heads,
                padded,
            ),
            (
                "p^T v, strided heads",
                [h * t * t, t * t, 1, t],
                heads,
                heads,
            ),
            (
                "p^T v, dense v, strided o",
                [h * t * t, t * t, 1, t],
                dense,
                heads,
            ),
            ("p^T v, dense heads", [h * t * t, t * t, 1, t], dense, dense),
        ] {
            let mut mds: Vec<Box<Md>> = (0..3).map(|_| Box::new(Md([0; 2048]))).collect();
            let dims = [b as i64, h as i64, t as i64, t as i64];
            for (i, (stv, dt)) in [(sa, BF16), (sb, BF16), (sc, F32)].into_iter().enumerate() {
                let stv: Vec<i64> = stv.iter().map(|&x| x as i64).collect();
                ok(
                    dnnl_memory_desc_init_by_strides(
                        mds[i].0.as_mut_ptr() as *mut c_void,
                        4,
                        dims.as_ptr(),
                        dt,
                        stv.as_ptr(),
                    ),
                    "md",
                );
            }
            let mut desc = vec![0u8; 8192];
            let dsc = desc.as_mut_ptr() as *mut c_void;
            let ptr = |i: usize, m: &Vec<Box<Md>>| m[i].0.as_ptr() as *const c_void;
            ok(
                dnnl_matmul_desc_init(
                    dsc,
                    ptr(0, &mds),
                    ptr(1, &mds),
                    std::ptr::null(),
                    ptr(2, &mds),
                ),
                "desc",
            );
            let mut pd: Handle = std::ptr::null_mut();
            ok(
                dnnl_primitive_desc_create(
                    &mut pd,
                    dsc,
                    std::ptr::null_mut(),
                    e,
                    std::ptr::null_mut(),
                ),
                "pd",
            );
            let mut info: *const c_char = std::ptr::null();
            dnnl_primitive_desc_query(pd, 8, 0, &mut info as *mut _ as *mut c_void);
            let kernel = std::ffi::CStr::from_ptr(info)
                .to_string_lossy()
                .into_owned();
            let mut p: Handle = std::ptr::null_mut();
            ok(dnnl_primitive_create(&mut p, pd), "primitive");
            let a = vec![0x3f80u16; b * h * t * t.max(inner)];
            let w = vec![0x3f80u16; b * h * t * t.max(inner)];
            let mut c = vec![0f32; b * h * t * t.max(inner + 16)];
            let args = [
                ExecArg {
                    arg: 1,
                    memory: mem(e, ptr(0, &mds), a.as_ptr() as *mut c_void),
                },
                ExecArg {
                    arg: 33,
                    memory: mem(e, ptr(1, &mds), w.as_ptr() as *mut c_void),
                },
                ExecArg {
                    arg: 17,
                    memory: mem(e, ptr(2, &mds), c.as_mut_ptr() as *mut c_void),
                },
            ];
            let mut best = f64::MAX;
            for _ in 0..5 {
                let t0 = Instant::now();
                for _ in 0..1000 {
                    ok(dnnl_primitive_execute(p, st, 3, args.as_ptr()), "run");
                    ok(dnnl_stream_wait(st), "wait");
                }
                best = best.min(t0.elapsed().as_secs_f64() / 1000.0);
            }
            let gf = 2.0 * (b * h * t * t * dk) as f64 / best / 1e9;
            println!(
                "batched {name}: {:.2} us a call ({gf:.0} GFLOP/s, {kernel})",
                best * 1e6
            );
            if sc == dense {
                // The dense heads scattered into the strided `[b T, h dk]` layout after the
                // product, as a consumer would need them.
                let mut out = vec![0f32; b * t * inner];
                let mut best_copy = f64::MAX;
                for _ in 0..5 {
                    let t0 = Instant::now();
                    for _ in 0..1000 {
                        ok(dnnl_primitive_execute(p, st, 3, args.as_ptr()), "run");
                        ok(dnnl_stream_wait(st), "wait");
                        for s in 0..b {
                            for row in 0..t {
                                let dst = &mut out[(s * t + row) * inner..][..inner];
                                for hh in 0..h {
                                    let src = &c[((s * h + hh) * t + row) * dk..][..dk];
                                    dst[hh * dk..(hh + 1) * dk].copy_from_slice(src);
                                }
                            }
                        }
                        std::hint::black_box(&mut out);
                    }
                    best_copy = best_copy.min(t0.elapsed().as_secs_f64() / 1000.0);
                }
                println!(
                    "  with the heads scattered to [b T, h dk] after it: {:.2} us",
                    best_copy * 1e6
                );
            }
            std::mem::forget(mds);
        }
    }
}
