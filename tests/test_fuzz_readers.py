"""Every reader of files from elsewhere, fuzzed with hypothesis from valid files.

Targets: MOT text files (the Rust reader ``minksort.read_mot``, ``minksort.evaluate``, the
dataset's GT parser), a sequence folder's sequence.json / poses.json / gt_objects.json /
gt.txt / frame PNGs and per-frame journal (``SequenceReader``), detection files
(``load_detections``), safetensors checkpoints (``FeatureNet.load``) and scene presets (TOML,
``resolve_config``). Mutations of a valid file: truncation, bit flips, spliced and deleted
bytes, inserted huge or odd numbers, and, for JSON / TOML / the checkpoint header / the
detection arrays, structural edits (a field deleted, a value replaced by another type, a huge
number, NaN, a nested container).

The property, per case: the reader returns, or raises ``ValueError`` / ``OSError`` whose
message names the file (or its sequence folder); never another exception type. A case must
also finish within ``CASE_SECONDS`` and raise the process's peak resident memory by less than
``CASE_MEMORY`` (peak reset before each case through /proc/self/clear_refs, where Linux has it).

Size: ``MINKSORT_FUZZ_EXAMPLES`` cases per target (default 25, derandomised so CI sees the
same cases every run); set it higher for a long run, e.g. 2000, then cases are random.
"""

import copy
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import minksort  # noqa: E402
from minksort.features import FeatureNet  # noqa: E402
from minksort.io.dataset import SequenceReader, SequenceWriter  # noqa: E402
from minksort.io.detections import load_detections, save_detections  # noqa: E402
from minksort.io.mot import format_mot_rows, parse_gt_text  # noqa: E402
from minksort.sim.config import resolve_config  # noqa: E402

EXAMPLES = int(os.environ.get("MINKSORT_FUZZ_EXAMPLES", "25"))
FUZZ = settings(max_examples=EXAMPLES, derandomize=EXAMPLES <= 100, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large, HealthCheck.filter_too_much])
CASE_SECONDS = 20.0
CASE_MEMORY = 256 << 20
ODD_VALUES = [10**400, -10**400, 2**63, 2**64, -1, 0, 1e308, -1e308, 1e-320, float("nan"), float("inf"),
              "", "x", "1", None, True, False, [], {}, [[[]]], {"a": {"b": []}}]
ODD_BYTES = [b"9" * 40, b"-1", b"1e999", b"nan", b"inf", b"-0", b"\x00", b"\xff" * 8, b"0x10",
             b"\"", b"{", b"]", b"\n", b",", b"1" * 5000]


# --------------------------------------------------------------------------- the property

def _rss_fields():
    try:
        with open("/proc/self/status") as f:
            return {k: int(v.split()[0]) * 1024 for k, v in (line.split(":", 1) for line in f)
                    if k in ("VmHWM", "VmRSS")}
    except OSError:
        return None


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def holds(call, *names):
    """Run ``call``: it returns, or raises ValueError/OSError naming one of ``names``."""
    names = [str(n) for n in names]
    measure = _reset_peak()
    before = _rss_fields() if measure else None
    t0 = time.monotonic()
    try:
        call()
    except (ValueError, OSError) as exc:
        msg = str(exc)
        assert any(n in msg for n in names), f"{type(exc).__name__} names none of {names}: {msg[:300]}"
    finally:
        elapsed = time.monotonic() - t0
    assert elapsed < CASE_SECONDS, f"case took {elapsed:.1f} s"
    if before:
        grew = _rss_fields()["VmHWM"] - before["VmRSS"]
        assert grew < CASE_MEMORY, f"case raised peak memory by {grew >> 20} MiB"


# --------------------------------------------------------------------------- mutations

@st.composite
def mutated_bytes(draw, data: bytes, text: bool = False):
    b = bytearray(data)
    ops = ["truncate", "flip", "splice", "delete", "insert"] if text else ["truncate", "flip", "splice", "delete"]
    for op in draw(st.lists(st.sampled_from(ops), min_size=1, max_size=4)):
        n = len(b)
        if op == "truncate":
            b = b[:draw(st.integers(0, n))]
        elif op == "flip" and n:
            i = draw(st.integers(0, n - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "splice":
            i = draw(st.integers(0, n))
            b[i:i + draw(st.integers(0, 8))] = draw(st.binary(max_size=12))
        elif op == "delete" and n:
            i = draw(st.integers(0, n - 1))
            del b[i:i + draw(st.integers(1, 16))]
        elif op == "insert":
            i = draw(st.integers(0, n))
            b[i:i] = draw(st.sampled_from(ODD_BYTES))
    return bytes(b)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k in obj:
            yield from _paths(obj[k], prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated_tree(draw, obj):
    """``obj`` (JSON-like) with 1-3 structural edits at drawn paths."""
    obj = copy.deepcopy(obj)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(obj))
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["replace", "replace", "delete", "wrap"]))
        # a copy: ODD_VALUES holds containers, which later edits of this tree must not change
        value = copy.deepcopy(draw(st.one_of(st.sampled_from(ODD_VALUES), st.integers(-2**70, 2**70),
                                             st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4))))
        if not path:
            obj = value if op != "wrap" else [obj]
            continue
        parent = obj
        for k in path[:-1]:
            parent = parent[k]
        key = path[-1]
        if op == "delete":
            del parent[key]
        elif op == "wrap":
            parent[key] = [parent[key]]
        else:
            parent[key] = value
    return obj


