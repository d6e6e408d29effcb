"""Reading and writing the calibration CSV files, with messages that say file, line, column.

TRAIN (``vergence calibration fit``): ``t_s,left_x_px,left_y_px,right_x_px,right_y_px,
target_x_cm,target_y_cm,target_z_cm``, one row per tracker frame; pupil cells are empty
(or ``nan``) where that eye was not detected; ``t_s`` and the targets are required on
every row. INPUT (``predict``): the first five of those columns. Column order is free,
extra columns are ignored, a UTF-8 byte-order mark is accepted. OUTPUT: ``t_s,x_cm,y_cm,
z_cm,sd_x_cm,sd_y_cm,sd_z_cm``, one row per input row, empty cells where there is no
prediction (a pupil missing) or no sd (methods without one). Files are written to a
temporary file in the target directory and renamed into place, so a failure leaves no
partial output.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from backend.errors import InputDataError

FloatArray = NDArray[np.float64]

PUPIL_COLUMNS = ("left_x_px", "left_y_px", "right_x_px", "right_y_px")
TARGET_COLUMNS = ("target_x_cm", "target_y_cm", "target_z_cm")
INPUT_COLUMNS = ("t_s", *PUPIL_COLUMNS)
TRAIN_COLUMNS = (*INPUT_COLUMNS, *TARGET_COLUMNS)
OUTPUT_COLUMNS = ("t_s", "x_cm", "y_cm", "z_cm", "sd_x_cm", "sd_y_cm", "sd_z_cm")
_MISSING = ("", "nan", "NaN", "NAN", "NA", "null")


@dataclass(frozen=True, eq=False)
class PupilTable:
    """Rows of a TRAIN or INPUT file; ``t_text`` keeps each row's t_s as written."""

    path: str
    t_s: FloatArray
    t_text: tuple[str, ...]
    left_xy_px: FloatArray
    right_xy_px: FloatArray
    target_xyz_cm: FloatArray | None
    lines: NDArray[np.int64]  # 1-based line number of each row in the file

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def csv_error(
    path: str, problem: str, fix: str, line: int | None = None, column: str | None = None
) -> InputDataError:
    """``InputDataError`` saying where (file, line, column), what is wrong and what to do."""
    where = path
    if line is not None:
        where += f", line {line}"
    if column is not None:
        where += f", column {column!r}"
    return InputDataError(f"{where}: {problem}. {fix}")


def open_csv_text(path: str) -> IO[str]:
    """A CSV file for reading (UTF-8, BOM accepted), or ``InputDataError`` saying why not."""
    p = Path(path)
    if not p.exists():
        raise InputDataError(f"{path}: file not found. Check the path.")
    if p.is_dir():
        raise InputDataError(f"{path}: is a directory, not a CSV file. Give the path of the file.")
    try:
        return open(p, encoding="utf-8-sig", newline="")
    except OSError as exc:
        raise InputDataError(
            f"{path}: cannot be read ({exc.strerror}). Check the file's permissions."
        ) from exc


def _parse_number(text: str, path: str, line: int, column: str, allow_missing: bool) -> float:
    s = text.strip()
    if s in _MISSING:
        if allow_missing:
            return math.nan
        raise csv_error(
            path,
            "the cell is empty or NaN, but this column needs a number on every row",
            "Fill it in or remove the row",
            line,
            column,
        )
    try:
        v = float(s)
    except ValueError:
        raise csv_error(
            path,
            f"{s[:40]!r} is not a number",
            "Use plain decimal numbers (a dot as decimal separator)",
            line,
            column,
        ) from None
    if not math.isfinite(v):
        raise csv_error(
            path,
            f"{s!r} is not a finite number",
            "Use finite values (leave a pupil cell empty when the eye was not detected)",
            line,
            column,
        )
    return v


