"""``vergence events``: labels land where a synthetic trace puts its events; bad input
is refused with exit 2, a message on stderr and no output file."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from backend.cli import main
from backend.gaze import cli as gaze_cli
from backend.gaze.detection import METHODS
from backend.gaze.labels import LABEL_TEXT

RATE = 500.0
SCREEN_PX = (1024.0, 768.0)
SCREEN_CM = (38.0, 30.0)
DISTANCE_CM = 67.0
GEOMETRY = [
    "--screen-px", *map(str, SCREEN_PX), "--screen-cm", *map(str, SCREEN_CM), "--distance-cm", str(DISTANCE_CM)
]


@dataclass(frozen=True)
class Trace:
    t: np.ndarray
    x: np.ndarray  # deg
    y: np.ndarray
    spans: dict[str, slice]  # the true event of each stretch


def _trace() -> Trace:
    """500 Hz, degrees: fixation, a 10 deg saccade (minimum-jerk, 43 ms: 2.2 ms/deg + 21 ms,
    peak ~440 deg/s), fixation, 300 ms of data loss, fixation, 10 deg/s pursuit, fixation."""
    rng = np.random.default_rng(7)
    parts: list[tuple[str, np.ndarray]] = []
    parts.append(("fix1", np.full(200, -6.0)))
    n_sac = int(round(0.043 * RATE))
    s = np.arange(1, n_sac + 1) / n_sac
    parts.append(("saccade", -6.0 + 10.0 * (10 * s**3 - 15 * s**4 + 6 * s**5)))
    parts.append(("fix2", np.full(300, 4.0)))
    parts.append(("gap", np.full(150, np.nan)))
    parts.append(("fix3", np.full(200, 4.0)))
    parts.append(("pursuit", 4.0 + 10.0 * np.arange(1, 401) / RATE))
    parts.append(("fix4", np.full(200, 12.0)))
    spans: dict[str, slice] = {}
    i = 0
    for name, seg in parts:
        spans[name] = slice(i, i + len(seg))
        i += len(seg)
    x = np.concatenate([seg for _, seg in parts])
    lost = ~np.isfinite(x)
    x = x + np.where(lost, 0.0, rng.normal(0.0, 0.01, len(x)))
    y = np.where(lost, np.nan, 1.0 + rng.normal(0.0, 0.01, len(x)))
    return Trace(np.arange(len(x)) / RATE, x, y, spans)


def _deg_to_px(ax: np.ndarray, ay: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of the detector's flat-screen conversion (azimuth, then elevation)."""
    d = DISTANCE_CM
    xc = d * np.tan(np.radians(ax))
    yc = np.tan(np.radians(ay)) * np.sqrt(xc * xc + d * d)
    return xc * SCREEN_PX[0] / SCREEN_CM[0] + SCREEN_PX[0] / 2, yc * SCREEN_PX[1] / SCREEN_CM[1] + SCREEN_PX[1] / 2


def _cell(v: float) -> str:
    return "" if not math.isfinite(v) else repr(float(v))


