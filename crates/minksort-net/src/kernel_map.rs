//! Kernel maps ("rulebooks") of 3x3x3 sparse convolutions, per cloud and per batch.
//!
//! For an output voxel `o` and kernel offset `d` in {-1,0,1}^3, the input voxel is
//! `o + d * s_in` (MinkowskiEngine's convention: offsets scaled by the input tensor stride).
//! A stride-2 layer's outputs are the inputs' coordinates rounded down to multiples of
//! `2 * s_in`. Maps are built per cloud (in parallel, see [`CloudGeometry::build`]) and
//! concatenated into a batch by shifting row indices ([`BatchGeometry::concat`]), so a cloud's
//! map can be computed once and reused as long as its coordinates do not change.

use crate::coords::{Coord, CoordTable};
use rayon::prelude::*;

/// Number of offsets of a 3x3x3 kernel.
pub const KERNEL_VOLUME: usize = 27;

/// Offset `k` in 0..27 as (dx, dy, dz), x fastest.
#[inline]
pub fn kernel_offset(k: usize) -> [i32; 3] {
    [
        (k % 3) as i32 - 1,
        ((k / 3) % 3) as i32 - 1,
        (k / 9) as i32 - 1,
    ]
}

/// Pairs `(src, dst)` per kernel offset, each offset's pairs sorted by `dst` (then `src`).
///
/// The forward map of a convolution has src = input row, dst = output row; its transpose
/// (src = output row, dst = input row) drives the input gradient with the same kernel code.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rulebook {
    pub pairs: Vec<(u32, u32)>,
    /// `starts[k]..starts[k+1]` are offset k's pairs; length 28.
    pub starts: Vec<usize>,
    pub n_src: usize,
    pub n_dst: usize,
    /// Source and destination rows are the same voxels in the same order (a stride-1 map):
    /// the centre offset is then the identity and needs no gather or scatter.
    pub same_rows: bool,
}

impl Rulebook {
    pub fn offset_pairs(&self, k: usize) -> &[(u32, u32)] {
        &self.pairs[self.starts[k]..self.starts[k + 1]]
    }

    /// The map read backwards: (dst, src) pairs, sorted by the new dst.
    pub fn transposed(&self) -> Rulebook {
        if self.same_rows {
            // Stride 1: offset k's pairs {(o + d_k, o)} read backwards are offset (26 - k)'s
            // pairs {(i - d_k ... )}, already sorted by destination: no sort needed.
            let mut pairs = Vec::with_capacity(self.pairs.len());
            let mut starts = vec![0usize];
            for k in 0..KERNEL_VOLUME {
                pairs.extend_from_slice(self.offset_pairs(KERNEL_VOLUME - 1 - k));
                starts.push(pairs.len());
            }
            return Rulebook {
                pairs,
                starts,
                n_src: self.n_dst,
                n_dst: self.n_src,
                same_rows: true,
            };
        }
        let mut pairs = Vec::with_capacity(self.pairs.len());
        let mut starts = vec![0usize];
        for k in 0..KERNEL_VOLUME {
            let mut p: Vec<(u32, u32)> =
                self.offset_pairs(k).iter().map(|&(s, d)| (d, s)).collect();
            p.sort_unstable_by_key(|&(s, d)| ((d as u64) << 32) | s as u64);
            pairs.extend_from_slice(&p);
            starts.push(pairs.len());
        }
        Rulebook {
            pairs,
            starts,
            n_src: self.n_dst,
            n_dst: self.n_src,
            same_rows: false,
        }
    }

    /// Multiply-accumulates of one pass through this map with `cin -> cout` channels.
    pub fn macs(&self, cin: usize, cout: usize) -> u64 {
        self.pairs.len() as u64 * cin as u64 * cout as u64
    }
}

/// Output coordinates of a stride-2 layer at input tensor stride `s_in`, in first-occurrence
/// order.
pub fn downsample(coords: &[Coord], s_in: i32) -> Vec<Coord> {
    let s = 2 * s_in;
    let mut table = CoordTable::with_capacity(coords.len() / 2 + 1);
    let mut out = Vec::new();
    for c in coords {
        let q = [
            c[0].div_euclid(s) * s,
            c[1].div_euclid(s) * s,
            c[2].div_euclid(s) * s,
        ];
        if table.insert_next(q).1 {
            out.push(q);
        }
    }
    out
}

/// Cells of a dense lookup grid above which the hash table is used instead.
const DENSE_GRID_LIMIT: usize = 1 << 21;

