"""Eye-movement event detection: per-sample labels, offline and online, identical.

Methods (``Method``):
  ``best``  pursuit-aware: saccades by a peak and an on/offset threshold, post-saccadic
            oscillations, and smooth pursuit told from fixation by a line fit over a
            window (``kernels.best_push``). The default.
  ``ivt``   paper 001 sec. II-A: point-to-point velocity, fixation < 100 deg/s,
            saccade > 300 deg/s, the band between keeps the previous state.
  ``idt``   dispersion threshold (Salvucci & Goldberg 2000, ETRA: 1 deg over 100 ms).
  ``dwell`` paper 000: spread <= 15 px for >= 250 ms (the per-axis range, as its
            pupil-dispersion fixation rule; 1 deg when the input is in angles).

Units: ``Units.screen(...)`` converts screen pixels to degrees of visual angle (flat
screen, eye on its centre normal); ``Units.degrees()`` takes x, y as angles already
(e.g. azimuth/elevation of 3-D gaze directions, ``directions_to_angles``); ``Units.pixels()``
when no geometry is known: then every threshold in "deg" is read as the same number of
pixels, which ``Units.note`` says.

``label_samples`` (offline) and ``StreamingDetector`` (online) run the same compiled
state machine, so they give the same labels sample for sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.errors import InputDataError
from backend.gaze import kernels as K

Method = Literal["best", "ivt", "idt", "dwell"]
METHODS: tuple[Method, ...] = ("best", "ivt", "idt", "dwell")


@dataclass(frozen=True)
class Units:
    """How x, y map to degrees of visual angle."""

    kind: Literal["deg", "screen", "px"]
    screen_px: tuple[float, float] = (0.0, 0.0)
    screen_cm: tuple[float, float] = (0.0, 0.0)
    distance_cm: float = 0.0

    @staticmethod
    def degrees() -> Units:
        return Units("deg")

    @staticmethod
    def pixels() -> Units:
        return Units("px")

    @staticmethod
    def screen(screen_px: tuple[float, float], screen_cm: tuple[float, float], distance_cm: float) -> Units:
        values = (*screen_px, *screen_cm, distance_cm)
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise InputDataError(
                f"screen geometry must be positive numbers, got {screen_px} px, {screen_cm} cm, "
                f"distance {distance_cm} cm"
            )
        return Units("screen", screen_px, screen_cm, distance_cm)

    @property
    def note(self) -> str | None:
        """What a user should be told about the units, or None when they are degrees."""
        if self.kind == "px":
            return (
                "no screen geometry given: velocities and dispersions are in pixels, and the "
                "deg and deg/s thresholds are applied as px and px/s; give the screen size and "
                "viewing distance (or angles) for results in degrees"
            )
        return None

    def deg_per_unit_at_centre(self) -> float:
        if self.kind != "screen":
            return 1.0
        px_cm = self.screen_cm[0] / self.screen_px[0]
        return math.degrees(math.atan(px_cm / self.distance_cm))


@dataclass(frozen=True)
class BestParams:
    velocity_window_ms: float = 12.0  # Savitzky-Golay derivative span (NH 2010 use ~20 ms at 1250 Hz)
    saccade_onset_deg_s: float = 30.0  # on/offset; the EyeLink parser's 30 deg/s
    saccade_peak_deg_s: float = 80.0  # must be reached ...
    saccade_peak_within_ms: float = 50.0  # ... this soon after onset (peaks come early in a saccade)
    saccade_min_ms: float = 10.0  # Nystrom & Holmqvist 2010: shortest saccade 10 ms
    saccade_max_ms: float = 150.0  # main sequence: ~ 2.2 ms/deg + 21 ms, so 150 ms is a 60 deg saccade
    pso_window_ms: float = 40.0  # NH 2010: glissades within 40 ms of the offset
    pso_deg_s: float = 20.0
    pursuit_window_ms: float = 400.0  # line fit span, clipped to the intersaccadic interval
    pursuit_deg_s: float = 2.5  # fixational drift is ~ 0.1-1 deg/s (Martinez-Conde 2004); pursuit >= 2 deg/s
    pursuit_r2: float = 0.85  # share of positional variance the line explains
    pursuit_fast_deg_s: float = 10.0  # this fast between saccades is pursuit whatever the fit
    pursuit_min_ms: float = 60.0
    fixation_min_ms: float = 60.0  # shorter fixations between pursuits join them
    blink_min_ms: float = 30.0  # shorter data loss is UNKNOWN, not a blink
    blink_pad_ms: float = 20.0  # lid motion each side of the loss
    adaptive: bool = False  # noise-adaptive onset and peak thresholds (Nystrom & Holmqvist 2010)


@dataclass(frozen=True)
class IvtParams:
    fixation_below_deg_s: float = 100.0  # paper 001 sec. II-A
    saccade_above_deg_s: float = 300.0  # paper 001 sec. II-A
    fixation_min_ms: float = 100.0  # Salvucci & Goldberg 2000: fixations under 100 ms dropped
    saccade_min_ms: float = 10.0  # Nystrom & Holmqvist 2010
    blink_min_ms: float = 30.0
    blink_pad_ms: float = 20.0
    adaptive: bool = False  # fixation below mean + 3 sd of the noise, saccade above mean + 6 sd


@dataclass(frozen=True)
class IdtParams:
    dispersion_deg: float = 1.0  # Salvucci & Goldberg 2000: (max-min x) + (max-min y)
    window_ms: float = 100.0
    blink_min_ms: float = 30.0
    blink_pad_ms: float = 20.0


@dataclass(frozen=True)
class DwellParams:
    # Paper 000: 15 px per axis, in eye-camera pixels. None: 15 for pixel input, 1 deg for
    # angles (a 15 px pupil spread is about 1.5-3 deg of eye rotation at GT3D's scale).
    spread: float | None = None
    dwell_ms: float = 250.0  # paper 000: 250 ms
    blink_min_ms: float = 30.0
    blink_pad_ms: float = 20.0

    def spread_for(self, units: Units) -> float:
        if self.spread is not None:
            return self.spread
        return 15.0 if units.kind == "px" else 1.0


Params = BestParams | IvtParams | IdtParams | DwellParams
_DEFAULTS: dict[str, type[Params]] = {
    "best": BestParams,
    "ivt": IvtParams,
    "idt": IdtParams,
    "dwell": DwellParams,
}


def default_params(method: Method) -> Params:
    return _DEFAULTS[method]()


@dataclass(frozen=True)
class DetectorConfig:
    """Everything a kernel needs: method, sample rate, units and parameters."""

    method: Method
    rate_hz: float
    units: Units = field(default_factory=Units.degrees)
    params: Params | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputDataError(f"unknown method {self.method!r}: choose one of {', '.join(METHODS)}")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 10_000.0):
            raise InputDataError(f"sample rate must be 1-10000 Hz, got {self.rate_hz}")
        if self.params is not None and not isinstance(self.params, _DEFAULTS[self.method]):
            raise InputDataError(f"{type(self.params).__name__} does not belong to method {self.method!r}")
        p = self.resolved_params
        for f in fields(p):
            v = getattr(p, f.name)
            if v is None:
                continue
            if not (math.isfinite(v) and v >= 0):
                raise InputDataError(f"parameter {f.name} must be a non-negative number, got {v}")

    @property
    def resolved_params(self) -> Params:
        return self.params if self.params is not None else default_params(self.method)

    def samples(self, ms: float, at_least: int = 1) -> int:
        return max(at_least, int(round(ms * 1e-3 * self.rate_hz)))

    def kernel_params(self) -> NDArray[np.float64]:
        par = np.zeros(K.N_PAR)
        u = self.units
        if u.kind == "screen":
            par[K.P_GEOMETRY] = 1.0
            par[K.P_SCREEN_W_PX], par[K.P_SCREEN_H_PX] = u.screen_px
            par[K.P_SCREEN_W_CM], par[K.P_SCREEN_H_CM] = u.screen_cm
            par[K.P_DISTANCE_CM] = u.distance_cm
        p = self.resolved_params
        par[K.P_BLINK_MIN] = self.samples(p.blink_min_ms)
        par[K.P_BLINK_PAD] = self.samples(p.blink_pad_ms, at_least=0)
        par[K.P_ADAPT_BLOCK] = self.samples(100.0)
        par[K.P_ADAPT_WINDOW] = self.samples(2000.0, at_least=50)
        if isinstance(p, BestParams):
            par[K.P_VEL_HALF] = self.samples(p.velocity_window_ms / 2)
            par[K.P_SAC_LOW] = p.saccade_onset_deg_s
            par[K.P_SAC_HIGH] = p.saccade_peak_deg_s
            par[K.P_SAC_ONSET_MAX] = self.samples(p.saccade_peak_within_ms)
            par[K.P_SAC_MIN] = self.samples(p.saccade_min_ms)
            par[K.P_SAC_MAX] = self.samples(p.saccade_max_ms)
            par[K.P_PSO_WINDOW] = self.samples(p.pso_window_ms, at_least=0)
            par[K.P_PSO_LOW] = p.pso_deg_s
            par[K.P_PURS_HALF] = self.samples(p.pursuit_window_ms / 2)
            par[K.P_PURS_SPEED] = p.pursuit_deg_s
            par[K.P_PURS_R2] = p.pursuit_r2
            par[K.P_PURS_FAST] = p.pursuit_fast_deg_s
            par[K.P_PURS_MIN] = self.samples(p.pursuit_min_ms)
            par[K.P_FIX_MIN] = self.samples(p.fixation_min_ms)
            par[K.P_ADAPT] = 1.0 if p.adaptive else 0.0
            if p.saccade_peak_deg_s < p.saccade_onset_deg_s:
                raise InputDataError("saccade_peak_deg_s must be at least saccade_onset_deg_s")
        elif isinstance(p, IvtParams):
            par[K.P_VEL_HALF] = 0  # point to point, as paper 001
            par[K.P_IVT_FIX_BELOW] = p.fixation_below_deg_s
            par[K.P_IVT_SAC_ABOVE] = p.saccade_above_deg_s
            par[K.P_SAC_LOW] = p.fixation_below_deg_s  # the thresholds in force start here
            par[K.P_SAC_HIGH] = p.saccade_above_deg_s
            par[K.P_IVT_FIX_MIN] = self.samples(p.fixation_min_ms)
            par[K.P_IVT_SAC_MIN] = self.samples(p.saccade_min_ms)
            par[K.P_ADAPT] = 1.0 if p.adaptive else 0.0
            if p.saccade_above_deg_s < p.fixation_below_deg_s:
                raise InputDataError("saccade_above_deg_s must be at least fixation_below_deg_s")
        elif isinstance(p, IdtParams):
            par[K.P_IDT_WINDOW] = self.samples(p.window_ms)
            par[K.P_IDT_DISPERSION] = p.dispersion_deg
            par[K.P_IDT_RANGE_METRIC] = 0.0
        else:
            par[K.P_IDT_WINDOW] = self.samples(p.dwell_ms)
            par[K.P_IDT_DISPERSION] = p.spread_for(u)
            par[K.P_IDT_RANGE_METRIC] = 1.0
        return par

    def max_delay_samples(self, par: NDArray[np.float64]) -> int:
        """An upper bound on how many samples a label can lag the newest sample: the
        stages' look-aheads added up (the stages of other methods contribute zeros)."""
        lag = (
            par[K.P_VEL_HALF]
            + par[K.P_BLINK_MIN]
            + par[K.P_BLINK_PAD]
            + par[K.P_SAC_MAX]
            + par[K.P_PSO_WINDOW]
            + par[K.P_PURS_HALF]
            + par[K.P_PURS_MIN]
            + par[K.P_FIX_MIN]
            + par[K.P_IVT_FIX_MIN]
            + par[K.P_IVT_SAC_MIN]
            + par[K.P_IDT_WINDOW]
        )
        return int(lag) + 2

    def ring_size(self, par: NDArray[np.float64]) -> int:
        """A power of two well above the longest look-ahead and the adaptive window."""
        need = 4 * self.max_delay_samples(par) + (par[K.P_ADAPT_WINDOW] if par[K.P_ADAPT] > 0 else 0)
        ring = 1024
        while ring < need:
            ring *= 2
        return ring


