"""One calibration run, start to stored result (paper 000 sec. II-c, with validation).

Phases: ``preparing`` (countdown while the arm moves the marker to the start),
``trajectory`` (the marker follows the continuous 3-D path; the participant follows it
with their eyes), ``validation`` (the marker holds still at points off the path; the
participant fixates each), ``fitting`` (in a background thread, with progress), then
``done`` with a stored, pending calibration, or ``failed`` / ``cancelled``.

The run records the raw eye and marker streams; ``tick`` streams the arm set-points at
the control rate. Everything is on the shared clock, so the run behaves the same in
simulated time and live.
"""

from __future__ import annotations

import functools
import logging
import threading
from dataclasses import dataclass, field

import numpy as np

from backend.calibration.collection import CalibrationCollector
from backend.calibration.pipeline import CalibrationRecording, FitProgress, fit_and_evaluate
from backend.calibration.trajectory import (
    CalibrationTrajectory,
    ValidationPlan,
    calibration_trajectory,
    validation_plan,
    validation_points,
)
from backend.config import CalibrationSettings
from backend.devices import ArmDevice
from backend.errors import VergenceError
from backend.runtime.bus import Topic
from backend.study.store import Store
from backend.types import ArmCommand, BinocularSample, MarkerSample, Vec3, WorkVolume

log = logging.getLogger(__name__)

# The arm must be within this of the trajectory's start before the path begins [cm].
_START_TOLERANCE_CM = 1.0
# The arm's speed cap while following the path, as a multiple of the path's own peak speed:
# enough room to keep up with the streamed set-points, not enough to lunge after a stall.
_SPEED_HEADROOM = 1.5
# What the progress display counts towards (paper 000 sec. III: 500-1500 points per calibration).
_TARGET_POINTS = 1000
_PROGRESS_WEIGHTS = {"preparing": 0.05, "trajectory": 0.65, "validation": 0.2, "fitting": 0.1}

# What the fit takes after the last still point, for the duration the page announces [s]:
# about 1100 points, the GP and the polynomial baseline, both scored, took 4 s on a busy
# 2-core machine; rounded up for slower computers. With the default settings the total is
# 3 + 120 + 62 + 10 s, about 3 min 15 s, as runs of the simulated participant took.
FITTING_ESTIMATE_S = 10.0

INSTRUCTIONS = {
    "idle": "Please wait.",
    "preparing": "Get ready: follow the marker with your eyes when it starts moving.",
    "trajectory": "Follow the marker with your eyes.",
    "validation": "Look at the marker and hold still.",
    "fitting": "Well done. Rest your eyes.",
    "done": "Finished. Thank you!",
    "failed": "Please rest; the clinician will restart.",
    "cancelled": "Stopped. Please rest.",
}


@dataclass(frozen=True)
class CalibrationProgress:
    state: str
    participant_id: int | None
    method: str | None
    fraction: float
    elapsed_s: float
    remaining_s: float
    countdown_s: float
    accepted_points: int
    rejected: dict[str, int] = field(default_factory=dict)
    validation_index: int = 0
    validation_total: int = 0
    instruction: str = ""
    message: str = ""
    calibration_id: int | None = None
    target_xyz_cm: tuple[float, float, float] | None = None

    @staticmethod
    def idle() -> CalibrationProgress:
        return CalibrationProgress("idle", None, None, 0.0, 0.0, 0.0, 0.0, 0, instruction=INSTRUCTIONS["idle"])


@functools.lru_cache(maxsize=8)
def calibration_path(
    volume: WorkVolume, duration_s: float, n_validation: int, seed: int
) -> tuple[CalibrationTrajectory, np.ndarray]:
    """The run's path and still points: a pure function of the settings, so the duration
    announced before a run is the duration of the run (and the run does not recompute it)."""
    rng = np.random.default_rng(seed)
    trajectory = calibration_trajectory(
        volume, rng, target_duration_s=duration_s, max_duration_s=max(duration_s, 150.0)
    )
    points = validation_points(volume, n_validation, rng, trajectory=trajectory)
    points.setflags(write=False)
    return trajectory, points


@dataclass(frozen=True)
class ExpectedDuration:
    """How long a calibration with these settings takes, phase by phase [s of the wall clock]."""

    countdown_s: float  # the arm moves the marker to the path's start meanwhile
    path_s: float  # following the moving marker
    validation_points: int
    validation_hold_s: float
    validation_s: float  # moving to each still point and holding it
    fitting_s: float  # an estimate (FITTING_ESTIMATE_S): the fit runs at the computer's speed
    total_s: float
    time_scale: float = 1.0  # simulated seconds per wall-clock second (the progress counts those)


