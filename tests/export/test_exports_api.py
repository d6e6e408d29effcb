"""The export API against the real app: a streamed ZIP for a session or a study, JSON errors
(not half an archive) for unknown ids and bad formats, and the layout description."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app import create_app
from backend.config import Settings
from backend.export import layout
from tests.authn import api_token
from tests.export.conftest import unzip
from tests.export.recordings import build_study


@dataclass
class Served:
    client: TestClient
    study_id: int
    session_id: int


@pytest.fixture
def served(tmp_path: Path) -> Iterator[Served]:
    fx = build_study(tmp_path)  # the app opens the same database (data_dir/vergence.sqlite3)
    fx.store.close()
    settings = Settings(data_dir=tmp_path, sim={"arm_model": "builtin"}, server={"enable_viser": False})
    with TestClient(create_app(settings, start_threads=False)) as client:
        # Analysts are who exports are for: an analyst's token (reads study data, changes nothing).
        client.headers["Authorization"] = f"Bearer {api_token(client.app.state.store, 'analyst')}"  # type: ignore[attr-defined]
        yield Served(client, fx.study_id, fx.session.id)


def test_a_session_downloads_as_a_streamed_zip(served: Served) -> None:
    sid = served.session_id
    with served.client.stream("GET", f"/api/v1/sessions/{sid}/export") as r:
        assert r.status_code == 200
        assert r.headers["content-type"] == "application/zip"
        name = f"vergence-study-{served.study_id}-ses-{sid}.zip"
        assert r.headers["content-disposition"] == f'attachment; filename="{name}"'
        assert "content-length" not in r.headers  # streamed, not built first
        chunks = list(r.iter_bytes())
    files = unzip(chunks)
    assert layout.session_file("P07", sid, "session", "json") in files
    assert layout.stream_file("P07", sid, "gaze_binocular", "csv") in files
    assert layout.stream_file("P07", sid, "gaze_binocular", "parquet") in files


def test_a_study_downloads_with_the_formats_asked_for(served: Served) -> None:
    r = served.client.get(f"/api/v1/studies/{served.study_id}/export", params={"formats": "parquet"})
    assert r.status_code == 200, r.text
    assert r.headers["content-disposition"] == f'attachment; filename="vergence-study-{served.study_id}.zip"'
    files = unzip([r.content])
    assert "participants.tsv" in files and layout.participant_file("Q-2", "sessions", "tsv") in files
    assert not any(n.endswith(".csv") for n in files)
    assert layout.stream_file("P07", served.session_id, "emg", "parquet") in files


@pytest.mark.parametrize("path", ["/api/v1/sessions/999/export", "/api/v1/studies/999/export"])
def test_unknown_ids_are_404_with_a_json_error(served: Served, path: str) -> None:
    r = served.client.get(path)
    assert r.status_code == 404
    assert r.headers["content-type"] == "application/json"
    assert "999 does not exist" in r.json()["detail"]


@pytest.mark.parametrize("formats", ["xlsx", "csv,feather", ""])
def test_bad_formats_are_422_with_a_sentence(served: Served, formats: str) -> None:
    r = served.client.get(f"/api/v1/sessions/{served.session_id}/export", params={"formats": formats})
    assert r.status_code == 422
    assert r.headers["content-type"] == "application/json"
    assert "comma-separated list of csv and parquet" in r.json()["detail"]


def test_the_export_format_describes_the_layout(served: Served) -> None:
    r = served.client.get("/api/v1/export-format")
    assert r.status_code == 200
    body = r.json()
    assert body == layout.describe()
    assert body["format_version"] == layout.FORMAT_VERSION and body["tree"] == layout.tree()
    assert {f["path"] for f in body["files"]} >= {"dataset_description.json", "participants.tsv"}


def test_the_routes_are_documented(served: Served) -> None:
    paths = served.client.get("/api/v1/openapi.json").json()["paths"]
    session = paths["/api/v1/sessions/{session_id}/export"]["get"]
    assert session["summary"] == "Download a session as a ZIP archive"
    assert "application/zip" in session["responses"]["200"]["content"]
    assert {"404", "422"} <= set(session["responses"])
    assert paths["/api/v1/studies/{study_id}/export"]["get"]["summary"]
    assert paths["/api/v1/export-format"]["get"]["summary"] == "The export archive's layout"


def test_an_export_needs_a_login(served: Served) -> None:
    del served.client.headers["Authorization"]
    r = served.client.get(f"/api/v1/sessions/{served.session_id}/export")
    assert r.status_code == 401 and r.headers["content-type"] == "application/json"


def test_every_export_is_logged_with_who_and_when(served: Served) -> None:
    store = served.client.app.state.store  # type: ignore[attr-defined]
    assert (
        served.client.get(
            f"/api/v1/sessions/{served.session_id}/export", params={"formats": "csv"}
        ).status_code
        == 200
    )
    assert served.client.get(f"/api/v1/studies/{served.study_id}/export").status_code == 200
    assert served.client.get("/api/v1/sessions/999/export").status_code == 404  # refused: not logged
    entries, total = store.accounts.export_log()
    assert total == 2
    newest, first = entries
    assert (first.username, first.what, first.object_id, first.formats, first.via) == (
        "test-analyst",
        "session",
        served.session_id,
        "csv",
        "token",
    )
    assert (newest.what, newest.object_id, newest.formats) == ("study", served.study_id, "csv,parquet")
    # The admin reads the log over the API; the analyst may not.
    assert served.client.get("/api/v1/exports/log").status_code == 403
