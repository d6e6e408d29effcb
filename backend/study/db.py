"""The database: one declarative base for every table, how an engine is opened, and the migrations.

SQLite (the embedded default) and PostgreSQL (labs sharing one database) are both
first-class; a URL picks one. The schema is owned by the Alembic migrations in
``backend/study/migrations``: :func:`migrate` upgrades a database to the newest revision,
adopting one made before migrations existed (``create_all``, no ``alembic_version``).
"""

from __future__ import annotations

import datetime as dt
import importlib
import io
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.operations import Operations
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import (
    ForeignKeyConstraint,
    Index,
    MetaData,
    PrimaryKeyConstraint,
    Table,
    UniqueConstraint,
    create_engine,
    event,
    inspect,
    text,
)
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.orm import DeclarativeBase

log = logging.getLogger(__name__)

# The modules whose import registers tables on Base.metadata (migrations and autogenerate
# import them). Append a module here when it defines tables, and add a migration for them
# (`make migration MSG="..."`). A listed module that does not exist yet is skipped.
TABLE_MODULES: tuple[str, ...] = (
    "backend.study.store",
    "backend.study.sessions",
    "backend.auth.accounts",
    "backend.study.cameras",
    "backend.study.audit",
)

# Constraint names are part of the schema a migration refers to: fixed by convention, the same
# on SQLite and PostgreSQL (instead of each back end's own default names). "ix" is SQLAlchemy's
# default, so the indexes of databases made by the old create_all already have these names.
# A CheckConstraint must be given a name (it fills %(constraint_name)s).
NAMING_CONVENTION: dict[str, str] = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_N_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

MIGRATIONS_DIR = Path(__file__).resolve().with_name("migrations")
# The revision that describes the schema the old create_all made; older databases are adopted at it.
BASELINE_REVISION = "0001"
# pg_advisory_xact_lock key serialising migrations of one PostgreSQL database ("VERGENCE").
_PG_LOCK_KEY = 0x56455247454E4345
# How long a second process waits for another one's SQLite migration to finish [ms].
_SQLITE_MIGRATION_WAIT_MS = 600_000


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class SchemaMismatchError(RuntimeError):
    """A database without migration history whose tables are not the ones this application made."""


def utcnow() -> dt.datetime:
    """Naive UTC: what every timestamp column stores, on both back ends."""
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)


# How long a SQLite connection waits for another's write lock before "database is locked" [s].
# Python's default is 5 s. Switching a new file to WAL, or reading while another process
# migrates it, can take longer than that on a loaded machine: a concurrent opener failed in CI.
_SQLITE_BUSY_TIMEOUT_S = 60.0


def connect(url: str) -> Engine:
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": _SQLITE_BUSY_TIMEOUT_S})
    else:
        engine = create_engine(url, pool_pre_ping=True)
    if url.startswith("sqlite"):
        event.listen(engine, "connect", _sqlite_pragmas)
    return engine


def import_table_modules() -> None:
    """Register every table on Base.metadata by importing TABLE_MODULES (those that exist)."""
    for name in TABLE_MODULES:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as exc:
            # Only the listed module (or its package) being absent is skipped; a missing
            # dependency inside an existing module is a real error.
            if exc.name is None or not (name == exc.name or name.startswith(exc.name + ".")):
                raise
            log.debug("table module %s does not exist (yet); skipped", name)


