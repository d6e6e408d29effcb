"""The JSON API against the real app (simulated devices, SQLite in a temp dir), loops not started."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


def test_devices_report_the_simulated_gaze_marker_and_arm(client: TestClient) -> None:
    devices = client.get("/api/v1/devices").json()
    kinds = " ".join(d["kind"] for d in devices)
    assert "gaze" in kinds and "marker" in kinds and "arm" in kinds
    assert all(d["health"] == "ok" for d in devices)


def test_participants_are_created_and_listed(client: TestClient) -> None:
    r = client.post("/api/v1/participants", json={"code": "P01", "notes": "left-eye dominant"})
    assert r.status_code == 201
    pid = r.json()["id"]
    assert [p["code"] for p in client.get("/api/v1/participants").json()] == ["P01"]
    assert client.get(f"/api/v1/participants/{pid}/calibrations").json() == []


@pytest.mark.parametrize(
    ("body", "status"),
    [({"code": "Jane Doe"}, 422), ({"code": ""}, 422), ({}, 422), ({"code": "x" * 40}, 422)],
)
def test_bad_participants_are_refused_with_a_reason(client: TestClient, body: dict[str, str], status: int) -> None:
    r = client.post("/api/v1/participants", json=body)
    assert r.status_code == status
    assert r.json()["detail"]


def test_a_duplicate_code_is_a_conflict(client: TestClient) -> None:
    client.post("/api/v1/participants", json={"code": "P02"})
    r = client.post("/api/v1/participants", json={"code": "P02"})
    assert r.status_code == 409 and "already exists" in r.json()["detail"]


def test_calibration_and_control_refuse_unknown_or_uncalibrated_participants(client: TestClient) -> None:
    assert client.post("/api/v1/calibration/session", json={"participant_id": 99}).status_code == 404
    assert client.post("/api/v1/calibration/session", json={"participant_id": 1, "method": "svm"}).status_code == 422
    pid = client.post("/api/v1/participants", json={"code": "P03"}).json()["id"]
    r = client.post("/api/v1/control/start", json={"participant_id": pid})
    assert r.status_code == 409 and "calibration" in r.json()["detail"]
    assert client.get("/api/v1/calibrations/5").status_code == 404
    assert client.post("/api/v1/calibration/session/cancel").status_code == 409


def test_idle_progress_and_control_state(client: TestClient) -> None:
    assert client.get("/api/v1/calibration/session").json()["state"] == "idle"
    state = client.get("/api/v1/control/state").json()
    assert state["running"] is False and state["estopped"] is False
    assert state["arm"]["gripper"] == "open"


def test_emergency_stop_latches_and_resets(client: TestClient) -> None:
    assert client.post("/api/v1/control/estop").json()["estopped"] is True
    assert client.get("/api/v1/control/state").json()["arm"]["stopped"] is True
    state = client.post("/api/v1/control/estop/reset").json()
    assert state["estopped"] is False and state["arm"]["stopped"] is False


def test_the_simulated_participant_can_be_directed(client: TestClient) -> None:
    objects = client.get("/api/v1/sim").json()["objects"]
    assert objects
    name = objects[0]["name"]
    assert client.post("/api/v1/sim/look", json={"target": name}).json()["attending"] == name
    r = client.post("/api/v1/sim/look", json={"target": "unicorn"})
    assert r.status_code == 404 and name in r.json()["detail"]
    assert client.post("/api/v1/sim/wink", json={"eye": "middle"}).status_code == 422
    assert client.post("/api/v1/sim/wink", json={"eye": "left", "duration_s": 0.4}).status_code == 200


def test_pages_render_and_openapi_is_published(client: TestClient) -> None:
    for path in ("/", "/participants", "/calibration", "/calibration/participant", "/control"):
        r = client.get(path)
        assert r.status_code == 200 and "<html" in r.text.lower(), path
    spec = client.get("/api/v1/openapi.json").json()
    assert "/api/v1/calibration/session" in spec["paths"]
