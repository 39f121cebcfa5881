"""Procedural plants and their meshes: determinism, variety, nesting, closed meshes; the
crop-like compound leaves (sizes, shape, nesting up to the occlusion knob's top level, the twin
row, the top level's rendered visible fraction)."""

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from minksort.sim import plants as P
from minksort.sim.generate import generate_dataset
from minksort.sim.meshes import (
    LEAFLET_STATIONS,
    Mesh,
    _leaflet,
    blade_mesh,
    fruit_mesh,
    fruit_texture,
    leaf_mesh,
    tube_mesh,
)
from minksort.sim.plants import PLANT_DEFAULTS, generate_plant, leaflet_frame, plant_extent, ripeness_colour


def test_same_seed_same_plant_and_json_able():
    a = generate_plant(PLANT_DEFAULTS, seed=7)
    b = generate_plant(PLANT_DEFAULTS, seed=7)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    c = generate_plant(PLANT_DEFAULTS, seed=8)
    assert json.dumps(a, sort_keys=True) != json.dumps(c, sort_keys=True)


def test_fruits_are_individually_different():
    p = generate_plant(PLANT_DEFAULTS, seed=1)
    fr = p["fruits"]
    assert len(fr) >= 12
    assert [f["id"] for f in fr] == list(range(1, len(fr) + 1))
    radii = np.array([f["radius"] for f in fr])
    assert radii.min() >= PLANT_DEFAULTS["radius_min"] and radii.max() <= PLANT_DEFAULTS["radius_max"] * 1.081 and radii.std() > 0.002
    assert np.std([f["ripeness"] for f in fr]) > 0.1
    assert np.std([f["oblateness"] for f in fr]) > 0.02
    assert any(f["lobes"] for f in fr) and not all(f["lobes"] for f in fr)
    # every truss has 4-10 fruits at most, fruits do not interpenetrate
    for t in p["trusses"]:
        assert 1 <= len(t["fruits"]) <= 10
    c = np.array([f["centre"] for f in fr])
    d = np.linalg.norm(c[:, None] - c[None], axis=-1) + np.eye(len(fr))
    assert np.all(d >= (radii[:, None] + radii[None]) * 1.0)
    # textures differ fruit to fruit, and ripe fruits are redder than green ones
    tex = [fruit_texture(f, 0) for f in fr]
    for i in range(len(tex) - 1):
        assert not np.array_equal(tex[i], tex[i + 1])
    ripest = max(fr, key=lambda f: f["ripeness"])
    greenest = min(fr, key=lambda f: f["ripeness"])
    rt, gt = fruit_texture(ripest, 0).mean((0, 1)), fruit_texture(greenest, 0).mean((0, 1))
    assert rt[0] - rt[1] > gt[0] - gt[1] + 40


def test_ripeness_colour_endpoints():
    g, r = ripeness_colour(0.0), ripeness_colour(1.0)
    assert g[1] > g[0] and r[0] > 3 * r[1]


def test_leaves_nested_in_density_and_fruits_unchanged():
    lo = generate_plant(dict(PLANT_DEFAULTS, leaf_density=0.5), seed=3)
    hi = generate_plant(dict(PLANT_DEFAULTS, leaf_density=2.0), seed=3)
    none = generate_plant(dict(PLANT_DEFAULTS, leaf_density=0.0), seed=3)
    assert lo["fruits"] == hi["fruits"] == none["fruits"]
    key = lambda leaf: (leaf["node"], leaf["candidate"])  # noqa: E731
    lo_leaves = {key(leaf): leaf for leaf in lo["leaves"]}
    hi_leaves = {key(leaf): leaf for leaf in hi["leaves"]}
    assert len(none["leaves"]) == 0
    assert set(lo_leaves) < set(hi_leaves)
    for k, leaf in lo_leaves.items():
        assert hi_leaves[k] == leaf  # the same leaf, not just the same slot
    assert len(hi["leaves"]) > 2.5 * len(lo["leaves"])


def test_meshes_are_closed():
    p = generate_plant(PLANT_DEFAULTS, seed=2)
    f = p["fruits"][0]
    fm = fruit_mesh(f)
    assert fm.texcoords.shape == (len(fm.vertices), 2)
    parts = [fm, leaf_mesh(p["leaves"][0]), tube_mesh(p["stem"]["points"], 0.01),
             _leaflet(p["leaves"][0]["leaflets"][0], np.zeros(3))]
    for m in parts:
        tm = trimesh.Trimesh(m.vertices, m.faces, process=True)
        tm.merge_vertices()
        assert tm.is_watertight
    # outward-facing fruit surface: positive volume, close to the sphere's for a round fruit
    round_fruit = dict(f, oblateness=0.0, lobes=0, lobe_depth=0.0)
    tm = trimesh.Trimesh(fruit_mesh(round_fruit).vertices, fruit_mesh(round_fruit).faces)
    tm.merge_vertices()
    assert tm.volume == pytest.approx(4 / 3 * np.pi * f["radius"] ** 3, rel=0.08)