def _json_text(obj) -> bytes:
    try:
        return json.dumps(obj).encode()
    except (ValueError, TypeError):  # e.g. a key the edit made unhashable for JSON
        return b"{}"


# --------------------------------------------------------------------------- valid files

K = {"fx": 20.0, "fy": 20.0, "cx": 8.0, "cy": 6.0, "width": 16, "height": 12}


@pytest.fixture(scope="module")
def valid(tmp_path_factory):
    root = tmp_path_factory.mktemp("valid")
    seq = root / "seq"
    w = SequenceWriter(seq, K, source={"generator": "fuzz"})
    rng = np.random.default_rng(0)
    for n in (1, 2, 3):
        T = np.eye(4)
        T[:3, 3] = [0.01 * n, 0, 0.5]
        inst = np.zeros((12, 16), np.uint16)
        inst[3:7, 4:9] = 1
        w.write_frame(n, rng.integers(0, 255, (12, 16, 3), dtype=np.uint8),
                      rng.uniform(0.3, 1.0, (12, 16)), inst, T, T, joints=np.zeros(6))
    gt = np.array([[n, 1, 4, 3, 5, 4, 1, 1, 1, 0.0, 0.0, 0.5] for n in (1, 2, 3)])
    w.finish(gt, {"objects": [{"id": 1, "centre": [0, 0, 0.5], "radius": 0.03, "ripeness": 0.5}],
                  "visibility": [{"frame": n, "id": 1, "visible_pixels": 20, "visible_fraction": 0.8}
                                 for n in (1, 2, 3)]})
    # an incomplete sequence keeps a journal per frame
    part = root / "partial"
    w = SequenceWriter(part, K, source={"generator": "fuzz"})
    w.write_frame(1, np.zeros((12, 16, 3), np.uint8), np.ones((12, 16)), None, np.eye(4), meta={"gt": []})
    trk = np.array([[n, 7, 4, 3, 5, 4, 0.9, -1, -1, -1, 0.0, 0.0, 0.5] for n in (1, 2, 3)])
    (root / "trk.txt").write_bytes(format_mot_rows(trk))
    m = 3
    dets = {"frame": np.array([1, 2, 3]), "box": np.ones((m, 4)), "score": np.full(m, 0.9),
            "mean": np.zeros((m, 3)), "cov": np.tile(np.eye(3) * 1e-4, (m, 1, 1)), "gt_id": np.ones(m, np.int64),
            "fit_ok": np.ones(m, bool), "radius": np.full(m, 0.03),
            "clouds": [rng.random((20, 6)).astype(np.float32) for _ in range(m)],
            "meta": {"format": "minksort-detections/1", "sequence": str(seq)}}
    save_detections(root / "dets.npz", dets)
    net = FeatureNet(seed=0, widths=[4, 4, 4, 4, 8, 8], hidden=8)
    net.fit([rng.random((30, 6)).astype(np.float32) * 0.02 for _ in range(8)], [1, 1, 2, 2, 3, 3, 4, 4], epochs=1)
    net.save(root / "net.safetensors")
    preset = Path(minksort.__file__).parent / "sim" / "presets" / "tiny.toml"
    return _Valid({"root": root, "seq": seq, "partial": part, "dets": dets,
            "files": {name: p.read_bytes() for name, p in [
                ("sequence.json", seq / "sequence.json"), ("poses.json", seq / "poses.json"),
                ("gt_objects.json", seq / "gt_objects.json"), ("gt.txt", seq / "gt.txt"),
                ("rgb.png", seq / "frames/000001/rgb.png"), ("depth.png", seq / "frames/000001/depth.png"),
                ("instances.png", seq / "frames/000001/instances.png"),
                ("journal", part / "frames/000001/.journal.json"),
                ("trk.txt", root / "trk.txt"), ("dets.npz", root / "dets.npz"),
                ("net.safetensors", root / "net.safetensors"), ("tiny.toml", preset)]}})


class _Valid(dict):
    def __repr__(self):  # hypothesis prints its arguments: keep a failure report readable
        return "<valid files>"


_case = [0]


def _case_dir(valid, what):
    """A fresh copy of the valid sequence folder for one case."""
    import shutil

    _case[0] += 1
    d = valid["root"] / "cases" / f"{what}-{_case[0]}"
    shutil.copytree(valid[what], d)
    return d


def _read_all(d):
    r = SequenceReader(d)
    r.is_complete()
    for n in range(1, r.num_frames + 1):
        r.frame(n)
    r.gt_rows()
    r.gt_objects()


# --------------------------------------------------------------------------- sequence folders

