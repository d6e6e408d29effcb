from __future__ import annotations

import numpy as np
import pytest

from backend.calibration.sync import estimate_column_lags, estimate_lag
from backend.calibration.trajectory import CalibrationTrajectory
from backend.errors import CalibrationError

from .synth import SynthParams, simulate

SAMPLE_PERIOD_S = 1.0 / 120.0


@pytest.mark.parametrize("marker_rate_hz", [100.0, 50.0])
def test_300ms_lag_with_jitter_recovered_within_one_sample(
    trajectory: CalibrationTrajectory, marker_rate_hz: float
) -> None:
    params = SynthParams.sample(np.random.default_rng(2))
    base = simulate(
        params, trajectory.positions_at, 60.0, np.random.default_rng(4), marker_rate_hz=marker_rate_hz
    )
    lagged = simulate(
        params,
        trajectory.positions_at,
        60.0,
        np.random.default_rng(4),
        marker_rate_hz=marker_rate_hz,
        marker_lag_s=0.3,
        marker_jitter_s=0.004,
    )
    e0 = estimate_lag(base.t_s, base.left_xy_px, base.right_xy_px, base.marker_t_s, base.marker_xyz_cm)
    e1 = estimate_lag(
        lagged.t_s, lagged.left_xy_px, lagged.right_xy_px, lagged.marker_t_s, lagged.marker_xyz_cm
    )
    assert e0.reliable and e1.reliable
    assert abs((e1.lag_s - e0.lag_s) - 0.3) <= SAMPLE_PERIOD_S
    # Without injected lag the estimate is the participant's pursuit lag (marker is ahead).
    assert abs(e0.lag_s + params.pursuit_lag_s) <= SAMPLE_PERIOD_S
    assert e1.r2 > 0.95


def test_static_marker_is_not_reliable(trajectory: CalibrationTrajectory) -> None:
    rec = simulate(SynthParams(), trajectory.positions_at, 30.0, np.random.default_rng(1))
    still = np.tile(rec.marker_xyz_cm[:1], (rec.marker_xyz_cm.shape[0], 1)) + np.random.default_rng(0).normal(
        0, 0.01, rec.marker_xyz_cm.shape
    )
    est = estimate_lag(rec.t_s, rec.left_xy_px, rec.right_xy_px, rec.marker_t_s, still)
    assert not est.reliable


def test_too_little_data_raises() -> None:
    t = np.arange(20) / 120.0
    with pytest.raises(CalibrationError):
        estimate_lag(t, np.zeros((20, 2)), np.zeros((20, 2)), t, np.zeros((20, 3)))


def test_column_lags_find_a_slower_depth_channel(trajectory: CalibrationTrajectory) -> None:
    # Column 1 of the "marker" is delayed by 80 ms more than column 0.
    rec = simulate(SynthParams(), trajectory.positions_at, 60.0, np.random.default_rng(3))
    tm = rec.marker_t_s
    x = trajectory.positions_at(tm - rec.t_s[0])
    x_late = trajectory.positions_at(tm - rec.t_s[0] - 0.08)
    values = np.column_stack([x[:, 0], x_late[:, 1]])
    ests = estimate_column_lags(rec.t_s, rec.left_xy_px, rec.right_xy_px, tm, values, around_s=0.0)
    assert abs((ests[1].lag_s - ests[0].lag_s) - 0.08) < 0.01
