"""A small synthetic binocular participant for the calibration unit tests.

Pinhole eye cameras look at eyes that rotate about their centres towards the target; the
pupil centre sits ``eye_radius_cm`` in front of the rotation centre. Noise, blinks (with
half-closed lids around them), glints taken for the pupil and a marker stream with its
own rate, lag and timestamp jitter are optional. Deliberately independent of
``sim/participant.py`` so the tests do not follow the simulator's quirks.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _unit(v: FloatArray) -> FloatArray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class SynthParams:
    head_cm: tuple[float, float, float] = (0.0, 75.0, 25.0)
    ipd_cm: float = 6.3
    eye_radius_cm: float = 1.1
    focal_px: float = 650.0
    cam_offset_cm: tuple[float, float, float] = (0.0, -3.5, -3.0)  # in front of and below each eye
    cam_roll_rad: tuple[float, float] = (0.0, 0.0)
    image_centre_px: tuple[float, float] = (160.0, 160.0)
    noise_px: float = 0.4
    pursuit_lag_s: float = 0.03
    blink_interval_s: float = 4.0  # mean time between blinks; inf: no blinks
    blink_s: float = 0.15
    glint_prob: float = 0.003

    @staticmethod
    def sample(rng: np.random.Generator, **overrides: float) -> SynthParams:
        p = SynthParams(
            head_cm=(
                float(rng.normal(0, 1.5)),
                float(75 + rng.normal(0, 2.0)),
                float(25 + rng.normal(0, 1.5)),
            ),
            ipd_cm=float(rng.uniform(5.8, 6.9)),
            eye_radius_cm=float(rng.uniform(1.0, 1.25)),
            focal_px=float(rng.uniform(550, 750)),
            cam_offset_cm=(
                float(rng.normal(0, 0.3)),
                float(-3.5 + rng.normal(0, 0.3)),
                float(-3.0 + rng.normal(0, 0.3)),
            ),
            cam_roll_rad=(float(rng.normal(0, 0.1)), float(rng.normal(0, 0.1))),
        )
        return replace(p, **overrides)  # type: ignore[arg-type]


def project_pupils(params: SynthParams, targets_cm: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Noise-free pupil centres (n, 2) [px] of the left and right eye fixating the targets."""
    tgt = np.atleast_2d(np.asarray(targets_cm, dtype=np.float64))
    head = np.asarray(params.head_cm)
    out = []
    for sign, roll in ((-1.0, params.cam_roll_rad[0]), (1.0, params.cam_roll_rad[1])):
        c = head + np.array([sign * params.ipd_cm / 2, 0.0, 0.0])
        pupil = c + params.eye_radius_cm * _unit(tgt - c)
        cam = c + np.asarray(params.cam_offset_cm)
        zc = _unit(c - cam)
        xc = _unit(np.array([1.0, 0.0, 0.0]) - zc[0] * zc)
        yc = np.cross(zc, xc)
        cr, sr = np.cos(roll), np.sin(roll)
        xr, yr = cr * xc + sr * yc, -sr * xc + cr * yc
        rel = pupil - cam
        depth = rel @ zc
        u = params.image_centre_px[0] + params.focal_px * (rel @ xr) / depth
        v = params.image_centre_px[1] + params.focal_px * (rel @ yr) / depth
        out.append(np.stack([u, v], axis=1))
    return out[0], out[1]


@dataclass(frozen=True)
class SynthRecording:
    t_s: FloatArray
    left_xy_px: FloatArray
    right_xy_px: FloatArray
    gaze_target_cm: FloatArray  # where the eyes actually pointed
    marker_t_s: FloatArray
    marker_xyz_cm: FloatArray


