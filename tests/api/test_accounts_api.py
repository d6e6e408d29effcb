"""Accounts against the real app: an admin never locks the console out of its accounts."""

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
        yield authorize(c, "admin")


def test_an_admin_cannot_disable_or_demote_themselves(client: TestClient) -> None:
    users = {u["username"]: u for u in client.get(f"{API}/users").json()}
    me = users["test-admin"]
    for body, words in [({"active": False}, "disable your own account"), ({"role": "clinician"}, "change your own role")]:
        r = client.patch(f"{API}/users/{me['id']}", json=body)
        assert r.status_code == 409 and words in r.json()["detail"], r.text
        assert "another admin" in r.json()["detail"]
    other = client.post(f"{API}/users", json={"username": "second", "password": "a long enough password", "role": "admin"}).json()
    # Another admin may: the first one is still there.
    assert client.patch(f"{API}/users/{other['id']}", json={"role": "clinician"}).status_code == 200
    assert client.patch(f"{API}/users/{other['id']}", json={"active": False}).status_code == 200
    me_now = next(u for u in client.get(f"{API}/users").json() if u["id"] == me["id"])
    assert (me_now["role"], me_now["active"]) == ("admin", True)
    trail = client.get(f"{API}/audit", params={"object_type": "user"}).json()["items"]
    assert [(e["action"], e["username"]) for e in trail] == [("user.disable", "test-admin"), ("user.role", "test-admin")]
