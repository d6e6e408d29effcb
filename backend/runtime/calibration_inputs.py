"""What a calibration about to start has to work with, and whether the head is still enough for it.

Shown by the calibration wizard before Start (``GET /api/v1/calibration/inputs``): the share of
recent frames with a glint per eye, the head pose source and its measured rate, and the head's
motion over the last seconds against what the chosen inputs tolerate.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from backend.calibration.model import HEAD_SPAN_TO_LEARN_CM
from backend.runtime.head_pose import HeadMotion, HeadPoseBuffer
from backend.types import BinocularSample

InputMode = Literal["pupil", "pupil+cr", "head_pose"]

# How far the head may move [mm, deg] while calibrating on each kind of input, before the error
# it causes outgrows the calibration's own (about 1 cm at arm's length). Eye cameras fixed in the
# room read a head shift as an eye rotation: on pupils alone 0.1 mm of head shift reads as
# ~0.5 deg of gaze (the pupil lies ~10 mm from the eye's rotation centre), so only a chin rest's
# stillness is tolerated. A glint moves with the head but hardly with the eye's rotation, so
# pupil minus glint takes out shifts of millimetres (until the glint leaves the cornea's cap).
# A head pose from motion capture takes out centimetres (until the pupils leave the cameras'
# view). Rotation: the eyes sit 3.15 cm either side of the head point, so 1 deg of head
# rotation moves each eye by ~0.55 mm; the limits are those translations' equivalents.
HEAD_MOTION_TOLERANCE: dict[InputMode, tuple[float, float]] = {
    "pupil": (0.5, 1.0),
    "pupil+cr": (5.0, 10.0),
    "head_pose": (30.0, 20.0),
}
INPUT_LABEL: dict[InputMode, str] = {
    "pupil": "pupils alone",
    "pupil+cr": "pupils with glints",
    "head_pose": "pupils with the head pose",
}
# "auto" takes glints where at least this share of the frames have them (backend.calibration.model).
AUTO_GLINT_SHARE = 0.5
# The window the wizard looks back over [s].
WINDOW_S = 3.0


class GlintMeter:
    """Per eye, the recent frames with a pupil and whether each had a glint; thread-safe (the gaze
    loop writes, the console reads)."""

    def __init__(self, horizon_s: float = WINDOW_S) -> None:
        self.horizon_s = horizon_s
        self._lock = threading.Lock()
        self._frames: deque[tuple[float, bool, bool, bool, bool]] = deque()

    def add(self, samples: Iterable[BinocularSample]) -> None:
        with self._lock:
            for s in samples:
                self._frames.append((s.t_s, s.left.valid, s.left.has_cr, s.right.valid, s.right.has_cr))
            if self._frames:
                oldest = self._frames[-1][0] - self.horizon_s
                while self._frames[0][0] < oldest:
                    self._frames.popleft()

    def shares(self, now_s: float, window_s: float = WINDOW_S) -> tuple[int, float, float]:
        """Frames in the window, and per eye the share of its frames with a pupil that had a glint
        (NaN for an eye never seen)."""
        with self._lock:
            frames = [f for f in self._frames if f[0] >= now_s - window_s]
        out = []
        for valid_i, cr_i in ((1, 2), (3, 4)):
            seen = [f for f in frames if f[valid_i]]
            out.append(sum(1 for f in seen if f[cr_i]) / len(seen) if seen else math.nan)
        return len(frames), out[0], out[1]


@dataclass(frozen=True)
class CalibrationInputs:
    frames: int  # gaze frames in the window
    glint_share_left: float  # NaN where the eye was not seen
    glint_share_right: float
    head_pose_source: str | None  # its name; None without one
    head_pose_rate_hz: float
    motion: HeadMotion | None  # None without head poses to measure it
    mode: InputMode
    tolerance_mm: float
    tolerance_deg: float
    warning: str  # what to do before starting; "" when nothing is wrong
    note: str = ""  # how the inputs will be chosen or used; "" when there is nothing to say

    @property
    def mode_label(self) -> str:
        return INPUT_LABEL[self.mode]


def assess(
    *,
    now_s: float,
    inputs_setting: str,
    glints: GlintMeter,
    head_poses: HeadPoseBuffer,
    head_pose_name: str | None,
    window_s: float = WINDOW_S,
) -> CalibrationInputs:
    """The inputs the calibration will have, and a warning when the head moves more than they
    tolerate. ``inputs_setting``: ``settings.calibration.inputs``: "auto" (the head pose where a
    source delivers one, else glints where both eyes have them in at least half the frames),
    "pupil", "pupil+cr", or any setting naming "head" (the head pose)."""
    frames, left, right = glints.shares(now_s, window_s)
    rate = head_poses.rate_hz(now_s) if head_pose_name is not None else 0.0
    motion = head_poses.motion(now_s, window_s) if head_pose_name is not None else None
    with_glints = inputs_setting == "pupil+cr" or (
        inputs_setting == "auto"
        and all(math.isfinite(v) and v >= AUTO_GLINT_SHARE for v in (left, right))
    )
    # "auto" takes the head pose only where the head moves enough to learn its geometry from
    # (backend.calibration.model.HEAD_SPAN_TO_LEARN_CM); the recent motion is the best guess.
    auto_head = inputs_setting == "auto" and head_pose_name is not None and rate > 0
    learnable = motion is not None and motion.translation_mm >= 10.0 * HEAD_SPAN_TO_LEARN_CM
    mode: InputMode
    if "head" in inputs_setting or (auto_head and learnable):
        mode = "head_pose"
    else:
        mode = "pupil+cr" if with_glints else "pupil"
    if mode == "head_pose":
        note = (
            "Ask the participant to move their head a little (a few cm, a few degrees) now and then while "
            "following the path: the calibration learns the head's geometry from that movement."
        )
    elif auto_head:
        note = (
            f"The calibration uses the head pose if the head moves at least {10.0 * HEAD_SPAN_TO_LEARN_CM:.0f} mm "
            f"while the participant follows the path; a head held still is calibrated on {INPUT_LABEL[mode]}."
        )
    else:
        note = ""
    tol_mm, tol_deg = HEAD_MOTION_TOLERANCE[mode]
    warning = ""
    if frames == 0:
        warning = "No gaze frames in the last seconds: check the eye cameras on the Devices page before starting."
    elif motion is not None and (motion.translation_mm > tol_mm or motion.rotation_deg > tol_deg):
        what = (
            "ask the participant to keep still"
            if mode == "head_pose"
            else "ask the participant to rest their head on the chin rest and keep still, or choose a mode with "
            "head pose (connect a head pose source on the Devices page)"
        )
        warning = (
            f"The head moved {motion.translation_mm:.1f} mm and {motion.rotation_deg:.1f}° in the last "
            f"{window_s:.0f} s; calibrating on {INPUT_LABEL[mode]} tolerates {tol_mm:g} mm and {tol_deg:g}°. "
            f"Before starting, {what}."
        )
    return CalibrationInputs(
        frames=frames,
        glint_share_left=left,
        glint_share_right=right,
        head_pose_source=head_pose_name,
        head_pose_rate_hz=rate,
        motion=motion,
        mode=mode,
        tolerance_mm=tol_mm,
        tolerance_deg=tol_deg,
        warning=warning,
        note=note,
    )
