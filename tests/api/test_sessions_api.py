"""The sessions API against the real app: sessions with their recording, runs, trials, events."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize

API = "/api/v1"


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c, "clinician")


def _participant(client: TestClient, code: str) -> int:
    r = client.post(f"{API}/participants", json={"code": code})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_a_session_records_its_streams_and_holds_runs_trials_and_events(
    client: TestClient, tmp_path: Path
) -> None:
    pid = _participant(client, "S01")
    r = client.post(f"{API}/sessions", json={"participant_id": pid, "notes": "pilot"})
    assert r.status_code == 201, r.text
    s = r.json()
    assert (s["status"], s["participant_code"], s["operator"], s["recorded"]) == (
        "running",
        "S01",
        "test-clinician",
        True,
    )
    assert {d["name"] for d in s["devices"]}  # the devices in use are kept with the session
    assert (tmp_path / "recordings" / f"session-{s['id']}").is_dir()

    # The rig (simulated here) runs: its streams are recorded while the session runs.
    system = client.app.state.system  # type: ignore[attr-defined]
    system.step_sim(1.0)
    run = client.post(f"{API}/sessions/{s['id']}/runs", json={"name": "free reaching", "kind": "task"}).json()
    for ok in (True, False):
        t = client.post(
            f"{API}/runs/{run['id']}/trials",
            json={"target": "cup", "started_s": 1, "ended_s": 2, "success": ok},
        )
        assert t.status_code == 201, t.text
    assert (
        client.post(
            f"{API}/sessions/{s['id']}/events", json={"kind": "note", "detail": {"text": "tired"}}
        ).status_code
        == 201
    )
    ended_run = client.post(f"{API}/runs/{run['id']}/end", json={"summary": {"success_rate": 0.5}}).json()
    assert ended_run["n_trials"] == 2 and ended_run["ended_at"] is not None
    live = client.get(f"{API}/sessions/{s['id']}/recording").json()
    assert "gaze_binocular" in live["streams"]

    done = client.post(f"{API}/sessions/{s['id']}/end").json()
    assert done["status"] == "ended" and done["duration_s"] >= 0
    gaze = done["recording"]["streams"]["gaze_binocular"]
    assert gaze["rows"] > 50  # about a second of simulated gaze
    kinds = [e["kind"] for e in client.get(f"{API}/sessions/{s['id']}/events").json()["items"]]
    assert kinds == ["run_started", "note", "run_ended"]
    assert [t["success"] for t in client.get(f"{API}/runs/{run['id']}/trials").json()] == [True, False]
    again = client.post(f"{API}/sessions/{s['id']}/end")
    assert again.status_code == 409 and "already ended" in again.json()["detail"]


def test_one_rig_records_one_session_at_a_time(client: TestClient) -> None:
    a, b = _participant(client, "S01"), _participant(client, "S02")
    first = client.post(f"{API}/sessions", json={"participant_id": a}).json()
    twice = client.post(f"{API}/sessions", json={"participant_id": a})
    assert twice.status_code == 409
    other = client.post(f"{API}/sessions", json={"participant_id": b})
    assert other.status_code == 409 and "recording" in other.json()["detail"]
    # A session without recording (e.g. questionnaires only) may run beside it.
    quiet = client.post(f"{API}/sessions", json={"participant_id": b, "record": False})
    assert quiet.status_code == 201 and quiet.json()["recorded"] is False
    client.post(f"{API}/sessions/{first['id']}/end")
    listed = client.get(f"{API}/sessions", params={"limit": 1}).json()
    assert listed["total"] == 2 and len(listed["items"]) == 1 and listed["items"][0]["id"] == first["id"]
    assert client.get(f"{API}/sessions", params={"offset": 1}).json()["items"][0]["recorded"] is False


def test_bad_requests_say_what_is_wrong(client: TestClient) -> None:
    pid = _participant(client, "S01")
    assert client.post(f"{API}/sessions", json={"participant_id": 999}).status_code == 404
    assert client.get(f"{API}/sessions/999").status_code == 404
    assert client.get(f"{API}/sessions", params={"limit": 0}).status_code == 422
    assert client.get(f"{API}/sessions", params={"study_id": 999}).status_code == 404
    s = client.post(f"{API}/sessions", json={"participant_id": pid}).json()
    bad_kind = client.post(f"{API}/sessions/{s['id']}/runs", json={"name": "x", "kind": "dance"})
    assert bad_kind.status_code == 422
    assert client.post(f"{API}/runs/999/trials", json={"success": True}).status_code == 404
    client.post(f"{API}/sessions/{s['id']}/end")
    late = client.post(f"{API}/sessions/{s['id']}/events", json={"kind": "note"})
    assert late.status_code == 409 and "ended" in late.json()["detail"]


def test_participants_and_studies_are_paged_with_their_total(client: TestClient) -> None:
    ids = [_participant(client, f"P{i:02d}") for i in range(5)]
    page = client.get(f"{API}/participants", params={"offset": 1, "limit": 2})
    assert page.headers["X-Total-Count"] == "5" and [p["id"] for p in page.json()] == ids[1:3]
    for name in ("a", "b"):
        client.post(f"{API}/studies", json={"name": f"study {name}"})
    studies = client.get(f"{API}/studies", params={"limit": 1})
    assert studies.headers["X-Total-Count"] == "3" and len(studies.json()) == 1  # with the default study
    assert client.get(f"{API}/participants", params={"limit": 501}).status_code == 422
