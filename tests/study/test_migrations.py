"""The Alembic migrations on SQLite and PostgreSQL (real servers): head is exactly Base.metadata,
a database made by the old create_all is adopted with its rows, downgrade/upgrade round-trips,
migrating again is a no-op, and concurrent openers do not both migrate."""

from __future__ import annotations

import threading
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import (
    ForeignKeyConstraint,
    Index,
    MetaData,
    PrimaryKeyConstraint,
    Table,
    UniqueConstraint,
    inspect,
    text,
)
from sqlalchemy.engine import Engine

from backend.study import db
from backend.study.store import Store


@pytest.fixture
def engine(db_url: str) -> Iterator[Engine]:
    e = db.connect(db_url)
    yield e
    e.dispose()


def _heads() -> set[str]:
    return set(ScriptDirectory.from_config(db.alembic_config()).get_heads())


def _current(engine: Engine) -> set[str]:
    with engine.connect() as c:
        return set(MigrationContext.configure(c).get_current_heads())


def _schema_diff(engine: Engine) -> list[Any]:
    db.import_table_modules()
    with engine.connect() as c:
        ctx = MigrationContext.configure(c, opts={"compare_type": True})
        return list(compare_metadata(ctx, db.Base.metadata))


def _legacy_create_all(
    engine: Engine, *, without_tables: Collection[str] = (), without_columns: Collection[str] = ()
) -> None:
    """What the old ``Base.metadata.create_all`` made: the baseline's tables with the back end's own
    constraint names (no naming convention), no alembic_version. ``without_*`` leaves out tables
    and "table.column"s, as a database last opened by an older version of the old code lacks them."""
    tables, indexes = db.baseline_schema()
    legacy = MetaData()  # SQLAlchemy's default naming, as before the convention
    for t in tables:
        if t.name in without_tables:
            continue
        keep = [c for c in t.columns if f"{t.name}.{c.name}" not in without_columns]
        kept = {c.name for c in keep}
        constraints: list[Any] = []
        for con in t.constraints:
            if not isinstance(con, PrimaryKeyConstraint | UniqueConstraint | ForeignKeyConstraint):
                continue
            names = [c.name for c in con.columns]
            if not set(names) <= kept:
                continue
            if isinstance(con, PrimaryKeyConstraint):
                constraints.append(PrimaryKeyConstraint(*names))
            elif isinstance(con, UniqueConstraint):
                constraints.append(UniqueConstraint(*names))
            elif isinstance(con, ForeignKeyConstraint):
                if con.referred_table.name in without_tables:
                    continue
                constraints.append(ForeignKeyConstraint(names, [e.target_fullname for e in con.elements]))
        Table(t.name, legacy, *(c._copy() for c in keep), *constraints)
    for ix in indexes:
        assert ix.table is not None
        table = legacy.tables.get(ix.table.name)
        cols = [c.name for c in ix.columns]
        if table is not None and set(cols) <= set(table.columns.keys()):
            Index(ix.name, *(table.c[c] for c in cols))
    legacy.create_all(engine)


# The database numbers the rows (1 each): explicit ids would not advance PostgreSQL's sequences.
_ROWS = [
    "INSERT INTO participants (code, notes, created_at) VALUES ('P01', 'left-eye dominant', '2026-01-02 03:04:05')",
    "INSERT INTO studies (name, created_at, button_layout_json) VALUES ('pilot', '2026-01-02 03:04:05', '{\"buttons\": []}')",
    "INSERT INTO calibrations (participant_id, method, status, created_at, n_points, validation_mean_cm, model, report_json)"
    " VALUES (1, 'gp', 'accepted', '2026-01-02 03:04:06', 800, 0.9, :model, '{}')",
    "INSERT INTO reaching_runs (study_id, participant_id, subroutine, created_at, total_s, success_rate, result_json)"
    ' VALUES (1, 1, 2, \'2026-01-02 03:05:00\', 250.0, 1.0, \'{"subroutine": 2, "total_s": 250.0, "success_rate": 1.0}\')',
]


def _insert_legacy_rows(engine: Engine) -> None:
    with engine.begin() as c:
        for sql in _ROWS:
            c.execute(text(sql), {"model": b"\x00model\xff"} if ":model" in sql else {})


def _check_legacy_rows(store: Store) -> None:
    p = store.list_participants()[0]
    assert (p.code, p.notes, p.accepted_calibration_id) == ("P01", "left-eye dominant", 1)
    assert store.calibration_model(1) == b"\x00model\xff"
    (study,) = store.list_studies()
    assert study.name == "pilot" and store.button_layout(study.id) == {"buttons": []}
    assert [r.total_s for r in store.list_reaching_runs(study.id)] == [250.0]


def test_a_fresh_database_at_head_is_exactly_the_metadata(engine: Engine) -> None:
    db.migrate(engine)
    assert _current(engine) == _heads()
    # Empty diff: every table, column, index and constraint of Base.metadata has a migration.
    # A failure here usually means a model changed without `make migration MSG="..."`.
    assert _schema_diff(engine) == []
    names = set(inspect(engine).get_table_names())
    assert names == set(db.Base.metadata.tables) | {"alembic_version"}


