"""The calibration API against the real app (simulated devices, SQLite in a temp dir), loops not
started: results awaiting review are not buried, and the announced duration is the run's."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.calibration.trajectory import calibration_trajectory, min_jerk_durations_s, validation_points
from backend.config import Settings
from backend.runtime.calibration_run import FITTING_ESTIMATE_S
from tests.authn import authorize

CALIBRATION = {"duration_s": 30.0, "countdown_s": 2.0, "validation_points": 4, "validation_hold_s": 1.5, "seed": 5}


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(
        data_dir=tmp_path,
        sim={"arm_model": "builtin", "time_scale": 2.0},
        calibration=CALIBRATION,
        server={"enable_viser": False},
    )
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


def _pending(client: TestClient, pid: int) -> int:
    """A finished calibration nobody has decided on, as a run stores it."""
    store = client.app.state.store  # type: ignore[attr-defined]
    return int(store.add_calibration(pid, "gp", b"model", {"method": "gp"}, 500, 1.8).id)


def test_a_result_awaiting_review_is_not_buried_under_a_new_run(client: TestClient) -> None:
    pid = client.post("/api/v1/participants", json={"code": "P11"}).json()["id"]
    first = _pending(client, pid)

    r = client.post("/api/v1/calibration/session", json={"participant_id": pid})
    assert r.status_code == 409
    detail = r.json()["detail"]
    assert f"calibration #{first}" in detail and "awaiting review" in detail
    assert "accept or reject it first" in detail and f"/api/v1/calibrations/{first}/reject" in detail
    # Nothing started and nothing changed.
    assert client.get("/api/v1/calibration/session").json()["state"] == "idle"
    assert [(c["id"], c["status"]) for c in client.get(f"/api/v1/participants/{pid}/calibrations").json()] == [
        (first, "pending")
    ]

    # Rejected explicitly, the new run starts (what the page's "Reject it and start" and Redo do).
    assert client.post(f"/api/v1/calibrations/{first}/reject").json()["status"] == "rejected"
    r = client.post("/api/v1/calibration/session", json={"participant_id": pid})
    assert r.status_code == 200 and r.json()["state"] == "preparing"
    assert client.post("/api/v1/calibration/session/cancel").json()["state"] == "cancelled"


def test_an_accepted_calibration_can_be_redone_and_only_the_newest_counts(client: TestClient) -> None:
    pid = client.post("/api/v1/participants", json={"code": "P12"}).json()["id"]
    old = _pending(client, pid)
    newer = _pending(client, pid)  # piled up before this rule: only the newest is asked about
    client.post(f"/api/v1/calibrations/{newer}/accept")
    r = client.post("/api/v1/calibration/session", json={"participant_id": pid})
    assert r.status_code == 200, r.json()
    client.post("/api/v1/calibration/session/cancel")
    statuses = {c["id"]: c["status"] for c in client.get(f"/api/v1/participants/{pid}/calibrations").json()}
    assert statuses == {old: "pending", newer: "accepted"}


def test_the_announced_duration_is_computed_from_the_configured_path_and_points(client: TestClient) -> None:
    plan = client.get("/api/v1/calibration/plan").json()
    system = client.app.state.system  # type: ignore[attr-defined]
    scale = system.settings.sim.time_scale

    # From the settings alone, as a run builds its path and still points.
    rng = np.random.default_rng(CALIBRATION["seed"])
    path = calibration_trajectory(system.volume, rng, target_duration_s=CALIBRATION["duration_s"])
    points = validation_points(system.volume, CALIBRATION["validation_points"], rng, trajectory=path)
    stops = np.vstack([path.waypoints_cm[-1], points])
    moves_s = float(np.sum(min_jerk_durations_s(stops, 10.0)))
    validation_s = moves_s + CALIBRATION["validation_points"] * CALIBRATION["validation_hold_s"]

    assert plan["validation_points"] == CALIBRATION["validation_points"]
    assert plan["validation_hold_s"] == pytest.approx(CALIBRATION["validation_hold_s"] / scale)
    assert plan["countdown_s"] == pytest.approx(CALIBRATION["countdown_s"] / scale, abs=0.05)
    assert plan["path_s"] == pytest.approx(path.duration_s / scale, abs=0.05)
    assert plan["validation_s"] == pytest.approx(validation_s / scale, abs=0.05)
    assert plan["fitting_s"] == FITTING_ESTIMATE_S and plan["time_scale"] == scale
    expected = (CALIBRATION["countdown_s"] + path.duration_s + validation_s) / scale + FITTING_ESTIMATE_S
    assert plan["total_s"] == pytest.approx(expected, abs=0.1)

    # And it is the run's own path: a started run follows exactly that path and those points.
    pid = client.post("/api/v1/participants", json={"code": "P13"}).json()["id"]
    client.post("/api/v1/calibration/session", json={"participant_id": pid})
    run = system.calibration_run
    assert run.trajectory.duration_s / scale == pytest.approx(plan["path_s"], abs=0.05)
    assert run.validation.trajectory.duration_s / scale == pytest.approx(plan["validation_s"], abs=0.05)
    client.post("/api/v1/calibration/session/cancel")
