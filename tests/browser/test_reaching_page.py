"""The guided-reaching page (paper 001) in Chromium, against the real app on the simulated rig.

A clinician sees the paper's gaze buttons, drags L elsewhere with the mouse, saves, and finds
it there after a reload (and in the API); a dwell time the server refuses shows the server's
sentence and is not saved; a run of subroutine 2 appears in the results when it finishes;
the emergency stop during a second run shows the stopped state.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-reaching"),
        # A run of 4 reaches in a few seconds of wall time.
        sim={"arm_model": "builtin", "time_scale": 100.0},
        reaching={"cycles": 1, "blocks": 1, "random_between": 1},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    # The reaching runner has its own thread; the live-control device loops are not needed.
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def _button(base: str, name: str) -> dict[str, Any]:
    ws = api_request(base, "/reaching/workspace")
    return next(b for b in ws["layout"]["buttons"] if b["name"] == name)


def test_layout_editor_run_results_and_emergency_stop(console: str, page: Any, tmp_path: Path) -> None:
    outside = flow.block_internet(page.context)
    pid = api_request(console, "/participants", {"code": "R01"})["id"]

    page.goto(console + "/reaching", wait_until="domcontentloaded")
    svg = page.locator("#layout-svg")
    for name in ("L", "S", "RP"):
        svg.locator(f'.gbtn[data-name="{name}"] rect.gbtn-rect').wait_for()
    assert page.locator("#layout-status").inner_text().startswith("The paper's layout")
    before = _button(console, "L")
    assert (before["x_px"], before["y_px"], before["width_px"]) == (85, 656, 171)
    # The paper's S sits where Python's round puts it (half to even), not half up.
    assert float(svg.locator('.gbtn[data-name="S"] rect.gbtn-rect').get_attribute("x")) == 426

    # Drag L with the mouse to the left of the plane, half-way down (clear of the targets).
    svg.locator('.gbtn[data-name="L"]').scroll_into_view_if_needed()
    box = svg.bounding_box()
    assert box is not None
    scale = box["width"] / 1024
    goal_centre = (110.0, 500.0)
    start = (before["x_px"] + before["width_px"] / 2, before["y_px"] + before["height_px"] / 2)
    page.mouse.move(box["x"] + start[0] * scale, box["y"] + start[1] * scale)
    page.mouse.down()
    page.mouse.move(box["x"] + goal_centre[0] * scale, box["y"] + goal_centre[1] * scale, steps=12)
    page.mouse.up()
    assert page.locator("#layout-status").inner_text() == "Unsaved changes"
    moved_x = float(svg.locator('.gbtn[data-name="L"] rect.gbtn-rect').get_attribute("x"))
    moved_y = float(svg.locator('.gbtn[data-name="L"] rect.gbtn-rect').get_attribute("y"))
    assert moved_x == int(moved_x) and moved_y == int(moved_y), "positions snap to whole pixels"
    assert abs(moved_x - (goal_centre[0] - before["width_px"] / 2)) <= 3
    assert abs(moved_y - (goal_centre[1] - before["height_px"] / 2)) <= 3
    # The arrow keys nudge the selected button by a pixel.
    page.keyboard.press("ArrowRight")
    assert float(svg.locator('.gbtn[data-name="L"] rect.gbtn-rect').get_attribute("x")) == moved_x + 1
    moved_x += 1
    page.get_by_role("button", name="Save layout").click()
    page.locator("#layout-error .notice-ok").wait_for()
    assert page.locator("#layout-status").inner_text() == "Saved"
    saved = _button(console, "L")
    assert (saved["x_px"], saved["y_px"]) == (moved_x, moved_y)

    page.reload(wait_until="domcontentloaded")
    rect = svg.locator('.gbtn[data-name="L"] rect.gbtn-rect')
    rect.wait_for()
    assert (float(rect.get_attribute("x")), float(rect.get_attribute("y"))) == (moved_x, moved_y)
    assert page.locator("#layout-status").inner_text() == "Saved layout of this study"

    # A dwell time of 0.1 s: the server's sentence next to the form, nothing saved, edits kept.
    svg.locator('.gbtn[data-name="S"] rect.gbtn-rect').click()
    page.get_by_label("Dwell time (s)").fill("0.1")
    page.get_by_role("button", name="Save layout").click()
    err = page.locator("#layout-error .notice-error")
    err.wait_for()
    assert "dwell time must be 0.2-5.0 s" in err.inner_text()
    assert _button(console, "S")["dwell_s"] == 1.0
    assert page.get_by_label("Dwell time (s)").input_value() == "0.1"
    assert page.locator("#layout-status").inner_text() == "Unsaved changes"
    flow.shot(page, tmp_path, "reaching_refused_layout", top=False)
    page.once("dialog", lambda d: d.accept())
    page.get_by_role("button", name="Discard changes").click()
    page.wait_for_function("() => document.querySelector('#layout-status').textContent !== 'Unsaved changes'")

    # Measure the plane by touching its corners: the status says how well they fit.
    assert "Not measured" in page.locator("#plane-status").inner_text()
    page.get_by_role("button", name="Measure the plane").click()
    page.wait_for_function(
        "() => document.querySelector('#plane-status').textContent.startsWith('Measured')", timeout=60_000
    )
    assert "mm (RMS)" in page.locator("#plane-status").inner_text()
    assert api_request(console, "/reaching/workspace")["plane_measured"]

    # A run of subroutine 2; the click also unlocks the page's sound.
    page.get_by_label("Participant", exact=True).select_option(label="R01")
    page.locator("#sub-2").check()
    page.get_by_role("button", name="Start run").click()
    page.wait_for_function("() => document.querySelector('#audio-hint').hidden")
    page.locator("#results-table tbody tr[data-run-id]").wait_for(timeout=40_000)
    row = page.locator("#results-table tbody tr[data-run-id]").first
    assert "with robot support" in row.inner_text() and "100.0 %" in row.inner_text()
    assert page.locator("#selections li[data-kind]").count() >= 1, "the selections are logged"
    assert int(page.locator("#selections").get_attribute("data-beeps") or 0) >= 1, "and beeped"
    assert page.locator("#chart-total rect[data-subroutine='2']").count() == 1
    assert page.locator("#chart-reach circle.reach-dot").count() == 4
    assert "finished and saved" in page.locator("#state-banner").inner_text()
    runs = api_request(console, f"/reaching/results?participant_id={pid}")
    assert len(runs) == 1 and runs[0]["subroutine"] == 2
    # The run's row hands the participant the NASA-TLX questionnaire for this run.
    tlx = page.locator("#results-table a", has_text="NASA-TLX").first.get_attribute("href") or ""
    assert (
        f"reaching_run_id={runs[0]['id']}" in tlx and "subroutine=2" in tlx and f"participant_id={pid}" in tlx
    )
    flow.shot(page, tmp_path, "reaching_after_run")

    # A second run, stopped by the emergency stop.
    page.get_by_role("button", name="Start run").click()
    page.get_by_role("button", name=re.compile("EMERGENCY STOP")).click()
    page.locator("#state-banner.state-estop").wait_for(timeout=15_000)
    page.wait_for_function(
        "() => document.querySelector('#state-banner').textContent.includes('EMERGENCY STOP active')"
    )
    assert page.get_by_role("button", name="Reset emergency stop").is_enabled()
    assert page.get_by_role("button", name="Start run").is_disabled()
    assert api_request(console, "/reaching/state")["estopped"]
    shot = flow.shot(page, tmp_path, "reaching_estop")
    print(f"screenshots: {shot.parent}")
    if page.get_by_role("button", name="Stop run").is_enabled():  # the fast clock may have ended it
        page.get_by_role("button", name="Stop run").click()
    page.get_by_role("button", name="Reset emergency stop").click()
    page.wait_for_function(
        "() => !document.querySelector('#state-banner').classList.contains('state-estop')", timeout=15_000
    )
    assert page.get_by_role("button", name="Start run").is_enabled()
    assert outside == [], f"the page tried to reach the internet: {outside}"
    assert page.js_errors == [], page.js_errors


@pytest.fixture(scope="module")
def paced_console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A run at twice real time: slow enough that the page's polls see it between reaches."""
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-reaching-paced"),
        sim={"arm_model": "builtin", "time_scale": 2.0},
        reaching={"cycles": 1, "blocks": 1, "random_between": 1},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def test_the_banner_follows_the_run(paced_console: str, page: Any) -> None:
    """Issue 13: the banner said "Idle — waiting…" for a whole run while the progress counted
    the reaches. Every banner shown while the run goes on names the lit target and the reach
    that the progress beside it shows (the arm's mode alone is idle between reaches)."""
    api_request(paced_console, "/participants", {"code": "R02"})
    page.goto(paced_console + "/reaching", wait_until="domcontentloaded")
    page.get_by_label("Participant", exact=True).select_option(label="R02")
    page.locator("#sub-2").check()
    # Every banner the page renders, with the progress rendered with it (same state).
    page.evaluate(
        """() => {
          window.banners = [];
          const b = document.querySelector('#state-banner');
          new MutationObserver(() => window.banners.push({
            text: b.textContent, mode: b.dataset.mode,
            done: document.querySelector('#done').textContent,
            lit: document.querySelector('#lit').textContent,
          })).observe(b, { attributes: true, childList: true, characterData: true, subtree: true });
        }"""
    )
    page.get_by_role("button", name="Start run").click()
    page.locator("#results-table tbody tr[data-run-id]").wait_for(timeout=120_000)
    page.wait_for_function("() => document.querySelector('#state-banner').textContent.includes('finished and saved')")
    seen = page.evaluate("() => window.banners")
    during = [r for r in seen if r["mode"]]  # data-mode is set only while a run goes on
    assert during, f"no banner was shown during the run: {seen}"
    waiting = 0
    for r in during:
        done, total = (int(x) for x in r["done"].split(" of "))
        assert "Idle" not in r["text"], r
        if r["lit"] != "–":
            assert f"arget {r['lit']}" in r["text"] and f"reach {done + 1} of {total}" in r["text"], r
            waiting += r["text"].startswith(f"Target {r['lit']} is lit")
        else:
            assert f"{done} of {total} reached" in r["text"], r
    assert waiting, f"the wait for a fixation on the lit target was never shown: {during}"
    assert page.js_errors == [], page.js_errors
