"""The bionic eye's MuJoCo world (sim.eye): it steps cleanly, the bumps really shake the base, the
IMU reads the base's rotation, the eye goes where it is told (within its workspace and speed),
and the rendered image shows the target where the camera model puts it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.tracking import spm
from backend.types import EyeAngles, EyeCommand
from sim.eye.devices import build_sim_eye
from sim.eye.model import EyeSceneParams, build_eye_model
from sim.eye.world import EyeWorld, EyeWorldConfig, ImuNoise


def _egl_available() -> str:
    try:
        from mujoco.egl import GLContext

        ctx = GLContext(16, 16)
        ctx.make_current()
        ctx.free()
    except Exception as exc:  # noqa: BLE001 - any failure means no EGL on this machine
        return f"EGL off-screen rendering is not available here: {exc}"
    return ""


def test_scene_steps_across_the_bumps_without_warnings_or_nans() -> None:
    world = EyeWorld(EyeWorldConfig(render=False))
    rng = np.random.default_rng(0)
    rpy, rates = [], []
    for k in range(1, 9 * 20 + 1):  # 9 s, the eye jiggled by random set-points inside its workspace
        if k % 5 == 0:
            world.set_eye_goal(EyeAngles(*rng.uniform([-0.5, -0.5, -0.3], [0.5, 0.5, 0.3])), 6.0)
        world.advance_to(k * 0.05)
        assert np.isfinite(world.data.qpos).all() and np.isfinite(world.data.qvel).all()
        rpy.append(world.base_rpy_rad())
        rates.append(world.base_angular_velocity_rad_s())
    assert world.warning_counts() == {}
    # The robot drove: about 0.5 m/s along the lane after settling and ramping up.
    x, y, _ = world.base_xyz_m()
    travelled = math.atan2(y, x) * world.course_radius_m
    assert travelled == pytest.approx(world.nominal_arc_m(world.now()), abs=0.3)
    # The bumps really disturb its attitude: pitch and roll swing by degrees, with fast jolts.
    rpy_a, rates_a = np.degrees(np.array(rpy)), np.array(rates)
    after_first_bump = rpy_a[80:]
    assert np.ptp(after_first_bump[:, 1]) > 4.0, "pitch"
    assert np.ptp(after_first_bump[:, 0]) > 2.0, "roll"
    assert np.abs(rates_a[:, :2]).max() > 0.5, "peak roll/pitch rate [rad/s]"


def test_same_seed_same_course_other_seed_other_course() -> None:
    a, b = build_eye_model(EyeSceneParams(seed=1)), build_eye_model(EyeSceneParams(seed=1))
    c = build_eye_model(EyeSceneParams(seed=2))
    assert np.array_equal(a.terrain.heights_m, b.terrain.heights_m)
    assert a.terrain.laths == b.terrain.laths
    assert not np.array_equal(a.terrain.heights_m, c.terrain.heights_m)
    lath_heights = [lath.centre_m[2] + lath.half_size_m[2] for lath in a.terrain.laths]
    assert len(lath_heights) > 20


def test_imu_reads_the_base_angular_velocity_within_its_noise() -> None:
    noise = ImuNoise()
    world = EyeWorld(EyeWorldConfig(render=False, imu_noise=noise))
    dt = world.timestep_s
    true: dict[int, tuple[float, float, float]] = {}
    n_steps = int(round(7.0 / dt))
    for k in range(n_steps):
        true[k] = tuple(world.base_angular_velocity_rad_s())  # the state at k * dt, before the step
        world.advance_to((k + 1) * dt)
    samples = world.drain_imu()
    assert len(samples) == pytest.approx(7.0 * world.config.imu_rate_hz, abs=2)
    gyro = np.array([s.gyro_rad_s for s in samples])
    truth = np.array([true[int(round(s.t_s / dt))] for s in samples])
    residual = gyro - truth
    sd_expected = noise.gyro_density_rad_s_rthz * math.sqrt(world.config.imu_rate_hz)
    assert residual.std(axis=0) == pytest.approx([sd_expected] * 3, rel=0.15)
    assert np.all(np.abs(residual.mean(axis=0)) < 4 * noise.gyro_bias_sd_rad_s + 0.002)
    # Over the bumps the signal dwarfs the noise: the gyro follows the pitch rate closely.
    assert truth[:, 1].std() > 10 * sd_expected
    assert np.corrcoef(gyro[:, 1], truth[:, 1])[0, 1] > 0.98
    # The accelerometer reads gravity's reaction (+z, about 9.81 m/s^2) on average.
    accel = np.array([s.accel_m_s2 for s in samples])
    assert accel[:, 2].mean() == pytest.approx(9.81, abs=0.3)


def test_a_command_inside_the_workspace_is_reached() -> None:
    rig = build_sim_eye(EyeWorldConfig(render=False))
    goal = EyeAngles(0.3, -0.2, 0.1)
    sent = rig.eye.send(EyeCommand(rig.world.now(), goal, 3.0))
    assert sent.angles == pytest.approx(goal)
    assert sent.max_speed_rad_s == 3.0
    rig.world.advance_to(1.0)
    state = rig.eye.state()
    assert state.angles == pytest.approx(goal, abs=0.004)
    assert not state.moving and not state.stopped
    assert state.motor_rad == pytest.approx(
        spm.inverse_kinematics(rig.eye.params, spm.rotation(state.angles))
    )
    rig.close()


def test_a_command_outside_the_workspace_is_clamped_and_the_speed_capped() -> None:
    rig = build_sim_eye(EyeWorldConfig(render=False))
    sent = rig.eye.send(EyeCommand(0.0, EyeAngles(1.5, -0.1, 0.9), 1e3))
    assert sent.angles != pytest.approx((1.5, -0.1, 0.9))
    assert spm.in_workspace(rig.eye.params, sent.angles)
    assert sent.max_speed_rad_s == rig.eye.max_speed_rad_s
    rig.world.advance_to(1.5)
    assert rig.eye.state().angles == pytest.approx(sent.angles, abs=0.004)
    with pytest.raises(ValueError):
        rig.eye.send(EyeCommand(0.0, EyeAngles(math.nan, 0.0, 0.0)))
    rig.close()


def test_the_eye_keeps_to_its_speed_limit() -> None:
    rig = build_sim_eye(EyeWorldConfig(render=False))
    rig.eye.send(EyeCommand(0.0, EyeAngles(0.6, 0.0, 0.0), 2.0))
    peak = 0.0
    for k in range(1, 301):
        rig.world.advance_to(k * 0.002)
        peak = max(peak, abs(rig.world.eye_rates_rad_s()[0]))
    assert 1.8 < peak < 2.0 * 1.1
    assert rig.eye.state().angles.pan_rad == pytest.approx(0.6, abs=0.005)
    rig.close()


def test_stop_holds_the_eye_until_resume() -> None:
    rig = build_sim_eye(EyeWorldConfig(render=False))
    rig.eye.send(EyeCommand(0.0, EyeAngles(0.5, 0.0, 0.0), 1.0))
    rig.world.advance_to(0.2)
    rig.eye.stop()
    held = rig.eye.state().angles
    ignored = rig.eye.send(EyeCommand(0.2, EyeAngles(-0.5, 0.3, 0.0), 6.0))
    assert ignored.max_speed_rad_s == 0.0 and ignored.angles == pytest.approx(held, abs=1e-9)
    rig.world.advance_to(1.2)
    s = rig.eye.state()
    assert s.stopped and s.angles == pytest.approx(held, abs=0.01)
    rig.eye.resume()
    rig.eye.send(EyeCommand(1.2, EyeAngles(-0.2, 0.1, 0.0), 6.0))
    rig.world.advance_to(2.2)
    assert rig.eye.state().angles == pytest.approx((-0.2, 0.1, 0.0), abs=0.004)
    rig.close()


def _shirt_centroid(image: np.ndarray) -> tuple[float, float, int]:
    """Centroid of the target's shirt (its red and yellow checks) in a BGR image."""
    b, g, r = (image[..., i].astype(float) for i in range(3))
    red = (r > 100) & (g < 0.35 * r) & (b < 0.35 * r)
    yellow = (r > 120) & (g > 0.7 * r) & (b < 0.25 * r)
    ys, xs = np.nonzero(red | yellow)
    return float(xs.mean()), float(ys.mean()), len(xs)


