"""``vergence events``: label every gaze sample of a CSV file as an eye-movement event.

``backend/cli.py`` calls ``register(subparsers)``; the subcommand sets ``func(args) ->
int`` (the exit status). ``python -m backend.gaze.cli INPUT.csv ...`` runs the same
command without the rest of the console.

INPUT columns: ``t_s,x,y`` and optionally ``valid`` (column order free, extra columns
ignored, a UTF-8 byte-order mark accepted, blank lines skipped; ``,,`` is a row). An empty or ``nan`` x or
y cell, or ``valid`` 0/false, is data loss on that row (the detector labels it ``blink``
or ``unknown``); for pixel input so is x == 0 and y == 0 together (the loss code of SMI,
Tobii and others; ``--keep-zero`` turns this off, ``--zero-is-loss`` forces it on for
angles, where 0,0 is the centre and a real position). ``t_s`` may be
empty: all empty, row i is at i / rate; some empty, each is filled from the previous
row's time + 1 / rate (rows before the first given time count back from it).
OUTPUT: ``t_s,label``, one row per input row, ``t_s`` the time used (as given, or filled
in), ``label`` one of ``fixation, saccade, pso, pursuit, blink, unknown``.

Exit status: 0 on success, 2 when an input or option is wrong (the message on stderr
names the file, line and column and says what to do; no output file is written and an
existing one is left as it was), 1 when the detector fails on readable data.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from backend.calibration.csvio import atomic_text_writer, csv_error, open_csv_text
from backend.errors import InputDataError, VergenceError

if TYPE_CHECKING:
    from backend.gaze.detection import Method, Units

log = logging.getLogger(__name__)

# The detector (and numba with it) is imported only when the command runs, so building
# the ``vergence`` parser stays cheap; a test checks these match ``detection.METHODS``.
METHOD_CHOICES = ("best", "ivt", "idt", "dwell")
LABEL_ORDER = ("fixation", "saccade", "pso", "pursuit", "blink", "unknown")
REQUIRED_COLUMNS = ("t_s", "x", "y")
OUTPUT_COLUMNS = ("t_s", "label")
RATE_TOLERANCE = 0.2  # the data's median sample interval must be within 20 % of 1 / rate
_MISSING = frozenset({"", "nan", "na", "null", "none"})
_TRUE = frozenset({"1", "true", "t", "yes", "y"})
_FALSE = frozenset({"0", "false", "f", "no", "n"})


def _out(msg: str) -> None:
    sys.stdout.write(msg + "\n")


def _fail(msg: str) -> None:
    sys.stderr.write(f"error: {msg}\n")


def _warn(msg: str) -> None:
    sys.stderr.write(f"warning: {msg}\n")


@dataclass(frozen=True, eq=False)
class GazeTable:
    """The rows of an INPUT file. ``t_s`` has the time of every row (NaN where the cell
    was empty, filled in later by ``resolve_times``); ``valid`` is False where the row
    says the tracker lost the eye."""

    path: str
    t_s: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    valid: NDArray[np.bool_]
    lines: NDArray[np.int64]  # 1-based line of each row in the file

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def _rows(fh: IO[str]) -> Iterator[tuple[int, list[str]]]:
    """Rows with their line numbers; blank lines are skipped, but a row of empty cells
    (``,,``: no time, data loss) is a sample and is kept."""
    reader = csv.reader(fh)
    for cells in reader:
        if not cells or (len(cells) == 1 and not cells[0].strip()):
            continue
        yield reader.line_num, cells


def _number(text: str, path: str, line: int, column: str) -> float:
    """A number, or NaN for an empty / ``nan`` cell."""
    s = text.strip()
    if s.lower() in _MISSING:
        return math.nan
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
            "Use finite values (leave the cell empty where there is no value)",
            line,
            column,
        )
    return v


def _flag(text: str, path: str, line: int) -> bool:
    s = text.strip().lower()
    if s in _TRUE:
        return True
    if s in _FALSE:
        return False
    try:
        v = float(s)
    except ValueError:
        v = math.nan
    if v in (0.0, 1.0):
        return v == 1.0
    shown = repr(text.strip()[:40]) if text.strip() else "an empty cell"
    raise csv_error(
        path,
        f"{shown} is not a validity flag",
        "Write 1 (or true) where the sample is valid and 0 (or false) where the tracker lost the eye",
        line,
        "valid",
    )


def read_gaze_table(path: str, *, zero_is_loss: bool = False) -> GazeTable:
    """Parse an INPUT file; ``InputDataError`` naming file, line and column on any problem."""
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
            f"{path}: the file is empty. It needs a header line with the columns "
            f"{', '.join(REQUIRED_COLUMNS)} (and optionally valid), then one row per sample."
        )
    header_line, header = rows[0]
    names = [h.strip() for h in header]
    dupes = sorted({n for n in names if n and names.count(n) > 1})
    if dupes:
        raise csv_error(
            path,
            f"the header repeats the column(s) {', '.join(dupes)}",
            "Keep one column of each name",
            header_line,
        )
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        found = ", ".join(n for n in names if n) or "none"
        fix = f"The header must name {', '.join(REQUIRED_COLUMNS)}"
        if "t_s" in missing:
            fix += " (t_s may be left empty on every row: then --rate-hz gives the times)"
        raise csv_error(path, f"missing column(s) {', '.join(missing)} (found: {found})", fix, header_line)
    data = rows[1:]
    if not data:
        raise csv_error(
            path,
            "the file has a header but no samples",
            "Add one row per gaze sample below the header",
            header_line,
        )
    ct, cx, cy = (names.index(c) for c in REQUIRED_COLUMNS)
    cv = names.index("valid") if "valid" in names else None
    n = len(data)
    t = np.empty(n)
    x = np.empty(n)
    y = np.empty(n)
    valid = np.ones(n, dtype=np.bool_)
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
        t[i] = _number(cells[ct], path, line, "t_s")
        x[i] = _number(cells[cx], path, line, "x")
        y[i] = _number(cells[cy], path, line, "y")
        if cv is not None:
            valid[i] = _flag(cells[cv], path, line)
    if zero_is_loss:
        valid &= ~((x == 0.0) & (y == 0.0))
    return GazeTable(path, t, x, y, valid, lines)


def resolve_times(table: GazeTable, rate_hz: float) -> NDArray[np.float64]:
    """The time of every row: as given, or filled in from the rate where the cell is empty.
    Checks that the times increase and that their median interval matches the rate."""
    path = table.path
    t = table.t_s.copy()
    n = len(t)
    dt = 1.0 / rate_hz
    given = np.flatnonzero(np.isfinite(t))
    if given.size == 0:
        return np.arange(n, dtype=np.float64) / rate_hz
    # The given times themselves must increase (before any filling, so the message names them).
    steps = np.diff(t[given])
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i0, i1 = int(given[bad[0]]), int(given[bad[0] + 1])
        raise csv_error(
            path,
            f"t_s {float(t[i1])!r} does not come after the earlier t_s {float(t[i0])!r} (line {int(table.lines[i0])})",
            "Rows must be in time order with strictly increasing t_s",
            int(table.lines[i1]),
            "t_s",
        )
    # The rate must match the data; only neighbouring rows that both have a time count.
    adjacent = np.flatnonzero(np.diff(given) == 1)
    if adjacent.size:
        median = float(np.median(steps[adjacent]))
        if abs(median - dt) > RATE_TOLERANCE * dt:
            data_hz = 1.0 / median
            hint = ""
            if abs(median / 1000.0 - dt) <= RATE_TOLERANCE * dt:
                hint = " (or t_s is in milliseconds: it must be in seconds)"
            raise InputDataError(
                f"{path}: --rate-hz {rate_hz:g} does not fit the time stamps: their median interval is "
                f"{median * 1000:.6g} ms, a rate of {data_hz:.6g} Hz. The rate looks wrong: give "
                f"--rate-hz {data_hz:.4g}{hint}, or check the t_s column"
            )
    # Fill: rows before the first given time count back from it; later rows count on from
    # the last given time before them (offsets from it, so no error accumulates).
    first = int(given[0])
    idx = np.arange(n)
    before = idx < first
    t[before] = t[first] - (first - idx[before]) / rate_hz
    last_given = np.maximum.accumulate(np.where(np.isfinite(table.t_s), idx, first))
    holes = np.flatnonzero(~np.isfinite(t))
    anchor = last_given[holes]
    t[holes] = t[anchor] + (holes - anchor) / rate_hz
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:  # a given time comes before the times filled in for the empty cells ahead of it
        j = int(bad[0]) + 1
        a = int(last_given[j - 1])
        raise csv_error(
            path,
            f"t_s {float(t[j])!r} does not come after {float(t[j - 1])!r}, the time filled in for the empty t_s cell(s) "
            f"from line {int(table.lines[a + 1])} at {rate_hz:g} Hz",
            "Fill in the empty t_s cells, or remove the rows the rate cannot fit",
            int(table.lines[j]),
            "t_s",
        )
    return t


def make_units(screen_px: Any, screen_cm: Any, distance_cm: float | None, deg: bool) -> Units:
    """``Units`` from the geometry options: all three screen options, or ``--deg``, or none."""
    from backend.gaze.detection import Units

    geometry = {"--screen-px": screen_px, "--screen-cm": screen_cm, "--distance-cm": distance_cm}
    given = [k for k, v in geometry.items() if v is not None]
    if deg and given:
        raise InputDataError(
            f"--deg and {', '.join(given)} were both given. Use --deg when x, y are angles in degrees, "
            "or the three screen options when they are screen pixels, not both"
        )
    if deg:
        return Units.degrees()
    if not given:
        return Units.pixels()
    if len(given) < 3:
        absent = [k for k in geometry if k not in given]
        raise InputDataError(
            f"{', '.join(given)} given without {', '.join(absent)}. The screen geometry needs all three: "
            "--screen-px W H --screen-cm W H --distance-cm D"
        )
    assert screen_px is not None and screen_cm is not None and distance_cm is not None
    try:
        return Units.screen(
            (float(screen_px[0]), float(screen_px[1])),
            (float(screen_cm[0]), float(screen_cm[1])),
            float(distance_cm),
        )
    except InputDataError as exc:
        raise InputDataError(
            f"{exc}. Give the screen's size in pixels and in cm and the eye's distance from it in cm"
        ) from None


def describe_units(units: Units) -> str:
    if units.kind == "deg":
        return "degrees"
    if units.kind == "px":
        return "pixels (no screen geometry)"
    (wp, hp), (wc, hc) = units.screen_px, units.screen_cm
    return f"screen {wp:g}x{hp:g} px, {wc:g}x{hc:g} cm at {units.distance_cm:g} cm"


def _check_output_path(out_path: str, input_path: str) -> None:
    target = Path(out_path)
    directory = target.parent if str(target.parent) else Path(".")
    if not directory.is_dir():
        raise InputDataError(
            f"{out_path}: the directory {directory} does not exist. Create it or choose another output path."
        )
    if target.is_dir():
        raise InputDataError(f"{out_path}: is a directory. Give a file name for the output.")
    if target.exists() and Path(input_path).exists() and os.path.samefile(target, input_path):
        raise InputDataError(
            f"{out_path}: is the input file. Choose another output path so the input is kept."
        )


def run_events(
    input_path: str,
    out_path: str,
    rate_hz: float,
    *,
    method: str = "best",
    units: Units | None = None,
    zero_is_loss: bool | None = None,
) -> dict[str, Any]:
    """Label every row of INPUT and write OUT (atomically); returns a summary.
    ``zero_is_loss`` None: on for pixel input, off for angles."""
    from backend.gaze.detection import DetectorConfig, Units, label_samples
    from backend.gaze.labels import LABEL_TEXT

    units = units if units is not None else Units.pixels()
    if method not in METHOD_CHOICES:
        raise InputDataError(f"unknown method {method!r}; use one of {', '.join(METHOD_CHOICES)}")
    try:
        config = DetectorConfig(cast("Method", method), rate_hz, units)
    except InputDataError as exc:
        raise InputDataError(f"{exc}. Give --rate-hz as the tracker's samples per second") from None
    _check_output_path(out_path, input_path)
    if zero_is_loss is None:
        zero_is_loss = units.kind != "deg"
    table = read_gaze_table(input_path, zero_is_loss=zero_is_loss)
    t = resolve_times(table, rate_hz)
    # Times relative to the first sample: epoch-sized stamps would cost the detector's
    # time differences precision; the labels depend on differences only.
    codes = label_samples(config, t - t[0], table.x, table.y, table.valid)
    text = np.array([LABEL_TEXT.get(c, "") for c in range(int(max(LABEL_TEXT)) + 1)], dtype=object)
    bad = np.flatnonzero((codes < 1) | (codes >= len(text)))
    if bad.size:
        i = int(bad[0])
        raise VergenceError(
            f"{input_path}, line {int(table.lines[i])}: the {method} detector left the sample without a label "
            f"(code {int(codes[i])}). This is a bug in the detector; please report it with the input file"
        )
    labels = text[codes]
    try:
        with atomic_text_writer(out_path) as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(OUTPUT_COLUMNS)
            w.writerows(zip(map(repr, t.tolist()), labels.tolist(), strict=True))
    except OSError as exc:
        raise InputDataError(
            f"{out_path}: cannot be written ({exc.strerror}). Check the directory's permissions."
        ) from exc
    n = len(table)
    counts = {name: int(np.sum(labels == name)) for name in LABEL_ORDER}
    return {
        "samples": n,
        "method": method,
        "units": describe_units(units),
        "rate_hz": rate_hz,
        "counts": counts,
        "lost": int(np.sum(~table.valid | ~np.isfinite(table.x) | ~np.isfinite(table.y))),
        "out": out_path,
    }


def format_summary(summary: dict[str, Any]) -> str:
    n = summary["samples"]
    shares = ", ".join(f"{name} {summary['counts'][name] / n:.1%}" for name in LABEL_ORDER)
    return (
        f"labelled {n} samples at {summary['rate_hz']:g} Hz with {summary['method']} in {summary['units']}: "
        f"{shares} -> {summary['out']}"
    )


def _cmd_events(args: argparse.Namespace) -> int:
    try:
        units = make_units(args.screen_px, args.screen_cm, args.distance_cm, args.deg)
        if args.zero_is_loss and args.keep_zero:
            raise InputDataError("--zero-is-loss and --keep-zero contradict each other: give one of them")
        zero_is_loss = True if args.zero_is_loss else (False if args.keep_zero else None)
        summary = run_events(
            args.input, args.out, args.rate_hz, method=args.method, units=units, zero_is_loss=zero_is_loss
        )
    except InputDataError as exc:
        _fail(str(exc))
        return 2
    except VergenceError as exc:
        _fail(str(exc))
        return 1
    if units.note:
        _warn(units.note)
    _out(format_summary(summary))
    return 0


_DESCRIPTION = """\
Label every gaze sample of INPUT.csv as fixation, saccade, pso (post-saccadic
oscillation), pursuit, blink or unknown, and write OUT.csv with the columns t_s,label
(one row per input row).

