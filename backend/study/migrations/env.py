"""Alembic environment: migrates the connection backend.study.db.migrate hands over.

No alembic.ini: the configuration is built in code (backend.study.db.alembic_config), so this
works from an installed package and any working directory. Online runs need a connection in
``config.attributes["connection"]`` (use backend.study.db.migrate: it takes the lock and adopts
databases made before migrations); offline runs (``--sql``) render SQL for ``sqlalchemy.url``.
"""

from __future__ import annotations

from typing import Any

from alembic import context

from backend.study.db import Base, import_table_modules

import_table_modules()
config = context.config
target_metadata = Base.metadata
_OPTIONS: dict[str, Any] = {
    "target_metadata": target_metadata,
    # SQLite cannot ALTER most things: batch mode rebuilds the table there, plain ALTER elsewhere.
    "render_as_batch": True,
    "compare_type": True,
    "process_revision_directives": config.attributes.get("process_revision_directives"),
}


def run_migrations_offline() -> None:
    url = config.get_main_option("sqlalchemy.url")
    if not url:
        raise RuntimeError("offline migrations need sqlalchemy.url set on the Alembic config")
    context.configure(url=url, literal_binds=True, dialect_opts={"paramstyle": "named"}, **_OPTIONS)
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is None:
        raise RuntimeError(
            "migrations run on a connection passed in config.attributes['connection']: "
            "call backend.study.db.migrate(engine)"
        )
    context.configure(connection=connection, **_OPTIONS)
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