def _write(path: Path, header: Sequence[str], rows: Sequence[Sequence[object]]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
    return path


def _write_trace(path: Path, tr: Trace, *, px: bool = False, times: bool = True) -> Path:
    x, y = _deg_to_px(tr.x, tr.y) if px else (tr.x, tr.y)
    rows = [[_cell(t) if times else "", _cell(a), _cell(b)] for t, a, b in zip(tr.t, x, y, strict=True)]
    return _write(path, ("t_s", "x", "y"), rows)


def _read_out(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([float(r[0]) for r in rows[1:]]), np.array([r[1] for r in rows[1:]])


def _share(labels: np.ndarray, span: slice, name: str, trim: float = 0.0) -> float:
    n = span.stop - span.start
    cut = int(n * trim)
    part = labels[span.start + cut : span.stop - cut]
    return float(np.mean(part == name))


@pytest.fixture(scope="module")
def trace() -> Trace:
    return _trace()


@pytest.fixture(scope="module")
def deg_labels(trace: Trace, tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    d = tmp_path_factory.mktemp("deg")
    inp = _write_trace(d / "in.csv", trace)
    assert main(["events", str(inp), "--rate-hz", "500", "--deg", "--out", str(d / "out.csv")]) == 0
    header, t, labels = _read_out(d / "out.csv")
    assert header == ["t_s", "label"]
    assert len(labels) == len(trace.t)
    np.testing.assert_allclose(t, trace.t, rtol=0, atol=1e-12)
    return labels


def test_best_labels_land_on_the_events(trace: Trace, deg_labels: np.ndarray) -> None:
    sp = trace.spans
    assert set(deg_labels) <= set(LABEL_TEXT.values())
    assert _share(deg_labels, sp["saccade"], "saccade") >= 0.8
    for fix in ("fix1", "fix2", "fix3", "fix4"):
        assert _share(deg_labels, sp[fix], "fixation", trim=0.25) == 1.0, fix
    assert _share(deg_labels, sp["gap"], "blink") == 1.0
    assert _share(deg_labels, sp["pursuit"], "pursuit", trim=0.25) == 1.0
    assert _share(deg_labels, sp["pursuit"], "pursuit") >= 0.85
    assert "saccade" not in deg_labels[sp["pursuit"]]


def test_screen_geometry_gives_the_labels_of_degrees(
    trace: Trace, deg_labels: np.ndarray, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    inp = _write_trace(tmp_path / "px.csv", trace, px=True)
    out = tmp_path / "out.csv"
    assert main(["events", str(inp), "--rate-hz", "500", *GEOMETRY, "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "warning" not in cap.err
    assert "screen 1024x768 px, 38x30 cm at 67 cm" in cap.out
    _, _, labels = _read_out(out)
    assert len(labels) == len(deg_labels)
    assert np.mean(labels == deg_labels) >= 0.98


def test_summary_line_and_pixel_warning(trace: Trace, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inp = _write_trace(tmp_path / "px.csv", trace, px=True)
    out = tmp_path / "out.csv"
    assert main(["events", str(inp), "--rate-hz", "500", "--method", "ivt", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "warning: no screen geometry given" in cap.err
    lines = cap.out.strip().splitlines()
    assert len(lines) == 1
    summary = lines[0]
    assert f"{len(trace.t)} samples" in summary and "ivt" in summary and "pixels" in summary
    for name in gaze_cli.LABEL_ORDER:
        assert f"{name} " in summary


@pytest.mark.parametrize("method", ["ivt", "idt", "dwell"])
def test_other_methods_write_one_label_per_row(trace: Trace, tmp_path: Path, method: str) -> None:
    inp = _write_trace(tmp_path / "in.csv", trace)
    out = tmp_path / "out.csv"
    assert main(["events", str(inp), "--rate-hz", "500", "--deg", "--method", method, "--out", str(out)]) == 0
    header, _, labels = _read_out(out)
    assert header == ["t_s", "label"] and len(labels) == len(trace.t)
    assert set(labels) <= set(LABEL_TEXT.values())
    assert np.all(labels[trace.spans["gap"]] == "blink")
    assert _share(labels, trace.spans["saccade"], "saccade") >= 0.4
    assert _share(labels, trace.spans["fix2"], "fixation", trim=0.25) == 1.0


def test_method_choices_match_the_detector() -> None:
    assert set(gaze_cli.METHOD_CHOICES) == set(METHODS)


def test_empty_time_column_uses_the_rate(trace: Trace, tmp_path: Path, deg_labels: np.ndarray) -> None:
    inp = _write_trace(tmp_path / "in.csv", trace, times=False)
    out = tmp_path / "out.csv"
    assert main(["events", str(inp), "--rate-hz", "500", "--deg", "--out", str(out)]) == 0
    _, t, labels = _read_out(out)
    np.testing.assert_array_equal(t, np.arange(len(trace.t)) / RATE)
    np.testing.assert_array_equal(labels, deg_labels)


def test_some_empty_times_are_filled_from_the_neighbours(tmp_path: Path) -> None:
    times = ["", "", "10.0", "10.002", "", "", "10.008", ""]
    rows = [[tt, "1.0", "2.0"] for tt in times]
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), rows)
    out = tmp_path / "out.csv"
    assert main(["events", str(inp), "--rate-hz", "500", "--deg", "--out", str(out)]) == 0
    _, t, _ = _read_out(out)
    np.testing.assert_allclose(t, [9.996, 9.998, 10.0, 10.002, 10.004, 10.006, 10.008, 10.010], atol=1e-9)


def test_bom_free_column_order_extra_columns_valid_and_zero_loss(tmp_path: Path) -> None:
    n = 100
    rows = []
    for i in range(n):
        lost_valid = 20 <= i < 40
        lost_zero = 60 <= i < 80
        x, y = ("0", "0") if lost_zero else (f"{0.01 * (i % 3):.3f}", "0.5")
        rows.append([f"{i}", "0" if lost_valid else "true", y, x, f"{i / RATE!r}"])
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="", encoding="utf-8-sig") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "valid", "y", "x", "t_s"])
        w.writerows(rows)
    out = tmp_path / "out.csv"
    assert main(["events", str(inp), "--rate-hz", "500", "--deg", "--out", str(out)]) == 0
    _, _, labels = _read_out(out)
    assert np.all(labels[20:40] == "blink")
    assert np.all(labels[62:78] == "fixation")  # 0,0 is a position unless --zero-is-loss
    assert main(["events", str(inp), "--rate-hz", "500", "--deg", "--zero-is-loss", "--out", str(out)]) == 0
    _, _, labels = _read_out(out)
    assert np.all(labels[20:40] == "blink") and np.all(labels[60:80] == "blink")


def test_zero_zero_is_loss_by_default_for_pixels_only(tmp_path: Path) -> None:
    rows = [[f"{i / RATE!r}", "0" if 60 <= i < 80 else "512", "0" if 60 <= i < 80 else "384"] for i in range(150)]
    inp = tmp_path / "in.csv"
    with open(inp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "x", "y"])
        w.writerows(rows)
    out = tmp_path / "out.csv"
    screen = ["--screen-px", "1024", "768", "--screen-cm", "38", "30", "--distance-cm", "67"]
    assert main(["events", str(inp), "--rate-hz", "500", *screen, "--out", str(out)]) == 0
    assert np.all(_read_out(out)[2][60:80] == "blink")
    assert main(["events", str(inp), "--rate-hz", "500", *screen, "--keep-zero", "--out", str(out)]) == 0
    assert not np.any(_read_out(out)[2][60:80] == "blink")
    assert main(["events", str(inp), "--rate-hz", "500", "--keep-zero", "--zero-is-loss", "--out", str(out)]) == 2


@pytest.mark.slow
def test_console_entry_runs_in_a_subprocess(trace: Trace, tmp_path: Path, deg_labels: np.ndarray) -> None:
    inp = _write_trace(tmp_path / "in.csv", trace)
    out = tmp_path / "out.csv"
    cmd = [sys.executable, "-m", "backend.cli", "events", str(inp), "--rate-hz", "500", "--deg", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=Path(__file__).parents[2])
    assert proc.returncode == 0, proc.stderr
    assert "labelled" in proc.stdout
    _, _, labels = _read_out(out)
    np.testing.assert_array_equal(labels, deg_labels)
    bad = subprocess.run(
        [*cmd[:4], str(tmp_path / "missing.csv"), *cmd[5:]], capture_output=True, text=True, timeout=120,
        cwd=Path(__file__).parents[2],
    )
    assert bad.returncode == 2 and "error:" in bad.stderr and "file not found" in bad.stderr


# ---- bad input: exit 2, a message on stderr, no output --------------------------------------


def _good_rows(n: int = 50) -> list[list[str]]:
    return [[repr(i / RATE), "1.0", "2.0"] for i in range(n)]


def _expect_refusal(
    capsys: pytest.CaptureFixture[str], out: Path, argv: list[str], *needles: str
) -> str:
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, err
    assert err.startswith("error: "), err
    for needle in needles:
        assert needle in err, err
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]  # no temp file left
    return err


def _argv(inp: Path, out: Path, *extra: str) -> list[str]:
    return ["events", str(inp), "--rate-hz", "500", *(extra or ("--deg",)), "--out", str(out)]


def test_missing_column(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "gaze_y"), _good_rows())
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "line 1", "missing column(s) y")


