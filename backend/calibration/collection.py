"""Choosing calibration points from the eye and marker streams.

Paper 000 sec. II-c: the pupil centres and the marker (end point) positions are recorded
continuously and synchronised; sec. III: 500-1500 points per calibration. The rules here
decide which eye samples become calibration points:

1. both pupils valid (``PupilObs.valid`` and finite coordinates);
2. not within ``blink_margin_s`` (100 ms) of any sample where a pupil was lost: lids
   half-closed around a blink move the detected pupil centre;
3. not a saccade: the faster of the two pupils moves slower than ``saccade_speed_px_s``
   (central difference over the neighbouring samples); catch-up saccades and detector
   jumps (a glint taken for the pupil) fail this;
4. the marker position at the lag-corrected time can be interpolated between two marker
   samples at most ``max_marker_gap_s`` apart;
5. at most one point per ``min_interval_s`` (100 ms): at 120 Hz successive samples carry
   nearly the same information and correlated errors.

``collect_points`` applies them to arrays; ``CalibrationCollector`` applies them to
samples as they arrive and gives the same result (it decides a sample once the eye stream
is ``blink_margin_s`` past it and the marker stream is past its lag-corrected time).

Lag convention (also ``backend.calibration.sync``): the marker stream is ``lag_s`` late,
so the marker position that belongs to the eye sample at time t is the marker stream
interpolated at t + lag_s.
"""

from __future__ import annotations

import bisect
import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from backend.errors import CalibrationError
from backend.types import BinocularSample, MarkerSample

FloatArray = NDArray[np.float64]


class Reason(enum.IntEnum):
    """Why an eye sample did (ACCEPTED) or did not become a calibration point."""

    ACCEPTED = 0
    PUPIL_INVALID = 1
    BLINK_EDGE = 2
    SACCADE = 3
    NO_MARKER = 4
    RATE_LIMIT = 5
    PENDING = 6  # not decided yet (incremental collector only)


@dataclass(frozen=True, slots=True)
class CollectionConfig:
    """Collection rules; see the module docstring. Times [s], speeds [px/s]."""

    min_interval_s: float = 0.1
    blink_margin_s: float = 0.1
    # About 140 deg/s at ~1.8 px/deg (10 px/mm at the eye): smooth pursuit at 10 cm/s is
    # about 13 deg/s (25 px/s); 0.4 px of pupil noise gives one-frame differences of
    # ~70 px/s rms at 120 Hz; saccades peak at hundreds of deg/s. ``adaptive_saccade_threshold_px_s`` derives it
    # from a recording instead when the camera's scale is unknown.
    saccade_speed_px_s: float = 250.0
    max_marker_gap_s: float = 0.1

    def __post_init__(self) -> None:
        if self.min_interval_s < 0 or self.blink_margin_s < 0 or self.max_marker_gap_s <= 0:
            raise CalibrationError("collection intervals must be >= 0 (max_marker_gap_s > 0)")
        if not self.saccade_speed_px_s > 0:
            raise CalibrationError(f"saccade_speed_px_s must be positive, got {self.saccade_speed_px_s}")


@dataclass(frozen=True, slots=True)
class CollectionProgress:
    """Live counts for the progress display. ``rejected`` maps reason name -> count."""

    n_seen: int
    n_accepted: int
    rejected: dict[str, int] = field(default_factory=dict)
    target_points: int | None = None
    last_t_s: float = math.nan

    @property
    def fraction(self) -> float:
        """Accepted share of ``target_points`` in [0, 1] (0 when no target is set)."""
        if not self.target_points:
            return 0.0
        return min(1.0, self.n_accepted / self.target_points)


@dataclass(frozen=True, eq=False)
class CalibrationPoints:
    """Paired calibration points: pupil centres [px] and the marker position [cm]."""

    t_s: FloatArray  # (n,)
    left_xy_px: FloatArray  # (n, 2)
    right_xy_px: FloatArray  # (n, 2)
    target_xyz_cm: FloatArray  # (n, 3)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def subset(self, idx: NDArray[np.intp] | NDArray[np.bool_]) -> CalibrationPoints:
        return CalibrationPoints(
            self.t_s[idx], self.left_xy_px[idx], self.right_xy_px[idx], self.target_xyz_cm[idx]
        )


@dataclass(frozen=True, eq=False)
class CollectionResult:
    points: CalibrationPoints
    progress: CollectionProgress
    reasons: NDArray[np.int8]  # (n_eye,) a ``Reason`` per eye sample


