"""Paper 001's workspace mode: the button layout, the L / S / RP state machine, and the mode end to end.

The arm here is a tiny in-test fake (straight lines at a capped speed): the state machine
and its timing are the point, not the arm's dynamics.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest

from backend.control.buttons import ButtonAction, ButtonLayout, GazeButton
from backend.control.intents import MoveTo, Stop
from backend.control.safety import Approved, SafetySupervisor
from backend.control.workspace import WorkspacePlane
from backend.control.workspace_mode import (
    EVENT_TYPES,
    TRANSITIONS,
    ArmHalted,
    Arrived,
    CustomPressed,
    LearnPressed,
    ModeState,
    MoveRefused,
    Phase,
    Policy,
    RestPressed,
    StopPressed,
    TargetFixated,
    Tick,
    WorkspaceMode,
    WorkspaceModeConfig,
    transition,
)
from backend.errors import InputDataError
from backend.types import (
    DEFAULT_WORK_VOLUME,
    ArmCommand,
    ArmState,
    DeviceHealth,
    DeviceStatus,
    GripperState,
    PlaneGazeSample,
    Vec3,
    WorkVolume,
)

SIZE_PX = (1280, 960)
REST = Vec3(-18.0, 35.0, 10.0)  # on the participant's right of the workspace (paper 001: RP)
A = Vec3(10.0, 30.0, 20.0)
B = Vec3(-5.0, 30.0, 8.0)
C = Vec3(0.0, 30.0, 25.0)
POLICY = Policy(REST, arrival_tolerance_cm=1.0, replay_pause_s=0.5)


def _plane() -> WorkspacePlane:
    """The default simulated board: upright at y = 30 cm, its upper left corner (as the
    participant sees it) at (20, 30, 31) cm, right = -x, down = -z, 40 x 30 cm."""
    return WorkspacePlane.from_axes((0.20, 0.30, 0.31), (-1, 0, 0), (0, 0, -1), (0.40, 0.30), SIZE_PX)


# =============================================================================================
# buttons
# =============================================================================================
def test_the_paper_layout_puts_l_s_rp_along_the_bottom() -> None:
    layout = ButtonLayout.paper_default(SIZE_PX)
    names = [b.name for b in sorted(layout.buttons, key=lambda b: b.x_px)]
    assert names == ["L", "S", "RP"]
    assert [layout.by_action(a).name for a in (ButtonAction.LEARN, ButtonAction.STOP, ButtonAction.REST)] == [  # type: ignore[union-attr]
        "L",
        "S",
        "RP",
    ]
    for b in layout:
        assert b.y_px + b.height_px <= 960 and b.y_px > 960 * 0.8, "in the bottom band of the pixel matrix"
        assert b.dwell_s == 1.0
    assert layout.button_at(*layout["S"].centre_px) is layout["S"]
    assert layout.button_at(640, 100) is None


def test_a_layout_round_trips_through_json_with_user_buttons() -> None:
    layout = ButtonLayout.paper_default(SIZE_PX, dwell_s=0.8).with_buttons(
        GazeButton("drink", ButtonAction.CUSTOM, 1100, 20, 160, 100, dwell_s=2.5)
    )
    back = ButtonLayout.from_json(layout.to_json())
    assert back == layout
    assert back["drink"].action is ButtonAction.CUSTOM and back.dwell_times_s == (0.8, 2.5)
    assert len(back.without("drink")) == 3


@pytest.mark.parametrize(
    ("buttons", "match"),
    [
        ([GazeButton("x", ButtonAction.CUSTOM, 1200, 0, 100, 50)], "outside"),
        ([GazeButton("x", ButtonAction.CUSTOM, -1, 0, 100, 50)], "outside"),
        ([GazeButton("x", ButtonAction.CUSTOM, 0, 900, 100, 61)], "outside"),
        (
            [
                GazeButton("x", ButtonAction.CUSTOM, 0, 0, 100, 50),
                GazeButton("y", ButtonAction.CUSTOM, 99, 49, 10, 10),
            ],
            "overlap",
        ),
        (
            [
                GazeButton("x", ButtonAction.CUSTOM, 0, 0, 100, 50),
                GazeButton("x", ButtonAction.CUSTOM, 200, 0, 10, 10),
            ],
            "unique",
        ),
        (
            [
                GazeButton("S1", ButtonAction.STOP, 0, 0, 100, 50),
                GazeButton("S2", ButtonAction.STOP, 200, 0, 10, 10),
            ],
            "at most one stop",
        ),
        ([GazeButton("L", ButtonAction.LEARN, 0, 0, 100, 50)], "needs a stop button"),
    ],
)
def test_a_bad_layout_is_refused(buttons: list[GazeButton], match: str) -> None:
    with pytest.raises(InputDataError, match=match):
        ButtonLayout(SIZE_PX, tuple(buttons))


def test_bad_buttons_are_refused_and_touching_ones_are_fine() -> None:
    with pytest.raises(InputDataError, match="size must be positive"):
        GazeButton("x", ButtonAction.CUSTOM, 0, 0, 0, 50)
    with pytest.raises(InputDataError, match="dwell time"):
        GazeButton("x", ButtonAction.CUSTOM, 0, 0, 10, 10, dwell_s=0.1)
    with pytest.raises(InputDataError, match="dwell time"):
        GazeButton("x", ButtonAction.CUSTOM, 0, 0, 10, 10, dwell_s=5.5)
    with pytest.raises(InputDataError, match="name"):
        GazeButton(" ", ButtonAction.CUSTOM, 0, 0, 10, 10)
    with pytest.raises(InputDataError, match="finite"):
        GazeButton("x", ButtonAction.CUSTOM, math.nan, 0, 10, 10)
    with pytest.raises(InputDataError, match="action"):
        ButtonLayout.from_json('{"plane_size_px": [10, 10], "buttons": [{"name": "a", "action": "fly"}]}')
    with pytest.raises(InputDataError, match="malformed"):
        ButtonLayout.from_json("{")
    a = GazeButton("a", ButtonAction.CUSTOM, 0, 0, 100, 50)
    b = GazeButton("b", ButtonAction.CUSTOM, 100, 0, 100, 50)  # shares an edge
    layout = ButtonLayout(SIZE_PX, (a, b))
    assert layout.button_at(99.9, 10) is a and layout.button_at(100, 10) is b


# =============================================================================================
# the state machine (pure)
# =============================================================================================
def _run(
    events: list[object], state: ModeState | None = None
) -> tuple[ModeState, list[object], list[object]]:
    """Feed events; (final state, all intents, all selections)."""
    s = state or ModeState()
    intents: list[object] = []
    selections: list[object] = []
    for e in events:
        step = transition(s, e, POLICY)  # type: ignore[arg-type]
        s = step.state
        intents += step.intents
        selections += step.selections
    return s, intents, selections


def _moves(intents: list[object]) -> list[Vec3]:
    return [i.xyz_cm for i in intents if isinstance(i, MoveTo)]


def _in(phase: Phase) -> ModeState:
    """A state in ``phase``, reached by events, with the arm arrived wherever it was going."""
    paths: dict[Phase, list[object]] = {
        Phase.IDLE: [],
        Phase.REACHING: [TargetFixated(0.0, A, (0, 0))],
        Phase.LEARNING: [LearnPressed(0.0)],
        Phase.REPLAYING: [
            LearnPressed(0.0),
            TargetFixated(1.0, A, (0, 0)),
            Arrived(2.0),
            TargetFixated(3.0, B, (0, 0)),
            Arrived(4.0),
            LearnPressed(5.0),
        ],
        Phase.RESTING: [RestPressed(0.0)],
    }
    s, _, _ = _run(paths[phase])
    assert s.phase is phase
    return s


def test_every_phase_has_a_transition_for_every_event() -> None:
    assert set(TRANSITIONS) == set(itertools.product(Phase, EVENT_TYPES))


def test_a_target_when_idle_is_reached_and_confirmed() -> None:
    s, intents, selections = _run([TargetFixated(1.0, A, (10, 20))])
    assert s.phase is Phase.REACHING and s.goal_cm == A and not s.arrived
    assert intents == [MoveTo(1.0, A, None)]
    assert [(x.kind, x.accepted) for x in selections] == [("target", True)]  # type: ignore[attr-defined]
    s, _, _ = _run([Arrived(2.0)], s)
    assert s.phase is Phase.IDLE and s.arrived


def test_a_new_target_is_ignored_while_the_arm_is_away_from_the_last_one() -> None:
    s, intents, selections = _run([TargetFixated(1.0, A, (0, 0)), TargetFixated(1.5, B, (0, 0))])
    assert _moves(intents) == [A]
    assert s.goal_cm == A and s.phase is Phase.REACHING
    assert selections[-1].accepted is False  # type: ignore[attr-defined]
    s, intents, _ = _run([Arrived(3.0), TargetFixated(3.5, B, (0, 0))], s)
    assert _moves(intents) == [B]


def test_the_inhibition_can_time_out_when_configured() -> None:
    policy = Policy(REST, inhibit_timeout_s=5.0)
    s = transition(ModeState(), TargetFixated(0.0, A, (0, 0)), policy).state
    assert transition(s, TargetFixated(4.0, B, (0, 0)), policy).intents == ()
    assert transition(s, TargetFixated(5.5, B, (0, 0)), policy).intents == (MoveTo(5.5, B, None),)


def test_a_target_where_the_arm_already_is_does_nothing() -> None:
    near_a = Vec3(A.x + 0.5, A.y, A.z)  # within the 1 cm arrival tolerance
    s, intents, _ = _run([TargetFixated(1.0, A, (0, 0)), Arrived(2.0), TargetFixated(3.0, near_a, (0, 0))])
    assert _moves(intents) == [A]
    far = Vec3(A.x + 1.5, A.y, A.z)
    assert _run([TargetFixated(4.0, far, (0, 0))], s)[1] == [MoveTo(4.0, far, None)]


def test_learning_records_the_reached_targets_and_replays_them_in_a_loop_until_stop() -> None:
    s, intents, selections = _run(
        [
            LearnPressed(0.0),
            TargetFixated(1.0, A, (0, 0)),
            Arrived(2.0),
            TargetFixated(3.0, B, (0, 0)),
            Arrived(4.0),
        ]
    )
    assert s.phase is Phase.LEARNING and s.recording == (A, B)
    assert _moves(intents) == [A, B]
    s, intents, selections = _run([LearnPressed(5.0)], s)
    assert s.phase is Phase.REPLAYING and s.sequence == (A, B) and s.recording == ()
    assert intents == [] and selections[0].detail == "learned 2 targets"  # type: ignore[attr-defined]
    # the pause at the last learned target, then the loop: A, B, A, B, ...
    s, intents, _ = _run([Tick(5.2)], s)
    assert intents == []
    s, intents, _ = _run([Tick(5.5)], s)
    assert intents == [MoveTo(5.5, A, None)]
    seen: list[Vec3] = []
    t = 5.5
    for _ in range(5):
        t += 2.0
        s, intents, _ = _run([Tick(t - 1.0), Arrived(t), Tick(t + 0.2), Tick(t + 0.5)], s)
        seen += _moves(intents)
        t += 0.5
    assert seen == [B, A, B, A, B]
    s, intents, _ = _run([StopPressed(t + 0.1), Tick(t + 5.0), Arrived(t + 6.0), Tick(t + 7.0)], s)
    assert intents == [Stop(t + 0.1, "S button selected")]
    assert s.phase is Phase.IDLE and s.sequence == (A, B), "the learned loop is kept for display"


def test_l_again_while_the_last_learned_target_is_still_being_reached_waits_for_arrival() -> None:
    s, _, _ = _run(
        [LearnPressed(0.0), TargetFixated(1.0, A, (0, 0)), Arrived(2.0), TargetFixated(3.0, B, (0, 0))]
    )
    s, intents, _ = _run([LearnPressed(3.5), Tick(4.0), Tick(10.0)], s)
    assert s.phase is Phase.REPLAYING and intents == []
    s, intents, _ = _run([Arrived(11.0), Tick(11.2), Tick(11.5)], s)
    assert intents == [MoveTo(11.5, A, None)]


def test_l_with_an_empty_sequence_learns_nothing() -> None:
    s, intents, selections = _run([LearnPressed(0.0), LearnPressed(2.0), Tick(10.0)])
    assert s.phase is Phase.IDLE and s.sequence == () and intents == []
    assert selections[-1].detail == "nothing learned"  # type: ignore[attr-defined]
    # ... and while a reach from before L is still under way, it goes on
    s, _, _ = _run([TargetFixated(0.0, A, (0, 0)), LearnPressed(0.5), LearnPressed(1.0)])
    assert s.phase is Phase.REACHING and s.goal_cm == A


def test_l_during_a_reach_starts_learning_without_recording_that_reach() -> None:
    s, intents, _ = _run([TargetFixated(0.0, A, (0, 0)), LearnPressed(0.5), TargetFixated(0.8, B, (0, 0))])
    assert s.phase is Phase.LEARNING and s.recording == () and _moves(intents) == [A], "B is inhibited"
    s, _, _ = _run([Arrived(2.0), TargetFixated(3.0, B, (0, 0))], s)
    assert s.recording == (B,)


def test_s_during_learning_discards_the_recording_and_holds_the_arm() -> None:
    s, _, _ = _run([LearnPressed(0.0), TargetFixated(1.0, A, (0, 0))])
    s, intents, _ = _run([StopPressed(1.5), Arrived(2.0), LearnPressed(3.0), LearnPressed(4.0)], s)
    assert intents == [Stop(1.5, "S button selected")]
    assert s.phase is Phase.IDLE and s.recording == () and s.sequence == ()


def test_rp_during_replay_ends_the_loop_and_goes_to_rest() -> None:
    s = _in(Phase.REPLAYING)
    s, intents, _ = _run([Tick(6.0), RestPressed(6.5)], s)
    assert intents == [MoveTo(6.0, A, None), MoveTo(6.5, REST, None)]
    assert s.phase is Phase.RESTING and s.goal_cm == REST
    s, intents, _ = _run([Arrived(9.0), Tick(20.0)], s)
    assert intents == [] and s.phase is Phase.RESTING and s.arrived
    s, intents, _ = _run([TargetFixated(21.0, C, (0, 0))], s)
    assert intents == [MoveTo(21.0, C, None)] and s.phase is Phase.REACHING


def test_rp_during_learning_discards_the_recording() -> None:
    s, _, _ = _run([LearnPressed(0.0), TargetFixated(1.0, A, (0, 0)), Arrived(2.0)])
    s, intents, _ = _run([RestPressed(3.0)], s)
    assert s.phase is Phase.RESTING and s.recording == () and intents == [MoveTo(3.0, REST, None)]


def test_targets_and_l_are_ignored_during_replay() -> None:
    s = _in(Phase.REPLAYING)
    s2, intents, selections = _run([TargetFixated(5.2, C, (0, 0)), LearnPressed(5.3)], s)
    assert intents == [] and s2 == s
    assert [x.accepted for x in selections] == [False, False]  # type: ignore[attr-defined]


def test_targets_are_inhibited_on_the_way_to_rest_and_allowed_at_rest() -> None:
    s = _in(Phase.RESTING)
    s, intents, _ = _run([TargetFixated(0.5, A, (0, 0))], s)
    assert intents == [] and s.phase is Phase.RESTING
    s, intents, _ = _run([Arrived(3.0), TargetFixated(3.5, A, (0, 0))], s)
    assert intents == [MoveTo(3.5, A, None)]


@pytest.mark.parametrize("phase", list(Phase))
def test_s_stops_the_arm_from_every_phase(phase: Phase) -> None:
    step = transition(_in(phase), StopPressed(9.0), POLICY)
    assert step.state.phase is Phase.IDLE and step.state.goal_cm is None
    assert step.intents == (Stop(9.0, "S button selected"),)
    assert step.selections[0].accepted


@pytest.mark.parametrize("phase", list(Phase))
def test_rp_goes_to_rest_from_every_phase(phase: Phase) -> None:
    step = transition(_in(phase), RestPressed(9.0), POLICY)
    assert step.state.phase is Phase.RESTING and step.intents == (MoveTo(9.0, REST, None),)


@pytest.mark.parametrize("phase", list(Phase))
def test_custom_buttons_are_reported_and_change_nothing(phase: Phase) -> None:
    s = _in(phase)
    step = transition(s, CustomPressed(9.0, "drink"), POLICY)
    assert step.state == s and step.intents == ()
    assert [(x.kind, x.name) for x in step.selections] == [("button", "drink")]


@pytest.mark.parametrize("phase", [Phase.REACHING, Phase.LEARNING, Phase.REPLAYING, Phase.RESTING])
def test_the_arm_stopping_by_itself_returns_to_idle(phase: Phase) -> None:
    step = transition(_in(phase), ArmHalted(9.0), POLICY)
    assert step.state.phase is Phase.IDLE and step.state.goal_cm is None and step.intents == ()
    assert transition(ModeState(), ArmHalted(9.0), POLICY).state == ModeState()


def test_a_refused_move_voids_its_target() -> None:
    s, _, _ = _run([TargetFixated(0.0, A, (0, 0)), MoveRefused(0.01, "outside the work volume")])
    assert s.phase is Phase.IDLE and s.goal_cm is None
    assert _run([TargetFixated(0.5, B, (0, 0))], s)[1] == [MoveTo(0.5, B, None)], "no longer inhibited"
    s, _, _ = _run(
        [LearnPressed(0.0), TargetFixated(1.0, A, (0, 0)), Arrived(2.0), TargetFixated(3.0, B, (0, 0))]
    )
    s, _, _ = _run([MoveRefused(3.01, "too uncertain")], s)
    assert s.phase is Phase.LEARNING and s.recording == (A,)
    s, _, _ = _run([Tick(6.0), MoveRefused(6.01, "outside")], _in(Phase.REPLAYING))
    assert s.phase is Phase.IDLE


def test_a_one_target_loop_holds_there() -> None:
    s, _, _ = _run([LearnPressed(0.0), TargetFixated(1.0, A, (0, 0)), Arrived(2.0), LearnPressed(3.0)])
    s, intents, _ = _run([Tick(3.6), Tick(10.0)], s)
    assert s.phase is Phase.REPLAYING and intents == []


def test_the_transition_function_is_pure() -> None:
    s = _in(Phase.REPLAYING)
    a = transition(s, Tick(6.0), POLICY)
    b = transition(s, Tick(6.0), POLICY)
    assert a == b and s == _in(Phase.REPLAYING)


# =============================================================================================
# the mode end to end on synthetic plane gaze
# =============================================================================================
class FakeArm:
    """An ArmDevice in straight lines at a capped speed, on time the test sets."""

    name = "fake-arm"
    has_gripper = False

    def __init__(self, start: Vec3, speed_cm_s: float = 20.0) -> None:
        self.reach_volume = WorkVolume(Vec3(-30, 0, 0), Vec3(30, 50, 40))
        self.max_speed_cm_s = speed_cm_s
        self.t = 0.0
        self.pos = np.array(start, dtype=float)
        self.goal = self.pos.copy()
        self.speed = speed_cm_s
        self.stopped = False
        self.sent: list[ArmCommand] = []

    def open(self) -> None: ...
    def close(self) -> None: ...

    def status(self) -> DeviceStatus:
        return DeviceStatus(self.name, "fake", DeviceHealth.OK)

    def send(self, cmd: ArmCommand) -> ArmCommand:
        self.sent.append(cmd)
        if not self.stopped:
            self.goal = np.array(cmd.xyz_cm, dtype=float)
            self.speed = min(cmd.max_speed_cm_s, self.max_speed_cm_s)
        return cmd

    def stop(self) -> None:
        self.stopped = True
        self.goal = self.pos.copy()

    def resume(self) -> None:
        self.stopped = False

    def advance_to(self, t: float) -> None:
        d = self.goal - self.pos
        n = float(np.linalg.norm(d))
        step = self.speed * (t - self.t)
        self.pos = self.goal.copy() if n <= step else self.pos + d * (step / n)
        self.t = t

    def state(self) -> ArmState:
        moving = bool(np.linalg.norm(self.goal - self.pos) > 1e-9)
        return ArmState(self.t, (), Vec3(*self.pos), GripperState.ABSENT, moving, self.stopped)

    def home_xyz_cm(self) -> Vec3:
        return REST


class Session:
    """Synthetic plane gaze at 55 Hz (fixations with 3 px noise, instantaneous saccades), a
    mini runtime that sends the mode's intents through the safety supervisor to the fake arm."""

    RATE_HZ = 55.0

    def __init__(self, mode: WorkspaceMode, arm: FakeArm, seed: int = 0) -> None:
        self.mode, self.arm = mode, arm
        self.supervisor = SafetySupervisor(
            DEFAULT_WORK_VOLUME, max_sd_cm=3.0, max_speed_cm_s=15.0, watchdog_s=1.0
        )
        self.rng = np.random.default_rng(seed)
        self.t = 0.0
        self.intents: list[tuple[float, object]] = []
        self.refusals: list[str] = []

    def _apply(self, intents: list[object]) -> None:
        for intent in intents:
            self.intents.append((self.t, intent))
            if isinstance(intent, Stop):
                self.arm.stop()
            elif isinstance(intent, MoveTo):
                verdict = self.supervisor.check_move(intent)
                if isinstance(verdict, Approved):
                    if self.arm.state().stopped:
                        self.arm.resume()
                    self.arm.send(ArmCommand(self.t, verdict.xyz_cm, None, verdict.max_speed_cm_s))
                else:
                    self.refusals.append(verdict.reason)
                    self._apply(self.mode.on_refused(self.t, verdict.reason))  # type: ignore[arg-type]

    def look(
        self, x_px: float, y_px: float, seconds: float, *, valid: bool = True, noise_px: float = 3.0
    ) -> None:
        for _ in range(int(round(seconds * self.RATE_HZ))):
            self.t += 1.0 / self.RATE_HZ
            if valid:
                nx, ny = self.rng.normal(0.0, noise_px, 2)
                sample = PlaneGazeSample(self.t, x_px + nx, y_px + ny, True)
            else:
                sample = PlaneGazeSample(self.t, math.nan, math.nan, False)
            self._apply(self.mode.on_sample(sample))  # type: ignore[arg-type]
            self.arm.advance_to(self.t)
            self._apply(self.mode.on_arm_state(self.arm.state()))  # type: ignore[arg-type]

    def look_until(self, x_px: float, y_px: float, done: Callable[[], bool], limit_s: float = 20.0) -> None:
        end = self.t + limit_s
        while not done():
            assert self.t < end, "timed out"
            self.look(x_px, y_px, 0.1)

    def moves(self) -> list[Vec3]:
        return [i.xyz_cm for _, i in self.intents if isinstance(i, MoveTo)]

    def stops(self) -> list[Stop]:
        return [i for _, i in self.intents if isinstance(i, Stop)]