def test_the_rendered_target_is_where_the_camera_model_projects_it() -> None:
    reason = _egl_available()
    if reason:
        pytest.skip(reason)
    rig = build_sim_eye(EyeWorldConfig(render=True))
    world = rig.world
    checked = 0
    for t_end, cmd in ((0.6, (0.0, -0.1, 0.0)), (4.5, (0.1, -0.1, 0.05)), (6.0, (0.05, -0.08, -0.1))):
        rig.eye.send(EyeCommand(world.now(), EyeAngles(*cmd)))
        world.advance_to(t_end)
        frame = rig.camera.poll()[-1]
        image = np.asarray(frame.image)
        assert image.shape == (rig.camera.height_px, rig.camera.width_px, 3) and image.dtype == np.uint8
        assert not image.flags.writeable
        truth = world.truth(frame.frame_index)
        assert truth is not None
        assert frame.t_s - truth.exposure_t_s == pytest.approx(rig.camera.latency_s, abs=1e-9)
        if not truth.in_image:
            continue
        u, v, n = _shirt_centroid(image)
        assert n > 500
        assert (u, v) == pytest.approx(truth.target_px, abs=2.0)
        checked += 1
    assert checked >= 2
    assert world.frames_rendered == pytest.approx(6.0 * world.config.frame_rate_hz, abs=2)
    rig.close()
