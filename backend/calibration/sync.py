"""Estimating the lag between the eye and the marker streams.

Paper 000 sec. II-c: the WidowX's serial feedback "caused unreliable time synchronisation
(>300 ms variability)", so the end point was tracked by motion capture and "a
synchronisation algorithm was run to match the simultaneous acquisition of data from both
systems at every time step". Here the lag is the shift that makes the marker position best
explained by the pupils: for each candidate lag the marker stream is interpolated at
t + lag for every clean eye sample, a quadratic regression from the pupil coordinates to
the marker position is fitted by least squares, and the lag with the highest R^2 wins
(a coarse grid, then a fine grid around the best, then a parabola through the three best
fine points). The regression's design matrix does not depend on the lag, so each
candidate costs one projection.

This is robust to timestamp jitter (interpolation spreads it as a little noise), to
different stream rates (the marker stream is interpolated at the eye's times) and to the
participant's own pursuit lag (which it absorbs: the estimate pairs each eye sample with
where the eyes were looking, which is what the calibration needs). Convention as in
``backend.calibration.collection``: a positive lag means the marker stream is late.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.calibration.collection import (
    CollectionConfig,
    Reason,
    _sorted_markers,
    classify_samples,
)
from backend.errors import CalibrationError

FloatArray = NDArray[np.float64]

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class LagEstimate:
    """``lag_s``: marker stream lateness [s]; ``r2`` at it; the coarse curve for display.

    ``reliable`` is False when the peak is at the edge of the search window or barely
    above the rest of the curve (e.g. a marker that did not move); callers then keep
    their prior lag.
    """

    lag_s: float
    r2: float
    reliable: bool
    lags_s: FloatArray
    r2_curve: FloatArray
    n_samples: int


def quadratic_design(left_xy_px: FloatArray, right_xy_px: FloatArray) -> FloatArray:
    """[1, f, f f^T upper] of the standardised version/vergence features (n, 15)."""
    f = np.hstack([(left_xy_px + right_xy_px) / 2, left_xy_px - right_xy_px])
    f = (f - f.mean(axis=0)) / np.maximum(f.std(axis=0), 1e-9)
    iu = np.triu_indices(4)
    quad = (f[:, :, None] * f[:, None, :])[:, iu[0], iu[1]]
    return np.hstack([np.ones((f.shape[0], 1)), f, quad])


def _r2_curve(q: FloatArray, ys: list[FloatArray]) -> FloatArray:
    out = np.empty(len(ys))
    for k, y in enumerate(ys):
        yc = y - y.mean(axis=0)
        fitted = q @ (q.T @ yc)
        sst = float(np.sum(yc * yc))
        out[k] = 1.0 - float(np.sum((yc - fitted) ** 2)) / sst if sst > 0 else 0.0
    return out


def estimate_lag(
    t_s: FloatArray,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    marker_t_s: FloatArray,
    marker_xyz_cm: FloatArray,
    *,
    config: CollectionConfig | None = None,
    min_lag_s: float = -0.5,
    max_lag_s: float = 1.0,
    coarse_step_s: float = 0.02,
    fine_step_s: float = 0.001,
    max_samples: int = 6000,
) -> LagEstimate:
    """The marker stream's lag [s] relative to the eye stream (see the module docstring)."""
    if not min_lag_s < max_lag_s:
        raise CalibrationError("min_lag_s must be below max_lag_s")
    config = config if config is not None else CollectionConfig()
    t = np.asarray(t_s, dtype=np.float64)
    left = np.asarray(left_xy_px, dtype=np.float64)
    right = np.asarray(right_xy_px, dtype=np.float64)
    mt, mx = _sorted_markers(marker_t_s, marker_xyz_cm)
    if mt.size < 10:
        raise CalibrationError("too few marker samples to estimate the lag (need at least 10)")
    # Clean eye samples (valid, off blink edges, no saccade); the marker rule is checked below.
    reasons, _ = classify_samples(t, left, right, mt, mx, config, 0.0)
    clean = (reasons == Reason.ACCEPTED) | (reasons == Reason.NO_MARKER)
    # The same samples for every candidate: those whose t + lag stays inside the marker record.
    clean &= (t + min_lag_s - coarse_step_s >= mt[0]) & (t + max_lag_s + coarse_step_s <= mt[-1])
    idx = np.flatnonzero(clean)
    if idx.size < 50:
        raise CalibrationError(
            f"only {idx.size} clean eye samples overlap the marker record; need at least 50 to estimate the lag"
        )
    if idx.size > max_samples:  # plenty for a 15-parameter fit; keeps the search fast
        idx = idx[np.linspace(0, idx.size - 1, max_samples).astype(np.intp)]
    ts = t[idx]
    design = quadratic_design(left[idx], right[idx])

    m = mt.size

    def at(q: FloatArray) -> FloatArray:
        # interpolate_markers, fast path: np.interp per column, NaN across gaps / outside.
        hi = np.searchsorted(mt, q)
        ok = (hi > 0) & (hi < m)
        gap = mt[np.minimum(hi, m - 1)] - mt[np.maximum(hi - 1, 0)]
        ok &= gap <= config.max_marker_gap_s
        vals = np.column_stack([np.interp(q, mt, mx[:, j]) for j in range(mx.shape[1])])
        vals[~ok] = np.nan
        return vals

    def targets(lags: FloatArray) -> tuple[list[FloatArray], NDArray[np.bool_]]:
        ys = [at(ts + lag) for lag in lags]
        ok = np.ones(ts.size, dtype=bool)
        for y in ys:
            ok &= np.all(np.isfinite(y), axis=1)
        return ys, ok

    def curve(
        lags: FloatArray, keep: NDArray[np.bool_] | None = None
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        ys, ok = targets(lags)
        if keep is not None:
            ok &= keep
        if ok.sum() < 50:
            raise CalibrationError("too few eye samples have a marker position nearby to estimate the lag")
        q, _ = np.linalg.qr(design[ok])
        return _r2_curve(q, [y[ok] for y in ys]), ok

    coarse = np.arange(min_lag_s, max_lag_s + coarse_step_s / 2, coarse_step_s)
    r2c, _ = curve(coarse)
    # One robust pass: drop samples the best coarse fit explains worst (detector outliers).
    best = float(coarse[int(np.argmax(r2c))])
    (y_best,), ok_best = targets(np.array([best]))
    coef, *_ = np.linalg.lstsq(design[ok_best], y_best[ok_best], rcond=None)
    res = np.full(ts.size, np.inf)
    res[ok_best] = np.linalg.norm(y_best[ok_best] - design[ok_best] @ coef, axis=1)
    scale = float(np.median(res[ok_best])) if ok_best.any() else 0.0
    keep = res <= 4.0 * scale if scale > 0 else np.isfinite(res)
    r2c, _ = curve(coarse, keep)
    k = int(np.argmax(r2c))
    best = float(coarse[k])
    fine = np.arange(best - coarse_step_s, best + coarse_step_s + fine_step_s / 2, fine_step_s)
    r2f, ok = curve(fine, keep)
    j = int(np.argmax(r2f))
    lag = float(fine[j])
    if 0 < j < fine.size - 1:
        y0, y1, y2 = r2f[j - 1], r2f[j], r2f[j + 1]
        denom = y0 - 2 * y1 + y2
        if denom < 0:
            lag += 0.5 * fine_step_s * (y0 - y2) / denom
    r2_best = float(np.max(r2f))
    spread = float(r2_best - np.median(r2c))
    at_edge = k == 0 or k == coarse.size - 1
    reliable = (not at_edge) and spread > 1e-3 and r2_best > 0.5
    if not reliable:
        log.warning(
            "lag estimate %.3f s is not reliable (R^2 %.3f, peak %.4f above median, edge %s)",
            lag,
            r2_best,
            spread,
            at_edge,
        )
    return LagEstimate(lag, r2_best, reliable, coarse, r2c, int(ok.sum()))


def estimate_column_lags(
    t_s: FloatArray,
    left_xy_px: FloatArray,
    right_xy_px: FloatArray,
    marker_t_s: FloatArray,
    marker_values: FloatArray,
    around_s: float,
    *,
    half_range_s: float = 0.3,
    config: CollectionConfig | None = None,
) -> list[LagEstimate]:
    """One lag per column of ``marker_values`` (n, k), searched within +-``half_range_s``
    of ``around_s``.

    Used in the projective output coordinates (direction tangents u, v and inverse depth
    q, ``backend.calibration.geometry``): version (direction) and vergence (depth) are
    driven by different oculomotor systems with different latencies (vergence latency
    ~160 ms, Rashbass & Westheimer 1961, against ~100 ms for pursuit with a predictive
    component), so one lag cannot pair both with the marker.
    """
    values = np.asarray(marker_values, dtype=np.float64)
    out = []
    for j in range(values.shape[1]):
        out.append(
            estimate_lag(
                t_s,
                left_xy_px,
                right_xy_px,
                marker_t_s,
                values[:, j : j + 1],
                config=config,
                min_lag_s=around_s - half_range_s,
                max_lag_s=around_s + half_range_s,
                coarse_step_s=0.02,
                max_samples=3000,
            )
        )
    return out
