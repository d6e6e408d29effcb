"""EMG imports (paper 001, section III-D and Fig. 5): upload a CSV/EDF/BDF recording, have it
analysed (band-pass, RMS, MVC normalisation, global activity, per-run means) and stored; list
imports; plot the envelopes with the runs shaded; compare two runs over participants.

A file the readers refuse gives 422 with the reader's sentence and stores nothing."""

from __future__ import annotations

import datetime as dt
import io
import json
from typing import Annotated, Any

from fastapi import APIRouter, File, Form, Query, UploadFile
from fastapi.responses import Response
from pydantic import BaseModel

from backend.api.deps import StoreDep
from backend.errors import InputDataError
from backend.study import emg
from backend.study.store import EmgImportRecord, Store

router = APIRouter(tags=["emg"])

MAX_UPLOAD_BYTES = 256 * 1024 * 1024


class RunWindow(BaseModel):
    name: str
    start_s: float
    end_s: float


class EmgImportOut(BaseModel):
    id: int
    study_id: int
    participant_id: int
    created_at: dt.datetime
    source_name: str
    rate_hz: float
    muscles: list[str]
    n_samples: int
    mvc_source: str
    mvc: dict[str, float]
    runs: list[RunWindow]
    summary: dict[str, dict[str, float]]  # run -> muscle (and "global") -> mean normalised activity
    session_id: int | None

    @classmethod
    def of(cls, r: EmgImportRecord) -> EmgImportOut:
        return cls(
            id=r.id,
            study_id=r.study_id,
            participant_id=r.participant_id,
            created_at=r.created_at,
            source_name=r.source_name,
            rate_hz=r.rate_hz,
            muscles=r.muscles,
            n_samples=r.n_samples,
            mvc_source=r.mvc_source,
            mvc=r.mvc,
            runs=[RunWindow(name=n, start_s=a, end_s=b) for n, a, b in r.runs],
            summary=r.summary,
            session_id=r.session_id,
        )


class ComparisonOut(BaseModel):
    run_a: str
    run_b: str
    muscle: str
    test: str
    statistic: float | None
    p_value: float
    n: int
    mean_a: float
    mean_b: float
    mean_difference: float
    participant_ids: list[int]


def _study_id(store: Store, study_id: int | None) -> int:
    return store.default_study().id if study_id is None else store.get_study(study_id).id


def _mapping(text: str | None) -> dict[str, str] | None:
    if text is None or not text.strip():
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputDataError(
            f"the channel mapping is not valid JSON ({exc.msg} at character {exc.pos})"
        ) from None
    if not isinstance(value, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in value.items()
    ):
        raise InputDataError(
            'the channel mapping must be a JSON object muscle -> channel, e.g. {"deltoid": "EMG1"}'
        )
    return value


def _runs(text: str | None) -> list[emg.Run]:
    if text is None or not text.strip():
        return []
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputDataError(
            f"the run windows are not valid JSON ({exc.msg} at character {exc.pos})"
        ) from None
    out: list[emg.Run] = []
    hint = 'the run windows must be a JSON list of [name, start_s, end_s] or {"name", "start_s", "end_s"}'
    if not isinstance(value, list):
        raise InputDataError(hint)
    for item in value:
        try:
            if isinstance(item, dict):
                out.append((str(item["name"]), float(item["start_s"]), float(item["end_s"])))
            else:
                name, start, end = item
                out.append((str(name), float(start), float(end)))
        except (KeyError, TypeError, ValueError):
            raise InputDataError(f"{hint}; got {item!r}") from None
    return out