CONFIG = WorkspaceModeConfig(viewing_distance_m=0.45, target_dwell_s=1.0, replay_pause_s=0.5)


def _session(config: WorkspaceModeConfig = CONFIG, speed_cm_s: float = 20.0) -> tuple[Session, WorkspaceMode]:
    mode = WorkspaceMode(_plane(), ButtonLayout.paper_default(SIZE_PX), REST, config)
    return Session(mode, FakeArm(REST, speed_cm_s)), mode


def _centre(mode: WorkspaceMode, name: str) -> tuple[float, float]:
    return mode.layout[name].centre_px


def test_fixating_a_point_sends_the_arm_to_its_base_position_once() -> None:
    session, mode = _session()
    session.look(640, 480, 0.5)  # settle
    session.look(400, 300, 3.0)
    moves = session.moves()
    assert len(moves) == 1, "one fixation, one target, however long the stare"
    expected = _plane().to_base_cm(400, 300)
    assert moves[0] == pytest.approx(expected, abs=0.2)
    assert moves[0] == pytest.approx((7.5, 30.0, 21.625), abs=0.2)
    first = next(t for t, i in session.intents if isinstance(i, MoveTo))
    assert 1.5 < first < 2.2, "after the dwell (1 s) plus the label delay"
    sel = mode.poll_selections()
    assert [(s.kind, s.accepted) for s in sel] == [("target", True)]
    assert mode.poll_selections() == []
    session.look(400, 300, 1.0)
    assert session.arm.state().ee_xyz_cm.distance_to(expected) < 0.5


