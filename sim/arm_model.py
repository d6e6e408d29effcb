"""Build the simulated arm's MuJoCo model: our own WidowX-class MJCF, or the Menagerie WidowX 250 s.

Two sources give one shape of result, ``ArmModel``, so the simulation (``sim.arm_sim``) and its
tests run the same code on either:

- ``"builtin"``: ``sim/assets/widowx_class.xml``, a 5-DOF WidowX-250-class arm written from the
  vendor's published parameters (see the comments in that file). Works everywhere, offline.
- ``"menagerie"``: the MuJoCo Menagerie ``trossen_wx250s`` (6-DOF WidowX 250 s, meshes), through
  the ``mujoco-menagerie`` package. ``mujoco.MjSpec`` adds what it lacks for Vergence: the world
  frame (base turned so the arm faces +y), the ``marker`` site at the gripper centre, our table,
  the graspable objects, and gravity compensation through the actuators (the stand-in for the
  servos' integral action that our own model also uses, so both hold their set-points).
- ``"auto"``: the Menagerie model when it is available *without a download*, else the builtin one
  with a logged warning.

Why "auto" never downloads: ``mujoco-menagerie`` fetches a model archive on first use. Offline
(this project's machines and CI) that fails only after its retries: measured 7.1 s to raise
``DownloadError`` when DNS fails at once (3 attempts with 1 + 2 + 4 s back-off), and up to
3 x 60 s more where a firewall drops packets. Too slow for a default path, so "auto" only takes
the Menagerie model when ``MENAGERIE_ROOT`` names a folder holding ``trossen_wx250s/`` or the
package's cache already holds it (``Cache().is_cached``; both checks do no network I/O).
An explicit ``"menagerie"`` does try to download, and raises ``DeviceError`` if that fails.

Reach: ``ArmModel.reach_volume`` is what each model reaches cleanly (corners and centre tested):
the builtin model the whole ``DEFAULT_WORK_VOLUME`` (z from 1 cm); the Menagerie model from
z = 2 cm, as its bulkier gripper meshes touch the table below that. Near the base on the table
(x ~ 0, y ~ 20, z < 2 cm) no WidowX geometry fits: a level gripper puts the wrist into the base,
a pitched one puts the fingertips into the table; the IK gets within ~0.5 cm there.

World frame and units: MuJoCo works in metres; every ``*_cm`` value here is centimetres in the
world frame of ``backend.types`` (x right, y towards the participant, z up; table top z = 0, arm
base at the origin).
"""

from __future__ import annotations

import logging
import math
import pathlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import mujoco
import numpy as np

from backend.errors import DeviceError, InputDataError
from backend.types import DEFAULT_WORK_VOLUME, Vec3, WorkVolume
from sim import menagerie

log = logging.getLogger(__name__)

ASSETS_DIR = pathlib.Path(__file__).resolve().parent / "assets"
BUILTIN_XML = ASSETS_DIR / "widowx_class.xml"

MENAGERIE_ROBOT = "trossen_wx250s"
MENAGERIE_ENTRY = "wx250s"  # the robot alone; the table and light come from our builtin scene
MENAGERIE_PREFIX = "wx250s/"

ModelSource = Literal["builtin", "menagerie", "auto"]
Rgba = tuple[float, float, float, float]

# Interbotix ee_arm (0.043) + ee_bar (0.023) + ee_gripper (0.027575) m from the wrist-rotate
# frame: the gripper centre between the fingers, where the calibration marker sits.
GRIPPER_CENTRE_OFFSET_M = 0.093575

# Joints that only roll the gripper about its approach axis (or the forearm about its own):
# the IK keeps them near their nominal angle as a low-priority posture task.
ROLL_JOINTS = ("forearm_roll", "wrist_rotate")

# What each model reaches cleanly (tested corner by corner in tests/sim/test_arm_models.py):
# the builtin model the whole default work volume; the Menagerie WidowX, whose gripper and
# wrist meshes are bulkier, from 2 cm above the table (its fingers touch the table lower down).
BUILTIN_REACH = DEFAULT_WORK_VOLUME
MENAGERIE_REACH = WorkVolume(
    min_cm=Vec3(
        DEFAULT_WORK_VOLUME.min_cm.x, DEFAULT_WORK_VOLUME.min_cm.y, max(2.0, DEFAULT_WORK_VOLUME.min_cm.z)
    ),
    max_cm=DEFAULT_WORK_VOLUME.max_cm,
)

# Contact bits shared with widowx_class.xml: 1 = environment (table, objects), 2 = arm.
_ENV_CONTYPE = 1
_ENV_CONAFFINITY = 3


