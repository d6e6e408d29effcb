"""A self-contained example snapshot: a two-link stand-in arm, three objects, a gaze cursor.

Used by the view's tests and for looking at the scene without the runtime
(``python -m backend.view3d.demo`` serves it on 127.0.0.1:8080 until interrupted).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from backend.types import DEFAULT_WORK_VOLUME, GripperState, Vec3
from backend.view3d.snapshot import ArmGeom, GazeCursor, SceneObject, SceneSnapshot

DEMO_OBJECTS = (
    SceneObject("red cup", Vec3(-12.0, 30.0, 4.0), Vec3(6.0, 6.0, 8.0), (0.80, 0.25, 0.22, 1.0), "cylinder"),
    SceneObject("green block", Vec3(0.0, 34.0, 2.5), Vec3(5.0, 5.0, 5.0), (0.30, 0.65, 0.35, 1.0), "box"),
    SceneObject("blue ball", Vec3(12.0, 28.0, 3.0), Vec3(6.0, 6.0, 6.0), (0.25, 0.40, 0.80, 1.0), "sphere"),
)


def _quat_between_z_and(v: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    """The shortest rotation taking +z onto ``v`` (wxyz)."""
    v = v / max(float(np.linalg.norm(v)), 1e-12)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, v)
    s = float(np.linalg.norm(axis))
    c = float(np.dot(z, v))
    if s < 1e-9:
        return (1.0, 0.0, 0.0, 0.0) if c > 0 else (0.0, 1.0, 0.0, 0.0)
    angle = math.atan2(s, c)
    axis = axis / s * math.sin(angle / 2)
    return (math.cos(angle / 2), float(axis[0]), float(axis[1]), float(axis[2]))


UPPER_ARM_CM = 24.0
FOREARM_CM = 24.0
SHOULDER_CM = Vec3(0.0, 0.0, 12.0)


def demo_arm(ee_cm: Vec3, gripper: GripperState = GripperState.OPEN) -> tuple[ArmGeom, ...]:
    """A base, a shoulder and two fixed-length capsule links reaching for ``ee_cm`` (elbow up)."""
    shoulder = np.asarray(SHOULDER_CM, dtype=np.float64)
    reach = np.asarray(ee_cm, dtype=np.float64) - shoulder
    d = float(np.clip(np.linalg.norm(reach), 1.0, UPPER_ARM_CM + FOREARM_CM - 1e-3))
    u = reach / max(float(np.linalg.norm(reach)), 1e-9)
    ee = shoulder + d * u
    # Elbow: law of cosines in the vertical plane through the reach direction, bent upwards.
    a = (UPPER_ARM_CM**2 - FOREARM_CM**2 + d**2) / (2 * d)
    h = math.sqrt(max(UPPER_ARM_CM**2 - a**2, 0.0))
    up = np.array([0.0, 0.0, 1.0]) - u * u[2]
    up = up / max(float(np.linalg.norm(up)), 1e-9)
    elbow = shoulder + a * u + h * up
    geoms = [
        ArmGeom("base", "cylinder", (6.0, 3.0), (0.35, 0.37, 0.40, 1.0), Vec3(0.0, 0.0, 3.0)),
        ArmGeom("shoulder", "sphere", (3.5,), (0.45, 0.47, 0.50, 1.0), Vec3(*shoulder)),
        ArmGeom("elbow", "sphere", (2.6,), (0.45, 0.47, 0.50, 1.0), Vec3(*elbow)),
    ]
    for name, p0, p1, length in (
        ("upper_arm", shoulder, elbow, UPPER_ARM_CM),
        ("forearm", elbow, ee, FOREARM_CM),
    ):
        geoms.append(
            ArmGeom(
                name,
                "capsule",
                (2.0, length / 2),
                (0.58, 0.60, 0.63, 1.0),
                Vec3(*((p0 + p1) / 2)),
                _quat_between_z_and(p1 - p0),
            )
        )
    gap = 1.0 if gripper is GripperState.CLOSED else 3.0
    for side, sign in (("left", -1.0), ("right", 1.0)):
        geoms.append(
            ArmGeom(
                f"finger_{side}",
                "box",
                (0.4, 0.8, 2.0),
                (0.25, 0.27, 0.30, 1.0),
                Vec3(ee[0] + sign * gap, ee[1], ee[2] - 1.0),
            )
        )
    return tuple(geoms)


def demo_path(n: int = 600) -> npt.NDArray[np.float64]:
    """A smooth 3-D Lissajous path filling the default work volume [cm], (n, 3)."""
    t = np.linspace(0.0, 2 * math.pi, n)
    c = np.asarray(DEFAULT_WORK_VOLUME.centre_cm)
    h = np.asarray(DEFAULT_WORK_VOLUME.size_cm) / 2 * 0.85
    return np.stack(
        [c[0] + h[0] * np.sin(3 * t), c[1] + h[1] * np.sin(2 * t + 0.4), c[2] + h[2] * np.sin(5 * t)], axis=1
    )


_DEMO_PATH = demo_path()


def demo_validation_points() -> tuple[Vec3, ...]:
    c = DEFAULT_WORK_VOLUME.centre_cm
    return tuple(
        Vec3(c.x + dx, c.y + dy, c.z + dz)
        for dx, dy, dz in ((-10, -5, -8), (10, -5, 8), (0, 5, 0), (-10, 5, 8), (10, 5, -8))
    )


def demo_snapshot(t_s: float = 0.0, *, calibrating: bool = False) -> SceneSnapshot:
    """The scene at time ``t_s``: the cursor circles the green block; the arm follows."""
    gaze_xyz = Vec3(4.0 * math.cos(t_s), 32.0 + 3.0 * math.sin(t_s), 8.0 + 2.0 * math.sin(2 * t_s))
    sd = Vec3(0.6 + 0.3 * math.sin(t_s) ** 2, 0.9, 1.4 + 0.8 * math.sin(t_s) ** 2)
    ee = Vec3(2.0 * math.cos(t_s), 30.0, 14.0)
    eyes = (Vec3(-3.15, 75.0, 35.0), Vec3(3.15, 75.0, 35.0))
    path = _DEMO_PATH if calibrating else None
    marker = Vec3(*path[int(t_s * 20) % len(path)]) if path is not None else None
    return SceneSnapshot(
        t_s=t_s,
        arm_geoms=demo_arm(marker or ee),
        ee_xyz_cm=marker or ee,
        gripper=GripperState.OPEN,
        objects=DEMO_OBJECTS if not calibrating else (),
        attended_object="green block" if not calibrating else None,
        gaze=GazeCursor(gaze_xyz, sd),
        eyes_cm=eyes,
        command_target_cm=None if calibrating else Vec3(0.0, 34.0, 5.0),
        calibration_path_cm=path,
        validation_points_cm=demo_validation_points() if calibrating else (),
        validation_index=None,
        marker_target_cm=marker,
    )


def main() -> None:  # pragma: no cover - manual tool
    import logging
    import time

    from backend.view3d.scene import Scene3D, start_viser

    logging.basicConfig(level=logging.INFO)
    server = start_viser()
    scene = Scene3D(server)
    t0 = time.monotonic()
    try:
        while True:
            scene.update(demo_snapshot(time.monotonic() - t0))
            time.sleep(0.05)
    except KeyboardInterrupt:
        server.stop()


if __name__ == "__main__":  # pragma: no cover
    main()
