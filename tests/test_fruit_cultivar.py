"""The fruit's appearance and size (the ``[fruit]`` table, sim/plants.py FRUIT_DEFAULTS): the
defaults are the bench's first fruit draw for draw, each knob changes what it names and leaves
the rest where it was, the commercial cultivar is uniform where the default is varied, and bad
or moved keys are errors naming them."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from minksort.sim.config import resolve_config
from minksort.sim.plants import FRUIT_DEFAULTS, PLANT_DEFAULTS, generate_plant

#: sha256 of the fruit list of seeds 3 and 11 at the defaults (floats to 12 digits, _rounded),
#: the same as the generator of before the [fruit] table existed: the defaults must keep every
#: draw. (Recomputed rounded where the unrounded digests of that generator still matched, on
#: numpy's AVX2 path; the AVX-512 path gives the same rounded digests.)
FIRST_FRUIT = {3: "cd293a9ef2d693bf3b7f5998b2cd8928a61c8f3e123ee86fb97772b752076a37",
               11: "404af1eba5a0e407c90c7e04c0931d135a81bb51636c7030c6d5442a5aaf2f9f"}


#: ... and of the whole plant of those seeds (stem, leaves, trusses, fruits; not the params):
#: the canopy knobs at their defaults keep every leaf
FIRST_PLANT = {3: "29c77697ac3cd57e82931589206a9307381025c46b1ef23b9a239f2a9f69c68f",
               11: "e67844233d91681722793e5ef1d5eb7783992a1c7f7a0ad6562d5e263c8730f7"}


def _rounded(v):
    """Floats to 12 significant digits: numpy's transcendental functions differ in the last bits
    between its AVX-512 and AVX2 paths (the leaves' angles; seen on machines of both kinds), and
    a digest of the draws must not depend on the machine."""
    if isinstance(v, float):
        return float(f"{v:.12g}")
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_rounded(x) for x in v]
    return v


def _digest(p: dict) -> str:
    return hashlib.sha256(json.dumps(_rounded(p["fruits"]), sort_keys=True).encode()).hexdigest()


def _plant_digest(p: dict) -> str:
    body = {k: v for k, v in p.items() if k not in ("params", "fruit_params")}
    return hashlib.sha256(json.dumps(_rounded(body), sort_keys=True).encode()).hexdigest()


@pytest.mark.parametrize("seed", sorted(FIRST_FRUIT))
def test_the_defaults_are_the_first_fruit(seed):
    assert _digest(generate_plant(PLANT_DEFAULTS, seed=seed)) == FIRST_FRUIT[seed]
    cfg = resolve_config("default")
    assert _digest(generate_plant(cfg["plant"], seed=seed, fruit=cfg["fruit"])) == FIRST_FRUIT[seed]
    assert _plant_digest(generate_plant(cfg["plant"], seed=seed, fruit=cfg["fruit"])) == FIRST_PLANT[seed]


def test_the_canopy_profile_strips_the_bottom_and_thickens_the_head():
    base = generate_plant(dict(PLANT_DEFAULTS, leaf_density=2.0), seed=9)
    strip = generate_plant(dict(PLANT_DEFAULTS, leaf_density=2.0, leaf_strip=True, leaf_strip_height=0.3), seed=9)
    grad = generate_plant(dict(PLANT_DEFAULTS, leaf_density=2.0, leaf_gradient=1.5), seed=9)
    nodes = lambda p, lo, hi: sum(lo <= lf_z < hi for lf_z in _node_z(p))  # noqa: E731
    # stripped: no leaf of a node below the height, every other leaf as it was (same draws)
    assert nodes(strip, -10, 0.3) == 0 and nodes(base, -10, 0.3) > 5
    keep = [lf for lf in base["leaves"] if _z_of_node(base, lf["node"]) >= 0.3]
    assert strip["leaves"] == keep
    # the gradient moves leaves from the bottom half to the top half
    assert nodes(grad, 0.45, 10) > nodes(base, 0.45, 10) and nodes(grad, -10, 0.45) < nodes(base, -10, 0.45)
    # still nested in density at every node
    denser = generate_plant(dict(PLANT_DEFAULTS, leaf_density=3.0, leaf_gradient=1.5), seed=9)
    ident = lambda p: {(lf["node"], lf["candidate"]) for lf in p["leaves"]}  # noqa: E731
    assert ident(grad) <= ident(denser)


def _node_z(p: dict) -> list:
    return [_z_of_node(p, lf["node"]) for lf in p["leaves"]]


def _z_of_node(p: dict, k: int) -> float:
    prm = p["params"]
    return prm["stem_bottom"] + 0.6 * prm["internode"] + k * prm["internode"]


def test_an_appearance_knob_moves_no_fruit():
    a = generate_plant(PLANT_DEFAULTS, seed=5)
    b = generate_plant(PLANT_DEFAULTS, seed=5, fruit={"gloss_min": 0.45, "gloss_max": 0.5, "blotch_max": 4,
                                                      "shoulder_green_max": 0.1})
    assert [f["centre"] for f in a["fruits"]] == [f["centre"] for f in b["fruits"]]
    assert all(0.45 <= f["gloss"] <= 0.5 and f["shoulder_green"] <= 0.1 for f in b["fruits"])
    assert np.ptp([f["gloss"] for f in a["fruits"]]) > 0.2


def _per_truss(p: dict, key: str) -> list[np.ndarray]:
    by = {}
    for f in p["fruits"]:
        by.setdefault(f["truss"], []).append(f[key])
    return [np.array(v) for v in by.values() if len(v) > 1]


def test_the_commercial_cultivar_is_uniform_where_the_default_is_varied():
    stats = {}
    for preset in ("default", "commercial"):
        cfg = resolve_config(preset)
        cv, ripe, blotches, lobed, n = [], [], 0, 0, 0
        for seed in range(6):
            p = generate_plant(cfg["plant"], seed, fruit=cfg["fruit"])
            cv += [r.std() / r.mean() for r in _per_truss(p, "radius")]
            ripe += [np.ptp(r) for r in _per_truss(p, "ripeness")]
            blotches += sum(len(f["blotches"]) for f in p["fruits"])
            lobed += sum(f["lobes"] > 0 for f in p["fruits"])
            n += len(p["fruits"])
            if preset == "commercial":
                # graded: 47-57 mm diameter, no gradient along the truss
                assert all(0.0235 - 1e-12 <= f["radius"] <= 0.0285 + 1e-12 for f in p["fruits"])
        stats[preset] = (float(np.mean(cv)), float(np.mean(ripe)), blotches / n, lobed / n)
    d, c = stats["default"], stats["commercial"]
    assert d[0] > 0.1 and c[0] < 0.06, stats        # within-truss size spread
    assert d[1] > 0.35 and c[1] < 0.2, stats        # within-truss ripeness range
    assert d[2] > 1 and c[2] == 0 and d[3] > 0.2 and c[3] == 0, stats


def test_a_truss_ripens_from_the_stem_outward_without_noise():
    p = generate_plant(PLANT_DEFAULTS, seed=2, fruit={"ripeness_spread": 0.0, "ripeness_step": 0.04})
    for r in _per_truss(p, "ripeness"):
        assert np.all(np.diff(r) <= 1e-12)  # fruit j (0 at the stem) is at least as ripe as j + 1


def test_truss_size_model_draws_around_the_trusss_own_size():
    from minksort.seeds import stream

    hits = total = 0
    for seed in range(4):
        p = generate_plant(PLANT_DEFAULTS, seed=seed, fruit={"size_model": "truss", "size_spread": 0.0,
                                                             "size_gradient": 0.0})
        by: dict = {}
        for f in p["fruits"]:
            by.setdefault(f["truss"], []).append(f["radius"])
        for t, r in by.items():
            own = stream(seed, "truss-size", t).uniform(PLANT_DEFAULTS["radius_min"], PLANT_DEFAULTS["radius_max"])
            # no spread, no gradient: the truss's own radius, or smaller where the truss is
            # crowded (placement shrinks a fruit that does not fit)
            assert max(r) <= own + 1e-12
            hits += np.isclose(max(r), own)
            total += 1
    assert hits >= 0.75 * total, (hits, total)


@pytest.mark.parametrize("overrides, match", [
    ({"plant.blotch_max": 0}, "it is now 'fruit.blotch_max'"),
    ({"fruit.size_model": "beefsteak"}, "fruit.size_model"),
    ({"fruit.gloss_min": 0.8}, "fruit.gloss_min: must not exceed fruit.gloss_max"),
    ({"fruit.lobe_probability": 1.5}, "probability"),
    ({"fruit.ripeness_spread": -0.1}, ">= 0"),
])
def test_bad_or_moved_keys_are_named(overrides, match):
    with pytest.raises(ValueError, match=match):
        resolve_config("default", overrides)
    assert set(FRUIT_DEFAULTS) == set(resolve_config("default")["fruit"])
