"""The Lund 2013 hand-coded eye-movement corpus: reader and the paper's scoring.

Andersson, Larsson, Holmqvist, Stridh & Nystrom (2017), "One algorithm to rule them
all?", Behav Res 49:616-637: 500 Hz SMI HiSpeed recordings, every sample labelled by two
human coders (MN and RA) with the codes of ``backend.gaze.labels.EventLabel``. The data
live outside the repository (``../shared/data/lund2013_dev``, see its README); this
module only reads them, so the tests feed it small generated files.

Scoring, as the paper's: per event type a binary vector per sample (is / is not that
type), all recordings of one stimulus type pooled, only samples with ``in_ref == 1``,
and Cohen's kappa of the algorithm against both coders at once (``kappa_vs_coders``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.gaze.detection import Units

RATE_HZ = 500.0
DT_S = 1.0 / RATE_HZ
# SMI HiSpeed setup of the corpus: 1024 x 768 px on 0.38 x 0.30 m, viewed from 0.67 m.
UNITS = Units.screen((1024, 768), (38.0, 30.0), 67.0)
STIMULI = ("img", "dots", "video")
NO_LABEL = 0  # an empty label cell

# Event types scored (code, name); blink only for information (the paper does not rank it).
EVENT_TYPES: tuple[tuple[int, str], ...] = (
    (1, "fixation"),
    (2, "saccade"),
    (3, "pso"),
    (4, "pursuit"),
    (5, "blink"),
)

# The paper's kappas over all its recordings, per stimulus type (img, dots, video); None
# where it gives none. As the corpus README lists them (Andersson et al. 2017).
_Triple = tuple[float, float, float] | None
PUBLISHED: tuple[tuple[str, _Triple, _Triple], ...] = (
    # name, fixation (img, dots, video), saccade (img, dots, video)
    ("I-VT (45 deg/s)", (0.667, 0.030, 0.128), (0.750, 0.626, 0.756)),
    ("I-DT (2.7 deg, 55 ms)", (0.198, 0.004, 0.016), None),
    ("I-HMM", (0.674, 0.030, 0.127), (0.686, 0.603, 0.710)),
    ("I-KF", (0.634, 0.031, 0.137), (0.575, 0.459, 0.586)),
    ("NH", (0.517, -0.198, 0.010), (0.667, 0.599, 0.676)),
    ("LNS", None, (0.807, 0.750, 0.806)),
    ("coders MN vs RA", (0.84, 0.65, 0.65), (0.91, 0.81, 0.87)),
)


@dataclass(frozen=True)
class Recording:
    """One recording: times from its first sample [s], gaze [screen px], validity, the
    paper's analysis mask and both coders' labels (``NO_LABEL`` where a cell is empty)."""

    name: str
    stimulus: str
    t_s: NDArray[np.float64]
    x_px: NDArray[np.float64]
    y_px: NDArray[np.float64]
    valid: NDArray[np.bool_]
    in_ref: NDArray[np.bool_]
    mn: NDArray[np.int8]
    ra: NDArray[np.int8]

    def __len__(self) -> int:
        return len(self.t_s)


def _number(cell: str | None) -> float:
    if cell is None or not cell.strip():
        return math.nan
    return float(cell)


def _label(cell: str | None) -> int:
    value = _number(cell)
    return NO_LABEL if not math.isfinite(value) else int(value)


def fill_times(t_us: NDArray[np.float64], dt_s: float = DT_S) -> NDArray[np.float64]:
    """Times in seconds from the first sample. A time that is missing (NaN), zero or not
    after the previous one (the blank ``t_us`` of the ``dots`` files, the t = 0 padding
    rows at some files' ends) becomes the previous time + ``dt_s``; missing times before
    the first usable one count back from it in steps of ``dt_s``."""
    raw = np.asarray(t_us, dtype=np.float64) * 1e-6
    usable = np.isfinite(raw) & (raw != 0.0)
    out = np.empty(len(raw))
    if not len(raw):
        return out
    first = int(np.argmax(usable)) if usable.any() else len(raw)
    start = float(raw[first]) if first < len(raw) else 0.0
    out[:first] = start - dt_s * np.arange(first, 0, -1)
    prev = out[first - 1] if first else -math.inf
    for i in range(first, len(raw)):
        s = float(raw[i])
        out[i] = s if usable[i] and s > prev else prev + dt_s
        prev = out[i]
    return out - out[0]


def read_recording(path: str | Path, stimulus: str | None = None) -> Recording:
    """One corpus CSV. ``x_px == y_px == 0`` (or blank) is data loss; the coder MN's labels
    are ``label_MN_fixed`` (MN with the published correction), RA's ``label_RA``."""
    path = Path(path)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    t_us = np.array([_number(r.get("t_us")) for r in rows], dtype=np.float64)
    x = np.array([_number(r.get("x_px")) for r in rows], dtype=np.float64)
    y = np.array([_number(r.get("y_px")) for r in rows], dtype=np.float64)
    valid = np.isfinite(x) & np.isfinite(y) & ~((x == 0.0) & (y == 0.0))
    in_ref = np.array([_label(r.get("in_ref")) == 1 for r in rows], dtype=np.bool_)
    mn = np.array([_label(r.get("label_MN_fixed")) for r in rows], dtype=np.int8)
    ra = np.array([_label(r.get("label_RA")) for r in rows], dtype=np.int8)
    return Recording(
        name=path.stem,
        stimulus=stimulus if stimulus is not None else path.parent.name,
        t_s=fill_times(t_us),
        x_px=x,
        y_px=y,
        valid=valid,
        in_ref=in_ref,
        mn=mn,
        ra=ra,
    )


def read_corpus(root: str | Path) -> dict[str, list[Recording]]:
    """Every ``<root>/<stimulus>/*.csv``, by stimulus type, in name order."""
    root = Path(root)
    corpus: dict[str, list[Recording]] = {}
    for stimulus in STIMULI:
        files = sorted((root / stimulus).glob("*.csv"))
        if files:
            corpus[stimulus] = [read_recording(p, stimulus) for p in files]
    return corpus


def cohen_kappa(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float:
    """Cohen's kappa of two binary ratings of the same items: (po - pe) / (1 - pe), with
    po the observed agreement and pe the agreement expected from the two marginals. NaN
    when pe == 1 (both raters constant and equal: kappa is undefined)."""
    a = np.asarray(a, dtype=np.bool_)
    b = np.asarray(b, dtype=np.bool_)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError("two 1-D ratings of one length are needed")
    n = len(a)
    if n == 0:
        return math.nan
    po = float(np.count_nonzero(a == b)) / n
    pa = float(np.count_nonzero(a)) / n
    pb = float(np.count_nonzero(b)) / n
    pe = pa * pb + (1.0 - pa) * (1.0 - pb)
    if pe >= 1.0:
        return math.nan
    return (po - pe) / (1.0 - pe)


def kappa_vs_coders(alg: NDArray[np.int8], mn: NDArray[np.int8], ra: NDArray[np.int8], code: int) -> float:
    """The paper's "against both coders" for one event type: the algorithm's binary vector
    is compared twice, once with each coder's. Read here as ONE Cohen's kappa over the
    concatenation, rater 1 = [alg, alg] and rater 2 = [MN, RA], so every sample counts
    once per coder and the expected agreement uses the pooled marginals of both coders
    (not the mean of two separate kappas, which differs slightly when the coders'
    marginals differ). A coder's empty cell (``NO_LABEL``) is "not this type"."""
    alg_b = np.asarray(alg) == code
    rater1 = np.concatenate([alg_b, alg_b])
    rater2 = np.concatenate([np.asarray(mn) == code, np.asarray(ra) == code])
    return cohen_kappa(rater1, rater2)


def pooled(recordings: Sequence[Recording], labels: Sequence[NDArray[np.int8]]) -> tuple[NDArray[np.int8], NDArray[np.int8], NDArray[np.int8]]:
    """Algorithm, MN and RA labels of every recording's ``in_ref`` samples, concatenated."""
    if len(recordings) != len(labels):
        raise ValueError("one label array per recording is needed")
    for rec, lab in zip(recordings, labels, strict=True):
        if len(lab) != len(rec):
            raise ValueError(f"{rec.name}: {len(lab)} labels for {len(rec)} samples")
    alg = np.concatenate([np.asarray(lab, dtype=np.int8)[r.in_ref] for r, lab in zip(recordings, labels, strict=True)])
    mn = np.concatenate([r.mn[r.in_ref] for r in recordings])
    ra = np.concatenate([r.ra[r.in_ref] for r in recordings])
    return alg, mn, ra


def score(recordings: Sequence[Recording], labels: Sequence[NDArray[np.int8]]) -> dict[int, float]:
    """Kappa against both coders per event type, the recordings pooled."""
    alg, mn, ra = pooled(recordings, labels)
    return {code: kappa_vs_coders(alg, mn, ra, code) for code, _ in EVENT_TYPES}


def score_coders(recordings: Sequence[Recording]) -> dict[int, float]:
    """MN against RA per event type, pooled and on ``in_ref`` samples like ``score``: plain
    Cohen's kappa of the two coders' binary vectors (the paper's inter-coder check)."""
    _, mn, ra = pooled(recordings, [r.mn for r in recordings])
    return {code: cohen_kappa(mn == code, ra == code) for code, _ in EVENT_TYPES}
