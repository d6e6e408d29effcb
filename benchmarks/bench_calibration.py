"""Calibration benchmark on the simulated participant (``sim/participant.py``).

One command: ``.venv/bin/python -m benchmarks.bench_calibration`` (``--quick`` for 3
participants, ``--participants N``). For each simulated participant (seeded) at the
documented default noise: the calibration trajectory is run through the participant
(the marker is the trajectory position, which the participant pursues; the marker stream
runs at 100 Hz, 300 ms late, with 4 ms timestamp jitter), the points are collected, GP
and polynomial are fitted, then the static validation points off the trajectory are
fixated. Printed: per-axis MAE and Euclidean mean / sd for GP and polynomial on the
paper's 70/30 split and on the off-trajectory fixations, beside paper 000's Table I; GP
fit time for 500 / 1000 / 1500 points; per-sample predict latency for our predictor and
for scikit-learn's ``predict(return_std=True)`` on the same hyperparameters.

BLAS note: on machines that set ``OPENBLAS_CORETYPE`` a Cholesky is ~5x slower
(STACK-NOTES). This benchmark does not change the environment unless ``--unset-openblas``
is given, in which case it re-executes itself without ``OPENBLAS_CORETYPE`` and
``OPENBLAS_L2_SIZE`` and says so in its output.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from backend.calibration.collection import CalibrationPoints, CollectionConfig
from backend.calibration.evaluation import (
    FixationEvaluation,
    SplitEvaluation,
    evaluate_fixations,
    evaluate_fixations_recentred,
    evaluate_split,
)
from backend.calibration.model import (
    CalibrationData,
    FitOptions,
    GlintCorrected,
    GPCalibration,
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
from backend.types import DEFAULT_WORK_VOLUME, BinocularSample, PupilObs, Vec3
from sim.participant import NoiseParams, ParticipantParams, SimParticipant

PAPER_TABLE_I = {
    "mae_cm": (0.6, 0.6, 0.8),
    "abs_sd_cm": (1.0, 1.1, 1.3),
    "euclid_mean_cm": 1.6,
    "euclid_sd_cm": 1.7,
}


@dataclass(frozen=True)
class Session:
    seed: int
    data: CalibrationData  # full-rate rows, marker interpolated at the eye times (lagged)
    marker_t_s: np.ndarray
    marker_xyz_cm: np.ndarray
    val_t_s: np.ndarray
    val_left: np.ndarray
    val_right: np.ndarray
    windows: tuple[FixationWindow, ...]
    val_left_cr: np.ndarray | None = None
    val_right_cr: np.ndarray | None = None


def _xy(obs: PupilObs) -> tuple[float, float]:
    return (obs.x_px, obs.y_px) if obs.valid else (math.nan, math.nan)


def _cr(obs: PupilObs) -> tuple[float, float]:
    return (obs.cr_x_px, obs.cr_y_px) if obs.has_cr else (math.nan, math.nan)


def simulate_session(
    seed: int,
    noise: NoiseParams | None = None,
    *,
    marker_lag_s: float = 0.3,
    marker_jitter_s: float = 0.004,
    marker_rate_hz: float = 100.0,
    lead_in_s: float = 1.5,
    n_validation: int = 9,
) -> Session:
    """One simulated calibration session: trajectory (pursued), then static validation."""
    params = ParticipantParams.sample(seed, noise=noise)
    sp = SimParticipant(params, seed)
    rate = sp.camera_rate_hz
    rng = np.random.default_rng(1000 + seed)
    traj = calibration_trajectory(DEFAULT_WORK_VOLUME, rng)
    # Lead-in: the participant fixates the start, then the marker moves.
    t_cal = np.arange(int((lead_in_s + traj.duration_s) * rate)) / rate
    target = traj.positions_at(t_cal - lead_in_s)
    samples: list[BinocularSample] = [sp.step(float(t), Vec3(*p)) for t, p in zip(t_cal, target, strict=True)]
    t = np.array([s.t_s for s in samples])
    left = np.array([_xy(s.left) for s in samples])
    right = np.array([_xy(s.right) for s in samples])
    # Marker stream at its own rate, stamped late with jitter.
    mt_true = np.arange(0.0, t_cal[-1], 1.0 / marker_rate_hz)
    mx = traj.positions_at(mt_true - lead_in_s)
    mt = mt_true + marker_lag_s + rng.normal(0.0, marker_jitter_s, mt_true.size)
    order = np.argsort(mt)
    mt, mx = mt[order], mx[order]
    keep = (t >= mt[0]) & (t <= mt[-1])
    rows = np.column_stack([np.interp(t[keep], mt, mx[:, k]) for k in range(3)])
    left_cr = np.array([_cr(s.left) for s in samples])
    right_cr = np.array([_cr(s.right) for s in samples])
    data = CalibrationData(t[keep], left[keep], right[keep], rows, left_cr[keep], right_cr[keep])
    # Validation: static points off the path, ~2 s each, the first 0.5 s not scored.
    points = validation_points(DEFAULT_WORK_VOLUME, n_validation, rng, trajectory=traj)
    t0 = float(t_cal[-1]) + 1.0 / rate
    plan = validation_plan(points, tuple(traj.positions_at(np.array([traj.duration_s]))[0]), t0_s=t0)
    t_val = t0 + np.arange(int(plan.trajectory.duration_s * rate)) / rate
    vtarget = plan.trajectory.positions_at(t_val - t0)
    vs = [sp.step(float(tt), Vec3(*p)) for tt, p in zip(t_val, vtarget, strict=True)]
    return Session(
        seed,
        data,
        mt,
        mx,
        np.array([s.t_s for s in vs]),
        np.array([_xy(s.left) for s in vs]),
        np.array([_xy(s.right) for s in vs]),
        plan.windows,
        np.array([_cr(s.left) for s in vs]),
        np.array([_cr(s.right) for s in vs]),
    )


@dataclass
class Scores:
    split: SplitEvaluation
    val: FixationEvaluation
    fit_s: float
    val_recentred: FixationEvaluation | None = None


def score_session(
    session: Session, method: str, options: FitOptions | None = None, seed: int = 0, inputs: str = "pupil"
) -> Scores:
    """Fit on the session's calibration rows, score the split and the validation fixations.
    ``inputs="pupil+cr"``: the pupils with the glint-measured head shift taken out
    (``backend.calibration.glints``), the same correction on the validation rows."""
    t0 = time.perf_counter()
    data, correction = with_inputs(session.data, inputs)
    model = fit_calibration(data, method, rng=np.random.default_rng(seed), options=options)
    fit_s = time.perf_counter() - t0
    val_left, val_right = session.val_left, session.val_right
    if correction is not None:
        assert session.val_left_cr is not None and session.val_right_cr is not None
        val_left, val_right = correction.correct(
            session.val_t_s, val_left, val_right, session.val_left_cr, session.val_right_cr
        )
    opts = dataclasses.replace(options or FitOptions(), lag_s=model.info["lag_s"])
    points, _ = select_points(data, opts)
    split = evaluate_split(points, method, np.random.default_rng(seed), options=opts, rows=data)
    val = evaluate_fixations(model, session.val_t_s, val_left, val_right, session.windows)
    rc = evaluate_fixations_recentred(model, session.val_t_s, val_left, val_right, session.windows)
    return Scores(split, val, fit_s, rc)


def _fmt3(v: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(f"{x:4.2f}" for x in v)


def _table(rows: list[tuple[str, tuple[float, ...], float, float]]) -> str:
    out = [f"{'':34s} {'MAE x    y    z [cm]':>20s}  {'Eucl mean':>9s}  {'Eucl sd':>7s}"]
    for name, mae, mean, sd in rows:
        out.append(f"{name:34s} {_fmt3(mae):>20s}  {mean:9.2f}  {sd:7.2f}")
    return "\n".join(out)


def _timing_points(session: Session) -> CalibrationPoints:
    """Distinct points for the timing sweep: the session collected at up to 20 points/s."""
    cfg = CollectionConfig(min_interval_s=0.05, saccade_speed_px_s=400.0)
    pts, _ = select_points(session.data, FitOptions(collection=cfg))
    return pts


def bench_fit_times(
    points: CalibrationPoints, sizes: tuple[int, ...] = (500, 1000, 1500)
) -> list[tuple[int, int, float]]:
    out = []
    rng = np.random.default_rng(0)
    for n in sizes:
        k = min(n, len(points))
        sub = points.subset(np.sort(rng.choice(len(points), k, replace=False)))
        times = []
        for rep in range(3):
            t0 = time.perf_counter()
            fit_points(sub, "gp", rng=np.random.default_rng(rep))
            times.append(time.perf_counter() - t0)
        out.append((n, k, float(np.median(times))))
    return out


def bench_latency(
    model: GPCalibration, session: Session, n: int = 3000
) -> dict[str, tuple[float, float, float]]:
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    ok = np.all(np.isfinite(session.val_left), axis=1) & np.all(np.isfinite(session.val_right), axis=1)
    idx = np.flatnonzero(ok)[:n]
    samples = [
        BinocularSample(
            float(session.val_t_s[i]),
            PupilObs(*session.val_left[i], True),
            PupilObs(*session.val_right[i], True),
        )
        for i in idx
    ]
    res: dict[str, tuple[float, float, float]] = {}

    def timed(fn, items) -> tuple[float, float, float]:  # type: ignore[no-untyped-def]
        for it in items[:50]:
            fn(it)
        ts = np.empty(len(items))
        gc.disable()
        try:
            for k, it in enumerate(items):
                a = time.perf_counter()
                fn(it)
                ts[k] = time.perf_counter() - a
        finally:
            gc.enable()
        return float(ts.mean() * 1e6), float(np.median(ts) * 1e6), float(np.percentile(ts, 99) * 1e6)

    res["ours predict_one (mean+sd, 3 outputs, low-rank)"] = timed(model.predict_one, samples)
    if session.val_left_cr is not None and session.val_right_cr is not None:
        # Issue 14: the same model behind the glint head correction, on samples with glints.
        data, correction = with_inputs(session.data, "pupil+cr")
        if correction is not None:
            glint_model = GlintCorrected(model, correction)
            lcr, rcr = session.val_left_cr, session.val_right_cr
            with_cr = [
                BinocularSample(
                    float(session.val_t_s[i]),
                    PupilObs(*session.val_left[i], True, 1.0, math.nan, *lcr[i], 0.9),
                    PupilObs(*session.val_right[i], True, 1.0, math.nan, *rcr[i], 0.9),
                )
                for i in idx
            ]
            res["ours predict_one with glint head correction"] = timed(glint_model.predict_one, with_cr)
    # scikit-learn on the same hyperparameters and training data (the residual GPs).
    assert model.hyperparameters is not None
    sks = []
    for j, hp in enumerate(model.hyperparameters):
        kern = ConstantKernel(hp.amplitude_sd**2, "fixed") * Matern(
            hp.length_scales, "fixed", nu=hp.nu
        ) + WhiteKernel(hp.noise_sd**2, "fixed")
        sks.append(
            GaussianProcessRegressor(kern, alpha=0.0, optimizer=None).fit(model.gps[j].x, model.gps[j].y)
        )
    zs = [
        model.z(session.val_left[i : i + 1], session.val_right[i : i + 1]) for i in idx[: min(len(idx), 1000)]
    ]

    def sk_one(z: np.ndarray) -> None:
        for g in sks:
            g.predict(z, return_std=True)

    res["scikit-learn predict(return_std) x3 outputs"] = timed(sk_one, zs)
    exact_in = [(session.val_left[i : i + 1], session.val_right[i : i + 1]) for i in idx[:1000]]
    res["ours exact predict (1 row, mean+sd)"] = timed(lambda a: model.predict(a[0], a[1]), exact_in)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--participants", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="3 participants, no timing sweep")
    ap.add_argument(
        "--unset-openblas", action="store_true", help="rerun without OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE"
    )
    args = ap.parse_args(argv)
    if args.unset_openblas and ("OPENBLAS_CORETYPE" in os.environ or "OPENBLAS_L2_SIZE" in os.environ):
        env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")}
        os.execve(
            sys.executable,
            [
                sys.executable,
                "-m",
                "benchmarks.bench_calibration",
                *(argv if argv is not None else sys.argv[1:]),
            ],
            env,
        )
    blas = {
        k: os.environ.get(k)
        for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
    }
    print(
        f"BLAS environment: {blas}"
        + ("  (benchmark re-ran itself with OPENBLAS_CORETYPE/L2_SIZE unset)" if args.unset_openblas else "")
    )
    n_part = 3 if args.quick else args.participants
    variants = {
        "gp": ("gp", FitOptions(), "pupil"),
        # Issue 14: the same GP on pupils with the glint-measured head shift taken out.
        "gp+cr": ("gp", FitOptions(), "pupil+cr"),
        "poly": ("poly", FitOptions(), "pupil"),
        # What a common 2-D tracker does: the collected points as they are, plain least squares.
        "poly-plain": ("poly", FitOptions(smooth_half_window_s=0.0, reject_outliers=False), "pupil"),
    }
    default_noise = NoiseParams()
    conditions = {
        "default noise": default_noise,
        "default noise, head drift off": dataclasses.replace(
            default_noise, head_translation_sd_mm=0.0, head_rotation_sd_deg=0.0
        ),
    }
    sessions: list[Session] = []
    results: dict[str, dict[str, list[Scores]]] = {}
    for cname, noise in conditions.items():
        per: dict[str, list[Scores]] = {v: [] for v in variants}
        for seed in range(n_part):
            t0 = time.perf_counter()
            s = simulate_session(seed, noise)
            if cname == "default noise":
                sessions.append(s)
            sim_s = time.perf_counter() - t0
            line = [f"[{cname}] participant {seed}: simulated in {sim_s:.1f} s"]
            for vname, (method, opts, inputs) in variants.items():
                sc = score_session(s, method, opts, seed=seed, inputs=inputs)
                per[vname].append(sc)
                line.append(
                    f"{vname}: split {sc.split.euclid_mean_cm:.2f}, off-path {sc.val.euclid_mean_cm:.2f} cm (fit {sc.fit_s:.1f} s)"
                )
            print(" | ".join(line), flush=True)
        results[cname] = per

    def agg(scores: list[Scores], which: str) -> tuple[tuple[float, ...], float, float]:
        summ = [getattr(sc, which).summary for sc in scores]
        mae = tuple(float(np.mean([s.mae_cm[k] for s in summ])) for k in range(3))
        return (
            mae,
            float(np.mean([s.euclid_mean_cm for s in summ])),
            float(np.mean([s.euclid_sd_cm for s in summ])),
        )

    for cname, per in results.items():
        rows = [
            (
                "paper 000 Table I (GP, 70/30, 7 users)",
                PAPER_TABLE_I["mae_cm"],
                PAPER_TABLE_I["euclid_mean_cm"],
                PAPER_TABLE_I["euclid_sd_cm"],
            )
        ]
        for which, label in (
            ("split", "70/30 split"),
            ("val", "off-trajectory"),
            ("val_recentred", "off-traj., drift check*"),
        ):
            for vname in variants:
                mae, mean, sd = agg(per[vname], which)
                rows.append((f"{vname:10s} {label}", mae, mean, sd))
        print()
        print(
            f"Accuracy, {cname}, {n_part} simulated participants (mean over participants of per-participant statistics)"
        )
        print(_table(rows))
        print("  * re-centred on the previous validation fixation (its known target), fixations 2-9 scored")
        for model_name in ("gp", "gp+cr"):
            gp_val = np.array([sc.val.euclid_mean_cm for sc in per[model_name]])
            for base in ("poly", "poly-plain"):
                b = np.array([sc.val.euclid_mean_cm for sc in per[base]])
                print(
                    f"off-trajectory per-fixation error: {model_name} {gp_val.mean():.2f} cm vs {base} {b.mean():.2f} cm: "
                    f"{model_name} {100 * (1 - gp_val.mean() / b.mean()):.0f} % lower (target: <= 1.0 cm, >= 30 % lower)"
                )
            worst = max(float(np.nanmax(sc.val.error_cm)) for sc in per[model_name])
            cover = float(np.nanmean([sc.val.coverage_95 for sc in per[model_name]]))
            unflagged = sum(sc.val.n_unflagged_over(3.0) or 0 for sc in per[model_name])
            n_fix = sum(int(np.isfinite(sc.val.error_cm).sum()) for sc in per[model_name])
            print(
                f"  {model_name}: worst validation fixation {worst:.2f} cm; 95 % interval covers {100 * cover:.0f} % "
                f"of fixations (target >= 90 %); {unflagged} of {n_fix} fixations over 3 cm off with the target "
                "outside their 95 % interval (target: none)"
            )
        over = sum(sc.split.n_over_4cm for sc in per["gp"])
        outside = sum(sc.split.n_over_4cm_outside_95 for sc in per["gp"])
        n_test = sum(sc.split.n_test for sc in per["gp"])
        print(
            f"gp split: {over} of {n_test} test points over 4 cm, {outside} of them outside the 95 % region; "
            f"95 % coverage {np.mean([sc.split.coverage_95 for sc in per['gp']]):.3f}"
        )
    if args.quick:
        return 0
    print(
        "\nGP fit time from chosen points (viewpoint, hyperparameters on <= 300 points, exact posterior on all,"
    )
    print(
        "low-rank predictor), median of 3 (fit_calibration adds ~0.5 s for the lag search and point selection):"
    )
    for n, k, sec in bench_fit_times(_timing_points(sessions[0])):
        print(
            f"  {n:5d} points{'' if k == n else f' (only {k} available)'}: {sec:.2f} s   (target <= 3 s for 1500)"
        )
    model = fit_calibration(sessions[0].data, "gp", rng=np.random.default_rng(0))
    assert isinstance(model, GPCalibration)
    print(
        f"\nPredict latency per sample (model with {model.info['n_used']} points, low-rank sizes {model.info['low_rank_sizes']}):"
    )
    for name, (mean_us, p50_us, p99_us) in bench_latency(model, sessions[0]).items():
        print(f"  {name:52s} mean {mean_us:7.1f} us  p50 {p50_us:7.1f} us  p99 {p99_us:7.1f} us")
    s0 = sessions[0]
    ok = np.all(np.isfinite(s0.val_left), axis=1) & np.all(np.isfinite(s0.val_right), axis=1)
    em, es = model.predict(s0.val_left[ok], s0.val_right[ok], exact=True)
    lm, ls = model.predict(s0.val_left[ok], s0.val_right[ok], exact=False)
    dm = np.linalg.norm(em - lm, axis=1)
    ds = np.max(np.abs(es - ls), axis=1)
    print(
        f"  live low-rank vs exact posterior on {int(ok.sum())} validation samples: mean diff median {np.median(dm):.4f} cm, "
        f"p99 {np.percentile(dm, 99):.4f} cm, max {dm.max():.4f} cm; sd diff p99 {np.percentile(ds, 99):.4f} cm"
    )
    print(
        f"  load average while timing: {os.getloadavg()[0]:.2f} (2 cores; other work on the machine inflates the tail)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