def _sequence_case(valid, name, rel, data):
    d = _case_dir(valid, "seq")
    (d / rel).write_bytes(data)
    holds(lambda: _read_all(d), d / rel, d)


@pytest.mark.parametrize("name", ["sequence.json", "poses.json", "gt_objects.json"])
@FUZZ
@given(data=st.data())
def test_sequence_json_files(valid, name, data):
    good = valid["files"][name]
    if data.draw(st.booleans()):
        blob = _json_text(data.draw(mutated_tree(json.loads(good))))
    else:
        blob = data.draw(mutated_bytes(good, text=True))
    _sequence_case(valid, name, name, blob)


@FUZZ
@given(blob=st.data())
def test_gt_text(valid, blob):
    data = blob.draw(mutated_bytes(valid["files"]["gt.txt"], text=True))
    _sequence_case(valid, "gt.txt", "gt.txt", data)
    p = valid["root"] / "cases" / "gt-fuzz.txt"
    p.write_bytes(data)
    holds(lambda: parse_gt_text(data.decode("utf-8", errors="strict"), str(p)), p, "codec")
    holds(lambda: minksort.read_mot(p, "gt"), p)


@pytest.mark.parametrize("name", ["rgb.png", "depth.png", "instances.png"])
@FUZZ
@given(data=st.data())
def test_frame_pngs(valid, name, data):
    _sequence_case(valid, name, f"frames/000001/{name}", data.draw(mutated_bytes(valid["files"][name])))


@FUZZ
@given(data=st.data())
def test_frame_journal_of_an_incomplete_sequence(valid, data):
    good = valid["files"]["journal"]
    if data.draw(st.booleans()):
        blob = _json_text(data.draw(mutated_tree(json.loads(good))))
    else:
        blob = data.draw(mutated_bytes(good, text=True))
    d = _case_dir(valid, "partial")
    (d / "frames/000001/.journal.json").write_bytes(blob)
    holds(lambda: _read_all(d), d / "frames/000001/.journal.json", d)


# --------------------------------------------------------------------------- MOT files

@FUZZ
@given(data=st.data())
def test_mot_tracker_files_and_evaluate(valid, data):
    blob = data.draw(mutated_bytes(valid["files"]["trk.txt"], text=True))
    p = valid["root"] / "cases" / f"trk-{data.draw(st.integers(0, 10**9))}.txt"
    p.parent.mkdir(exist_ok=True)
    p.write_bytes(blob)
    holds(lambda: minksort.read_mot(p, "tracker"), p)
    holds(lambda: minksort.evaluate(valid["seq"] / "gt.txt", p), p)


def test_eval_cli_names_a_bad_file(valid, tmp_path, capsys):
    from minksort.cli import main

    bad = tmp_path / "bad.txt"
    bad.write_text("1,2,3\n")
    assert main(["eval", "--gt", str(valid["seq"] / "gt.txt"), "--tracker", str(bad)]) == 1
    assert str(bad) in capsys.readouterr().err


# --------------------------------------------------------------------------- detection files

@st.composite
def mutated_detections(draw, dets):
    """A detections dict with one array edited: dtype, shape, values or removed."""
    d = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in dets.items()}
    key = draw(st.sampled_from(["frame", "box", "score", "mean", "cov", "gt_id", "fit_ok", "radius"]))
    op = draw(st.sampled_from(["dtype", "shape", "value", "scalar"]))
    a = np.asarray(d[key])
    if op == "dtype":
        d[key] = a.astype(draw(st.sampled_from(["U3", "S2", "complex128", "bool", "float16", "int8"])))
    elif op == "shape":
        d[key] = np.zeros(draw(st.sampled_from([(0,), (5,), (3, 7), (3, 2, 2), (1, 3)])), a.dtype)
    elif op == "scalar":
        d[key] = np.asarray(a.ravel()[0] if a.size else 0)
    else:
        v = a.astype(np.float64)
        v.flat[draw(st.integers(0, max(0, v.size - 1)))] = draw(st.sampled_from([np.nan, np.inf, -1e300, -5.0, 2.0**70]))
        d[key] = v
    return d


def _save_raw(path, dets):
    """Like save_detections but without its checks: what another tool could write."""
    arrays = {k: np.asarray(v) for k, v in dets.items() if k not in ("clouds", "meta")}
    pts = np.concatenate([np.asarray(c, np.float32) for c in dets["clouds"]])
    arrays["cloud_points"] = pts
    arrays["cloud_offsets"] = np.concatenate([[0], np.cumsum([len(c) for c in dets["clouds"]])]).astype(np.int64)
    arrays["meta"] = np.array(json.dumps(dets["meta"]))
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


