"""Head-free 3-D gaze with the head pose (issue 14): simulated participants without a chin rest.

One command: ``.venv/bin/python -m benchmarks.bench_head`` (``--quick``: 3 participants;
``--participants N``). Each simulated participant (``ParticipantParams.sample(seed)``, then
``head_free_setup()``: no chin rest, voluntary head movements of up to 1.5 cm and 4 deg, cameras
zoomed out to keep the pupils in view) follows the calibration path while motion capture on the
head reports its pose (0.1 mm, 0.05 deg noise). Between calibration and validation the head
moves by about 1 cm and a few degrees (a seeded offset on top of the free head's own
movements), then the participant fixates the static validation points off the path.

Scored per participant, on the same rows, beside issue 2's plain polynomial (poly-plain, a
quadratic on the four pupil coordinates over every accepted point): GP on pupils alone, GP on
pupils with the head pose (``backend.calibration.head``), and the polynomial with the head pose.
Printed: mean, worst fixation, coverage of the 95 % interval, fixations more than 3 cm off that
the sd did not flag, and the head's displacement from its calibration mean at validation.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from backend.calibration.evaluation import FixationEvaluation, evaluate_fixations
from backend.calibration.head import HeadCorrection
from backend.calibration.model import (
    CalibrationData,
    HeadCorrected,
    fit_calibration,
    fit_points,
    select_points,
    with_inputs,
)
from backend.calibration.trajectory import (
    FixationWindow,
    calibration_trajectory,
    validation_plan,
    validation_points,
)
from backend.types import DEFAULT_WORK_VOLUME, BinocularSample, HeadPoseSample, PupilObs, Vec3
from benchmarks.bench_calibration import _xy
from sim.participant import ParticipantParams, SimParticipant

TARGET_CM = 1.0  # issue 14: pupils and head pose, head-free, <= 1.0 cm


@dataclass(frozen=True)
class HeadSession:
    seed: int
    data: CalibrationData
    val_t_s: np.ndarray
    val_left: np.ndarray
    val_right: np.ndarray
    val_head_xyz: np.ndarray
    val_head_q: np.ndarray
    windows: tuple[FixationWindow, ...]
    moved_cm: float  # head displacement at validation from its calibration mean
    turned_deg: float


def _follow(
    sp: SimParticipant, times: np.ndarray, targets: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step the participant along ``targets``: (left, right) pupils [px], head xyz, head quaternion."""
    left, right, hx, hq = [], [], [], []
    for t, p in zip(times, targets, strict=True):
        s = sp.step(float(t), Vec3(*p))
        left.append(_xy(s.left))
        right.append(_xy(s.right))
        h = sp.measure_head_pose(float(t))
        hx.append(tuple(h.position_cm))
        hq.append(h.orientation_wxyz)
    return np.array(left), np.array(right), np.array(hx), np.array(hq)


def simulate_head_free(seed: int, *, marker_lag_s: float = 0.3, lead_in_s: float = 1.5) -> HeadSession:
    params = ParticipantParams.sample(seed).head_free_setup()
    sp = SimParticipant(params, seed)
    rate = sp.camera_rate_hz
    rng = np.random.default_rng(2000 + seed)
    traj = calibration_trajectory(DEFAULT_WORK_VOLUME, rng)
    t_cal = np.arange(int((lead_in_s + traj.duration_s) * rate)) / rate
    target = traj.positions_at(t_cal - lead_in_s)
    left, right, hx_a, hq_a = _follow(sp, t_cal, target)
    # The marker stream, stamped late (motion capture over a network), interpolated at the eye times.
    mt = t_cal + marker_lag_s
    keep = t_cal >= mt[0]
    rows = np.column_stack([np.interp(t_cal[keep], mt, target[:, k]) for k in range(3)])
    data = CalibrationData(t_cal[keep], left[keep], right[keep], rows, None, None, hx_a[keep], hq_a[keep])
    # The head moves by about 1 cm and a few degrees before validation.
    direction = rng.normal(size=3)
    offset = Vec3(*(direction / np.linalg.norm(direction) * rng.uniform(0.8, 1.2)))
    turn = Vec3(*rng.uniform(-3.0, 3.0, 3))
    sp.set_head_offset(offset, turn)
    points = validation_points(DEFAULT_WORK_VOLUME, 9, rng, trajectory=traj)
    t0 = float(t_cal[-1]) + 1.0 / rate
    plan = validation_plan(points, tuple(traj.positions_at(np.array([traj.duration_s]))[0]), t0_s=t0)
    t_val = t0 + np.arange(int(plan.trajectory.duration_s * rate)) / rate
    vtarget = plan.trajectory.positions_at(t_val - t0)
    vl, vr, vx, vq = _follow(sp, t_val, vtarget)
    moved = float(np.linalg.norm(np.mean(vx, axis=0) - hx_a.mean(axis=0)))
    return HeadSession(
        seed, data, t_val, vl, vr, vx, vq, plan.windows, moved,
        float(np.linalg.norm(turn)),
    )


