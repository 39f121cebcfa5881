"""The scripts behind docs/results.md's tables (docs/tables/): the results comparison finds
every kind of difference and leaves out only what it is told to."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / "tables" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_compare_results_counts_values_and_finds_each_kind_of_difference():
    compare = _load("compare_results").compare
    a = {"seconds": 1.0, "runs": [{"m": {"HOTA": 40.0, "IDSW": 3}, "tracker": "x"}], "config": {"trackers": None, "k": 1}}
    assert compare(a, a, set()) == (6, [])
    b = {"seconds": 2.0, "runs": [{"m": {"HOTA": 40.5, "IDSW": 3}, "tracker": "y"}], "config": {"k": 1}, "new": 0}
    n, diffs = compare(a, b, {"seconds", "tracker", "config.trackers"})
    assert n == 3 and diffs == ["new: only in the second", "runs[0].m.HOTA: 40.0 vs 40.5"]
    assert compare({"l": [1, 2]}, {"l": [1]}, set())[1] == ["l: 2 vs 1 items"]


def test_calibration_md_holds_what_its_script_prints_from_the_checked_in_records():
    import re

    render = _load("calibration").render
    text = (ROOT / "docs" / "calibration.md").read_text()
    blocks = re.findall(r"<!-- calibration\.py (\w+) -->\n(.*?)\n<!-- end -->", text, re.S)
    assert {w for w, _ in blocks} >= {"search", "fit"}
    for which, body in blocks:
        assert body == render(which), f"docs/calibration.md's {which} table is not what docs/tables/calibration.py prints"
