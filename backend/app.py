"""create_app(settings): the lifespan builds the devices, starts and stops the loops and Viser."""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import DataError

from backend.api import (
    auth,
    calibration,
    cameras,
    control,
    devices,
    emg,
    exports,
    eye,
    eye_cameras,
    pages,
    participants,
    reaching,
    sessions,
    sim,
    tlx,
)
from backend.api.security import authorize
from backend.auth.bootstrap import ensure_first_admin
from backend.config import Settings, load_settings
from backend.errors import (
    CalibrationError,
    ConflictError,
    DeviceError,
    InputDataError,
    NotFoundError,
    SafetyRefusal,
    VergenceError,
)
from backend.gaze.detection import warm_up
from backend.runtime.eye_service import EyeService
from backend.runtime.reaching import ReachingService
from backend.runtime.sessions import SessionService
from backend.runtime.system import VergenceSystem
from backend.study.store import Store

log = logging.getLogger(__name__)

_UNSTORABLE = (
    "a value in the request cannot be stored (an id or number too large, or a text with a NUL "
    "character or longer than allowed): correct it and send it again; nothing was stored"
)
_STATUS = {
    NotFoundError: 404,
    ConflictError: 409,
    InputDataError: 422,
    CalibrationError: 422,
    SafetyRefusal: 409,
    DeviceError: 503,
}


def create_app(settings: Settings | None = None, *, start_threads: bool = True) -> FastAPI:
    """The console and its API. ``start_threads=False`` leaves the loops to the caller (tests in sim time)."""
    settings = settings or load_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        store = Store(settings.resolved_database_url)
        ensure_first_admin(store, settings)
        system = VergenceSystem(settings, store)
        app.state.store = store
        app.state.system = system
        app.state.sessions = session_service = SessionService(store, system, settings.data_dir)
        # A reaching run is filed in the participant's running session: its streams and boundaries.
        app.state.reaching = reaching_service = ReachingService(
            store,
            settings.reaching,
            time_scale=settings.sim.time_scale,
            run_logs=session_service.reaching_run_log,
        )
        app.state.eye = eye_service = EyeService(time_scale=settings.sim.time_scale)
        app.state.viser_port = None
        app.state.eye_viser_port = None
        eye_server: Any = None
        eye_view: Any = None
        scene_server = None
        try:
            if start_threads:
                # The event detectors are compiled code: compile them before live control needs them.
                threading.Thread(target=warm_up, name="detector-warm-up", daemon=True).start()
                system.start_threads()
            else:
                system.open()
            if settings.server.enable_viser:
                from backend.view3d.eye_view import start_eye_view  # Viser only where the console runs
                from backend.view3d.live import start_live_view

                scene_server = start_live_view(
                    system, settings.server.host, settings.server.viser_port, reaching_service
                )
                app.state.viser_port = scene_server.get_port()
                eye_server, eye_view = start_eye_view(
                    eye_service, settings.server.host, settings.server.eye_viser_port
                )
                app.state.eye_viser_port = eye_server.get_port()
            yield
        finally:
            reaching_service.close()
            session_service.close()
            eye_service.close()
            system.close()
            if scene_server is not None:
                scene_server.stop()
            if eye_view is not None:
                eye_view.stop()
            if eye_server is not None:
                eye_server.stop()
            store.close()

    app = FastAPI(
        title="Vergence",
        version="0.1.0",
        description="Operator console for gaze-controlled assistive robotics: the 3-D gaze cursor and gaze-assisted reaching.",
        lifespan=lifespan,
        openapi_url="/api/v1/openapi.json",
        docs_url="/api/v1/docs",
    )

    @app.exception_handler(VergenceError)
    async def _domain_error(_request: Request, exc: VergenceError) -> JSONResponse:
        status = next((code for cls, code in _STATUS.items() if isinstance(exc, cls)), 400)
        return JSONResponse({"detail": str(exc)}, status_code=status)

    # Values the database itself refuses (an id beyond its integer range, a NUL character or an
    # over-long text on PostgreSQL): the transaction is rolled back, so nothing was stored.
    @app.exception_handler(DataError)
    async def _data_error(_request: Request, exc: DataError) -> JSONResponse:
        log.info("the database refused a value: %s", exc.orig)
        return JSONResponse({"detail": _UNSTORABLE}, status_code=422)

    @app.exception_handler(OverflowError)
    async def _overflow(_request: Request, exc: OverflowError) -> JSONResponse:
        if "SQLite INTEGER" not in str(exc):
            log.error("overflow while handling a request", exc_info=exc)
            return JSONResponse({"detail": "the server failed on a number: see its log"}, status_code=500)
        return JSONResponse({"detail": _UNSTORABLE}, status_code=422)

    app.state.settings = settings
    # Every API route passes the one access policy (backend.api.security) before its handler.
    for module in (
        auth,
        devices,
        participants,
        calibration,
        cameras,
        control,
        sim,
        reaching,
        sessions,
        tlx,
        emg,
        exports,
        eye,
        eye_cameras,
    ):
        app.include_router(module.router, prefix="/api/v1", dependencies=[Depends(authorize)])
    app.include_router(pages.router)
    app.mount("/static", StaticFiles(directory=str(pages.FRONTEND_DIR / "static")), name="static")
    return app
