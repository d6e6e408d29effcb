"""The Participants page in Chromium against the real app (issue 13): a code longer than the
limit is refused at the field, never cut short; a participant is archived and brought back,
leaving the pickers while archived and keeping their sessions."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.browser.conftest import ServedApp, api_request

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-participants"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def _codes(base: str, archived: str = "exclude") -> list[str]:
    return [p["code"] for p in api_request(base, f"/participants?archived={archived}")]


def test_a_long_code_is_refused_at_the_field(console: str, page: Any) -> None:
    page.goto(console + "/participants", wait_until="domcontentloaded")
    page.get_by_label("Code").fill("P" * 300)
    page.get_by_role("button", name="Create participant").click()
    err = page.locator("#code-error")
    err.wait_for(state="visible")
    assert "at most 32 characters" in err.inner_text() and "300" in err.inner_text(), err.inner_text()
    assert page.get_by_label("Code").input_value() == "P" * 300  # what was typed stays, to shorten
    assert page.get_by_label("Code").get_attribute("aria-invalid") == "true"
    assert _codes(console, "include") == [], "nothing may be stored, not even a shortened code"
    assert page.js_errors == [], page.js_errors


def test_archive_and_unarchive_a_participant(console: str, page: Any) -> None:
    pid = api_request(console, "/participants", {"code": "AR1"})["id"]
    api_request(console, "/participants", {"code": "AR2"})
    study = api_request(console, "/studies", {"name": "Archive flow"})["id"]
    session = api_request(console, "/sessions", {"participant_id": pid, "study_id": study, "record": False})
    api_request(console, f"/sessions/{session['id']}/end", {})

    page.goto(console + "/participants", wait_until="domcontentloaded")
    row = page.locator('#participants tr[data-participant="AR1"]')
    row.get_by_role("button", name="Archive AR1").click()
    dialog = row.get_by_role("alertdialog", name="Archive AR1?")
    assert "Nothing is deleted" in dialog.inner_text()
    row.get_by_role("button", name="Yes, archive AR1").click()
    page.locator("#list-ok", has_text="AR1 is archived").wait_for()
    assert page.locator('#participants tr[data-participant="AR1"]').count() == 0  # off the default list
    assert _codes(console) == ["AR2"] and _codes(console, "only") == ["AR1"]

    # Shown with the filter, saying when and by whom; no Calibrate or Live control for them.
    page.get_by_label("Show archived participants").check()
    row = page.locator('#participants tr[data-participant="AR1"]')
    row.wait_for()
    assert "Archived" in row.inner_text() and "by test-admin" in row.inner_text(), row.inner_text()
    assert row.get_by_role("link", name="Calibrate").count() == 0
    assert row.get_by_role("link", name="Live control").count() == 0

    # The pickers leave them out; the sessions page still lists their session.
    page.goto(console + "/calibration", wait_until="domcontentloaded")
    page.wait_for_function("() => document.querySelectorAll('#participant option').length > 1")
    options = page.locator("#participant option").all_inner_texts()
    assert not any("AR1" in o for o in options) and any("AR2" in o for o in options), options
    page.goto(f"{console}/sessions?study_id={study}", wait_until="domcontentloaded")
    page.locator(f'#sessions-table tr[data-session-id="{session["id"]}"]').wait_for()
    start_options = page.locator("#start-participant option").all_inner_texts()
    assert not any("AR1" in o for o in start_options), start_options
    assert "AR1 (archived)" in page.locator("#filter-participant option").all_inner_texts()

    # Back in use.
    page.goto(console + "/participants", wait_until="domcontentloaded")
    page.get_by_label("Show archived participants").check()
    page.locator('#participants tr[data-participant="AR1"]').get_by_role("button", name="Un-archive AR1").click()
    page.locator("#list-ok", has_text="AR1 is back in use").wait_for()
    assert _codes(console) == ["AR1", "AR2"]
    trail = api_request(console, f"/audit?object_type=participant&object_id={pid}")["items"]
    assert [(e["action"], e["username"]) for e in trail] == [
        ("participant.unarchive", "test-admin"),
        ("participant.archive", "test-admin"),
    ]
    assert page.js_errors == [], page.js_errors
