"""The approach planner (moves near the table lift, travel over and descend slowly) and the arm
wrapper that executes it on the real MuJoCo arm (issue 13, item 5)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from backend.config import Settings
from backend.control.approach import (
    LATERAL_TOLERANCE_CM,
    SLOW_SPEED_CM_S,
    SLOW_ZONE_CM,
    TRAVEL_HEIGHT_CM,
    ApproachArm,
    Waypoint,
    plan_approach,
)
from backend.control.safety import SafetySupervisor
from backend.runtime.registry import Devices, build_sim_devices
from backend.types import DEFAULT_WORK_VOLUME, ArmCommand, Vec3

VOLUME = DEFAULT_WORK_VOLUME
SPEED = 10.0
HOME = Vec3(0.0, 22.0, 20.0)
RED_CUBE = Vec3(-12.0, 30.0, 1.5)
BLUE_BLOCK = Vec3(12.0, 28.0, 2.0)


def _horizontal(a: Vec3, b: Vec3) -> float:
    return math.hypot(a.x - b.x, a.y - b.y)


def _check_invariants(start: Vec3, goal: Vec3, plan: tuple[Waypoint, ...], speed: float) -> None:
    assert plan, "a plan has at least the goal"
    assert plan[-1].xyz_cm.distance_to(VOLUME.clamp(goal)) < 1e-9
    last = start
    for w in plan:
        assert VOLUME.contains(w.xyz_cm), w
        assert 0.0 < w.max_speed_cm_s <= speed, w
        # Nothing travels sideways below the travel height (where the objects are).
        if _horizontal(last, w.xyz_cm) > LATERAL_TOLERANCE_CM + 1e-9:
            assert min(last.z, w.xyz_cm.z) >= TRAVEL_HEIGHT_CM - 1e-9, (last, w)
        last = w.xyz_cm
    if VOLUME.clamp(goal).z < TRAVEL_HEIGHT_CM:
        assert plan[-1].max_speed_cm_s <= SLOW_SPEED_CM_S


def test_from_above_to_an_object_the_arm_travels_over_then_descends_slowly() -> None:
    plan = plan_approach(HOME, RED_CUBE, VOLUME, SPEED)
    assert [w.xyz_cm for w in plan] == [
        Vec3(RED_CUBE.x, RED_CUBE.y, TRAVEL_HEIGHT_CM),
        Vec3(RED_CUBE.x, RED_CUBE.y, RED_CUBE.z + SLOW_ZONE_CM),
        RED_CUBE,
    ]
    assert [w.max_speed_cm_s for w in plan] == [SPEED, SPEED, SLOW_SPEED_CM_S]
    _check_invariants(HOME, RED_CUBE, plan, SPEED)


def test_from_one_object_to_the_next_the_arm_lifts_first() -> None:
    plan = plan_approach(RED_CUBE, BLUE_BLOCK, VOLUME, SPEED)
    assert plan[0].xyz_cm == Vec3(RED_CUBE.x, RED_CUBE.y, TRAVEL_HEIGHT_CM)
    assert plan[1].xyz_cm == Vec3(BLUE_BLOCK.x, BLUE_BLOCK.y, TRAVEL_HEIGHT_CM)
    assert plan[-1].xyz_cm == BLUE_BLOCK
    _check_invariants(RED_CUBE, BLUE_BLOCK, plan, SPEED)


def test_from_an_object_to_a_point_in_the_air_the_arm_lifts_then_goes_straight() -> None:
    plan = plan_approach(RED_CUBE, HOME, VOLUME, SPEED)
    assert [w.xyz_cm for w in plan] == [Vec3(RED_CUBE.x, RED_CUBE.y, TRAVEL_HEIGHT_CM), HOME]
    assert all(w.max_speed_cm_s == SPEED for w in plan)


def test_high_moves_and_small_corrections_go_straight() -> None:
    high = Vec3(10.0, 35.0, 25.0)
    assert plan_approach(HOME, high, VOLUME, SPEED) == (Waypoint(high, SPEED),)
    nudge = Vec3(RED_CUBE.x + 0.5, RED_CUBE.y, RED_CUBE.z)
    assert plan_approach(RED_CUBE, nudge, VOLUME, SPEED) == (Waypoint(nudge, SLOW_SPEED_CM_S),)


def test_a_slow_command_stays_slow_and_a_bad_speed_is_refused() -> None:
    plan = plan_approach(HOME, RED_CUBE, VOLUME, 2.0)
    assert all(w.max_speed_cm_s == 2.0 for w in plan)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="max_speed_cm_s"):
            plan_approach(HOME, RED_CUBE, VOLUME, bad)


def test_every_plan_keeps_to_the_volume_the_limit_and_the_travel_height() -> None:
    rng = np.random.default_rng(13)
    lo, hi = np.array(VOLUME.min_cm), np.array(VOLUME.max_cm)
    for _ in range(2000):
        start = Vec3(*rng.uniform(lo, hi))
        if rng.random() < 0.5:  # many moves start or end on the table
            start = Vec3(start.x, start.y, float(rng.uniform(1.0, 3.0)))
        goal = Vec3(*rng.uniform(lo - 3.0, hi + 3.0))  # goals a little outside too (clamped)
        if rng.random() < 0.5:
            goal = Vec3(goal.x, goal.y, float(rng.uniform(1.0, 3.0)))
        speed = float(rng.uniform(0.5, 20.0))
        _check_invariants(start, goal, plan_approach(start, goal, VOLUME, speed), speed)


# -- ApproachArm on the MuJoCo arm -------------------------------------------------------------


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Devices, SafetySupervisor, ApproachArm]]:
    devices = build_sim_devices(Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}))
    devices.arm.open()
    supervisor = SafetySupervisor(devices.work_volume, max_sd_cm=3.0, max_speed_cm_s=SPEED, watchdog_s=0.5)
    yield devices, supervisor, ApproachArm(devices.arm, supervisor)
    devices.arm.close()


def _run(devices: Devices, arm: ApproachArm, seconds: float) -> list[Vec3]:
    """Step the world and the wrapper at the control rate; the end point every 10 ms."""
    world = devices.sim_world
    assert world is not None
    path = []
    for _ in range(round(seconds / 0.01)):
        world.advance_to(world.clock.now() + 0.01)
        arm.tick(world.clock.now())
        path.append(arm.state().ee_xyz_cm)
    return path


def test_the_arm_follows_the_waypoints_and_reports_moving_until_it_is_there(
    rig: tuple[Devices, SafetySupervisor, ApproachArm],
) -> None:
    devices, _, arm = rig
    sent = arm.send(ArmCommand(0.0, RED_CUBE, None, SPEED))
    assert sent.xyz_cm == RED_CUBE and sent.max_speed_cm_s == SPEED
    assert arm.planned_travel_s is not None and arm.planned_travel_s > HOME.distance_to(RED_CUBE) / SPEED
    assert arm.state().moving and len(arm.pending) == 2
    path = _run(devices, arm, arm.planned_travel_s + 1.0)
    assert not arm.state().moving and not arm.pending
    assert path[-1].distance_to(RED_CUBE) < 0.5
    # Over the cube it came down (nearly) vertically: nothing low was swept sideways.
    low = [p for p in path if p.z < TRAVEL_HEIGHT_CM - 1.0]
    assert low and max(_horizontal(p, RED_CUBE) for p in low) < 1.0


def test_after_an_emergency_stop_the_rest_of_the_plan_is_never_sent_even_once_reset(
    rig: tuple[Devices, SafetySupervisor, ApproachArm],
) -> None:
    devices, supervisor, arm = rig
    world = devices.sim_world
    assert world is not None
    arm.send(ArmCommand(0.0, RED_CUBE, None, SPEED))
    first = Vec3(RED_CUBE.x, RED_CUBE.y, TRAVEL_HEIGHT_CM)
    # The worst moment: the arm has just reached a waypoint, and the system's stop and reset
    # both happen before the next control tick would send the next one.
    world.advance_to(world.clock.now() + 4.0)
    assert arm.state().ee_xyz_cm.distance_to(first) < 0.3 and arm.pending
    supervisor.emergency_stop()
    devices.arm.stop()
    supervisor.reset_emergency_stop()
    devices.arm.resume()
    path = _run(devices, arm, 5.0)
    assert not arm.pending and not arm.state().moving
    assert max(p.distance_to(first) for p in path) < 0.3