/// Coordinate -> row lookup: a dense grid over the (padded) bounding box when it is small
/// (the usual case: a tomato spans a few dozen voxels), else the hash table (clouds with
/// far outliers).
enum Lookup {
    Dense {
        lo: Coord,
        dims: [usize; 3],
        s: i32,
        rows: Vec<u32>,
    },
    Hash(CoordTable),
}

impl Lookup {
    fn new(coords: &[Coord], s: i32) -> Lookup {
        let mut lo = [i32::MAX; 3];
        let mut hi = [i32::MIN; 3];
        for c in coords {
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        if coords.is_empty() {
            return Lookup::Hash(CoordTable::default());
        }
        // Padding so that every neighbour query of every output lands in the grid: an output
        // of a stride-2 layer lies at most one cell below its inputs' minimum, and its
        // neighbours one more; above, one cell suffices.
        let lo = lo.map(|v| v - 2 * s);
        let dims = [0, 1, 2].map(|a| ((hi[a] + s - lo[a]) / s) as usize + 1);
        let cells = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
        if cells > DENSE_GRID_LIMIT {
            return Lookup::Hash(CoordTable::from_coords(coords));
        }
        let mut rows = vec![u32::MAX; cells];
        for (i, c) in coords.iter().enumerate() {
            let (x, y, z) = (
                ((c[0] - lo[0]) / s) as usize,
                ((c[1] - lo[1]) / s) as usize,
                ((c[2] - lo[2]) / s) as usize,
            );
            rows[(z * dims[1] + y) * dims[0] + x] = i as u32;
        }
        Lookup::Dense { lo, dims, s, rows }
    }

    #[inline]
    fn get(&self, q: Coord) -> Option<u32> {
        match self {
            Lookup::Dense { lo, dims, s, rows } => {
                let mut idx = [0usize; 3];
                for a in 0..3 {
                    let d = q[a] - lo[a];
                    if d < 0 || d % s != 0 {
                        return None;
                    }
                    let v = (d / s) as usize;
                    if v >= dims[a] {
                        return None;
                    }
                    idx[a] = v;
                }
                let r = rows[(idx[2] * dims[1] + idx[1]) * dims[0] + idx[0]];
                (r != u32::MAX).then_some(r)
            }
            Lookup::Hash(t) => t.get(q),
        }
    }
}

/// Forward rulebook of a 3x3x3 convolution from `inputs` (tensor stride `s_in`) to `outputs`.
pub fn build_rulebook(inputs: &[Coord], outputs: &[Coord], s_in: i32) -> Rulebook {
    let table = Lookup::new(inputs, s_in);
    let mut per_k: Vec<Vec<(u32, u32)>> = (0..KERNEL_VOLUME)
        .map(|_| Vec::with_capacity(outputs.len()))
        .collect();
    match &table {
        Lookup::Dense { lo, dims, s, rows } => {
            // neighbours as fixed offsets in the grid's linear index: no bounds checks (the
            // padding guarantees every neighbour cell exists)
            let (sx, sy) = (1isize, dims[0] as isize);
            let sz = sy * dims[1] as isize;
            let lin: Vec<isize> = (0..KERNEL_VOLUME)
                .map(|k| {
                    let d = kernel_offset(k);
                    d[0] as isize * sx + d[1] as isize * sy + d[2] as isize * sz
                })
                .collect();
            for (o, c) in outputs.iter().enumerate() {
                let base = ((c[2] - lo[2]) / s) as isize * sz
                    + ((c[1] - lo[1]) / s) as isize * sy
                    + ((c[0] - lo[0]) / s) as isize;
                for (list, &dl) in per_k.iter_mut().zip(&lin) {
                    let r = rows[(base + dl) as usize];
                    if r != u32::MAX {
                        list.push((r, o as u32));
                    }
                }
            }
        }
        Lookup::Hash(_) => {
            let deltas: Vec<[i32; 3]> = (0..KERNEL_VOLUME)
                .map(|k| kernel_offset(k).map(|v| v * s_in))
                .collect();
            for (o, c) in outputs.iter().enumerate() {
                for (list, d) in per_k.iter_mut().zip(&deltas) {
                    if let Some(i) = table.get([c[0] + d[0], c[1] + d[1], c[2] + d[2]]) {
                        list.push((i, o as u32));
                    }
                }
            }
        }
    }
    let mut pairs = Vec::with_capacity(per_k.iter().map(Vec::len).sum());
    let mut starts = vec![0usize];
    for l in per_k {
        pairs.extend_from_slice(&l);
        starts.push(pairs.len());
    }
    Rulebook {
        pairs,
        starts,
        n_src: inputs.len(),
        n_dst: outputs.len(),
        same_rows: inputs == outputs,
    }
}

/// One convolution's maps: forward and transposed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ConvMap {
    pub forward: Rulebook,
    pub transposed: Rulebook,
}

