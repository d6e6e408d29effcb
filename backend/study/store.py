"""Storage of participants, calibrations, studies and reaching runs (SQLAlchemy 2; SQLite by default).

Every write is one transaction: a failure leaves what was stored before intact.
A participant has at most one accepted calibration at a time; accepting one marks
the previously accepted one as superseded ("rejected" is kept for explicit refusals).
"""

from __future__ import annotations

import datetime as dt
import io
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from sqlalchemy import ForeignKey, LargeBinary, String, Text, func, select
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Mapped, Session, mapped_column, sessionmaker

from backend.auth.accounts import AccountStore
from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.audit import AuditRow, AuditStore, add_audit
from backend.study.cameras import CameraCalibrationStore
from backend.study.db import Base as _Base
from backend.study.db import connect, create_schema, utcnow
from backend.study.emg import EmgAnalysis, downsample
from backend.study.sessions import SessionStore, add_reaching_run_to_session, session_for
from backend.study.tlx import TlxResponse

CalibrationStatus = Literal["pending", "accepted", "rejected", "superseded"]
MAX_CODE_LEN = 32
_CODE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class _ParticipantRow(_Base):
    __tablename__ = "participants"
    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(32), unique=True)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[dt.datetime]
    # Archived: kept with all their data (and exports), but off the pickers and refused as the
    # subject of anything new. Who archived them is in the audit trail.
    archived_at: Mapped[dt.datetime | None] = mapped_column(default=None)


class _CalibrationRow(_Base):
    __tablename__ = "calibrations"
    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    method: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16), default="pending")
    created_at: Mapped[dt.datetime]
    n_points: Mapped[int]
    validation_mean_cm: Mapped[float | None]
    model: Mapped[bytes] = mapped_column(LargeBinary)
    report_json: Mapped[str] = mapped_column(Text)


class _StudyRow(_Base):
    __tablename__ = "studies"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime]
    # The workspace mode's gaze-button layout (JSON of backend.control.buttons' layout),
    # saved per study; None until one is saved (the paper's default applies).
    button_layout_json: Mapped[str | None] = mapped_column(Text, default=None)
    # The lit push-button targets of the guided reaching experiment; None: the default panel.
    target_panel_json: Mapped[str | None] = mapped_column(Text, default=None)


class _WorkspacePlaneRow(_Base):
    """The workspace plane (T_WS^B) measured for a study by touching its corners."""

    __tablename__ = "workspace_planes"
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), primary_key=True)
    measured_at: Mapped[dt.datetime]
    plane_json: Mapped[str] = mapped_column(Text)
    residual_rms_m: Mapped[float]
    residual_max_m: Mapped[float]


class _ReachingRunRow(_Base):
    __tablename__ = "reaching_runs"
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    subroutine: Mapped[int]
    created_at: Mapped[dt.datetime]
    total_s: Mapped[float]
    success_rate: Mapped[float]
    result_json: Mapped[str] = mapped_column(Text)


class _TlxRow(_Base):
    """One NASA-TLX questionnaire (backend.study.tlx), optionally after a reaching run."""

    __tablename__ = "tlx_responses"
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    reaching_run_id: Mapped[int | None] = mapped_column(ForeignKey("reaching_runs.id"), default=None)
    subroutine: Mapped[int | None] = mapped_column(default=None)
    created_at: Mapped[dt.datetime]
    ratings_json: Mapped[str] = mapped_column(Text)
    pairwise_json: Mapped[str | None] = mapped_column(Text, default=None)
    raw: Mapped[float]
    weighted: Mapped[float | None] = mapped_column(default=None)
    # The session it was given in (the participant's running session at the time, if any).
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id"), default=None, index=True)


@dataclass(frozen=True)
class Study:
    id: int
    name: str
    created_at: dt.datetime
    has_button_layout: bool


@dataclass(frozen=True)
class ReachingRunRecord:
    id: int
    study_id: int
    participant_id: int
    subroutine: int
    created_at: dt.datetime
    total_s: float
    success_rate: float
    result: dict[str, Any]


