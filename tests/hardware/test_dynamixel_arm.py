"""The Dynamixel bus and arm end to end over a real pty, against the emulated WidowX 250 servos of
``tests/hardware/dynamixel_emulator.py``: moves, the speed limit of the streamed set-points,
stop/resume, the gripper, unplug/replug, servo hardware errors, corrupt replies, bad ports."""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from backend.clock import MonotonicClock
from backend.errors import DeviceError
from backend.types import ArmCommand, DeviceHealth, GripperState, Vec3
from hardware import catalogue
from hardware.dynamixel import kinematics as kin
from hardware.dynamixel import protocol2 as p2
from hardware.dynamixel.arm import DynamixelArm, Options
from hardware.dynamixel.bus import DynamixelBus, DynamixelTimeout
from hardware.dynamixel.protocol2 import HardwareError, Instruction, XTable
from tests.hardware.dynamixel_emulator import DynamixelEmulator, wx250_servos
from tests.hardware.virtual_serial import VirtualSerialPort

HOME = (0.0, 22.0, 20.0)


def _wait(cond: Callable[[], bool], timeout_s: float = 3.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} not met in {timeout_s} s")
        time.sleep(0.01)


def _emulator(vport: VirtualSerialPort, xyz: tuple[float, float, float] = HOME) -> DynamixelEmulator:
    q = kin.inverse(kin.WX250, xyz)
    assert q is not None
    return DynamixelEmulator(vport, wx250_servos(q, Options().gripper_open_rad))


def _options(vport: VirtualSerialPort, **kw: object) -> Options:
    return Options(port=vport.url, reconnect_interval_s=0.05, **kw)


@pytest.fixture
def emu(vport: VirtualSerialPort) -> Iterator[DynamixelEmulator]:
    e = _emulator(vport).start()
    yield e
    e.stop()


@pytest.fixture
def arm(vport: VirtualSerialPort, emu: DynamixelEmulator) -> Iterator[DynamixelArm]:
    a = DynamixelArm(_options(vport), MonotonicClock())
    a.open()
    yield a
    a.close()


def _true_xyz(emu: DynamixelEmulator) -> Vec3:
    q = tuple(p2.ticks_to_rad(round(emu.ticks(i))) for i in (1, 2, 4, 6, 7))
    return kin.forward(kin.WX250, q)


# -- the bus ---------------------------------------------------------------------------------------
def test_bus_pings_reads_and_writes_a_servo(vport: VirtualSerialPort, emu: DynamixelEmulator) -> None:
    bus = DynamixelBus(vport.url)
    bus.open()
    try:
        assert bus.ping(1) == (1020, 45)  # XM430-W350
        assert bus.ping(8)[0] == 1060  # XL430-W250 gripper
        assert bus.read(1, XTable.OPERATING_MODE) == p2.OperatingMode.POSITION
        bus.write(1, XTable.TORQUE_ENABLE, 1)
        assert emu.torque(1)
        tr = bus.sync_read(XTable.PRESENT_POSITION.address, 4, [1, 2, 4])
        assert sorted(tr.replies) == [1, 2, 4]
        assert all(tr.t_start_s <= r.t_s <= time.monotonic() for r in tr.replies.values())
        assert tr.round_trip_s >= 0
    finally:
        bus.close()


def test_bus_names_a_refusal_and_a_silent_servo(vport: VirtualSerialPort, emu: DynamixelEmulator) -> None:
    bus = DynamixelBus(vport.url, timeout_s=0.02, retries=1)
    bus.open()
    try:
        bus.write(2, XTable.TORQUE_ENABLE, 1)
        # EEPROM (Operating Mode) is locked while the torque is on: Access Error (XM430 e-Manual).
        with pytest.raises(DeviceError, match="servo ID 2 refused.*access error"):
            bus.write(2, XTable.OPERATING_MODE, 4)
        emu.silent.add(6)
        with pytest.raises(DynamixelTimeout, match=r"servo ID 6 .*powered.*baud rate"):
            bus.ping(6)
        assert bus.stats.timeouts == 2 and bus.stats.retries == 1
    finally:
        bus.close()


