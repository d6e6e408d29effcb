"""Reaching with the torque-controlled Panda (issue 4): path tracking, final error, torque limits
and the real-time factor of the 1 kHz impedance loop.

Each condition (model x forearm load) runs the same quintic reaches from the home pose to the
eight corners and the centre of the reach volume (``sim.panda_sim.PANDA_REACH``), at the
default 0.25 m/s peak speed, through ``backend.runtime.reach_cli.run_reach`` (what ``vergence sim reach``
runs): 1 s of settling at home under the load, the quintic, 0.5 s holding the goal. The load
is on the plant only; the controller's compensation never knows it.

- path deviation: |cuff - desired| at every control tick of the quintic (max, RMS);
- final error: |cuff - goal| at the end of the hold;
- max |tau| / limit: before clamping, over every tick (a violation is > 1);
- real-time factor: simulated seconds / wall seconds of the traced loop alone (controller on
  the load-free model, clamping, one plant ``mj_step``, trace bookkeeping); no 3-D view.

Run: ``.venv/bin/python -m benchmarks.bench_reaching`` (``MENAGERIE_ROOT`` set for the
Menagerie rows; without it they are left out).
"""

from __future__ import annotations

import argparse
import datetime
import os
import time

import numpy as np

from backend.runtime.reach_cli import ReachTrace, run_reach
from sim.panda_model import HOME_CUFF_M, load_panda, menagerie_panda_available_offline
from sim.panda_sim import PANDA_REACH

TARGET_FINAL_MM = 5.0
TARGET_RMS_LOADED_MM = 10.0
TARGET_RTF = 5.0


def reach_targets_m() -> list[np.ndarray]:
    lo, hi = PANDA_REACH.min_cm, PANDA_REACH.max_cm
    pts = [np.array([x, y, z]) / 100.0 for x in (lo.x, hi.x) for y in (lo.y, hi.y) for z in (lo.z, hi.z)]
    return [*pts, np.array(PANDA_REACH.centre_cm) / 100.0]


def run_condition(source: str, load_kg: float) -> dict[str, float]:
    models = load_panda(source, load_kg)  # type: ignore[arg-type]
    traces: list[ReachTrace] = [
        run_reach(g, load_kg=load_kg, hold_s=0.5, models=models) for g in reach_targets_m()
    ]
    path_dev = np.concatenate([t.deviation_m[t.rows[:, 0] <= t.path_duration_s + 1e-9] for t in traces])
    finals = np.array([t.final_error_m for t in traces])
    ratios = np.concatenate([t.rows[:, 7] for t in traces])
    sim_s = sum(t.rows.shape[0] * 1e-3 for t in traces)
    wall_s = sum(t.wall_s for t in traces)
    rtf_each = [t.rows.shape[0] * 1e-3 / t.wall_s for t in traces]
    return {
        "dev_max_mm": float(path_dev.max()) * 1000,
        "dev_rms_mm": float(np.sqrt(np.mean(path_dev**2))) * 1000,
        "final_max_mm": float(finals.max()) * 1000,
        "final_mean_mm": float(finals.mean()) * 1000,
        "ratio_max": float(ratios.max()),
        "violations": float(np.sum(ratios > 1.0)),
        "rtf": sim_s / wall_s,
        "rtf_min": float(min(rtf_each)),
        "us_per_step": wall_s / (sim_s / 1e-3) * 1e6,
        "reaches": float(len(traces)),
        "longest_m": max(float(np.linalg.norm(t.goal_m - np.array(HOME_CUFF_M))) for t in traces),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--loads", type=float, nargs="+", default=[0.0, 1.75, 2.0])
    args = parser.parse_args()
    sources = ["builtin"] + (["menagerie"] if menagerie_panda_available_offline() else [])

    la0 = os.getloadavg()
    print(f"date {datetime.date.today().isoformat()}, {os.cpu_count()} cores")
    print(f"load average before timing: {la0[0]:.2f} / {la0[1]:.2f} / {la0[2]:.2f} (1/5/15 min)")
    print(
        f"{len(reach_targets_m())} quintic reaches per row from home {HOME_CUFF_M} m to the corners and centre of "
        f"the reach volume, 0.25 m/s peak, 1 s settle, 0.5 s hold; 1 kHz impedance loop"
    )
    results: dict[tuple[str, float], dict[str, float]] = {}
    t0 = time.perf_counter()
    for source in sources:
        for load in args.loads:
            results[(source, load)] = run_condition(source, load)
    la1 = os.getloadavg()
    head = (
        f"{'model':10s}{'load kg':>8s}{'path dev max mm':>17s}{'path dev RMS mm':>17s}"
        f"{'final max mm':>14s}{'final mean mm':>15s}{'max tau/lim':>13s}{'viol.':>7s}"
        f"{'RTF':>7s}{'RTF min':>9s}{'us/step':>9s}"
    )
    print(head)
    for (source, load), r in results.items():
        print(
            f"{source:10s}{load:8.2f}{r['dev_max_mm']:17.2f}{r['dev_rms_mm']:17.2f}{r['final_max_mm']:14.2f}"
            f"{r['final_mean_mm']:15.2f}{r['ratio_max']:13.3f}{int(r['violations']):7d}{r['rtf']:7.1f}"
            f"{r['rtf_min']:9.1f}{r['us_per_step']:9.1f}"
        )
    print(
        f"load average after timing: {la1[0]:.2f} / {la1[1]:.2f} / {la1[2]:.2f}; total {time.perf_counter() - t0:.1f} s"
    )

    loaded = [r for (_, load), r in results.items() if load > 0.0]
    default = [r for (_, load), r in results.items() if abs(load - 1.75) < 1e-9] or loaded
    final_worst = max(r["final_max_mm"] for r in default)
    final_all = max(r["final_max_mm"] for r in results.values())
    rms_worst = max(r["dev_rms_mm"] for r in loaded) if loaded else float("nan")
    viol = sum(r["violations"] for r in results.values())
    ratio = max(r["ratio_max"] for r in results.values())
    rtf_worst = min(r["rtf"] for r in results.values())

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    print("\nTargets (issue 4):")
    print(
        f"  final reach error <= {TARGET_FINAL_MM:.0f} mm (1.75 kg forearm)        {final_worst:6.2f} mm worst "
        f"(all rows {final_all:.2f})     {verdict(final_worst <= TARGET_FINAL_MM)}"
    )
    print(
        f"  path deviation under the load <= 1 cm RMS          {rms_worst:6.2f} mm worst row       "
        f"{verdict(rms_worst <= TARGET_RMS_LOADED_MM)}"
    )
    print(
        f"  no torque limit violated                           {int(viol)} ticks > 1 (max {ratio:.3f})  {verdict(viol == 0)}"
    )
    print(
        f"  1 kHz loop real-time factor >= {TARGET_RTF:.0f} (loop alone)       {rtf_worst:6.1f} worst row           "
        f"{verdict(rtf_worst >= TARGET_RTF)}"
    )


if __name__ == "__main__":
    main()
