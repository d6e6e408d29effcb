"""EMG import and analysis (paper 001 III-D, Fig. 5): signals with known RMS through the
band-pass / rectification / moving-RMS pipeline, MVC normalisation, global activity, per-run
means, the paired comparison, and every reader error path."""

from __future__ import annotations

from pathlib import Path

import edfio
import numpy as np
import pytest

from backend.errors import InputDataError
from backend.study import emg

FS = 2000.0


def _sine(freq: float, amp: float, seconds: float, fs: float = FS) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(int(seconds * fs)) / fs
    return t, amp * np.sin(2 * np.pi * freq * t)


def _middle(x: np.ndarray, fs: float = FS, edge_s: float = 0.5) -> np.ndarray:
    k = int(edge_s * fs)
    return x[k:-k]


# ---------------------------------------------------------------- processing


def test_the_envelope_of_a_100_hz_sine_is_its_rms() -> None:
    _, x = _sine(100.0, 3.0, 4.0)
    env = emg.envelope(x, FS)
    mid = _middle(env)
    assert np.allclose(mid, 3.0 / np.sqrt(2), rtol=0.02)


def test_band_passed_white_noise_keeps_the_pass_band_share_of_its_power() -> None:
    rng = np.random.default_rng(7)
    s = 2.5
    x = rng.normal(0.0, s, int(30 * FS))
    env = emg.envelope(x, FS)
    rms = float(np.sqrt(np.mean(_middle(env) ** 2)))
    assert rms == pytest.approx(s * np.sqrt(430 / 1000), rel=0.05)


def test_the_band_pass_removes_a_motion_artefact_and_high_frequency_noise() -> None:
    _, emg_like = _sine(100.0, 1.0, 4.0)
    _, artefact = _sine(5.0, 10.0, 4.0)
    _, hf = _sine(800.0, 1.0, 4.0)
    out_art = emg.bandpass(artefact, FS)
    out_hf = emg.bandpass(hf, FS)
    assert np.max(np.abs(_middle(out_art))) < 0.01 * 10.0
    assert np.max(np.abs(_middle(out_hf))) < 0.05
    mixed = emg.bandpass(emg_like + artefact + hf, FS)
    assert np.allclose(_middle(mixed), _middle(emg_like), atol=0.12)
    # Zero phase: the pass-band sine is not delayed.
    assert np.corrcoef(_middle(emg.bandpass(emg_like, FS)), _middle(emg_like))[0, 1] > 0.999


def test_the_band_pass_refuses_a_rate_too_low_for_450_hz() -> None:
    with pytest.raises(InputDataError, match="above 900 Hz.*500 Hz"):
        emg.bandpass(np.zeros(1000), 500.0)
    with pytest.raises(InputDataError, match="0 < low < high"):
        emg.bandpass(np.zeros(1000), FS, 300, 100)


def test_rectify_and_moving_rms() -> None:
    assert np.array_equal(emg.rectify([-1.0, 2.0, -3.0]), [1.0, 2.0, 3.0])
    x = np.full(100, -2.0)
    r = emg.moving_rms(x, 100.0, 0.1)
    assert r.shape == x.shape and np.allclose(r, 2.0)  # edges not biased by padding
    # Centred: a single spike spreads symmetrically.
    spike = np.zeros(101)
    spike[50] = 1.0
    r = emg.moving_rms(spike, 100.0, 0.05)  # 5 samples
    assert np.flatnonzero(r).tolist() == [48, 49, 50, 51, 52]
    with pytest.raises(InputDataError, match="window"):
        emg.moving_rms(x, 100.0, 0.0)


