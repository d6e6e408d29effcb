"""Guided reaching (paper 001): studies, the gaze-button layout per study, runs and results."""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import APIRouter, Query, Response
from pydantic import BaseModel, Field

from backend.api.deps import ReachingDep, StoreDep
from backend.runtime.reaching import ReachingState
from backend.study.sessions import MAX_PAGE
from backend.study.store import ReachingRunRecord, Study

router = APIRouter(tags=["reaching"])


class StudyIn(BaseModel):
    name: str = Field(min_length=1, max_length=64)


class StudyOut(BaseModel):
    id: int
    name: str
    created_at: dt.datetime
    has_button_layout: bool

    @classmethod
    def of(cls, s: Study) -> StudyOut:
        return cls(id=s.id, name=s.name, created_at=s.created_at, has_button_layout=s.has_button_layout)


class TargetOut(BaseModel):
    name: str
    x_px: float
    y_px: float
    radius_px: float


class WorkspaceOut(BaseModel):
    """The plane, the study's button layout (ButtonLayout.to_dict) and the lit-target panel."""

    study_id: int
    plane_size_px: tuple[int, int]
    plane_size_cm: tuple[float, float]
    layout: dict[str, Any]
    targets: list[TargetOut]
    stored: bool
    plane_measured: bool  # T_WS^B from touched corners (else the rig's nominal placement)
    plane_rms_mm: float | None = None
    plane_measured_at: dt.datetime | None = None


class PlaneFitOut(BaseModel):
    rms_mm: float
    max_mm: float
    errors_mm: list[float]
    size_cm: tuple[float, float]


class RunStartIn(BaseModel):
    participant_id: int
    subroutine: int = Field(ge=1, le=3)
    study_id: int | None = None


class ReachOut(BaseModel):
    index: int
    target: str
    lit_s: float
    pressed_s: float | None
    duration_s: float | None
    success: bool


class SelectionOut(BaseModel):
    t_s: float
    kind: str
    name: str
    accepted: bool
    detail: str


class ReachingStateOut(BaseModel):
    running: bool
    run_number: int = 0  # counts the runs started since the server started
    study_id: int | None = None
    participant_id: int | None = None
    ended_by: str | None = None  # "stopped" or "emergency stop" for a run that did not finish
    error: str | None = None
    saved_run_id: int | None = None
    save_error: str | None = None
    subroutine: int | None = None
    t_s: float | None = None
    phase: str | None = None
    mode: str | None = None
    lit: str | None = None
    done: int = 0
    total: int = 0
    gaze_px: tuple[float, float] | None = None
    hand_px: tuple[float, float] | None = None
    learned: int = 0
    estopped: bool = False
    last_refusal: str | None = None
    reaches: list[ReachOut] = []
    selections: list[SelectionOut] = []


class ReachingRunOut(BaseModel):
    id: int
    study_id: int
    participant_id: int
    subroutine: int
    created_at: dt.datetime
    total_s: float
    success_rate: float
    mean_reach_s: float | None
    reaches: list[ReachOut]

    @classmethod
    def of(cls, r: ReachingRunRecord) -> ReachingRunOut:
        return cls(
            id=r.id,
            study_id=r.study_id,
            participant_id=r.participant_id,
            subroutine=r.subroutine,
            created_at=r.created_at,
            total_s=r.total_s,
            success_rate=r.success_rate,
            mean_reach_s=r.result.get("mean_reach_s"),
            reaches=[ReachOut(**x) for x in r.result.get("reaches", [])],
        )


def _state_out(service: Any, state: ReachingState | None, selections: list[Any]) -> ReachingStateOut:
    status = service.status()
    base = ReachingStateOut(
        running=status["running"],
        error=status["error"],
        saved_run_id=status["saved_run_id"],
        save_error=status["save_error"],
        run_number=status["run_number"],
        study_id=status["study_id"],
        participant_id=status["participant_id"],
        ended_by=status["ended_by"],
        estopped=status["estopped"],
        selections=[
            SelectionOut(t_s=s.t_s, kind=s.kind, name=s.name, accepted=s.accepted, detail=s.detail)
            for s in selections
        ],
    )
    if state is None:
        return base
    return base.model_copy(
        update={
            "subroutine": state.subroutine,
            "t_s": state.t_s,
            "phase": state.phase,
            "mode": state.mode,
            "lit": state.lit,
            "done": state.done,
            "total": state.total,
            "gaze_px": state.gaze_px,
            "hand_px": state.hand_px,
            "learned": state.learned,
            "estopped": state.estopped or status["estopped"],
            "last_refusal": state.last_refusal,
            "reaches": [
                ReachOut(
                    index=r.index,
                    target=r.target,
                    lit_s=r.lit_s,
                    pressed_s=r.pressed_s,
                    duration_s=r.duration_s,
                    success=r.success,
                )
                for r in state.reaches
            ],
        }
    )