@FUZZ
@given(data=st.data())
def test_detection_files(valid, data):
    p = valid["root"] / "cases" / f"dets-{data.draw(st.integers(0, 10**9))}.npz"
    p.parent.mkdir(exist_ok=True)
    kind = data.draw(st.sampled_from(["bytes", "arrays", "offsets", "meta"]))
    if kind == "bytes":
        p.write_bytes(data.draw(mutated_bytes(valid["files"]["dets.npz"])))
    elif kind == "arrays":
        _save_raw(p, data.draw(mutated_detections(valid["dets"])))
    else:
        dets = dict(valid["dets"])
        _save_raw(p, dets)
        with np.load(p) as z:
            arrays = {k: z[k] for k in z.files}
        if kind == "offsets":
            arrays["cloud_offsets"] = np.asarray(data.draw(st.lists(st.integers(-2**62, 2**62), min_size=0, max_size=6)),
                                                 np.int64)
        else:
            arrays["meta"] = np.array(data.draw(st.sampled_from(['"str"', "[1]", "{", "null", "1e999", "{}"])))
        with open(p, "wb") as f:
            np.savez_compressed(f, **arrays)

    def read():
        d = load_detections(p)
        # what loads is a usable Detections dict
        m = len(d["frame"])
        assert d["box"].shape == (m, 4) and d["cov"].shape == (m, 3, 3) and len(d["clouds"]) == m
        assert isinstance(d["meta"], dict)

    holds(read, p)


# --------------------------------------------------------------------------- checkpoints

def _header_edit(good: bytes, draw) -> bytes:
    n = int.from_bytes(good[:8], "little")
    header = json.loads(good[8:8 + n])
    meta = header["__metadata__"]
    # metadata values are JSON text inside strings: edit them as trees too
    key = draw(st.sampled_from(sorted(meta) + ["(tensor)"]))
    if key == "(tensor)":
        name = draw(st.sampled_from(sorted(k for k in header if k != "__metadata__")))
        header[name] = draw(mutated_tree(header[name]))
    else:
        try:
            inner = json.loads(meta[key])
            meta[key] = json.dumps(draw(mutated_tree(inner)))
        except ValueError:
            meta[key] = draw(st.sampled_from(["", "-1", "1e999", "null", "[1, 1]", "x"]))
    text = _json_text(header)
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + good[8 + n:]


@FUZZ
@given(data=st.data())
def test_checkpoints(valid, data):
    good = valid["files"]["net.safetensors"]
    blob = _header_edit(good, data.draw) if data.draw(st.booleans()) else data.draw(mutated_bytes(good))
    p = valid["root"] / "cases" / f"net-{data.draw(st.integers(0, 10**9))}.safetensors"
    p.parent.mkdir(exist_ok=True)
    p.write_bytes(blob)
    cloud = np.random.default_rng(1).random((25, 6)).astype(np.float32) * 0.02

    def read():
        net = FeatureNet.load(p)
        f = net.embed([cloud])  # what loads embeds: finite unit features
        assert np.all(np.isfinite(f)) and np.allclose(np.linalg.norm(f, axis=1), 1, atol=1e-4)

    holds(read, p)


# --------------------------------------------------------------------------- scene presets

@FUZZ
@given(data=st.data())
def test_scene_presets(valid, data):
    good = valid["files"]["tiny.toml"]
    if data.draw(st.booleans()):
        from minksort.io.toml import tomllib

        tree = data.draw(mutated_tree(tomllib.loads(good.decode())))
        blob = _toml_text(tree)
    else:
        blob = data.draw(mutated_bytes(good, text=True))
    p = valid["root"] / "cases" / f"preset-{data.draw(st.integers(0, 10**9))}.toml"
    p.parent.mkdir(exist_ok=True)
    p.write_bytes(blob)
    holds(lambda: resolve_config(str(p)), p)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v if x is not None and not isinstance(x, dict)) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items() if x is not None) + "}"
    return '""'


def _toml_text(tree) -> bytes:
    if not isinstance(tree, dict):
        return _toml_value(tree).encode()
    lines = []
    for k, v in tree.items():
        if v is None:
            continue
        lines.append(f"{json.dumps(str(k))} = {_toml_value(v)}")
    return "\n".join(lines).encode()


# --------------------------------------------------------------------------- stated limits

