//! Fused kernels of the sparse convolution in `f32`: gather, GEMM and scatter in one pass,
//! for AVX-512 and for AVX2 + FMA.
//!
//! The gathered GEMMs of `conv.rs` copy each kernel offset's input rows into a buffer, let
//! matrixmultiply pack them again, multiply into a temporary and add that into the output
//! rows. Here the micro-kernel reads the input rows where they are (one pointer per row),
//! keeps an `MR x (LANES * NV)` tile of products in registers and adds it straight into the
//! output rows: no copies, no packing, no temporaries.
//!
//! **Bit-identical to the gathered path, on either instruction set.** matrixmultiply's f32
//! kernels (AVX-512 and FMA) compute every element of `A * B` as one chain of fused
//! multiply-adds over `k`, from +0, in blocks of `KC = 256` along `k`, each block's sum added
//! to C. These kernels do exactly the same per element (the chain order over `k`, the
//! 256-blocks, one rounding per add into C); the vector width only decides how many elements
//! are computed side by side, never the order of one element's sums. So the results are the
//! same bits with 16-lane AVX-512 registers, 8-lane AVX2 registers and matrixmultiply; `tests`
//! below check each kernel set that the CPU can run, and the regression fingerprints
//! (`tests/regression.rs`) the whole network. Only `k <= 256` is taken here for the input-row
//! kernel (callers fall back otherwise).
//!
//! The instruction set is chosen once per process ([`isa`]): the widest the CPU has, unless
//! the environment variable `MINKSORT_SIMD` asks for `avx2` or `off` (the gathered
//! matrixmultiply path): benchmarks compare the paths in one binary that way. A request the
//! CPU cannot run falls back to the widest set it can.

// index loops over const bounds: fully unrolled, the tiles stay in registers
#![allow(clippy::too_many_arguments, clippy::needless_range_loop)]

use std::sync::OnceLock;

/// matrixmultiply's `S_KC`: the length of one FMA chain along `k`.
pub const KC: usize = 256;

/// A set of fused kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// 16 lanes, 32 registers, masked tails.
    Avx512,
    /// 8 lanes, 16 registers, masked tails by `vmaskmov`.
    Avx2Fma,
}

impl Isa {
    /// Whether this CPU can run the set.
    pub fn supported(self) -> bool {
        match self {
            Isa::Avx512 => std::is_x86_feature_detected!("avx512f"),
            Isa::Avx2Fma => {
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
            }
        }
    }
}

/// The set for a `MINKSORT_SIMD` value: `off` none, `avx2` AVX2 + FMA when supported, anything
/// else (or nothing) the widest supported set.
fn choose(request: Option<&str>) -> Option<Isa> {
    let best = [Isa::Avx512, Isa::Avx2Fma]
        .into_iter()
        .find(|i| i.supported());
    match request.map(str::trim) {
        Some("off") => None,
        Some("avx2") if Isa::Avx2Fma.supported() => Some(Isa::Avx2Fma),
        _ => best,
    }
}

/// The kernel set of this process (see the module docs), `None` = the gathered path.
pub fn isa() -> Option<Isa> {
    static CHOSEN: OnceLock<Option<Isa>> = OnceLock::new();
    *CHOSEN.get_or_init(|| choose(std::env::var("MINKSORT_SIMD").ok().as_deref()))
}

/// Whether the fused kernels run in this process.
pub fn available() -> bool {
    isa().is_some()
}

/// `dst[d] += src[s] * B` for every pair `(s, d)`, `src` rows of `k` floats, `B` `k x n`
/// row-major, `dst` rows of `n` floats. Within one call the `d` must be distinct (one kernel
/// offset: each output row has at most one input row per offset).
///
/// # Safety
/// [`available`] must be true; every `s` must index a row of `src`, every `d` one of `dst`;
/// `k <= KC`.
pub unsafe fn accumulate_rows(
    k: usize,
    n: usize,
    src: *const f32,
    b: *const f32,
    dst: *mut f32,
    pairs: impl ExactSizeIterator<Item = (usize, usize)>,
) {
    accumulate_rows_with(chosen(), k, n, src, b, dst, pairs)
}