def test_extent():
    p = generate_plant(PLANT_DEFAULTS, seed=2)
    e = plant_extent(p)
    z = [f["centre"][2] for f in p["fruits"]]
    assert e["z_min"] < min(z) < max(z) < e["z_max"]
    assert 0 < e["horizontal"] < 0.5


# --- crop-like leaves (docs/occlusion.md) -------------------------------------------------------

def _top_level():
    """The occlusion knob's top level as the occlusion experiment runs it."""
    from minksort.experiments.config import get_preset

    cfg = get_preset("occlusion")
    return cfg.leaf_density_key, cfg.leaf_densities[-1], dict(cfg.sim_overrides)


def _leaves(density, seeds=range(4), **params):
    return [leaf for s in seeds for leaf in generate_plant(dict(PLANT_DEFAULTS, leaf_density=density, **params), s)["leaves"]]


def test_the_stated_ranges_are_a_high_wire_crops():
    # the numbers the docs state (docs/occlusion.md); the generator draws from these constants
    assert P.LEAF_LENGTH == (0.30, 0.50)
    assert P.PRIMARY_LEAFLET_LENGTH == (0.05, 0.10)
    assert P.PRIMARY_LEAFLET_LENGTH[0] <= P.PROXIMAL_LEAFLET_LENGTH[0] < P.PROXIMAL_LEAFLET_LENGTH[1] <= 0.10
    assert P.PRIMARY_LEAFLET_LENGTH[0] <= P.TERMINAL_LEAFLET_LENGTH[0] < P.TERMINAL_LEAFLET_LENGTH[1] <= 0.10
    assert P.SMALL_LEAFLET_LENGTH == (0.015, 0.035)
    assert P.LEAFLET_WIDTH_RATIO == (0.4, 0.6)
    key, top, _ = _top_level()
    assert key == "plant.leaf_density" and 0.6 * top <= P.LEAF_CANDIDATES


@pytest.mark.parametrize("density,size", [(1.0, 1.0), ("top", 1.0), (1.0, 1.2)])
def test_leaf_and_leaflet_sizes_within_the_stated_ranges(density, size):
    if density == "top":
        density = _top_level()[1]
    leaves = _leaves(density, leaf_size=size)
    assert len(leaves) > 20
    lo, hi = P.LEAF_LENGTH
    npairs = PLANT_DEFAULTS["leaflet_pairs"]
    for leaf in leaves:
        # leaf length = petiole base to the terminal leaflet's tip: the rachis polyline plus the
        # terminal leaflet (which continues the rachis)
        rach = np.asarray(leaf["rachis"])
        lfs = leaf["leaflets"]
        term = [lf for lf in lfs if lf["kind"] == "terminal"]
        assert len(term) == 1
        along = np.linalg.norm(np.diff(rach, axis=0), axis=1).sum() + term[0]["length"]
        assert along == pytest.approx(leaf["length"], abs=1e-5)
        assert size * lo - 1e-9 <= leaf["length"] <= size * hi + 1e-9
        kinds = [lf["kind"] for lf in lfs]
        assert kinds.count("primary") == 2 * npairs and kinds.count("intercalary") == 2 * npairs
        assert kinds.count("secondary") == 4 * npairs
        ranges = {"primary": P.PRIMARY_LEAFLET_LENGTH, "terminal": P.TERMINAL_LEAFLET_LENGTH,
                  "intercalary": P.SMALL_LEAFLET_LENGTH, "secondary": P.SMALL_LEAFLET_LENGTH}
        for lf in lfs:
            a, b = ranges[lf["kind"]]
            assert size * a - 1e-9 <= lf["length"] <= size * b + 1e-9, lf
            ratio = P.SMALL_LEAFLET_WIDTH_RATIO if lf["kind"] in ("intercalary", "secondary") else P.LEAFLET_WIDTH_RATIO
            assert ratio[0] - 1e-9 <= lf["width"] / lf["length"] <= ratio[1] + 1e-9
    # the meshes have the stated sizes: a blade spans its length along the midrib, its width across
    lf = leaves[0]["leaflets"][0]
    v = blade_mesh(lf["length"], lf["width"], 0.0, LEAFLET_STATIONS["primary"]).vertices
    assert np.ptp(v[:, 0]) == pytest.approx(lf["length"])
    assert 0.9 * lf["width"] <= np.ptp(v[:, 1]) <= lf["width"] + 1e-12
    m = _leaflet(lf, np.zeros(3))
    F = leaflet_frame(lf)
    assert np.ptp((m.vertices - lf["base"]) @ F[:, 0]) == pytest.approx(lf["length"])
    # primary leaflets 5-10 cm: their spread actually covers most of the range
    prim = np.array([x["length"] for leaf in leaves for x in leaf["leaflets"] if x["kind"] == "primary"]) / size
    assert prim.min() < 0.058 and prim.max() > 0.092


