from __future__ import annotations

import numpy as np
import pytest

from backend.calibration.collection import collect_points
from backend.calibration.trajectory import (
    CalibrationTrajectory,
    calibration_trajectory,
    distance_to_path_cm,
    validation_plan,
    validation_points,
)
from backend.errors import CalibrationError
from backend.types import DEFAULT_WORK_VOLUME, Vec3

from .synth import SynthParams, simulate


def test_trajectory_duration_speed_and_volume(trajectory: CalibrationTrajectory) -> None:
    assert 60.0 <= trajectory.duration_s <= 150.0
    s = trajectory.sample(1 / 240)
    speed = np.linalg.norm(np.diff(s.xyz_cm, axis=0), axis=1) * 240
    # Peak end-point speed 8-12 cm/s (smooth pursuit can follow it).
    assert 8.0 <= speed.max() <= 12.0
    assert trajectory.peak_speed_cm_s() == pytest.approx(10.0, rel=1e-6)
    assert all(DEFAULT_WORK_VOLUME.contains(tuple(p), margin_cm=1e-9) for p in s.xyz_cm)


def test_trajectory_visits_all_depths_and_corners(trajectory: CalibrationTrajectory) -> None:
    w = trajectory.waypoints_cm
    lo, hi = np.array(DEFAULT_WORK_VOLUME.min_cm), np.array(DEFAULT_WORK_VOLUME.max_cm)
    frac = (w - lo) / (hi - lo)
    for axis in range(3):
        counts = np.histogram(frac[:, axis], bins=3, range=(0, 1))[0]
        assert np.all(counts >= 5), f"axis {axis} thirds visited {counts}"


def test_segments_start_and_end_at_rest(trajectory: CalibrationTrajectory) -> None:
    ends = trajectory.segment_starts_s
    v = trajectory.velocities_at(ends)
    assert np.max(np.abs(v)) < 1e-9
    # Continuity of position across segment boundaries.
    eps = 1e-7
    a = trajectory.positions_at(ends[1:-1] - eps)
    b = trajectory.positions_at(ends[1:-1] + eps)
    assert np.max(np.abs(a - b)) < 1e-5
    assert trajectory.position_at(0.0) == Vec3(*trajectory.waypoints_cm[0])


def test_position_at_is_pure_and_held_outside(trajectory: CalibrationTrajectory) -> None:
    t = 37.123
    assert trajectory.position_at(t) == trajectory.position_at(t)
    np.testing.assert_allclose(trajectory.position_at(-5.0), trajectory.waypoints_cm[0])
    np.testing.assert_allclose(trajectory.position_at(1e6), trajectory.waypoints_cm[-1])


def test_seeded_and_bounded() -> None:
    a = calibration_trajectory(DEFAULT_WORK_VOLUME, np.random.default_rng(3))
    b = calibration_trajectory(DEFAULT_WORK_VOLUME, np.random.default_rng(3))
    np.testing.assert_array_equal(a.waypoints_cm, b.waypoints_cm)
    short = calibration_trajectory(DEFAULT_WORK_VOLUME, np.random.default_rng(3), target_duration_s=20.0)
    assert 20.0 <= short.duration_s < 30.0
    with pytest.raises(CalibrationError):
        calibration_trajectory(DEFAULT_WORK_VOLUME, np.random.default_rng(3), target_duration_s=200.0)


def test_collector_gets_500_to_1500_points(trajectory: CalibrationTrajectory) -> None:
    rec = simulate(SynthParams(), trajectory.positions_at, trajectory.duration_s, np.random.default_rng(1))
    res = collect_points(rec.t_s, rec.left_xy_px, rec.right_xy_px, rec.marker_t_s, rec.marker_xyz_cm)
    assert 500 <= res.progress.n_accepted <= 1500


def test_validation_points_off_the_path(trajectory: CalibrationTrajectory) -> None:
    pts = validation_points(DEFAULT_WORK_VOLUME, 9, 0, trajectory=trajectory)
    assert pts.shape == (9, 3)
    assert np.all(distance_to_path_cm(trajectory, pts) >= 3.0)
    assert all(DEFAULT_WORK_VOLUME.contains(tuple(p)) for p in pts)
    # Spread: no two points closer than 5 cm.
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(9) * 1e9
    assert d.min() > 5.0
    np.testing.assert_array_equal(pts, validation_points(DEFAULT_WORK_VOLUME, 9, 0, trajectory=trajectory))


def test_validation_points_impossible_distance_raises(trajectory: CalibrationTrajectory) -> None:
    with pytest.raises(CalibrationError, match="off the trajectory"):
        validation_points(DEFAULT_WORK_VOLUME, 9, 0, trajectory=trajectory, min_distance_cm=30.0)


def test_validation_plan_holds_still_in_windows() -> None:
    pts = np.array([[0.0, 30.0, 10.0], [10.0, 25.0, 20.0]])
    plan = validation_plan(pts, (0.0, 30.0, 18.0), hold_s=2.0, settle_s=0.5, t0_s=100.0)
    assert len(plan.windows) == 2
    for w, p in zip(plan.windows, pts, strict=True):
        assert w.end_s - w.start_s == pytest.approx(1.5)
        tt = np.linspace(w.start_s - 0.5, w.end_s, 20) - 100.0
        np.testing.assert_allclose(plan.trajectory.positions_at(tt), np.tile(p, (20, 1)), atol=1e-9)
