from __future__ import annotations

from fastapi import APIRouter, Query, Response, status

from backend.api.deps import StoreDep
from backend.api.schemas import CalibrationSummaryOut, ParticipantIn, ParticipantOut
from backend.study.sessions import MAX_PAGE

router = APIRouter(tags=["participants"])


@router.get("/participants", response_model=list[ParticipantOut], summary="Participants, a page at a time")
def list_participants(
    store: StoreDep,
    response: Response,
    offset: int = Query(0, ge=0),
    limit: int = Query(MAX_PAGE, ge=1, le=MAX_PAGE),
) -> list[ParticipantOut]:
    response.headers["X-Total-Count"] = str(store.count_participants())
    return [ParticipantOut.of(p) for p in store.list_participants(offset, limit)]


@router.post("/participants", response_model=ParticipantOut, status_code=status.HTTP_201_CREATED)
def create_participant(body: ParticipantIn, store: StoreDep) -> ParticipantOut:
    return ParticipantOut.of(store.create_participant(body.code, body.notes))


@router.get("/participants/{participant_id}", response_model=ParticipantOut)
def get_participant(participant_id: int, store: StoreDep) -> ParticipantOut:
    return ParticipantOut.of(store.get_participant(participant_id))


@router.get("/participants/{participant_id}/calibrations", response_model=list[CalibrationSummaryOut])
def list_calibrations(participant_id: int, store: StoreDep) -> list[CalibrationSummaryOut]:
    return [CalibrationSummaryOut.of(r) for r in store.list_calibrations(participant_id)]
