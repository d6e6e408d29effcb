"""``vergence sim reach``: the trace's format, one row per control step, and the bad-input exits
(status 2, a message saying where the allowed space is, no output file, no temporary left over).

Short reaches on the builtin model, in process through ``backend.cli.main``.
"""

from __future__ import annotations

import csv
import pathlib

import numpy as np
import pytest

from backend.cli import main as vergence
from backend.runtime.reach_cli import HEADER
from sim.panda_model import HOME_CUFF_M


def _run(tmp_path: pathlib.Path, *args: str, out: str = "trace.csv") -> tuple[int, pathlib.Path]:
    path = tmp_path / out
    status = vergence(["sim", "reach", "--model", "builtin", *args, "--trace", str(path)])
    return status, path


def test_reach_writes_one_row_per_control_step(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    goal = (0.45, 0.0, 0.22)
    status, path = _run(tmp_path, "--to", *map(str, goal), "--duration-s", "0.8", "--hold-s", "0.2")
    assert status == 0
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER == "t_s,ee_x_m,ee_y_m,ee_z_m,des_x_m,des_y_m,des_z_m,tau_ratio_max"
    rows = np.array([[float(v) for v in r] for r in csv.reader(lines[1:])])
    assert rows.shape == (1001, 8)  # (0.8 + 0.2) s at 1 kHz, both ends included
    np.testing.assert_allclose(np.diff(rows[:, 0]), 0.001, atol=1e-9)
    assert rows[0, 0] == 0.0 and rows[-1, 0] == pytest.approx(1.0)
    np.testing.assert_allclose(rows[0, 4:7], HOME_CUFF_M, atol=1e-5)  # desired starts at home
    np.testing.assert_allclose(rows[800:, 4:7], np.tile(goal, (201, 1)), atol=1e-6)  # and holds the goal
    assert np.linalg.norm(rows[-1, 1:4] - goal) < 0.005  # final error within 5 mm under the 1.75 kg load
    assert np.all((rows[:, 7] > 0.0) & (rows[:, 7] <= 1.0))
    # Desired speed: a quintic, zero at both ends, peak 1.875 d / T.
    speed = np.linalg.norm(np.diff(rows[:, 4:7], axis=0), axis=1) / 0.001
    d = float(np.linalg.norm(np.array(goal) - HOME_CUFF_M))
    assert speed[0] < 1e-3 and speed[799:].max() < 1e-6
    assert speed.max() == pytest.approx(1.875 * d / 0.8, rel=0.01)
    out = capsys.readouterr().out
    assert "final error" in out and str(path) in out
    assert [p.name for p in tmp_path.iterdir()] == ["trace.csv"]


def test_default_duration_comes_from_the_speed_limit(tmp_path: pathlib.Path) -> None:
    status, path = _run(tmp_path, "--to", "0.40", "0.10", "0.25", "--hold-s", "0")
    assert status == 0
    n_rows = len(path.read_text().splitlines()) - 1
    # 5 cm at a 0.25 m/s peak: 1.875 * 0.05 / 0.25 = 0.375 s
    assert n_rows == round(0.375 / 0.001) + 1


@pytest.mark.parametrize(
    ("to", "why"),
    [
        (("0.0", "0.0", "0.3"), "behind or beside the base"),
        (("0.5", "0.0", "0.0"), "outside z"),
        (("1.2", "0.0", "0.3"), "reach from the shoulder"),
        (("0.8", "0.0", "0.3"), "cannot be reached"),
        (("nan", "0.0", "0.3"), "finite"),
    ],
)
def test_a_target_outside_the_allowed_space_exits_2_without_output(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], to: tuple[str, str, str], why: str
) -> None:
    status, path = _run(tmp_path, "--to", *to)
    assert status == 2
    err = capsys.readouterr().err
    assert why in err
    if why != "finite":
        assert "allowed space is" in err
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary left behind


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (("--load-kg", "5"), "--load-kg"),
        (("--load-kg", "-1"), "--load-kg"),
        (("--duration-s", "0"), "--duration-s"),
        (("--duration-s", "0.1"), "over the 0.25 m/s limit"),
        (("--hold-s", "-1"), "--hold-s"),
    ],
)
def test_bad_load_or_duration_exits_2_without_output(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], args: tuple[str, str], why: str
) -> None:
    status, path = _run(tmp_path, "--to", "0.5", "0.1", "0.2", *args)
    assert status == 2
    assert why in capsys.readouterr().err
    assert not path.exists()


def test_an_unwritable_output_path_exits_2(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status, _ = _run(tmp_path, "--to", "0.5", "0.1", "0.2", out="missing/trace.csv")
    assert status == 2
    assert "does not exist" in capsys.readouterr().err
    status, _ = _run(tmp_path, "--to", "0.5", "0.1", "0.2", out=".")
    assert status == 2


def test_a_failed_run_leaves_an_existing_trace_untouched(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "trace.csv"
    path.write_text("old\n")
    status, _ = _run(tmp_path, "--to", "0.1", "0.0", "0.3")
    assert status == 2
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["trace.csv"]
