"""Storage tests run on both back ends: ``db_url`` is a fresh SQLite file or a fresh PostgreSQL
database (a real server, see tests/postgres.py), ids ``sqlite`` and ``postgresql``."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests import postgres


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[postgres.PostgresServer]:
    try:
        server = postgres.start_server()
    except postgres.PostgresUnavailable as exc:
        unavailable = str(exc)
    else:
        yield server
        server.stop()
        return
    postgres.skip_or_fail(unavailable)  # skips, or fails when required (outside the except: no chained noise)


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'v.sqlite3'}"
        return
    server: postgres.PostgresServer = request.getfixturevalue("postgres_server")
    url, name = server.create_database()
    yield url
    server.drop_database(name)
