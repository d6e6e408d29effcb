"""One guided-reaching subroutine of paper 001, from gaze sample to arm and score.

Data flow per control step (``step``, 100 Hz by default; the arm's impedance loop runs
at 1 kHz inside the world's ``advance_to``):

  PlaneGazeSource.poll -> WorkspaceMode.on_sample -> intents (MoveTo, Stop)
  ArmDevice.state     -> WorkspaceMode.on_arm_state (arrival, replay timing)
  intents -> SafetySupervisor.check_move -> ArmDevice.send / stop
  hand position on the plane -> GuidedReachingRun.update (press, time, success)

Subroutine 1 ("without the robot's help") runs the experiment with the arm holding its
rest pose and the participant's own hand; 2 and 3 let gaze drive the arm (3 with the
learning buttons). Safety: the supervisor refuses targets outside the arm's volume and
caps the speed; a watchdog holds the arm when valid gaze stops arriving; the emergency
stop latches in the supervisor and halts the arm at once.

``ReachingSession`` is driven in simulated time (``step``) by tests and benchmarks, and
by ``ReachingRunner`` (a thread paced to the wall clock) in the console.
"""

from __future__ import annotations

import datetime as dt
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from backend.config import ReachingSettings
from backend.control.buttons import ButtonLayout
from backend.control.intents import MoveTo, Stop
from backend.control.safety import Approved, SafetySupervisor
from backend.control.workspace import CornerFit, WorkspacePlane, fit_plane_from_corners
from backend.control.workspace_mode import (
    Phase,
    Selection,
    WorkspaceIntent,
    WorkspaceMode,
    WorkspaceModeConfig,
)
from backend.errors import ConflictError, InputDataError
from backend.runtime.reaching_rig import BOARD, HOVER_M, ReachingWorld, SimReacher, default_panel
from backend.study.reaching_task import (
    GuidedReachingRun,
    ReachResult,
    RunPhase,
    RunResult,
    Subroutine,
    TargetPanel,
    schedule,
)
from backend.study.store import Store
from backend.types import ArmCommand, ArmState, DeviceStatus, PlaneGazeSample, Vec3

log = logging.getLogger(__name__)

CONTROL_DT_S = 0.01
WATCHDOG_S = 1.0  # longer than a blink (<= 0.4 s), short enough to hold the arm on lost gaze
MAX_SPEED_CM_S = 15.0  # carrying a person's arm: well under the Panda's 25 cm/s device cap
PATTERN = (0, 2, 4)  # the schedule's recurring pattern on the default 2 x 3 panel


@dataclass(frozen=True)
class ReachingState:
    """What the console shows of a running subroutine."""

    subroutine: int
    t_s: float
    phase: str  # the run: ready, lit, done
    mode: str  # the workspace mode: idle, reaching, learning, replaying, resting
    lit: str | None
    done: int
    total: int
    gaze_px: tuple[float, float] | None
    hand_px: tuple[float, float]
    cuff_cm: Vec3
    learned: int
    estopped: bool
    last_refusal: str | None
    reaches: tuple[ReachResult, ...]


class RunLog(Protocol):
    """Where a run's streams and boundaries are filed: the participant's running session
    (``backend.runtime.sessions.SessionService.reaching_run_log``). Called from the run's
    thread; each call only enqueues."""

    def plane_gaze(self, sample: PlaneGazeSample) -> None: ...

    def arm_state(self, state: ArmState) -> None: ...

    def selection(self, selection: Selection) -> None: ...

    def ended(
        self,
        ended_by: str,
        t_s: float,
        result: RunResult | None,
        saved_run_id: int | None,
        error: str | None = None,
    ) -> None:
        """The run is over (``ended_by``: finished, stopped, emergency stop or error), at
        ``t_s`` on the run's clock."""
        ...

    @property
    def started_at(self) -> dt.datetime:
        """When the run started on the session's clock (naive UTC), for the stored run."""
        ...


# (study id, participant id, subroutine, the session about to run) -> its log, or None
# when the participant has no running session in that study.
RunLogFactory = Callable[[int, int, int, "ReachingSession"], RunLog | None]


