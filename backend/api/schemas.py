"""JSON shapes of the API (pydantic), converted from the domain's frozen dataclasses."""

from __future__ import annotations

import datetime as dt
import math
from typing import Literal

from pydantic import BaseModel, Field, field_validator
from pydantic_core import PydanticCustomError

from backend.control.drift_correction import DriftState
from backend.control.gaze_cursor import ControlEvent, IssuedCommand
from backend.runtime.calibration_inputs import CalibrationInputs
from backend.runtime.calibration_run import CalibrationProgress, ExpectedDuration
from backend.runtime.system import ControlState
from backend.study.store import MAX_CODE_LEN, CalibrationRecord, Participant, code_length_problem
from backend.types import DeviceStatus, GazePoint

Vec = tuple[float, float, float]


class DeviceOut(BaseModel):
    name: str
    kind: str
    health: str
    rate_hz: float
    detail: str

    @classmethod
    def of(cls, s: DeviceStatus) -> DeviceOut:
        return cls(name=s.name, kind=s.kind, health=s.health.value, rate_hz=round(s.rate_hz, 1), detail=s.detail)


class ParticipantIn(BaseModel):
    code: str = Field(
        description=f"pseudonymous code, e.g. P07; never a name (1-{MAX_CODE_LEN} characters)",
        json_schema_extra={"minLength": 1, "maxLength": MAX_CODE_LEN},
    )
    notes: str = Field("", max_length=2000)

    @field_validator("code")
    @classmethod
    def _code_fits(cls, code: str) -> str:
        # The limit in a sentence (pydantic's own message would not say what to do).
        problem = code_length_problem(code.strip())
        if problem:
            raise PydanticCustomError("participant_code", problem)
        return code


class ParticipantOut(BaseModel):
    id: int
    code: str
    notes: str
    created_at: dt.datetime
    accepted_calibration_id: int | None
    archived: bool = False
    archived_at: dt.datetime | None = None
    archived_by: str | None = Field(None, description="the account that archived them")

    @classmethod
    def of(cls, p: Participant) -> ParticipantOut:
        return cls(
            id=p.id,
            code=p.code,
            notes=p.notes,
            created_at=p.created_at,
            accepted_calibration_id=p.accepted_calibration_id,
            archived=p.archived,
            archived_at=p.archived_at,
            archived_by=p.archived_by,
        )


class CalibrationSummaryOut(BaseModel):
    id: int
    participant_id: int
    method: str
    created_at: dt.datetime
    status: str
    n_points: int
    validation_mean_cm: float | None

    @classmethod
    def of(cls, r: CalibrationRecord) -> CalibrationSummaryOut:
        return cls(
            id=r.id,
            participant_id=r.participant_id,
            method=r.method,
            created_at=r.created_at,
            status=r.status,
            n_points=r.n_points,
            validation_mean_cm=r.validation_mean_cm,
        )


class CalibrationStartIn(BaseModel):
    participant_id: int
    method: Literal["gp", "poly"] = "gp"


class CalibrationPlanOut(BaseModel):
    """How long a calibration takes with the console's settings, phase by phase [s]."""

    countdown_s: float = Field(description="countdown before the marker moves (the arm goes to the start meanwhile)")
    path_s: float = Field(description="the marker moving along the configured path")
    validation_points: int = Field(description="still points after the path")
    validation_hold_s: float = Field(description="how long the marker holds at each still point")
    validation_s: float = Field(description="moving to the still points and holding each")
    fitting_s: float = Field(description="estimate of the fit afterwards (it runs at the computer's speed)")
    total_s: float = Field(description="the sum: what to tell the participant")
    time_scale: float = Field(
        description="simulated seconds per wall-clock second (simulated devices; 1 otherwise): these durations "
        "are wall-clock time, the run's progress counts simulated seconds"
    )

    @classmethod
    def of(cls, d: ExpectedDuration) -> CalibrationPlanOut:
        return cls(**{f: getattr(d, f) for f in cls.model_fields})


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


class CalibrationInputsOut(BaseModel):
    """What a calibration started now would have, and whether the head is still enough for it."""

    frames: int = Field(description="gaze frames in the last seconds")
    glint_share_left: float | None = Field(description="share of the left eye's recent frames with a glint (null: eye not seen)")
    glint_share_right: float | None = Field(description="the same for the right eye")
    head_pose_source: str | None = Field(description="the head pose source's name; null without one")
    head_pose_rate_hz: float = Field(description="its measured rate [Hz]")
    head_translation_mm: float | None = Field(description="the head's movement over the window [mm]; null when not measured")
    head_rotation_deg: float | None = Field(description="the head's rotation over the window [deg]; null when not measured")
    window_s: float
    mode: str = Field(description="the inputs the head's motion is judged against: pupil, pupil+cr or head_pose")
    mode_label: str
    tolerance_mm: float
    tolerance_deg: float
    warning: str = Field(description="what to do before starting; empty when nothing is wrong")
    note: str = Field("", description="how the inputs will be chosen or used; empty when there is nothing to say")

    @classmethod
    def of(cls, c: CalibrationInputs, window_s: float) -> CalibrationInputsOut:
        m = c.motion
        return cls(
            frames=c.frames,
            glint_share_left=_finite_or_none(c.glint_share_left),
            glint_share_right=_finite_or_none(c.glint_share_right),
            head_pose_source=c.head_pose_source,
            head_pose_rate_hz=c.head_pose_rate_hz,
            head_translation_mm=m.translation_mm if m is not None else None,
            head_rotation_deg=m.rotation_deg if m is not None else None,
            window_s=m.window_s if m is not None else window_s,
            mode=c.mode,
            mode_label=c.mode_label,
            tolerance_mm=c.tolerance_mm,
            tolerance_deg=c.tolerance_deg,
            warning=c.warning,
            note=c.note,
        )


