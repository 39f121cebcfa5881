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
//! Crouse, 2016) on the sparse graph of allowed pairs. Every row gets a private "unmatched"
//! column of lexicographic cost `(1, 0)`; then every row can always be assigned, a forbidden
//! pair never needs to exist at all, and minimising `(unmatched rows, cost)` is exactly
//! "most matches, then least cost". Each augmentation is a Dijkstra search (with dual
//! potentials keeping reduced costs non-negative) that only touches the allowed pairs it
//! reaches; gating leaves few, so the solve is close to linear in their number.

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
        Self {
            rows,
            cols,
            cost: vec![0.0; rows * cols],
            allowed: vec![false; rows * cols],
        }
    }

    /// From row-major costs and an allowed mask of the same length. Non-finite costs count
    /// as forbidden.
    ///
    /// # Panics
    /// If the slices do not have `rows * cols` entries.
    pub fn from_parts(rows: usize, cols: usize, cost: Vec<f64>, allowed: Vec<bool>) -> Self {
        assert_eq!(
            cost.len(),
            rows * cols,
            "cost must have rows * cols entries"
        );
        assert_eq!(
            allowed.len(),
            rows * cols,
            "allowed must have rows * cols entries"
        );
        let allowed = allowed
            .iter()
            .zip(&cost)
            .map(|(&a, c)| a && c.is_finite())
            .collect();
        Self {
            rows,
            cols,
            cost,
            allowed,
        }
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
    let mut edges = Vec::new();
    for r in 0..m.rows {
        for c in 0..m.cols {
            if m.allowed[r * m.cols + c] {
                edges.push((r, c, m.cost[r * m.cols + c]));
            }
        }
    }
    solve_edges(m.rows, m.cols, &edges)
}

/// [`solve`] on a sparse problem: the allowed pairs as `(row, col, cost)` edges, every other
/// pair forbidden. Edges with a non-finite cost are ignored; if a pair is listed twice, the
/// cheaper edge counts. Returns the matched pairs sorted by row.
///
/// # Panics
/// If an edge's row or column is out of range.
pub fn solve_edges(rows: usize, cols: usize, edges: &[(usize, usize, f64)]) -> Vec<(usize, usize)> {
    for &(r, c, _) in edges {
        assert!(
            r < rows && c < cols,
            "edge ({r}, {c}) outside a {rows} x {cols} problem"
        );
    }
    // Augment from the side with fewer linked nodes: one Dijkstra search per such row.
    let count_linked = |n: usize, side: &dyn Fn(&(usize, usize, f64)) -> usize| {
        let mut seen = vec![false; n];
        edges
            .iter()
            .filter(|e| e.2.is_finite())
            .for_each(|e| seen[side(e)] = true);
        seen.iter().filter(|&&x| x).count()
    };
    let transposed = count_linked(cols, &|e| e.1) < count_linked(rows, &|e| e.0);
    let (nr, nc) = if transposed {
        (cols, rows)
    } else {
        (rows, cols)
    };
    let graph = Graph::new(
        nr,
        nc,
        edges.iter().filter(|e| e.2.is_finite()).map(|&(r, c, v)| {
            if transposed {
                (c, r, v)
            } else {
                (r, c, v)
            }
        }),
    );
    let col_of_row = sparse_shortest_augmenting_path(&graph);
    let mut pairs: Vec<(usize, usize)> = col_of_row
        .iter()
        .enumerate()
        .filter(|&(_, &c)| c < nc) // a column >= nc is the row's "unmatched" column
        .map(|(r, &c)| if transposed { (c, r) } else { (r, c) })
        .collect();
    pairs.sort_unstable();
    pairs
}

/// Adjacency lists (compressed rows) of the allowed pairs, duplicates merged to the cheapest.
struct Graph {
    rows: usize,
    cols: usize,
    start: Vec<usize>,
    col: Vec<usize>,
    cost: Vec<f64>,
}

