"""Live control in MuJoCo leaves the objects where they are (issue 13, item 5).

The participant looks at each object on the table in turn, then back at the start; the live gaze
cursor sends the arm to each. Before the fix every move was a straight line: from the red cube to
the green can at table height the open gripper carried the cube along, and the can and the blue
block were pushed up to 11 cm. Now moves near the table lift, travel over and descend slowly.

Everything is real (the simulated participant's eyes, the dwell detector, the safety supervisor,
the MuJoCo arm and objects) except the calibration: a constant one per target, so the gaze point
is exactly the object's centre and what is tested is the arm's path, not the calibration's error.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.geometry import Standardizer
from backend.config import Settings
from backend.runtime.system import VergenceSystem
from backend.study.store import Store
from backend.types import Vec3

pytestmark = pytest.mark.slow


@pytest.fixture(params=["builtin", "menagerie"])
def system(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[VergenceSystem]:
    if request.param == "menagerie":
        from sim.arm_model import menagerie_available_offline

        if not menagerie_available_offline():
            pytest.skip("the Menagerie WidowX is not available offline (set MENAGERIE_ROOT)")
    settings = Settings(
        data_dir=tmp_path,
        sim={"arm_model": request.param, "participant_seed": 11},
        server={"enable_viser": False},
    )
    store = Store(settings.resolved_database_url)
    s = VergenceSystem(settings, store)
    s.open()
    yield s
    s.close()
    store.close()


def _accept_calibration_at(system: VergenceSystem, participant_id: int, xyz_cm: Vec3) -> None:
    """An accepted calibration that maps every gaze sample to ``xyz_cm`` (sd 0.3 cm per axis)."""
    coef = np.zeros((15, 3))
    coef[0] = xyz_cm
    model = PolynomialCalibration(Standardizer(np.full(4, 160.0), np.full(4, 40.0)), coef, np.full(3, 0.3))
    record = system.store.add_calibration(participant_id, "poly", model.to_bytes(), {}, 100, None)
    system.store.set_calibration_status(record.id, "accepted")


def test_looking_at_each_object_and_back_leaves_every_object_in_its_place(system: VergenceSystem) -> None:
    world = system.sim
    assert world is not None
    participant = system.store.create_participant("APPROACH01")
    system.step_sim(0.5)  # the objects settle on the table
    placed = world.object_positions_cm()
    start = system.arm.state().ee_xyz_cm
    limit = system.settings.control.max_speed_cm_s
    volume = system.arm.reach_volume
    fastest = 0.0
    for name in ("red_cube", "green_can", "blue_block", "red_cube", None):
        target = start if name is None else placed[name]
        _accept_calibration_at(system, participant.id, target)
        system.start_control(participant.id)
        world.attend(name)
        arrived = False
        for _ in range(400):  # at most 20 s of simulated time per move
            system.step_sim(0.05)
            fastest = max(fastest, world.arm.ee_speed_cm_s())
            assert volume.contains(world.arm.marker_xyz_cm(), margin_cm=0.5)
            state = system.control_state()
            assert state.cursor is not None
            if any(e.kind == "arrived" for e in state.cursor.events):
                arrived = True
                break
        state = system.control_state()
        assert state.cursor is not None
        assert arrived, f"the arm did not reach {name or 'its start'}: {state.cursor.events}"
        assert any(e.kind == "move" for e in state.cursor.events)
        assert state.arm.ee_xyz_cm.distance_to(volume.clamp(target)) < 1.5, (name, state.arm.ee_xyz_cm)
        system.stop_control()
        moved = {n: p.distance_to(placed[n]) for n, p in world.object_positions_cm().items()}
        assert max(moved.values()) < 0.5, (
            f"after the move to {name or 'the start'} objects moved [cm]: {moved}"
        )
    assert fastest <= limit + 0.1, f"the end point reached {fastest:.2f} cm/s, over the {limit} cm/s limit"
