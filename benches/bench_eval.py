"""TrackEval vs minksort on the same MOTChallenge files, side by side: as a library and as a process.

One sequence of --frames frames x --objects objects with realistic tracker errors (box jitter,
misses, false positives, id switches, fragmentation), written as our 12/13-column MOTChallenge
files in TrackEval's MOTChallenge folder layout (gt/seq/gt/gt.txt + seqinfo.ini + seqmap,
trackers/trk/data/seq.txt).

library: TrackEval 1.3 runs end to end in this process as a user would run it (MotChallenge2DBox,
MOT17 preprocessing, HOTA + CLEAR + Identity, reading the files) against ``minksort.evaluate`` on
the same files (best of --repeat).

process: each tool as a whole process, interpreter start included, as a user types it:
TrackEval's ``scripts/run_mot_challenge.py`` (a repository script the PyPI package does not ship;
TRACKEVAL_SCRIPT below does what it does and is written next to the data: default configs,
command-line flags, results printed; no output files or plots) against ``minksort eval --gt GT
--tracker TR`` (the console script; sequence length from seqinfo.ini, as TrackEval reads it). Runs
are interleaved so that load on the machine hits both alike; medians are reported. Both run with
bytecode caching on (PYTHONPYCACHEPREFIX in the temporary folder, filled by a warm-up run), as on
an ordinary installation, even where PYTHONDONTWRITEBYTECODE is set.

Every metric is checked identical (1e-9) to TrackEval's before times are reported (the process
mode checks ``minksort eval --json``'s output).

    .venv/bin/python benches/bench_eval.py                    # 1000 frames x 200 objects, both modes
    .venv/bin/python benches/bench_eval.py --mode process     # whole processes only
    .venv/bin/python benches/bench_eval.py --frames 100       # quicker
    .venv/bin/python benches/bench_eval.py --mode process --style mot   # MOT17-style files (~6 MB each)
    .venv/bin/python benches/bench_eval.py --mode process --baseline /tmp/old/sim   # before/after
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_eval_trackeval import assert_same, make_sequence, trackeval_run  # noqa: E402  (same harness as the tests)

import minksort  # noqa: E402

# What TrackEval's scripts/run_mot_challenge.py does: the evaluator's, MotChallenge2DBox's and the
# metric list's default configs, overridden by --KEY VALUE flags (TrackEval's own parser for them),
# then evaluate. Metrics default to HOTA, CLEAR, Identity as in the script.
TRACKEVAL_SCRIPT = """
import sys
from multiprocessing import freeze_support

import trackeval
from trackeval.cli.modify_with_cmd_line import modify_with_cmd_line

if __name__ == "__main__":
    freeze_support()
    eval_defaults = trackeval.Evaluator.get_default_eval_config()
    dataset_defaults = trackeval.datasets.MotChallenge2DBox.get_default_dataset_config()
    config = {**eval_defaults, **dataset_defaults, "METRICS": ["HOTA", "CLEAR", "Identity"]}
    modify_with_cmd_line(config, sys.argv[1:])
    evaluator = trackeval.Evaluator({k: config[k] for k in eval_defaults})
    dataset = trackeval.datasets.MotChallenge2DBox({k: config[k] for k in dataset_defaults})
    metrics = [m() for m in (trackeval.metrics.HOTA, trackeval.metrics.CLEAR, trackeval.metrics.Identity)
               if m.get_name() in config["METRICS"]]
    evaluator.evaluate([dataset], metrics)
