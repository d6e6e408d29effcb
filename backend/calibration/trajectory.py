"""Continuous 3-D calibration trajectory and static validation points.

Paper 000, sec. II-c and Fig. 2: the robot's end point is moved along "a pre-defined
trajectory" of position commands (red dots) joined by continuous movement, and "the user
must look at the endpoint position of the gripper in a non-stopping fashion" (smooth
pursuit). The paper collects 500-1500 points per calibration (sec. III) inside a
40 cm x 30 cm x 20 cm work volume.

Here the position commands are a stratified, space-filling set: each *pass* puts one
waypoint in every cell of a 3 x 3 x 3 grid over the volume (so every pass visits every
depth layer and every corner region), ordered into a short tour; passes are appended
until the duration target is met. Consecutive waypoints are joined by minimum-jerk
(quintic) segments with zero velocity and acceleration at both ends, which is what a
position-controlled arm executes between set-points.

Speed: a minimum-jerk segment of length D and duration T peaks at 1.875 D / T at its
middle. Each segment's T is chosen so that this peak is ``peak_speed_cm_s`` (default
10 cm/s, about 13 deg/s at the 45 cm viewing distance of the default volume: well
inside the 20-30 deg/s where smooth pursuit keeps a gain near 1). With the default
110 s target a collector accepting at most one point per 100 ms (it accepts about 9
per second at 120 Hz) gets at most about 1000-1300 points, 500-1500 after blinks and
saccades are dropped, within the 150 s limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from backend.errors import CalibrationError
from backend.types import DEFAULT_WORK_VOLUME, Vec3, WorkVolume

FloatArray = NDArray[np.float64]

# Minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 peaks in velocity at
# tau = 1/2 with ds/dtau = 15/8.
MIN_JERK_PEAK_FACTOR = 1.875

MAX_CALIBRATION_DURATION_S = 150.0


class TrajectorySamples(NamedTuple):
    t_s: FloatArray  # (n,)
    xyz_cm: FloatArray  # (n, 3)


def _min_jerk(tau: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Position and velocity (per unit tau) of the minimum-jerk profile, tau in [0, 1]."""
    t2 = tau * tau
    s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    return s, ds


@dataclass(frozen=True, eq=False)
class CalibrationTrajectory:
    """Waypoints joined by minimum-jerk segments; ``position_at`` is a pure function of time.

    ``segment_durations_s[i]`` is the time from ``waypoints_cm[i]`` to ``waypoints_cm[i + 1]``;
    a segment between two equal waypoints is a hold (the arm keeps still).
    """

    waypoints_cm: FloatArray  # (k, 3)
    segment_durations_s: FloatArray  # (k - 1,)

    def __post_init__(self) -> None:
        w = np.asarray(self.waypoints_cm, dtype=np.float64)
        d = np.asarray(self.segment_durations_s, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 2:
            raise CalibrationError(f"a trajectory needs at least 2 waypoints of shape (k, 3), got {w.shape}")
        if d.shape != (w.shape[0] - 1,) or not np.all(d > 0):
            raise CalibrationError("segment_durations_s must hold k - 1 positive durations")
        w.setflags(write=False)
        d.setflags(write=False)
        starts = np.concatenate([[0.0], np.cumsum(d)])
        starts.setflags(write=False)
        object.__setattr__(self, "waypoints_cm", w)
        object.__setattr__(self, "segment_durations_s", d)
        object.__setattr__(self, "_starts_s", starts)

    @property
    def duration_s(self) -> float:
        return float(self._starts_s[-1])  # type: ignore[attr-defined]

    @property
    def segment_starts_s(self) -> FloatArray:
        return self._starts_s  # type: ignore[attr-defined]

    def _locate(self, t_s: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        starts = self.segment_starts_s
        t = np.clip(t_s, 0.0, self.duration_s)
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.segment_durations_s) - 1)
        tau = np.clip((t - starts[idx]) / self.segment_durations_s[idx], 0.0, 1.0)
        return idx, tau

    def positions_at(self, t_s: FloatArray) -> FloatArray:
        """Positions (n, 3) [cm] at times ``t_s`` [s]; held at the ends outside [0, duration]."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        idx, tau = self._locate(t)
        s, _ = _min_jerk(tau)
        a = self.waypoints_cm[idx]
        b = self.waypoints_cm[idx + 1]
        return a + (b - a) * s[:, None]

    def velocities_at(self, t_s: FloatArray) -> FloatArray:
        """Velocities (n, 3) [cm/s] at times ``t_s`` [s]; zero outside [0, duration]."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        idx, tau = self._locate(t)
        _, ds = _min_jerk(tau)
        a = self.waypoints_cm[idx]
        b = self.waypoints_cm[idx + 1]
        v = (b - a) * (ds / self.segment_durations_s[idx])[:, None]
        v[(t < 0.0) | (t > self.duration_s)] = 0.0
        return v

    def position_at(self, t_s: float) -> Vec3:
        p = self.positions_at(np.array([t_s]))[0]
        return Vec3(float(p[0]), float(p[1]), float(p[2]))

    def sample(self, dt_s: float) -> TrajectorySamples:
        """Positions every ``dt_s`` seconds from 0 to the end (inclusive)."""
        if dt_s <= 0:
            raise CalibrationError(f"dt_s must be positive, got {dt_s}")
        n = int(math.floor(self.duration_s / dt_s + 1e-9)) + 1
        t = (np.arange(n) * dt_s).astype(np.float64)
        return TrajectorySamples(t, self.positions_at(t))

    def peak_speed_cm_s(self) -> float:
        lengths = np.linalg.norm(np.diff(self.waypoints_cm, axis=0), axis=1)
        return float(np.max(MIN_JERK_PEAK_FACTOR * lengths / self.segment_durations_s))

    def path_length_cm(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.waypoints_cm, axis=0), axis=1)))


