//! The matcher against assignments recorded from SciPy's `linear_sum_assignment` (the solver
//! TrackEval calls) on small matrices full of exact ties, where which optimal matching is taken
//! is SciPy's tie-breaking alone (`tests/scipy/lsap.txt`, written by `make_fixtures.py` there).

use std::path::Path;

use minksort_eval::assignment::{scipy_linear_sum_assignment, Edge, SparseMatcher};

struct Recorded {
    rows: usize,
    cols: usize,
    cost: Vec<f64>,
    pairs: Vec<(usize, usize)>,
}

fn recorded() -> Vec<Recorded> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/scipy/lsap.txt");
    let text = std::fs::read_to_string(&path).unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .map(|line| {
            let parts: Vec<&str> = line.split(" | ").collect();
            let size: Vec<usize> = parts[0].split(' ').map(|v| v.parse().unwrap()).collect();
            Recorded {
                rows: size[0],
                cols: size[1],
                cost: parts[1].split(' ').map(|v| v.parse().unwrap()).collect(),
                pairs: parts[2]
                    .split(' ')
                    .map(|p| {
                        let (i, j) = p.split_once(',').unwrap();
                        (i.parse().unwrap(), j.parse().unwrap())
                    })
                    .collect(),
            }
        })
        .collect()
}

/// The graph of a recorded matrix: an edge of weight `-cost` wherever the cost is below 0.
fn edges_of(r: &Recorded) -> Vec<Edge> {
    (0..r.rows * r.cols)
        .filter(|&k| r.cost[k] < 0.0)
        .map(|k| ((k / r.cols) as u32, (k % r.cols) as u32, -r.cost[k]))
        .collect()
}

/// SciPy's matched pairs that carry an edge, as `(row, col)`.
fn scipy_edges(r: &Recorded) -> Vec<(u32, u32)> {
    let mut pairs: Vec<(u32, u32)> = r
        .pairs
        .iter()
        .filter(|&&(i, j)| r.cost[i * r.cols + j] < 0.0)
        .map(|&(i, j)| (i as u32, j as u32))
        .collect();
    pairs.sort_unstable();
    pairs
}

#[test]
fn dense_assignments_are_scipys_ties_included() {
    let cases = recorded();
    assert_eq!(cases.len(), 400);
    for (n, r) in cases.iter().enumerate() {
        let got = scipy_linear_sum_assignment(r.rows, r.cols, &r.cost);
        assert_eq!(got, r.pairs, "matrix {n} ({} x {})", r.rows, r.cols);
    }
}

#[test]
fn sparse_matching_like_scipy_takes_scipys_optimum() {
    let mut matcher = SparseMatcher::new();
    let mut per_component_differs = 0;
    for (n, r) in recorded().iter().enumerate() {
        let edges = edges_of(r);
        let as_pairs = |m: Vec<usize>| -> Vec<(u32, u32)> {
            let mut p: Vec<(u32, u32)> = m.iter().map(|&e| (edges[e].0, edges[e].1)).collect();
            p.sort_unstable();
            p
        };
        let want = scipy_edges(r);
        assert_eq!(
            as_pairs(matcher.solve_like_scipy(r.rows, r.cols, &edges)),
            want,
            "matrix {n}"
        );
        // the plain solve is optimal too, but may take another of the tied optima
        let plain = as_pairs(matcher.solve(r.rows, r.cols, &edges));
        let weight = |p: &[(u32, u32)]| -> f64 {
            p.iter()
                .map(|&(i, j)| -r.cost[i as usize * r.cols + j as usize])
                .sum()
        };
        assert!((weight(&plain) - weight(&want)).abs() < 1e-9, "matrix {n}");
        per_component_differs += usize::from(plain != want);
    }
    // the fixture must hold ties that the per-component optimum breaks otherwise than SciPy
    assert!(per_component_differs > 0);
}