def test_bus_retries_after_a_corrupt_reply_and_drops_late_ones(
    vport: VirtualSerialPort, emu: DynamixelEmulator
) -> None:
    bus = DynamixelBus(vport.url, timeout_s=0.05, retries=2)
    bus.open()
    try:
        emu.corrupt_next = 1
        assert bus.read(3, XTable.OPERATING_MODE) == 3
        assert bus.stats.crc_errors >= 1 and bus.stats.retries == 1
    finally:
        bus.close()


def test_bus_is_safe_to_share_between_threads(vport: VirtualSerialPort, emu: DynamixelEmulator) -> None:
    bus = DynamixelBus(vport.url, timeout_s=0.1)
    bus.open()
    errors: list[BaseException] = []

    def reader(dxl_id: int) -> None:
        try:
            for _ in range(30):
                assert bus.read(dxl_id, XTable.ID) == dxl_id
        except BaseException as exc:
            errors.append(exc)

    try:
        threads = [threading.Thread(target=reader, args=(i,)) for i in (1, 4, 7)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=10)
        assert not errors
        assert bus.stats.timeouts == 0
    finally:
        bus.close()


# -- opening -----------------------------------------------------------------------------------------
def test_open_checks_every_servo_holds_it_and_reports_state(
    arm: DynamixelArm, emu: DynamixelEmulator
) -> None:
    assert emu.counts[Instruction.PING] >= 8  # the six joints and both shadows
    assert all(emu.torque(i) for i in (1, 2, 4, 6, 7, 8))
    s = arm.state()
    assert s.ee_xyz_cm.distance_to(HOME) < 0.3
    assert len(s.joint_pos_rad) == 6  # five arm joints and the gripper
    assert not s.stopped and s.gripper is GripperState.OPEN
    assert s.t_s <= time.monotonic()
    assert 0.0 <= s.timing_uncertainty_s < 1.0
    _wait(lambda: arm.status().rate_hz > 0, what="feedback rate")
    st = arm.status()
    assert st.health is DeviceHealth.OK and st.name == arm.name
    assert st.extra["timeouts"] == 0
    assert arm.home_xyz_cm() == Vec3(*HOME)


def test_bad_port_says_what_to_check(tmp_path: Path) -> None:
    arm = DynamixelArm(Options(port=str(tmp_path / "ttyUSB9")))
    with pytest.raises(DeviceError, match="could not open serial port.*plugged in"):
        arm.open()
    arm.close()
    arm.close()  # safe twice, never opened
    assert arm.status().health is DeviceHealth.DISCONNECTED
    with pytest.raises(DeviceError, match="no serial port given"):
        DynamixelArm(Options()).open()


def test_a_missing_servo_is_named_at_open(vport: VirtualSerialPort, emu: DynamixelEmulator) -> None:
    emu.silent.add(5)
    arm = DynamixelArm(_options(vport, timeout_ms=10.0, retries=0))
    with pytest.raises(DeviceError, match=r"servo ID 5 \(elbow shadow\) does not answer.*12 V"):
        arm.open()
    arm.close()


def test_an_arm_joint_not_in_position_mode_is_refused(
    vport: VirtualSerialPort, emu: DynamixelEmulator
) -> None:
    emu.servos[4].put(XTable.OPERATING_MODE, p2.OperatingMode.VELOCITY)
    arm = DynamixelArm(_options(vport))
    with pytest.raises(DeviceError, match=r"ID 4 \(elbow\) is in operating mode 1.*Position Control"):
        arm.open()


def test_a_pwm_gripper_is_switched_to_position_control(
    vport: VirtualSerialPort, emu: DynamixelEmulator
) -> None:
    emu.servos[8].put(XTable.OPERATING_MODE, p2.OperatingMode.PWM)  # as Interbotix ships it
    arm = DynamixelArm(_options(vport))
    arm.open()
    try:
        assert emu.servos[8].get(XTable.OPERATING_MODE) == p2.OperatingMode.POSITION
        assert emu.torque(8)
    finally:
        arm.close()


def test_catalogue_builds_it_and_bad_options_are_refused(vport: VirtualSerialPort) -> None:
    d = catalogue.spec("dynamixel-arm")
    dev = catalogue.create_device(d, {"port": vport.url}, MonotonicClock())
    assert isinstance(dev, DynamixelArm) and dev.options.baudrate == 1_000_000
    assert catalogue.availability(d).usable
    with pytest.raises(DeviceError, match="share a Dynamixel ID"):
        DynamixelArm(Options(port=vport.url, elbow_id=2))
    with pytest.raises(ValueError, match="waist_id"):
        catalogue.create_device(d, {"port": vport.url, "waist_id": 300}, MonotonicClock())