@dataclass(frozen=True, slots=True)
class TableObject:
    """A graspable object resting on the table (a free body).

    ``size_cm`` is the full extent in x, y, z: a box's sides; for a cylinder (axis along z)
    x is the diameter and z the height; for a sphere x is the diameter. ``xyz_cm`` is the
    object's centre; an object resting on the table has ``z = size_cm.z / 2``. The field names
    match ``backend.view3d.snapshot.SceneObject`` so the view can draw these directly.
    """

    name: str
    xyz_cm: Vec3
    size_cm: Vec3 = Vec3(3.0, 3.0, 3.0)
    rgba: Rgba = (0.85, 0.45, 0.25, 1.0)
    shape: Literal["box", "cylinder", "sphere"] = "box"
    mass_kg: float = 0.02

    def validate(self) -> None:
        """Raise ``InputDataError`` unless the object can be built and rest on the table."""
        if not self.name or not self.name.replace("_", "").isalnum():
            raise InputDataError(f"object name {self.name!r}: expected letters, digits and '_' only")
        if self.shape not in ("box", "cylinder", "sphere"):
            raise InputDataError(f"object {self.name!r}: shape {self.shape!r} is not box, cylinder or sphere")
        if not all(math.isfinite(v) and v > 0 for v in self.size_cm):
            raise InputDataError(f"object {self.name!r}: size_cm {tuple(self.size_cm)} must be positive")
        if max(self.size_cm) > 20.0:
            raise InputDataError(
                f"object {self.name!r}: size_cm {tuple(self.size_cm)} is over 20 cm, too big to grasp"
            )
        if not all(math.isfinite(v) for v in self.xyz_cm):
            raise InputDataError(f"object {self.name!r}: xyz_cm {tuple(self.xyz_cm)} is not finite")
        if self.xyz_cm.z < self.size_cm.z / 2 - 1e-6:
            raise InputDataError(
                f"object {self.name!r}: centre z {self.xyz_cm.z} cm is below half its height "
                f"({self.size_cm.z / 2} cm): it would start inside the table"
            )
        if not (math.isfinite(self.mass_kg) and 0.001 <= self.mass_kg <= 1.0):
            raise InputDataError(f"object {self.name!r}: mass_kg {self.mass_kg} outside 0.001..1 kg")
        if len(self.rgba) != 4 or not all(0.0 <= c <= 1.0 for c in self.rgba):
            raise InputDataError(f"object {self.name!r}: rgba {self.rgba} must be four values in [0, 1]")


# A few small things inside the footprint of the default work volume (x -20..20, y 20..40 cm),
# resting on the table, clear of the arm's home pose.
DEFAULT_OBJECTS: tuple[TableObject, ...] = (
    TableObject(
        "red_cube", Vec3(-12.0, 30.0, 1.5), Vec3(3.0, 3.0, 3.0), (0.85, 0.15, 0.15, 1.0), "box", 0.02
    ),
    TableObject(
        "green_can", Vec3(0.0, 34.0, 2.5), Vec3(3.0, 3.0, 5.0), (0.2, 0.7, 0.25, 1.0), "cylinder", 0.03
    ),
    TableObject(
        "blue_block", Vec3(12.0, 28.0, 2.0), Vec3(2.5, 2.5, 4.0), (0.2, 0.35, 0.85, 1.0), "box", 0.02
    ),
)


@dataclass(frozen=True)
class ArmModel:
    """A compiled arm-on-a-table model and the indices the simulation needs.

    ``arm_*`` tuples are in kinematic order (waist first). ``gripper_*_ctrl`` are the gripper
    actuator's set-points [m of finger travel] for fully open and fully closed. The marker
    site's x axis is the gripper's approach direction (used for the IK's pitch preference).
    """

    model: mujoco.MjModel
    source: Literal["builtin", "menagerie"]
    arm_joint_names: tuple[str, ...]
    arm_joint_ids: tuple[int, ...]
    arm_qpos_adr: tuple[int, ...]
    arm_dof_adr: tuple[int, ...]
    arm_actuator_ids: tuple[int, ...]
    gripper_actuator_id: int
    gripper_joint_id: int
    gripper_open_ctrl: float
    gripper_closed_ctrl: float
    marker_site_id: int
    objects: tuple[TableObject, ...]
    object_body_ids: dict[str, int] = field(default_factory=dict)
    roll_joint_mask: tuple[bool, ...] = ()
    reach_volume: WorkVolume = DEFAULT_WORK_VOLUME
    # Gripper extent around the marker, for the IK's table clearance: how far the fingertips
    # reach beyond the marker along the approach axis, and the fingers' half-height [m].
    fingertip_beyond_marker_m: float = 0.0175
    finger_half_height_m: float = 0.008

    @property
    def n_arm_joints(self) -> int:
        return len(self.arm_joint_ids)

    def arm_joint_range_rad(self) -> np.ndarray:
        """(n, 2) lower and upper limits of the arm joints [rad]."""
        return np.array([self.model.jnt_range[j] for j in self.arm_joint_ids], dtype=np.float64)