impl Graph {
    fn new(rows: usize, cols: usize, edges: impl Iterator<Item = (usize, usize, f64)>) -> Self {
        let mut list: Vec<(usize, usize, f64)> = edges.collect();
        // by row, then column, then cost: duplicates become adjacent, the cheapest first
        // (the tracker hands its edges over strictly sorted, so this is usually one check)
        if !list.windows(2).all(|w| (w[0].0, w[0].1) < (w[1].0, w[1].1)) {
            list.sort_unstable_by(|a, b| (a.0, a.1).cmp(&(b.0, b.1)).then(a.2.total_cmp(&b.2)));
            list.dedup_by(|later, first| (later.0, later.1) == (first.0, first.1));
        }
        let mut start = vec![0usize; rows + 1];
        for &(r, _, _) in &list {
            start[r + 1] += 1;
        }
        for r in 0..rows {
            start[r + 1] += start[r];
        }
        let col = list.iter().map(|e| e.1).collect();
        let cost = list.iter().map(|e| e.2).collect();
        Self {
            rows,
            cols,
            start,
            col,
            cost,
        }
    }
}

/// Min-cost assignment of every row to a real column (allowed pair) or to its own
/// "unmatched" column `cols + row` at cost `(1, 0)`; returns the column of each row.
fn sparse_shortest_augmenting_path(g: &Graph) -> Vec<usize> {
    const NONE: usize = usize::MAX;
    let (nr, nc) = (g.rows, g.cols + g.rows);
    let mut u = vec![LexCost::ZERO; nr];
    let mut v = vec![LexCost::ZERO; nc];
    let mut col_of_row = vec![NONE; nr];
    let mut row_of_col = vec![NONE; nc];
    let mut shortest = vec![LexCost::INFINITY; nc];
    let mut path = vec![NONE; nc];
    let mut col_done = vec![false; nc];
    // per search: columns reached (in order reached) and rows scanned
    let mut reached: Vec<usize> = Vec::new();
    let mut rows_scanned: Vec<usize> = Vec::new();

    for start in 0..nr {
        if g.start[start] == g.start[start + 1] {
            col_of_row[start] = g.cols + start; // no allowed pair: unmatched, nothing to search
            row_of_col[g.cols + start] = start;
            continue;
        }
        let mut i = start;
        let mut min_val = LexCost::ZERO;
        let sink = loop {
            rows_scanned.push(i);
            // relax the row's allowed pairs and its own "unmatched" column
            let edges =
                (g.start[i]..g.start[i + 1]).map(|k| (g.col[k], LexCost::allowed(g.cost[k])));
            for (j, c) in edges.chain(std::iter::once((g.cols + i, LexCost::FORBIDDEN))) {
                if col_done[j] {
                    continue;
                }
                let reduced = min_val + c - u[i] - v[j];
                if reduced < shortest[j] {
                    if shortest[j] == LexCost::INFINITY {
                        reached.push(j);
                    }
                    shortest[j] = reduced;
                    path[j] = i;
                }
            }
            // the closest column not yet done; on ties a free one (ends the search sooner),
            // then the first reached
            let mut best = NONE;
            for &j in &reached {
                if col_done[j] {
                    continue;
                }
                if best == NONE
                    || shortest[j] < shortest[best]
                    || (shortest[j] == shortest[best]
                        && row_of_col[j] == NONE
                        && row_of_col[best] != NONE)
                {
                    best = j;
                }
            }
            // the start row's own "unmatched" column is always reached, so `best` exists
            min_val = shortest[best];
            col_done[best] = true;
            if row_of_col[best] == NONE {
                break best;
            }
            i = row_of_col[best];
        };

        // dual update: reduced costs stay non-negative, those on the search tree zero
        u[start] = u[start] + min_val;
        for &r in &rows_scanned {
            if r != start {
                u[r] = u[r] + min_val - shortest[col_of_row[r]];
            }
        }
        for &j in &reached {
            if col_done[j] {
                v[j] = v[j] - (min_val - shortest[j]);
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
        // reset only what this search touched
        for &j in &reached {
            shortest[j] = LexCost::INFINITY;
            path[j] = NONE;
            col_done[j] = false;
        }
        reached.clear();
        rows_scanned.clear();
    }
    col_of_row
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
    const ZERO: Self = Self {
        forbidden: 0,
        cost: 0.0,
    };
    const FORBIDDEN: Self = Self {
        forbidden: 1,
        cost: 0.0,
    };
    /// Larger than any reachable value; only ever compared, never added to.
    const INFINITY: Self = Self {
        forbidden: i64::MAX,
        cost: f64::INFINITY,
    };

    fn allowed(cost: f64) -> Self {
        Self { forbidden: 0, cost }
    }
}

impl Add for LexCost {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            forbidden: self.forbidden + o.forbidden,
            cost: self.cost + o.cost,
        }
    }
}

