"""``vergence track`` end to end on small generated frame folders, and its bad input:
exit 2, a message naming the file or argument, and no BOXES.csv."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.cli import main as vergence
from backend.tracking.track_cli import list_frames
from benchmarks.bench_tracking import iou, make_sequence

SIZE = (160, 120)
OBJ = (16, 22)


def _write(folder: Path, n: int = 30, names: str = "{:04d}.png", grey: bool = False) -> np.ndarray:
    folder.mkdir(parents=True, exist_ok=True)
    seq = make_sequence("plain", seed=21, n_frames=n, size=SIZE, obj=OBJ)
    for i, f in enumerate(seq.frames, start=1):
        img = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) if grey else f
        assert cv2.imwrite(str(folder / names.format(i)), img)
    return seq.truth


def _read(path: Path) -> list[list[str]]:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = vergence(["track", *args])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = _write(tmp_path / "frames")
    out = tmp_path / "boxes.csv"
    x, y, w, h = (f"{v:g}" for v in truth[0])
    rc, stdout, _ = _run(
        capsys, str(tmp_path / "frames"), "--init", x, y, w, h, "--out", str(out), "--particles", "150"
    )
    assert rc == 0
    assert "tracked 30 frames" in stdout
    rows = _read(out)
    assert rows[0] == ["frame", "x", "y", "w", "h"]
    assert [r[0] for r in rows[1:]] == [str(k) for k in range(1, 31)]
    assert rows[1] == ["1", x, y, w, h]  # the 1-based box comes back as given
    boxes = np.array([[float(c) for c in r[1:]] for r in rows[1:]])
    assert np.mean(iou(boxes, truth) >= 0.5) >= 0.8


def test_one_based_convention_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A still target at the top-left corner: pixel (1, 1) is the first pixel; the boxes
    stay on it (a 0-based slip would show as a shift of one pixel)."""
    folder = tmp_path / "corner"
    folder.mkdir()
    rng = np.random.default_rng(0)
    bg = rng.integers(60, 200, (60, 80, 3), dtype=np.uint8)
    bg[0:12, 0:9] = (0, 0, 230)  # red 9 x 12 block at 1-based x=1..9, y=1..12
    bg[6:12, 0:9] = (230, 0, 0)
    for i in range(6):
        cv2.imwrite(str(folder / f"img{i + 1}.png"), bg)
    out = tmp_path / "b.csv"
    rc, _, _ = _run(capsys, str(folder), "--init", "1", "1", "9", "12", "--out", str(out))
    assert rc == 0
    boxes = np.array([[float(c) for c in r[1:]] for r in _read(out)[1:]])
    np.testing.assert_allclose(boxes, np.tile([1, 1, 9, 12], (6, 1)), atol=1.0)


def test_frames_in_numeric_order(tmp_path: Path) -> None:
    folder = tmp_path / "f"
    folder.mkdir()
    img = np.zeros((8, 8, 3), np.uint8)
    for name in ("frame_10.png", "frame_2.png", "frame_1.png", "frame_9.jpg"):
        (folder / name).write_bytes(cv2.imencode(Path(name).suffix, img)[1].tobytes())
    (folder / "notes_3.txt").write_text("not a frame")
    assert [p.name for p in list_frames(str(folder))] == [
        "frame_1.png",
        "frame_2.png",
        "frame_9.jpg",
        "frame_10.png",
    ]


def test_grey_jpegs_and_otb_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    seq_dir = tmp_path / "Seq"
    truth = _write(seq_dir / "img", names="{:04d}.jpg", grey=True)
    assert cv2.imread(str(seq_dir / "img" / "0001.jpg"), cv2.IMREAD_UNCHANGED).ndim == 2
    out = tmp_path / "g.csv"
    rc, stdout, err = _run(capsys, str(seq_dir), "--init", *(f"{v:g}" for v in truth[0]), "--out", str(out))
    assert rc == 0, err
    assert "grey" in stdout and "img/" in err
    boxes = np.array([[float(c) for c in r[1:]] for r in _read(out)[1:]])
    assert np.mean(iou(boxes, truth) >= 0.5) >= 0.8


