"""Moves near the table approach from above: a planner and the arm wrapper that executes it.

An arm device moves its end point in a straight line to each set-point. From one object on the
table to the next that line runs at table height, and the open gripper, the wrist and the
forearm sweep everything between (issue 13: the green can ended up off the table, the red
cube pushed out of the work volume). ``plan_approach`` turns one move into waypoints that
keep the arm above the objects:

1. where the arm is below the travel height, straight up to it first;
2. over at the travel height (or higher) to above the target;
3. straight down, the last ``slow_zone_cm`` at ``slow_speed_cm_s``: the gripper meets an
   object gently, and a target a little off (the gaze estimate's error) does not strike it.

A target at or above the travel height gets step 1 only, then a straight line; a move that
stays within ``lateral_tolerance_cm`` horizontally (a lift, a descent, a small correction)
goes straight, at the slow speed near the table. No waypoint is faster than the command's
speed limit, and every waypoint is inside the work volume.

The planner is pure (no devices, no time). ``ApproachArm`` wraps any ``ArmDevice`` (simulated
or a real driver) for whoever sends moves -- the live gaze cursor -- and sends the waypoints
one after the other from the control loop (``tick``). It drops what is left of a plan on every
stop: on ``stop``, an emergency stop, an arm that reports itself stopped, a waypoint the
supervisor refuses, or a waypoint not reached in time. Nothing is sent after a stop but the next
command. Calibration does not use it: its trajectory must sweep the (cleared) work volume.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass

from backend.control.intents import MoveTo
from backend.control.safety import Approved, SafetySupervisor
from backend.devices import ArmDevice
from backend.types import ArmCommand, ArmState, DeviceStatus, Vec3, WorkVolume

log = logging.getLogger(__name__)

# Height of the end point above the table top (z = 0) while it travels between targets [cm]:
# the default scene's tallest object is 5 cm, the fingertips hang up to ~2 cm below the end
# point when the gripper pitches down, and a held object hangs below the fingers.
TRAVEL_HEIGHT_CM = 12.0
# The last centimetres of a descent, at the slow speed [cm, cm/s].
SLOW_ZONE_CM = 4.0
SLOW_SPEED_CM_S = 3.0
# A move within this horizontal distance goes straight: it sweeps nothing sideways [cm].
LATERAL_TOLERANCE_CM = 1.0
# The next waypoint is sent once the measured end point is this close to the current one [cm].
WAYPOINT_TOLERANCE_CM = 0.5
# A waypoint not reached within its straight-line time plus this is given up (blocked) [s].
WAYPOINT_GRACE_S = 2.0
# Allowance per waypoint for accelerating and braking, in the planned duration [s].
CORNER_ALLOWANCE_S = 0.3


@dataclass(frozen=True, slots=True)
class Waypoint:
    """One straight segment's end and the speed limit on the way there."""

    xyz_cm: Vec3
    max_speed_cm_s: float


def _horizontal_cm(a: Vec3, b: Vec3) -> float:
    return math.hypot(a.x - b.x, a.y - b.y)


def plan_approach(
    start_cm: Vec3,
    goal_cm: Vec3,
    volume: WorkVolume,
    max_speed_cm_s: float,
    *,
    travel_height_cm: float = TRAVEL_HEIGHT_CM,
    slow_zone_cm: float = SLOW_ZONE_CM,
    slow_speed_cm_s: float = SLOW_SPEED_CM_S,
    lateral_tolerance_cm: float = LATERAL_TOLERANCE_CM,
) -> tuple[Waypoint, ...]:
    """The waypoints of a move from ``start_cm`` to ``goal_cm``; the last one is the goal.

    Everything is clamped into ``volume`` (the goal too: the supervisor has already refused
    goals outside it). ``ValueError`` for a speed that is not a positive number.
    """
    if not (math.isfinite(max_speed_cm_s) and max_speed_cm_s > 0):
        raise ValueError(f"max_speed_cm_s must be a positive number, got {max_speed_cm_s}")
    fast = max_speed_cm_s
    slow = min(fast, slow_speed_cm_s)
    goal = volume.clamp(goal_cm)
    start = Vec3(*start_cm)
    travel_z = min(max(travel_height_cm, volume.min_cm.z), volume.max_cm.z)
    out: list[Waypoint] = []

    def add(x: float, y: float, z: float, speed: float) -> None:
        p = volume.clamp((x, y, z))
        last = out[-1].xyz_cm if out else start
        if p.distance_to(last) > 1e-6:
            out.append(Waypoint(p, speed))

    def descend(from_z: float) -> None:
        # Straight down to the goal, the last slow_zone_cm slowly (all of it slowly when short).
        slow_from = goal.z + slow_zone_cm
        if from_z > slow_from:
            add(goal.x, goal.y, slow_from, fast)
        add(goal.x, goal.y, goal.z, slow)

    if _horizontal_cm(start, goal) <= lateral_tolerance_cm:
        if goal.z < start.z and goal.z < travel_z:
            descend(start.z)
        else:
            add(goal.x, goal.y, goal.z, slow if max(start.z, goal.z) < travel_z else fast)
    else:
        if start.z < travel_z:
            add(start.x, start.y, travel_z, fast)
        if goal.z >= travel_z:
            add(goal.x, goal.y, goal.z, fast)
        else:
            # From above the travel height the line down to it stays above it too.
            add(goal.x, goal.y, travel_z, fast)
            descend(travel_z)
    if not out or out[-1].xyz_cm != goal:
        out.append(Waypoint(goal, slow if goal.z < travel_z else fast))
    return tuple(out)