impl Sub for LexCost {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self {
            forbidden: self.forbidden - o.forbidden,
            cost: self.cost - o.cost,
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_matrix_knows_its_shape_and_entries() {
        let mut m = MaskedCosts::all_forbidden(2, 3);
        assert_eq!((m.rows(), m.cols()), (2, 3));
        assert!(!m.is_allowed(1, 2));
        m.allow(1, 2, 0.75);
        assert!(m.is_allowed(1, 2) && !m.is_allowed(0, 2));
        assert_eq!(m.cost(1, 2), 0.75);
        m.allow(0, 1, f64::NAN);
        assert!(!m.is_allowed(0, 1));
    }

    /// Every matching over allowed pairs, by recursion over rows: returns the best
    /// (number of matches, total cost) lexicographically (more matches, then less cost).
    fn brute_force(m: &MaskedCosts) -> (usize, f64) {
        fn go(
            m: &MaskedCosts,
            r: usize,
            used: &mut Vec<bool>,
            n: usize,
            c: f64,
            best: &mut (usize, f64),
        ) {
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
        // the same problem handed over as unsorted edges (the solver's sorting path)
        let mut edges: Vec<(usize, usize, f64)> = (0..m.rows)
            .flat_map(|r| (0..m.cols).map(move |c| (r, c)))
            .filter(|&(r, c)| m.is_allowed(r, c))
            .map(|(r, c)| (r, c, m.cost(r, c)))
            .collect();
        edges.reverse();
        let unsorted = solve_edges(m.rows, m.cols, &edges);
        let unsorted_total: f64 = unsorted.iter().map(|&(r, c)| m.cost(r, c)).sum();
        prop_assert_eq!(unsorted.len(), n);
        prop_assert!((unsorted_total - best).abs() <= 1e-9 * (1.0 + best.abs()));
        prop_assert!(
            (total - best).abs() <= 1e-9 * (1.0 + best.abs()),
            "cost {} vs optimum {}",
            total,
            best
        );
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
            (
                cost,
                proptest::collection::vec(proptest::bool::weighted(0.45), r * c),
            )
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
    fn sparse_edges_duplicates_and_bad_costs() {
        // duplicate pair: the cheaper edge counts; NaN edges are ignored
        let edges = [(0, 0, 5.0), (0, 0, 1.0), (1, 0, 2.0), (1, 1, f64::NAN)];
        assert_eq!(solve_edges(2, 2, &edges), vec![(0, 0)]);
        assert_eq!(solve_edges(3, 4, &[]), vec![]);
        assert_eq!(solve_edges(3, 4, &[(2, 3, 0.0)]), vec![(2, 3)]);
    }

    #[test]
    fn a_later_cheaper_row_takes_a_contested_column() {
        // Rows meet the solver in order; when a search ends in its row's "unmatched" column
        // the duals' forbidden counts move (u up, v down), and a later cheaper row must still
        // see the contested column at its true reduced cost. Found by the mutant that adds
        // instead of subtracting forbidden counts: 600 random cases rarely build this.
        let mut m = MaskedCosts::all_forbidden(3, 3);
        for (r, c) in [(0, 0.9), (1, 0.5), (2, 0.1)] {
            m.allow(r, 0, c);
        }
        assert_eq!(solve(&m), vec![(2, 0)]);
        // the case proptest shrank to (the mutant fails it, not the plain case above): rows 1,
        // 2 and 4 contest column 2, and row 3's search in between moves the duals elsewhere
        let mut m = MaskedCosts::all_forbidden(5, 6);
        m.allow(1, 2, 1.0);
        m.allow(2, 2, 1.0);
        for c in [1, 4, 5] {
            m.allow(3, c, 0.0);
        }
        m.allow(4, 2, 0.0);
        let pairs = solve(&m);
        assert_eq!(pairs.len(), 2);
        assert!(pairs.contains(&(4, 2)), "{pairs:?}");
    }

    #[test]
    fn tall_matrix_is_transposed() {
        // 3 rows, 1 column: the cheapest row wins
        let m = MaskedCosts::from_parts(3, 1, vec![3.0, 1.0, 2.0], vec![true; 3]);
        assert_eq!(solve(&m), vec![(1, 0)]);
    }
}
