"""GET /calibration/inputs against the real app on simulated devices (loops not started; the
world stepped in simulated time): what the wizard shows before Start."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.runtime.calibration_inputs import HEAD_MOTION_TOLERANCE
from backend.runtime.system import VergenceSystem
from tests.authn import authorize


def _client(tmp_path: Path, inputs: str = "auto", **sim: Any) -> Iterator[TestClient]:
    settings = Settings(
        data_dir=tmp_path,
        sim={"arm_model": "builtin", "participant_seed": 4, **sim},
        calibration={"inputs": inputs},
        server={"enable_viser": False},
    )
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


def _system(client: TestClient) -> VergenceSystem:
    return client.app.state.system  # type: ignore[attr-defined,no-any-return]


@pytest.fixture
def chin_rest(tmp_path: Path) -> Iterator[TestClient]:
    yield from _client(tmp_path)


def test_the_inputs_say_glints_per_eye_and_the_head_pose_source(chin_rest: TestClient) -> None:
    before = chin_rest.get("/api/v1/calibration/inputs").json()
    assert before["frames"] == 0 and "eye cameras" in before["warning"]
    _system(chin_rest).step_sim(3.5)
    r = chin_rest.get("/api/v1/calibration/inputs")
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["frames"] > 100
    # The simulated cameras find a glint in nearly every frame (1 % missed, blinks aside).
    assert got["glint_share_left"] > 0.9 and got["glint_share_right"] > 0.9
    assert got["head_pose_source"] == "sim-head"
    assert got["head_pose_rate_hz"] == pytest.approx(_system(chin_rest).gaze.nominal_rate_hz, rel=0.05)
    # 'auto' with a head pose source takes it only for a head that moves enough to learn its
    # geometry from; a head held on the chin rest is calibrated on glints, and the page says so.
    assert got["mode"] == "pupil+cr" and got["tolerance_mm"] == HEAD_MOTION_TOLERANCE["pupil+cr"][0]
    assert "uses the head pose if the head moves at least 5 mm" in got["note"]
    assert "held still is calibrated on pupils with glints" in got["note"]
    # On the chin rest the head stays within tenths of a millimetre: nothing to warn about.
    assert got["head_translation_mm"] < 0.5 and got["head_rotation_deg"] < 1.0
    assert got["warning"] == ""


def test_a_moving_head_on_pupils_alone_is_warned_about_with_what_to_do(tmp_path: Path) -> None:
    for client in _client(tmp_path, head_support="free", inputs="pupil"):
        system = _system(client)
        got: dict[str, Any] = {}
        for _ in range(10):  # the free head drifts by millimetres and moves now and then
            system.step_sim(1.0)
            got = client.get("/api/v1/calibration/inputs").json()
            if got["warning"]:
                break
        assert got["mode"] == "pupil" and got["tolerance_mm"] == 0.5
        assert got["head_translation_mm"] > 0.5 or got["head_rotation_deg"] > 1.0
        warning = got["warning"]
        assert "The head moved" in warning and "pupils alone tolerates 0.5 mm" in warning
        assert "rest their head on the chin rest" in warning and "choose a mode with head pose" in warning


def test_a_head_free_participant_is_calibrated_with_the_head_pose_and_told_to_move_a_little(tmp_path: Path) -> None:
    for client in _client(tmp_path, head_support="free"):
        system = _system(client)
        got: dict[str, Any] | None = None
        # Until a voluntary head movement falls in the window, the head may be still.
        for _ in range(20):
            system.step_sim(1.0)
            got = client.get("/api/v1/calibration/inputs").json()
            if got["mode"] == "head_pose":
                break
        assert got is not None and got["mode"] == "head_pose", got
        assert got["head_translation_mm"] >= 5.0
        assert "move their head a little" in got["note"]
