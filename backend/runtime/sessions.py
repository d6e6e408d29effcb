"""A session as the rig lives it: the stored session (backend.study.sessions) together
with the recording of every stream (backend.recording via VergenceSystem).

Starting a session stores it and starts the recording into its directory; if the
recording cannot start the session is ended again at once, so there is never a
running session whose streams are silently missing. Events logged here go to both
the event log and the recording's ``events`` stream, on the same session clock.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from pathlib import Path
from typing import Any

from backend.errors import ConflictError
from backend.runtime.system import VergenceSystem
from backend.study.sessions import EventRecord, SessionRecord
from backend.study.store import Store

log = logging.getLogger(__name__)


class SessionService:
    def __init__(self, store: Store, system: VergenceSystem, data_dir: Path) -> None:
        self.store = store
        self.system = system
        self.data_dir = data_dir
        self._lock = threading.Lock()
        # session id -> device-clock time of its t_s = 0
        self._t0: dict[int, float] = {}

    def start(
        self, study_id: int, participant_id: int, *, operator: str, notes: str = "", record: bool = True
    ) -> SessionRecord:
        with self._lock:
            if record and self.system.recording_directory is not None:
                raise ConflictError(
                    "another session is recording on this rig: end it before starting a new one"
                )
            devices = [_device(d) for d in self.system.device_statuses()]
            session = self.store.sessions.start_session(
                study_id, participant_id, operator=operator, notes=notes, devices=devices, record=record
            )
            t0 = self.system.clock.now()
            if session.recording_dir is not None:
                try:
                    self.system.start_recording(self.data_dir / session.recording_dir, session_t0_s=t0)
                except Exception as exc:
                    self.store.sessions.end_session(
                        session.id, {"error": f"the recording did not start: {exc}"}
                    )
                    raise
            self._t0[session.id] = t0
            return session

    def end(self, session_id: int) -> SessionRecord:
        with self._lock:
            session = self.store.sessions.get_session(session_id)
            if session.status != "running":
                raise ConflictError(f"session {session_id} has already ended")
            summary = None
            if session.recording_dir is not None and self._is_recording(session):
                summary = self.system.stop_recording()
            self._t0.pop(session_id, None)
            return self.store.sessions.end_session(session_id, summary)

    def session_time(self, session_id: int) -> float:
        """Seconds since the session started, on the clock its recordings use."""
        session = self.store.sessions.get_session(session_id)
        t0 = self._t0.get(session_id)
        if t0 is not None:
            return max(0.0, self.system.clock.now() - t0)
        # Started by an earlier run of the server: wall time since it started.
        from backend.study.db import utcnow

        return max(0.0, (utcnow() - session.started_at).total_seconds())

    def log_event(self, session_id: int, kind: str, detail: dict[str, Any]) -> EventRecord:
        record = self.store.sessions.log_event(session_id, self.session_time(session_id), kind, detail)
        session = self.store.sessions.get_session(session_id)
        if self._is_recording(session):
            self.system.record_event(kind, detail)
        return record

    def close(self) -> None:
        """On shutdown: finish the recording cleanly; the session stays running (it can be ended later)."""
        with self._lock:
            if self.system.recording_directory is not None:
                try:
                    self.system.stop_recording()
                except Exception:
                    log.exception("could not finish the recording on shutdown")

    def _is_recording(self, session: SessionRecord) -> bool:
        current = self.system.recording_directory
        return (
            session.recording_dir is not None
            and current is not None
            and current.resolve() == (self.data_dir / session.recording_dir).resolve()
        )


def _device(status: Any) -> dict[str, Any]:
    d = dataclasses.asdict(status)
    return {
        k: (v.value if hasattr(v, "value") else v)
        for k, v in d.items()
        if k in ("name", "kind", "health", "detail")
    }
