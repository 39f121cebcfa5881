//! Maximum-weight bipartite matching, solved per connected component.
//!
//! TrackEval hands every frame's dense similarity matrix to SciPy's `linear_sum_assignment`.
//! Pairs that do not overlap have weight 0 and can never count as matches, so the optimum of
//! the dense problem is the union of the optima of the connected components of the graph of
//! overlapping pairs. Components are small (a box overlaps a handful of others), so each is
//! solved exactly by a dense Hungarian method on its own few rows and columns.
//!
//! Where the optimum is not unique (exact ties: integer boxes on a pixel lattice, duplicate
//! tracker boxes), *which* optimal matching is taken changes CLEAR's switches and HOTA's
//! association, and SciPy's choice depends on the whole dense matrix, not on each component
//! alone (measured: per-component choices differ from SciPy's on 0.7 % of small tie-heavy
//! matrices). [`SparseMatcher::solve_like_scipy`] therefore checks each component's optimum for
//! a rival of (nearly) the same weight and, when one exists, solves the frame's dense matrix by
//! [`scipy_linear_sum_assignment`], which takes SciPy's steps and so breaks ties as it does.

/// Dense Hungarian method (shortest augmenting paths with potentials) minimising the total
/// cost of assigning every row to a distinct column; requires `rows <= cols`.
/// `cost` is row-major `rows x cols`. Returns the column of each row.
pub fn hungarian_min(rows: usize, cols: usize, cost: &[f64]) -> Vec<usize> {
    Hungarian::default().solve(rows, cols, cost).to_vec()
}

/// [`hungarian_min`] with its working space kept between calls (a frame solves many small
/// components, and the tie check re-solves some of them).
#[derive(Default)]
pub struct Hungarian {
    u: Vec<f64>,
    v: Vec<f64>,
    row_of_col: Vec<usize>,
    way: Vec<usize>,
    min_slack: Vec<f64>,
    used: Vec<bool>,
    col_of_row: Vec<usize>,
}

impl Hungarian {
    /// As [`hungarian_min`]; the returned slice lives until the next call.
    pub fn solve(&mut self, rows: usize, cols: usize, cost: &[f64]) -> &[usize] {
        assert!(rows <= cols && cost.len() == rows * cols);
        // 1-based indices with a virtual column 0, as in the classical formulation.
        let reset = |x: &mut Vec<f64>, n: usize| {
            x.clear();
            x.resize(n, 0.0);
        };
        reset(&mut self.u, rows + 1);
        reset(&mut self.v, cols + 1);
        reset(&mut self.min_slack, cols + 1);
        self.row_of_col.clear();
        self.row_of_col.resize(cols + 1, 0);
        self.way.clear();
        self.way.resize(cols + 1, 0);
        self.used.clear();
        self.used.resize(cols + 1, false);
        let (u, v, row_of_col, way, min_slack, used) = (
            &mut self.u,
            &mut self.v,
            &mut self.row_of_col,
            &mut self.way,
            &mut self.min_slack,
            &mut self.used,
        );
        for i in 1..=rows {
            row_of_col[0] = i;
            let mut j0 = 0usize;
            min_slack.iter_mut().for_each(|x| *x = f64::INFINITY);
            used.iter_mut().for_each(|x| *x = false);
            loop {
                used[j0] = true;
                let i0 = row_of_col[j0];
                let mut delta = f64::INFINITY;
                let mut j1 = 0usize;
                let row = &cost[(i0 - 1) * cols..i0 * cols];
                for j in 1..=cols {
                    if !used[j] {
                        let cur = row[j - 1] - u[i0] - v[j];
                        if cur < min_slack[j] {
                            min_slack[j] = cur;
                            way[j] = j0;
                        }
                        if min_slack[j] < delta {
                            delta = min_slack[j];
                            j1 = j;
                        }
                    }
                }
                for j in 0..=cols {
                    if used[j] {
                        u[row_of_col[j]] += delta;
                        v[j] -= delta;
                    } else {
                        min_slack[j] -= delta;
                    }
                }
                j0 = j1;
                if row_of_col[j0] == 0 {
                    break;
                }
            }
            loop {
                let j1 = way[j0];
                row_of_col[j0] = row_of_col[j1];
                j0 = j1;
                if j0 == 0 {
                    break;
                }
            }
        }
        self.col_of_row.clear();
        self.col_of_row.resize(rows, 0);
        for (j, &i) in row_of_col.iter().enumerate().skip(1) {
            if i != 0 {
                self.col_of_row[i - 1] = j - 1;
            }
        }
        &self.col_of_row
    }
}

