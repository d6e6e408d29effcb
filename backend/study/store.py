"""Storage of participants and their calibrations (SQLAlchemy 2; SQLite by default).

Every write is one transaction: a failure leaves what was stored before intact.
A participant has at most one accepted calibration at a time; accepting one marks
the previously accepted one as superseded ("rejected" is kept for explicit refusals).
"""

from __future__ import annotations

import datetime as dt
import json
import re
from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import ForeignKey, LargeBinary, String, Text, create_engine, event, select
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

from backend.errors import ConflictError, InputDataError, NotFoundError

CalibrationStatus = Literal["pending", "accepted", "rejected", "superseded"]
_CODE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,31}$")


class _Base(DeclarativeBase):
    pass


class _ParticipantRow(_Base):
    __tablename__ = "participants"
    id: Mapped[int] = mapped_column(primary_key=True)
    code: Mapped[str] = mapped_column(String(32), unique=True)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[dt.datetime]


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


@dataclass(frozen=True)
class Participant:
    id: int
    code: str
    notes: str
    created_at: dt.datetime
    accepted_calibration_id: int | None


@dataclass(frozen=True)
class CalibrationRecord:
    id: int
    participant_id: int
    method: str
    status: CalibrationStatus
    created_at: dt.datetime
    n_points: int
    validation_mean_cm: float | None


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(tzinfo=None)


class Store:
    def __init__(self, url: str) -> None:
        self.engine: Engine = create_engine(url)
        if url.startswith("sqlite"):
            event.listen(self.engine, "connect", _sqlite_pragmas)
        _Base.metadata.create_all(self.engine)
        self._session = sessionmaker(self.engine, expire_on_commit=False)

    def close(self) -> None:
        self.engine.dispose()

    # -- participants -------------------------------------------------------------------
    def create_participant(self, code: str, notes: str = "") -> Participant:
        code = code.strip()
        if not _CODE_RE.match(code):
            raise InputDataError(
                "participant code must be 1-32 letters, digits, '.', '_' or '-', starting with a letter or "
                "digit (a pseudonym such as P07, never a name)"
            )
        with self._session.begin() as s:
            if s.scalar(select(_ParticipantRow.id).where(_ParticipantRow.code == code)) is not None:
                raise ConflictError(f"participant code {code!r} already exists: choose another code")
            row = _ParticipantRow(code=code, notes=notes, created_at=_now())
            s.add(row)
            s.flush()
            return self._participant(s, row)

    def list_participants(self) -> list[Participant]:
        with self._session() as s:
            rows = s.scalars(select(_ParticipantRow).order_by(_ParticipantRow.id)).all()
            return [self._participant(s, r) for r in rows]

    def get_participant(self, participant_id: int) -> Participant:
        with self._session() as s:
            row = s.get(_ParticipantRow, participant_id)
            if row is None:
                raise NotFoundError(f"participant {participant_id} does not exist: create it on the Participants page")
            return self._participant(s, row)

    @staticmethod
    def _participant(s: Session, row: _ParticipantRow) -> Participant:
        accepted = s.scalar(
            select(_CalibrationRow.id).where(
                _CalibrationRow.participant_id == row.id, _CalibrationRow.status == "accepted"
            )
        )
        return Participant(row.id, row.code, row.notes, row.created_at, accepted)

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

    def set_calibration_status(self, calibration_id: int, status: Literal["accepted", "rejected"]) -> CalibrationRecord:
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


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    # WAL keeps earlier commits readable after a crash mid-write; foreign keys on.
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.close()
