"""The console pages against the in-memory fake API (fast; the real app is in test_console.py)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, free_port
from tests.browser.fakeapi import create_fake_app

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def fake_app() -> Iterator[tuple[str, Any]]:
    from backend.view3d.demo import demo_snapshot
    from backend.view3d.scene import Scene3D, iframe_url, start_viser

    server = start_viser(port=free_port())
    scene = Scene3D(server)
    stop = threading.Event()

    def animate() -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            scene.update(demo_snapshot(time.monotonic() - t0))
            stop.wait(0.05)

    thread = threading.Thread(target=animate, daemon=True)
    thread.start()
    try:
        app = create_fake_app(viser_url=iframe_url(server), calibration_s=10.0)
        with ServedApp(app) as served:
            yield served.url, app
    finally:
        stop.set()
        thread.join(timeout=5)
        server.stop()


@pytest.fixture()
def fake_console(fake_app: tuple[str, Any]) -> str:
    """The fake console with live control stopped and no emergency stop latched."""
    url, app = fake_app
    app.state.world.control.update(running=False, estopped=False, participant_id=None, calibration_id=None)
    return url


def test_clinician_journey_on_the_fake_api(fake_console: str, page: Any, artifacts: Path) -> None:
    outside = flow.block_internet(page.context)
    prefix = "fake_"
    flow.devices_page(page, fake_console, artifacts, prefix)
    flow.create_participant(page, fake_console, "P01", artifacts, prefix)
    flow.open_calibration_for(page, fake_console, "P01")
    flow.check_view3d(page)
    flow.run_calibration(page, artifacts, prefix, timeout_ms=60_000)
    flow.accept_calibration(page, artifacts, prefix)
    flow.live_control(page, artifacts, prefix, "green block", timeout_ms=30_000)
    assert outside == [], f"pages tried to reach the internet: {outside}"
    assert page.js_errors == [], page.js_errors


def test_live_control_without_accepted_calibration_says_what_to_do(fake_console: str, page: Any) -> None:
    page.goto(fake_console + "/participants", wait_until="domcontentloaded")
    page.get_by_label("Code").fill("P02")
    page.get_by_role("button", name="Create participant").click()
    page.locator('#participants tr[data-participant="P02"]').get_by_role("link", name="Live control").click()
    page.get_by_role("button", name="Start live control").click()
    notice = page.locator("#control-error .notice-error")
    notice.wait_for(timeout=15_000)
    assert "calibrat" in notice.inner_text().lower()
    assert notice.get_by_role("link", name="Go to calibration →").count() == 1


def test_escape_key_triggers_the_emergency_stop(fake_console: str, page: Any) -> None:
    page.goto(fake_console + "/control", wait_until="domcontentloaded")
    page.locator("#state-banner").wait_for()
    page.keyboard.press("Escape")
    page.locator("#state-banner.state-estop").wait_for(timeout=15_000)
    page.get_by_role("button", name="Reset emergency stop").click()
    page.wait_for_function(
        "() => !document.querySelector('#state-banner').classList.contains('state-estop')", timeout=15_000
    )


def _new_participant(page: Any, base: str, code: str) -> None:
    page.goto(base + "/participants", wait_until="domcontentloaded")
    page.get_by_label("Code").fill(code)
    page.get_by_role("button", name="Create participant").click()
    page.locator(f'#participants tr[data-participant="{code}"]').get_by_role("link", name="Calibrate").click()
    page.wait_for_url("**/calibration?participant_id=*")


def test_a_failed_calibration_says_what_to_do_next(fake_console: str, page: Any, artifacts: Path) -> None:
    _new_participant(page, fake_console, "FAIL1")
    page.get_by_role("button", name="Start calibration").click()
    notice = page.locator("#run-message .notice-error")
    notice.wait_for(timeout=30_000)
    text = notice.inner_text()
    assert "pupils were not found" in text and "Start" in text
    assert page.get_by_role("button", name="Start calibration").is_enabled()
    flow.shot(page, artifacts, "fake_09_calibration_failed")


def _badges(page: Any, base: str, code: str) -> list[str]:
    """The statuses of the participant's calibrations on the Participants page."""
    page.goto(base + "/participants", wait_until="domcontentloaded")
    row = page.locator(f'#participants tr[data-participant="{code}"]')
    row.locator("[data-calibration] .badge").first.wait_for(timeout=15_000)
    return [
        b.get_attribute("class").split("badge-")[-1] for b in row.locator("[data-calibration] .badge").all()
    ]


