from __future__ import annotations

import numpy as np
import pytest

from backend.calibration.trajectory import (
    CalibrationTrajectory,
    calibration_trajectory,
    validation_plan,
    validation_points,
)
from backend.types import DEFAULT_WORK_VOLUME

from .synth import SynthParams, SynthRecording, as_rows, simulate


@pytest.fixture(scope="session")
def trajectory() -> CalibrationTrajectory:
    return calibration_trajectory(DEFAULT_WORK_VOLUME, np.random.default_rng(0))


@pytest.fixture(scope="session")
def params() -> SynthParams:
    return SynthParams.sample(np.random.default_rng(11))


@pytest.fixture(scope="session")
def recording(trajectory: CalibrationTrajectory, params: SynthParams) -> SynthRecording:
    return simulate(
        params,
        trajectory.positions_at,
        trajectory.duration_s,
        np.random.default_rng(5),
        marker_lag_s=0.1,
        marker_jitter_s=0.003,
    )


@pytest.fixture(scope="session")
def rows(recording: SynthRecording):  # type: ignore[no-untyped-def]
    return as_rows(recording)


@pytest.fixture(scope="session")
def validation(trajectory: CalibrationTrajectory, params: SynthParams):  # type: ignore[no-untyped-def]
    pts = validation_points(DEFAULT_WORK_VOLUME, 9, 3, trajectory=trajectory)
    plan = validation_plan(pts, tuple(trajectory.waypoints_cm[-1]), t0_s=200.0)
    rec = simulate(
        params, plan.trajectory.positions_at, plan.trajectory.duration_s, np.random.default_rng(9), t0_s=200.0
    )
    return rec, plan


@pytest.fixture(scope="session")
def gp_model(rows):  # type: ignore[no-untyped-def]
    from backend.calibration.model import fit_calibration

    return fit_calibration(rows, "gp", rng=np.random.default_rng(0))


@pytest.fixture(scope="session")
def poly_model(rows):  # type: ignore[no-untyped-def]
    from backend.calibration.model import fit_calibration

    return fit_calibration(rows, "poly", rng=np.random.default_rng(0))
