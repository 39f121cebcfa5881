"""A full disk (ENOSPC) or a read-only folder while writing: a clear OSError naming the file,
nothing half-written that looks complete, and a resume once space is back finishes the job
with the same bytes.

The full disk is simulated without root: the file objects the writers use (``minksort.io.atomic``,
the PNG writer, the dataset journal) are wrapped so that writes past a byte budget write
what fits and raise ``OSError(ENOSPC)``, as a kernel does. The budget is swept over every
region of a sequence's files. Where the tests run as root and may mount, a real tmpfs of a
few hundred KiB checks the same end to end with ``minksort sim generate`` (skipped otherwise).
A read-only folder is ``chmod 555`` for a normal user; root ignores that, so as root a
read-only tmpfs is used where mounting is allowed (skipped otherwise).
"""

import builtins
import errno
import os
import shutil
import subprocess
import types

import numpy as np
import pytest

import minksort.io.atomic as atomic_mod
import minksort.io.dataset as dataset_mod
import minksort.io.png as png_mod
from minksort.io.atomic import atomic_write_bytes, atomic_write_json
from minksort.io.dataset import SequenceReader, SequenceWriter
from minksort.io.detections import load_detections, save_detections
from minksort.io.mot import write_mot

K = {"fx": 20.0, "fy": 20.0, "cx": 8.0, "cy": 6.0, "width": 16, "height": 12}
FRAMES = 5


class Disk:
    """``free`` bytes left; ``None``: unlimited."""

    def __init__(self, free=None):
        self.free = free
        self.failures = 0


class _Limited:
    def __init__(self, fh, disk):
        self._fh, self._disk = fh, disk

    def write(self, data):
        n = len(data)
        if self._disk.free is not None and n > self._disk.free:
            fits = self._disk.free
            if fits:
                self._fh.write(data[:fits])
            self._disk.free = 0
            self._disk.failures += 1
            # as the kernel's: a failed write of an open file names no file
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        if self._disk.free is not None:
            self._disk.free -= n
        return self._fh.write(data)

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._fh.__exit__(*exc)


@pytest.fixture
def disk(monkeypatch):
    d = Disk()

    def limited_open(path, mode="r", *a, **kw):
        fh = builtins.open(path, mode, *a, **kw)
        return _Limited(fh, d) if any(c in mode for c in "wax+") else fh

    os_proxy = types.SimpleNamespace(**{k: getattr(os, k) for k in dir(os) if not k.startswith("__")})
    os_proxy.fdopen = lambda fd, mode="r", *a, **kw: _Limited(os.fdopen(fd, mode, *a, **kw), d)
    monkeypatch.setattr(atomic_mod, "os", os_proxy)
    monkeypatch.setattr(png_mod, "open", limited_open, raising=False)
    monkeypatch.setattr(dataset_mod, "open", limited_open, raising=False)
    return d


def _frame(n):
    rng = np.random.default_rng(n)
    rgb = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 1.5, (12, 16)).astype(np.float32)
    inst = rng.integers(0, 4, (12, 16)).astype(np.uint16)
    T = np.eye(4)
    T[:3, 3] = [0.01 * n, 0.0, 0.5]
    return rgb, depth, inst, T


def _write_sequence(d, resume=False):
    w = SequenceWriter(d, K, source={"generator": "test"}, resume=resume)
    for n in range(1, FRAMES + 1):
        if not w.has_frame(n):
            rgb, depth, inst, T = _frame(n)
            w.write_frame(n, rgb, depth, inst, T, meta={"n": n})
    if not w.complete:
        gt = [[n, 1, 1, 1, 4, 4, 1, 1, 1, 0, 0, 0.5] for n in range(1, FRAMES + 1)]
        w.finish(gt, {"objects": [{"id": 1, "centre": [0, 0, 0.5], "radius": 0.03, "ripeness": 0.5}],
                      "visibility": []})


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _visible(files):
    return {k: v for k, v in files.items() if not any(part.startswith(".") for part in k.split("/"))}


def test_atomic_write_on_a_full_disk_leaves_the_old_file_and_no_temporary(tmp_path, disk):
    target = tmp_path / "x.json"
    atomic_write_json(target, {"v": 1})
    old = target.read_bytes()
    for free in (0, 3, len(old) - 1):
        disk.free = free
        with pytest.raises(OSError) as e:
            atomic_write_json(target, {"v": 2, "pad": "x" * 100})
        assert e.value.errno == errno.ENOSPC and e.value.filename == str(target)
        assert target.read_bytes() == old
        assert sorted(os.listdir(tmp_path)) == ["x.json"]
    disk.free = None
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new"