def test_leaves_hang_between_and_in_front_of_the_trusses():
    p = generate_plant(dict(PLANT_DEFAULTS, leaf_density=4.0), seed=1)
    ox, oy = p["origin"]
    fz = np.array([f["centre"][2] for f in p["fruits"]])
    drop, tip, reach, in_zone, area = [], [], [], 0.0, 0.0
    for leaf in p["leaves"]:
        rach = np.asarray(leaf["rachis"])
        drop.append(rach[0, 2] - rach[-1, 2])
        v = rach[-1] - rach[-2]
        tip.append(np.degrees(np.arctan2(v[2], np.hypot(v[0], v[1]))))
        reach.append(np.hypot(rach[:, 0] - ox, rach[:, 1] - oy).max())
        for lf in leaf["leaflets"]:
            b = np.asarray(lf["base"])
            a = lf["length"] * lf["width"]
            area += a
            r = np.hypot(b[0] - ox, b[1] - oy)
            if fz.min() - 0.1 <= b[2] <= fz.max() + 0.1 and 0.05 <= r <= 0.32:
                in_zone += a  # between the stem and the camera path (0.32 m), at fruit heights
    drop, tip, reach = np.array(drop), np.array(tip), np.array(reach)
    # the petiole rises, the rachis arches over and its distal part hangs nearly vertically
    assert np.median(tip) < -60 and (tip < -30).mean() > 0.9
    assert (drop > 0).mean() > 0.6
    # horizontal reach 15-45 cm: the leaves fill the space in front of the trusses (which hang
    # 5-20 cm from the stem) up to the camera path
    assert 0.15 < np.median(reach) < 0.4 and reach.max() < 0.5
    # leaflets in the fruit zone, not only above or beside it
    assert in_zone / area > 0.35
    # blades: inclinations spread over 0-90 deg, mean near the spherical distribution's 57 deg
    inc = np.degrees(np.arccos(np.abs([leaflet_frame(lf)[2, 2] for leaf in p["leaves"] for lf in leaf["leaflets"]])))
    assert 45 < inc.mean() < 70 and np.percentile(inc, 10) < 40 and np.percentile(inc, 90) > 75


def test_crop_leaves_nested_up_to_the_top_level_fruits_unchanged():
    top = _top_level()[1]
    levels = [0.0, 1.0, 4.0, top]
    ps = [generate_plant(dict(PLANT_DEFAULTS, leaf_density=d), seed=4) for d in levels]
    key = lambda leaf: (leaf["node"], leaf["candidate"])  # noqa: E731
    for a, b in zip(ps[:-1], ps[1:]):
        assert a["fruits"] == b["fruits"] and a["trusses"] == b["trusses"] and a["stem"] == b["stem"]
        la, lb = {key(x): x for x in a["leaves"]}, {key(x): x for x in b["leaves"]}
        assert set(la) < set(lb)
        assert all(lb[k] == v for k, v in la.items())
    # the top level: 0.6 x density leaves per node on average, more than 6 at some nodes
    nodes = len({leaf["node"] for leaf in ps[-1]["leaves"]})
    assert len(ps[-1]["leaves"]) / nodes == pytest.approx(0.6 * top, rel=0.08)
    assert max(leaf["candidate"] for leaf in ps[-1]["leaves"]) >= 6


