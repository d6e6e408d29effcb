"""From per-sample labels to events: segments, fixation groups, dwell selection.

Paper 001 sec. II-A: "consecutive fixation points are clustered in fixation groups" and
collapsed into "a unique tuple x_c = (x, y) given by the centroid"; a group becomes a
target only "if maintained for a time-set as a duration threshold" (the dwell time).
The Midas-touch protection here (the issue's rule): a group counts as a command only
once it has lasted the dwell time *and* every one of its samples stayed within a radius
of its centroid, and it counts once.

``segments`` and ``fixation_groups`` work on whole recordings; ``DwellSelector`` is the
online form for control, fed the labels that ``StreamingDetector`` finalises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from backend.gaze.labels import EventLabel


@dataclass(frozen=True, slots=True)
class Segment:
    """A run of samples with one label. ``end_s`` is the time of the last sample plus one
    sample period, so durations add up; centroid over the run's valid samples."""

    label: EventLabel
    start_index: int
    end_index: int  # exclusive
    start_s: float
    end_s: float
    centroid: tuple[float, float]

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    @property
    def n_samples(self) -> int:
        return self.end_index - self.start_index


def segments(labels: ArrayLike, t_s: ArrayLike, x: ArrayLike, y: ArrayLike, rate_hz: float) -> list[Segment]:
    lab = np.asarray(labels)
    t = np.asarray(t_s, dtype=np.float64)
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    if not (len(lab) == len(t) == len(xa) == len(ya)):
        raise ValueError("labels, t, x and y must have one length")
    if len(lab) == 0:
        return []
    edges = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(lab)]])
    period = 1.0 / rate_hz
    out = []
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        with np.errstate(invalid="ignore"):
            cx = float(np.nanmean(xa[a:b])) if np.isfinite(xa[a:b]).any() else math.nan
            cy = float(np.nanmean(ya[a:b])) if np.isfinite(ya[a:b]).any() else math.nan
        out.append(Segment(EventLabel(int(lab[a])), a, b, float(t[a]), float(t[b - 1]) + period, (cx, cy)))
    return out


def fixation_groups(
    segs: list[Segment],
    *,
    merge_gap_ms: float = 75.0,
    merge_distance: float = 0.5,
    x: ArrayLike | None = None,
    y: ArrayLike | None = None,
) -> list[Segment]:
    """Fixation segments, with neighbours merged when the gap between them is at most
    ``merge_gap_ms`` and their centroids at most ``merge_distance`` apart (in the
    position's unit): a blink or a microsaccade inside one fixation does not split it
    (Komogortsev et al. 2010 merge within 75 ms and 0.5 deg). With x and y, a merged
    group's centroid is recomputed over its fixation samples."""
    fixations = [s for s in segs if s.label is EventLabel.FIXATION]
    groups: list[list[Segment]] = []
    for s in fixations:
        if groups:
            last = groups[-1][-1]
            gap_ms = (s.start_s - last.end_s) * 1e3
            head = _centroid(groups[-1])
            d = math.hypot(s.centroid[0] - head[0], s.centroid[1] - head[1])
            if gap_ms <= merge_gap_ms and d <= merge_distance:
                groups[-1].append(s)
                continue
        groups.append([s])
    out = []
    for g in groups:
        c = _centroid(g)
        if x is not None and y is not None:
            xa = np.asarray(x, dtype=np.float64)
            ya = np.asarray(y, dtype=np.float64)
            idx = np.concatenate([np.arange(s.start_index, s.end_index) for s in g])
            c = (float(np.nanmean(xa[idx])), float(np.nanmean(ya[idx])))
        out.append(
            Segment(EventLabel.FIXATION, g[0].start_index, g[-1].end_index, g[0].start_s, g[-1].end_s, c)
        )
    return out


def _centroid(group: list[Segment]) -> tuple[float, float]:
    w = np.array([s.n_samples for s in group], dtype=np.float64)
    cx = float(np.dot(w, [s.centroid[0] for s in group]) / w.sum())
    cy = float(np.dot(w, [s.centroid[1] for s in group]) / w.sum())
    return cx, cy


@dataclass(frozen=True, slots=True)
class DwellSelection:
    """A fixation group that counts as a command."""

    start_s: float
    end_s: float  # when it qualified
    centroid: tuple[float, float]
    spread: float  # largest distance of a sample from the centroid
    start_index: int
    end_index: int


class DwellSelector:
    """Online dwell selection with Midas-touch protection.

    Feed it every final (index, label) with that sample's time and position. A run of
    fixation samples becomes a selection once it spans ``dwell_s`` (samples x period)
    with every sample within ``radius`` of the run's centroid; one selection per run.
    A run that strays outside the radius restarts from the sample that strayed.
    """

    def __init__(self, rate_hz: float, dwell_s: float, radius: float) -> None:
        if not (rate_hz > 0 and dwell_s > 0 and radius > 0):
            raise ValueError("rate_hz, dwell_s and radius must be positive")
        self.period_s = 1.0 / rate_hz
        self.dwell_s = dwell_s
        self.radius = radius
        self._pts: list[tuple[int, float, float, float]] = []
        self._sx = 0.0
        self._sy = 0.0
        self._fired = False
        self._fired_at = (0.0, 0.0)

    def reset(self) -> None:
        self._pts.clear()
        self._sx = self._sy = 0.0
        self._fired = False

    @property
    def progress(self) -> float:
        if self._fired or not self._pts:
            return 0.0
        return min(1.0, len(self._pts) * self.period_s / self.dwell_s)

    def update(self, index: int, label: int, t_s: float, x: float, y: float) -> DwellSelection | None:
        if label != EventLabel.FIXATION or not (math.isfinite(x) and math.isfinite(y)):
            self.reset()
            return None
        if self._fired:
            # After the selection, the group lasts while the gaze stays within the radius
            # of the selected centroid; straying starts a new dwell (two fixations can
            # touch without a saccade between them, e.g. in I-DT).
            if math.hypot(x - self._fired_at[0], y - self._fired_at[1]) <= self.radius:
                return None
            self.reset()
        self._pts.append((index, t_s, x, y))
        self._sx += x
        self._sy += y
        n = len(self._pts)
        cx, cy = self._sx / n, self._sy / n
        spread = max(math.hypot(px - cx, py - cy) for _, _, px, py in self._pts)
        if spread > self.radius:
            # The gaze left the radius: a new dwell starts at the sample that strayed.
            self.reset()
            self._pts.append((index, t_s, x, y))
            self._sx, self._sy = x, y
            return None
        if n * self.period_s + 1e-9 < self.dwell_s:
            return None
        selection = DwellSelection(
            self._pts[0][1], t_s + self.period_s, (cx, cy), spread, self._pts[0][0], index + 1
        )
        self._fired = True
        self._fired_at = (cx, cy)
        self._pts.clear()
        return selection
