"""Head drift measured by the corneal reflections (glints), taken out of the pupil positions.

Pupil centres alone from cameras fixed in the room cannot tell a head movement from an eye
rotation: 0.1 mm of head translation moves both pupils by about 1 px, which a pupil-only
calibration reads as about half a degree of gaze (STACK-NOTES; paper 000, sec. V names it as
the system's limit). The camera's IR LED is mirrored by the cornea, and that glint moves with
the head as the pupil does, but only about half as much with an eye rotation (the corneal
centre lies 5.3 mm in front of the eye's rotation centre, the pupil 10.5 mm). So, per eye and
to first order in a small translation ``h`` of the head:

    pupil P = p(gaze) + h,   glint G = g(gaze) + h,   P - G = p(gaze) - g(gaze)

The pupil-glint vector P - G (the classic PCCR feature of Merchant, Morrissette & Porterfield
1974, IEEE TBME 21:309; Guestrin & Eizenman 2006, IEEE TBME 53:1124) fixes the gaze, and with
it g(gaze), so ``G - g(P - G)`` measures the head shift ``h``. ``g`` is learnt at calibration
as a quadratic in P - G per eye (least squares over every frame with both features; the head
drift during the calibration averages out of it, being unrelated to where the marker was).

Why not feed P - G to the gaze model directly: P - G carries about half the pupil's signal
for an eye rotation and the noise of both features, so its gaze estimate is about twice as
noisy (measured on 3 simulated participants: 1.71 cm with drift, 1.26 cm without, against
1.80 and 0.45 cm for pupils alone; BENCHMARKS.md). The head moves slowly in a chin rest
(drift over tens of seconds) while the noise is white per frame, so the per-frame head shift
is smoothed over ``time_constant_s`` (a causal exponential average, the same live and in
files) and only that is taken out of the pupils; the gaze model keeps the pupils' precision.

Frames without a glint, and frames whose pupil-glint vector lies outside what the calibration
saw (where the quadratic would extrapolate), keep the last head estimate; before the first
usable frame it is zero (the head where it was, on average, during the calibration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.errors import CalibrationError

FloatArray = NDArray[np.float64]

# Smoothing of the per-frame head shift [s]. Long against the frame noise (120 Hz: ~240
# frames averaged), short against a chin-rest drift (tens of seconds), so the estimate lags
# a drifting head by a small fraction of its movement. A design choice from those two scales.
DEFAULT_TIME_CONSTANT_S = 1.0
# Frames with both features needed per eye to learn g (6 coefficients per coordinate).
MIN_GLINT_FRAMES = 50
# Widening of the calibrated box of pupil-glint vectors, per side, as a share of its size.
_BOX_MARGIN = 0.05


def _basis(v: FloatArray) -> FloatArray:
    """Quadratic basis of pupil-glint vectors (n, 2) -> (n, 6)."""
    x, y = v[:, 0], v[:, 1]
    return np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])


def _both(p: FloatArray, g: FloatArray) -> NDArray[np.bool_]:
    return np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(g), axis=1)


@dataclass(frozen=True, eq=False)
class GlintHeadCorrection:
    """The learnt glint position per eye as a function of the pupil-glint vector, and the
    smoothing of the head shift it measures."""

    coef_left: FloatArray  # (6, 2): basis(P - G) @ coef = expected glint [px]
    coef_right: FloatArray  # (6, 2)
    # Per eye, the box of pupil-glint vectors the calibration saw, widened by _BOX_MARGIN of
    # its size per side ((2, 2): rows min, max; columns x, y). Outside it the quadratic is an
    # extrapolation: such a frame says nothing reliable about the head and is not used.
    box_left: FloatArray
    box_right: FloatArray
    time_constant_s: float = DEFAULT_TIME_CONSTANT_S

    def __post_init__(self) -> None:
        for name, shape in (("coef_left", (6, 2)), ("coef_right", (6, 2)), ("box_left", (2, 2)), ("box_right", (2, 2))):
            a = np.asarray(getattr(self, name))
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise CalibrationError(
                    f"the glint correction's {name} must be {shape[0]} x {shape[1]} finite numbers; fit a new calibration"
                )
        if not self.time_constant_s > 0:
            raise CalibrationError(f"the glint correction's time constant must be > 0 s, got {self.time_constant_s}")

    @staticmethod
    def fit(
        left_xy_px: FloatArray,
        right_xy_px: FloatArray,
        left_cr_px: FloatArray,
        right_cr_px: FloatArray,
        time_constant_s: float = DEFAULT_TIME_CONSTANT_S,
    ) -> GlintHeadCorrection:
        coefs, boxes = [], []
        for eye, p, g in (("left", left_xy_px, left_cr_px), ("right", right_xy_px, right_cr_px)):
            p = np.asarray(p, dtype=np.float64)
            g = np.asarray(g, dtype=np.float64)
            ok = _both(p, g)
            if ok.sum() < MIN_GLINT_FRAMES:
                raise CalibrationError(
                    f"only {int(ok.sum())} frames have both the {eye} pupil and its glint (need "
                    f"{MIN_GLINT_FRAMES}); check the {eye} eye camera's LED, or calibrate on pupils alone"
                )
            v = p[ok] - g[ok]
            coef, *_ = np.linalg.lstsq(_basis(v), g[ok], rcond=None)
            coefs.append(np.asarray(coef, dtype=np.float64))
            lo, hi = v.min(axis=0), v.max(axis=0)
            pad = _BOX_MARGIN * (hi - lo)
            boxes.append(np.vstack([lo - pad, hi + pad]))
        return GlintHeadCorrection(coefs[0], coefs[1], boxes[0], boxes[1], time_constant_s)

    def head_shift_px(self, eye: int, pupil: FloatArray, glint: FloatArray) -> FloatArray:
        """Per-frame head shift [px] (n, 2) seen by one eye's camera (0 left, 1 right); NaN rows
        where either feature is missing or the pupil-glint vector is outside the calibrated box."""
        coef = self.coef_left if eye == 0 else self.coef_right
        box = self.box_left if eye == 0 else self.box_right
        v = pupil - glint
        h = np.asarray(glint - _basis(v) @ coef, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            outside = np.any((v < box[0]) | (v > box[1]), axis=1)
        h[outside] = np.nan
        return h

    def correct(
        self,
        t_s: FloatArray,
        left_xy_px: FloatArray,
        right_xy_px: FloatArray,
        left_cr_px: FloatArray,
        right_cr_px: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Both eyes' pupils with the smoothed head shift taken out, frame by frame in time
        order, as the live path does (``LiveGlintCorrection``)."""
        t = np.asarray(t_s, dtype=np.float64)
        if t.size > 1 and np.any(np.diff(t) < 0):
            raise CalibrationError("the rows must be in time order (t_s increasing) for the glint correction")
        out = []
        for eye, p, g in ((0, left_xy_px, left_cr_px), (1, right_xy_px, right_cr_px)):
            p = np.asarray(p, dtype=np.float64)
            h = self.head_shift_px(eye, p, np.asarray(g, dtype=np.float64))
            smooth = _causal_average(t, h, self.time_constant_s)
            out.append(p - smooth)
        return out[0], out[1]

    def live(self) -> LiveGlintCorrection:
        return LiveGlintCorrection(self)

    def to_arrays(self) -> dict[str, FloatArray]:
        return {
            "cr_coef_left": self.coef_left,
            "cr_coef_right": self.coef_right,
            "cr_box_left": self.box_left,
            "cr_box_right": self.box_right,
        }