def _progress(reasons: NDArray[np.int8], target_points: int | None, last_t_s: float) -> CollectionProgress:
    counts = np.bincount(reasons.astype(np.int64), minlength=len(Reason))
    rejected = {r.name.lower(): int(counts[r]) for r in Reason if r not in (Reason.ACCEPTED, Reason.PENDING)}
    n_pending = int(counts[Reason.PENDING])
    return CollectionProgress(
        n_seen=int(reasons.shape[0]) - n_pending,
        n_accepted=int(counts[Reason.ACCEPTED]),
        rejected=rejected,
        target_points=target_points,
        last_t_s=last_t_s,
    )


def pupil_speed_px_s(t_s: FloatArray, left_xy_px: FloatArray, right_xy_px: FloatArray) -> FloatArray:
    """Speed [px/s] of the faster pupil: the larger of the backward and forward one-sample
    differences (a one-frame jump such as a glint taken for the pupil shows at its own
    sample, which a central difference would skip). Missing neighbours are skipped; NaN
    where the sample itself or both its neighbours are missing."""
    t = np.asarray(t_s, dtype=np.float64)
    n = t.shape[0]
    if n < 2:
        return np.full(n, np.nan)
    speeds = []
    dt = np.diff(t)
    for p in (np.asarray(left_xy_px, dtype=np.float64), np.asarray(right_xy_px, dtype=np.float64)):
        ok = np.all(np.isfinite(p), axis=1)
        d = p[1:] - p[:-1]
        with np.errstate(invalid="ignore", divide="ignore"):
            step = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) / dt  # (n - 1,)
        step_ok = ok[1:] & ok[:-1] & (dt > 0)
        back = np.full(n, -np.inf)
        fwd = np.full(n, -np.inf)
        back[1:] = np.where(step_ok, step, -np.inf)
        fwd[:-1] = np.where(step_ok, step, -np.inf)
        sp = np.maximum(back, fwd)
        sp[~ok | ~np.isfinite(sp)] = np.nan
        speeds.append(sp)
    both = np.vstack(speeds)
    return np.where(np.all(np.isfinite(both), axis=0), np.max(both, axis=0), np.nan)


def adaptive_saccade_threshold_px_s(
    speed_px_s: FloatArray, k: float = 6.0, floor_px_s: float = 20.0, ceiling_px_s: float = 2000.0
) -> float:
    """A saccade speed threshold from the data: median + k robust sd of the speeds
    (as Engbert & Kliegl's median-based velocity threshold), clamped to [floor, ceiling]."""
    s = np.asarray(speed_px_s, dtype=np.float64)
    s = s[np.isfinite(s)]
    if s.size < 10:
        return float(CollectionConfig().saccade_speed_px_s)
    med = float(np.median(s))
    mad = float(np.median(np.abs(s - med))) * 1.4826
    return float(np.clip(med + k * mad, floor_px_s, ceiling_px_s))


def _sorted_markers(marker_t_s: FloatArray, marker_xyz_cm: FloatArray) -> tuple[FloatArray, FloatArray]:
    t = np.asarray(marker_t_s, dtype=np.float64)
    x = np.asarray(marker_xyz_cm, dtype=np.float64)
    ok = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
    t, x = t[ok], x[ok]
    order = np.argsort(t, kind="stable")
    return t[order], x[order]


def interpolate_markers(
    marker_t_s: FloatArray, marker_xyz_cm: FloatArray, query_t_s: FloatArray, max_gap_s: float
) -> FloatArray:
    """Marker positions (n, k) linearly interpolated at ``query_t_s`` from sorted marker
    samples; NaN where the bracketing samples are missing or more than ``max_gap_s`` apart."""
    q = np.asarray(query_t_s, dtype=np.float64)
    out = np.full((q.shape[0], marker_xyz_cm.shape[1]), np.nan)
    m = marker_t_s.shape[0]
    if m == 0:
        return out
    hi = np.searchsorted(marker_t_s, q, side="left")
    exact = (hi < m) & (marker_t_s[np.minimum(hi, m - 1)] == q)
    lo = hi - 1
    ok = (lo >= 0) & (hi < m)
    lo_c = np.clip(lo, 0, m - 1)
    hi_c = np.clip(hi, 0, m - 1)
    gap = marker_t_s[hi_c] - marker_t_s[lo_c]
    ok &= gap <= max_gap_s
    w = np.zeros_like(q)
    good = ok & (gap > 0)
    w[good] = (q[good] - marker_t_s[lo_c[good]]) / gap[good]
    val = marker_xyz_cm[lo_c] + (marker_xyz_cm[hi_c] - marker_xyz_cm[lo_c]) * w[:, None]
    out[ok] = val[ok]
    out[exact] = marker_xyz_cm[hi_c[exact]]
    return out


