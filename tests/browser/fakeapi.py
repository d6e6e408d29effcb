"""A throwaway stand-in for the console's JSON API, for developing and testing the pages.

It renders the real templates and serves the real static files, but the API behind
them is a small in-memory fake with the documented shapes (calibration runs in a few
seconds, plots are drawn from random numbers). The browser test of record runs the
real app (``test_console.py``); this one keeps the pages testable on their own.
"""

from __future__ import annotations

import datetime as dt
import io
import threading
import time
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, Field

FRONTEND = Path(__file__).resolve().parents[2] / "frontend"

METRICS_GP = {
    "mae_cm": [0.8, 1.1, 0.9],
    "sd_cm": [0.6, 0.9, 0.7],
    "euclid_mean_cm": 1.7,
    "euclid_sd_cm": 0.9,
    "share_over_4cm": 0.021,
    "n_over_4cm": 6,
    "n_over_4cm_outside_95": 2,
    "n_points": 290,
}
ACTIVE = frozenset({"preparing", "trajectory", "validation", "fitting"})
# What the real console computes from its settings (GET /api/v1/calibration/plan).
PLAN = {
    "countdown_s": 3.0,
    "path_s": 120.1,
    "validation_points": 9,
    "validation_hold_s": 2.0,
    "validation_s": 61.5,
    "fitting_s": 10.0,
    "total_s": 194.6,
    "time_scale": 1.0,
}
METRICS_POLY = {**METRICS_GP, "mae_cm": [1.2, 1.6, 1.4], "euclid_mean_cm": 2.5, "n_over_4cm_outside_95": None}


class ParticipantIn(BaseModel):
    code: str = Field(min_length=1, max_length=32)
    notes: str = ""


class StartIn(BaseModel):
    participant_id: int
    method: str = "gp"


class ControlIn(BaseModel):
    participant_id: int


class LookIn(BaseModel):
    target: str | None


class WinkIn(BaseModel):
    eye: str
    duration_s: float = 0.4


def _plot_png(kind: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rng = np.random.default_rng(0)
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=80)
    if kind == "histogram":
        ax.hist(np.abs(rng.normal(1.5, 0.8, 300)), bins=20, color="#2c6eaa")
        ax.set_xlabel("3-D error (cm)")
    else:
        t = np.linspace(0, 10, 200)
        ax.plot(t, np.sin(t), label="true")
        ax.plot(t, np.sin(t) + rng.normal(0, 0.1, t.size), label="predicted")
        ax.legend()
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


