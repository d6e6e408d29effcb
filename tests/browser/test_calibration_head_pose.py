"""The calibration wizard with a head-free participant and motion capture on the head (issue 14,
part 7), in Chromium against the real app on simulated devices: before Start the page says which
inputs it has (glints per eye, the head pose source and its rate); the console's own calibration
then maps pupils with the head pose, and the result says so."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request

pytestmark = pytest.mark.browser

TIME_SCALE = 4.0
# 60 s of path: the head must move while it is learnt (a voluntary movement every ~8 s).
CALIBRATION = {"duration_s": 60.0, "countdown_s": 1.0, "validation_points": 3, "validation_hold_s": 1.5}


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Any]]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-head-pose"),
        sim={"arm_model": "builtin", "time_scale": TIME_SCALE, "head_support": "free", "participant_seed": 3},
        calibration=CALIBRATION,
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    app = create_app(settings)
    with ServedApp(app) as served:
        yield served.url, app


def test_the_wizard_shows_its_inputs_and_calibrates_with_the_head_pose(
    console: tuple[str, Any], page: Any, artifacts: Path
) -> None:
    base, _app = console
    pid = api_request(base, "/participants", {"code": "HEAD1"})["id"]
    page.goto(f"{base}/calibration?participant_id={pid}", wait_until="domcontentloaded")
    summary = page.locator("#inputs-summary")
    summary.wait_for(timeout=30_000)
    page.wait_for_function(
        "() => /Head pose: sim-head, \\d+ Hz/.test(document.querySelector('#inputs-summary').textContent)",
        timeout=30_000,
    )
    text = summary.inner_text()
    assert "Glints: left eye" in text and "% of frames" in text
    flow.shot(page, artifacts, "head_01_inputs_before_start")

    api_request(base, "/calibration/session", {"participant_id": pid, "method": "gp"})
    deadline = time.monotonic() + 240.0
    while (p := api_request(base, "/calibration/session"))["state"] not in ("done", "failed", "cancelled"):
        assert time.monotonic() < deadline, f"the calibration did not finish: {p}"
        time.sleep(0.5)
    assert p["state"] == "done", p["message"]
    result = api_request(base, f"/calibrations/{p['calibration_id']}")
    assert result["inputs"] == "pupil+head", result
    page.reload(wait_until="domcontentloaded")
    page.wait_for_function(
        "() => /pupils and the head pose/.test(document.querySelector('#result-inputs').textContent)",
        timeout=30_000,
    )
    flow.shot(page, artifacts, "head_02_result_with_head_pose")
    assert page.js_errors == [], page.js_errors