def expected_duration(volume: WorkVolume, settings: CalibrationSettings, time_scale: float = 1.0) -> ExpectedDuration:
    """The duration of a calibration run, computed from the configured path and points.

    ``time_scale``: simulated seconds per wall-clock second (the simulated backend's
    ``sim.time_scale``); the path and the still points run on that clock, the fit does not.
    """
    trajectory, points = calibration_path(volume, settings.duration_s, settings.validation_points, settings.seed)
    validation_s = 0.0
    if len(points):
        end = trajectory.position_at(trajectory.duration_s)
        plan = validation_plan(points, (end.x, end.y, end.z), hold_s=settings.validation_hold_s)
        validation_s = plan.trajectory.duration_s
    countdown, path, validation = (v / time_scale for v in (settings.countdown_s, trajectory.duration_s, validation_s))
    return ExpectedDuration(
        countdown_s=round(countdown, 1),
        path_s=round(path, 1),
        validation_points=len(points),
        validation_hold_s=round(settings.validation_hold_s / time_scale, 2),
        validation_s=round(validation, 1),
        fitting_s=FITTING_ESTIMATE_S,
        total_s=round(countdown + path + validation + FITTING_ESTIMATE_S, 1),
        time_scale=time_scale,
    )


class CalibrationRun:
    def __init__(
        self,
        participant_id: int,
        method: str,
        arm: ArmDevice,
        volume: WorkVolume,
        settings: CalibrationSettings,
        max_speed_cm_s: float,
        store: Store,
        start_s: float,
    ) -> None:
        self.participant_id = participant_id
        self.method = method
        self.arm = arm
        self.settings = settings
        self.store = store
        self.trajectory: CalibrationTrajectory
        self.trajectory, self._validation_points = calibration_path(
            volume, settings.duration_s, settings.validation_points, settings.seed
        )
        # The plan's windows are on the clock, so it is made when validation starts.
        self.validation: ValidationPlan | None = self._plan_validation(0.0)
        self._speed_cm_s = min(max_speed_cm_s, self.trajectory.peak_speed_cm_s() * _SPEED_HEADROOM)
        self._lock = threading.Lock()
        self._state = "preparing"
        self._phase_start_s = start_s
        self._start_s = start_s
        self._message = ""
        self._calibration_id: int | None = None
        self._fit_progress = FitProgress("waiting", 0.0)
        self._collector = CalibrationCollector(target_points=_TARGET_POINTS)
        self._eye: list[BinocularSample] = []
        self._marker: list[MarkerSample] = []
        self._validation_eye: list[BinocularSample] = []
        self._target: Vec3 | None = self.trajectory.position_at(0.0)
        self._fit_thread: threading.Thread | None = None
        self.arm.resume()
        self.arm.send(ArmCommand(start_s, self._target, None, self._speed_cm_s))

    # -- streams --------------------------------------------------------------------------
    def attach(self, gaze: Topic[BinocularSample], marker: Topic[MarkerSample]) -> None:
        gaze.subscribe(self._on_eye)
        marker.subscribe(self._on_marker)

    def detach(self, gaze: Topic[BinocularSample], marker: Topic[MarkerSample]) -> None:
        gaze.unsubscribe(self._on_eye)
        marker.unsubscribe(self._on_marker)

    def _on_eye(self, s: BinocularSample) -> None:
        with self._lock:
            if self._state == "trajectory":
                self._eye.append(s)
                self._collector.add_eye((s,))
            elif self._state == "validation":
                self._validation_eye.append(s)

    def _on_marker(self, m: MarkerSample) -> None:
        with self._lock:
            if self._state in ("preparing", "trajectory"):
                self._marker.append(m)
                if self._state == "trajectory":
                    self._collector.add_marker((m,))

    # -- control rate ---------------------------------------------------------------------
    @property
    def active(self) -> bool:
        return self._state in ("preparing", "trajectory", "validation", "fitting")

    def tick(self, now_s: float) -> None:
        with self._lock:
            state = self._state
            elapsed = now_s - self._phase_start_s
            if state == "preparing":
                start = self.trajectory.position_at(0.0)
                arrived = self.arm.state().ee_xyz_cm.distance_to(start) <= _START_TOLERANCE_CM
                if elapsed >= self.settings.countdown_s and arrived:
                    self._enter("trajectory", now_s)
            elif state == "trajectory":
                if elapsed >= self.trajectory.duration_s:
                    if self.validation is not None:
                        self._enter("validation", now_s)
                    else:
                        self._start_fit(now_s)
                else:
                    self._follow(self.trajectory, elapsed, now_s)
            elif state == "validation":
                assert self.validation is not None
                if elapsed >= self.validation.trajectory.duration_s:
                    self._start_fit(now_s)
                else:
                    self._follow(self.validation.trajectory, elapsed, now_s)

    def _follow(self, path: CalibrationTrajectory, t_s: float, now_s: float) -> None:
        self._target = path.position_at(t_s)
        self.arm.send(ArmCommand(now_s, self._target, None, self._speed_cm_s))

    def _plan_validation(self, t0_s: float) -> ValidationPlan | None:
        if not len(self._validation_points):
            return None
        end = self.trajectory.position_at(self.trajectory.duration_s)
        return validation_plan(self._validation_points, (end.x, end.y, end.z), hold_s=self.settings.validation_hold_s, t0_s=t0_s)

    def _enter(self, state: str, now_s: float) -> None:
        if state == "validation":
            self.validation = self._plan_validation(now_s)
        log.info("calibration of participant %d: %s", self.participant_id, state)
        self._state = state
        self._phase_start_s = now_s

    def cancel(self, reason: str = "cancelled by the clinician") -> None:
        with self._lock:
            if self.active and self._state != "fitting":
                self._state = "cancelled"
                self._message = f"Calibration {reason}; nothing was stored. Start again when ready."
                self.arm.stop()

    # -- fitting --------------------------------------------------------------------------
    def _start_fit(self, now_s: float) -> None:
        self._enter("fitting", now_s)
        self._target = None
        recording = CalibrationRecording(
            eye=tuple(self._eye),
            marker=tuple(self._marker),
            validation_eye=tuple(self._validation_eye),
            validation_windows=self.validation.windows if self.validation is not None else (),
            accepted_during_run=self._collector.progress().n_accepted,
        )
        self._fit_thread = threading.Thread(target=self._fit, args=(recording,), name="vergence-fit", daemon=True)
        self._fit_thread.start()

    def _fit(self, recording: CalibrationRecording) -> None:
        def progress(p: FitProgress) -> None:
            self._fit_progress = p

        try:
            result = fit_and_evaluate(
                recording, self.method, progress=progress, seed=self.settings.seed, inputs=self.settings.inputs
            )
            record = self.store.add_calibration(
                self.participant_id,
                self.method,
                result.model_bytes,
                result.report,
                result.n_points,
                result.validation_mean_cm,
            )
            with self._lock:
                self._calibration_id = record.id
                self._state = "done"
        except VergenceError as exc:
            with self._lock:
                self._state = "failed"
                self._message = str(exc)
        except Exception as exc:
            log.exception("calibration fit failed")
            with self._lock:
                self._state = "failed"
                self._message = f"the fit failed unexpectedly ({type(exc).__name__}: {exc}); redo the calibration"

    def join(self, timeout_s: float | None = None) -> None:
        if self._fit_thread is not None:
            self._fit_thread.join(timeout_s)

    # -- progress -------------------------------------------------------------------------
    def progress(self, now_s: float) -> CalibrationProgress:
        with self._lock:
            state = self._state
            elapsed_phase = now_s - self._phase_start_s
            collected = self._collector.progress()
            traj_s = self.trajectory.duration_s
            val_s = self.validation.trajectory.duration_s if self.validation else 0.0
            done_weight = 0.0
            phase_fraction = 0.0
            for name, weight in _PROGRESS_WEIGHTS.items():
                if name == state:
                    break
                done_weight += weight
            if state == "preparing":
                phase_fraction = min(1.0, elapsed_phase / max(self.settings.countdown_s, 1e-6))
            elif state == "trajectory":
                phase_fraction = min(1.0, elapsed_phase / traj_s)
            elif state == "validation":
                phase_fraction = min(1.0, elapsed_phase / max(val_s, 1e-6))
            elif state == "fitting":
                phase_fraction = self._fit_progress.fraction
            fraction = 1.0 if state == "done" else done_weight + _PROGRESS_WEIGHTS.get(state, 0.0) * phase_fraction
            remaining = {
                "preparing": traj_s + val_s + max(0.0, self.settings.countdown_s - elapsed_phase),
                "trajectory": traj_s - elapsed_phase + val_s,
                "validation": val_s - elapsed_phase,
            }.get(state, 0.0)
            index, total = self._validation_position(state, elapsed_phase)
            message = self._message or (f"{self._fit_progress.stage}" if state == "fitting" else "")
            return CalibrationProgress(
                state=state,
                participant_id=self.participant_id,
                method=self.method,
                fraction=round(fraction if state not in ("failed", "cancelled") else 0.0, 4),
                elapsed_s=round(now_s - self._start_s, 2),
                remaining_s=round(max(0.0, remaining), 1),
                countdown_s=round(max(0.0, self.settings.countdown_s - elapsed_phase), 1) if state == "preparing" else 0.0,
                accepted_points=collected.n_accepted,
                rejected=collected.rejected,
                validation_index=index,
                validation_total=total,
                instruction=INSTRUCTIONS.get(state, ""),
                message=message,
                calibration_id=self._calibration_id,
                target_xyz_cm=(self._target.x, self._target.y, self._target.z) if self._target is not None else None,
            )

    def _validation_position(self, state: str, elapsed_phase_s: float) -> tuple[int, int]:
        if self.validation is None:
            return 0, 0
        windows = self.validation.windows
        if state != "validation":
            return (len(windows), len(windows)) if state in ("fitting", "done") else (0, len(windows))
        now_s = self._phase_start_s + elapsed_phase_s
        index = sum(1 for w in windows if w.end_s - self.settings.validation_hold_s <= now_s) or 1
        return min(index, len(windows)), len(windows)

