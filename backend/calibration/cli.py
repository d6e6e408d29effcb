"""``vergence calibration fit`` and ``vergence calibration predict``.

``backend/cli.py`` calls ``register(subparsers)``; each subcommand sets ``func(args) ->
int`` (the exit status). ``python -m backend.calibration.cli fit|predict ...`` runs the
same commands without the rest of the console.

Exit status: 0 on success, 2 when an input is wrong (the message on stderr names the
file, line and column and says what to do; no output file is written), 1 when the data
are readable but cannot be calibrated (e.g. too few valid rows).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from backend.calibration.csvio import atomic_write_bytes, read_table, write_predictions
from backend.calibration.model import (
    METHODS,
    MIN_VALID_ROWS,
    CalibrationData,
    FitOptions,
    fit_calibration,
    load_model,
)
from backend.errors import CalibrationError, InputDataError, VergenceError

log = logging.getLogger(__name__)


def _out(msg: str) -> None:
    sys.stdout.write(msg + "\n")


def _fail(msg: str) -> None:
    sys.stderr.write(f"error: {msg}\n")


def run_fit(
    train_path: str,
    out_path: str,
    method: str = "gp",
    *,
    seed: int = 0,
    lag_s: float | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Fit a calibration to a TRAIN file and write the model file (atomically)."""
    if method not in METHODS:
        raise InputDataError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    table = read_table(train_path, with_targets=True, strictly_increasing_t=True)
    assert table.target_xyz_cm is not None
    valid = np.all(np.isfinite(table.left_xy_px), axis=1) & np.all(np.isfinite(table.right_xy_px), axis=1)
    if int(valid.sum()) < MIN_VALID_ROWS:
        raise CalibrationError(
            f"{train_path}: only {int(valid.sum())} of {len(table)} rows have both pupils; a calibration needs at least "
            f"{MIN_VALID_ROWS}. Record a longer calibration or check the pupil detection"
        )
    data = CalibrationData(table.t_s, table.left_xy_px, table.right_xy_px, table.target_xyz_cm)
    t0 = time.perf_counter()
    last = [-1.0]

    def progress(stage: str, fraction: float) -> None:
        if not quiet and fraction - last[0] >= 0.2:
            last[0] = fraction
            _out(f"  {fraction:4.0%} {stage}")

    try:
        model = fit_calibration(
            data, method, progress=progress, rng=np.random.default_rng(seed), options=FitOptions(lag_s=lag_s)
        )
    except CalibrationError as exc:
        raise CalibrationError(f"{train_path}: {exc}") from exc
    atomic_write_bytes(out_path, model.to_bytes())
    info = model.info
    summary = {
        "method": method,
        "rows": len(table),
        "points": info.get("n_points"),
        "outliers": info.get("n_outliers"),
        "lag_s": info.get("lag_s"),
        "seconds": time.perf_counter() - t0,
    }
    if not quiet:
        extra = f", transform {info.get('transform')}" if method == "gp" else ""
        _out(
            f"fitted {method} on {summary['points']} points chosen from {summary['rows']} rows "
            f"({summary['outliers']} rejected as outliers, lag {float(summary['lag_s'] or 0.0) * 1000:.0f} ms{extra}) "
            f"in {summary['seconds']:.1f} s -> {out_path}"
        )
    return summary


def run_predict(model_path: str, input_path: str, out_path: str, *, quiet: bool = False) -> int:
    """Predict every INPUT row with a model file; write OUTPUT atomically; returns the row count."""
    p = Path(model_path)
    if not p.is_file():
        raise InputDataError(f"{model_path}: model file not found. Fit one with `vergence calibration fit`.")
    try:
        model = load_model(p.read_bytes())
    except CalibrationError as exc:
        raise CalibrationError(f"{model_path}: {exc}") from exc
    table = read_table(input_path, with_targets=False, strictly_increasing_t=False)
    mean, sd = model.predict(table.left_xy_px, table.right_xy_px)
    write_predictions(out_path, table.t_text, mean, sd)
    n_pred = int(np.sum(np.all(np.isfinite(mean), axis=1)))
    if not quiet:
        _out(f"predicted {n_pred} of {len(table)} rows with the {model.method} calibration -> {out_path}")
    return len(table)


def _cmd_fit(args: argparse.Namespace) -> int:
    try:
        run_fit(args.train, args.out, args.method, seed=args.seed, lag_s=args.lag_s, quiet=args.quiet)
    except InputDataError as exc:
        _fail(str(exc))
        return 2
    except VergenceError as exc:
        _fail(str(exc))
        return 1
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    try:
        run_predict(args.model, args.input, args.out, quiet=args.quiet)
    except InputDataError as exc:
        _fail(str(exc))
        return 2
    except VergenceError as exc:
        _fail(str(exc))
        return 1
    return 0


def _add_commands(sub: Any) -> None:
    fit = sub.add_parser(
        "fit",
        help="fit a calibration to a TRAIN.csv of full-rate rows",
        description="Fit a 3-D gaze calibration. TRAIN columns: t_s,left_x_px,left_y_px,right_x_px,right_y_px,"
        "target_x_cm,target_y_cm,target_z_cm (pupil cells empty where that eye was not detected).",
    )
    fit.add_argument("train", help="TRAIN.csv")
    fit.add_argument(
        "--method", choices=METHODS, default="gp", help="gp (default) or poly (2nd-order polynomial baseline)"
    )
    fit.add_argument("--out", required=True, help="model file to write")
    fit.add_argument("--seed", type=int, default=0, help="random seed of the fit (subsets, restarts)")
    fit.add_argument(
        "--lag-s", type=float, default=None, help="marker lag [s] to use instead of estimating it"
    )
    fit.add_argument("--quiet", action="store_true")
    fit.set_defaults(func=_cmd_fit)
    pred = sub.add_parser(
        "predict",
        help="predict 3-D gaze points for an INPUT.csv",
        description="INPUT columns: t_s,left_x_px,left_y_px,right_x_px,right_y_px. OUT columns: "
        "t_s,x_cm,y_cm,z_cm,sd_x_cm,sd_y_cm,sd_z_cm (empty where a pupil is missing or there is no sd).",
    )
    pred.add_argument("model", help="model file from `fit`")
    pred.add_argument("input", help="INPUT.csv")
    pred.add_argument("--out", required=True, help="OUT.csv to write")
    pred.add_argument("--quiet", action="store_true")
    pred.set_defaults(func=_cmd_predict)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``calibration fit|predict`` to the ``vergence`` command's subparsers."""
    cal = subparsers.add_parser("calibration", help="fit and apply 3-D gaze calibrations offline")
    sub = cal.add_subparsers(dest="calibration_command", required=True)
    _add_commands(sub)
    return cal


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(
        prog="vergence calibration", description="Fit and apply 3-D gaze calibrations."
    )
    sub = parser.add_subparsers(dest="calibration_command", required=True)
    _add_commands(sub)
    args = parser.parse_args(argv)
    status: int = args.func(args)
    return status


if __name__ == "__main__":
    sys.exit(main())
