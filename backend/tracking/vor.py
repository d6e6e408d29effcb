"""The vestibulo-ocular reflex (VOR) of the bionic eye: paper 002 eq. 15, discretised.

Eq. 15 (after the model of its ref. [34]), per eye axis::

    E(s) = H(s) * (-alpha Tv Tn s^2) / ((s Tv + 1)(s Tn + 1))
         + e(s) * [(lambda s + gamma) + k exp(-l s) / (s Tq)] * Tn / (s Tn + 1)

``H`` is the head's (here: the eye base's) rotation angle, ``E`` the eye's rotation relative to the
base, ``e = -(H + E)`` the retinal slip (the target's angular offset from the line of sight; for a
moving target ``e = T - (H + E)``). The gyro measures ``s H``, so the head path is driven by the
angular velocity: ``G_head(s) = -alpha Tv Tn s / ((s Tv + 1)(s Tn + 1))`` on ``gyro``.
``Tv/(s Tv + 1)``-type factors are the canal's high-pass (``s Tv/(s Tv + 1)``) and the leaky neural
integrator (``Tn/(s Tn + 1)``, ~1/s above 1/Tn): above both corners ``E = -alpha H``, the eye
counter-rotates; a constant gyro bias gives no drift (the DC gain from gyro to E is 0). The retinal
path is a PI-like correction (``lambda``: slip velocity, ``gamma``: slip position) plus the
flocculus' delayed integral ``k exp(-l s) / (s Tq)``.

Parameters. alpha = lambda = gamma = 1 and k = 2.5 are the paper's. It gives no time constants;
the defaults here are engineering choices for a robot base (documented, all adjustable):

- ``tv_s = 6.0`` (the semicircular canal's cupula, ~6 s in man), ``tn_s = 20.0`` (the leaky neural
  integrator, ~20 s): the head path's gain is -0.9985 at 0.5 Hz and -0.9996 at 1 Hz with a phase lead
  of 4 deg and 2 deg, so the gaze keeps 6.9 % / 3.4 % / 0.7 % of the head's motion at 0.5 / 1 / 5 Hz
  (``|1 + E/H|``). Shorter constants wash slow posture changes and gyro bias out sooner but stabilise
  less: with 2 s / 2 s the residual at 0.5 Hz is 31 %. A constant gyro bias never drifts the eye (DC
  gain 0); a bias of 0.01 rad/s deflects it by at most ~0.04 rad, decaying over ~1 min. A sustained
  base turn drives the eye to its workspace limit with any constants (no quick phases here);
- ``tq_s = 5.0``: with the others, the closed retinal loop ``1 + G_retina = 0``, i.e.
  ``Tq Tn (1+lambda) s^2 + Tq (1 + Tn gamma) s + Tn k exp(-l s) = 0``, has its poles at 0.5 rad/s
  with damping 0.52 without delay and 0.51 with l = 50 ms (tested > 0.45); its damping grows as
  ``gamma sqrt(Tq / (8 k))`` for Tn >> 1;
- ``delay_s = 0.05`` (l): the camera's latency, one to two frames at 30-60 fps.

Discretisation: Tustin (bilinear) for the rational parts, recomputed (and cached) for each time step
``dt_s`` (the IMU's rate may jitter). Tustin maps the stable left half-plane onto the unit disc, so
the discrete filter is stable whenever eq. 15 is, with no aliasing of the high-frequency gain; its
frequency warping is (w dt/2)^2 / 3 relative, < 0.3 % up to 5 Hz at 200 Hz. Zero-order hold would
be exact only for piecewise-constant inputs and delays the response by dt/2. The delay
``exp(-l s)`` is a time-stamped history of the retinal error, read at ``t - l`` by linear
interpolation (exact for any l, not only whole samples).

Closing the retinal path through a real camera: its high-frequency gain is ``lambda`` (a direct
feed-through of the slip), so with the slip measured one frame late the loop has a pole near
z = -lambda: lambda = 1 sits on the unit circle at the frame rate (tested: a pole at exactly z = -1,
an undamped oscillation at half the frame rate; lambda = 0.7 is stable). Use lambda <= 0.7 when
this filter closes the loop through the camera, or drive it as a pure feed-forward
(``retinal_error_rad=None``) and add its output to ``VisualServo``'s set-point, as the paper's
Fig. 4 composes them.

Axes. The gyro's base-frame rates (x forward = roll axis, y left = tilt axis, z up = pan axis) are
mapped to the eye's (pan, tilt, roll): exactly through the ZYX Euler rates at the eye's current
orientation when it is given, else (small angles) pan <- omega_z, tilt <- omega_y, roll <- omega_x.
An IMU mounted rotated on the base is corrected with ``imu_to_base``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from backend.types import EyeAngles

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class VorParameters:
    """Eq. 15's gains (the paper's: alpha = lambda = gamma = 1, k = 2.5) and time constants [s]."""

    alpha: float = 1.0
    lambda_: float = 1.0
    gamma: float = 1.0
    k: float = 2.5
    tv_s: float = 6.0
    tn_s: float = 20.0
    tq_s: float = 5.0
    delay_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("tv_s", "tn_s", "tq_s"):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"VorParameters.{name} must be positive seconds, got {getattr(self, name)!r}"
                )
        if not self.delay_s >= 0:
            raise ValueError(f"VorParameters.delay_s must be >= 0 s, got {self.delay_s!r}")
        for name in ("alpha", "lambda_", "gamma", "k"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"VorParameters.{name} must be finite")


DEFAULT_VOR = VorParameters()


def head_path_tf(p: VorParameters) -> tuple[FloatArray, FloatArray]:
    """(num, den) of gyro rate -> E: -alpha Tv Tn s / ((s Tv + 1)(s Tn + 1))   (eq. 15, first term / s)."""
    num = np.array([-p.alpha * p.tv_s * p.tn_s, 0.0])
    den = np.polymul([p.tv_s, 1.0], [p.tn_s, 1.0])
    return num, np.asarray(den, dtype=np.float64)


def retina_path_tf(p: VorParameters) -> tuple[FloatArray, FloatArray]:
    """(num, den) of e -> E without the delayed term: (lambda s + gamma) Tn / (s Tn + 1)."""
    return np.array([p.lambda_ * p.tn_s, p.gamma * p.tn_s]), np.array([p.tn_s, 1.0])


def flocculus_path_tf(p: VorParameters) -> tuple[FloatArray, FloatArray]:
    """(num, den) of the delayed e -> E: k Tn / (s Tq (s Tn + 1))   (times exp(-l s))."""
    return np.array([p.k * p.tn_s]), np.array([p.tq_s * p.tn_s, p.tq_s, 0.0])


def continuous_response(p: VorParameters, freq_hz: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Eq. 15's frequency responses at ``freq_hz``: (E / H, E / e), both complex.

    E / H is the head path on the head *angle* (the gyro path times s)."""
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=np.float64)
    _, g_head = signal.freqs(*head_path_tf(p), worN=w)
    _, g_ret = signal.freqs(*retina_path_tf(p), worN=w)
    _, g_flo = signal.freqs(*flocculus_path_tf(p), worN=w)
    return np.asarray(g_head * 1j * w), np.asarray(g_ret + g_flo * np.exp(-1j * w * p.delay_s))