/// [`accumulate_rows`] with the kernels of `isa`.
///
/// # Safety
/// As [`accumulate_rows`], with `isa` [supported](Isa::supported).
pub unsafe fn accumulate_rows_with(
    isa: Isa,
    k: usize,
    n: usize,
    src: *const f32,
    b: *const f32,
    dst: *mut f32,
    pairs: impl ExactSizeIterator<Item = (usize, usize)>,
) {
    match isa {
        Isa::Avx512 => avx512::accumulate_rows(k, n, src, b, dst, pairs),
        Isa::Avx2Fma => avx2::accumulate_rows(k, n, src, b, dst, pairs),
    }
}

/// The chosen set; the fused paths are only taken when there is one.
fn chosen() -> Isa {
    isa().expect("fused kernels called without a supported instruction set")
}

/// `dw (cin x cout) += sum over pairs p < n_pairs of x[s]^T dy[d]`, `(s, d) = pair(p)`,
/// summed in `KC`-pair blocks in pair order (each block one FMA chain per element, then added
/// to `dw`), as matrixmultiply sums `X_k^T dY_k` over the gathered rows.
///
/// # Safety
/// [`available`] must be true; every pair must index rows of `x` (`cin` floats) and `dy`
/// (`cout` floats); `dw` holds `cin * cout` floats.
pub unsafe fn weight_gradient(
    cin: usize,
    cout: usize,
    x: *const f32,
    dy: *const f32,
    n_pairs: usize,
    pair: impl Fn(usize) -> (usize, usize),
    dw: *mut f32,
) {
    for b0 in (0..n_pairs).step_by(KC) {
        let block = b0..(b0 + KC).min(n_pairs);
        weight_gradient_block(cin, cout, x, dy, block, &pair, dw);
    }
}

/// One block (at most `KC` pairs, a whole block of [`weight_gradient`]'s partition) of the
/// weight gradient, added to `dw`: callers that walk several offsets' blocks interleaved
/// (to keep the rows they read in cache) get the same bits as [`weight_gradient`] as long as
/// each offset's blocks come in order.
///
/// # Safety
/// As [`weight_gradient`]; `block.len() <= KC`.
pub unsafe fn weight_gradient_block(
    cin: usize,
    cout: usize,
    x: *const f32,
    dy: *const f32,
    block: std::ops::Range<usize>,
    pair: &impl Fn(usize) -> (usize, usize),
    dw: *mut f32,
) {
    weight_gradient_block_with(chosen(), cin, cout, x, dy, block, pair, dw)
}

/// [`weight_gradient_block`] with the kernels of `isa`.
///
/// # Safety
/// As [`weight_gradient_block`], with `isa` [supported](Isa::supported).
pub unsafe fn weight_gradient_block_with(
    isa: Isa,
    cin: usize,
    cout: usize,
    x: *const f32,
    dy: *const f32,
    block: std::ops::Range<usize>,
    pair: &impl Fn(usize) -> (usize, usize),
    dw: *mut f32,
) {
    debug_assert!(block.len() <= KC);
    match isa {
        Isa::Avx512 => avx512::wgrad_block(cin, cout, x, dy, block, pair, dw),
        Isa::Avx2Fma => avx2::wgrad_block(cin, cout, x, dy, block, pair, dw),
    }
}

