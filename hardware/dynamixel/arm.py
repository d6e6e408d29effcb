"""A Dynamixel X-series arm of the WidowX 250 class (Trossen/Interbotix) on a U2D2, as an ArmDevice.

Catalogue key ``dynamixel-arm`` (``hardware.catalogue``): ``Options``, ``create(options, clock)``.

What it does, in the terms of ``backend.devices.ArmDevice`` and the simulated twin
``sim.devices.SimArm``:

- ``send`` never blocks: it clamps the set-point to ``reach_volume`` and the speed to
  ``max_speed_cm_s`` and hands it to the control thread; it returns the command so clamped.
- The control thread runs at ``control_hz``. Each tick it moves a Cartesian set-point along the
  straight line to the goal (trapezoidal: ``accel_cm_s2``, at most the commanded speed less a
  margin for the servos' tracking lag), turns it into joint angles with the analytic IK of
  ``hardware.dynamixel.kinematics`` (slowed where a joint would exceed ``max_joint_speed_rad_s``),
  and writes every servo's Profile Velocity and Goal Position (112..119) in one Sync Write
  (e-Manual "Sync Write"): each joint gets the speed that brings it to its new goal as the next
  one comes, so it moves continuously. Then it reads Realtime Tick .. Present Position (120..135)
  of every servo in one Sync Read (e-Manual "Sync Read").
- ``state()`` is that feedback: joint angles, the FK end point, ``timing_uncertainty_s`` the
  request-to-reply time of the Sync Read. ``t_s``: the status packets are stamped on arrival;
  the servos also send their own clock (Realtime Tick), which ``ClockAligner`` maps onto the
  host clock under the arrivals, so the stamp is when the servo sampled, without the host's
  scheduling jitter (offset and drift in ``status().extra``). Encoder ticks (0.088 deg) are
  about as far as the end point moves in a control period, so each state is the mean of the last
  ``feedback_mean_samples`` samples, stamped at the mean of their times (``WindowMean``);
  ``state()`` waits up to 2.5 control periods for a sample newer than the last one it returned.
- The shoulder and elbow "shadow" servos (IDs 3 and 5 on a wx250) follow their masters on the
  servo itself (Interbotix sets their Secondary ID, XM430 e-Manual "Secondary(Shadow) ID (12)":
  a servo acts on the instructions sent to its Secondary ID without answering them), so they are
  not commanded; at open they are pinged and their Secondary ID is checked, and their Hardware
  Error Status is watched with the others'.
- ``stop()`` (any thread) latches: the joints are held at the last goal sent (written at once
  from the caller's thread) until ``resume()``.
- Link loss (U2D2 unplugged) latches the stop; health DEGRADED while the link reconnects. When it
  is back the driver re-reads the servos, holds them where they are and stays stopped until
  ``resume()``.
- Servo hardware errors (XM430 e-Manual "Hardware Error Status (70)": overload, overheating,
  input voltage, electrical shock, encoder) are read whenever a status packet carries the Alert
  bit (e-Manual Protocol 2.0 "Status Packet" > "Error", bit 7) and every ``error_poll_s``; any of
  them latches the stop and shows as health FAULT with what to do. ``reboot_faulted()`` clears it.

``close()`` leaves the servos' torque on, holding the arm: turning it off would drop the arm.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

from pydantic import BaseModel, Field

from backend.clock import Clock, MonotonicClock
from backend.errors import DeviceError
from backend.types import (
    DEFAULT_WORK_VOLUME,
    ArmCommand,
    ArmState,
    DeviceHealth,
    DeviceStatus,
    GripperState,
    Vec3,
    WorkVolume,
)
from hardware.clock_sync import ClockAligner
from hardware.dynamixel import kinematics as kin
from hardware.dynamixel import protocol2 as p2
from hardware.dynamixel.bus import DynamixelBus, DynamixelTimeout, Reply
from hardware.dynamixel.protocol2 import XTable

log = logging.getLogger(__name__)

_DEG = math.pi / 180.0
# The set-point travels at no more than this fraction of the commanded speed: margin for the
# servos' lag and for the jitter of arrival stamps (the simulated arm keeps 0.95 and a governor).
SETPOINT_SPEED_FRACTION = 0.9
# Joint steps are kept under this fraction of the servos' Profile Velocity, so each servo reaches
# every goal within its tick and the end point stays on the straight line.
JOINT_SPEED_FRACTION = 0.9
# Offsets in the feedback block (Realtime Tick 120 .. Present Position 135).
_TICK_AT = XTable.REALTIME_TICK.address - p2.FEEDBACK_START
_MOVING_AT = XTable.MOVING.address - p2.FEEDBACK_START
_POSITION_AT = XTable.PRESENT_POSITION.address - p2.FEEDBACK_START
# A device-clock stamp further than this before the request left is not believed (the servo
# rebooted and its Realtime Tick restarted): the aligner starts over.
_CLOCK_SANITY_S = 0.05
# A gripper within this of its target has arrived [rad]; one that is not, within this long of
# the command, has not started yet [s].
GRIPPER_AT_RAD = 0.05
GRIPPER_START_S = 0.25
# Failed feedback reads in a row before the status says the servos are not answering.
STALE_AFTER = 5


_MIN_CM: tuple[float, float, float] = (
    DEFAULT_WORK_VOLUME.min_cm.x,
    DEFAULT_WORK_VOLUME.min_cm.y,
    DEFAULT_WORK_VOLUME.min_cm.z,
)
_MAX_CM: tuple[float, float, float] = (
    DEFAULT_WORK_VOLUME.max_cm.x,
    DEFAULT_WORK_VOLUME.max_cm.y,
    DEFAULT_WORK_VOLUME.max_cm.z,
)


class Options(BaseModel):
    """Settings of a WidowX-250-class Dynamixel arm (defaults: Interbotix wx250 on a U2D2)."""

    port: str = Field("", description="Serial port of the U2D2 (e.g. /dev/ttyUSB0 or /dev/ttyDXL).")
    baudrate: int = Field(
        1_000_000, description="Bus baud rate; Interbotix arms ship at 1 Mbps (servo Baud Rate 3)."
    )
    waist_id: int = Field(1, ge=0, le=252, description="Dynamixel ID of the waist servo.")
    shoulder_id: int = Field(
        2, ge=0, le=252, description="ID of the shoulder servo (the master of the pair)."
    )
    shoulder_shadow_id: int | None = Field(
        3,
        ge=0,
        le=252,
        description="ID of the shoulder's shadow servo (follows its master), or empty if none.",
    )
    elbow_id: int = Field(4, ge=0, le=252, description="ID of the elbow servo (the master of the pair).")
    elbow_shadow_id: int | None = Field(
        5, ge=0, le=252, description="ID of the elbow's shadow servo, or empty if none."
    )
    wrist_angle_id: int = Field(6, ge=0, le=252, description="ID of the wrist-angle servo.")
    wrist_rotate_id: int = Field(7, ge=0, le=252, description="ID of the wrist-rotate servo.")
    gripper_id: int | None = Field(
        8, ge=0, le=252, description="ID of the gripper servo, or empty for no gripper."
    )
    # Geometry (Interbotix wx250.urdf.xacro, see hardware/dynamixel/kinematics.py).
    shoulder_height_cm: float = Field(
        11.065, gt=0, description="Shoulder axis above the table [cm] (wx250: 7.2 + 3.865)."
    )
    upper_arm_forward_cm: float = Field(
        4.975, description="Elbow axis forward of the shoulder axis at shoulder 0 [cm]."
    )
    upper_arm_up_cm: float = Field(
        25.0, gt=0, description="Elbow axis above the shoulder axis at shoulder 0 [cm]."
    )
    forearm_cm: float = Field(25.0, gt=0, description="Elbow axis to wrist-angle axis [cm].")
    wrist_to_end_cm: float = Field(
        15.8575,
        gt=0,
        description="Wrist-angle axis to the gripper centre [cm] (wx250: 6.5 + 4.3 + 2.3 + 2.7575).",
    )
    joint_lower_deg: tuple[float, float, float, float, float] = Field(
        (-180.0, -108.0, -108.0, -100.0, -180.0),
        description="Lower joint limits [deg], waist, shoulder, elbow, wrist angle, wrist rotate (Trossen wx250 spec).",
    )
    joint_upper_deg: tuple[float, float, float, float, float] = Field(
        (180.0, 114.0, 93.0, 123.0, 180.0),
        description="Upper joint limits [deg], same order (Trossen wx250 spec).",
    )
    reach_min_cm: tuple[float, float, float] = Field(
        _MIN_CM, description="Reach volume, lower corner [cm, world frame]."
    )
    reach_max_cm: tuple[float, float, float] = Field(
        _MAX_CM, description="Reach volume, upper corner [cm, world frame]."
    )
    home_cm: tuple[float, float, float] = Field((0.0, 22.0, 20.0), description="Safe resting end point [cm].")
    max_speed_cm_s: float = Field(20.0, gt=0, description="The arm's own end-point speed limit [cm/s].")
    accel_cm_s2: float = Field(100.0, gt=0, description="Set-point acceleration and braking [cm/s^2].")
    control_hz: float = Field(
        100.0, ge=10, le=500, description="Control rate: Sync Write + Sync Read per tick [Hz]."
    )
    max_joint_speed_rad_s: float = Field(
        math.pi,
        gt=0,
        description="Servo Profile Velocity [rad/s]; Interbotix's Velocity_Limit 131 x 0.229 rev/min = pi rad/s.",
    )
    gripper_open_rad: float = Field(
        1.2,
        description="Gripper servo angle when open [rad] (finger travel 37 mm on the wx250 horn linkage ~ 1.29).",
    )
    gripper_closed_rad: float = Field(
        -0.35, description="Gripper servo angle when closed [rad] (finger travel 15 mm ~ -0.39)."
    )
    timeout_ms: float = Field(20.0, gt=0, description="Base timeout of one request/response [ms].")
    retries: int = Field(1, ge=0, le=5, description="Retries of a read without answer.")
    return_delay_us: float = Field(
        0.0, ge=0, description="Servos' Return Delay Time [us] (address 9, 2 us/unit; Interbotix sets 0)."
    )
    feedback_mean_samples: int = Field(
        8,
        ge=1,
        le=50,
        description="Feedback samples averaged into each reported state (encoder ticks are 0.07 cm at reach).",
    )
    error_poll_s: float = Field(0.5, gt=0, description="How often Hardware Error Status is read anyway [s].")
    reconnect_interval_s: float = Field(0.5, gt=0, description="Retry interval after the link was lost [s].")


def create(options: Options, clock: Clock) -> DynamixelArm:
    return DynamixelArm(options, clock)


@dataclass(frozen=True, slots=True)
class _Feedback:
    t_s: float
    q: tuple[float, ...]  # waist .. wrist rotate
    gripper_rad: float | None
    arm_moving: bool
    gripper_moving: bool
    rtt_s: float
    device_tick_ms: int  # the waist servo's Realtime Tick when it sampled
    raw_q: tuple[float, ...] = ()  # this sample's encoder readings (``q`` is the window mean)
    raw_t_s: float = -math.inf  # this sample's own time (``t_s`` is the window mean's)


class DynamixelArm:
    kind = "arm (Dynamixel Protocol 2.0)"

    def __init__(self, options: Options, clock: Clock | None = None) -> None:
        self.options = o = options
        self._clock = clock or MonotonicClock()
        self.name = f"dynamixel-arm ({o.port or 'no port'})"
        self.reach_volume = WorkVolume(Vec3(*o.reach_min_cm), Vec3(*o.reach_max_cm))
        if not all(
            lo < hi for lo, hi in zip(self.reach_volume.min_cm, self.reach_volume.max_cm, strict=True)
        ):
            raise DeviceError(f"{self.name}: the reach volume's lower corner must be below its upper corner")
        self.max_speed_cm_s = o.max_speed_cm_s
        self.has_gripper = o.gripper_id is not None
        self.geometry = kin.ArmGeometry(
            o.shoulder_height_cm,
            o.upper_arm_forward_cm,
            o.upper_arm_up_cm,
            o.forearm_cm,
            o.wrist_to_end_cm,
            tuple(v * _DEG for v in o.joint_lower_deg),  # type: ignore[arg-type]
            tuple(v * _DEG for v in o.joint_upper_deg),  # type: ignore[arg-type]
        )
        self.rule = kin.PitchRule()
        self.arm_ids = (o.waist_id, o.shoulder_id, o.elbow_id, o.wrist_angle_id, o.wrist_rotate_id)
        self.shadow_ids = tuple(i for i in (o.shoulder_shadow_id, o.elbow_shadow_id) if i is not None)
        self.commanded_ids = self.arm_ids + ((o.gripper_id,) if o.gripper_id is not None else ())
        self.all_ids = self.commanded_ids + self.shadow_ids
        if len(set(self.all_ids)) != len(self.all_ids):
            raise DeviceError(
                f"{self.name}: two joints share a Dynamixel ID ({self.all_ids}); every servo needs its own"
            )
        self._period_s = 1.0 / o.control_hz
        self._lock = threading.RLock()
        self._cmd_lock = threading.Lock()  # held from computing goals to writing them
        self._fb_cond = threading.Condition(self._lock)
        self._bus: DynamixelBus | None = None
        self._thread: threading.Thread | None = None
        self._quit = threading.Event()
        self._opened = False
        # commanded state
        self._stopped = False
        self._goal: Vec3 | None = None
        self._sp: Vec3 | None = None
        self._speed_cm_s = 0.0
        self._limit_cm_s = 0.0
        self._q_cmd: tuple[float, ...] | None = None
        self._hold_q: tuple[float, ...] | None = None
        self._gripper_closed: bool | None = None
        self._gripper_cmd_rad: float | None = None
        self._gripper_cmd_at = -math.inf
        self._last_pv: dict[int, int] = {}
        self._mean = WindowMean(o.feedback_mean_samples)
        self._unreachable = False
        # feedback and health
        self._fb: _Feedback | None = None
        self._last_returned_t = -math.inf
        self._arrivals: deque[float] = deque(maxlen=400)
        self._failed_reads = 0
        self._consecutive_failures = 0
        self._link_lost_at: float | None = None
        self._lost_reason = ""
        self._reconnected_stop = False
        self._needs_init = False
        self._hw_errors: dict[int, int] = {}
        self._last_error_poll = -math.inf
        self._error_poll_due = False
        self._last_error = ""
        self._aligner = ClockAligner(window=1000, min_pairs=20, refit_every=50)
        self._tick_last: int | None = None
        self._tick_base = 0
        self._last_device_s: float | None = None
        # Per control tick, for the benchmark: (tick start, Sync Write handed to the port, write
        # returned), host clock.
        self.trace: deque[tuple[float, float, float]] | None = None

    # -- lifecycle -----------------------------------------------------------------------------------
    def open(self) -> None:
        if self._opened:
            return
        o = self.options
        bus = DynamixelBus(
            o.port,
            baudrate=o.baudrate,
            clock=self._clock,
            name=self.name,
            timeout_s=o.timeout_ms / 1000.0,
            retries=o.retries,
            return_delay_s=o.return_delay_us * 1e-6,
            on_connect=self._on_connect,
            on_lost=self._on_lost,
            reconnect_interval_s=o.reconnect_interval_s,
        )
        bus.open()
        self._bus = bus
        try:
            self._init_servos(bus, first=True)
        except DeviceError:
            bus.close()
            self._bus = None
            raise
        self._needs_init = False
        self._opened = True
        self._quit.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-control", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._quit.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        if self._bus is not None:
            self._bus.close()
        self._bus = None
        with self._lock:
            self._opened = False
            self._fb = None
            self._link_lost_at = None
            self._fb_cond.notify_all()

    # -- servo setup -----------------------------------------------------------------------------------
    def _init_servos(self, bus: DynamixelBus, *, first: bool) -> None:
        """Ping every servo, check it is in a position mode, set its profile, hold it where it is
        and enable its torque. On a reconnect it also keeps the stop latched."""
        o = self.options
        joints = dict(zip(self.arm_ids, kin.JOINT_NAMES, strict=True))
        for dxl_id in self.all_ids:
            try:
                model, _fw = bus.ping(dxl_id)
            except DynamixelTimeout as exc:
                raise DeviceError(
                    f"{self.name}: servo ID {dxl_id} ({self._joint_name(dxl_id)}) does not answer on {o.port} at "
                    f"{o.baudrate} baud. Check that the arm's 12 V supply is on, the servo cable to the U2D2, and "
                    "the IDs and baud rate in the driver settings."
                ) from exc
            log.debug("%s: ID %d is a %s", self.name, dxl_id, p2.MODEL_NAMES.get(model, f"model {model}"))
        for shadow, master in self._shadows():
            secondary = bus.read(shadow, XTable.SECONDARY_ID)
            if secondary != master:
                raise DeviceError(
                    f"{self.name}: the {self._joint_name(shadow)} servo (ID {shadow}) does not follow ID {master} "
                    f"(its Secondary ID is {secondary}); commanding its master alone would make the two fight. "
                    f"Set its Secondary ID (address 12) to {master} with Dynamixel Wizard or the Interbotix motor "
                    "config, or clear the shadow's ID in the driver settings if the arm has none."
                )
        pv = p2.rad_s_to_velocity_units(o.max_joint_speed_rad_s)
        for dxl_id in self.commanded_ids:
            mode = bus.read(dxl_id, XTable.OPERATING_MODE)
            if dxl_id == o.gripper_id and mode not in p2.POSITION_MODES:
                # Interbotix runs its grippers in PWM mode; this driver positions them. Operating
                # Mode is EEPROM (writable with torque off only): the gripper holds nothing heavy.
                bus.write(dxl_id, XTable.TORQUE_ENABLE, 0)
                bus.write(dxl_id, XTable.OPERATING_MODE, p2.OperatingMode.POSITION)
            elif dxl_id != o.gripper_id and mode not in p2.POSITION_MODES:
                raise DeviceError(
                    f"{self.name}: servo ID {dxl_id} ({joints.get(dxl_id, '?')}) is in operating mode {mode}, not "
                    "position control. Set it to Position Control (3) or Extended Position (4) with Dynamixel "
                    "Wizard or the Interbotix motor config, then connect again."
                )
        self._read_hardware_errors(bus)
        tr = bus.sync_read(p2.FEEDBACK_START, p2.FEEDBACK_LEN, self.commanded_ids, retries=2)
        fb = self._parse_feedback(tr.replies, tr.round_trip_s)
        for dxl_id in self.commanded_ids:
            if self._hw_errors.get(dxl_id):
                continue
            bus.write(dxl_id, XTable.PROFILE_VELOCITY, pv)
            bus.write(dxl_id, XTable.PROFILE_ACCELERATION, 0)  # the set-point stream ramps itself
        self._reset_clock()
        with self._cmd_lock:
            # Hold where the servos are: Goal Position = Present Position before torque on.
            goals = {i: p2.rad_to_ticks(q) for i, q in zip(self.arm_ids, fb.q, strict=True)}
            if o.gripper_id is not None and fb.gripper_rad is not None:
                goals[o.gripper_id] = p2.rad_to_ticks(fb.gripper_rad)
            goals = {i: t for i, t in goals.items() if not self._hw_errors.get(i)}
            if goals:
                bus.sync_write(XTable.GOAL_POSITION, goals)
            for dxl_id in goals:
                bus.write(dxl_id, XTable.TORQUE_ENABLE, 1)
            with self._lock:
                self._fb = fb
                self._q_cmd = fb.q
                self._hold_q = fb.q
                here = kin.forward(self.geometry, fb.q)
                self._sp = here
                self._goal = here
                self._speed_cm_s = 0.0
                if fb.gripper_rad is not None:
                    self._gripper_cmd_rad = fb.gripper_rad
                if first:
                    self._gripper_closed = None
                else:
                    self._stopped = True  # after a link loss: stay stopped until resume()
                    self._reconnected_stop = True
                    self._link_lost_at = None
                self._fb_cond.notify_all()

    def _shadows(self) -> list[tuple[int, int]]:
        o = self.options
        pairs = [(o.shoulder_shadow_id, o.shoulder_id), (o.elbow_shadow_id, o.elbow_id)]
        return [(s, m) for s, m in pairs if s is not None]

    def _joint_name(self, dxl_id: int) -> str:
        o = self.options
        names = dict(zip(self.arm_ids, kin.JOINT_NAMES, strict=True))
        if o.gripper_id is not None:
            names[o.gripper_id] = "gripper"
        if o.shoulder_shadow_id is not None:
            names[o.shoulder_shadow_id] = "shoulder shadow"
        if o.elbow_shadow_id is not None:
            names[o.elbow_shadow_id] = "elbow shadow"
        return names.get(dxl_id, "?")

    # -- link callbacks (reader thread: never block here) ---------------------------------------------
    def _on_lost(self, reason: str) -> None:
        with self._lock:
            self._stopped = True
            self._link_lost_at = self._clock.now()
            self._lost_reason = reason
            self._fb_cond.notify_all()

    def _on_connect(self) -> None:
        with self._lock:
            self._needs_init = True

    # -- ArmDevice ----------------------------------------------------------------------------------
    def send(self, cmd: ArmCommand) -> ArmCommand:
        if not all(math.isfinite(v) for v in cmd.xyz_cm) or not math.isfinite(cmd.max_speed_cm_s):
            raise ValueError(f"arm set-point {cmd.xyz_cm} at {cmd.max_speed_cm_s} cm/s is not finite")
        xyz = self.reach_volume.clamp(cmd.xyz_cm)
        speed = min(max(cmd.max_speed_cm_s, 0.0), self.max_speed_cm_s)
        with self._lock:
            if self._stopped or not self._opened:
                here = self._fb_xyz()
                return ArmCommand(cmd.t_s, here, None, 0.0)
            self._goal = xyz
            self._limit_cm_s = speed
            self._unreachable = False
            if (
                cmd.gripper_closed is not None
                and self.has_gripper
                and cmd.gripper_closed != self._gripper_closed
            ):
                self._gripper_closed = cmd.gripper_closed
                self._gripper_cmd_at = self._clock.now()
        return ArmCommand(cmd.t_s, xyz, cmd.gripper_closed if self.has_gripper else None, speed)

    def stop(self) -> None:
        with self._lock:
            self._stopped = True
            hold = self._q_cmd or (self._fb.q if self._fb else None)
            self._hold_q = hold
            self._goal = None
        bus = self._bus
        if hold is None or bus is None:
            return
        # Write the hold at once from this thread (the bus serialises it with the control thread).
        try:
            with self._cmd_lock:
                bus.write_only(self._profile_goal_packet(self._goal_ticks(hold), {}, hold=True))
        except DeviceError as exc:  # link down: the latch holds, the servos keep their last goal
            log.warning("%s: stop could not be written now (%s); latched", self.name, exc)

    def resume(self) -> None:
        with self._lock:
            faulted = {i: b for i, b in self._hw_errors.items() if b}
            if faulted:
                raise DeviceError(
                    f"{self.name}: cannot resume while {self._fault_text(faulted)}. Fix the cause, then reboot "
                    "the servo (power-cycle the arm or use Reboot servos) and resume."
                )
            if self._link_lost_at is not None or self._needs_init:
                raise DeviceError(
                    f"{self.name}: cannot resume while the link to the arm is down; reconnect it first."
                )
            self._stopped = False
            self._reconnected_stop = False
            q = self._q_cmd or (self._fb.q if self._fb else None)
            if q is not None:
                here = kin.forward(self.geometry, q)
                self._sp = here
                self._goal = here
            self._speed_cm_s = 0.0

    def state(self) -> ArmState:
        with self._lock:
            # Fresh feedback: wait (at most two control periods) for a sample newer than the last
            # one returned, so that successive states do not share a time stamp (unless the
            # feedback thread is starved that long: then the last stamp is repeated, not invented).
            deadline = time.monotonic() + 2.5 * self._period_s
            while (
                self._fb is not None
                and self._fb.t_s <= self._last_returned_t
                and self._link_lost_at is None
                and self._thread is not None
            ):
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._fb_cond.wait(left)
            fb = self._fb
            if fb is None:
                raise DeviceError(f"{self.name}: no feedback from the arm yet (is it open?)")
            self._last_returned_t = max(self._last_returned_t, fb.t_s)
            moving_sp = (
                not self._stopped
                and self._goal is not None
                and self._sp is not None
                and self._sp.distance_to(self._goal) > 1e-6
            )
            joints = fb.q + ((fb.gripper_rad,) if fb.gripper_rad is not None else ())
            return ArmState(
                fb.t_s,
                joints,
                kin.forward(self.geometry, fb.q),
                self._gripper_state(fb),
                fb.arm_moving or moving_sp,
                self._stopped,
                fb.rtt_s,
            )

    def home_xyz_cm(self) -> Vec3:
        return self.reach_volume.clamp(self.options.home_cm)

    def status(self) -> DeviceStatus:
        with self._lock:
            bus = self._bus
            extra: dict[str, float] = {}
            if bus is not None:
                st = bus.stats
                extra = {
                    "transactions": float(st.transactions),
                    "timeouts": float(st.timeouts),
                    "retries": float(st.retries),
                    "crc_errors": float(st.crc_errors),
                    "failed_reads": float(self._failed_reads),
                    "reconnects": float(bus.link.stats.reconnects),
                }
                if self._fb is not None:
                    extra["round_trip_ms"] = self._fb.rtt_s * 1000.0
                fit = self._aligner.fit
                if fit is not None:
                    extra["clock_offset_s"] = fit.offset_s
                    extra["clock_drift_ppm"] = fit.drift_ppm
                    extra["clock_jitter_ms"] = fit.jitter_s * 1000.0
            faulted = {i: b for i, b in self._hw_errors.items() if b}
            rate = self._rate_hz()
            if not self._opened:
                return DeviceStatus(self.name, self.kind, DeviceHealth.DISCONNECTED, 0.0, "closed", extra)
            if faulted:
                detail = (
                    f"{self._fault_text(faulted)}; the arm is stopped. Remove the cause, then reboot the servo "
                    "(power-cycle the arm, or Reboot servos) and press Resume."
                )
                return DeviceStatus(self.name, self.kind, DeviceHealth.FAULT, rate, detail, extra)
            if self._link_lost_at is not None or self._needs_init:
                detail = (
                    f"link to the U2D2 on {self.options.port} lost ({self._lost_reason or 'no answer'}); the arm is "
                    "stopped and holds its last goal. Check the USB cable and the arm's power; after it reconnects "
                    "press Resume."
                )
                return DeviceStatus(self.name, self.kind, DeviceHealth.DEGRADED, rate, detail, extra)
            if self._consecutive_failures >= STALE_AFTER:
                detail = f"servos not answering ({self._last_error}); check the arm's 12 V supply and the servo cables."
                return DeviceStatus(self.name, self.kind, DeviceHealth.DEGRADED, rate, detail, extra)
            if self._reconnected_stop and self._stopped:
                detail = (
                    "stopped after the link was lost; it is back. Check the arm is clear, then press Resume."
                )
            elif self._stopped:
                detail = "stopped (press Resume to move again)"
            elif self._unreachable:
                detail = "holding: the next set-point on the line is outside what the arm can reach"
            else:
                detail = f"{rate:.0f} Hz feedback, round trip {extra.get('round_trip_ms', 0.0):.1f} ms"
            return DeviceStatus(self.name, self.kind, DeviceHealth.OK, rate, detail, extra)

    def reboot_faulted(self) -> None:
        """Reboot the servos that report a hardware error (e-Manual "Reboot"), then hold them where
        they are; the arm stays stopped until ``resume()``."""
        bus = self._bus
        if bus is None:
            raise DeviceError(f"{self.name}: not open")
        with self._lock:
            faulted = [i for i, b in self._hw_errors.items() if b]
            self._stopped = True
        for dxl_id in faulted:
            bus.reboot(dxl_id)
        time.sleep(0.05)
        with self._lock:
            self._hw_errors.clear()
        self._init_servos(bus, first=False)
        with self._lock:
            self._reconnected_stop = False

    # -- internals ------------------------------------------------------------------------------------
    def _fault_text(self, faulted: dict[int, int]) -> str:
        return "; ".join(
            f"servo ID {i} ({self._joint_name(i)}) reports {p2.describe_hardware_error(b)}"
            for i, b in sorted(faulted.items())
        )

    def _fb_xyz(self) -> Vec3:
        if self._q_cmd is not None and self._stopped:
            return kin.forward(self.geometry, self._q_cmd)
        if self._fb is not None:
            return kin.forward(self.geometry, self._fb.q)
        return self.home_xyz_cm()

    def _rate_hz(self) -> float:
        a = self._arrivals
        if len(a) < 2:
            return 0.0
        now = self._clock.now()
        recent = [t for t in a if now - t <= 2.0]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / (recent[-1] - recent[0]) if recent[-1] > recent[0] else 0.0

    def _gripper_state(self, fb: _Feedback) -> GripperState:
        if not self.has_gripper or fb.gripper_rad is None:
            return GripperState.ABSENT
        if fb.gripper_moving:
            return GripperState.MOVING
        o = self.options
        closed = self._gripper_closed
        if closed is None:
            closed = abs(fb.gripper_rad - o.gripper_closed_rad) < abs(fb.gripper_rad - o.gripper_open_rad)
            return GripperState.CLOSED if closed else GripperState.OPEN
        target = o.gripper_closed_rad if closed else o.gripper_open_rad
        # Just commanded and not there yet: the servo may not have started (its Moving flag is set
        # only once it moves faster than Moving Threshold). Later, a still gripper short of its
        # target has closed on an object.
        if (
            abs(fb.gripper_rad - target) > GRIPPER_AT_RAD
            and fb.raw_t_s < self._gripper_cmd_at + GRIPPER_START_S
        ):
            return GripperState.MOVING
        return GripperState.CLOSED if closed else GripperState.OPEN

    def _profile_goal_packet(self, goals: dict[int, int], speeds: dict[int, float], *, hold: bool) -> bytes:
        """One Sync Write of Profile Velocity (112) and Goal Position (116), 8 bytes a servo.

        Each joint gets the speed of the set-point stream, so that it reaches its new goal as the
        next one comes (XM430 e-Manual "Profile Velocity (112)", velocity-based profile: the
        profile's maximum velocity, 0.229 rev/min per unit, rounded up): the joints move
        continuously instead of dashing to each goal at full speed and waiting. A joint whose
        goal did not change keeps its last profile velocity (it may still be on its way); a hold
        keeps each joint's last profile velocity: it ends the segment it is on and stays there.
        Joints without a set-point speed (the gripper) use the servos' full Profile Velocity."""
        max_units = p2.rad_s_to_velocity_units(self.options.max_joint_speed_rad_s)
        data = {}
        for dxl_id, ticks in goals.items():
            if hold:
                units = self._last_pv.get(dxl_id, max_units)  # finish the last segment, no dash
            elif dxl_id not in speeds:
                units = max_units
            elif speeds[dxl_id] > 0:
                units = min(max_units, p2.rad_s_to_velocity_units(speeds[dxl_id]))
            else:
                units = self._last_pv.get(dxl_id, max_units)
            self._last_pv[dxl_id] = units
            data[dxl_id] = XTable.PROFILE_VELOCITY.encode(units) + XTable.GOAL_POSITION.encode(ticks)
        return p2.sync_write(XTable.PROFILE_VELOCITY.address, 8, data)

    def _goal_ticks(self, q: tuple[float, ...]) -> dict[int, int]:
        goals = {i: p2.rad_to_ticks(v) for i, v in zip(self.arm_ids, q, strict=True)}
        o = self.options
        if o.gripper_id is not None:
            closed = self._gripper_closed
            if closed is None:
                rad = self._gripper_cmd_rad if self._gripper_cmd_rad is not None else o.gripper_open_rad
            else:
                rad = o.gripper_closed_rad if closed else o.gripper_open_rad
            goals[o.gripper_id] = p2.rad_to_ticks(rad)
        return {i: t for i, t in goals.items() if not self._hw_errors.get(i)}

    def _parse_feedback(self, replies: dict[int, Reply], rtt_s: float) -> _Feedback:
        q = []
        t = -math.inf
        arm_moving = False
        alert = False
        for dxl_id in self.arm_ids:
            r = replies[dxl_id]
            st = r.packet
            if len(st.params) < p2.FEEDBACK_LEN:
                raise DeviceError(
                    f"{self.name}: servo ID {dxl_id} sent {len(st.params)} of {p2.FEEDBACK_LEN} bytes"
                )
            alert |= st.alert
            arm_moving |= bool(st.params[_MOVING_AT])
            q.append(p2.ticks_to_rad(st.i32(_POSITION_AT)))
            t = max(t, r.t_s)
        g_rad: float | None = None
        g_moving = False
        gid = self.options.gripper_id
        if gid is not None:
            r = replies[gid]
            st = r.packet
            alert |= st.alert
            g_moving = bool(st.params[_MOVING_AT])
            g_rad = p2.ticks_to_rad(st.i32(_POSITION_AT))
            t = max(t, r.t_s)
        if alert:
            self._error_poll_due = True
        return _Feedback(
            t, tuple(q), g_rad, arm_moving, g_moving, rtt_s, replies[self.arm_ids[0]].packet.u16(_TICK_AT)
        )

    def _stamp(self, fb: _Feedback, t_sent_s: float) -> _Feedback:
        """The sample's time on the host clock from the servo's own clock.

        The servos send their time (XM430 e-Manual "Realtime Tick (120)", 1 ms, wraps at 32768):
        ``ClockAligner`` fits host = device * (1 + drift) + offset under the arrivals (their
        fastest), so a sample is stamped when the servo took it rather than when the host's
        reader thread got round to it (host scheduling adds milliseconds of jitter). Never later
        than the arrival; the arrival itself until enough pairs are in or if the clock jumps."""
        arrival = fb.t_s
        raw = fb.device_tick_ms
        if self._tick_last is not None and raw < self._tick_last:
            self._tick_base += p2.REALTIME_TICK_WRAP
        self._tick_last = raw
        device_s = (self._tick_base + raw) / 1000.0
        self._aligner.observe(device_s, arrival)
        t = self._aligner.to_host(device_s) if self._aligner.fit is not None else arrival
        if not (t_sent_s - _CLOCK_SANITY_S <= t <= arrival + 1e-3):
            self._reset_clock()
            t = arrival
        t = min(t, arrival)
        last = self._fb.raw_t_s if self._fb is not None else -math.inf
        if t <= last:
            # A refit moved the line back: step on from the last stamp by the device's own interval.
            step = device_s - self._last_device_s if self._last_device_s is not None else 0.0
            t = last + max(step, 1e-4)
        self._last_device_s = device_s
        t_mean, q = self._mean.add(t, fb.q)
        return _Feedback(t_mean, q, fb.gripper_rad, fb.arm_moving, fb.gripper_moving, fb.rtt_s, raw, fb.q, t)

    def _reset_clock(self) -> None:
        self._mean.reset()
        self._aligner.reset()
        self._tick_last = None
        self._tick_base = 0
        self._last_device_s = None

    def _read_hardware_errors(self, bus: DynamixelBus) -> None:
        f = XTable.HARDWARE_ERROR_STATUS
        tr = bus.sync_read(f.address, f.size, self.all_ids)
        errors = {i: r.packet.params[0] for i, r in tr.replies.items() if r.packet.params}
        with self._lock:
            new = {i: b for i, b in errors.items() if b and not self._hw_errors.get(i)}
            self._hw_errors = errors
            if new:
                self._stopped = True
                self._hold_q = self._q_cmd
                log.error("%s: %s", self.name, self._fault_text(new))
            self._last_error_poll = time.monotonic()
            self._error_poll_due = False

    def _next_q(self) -> tuple[float, ...] | None:
        """Advance the set-point one tick and return the joint goals (None: nothing to send)."""
        dt = self._period_s
        if self._stopped:
            return self._hold_q
        goal, sp, q_prev = self._goal, self._sp, self._q_cmd
        if goal is None or sp is None or q_prev is None:
            return q_prev
        d = goal - sp
        dist = d.norm()
        if dist < 1e-9:
            self._speed_cm_s = 0.0
            self._sp = goal
            return q_prev
        a = self.options.accel_cm_s2
        v_max = self._limit_cm_s * SETPOINT_SPEED_FRACTION
        v = min(v_max, self._speed_cm_s + a * dt, math.sqrt(2.0 * a * dist))
        step = min(v * dt, dist)
        q_lim = self.options.max_joint_speed_rad_s * JOINT_SPEED_FRACTION * dt
        q: tuple[float, ...] = q_prev
        cand = sp
        worst = 0.0
        for _ in range(3):
            cand = (
                goal
                if step >= dist
                else Vec3(sp.x + d.x / dist * step, sp.y + d.y / dist * step, sp.z + d.z / dist * step)
            )
            q_ik = kin.inverse(self.geometry, cand, self.rule, margin_rad=0.01)
            if q_ik is None:
                self._unreachable = True
                self._speed_cm_s = 0.0
                return q_prev
            q = q_ik
            worst = max(abs(_wrap(a_ - b_)) for a_, b_ in zip(q, q_prev, strict=True))
            if worst <= q_lim * 1.0001 or step < 1e-6:
                break
            step *= q_lim / worst * 0.98
        if worst > q_lim * 1.0001:
            # The IK's pitch jumped (the preferred one left the joint limits): walk the joints
            # towards the new solution no faster than the joint limit nor, at the end point, than
            # the speed limit. The set-point leaves the line for these ticks and rejoins it.
            f = q_lim / worst
            for _ in range(20):
                q_b = tuple(p + _wrap(n - p) * f for p, n in zip(q_prev, q, strict=True))
                moved = kin.forward(self.geometry, q_b).distance_to(kin.forward(self.geometry, q_prev))
                if moved <= v_max * dt * 1.0001 or f < 1e-4:
                    break
                f *= max(0.1, v_max * dt / moved * 0.98)
            q = q_b
            cand = kin.forward(self.geometry, q)
            step = cand.distance_to(sp)
        self._unreachable = False
        self._speed_cm_s = step / dt
        self._sp = cand
        self._q_cmd = q
        return q

    def _run(self) -> None:
        next_t = time.monotonic()
        tick = 0
        while not self._quit.is_set():
            bus = self._bus
            if bus is None:
                return
            if self._needs_init and bus.connected:
                try:
                    self._init_servos(bus, first=False)
                    with self._lock:
                        self._needs_init = False
                except Exception as exc:  # servos not powered yet, link dropped again: retry
                    self._last_error = str(exc)
                    self._quit.wait(0.1)
                continue
            if not bus.connected or self._link_lost_at is not None:
                self._quit.wait(0.02)
                next_t = time.monotonic()
                continue
            tick_t = self._clock.now()
            try:
                with self._cmd_lock:
                    with self._lock:
                        q_before = self._q_cmd
                        q = self._next_q()
                        goals = self._goal_ticks(q) if q is not None else {}
                        speeds = _joint_speeds(self.arm_ids, q_before, q, self._period_s)
                        hold = self._stopped
                    if goals:
                        packet = self._profile_goal_packet(goals, speeds, hold=hold)
                        t_call = self._clock.now()
                        t_wire = bus.write_only(packet)
                        if self.trace is not None:
                            self.trace.append((tick_t, t_call, t_wire))
                tr = bus.sync_read(p2.FEEDBACK_START, p2.FEEDBACK_LEN, self.commanded_ids)
                fb = self._stamp(self._parse_feedback(tr.replies, tr.round_trip_s), tr.t_start_s)
                with self._lock:
                    self._fb = fb
                    self._arrivals.append(fb.t_s)
                    self._consecutive_failures = 0
                    self._fb_cond.notify_all()
                if (
                    self._error_poll_due
                    or time.monotonic() - self._last_error_poll >= self.options.error_poll_s
                ):
                    self._read_hardware_errors(bus)
            except DeviceError as exc:
                with self._lock:
                    self._failed_reads += 1
                    self._consecutive_failures += 1
                    self._last_error = str(exc)
                log.debug("%s: control tick failed: %s", self.name, exc)
            except Exception as exc:  # the control thread must outlive any one bad tick
                with self._lock:
                    self._failed_reads += 1
                    self._consecutive_failures += 1
                    self._last_error = str(exc)
                log.exception("%s: control tick failed", self.name)
            tick += 1
            next_t += self._period_s
            delay = next_t - time.monotonic()
            if delay < -self._period_s:
                next_t = time.monotonic()  # fell behind: do not burst to catch up
            elif delay > 0:
                self._quit.wait(delay)


def _joint_speeds(
    ids: tuple[int, ...], before: tuple[float, ...] | None, after: tuple[float, ...] | None, dt: float
) -> dict[int, float]:
    if before is None or after is None:
        return {}
    return {i: abs(_wrap(b - a)) / dt for i, a, b in zip(ids, before, after, strict=True)}


class WindowMean:
    """The reported sample: the mean of the last ``n`` feedback samples, joints and times alike.

    Present Position comes in whole ticks (4096 a turn: 0.088 deg, about 0.07 cm at the end point
    at full reach), about as far as the end point moves at 7 cm/s in one 10 ms control period, so
    consecutive raw readings make its speed look up to twice what it is. The mean of ``n``
    readings stamped at the mean of their times is still an exact sample of a joint moving at
    constant speed, and the step between consecutive means is the average of the last ``n`` true
    steps with 1/n of the quantisation error. The price is a sample ``(n - 1) / 2`` control periods
    old, stamped as such (35 ms at 8 samples and 100 Hz)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._buf: deque[tuple[float, tuple[float, ...]]] = deque(maxlen=n)

    def reset(self) -> None:
        self._buf.clear()

    def add(self, t_s: float, q: tuple[float, ...]) -> tuple[float, tuple[float, ...]]:
        self._buf.append((t_s, q))
        m = len(self._buf)
        t = sum(x[0] for x in self._buf) / m
        joints = tuple(sum(x[1][k] for x in self._buf) / m for k in range(len(q)))
        return t, joints


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))
