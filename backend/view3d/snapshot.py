"""What the 3-D view draws: one immutable snapshot of the world, built by the runtime.

Every length here is in centimetres in the world frame of ``backend.types`` (x to the
participant's right, y towards the participant, z up), like the rest of the
boundary. The Viser scene converts to metres (its own unit) when it draws.

The snapshot carries no Viser or FastAPI types, so the runtime can build it
without importing the drawing code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from backend.types import DEFAULT_WORK_VOLUME, GripperState, Vec3, WorkVolume

GeomType = Literal["box", "capsule", "cylinder", "sphere", "ellipsoid", "plane", "mesh"]

Rgba = tuple[float, float, float, float]
"""Colour as red, green, blue, alpha, each in [0, 1] (MuJoCo's ``rgba`` convention)."""

Quat = tuple[float, float, float, float]
"""Rotation quaternion, scalar first (w, x, y, z), world frame from geom frame."""


@dataclass(frozen=True, slots=True)
class ArmGeom:
    """One rigid piece of the arm, with MuJoCo's geom conventions but in centimetres.

    ``size_cm`` follows MuJoCo's ``geom_size``: box: three half-extents; sphere:
    radius; capsule and cylinder: radius, half-length along the geom's local z;
    ellipsoid: three semi-axes; plane: half-extents in x and y (0 = infinite: not drawn).
    A mesh geom carries its vertices [cm, geom frame] and triangle faces (vertex
    indices); ``size_cm`` is then ignored.
    """

    name: str
    type: GeomType
    size_cm: tuple[float, ...]
    rgba: Rgba
    pos_cm: Vec3
    quat_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)
    mesh_vertices_cm: npt.NDArray[np.float64] | None = field(default=None, compare=False)
    mesh_faces: npt.NDArray[np.int32] | None = field(default=None, compare=False)

    def shape_key(self) -> tuple[object, ...]:
        """What fixes the geom's shape (not its pose): a change means the handle is rebuilt."""
        mesh_id = (
            None
            if self.mesh_vertices_cm is None
            else (id(self.mesh_vertices_cm), self.mesh_vertices_cm.shape)
        )
        return (self.type, tuple(round(s, 4) for s in self.size_cm), self.rgba, mesh_id)


