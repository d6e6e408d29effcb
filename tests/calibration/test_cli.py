from __future__ import annotations

import csv
import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.calibration import cli
from backend.calibration.csvio import GLINT_COLUMNS, HEAD_POSE_COLUMNS, OUTPUT_COLUMNS, TRAIN_COLUMNS
from backend.calibration.model import CalibrationData, GlintCorrected, HeadCorrected, load_model
from backend.calibration.trajectory import calibration_trajectory, validation_plan, validation_points
from backend.errors import CalibrationError, InputDataError
from backend.types import DEFAULT_WORK_VOLUME, PupilObs, Vec3
from sim.participant import NoiseParams, ParticipantParams, SimParticipant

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
WIDE = ",".join((*TRAIN_COLUMNS[:5], *GLINT_COLUMNS, *HEAD_POSE_COLUMNS, *TRAIN_COLUMNS[5:]))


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
        (
            WIDE + "\n0.0,1,2,3,4,1,,,,0,0,0,1,0,0,0,5,6,7\n",
            "line 2, column 'left_cr_y_px'.*left glint has one",
        ),
        (WIDE + "\n0.0,1,2,3,4,,,,,0,0,0,,,,,5,6,7\n", "line 2, column 'head_qw'.*3 of its 7 cells"),
        (WIDE + "\n0.0,1,2,3,4,,,,,0,0,0,0,0,0,0,5,6,7\n", "line 2: the head quaternion .* length 0, not 1"),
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


# -- glints and head pose (issue 14 part 4), on the simulated participant's physics glints ---------


def _xy(o: PupilObs) -> tuple[float, float]:
    return (o.x_px, o.y_px) if o.valid else (math.nan, math.nan)


def _cr(o: PupilObs) -> tuple[float, float]:
    return (o.cr_x_px, o.cr_y_px) if o.has_cr else (math.nan, math.nan)


def _head_row(sp: SimParticipant) -> list[float]:
    pose = sp.head_pose()
    q = Rotation.from_matrix(np.reshape(pose.rotation_head_to_world, (3, 3))).as_quat(scalar_first=True)
    return [*pose.position_cm, *q]


@pytest.fixture(scope="module")
def glint_session(tmp_path_factory):  # type: ignore[no-untyped-def]
    """TRAIN (glints and head pose) from a 45-s calibration path; then the head moves 0.5 mm
    sideways and 0.3 mm down, and INPUT (with glints) holds 6 validation fixations."""
    noise = dataclasses.replace(NoiseParams(), head_translation_sd_mm=0.0, head_rotation_sd_deg=0.0)
    sp = SimParticipant(ParticipantParams.sample(4, noise=noise), 4)
    rate = sp.camera_rate_hz
    rng = np.random.default_rng(3)
    traj = calibration_trajectory(DEFAULT_WORK_VOLUME, rng, target_duration_s=45.0)
    t = np.arange(int((1.0 + traj.duration_s) * rate)) / rate
    target = traj.positions_at(t - 1.0)
    cal, head = [], []
    for tt, p in zip(t, target, strict=True):
        cal.append(sp.step(float(tt), Vec3(*p)))
        head.append(_head_row(sp))
    rows = CalibrationData(
        t,
        np.array([_xy(s.left) for s in cal]),
        np.array([_xy(s.right) for s in cal]),
        target,
        np.array([_cr(s.left) for s in cal]),
        np.array([_cr(s.right) for s in cal]),
    )
    d = tmp_path_factory.mktemp("glints")
    write_train_csv(d / "train.csv", rows)
    write_train_csv(d / "train_head.csv", rows, head=np.array(head))
    sp.set_head_offset(Vec3(0.05, 0.0, -0.03))
    points = validation_points(DEFAULT_WORK_VOLUME, 6, rng, trajectory=traj)
    t0 = float(t[-1]) + 1.0 / rate
    plan = validation_plan(points, tuple(target[-1]), t0_s=t0)
    tv = t0 + np.arange(int(plan.trajectory.duration_s * rate)) / rate
    val = [
        sp.step(float(tt), Vec3(*p)) for tt, p in zip(tv, plan.trajectory.positions_at(tv - t0), strict=True)
    ]
    lv, rv = np.array([_xy(s.left) for s in val]), np.array([_xy(s.right) for s in val])
    write_input_csv(
        d / "input.csv",
        tv,
        lv,
        rv,
        np.array([_cr(s.left) for s in val]),
        np.array([_cr(s.right) for s in val]),
    )
    write_input_csv(d / "input_pupils.csv", tv, lv, rv)
    return d, tv, plan.windows


