//! Optimal assignment with forbidden pairs.
//!
//! The problem: a `rows x cols` cost matrix in which some pairs are *forbidden* (gated out).
//! Find a matching that uses only allowed pairs, has **as many matches as possible**, and
//! among those has the **least total cost**. This is what SciPy's `linear_sum_assignment`
//! returns when forbidden pairs are set to a large constant and dropped afterwards, but
//! without the constant: the cost of a pair is the lexicographic pair
//! `(forbidden ? 1 : 0, forbidden ? 0 : cost)`, so no magnitude of real costs can ever make a
//! forbidden pair, or an empty matching, look cheaper (the published tracking code lost its
//! gate exactly that way, by rescaling a matrix that held a big constant).
//!
//! Solver: the shortest-augmenting-path method (Jonker-Volgenant family, as described by
//! Crouse, 2016) on each connected component of the allowed-pair graph. Gating leaves most
//! pairs forbidden, so components are tiny and the whole solve is close to linear in the
//! number of allowed pairs. Rows or columns without any allowed pair never enter a solve.

use std::cmp::Ordering;
use std::ops::{Add, Sub};

/// A cost matrix with a mask of allowed pairs, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskedCosts {
    rows: usize,
    cols: usize,
    cost: Vec<f64>,
    allowed: Vec<bool>,
}

impl MaskedCosts {
    /// A `rows x cols` matrix with every pair forbidden.
    pub fn all_forbidden(rows: usize, cols: usize) -> Self {
        Self { rows, cols, cost: vec![0.0; rows * cols], allowed: vec![false; rows * cols] }
    }

    /// From row-major costs and an allowed mask of the same length. Non-finite costs count
    /// as forbidden.
    ///
    /// # Panics
    /// If the slices do not have `rows * cols` entries.
    pub fn from_parts(rows: usize, cols: usize, cost: Vec<f64>, allowed: Vec<bool>) -> Self {
        assert_eq!(cost.len(), rows * cols, "cost must have rows * cols entries");
        assert_eq!(allowed.len(), rows * cols, "allowed must have rows * cols entries");
        let allowed = allowed.iter().zip(&cost).map(|(&a, c)| a && c.is_finite()).collect();
        Self { rows, cols, cost, allowed }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Allows pair `(row, col)` at `cost` (a non-finite cost keeps it forbidden).
    pub fn allow(&mut self, row: usize, col: usize, cost: f64) {
        let k = row * self.cols + col;
        self.cost[k] = cost;
        self.allowed[k] = cost.is_finite();
    }

    /// Whether `(row, col)` may be matched.
    pub fn is_allowed(&self, row: usize, col: usize) -> bool {
        self.allowed[row * self.cols + col]
    }

    /// Cost of `(row, col)` (meaningless if forbidden).
    pub fn cost(&self, row: usize, col: usize) -> f64 {
        self.cost[row * self.cols + col]
    }
}

/// Solves the assignment: returns the matched `(row, col)` pairs, sorted by row.
///
/// Every returned pair is allowed; the number of pairs is the maximum possible over allowed
/// pairs, and their total cost is the least among matchings of that size.
///
/// ```
/// use minksort::assignment::{solve, MaskedCosts};
/// let mut m = MaskedCosts::all_forbidden(2, 2);
/// m.allow(0, 0, 1.0);
/// m.allow(0, 1, 5.0);
/// m.allow(1, 0, 0.5);
/// // The greedy choice (1, 0) at 0.5 leaves row 0 with (0, 1) at 5: two matches beat one.
/// assert_eq!(solve(&m), vec![(0, 1), (1, 0)]);
/// ```
pub fn solve(m: &MaskedCosts) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    for component in connected_components(m) {
        solve_component(m, &component, &mut pairs);
    }
    pairs.sort_unstable();
    pairs
}

/// Rows and columns linked (directly or through others) by allowed pairs.
struct Component {
    rows: Vec<usize>,
    cols: Vec<usize>,
}

/// Union-find over `rows + cols` nodes; isolated rows/columns are left out.
fn connected_components(m: &MaskedCosts) -> Vec<Component> {
    let n = m.rows + m.cols;
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut linked = vec![false; n];
    for r in 0..m.rows {
        for c in 0..m.cols {
            if m.allowed[r * m.cols + c] {
                linked[r] = true;
                linked[m.rows + c] = true;
                let (a, b) = (find(&mut parent, r), find(&mut parent, m.rows + c));
                if a != b {
                    parent[a.max(b)] = a.min(b);
                }
            }
        }
    }
    // Group by root, in order of first appearance so the result never depends on hashing.
    let mut slot = vec![usize::MAX; n];
    let mut components: Vec<Component> = Vec::new();
    for x in 0..n {
        if !linked[x] {
            continue;
        }
        let root = find(&mut parent, x);
        if slot[root] == usize::MAX {
            slot[root] = components.len();
            components.push(Component { rows: Vec::new(), cols: Vec::new() });
        }
        let comp = &mut components[slot[root]];
        if x < m.rows {
            comp.rows.push(x);
        } else {
            comp.cols.push(x - m.rows);
        }
    }
    components
}