def test_cancel_then_redo_runs_a_new_calibration(fake_app: tuple[str, Any], fake_console: str, page: Any) -> None:
    world = fake_app[1].state.world
    _new_participant(page, fake_console, "P03")
    # The first run stays in its countdown until cancelled: a cancel that came after the end
    # (a slow machine) would find nothing to cancel, and the test would test the machine.
    world.calibration_s = 3600.0
    try:
        page.get_by_role("button", name="Start calibration").click()
        page.get_by_role("button", name="Cancel").click()
        page.locator("#run-message .notice-warn").wait_for(timeout=15_000)
    finally:
        world.calibration_s = 10.0
    page.get_by_role("button", name="Start calibration").click()
    page.locator("#results").wait_for(state="visible", timeout=60_000)
    first = page.locator("#results").get_attribute("data-calibration-id")
    page.get_by_role("button", name="Redo calibration").click()
    page.wait_for_function("() => document.querySelector('#results').hidden", timeout=15_000)
    page.wait_for_function(
        f"() => !document.querySelector('#results').hidden && document.querySelector('#results').dataset.calibrationId !== '{first}'",
        timeout=60_000,
    )
    assert page.locator("#results").get_attribute("data-calibration-id") != first
    assert sorted(_badges(page, fake_console, "P03")) == ["pending", "rejected"]
    assert page.js_errors == [], page.js_errors


def test_a_result_awaiting_review_is_not_buried_by_a_new_start(fake_console: str, page: Any) -> None:
    _new_participant(page, fake_console, "P04")
    start = page.get_by_role("button", name="Start calibration")
    start.click()
    page.locator("#results").wait_for(state="visible", timeout=60_000)
    first = page.locator("#results").get_attribute("data-calibration-id")
    assert page.locator("#result-status .badge-pending").count() == 1

    # Start again without deciding: the page asks instead of starting.
    start.click()
    confirm = page.get_by_role("alertdialog")
    confirm.wait_for(timeout=15_000)
    assert "The last calibration is awaiting review: reject it and start a new one?" in confirm.inner_text()
    assert f"#{first}" in confirm.inner_text()
    # "Keep it": nothing starts, nothing is rejected, its result stays on the page.
    page.get_by_role("button", name="Keep it and review it").click()
    confirm.wait_for(state="hidden", timeout=15_000)
    assert page.locator("#results").get_attribute("data-calibration-id") == first
    assert page.locator("#phase").inner_text() == "Finished"

    # Asked again, "Reject it and start": the old one is rejected explicitly, then a new run starts.
    start.click()
    confirm.wait_for(timeout=15_000)
    page.get_by_role("button", name="Reject it and start a new one").click()
    page.wait_for_function("() => document.querySelector('#results').hidden", timeout=15_000)
    page.wait_for_function(
        f"() => !document.querySelector('#results').hidden && document.querySelector('#results').dataset.calibrationId !== '{first}'",
        timeout=60_000,
    )
    assert sorted(_badges(page, fake_console, "P04")) == ["pending", "rejected"]
    assert page.js_errors == [], page.js_errors


def test_the_fake_refuses_a_start_over_a_pending_result_as_the_console_does(fake_app: tuple[str, Any]) -> None:
    from fastapi.testclient import TestClient

    world = fake_app[1].state.world
    client = TestClient(fake_app[1])
    pid = client.post("/api/v1/participants", json={"code": "P05"}).json()["id"]
    with world.lock:
        world.calibrations.append({"id": len(world.calibrations) + 1, "participant_id": pid, "status": "pending"})
        cid = world.calibrations[-1]["id"]
    r = client.post("/api/v1/calibration/session", json={"participant_id": pid})
    assert r.status_code == 409
    assert f"calibration #{cid} of participant P05 is still awaiting review" in r.json()["detail"]
