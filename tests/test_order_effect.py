"""The order effect of the `realistic-v0` bench (`realistic` before its calibration), pinned on a small seeded protocol.

The bench exists to make random frame order hurt the way it does on real plants. On
`realistic-v0` the paper's tracker loses a few HOTA points in random order (docs/results.md: 2.6-2.8
on the ablation protocol, against 1.7 on the clean bench), and the tentative-object rule of the
authors' public code (minksort.studies.public_code) loses several more. A change that makes the
bench clean again (the sensor model switched off, every tomato visible everywhere, detections
without errors) shrinks both drops; this test fails loudly when either falls below its stated
threshold. The numbers are recorded in tests/regression/order_effect.json (rewrite them with
MINKSORT_UPDATE_REGRESSION=1 after a deliberate change, and say why in the commit).
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from minksort.experiments.config import get_preset  # noqa: E402
from minksort.experiments.context import RunContext  # noqa: E402
from minksort.experiments.runner import Experiment  # noqa: E402
from minksort.studies.public_code import compare_rules  # noqa: E402

RECORD = Path(__file__).parent / "regression" / "order_effect.json"
#: the drops (random minus sequential HOTA, 3D-SORT, mean over subsets) below which the bench
#: counts as clean again. On this protocol `realistic` measured 3.1 (paper) and 7.3 (tentative)
#: when recorded, the clean `default` scene 0.0 and 2.6 (docs/results.md): the thresholds sit
#: between the two benches. One plant is noisy (the mid-range preset gave 7.4 and 9.2 here), so
#: a change that moves the drops by more than a point must re-record them deliberately.
THRESHOLDS = {"paper": 1.5, "tentative": 5.0}


def small_protocol():
    """One `realistic-v0` test plant (the bench as it was when the drops were recorded, before
    the calibration), the `quick` path and resolution, five subsets, 3D-SORT."""
    return get_preset("ablation", sim_preset="realistic-v0", test_plants=1, views=(8, 10), width=320,
                      height=240, min_pixels=30, losses=(), subsets=5)


@pytest.fixture(scope="module")
def drops(tmp_path_factory):
    out = tmp_path_factory.mktemp("order-effect")
    results = Experiment(small_protocol(), out, seed=0, progress=False, log=lambda _: None).run()
    rows = compare_rules(RunContext.open(out), threshold=results["config"]["main_threshold"],
                         rules=("paper", "tentative"))
    hota = {(r["rule"], r["order"]): r["HOTA"] for r in rows}
    # the study's "paper" rule is the experiment's own tracker configuration
    assert np.isclose(hota[("paper", "sequential")], results["summary"]["main"][0]["HOTA"], atol=0.01)
    return {rule: hota[(rule, "sequential")] - hota[(rule, "random")] for rule in THRESHOLDS}, hota


def test_random_order_hurts_on_the_realistic_bench(drops):
    drop, hota = drops
    if os.environ.get("MINKSORT_UPDATE_REGRESSION") == "1":
        RECORD.parent.mkdir(exist_ok=True)
        RECORD.write_text(json.dumps({
            "protocol": "ablation on realistic: 1 test plant, 8x10 views at 320x240, 5 subsets, seed 0",
            "thresholds": THRESHOLDS,
            "drop": {k: round(v, 3) for k, v in drop.items()},
            "hota": {f"{rule}/{order}": round(v, 3) for (rule, order), v in hota.items()}}, indent=1) + "\n")
    record = json.loads(RECORD.read_text())
    for rule, threshold in THRESHOLDS.items():
        assert drop[rule] >= threshold, (
            f"3D-SORT's random-order drop with the {rule} rule is {drop[rule]:.2f} HOTA "
            f"(recorded {record['drop'][rule]:.2f}, threshold {threshold}): the bench got cleaner")
    # the same numbers as recorded: a change that moves them should say so in the record
    for rule in THRESHOLDS:
        assert np.isclose(drop[rule], record["drop"][rule], atol=1.0), (rule, drop[rule], record["drop"][rule])
