"""Scores of per-sample event labels against human coders, sample- and event-level.

Sample level, as ``benchmarks.lund`` (Andersson et al. 2017): per event type a binary
vector per sample, the recordings pooled, only the ``scored`` samples, and ONE Cohen's
kappa of the algorithm against every coder at once (rater 1 = the algorithm's vector
repeated once per coder, rater 2 = the coders' vectors concatenated).

Event level, after Hooge, Niehorster, Nystrom, Andersson & Hessels (2018), "Is human
classification by experienced untrained observers a gold standard in fixation
detection?", Behav Res 50:1864, and Startsev et al. (2019): an event is a run of samples
of one type; an algorithm event and a coder event of that type match when their
intersection over union (in samples) is >= 0.5, one to one (greedy, highest IoU first).
Per coder: TP matched pairs, FP unmatched algorithm events, FN unmatched coder events;
F1 = 2 TP / (2 TP + FP + FN), counts summed over the recordings and coders. Onset and
offset errors are algorithm minus coder, in ms, over the matched pairs (onset: the first
sample's time; offset: the last sample's).

Grouped folds: ``grouped_folds`` gives one held-out fold per group (participant, or
recording where each participant has one); ``run_folds`` fits a detector on the other
folds and labels the held-out one, so a tuned detector and the shipped one (whose fit
ignores its training data) are scored the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from benchmarks.events_dev import EventRecording
from benchmarks.lund import cohen_kappa

IOU_MIN = 0.5
Labeller = Callable[[EventRecording], NDArray[np.int8]]
Fitter = Callable[[Sequence[EventRecording]], Labeller]


def kappa_vs_coders(alg: NDArray[np.int8], coders: Sequence[NDArray[np.int8]], code: int) -> float:
    """One Cohen's kappa of ``alg`` against every coder at once for one event type
    (``benchmarks.lund.kappa_vs_coders`` for any number of coders)."""
    a = np.asarray(alg) == code
    return cohen_kappa(np.tile(a, len(coders)), np.concatenate([np.asarray(c) == code for c in coders]))


def pooled_kappa(recordings: Sequence[EventRecording], labels: Sequence[NDArray[np.int8]], code: int) -> float:
    """Kappa against all coders for one type over the recordings pooled (``scored`` samples).
    Every recording of one call must have the same coders."""
    names = list(recordings[0].coders)
    alg = np.concatenate([lab[r.scored] for r, lab in zip(recordings, labels, strict=True)])
    coders = [np.concatenate([r.coders[c][r.scored] for r in recordings]) for c in names]
    return kappa_vs_coders(alg, coders, code)


def coder_kappa(recordings: Sequence[EventRecording], code: int) -> float:
    """The first coder against the second (plain kappa), NaN with one coder."""
    names = list(recordings[0].coders)
    if len(names) < 2:
        return math.nan
    a = np.concatenate([r.coders[names[0]][r.scored] for r in recordings]) == code
    b = np.concatenate([r.coders[names[1]][r.scored] for r in recordings]) == code
    return cohen_kappa(a, b)


def events_of(labels: NDArray[np.int8], code: int, mask: NDArray[np.bool_] | None = None) -> NDArray[np.int64]:
    """(start, end) sample indices, end exclusive, of each run of ``code`` (n, 2). With a
    mask, samples outside it count as not ``code``."""
    hit = np.asarray(labels) == code
    if mask is not None:
        hit = hit & mask
    d = np.diff(np.concatenate([[0], hit.astype(np.int8), [0]]))
    return np.stack([np.flatnonzero(d == 1), np.flatnonzero(d == -1)], axis=1).astype(np.int64)


def match_events(alg: NDArray[np.int64], ref: NDArray[np.int64], iou_min: float = IOU_MIN) -> list[tuple[int, int]]:
    """One-to-one pairs (algorithm index, coder index) with IoU >= ``iou_min``, the
    highest IoU first."""
    cands: list[tuple[float, int, int]] = []
    j0 = 0
    for i, (s, e) in enumerate(alg.tolist()):
        while j0 < len(ref) and ref[j0, 1] <= s:
            j0 += 1
        j = j0
        while j < len(ref) and ref[j, 0] < e:
            rs, re_ = int(ref[j, 0]), int(ref[j, 1])
            inter = min(e, re_) - max(s, rs)
            union = max(e, re_) - min(s, rs)
            if inter > 0 and inter / union >= iou_min:
                cands.append((inter / union, i, j))
            j += 1
    cands.sort(key=lambda c: -c[0])
    used_a: set[int] = set()
    used_r: set[int] = set()
    pairs = []
    for _, i, j in cands:
        if i not in used_a and j not in used_r:
            used_a.add(i)
            used_r.add(j)
            pairs.append((i, j))
    return pairs


@dataclass
class EventCounts:
    """Event-level tallies for one type, summed over recordings and coders."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    onset_ms: list[float] = field(default_factory=list)
    offset_ms: list[float] = field(default_factory=list)

    def add(self, other: EventCounts) -> None:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        self.onset_ms.extend(other.onset_ms)
        self.offset_ms.extend(other.offset_ms)

    @property
    def f1(self) -> float:
        d = 2 * self.tp + self.fp + self.fn
        return 2 * self.tp / d if d else math.nan

    @property
    def onset_median_abs_ms(self) -> float:
        return float(np.median(np.abs(self.onset_ms))) if self.onset_ms else math.nan

    @property
    def offset_median_abs_ms(self) -> float:
        return float(np.median(np.abs(self.offset_ms))) if self.offset_ms else math.nan


