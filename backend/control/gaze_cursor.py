"""The 3-D gaze cursor interaction mode of paper 000, from gaze sample to arm command.

Per sample: the calibration predicts the 3-D gaze point and its sd; a long fixation
(dwell detector) moves the end point there; a wink toggles the gripper. New targets
are inhibited while the arm is still on its way; every command passes the safety
supervisor.

The cursor starts *waiting*: it commands nothing until a fixation qualifies, i.e. lasts the
dwell time, passes the supervisor, and is a new target. A fixation is not a new target when
it lies within its own uncertainty of the last target, or of where the arm already is
(looking at the gripper, or at the object it has just reached). That uncertainty is the GP's
predictive sd plus the scatter of the estimate during the fixation: the estimate wandering
within it is not the participant asking for a move. A refusal is logged once, then counted
until its reason changes, so the event log stays readable.

``on_sample`` is the hot path (target: p99 <= 1 ms per sample in process),
``tick`` runs at the control rate for the watchdog and arrival bookkeeping.

No threads here: the runtime calls ``on_sample`` from the gaze loop and ``tick`` from
the control loop; a lock keeps the two consistent.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

from backend.control.drift_correction import (
    DriftEstimator,
    DriftSkipped,
    DriftState,
    DriftUpdate,
    TrackedSample,
    drift_off,
)
from backend.control.intents import MoveTo
from backend.control.safety import Approved, Refused, SafetySupervisor
from backend.control.uncertainty import same_target_radius, within_uncertainty
from backend.devices import ArmDevice
from backend.gaze.binocular import BinocularDwellDetector
from backend.gaze.events import Blink, Fixation, Wink
from backend.gaze.wink import WinkDetector
from backend.types import ArmCommand, BinocularSample, GazePoint, GripperState, HeadPoseSample, PupilObs, Vec3

log = logging.getLogger(__name__)

# Slack on top of distance / speed before a move counts as blocked [s].
_ARRIVAL_GRACE_S = 3.0
# The window of per-sample estimates whose scatter is added to a fixation's GP sd [s].
_SCATTER_WINDOW_S = 1.0

CursorPhase = Literal["waiting", "moving", "at_target"]


class GazeMapper(Protocol):
    """A fitted calibration: pupils -> 3-D gaze point with sd (None unless both pupils are valid)."""

    def predict_one(self, sample: BinocularSample) -> GazePoint | None: ...


@dataclass(frozen=True, slots=True)
class ControlEvent:
    t_s: float
    kind: str  # "move", "gripper", "refused", "inhibited", "watchdog", "blink", "arrived", "drift"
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
    refusal_count: int  # how many times in a row ``last_refusal``'s rule refused (0: none)
    events: tuple[ControlEvent, ...]
    busy: bool
    phase: CursorPhase
    drift: DriftState


@dataclass(slots=True)
class _RefusalRun:
    code: str
    first_t_s: float
    last_t_s: float
    count: int = 1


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
        same_target_confidence: float = 0.95,
        drift: DriftEstimator | None = None,
        drift_off_note: str = "off",
    ) -> None:
        # With a drift estimator the mapper is the estimator: its correction applies to every
        # later sample (backend.control.drift_correction).
        self.mapper: GazeMapper = drift if drift is not None else mapper
        self.drift = drift
        self._drift_off_note = drift_off_note
        self.supervisor = supervisor
        self.arm = arm
        self.dwell = BinocularDwellDetector(gaze_rate_hz, fixation_dispersion_px, fixation_min_duration_s)
        self.winks = WinkDetector(wink_min_s, wink_max_s)
        self.min_move_cm = min_move_cm
        self.arrival_tolerance_cm = arrival_tolerance_cm
        self.same_target_radius = same_target_radius(same_target_confidence)
        self._lock = threading.Lock()
        self._gaze: GazePoint | None = None
        self._goal_cm: Vec3 | None = None
        # The last target commanded and its GP sd: it stays the current target after the arm
        # arrives, so that the estimate wandering around it is not a new one.
        self._target: GazePoint | None = None
        self._commanded = False  # any command since start: until then the cursor is waiting
        self._refusals: _RefusalRun | None = None
        # The watchdog's own hold: the participant's next qualifying fixation resumes it. A stop
        # made by anyone else (the driver, an emergency stop) is never resumed from here.
        self._held_by_watchdog = False
        self._gripper_closed = arm.state().gripper is GripperState.CLOSED
        self._last_command: IssuedCommand | None = None
        self._last_refusal: ControlEvent | None = None
        self._events: deque[ControlEvent] = deque(maxlen=200)
        self._recent: deque[GazePoint] = deque()
        self._watchdog_tripped = False
        self._head_pose: HeadPoseSample | None = None  # the last sample's (a head-pose calibration needs it)
        self._goal_deadline_s = 0.0
        # The last seconds of samples with the arm's state, for the drift correction's windows.
        self._tracked: deque[TrackedSample] = deque(maxlen=int(3.0 * gaze_rate_hz))
        self._pursuit: list[TrackedSample] = []
        # Observers of every calibrated gaze point and every event (the LSL outlets). Called on
        # the gaze thread under the cursor's lock: they must only enqueue or push, never block.
        self.point_listeners: list[Callable[[GazePoint], None]] = []
        self.event_listeners: list[Callable[[ControlEvent], None]] = []

    # -- hot path -----------------------------------------------------------------------
    def on_sample(self, sample: BinocularSample) -> IssuedCommand | None:
        """Feed one gaze sample; returns the arm command it caused, if any."""
        with self._lock:
            issued: IssuedCommand | None = None
            gaze = None
            self._head_pose = sample.head_pose
            if sample.both_valid:
                gaze = self.mapper.predict_one(sample)
                if gaze is not None:
                    self._gaze = gaze
                    self._recent.append(gaze)
                    while self._recent and self._recent[0].t_s < gaze.t_s - _SCATTER_WINDOW_S:
                        self._recent.popleft()
                    self.supervisor.gaze_seen(sample.t_s)
                    self._watchdog_tripped = False
                    for on_point in self.point_listeners:
                        on_point(gaze)
            if self.drift is not None:
                self._track(sample, gaze)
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
        # The fixation's pupils with the head pose of its last frame: a head-pose calibration
        # answers only with one (the head moves slowly against a fixation's length).
        centroid = BinocularSample(
            t,
            PupilObs(fixation.left_px[0], fixation.left_px[1], True),
            PupilObs(fixation.right_px[0], fixation.right_px[1], True),
            self._head_pose,
        )
        point = self.mapper.predict_one(centroid)
        if point is None:
            return None
        point = GazePoint(point.t_s, point.xyz_cm, self._fixation_sd(point, fixation.t_start_s))
        busy = self._busy(t)
        estimate_cm = point.xyz_cm
        # Judged where it would send the arm, as the last target was: an estimate just below the
        # table and the target snapped onto it are one place, not 1-2 cm apart.
        point = self._onto_volume(point)
        # Only a usable estimate can be "the same target": one too uncertain to command lies
        # within its own uncertainty of almost anywhere, and would be dropped without a word.
        # It goes to the supervisor, which refuses it and says why.
        usable = point.sd_norm_cm <= self.supervisor.max_sd_cm
        if usable and self._is_current_target(point):
            return None  # the same target, seen again within its uncertainty: not a new command
        if busy:
            self._log(ControlEvent(t, "inhibited", "fixation ignored: the arm is still moving"))
            return None
        verdict = self.supervisor.check_move(MoveTo(t, point.xyz_cm, point.sd_cm))
        if not isinstance(verdict, Approved):
            self._refuse(t, verdict)
            return None
        if not self._may_command(t):
            return None
        sent = self.arm.send(ArmCommand(t, verdict.xyz_cm, None, verdict.max_speed_cm_s))
        self._close_refusals()
        self._commanded = True
        self._goal_cm = sent.xyz_cm
        self._target = GazePoint(t, sent.xyz_cm, point.sd_cm)
        distance_cm = self.arm.state().ee_xyz_cm.distance_to(sent.xyz_cm)
        # An arm that plans its path (backend.control.approach.ApproachArm) says how long it takes.
        travel_s = getattr(self.arm, "planned_travel_s", None) or distance_cm / sent.max_speed_cm_s
        self._goal_deadline_s = t + travel_s + _ARRIVAL_GRACE_S
        cmd = IssuedCommand(t, "move", sent.xyz_cm, None)
        self._last_command = cmd
        p = sent.xyz_cm
        edge = estimate_cm.distance_to(point.xyz_cm)
        note = (
            f"; the estimate was {edge:.1f} cm outside the work volume, within its uncertainty"
            if edge > 0
            else ""
        )
        self._log(
            ControlEvent(
                t, "move", f"to ({p.x:.1f}, {p.y:.1f}, {p.z:.1f}) cm, sd {point.sd_norm_cm:.2f} cm{note}"
            )
        )
        return cmd

    def _toggle_gripper(self, wink: Wink) -> IssuedCommand | None:
        t = wink.t_end_s
        refusal = self.supervisor.check_gripper()
        if refusal is not None:
            self._refuse(t, refusal)
            return None
        if not self._may_command(t):
            return None
        closed = not self._gripper_closed
        state = self.arm.state()
        where = self._goal_cm if self._goal_cm is not None else state.ee_xyz_cm
        # Judged before the command: whether the arm stands where it arrived (``_busy`` notes an
        # arrival that no fixation has seen yet).
        at_target = self._commanded and not self._busy(t) and not state.moving
        self.arm.send(ArmCommand(t, where, closed, self.supervisor.max_speed_cm_s))
        self._close_refusals()
        self._commanded = True
        self._gripper_closed = closed
        cmd = IssuedCommand(t, "gripper", None, closed)
        self._last_command = cmd
        self._log(
            ControlEvent(
                t, "gripper", f"{'close' if closed else 'open'} ({wink.eye} wink, {wink.duration_s:.2f} s)"
            )
        )
        if closed and self.drift is not None:
            self._learn_from_grasp(wink, at_target)
        return cmd

    # -- drift correction -------------------------------------------------------------------
    def _track(self, sample: BinocularSample, gaze: GazePoint | None) -> None:
        """Keep the sample with the arm's state; try a pursuit window while the arm moves."""
        assert self.drift is not None
        state = self.arm.state()
        tracked = TrackedSample(sample.t_s, sample, gaze, state.ee_xyz_cm, state.moving)
        self._tracked.append(tracked)
        if not state.moving or self._goal_cm is None:
            self._pursuit.clear()
            return
        self._pursuit.append(tracked)
        if self._pursuit[-1].t_s - self._pursuit[0].t_s >= self.drift.params.pursuit_window_s:
            window, self._pursuit = self._pursuit, []
            # A window whose eye stayed on the object asked for is not pursuit: skipped without
            # a log line (every move would log one).
            self._drift_result(self.drift.from_pursuit(window, sample.t_s), log_skip=False)

    def _learn_from_grasp(self, wink: Wink, at_target: bool) -> None:
        assert self.drift is not None
        p = self.drift.params
        if not at_target:
            self._drift_result(
                DriftSkipped(wink.t_end_s, "grasp", "arm_moving", "the arm had not arrived at its target"), True
            )
            return
        end = wink.t_start_s - p.lid_margin_s
        window = [s for s in self._tracked if end - p.window_s <= s.t_s <= end]
        self._drift_result(self.drift.from_grasp(window, wink.t_end_s), log_skip=True)

    def _drift_result(self, result: DriftUpdate | DriftSkipped, log_skip: bool) -> None:
        what = "a confirmed grasp" if result.source == "grasp" else "pursuit of the gripper"
        if isinstance(result, DriftSkipped):
            if log_skip:
                self._log(ControlEvent(result.t_s, "drift", f"not learnt from {what}: {result.reason}"))
            else:
                log.debug("drift not learnt from %s: %s", what, result.reason)
            return
        assert self.drift is not None
        dx, dy = result.offset_px
        bound = "; at its bound" if result.bounded else ""
        self._log(
            ControlEvent(
                result.t_s,
                "drift",
                f"pupil shift ({dx:+.1f}, {dy:+.1f}) px, {self.drift.correction_cm():.1f} cm at the gaze point, "
                f"from {what} (error {result.error_before_cm:.1f} -> {result.error_after_cm:.1f} cm){bound}",
            )
        )

    # -- control rate ---------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """Watchdog: stop the arm when valid gaze has gone stale."""
        with self._lock:
            if not self._watchdog_tripped and self.supervisor.gaze_stale(now_s):
                self._watchdog_tripped = True
                if not self.arm.state().stopped:
                    self.arm.stop()
                    self._held_by_watchdog = True
                self._goal_cm = None
                self._target = None  # halted short of it: fixating it again must re-command
                self._log(
                    ControlEvent(
                        now_s,
                        "watchdog",
                        f"no valid gaze for {self.supervisor.watchdog_s:.1f} s: arm stopped",
                    )
                )

    def snapshot(self) -> CursorSnapshot:
        with self._lock:
            phase: CursorPhase = (
                "waiting" if not self._commanded else "moving" if self._goal_cm is not None else "at_target"
            )
            return CursorSnapshot(
                gaze=self._gaze,
                fixation_progress=self.dwell.progress,
                last_command=self._last_command,
                last_refusal=self._last_refusal,
                refusal_count=self._refusals.count if self._refusals is not None else 0,
                events=tuple(self._events),
                busy=self._goal_cm is not None,
                phase=phase,
                drift=self.drift.state() if self.drift is not None else drift_off(self._drift_off_note),
            )

    # -- helpers ------------------------------------------------------------------------
    def _fixation_sd(self, point: GazePoint, since_s: float) -> Vec3:
        """The fixation's uncertainty: the GP's predictive sd and the scatter of the per-sample
        estimates during the fixation (at most its last second), added in quadrature. The GP's
        sd says how well the calibration covers the point; the scatter says how much this
        fixation's estimate actually wanders (noise, drift, vergence settling)."""
        recent = [g for g in self._recent if g.t_s >= since_s]
        if len(recent) < 3:
            return point.sd_cm
        n = len(recent)
        out = []
        for axis in range(3):
            values = [g.xyz_cm[axis] for g in recent]
            mean = sum(values) / n
            scatter2 = sum((v - mean) ** 2 for v in values) / (n - 1)
            out.append(math.sqrt(point.sd_cm[axis] ** 2 + scatter2))
        return Vec3(*out)

    def _onto_volume(self, point: GazePoint) -> GazePoint:
        """An estimate just outside the work volume whose own uncertainty reaches into it is taken
        at the volume's nearest point. Objects rest on the table, at the volume's floor, and the
        estimate's depth error puts their fixations a few millimetres below it as often as above:
        the nearest inside point is then a place the participant may well have looked at. One
        whose uncertainty does not reach the volume, or is above the sd gate, is left as it is
        and refused."""
        volume = self.supervisor.volume
        if volume.contains(point.xyz_cm) or not all(math.isfinite(v) for v in point.xyz_cm):
            return point
        if not point.sd_norm_cm <= self.supervisor.max_sd_cm:
            return point  # too uncertain to be moved anywhere: refused as outside, as it is
        nearest = volume.clamp(point.xyz_cm)
        if within_uncertainty(
            point.xyz_cm, point.sd_cm, nearest, Vec3(0.0, 0.0, 0.0), self.same_target_radius
        ):
            return GazePoint(point.t_s, nearest, point.sd_cm)
        return point

    def _is_current_target(self, point: GazePoint) -> bool:
        """Whether ``point`` is the last target (on the way there or arrived), or where the arm is,
        within the GP's uncertainty (the sds add: both are estimates) or ``min_move_cm``."""
        arm_xyz = self.arm.state().ee_xyz_cm
        refs = [(arm_xyz, Vec3(0.0, 0.0, 0.0))]  # the arm's position is measured, not estimated
        if self._target is not None:
            refs.append((self._target.xyz_cm, self._target.sd_cm))
        return any(
            point.xyz_cm.distance_to(where) < self.min_move_cm
            or within_uncertainty(point.xyz_cm, point.sd_cm, where, sd, self.same_target_radius)
            for where, sd in refs
        )

    def _may_command(self, t_s: float) -> bool:
        """Whether the arm takes commands now. Its latch is cleared here only when it was this
        cursor's watchdog that set it: the participant's qualifying fixation is the deliberate
        resume. Any other stop (its driver, an emergency stop) waits for a person."""
        if not self.arm.state().stopped:
            self._held_by_watchdog = False
            return True
        if self._held_by_watchdog:
            self.arm.resume()
            self._held_by_watchdog = False
            self._log(
                ControlEvent(
                    t_s, "resumed", "gaze is back and a target was fixated: the watchdog's hold is released"
                )
            )
            return True
        self._refuse(
            t_s,
            Refused(
                "arm_stopped",
                "the arm is stopped by its driver or a stop button: check it, reset the stop, then start live control again",
            ),
        )
        return False

    def _busy(self, t_s: float) -> bool:
        """Whether the arm is still on its way to the last goal (clears the goal on arrival)."""
        if self._goal_cm is None:
            return False
        state = self.arm.state()
        if state.stopped:
            # Stopped (emergency stop, watchdog): the old goal is void; what comes next is judged afresh.
            self._goal_cm = None
            self._target = None
            return False
        if not state.moving and state.ee_xyz_cm.distance_to(self._goal_cm) <= self.arrival_tolerance_cm:
            self._log(ControlEvent(t_s, "arrived", "at the gaze target"))
            self._goal_cm = None
            return False
        if t_s > self._goal_deadline_s:
            # Blocked (the fixated object itself, an obstacle, a joint limit): give the participant
            # their control back. The target stays the current one: fixating it again would only
            # push the arm into the same block, so only a new target moves it.
            short_cm = state.ee_xyz_cm.distance_to(self._goal_cm)
            self._log(
                ControlEvent(
                    t_s,
                    "arrived",
                    f"stopped {short_cm:.1f} cm short of the target (blocked, e.g. by the object itself); "
                    "look at a new target to move again",
                )
            )
            self._goal_cm = None
            return False
        return True

    def _refuse(self, t_s: float, refused: Refused) -> None:
        """Log the first refusal by a rule; count the repeats until another rule refuses or a
        command goes out, then log how many there were."""
        event = ControlEvent(t_s, "refused", refused.reason)
        self._last_refusal = event
        run = self._refusals
        if run is not None and run.code == refused.code:
            run.count += 1
            run.last_t_s = t_s
            return
        self._close_refusals()
        self._refusals = _RefusalRun(refused.code, t_s, t_s)
        self._log(event)

    def _close_refusals(self) -> None:
        run, self._refusals = self._refusals, None
        if run is not None and run.count > 1:
            self._log(
                ControlEvent(
                    run.last_t_s,
                    "refused",
                    f"refused {run.count - 1} more time{'s' if run.count > 2 else ''} for the same reason "
                    f"from {run.first_t_s:.1f} s to {run.last_t_s:.1f} s",
                )
            )

    def _log(self, event: ControlEvent) -> None:
        self._events.append(event)
        log.info("%s: %s", event.kind, event.detail)
        for on_event in self.event_listeners:
            on_event(event)
