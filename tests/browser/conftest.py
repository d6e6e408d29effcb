"""Fixtures for the browser tests: an ASGI app served by uvicorn in a thread, and Chromium.

Debian's Chromium is launched by path (``playwright install`` cannot download offline).
Screenshots go to ``test-artifacts/`` at the repository root (gitignored).
"""

from __future__ import annotations

import json
import shutil
import socket
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# The consoles being served, by URL: each browser page starts logged in to every one of them
# (as the test admin), and api_request calls them with that admin's API token.
SERVED: dict[str, ServedApp] = {}


class ServedApp:
    """Serve an ASGI app with uvicorn on 127.0.0.1:<free port> in a daemon thread."""

    def __init__(self, app: Any, port: int | None = None) -> None:
        import uvicorn

        self.app = app
        self.token: str | None = None
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning", lifespan="on")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="uvicorn-test", daemon=True)

    def __enter__(self) -> ServedApp:
        self.thread.start()
        deadline = time.monotonic() + 60.0
        while not self.server.started:
            if not self.thread.is_alive():
                raise RuntimeError("the app did not start: see the log above")
            if time.monotonic() > deadline:
                raise TimeoutError("the app did not start within 60 s")
            time.sleep(0.05)
        store = getattr(self.app.state, "store", None)
        if store is not None:  # the real app (the fake API has no accounts)
            from tests.authn import api_token

            self.token = api_token(store)
            SERVED[self.url] = self
        return self

    def __exit__(self, *exc: object) -> None:
        SERVED.pop(self.url, None)
        self.server.should_exit = True
        self.thread.join(timeout=30.0)


def api_request(base: str, path: str, body: dict[str, Any] | None = None, method: str | None = None) -> Any:
    """Call a served console's JSON API as the test admin (by API token)."""
    token = SERVED[base].token
    req = urllib.request.Request(
        f"{base}/api/v1{path}",
        data=None if body is None else json.dumps(body).encode(),
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {token}"},
        method=method or ("GET" if body is None else "POST"),
    )
    with urllib.request.urlopen(req, timeout=10) as resp:
        text = resp.read()
        return json.loads(text) if text else None


def _chromium_missing() -> bool:
    return shutil.which(CHROMIUM) is None and not Path(CHROMIUM).exists()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if _chromium_missing():
        pytest.skip("Debian's Chromium is not installed: run `make browser-deps`")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, timeout=120_000)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture()
def page(browser: Any) -> Iterator[Any]:
    ctx = browser.new_context(viewport={"width": 1440, "height": 1000})
    from tests.authn import browser_login

    for served in SERVED.values():
        browser_login(ctx, served.url, served.app.state.store)
    pg = ctx.new_page()
    pg.set_default_timeout(30_000)
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.js_errors = errors  # type: ignore[attr-defined]
    try:
        yield pg
    finally:
        ctx.close()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