fn solve_component(m: &MaskedCosts, comp: &Component, out: &mut Vec<(usize, usize)>) {
    // The solver wants rows <= cols; transpose the component if needed.
    let transposed = comp.rows.len() > comp.cols.len();
    let (outer, inner) = if transposed { (&comp.cols, &comp.rows) } else { (&comp.rows, &comp.cols) };
    let (nr, nc) = (outer.len(), inner.len());
    let mut cost = Vec::with_capacity(nr * nc);
    for &a in outer {
        for &b in inner {
            let (r, c) = if transposed { (b, a) } else { (a, b) };
            let k = r * m.cols + c;
            cost.push(if m.allowed[k] { LexCost::allowed(m.cost[k]) } else { LexCost::FORBIDDEN });
        }
    }
    let col_of_row = shortest_augmenting_path(nr, nc, &cost);
    for (i, &j) in col_of_row.iter().enumerate() {
        if cost[i * nc + j].forbidden == 0 {
            let (r, c) = if transposed { (inner[j], outer[i]) } else { (outer[i], inner[j]) };
            out.push((r, c));
        }
    }
}

/// A cost compared lexicographically: first the number of forbidden pairs, then the real
/// cost. Sums of these are exact in the first component, so "one more forbidden pair" always
/// outweighs any real cost.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LexCost {
    forbidden: i64,
    cost: f64,
}

impl LexCost {
    const ZERO: Self = Self { forbidden: 0, cost: 0.0 };
    const FORBIDDEN: Self = Self { forbidden: 1, cost: 0.0 };
    /// Larger than any reachable value; only ever compared, never added to.
    const INFINITY: Self = Self { forbidden: i64::MAX, cost: f64::INFINITY };

    fn allowed(cost: f64) -> Self {
        Self { forbidden: 0, cost }
    }
}

impl Add for LexCost {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self { forbidden: self.forbidden + o.forbidden, cost: self.cost + o.cost }
    }
}

impl Sub for LexCost {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self { forbidden: self.forbidden - o.forbidden, cost: self.cost - o.cost }
    }
}

impl PartialOrd for LexCost {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        match self.forbidden.cmp(&o.forbidden) {
            Ordering::Equal => self.cost.partial_cmp(&o.cost),
            ord => Some(ord),
        }
    }
}

