from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Response

from backend.api.deps import StoreDep, SystemDep
from backend.api.schemas import (
    CalibrationInputsOut,
    CalibrationPlanOut,
    CalibrationStartIn,
    CalibrationSummaryOut,
    ProgressOut,
)
from backend.calibration.report_plots import render_plot
from backend.runtime.calibration_inputs import WINDOW_S
from backend.runtime.calibration_run import expected_duration

router = APIRouter(tags=["calibration"])


@router.get("/calibration/plan", response_model=CalibrationPlanOut)
def calibration_plan(system: SystemDep) -> CalibrationPlanOut:
    """How long a calibration takes with the current settings: countdown, path, still points, fit."""
    time_scale = system.settings.sim.time_scale if system.sim is not None else 1.0
    return CalibrationPlanOut.of(expected_duration(system.volume, system.settings.calibration, time_scale))


@router.get("/calibration/inputs", response_model=CalibrationInputsOut)
def calibration_inputs(system: SystemDep) -> CalibrationInputsOut:
    """What a calibration started now would have (glints per eye, the head pose source and its
    rate) and a warning when the head moves more than those inputs tolerate."""
    return CalibrationInputsOut.of(system.calibration_inputs(), WINDOW_S)


@router.post("/calibration/session", response_model=ProgressOut)
def start_session(body: CalibrationStartIn, system: SystemDep) -> ProgressOut:
    return ProgressOut.of(system.start_calibration(body.participant_id, body.method))


@router.get("/calibration/session", response_model=ProgressOut)
def session_progress(system: SystemDep) -> ProgressOut:
    return ProgressOut.of(system.calibration_progress())


@router.post("/calibration/session/cancel", response_model=ProgressOut)
def cancel_session(system: SystemDep) -> ProgressOut:
    return ProgressOut.of(system.cancel_calibration())


@router.get("/calibrations/{calibration_id}")
def get_calibration(calibration_id: int, store: StoreDep) -> dict[str, Any]:
    """Summary, metrics (70/30 split and off-trajectory validation, GP and polynomial baseline) and plot URLs."""
    record = store.get_calibration(calibration_id)
    report = store.calibration_report(calibration_id)
    base = f"/api/v1/calibrations/{calibration_id}/plots"
    return {
        **CalibrationSummaryOut.of(record).model_dump(mode="json"),
        "split": report.get("split"),
        "validation": report.get("validation"),
        "baseline": report.get("baseline"),
        "lag_s": report.get("lag_s"),
        "points": report.get("points"),
        # What the model maps (issue 14): "pupil" or "pupil+cr" (with glints; older reports: pupil).
        "inputs": report.get("inputs", "pupil"),
        "glint_share": report.get("glint_share"),
        "plots": {"true_vs_predicted": f"{base}/true_vs_predicted.png", "histogram": f"{base}/histogram.png"},
    }


@router.get("/calibrations/{calibration_id}/plots/{name}.png", response_class=Response)
def get_plot(calibration_id: int, name: Literal["true_vs_predicted", "histogram"], store: StoreDep) -> Response:
    png = render_plot(store.calibration_report(calibration_id), name)
    return Response(png, media_type="image/png", headers={"Cache-Control": "max-age=3600"})


@router.post("/calibrations/{calibration_id}/accept", response_model=CalibrationSummaryOut)
def accept(calibration_id: int, store: StoreDep) -> CalibrationSummaryOut:
    return CalibrationSummaryOut.of(store.set_calibration_status(calibration_id, "accepted"))


@router.post("/calibrations/{calibration_id}/reject", response_model=CalibrationSummaryOut)
def reject(calibration_id: int, store: StoreDep) -> CalibrationSummaryOut:
    return CalibrationSummaryOut.of(store.set_calibration_status(calibration_id, "rejected"))
