"""The clinician's journey through the console, step by step, shared by the browser tests.

Each step drives the page the way a clinician would (labels, buttons) and checks what
they should see. Screenshots are written to ``artifacts`` with the given prefix.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

LOCAL_HOSTS = {"127.0.0.1", "localhost"}


def block_internet(context: Any) -> list[str]:
    """Abort and record every request that would leave this machine (pages and iframes)."""
    outside: list[str] = []

    def handle(route: Any) -> None:
        url = route.request.url
        parsed = urlparse(url)
        if parsed.scheme in ("data", "blob", "about") or parsed.hostname in LOCAL_HOSTS:
            route.continue_()
        else:
            outside.append(url)
            route.abort()

    context.route("**/*", handle)
    return outside


def shot(page: Any, artifacts: Path, name: str, top: bool = True) -> Path:
    """A full-page screenshot; scrolled to the top first so the 3-D view is on screen and drawn."""
    path = artifacts / f"{name}.png"
    if top:
        page.evaluate("() => window.scrollTo(0, 0)")
        page.wait_for_timeout(800)
    page.screenshot(path=str(path), full_page=True)
    return path


def devices_page(page: Any, base: str, artifacts: Path, prefix: str) -> None:
    page.goto(base + "/", wait_until="domcontentloaded")
    page.locator("#devices tbody tr[data-device]").first.wait_for(timeout=30_000)
    assert page.locator("#devices .badge").count() >= 1
    shot(page, artifacts, f"{prefix}01_devices")


def create_participant(page: Any, base: str, code: str, artifacts: Path, prefix: str) -> None:
    page.goto(base + "/participants", wait_until="domcontentloaded")
    page.get_by_label("Code").fill(code)
    page.get_by_label("Notes").fill("Browser test participant; seated 60 cm from the table.")
    page.get_by_role("button", name="Create participant").click()
    row = page.locator(f'#participants tr[data-participant="{code}"]')
    row.wait_for(timeout=15_000)
    assert (
        row.get_by_role("link", name="Calibrate")
        .get_attribute("href")
        .startswith("/calibration?participant_id=")
    )
    # A duplicate code is refused with the API's message shown next to the field.
    page.get_by_label("Code").fill(code)
    page.get_by_role("button", name="Create participant").click()
    err = page.locator("#code-error")
    err.wait_for(state="visible", timeout=15_000)
    assert err.inner_text().strip(), "the duplicate-code error must say what to do"
    shot(page, artifacts, f"{prefix}02_participants")
    page.get_by_label("Code").fill("")


def open_calibration_for(page: Any, base: str, code: str) -> None:
    page.goto(base + "/participants", wait_until="domcontentloaded")
    page.locator(f'#participants tr[data-participant="{code}"]').get_by_role("link", name="Calibrate").click()
    page.wait_for_url(re.compile(r".*/calibration\?participant_id=\d+"))
    selected = page.locator("#participant option:checked").inner_text()
    assert code in selected, f"the participant from the link should be preselected, got {selected!r}"


def check_view3d(page: Any, timeout_ms: float = 90_000) -> None:
    """The embedded Viser view loads and draws (a canvas appears inside the iframe)."""
    frame = page.frame_locator("iframe#view3d")
    frame.locator("canvas").first.wait_for(state="attached", timeout=timeout_ms)


def open_participant_screen(page: Any) -> Any:
    """The "Open participant screen" button opens the participant's page in a new window."""
    with page.expect_popup() as popup_info:
        page.get_by_role("button", name=re.compile("Open participant screen")).click()
    screen = popup_info.value
    screen.set_viewport_size({"width": 1280, "height": 800})
    screen.wait_for_load_state()
    screen.get_by_role("button", name=re.compile("Tap to enable sound")).click()
    screen.get_by_role("button", name=re.compile("Sound on")).wait_for(timeout=10_000)
    return screen


