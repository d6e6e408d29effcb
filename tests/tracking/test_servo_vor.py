"""The eye's visual servo (paper 002 eqs. 11-14) and its VOR feed-forward (eq. 15)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.interpolate import pade

from backend.tracking.camera import PinholeCamera
from backend.tracking.servo import ServoGains, VisualServo, gaze_angles, image_error
from backend.tracking.spm import DEFAULT_SPM, rotation
from backend.tracking.vor import (
    DEFAULT_VOR,
    VorFilter,
    VorParameters,
    continuous_response,
    gyro_to_eye_axes,
)
from backend.types import EyeAngles

CAM = PinholeCamera.from_fovy(640, 480, 60.0)
HOME = EyeAngles(0.0, 0.0, 0.0)
FRAME_S = 1.0 / 30.0
PLANT_TAU_S = 0.05


def _direction(pan: float, tilt: float) -> np.ndarray:
    return rotation((pan, tilt, 0.0))[:, 0]


def _plant(theta: EyeAngles, sp: EyeAngles, dt: float, tau: float = PLANT_TAU_S) -> EyeAngles:
    """A first-order eye: each angle approaches its set-point with time constant tau (exact step)."""
    a = 1.0 - math.exp(-dt / tau)
    return EyeAngles(*(t + a * (s - t) for t, s in zip(theta, sp, strict=True)))


def _seen(theta: EyeAngles, target_base: np.ndarray) -> tuple[float, float]:
    uv = CAM.project_eye(rotation(theta).T @ target_base)
    return image_error(CAM, (float(uv[0]), float(uv[1])))


def _run(
    servo: VisualServo,
    target: Callable[[float], np.ndarray],
    seconds: float,
    theta0: EyeAngles = HOME,
) -> tuple[EyeAngles, np.ndarray]:
    theta = theta0
    errors = []
    for k in range(int(round(seconds / FRAME_S))):
        e = _seen(theta, target(k * FRAME_S))
        errors.append(e)
        sp = servo.step(e, FRAME_S, theta)
        theta = _plant(theta, sp, FRAME_S)
    return theta, np.array(errors)


# -- servo -----------------------------------------------------------------------------------


def test_image_error_is_eq11_about_the_principal_point() -> None:
    assert image_error(CAM, CAM.principal_point_px) == (0.0, 0.0)
    assert image_error(CAM, (330.5, 229.5)) == pytest.approx((11.0, -10.0))
    assert gaze_angles(_direction(0.4, -0.3)) == pytest.approx((0.4, -0.3))


@pytest.mark.parametrize("paper", [False, True], ids=["exact", "eq14"])
def test_servo_converges_on_a_static_target(paper: bool) -> None:
    target = _direction(0.35, -0.25)
    servo = VisualServo(CAM, use_paper_eq14=paper)
    theta, errors = _run(servo, lambda t: target, 2.0, EyeAngles(0.0, 0.0, 0.1))
    assert np.hypot(*errors[0]) > 150  # it starts far off
    assert np.hypot(*errors[-1]) < 0.05  # and ends on the optical axis
    assert theta.pan_rad == pytest.approx(0.35, abs=1e-3) and theta.tilt_rad == pytest.approx(-0.25, abs=1e-3)
    assert theta.roll_rad == pytest.approx(0.1)  # a point feature leaves torsion alone
    assert np.all(np.hypot(errors[:, 0], errors[:, 1])[1:] <= np.hypot(*errors[0]) + 1e-9)


@pytest.mark.parametrize("feedforward", [True, False])
def test_servo_follows_a_moving_target_with_bounded_lag(feedforward: bool) -> None:
    rate = 0.3  # rad/s in pan
    servo = VisualServo(CAM, ServoGains(velocity_feedforward=feedforward))

    def target(t: float) -> np.ndarray:
        return _direction(-0.5 + rate * t, 0.1)

    _, errors = _run(servo, target, 3.3)
    late = errors[-30:, 0]  # the last second
    lag_px = float(np.abs(late).max())
    assert np.ptp(late) < 1.0  # a steady lag, not a growing one
    # P-law: lag ~ rate (1/gain + plant tau + a frame) in angle; with feed-forward far less
    bound_rad = rate * (1.0 / ServoGains().gain_per_s + PLANT_TAU_S + FRAME_S) * 1.1
    assert lag_px < CAM.fx_px * math.tan(bound_rad)
    if feedforward:
        assert lag_px < CAM.fx_px * math.tan(rate * (PLANT_TAU_S + FRAME_S) * 1.1)
    assert np.abs(errors[-30:, 1]).max() < 0.5  # no cross-coupling into tilt


def test_servo_saturates_holds_and_clamps() -> None:
    servo = VisualServo(CAM, ServoGains(gain_per_s=100.0, max_rate_rad_s=2.0))
    start = EyeAngles(0.0, 0.0, 0.0)
    sp = servo.step((300.0, -200.0), FRAME_S, start)
    assert abs(sp.pan_rad) == pytest.approx(2.0 * FRAME_S) and abs(sp.tilt_rad) == pytest.approx(
        2.0 * FRAME_S
    )
    assert sp.pan_rad < 0 and sp.tilt_rad < 0  # right of centre: pan right; above: tilt up
    assert servo.step(None, FRAME_S, start) == sp  # target lost: hold
    assert servo.step((math.nan, 1.0), FRAME_S, start) == sp
    # a target beyond the workspace: the set-point stops at the limit
    servo = VisualServo(CAM)
    target = _direction(1.2, 0.0)
    theta = EyeAngles(0.5, 0.0, 0.0)
    for _ in range(120):
        sp = servo.step(_seen(theta, target), FRAME_S, theta)
        theta = _plant(theta, sp, FRAME_S)
    assert sp.pan_rad == pytest.approx(DEFAULT_SPM.limits_rad.pan_rad)
    servo.reset()
    assert servo.setpoint is None
    with pytest.raises(ValueError):
        servo.step((0.0, 0.0), 0.0, start)


# -- VOR: eq. 15 -----------------------------------------------------------------------------

DT = 1.0 / 200.0  # the IMU's rate


def _fit(t: np.ndarray, y: np.ndarray, w: float) -> complex:
    """The complex amplitude of y's component at w (least squares with a constant and a slope, for
    the slow transients of the 6 s and 20 s corners)."""
    m = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), t - t.mean()])
    a, b, _, _ = np.linalg.lstsq(m, y, rcond=None)[0]
    return complex(a, b)  # y ~ Im((a + jb) exp(jwt)) for a unit sine input


def _head_sine(
    f_hz: float, seconds: float = 30.0, dt: float = DT, amp: float = 0.1
) -> tuple[np.ndarray, ...]:
    vor = VorFilter()
    w = 2 * math.pi * f_hz
    t = np.arange(1, int(seconds / dt) + 1) * dt
    head = amp * np.sin(w * t)
    out = np.array([vor.step((0.0, 0.0, amp * w * math.cos(w * ti)), None, dt).pan_rad for ti in t])
    return t, head, out


@pytest.mark.parametrize("f_hz", [0.5, 1.0, 2.0, 5.0])
def test_head_path_counter_rotates_and_matches_eq15(f_hz: float) -> None:
    t, head, eye = _head_sine(f_hz)
    keep = t > 20.0
    gain = _fit(t[keep], eye[keep], 2 * math.pi * f_hz) / 0.1
    expected = complex(continuous_response(DEFAULT_VOR, [f_hz])[0][0])
    assert abs(gain - expected) < 0.01 * abs(expected)  # the discretisation within 1 %
    assert abs(abs(gain) - 1.0) < 0.01  # the eye counter-rotates: gain ~ -1 ...
    assert 0.0 < math.degrees(np.angle(-gain)) < 5.0  # ... with a small phase lead
    # gaze (head + eye) keeps |1 + E/H| of the head motion: 7 % at 0.5 Hz, under 1 % at 5 Hz
    residual = abs(1 + gain)
    assert residual == pytest.approx(abs(1 + expected), rel=0.1) and residual < 0.075


@pytest.mark.parametrize("f_hz", [0.2, 1.0, 3.0])
def test_retinal_path_matches_eq15_with_its_delay(f_hz: float) -> None:
    vor = VorFilter()
    w = 2 * math.pi * f_hz
    t = np.arange(1, int(30.0 / DT) + 1) * DT
    out = np.array([vor.step((0.0, 0.0, 0.0), (0.0, 0.01 * math.sin(w * ti), 0.0), DT).tilt_rad for ti in t])
    keep = t > 20.0
    gain = _fit(t[keep], out[keep], w) / 0.01
    expected = complex(continuous_response(DEFAULT_VOR, [f_hz])[1][0])
    assert abs(gain - expected) < 0.02 * abs(expected)


def test_discretisation_at_a_camera_rate_and_with_jittered_steps() -> None:
    # 30 Hz (the delay then falls between samples) at 1 Hz, and a jittering IMU
    f_hz, dt = 1.0, 1.0 / 30.0
    t, _, eye = _head_sine(f_hz, dt=dt)
    keep = t > 20.0
    gain = _fit(t[keep], eye[keep], 2 * math.pi * f_hz) / 0.1
    expected = complex(continuous_response(DEFAULT_VOR, [f_hz])[0][0])
    assert abs(gain - expected) < 0.03 * abs(expected)
    rng = np.random.default_rng(0)
    steps = rng.uniform(0.5, 1.5, 6000) * DT
    times = np.cumsum(steps)
    vor = VorFilter()
    w = 2 * math.pi * f_hz
    eye = np.array(
        [
            vor.step((0.0, 0.0, 0.1 * w * math.cos(w * ti)), None, d).pan_rad
            for ti, d in zip(times, steps, strict=True)
        ]
    )
    keep = times > 20.0
    gain = _fit(times[keep], eye[keep], w) / 0.1
    assert abs(gain - expected) < 0.02 * abs(expected)


def test_velocity_step_counter_rotates_then_washes_out() -> None:
    p = DEFAULT_VOR
    vor = VorFilter()
    dt = 0.01
    omega, turn_s = 0.5, 0.4  # rad/s of base pan for 0.4 s: a 0.2 rad turn
    t = np.arange(1, 15001) * dt
    eye = np.array(
        [vor.step((0.0, 0.0, omega if ti <= turn_s + 1e-9 else 0.0), None, dt).pan_rad for ti in t]
    )

    # eq. 15's head path on a rectangular pulse of head velocity, in closed form
    def ramp(tau: np.ndarray) -> np.ndarray:  # response to a unit step of head velocity
        tau = np.maximum(tau, 0.0)
        return (
            -p.alpha * p.tv_s * p.tn_s / (p.tn_s - p.tv_s) * (np.exp(-tau / p.tn_s) - np.exp(-tau / p.tv_s))
        )

    # the trapezoid reads the samples as joined by straight lines: the pulse's edges fall half a step late
    exact = omega * (ramp(t - dt / 2) - ramp(t - dt / 2 - turn_s))
    assert np.abs(eye - exact).max() < 2e-3 * 0.2  # the discretisation, within 0.2 % of the turn
    at_end_of_turn = eye[int(round(turn_s / dt)) - 1]
    assert at_end_of_turn == pytest.approx(
        -0.2, rel=0.07
    )  # the eye counter-rotates by the turn (less a 4 % droop) ...
    assert abs(eye[-1]) < 3e-3  # ... then the high-pass and the leaky integrator recentre it
    assert eye.max() < 0.03  # with the mild post-rotatory overshoot of the model (~10 %)


def test_gyro_bias_does_not_drift_the_eye() -> None:
    vor = VorFilter()
    peak = 0.0
    for _ in range(20000):
        out = vor.step((0.01, 0.01, 0.01), None, 0.01)
        peak = max(peak, *(abs(a) for a in out))
    assert max(abs(a) for a in out) < 1e-3
    assert peak < 0.06


def test_axes_mapping() -> None:
    vor = VorFilter()
    out = vor.step((0.0, 0.0, 1.0), None, DT)
    assert out.pan_rad < 0 and out.tilt_rad == 0 and out.roll_rad == 0
    vor.reset()
    out = vor.step((1.0, 0.0, 0.0), None, DT)
    assert out.roll_rad < 0 and out.pan_rad == 0
    np.testing.assert_allclose(gyro_to_eye_axes((0.1, 0.2, 0.3)), (0.3, 0.2, 0.1))
    # exact ZYX Euler rates: integrating them reproduces the rotation exp([omega] t) R
    angles = EyeAngles(0.4, -0.3, 0.2)
    omega = np.array([0.3, -0.2, 0.5])
    rates = gyro_to_eye_axes(omega, angles)
    h = 1e-6
    moved = rotation(EyeAngles(*(a + h * r for a, r in zip(angles, rates, strict=True))))
    d = (moved - rotation(angles)) / h @ rotation(angles).T
    np.testing.assert_allclose([d[2, 1], d[0, 2], d[1, 0]], omega, atol=1e-5)
    # an IMU mounted upside down about x
    flip = np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(gyro_to_eye_axes((0.0, 0.0, 1.0), imu_to_base=flip), (-1.0, 0.0, 0.0))
    # NaN inputs: ignored for the step
    vor.reset()
    assert vor.step((math.nan, 0.0, 0.0), (math.nan, 0.0, 0.0), DT) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        vor.step((0.0, 0.0, 0.0), None, -1.0)
    with pytest.raises(ValueError):
        VorParameters(tv_s=0.0)


def test_paper_gains_are_the_defaults() -> None:
    p = DEFAULT_VOR
    assert (p.alpha, p.lambda_, p.gamma, p.k) == (1.0, 1.0, 1.0, 2.5)


def _closed_loop_eigs(p: VorParameters, dt: float, late_samples: int) -> np.ndarray:
    """Eigenvalues of the discretised eq. 15 closed through e_k = -E_(k - late) (head at rest)."""
    a, b, c, d = VorFilter(p).discrete(dt)
    n, nd = a.shape[0], int(round(p.delay_s / dt))
    if late_samples == 0:  # slip seen at once: solve the algebraic loop E = Cx + D1 e + D2 e_d, e = -E
        # states: x and the past slips e_(k-1..k-nd)
        m = nd
        big = np.zeros((n + m, n + m))
        g = 1.0 / (1.0 + d[0, 1])
        # e_k = -g (C x + D2 e_(k-nd)); e_(k-nd) is the last register
        e_row = np.zeros(n + m)
        e_row[:n] = -g * c[0]
        e_row[n + m - 1] += -g * d[0, 2]
        big[:n, :n] = a
        big[:n] += np.outer(b[:, 1], e_row)
        big[:n, n + m - 1] += b[:, 2]
        big[n] = e_row
        for j in range(1, m):
            big[n + j, n + j - 1] = 1.0
        return np.linalg.eigvals(big)
    m = late_samples + nd
    big = np.zeros((n + m, n + m))  # states: x and the past outputs E_(k-1..k-m)
    e_now = np.zeros(n + m)
    e_now[n + late_samples - 1] = -1.0
    e_del = np.zeros(n + m)
    e_del[n + m - 1] = -1.0
    big[:n, :n] = a
    big[:n] += np.outer(b[:, 1], e_now) + np.outer(b[:, 2], e_del)
    big[n, :n] = c[0]
    big[n] += d[0, 1] * e_now + d[0, 2] * e_del
    for j in range(1, m):
        big[n + j, n + j - 1] = 1.0
    return np.linalg.eigvals(big)


def test_stability_with_the_default_gains() -> None:
    p = DEFAULT_VOR
    # the filter itself: every pole stable except the flocculus integrator (z = 1)
    a, *_ = VorFilter(p).discrete(DT)
    poles = np.linalg.eigvals(a)
    assert np.sum(np.isclose(poles, 1.0, atol=1e-9)) == 1
    assert np.all(np.abs(poles[~np.isclose(poles, 1.0, atol=1e-9)]) < 1.0)
    # the continuous closed loop 1 + G_retina = 0 with the delay (Pade 4/4): well damped
    num, den = pade([(-p.delay_s) ** i / math.factorial(i) for i in range(9)], 4)
    lhs = np.polymul([p.tq_s * p.tn_s * (1 + p.lambda_), p.tq_s * (1 + p.tn_s * p.gamma), 0.0], den.coeffs)
    roots = np.roots(np.polyadd(lhs, np.polymul([p.tn_s * p.k], num.coeffs)))
    assert np.all(roots.real < 0)
    slow = roots[np.abs(roots) < 5]  # the loop's own poles, not the Pade approximant's
    damping = -slow.real / np.abs(slow)
    assert damping.min() > 0.4
    # discretised, with the slip seen in the same step: stable
    assert np.abs(_closed_loop_eigs(p, DT, 0)).max() < 1.0
    assert np.abs(_closed_loop_eigs(p, 1 / 30, 0)).max() < 1.0
    # with the slip one camera frame late, lambda = 1 puts a pole on z = -1 (documented); 0.7 is stable
    assert np.abs(_closed_loop_eigs(p, 1 / 30, 1)).max() == pytest.approx(1.0, abs=1e-9)
    assert np.abs(_closed_loop_eigs(VorParameters(lambda_=0.7), 1 / 30, 1)).max() < 1.0


def test_full_eq15_loop_stabilises_gaze_on_a_bumpy_base() -> None:
    # the eye (ideal, instantaneous) closed through the retinal slip with one sample of latency at
    # 200 Hz and lambda = 0.7; the base shakes at 0.5 + 3 Hz; the target is fixed in the world
    vor = VorFilter(VorParameters(lambda_=0.7))
    t = np.arange(1, int(20 / DT) + 1) * DT
    w1, w2 = 2 * math.pi * 0.5, 2 * math.pi * 3.0
    head = 0.05 * np.sin(w1 * t) + 0.01 * np.sin(w2 * t)
    rate = 0.05 * w1 * np.cos(w1 * t) + 0.01 * w2 * np.cos(w2 * t)
    eye = 0.0
    slip = []
    for h, r in zip(head, rate, strict=True):
        e = -(h + eye)  # eq. 15: e = -(H + E), measured with the previous eye angle
        slip.append(e)
        eye = vor.step((0.0, 0.0, r), (e, 0.0, 0.0), DT).pan_rad
    slip_late = np.abs(np.array(slip)[t > 10]).max()
    open_loop = np.abs((head + np.array(_feedforward_only(rate)))[t > 10]).max()
    assert slip_late < 0.7 * open_loop  # the retinal path removes part of what the feed-forward leaves
    assert slip_late < 0.003  # 5 % of the head's motion


def _feedforward_only(rate: np.ndarray) -> list[float]:
    vor = VorFilter()
    return [vor.step((0.0, 0.0, r), None, DT).pan_rad for r in rate]