def _bad(capsys: pytest.CaptureFixture[str], out: Path, *args: str) -> str:
    rc, _, err = _run(capsys, *args, "--out", str(out))
    assert rc == 2, err
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}.*"))  # no temporary left behind
    return err


def test_bad_folders(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "b.csv"
    err = _bad(capsys, out, str(tmp_path / "missing"), "--init", "1", "1", "5", "5")
    assert "missing" in err and "does not exist" in err
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("no frames")
    err = _bad(capsys, out, str(tmp_path / "empty"), "--init", "1", "1", "5", "5")
    assert "empty" in err and "no image files" in err
    (tmp_path / "file.png").write_bytes(b"x")
    err = _bad(capsys, out, str(tmp_path / "file.png"), "--init", "1", "1", "5", "5")
    assert "not a folder" in err


def test_unreadable_image_mid_sequence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = _write(tmp_path / "frames", n=8)
    (tmp_path / "frames" / "0005.png").write_bytes(b"this is not a png")
    out = tmp_path / "b.csv"
    err = _bad(capsys, out, str(tmp_path / "frames"), "--init", *(f"{v:g}" for v in truth[0]))
    assert "0005.png" in err and "not a readable image" in err


def test_existing_output_is_left_alone_on_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = _write(tmp_path / "frames", n=6)
    (tmp_path / "frames" / "0006.png").write_bytes(b"")
    out = tmp_path / "b.csv"
    out.write_text("old\n")
    rc, _, err = _run(
        capsys, str(tmp_path / "frames"), "--init", *(f"{v:g}" for v in truth[0]), "--out", str(out)
    )
    assert rc == 2 and "0006.png" in err
    assert out.read_text() == "old\n"


def test_mixed_sizes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = _write(tmp_path / "frames", n=6)
    cv2.imwrite(str(tmp_path / "frames" / "0004.png"), np.zeros((50, 70, 3), np.uint8))
    err = _bad(capsys, tmp_path / "b.csv", str(tmp_path / "frames"), "--init", *(f"{v:g}" for v in truth[0]))
    assert "0004.png" in err and "70 x 50" in err and "one size" in err


@pytest.mark.parametrize(
    ("box", "words"),
    [
        (("400", "10", "10", "10"), "outside the first frame"),
        (("10", "-300", "10", "10"), "outside the first frame"),
        (("150", "110", "40", "40"), "outside the first frame"),  # mostly outside
        (("10", "10", "0", "10"), "must be positive"),
        (("10", "10", "10", "-3"), "must be positive"),
        (("10", "10", "nan", "10"), "finite"),
    ],
)
def test_bad_boxes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], box: tuple[str, ...], words: str
) -> None:
    _write(tmp_path / "frames", n=3)
    err = _bad(capsys, tmp_path / "b.csv", str(tmp_path / "frames"), "--init", *box)
    assert "--init" in err and words in err


def test_bad_options_and_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = _write(tmp_path / "frames", n=3)
    box = [f"{v:g}" for v in truth[0]]
    out = tmp_path / "b.csv"
    err = _bad(capsys, out, str(tmp_path / "frames"), "--init", *box, "--particles", "0")
    assert "--particles" in err
    with pytest.raises(SystemExit) as exc:
        vergence(["track", str(tmp_path / "frames"), "--init", "1", "2", "x", "4", "--out", str(out)])
    assert exc.value.code == 2 and "--init" in capsys.readouterr().err
    err = _bad(capsys, tmp_path / "nowhere" / "b.csv", str(tmp_path / "frames"), "--init", *box)
    assert "nowhere" in err
    cv2.imwrite(str(tmp_path / "frames" / "1.png"), np.zeros((120, 160, 3), np.uint8))  # a second frame 1
    err = _bad(capsys, out, str(tmp_path / "frames"), "--init", *box)
    assert "0001.png" in err and "1.png" in err and "same frame number" in err
