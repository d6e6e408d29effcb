"""The console's HTML pages (Jinja2 templates in frontend/templates)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

FRONTEND_DIR = Path(__file__).resolve().parent.parent.parent / "frontend"
templates = Jinja2Templates(directory=str(FRONTEND_DIR / "templates"))

router = APIRouter(include_in_schema=False)

_PAGES = {
    "/": ("index.html", "devices"),
    "/participants": ("participants.html", "participants"),
    "/calibration": ("calibration.html", "calibration"),
    "/calibration/participant": ("participant_calibration.html", "participant_calibration"),
    "/control": ("control.html", "control"),
    "/tlx": ("tlx.html", "tlx"),
    "/reaching": ("reaching.html", "reaching"),
    "/emg": ("emg.html", "emg"),
}


def viser_url(request: Request) -> str | None:
    """The 3-D view's address as this browser reaches it (Viser serves on its own port)."""
    port: int | None = request.app.state.viser_port
    if port is None:
        return None
    return f"{request.url.scheme}://{request.url.hostname}:{port}/"


def _make_page(template: str, page: str) -> Callable[..., HTMLResponse]:
    def handler(request: Request, participant_id: int | None = None) -> HTMLResponse:
        return templates.TemplateResponse(
            request,
            template,
            {"page": page, "viser_url": viser_url(request), "participant_id": participant_id},
        )

    return handler


for _path, (_template, _page) in _PAGES.items():
    router.add_api_route(_path, _make_page(_template, _page), methods=["GET"], response_class=HTMLResponse)
