//! Sparse 3x3x3 convolution: gather - GEMM - scatter, forward and backward.
//!
//! Forward: the output rows are cut into chunks that rayon runs in parallel; for each kernel
//! offset, the chunk's pairs (a contiguous run, pairs are sorted by output row) gather their
//! input rows, one GEMM with that offset's `cin x cout` weight, and a scatter-add into the
//! chunk. Chunks own disjoint output rows, so there are no races and every row is summed in
//! the same order whatever the thread count (bit-identical results).
//! Input gradient: the same kernel over the transposed map with the weights read transposed.
//! Weight gradient: one `X_k^T * dY_k` GEMM per offset, the offsets in parallel.
//!
//! In f32 on CPUs with AVX-512F or AVX2 + FMA the same passes run fused ([`crate::simd`]): rows read in
//! place, no gather buffers, no packing, no temporaries, and the weight gradient walks all
//! offsets along the output rows together; the results are the same bits.

use crate::float::{gemm, Float, Trans};
use crate::kernel_map::{Rulebook, KERNEL_VOLUME};
use rayon::prelude::*;

/// Output rows per parallel task: about four tasks per thread (load balance) but at least
/// 128 rows (GEMMs big enough to amortise packing).
fn chunk_rows(n_dst: usize) -> usize {
    let tasks = 4 * rayon::current_num_threads().max(1);
    n_dst.div_ceil(tasks).max(128)
}

/// Pairs per GEMM in the weight gradient (bounds the gather buffers).
const WGRAD_BLOCK: usize = 4096;

/// Centre offset of the 3x3x3 kernel.
const CENTRE: usize = KERNEL_VOLUME / 2;

/// `out[dst] += sum_k src[src_k] * W_k'` over `map`, with `W_k` stored `c_a x c_b` at
/// `w[k * c_a * c_b..]`. `transpose_w = false`: `src` has `c_a` channels, out `c_b`;
/// `true`: `src` has `c_b` channels and `W_k^T` is applied, out has `c_a`.
pub fn gather_gemm_scatter<F: Float>(
    src: &[F],
    map: &Rulebook,
    w: &[F],
    c_a: usize,
    c_b: usize,
    transpose_w: bool,
) -> Vec<F> {
    let mut out = Vec::new();
    gather_gemm_scatter_into(src, map, w, c_a, c_b, transpose_w, &mut out);
    out
}

/// [`gather_gemm_scatter`] into `out` (resized; its allocation is reused).
pub fn gather_gemm_scatter_into<F: Float>(
    src: &[F],
    map: &Rulebook,
    w: &[F],
    c_a: usize,
    c_b: usize,
    transpose_w: bool,
    out: &mut Vec<F>,
) {
    let (c_src, c_dst) = if transpose_w { (c_b, c_a) } else { (c_a, c_b) };
    assert_eq!(
        src.len(),
        map.n_src * c_src,
        "conv: input rows do not match the kernel map"
    );
    assert_eq!(
        w.len(),
        KERNEL_VOLUME * c_a * c_b,
        "conv: weight has the wrong size"
    );
    out.clear();
    out.resize(map.n_dst * c_dst, F::ZERO);
    if map.n_dst == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if c_src <= crate::simd::KC && crate::simd::available() {
        if let (Some(src), Some(w), Some(o)) = (as_f32(src), as_f32(w), as_f32_mut(out)) {
            fused_f32(src, map, w, c_a, c_b, transpose_w, o);
            return;
        }
    }
    let rows = chunk_rows(map.n_dst);
    let tr = if transpose_w { Trans::B } else { Trans::None };
    out.par_chunks_mut(rows * c_dst)
        .enumerate()
        .for_each(|(ci, chunk)| {
            let r0 = (ci * rows) as u32;
            let r1 = r0 + (chunk.len() / c_dst) as u32;
            let mut g: Vec<F> = Vec::new();
            let mut t: Vec<F> = Vec::new();
            if map.same_rows {
                // identity centre offset: rows r0..r1 of src map to the chunk itself
                let wk = &w[CENTRE * c_a * c_b..(CENTRE + 1) * c_a * c_b];
                let n = (r1 - r0) as usize;
                gemm(
                    tr,
                    n,
                    c_src,
                    c_dst,
                    &src[r0 as usize * c_src..r1 as usize * c_src],
                    wk,
                    F::ONE,
                    chunk,
                );
            }
            for k in 0..KERNEL_VOLUME {
                if map.same_rows && k == CENTRE {
                    continue;
                }
                let pk = map.offset_pairs(k);
                let a = pk.partition_point(|p| p.1 < r0);
                let b = pk.partition_point(|p| p.1 < r1);
                if a == b {
                    continue;
                }
                let run = &pk[a..b];
                let n = run.len();
                g.clear();
                for &(s, _) in run {
                    let s = s as usize;
                    g.extend_from_slice(&src[s * c_src..(s + 1) * c_src]);
                }
                t.clear();
                t.resize(n * c_dst, F::ZERO);
                let wk = &w[k * c_a * c_b..(k + 1) * c_a * c_b];
                gemm(tr, n, c_src, c_dst, &g, wk, F::ZERO, &mut t);
                for (row, &(_, d)) in run.iter().enumerate() {
                    let o = (d - r0) as usize * c_dst;
                    for (y, v) in chunk[o..o + c_dst]
                        .iter_mut()
                        .zip(&t[row * c_dst..(row + 1) * c_dst])
                    {
                        *y += *v;
                    }
                }
            }
        });
}