/// SciPy's `linear_sum_assignment(cost)` (minimising; `rectangular_lsap.cpp` as in SciPy 1.10
/// to 1.18, unchanged since 2022), step by step: the shortest augmenting path method of Crouse (2016) as SciPy's
/// `rectangular_lsap` takes it, rows in order, the free columns scanned from the last one,
/// a scanned column removed by moving the last one into its place, and on equal path costs an
/// unassigned column preferred (the later one scanned). A tall matrix is solved transposed.
/// Written here because the point is SciPy's tie-breaking, which no Rust solver promises;
/// `tests/scipy_ties.rs` checks it against assignments recorded from SciPy. Returns `(row,
/// col)` for every row (every column when `cols < rows`), rows increasing. `cost` is row-major
/// `rows x cols` with finite entries.
///
/// ```
/// use minksort_eval::assignment::scipy_linear_sum_assignment;
/// // two equal costs: SciPy takes column 0 (scanned last, and free)
/// assert_eq!(scipy_linear_sum_assignment(1, 2, &[-1.0, -1.0]), vec![(0, 0)]);
/// // a tall matrix is solved transposed and reported by row
/// assert_eq!(scipy_linear_sum_assignment(3, 1, &[0.0, -1.0, 0.0]), vec![(1, 0)]);
/// ```
pub fn scipy_linear_sum_assignment(rows: usize, cols: usize, cost: &[f64]) -> Vec<(usize, usize)> {
    assert!(cost.len() == rows * cols && cost.iter().all(|c| c.is_finite()));
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    let transpose = cols < rows;
    let (nr, nc) = if transpose {
        (cols, rows)
    } else {
        (rows, cols)
    };
    let transposed: Vec<f64>;
    let c: &[f64] = if transpose {
        transposed = (0..nr * nc)
            .map(|k| cost[(k % nc) * cols + k / nc])
            .collect();
        &transposed
    } else {
        cost
    };
    const NONE: usize = usize::MAX;
    let mut u = vec![0.0f64; nr];
    let mut v = vec![0.0f64; nc];
    let mut path = vec![NONE; nc];
    let mut col4row = vec![NONE; nr];
    let mut row4col = vec![NONE; nc];
    let mut path_cost = vec![f64::INFINITY; nc];
    let mut row_seen = vec![false; nr];
    let mut col_seen = vec![false; nc];
    let mut remaining: Vec<usize> = Vec::with_capacity(nc);
    for cur in 0..nr {
        remaining.clear();
        remaining.extend((0..nc).rev());
        row_seen.fill(false);
        col_seen.fill(false);
        path_cost.fill(f64::INFINITY);
        let mut min_val = 0.0f64;
        let mut i = cur;
        let sink = loop {
            let mut index = 0usize;
            let mut lowest = f64::INFINITY;
            row_seen[i] = true;
            for (it, &j) in remaining.iter().enumerate() {
                let r = min_val + c[i * nc + j] - u[i] - v[j];
                if r < path_cost[j] {
                    path[j] = i;
                    path_cost[j] = r;
                }
                if path_cost[j] < lowest || (path_cost[j] == lowest && row4col[j] == NONE) {
                    lowest = path_cost[j];
                    index = it;
                }
            }
            min_val = lowest;
            let j = remaining.swap_remove(index);
            col_seen[j] = true;
            if row4col[j] == NONE {
                break j;
            }
            i = row4col[j];
        };
        u[cur] += min_val;
        for i in 0..nr {
            if row_seen[i] && i != cur {
                u[i] += min_val - path_cost[col4row[i]];
            }
        }
        for j in 0..nc {
            if col_seen[j] {
                v[j] -= min_val - path_cost[j];
            }
        }
        let mut j = sink;
        loop {
            let i = path[j];
            row4col[j] = i;
            std::mem::swap(&mut col4row[i], &mut j);
            if i == cur {
                break;
            }
        }
    }
    if transpose {
        // (original row, original column) by original row: col4row holds original rows
        let mut pairs: Vec<(usize, usize)> =
            col4row.iter().enumerate().map(|(j, &i)| (i, j)).collect();
        pairs.sort_unstable();
        pairs
    } else {
        col4row.into_iter().enumerate().collect()
    }
}