def alembic_config(connection: Connection | None = None) -> Config:
    """An Alembic configuration built in code (no alembic.ini): works from an installed package
    and from any working directory. ``connection`` is the one env.py migrates."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR).replace("%", "%%"))
    cfg.set_main_option("file_template", "%%(rev)s_%%(slug)s")
    cfg.set_main_option("truncate_slug_length", "40")
    cfg.attributes["connection"] = connection
    return cfg


def schema_head() -> str:
    """The schema revision this version of Vergence migrates databases to (e.g. "0003")."""
    return ",".join(sorted(ScriptDirectory.from_config(alembic_config()).get_heads()))


def migrate(engine: Engine) -> None:
    """Upgrade the database to the newest revision ("head"); a no-op when it is there.

    A database made before migrations existed (tables, no ``alembic_version``) is adopted:
    stamped at the baseline revision when its tables are the baseline's (tables or nullable
    columns added by later versions of the old create_all are created first), then upgraded.
    Its rows are never touched. Concurrent callers are serialised: on PostgreSQL by an
    advisory lock, on SQLite by the database's write lock; the second finds the work done.
    """
    import_table_modules()
    script = ScriptDirectory.from_config(alembic_config())
    heads = set(script.get_heads())
    with engine.connect() as conn:
        # Fast path without any lock (also works on a read-only SQLite file at head).
        if set(MigrationContext.configure(conn).get_current_heads()) == heads:
            return
        conn.rollback()
    with _migration_transaction(engine) as conn:
        # target_metadata: constraints the adoption adds are named by NAMING_CONVENTION.
        ctx = MigrationContext.configure(conn, opts={"target_metadata": Base.metadata})
        if not ctx.get_current_heads():
            existing = set(inspect(conn).get_table_names())
            if existing & {t.name for t in baseline_schema(script)[0]}:
                _adopt(conn, ctx, script)
        command.upgrade(alembic_config(conn), "head")


def create_schema(engine: Engine) -> None:
    """What Store calls when it opens a database: run the migrations (see migrate)."""
    migrate(engine)


@contextmanager
def _migration_transaction(engine: Engine) -> Iterator[Connection]:
    """One connection in one transaction, exclusive against other migrating processes; committed
    when the block succeeds, rolled back (nothing changed) when it raises."""
    with engine.connect() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _PG_LOCK_KEY})
            yield conn
            conn.commit()
            return
        if conn.dialect.name != "sqlite":
            yield conn
            conn.commit()
            return
        # SQLite: foreign keys off while tables may be rebuilt (batch mode drops and renames
        # them), checked before commit -- SQLite's documented ALTER TABLE procedure. The pragma
        # only takes effect outside a transaction; BEGIN IMMEDIATE takes the write lock now, so
        # a second process waits here instead of both reading "no schema" and both migrating.
        busy_ms = conn.exec_driver_sql("PRAGMA busy_timeout").scalar()
        conn.exec_driver_sql("PRAGMA foreign_keys=OFF")
        conn.exec_driver_sql(f"PRAGMA busy_timeout={_SQLITE_MIGRATION_WAIT_MS}")
        try:
            conn.exec_driver_sql("BEGIN IMMEDIATE")
            # (Violations already in an old file are its own business; new ones are a bug.)
            before = set(conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall())
            yield conn
            broken = set(conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()) - before
            if broken:
                raise RuntimeError(
                    f"the migration would break foreign keys (rolled back): {sorted(broken)[:5]}"
                )
            conn.commit()
        except BaseException:
            conn.rollback()
            raise
        finally:
            try:
                conn.exec_driver_sql("PRAGMA foreign_keys=ON")
                conn.exec_driver_sql(f"PRAGMA busy_timeout={int(busy_ms or 0)}")
                conn.commit()
            except Exception:
                conn.invalidate()  # never hand the pool a connection with foreign keys off
                raise


def baseline_schema(script: ScriptDirectory | None = None) -> tuple[list[Table], list[Index]]:
    """The tables and indexes the baseline revision creates, as SQLAlchemy objects (nothing is
    executed: the baseline runs offline). Adoption checks a database against them; the tests
    rebuild the old create_all's database from them."""
    script = script or ScriptDirectory.from_config(alembic_config())
    # Offline (as_sql): the baseline's DDL is rendered into a buffer, never executed.
    offline = MigrationContext.configure(
        dialect_name="sqlite", opts={"as_sql": True, "output_buffer": io.StringIO()}
    )
    adoption = _Adoption(offline, {}, {})
    adoption.run_baseline(script)
    return list(adoption.tables.values()), adoption.indexes


def _adopt(conn: Connection, ctx: MigrationContext, script: ScriptDirectory) -> None:
    insp = inspect(conn)
    tables = {t: {c["name"]: c for c in insp.get_columns(t)} for t in insp.get_table_names()}
    indexes = {t: {str(i["name"]) for i in insp.get_indexes(t)} for t in tables}
    adoption = _Adoption(ctx, tables, indexes)
    adoption.run_baseline(script)
    ctx.stamp(script, BASELINE_REVISION)
    log.warning(
        "adopted a database made before migrations: stamped at revision %s%s",
        BASELINE_REVISION,
        f" ({'; '.join(adoption.repairs)})" if adoption.repairs else "",
    )