def test_limits_refuse_what_no_file_can_justify(valid, tmp_path):
    """Each stated limit, at its boundary: refused just past it, before any allocation."""
    import zipfile

    from minksort.io import dataset as ds
    from minksort.io.detections import MAX_UNCOMPRESSED_BYTES

    d = _case_dir(valid, "seq")
    meta = json.loads((d / "sequence.json").read_text())
    for key, value, msg in [("num_frames", ds.MAX_FRAMES + 1, "num_frames must be an integer in 0.."),
                            ("num_frames", 10**400, "num_frames"),
                            ("depth_scale", 10**400, "depth_scale")]:
        (d / "sequence.json").write_text(json.dumps(dict(meta, **{key: value})))
        with pytest.raises(ValueError, match=msg):
            SequenceReader(d)
    for side in (ds.MAX_IMAGE_SIDE + 1, 10**400):
        (d / "sequence.json").write_text(json.dumps(dict(meta, intrinsics=dict(meta["intrinsics"], width=side))))
        with pytest.raises(ValueError, match="intrinsics.width"):
            SequenceReader(d)
    # exactly at the limit is accepted (the frames then do not match it: an error per frame)
    (d / "sequence.json").write_text(json.dumps(dict(meta, intrinsics=dict(meta["intrinsics"],
                                                                          width=ds.MAX_IMAGE_SIDE))))
    with pytest.raises(ValueError, match="size 16x12 differs from the expected 16384x12"):
        SequenceReader(d).frame(1)

    # a PNG whose header claims 12000 x 12000 pixels (under Pillow's own bomb limit, 432 MB
    # decoded) is refused from the header, before decoding
    png = bytearray(valid["files"]["rgb.png"])
    png[16:24] = (12000).to_bytes(4, "big") * 2
    import zlib as _z

    png[29:33] = _z.crc32(bytes(png[12:29])).to_bytes(4, "big")
    d = _case_dir(valid, "seq")
    (d / "frames/000001/rgb.png").write_bytes(bytes(png))
    with pytest.warns(Warning), pytest.raises(ValueError, match="12000x12000 differs"):
        SequenceReader(d).frame(1)

    # a detections member whose npy header declares far more data than the entry holds
    p = tmp_path / "bomb.npz"
    _save_raw(p, valid["dets"])
    with zipfile.ZipFile(p) as zin:
        members = {i.filename: zin.read(i) for i in zin.infolist()}
    header = np.lib.format.header_data_from_array_1_0(np.zeros(3))
    header["shape"] = (10**12,)
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    members["score.npy"] = buf.getvalue() + members["score.npy"][-24:]
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as zout:
        for name, data in members.items():
            zout.writestr(name, data)
    with pytest.raises(ValueError, match="score.npy declares 8000000000000 bytes"):
        load_detections(p)
    assert MAX_UNCOMPRESSED_BYTES == 8 << 30

    # scene presets: integer keys have stated maxima, numbers a magnitude bound
    for body, msg in [("[views]\nheights = 1001\n", "views.heights: must be at most 1000"),
                      ("[camera]\nwidth = 16385\n", "camera.width: must be at most 16384"),
                      ("[plant]\nleaf_density = 1e7\n", "leaf_density: must be at most 1e.06"),
                      (f"[plant]\nleaf_density = {10**400}\n", "must be finite")]:
        f = tmp_path / "p.toml"
        f.write_text(body)
        with pytest.raises(ValueError, match=msg) as e:
            resolve_config(str(f))
        assert str(f) in str(e.value)
    (tmp_path / "ok.toml").write_text("[views]\nheights = 1000\n")
    assert resolve_config(str(tmp_path / "ok.toml"))["views"]["heights"] == 1000


# --------------------------------------------------------------------------- COCO results

def _coco_results():
    from pycocotools import mask as mask_utils

    m = np.zeros((12, 16), np.uint8, order="F")
    m[2:6, 3:9] = 1
    rle = mask_utils.encode(np.asfortranarray(m))
    rle["counts"] = rle["counts"].decode()
    return [{"image_id": 1, "category_id": 1, "segmentation": rle, "score": 0.9},
            {"image_id": 2, "category_id": 1, "segmentation": [[1, 1, 8, 1, 8, 6, 1, 6]], "score": 0.6},
            {"image_id": 3, "category_id": 2, "segmentation": {"size": [12, 16], "counts": [10, 5, 177]},
             "score": 0.4}]


@FUZZ
@given(data=st.data())
def test_coco_results(valid, data):
    pytest.importorskip("pycocotools")
    from minksort.io.coco import decode_segmentation, read_coco_results

    good = json.dumps(_coco_results()).encode()
    if data.draw(st.booleans()):
        blob = _json_text(data.draw(mutated_tree(_coco_results())))
    else:
        blob = data.draw(mutated_bytes(good, text=True))
    p = valid["root"] / "cases" / f"coco-{data.draw(st.integers(0, 10**9))}.json"
    p.parent.mkdir(exist_ok=True)
    p.write_bytes(blob)

    def read():
        per_frame = read_coco_results(str(p), height=12, width=16, num_frames=3)
        for entries in per_frame.values():  # what reads decodes to the image's size
            for seg, _score, where in entries:
                assert decode_segmentation(seg, 12, 16, where).shape == (12, 16)

    holds(read, p)


# --------------------------------------------------------------------------- ROS bags (the importer)

BAG_T0 = 1_700_000_000 * 10**9
_BAG_TOPICS = {False: {"rgb": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
                       "info": "/camera/color/camera_info"},
               True: {"rgb": "/wrist/rgb/compressed", "depth": "/wrist/depth", "info": "/wrist/info"}}
# the byte-level targets: (bag kind, the file of the bag that is mutated)
BAG_FILES = [("ros1", ".bag"), ("ros1-bz2", ".bag"), ("ros1-lz4", ".bag"), ("ros2-sqlite3", ".db3"),
             ("ros2-mcap", ".mcap"), ("ros2-sqlite3", "metadata.yaml")]