/// Calls the `MR x NV` instance of a micro-kernel for run-time `(mr, nv)`.
macro_rules! dispatch_tile {
    ($kernel:ident, $mr:expr, $nv:expr, $($args:expr),*) => {
        match ($mr, $nv) {
            (1, 1) => $kernel::<1, 1>($($args),*), (2, 1) => $kernel::<2, 1>($($args),*),
            (3, 1) => $kernel::<3, 1>($($args),*), (4, 1) => $kernel::<4, 1>($($args),*),
            (5, 1) => $kernel::<5, 1>($($args),*), (6, 1) => $kernel::<6, 1>($($args),*),
            (7, 1) => $kernel::<7, 1>($($args),*), (8, 1) => $kernel::<8, 1>($($args),*),
            (9, 1) => $kernel::<9, 1>($($args),*), (10, 1) => $kernel::<10, 1>($($args),*),
            (11, 1) => $kernel::<11, 1>($($args),*), (12, 1) => $kernel::<12, 1>($($args),*),
            (1, 2) => $kernel::<1, 2>($($args),*), (2, 2) => $kernel::<2, 2>($($args),*),
            (3, 2) => $kernel::<3, 2>($($args),*), (4, 2) => $kernel::<4, 2>($($args),*),
            (5, 2) => $kernel::<5, 2>($($args),*), (6, 2) => $kernel::<6, 2>($($args),*),
            (7, 2) => $kernel::<7, 2>($($args),*), (8, 2) => $kernel::<8, 2>($($args),*),
            (9, 2) => $kernel::<9, 2>($($args),*), (10, 2) => $kernel::<10, 2>($($args),*),
            (11, 2) => $kernel::<11, 2>($($args),*), (12, 2) => $kernel::<12, 2>($($args),*),
            (1, 3) => $kernel::<1, 3>($($args),*), (2, 3) => $kernel::<2, 3>($($args),*),
            (3, 3) => $kernel::<3, 3>($($args),*), (4, 3) => $kernel::<4, 3>($($args),*),
            (5, 3) => $kernel::<5, 3>($($args),*), (6, 3) => $kernel::<6, 3>($($args),*),
            (7, 3) => $kernel::<7, 3>($($args),*), (1, 4) => $kernel::<1, 4>($($args),*),
            (2, 4) => $kernel::<2, 4>($($args),*), (3, 4) => $kernel::<3, 4>($($args),*),
            (4, 4) => $kernel::<4, 4>($($args),*), (5, 4) => $kernel::<5, 4>($($args),*),
            (6, 4) => $kernel::<6, 4>($($args),*),
            _ => unreachable!("micro-kernel shape"),
        }
    };
}