/// Frames larger than this many dense cells (128 MiB of f64) keep the per-component optimum
/// even where it ties: TrackEval itself would allocate the same dense matrix.
pub const MAX_DENSE_CELLS: usize = 1 << 24;

/// One weighted edge of a bipartite graph: `(row, col, weight)`, weight >= 0.
pub type Edge = (u32, u32, f64);

/// Reusable scratch space for [`SparseMatcher::solve`].
#[derive(Default)]
pub struct SparseMatcher {
    parent: Vec<u32>,
    component_of_root: Vec<u32>,
    local_index: Vec<u32>,
    edge_component: Vec<u32>,
    hungarian: Hungarian,
    assignment: Vec<usize>,
    dense_solves: usize,
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        parent[x as usize] = parent[p as usize];
        x = p;
    }
    x
}

impl SparseMatcher {
    /// A matcher with empty scratch space.
    pub fn new() -> Self {
        Self::default()
    }

    /// Maximum-weight matching of a sparse bipartite graph (absent pairs weigh 0). Returns the
    /// indices into `edges` of the matched edges, in increasing order. Each row and column
    /// appears at most once in `edges` per pair. Where several matchings are optimal, which one
    /// is returned is not specified (see [`Self::solve_like_scipy`]).
    pub fn solve(&mut self, n_rows: usize, n_cols: usize, edges: &[Edge]) -> Vec<usize> {
        self.solve_components(n_rows, n_cols, edges, false)
            .unwrap_or_default()
    }

    /// As [`Self::solve`], and where several matchings are optimal (within a relative 1e-9),
    /// the one SciPy's `linear_sum_assignment` takes on the dense matrix of `-weight` (0 where
    /// there is no edge), rows and columns in their index order: what TrackEval matches.
    pub fn solve_like_scipy(&mut self, n_rows: usize, n_cols: usize, edges: &[Edge]) -> Vec<usize> {
        match self.solve_components(n_rows, n_cols, edges, true) {
            Some(matched) => matched,
            None => {
                self.dense_solves += 1;
                dense_like_scipy(n_rows, n_cols, edges)
            }
        }
    }

    /// How many calls of [`Self::solve_like_scipy`] found a rival optimum and solved densely
    /// (the slow path; a diagnostic for benchmarks and tests).
    pub fn dense_solves(&self) -> usize {
        self.dense_solves
    }

