from __future__ import annotations

from pathlib import Path

import pytest

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.store import Store


@pytest.fixture
def store(tmp_path: Path) -> Store:
    s = Store(f"sqlite:///{tmp_path / 'v.sqlite3'}")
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


def test_accepting_a_calibration_supersedes_the_previous_one(store: Store, tmp_path: Path) -> None:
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
    again = Store(f"sqlite:///{tmp_path / 'v.sqlite3'}")
    assert again.accepted_calibration(p.id).id == b.id
    again.close()


def test_a_failed_write_leaves_the_store_as_it_was(store: Store) -> None:
    p = store.create_participant("P03")
    with pytest.raises(ValueError):
        store.add_calibration(p.id, "gp", b"m", {"bad": float("nan")}, 10, None)
    assert store.list_calibrations(p.id) == []
    with pytest.raises(NotFoundError):
        store.add_calibration(999, "gp", b"m", {}, 10, None)