def arm_geoms_from_metres(
    geoms: Sequence[tuple[str, str, Sequence[float], Sequence[float], Sequence[float], Sequence[float]]],
) -> tuple[ArmGeom, ...]:
    """Convert ``(name, type, size_m, rgba, pos_m, quat_wxyz)`` tuples (MuJoCo's native metres) to ``ArmGeom``.

    Geom types other than box, capsule, cylinder, sphere, ellipsoid and plane (meshes
    without vertices, height fields) are skipped: the view draws what it can.
    """
    out: list[ArmGeom] = []
    for name, kind, size_m, rgba, pos_m, quat in geoms:
        if kind not in ("box", "capsule", "cylinder", "sphere", "ellipsoid", "plane"):
            continue
        out.append(
            ArmGeom(
                name=name,
                type=kind,  # type: ignore[arg-type]
                size_cm=tuple(100.0 * float(s) for s in size_m),
                rgba=(float(rgba[0]), float(rgba[1]), float(rgba[2]), float(rgba[3])),
                pos_cm=Vec3(100.0 * float(pos_m[0]), 100.0 * float(pos_m[1]), 100.0 * float(pos_m[2])),
                quat_wxyz=(float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
            )
        )
    return tuple(out)


@dataclass(frozen=True, slots=True)
class SceneObject:
    """A graspable object on the table. ``size_cm`` is the full extent in x, y, z."""

    name: str
    xyz_cm: Vec3
    size_cm: Vec3 = Vec3(5.0, 5.0, 5.0)
    rgba: Rgba = (0.85, 0.45, 0.25, 1.0)
    shape: Literal["box", "sphere", "cylinder"] = "box"


@dataclass(frozen=True, slots=True)
class GazeCursor:
    """The calibrated 3-D point of regard and its predictive sd per axis [cm]."""

    xyz_cm: Vec3
    sd_cm: Vec3


PlaneItemKind = Literal["learn", "stop", "rest", "custom", "target"]


@dataclass(frozen=True, slots=True)
class PlaneItem:
    """A gaze button or a lit push-button target on the workspace plane, by its corners
    (world cm, in order around the rectangle; a target's corners bound its disc)."""

    name: str
    kind: PlaneItemKind
    corners_cm: tuple[Vec3, Vec3, Vec3, Vec3]
    lit: bool = False  # a target the participant must reach now; a button just selected


@dataclass(frozen=True, slots=True)
class WorkspaceView:
    """The workspace mode of paper 001: the plane (Sigma_WS) with its gaze buttons and
    targets, the 2-D gaze point and the recent fixation groups (on the plane, world cm),
    and the learned sequence (the reach targets in order)."""

    corners_cm: tuple[
        Vec3, Vec3, Vec3, Vec3
    ]  # upper left (Sigma_WS origin), upper right, lower right, lower left
    items: tuple[PlaneItem, ...] = ()
    gaze_cm: Vec3 | None = None
    fixation_groups_cm: tuple[Vec3, ...] = ()
    learned_path_cm: tuple[Vec3, ...] = ()
    state: str = ""


# Half the interpupillary distance the view places the believed eyes at [cm] (a typical adult's
# 6.3 cm), along the head frame's x; the left eye on +x (``backend.types``).
HALF_IPD_CM = 3.15


@dataclass(frozen=True, slots=True)
class BelievedHead:
    """The head as the system believes it is, from the head pose source: the reported point near
    the eyes, the head frame (wxyz, head -> world) and the two eyes [cm, world]."""

    position_cm: Vec3
    orientation_wxyz: Quat
    left_eye_cm: Vec3
    right_eye_cm: Vec3


def rotate(q: Quat, v: tuple[float, float, float]) -> Vec3:
    """``v`` turned by the unit quaternion ``q`` (wxyz)."""
    w, x, y, z = q
    return Vec3(
        (1 - 2 * (y * y + z * z)) * v[0] + 2 * (x * y - z * w) * v[1] + 2 * (x * z + y * w) * v[2],
        2 * (x * y + z * w) * v[0] + (1 - 2 * (x * x + z * z)) * v[1] + 2 * (y * z - x * w) * v[2],
        2 * (x * z - y * w) * v[0] + 2 * (y * z + x * w) * v[1] + (1 - 2 * (x * x + y * y)) * v[2],
    )


def believed_head(
    position_cm: Sequence[float], orientation_wxyz: Sequence[float], half_ipd_cm: float = HALF_IPD_CM
) -> BelievedHead | None:
    """The head and eyes drawn for a head pose; None for a lost (non-finite) pose."""
    values = (*position_cm, *orientation_wxyz)
    if len(values) != 7 or not all(np.isfinite(values)):
        return None
    n = float(np.linalg.norm(orientation_wxyz))
    if n < 1e-9:
        return None
    q: Quat = (
        float(orientation_wxyz[0]) / n,
        float(orientation_wxyz[1]) / n,
        float(orientation_wxyz[2]) / n,
        float(orientation_wxyz[3]) / n,
    )
    p = Vec3(float(position_cm[0]), float(position_cm[1]), float(position_cm[2]))
    dx = rotate(q, (half_ipd_cm, 0.0, 0.0))
    return BelievedHead(
        position_cm=p,
        orientation_wxyz=q,
        left_eye_cm=Vec3(p.x + dx.x, p.y + dx.y, p.z + dx.z),
        right_eye_cm=Vec3(p.x - dx.x, p.y - dx.y, p.z - dx.z),
    )


@dataclass(frozen=True, slots=True)
class SceneSnapshot:
    """Everything the 3-D view shows at one instant. Lengths in centimetres, world frame.

    ``calibration_path_cm`` is an (N, 3) array of the marker's planned path (drawn as a
    polyline); pass the same array object from one snapshot to the next while it does
    not change, so the view does not resend it. ``validation_index`` is the 0-based
    index of the validation point being held now (None outside validation).
    ``max_gaze_sd_cm`` is the command threshold: a cursor whose sd (root of the summed
    variances) is above it is drawn as "too uncertain to command".
    """

    t_s: float = 0.0
    work_volume: WorkVolume = DEFAULT_WORK_VOLUME
    arm_geoms: tuple[ArmGeom, ...] = ()
    ee_xyz_cm: Vec3 | None = None
    gripper: GripperState = GripperState.OPEN
    arm_moving: bool = False
    objects: tuple[SceneObject, ...] = ()
    attended_object: str | None = None
    gaze: GazeCursor | None = None
    max_gaze_sd_cm: float = 3.0
    eyes_cm: tuple[Vec3, Vec3] | None = None
    # The head as the head pose source reports it (None without one, or while it is lost).
    head: BelievedHead | None = None
    command_target_cm: Vec3 | None = None
    refusal_reason: str | None = None
    calibration_path_cm: npt.NDArray[np.float64] | None = field(default=None, compare=False)
    validation_points_cm: tuple[Vec3, ...] = ()
    validation_index: int | None = None
    marker_target_cm: Vec3 | None = None
    workspace: WorkspaceView | None = None
    show_table: bool = True  # the 3-D cursor's table; the workspace mode has its plane instead

    @property
    def last_command_refused(self) -> bool:
        return self.refusal_reason is not None
