"""What a contract test gets: an opened device and a way to let its time pass."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Rig:
    device: Any
    advance: Callable[[float], None] = field(default=time.sleep)  # let dt seconds of device time pass
    now: Callable[[], float] = field(default=time.monotonic)
    # How close a source's sample count must come to its nominal rate over one second. A device
    # that does real work per frame on the wall clock (decoding, pupil detection) may lose a few
    # frames while the machine is busy; a wrong rate is still off by far more.
    rate_tolerance: float = 0.05
