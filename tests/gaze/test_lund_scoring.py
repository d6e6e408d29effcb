"""The Lund 2013 reader and the paper's kappa scoring (benchmarks.lund), on small data
made here: the corpus itself stays outside the repository."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.lund import (
    NO_LABEL,
    cohen_kappa,
    fill_times,
    kappa_vs_coders,
    read_corpus,
    read_recording,
    score,
    score_coders,
)

HEADER = "sample,t_us,pupil_c2,pupil_c3,x_px,y_px,label_MN,label_RA,label_MN_fixed,in_ref"


def ratings(yy: int, yn: int, ny: int, nn: int) -> tuple[np.ndarray, np.ndarray]:
    """Two binary ratings with the given 2x2 table (rater a first: yes-yes, yes-no, ...)."""
    a = np.array([1] * yy + [1] * yn + [0] * ny + [0] * nn, dtype=bool)
    b = np.array([1] * yy + [0] * yn + [1] * ny + [0] * nn, dtype=bool)
    return a, b


# ---- Cohen's kappa ---------------------------------------------------------------------


def test_perfect_agreement_is_one_and_perfect_disagreement_minus_one() -> None:
    a = np.array([1, 0, 0, 1, 1, 0, 1, 0], dtype=bool)
    assert cohen_kappa(a, a) == pytest.approx(1.0)
    assert cohen_kappa(a, ~a) == pytest.approx(-1.0)


def test_chance_level_agreement_is_zero() -> None:
    # Agreement exactly as the marginals predict: po = pe = 0.5.
    a = np.array([1, 1, 0, 0] * 25, dtype=bool)
    b = np.array([1, 0, 1, 0] * 25, dtype=bool)
    assert cohen_kappa(a, b) == pytest.approx(0.0, abs=1e-12)
    rng = np.random.default_rng(3)
    x = rng.random(200_000) < 0.3
    y = rng.random(200_000) < 0.6
    assert abs(cohen_kappa(x, y)) < 0.01


def test_worked_two_by_two_examples() -> None:
    # 10 items: yes-yes 4, yes-no 1, no-yes 2, no-no 3.
    # po = 7/10; a says yes 5/10, b 6/10; pe = .5 * .6 + .5 * .4 = .5; kappa = (.7 - .5) / .5 = .4
    assert cohen_kappa(*ratings(4, 1, 2, 3)) == pytest.approx(0.4)
    # 100 items: 45, 15, 25, 15. po = .60; a yes .60, b yes .70; pe = .42 + .12 = .54;
    # kappa = .06 / .46 = 3/23
    assert cohen_kappa(*ratings(45, 15, 25, 15)) == pytest.approx(3 / 23)


def test_kappa_is_undefined_when_both_raters_are_constant() -> None:
    a = np.zeros(5, dtype=bool)
    assert math.isnan(cohen_kappa(a, a))
    # One constant rater against a varying one: no agreement beyond chance.
    assert cohen_kappa(a, np.array([1, 0, 0, 0, 0], dtype=bool)) == pytest.approx(0.0)


# ---- "against both coders" -------------------------------------------------------------


def test_both_coders_is_one_kappa_over_the_concatenation() -> None:
    alg = np.array([1, 1, 1, 2], dtype=np.int8)
    mn = np.array([1, 1, 1, 2], dtype=np.int8)  # agrees with alg: kappa 1
    ra = np.array([1, 2, 2, 2], dtype=np.int8)  # alone: po .5, pe .375, kappa .2
    # Concatenated, rater 1 = alg twice, rater 2 = MN then RA, for "fixation" (1):
    # yes-yes 4, yes-no 2, no-yes 0, no-no 2: po = .75, pa = .75, pb = .5, pe = .5 -> .5
    assert kappa_vs_coders(alg, mn, ra, 1) == pytest.approx(0.5)
    alg_b = alg == 1
    assert kappa_vs_coders(alg, mn, ra, 1) == pytest.approx(
        cohen_kappa(np.concatenate([alg_b, alg_b]), np.concatenate([mn == 1, ra == 1]))
    )
    # Not the mean of the two kappas, (1 + .2) / 2 = .6.
    assert cohen_kappa(alg_b, mn == 1) == pytest.approx(1.0)
    assert cohen_kappa(alg_b, ra == 1) == pytest.approx(0.2)


def test_an_empty_coder_cell_counts_as_not_that_type() -> None:
    alg = np.array([2, 2, 1, 1], dtype=np.int8)
    mn = np.array([2, 2, 1, 1], dtype=np.int8)
    ra = np.array([2, NO_LABEL, 1, 1], dtype=np.int8)
    expected = cohen_kappa(np.array([1, 1, 0, 0] * 2, dtype=bool), np.array([1, 1, 0, 0, 1, 0, 0, 0], dtype=bool))
    assert kappa_vs_coders(alg, mn, ra, 2) == pytest.approx(expected)


# ---- the reader ------------------------------------------------------------------------


def write_csv(path: Path, lines: list[str], newline: str = "\n") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(newline.join([HEADER, *lines]) + newline)
    return path


def test_reader_fills_missing_zero_and_non_increasing_times_and_marks_loss(tmp_path: Path) -> None:
    lines = [
        "0,1000000000,20,20,500.0,380.0,1,1,1,1",
        "1,1000002000,20,20,501.0,381.0,1,1,1,1",
        "2,1000004000,20,20,0.0000,0.0000,1,5,5,1",  # data loss; MN fixed differs from MN
        "3,1000003000,20,20,502.0,382.0,2,2,2,1",  # goes back in time
        "4,1000008000,20,20,503.0,383.0,2,,2,1",  # RA's cell empty
        "5,0,0,0,0.0000,0.0000,2,2,2,0",  # padding
        "6,0,0,0,0.0000,0.0000,,2,,0",  # padding, MN cells empty
    ]
    rec = read_recording(write_csv(tmp_path / "video" / "AB01_video_x.csv", lines, "\r\n"))
    assert rec.name == "AB01_video_x" and rec.stimulus == "video" and len(rec) == 7
    np.testing.assert_allclose(rec.t_s, [0.0, 0.002, 0.004, 0.006, 0.008, 0.010, 0.012], atol=1e-12)
    np.testing.assert_array_equal(rec.valid, [1, 1, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(rec.in_ref, [1, 1, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(rec.mn, [1, 1, 5, 2, 2, 2, NO_LABEL])  # label_MN_fixed
    np.testing.assert_array_equal(rec.ra, [1, 1, 5, 2, NO_LABEL, 2, 2])
    assert rec.x_px[3] == 502.0 and rec.y_px[4] == 383.0


def test_reader_uses_500_hz_when_t_us_is_blank(tmp_path: Path) -> None:
    lines = [f"{i},,24,21,{120 + i}.5,22.0,4,4,4,1" for i in range(5)]
    rec = read_recording(write_csv(tmp_path / "dots" / "TH20_trial1.csv", lines))
    np.testing.assert_allclose(rec.t_s, np.arange(5) * 0.002, atol=1e-12)
    assert rec.valid.all() and rec.in_ref.all() and (rec.mn == 4).all()


def test_fill_times_starts_at_zero_and_increases() -> None:
    # Leading missing times count back from the first usable one (5000 us); 4000 us goes
    # back in time: previous + 2 ms.
    t = fill_times(np.array([np.nan, 0.0, 5000.0, 4000.0, 9000.0]))
    np.testing.assert_allclose(t, [0.0, 0.002, 0.004, 0.006, 0.008], atol=1e-12)
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(fill_times(np.array([np.nan] * 3)), [0.0, 0.002, 0.004], atol=1e-12)
    assert len(fill_times(np.array([]))) == 0


def test_corpus_pools_recordings_of_a_stimulus_on_in_ref_samples(tmp_path: Path) -> None:
    write_csv(tmp_path / "img" / "A.csv", ["0,2000,1,1,10,10,1,1,1,1", "1,4000,1,1,11,10,2,2,2,1", "2,0,0,0,0,0,2,1,2,0"])
    write_csv(tmp_path / "img" / "B.csv", ["0,2000,1,1,10,10,1,1,1,1", "1,4000,1,1,11,10,1,2,1,1"])
    write_csv(tmp_path / "dots" / "C.csv", ["0,,1,1,10,10,4,4,4,1"])
    corpus = read_corpus(tmp_path)
    assert sorted(corpus) == ["dots", "img"] and [r.name for r in corpus["img"]] == ["A", "B"]
    recs = corpus["img"]
    labels = [np.array([1, 2, 2], dtype=np.int8), np.array([1, 1], dtype=np.int8)]
    # in_ref samples only: alg [1, 2, 1, 1], MN [1, 2, 1, 1], RA [1, 2, 1, 2]; the third
    # sample of A (in_ref 0) would disagree with RA if it were counted.
    alg = np.array([1, 2, 1, 1], dtype=np.int8)
    mn = np.array([1, 2, 1, 1], dtype=np.int8)
    ra = np.array([1, 2, 1, 2], dtype=np.int8)
    got = score(recs, labels)
    for code in (1, 2):
        assert got[code] == pytest.approx(kappa_vs_coders(alg, mn, ra, code))
    assert math.isnan(got[4])  # nobody called anything pursuit
    assert score_coders(recs)[2] == pytest.approx(cohen_kappa(mn == 2, ra == 2))
    with pytest.raises(ValueError):
        score(recs, [labels[0]])


def test_benchmark_exits_2_without_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from benchmarks.bench_events import main

    assert main([str(tmp_path / "missing")]) == 2
    assert "no Lund 2013 data" in capsys.readouterr().err