@router.post("/emg/imports", status_code=201)
async def add_import(
    store: StoreDep,
    file: Annotated[UploadFile, File(description="CSV (t_s + one column per channel), EDF, EDF+ or BDF")],
    participant_id: Annotated[int, Form()],
    study_id: Annotated[int | None, Form()] = None,
    mapping: Annotated[str | None, Form(description="JSON object muscle -> channel name")] = None,
    runs: Annotated[
        str | None, Form(description="JSON list of [name, start_s, end_s] (session clock)")
    ] = None,
    offset_s: Annotated[float | None, Form(description="session time = recording time + offset")] = None,
    sync_event: Annotated[str | None, Form(description="EDF+ annotation text of the sync event")] = None,
    sync_recording_s: Annotated[float | None, Form()] = None,
    sync_session_s: Annotated[float | None, Form()] = None,
    channels: Annotated[
        str | None, Form(description="comma-separated signals to read from an EDF/BDF")
    ] = None,
    session_id: Annotated[
        int | None, Form(description="the session it belongs to (default: the participant's running one)")
    ] = None,
    sync_session_event_id: Annotated[
        int | None,
        Form(
            description="a logged event of that session (e.g. kind 'sync') whose time is the sync's session time"
        ),
    ] = None,
    mvc_file: Annotated[
        UploadFile | None,
        File(
            description="a maximum voluntary contraction recording, same channels; default: the experiment maximum"
        ),
    ] = None,
) -> EmgImportOut:
    raw = await file.read(MAX_UPLOAD_BYTES + 1)
    if len(raw) > MAX_UPLOAD_BYTES:
        raise InputDataError(f"the EMG file is larger than {MAX_UPLOAD_BYTES // (1024 * 1024)} MiB")
    name = file.filename or "uploaded file"
    sid = _study_id(store, study_id)
    store.get_participant(participant_id)
    muscle_map = _mapping(mapping)
    windows = _runs(runs)
    if muscle_map is not None and channels is None:
        picked: list[str] | None = list(muscle_map.values())
    else:
        picked = None if not channels else [c.strip() for c in channels.split(",") if c.strip()]
    recording = emg.read_emg(raw, name=name, channels=picked)
    if sync_session_event_id is not None:
        if sync_session_s is not None:
            raise InputDataError("give the sync's session time or the session event, not both")
        if session_id is None:
            raise InputDataError("a sync event of a session needs that session: choose the session too")
        events = store.sessions.list_events(session_id, limit=500)
        hit = next((e for e in events.items if e.id == sync_session_event_id), None)
        if hit is None:
            raise InputDataError(
                f"session {session_id} has no event {sync_session_event_id}: pick one of its events"
            )
        sync_session_s = hit.t_s
    mvc_recording = None
    if mvc_file is not None and mvc_file.filename:
        mvc_raw = await mvc_file.read(MAX_UPLOAD_BYTES + 1)
        if len(mvc_raw) > MAX_UPLOAD_BYTES:
            raise InputDataError(f"the MVC file is larger than {MAX_UPLOAD_BYTES // (1024 * 1024)} MiB")
        mvc_recording = emg.read_emg(mvc_raw, name=mvc_file.filename, channels=picked)
    if offset_s is not None or sync_session_s is not None:
        recording = emg.align(
            recording,
            offset_s=offset_s,
            sync_event=sync_event,
            sync_recording_s=sync_recording_s,
            sync_session_s=sync_session_s,
        )
    analysis = emg.analyse(recording, mapping=muscle_map, runs=windows, mvc_recording=mvc_recording)
    record = store.add_emg_import(
        sid, participant_id, analysis, source_name=name, n_samples=recording.n_samples, session_id=session_id
    )
    return EmgImportOut.of(record)


@router.get("/emg/imports")
def list_imports(
    store: StoreDep, study_id: int | None = None, participant_id: int | None = None
) -> list[EmgImportOut]:
    return [EmgImportOut.of(r) for r in store.list_emg_imports(_study_id(store, study_id), participant_id)]


@router.get("/emg/imports/{import_id}")
def get_import(import_id: int, store: StoreDep) -> EmgImportOut:
    return EmgImportOut.of(store.emg_import(import_id))


@router.get("/emg/imports/{import_id}/plot.png")
def plot(import_id: int, store: StoreDep) -> Response:
    record = store.emg_import(import_id)
    t, series = store.emg_envelopes(import_id)
    return Response(content=_plot_png(record, t, series), media_type="image/png")


@router.get("/emg/compare")
def compare(
    store: StoreDep,
    run_a: Annotated[str, Query(description="e.g. the subroutine without the robot")],
    run_b: Annotated[str, Query(description="e.g. the subroutine with the robot")],
    study_id: int | None = None,
    muscle: str = emg.GLOBAL,
) -> ComparisonOut:
    """Paired comparison of run_b against run_a over participants (each participant's latest
    import holding both runs), as in Fig. 5."""
    latest: dict[int, EmgImportRecord] = {}
    for r in store.list_emg_imports(_study_id(store, study_id)):
        if run_a in r.summary and run_b in r.summary and muscle in r.summary[run_a]:
            latest[r.participant_id] = r
    if len(latest) < 2:
        raise InputDataError(
            f"comparing {run_a!r} with {run_b!r} needs EMG imports holding both runs from at least 2 "
            f"participants; found {len(latest)}"
        )
    ids = sorted(latest)
    a = [latest[p].summary[run_a][muscle] for p in ids]
    b = [latest[p].summary[run_b][muscle] for p in ids]
    res = emg.compare_runs(a, b)
    stat: float | None = res.statistic if abs(res.statistic) != float("inf") else None
    return ComparisonOut(
        run_a=run_a,
        run_b=run_b,
        muscle=muscle,
        test=res.test,
        statistic=stat,
        p_value=res.p_value,
        n=res.n,
        mean_a=res.mean_a,
        mean_b=res.mean_b,
        mean_difference=res.mean_difference,
        participant_ids=ids,
    )


def _plot_png(record: EmgImportRecord, t: Any, series: dict[str, Any]) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown"]
    for i, (name, start, end) in enumerate(record.runs):
        ax.axvspan(start, end, color=colours[i % len(colours)], alpha=0.12, label=f"run {name}")
    for m in record.muscles:
        ax.plot(t, series[m], linewidth=0.8, alpha=0.7, label=m)
    if emg.GLOBAL in series:
        ax.plot(t, series[emg.GLOBAL], color="black", linewidth=1.6, label="global activity")
    ax.set_xlabel("time (s, session clock)")
    ax.set_ylabel(f"RMS / MVC ({record.mvc_source})")
    ax.set_title(f"EMG {record.source_name}: normalised RMS envelopes")
    ax.legend(loc="upper right", fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