def test_missing_time_column_says_it_may_be_empty(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inp = _write(tmp_path / "in.csv", ("x", "y"), [r[1:] for r in _good_rows()])
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "missing column(s) t_s", "left empty")


def test_non_numeric_cell_names_line_and_column(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = _good_rows()
    rows[9][1] = "1,5"  # a decimal comma; the csv writer quotes it
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), rows)
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "line 11", "column 'x'", "'1,5' is not a number")


def test_bad_valid_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = [[*r, "1"] for r in _good_rows()]
    rows[4][3] = "maybe"
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y", "valid"), rows)
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "line 6", "column 'valid'")


def test_decreasing_time(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = _good_rows()
    rows[20][0] = rows[18][0]
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), rows)
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "line 22", "column 't_s'", "increasing")


def test_filled_times_that_overrun_the_next_given_time(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = _good_rows()
    rows[11][0] = rows[12][0] = ""  # filled as 0.022, 0.024 (lines 13, 14); line 15 says 0.024
    rows[13][0] = repr(12 / RATE)
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), rows)
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "line 15", "filled in", "line 13")


def test_header_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), [])
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "no samples")


def test_empty_and_unreadable_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.csv"
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    _expect_refusal(capsys, out, _argv(empty, out), "the file is empty")
    binary = tmp_path / "bin.csv"
    binary.write_bytes(b"t_s,x,y\n\xff\xfe\x00,1,2\n")
    _expect_refusal(capsys, out, _argv(binary, out), "not a UTF-8")
    _expect_refusal(capsys, out, _argv(tmp_path / "nope.csv", out), "file not found")
    _expect_refusal(capsys, out, _argv(tmp_path, out), "is a directory")


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (("--screen-px", "1024", "768", "--distance-cm", "67"), "without --screen-cm"),
        (("--screen-cm", "38", "30"), "without --screen-px, --distance-cm"),
        (("--deg", "--distance-cm", "67"), "--deg and --distance-cm"),
        (("--deg", *GEOMETRY), "--deg and --screen-px, --screen-cm, --distance-cm"),
        (("--screen-px", "1024", "768", "--screen-cm", "38", "30", "--distance-cm", "0"), "positive"),
    ],
)
def test_bad_geometry(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: tuple[str, ...], needle: str
) -> None:
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), _good_rows())
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out, *extra), needle)


