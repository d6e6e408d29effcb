"""The NASA-TLX questionnaire page in Chromium against the real app: six scales filled with the
mouse and the keyboard, the 15 pairwise comparisons, review, submit; the API holds the
response with the hand-computed raw and weighted scores; a refused submission shows the
server's sentence; the results mode draws the per-subroutine chart (paper 001, Fig. 4)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request

pytestmark = [pytest.mark.browser, pytest.mark.slow]

RATINGS = {"mental": 70, "physical": 20, "temporal": 45, "performance": 30, "effort": 60, "frustration": 10}
PREFERENCE = ["mental", "effort", "temporal", "performance", "frustration", "physical"]


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-tlx"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def _value(page: Any) -> str:
    return str(page.locator("#tlx-value").inner_text())


def test_fill_six_scales_and_fifteen_pairs_and_submit(console: str, page: Any, artifacts: Path) -> None:
    outside = flow.block_internet(page.context)
    pid = api_request(console, "/participants", {"code": "X01"})["id"]
    page.goto(f"{console}/tlx?participant_id={pid}&subroutine=2&pairs=1", wait_until="domcontentloaded")
    title = page.locator("#tlx-title")

    # Mental Demand with the mouse: a tick, then Next.
    title.filter(has_text="Mental Demand").wait_for()
    assert page.locator("#tlx-next").is_disabled()  # nothing chosen yet
    assert page.locator(".tlx-tick").count() == 21
    box = page.locator('.tlx-tick[data-value="70"]').bounding_box()
    assert box is not None and box["height"] >= 100 and box["width"] >= 44, box
    next_box = page.locator("#tlx-next").bounding_box()
    assert next_box is not None and next_box["height"] >= 64, next_box
    page.locator('.tlx-tick[data-value="70"]').click()
    assert _value(page) == "70"
    flow.shot(page, artifacts, "tlx01_scale")
    page.locator("#tlx-next").click()

    # Physical Demand with the keyboard: the first arrow press starts at 50; six steps down; Enter.
    title.filter(has_text="Physical Demand").wait_for()
    page.keyboard.press("ArrowRight")
    assert _value(page) == "50"
    for _ in range(6):
        page.keyboard.press("ArrowLeft")
    assert _value(page) == "20"
    page.keyboard.press("Enter")

    # Temporal Demand: a tick and the − button.
    title.filter(has_text="Temporal Demand").wait_for()
    page.locator('.tlx-tick[data-value="50"]').click()
    page.get_by_role("button", name="Lower (−5)").click()
    assert _value(page) == "45"
    # Back keeps the earlier answer; Enter goes on again.
    page.locator("#tlx-back").click()
    title.filter(has_text="Physical Demand").wait_for()
    assert _value(page) == "20"
    page.keyboard.press("Enter")
    title.filter(has_text="Temporal Demand").wait_for()
    assert _value(page) == "45"
    page.locator("#tlx-next").click()

    # Performance: the page says that low is good here; keyboard Home, then up six.
    title.filter(has_text="Performance").wait_for()
    assert "LOW is good" in page.locator("#tlx-perf-note").inner_text()
    assert "null" not in page.locator("#tlx-screen").inner_text()
    assert page.locator(".tlx-anchor.low").inner_text() == "Perfect"
    assert page.locator(".tlx-anchor.high").inner_text() == "Failure"
    page.keyboard.press("Home")
    for _ in range(6):
        page.keyboard.press("ArrowUp")
    assert _value(page) == "30"
    page.keyboard.press("Enter")

    title.filter(has_text="Effort").wait_for()
    page.locator('.tlx-tick[data-value="60"]').click()
    page.keyboard.press("Enter")

    title.filter(has_text="Frustration").wait_for()
    page.keyboard.press("End")
    for _ in range(18):
        page.keyboard.press("ArrowDown")
    assert _value(page) == "10"
    page.locator("#tlx-next").click()

    # The 15 pairs: odd ones with the mouse, even ones with the arrow keys.
    rank = {k: i for i, k in enumerate(PREFERENCE)}
    for i in range(15):
        page.locator(".tlx-question", has_text=f"Comparison {i + 1} of 15").wait_for()
        left, right = (page.locator(".tlx-choice").nth(j).get_attribute("data-key") for j in (0, 1))
        pick_left = rank[left] < rank[right]
        if i == 0:
            cbox = page.locator(".tlx-choice").first.bounding_box()
            assert cbox is not None and cbox["height"] >= 200 and cbox["width"] >= 400, cbox
            flow.shot(page, artifacts, "tlx02_pair")
        if i % 2 == 0:
            page.locator(".tlx-choice").nth(0 if pick_left else 1).click()
        else:
            page.keyboard.press("ArrowLeft" if pick_left else "ArrowRight")

    page.locator(".tlx-title", has_text="Check your answers").wait_for()
    for key, value in RATINGS.items():
        assert page.locator(f'.tlx-review tr[data-key="{key}"] td.num').inner_text() == str(value)
    flow.shot(page, artifacts, "tlx03_review")
    page.locator("#tlx-next", has_text="Submit").click()
    page.locator("#tlx-thanks").wait_for()
    assert "raw TLX 39.2, weighted TLX 53.0" in page.locator("#tlx-score").inner_text()
    flow.shot(page, artifacts, "tlx04_thanks")

    stored = api_request(console, f"/tlx/responses?participant_id={pid}")
    assert len(stored) == 1
    r = stored[0]
    assert r["ratings"] == RATINGS and r["subroutine"] == 2
    assert r["raw"] == pytest.approx(235 / 6) and r["weighted"] == pytest.approx(53.0)
    assert r["weights"] == {
        "mental": 5,
        "physical": 0,
        "temporal": 3,
        "performance": 2,
        "effort": 4,
        "frustration": 1,
    }

    # Results mode: the Fig. 4 chart, one bar per subroutine for each subscale.
    api_request(
        console,
        "/tlx/responses",
        {"participant_id": pid, "subroutine": 3, "ratings": dict.fromkeys(RATINGS, 25)},
    )
    page.goto(f"{console}/tlx?results=1&participant_id={pid}", wait_until="domcontentloaded")
    page.locator("#tlx-chart").wait_for()
    assert page.locator('#tlx-chart rect[data-cat="mental"]').count() == 2
    assert page.locator('#tlx-summary tr[data-subroutine="3"]').count() == 1
    flow.shot(page, artifacts, "tlx05_results")
    assert not page.js_errors, page.js_errors
    assert not outside, outside


def test_a_refused_submission_shows_the_servers_sentence(console: str, page: Any) -> None:
    page.goto(f"{console}/tlx?participant_id=9999", wait_until="domcontentloaded")
    for _ in range(6):
        page.locator(".tlx-tick").first.wait_for()
        page.locator('.tlx-tick[data-value="40"]').click()
        page.keyboard.press("Enter")
    page.locator("#tlx-next", has_text="Submit").click()
    err = page.locator("#tlx-error")
    err.wait_for(state="visible")
    text = err.inner_text()
    assert "Participant 9999 does not exist" in text and "press Submit again" in text
    assert page.locator("#tlx-next", has_text="Submit").is_enabled()  # answers kept, can retry

    page.goto(f"{console}/tlx", wait_until="domcontentloaded")
    page.locator("#tlx-error").wait_for(state="visible")
    assert "not linked to a participant" in page.locator("#tlx-error").inner_text()
    assert not page.js_errors, page.js_errors
