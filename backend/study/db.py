"""The database: one declarative base for every table, and how an engine is opened.

SQLite (the embedded default) and PostgreSQL (labs sharing one database) are both
first-class; a URL picks one. The schema is owned by the Alembic migrations in
``backend/study/migrations``.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import create_engine, event
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase


class Base(DeclarativeBase):
    pass


def utcnow() -> dt.datetime:
    """Naive UTC: what every timestamp column stores, on both back ends."""
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)


def connect(url: str) -> Engine:
    engine = create_engine(url, pool_pre_ping=not url.startswith("sqlite"))
    if url.startswith("sqlite"):
        event.listen(engine, "connect", _sqlite_pragmas)
    return engine


def create_schema(engine: Engine) -> None:
    # Importing the table modules registers them on Base.metadata.
    import backend.study.store  # noqa: F401

    Base.metadata.create_all(engine)


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    # WAL keeps earlier commits readable after a crash mid-write; foreign keys on.
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()