/// Everything coordinate-dependent of one cloud for a given stack of layer strides.
#[derive(Clone, Debug, PartialEq)]
pub struct CloudGeometry {
    /// Voxels at the input of layer 0 and at the output of each layer.
    pub level_sizes: Vec<usize>,
    /// Per layer.
    pub maps: Vec<ConvMap>,
}

impl CloudGeometry {
    /// Builds the maps of layers with the given strides (1 or 2) on `coords`. Consecutive
    /// stride-1 layers at the same tensor stride share one map (it is computed once).
    pub fn build(coords: &[Coord], strides: &[u8]) -> CloudGeometry {
        let mut level_sizes = vec![coords.len()];
        let mut maps: Vec<ConvMap> = Vec::with_capacity(strides.len());
        let mut cur: Vec<Coord> = coords.to_vec();
        let mut s_in = 1i32;
        let mut last_s1: Option<(i32, usize)> = None; // (tensor stride, layer index)
        for &st in strides {
            if st == 2 {
                let out = downsample(&cur, s_in);
                let f = build_rulebook(&cur, &out, s_in);
                maps.push(ConvMap {
                    transposed: f.transposed(),
                    forward: f,
                });
                cur = out;
                s_in *= 2;
            } else {
                match last_s1 {
                    Some((s, l)) if s == s_in => {
                        let m = maps[l].clone();
                        maps.push(m);
                    }
                    _ => {
                        let f = build_rulebook(&cur, &cur, s_in);
                        maps.push(ConvMap {
                            transposed: f.transposed(),
                            forward: f,
                        });
                    }
                }
                last_s1 = Some((s_in, maps.len() - 1));
            }
            level_sizes.push(cur.len());
        }
        CloudGeometry { level_sizes, maps }
    }
}

/// The maps of a batch: clouds' maps with rows shifted so that cloud b's rows follow cloud
/// b-1's at every level.
#[derive(Clone, Debug, Default)]
pub struct BatchGeometry {
    pub level_sizes: Vec<usize>,
    /// `level_offsets[l][b]..level_offsets[l][b+1]` are cloud b's rows at level l.
    pub level_offsets: Vec<Vec<usize>>,
    pub maps: Vec<ConvMap>,
}

impl BatchGeometry {
    pub fn concat(clouds: &[&CloudGeometry]) -> BatchGeometry {
        let mut g = BatchGeometry::default();
        g.concat_from(clouds);
        g
    }

