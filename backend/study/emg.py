"""Surface EMG import and analysis (paper 001, section III-D and Fig. 5).

Paper 001, III-D: "only 3 EMG channels where measured: on the deltoid, on the biceps brachii
and on triceps brachii. The EMG signal processing included the analysis of the Root Mean Square
value. [...] The data have been normalized w.r.t. the Maximum Voluntary Contraction value among
the experiment and averaged to extract some kind of indicator of the overall muscle activity."

Pipeline per channel: zero-phase Butterworth band-pass (20-450 Hz by default), full-wave
rectification, RMS in a centred moving window (0.1 s by default), normalisation to the MVC
(a separate MVC recording, or the maximum over the experiment as the paper does); the global
activity is the mean over muscles of the normalised envelopes. Runs (e.g. subroutine 1 without
the robot, subroutine 2 with it) are summarised by their mean normalised activity and compared
with a paired statistic (Fig. 5).

Readers: CSV (a time column ``t_s``/``time_s``/``time`` in seconds, one column per channel) and
EDF/EDF+/BDF through ``edfio``. A malformed, truncated or mislabelled file raises
:class:`~backend.errors.InputDataError` with a sentence naming the file and the problem.
Everything here is pure (no storage, no I/O except reading the given file).
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from scipy import signal, stats

from backend.errors import InputDataError

FloatArray = npt.NDArray[np.float64]
Source = str | Path | bytes | bytearray

#: The paper's three muscles (III-D), in the order they are reported.
DEFAULT_MUSCLES: tuple[str, ...] = ("deltoid", "biceps brachii", "triceps brachii")
TIME_COLUMNS: tuple[str, ...] = ("t_s", "time_s", "time")
DEFAULT_BAND_HZ: tuple[float, float] = (20.0, 450.0)
DEFAULT_RMS_WINDOW_S = 0.1
MIN_SAMPLES = 32
#: Largest relative deviation of one sampling interval from the median interval.
SAMPLING_TOLERANCE = 0.05
GLOBAL = "global"


@dataclass(frozen=True)
class EmgRecording:
    """An EMG recording: common time base (s), samples per channel, one sampling rate."""

    t_s: FloatArray
    channels: dict[str, FloatArray]
    rate_hz: float
    units: str = ""
    source_name: str = ""
    #: Events found in the file (EDF+ annotations): (time in recording seconds, text).
    events: tuple[tuple[float, str], ...] = field(default=())

    @property
    def n_samples(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def names(self) -> list[str]:
        return list(self.channels)


# ---------------------------------------------------------------- readers


def _load(source: Source, name: str | None) -> tuple[bytes, str]:
    if isinstance(source, bytes | bytearray):
        return bytes(source), name or "uploaded file"
    path = Path(source)
    try:
        return path.read_bytes(), name or path.name
    except OSError as exc:
        raise InputDataError(f"EMG file {name or str(path)!r} cannot be read: {exc.strerror or exc}") from exc


def read_emg_csv(
    source: Source,
    *,
    name: str | None = None,
    units: str = "",
    min_samples: int = MIN_SAMPLES,
    tolerance: float = SAMPLING_TOLERANCE,
) -> EmgRecording:
    """Read a CSV with a time column (``t_s``, ``time_s`` or ``time``, in seconds) and one
    column per channel. Comma, semicolon or tab separated; blank lines are skipped."""
    raw, fname = _load(source, name)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputDataError(
            f"EMG file {fname!r} is not UTF-8 text (byte {exc.start}); expected a CSV"
        ) from exc
    lines = text.splitlines()
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip()]
    if not numbered:
        raise InputDataError(f"EMG file {fname!r} is empty; expected a header line and samples")
    header_line = numbered[0][1]
    delimiter = ","
    if "," not in header_line:
        delimiter = ";" if ";" in header_line else "\t" if "\t" in header_line else ","
    rows = list(csv.reader(io.StringIO("\n".join(ln for _, ln in numbered)), delimiter=delimiter))
    header = [h.strip() for h in rows[0]]
    line_of = [n for n, _ in numbered]
    lowered = [h.casefold() for h in header]
    time_idx = next((lowered.index(c) for c in TIME_COLUMNS if c in lowered), None)
    if time_idx is None:
        raise InputDataError(
            f"EMG file {fname!r}, line {line_of[0]}: no time column; expected one named "
            f"{' or '.join(TIME_COLUMNS)} (seconds), found columns {header}"
        )
    seen: dict[str, int] = {}
    for j, h in enumerate(header):
        if not h:
            raise InputDataError(f"EMG file {fname!r}, line {line_of[0]}: column {j + 1} has no name")
        key = h.casefold()
        if key in seen:
            raise InputDataError(
                f"EMG file {fname!r}, line {line_of[0]}: channel name {h!r} appears twice "
                f"(columns {seen[key] + 1} and {j + 1}); each channel needs its own name"
            )
        seen[key] = j
    if len(header) < 2:
        raise InputDataError(f"EMG file {fname!r}: only a time column; expected at least one channel column")
    body = rows[1:]
    if len(body) < min_samples:
        raise InputDataError(
            f"EMG file {fname!r} has {len(body)} samples; at least {min_samples} are needed for the analysis"
        )
    data = np.empty((len(body), len(header)), dtype=np.float64)
    for i, row in enumerate(body):
        line = line_of[i + 1]
        if len(row) != len(header):
            hint = " (truncated?)" if len(row) < len(header) else ""
            raise InputDataError(
                f"EMG file {fname!r}, line {line}: {len(row)} cells, expected {len(header)}{hint}"
            )
        for j, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                raise InputDataError(
                    f"EMG file {fname!r}, line {line}, column {header[j]!r}: {cell.strip()!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise InputDataError(
                    f"EMG file {fname!r}, line {line}, column {header[j]!r}: {cell.strip()!r} is not a finite number"
                )
            data[i, j] = v
    t = data[:, time_idx]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise InputDataError(
            f"EMG file {fname!r}, line {line_of[k + 1]}, column {header[time_idx]!r}: time {t[k]:g} s is not "
            f"after {t[k - 1]:g} s of line {line_of[k]}; time must increase"
        )
    med = float(np.median(dt))
    dev = np.abs(dt - med) / med
    irregular = np.flatnonzero(dev > tolerance)
    if irregular.size:
        k = int(irregular[0]) + 1
        raise InputDataError(
            f"EMG file {fname!r}, line {line_of[k + 1]}, column {header[time_idx]!r}: sampling interval "
            f"{dt[k - 1]:g} s differs from the median {med:g} s by more than {tolerance:.0%}; "
            "the samples must be regularly spaced (a gap or a dropped sample?)"
        )
    channels = {header[j]: data[:, j].copy() for j in range(len(header)) if j != time_idx}
    return EmgRecording(t_s=t.copy(), channels=channels, rate_hz=1.0 / med, units=units, source_name=fname)


def read_emg_edf(
    source: Source,
    *,
    name: str | None = None,
    channels: Sequence[str] | None = None,
    min_samples: int = MIN_SAMPLES,
) -> EmgRecording:
    """Read an EDF, EDF+ or BDF file (told apart by its first byte) with ``edfio``.

    ``channels`` picks the EMG signals (all by default); they must share one sampling rate.
    EDF+ annotations become :attr:`EmgRecording.events` (usable as sync events)."""
    import edfio

    raw, fname = _load(source, name)
    if not raw:
        raise InputDataError(f"EMG file {fname!r} is empty; expected an EDF or BDF file")
    is_bdf = raw[:1] == b"\xff"
    kind = "BDF" if is_bdf else "EDF"
    if len(raw) < 256 or not (is_bdf and raw[1:8] == b"BIOSEMI" or raw[:8] == b"0       "):
        raise InputDataError(
            f"EMG file {fname!r} is not an EDF/BDF file (its header does not start with the EDF "
            "version '0' or the BDF marker); expected EDF, EDF+ or BDF"
        )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            edf = edfio.read_bdf(raw) if is_bdf else edfio.read_edf(raw)
            signals: list[Any] = list(edf.signals)
            loaded = [np.asarray(s.data, dtype=np.float64) for s in signals]
            annotations = list(edf.annotations)
        except Exception as exc:  # edfio raises ValueError/IndexError/... on malformed headers
            raise InputDataError(f"EMG file {fname!r} is not a readable {kind} file: {exc}") from exc
    for w in caught:
        msg = str(w.message)
        if "ncomplete data record" in msg or "indicates" in msg:
            raise InputDataError(
                f"EMG file {fname!r} is truncated: {msg.rstrip('.')}; re-export or copy the whole file"
            )
    if not signals:
        raise InputDataError(f"EMG file {fname!r} holds no signals")
    by_label = {s.label.strip(): i for i, s in enumerate(signals)}
    if len(by_label) != len(signals):
        labels = [s.label.strip() for s in signals]
        dup = next(lab for lab in labels if labels.count(lab) > 1)
        raise InputDataError(
            f"EMG file {fname!r}: signal label {dup!r} appears twice; each signal needs its own label"
        )
    chosen = list(channels) if channels is not None else list(by_label)
    missing = [c for c in chosen if c not in by_label]
    if missing:
        raise InputDataError(
            f"EMG file {fname!r} has no signal {missing[0]!r}; its signals are {list(by_label)}"
        )
    rates = {c: float(signals[by_label[c]].sampling_frequency) for c in chosen}
    if len(set(rates.values())) > 1:
        listing = ", ".join(f"{c}: {r:g} Hz" for c, r in rates.items())
        raise InputDataError(
            f"EMG file {fname!r}: the chosen signals have different sampling rates ({listing}); "
            "choose EMG channels that share one rate"
        )
    rate = next(iter(rates.values()))
    data = {c: loaded[by_label[c]] for c in chosen}
    n = min(len(v) for v in data.values())
    if n < min_samples:
        raise InputDataError(
            f"EMG file {fname!r} has {n} samples; at least {min_samples} are needed for the analysis"
        )
    data = {c: v[:n] for c, v in data.items()}
    units = sorted({signals[by_label[c]].physical_dimension.strip() for c in chosen} - {""})
    events = tuple((float(a.onset), str(a.text)) for a in annotations if str(a.text).strip())
    return EmgRecording(
        t_s=np.arange(n, dtype=np.float64) / rate,
        channels=data,
        rate_hz=rate,
        units="/".join(units),
        source_name=fname,
        events=events,
    )


def read_emg(
    source: Source, *, name: str | None = None, channels: Sequence[str] | None = None
) -> EmgRecording:
    """Read CSV or EDF/BDF, by the file name's extension (or the content when there is none)."""
    fname = name or ("" if isinstance(source, bytes | bytearray) else Path(source).name)
    ext = Path(fname).suffix.casefold()
    if ext in (".edf", ".bdf", ".rec"):
        return read_emg_edf(source, name=name, channels=channels)
    if ext in (".csv", ".txt", ".tsv"):
        rec = read_emg_csv(source, name=name)
    else:
        raw, _ = _load(source, name)
        if raw[:8] == b"0       " or raw[:8] == b"\xffBIOSEMI":
            return read_emg_edf(raw, name=name or fname or None, channels=channels)
        rec = read_emg_csv(raw, name=name or fname or None)
    if channels is not None:
        missing = [c for c in channels if c not in rec.channels]
        if missing:
            raise InputDataError(
                f"EMG file {rec.source_name!r} has no channel {missing[0]!r}; its channels are {rec.names}"
            )
        rec = replace(rec, channels={c: rec.channels[c] for c in channels})
    return rec


