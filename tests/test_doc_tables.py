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


def test_results_md_quotes_each_run_as_its_script_prints_it_and_no_run_is_stale():
    import json
    import re

    from minksort.experiments.config import ExperimentConfig, get_preset

    experiment = _load("experiment")
    text = (ROOT / "docs" / "results.md").read_text()
    blocks = re.findall(r"<!-- experiment\.py ([\w-]+) -->\n(.*?)\n<!-- end -->", text, re.S)
    names = [n for n, _ in blocks]
    assert {"paper", "paper-ideal", "quick", "occlusion"} <= set(names), names
    kept = {p.stem for p in experiment.DATA.glob("*.json")}
    assert kept == set(names), f"digests without a block in results.md, or blocks without a digest: {kept ^ set(names)}"
    for name, body in blocks:
        assert body == experiment.render(name), f"docs/results.md's {name} block is not what docs/tables/experiment.py prints"
        # a preset changed since its run was quoted: the quoted numbers are no longer its numbers
        # (an option added since counts as its default, as a resumed run's configuration does)
        defaults = json.loads(json.dumps(ExperimentConfig(name=name).to_json()))
        theirs = {**defaults, **experiment.load(name)["results"]["config"]}
        ours = json.loads(json.dumps(get_preset(name).to_json()))
        assert theirs == ours, f"{name}: the quoted run's configuration is not the preset's today; run it again"


def test_experiment_render_demotes_the_report_under_results_md(tmp_path, monkeypatch):
    import json

    experiment = _load("experiment")
    monkeypatch.setattr(experiment, "DATA", tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    results = {"config": {"name": "x", "train_plants": 1, "test_plants": 1, "views": [2, 2], "width": 8, "height": 6,
                          "subsets": 1, "subset_fraction": 0.8, "thresholds": [0.5], "main_threshold": 0.5,
                          "orders": ["sequential"], "losses": []},
               "seed": 0, "seconds": 1.0, "chosen_lambda": {}, "feature_gates": {}, "runs": [1, 2, 3],
               "summary": {"main": [{"model": "3D-SORT", "order": "sequential", "threshold": 0.5,
                                     **{m: 1.0 for m in ("HOTA", "DetRe", "DetPr", "AssA", "MOTA", "IDSW")},
                                     "HOTA_subsets": [1.0]}]}}
    (run / "results.json").write_text(json.dumps(results))
    experiment.write_digest(run, "x", command="minksort experiment --preset x", commit="abc")
    kept = json.loads((tmp_path / "x.json").read_text())
    assert "runs" not in kept["results"] and "HOTA_subsets" not in kept["results"]["summary"]["main"][0]
    out = experiment.render("x")
    assert out.startswith("Run: `minksort experiment --preset x` (commit abc).\n\n#### MinkSORT on synthetic plants")
    assert "\n##### Main table\n" in out and "\n###### sequential order" in out and "| 3D-SORT | 1.00 |" in out


def test_the_cards_table_has_a_row_per_card_and_refuses_cards_of_another_suite():
    import pytest

    table = _load("cards").table

    def card(name, hota, fingerprint="f"):
        return {"suite": {"name": "s", "version": 1, "fingerprint": fingerprint}, "protocol": "p",
                "tracker": {"spec": name, "name": name}, "orders": ["sequential", "random"], "ms_per_frame": 0.5,
                "conditions": {"c": {o: {"HOTA": {"mean": hota + k}} for k, o in enumerate(["sequential", "random"])}}}

    out = table([card("a", 40.0), card("b", 41.5)], labels=["A", "B"])
    assert out.splitlines() == ["| tracker | c seq | c random | ms per frame |", "|---|---|---|---|",
                                "| A | 40.00 | 41.00 | 0.50 |", "| B | 41.50 | 42.50 | 0.50 |"]
    with pytest.raises(ValueError, match="not comparable"):
        table([card("a", 40.0), card("b", 41.0, fingerprint="g")])