def directions_to_angles(
    directions: ArrayLike,
    forward: tuple[float, float, float] = (0.0, -1.0, 0.0),
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Azimuth and elevation [deg] of 3-D gaze directions (n, 3), e.g. from the cyclopean
    eye to the calibrated 3-D gaze point, for ``Units.degrees()``. The defaults are the
    world frame's: the participant faces -y, z is up; azimuth is positive to the
    participant's right. Zero-length directions give NaN (treat as data loss)."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(forward, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    if abs(float(np.dot(f, u))) > 1e-9 or np.linalg.norm(f) == 0 or np.linalg.norm(u) == 0:
        raise InputDataError("forward and up must be non-zero and perpendicular")
    f = f / np.linalg.norm(f)
    u = u / np.linalg.norm(u)
    right = np.cross(f, u)
    a = d @ f
    b = d @ right
    c = d @ u
    with np.errstate(invalid="ignore"):
        zero = np.linalg.norm(d, axis=1) == 0
        az = np.where(zero, np.nan, np.degrees(np.arctan2(b, a)))
        el = np.where(zero, np.nan, np.degrees(np.arctan2(c, np.hypot(a, b))))
    return az, el


_PUSH_ID = {"best": 0, "ivt": 1, "idt": 2, "dwell": 2}


def _as_inputs(
    t_s: ArrayLike, x: ArrayLike, y: ArrayLike, valid: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    t = np.ascontiguousarray(t_s, dtype=np.float64)
    xa = np.ascontiguousarray(x, dtype=np.float64)
    ya = np.ascontiguousarray(y, dtype=np.float64)
    if not (t.ndim == xa.ndim == ya.ndim == 1 and len(t) == len(xa) == len(ya)):
        raise InputDataError("t, x and y must be 1-D arrays of one length")
    v = np.ones(len(t), dtype=np.bool_) if valid is None else np.ascontiguousarray(valid, dtype=np.bool_)
    if v.shape != t.shape:
        raise InputDataError("valid must have the length of t")
    if not np.all(np.isfinite(t)):
        raise InputDataError("time stamps must be finite numbers")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise InputDataError(f"time stamps must increase: sample {i + 1} is not after sample {i}")
    return t, xa, ya, v


def label_samples(
    config: DetectorConfig, t_s: ArrayLike, x: ArrayLike, y: ArrayLike, valid: ArrayLike | None = None
) -> NDArray[np.int8]:
    """One ``EventLabel`` code per sample (offline). ``valid`` False or a non-finite x/y
    marks data loss."""
    t, xa, ya, v = _as_inputs(t_s, x, y, valid)
    out = np.zeros(len(t), dtype=np.int8)
    if len(t) == 0:
        return out
    par = config.kernel_params()
    fs, ist, fb, ib = K.new_state(par, config.ring_size(par))
    K.run_offline(_PUSH_ID[config.method], par, fs, ist, fb, ib, t, xa, ya, v, out)
    return out


class StreamingDetector:
    """Online twin of ``label_samples``: push samples one at a time; each push returns the
    (index, label) pairs that became final (labels arrive in order, after a bounded delay
    that ``max_delay_samples`` states)."""

    def __init__(self, config: DetectorConfig) -> None:
        self.config = config
        self._par = config.kernel_params()
        self._ring = config.ring_size(self._par)
        self._max_delay = config.max_delay_samples(self._par)
        self._fs, self._ist, self._fb, self._ib = K.new_state(self._par, self._ring)
        self._push = (K.best_push, K.ivt_push, K.idt_push)[_PUSH_ID[config.method]]
        self._copied = 0
        self._last_t = -math.inf
        self._finished = False

    @property
    def max_delay_samples(self) -> int:
        """Labels arrive at most this many samples after their sample was pushed."""
        return self._max_delay

    @property
    def dwell_progress(self) -> float:
        """idt/dwell: the share of the window held since the last break (0..1), a live
        hint for a progress display; 0 for the other methods."""
        if self.config.method not in ("idt", "dwell"):
            return 0.0
        if self._ist[K.IS_D_FIX] == 1:
            return 1.0
        window = self._par[K.P_IDT_WINDOW]
        return float(min(1.0, (self._ist[K.IS_N] - self._ist[K.IS_D_START]) / window))

    @property
    def n_pushed(self) -> int:
        return int(self._ist[K.IS_N])

    def push(self, t_s: float, x: float, y: float, valid: bool = True) -> list[tuple[int, int]]:
        if self._finished:
            raise RuntimeError("push after finish(): start a new detector")
        if not (math.isfinite(t_s) and t_s > self._last_t):
            raise InputDataError(f"time stamps must be finite and increase: got {t_s} after {self._last_t}")
        self._last_t = t_s
        # Python floats and bool, whatever came in: one compiled signature, no recompiling.
        done = self._push(
            self._par,
            self._fs,
            self._ist,
            self._fb,
            self._ib,
            float(t_s),
            float(x),
            float(y),
            bool(valid),
            False,
        )
        return self._take(done)

    def finish(self) -> list[tuple[int, int]]:
        """End of the recording: decide every label still pending."""
        if self._finished:
            return []
        self._finished = True
        done = self._push(self._par, self._fs, self._ist, self._fb, self._ib, 0.0, 0.0, 0.0, False, True)
        return self._take(done)

    def _take(self, done: int) -> list[tuple[int, int]]:
        if done == self._copied:
            return []
        mask = self._ring - 1
        row = self._ib[K.IB_LABEL]
        out = [(i, int(row[i & mask])) for i in range(self._copied, done)]
        self._copied = done
        return out


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel now, so the first live sample
    does not wait seconds for it. The console calls this in a background thread."""
    t = np.arange(8) / 100.0
    z = np.zeros(8)
    for method in METHODS:
        config = DetectorConfig(method, 100.0)
        label_samples(config, t, z, z)
        det = StreamingDetector(config)
        for i in range(8):
            det.push(float(t[i]), 0.0, 0.0, True)
        det.finish()
