"""Contract rig for ``natnet-head``: the NatNet head pose driver against the Motive emulator of
``tests/hardware/test_natnet_client.py`` on loopback UDP, streaming a tracked, turned head body
at 120 Hz."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager

from backend.clock import MonotonicClock
from hardware.natnet.head import Options, create
from tests.contract.rig import Rig
from tests.hardware.natnet_emulator import MotiveEmulator


@contextmanager
def rig() -> Iterator[Rig]:
    motive = MotiveEmulator(rate_hz=120.0)
    motive.body_id = 2
    half = math.radians(20.0) / 2  # turned 20 degrees about Motive's up axis
    motive.orientation_xyzw = (0.0, math.sin(half), 0.0, math.cos(half))
    device = create(
        Options(server_address="127.0.0.1", command_port=motive.port, rigid_body_id=2, eye_offset_cm=[0.0, -3.0, 8.0]),
        MonotonicClock(),
    )
    try:
        device.open()
        yield Rig(device, time.sleep, time.monotonic)
    finally:
        device.close()
        motive.close()