# ---------------------------------------------------------------- mapping and alignment


def _norm(label: str) -> str:
    return " ".join(label.casefold().replace("_", " ").replace("-", " ").split())


def map_channels(recording: EmgRecording, mapping: Mapping[str, str] | None = None) -> EmgRecording:
    """Rename channels to muscles: ``mapping`` is muscle -> channel name in the file.

    Without a mapping, the file's channels must already be named after the paper's muscles
    (deltoid, biceps brachii, triceps brachii; case, '_' and '-' ignored). Channels not mapped are
    dropped. An unknown channel, or one channel given to two muscles, is refused."""
    by_norm = {_norm(c): c for c in recording.channels}
    if mapping is None:
        absent = [m for m in DEFAULT_MUSCLES if _norm(m) not in by_norm]
        if absent:
            raise InputDataError(
                f"EMG file {recording.source_name!r}: no channel named {absent[0]!r} and no channel mapping given; "
                f"its channels are {recording.names}; map each muscle to one of them"
            )
        mapping = {m: by_norm[_norm(m)] for m in DEFAULT_MUSCLES}
    if not mapping:
        raise InputDataError("the channel mapping is empty; map at least one muscle to a channel")
    out: dict[str, FloatArray] = {}
    used: dict[str, str] = {}
    for muscle, channel in mapping.items():
        if not str(muscle).strip():
            raise InputDataError("a muscle name in the channel mapping is empty")
        actual = channel if channel in recording.channels else by_norm.get(_norm(str(channel)))
        if actual is None:
            raise InputDataError(
                f"EMG file {recording.source_name!r} has no channel {channel!r} (mapped to {muscle!r}); "
                f"its channels are {recording.names}"
            )
        if actual in used:
            raise InputDataError(f"channel {actual!r} is mapped to both {used[actual]!r} and {muscle!r}")
        used[actual] = muscle
        out[muscle] = recording.channels[actual]
    return replace(recording, channels=out)