/// The micro-kernels and their drivers for one instruction set. The set's module provides
/// `LANES`, `MAX_NV` (vectors per column block), `mr_for(nv)` (rows per tile within its
/// registers), `Mask`, `tail_mask(n)` and the vector primitives `zero`, `set1`, `load`,
/// `load_tail`, `fmadd`, `add`, `store`, `store_tail`, each `#[target_feature]` of the set so
/// that they inline into the kernels.
macro_rules! fused_kernels {
    ($feat:literal) => {
        /// `c[r][0..LANES nv] += a[r][0..k] * B[0..k][0..LANES nv]` for `MR` rows given by
        /// pointers; `B` row stride `ldb`; the last vector masked by `mask`.
        #[target_feature(enable = $feat)]
        unsafe fn rows_kernel<const MR: usize, const NV: usize>(
            k: usize,
            a: &[*const f32; 12],
            b: *const f32,
            ldb: usize,
            c: &[*mut f32; 12],
            mask: Mask,
        ) {
            let mut acc = [[zero(); NV]; MR];
            for p in 0..k {
                let brow = b.add(p * ldb);
                let mut w = [zero(); NV];
                for (v, wv) in w.iter_mut().enumerate() {
                    *wv = if v + 1 == NV {
                        load_tail(brow.add(LANES * v), mask)
                    } else {
                        load(brow.add(LANES * v))
                    };
                }
                for r in 0..MR {
                    let x = set1(*a[r].add(p));
                    for v in 0..NV {
                        acc[r][v] = fmadd(x, w[v], acc[r][v]);
                    }
                }
            }
            for r in 0..MR {
                for v in 0..NV {
                    let cp = c[r].add(LANES * v);
                    if v + 1 == NV {
                        store_tail(cp, mask, add(load_tail(cp, mask), acc[r][v]));
                    } else {
                        store(cp, add(load(cp), acc[r][v]));
                    }
                }
            }
        }

        /// `dw[i][j] += sum_p x[s_p][i0 + i] * dy[d_p][j0 + j]` over `block` (at most `KC`
        /// pairs), for `MR` rows `i` and `LANES NV` columns `j`; `dw` row stride `ldw`.
        #[target_feature(enable = $feat)]
        unsafe fn wgrad_kernel<const MR: usize, const NV: usize>(
            block: std::ops::Range<usize>,
            pair: &impl Fn(usize) -> (usize, usize),
            x: *const f32,
            ldx: usize,
            dy: *const f32,
            ldy: usize,
            dw: *mut f32,
            ldw: usize,
            mask: Mask,
        ) {
            let mut acc = [[zero(); NV]; MR];
            for p in block {
                let (s, d) = pair(p);
                let xr = x.add(s * ldx);
                let yr = dy.add(d * ldy);
                let mut w = [zero(); NV];
                for (v, wv) in w.iter_mut().enumerate() {
                    *wv = if v + 1 == NV {
                        load_tail(yr.add(LANES * v), mask)
                    } else {
                        load(yr.add(LANES * v))
                    };
                }
                for r in 0..MR {
                    let xv = set1(*xr.add(r));
                    for v in 0..NV {
                        acc[r][v] = fmadd(xv, w[v], acc[r][v]);
                    }
                }
            }
            for r in 0..MR {
                for v in 0..NV {
                    let cp = dw.add(r * ldw + LANES * v);
                    if v + 1 == NV {
                        store_tail(cp, mask, add(load_tail(cp, mask), acc[r][v]));
                    } else {
                        store(cp, add(load(cp), acc[r][v]));
                    }
                }
            }
        }

        /// [`super::accumulate_rows`] with this set's kernels.
        #[target_feature(enable = $feat)]
        pub(super) unsafe fn accumulate_rows(
            k: usize,
            n: usize,
            src: *const f32,
            b: *const f32,
            dst: *mut f32,
            pairs: impl ExactSizeIterator<Item = (usize, usize)>,
        ) {
            debug_assert!(k <= super::KC);
            if k == 0 || n == 0 {
                return;
            }
            let mut a = [std::ptr::null::<f32>(); 12];
            let mut c = [std::ptr::null_mut::<f32>(); 12];
            let nv_total = n.div_ceil(LANES);
            // groups of rows sized for the widest column block
            let group = mr_for(nv_total.min(MAX_NV));
            let mut pairs = pairs.peekable();
            while pairs.peek().is_some() {
                let mut m = 0;
                while m < group {
                    match pairs.next() {
                        Some((s, d)) => {
                            a[m] = src.add(s * k);
                            c[m] = dst.add(d * n);
                            m += 1;
                        }
                        None => break,
                    }
                }
                // column blocks of up to MAX_NV vectors
                let mut j = 0;
                while j < n {
                    let cols = (n - j).min(LANES * MAX_NV);
                    let nv = cols.div_ceil(LANES);
                    let mask = tail_mask(cols);
                    let mr = mr_for(nv);
                    let cj: [*mut f32; 12] = std::array::from_fn(|r| {
                        if r < m {
                            c[r].add(j)
                        } else {
                            std::ptr::null_mut()
                        }
                    });
                    let mut r0 = 0;
                    while r0 < m {
                        let rows = (m - r0).min(mr);
                        let ar: [*const f32; 12] = std::array::from_fn(|r| {
                            if r0 + r < m {
                                a[r0 + r]
                            } else {
                                std::ptr::null()
                            }
                        });
                        let cr: [*mut f32; 12] = std::array::from_fn(|r| {
                            if r0 + r < m {
                                cj[r0 + r]
                            } else {
                                std::ptr::null_mut()
                            }
                        });
                        dispatch_tile!(rows_kernel, rows, nv, k, &ar, b.add(j), n, &cr, mask);
                        r0 += rows;
                    }
                    j += cols;
                }
            }
        }

        /// One `KC` block of the weight gradient: every `MR x LANES NV` tile of `dw`, one
        /// pass each.
        #[target_feature(enable = $feat)]
        pub(super) unsafe fn wgrad_block(
            cin: usize,
            cout: usize,
            x: *const f32,
            dy: *const f32,
            block: std::ops::Range<usize>,
            pair: &impl Fn(usize) -> (usize, usize),
            dw: *mut f32,
        ) {
            let mut j = 0;
            while j < cout {
                let cols = (cout - j).min(LANES * MAX_NV);
                let nv = cols.div_ceil(LANES);
                let mask = tail_mask(cols);
                let mr = mr_for(nv);
                let mut i = 0;
                while i < cin {
                    let rows = (cin - i).min(mr);
                    dispatch_tile!(
                        wgrad_kernel,
                        rows,
                        nv,
                        block.clone(),
                        pair,
                        x.add(i),
                        cin,
                        dy.add(j),
                        cout,
                        dw.add(i * cout + j),
                        cout,
                        mask
                    );
                    i += rows;
                }
                j += cols;
            }
        }
    };
}

