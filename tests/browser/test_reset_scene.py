"""*Reset scene* on the live-control page, in Chromium against the real console (issue 13, item 5).

Objects knocked off their places (the green can off the table, the red cube out of the work
volume, as the issue found them) stay there while live control runs: the button says to stop
live control first. After *Stop* the button puts every object back, upright.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.api.test_sim_api import knock, upright_and_still
from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServedApp]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-scene"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    # The device loops are not started: the world moves only where the test steps it.
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served


def _wait_for(condition: Any, what: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_reset_scene_puts_knocked_objects_back_once_live_control_is_stopped(
    console: ServedApp, page: Any, artifacts: Path
) -> None:
    from backend.calibration.baseline import PolynomialCalibration
    from backend.calibration.geometry import Standardizer
    from backend.types import Vec3

    outside = flow.block_internet(page.context)
    system = console.app.state.system
    world = system.sim
    places = {o.name: o.xyz_cm for o in world.arm.arm.objects}
    # Live control with a calibration that maps every gaze sample to where the arm rests.
    participant = system.store.create_participant("SCENE-B1")
    coef = np.zeros((15, 3))
    coef[0] = system.arm.home_xyz_cm()
    model = PolynomialCalibration(Standardizer(np.full(4, 160.0), np.full(4, 40.0)), coef, np.full(3, 0.3))
    record = system.store.add_calibration(participant.id, "poly", model.to_bytes(), {}, 100, None)
    system.store.set_calibration_status(record.id, "accepted")
    api_request(console.url, "/control/start", {"participant_id": participant.id})
    knock(world, "green_can", Vec3(0.0, 294.0, 1.5))
    knock(world, "red_cube", Vec3(-23.0, 30.0, 1.5))
    system.step_sim(1.0)  # they tumble and come to rest where they fell

    page.goto(console.url + "/control", wait_until="domcontentloaded")
    reset = page.get_by_role("button", name="Reset scene")
    reset.wait_for()
    reset.click()
    notice = page.locator("#sim-error .notice")
    notice.wait_for()
    assert "The scene could not be reset." in notice.inner_text()
    assert "stop live control first" in notice.inner_text()
    flow.shot(page, artifacts, "scene_01_refused_while_live_control_runs", top=False)
    assert world.object_positions_cm()["red_cube"].distance_to(places["red_cube"]) > 5.0

    page.get_by_role("button", name="Stop", exact=True).click()
    _wait_for(
        lambda: not (s := api_request(console.url, "/control/state"))["running"] and not s["arm"]["moving"],
        "live control to stop and the arm to stand still",
        timeout_s=60.0,  # the arm finishes its last move on a loaded machine's simulated clock
    )
    reset.click()
    page.locator("#sim-error .notice-ok").wait_for()
    assert page.locator("#sim-error").inner_text().startswith("Every object is back in its place.")
    flow.shot(page, artifacts, "scene_02_reset", top=False)
    system.step_sim(1.0)  # and they stay there, upright and at rest
    assert all(upright_and_still(world, n) for n in places)
    now = world.object_positions_cm()
    for name, place in places.items():
        assert now[name].distance_to(place) < 0.3, (name, now[name])
    assert not page.js_errors  # type: ignore[attr-defined]
    assert outside == []
