"""Sessions, their runs, trials, event log and recordings (paged where lists grow)."""

from __future__ import annotations

import datetime as dt
from typing import Any, Generic, Literal, TypeVar

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from backend.api.deps import SessionsDep, StoreDep
from backend.api.security import PrincipalDep
from backend.recording import describe_recording
from backend.study.sessions import MAX_PAGE, EventRecord, Page, RunRecord, SessionRecord, TrialRecord

router = APIRouter(tags=["sessions"])
T = TypeVar("T")


class PageOut(BaseModel, Generic[T]):
    items: list[T]
    total: int = Field(description="How many there are in all")
    offset: int
    limit: int


class SessionOut(BaseModel):
    id: int
    study_id: int
    participant_id: int
    participant_code: str
    status: str
    started_at: dt.datetime
    ended_at: dt.datetime | None
    duration_s: float | None
    calibration_id: int | None
    operator: str
    notes: str
    recorded: bool
    devices: list[dict[str, Any]]
    recording: dict[str, Any] | None = Field(description="The streams as stored when the session ended")


class SessionIn(BaseModel):
    participant_id: int
    study_id: int | None = Field(None, description="Default: the default study")
    notes: str = Field("", max_length=2000)
    record: bool = Field(True, description="Record every device stream while the session runs")


class RunOut(BaseModel):
    id: int
    session_id: int
    name: str
    kind: str
    condition: str
    started_at: dt.datetime
    ended_at: dt.datetime | None
    summary: dict[str, Any]
    reaching_run_id: int | None
    n_trials: int


class RunIn(BaseModel):
    name: str = Field(min_length=1, max_length=64)
    kind: Literal["reaching", "calibration", "task", "condition"] = "task"
    condition: str = Field("", max_length=64)


class RunEndIn(BaseModel):
    summary: dict[str, Any] = Field(default_factory=dict)


class TrialOut(BaseModel):
    id: int
    run_id: int
    index: int
    target: str
    started_s: float | None
    ended_s: float | None
    success: bool
    data: dict[str, Any]


class TrialIn(BaseModel):
    target: str = Field("", max_length=64)
    started_s: float | None = None
    ended_s: float | None = None
    success: bool
    data: dict[str, Any] = Field(default_factory=dict)


class EventOut(BaseModel):
    id: int
    session_id: int
    t_s: float = Field(description="Seconds since the session started")
    kind: str
    detail: dict[str, Any]
    logged_at: dt.datetime


class EventIn(BaseModel):
    kind: str = Field(min_length=1, max_length=32, description="e.g. note, sync, task_start")
    detail: dict[str, Any] = Field(default_factory=dict)


def _session_out(store: StoreDep, s: SessionRecord) -> SessionOut:
    return SessionOut(
        id=s.id,
        study_id=s.study_id,
        participant_id=s.participant_id,
        participant_code=store.get_participant(s.participant_id).code,
        status=s.status,
        started_at=s.started_at,
        ended_at=s.ended_at,
        duration_s=s.duration_s,
        calibration_id=s.calibration_id,
        operator=s.operator,
        notes=s.notes,
        recorded=s.recording_dir is not None,
        devices=s.devices,
        recording=s.recording,
    )


def _run_out(r: RunRecord) -> RunOut:
    return RunOut(**{f: getattr(r, f) for f in RunOut.model_fields})


def _trial_out(t: TrialRecord) -> TrialOut:
    return TrialOut(**{f: getattr(t, f) for f in TrialOut.model_fields})


def _event_out(e: EventRecord) -> EventOut:
    return EventOut(**{f: getattr(e, f) for f in EventOut.model_fields})


def _page(p: Page[Any], items: list[Any]) -> dict[str, Any]:
    return {"items": items, "total": p.total, "offset": p.offset, "limit": p.limit}


@router.get(
    "/sessions", response_model=PageOut[SessionOut], summary="Sessions, oldest first, a page at a time"
)
def list_sessions(
    store: StoreDep,
    study_id: int | None = None,
    participant_id: int | None = None,
    offset: int = Query(0, ge=0),
    limit: int = Query(50, ge=1, le=MAX_PAGE),
) -> dict[str, Any]:
    if study_id is not None:
        store.get_study(study_id)
    if participant_id is not None:
        store.get_participant(participant_id)
    page = store.sessions.list_sessions(
        study_id=study_id, participant_id=participant_id, offset=offset, limit=limit
    )
    return _page(page, [_session_out(store, s) for s in page.items])