def _blink_edge(t_s: FloatArray, invalid_t_s: FloatArray, margin_s: float) -> NDArray[np.bool_]:
    """True where some invalid sample lies within ``margin_s`` (inclusive) of the sample."""
    if invalid_t_s.size == 0:
        return np.zeros(t_s.shape[0], dtype=bool)
    j = np.searchsorted(invalid_t_s, t_s)
    d_next = np.where(j < invalid_t_s.size, invalid_t_s[np.minimum(j, invalid_t_s.size - 1)] - t_s, np.inf)
    d_prev = np.where(j > 0, t_s - invalid_t_s[np.maximum(j - 1, 0)], np.inf)
    return np.minimum(d_next, d_prev) <= margin_s


def _rate_limit(
    t_s: FloatArray, candidate: NDArray[np.bool_], min_interval_s: float, last_t_s: float
) -> tuple[NDArray[np.bool_], float]:
    keep = np.zeros_like(candidate)
    last = last_t_s
    for i in np.flatnonzero(candidate):
        if t_s[i] - last >= min_interval_s - 1e-9:
            keep[i] = True
            last = float(t_s[i])
    return keep, last


def classify_samples(
    t_s: FloatArray,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    marker_t_s: FloatArray,
    marker_xyz_cm: FloatArray,
    config: CollectionConfig,
    lag_s: float,
) -> tuple[NDArray[np.int8], FloatArray]:
    """Reasons (before the rate limit) and paired marker positions for every eye sample."""
    t = np.asarray(t_s, dtype=np.float64)
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    valid = np.all(np.isfinite(left), axis=1) & np.all(np.isfinite(right), axis=1)
    reasons = np.full(t.shape[0], Reason.ACCEPTED, dtype=np.int8)
    edge = _blink_edge(t, t[~valid], config.blink_margin_s)
    speed = pupil_speed_px_s(t, left, right)
    mt, mx = _sorted_markers(marker_t_s, marker_xyz_cm)
    target = interpolate_markers(mt, mx, t + lag_s, config.max_marker_gap_s)
    no_marker = ~np.all(np.isfinite(target), axis=1)
    saccade = ~(speed < config.saccade_speed_px_s)
    reasons[no_marker] = Reason.NO_MARKER
    reasons[saccade] = Reason.SACCADE
    reasons[edge] = Reason.BLINK_EDGE
    reasons[~valid] = Reason.PUPIL_INVALID
    return reasons, target


def collect_points(
    t_s: FloatArray,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    marker_t_s: FloatArray,
    marker_xyz_cm: FloatArray,
    config: CollectionConfig = CollectionConfig(),
    lag_s: float = 0.0,
    target_points: int | None = None,
) -> CollectionResult:
    """Apply the collection rules to whole recordings (eye samples sorted by time, NaN
    pupil coordinates where not detected; marker samples in any order)."""
    t = np.asarray(t_s, dtype=np.float64)
    if (
        t.ndim != 1
        or np.asarray(left_xy_px).shape != (t.size, 2)
        or np.asarray(right_xy_px).shape != (t.size, 2)
    ):
        raise CalibrationError("eye arrays must be t_s (n,), left_xy_px (n, 2), right_xy_px (n, 2)")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise CalibrationError("eye sample times must be strictly increasing")
    reasons, target = classify_samples(t, left_xy_px, right_xy_px, marker_t_s, marker_xyz_cm, config, lag_s)
    keep, _ = _rate_limit(t, reasons == Reason.ACCEPTED, config.min_interval_s, -math.inf)
    reasons[(reasons == Reason.ACCEPTED) & ~keep] = Reason.RATE_LIMIT
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    points = CalibrationPoints(t[keep], left[keep], right[keep], target[keep])
    return CollectionResult(
        points, _progress(reasons, target_points, float(t[-1]) if t.size else math.nan), reasons
    )