class ReachingSession:
    def __init__(
        self,
        world: ReachingWorld,
        panel: TargetPanel,
        order: list[int],
        subroutine: Subroutine,
        layout: ButtonLayout,
        *,
        pattern: tuple[int, ...] = (),
        timeout_s: float = 30.0,
        plane: WorkspacePlane | None = None,
    ) -> None:
        """``plane``: T_WS^B as measured (touched corners); default: the rig's nominal one."""
        self.world = world
        self.subroutine = subroutine
        self.layout = layout
        self.run = GuidedReachingRun(panel, order, subroutine, timeout_s=timeout_s)
        arm = world.arm
        self.supervisor = SafetySupervisor(
            arm.reach_volume, max_sd_cm=1e9, max_speed_cm_s=MAX_SPEED_CM_S, watchdog_s=WATCHDOG_S
        )
        config = WorkspaceModeConfig(
            rate_hz=world.tracker.nominal_rate_hz,
            viewing_distance_m=0.45,
            target_height_m=HOVER_M,
        )
        rest = world.plane.to_base_cm(world.board.size_px[0], world.board.size_px[1] * 0.5, HOVER_M)
        self.rest_cm = arm.reach_volume.clamp(rest)
        self.plane = plane or world.plane
        self.mode = WorkspaceMode(self.plane, layout, self.rest_cm, config)
        self.reacher = SimReacher(world, self.run, layout, pattern)
        self.selections: deque[Selection] = deque(maxlen=2000)
        self._last_refusal: str | None = None
        self._watchdog_tripped = False
        self._lock = threading.RLock()
        self._started = False
        # Every stream the run produces goes here too (the session's recording), when set.
        self.log: RunLog | None = None

    # -- driving --------------------------------------------------------------------------------
    def start(self) -> None:
        with self._lock:
            t = self.world.clock.now()
            self.supervisor.reset_watchdog()
            self.supervisor.gaze_seen(t)
            self.run.start(t)
            self._started = True

    @property
    def finished(self) -> bool:
        return self.run.phase is RunPhase.DONE

    def step(self, dt_s: float = CONTROL_DT_S) -> None:
        """Let ``dt_s`` of simulated time pass and act on what happened in it."""
        with self._lock:
            if not self._started:
                self.start()
            if self.finished:
                return
            world = self.world
            t = world.clock.now() + dt_s
            world.advance_to(t)
            self.reacher.step(t)
            log = self.log
            intents: list[WorkspaceIntent] = []
            for sample in world.tracker.poll():
                if log is not None:
                    log.plane_gaze(sample)
                if sample.valid:
                    self.supervisor.gaze_seen(sample.t_s)
                if self.subroutine is not Subroutine.WITHOUT_ROBOT:
                    intents += self.mode.on_sample(sample)
            arm_state = world.arm.state()
            if log is not None:
                log.arm_state(arm_state)
            if self.subroutine is not Subroutine.WITHOUT_ROBOT:
                intents += self.mode.on_arm_state(arm_state)
            self._watchdog(t)
            for intent in intents:
                self._execute(intent)
            for selection in self.mode.poll_selections():
                self.selections.append(selection)
                if log is not None:
                    log.selection(selection)
                if selection.accepted and selection.kind == "button":
                    self.reacher.heard(t, selection.name)
            self.run.update(t, *self.reacher.hand_px(t))

    def run_to_end(self, max_s: float = 3600.0) -> RunResult:
        """Step in simulated time until the subroutine is done (tests, benchmarks)."""
        t_end = self.world.clock.now() + max_s
        while not self.finished:
            if self.world.clock.now() > t_end:
                raise TimeoutError(f"the subroutine did not finish within {max_s:.0f} s of simulated time")
            self.step()
        return self.run.result()

    def emergency_stop(self) -> None:
        """Latches in the supervisor; the arm holds where it is, from any thread."""
        self.supervisor.emergency_stop()
        self.world.arm.stop()

    def reset_emergency_stop(self) -> None:
        with self._lock:
            self.supervisor.reset_emergency_stop()
            self.world.arm.resume()

    # -- internals --------------------------------------------------------------------------------
    def _execute(self, intent: WorkspaceIntent) -> None:
        arm = self.world.arm
        if isinstance(intent, Stop):
            arm.stop()
            return
        if not isinstance(intent, MoveTo):
            return
        verdict = self.supervisor.check_move(intent)
        if not isinstance(verdict, Approved):
            self._last_refusal = verdict.reason
            log.info("reach refused: %s", verdict.reason)
            for follow in self.mode.on_refused(intent.t_s, verdict.reason):
                if isinstance(follow, Stop):
                    arm.stop()
            return
        if arm.state().stopped:
            arm.resume()
        arm.send(ArmCommand(intent.t_s, verdict.xyz_cm, None, verdict.max_speed_cm_s))

    def _watchdog(self, t_s: float) -> None:
        if self.subroutine is Subroutine.WITHOUT_ROBOT:
            return
        stale = self.supervisor.gaze_stale(t_s)
        if stale and not self._watchdog_tripped:
            self._watchdog_tripped = True
            self.world.arm.stop()
            log.info("no valid gaze for %.1f s: arm held", self.supervisor.watchdog_s)
        elif not stale:
            self._watchdog_tripped = False

    # -- state for the console ------------------------------------------------------------------
    def state(self) -> ReachingState:
        with self._lock:
            t = self.world.clock.now()
            lit = self.run.lit
            done, total = self.run.progress
            snap = self.mode.snapshot()
            return ReachingState(
                int(self.subroutine),
                t,
                self.run.phase.value,
                snap.phase.value if self.subroutine is not Subroutine.WITHOUT_ROBOT else Phase.IDLE.value,
                lit.name if lit is not None else None,
                done,
                total,
                snap.last_gaze_px,
                self.reacher.hand_px(t),
                self.world.arm.state().ee_xyz_cm,
                len(snap.sequence),
                self.supervisor.estopped,
                self._last_refusal,
                tuple(self.run.results),
            )


