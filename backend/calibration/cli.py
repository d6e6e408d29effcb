"""``vergence calibration fit`` and ``vergence calibration predict``.

``backend/cli.py`` calls ``register(subparsers)``; each subcommand sets ``func(args) ->
int`` (the exit status). ``python -m backend.calibration.cli fit|predict ...`` runs the
same commands without the rest of the console. The files are described in
``backend.calibration.csvio``.

Inputs: with the glint columns in TRAIN, ``fit --inputs auto`` (the default) takes the
glint-measured head shift out of the pupils when at least half the rows with both pupils
have both glints, and stores the correction in the model (``GlintCorrected``); ``pupil``
ignores the glints, ``pupil+cr`` insists on them. ``predict`` with such a model needs the
glint columns in INPUT and the rows in time order (the correction is causal); a model
fitted on pupils alone ignores glint columns. With the head pose columns (all seven or none,
unit quaternions), ``auto`` prefers the head pose (``backend.calibration.head``: each eye's
camera geometry takes the head's movement out, and the model is ``HeadCorrected``);
``pupil+head`` insists on it, and ``predict`` with such a model needs the head pose columns.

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

from backend.calibration.csvio import (
    GLINT_COLUMNS,
    GLINTS,
    HEAD_POSE,
    HEAD_POSE_COLUMNS,
    atomic_write_bytes,
    read_table,
    write_predictions,
)
from backend.calibration.head import HeadCorrection
from backend.calibration.model import (
    HEAD_SPAN_TO_LEARN_CM,
    INPUT_KINDS,
    METHODS,
    MIN_VALID_ROWS,
    CalibrationData,
    FitOptions,
    GlintCorrected,
    HeadCorrected,
    fit_calibration,
    head_span_cm,
    load_model,
    with_correction,
    with_inputs,
)
from backend.errors import CalibrationError, InputDataError, VergenceError

log = logging.getLogger(__name__)


def _out(msg: str) -> None:
    sys.stdout.write(msg + "\n")


def _fail(msg: str) -> None:
    sys.stderr.write(f"error: {msg}\n")


def _warn(msg: str) -> None:
    sys.stderr.write(f"warning: {msg}\n")


INPUT_CHOICES = ("auto", *INPUT_KINDS)


def run_fit(
    train_path: str,
    out_path: str,
    method: str = "gp",
    *,
    inputs: str = "auto",
    seed: int = 0,
    lag_s: float | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Fit a calibration to a TRAIN file and write the model file (atomically).

    ``inputs``: "auto", "pupil" or "pupil+cr" (see the module docstring). The summary says
    which were used (``inputs``), the share of the rows with both pupils that had both
    glints (``glint_share``, None without glint columns) and whether head pose columns were
    read and ignored (``head_pose``)."""
    if method not in METHODS:
        raise InputDataError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    if inputs not in INPUT_CHOICES:
        raise InputDataError(f"unknown inputs {inputs!r}; use one of {', '.join(INPUT_CHOICES)}")
    table = read_table(train_path, with_targets=True, time_order="strict", groups=(GLINTS, HEAD_POSE))
    assert table.target_xyz_cm is not None
    if inputs == "pupil+head" and table.head_xyz_cm is None:
        raise InputDataError(
            f"{train_path}: --inputs pupil+head needs the head pose columns {', '.join(HEAD_POSE_COLUMNS)}, and the "
            "header has none of them. Add them, or use --inputs auto or pupil"
        )
    if inputs == "pupil+cr" and table.left_cr_px is None:
        raise InputDataError(
            f"{train_path}: --inputs pupil+cr needs the glint columns {', '.join(GLINT_COLUMNS)}, and the header "
            "has none of them. Add them (cells empty where no glint was found), or use --inputs auto or pupil"
        )
    valid = np.all(np.isfinite(table.left_xy_px), axis=1) & np.all(np.isfinite(table.right_xy_px), axis=1)
    if int(valid.sum()) < MIN_VALID_ROWS:
        raise CalibrationError(
            f"{train_path}: only {int(valid.sum())} of {len(table)} rows have both pupils; a calibration needs at least "
            f"{MIN_VALID_ROWS}. Record a longer calibration or check the pupil detection"
        )
    glint_share: float | None = None
    if table.left_cr_px is not None and table.right_cr_px is not None:
        both = (
            valid
            & np.all(np.isfinite(table.left_cr_px), axis=1)
            & np.all(np.isfinite(table.right_cr_px), axis=1)
        )
        glint_share = float(both.sum() / valid.sum())
    data = CalibrationData(
        table.t_s,
        table.left_xy_px,
        table.right_xy_px,
        table.target_xyz_cm,
        table.left_cr_px,
        table.right_cr_px,
        table.head_xyz_cm,
        table.head_quat_wxyz,
    )
    try:
        data, correction = with_inputs(data, inputs)
    except CalibrationError as exc:
        raise CalibrationError(f"{train_path}: {exc}") from exc
    used = "pupil" if correction is None else "pupil+head" if isinstance(correction, HeadCorrection) else "pupil+cr"
    if used == "pupil+head" and table.left_cr_px is not None and not quiet:
        _out("glint columns not used: with the head pose, the head model takes the head's movement out")
    if used != "pupil+head" and table.head_xyz_cm is not None and inputs == "auto" and not quiet:
        posed = np.all(np.isfinite(table.head_xyz_cm), axis=1)
        span = head_span_cm(table.head_xyz_cm[posed]) if posed.any() else 0.0
        _out(
            f"head pose columns not used: the head moved only {span:.2f} cm during the calibration, too little "
            f"to learn the head geometry from ({HEAD_SPAN_TO_LEARN_CM:.1f} cm needed; --inputs pupil+head uses it anyway)"
        )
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
    stored = with_correction(model, correction)
    atomic_write_bytes(out_path, stored.to_bytes())
    info = model.info
    summary = {
        "method": method,
        "inputs": used,
        "glint_share": glint_share,
        "head_pose": "used" if used == "pupil+head" else None if table.head_xyz_cm is None else "not used",
        "rows": len(table),
        "points": info.get("n_points"),
        "outliers": info.get("n_outliers"),
        "lag_s": info.get("lag_s"),
        "seconds": time.perf_counter() - t0,
    }
    if not quiet:
        _out(f"inputs: {_describe_inputs(used, inputs, glint_share)}")
        extra = f", transform {info.get('transform')}" if method == "gp" else ""
        _out(
            f"fitted {method} on {summary['points']} points chosen from {summary['rows']} rows "
            f"({summary['outliers']} rejected as outliers, lag {float(summary['lag_s'] or 0.0) * 1000:.0f} ms{extra}) "
            f"in {summary['seconds']:.1f} s -> {out_path}"
        )
    return summary


