from __future__ import annotations

import datetime as dt
from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Response, status
from pydantic import BaseModel

from backend.api.deps import StoreDep
from backend.api.schemas import CalibrationSummaryOut, ParticipantIn, ParticipantOut
from backend.api.security import PrincipalDep
from backend.study.sessions import MAX_PAGE

router = APIRouter(tags=["participants"])


@router.get("/participants", response_model=list[ParticipantOut], summary="Participants, a page at a time")
def list_participants(
    store: StoreDep,
    response: Response,
    offset: int = Query(0, ge=0),
    limit: int = Query(MAX_PAGE, ge=1, le=MAX_PAGE),
    archived: Literal["exclude", "include", "only"] = Query(
        "exclude",
        description="exclude (default): those in use, as the pickers list them; include: everyone; "
        "only: the archived",
    ),
) -> list[ParticipantOut]:
    which = _ARCHIVED[archived]
    response.headers["X-Total-Count"] = str(store.count_participants(archived=which))
    return [ParticipantOut.of(p) for p in store.list_participants(offset, limit, archived=which)]


_ARCHIVED: dict[str, bool | None] = {"exclude": False, "include": None, "only": True}


@router.post("/participants", response_model=ParticipantOut, status_code=status.HTTP_201_CREATED)
def create_participant(body: ParticipantIn, store: StoreDep) -> ParticipantOut:
    return ParticipantOut.of(store.create_participant(body.code, body.notes))


@router.get("/participants/{participant_id}", response_model=ParticipantOut)
def get_participant(participant_id: int, store: StoreDep) -> ParticipantOut:
    return ParticipantOut.of(store.get_participant(participant_id))


@router.post(
    "/participants/{participant_id}/archive",
    response_model=ParticipantOut,
    summary="Archive a participant: their data and exports stay; they leave the pickers",
)
def archive_participant(participant_id: int, store: StoreDep, who: PrincipalDep) -> ParticipantOut:
    assert who.user is not None  # WRITE access: a staff account
    return ParticipantOut.of(store.set_participant_archived(participant_id, True, by=who.user.id))


@router.post(
    "/participants/{participant_id}/unarchive",
    response_model=ParticipantOut,
    summary="Bring an archived participant back into use",
)
def unarchive_participant(participant_id: int, store: StoreDep, who: PrincipalDep) -> ParticipantOut:
    assert who.user is not None
    return ParticipantOut.of(store.set_participant_archived(participant_id, False, by=who.user.id))


@router.get("/participants/{participant_id}/calibrations", response_model=list[CalibrationSummaryOut])
def list_calibrations(participant_id: int, store: StoreDep) -> list[CalibrationSummaryOut]:
    return [CalibrationSummaryOut.of(r) for r in store.list_calibrations(participant_id)]


# -- the audit trail ------------------------------------------------------------------------------
class AuditOut(BaseModel):
    id: int
    at: dt.datetime
    username: str | None
    action: str
    object_type: str
    object_id: int
    detail: str


class AuditPage(BaseModel):
    items: list[AuditOut]
    total: int
    offset: int
    limit: int


@router.get("/audit", response_model=AuditPage, tags=["accounts"], summary="Who changed what, and when")
def audit_trail(
    store: StoreDep,
    object_type: str | None = Query(None, max_length=32, description="e.g. participant or user"),
    object_id: int | None = None,
    offset: int = 0,
    limit: int = 100,
) -> AuditPage:
    if offset < 0 or not 1 <= limit <= 500:
        raise HTTPException(422, "offset is 0 or more and limit between 1 and 500")
    items, total = store.audit.entries(object_type=object_type, object_id=object_id, offset=offset, limit=limit)
    return AuditPage(
        items=[AuditOut(**vars(e)) for e in items], total=total, offset=offset, limit=limit
    )
