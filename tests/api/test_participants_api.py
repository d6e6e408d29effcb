"""Participants against the real app: codes that do not fit are refused with the limit, and
archiving keeps everything of theirs while keeping them out of anything new."""

from __future__ import annotations

import io
import zipfile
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


def _codes(client: TestClient, archived: str | None = None) -> list[str]:
    r = client.get(f"{API}/participants", params={} if archived is None else {"archived": archived})
    assert r.status_code == 200, r.text
    assert r.headers["X-Total-Count"] == str(len(r.json()))
    return [p["code"] for p in r.json()]


def test_a_code_longer_than_the_limit_is_refused_not_cut(client: TestClient) -> None:
    r = client.post(f"{API}/participants", json={"code": "P" * 300})
    assert r.status_code == 422
    (problem,) = r.json()["detail"]
    assert problem["loc"] == ["body", "code"]
    assert "at most 32 characters" in problem["msg"] and "this one has 300" in problem["msg"], problem
    assert _codes(client, "include") == []  # nothing stored, not even a shortened code
    assert client.post(f"{API}/participants", json={"code": "P" * 32}).status_code == 201
    r = client.post(f"{API}/participants", json={"code": "   "})
    assert r.status_code == 422 and "enter a participant code" in r.json()["detail"][0]["msg"]


def test_archiving_keeps_the_data_hides_the_participant_and_refuses_anything_new(
    client: TestClient, tmp_path: Path
) -> None:
    pid = client.post(f"{API}/participants", json={"code": "A01"}).json()["id"]
    client.post(f"{API}/participants", json={"code": "A02"})
    study = client.post(f"{API}/studies", json={"name": "Archive study"}).json()["id"]
    session = client.post(f"{API}/sessions", json={"participant_id": pid, "study_id": study, "record": False}).json()

    # Not while their session runs: that would leave it without a participant in use.
    r = client.post(f"{API}/participants/{pid}/archive")
    assert r.status_code == 409 and f"session {session['id']} running" in r.json()["detail"]
    client.post(f"{API}/sessions/{session['id']}/end")

    r = client.post(f"{API}/participants/{pid}/archive")
    assert r.status_code == 200, r.text
    p = r.json()
    assert p["archived"] is True and p["archived_at"] and p["archived_by"] == "test-clinician"
    assert client.post(f"{API}/participants/{pid}/archive").status_code == 409  # already archived

    # Off the pickers and the default list; there with the filter; still readable by id.
    assert _codes(client) == ["A02"]
    assert _codes(client, "only") == ["A01"]
    assert _codes(client, "include") == ["A01", "A02"]
    assert client.get(f"{API}/participants/{pid}").json()["archived"] is True

    # Nothing new with them, each refusal saying how to go on.
    for path, body in [
        ("/calibration/session", {"participant_id": pid}),
        ("/control/start", {"participant_id": pid}),
        ("/sessions", {"participant_id": pid, "study_id": study, "record": False}),
        ("/reaching/runs", {"participant_id": pid, "study_id": study, "subroutine": 1}),
    ]:
        r = client.post(API + path, json=body)
        assert r.status_code == 409, (path, r.text)
        assert "A01 is archived" in r.json()["detail"] and "un-archive" in r.json()["detail"], path

    # Their data stays: the session, and its export.
    sessions = client.get(f"{API}/sessions", params={"study_id": study, "participant_id": pid}).json()
    assert [s["id"] for s in sessions["items"]] == [session["id"]]
    r = client.get(f"{API}/sessions/{session['id']}/export")
    assert r.status_code == 200, r.text
    assert zipfile.ZipFile(io.BytesIO(r.content)).namelist()

    # Back in use; both actions are in the audit trail, with who did them.
    r = client.post(f"{API}/participants/{pid}/unarchive")
    assert r.status_code == 200 and r.json()["archived"] is False
    assert _codes(client) == ["A01", "A02"]
    assert client.post(f"{API}/sessions", json={"participant_id": pid, "study_id": study, "record": False}).status_code == 201
    authorize(client, "admin")
    trail = client.get(f"{API}/audit", params={"object_type": "participant", "object_id": pid}).json()
    assert trail["total"] == 2
    assert [(e["action"], e["username"], e["detail"]) for e in trail["items"]] == [
        ("participant.unarchive", "test-clinician", "A01"),
        ("participant.archive", "test-clinician", "A01"),
    ]
    authorize(client, "clinician")
    assert client.get(f"{API}/audit").status_code == 403  # the trail is the admins'

