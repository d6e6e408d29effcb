"""Logging tests in the way the console's users do: real accounts, real tokens, real cookies."""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient

from backend.api.security import CSRF_COOKIE, SESSION_COOKIE
from backend.study.store import Store

PASSWORD = "a long test password"


def account(store: Store, role: str = "admin", username: str | None = None) -> int:
    """The id of the account ``username`` (default ``test-<role>``), made on first use."""
    name = username or f"test-{role}"
    for user in store.accounts.list_users():
        if user.username == name:
            return user.id
    return store.accounts.create_user(name, PASSWORD, role).id


def api_token(store: Store, role: str = "admin", username: str | None = None) -> str:
    _, secret = store.accounts.create_token(account(store, role, username), "tests")
    return secret


def authorize(client: TestClient, role: str = "admin") -> TestClient:
    """Send every later request of ``client`` (inside its ``with`` block) with a token of ``role``."""
    app: FastAPI = client.app  # type: ignore[assignment]
    client.headers["Authorization"] = f"Bearer {api_token(app.state.store, role)}"
    return client


def browser_login(context: Any, base_url: str, store: Store, role: str = "admin") -> None:
    """Give a Playwright browser context a console login of ``role`` (its two cookies)."""
    token, csrf = store.accounts.open_login(account(store, role), dt.timedelta(hours=1))
    context.add_cookies(
        [
            {"name": SESSION_COOKIE, "value": token, "url": base_url, "httpOnly": True, "sameSite": "Lax"},
            {"name": CSRF_COOKIE, "value": csrf, "url": base_url, "sameSite": "Strict"},
        ]
    )
