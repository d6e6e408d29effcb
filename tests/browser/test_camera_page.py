"""The eye camera's calibration wizard in Chromium against the real app: rendered chessboards
of a known camera in, intrinsics and every picture with its corners out, accepted."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request
from tests.tracking.test_camera import PATTERN, SQUARE_MM, TRUE, _poses, _render

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-camera"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def test_calibrate_the_eye_camera_from_chessboard_pictures(console: str, page: Any, tmp_path: Path) -> None:
    outside = flow.block_internet(page.context)
    rng = np.random.default_rng(11)
    paths = []
    for i, (r, t) in enumerate(_poses()):
        p = tmp_path / f"board{i:02d}.png"
        cv2.imwrite(str(p), _render(r, t, rng))
        paths.append(str(p))
    page.goto(console + "/eye/camera", wait_until="domcontentloaded")
    assert page.locator('nav a[aria-current="page"]').inner_text().strip() == "Bionic eye"
    page.locator("#cal-table tbody", has_text="None yet").wait_for()

    # Too few pictures: said before anything is sent.
    page.get_by_label("Pictures").set_input_files(paths[:2])
    page.get_by_role("button", name="Calibrate").click()
    assert "at least 3 pictures" in page.locator("#cal-error").inner_text()

    page.get_by_label("Inner corners across").fill(str(PATTERN[0]))
    page.get_by_label("Inner corners down").fill(str(PATTERN[1]))
    page.get_by_label("Square size (mm)").fill(str(SQUARE_MM))
    page.get_by_label("Pictures").set_input_files(paths)
    page.get_by_role("button", name="Calibrate").click()
    page.locator("#result-verdict .notice-ok", has_text="A good fit").wait_for(timeout=60_000)
    focal = page.locator("#intrinsics tr", has_text="Focal length").locator("td").inner_text()
    fx = float(focal.split(",")[0])
    assert fx == pytest.approx(TRUE.fx_px, rel=0.01)
    assert page.locator(".cam-picture").count() == len(paths)
    page.wait_for_function(
        "() => [...document.querySelectorAll('.cam-picture img')].every((i) => i.complete && i.naturalWidth > 0)",
        timeout=30_000,
    )
    flow.shot(page, tmp_path, "camera_result")

    page.get_by_role("button", name="Accept").click()
    page.locator("#result-verdict .notice-ok", has_text="Accepted").wait_for()
    stored = api_request(console, "/camera-calibrations")
    assert [c["status"] for c in stored] == ["accepted"]
    assert page.locator("#cal-table tbody tr[data-calibration-id]").count() == 1
    assert outside == [], outside
    assert page.js_errors == [], page.js_errors