    /// The per-component optimum; `None` when `check_ties` is set and some component has a
    /// rival optimum (and the frame is small enough for the dense solve).
    fn solve_components(
        &mut self,
        n_rows: usize,
        n_cols: usize,
        edges: &[Edge],
        check_ties: bool,
    ) -> Option<Vec<usize>> {
        let check_ties = check_ties && n_rows.saturating_mul(n_cols) <= MAX_DENSE_CELLS;
        let mut matched = Vec::new();
        if edges.is_empty() {
            return Some(matched);
        }
        let nodes = n_rows + n_cols;
        self.parent.clear();
        self.parent.extend(0..nodes as u32);
        for &(r, c, _) in edges {
            let a = find(&mut self.parent, r);
            let b = find(&mut self.parent, n_rows as u32 + c);
            if a != b {
                // smaller root wins: deterministic
                let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                self.parent[hi as usize] = lo;
            }
        }
        // Number the components in order of first appearance among the edges.
        self.component_of_root.clear();
        self.component_of_root.resize(nodes, u32::MAX);
        self.edge_component.clear();
        let mut sizes: Vec<u32> = Vec::new();
        for &(r, _, _) in edges {
            let root = find(&mut self.parent, r) as usize;
            if self.component_of_root[root] == u32::MAX {
                self.component_of_root[root] = sizes.len() as u32;
                sizes.push(0);
            }
            let k = self.component_of_root[root];
            sizes[k as usize] += 1;
            self.edge_component.push(k);
        }
        // Edge lists per component (counting sort keeps input order inside a component).
        let mut start = vec![0usize; sizes.len() + 1];
        for (k, s) in sizes.iter().enumerate() {
            start[k + 1] = start[k] + *s as usize;
        }
        let mut fill = start.clone();
        let mut order = vec![0usize; edges.len()];
        for (e, &k) in self.edge_component.iter().enumerate() {
            order[fill[k as usize]] = e;
            fill[k as usize] += 1;
        }
        self.local_index.clear();
        self.local_index.resize(nodes, u32::MAX);
        let mut rows: Vec<u32> = Vec::new();
        let mut cols: Vec<u32> = Vec::new();
        let mut dense: Vec<f64> = Vec::new();
        let mut edge_at: Vec<usize> = Vec::new();
        for k in 0..sizes.len() {
            let comp = &order[start[k]..start[k + 1]];
            if comp.len() == 1 {
                matched.push(comp[0]);
                continue;
            }
            rows.clear();
            cols.clear();
            for &e in comp {
                let (r, c, _) = edges[e];
                let rn = r as usize;
                let cn = n_rows + c as usize;
                if self.local_index[rn] == u32::MAX {
                    self.local_index[rn] = rows.len() as u32;
                    rows.push(r);
                }
                if self.local_index[cn] == u32::MAX {
                    self.local_index[cn] = cols.len() as u32;
                    cols.push(c);
                }
            }
            // A star (one row or one column: a box that overlaps several others, the common
            // case) matches its heaviest edge, the first of equal ones.
            if rows.len() == 1 || cols.len() == 1 {
                let mut best = comp[0];
                for &e in &comp[1..] {
                    if edges[e].2 > edges[best].2 {
                        best = e;
                    }
                }
                let w = edges[best].2;
                let tied = check_ties
                    && w > 0.0
                    && comp
                        .iter()
                        .any(|&e| e != best && edges[e].2 >= w - 1e-9 * w);
                for &r in &rows {
                    self.local_index[r as usize] = u32::MAX;
                }
                for &c in &cols {
                    self.local_index[n_rows + c as usize] = u32::MAX;
                }
                if tied {
                    return None;
                }
                matched.push(best);
                continue;
            }
            // Orient so that rows <= cols, then minimise the negated weights.
            let transpose = rows.len() > cols.len();
            let (nr, nc) = if transpose {
                (cols.len(), rows.len())
            } else {
                (rows.len(), cols.len())
            };
            dense.clear();
            dense.resize(nr * nc, 0.0);
            edge_at.clear();
            edge_at.resize(nr * nc, usize::MAX);
            for &e in comp {
                let (r, c, w) = edges[e];
                let lr = self.local_index[r as usize] as usize;
                let lc = self.local_index[n_rows + c as usize] as usize;
                let at = if transpose {
                    lc * nc + lr
                } else {
                    lr * nc + lc
                };
                dense[at] = -w;
                edge_at[at] = e;
            }
            self.assignment.clear();
            let solved = self.hungarian.solve(nr, nc, &dense);
            self.assignment.extend_from_slice(solved);
            let assignment = &self.assignment;
            if check_ties
                && has_rival_optimum(
                    &mut self.hungarian,
                    (nr, nc),
                    &mut dense,
                    &edge_at,
                    assignment,
                )
            {
                // leave the scratch space clean for the next call
                for &r in &rows {
                    self.local_index[r as usize] = u32::MAX;
                }
                for &c in &cols {
                    self.local_index[n_rows + c as usize] = u32::MAX;
                }
                return None;
            }
            let first = matched.len();
            for (i, &j) in assignment.iter().enumerate() {
                let e = edge_at[i * nc + j];
                if e != usize::MAX {
                    matched.push(e);
                }
            }
            matched[first..].sort_unstable();
            for &r in &rows {
                self.local_index[r as usize] = u32::MAX;
            }
            for &c in &cols {
                self.local_index[n_rows + c as usize] = u32::MAX;
            }
        }
        matched.sort_unstable();
        Some(matched)
    }
}

