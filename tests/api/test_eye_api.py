"""The bionic eye's API against the real app and the simulated rig (real time, a few seconds)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from tests.authn import authorize

pytestmark = pytest.mark.slow
API = "/api/v1"


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c, "clinician")


def _until(client: TestClient, cond, timeout_s: float = 30.0) -> dict:  # type: ignore[no-untyped-def, type-arg]
    deadline = time.monotonic() + timeout_s
    while True:
        s = client.get(f"{API}/eye/state").json()
        if cond(s) or time.monotonic() > deadline:
            return s
        time.sleep(0.1)


def test_run_frames_stop_and_the_public_emergency_stop(client: TestClient) -> None:
    assert client.get(f"{API}/eye/frame.jpg").status_code == 204  # nothing yet
    r = client.post(f"{API}/eye/start", json={"vor": True, "tracker": "truth"})
    assert r.status_code == 200 and r.json()["running"]
    assert client.post(f"{API}/eye/start", json={}).status_code == 409
    s = _until(client, lambda s: s["share_within_px"] is not None)
    assert s["share_within_px"] > 0.9 and s["frames"] > 10 and s["failure"] is None
    frame = client.get(f"{API}/eye/frame.jpg")
    assert frame.status_code == 200 and frame.content[:2] == b"\xff\xd8"
    # The stop needs no login: a stop must always work.
    anonymous = TestClient(client.app)
    stopped = anonymous.post(f"{API}/eye/estop")
    assert stopped.status_code == 200 and stopped.json()["estopped"]
    s = _until(client, lambda s: not s["running"])
    assert not s["running"] and s["estopped"]
    refused = client.post(f"{API}/eye/start", json={})
    assert refused.status_code == 409 and "reset" in refused.json()["detail"]
    assert client.post(f"{API}/eye/estop/reset").json()["estopped"] is False
    assert client.post(f"{API}/eye/start", json={"tracker": "magic"}).status_code == 422
