"""Sessions, runs, trials and the event log: what happened when a participant came in.

A *session* is one visit of a participant in a study: it owns the recordings
directory (backend.recording, beside the database), the calibration in force and
the devices used. A *run* is one subroutine or condition inside it (a guided
reaching subroutine of paper 001 sec. III-B, a calibration, a free task); a *trial*
is one reach or attempt inside a run. The *event log* holds the session's
low-rate, human-meaningful events (run started, emergency stop, wink, note) on the
session clock.

Every write is one transaction; a refused write stores nothing.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar

from sqlalchemy import ForeignKey, String, Text, UniqueConstraint, func, select
from sqlalchemy.orm import Mapped, Session, mapped_column, sessionmaker

from backend.errors import ConflictError, InputDataError, NotFoundError
from backend.study.db import Base, utcnow

SessionStatus = Literal["running", "ended"]
RunKind = Literal["reaching", "calibration", "task", "condition"]
RUN_KINDS: tuple[str, ...] = ("reaching", "calibration", "task", "condition")
MAX_PAGE = 500
T = TypeVar("T")


class SessionRow(Base):
    __tablename__ = "sessions"
    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id"), index=True)
    status: Mapped[str] = mapped_column(String(16))
    started_at: Mapped[dt.datetime]
    ended_at: Mapped[dt.datetime | None] = mapped_column(default=None)
    calibration_id: Mapped[int | None] = mapped_column(ForeignKey("calibrations.id"), default=None)
    operator: Mapped[str] = mapped_column(String(64), default="")
    notes: Mapped[str] = mapped_column(Text, default="")
    # Relative to the data directory; None when the session records nothing.
    recording_dir: Mapped[str | None] = mapped_column(String(255), default=None)
    devices_json: Mapped[str] = mapped_column(Text, default="[]")
    # backend.recording's description of the streams, written when the session ends.
    recording_json: Mapped[str | None] = mapped_column(Text, default=None)


class RunRow(Base):
    __tablename__ = "runs"
    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    name: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(16))
    condition: Mapped[str] = mapped_column(String(64), default="")
    started_at: Mapped[dt.datetime]
    ended_at: Mapped[dt.datetime | None] = mapped_column(default=None)
    summary_json: Mapped[str] = mapped_column(Text, default="{}")
    # The guided-reaching result this run holds, when it is one.
    reaching_run_id: Mapped[int | None] = mapped_column(
        ForeignKey("reaching_runs.id"), default=None, unique=True
    )


class TrialRow(Base):
    __tablename__ = "trials"
    __table_args__ = (UniqueConstraint("run_id", "index"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"), index=True)
    index: Mapped[int]
    target: Mapped[str] = mapped_column(String(64), default="")
    # Seconds on the run's clock; None where the trial never started or ended.
    started_s: Mapped[float | None] = mapped_column(default=None)
    ended_s: Mapped[float | None] = mapped_column(default=None)
    success: Mapped[bool]
    data_json: Mapped[str] = mapped_column(Text, default="{}")


class EventRow(Base):
    __tablename__ = "session_events"
    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id"), index=True)
    # Seconds since the session started (the recordings' clock).
    t_s: Mapped[float]
    kind: Mapped[str] = mapped_column(String(32))
    detail_json: Mapped[str] = mapped_column(Text, default="{}")
    logged_at: Mapped[dt.datetime]


@dataclass(frozen=True)
class SessionRecord:
    id: int
    study_id: int
    participant_id: int
    status: str
    started_at: dt.datetime
    ended_at: dt.datetime | None
    calibration_id: int | None
    operator: str
    notes: str
    recording_dir: str | None
    devices: list[dict[str, Any]]
    recording: dict[str, Any] | None

    @property
    def duration_s(self) -> float | None:
        return None if self.ended_at is None else (self.ended_at - self.started_at).total_seconds()


@dataclass(frozen=True)
class RunRecord:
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


@dataclass(frozen=True)
class TrialRecord:
    id: int
    run_id: int
    index: int
    target: str
    started_s: float | None
    ended_s: float | None
    success: bool
    data: dict[str, Any]


@dataclass(frozen=True)
class EventRecord:
    id: int
    session_id: int
    t_s: float
    kind: str
    detail: dict[str, Any]
    logged_at: dt.datetime


@dataclass(frozen=True)
class Page(Generic[T]):
    """One page of a list: ``items`` from ``offset``, of ``total`` in all."""

    items: list[T]
    total: int
    offset: int
    limit: int


def _check_page(offset: int, limit: int) -> None:
    if offset < 0:
        raise InputDataError(f"offset must be 0 or more, got {offset}")
    if not 1 <= limit <= MAX_PAGE:
        raise InputDataError(f"limit must be between 1 and {MAX_PAGE}, got {limit}")


def _json(value: Any, what: str) -> str:
    try:
        return json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InputDataError(f"{what} must be plain JSON (numbers finite): {exc}") from None


def _name(value: str, what: str, max_len: int = 64) -> str:
    text = (value or "").strip()
    if not text:
        raise InputDataError(f"{what} must not be empty")
    if len(text) > max_len:
        raise InputDataError(f"{what} is at most {max_len} characters, got {len(text)}")
    return text


class SessionStore:
    """Sessions and what they hold; built by backend.study.store.Store on its engine."""

    def __init__(self, session_factory: sessionmaker[Session]) -> None:
        self._session = session_factory

    # -- sessions -----------------------------------------------------------------------
    def start_session(
        self,
        study_id: int,
        participant_id: int,
        *,
        operator: str = "",
        notes: str = "",
        calibration_id: int | None = None,
        devices: Sequence[dict[str, Any]] = (),
        record: bool = True,
    ) -> SessionRecord:
        """Open a session; a participant has at most one running session at a time."""
        from backend.study.store import _CalibrationRow, _ParticipantRow, _StudyRow, archived_refusal

        devices_text = _json(list(devices), "devices")
        with self._session.begin() as s:
            if s.get(_StudyRow, study_id) is None:
                raise NotFoundError(f"study {study_id} does not exist")
            participant = s.get(_ParticipantRow, participant_id)
            if participant is None:
                raise NotFoundError(f"participant {participant_id} does not exist")
            if participant.archived_at is not None:
                raise archived_refusal(participant.code)
            running = s.scalars(
                select(SessionRow).where(
                    SessionRow.participant_id == participant_id, SessionRow.status == "running"
                )
            ).first()
            if running is not None:
                raise ConflictError(
                    f"participant {participant_id} already has session {running.id} running: end it first"
                )
            if calibration_id is None:
                accepted = s.scalars(
                    select(_CalibrationRow).where(
                        _CalibrationRow.participant_id == participant_id,
                        _CalibrationRow.status == "accepted",
                    )
                ).first()
                calibration_id = accepted.id if accepted is not None else None
            elif s.get(_CalibrationRow, calibration_id) is None:
                raise NotFoundError(f"calibration {calibration_id} does not exist")
            row = SessionRow(
                study_id=study_id,
                participant_id=participant_id,
                status="running",
                started_at=utcnow(),
                calibration_id=calibration_id,
                operator=operator[:64],
                notes=notes,
                devices_json=devices_text,
            )
            s.add(row)
            s.flush()
            if record:
                row.recording_dir = f"recordings/session-{row.id}"
            s.flush()
            return _session(row)

    def end_session(self, session_id: int, recording: dict[str, Any] | None = None) -> SessionRecord:
        text = None if recording is None else _json(recording, "the recording summary")
        with self._session.begin() as s:
            row = _get(s, SessionRow, session_id, "session")
            if row.status != "running":
                raise ConflictError(f"session {session_id} has already ended")
            now = utcnow()
            row.status, row.ended_at, row.recording_json = "ended", now, text
            for run in s.scalars(
                select(RunRow).where(RunRow.session_id == session_id, RunRow.ended_at.is_(None))
            ):
                run.ended_at = now
            return _session(row)

    def get_session(self, session_id: int) -> SessionRecord:
        with self._session() as s:
            return _session(_get(s, SessionRow, session_id, "session"))

    def running_session(self, participant_id: int, study_id: int | None = None) -> SessionRecord | None:
        with self._session() as s:
            q = select(SessionRow).where(
                SessionRow.participant_id == participant_id, SessionRow.status == "running"
            )
            if study_id is not None:
                q = q.where(SessionRow.study_id == study_id)
            row = s.scalars(q).first()
            return None if row is None else _session(row)

    def list_sessions(
        self,
        *,
        study_id: int | None = None,
        participant_id: int | None = None,
        offset: int = 0,
        limit: int = 50,
    ) -> Page[SessionRecord]:
        _check_page(offset, limit)
        with self._session() as s:
            q = select(SessionRow)
            if study_id is not None:
                q = q.where(SessionRow.study_id == study_id)
            if participant_id is not None:
                q = q.where(SessionRow.participant_id == participant_id)
            total = s.scalar(select(func.count()).select_from(q.subquery())) or 0
            rows = s.scalars(q.order_by(SessionRow.id).offset(offset).limit(limit)).all()
            return Page([_session(r) for r in rows], int(total), offset, limit)

    # -- runs and trials ------------------------------------------------------------------
    def start_run(self, session_id: int, name: str, kind: str = "task", condition: str = "") -> RunRecord:
        if kind not in RUN_KINDS:
            raise InputDataError(f"a run's kind is one of {', '.join(RUN_KINDS)}; got {kind!r}")
        name = _name(name, "a run's name")
        with self._session.begin() as s:
            session = _get(s, SessionRow, session_id, "session")
            if session.status != "running":
                raise ConflictError(f"session {session_id} has ended: start a new session for more runs")
            row = RunRow(
                session_id=session_id,
                name=name,
                kind=kind,
                condition=condition.strip()[:64],
                started_at=utcnow(),
            )
            s.add(row)
            s.flush()
            return _run(row, 0)

    def end_run(self, run_id: int, summary: dict[str, Any] | None = None) -> RunRecord:
        text = _json(summary or {}, "a run's summary")
        with self._session.begin() as s:
            row = _get(s, RunRow, run_id, "run")
            if row.ended_at is not None:
                raise ConflictError(f"run {run_id} has already ended")
            row.ended_at, row.summary_json = utcnow(), text
            return _run(row, _n_trials(s, run_id))

    def add_trial(
        self,
        run_id: int,
        *,
        target: str = "",
        started_s: float | None = None,
        ended_s: float | None = None,
        success: bool,
        data: dict[str, Any] | None = None,
    ) -> TrialRecord:
        for v, what in ((started_s, "started_s"), (ended_s, "ended_s")):
            if v is not None and not math.isfinite(v):
                raise InputDataError(f"a trial's {what} must be a finite number of seconds")
        text = _json(data or {}, "a trial's data")
        with self._session.begin() as s:
            run = _get(s, RunRow, run_id, "run")
            if run.ended_at is not None:
                raise ConflictError(f"run {run_id} has ended: its trials are final")
            row = TrialRow(
                run_id=run_id,
                index=_n_trials(s, run_id),
                target=target[:64],
                started_s=started_s,
                ended_s=ended_s,
                success=bool(success),
                data_json=text,
            )
            s.add(row)
            s.flush()
            return _trial(row)

    def get_run(self, run_id: int) -> RunRecord:
        with self._session() as s:
            return _run(_get(s, RunRow, run_id, "run"), _n_trials(s, run_id))

    def list_runs(self, session_id: int) -> list[RunRecord]:
        with self._session() as s:
            _get(s, SessionRow, session_id, "session")
            counts = dict(
                s.execute(
                    select(TrialRow.run_id, func.count())
                    .join(RunRow, RunRow.id == TrialRow.run_id)
                    .where(RunRow.session_id == session_id)
                    .group_by(TrialRow.run_id)
                ).all()
            )
            rows = s.scalars(select(RunRow).where(RunRow.session_id == session_id).order_by(RunRow.id))
            return [_run(r, int(counts.get(r.id, 0))) for r in rows]

    def list_trials(self, run_id: int) -> list[TrialRecord]:
        with self._session() as s:
            _get(s, RunRow, run_id, "run")
            rows = s.scalars(select(TrialRow).where(TrialRow.run_id == run_id).order_by(TrialRow.index))
            return [_trial(r) for r in rows]

    # -- the event log ----------------------------------------------------------------------
    def log_event(
        self, session_id: int, t_s: float, kind: str, detail: dict[str, Any] | None = None
    ) -> EventRecord:
        if not math.isfinite(t_s) or t_s < 0:
            raise InputDataError(f"an event's t_s is seconds since the session started (>= 0), got {t_s}")
        kind = _name(kind, "an event's kind", 32)
        text = _json(detail or {}, "an event's detail")
        with self._session.begin() as s:
            session = _get(s, SessionRow, session_id, "session")
            if session.status != "running":
                raise ConflictError(f"session {session_id} has ended: its event log is closed")
            row = EventRow(
                session_id=session_id, t_s=float(t_s), kind=kind, detail_json=text, logged_at=utcnow()
            )
            s.add(row)
            s.flush()
            return _event(row)

    def list_events(self, session_id: int, *, offset: int = 0, limit: int = MAX_PAGE) -> Page[EventRecord]:
        _check_page(offset, limit)
        with self._session() as s:
            _get(s, SessionRow, session_id, "session")
            q = select(EventRow).where(EventRow.session_id == session_id)
            total = s.scalar(select(func.count()).select_from(q.subquery())) or 0
            rows = s.scalars(q.order_by(EventRow.t_s, EventRow.id).offset(offset).limit(limit)).all()
            return Page([_event(r) for r in rows], int(total), offset, limit)


def add_reaching_run_to_session(
    s: Session, reaching_row: Any, result: dict[str, Any], started_at: dt.datetime | None = None
) -> None:
    """File a stored guided-reaching result as a run, with one trial per reach, in the
    participant's running session of that study (if one is running), in the caller's
    transaction so that both are stored or neither is. The run lasts the result's ``total_s``
    from ``started_at`` (default: that long before the result was stored)."""
    session = s.scalars(
        select(SessionRow).where(
            SessionRow.participant_id == reaching_row.participant_id,
            SessionRow.study_id == reaching_row.study_id,
            SessionRow.status == "running",
        )
    ).first()
    if session is None:
        return
    summary = {k: result.get(k) for k in ("subroutine", "title", "total_s", "success_rate", "mean_reach_s")}
    duration = dt.timedelta(seconds=float(result.get("total_s") or 0.0))
    start = started_at if started_at is not None else reaching_row.created_at - duration
    run = RunRow(
        session_id=session.id,
        name=f"subroutine {reaching_row.subroutine}",
        kind="reaching",
        condition=str(result.get("title", ""))[:64],
        started_at=start,
        ended_at=start + duration,
        summary_json=json.dumps(summary, allow_nan=False),
        reaching_run_id=reaching_row.id,
    )
    s.add(run)
    s.flush()
    for i, reach in enumerate(result.get("reaches", [])):
        s.add(
            TrialRow(
                run_id=run.id,
                index=i,
                target=str(reach.get("target", ""))[:64],
                started_s=reach.get("lit_s"),
                ended_s=reach.get("pressed_s"),
                success=bool(reach.get("success")),
                data_json=json.dumps({"duration_s": reach.get("duration_s")}, allow_nan=False),
            )
        )


def session_for(s: Session, study_id: int, participant_id: int, session_id: int | None) -> int | None:
    """The session a questionnaire or EMG import belongs to: the one named (which must be
    this participant's in this study), else the participant's running session there, else none."""
    if session_id is not None:
        row = _get(s, SessionRow, session_id, "session")
        if row.study_id != study_id or row.participant_id != participant_id:
            raise InputDataError(
                f"session {session_id} belongs to another participant or study: choose one of this participant's sessions"
            )
        return row.id
    running = s.scalars(
        select(SessionRow.id).where(
            SessionRow.participant_id == participant_id,
            SessionRow.study_id == study_id,
            SessionRow.status == "running",
        )
    ).first()
    return running


def _get(s: Session, model: type[T], key: int, what: str) -> T:
    row = s.get(model, key)
    if row is None:
        raise NotFoundError(f"{what} {key} does not exist")
    return row


def _n_trials(s: Session, run_id: int) -> int:
    return int(s.scalar(select(func.count()).where(TrialRow.run_id == run_id)) or 0)


def _session(r: SessionRow) -> SessionRecord:
    return SessionRecord(
        r.id,
        r.study_id,
        r.participant_id,
        r.status,
        r.started_at,
        r.ended_at,
        r.calibration_id,
        r.operator,
        r.notes,
        r.recording_dir,
        json.loads(r.devices_json),
        None if r.recording_json is None else json.loads(r.recording_json),
    )


def _run(r: RunRow, n_trials: int) -> RunRecord:
    return RunRecord(
        r.id,
        r.session_id,
        r.name,
        r.kind,
        r.condition,
        r.started_at,
        r.ended_at,
        json.loads(r.summary_json),
        r.reaching_run_id,
        n_trials,
    )


def _trial(r: TrialRow) -> TrialRecord:
    return TrialRecord(
        r.id, r.run_id, r.index, r.target, r.started_s, r.ended_s, r.success, json.loads(r.data_json)
    )


def _event(r: EventRow) -> EventRecord:
    return EventRecord(r.id, r.session_id, r.t_s, r.kind, json.loads(r.detail_json), r.logged_at)
