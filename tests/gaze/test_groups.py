"""Fixation groups (paper 001) and dwell selection with Midas-touch protection."""

from __future__ import annotations

import numpy as np
import pytest

from backend.gaze.detection import DetectorConfig, StreamingDetector, label_samples
from backend.gaze.groups import DwellSelector, fixation_groups, segments
from backend.gaze.labels import EventLabel
from tests.gaze.synthetic import Trace

F, S, B = int(EventLabel.FIXATION), int(EventLabel.SACCADE), int(EventLabel.BLINK)


def test_segments_cover_the_recording_with_centroids() -> None:
    labels = [F] * 5 + [S] * 2 + [F] * 3
    x = [0, 0, 0, 0, 0, 5, 8, 10, 10, 10]
    segs = segments(labels, np.arange(10) / 100.0, x, np.zeros(10), 100.0)
    assert [(s.label, s.start_index, s.end_index) for s in segs] == [
        (EventLabel.FIXATION, 0, 5),
        (EventLabel.SACCADE, 5, 7),
        (EventLabel.FIXATION, 7, 10),
    ]
    assert sum(s.duration_s for s in segs) == pytest.approx(0.1)
    assert segs[2].centroid == (10.0, 0.0)


def test_fixation_groups_merge_across_a_short_break_only_when_close() -> None:
    # Fixation, a 20 ms blink, fixation at the same place; then a far one after 30 ms.
    labels = [F] * 30 + [B] * 2 + [F] * 30 + [S] * 3 + [F] * 30
    x = np.r_[np.zeros(30), [np.nan] * 2, np.full(30, 0.2), [1, 2, 3], np.full(30, 5.0)]
    t = np.arange(len(labels)) / 100.0
    groups = fixation_groups(segments(labels, t, x, np.zeros_like(x), 100.0), x=x, y=np.zeros_like(x))
    assert len(groups) == 2
    assert (groups[0].start_index, groups[0].end_index) == (0, 62)
    assert groups[0].centroid[0] == pytest.approx(0.1)
    assert groups[1].centroid == (5.0, 0.0)
    # Far apart or long apart: no merge.
    assert len(fixation_groups(segments(labels, t, x, np.zeros_like(x), 100.0), merge_distance=0.1)) == 3
    assert len(fixation_groups(segments(labels, t, x, np.zeros_like(x), 100.0), merge_gap_ms=10)) == 3


def test_dwell_selector_fires_once_per_dwell_and_restarts_when_the_gaze_strays() -> None:
    sel = DwellSelector(rate_hz=100.0, dwell_s=0.25, radius=1.0)
    fired = [i for i in range(100) if sel.update(i, F, i / 100.0, 0.1 * np.sin(i), 0.0)]
    assert fired == [24]  # 25 samples = 250 ms, once, although the fixation goes on
    # The gaze moves 3 units away inside the same fixation run: a new dwell, a new command.
    fired = [i for i in range(100, 160) if sel.update(i, F, i / 100.0, 3.0, 0.0)]
    assert fired == [124]
    # Slow creep inside a run: every sample must stay within the radius of the centroid.
    sel = DwellSelector(rate_hz=100.0, dwell_s=0.25, radius=1.0)
    assert not any(sel.update(i, F, i / 100.0, 0.2 * i, 0.0) for i in range(60))
    # A non-fixation sample resets it.
    sel = DwellSelector(rate_hz=100.0, dwell_s=0.25, radius=1.0)
    hits = [i for i in range(60) if sel.update(i, S if i == 20 else F, i / 100.0, 0.0, 0.0)]
    assert hits == [45]
    with pytest.raises(ValueError):
        DwellSelector(100.0, 0.0, 1.0)


def test_selector_on_streaming_labels_picks_the_long_fixations_only() -> None:
    tr = Trace(500.0).fixation(0.6).saccade(6, 0).fixation(0.15).saccade(6, 0).fixation(0.6)
    config = DetectorConfig("best", 500.0)
    det = StreamingDetector(config)
    sel = DwellSelector(500.0, 0.3, 0.8)
    chosen = []
    for i in range(len(tr.t)):
        for j, label in det.push(tr.t[i], tr.x[i], tr.y[i], True):
            c = sel.update(j, label, tr.t[j], tr.x[j], tr.y[j])
            if c is not None:
                chosen.append(c)
    for j, label in det.finish():
        c = sel.update(j, label, tr.t[j], tr.x[j], tr.y[j])
        if c is not None:
            chosen.append(c)
    assert [round(c.centroid[0]) for c in chosen] == [0, 12]
    offline = label_samples(config, tr.t, tr.x, tr.y, tr.valid)
    assert np.mean(offline[tr.truth == EventLabel.FIXATION] == EventLabel.FIXATION) > 0.9