def smooth_pupils(
    t_s: FloatArray,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    reasons: NDArray[np.int8],
    half_window_s: float,
) -> tuple[FloatArray, FloatArray]:
    """Pupil coordinates of the accepted samples averaged over a symmetric window of clean
    neighbours (accepted or rate-limited samples, never across a blink or saccade).

    The pupils are the regressor's *inputs*; their frame noise (0.4 px against a vergence
    range of a few px) biases any least-squares fit towards the mean depth (regression
    dilution, var(true) / (var(true) + var(noise))). During pursuit the pupils move
    smoothly, so a symmetric window of +-``half_window_s`` is unbiased for locally linear
    motion and divides the noise variance by the window's length.
    """
    t = np.asarray(t_s, dtype=np.float64)
    clean = (reasons == Reason.ACCEPTED) | (reasons == Reason.RATE_LIMIT)
    acc = np.flatnonzero(reasons == Reason.ACCEPTED)
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    if acc.size == 0 or half_window_s <= 0:
        return left[acc].copy(), right[acc].copy()
    # Runs of consecutive clean samples: each accepted sample averages only within its run.
    n = t.size
    brk = np.flatnonzero(~clean)
    run_start = np.zeros(n, dtype=np.intp)
    run_end = np.full(n, n - 1, dtype=np.intp)
    j = np.searchsorted(brk, acc)
    run_start[acc] = np.where(j > 0, brk[np.maximum(j - 1, 0)] + 1, 0)
    run_end[acc] = np.where(j < brk.size, brk[np.minimum(j, brk.size - 1)] - 1, n - 1)
    lo_t = np.searchsorted(t, t[acc] - half_window_s, side="left")
    hi_t = np.searchsorted(t, t[acc] + half_window_s, side="right") - 1
    k = np.minimum.reduce([acc - np.maximum(lo_t, run_start[acc]), np.minimum(hi_t, run_end[acc]) - acc])
    k = np.maximum(k, 0)
    both = np.hstack([left, right])
    both = np.where(np.isfinite(both), both, 0.0)
    csum = np.vstack([np.zeros((1, 4)), np.cumsum(both, axis=0)])
    mean = (csum[acc + k + 1] - csum[acc - k]) / (2 * k + 1)[:, None]
    return mean[:, :2], mean[:, 2:]