def min_jerk_durations_s(
    waypoints_cm: FloatArray, peak_speed_cm_s: float, min_segment_s: float = 0.5
) -> FloatArray:
    """Segment durations giving each minimum-jerk segment the peak speed ``peak_speed_cm_s``."""
    if peak_speed_cm_s <= 0:
        raise CalibrationError(f"peak_speed_cm_s must be positive, got {peak_speed_cm_s}")
    lengths = np.linalg.norm(np.diff(np.asarray(waypoints_cm, dtype=np.float64), axis=0), axis=1)
    return np.maximum(MIN_JERK_PEAK_FACTOR * lengths / peak_speed_cm_s, min_segment_s)


def _inset(volume: WorkVolume, margin_cm: float) -> tuple[FloatArray, FloatArray]:
    lo = np.array(volume.min_cm, dtype=np.float64) + margin_cm
    hi = np.array(volume.max_cm, dtype=np.float64) - margin_cm
    if np.any(hi <= lo):
        raise CalibrationError(f"margin {margin_cm} cm leaves nothing of the work volume {volume}")
    return lo, hi


def _stratified_pass(lo: FloatArray, hi: FloatArray, cells: int, rng: np.random.Generator) -> FloatArray:
    """One point in every cell of a cells^3 grid, uniformly placed in the cell's middle 80 %."""
    grid = np.stack(np.meshgrid(*[np.arange(cells)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    frac = (grid + 0.1 + 0.8 * rng.random(grid.shape)) / cells
    return lo + frac * (hi - lo)


def _tour(points: FloatArray, start: FloatArray) -> FloatArray:
    """Nearest-neighbour tour from ``start`` improved by 2-opt (shorter, no self-crossings)."""
    n = len(points)
    remaining = list(range(n))
    order: list[int] = []
    cur = start
    while remaining:
        d = np.linalg.norm(points[remaining] - cur, axis=1)
        j = remaining.pop(int(np.argmin(d)))
        order.append(j)
        cur = points[j]
    path = np.vstack([start[None, :], points[order]])
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            for k in range(i + 1, n):
                a, b = path[i - 1], path[i]
                c = path[k]
                d_next = path[k + 1] if k + 1 <= n else None
                old = np.linalg.norm(a - b) + (np.linalg.norm(c - d_next) if d_next is not None else 0.0)
                new = np.linalg.norm(a - c) + (np.linalg.norm(b - d_next) if d_next is not None else 0.0)
                if new + 1e-9 < old:
                    path[i : k + 1] = path[i : k + 1][::-1].copy()
                    improved = True
    return path[1:]


def calibration_trajectory(
    volume: WorkVolume = DEFAULT_WORK_VOLUME,
    rng: np.random.Generator | None = None,
    *,
    target_duration_s: float = 110.0,
    max_duration_s: float = MAX_CALIBRATION_DURATION_S,
    peak_speed_cm_s: float = 10.0,
    margin_cm: float = 2.0,
    cells_per_axis: int = 3,
    start_cm: tuple[float, float, float] | None = None,
) -> CalibrationTrajectory:
    """A continuous calibration trajectory through ``volume`` (see the module docstring).

    Starts at ``start_cm`` (default: the volume's centre), then runs stratified passes
    until ``target_duration_s`` is reached, never exceeding ``max_duration_s``.
    """
    if not 0 < target_duration_s <= max_duration_s:
        raise CalibrationError(f"target_duration_s must be in (0, {max_duration_s}], got {target_duration_s}")
    gen = rng if rng is not None else np.random.default_rng(0)
    lo, hi = _inset(volume, margin_cm)
    start = np.array(start_cm if start_cm is not None else volume.centre_cm, dtype=np.float64)
    waypoints = [start]
    total_s = 0.0
    while total_s < target_duration_s:
        tour = _tour(_stratified_pass(lo, hi, cells_per_axis, gen), waypoints[-1])
        for p in tour:
            seg_s = float(min_jerk_durations_s(np.vstack([waypoints[-1], p]), peak_speed_cm_s)[0])
            if total_s + seg_s > max_duration_s:
                break
            waypoints.append(p)
            total_s += seg_s
            if total_s >= target_duration_s:
                break
        else:
            continue
        break
    w = np.vstack(waypoints)
    return CalibrationTrajectory(w, min_jerk_durations_s(w, peak_speed_cm_s))


def distance_to_path_cm(
    trajectory: CalibrationTrajectory, points_cm: FloatArray, step_cm: float = 0.25
) -> FloatArray:
    """Shortest distance [cm] from each point to the trajectory's path (polyline of its segments)."""
    pts = np.atleast_2d(np.asarray(points_cm, dtype=np.float64))
    a = trajectory.waypoints_cm[:-1]
    b = trajectory.waypoints_cm[1:]
    ab = b - a
    len2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    # Segments are straight lines (the minimum-jerk profile only changes the timing).
    rel = pts[:, None, :] - a[None, :, :]
    u = np.clip(np.sum(rel * ab[None], axis=2) / len2[None], 0.0, 1.0)
    closest = a[None] + u[..., None] * ab[None]
    return np.min(np.linalg.norm(pts[:, None, :] - closest, axis=2), axis=1)


def validation_points(
    volume: WorkVolume,
    n: int,
    seed: int | np.random.Generator,
    *,
    trajectory: CalibrationTrajectory | None = None,
    min_distance_cm: float = 3.0,
    margin_cm: float = 3.0,
) -> FloatArray:
    """``n`` static points (n, 3) inside ``volume`` and at least ``min_distance_cm`` off the path.

    The points are spread by farthest-point sampling over candidates on a jittered grid,
    starting from the candidate farthest from the path, so they test the calibration
    between the trajectory's passes rather than on them. Without a trajectory the points
    are only spread over the volume.
    """
    if n < 0:
        raise CalibrationError(f"n must be >= 0, got {n}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    lo, hi = _inset(volume, margin_cm)
    cand = np.vstack([_stratified_pass(lo, hi, 5, rng), lo + rng.random((500, 3)) * (hi - lo)])
    if trajectory is not None:
        dist = distance_to_path_cm(trajectory, cand)
        keep = dist >= min_distance_cm
        cand, dist = cand[keep], dist[keep]
    else:
        dist = np.linalg.norm(cand - (lo + hi) / 2, axis=1)
    if len(cand) < n:
        raise CalibrationError(
            f"only {len(cand)} candidate points are {min_distance_cm} cm off the trajectory; "
            "lower min_distance_cm or use a sparser trajectory"
        )
    if n == 0:
        return np.zeros((0, 3))
    chosen = [int(np.argmax(dist))]
    dmin = np.linalg.norm(cand - cand[chosen[0]], axis=1)
    while len(chosen) < n:
        j = int(np.argmax(dmin))
        chosen.append(j)
        dmin = np.minimum(dmin, np.linalg.norm(cand - cand[j], axis=1))
    return cand[chosen]


@dataclass(frozen=True, slots=True)
class FixationWindow:
    """One static validation point and the time span [start_s, end_s] that is scored."""

    target_xyz_cm: Vec3
    start_s: float
    end_s: float


@dataclass(frozen=True, eq=False)
class ValidationPlan:
    """The arm's path through the validation points and the scored window of each."""

    trajectory: CalibrationTrajectory
    windows: tuple[FixationWindow, ...]


def validation_plan(
    points_cm: FloatArray,
    start_cm: tuple[float, float, float],
    *,
    hold_s: float = 2.0,
    settle_s: float = 0.5,
    peak_speed_cm_s: float = 10.0,
    t0_s: float = 0.0,
) -> ValidationPlan:
    """Move to each point (minimum jerk), hold it still for ``hold_s``; the first ``settle_s``
    after arrival are not scored (saccade to the new target and settling).

    The trajectory's own time starts at 0; the windows are on the clock ``t0_s + t``.
    """
    if not 0 <= settle_s < hold_s:
        raise CalibrationError(f"need 0 <= settle_s < hold_s, got {settle_s}, {hold_s}")
    pts = np.atleast_2d(np.asarray(points_cm, dtype=np.float64))
    waypoints = [np.asarray(start_cm, dtype=np.float64)]
    durations: list[float] = []
    windows: list[FixationWindow] = []
    t = t0_s
    for p in pts:
        move_s = float(min_jerk_durations_s(np.vstack([waypoints[-1], p]), peak_speed_cm_s)[0])
        waypoints.append(p)
        durations.append(move_s)
        t += move_s
        waypoints.append(p)
        durations.append(hold_s)
        windows.append(FixationWindow(Vec3(*map(float, p)), t + settle_s, t + hold_s))
        t += hold_s
    traj = CalibrationTrajectory(np.vstack(waypoints), np.array(durations))
    return ValidationPlan(traj, tuple(windows))
