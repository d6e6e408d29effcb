"""Recent head poses, and their pairing with gaze frames (issue 14).

Eye cameras fixed in the room cannot tell a head movement from an eye rotation; the head pose
source says which it was. The system keeps the last few seconds of head poses here (the gaze
loop fills it before it polls the gaze source), gives every gaze frame the newest valid pose at
or before it (``pair``), and measures the stream's rate and the head's recent motion for the
console (``rate_hz``, ``motion``).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from backend.types import HeadPoseSample

# A gaze frame takes a head pose at most this much older than itself; beyond it the head may
# have moved (a voluntary head movement reaches 10-20 cm/s), so the frame gets a lost pose.
MAX_PAIR_AGE_S = 0.1
# How much history is kept [s]: the longest window a caller measures over, with a margin.
HORIZON_S = 5.0
# The motion measure averages the poses of a window in this many blocks before comparing them.
MOTION_BLOCKS = 15


@dataclass(frozen=True)
class HeadMotion:
    """How far the head moved over a window: the largest distance between any two of its
    positions [mm] and the largest rotation between any two of its orientations [deg]."""

    window_s: float
    samples: int  # valid poses in the window
    translation_mm: float
    rotation_deg: float


def quat_angle_deg(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """The rotation angle between two unit quaternions (wxyz) [deg]."""
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


def _finite(p: HeadPoseSample) -> bool:
    return p.valid and all(math.isfinite(v) for v in (*p.position_cm, *p.orientation_wxyz))


class HeadPoseBuffer:
    """The last ``horizon_s`` of head poses, oldest first; thread-safe (the gaze loop writes,
    the console and the 3-D view read)."""

    def __init__(self, horizon_s: float = HORIZON_S, max_pair_age_s: float = MAX_PAIR_AGE_S) -> None:
        self.horizon_s = horizon_s
        self.max_pair_age_s = max_pair_age_s
        self._lock = threading.Lock()
        self._poses: deque[HeadPoseSample] = deque()
        self.count = 0  # every pose ever added

    def add(self, poses: Iterable[HeadPoseSample]) -> None:
        with self._lock:
            for p in poses:
                if self._poses and p.t_s <= self._poses[-1].t_s:
                    continue  # out of order or repeated: the pairing relies on time order
                self._poses.append(p)
                self.count += 1
            if self._poses:
                oldest = self._poses[-1].t_s - self.horizon_s
                while self._poses[0].t_s < oldest:
                    self._poses.popleft()

    def clear(self) -> None:
        with self._lock:
            self._poses.clear()

    def latest(self) -> HeadPoseSample | None:
        """The newest pose, valid or not (None before the first)."""
        with self._lock:
            return self._poses[-1] if self._poses else None

    def latest_valid(self) -> HeadPoseSample | None:
        with self._lock:
            for p in reversed(self._poses):
                if _finite(p):
                    return p
        return None

    def pair(self, t_s: float) -> HeadPoseSample:
        """The newest valid pose at or before ``t_s`` and no older than ``max_pair_age_s``;
        ``HeadPoseSample.lost(t_s)`` when there is none."""
        oldest = t_s - self.max_pair_age_s
        with self._lock:
            for p in reversed(self._poses):
                if p.t_s < oldest - 1e-12:
                    break
                if p.t_s <= t_s + 1e-12 and _finite(p):
                    return p
        return HeadPoseSample.lost(t_s)

    def window(self, now_s: float, window_s: float) -> list[HeadPoseSample]:
        with self._lock:
            return [p for p in self._poses if now_s - window_s <= p.t_s <= now_s + 1e-12]

    def rate_hz(self, now_s: float, window_s: float = 2.0) -> float:
        """Poses per second over the last ``window_s`` (0 when none arrived in it)."""
        poses = self.window(now_s, window_s)
        if len(poses) < 2:
            return 0.0
        span = poses[-1].t_s - poses[0].t_s
        return (len(poses) - 1) / span if span > 0 else 0.0

    def motion(self, now_s: float, window_s: float = 3.0) -> HeadMotion | None:
        """How far the head moved over the last ``window_s``; None with fewer than 2 valid poses.

        The poses are averaged in blocks of ``window_s / MOTION_BLOCKS`` first, so that the
        source's own noise (tenths of a mm per pose) does not read as motion; the ranges are the
        largest distance and rotation between any two blocks."""
        poses = [p for p in self.window(now_s, window_s) if _finite(p)]
        if len(poses) < 2:
            return None
        t = np.array([p.t_s for p in poses])
        xyz = np.array([p.position_cm for p in poses], dtype=float)
        q = np.array([p.orientation_wxyz for p in poses], dtype=float)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        q[(q @ q[-1]) < 0] *= -1.0  # one hemisphere: q and -q are the same rotation
        block = np.minimum(((t - (now_s - window_s)) / window_s * MOTION_BLOCKS).astype(int), MOTION_BLOCKS - 1)
        means_xyz, means_q = [], []
        for b in np.unique(block):
            sel = block == b
            means_xyz.append(xyz[sel].mean(axis=0))
            m = q[sel].mean(axis=0)
            means_q.append(m / np.linalg.norm(m))
        if len(means_xyz) < 2:  # every pose in one block: compare them directly
            means_xyz, means_q = list(xyz), list(q)
        bx, bq = np.array(means_xyz), np.array(means_q)
        d = np.linalg.norm(bx[:, None, :] - bx[None, :, :], axis=2)
        dots = np.clip(np.abs(bq @ bq.T), 0.0, 1.0)
        return HeadMotion(
            window_s=window_s,
            samples=len(poses),
            translation_mm=float(d.max()) * 10.0,
            rotation_deg=float(np.degrees(2.0 * np.arccos(dots.min()))),
        )
