"""A camera's automatic exposure across the arc: the colour stream darker where the camera looks
towards the sun and brighter where it looks away, as under a greenhouse roof.

An auto-exposing colour camera meters the whole frame. Facing the sun it sees bright sky and lit
roof behind back-lit fruit and shortens its exposure, so the fruit come out darker; facing away it
sees the lit side of the canopy and lengthens it. The bench models that as one gain per view on
the rendered RGB,

    gain = 2 ** (-exposure_ev * cos(theta)),

theta the angle between the camera's optical axis and the direction towards the sun (the scene's
sun light as the view has it), ``exposure_ev`` the stops between facing the sun and the
perpendicular view (``realism.exposure_ev``; 0, the default, is off: the RGB is the renderer's).
The cosine form and any value of ``exposure_ev`` are judgement: no source measured an L515's
exposure over such an arc. The gain is applied after rendering (rounded, clipped to 0..255), so
depth, masks and ground truth never change with it, and the same view gets the same gain.
"""

from __future__ import annotations

import numpy as np

__all__ = ["exposure_gain", "apply_exposure"]


def exposure_gain(camera_axis, light_dir, exposure_ev: float) -> float:
    """The view's RGB gain: ``camera_axis`` the optical axis in the world (any length),
    ``light_dir`` the direction the sun's light travels (from the sun), ``exposure_ev`` >= 0."""
    if not exposure_ev:
        return 1.0
    a = np.asarray(camera_axis, dtype=np.float64)
    to_sun = -np.asarray(light_dir, dtype=np.float64)
    na, ns = np.linalg.norm(a), np.linalg.norm(to_sun)
    if not (na > 0 and ns > 0):
        raise ValueError("exposure_gain needs a non-zero camera axis and light direction")
    cos = float(np.clip(a @ to_sun / (na * ns), -1.0, 1.0))
    return float(2.0 ** (-float(exposure_ev) * cos))


def apply_exposure(rgb: np.ndarray, gain: float) -> np.ndarray:
    """``rgb`` (H, W, 3) uint8 times ``gain``, rounded and clipped; the array itself at gain 1."""
    if gain == 1.0:
        return rgb
    return np.clip(np.rint(rgb.astype(np.float32) * np.float32(gain)), 0, 255).astype(np.uint8)
