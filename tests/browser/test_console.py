"""The console end to end in Chromium, against the real app on simulated devices.

A clinician creates a participant, runs the calibration wizard (watching the participant
screen), reads the result, accepts it, starts live control, makes the simulated
participant look at an object, sees the gaze state update, and presses the emergency
stop. Screenshots go to test-artifacts/real_*.png.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, free_port

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# Simulated time runs this many times faster than the wall clock; the calibration is short.
TIME_SCALE = 4.0
# 40 s of path: a shorter one leaves the table's edge uncalibrated, and the sd (issue 14)
# rightly refuses a cube there.
CALIBRATION = {"duration_s": 40.0, "countdown_s": 2.0, "validation_points": 3, "validation_hold_s": 1.0}


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-data"),
        sim={"time_scale": TIME_SCALE},
        calibration=CALIBRATION,
        server={"host": "127.0.0.1", "viser_port": free_port(), "enable_viser": True},
    )
    with ServedApp(create_app(settings)) as served:
        yield served.url


def test_clinician_calibrates_then_controls_the_arm(console: str, page: Any, artifacts: Path) -> None:
    outside = flow.block_internet(page.context)
    prefix = "real_"
    flow.devices_page(page, console, artifacts, prefix)
    flow.create_participant(page, console, "P07", artifacts, prefix)
    flow.open_calibration_for(page, console, "P07")
    flow.check_view3d(page)
    flow.run_calibration(page, artifacts, prefix, timeout_ms=240_000)
    flow.accept_calibration(page, artifacts, prefix)
    flow.check_view3d(page)
    flow.live_control(page, artifacts, prefix, None, timeout_ms=60_000)
    assert outside == [], f"pages tried to reach the internet: {outside}"
    assert page.js_errors == [], page.js_errors