def _describe_inputs(used: str, asked: str, glint_share: float | None) -> str:
    if used == "pupil+head":
        return "pupils and the head pose (the head model takes the head's movement out)"
    if used == "pupil+cr":
        return f"pupils and glints (both glints on {glint_share or 0.0:.0%} of the rows with both pupils)"
    if glint_share is None:
        return "pupils alone (no glint columns)"
    if asked == "pupil":
        return "pupils alone (--inputs pupil; the glint columns are not used)"
    return (
        f"pupils alone: both glints on only {glint_share:.0%} of the rows with both pupils, too few for "
        "--inputs auto (--inputs pupil+cr uses them anyway)"
    )


def run_predict(model_path: str, input_path: str, out_path: str, *, quiet: bool = False) -> int:
    """Predict every INPUT row with a model file; write OUTPUT atomically; returns the row count."""
    p = Path(model_path)
    if not p.is_file():
        raise InputDataError(f"{model_path}: model file not found. Fit one with `vergence calibration fit`.")
    try:
        model = load_model(p.read_bytes())
    except CalibrationError as exc:
        raise CalibrationError(f"{model_path}: {exc}") from exc
    uses_glints = isinstance(model, GlintCorrected)
    require = {}
    if uses_glints:
        require[GLINTS] = (
            f"The calibration {model_path} was fitted with glints: add the columns "
            f"{', '.join(GLINT_COLUMNS)} (cells empty where no glint was found), or use a calibration "
            "fitted on pupils alone (`vergence calibration fit --inputs pupil`)"
        )
    if isinstance(model, HeadCorrected):
        require[HEAD_POSE] = (
            f"The calibration {model_path} was fitted with the head pose: add the columns "
            f"{', '.join(HEAD_POSE_COLUMNS)} (cells empty where the head was not tracked), or use a calibration "
            "fitted without it (`vergence calibration fit --inputs pupil`)"
        )
    table = read_table(
        input_path, with_targets=False, time_order="nondecreasing" if uses_glints else "any", require=require
    )
    if isinstance(model, GlintCorrected):
        mean, sd = model.predict(
            table.left_xy_px,
            table.right_xy_px,
            t_s=table.t_s,
            left_cr_px=table.left_cr_px,
            right_cr_px=table.right_cr_px,
        )
    elif isinstance(model, HeadCorrected):
        mean, sd = model.predict(
            table.left_xy_px, table.right_xy_px, head_xyz_cm=table.head_xyz_cm, head_q_wxyz=table.head_quat_wxyz
        )
    else:
        mean, sd = model.predict(table.left_xy_px, table.right_xy_px)
        if table.has_columns(GLINTS) and not quiet:
            _out(f"glint columns ignored: {model_path} was fitted on pupils alone")
    if table.has_columns(HEAD_POSE) and not isinstance(model, HeadCorrected):
        _warn(f"{input_path}: head pose columns ignored: {model_path} was fitted without the head pose")
    write_predictions(out_path, table.t_text, mean, sd)
    n_pred = int(np.sum(np.all(np.isfinite(mean), axis=1)))
    if not quiet:
        _out(f"predicted {n_pred} of {len(table)} rows with the {model.method} calibration -> {out_path}")
    return len(table)