# -- motion ------------------------------------------------------------------------------------------
def test_moves_in_a_straight_line_within_the_speed_limit(arm: DynamixelArm, emu: DynamixelEmulator) -> None:
    emu.record = True
    target = Vec3(6.0, 28.0, 14.0)
    speed = 10.0
    sent = arm.send(ArmCommand(time.monotonic(), target, None, speed))
    assert sent.xyz_cm == target and sent.max_speed_cm_s == speed
    _wait(lambda: not arm.state().moving and arm.state().ee_xyz_cm.distance_to(target) < 0.3, 5.0, "arrival")
    assert _true_xyz(emu).distance_to(target) < 0.3
    # Every streamed set-point (the goals of each Sync Write) lies on the line and advances at most
    # speed x control period: the speed limit as commanded, independent of how fast this machine is.
    goals = _streamed_goals(emu)
    assert len(goals) > 20
    period = 1.0 / arm.options.control_hz
    steps = [b.distance_to(a) for a, b in zip(goals, goals[1:], strict=False)]
    quantum = 0.2  # cm: one encoder tick of each joint at this reach, summed
    assert max(steps) <= speed * period + quantum
    start = Vec3(*HOME)
    line = target - start
    for g in goals:
        # distance of g from the straight line start -> target
        d = g - start
        t = max(0.0, min(1.0, (d.x * line.x + d.y * line.y + d.z * line.z) / line.norm() ** 2))
        off = Vec3(d.x - t * line.x, d.y - t * line.y, d.z - t * line.z).norm()
        assert off < 0.3


def test_send_clamps_to_the_reach_volume_and_speed_limit(arm: DynamixelArm) -> None:
    sent = arm.send(ArmCommand(0.0, Vec3(100.0, -5.0, 80.0), None, 1e3))
    assert arm.reach_volume.contains(sent.xyz_cm)
    assert sent.max_speed_cm_s == arm.max_speed_cm_s
    with pytest.raises(ValueError, match="not finite"):
        arm.send(ArmCommand(0.0, Vec3(math.nan, 30.0, 10.0)))


def test_stop_from_another_thread_latches_until_resume(arm: DynamixelArm, emu: DynamixelEmulator) -> None:
    far = Vec3(-15.0, 38.0, 8.0)
    arm.send(ArmCommand(0.0, far, None, 15.0))
    _wait(lambda: arm.state().ee_xyz_cm.distance_to(HOME) > 2.0, what="moving")
    t = threading.Thread(target=arm.stop)
    t.start()
    t.join(timeout=2)
    stopped_at = _true_xyz(emu)
    time.sleep(0.2)  # the servos end the segment they were on (one control period)
    held = arm.state().ee_xyz_cm
    assert _true_xyz(emu).distance_to(stopped_at) < 0.5  # stopped within a period's travel
    refused = arm.send(ArmCommand(0.0, far, None, 15.0))
    assert refused.max_speed_cm_s == 0.0
    time.sleep(0.3)
    s = arm.state()
    assert s.stopped and s.ee_xyz_cm.distance_to(held) < 0.5
    assert _true_xyz(emu).distance_to(far) > 5.0
    assert "stopped" in arm.status().detail
    arm.resume()
    arm.send(ArmCommand(0.0, Vec3(0.0, 26.0, 18.0), None, 20.0))
    _wait(lambda: arm.state().ee_xyz_cm.distance_to((0.0, 26.0, 18.0)) < 0.5, 5.0, "moving again")


def test_gripper_closes_and_opens(arm: DynamixelArm, emu: DynamixelEmulator) -> None:
    here = arm.state().ee_xyz_cm
    arm.send(ArmCommand(0.0, here, True, 5.0))
    _wait(lambda: arm.state().gripper is GripperState.CLOSED, what="closed")
    assert emu.goal(8) == p2.rad_to_ticks(arm.options.gripper_closed_rad)
    arm.send(ArmCommand(0.0, here, False, 5.0))
    _wait(lambda: arm.state().gripper is GripperState.MOVING, what="moving")
    _wait(lambda: arm.state().gripper is GripperState.OPEN, what="open")
    assert abs(emu.ticks(8) - p2.rad_to_ticks(arm.options.gripper_open_rad)) <= 1