/// Total weight (negated cost) of the assigned cells that hold an edge.
fn assigned_weight(nc: usize, dense: &[f64], edge_at: &[usize], assignment: &[usize]) -> f64 {
    assignment
        .iter()
        .enumerate()
        .filter(|&(i, &j)| edge_at[i * nc + j] != usize::MAX)
        .map(|(i, &j)| -dense[i * nc + j])
        .sum()
}

/// Whether another matching of the component weighs as much as the optimum `assignment`
/// (within a relative 1e-9, far above rounding). Every other matching leaves out one of the
/// optimum's edges (one that kept them all and added an edge would weigh more), so the best
/// matching without each of them in turn is the best rival.
fn has_rival_optimum(
    hungarian: &mut Hungarian,
    (nr, nc): (usize, usize),
    dense: &mut [f64],
    edge_at: &[usize],
    assignment: &[usize],
) -> bool {
    let best = assigned_weight(nc, dense, edge_at, assignment);
    if best <= 0.0 {
        // only weightless edges: no matching of them counts
        return false;
    }
    let tolerance = 1e-9 * best;
    for (i, &j) in assignment.iter().enumerate() {
        let at = i * nc + j;
        if edge_at[at] == usize::MAX {
            continue;
        }
        let kept = std::mem::replace(&mut dense[at], 0.0);
        let rival = hungarian.solve(nr, nc, dense);
        let rival_weight = assigned_weight(nc, dense, edge_at, rival);
        dense[at] = kept;
        if rival_weight >= best - tolerance {
            return true;
        }
    }
    false
}

