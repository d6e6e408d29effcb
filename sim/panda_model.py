"""Build the torque-controlled Panda's MuJoCo models: the plant (with the participant's forearm
hanging on the cuff) and the controller's load-free copy.

Two sources give one shape of result, ``PandaModel``:

- ``"builtin"``: ``sim/assets/panda.xml``, our own MJCF from Franka's published DH parameters
  and Gaz et al. 2019's identified inertial parameters (sources in ``sim/PANDA.md``). Offline.
- ``"menagerie"``: the MuJoCo Menagerie ``franka_emika_panda`` scene through the
  ``mujoco-menagerie`` package, edited with ``mujoco.MjSpec``: its 7 position servos and the
  gripper's tendon actuator are deleted, the hand (and its fingers, tendon, equality and
  keyframe) removed, 7 joint torque motors added (gear 1, ctrlrange = the torque limits), our
  cuff copied from the builtin model onto ``link7``, timestep 1 ms.
- ``"auto"``: the Menagerie model when it is available without a download (``MENAGERIE_ROOT``
  names a folder holding it, or the package's cache has it), else the builtin one with a
  logged warning, as ``sim.arm_model`` does for the WidowX.

The forearm load is added to the plant only (``FOREARM_*``): a solid cylinder welded to the
cuff, one end at the cuff site, lying along the cuff's -y axis (at home: horizontal, towards
the participant at +y). The elbow end is unsupported: the cuff carries the full weight and its
moment. The controller's model (``PandaModels.control``) is the same robot without it, so its
gravity and Coriolis compensation never knows the load; contacts are disabled there too.

Frame and units: MuJoCo's metres and radians; the Panda's base frame is the world frame of
this model (x forward from the base, z up, table top at z = 0). With the participant on the
robot's left (+y) facing +x, the robot at their right side (paper 001 Fig. 1), this is the
``backend.types`` convention "y from the robot towards the participant".
"""

from __future__ import annotations

import logging
import math
import pathlib
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
import numpy.typing as npt

from backend.control.impedance import orientation_error
from backend.errors import DeviceError, InputDataError
from sim import menagerie

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

ASSETS_DIR = pathlib.Path(__file__).resolve().parent / "assets"
BUILTIN_XML = ASSETS_DIR / "panda.xml"
MENAGERIE_ROBOT = "franka_emika_panda"
MENAGERIE_ENTRY = "scene"

PandaSource = Literal["builtin", "menagerie", "auto"]

N_JOINTS = 7
JOINT_NAMES = tuple(f"joint{i}" for i in range(1, N_JOINTS + 1))
# Franka datasheet: joint torque limits [Nm] and joint ranges [rad].
TORQUE_LIMITS_NM = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
JOINT_RANGES_RAD = (
    (-2.8973, 2.8973),
    (-1.7628, 1.7628),
    (-2.8973, 2.8973),
    (-3.0718, -0.0698),
    (-2.8973, 2.8973),
    (-0.0175, 3.7525),
    (-2.8973, 2.8973),
)
TIMESTEP_S = 0.001  # 1 kHz: one physics step per control step

# The participant's forearm on the cuff: forearm and hand are 1.6 % + 0.6 % of body mass
# (Winter, "Biomechanics and Motor Control of Human Movement", segment tables): 1.5-2 kg for
# a 70-90 kg adult, 1.75 kg by default; a 25 cm long (forearm length ~ 0.146 x height), 4 cm
# radius solid cylinder. The elbow end is not supported (see the module docstring).
DEFAULT_LOAD_KG = 1.75
MAX_LOAD_KG = 3.0
FOREARM_LENGTH_M = 0.25
FOREARM_RADIUS_M = 0.04

# Home: cuff 40 cm in front of the base, 5 cm towards the participant, 25 cm above the table,
# the flange pointing straight down with its x axis along the base's x (flange frame =
# Rx(pi) in the world, as at q = 0). The posture comes from an IK solve seeded with ``HOME_SEED``
# (Franka's "ready" pose with joint 7 turned to this flange orientation), elbow up.
HOME_CUFF_M = (0.40, 0.05, 0.25)
HOME_ROT = np.diag([1.0, -1.0, -1.0])
HOME_SEED = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.0)
# Keep IK solutions this far inside the joint ranges [rad].
IK_LIMIT_MARGIN_RAD = 0.05