# --- availability -----------------------------------------------------------------------------


def menagerie_available_offline() -> bool:
    """Whether the Menagerie WidowX can be loaded without network I/O (no download attempt).

    True when ``MENAGERIE_ROOT`` holds a ``trossen_wx250s/`` folder, or the package's cache
    already has the model. False when the package is missing or does not know the robot.
    """
    return menagerie.available_offline(MENAGERIE_ROBOT)


# --- loading ----------------------------------------------------------------------------------


def load_arm_model(
    source: ModelSource = "auto",
    objects: Sequence[TableObject] | None = None,
) -> ArmModel:
    """Compile the arm, table and objects; ``objects=None`` gives ``DEFAULT_OBJECTS``, ``()`` none.

    ``"menagerie"`` raises ``DeviceError`` when the Menagerie model cannot be had (package
    missing, download failing, files broken); ``"auto"`` falls back to the builtin model then,
    with a warning. Bad objects raise ``InputDataError`` for every source.
    """
    objs = tuple(DEFAULT_OBJECTS if objects is None else objects)
    _validate_objects(objs)
    if source == "builtin":
        return _build(_builtin_spec(), "builtin", objs)
    if source == "menagerie":
        return _build(_menagerie_spec(), "menagerie", objs)
    if source != "auto":
        raise InputDataError(f"arm model source {source!r}: expected 'builtin', 'menagerie' or 'auto'")
    if not menagerie_available_offline():
        log.warning(
            "Menagerie %s is not available offline (set MENAGERIE_ROOT or prefetch it); "
            "using the builtin WidowX-class model",
            MENAGERIE_ROBOT,
        )
        return _build(_builtin_spec(), "builtin", objs)
    try:
        return _build(_menagerie_spec(), "menagerie", objs)
    except DeviceError as exc:
        log.warning(
            "Menagerie %s failed to load (%s); using the builtin WidowX-class model", MENAGERIE_ROBOT, exc
        )
        return _build(_builtin_spec(), "builtin", objs)


def _validate_objects(objs: Sequence[TableObject]) -> None:
    names: set[str] = set()
    for o in objs:
        o.validate()
        if o.name in names:
            raise InputDataError(f"object name {o.name!r} appears twice: names must be unique")
        names.add(o.name)


def _builtin_spec() -> mujoco.MjSpec:
    if not BUILTIN_XML.is_file():
        raise DeviceError(
            f"builtin arm model {BUILTIN_XML} is missing: reinstall vergence (package data sim/assets)"
        )
    return mujoco.MjSpec.from_file(str(BUILTIN_XML))


def _menagerie_spec() -> mujoco.MjSpec:
    """The Menagerie WidowX 250 s, edited into our world: base at the origin facing +y, table, marker."""
    try:
        import mujoco_menagerie
    except ImportError as exc:
        raise DeviceError(
            "the Menagerie arm needs the mujoco-menagerie package: pip install mujoco-menagerie"
        ) from exc
    try:
        spec = mujoco_menagerie.get(MENAGERIE_ROBOT).spec(MENAGERIE_ENTRY)
    except Exception as exc:  # MenagerieError, DownloadError, OSError, MuJoCo parse errors
        raise DeviceError(
            f"Menagerie model {MENAGERIE_ROBOT!r} is not available ({type(exc).__name__}: {exc}); "
            "set MENAGERIE_ROOT to a folder holding it (e.g. ../shared/menagerie) or use source='builtin'"
        ) from exc

    base = spec.body(MENAGERIE_PREFIX + "base_link")
    gripper = spec.body(MENAGERIE_PREFIX + "gripper_link")
    if base is None or gripper is None:
        raise DeviceError(f"Menagerie {MENAGERIE_ROBOT!r} lacks base_link/gripper_link: unsupported version")
    # Arm forward (URDF +x) onto world +y: +90 deg about z, as in widowx_class.xml.
    base.pos = [0.0, 0.0, 0.0]
    base.quat = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
    gripper.add_site(
        name="marker",
        pos=[GRIPPER_CENTRE_OFFSET_M, 0.0, 0.0],
        size=[0.006, 0.0, 0.0],
        rgba=[1.0, 0.1, 0.1, 1.0],
        group=2,
    )
    # Servo integral action stand-in, as in our model: gravity compensation through the
    # actuators on every moving arm body.
    for body in spec.bodies:
        if body.name.startswith(MENAGERIE_PREFIX) and body.name != base.name:
            body.gravcomp = 1.0
    for joint in spec.joints:
        joint.actgravcomp = 1
    # Its home keyframe does not know our objects' free joints.
    for key in list(spec.keys):
        spec.delete(key)
    spec.option.timestep = 0.002
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    _copy_table_from_builtin(spec)
    return spec


