//! Kernel maps ("rulebooks") of 3x3x3 sparse convolutions, per cloud and per batch.
//!
//! For an output voxel `o` and kernel offset `d` in {-1,0,1}^3, the input voxel is
//! `o + d * s_in` (MinkowskiEngine's convention: offsets scaled by the input tensor stride).
//! A stride-2 layer's outputs are the inputs' coordinates rounded down to multiples of
//! `2 * s_in`. Maps are built per cloud (in parallel, see [`CloudGeometry::build`]) and
//! concatenated into a batch by shifting row indices ([`BatchGeometry::concat`]), so a cloud's
//! map can be computed once and reused as long as its coordinates do not change.

use crate::coords::{Coord, CoordTable};

/// Number of offsets of a 3x3x3 kernel.
pub const KERNEL_VOLUME: usize = 27;

/// Offset `k` in 0..27 as (dx, dy, dz), x fastest.
#[inline]
pub fn kernel_offset(k: usize) -> [i32; 3] {
    [(k % 3) as i32 - 1, ((k / 3) % 3) as i32 - 1, (k / 9) as i32 - 1]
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
}

impl Rulebook {
    pub fn offset_pairs(&self, k: usize) -> &[(u32, u32)] {
        &self.pairs[self.starts[k]..self.starts[k + 1]]
    }

    /// The map read backwards: (dst, src) pairs, sorted by the new dst.
    pub fn transposed(&self) -> Rulebook {
        let mut pairs = Vec::with_capacity(self.pairs.len());
        let mut starts = vec![0usize];
        for k in 0..KERNEL_VOLUME {
            let mut p: Vec<(u32, u32)> = self.offset_pairs(k).iter().map(|&(s, d)| (d, s)).collect();
            p.sort_unstable_by_key(|&(s, d)| ((d as u64) << 32) | s as u64);
            pairs.extend_from_slice(&p);
            starts.push(pairs.len());
        }
        Rulebook { pairs, starts, n_src: self.n_dst, n_dst: self.n_src }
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
        let q = [c[0].div_euclid(s) * s, c[1].div_euclid(s) * s, c[2].div_euclid(s) * s];
        if table.insert_next(q).1 {
            out.push(q);
        }
    }
    out
}

/// Forward rulebook of a 3x3x3 convolution from `inputs` (tensor stride `s_in`) to `outputs`.
pub fn build_rulebook(inputs: &[Coord], outputs: &[Coord], s_in: i32) -> Rulebook {
    let table = CoordTable::from_coords(inputs);
    let mut per_k: Vec<Vec<(u32, u32)>> = vec![Vec::new(); KERNEL_VOLUME];
    for (o, c) in outputs.iter().enumerate() {
        for (k, list) in per_k.iter_mut().enumerate() {
            let d = kernel_offset(k);
            let q = [c[0] + d[0] * s_in, c[1] + d[1] * s_in, c[2] + d[2] * s_in];
            if let Some(i) = table.get(q) {
                list.push((i, o as u32));
            }
        }
    }
    let mut pairs = Vec::with_capacity(per_k.iter().map(Vec::len).sum());
    let mut starts = vec![0usize];
    for l in per_k {
        pairs.extend_from_slice(&l);
        starts.push(pairs.len());
    }
    Rulebook { pairs, starts, n_src: inputs.len(), n_dst: outputs.len() }
}

/// One convolution's maps: forward and transposed.
#[derive(Clone, Debug, PartialEq)]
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
                maps.push(ConvMap { transposed: f.transposed(), forward: f });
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
                        maps.push(ConvMap { transposed: f.transposed(), forward: f });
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
#[derive(Clone, Debug)]
pub struct BatchGeometry {
    pub level_sizes: Vec<usize>,
    /// `level_offsets[l][b]..level_offsets[l][b+1]` are cloud b's rows at level l.
    pub level_offsets: Vec<Vec<usize>>,
    pub maps: Vec<ConvMap>,
}

impl BatchGeometry {
    pub fn concat(clouds: &[&CloudGeometry]) -> BatchGeometry {
        let n_levels = clouds.first().map_or(0, |c| c.level_sizes.len());
        let mut level_offsets = vec![vec![0usize]; n_levels];
        for c in clouds {
            for (l, offs) in level_offsets.iter_mut().enumerate() {
                offs.push(offs.last().unwrap() + c.level_sizes[l]);
            }
        }
        let level_sizes: Vec<usize> = level_offsets.iter().map(|o| *o.last().unwrap()).collect();
        let n_layers = n_levels.saturating_sub(1);
        let mut maps = Vec::with_capacity(n_layers);
        for layer in 0..n_layers {
            let cat = |pick: &dyn Fn(&ConvMap) -> &Rulebook, src_l: usize, dst_l: usize| {
                let total: usize = clouds.iter().map(|c| pick(&c.maps[layer]).pairs.len()).sum();
                let mut pairs = Vec::with_capacity(total);
                let mut starts = vec![0usize];
                for k in 0..KERNEL_VOLUME {
                    for (b, c) in clouds.iter().enumerate() {
                        let so = level_offsets[src_l][b] as u32;
                        let d_o = level_offsets[dst_l][b] as u32;
                        pairs.extend(pick(&c.maps[layer]).offset_pairs(k).iter().map(|&(s, d)| (s + so, d + d_o)));
                    }
                    starts.push(pairs.len());
                }
                Rulebook { pairs, starts, n_src: level_sizes[src_l], n_dst: level_sizes[dst_l] }
            };
            let forward = cat(&|m: &ConvMap| &m.forward, layer, layer + 1);
            let transposed = cat(&|m: &ConvMap| &m.transposed, layer + 1, layer);
            maps.push(ConvMap { forward, transposed });
        }
        BatchGeometry { level_sizes, level_offsets, maps }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stride_one_map_of_a_line_links_neighbours() {
        let coords = vec![[0, 0, 0], [1, 0, 0], [2, 0, 0]];
        let r = build_rulebook(&coords, &coords, 1);
        // centre offset (13) maps every voxel to itself; +x offset (14) maps i+1 -> i
        assert_eq!(r.offset_pairs(13), &[(0, 0), (1, 1), (2, 2)]);
        assert_eq!(r.offset_pairs(14), &[(1, 0), (2, 1)]);
        assert_eq!(r.offset_pairs(12), &[(0, 1), (1, 2)]);
        assert_eq!(r.pairs.len(), 7);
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
}
