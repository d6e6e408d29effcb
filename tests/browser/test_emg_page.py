"""The EMG page in Chromium, against the real app.

A clinician uploads a 2 kHz three-channel CSV with two run windows: the upload shows progress,
the import appears in the participant's table with its per-run activity and its plot loads. A
file with a non-numeric cell is refused with the reader's sentence (with the line number) and
the list does not grow. With a second participant's import (through the API) the two runs are
compared and the page says which had the lower activity.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.browser import flow
from tests.browser.conftest import SERVED, ServedApp, api_request

pytestmark = [pytest.mark.browser, pytest.mark.slow]

FS = 2000.0


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-emg"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    with ServedApp(create_app(settings, start_threads=False)) as served:
        yield served.url


def _csv(quiet_gain: float, seed: int) -> str:
    """6 s at 2 kHz, three channels, louder in the first 3 s than in the last 3 s."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(6 * FS)) / FS
    gain = np.where(t < 3.0, 1.0, quiet_gain)
    sig = [k * gain * np.sin(2 * np.pi * 80 * t + rng.uniform(0, 6)) for k in (1.0, 2.0, 0.5)]
    lines = ["t_s,EMG1,EMG2,EMG3"] + [
        f"{t[i]:.4f},{sig[0][i]:.4f},{sig[1][i]:.4f},{sig[2][i]:.4f}" for i in range(len(t))
    ]
    return "\n".join(lines) + "\n"


def _post_import(base: str, pid: int, text: str) -> None:
    import httpx

    r = httpx.post(
        f"{base}/api/v1/emg/imports",
        headers={"Authorization": f"Bearer {SERVED[base].token}"},
        files={"file": ("other.csv", text.encode())},
        data={
            "participant_id": str(pid),
            "mapping": json.dumps({"deltoid": "EMG1", "biceps brachii": "EMG2", "triceps brachii": "EMG3"}),
            "runs": json.dumps([["sub1", 0, 3], ["sub2", 3, 6]]),
        },
        timeout=60,
    )
    assert r.status_code == 201, r.text


