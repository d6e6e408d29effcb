"""Shared fixtures: the simulated world and its devices, built the way the console builds them."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator

import pytest

from backend.config import Settings
from backend.runtime.registry import Devices, build_sim_devices


def pytest_configure(config: pytest.Config) -> None:
    # Under pytest-xdist each worker gets one core's share: BLAS and OpenMP threads of two
    # workers on two cores would only contend. Set before the workers start, so they inherit it.
    workers = getattr(config.option, "numprocesses", None)
    if workers and not os.environ.get("PYTEST_XDIST_WORKER"):
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # A browser test starts Chromium and a server: always in the slow set.
    for item in items:
        if item.get_closest_marker("browser") and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)


@pytest.fixture
def sim_devices() -> Iterator[Devices]:
    devices = build_sim_devices(Settings(sim={"arm_model": "builtin", "participant_seed": 3}))
    for d in (devices.gaze, devices.marker, devices.arm):
        d.open()
    yield devices
    for d in (devices.gaze, devices.marker, devices.arm):
        d.close()


@pytest.fixture(autouse=True)
def _quiet_mujoco_logs(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