class ReachingRunner:
    """Paces a session to the wall clock in its own thread (the console's simulated rig)."""

    def __init__(
        self,
        session: ReachingSession,
        time_scale: float = 1.0,
        on_done: Callable[[RunResult], None] | None = None,
        on_end: Callable[[str], None] | None = None,
    ) -> None:
        """``on_done``: the result of a run that finished; ``on_end``: how the thread ended
        (finished, stopped or error), after ``on_done``, whatever happened."""
        self.session = session
        self.time_scale = time_scale
        self._on_done = on_done
        self._on_end = on_end
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="reaching", daemon=True)
        self.error: str | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _loop(self) -> None:
        s = self.session
        wall0 = time.monotonic()
        sim0 = s.world.clock.now()
        ended = "stopped"
        try:
            s.start()
            while not self._stop.is_set() and not s.finished:
                target = sim0 + (time.monotonic() - wall0) * self.time_scale
                while s.world.clock.now() < target and not s.finished and not self._stop.is_set():
                    s.step()
                time.sleep(CONTROL_DT_S / 2)
            if s.finished and not self._stop.is_set():
                ended = "finished"
                if self._on_done is not None:
                    self._on_done(s.run.result())
        except Exception as exc:  # the arm must not be left moving on a failure
            log.exception("reaching run failed")
            self.error = f"{type(exc).__name__}: {exc}"
            ended = "error"
            s.emergency_stop()
        finally:
            if self._on_end is not None:
                try:
                    self._on_end(ended)
                except Exception:
                    log.exception("recording the end of the reaching run failed")


def _check_apart(layout: ButtonLayout, panel: TargetPanel) -> None:
    """No lit target may overlap a gaze button: looking at the target would press it."""
    for b in layout.buttons:
        for t in panel.targets:
            if (
                b.x_px - t.radius_px < t.x_px < b.x_px + b.width_px + t.radius_px
                and b.y_px - t.radius_px < t.y_px < b.y_px + b.height_px + t.radius_px
            ):
                raise InputDataError(
                    f"target {t.name!r} overlaps the gaze button {b.name!r}: looking at the target would press "
                    "the button; move one of them"
                )