def event_counts(rec: EventRecording, labels: NDArray[np.int8], code: int) -> EventCounts:
    """Event-level tallies of one recording against each of its coders (``scored`` only)."""
    out = EventCounts()
    alg = events_of(labels, code, rec.scored)
    for ref_labels in rec.coders.values():
        ref = events_of(ref_labels, code, rec.scored)
        pairs = match_events(alg, ref)
        out.tp += len(pairs)
        out.fp += len(alg) - len(pairs)
        out.fn += len(ref) - len(pairs)
        for i, j in pairs:
            out.onset_ms.append(1e3 * float(rec.t_s[alg[i, 0]] - rec.t_s[ref[j, 0]]))
            out.offset_ms.append(1e3 * float(rec.t_s[alg[i, 1] - 1] - rec.t_s[ref[j, 1] - 1]))
    return out


def grouped_folds(recordings: Sequence[EventRecording]) -> list[tuple[str, list[int]]]:
    """One fold per group (participant), in order of first appearance: (group, indices)."""
    folds: dict[str, list[int]] = {}
    for i, r in enumerate(recordings):
        folds.setdefault(r.group, []).append(i)
    return list(folds.items())


@dataclass
class FoldScores:
    """Held-out scores of one detector on one dataset, per event type."""

    kappa_folds: dict[int, list[float]]  # one pooled kappa per held-out fold
    kappa_all: dict[int, float]  # every held-out fold pooled
    events: dict[int, EventCounts]


def run_folds(recordings: Sequence[EventRecording], fit: Fitter, codes: Sequence[int]) -> FoldScores:
    """Leave one group out: fit on the others, label the held-out group's recordings,
    score them (kappa pooled over the fold, and event tallies)."""
    labels: list[NDArray[np.int8] | None] = [None] * len(recordings)
    kf: dict[int, list[float]] = {c: [] for c in codes}
    for _, test in grouped_folds(recordings):
        train = [r for i, r in enumerate(recordings) if i not in set(test)]
        labeller = fit(train)
        held = [recordings[i] for i in test]
        out = [labeller(r) for r in held]
        for i, lab in zip(test, out, strict=True):
            labels[i] = lab
        for c in codes:
            kf[c].append(pooled_kappa(held, out, c))
    done = [lab for lab in labels if lab is not None]
    ev: dict[int, EventCounts] = {c: EventCounts() for c in codes}
    for r, lab in zip(recordings, done, strict=True):
        for c in codes:
            ev[c].add(event_counts(r, lab, c))
    return FoldScores(kf, {c: pooled_kappa(recordings, done, c) for c in codes}, ev)