def test_sequence_writer_full_disk_at_every_point_then_resume(tmp_path, disk):
    ref_dir = tmp_path / "ref"
    _write_sequence(ref_dir)
    ref = _files(ref_dir)
    total = sum(len(v) for v in ref.values())
    # every region of the files: inside the header, a frame's PNGs, its journal, poses, GT
    budgets = sorted(set(np.linspace(0, total, 16).astype(int).tolist()))
    failed = 0
    for free in budgets:
        d = tmp_path / f"seq-{free}"
        disk.free = free
        try:
            _write_sequence(d)
        except OSError as exc:
            failed += 1
            assert exc.errno == errno.ENOSPC and str(d) in str(exc.filename), exc
            # nothing looks complete, and each frame a reader exposes is whole
            try:
                r = SequenceReader(d)
            except (OSError, ValueError):
                r = None
            if r is not None:
                assert not r.is_complete()
                for n in range(1, r.num_frames + 1):
                    assert np.array_equal(r.frame(n)["rgb"], _frame(n)[0])
        # space is freed: the resume finishes with the uninterrupted run's bytes
        disk.free = None
        if d.exists() and os.listdir(d):
            _write_sequence(d, resume=True)
        else:
            _write_sequence(d)
        assert _visible(_files(d)) == _visible(ref), free
        assert SequenceReader(d).is_complete()
    assert failed >= len(budgets) - 2  # the largest budgets may suffice


def test_detections_and_tracks_on_a_full_disk(tmp_path, disk):
    m = 3
    dets = {"frame": np.arange(1, m + 1), "box": np.ones((m, 4)), "score": np.ones(m), "mean": np.zeros((m, 3)),
            "cov": np.tile(np.eye(3), (m, 1, 1)), "gt_id": np.arange(m), "fit_ok": np.ones(m, bool),
            "radius": np.ones(m), "clouds": [np.ones((50, 6), np.float32)] * m}
    path = tmp_path / "d.npz"
    disk.free = 200
    with pytest.raises(OSError) as e:
        save_detections(path, dets)
    assert e.value.errno == errno.ENOSPC
    assert os.listdir(tmp_path) == []
    disk.free = 10
    with pytest.raises(OSError):
        write_mot(tmp_path / "t.txt", np.array([[1, 1, 0, 0, 1, 1, 1, -1, -1, -1, 0, 0, 0.0]]))
    assert os.listdir(tmp_path) == []
    disk.free = None
    save_detections(path, dets)
    assert len(load_detections(path)["frame"]) == m


GENERATE = ["sim", "generate", "--preset", "tiny", "--views", "1x2", "--no-progress", "--workers", "1"]


def _strip_timing(files):
    return {k: v for k, v in _visible(files).items() if not k.endswith("summary.json")}


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """An uninterrupted two-frame dataset (no absolute paths inside: comparable anywhere)."""
    from minksort.cli import main

    out = tmp_path_factory.mktemp("ref") / "data"
    assert main(GENERATE + ["--out", str(out)]) == 0
    return _strip_timing(_files(out))


def test_generate_cli_full_disk_is_a_clear_error_and_resume_finishes(tmp_path, disk, capsys, generated):
    from minksort.cli import main

    out = tmp_path / "full"
    disk.free = 60_000  # the header and the first frame fit, the second does not
    assert main(GENERATE + ["--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "minksort sim: error:" in err and "No space left on device" in err and str(out) in err
    r = SequenceReader(out / "plant-0000")
    assert not r.is_complete() and r.num_frames == 1  # the first frame is kept for the resume
    disk.free = None
    assert main(GENERATE + ["--out", str(out), "--resume"]) == 0
    assert _strip_timing(_files(out)) == generated


# --------------------------------------------------------------------------- real filesystems

def _mount_tmpfs(where, size):
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()})")


@pytest.fixture
def small_fs(tmp_path):
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a real small filesystem needs root (the byte-budget tests above cover the logic)")
    where = tmp_path / "fs"
    _mount_tmpfs(where, "56k")  # the header and one frame
    yield where
    subprocess.run(["umount", "-l", str(where)], check=False)


def test_real_full_tmpfs_generate_then_resume_after_growing_it(small_fs, generated, capsys):
    from minksort.cli import main

    out = small_fs / "data"
    assert main(GENERATE + ["--out", str(out)]) == 1
    assert "No space left on device" in capsys.readouterr().err
    try:
        assert not SequenceReader(out / "plant-0000").is_complete()
    except (OSError, ValueError):
        pass  # not even a header fitted
    subprocess.run(["mount", "-o", "remount,size=4m", str(small_fs)], check=True)
    assert main(GENERATE + ["--out", str(out), "--resume"]) == 0
    assert _strip_timing(_files(out)) == generated
    assert [k for k in _files(out) if k not in _visible(_files(out))] == []  # no temporaries left


def test_read_only_folder_is_a_clear_error(tmp_path):
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        cleanup = lambda: ro.chmod(0o755)  # noqa: E731
    else:
        if shutil.which("mount") is None:
            pytest.skip("root ignores chmod; no mount to make a read-only tmpfs")
        ro = tmp_path / "ro"
        _mount_tmpfs(ro, "64k")
        r = subprocess.run(["mount", "-o", "remount,ro", str(ro)], capture_output=True)
        if r.returncode != 0:
            pytest.skip("cannot remount read-only")
        cleanup = lambda: subprocess.run(["umount", "-l", str(ro)], check=False)  # noqa: E731
    try:
        with pytest.raises(OSError) as e:
            atomic_write_json(ro / "x.json", {"a": 1})
        assert e.value.errno in (errno.EACCES, errno.EROFS, errno.EPERM)
        assert str(ro) in str(e.value)
        with pytest.raises(OSError) as e:
            SequenceWriter(ro / "seq", K)
        assert str(ro) in str(e.value)
        assert os.listdir(ro) == []
    finally:
        cleanup()
