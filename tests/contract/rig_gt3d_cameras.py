"""Contract rig for ``gt3d-cameras``: the two eye cameras playing synthetic eye videos (one per
eye, MJPG .avi written with ``cv2.VideoWriter``) through real ``cv2.VideoCapture``s, in step,
paced to 60 fps and looping, with the pupil detector on every frame, on the wall clock."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from backend.clock import MonotonicClock
from hardware import catalogue
from tests.contract.rig import Rig
from tests.hardware.video_files import eye_video

FPS = 60.0


@contextmanager
def rig() -> Iterator[Rig]:
    with tempfile.TemporaryDirectory(prefix="vergence-gt3d-") as tmp:
        left = eye_video(Path(tmp) / "left.avi", 24, FPS, seed=21)
        right = eye_video(Path(tmp) / "right.avi", 24, FPS, seed=22)
        options = {"left_source": str(left), "right_source": str(right), "fps": FPS, "loop_files": True}
        device = catalogue.create_device(catalogue.spec("gt3d-cameras"), options, MonotonicClock())
        device.open()
        try:
            yield Rig(device, time.sleep, time.monotonic, rate_tolerance=0.10)
        finally:
            device.close()
