"""The bionic eye's 3-D view draws a snapshot where the snapshot says things are."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
import viser.transforms as vtf

from backend.runtime.eye_service import EyeSnapshot
from backend.types import EyeAngles
from backend.view3d.eye_view import EyeScene3D
from backend.view3d.scene import start_viser
from tests.view3d.test_scene import _free_port


@pytest.fixture()
def scene() -> Iterator[EyeScene3D]:
    server = start_viser(host="127.0.0.1", port=_free_port())
    try:
        yield EyeScene3D(server)
    finally:
        server.stop()


def test_hidden_until_the_eye_runs_then_drawn_relative_to_the_base(scene: EyeScene3D) -> None:
    scene.update(EyeSnapshot(running=False, vor=True, tracker="pf", estopped=False))
    assert not scene.base.visible and not scene.frustum.visible
    # The MuJoCo camera looking along the world's +x (its -z), y up = the world's +z.
    mj_cam = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    snap = EyeSnapshot(
        running=True,
        vor=True,
        tracker="pf",
        estopped=False,
        t_s=3.0,
        eye=EyeAngles(0.1, 0.0, 0.0),
        base_xyz_m=(5.0, 2.0, 0.15),
        base_rpy_rad=(0.05, -0.02, 0.0),
        eye_xyz_m=(5.2, 2.0, 0.45),
        eye_rot=tuple(tuple(r) for r in mj_cam),
        target_xyz_m=(7.0, 2.5, 0.9),
        fovy_deg=45.0,
        image_size_px=(320, 240),
    )
    scene.update(snap)
    assert scene.base.visible and scene.frustum.visible and scene.updates == 1
    np.testing.assert_allclose(
        scene.base.position, (0.0, 0.0, 0.15), atol=1e-9
    )  # the view travels with the base
    np.testing.assert_allclose(scene.frustum.position, (0.2, 0.0, 0.45), atol=1e-9)
    np.testing.assert_allclose(scene.target.position[:2], (2.0, 0.5), atol=1e-9)
    # The frustum looks along +z of its own frame (OpenCV): that axis must be the world's +x here.
    optical = vtf.SO3(np.asarray(scene.frustum.wxyz)).as_matrix()[:, 2]
    np.testing.assert_allclose(optical, (1.0, 0.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(scene.sight.points[0, 1], (2.0, 0.5, 0.9), atol=1e-6)
    # Turned by the base's heading: a base facing +y sees the same scene ahead of it.
    turned = EyeSnapshot(
        running=True,
        vor=True,
        tracker="pf",
        estopped=False,
        t_s=3.1,
        base_xyz_m=(5.0, 2.0, 0.15),
        base_rpy_rad=(0.0, 0.0, math.pi / 2),
        eye_xyz_m=(5.0, 2.2, 0.45),
        eye_rot=tuple(tuple(r) for r in mj_cam),
        target_xyz_m=(4.5, 4.0, 0.9),
        fovy_deg=45.0,
    )
    scene.update(turned)
    np.testing.assert_allclose(scene.frustum.position, (0.2, 0.0, 0.45), atol=1e-9)
    np.testing.assert_allclose(scene.target.position[:2], (2.0, 0.5), atol=1e-9)
