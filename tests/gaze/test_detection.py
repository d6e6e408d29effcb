"""Event detectors: offline == online, labels where the events are, units, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.errors import InputDataError
from backend.gaze import kernels as K
from backend.gaze.detection import (
    METHODS,
    BestParams,
    DetectorConfig,
    IdtParams,
    IvtParams,
    StreamingDetector,
    Units,
    label_samples,
)
from backend.gaze.labels import EventLabel
from tests.gaze.synthetic import Trace, free_viewing


def _online(config: DetectorConfig, t, x, y, valid) -> np.ndarray:
    det = StreamingDetector(config)
    got: list[tuple[int, int]] = []
    for i in range(len(t)):
        got += det.push(float(t[i]), float(x[i]), float(y[i]), bool(valid[i]))
        # Labels arrive in order and never later than the stated delay.
        assert len(got) >= i + 1 - det.max_delay_samples
    got += det.finish()
    assert [i for i, _ in got] == list(range(len(t)))
    return np.array([lab for _, lab in got], dtype=np.int8)


@pytest.mark.parametrize("rate_hz", [60.0, 120.0, 500.0, 1000.0])
@pytest.mark.parametrize("method", METHODS)
def test_online_labels_are_identical_to_offline(method: str, rate_hz: float) -> None:
    tr = free_viewing(rate_hz, seed=int(rate_hz), seconds=8.0)
    # Real trackers jitter: time stamps off the nominal grid by up to 10 % of a period.
    t = tr.t + np.random.default_rng(1).uniform(-0.1, 0.1, len(tr.t)) / rate_hz
    params = {"best": BestParams(adaptive=True), "ivt": IvtParams(45, 45, adaptive=True)}.get(method)
    config = DetectorConfig(method, rate_hz, Units.degrees(), params)  # type: ignore[arg-type]
    offline = label_samples(config, t, tr.x, tr.y, tr.valid)
    online = _online(config, t, tr.x, tr.y, tr.valid)
    np.testing.assert_array_equal(online, offline)
    assert len(np.unique(offline)) >= 2  # a trace with real events, not all one label


def test_best_finds_the_events_of_a_synthetic_recording() -> None:
    tr = free_viewing(500.0, seed=3, seconds=30.0)
    lab = label_samples(DetectorConfig("best", 500.0), tr.t, tr.x, tr.y, tr.valid)
    for event, minimum in (
        (EventLabel.FIXATION, 0.9),
        (EventLabel.SACCADE, 0.85),
        (EventLabel.PURSUIT, 0.8),
        (EventLabel.BLINK, 0.95),
    ):
        truth = tr.truth == event
        recall = float(np.mean(lab[truth] == event))
        precision = float(np.mean(tr.truth[lab == event] == event))
        assert recall >= minimum, f"{event.name}: recall {recall:.2f}"
        assert precision >= 0.75, f"{event.name}: precision {precision:.2f}"
    pso = tr.truth == EventLabel.PSO
    assert np.mean(np.isin(lab[pso], [EventLabel.PSO, EventLabel.SACCADE])) >= 0.6


def test_pursuit_is_not_fixation_and_slow_drift_is_not_pursuit() -> None:
    tr = Trace(500.0).fixation(1.0, drift_deg_s=0.5).saccade(5, 0).fixation(0.2).pursuit(1.5, 8.0, 3.0)
    tr.saccade(-8, 0).fixation(1.0)
    lab = label_samples(DetectorConfig("best", 500.0), tr.t, tr.x, tr.y, tr.valid)
    pursuit_core = slice(int(1.35 * 500), int(2.6 * 500))
    assert np.mean(lab[pursuit_core] == EventLabel.PURSUIT) > 0.95
    assert np.mean(lab[: int(0.9 * 500)] == EventLabel.FIXATION) > 0.95
    # The classic detectors call the same pursuit a fixation.
    ivt = label_samples(DetectorConfig("ivt", 500.0), tr.t, tr.x, tr.y, tr.valid)
    assert np.mean(ivt[pursuit_core] == EventLabel.FIXATION) > 0.95


def test_ivt_band_keeps_the_previous_state() -> None:
    """Paper 001: fixation below 100 deg/s, saccade above 300 deg/s, between: unchanged."""
    rate = 1000.0
    speeds = [50.0] * 150 + [400.0] * 12 + [200.0] * 12 + [50.0] * 150 + [200.0] * 12 + [50.0] * 150
    x = np.concatenate([[0.0], np.cumsum(np.array(speeds) / rate)])
    t = np.arange(len(x)) / rate
    lab = label_samples(
        DetectorConfig("ivt", rate, params=IvtParams(saccade_min_ms=5)), t, x, np.zeros_like(x)
    )
    sac = np.flatnonzero(lab == EventLabel.SACCADE)
    # 400 deg/s enters the saccade and 200 deg/s keeps it; 200 deg/s after a fixation does not start one.
    assert sac.min() == 151 and sac.max() == 151 + 24 - 1
    assert np.all(lab[177:320] == EventLabel.FIXATION)
    assert np.all(lab[330:470] == EventLabel.FIXATION)


def test_ivt_minimum_durations() -> None:
    rate = 500.0
    tr = Trace(rate, noise_deg=0.0).fixation(0.5, 0.0)
    # A lone 4 ms spike at saccadic speed is noise, not a saccade.
    tr.x[100] += 2.0
    lab = label_samples(DetectorConfig("ivt", rate), tr.t, tr.x, tr.y, tr.valid)
    assert np.all(lab[5:-5] == EventLabel.FIXATION)
    # A 60 ms fixation between two saccades is below the 100 ms minimum: not a fixation.
    tr = (
        Trace(rate, noise_deg=0.0)
        .fixation(0.3, 0)
        .saccade(10, 0)
        .fixation(0.06, 0)
        .saccade(10, 0)
        .fixation(0.3, 0)
    )
    lab = label_samples(DetectorConfig("ivt", rate, params=IvtParams(45, 45)), tr.t, tr.x, tr.y, tr.valid)
    short = tr.truth == EventLabel.FIXATION
    short[: int(0.3 * rate)] = False
    short[-int(0.3 * rate) :] = False
    assert np.mean(lab[short] == EventLabel.UNKNOWN) > 0.8


def test_idt_and_dwell() -> None:
    tr = Trace(120.0).fixation(0.5, 0.1).saccade(8, 2).fixation(0.5, 0.1)
    lab = label_samples(
        DetectorConfig("idt", 120.0, params=IdtParams(1.0, 100.0)), tr.t, tr.x, tr.y, tr.valid
    )
    fix = tr.truth == EventLabel.FIXATION
    assert np.mean(lab[fix] == EventLabel.FIXATION) > 0.9
    assert np.all(lab[tr.truth == EventLabel.SACCADE][1:-2] == EventLabel.SACCADE)
    # The dwell detector wants 250 ms: a 200 ms fixation is not one.
    tr = Trace(120.0).fixation(0.2, 0.0).saccade(8, 0).fixation(0.4, 0.0)
    lab = label_samples(DetectorConfig("dwell", 120.0, Units.pixels()), tr.t, tr.x * 10, tr.y * 10, tr.valid)
    assert not np.any(lab[: tr.n(0.2)] == EventLabel.FIXATION)
    assert np.mean(lab[-tr.n(0.4) :] == EventLabel.FIXATION) > 0.9


def test_blinks_and_short_losses() -> None:
    tr = Trace(500.0).fixation(0.5).blink(0.15).fixation(0.5)
    tr.valid[100:104] = False  # an 8 ms dropout: not a blink
    tr.x[100:104] = np.nan
    for method in METHODS:
        lab = label_samples(DetectorConfig(method, 500.0), tr.t, tr.x, tr.y, tr.valid)
        assert np.all(lab[tr.truth == EventLabel.BLINK] == EventLabel.BLINK), method
        assert np.all(lab[100:104] == EventLabel.UNKNOWN), method
        # The pad: 20 ms each side of the blink is blink too.
        first = int(np.flatnonzero(tr.truth == EventLabel.BLINK)[0])
        assert np.all(lab[first - 10 : first] == EventLabel.BLINK), method


def test_screen_geometry_converts_pixels_to_visual_angle() -> None:
    par = DetectorConfig("best", 500.0, Units.screen((1024, 768), (38.0, 30.0), 67.0)).kernel_params()
    assert K._to_angle(512.0, 384.0, par) == (0.0, 0.0)
    az, el = K._to_angle(1024.0, 384.0, par)
    assert az == pytest.approx(math.degrees(math.atan(19.0 / 67.0)))
    assert el == 0.0
    az, el = K._to_angle(1024.0, 768.0, par)
    assert el == pytest.approx(math.degrees(math.atan(15.0 / math.hypot(19.0, 67.0))))
    # The same movement labelled from pixels and from degrees agrees.
    tr = free_viewing(500.0, seed=5, seconds=10.0)
    deg_per_px = Units.screen((1024, 768), (38.0, 30.0), 67.0).deg_per_unit_at_centre()
    px_x = 512 + np.tan(np.radians(tr.x)) * 67.0 / (38.0 / 1024)
    px_y = 384 + np.tan(np.radians(tr.y)) * np.hypot(np.tan(np.radians(tr.x)) * 67.0, 67.0) / (30.0 / 768)
    screen = Units.screen((1024, 768), (38.0, 30.0), 67.0)
    a = label_samples(DetectorConfig("best", 500.0, screen), tr.t, px_x, px_y, tr.valid)
    b = label_samples(DetectorConfig("best", 500.0), tr.t, tr.x, tr.y, tr.valid)
    assert np.mean(a == b) > 0.99
    assert 0.02 < deg_per_px < 0.04
    assert Units.pixels().note is not None and "pixels" in Units.pixels().note  # type: ignore[operator]
    assert Units.degrees().note is None


def test_bad_input_is_refused_with_a_reason() -> None:
    with pytest.raises(InputDataError, match="increase"):
        label_samples(DetectorConfig("best", 500.0), [0.0, 0.002, 0.002], [0, 0, 0], [0, 0, 0])
    with pytest.raises(InputDataError, match="one length"):
        label_samples(DetectorConfig("best", 500.0), [0.0, 0.002], [0, 0, 0], [0, 0, 0])
    with pytest.raises(InputDataError, match="finite"):
        label_samples(DetectorConfig("best", 500.0), [0.0, math.nan], [0, 0], [0, 0])
    with pytest.raises(InputDataError, match="unknown method"):
        DetectorConfig("hmm", 500.0)  # type: ignore[arg-type]
    with pytest.raises(InputDataError, match="rate"):
        DetectorConfig("best", 0.0)
    with pytest.raises(InputDataError, match="does not belong"):
        DetectorConfig("best", 500.0, params=IvtParams())
    with pytest.raises(InputDataError, match="non-negative"):
        DetectorConfig("best", 500.0, params=BestParams(pursuit_deg_s=-1.0))
    with pytest.raises(InputDataError, match="positive"):
        Units.screen((1024, 0), (38, 30), 67)
    det = StreamingDetector(DetectorConfig("ivt", 500.0))
    det.push(0.0, 0.0, 0.0)
    with pytest.raises(InputDataError, match="increase"):
        det.push(0.0, 0.0, 0.0)
    det.finish()
    with pytest.raises(RuntimeError):
        det.push(1.0, 0.0, 0.0)
    assert len(label_samples(DetectorConfig("best", 500.0), [], [], [])) == 0


def test_3d_gaze_directions_become_angles() -> None:
    from backend.gaze.detection import directions_to_angles

    # Facing -y with z up: straight ahead is (0, 0); the participant's right is -x.
    az, el = directions_to_angles([[0, -1, 0], [-1, -1, 0], [0, -1, 1], [0, 0, 0]])
    np.testing.assert_allclose(az[:3], [0.0, 45.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(el[:3], [0.0, 0.0, 45.0], atol=1e-12)
    assert np.isnan(az[3]) and np.isnan(el[3])
    with pytest.raises(InputDataError):
        directions_to_angles([[0, -1, 0]], forward=(0, -1, 0), up=(0, -1, 0))


def test_warm_up_compiles_every_method() -> None:
    from backend.gaze.detection import warm_up

    warm_up()  # must not raise; afterwards a push is fast (timed in the benchmark, not here)