class FakeWorld:
    def __init__(self, calibration_s: float = 6.0) -> None:
        self.lock = threading.Lock()
        self.participants: list[dict[str, Any]] = []
        self.calibrations: list[dict[str, Any]] = []
        self.accepted_during_run: dict[int, int] = {}  # the report's count, by calibration id
        self.session: dict[str, Any] | None = None
        self.calibration_s = calibration_s
        self.control: dict[str, Any] = {
            "running": False,
            "estopped": False,
            "participant_id": None,
            "calibration_id": None,
        }
        self.events: list[dict[str, Any]] = []
        self.attending: str | None = None
        self.t0 = time.monotonic()
        self.objects = [
            {"name": "red cup", "xyz_cm": [-12.0, 30.0, 4.0]},
            {"name": "green block", "xyz_cm": [0.0, 34.0, 2.5]},
            {"name": "blue ball", "xyz_cm": [12.0, 28.0, 3.0]},
        ]
        self.gripper_closed = False
        self.last_command: dict[str, Any] | None = None
        self.ee = [0.0, 30.0, 14.0]

    def now(self) -> float:
        return time.monotonic() - self.t0

    def progress(self) -> dict[str, Any]:
        s = self.session
        if s is None:
            return {
                "state": "idle", "participant_id": None, "method": None, "fraction": 0.0, "elapsed_s": 0.0,
                "remaining_s": 0.0, "countdown_s": 0.0, "accepted_points": 0, "rejected": {},
                "validation_index": 0, "validation_total": 0, "instruction": "", "message": "", "calibration_id": None,
            }  # fmt: skip
        if s["state"] in ("cancelled", "failed", "done"):
            return dict(s)
        el = time.monotonic() - s["t0"]
        total = self.calibration_s
        prep, traj, val = 0.2 * total, 0.5 * total, 0.2 * total
        out = dict(s)
        out.update(
            elapsed_s=el, remaining_s=max(total - el, 0.0), fraction=min(el / total, 1.0), validation_total=3
        )
        if el < prep:
            out.update(state="preparing", countdown_s=prep - el, instruction="Get ready")
        elif el >= prep and s.get("fail"):
            s.update(
                state="failed",
                fraction=0.0,
                message="the participant's pupils were not found in 80 % of the samples",
            )
            out = dict(s)
        elif el < prep + traj:
            out.update(
                state="trajectory",
                accepted_points=int((el - prep) * 60),
                rejected={"pupil_invalid": int(el), "saccade": 2},
                instruction="Follow the marker with your eyes",
            )
        elif el < prep + traj + val:
            k = min(int((el - prep - traj) / val * 3) + 1, 3)
            out.update(
                state="validation",
                accepted_points=int(traj * 60),
                validation_index=k,
                instruction="Look at the marker and hold still",
                rejected={"pupil_invalid": int(el), "saccade": 2},
            )
        elif el < total:
            out.update(
                state="fitting", accepted_points=int(traj * 60), validation_index=3, instruction="Rest"
            )
        else:
            cid = len(self.calibrations) + 1
            self.accepted_during_run[cid] = int(traj * 60)
            self.calibrations.append(
                {
                    "id": cid, "participant_id": s["participant_id"], "method": s["method"], "status": "pending",
                    "created_at": dt.datetime.now(dt.UTC).isoformat(), "n_points": 290, "validation_mean_cm": 2.1,
                }
            )  # fmt: skip
            s.update(
                state="done",
                fraction=1.0,
                remaining_s=0.0,
                calibration_id=cid,
                instruction="Rest",
                validation_index=3,
                validation_total=3,
                accepted_points=int(traj * 60),
            )
            out = dict(s)
        return out


