"""Reading and writing the calibration CSV files, with messages that say file, line, column.

TRAIN (``vergence calibration fit``): ``t_s,left_x_px,left_y_px,right_x_px,right_y_px``,
then optionally the glint group ``left_cr_x_px,left_cr_y_px,right_cr_x_px,right_cr_y_px``
and the head pose group ``head_x_cm,head_y_cm,head_z_cm,head_qw,head_qx,head_qy,head_qz``,
then ``target_x_cm,target_y_cm,target_z_cm``; one row per tracker frame. Pupil and glint
cells are empty (or ``nan``) where that eye's pupil or glint was not found (both cells of an
eye or neither); the head pose cells are all filled or all empty on a row, and a filled
quaternion must be of unit length (within ``QUAT_NORM_TOL``); ``t_s`` and the targets are
required on every row. A group is all its columns or none of them: a header with some of a
group's columns is refused, naming the missing ones. INPUT (``predict``): the first five
columns, and the groups the model was fitted with. Column order is free, extra columns are
ignored, a UTF-8 byte-order mark is accepted. OUTPUT: ``t_s,x_cm,y_cm,z_cm,sd_x_cm,sd_y_cm,
sd_z_cm``, one row per input row, empty cells where there is no prediction (a pupil
missing) or no sd (methods without one). Files are written to a temporary file in the
target directory and renamed into place, so a failure leaves no partial output.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
from numpy.typing import NDArray

from backend.errors import InputDataError

FloatArray = NDArray[np.float64]

PUPIL_COLUMNS = ("left_x_px", "left_y_px", "right_x_px", "right_y_px")
GLINT_COLUMNS = ("left_cr_x_px", "left_cr_y_px", "right_cr_x_px", "right_cr_y_px")
HEAD_POSE_COLUMNS = ("head_x_cm", "head_y_cm", "head_z_cm", "head_qw", "head_qx", "head_qy", "head_qz")
TARGET_COLUMNS = ("target_x_cm", "target_y_cm", "target_z_cm")
INPUT_COLUMNS = ("t_s", *PUPIL_COLUMNS)
TRAIN_COLUMNS = (*INPUT_COLUMNS, *TARGET_COLUMNS)
# The optional column groups, by the name the messages use.
GLINTS = "glint"
HEAD_POSE = "head pose"
GROUP_COLUMNS: dict[str, tuple[str, ...]] = {GLINTS: GLINT_COLUMNS, HEAD_POSE: HEAD_POSE_COLUMNS}
# A head quaternion whose norm is further than this from 1 is refused (a unit quaternion
# written with 6 decimals is within 1e-5; a wrong convention or a scaled vector is not).
QUAT_NORM_TOL = 0.01
TimeOrder = Literal["strict", "nondecreasing", "any"]
OUTPUT_COLUMNS = ("t_s", "x_cm", "y_cm", "z_cm", "sd_x_cm", "sd_y_cm", "sd_z_cm")
_MISSING = ("", "nan", "NaN", "NAN", "NA", "null")


@dataclass(frozen=True, eq=False)
class PupilTable:
    """Rows of a TRAIN or INPUT file; ``t_text`` keeps each row's t_s as written. A group
    that was not read (absent from the header, or not asked for) is None."""

    path: str
    t_s: FloatArray
    t_text: tuple[str, ...]
    left_xy_px: FloatArray
    right_xy_px: FloatArray
    target_xyz_cm: FloatArray | None
    lines: NDArray[np.int64]  # 1-based line number of each row in the file
    header: tuple[str, ...] = ()  # the column names as found
    left_cr_px: FloatArray | None = None  # (n, 2), NaN where no glint
    right_cr_px: FloatArray | None = None  # (n, 2)
    head_xyz_cm: FloatArray | None = None  # (n, 3), NaN rows where no head pose
    head_quat_wxyz: FloatArray | None = None  # (n, 4), unit length or NaN

    def has_columns(self, group: str) -> bool:
        """Whether the header has every column of ``group`` (read or not)."""
        return all(c in self.header for c in GROUP_COLUMNS[group])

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
            "Use finite values (leave a pupil or glint cell empty where it was not found)",
            line,
            column,
        )
    return v


def _check_groups(
    path: str, names: Sequence[str], line: int, groups: Collection[str], require: Mapping[str, str]
) -> list[str]:
    """The groups of ``groups`` (and ``require``) whose columns the header has; a group with
    some of its columns and not others, or a required group that is absent, is an error."""
    present = []
    for group in (*groups, *(g for g in require if g not in groups)):
        cols = GROUP_COLUMNS[group]
        have = [c for c in cols if c in names]
        if have and len(have) < len(cols):
            missing = [c for c in cols if c not in names]
            raise csv_error(
                path,
                f"the header has some of the {group} columns ({', '.join(have)}) but not {', '.join(missing)}",
                f"Give all of {', '.join(cols)}, or none of them",
                line,
            )
        if have:
            present.append(group)
        elif group in require:
            raise csv_error(
                path, f"the header has none of the {group} columns {', '.join(cols)}", require[group], line
            )
    return present


def _pair_rule(path: str, line: int, row: FloatArray, columns: Sequence[str], what: str) -> None:
    """Each eye's two cells are both numbers or both empty."""
    for eye, (cx, cy) in (("left", (0, 1)), ("right", (2, 3))):
        if math.isnan(row[cx]) != math.isnan(row[cy]):
            bad = columns[cy] if math.isnan(row[cy]) else columns[cx]
            raise csv_error(
                path,
                f"the {eye} {what} has one coordinate but not the other",
                f"Leave both cells empty where the {what} was not found, or fill in both",
                line,
                bad,
            )


