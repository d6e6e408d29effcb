"""NASA-TLX questionnaires (paper 001, section III-C): the scales, responses and per-subroutine means."""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request
from pydantic import BaseModel

from backend.api.deps import StoreDep
from backend.api.security import SESSION_COOKIE, PrincipalDep
from backend.study import tlx
from backend.study.store import Store, TlxRecord

router = APIRouter(tags=["tlx"])


class SubscaleOut(BaseModel):
    key: str
    abbrev: str
    title: str
    question: str
    low: str
    high: str
    description: str


class ScalesOut(BaseModel):
    subscales: list[SubscaleOut]
    pairs: list[tuple[str, str]]
    step: int
    max: int
    note: str


class TlxIn(BaseModel):
    participant_id: int
    study_id: int | None = None
    reaching_run_id: int | None = None
    subroutine: int | None = None
    session_id: int | None = None  # default: the participant's running session, if any
    # Values are checked by backend.study.tlx, whose sentences name the subscale.
    ratings: dict[str, Any]
    pairwise: list[list[Any]] | None = None


class TlxOut(BaseModel):
    id: int
    study_id: int
    participant_id: int
    reaching_run_id: int | None
    subroutine: int | None
    created_at: dt.datetime
    ratings: dict[str, int]
    pairwise: list[list[str]] | None
    weights: dict[str, int] | None
    raw: float
    weighted: float | None
    session_id: int | None

    @classmethod
    def of(cls, r: TlxRecord) -> TlxOut:
        weights = None if r.pairwise is None else tlx.weights_from_choices(r.pairwise)
        return cls(
            id=r.id,
            study_id=r.study_id,
            participant_id=r.participant_id,
            reaching_run_id=r.reaching_run_id,
            subroutine=r.subroutine,
            created_at=r.created_at,
            ratings=r.ratings,
            pairwise=r.pairwise,
            weights=weights,
            raw=r.raw,
            weighted=r.weighted,
            session_id=r.session_id,
        )


class SummaryGroup(BaseModel):
    subroutine: int | None  # None: questionnaires not tied to a subroutine
    n: int
    means: dict[str, float]  # per subscale
    raw: float
    weighted: float | None
    n_weighted: int


class SummaryOut(BaseModel):
    study_id: int
    participant_id: int | None
    subscales: list[SubscaleOut]
    groups: list[SummaryGroup]


def _study_id(store: Store, study_id: int | None) -> int:
    return store.default_study().id if study_id is None else store.get_study(study_id).id


def _subscales() -> list[SubscaleOut]:
    return [SubscaleOut(**s.to_dict()) for s in tlx.SUBSCALES]


@router.get("/tlx/scales")
def scales() -> ScalesOut:
    return ScalesOut(
        subscales=_subscales(),
        pairs=tlx.pairs(),
        step=tlx.STEP,
        max=tlx.MAX_RATING,
        note="Every scale runs from low workload (0) to high workload (100); on Performance 0 is "
        "'Perfect' and 100 is 'Failure', so a low number is good on all six.",
    )


@router.post("/tlx/responses", status_code=201)
def add_response(body: TlxIn, request: Request, store: StoreDep, who: PrincipalDep) -> TlxOut:
    response = tlx.TlxResponse.build(body.ratings, body.pairwise)
    study_id = _study_id(store, body.study_id)
    if who.link is not None:
        # A participant through their link: their own questionnaire only, once.
        scope = who.link.scope
        if (
            who.link.purpose != "tlx"
            or body.participant_id != who.link.participant_id
            or study_id != who.link.study_id
            or body.reaching_run_id != scope.get("reaching_run_id", body.reaching_run_id)
        ):
            raise HTTPException(
                403, "this link is for another questionnaire: ask the study team for the right one"
            )
    record = store.add_tlx_response(
        study_id,
        body.participant_id,
        response,
        reaching_run_id=body.reaching_run_id,
        subroutine=body.subroutine,
        session_id=body.session_id,
    )
    if who.link is not None and (cookie := request.cookies.get(SESSION_COOKIE)):
        store.accounts.close_login(cookie)
    return TlxOut.of(record)


@router.get("/tlx/responses")
def list_responses(
    store: StoreDep, study_id: int | None = Query(None), participant_id: int | None = Query(None)
) -> list[TlxOut]:
    if participant_id is not None:
        store.get_participant(participant_id)
    return [TlxOut.of(r) for r in store.list_tlx_responses(_study_id(store, study_id), participant_id)]


@router.get("/tlx/summary")
def summary(
    store: StoreDep, study_id: int | None = Query(None), participant_id: int | None = Query(None)
) -> SummaryOut:
    """Per subroutine: the mean of each subscale, of the raw and of the weighted TLX (Fig. 4)."""
    if participant_id is not None:
        store.get_participant(participant_id)
    sid = _study_id(store, study_id)
    by_sub: dict[int | None, list[TlxRecord]] = {}
    for r in store.list_tlx_responses(sid, participant_id):
        by_sub.setdefault(r.subroutine, []).append(r)
    groups = []
    for sub in sorted(by_sub, key=lambda s: (s is None, s or 0)):
        rs = by_sub[sub]
        weighted = [r.weighted for r in rs if r.weighted is not None]
        groups.append(
            SummaryGroup(
                subroutine=sub,
                n=len(rs),
                means={k: sum(r.ratings[k] for r in rs) / len(rs) for k in tlx.KEYS},
                raw=sum(r.raw for r in rs) / len(rs),
                weighted=sum(weighted) / len(weighted) if weighted else None,
                n_weighted=len(weighted),
            )
        )
    return SummaryOut(study_id=sid, participant_id=participant_id, subscales=_subscales(), groups=groups)
