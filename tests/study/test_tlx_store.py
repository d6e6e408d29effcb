"""NASA-TLX questionnaires in the store (real SQLite and PostgreSQL): stored, listed, tied to a reaching run, refused."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from backend.errors import InputDataError, NotFoundError
from backend.study.store import Store
from backend.study.tlx import TlxResponse, pairs

RATINGS = {"mental": 70, "physical": 20, "temporal": 45, "performance": 30, "effort": 60, "frustration": 10}
PREFERENCE = ["mental", "effort", "temporal", "performance", "frustration", "physical"]


def _choices() -> list[list[str]]:
    rank = {k: i for i, k in enumerate(PREFERENCE)}
    return [[a, b, a if rank[a] < rank[b] else b] for a, b in pairs()]


def _run(store: Store, study_id: int, participant_id: int, subroutine: int) -> int:
    result = {"subroutine": subroutine, "total_s": 300.0, "success_rate": 1.0, "reaches": []}
    return store.add_reaching_run(study_id, participant_id, result).id


@pytest.fixture
def store(db_url: str) -> Iterator[Store]:
    s = Store(db_url)
    yield s
    s.close()


def test_responses_are_stored_listed_and_survive_reopening(store: Store, db_url: str) -> None:
    study = store.create_study("pilot").id
    p1 = store.create_participant("P01").id
    p2 = store.create_participant("P02").id
    run = _run(store, study, p1, 2)
    a = store.add_tlx_response(study, p1, TlxResponse.build(RATINGS, _choices()), reaching_run_id=run)
    assert a.subroutine == 2 and a.reaching_run_id == run  # the run's subroutine is taken
    assert a.raw == pytest.approx(235 / 6) and a.weighted == pytest.approx(53.0)
    b = store.add_tlx_response(study, p2, TlxResponse.build(RATINGS), subroutine=3)
    assert b.weighted is None and b.pairwise is None and b.reaching_run_id is None
    store.close()

    again = Store(db_url)
    both = again.list_tlx_responses(study)
    assert [r.id for r in both] == [a.id, b.id]
    first = both[0]
    assert first.ratings == RATINGS
    assert (
        first.pairwise is not None
        and len(first.pairwise) == 15
        and first.pairwise[0] == ["mental", "physical", "mental"]
    )
    assert [r.id for r in again.list_tlx_responses(study, participant_id=p2)] == [b.id]
    assert again.list_tlx_responses(again.default_study().id) == []
    again.close()


def test_bad_references_are_refused_and_nothing_is_stored(store: Store) -> None:
    study = store.create_study("pilot").id
    other_study = store.create_study("other").id
    p1 = store.create_participant("P01").id
    p2 = store.create_participant("P02").id
    resp = TlxResponse.build(RATINGS)
    with pytest.raises(NotFoundError, match="participant 99"):
        store.add_tlx_response(study, 99, resp)
    with pytest.raises(NotFoundError, match="study 99"):
        store.add_tlx_response(99, p1, resp)
    with pytest.raises(NotFoundError, match="reaching run 99"):
        store.add_tlx_response(study, p1, resp, reaching_run_id=99)
    run = _run(store, study, p1, 2)
    with pytest.raises(InputDataError, match="another participant"):
        store.add_tlx_response(study, p2, resp, reaching_run_id=run)
    with pytest.raises(InputDataError, match="another participant or study"):
        store.add_tlx_response(other_study, p1, resp, reaching_run_id=run)
    with pytest.raises(InputDataError, match="was subroutine 2, not 3"):
        store.add_tlx_response(study, p1, resp, reaching_run_id=run, subroutine=3)
    with pytest.raises(InputDataError, match="1, 2 or 3"):
        store.add_tlx_response(study, p1, resp, subroutine=4)
    assert store.list_tlx_responses(study) == [] and store.list_tlx_responses(other_study) == []
    with pytest.raises(NotFoundError):
        store.list_tlx_responses(99)
