"""End to end in simulated time: calibrate a simulated participant, fixate an object, wink.

Everything is real: the MuJoCo arm, the simulated participant's eye cameras, the
calibration run with its trajectory and validation, the GP fit, the SQLite store, the
live gaze cursor with its safety supervisor. Only time is simulated (faster than real).
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from backend.config import Settings
from backend.errors import ConflictError
from backend.runtime.system import VergenceSystem
from backend.study.store import Store
from backend.types import GripperState

pytestmark = pytest.mark.slow


@pytest.fixture
def system(tmp_path: Path) -> Iterator[VergenceSystem]:
    settings = Settings(
        data_dir=tmp_path,
        sim={"arm_model": "builtin", "participant_seed": 11, "marker_latency_s": 0.05},
        calibration={"duration_s": 60.0, "countdown_s": 1.0, "validation_points": 5},
        server={"enable_viser": False},
        lsl={"source_id": f"vergence-test-{uuid.uuid4().hex[:8]}"},
    )
    store = Store(settings.resolved_database_url)
    s = VergenceSystem(settings, store)
    s.open()
    yield s
    s.close()
    store.close()


def _lsl_inlets(source_id: str) -> tuple[Any, Any]:
    pylsl = pytest.importorskip("pylsl")
    inlets = []
    for suffix in ("gaze3d", "events"):
        streams = pylsl.resolve_byprop("source_id", f"{source_id}-{suffix}", timeout=5.0)
        assert streams, f"no LSL stream {source_id}-{suffix}"
        inlet = pylsl.StreamInlet(streams[0])
        inlet.open_stream(timeout=5.0)
        inlets.append(inlet)
    return inlets[0], inlets[1]


def _calibrate(system: VergenceSystem, participant_id: int) -> int:
    system.start_calibration(participant_id, "gp")
    run = system.calibration_run
    assert run is not None
    for _ in range(400):  # at most 200 s of simulated time
        system.step_sim(0.5)
        if system.calibration_progress().state in ("fitting", "done", "failed"):
            break
    run.join(120.0)
    progress = system.calibration_progress()
    assert progress.state == "done", progress.message
    assert 300 <= progress.accepted_points <= 1500
    assert progress.calibration_id is not None
    return progress.calibration_id


def test_a_participant_calibrates_fixates_an_object_and_winks_to_grasp_it(system: VergenceSystem) -> None:
    world = system.sim
    assert world is not None
    participant = system.store.create_participant("E2E01")
    calibration_id = _calibrate(system, participant.id)
    report = system.store.calibration_report(calibration_id)
    assert report["validation"]["n_points"] >= 4
    system.store.set_calibration_status(calibration_id, "accepted")

    # Lab software listens on Lab Streaming Layer: the 3-D gaze and the events are published.
    outlets = system.open_lsl_outlets()
    assert outlets.available, outlets.reason
    gaze_in, events_in = _lsl_inlets(system.settings.lsl.source_id)

    system.start_control(participant.id)
    target_name = "green_can"
    world.attend(target_name)
    system.step_sim(8.0)  # fixate: the dwell fires, the arm travels there
    state = system.control_state()
    assert state.cursor is not None
    moves = [e for e in state.cursor.events if e.kind == "move"]
    assert moves, f"no move command; events: {state.cursor.events}"
    target = world.object_positions_cm()[target_name]
    assert state.arm.ee_xyz_cm.distance_to(target) < 2.0, (state.arm.ee_xyz_cm, target)
    assert state.arm.gripper is GripperState.OPEN

    gaze, _ = gaze_in.pull_chunk(timeout=2.0, max_samples=100_000)
    assert len(gaze) > 100
    last = gaze[-1]
    assert math.dist(last[:3], target) < 4.0, (last, target)  # x, y, z [cm] near the fixated can
    assert all(sd >= 0 for sd in last[3:])
    labels = [e[0] for e in events_in.pull_chunk(timeout=2.0)[0]]
    assert any(label.startswith("control_started") for label in labels), labels
    assert any(label.startswith("move:") for label in labels), labels

    world.wink("left", 0.4)
    system.step_sim(3.0)
    state = system.control_state()
    assert state.arm.gripper is GripperState.CLOSED
    assert state.arm.ee_xyz_cm.distance_to(world.object_positions_cm()[target_name]) < 2.0


def test_emergency_stop_halts_the_arm_mid_move_and_its_reset_starts_nothing(system: VergenceSystem) -> None:
    world = system.sim
    assert world is not None
    participant = system.store.create_participant("E2E02")
    calibration_id = _calibrate(system, participant.id)
    system.store.set_calibration_status(calibration_id, "accepted")
    system.start_control(participant.id)
    world.attend("red_cube")
    for _ in range(100):
        system.step_sim(0.1)
        if system.arm.state().moving:
            break
    assert system.arm.state().moving
    system.emergency_stop()
    system.step_sim(0.5)
    held = system.arm.state().ee_xyz_cm
    world.attend("blue_block")
    system.step_sim(3.0)
    state = system.control_state()
    assert state.estopped and state.arm.stopped
    assert state.arm.ee_xyz_cm.distance_to(held) < 0.5
    assert not state.running and state.cursor is None  # the stop ended live control
    with pytest.raises(ConflictError, match="emergency stop is active"):
        system.start_control(participant.id)

    # The reset releases the latch and starts nothing: the participant keeps fixating the blue
    # block, and the arm stays where the stop left it until the operator starts again.
    system.reset_emergency_stop()
    system.step_sim(4.0)
    state = system.control_state()
    assert not state.estopped and not state.running
    assert not state.arm.moving and state.arm.ee_xyz_cm.distance_to(held) < 0.5

    system.start_control(participant.id)
    for _ in range(100):
        system.step_sim(0.1)
        if system.arm.state().moving:
            break
    assert system.arm.state().moving  # started again by a person: the fixation is a new target
