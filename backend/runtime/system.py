"""The running system: devices, loops, the calibration run and the live gaze cursor.

This is the service layer the API and the 3-D view call. It owns every thread:
- ``sim`` (simulated backend only): advances the simulated world, paced to the wall
  clock times ``sim.time_scale``;
- ``gaze`` and ``marker``: poll their device and publish samples on the bus, where the
  calibration collector and the live gaze cursor consume them; where a head pose source is
  configured, the gaze loop polls it first and gives every gaze frame the newest valid head
  pose at or before it (``backend.runtime.head_pose``);
- ``control``: the calibration run's set-points, the gaze watchdog, arrival checks;
- ``view``: snapshots to the Viser scene;
- ``recorder`` (while a session is recorded, ``start_recording``): polls the arm for the
  robot_state stream; the other streams are enqueued where their samples arrive.
The same ``tick_*`` methods run in simulated time without threads (``step_sim``), so
end-to-end tests are deterministic and faster than real time.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.model import GlintCorrected, GPCalibration, HeadCorrected, load_model
from backend.config import Settings
from backend.control.approach import ApproachArm
from backend.control.drift_correction import DriftEstimator, DriftParams
from backend.control.gaze_cursor import CursorSnapshot, GazeCursor
from backend.control.safety import SafetySupervisor
from backend.devices import ArmDevice, Device, GazeSource, HeadPoseSource, MarkerSource
from backend.errors import ConflictError, NotFoundError
from backend.runtime.bus import Topic
from backend.runtime.calibration_inputs import CalibrationInputs, GlintMeter, assess
from backend.runtime.calibration_run import CalibrationProgress, CalibrationRun
from backend.runtime.device_slots import HeadPoseSlot
from backend.runtime.head_pose import HeadPoseBuffer
from backend.runtime.loops import FixedRateLoop
from backend.runtime.recorder import SessionRecorder
from backend.study.store import Store
from backend.types import (
    ArmState,
    BinocularSample,
    DeviceHealth,
    DeviceStatus,
    HeadPoseSample,
    MarkerSample,
    WorkVolume,
)

if TYPE_CHECKING:
    from hardware.lsl import LslOutlets
    from sim.world import SimWorld

log = logging.getLogger(__name__)

GAZE_POLL_HZ = 250.0
CONTROL_HZ = 100.0
SIM_HZ = 200.0


@dataclass(frozen=True)
class ControlState:
    now_s: float  # the shared clock now, so pages can say how long ago an event was
    running: bool
    estopped: bool
    participant_id: int | None
    calibration_id: int | None
    cursor: CursorSnapshot | None
    arm: ArmState


class _RateMeter:
    def __init__(self) -> None:
        self._last: tuple[float, int] | None = None
        self.rate_hz = 0.0

    def update(self, now_s: float, count: int) -> float:
        if self._last is not None and now_s - self._last[0] >= 0.5:
            self.rate_hz = (count - self._last[1]) / (now_s - self._last[0])
            self._last = (now_s, count)
        elif self._last is None:
            self._last = (now_s, count)
        return self.rate_hz


class VergenceSystem:
    def __init__(self, settings: Settings, store: Store) -> None:
        from backend.runtime.registry import build_devices  # the one place implementations are chosen

        self.settings = settings
        self.store = store
        self.devices = build_devices(settings)
        self.clock = self.devices.clock
        self.gaze: GazeSource = self.devices.gaze
        self.marker: MarkerSource = self.devices.marker
        self.arm: ArmDevice = self.devices.arm
        # The head pose source as built (a slot on hardware, whether or not a driver is attached).
        self._head_pose_source: HeadPoseSource | None = self.devices.head_pose
        self.head_poses = HeadPoseBuffer()
        self.glints = GlintMeter()
        self.sim = self.devices.sim_world
        self.device_manager = self.devices.manager
        if self.device_manager is not None:
            self.device_manager.on_link_lost = self._on_link_lost
        self.volume: WorkVolume = self.devices.work_volume
        c = settings.control
        self.supervisor = SafetySupervisor(self.volume, c.max_gaze_sd_cm, c.max_speed_cm_s, c.gaze_watchdog_s)
        self.gaze_topic: Topic[BinocularSample] = Topic("gaze")
        self.marker_topic: Topic[MarkerSample] = Topic("marker")
        self.head_pose_topic: Topic[HeadPoseSample] = Topic("head_pose")
        self._lock = threading.RLock()
        self._calibration: CalibrationRun | None = None
        self._cursor: GazeCursor | None = None
        self._control_participant: int | None = None
        self._control_calibration: int | None = None
        self._rates = {"gaze": _RateMeter(), "marker": _RateMeter()}
        self._loops: list[FixedRateLoop] = []
        self._view_callbacks: list[Callable[[], None]] = []
        self._sim_wall_origin: tuple[float, float] | None = None
        self._recorder: SessionRecorder | None = None
        self.lsl_outlets: LslOutlets | None = None

    @property
    def head_pose(self) -> HeadPoseSource | None:
        """The head pose source in use, or None where there is none (hardware: no driver connected
        for the head pose role). Where there is one, every gaze sample carries its paired pose."""
        source = self._head_pose_source
        if isinstance(source, HeadPoseSlot) and source.device is None:
            return None
        return source

    def _devices(self) -> tuple[Device, ...]:
        head = self._head_pose_source
        return (self.gaze, self.marker, self.arm) + ((head,) if head is not None else ())

    # -- lifecycle ----------------------------------------------------------------------
    def open(self) -> None:
        for device in self._devices():
            device.open()

    def start_threads(self) -> None:
        """Start the live loops (the console); tests in simulated time use ``step_sim``."""
        self.open()
        if self.device_manager is not None:
            self.device_manager.start()
        if self.settings.lsl.publish:
            self.open_lsl_outlets()
        if self.sim is not None:
            self._loops.append(FixedRateLoop("sim", SIM_HZ, self._tick_sim_paced, self._on_loop_failure))
        self._loops += [
            FixedRateLoop("gaze", GAZE_POLL_HZ, self.tick_gaze, self._on_loop_failure),
            FixedRateLoop("marker", GAZE_POLL_HZ, self.tick_marker, self._on_loop_failure),
            FixedRateLoop("control", CONTROL_HZ, self.tick_control, self._on_loop_failure),
        ]
        for loop in self._loops:
            loop.start()
        if self._recorder is not None:
            self._recorder.start_loop()

    def add_view_loop(self, tick: Callable[[], None], rate_hz: float = 20.0) -> None:
        loop = FixedRateLoop("view", rate_hz, tick)
        self._loops.append(loop)
        loop.start()

    def close(self) -> None:
        self.arm.stop()
        for loop in reversed(self._loops):
            loop.stop()
        self._loops.clear()
        if self._recorder is not None:
            self.stop_recording()
        for device in self._devices():
            try:
                device.close()
            except Exception:
                log.exception("closing %s failed", device.name)
        if self.device_manager is not None:
            self.device_manager.close()
        if self.lsl_outlets is not None:
            self.lsl_outlets.close()
            self.lsl_outlets = None

    def open_lsl_outlets(self) -> LslOutlets:
        """Publish the 3-D gaze and the events as LSL outlets (``settings.lsl``). Without pylsl
        the outlets stay closed and their status says why."""
        from hardware.lsl import LslOutlets

        outlets = LslOutlets(
            self.clock, source_id=self.settings.lsl.source_id, gaze_rate_hz=self.gaze.nominal_rate_hz
        )
        if not outlets.open():
            log.warning("%s", outlets.reason)
        self.lsl_outlets = outlets
        return outlets

    def _on_loop_failure(self, exc: BaseException) -> None:
        # Whatever failed, the arm stops: a stop always works.
        self.arm.stop()

    def _on_link_lost(self, role: str, detail: str) -> None:
        """A connected device's link dropped (the device manager's watch). The arm's own driver
        has already latched its stop; here the system makes sure nothing re-commands it: a lost
        arm is an emergency stop a person must reset, and a calibration that lost one of its
        streams is cancelled (live control's gaze watchdog holds the arm on lost gaze)."""
        self.record_event("device_link_lost", {"role": role, "detail": detail})
        if role == "arm":
            self.emergency_stop()
            return
        run = self._calibration
        if role in ("gaze", "marker") and run is not None and run.active:
            self.arm.stop()
            run.cancel(f"the {role} link dropped ({detail})")

    def require_connected(self, *roles: str) -> None:
        """ConflictError naming what to connect, when a role the next step needs has no
        working device (hardware backend only; simulated devices are always there)."""
        manager = self.device_manager
        if manager is None:
            return
        missing = []
        for role in roles:
            view = manager.view(role)  # type: ignore[arg-type]
            if view.state != "connected" or view.status.health is not DeviceHealth.OK:
                missing.append(f"{view.label.lower()} ({view.status.detail})")
        if missing:
            raise ConflictError(f"connect these on the Devices page first: {'; '.join(missing)}")

    # -- ticks (one per loop) -------------------------------------------------------------
    def _tick_sim_paced(self) -> None:
        assert self.sim is not None
        wall = time.monotonic()
        if self._sim_wall_origin is None:
            self._sim_wall_origin = (wall, self.sim.clock.now())
        w0, s0 = self._sim_wall_origin
        target = s0 + (wall - w0) * self.settings.sim.time_scale
        now = self.sim.clock.now()
        # Never simulate more than 0.25 s per tick: a stalled machine slows the
        # simulation down instead of making it jump.
        if target - now > 0.25:
            target = now + 0.25
            self._sim_wall_origin = (wall, target)
        self.sim.advance_to(target)

    def tick_gaze(self) -> None:
        head = self.head_pose
        if head is None:
            samples = self.gaze.poll()
        else:
            # The head poses first, so that a gaze frame finds the pose of its own instant.
            poses = head.poll()
            self.head_poses.add(poses)
            self.head_pose_topic.publish(poses)
            pair = self.head_poses.pair
            samples = [replace(s, head_pose=pair(s.t_s)) for s in self.gaze.poll()]
        self.glints.add(samples)
        self.gaze_topic.publish(samples)

    def tick_marker(self) -> None:
        self.marker_topic.publish(self.marker.poll())

    def tick_control(self) -> None:
        now = self.clock.now()
        run = self._calibration
        if run is not None:
            run.tick(now)
        cursor = self._cursor
        if cursor is not None:
            if isinstance(cursor.arm, ApproachArm):
                cursor.arm.tick(now)
            cursor.tick(now)

    def step_sim(self, duration_s: float, dt_s: float = 0.01) -> None:
        """Advance the simulated world and every loop in lock-step (tests, benchmarks)."""
        if self.sim is None:
            raise ConflictError("step_sim needs the simulated backend")
        end = self.sim.clock.now() + duration_s
        while (before := self.sim.clock.now()) < end - 1e-9:
            self.sim.advance_to(min(end, before + dt_s))
            if self.sim.clock.now() == before:
                break  # less than one physics step is left: the world moves in whole steps
            self.tick_gaze()
            self.tick_marker()
            self.tick_control()
            recorder = self._recorder
            if recorder is not None:
                recorder.tick(self.sim.clock.now())

    # -- devices ------------------------------------------------------------------------
    def device_statuses(self) -> list[DeviceStatus]:
        now = time.monotonic()
        out = []
        for device, topic in (
            (self.gaze, self.gaze_topic),
            (self.marker, self.marker_topic),
            (self.arm, None),
        ):
            status = device.status()
            if topic is not None:
                rate = self._rates[topic.name].update(now, topic.count) * self._wall_to_device_time()
                status = DeviceStatus(
                    status.name, status.kind, status.health, rate, status.detail, status.extra
                )
            out.append(status)
        head = self._head_pose_source
        if head is not None:
            status = head.status()
            rate = self.head_poses.rate_hz(self.clock.now()) if self.head_pose is not None else 0.0
            out.append(DeviceStatus(status.name, status.kind, status.health, rate, status.detail, status.extra))
        outlets = self.lsl_outlets
        if outlets is not None:
            out.append(
                DeviceStatus(
                    "Vergence LSL outlets",
                    "lsl outlet",
                    DeviceHealth.OK if outlets.available else DeviceHealth.FAULT,
                    0.0,
                    f"Vergence-Gaze3D and Vergence-Events published: {outlets.gaze_published} gaze points, "
                    f"{outlets.events_published} events so far"
                    if outlets.available
                    else outlets.reason,
                )
            )
        for loop in self._loops:
            if loop.failed:
                out.append(
                    DeviceStatus(f"loop:{loop.name}", "worker", DeviceHealth.FAULT, 0.0, loop.last_error)
                )
        return out

    def _wall_to_device_time(self) -> float:
        # Rates are reported in device time (Hz of the device's own clock).
        return 1.0 / self.settings.sim.time_scale if self.sim is not None else 1.0

    # -- calibration --------------------------------------------------------------------
    def start_calibration(self, participant_id: int, method: str) -> CalibrationProgress:
        participant = self.store.active_participant(participant_id)  # not an archived one
        self.require_connected("gaze", "arm")
        with self._lock:
            if self._calibration is not None and self._calibration.active:
                raise ConflictError("a calibration is already running: wait for it to finish or cancel it")
            if self._cursor is not None:
                raise ConflictError("live control is running: stop it before calibrating")
            # A result nobody has decided on must not be buried under a new one: the
            # clinician accepts or rejects it first (the page asks, then rejects it).
            latest = self.store.list_calibrations(participant.id)[:1]
            if latest and latest[0].status == "pending":
                raise ConflictError(
                    f"calibration #{latest[0].id} of participant {participant.code} is still awaiting review: "
                    "accept or reject it first (Calibration page, or POST "
                    f"/api/v1/calibrations/{latest[0].id}/reject), then start a new one"
                )
            run = CalibrationRun(
                participant_id=participant.id,
                method=method,
                arm=self.arm,
                volume=self.volume,
                settings=self.settings.calibration,
                max_speed_cm_s=self.settings.control.max_speed_cm_s,
                store=self.store,
                start_s=self.clock.now(),
            )
            if self._calibration is not None:
                self._calibration.detach(self.gaze_topic, self.marker_topic)
            self._calibration = run
            run.attach(self.gaze_topic, self.marker_topic)
            if self.sim is not None:
                self.sim.clear_table()
                self.sim.attend_marker()
            return run.progress(self.clock.now())

    def calibration_progress(self) -> CalibrationProgress:
        run = self._calibration
        if run is None:
            return CalibrationProgress.idle()
        return run.progress(self.clock.now())

    def cancel_calibration(self) -> CalibrationProgress:
        run = self._calibration
        if run is None or not run.active:
            raise ConflictError("no calibration is running")
        run.cancel()
        return run.progress(self.clock.now())

    def calibration_inputs(self) -> CalibrationInputs:
        """What a calibration started now would have: glints per eye, the head pose source, and
        a warning when the head moves more than those inputs tolerate (the wizard, before Start)."""
        head = self.head_pose
        return assess(
            now_s=self.clock.now(),
            inputs_setting=self.settings.calibration.inputs,
            glints=self.glints,
            head_poses=self.head_poses,
            head_pose_name=head.name if head is not None else None,
        )

    @property
    def calibration_run(self) -> CalibrationRun | None:
        return self._calibration

    # -- live control ---------------------------------------------------------------------
    def start_control(self, participant_id: int) -> ControlState:
        """Start live control, waiting: nothing moves until the participant fixates a new target."""
        if self.supervisor.estopped:
            raise ConflictError("the emergency stop is active: reset it when it is safe, then start live control")
        self.store.active_participant(participant_id)  # an archived participant gets nothing new
        record = self.store.accepted_calibration(participant_id)
        self.require_connected("gaze", "arm")
        model = load_model(self.store.calibration_model(record.id))
        c = self.settings.control
        with self._lock:
            if self._calibration is not None and self._calibration.active:
                raise ConflictError("a calibration is running: finish or cancel it before live control")
            self.stop_control()
            self.supervisor.reset_watchdog()
            # Pressing Start is the deliberate resume of a stopped arm (Stop, the end of a
            # calibration); it sets no goal, so the arm holds until a fixation qualifies.
            if self.arm.state().stopped:
                self.arm.resume()
            drift, drift_note = self._drift_estimator(model)
            cursor = GazeCursor(
                model,
                self.supervisor,
                # Its moves approach from above: a straight line near the table sweeps the objects.
                ApproachArm(self.arm, self.supervisor),
                gaze_rate_hz=self.gaze.nominal_rate_hz,
                fixation_dispersion_px=c.fixation_dispersion_px,
                fixation_min_duration_s=c.fixation_min_duration_s,
                wink_min_s=c.wink_min_s,
                wink_max_s=c.wink_max_s,
                min_move_cm=c.min_move_cm,
                arrival_tolerance_cm=c.arrival_tolerance_cm,
                same_target_confidence=c.same_target_confidence,
                drift=drift,
                drift_off_note=drift_note,
            )
            if self.sim is not None:
                if not self.sim.table_set:
                    self.sim.set_table()
                if self.sim.attending == "marker":
                    # Following the marker was the calibration's instruction; now the simulated
                    # participant looks at nothing in particular until told to look at something.
                    self.sim.attend(None)
            outlets = self.lsl_outlets
            if outlets is not None and outlets.available:
                cursor.point_listeners.append(outlets.publish_gaze)
                cursor.event_listeners.append(lambda e: outlets.publish_event(e.t_s, f"{e.kind}: {e.detail}"))
            self._cursor = cursor
            self._control_participant = participant_id
            self._control_calibration = record.id
            self.gaze_topic.subscribe(cursor.on_sample)
            if self._recorder is not None:
                self._recorder.attach_cursor(cursor)
        self.record_event("control_started", {"participant_id": participant_id, "calibration_id": record.id})
        return self.control_state()

    def _drift_estimator(
        self, model: GPCalibration | PolynomialCalibration | GlintCorrected | HeadCorrected
    ) -> tuple[DriftEstimator | None, str]:
        """The live drift correction for ``model``, or None and why it is off."""
        c = self.settings.control
        if not c.drift_correction:
            return None, "off (setting control.drift_correction)"
        if isinstance(model, GlintCorrected):
            return None, "not needed: the calibration uses glints, which measure the head's drift"
        if isinstance(model, HeadCorrected):
            return None, "not needed: the calibration uses the head pose, which measures the head's movement"
        params = DriftParams(
            max_shift_px=c.drift_max_shift_px,
            max_dispersion_px=c.fixation_dispersion_px,
            confidence=c.same_target_confidence,
            max_sd_cm=c.max_gaze_sd_cm,
        )
        return DriftEstimator(model, params), ""

    def stop_control(self, reason: str = "stopped by the operator") -> ControlState:
        with self._lock:
            cursor = self._cursor
            if cursor is not None:
                self.gaze_topic.unsubscribe(cursor.on_sample)
                self.arm.stop()
                self.record_event("control_stopped", {"reason": reason})
            self._cursor = None
        return self.control_state()

    def emergency_stop(self) -> ControlState:
        """Halt everything that moves the arm, latched. Live control and a calibration end with
        it, so that resetting the stop can never restart motion (ISO 13850; IEC 60204-1
        9.2.5.4): after the reset the operator starts again."""
        # Order matters: latch first so nothing in flight can re-command the arm.
        self.supervisor.emergency_stop()
        self.arm.stop()
        self.stop_control("emergency stop")
        run = self._calibration
        if run is not None and run.active:
            run.cancel("emergency stop")
        self.record_event("emergency_stop", {})
        return self.control_state()

    def reset_emergency_stop(self) -> ControlState:
        """Release the latch; nothing starts: live control and calibration stay stopped, and the
        arm holds where it is until someone starts them again."""
        # The arm's latch first: if it cannot clear (its link is down) the stop stays latched and
        # the error says what to fix. Clearing it sets no goal: the arm keeps its position.
        self.arm.resume()
        self.supervisor.reset_emergency_stop()
        self.record_event("emergency_stop_reset", {})
        return self.control_state()

    def control_state(self) -> ControlState:
        cursor = self._cursor
        return ControlState(
            now_s=self.clock.now(),
            running=cursor is not None,
            estopped=self.supervisor.estopped,
            participant_id=self._control_participant if cursor else None,
            calibration_id=self._control_calibration if cursor else None,
            cursor=cursor.snapshot() if cursor else None,
            arm=self.arm.state(),
        )

    # -- session recordings ---------------------------------------------------------------
    def start_recording(self, directory: Path, session_t0_s: float | None = None) -> None:
        """Record every stream into ``directory`` (``backend.runtime.recorder``) until ``stop_recording``.

        ``session_t0_s``: the device-clock time of the session's t_s = 0 (default: now).
        ConflictError if a recording is running or ``directory`` already holds its streams.
        """
        with self._lock:
            if self._recorder is not None:
                raise ConflictError(
                    f"a recording is already running into {self._recorder.directory}: stop it first"
                )
            recorder = SessionRecorder(self, Path(directory), session_t0_s)
            if self._cursor is not None:
                recorder.attach_cursor(self._cursor)
            recorder.start(live=bool(self._loops))
            self._recorder = recorder
        recorder.record_event("recording_started", {"directory": str(directory)})

    def stop_recording(self) -> dict[str, Any]:
        """Stop the recording, write everything out, and return ``describe_recording`` of it."""
        with self._lock:
            recorder, self._recorder = self._recorder, None
        if recorder is None:
            raise ConflictError("no recording is running")
        recorder.record_event("recording_stopped", {})
        return recorder.stop()

    @property
    def recording_directory(self) -> Path | None:
        recorder = self._recorder
        return recorder.directory if recorder is not None else None

    @property
    def recorder(self) -> SessionRecorder | None:
        """The running recording (streams of devices outside the system are added to it)."""
        return self._recorder

    def record_event(self, kind: str, detail: Mapping[str, Any], t_s: float | None = None) -> None:
        """Append an event to the running recording at device time ``t_s`` (default: now); no-op
        when not recording."""
        recorder = self._recorder
        if recorder is not None:
            recorder.record_event(kind, detail, t_s)
        outlets = self.lsl_outlets
        if outlets is not None and outlets.available:
            outlets.publish_event(
                self.clock.now() if t_s is None else t_s,
                f"{kind}: {json.dumps(dict(detail), default=str)}" if detail else kind,
            )

    # -- simulated participant ------------------------------------------------------------
    def require_sim(self) -> SimWorld:
        if self.sim is None:
            raise NotFoundError("the simulated participant exists only with the simulated backend")
        return self.sim

    def reset_scene(self) -> None:
        """Put every simulated object back in its place, upright and at rest (*Reset scene*).

        Refused (``ConflictError``, nothing moved) while something may move the arm into the
        objects: live control, a calibration run, an arm still moving, or an arm in an object's place.
        """
        world = self.require_sim()
        with self._lock:
            if self._cursor is not None:
                raise ConflictError("live control is running: stop live control first, then reset the scene")
            run = self._calibration
            if run is not None and run.active:
                raise ConflictError(
                    "a calibration is running (it needs the table clear): wait for it to finish or "
                    "cancel it, then reset the scene"
                )
            if self.arm.state().moving:
                raise ConflictError(
                    "the arm is still moving: wait until it stands still, then reset the scene"
                )
            world.reset_scene()
        self.record_event("scene_reset", {"objects": sorted(world.object_positions_cm())})
