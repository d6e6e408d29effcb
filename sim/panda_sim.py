"""The torque-controlled Panda in simulated time: plant, controller model and the 1 kHz
Cartesian impedance loop (``PandaSim``), and the ``ArmDevice`` on top of it (``PandaArm``).

Each control step (1 ms, one ``mj_step`` of the plant):

1. copy the plant's joint positions and velocities into the controller's load-free model and
   run its position and velocity stages there (``mj_fwdPosition``, ``mj_fwdVelocity``): cuff
   pose, cuff Jacobian, mass matrix and the bias torques b(q, qd) = gravity + Coriolis +
   centrifugal of the robot *without* the forearm;
2. sample the desired quintic path at the step's time;
3. ``backend.control.impedance.CartesianImpedance`` computes the torques, clamps them to the
   Panda's limits and reports the largest |tau| / limit before the clamp;
4. the clamped torques go to the plant's torque motors, and the plant steps with the forearm on.

The orientation is held at the home orientation (flange down, the cuff level) throughout.

``PandaArm`` exposes this as a ``backend.devices.ArmDevice`` on its own ``SimClock``:
``advance_to(t_s)`` runs the loop up to ``t_s``. Positions at that boundary are centimetres in
the Panda's base frame (see ``sim.panda_model``); the reach volume is the workspace-plane
task's box in front of the participant, ``PANDA_REACH``.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from backend.clock import SimClock
from backend.control.impedance import ArmSnapshot, CartesianImpedance, CartesianTarget, ImpedanceGains
from backend.control.quintic import QuinticPath
from backend.types import ArmCommand, ArmState, DeviceHealth, DeviceStatus, GripperState, Vec3, WorkVolume
from sim.panda_model import DEFAULT_LOAD_KG, HOME_CUFF_M, PandaModels, PandaSource, load_panda

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

# Peak cuff speed of a planned path [m/s]: a slow, comfortable pace for a strapped-in forearm.
MAX_SPEED_M_S = 0.25
MODEL_UPDATE_EVERY = 5  # control steps between refreshes of M^-1, Lambda, D_c
# The workspace-plane task's box [cm, Panda base frame]: 30 cm deep (x 30-60 cm in front of the
# base), 50 cm wide (y -25..25 cm), from 5 cm above the table (the forearm's 4 cm radius + 1 cm)
# to 35 cm. Every corner and the centre is reachable with the cuff level (tests/sim/test_panda.py).
PANDA_REACH = WorkVolume(min_cm=Vec3(30.0, -25.0, 5.0), max_cm=Vec3(60.0, 25.0, 35.0))
# "Moving" until the path is done and the cuff has slowed below this [m/s].
MOVING_SPEED_M_S = 0.005
# A new goal within this distance of the current one with the same speed keeps the path [m].
SAME_GOAL_M = 1e-4


@dataclass(frozen=True, slots=True)
class StepInfo:
    """One control tick as the controller saw it: the tick's time [s] (the step's start), the
    measured cuff position and the desired one [m] at that time, and the largest
    |joint torque| / limit of the torque it computed, before clamping."""

    t_s: float
    cuff_m: FloatArray
    desired_m: FloatArray
    tau_ratio_max: float


def _as_index(adr: npt.NDArray[np.intp]) -> slice | npt.NDArray[np.intp]:
    """A slice when the addresses are consecutive (cheaper to index with), else the array."""
    if len(adr) and np.array_equal(adr, np.arange(adr[0], adr[0] + len(adr))):
        return slice(int(adr[0]), int(adr[0]) + len(adr))
    return adr


class PandaSim:
    """Plant + load-free controller model + impedance loop; starts at rest in the home posture."""

    def __init__(
        self,
        source: PandaSource = "auto",
        load_kg: float = DEFAULT_LOAD_KG,
        gains: ImpedanceGains | None = None,
        models: PandaModels | None = None,
    ) -> None:
        self.models = models if models is not None else load_panda(source, load_kg)
        self.plant = self.models.plant
        self.control = self.models.control
        self.model = self.plant.model
        self.data = mujoco.MjData(self.model)
        self.cdata = mujoco.MjData(self.control.model)
        self.timestep_s = float(self.model.opt.timestep)
        # Lambda, D_c and M^-1 at 200 Hz, the torque law at 1 kHz (see CartesianImpedance).
        self.controller = CartesianImpedance(
            self.plant.torque_limits_nm, self.models.q_home, gains, model_update_every=MODEL_UPDATE_EVERY
        )
        self.steps = 0  # control steps since reset; time_s = steps * timestep_s (no drift)
        self.time_s = 0.0
        self._qa = _as_index(self.plant.qpos_adr)
        self._va = _as_index(self.plant.dof_adr)
        self._cqa = _as_index(self.control.qpos_adr)
        self._cva = _as_index(self.control.dof_adr)
        cva = self.control.dof_adr
        self._mass_idx: tuple[slice, slice] | tuple[npt.NDArray[np.intp], ...] = (
            (self._cva, self._cva) if isinstance(self._cva, slice) else np.ix_(cva, cva)
        )
        self._act = self.plant.actuator_ids
        self._site = self.control.cuff_site_id
        nv = self.control.model.nv
        self._jacp = np.zeros((3, nv))
        self._jacr = np.zeros((3, nv))
        self._mass = np.zeros((nv, nv))
        self.rot_d = self.models.home_rot.copy()
        self.path: QuinticPath | None = None
        self.last_ratio = 0.0
        self.max_ratio = 0.0
        self._fresh = False
        self.reset()

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Home posture at rest, holding the home cuff pose."""
        mujoco.mj_resetData(self.model, self.data)
        self.controller.reset()
        self.steps = 0
        self.time_s = 0.0
        self.max_ratio = 0.0
        self.data.qpos[self._qa] = self.models.q_home
        mujoco.mj_forward(self.model, self.data)
        self._fresh = True
        self.hold_here()

    @property
    def q(self) -> FloatArray:
        return np.asarray(self.data.qpos[self._qa], dtype=np.float64).copy()

    def _refresh(self) -> None:
        """Bring the plant's positions up to date: after ``mj_step`` MuJoCo's derived quantities
        (site poses) still describe the state before the step's integration, 1 ms old."""
        if not self._fresh:
            mujoco.mj_kinematics(self.model, self.data)
            mujoco.mj_comPos(self.model, self.data)
            self._fresh = True

    def cuff_m(self) -> FloatArray:
        """The cuff's position now [m] (plant)."""
        self._refresh()
        return np.asarray(self.data.site_xpos[self.plant.cuff_site_id], dtype=np.float64).copy()

    def cuff_rot(self) -> FloatArray:
        self._refresh()
        return np.asarray(self.data.site_xmat[self.plant.cuff_site_id], dtype=np.float64).reshape(3, 3).copy()

    def cuff_velocity_m_s(self) -> FloatArray:
        self._refresh()
        jacp = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, None, self.plant.cuff_site_id)
        return np.asarray(jacp @ self.data.qvel, dtype=np.float64)

    def desired(self, t_s: float | None = None) -> tuple[FloatArray, FloatArray]:
        """Desired cuff position [m] and velocity [m/s] at ``t_s`` (default: now)."""
        assert self.path is not None
        p, v, _ = self.path.sample(self.time_s if t_s is None else t_s)
        return p, v

    # -- set-points -------------------------------------------------------------------------
    def hold_here(self) -> None:
        """Hold the cuff where it is now (zero desired velocity)."""
        here = self.cuff_m()
        self.path = QuinticPath.between(self.time_s, 1e-3, here, here)

    def hold_desired(self) -> None:
        """Stop the desired path where it is now and hold it (zero desired velocity).

        The cuff is then within its tracking error of the held point; holding the cuff's actual
        position instead would lower a loaded cuff by one more static sag.
        """
        assert self.path is not None
        p, _, _ = self.path.sample(self.time_s)
        self.path = QuinticPath.between(self.time_s, 1e-3, p, p)

    def plan_to(
        self, goal_m: npt.ArrayLike, max_speed_m_s: float = MAX_SPEED_M_S, duration_s: float | None = None
    ) -> QuinticPath:
        """A quintic from the current desired state to ``goal_m`` (rest at the goal).

        From rest this is the rest-to-rest quintic from the desired position (= where the cuff
        is held); mid-motion it starts from the desired position, velocity and acceleration so
        the desired path stays smooth. ``duration_s`` (if given) overrides the speed limit.
        """
        goal = np.asarray(goal_m, dtype=np.float64)
        assert self.path is not None
        p0, v0, a0 = self.path.sample(self.time_s)
        if duration_s is not None:
            self.path = QuinticPath.between(self.time_s, duration_s, p0, goal, v0, a0)
        else:
            self.path = QuinticPath.plan(self.time_s, p0, goal, max_speed_m_s, v0, a0)
        return self.path

    # -- the loop ---------------------------------------------------------------------------
    def step(self) -> StepInfo:
        """One 1 ms control step (controller on the load-free model, then one plant step)."""
        m, d = self.model, self.data
        cm, cd = self.control.model, self.cdata
        q = d.qpos[self._qa]
        qd = d.qvel[self._va]
        cd.qpos[self._cqa] = q
        cd.qvel[self._cva] = qd
        mujoco.mj_fwdPosition(cm, cd)
        mujoco.mj_fwdVelocity(cm, cd)
        mujoco.mj_jacSite(cm, cd, self._jacp, self._jacr, self._site)
        mujoco.mj_fullM(cm, cd, self._mass)
        cva = self._cva
        jac = np.vstack((self._jacp[:, cva], self._jacr[:, cva]))
        mass = self._mass[self._mass_idx]
        snap = ArmSnapshot(
            q=np.array(q),
            qd=np.array(qd),
            x_m=cd.site_xpos[self._site].copy(),
            rot=cd.site_xmat[self._site].reshape(3, 3).copy(),
            jac=jac,
            mass=mass,
            bias_nm=cd.qfrc_bias[cva].copy(),
        )
        assert self.path is not None
        t_tick = self.time_s
        p_d, v_d, _ = self.path.sample(t_tick)
        res = self.controller.torque(snap, CartesianTarget(p_d, v_d, self.rot_d))
        d.ctrl[self._act] = res.tau_cmd_nm
        mujoco.mj_step(m, d)
        self._fresh = False
        self.steps += 1
        self.time_s = self.steps * self.timestep_s
        self.last_ratio = res.tau_ratio_max
        self.max_ratio = max(self.max_ratio, res.tau_ratio_max)
        return StepInfo(t_tick, snap.x_m, p_d, res.tau_ratio_max)

    def run_until(self, t_s: float) -> None:
        while self.time_s + self.timestep_s <= t_s + 1e-9:
            self.step()

    def diverged(self) -> bool:
        return not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel)))


