"""The eye cameras' tuning page in Chromium against a hardware console whose GT3D cameras play
video files of synthetic IR eyes: the clinician sees each eye with its fitted pupil, loses the
pupil with a bad manual threshold, gets it back with the automatic one, draws a search rectangle."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim.eye_images import EyeImageParams, render_eye
from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request
from tests.hardware.video_files import write_video

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _eye_video(path: Path, seed: int) -> Path:
    image, _ = render_eye(
        EyeImageParams(pupil_radius_px=14.0, yaw_deg=6.0 * seed), np.random.default_rng(seed)
    )
    rng = np.random.default_rng(seed)
    frames = [
        np.clip(image.astype(np.int16) + rng.integers(-2, 3, image.shape), 0, 255).astype(np.uint8)
        for _ in range(20)
    ]
    return write_video(path, frames, 30.0)


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    data = tmp_path_factory.mktemp("vergence-eyecams")
    settings = Settings(
        data_dir=data, backend="hardware", server={"host": "127.0.0.1", "enable_viser": False}
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        left, right = _eye_video(data / "left.avi", 1), _eye_video(data / "right.avi", 2)
        options = {"left_source": str(left), "right_source": str(right), "fps": 30.0, "loop_files": True}
        api_request(
            served.url, "/devices/roles/gaze", {"driver": "gt3d-cameras", "options": options}, method="PUT"
        )
        yield served.url


def test_tune_the_pupil_detector_live(console: str, page: Any, artifacts: Path) -> None:
    flow.block_internet(page.context)
    page.goto(f"{console}/")
    gaze_row = page.locator('#roles tr[data-role="gaze"]')
    gaze_row.get_by_role("link", name="Tune pupils…").click()
    page.wait_for_url("**/devices/eye-cameras")
    left_fit = page.locator("#left-fit")
    page.wait_for_function("() => document.querySelector('#left-image').naturalWidth === 320")
    left_fit.get_by_text("Pupil at").wait_for()
    page.locator("#right-fit").get_by_text("Pupil at").wait_for()
    page.screenshot(path=str(artifacts / "eye-cameras.png"), full_page=True)

    # A manual threshold darker than any pupil: the detector finds nothing, and says so.
    page.locator("#left-auto").uncheck()
    page.locator("#left-threshold").fill("3")
    page.locator("#left-threshold").dispatch_event("input")
    left_fit.get_by_text("No pupil found").wait_for()
    assert api_request(console, "/devices/eye-cameras")[0]["settings"]["threshold"] == 3
    page.locator("#left-auto").check()
    left_fit.get_by_text("Pupil at").wait_for()

    # A search rectangle drawn on the image goes to the detector in camera pixels.
    box = page.locator("#left-image").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.2, box["y"] + box["height"] * 0.2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.8, box["y"] + box["height"] * 0.8, steps=5)
    page.mouse.up()
    page.locator("#left-roi").get_by_text("x 64").wait_for()
    roi = api_request(console, "/devices/eye-cameras")[0]["settings"]["roi"]
    assert roi[0] == pytest.approx(64, abs=3) and roi[2] == pytest.approx(192, abs=4)
    left_fit.get_by_text("Pupil at").wait_for()
    page.locator("#left-roi-clear").click()
    page.locator("#left-roi").get_by_text("Whole image").wait_for()
    assert page.js_errors == []  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def sim_console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-eyecams-sim"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def test_in_simulation_the_page_says_so_once_and_stops_asking(sim_console: str, page: Any) -> None:
    """Issue 13: in simulation the page showed broken images and asked for the cameras (a 409)
    four times a second. It shows the message only, and asks again when told to."""
    asked: list[int] = []

    def on_response(resp: Any) -> None:
        if resp.url.endswith("/api/v1/devices/eye-cameras"):
            asked.append(resp.status)

    page.on("response", on_response)
    page.goto(f"{sim_console}/devices/eye-cameras", wait_until="domcontentloaded")
    notice = page.locator("#cams-error .notice")
    notice.get_by_text("The eye cameras are not available").wait_for()
    assert "--hardware" in notice.inner_text() and "GT3D" in notice.inner_text()
    assert page.locator("img:visible").count() == 0, "no (broken) camera images without cameras"
    assert page.locator("#cams").is_hidden()
    # Long enough for the old page to have asked a dozen times more.
    page.wait_for_timeout(3000)
    assert asked == [409], asked

    with page.expect_response(lambda r: r.url.endswith("/api/v1/devices/eye-cameras")):
        page.get_by_role("button", name="Check again").click()
    page.wait_for_function("() => !document.querySelector('#cams-retry').disabled")
    assert asked == [409, 409], asked
    assert notice.get_by_text("The eye cameras are not available").is_visible()
    assert page.locator("img:visible").count() == 0
    page.wait_for_timeout(1000)
    assert asked == [409, 409], asked
    assert page.js_errors == [], page.js_errors