def test_normalisation_to_an_mvc_recording_or_the_experiment_maximum() -> None:
    env = np.array([0.5, 1.0, 2.0, 1.0])
    assert np.allclose(emg.normalise(env), [0.25, 0.5, 1.0, 0.5])
    assert np.allclose(emg.normalise(env, 4.0), [0.125, 0.25, 0.5, 0.25])
    with pytest.raises(InputDataError, match="positive"):
        emg.normalise(np.zeros(4))

    t, task = _sine(100.0, 1.0, 3.0)
    _, mvc_sig = _sine(100.0, 4.0, 3.0)
    rec = emg.EmgRecording(t_s=t, channels={"deltoid": task, "biceps brachii": 2 * task}, rate_hz=FS)
    mvc = emg.EmgRecording(t_s=t, channels={"deltoid": mvc_sig, "biceps brachii": mvc_sig}, rate_hz=FS)
    levels = emg.mvc_levels(mvc)
    assert levels["deltoid"] == pytest.approx(4.0 / np.sqrt(2), rel=0.02)
    by_mvc = emg.normalise_all(emg.envelopes(rec), levels)
    assert np.median(by_mvc["deltoid"]) == pytest.approx(0.25, rel=0.02)
    assert np.median(by_mvc["biceps brachii"]) == pytest.approx(0.5, rel=0.02)
    by_max = emg.normalise_all(emg.envelopes(rec))
    assert max(float(np.max(v)) for v in by_max.values()) == pytest.approx(1.0)
    assert np.median(by_max["deltoid"]) == pytest.approx(1.0, rel=0.03)
    with pytest.raises(InputDataError, match="no muscle 'biceps brachii'"):
        emg.normalise_all(emg.envelopes(rec), {"deltoid": 1.0})


def test_global_activity_is_the_mean_over_muscles() -> None:
    g = emg.global_activity({"a": np.array([0.0, 1.0]), "b": np.array([1.0, 1.0]), "c": np.array([0.5, 0.1])})
    assert np.allclose(g, [0.5, 0.7])
    with pytest.raises(InputDataError, match="different lengths"):
        emg.global_activity({"a": np.zeros(2), "b": np.zeros(3)})
    with pytest.raises(InputDataError):
        emg.global_activity({})


def test_segment_by_runs_averages_each_window() -> None:
    t = np.arange(0, 10, 0.5)
    env = {"deltoid": np.where(t < 5, 1.0, 0.2), "biceps brachii": np.where(t < 5, 0.6, 0.4)}
    out = emg.segment_by_runs(env, t, [("without robot", 0.0, 5.0), ("with robot", 5.0, 10.0)])
    assert out["without robot"] == pytest.approx({"deltoid": 1.0, "biceps brachii": 0.6})
    assert out["with robot"] == pytest.approx({"deltoid": 0.2, "biceps brachii": 0.4})
    with pytest.raises(InputDataError, match="no EMG samples.*alignment"):
        emg.segment_by_runs(env, t, [("late", 20.0, 30.0)])
    with pytest.raises(InputDataError, match="before it starts"):
        emg.segment_by_runs(env, t, [("x", 3.0, 2.0)])
    with pytest.raises(InputDataError, match="twice"):
        emg.segment_by_runs(env, t, [("x", 0.0, 1.0), ("x", 1.0, 2.0)])


def test_compare_runs_paired_statistics() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(0.4, 0.6, 9)
    b = a - rng.uniform(0.15, 0.25, 9)  # a clear decrease with the robot
    res = emg.compare_runs(a, b)
    assert res.test == "wilcoxon" and res.n == 9 and res.p_value < 0.05
    assert res.mean_difference == pytest.approx(float(np.mean(b - a))) and res.mean_difference < 0
    small = emg.compare_runs(a[:4], b[:4])
    assert small.test == "paired t" and small.n == 4 and small.p_value < 0.05
    same = emg.compare_runs(a, a)
    assert same.p_value == 1.0 and same.mean_difference == 0.0
    assert emg.compare_runs(a[:3], a[:3]).p_value == 1.0
    const = emg.compare_runs([1.0, 2.0, 3.0], [0.5, 1.5, 2.5])
    assert const.test == "paired t" and const.p_value == 0.0
    with pytest.raises(InputDataError, match="as many values"):
        emg.compare_runs([1.0, 2.0], [1.0])
    with pytest.raises(InputDataError, match="at least 2"):
        emg.compare_runs([1.0], [1.0])


