from __future__ import annotations

from collections.abc import Iterator

import pytest

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.store import Store


@pytest.fixture
def store(db_url: str) -> Iterator[Store]:
    s = Store(db_url)
    yield s
    s.close()


def test_participants_are_created_listed_and_unique(store: Store) -> None:
    p = store.create_participant("P01", "right-eye dominant")
    assert store.get_participant(p.id).code == "P01"
    assert [x.code for x in store.list_participants()] == ["P01"]
    with pytest.raises(ConflictError):
        store.create_participant("P01")


@pytest.mark.parametrize("code", ["", "John Smith", "a" * 40, "-x"])
def test_bad_codes_are_refused(store: Store, code: str) -> None:
    with pytest.raises(InputDataError):
        store.create_participant(code)


def test_a_long_code_is_refused_with_the_limit(store: Store) -> None:
    with pytest.raises(InputDataError, match=r"at most 32 characters \(this one has 300\)"):
        store.create_participant("P" * 300)
    assert store.list_participants(archived=None) == []


def test_archiving_keeps_the_participant_and_writes_the_audit_trail(store: Store) -> None:
    admin = store.accounts.create_user("root", "a long enough password", "admin")
    p = store.create_participant("A01")
    store.create_participant("A02")
    session = store.sessions.start_session(store.default_study().id, p.id, record=False)
    with pytest.raises(ConflictError, match=f"session {session.id} running"):
        store.set_participant_archived(p.id, True, by=admin.id)
    assert store.audit.entries()[1] == 0  # a refused change leaves no trace
    store.sessions.end_session(session.id)
    archived = store.set_participant_archived(p.id, True, by=admin.id)
    assert archived.archived and archived.archived_by == "root"
    assert [x.code for x in store.list_participants()] == ["A02"]
    assert [x.code for x in store.list_participants(archived=True)] == ["A01"]
    assert store.count_participants(archived=None) == 2
    with pytest.raises(ConflictError, match="A01 is archived"):
        store.active_participant(p.id)
    with pytest.raises(ConflictError, match="A01 is archived"):
        store.sessions.start_session(store.default_study().id, p.id, record=False)
    assert store.sessions.get_session(session.id).participant_id == p.id  # nothing of theirs is gone
    store.set_participant_archived(p.id, False, by=None)  # the command line: no account
    entries, total = store.audit.entries(object_type="participant", object_id=p.id)
    assert total == 2
    assert [(e.action, e.username) for e in entries] == [("participant.unarchive", None), ("participant.archive", "root")]
    assert not store.active_participant(p.id).archived


def test_accepting_a_calibration_supersedes_the_previous_one(store: Store, db_url: str) -> None:
    p = store.create_participant("P02")
    a = store.add_calibration(p.id, "gp", b"model-a", {"split": None}, 800, 0.9)
    b = store.add_calibration(p.id, "gp", b"model-b", {"split": None}, 900, 0.8)
    with pytest.raises(ConflictError):
        store.accepted_calibration(p.id)
    store.set_calibration_status(a.id, "accepted")
    store.set_calibration_status(b.id, "accepted")
    assert store.accepted_calibration(p.id).id == b.id
    assert store.get_calibration(a.id).status == "superseded"
    assert store.calibration_model(b.id) == b"model-b"
    # Reopening the database finds everything again.
    store.close()
    again = Store(db_url)
    assert again.accepted_calibration(p.id).id == b.id
    again.close()


def test_a_failed_write_leaves_the_store_as_it_was(store: Store) -> None:
    p = store.create_participant("P03")
    with pytest.raises(ValueError):
        store.add_calibration(p.id, "gp", b"m", {"bad": float("nan")}, 10, None)
    assert store.list_calibrations(p.id) == []
    with pytest.raises(NotFoundError):
        store.add_calibration(999, "gp", b"m", {}, 10, None)


def test_studies_keep_their_button_layout_and_reaching_runs(store: Store, db_url: str) -> None:
    study = store.create_study("reaching pilot")
    assert store.default_study().name == "default"
    assert store.default_study().id == store.default_study().id  # created once
    with pytest.raises(ConflictError):
        store.create_study("reaching pilot")
    assert store.button_layout(study.id) is None
    layout = {"buttons": [{"name": "L", "x_px": 100, "y_px": 700, "w_px": 150, "h_px": 80, "dwell_s": 0.8}]}
    store.set_button_layout(study.id, layout)
    assert store.button_layout(study.id) == layout
    assert store.get_study(study.id).has_button_layout
    p = store.create_participant("P01")
    run = {"subroutine": 2, "total_s": 250.0, "success_rate": 1.0, "reaches": []}
    rec = store.add_reaching_run(study.id, p.id, run)
    assert rec.result == run and rec.subroutine == 2
    with pytest.raises(InputDataError):
        store.add_reaching_run(study.id, p.id, {"subroutine": 4, "total_s": 1.0, "success_rate": 1.0})
    with pytest.raises(InputDataError):
        store.add_reaching_run(study.id, p.id, {"total_s": 1.0})
    with pytest.raises(NotFoundError):
        store.add_reaching_run(study.id, 999, run)
    # A refused write stored nothing; the store reopens with what was there.
    store.close()
    again = Store(db_url)
    assert [r.id for r in again.list_reaching_runs(study.id)] == [rec.id]
    assert again.list_reaching_runs(study.id, participant_id=p.id)[0].total_s == 250.0
    assert again.button_layout(study.id) == layout
    again.close()


def test_a_study_keeps_its_measured_workspace_plane(store: Store) -> None:
    study = store.create_study("plane")
    assert store.workspace_plane(study.id) is None
    store.set_workspace_plane(study.id, {"size_px": [10, 10]}, 0.002, 0.004)
    store.set_workspace_plane(study.id, {"size_px": [20, 20]}, 0.001, 0.003)  # replaced, not added
    plane, rms, _ = store.workspace_plane(study.id)  # type: ignore[misc]
    assert plane == {"size_px": [20, 20]} and rms == 0.001
    with pytest.raises(NotFoundError):
        store.set_workspace_plane(999, {}, 0.0, 0.0)