def _bag_recording(seq, ros2):
    """The messages of a valid bag of the valid sequence, in order, as ``[topic, msgtype, msg,
    stamp]``: ROS 1 as realsense-ros records (rgb8, 16UC1 depth in mm, /tf + /tf_static); ROS 2
    a custom layout (PNG-compressed colour, 32FC1 depth in both byte orders)."""
    from bag_writer import BagWriter

    r = SequenceReader(seq)
    b = BagWriter(None, ros2=ros2)
    topics = _BAG_TOPICS[ros2]
    mount = np.eye(4)
    mount[:3, 3] = [0.03, -0.01, 0.05]
    b.tf([("tool0", "cam", mount)], BAG_T0 - 10**9, static=True)
    for n in range(1, r.num_frames + 1):
        f, s = r.frame(n), BAG_T0 + (n - 1) * 10**9
        tool = f["T_world_camera"] @ np.linalg.inv(mount)
        for dt in (-200_000_000, 0, 200_000_000):  # the arm stands still around each picture
            b.tf([("base_link", "tool0", tool)], s + dt)
        b.info(topics["info"], s, "cam", r.intrinsics)
        if ros2:
            b.compressed(topics["rgb"], s, "cam", f["rgb"], "png")
            b.image(topics["depth"], s + 1_000_000, "cam", f["depth"].astype(np.float32), "32FC1",
                    bigendian=n % 2 == 0)
        else:
            b.image(topics["rgb"], s, "cam", f["rgb"], "rgb8")
            raw = np.rint(f["depth"] / r.depth_scale).astype(np.uint16)
            b.image(topics["depth"], s + 1_000_000, "cam", raw, "16UC1")
    return b.recorded


def _write_bag(path, kind, recorded):
    from bag_writer import BagWriter
    from rosbags.rosbag2 import StoragePlugin

    ros2 = kind.startswith("ros2")
    storage = StoragePlugin.MCAP if kind == "ros2-mcap" else StoragePlugin.SQLITE3
    compression = kind.split("-")[1] if kind.startswith("ros1-") else None
    b = BagWriter(Path(path), ros2=ros2, storage=storage, compression=compression)
    try:
        b.replay(recorded)
    finally:
        b.close()


@pytest.fixture(scope="module")
def bags(valid):
    pytest.importorskip("rosbags")
    root = valid["root"] / "bags"
    root.mkdir()
    rec = {ros2: _bag_recording(valid["seq"], ros2) for ros2 in (False, True)}
    out = _Valid({"root": root, "recorded": rec, "paths": {}})
    for kind in ("ros1", "ros1-bz2", "ros1-lz4", "ros2-sqlite3", "ros2-mcap"):
        path = root / (kind + (".bag" if kind.startswith("ros1") else ""))
        _write_bag(path, kind, rec[kind.startswith("ros2")])
        out["paths"][kind] = path
        _import_holds(path, root / f"{kind}-imported", kind.startswith("ros2"), must_load=True)
    return out


def _no_constant(name):
    raise AssertionError(f"the imported sequence.json holds {name}")


def _import_holds(bag, out, ros2, must_load=False):
    """The property for one bag: the import gives a complete, readable sequence, or a
    ValueError / OSError naming the bag; either way nothing is left beside ``out`` but ``out``
    (only when it succeeded)."""
    from minksort.io.rosbag import import_rosbag

    topics = _BAG_TOPICS[ros2]
    opts = (dict(rgb_topic=topics["rgb"], depth_topic=topics["depth"], info_topic=topics["info"],
                 sync_tolerance=0.003) if ros2 else dict(stationary=True))
    before = set(os.listdir(out.parent))
    loaded = []

    def run():
        s = import_rosbag(bag, out, world_frame="base_link", **opts)
        r = SequenceReader(out)
        assert r.is_complete() and r.num_frames == s["frames"] >= 1
        # what the import records is strict JSON: no NaN / Infinity from the bag's numbers
        json.loads((out / "sequence.json").read_text(), parse_constant=_no_constant)
        W, H = r.intrinsics["width"], r.intrinsics["height"]
        for n in range(1, r.num_frames + 1):
            f = r.frame(n)
            assert f["rgb"].shape == (H, W, 3) and f["depth"].shape == (H, W)
            assert np.all(np.isfinite(f["depth"])) and np.all(f["depth"] >= 0)
            assert np.all(np.isfinite(f["T_world_camera"]))
        loaded.append(s)

    holds(run, bag)
    assert loaded or not must_load
    left = set(os.listdir(out.parent)) - before - ({out.name} if loaded else set())
    assert not left, f"left behind: {sorted(left)}"