# The allowed reach region (beside the IK check, see ``reach_check``): within the datasheet's
# 855 mm reach of the shoulder (joint 2's axis, 0.333 m above the base), in front of the base
# (x >= 0.2 m), at least 0.25 m from the base's axis (the forearm clears the robot), between
# 5 cm (table + the forearm's 4 cm radius + 1 cm) and 70 cm above the table.
SHOULDER_M = (0.0, 0.0, 0.333)
MAX_REACH_M = 0.855
MIN_X_M = 0.20
MIN_RADIUS_M = 0.25
MIN_Z_M = 0.05
MAX_Z_M = 0.70


@dataclass(frozen=True)
class PandaModel:
    """A compiled Panda (with or without the load) and the indices the simulation needs."""

    model: mujoco.MjModel
    source: Literal["builtin", "menagerie"]
    load_kg: float
    qpos_adr: npt.NDArray[np.intp]
    dof_adr: npt.NDArray[np.intp]
    actuator_ids: npt.NDArray[np.intp]
    cuff_site_id: int
    load_body_id: int  # -1 without a load
    torque_limits_nm: FloatArray
    joint_range_rad: FloatArray  # (7, 2)


@dataclass(frozen=True)
class PandaModels:
    """The plant (what the physics steps, load included) and the controller's load-free model."""

    plant: PandaModel
    control: PandaModel
    q_home: FloatArray
    home_rot: FloatArray

    @property
    def source(self) -> Literal["builtin", "menagerie"]:
        return self.plant.source


@dataclass(frozen=True)
class IkResult:
    q: FloatArray
    pos_err_m: float
    rot_err_rad: float
    converged: bool
    min_singular: float  # smallest singular value of the cuff's 6 x 7 Jacobian at q


# --- availability -----------------------------------------------------------------------------


def menagerie_panda_available_offline() -> bool:
    """Whether the Menagerie Panda loads without network I/O (``MENAGERIE_ROOT`` or the cache)."""
    return menagerie.available_offline(MENAGERIE_ROBOT)


# --- loading ----------------------------------------------------------------------------------


def load_panda(source: PandaSource = "auto", load_kg: float = DEFAULT_LOAD_KG) -> PandaModels:
    """Compile the plant (forearm of ``load_kg`` on the cuff; 0 for none) and the load-free
    controller model, and find the home posture.

    ``"menagerie"`` raises ``DeviceError`` when the Menagerie Panda cannot be had; ``"auto"``
    falls back to the builtin model then, with a warning.
    """
    if not (math.isfinite(load_kg) and 0.0 <= load_kg <= MAX_LOAD_KG):
        raise InputDataError(
            f"forearm load {load_kg} kg: expected 0 to {MAX_LOAD_KG} kg (1.5-2 kg for an adult)"
        )
    if source == "auto":
        if not menagerie_panda_available_offline():
            log.warning(
                "Menagerie %s is not available offline (set MENAGERIE_ROOT or prefetch it); "
                "using the builtin Panda model",
                MENAGERIE_ROBOT,
            )
            return _load("builtin", load_kg)
        try:
            return _load("menagerie", load_kg)
        except DeviceError as exc:
            log.warning(
                "Menagerie %s failed to load (%s); using the builtin Panda model", MENAGERIE_ROBOT, exc
            )
            return _load("builtin", load_kg)
    if source not in ("builtin", "menagerie"):
        raise InputDataError(f"Panda model source {source!r}: expected 'builtin', 'menagerie' or 'auto'")
    return _load(source, load_kg)


def _load(source: Literal["builtin", "menagerie"], load_kg: float) -> PandaModels:
    make = _builtin_spec if source == "builtin" else _menagerie_spec
    plant_spec = make()
    if load_kg > 0.0:
        _add_forearm(plant_spec, load_kg)
    plant = _index(_compile(plant_spec, source), source, load_kg)
    control_spec = make()
    control_spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    control = _index(_compile(control_spec, source), source, 0.0)
    data = mujoco.MjData(control.model)
    ik = solve_ik(control, data, np.array(HOME_CUFF_M), HOME_ROT, np.array(HOME_SEED), np.array(HOME_SEED))
    if not ik.converged:
        raise DeviceError(
            f"{source} Panda: no IK solution for the home pose (error {ik.pos_err_m * 1000:.1f} mm)"
        )
    return PandaModels(plant, control, ik.q, HOME_ROT.copy())