@dataclass(frozen=True)
class TlxRecord:
    id: int
    study_id: int
    participant_id: int
    reaching_run_id: int | None
    subroutine: int | None
    created_at: dt.datetime
    ratings: dict[str, int]
    pairwise: list[list[str]] | None
    raw: float
    weighted: float | None
    session_id: int | None = None


class _EmgImportRow(_Base):
    """One imported EMG recording (backend.study.emg): normalised envelopes at ~100 Hz, per-run means."""

    __tablename__ = "emg_imports"
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    created_at: Mapped[dt.datetime]
    source_name: Mapped[str] = mapped_column(String(255))
    rate_hz: Mapped[float]
    muscles_json: Mapped[str] = mapped_column(Text)
    n_samples: Mapped[int]
    # np.savez_compressed: "t_s" and one float32 array per muscle plus "global".
    envelopes: Mapped[bytes] = mapped_column(LargeBinary)
    # {"runs": {run: {muscle|"global": mean}}, "mvc": {muscle: level}, "mvc_source": str}
    summary_json: Mapped[str] = mapped_column(Text)
    # The session the recording belongs to: chosen at import, else the running one, else none.
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id"), default=None, index=True)


@dataclass(frozen=True)
class EmgImportRecord:
    id: int
    study_id: int
    participant_id: int
    created_at: dt.datetime
    source_name: str
    rate_hz: float
    muscles: list[str]
    n_samples: int
    summary: dict[str, dict[str, float]]
    mvc: dict[str, float]
    mvc_source: str
    runs: list[tuple[str, float, float]] = field(default_factory=list)  # run windows (name, start, end)
    session_id: int | None = None


@dataclass(frozen=True)
class Participant:
    id: int
    code: str
    notes: str
    created_at: dt.datetime
    accepted_calibration_id: int | None
    archived_at: dt.datetime | None = None
    archived_by: str | None = None  # the account that archived them (from the audit trail)

    @property
    def archived(self) -> bool:
        return self.archived_at is not None


@dataclass(frozen=True)
class CalibrationRecord:
    id: int
    participant_id: int
    method: str
    status: CalibrationStatus
    created_at: dt.datetime
    n_points: int
    validation_mean_cm: float | None


_now = utcnow