def test_an_arm_without_gripper(vport: VirtualSerialPort, emu: DynamixelEmulator) -> None:
    arm = DynamixelArm(_options(vport, gripper_id=None))
    arm.open()
    try:
        assert not arm.has_gripper and arm.state().gripper is GripperState.ABSENT
        assert arm.send(ArmCommand(0.0, Vec3(*HOME), True)).gripper_closed is None
    finally:
        arm.close()


# -- faults ------------------------------------------------------------------------------------------
def test_unplug_latches_a_stop_and_replug_holds_until_resume(
    vport: VirtualSerialPort, arm: DynamixelArm, emu: DynamixelEmulator
) -> None:
    arm.send(ArmCommand(0.0, Vec3(10.0, 35.0, 10.0), None, 10.0))
    time.sleep(0.2)
    vport.unplug()
    _wait(lambda: arm.status().health is DeviceHealth.DEGRADED, what="degraded")
    st = arm.status()
    assert "lost" in st.detail and "USB cable" in st.detail and "Resume" in st.detail
    assert arm.state().stopped
    assert arm.send(ArmCommand(0.0, Vec3(0.0, 30.0, 10.0))).max_speed_cm_s == 0.0
    with pytest.raises(DeviceError, match="link to the arm is down"):
        arm.resume()
    where = _true_xyz(emu)
    vport.replug()
    _wait(lambda: arm.status().health is DeviceHealth.OK, 5.0, "reconnected")
    st = arm.status()
    assert "Resume" in st.detail and st.extra["reconnects"] >= 1
    s = arm.state()
    assert s.stopped
    time.sleep(0.2)
    assert _true_xyz(emu).distance_to(where) < 0.3  # holds where it was
    arm.resume()
    target = Vec3(0.0, 30.0, 12.0)
    arm.send(ArmCommand(0.0, target, None, 20.0))
    _wait(lambda: arm.state().ee_xyz_cm.distance_to(target) < 0.5, 5.0, "moving after resume")


def test_a_servo_hardware_error_shows_in_status_and_latches(
    arm: DynamixelArm, emu: DynamixelEmulator
) -> None:
    arm.send(ArmCommand(0.0, Vec3(10.0, 35.0, 10.0), None, 10.0))
    time.sleep(0.1)
    emu.inject_hardware_error(6, HardwareError.OVERLOAD | HardwareError.OVERHEATING)
    _wait(lambda: arm.status().health is DeviceHealth.FAULT, what="fault")
    st = arm.status()
    assert "servo ID 6 (wrist_angle)" in st.detail
    assert "overload" in st.detail and "overheating" in st.detail and "reboot" in st.detail
    assert arm.state().stopped
    with pytest.raises(DeviceError, match="cannot resume while servo ID 6"):
        arm.resume()
    arm.reboot_faulted()
    assert arm.status().health is DeviceHealth.OK
    assert emu.torque(6)
    arm.resume()
    assert not arm.state().stopped


def test_corrupt_replies_are_counted_and_the_arm_carries_on(
    arm: DynamixelArm, emu: DynamixelEmulator
) -> None:
    emu.corrupt_next = 5
    emu.drop_next = 3
    target = Vec3(-4.0, 27.0, 16.0)
    arm.send(ArmCommand(0.0, target, None, 20.0))
    _wait(lambda: arm.state().ee_xyz_cm.distance_to(target) < 0.5, 5.0, "arrival")
    st = arm.status()
    assert st.health is DeviceHealth.OK
    assert st.extra["crc_errors"] >= 1 and st.extra["retries"] >= 1


def test_state_is_stamped_on_the_host_clock_never_from_the_future(arm: DynamixelArm) -> None:
    times = []
    for _ in range(30):
        s = arm.state()
        assert s.t_s <= time.monotonic()
        times.append(s.t_s)
    # Each state waits for fresh feedback, up to 2.5 control periods; on a starved machine
    # it may then repeat the last stamp, but time never runs backwards and the feedback flows.
    assert all(b >= a for a, b in zip(times, times[1:], strict=False))
    assert len(set(times)) > 1
    _wait(lambda: "clock_offset_s" in arm.status().extra, what="clock fit")
    assert math.isfinite(arm.status().extra["clock_drift_ppm"])