def _compile(spec: mujoco.MjSpec, source: str) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as exc:  # mujoco raises ValueError with the compiler's message
        raise DeviceError(f"{source} Panda model does not compile: {exc}") from exc


def _builtin_spec() -> mujoco.MjSpec:
    if not BUILTIN_XML.is_file():
        raise DeviceError(f"builtin Panda model {BUILTIN_XML} is missing: reinstall vergence (sim/assets)")
    return mujoco.MjSpec.from_file(str(BUILTIN_XML))


def _menagerie_spec() -> mujoco.MjSpec:
    """The Menagerie Panda scene with torque motors instead of servos, no hand, our cuff."""
    try:
        import mujoco_menagerie
    except ImportError as exc:
        raise DeviceError("the Menagerie Panda needs the mujoco-menagerie package") from exc
    try:
        spec = mujoco_menagerie.get(MENAGERIE_ROBOT).spec(MENAGERIE_ENTRY)
    except Exception as exc:  # MenagerieError, DownloadError, OSError, parse errors
        raise DeviceError(
            f"Menagerie model {MENAGERIE_ROBOT!r} is not available ({type(exc).__name__}: {exc}); "
            "set MENAGERIE_ROOT to a folder holding it (e.g. ../shared/menagerie) or use source='builtin'"
        ) from exc
    link7 = spec.body("link7")
    hand = spec.body("hand")
    if link7 is None or any(spec.joint(n) is None for n in JOINT_NAMES):
        raise DeviceError(f"Menagerie {MENAGERIE_ROBOT!r} lacks link7/joint1..7: unsupported version")
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    for tendon in list(spec.tendons):
        spec.delete(tendon)
    for eq in list(spec.equalities):
        spec.delete(eq)
    for key in list(spec.keys):
        spec.delete(key)
    if hand is not None:
        spec.delete(hand)  # with its fingers
    for i, (name, limit) in enumerate(zip(JOINT_NAMES, TORQUE_LIMITS_NM, strict=True)):
        act = spec.add_actuator(name=f"torque{i + 1}", target=name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.dyntype = mujoco.mjtDyn.mjDYN_NONE
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_NONE
        act.gainprm[:] = 0.0
        act.gainprm[0] = 1.0
        act.biasprm[:] = 0.0
        act.gear[:] = 0.0
        act.gear[0] = 1.0
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-limit, limit]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    spec.option.timestep = TIMESTEP_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    _copy_cuff_from_builtin(link7)
    return spec


def _copy_cuff_from_builtin(link7: mujoco.MjsBody) -> None:
    """Give the Menagerie ``link7`` the builtin model's cuff body (inertia, geoms, site)."""
    src = _builtin_spec().body("cuff")
    cuff = link7.add_body(name="cuff", pos=list(src.pos), quat=list(src.quat))
    cuff.explicitinertial = True
    cuff.mass = src.mass
    cuff.ipos = list(src.ipos)
    cuff.iquat = list(src.iquat)
    cuff.inertia = list(src.inertia)
    for g in src.geoms:
        cuff.add_geom(
            name=g.name,
            type=g.type,
            size=list(g.size),
            pos=list(g.pos),
            quat=list(g.quat),
            rgba=list(g.rgba),
            contype=0,
            conaffinity=0,
            group=g.group,
            mass=0.0,
        )
    for s in src.sites:
        cuff.add_site(name=s.name, pos=list(s.pos), size=list(s.size), rgba=list(s.rgba), group=s.group)


def forearm_inertia(load_kg: float) -> tuple[float, float, float]:
    """Principal moments [kg m^2] of the forearm cylinder about its centre, in the cuff frame
    (axis along y): (m (3 r^2 + L^2) / 12, m r^2 / 2, m (3 r^2 + L^2) / 12)."""
    r, length = FOREARM_RADIUS_M, FOREARM_LENGTH_M
    across = load_kg * (3.0 * r * r + length * length) / 12.0
    return across, load_kg * r * r / 2.0, across


