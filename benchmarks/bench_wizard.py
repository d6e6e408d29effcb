"""The console's own calibration, as a clinician runs it, on the default simulated participant.

One command: ``.venv/bin/python -m benchmarks.bench_wizard``. The real ``VergenceSystem`` with
the default settings (120 s path, 9 still points, GP) on the simulated devices (GT3D-like
participant with glints, chin-rest drift), stepped in simulated time; once with
``calibration.inputs = auto`` (glints used where the tracker has them) and once with pupils
alone; then the participant head-free (``sim.head_support = free``: motion capture on the head,
no chin rest), where auto takes the head pose. Printed: the validation table's mean per-fixation error, GP and the polynomial baseline,
as the wizard's result shows it (issue 14 target: <= 1.0 cm).
"""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path

from backend.config import Settings
from backend.runtime.system import VergenceSystem
from backend.study.store import Store


def run_once(inputs: str, head_support: str = "chin_rest") -> dict[str, object]:
    settings = Settings(
        data_dir=Path(tempfile.mkdtemp(prefix="vergence-bench-wizard-")),
        sim={"arm_model": "builtin", "head_support": head_support},
        calibration={"inputs": inputs},
        server={"enable_viser": False},
    )
    store = Store(settings.resolved_database_url)
    system = VergenceSystem(settings, store)
    system.open()
    try:
        participant = store.create_participant("BENCH")
        system.start_calibration(participant.id, "gp")
        run = system.calibration_run
        while system.calibration_progress().state not in ("done", "failed"):
            system.step_sim(0.5)
        if run is not None:
            run.join(120.0)
        progress = system.calibration_progress()
        if progress.state != "done" or progress.calibration_id is None:
            raise SystemExit(f"the calibration failed: {progress.message}")
        report = store.calibration_report(progress.calibration_id)
    finally:
        system.close()
        store.close()
    v, b = report["validation"], report["baseline"]["validation"]
    return {
        "inputs": report.get("inputs", "pupil"),
        "glint_share": report.get("glint_share"),
        "gp_cm": v["euclid_mean_cm"],
        "poly_cm": b["euclid_mean_cm"],
        "n": v["n_points"],
        "over_4cm": v["n_over_4cm"],
    }


def main() -> int:
    logging.disable(logging.WARNING)
    print(f"{'participant':11s} {'calibration.inputs':18s} {'used':10s} {'glints':>7s} {'GP [cm]':>8s} {'poly [cm]':>9s} {'n':>3s} {'>4 cm':>6s} {'time':>6s}")
    for head_support, inputs in (("chin_rest", "auto"), ("chin_rest", "pupil"), ("free", "auto")):
        t0 = time.perf_counter()
        r = run_once(inputs, head_support)
        share = r["glint_share"]
        share_text = f"{100 * share:.0f} %" if isinstance(share, float) else "-"
        print(
            f"{head_support:11s} {inputs:18s} {r['inputs']!s:10s} {share_text:>7s} {r['gp_cm']:8.2f} {r['poly_cm']:9.2f} "
            f"{r['n']!s:>3s} {r['over_4cm']!s:>6s} {time.perf_counter() - t0:5.0f}s",
            flush=True,
        )
    print("target (issue 14): the wizard's validation table <= 1.0 cm with the default participant")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