def simulate(
    params: SynthParams,
    position_at: object,
    duration_s: float,
    rng: np.random.Generator,
    *,
    rate_hz: float = 120.0,
    marker_rate_hz: float = 100.0,
    marker_lag_s: float = 0.0,
    marker_jitter_s: float = 0.0,
    t0_s: float = 0.0,
) -> SynthRecording:
    """Eye samples at ``rate_hz`` following ``position_at(t array) -> (n, 3)``; the marker
    stream samples the same path at ``marker_rate_hz`` and stamps it ``marker_lag_s`` late
    (plus Gaussian jitter of sd ``marker_jitter_s``)."""
    pos = position_at  # callable (n,) -> (n, 3)
    n = int(duration_s * rate_hz)
    t = t0_s + np.arange(n) / rate_hz
    gaze = pos(t - t0_s - params.pursuit_lag_s)  # type: ignore[operator]
    left, right = project_pupils(params, gaze)
    left = left + rng.normal(0, params.noise_px, left.shape)
    right = right + rng.normal(0, params.noise_px, right.shape)
    if np.isfinite(params.blink_interval_s):
        tb = t0_s + rng.uniform(0.5, 2 * params.blink_interval_s)
        while tb < t[-1]:
            closed = (t >= tb) & (t < tb + params.blink_s)
            lid = ((t >= tb - 0.05) & (t < tb)) | (
                (t >= tb + params.blink_s) & (t < tb + params.blink_s + 0.06)
            )
            left[closed] = np.nan
            right[closed] = np.nan
            left[lid, 1] += rng.uniform(1.5, 4.0)
            right[lid, 1] += rng.uniform(1.5, 4.0)
            tb += params.blink_s + rng.exponential(params.blink_interval_s)
    glint = rng.random(n) < params.glint_prob
    for i in np.flatnonzero(glint):
        eye = left if rng.random() < 0.5 else right
        eye[i] += rng.normal(0, 15.0, 2)
    mn = int(duration_s * marker_rate_hz)
    mt_true = t0_s + np.arange(mn) / marker_rate_hz
    mx = pos(mt_true - t0_s)  # type: ignore[operator]
    mt = (
        mt_true + marker_lag_s + rng.normal(0, marker_jitter_s, mn)
        if marker_jitter_s > 0
        else mt_true + marker_lag_s
    )
    return SynthRecording(t, left, right, gaze, mt, mx)


def as_rows(rec: SynthRecording):  # type: ignore[no-untyped-def]
    """Full-rate rows: the (lagged) marker stream interpolated at the eye times."""
    from backend.calibration.model import CalibrationData

    order = np.argsort(rec.marker_t_s)
    mt, mx = rec.marker_t_s[order], rec.marker_xyz_cm[order]
    keep = (rec.t_s >= mt[0]) & (rec.t_s <= mt[-1])
    target = np.column_stack([np.interp(rec.t_s[keep], mt, mx[:, k]) for k in range(3)])
    return CalibrationData(rec.t_s[keep], rec.left_xy_px[keep], rec.right_xy_px[keep], target)


def _cell(v: float) -> str:
    return "" if not np.isfinite(v) else repr(float(v))


def write_train_csv(path: Path, rows, n: int | None = None, head=None) -> None:  # type: ignore[no-untyped-def]
    """The first ``n`` of ``rows`` (CalibrationData) as a TRAIN.csv of ``vergence calibration fit``:
    with the glint columns where ``rows`` has glints, the head pose columns where ``head`` (n, 7:
    x, y, z [cm], qw, qx, qy, qz) is given."""
    from backend.calibration.csvio import GLINT_COLUMNS, HEAD_POSE_COLUMNS, INPUT_COLUMNS, TARGET_COLUMNS

    k = len(rows) if n is None else n
    glints = rows.left_cr_px is not None
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                *INPUT_COLUMNS,
                *(GLINT_COLUMNS if glints else ()),
                *(HEAD_POSE_COLUMNS if head is not None else ()),
                *TARGET_COLUMNS,
            ]
        )
        for i in range(k):
            w.writerow(
                [
                    _cell(rows.t_s[i]),
                    *map(_cell, rows.left_xy_px[i]),
                    *map(_cell, rows.right_xy_px[i]),
                    *(map(_cell, [*rows.left_cr_px[i], *rows.right_cr_px[i]]) if glints else ()),
                    *(map(_cell, head[i]) if head is not None else ()),
                    *map(_cell, rows.target_xyz_cm[i]),
                ]
            )


def write_input_csv(path: Path, t, left, right, left_cr=None, right_cr=None, head=None) -> None:  # type: ignore[no-untyped-def]
    """Pupil rows (and glints, and the head pose (n, 7), where given) as an INPUT.csv of
    ``vergence calibration predict``."""
    from backend.calibration.csvio import GLINT_COLUMNS, HEAD_POSE_COLUMNS, INPUT_COLUMNS

    glints = left_cr is not None
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*INPUT_COLUMNS, *(GLINT_COLUMNS if glints else ()), *(HEAD_POSE_COLUMNS if head is not None else ())])
        for i in range(len(t)):
            w.writerow(
                [
                    _cell(t[i]),
                    *map(_cell, left[i]),
                    *map(_cell, right[i]),
                    *(map(_cell, [*left_cr[i], *right_cr[i]]) if glints else ()),
                    *(map(_cell, head[i]) if head is not None else ()),
                ]
            )