def _state_space(p: VorParameters) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Continuous (A, B, C, D) with inputs (gyro, e, e delayed) and output E (one axis)."""
    blocks = [
        signal.tf2ss(*head_path_tf(p)),
        signal.tf2ss(*retina_path_tf(p)),
        signal.tf2ss(*flocculus_path_tf(p)),
    ]
    n = sum(b[0].shape[0] for b in blocks)
    a = np.zeros((n, n))
    b = np.zeros((n, 3))
    c = np.zeros((1, n))
    d = np.zeros((1, 3))
    i = 0
    for j, (aj, bj, cj, dj) in enumerate(blocks):
        m = aj.shape[0]
        a[i : i + m, i : i + m] = aj
        b[i : i + m, j] = bj[:, 0]
        c[0, i : i + m] = cj[0]
        d[0, j] = dj[0, 0]
        i += m
    return a, b, c, d


def tustin(
    a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray, dt_s: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Bilinear (Tustin) discretisation of a continuous state-space model."""
    n = a.shape[0]
    m = np.linalg.inv(np.eye(n) - a * dt_s / 2.0)
    ad = m @ (np.eye(n) + a * dt_s / 2.0)
    bd = m @ b * dt_s
    cd = c @ m
    dd = d + c @ m @ b * dt_s / 2.0
    return ad, bd, cd, dd


def gyro_to_eye_axes(
    gyro_rad_s: Sequence[float], eye_angles: EyeAngles | None = None, imu_to_base: ArrayLike | None = None
) -> FloatArray:
    """The base's angular velocity as (pan, tilt, roll) rates [rad/s] of the head angle H.

    With ``eye_angles``, exact: the ZYX Euler rates whose angular velocity is omega,
    omega = pan_dot z + tilt_dot Rz(pan) y + roll_dot Rz(pan) Ry(tilt) x; without, the small-angle
    mapping (omega_z, omega_y, omega_x)."""
    w = np.asarray(gyro_rad_s, dtype=np.float64).reshape(3)
    if imu_to_base is not None:
        w = np.asarray(imu_to_base, dtype=np.float64).reshape(3, 3) @ w
    if eye_angles is None:
        return np.array([w[2], w[1], w[0]])
    pan, tilt = float(eye_angles[0]), float(eye_angles[1])
    cz, sz, cy, sy = math.cos(pan), math.sin(pan), math.cos(tilt), math.sin(tilt)
    basis = np.array([[0.0, -sz, cz * cy], [0.0, cz, sz * cy], [1.0, 0.0, -sy]])  # columns: z, Rz y, Rz Ry x
    if abs(cy) < 1e-6:  # gimbal lock: fall back to the small-angle map
        return np.array([w[2], w[1], w[0]])
    return np.asarray(np.linalg.solve(basis, w), dtype=np.float64)


