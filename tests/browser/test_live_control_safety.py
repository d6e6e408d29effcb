"""Live control as a clinician meets it first (issue 13, items 1-4 and 7), in Chromium against
the real app on simulated devices: Start holds until the participant fixates a new target; one
object gives one move, not a restless arm; refusals are logged once and counted; a wink's
gripper action is in the event log; and resetting the emergency stop starts nothing.

The calibration is run through the API (the wizard has its own test), at 4x simulated time.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request, free_port

pytestmark = pytest.mark.browser

TIME_SCALE = 4.0
# 40 s of path: a shorter one leaves the table's edge uncalibrated, and the sd (issue 14)
# rightly refuses a cube there.
CALIBRATION = {"duration_s": 40.0, "countdown_s": 1.0, "validation_points": 3, "validation_hold_s": 1.0}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Any]]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-data"),
        sim={"time_scale": TIME_SCALE, "participant_seed": 11},
        calibration=CALIBRATION,
        server={"host": "127.0.0.1", "viser_port": free_port(), "enable_viser": False},
    )
    app = create_app(settings)
    with ServedApp(app) as s:
        yield s.url, app


@pytest.fixture(autouse=True)
def _control_stopped_after(served: tuple[str, Any]) -> Iterator[None]:
    """Each test leaves live control stopped and no stop latched, pass or fail, so that one
    failure does not turn the next test's calibration into a 409."""
    yield
    base, _app = served
    api_request(base, "/control/stop", {})
    if api_request(base, "/control/state")["estopped"]:
        api_request(base, "/control/estop/reset", {})


def _calibrated_participant(base: str, code: str) -> int:
    pid = api_request(base, "/participants", {"code": code})["id"]
    api_request(base, "/calibration/session", {"participant_id": pid, "method": "gp"})
    deadline = time.monotonic() + 180.0
    while (p := api_request(base, "/calibration/session"))["state"] not in ("done", "failed", "cancelled"):
        assert time.monotonic() < deadline, f"the calibration did not finish: {p}"
        time.sleep(0.5)
    assert p["state"] == "done", p["message"]
    api_request(base, f"/calibrations/{p['calibration_id']}/accept", {})
    return int(pid)


def _events(page: Any, kind: str) -> list[str]:
    return page.eval_on_selector_all(f"#events li:has(.k-{kind})", "items => items.map(li => li.textContent)")


def _arm_xyz(base: str) -> tuple[float, float, float]:
    return tuple(api_request(base, "/control/state")["arm"]["ee_xyz_cm"])  # type: ignore[return-value]


