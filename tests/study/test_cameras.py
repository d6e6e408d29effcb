"""Stored camera calibrations on both back ends: pending, accepted (one per camera), refused bad numbers."""

from __future__ import annotations

import math

import pytest

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.store import Store


@pytest.fixture
def store(db_url: str) -> Store:
    return Store(db_url)


def _add(store: Store, camera: str = "eye", fx: float = 400.0):  # type: ignore[no-untyped-def]
    return store.cameras.add(
        camera,
        size_px=(320, 240),
        intrinsics_px=(fx, fx, 160.0, 120.0),
        distortion=[0.01, -0.02, 0.0, 0.0, 0.0],
        rms_px=0.21,
        board={"columns": 9, "rows": 6, "square_mm": 25.0},
        images=[{"name": "a.png", "found": True, "error_px": 0.2}],
    )


def test_accepting_supersedes_the_cameras_previous_calibration(store: Store) -> None:
    first, second, other = _add(store), _add(store, fx=410.0), _add(store, "scene")
    assert first.status == "pending" and first.images[0]["name"] == "a.png"
    store.cameras.set_status(first.id, "accepted")
    store.cameras.set_status(other.id, "accepted")
    store.cameras.set_status(second.id, "accepted")
    assert store.cameras.get(first.id).status == "superseded"
    accepted = store.cameras.accepted("eye")
    assert accepted is not None and accepted.id == second.id and accepted.fx_px == 410.0
    assert store.cameras.accepted("scene") is not None  # another camera is untouched
    with pytest.raises(ConflictError):
        store.cameras.set_status(first.id, "accepted")


def test_bad_calibrations_are_refused(store: Store) -> None:
    with pytest.raises(InputDataError, match="non-finite"):
        _add(store, fx=math.nan)
    with pytest.raises(InputDataError, match="name"):
        _add(store, camera=" ")
    with pytest.raises(NotFoundError):
        store.cameras.get(99)
    assert store.cameras.list() == []