def test_a_hover_height_lifts_the_target_towards_the_participant() -> None:
    config = WorkspaceModeConfig(viewing_distance_m=0.45, target_height_m=0.05)
    session, _ = _session(config)
    session.look(640, 480, 3.0)
    assert session.moves() == [pytest.approx(Vec3(0.0, 35.0, 16.0), abs=0.2)]


def test_glances_shorter_than_the_dwell_select_nothing() -> None:
    session, mode = _session()
    for x, y in ((300, 200), (900, 300), (640, 600), *[_centre(mode, n) for n in ("L", "S", "RP")]):
        session.look(x, y, 0.7)  # under the 1 s dwell
    assert session.intents == [] and mode.poll_selections() == []
    assert mode.phase is Phase.IDLE


def test_a_blink_restarts_the_dwell() -> None:
    session, mode = _session()
    session.look(300, 200, 0.6)
    session.look(0, 0, 0.15, valid=False)
    session.look(300, 200, 0.6)
    assert session.moves() == []


def test_a_new_target_is_ignored_while_the_arm_is_still_moving() -> None:
    session, mode = _session(speed_cm_s=3.0)  # slow: 20+ cm takes several seconds
    session.look(100, 100, 2.0)
    assert len(session.moves()) == 1
    session.look(1100, 700, 2.0)  # fixated long enough, but the arm is still on its way
    assert len(session.moves()) == 1
    assert any(not s.accepted for s in mode.poll_selections())
    # once the arm arrives, the fixation that goes on counts afresh
    session.look_until(1100, 700, lambda: len(session.moves()) == 2)
    assert session.moves()[1] == pytest.approx(_plane().to_base_cm(1100, 700), abs=0.3)


