"""`minksort sweep`: cells of a sweep file as experiments, the order-effect table, validation."""

import csv
import json
import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from minksort.experiments.sweep import cell_configs, load_sweep, run_sweep, sweep_cells  # noqa: E402

SPEC = """
base = "tiny"
seed = 0
[base_overrides]
losses = []
[[cell]]
name = "ideal"
source = "none"
[[cell]]
name = "l515"
source = "sensor"
level = "mid"
sim_overrides = { "sensor.model" = "l515" }
tracker_options = { "position_gate" = 9.0 }
"""


def test_cells_merge_into_the_base(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SPEC)
    cells = cell_configs(load_sweep(path))
    assert [c[0]["name"] for c in cells] == ["ideal", "l515"]
    ideal, l515 = cells[0][1], cells[1][1]
    assert ideal.losses == () and l515.losses == ()
    assert l515.sim_overrides == {"sensor.model": "l515"} and ideal.sim_overrides == {}
    assert l515.tracker_options == {"position_gate": 9.0}


@pytest.mark.parametrize("text, msg", [
    ('seed = 0\n[[cell]]\nname = "a"\n', "base"),
    ('base = "tiny"\n', "no \\[\\[cell\\]\\]"),
    ('base = "tiny"\n[[cell]]\nname = "a/b"\n', "folder name"),
    ('base = "tiny"\n[[cell]]\nname = "a"\n[[cell]]\nname = "a"\n', "twice"),
    ('base = "tiny"\n[[cell]]\nname = "a"\nleaves = 3\n', "unknown experiment option 'leaves'"),
    ('base = "nope"\n[[cell]]\nname = "a"\n', "unknown experiment preset"),
    ('base = "tiny"\ncells = 1\n[[cell]]\nname = "a"\n', "unknown key"),
    # the knobs' own checks, before anything runs: unknown scene key, a value out of its range
    ('base = "tiny"\n[[cell]]\nname = "a"\nsim_overrides = { "sensor.bias_fruitt" = 0.01 }\n',
     "cell a: sim_overrides: .*sensor.bias_fruitt"),
    ('base = "tiny"\n[[cell]]\nname = "a"\nsim_overrides = { "sensor.noise_sd_1m" = -0.01 }\n',
     "cell a: sim_overrides: .*noise_sd_1m.*negative"),
    ('base = "tiny"\n[[cell]]\nname = "a"\ndetector_overrides = { "roi_sise" = 0 }\n', "roi_sise"),
    ('base = "tiny"\n[[cell]]\nname = "a"\ntracker_options = { "position_gate" = -1.0 }\n',
     "tracker_options: position_gate"),
    ('base = "tiny"\n[[cell]]\nname = "a"\ndetect_options = { "covarianse" = "view" }\n', "covarianse"),
    ('base = "tiny"\n[[cell]]\nname = "a"\nseed = -1\n', "cell a: seed"),
    # grids: empty, an empty list, an unknown knob, a value out of range, both forms at once
    ('base = "tiny"\n[grid]\n', "grid\\] is empty"),
    ('base = "tiny"\n[grid]\n"sim.sensor.bias_fruit" = []\n', "'sim.sensor.bias_fruit' has no values"),
    ('base = "tiny"\n[grid]\n"sim.sensor.bias_fruit" = 0.01\n', "must be a list"),
    ('base = "tiny"\n[grid]\n"scene.bias" = [1]\n', "unknown knob 'scene.bias'"),
    ('base = "tiny"\n[grid]\n"sim.sensor.mixed_pixels_px" = [1.0, -2.0]\n', "grid knob 'sim.sensor.mixed_pixels_px' = -2.0: .*negative"),
    ('base = "tiny"\n[grid]\n"detector.roi_size" = [-1]\n', "grid knob 'detector.roi_size' = -1: .*roi_size must be >= 0"),
    ('base = "tiny"\n[grid]\nseed = [0, -3]\n', "grid knob 'seed' = -3: seed must be a non-negative integer"),
    ('base = "tiny"\n[grid]\nseed = [0]\n[[cell]]\nname = "a"\n', "not both"),
])
def test_bad_sweep_files_name_the_problem(tmp_path, text, msg):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=msg):
        load_sweep(path)


