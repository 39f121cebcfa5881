"""Writes the TrackEval fixtures of crates/minksort-eval/tests/trackeval_fixtures.rs.

Each case folder holds MOTChallenge files (``<seq>/gt.txt``, ``<seq>/tracker.txt``) and
``expected.txt``: how to evaluate them (similarity, sequence lengths) and every metric TrackEval
1.3 reports for them, per sequence and COMBINED, on the scale of ``Metrics::fields`` (percentages
0-100 for fractions, integers for counts). The values come from running TrackEval end to end
(MotChallenge2DBox, MOT17 preprocessing) exactly as tests/test_eval_trackeval.py does; the
sequences are that file's seeded generators, kept small so the fixtures stay a few kB each.

Regenerate (deliberately, e.g. for a new TrackEval version, saying why in the commit):

    .venv/bin/python crates/minksort-eval/tests/trackeval/make_fixtures.py
"""

import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[3] / "tests"))
import test_eval_trackeval as te  # noqa: E402  (the generators and the TrackEval runner)
import trackeval  # noqa: E402


def preprocessing_case():
    gt, tr = te.make_sequence(21, n_objects=10, n_frames=20, miss=0.1, fp=0.1)
    rng = np.random.default_rng(21)
    objs = np.unique(gt[:, 1])
    gt[np.isin(gt[:, 1], objs[:2]), 6] = 0        # zero-marked: not evaluated
    gt[np.isin(gt[:, 1], objs[2:4]), 7] = 8       # distractor: matched tracker boxes removed
    gt[np.isin(gt[:, 1], objs[4:5]), 7] = 3       # car: not evaluated, tracker boxes kept
    gt[np.isin(gt[:, 1], objs[5:6]), 7] = 12      # reflection: distractor
    gt[rng.random(len(gt)) < 0.05, 7] = 7         # static_person rows
    return gt, tr


def compact(gt, tr):
    """Rows rounded (boxes to 1e-3 px, centres to 0.1 mm) so that the fixture files stay small;
    TrackEval is run on exactly these rounded files."""
    gt, tr = gt.copy(), tr.copy()
    gt[:, 2:6], tr[:, 2:7] = gt[:, 2:6].round(3), tr[:, 2:7].round(3)
    gt[:, 9:12], tr[:, 10:13] = gt[:, 9:12].round(4), tr[:, 10:13].round(4)
    return gt, tr


def perfect_small(seed):
    gt, _ = te.make_sequence(seed, n_objects=8, n_frames=20)
    tr = np.zeros((len(gt), 13))
    tr[:, :6] = gt[:, :6]
    tr[:, 1] += 40
    tr[:, 6] = 1
    tr[:, 7:10] = -1
    tr[:, 10:] = gt[:, 9:]
    return gt, tr


small = dict(n_objects=8, n_frames=20)
CASES = {
    # name: (similarity, centre_d0, {seq: (gt, tracker, seq_length)})
    "perfect": ("iou", None, {"s": (*perfect_small(11), 20)}),
    "id_switches": ("iou", None, {"s": (*te.make_sequence(12, miss=0.0, fp=0.0, switch=0.08, **small), 20)}),
    "fragmentation": ("iou", None, {"s": (*te.make_sequence(13, miss=0.0, fp=0.0, frag=0.1, switch=0.0, **small), 20)}),
    "false_positives": ("iou", None, {"s": (*te.make_sequence(14, miss=0.0, fp=0.5, switch=0.0, **small), 20)}),
    "misses": ("iou", None, {"s": (*te.make_sequence(15, miss=0.4, fp=0.0, switch=0.0, **small), 20)}),
    "id_reused": ("iou", None, {"s": (*te.make_sequence(16, n_objects=6, n_frames=20, miss=0.0, fp=0.0,
                                                       switch=0.0, reuse=0.3), 20)}),
    "mixed": ("iou", None, {"s": (*te.make_sequence(17, miss=0.15, fp=0.1, switch=0.03, frag=0.03, jitter=4.0,
                                                   **small), 24)}),
    "crowded": ("iou", None, {"s": (*te.make_sequence(18, n_objects=12, n_frames=15, area=(200, 150), jitter=3.0),
                                    15)}),
    "preprocessing": ("iou", None, {"s": (*preprocessing_case(), 20)}),
    # exact ties of IoU on a pixel lattice, rows shuffled: SciPy's tie-breaks decide
    "ties": ("iou", None, {f"s{k}": (*te.lattice_ties(k), 12) for k in range(8)}),
    "centre": ("centre", 0.03, {"a": (*te.make_sequence(44, n_objects=10, n_frames=20, miss=0.1, fp=0.1,
                                                        switch=0.03), 20),
                                "b": (*te.make_sequence(45, n_objects=5, n_frames=20), 20)}),
    "combined": ("iou", None, {"a": (*te.make_sequence(19, **small), 25),
                               "b": (*te.make_sequence(20, n_objects=4, n_frames=10, miss=0.3), 10),
                               "c": (te.make_sequence(22, n_objects=3, n_frames=8)[0], np.zeros((0, 13)), 8)}),
}


def fields(m):
    """TrackEval's result of one sequence, on the scale and under the names of Metrics::fields."""
    h, c, i = m["HOTA"], m["CLEAR"], m["Identity"]
    out = {}
    for k in te.HOTA_ARRAYS:
        out[k] = 100 * np.mean(h[k])
        out[k + "_alpha"] = list(100 * np.asarray(h[k]))
    for k in ("HOTA_TP", "HOTA_FN", "HOTA_FP"):
        out[k] = [int(v) for v in h[k]]
    for k in ("HOTA(0)", "LocA(0)", "HOTALocA(0)"):
        out[k] = 100 * h[k]
    for k in te.CLEAR_PCT:
        out[k] = 100 * c[k]
    out["FP_per_frame"] = c["FP_per_frame"]
    out["MOTP_sum"] = c["MOTP_sum"]
    for k in te.CLEAR_INT:
        out[k] = int(c[k])
    for k in te.ID_INT:
        out[k] = int(i[k])
    for k in te.ID_PCT:
        out[k] = 100 * i[k]
    return out


def fmt(v):
    if isinstance(v, list):
        return " ".join(fmt(x) for x in v)
    return str(v) if isinstance(v, int) else repr(float(v))


def main():
    print(f"TrackEval {getattr(trackeval, '__version__', '?')}")
    for name, (sim, d0, seqs) in CASES.items():
        seqs = {k: (*compact(g, t), n) for k, (g, t, n) in seqs.items()}
        folder = HERE / name
        shutil.rmtree(folder, ignore_errors=True)
        with tempfile.TemporaryDirectory() as tmp:
            per, combined = te.trackeval_run(Path(tmp), seqs, centre_d0=d0)
        lines = [f"# TrackEval values for {name} (written by make_fixtures.py; do not edit)",
                 f"similarity {sim}" + ("" if d0 is None else f" {d0!r}")]
        for seq, (gt, tr, length) in seqs.items():
            te.write_gt(folder / seq / "gt.txt", gt)
            te.write_tracker(folder / seq / "tracker.txt", tr)
            lines.append(f"sequence {seq} {length}")
        for label, m in list(per.items()) + [("COMBINED", combined)]:
            lines.append(f"[{label}]")
            lines += [f"{k} {fmt(v)}" for k, v in fields(m).items()]
        (folder / "expected.txt").write_text("\n".join(lines) + "\n")
        print(f"{name}: {', '.join(seqs)}; HOTA {fields(combined)['HOTA']:.3f} IDSW {fields(combined)['IDSW']}")


if __name__ == "__main__":
    main()