/// `Some` when `F` is `f32` (the fused kernels are written for it).
fn as_f32<F: Float>(x: &[F]) -> Option<&[f32]> {
    (std::any::TypeId::of::<F>() == std::any::TypeId::of::<f32>())
        // SAFETY: F is f32
        .then(|| unsafe { std::slice::from_raw_parts(x.as_ptr() as *const f32, x.len()) })
}

fn as_f32_mut<F: Float>(x: &mut [F]) -> Option<&mut [f32]> {
    (std::any::TypeId::of::<F>() == std::any::TypeId::of::<f32>())
        // SAFETY: F is f32
        .then(|| unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr() as *mut f32, x.len()) })
}

/// The weights of every offset transposed: `W_k^T` (`c_b x c_a`) at `k * c_a * c_b`.
fn transpose_offsets(w: &[f32], c_a: usize, c_b: usize, t: &mut Vec<f32>) {
    t.clear();
    t.resize(w.len(), 0.0);
    // 16 x 16 tiles: both the reads and the writes stay within a few cache lines
    const T: usize = 16;
    w.par_chunks_exact(c_a * c_b)
        .zip(t.par_chunks_exact_mut(c_a * c_b))
        .for_each(|(wk, tk)| {
            for i0 in (0..c_a).step_by(T) {
                for j0 in (0..c_b).step_by(T) {
                    for i in i0..(i0 + T).min(c_a) {
                        for j in j0..(j0 + T).min(c_b) {
                            tk[j * c_a + i] = wk[i * c_b + j];
                        }
                    }
                }
            }
        });
}

