from __future__ import annotations

import math

import numpy as np

from backend.calibration.collection import (
    CalibrationCollector,
    CollectionConfig,
    Reason,
    adaptive_saccade_threshold_px_s,
    collect_points,
    interpolate_markers,
    pupil_speed_px_s,
    smooth_pupils,
)
from backend.types import BinocularSample, MarkerSample, PupilObs, Vec3

from .synth import SynthRecording


def _steady(n: int = 240, rate: float = 120.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(n) / rate
    left = np.column_stack([100 + 10 * t, 80 + 0 * t])
    right = np.column_stack([120 + 10 * t, 80 + 0 * t])
    return t, left, right


def _marker(t_end: float = 3.0, rate: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    mt = np.arange(-0.5, t_end, 1.0 / rate)
    return mt, np.column_stack([mt, 2 * mt, 3 * mt])


def test_rate_limit_one_point_per_100ms() -> None:
    t, left, right = _steady()
    mt, mx = _marker()
    res = collect_points(t, left, right, mt, mx)
    assert np.all(np.diff(res.points.t_s) >= 0.1 - 1e-9)
    assert res.progress.n_accepted == len(res.points)
    assert res.progress.rejected["rate_limit"] == len(t) - len(res.points)
    # Marker linear in time: interpolation is exact.
    np.testing.assert_allclose(
        res.points.target_xyz_cm, np.column_stack([res.points.t_s, 2 * res.points.t_s, 3 * res.points.t_s])
    )


def test_lag_shifts_the_paired_marker_time() -> None:
    t, left, right = _steady()
    mt, mx = _marker()
    res = collect_points(t, left, right, mt, mx, lag_s=0.3)
    np.testing.assert_allclose(res.points.target_xyz_cm[:, 0], res.points.t_s + 0.3)


def test_blink_edges_dropped_both_sides() -> None:
    t, left, right = _steady()
    left[100:110] = np.nan  # a blink of the left eye
    mt, mx = _marker()
    res = collect_points(t, left, right, mt, mx, CollectionConfig(min_interval_s=0.0))
    r = res.reasons
    assert np.all(r[100:110] == Reason.PUPIL_INVALID)
    t_inv = t[100:110]
    near = np.array([np.min(np.abs(t_inv - ti)) <= 0.1 for ti in t]) & ~np.isin(
        np.arange(len(t)), np.arange(100, 110)
    )
    assert np.all(r[near] == Reason.BLINK_EDGE)
    assert np.all(r[~near & ~np.isin(np.arange(len(t)), np.arange(100, 110))] == Reason.ACCEPTED)


def test_saccade_and_glint_dropped() -> None:
    t, left, right = _steady()
    left[50] += (20.0, 0.0)  # a glint taken for the pupil: one-frame jump
    mt, mx = _marker()
    res = collect_points(
        t, left, right, mt, mx, CollectionConfig(min_interval_s=0.0, saccade_speed_px_s=200.0)
    )
    assert set(np.flatnonzero(res.reasons == Reason.SACCADE)) == {49, 50, 51}


def test_no_marker_outside_or_across_gaps() -> None:
    t, left, right = _steady()
    mt, mx = _marker(t_end=1.0)
    mt2 = np.concatenate([mt[mt < 0.4], mt[mt > 0.7]])
    mx2 = np.column_stack([mt2, mt2, mt2])
    res = collect_points(t, left, right, mt2, mx2, CollectionConfig(min_interval_s=0.0))
    gap = (t > 0.4) & (t < 0.7)
    assert np.all(res.reasons[gap] == Reason.NO_MARKER)
    assert np.all(res.reasons[t > 1.0] == Reason.NO_MARKER)


def test_interpolation_handles_other_rates_and_exact_hits() -> None:
    mt = np.array([0.0, 0.03, 0.06])
    mx = np.array([[0.0, 0, 0], [3.0, 0, 0], [6.0, 0, 0]])
    out = interpolate_markers(mt, mx, np.array([0.0, 0.015, 0.06, 0.07]), 0.1)
    np.testing.assert_allclose(out[:3, 0], [0.0, 1.5, 6.0])
    assert np.all(np.isnan(out[3]))


def _as_samples(rec: SynthRecording) -> tuple[list[BinocularSample], list[MarkerSample]]:
    eye = []
    for i, t in enumerate(rec.t_s):
        lo = PupilObs(*rec.left_xy_px[i], True) if np.all(np.isfinite(rec.left_xy_px[i])) else PupilObs.lost()
        ro = (
            PupilObs(*rec.right_xy_px[i], True)
            if np.all(np.isfinite(rec.right_xy_px[i]))
            else PupilObs.lost()
        )
        eye.append(BinocularSample(float(t), lo, ro))
    order = np.argsort(rec.marker_t_s)
    mk = [MarkerSample(float(rec.marker_t_s[i]), Vec3(*map(float, rec.marker_xyz_cm[i]))) for i in order]
    return eye, mk


def test_incremental_collector_equals_offline(recording: SynthRecording) -> None:
    cfg = CollectionConfig()
    eye, mk = _as_samples(recording)
    n = 4000  # the first ~33 s keep the test fast
    eye = eye[:n]
    mk = [m for m in mk if m.t_s <= eye[-1].t_s + 1.0]
    offline = collect_points(
        np.array([s.t_s for s in eye]),
        recording.left_xy_px[:n],
        recording.right_xy_px[:n],
        np.array([m.t_s for m in mk]),
        np.array([tuple(m.xyz_cm) for m in mk]),
        cfg,
        lag_s=0.1,
    )
    col = CalibrationCollector(cfg, lag_s=0.1, target_points=300)
    # Feed in uneven chunks, marker ahead of and behind the eye stream.
    i = j = 0
    rng = np.random.default_rng(0)
    seen_progress = []
    while i < len(eye) or j < len(mk):
        k = int(rng.integers(1, 30))
        col.add_eye(eye[i : i + k])
        i += k
        k2 = int(rng.integers(0, 30))
        col.add_marker(mk[j : j + k2])
        j += k2
        seen_progress.append(col.progress().n_accepted)
    result = col.finish()
    assert np.all(np.diff(seen_progress) >= 0)
    np.testing.assert_array_equal(result.reasons, offline.reasons)
    np.testing.assert_array_equal(result.points.t_s, offline.points.t_s)
    np.testing.assert_allclose(result.points.target_xyz_cm, offline.points.target_xyz_cm, rtol=0, atol=1e-12)
    assert result.progress.rejected == offline.progress.rejected
    assert result.progress.n_accepted == offline.progress.n_accepted > 100
    assert 0 < result.progress.fraction <= 1.0


def test_incremental_collector_waits_for_the_marker() -> None:
    col = CalibrationCollector(CollectionConfig(), lag_s=0.3)
    t, left, right = _steady()
    col.add_eye(
        [
            BinocularSample(float(t[i]), PupilObs(*left[i], True), PupilObs(*right[i], True))
            for i in range(len(t))
        ]
    )
    assert col.progress().n_seen == 0  # no marker yet: nothing decided
    col.add_marker([MarkerSample(float(x), Vec3(x, 0.0, 0.0)) for x in np.arange(0.0, 3.0, 0.01)])
    assert col.progress().n_accepted > 0


def test_speed_and_adaptive_threshold() -> None:
    t, left, right = _steady()
    sp = pupil_speed_px_s(t, left, right)
    np.testing.assert_allclose(sp, 10.0)
    left[10] = np.nan
    sp = pupil_speed_px_s(t, left, right)
    assert math.isnan(sp[10]) and np.isfinite(sp[9]) and np.isfinite(sp[11])
    rng = np.random.default_rng(0)
    speeds = np.abs(rng.normal(40, 10, 5000))
    thr = adaptive_saccade_threshold_px_s(np.concatenate([speeds, rng.uniform(500, 900, 50)]))
    assert 60 < thr < 200


def test_smoothing_reduces_noise_without_bias() -> None:
    rng = np.random.default_rng(0)
    t, left, right = _steady(1200)
    noisy_l = left + rng.normal(0, 0.5, left.shape)
    noisy_r = right + rng.normal(0, 0.5, right.shape)
    reasons = np.full(len(t), Reason.RATE_LIMIT, dtype=np.int8)
    reasons[::12] = Reason.ACCEPTED
    reasons[601] = Reason.SACCADE  # a break: windows must not cross it
    sl, _ = smooth_pupils(t, noisy_l, noisy_r, reasons, 0.05)
    err_raw = noisy_l[::12] - left[::12]
    err_smooth = sl - left[::12]
    assert np.std(err_smooth) < 0.5 * np.std(err_raw)
    assert abs(np.mean(err_smooth)) < 0.05
