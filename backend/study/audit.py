"""The audit trail: who changed what in the study's records, and when.

One row per action that is not itself study data (archiving a participant, an admin changing an
account), written in the same transaction as the change, so the trail never claims a change
that was rolled back nor misses one that was stored. Exports have their own log
(``export_log``, backend.auth.accounts).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

from sqlalchemy import ForeignKey, String, Text, func, select
from sqlalchemy.orm import Mapped, Session, mapped_column, sessionmaker

from backend.study.db import Base, utcnow

# What an entry says was done (``action``), to which kind of record (``object_type``).
AUDIT_ACTIONS: tuple[str, ...] = (
    "participant.archive",
    "participant.unarchive",
    "user.role",
    "user.disable",
    "user.enable",
    "user.password_reset",
)


class AuditRow(Base):
    __tablename__ = "audit_log"
    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[dt.datetime]
    # The account that acted; none for the command line (``vergence users ...``).
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id"), default=None, index=True)
    action: Mapped[str] = mapped_column(String(32))
    object_type: Mapped[str] = mapped_column(String(32))
    object_id: Mapped[int]
    detail: Mapped[str] = mapped_column(Text, default="")


@dataclass(frozen=True)
class AuditEntry:
    id: int
    at: dt.datetime
    username: str | None
    action: str
    object_type: str
    object_id: int
    detail: str


def add_audit(
    s: Session, user_id: int | None, action: str, object_type: str, object_id: int, detail: str = ""
) -> None:
    """Record an action inside the caller's transaction (it commits or rolls back with the change)."""
    assert action in AUDIT_ACTIONS, action
    s.add(
        AuditRow(
            at=utcnow(),
            user_id=user_id,
            action=action,
            object_type=object_type,
            object_id=object_id,
            detail=detail,
        )
    )


class AuditStore:
    """Reading the trail; built by backend.study.store.Store on its engine."""

    def __init__(self, session_factory: sessionmaker[Session]) -> None:
        self._session = session_factory

    def entries(
        self,
        *,
        object_type: str | None = None,
        object_id: int | None = None,
        offset: int = 0,
        limit: int = 100,
    ) -> tuple[list[AuditEntry], int]:
        """The newest first, with the number of entries that match."""
        from backend.auth.accounts import UserRow

        where = []
        if object_type is not None:
            where.append(AuditRow.object_type == object_type)
        if object_id is not None:
            where.append(AuditRow.object_id == object_id)
        with self._session() as s:
            total = int(s.scalar(select(func.count()).select_from(AuditRow).where(*where)) or 0)
            rows = s.execute(
                select(AuditRow, UserRow.username)
                .outerjoin(UserRow, UserRow.id == AuditRow.user_id)
                .where(*where)
                .order_by(AuditRow.id.desc())
                .offset(offset)
                .limit(limit)
            ).all()
            return [
                AuditEntry(r.id, r.at, name, r.action, r.object_type, r.object_id, r.detail) for r, name in rows
            ], total