def run_calibration(page: Any, artifacts: Path, prefix: str, timeout_ms: float) -> None:
    screen = open_participant_screen(page)
    page.bring_to_front()
    page.get_by_label("Gaussian process").check()
    page.get_by_role("button", name="Start calibration").click()
    # The participant's screen counts down (when the countdown is long enough to catch) ...
    try:
        screen.locator("#countdown").wait_for(state="visible", timeout=3_000)
        screen.screenshot(path=str(artifacts / f"{prefix}03a_participant_screen_countdown.png"))
    except Exception:  # a fast simulated clock may run the countdown out before the first poll
        pass
    # ... then tells them to follow the marker, in very large text.
    screen.wait_for_function("() => document.body.classList.contains('phase-trajectory')", timeout=timeout_ms)
    screen.wait_for_function(
        "() => /\\d+ points collected/.test(document.querySelector('#points').textContent)",
        timeout=timeout_ms,
    )
    size = screen.evaluate(
        "() => parseFloat(getComputedStyle(document.querySelector('#instruction')).fontSize)"
    )
    assert size >= 40, f"the participant's instruction must be very large, got {size}px"
    assert "Follow the marker" in screen.locator("#instruction").inner_text()
    screen.screenshot(path=str(artifacts / f"{prefix}03b_participant_screen_trajectory.png"))
    # Live progress on the clinician's page: a phase is highlighted and points are counted.
    page.wait_for_function(
        "() => document.querySelector('#steps li.now, #steps li.done') !== null", timeout=timeout_ms
    )
    page.wait_for_function(
        "() => parseInt(document.querySelector('#accepted').textContent) > 0", timeout=timeout_ms
    )
    shot(page, artifacts, f"{prefix}03_calibration_running")
    try:
        screen.wait_for_function(
            "() => ['phase-validation','phase-fitting','phase-done'].some(c => document.body.classList.contains(c))",
            timeout=timeout_ms,
        )
        # Phase and text read in one go: under load the next poll may change the phase in between.
        phase, detail = screen.evaluate(
            "() => [document.body.className, document.querySelector('#detail').textContent]"
        )
        if "phase-validation" in (phase or ""):
            assert re.search(r"Point \d+ of \d+", detail), detail
            screen.screenshot(path=str(artifacts / f"{prefix}03c_participant_screen_validation.png"))
    finally:
        screen.close()
    page.wait_for_function(
        "() => !document.querySelector('#results').hidden || document.querySelector('#run-message .notice-error, #run-message .notice-warn')",
        timeout=timeout_ms,
    )
    failure = page.locator("#run-message .notice")
    if failure.count() and not page.locator("#results").is_visible():
        shot(page, artifacts, f"{prefix}04_calibration_failed")
        raise AssertionError(f"the calibration did not finish: {failure.inner_text()}")
    # Results: both tables with the GP and the polynomial baseline side by side, both plots.
    for table in ("#table-split", "#table-validation"):
        headers = page.locator(f"{table} thead th").all_text_contents()
        assert any("Gaussian" in h for h in headers), headers
        assert any("Polynomial" in h for h in headers), headers
        assert page.locator(f"{table} tbody tr").count() >= 6
        assert re.search(r"\d", page.locator(f'{table} tr[data-metric="euclid"]').inner_text())
    # Issue 13: the GP gives a 95 % interval on the still points as on the path ...
    for table in ("#table-split", "#table-validation"):
        gp_cell = page.locator(f'{table} tr[data-metric="outside95"] td').nth(1).inner_text()
        assert re.fullmatch(r"\d+ of \d+", gp_cell), f"{table}: {gp_cell!r}"
    # ... and the result's counts of points start from the count the progress showed.
    accepted = re.sub(r"\D", "", page.locator("#accepted").inner_text())
    counts = page.locator("#result-points").inner_text()
    assert re.sub(r"\D", "", counts.split(" points accepted during the run")[0]) == accepted, (accepted, counts)
    assert "used" in counts and "70/30 split trains on" in counts, counts
    # Issue 14: the result says what the model maps; the simulated GT3D shows glints.
    inputs = page.locator("#result-inputs").inner_text()
    assert re.search(r"pupils and glints \(glints found in \d+ % of the frames\)", inputs), inputs
    for img in ("#plot-tvp", "#plot-hist"):
        page.wait_for_function(
            f"() => document.querySelector('{img}').complete && document.querySelector('{img}').naturalWidth > 0",
            timeout=60_000,
        )
    shot(page, artifacts, f"{prefix}04_calibration_result")