def test_wrong_rate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = [[repr(i / 250.0), "1.0", "2.0"] for i in range(50)]
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), rows)
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "rate looks wrong", "250 Hz", "--rate-hz 250")


def test_times_in_milliseconds_get_a_hint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = [[repr(i * 2.0), "1.0", "2.0"] for i in range(50)]
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), rows)
    out = tmp_path / "out.csv"
    _expect_refusal(capsys, out, _argv(inp, out), "milliseconds")


def test_rate_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), _good_rows())
    out = tmp_path / "out.csv"
    argv = _argv(inp, out)
    argv[3] = "0"
    _expect_refusal(capsys, out, argv, "--rate-hz")


def test_output_directory_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), _good_rows())
    out = tmp_path / "no_such_dir" / "out.csv"
    status = main(_argv(inp, out))
    err = capsys.readouterr().err
    assert status == 2 and "does not exist" in err and not out.parent.exists()


def test_output_is_the_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), _good_rows())
    before = inp.read_bytes()
    assert main(_argv(inp, inp)) == 2
    assert "is the input file" in capsys.readouterr().err
    assert inp.read_bytes() == before


def test_existing_output_is_left_untouched_on_failure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rows = _good_rows()
    rows[30][2] = "oops"
    inp = _write(tmp_path / "in.csv", ("t_s", "x", "y"), rows)
    out = tmp_path / "out.csv"
    out.write_text("t_s,label\n0.0,fixation\n")
    before = out.read_bytes()
    assert main(_argv(inp, out)) == 2
    assert "line 32" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv", "out.csv"]
