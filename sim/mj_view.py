"""Visual geoms of a MuJoCo model for the 3-D view, shared by every simulated arm."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from backend.types import Vec3

FloatArray = npt.NDArray[np.float64]
_NO_OFFSET = Vec3(0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ViewGeom:
    """One visual geom and its current pose, for the 3-D view (Viser), in centimetres.

    Field names and conventions match ``backend.view3d.snapshot.ArmGeom``: ``size_cm`` is
    MuJoCo's ``geom_size`` in cm (box: half-extents; sphere: radius; capsule and cylinder:
    radius and half-length along local z; plane: half-extents in x, y). ``pos_cm`` and
    ``quat_wxyz`` are the geom frame in the world. A mesh carries its vertices [cm, geom
    frame] and triangle faces; the arrays are shared between calls (read-only), so a viewer
    can key its handles on them.
    """

    name: str
    type: str
    size_cm: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    pos_cm: Vec3
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mesh_vertices_cm: FloatArray | None = field(default=None, compare=False)
    mesh_faces: npt.NDArray[np.int32] | None = field(default=None, compare=False)


_GEOM_TYPE_NAMES = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_MESH): "mesh",
}
# Textured materials (the Menagerie's black-textured meshes) are drawn in this colour.
_TEXTURED_RGBA = (0.15, 0.15, 0.15, 1.0)


class ViewGeoms:
    """Extracts a model's visual geoms (groups 0-2, non-zero alpha) with their current poses;
    mesh arrays are built once per mesh and shared (read-only) between calls."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._mesh_cache: dict[int, tuple[FloatArray, npt.NDArray[np.int32]]] = {}

    def geoms(
        self,
        data: mujoco.MjData,
        keep_body: Callable[[int], bool] = lambda body: body != 0,
        offset_cm: Vec3 = _NO_OFFSET,
    ) -> tuple[ViewGeom, ...]:
        """``keep_body(body_id)`` picks the bodies to draw (default: all but the world body);
        ``offset_cm`` shifts every geom (a base placed elsewhere in the world)."""
        m = self.model
        out: list[ViewGeom] = []
        quat = np.zeros(4)
        for g in range(m.ngeom):
            if not keep_body(int(m.geom_bodyid[g])) or m.geom_group[g] > 2:
                continue
            rgba = self._rgba(g)
            if rgba[3] <= 0.0:
                continue
            gtype = _GEOM_TYPE_NAMES.get(int(m.geom_type[g]))
            if gtype is None:
                continue
            mujoco.mju_mat2Quat(quat, data.geom_xmat[g])
            verts: FloatArray | None = None
            faces: npt.NDArray[np.int32] | None = None
            if gtype == "mesh":
                verts, faces = self._mesh(int(m.geom_dataid[g]))
            p = data.geom_xpos[g]
            out.append(
                ViewGeom(
                    name=mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}",
                    type=gtype,
                    size_cm=tuple(float(s) * 100.0 for s in m.geom_size[g]),
                    rgba=rgba,
                    pos_cm=Vec3(
                        float(p[0]) * 100.0 + offset_cm.x,
                        float(p[1]) * 100.0 + offset_cm.y,
                        float(p[2]) * 100.0 + offset_cm.z,
                    ),
                    quat_wxyz=(float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
                    mesh_vertices_cm=verts,
                    mesh_faces=faces,
                )
            )
        return tuple(out)

    def _rgba(self, g: int) -> tuple[float, float, float, float]:
        m = self.model
        mat = int(m.geom_matid[g])
        if mat >= 0:
            if bool(np.any(m.mat_texid[mat] >= 0)):
                return _TEXTURED_RGBA
            c = m.mat_rgba[mat]
        else:
            c = m.geom_rgba[g]
        return (float(c[0]), float(c[1]), float(c[2]), float(c[3]))

    def _mesh(self, mesh_id: int) -> tuple[FloatArray, npt.NDArray[np.int32]]:
        cached = self._mesh_cache.get(mesh_id)
        if cached is None:
            m = self.model
            va, vn = int(m.mesh_vertadr[mesh_id]), int(m.mesh_vertnum[mesh_id])
            fa, fn = int(m.mesh_faceadr[mesh_id]), int(m.mesh_facenum[mesh_id])
            verts = np.array(m.mesh_vert[va : va + vn], dtype=np.float64) * 100.0
            faces = np.array(m.mesh_face[fa : fa + fn], dtype=np.int32)
            verts.setflags(write=False)
            faces.setflags(write=False)
            cached = (verts, faces)
            self._mesh_cache[mesh_id] = cached
        return cached