def accept_calibration(page: Any, artifacts: Path, prefix: str) -> None:
    page.get_by_role("button", name="Accept this calibration").click()
    page.locator("#result-status .badge-accepted").wait_for(timeout=15_000)
    link = page.get_by_role("link", name="Go to live control →")
    link.wait_for(timeout=15_000)
    shot(page, artifacts, f"{prefix}05_calibration_accepted")
    link.click()
    page.wait_for_url(re.compile(r".*/control\?participant_id=\d+"))


def wink_until_gripper_logged(page: Any, tries: int = 3) -> None:
    """Wink, as a participant would, until the log shows the gripper's action. A spontaneous
    blink already under way when the wink starts makes it a blink (both eyes shut), and a
    participant then winks again: up to ``tries`` winks."""
    for _ in range(tries):
        page.get_by_role("button", name="Wink right eye").click()
        try:
            page.wait_for_function("() => document.querySelector('#events .k-gripper') !== null", timeout=10_000)
            return
        except Exception:  # Playwright's TimeoutError: wink again
            continue
    raise AssertionError(f"{tries} winks, and no gripper action in the event log")


def wait_for_move(page: Any, timeout_ms: float) -> None:
    """Wait for the control page's last command to be a move; if none comes, fail with what the
    operator would read instead: the banner, the last refusal and the event log."""
    try:
        page.wait_for_function(
            "() => document.querySelector('#last-command').textContent.includes('Move')", timeout=timeout_ms
        )
    except Exception as exc:  # Playwright's TimeoutError
        seen = {
            sel: page.locator(sel).inner_text() for sel in ("#state-banner", "#gaze", "#last-refusal", "#events")
        }
        raise AssertionError(f"no move in {timeout_ms / 1000:.0f} s; the page showed {seen}") from exc


def live_control(page: Any, artifacts: Path, prefix: str, object_name: str | None, timeout_ms: float) -> None:
    page.get_by_role("button", name="Start live control").click()
    page.locator("#state-banner.state-running").wait_for(timeout=30_000)
    panel = page.locator("#sim-panel")
    panel.wait_for(state="visible", timeout=30_000)
    look = (
        panel.locator("#sim-objects button").first
        if object_name is None
        else panel.get_by_role("button", name=f"Look at {object_name}")
    )
    look.click()
    page.wait_for_function(
        "() => /\\(-?\\d/.test(document.querySelector('#gaze').textContent)", timeout=timeout_ms
    )
    wait_for_move(page, timeout_ms)
    shot(page, artifacts, f"{prefix}07_live_control")
    # A wink closes the gripper, and the event log says so.
    wink_until_gripper_logged(page)
    # The emergency stop by keyboard (Space) takes effect, then by the button.
    page.keyboard.press("Space")
    page.locator("#state-banner.state-estop").wait_for(timeout=15_000)
    assert page.get_by_role("button", name="Reset emergency stop").is_enabled()
    shot(page, artifacts, f"{prefix}08_emergency_stop")
    page.get_by_role("button", name="Reset emergency stop").click()
    # The reset starts nothing: live control is stopped until someone presses Start.
    page.locator("#state-banner.state-idle").wait_for(timeout=15_000)
    assert page.get_by_role("button", name="Start live control").is_enabled()
    page.get_by_role("button", name=re.compile("EMERGENCY STOP")).click()
    page.locator("#state-banner.state-estop").wait_for(timeout=15_000)
