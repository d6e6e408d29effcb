"""The 3-D gaze cursor interaction mode of paper 000, from gaze sample to arm command.

Per sample: the calibration predicts the 3-D gaze point and its sd; a long fixation
(dwell detector) moves the end point there; a wink toggles the gripper. New targets
are inhibited while the arm is still on its way; every command passes the safety
supervisor. ``on_sample`` is the hot path (target: p99 <= 1 ms per sample in process),
``tick`` runs at the control rate for the watchdog and arrival bookkeeping.

No threads here: the runtime calls ``on_sample`` from the gaze loop and ``tick`` from
the control loop; a lock keeps the two consistent.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from backend.control.intents import MoveTo
from backend.control.safety import Approved, SafetySupervisor
from backend.devices import ArmDevice
from backend.gaze.binocular import BinocularDwellDetector
from backend.gaze.events import Blink, Fixation, Wink
from backend.gaze.wink import WinkDetector
from backend.types import ArmCommand, BinocularSample, GazePoint, GripperState, PupilObs, Vec3

log = logging.getLogger(__name__)

# Slack on top of distance / speed before a move counts as blocked [s].
_ARRIVAL_GRACE_S = 3.0


class GazeMapper(Protocol):
    """A fitted calibration: pupils -> 3-D gaze point with sd (None unless both pupils are valid)."""

    def predict_one(self, sample: BinocularSample) -> GazePoint | None: ...


@dataclass(frozen=True, slots=True)
class ControlEvent:
    t_s: float
    kind: str  # "move", "gripper", "refused", "inhibited", "watchdog", "blink", "arrived"
    detail: str


@dataclass(frozen=True, slots=True)
class IssuedCommand:
    t_s: float
    kind: str  # "move" | "gripper"
    xyz_cm: Vec3 | None
    gripper_closed: bool | None


@dataclass(frozen=True, slots=True)
class CursorSnapshot:
    gaze: GazePoint | None
    fixation_progress: float
    last_command: IssuedCommand | None
    last_refusal: ControlEvent | None
    events: tuple[ControlEvent, ...]
    busy: bool


class GazeCursor:
    def __init__(
        self,
        mapper: GazeMapper,
        supervisor: SafetySupervisor,
        arm: ArmDevice,
        *,
        gaze_rate_hz: float = 120.0,
        fixation_dispersion_px: float = 15.0,
        fixation_min_duration_s: float = 0.25,
        wink_min_s: float = 0.2,
        wink_max_s: float = 0.8,
        min_move_cm: float = 1.0,
        arrival_tolerance_cm: float = 1.0,
    ) -> None:
        self.mapper = mapper
        self.supervisor = supervisor
        self.arm = arm
        self.dwell = BinocularDwellDetector(gaze_rate_hz, fixation_dispersion_px, fixation_min_duration_s)
        self.winks = WinkDetector(wink_min_s, wink_max_s)
        self.min_move_cm = min_move_cm
        self.arrival_tolerance_cm = arrival_tolerance_cm
        self._lock = threading.Lock()
        self._gaze: GazePoint | None = None
        self._goal_cm: Vec3 | None = None
        self._gripper_closed = arm.state().gripper is GripperState.CLOSED
        self._last_command: IssuedCommand | None = None
        self._last_refusal: ControlEvent | None = None
        self._events: deque[ControlEvent] = deque(maxlen=50)
        self._watchdog_tripped = False
        self._goal_deadline_s = 0.0
        # Observers of every calibrated gaze point and every event (the LSL outlets). Called on
        # the gaze thread under the cursor's lock: they must only enqueue or push, never block.
        self.point_listeners: list[Callable[[GazePoint], None]] = []
        self.event_listeners: list[Callable[[ControlEvent], None]] = []

    # -- hot path -----------------------------------------------------------------------
    def on_sample(self, sample: BinocularSample) -> IssuedCommand | None:
        """Feed one gaze sample; returns the arm command it caused, if any."""
        with self._lock:
            issued: IssuedCommand | None = None
            if sample.both_valid:
                gaze = self.mapper.predict_one(sample)
                if gaze is not None:
                    self._gaze = gaze
                    self.supervisor.gaze_seen(sample.t_s)
                    self._watchdog_tripped = False
                    for on_point in self.point_listeners:
                        on_point(gaze)
            eye_event = self.winks.update(sample)
            if isinstance(eye_event, Wink):
                issued = self._toggle_gripper(eye_event)
            elif isinstance(eye_event, Blink):
                self._log(
                    ControlEvent(
                        sample.t_s, "blink", f"{eye_event.t_end_s - eye_event.t_start_s:.2f} s, ignored"
                    )
                )
            fixation = self.dwell.update(sample)
            if fixation is not None:
                issued = self._on_fixation(fixation) or issued
            return issued

    def _on_fixation(self, fixation: Fixation) -> IssuedCommand | None:
        t = fixation.t_end_s
        centroid = BinocularSample(
            t,
            PupilObs(fixation.left_px[0], fixation.left_px[1], True),
            PupilObs(fixation.right_px[0], fixation.right_px[1], True),
        )
        point = self.mapper.predict_one(centroid)
        if point is None:
            return None
        if self._busy(t):
            self._log(ControlEvent(t, "inhibited", "fixation ignored: the arm is still moving"))
            return None
        if self._goal_cm is not None and point.xyz_cm.distance_to(self._goal_cm) < self.min_move_cm:
            return None
        verdict = self.supervisor.check_move(MoveTo(t, point.xyz_cm, point.sd_cm))
        if not isinstance(verdict, Approved):
            self._refuse(t, verdict.reason)
            return None
        if self.arm.state().stopped:
            self.arm.resume()
        sent = self.arm.send(ArmCommand(t, verdict.xyz_cm, None, verdict.max_speed_cm_s))
        self._goal_cm = sent.xyz_cm
        distance_cm = self.arm.state().ee_xyz_cm.distance_to(sent.xyz_cm)
        # An arm that plans its path (backend.control.approach.ApproachArm) says how long it takes.
        travel_s = getattr(self.arm, "planned_travel_s", None) or distance_cm / sent.max_speed_cm_s
        self._goal_deadline_s = t + travel_s + _ARRIVAL_GRACE_S
        cmd = IssuedCommand(t, "move", sent.xyz_cm, None)
        self._last_command = cmd
        p = sent.xyz_cm
        self._log(
            ControlEvent(t, "move", f"to ({p.x:.1f}, {p.y:.1f}, {p.z:.1f}) cm, sd {point.sd_norm_cm:.2f} cm")
        )
        return cmd

    def _toggle_gripper(self, wink: Wink) -> IssuedCommand | None:
        t = wink.t_end_s
        refusal = self.supervisor.check_gripper()
        if refusal is not None:
            self._refuse(t, refusal.reason)
            return None
        closed = not self._gripper_closed
        state = self.arm.state()
        if state.stopped:
            self.arm.resume()
        where = self._goal_cm if self._goal_cm is not None else state.ee_xyz_cm
        self.arm.send(ArmCommand(t, where, closed, self.supervisor.max_speed_cm_s))
        self._gripper_closed = closed
        cmd = IssuedCommand(t, "gripper", None, closed)
        self._last_command = cmd
        self._log(
            ControlEvent(
                t, "gripper", f"{'close' if closed else 'open'} ({wink.eye} wink, {wink.duration_s:.2f} s)"
            )
        )
        return cmd

    # -- control rate ---------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Watchdog: stop the arm when valid gaze has gone stale."""
        with self._lock:
            if not self._watchdog_tripped and self.supervisor.gaze_stale(now_s):
                self._watchdog_tripped = True
                self.arm.stop()
                self._goal_cm = None
                self._log(
                    ControlEvent(
                        now_s,
                        "watchdog",
                        f"no valid gaze for {self.supervisor.watchdog_s:.1f} s: arm stopped",
                    )
                )

    def snapshot(self) -> CursorSnapshot:
        with self._lock:
            return CursorSnapshot(
                gaze=self._gaze,
                fixation_progress=self.dwell.progress,
                last_command=self._last_command,
                last_refusal=self._last_refusal,
                events=tuple(self._events),
                busy=self._goal_cm is not None,
            )

    # -- helpers ------------------------------------------------------------------------
    def _busy(self, t_s: float) -> bool:
        """Whether the arm is still on its way to the last goal (clears the goal on arrival)."""
        if self._goal_cm is None:
            return False
        state = self.arm.state()
        if state.stopped:
            # Stopped (emergency stop, watchdog): the old goal is void; what comes next is judged afresh.
            self._goal_cm = None
            return False
        if not state.moving and state.ee_xyz_cm.distance_to(self._goal_cm) <= self.arrival_tolerance_cm:
            self._log(ControlEvent(t_s, "arrived", "at the gaze target"))
            self._goal_cm = None
            return False
        if t_s > self._goal_deadline_s:
            # Blocked (an obstacle, a joint limit): give the participant their control back.
            self._log(ControlEvent(t_s, "arrived", "target not reached in time; ready for a new one"))
            self._goal_cm = None
            return False
        return True

    def _refuse(self, t_s: float, reason: str) -> None:
        event = ControlEvent(t_s, "refused", reason)
        self._last_refusal = event
        self._log(event)

    def _log(self, event: ControlEvent) -> None:
        self._events.append(event)
        log.info("%s: %s", event.kind, event.detail)
        for on_event in self.event_listeners:
            on_event(event)