def test_analyse_end_to_end_with_runs() -> None:
    t, base = _sine(100.0, 1.0, 10.0)
    gain = np.where(t < 5, 1.0, 0.4)
    rec = emg.EmgRecording(
        t_s=t,
        channels={
            "ch1": base * gain,
            "ch2": 2 * base * gain,
            "ch3": 0.5 * base * gain,
            "acc": np.zeros_like(t),
        },
        rate_hz=FS,
        source_name="s.csv",
    )
    rec = emg.align(rec, offset_s=100.0)
    res = emg.analyse(
        rec,
        mapping={"deltoid": "ch1", "biceps brachii": "ch2", "triceps brachii": "ch3"},
        runs=[("sub1", 100.5, 104.5), ("sub2", 105.5, 109.5)],
    )
    assert res.muscles == list(emg.DEFAULT_MUSCLES) and res.mvc_source == "experiment maximum"
    assert res.summary["sub1"]["global"] == pytest.approx(1.0, rel=0.03)
    assert res.summary["sub2"]["global"] == pytest.approx(0.4, rel=0.03)
    t100, series = emg.downsample(res, 100.0)
    assert len(t100) == 1000 and set(series) == {*emg.DEFAULT_MUSCLES, "global"}
    assert t100[0] == pytest.approx(100.0, abs=0.01)


# ---------------------------------------------------------------- mapping and alignment


def _rec(names: list[str]) -> emg.EmgRecording:
    t = np.arange(100) / 1000.0
    return emg.EmgRecording(
        t_s=t,
        channels={n: np.full(100, float(i)) for i, n in enumerate(names)},
        rate_hz=1000.0,
        source_name="f.edf",
    )


def test_map_channels_defaults_explicit_and_refusals() -> None:
    r = emg.map_channels(_rec(["Deltoid", "Biceps_Brachii", "triceps-brachii", "ACC"]))
    assert list(r.channels) == list(emg.DEFAULT_MUSCLES)
    assert r.channels["triceps brachii"][0] == 2.0
    r = emg.map_channels(_rec(["EMG1", "EMG2", "EMG3"]), {"deltoid": "EMG3", "biceps brachii": "EMG1"})
    assert list(r.channels) == ["deltoid", "biceps brachii"] and r.channels["deltoid"][0] == 2.0
    with pytest.raises(InputDataError, match="no channel named 'deltoid'.*EMG1"):
        emg.map_channels(_rec(["EMG1", "EMG2", "EMG3"]))
    with pytest.raises(InputDataError, match="no channel 'EMG9' \\(mapped to 'deltoid'\\)"):
        emg.map_channels(_rec(["EMG1"]), {"deltoid": "EMG9"})
    with pytest.raises(InputDataError, match="mapped to both"):
        emg.map_channels(_rec(["EMG1"]), {"deltoid": "EMG1", "biceps brachii": "EMG1"})


def test_align_by_offset_or_sync_event() -> None:
    rec = emg.EmgRecording(
        t_s=np.arange(10) / 10.0, channels={"a": np.zeros(10)}, rate_hz=10.0, events=((0.3, "sync"),)
    )
    assert emg.align(rec, offset_s=2.0).t_s[0] == pytest.approx(2.0)
    assert emg.align(rec, sync_recording_s=0.5, sync_session_s=10.5).t_s[0] == pytest.approx(10.0)
    assert emg.align(rec, sync_event="sync", sync_session_s=1.3).t_s[3] == pytest.approx(1.3)
    with pytest.raises(InputDataError, match="no event 'start'.*sync"):
        emg.align(rec, sync_event="start", sync_session_s=1.0)
    with pytest.raises(InputDataError, match="not both"):
        emg.align(rec, offset_s=1.0, sync_session_s=1.0)
    with pytest.raises(InputDataError, match="offset"):
        emg.align(rec)


# ---------------------------------------------------------------- CSV reader


