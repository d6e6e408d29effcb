"""Guided reaching (paper 001) end to end in simulated time: EyeX gaze -> workspace mode ->
safety -> torque-controlled Panda under impedance control -> presses scored."""

from __future__ import annotations

import numpy as np
import pytest

from backend.control.buttons import ButtonLayout
from backend.runtime.reaching import ReachingSession
from backend.runtime.reaching_rig import ReachingWorld, default_panel
from backend.study.reaching_task import Subroutine, schedule

pytestmark = pytest.mark.slow  # whole reaching runs in MuJoCo

PATTERN = (0, 2, 4)


def _session(sub: Subroutine, seed: int = 3, cycles: int = 3) -> ReachingSession:
    world = ReachingWorld(seed=seed, source="builtin")
    panel = default_panel()
    order = schedule(len(panel.targets), pattern=PATTERN, cycles=cycles, blocks=1, random_between=2, seed=1)
    return ReachingSession(world, panel, order, sub, ButtonLayout.paper_default(world.board.size_px), pattern=PATTERN)


def test_subroutine_3_learns_the_pattern_and_the_robot_replays_it() -> None:
    s = _session(Subroutine.WITH_LEARNING)
    phases: set[str] = set()
    heard: list[str] = []
    while not s.finished:
        s.step()
        phases.add(s.state().mode)
        while s.selections:
            sel = s.selections.popleft()
            if sel.accepted and sel.kind == "button":
                heard.append(sel.name)
        assert s.world.clock.now() < 300, "subroutine 3 did not finish"
    result = s.run.result()
    assert result.success_rate == 1.0
    # L to start, L to stop learning and replay, S when the pattern ends.
    assert heard[:3] == ["L", "L", "S"]
    assert {"learning", "replaying", "reaching"} <= phases
    # The replayed cycles are faster than the cycles reached by gaze.
    d = [r.duration_s for r in result.reaches]
    taught, replayed = np.mean(d[0:3]), np.mean(d[4:9])
    assert replayed < 0.7 * taught, f"replayed {replayed:.2f} s vs taught {taught:.2f} s"
    # The arm never left its volume and never broke a torque limit.
    assert s.world.arm.sim.max_ratio <= 1.0


def test_subroutine_2_reaches_each_target_by_gaze_and_1_needs_no_robot() -> None:
    s2 = _session(Subroutine.WITH_SUPPORT, cycles=1)
    r2 = s2.run_to_end(200)
    assert r2.success_rate == 1.0
    assert all(r.duration_s is not None and r.duration_s > 1.0 for r in r2.reaches)  # dwell + travel
    s1 = _session(Subroutine.WITHOUT_ROBOT, cycles=1)
    home = s1.world.arm.state().ee_xyz_cm
    r1 = s1.run_to_end(200)
    assert r1.success_rate == 1.0
    assert s1.world.arm.state().ee_xyz_cm.distance_to(home) < 1.0  # the arm stayed at rest
    assert r1.total_s < r2.total_s


def test_lost_gaze_holds_the_arm_and_the_emergency_stop_latches() -> None:
    s = _session(Subroutine.WITH_SUPPORT, cycles=1)
    # Let the first reach start, then close both eyes for 2 s: the watchdog holds the arm.
    while s.state().mode != "reaching":
        s.step()
        assert s.world.clock.now() < 30
    t = s.world.clock.now()
    s.world.tracker.participant.schedule_blink(t, 2.0)
    for _ in range(150):
        s.step()
    assert s.world.arm.state().stopped
    held = s.world.arm.state().ee_xyz_cm
    for _ in range(30):
        s.step()
    assert s.world.arm.state().ee_xyz_cm.distance_to(held) < 0.5
    # Emergency stop: nothing moves the arm until it is reset, whatever the gaze does.
    s.emergency_stop()
    for _ in range(300):
        s.step()
    assert s.world.arm.state().stopped
    assert s.state().estopped
    assert s.world.arm.state().ee_xyz_cm.distance_to(held) < 1.0
    s.reset_emergency_stop()
    result = s.run_to_end(300)
    assert sum(r.success for r in result.reaches) >= len(result.reaches) - 1


@pytest.mark.parametrize("corner", [(0, 0), (1024, 0), (1024, 768), (0, 768)])
def test_the_whole_board_is_inside_the_arms_reach(corner: tuple[int, int]) -> None:
    from backend.runtime.reaching_rig import HOVER_M, plane_in_base
    from sim.panda_model import reach_check

    world = ReachingWorld(seed=1, source="builtin")
    p = plane_in_base().to_base(corner[0], corner[1], HOVER_M)
    assert world.arm.reach_volume.contains(world.plane.to_base_cm(corner[0], corner[1], HOVER_M))
    home = np.array([v / 100.0 for v in world.arm.home_xyz_cm()])
    check = reach_check(world.arm.sim.models, home, p)
    assert check.ok, check.reason
