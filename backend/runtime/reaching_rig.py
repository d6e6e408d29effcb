"""The simulated rig of paper 001: a Panda beside the participant, a board in front, an EyeX.

Frames. The world is the participant frame of issue 2 (cm; the participant faces -y, z
up, their right is -x; eyes about (0, 75, 25)). The workspace is an upright board in
front of them (``BOARD``: 32 x 24 cm as a 1024 x 768 px matrix, at y = 30 cm, 45 cm from
the eyes). The Panda stands to the participant's right at ``BASE_IN_WORLD_CM``, its axes
parallel to the world's, so a board point maps to the base frame by a translation: the
board spans base x 0.32-0.64 m and z 0.08-0.32 m, inside the Panda's allowed space with
the cuff level (``sim.panda_model.reach_check``). The cuff carries the wrist to
``HOVER_M`` in front of the board, where the hand presses the lit push-button.

``SimReacher`` is the participant's behaviour in the guided reaching experiment: where
they look and, without the robot (subroutine 1), where their own hand goes. It is a
policy, not physiology: reaction time, a saccade to the lit target, a fixation held on it
and a Fitts'-law minimum-jerk hand movement (parameters below, with sources).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.clock import SimClock
from backend.control.buttons import ButtonAction, ButtonLayout
from backend.control.workspace import WorkspacePlane
from backend.study.reaching_task import GuidedReachingRun, Subroutine, TargetPanel
from backend.types import ArmCommand, Vec3, WorkVolume
from sim.mj_view import ViewGeom, ViewGeoms
from sim.panda_model import DEFAULT_LOAD_KG, PandaSource
from sim.panda_sim import PandaArm
from sim.remote_tracker import PlaneGeometry, SimRemoteTracker

BOARD = PlaneGeometry(
    Vec3(16.0, 30.0, 28.0), Vec3(-1.0, 0.0, 0.0), Vec3(0.0, 0.0, -1.0), (32.0, 24.0), (1024, 768)
)
BASE_IN_WORLD_CM = Vec3(-48.0, 38.0, -4.0)
HOVER_M = 0.08  # the cuff (wrist) 8 cm in front of the board: the hand reaches the button


def plane_in_base(board: PlaneGeometry = BOARD, base_in_world_cm: Vec3 = BASE_IN_WORLD_CM) -> WorkspacePlane:
    """T_WS^B of the rig: the board's upper left corner and axes in the Panda's base frame."""
    c = board.corner_cm
    origin_m = [(c[i] - base_in_world_cm[i]) / 100.0 for i in range(3)]
    return WorkspacePlane.from_axes(
        origin_m,
        tuple(board.right),
        tuple(board.down),
        (board.size_cm[0] / 100.0, board.size_cm[1] / 100.0),
        board.size_px,
    )


def board_volume(plane: WorkspacePlane, hover_m: float = HOVER_M, margin_cm: float = 2.0) -> WorkVolume:
    w, h = plane.size_px
    pts = [plane.to_base_cm(x, y, d) for x, y in ((0, 0), (w, 0), (w, h), (0, h)) for d in (0.0, hover_m)]
    lo = Vec3(*(min(p[i] for p in pts) - margin_cm for i in range(3)))
    hi = Vec3(*(max(p[i] for p in pts) + margin_cm for i in range(3)))
    return WorkVolume(lo, hi)


def base_to_world_cm(p_base_cm: Vec3, base_in_world_cm: Vec3 = BASE_IN_WORLD_CM) -> Vec3:
    return Vec3(
        p_base_cm.x + base_in_world_cm.x, p_base_cm.y + base_in_world_cm.y, p_base_cm.z + base_in_world_cm.z
    )


class ReachingWorld:
    """Panda, EyeX and participant on one simulated clock."""

    def __init__(
        self, seed: int = 7, *, load_kg: float = DEFAULT_LOAD_KG, source: PandaSource = "auto"
    ) -> None:
        self.clock = SimClock()
        self.board = BOARD
        self.plane = plane_in_base()
        self.arm = PandaArm(source, load_kg, clock=self.clock)
        # The arm may go where the board's targets are, and no further: the box around the
        # board's hover points, 2 cm of margin (the supervisor refuses anything outside).
        self.arm.reach_volume = board_volume(self.plane)
        self.tracker = SimRemoteTracker(seed=seed, plane=self.board, clock=self.clock)
        self.arm.open()
        self.tracker.open()
        self._view = ViewGeoms(self.arm.sim.model)

    def view_geoms(self) -> tuple[ViewGeom, ...]:
        """The Panda's visual geoms in the world frame [cm], for the 3-D view."""
        with self.arm.lock:
            plant = self.arm.sim
            return self._view.geoms(plant.data, offset_cm=BASE_IN_WORLD_CM)

    def base_to_world(self, p_base_cm: Vec3) -> Vec3:
        return base_to_world_cm(p_base_cm)

    def advance_to(self, t_s: float) -> None:
        self.arm.advance_to(t_s)  # steps the 1 kHz loop and the shared clock
        self.tracker.advance_to(t_s)

    def touch_corners(self, noise_mm: float = 2.0, seed: int = 0, hold_s: float = 1.0) -> np.ndarray:
        """Touch the board's four corners with the cuff, as a clinician measuring the plane
        would (on the real arm: hand-guided; here: commanded there), and read the cuff at
        each. ``noise_mm``: how far off a corner a person places the cuff (sd per axis).
        Returns (4, 3) base-frame points [m] in the plane fit's corner order."""
        rng = np.random.default_rng(seed)
        arm = self.arm
        w, h = self.board.size_px
        out = []
        for x, y in ((0, 0), (w, 0), (w, h), (0, h)):
            true = self.plane.to_base_cm(x, y)
            dx, dy, dz = (float(v) for v in rng.normal(0.0, noise_mm / 10.0, 3))
            goal = Vec3(true.x + dx, true.y + dy, true.z + dz)
            arm.send(ArmCommand(self.clock.now(), goal, None, 10.0))
            t_end = self.clock.now() + 15.0
            while self.clock.now() < t_end:
                self.advance_to(self.clock.now() + 0.05)
                if not arm.state().moving and arm.state().ee_xyz_cm.distance_to(goal) < 0.5:
                    break
            self.advance_to(self.clock.now() + hold_s)
            p = arm.state().ee_xyz_cm
            out.append([p.x / 100.0, p.y / 100.0, p.z / 100.0])
        arm.send(ArmCommand(self.clock.now(), arm.home_xyz_cm(), None, 10.0))
        self.advance_to(self.clock.now() + 4.0)
        return np.array(out)

    def cuff_on_board(self) -> tuple[float, float, float]:
        """The cuff (wrist) as (x_px, y_px, distance in front of the board [m])."""
        p = self.arm.state().ee_xyz_cm
        return self.plane.from_base([p.x / 100.0, p.y / 100.0, p.z / 100.0])