def test_migrating_again_is_a_no_op(engine: Engine) -> None:
    db.migrate(engine)
    with engine.begin() as c:
        c.execute(
            text(
                "INSERT INTO participants (code, notes, created_at) VALUES ('P01', '', '2026-01-01 00:00:00')"
            )
        )
    before = sorted(inspect(engine).get_table_names())
    db.migrate(engine)
    db.migrate(engine)
    assert sorted(inspect(engine).get_table_names()) == before
    assert _current(engine) == _heads()
    with engine.connect() as c:
        assert c.execute(text("SELECT count(*) FROM alembic_version")).scalar() == 1
        assert c.execute(text("SELECT code FROM participants")).scalars().all() == ["P01"]


def test_a_database_made_by_the_old_create_all_is_adopted_with_its_rows(db_url: str, engine: Engine) -> None:
    _legacy_create_all(engine)
    _insert_legacy_rows(engine)
    assert "alembic_version" not in inspect(engine).get_table_names()
    store = Store(db_url)  # what the console does on start
    try:
        assert _current(engine) == _heads()
        _check_legacy_rows(store)
        # It keeps working: new rows next to the old ones.
        p2 = store.create_participant("P02")
        assert p2.id == 2 and [p.code for p in store.list_participants()] == ["P01", "P02"]
    finally:
        store.close()
    # Exactly what the migrations make, constraint names included (later revisions use them).
    assert _schema_diff(engine) == []
    insp = inspect(engine)
    assert insp.get_pk_constraint("participants")["name"] == "pk_participants"
    assert [u["name"] for u in insp.get_unique_constraints("studies")] == ["uq_studies_name"]
    assert {f["name"] for f in insp.get_foreign_keys("calibrations")} == {
        "fk_calibrations_participant_id_participants"
    }
    store = Store(db_url)  # and it opens again as an ordinary migrated database
    _check_legacy_rows(store)
    store.close()


def test_an_older_create_all_database_gets_the_tables_and_columns_it_lacked(
    db_url: str, engine: Engine
) -> None:
    # As last opened by the version before workspace planes, sessions, TLX and EMG.
    _legacy_create_all(
        engine,
        without_tables={
            "workspace_planes",
            "sessions",
            "runs",
            "trials",
            "session_events",
            "tlx_responses",
            "emg_imports",
        },
        without_columns={"studies.target_panel_json"},
    )
    _insert_legacy_rows(engine)
    store = Store(db_url)
    try:
        _check_legacy_rows(store)
        study = store.list_studies()[0].id
        store.set_target_panel(study, {"targets": []})
        assert store.target_panel(study) == {"targets": []}
        assert store.list_tlx_responses(study) == [] and store.list_emg_imports(study) == []
    finally:
        store.close()
    assert _current(engine) == _heads() and _schema_diff(engine) == []


def test_a_database_that_is_not_ours_is_refused_and_left_as_it_was(engine: Engine) -> None:
    _legacy_create_all(engine)
    with engine.begin() as c:
        c.execute(text("ALTER TABLE participants ADD COLUMN surname VARCHAR(64)"))
        c.execute(
            text(
                "INSERT INTO participants (id, code, notes, created_at, surname) VALUES (1, 'P01', '', '2026-01-01', 'x')"
            )
        )
    with pytest.raises(db.SchemaMismatchError, match="participants has columns this application never made"):
        db.migrate(engine)
    insp = inspect(engine)
    assert "alembic_version" not in insp.get_table_names()
    with engine.connect() as c:
        assert c.execute(text("SELECT surname FROM participants")).scalars().all() == ["x"]
    if engine.dialect.name == "sqlite":
        with engine.connect() as c:  # the pool's connections keep their foreign keys on
            assert c.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1


def test_downgrade_to_base_and_upgrade_again(engine: Engine) -> None:
    db.migrate(engine)
    with engine.begin() as c:
        command.downgrade(db.alembic_config(c), "base")
    assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    db.migrate(engine)
    assert _current(engine) == _heads() and _schema_diff(engine) == []


def test_concurrent_openers_migrate_once(db_url: str) -> None:
    engines = [db.connect(db_url) for _ in range(4)]
    errors: list[BaseException] = []
    barrier = threading.Barrier(len(engines))

    def open_one(e: Engine) -> None:
        try:
            barrier.wait()
            db.migrate(e)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=open_one, args=(e,)) for e in engines]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    try:
        assert errors == []
        assert _current(engines[0]) == _heads() and _schema_diff(engines[0]) == []
    finally:
        for e in engines:
            e.dispose()


def test_the_configured_database_url_opens_the_console_store(db_url: str, tmp_path: Path) -> None:
    # What the app does on start (backend.app): Settings' URL -> Store -> migrated database.
    # (Store level: the API now needs a login, which tests/api covers.)
    from backend.config import Settings

    settings = Settings(data_dir=tmp_path, database_url=db_url)
    store = Store(settings.resolved_database_url)
    try:
        p = store.create_participant("P01", "left-eye dominant")
        cal = store.add_calibration(p.id, "gp", b"\x00\x01model", {"split": None}, 800, 0.9)
        store.set_calibration_status(cal.id, "accepted")
        assert store.accepted_calibration(p.id).id == cal.id
        assert store.calibration_model(cal.id) == b"\x00\x01model"
        assert store.get_participant(p.id).created_at.tzinfo is None  # naive UTC on both back ends
    finally:
        store.close()