def _causal_average(t: FloatArray, h: FloatArray, tau_s: float) -> FloatArray:
    """Exponential average of the finite rows of ``h`` with time constant ``tau_s``; each row
    gets the average up to and including itself (rows before the first finite one: zero)."""
    out = np.zeros_like(h)
    state: FloatArray | None = None
    t_last = 0.0
    for i in range(h.shape[0]):
        row = h[i]
        if np.all(np.isfinite(row)):
            if state is None:
                state = row.copy()
            else:
                a = 1.0 - math.exp(-max(t[i] - t_last, 0.0) / tau_s)
                state = state + a * (row - state)
            t_last = float(t[i])
        if state is not None:
            out[i] = state
    return out


# Time going back by more than this [s] is a new recording: the head estimate starts afresh.
_RESTART_S = 1.0


class LiveGlintCorrection:
    """The same correction one frame at a time (the live gaze path; not thread-safe: one per
    gaze stream). Time going back (a new recording) starts it afresh; a frame a little older
    than the last (a late frame) is used without moving the clock back."""

    def __init__(self, correction: GlintHeadCorrection) -> None:
        self.correction = correction
        # Plain floats: a dozen multiply-adds per eye and frame, cheaper than NumPy calls.
        self._coef = tuple(
            (tuple(float(v) for v in c[:, 0]), tuple(float(v) for v in c[:, 1]))
            for c in (correction.coef_left, correction.coef_right)
        )
        self._box = tuple(
            (float(b[0, 0]), float(b[1, 0]), float(b[0, 1]), float(b[1, 1]))
            for b in (correction.box_left, correction.box_right)
        )
        self._state: list[tuple[float, float] | None] = [None, None]
        self._t_last: list[float] = [0.0, 0.0]

    def reset(self) -> None:
        self._state = [None, None]

    def shift(self, eye: int, t_s: float, px: float, py: float, gx: float, gy: float) -> tuple[float, float]:
        """Update one eye's head estimate with this frame (if its glint is there) and return it."""
        state = self._state[eye]
        if not (math.isfinite(gx) and math.isfinite(gy) and math.isfinite(px) and math.isfinite(py)):
            # No glint (or a summary frame, such as a fixation's centroid): the last estimate holds.
            return state if state is not None else (0.0, 0.0)
        if state is not None and t_s < self._t_last[eye] - _RESTART_S:
            self.reset()  # time went back: a new recording
            state = None
        cx, cy = self._coef[eye]
        vx, vy = px - gx, py - gy
        x0, x1, y0, y1 = self._box[eye]
        if not (x0 <= vx <= x1 and y0 <= vy <= y1):
            return state if state is not None else (0.0, 0.0)  # beyond what was calibrated
        xx, xy, yy = vx * vx, vx * vy, vy * vy
        hx = gx - (cx[0] + cx[1] * vx + cx[2] * vy + cx[3] * xx + cx[4] * xy + cx[5] * yy)
        hy = gy - (cy[0] + cy[1] * vx + cy[2] * vy + cy[3] * xx + cy[4] * xy + cy[5] * yy)
        if state is None:
            state = (hx, hy)
            self._t_last[eye] = t_s
        else:
            # A late frame (older than the last) gets no weight: the average is causal.
            a = 1.0 - math.exp(-max(t_s - self._t_last[eye], 0.0) / self.correction.time_constant_s)
            state = (state[0] + a * (hx - state[0]), state[1] + a * (hy - state[1]))
            self._t_last[eye] = max(t_s, self._t_last[eye])
        self._state[eye] = state
        return state

    @property
    def head_shift_px(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The current (left, right) head estimates [px] (for the live page)."""
        return (self._state[0] or (0.0, 0.0), self._state[1] or (0.0, 0.0))