@router.get("/studies", response_model=list[StudyOut], summary="Studies, a page at a time")
def list_studies(
    store: StoreDep,
    response: Response,
    offset: int = Query(0, ge=0),
    limit: int = Query(MAX_PAGE, ge=1, le=MAX_PAGE),
) -> list[StudyOut]:
    store.default_study()
    response.headers["X-Total-Count"] = str(store.count_studies())
    return [StudyOut.of(s) for s in store.list_studies(offset, limit)]


@router.post("/studies", response_model=StudyOut, status_code=201)
def create_study(body: StudyIn, store: StoreDep) -> StudyOut:
    return StudyOut.of(store.create_study(body.name))


def _study_id(store: StoreDep, study_id: int | None) -> int:
    return store.default_study().id if study_id is None else store.get_study(study_id).id


@router.get("/reaching/workspace", response_model=WorkspaceOut)
def workspace(store: StoreDep, reaching: ReachingDep, study_id: int | None = Query(None)) -> WorkspaceOut:
    sid = _study_id(store, study_id)
    return _workspace(sid, store, reaching)


def _workspace(sid: int, store: StoreDep, reaching: ReachingDep) -> WorkspaceOut:
    from backend.runtime.reaching_rig import BOARD

    measured = store.workspace_plane(sid)
    return WorkspaceOut(
        plane_measured=measured is not None,
        plane_rms_mm=None if measured is None else measured[1] * 1000.0,
        plane_measured_at=None if measured is None else measured[2],
        study_id=sid,
        plane_size_px=BOARD.size_px,
        plane_size_cm=BOARD.size_cm,
        layout=reaching.layout(sid).to_dict(),
        targets=[
            TargetOut(name=t.name, x_px=t.x_px, y_px=t.y_px, radius_px=t.radius_px)
            for t in reaching.target_panel(sid).targets
        ],
        stored=store.button_layout(sid) is not None,
    )


@router.put("/reaching/layout", response_model=WorkspaceOut)
def save_layout(
    layout: dict[str, Any], store: StoreDep, reaching: ReachingDep, study_id: int | None = Query(None)
) -> WorkspaceOut:
    sid = _study_id(store, study_id)
    reaching.save_layout(sid, layout)
    return _workspace(sid, store, reaching)


@router.put("/reaching/targets", response_model=WorkspaceOut)
def save_targets(
    panel: dict[str, Any], store: StoreDep, reaching: ReachingDep, study_id: int | None = Query(None)
) -> WorkspaceOut:
    """The lit targets of the guided reaching experiment: {plane_size_px, targets: [{name, x_px, y_px, radius_px}]}."""
    sid = _study_id(store, study_id)
    reaching.save_target_panel(sid, panel)
    return _workspace(sid, store, reaching)


@router.post("/reaching/plane/measure", response_model=PlaneFitOut)
def measure_plane(store: StoreDep, reaching: ReachingDep, study_id: int | None = Query(None)) -> PlaneFitOut:
    """Touch the workspace's four corners with the arm and store the fitted T_WS^B for the study."""
    fit = reaching.measure_plane(_study_id(store, study_id))
    return PlaneFitOut(
        rms_mm=fit.residual_rms_m * 1000.0,
        max_mm=fit.residual_max_m * 1000.0,
        errors_mm=[e * 1000.0 for e in fit.errors_m],
        size_cm=(fit.plane.size_m[0] * 100.0, fit.plane.size_m[1] * 100.0),
    )


@router.post("/reaching/runs", response_model=ReachingStateOut, status_code=201)
def start_run(body: RunStartIn, store: StoreDep, reaching: ReachingDep) -> ReachingStateOut:
    sid = _study_id(store, body.study_id)
    state = reaching.start(sid, body.participant_id, body.subroutine)
    return _state_out(reaching, state, [])


@router.get("/reaching/state", response_model=ReachingStateOut)
def run_state(reaching: ReachingDep, since_s: float | None = Query(None)) -> ReachingStateOut:
    """The run in progress or the last one; ``selections`` are those after ``since_s`` (the
    run's clock: pass the last ``t_s`` you saw), all of them without it."""
    return _state_out(reaching, reaching.state(), reaching.selections_since(since_s))


@router.post("/reaching/stop", response_model=ReachingStateOut)
def stop_run(reaching: ReachingDep) -> ReachingStateOut:
    reaching.stop()
    return _state_out(reaching, reaching.state(), [])


@router.post("/reaching/estop", response_model=ReachingStateOut)
def emergency_stop(reaching: ReachingDep) -> ReachingStateOut:
    reaching.emergency_stop()
    return _state_out(reaching, reaching.state(), [])


@router.post("/reaching/estop/reset", response_model=ReachingStateOut)
def reset_emergency_stop(reaching: ReachingDep) -> ReachingStateOut:
    reaching.reset_emergency_stop()
    return _state_out(reaching, reaching.state(), [])


@router.get("/reaching/results", response_model=list[ReachingRunOut])
def results(
    store: StoreDep, study_id: int | None = Query(None), participant_id: int | None = Query(None)
) -> list[ReachingRunOut]:
    sid = _study_id(store, study_id)
    return [ReachingRunOut.of(r) for r in store.list_reaching_runs(sid, participant_id)]