def _fixation_error_cm(out: Path, t: np.ndarray, windows) -> float:  # type: ignore[no-untyped-def]
    """Mean Euclidean error [cm] per validation fixation: the median of the OUT rows inside each
    scored window against its target (as ``evaluate_fixations`` scores a fixation)."""
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(t)
    xyz = np.array([[float(r[c]) if r[c] else math.nan for c in ("x_cm", "y_cm", "z_cm")] for r in rows])
    errors = []
    for w in windows:
        inside = (t >= w.start_s) & (t <= w.end_s) & np.all(np.isfinite(xyz), axis=1)
        # Most of a window's frames predicted (1.5 s scored: 180 frames at 120 Hz, 90 at 60 Hz).
        assert inside.sum() > 0.6 * (w.end_s - w.start_s) * (len(t) - 1) / (t[-1] - t[0])
        errors.append(np.linalg.norm(np.median(xyz[inside], axis=0) - np.array(tuple(w.target_xyz_cm))))
    return float(np.mean(errors))


def _cli(capsys, *argv: str) -> tuple[int, str, str]:  # type: ignore[no-untyped-def]
    status = cli.main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.fixture(scope="module")
def glint_models(glint_session):  # type: ignore[no-untyped-def]
    d, _, _ = glint_session
    glint = cli.run_fit(str(d / "train.csv"), str(d / "glint.model"), "poly", quiet=True)
    pupil = cli.run_fit(str(d / "train.csv"), str(d / "pupil.model"), "poly", inputs="pupil", quiet=True)
    return d / "glint.model", d / "pupil.model", glint, pupil


def test_a_train_file_with_glints_fits_a_glint_model_that_follows_a_head_that_moved(
    glint_session, glint_models, capsys
) -> None:  # type: ignore[no-untyped-def]
    d, tv, windows = glint_session
    glint_model, pupil_model, glint, pupil = glint_models
    assert glint["inputs"] == "pupil+cr" and glint["glint_share"] > 0.9
    assert pupil["inputs"] == "pupil"
    assert isinstance(load_model(glint_model.read_bytes()), GlintCorrected)
    assert not isinstance(load_model(pupil_model.read_bytes()), GlintCorrected)
    status, out, err = _cli(
        capsys, "predict", str(glint_model), str(d / "input.csv"), "--out", str(d / "g.csv")
    )
    assert status == 0, err
    # The pupil model is given the same INPUT: it ignores the glint columns, and says so.
    status, out, err = _cli(
        capsys, "predict", str(pupil_model), str(d / "input.csv"), "--out", str(d / "p.csv")
    )
    assert status == 0, err
    assert "glint columns ignored" in out
    glint_err = _fixation_error_cm(d / "g.csv", tv, windows)
    pupil_err = _fixation_error_cm(d / "p.csv", tv, windows)
    # 0.5 mm of head movement moves the pupils by ~5 px: centimetres for the pupil model.
    assert pupil_err > 2.0, pupil_err
    assert glint_err < 0.5 * pupil_err and glint_err < 1.5, (glint_err, pupil_err)