def _distance(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return float(sum((x - y) ** 2 for x, y in zip(a, b, strict=True)) ** 0.5)


def test_start_waits_one_object_one_move_refusals_counted_and_reset_starts_nothing(
    served: tuple[str, Any], page: Any, artifacts: Path
) -> None:
    base, _app = served
    pid = _calibrated_participant(base, "SAFE1")
    page.goto(f"{base}/control?participant_id={pid}", wait_until="domcontentloaded")
    page.locator("#sim-panel").wait_for(state="visible", timeout=30_000)

    # 2. Start holds: calibration is over and the participant looks at nothing in particular.
    # Nothing is commanded.
    start_xyz = _arm_xyz(base)
    page.get_by_role("button", name="Start live control").click()
    page.locator("#state-banner.state-running[data-phase='waiting']").wait_for(timeout=15_000)
    assert "waiting" in page.locator("#state-banner").inner_text()
    time.sleep(12.0 / TIME_SCALE)
    assert page.locator("#last-command").inner_text() == "–"
    assert _distance(_arm_xyz(base), start_xyz) < 0.5
    flow.shot(page, artifacts, "safety_01_waiting")

    # 3. One object: one move, then the arm holds while the estimate wanders around it.
    page.get_by_role("button", name="Look at red cube").click()
    flow.wait_for_move(page, 60_000)
    time.sleep(20.0 / TIME_SCALE)
    moves = _events(page, "move")
    assert 1 <= len(moves) <= 2, f"a restless arm: {moves}"

    # 7. A wink closes the gripper, and the log says so.
    flow.wink_until_gripper_logged(page)
    assert any("close" in e for e in _events(page, "gripper"))

    # 4. Looking away: refused once, then counted, not a line every half second. The cube's own
    # estimates may already have been refused by the same rule (it sits near the volume's edge),
    # and then the look-away's refusals continue that run: no new line at all.
    def outside() -> list[str]:
        return [e for e in _events(page, "refused") if "outside the work volume" in e]

    def refusal() -> dict[str, Any]:
        return api_request(base, "/control/state")["last_refusal"] or {"reason": "", "count": 0, "t_s": 0.0}

    before = len(outside())
    page.get_by_role("button", name="Nothing (look away)").click()
    # A fixation on the cube that ends with the saccade away is not the look-away's; one on
    # nothing in particular needs at least the dwell time.
    looked_away_s = api_request(base, "/control/state")["now_s"] + 1.0
    deadline = time.monotonic() + 60.0
    while not ("outside the work volume" in (r := refusal())["reason"] and r["t_s"] > looked_away_s):
        assert time.monotonic() < deadline, f"looking away was never refused: {r}"
        time.sleep(0.2)
    first = r["count"]
    time.sleep(24.0 / TIME_SCALE)
    r = refusal()
    assert "outside the work volume" in r["reason"] and r["count"] > first, r
    assert before <= len(outside()) <= before + 1, outside()
    assert "times in a row" in page.locator("#last-refusal").inner_text()
    flow.shot(page, artifacts, "safety_02_refusals_counted")

    # 1. The emergency stop ends live control; its reset starts nothing, whatever the
    # participant looks at, until the operator presses Start again.
    page.keyboard.press("Space")
    page.locator("#state-banner.state-estop").wait_for(timeout=15_000)
    page.get_by_role("button", name="Look at green can").click()
    time.sleep(0.5)
    held = _arm_xyz(base)
    page.get_by_role("button", name="Reset emergency stop").click()
    page.locator("#state-banner.state-idle").wait_for(timeout=15_000)
    assert "press Start" in page.locator("#control-error").inner_text()
    time.sleep(16.0 / TIME_SCALE)
    state = api_request(base, "/control/state")
    assert not state["running"] and not state["estopped"] and state["phase"] == "stopped"
    assert _distance(_arm_xyz(base), held) < 0.5, "resetting the stop moved the arm"
    assert page.get_by_role("button", name="Start live control").is_enabled()
    flow.shot(page, artifacts, "safety_03_reset_starts_nothing")
    assert page.js_errors == [], page.js_errors


def test_a_lost_arm_link_latches_and_its_reset_starts_nothing(served: tuple[str, Any]) -> None:
    """The device manager's lost-link path is an emergency stop like the button's."""
    base, app = served
    system = app.state.system
    pid = _calibrated_participant(base, "SAFE2")
    api_request(base, "/control/start", {"participant_id": pid})
    api_request(base, "/sim/look", {"target": "blue_block"})
    deadline = time.monotonic() + 30.0
    while not api_request(base, "/control/state")["arm"]["moving"]:
        assert time.monotonic() < deadline, "the arm never moved to the block"
        time.sleep(0.1)
    system._on_link_lost("arm", "the USB cable was pulled")  # what the device manager's watch calls
    state = api_request(base, "/control/state")
    assert state["estopped"] and not state["running"]
    time.sleep(0.5)
    held = _arm_xyz(base)
    api_request(base, "/control/estop/reset", {})
    time.sleep(12.0 / TIME_SCALE)
    state = api_request(base, "/control/state")
    assert not state["running"] and _distance(_arm_xyz(base), held) < 0.5