def align(
    recording: EmgRecording,
    *,
    offset_s: float | None = None,
    sync_recording_s: float | None = None,
    sync_event: str | None = None,
    sync_session_s: float | None = None,
) -> EmgRecording:
    """Put the recording on the session clock.

    Either ``offset_s`` (session time = recording time + offset), or a sync event seen in both:
    at ``sync_recording_s`` (or the first event whose text is ``sync_event``) on the recording's
    clock and at ``sync_session_s`` on the session clock."""
    if offset_s is not None:
        if sync_recording_s is not None or sync_event is not None or sync_session_s is not None:
            raise InputDataError("give either an offset or a sync event to align the EMG, not both")
        offset = float(offset_s)
    else:
        if sync_session_s is None:
            raise InputDataError(
                "to align the EMG give an offset in seconds, or a sync event and its session time"
            )
        if sync_recording_s is None:
            if sync_event is None:
                raise InputDataError("the sync event needs its time in the recording or its label")
            hit = next((t for t, text in recording.events if text.strip() == sync_event), None)
            if hit is None:
                found = sorted({text for _, text in recording.events})
                raise InputDataError(
                    f"EMG file {recording.source_name!r} has no event {sync_event!r}; its events are {found}"
                )
            sync_recording_s = hit
        offset = float(sync_session_s) - float(sync_recording_s)
    if not math.isfinite(offset):
        raise InputDataError("the EMG alignment offset is not a finite number")
    return replace(recording, t_s=recording.t_s + offset)