def test_close_is_safe_twice_and_reopens(arm: DynamixelArm) -> None:
    arm.close()
    arm.close()
    assert arm.status().health is DeviceHealth.DISCONNECTED
    arm.open()
    assert arm.status().health is DeviceHealth.OK
    assert arm.state().ee_xyz_cm.distance_to(HOME) < 0.5


def test_shadows_follow_their_masters_and_one_that_does_not_is_refused(
    vport: VirtualSerialPort, emu: DynamixelEmulator
) -> None:
    arm = DynamixelArm(_options(vport))
    arm.open()
    try:
        target = Vec3(5.0, 32.0, 12.0)
        arm.send(ArmCommand(0.0, target, None, 20.0))
        _wait(lambda: arm.state().ee_xyz_cm.distance_to(target) < 0.5, 5.0, "arrival")
        # The shadows (IDs 3, 5) took their masters' (2, 4) goals through their Secondary ID.
        assert emu.goal(3) == emu.goal(2) and emu.goal(5) == emu.goal(4)
        assert emu.torque(3) and emu.torque(5)
    finally:
        arm.close()
    emu.servos[5].put(XTable.SECONDARY_ID, 255)
    with pytest.raises(DeviceError, match=r"elbow shadow servo \(ID 5\) does not follow ID 4.*Secondary ID"):
        DynamixelArm(_options(vport)).open()


def _streamed_goals(emu: DynamixelEmulator) -> list[Vec3]:
    goals = []
    for _, pkt in emu.received:
        if pkt.instruction == Instruction.SYNC_WRITE:
            address, length = struct.unpack_from("<HH", pkt.params)
            if address != XTable.PROFILE_VELOCITY.address:
                continue  # the hold written at open (Goal Position alone)
            body = pkt.params[4:]
            ticks = {
                body[k]: XTable.GOAL_POSITION.decode(body, k + 5) for k in range(0, len(body), 1 + length)
            }
            goals.append(kin.forward(kin.WX250, tuple(p2.ticks_to_rad(ticks[i]) for i in (1, 2, 4, 6, 7))))
    return goals


def test_a_move_where_the_wrist_pitch_must_change_stays_within_the_speed_limit(
    vport: VirtualSerialPort,
) -> None:
    # Towards the table next to the base the preferred (level) pitch breaks the wrist's limit,
    # so the IK steepens the pitch on the way: the joints are walked over, never faster than the
    # end-point speed limit.
    emu = _emulator(vport, (0.0, 28.0, 3.0)).start()
    emu.record = True
    arm = DynamixelArm(_options(vport))
    arm.open()
    try:
        target = Vec3(0.0, 20.2, 1.2)
        speed = 20.0
        arm.send(ArmCommand(0.0, target, None, speed))
        _wait(lambda: arm.state().ee_xyz_cm.distance_to(target) < 0.5, 5.0, "arrival")
    finally:
        arm.close()
        emu.stop()
    goals = _streamed_goals(emu)
    steps = [b.distance_to(a) for a, b in zip(goals, goals[1:], strict=False)]
    assert max(steps) <= speed / arm.options.control_hz + 0.2  # + one tick of each joint


def test_from_interbotix_sleep_pose_to_home(vport: VirtualSerialPort) -> None:
    # Interbotix's wx250 sleep pose (folded on its rest): outside the reach volume, and with a
    # wrist pitch our IK would not choose; the arm walks its joints over and comes home.
    sleep = (0.0, -1.80, 1.55, 0.8, 0.0)
    emu = DynamixelEmulator(vport, wx250_servos(sleep, Options().gripper_open_rad)).start()
    emu.record = True
    arm = DynamixelArm(_options(vport))
    arm.open()
    try:
        assert not arm.reach_volume.contains(arm.state().ee_xyz_cm)
        home = arm.home_xyz_cm()
        arm.send(ArmCommand(0.0, home, None, 20.0))
        _wait(lambda: arm.state().ee_xyz_cm.distance_to(home) < 0.5, 5.0, "home")
    finally:
        arm.close()
        emu.stop()
    goals = _streamed_goals(emu)
    steps = [b.distance_to(a) for a, b in zip(goals, goals[1:], strict=False)]
    assert max(steps) <= 20.0 / arm.options.control_hz + 0.2