    /// [`Self::concat`] into `self`, reusing its allocations (a training loop concatenates
    /// every step).
    pub fn concat_from(&mut self, clouds: &[&CloudGeometry]) {
        let n_levels = clouds.first().map_or(0, |c| c.level_sizes.len());
        self.level_offsets.truncate(n_levels);
        self.level_offsets.resize(n_levels, Vec::new());
        for offs in self.level_offsets.iter_mut() {
            offs.clear();
            offs.push(0);
        }
        for c in clouds {
            for (l, offs) in self.level_offsets.iter_mut().enumerate() {
                offs.push(offs.last().unwrap() + c.level_sizes[l]);
            }
        }
        self.level_sizes.clear();
        self.level_sizes
            .extend(self.level_offsets.iter().map(|o| *o.last().unwrap()));
        let n_layers = n_levels.saturating_sub(1);
        self.maps.truncate(n_layers);
        self.maps.resize(n_layers, ConvMap::default());
        let (level_sizes, level_offsets) = (&self.level_sizes, &self.level_offsets);
        // the layers' maps in parallel (each is a plain copy with shifted rows)
        self.maps
            .par_iter_mut()
            .enumerate()
            .for_each(|(layer, map)| {
                let cat = |out: &mut Rulebook,
                           pick: &dyn Fn(&ConvMap) -> &Rulebook,
                           src_l: usize,
                           dst_l: usize| {
                    let total: usize = clouds
                        .iter()
                        .map(|c| pick(&c.maps[layer]).pairs.len())
                        .sum();
                    out.pairs.clear();
                    out.pairs.reserve(total);
                    out.starts.clear();
                    out.starts.push(0);
                    for k in 0..KERNEL_VOLUME {
                        for (b, c) in clouds.iter().enumerate() {
                            let so = level_offsets[src_l][b] as u32;
                            let d_o = level_offsets[dst_l][b] as u32;
                            out.pairs.extend(
                                pick(&c.maps[layer])
                                    .offset_pairs(k)
                                    .iter()
                                    .map(|&(s, d)| (s + so, d + d_o)),
                            );
                        }
                        out.starts.push(out.pairs.len());
                    }
                    out.same_rows = clouds.iter().all(|c| pick(&c.maps[layer]).same_rows);
                    out.n_src = level_sizes[src_l];
                    out.n_dst = level_sizes[dst_l];
                };
                cat(
                    &mut map.forward,
                    &|m: &ConvMap| &m.forward,
                    layer,
                    layer + 1,
                );
                cat(
                    &mut map.transposed,
                    &|m: &ConvMap| &m.transposed,
                    layer + 1,
                    layer,
                );
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Consecutive stride-1 layers at one tensor stride share a map, and that map is the one
    /// built for them on its own; a stride-2 layer between them starts a new one.
    #[test]
    fn consecutive_stride1_layers_share_their_map() {
        let coords: Vec<Coord> = (0..60).map(|i| [i % 5, (i / 5) % 4, i / 20]).collect();
        let g = CloudGeometry::build(&coords, &[1, 1, 1, 2, 1, 1]);
        assert_eq!(g.maps.len(), 6);
        let level1 = downsample(&coords, 1);
        let fresh0 = build_rulebook(&coords, &coords, 1);
        let fresh1 = build_rulebook(&level1, &level1, 2);
        for i in [0, 1, 2] {
            assert_eq!(g.maps[i].forward, fresh0, "layer {i}");
            assert_eq!(g.maps[i].transposed, fresh0.transposed(), "layer {i}");
        }
        assert_eq!(g.maps[3].forward, build_rulebook(&coords, &level1, 1));
        for i in [4, 5] {
            assert_eq!(g.maps[i].forward, fresh1, "layer {i}");
        }
        assert_eq!(
            g.level_sizes,
            vec![60, 60, 60, 60, level1.len(), level1.len(), level1.len()]
        );
    }

    #[test]
    fn stride_one_map_of_a_line_links_neighbours() {
        let coords = vec![[0, 0, 0], [1, 0, 0], [2, 0, 0]];
        let r = build_rulebook(&coords, &coords, 1);
        // centre offset (13) maps every voxel to itself; +x offset (14) maps i+1 -> i
        assert_eq!(r.offset_pairs(13), &[(0, 0), (1, 1), (2, 2)]);
        assert_eq!(r.offset_pairs(14), &[(1, 0), (2, 1)]);
        assert_eq!(r.offset_pairs(12), &[(0, 1), (1, 2)]);
        assert_eq!(r.pairs.len(), 7);
        // one multiply-accumulate per pair and per (input, output) channel
        assert_eq!(r.macs(2, 3), 7 * 2 * 3);
        let t = r.transposed();
        assert_eq!(t.offset_pairs(14), &[(0, 1), (1, 2)]);
    }

    #[test]
    fn stride_two_rounds_down_with_negative_coordinates() {
        let coords = vec![[-1, 0, 0], [0, 0, 0], [1, 1, 1], [-2, -3, 5]];
        let out = downsample(&coords, 1);
        assert_eq!(out, vec![[-2, 0, 0], [0, 0, 0], [-2, -4, 4]]);
        let r = build_rulebook(&coords, &out, 1);
        // every input is within one voxel of the output it was rounded to
        let mut reached = vec![false; coords.len()];
        for &(s, _) in &r.pairs {
            reached[s as usize] = true;
        }
        assert!(reached.iter().all(|&x| x));
    }

    #[test]
    fn batch_concat_shifts_rows() {
        let a = CloudGeometry::build(&[[0, 0, 0], [1, 0, 0]], &[1, 2]);
        let b = CloudGeometry::build(&[[5, 5, 5]], &[1, 2]);
        let g = BatchGeometry::concat(&[&a, &b]);
        assert_eq!(g.level_sizes, vec![3, 3, 2]);
        assert_eq!(g.level_offsets[2], vec![0, 1, 2]);
        assert!(g.maps[0].forward.offset_pairs(13).contains(&(2, 2)));
        assert!(g.maps[1].forward.pairs.contains(&(2, 1)));
        assert_eq!(g.maps[1].transposed, g.maps[1].forward.transposed());
    }

    #[test]
    fn stride_one_transpose_shortcut_equals_sorting() {
        let coords: Vec<Coord> = (0..200)
            .map(|i| [(i * 7) % 9 - 4, (i * 5) % 7 - 3, (i * 3) % 11 - 5])
            .collect();
        let mut uniq: Vec<Coord> = Vec::new();
        for c in coords {
            if !uniq.contains(&c) {
                uniq.push(c);
            }
        }
        for s in [1, 2] {
            let scaled: Vec<Coord> = uniq.iter().map(|c| c.map(|v| v * s)).collect();
            let r = build_rulebook(&scaled, &scaled, s);
            assert!(r.same_rows);
            let generic = Rulebook {
                same_rows: false,
                ..r.clone()
            }
            .transposed();
            let fast = r.transposed();
            assert_eq!(fast.pairs, generic.pairs);
            assert_eq!(fast.starts, generic.starts);
        }
    }

    #[test]
    fn transpose_equals_sorting_the_reversed_pairs() {
        let coords: Vec<Coord> = (0..300)
            .map(|i| [(i * 7) % 13 - 6, (i * 5) % 11 - 5, (i * 3) % 9 - 4])
            .collect();
        let mut uniq: Vec<Coord> = Vec::new();
        for c in coords {
            if !uniq.contains(&c) {
                uniq.push(c);
            }
        }
        let out = downsample(&uniq, 1);
        let r = build_rulebook(&uniq, &out, 1);
        assert!(!r.same_rows);
        let t = r.transposed();
        for k in 0..KERNEL_VOLUME {
            let mut want: Vec<(u32, u32)> =
                r.offset_pairs(k).iter().map(|&(s, d)| (d, s)).collect();
            want.sort_by_key(|&(s, d)| (d, s));
            assert_eq!(t.offset_pairs(k), &want[..], "offset {k}");
        }
    }

    #[test]
    fn dense_and_hash_lookups_agree() {
        let coords: Vec<Coord> = vec![[0, 0, 0], [2, 4, -2], [-6, 2, 8], [4, 4, 4]];
        let dense = Lookup::new(&coords, 2);
        assert!(matches!(dense, Lookup::Dense { .. }));
        let hash = Lookup::Hash(CoordTable::from_coords(&coords));
        for x in -10..10 {
            for y in -10..10 {
                for z in -10..10 {
                    assert_eq!(dense.get([x, y, z]), hash.get([x, y, z]), "{x} {y} {z}");
                }
            }
        }
        // a far outlier makes the box too big for a grid: falls back to hashing
        let far = vec![[0, 0, 0], [1 << 18, 1 << 18, 1 << 18]];
        assert!(matches!(Lookup::new(&far, 1), Lookup::Hash(_)));
        let r = build_rulebook(&far, &far, 1);
        assert_eq!(r.pairs, vec![(0, 0), (1, 1)]);
    }

    /// The rulebook through the hash lookup (a cloud too spread out for a dense grid) pairs
    /// each output with the input at each kernel offset, offset by offset, as the dense one
    /// and a brute-force search do: two far-apart blocks of 3x3x2 points, strides 1 and 2.
    #[test]
    fn hash_rulebook_pairs_every_kernel_offset_like_brute_force() {
        for s in [1, 2] {
            let mut block: Vec<Coord> = Vec::new();
            for x in 0..3 {
                for y in 0..3 {
                    for z in 0..2 {
                        block.push([x * s, y * s, z * s - s]);
                    }
                }
            }
            let far = 1 << 20;
            let coords: Vec<Coord> = block
                .iter()
                .copied()
                .chain(block.iter().map(|c| [c[0] + far, c[1], c[2] - far]))
                .collect();
            assert!(matches!(Lookup::new(&coords, s), Lookup::Hash(_)));
            assert!(matches!(Lookup::new(&block, s), Lookup::Dense { .. }));
            let hashed = build_rulebook(&coords, &coords, s);
            let dense = build_rulebook(&block, &block, s);
            let n = block.len() as u32;
            for k in 0..KERNEL_VOLUME {
                let d = kernel_offset(k).map(|v| v * s);
                let mut want: Vec<(u32, u32)> = Vec::new();
                for (o, c) in coords.iter().enumerate() {
                    let q = [c[0] + d[0], c[1] + d[1], c[2] + d[2]];
                    if let Some(i) = coords.iter().position(|p| *p == q) {
                        want.push((i as u32, o as u32));
                    }
                }
                assert_eq!(
                    hashed.offset_pairs(k),
                    &want[..],
                    "stride {s}, offset {d:?}"
                );
                // the second block repeats the first, rows shifted by its size
                let first: Vec<(u32, u32)> = want.iter().copied().filter(|p| p.1 < n).collect();
                assert_eq!(
                    dense.offset_pairs(k),
                    &first[..],
                    "stride {s}, offset {d:?}"
                );
            }
        }
    }
}
