"""Image-based visual servo of the bionic eye (paper 002 sec. 4.1-4.2).

The tracking error is defined in the image (eq. 11)::

    e(t) = s(t) - s*

with ``s`` the tracked target's centroid and ``s*`` where it should be: the paper sets
``s* = [0, 0]^T`` in image coordinates centred on the principal point, i.e. the target on the optical
axis, ``(0, 0, z_T)`` in eq. 13. Here pixels keep ``backend.types``' top-left origin, so
``s* = (u0, v0)`` (``PinholeCamera.principal_point_px``) and ``image_error`` subtracts it.

Control law (one step, ``VisualServo.step``):

1. the target's direction: the pixel ``s = s* + e`` unprojected through the camera model (eq. 12,
   with the lens distortion; or the paper's eq. 14 verbatim with ``use_paper_eq14``) and turned into
   the base frame by the eye's current orientation ``R(current_angles)``;
2. the pan and tilt that put the optical axis on it (the angle offsets of eqs. 13-14, composed with
   the current orientation so that they stay exact at any tilt and roll); roll is held (a point
   feature says nothing about torsion);
3. the set-point moves towards that gaze direction exponentially, at rate ``gain_per_s``, with an
   optional feed-forward of the target's own angular velocity (estimated from successive gaze
   directions through a first-order filter) so that a target moving at constant speed is followed
   without a steady lag; the change per step is saturated at ``max_rate_rad_s`` per axis, and the
   result is clamped to the SPM's workspace.

With consistent measurements step 1-2 give the target's direction independently of where the eye
is, so the loop is stable for any gain; camera-model errors (a wrong focal length by a factor
kappa) make it a feedback loop of gain kappa, still stable for kappa < 2. A target lost
(``e_px`` None or NaN) holds the set-point and clears the velocity estimate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.tracking.camera import OPTICAL_FROM_EYE, PinholeCamera, angle_offsets
from backend.tracking.spm import DEFAULT_SPM, SpmParameters, clamp_to_workspace, rotation
from backend.types import EyeAngles


def image_error(camera: PinholeCamera, s_px: Sequence[float]) -> tuple[float, float]:
    """Eq. 11: e = s - s*, with s* the principal point (the target on the optical axis) [px]."""
    return (float(s_px[0]) - camera.u0_px, float(s_px[1]) - camera.v0_px)


def gaze_angles(direction_base: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """The (pan, tilt) whose line of sight R(pan, tilt, roll) e_x points along ``direction_base``
    (any roll): pan = atan2(y, x), tilt = atan2(-z, hypot(x, y)) (positive tilt looks down)."""
    x, y, z = (float(c) for c in direction_base)
    return (math.atan2(y, x), math.atan2(-z, math.hypot(x, y)))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class ServoGains:
    """``gain_per_s``: rate of the exponential approach (1/s; time constant 1/gain).
    ``max_rate_rad_s``: saturation of the set-point's speed per axis. ``velocity_feedforward``: add
    the target's estimated angular velocity, filtered with ``velocity_filter_s``."""

    gain_per_s: float = 6.0
    max_rate_rad_s: float = 4.0
    velocity_feedforward: bool = True
    velocity_filter_s: float = 0.15

    def __post_init__(self) -> None:
        if not (self.gain_per_s > 0 and self.max_rate_rad_s > 0 and self.velocity_filter_s > 0):
            raise ValueError(f"servo gains must be positive, got {self!r}")


class VisualServo:
    """Turns the image error (pixels, eq. 11) into the eye's next orientation set-point.

    Pure: no I/O and no clock; ``step`` is given the time step and the eye's measured angles.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        gains: ServoGains | None = None,
        spm: SpmParameters = DEFAULT_SPM,
        *,
        use_paper_eq14: bool = False,
    ) -> None:
        self.camera = camera
        self.gains = gains or ServoGains()
        self.spm = spm
        self.use_paper_eq14 = use_paper_eq14
        self._setpoint: EyeAngles | None = None
        self._last_gaze: tuple[float, float] | None = None
        self._velocity: tuple[float, float] = (0.0, 0.0)

    def reset(self) -> None:
        self._setpoint = None
        self._last_gaze = None
        self._velocity = (0.0, 0.0)

    @property
    def setpoint(self) -> EyeAngles | None:
        return self._setpoint

    @property
    def target_velocity_rad_s(self) -> tuple[float, float]:
        """The estimated (pan, tilt) rate of the target's direction (0 without feed-forward)."""
        return self._velocity

    def target_gaze(self, e_px: Sequence[float], current_angles: EyeAngles) -> tuple[float, float]:
        """The (pan, tilt) [rad, base frame] that would put the target seen at error ``e_px`` on
        the optical axis (eqs. 12-14)."""
        u = self.camera.u0_px + float(e_px[0])
        v = self.camera.v0_px + float(e_px[1])
        if self.use_paper_eq14:
            off = angle_offsets(self.camera, u, v)
            ray_eye = rotation((off.pan_rad, off.tilt_rad, 0.0))[:, 0]  # eq. 13's direction
        else:
            ray_eye = OPTICAL_FROM_EYE.T @ self.camera.unproject(u, v)
        return gaze_angles(rotation(current_angles) @ ray_eye)

    def step(self, e_px: Sequence[float] | None, dt_s: float, current_angles: EyeAngles) -> EyeAngles:
        """The next set-point for the eye, ``dt_s`` after the previous one (see the module docstring)."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
        current = EyeAngles(*(float(a) for a in current_angles))
        if self._setpoint is None:
            self._setpoint = current
        sp = self._setpoint
        if e_px is None or not all(math.isfinite(float(c)) for c in e_px):
            self._last_gaze = None
            self._velocity = (0.0, 0.0)
            return sp
        g = self.gains
        gaze = self.target_gaze(e_px, current)
        if g.velocity_feedforward and self._last_gaze is not None:
            a = dt_s / (g.velocity_filter_s + dt_s)  # first-order filter of the finite difference
            raw = (_wrap(gaze[0] - self._last_gaze[0]) / dt_s, (gaze[1] - self._last_gaze[1]) / dt_s)
            self._velocity = (
                self._velocity[0] + a * (raw[0] - self._velocity[0]),
                self._velocity[1] + a * (raw[1] - self._velocity[1]),
            )
        self._last_gaze = gaze
        approach = min(1.0, g.gain_per_s * dt_s)  # never beyond the target in one step
        max_step = g.max_rate_rad_s * dt_s
        deltas = []
        for k in range(2):
            d = approach * _wrap(gaze[k] - sp[k]) + self._velocity[k] * dt_s
            deltas.append(float(np.clip(d, -max_step, max_step)))
        wanted = EyeAngles(_wrap(sp.pan_rad + deltas[0]), sp.tilt_rad + deltas[1], sp.roll_rad)
        self._setpoint = clamp_to_workspace(self.spm, wanted)
        return self._setpoint