/// Rectangular min-cost assignment, `nr <= nc`, every row assigned (all costs finite).
/// Returns the column of each row.
///
/// For each row in turn: a Dijkstra search over reduced costs `c(i, j) - u(i) - v(j)` (kept
/// non-negative by the dual potentials `u`, `v`) finds the cheapest alternating path to a
/// free column; the duals are then adjusted and the path flipped.
fn shortest_augmenting_path(nr: usize, nc: usize, cost: &[LexCost]) -> Vec<usize> {
    debug_assert!(nr <= nc);
    const NONE: usize = usize::MAX;
    let mut u = vec![LexCost::ZERO; nr];
    let mut v = vec![LexCost::ZERO; nc];
    let mut col_of_row = vec![NONE; nr];
    let mut row_of_col = vec![NONE; nc];
    let mut shortest = vec![LexCost::INFINITY; nc];
    let mut path = vec![NONE; nc];
    let mut row_seen = vec![false; nr];
    let mut col_seen = vec![false; nc];
    let mut remaining: Vec<usize> = Vec::with_capacity(nc);

    for start in 0..nr {
        shortest.fill(LexCost::INFINITY);
        path.fill(NONE);
        row_seen.fill(false);
        col_seen.fill(false);
        remaining.clear();
        // reversed so that, among equal candidates, lower column indices are tried first
        remaining.extend((0..nc).rev());

        let mut i = start;
        let mut min_val = LexCost::ZERO;
        let sink = loop {
            row_seen[i] = true;
            let mut best_k = NONE;
            let mut lowest = LexCost::INFINITY;
            for (k, &j) in remaining.iter().enumerate() {
                let reduced = min_val + cost[i * nc + j] - u[i] - v[j];
                if reduced < shortest[j] {
                    path[j] = i;
                    shortest[j] = reduced;
                }
                // prefer a free column on ties: it ends the search sooner
                if shortest[j] < lowest || (shortest[j] == lowest && row_of_col[j] == NONE) {
                    lowest = shortest[j];
                    best_k = k;
                }
            }
            // Every cost is finite, so some column is always reachable.
            debug_assert!(best_k != NONE);
            min_val = lowest;
            let j = remaining.swap_remove(best_k);
            col_seen[j] = true;
            if row_of_col[j] == NONE {
                break j;
            }
            i = row_of_col[j];
        };

        // dual update keeps reduced costs non-negative and those on the tree at zero
        u[start] = u[start] + min_val;
        for r in 0..nr {
            if row_seen[r] && r != start {
                u[r] = u[r] + min_val - shortest[col_of_row[r]];
            }
        }
        for c in 0..nc {
            if col_seen[c] {
                v[c] = v[c] - (min_val - shortest[c]);
            }
        }
        // flip the alternating path ending at `sink`
        let mut j = sink;
        loop {
            let r = path[j];
            row_of_col[j] = r;
            let previous = std::mem::replace(&mut col_of_row[r], j);
            if r == start {
                break;
            }
            j = previous;
        }
    }
    col_of_row
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Every matching over allowed pairs, by recursion over rows: returns the best
    /// (number of matches, total cost) lexicographically (more matches, then less cost).
    fn brute_force(m: &MaskedCosts) -> (usize, f64) {
        fn go(m: &MaskedCosts, r: usize, used: &mut Vec<bool>, n: usize, c: f64, best: &mut (usize, f64)) {
            if r == m.rows {
                if n > best.0 || (n == best.0 && c < best.1) {
                    *best = (n, c);
                }
                return;
            }
            go(m, r + 1, used, n, c, best); // row r unmatched
            for col in 0..m.cols {
                if !used[col] && m.is_allowed(r, col) {
                    used[col] = true;
                    go(m, r + 1, used, n + 1, c + m.cost(r, col), best);
                    used[col] = false;
                }
            }
        }
        let mut best = (0, 0.0);
        go(m, 0, &mut vec![false; m.cols], 0, 0.0, &mut best);
        best
    }

    fn check(m: &MaskedCosts) -> Result<(), TestCaseError> {
        let pairs = solve(m);
        let mut rows_used = vec![false; m.rows];
        let mut cols_used = vec![false; m.cols];
        let mut total = 0.0;
        for &(r, c) in &pairs {
            prop_assert!(m.is_allowed(r, c), "forbidden pair ({r}, {c}) assigned");
            prop_assert!(!rows_used[r] && !cols_used[c], "row or column used twice");
            rows_used[r] = true;
            cols_used[c] = true;
            total += m.cost(r, c);
        }
        let (n, best) = brute_force(m);
        prop_assert_eq!(pairs.len(), n, "not a maximum matching");
        prop_assert!((total - best).abs() <= 1e-9 * (1.0 + best.abs()), "cost {} vs optimum {}", total, best);
        Ok(())
    }

    /// A small matrix; `levels` > 0 draws costs from few integer values (many ties).
    fn matrices(levels: u32) -> impl Strategy<Value = MaskedCosts> {
        (0usize..=6, 0usize..=6).prop_flat_map(move |(r, c)| {
            let cost = if levels > 0 {
                proptest::collection::vec((0..levels).prop_map(|x| x as f64), r * c).boxed()
            } else {
                proptest::collection::vec(-10.0f64..100.0, r * c).boxed()
            };
            (cost, proptest::collection::vec(proptest::bool::weighted(0.45), r * c))
                .prop_map(move |(cost, allowed)| MaskedCosts::from_parts(r, c, cost, allowed))
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 600, ..ProptestConfig::default() })]
        #[test]
        fn optimal_on_random_costs(m in matrices(0)) { check(&m)?; }
        #[test]
        fn optimal_with_many_ties(m in matrices(3)) { check(&m)?; }
        #[test]
        fn optimal_with_forbidden_rows(m in matrices(0), row in 0usize..6, col in 0usize..6) {
            // force an all-forbidden row and an all-forbidden column
            let mut m = m;
            let (rows, cols) = (m.rows(), m.cols());
            if rows > 0 { for c in 0..cols { m.allowed[(row % rows) * cols + c] = false; } }
            if cols > 0 { for r in 0..rows { m.allowed[r * cols + col % cols] = false; } }
            check(&m)?;
        }
    }

    #[test]
    fn big_real_costs_never_beat_a_match() {
        // SciPy with a "large constant" of 1e5 would get this wrong: a real cost of 1e9.
        let mut m = MaskedCosts::all_forbidden(2, 2);
        m.allow(0, 0, 1e9);
        m.allow(0, 1, 0.0);
        m.allow(1, 1, 0.0);
        assert_eq!(solve(&m), vec![(0, 0), (1, 1)]);
    }

    #[test]
    fn empty_and_all_forbidden() {
        assert!(solve(&MaskedCosts::all_forbidden(0, 5)).is_empty());
        assert!(solve(&MaskedCosts::all_forbidden(4, 0)).is_empty());
        assert!(solve(&MaskedCosts::all_forbidden(3, 3)).is_empty());
        let m = MaskedCosts::from_parts(1, 2, vec![f64::NAN, 1.0], vec![true, false]);
        assert!(solve(&m).is_empty(), "NaN cost must count as forbidden");
    }

    #[test]
    fn tall_matrix_is_transposed() {
        // 3 rows, 1 column: the cheapest row wins
        let m = MaskedCosts::from_parts(3, 1, vec![3.0, 1.0, 2.0], vec![true; 3]);
        assert_eq!(solve(&m), vec![(1, 0)]);
    }
}
