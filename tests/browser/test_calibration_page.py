"""The calibration wizard in Chromium against the real app on simulated devices (issue 13).

The page announces the calibration's duration as computed from the configured path and still
points; Start over a result nobody has decided on asks first, and its "Reject it and start"
rejects that result in the store before the new run starts; the rejected samples say what
each reason means, as a share of all the samples, and whether that share is usual.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request

pytestmark = pytest.mark.browser

TIME_SCALE = 2.0
CALIBRATION = {"duration_s": 40.0, "countdown_s": 1.0, "validation_points": 3, "validation_hold_s": 1.5, "seed": 2}


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Any]]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-calibration"),
        sim={"arm_model": "builtin", "time_scale": TIME_SCALE},
        calibration=CALIBRATION,
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    app = create_app(settings)
    with ServedApp(app) as served:
        yield served.url, app


def _about(s: float) -> str:
    """The page's rounding: to 5 s, "about 3 min 15 s"."""
    r = max(5, math.floor(s / 5 + 0.5) * 5)  # as Math.round
    m, sec = divmod(r, 60)
    return f"about {m} min{f' {sec} s' if sec else ''}" if m else f"about {sec} s"


def test_the_page_announces_the_duration_computed_from_the_settings(console: tuple[str, Any], page: Any) -> None:
    from backend.calibration.trajectory import calibration_trajectory, min_jerk_durations_s, validation_points
    from backend.runtime.calibration_run import FITTING_ESTIMATE_S

    base, app = console
    volume = app.state.system.volume
    rng = np.random.default_rng(CALIBRATION["seed"])
    path = calibration_trajectory(volume, rng, target_duration_s=CALIBRATION["duration_s"])
    points = validation_points(volume, CALIBRATION["validation_points"], rng, trajectory=path)
    moves_s = float(np.sum(min_jerk_durations_s(np.vstack([path.waypoints_cm[-1], points]), 10.0)))
    still_s = moves_s + CALIBRATION["validation_points"] * CALIBRATION["validation_hold_s"]
    total_s = (CALIBRATION["countdown_s"] + path.duration_s + still_s) / TIME_SCALE + FITTING_ESTIMATE_S

    page.goto(base + "/calibration", wait_until="domcontentloaded")
    total = page.locator("#duration-total")
    total.wait_for(timeout=15_000)
    assert total.inner_text() == _about(total_s)
    text = page.locator("#duration").inner_text()
    assert "3 still points" in text and "following the moving marker" in text and "fitting" in text, text
    assert f"The simulation runs {TIME_SCALE:g}× faster than real time" in text, text
    # Nothing on the page still claims the old fixed duration.
    assert "two and a half minutes" not in page.content() and "2.5 min" not in page.content()


def test_start_over_a_pending_result_asks_then_rejects_it_and_the_samples_are_explained(
    console: tuple[str, Any], page: Any, artifacts: Path
) -> None:
    base, app = console
    store = app.state.store
    participant = store.create_participant("C01")
    pending = store.add_calibration(participant.id, "gp", b"model", {"method": "gp"}, 800, 1.9)

    page.goto(f"{base}/calibration?participant_id={participant.id}", wait_until="domcontentloaded")
    page.wait_for_function(f"() => document.querySelector('#participant').value === '{participant.id}'")
    page.get_by_role("button", name="Start calibration").click()
    confirm = page.get_by_role("alertdialog")
    confirm.wait_for(timeout=15_000)
    assert "The last calibration is awaiting review: reject it and start a new one?" in confirm.inner_text()
    assert f"#{pending.id}" in confirm.inner_text() and "1.9 cm" in confirm.inner_text()
    # The server refused to start: nothing runs and the result is untouched.
    assert api_request(base, "/calibration/session")["state"] == "idle"
    assert store.get_calibration(pending.id).status == "pending"
    flow.shot(page, artifacts, "calibration_pending_confirm")

    page.get_by_role("button", name="Reject it and start a new one").click()
    page.locator("#steps li.now").wait_for(timeout=30_000)
    assert store.get_calibration(pending.id).status == "rejected"
    assert api_request(base, "/calibration/session")["participant_id"] == participant.id

    # While the marker moves, samples are turned away: blinks (and lost frames) at least.
    page.locator('#rejected li[data-reason="blink_edge"], #rejected li[data-reason="pupil_invalid"]').first.wait_for(
        timeout=240_000
    )
    page.get_by_role("button", name="Cancel").click()
    page.locator("#run-message .notice-warn").wait_for(timeout=15_000)
    # Cancelled, the counts stand still: the page's lines are the server's counts.
    progress = api_request(base, "/calibration/session")
    assert progress["state"] == "cancelled"
    rejected = {k: n for k, n in progress["rejected"].items() if n > 0}
    total = progress["accepted_points"] + sum(rejected.values())
    page.wait_for_function(
        f"() => document.querySelectorAll('#rejected li[data-reason]').length === {len(rejected)}", timeout=15_000
    )
    assert f"of {total:,} camera samples" in page.locator("#rejected").inner_text()
    for reason, n in rejected.items():
        line = page.locator(f'#rejected li[data-reason="{reason}"]').inner_text()
        share = n / total
        pct = "under 1 %" if 0 < share < 0.01 else f"{math.floor(100 * share + 0.5)} %"  # as Math.round
        assert line.startswith(f"{n:,} ({pct})"), (reason, line)
        if reason != "rate_limit":
            assert re.search(r"usual \(up to \d+ %\)|more than usual \(over \d+ %\)", line), line
    blink = page.locator('#rejected li[data-reason="blink_edge"], #rejected li[data-reason="pupil_invalid"]').first
    assert re.search(r"blink", blink.inner_text(), re.I)
    flow.shot(page, artifacts, "calibration_rejected_samples")
    if "rate_limit" in rejected:
        assert "Not a quality problem" in page.locator('#rejected li[data-reason="rate_limit"]').inner_text()
    assert page.js_errors == [], page.js_errors