def _add_forearm(spec: mujoco.MjSpec, load_kg: float) -> None:
    cuff = spec.body("cuff")
    site = spec.site("cuff")
    if cuff is None or site is None:
        raise DeviceError("Panda model lacks the 'cuff' body or site")
    half = FOREARM_LENGTH_M / 2.0
    arm = cuff.add_body(name="forearm", pos=list(site.pos))
    arm.explicitinertial = True
    arm.mass = load_kg
    arm.ipos = [0.0, -half, 0.0]
    arm.inertia = list(forearm_inertia(load_kg))
    arm.add_geom(
        name="forearm",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[FOREARM_RADIUS_M, half, 0.0],
        pos=[0.0, -half, 0.0],
        quat=[math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0],
        rgba=[0.9, 0.75, 0.65, 0.8],
        contype=0,
        conaffinity=0,
        group=1,
        mass=0.0,
    )


def _index(model: mujoco.MjModel, source: Literal["builtin", "menagerie"], load_kg: float) -> PandaModel:
    joints = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES]
    acts = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"torque{i}") for i in range(1, N_JOINTS + 1)
    ]
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "cuff")
    if min(joints) < 0 or min(acts) < 0 or site < 0:
        raise DeviceError(f"{source} Panda model lacks joint1..7, torque1..7 or the 'cuff' site")
    load_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "forearm")
    return PandaModel(
        model=model,
        source=source,
        load_kg=load_kg,
        qpos_adr=np.array([model.jnt_qposadr[j] for j in joints], dtype=np.intp),
        dof_adr=np.array([model.jnt_dofadr[j] for j in joints], dtype=np.intp),
        actuator_ids=np.array(acts, dtype=np.intp),
        cuff_site_id=site,
        load_body_id=load_body,
        torque_limits_nm=np.array([model.actuator_ctrlrange[a, 1] for a in acts], dtype=np.float64),
        joint_range_rad=np.array([model.jnt_range[j] for j in joints], dtype=np.float64),
    )


# --- kinematics ---------------------------------------------------------------------------------


def cuff_jacobian(pm: PandaModel, data: mujoco.MjData) -> FloatArray:
    """(6, 7) Jacobian of the cuff site (rows: linear, angular; world frame) at ``data``'s pose;
    needs ``mj_kinematics`` and ``mj_comPos`` (or ``mj_forward``) first."""
    jacp = np.zeros((3, pm.model.nv))
    jacr = np.zeros((3, pm.model.nv))
    mujoco.mj_jacSite(pm.model, data, jacp, jacr, pm.cuff_site_id)
    return np.vstack([jacp[:, pm.dof_adr], jacr[:, pm.dof_adr]])