def _cmd_fit(args: argparse.Namespace) -> int:
    try:
        run_fit(
            args.train,
            args.out,
            args.method,
            inputs=args.inputs,
            seed=args.seed,
            lag_s=args.lag_s,
            quiet=args.quiet,
        )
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
        "target_x_cm,target_y_cm,target_z_cm (pupil cells empty where that eye was not detected). Optional "
        "groups, all of a group's columns or none: glints left_cr_x_px,left_cr_y_px,right_cr_x_px,right_cr_y_px "
        "(cells empty where no glint was found); head pose head_x_cm,head_y_cm,head_z_cm,head_qw,head_qx,"
        "head_qy,head_qz (position of a head point near the eyes in the targets' frame, unit quaternion; "
        "the head model then follows a head that moves, see --inputs).",
    )
    fit.add_argument("train", help="TRAIN.csv")
    fit.add_argument(
        "--method", choices=METHODS, default="gp", help="gp (default) or poly (2nd-order polynomial baseline)"
    )
    fit.add_argument(
        "--inputs",
        choices=INPUT_CHOICES,
        default="auto",
        help="auto (default: the head pose where at least half the rows with both pupils have one, else glints "
        "on the same rule), pupil (ignore both), pupil+cr (require glints) or pupil+head (require the head pose)",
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
        description="INPUT columns: t_s,left_x_px,left_y_px,right_x_px,right_y_px, plus "
        "left_cr_x_px,left_cr_y_px,right_cr_x_px,right_cr_y_px when the model was fitted with glints (then the "
        "rows must be in time order); glint columns are ignored by a model fitted on pupils alone, head pose "
        "columns by every model of this version. OUT columns: "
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