INPUT columns: t_s,x,y and optionally valid (any order; other columns are ignored).
An empty or nan x or y cell is data loss on that row, and so is valid 0 (or false);
for pixel input also x = 0 and y = 0 together (SMI, Tobii and others write 0,0 when the
eye is lost; --keep-zero keeps such rows, --zero-is-loss applies the rule to angles too).
t_s is in seconds and may be left empty: then the times come from --rate-hz (an empty
cell is the previous row's time + 1/rate). Given times must increase, and their median
interval must fit --rate-hz within 20 %.

Units: --screen-px, --screen-cm and --distance-cm together when x, y are screen pixels
(origin top left); --deg when x, y are angles in degrees; neither: the deg and deg/s
thresholds are applied to pixels as they are (a warning says so)."""

_EPILOG = """\
exit status: 0 done; 2 an input or option is wrong (the message names the file, line
and column; no output is written and an existing OUT is left as it was); 1 the detector
failed."""


def _add_command(sub: Any) -> argparse.ArgumentParser:
    ev = sub.add_parser(
        "events",
        help="label gaze samples (fixation, saccade, pso, pursuit, blink) in a CSV file",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(ev)
    return ev


def _add_arguments(ev: argparse.ArgumentParser) -> None:
    ev.add_argument("input", metavar="INPUT.csv", help="the samples: columns t_s,x,y[,valid]")
    ev.add_argument(
        "--rate-hz", type=float, required=True, metavar="HZ", help="the tracker's sample rate [Hz]"
    )
    ev.add_argument(
        "--screen-px", type=float, nargs=2, metavar=("W", "H"), default=None, help="screen size in pixels"
    )
    ev.add_argument(
        "--screen-cm",
        type=float,
        nargs=2,
        metavar=("W", "H"),
        default=None,
        help="screen size in cm (the visible area)",
    )
    ev.add_argument(
        "--distance-cm", type=float, default=None, metavar="D", help="eye to screen distance in cm"
    )
    ev.add_argument(
        "--deg", action="store_true", help="x, y are angles in degrees (no screen geometry needed)"
    )
    ev.add_argument(
        "--method",
        choices=METHOD_CHOICES,
        default="best",
        help="best (default: saccades, PSO and pursuit), ivt (velocity threshold), idt (dispersion "
        "threshold) or dwell (paper 000: a per-axis spread within 15 px, or 1 deg for angles, for 250 ms)",
    )
    ev.add_argument(
        "--zero-is-loss",
        action="store_true",
        help="treat x = 0 and y = 0 on the same row as data loss also for angles (--deg), where 0,0 is "
        "the centre; for pixel input it is the default (SMI, Tobii and others write 0,0 for a lost eye)",
    )
    ev.add_argument(
        "--keep-zero",
        action="store_true",
        help="for pixel input, keep rows with x = 0 and y = 0 as gaze positions (the top-left corner)",
    )
    ev.add_argument("--out", required=True, metavar="OUT.csv", help="the labels to write (columns t_s,label)")
    ev.set_defaults(func=_cmd_events)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``events`` to the ``vergence`` command's subparsers."""
    return _add_command(subparsers)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(
        prog="vergence events",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_arguments(parser)
    args = parser.parse_args(argv)
    status: int = args.func(args)
    return status


if __name__ == "__main__":
    sys.exit(main())