@dataclass(frozen=True)
class ReacherParams:
    """The participant's timing in the experiment.

    reaction_s: simple visual reaction time to a light, ~0.25 s (Woods et al. 2015, Front
    Hum Neurosci 9:131: 213-250 ms in young adults). hand_lag_s: the hand starts after the
    eyes, ~0.1 s (eye-hand coordination, Prablanc et al. 1979). Fitts' law MT = a + b
    log2(2 D / W) with a = 0.2 s, b = 0.15 s/bit, in the range of pointing studies
    (MacKenzie 1992 reviews b = 0.1-0.2 s/bit); slower for impaired users.
    """

    reaction_s: float = 0.25
    hand_lag_s: float = 0.1
    fitts_a_s: float = 0.2
    fitts_b_s_per_bit: float = 0.15


class SimReacher:
    """The participant in the guided reaching experiment (paper 001 sec. III-B).

    Each step it sees what is lit and decides where to look. Subroutine 1 moves its own
    hand; 2 and 3 leave the hand on the cuff and fixate the lit target until the robot has
    carried the hand there. In 3 it uses the learning buttons for the schedule's recurring
    pattern: on the pattern's first target it selects L, reaches the pattern once (the
    robot records it), selects L again so the robot replays it, and selects S when a target
    outside the pattern lights.
    """

    def __init__(
        self,
        world: ReachingWorld,
        run: GuidedReachingRun,
        layout: ButtonLayout,
        pattern: tuple[int, ...] = (),
        params: ReacherParams | None = None,
    ) -> None:
        self.world = world
        self.run = run
        self.layout = layout
        self.pattern = pattern
        self.p = params or ReacherParams()
        self._lit_name: str | None = None
        self._lit_since = 0.0
        w, h = world.board.size_px
        self._hand_px = (w / 2.0, float(h))  # resting at the board's lower edge
        self._move: tuple[float, tuple[float, float], tuple[float, float], float] | None = None
        self._plan: list[str] = []  # buttons to select before looking at the target
        self._plan_since = 0.0
        self._learning = False
        self._replaying = False
        self._pattern_pos = 0

    # -- the hand -------------------------------------------------------------------------------
    def hand_px(self, t_s: float) -> tuple[float, float]:
        if self.run.subroutine is not Subroutine.WITHOUT_ROBOT:
            x, y, _ = self.world.cuff_on_board()
            return x, y
        if self._move is None:
            return self._hand_px
        t0, a, b, duration = self._move
        s = min(max((t_s - t0) / duration, 0.0), 1.0)
        m = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum jerk (Flash & Hogan 1985)
        return a[0] + (b[0] - a[0]) * m, a[1] + (b[1] - a[1]) * m

    def _start_hand(self, t_s: float, goal: tuple[float, float], width_px: float) -> None:
        here = self.hand_px(t_s)
        d = math.hypot(goal[0] - here[0], goal[1] - here[1])
        duration = self.p.fitts_a_s + self.p.fitts_b_s_per_bit * math.log2(max(2.0 * d / width_px, 1.0))
        self._move = (t_s + self.p.hand_lag_s, here, goal, duration)
        self._hand_px = goal

    # -- where to look ----------------------------------------------------------------------------
    def step(self, t_s: float) -> None:
        lit = self.run.lit
        name = lit.name if lit is not None else None
        if name != self._lit_name:
            self._lit_name, self._lit_since = name, t_s
            if lit is not None:
                self._on_new_target(t_s)
        if t_s - self._lit_since < self.p.reaction_s:
            return
        if self._plan:
            button = self.layout[self._plan[0]]
            self.world.tracker.look_at_px(*button.centre_px)
            # Hold the gaze on the button until the console beeps (``heard``); give up after
            # a few dwell times (a blink or a look away can spoil one dwell).
            if t_s - self._plan_since >= 4.0 * button.dwell_s + 1.0:
                self._plan.pop(0)
                self._plan_since = t_s
            return
        if lit is not None:
            self.world.tracker.look_at_px(lit.x_px, lit.y_px)
            if self.run.subroutine is Subroutine.WITHOUT_ROBOT and (
                self._move is None or self._move[2] != (lit.x_px, lit.y_px)
            ):
                self._start_hand(t_s, (lit.x_px, lit.y_px), 2.0 * lit.radius_px)

    def heard(self, t_s: float, name: str) -> None:
        """The console's confirmation sound for a selected button: look on."""
        if self._plan and self._plan[0] == name:
            self._plan.pop(0)
            self._plan_since = t_s

    def _on_new_target(self, t_s: float) -> None:
        self._plan_since = t_s + self.p.reaction_s
        if self.run.subroutine is not Subroutine.WITH_LEARNING or not self.pattern:
            return
        index = self.run.panel.index(self._lit_name or "")
        learn = self.layout.by_action(ButtonAction.LEARN)
        stop = self.layout.by_action(ButtonAction.STOP)
        if learn is None or stop is None:
            return
        if self._replaying:
            if index == self.pattern[self._pattern_pos % len(self.pattern)]:
                self._pattern_pos += 1
                return
            # The pattern is over: stop the loop, then reach this one by gaze.
            self._plan = [stop.name]
            self._replaying = False
            self._pattern_pos = 0
            return
        if self._learning:
            self._pattern_pos += 1
            n = len(self.pattern)
            if index != self.pattern[self._pattern_pos % n]:
                # The pattern broke off before it repeated: give up teaching (S), reach by gaze.
                self._plan = [stop.name]
                self._learning = False
                self._pattern_pos = 0
            elif self._pattern_pos == n:
                # One cycle taught and the pattern starts again: let the robot replay it.
                self._plan = [learn.name]
                self._learning = False
                self._replaying = True
                self._pattern_pos = 1
            return
        if index == self.pattern[0]:
            self._plan = [learn.name]
            self._learning = True
            self._pattern_pos = 0


def default_panel() -> TargetPanel:
    return TargetPanel.grid(BOARD.size_px, rows=2, cols=3, radius_px=48.0)
