"""The device manager through the API: the catalogue, the choice of driver per role, and the
refusals that keep a rig safe (simulated console; hardware backend without devices)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize


def _client(tmp_path: Path, backend: str) -> TestClient:
    settings = Settings(
        data_dir=tmp_path, backend=backend, sim={"arm_model": "builtin"}, server={"enable_viser": False}
    )
    return TestClient(create_app(settings, start_threads=False))


@pytest.fixture
def sim_client(tmp_path: Path) -> Iterator[TestClient]:
    with _client(tmp_path, "sim") as c:
        yield authorize(c)


@pytest.fixture
def hw_client(tmp_path: Path) -> Iterator[TestClient]:
    with _client(tmp_path, "hardware") as c:
        yield authorize(c)


def test_the_catalogue_lists_every_driver_by_role_with_why_it_cannot_be_used(sim_client: TestClient) -> None:
    cat = sim_client.get("/api/v1/devices/catalogue").json()
    assert cat["backend"] == "sim" and cat["editable"] is False
    by_key = {d["key"]: d for d in cat["drivers"]}
    assert {"widowx-armlink", "microstrain-3dm-gx3", "lsl-gaze", "natnet-optitrack", "tobii-pro"} <= set(
        by_key
    )
    tobii = by_key["tobii-pro"]
    assert tobii["role"] == "gaze" and tobii["usable"] is False
    assert "pip install tobii-research" in tobii["reason"]
    for d in cat["drivers"]:
        assert d["usable"] or d["reason"], f"{d['key']} is unusable without saying why"
    assert isinstance(cat["serial_ports"], list) and isinstance(cat["cameras"], list)


def test_the_simulated_console_shows_its_twins_and_refuses_driver_choices(sim_client: TestClient) -> None:
    roles = {r["role"]: r for r in sim_client.get("/api/v1/devices/roles").json()}
    assert set(roles) == {"gaze", "marker", "head_pose", "arm"}
    assert all(r["driver"] == "sim" and r["device"]["health"] == "ok" for r in roles.values())
    r = sim_client.put("/api/v1/devices/roles/arm", json={"driver": "widowx-armlink", "options": {}})
    assert r.status_code == 409
    assert "vergence serve --hardware" in r.json()["detail"]


def test_a_hardware_console_starts_with_no_devices_and_says_what_to_do(hw_client: TestClient) -> None:
    roles = {r["role"]: r for r in hw_client.get("/api/v1/devices/roles").json()}
    assert {"arm", "gaze", "marker", "head_pose", "imu", "eye_camera"} <= set(roles)
    assert all(r["state"] == "unassigned" for r in roles.values())
    assert roles["head_pose"]["label"] == "Head pose (motion capture on the head)"
    assert roles["arm"]["device"]["health"] == "disconnected"
    assert "Devices page" in hw_client.get("/api/v1/devices").json()[0]["detail"]
    # Nothing to calibrate with: refused with what to connect, not a crash.
    pid = hw_client.post("/api/v1/participants", json={"code": "P01"}).json()["id"]
    r = hw_client.post("/api/v1/calibration/session", json={"participant_id": pid})
    assert r.status_code == 409, r.text
    assert "connect these on the Devices page first" in r.json()["detail"]


@pytest.mark.parametrize(
    ("role", "body", "needle"),
    [
        ("arm", {"driver": "no-such-driver"}, "unknown driver"),
        ("gaze", {"driver": "widowx-armlink"}, "driver for the robot arm, not for"),
        ("gaze", {"driver": "tobii-pro"}, "pip install tobii-research"),
        ("nose", {"driver": "widowx-armlink"}, ""),
    ],
)
def test_bad_driver_choices_are_refused_with_a_reason_and_nothing_is_saved(
    hw_client: TestClient, tmp_path: Path, role: str, body: dict[str, str], needle: str
) -> None:
    r = hw_client.put(f"/api/v1/devices/roles/{role}", json=body)
    assert r.status_code == 422, r.text
    assert needle in json.dumps(r.json()["detail"])
    assert not (tmp_path / "devices.json").exists()


def test_an_unreadable_device_file_is_reported_and_kept(tmp_path: Path) -> None:
    (tmp_path / "devices.json").write_text("{not json")
    with _client(tmp_path, "hardware") as c:
        cat = authorize(c).get("/api/v1/devices/catalogue").json()
    assert "could not be read" in cat["config_error"]
    assert (tmp_path / "devices.json").read_text() == "{not json"


def test_pupil_tuning_needs_the_gt3d_cameras_and_says_how_to_get_them(hw_client: TestClient) -> None:
    r = hw_client.get("/api/v1/devices/eye-cameras")
    assert r.status_code == 409
    assert "GT3D eye cameras" in r.json()["detail"] and "Devices page" in r.json()["detail"]
    assert hw_client.get("/api/v1/devices/eye-cameras/left/image.jpg").status_code == 409
    bad = hw_client.put("/api/v1/devices/eye-cameras/left/settings", json={"threshold": 300})
    assert bad.status_code == 422
    assert hw_client.put("/api/v1/devices/eye-cameras/middle/settings", json={}).status_code == 422
