"""Readers for issue 15's development data: human-labelled eye movements from other labs.

The data live outside the repository, in ``../shared/data/events_dev/`` (GazeCom,
Hollywood2EM, lookAtPoint_EL) and ``../shared/data/lund2013_dev/`` (Lund 2013); their
shared README (``../shared/data/README.md``) documents the setups quoted below. This
module only reads them, so the tests feed it small files written in each format.

Every reader returns ``EventRecording``s: time stamps [s from the first sample], gaze
x/y in degrees of visual angle, validity, the sampling rate, the participant (for
grouped folds) and each coder's per-sample labels on ONE shared label set, the codes of
``backend.gaze.labels.EventLabel``:

    1 fixation, 2 saccade, 3 pso, 4 pursuit, 5 blink, 6 undefined

Screen pixels become degrees as ``backend.gaze.detection.Units.screen`` does in the
kernel (flat screen, the eye on the centre normal; azimuth, then elevation over the
horizontal distance), with each axis scaled by its own documented mm per px.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.gaze.labels import EventLabel
from benchmarks import lund

FIX = int(EventLabel.FIXATION)
SAC = int(EventLabel.SACCADE)
PSO = int(EventLabel.PSO)
PUR = int(EventLabel.PURSUIT)
BLINK = int(EventLabel.BLINK)
UNDEF = int(EventLabel.UNKNOWN)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
DEFAULT_ROOTS: dict[str, Path] = {
    "lund2013": SHARED / "lund2013_dev",
    "gazecom": SHARED / "events_dev" / "gazecom",
    "hollywood2em": SHARED / "events_dev" / "hollywood2em",
    "lookatpoint_el": SHARED / "events_dev" / "lookatpoint_el",
}

# Geometry as the shared README gives it: (width px, height px), (width mm, height mm), distance mm.
GAZECOM_GEOMETRY = ((1280.0, 720.0), (400.0, 225.0), 450.0)
HOLLYWOOD2EM_GEOMETRY = ((528.0, 224.0), (475.0, 290.0), 600.0)
LUND_GEOMETRY = ((1024.0, 768.0), (380.0, 300.0), 670.0)
GAZECOM_RATE_HZ = 250.0
HOLLYWOOD2EM_RATE_HZ = 500.0
LOOKATPOINT_RATE_HZ = 1000.0

# Text labels of the three events_dev sets -> shared codes (see each reader's docstring).
TEXT_LABELS: dict[str, int] = {
    "fixation": FIX,
    "saccade": SAC,
    "pso": PSO,
    "pursuit": PUR,
    "blink": BLINK,
    "noise": UNDEF,
    "unknown": UNDEF,
    "": UNDEF,
}


@dataclass(frozen=True, eq=False)
class EventRecording:
    """One recording on the shared label set. ``scored`` marks the samples that count in
    the scores (Lund's ``in_ref``; every sample elsewhere). ``coders`` maps a coder's name
    to one label code per sample."""

    dataset: str
    name: str
    group: str  # the participant: the unit of the grouped folds
    rate_hz: float
    t_s: NDArray[np.float64]
    x_deg: NDArray[np.float64]
    y_deg: NDArray[np.float64]
    valid: NDArray[np.bool_]
    scored: NDArray[np.bool_]
    coders: dict[str, NDArray[np.int8]]

    def __len__(self) -> int:
        return len(self.t_s)


def screen_to_deg(
    x_px: NDArray[np.float64],
    y_px: NDArray[np.float64],
    screen_px: tuple[float, float],
    screen_mm: tuple[float, float],
    distance_mm: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Screen pixels (origin top left) -> azimuth, elevation [deg] about the screen centre,
    the formula of ``backend.gaze.kernels`` (exact for a flat screen), per-axis scales."""
    xc = (np.asarray(x_px, dtype=np.float64) - 0.5 * screen_px[0]) * screen_mm[0] / screen_px[0]
    yc = (np.asarray(y_px, dtype=np.float64) - 0.5 * screen_px[1]) * screen_mm[1] / screen_px[1]
    az = np.degrees(np.arctan2(xc, distance_mm))
    el = np.degrees(np.arctan2(yc, np.sqrt(xc * xc + distance_mm * distance_mm)))
    return az, el


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _col(rows: Sequence[dict[str, str]], name: str) -> NDArray[np.float64]:
    def num(cell: str | None) -> float:
        if cell is None or not cell.strip() or cell.strip().lower() == "nan":
            return math.nan
        return float(cell)

    return np.array([num(r.get(name)) for r in rows], dtype=np.float64)


def _labels(rows: Sequence[dict[str, str]], name: str, path: Path) -> NDArray[np.int8]:
    out = np.empty(len(rows), dtype=np.int8)
    for i, r in enumerate(rows):
        text = (r.get(name) or "").strip().lower()
        if text not in TEXT_LABELS:
            raise ValueError(f"{path}: row {i + 2}: unknown label {text!r} in column {name}")
        out[i] = TEXT_LABELS[text]
    return out


def _participant(stem: str, pattern: str) -> str:
    m = re.match(pattern, stem)
    return m.group(1) if m else stem


def read_gazecom(path: str | Path) -> EventRecording:
    """One GazeCom file (``t_s,x_px,y_px,confidence,label``), as the shared README says:
    EyeLink II at 250 Hz, screen 1280 x 720 px on 400 x 225 mm viewed from 450 mm; only
    the final expert label (one coder, ``expert``); ``t_s`` is the sample index / 250.

    Labels (README: "fixation, saccade, pursuit, noise (noise also holds blinks and
    whatever the coders left unknown)"): fixation -> fixation, saccade -> saccade,
    pursuit -> pursuit, noise -> undefined (blinks cannot be told apart from it, so no
    GazeCom sample is a blink). Valid: ``confidence`` > 0, finite x/y and not x == y == 0.
    The participant is the file name's prefix (``AAF_beach`` -> ``AAF``)."""
    path = Path(path)
    rows = _rows(path)
    x, y = _col(rows, "x_px"), _col(rows, "y_px")
    conf = _col(rows, "confidence")
    valid = np.isfinite(x) & np.isfinite(y) & (np.nan_to_num(conf) > 0) & ~((x == 0) & (y == 0))
    xd, yd = screen_to_deg(x, y, *GAZECOM_GEOMETRY)
    n = len(rows)
    return EventRecording(
        dataset="gazecom",
        name=path.stem,
        group=_participant(path.stem, r"([^_]+)_"),
        rate_hz=GAZECOM_RATE_HZ,
        t_s=np.arange(n, dtype=np.float64) / GAZECOM_RATE_HZ,
        x_deg=xd,
        y_deg=yd,
        valid=valid,
        scored=np.ones(n, dtype=np.bool_),
        coders={"expert": _labels(rows, "label", path)},
    )


def read_hollywood2em(path: str | Path) -> EventRecording:
    """One Hollywood2EM file (``t_s,x_px,y_px,confidence,label_student,label_expert``),
    as the shared README says: 500 Hz with real time stamps; video 528 x 224 px shown
    475 x 290 mm at 600 mm (the two axes' mm per px differ, 0.90 and 1.29: taken as
    documented, each axis with its own scale); two coders, ``student`` and ``expert``
    (the final label).

    Labels: fixation, saccade, pursuit as themselves, noise -> undefined (no blink
    label in this set). Valid: ``confidence`` > 0, finite x/y, neither coordinate exactly
    0 (the files' loss rows hold 0 in one or both) and within one half frame of the
    video (the files hold far off-screen positions such as -352, -560 with confidence
    1 inside blinks). The participant is the file name's prefix (``001_...`` -> ``001``);
    times start at 0 at the first sample."""
    path = Path(path)
    rows = _rows(path)
    x, y = _col(rows, "x_px"), _col(rows, "y_px")
    conf = _col(rows, "confidence")
    (w, h), _, _ = HOLLYWOOD2EM_GEOMETRY
    with np.errstate(invalid="ignore"):
        inside = (x >= -0.5 * w) & (x <= 1.5 * w) & (y >= -0.5 * h) & (y <= 1.5 * h)
    valid = np.isfinite(x) & np.isfinite(y) & (np.nan_to_num(conf) > 0) & (x != 0) & (y != 0) & inside
    xd, yd = screen_to_deg(x, y, *HOLLYWOOD2EM_GEOMETRY)
    t = _col(rows, "t_s")
    t = lund.fill_times(t * 1e6, 1.0 / HOLLYWOOD2EM_RATE_HZ)
    return EventRecording(
        dataset="hollywood2em",
        name=path.stem,
        group=_participant(path.stem, r"(\d+)_"),
        rate_hz=HOLLYWOOD2EM_RATE_HZ,
        t_s=t,
        x_deg=xd,
        y_deg=yd,
        valid=valid,
        scored=np.ones(len(rows), dtype=np.bool_),
        coders={"student": _labels(rows, "label_student", path), "expert": _labels(rows, "label_expert", path)},
    )


def read_lookatpoint_el(path: str | Path) -> EventRecording:
    """One lookAtPoint_EL file (``t_s,x_deg,y_deg,valid,label``), as the shared README
    says: EyeLink 1000 Plus at 1000 Hz (its own filter on), positions already in degrees,
    ``valid`` 0 where the tracker lost the eye, one expert coder (``expert``), one
    participant per file (``lookAtPoint_EL_S1`` -> ``S1``).

    Labels: fixation, saccade, pso, blink as themselves, unknown -> undefined (no
    pursuit: a static point task)."""
    path = Path(path)
    rows = _rows(path)
    x, y = _col(rows, "x_deg"), _col(rows, "y_deg")
    flag = _col(rows, "valid")
    valid = np.isfinite(x) & np.isfinite(y) & (np.nan_to_num(flag) > 0)
    t = lund.fill_times(_col(rows, "t_s") * 1e6, 1.0 / LOOKATPOINT_RATE_HZ)
    m = re.search(r"(S\d+)$", path.stem)
    return EventRecording(
        dataset="lookatpoint_el",
        name=path.stem,
        group=m.group(1) if m else path.stem,
        rate_hz=LOOKATPOINT_RATE_HZ,
        t_s=t,
        x_deg=x,
        y_deg=y,
        valid=valid,
        scored=np.ones(len(rows), dtype=np.bool_),
        coders={"expert": _labels(rows, "label", path)},
    )


def read_lund(path: str | Path, stimulus: str | None = None) -> EventRecording:
    """One Lund 2013 file through ``benchmarks.lund.read_recording`` (SMI HiSpeed, 500 Hz;
    1024 x 768 px on 0.38 x 0.30 m at 0.67 m, per the shared README). Its codes are
    already the shared ones (1 fixation, 2 saccade, 3 pso, 4 pursuit, 5 blink,
    6 undefined); an empty cell becomes undefined. Coders ``MN`` (``label_MN_fixed``) and
    ``RA``; ``scored`` is ``in_ref``. The participant is the name's first part
    (``TH34_img_Europe`` -> ``TH34``); the dataset is ``lund2013/<stimulus>``."""
    rec = lund.read_recording(path, stimulus)
    xd, yd = screen_to_deg(rec.x_px, rec.y_px, *LUND_GEOMETRY)

    def shared(codes: NDArray[np.int8]) -> NDArray[np.int8]:
        return np.where(codes == lund.NO_LABEL, UNDEF, codes).astype(np.int8)

    return EventRecording(
        dataset=f"lund2013/{rec.stimulus}",
        name=rec.name,
        group=_participant(rec.name, r"([^_]+)_"),
        rate_hz=lund.RATE_HZ,
        t_s=rec.t_s,
        x_deg=xd,
        y_deg=yd,
        valid=rec.valid,
        scored=rec.in_ref,
        coders={"MN": shared(rec.mn), "RA": shared(rec.ra)},
    )


READERS: dict[str, Callable[[Path], EventRecording]] = {
    "gazecom": read_gazecom,
    "hollywood2em": read_hollywood2em,
    "lookatpoint_el": read_lookatpoint_el,
}


def read_dataset(name: str, root: str | Path | None = None, limit: int | None = None) -> list[EventRecording]:
    """Every recording of one dataset in name order (``lund2013``: every stimulus
    folder, ``img`` then ``dots`` then ``video``); ``limit`` keeps the first few."""
    folder = Path(root) if root is not None else DEFAULT_ROOTS[name]
    if name == "lund2013":
        files = [(p, s) for s in lund.STIMULI for p in sorted((folder / s).glob("*.csv"))]
        files = files[:limit] if limit is not None else files
        return [read_lund(p, s) for p, s in files]
    paths = sorted(folder.glob("*.csv"))
    paths = paths[:limit] if limit is not None else paths
    return [READERS[name](p) for p in paths]