def test_upload_list_plot_refusal_and_comparison(console: str, page: Any, tmp_path: Path) -> None:
    outside = flow.block_internet(page.context)
    pid = api_request(console, "/participants", {"code": "M01"})["id"]
    good = tmp_path / "m01_emg.csv"
    good.write_text(_csv(0.4, seed=1))

    page.goto(console + "/emg", wait_until="domcontentloaded")
    assert page.locator('nav a[aria-current="page"]').inner_text().strip() == "EMG"
    page.get_by_label("Participant", exact=True).select_option(label="M01 (not calibrated)")
    page.locator("#imports-table tbody", has_text="No EMG imports").wait_for()

    page.get_by_label("EMG file").set_input_files(str(good))
    # The channels come from the CSV's header, one per muscle in order.
    page.wait_for_function(
        "() => document.querySelector('#file-info').textContent.includes('EMG1, EMG2, EMG3')"
    )
    assert page.get_by_label("Deltoid").input_value() == "EMG1"
    assert page.get_by_label("Biceps brachii").input_value() == "EMG2"
    assert page.get_by_label("Triceps brachii").input_value() == "EMG3"
    page.get_by_label("Run 1 name").fill("sub1")
    page.get_by_label("Run 1 start (s)").fill("0")
    page.get_by_label("Run 1 end (s)").fill("3")
    page.get_by_role("button", name="Add run window").click()
    page.get_by_label("Run 2 name").fill("sub2")
    page.get_by_label("Run 2 start (s)").fill("3")
    page.get_by_label("Run 2 end (s)").fill("6")
    page.get_by_role("button", name="Upload and analyse").click()
    page.locator("#upload-error .notice-ok").wait_for(timeout=30_000)
    assert page.locator("#upload-progress").get_attribute("aria-valuenow") == "100"

    rows = page.locator("#imports-table tbody tr[data-import-id]")
    assert rows.count() == 1
    row = rows.first.inner_text()
    assert "m01_emg.csv" in row and "2000 Hz" in row and "experiment maximum" in row
    assert "sub1:" in row and "sub2:" in row
    stored = api_request(console, f"/emg/imports?participant_id={pid}")
    assert len(stored) == 1
    s = stored[0]["summary"]
    assert s["sub2"]["global"] < s["sub1"]["global"]
    page.wait_for_function(
        "() => { const i = document.querySelector('#emg-plot'); return i.complete && i.naturalWidth > 0; }",
        timeout=30_000,
    )
    assert "experiment's maximum" in page.locator("#plot-caption").inner_text()

    # A broken file: the reader's sentence with the line number, nothing stored.
    lines = _csv(0.4, seed=2).splitlines()
    lines[7] = lines[7].replace(lines[7].split(",")[1], "oops", 1)
    bad = tmp_path / "broken.csv"
    bad.write_text("\n".join(lines) + "\n")
    page.get_by_label("EMG file").set_input_files(str(bad))
    page.get_by_role("button", name="Upload and analyse").click()
    err = page.locator("#upload-error .notice-error")
    err.wait_for(timeout=30_000)
    text = err.inner_text()
    assert "nothing was stored" in text and "line 8" in text and "'oops' is not a number" in text, text
    assert page.locator("#imports-table tbody tr[data-import-id]").count() == 1
    assert len(api_request(console, f"/emg/imports?participant_id={pid}")) == 1
    flow.shot(page, tmp_path, "emg_refused", top=False)

    # A second participant (through the API), then the comparison of sub2 against sub1.
    other = api_request(console, "/participants", {"code": "M02"})["id"]
    _post_import(console, other, _csv(0.5, seed=3))
    page.reload(wait_until="domcontentloaded")
    page.get_by_label("Participant", exact=True).select_option(label="M01 (not calibrated)")
    page.locator("#imports-table tbody tr[data-import-id]").wait_for()
    page.get_by_label("Run A").select_option("sub1")
    page.get_by_label("Run B").select_option("sub2")
    page.get_by_role("button", name="Compare").click()
    sentence = page.locator("#compare-sentence")
    sentence.wait_for()
    said = sentence.inner_text()
    assert "Global activity was lower in “sub2” than in “sub1”" in said and "n = 2" in said, said
    assert page.locator("#c-n").inner_text() == "2"
    page.wait_for_function(
        "() => { const i = document.querySelector('#emg-plot'); return i.complete && i.naturalWidth > 0; }"
    )
    # Aligned to a sync event logged in the participant's session, normalised to an MVC recording.
    session = api_request(console, "/sessions", {"participant_id": pid, "record": False})
    sync = api_request(console, f"/sessions/{session['id']}/events", {"kind": "sync", "detail": {}})
    mvc = tmp_path / "m01_mvc.csv"
    mvc.write_text(_csv(1.0, seed=4))
    page.reload(wait_until="domcontentloaded")
    page.get_by_label("Participant", exact=True).select_option(label="M01 (not calibrated)")
    page.get_by_label("EMG file").set_input_files(str(good))
    page.wait_for_function("() => document.querySelector('#file-info').textContent.includes('EMG1')")
    page.get_by_label("MVC recording").set_input_files(str(mvc))
    page.get_by_label("Session", exact=False).first.select_option(str(session["id"]))
    page.get_by_label("Sync event of the session").select_option(str(sync["id"]))
    assert page.locator("#offset-field").is_hidden()
    page.get_by_label("The sync in the file").fill("0")
    page.get_by_label("Run 1 name").fill("sub1")
    page.get_by_label("Run 1 start (s)").fill(str(sync["t_s"]))
    page.get_by_label("Run 1 end (s)").fill(str(sync["t_s"] + 3))
    page.get_by_role("button", name="Upload and analyse").click()
    page.locator("#upload-error .notice-ok").wait_for(timeout=30_000)
    newest = max(api_request(console, f"/emg/imports?participant_id={pid}"), key=lambda r: r["id"])
    assert (newest["session_id"], newest["mvc_source"]) == (session["id"], "mvc recording")
    assert newest["runs"][0]["start_s"] == sync["t_s"]

    shot = flow.shot(page, tmp_path, "emg_page")
    print(f"screenshots: {shot.parent}")
    assert outside == [], f"the page tried to reach the internet: {outside}"
    assert page.js_errors == [], page.js_errors