def _head_rule(path: str, line: int, row: FloatArray) -> None:
    """A head pose is all seven cells or none, with a unit quaternion."""
    empty = np.isnan(row)
    if empty.all():
        return
    if empty.any():
        raise csv_error(
            path,
            f"the head pose has {int((~empty).sum())} of its 7 cells filled",
            "Fill in all of head_x_cm..head_qz, or leave all seven empty where the head was not tracked",
            line,
            HEAD_POSE_COLUMNS[int(np.flatnonzero(empty)[0])],
        )
    norm = float(np.linalg.norm(row[3:]))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise csv_error(
            path,
            f"the head quaternion (head_qw, head_qx, head_qy, head_qz) has length {norm:.4g}, not 1",
            "Write the head orientation as a unit quaternion (w first); check the exporter's rotation format",
            line,
        )


def read_table(
    path: str,
    *,
    with_targets: bool,
    time_order: TimeOrder = "any",
    groups: Collection[str] = (),
    require: Mapping[str, str] | None = None,
) -> PupilTable:
    """Parse a TRAIN (``with_targets``) or INPUT file; ``InputDataError`` on any problem.

    ``groups``: the optional column groups (``GLINTS``, ``HEAD_POSE``) to read where the
    header has them; ``require``: groups that must be there, each with the advice to give
    when it is not. Groups not named are not read (their columns are extra columns).
    ``time_order``: "strict" (t_s increasing), "nondecreasing", or "any".
    """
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
    present = _check_groups(path, names, header_line, groups, require or {})
    read_glints, read_head = GLINTS in present, HEAD_POSE in present
    col = {c: names.index(c) for c in names if c}
    data = rows[1:]
    n = len(data)
    t = np.empty(n)
    t_text: list[str] = []
    pupils = np.empty((n, 4))
    glints = np.empty((n, 4)) if read_glints else None
    head = np.empty((n, 7)) if read_head else None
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
        _pair_rule(path, line, pupils[i], PUPIL_COLUMNS, "pupil")
        if glints is not None:
            for k, c in enumerate(GLINT_COLUMNS):
                glints[i, k] = _parse_number(cells[col[c]], path, line, c, allow_missing=True)
            _pair_rule(path, line, glints[i], GLINT_COLUMNS, "glint")
        if head is not None:
            for k, c in enumerate(HEAD_POSE_COLUMNS):
                head[i, k] = _parse_number(cells[col[c]], path, line, c, allow_missing=True)
            _head_rule(path, line, head[i])
        if targets is not None:
            for k, c in enumerate(TARGET_COLUMNS):
                targets[i, k] = _parse_number(cells[col[c]], path, line, c, allow_missing=False)
    if time_order != "any" and n > 1:
        step = np.diff(t)
        bad_rows = np.flatnonzero(step <= 0 if time_order == "strict" else step < 0)
        if bad_rows.size:
            j = int(bad_rows[0]) + 1
            if time_order == "strict":
                problem = f"t_s {t_text[j]} does not come after the previous row's {t_text[j - 1]}"
                fix = "Rows must be in time order with strictly increasing t_s"
            else:
                problem = f"t_s {t_text[j]} comes before the previous row's {t_text[j - 1]}"
                fix = (
                    "A calibration with glints corrects the head drift frame by frame in time order: "
                    "sort the rows by t_s"
                )
            raise csv_error(path, problem, fix, int(lines[j]), "t_s")
    return PupilTable(
        path,
        t,
        tuple(t_text),
        pupils[:, :2].copy(),
        pupils[:, 2:].copy(),
        targets,
        lines,
        header=tuple(names),
        left_cr_px=glints[:, :2].copy() if glints is not None else None,
        right_cr_px=glints[:, 2:].copy() if glints is not None else None,
        head_xyz_cm=head[:, :3].copy() if head is not None else None,
        head_quat_wxyz=head[:, 3:].copy() if head is not None else None,
    )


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
