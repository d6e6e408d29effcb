from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from backend.calibration import cli
from backend.calibration.csvio import OUTPUT_COLUMNS, TRAIN_COLUMNS
from backend.errors import CalibrationError, InputDataError

from .synth import write_input_csv, write_train_csv

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def files(tmp_path_factory, rows, validation):  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("cli")
    train = d / "train.csv"
    write_train_csv(train, rows)
    rec, _ = validation
    inp = d / "input.csv"
    write_input_csv(inp, rec.t_s, rec.left_xy_px, rec.right_xy_px)
    return d, train, inp, rec


@pytest.mark.parametrize("method", ["gp", "poly"])
def test_fit_and_predict_functions(files, method: str) -> None:  # type: ignore[no-untyped-def]
    d, train, inp, rec = files
    model = d / f"model.{method}"
    summary = cli.run_fit(str(train), str(model), method, quiet=True)
    assert model.is_file() and summary["points"] > 500
    out = d / f"out_{method}.csv"
    n = cli.run_predict(str(model), str(inp), str(out), quiet=True)
    with open(out, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == list(OUTPUT_COLUMNS)
    assert len(rows) - 1 == n == len(rec.t_s)
    missing = ~(np.all(np.isfinite(rec.left_xy_px), axis=1) & np.all(np.isfinite(rec.right_xy_px), axis=1))
    for i in np.flatnonzero(missing)[:5]:
        assert rows[i + 1][1:] == [""] * 6
    ok = int(np.flatnonzero(~missing)[0])
    assert all(c != "" for c in rows[ok + 1][1:4])
    if method == "gp":
        assert all(c != "" for c in rows[ok + 1][4:])
    else:
        assert rows[ok + 1][4:] == ["", "", ""]
    assert not list(d.glob(".*.tmp"))


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "backend.calibration.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=300,
    )


@pytest.mark.slow
def test_subprocess_round_trip(files) -> None:  # type: ignore[no-untyped-def]
    d, train, inp, _ = files
    r = _run("fit", str(train), "--method", "poly", "--out", str(d / "sub.model"), cwd=d)
    assert r.returncode == 0, r.stderr
    assert "fitted poly" in r.stdout
    r = _run("predict", str(d / "sub.model"), str(inp), "--out", str(d / "sub.csv"), cwd=d)
    assert r.returncode == 0, r.stderr
    assert (d / "sub.csv").is_file()


def _bad(tmp: Path, name: str, text: str) -> Path:
    p = tmp / name
    p.write_text(text)
    return p


HEADER = ",".join(TRAIN_COLUMNS)


@pytest.mark.parametrize(
    "content, match",
    [
        ("", "empty"),
        ("t_s,left_x_px\n1,2\n", "missing column"),
        (HEADER + "\n0.0,1,2,3,4,5,6\n", "line 2.*expected 8 cells"),
        (HEADER + "\n0.0,1,2,3,4,5,6,7\n0.1,abc,2,3,4,5,6,7\n", "line 3, column 'left_x_px'.*not a number"),
        (HEADER + "\n0.0,1,2,3,4,,6,7\n", "line 2, column 'target_x_cm'.*empty"),
        (HEADER + "\n0.0,1,2,3,4,nan,6,7\n", "line 2, column 'target_x_cm'"),
        (HEADER + "\n,1,2,3,4,5,6,7\n", "line 2, column 't_s'"),
        (HEADER + "\n0.0,1,,3,4,5,6,7\n", "line 2, column 'left_y_px'.*one coordinate"),
        (HEADER + "\n0.0,1,2,3,4,5,6,7\n0.0,1,2,3,4,5,6,7\n", "line 3, column 't_s'.*does not come after"),
        (HEADER + "\n0.0,1,2,3,inf,5,6,7\n", "not a finite number"),
        (HEADER + ",t_s\n0.0,1,2,3,4,5,6,7,8\n", "repeats the column"),
    ],
)
def test_bad_train_files(tmp_path: Path, content: str, match: str) -> None:
    train = _bad(tmp_path, "bad.csv", content)
    out = tmp_path / "model.out"
    with pytest.raises(InputDataError, match=match):
        cli.run_fit(str(train), str(out), "gp", quiet=True)
    assert not out.exists() and not list(tmp_path.glob(".*.tmp"))


def test_too_few_valid_rows_is_a_calibration_error(tmp_path: Path) -> None:
    lines = (
        [HEADER]
        + [f"{i / 120:.5f},,,3,4,5,6,7" for i in range(200)]
        + [f"{(200 + i) / 120:.5f},1,2,3,4,5,6,7" for i in range(10)]
    )
    train = _bad(tmp_path, "few.csv", "\n".join(lines) + "\n")
    with pytest.raises(CalibrationError, match="only 10 of 210 rows have both pupils"):
        cli.run_fit(str(train), str(tmp_path / "m"), "gp", quiet=True)
    assert not (tmp_path / "m").exists()


@pytest.mark.slow
def test_exit_codes_and_messages_in_a_subprocess(tmp_path: Path, files) -> None:  # type: ignore[no-untyped-def]
    d, _, inp, _ = files
    bad = _bad(tmp_path, "bad.csv", HEADER + "\n0.0,1,2,3,4,5,6,7\n0.1,x,2,3,4,5,6,7\n")
    r = _run("fit", str(bad), "--out", str(tmp_path / "m"), cwd=tmp_path)
    assert r.returncode == 2
    assert "line 3" in r.stderr and "left_x_px" in r.stderr
    assert not (tmp_path / "m").exists()
    r = _run("fit", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "m"), cwd=tmp_path)
    assert r.returncode == 2 and "file not found" in r.stderr
    # A corrupt model file.
    (tmp_path / "corrupt.model").write_bytes(b"PK\x03\x04 not really")
    r = _run(
        "predict", str(tmp_path / "corrupt.model"), str(inp), "--out", str(tmp_path / "o.csv"), cwd=tmp_path
    )
    assert r.returncode == 1 and "corrupt" in r.stderr
    assert not (tmp_path / "o.csv").exists()
    # Predict input with a bad cell: no partial output.
    model = d / "model.poly"
    if not model.exists():
        cli.run_fit(str(files[1]), str(model), "poly", quiet=True)
    badin = _bad(
        tmp_path, "in.csv", "t_s,left_x_px,left_y_px,right_x_px,right_y_px\n0,1,2,3,4\n0.1,1,2,3,four\n"
    )
    r = _run("predict", str(model), str(badin), "--out", str(tmp_path / "o.csv"), cwd=tmp_path)
    assert r.returncode == 2 and "line 3" in r.stderr and "right_y_px" in r.stderr
    assert not (tmp_path / "o.csv").exists() and not list(tmp_path.glob(".*.tmp"))
    # Output into a directory that does not exist.
    r = _run("predict", str(model), str(inp), "--out", str(tmp_path / "no" / "o.csv"), cwd=tmp_path)
    assert r.returncode == 2 and "does not exist" in r.stderr


def test_register_adds_the_commands() -> None:
    import argparse

    parser = argparse.ArgumentParser(prog="vergence")
    sub = parser.add_subparsers(dest="command", required=True)
    cli.register(sub)
    args = parser.parse_args(["calibration", "fit", "a.csv", "--method", "poly", "--out", "m"])
    assert args.func is cli._cmd_fit and args.method == "poly"
    args = parser.parse_args(["calibration", "predict", "m", "in.csv", "--out", "o.csv"])
    assert args.func is cli._cmd_predict