def _learn(session: Session, mode: WorkspaceMode, points: list[tuple[float, float]]) -> None:
    """Look at L, at each point until it is recorded and reached, and at L again."""
    session.look_until(*_centre(mode, "L"), lambda: mode.phase is Phase.LEARNING)
    for k, (x, y) in enumerate(points, 1):
        session.look_until(x, y, lambda k=k: len(mode.state.recording) == k)  # type: ignore[misc]
        session.look_until(x, y, lambda: mode.state.arrived)
    session.look_until(*_centre(mode, "L"), lambda: mode.phase is Phase.REPLAYING)


def test_learn_two_targets_then_replay_them_in_a_loop_until_stop() -> None:
    session, mode = _session()
    plane = _plane()
    a, b = plane.to_base_cm(200, 200), plane.to_base_cm(1000, 600)
    _learn(session, mode, [(200, 200), (1000, 600)])
    assert session.moves() == [pytest.approx(a, abs=0.3), pytest.approx(b, abs=0.3)]
    assert mode.state.sequence == tuple(session.moves())
    # the participant rests their eyes on the middle of the plane (a fixation there is ignored)
    session.look(640, 400, 12.0)
    replayed = session.moves()[2:]
    assert len(replayed) >= 4  # ~28 cm legs at 15 cm/s plus the 0.5 s pause
    for i, p in enumerate(replayed):
        assert p == pytest.approx(a if i % 2 == 0 else b, abs=0.3)
    # S stops the loop and holds the arm
    session.look_until(*_centre(mode, "S"), lambda: mode.phase is Phase.IDLE)
    n = len(session.moves())
    held = session.arm.state().ee_xyz_cm
    session.look(640, 400, 0.5)
    assert len(session.stops()) == 1 and session.arm.state().stopped
    session.look(1400, -100, 5.0)  # off the plane: nothing
    assert len(session.moves()) == n
    assert session.arm.state().ee_xyz_cm.distance_to(held) < 1e-9
    names = [s.name for s in mode.poll_selections() if s.kind == "button"]
    assert names == ["L", "L", "S"]


