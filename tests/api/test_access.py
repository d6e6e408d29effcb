"""Walk every route of the app with every kind of caller: nothing reads or changes study
data without the right role, and the access table names only routes that exist."""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.api.security import ACCESS, CSRF_COOKIE, SESSION_COOKIE, Access, required_access
from backend.app import create_app
from backend.config import Settings
from tests.authn import account, api_token

API = "/api/v1"


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield c


def _api_routes(client: TestClient) -> list[tuple[str, str]]:
    """Every operation the API documents (the OpenAPI schema is what analysts and the fuzzer see)."""
    paths = client.app.openapi()["paths"]  # type: ignore[attr-defined]
    return [(m.upper(), p) for p, ops in paths.items() for m in ops if p.startswith(API)]


def _call(client: TestClient, method: str, path: str, **kw: object):  # type: ignore[no-untyped-def]
    url = re.sub(r"\{[^}]+\}", "1", path)
    return client.request(method, url, json={} if method in ("POST", "PUT", "PATCH") else None, **kw)  # type: ignore[arg-type]


def test_the_walk_covers_the_whole_api_and_the_table_is_not_stale(client: TestClient) -> None:
    routes = _api_routes(client)
    assert len(routes) >= 50, routes  # every router is mounted
    assert not set(ACCESS) - set(routes), (
        f"access rules for routes that do not exist: {set(ACCESS) - set(routes)}"
    )


def test_without_credentials_only_public_routes_answer(client: TestClient) -> None:
    opened = []
    for method, path in _api_routes(client):
        r = _call(client, method, path)
        if required_access(method, path) is Access.PUBLIC:
            assert r.status_code not in (401, 403), (method, path, r.text)
            opened.append((method, path))
        else:
            assert r.status_code == 401, (method, path, r.status_code, r.text)
            assert "log in" in r.json()["detail"]
    assert ("POST", f"{API}/control/estop") in opened  # a stop always works


def test_a_bad_token_is_refused_like_none(client: TestClient) -> None:
    for header in ("Bearer vgt_not-a-token", "Basic YWRtaW46YWRtaW4=", "Bearer "):
        r = client.get(f"{API}/participants", headers={"Authorization": header})
        assert r.status_code == 401, header


@pytest.mark.slow
@pytest.mark.parametrize("role", ["analyst", "clinician", "admin"])
def test_each_role_gets_exactly_its_routes(client: TestClient, role: str) -> None:
    store = client.app.state.store  # type: ignore[attr-defined]
    api_token(store, role)  # token 1: the walk's DELETE /auth/tokens/1 revokes this one, not the next
    headers = {"Authorization": f"Bearer {api_token(store, role)}"}
    allowed = {
        "analyst": {Access.ANY, Access.STAFF, Access.READ},
        "clinician": {Access.ANY, Access.STAFF, Access.READ, Access.WRITE, Access.PARTICIPANT},
        "admin": {Access.ANY, Access.STAFF, Access.READ, Access.WRITE, Access.PARTICIPANT, Access.ADMIN},
    }[role]
    for method, path in _api_routes(client):
        access = required_access(method, path)
        if access is Access.PUBLIC or (method, path) == ("POST", f"{API}/auth/logout"):
            continue
        r = _call(client, method, path, headers=headers)
        if access in allowed:
            assert r.status_code not in (401, 403), (role, method, path, r.status_code, r.text)
        else:
            assert r.status_code == 403, (role, method, path, r.status_code, r.text)
            assert role in r.json()["detail"]


def test_a_participant_link_opens_only_the_questionnaire(client: TestClient) -> None:
    store = client.app.state.store  # type: ignore[attr-defined]
    admin = account(store, "admin")
    pid = store.create_participant("P01").id
    link, secret = store.accounts.create_link(
        admin, pid, store.default_study().id, "tlx", {}, dt.timedelta(minutes=5)
    )
    r = client.get(f"/p/{secret}", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"].startswith(f"/tlx?participant_id={pid}")
    csrf = client.cookies[CSRF_COOKIE]
    for method, path in _api_routes(client):
        access = required_access(method, path)
        if access in (Access.PUBLIC, Access.ANY, Access.PARTICIPANT):
            continue
        r = _call(client, method, path, headers={"X-CSRF-Token": csrf})
        assert r.status_code == 403, (method, path, r.status_code, r.text)
    assert client.get("/tlx").status_code == 200
    page = client.get("/participants")
    assert page.status_code == 403 and "study team" in page.text
    me = client.get(f"{API}/auth/me").json()
    assert (me["role"], me["participant_id"]) == ("participant", pid)
    # One use only: the same link again is refused, and says what to do.
    client.cookies.clear()
    again = client.get(f"/p/{secret}", follow_redirects=False)
    assert again.status_code == 410 and "already been used" in again.text


def test_cookie_logins_need_the_csrf_token_to_change_anything(client: TestClient) -> None:
    store = client.app.state.store  # type: ignore[attr-defined]
    account(store, "clinician", "ana")
    from tests.authn import PASSWORD

    r = client.post(f"{API}/auth/login", json={"username": "ana", "password": PASSWORD})
    assert r.status_code == 200 and r.json()["role"] == "clinician"
    assert SESSION_COOKIE in client.cookies and CSRF_COOKIE in client.cookies
    assert client.get(f"{API}/participants").status_code == 200  # reading needs no CSRF token
    forged = client.post(f"{API}/participants", json={"code": "P09"})
    assert forged.status_code == 403 and "CSRF" in forged.json()["detail"]
    wrong = client.post(f"{API}/participants", json={"code": "P09"}, headers={"X-CSRF-Token": "guess"})
    assert wrong.status_code == 403
    assert store.list_participants() == []  # nothing was stored by the refused requests
    ok = client.post(
        f"{API}/participants", json={"code": "P09"}, headers={"X-CSRF-Token": client.cookies[CSRF_COOKIE]}
    )
    assert ok.status_code == 201


def test_login_logout_and_wrong_passwords(client: TestClient) -> None:
    store = client.app.state.store  # type: ignore[attr-defined]
    account(store, "analyst", "bo")
    from tests.authn import PASSWORD

    bad = client.post(f"{API}/auth/login", json={"username": "bo", "password": "not it at all"})
    assert bad.status_code == 401 and "wrong username or password" in bad.json()["detail"]
    unknown = client.post(f"{API}/auth/login", json={"username": "nobody", "password": PASSWORD})
    assert unknown.status_code == 401 and unknown.json() == bad.json()  # does not tell who exists
    assert client.post(f"{API}/auth/login", json={"username": "BO", "password": PASSWORD}).status_code == 200
    assert client.get(f"{API}/auth/me").json()["name"] == "bo"
    out = client.post(f"{API}/auth/logout", headers={"X-CSRF-Token": client.cookies[CSRF_COOKIE]})
    assert out.status_code == 204
    assert client.get(f"{API}/auth/me").status_code == 401


def test_pages_send_strangers_to_the_login_page(client: TestClient) -> None:
    r = client.get("/emg?x=1", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login?next=%2Femg%3Fx%3D1"
    login = client.get("/login?next=//evil.example/")
    assert login.status_code == 200 and 'data-next="/"' in login.text  # never forwards off-site
