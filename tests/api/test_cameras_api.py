"""The camera-calibration wizard's API on rendered chessboards of a known camera."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize
from tests.tracking.test_camera import PATTERN, SQUARE_MM, TRUE, _poses, _render

API = "/api/v1"


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c, "clinician")


@pytest.fixture(scope="module")
def pngs() -> list[bytes]:
    rng = np.random.default_rng(5)
    return [cv2.imencode(".png", _render(r, t, rng))[1].tobytes() for r, t in _poses()]


def _upload(client: TestClient, files: list[tuple[str, bytes]], **form: str):  # type: ignore[no-untyped-def]
    data = {"columns": str(PATTERN[0]), "rows": str(PATTERN[1]), "square_mm": str(SQUARE_MM), **form}
    return client.post(
        f"{API}/camera-calibrations",
        files=[("pictures", (name, raw, "image/png")) for name, raw in files],
        data=data,
    )


def test_calibrate_show_corners_and_accept(client: TestClient, pngs: list[bytes], tmp_path: Path) -> None:
    blank = cv2.imencode(".png", np.full((TRUE.height_px, TRUE.width_px, 3), 200, np.uint8))[1].tobytes()
    files = [(f"board{i:02d}.png", raw) for i, raw in enumerate(pngs)] + [("wall.png", blank)]
    r = _upload(client, files)
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["status"] == "pending" and out["verdict"] == "good" and out["rms_px"] < 0.5
    for got, true in ((out["fx_px"], TRUE.fx_px), (out["fy_px"], TRUE.fy_px), (out["u0_px"], TRUE.u0_px)):
        assert got == pytest.approx(true, rel=0.01)
    wall = out["pictures"][-1]
    assert (
        wall["name"] == "wall.png" and wall["found"] is False
    )  # the picture without a board is shown as such
    assert all(p["found"] for p in out["pictures"][:-1])
    jpg = client.get(out["pictures"][0]["url"])
    assert jpg.status_code == 200 and jpg.headers["content-type"] == "image/jpeg"
    drawn = cv2.imdecode(np.frombuffer(jpg.content, np.uint8), cv2.IMREAD_COLOR)
    assert drawn.shape == (TRUE.height_px, TRUE.width_px, 3)
    # Corners are drawn in colour on the grey board: the picture is no longer grey.
    assert np.abs(drawn[:, :, 2].astype(int) - drawn[:, :, 0].astype(int)).max() > 100
    accepted = client.post(f"{API}/camera-calibrations/{out['id']}/accept").json()
    assert accepted["status"] == "accepted"
    assert client.get(f"{API}/camera-calibrations").json()[0]["status"] == "accepted"


def test_bad_uploads_are_refused_with_the_pictures_name_and_nothing_is_stored(
    client: TestClient, pngs: list[bytes], tmp_path: Path
) -> None:
    r = _upload(client, [("a.png", pngs[0]), ("notes.txt", b"not an image")])
    assert r.status_code == 422 and "'notes.txt'" in r.json()["detail"]
    blank = cv2.imencode(".png", np.zeros((TRUE.height_px, TRUE.width_px, 3), np.uint8))[1].tobytes()
    r = _upload(client, [("a.png", pngs[0]), ("b.png", pngs[1]), ("dark.png", blank)])
    assert r.status_code == 422 and "only 2 of 3" in r.json()["detail"]
    small = cv2.imencode(".png", np.zeros((100, 100, 3), np.uint8))[1].tobytes()
    r = _upload(client, [("a.png", pngs[0]), ("small.png", small), ("b.png", pngs[1])])
    assert (
        r.status_code == 422
        and "'small.png'" in r.json()["detail"]
        and "differ in size" in r.json()["detail"]
    )
    assert _upload(client, [("a.png", pngs[0])], columns="1").status_code == 422
    assert client.get(f"{API}/camera-calibrations").json() == []
    leftovers = (
        list((tmp_path / "camera-calibrations").glob("*"))
        if (tmp_path / "camera-calibrations").exists()
        else []
    )
    assert leftovers == []
    assert client.get(f"{API}/camera-calibrations/9/pictures/0.jpg").status_code == 404
