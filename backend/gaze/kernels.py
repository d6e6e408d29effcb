"""Compiled event-detection kernels: one push-per-sample state machine per method.

Why one implementation for both modes: the issue asks that the offline detector (an
array in, labels out, >= 1 M samples/s) and the online one (one sample at a time,
p99 <= 50 us) give identical events. Each method here is a single ``push`` function over
a ring buffer, compiled with numba; offline runs it in a compiled loop over the array,
online calls it once per sample. The same machine code decides every label in both, so
they agree by construction (a test checks it anyway), down to the last bit of every
threshold comparison.

Each push may *finalise* labels of earlier samples: some decisions need a bounded look-
ahead (a velocity window, whether a run of fast samples reaches saccadic speed, a PSO
window, a minimum duration). ``IS_EMITTED`` counts the samples whose labels are final;
they are read from the label ring ``IB_LABEL`` before the ring wraps (the ring holds
far more than the longest look-ahead).

State layout (all arrays, so the functions cache and compile once):
  par  float64 parameters, indices P_*
  fs   float64 scalar state, F_*
  ist  int64 scalar state, IS_*
  fb   float64 rings [FB_*, ring]
  ib   int64 rings [IB_*, ring]
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

# Label codes (backend.gaze.labels.EventLabel, duplicated as compile-time constants).
FIX = 1
SAC = 2
PSO = 3
PURS = 4
BLINK = 5
UNKNOWN = 6
_INTER = 10  # intersaccadic, fixation or pursuit still to be decided
_PENDING = 0

# ---- parameters (par) ---------------------------------------------------------------
P_GEOMETRY = 0  # 0: x, y already angles (deg) or pixels; 1: screen pixels -> deg
P_SCREEN_W_PX = 1
P_SCREEN_H_PX = 2
P_SCREEN_W_CM = 3
P_SCREEN_H_CM = 4
P_DISTANCE_CM = 5
P_VEL_HALF = 6  # velocity window half width [samples]
P_BLINK_MIN = 7  # shortest data loss called a blink [samples]
P_BLINK_PAD = 8  # samples each side of a blink also called blink
# best (I-VT + PSO + pursuit)
P_SAC_LOW = 9  # saccade on/offset speed [deg/s]
P_SAC_HIGH = 10  # a saccade must reach this speed [deg/s] ...
P_SAC_ONSET_MAX = 11  # ... within this many samples of its onset
P_SAC_MIN = 12  # shortest saccade [samples]
P_SAC_MAX = 13  # a faster-than-low run longer than this is not a saccade [samples]
P_PSO_WINDOW = 14  # PSO search window after a saccade [samples]
P_PSO_LOW = 15  # PSO: speed above this inside the window [deg/s]
P_PURS_HALF = 16  # pursuit fit window half width [samples]
P_PURS_SPEED = 17  # pursuit if fitted speed > this [deg/s] ...
P_PURS_R2 = 18  # ... and the linear fit explains this share of the variance,
P_PURS_FAST = 19  # or if faster than this [deg/s] whatever the fit
P_PURS_MIN = 20  # shortest pursuit [samples]
P_FIX_MIN = 21  # shortest fixation between pursuits [samples]
# ivt (paper 001)
P_IVT_FIX_BELOW = 22
P_IVT_SAC_ABOVE = 23
P_IVT_FIX_MIN = 24
P_IVT_SAC_MIN = 25
# idt / dwell
P_IDT_WINDOW = 26  # samples
P_IDT_DISPERSION = 27
P_IDT_RANGE_METRIC = 28  # 0: (max-min x) + (max-min y) (Salvucci); 1: max of the two ranges (paper 000)
# noise-adaptive saccade threshold (best and ivt)
P_ADAPT = 29  # 1: noise-adaptive saccade thresholds (Nystrom & Holmqvist 2010)
P_ADAPT_BLOCK = 30  # re-estimate every this many samples
P_ADAPT_WINDOW = 31  # over this many most recent speeds (<= ring/2)
N_PAR = 32

# ---- float scalar state (fs) ----------------------------------------------------------
F_X0 = 0  # interval origin for the pursuit fit
F_Y0 = 1
F_T0 = 2
F_SAC_LOW = 3  # thresholds in force (adaptive or fixed)
F_SAC_HIGH = 4
N_FS = 8

# ---- int scalar state (ist) -------------------------------------------------------------
IS_N = 0  # samples pushed
IS_EMITTED = 1  # labels final for samples < this
IS_MASK = 2  # ring size - 1
# blink stage
IS_B_DONE = 3  # blink mask decided for samples < this
IS_B_LOSS_START = 4  # start of the current loss run, -1 if none
IS_B_POST_UNTIL = 5  # samples < this (after a blink) are blink pad
# speed stage
IS_V_DONE = 6
# saccade stage (best)
IS_S_POS = 7  # next sample to look at
IS_S_DONE = 8  # decided below this
IS_S_RUN = 9  # start of the current above-low run, -1 if none
IS_S_PEAK = 10  # the run reached the high threshold near its onset
IS_S_LONG = 11  # the run is decided: not a saccade
# composite stage (best: SAC / PSO / BLINK / UNKNOWN / intersaccadic; ivt: hysteresis)
IS_C_DONE = 12
IS_C_PREV_SAC = 13
IS_C_PSO_FROM = 14  # a saccade ended here; -1 if no PSO window pending
IS_C_STATE = 15  # ivt: the state the band keeps
# pursuit fit: prefix sums and features
IS_P_SUM = 16  # prefix sums done below this
IS_P_START = 17  # start of the interval being summed, -1 if none open
IS_P_DONE = 18
# two minimum-duration stages, each: pos, done, run start, left neighbour
IS_M1 = 19
IS_M2 = 23
# adaptive threshold
IS_A_NEXT = 27
# idt
IS_D_START = 28  # start of the current window / fixation
IS_D_FIX = 29  # 1 while the window is a fixation being extended
IS_D_DONE = 30
N_IS = 32

# ---- rings ------------------------------------------------------------------------------
FB_T = 0
FB_X = 1
FB_Y = 2
FB_V = 3  # speed
FB_Q1 = 4  # interval prefix sums for the pursuit fit: n, t, tt, x, y, tx, ty, xx, yy
FB_RANGE = FB_Q1 + 9  # idt: running min x, max x, min y, max y (scalars, kept in slot 0)
N_FB = FB_RANGE + 4

IB_VALID = 0
IB_BL = 1  # blink mask (1 blink, 2 loss too short for a blink)
IB_S = 2  # saccade mask
IB_C = 3  # composite: SAC, PSO, BLINK, UNKNOWN or _INTER
IB_P = 4  # raw fixation / pursuit (best), hysteresis labels (ivt)
IB_Q = 5  # after the first minimum-duration stage
IB_LABEL = 6  # final
IB_A = 7  # interval start of each intersaccadic sample
IB_E = 8  # interval end (exclusive) once known, else -1
N_IB = 9


def new_state(
    par: NDArray[np.float64], ring: int
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """Fresh state for a kernel; ``ring`` must be a power of two."""
    if ring & (ring - 1):
        raise ValueError("ring must be a power of two")
    fs = np.zeros(N_FS)
    fs[F_SAC_LOW] = par[P_SAC_LOW]
    fs[F_SAC_HIGH] = par[P_SAC_HIGH]
    ist = np.zeros(N_IS, dtype=np.int64)
    ist[IS_MASK] = ring - 1
    for k in (IS_B_LOSS_START, IS_S_RUN, IS_C_PSO_FROM, IS_P_START, IS_M1 + 2, IS_M2 + 2):
        ist[k] = -1
    ist[IS_C_STATE] = FIX
    ist[IS_A_NEXT] = int(par[P_ADAPT_BLOCK]) if par[P_ADAPT] > 0 else -1
    fb = np.zeros((N_FB, ring))
    ib = np.zeros((N_IB, ring), dtype=np.int64)
    return fs, ist, fb, ib


# ======================================================================================
# shared stages
# ======================================================================================


@njit(cache=True)
def _to_angle(x: float, y: float, par: NDArray[np.float64]) -> tuple[float, float]:
    """Screen pixels (origin top left) to degrees of visual angle from the screen centre;
    unchanged when the input is already in angles (or in pixels without geometry)."""
    if par[P_GEOMETRY] == 0.0:
        return x, y
    xc = (x - 0.5 * par[P_SCREEN_W_PX]) * par[P_SCREEN_W_CM] / par[P_SCREEN_W_PX]
    yc = (y - 0.5 * par[P_SCREEN_H_PX]) * par[P_SCREEN_H_CM] / par[P_SCREEN_H_PX]
    d = par[P_DISTANCE_CM]
    # Azimuth, then elevation over the horizontal distance: exact for a flat screen.
    return math.degrees(math.atan2(xc, d)), math.degrees(math.atan2(yc, math.sqrt(xc * xc + d * d)))


@njit(cache=True)
def _store(
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    par: NDArray[np.float64],
    t: float,
    x: float,
    y: float,
    valid: bool,
) -> int:
    n = ist[IS_N]
    m = ist[IS_MASK]
    k = n & m
    ok = valid and math.isfinite(x) and math.isfinite(y) and math.isfinite(t)
    if ok:
        ax, ay = _to_angle(x, y, par)
        fb[FB_X, k] = ax
        fb[FB_Y, k] = ay
    else:
        fb[FB_X, k] = np.nan
        fb[FB_Y, k] = np.nan
    fb[FB_T, k] = t
    ib[IB_VALID, k] = 1 if ok else 0
    ist[IS_N] = n + 1
    return n


@njit(cache=True)
def _blink_stage(
    ist: NDArray[np.int64], ib: NDArray[np.int64], par: NDArray[np.float64], final: bool
) -> None:
    """Data loss of at least ``P_BLINK_MIN`` samples is a blink, padded each side by
    ``P_BLINK_PAD`` (the lid moves before the pupil is lost and after it is found);
    shorter loss is UNKNOWN. Decides samples older than pad + min, all when final."""
    n = ist[IS_N]
    m = ist[IS_MASK]
    j = n - 1
    pad = int(par[P_BLINK_PAD])
    bmin = int(par[P_BLINK_MIN])
    if j >= 0:
        k = j & m
        ib[IB_BL, k] = 0
        if ib[IB_VALID, k] == 0:
            if ist[IS_B_LOSS_START] < 0:
                ist[IS_B_LOSS_START] = j
            start = ist[IS_B_LOSS_START]
            length = j - start + 1
            if length == bmin:
                for i in range(max(start - pad, ist[IS_B_DONE], 0), j + 1):
                    ib[IB_BL, i & m] = 1
            elif length > bmin:
                ib[IB_BL, k] = 1
            else:
                ib[IB_BL, k] = 2
        else:
            start = ist[IS_B_LOSS_START]
            if start >= 0 and j - start >= bmin:
                ist[IS_B_POST_UNTIL] = j + pad
            ist[IS_B_LOSS_START] = -1
            if j < ist[IS_B_POST_UNTIL]:
                ib[IB_BL, k] = 1
    if final:
        ist[IS_B_DONE] = n
    else:
        ist[IS_B_DONE] = max(ist[IS_B_DONE], n - pad - bmin)


@njit(cache=True)
def _speed_at(fb: NDArray[np.float64], ib: NDArray[np.int64], m: int, j: int, h: int) -> float:
    """Speed [unit/s] at sample j: the least-squares slope of x and y over samples
    j-h .. j+h against their own time stamps (a Savitzky-Golay first derivative for even
    sampling, robust to jitter). ``h == 0``: paper 001's point-to-point speed, the
    distance to the previous sample over the time between them. NaN unless every sample
    of the window is valid."""
    if h == 0:
        k0 = (j - 1) & m
        k1 = j & m
        if ib[IB_VALID, k0] == 0 or ib[IB_VALID, k1] == 0:
            return np.nan
        dt = fb[FB_T, k1] - fb[FB_T, k0]
        if not dt > 0.0:
            return np.nan
        dx = fb[FB_X, k1] - fb[FB_X, k0]
        dy = fb[FB_Y, k1] - fb[FB_Y, k0]
        return math.sqrt(dx * dx + dy * dy) / dt
    tm = 0.0
    xm = 0.0
    ym = 0.0
    for i in range(j - h, j + h + 1):
        k = i & m
        if ib[IB_VALID, k] == 0:
            return np.nan
        tm += fb[FB_T, k]
        xm += fb[FB_X, k]
        ym += fb[FB_Y, k]
    w = 2 * h + 1
    tm /= w
    xm /= w
    ym /= w
    stt = 0.0
    stx = 0.0
    sty = 0.0
    for i in range(j - h, j + h + 1):
        k = i & m
        dt = fb[FB_T, k] - tm
        stt += dt * dt
        stx += dt * (fb[FB_X, k] - xm)
        sty += dt * (fb[FB_Y, k] - ym)
    if not stt > 0.0:
        return np.nan
    vx = stx / stt
    vy = sty / stt
    return math.sqrt(vx * vx + vy * vy)


@njit(cache=True)
def _speed_stage(
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    par: NDArray[np.float64],
    final: bool,
) -> None:
    n = ist[IS_N]
    m = ist[IS_MASK]
    h = int(par[P_VEL_HALF])
    while ist[IS_V_DONE] < n:
        j = ist[IS_V_DONE]
        if j + h < n:
            fb[FB_V, j & m] = _speed_at(fb, ib, m, j, h) if j - max(h, 1) >= 0 else np.nan
        elif final:
            fb[FB_V, j & m] = np.nan  # no full window at the end of the recording
        else:
            break
        ist[IS_V_DONE] = j + 1


@njit(cache=True)
def _adapt_stage(
    fs: NDArray[np.float64], ist: NDArray[np.int64], fb: NDArray[np.float64], par: NDArray[np.float64]
) -> None:
    """Noise-adaptive thresholds (option), Nystrom & Holmqvist 2010 (Behav Res 42:188):
    the peak threshold PT is iterated as PT <- mean + 6 sd of the speeds below PT,
    starting at 100 deg/s, until it moves less than 1 deg/s; the onset/offset threshold
    is mean + 3 sd. Re-estimated every block over the most recent window of speeds, so it
    is causal and the online and offline detectors agree. The fixed thresholds are never
    undercut by more than half (a noise-free stretch must not make every drift a saccade)."""
    if par[P_ADAPT] <= 0:
        return
    done = ist[IS_V_DONE]
    if done < ist[IS_A_NEXT]:
        return
    ist[IS_A_NEXT] = done + int(par[P_ADAPT_BLOCK])
    m = ist[IS_MASK]
    lo = max(0, done - int(par[P_ADAPT_WINDOW]))
    pt = 100.0
    mean = 0.0
    sd = 0.0
    for _ in range(30):
        s1 = 0.0
        s2 = 0.0
        c = 0
        for i in range(lo, done):
            v = fb[FB_V, i & m]
            if v < pt:  # NaN never is
                s1 += v
                s2 += v * v
                c += 1
        if c < 20:
            return  # too little data yet: keep the thresholds in force
        mean = s1 / c
        sd = math.sqrt(max(s2 / c - mean * mean, 0.0))
        new = mean + 6.0 * sd
        converged = abs(new - pt) < 1.0
        pt = new
        if converged:
            break
    fs[F_SAC_LOW] = max(mean + 3.0 * sd, 0.5 * par[P_SAC_LOW])
    fs[F_SAC_HIGH] = max(pt, 0.5 * par[P_SAC_HIGH], fs[F_SAC_LOW])


# ======================================================================================
# best: I-VT with on/offset hysteresis, PSO, and pursuit told from fixation
# ======================================================================================


@njit(cache=True)
def _saccade_stage(
    fs: NDArray[np.float64],
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    par: NDArray[np.float64],
    final: bool,
) -> None:
    """A saccade is a run of speed above LOW that reaches HIGH within its first
    ``P_SAC_ONSET_MAX`` samples and lasts ``P_SAC_MIN`` to ``P_SAC_MAX`` samples: the
    peak finds it, the lower threshold places its on- and offset (the two-threshold
    scheme of Nystrom & Holmqvist 2010, Behav Res 42:188)."""
    m = ist[IS_MASK]
    vdone = ist[IS_V_DONE]
    low = fs[F_SAC_LOW]
    high = fs[F_SAC_HIGH]
    onset_max = int(par[P_SAC_ONSET_MAX])
    pos = ist[IS_S_POS]
    while pos < vdone:
        v = fb[FB_V, pos & m]
        above = v > low  # NaN is never above
        run = ist[IS_S_RUN]
        if above and run < 0:
            run = pos
            ist[IS_S_RUN] = pos
            ist[IS_S_PEAK] = 0
            ist[IS_S_LONG] = 0
        if above:
            if ist[IS_S_LONG] == 1:
                ib[IB_S, pos & m] = 0
                ist[IS_S_DONE] = pos + 1
            else:
                if pos - run < onset_max and v > high:
                    ist[IS_S_PEAK] = 1
                length = pos - run + 1
                if length > par[P_SAC_MAX] or (ist[IS_S_PEAK] == 0 and length >= onset_max):
                    # Outgrew a saccade, or no peak near its onset: not one, nor is its rest.
                    for i in range(ist[IS_S_DONE], pos + 1):
                        ib[IB_S, i & m] = 0
                    ist[IS_S_LONG] = 1
                    ist[IS_S_DONE] = pos + 1
        else:
            if run >= 0 and ist[IS_S_LONG] == 0:
                is_sac = 1 if (ist[IS_S_PEAK] == 1 and pos - run >= par[P_SAC_MIN]) else 0
                for i in range(run, pos):
                    ib[IB_S, i & m] = is_sac
            ist[IS_S_RUN] = -1
            ib[IB_S, pos & m] = 0
            ist[IS_S_DONE] = pos + 1
        pos += 1
    ist[IS_S_POS] = pos
    if final:
        run = ist[IS_S_RUN]
        if run >= 0 and ist[IS_S_LONG] == 0:
            is_sac = 1 if (ist[IS_S_PEAK] == 1 and vdone - run >= par[P_SAC_MIN]) else 0
            for i in range(run, vdone):
                ib[IB_S, i & m] = is_sac
        ist[IS_S_RUN] = -1
        ist[IS_S_DONE] = vdone


@njit(cache=True)
def _composite_stage(
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    par: NDArray[np.float64],
    final: bool,
) -> None:
    """Blink over saccade over PSO; no velocity -> UNKNOWN; the rest is intersaccadic.
    PSO: from a saccade's offset, up to the last sample faster than ``P_PSO_LOW`` within
    ``P_PSO_WINDOW`` samples (glissades last 10-40 ms: Nystrom & Holmqvist 2010)."""
    m = ist[IS_MASK]
    avail = min(ist[IS_S_DONE], ist[IS_B_DONE])
    window = int(par[P_PSO_WINDOW])
    j = ist[IS_C_DONE]
    while j < avail:
        b = ist[IS_C_PSO_FROM]
        if b >= 0:
            end = b + window
            if end > avail:
                if not final:
                    break
                end = avail
            last = -1
            i = b
            while i < end:
                ki = i & m
                v = fb[FB_V, ki]
                if ib[IB_S, ki] == 1 or ib[IB_BL, ki] != 0 or not math.isfinite(v):
                    break
                if v > par[P_PSO_LOW]:
                    last = i
                i += 1
            for i in range(b, last + 1):
                ib[IB_C, i & m] = PSO
            ist[IS_C_PSO_FROM] = -1
            if last >= b:
                j = last + 1
                ist[IS_C_DONE] = j
                continue
        k = j & m
        if ib[IB_BL, k] == 1:
            c = BLINK
        elif ib[IB_BL, k] == 2:
            c = UNKNOWN
        elif ib[IB_S, k] == 1:
            c = SAC
        elif ist[IS_C_PREV_SAC] == 1:
            ist[IS_C_PREV_SAC] = 0
            ist[IS_C_PSO_FROM] = j
            continue
        elif not math.isfinite(fb[FB_V, k]):
            c = UNKNOWN
        else:
            c = _INTER
        ist[IS_C_PREV_SAC] = 1 if c == SAC else 0
        ib[IB_C, k] = c
        j += 1
        ist[IS_C_DONE] = j


@njit(cache=True)
def _prefix_stage(
    fs: NDArray[np.float64],
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    final: bool,
) -> None:
    """Running sums over each intersaccadic interval (relative to its first sample), so
    any window inside it is a difference of two prefixes; intervals are closed (their
    end written to every sample) when a non-intersaccadic sample arrives."""
    m = ist[IS_MASK]
    j = ist[IS_P_SUM]
    avail = ist[IS_C_DONE]
    while j < avail:
        k = j & m
        a = ist[IS_P_START]
        if ib[IB_C, k] == _INTER:
            dt = 0.0
            dx = 0.0
            dy = 0.0
            if a < 0:
                a = j
                ist[IS_P_START] = j
                fs[F_T0] = fb[FB_T, k]
                fs[F_X0] = fb[FB_X, k]
                fs[F_Y0] = fb[FB_Y, k]
            else:
                dt = fb[FB_T, k] - fs[F_T0]
                dx = fb[FB_X, k] - fs[F_X0]
                dy = fb[FB_Y, k] - fs[F_Y0]
            terms = (1.0, dt, dt * dt, dx, dy, dt * dx, dt * dy, dx * dx, dy * dy)
            if j == a:
                for q in range(9):
                    fb[FB_Q1 + q, k] = terms[q]
            else:
                kp = (j - 1) & m
                for q in range(9):
                    fb[FB_Q1 + q, k] = fb[FB_Q1 + q, kp] + terms[q]
            ib[IB_A, k] = a
            ib[IB_E, k] = -1
        elif a >= 0:
            for i in range(max(a, ist[IS_P_DONE]), j):
                ib[IB_E, i & m] = j
            ist[IS_P_START] = -1
        j += 1
    ist[IS_P_SUM] = j
    if final and ist[IS_P_START] >= 0:
        for i in range(max(ist[IS_P_START], ist[IS_P_DONE]), j):
            ib[IB_E, i & m] = j
        ist[IS_P_START] = -1


@njit(cache=True)
def _window_sum(fb: NDArray[np.float64], m: int, q: int, a: int, lo: int, hi: int) -> float:
    """Sum of term q over interval samples lo .. hi-1 (a: the interval's first sample)."""
    top = fb[FB_Q1 + q, (hi - 1) & m]
    return top if lo == a else top - fb[FB_Q1 + q, (lo - 1) & m]


@njit(cache=True)
def _pursuit_stage(
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    par: NDArray[np.float64],
    final: bool,
) -> None:
    """Fixation or pursuit for each intersaccadic sample, from a straight-line fit of
    position over time in a window around it, clipped to its interval: pursuit moves
    steadily (fitted speed above ``P_PURS_SPEED`` with the line explaining at least
    ``P_PURS_R2`` of the positional variance, or simply faster than ``P_PURS_FAST``);
    fixational drift is slow and wanders (the speed/consistency criteria of Larsson et
    al. 2015, J Vis 15(1):17, in their simplest form)."""
    m = ist[IS_MASK]
    h = int(par[P_PURS_HALF])
    avail = ist[IS_P_SUM]
    i = ist[IS_P_DONE]
    while i < avail:
        k = i & m
        c = ib[IB_C, k]
        if c != _INTER:
            ib[IB_P, k] = c
            i += 1
            continue
        a = ib[IB_A, k]
        e = ib[IB_E, k]
        if e < 0:
            if i + h < avail:
                hi = i + h + 1
            else:
                break  # neither the interval's end nor the window's is in yet
        else:
            hi = min(i + h + 1, e)
        lo = max(a, i - h)
        n = _window_sum(fb, m, 0, a, lo, hi)
        st = _window_sum(fb, m, 1, a, lo, hi)
        stt = _window_sum(fb, m, 2, a, lo, hi)
        sx = _window_sum(fb, m, 3, a, lo, hi)
        sy = _window_sum(fb, m, 4, a, lo, hi)
        stx = _window_sum(fb, m, 5, a, lo, hi)
        sty = _window_sum(fb, m, 6, a, lo, hi)
        sxx = _window_sum(fb, m, 7, a, lo, hi)
        syy = _window_sum(fb, m, 8, a, lo, hi)
        var_t = n * stt - st * st
        label = FIX
        if var_t > 0.0:
            vx = (n * stx - st * sx) / var_t
            vy = (n * sty - st * sy) / var_t
            speed2 = vx * vx + vy * vy
            var_xy = (n * sxx - sx * sx) + (n * syy - sy * sy)
            r2 = speed2 * var_t / var_xy if var_xy > 0.0 else 0.0
            ps = par[P_PURS_SPEED]
            pf = par[P_PURS_FAST]
            if (speed2 > ps * ps and r2 > par[P_PURS_R2]) or speed2 > pf * pf:
                label = PURS
        ib[IB_P, k] = label
        i += 1
    ist[IS_P_DONE] = i


@njit(cache=True)
def _min_run_stage(
    ist: NDArray[np.int64],
    ib: NDArray[np.int64],
    s0: int,
    src: int,
    dst: int,
    avail: int,
    label: int,
    min_len: int,
    replacement: int,
    needs_neighbour: bool,
    final: bool,
) -> int:
    """Runs of ``label`` shorter than ``min_len`` become ``replacement``; with
    ``needs_neighbour`` only if at least one neighbour of the run is ``replacement``
    (the other being ``replacement`` too or an edge of the interval): a short fixation
    next to pursuit joins it, a short interval of fixation alone stays a fixation. ``s0``: this stage's four state slots.
    Returns the count of decided samples."""
    m = ist[IS_MASK]
    pos = ist[s0]
    while pos < avail:
        k = pos & m
        c = ib[src, k]
        run = ist[s0 + 2]
        if c == label:
            if run < 0:
                run = pos
                ist[s0 + 2] = pos
                prev = ib[src, (pos - 1) & m] if pos > 0 else -1
                ist[s0 + 3] = 1 if prev == replacement else 0
            if pos - run + 1 >= min_len:
                for i in range(ist[s0 + 1], pos + 1):
                    ib[dst, i & m] = label
                ist[s0 + 1] = pos + 1
        else:
            if run >= 0:
                if pos - run < min_len:
                    flip = (not needs_neighbour) or ist[s0 + 3] == 1 or c == replacement
                    for i in range(run, pos):
                        ib[dst, i & m] = replacement if flip else label
                ist[s0 + 2] = -1
            ib[dst, k] = c
            ist[s0 + 1] = pos + 1
        pos += 1
    ist[s0] = pos
    if final:
        run = ist[s0 + 2]
        if run >= 0:
            if pos - run < min_len:
                flip = (not needs_neighbour) or ist[s0 + 3] == 1
                for i in range(run, pos):
                    ib[dst, i & m] = replacement if flip else label
            ist[s0 + 2] = -1
        ist[s0 + 1] = pos
    return ist[s0 + 1]


@njit(cache=True)
def best_push(
    par: NDArray[np.float64],
    fs: NDArray[np.float64],
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    t: float,
    x: float,
    y: float,
    valid: bool,
    final: bool,
) -> int:
    """Push one sample (``final``: push nothing, finish the recording). Returns the number
    of samples whose labels are final (read them from ``ib[IB_LABEL]``)."""
    if not final:
        _store(ist, fb, ib, par, t, x, y, valid)
    _blink_stage(ist, ib, par, final)
    _speed_stage(ist, fb, ib, par, final)
    _adapt_stage(fs, ist, fb, par)
    _saccade_stage(fs, ist, fb, ib, par, final)
    _composite_stage(ist, fb, ib, par, final)
    _prefix_stage(fs, ist, fb, ib, final)
    _pursuit_stage(ist, fb, ib, par, final)
    done = _min_run_stage(
        ist, ib, IS_M1, IB_P, IB_Q, ist[IS_P_DONE], PURS, int(par[P_PURS_MIN]), FIX, False, final
    )
    done = _min_run_stage(ist, ib, IS_M2, IB_Q, IB_LABEL, done, FIX, int(par[P_FIX_MIN]), PURS, True, final)
    ist[IS_EMITTED] = done
    return done


# ======================================================================================
# ivt: paper 001's velocity-threshold identification
# ======================================================================================


@njit(cache=True)
def _hysteresis_stage(
    fs: NDArray[np.float64],
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    par: NDArray[np.float64],
) -> None:
    """Paper 001 sec. II-A: fixation below 100 deg/s, saccade above 300 deg/s; "the band
    between keeps the previous state" (the issue's reading of the two thresholds)."""
    m = ist[IS_MASK]
    avail = min(ist[IS_V_DONE], ist[IS_B_DONE])
    below = fs[F_SAC_LOW]  # the fixed thresholds, or the adaptive onset and peak
    above = fs[F_SAC_HIGH]
    j = ist[IS_C_DONE]
    while j < avail:
        k = j & m
        v = fb[FB_V, k]
        if ib[IB_BL, k] == 1:
            c = BLINK
        elif ib[IB_BL, k] == 2 or not math.isfinite(v):
            c = UNKNOWN
        else:
            if v < below:
                ist[IS_C_STATE] = FIX
            elif v > above:
                ist[IS_C_STATE] = SAC
            c = ist[IS_C_STATE]
        ib[IB_P, k] = c
        j += 1
    ist[IS_C_DONE] = j


@njit(cache=True)
def ivt_push(
    par: NDArray[np.float64],
    fs: NDArray[np.float64],
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    t: float,
    x: float,
    y: float,
    valid: bool,
    final: bool,
) -> int:
    if not final:
        _store(ist, fb, ib, par, t, x, y, valid)
    _blink_stage(ist, ib, par, final)
    _speed_stage(ist, fb, ib, par, final)
    _adapt_stage(fs, ist, fb, par)
    _hysteresis_stage(fs, ist, fb, ib, par)
    # Saccades shorter than the minimum are noise: fixation. Fixations shorter than the
    # minimum are no fixation group (paper 001 collapses only lasting ones): unknown.
    done = _min_run_stage(
        ist, ib, IS_M1, IB_P, IB_Q, ist[IS_C_DONE], SAC, int(par[P_IVT_SAC_MIN]), FIX, False, final
    )
    done = _min_run_stage(
        ist, ib, IS_M2, IB_Q, IB_LABEL, done, FIX, int(par[P_IVT_FIX_MIN]), UNKNOWN, False, final
    )
    ist[IS_EMITTED] = done
    return done


# ======================================================================================
# idt / dwell: dispersion threshold (Salvucci & Goldberg 2000); paper 000's dwell
# ======================================================================================


@njit(cache=True)
def _dispersion(fb: NDArray[np.float64], par: NDArray[np.float64]) -> float:
    rx = fb[FB_RANGE + 1, 0] - fb[FB_RANGE, 0]
    ry = fb[FB_RANGE + 3, 0] - fb[FB_RANGE + 2, 0]
    return max(rx, ry) if par[P_IDT_RANGE_METRIC] == 1.0 else rx + ry


@njit(cache=True)
def _range_reset(fb: NDArray[np.float64], m: int, lo: int, hi: int) -> None:
    fb[FB_RANGE, 0] = np.inf
    fb[FB_RANGE + 1, 0] = -np.inf
    fb[FB_RANGE + 2, 0] = np.inf
    fb[FB_RANGE + 3, 0] = -np.inf
    for i in range(lo, hi):
        _range_add(fb, fb[FB_X, i & m], fb[FB_Y, i & m])


@njit(cache=True)
def _range_add(fb: NDArray[np.float64], x: float, y: float) -> None:
    fb[FB_RANGE, 0] = min(fb[FB_RANGE, 0], x)
    fb[FB_RANGE + 1, 0] = max(fb[FB_RANGE + 1, 0], x)
    fb[FB_RANGE + 2, 0] = min(fb[FB_RANGE + 2, 0], y)
    fb[FB_RANGE + 3, 0] = max(fb[FB_RANGE + 3, 0], y)


@njit(cache=True)
def idt_push(
    par: NDArray[np.float64],
    fs: NDArray[np.float64],
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    t: float,
    x: float,
    y: float,
    valid: bool,
    final: bool,
) -> int:
    """I-DT: a window of the minimum duration whose dispersion is within the threshold is
    a fixation, extended while it stays within; otherwise its first sample is a saccade
    and the window slides on. Lost samples (blink or unknown) break windows."""
    if not final:
        _store(ist, fb, ib, par, t, x, y, valid)
    _blink_stage(ist, ib, par, final)
    m = ist[IS_MASK]
    avail = ist[IS_B_DONE]
    w = int(par[P_IDT_WINDOW])
    limit = par[P_IDT_DISPERSION]
    while True:
        s = ist[IS_D_START]
        if s >= avail:
            break
        if ist[IS_D_FIX] == 1:
            j = ist[IS_D_DONE]
            if j >= avail:
                break
            k = j & m
            if ib[IB_BL, k] == 0:
                _range_add(fb, fb[FB_X, k], fb[FB_Y, k])
                if _dispersion(fb, par) <= limit:
                    ib[IB_LABEL, k] = FIX
                    ist[IS_D_DONE] = j + 1
                    continue
            ist[IS_D_FIX] = 0
            ist[IS_D_START] = j
            continue
        k = s & m
        if ib[IB_BL, k] != 0:
            ib[IB_LABEL, k] = BLINK if ib[IB_BL, k] == 1 else UNKNOWN
            ist[IS_D_START] = s + 1
            ist[IS_D_DONE] = s + 1
            continue
        end = s + w
        if end > avail:
            if not final:
                break
            ib[IB_LABEL, k] = SAC  # too little left for a fixation
            ist[IS_D_START] = s + 1
            ist[IS_D_DONE] = s + 1
            continue
        lost = False
        for i in range(s, end):
            if ib[IB_BL, i & m] != 0:
                lost = True
                break
        if not lost:
            _range_reset(fb, m, s, end)
        if not lost and _dispersion(fb, par) <= limit:
            for i in range(s, end):
                ib[IB_LABEL, i & m] = FIX
            ist[IS_D_FIX] = 1
            ist[IS_D_DONE] = end
        else:
            ib[IB_LABEL, k] = SAC
            ist[IS_D_START] = s + 1
            ist[IS_D_DONE] = s + 1
    ist[IS_EMITTED] = ist[IS_D_DONE]
    return ist[IS_EMITTED]


@njit(cache=True)
def run_offline(
    push_id: int,
    par: NDArray[np.float64],
    fs: NDArray[np.float64],
    ist: NDArray[np.int64],
    fb: NDArray[np.float64],
    ib: NDArray[np.int64],
    t: NDArray[np.float64],
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    valid: NDArray[np.bool_],
    out: NDArray[np.int8],
) -> None:
    """The offline detector: the online push for every sample, in one compiled loop,
    copying each label out of the ring as it becomes final."""
    m = ist[IS_MASK]
    n = t.shape[0]
    copied = 0
    for i in range(n + 1):
        final = i == n
        if push_id == 0:
            done = best_push(
                par,
                fs,
                ist,
                fb,
                ib,
                t[min(i, n - 1)],
                x[min(i, n - 1)],
                y[min(i, n - 1)],
                valid[min(i, n - 1)] if n else False,
                final,
            )
        elif push_id == 1:
            done = ivt_push(
                par,
                fs,
                ist,
                fb,
                ib,
                t[min(i, n - 1)],
                x[min(i, n - 1)],
                y[min(i, n - 1)],
                valid[min(i, n - 1)] if n else False,
                final,
            )
        else:
            done = idt_push(
                par,
                fs,
                ist,
                fb,
                ib,
                t[min(i, n - 1)],
                x[min(i, n - 1)],
                y[min(i, n - 1)],
                valid[min(i, n - 1)] if n else False,
                final,
            )
        while copied < done:
            out[copied] = ib[IB_LABEL, copied & m]
            copied += 1