class Store:
    def __init__(self, url: str) -> None:
        self.engine: Engine = connect(url)
        create_schema(self.engine)
        self._session = sessionmaker(self.engine, expire_on_commit=False)
        self.sessions = SessionStore(self._session)
        self.accounts = AccountStore(self._session)
        self.cameras = CameraCalibrationStore(self._session)
        self.audit = AuditStore(self._session)

    def close(self) -> None:
        self.engine.dispose()

    # -- participants -------------------------------------------------------------------
    def create_participant(self, code: str, notes: str = "") -> Participant:
        code = code.strip()
        problem = code_length_problem(code)
        if problem:
            raise InputDataError(problem)
        if not _CODE_RE.match(code):
            raise InputDataError(
                f"participant code must be 1-{MAX_CODE_LEN} letters, digits, '.', '_' or '-', starting with a "
                "letter or digit (a pseudonym such as P07, never a name)"
            )
        with self._session.begin() as s:
            if s.scalar(select(_ParticipantRow.id).where(_ParticipantRow.code == code)) is not None:
                raise ConflictError(f"participant code {code!r} already exists: choose another code")
            row = _ParticipantRow(code=code, notes=notes, created_at=_now())
            s.add(row)
            s.flush()
            return self._participant(s, row)

    def list_participants(
        self, offset: int = 0, limit: int | None = None, *, archived: bool | None = False
    ) -> list[Participant]:
        """Participants in the order they were made: by default those not archived;
        ``archived=True`` only the archived, ``None`` all."""
        with self._session() as s:
            q = (
                select(_ParticipantRow)
                .where(*_archived_filter(archived))
                .order_by(_ParticipantRow.id)
                .offset(offset)
                .limit(limit)
            )
            return [self._participant(s, r) for r in s.scalars(q).all()]

    def count_participants(self, *, archived: bool | None = False) -> int:
        with self._session() as s:
            q = select(func.count()).select_from(_ParticipantRow).where(*_archived_filter(archived))
            return int(s.scalar(q) or 0)

    def get_participant(self, participant_id: int) -> Participant:
        with self._session() as s:
            row = s.get(_ParticipantRow, participant_id)
            if row is None:
                raise NotFoundError(
                    f"participant {participant_id} does not exist: create it on the Participants page"
                )
            return self._participant(s, row)

    def active_participant(self, participant_id: int) -> Participant:
        """The participant, when they may be the subject of something new (a calibration, live
        control, a session, a reaching run); an archived one is refused, saying how to go on."""
        p = self.get_participant(participant_id)
        if p.archived:
            raise archived_refusal(p.code)
        return p

    def set_participant_archived(self, participant_id: int, archived: bool, *, by: int | None) -> Participant:
        """Archive a participant (or bring them back): nothing of theirs is deleted; the change
        and who made it (account ``by``) go into the audit trail in the same transaction."""
        from backend.study.sessions import SessionRow

        with self._session.begin() as s:
            row = s.get(_ParticipantRow, participant_id)
            if row is None:
                raise NotFoundError(f"participant {participant_id} does not exist")
            if archived and row.archived_at is not None:
                raise ConflictError(f"participant {row.code} is already archived")
            if not archived and row.archived_at is None:
                raise ConflictError(f"participant {row.code} is not archived")
            if archived:
                running = s.scalar(
                    select(SessionRow.id).where(
                        SessionRow.participant_id == participant_id, SessionRow.status == "running"
                    )
                )
                if running is not None:
                    raise ConflictError(
                        f"participant {row.code} has session {running} running: end it on the Sessions page, "
                        "then archive them"
                    )
            row.archived_at = _now() if archived else None
            add_audit(
                s,
                by,
                "participant.archive" if archived else "participant.unarchive",
                "participant",
                row.id,
                row.code,
            )
            s.flush()
            return self._participant(s, row)

    @staticmethod
    def _participant(s: Session, row: _ParticipantRow) -> Participant:
        accepted = s.scalar(
            select(_CalibrationRow.id).where(
                _CalibrationRow.participant_id == row.id, _CalibrationRow.status == "accepted"
            )
        )
        by = None
        if row.archived_at is not None:
            from backend.auth.accounts import UserRow

            by = s.scalar(
                select(UserRow.username)
                .join(AuditRow, AuditRow.user_id == UserRow.id)
                .where(
                    AuditRow.object_type == "participant",
                    AuditRow.object_id == row.id,
                    AuditRow.action == "participant.archive",
                )
                .order_by(AuditRow.id.desc())
                .limit(1)
            )
        return Participant(row.id, row.code, row.notes, row.created_at, accepted, row.archived_at, by)

    # -- calibrations -------------------------------------------------------------------
    def add_calibration(
        self,
        participant_id: int,
        method: str,
        model: bytes,
        report: dict[str, Any],
        n_points: int,
        validation_mean_cm: float | None,
    ) -> CalibrationRecord:
        report_json = json.dumps(report, allow_nan=False)
        with self._session.begin() as s:
            if s.get(_ParticipantRow, participant_id) is None:
                raise NotFoundError(f"participant {participant_id} does not exist")
            row = _CalibrationRow(
                participant_id=participant_id,
                method=method,
                status="pending",
                created_at=_now(),
                n_points=n_points,
                validation_mean_cm=validation_mean_cm,
                model=model,
                report_json=report_json,
            )
            s.add(row)
            s.flush()
            return _record(row)

    def list_calibrations(self, participant_id: int) -> list[CalibrationRecord]:
        self.get_participant(participant_id)
        with self._session() as s:
            rows = s.scalars(
                select(_CalibrationRow)
                .where(_CalibrationRow.participant_id == participant_id)
                .order_by(_CalibrationRow.id.desc())
            ).all()
            return [_record(r) for r in rows]

    def get_calibration(self, calibration_id: int) -> CalibrationRecord:
        with self._session() as s:
            return _record(self._calibration_row(s, calibration_id))

    def calibration_report(self, calibration_id: int) -> dict[str, Any]:
        with self._session() as s:
            report: dict[str, Any] = json.loads(self._calibration_row(s, calibration_id).report_json)
            return report

    def calibration_model(self, calibration_id: int) -> bytes:
        with self._session() as s:
            return self._calibration_row(s, calibration_id).model

    def set_calibration_status(
        self, calibration_id: int, status: Literal["accepted", "rejected"]
    ) -> CalibrationRecord:
        with self._session.begin() as s:
            row = self._calibration_row(s, calibration_id)
            if status == "accepted":
                for other in s.scalars(
                    select(_CalibrationRow).where(
                        _CalibrationRow.participant_id == row.participant_id,
                        _CalibrationRow.status == "accepted",
                        _CalibrationRow.id != row.id,
                    )
                ):
                    other.status = "superseded"
            row.status = status
            return _record(row)

    def accepted_calibration(self, participant_id: int) -> CalibrationRecord:
        participant = self.get_participant(participant_id)
        if participant.accepted_calibration_id is None:
            raise ConflictError(
                f"participant {participant.code} has no accepted calibration: run the calibration wizard and accept a result"
            )
        return self.get_calibration(participant.accepted_calibration_id)

    # -- studies ------------------------------------------------------------------------
    def create_study(self, name: str) -> Study:
        name = name.strip()
        if not 1 <= len(name) <= 64:
            raise InputDataError("a study name must be 1-64 characters")
        with self._session.begin() as s:
            if s.scalar(select(_StudyRow.id).where(_StudyRow.name == name)) is not None:
                raise ConflictError(f"a study named {name!r} already exists: choose another name")
            row = _StudyRow(name=name, created_at=_now())
            s.add(row)
            s.flush()
            return _study(row)

    def list_studies(self, offset: int = 0, limit: int | None = None) -> list[Study]:
        with self._session() as s:
            q = select(_StudyRow).order_by(_StudyRow.id).offset(offset).limit(limit)
            return [_study(r) for r in s.scalars(q).all()]

    def count_studies(self) -> int:
        with self._session() as s:
            return int(s.scalar(select(func.count()).select_from(_StudyRow)) or 0)

    def get_study(self, study_id: int) -> Study:
        with self._session() as s:
            return _study(self._study_row(s, study_id))

    def default_study(self) -> Study:
        """The study the console uses until the clinician creates one ("default")."""
        with self._session.begin() as s:
            row = s.scalar(select(_StudyRow).where(_StudyRow.name == "default"))
            if row is None:
                row = _StudyRow(name="default", created_at=_now())
                s.add(row)
                s.flush()
            return _study(row)

    def set_button_layout(self, study_id: int, layout: dict[str, Any]) -> None:
        """Replace the study's gaze-button layout (validated by the caller)."""
        text = json.dumps(layout, allow_nan=False)
        with self._session.begin() as s:
            self._study_row(s, study_id).button_layout_json = text

    def button_layout(self, study_id: int) -> dict[str, Any] | None:
        with self._session() as s:
            text = self._study_row(s, study_id).button_layout_json
            return None if text is None else dict(json.loads(text))

    def set_workspace_plane(
        self, study_id: int, plane: dict[str, Any], residual_rms_m: float, residual_max_m: float
    ) -> None:
        """Replace the study's measured plane (``WorkspacePlane.to_dict()``)."""
        text = json.dumps(plane, allow_nan=False)
        with self._session.begin() as s:
            self._study_row(s, study_id)
            row = s.get(_WorkspacePlaneRow, study_id)
            if row is None:
                row = _WorkspacePlaneRow(study_id=study_id)
                s.add(row)
            row.plane_json = text
            row.measured_at = _now()
            row.residual_rms_m = residual_rms_m
            row.residual_max_m = residual_max_m

    def workspace_plane(self, study_id: int) -> tuple[dict[str, Any], float, dt.datetime] | None:
        """The measured plane, its RMS corner residual [m] and when it was measured; None if never."""
        with self._session() as s:
            self._study_row(s, study_id)
            row = s.get(_WorkspacePlaneRow, study_id)
            if row is None:
                return None
            return dict(json.loads(row.plane_json)), row.residual_rms_m, row.measured_at

    def set_target_panel(self, study_id: int, panel: dict[str, Any]) -> None:
        """Replace the study's target panel (validated by the caller)."""
        text = json.dumps(panel, allow_nan=False)
        with self._session.begin() as s:
            self._study_row(s, study_id).target_panel_json = text

    def target_panel(self, study_id: int) -> dict[str, Any] | None:
        with self._session() as s:
            text = self._study_row(s, study_id).target_panel_json
            return None if text is None else dict(json.loads(text))

    @staticmethod
    def _study_row(s: Session, study_id: int) -> _StudyRow:
        row = s.get(_StudyRow, study_id)
        if row is None:
            raise NotFoundError(f"study {study_id} does not exist")
        return row

    # -- reaching runs --------------------------------------------------------------------
    def add_reaching_run(
        self,
        study_id: int,
        participant_id: int,
        result: dict[str, Any],
        *,
        started_at: dt.datetime | None = None,
    ) -> ReachingRunRecord:
        """Store a finished guided-reaching subroutine (``RunResult.to_dict()``).

        ``started_at``: when it started (naive UTC) on the clock of the session it is filed in
        (``SessionService``); default: ``total_s`` before now. The session's run lasts ``total_s``.
        """
        try:
            subroutine = int(result["subroutine"])
            total_s = float(result["total_s"])
            success_rate = float(result["success_rate"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputDataError(
                f"a reaching result needs subroutine, total_s and success_rate ({exc})"
            ) from None
        if subroutine not in (1, 2, 3):
            raise InputDataError(f"subroutine must be 1, 2 or 3, got {subroutine}")
        if not (math.isfinite(total_s) and total_s >= 0):
            raise InputDataError(f"a reaching result's total_s must be seconds (>= 0), got {total_s}")
        text = json.dumps(result, allow_nan=False)
        with self._session.begin() as s:
            self._study_row(s, study_id)
            if s.get(_ParticipantRow, participant_id) is None:
                raise NotFoundError(f"participant {participant_id} does not exist")
            row = _ReachingRunRow(
                study_id=study_id,
                participant_id=participant_id,
                subroutine=subroutine,
                created_at=_now(),
                total_s=total_s,
                success_rate=success_rate,
                result_json=text,
            )
            s.add(row)
            s.flush()
            add_reaching_run_to_session(s, row, result, started_at)
            return _reaching(row)

    def list_reaching_runs(self, study_id: int, participant_id: int | None = None) -> list[ReachingRunRecord]:
        with self._session() as s:
            self._study_row(s, study_id)
            q = select(_ReachingRunRow).where(_ReachingRunRow.study_id == study_id)
            if participant_id is not None:
                q = q.where(_ReachingRunRow.participant_id == participant_id)
            return [_reaching(r) for r in s.scalars(q.order_by(_ReachingRunRow.id)).all()]

    # -- NASA-TLX questionnaires -------------------------------------------------------------
    def add_tlx_response(
        self,
        study_id: int,
        participant_id: int,
        response: TlxResponse,
        reaching_run_id: int | None = None,
        subroutine: int | None = None,
        session_id: int | None = None,
    ) -> TlxRecord:
        """Store a validated questionnaire; a reaching run must be this participant's in this study
        (its subroutine is taken when none is given, and must agree when one is)."""
        if subroutine is not None and subroutine not in (1, 2, 3):
            raise InputDataError(f"subroutine must be 1, 2 or 3, got {subroutine}")
        ratings = json.dumps(response.ratings)
        pairwise = None if response.choices is None else json.dumps([list(c) for c in response.choices])
        with self._session.begin() as s:
            self._study_row(s, study_id)
            if s.get(_ParticipantRow, participant_id) is None:
                raise NotFoundError(f"participant {participant_id} does not exist")
            if reaching_run_id is not None:
                run = s.get(_ReachingRunRow, reaching_run_id)
                if run is None:
                    raise NotFoundError(f"reaching run {reaching_run_id} does not exist")
                if run.study_id != study_id or run.participant_id != participant_id:
                    raise InputDataError(
                        f"reaching run {reaching_run_id} belongs to another participant or study: "
                        "open the questionnaire from that run's results"
                    )
                if subroutine is None:
                    subroutine = run.subroutine
                elif subroutine != run.subroutine:
                    raise InputDataError(
                        f"reaching run {reaching_run_id} was subroutine {run.subroutine}, not {subroutine}"
                    )
            row = _TlxRow(
                study_id=study_id,
                participant_id=participant_id,
                reaching_run_id=reaching_run_id,
                subroutine=subroutine,
                created_at=_now(),
                ratings_json=ratings,
                pairwise_json=pairwise,
                raw=response.raw,
                weighted=response.weighted,
                session_id=session_for(s, study_id, participant_id, session_id),
            )
            s.add(row)
            s.flush()
            return _tlx(row)

    def list_tlx_responses(self, study_id: int, participant_id: int | None = None) -> list[TlxRecord]:
        with self._session() as s:
            self._study_row(s, study_id)
            q = select(_TlxRow).where(_TlxRow.study_id == study_id)
            if participant_id is not None:
                q = q.where(_TlxRow.participant_id == participant_id)
            return [_tlx(r) for r in s.scalars(q.order_by(_TlxRow.id)).all()]

    # -- EMG imports ---------------------------------------------------------------------------
    def add_emg_import(
        self,
        study_id: int,
        participant_id: int,
        analysis: EmgAnalysis,
        *,
        source_name: str,
        n_samples: int,
        store_rate_hz: float = 100.0,
        session_id: int | None = None,
    ) -> EmgImportRecord:
        """Store an analysed EMG recording (one transaction: a failure stores nothing)."""
        t, series = downsample(analysis, store_rate_hz)
        buf = io.BytesIO()
        if {"t_s", "allow_pickle"} & set(series):
            raise InputDataError("a muscle cannot be named 't_s' or 'allow_pickle'; nothing was stored")
        arrays: dict[str, Any] = {"t_s": t, **{k: v.astype(np.float32) for k, v in series.items()}}
        np.savez_compressed(buf, **arrays)
        try:
            summary = json.dumps(
                {
                    "runs": analysis.summary,
                    "mvc": analysis.mvc,
                    "mvc_source": analysis.mvc_source,
                    "windows": [list(w) for w in analysis.runs],
                },
                allow_nan=False,
            )
        except ValueError:
            raise InputDataError("the EMG summary holds a non-finite value; nothing was stored") from None
        with self._session.begin() as s:
            self._study_row(s, study_id)
            if s.get(_ParticipantRow, participant_id) is None:
                raise NotFoundError(f"participant {participant_id} does not exist")
            row = _EmgImportRow(
                study_id=study_id,
                participant_id=participant_id,
                created_at=_now(),
                source_name=source_name[:255],
                rate_hz=float(analysis.rate_hz),
                muscles_json=json.dumps(analysis.muscles),
                n_samples=int(n_samples),
                envelopes=buf.getvalue(),
                summary_json=summary,
                session_id=session_for(s, study_id, participant_id, session_id),
            )
            s.add(row)
            s.flush()
            return _emg(row)

    def list_emg_imports(self, study_id: int, participant_id: int | None = None) -> list[EmgImportRecord]:
        with self._session() as s:
            self._study_row(s, study_id)
            q = select(_EmgImportRow).where(_EmgImportRow.study_id == study_id)
            if participant_id is not None:
                q = q.where(_EmgImportRow.participant_id == participant_id)
            return [_emg(r) for r in s.scalars(q.order_by(_EmgImportRow.id)).all()]

    def emg_import(self, import_id: int) -> EmgImportRecord:
        with self._session() as s:
            return _emg(self._emg_row(s, import_id))

    def emg_envelopes(self, import_id: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The stored envelopes: time (session clock, s) and {muscle|"global": normalised envelope}."""
        with self._session() as s:
            blob = self._emg_row(s, import_id).envelopes
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            series = {k: np.asarray(z[k], dtype=np.float64) for k in z.files if k != "t_s"}
            return np.asarray(z["t_s"], dtype=np.float64), series

    @staticmethod
    def _emg_row(s: Session, import_id: int) -> _EmgImportRow:
        row = s.get(_EmgImportRow, import_id)
        if row is None:
            raise NotFoundError(f"EMG import {import_id} does not exist")
        return row

    @staticmethod
    def _calibration_row(s: Session, calibration_id: int) -> _CalibrationRow:
        row = s.get(_CalibrationRow, calibration_id)
        if row is None:
            raise NotFoundError(f"calibration {calibration_id} does not exist")
        return row


def _record(row: _CalibrationRow) -> CalibrationRecord:
    return CalibrationRecord(
        row.id,
        row.participant_id,
        row.method,
        row.status,  # type: ignore[arg-type]
        row.created_at,
        row.n_points,
        row.validation_mean_cm,
    )


def _study(row: _StudyRow) -> Study:
    return Study(row.id, row.name, row.created_at, row.button_layout_json is not None)


def _reaching(row: _ReachingRunRow) -> ReachingRunRecord:
    return ReachingRunRecord(
        row.id,
        row.study_id,
        row.participant_id,
        row.subroutine,
        row.created_at,
        row.total_s,
        row.success_rate,
        dict(json.loads(row.result_json)),
    )


def _tlx(row: _TlxRow) -> TlxRecord:
    return TlxRecord(
        row.id,
        row.study_id,
        row.participant_id,
        row.reaching_run_id,
        row.subroutine,
        row.created_at,
        {k: int(v) for k, v in json.loads(row.ratings_json).items()},
        None if row.pairwise_json is None else [list(c) for c in json.loads(row.pairwise_json)],
        row.raw,
        row.weighted,
        row.session_id,
    )


def _emg(row: _EmgImportRow) -> EmgImportRecord:
    summary = json.loads(row.summary_json)
    return EmgImportRecord(
        row.id,
        row.study_id,
        row.participant_id,
        row.created_at,
        row.source_name,
        row.rate_hz,
        [str(m) for m in json.loads(row.muscles_json)],
        row.n_samples,
        {str(r): {str(m): float(v) for m, v in vals.items()} for r, vals in summary["runs"].items()},
        {str(m): float(v) for m, v in summary["mvc"].items()},
        str(summary["mvc_source"]),
        [(str(n), float(a), float(b)) for n, a, b in summary.get("windows", [])],
        row.session_id,
    )


def code_length_problem(code: str) -> str | None:
    """What is wrong with a participant code's length, if anything: one that does not fit is
    refused with the limit, never cut short."""
    if not code:
        return "enter a participant code, for example P07"
    if len(code) > MAX_CODE_LEN:
        return (
            f"a participant code has at most {MAX_CODE_LEN} characters (this one has {len(code)}): "
            "use a short pseudonym such as P07"
        )
    return None


def _archived_filter(archived: bool | None) -> list[Any]:
    if archived is None:
        return []
    return [_ParticipantRow.archived_at.is_not(None) if archived else _ParticipantRow.archived_at.is_(None)]


def archived_refusal(code: str) -> ConflictError:
    return ConflictError(
        f"participant {code} is archived: un-archive them on the Participants page "
        "(Show archived participants) to record anything new, or choose another participant"
    )