def planned_duration_s(start_cm: Vec3, waypoints: tuple[Waypoint, ...]) -> float:
    """How long the waypoints take at their speed limits, with an allowance per waypoint [s]."""
    total = 0.0
    last = Vec3(*start_cm)
    for w in waypoints:
        total += last.distance_to(w.xyz_cm) / w.max_speed_cm_s + CORNER_ALLOWANCE_S
        last = w.xyz_cm
    return total


class ApproachArm:
    """An ``ArmDevice`` whose moves follow ``plan_approach``; everything else passes through.

    ``send`` plans from where the arm is now and sends the first waypoint; ``tick`` (the control
    loop, or ``step_sim``) sends each next one when the arm has reached the current one.
    ``state().moving`` stays True while waypoints are left. ``planned_travel_s`` is the
    duration of the last plan (the gaze cursor's deadline for arriving).
    """

    def __init__(self, arm: ArmDevice, supervisor: SafetySupervisor) -> None:
        self.inner = arm
        self.supervisor = supervisor
        self.volume: WorkVolume = supervisor.volume
        self.planned_travel_s: float | None = None
        self._lock = threading.RLock()
        self._pending: deque[Waypoint] = deque()
        self._current: Waypoint | None = None
        self._deadline_s = math.inf
        self._stops_at_plan = supervisor.stop_count

    # -- the ArmDevice interface, passed through --------------------------------------------
    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def reach_volume(self) -> WorkVolume:
        return self.inner.reach_volume

    @property
    def max_speed_cm_s(self) -> float:
        return self.inner.max_speed_cm_s

    @property
    def has_gripper(self) -> bool:
        return self.inner.has_gripper

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def status(self) -> DeviceStatus:
        return self.inner.status()

    def home_xyz_cm(self) -> Vec3:
        return self.inner.home_xyz_cm()

    def stop(self) -> None:
        self._drop()
        self.inner.stop()

    def resume(self) -> None:
        self._drop()
        self.inner.resume()

    def state(self) -> ArmState:
        s = self.inner.state()
        if self._pending and not s.moving:
            return ArmState(
                s.t_s, s.joint_pos_rad, s.ee_xyz_cm, s.gripper, True, s.stopped, s.timing_uncertainty_s
            )
        return s

    # -- moves --------------------------------------------------------------------------------
    def send(self, cmd: ArmCommand) -> ArmCommand:
        with self._lock:
            self._drop()
            now = self.inner.state()
            speed = min(max(cmd.max_speed_cm_s, 0.0), self.inner.max_speed_cm_s)
            if speed <= 0.0:
                return self.inner.send(cmd)
            plan = plan_approach(now.ee_xyz_cm, cmd.xyz_cm, self.volume, speed)
            self.planned_travel_s = planned_duration_s(now.ee_xyz_cm, plan)
            first = plan[0]
            sent = self.inner.send(
                ArmCommand(cmd.t_s, first.xyz_cm, cmd.gripper_closed, first.max_speed_cm_s)
            )
            if sent.max_speed_cm_s <= 0.0:
                return sent  # the device refused to move (stopped): nothing more is sent
            self._current = first
            self._deadline_s = cmd.t_s + planned_duration_s(now.ee_xyz_cm, plan[:1]) + WAYPOINT_GRACE_S
            self._pending.extend(plan[1:])
            self._stops_at_plan = self.supervisor.stop_count
            goal = self.inner.reach_volume.clamp(plan[-1].xyz_cm)
            return ArmCommand(sent.t_s, goal, cmd.gripper_closed, speed)

    def tick(self, now_s: float) -> None:
        """Send the next waypoint when the arm is at the current one; give the plan up on any stop."""
        with self._lock:
            if self._current is None:
                return
            if self.supervisor.estopped or self.supervisor.stop_count != self._stops_at_plan:
                self._drop()
                return
            state = self.inner.state()
            if state.stopped:
                self._drop()
                return
            current = self._current
            if state.ee_xyz_cm.distance_to(current.xyz_cm) > WAYPOINT_TOLERANCE_CM:
                if now_s > self._deadline_s:
                    log.info(
                        "approach: waypoint %s not reached in time; the rest of the move is given up",
                        current.xyz_cm,
                    )
                    self._drop()
                return
            if not self._pending:
                self._current = None
                return
            nxt = self._pending.popleft()
            verdict = self.supervisor.check_move(MoveTo(now_s, nxt.xyz_cm, None))
            if not isinstance(verdict, Approved):
                log.info("approach: waypoint refused (%s); the rest of the move is given up", verdict.reason)
                self._drop()
                return
            speed = min(nxt.max_speed_cm_s, verdict.max_speed_cm_s)
            self.inner.send(ArmCommand(now_s, nxt.xyz_cm, None, speed))
            self._current = nxt
            self._deadline_s = now_s + planned_duration_s(state.ee_xyz_cm, (nxt,)) + WAYPOINT_GRACE_S

    @property
    def pending(self) -> tuple[Waypoint, ...]:
        """The waypoints not sent yet (empty when the move is done or given up)."""
        with self._lock:
            return tuple(self._pending)

    def _drop(self) -> None:
        with self._lock:
            self._pending.clear()
            self._current = None
            self._deadline_s = math.inf
