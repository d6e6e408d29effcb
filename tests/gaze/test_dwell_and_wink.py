from __future__ import annotations

import math

import numpy as np
import pytest

from backend.gaze.binocular import BinocularDwellDetector
from backend.gaze.events import Blink, Fixation, Wink
from backend.gaze.wink import WinkDetector
from backend.types import BinocularSample, PupilObs

RATE_HZ = 120.0


def _sample(
    t: float, lx: float, ly: float, rx: float, ry: float, left: bool = True, right: bool = True
) -> BinocularSample:
    lo = PupilObs(lx, ly, True) if left else PupilObs.lost()
    ro = PupilObs(rx, ry, True) if right else PupilObs.lost()
    return BinocularSample(t, lo, ro)


def _run(detector, samples):  # type: ignore[no-untyped-def]
    return [e for s in samples if (e := detector.update(s)) is not None]


def test_a_still_gaze_fires_once_after_the_dwell_time() -> None:
    rng = np.random.default_rng(1)
    samples = [
        _sample(i / RATE_HZ, *(100 + rng.normal(0, 1.0, 4)))  # 1 px jitter, well under 15 px
        for i in range(int(2.0 * RATE_HZ))
    ]
    events = _run(BinocularDwellDetector(RATE_HZ, 15.0, 0.25), samples)
    assert len(events) == 1, "a long stare must be one command, not many"
    fix = events[0]
    assert isinstance(fix, Fixation)
    assert 0.25 <= fix.duration_s < 0.25 + 2 / RATE_HZ
    assert fix.left_px[0] == pytest.approx(100, abs=1.0)


def test_scanning_gaze_never_fires() -> None:
    # Saccades every 150 ms between far-apart points: no dwell reaches 250 ms.
    samples = []
    for i in range(int(3.0 * RATE_HZ)):
        t = i / RATE_HZ
        k = int(t / 0.15)
        x = 60.0 + 40.0 * (k % 4)
        samples.append(_sample(t, x, 100, x - 10, 100))
    assert _run(BinocularDwellDetector(RATE_HZ, 15.0, 0.25), samples) == []


def test_a_new_fixation_after_a_saccade_fires_again() -> None:
    samples = [_sample(i / RATE_HZ, 100, 100, 90, 100) for i in range(60)]
    samples += [_sample((60 + i) / RATE_HZ, 160, 120, 150, 120) for i in range(60)]
    events = _run(BinocularDwellDetector(RATE_HZ, 15.0, 0.25), samples)
    assert len(events) == 2
    assert events[1].left_px == pytest.approx((160, 120))


def test_a_blink_breaks_the_dwell() -> None:
    samples = [_sample(i / RATE_HZ, 100, 100, 90, 100) for i in range(20)]  # 160 ms
    samples += [_sample((20 + i) / RATE_HZ, 0, 0, 0, 0, left=False, right=False) for i in range(10)]
    samples += [_sample((30 + i) / RATE_HZ, 100, 100, 90, 100) for i in range(20)]  # 160 ms again
    assert _run(BinocularDwellDetector(RATE_HZ, 15.0, 0.25), samples) == []


def _eye_stream(
    closed_left: tuple[float, float] | None, closed_right: tuple[float, float] | None, n: int = 240
):
    out = []
    for i in range(n):
        t = i / RATE_HZ
        left = not (closed_left and closed_left[0] <= t < closed_left[1])
        right = not (closed_right and closed_right[0] <= t < closed_right[1])
        out.append(_sample(t, 100, 100, 90, 100, left, right))
    return out


@pytest.mark.parametrize("eye", ["left", "right"])
def test_a_wink_of_one_eye_is_reported_with_its_eye(eye: str) -> None:
    span = (0.5, 0.9)
    stream = _eye_stream(span if eye == "left" else None, span if eye == "right" else None)
    events = _run(WinkDetector(0.2, 0.8), stream)
    assert len(events) == 1 and isinstance(events[0], Wink)
    assert events[0].eye == eye
    assert events[0].duration_s == pytest.approx(0.4, abs=1.5 / RATE_HZ)


def test_both_eyes_closed_is_a_blink_not_a_wink() -> None:
    events = _run(WinkDetector(0.2, 0.8), _eye_stream((0.5, 0.8), (0.5, 0.8)))
    assert [type(e) for e in events] == [Blink]


def test_a_wink_that_is_too_short_or_too_long_is_ignored() -> None:
    assert _run(WinkDetector(0.2, 0.8), _eye_stream((0.5, 0.6), None)) == []
    assert _run(WinkDetector(0.2, 0.8), _eye_stream((0.2, 1.5), None, n=300)) == []


def test_a_wink_survives_a_dropped_frame_of_the_open_eye() -> None:
    stream = _eye_stream((0.5, 0.9), None)
    i = int(0.7 * RATE_HZ)
    s = stream[i]
    stream[i] = BinocularSample(s.t_s, s.left, PupilObs.lost())  # one lost frame of the open eye
    events = _run(WinkDetector(0.2, 0.8), stream)
    assert len(events) == 1 and isinstance(events[0], Wink) and events[0].eye == "left"


def test_a_blink_during_a_wink_spoils_it() -> None:
    events = _run(WinkDetector(0.2, 0.8), _eye_stream((0.5, 0.9), (0.6, 0.75)))
    assert not any(isinstance(e, Wink) for e in events)


def test_a_collapsed_pupil_counts_as_a_closed_eye() -> None:
    """A lid far down leaves a sliver the detector still fits: the diameter tells."""

    def obs(d: float) -> PupilObs:
        return PupilObs(100.0, 100.0, True, 1.0, d)

    stream = []
    for i in range(240):
        t = i / RATE_HZ
        # Left pupil 40 px, slowly varying; from 0.5 s to 0.9 s only an 8 px sliver is found.
        left = obs(8.0) if 0.5 <= t < 0.9 else obs(40.0 + 2.0 * np.sin(t))
        stream.append(BinocularSample(t, left, obs(38.0)))
    events = _run(WinkDetector(0.2, 0.8), stream)
    assert len(events) == 1 and isinstance(events[0], Wink) and events[0].eye == "left"
    # Both slivers at once: a blink.
    both = [BinocularSample(s.t_s, s.left, obs(8.0) if 0.5 <= s.t_s < 0.9 else s.right) for s in stream]
    assert [type(e) for e in _run(WinkDetector(0.2, 0.8), both)] == [Blink]
    # Trackers without diameters (NaN) fall back to validity alone.
    assert (
        _run(WinkDetector(0.2, 0.8), [BinocularSample(s.t_s, obs(math.nan), obs(math.nan)) for s in stream])
        == []
    )
