"""Issue 15's dev-data readers (benchmarks.events_dev) and event-level scoring
(benchmarks.event_scores), on tiny files written here in each dataset's format; one test
reads the real data when ``../shared/data`` is there."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from benchmarks.event_scores import (
    EventCounts,
    Labeller,
    event_counts,
    events_of,
    grouped_folds,
    kappa_vs_coders,
    match_events,
    pooled_kappa,
    run_folds,
)
from benchmarks.events_dev import (
    BLINK,
    DEFAULT_ROOTS,
    FIX,
    PSO,
    PUR,
    SAC,
    UNDEF,
    EventRecording,
    read_dataset,
    read_gazecom,
    read_hollywood2em,
    read_lookatpoint_el,
    read_lund,
    screen_to_deg,
)
from benchmarks.lund import kappa_vs_coders as lund_kappa


def write(path: Path, header: str, rows: list[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


# ---- geometry --------------------------------------------------------------------------


def test_screen_centre_is_zero_and_one_side_matches_atan() -> None:
    az, el = screen_to_deg(np.array([640.0, 1280.0]), np.array([360.0, 360.0]), (1280, 720), (400, 225), 450)
    assert az[0] == pytest.approx(0.0) and el[0] == pytest.approx(0.0)
    assert az[1] == pytest.approx(math.degrees(math.atan(200 / 450)))
    # The README's "about 25.1 px/deg" near the centre.
    az1, _ = screen_to_deg(np.array([640.0 + 25.1]), np.array([360.0]), (1280, 720), (400, 225), 450)
    assert az1[0] == pytest.approx(1.0, abs=0.02)


# ---- readers ---------------------------------------------------------------------------


def test_gazecom_reader(tmp_path: Path) -> None:
    p = write(
        tmp_path / "AAF_beach.csv",
        "t_s,x_px,y_px,confidence,label",
        [
            "0.000,0.00,0.00,0.0,noise",
            "0.004,640.0,360.0,1.0,fixation",
            "0.008,665.1,360.0,1.0,saccade",
            "0.012,700.0,380.0,1.0,pursuit",
            "0.016,700.0,380.0,1.0,noise",
        ],
    )
    r = read_gazecom(p)
    assert r.dataset == "gazecom" and r.group == "AAF" and r.rate_hz == 250.0
    assert r.t_s.tolist() == pytest.approx([0.0, 0.004, 0.008, 0.012, 0.016])
    assert r.valid.tolist() == [False, True, True, True, True]
    assert r.x_deg[1] == pytest.approx(0.0) and r.x_deg[2] == pytest.approx(1.0, abs=0.02)
    assert list(r.coders) == ["expert"]
    assert r.coders["expert"].tolist() == [UNDEF, FIX, SAC, PUR, UNDEF]
    assert r.scored.all()


def test_hollywood2em_reader_two_coders_and_loss(tmp_path: Path) -> None:
    p = write(
        tmp_path / "003_actioncliptrain00035.csv",
        "t_s,x_px,y_px,confidence,label_student,label_expert",
        [
            "0.000158,264.0,112.0,1.00,fixation,fixation",
            "0.002154,270.0,112.0,1.00,saccade,pursuit",
            "0.004156,0.00,-99.20,1.00,noise,noise",
            "0.006158,-352.02,-560.62,1.00,noise,noise",
            "0.008160,280.0,115.0,0.00,pursuit,fixation",
        ],
    )
    r = read_hollywood2em(p)
    assert r.group == "003" and r.rate_hz == 500.0
    assert r.t_s[0] == 0.0 and r.t_s[1] == pytest.approx(0.001996)
    assert r.valid.tolist() == [True, True, False, False, False]
    assert r.x_deg[0] == pytest.approx(0.0) and r.y_deg[0] == pytest.approx(0.0)
    # 6 px at 475/528 mm per px, 600 mm away
    assert r.x_deg[1] == pytest.approx(math.degrees(math.atan(6 * 475 / 528 / 600)))
    assert r.coders["student"].tolist() == [FIX, SAC, UNDEF, UNDEF, PUR]
    assert r.coders["expert"].tolist() == [FIX, PUR, UNDEF, UNDEF, FIX]


def test_lookatpoint_reader(tmp_path: Path) -> None:
    p = write(
        tmp_path / "lookAtPoint_EL_S4.csv",
        "t_s,x_deg,y_deg,valid,label",
        [
            "0.0000,0.2344,-3.0908,1,fixation",
            "0.0010,0.5,-3.0,1,saccade",
            "0.0020,0.9,-2.9,1,pso",
            "0.0030,0.0,0.0,0,blink",
            "0.0040,0.0,0.0,0,unknown",
        ],
    )
    r = read_lookatpoint_el(p)
    assert r.group == "S4" and r.rate_hz == 1000.0
    assert r.x_deg[0] == pytest.approx(0.2344)
    assert r.valid.tolist() == [True, True, True, False, False]
    assert r.coders["expert"].tolist() == [FIX, SAC, PSO, BLINK, UNDEF]


def test_unknown_label_is_an_error(tmp_path: Path) -> None:
    p = write(tmp_path / "lookAtPoint_EL_S1.csv", "t_s,x_deg,y_deg,valid,label", ["0.0,0,0,1,drift"])
    with pytest.raises(ValueError, match="drift"):
        read_lookatpoint_el(p)


def test_lund_reader_uses_in_ref_and_both_coders(tmp_path: Path) -> None:
    p = write(
        tmp_path / "img" / "TH34_img_Europe.csv",
        "sample,t_us,pupil_c2,pupil_c3,x_px,y_px,label_MN,label_RA,label_MN_fixed,in_ref",
        [
            "0,1000000,19,20,512,384,1,1,1,1",
            "1,1002000,19,20,520,384,2,2,2,1",
            "2,1004000,19,20,0,0,5,,5,0",
        ],
    )
    r = read_lund(p)
    assert r.dataset == "lund2013/img" and r.group == "TH34" and r.rate_hz == 500.0
    assert r.scored.tolist() == [True, True, False]
    assert r.valid.tolist() == [True, True, False]
    assert r.x_deg[0] == pytest.approx(0.0)
    assert r.coders["MN"].tolist() == [FIX, SAC, BLINK]
    assert r.coders["RA"].tolist() == [FIX, SAC, UNDEF]
    assert read_dataset("lund2013", tmp_path)[0].name == "TH34_img_Europe"


# ---- scoring ---------------------------------------------------------------------------


def test_kappa_vs_coders_equals_lunds_for_two_coders() -> None:
    rng = np.random.default_rng(1)
    alg, mn, ra = (rng.integers(1, 5, 300).astype(np.int8) for _ in range(3))
    for code in (1, 2, 3, 4):
        assert kappa_vs_coders(alg, [mn, ra], code) == pytest.approx(lund_kappa(alg, mn, ra, code))


def test_events_and_iou_matching() -> None:
    lab = np.array([1, 1, 2, 2, 2, 1, 1, 1, 2, 2], dtype=np.int8)
    assert events_of(lab, 2).tolist() == [[2, 5], [8, 10]]
    assert events_of(lab, 2, np.array([True] * 9 + [False])).tolist() == [[2, 5], [8, 9]]
    ref = np.array([[2, 6], [9, 10]])
    alg = np.array([[2, 5], [6, 9]])
    # [2,5) vs [2,6): IoU 3/4 matches; [6,9) vs [9,10): no overlap
    assert match_events(alg, ref) == [(0, 0)]
    assert match_events(np.array([[0, 2]]), np.array([[0, 4]])) == [(0, 0)]  # IoU exactly 0.5
    assert match_events(np.array([[0, 2]]), np.array([[0, 5]])) == []


def recording(coders: dict[str, np.ndarray], group: str = "P1", rate: float = 100.0) -> EventRecording:
    n = len(next(iter(coders.values())))
    z = np.zeros(n)
    return EventRecording(
        "synthetic", f"{group}_rec", group, rate, np.arange(n) / rate, z, z,
        np.ones(n, bool), np.ones(n, bool), {k: np.asarray(v, np.int8) for k, v in coders.items()},
    )  # fmt: skip


def test_event_counts_f1_and_onset_errors() -> None:
    ref = np.array([1] * 10 + [2] * 5 + [1] * 10, dtype=np.int8)
    alg = np.array([1] * 11 + [2] * 5 + [1] * 9, dtype=np.int8)  # the saccade one sample (10 ms) late
    rec = recording({"a": ref, "b": ref})
    c = event_counts(rec, alg, SAC)
    assert (c.tp, c.fp, c.fn) == (2, 0, 0)
    assert c.f1 == 1.0
    assert c.onset_ms == pytest.approx([10.0, 10.0]) and c.offset_median_abs_ms == pytest.approx(10.0)
    assert math.isnan(EventCounts().f1)


def test_grouped_folds_hold_out_each_participant() -> None:
    lab = np.array([1] * 5 + [2] * 3 + [1] * 5, dtype=np.int8)
    recs = [recording({"a": lab}, g) for g in ("P1", "P2", "P1", "P3")]
    assert grouped_folds(recs) == [("P1", [0, 2]), ("P2", [1]), ("P3", [3])]
    seen: list[int] = []

    def fit(train: Sequence[EventRecording]) -> Labeller:
        seen.append(len(train))
        return lambda r: r.coders["a"]

    scores = run_folds(recs, fit, [FIX, SAC])
    assert seen == [2, 3, 3]
    assert scores.kappa_folds[SAC] == pytest.approx([1.0, 1.0, 1.0])
    assert scores.kappa_all[FIX] == pytest.approx(pooled_kappa(recs, [r.coders["a"] for r in recs], FIX))
    assert scores.events[SAC].tp == 4


# ---- the real data, when present ------------------------------------------------------


@pytest.mark.skipif(
    not all(p.is_dir() for p in DEFAULT_ROOTS.values()), reason="../shared/data (issue 15 dev data) is not here"
)
@pytest.mark.parametrize(
    ("name", "rate", "types"),
    [
        ("gazecom", 250.0, {FIX, SAC, PUR, UNDEF}),
        ("hollywood2em", 500.0, {FIX, SAC, PUR, UNDEF}),
        ("lookatpoint_el", 1000.0, {FIX, SAC, PSO, BLINK, UNDEF}),
        ("lund2013", 500.0, {FIX, SAC, PSO, PUR, BLINK, UNDEF}),
    ],
)
def test_one_real_recording(name: str, rate: float, types: set[int]) -> None:
    r = read_dataset(name, DEFAULT_ROOTS[name], limit=1)[0]
    assert len(r) > 1000
    assert 1.0 / float(np.median(np.diff(r.t_s))) == pytest.approx(rate, rel=0.01)
    assert r.rate_hz == rate
    assert r.valid.mean() > 0.8
    assert np.nanmax(np.abs(r.x_deg[r.valid])) < 60
    for labels in r.coders.values():
        counts = np.bincount(labels, minlength=7)
        assert set(np.flatnonzero(counts)) <= types
        assert 0.3 < counts[FIX] / len(r) < 0.98 or counts[PUR] / len(r) > 0.3
        assert 0.01 < counts[SAC] / len(r) < 0.3