/// The matched edges of SciPy's assignment of the whole dense `-weight` matrix.
fn dense_like_scipy(n_rows: usize, n_cols: usize, edges: &[Edge]) -> Vec<usize> {
    let mut cost = vec![0.0f64; n_rows * n_cols];
    let mut edge_at = vec![usize::MAX; n_rows * n_cols];
    for (e, &(r, c, w)) in edges.iter().enumerate() {
        let at = r as usize * n_cols + c as usize;
        cost[at] = -w;
        edge_at[at] = e;
    }
    let mut matched: Vec<usize> = scipy_linear_sum_assignment(n_rows, n_cols, &cost)
        .into_iter()
        .map(|(r, c)| edge_at[r * n_cols + c])
        .filter(|&e| e != usize::MAX)
        .collect();
    matched.sort_unstable();
    matched
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Best total weight over all matchings, by exhaustive search.
    fn brute_force(n_rows: usize, n_cols: usize, w: &[f64]) -> f64 {
        fn go(r: usize, n_rows: usize, n_cols: usize, w: &[f64], used: &mut Vec<bool>) -> f64 {
            if r == n_rows {
                return 0.0;
            }
            let mut best = go(r + 1, n_rows, n_cols, w, used);
            for c in 0..n_cols {
                if !used[c] && w[r * n_cols + c] > 0.0 {
                    used[c] = true;
                    best = best.max(w[r * n_cols + c] + go(r + 1, n_rows, n_cols, w, used));
                    used[c] = false;
                }
            }
            best
        }
        go(0, n_rows, n_cols, w, &mut vec![false; n_cols])
    }

    #[test]
    fn sparse_matching_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut matcher = SparseMatcher::new();
        for _ in 0..300 {
            let n_rows = rng.random_range(1..7usize);
            let n_cols = rng.random_range(1..7usize);
            let mut w = vec![0.0; n_rows * n_cols];
            let mut edges = Vec::new();
            for r in 0..n_rows {
                for c in 0..n_cols {
                    if rng.random_bool(0.35) {
                        let x: f64 = rng.random_range(0.01..1.0);
                        w[r * n_cols + c] = x;
                        edges.push((r as u32, c as u32, x));
                    }
                }
            }
            let m = matcher.solve(n_rows, n_cols, &edges);
            let total: f64 = m.iter().map(|&e| edges[e].2).sum();
            let mut rows_seen = vec![false; n_rows];
            let mut cols_seen = vec![false; n_cols];
            for &e in &m {
                let (r, c, _) = edges[e];
                assert!(!rows_seen[r as usize] && !cols_seen[c as usize]);
                rows_seen[r as usize] = true;
                cols_seen[c as usize] = true;
            }
            assert!((total - brute_force(n_rows, n_cols, &w)).abs() < 1e-12);
        }
    }

    /// A frame too large for a dense matrix keeps a per-component optimum on ties (without
    /// the bound this would allocate 320 MB and take SciPy's O(n^3) steps).
    #[test]
    fn huge_frames_are_not_solved_densely() {
        let (rows, cols) = (5000, 4000);
        assert!(rows * cols > MAX_DENSE_CELLS);
        let edges: Vec<Edge> = vec![(0, 0, 1.0), (0, 1, 1.0), (4999, 3999, 0.5)];
        let m = SparseMatcher::new().solve_like_scipy(rows, cols, &edges);
        assert_eq!(m.len(), 2);
        assert_eq!(m[1], 2);
    }

    /// Only a rival optimum sends a frame to SciPy's dense steps: a star or a larger component
    /// with one optimum stays on the fast path, weightless edges never count as a tie.
    #[test]
    fn only_rival_optima_take_the_dense_path() {
        let mut m = SparseMatcher::new();
        let unique: [&[Edge]; 4] = [
            &[(0, 0, 0.7), (0, 1, 0.6), (0, 2, 0.5)], // a star
            &[(0, 0, 0.7), (1, 0, 0.6)],              // a star on a column
            &[(0, 0, 1.0), (0, 1, 0.5), (1, 1, 1.0), (1, 0, 0.4)], // 2 x 2, one optimum
            &[(0, 0, 0.0), (0, 1, 0.0)],              // weightless
        ];
        for (k, edges) in unique.iter().enumerate() {
            m.solve_like_scipy(2, 3, edges);
            assert_eq!(m.dense_solves(), 0, "case {k}");
        }
        // a tied star, then a 2 x 2 whose two matchings weigh the same
        m.solve_like_scipy(1, 2, &[(0, 0, 0.5), (0, 1, 0.5)]);
        assert_eq!(m.dense_solves(), 1);
        m.solve_like_scipy(2, 2, &[(0, 0, 1.0), (0, 1, 0.5), (1, 1, 1.0), (1, 0, 1.5)]);
        assert_eq!(m.dense_solves(), 2);
        // the plain solve never goes dense
        m.solve(1, 2, &[(0, 0, 0.5), (0, 1, 0.5)]);
        assert_eq!(m.dense_solves(), 2);
    }

    /// A rival optimum sends the frame to SciPy's dense steps; a unique optimum does not need
    /// them (checked through the scratch space left clean for the next frame).
    #[test]
    fn ties_are_found_and_the_scratch_space_stays_clean() {
        let mut matcher = SparseMatcher::new();
        // one row, two columns of equal weight: SciPy scans the columns from the last one and
        // keeps the later-scanned free column on a tie, i.e. column 0
        assert_eq!(
            matcher.solve_like_scipy(1, 2, &[(0, 0, 1.0), (0, 1, 1.0)]),
            vec![0]
        );
        assert_eq!(
            matcher.solve_like_scipy(1, 2, &[(0, 1, 1.0), (0, 0, 1.0)]),
            vec![1]
        );
        // after an early return, a unique optimum on the same matcher
        assert_eq!(
            matcher.solve_like_scipy(2, 2, &[(0, 0, 1.0), (0, 1, 0.5), (1, 1, 1.0)]),
            vec![0, 2]
        );
    }

    #[test]
    fn dense_hungarian_known_case() {
        // rows 2, cols 3: best is (0 -> 1), (1 -> 0): 1 + 2 = 3
        let cost = [4.0, 1.0, 3.0, 2.0, 0.5, 5.0];
        let a = hungarian_min(2, 3, &cost);
        assert_eq!(a, vec![1, 0]);
    }
}
