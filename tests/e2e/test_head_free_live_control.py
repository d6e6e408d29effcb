"""End to end with a head-free participant and motion capture on the head (issue 14): the console's
calibration learns the head geometry, and live control then sends the arm to a fixated object
after the head has moved by a centimetre. Everything is real (MuJoCo arm, simulated participant,
calibration run, GP fit, SQLite, gaze cursor and supervisor); only time is simulated."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.config import Settings
from backend.runtime.system import VergenceSystem
from backend.study.store import Store
from backend.types import Vec3

pytestmark = pytest.mark.slow


@pytest.fixture
def system(tmp_path: Path) -> Iterator[VergenceSystem]:
    settings = Settings(
        data_dir=tmp_path,
        sim={"arm_model": "builtin", "participant_seed": 4, "head_support": "free"},
        calibration={"duration_s": 120.0, "countdown_s": 1.0, "validation_points": 3, "validation_hold_s": 1.5},
        server={"enable_viser": False},
    )
    store = Store(settings.resolved_database_url)
    s = VergenceSystem(settings, store)
    s.open()
    yield s
    s.close()
    store.close()


def test_the_arm_goes_where_a_head_free_participant_looks_after_the_head_moved(system: VergenceSystem) -> None:
    store = system.store
    participant = store.create_participant("HEADFREE")
    system.start_calibration(participant.id, "gp")
    run = system.calibration_run
    assert run is not None
    for _ in range(600):
        system.step_sim(0.5)
        if system.calibration_progress().state in ("done", "failed"):
            break
    run.join(120.0)
    progress = system.calibration_progress()
    assert progress.state == "done", progress.message
    assert progress.calibration_id is not None
    assert store.calibration_report(progress.calibration_id)["inputs"] == "pupil+head"
    store.set_calibration_status(progress.calibration_id, "accepted")

    world = system.sim
    assert world is not None
    # The head moves by about a centimetre and a few degrees, then stays (its own drift aside).
    world.participant.set_head_offset(Vec3(0.6, -0.5, 0.5), Vec3(2.0, -2.0, 1.0))
    system.start_control(participant.id)
    system.step_sim(2.0)
    world.attend("green_can")
    target = world.object_positions_cm()["green_can"]
    # The arm reaches the can (its approach stops on top of it) within a few cm, where pupils alone
    # would be tens of cm off after a centimetre of head movement. A first estimate taken while
    # vergence still settles may send it part way first; the next fixation corrects it.
    distance = float("inf")
    for _ in range(80):
        system.step_sim(0.5)
        distance = system.control_state().arm.ee_xyz_cm.distance_to(target)
        if distance < 4.0:
            break
    cursor = system.control_state().cursor
    assert cursor is not None
    events = [f"{e.t_s:.1f} {e.kind}: {e.detail}" for e in cursor.events if e.kind != "blink"]
    assert distance < 4.0, (distance, events[-10:])
    assert 1 <= sum(e.kind == "move" for e in cursor.events) <= 3, events
