"""The bionic eye's live page in Chromium against the real app: start the simulated rig with the
particle filter, see the camera with the tracker's box and the error plot, stop it with Escape."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request, free_port

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-eye"),
        sim={"arm_model": "builtin"},
        server={
            "host": "127.0.0.1",
            "enable_viser": True,
            "viser_port": free_port(),
            "eye_viser_port": free_port(),
        },
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def test_the_eye_tracks_live_and_the_emergency_stop_holds_it(console: str, page: Any, tmp_path: Path) -> None:
    outside = flow.block_internet(page.context)
    page.goto(console + "/eye", wait_until="domcontentloaded")
    assert page.locator('nav a[aria-current="page"]').inner_text().strip() == "Bionic eye"
    page.get_by_role("button", name="Start").click()
    # The camera shows frames, the tracker's box is drawn, and frames are scored.
    page.wait_for_function(
        "() => { const i = document.querySelector('#eye-frame'); return i.complete && i.naturalWidth === 320; }",
        timeout=60_000,
    )
    page.locator('#eye-overlay rect[data-box="1"]').wait_for(timeout=30_000)
    assert page.locator("#eye-overlay circle.eye-particle").count() > 10  # the filter's particles are drawn
    page.wait_for_function(
        "() => document.querySelector('#stats tr td.num').textContent.trim().endsWith('%')", timeout=60_000
    )
    page.wait_for_function(
        "() => document.querySelectorAll('#err-plot polyline').length === 2", timeout=30_000
    )
    flow.check_view3d(page)  # the eye's own 3-D view (base, eye, frustum, person) is embedded
    state = api_request(console, "/eye/state")
    assert state["running"] and state["tracker"] == "pf" and state["vor"] is True
    assert state["share_within_px"] is not None and state["share_within_px"] > 0.9
    flow.shot(page, tmp_path, "eye_live")

    page.keyboard.press("Escape")
    page.locator("#run-msg .notice-error", has_text="Emergency stop").wait_for()
    page.wait_for_function("() => !document.querySelector('#estop-reset').disabled", timeout=30_000)
    stopped = api_request(console, "/eye/state")
    assert stopped["estopped"] and not stopped["running"]
    assert page.get_by_role("button", name="Start").is_disabled()
    page.get_by_role("button", name="Reset emergency stop").click()
    page.wait_for_function("() => !document.querySelector('#start').disabled")
    assert outside == [], outside
    assert page.js_errors == [], page.js_errors