class PandaArm:
    """The simulated torque-controlled Panda with a wrist cuff, as an ``ArmDevice``.

    No gripper (``GripperState.ABSENT``). ``send`` clamps the set-point into ``reach_volume`` and
    the speed to ``max_speed_cm_s`` and plans a quintic there from the current desired state;
    re-sending the goal being travelled to keeps the path. ``stop`` holds the cuff where it is
    (the impedance keeps holding the arm and forearm, nothing drops) and ignores set-points
    until ``resume``. Time passes only through ``advance_to`` (its own ``SimClock``).
    """

    kind = "arm (MuJoCo Panda, impedance control)"

    def __init__(
        self,
        source: PandaSource = "auto",
        load_kg: float = DEFAULT_LOAD_KG,
        *,
        clock: SimClock | None = None,
        gains: ImpedanceGains | None = None,
        models: PandaModels | None = None,
    ) -> None:
        self.sim = PandaSim(source, load_kg, gains, models)
        load_kg = self.sim.plant.load_kg
        self.clock = clock or SimClock()
        self.lock = threading.RLock()
        self.name = f"sim-panda ({self.sim.plant.source} model, {load_kg:.2f} kg forearm)"
        self.reach_volume: WorkVolume = PANDA_REACH
        self.max_speed_cm_s = MAX_SPEED_M_S * 100.0
        self.has_gripper = False
        self._open = False
        self._stopped = False
        self._goal_m: FloatArray | None = None
        self._goal_speed = 0.0
        self._t_offset = self.clock.now() - self.sim.time_s

    # -- lifecycle -----------------------------------------------------------------------------
    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def status(self) -> DeviceStatus:
        health = DeviceHealth.OK if self._open else DeviceHealth.DISCONNECTED
        detail = "stopped" if self._stopped else f"max |tau|/limit {self.sim.max_ratio:.2f}"
        return DeviceStatus(self.name, self.kind, health, 1.0 / self.sim.timestep_s, detail)

    # -- time ----------------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Run the 1 kHz loop until the clock reaches ``t_s`` (whole steps)."""
        with self.lock:
            dt = self.sim.timestep_s
            while self.clock.now() + dt <= t_s + 1e-9:
                self.sim.step()
                self.clock.advance_to(self.sim.time_s + self._t_offset)

    # -- commands ------------------------------------------------------------------------------
    def send(self, cmd: ArmCommand) -> ArmCommand:
        xyz = self.reach_volume.clamp(cmd.xyz_cm)
        if not all(math.isfinite(v) for v in xyz):
            raise ValueError("arm set-point is not finite")
        speed = min(max(cmd.max_speed_cm_s, 0.0), self.max_speed_cm_s)
        sent = ArmCommand(cmd.t_s, Vec3(*xyz), None, speed)
        with self.lock:
            if self._stopped:
                return ArmCommand(cmd.t_s, self._cuff_cm(), None, 0.0)
            if speed <= 0.0:
                return ArmCommand(cmd.t_s, self._cuff_cm(), None, 0.0)
            goal = np.array(xyz, dtype=np.float64) / 100.0
            same = (
                self._goal_m is not None
                and float(np.linalg.norm(goal - self._goal_m)) < SAME_GOAL_M
                and abs(speed - self._goal_speed) < 1e-9
            )
            if not same:
                self.sim.plan_to(goal, speed / 100.0)
                self._goal_m, self._goal_speed = goal, speed
        return sent

    def stop(self) -> None:
        with self.lock:
            self._stopped = True
            self._goal_m = None
            self.sim.hold_desired()

    def resume(self) -> None:
        with self.lock:
            self._stopped = False

    def state(self) -> ArmState:
        with self.lock:
            sim = self.sim
            assert sim.path is not None
            speed = float(np.linalg.norm(sim.cuff_velocity_m_s()))
            moving = sim.time_s < sim.path.t_end_s or speed > MOVING_SPEED_M_S
            return ArmState(
                self.clock.now(),
                tuple(float(v) for v in sim.q),
                self._cuff_cm(),
                GripperState.ABSENT,
                moving,
                self._stopped,
            )

    def home_xyz_cm(self) -> Vec3:
        return Vec3(*(v * 100.0 for v in HOME_CUFF_M))

    def _cuff_cm(self) -> Vec3:
        return Vec3(*(float(v) * 100.0 for v in self.sim.cuff_m()))