# ---------------------------------------------------------------- processing


def bandpass(
    x: npt.ArrayLike, rate_hz: float, low_hz: float = 20.0, high_hz: float = 450.0, order: int = 4
) -> FloatArray:
    """Zero-phase Butterworth band-pass (``sosfiltfilt``; the order is that of each pass)."""
    arr = np.asarray(x, dtype=np.float64)
    if not 0 < low_hz < high_hz:
        raise InputDataError(f"band-pass edges must satisfy 0 < low < high; got {low_hz:g}-{high_hz:g} Hz")
    nyquist = rate_hz / 2.0
    if high_hz >= nyquist:
        raise InputDataError(
            f"a {low_hz:g}-{high_hz:g} Hz band-pass needs a sampling rate above {2 * high_hz:g} Hz; "
            f"this recording is sampled at {rate_hz:g} Hz (Nyquist {nyquist:g} Hz)"
        )
    sos = signal.butter(order, [low_hz, high_hz], btype="bandpass", fs=rate_hz, output="sos")
    try:
        return np.asarray(signal.sosfiltfilt(sos, arr), dtype=np.float64)
    except ValueError as exc:
        raise InputDataError(
            f"the EMG signal is too short to band-pass ({arr.shape[-1]} samples): {exc}"
        ) from exc


def rectify(x: npt.ArrayLike) -> FloatArray:
    """Full-wave rectification."""
    return np.abs(np.asarray(x, dtype=np.float64))


def moving_rms(x: npt.ArrayLike, rate_hz: float, window_s: float = DEFAULT_RMS_WINDOW_S) -> FloatArray:
    """RMS in a centred moving window of ``window_s`` (odd number of samples); near the edges
    the window is cut to the samples that exist (no zero padding bias)."""
    arr = np.asarray(x, dtype=np.float64)
    if window_s <= 0:
        raise InputDataError(f"the RMS window must be positive; got {window_s:g} s")
    n = max(1, int(round(window_s * rate_hz)))
    if n % 2 == 0:
        n += 1
    kernel = np.ones(n)
    power = np.convolve(arr * arr, kernel, mode="same")
    count = np.convolve(np.ones_like(arr), kernel, mode="same")
    return np.sqrt(np.maximum(power / count, 0.0))


def envelope(
    x: npt.ArrayLike,
    rate_hz: float,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    window_s: float = DEFAULT_RMS_WINDOW_S,
    order: int = 4,
) -> FloatArray:
    """Band-pass, rectify, moving RMS. "The EMG signal processing included the analysis of the
    Root Mean Square value" (III-D)."""
    return moving_rms(rectify(bandpass(x, rate_hz, band_hz[0], band_hz[1], order)), rate_hz, window_s)