class CalibrationCollector:
    """Incremental ``collect_points``: feed samples as they arrive, read ``progress()``.

    Samples of each stream must arrive in increasing time (``backend.devices`` guarantees
    it). ``finish()`` decides what is still pending and returns the same result that
    ``collect_points`` gives on the whole recordings.
    """

    def __init__(
        self,
        config: CollectionConfig = CollectionConfig(),
        lag_s: float = 0.0,
        target_points: int | None = None,
    ) -> None:
        self.config = config
        self.lag_s = float(lag_s)
        self.target_points = target_points
        self._t: list[float] = []
        self._left: list[tuple[float, float]] = []
        self._right: list[tuple[float, float]] = []
        self._valid: list[bool] = []
        self._invalid_t: list[float] = []
        self._reasons: list[int] = []
        self._targets: list[tuple[float, float, float]] = []
        self._decided = 0
        self._last_accept_t = -math.inf
        self._mt: list[float] = []
        self._mx: list[tuple[float, float, float]] = []
        self._finished = False

    def add_eye(self, samples: Iterable[BinocularSample]) -> None:
        for s in samples:
            if self._t and s.t_s <= self._t[-1]:
                raise CalibrationError(
                    f"eye samples must arrive in increasing time ({s.t_s} after {self._t[-1]})"
                )
            lv = s.left.valid and math.isfinite(s.left.x_px) and math.isfinite(s.left.y_px)
            rv = s.right.valid and math.isfinite(s.right.x_px) and math.isfinite(s.right.y_px)
            self._t.append(s.t_s)
            self._left.append((s.left.x_px, s.left.y_px) if lv else (math.nan, math.nan))
            self._right.append((s.right.x_px, s.right.y_px) if rv else (math.nan, math.nan))
            self._valid.append(lv and rv)
            if not (lv and rv):
                self._invalid_t.append(s.t_s)
            self._reasons.append(int(Reason.PENDING))
            self._targets.append((math.nan, math.nan, math.nan))
        self._decide(final=False)

    def add_marker(self, samples: Iterable[MarkerSample]) -> None:
        for m in samples:
            if not m.valid or not all(math.isfinite(v) for v in m.xyz_cm):
                continue
            if self._mt and m.t_s <= self._mt[-1]:
                raise CalibrationError(
                    f"marker samples must arrive in increasing time ({m.t_s} after {self._mt[-1]})"
                )
            self._mt.append(m.t_s)
            self._mx.append((m.xyz_cm[0], m.xyz_cm[1], m.xyz_cm[2]))
        self._decide(final=False)

    def progress(self) -> CollectionProgress:
        return _progress(
            np.array(self._reasons, dtype=np.int8), self.target_points, self._t[-1] if self._t else math.nan
        )

    def finish(self) -> CollectionResult:
        """Decide the samples still pending (end of both streams) and return everything."""
        self._finished = True
        self._decide(final=True)
        t = np.array(self._t, dtype=np.float64)
        reasons = np.array(self._reasons, dtype=np.int8)
        keep = reasons == Reason.ACCEPTED
        left = np.array(self._left, dtype=np.float64).reshape(-1, 2)
        right = np.array(self._right, dtype=np.float64).reshape(-1, 2)
        target = np.array(self._targets, dtype=np.float64).reshape(-1, 3)
        points = CalibrationPoints(t[keep], left[keep], right[keep], target[keep])
        return CollectionResult(points, self.progress(), reasons)

    # -- internals -------------------------------------------------------------------
    def _decide(self, final: bool) -> None:
        n = len(self._t)
        cfg = self.config
        while self._decided < n:
            i = self._decided
            ti = self._t[i]
            if not final:
                # Every sample within the blink margin after t_i (and the next one, for the
                # speed) must have arrived, and the marker stream must be past t_i + lag.
                if self._t[-1] <= ti + cfg.blink_margin_s or i + 1 >= n:
                    return
                if not self._mt or self._mt[-1] < ti + self.lag_s:
                    return
            self._reasons[i] = self._classify(i)
            self._decided += 1

    def _classify(self, i: int) -> int:
        cfg = self.config
        ti = self._t[i]
        if not self._valid[i]:
            return int(Reason.PUPIL_INVALID)
        j = bisect.bisect_left(self._invalid_t, ti)
        near = math.inf
        if j < len(self._invalid_t):
            near = self._invalid_t[j] - ti
        if j > 0:
            near = min(near, ti - self._invalid_t[j - 1])
        if near <= cfg.blink_margin_s:
            return int(Reason.BLINK_EDGE)
        speed = self._speed(i)
        if not speed < cfg.saccade_speed_px_s:
            return int(Reason.SACCADE)
        target = self._marker_at(ti + self.lag_s)
        if target is None:
            return int(Reason.NO_MARKER)
        if ti - self._last_accept_t < cfg.min_interval_s - 1e-9:
            return int(Reason.RATE_LIMIT)
        self._last_accept_t = ti
        self._targets[i] = target
        return int(Reason.ACCEPTED)

    def _speed(self, i: int) -> float:
        # The scalar twin of ``pupil_speed_px_s`` (same operations, same rounding).
        n = len(self._t)
        speeds = []
        for pts in (self._left, self._right):
            p = pts[i]
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return math.nan
            best = -math.inf
            for j, a, b in ((i - 1, i - 1, i), (i + 1, i, i + 1)):
                if 0 <= j < n and math.isfinite(pts[j][0]) and math.isfinite(pts[j][1]):
                    dt = self._t[b] - self._t[a]
                    if dt > 0:
                        dx = pts[b][0] - pts[a][0]
                        dy = pts[b][1] - pts[a][1]
                        best = max(best, float(np.sqrt(dx * dx + dy * dy)) / dt)
            if not math.isfinite(best):
                return math.nan
            speeds.append(best)
        return max(speeds)

    def _marker_at(self, q: float) -> tuple[float, float, float] | None:
        # The scalar twin of ``interpolate_markers``.
        mt, mx = self._mt, self._mx
        hi = bisect.bisect_left(mt, q)
        if hi < len(mt) and mt[hi] == q:
            return mx[hi]
        lo = hi - 1
        if lo < 0 or hi >= len(mt):
            return None
        gap = mt[hi] - mt[lo]
        if not gap <= self.config.max_marker_gap_s:
            return None
        w = (q - mt[lo]) / gap if gap > 0 else 0.0
        a, b = mx[lo], mx[hi]
        return (a[0] + (b[0] - a[0]) * w, a[1] + (b[1] - a[1]) * w, a[2] + (b[2] - a[2]) * w)