class ReachingService:
    """The console's guided-reaching experiment: layouts per study, one run at a time on the
    simulated rig, results stored per study and participant when a run finishes."""

    def __init__(
        self,
        store: Store,
        settings: ReachingSettings | None = None,
        *,
        time_scale: float = 1.0,
        run_logs: RunLogFactory | None = None,
    ) -> None:
        """``run_logs``: where each run's streams and boundaries are filed (the sessions)."""
        self.store = store
        self.settings = settings or ReachingSettings()
        self.time_scale = time_scale
        self.run_logs = run_logs
        self._log: RunLog | None = None
        self.panel = default_panel()
        self._lock = threading.Lock()
        self._runner: ReachingRunner | None = None
        self._context: tuple[int, int, int] | None = None  # study, participant, subroutine
        self._last_saved: int | None = None
        self._saved_error: str | None = None
        self._ended_by: str | None = None
        self._run_number = 0  # which run the state is about (selection cursors restart with it)
        self._estop_latched = False  # survives the run it stopped: no new run until reset

    # -- layouts ----------------------------------------------------------------------------
    def layout(self, study_id: int) -> ButtonLayout:
        stored = self.store.button_layout(study_id)
        if stored is None:
            return ButtonLayout.paper_default(BOARD.size_px)
        return ButtonLayout.from_dict(stored)

    def save_layout(self, study_id: int, data: dict[str, Any]) -> ButtonLayout:
        layout = ButtonLayout.from_dict(data)  # validated: InputDataError names the problem
        if tuple(layout.plane_size_px) != tuple(BOARD.size_px):
            raise InputDataError(
                f"the layout is for a {tuple(layout.plane_size_px)} px plane; this workspace is {BOARD.size_px} px"
            )
        _check_apart(layout, self.target_panel(study_id))
        self.store.set_button_layout(study_id, layout.to_dict())
        return layout

    # -- the target panel -----------------------------------------------------------------------
    def target_panel(self, study_id: int) -> TargetPanel:
        stored = self.store.target_panel(study_id)
        return self.panel if stored is None else TargetPanel.from_dict(stored)

    def save_target_panel(self, study_id: int, data: dict[str, Any]) -> TargetPanel:
        panel = TargetPanel.from_dict(data)  # validated: inside the plane, no overlaps, unique names
        if tuple(panel.plane_size_px) != tuple(BOARD.size_px):
            raise InputDataError(
                f"the targets are for a {tuple(panel.plane_size_px)} px plane; this workspace is {BOARD.size_px} px"
            )
        if len(panel.targets) < 3:
            raise InputDataError(
                "the experiment needs at least three targets (a pattern and targets between)"
            )
        _check_apart(self.layout(study_id), panel)
        self.store.set_target_panel(study_id, panel.to_dict())
        return panel

    # -- the workspace plane --------------------------------------------------------------------
    def plane(self, study_id: int) -> WorkspacePlane | None:
        """The study's measured plane, or None (the rig's nominal plane is used)."""
        stored = self.store.workspace_plane(study_id)
        return None if stored is None else WorkspacePlane.from_dict(stored[0])

    def measure_plane(self, study_id: int, *, noise_mm: float = 2.0) -> CornerFit:
        """Touch the board's corners with the arm, fit T_WS^B (Kabsch) and store it for the
        study. Refused while a run is in progress (the arm is in use)."""
        self.store.get_study(study_id)
        with self._lock:
            if self._runner is not None and self._runner.alive:
                raise ConflictError("a reaching run is in progress: stop it before measuring the plane")
            world = ReachingWorld(seed=self.settings.participant_seed)
            corners = world.touch_corners(noise_mm=noise_mm, seed=study_id)
            fit = fit_plane_from_corners(corners, world.board.size_px)
            self.store.set_workspace_plane(
                study_id, fit.plane.to_dict(), fit.residual_rms_m, fit.residual_max_m
            )
            return fit

    # -- runs ---------------------------------------------------------------------------------
    def start(self, study_id: int, participant_id: int, subroutine: int) -> ReachingState:
        self.store.get_study(study_id)
        self.store.active_participant(participant_id)
        try:
            sub = Subroutine(subroutine)
        except ValueError:
            raise InputDataError(f"subroutine must be 1, 2 or 3, got {subroutine}") from None
        with self._lock:
            if self._runner is not None and self._runner.alive:
                raise ConflictError("a reaching run is in progress: stop it or let it finish first")
            if self._estop_latched:
                raise ConflictError(
                    "the emergency stop is active: reset it when it is safe, then start the run"
                )
            cfg = self.settings
            world = ReachingWorld(seed=cfg.participant_seed)
            panel = self.target_panel(study_id)
            pattern = panel.pattern()
            order = schedule(
                len(panel.targets),
                pattern=pattern,
                cycles=cfg.cycles,
                blocks=cfg.blocks,
                random_between=cfg.random_between,
                seed=participant_id,
            )
            session = ReachingSession(
                world,
                panel,
                order,
                sub,
                self.layout(study_id),
                pattern=pattern,
                timeout_s=cfg.timeout_s,
            )
            self._context = (study_id, participant_id, int(sub))
            self._saved_error = None
            self._last_saved = None
            self._ended_by = None
            self._run_number += 1
            self._log = None
            if self.run_logs is not None:
                try:
                    self._log = session.log = self.run_logs(study_id, participant_id, int(sub), session)
                except Exception:  # the run goes ahead; the session's log says what is missing
                    log.exception("could not file the reaching run in the participant's session")
            self._runner = ReachingRunner(session, self.time_scale, on_done=self._save, on_end=self._ended)
            self._runner.start()
            return session.state()

    def _save(self, result: RunResult) -> None:
        assert self._context is not None
        study_id, participant_id, _ = self._context
        run_log = self._log
        started_at = run_log.started_at if run_log is not None else None
        try:
            self._last_saved = self.store.add_reaching_run(
                study_id, participant_id, result.to_dict(), started_at=started_at
            ).id
        except Exception as exc:  # reported in the state; the run itself is over
            log.exception("could not store the reaching run")
            self._saved_error = str(exc)

    def _ended(self, how: str) -> None:
        """The runner's thread is ending: tell the session's log how (a stop says which)."""
        runner, run_log = self._runner, self._log
        if run_log is None or runner is None:
            return
        session = runner.session
        ended_by = self._ended_by if how == "stopped" and self._ended_by else how
        result = session.run.result() if how == "finished" else None
        saved = self._last_saved if how == "finished" else None
        run_log.ended(ended_by, session.world.clock.now(), result, saved, runner.error)

    def stop(self) -> None:
        """Abandon the run (nothing is stored); the arm holds."""
        with self._lock:
            runner = self._runner
        if runner is not None and runner.alive:
            self._ended_by = "stopped"
        if runner is not None:
            runner.session.world.arm.stop()
            runner.stop()

    def emergency_stop(self) -> None:
        """Halt the arm at once (latched) and abandon the run: a run that was stopped for
        safety is not a result (nothing is stored; ``ended_by`` says why it ended)."""
        self._estop_latched = True
        runner = self._runner
        if runner is not None:
            runner.session.emergency_stop()
            if runner.alive:
                self._ended_by = "emergency stop"
                runner.stop()

    def reset_emergency_stop(self) -> None:
        runner = self._runner
        if runner is not None:
            runner.session.reset_emergency_stop()
        self._estop_latched = False

    def state(self) -> ReachingState | None:
        runner = self._runner
        return None if runner is None else runner.session.state()

    def device_statuses(self) -> list[DeviceStatus]:
        session = self.session
        if session is None:
            return []
        return [session.world.arm.status(), session.world.tracker.status()]

    @property
    def session(self) -> ReachingSession | None:
        """The session of the current or last run (the 3-D view shows it until the next)."""
        runner = self._runner
        return None if runner is None else runner.session

    @property
    def running(self) -> bool:
        runner = self._runner
        return runner is not None and runner.alive

    def status(self) -> dict[str, Any]:
        runner = self._runner
        return {
            "running": runner is not None and runner.alive,
            "error": None if runner is None else runner.error,
            "saved_run_id": self._last_saved,
            "save_error": self._saved_error,
            "run_number": self._run_number,
            "estopped": self._estop_latched,
            "study_id": None if self._context is None else self._context[0],
            "participant_id": None if self._context is None else self._context[1],
            "ended_by": self._ended_by if runner is not None and not runner.alive else None,
        }

    def selections_since(self, t_s: float | None) -> list[Selection]:
        """The run's selections after ``t_s`` (simulated s; None: all of them), for the beep;
        each client keeps its own cursor, so two open consoles both hear every selection."""
        runner = self._runner
        if runner is None:
            return []
        return [s for s in tuple(runner.session.selections) if t_s is None or s.t_s > t_s]

    def close(self) -> None:
        self.stop()