/// The unmasked vector primitives of one instruction set (`zero`, `set1`, `load`, `fmadd`,
/// `add`, `store`), each `#[target_feature]` of the set so that they inline into its kernels.
macro_rules! vector_primitives {
    ($feat:literal, $v:ty, $zero:ident, $set1:ident, $load:ident, $fmadd:ident, $add:ident, $store:ident) => {
        #[inline]
        #[target_feature(enable = $feat)]
        unsafe fn zero() -> $v {
            $zero()
        }
        #[inline]
        #[target_feature(enable = $feat)]
        unsafe fn set1(x: f32) -> $v {
            $set1(x)
        }
        #[inline]
        #[target_feature(enable = $feat)]
        unsafe fn load(p: *const f32) -> $v {
            $load(p)
        }
        #[inline]
        #[target_feature(enable = $feat)]
        unsafe fn fmadd(a: $v, b: $v, c: $v) -> $v {
            $fmadd(a, b, c)
        }
        #[inline]
        #[target_feature(enable = $feat)]
        unsafe fn add(a: $v, b: $v) -> $v {
            $add(a, b)
        }
        #[inline]
        #[target_feature(enable = $feat)]
        unsafe fn store(p: *mut f32, v: $v) {
            $store(p, v)
        }
    };
}

/// 16-lane kernels: up to 4 vectors (64 columns) per tile, 32 zmm registers.
mod avx512 {
    use std::arch::x86_64::*;

    const LANES: usize = 16;
    const MAX_NV: usize = 4;
    type Mask = __mmask16;

    /// Rows of registers for `nv` vectors: the accumulators `mr * nv` plus `nv` weights plus
    /// a broadcast stay within the 32 zmm registers.
    #[inline]
    fn mr_for(nv: usize) -> usize {
        match nv {
            1 | 2 => 12,
            3 => 7,
            _ => 6,
        }
    }

    /// Lane mask of the last vector of `n` columns.
    #[inline]
    fn tail_mask(n: usize) -> Mask {
        let r = n % LANES;
        if r == 0 {
            0xffff
        } else {
            ((1u32 << r) - 1) as Mask
        }
    }

    vector_primitives!(
        "avx512f",
        __m512,
        _mm512_setzero_ps,
        _mm512_set1_ps,
        _mm512_loadu_ps,
        _mm512_fmadd_ps,
        _mm512_add_ps,
        _mm512_storeu_ps
    );

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn load_tail(p: *const f32, m: Mask) -> __m512 {
        _mm512_maskz_loadu_ps(m, p)
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn store_tail(p: *mut f32, m: Mask, v: __m512) {
        _mm512_mask_storeu_ps(p, m, v)
    }

    fused_kernels!("avx512f");
}

/// 8-lane kernels: up to 2 vectors (16 columns) per tile, 16 ymm registers.
mod avx2 {
    use std::arch::x86_64::*;

