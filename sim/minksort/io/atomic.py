"""Atomic file writes: the one helper every writer of the package uses.

A file is written to a temporary file in the destination folder, flushed and fsynced, then
renamed over the destination (``os.replace`` is atomic on POSIX and Windows), and the folder
is fsynced so that the rename itself survives a power loss. A reader therefore sees either
the old file or the complete new one, never a partial write, also after a crash of the
machine; on any failure before the rename (including KeyboardInterrupt) the temporary file is
removed and the destination is untouched. (A failure of the folder's fsync after the rename is
an OSError naming the folder; the new file is then already in place, whole, but its name may
not survive a power cut.) Folders created on the way (``make_parents``) have their own names
made durable too, up to the first folder that already existed.

Durability order (docs/reliability.md, "Power loss"): a completeness marker is written with
:func:`atomic_open` only after everything it vouches for is durable (fsynced files, fsynced
folders holding their names), so a marker that survived a crash never vouches for data that
did not.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import IO, Any, Iterator, Union

__all__ = [
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_save_npy",
    "json_bytes",
    "file_digest",
    "fsync_dir",
    "fsync_file",
    "fsync_new_dirs",
    "fsync_paths",
    "make_dirs",
    "named_os_error",
    "remove_temporaries",
    "remove_temporaries_of",
]

PathLike = Union[str, "os.PathLike[str]"]

#: in every temporary's name (``.NAME.tmp-XXXXXXXX.SUFFIX``): what :func:`remove_temporaries`
#: recognises as the leftover of a killed writer
TEMP_MARK = "tmp-"
_TEMP_NAME = re.compile(r"^\..+\." + TEMP_MARK + r"([a-z0-9_]{8}(\.[A-Za-z0-9]+)?|\d+)$")  # Rust's: .NAME.tmp-PID


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "wb", *, make_parents: bool = False,
                suffix: str = ".tmp", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file that replaces ``path`` when the ``with`` block ends normally.

    The data is flushed and fsynced, the temporary renamed over ``path``, then the folder is
    fsynced (and, with ``make_parents``, the parents of the folders this call created). If the
    block raises, or anything fails before the rename, the temporary is removed and ``path``
    is untouched. If the folder's fsync fails after the rename (an I/O error), ``path``
    already holds the complete new file and the OSError names the folder: the rename itself
    may not survive a power cut.

    ``mode`` is ``"wb"`` or ``"w"`` (text; ``kwargs`` such as ``newline`` go to ``open``).
    ``suffix`` is the temporary name's ending (some writers, e.g. matplotlib, pick the format
    from it).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    created = make_dirs(folder) if make_parents else []
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{TEMP_MARK}", suffix=suffix, dir=folder)
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        tmp = None
        fsync_dir(folder)
        fsync_new_dirs(created)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:
            raise named_os_error(exc, path) from exc
        raise


#: errors of ``fsync`` on a folder's descriptor from filesystems or systems that cannot sync a
#: folder that way (EINVAL, ENOTSUP / EOPNOTSUPP; EBADF where only descriptors open for writing
#: can be synced, and a folder cannot be opened for writing): the fsync is then a no-op, there
#: is nothing more this process can do to make the names durable
_DIR_FSYNC_UNSUPPORTED = (errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EBADF)


def fsync_dir(folder: PathLike) -> None:
    """fsync the folder ``folder``: makes the creation, rename or removal of its entries
    durable (POSIX needs this on top of the files' own fsync; a rename that only sits in the
    page cache can be lost in a power cut while the renamed file's data survived).

    A no-op where folders cannot be opened as files (Windows: no ``O_DIRECTORY``) or where
    ``fsync`` on one fails with EINVAL, ENOTSUP / EOPNOTSUPP or EBADF (filesystems and systems
    that cannot sync a folder). Any other error is an OSError naming the folder, also one of
    opening it (EACCES: a folder this process may write into but not read cannot be synced,
    and a durable write there cannot be promised)."""
    flag = getattr(os, "O_DIRECTORY", None)
    if flag is None:
        return
    try:
        fd = os.open(folder, os.O_RDONLY | flag)
    except OSError as exc:
        raise named_os_error(exc, folder) from None
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in _DIR_FSYNC_UNSUPPORTED:
            raise named_os_error(exc, folder) from None
    finally:
        os.close(fd)


def make_dirs(folder: PathLike) -> list:
    """``os.makedirs(folder, exist_ok=True)``; returns the folders it created, outermost first
    (give them to :func:`fsync_new_dirs` once something durable is written inside)."""
    folder = os.path.abspath(os.fspath(folder))
    missing = []
    p = folder
    while not os.path.isdir(p):
        missing.append(p)
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    os.makedirs(folder, exist_ok=True)
    return missing[::-1]


def fsync_new_dirs(created: list) -> None:
    """Make the names of folders :func:`make_dirs` created durable: fsync the parent of each
    (a file's name is only as durable as every folder name on its path)."""
    for parent in sorted({os.path.dirname(d) for d in created}):
        fsync_dir(parent)


def named_os_error(exc: OSError, path: PathLike) -> OSError:
    """``exc`` naming ``path``: a failed write or fsync of an open file (a full disk, an I/O
    error) raises an OSError that names no file, and the message must say which one."""
    if exc.filename is not None:
        return exc
    out = OSError(exc.errno, exc.strerror or str(exc), os.fspath(path))
    return out


#: threads of :func:`fsync_paths`: concurrent fsyncs share the filesystem's journal commits
#: (measured on ext4 here: 800 files of 40 kB in 0.2-0.3 s with 16 threads, 2.2-2.4 s one by one)
FSYNC_THREADS = 16


def fsync_file(path: PathLike) -> None:
    """fsync a file that is already written and closed. It is opened read-only (enough for
    Linux and macOS, and needs no write permission); where ``fsync`` refuses a read-only
    descriptor with EBADF (Windows' ``_commit``), again through one opened for writing.
    Errors are OSErrors naming the file."""
    for flags in (os.O_RDONLY, os.O_WRONLY):
        try:
            fd = os.open(path, flags | getattr(os, "O_BINARY", 0))
        except OSError as exc:
            raise named_os_error(exc, path) from None
        try:
            os.fsync(fd)
            return
        except OSError as exc:
            if exc.errno != errno.EBADF or flags != os.O_RDONLY:
                raise named_os_error(exc, path) from None
        finally:
            os.close(fd)


def fsync_paths(paths: list) -> None:
    """fsync every file (:func:`fsync_file`) or folder (:func:`fsync_dir`) of ``paths``
    (already written and closed), concurrently: on a journaling filesystem one commit then
    serves many of them. Errors are OSErrors naming the path (the first one met is raised,
    after every fsync has ended)."""
    from concurrent.futures import ThreadPoolExecutor

    def one(path):
        if os.path.isdir(path):
            fsync_dir(path)
        else:
            fsync_file(path)

    paths = list(paths)
    if len(paths) <= 1:
        for p in paths:
            one(p)
        return
    with ThreadPoolExecutor(max_workers=min(FSYNC_THREADS, len(paths))) as pool:
        for _ in pool.map(one, paths):
            pass


def atomic_write_bytes(path: PathLike, data: bytes, *, make_parents: bool = False) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb", make_parents=make_parents) as fh:
        fh.write(data)


def atomic_write_text(path: PathLike, text: str, *, make_parents: bool = True) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically (parent folders created)."""
    atomic_write_bytes(path, text.encode(), make_parents=make_parents)


def json_bytes(obj: Any) -> bytes:
    """Deterministic JSON: sorted keys (no output depends on dict insertion order), no NaN
    (the format is JSON), one-space indent, trailing newline."""
    return (json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def atomic_write_json(path: PathLike, obj: Any, *, make_parents: bool = False) -> None:
    """Deterministic (:func:`json_bytes`), atomic JSON write."""
    atomic_write_bytes(path, json_bytes(obj), make_parents=make_parents)


def atomic_save_npy(path: PathLike, array: Any) -> None:
    """``numpy.save`` to ``path`` atomically (parent folders created)."""
    import numpy as np

    with atomic_open(path, "wb", make_parents=True) as fh:
        np.save(fh, array)


def file_digest(path: PathLike) -> str:
    """sha256 of a file's bytes ("" when it does not exist)."""
    path = Path(path)
    if not path.exists():
        return ""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def remove_temporaries(folder: PathLike) -> list:
    """Remove the temporaries a killed :func:`atomic_open` left under ``folder`` (recursively);
    returns their paths. Only for a folder no other writer is using (one whose lock is held):
    a live writer's temporary looks the same."""
    removed = []
    for root, dirs, files in os.walk(folder):
        for name in files:
            if _TEMP_NAME.match(name):
                p = os.path.join(root, name)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(p)
                    removed.append(p)
    return removed


def remove_temporaries_of(*paths: PathLike) -> list:
    """Remove the temporaries a killed writer left beside each of ``paths`` (``.NAME.tmp-...``
    of :func:`atomic_open`, ``.NAME.tmp-PID`` of the Rust checkpoint writer); returns them.
    Only while holding those outputs' lock (a live writer's temporary looks the same)."""
    removed = []
    for path in paths:
        if path is None:
            continue
        folder, name = os.path.split(os.path.abspath(os.fspath(path)))
        prefix = f".{name}.{TEMP_MARK}"
        if not os.path.isdir(folder):
            continue
        for entry in os.listdir(folder):
            if entry.startswith(prefix) and _TEMP_NAME.match(entry):
                p = os.path.join(folder, entry)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(p)
                    removed.append(p)
    return removed