@pytest.mark.parametrize("kind,member", BAG_FILES, ids=[f"{k}-{m.lstrip('.')}" for k, m in BAG_FILES])
@FUZZ
@given(data=st.data())
def test_rosbag_bytes(bags, kind, member, data):
    import shutil

    _case[0] += 1
    case = bags["root"] / "cases" / f"{kind}-{_case[0]}"
    case.mkdir(parents=True)
    src = bags["paths"][kind]
    bag = case / src.name
    if src.is_dir():
        shutil.copytree(src, bag)
        target = next(p for p in bag.iterdir() if p.name.endswith(member))
    else:
        shutil.copy(src, bag)
        target = bag
    good = target.read_bytes()
    if member == "metadata.yaml" and data.draw(st.booleans()):
        import yaml

        blob = yaml.safe_dump(data.draw(mutated_tree(yaml.safe_load(good)))).encode()
    else:
        blob = data.draw(mutated_bytes(good, text=member == "metadata.yaml"))
    target.write_bytes(blob)
    _import_holds(bag, case / "out", kind.startswith("ros2"))


_ODD_INTS = [0, 1, 2, 3, 4, 7, 255, 256, 2**15, 2**16 - 1, 16384, 16385, 10**6, 2**31 - 1, 2**31, 2**32 - 1,
             -1, -2**31]
_ODD_FLOATS = [float("nan"), float("inf"), float("-inf"), 0.0, -0.0, 1e308, -1e308, 1e-320, 1.5, -1.0, 1e9]
_ODD_STRINGS = ["", "/", "x" * 300, "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "16UC1", "32FC1", "mono16", "yuv422",
                "base_link", "/base_link", "tool0", "cam", "plumb_bob", "rational_polynomial", "equidistant",
                "png", "jpeg", "\u00e9", "a\x00b"]


def _leaves(msg, path=()):
    """Every editable place of a message: dataclass fields, arrays, lists and their items."""
    import dataclasses

    if dataclasses.is_dataclass(msg):
        for f in dataclasses.fields(msg):
            yield from _leaves(getattr(msg, f.name), path + (f.name,))
        return
    yield path
    if isinstance(msg, list):
        for i, v in enumerate(msg):
            yield from _leaves(v, path + (i,))


def _get(msg, path):
    for k in path:
        msg = msg[k] if isinstance(k, int) else getattr(msg, k)
    return msg


def _set(msg, path, value):
    parent = _get(msg, path[:-1])
    if isinstance(path[-1], int):
        parent[path[-1]] = value
    else:
        setattr(parent, path[-1], value)


def _odd_value(draw, old):
    if isinstance(old, bool):
        return draw(st.booleans())
    if isinstance(old, (int, np.integer)):
        return draw(st.one_of(st.sampled_from(_ODD_INTS), st.integers(-2**31, 2**32 - 1)))
    if isinstance(old, (float, np.floating)):
        return draw(st.one_of(st.sampled_from(_ODD_FLOATS), st.floats()))
    if isinstance(old, str):
        return draw(st.one_of(st.sampled_from(_ODD_STRINGS), st.text(max_size=8)))
    if isinstance(old, list):
        op = draw(st.sampled_from(["empty", "drop", "double"]))
        return [] if op == "empty" else old[1:] if op == "drop" else old + copy.deepcopy(old)
    if isinstance(old, np.ndarray):
        a = old.copy()
        op = draw(st.sampled_from(["truncate", "empty", "double", "value", "random"]))
        if op == "truncate":
            return a[:draw(st.integers(0, max(0, a.size - 1)))]
        if op == "empty":
            return a[:0]
        if op == "double":
            return np.concatenate([a, a])
        if op == "random":
            return np.frombuffer(draw(st.binary(max_size=64)), np.uint8).astype(a.dtype)
        if a.size:
            i = draw(st.integers(0, a.size - 1))
            if a.dtype.kind == "f":
                a.flat[i] = draw(st.sampled_from(_ODD_FLOATS))
            else:
                a.flat[i] ^= 1 << draw(st.integers(0, 7))
        return a
    return old


@st.composite
def edited_recording(draw, recorded, ser):
    """1-3 edits of a bag's messages: a field of one message given an odd value (sizes,
    encodings, stamps, frame ids, quaternions, K, D, image data...); a message deleted,
    repeated, moved to another topic (its bytes then read as that topic's type, or the topic
    takes its type), given another bag time; or its serialised bytes damaged."""
    rec = [list(e) for e in recorded]
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(rec) - 1)) if rec else 0
        op = draw(st.sampled_from(["field", "field", "field", "delete", "repeat", "topic", "time", "bytes"]))
        if not rec:
            break
        topic, msgtype, msg, stamp = rec[i]
        if op == "field" and not isinstance(msg, bytes):
            new = copy.deepcopy(msg)
            path = draw(st.sampled_from([p for p in _leaves(new) if p]))
            _set(new, path, _odd_value(draw, _get(new, path)))
            try:
                ser(new, msgtype)
            except Exception:  # a value its type cannot hold: this edit is skipped
                continue
            rec[i][2] = new
        elif op == "delete":
            del rec[i]
        elif op == "repeat":
            rec.insert(draw(st.integers(i, len(rec))), copy.deepcopy(rec[i]))
        elif op == "topic":
            rec[i][0] = draw(st.sampled_from(sorted({e[0] for e in rec})))
        elif op == "time":
            rec[i][3] = draw(st.sampled_from([0, 1, BAG_T0, stamp - 10**9, stamp + 10**9, rec[-1][3], rec[0][3]]))
        elif op == "bytes":
            raw = msg if isinstance(msg, bytes) else ser(msg, msgtype)
            rec[i][2] = draw(mutated_bytes(bytes(raw)))
    return rec