@router.post(
    "/sessions", response_model=SessionOut, status_code=201, summary="Start a session (and its recording)"
)
def start_session(body: SessionIn, store: StoreDep, sessions: SessionsDep, who: PrincipalDep) -> SessionOut:
    study_id = store.default_study().id if body.study_id is None else body.study_id
    s = sessions.start(study_id, body.participant_id, operator=who.name, notes=body.notes, record=body.record)
    return _session_out(store, s)


@router.get("/sessions/{session_id}", response_model=SessionOut)
def get_session(session_id: int, store: StoreDep) -> SessionOut:
    return _session_out(store, store.sessions.get_session(session_id))


@router.post(
    "/sessions/{session_id}/end", response_model=SessionOut, summary="End a session (its recording is closed)"
)
def end_session(session_id: int, store: StoreDep, sessions: SessionsDep) -> SessionOut:
    return _session_out(store, sessions.end(session_id))


@router.get(
    "/sessions/{session_id}/recording", summary="The session's recorded streams as they are on disk now"
)
def session_recording(session_id: int, store: StoreDep, sessions: SessionsDep) -> dict[str, Any]:
    s = store.sessions.get_session(session_id)
    if s.recording_dir is None:
        return {"streams": {}, "note": "this session records no streams"}
    directory = sessions.data_dir / s.recording_dir
    if not directory.is_dir():
        return {"streams": {}, "note": "no stream has been written yet"}
    return describe_recording(directory)


@router.get("/sessions/{session_id}/runs", response_model=list[RunOut])
def list_runs(session_id: int, store: StoreDep) -> list[RunOut]:
    return [_run_out(r) for r in store.sessions.list_runs(session_id)]


@router.post("/sessions/{session_id}/runs", response_model=RunOut, status_code=201, summary="Start a run")
def start_run(session_id: int, body: RunIn, store: StoreDep, sessions: SessionsDep) -> RunOut:
    run = store.sessions.start_run(session_id, body.name, body.kind, body.condition)
    sessions.log_event(session_id, "run_started", {"run_id": run.id, "name": run.name, "kind": run.kind})
    return _run_out(run)


@router.post("/runs/{run_id}/end", response_model=RunOut, summary="End a run with its summary")
def end_run(run_id: int, body: RunEndIn, store: StoreDep, sessions: SessionsDep) -> RunOut:
    run = store.sessions.end_run(run_id, body.summary)
    if store.sessions.get_session(run.session_id).status == "running":
        sessions.log_event(run.session_id, "run_ended", {"run_id": run.id, "name": run.name})
    return _run_out(run)


@router.get("/runs/{run_id}/trials", response_model=list[TrialOut])
def list_trials(run_id: int, store: StoreDep) -> list[TrialOut]:
    return [_trial_out(t) for t in store.sessions.list_trials(run_id)]


@router.post(
    "/runs/{run_id}/trials", response_model=TrialOut, status_code=201, summary="Add a trial's outcome"
)
def add_trial(run_id: int, body: TrialIn, store: StoreDep) -> TrialOut:
    t = store.sessions.add_trial(
        run_id,
        target=body.target,
        started_s=body.started_s,
        ended_s=body.ended_s,
        success=body.success,
        data=body.data,
    )
    return _trial_out(t)


@router.get(
    "/sessions/{session_id}/events", response_model=PageOut[EventOut], summary="The event log, in time order"
)
def list_events(
    session_id: int,
    store: StoreDep,
    offset: int = Query(0, ge=0),
    limit: int = Query(MAX_PAGE, ge=1, le=MAX_PAGE),
) -> dict[str, Any]:
    page = store.sessions.list_events(session_id, offset=offset, limit=limit)
    return _page(page, [_event_out(e) for e in page.items])


@router.post(
    "/sessions/{session_id}/events", response_model=EventOut, status_code=201, summary="Log an event now"
)
def log_event(session_id: int, body: EventIn, sessions: SessionsDep) -> EventOut:
    return _event_out(sessions.log_event(session_id, body.kind.strip(), body.detail))