def test_sweep_runs_every_cell_and_tabulates_the_order_effect(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SPEC)
    out = tmp_path / "out"
    rows = run_sweep(path, out, workers=1, progress=False, log=lambda _: None)
    assert [(r["name"], r["model"]) for r in rows] == [("ideal", "3D-SORT"), ("l515", "3D-SORT")]
    for r in rows:
        assert r["drop"] == pytest.approx(r["sequential_HOTA"] - r["random_HOTA"])
        assert 0 < r["sequential_HOTA"] <= 100 and 0 <= r["mean_visible_fraction"] <= 1
    saved = json.loads((out / "sweep.json").read_text())
    assert [r["name"] for r in saved["rows"]] == ["ideal", "l515"]
    assert "| l515 | sensor | mid | 3D-SORT |" in (out / "sweep.md").read_text()
    assert (out / "sweep-drop.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the sensor changed the data: the l515 cell's depth differs from the ideal cell's
    a = (out / "cells" / "ideal" / "data" / "test" / "plant-0000" / "frames" / "000001" / "depth.png").read_bytes()
    b = (out / "cells" / "l515" / "data" / "test" / "plant-0000" / "frames" / "000001" / "depth.png").read_bytes()
    assert a != b
    # sweep.csv: a row per cell x model x order, the swept knobs' values (the base's where a
    # cell leaves a knob alone), the metrics, the drop
    with open(out / "sweep.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert [(t["cell"], t["model"], t["order"]) for t in table] == [
        ("ideal", "3D-SORT", "sequential"), ("ideal", "3D-SORT", "random"),
        ("l515", "3D-SORT", "sequential"), ("l515", "3D-SORT", "random")]
    assert [t["sim.sensor.model"] for t in table] == ["ideal", "ideal", "l515", "l515"]
    assert float(table[0]["tracker.position_gate"]) == pytest.approx(7.8147)  # the tracker's default
    assert float(table[2]["tracker.position_gate"]) == 9.0
    for t, r in zip(table[::2], rows):
        assert float(t["HOTA"]) == pytest.approx(r["sequential_HOTA"], abs=1e-4)
        assert float(t["drop"]) == pytest.approx(r["drop"], abs=1e-4)
        assert float(t["IDSW"]) == pytest.approx(r["sequential_IDSW"], abs=1e-4)
    # one figure per swept knob, shown in sweep.md
    md = (out / "sweep.md").read_text()
    for knob in ("sim.sensor.model", "tracker.position_gate"):
        assert (out / "figures" / f"knob-{knob}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"figures/knob-{knob}.png" in md
    # resumed: the same rows from the saved stages, and a progress bar over the cells
    capsys.readouterr()
    again = run_sweep(path, out, workers=1, progress=True, log=lambda _: None)
    assert [r["sequential_HOTA"] for r in again] == [r["sequential_HOTA"] for r in rows]
    err = capsys.readouterr().err
    assert "sweep: 100%" in err and "2/2 [" in err


def test_a_grid_makes_one_cell_per_combination(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text('base = "tiny"\nseed = 4\n[base_overrides]\nlosses = []\n[grid]\n'
                    '"sim.sensor.bias_fruit" = [0.0, 0.017]\n"tracker.position_gate" = [7.8147, 11.34]\n'
                    'seed = [0, 1]\n"detect.covariance" = ["view"]\n')
    cells = sweep_cells(load_sweep(path))
    assert len(cells) == 8
    c = cells[-1]
    assert c.name == "bias_fruit-0.017_position_gate-11.34_seed-1_covariance-view"
    assert c.seed == 1 and c.cfg.sim_overrides == {"sensor.bias_fruit": 0.017}
    assert c.cfg.tracker_options == {"position_gate": 11.34} and c.cfg.detect_options == {"covariance": "view"}
    assert c.cfg.losses == ()
    assert c.values == {"sim.sensor.bias_fruit": 0.017, "tracker.position_gate": 11.34, "seed": 1,
                        "detect.covariance": "view"}
    assert [x.seed for x in cells] == [0, 1] * 4


def test_the_checked_in_sweep_files_are_valid():
    from pathlib import Path

    import minksort.experiments as pkg

    files = sorted((Path(pkg.__file__).parent / "sweeps").glob("*.toml"))
    assert files
    for f in files:
        assert sweep_cells(load_sweep(f), values=False)


def test_cells_live_in_cells_and_an_older_sweeps_folder_is_resumed_in_place(tmp_path):
    from minksort.experiments.sweep import cell_dir

    assert cell_dir(tmp_path, "a") == tmp_path / "cells" / "a"
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "config.json").write_text("{}")  # a cell experiment of a sweep made before
    assert cell_dir(tmp_path, "b") == tmp_path / "b"
    (tmp_path / "c").mkdir()  # a folder that is not an experiment is not taken for one
    assert cell_dir(tmp_path, "c") == tmp_path / "cells" / "c"


def test_only_must_name_a_cell(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SPEC)
    with pytest.raises(ValueError, match=r"--only names no cell: \['nope'\]"):
        run_sweep(path, tmp_path / "out", only=["ideal", "nope"], progress=False, log=lambda _: None)
    assert not (tmp_path / "out").exists()
