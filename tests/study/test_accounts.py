"""Accounts, logins, tokens and participant links on real storage (SQLite and PostgreSQL)."""

from __future__ import annotations

import datetime as dt

import pytest

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.store import Store

PW = "correct horse battery"


@pytest.fixture
def store(db_url: str) -> Store:
    return Store(db_url)


def test_passwords_are_hashed_and_checked(store: Store) -> None:
    u = store.accounts.create_user("Ana", PW, "clinician")
    assert (u.username, u.role, u.active) == ("ana", "clinician", True)
    with store.engine.connect() as c:
        (stored,) = c.exec_driver_sql("SELECT password_hash FROM users").one()
    assert PW not in stored and stored.startswith("$argon2id$")
    assert store.accounts.verify_password("ANA ", PW) == u
    assert store.accounts.verify_password("ana", PW + "x") is None
    assert store.accounts.verify_password("nobody", PW) is None


def test_bad_accounts_are_refused(store: Store) -> None:
    store.accounts.create_user("ana", PW, "clinician")
    with pytest.raises(ConflictError, match="taken"):
        store.accounts.create_user("ANA", PW, "analyst")
    with pytest.raises(InputDataError, match="at least"):
        store.accounts.create_user("bo", "short", "analyst")
    with pytest.raises(InputDataError, match="role"):
        store.accounts.create_user("bo", PW, "root")
    with pytest.raises(InputDataError, match="username"):
        store.accounts.create_user("b o", PW, "analyst")
    assert [u.username for u in store.accounts.list_users()] == ["ana"]


def test_disabling_ends_logins_and_tokens_and_the_last_admin_stays(store: Store) -> None:
    admin = store.accounts.create_user("root", PW, "admin")
    ana = store.accounts.create_user("ana", PW, "clinician")
    cookie, _ = store.accounts.open_login(ana.id, dt.timedelta(hours=1))
    _, secret = store.accounts.create_token(ana.id, "R")
    assert store.accounts.login(cookie) is not None and store.accounts.token_principal(secret) is not None
    store.accounts.update_user(ana.id, active=False)
    assert store.accounts.login(cookie) is None and store.accounts.token_principal(secret) is None
    assert store.accounts.verify_password("ana", PW) is None
    with pytest.raises(ConflictError, match="last active admin"):
        store.accounts.update_user(admin.id, role="analyst")
    with pytest.raises(ConflictError, match="last active admin"):
        store.accounts.update_user(admin.id, active=False)
    assert store.accounts.get_user(admin.id).role == "admin"


def test_nobody_disables_or_demotes_themselves_and_admins_changes_are_audited(store: Store) -> None:
    a = store.accounts.create_user("root", PW, "admin")
    b = store.accounts.create_user("second", PW, "admin")
    with pytest.raises(ConflictError, match="cannot disable your own account"):
        store.accounts.update_user(a.id, active=False, by=a.id)
    with pytest.raises(ConflictError, match="cannot change your own role"):
        store.accounts.update_user(a.id, role="analyst", by=a.id)
    store.accounts.update_user(b.id, active=False, by=a.id)
    with pytest.raises(ConflictError, match="last active admin"):  # b is disabled: a is the last
        store.accounts.update_user(a.id, active=False, by=b.id)
    assert store.accounts.get_user(a.id).active
    entries, _ = store.audit.entries(object_type="user")
    assert [(e.action, e.username, e.object_id) for e in entries] == [("user.disable", "root", b.id)]


def test_tokens_are_shown_once_stored_hashed_and_revocable(store: Store) -> None:
    bo = store.accounts.create_user("bo", PW, "analyst")
    tok, secret = store.accounts.create_token(bo.id, "R analysis")
    with store.engine.connect() as c:
        (digest,) = c.exec_driver_sql("SELECT token_sha256 FROM api_tokens").one()
    assert secret not in digest
    who = store.accounts.token_principal(secret)
    assert who is not None and who.role == "analyst" and who.via == "token"
    assert store.accounts.list_tokens(bo.id)[0].last_used_at is not None
    other = store.accounts.create_user("cy", PW, "analyst")
    with pytest.raises(NotFoundError):
        store.accounts.revoke_token(other.id, tok.id)  # not theirs
    store.accounts.revoke_token(bo.id, tok.id)
    assert store.accounts.token_principal(secret) is None


def test_logins_expire(store: Store) -> None:
    ana = store.accounts.create_user("ana", PW, "clinician")
    cookie, csrf = store.accounts.open_login(ana.id, dt.timedelta(seconds=-1))
    assert store.accounts.login(cookie) is None
    cookie, csrf = store.accounts.open_login(ana.id, dt.timedelta(hours=1))
    who = store.accounts.login(cookie)
    assert who is not None and who.csrf_token == csrf
    store.accounts.close_login(cookie)
    assert store.accounts.login(cookie) is None


def test_participant_links_work_once(store: Store) -> None:
    ana = store.accounts.create_user("ana", PW, "clinician")
    pid = store.create_participant("P01").id
    study = store.default_study().id
    link, secret = store.accounts.create_link(
        ana.id, pid, study, "tlx", {"subroutine": 2}, dt.timedelta(minutes=30)
    )
    used = store.accounts.redeem_link(secret)
    assert (used.participant_id, used.scope, used.used_at is not None) == (pid, {"subroutine": 2}, True)
    with pytest.raises(ConflictError, match="already been used"):
        store.accounts.redeem_link(secret)
    with pytest.raises(NotFoundError, match="not valid"):
        store.accounts.redeem_link("made-up")
    _, short = store.accounts.create_link(ana.id, pid, study, "tlx", {}, dt.timedelta(minutes=1))
    with store.engine.begin() as c:
        c.exec_driver_sql("UPDATE participant_links SET expires_at = created_at")
    with pytest.raises(ConflictError, match="expired"):
        store.accounts.redeem_link(short)
    with pytest.raises(NotFoundError):
        store.accounts.create_link(ana.id, 999, study, "tlx", {}, dt.timedelta(minutes=5))


def test_the_export_log_records_who_and_when(store: Store) -> None:
    bo = store.accounts.create_user("bo", PW, "analyst")
    store.accounts.log_export(bo.id, "session", 3, "csv,parquet", "token")
    store.accounts.log_export(bo.id, "study", 1, "csv", "console")
    items, total = store.accounts.export_log()
    assert total == 2 and [(e.username, e.what, e.object_id) for e in items] == [
        ("bo", "study", 1),
        ("bo", "session", 3),
    ]


def test_a_password_change_ends_the_other_logins_only(store: Store) -> None:
    ana = store.accounts.create_user("ana", PW, "clinician")
    here, _ = store.accounts.open_login(ana.id, dt.timedelta(hours=1))
    elsewhere, _ = store.accounts.open_login(ana.id, dt.timedelta(hours=1))
    store.accounts.update_user(ana.id, password="a new long password", keep_login=here)
    assert store.accounts.login(here) is not None and store.accounts.login(elsewhere) is None
    store.accounts.update_user(ana.id, active=False, keep_login=here)  # disabling ends every login
    assert store.accounts.login(here) is None