@pytest.mark.parametrize("kind", ["ros1", "ros2-sqlite3"])
@FUZZ
@given(data=st.data())
def test_rosbag_messages(bags, kind, data):
    from bag_writer import BagWriter

    ros2 = kind.startswith("ros2")
    ser = BagWriter(None, ros2=ros2).serialize
    rec = data.draw(edited_recording(bags["recorded"][ros2], ser))
    _case[0] += 1
    case = bags["root"] / "cases" / f"msg-{kind}-{_case[0]}"
    case.mkdir(parents=True)
    bag = case / ("bag" + ("" if ros2 else ".bag"))
    try:
        _write_bag(bag, kind, rec)
    except Exception:  # rosbags' writer refuses it (e.g. a bag time before 1970 in ROS 1): no bag
        hypothesis.reject()
    _import_holds(bag, case / "out", ros2)


def _edited_bag(bags, ros2, edit, name):
    rec = copy.deepcopy(bags["recorded"][ros2])
    edit(rec)
    case = bags["root"] / "cases" / name
    case.mkdir(parents=True)
    bag = case / ("bag" + ("" if ros2 else ".bag"))
    _write_bag(bag, "ros2-sqlite3" if ros2 else "ros1", rec)
    return bag


def _on(rec, topic):
    return [e[2] for e in rec if e[0] == topic]


def _png_bomb(rec):  # 186 kB of PNG that decodes to 8000 x 8000 x 3 bytes (192 MB)
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (8000, 8000)).save(buf, format="PNG")
    for m in _on(rec, _BAG_TOPICS[True]["rgb"]):
        m.data = np.frombuffer(buf.getvalue(), np.uint8)


def _distortion(value):
    def edit(rec):
        for m in _on(rec, _BAG_TOPICS[False]["info"]):
            m.D = np.array([value, 0, 0, 0, 0], np.float64)
    return edit


def _k_entry(i, value):
    def edit(rec):
        for m in _on(rec, _BAG_TOPICS[False]["info"]):
            m.K = m.K.copy()
            m.K[i] = value
    return edit


def _wide(rec):  # 16385 x 1 px, images and camera_info agreeing: past the format's limit
    t = _BAG_TOPICS[False]
    for m in _on(rec, t["info"]):
        m.width, m.height = 16385, 1
    for m in _on(rec, t["rgb"]) + _on(rec, t["depth"]):
        bpp = m.step // m.width
        m.width, m.height, m.step, m.data = 16385, 1, 16385 * bpp, np.zeros(16385 * bpp, np.uint8)


def _overflow(rec):  # two finite links whose translations add up to inf
    for m in _on(rec, "/tf") + _on(rec, "/tf_static"):
        m.transforms[0].transform.translation.x = 1e308


FOUND = {  # name: (ROS 2?, edit, the error)
    "png-bomb": (True, _png_bomb, r"/wrist/rgb/compressed images are 8000x8000, camera_info \(/wrist/info\) "
                                  r"says 16x12"),
    "distortion-nan": (False, _distortion(float("nan")), r"camera_info message 0: camera_info distortion "
                                                         r"coefficients D are not all finite: \[nan"),
    "distortion-inf": (False, _distortion(float("inf")), r"camera_info message 0: camera_info distortion "
                                                         r"coefficients D"),
    "K-row-3": (False, _k_entry(6, 5.0), r"camera_info message 0: camera_info K is not a camera matrix"),
    "K-22-zero": (False, _k_entry(8, 0.0), r"camera_info message 0: camera_info K is not a camera matrix"),
    "too-wide": (False, _wide, r"camera_info message 0: camera_info image size 16385x1 is beyond the dataset "
                               r"format's limit of 16384 px"),
    "pose-overflow": (False, _overflow, r"/camera/color/image_raw message 0: the camera pose at its stamp is "
                                        r"not finite"),
}


@pytest.mark.parametrize("name", sorted(FOUND))
def test_rosbag_garbage_found_by_the_fuzzer(bags, name):
    """Bags the fuzzing and its follow-up found wrong before their fixes, pinned: refused,
    naming the bag, its topic and message, within the time and memory bounds."""
    from minksort.io.rosbag import import_rosbag

    is_ros2, edit, message = FOUND[name]
    bag = _edited_bag(bags, is_ros2, edit, f"found-{name}")
    _import_holds(bag, bag.parent / "out", is_ros2)
    t = _BAG_TOPICS[True]
    opts = dict(rgb_topic=t["rgb"], depth_topic=t["depth"], info_topic=t["info"]) if is_ros2 else {}
    with pytest.raises(ValueError, match=message) as e:
        import_rosbag(bag, bag.parent / "out", world_frame="base_link", **opts)
    assert str(bag) in str(e.value)
