"""Rerun logging of a run (``minksort view``): frames, detections, the world model, ground truth
and the run's errors on one timeline. docs/viewer.md describes what is drawn where.

rerun is the optional extra ``viewer`` (``pip install minksort[viewer]``); this package imports
without it and :func:`require_rerun` says what to install. :mod:`.replay` (the run as arrays)
needs no rerun at all.
"""

from __future__ import annotations

__all__ = ["require_rerun", "RERUN_MISSING"]

RERUN_MISSING = ("the viewer needs rerun (rerun-sdk >= 0.23), the optional extra 'viewer': "
                 "pip install 'minksort[viewer]'")


def require_rerun():
    """The ``rerun`` module; ImportError naming the extra when it is not installed."""
    try:
        import rerun
    except ImportError:
        raise ImportError(RERUN_MISSING) from None
    if not hasattr(rerun, "set_time"):  # rr.set_time (one call for every kind of time) came in 0.23
        raise ImportError(f"rerun {getattr(rerun, '__version__', '?')} is too old: {RERUN_MISSING}")
    return rerun