    const LANES: usize = 8;
    const MAX_NV: usize = 2;
    type Mask = __m256i;

    /// Rows of registers for `nv` vectors: 12 x 1 or 6 x 2 accumulators plus the weights and
    /// a broadcast stay within the 16 ymm registers.
    #[inline]
    fn mr_for(nv: usize) -> usize {
        match nv {
            1 => 12,
            _ => 6,
        }
    }

    /// Lane mask (all bits set = lane taken) of the last vector of `n` columns.
    #[inline]
    fn tail_mask(n: usize) -> Mask {
        // the 8 lanes starting at 8 - r hold r set lanes followed by 8 - r clear ones
        const LANE_BITS: [i32; 16] = [-1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0];
        let r = match n % LANES {
            0 => LANES,
            r => r,
        };
        // SAFETY: 8 - r + 8 <= 16 elements; unaligned load of plain integers (SSE2/AVX are
        // part of every CPU this module runs on, checked with AVX2 before any kernel runs)
        unsafe { std::ptr::read_unaligned(LANE_BITS.as_ptr().add(LANES - r) as *const __m256i) }
    }

    vector_primitives!(
        "avx2,fma",
        __m256,
        _mm256_setzero_ps,
        _mm256_set1_ps,
        _mm256_loadu_ps,
        _mm256_fmadd_ps,
        _mm256_add_ps,
        _mm256_storeu_ps
    );

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load_tail(p: *const f32, m: Mask) -> __m256 {
        _mm256_maskload_ps(p, m)
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn store_tail(p: *mut f32, m: Mask, v: __m256) {
        _mm256_maskstore_ps(p, m, v)
    }

    fused_kernels!("avx2,fma");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::float::{gemm, Trans};

    fn data(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| {
                let v = (i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 8;
                (v % 2001) as f32 / 1000.0 - 1.0 + 1e-3 * ((v % 7) as f32)
            })
            .collect()
    }

    /// `MINKSORT_SIMD=off` turns the fused kernels off for the whole process (read once, at
    /// the first use): checked in a child process of this test binary, which runs only this
    /// test with the variable set.
    #[test]
    fn simd_off_in_the_environment_turns_the_fused_kernels_off() {
        const NAME: &str = "simd::tests::simd_off_in_the_environment_turns_the_fused_kernels_off";
        if std::env::var("MINKSORT_SIMD").as_deref() == Ok("off") {
            assert_eq!((isa(), available()), (None, false));
            return;
        }
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args([NAME, "--exact", "--test-threads", "1"])
            .env("MINKSORT_SIMD", "off")
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{stdout}");
        assert!(
            stdout.contains("1 passed"),
            "the child ran no test: {stdout}"
        );
        // and in this process, without the variable, the choice is the CPU's best set
        if std::env::var_os("MINKSORT_SIMD").is_none() {
            assert_eq!(isa(), choose(None));
            assert_eq!(available(), isa().is_some());
        }
    }

    /// Every kernel set this CPU can run (each is checked against matrixmultiply, whichever
    /// one the process chose).
    fn supported_sets() -> Vec<Isa> {
        [Isa::Avx512, Isa::Avx2Fma]
            .into_iter()
            .filter(|i| i.supported())
            .collect()
    }

    #[test]
    fn rows_kernel_matches_matrixmultiply_bit_for_bit() {
        for isa in supported_sets() {
            rows_kernel_matches(isa);
        }
    }

    fn rows_kernel_matches(isa: Isa) {
        for &(k, n) in &[
            (6, 32),
            (32, 32),
            (32, 64),
            (64, 128),
            (7, 20),
            (40, 8),
            (256, 50),
            (3, 5),
            (12, 13),
            (9, 24),
        ] {
            let rows = 53;
            let src = data(rows * k, 1);
            let b = data(k * n, 2);
            let pairs: Vec<(usize, usize)> = (0..rows).map(|i| ((i * 17) % rows, i)).collect();
            let mut want = data(rows * n, 3);
            let mut got = want.clone();
            for &(s, d) in &pairs {
                let mut t = vec![0.0f32; n];
                gemm(
                    Trans::None,
                    1,
                    k,
                    n,
                    &src[s * k..(s + 1) * k],
                    &b,
                    0.0,
                    &mut t,
                );
                for (y, v) in want[d * n..(d + 1) * n].iter_mut().zip(&t) {
                    *y += *v;
                }
            }
            // matrixmultiply over many rows at once gives the same bits as row by row
            let g: Vec<f32> = pairs
                .iter()
                .flat_map(|&(s, _)| src[s * k..(s + 1) * k].to_vec())
                .collect();
            let mut t = vec![0.0f32; rows * n];
            gemm(Trans::None, rows, k, n, &g, &b, 0.0, &mut t);
            let mut want2 = data(rows * n, 3);
            for (r, &(_, d)) in pairs.iter().enumerate() {
                for (y, v) in want2[d * n..(d + 1) * n].iter_mut().zip(&t[r * n..]) {
                    *y += *v;
                }
            }
            assert_eq!(want, want2);
            unsafe {
                accumulate_rows_with(
                    isa,
                    k,
                    n,
                    src.as_ptr(),
                    b.as_ptr(),
                    got.as_mut_ptr(),
                    pairs.iter().copied(),
                )
            };
            assert_eq!(got, want, "{isa:?} k {k} n {n}");
        }
    }

    #[test]
    fn weight_gradient_matches_matrixmultiply_bit_for_bit() {
        for isa in supported_sets() {
            weight_gradient_matches(isa);
        }
    }

    fn weight_gradient_matches(isa: Isa) {
        for &(cin, cout, np) in &[
            (6, 32, 1000),
            (32, 64, 700),
            (128, 128, 300),
            (5, 20, 513),
            (13, 3, 260),
            (7, 9, 40),
        ] {
            let (ns, nd) = (97, 89);
            let x = data(ns * cin, 4);
            let dy = data(nd * cout, 5);
            let pairs: Vec<(u32, u32)> = (0..np)
                .map(|i| (((i * 31) % ns) as u32, ((i * 7) % nd) as u32))
                .collect();
            let gx: Vec<f32> = pairs
                .iter()
                .flat_map(|&(s, _)| x[s as usize * cin..(s as usize + 1) * cin].to_vec())
                .collect();
            let gy: Vec<f32> = pairs
                .iter()
                .flat_map(|&(_, d)| dy[d as usize * cout..(d as usize + 1) * cout].to_vec())
                .collect();
            let mut want = vec![0.0f32; cin * cout];
            gemm(Trans::A, cin, np, cout, &gx, &gy, 0.0, &mut want);
            let mut got = vec![0.0f32; cin * cout];
            let pair = |p: usize| (pairs[p].0 as usize, pairs[p].1 as usize);
            for b0 in (0..np).step_by(KC) {
                unsafe {
                    weight_gradient_block_with(
                        isa,
                        cin,
                        cout,
                        x.as_ptr(),
                        dy.as_ptr(),
                        b0..(b0 + KC).min(np),
                        &pair,
                        got.as_mut_ptr(),
                    )
                };
            }
            assert_eq!(got, want, "{isa:?} cin {cin} cout {cout} pairs {np}");
        }
    }

    #[test]
    fn the_environment_picks_a_supported_set_or_none() {
        assert_eq!(choose(Some("off")), None);
        let best = supported_sets().first().copied();
        assert_eq!(choose(None), best);
        assert_eq!(choose(Some("auto")), best);
        // a request the CPU cannot run falls back to the widest it can
        let avx2 = Isa::Avx2Fma.supported().then_some(Isa::Avx2Fma).or(best);
        assert_eq!(choose(Some("avx2")), avx2);
        assert_eq!(choose(Some(" off ")), None);
    }
}