def read_table(path: str, *, with_targets: bool, strictly_increasing_t: bool) -> PupilTable:
    """Parse a TRAIN (``with_targets``) or INPUT file; ``InputDataError`` on any problem."""
    required = TRAIN_COLUMNS if with_targets else INPUT_COLUMNS
    with open_csv_text(path) as fh:
        try:
            rows = list(_rows(fh))
        except UnicodeDecodeError:
            raise InputDataError(f"{path}: is not a UTF-8 text CSV file. Export it as CSV (UTF-8).") from None
        except csv.Error as exc:
            raise InputDataError(
                f"{path}: is not a readable CSV file ({exc}). Export it as comma-separated values."
            ) from None
    if not rows:
        raise InputDataError(
            f"{path}: the file is empty. It needs a header line with the columns {', '.join(required)}."
        )
    header_line, header = rows[0]
    names = [h.strip() for h in header]
    dupes = sorted({n for n in names if names.count(n) > 1 and n})
    if dupes:
        raise csv_error(
            path,
            f"the header repeats the column(s) {', '.join(dupes)}",
            "Keep one column of each name",
            header_line,
        )
    missing = [c for c in required if c not in names]
    if missing:
        raise csv_error(
            path,
            f"missing column(s) {', '.join(missing)} (found: {', '.join(n for n in names if n) or 'none'})",
            f"The header must name {', '.join(required)}",
            header_line,
        )
    col = {c: names.index(c) for c in required}
    data = rows[1:]
    n = len(data)
    t = np.empty(n)
    t_text: list[str] = []
    pupils = np.empty((n, 4))
    targets = np.empty((n, 3)) if with_targets else None
    lines = np.empty(n, dtype=np.int64)
    for i, (line, cells) in enumerate(data):
        if len(cells) != len(names):
            raise csv_error(
                path,
                f"expected {len(names)} cells as in the header, found {len(cells)}",
                "Check for missing or extra commas",
                line,
            )
        lines[i] = line
        t[i] = _parse_number(cells[col["t_s"]], path, line, "t_s", allow_missing=False)
        t_text.append(cells[col["t_s"]].strip())
        for k, c in enumerate(PUPIL_COLUMNS):
            pupils[i, k] = _parse_number(cells[col[c]], path, line, c, allow_missing=True)
        for eye, (cx, cy) in (("left", (0, 1)), ("right", (2, 3))):
            if math.isnan(pupils[i, cx]) != math.isnan(pupils[i, cy]):
                bad = PUPIL_COLUMNS[cy] if math.isnan(pupils[i, cy]) else PUPIL_COLUMNS[cx]
                raise csv_error(
                    path,
                    f"the {eye} pupil has one coordinate but not the other",
                    "Leave both cells of an undetected eye empty, or fill in both",
                    line,
                    bad,
                )
        if targets is not None:
            for k, c in enumerate(TARGET_COLUMNS):
                targets[i, k] = _parse_number(cells[col[c]], path, line, c, allow_missing=False)
    if strictly_increasing_t and n > 1:
        bad_rows = np.flatnonzero(np.diff(t) <= 0)
        if bad_rows.size:
            j = int(bad_rows[0]) + 1
            raise csv_error(
                path,
                f"t_s {t_text[j]} does not come after the previous row's {t_text[j - 1]}",
                "Rows must be in time order with strictly increasing t_s",
                int(lines[j]),
                "t_s",
            )
    return PupilTable(path, t, tuple(t_text), pupils[:, :2].copy(), pupils[:, 2:].copy(), targets, lines)


def _rows(fh: IO[str]) -> Iterator[tuple[int, list[str]]]:
    reader = csv.reader(fh)
    for cells in reader:
        if not cells or all(not c.strip() for c in cells):
            continue
        yield reader.line_num, cells


def _fmt(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.6f}"


@contextlib.contextmanager
def _atomic_file(path: str, mode: str, what: str) -> Iterator[IO[Any]]:
    """A temporary file beside ``path``, renamed into place only when the block succeeds."""
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    if not directory.is_dir():
        raise InputDataError(
            f"{path}: the directory {directory} does not exist. Create it or choose another output path."
        )
    if target.is_dir():
        raise InputDataError(f"{path}: is a directory. Give a file name for the {what}.")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    try:
        opened = os.fdopen(fd, mode, encoding="utf-8", newline="") if "b" not in mode else os.fdopen(fd, mode)
        with opened as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_text_writer(path: str) -> Iterator[IO[str]]:
    """Write to a temporary file beside ``path``; rename it into place only on success."""
    with _atomic_file(path, "w", "output") as fh:
        yield fh


def atomic_write_bytes(path: str, data: bytes) -> None:
    with _atomic_file(path, "wb", "model") as fh:
        fh.write(data)


def write_predictions(
    path: str, t_text: Sequence[str], mean_cm: FloatArray, sd_cm: FloatArray | None
) -> None:
    """The OUTPUT file, atomically."""
    with atomic_text_writer(path) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(OUTPUT_COLUMNS)
        for i, tt in enumerate(t_text):
            m = mean_cm[i]
            s = sd_cm[i] if sd_cm is not None else (math.nan, math.nan, math.nan)
            w.writerow([tt, _fmt(m[0]), _fmt(m[1]), _fmt(m[2]), _fmt(s[0]), _fmt(s[1]), _fmt(s[2])])