def cuff_pose(pm: PandaModel, data: mujoco.MjData, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cuff position [m] and rotation at joint angles ``q`` (kinematics only; changes ``data``)."""
    data.qpos[pm.qpos_adr] = q
    mujoco.mj_kinematics(pm.model, data)
    mujoco.mj_comPos(pm.model, data)
    return data.site_xpos[pm.cuff_site_id].copy(), data.site_xmat[pm.cuff_site_id].reshape(3, 3).copy()


def solve_ik(
    pm: PandaModel,
    data: mujoco.MjData,
    xyz_m: FloatArray,
    rot: FloatArray,
    q_seed: FloatArray,
    q_null: FloatArray,
    *,
    iters: int = 300,
    tol_m: float = 1e-5,
    tol_rad: float = 1e-4,
) -> IkResult:
    """Damped least-squares IK of the cuff pose, joints kept ``IK_LIMIT_MARGIN_RAD`` inside their
    ranges, the redundancy pulled towards ``q_null``. Deterministic; changes ``data``."""
    lo = pm.joint_range_rad[:, 0] + IK_LIMIT_MARGIN_RAD
    hi = pm.joint_range_rad[:, 1] - IK_LIMIT_MARGIN_RAD
    q = np.clip(np.asarray(q_seed, dtype=np.float64), lo, hi)
    err = np.zeros(6)
    jac = np.zeros((6, N_JOINTS))
    for _ in range(iters):
        x, r = cuff_pose(pm, data, q)
        err[:3] = xyz_m - x
        err[3:] = orientation_error(rot, r)
        if np.linalg.norm(err[:3]) < tol_m and np.linalg.norm(err[3:]) < tol_rad:
            break
        jac = cuff_jacobian(pm, data)
        jjt = jac @ jac.T + 1e-4 * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, err)
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-6 * np.eye(6))
        dq += 0.2 * (np.eye(N_JOINTS) - pinv @ jac) @ (q_null - q)
        step = float(np.max(np.abs(dq)))
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    x, r = cuff_pose(pm, data, q)
    pos_err = float(np.linalg.norm(xyz_m - x))
    rot_err = float(np.linalg.norm(orientation_error(rot, r)))
    sv = np.linalg.svd(cuff_jacobian(pm, data), compute_uv=False)
    return IkResult(q, pos_err, rot_err, pos_err < 1e-4 and rot_err < 1e-3, float(sv[-1]))


@dataclass(frozen=True)
class ReachCheck:
    ok: bool
    reason: str
    q_goal: FloatArray | None = None


ALLOWED_SPACE_TEXT = (
    f"the allowed space is in front of the base (x >= {MIN_X_M:.2f} m), at least {MIN_RADIUS_M:.2f} m "
    f"from the base's axis, z {MIN_Z_M:.2f}-{MAX_Z_M:.2f} m, within {MAX_REACH_M:.3f} m of the shoulder "
    f"(0, 0, {SHOULDER_M[2]:.3f}) m, and reachable with the cuff level (flange pointing down), "
    f"e.g. the work volume x 0.30-0.60, y -0.25-0.25, z 0.05-0.35 m"
)

# Smallest singular value of the cuff Jacobian accepted along a reach (away from the
# stretched-arm singularity).
MIN_SINGULAR = 0.02


def reach_check(
    models: PandaModels, start_m: FloatArray, goal_m: FloatArray, *, samples: int = 6
) -> ReachCheck:
    """Whether a straight reach from ``start_m`` to ``goal_m`` (cuff level, as at home) stays in the
    allowed region and has an IK solution, within the joint ranges and away from singularities,
    at ``samples`` points along the way. The reason says what failed and where the space is."""
    g = np.asarray(goal_m, dtype=np.float64)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        return ReachCheck(False, f"target {g.tolist()} is not three finite numbers")
    x, y, z = (float(v) for v in g)
    where = f"({x:.3f}, {y:.3f}, {z:.3f}) m"
    if x < MIN_X_M:
        return ReachCheck(False, f"{where} is behind or beside the base (x < {MIN_X_M:.2f} m)")
    if math.hypot(x, y) < MIN_RADIUS_M:
        return ReachCheck(False, f"{where} is within {MIN_RADIUS_M:.2f} m of the base's axis")
    if not MIN_Z_M <= z <= MAX_Z_M:
        return ReachCheck(False, f"{where} is outside z {MIN_Z_M:.2f}-{MAX_Z_M:.2f} m (table top at z = 0)")
    if float(np.linalg.norm(g - np.array(SHOULDER_M))) > MAX_REACH_M:
        return ReachCheck(False, f"{where} is beyond the Panda's {MAX_REACH_M:.3f} m reach from the shoulder")
    data = mujoco.MjData(models.control.model)
    q = models.q_home.copy()
    for k in range(1, samples + 1):
        p = start_m + (g - start_m) * (k / samples)
        ik = solve_ik(models.control, data, p, models.home_rot, q, models.q_home)
        if not ik.converged:
            return ReachCheck(
                False,
                f"{where} cannot be reached with the cuff level: the IK stops {ik.pos_err_m * 1000:.0f} mm "
                f"short at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m (joint range or arm length)",
            )
        if ik.min_singular < MIN_SINGULAR:
            return ReachCheck(
                False, f"{where}: the way there passes too close to a singular (stretched) pose"
            )
        q = ik.q
    return ReachCheck(True, "", q)
