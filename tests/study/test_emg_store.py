"""EMG imports in the store (real SQLite and PostgreSQL): stored with envelopes and per-run means, listed,
survive reopening; a failed import stores nothing."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from backend.errors import InputDataError, NotFoundError
from backend.study import emg
from backend.study.store import Store

FS = 2000.0


def _analysis(seconds: float = 6.0) -> emg.EmgAnalysis:
    t = np.arange(int(seconds * FS)) / FS
    base = np.sin(2 * np.pi * 100 * t) * np.where(t < seconds / 2, 1.0, 0.3)
    rec = emg.EmgRecording(
        t_s=t,
        channels={"deltoid": base, "biceps brachii": 2 * base, "triceps brachii": 0.5 * base},
        rate_hz=FS,
    )
    return emg.analyse(rec, runs=[("sub1", 0.5, 2.5), ("sub2", 3.5, 5.5)])


@pytest.fixture
def store(db_url: str) -> Iterator[Store]:
    s = Store(db_url)
    yield s
    s.close()


def test_an_import_is_stored_listed_and_survives_reopening(store: Store, db_url: str) -> None:
    study = store.create_study("pilot").id
    p1 = store.create_participant("P01").id
    p2 = store.create_participant("P02").id
    a = store.add_emg_import(study, p1, _analysis(), source_name="p01.csv", n_samples=12000)
    b = store.add_emg_import(study, p2, _analysis(), source_name="p02.edf", n_samples=12000)
    assert a.muscles == list(emg.DEFAULT_MUSCLES) and a.rate_hz == FS and a.n_samples == 12000
    assert a.mvc_source == "experiment maximum" and set(a.mvc) == set(emg.DEFAULT_MUSCLES)
    assert a.summary["sub1"]["global"] == pytest.approx(1.0, rel=0.03)
    assert a.summary["sub2"]["global"] == pytest.approx(0.3, rel=0.03)
    assert a.runs == [("sub1", 0.5, 2.5), ("sub2", 3.5, 5.5)]
    assert [r.id for r in store.list_emg_imports(study)] == [a.id, b.id]
    assert [r.id for r in store.list_emg_imports(study, participant_id=p2)] == [b.id]
    store.close()
    again = Store(db_url)
    assert again.emg_import(a.id) == a
    t, series = again.emg_envelopes(a.id)
    assert set(series) == {*emg.DEFAULT_MUSCLES, "global"}
    assert len(t) == 600 and all(len(v) == 600 for v in series.values())  # 6 s at 100 Hz
    assert float(np.median(series["global"][50:250])) == pytest.approx(1.0, rel=0.03)
    again.close()


def test_a_failed_import_stores_nothing(store: Store) -> None:
    study = store.create_study("pilot").id
    p1 = store.create_participant("P01").id
    with pytest.raises(NotFoundError, match="participant 999"):
        store.add_emg_import(study, 999, _analysis(), source_name="x.csv", n_samples=1)
    with pytest.raises(NotFoundError, match="study 999"):
        store.add_emg_import(999, p1, _analysis(), source_name="x.csv", n_samples=1)
    bad = replace(_analysis(), summary={"sub1": {"global": float("nan")}})
    with pytest.raises(InputDataError, match="non-finite.*nothing was stored"):
        store.add_emg_import(study, p1, bad, source_name="x.csv", n_samples=1)
    assert store.list_emg_imports(study) == []
    with pytest.raises(NotFoundError, match="EMG import 1 "):
        store.emg_import(1)
    with pytest.raises(NotFoundError):
        store.emg_envelopes(1)