def create_fake_app(viser_url: str | None = None, calibration_s: float = 6.0) -> FastAPI:
    world = FakeWorld(calibration_s)
    app = FastAPI()
    app.state.world = world
    templates = Jinja2Templates(directory=str(FRONTEND / "templates"))
    pages = {
        "/": ("index.html", "devices"),
        "/participants": ("participants.html", "participants"),
        "/calibration": ("calibration.html", "calibration"),
        "/calibration/participant": ("participant_calibration.html", "participant_calibration"),
        "/control": ("control.html", "control"),
    }

    def make(template: str, page: str):  # type: ignore[no-untyped-def]
        def handler(request: Request, participant_id: int | None = None) -> HTMLResponse:
            return templates.TemplateResponse(
                request, template, {"page": page, "viser_url": viser_url, "participant_id": participant_id}
            )

        return handler

    for path, (template, page) in pages.items():
        app.add_api_route(path, make(template, page), methods=["GET"], response_class=HTMLResponse)
    app.mount("/static", StaticFiles(directory=str(FRONTEND / "static")), name="static")

    @app.exception_handler(HTTPException)
    async def _err(_r: Request, exc: HTTPException) -> JSONResponse:
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code)

    api = "/api/v1"

    @app.get(api + "/devices")
    def devices() -> list[dict[str, Any]]:
        return [
            {
                "name": "sim participant",
                "kind": "sim-gaze",
                "health": "ok",
                "rate_hz": 120.0,
                "detail": "simulated binocular pupils",
            },
            {"name": "sim marker", "kind": "sim-marker", "health": "ok", "rate_hz": 120.0, "detail": ""},
            {
                "name": "sim arm",
                "kind": "sim-arm",
                "health": "degraded",
                "rate_hz": 200.0,
                "detail": "running slower than real time",
            },
        ]

    @app.get(api + "/participants")
    def participants() -> list[dict[str, Any]]:
        return world.participants

    @app.post(api + "/participants", status_code=201)
    def create_participant(body: ParticipantIn) -> dict[str, Any]:
        if any(p["code"] == body.code for p in world.participants):
            raise HTTPException(
                409, f"a participant with code {body.code} already exists: choose another code"
            )
        p = {
            "id": len(world.participants) + 1,
            "code": body.code,
            "notes": body.notes,
            "created_at": dt.datetime.now(dt.UTC).isoformat(),
            "accepted_calibration_id": None,
        }
        world.participants.append(p)
        return p

    @app.get(api + "/participants/{pid}/calibrations")
    def participant_calibrations(pid: int) -> list[dict[str, Any]]:
        # Newest first, as the real store lists them.
        return [c for c in reversed(world.calibrations) if c["participant_id"] == pid]

    @app.get(api + "/calibration/plan")
    def plan() -> dict[str, Any]:
        return dict(PLAN)

    @app.post(api + "/calibration/session")
    def start(body: StartIn) -> dict[str, Any]:
        with world.lock:
            if world.session and world.progress()["state"] in ACTIVE:
                raise HTTPException(
                    409, "a calibration is already running: wait for it to finish or cancel it"
                )
            # As the real console: a result nobody has decided on is not buried under a new one.
            mine = [c for c in world.calibrations if c["participant_id"] == body.participant_id]
            if mine and mine[-1]["status"] == "pending":
                code = next(p["code"] for p in world.participants if p["id"] == body.participant_id)
                cid = mine[-1]["id"]
                raise HTTPException(
                    409,
                    f"calibration #{cid} of participant {code} is still awaiting review: accept or reject it "
                    f"first (Calibration page, or POST /api/v1/calibrations/{cid}/reject), then start a new one",
                )
            world.session = {
                **world.progress(),
                "participant_id": body.participant_id,
                "method": body.method,
                "t0": time.monotonic(),
                "state": "preparing",
                "calibration_id": None,
                "message": "",
                "fail": any(
                    p["id"] == body.participant_id and p["code"].startswith("FAIL")
                    for p in world.participants
                ),
            }
            return world.progress()

    @app.get(api + "/calibration/session")
    def progress() -> dict[str, Any]:
        with world.lock:
            out = world.progress()
        out.pop("t0", None)
        out.pop("fail", None)
        return out

    @app.post(api + "/calibration/session/cancel")
    def cancel() -> dict[str, Any]:
        with world.lock:
            # As the real console: only a running calibration can be cancelled (one that has
            # finished meanwhile has stored its result).
            state = world.progress()["state"] if world.session is not None else "idle"
            if state not in ACTIVE:
                raise HTTPException(409, "no calibration is running")
            world.session.update(world.progress())
            if state != "fitting":  # the fit, once begun, finishes
                world.session.update(state="cancelled", message="cancelled by the operator")
            out = world.progress()
        out.pop("t0", None)
        out.pop("fail", None)
        return out

    def find(cid: int) -> dict[str, Any]:
        for c in world.calibrations:
            if c["id"] == cid:
                return c
        raise HTTPException(404, f"calibration {cid} does not exist: reload the page")

    @app.get(api + "/calibrations/{cid}")
    def calibration(cid: int) -> dict[str, Any]:
        c = find(cid)
        return {
            **c,
            "split": METRICS_GP,
            "validation": {**METRICS_GP, "euclid_mean_cm": 2.1, "n_points": 3},
            "baseline": {"split": METRICS_POLY, "validation": {**METRICS_POLY, "n_points": 3}},
            "lag_s": 0.05,
            "points": {
                "accepted_during_run": world.accepted_during_run[cid], "selected": c["n_points"], "fitted": c["n_points"],
                "outliers": 2, "used": c["n_points"] - 2, "split_train": 203, "split_test": 87,
            },  # fmt: skip
            "inputs": "pupil+cr",
            "glint_share": 0.97,
            "plots": {
                "true_vs_predicted": f"{api}/calibrations/{cid}/plots/true_vs_predicted.png",
                "histogram": f"{api}/calibrations/{cid}/plots/histogram.png",
            },
        }

    @app.get(api + "/calibrations/{cid}/plots/{name}.png")
    def plot(cid: int, name: str) -> Response:
        find(cid)
        return Response(_plot_png(name), media_type="image/png")

    @app.post(api + "/calibrations/{cid}/accept")
    def accept(cid: int) -> dict[str, Any]:
        c = find(cid)
        for other in world.calibrations:
            if other["participant_id"] == c["participant_id"] and other["status"] == "accepted":
                other["status"] = "rejected"
        c["status"] = "accepted"
        for p in world.participants:
            if p["id"] == c["participant_id"]:
                p["accepted_calibration_id"] = cid
        return c

    @app.post(api + "/calibrations/{cid}/reject")
    def reject(cid: int) -> dict[str, Any]:
        c = find(cid)
        c["status"] = "rejected"
        return c

    def state() -> dict[str, Any]:
        c = world.control
        gaze = None
        if c["running"] and world.attending:
            obj = next(o for o in world.objects if o["name"] == world.attending)
            gaze = {"t_s": world.now(), "xyz_cm": obj["xyz_cm"], "sd_cm": [0.5, 0.9, 1.2]}
        phase = "stopped" if not c["running"] else "waiting" if world.last_command is None else "at_target"
        return {
            **c,
            "gaze": gaze,
            "fixation_progress": 1.0 if gaze else 0.0,
            "phase": phase,
            "last_command": world.last_command,
            "last_refusal": None,
            "arm": {
                "ee_xyz_cm": world.ee,
                "gripper": "closed" if world.gripper_closed else "open",
                "moving": False,
                "stopped": c["estopped"],
            },
            "events": world.events[-50:],
        }

    def event(kind: str, detail: str) -> None:
        world.events.append({"t_s": world.now(), "kind": kind, "detail": detail})

    @app.post(api + "/control/start")
    def control_start(body: ControlIn) -> dict[str, Any]:
        if world.control["estopped"]:
            raise HTTPException(409, "the emergency stop is active: reset it when it is safe, then start live control")
        p = next((p for p in world.participants if p["id"] == body.participant_id), None)
        if p is None or p["accepted_calibration_id"] is None:
            raise HTTPException(
                409,
                "this participant has no accepted calibration: calibrate them and accept the result first",
            )
        world.control.update(
            running=True, participant_id=p["id"], calibration_id=p["accepted_calibration_id"]
        )
        world.last_command = None  # a new start waits for a fixation
        event("start", f"live control for {p['code']}")
        return state()

    @app.post(api + "/control/stop")
    def control_stop() -> dict[str, Any]:
        world.control.update(running=False, participant_id=None, calibration_id=None)
        event("stop", "stopped by the operator")
        return state()

    @app.post(api + "/control/estop")
    def estop() -> dict[str, Any]:
        # As the real console: the stop ends live control, so that its reset starts nothing.
        world.control.update(estopped=True, running=False, participant_id=None, calibration_id=None)
        event("estop", "emergency stop")
        return state()

    @app.post(api + "/control/estop/reset")
    def estop_reset() -> dict[str, Any]:
        world.control.update(estopped=False)
        event("estop", "emergency stop reset")
        return state()

    @app.get(api + "/control/state")
    def control_state() -> dict[str, Any]:
        return state()

    @app.get(api + "/sim")
    def sim() -> dict[str, Any]:
        return {"objects": world.objects, "attending": world.attending}

    @app.post(api + "/sim/look")
    def look(body: LookIn) -> dict[str, Any]:
        world.attending = body.target
        if body.target and world.control["running"] and not world.control["estopped"]:
            obj = next(o for o in world.objects if o["name"] == body.target)
            world.last_command = {
                "kind": "move",
                "xyz_cm": obj["xyz_cm"],
                "gripper_closed": None,
                "t_s": world.now(),
            }
            world.ee = list(obj["xyz_cm"])
            event("move", f"move to {body.target}")
        return sim()

    @app.post(api + "/sim/wink")
    def wink(body: WinkIn) -> dict[str, Any]:
        if world.control["running"] and not world.control["estopped"]:
            world.gripper_closed = not world.gripper_closed
            world.last_command = {
                "kind": "gripper",
                "xyz_cm": None,
                "gripper_closed": world.gripper_closed,
                "t_s": world.now(),
            }
            event("gripper", f"{body.eye} wink: gripper {'closed' if world.gripper_closed else 'open'}")
        return sim()

    return app
