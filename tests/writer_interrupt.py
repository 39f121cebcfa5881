"""A dataset writer that dies partway through a sequence, for the resume tests."""

import contextlib

from minksort.io.dataset import SequenceWriter


@contextlib.contextmanager
def writer_dies_at_frame(call: int = 4):
    """Inside the block ``SequenceWriter.write_frame`` raises KeyboardInterrupt on its
    ``call``-th call (1-based), as a kill would stop it; the real method is back afterwards."""
    real = SequenceWriter.write_frame
    calls = {"n": 0}

    def dying(self, n, *a, **k):
        calls["n"] += 1
        if calls["n"] == call:
            raise KeyboardInterrupt("killed")
        return real(self, n, *a, **k)

    SequenceWriter.write_frame = dying
    try:
        yield
    finally:
        SequenceWriter.write_frame = real