thread_local! {
    /// Transposed weights of the last input-gradient pass on this thread (reused buffer).
    static TRANSPOSED: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// [`gather_gemm_scatter`] in f32 with the fused kernels: the same chunks, the same
/// offset order per output row and the same FMA chains, so the same bits.
#[cfg(target_arch = "x86_64")]
fn fused_f32(
    src: &[f32],
    map: &Rulebook,
    w: &[f32],
    c_a: usize,
    c_b: usize,
    transpose_w: bool,
    out: &mut [f32],
) {
    let (c_src, c_dst) = if transpose_w { (c_b, c_a) } else { (c_a, c_b) };
    if transpose_w {
        TRANSPOSED.with_borrow_mut(|wt| {
            transpose_offsets(w, c_a, c_b, wt);
            fused_chunks(src, map, wt, c_a * c_b, c_src, c_dst, out)
        })
    } else {
        fused_chunks(src, map, w, c_a * c_b, c_src, c_dst, out)
    }
}

/// The chunks of [`fused_f32`]; `b` holds each offset's `c_src x c_dst` matrix.
#[cfg(target_arch = "x86_64")]
fn fused_chunks(
    src: &[f32],
    map: &Rulebook,
    b: &[f32],
    wk_len: usize,
    c_src: usize,
    c_dst: usize,
    out: &mut [f32],
) {
    let rows = chunk_rows(map.n_dst);
    out.par_chunks_mut(rows * c_dst)
        .enumerate()
        .for_each(|(ci, chunk)| {
            let r0 = ci * rows;
            let r1 = r0 + chunk.len() / c_dst;
            let bk = |k: usize| b[k * wk_len..(k + 1) * wk_len].as_ptr();
            if map.same_rows {
                // identity centre offset: rows r0..r1 of src map to the chunk itself
                // SAFETY: a kernel set checked by the caller (simd::available); rows r0..r1 exist in src and chunk
                unsafe {
                    crate::simd::accumulate_rows(
                        c_src,
                        c_dst,
                        src.as_ptr(),
                        bk(CENTRE),
                        chunk.as_mut_ptr(),
                        (r0..r1).map(|r| (r, r - r0)),
                    )
                };
            }
            for k in 0..KERNEL_VOLUME {
                if map.same_rows && k == CENTRE {
                    continue;
                }
                let pk = map.offset_pairs(k);
                let a = pk.partition_point(|p| (p.1 as usize) < r0);
                let e = pk.partition_point(|p| (p.1 as usize) < r1);
                if a == e {
                    continue;
                }
                for &(s, d) in &pk[a..e] {
                    assert!((s as usize) < map.n_src && (d as usize) < r1);
                }
                // SAFETY: a kernel set checked by the caller (simd::available); pairs checked above; one offset's
                // destinations are distinct
                unsafe {
                    crate::simd::accumulate_rows(
                        c_src,
                        c_dst,
                        src.as_ptr(),
                        bk(k),
                        chunk.as_mut_ptr(),
                        pk[a..e].iter().map(|&(s, d)| (s as usize, d as usize - r0)),
                    )
                };
            }
        });
}

/// A 3x3x3 sparse convolution without bias (batch norm follows every conv in this network).
#[derive(Clone, Debug)]
pub struct SparseConv {
    pub cin: usize,
    pub cout: usize,
}

impl SparseConv {
    /// `y = conv(x)` over the layer's forward map; `w` is `27 x cin x cout`.
    pub fn forward<F: Float>(&self, x: &[F], w: &[F], fwd: &Rulebook) -> Vec<F> {
        gather_gemm_scatter(x, fwd, w, self.cin, self.cout, false)
    }

    /// [`Self::forward`] into a reused buffer.
    pub fn forward_into<F: Float>(&self, x: &[F], w: &[F], fwd: &Rulebook, y: &mut Vec<F>) {
        gather_gemm_scatter_into(x, fwd, w, self.cin, self.cout, false, y)
    }

    /// [`Self::backward_input`] into a reused buffer.
    pub fn backward_input_into<F: Float>(
        &self,
        dy: &[F],
        w: &[F],
        transposed: &Rulebook,
        dx: &mut Vec<F>,
    ) {
        gather_gemm_scatter_into(dy, transposed, w, self.cin, self.cout, true, dx)
    }

    /// Input gradient through the transposed map.
    pub fn backward_input<F: Float>(&self, dy: &[F], w: &[F], transposed: &Rulebook) -> Vec<F> {
        gather_gemm_scatter(dy, transposed, w, self.cin, self.cout, true)
    }

    /// Weight gradient `dW_k = X[src_k]^T dY[dst_k]`, offsets in parallel.
    pub fn backward_weight<F: Float>(&self, x: &[F], dy: &[F], fwd: &Rulebook) -> Vec<F> {
        let mut dw = Vec::new();
        self.backward_weight_into(x, dy, fwd, &mut dw);
        dw
    }

    /// [`Self::backward_weight`] into a reused buffer.
    pub fn backward_weight_into<F: Float>(
        &self,
        x: &[F],
        dy: &[F],
        fwd: &Rulebook,
        dw: &mut Vec<F>,
    ) {
        let (cin, cout) = (self.cin, self.cout);
        dw.clear();
        dw.resize(KERNEL_VOLUME * cin * cout, F::ZERO);
        #[cfg(target_arch = "x86_64")]
        if crate::simd::available() {
            if let (Some(x), Some(dy), Some(g)) = (as_f32(x), as_f32(dy), as_f32_mut(dw)) {
                weight_gradient_f32(cin, cout, x, dy, fwd, g);
                return;
            }
        }
        dw.par_chunks_mut(cin * cout)
            .enumerate()
            .for_each(|(k, dwk)| {
                let pk = fwd.offset_pairs(k);
                if pk.is_empty() {
                    return;
                }
                if fwd.same_rows && k == CENTRE {
                    // identity offset: X^T dY on the whole, contiguous matrices
                    gemm(Trans::A, cin, fwd.n_src, cout, x, dy, F::ZERO, dwk);
                    return;
                }
                let mut gx = Vec::with_capacity(WGRAD_BLOCK.min(pk.len()) * cin);
                let mut gy = Vec::with_capacity(WGRAD_BLOCK.min(pk.len()) * cout);
                for (bi, block) in pk.chunks(WGRAD_BLOCK).enumerate() {
                    gx.clear();
                    gy.clear();
                    for &(s, d) in block {
                        gx.extend_from_slice(&x[s as usize * cin..(s as usize + 1) * cin]);
                        gy.extend_from_slice(&dy[d as usize * cout..(d as usize + 1) * cout]);
                    }
                    let beta = if bi == 0 { F::ZERO } else { F::ONE };
                    gemm(Trans::A, cin, block.len(), cout, &gx, &gy, beta, dwk);
                }
            });
    }
}

/// [`SparseConv::backward_weight`] in f32 with the fused kernels (same blocks, same
/// chains: the same bits).
#[cfg(target_arch = "x86_64")]
fn weight_gradient_f32(
    cin: usize,
    cout: usize,
    x: &[f32],
    dy: &[f32],
    fwd: &Rulebook,
    dw: &mut [f32],
) {
    assert_eq!(
        x.len(),
        fwd.n_src * cin,
        "conv: input rows do not match the kernel map"
    );
    assert_eq!(
        dy.len(),
        fwd.n_dst * cout,
        "conv: gradient rows do not match the kernel map"
    );
    // Offsets walk the rows together: a group's next block is the one of its offsets whose
    // next pair has the smallest output row, so the rows of x and dy being read stay in cache
    // (offset after offset, every offset streamed all of x and dy from L3: 27 times 4 MB at
    // conv0). Each offset's blocks still come in order: the same sums, the same bits.
    let views: Vec<OffsetPairs> = (0..KERNEL_VOLUME)
        .map(|k| {
            if fwd.same_rows && k == CENTRE {
                OffsetPairs::Identity(fwd.n_src)
            } else {
                let pk = fwd.offset_pairs(k);
                for &(s, d) in pk {
                    assert!((s as usize) < fwd.n_src && (d as usize) < fwd.n_dst);
                }
                OffsetPairs::List(pk)
            }
        })
        .collect();
    // one group per thread, offsets dealt largest first to the lightest group
    let groups = rayon::current_num_threads().clamp(1, KERNEL_VOLUME);
    let mut by_size: Vec<usize> = (0..KERNEL_VOLUME).collect();
    by_size.sort_by_key(|&k| std::cmp::Reverse(views[k].len()));
    let mut load = vec![0usize; groups];
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); groups];
    for k in by_size {
        let g = (0..groups).min_by_key(|&g| load[g]).unwrap();
        members[g].push(k);
        load[g] += views[k].len();
    }
    let mut slots: Vec<Option<&mut [f32]>> = dw.chunks_mut(cin * cout).map(Some).collect();
    let tasks: Vec<Vec<(usize, &mut [f32])>> = members
        .iter()
        .map(|m| m.iter().map(|&k| (k, slots[k].take().unwrap())).collect())
        .collect();
    tasks.into_par_iter().for_each(|mut task| {
        let mut cur = vec![0usize; task.len()];
        loop {
            let mut best: Option<(usize, usize)> = None;
            for (i, (k, _)) in task.iter().enumerate() {
                let v = &views[*k];
                if cur[i] < v.len() {
                    let d = v.dst(cur[i]);
                    if best.is_none_or(|(_, bd)| d < bd) {
                        best = Some((i, d));
                    }
                }
            }
            let Some((i, _)) = best else { break };
            let (k, dwk) = &mut task[i];
            let view = &views[*k];
            let block = cur[i]..(cur[i] + crate::simd::KC).min(view.len());
            cur[i] = block.end;
            let (xp, yp, wp) = (x.as_ptr(), dy.as_ptr(), dwk.as_mut_ptr());
            // SAFETY: a kernel set checked by the caller (simd::available); pairs checked above (the identity's rows
            // exist: n_src == n_dst)
            unsafe {
                match view {
                    OffsetPairs::Identity(_) => crate::simd::weight_gradient_block(
                        cin,
                        cout,
                        xp,
                        yp,
                        block,
                        &|p| (p, p),
                        wp,
                    ),
                    OffsetPairs::List(pk) => crate::simd::weight_gradient_block(
                        cin,
                        cout,
                        xp,
                        yp,
                        block,
                        &|p| (pk[p].0 as usize, pk[p].1 as usize),
                        wp,
                    ),
                }
            }
        }
    });
}

/// One kernel offset's pairs: the identity of a stride-1 centre, or a list sorted by
/// destination.
#[cfg(target_arch = "x86_64")]
enum OffsetPairs<'a> {
    Identity(usize),
    List(&'a [(u32, u32)]),
}

#[cfg(target_arch = "x86_64")]
impl OffsetPairs<'_> {
    fn len(&self) -> usize {
        match self {
            OffsetPairs::Identity(n) => *n,
            OffsetPairs::List(p) => p.len(),
        }
    }
    fn dst(&self, p: usize) -> usize {
        match self {
            OffsetPairs::Identity(_) => p,
            OffsetPairs::List(l) => l[p].1 as usize,
        }
    }
}
