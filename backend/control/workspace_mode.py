"""The workspace interaction mode of paper 001: gaze on a plane -> reach targets, L / S / RP.

Pipeline (``WorkspaceMode``): plane gaze samples -> ``StreamingDetector`` (I-VT as the
paper, or ``best``) -> final per-sample labels -> ``DwellSelector``s (one per distinct
dwell time, Midas-touch protection: every sample of the group within a radius) -> a
fixation group that qualifies becomes an *event* of the state machine below:

- on a button whose dwell time it has lasted: that button (L, S, RP or a custom one);
- elsewhere on the plane, once it has lasted ``target_dwell_s``: a reach target, mapped to
  the base frame by eq. 5 (``WorkspacePlane.to_base``), ``target_height_m`` above the plane.

Paper 001 sec. II-C: "At every control loop iteration, the robot compares the position of
its end-effector with the last fixation group set as target pose. When these values
differ, the memorization of a new target pose is inhibited." Here: a new target is
ignored while the end point is farther than ``arrival_tolerance_m`` from the last one
(``Arrived`` comes from ``on_arm_state``); S, RP and L always work.

The state machine is pure: ``transition(state, event, policy) -> Step`` looks the handler
up in ``TRANSITIONS`` (one row per phase and event) and returns the new state, the
intents for the arm and what to tell the participant. Its phases:

  IDLE       nothing to do (arrived, or stopped)
  REACHING   on the way to a gaze target
  LEARNING   L pressed: targets are reached and recorded, until L again
  REPLAYING  the recorded sequence, in a loop (a pause at each target), until S or RP
  RESTING    on the way to (or at) the resting position

Choices the paper leaves open, made here: S during learning discards the recording; RP
during learning or replay ends them and goes to rest; L during replay is ignored (S
first); L again with nothing recorded returns to IDLE; a refused move (safety
supervisor) voids its target (and ends a replay); the arm stopping by itself (emergency
stop, watchdog) returns to IDLE. The intents are ``backend.control.intents`` ``MoveTo``
and ``Stop``: the runtime passes each MoveTo through the ``SafetySupervisor`` and sends it
to the ``ArmDevice`` (resuming it first if it is stopped), and calls ``on_refused`` when
the supervisor says no; ``Stop`` is ``arm.stop()``.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal

from backend.control.buttons import DWELL_MAX_S, DWELL_MIN_S, ButtonAction, ButtonLayout, GazeButton
from backend.control.intents import MoveTo, Stop
from backend.control.workspace import WorkspacePlane
from backend.errors import InputDataError
from backend.gaze.detection import DetectorConfig, StreamingDetector, Units
from backend.gaze.groups import DwellSelection, DwellSelector
from backend.types import ArmState, PlaneGazeSample, Vec3

log = logging.getLogger(__name__)

WorkspaceIntent = MoveTo | Stop


class Phase(enum.Enum):
    IDLE = "idle"
    REACHING = "reaching"
    LEARNING = "learning"
    REPLAYING = "replaying"
    RESTING = "resting"


# -- events (the state machine's inputs) ------------------------------------------------------
@dataclass(frozen=True, slots=True)
class TargetFixated:
    """A fixation group on the plane, off the buttons, that lasted the target dwell."""

    t_s: float
    xyz_cm: Vec3  # in the base frame (eq. 5)
    px: tuple[float, float]


@dataclass(frozen=True, slots=True)
class LearnPressed:
    t_s: float
    button: str = "L"


@dataclass(frozen=True, slots=True)
class StopPressed:
    t_s: float
    button: str = "S"


@dataclass(frozen=True, slots=True)
class RestPressed:
    t_s: float
    button: str = "RP"


@dataclass(frozen=True, slots=True)
class CustomPressed:
    t_s: float
    button: str


@dataclass(frozen=True, slots=True)
class Arrived:
    """The end point is within the tolerance of the last target."""

    t_s: float


@dataclass(frozen=True, slots=True)
class ArmHalted:
    """The arm reports itself stopped (emergency stop, watchdog, fault)."""

    t_s: float


@dataclass(frozen=True, slots=True)
class MoveRefused:
    """The safety supervisor refused the last MoveTo."""

    t_s: float
    reason: str


@dataclass(frozen=True, slots=True)
class Tick:
    """Time passes (the control loop's rate): replay pauses run out."""

    t_s: float


Event = (
    TargetFixated
    | LearnPressed
    | StopPressed
    | RestPressed
    | CustomPressed
    | Arrived
    | ArmHalted
    | MoveRefused
    | Tick
)
EVENT_TYPES: tuple[type, ...] = (
    TargetFixated,
    LearnPressed,
    StopPressed,
    RestPressed,
    CustomPressed,
    Arrived,
    ArmHalted,
    MoveRefused,
    Tick,
)


# -- state, policy, outputs -------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ModeState:
    """Everything the state machine remembers."""

    phase: Phase = Phase.IDLE
    goal_cm: Vec3 | None = None  # the last target pose sent (None: none pending)
    goal_set_s: float = -math.inf
    arrived: bool = True  # at goal_cm (or no goal)
    recording: tuple[Vec3, ...] = ()  # LEARNING: the targets so far
    sequence: tuple[Vec3, ...] = ()  # the learned loop (kept after S, for display)
    replay_next: int = 0  # REPLAYING: index of the next target
    replay_due_s: float | None = None  # REPLAYING: when to move on (None: waiting for arrival)


@dataclass(frozen=True, slots=True)
class Policy:
    """The constants the transitions need (cm and s)."""

    rest_xyz_cm: Vec3
    arrival_tolerance_cm: float = 1.0
    replay_pause_s: float = 1.0
    # After this long without arriving, a new target is accepted again (None: never, as the
    # paper; S always clears the way).
    inhibit_timeout_s: float | None = None


SelectionKind = Literal["button", "target"]


@dataclass(frozen=True, slots=True)
class Selection:
    """What the participant selected, for the console's audio confirmation. ``accepted``
    False: selected but without effect (a target while the arm is still moving, L during
    replay)."""

    t_s: float
    kind: SelectionKind
    name: str  # the button's name, or "target"
    accepted: bool
    xyz_cm: Vec3 | None = None
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Notice:
    """A line for the operator's log."""

    t_s: float
    kind: str
    detail: str


@dataclass(frozen=True, slots=True)
class Step:
    state: ModeState
    intents: tuple[WorkspaceIntent, ...] = ()
    selections: tuple[Selection, ...] = ()
    notices: tuple[Notice, ...] = ()


Handler = Callable[[ModeState, Event, Policy], Step]


def _fmt(p: Vec3) -> str:
    return f"({p.x:.1f}, {p.y:.1f}, {p.z:.1f}) cm"


def _button(e: Event) -> str:
    return getattr(e, "button", "?")


def inhibited(state: ModeState, t_s: float, policy: Policy) -> bool:
    """Paper 001: a new target pose is inhibited while the end effector is away from the last one."""
    if state.goal_cm is None or state.arrived:
        return False
    timeout = policy.inhibit_timeout_s
    return timeout is None or t_s - state.goal_set_s < timeout


def _go(state: ModeState, t_s: float, xyz: Vec3, **changes: object) -> ModeState:
    return dataclasses.replace(state, goal_cm=xyz, goal_set_s=t_s, arrived=False, **changes)  # type: ignore[arg-type]


# -- handlers ------------------------------------------------------------------------------------
def _target_checks(s: ModeState, e: TargetFixated, p: Policy) -> Step | None:
    """The guards on a new target: inhibited while moving, pointless where the arm already is."""
    if inhibited(s, e.t_s, p):
        return Step(
            s,
            selections=(Selection(e.t_s, "target", "target", False, e.xyz_cm, "the arm is still moving"),),
            notices=(
                Notice(e.t_s, "inhibited", f"target {_fmt(e.xyz_cm)} ignored: the arm is still on its way"),
            ),
        )
    if s.goal_cm is not None and s.goal_cm.distance_to(e.xyz_cm) <= p.arrival_tolerance_cm:
        return Step(s, notices=(Notice(e.t_s, "ignored", "target where the arm already is"),))
    return None


def _reach(s: ModeState, e: Event, p: Policy) -> Step:
    assert isinstance(e, TargetFixated)
    if (guarded := _target_checks(s, e, p)) is not None:
        return guarded
    return Step(
        _go(s, e.t_s, e.xyz_cm, phase=Phase.REACHING),
        (MoveTo(e.t_s, e.xyz_cm, None),),
        (Selection(e.t_s, "target", "target", True, e.xyz_cm),),
        (Notice(e.t_s, "target", f"reaching {_fmt(e.xyz_cm)}"),),
    )


def _learn_target(s: ModeState, e: Event, p: Policy) -> Step:
    assert isinstance(e, TargetFixated)
    if (guarded := _target_checks(s, e, p)) is not None:
        return guarded
    recording = (*s.recording, e.xyz_cm)
    return Step(
        _go(s, e.t_s, e.xyz_cm, recording=recording),
        (MoveTo(e.t_s, e.xyz_cm, None),),
        (Selection(e.t_s, "target", "target", True, e.xyz_cm, f"learned target {len(recording)}"),),
        (Notice(e.t_s, "target", f"learning target {len(recording)}: {_fmt(e.xyz_cm)}"),),
    )


def _target_while_replaying(s: ModeState, e: Event, p: Policy) -> Step:
    assert isinstance(e, TargetFixated)
    return Step(
        s,
        selections=(Selection(e.t_s, "target", "target", False, e.xyz_cm, "replaying: look at S to stop"),),
        notices=(Notice(e.t_s, "ignored", "target ignored while the learned sequence replays"),),
    )


def _start_learning(s: ModeState, e: Event, p: Policy) -> Step:
    # A reach under way goes on (its target is not part of the recording).
    return Step(
        dataclasses.replace(s, phase=Phase.LEARNING, recording=()),
        selections=(Selection(e.t_s, "button", _button(e), True, None, "learning started"),),
        notices=(Notice(e.t_s, "learning", "learning: look at the targets in order, then at L again"),),
    )


def _finish_learning(s: ModeState, e: Event, p: Policy) -> Step:
    if not s.recording:
        phase = Phase.IDLE if s.arrived else Phase.REACHING
        return Step(
            dataclasses.replace(s, phase=phase),
            selections=(Selection(e.t_s, "button", _button(e), True, None, "nothing learned"),),
            notices=(Notice(e.t_s, "learned", "learning ended with no targets: nothing to replay"),),
        )
    seq = s.recording
    due = e.t_s + p.replay_pause_s if s.arrived else None
    replaying = dataclasses.replace(
        s, phase=Phase.REPLAYING, sequence=seq, recording=(), replay_next=0, replay_due_s=due
    )
    step = Step(
        replaying,
        selections=(Selection(e.t_s, "button", _button(e), True, None, f"learned {len(seq)} targets"),),
        notices=(Notice(e.t_s, "learned", f"learned {len(seq)} targets: replaying them in a loop until S"),),
    )
    return _chain(step, _replay_tick(replaying, Tick(e.t_s), p))


def _learn_while_replaying(s: ModeState, e: Event, p: Policy) -> Step:
    return Step(
        s,
        selections=(Selection(e.t_s, "button", _button(e), False, None, "replaying: look at S first"),),
        notices=(Notice(e.t_s, "ignored", "L ignored while replaying: stop the loop with S first"),),
    )


def _stop(s: ModeState, e: Event, p: Policy) -> Step:
    what = {
        Phase.LEARNING: "learning discarded, arm holds",
        Phase.REPLAYING: "replay stopped, arm holds",
    }.get(s.phase, "arm holds")
    return Step(
        dataclasses.replace(
            s, phase=Phase.IDLE, goal_cm=None, arrived=True, recording=(), replay_next=0, replay_due_s=None
        ),
        (Stop(e.t_s, f"{_button(e)} button selected"),),
        (Selection(e.t_s, "button", _button(e), True, None, what),),
        (Notice(e.t_s, "stopped", what),),
    )


def _rest(s: ModeState, e: Event, p: Policy) -> Step:
    ended = {Phase.LEARNING: "; learning discarded", Phase.REPLAYING: "; replay stopped"}.get(s.phase, "")
    rest = p.rest_xyz_cm
    return Step(
        _go(s, e.t_s, rest, phase=Phase.RESTING, recording=(), replay_next=0, replay_due_s=None),
        (MoveTo(e.t_s, rest, None),),
        (Selection(e.t_s, "button", _button(e), True, rest, "to the resting position"),),
        (Notice(e.t_s, "resting", f"to the resting position {_fmt(rest)}{ended}"),),
    )


def _custom(s: ModeState, e: Event, p: Policy) -> Step:
    return Step(
        s,
        selections=(Selection(e.t_s, "button", _button(e), True),),
        notices=(Notice(e.t_s, "button", f"{_button(e)} selected"),),
    )


def _arrived(s: ModeState, e: Event, p: Policy) -> Step:
    phase = Phase.IDLE if s.phase is Phase.REACHING else s.phase
    return Step(
        dataclasses.replace(s, arrived=True, phase=phase),
        notices=(Notice(e.t_s, "arrived", "at the target"),),
    )


def _replay_arrived(s: ModeState, e: Event, p: Policy) -> Step:
    waiting = dataclasses.replace(s, arrived=True, replay_due_s=e.t_s + p.replay_pause_s)
    return _chain(
        Step(waiting, notices=(Notice(e.t_s, "arrived", "at a learned target"),)),
        _replay_tick(waiting, Tick(e.t_s), p),
    )


def _replay_tick(s: ModeState, e: Event, p: Policy) -> Step:
    """Move on to the next learned target once the pause has run out (targets where the arm
    already is are skipped: a one-target loop just holds there)."""
    if s.replay_due_s is None or e.t_s < s.replay_due_s or not s.sequence:
        return Step(s)
    n = len(s.sequence)
    for k in range(n):
        i = (s.replay_next + k) % n
        target = s.sequence[i]
        if s.goal_cm is None or s.goal_cm.distance_to(target) > p.arrival_tolerance_cm:
            return Step(
                _go(s, e.t_s, target, replay_next=(i + 1) % n, replay_due_s=None),
                (MoveTo(e.t_s, target, None),),
                notices=(Notice(e.t_s, "replay", f"learned target {i + 1} of {n}: {_fmt(target)}"),),
            )
    return Step(dataclasses.replace(s, replay_due_s=None))


def _halted(s: ModeState, e: Event, p: Policy) -> Step:
    return Step(
        dataclasses.replace(
            s, phase=Phase.IDLE, goal_cm=None, arrived=True, recording=(), replay_next=0, replay_due_s=None
        ),
        notices=(Notice(e.t_s, "halted", f"the arm stopped by itself while {s.phase.value}: mode idle"),),
    )


def _refused(s: ModeState, e: Event, p: Policy) -> Step:
    assert isinstance(e, MoveRefused)
    cleared = dataclasses.replace(s, goal_cm=None, arrived=True)
    if s.phase is Phase.LEARNING:
        recording = s.recording
        if recording and s.goal_cm is not None and recording[-1] == s.goal_cm:
            recording = recording[:-1]
        return Step(
            dataclasses.replace(cleared, recording=recording),
            notices=(Notice(e.t_s, "refused", f"{e.reason}; that target is not learned"),),
        )
    if s.phase is Phase.REPLAYING:
        return Step(
            dataclasses.replace(cleared, phase=Phase.IDLE, replay_next=0, replay_due_s=None),
            notices=(Notice(e.t_s, "refused", f"{e.reason}; replay stopped"),),
        )
    return Step(dataclasses.replace(cleared, phase=Phase.IDLE), notices=(Notice(e.t_s, "refused", e.reason),))


def _nothing(s: ModeState, e: Event, p: Policy) -> Step:
    return Step(s)


def _chain(first: Step, second: Step) -> Step:
    return Step(
        second.state,
        first.intents + second.intents,
        first.selections + second.selections,
        first.notices + second.notices,
    )


TRANSITIONS: Mapping[tuple[Phase, type], Handler] = {
    # phase, event            handler (next phase)
    (Phase.IDLE, TargetFixated): _reach,  # REACHING
    (Phase.IDLE, LearnPressed): _start_learning,  # LEARNING
    (Phase.IDLE, StopPressed): _stop,  # IDLE, Stop
    (Phase.IDLE, RestPressed): _rest,  # RESTING
    (Phase.IDLE, CustomPressed): _custom,
    (Phase.IDLE, Arrived): _arrived,
    (Phase.IDLE, ArmHalted): _nothing,  # our own S, or already idle
    (Phase.IDLE, MoveRefused): _refused,
    (Phase.IDLE, Tick): _nothing,
    (Phase.REACHING, TargetFixated): _reach,  # inhibited until arrival, then REACHING the new one
    (Phase.REACHING, LearnPressed): _start_learning,  # LEARNING, the reach goes on
    (Phase.REACHING, StopPressed): _stop,  # IDLE, Stop
    (Phase.REACHING, RestPressed): _rest,  # RESTING
    (Phase.REACHING, CustomPressed): _custom,
    (Phase.REACHING, Arrived): _arrived,  # IDLE
    (Phase.REACHING, ArmHalted): _halted,  # IDLE
    (Phase.REACHING, MoveRefused): _refused,  # IDLE
    (Phase.REACHING, Tick): _nothing,
    (Phase.LEARNING, TargetFixated): _learn_target,  # recorded and reached (inhibited while moving)
    (Phase.LEARNING, LearnPressed): _finish_learning,  # REPLAYING, or IDLE when nothing was recorded
    (Phase.LEARNING, StopPressed): _stop,  # IDLE, recording discarded, Stop
    (Phase.LEARNING, RestPressed): _rest,  # RESTING, recording discarded
    (Phase.LEARNING, CustomPressed): _custom,
    (Phase.LEARNING, Arrived): _arrived,  # LEARNING
    (Phase.LEARNING, ArmHalted): _halted,  # IDLE, recording discarded
    (Phase.LEARNING, MoveRefused): _refused,  # LEARNING, the refused target not recorded
    (Phase.LEARNING, Tick): _nothing,
    (Phase.REPLAYING, TargetFixated): _target_while_replaying,  # ignored
    (Phase.REPLAYING, LearnPressed): _learn_while_replaying,  # ignored
    (Phase.REPLAYING, StopPressed): _stop,  # IDLE, Stop
    (Phase.REPLAYING, RestPressed): _rest,  # RESTING
    (Phase.REPLAYING, CustomPressed): _custom,
    (Phase.REPLAYING, Arrived): _replay_arrived,  # pause, then the next learned target
    (Phase.REPLAYING, ArmHalted): _halted,  # IDLE
    (Phase.REPLAYING, MoveRefused): _refused,  # IDLE
    (Phase.REPLAYING, Tick): _replay_tick,  # the next learned target when the pause is over
    (Phase.RESTING, TargetFixated): _reach,  # inhibited until at rest, then REACHING
    (Phase.RESTING, LearnPressed): _start_learning,  # LEARNING
    (Phase.RESTING, StopPressed): _stop,  # IDLE, Stop
    (Phase.RESTING, RestPressed): _rest,  # RESTING (again)
    (Phase.RESTING, CustomPressed): _custom,
    (Phase.RESTING, Arrived): _arrived,  # RESTING, at rest
    (Phase.RESTING, ArmHalted): _halted,  # IDLE
    (Phase.RESTING, MoveRefused): _refused,  # IDLE
    (Phase.RESTING, Tick): _nothing,
}


def transition(state: ModeState, event: Event, policy: Policy) -> Step:
    """The pure transition function: one event, the new state and what it causes."""
    return TRANSITIONS[(state.phase, type(event))](state, event, policy)


# -- the mode ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class WorkspaceModeConfig:
    """Detection, dwell and arrival settings (units in the names)."""

    rate_hz: float = 55.0  # the tracker's nominal rate (the detector's windows are in samples)
    method: Literal["ivt", "best"] = "ivt"  # paper 001 uses I-VT (100 / 300 deg/s)
    # Eye to plane distance, for thresholds in degrees (flat plane, eye on its centre normal).
    # None: pixels, and the detector reads its deg/s thresholds as px/s (suits only a coarse
    # pixel matrix; give dwell_radius_px).
    viewing_distance_m: float | None = 0.5
    target_dwell_s: float = 1.0
    dwell_radius_deg: float = 1.0  # Midas touch: every sample of the group within this of its centroid
    dwell_radius_px: float | None = None  # overrides dwell_radius_deg
    target_height_m: float = 0.0  # hover above the plane, towards the participant
    arrival_tolerance_m: float = 0.01
    replay_pause_s: float = 1.0
    inhibit_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if not DWELL_MIN_S <= self.target_dwell_s <= DWELL_MAX_S:
            raise InputDataError(
                f"target_dwell_s must be {DWELL_MIN_S}-{DWELL_MAX_S} s, got {self.target_dwell_s}"
            )
        if self.viewing_distance_m is None and self.dwell_radius_px is None:
            raise InputDataError("without a viewing distance, give dwell_radius_px")
        for name in ("viewing_distance_m", "dwell_radius_px", "inhibit_timeout_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputDataError(f"{name} must be positive, got {v}")
        for name in ("dwell_radius_deg", "arrival_tolerance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputDataError(f"{name} must be positive, got {v}")
        if not (math.isfinite(self.replay_pause_s) and self.replay_pause_s >= 0):
            raise InputDataError(f"replay_pause_s must be >= 0, got {self.replay_pause_s}")
        if not math.isfinite(self.target_height_m):
            raise InputDataError("target_height_m must be finite")


@dataclass(frozen=True, slots=True)
class WorkspaceSnapshot:
    phase: Phase
    goal_cm: Vec3 | None
    recording: tuple[Vec3, ...]
    sequence: tuple[Vec3, ...]
    dwell_progress: float  # 0..1, the fullest dwell in progress
    last_gaze_px: tuple[float, float] | None
    notices: tuple[Notice, ...]


class WorkspaceMode:
    """Drives the state machine from plane gaze samples and arm states.

    ``on_sample`` (gaze loop) and ``on_arm_state`` (control loop) return the intents to
    send; ``on_refused`` when the safety supervisor refused one; ``poll_selections`` for
    the console's audio confirmation. A lock keeps the two loops consistent.
    """

    def __init__(
        self,
        plane: WorkspacePlane,
        layout: ButtonLayout,
        rest_xyz_cm: Vec3,
        config: WorkspaceModeConfig | None = None,
    ) -> None:
        if tuple(layout.plane_size_px) != tuple(plane.size_px):
            raise InputDataError(
                f"the button layout is for a {layout.plane_size_px} px plane, the workspace is {plane.size_px} px"
            )
        self.plane = plane
        self.layout = layout
        self.config = cfg = config or WorkspaceModeConfig()
        self.policy = Policy(
            Vec3(*rest_xyz_cm), cfg.arrival_tolerance_m * 100.0, cfg.replay_pause_s, cfg.inhibit_timeout_s
        )
        if cfg.viewing_distance_m is not None:
            size_cm = (plane.size_m[0] * 100.0, plane.size_m[1] * 100.0)
            units = Units.screen(plane.size_px, size_cm, cfg.viewing_distance_m * 100.0)
        else:
            units = Units.pixels()
            log.warning("workspace mode: %s", units.note)
        self.detector_config = DetectorConfig(cfg.method, cfg.rate_hz, units)
        if cfg.dwell_radius_px is not None:
            radius_px = cfg.dwell_radius_px
        else:
            radius_px = cfg.dwell_radius_deg / units.deg_per_unit_at_centre()
        self.dwell_radius_px = radius_px
        self._detector = StreamingDetector(self.detector_config)
        dwells = sorted({*layout.dwell_times_s, cfg.target_dwell_s})
        self._selectors = {d: DwellSelector(cfg.rate_hz, d, radius_px) for d in dwells}
        self._pending: deque[tuple[float, float, float]] = deque()
        self._next_index = 0
        self._last_t = -math.inf
        self._last_gaze: tuple[float, float] | None = None
        self._state = ModeState()
        self._ee_cm: Vec3 | None = None
        self._arm_stopped = False
        self._selections: deque[Selection] = deque(maxlen=1000)
        self._notices: deque[Notice] = deque(maxlen=100)
        self._lock = threading.Lock()

    # -- inputs --------------------------------------------------------------------------------
    def on_sample(self, sample: PlaneGazeSample) -> list[WorkspaceIntent]:
        """One plane gaze sample; the intents it caused (usually none)."""
        with self._lock:
            if not sample.t_s > self._last_t or not math.isfinite(sample.t_s):
                log.warning(
                    "plane gaze sample at %.3f s is not after %.3f s: dropped", sample.t_s, self._last_t
                )
                return []
            self._last_t = sample.t_s
            ok = sample.valid and math.isfinite(sample.x_px) and math.isfinite(sample.y_px)
            x, y = (sample.x_px, sample.y_px) if ok else (math.nan, math.nan)
            if ok:
                self._last_gaze = (x, y)
            self._pending.append((sample.t_s, x, y))
            out: list[WorkspaceIntent] = []
            for index, label in self._detector.push(sample.t_s, x, y, ok):
                out += self._on_label(index, label)
            return out

    def on_arm_state(self, state: ArmState) -> list[WorkspaceIntent]:
        """The arm's state at the control rate: arrival, a stop from elsewhere, replay timing."""
        with self._lock:
            self._ee_cm = state.ee_xyz_cm
            out: list[WorkspaceIntent] = []
            halted = state.stopped and not self._arm_stopped
            self._arm_stopped = state.stopped
            if halted:
                out += self._dispatch(ArmHalted(state.t_s))
            s = self._state
            if (
                s.goal_cm is not None
                and not s.arrived
                and state.ee_xyz_cm.distance_to(s.goal_cm) <= self.policy.arrival_tolerance_cm
            ):
                out += self._dispatch(Arrived(state.t_s))
                # A fixation that went on while the arm moved counts afresh from here.
                for selector in self._selectors.values():
                    selector.reset()
            out += self._dispatch(Tick(state.t_s))
            return out

    def on_refused(self, t_s: float, reason: str) -> list[WorkspaceIntent]:
        """The safety supervisor refused the last MoveTo (its reason, for the log)."""
        with self._lock:
            return self._dispatch(MoveRefused(t_s, reason))

    def dispatch(self, event: Event) -> list[WorkspaceIntent]:
        """Feed an event directly (tests, a console button that stands in for a gaze button)."""
        with self._lock:
            return self._dispatch(event)

    # -- outputs -------------------------------------------------------------------------------
    @property
    def state(self) -> ModeState:
        return self._state

    @property
    def phase(self) -> Phase:
        return self._state.phase

    def poll_selections(self) -> list[Selection]:
        """The selections since the last call, oldest first (for the audio confirmation)."""
        with self._lock:
            out = list(self._selections)
            self._selections.clear()
            return out

    def snapshot(self) -> WorkspaceSnapshot:
        with self._lock:
            s = self._state
            progress = max((sel.progress for sel in self._selectors.values()), default=0.0)
            return WorkspaceSnapshot(
                s.phase, s.goal_cm, s.recording, s.sequence, progress, self._last_gaze, tuple(self._notices)
            )

    # -- internals -----------------------------------------------------------------------------
    def _on_label(self, index: int, label: int) -> list[WorkspaceIntent]:
        if index != self._next_index:
            raise RuntimeError(f"detector label {index} out of order (expected {self._next_index})")
        self._next_index += 1
        t, x, y = self._pending.popleft()
        out: list[WorkspaceIntent] = []
        for dwell_s, selector in self._selectors.items():
            selection = selector.update(index, label, t, x, y)
            if selection is not None and (event := self._classify(dwell_s, selection)) is not None:
                out += self._dispatch(event)
        return out

    def _classify(self, dwell_s: float, sel: DwellSelection) -> Event | None:
        cx, cy = sel.centroid
        if not self.plane.contains_px(cx, cy):
            return None  # a look off the workspace
        t = sel.end_s
        button = self.layout.button_at(cx, cy)
        if button is not None:
            return _button_event(button, t) if button.dwell_s == dwell_s else None
        if dwell_s != self.config.target_dwell_s:
            return None
        xyz = self.plane.to_base_cm(cx, cy, self.config.target_height_m)
        return TargetFixated(t, xyz, (cx, cy))

    def _dispatch(self, event: Event) -> list[WorkspaceIntent]:
        step = transition(self._state, event, self.policy)
        if step.state.phase is not self._state.phase:
            log.info(
                "workspace mode: %s -> %s on %s",
                self._state.phase.value,
                step.state.phase.value,
                type(event).__name__,
            )
        self._state = step.state
        self._selections.extend(step.selections)
        for notice in step.notices:
            self._notices.append(notice)
            log.info("workspace mode %s: %s", notice.kind, notice.detail)
        return list(step.intents)


def _button_event(button: GazeButton, t_s: float) -> Event:
    if button.action is ButtonAction.LEARN:
        return LearnPressed(t_s, button.name)
    if button.action is ButtonAction.STOP:
        return StopPressed(t_s, button.name)
    if button.action is ButtonAction.REST:
        return RestPressed(t_s, button.name)
    return CustomPressed(t_s, button.name)