def score(session: HeadSession) -> tuple[dict[str, tuple[FixationEvaluation, float]], HeadCorrected]:
    out: dict[str, tuple[FixationEvaluation, float]] = {}
    t0 = time.perf_counter()
    plain = fit_calibration(session.data, "gp", rng=np.random.default_rng(0))
    out["gp pupils"] = (
        evaluate_fixations(plain, session.val_t_s, session.val_left, session.val_right, session.windows),
        time.perf_counter() - t0,
    )
    points, _ = select_points(session.data)
    poly = fit_points(points, "poly")
    out["poly-plain"] = (
        evaluate_fixations(poly, session.val_t_s, session.val_left, session.val_right, session.windows),
        0.0,
    )
    t0 = time.perf_counter()
    data, correction = with_inputs(session.data, "pupil+head")
    assert isinstance(correction, HeadCorrection)
    model = fit_calibration(data, "gp", rng=np.random.default_rng(0))
    fit_s = time.perf_counter() - t0
    head = {"head_xyz_cm": session.val_head_xyz, "head_q_wxyz": session.val_head_q}
    out["gp+head"] = (
        evaluate_fixations(
            HeadCorrected(model, correction), session.val_t_s, session.val_left, session.val_right,
            session.windows, row_inputs=head,
        ),
        fit_s,
    )
    hpoints, _ = select_points(data)
    out["poly+head"] = (
        evaluate_fixations(
            HeadCorrected(fit_points(hpoints, "poly"), correction), session.val_t_s, session.val_left,
            session.val_right, session.windows, row_inputs=head,
        ),
        0.0,
    )
    return out, HeadCorrected(model, correction)


def latency_us(model: HeadCorrected, session: HeadSession, n: int = 2000) -> dict[str, tuple[float, float]]:
    """Per-sample live predict latency [us] (p50, p99) over validation samples with a head pose,
    and of the GP alone on the same samples (alternating rounds, one process)."""
    ok = np.flatnonzero(np.all(np.isfinite(session.val_left), axis=1) & np.all(np.isfinite(session.val_right), axis=1))
    samples = [
        BinocularSample(
            float(session.val_t_s[i]),
            PupilObs(float(session.val_left[i, 0]), float(session.val_left[i, 1]), True),
            PupilObs(float(session.val_right[i, 0]), float(session.val_right[i, 1]), True),
            HeadPoseSample(float(session.val_t_s[i]), Vec3(*session.val_head_xyz[i]), tuple(session.val_head_q[i])),
        )
        for i in ok[:n]
    ]
    out: dict[str, list[float]] = {"gp+head": [], "gp alone": []}
    for _ in range(2):
        for name, predict in (("gp+head", model.predict_one), ("gp alone", model.model.predict_one)):
            for s in samples[:50]:
                predict(s)
            for s in samples:
                t0 = time.perf_counter_ns()
                predict(s)
                out[name].append((time.perf_counter_ns() - t0) / 1000.0)
    return {k: (float(np.percentile(v, 50)), float(np.percentile(v, 99))) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--participants", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="3 participants")
    args = ap.parse_args(argv)
    n = 3 if args.quick else args.participants
    rows: dict[str, list[FixationEvaluation]] = {}
    fit_times: list[float] = []
    print(f"head-free participants, head moved ~1 cm and a few degrees before validation; {n} participants")
    print(f"{'seed':>4} {'moved':>6} {'turned':>6} | " + " | ".join(f"{k:>22}" for k in ("gp pupils", "poly-plain", "gp+head", "poly+head")))
    for seed in range(n):
        session = simulate_head_free(seed)
        scored, model = score(session)
        last_model, last_session = model, session
        cells = []
        for name in ("gp pupils", "poly-plain", "gp+head", "poly+head"):
            ev, fit_s = scored[name]
            rows.setdefault(name, []).append(ev)
            if name == "gp+head":
                fit_times.append(fit_s)
            cells.append(f"{ev.summary.euclid_mean_cm:6.2f} cm, worst {ev.worst_cm:6.2f}")
        print(f"{seed:>4} {session.moved_cm:5.2f}c {session.turned_deg:5.1f}d | " + " | ".join(f"{c:>22}" for c in cells), flush=True)
    print()
    print(f"{'model':<11} {'mean [cm]':>9} {'worst':>7} {'coverage95':>10} {'>3cm unflagged':>15}")
    for name, evs in rows.items():
        mean = float(np.mean([e.summary.euclid_mean_cm for e in evs]))
        worst = max(e.worst_cm for e in evs)
        cov = float(np.mean([e.coverage_95 for e in evs if e.coverage_95 is not None] or [math.nan]))
        total = sum(e.summary.n for e in evs)
        counts = [e.n_unflagged_over(3.0) for e in evs]
        # A model without an sd flags nothing: every fixation over 3 cm is unflagged.
        unflagged = sum(e.n_over_cm(3.0) if c is None else c for e, c in zip(evs, counts, strict=True))
        cov_text = "no sd" if math.isnan(cov) else f"{cov:.0%}"
        print(f"{name:<11} {mean:9.2f} {worst:7.2f} {cov_text:>10} {unflagged:>8}/{total:<6}")
    gp_head = float(np.mean([e.summary.euclid_mean_cm for e in rows["gp+head"]]))
    verdict = "met" if gp_head <= TARGET_CM else "NOT met"
    print(f"\ntarget (issue 14): pupils and head pose, head-free, <= {TARGET_CM:.1f} cm: {gp_head:.2f} cm, {verdict}")
    print(f"gp+head fit time (geometry + GP): median {np.median(fit_times):.1f} s")
    for name, (p50, p99) in latency_us(last_model, last_session).items():
        print(f"predict latency per live sample, {name:8s}: p50 {p50:5.0f} us, p99 {p99:5.0f} us (issue target p99 <= 100 us)")
    print(f"load average while timing: {os.getloadavg()[0]:.2f} (2 cores; other work inflates the tail)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