def _assert_same_tree(got, want, where="plant"):
    """Equal structure, equal strings and integers, floats within 1e-9 (libm's last bits differ
    between CPUs: an exact-bits hash recorded on one machine failed on another with the same
    code and the same numpy)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(want), where
        for k in want:
            _assert_same_tree(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, (list, tuple)) and len(got) == len(want), where
        for i, (g, w) in enumerate(zip(got, want)):
            _assert_same_tree(g, w, f"{where}[{i}]")
    elif isinstance(want, float):
        assert got == pytest.approx(want, rel=0, abs=1e-9), where
    else:
        assert got == want, where


def test_fruits_trusses_and_stem_did_not_move():
    # the default plant's stem, trusses and fruits must not move (the leaf model has its own
    # random streams). Values re-recorded 2026-12-17 in tests/fixtures/plant_geometry.json: the
    # exact-bits sha256 recorded at 12d39ae failed on a new machine with the code unchanged
    # (d3b22bf, which had passed CI), so it checked the CPU's libm, not the geometry
    want = json.loads((Path(__file__).parent / "fixtures" / "plant_geometry.json").read_text())
    for seed, w in want.items():
        p = generate_plant(PLANT_DEFAULTS, int(seed))
        got = json.loads(json.dumps({"stem": p["stem"], "trusses": p["trusses"], "fruits": p["fruits"]}))
        _assert_same_tree(got, w, f"seed {seed}")


def test_crop_leaves_deterministic_closed_and_cheap():
    a = generate_plant(dict(PLANT_DEFAULTS, leaf_density=4.0), seed=9)
    b = generate_plant(dict(PLANT_DEFAULTS, leaf_density=4.0), seed=9)
    assert json.dumps(a["leaves"]) == json.dumps(b["leaves"])
    ma, mb = leaf_mesh(a["leaves"][3]), leaf_mesh(b["leaves"][3])
    assert ma.vertices.tobytes() == mb.vertices.tobytes() and ma.faces.tobytes() == mb.faces.tobytes()
    # the batched leaf mesh is the leaflets' meshes in order
    leaf = a["leaves"][3]
    origin = np.asarray(leaf["rachis"][0])
    ref = Mesh.concat([tube_mesh(np.asarray(leaf["rachis"]) - origin, 0.0025, sides=5)]
                      + [_leaflet(lf, origin) for lf in leaf["leaflets"]])
    np.testing.assert_allclose(ma.vertices, ref.vertices, atol=1e-12)
    np.testing.assert_array_equal(ma.faces, ref.faces)
    tm = trimesh.Trimesh(ma.vertices, ma.faces, process=True)
    tm.merge_vertices()
    assert tm.is_watertight and tm.is_winding_consistent
    for st in (1, 3):
        blade = blade_mesh(0.08, 0.04, 0.3, st)
        tb = trimesh.Trimesh(blade.vertices, blade.faces, process=False)
        assert tb.is_watertight and tb.volume > 0 and len(blade.faces) == 8 * st
    # a few hundred triangles per compound leaf (the default plant stays near 30k in all)
    assert len(ma.faces) < 600


def test_the_twin_row_places_neighbours_beside_and_behind():
    from minksort.sim.config import resolve_config
    from minksort.sim.generate import PlantRun

    cfg = resolve_config("row", {"views.heights": 1, "views.angles": 1, "plant.leaf_density": 0.0})
    run = PlantRun(cfg, 0, 0, 64, 48)
    r = cfg["row"]
    assert r["neighbours"] == 2 and r["behind"] == 2
    x0, y0, s, d = r["plant_x"], r["plant_y"], r["spacing"], r["behind_distance"]
    want = [(x0, y0), (x0, y0 + s), (x0, y0 - s), (x0 + d, y0 + s / 2), (x0 + d, y0 - s / 2)]
    np.testing.assert_allclose([p["origin"] for p in run.plants], want)
    assert [p["plant"] for p in run.plants] == [0, 1, 2, 3, 4]
    ids = [f["id"] for p in run.plants for f in p["fruits"]]
    assert ids == list(range(1, len(ids) + 1))
    # the scanned plant is the same plant with or without its row
    alone = PlantRun(resolve_config("default", {"views.heights": 1, "views.angles": 1, "plant.leaf_density": 0.0}),
                     0, 0, 64, 48)
    assert alone.plants[0] == run.plants[0]


def test_top_level_mean_visible_fraction_is_heavy_occlusion(tmp_path):
    # the occlusion experiment's top level (twin row, top leaf density) rendered small: 3 seeds x
    # 3x4 views at 160x120, min_pixels scaled with the image area (50 px at 640x480 -> 3).
    # Larger sets (docs/occlusion.md): 0.340 over 6 plants x 6x6 views at 320x240, 0.328 over 2
    # plants at 640x480, 0.352 at the experiment's 480x360 8x8; this set reads 0.333 (0.310, 0.382,
    # 0.308). Tolerance: the goal range itself, 0.30-0.40.
    key, top, overrides = _top_level()
    fr = [generate_dataset(tmp_path / f"s{seed}", preset="default", plants=1, seed=seed, views=(3, 4), width=160,
                           height=120, min_pixels=3, progress=False,
                           overrides={**overrides, key: top})[0]["mean_visible_fraction"] for seed in range(3)]
    assert 0.30 <= float(np.mean(fr)) <= 0.40, fr