def _csv(tmp_path: Path, text: str, name: str = "emg.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _good_csv(n: int = 50, time_col: str = "t_s") -> str:
    lines = [f"{time_col},deltoid,biceps brachii"]
    lines += [f"{i / 1000:.6f},{np.sin(i):.5f},{np.cos(i):.5f}" for i in range(n)]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("time_col", ["t_s", "time_s", "Time"])
def test_csv_reads_time_and_channels(tmp_path: Path, time_col: str) -> None:
    rec = emg.read_emg_csv(_csv(tmp_path, _good_csv(time_col=time_col)))
    assert rec.names == ["deltoid", "biceps brachii"] and rec.n_samples == 50
    assert rec.rate_hz == pytest.approx(1000.0) and rec.source_name == "emg.csv"
    assert rec.channels["deltoid"][3] == pytest.approx(np.sin(3), abs=1e-5)
    same = emg.read_emg(_good_csv().encode(), name="upload.csv")
    assert same.source_name == "upload.csv" and np.array_equal(same.t_s, rec.t_s)
    semi = emg.read_emg_csv(_good_csv().replace(",", ";").encode())
    assert semi.names == rec.names


def test_csv_missing_time_column(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="'emg.csv', line 1: no time column.*t_s or time_s or time"):
        emg.read_emg_csv(_csv(tmp_path, _good_csv(time_col="clock")))


def test_csv_non_numeric_cell_names_line_and_column(tmp_path: Path) -> None:
    lines = _good_csv().splitlines()
    lines[5] = "0.004000,abc,0.1"
    with pytest.raises(InputDataError, match="line 6, column 'deltoid': 'abc' is not a number"):
        emg.read_emg_csv(_csv(tmp_path, "\n".join(lines)))
    lines[5] = "0.004000,nan,0.1"
    with pytest.raises(InputDataError, match="line 6.*not a finite number"):
        emg.read_emg_csv(_csv(tmp_path, "\n".join(lines)))


def test_csv_decreasing_time(tmp_path: Path) -> None:
    lines = _good_csv().splitlines()
    lines[10] = "0.001000,0.1,0.1"
    with pytest.raises(
        InputDataError, match="line 11, column 't_s': time 0.001 s is not after 0.008 s of line 10"
    ):
        emg.read_emg_csv(_csv(tmp_path, "\n".join(lines)))


def test_csv_irregular_sampling(tmp_path: Path) -> None:
    lines = _good_csv().splitlines()
    del lines[20]  # a dropped sample
    with pytest.raises(InputDataError, match="line 21.*sampling interval 0.002 s.*median 0.001 s"):
        emg.read_emg_csv(_csv(tmp_path, "\n".join(lines)))


def test_csv_truncated_last_line(tmp_path: Path) -> None:
    text = _good_csv() + "0.050000,0.3"
    with pytest.raises(InputDataError, match="line 52: 2 cells, expected 3 \\(truncated\\?\\)"):
        emg.read_emg_csv(_csv(tmp_path, text))


def test_csv_empty_short_and_duplicate_channels(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="'emg.csv' is empty"):
        emg.read_emg_csv(_csv(tmp_path, ""))
    with pytest.raises(InputDataError, match="is empty"):
        emg.read_emg_csv(b"\n\n")
    with pytest.raises(InputDataError, match="has 5 samples; at least 32"):
        emg.read_emg_csv(_csv(tmp_path, _good_csv(n=5)))
    dup = _good_csv().replace("biceps brachii", "Deltoid", 1)
    with pytest.raises(InputDataError, match="'Deltoid' appears twice \\(columns 2 and 3\\)"):
        emg.read_emg_csv(_csv(tmp_path, dup))
    with pytest.raises(InputDataError, match="not UTF-8"):
        emg.read_emg_csv(b"\xff\xfe\x00garbage")
    with pytest.raises(InputDataError, match="cannot be read"):
        emg.read_emg_csv(tmp_path / "absent.csv")


# ---------------------------------------------------------------- EDF / BDF reader


def _edf_signals(cls: type, fs: float = 1000.0, seconds: float = 2.0) -> list:
    t = np.arange(int(fs * seconds)) / fs
    return [
        cls(
            100 * np.sin(2 * np.pi * 50 * t),
            fs,
            label="deltoid",
            physical_dimension="uV",
            physical_range=(-200, 200),
        ),
        cls(
            50 * np.cos(2 * np.pi * 30 * t),
            fs,
            label="biceps",
            physical_dimension="uV",
            physical_range=(-200, 200),
        ),
    ]


def test_edf_plus_round_trip_with_annotations(tmp_path: Path) -> None:
    sigs = _edf_signals(edfio.EdfSignal)
    sigs.append(edfio.EdfSignal(np.zeros(200), 100.0, label="ACC", physical_range=(-1, 1)))
    path = tmp_path / "rec.edf"
    edfio.Edf(sigs, annotations=[edfio.EdfAnnotation(0.25, None, "sync")]).write(path)
    rec = emg.read_emg_edf(path, channels=["deltoid", "biceps"])
    assert rec.names == ["deltoid", "biceps"] and rec.rate_hz == 1000.0 and rec.n_samples == 2000
    assert rec.units == "uV" and rec.events == ((0.25, "sync"),)
    t = np.arange(2000) / 1000.0
    assert np.allclose(rec.channels["deltoid"], 100 * np.sin(2 * np.pi * 50 * t), atol=0.01)
    assert emg.align(rec, sync_event="sync", sync_session_s=10.25).t_s[0] == pytest.approx(10.0)
    # By extension, and a mapping to muscles.
    via = emg.read_emg(path, channels=["deltoid", "biceps"])
    mapped = emg.map_channels(via, {"deltoid": "deltoid", "biceps brachii": "biceps"})
    assert list(mapped.channels) == ["deltoid", "biceps brachii"]


def test_edf_mixed_rates_are_refused_unless_the_chosen_channels_share_one(tmp_path: Path) -> None:
    sigs = _edf_signals(edfio.EdfSignal)
    sigs.append(edfio.EdfSignal(np.zeros(200), 100.0, label="ACC", physical_range=(-1, 1)))
    raw = edfio.Edf(sigs).to_bytes()
    with pytest.raises(InputDataError, match="different sampling rates.*ACC: 100 Hz"):
        emg.read_emg_edf(raw, name="mixed.edf")
    assert emg.read_emg_edf(raw, channels=["deltoid"]).rate_hz == 1000.0
    with pytest.raises(InputDataError, match="no signal 'triceps'.*'deltoid', 'biceps', 'ACC'"):
        emg.read_emg_edf(raw, channels=["triceps"])


def test_bdf_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "rec.bdf"
    edfio.Bdf(_edf_signals(edfio.BdfSignal, fs=2048.0)).write(path)
    rec = emg.read_emg(path)
    assert rec.names == ["deltoid", "biceps"] and rec.rate_hz == 2048.0 and rec.n_samples == 4096
    t = np.arange(4096) / 2048.0
    assert np.allclose(rec.channels["biceps"], 50 * np.cos(2 * np.pi * 30 * t), atol=1e-3)
    # Content sniffing without an extension.
    assert emg.read_emg(path.read_bytes()).rate_hz == 2048.0


def test_truncated_and_malformed_edf_files(tmp_path: Path) -> None:
    raw = edfio.Edf(_edf_signals(edfio.EdfSignal), data_record_duration=0.5).to_bytes()
    with pytest.raises(InputDataError, match="'cut.edf' is truncated"):
        emg.read_emg_edf(raw[:-100], name="cut.edf")
    with pytest.raises(InputDataError, match="'cut.edf' is truncated|not a readable EDF"):
        emg.read_emg_edf(raw[:300], name="cut.edf")
    with pytest.raises(InputDataError, match="not an EDF/BDF file"):
        emg.read_emg_edf(b"t_s,a\n0,1\n" * 40, name="x.edf")
    with pytest.raises(InputDataError, match="is empty"):
        emg.read_emg_edf(b"", name="x.edf")
    with pytest.raises(InputDataError, match="not a readable EDF"):
        emg.read_emg_edf(b"0       " + b"garbage!" * 40, name="x.edf")