class VorFilter:
    """Eq. 15 on three independent axes (pan, tilt, roll), stepped at the IMU's rate.

    ``step`` returns the eye's compensation E (relative to the base) [rad]: add it to the eye's
    set-point. Pure: no I/O; time advances by the given ``dt_s``.
    """

    def __init__(
        self,
        params: VorParameters = DEFAULT_VOR,
        *,
        imu_to_base: ArrayLike | None = None,
        history_s: float = 1.0,
    ) -> None:
        self.params = params
        self.imu_to_base = (
            None if imu_to_base is None else np.asarray(imu_to_base, dtype=np.float64).reshape(3, 3)
        )
        self._a, self._b, self._c, self._d = _state_space(params)
        self._cache: dict[float, tuple[FloatArray, FloatArray]] = {}
        self._history_s = max(history_s, 2.0 * params.delay_s + 0.1)
        self.reset()

    def reset(self) -> None:
        """Back to rest: all states zero, the delay line empty (the retinal error taken as 0 before)."""
        self._x = np.zeros((self._a.shape[0], 3))
        self._u_prev = np.zeros((3, 3))
        self._t_s = 0.0
        self._hist_t: list[float] = [0.0]
        self._hist_e: list[FloatArray] = [np.zeros(3)]
        self._last = EyeAngles(0.0, 0.0, 0.0)

    @property
    def output(self) -> EyeAngles:
        """The last compensation returned by ``step``."""
        return self._last

    def discrete(self, dt_s: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The Tustin-discretised (A, B, C, D) for a fixed step ``dt_s`` (inputs gyro, e, e delayed):
        the same transfer function ``step`` realises, for analysis."""
        return tustin(self._a, self._b, self._c, self._d, float(dt_s))

    def _trapezoid(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        key = round(float(dt_s), 12)
        m = self._cache.get(key)
        if m is None:
            if len(self._cache) > 64:
                self._cache.clear()
            n = self._a.shape[0]
            inv = np.linalg.inv(np.eye(n) - self._a * key / 2.0)
            m = (inv @ (np.eye(n) + self._a * key / 2.0), inv @ self._b * (key / 2.0))
            self._cache[key] = m
        return m

    def _delayed(self, t_s: float) -> FloatArray:
        ts, es = self._hist_t, self._hist_e
        i = bisect.bisect_left(ts, t_s)
        if i <= 0:
            return es[0]
        if i >= len(ts):
            return es[-1]
        t0, t1 = ts[i - 1], ts[i]
        f = 0.0 if t1 == t0 else (t_s - t0) / (t1 - t0)
        return np.asarray(es[i - 1] + f * (es[i] - es[i - 1]), dtype=np.float64)

    def step(
        self,
        gyro_rad_s: Sequence[float],
        retinal_error_rad: Sequence[float] | None,
        dt_s: float,
        *,
        eye_angles: EyeAngles | None = None,
    ) -> EyeAngles:
        """Advance by ``dt_s`` with the base's angular velocity ``gyro_rad_s`` (IMU, rad/s about the
        base's x, y, z) and the retinal slip (pan, tilt, roll) [rad] (``angle_offsets`` of the
        target; None or NaN: no visual input, feed-forward only). Returns the compensation E.

        The trapezoidal (Tustin) update acts on the continuous state itself,
        x+ = (I - A dt/2)^-1 [(I + A dt/2) x + B dt/2 (u_prev + u)], y = C x+ + D u, so a varying
        ``dt_s`` needs no state conversion."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
        rate = gyro_to_eye_axes(gyro_rad_s, eye_angles, self.imu_to_base)
        if not np.all(np.isfinite(rate)):
            rate = np.zeros(3)  # a bad IMU sample: no head input this step
        if retinal_error_rad is None:
            e = np.zeros(3)
        else:
            e = np.asarray(retinal_error_rad, dtype=np.float64).reshape(3)
            e = np.where(np.isfinite(e), e, 0.0)
        t = self._t_s + dt_s
        self._hist_t.append(t)
        self._hist_e.append(e)
        if len(self._hist_t) > 64 and self._hist_t[len(self._hist_t) // 2] < t - self._history_s:
            half = len(self._hist_t) // 2
            del self._hist_t[:half], self._hist_e[:half]
        e_delayed = self._delayed(t - self.params.delay_s)
        p, q = self._trapezoid(dt_s)
        u = np.stack([rate, e, e_delayed])  # (3 inputs, 3 axes)
        self._x = p @ self._x + q @ (self._u_prev + u)
        self._u_prev = u
        y = self._c @ self._x + self._d @ u
        self._t_s = t
        self._last = EyeAngles(float(y[0, 0]), float(y[0, 1]), float(y[0, 2]))
        return self._last
