"""Writes lsap.txt for crates/minksort-eval/tests/scipy_ties.rs: small cost matrices full of exact
ties (entries drawn from a few values, as a frame's negated CLEAR or HOTA scores on a pixel
lattice are) with the assignment SciPy's ``linear_sum_assignment`` returns for each.

One matrix per line: ``rows cols | cost, row-major | row,col pairs as SciPy returns them``.
Regenerate (deliberately, e.g. for a new SciPy version, saying why in the commit):

    .venv/bin/python crates/minksort-eval/tests/scipy/make_fixtures.py
"""

from pathlib import Path

import numpy as np
import scipy
from scipy.optimize import linear_sum_assignment

VALUES = [0.0, 0.0, 0.0, -0.25, -1 / 3, -0.5, -0.6, -1.0, -1000.0, -1000.5, -1001.0]


def main():
    rng = np.random.default_rng(2026)
    lines = [f"# SciPy {scipy.__version__} linear_sum_assignment (written by make_fixtures.py; do not edit)"]
    for _ in range(400):
        rows, cols = (int(x) for x in rng.integers(1, 8, 2))
        cost = rng.choice(VALUES, size=(rows, cols))
        a, b = linear_sum_assignment(cost)
        lines.append(f"{rows} {cols} | " + " ".join(repr(float(x)) for x in cost.ravel()) + " | "
                     + " ".join(f"{i},{j}" for i, j in zip(a, b)))
    (Path(__file__).resolve().parent / "lsap.txt").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
