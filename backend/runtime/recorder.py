"""Records a running ``VergenceSystem`` into a ``Recording`` while a session runs.

Streams and where they come from:
- ``gaze_binocular``: every sample the gaze loop publishes (a subscriber on the gaze topic);
- ``gaze_3d``: every 3-D gaze point the live gaze cursor's calibration predicts for a device
  sample (the cursor's mapper is wrapped, so nothing is inferred twice); rows only while
  live control runs with an accepted calibration;
- ``robot_state``: the arm's state, polled by the recorder's own loop at the control rate
  (live) or in ``tick`` from ``step_sim`` (simulated time), never by the control loop;
- ``events``: the gaze cursor's events (moves, gripper toggles by wink, refusals, blinks,
  watchdog stops, arrivals), the system's own (control started/stopped, emergency stop)
  and whatever ``record_event`` is given (the API, a reaching run's boundaries and gaze-button
  selections). Rows are in arrival order, each at its own time: a cursor event (polled every
  10 ms) can follow an API event stamped up to one poll interval later;
- streams of devices outside the system, opened on first use (``external_stream``): a guided
  reaching run's ``plane_gaze`` (the remote tracker) and ``panda_state`` (the Panda, a
  ``robot_state`` stream), rows only while a run is on, stamped by the run's log
  (``backend.runtime.sessions``).

Every hook only converts a sample to a row and enqueues it; disk I/O happens in the
recording's writer thread. Times are session times: device ``t_s`` minus the device
clock's reading at session start (``session_t0_s``); samples stamped before it are not
part of the session and are skipped.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from backend.control.gaze_cursor import ControlEvent, GazeCursor, GazeMapper
from backend.errors import ConflictError
from backend.recording.reader import describe_recording
from backend.recording.streams import binocular_row, event_row, gaze_3d_row, head_pose_row, robot_state_row
from backend.recording.writer import Recording, StreamWriter
from backend.runtime.loops import FixedRateLoop
from backend.types import BinocularSample, GazePoint, HeadPoseSample

if TYPE_CHECKING:
    from backend.runtime.system import VergenceSystem

log = logging.getLogger(__name__)

ROBOT_STATE_HZ = 100.0


class _RecordingMapper:
    """The cursor's calibration, passing every prediction on to the recorder."""

    def __init__(self, inner: GazeMapper, recorder: SessionRecorder) -> None:
        self.inner = inner
        self.recorder = recorder

    def predict_one(self, sample: BinocularSample) -> GazePoint | None:
        point = self.inner.predict_one(sample)
        if point is not None:
            self.recorder.on_gaze_point(point)
        return point

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class SessionRecorder:
    def __init__(
        self,
        system: VergenceSystem,
        directory: Path,
        session_t0_s: float | None = None,
        *,
        robot_state_hz: float = ROBOT_STATE_HZ,
        **recording_options: Any,
    ) -> None:
        self.system = system
        now = system.clock.now()
        self.t0_s = now if session_t0_s is None else float(session_t0_s)
        # The wall-clock time of t_s = 0 is known only when the device clock is the wall's.
        t0_unix = None if system.sim is not None else time.time() - (now - self.t0_s)
        self.recording = Recording(directory, t0_unix_s=t0_unix, **recording_options)
        try:
            gaze = system.gaze
            self.gaze = self.recording.open_stream(
                "gaze_binocular", rate_hz=gaze.nominal_rate_hz, device=f"{gaze.name} ({gaze.status().kind})"
            )
            self.gaze_3d = self.recording.open_stream(
                "gaze_3d", rate_hz=gaze.nominal_rate_hz, device="the live gaze cursor's accepted calibration"
            )
            arm = system.arm
            state = arm.state()
            self.robot = self.recording.open_stream(
                "robot_state",
                joints=len(state.joint_pos_rad),
                rate_hz=robot_state_hz,
                device=f"{arm.name} ({arm.status().kind})",
            )
            self.events = self.recording.open_stream("events", device="vergence")
            head = system.head_pose
            # The head pose, where a source gives one: a head-pose calibration needs it to map
            # the recorded pupils again offline.
            self.head = (
                self.recording.open_stream(
                    "head_pose", rate_hz=head.nominal_rate_hz, device=f"{head.name} ({head.status().kind})"
                )
                if head is not None
                else None
            )
        except BaseException:
            self.recording.close()
            raise
        self.robot_state_hz = robot_state_hz
        self._external: dict[str, StreamWriter] = {}
        self._lock = threading.Lock()
        self._cursor: GazeCursor | None = None
        self._last_event: ControlEvent | None = None
        self._last_3d_t = -float("inf")
        self._last_robot_t = -float("inf")
        self._loop: FixedRateLoop | None = None
        self._stopped = False
        self.errors = 0
        self._error_logged = False

    @property
    def directory(self) -> Path:
        return self.recording.directory

    # -- lifecycle ----------------------------------------------------------------------
    def start(self, live: bool) -> None:
        """Subscribe to the gaze topic; ``live``: also poll the arm in the recorder's own loop."""
        self.system.gaze_topic.subscribe(self.on_gaze)
        if self.head is not None:
            self.system.head_pose_topic.subscribe(self.on_head_pose)
        if live:
            self.start_loop()

    def start_loop(self) -> None:
        if self._loop is None:
            self._loop = FixedRateLoop("recorder", self.robot_state_hz, self._tick_now)
            self._loop.start()

    def stop(self) -> dict[str, Any]:
        """Stop recording, write everything, and return ``describe_recording``."""
        with self._lock:
            if self._stopped:
                return describe_recording(self.directory)
            self._stopped = True
        self.system.gaze_topic.unsubscribe(self.on_gaze)
        if self.head is not None:
            self.system.head_pose_topic.unsubscribe(self.on_head_pose)
        if self._loop is not None:
            self._loop.stop()
            self._loop = None
        self.tick(self.system.clock.now())  # the last arm state and cursor events
        self.detach_cursor()
        self.recording.close()
        if self.recording.dropped:
            log.error("recording %s: %d sample(s) dropped", self.directory, self.recording.dropped)
        return describe_recording(self.directory)

    def attach_cursor(self, cursor: GazeCursor) -> None:
        """Record the 3-D gaze and the events of a (new) live gaze cursor."""
        with self._lock:
            if self._stopped:
                return
            mapper = cursor.mapper
            if isinstance(mapper, _RecordingMapper):
                mapper = mapper.inner
            cursor.mapper = _RecordingMapper(mapper, self)
            events = cursor.snapshot().events
            # Events from before the recording (or from an earlier cursor) are not this session's.
            self._last_event = events[-1] if events else None
            self._cursor = cursor

    def detach_cursor(self) -> None:
        with self._lock:
            cursor, self._cursor = self._cursor, None
        if (
            cursor is not None
            and isinstance(cursor.mapper, _RecordingMapper)
            and cursor.mapper.recorder is self
        ):
            cursor.mapper = cursor.mapper.inner

    # -- hooks (enqueue only) -------------------------------------------------------------
    def on_gaze(self, sample: BinocularSample) -> None:
        t = sample.t_s - self.t0_s
        if t < 0 or self._stopped:
            return
        self._append(self.gaze, binocular_row(sample, t))

    def on_head_pose(self, sample: HeadPoseSample) -> None:
        t = sample.t_s - self.t0_s
        if t < 0 or self._stopped or self.head is None:
            return
        self._append(self.head, head_pose_row(sample, t))

    def on_gaze_point(self, point: GazePoint) -> None:
        # Only predictions for new device samples: the cursor also predicts fixation
        # centroids, stamped with an earlier sample's time.
        if point.t_s <= self._last_3d_t or self._stopped:
            return
        t = point.t_s - self.t0_s
        if t < 0:
            return
        self._last_3d_t = point.t_s
        self._append(self.gaze_3d, gaze_3d_row(point, t))

    def _tick_now(self) -> None:
        self.tick(self.system.clock.now())

    def tick(self, now_s: float) -> None:
        """Poll the arm's state and the cursor's new events (the recorder loop, or ``step_sim``)."""
        try:
            state = self.system.arm.state()
            if state.t_s > self._last_robot_t and state.t_s >= self.t0_s:
                self._last_robot_t = state.t_s
                self._append(self.robot, robot_state_row(state, state.t_s - self.t0_s))
            cursor = self._cursor
            if cursor is not None:
                self._poll_cursor_events(cursor)
        except Exception:
            self._error("polling the arm and the cursor")

    def _poll_cursor_events(self, cursor: GazeCursor) -> None:
        events = cursor.snapshot().events
        if not events:
            return
        last = self._last_event
        new = events
        if last is not None:
            for i in range(len(events) - 1, -1, -1):
                if events[i] is last:
                    new = events[i + 1 :]
                    break
            else:
                log.warning(
                    "recording %s: more cursor events than the cursor keeps arrived between polls; some may be missing",
                    self.directory,
                )
        for e in new:
            t = e.t_s - self.t0_s
            if t >= 0:
                self._append(
                    self.events, event_row(t, e.kind, {"message": e.detail, "source": "gaze_cursor"})
                )
        self._last_event = events[-1]

    def external_stream(
        self, name: str, kind: str, *, rate_hz: float | None, device: str, **params: Any
    ) -> StreamWriter | None:
        """The stream ``name`` (a standard ``kind``) of a device outside the system, opened on
        first use and kept for later runs; None once the recording has stopped."""
        with self._lock:
            if self._stopped:
                return None
            writer = self._external.get(name)
            if writer is None:
                writer = self.recording.open_stream(name, kind=kind, rate_hz=rate_hz, device=device, **params)
                self._external[name] = writer
            return writer

    def append(self, writer: StreamWriter, row: tuple[Any, ...]) -> None:
        """One row (session time first) for a stream from ``external_stream``; enqueue only."""
        if not self._stopped and row[0] >= 0:
            self._append(writer, row)

    def record_event(
        self, kind: str, detail: Mapping[str, Any] | None = None, t_s: float | None = None
    ) -> None:
        """Append an event at device time ``t_s`` (default: now)."""
        if self._stopped:
            return
        t = (self.system.clock.now() if t_s is None else t_s) - self.t0_s
        self._append(self.events, event_row(max(t, 0.0), kind, detail))

    def _append(self, writer: Any, row: tuple[Any, ...]) -> None:
        try:
            writer.append(row)
        except ConflictError:
            pass  # a sample racing stop(): after the session's end, not part of it
        except Exception:
            self._error(f"appending to {writer.name}")

    def _error(self, what: str) -> None:
        self.errors += 1
        if not self._error_logged:
            self._error_logged = True
            log.exception("recording %s: %s failed (further failures are only counted)", self.directory, what)
