"""The simulated world's clock stays on the physics step grid however it is advanced.

A clock kept as a running float sum drifts off the grid; ``advance_to(t)`` then finds the next
step ending a hair after ``t`` and does nothing, and a caller stepping to ``t`` (``step_sim``)
waits for ever. It happened two minutes into a simulated live-control session.
"""

from __future__ import annotations

import math

import pytest

from sim.arm_model import load_arm_model
from sim.arm_sim import ArmSim
from sim.participant import ParticipantParams, SimParticipant
from sim.world import SimWorld


@pytest.fixture(scope="module")
def world() -> SimWorld:
    return SimWorld(ArmSim(load_arm_model("builtin")), SimParticipant(ParticipantParams.sample(11), 11))


def test_advancing_in_control_periods_reaches_each_target_exactly_on_the_grid(world: SimWorld) -> None:
    dt = world.arm.timestep_s
    start = world.clock.now()
    # 150 s in 10 ms periods, the way step_sim drives it: with a summed clock this stalled
    # at 128.498 s (seed 11's live-control session).
    target = start
    for _ in range(15_000):
        target += 0.01
        world.advance_to(target)
        assert world.clock.now() == pytest.approx(target, abs=dt / 2), "the world stalled short of its target"
    steps = (world.clock.now() - start) / dt
    assert steps == pytest.approx(round(steps), abs=1e-9)
    assert math.isclose(world.clock.now() - start, round(steps) * dt, rel_tol=0.0, abs_tol=1e-12)


def test_a_target_between_steps_runs_only_the_whole_steps_before_it(world: SimWorld) -> None:
    dt = world.arm.timestep_s
    now = world.clock.now()
    world.advance_to(now + 2.5 * dt)
    assert world.clock.now() == pytest.approx(now + 2 * dt, abs=1e-12)
    world.advance_to(now + 2.5 * dt)  # nothing left to do: no step, no error
    assert world.clock.now() == pytest.approx(now + 2 * dt, abs=1e-12)