def _copy_table_from_builtin(spec: mujoco.MjSpec) -> None:
    """Give ``spec`` the builtin scene's table and light, so both sources stand on the same table."""
    builtin = _builtin_spec()
    table = builtin.geom("table")
    spec.worldbody.add_geom(
        name="table",
        type=table.type,
        size=list(table.size),
        pos=list(table.pos),
        rgba=list(table.rgba),
        friction=list(table.friction),
        contype=table.contype,
        conaffinity=table.conaffinity,
        group=table.group,
    )
    light = builtin.light("top")
    spec.worldbody.add_light(
        name="top", pos=list(light.pos), dir=list(light.dir), diffuse=list(light.diffuse)
    )


def _add_objects(spec: mujoco.MjSpec, objs: Sequence[TableObject]) -> None:
    """One free body per object, its geom named like the object (contact bits: environment)."""
    for o in objs:
        sx, sy, sz = (v / 100.0 for v in o.size_cm)
        if o.shape == "box":
            gtype, size = mujoco.mjtGeom.mjGEOM_BOX, [sx / 2, sy / 2, sz / 2]
        elif o.shape == "cylinder":
            gtype, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [sx / 2, sz / 2, 0.0]
        else:
            gtype, size = mujoco.mjtGeom.mjGEOM_SPHERE, [sx / 2, 0.0, 0.0]
        body = spec.worldbody.add_body(name=f"object_{o.name}", pos=[v / 100.0 for v in o.xyz_cm])
        body.add_freejoint(name=f"object_{o.name}_free")
        body.add_geom(
            name=o.name,
            type=gtype,
            size=size,
            rgba=list(o.rgba),
            mass=o.mass_kg,
            # Torsional friction (condim 4) keeps a held object from spinning between the pads.
            condim=4,
            friction=[1.0, 0.005, 0.0001],
            contype=_ENV_CONTYPE,
            conaffinity=_ENV_CONAFFINITY,
            group=0,
        )


def _build(
    spec: mujoco.MjSpec, source: Literal["builtin", "menagerie"], objs: tuple[TableObject, ...]
) -> ArmModel:
    _add_objects(spec, objs)
    try:
        model = spec.compile()
    except Exception as exc:  # mujoco raises ValueError with the compiler's message
        raise DeviceError(f"{source} arm model does not compile: {exc}") from exc
    return _index(model, source, objs)


def _index(
    model: mujoco.MjModel, source: Literal["builtin", "menagerie"], objs: tuple[TableObject, ...]
) -> ArmModel:
    """Find the arm's joints and actuators from the actuators' transmission targets."""
    gripper_act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper")
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "marker")
    if gripper_act < 0 or site < 0:
        raise DeviceError(f"{source} arm model lacks a 'gripper' actuator or 'marker' site")
    joints: list[int] = []
    acts: list[int] = []
    for a in range(model.nu):
        if a == gripper_act or model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        j = int(model.actuator_trnid[a, 0])
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            joints.append(j)
            acts.append(a)
    order = sorted(range(len(joints)), key=lambda i: int(model.jnt_dofadr[joints[i]]))
    joints = [joints[i] for i in order]
    acts = [acts[i] for i in order]
    if len(joints) < 5:
        raise DeviceError(f"{source} arm model has {len(joints)} actuated hinge joints, expected 5 or 6")
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}" for j in joints)
    gripper_joint = int(model.actuator_trnid[gripper_act, 0])
    lo, hi = (float(v) for v in model.actuator_ctrlrange[gripper_act])
    # The finger joint's travel grows as the gripper opens (0.015 closed .. 0.037 open on both).
    body_ids = {o.name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"object_{o.name}") for o in objs}
    return ArmModel(
        model=model,
        source=source,
        arm_joint_names=names,
        arm_joint_ids=tuple(joints),
        arm_qpos_adr=tuple(int(model.jnt_qposadr[j]) for j in joints),
        arm_dof_adr=tuple(int(model.jnt_dofadr[j]) for j in joints),
        arm_actuator_ids=tuple(acts),
        gripper_actuator_id=gripper_act,
        gripper_joint_id=gripper_joint,
        gripper_open_ctrl=hi,
        gripper_closed_ctrl=lo,
        marker_site_id=site,
        objects=objs,
        object_body_ids=body_ids,
        roll_joint_mask=tuple(n.removeprefix(MENAGERIE_PREFIX) in ROLL_JOINTS for n in names),
        reach_volume=BUILTIN_REACH if source == "builtin" else MENAGERIE_REACH,
        fingertip_beyond_marker_m=0.0175 if source == "builtin" else 0.0145,
        finger_half_height_m=0.008 if source == "builtin" else 0.012,
    )
