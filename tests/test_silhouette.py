"""The unoccluded-area count of a fruit (`silhouette_pixels`): analytic cases, and the row-run
count against testing every pixel of the bounding box with the same hull inequality."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull, QhullError

from minksort.sim.render import _HULL_SLACK, _count_runs, _inside_hull, silhouette_pixels

INTR = {"fx": 100.0, "fy": 100.0, "cx": 0.0, "cy": 0.0, "width": 64, "height": 48}
EYE = np.eye(4)


def every_pixel(vertices, R_body, p_body, T, intr, near=0.02):
    """The reference: every pixel centre of the bounding box tested against every facet."""
    Pc = (vertices @ R_body.T + p_body - T[:3, 3]) @ T[:3, :3]
    if np.any(Pc[:, 2] <= near):
        return None
    u = intr["fx"] * Pc[:, 0] / Pc[:, 2] + intr["cx"]
    v = intr["fy"] * Pc[:, 1] / Pc[:, 2] + intr["cy"]
    u0, u1 = max(0, math.ceil(u.min())), min(intr["width"] - 1, math.floor(u.max()))
    v0, v1 = max(0, math.ceil(v.min())), min(intr["height"] - 1, math.floor(v.max()))
    if u0 > u1 or v0 > v1:
        return 0
    try:
        eq = ConvexHull(np.column_stack([u, v])).equations
    except QhullError:
        return 0
    gu, gv = np.meshgrid(np.arange(u0, u1 + 1, dtype=float), np.arange(v0, v1 + 1, dtype=float))
    q = np.column_stack([gu.ravel(), gv.ravel()])
    return int(np.all(q @ eq[:, :2].T + eq[:, 2] <= _HULL_SLACK, axis=1).sum())


def square(u_lo, u_hi, v_lo, v_hi, z=1.0, f=100.0):
    """A flat rectangle at depth z whose projection spans [u_lo, u_hi] x [v_lo, v_hi] (cx = cy = 0)."""
    return np.array([[u * z / f, v * z / f, z] for u in (u_lo, u_hi) for v in (v_lo, v_hi)])


def count(vertices, intr=INTR, T=EYE):
    return silhouette_pixels(vertices, np.eye(3), np.zeros(3), T, intr)


def test_a_rectangle_between_pixel_centres_covers_its_pixels():
    # columns 11..20 and rows 5..12: 10 x 8 pixel centres strictly inside
    assert count(square(10.5, 20.5, 4.5, 12.5)) == 80


def test_pixel_centres_on_the_edge_count_as_inside():
    # corners on pixel centres: the closed rectangle holds 11 x 9 centres (horizontal and
    # vertical facets: a_u = 0 for the top and bottom ones)
    assert count(square(10.0, 20.0, 4.0, 12.0)) == 99


def test_a_triangle_counts_its_lattice_points():
    # right triangle (0,0), (10,0), (0,10) in pixel units, shifted into the image by (5, 5):
    # lattice points with i, j >= 0, i + j <= 10: 66
    tri = np.array([[5, 5, 1.0], [15, 5, 1.0], [5, 15, 1.0]]) * [0.01, 0.01, 1.0]
    assert count(tri) == 66


def test_clipped_at_the_image_border_and_outside():
    # spans u in [-10.5, 5.5]: only columns 0..5 are in the image
    assert count(square(-10.5, 5.5, 0.5, 2.5)) == 6 * 2
    assert count(square(100.5, 120.5, 0.5, 2.5)) == 0  # right of the image
    assert count(square(3.2, 3.8, 3.2, 3.8)) == 0  # smaller than a pixel, no centre inside


def test_behind_or_too_near_the_camera_is_none_and_degenerate_is_zero():
    assert count(square(10.5, 20.5, 4.5, 12.5, z=0.01)) is None
    line = np.array([[0.1, 0.1, 1.0], [0.2, 0.2, 1.0], [0.3, 0.3, 1.0]])  # collinear: no hull
    assert count(line) == 0


def _random_case(rng):
    n = int(rng.integers(4, 400))
    kind = rng.integers(3)
    if kind == 0:  # an ellipsoid's surface (a tomato-like convex fruit)
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = d * rng.uniform(0.005, 0.06, 3)
    elif kind == 1:  # a random blob (non-convex point set)
        pts = rng.normal(scale=rng.uniform(0.002, 0.05), size=(n, 3))
    else:  # few points on pixel-aligned positions: edges through pixel centres, flat facets
        pts = np.round(rng.uniform(-12, 12, size=(n % 12 + 3, 3))) * 0.01
        pts[:, 2] = 0.0
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R_body = q * np.sign(np.linalg.det(q))
    p_body = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0.05, 1.5)])
    if kind == 2:
        R_body, p_body = np.eye(3), np.array([0.0, 0.0, 1.0])  # keep the lattice alignment
    intr = {"fx": float(rng.uniform(50, 600)), "fy": float(rng.uniform(50, 600)),
            "cx": float(rng.choice([rng.uniform(0, 320), 160.0])), "cy": float(rng.choice([rng.uniform(0, 240), 120.0])),
            "width": 320, "height": 240}
    if kind == 2:
        intr.update(fx=100.0, fy=100.0, cx=160.0, cy=120.0)
    return pts, R_body, p_body, intr


@pytest.mark.parametrize("seed", range(4))
def test_row_runs_equal_every_pixel_on_random_hulls(seed):
    rng = np.random.default_rng(seed)
    counted = 0
    for _ in range(150):
        pts, R_body, p_body, intr = _random_case(rng)
        want = every_pixel(pts, R_body, p_body, EYE, intr)
        got = silhouette_pixels(pts, R_body, p_body, EYE, intr)
        assert got == want, (seed, pts.shape, intr)
        counted += bool(want)
    assert counted > 100  # most cases cover pixels: the comparison is not vacuous


def test_a_rotated_camera_gives_the_same_count_as_the_moved_mesh():
    rng = np.random.default_rng(7)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = d * 0.03
    a = 0.3
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rz, [0.05, -0.02, -0.4]
    intr = dict(INTR, width=320, height=240, cx=160.0, cy=120.0, fx=300.0, fy=300.0)
    p = np.array([0.0, 0.0, 0.5])
    world = silhouette_pixels(pts, np.eye(3), p, T, intr)
    # the same mesh expressed in the camera frame, seen by a camera at the origin
    local = silhouette_pixels(pts @ Rz, np.eye(3), (p - T[:3, 3]) @ Rz, EYE, intr)
    assert world == every_pixel(pts, np.eye(3), p, T, intr)
    assert abs(world - local) <= 2 and world > 100  # same picture up to rounding at the edge


def test_run_ends_off_by_up_to_two_pixels_are_settled():
    # the row runs of a disc, started from ends moved by -2..2 pixels: the exact count
    rng = np.random.default_rng(3)
    ang = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    pts = np.column_stack([30 + 12.3 * np.cos(ang), 20 + 9.7 * np.sin(ang)])
    eq = ConvexHull(pts).equations
    u0, u1, rows = 18, 42, np.arange(11, 30)
    gu, gv = np.meshgrid(np.arange(u0, u1 + 1), rows)
    inside = _inside_hull(gu.ravel(), gv.ravel(), eq).reshape(gu.shape)
    want = int(inside.sum())
    first = np.array([u0 + np.argmax(r) if r.any() else u1 + 1 for r in inside])
    last = np.array([u1 - np.argmax(r[::-1]) if r.any() else u0 - 1 for r in inside])
    assert _count_runs(first, last, rows, eq, u0, u1) == want
    for _ in range(50):
        f = first + rng.integers(-2, 3, len(rows))
        l_ = last + rng.integers(-2, 3, len(rows))
        f, l_ = np.clip(f, u0, u1 + 1), np.clip(l_, u0 - 1, u1)
        assert _count_runs(f, l_, rows, eq, u0, u1) == want