def test_fit_says_which_inputs_it_used(glint_session, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    d, _, _ = glint_session
    status, out, err = _cli(
        capsys, "fit", str(d / "train.csv"), "--method", "poly", "--out", str(tmp_path / "m")
    )
    assert status == 0, err
    assert "inputs: pupils and glints" in out
    status, out, err = _cli(
        capsys,
        "fit",
        str(d / "train.csv"),
        "--method",
        "poly",
        "--inputs",
        "pupil",
        "--out",
        str(tmp_path / "m"),
    )
    assert status == 0, err
    assert "inputs: pupils alone (--inputs pupil" in out


def test_the_head_pose_of_a_head_held_still_is_not_used_by_auto(glint_session, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """A chin-rest head (no drift here) teaches the head geometry nothing: auto says so and
    falls back to the glints."""
    d, _, _ = glint_session
    model = tmp_path / "head.model"
    status, out, err = _cli(capsys, "fit", str(d / "train_head.csv"), "--method", "poly", "--out", str(model))
    assert status == 0, err
    assert "head pose columns not used: the head moved only 0.00 cm" in out
    assert isinstance(load_model(model.read_bytes()), GlintCorrected)
    # Without head pose columns nothing is said about them.
    status, out, err = _cli(capsys, "fit", str(d / "train.csv"), "--method", "poly", "--out", str(model))
    assert status == 0 and "head pose" not in out + err


@pytest.fixture(scope="module")
def head_free_session(tmp_path_factory):  # type: ignore[no-untyped-def]
    """A participant without a chin rest, with motion capture on the head: TRAIN from a 60-s
    path with the head moving by cm; then the head moves by about 0.8 cm and 3 deg, and INPUT
    holds 6 validation fixations with the head pose."""
    sp = SimParticipant(ParticipantParams.sample(5).head_free_setup(), 5)
    rate = sp.camera_rate_hz
    rng = np.random.default_rng(8)
    traj = calibration_trajectory(DEFAULT_WORK_VOLUME, rng, target_duration_s=60.0)
    t = np.arange(int((1.0 + traj.duration_s) * rate)) / rate
    target = traj.positions_at(t - 1.0)

    def pose(tt: float) -> list[float]:
        h = sp.measure_head_pose(tt)
        return [*h.position_cm, *h.orientation_wxyz]

    cal, head = [], []
    for tt, p in zip(t, target, strict=True):
        cal.append(sp.step(float(tt), Vec3(*p)))
        head.append(pose(float(tt)))
    rows = CalibrationData(t, np.array([_xy(s.left) for s in cal]), np.array([_xy(s.right) for s in cal]), target)
    d = tmp_path_factory.mktemp("head")
    write_train_csv(d / "train.csv", rows, head=np.array(head))
    sp.set_head_offset(Vec3(0.5, -0.4, 0.5), Vec3(2.0, -1.5, 1.5))
    points = validation_points(DEFAULT_WORK_VOLUME, 6, rng, trajectory=traj)
    t0 = float(t[-1]) + 1.0 / rate
    plan = validation_plan(points, tuple(target[-1]), t0_s=t0)
    tv = t0 + np.arange(int(plan.trajectory.duration_s * rate)) / rate
    val, vhead = [], []
    for tt, p in zip(tv, plan.trajectory.positions_at(tv - t0), strict=True):
        val.append(sp.step(float(tt), Vec3(*p)))
        vhead.append(pose(float(tt)))
    lv, rv = np.array([_xy(s.left) for s in val]), np.array([_xy(s.right) for s in val])
    write_input_csv(d / "input.csv", tv, lv, rv, head=np.array(vhead))
    write_input_csv(d / "input_pupils.csv", tv, lv, rv)
    return d, tv, plan.windows


def test_pupils_with_the_head_pose_follow_a_head_that_moved_after_calibration(head_free_session, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    d, tv, windows = head_free_session
    head_model, plain_model = tmp_path / "head.model", tmp_path / "plain.model"
    status, out, err = _cli(capsys, "fit", str(d / "train.csv"), "--method", "poly", "--out", str(head_model))
    assert status == 0, err
    assert "inputs: pupils and the head pose" in out
    loaded = load_model(head_model.read_bytes())
    assert isinstance(loaded, HeadCorrected)
    status, _, err = _cli(
        capsys, "fit", str(d / "train.csv"), "--method", "poly", "--inputs", "pupil", "--out", str(plain_model)
    )
    assert status == 0, err
    out_head, out_plain = tmp_path / "head.csv", tmp_path / "plain.csv"
    assert _cli(capsys, "predict", str(head_model), str(d / "input.csv"), "--out", str(out_head))[0] == 0
    assert _cli(capsys, "predict", str(plain_model), str(d / "input.csv"), "--out", str(out_plain))[0] == 0
    with_head, pupils_only = _fixation_error_cm(out_head, tv, windows), _fixation_error_cm(out_plain, tv, windows)
    # A head that moved by a centimetre is tens of cm of gaze to pupils alone.
    assert pupils_only > 10.0 and with_head < 0.3 * pupils_only, (with_head, pupils_only)


def test_a_head_pose_model_refuses_input_without_the_head_pose(head_free_session, tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    d, _, _ = head_free_session
    model, out_csv = tmp_path / "head.model", tmp_path / "out.csv"
    assert _cli(capsys, "fit", str(d / "train.csv"), "--method", "poly", "--inputs", "pupil+head", "--out", str(model))[0] == 0
    status, _, err = _cli(capsys, "predict", str(model), str(d / "input_pupils.csv"), "--out", str(out_csv))
    assert status == 2
    assert "fitted with the head pose" in err and "head_qw" in err
    assert not out_csv.exists()


def _rewrite(src: Path, dst: Path, edit) -> Path:  # type: ignore[no-untyped-def]
    """``src`` as rows of cells, passed through ``edit(rows) -> rows``, written to ``dst``."""
    with open(src, newline="") as fh:
        rows = list(csv.reader(fh))
    with open(dst, "w", newline="") as fh:
        csv.writer(fh).writerows(edit(rows))
    return dst


def _drop_column(name: str):  # type: ignore[no-untyped-def]
    def edit(rows: list[list[str]]) -> list[list[str]]:
        k = rows[0].index(name)
        return [r[:k] + r[k + 1 :] for r in rows]

    return edit


def _scale_quaternion(line: int, factor: float):  # type: ignore[no-untyped-def]
    def edit(rows: list[list[str]]) -> list[list[str]]:
        cols = [rows[0].index(c) for c in ("head_qw", "head_qx", "head_qy", "head_qz")]
        for c in cols:
            rows[line - 1][c] = repr(float(rows[line - 1][c]) * factor)
        return rows

    return edit


@pytest.mark.parametrize(
    "source, edit, expected",
    [
        ("train.csv", _drop_column("right_cr_y_px"), ["glint columns", "right_cr_y_px", "or none of them"]),
        (
            "train_head.csv",
            _drop_column("head_qz"),
            ["head pose columns", "not head_qz", "Give all of head_x_cm"],
        ),
        ("train_head.csv", _scale_quaternion(40, 1.05), ["line 40", "length 1.05", "unit quaternion"]),
    ],
    ids=["half-filled glint group", "half-filled head pose group", "non-unit quaternion"],
)
def test_a_bad_train_file_exits_2_and_leaves_the_model_file_as_it_was(
    glint_session, tmp_path, capsys, source: str, edit, expected: list[str]
) -> None:  # type: ignore[no-untyped-def]
    d, _, _ = glint_session
    train = _rewrite(d / source, tmp_path / "train.csv", edit)
    model = tmp_path / "old.model"
    model.write_bytes(b"the model from yesterday")
    status, _out, err = _cli(capsys, "fit", str(train), "--method", "poly", "--out", str(model))
    assert status == 2
    assert err.startswith(f"error: {train}")
    for text in expected:
        assert text in err, (text, err)
    assert model.read_bytes() == b"the model from yesterday"
    assert not list(tmp_path.glob(".*.tmp"))


def _swap_rows(a: int, b: int):  # type: ignore[no-untyped-def]
    def edit(rows: list[list[str]]) -> list[list[str]]:
        rows[a - 1], rows[b - 1] = rows[b - 1], rows[a - 1]
        return rows

    return edit


@pytest.mark.parametrize(
    "source, edit, expected",
    [
        (
            "input_pupils.csv",
            None,
            [
                "none of the glint columns",
                "left_cr_x_px, left_cr_y_px, right_cr_x_px, right_cr_y_px",
                "fitted with glints",
            ],
        ),
        ("input.csv", _drop_column("left_cr_x_px"), ["some of the glint columns", "not left_cr_x_px"]),
        (
            "input.csv",
            _swap_rows(30, 31),
            ["line 31", "column 't_s'", "comes before", "sort the rows by t_s"],
        ),
    ],
    ids=["input without glints", "half-filled glint group", "decreasing t_s"],
)
def test_a_glint_model_refuses_an_input_without_glints_or_out_of_order_and_writes_nothing(
    glint_session, glint_models, tmp_path, capsys, source: str, edit, expected: list[str]
) -> None:  # type: ignore[no-untyped-def]
    d, _, _ = glint_session
    glint_model = glint_models[0]
    inp = d / source if edit is None else _rewrite(d / source, tmp_path / "input.csv", edit)
    out = tmp_path / "out.csv"
    out.write_text("yesterday's predictions\n")
    status, _out, err = _cli(capsys, "predict", str(glint_model), str(inp), "--out", str(out))
    assert status == 2
    for text in expected:
        assert text in err, (text, err)
    assert out.read_text() == "yesterday's predictions\n"
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_pupil_model_takes_rows_out_of_order_and_ignores_glint_columns(
    glint_session, glint_models, tmp_path, capsys
) -> None:  # type: ignore[no-untyped-def]
    d, _, _ = glint_session
    inp = _rewrite(d / "input.csv", tmp_path / "input.csv", _drop_column("left_cr_x_px"))
    inp = _rewrite(inp, tmp_path / "input2.csv", _swap_rows(30, 31))
    status, _out, err = _cli(
        capsys, "predict", str(glint_models[1]), str(inp), "--out", str(tmp_path / "o.csv")
    )
    assert status == 0, err