class ProgressOut(BaseModel):
    state: str
    participant_id: int | None
    method: str | None
    fraction: float
    elapsed_s: float
    remaining_s: float
    countdown_s: float
    accepted_points: int
    rejected: dict[str, int]
    validation_index: int = Field(
        description="1-based index of the validation point being held during validation; the total after it, 0 before"
    )
    validation_total: int
    instruction: str
    message: str
    calibration_id: int | None
    target_xyz_cm: Vec | None

    @classmethod
    def of(cls, p: CalibrationProgress) -> ProgressOut:
        return cls(**{f: getattr(p, f) for f in cls.model_fields})


class GazeOut(BaseModel):
    t_s: float
    xyz_cm: Vec
    sd_cm: Vec

    @classmethod
    def of(cls, g: GazePoint | None) -> GazeOut | None:
        return None if g is None else cls(t_s=g.t_s, xyz_cm=tuple(g.xyz_cm), sd_cm=tuple(g.sd_cm))


class CommandOut(BaseModel):
    kind: str
    xyz_cm: Vec | None
    gripper_closed: bool | None
    t_s: float

    @classmethod
    def of(cls, c: IssuedCommand | None) -> CommandOut | None:
        if c is None:
            return None
        return cls(kind=c.kind, xyz_cm=tuple(c.xyz_cm) if c.xyz_cm else None, gripper_closed=c.gripper_closed, t_s=c.t_s)


class EventOut(BaseModel):
    t_s: float
    kind: str
    detail: str

    @classmethod
    def of(cls, e: ControlEvent) -> EventOut:
        return cls(t_s=e.t_s, kind=e.kind, detail=e.detail)


class RefusalOut(BaseModel):
    reason: str
    t_s: float
    count: int = Field(1, description="how many times in a row this rule refused (logged once, then counted)")


class ArmOut(BaseModel):
    ee_xyz_cm: Vec
    gripper: str
    moving: bool
    stopped: bool


class DriftOut(BaseModel):
    on: bool = Field(description="whether live drift correction runs")
    note: str = Field(description="why it is off, or what it learns from")
    offset_px: tuple[float, float] = Field(description="the common pupil shift taken out of every sample [px]")
    correction_cm: float = Field(description="how far the correction moves the estimate at the current gaze point [cm]")
    updated_t_s: float | None = Field(description="when it was last updated (device clock) [s]; null: never")
    updates: int

    @classmethod
    def of(cls, d: DriftState) -> DriftOut:
        return cls(
            on=d.on,
            note=d.note,
            offset_px=d.offset_px,
            correction_cm=d.correction_cm,
            updated_t_s=d.updated_t_s,
            updates=d.updates,
        )


class ControlStateOut(BaseModel):
    now_s: float = Field(description="the device clock now [s]; event times are on the same clock")
    running: bool
    estopped: bool
    participant_id: int | None
    calibration_id: int | None
    gaze: GazeOut | None
    fixation_progress: float
    phase: Literal["stopped", "waiting", "moving", "at_target"] = Field(
        description="stopped: live control is off; waiting: nothing commanded since Start, the arm holds "
        "until the participant fixates a new target; moving: on its way; at_target: there, holding"
    )
    last_command: CommandOut | None
    last_refusal: RefusalOut | None
    arm: ArmOut
    events: list[EventOut]
    drift: DriftOut | None = Field(None, description="live drift correction; null while live control is off")

    @classmethod
    def of(cls, s: ControlState) -> ControlStateOut:
        c = s.cursor
        refusal = c.last_refusal if c else None
        return cls(
            now_s=s.now_s,
            running=s.running,
            estopped=s.estopped,
            participant_id=s.participant_id,
            calibration_id=s.calibration_id,
            gaze=GazeOut.of(c.gaze) if c else None,
            fixation_progress=c.fixation_progress if c else 0.0,
            phase=c.phase if c else "stopped",
            last_command=CommandOut.of(c.last_command) if c else None,
            last_refusal=RefusalOut(reason=refusal.detail, t_s=refusal.t_s, count=max(c.refusal_count, 1))
            if c and refusal
            else None,
            arm=ArmOut(
                ee_xyz_cm=tuple(s.arm.ee_xyz_cm), gripper=s.arm.gripper.value, moving=s.arm.moving, stopped=s.arm.stopped
            ),
            events=[EventOut.of(e) for e in c.events] if c else [],
            drift=DriftOut.of(c.drift) if c else None,
        )


class ControlStartIn(BaseModel):
    participant_id: int


class SimObjectOut(BaseModel):
    name: str
    xyz_cm: Vec


class SimStateOut(BaseModel):
    objects: list[SimObjectOut]
    attending: str | None


class SimLookIn(BaseModel):
    target: str | None = Field(description="an object's name, 'marker', or null to look at nothing in particular")


class SimWinkIn(BaseModel):
    eye: Literal["left", "right"]
    duration_s: float = Field(0.4, gt=0.0, le=3.0)