def test_rp_during_replay_sends_the_arm_to_rest() -> None:
    session, mode = _session()
    _learn(session, mode, [(200, 200), (1000, 300)])
    session.look(640, 400, 3.0)
    session.look_until(*_centre(mode, "RP"), lambda: mode.phase is Phase.RESTING)
    assert session.moves()[-1] == REST
    n = len(session.moves())
    session.look_until(640, 400, lambda: mode.state.arrived)
    session.look(640, 400, 0.5)
    assert session.arm.state().ee_xyz_cm.distance_to(REST) < 1.0
    assert mode.phase is Phase.RESTING and len(session.moves()) == n, "the loop is over"


def test_a_target_outside_the_work_volume_is_refused_and_does_not_block() -> None:
    # hover 15 cm above the plane: y = 45 cm, outside the default volume's y 20-40
    session, mode = _session(WorkspaceModeConfig(viewing_distance_m=0.45, target_height_m=0.15))
    session.look(640, 480, 2.5)
    assert len(session.moves()) == 1 and session.refusals and "outside the work volume" in session.refusals[0]
    assert mode.phase is Phase.IDLE and mode.state.goal_cm is None


def test_the_mode_end_to_end_on_the_simulated_remote_tracker() -> None:
    from sim.participant import ParticipantParams
    from sim.remote_tracker import SimRemoteTracker

    tracker = SimRemoteTracker(ParticipantParams.sample(4), 4)
    tracker.open()
    mode = WorkspaceMode(_plane(), ButtonLayout.paper_default(SIZE_PX), REST, CONFIG)
    arm = FakeArm(REST)
    session = Session(mode, arm)
    tracker.look_at_px(300, 250)
    for _ in range(300):  # 3 s
        tracker.advance_to(tracker.clock.now() + 0.01)
        for s in tracker.poll():
            session.t = s.t_s
            session._apply(mode.on_sample(s))  # type: ignore[arg-type]
        arm.advance_to(tracker.clock.now())
        session._apply(mode.on_arm_state(arm.state()))  # type: ignore[arg-type]
    moves = session.moves()
    assert len(moves) == 1
    # 0.5 deg of tracker accuracy at ~47 cm is ~0.4 cm; drift and noise add a little
    assert moves[0].distance_to(_plane().to_base_cm(300, 250)) < 1.2


def test_the_mode_refuses_a_layout_for_another_plane_and_bad_settings() -> None:
    with pytest.raises(InputDataError, match="layout"):
        WorkspaceMode(_plane(), ButtonLayout.paper_default((1920, 1080)), REST)
    with pytest.raises(InputDataError, match="target_dwell_s"):
        WorkspaceModeConfig(target_dwell_s=0.05)
    with pytest.raises(InputDataError, match="dwell_radius_px"):
        WorkspaceModeConfig(viewing_distance_m=None)
    mode = WorkspaceMode(_plane(), ButtonLayout.paper_default(SIZE_PX), REST, CONFIG)
    assert 20 < mode.dwell_radius_px < 30, "1 deg at 45 cm is about 25 px on a 32 px/cm plane"
