"""A session as the rig lives it: the stored session (backend.study.sessions) together
with the recording of every stream (backend.recording via VergenceSystem).

Starting a session stores it and starts the recording into its directory; if the
recording cannot start the session is ended again at once, so there is never a
running session whose streams are silently missing. Events logged here go to both
the event log and the recording's ``events`` stream, on the same session clock.

A guided-reaching run (``backend.runtime.reaching``) runs on its own rig and clock; while the
participant has a running session in the run's study, ``reaching_run_log`` files it there:
its start and end (and how it ended) in the event log and the recording, its gaze-button
selections and its streams (``plane_gaze``, ``panda_state``) in the recording, and the
stored run's start (``started_at``) on the session clock.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import threading
from pathlib import Path
from typing import Any

from backend.control.workspace_mode import Selection
from backend.errors import ConflictError
from backend.recording.streams import plane_gaze_row, robot_state_row
from backend.recording.writer import StreamWriter
from backend.runtime.reaching import CONTROL_DT_S, ReachingSession
from backend.runtime.recorder import SessionRecorder
from backend.runtime.system import VergenceSystem
from backend.study.reaching_task import RunResult
from backend.study.sessions import EventRecord, SessionRecord
from backend.study.store import Store
from backend.types import ArmState, PlaneGazeSample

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

    def log_event(
        self, session_id: int, kind: str, detail: dict[str, Any], t_s: float | None = None
    ) -> EventRecord:
        """Log an event at session time ``t_s`` (default: now) in the event log and the recording."""
        t = self.session_time(session_id) if t_s is None else t_s
        record = self.store.sessions.log_event(session_id, t, kind, detail)
        session = self.store.sessions.get_session(session_id)
        if self._is_recording(session):
            t0 = self._t0.get(session_id)
            self.system.record_event(kind, detail, None if t_s is None or t0 is None else t0 + t_s)
        return record

    def reaching_run_log(
        self, study_id: int, participant_id: int, subroutine: int, run: ReachingSession
    ) -> ReachingRunLog | None:
        """File a guided-reaching run that is about to start in the participant's running
        session of the study (``ReachingService``'s ``run_logs``); None when there is none."""
        session = self.store.sessions.running_session(participant_id, study_id)
        if session is None:
            return None
        recorder = self.system.recorder if self._is_recording(session) else None
        run_log = ReachingRunLog(self, session, self.session_time(session.id), run, recorder)
        _, total = run.run.progress
        self.log_event(
            session.id,
            "reaching_run_started",
            {"subroutine": subroutine, "title": run.subroutine.title, "reaches": total},
            t_s=run_log.onset_s,
        )
        return run_log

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


class ReachingRunLog:
    """One guided-reaching run filed in a running session (``SessionService.reaching_run_log``).

    The run's rig has its own clock: run time ``t`` is session time ``onset_s + (t - run_t0_s)``,
    ``onset_s`` the session's time when the run started. The streams go to the session's
    recording (none when the session records no device streams); the end goes to the event log
    too. Called from the run's thread: streams and selections only enqueue.
    """

    def __init__(
        self,
        service: SessionService,
        session: SessionRecord,
        onset_s: float,
        run: ReachingSession,
        recorder: SessionRecorder | None,
    ) -> None:
        self.service = service
        self.session_id = session.id
        self.onset_s = onset_s
        self.run_t0_s = run.world.clock.now()
        self.subroutine = int(run.subroutine)
        self._session_started_at = session.started_at
        self._recorder = recorder
        self._gaze: StreamWriter | None = None
        self._arm: StreamWriter | None = None
        self._last_arm_t = -float("inf")
        if recorder is not None:
            tracker, arm = run.world.tracker, run.world.arm
            self._gaze = recorder.external_stream(
                "plane_gaze",
                "plane_gaze",
                rate_hz=tracker.nominal_rate_hz,
                device=f"{tracker.name} ({tracker.status().kind}), guided reaching",
            )
            self._arm = recorder.external_stream(
                "panda_state",
                "robot_state",
                rate_hz=1.0 / CONTROL_DT_S,
                device=f"{arm.name} ({arm.status().kind}), guided reaching",
                joints=len(arm.state().joint_pos_rad),
            )

    def session_time(self, run_t_s: float) -> float:
        return self.onset_s + (run_t_s - self.run_t0_s)

    @property
    def started_at(self) -> dt.datetime:
        return self._session_started_at + dt.timedelta(seconds=self.onset_s)

    # -- the run's streams (enqueue only) --------------------------------------------------
    def plane_gaze(self, sample: PlaneGazeSample) -> None:
        if self._recorder is not None and self._gaze is not None:
            self._recorder.append(self._gaze, plane_gaze_row(sample, self.session_time(sample.t_s)))

    def arm_state(self, state: ArmState) -> None:
        if self._recorder is not None and self._arm is not None and state.t_s > self._last_arm_t:
            self._last_arm_t = state.t_s
            self._recorder.append(self._arm, robot_state_row(state, self.session_time(state.t_s)))

    def selection(self, selection: Selection) -> None:
        recorder = self._recorder
        if recorder is None:
            return
        detail = {
            "subroutine": self.subroutine,
            "kind": selection.kind,
            "name": selection.name,
            "accepted": selection.accepted,
            "detail": selection.detail,
        }
        recorder.record_event("reaching_selection", detail, recorder.t0_s + self.session_time(selection.t_s))

    def ended(
        self,
        ended_by: str,
        t_s: float,
        result: RunResult | None,
        saved_run_id: int | None,
        error: str | None = None,
    ) -> None:
        detail: dict[str, Any] = {
            "subroutine": self.subroutine,
            "ended_by": ended_by,
            "duration_s": t_s - self.run_t0_s,
        }
        if result is not None:
            detail.update(
                reaches=len(result.reaches),
                success_rate=result.success_rate,
                total_s=result.total_s,
                reaching_run_id=saved_run_id,
            )
        if error:
            detail["error"] = error
        try:
            self.service.log_event(self.session_id, "reaching_run_ended", detail, t_s=self.session_time(t_s))
        except ConflictError:
            log.warning("session %d ended before its reaching run: the run's end is not logged", self.session_id)
