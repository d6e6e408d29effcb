"""The pieces of benchmarks.bench_events_generalise that are not the detectors' own:
decimation, REMoDNaV's filter span and its events turned into per-sample labels."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from benchmarks.bench_events_generalise import decimated, main, ours, remodnav, remodnav_savgol_s, with_noise
from benchmarks.events_dev import BLINK, FIX, SAC, EventRecording


def step_recording(rate: float = 1000.0, seconds: float = 3.0) -> EventRecording:
    """Fixation at 0 deg, a 10 deg saccade of 30 ms at 1.5 s, fixation at 10 deg; 50 ms
    of data loss at 2.5 s; the coder's labels say exactly that."""
    n = int(rate * seconds)
    t = np.arange(n) / rate
    x = np.clip((t - 1.5) / 0.03, 0.0, 1.0) * 10.0
    x = x + np.random.default_rng(0).normal(0, 0.01, n)
    lab = np.full(n, FIX, np.int8)
    lab[(t >= 1.5) & (t < 1.53)] = SAC
    valid = ~((t >= 2.5) & (t < 2.55))
    lab[~valid] = BLINK
    return EventRecording("synthetic", "S1", "S1", rate, t, x, np.zeros(n), valid, np.ones(n, bool), {"c": lab})


@pytest.mark.parametrize("rate", [60.0, 120.0, 250.0, 500.0, 1000.0])
def test_remodnav_savgol_span_is_an_odd_count_of_at_least_three(rate: float) -> None:
    n = int(remodnav_savgol_s(rate) * rate)
    assert n % 2 == 1 and n >= 3
    assert n <= max(3, int(0.019 * rate) + 1)


def test_decimated_takes_the_nearest_samples_and_their_labels() -> None:
    rec = step_recording()
    dec = decimated(rec, 120.0)
    assert dec.rate_hz == 120.0
    assert 1 / np.median(np.diff(dec.t_s)) == pytest.approx(120.0, rel=0.1)
    idx = np.searchsorted(rec.t_s, dec.t_s)
    assert np.array_equal(dec.coders["c"], rec.coders["c"][idx])
    assert decimated(rec, 1000.0) is rec


def test_noise_has_the_asked_sd() -> None:
    rec = step_recording()
    noisy = with_noise(rec, 0.3, np.random.default_rng(1))
    assert np.std(noisy.y_deg - rec.y_deg) == pytest.approx(0.3, rel=0.1)


def test_both_detectors_find_the_saccade() -> None:
    pytest.importorskip("remodnav")
    rec = step_recording()
    mine = ours(rec)
    sac = np.flatnonzero(mine == SAC)
    assert abs(rec.t_s[sac[0]] - 1.5) < 0.01 and abs(rec.t_s[sac[-1]] - 1.53) < 0.01
    assert np.mean(mine[(rec.t_s > 0.2) & (rec.t_s < 1.4)] == FIX) > 0.9
    # REMoDNaV's noise-adaptive threshold runs very low on this near noise-free trace and
    # it calls a few tiny saccades besides; the 10 deg one it must find, on time.
    theirs = remodnav(rec)
    main = (rec.t_s >= 1.5) & (rec.t_s < 1.53)
    assert np.mean(theirs[main] == SAC) > 0.8
    assert np.mean(theirs[(rec.t_s > 0.2) & (rec.t_s < 1.4)] == FIX) > 0.8
    assert np.all(theirs[~rec.valid] != FIX)


def write_gazecom(folder: Path, name: str, seconds: float = 4.0) -> None:
    """A GazeCom-format file: fixations 4 deg apart joined by 20 ms saccades every 0.8 s."""
    rate = 250.0
    n = int(rate * seconds)
    t = np.arange(n) / rate
    phase = t % 0.8
    step = np.floor(t / 0.8)
    frac = np.clip((phase - 0.6) / 0.02, 0.0, 1.0)
    x_deg = 4.0 * (step + frac) - 8.0
    labels = np.where((phase >= 0.6) & (phase < 0.62), "saccade", "fixation")
    x_px = 640.0 + x_deg * 25.1 + np.random.default_rng(len(name)).normal(0, 0.3, n)
    rows = [f"{ti:.3f},{xi:.2f},360.00,1.0,{li}" for ti, xi, li in zip(t, x_px, labels, strict=True)]
    (folder / f"{name}.csv").write_text("t_s,x_px,y_px,confidence,label\n" + "\n".join(rows) + "\n")


def test_benchmark_runs_on_a_small_gazecom_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("AAA_one", "AAA_two", "BBB_one"):
        write_gazecom(tmp_path, name)
    extra = [] if importlib.util.find_spec("remodnav") else ["--no-remodnav"]
    assert main(["--datasets", "gazecom", "--gazecom", str(tmp_path), *extra]) == 0
    out = capsys.readouterr().out
    assert "gazecom: 3 recordings, 3000 samples at 250 Hz, 2 held-out folds by participant" in out
    row = next(line for line in out.splitlines() if line.startswith("ours      saccade"))
    assert float(row.split()[2]) > 0.6  # fold-mean kappa on clean 4 deg saccades of 5 samples
    assert "pursuit" not in out.split("gazecom:")[1].split("kappa: Cohen")[0]  # no coder uses it


def test_benchmark_says_which_data_are_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--datasets", "hollywood2em", "--hollywood2em", str(tmp_path / "nope"), "--no-remodnav"]) == 2
    assert "hollywood2em: no data at" in capsys.readouterr().err