"""


def minksort_command() -> list:
    """The console script next to this interpreter, else ``python -m minksort``."""
    script = Path(sys.executable).with_name("minksort")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "minksort"]


def process_commands(tmp: Path) -> tuple:
    """(TrackEval command, minksort eval command) on the files trackeval_run wrote under tmp."""
    gt_fol, tr_fol = tmp / "te_gt", tmp / "te_trackers"
    (gt_fol / "seqmaps").mkdir(exist_ok=True)
    (gt_fol / "seqmaps" / "MOT17-train.txt").write_text("name\nseq\n")
    script = tmp / "run_mot_challenge.py"
    script.write_text(TRACKEVAL_SCRIPT)
    trackeval_cmd = [
        sys.executable, str(script),
        "--GT_FOLDER", str(gt_fol), "--TRACKERS_FOLDER", str(tr_fol), "--TRACKERS_TO_EVAL", "trk",
        "--BENCHMARK", "MOT17", "--SPLIT_TO_EVAL", "train", "--SKIP_SPLIT_FOL", "True",
        "--USE_PARALLEL", "False", "--PRINT_CONFIG", "False", "--TIME_PROGRESS", "False",
        "--OUTPUT_SUMMARY", "False", "--OUTPUT_DETAILED", "False", "--PLOT_CURVES", "False",
    ]
    ours_cmd = minksort_command() + [
        "eval", "--gt", str(gt_fol / "seq" / "gt" / "gt.txt"), "--tracker", str(tr_fol / "trk" / "data" / "seq.txt"),
    ]
    return trackeval_cmd, ours_cmd


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_timed(cmd: list, env: dict) -> tuple:
    """(wall seconds, CPU seconds (user + system, all threads), stdout) of one run."""
    c0, t0 = _children_cpu(), time.perf_counter()
    out = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    dt, dc = time.perf_counter() - t0, _children_cpu() - c0
    if out.returncode != 0:
        raise SystemExit(f"failed ({out.returncode}): {' '.join(cmd)}\n{out.stderr}")
    return dt, dc, out.stdout


def bench_process(tmp: Path, te_result: dict, repeat_te: int, repeat_ours: int, baseline=None) -> None:
    trackeval_cmd, ours_cmd = process_commands(tmp)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    envs = {"minksort": env}
    if baseline:
        # the same command on another source tree (e.g. an older commit's sim/ with its built
        # _native): found first on the path
        envs["baseline"] = dict(env, PYTHONPATH=str(Path(baseline).resolve()))
    # warm-up (bytecode cache, page cache) and the identity check of each process's own output
    run_timed(trackeval_cmd, env)
    for e in envs.values():
        assert_same(json.loads(run_timed(ours_cmd + ["--json"], e)[2]), te_result, label="minksort eval --json")
    te, ours = [], {name: [] for name in envs}  # (wall, cpu) per run
    per_round = -(-repeat_ours // repeat_te)  # minksort runs after each TrackEval run
    for _ in range(repeat_te):
        te.append(run_timed(trackeval_cmd, env)[:2])
        for _ in range(min(per_round, repeat_ours - len(ours["minksort"]))):
            for name, e in envs.items():
                ours[name].append(run_timed(ours_cmd, e)[:2])

    def summary(runs):
        wall, cpu = [r[0] for r in runs], [r[1] for r in runs]
        return statistics.median(wall), min(wall), statistics.median(cpu)

    te_med, te_min, te_cpu = summary(te)
    print("whole processes (interpreter start included), interleaved; wall median (min), CPU median:")
    print("  " + " ".join(trackeval_cmd[:2]) + " --GT_FOLDER ... (HOTA CLEAR Identity, printed):")
    print(f"      {te_med:8.3f} s ({te_min:.3f}), CPU {te_cpu:.3f} s, {len(te)} runs")
    for name, runs in ours.items():
        med, low, cpu = summary(runs)
        where = f" (PYTHONPATH={envs[name]['PYTHONPATH']})" if name == "baseline" else ""
        print("  " + " ".join(ours_cmd) + where + ":")
        print(f"      {med:8.3f} s ({low:.3f}), CPU {cpu:.3f} s, {len(runs)} runs")
        print(f"      speed-up: {te_med / med:.1f}x wall (medians), {te_min / low:.1f}x (minima), "
              f"{te_cpu / cpu:.1f}x CPU")


def bench_library(tmp: Path, te_seconds: float, frames: int, repeat: int, te_result: dict) -> None:
    gpath = tmp / "te_gt" / "seq" / "gt" / "gt.txt"
    tpath = tmp / "te_trackers" / "trk" / "data" / "seq.txt"
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        ours = minksort.evaluate(gpath, tpath, seq_length=frames)
        times.append(time.perf_counter() - t0)
    assert_same(ours, te_result, label="benchmark")
    t_ours = min(times)
    print(f"identical: all metrics equal TrackEval's to 1e-9 "
          f"(HOTA {ours['HOTA']:.4f}, MOTA {ours['MOTA']:.4f}, IDF1 {ours['IDF1']:.4f})")
    print("in this process (library calls):")
    print(f"  TrackEval 1.3 (files -> HOTA+CLEAR+Identity): {te_seconds:8.3f} s")
    print(f"  minksort.evaluate (files -> same metrics):    {t_ours:8.3f} s  (best of {repeat})")
    print(f"  speed-up: {te_seconds / t_ours:.1f}x")


def mot_text(rows, gt: bool) -> str:
    """MOTChallenge text as MOT17 files are written: frame, id, box with 2 decimals, then the
    GT's consider/class/visibility flags (1, 1, 1) or the tracker's confidence and -1, -1, -1."""
    if gt:
        return "".join(f"{int(r[0])},{int(r[1])},{r[2]:.2f},{r[3]:.2f},{r[4]:.2f},{r[5]:.2f},1,1,1\n" for r in rows)
    return "".join(f"{int(r[0])},{int(r[1])},{r[2]:.2f},{r[3]:.2f},{r[4]:.2f},{r[5]:.2f},{r[6]:.2f},-1,-1,-1\n"
                   for r in rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--objects", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--style", choices=["minksort", "mot"], default="minksort",
                    help="minksort: our 12/13-column files, numbers in full (~100 bytes a row); mot: "
                         "MOTChallenge 9/10-column files with 2 decimals as MOT17 results are written "
                         "(~40 bytes a row: 1000 x 200 gives ~6 MB per file)")
    ap.add_argument("--mode", choices=["library", "process", "both"], default="both")
    ap.add_argument("--repeat", type=int, default=5, help="library: minksort runs (best is reported)")
    ap.add_argument("--repeat-trackeval", type=int, default=5, help="process: TrackEval runs")
    ap.add_argument("--repeat-minksort", type=int, default=25, help="process: minksort eval runs")
    ap.add_argument("--baseline", metavar="SIM_DIR",
                    help="process: also time minksort eval from this package folder (e.g. an older "
                    "commit's sim/ with its built _native), interleaved with the others")
    ap.add_argument("--keep", metavar="DIR", help="write the files to DIR and keep them (default: a temporary folder)")
    args = ap.parse_args()

    gt, tr = make_sequence(args.seed, n_objects=args.objects, n_frames=args.frames, miss=0.1, fp=0.05,
                           switch=0.003, frag=0.005, jitter=3.0, area=(1920, 1080))
    print(f"sequence: {args.frames} frames, {args.objects} objects, {len(gt)} GT rows, {len(tr)} tracker rows")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(args.keep) if args.keep else Path(d)
        tmp.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        if args.style == "mot":
            gt, tr = mot_text(gt, gt=True), mot_text(tr, gt=False)
        te_per, _ = trackeval_run(tmp, {"seq": (gt, tr, args.frames)})
        t_te = time.perf_counter() - t0
        (tmp / "te_gt" / "seq" / "seqinfo.ini").write_text(f"[Sequence]\nname=seq\nseqLength={args.frames}\n")
        if args.mode in ("library", "both"):
            bench_library(tmp, t_te, args.frames, args.repeat, te_per["seq"])
        if args.mode in ("process", "both"):
            bench_process(tmp, te_per["seq"], args.repeat_trackeval, args.repeat_minksort, args.baseline)
    return 0


if __name__ == "__main__":
    sys.exit(main())
