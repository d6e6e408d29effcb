"""Shared fixtures: the simulated world and its devices, built the way the console builds them."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest

from backend.config import Settings
from backend.runtime.registry import Devices, build_sim_devices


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