def envelopes(
    recording: EmgRecording,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    window_s: float = DEFAULT_RMS_WINDOW_S,
    order: int = 4,
) -> dict[str, FloatArray]:
    """The RMS envelope of every channel of the recording."""
    return {
        m: envelope(x, recording.rate_hz, band_hz, window_s, order) for m, x in recording.channels.items()
    }


def normalise(rms: npt.ArrayLike, mvc: float | None = None) -> FloatArray:
    """Divide an RMS envelope by the MVC level; ``mvc=None`` takes the maximum over the
    experiment: "normalized w.r.t. the Maximum Voluntary Contraction value among the
    experiment" (III-D)."""
    arr = np.asarray(rms, dtype=np.float64)
    level = float(np.max(arr)) if mvc is None else float(mvc)
    if not (math.isfinite(level) and level > 0):
        raise InputDataError(
            f"the MVC level must be a positive number; got {level:g} (a flat or empty channel?)"
        )
    return arr / level


def mvc_levels(
    mvc_recording: EmgRecording,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    window_s: float = DEFAULT_RMS_WINDOW_S,
) -> dict[str, float]:
    """MVC level per muscle from a separate MVC recording: the maximum of its RMS envelope."""
    return {m: float(np.max(e)) for m, e in envelopes(mvc_recording, band_hz, window_s).items()}


def normalise_all(
    rms: Mapping[str, FloatArray], mvc: Mapping[str, float] | None = None
) -> dict[str, FloatArray]:
    """Normalise every muscle's envelope: by ``mvc[muscle]`` (e.g. from :func:`mvc_levels`),
    or by its maximum over the experiment when ``mvc`` is None (the paper's way)."""
    if mvc is not None:
        absent = [m for m in rms if m not in mvc]
        if absent:
            raise InputDataError(f"the MVC recording has no muscle {absent[0]!r}; it has {list(mvc)}")
    return {m: normalise(e, None if mvc is None else mvc[m]) for m, e in rms.items()}


def global_activity(normalised: Mapping[str, npt.ArrayLike]) -> FloatArray:
    """Mean over muscles of the normalised envelopes: "averaged to extract some kind of
    indicator of the overall muscle activity" (III-D)."""
    if not normalised:
        raise InputDataError("global activity needs at least one muscle")
    arrays = [np.asarray(v, dtype=np.float64) for v in normalised.values()]
    if len({a.shape for a in arrays}) != 1:
        raise InputDataError("the muscles' envelopes have different lengths; they must share one time base")
    return np.asarray(np.mean(np.stack(arrays), axis=0), dtype=np.float64)


Run = tuple[str, float, float]


def segment_by_runs(
    envelopes_by_muscle: Mapping[str, npt.ArrayLike], t_s: npt.ArrayLike, runs: Sequence[Run]
) -> dict[str, dict[str, float]]:
    """Mean (normalised) activity per run and muscle: ``{run: {muscle: mean}}``, with the
    samples ``t_start <= t < t_end``. A run outside the recording is refused."""
    t = np.asarray(t_s, dtype=np.float64)
    out: dict[str, dict[str, float]] = {}
    for run_name, start, end in runs:
        if run_name in out:
            raise InputDataError(f"run {run_name!r} is given twice")
        if not end > start:
            raise InputDataError(f"run {run_name!r} ends ({end:g} s) before it starts ({start:g} s)")
        sel = (t >= start) & (t < end)
        if not sel.any():
            raise InputDataError(
                f"run {run_name!r} ({start:g}-{end:g} s) has no EMG samples; the recording covers "
                f"{t[0]:g}-{t[-1]:g} s on the session clock (is the alignment right?)"
            )
        out[run_name] = {
            m: float(np.mean(np.asarray(e, dtype=np.float64)[sel])) for m, e in envelopes_by_muscle.items()
        }
    return out


@dataclass(frozen=True)
class PairedComparison:
    """A paired comparison of two conditions (b relative to a)."""

    test: Literal["wilcoxon", "paired t"]
    statistic: float
    p_value: float
    n: int
    mean_a: float
    mean_b: float
    mean_difference: float  # mean of (b - a)


