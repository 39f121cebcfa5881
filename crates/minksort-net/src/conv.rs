//! Sparse 3x3x3 convolution: gather - GEMM - scatter, forward and backward.
//!
//! Forward: the output rows are cut into chunks that rayon runs in parallel; for each kernel
//! offset, the chunk's pairs (a contiguous run, pairs are sorted by output row) gather their
//! input rows, one GEMM with that offset's `cin x cout` weight, and a scatter-add into the
//! chunk. Chunks own disjoint output rows, so there are no races and every row is summed in
//! the same order whatever the thread count (bit-identical results).
//! Input gradient: the same kernel over the transposed map with the weights read transposed.
//! Weight gradient: one `X_k^T * dY_k` GEMM per offset, the offsets in parallel.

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
    let mut out = vec![F::ZERO; map.n_dst * c_dst];
    if map.n_dst == 0 {
        return out;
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
    out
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

    /// Input gradient through the transposed map.
    pub fn backward_input<F: Float>(&self, dy: &[F], w: &[F], transposed: &Rulebook) -> Vec<F> {
        gather_gemm_scatter(dy, transposed, w, self.cin, self.cout, true)
    }

    /// Weight gradient `dW_k = X[src_k]^T dY[dst_k]`, offsets in parallel.
    pub fn backward_weight<F: Float>(&self, x: &[F], dy: &[F], fwd: &Rulebook) -> Vec<F> {
        let (cin, cout) = (self.cin, self.cout);
        let mut dw = vec![F::ZERO; KERNEL_VOLUME * cin * cout];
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
        dw
    }
}
