"""Exports for analysts: a session or a whole study as one ZIP archive, streamed.

The archive (layout modelled on BIDS: ``GET /api/v1/export-format``, backend.export.layout)
holds every recorded stream as CSV and/or Parquet with a JSON sidecar, and the study's
tables (sessions, runs, trials, events, NASA-TLX, calibration) as TSV/JSON. The request is
checked before the first byte is sent: an unknown session or study gives 404 and bad
``formats`` 422, each as a JSON error rather than a broken archive.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse
from pydantic import BaseModel

from backend.api.deps import DataDirDep, StoreDep
from backend.api.security import PrincipalDep
from backend.auth.accounts import Principal
from backend.export import layout
from backend.export.archive import ExportArchive, parse_formats, session_archive, study_archive
from backend.study.store import Store

router = APIRouter(tags=["exports"])


FormatsQuery = Annotated[
    str,
    Query(
        description="comma-separated data formats for the streams: csv, parquet or both "
        "(TSV and JSON files are always included)",
        examples=["csv,parquet"],
    ),
]


class ErrorOut(BaseModel):
    detail: str


class FileEntryOut(BaseModel):
    path: str
    description: str
    when: str
    format: str | None


class ExportFormatOut(BaseModel):
    format_version: str
    root: str
    session_root: str
    formats: list[str]
    modalities: dict[str, str]
    files: list[FileEntryOut]
    tables: dict[str, dict[str, dict[str, str]]]
    stream_sidecar: dict[str, str]
    envelope_columns: str
    conventions: list[str]
    tree: str


_ZIP_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "content": {"application/zip": {"schema": {"type": "string", "format": "binary"}}},
        "description": "the ZIP archive, streamed (layout: GET /api/v1/export-format)",
    },
    404: {"model": ErrorOut, "description": "no such session or study"},
    422: {"model": ErrorOut, "description": "formats is not a list of csv and parquet"},
}


def build_export(
    store: Store,
    data_dir: Path,
    *,
    session_id: int | None = None,
    study_id: int | None = None,
    formats: str | None = None,
) -> ExportArchive:
    """The one place both export routes go through: checks the request (NotFoundError,
    InputDataError) and returns the archive, whose bytes come when it is iterated."""
    if (session_id is None) == (study_id is None):
        raise ValueError("build_export exports either a session or a study")
    fmts = parse_formats(formats)
    if session_id is not None:
        return session_archive(store, data_dir, session_id, fmts)
    assert study_id is not None
    return study_archive(store, data_dir, study_id, fmts)


def _log(store: Store, who: Principal, what: str, object_id: int, formats: str | None) -> None:
    """Every export is logged with who and when, once the request is known to be good."""
    assert who.user is not None  # exports need a staff role
    names = ",".join(sorted(parse_formats(formats)))
    store.accounts.log_export(who.user.id, what, object_id, names, who.via)


def _stream(archive: ExportArchive) -> StreamingResponse:
    return StreamingResponse(
        iter(archive),
        media_type="application/zip",
        headers={
            "Content-Disposition": f'attachment; filename="{archive.filename}"',
            "Cache-Control": "no-store",
        },
    )


@router.get(
    "/sessions/{session_id}/export",
    summary="Download a session as a ZIP archive",
    response_class=StreamingResponse,
    responses=_ZIP_RESPONSES,
)
def export_session(
    session_id: int,
    store: StoreDep,
    data_dir: DataDirDep,
    who: PrincipalDep,
    formats: FormatsQuery = "csv,parquet",
) -> StreamingResponse:
    """The session's recorded streams (CSV and/or Parquet with JSON sidecars), runs, trials,
    event log, questionnaires, EMG imports and calibration, in the layout of
    ``GET /api/v1/export-format``. A session still running is exported with what it has
    recorded so far (its ``_session.json`` says ``"status": "running"``)."""
    archive = build_export(store, data_dir, session_id=session_id, formats=formats)
    _log(store, who, "session", session_id, formats)
    return _stream(archive)


@router.get(
    "/studies/{study_id}/export",
    summary="Download a whole study as a ZIP archive",
    response_class=StreamingResponse,
    responses=_ZIP_RESPONSES,
)
def export_study(
    study_id: int,
    store: StoreDep,
    data_dir: DataDirDep,
    who: PrincipalDep,
    formats: FormatsQuery = "csv,parquet",
) -> StreamingResponse:
    """Every session of the study (as the session export has them), with each participant's
    questionnaires and EMG imports given outside any session."""
    archive = build_export(store, data_dir, study_id=study_id, formats=formats)
    _log(store, who, "study", study_id, formats)
    return _stream(archive)


@router.get("/export-format", response_model=ExportFormatOut, summary="The export archive's layout")
def export_format() -> dict[str, Any]:
    """Every file an export can hold (path pattern, what it holds, when it is there), the
    columns of every table, the keys of a stream's sidecar and the conventions (times, units,
    missing values): the README's *Exports* section, machine-readable."""
    return layout.describe()