def compare_runs(a: Sequence[float] | npt.ArrayLike, b: Sequence[float] | npt.ArrayLike) -> PairedComparison:
    """Paired comparison of run b against run a over participants (or participant-muscle pairs):
    Wilcoxon signed-rank when n >= 6, otherwise a paired t-test. All differences zero: p = 1."""
    xa = np.asarray(a, dtype=np.float64).ravel()
    xb = np.asarray(b, dtype=np.float64).ravel()
    if xa.shape != xb.shape:
        raise InputDataError(
            f"paired comparison needs as many values in both runs; got {xa.size} and {xb.size}"
        )
    n = int(xa.size)
    if n < 2:
        raise InputDataError(f"paired comparison needs at least 2 pairs; got {n}")
    if not (np.isfinite(xa).all() and np.isfinite(xb).all()):
        raise InputDataError("paired comparison values must be finite numbers")
    d = xb - xa
    test: Literal["wilcoxon", "paired t"] = "wilcoxon" if n >= 6 else "paired t"
    if np.all(d == 0):
        stat, p = 0.0, 1.0
    elif test == "paired t" and float(np.std(d)) <= 1e-12 * abs(float(np.mean(d))):
        # The same non-zero difference in every pair: no spread, the t statistic is infinite.
        stat, p = math.copysign(math.inf, float(np.mean(d))), 0.0
    elif test == "wilcoxon":
        res = stats.wilcoxon(xb, xa)
        stat, p = float(res.statistic), float(res.pvalue)
    else:
        res_t = stats.ttest_rel(xb, xa)
        stat, p = float(res_t.statistic), float(res_t.pvalue)
    return PairedComparison(
        test=test,
        statistic=stat,
        p_value=p,
        n=n,
        mean_a=float(np.mean(xa)),
        mean_b=float(np.mean(xb)),
        mean_difference=float(np.mean(d)),
    )


# ---------------------------------------------------------------- the whole analysis


@dataclass(frozen=True)
class EmgAnalysis:
    """Normalised envelopes per muscle and the global activity, on the session clock."""

    t_s: FloatArray
    normalised: dict[str, FloatArray]
    global_activity: FloatArray
    rate_hz: float
    mvc: dict[str, float]
    mvc_source: Literal["mvc recording", "experiment maximum"]
    summary: dict[str, dict[str, float]]  # run -> muscle (and "global") -> mean
    runs: tuple[Run, ...] = ()  # the run windows (name, start, end) on the session clock

    @property
    def muscles(self) -> list[str]:
        return list(self.normalised)


def analyse(
    recording: EmgRecording,
    *,
    mapping: Mapping[str, str] | None = None,
    runs: Sequence[Run] = (),
    mvc_recording: EmgRecording | None = None,
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
    window_s: float = DEFAULT_RMS_WINDOW_S,
) -> EmgAnalysis:
    """Map channels to muscles, compute RMS envelopes, normalise to the MVC (a separate MVC
    recording, mapped the same way, or the experiment maximum), average into the global activity
    and summarise per run. ``recording`` should already be aligned to the session clock."""
    mapped = map_channels(recording, mapping)
    env = envelopes(mapped, band_hz, window_s)
    if mvc_recording is not None:
        mvc = mvc_levels(map_channels(mvc_recording, mapping), band_hz, window_s)
        source: Literal["mvc recording", "experiment maximum"] = "mvc recording"
    else:
        mvc = {m: float(np.max(e)) for m, e in env.items()}
        source = "experiment maximum"
    norm = normalise_all(env, mvc)
    glob = global_activity(norm)
    summary = segment_by_runs({**norm, GLOBAL: glob}, mapped.t_s, runs) if runs else {}
    return EmgAnalysis(
        t_s=mapped.t_s,
        normalised=norm,
        global_activity=glob,
        rate_hz=mapped.rate_hz,
        mvc=mvc,
        mvc_source=source,
        summary=summary,
        runs=tuple((str(n), float(a), float(b)) for n, a, b in runs),
    )


def downsample(analysis: EmgAnalysis, rate_hz: float = 100.0) -> tuple[FloatArray, dict[str, FloatArray]]:
    """The envelopes (muscles and "global") sampled at about ``rate_hz`` by block means, for
    storage and plots; the envelopes are already smooth (RMS window), so no aliasing of note."""
    step = max(1, int(round(analysis.rate_hz / rate_hz)))
    n = (analysis.t_s.shape[0] // step) * step
    if n == 0:
        step, n = 1, analysis.t_s.shape[0]

    def block(x: FloatArray) -> FloatArray:
        return np.asarray(x[:n].reshape(-1, step).mean(axis=1), dtype=np.float64)

    series = {**analysis.normalised, GLOBAL: analysis.global_activity}
    return block(analysis.t_s), {m: block(v) for m, v in series.items()}
