"""``vergence pupil IMAGE... --out OUT.csv``: one row per image in the order given, the exact
header, 0-based centres near the rendered truth, the glint's centre (empty where none), empty
cells where no pupil was found; bad
input exits 2 naming the file, and writes nothing."""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.gaze import pupil_cli
from backend.gaze.pupil_cli import main
from sim.eye_images import DEFAULT_LED_MM, EyeImageParams, render_eye

HEADER = ["image", "x_px", "y_px", "major_px", "minor_px", "angle_deg", "confidence", "cr_x_px", "cr_y_px"]


def _eye(closed: bool = False, seed: int = 0) -> tuple[np.ndarray, tuple[float, float]]:
    p = EyeImageParams(pupil_radius_px=14.0, yaw_deg=10.0, closed=closed, glints=())
    img, truth = render_eye(p, np.random.default_rng(seed))
    return img, (truth.x_px, truth.y_px)


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        return list(csv.reader(fh))


def test_one_row_per_image_in_order_with_empty_cells_for_no_pupil(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    open_img, (tx, ty) = _eye()
    closed_img, _ = _eye(closed=True)
    (tmp_path / "eyes").mkdir()
    cv2.imwrite(str(tmp_path / "eyes" / "b_open.png"), open_img)
    cv2.imwrite(str(tmp_path / "eyes" / "a_closed.jpg"), closed_img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(tmp_path / "eyes" / "c_colour.bmp"), cv2.cvtColor(open_img, cv2.COLOR_GRAY2BGR))
    monkeypatch.chdir(tmp_path)
    images = ["eyes/b_open.png", "eyes/a_closed.jpg", "./eyes/c_colour.bmp"]
    assert main([*images, "--out", "out.csv"]) == 0
    assert "pupil found in 2 of 3 images" in capsys.readouterr().out
    text = (tmp_path / "out.csv").read_text()
    assert text.startswith("image,x_px,y_px,major_px,minor_px,angle_deg,confidence,cr_x_px,cr_y_px\n")
    rows = _rows(tmp_path / "out.csv")
    assert rows[0] == HEADER
    assert [r[0] for r in rows[1:]] == images  # the paths as given, in the order given
    assert rows[2] == ["eyes/a_closed.jpg", *[""] * 8]
    for r in (rows[1], rows[3]):
        x, y, major, minor, angle, conf = map(float, r[1:7])
        assert r[7:] == ["", ""]  # no LED in these images: no glint
        assert math.hypot(x - tx, y - ty) < 0.5  # 0-based pixel centres
        assert major >= minor > 0 and 0 <= angle < 180 and 0 <= conf <= 1
        assert major == pytest.approx(28.0, abs=1.5)


def test_the_glint_columns_give_the_led_reflection_and_stay_empty_without_one(tmp_path: Path) -> None:
    lit = EyeImageParams(pupil_radius_px=14.0, yaw_deg=10.0, glints=(), led_mm=DEFAULT_LED_MM)
    img, truth = render_eye(lit, np.random.default_rng(1))
    assert math.isfinite(truth.cr_x_px)
    dark, _ = _eye()
    cv2.imwrite(str(tmp_path / "lit.png"), img)
    cv2.imwrite(str(tmp_path / "dark.png"), dark)
    out = tmp_path / "o.csv"
    assert main([str(tmp_path / "lit.png"), str(tmp_path / "dark.png"), "--out", str(out)]) == 0
    rows = _rows(out)
    assert rows[0][-2:] == ["cr_x_px", "cr_y_px"]
    cr_x, cr_y = float(rows[1][7]), float(rows[1][8])
    assert math.hypot(cr_x - truth.cr_x_px, cr_y - truth.cr_y_px) < 0.5
    assert math.hypot(float(rows[1][1]) - truth.x_px, float(rows[1][2]) - truth.y_px) < 0.5
    assert rows[2][1] != "" and rows[2][7:] == ["", ""]  # a pupil, but no glint


def test_threshold_and_roi_options(tmp_path: Path) -> None:
    img, (tx, ty) = _eye()
    cv2.imwrite(str(tmp_path / "e.png"), img)
    out = tmp_path / "o.csv"
    roi = [str(int(tx) - 40), str(int(ty) - 40), "80", "80"]
    assert main([str(tmp_path / "e.png"), "--out", str(out), "--threshold", "60", "--roi", *roi]) == 0
    row = _rows(out)[1]
    assert math.hypot(float(row[1]) - tx, float(row[2]) - ty) < 0.5
    # an ROI away from the pupil: the row is there with empty cells
    assert main([str(tmp_path / "e.png"), "--out", str(out), "--roi", "0", "0", "40", "40"]) == 0
    assert _rows(out)[1][1:] == [""] * 8


def test_bad_input_exits_2_naming_the_file_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    img, _ = _eye()
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), img)
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image at all")
    out = tmp_path / "out.csv"
    for bad, says in (
        (str(tmp_path / "missing.png"), "missing.png: does not exist"),
        (str(junk), "junk.png: is not a readable image"),
        (str(tmp_path), "is a folder"),
    ):
        assert main([str(good), bad, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert says in err
        assert not out.exists()
    # an existing OUT is left as it was
    out.write_text("keep me\n")
    assert main([str(junk), "--out", str(out)]) == 2
    assert out.read_text() == "keep me\n"
    # bad options: argparse's exit 2 / our own
    with pytest.raises(SystemExit) as exc:
        main([str(good), "--out", str(out), "--threshold", "400"])
    assert exc.value.code == 2
    assert main([str(good), "--out", str(tmp_path / "nodir" / "o.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main([str(good), "--out", str(out), "--roi", "0", "0", "4", "4"]) == 2
    assert "roi" in capsys.readouterr().err
    assert main([str(good), "--out", str(out), "--roi", "900", "0", "40", "40"]) == 2
    assert "good.png" in capsys.readouterr().err
    assert out.read_text() == "keep me\n"


def test_register_adds_the_pupil_subcommand(tmp_path: Path) -> None:
    img, _ = _eye()
    cv2.imwrite(str(tmp_path / "e.png"), img)
    parser = argparse.ArgumentParser(prog="vergence")
    sub = parser.add_subparsers(dest="command", required=True)
    pupil_cli.register(sub)
    args = parser.parse_args(["pupil", str(tmp_path / "e.png"), "--out", str(tmp_path / "o.csv")])
    assert args.func(args) == 0
    assert _rows(tmp_path / "o.csv")[0] == HEADER
