"""The simulated scene's *Reset scene* against the real app (MuJoCo world, SQLite), loops not
started: time passes only where a test steps it (issue 13, item 5)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.calibration.baseline import PolynomialCalibration
from backend.calibration.geometry import Standardizer
from backend.config import Settings
from backend.runtime.system import VergenceSystem
from backend.types import ArmCommand, Vec3
from sim.world import SimWorld
from tests.authn import authorize


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as c:
        yield authorize(c)


def _system(client: TestClient) -> VergenceSystem:
    return client.app.state.system  # type: ignore[attr-defined,no-any-return]


def knock(world: SimWorld, name: str, xyz_cm: Vec3, spin_rad_s: float = 3.0) -> None:
    """Put an object down tipped over (45 deg about x) at ``xyz_cm``, tumbling: knocked over."""
    with world.lock:
        model, data = world.arm.model, world.arm.data
        joint = int(model.body_jntadr[world.arm.arm.object_body_ids[name]])
        qadr, dadr = int(model.jnt_qposadr[joint]), int(model.jnt_dofadr[joint])
        half = math.radians(45.0) / 2
        data.qpos[qadr : qadr + 7] = (*(np.array(xyz_cm) / 100.0), math.cos(half), math.sin(half), 0.0, 0.0)
        data.qvel[dadr : dadr + 6] = (0.05, 0.0, 0.0, spin_rad_s, 0.0, 0.0)
        mujoco.mj_forward(model, data)


def upright_and_still(world: SimWorld, name: str) -> bool:
    with world.lock:
        model, data = world.arm.model, world.arm.data
        body = world.arm.arm.object_body_ids[name]
        dadr = int(model.jnt_dofadr[int(model.body_jntadr[body])])
        tilt = 2.0 * math.degrees(math.acos(min(1.0, abs(float(data.xquat[body][0])))))
        return tilt < 1.0 and float(np.max(np.abs(data.qvel[dadr : dadr + 6]))) < 0.01


def _places(world: SimWorld) -> dict[str, Vec3]:
    return {o.name: o.xyz_cm for o in world.arm.arm.objects}


def test_reset_scene_puts_knocked_objects_back_upright_and_at_rest(client: TestClient) -> None:
    system = _system(client)
    world = system.sim
    assert world is not None
    places = _places(world)
    knock(world, "green_can", Vec3(0.0, 294.0, 1.5))  # where issue 13 found it: off the table
    knock(world, "red_cube", Vec3(-23.0, 30.0, 1.5))
    system.step_sim(0.3)
    assert world.object_positions_cm()["red_cube"].distance_to(places["red_cube"]) > 5.0

    r = client.post("/api/v1/sim/reset")
    assert r.status_code == 200, r.text
    reported = {o["name"]: Vec3(*o["xyz_cm"]) for o in r.json()["objects"]}
    system.step_sim(1.0)  # and they stay there
    now = world.object_positions_cm()
    for name, place in places.items():
        assert reported[name].distance_to(place) < 0.2, (name, reported[name])
        assert now[name].distance_to(place) < 0.2, (name, now[name])
        assert upright_and_still(world, name), name


def _accept_constant_calibration(system: VergenceSystem) -> int:
    participant = system.store.create_participant("SCENE01")
    coef = np.zeros((15, 3))
    coef[0] = system.arm.home_xyz_cm()  # every gaze sample maps to where the arm rests
    model = PolynomialCalibration(Standardizer(np.full(4, 160.0), np.full(4, 40.0)), coef, np.full(3, 0.3))
    record = system.store.add_calibration(participant.id, "poly", model.to_bytes(), {}, 100, None)
    system.store.set_calibration_status(record.id, "accepted")
    return participant.id


def test_reset_scene_is_refused_while_live_control_runs_and_nothing_moves(client: TestClient) -> None:
    system = _system(client)
    world = system.sim
    assert world is not None
    pid = _accept_constant_calibration(system)
    assert client.post("/api/v1/control/start", json={"participant_id": pid}).status_code == 200
    knock(world, "red_cube", Vec3(-23.0, 30.0, 1.5), spin_rad_s=0.0)
    before = world.object_positions_cm()
    r = client.post("/api/v1/sim/reset")
    assert r.status_code == 409
    assert "stop live control first" in r.json()["detail"]
    assert world.object_positions_cm() == before
    client.post("/api/v1/control/stop")
    assert client.post("/api/v1/sim/reset").status_code == 200


def test_reset_scene_is_refused_while_the_arm_moves_or_calibrates(client: TestClient) -> None:
    system = _system(client)
    world = system.sim
    assert world is not None
    knock(world, "blue_block", Vec3(18.0, 22.0, 1.5), spin_rad_s=0.0)
    before = world.object_positions_cm()
    system.arm.send(ArmCommand(0.0, Vec3(0.0, 30.0, 15.0), None, 5.0))
    r = client.post("/api/v1/sim/reset")
    assert r.status_code == 409 and "the arm is still moving" in r.json()["detail"]
    assert world.object_positions_cm() == before
    system.step_sim(5.0)  # arrived and still
    pid = client.post("/api/v1/participants", json={"code": "SCENE02"}).json()["id"]
    assert client.post("/api/v1/calibration/session", json={"participant_id": pid}).status_code in (200, 201)
    r = client.post("/api/v1/sim/reset")
    assert r.status_code == 409 and "calibration is running" in r.json()["detail"]
    client.post("/api/v1/calibration/session/cancel")
    system.step_sim(3.0)
    assert client.post("/api/v1/sim/reset").status_code == 200


def test_reset_scene_is_refused_where_the_closed_gripper_holds_an_objects_place(client: TestClient) -> None:
    system = _system(client)
    world = system.sim
    assert world is not None
    cube = _places(world)["red_cube"]
    knock(world, "red_cube", Vec3(-18.0, 38.0, 1.5), spin_rad_s=0.0)
    system.arm.send(ArmCommand(0.0, cube, True, 10.0))  # the closed gripper where the cube belongs
    system.step_sim(6.0)
    before = world.object_positions_cm()
    r = client.post("/api/v1/sim/reset")
    assert r.status_code == 409
    assert "where the red cube goes" in r.json()["detail"] and "open the gripper" in r.json()["detail"]
    assert world.object_positions_cm() == before
    system.arm.send(ArmCommand(0.0, cube, False, 10.0))  # opened, the cube fits between the fingers
    system.step_sim(3.0)
    assert client.post("/api/v1/sim/reset").status_code == 200
    system.step_sim(1.0)
    assert world.object_positions_cm()["red_cube"].distance_to(cube) < 0.2