class _Adoption:
    """Runs the baseline migration against a database that already has (some of) its tables:
    existing tables and indexes are kept as they are (their rows untouched), missing ones are
    created, and a nullable column an older create_all did not know yet is added. Anything else
    (a column the baseline lacks, a missing required column) is not this application's schema:
    refused, and the transaction rolls back with nothing changed.

    It sits between the baseline's operations and the DDL they emit (the migration context's
    implementation), so the baseline itself stays an ordinary autogenerated revision."""

    def __init__(
        self, ctx: MigrationContext, tables: dict[str, dict[str, Any]], indexes: dict[str, set[str]]
    ) -> None:
        self._ctx = ctx
        self._tables = tables
        self._indexes = indexes
        # What the baseline asked for, in order (the tests rebuild the old create_all from it).
        self.tables: dict[str, Table] = {}
        self.indexes: list[Index] = []
        self.repairs: list[str] = []
        self._passthrough = False

    def run_baseline(self, script: ScriptDirectory) -> None:
        baseline = script.get_revision(BASELINE_REVISION)
        if baseline is None:
            raise RuntimeError(f"the baseline migration {BASELINE_REVISION} is missing from {MIGRATIONS_DIR}")
        impl = self._ctx.impl
        create_table, create_index = impl.create_table, impl.create_index

        def on_create_table(table: Table, **kw: Any) -> None:
            if self._passthrough:  # the copy _rebuild makes
                create_table(table, **kw)
                return
            self.tables[table.name] = table
            if table.name in self._tables:
                self._complete(table)
            else:
                if self._tables:
                    self.repairs.append(f"created table {table.name}")
                create_table(table, **kw)

        def on_create_index(index: Index, **kw: Any) -> None:
            self.indexes.append(index)
            table = index.table
            if table is None or str(index.name) not in self._indexes.get(table.name, set()):
                create_index(index, **kw)

        impl.create_table = on_create_table  # type: ignore[method-assign]
        impl.create_index = on_create_index  # type: ignore[method-assign]
        try:
            with Operations.context(self._ctx):
                baseline.module.upgrade()
        finally:
            impl.create_table, impl.create_index = create_table, create_index  # type: ignore[method-assign]

    def _complete(self, table: Table) -> None:
        existing = self._tables[table.name]
        unknown = sorted(set(existing) - set(table.columns.keys()))
        if unknown:
            raise SchemaMismatchError(
                f"table {table.name} has columns this application never made ({', '.join(unknown)}): "
                "the database was not adopted and nothing was changed"
            )
        for column in table.columns:
            if column.name in existing:
                continue
            if not column.nullable or column.primary_key:
                raise SchemaMismatchError(
                    f"table {table.name} lacks the required column {column.name}: "
                    "the database was not adopted and nothing was changed"
                )
            # SQLite cannot ALTER a constraint in: its foreign key goes inline with the column.
            inline = self._ctx.dialect.name == "sqlite"
            Operations(self._ctx).add_column(table.name, column._copy(), inline_references=inline)
            self.repairs.append(f"added column {table.name}.{column.name}")
        # Constraint names as NAMING_CONVENTION gives them, as in a database made by the
        # migrations: later revisions may refer to them by name.
        if self._ctx.dialect.name == "sqlite":
            self._rebuild(table)
        elif self._ctx.dialect.name == "postgresql":
            self._rename_constraints(table)

    def _rebuild(self, table: Table) -> None:
        """SQLite cannot rename (or name) a constraint: the table is made again exactly as the
        baseline defines it and its rows are copied over (Alembic's batch "move and copy", in the
        migration's transaction with foreign keys off, checked before commit)."""
        self._passthrough = True
        try:
            with Operations(self._ctx).batch_alter_table(table.name, recreate="always", copy_from=table):
                pass
        finally:
            self._passthrough = False
        # Its indexes went with the old table; the baseline's create_index calls make them again.
        self._indexes[table.name] = set()

    def _rename_constraints(self, table: Table) -> None:
        conn = self._ctx.connection
        assert conn is not None
        insp = inspect(conn)
        preparer = self._ctx.dialect.identifier_preparer
        wanted: dict[tuple[str, ...], Any] = {}
        for con in table.constraints:
            if not isinstance(con, PrimaryKeyConstraint | UniqueConstraint | ForeignKeyConstraint):
                continue
            cols = tuple(c.name for c in con.columns)
            if isinstance(con, PrimaryKeyConstraint):
                wanted[("pk",)] = con
            elif isinstance(con, UniqueConstraint):
                wanted[("uq", *cols)] = con
            elif isinstance(con, ForeignKeyConstraint):
                wanted[("fk", con.elements[0].target_fullname.split(".")[0], *cols)] = con
        found: list[tuple[tuple[str, ...], str | None]] = [
            (("pk",), insp.get_pk_constraint(table.name).get("name"))
        ]
        found += [(("uq", *u["column_names"]), u["name"]) for u in insp.get_unique_constraints(table.name)]
        found += [
            (("fk", f["referred_table"], *f["constrained_columns"]), f["name"])
            for f in insp.get_foreign_keys(table.name)
        ]
        for key, old in found:
            target = wanted.get(key)
            if target is None or old is None:
                continue
            new = preparer.format_constraint(target)  # quoted, truncated as CREATE would
            if new is not None and preparer.quote(old) != new:
                conn.exec_driver_sql(
                    f"ALTER TABLE {preparer.format_table(table)} RENAME CONSTRAINT {preparer.quote(old)} TO {new}"
                )


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    # WAL keeps earlier commits readable after a crash mid-write; foreign keys on.
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()
