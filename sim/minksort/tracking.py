"""The MinkSORT tracker.

:class:`Tracker` is the Rust tracker of the ``minksort`` crate (world model of static
objects, static Kalman filter, Mahalanobis and cosine-gallery costs with hard gates, optimal
assignment), optionally visibility-aware: with ``Tracker(visibility="frustum" | "occlusion")``
a step can be given the frame's :class:`Camera` and objects that should have been seen but were
not lose existence evidence until they leave association. The files it is evaluated from are
written by :mod:`minksort.io.mot`.
"""

from __future__ import annotations

from . import _native

__all__ = ["Tracker", "Camera", "CHI2_95_3DOF"]

#: The chi-square 0.95 quantile with 3 degrees of freedom: the paper's position gate.
CHI2_95_3DOF = _native.CHI2_95_3DOF


#: The MinkSORT / 3D-SORT tracker (Rust, ``minksort._native.Tracker``; see its docstring).
#: Used directly rather than wrapped: a Python method layer would add a measurable share of
#: a step's time.
Tracker = _native.Tracker

#: A frame's camera (Rust, ``minksort._native.Camera``; see its docstring):
#: ``Camera(intrinsics, T_world_camera, depth=None)`` with the dataset's intrinsics dict, the
#: 4 x 4 camera -> world pose and an optional (height, width) z-depth in metres (0 = no return).
Camera = _native.Camera
