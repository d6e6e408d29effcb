"""The whole study flow in Chromium against the real app, every login through the login page.

An admin logs in and makes a clinician's and an analyst's account on the Accounts page, then
logs out. The clinician logs in, makes a participant, a study and a session (recording its
streams) on the Sessions page, and a one-time questionnaire link. The participant, in a
browser of their own (a tablet), opens the link, answers the six NASA-TLX scales and the 15
comparisons and submits; the link then refuses to open again. The clinician sees the
questionnaire in the session, imports an EMG CSV on the EMG page, ends the session and
downloads its export, which holds the session's JSON, the questionnaire row and the EMG
import. The analyst sees the Start session button disabled with the reason, and the server
refuses them with 403. No page tries to reach the internet or throws a JavaScript error;
the pages fit a 1024×768 tablet.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.browser import flow
from tests.browser.conftest import ServedApp, api_request

pytestmark = [pytest.mark.browser, pytest.mark.slow]

ADMIN = ("lead", "the lead admin's long password")
CLINICIAN = ("clin", "a clinician's long password")
ANALYST = ("ana", "an analyst's long password")
RATINGS = {"mental": 65, "physical": 15, "temporal": 40, "performance": 25, "effort": 55, "frustration": 10}
SCALE_TITLES = ["Mental Demand", "Physical Demand", "Temporal Demand", "Performance", "Effort", "Frustration"]
TABLET = {"width": 1024, "height": 768}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServedApp]:
    from fastapi import Depends

    from backend.api.security import authorize
    from backend.app import create_app
    from backend.config import Settings

    settings = Settings(
        data_dir=tmp_path_factory.mktemp("vergence-flow"),
        sim={"arm_model": "builtin"},
        server={"host": "127.0.0.1", "enable_viser": False},
    )
    app = create_app(settings, start_threads=False)
    if not any(getattr(r, "path", "") == "/api/v1/sessions/{session_id}/export" for r in app.routes):
        # The export API, until backend/app.py mounts it.
        from backend.api import exports

        app.include_router(exports.router, prefix="/api/v1", dependencies=[Depends(authorize)])
    with ServedApp(app) as s:
        app.state.store.accounts.create_user(ADMIN[0], ADMIN[1], "admin")
        yield s


class Browser:
    """A fresh browser (no login) with its JavaScript errors and outside requests recorded."""

    def __init__(self, browser: Any, viewport: dict[str, int]) -> None:
        self.context = browser.new_context(viewport=viewport, accept_downloads=True)
        self.outside = flow.block_internet(self.context)
        self.js_errors: list[str] = []
        self.page = self.new_page()

    def new_page(self) -> Any:
        pg = self.context.new_page()
        pg.set_default_timeout(30_000)
        pg.on("pageerror", lambda e: self.js_errors.append(f"{pg.url}: {e}"))
        return pg

    def check(self) -> None:
        assert self.js_errors == [], self.js_errors
        assert self.outside == [], f"pages tried to reach the internet: {self.outside}"

    def close(self) -> None:
        self.context.close()


def _login(page: Any, base: str, who: tuple[str, str], path: str) -> None:
    """Open ``path`` logged out: the login page comes, then ``path`` again."""
    page.goto(base + path, wait_until="domcontentloaded")
    page.wait_for_url(re.compile(r".*/login\?next="))
    page.get_by_label("Username").fill(who[0])
    page.get_by_label("Password").fill(who[1])
    page.get_by_role("button", name="Log in").click()
    page.wait_for_url(re.compile(re.escape(base + path) + r"$"))
    page.locator("#who", has_text=who[0]).wait_for()


def _fits(page: Any) -> None:
    """Nothing wider than the window (the top bar wraps on a tablet instead)."""
    over = page.evaluate("() => document.documentElement.scrollWidth - window.innerWidth")
    assert over <= 0, f"the page is {over}px wider than the window"


def _emg_csv() -> str:
    """4 s at 2 kHz, three channels, louder in the first 2 s."""
    fs = 2000.0
    rng = np.random.default_rng(7)
    t = np.arange(int(4 * fs)) / fs
    gain = np.where(t < 2.0, 1.0, 0.4)
    sig = [k * gain * np.sin(2 * np.pi * 80 * t + rng.uniform(0, 6)) for k in (1.0, 2.0, 0.5)]
    rows = [f"{t[i]:.4f},{sig[0][i]:.4f},{sig[1][i]:.4f},{sig[2][i]:.4f}" for i in range(len(t))]
    return "t_s,EMG1,EMG2,EMG3\n" + "\n".join(rows) + "\n"


def _admin_makes_accounts(browser: Any, base: str, shots: Path) -> None:
    admin = Browser(browser, {"width": 1440, "height": 1000})
    pg = admin.page
    _login(pg, base, ADMIN, "/accounts")
    assert pg.locator('nav a[aria-current="page"]').inner_text().strip() == "Accounts"
    pg.locator("#admin-users").wait_for()
    pg.locator('#users-table tr[data-user="lead"]').wait_for()
    for (name, password), role in ((CLINICIAN, "clinician"), (ANALYST, "analyst")):
        pg.get_by_label("Username").fill(name)
        pg.get_by_label("Role", exact=True).select_option(role)
        pg.get_by_label("Initial password").fill(password)
        pg.get_by_role("button", name="Create account").click()
        pg.locator(f'#users-table tr[data-user="{name}"]').wait_for()
        assert pg.get_by_label(f"Role of {name}", exact=True).input_value() == role
    assert "made" in pg.locator("#users-msg").inner_text()
    # A short password is refused before it is sent, saying what is needed.
    pg.get_by_label("Username").fill("shorty")
    pg.get_by_label("Initial password").fill("short")
    pg.get_by_role("button", name="Create account").click()
    assert "at least 10 characters" in pg.locator("#users-msg .notice-error").inner_text()
    pg.locator("#admin-log").wait_for()
    flow.shot(pg, shots, "flow01_admin_accounts")
    pg.set_viewport_size(TABLET)
    pg.reload(wait_until="domcontentloaded")
    pg.locator('#users-table tr[data-user="ana"]').wait_for()
    _fits(pg)
    flow.shot(pg, shots, "flow01b_admin_accounts_1024")
    pg.get_by_role("button", name="Log out").click()
    pg.wait_for_url(re.compile(r".*/login"))
    admin.check()
    admin.close()


def _tlx_through_link(browser: Any, link: str, shots: Path) -> None:
    """The participant, on a tablet: six scales, 15 comparisons, review, submit."""
    tablet = Browser(browser, TABLET)
    pg = tablet.page
    pg.goto(link, wait_until="domcontentloaded")
    pg.wait_for_url(re.compile(r".*/tlx\?participant_id=\d+&study_id=\d+&pairs=1"))
    title = pg.locator("#tlx-title")
    for name, (key, value) in zip(SCALE_TITLES, RATINGS.items(), strict=True):
        title.filter(has_text=name).wait_for()
        pg.locator(f'.tlx-tick[data-value="{value}"]').click()
        if key == "mental":
            flow.shot(pg, shots, "flow05_participant_tlx_scale")
        pg.locator("#tlx-next").click()
    for i in range(15):
        pg.locator(".tlx-question", has_text=f"Comparison {i + 1} of 15").wait_for()
        pg.locator(".tlx-choice").nth(i % 2).click()
    pg.locator(".tlx-title", has_text="Check your answers").wait_for()
    for key, value in RATINGS.items():
        assert pg.locator(f'.tlx-review tr[data-key="{key}"] td.num').inner_text() == str(value)
    pg.locator("#tlx-next", has_text="Submit").click()
    pg.locator("#tlx-thanks").wait_for()
    flow.shot(pg, shots, "flow06_participant_thanks")
    # The link works once: opened again, it says so and what to do.
    again = tablet.new_page()
    again.goto(link, wait_until="domcontentloaded")
    again.locator("#msg-title", has_text="This link cannot be opened").wait_for()
    text = again.locator("main").inner_text()
    assert "already been used" in text and "ask the study team for a new one" in text, text
    flow.shot(again, shots, "flow07_link_used")
    tablet.check()
    tablet.close()


def _analyst_cannot_start(browser: Any, base: str, study_id: int, pid: int, shots: Path) -> None:
    analyst = Browser(browser, TABLET)
    pg = analyst.page
    _login(pg, base, ANALYST, "/sessions")
    pg.locator("#start-readonly").wait_for()
    start = pg.get_by_role("button", name="Start session")
    assert start.is_disabled()
    reason = pg.locator("#start-readonly").inner_text()
    assert "analyst" in reason and "clinician or admin" in reason, reason
    assert start.get_attribute("aria-describedby") == "start-readonly"
    assert pg.get_by_role("button", name="Create study").is_disabled()
    # The analyst still downloads: the export link is live.
    assert (
        pg.get_by_role("link", name="Download study export")
        .get_attribute("href")
        .startswith("/api/v1/studies/")
    )
    status, detail = pg.evaluate(
        """async ([pid, sid]) => {
          const m = document.cookie.match(/(?:^|;\\s*)vergence_csrf=([^;]+)/);
          const r = await fetch('/api/v1/sessions', {method: 'POST', headers: {'Content-Type': 'application/json',
            'X-CSRF-Token': decodeURIComponent(m[1])}, body: JSON.stringify({participant_id: pid, study_id: sid})});
          return [r.status, (await r.json()).detail];
        }""",
        [pid, study_id],
    )
    assert status == 403 and "analyst" in detail, (status, detail)
    _fits(pg)
    flow.shot(pg, shots, "flow12_analyst_read_only_1024")
    analyst.check()
    analyst.close()


def test_clinician_study_flow_tlx_link_emg_export(
    served: ServedApp, browser: Any, artifacts: Path, tmp_path: Path
) -> None:
    base = served.url
    shots = artifacts
    _admin_makes_accounts(browser, base, shots)

    # The clinician logs in on the login page, makes a participant, a study and a session.
    clin = Browser(browser, {"width": 1440, "height": 1000})
    pg = clin.page
    pg.goto(base + "/login", wait_until="domcontentloaded")
    pg.get_by_label("Username").fill(CLINICIAN[0])
    pg.get_by_label("Password").fill("a wrong password")
    pg.get_by_role("button", name="Log in").click()
    error = pg.locator("#login-error .notice-error")
    error.wait_for()
    assert "wrong username or password" in error.inner_text().lower()
    pg.get_by_label("Password").fill(CLINICIAN[1])
    pg.get_by_role("button", name="Log in").click()
    pg.wait_for_url(base + "/")
    assert pg.locator("#who").inner_text() == "clin"

    pg.goto(base + "/participants", wait_until="domcontentloaded")
    pg.get_by_label("Code").fill("F01")
    pg.get_by_role("button", name="Create participant").click()
    pg.locator('#participants tr[data-participant="F01"]').wait_for()
    pid = next(p["id"] for p in api_request(base, "/participants") if p["code"] == "F01")

    pg.get_by_role("link", name="Sessions").click()
    pg.wait_for_url(base + "/sessions")
    assert pg.locator('nav a[aria-current="page"]').inner_text().strip() == "Sessions"
    pg.locator("#sessions-table tbody", has_text="No sessions").wait_for()
    pg.get_by_role("button", name="Create study").click()  # no name yet: says what to type
    assert "Type a name" in pg.locator("#study-error .notice-error").inner_text()
    pg.get_by_label("New study name").fill("Flow study")
    pg.get_by_role("button", name="Create study").click()
    pg.locator("#study-error .notice-ok", has_text="Flow study").wait_for()
    study_id = next(s["id"] for s in api_request(base, "/studies") if s["name"] == "Flow study")
    assert pg.get_by_label("Study", exact=True).input_value() == str(study_id)

    pg.get_by_label("Participant for the new session").select_option(label="F01")
    pg.get_by_label("Session notes").fill("Flow test; seated 60 cm from the board.")
    assert pg.get_by_label("Record device streams").is_checked()
    box = pg.get_by_role("button", name="Start session").bounding_box()
    assert box is not None and box["height"] >= 44, box
    flow.shot(pg, shots, "flow02_sessions_empty")
    pg.get_by_role("button", name="Start session").click()
    pg.locator("#start-error .notice-ok", has_text="started").wait_for()
    pg.locator("#detail").wait_for()
    session = api_request(base, f"/sessions?study_id={study_id}")["items"][0]
    sid = session["id"]
    assert session["status"] == "running" and session["recorded"] and session["operator"] == "clin"
    assert pg.locator("#detail-title").inner_text() == f"Session {sid} · F01"
    row = pg.locator(f'#sessions-table tr[data-session-id="{sid}"]')
    assert "Running" in row.inner_text() and "clin" in row.inner_text()
    pg.locator("#recording-table tbody tr[data-stream]").first.wait_for()

    # A note in the event log, stamped with the session time.
    pg.get_by_label("Note for the event log").fill("participant ready")
    pg.get_by_role("button", name="Log note").click()
    pg.locator("#events li", has_text="participant ready").wait_for()

    # The questionnaire link: weighted TLX, 30 minutes.
    pg.get_by_label("Weighted TLX").check()
    pg.get_by_label("Valid for (minutes)").fill("30")
    pg.get_by_role("button", name="Make questionnaire link").click()
    field = pg.get_by_label("Questionnaire link", exact=True)
    field.wait_for()
    link = field.input_value()
    assert re.fullmatch(re.escape(base) + r"/p/\S+", link), link
    assert field.get_attribute("readonly") is not None
    when = pg.locator("#link-when").inner_text()
    assert "Works once, until" in when and "cannot be opened a second time" in when, when
    pg.get_by_role("button", name="Copy").click()
    pg.get_by_role("button", name=re.compile("Copied|Ctrl\\+C")).wait_for()
    flow.shot(pg, shots, "flow03_session_running_link", top=False)
    flow.shot(pg, shots, "flow04_session_page")

    _tlx_through_link(browser, link, shots)

    # Back at the console: the questionnaire is in the session (Refresh, or the page's polling).
    pg.get_by_role("button", name="Refresh").click()
    tlx_row = pg.locator("#tlx-table tbody tr[data-tlx-id]")
    tlx_row.wait_for(timeout=15_000)
    stored = api_request(base, f"/tlx/responses?study_id={study_id}&participant_id={pid}")
    assert len(stored) == 1 and stored[0]["ratings"] == RATINGS and stored[0]["weighted"] is not None
    assert stored[0].get("session_id", sid) == sid
    cells = tlx_row.inner_text()
    assert f"{stored[0]['raw']:.1f}" in cells and f"{stored[0]['weighted']:.1f}" in cells, cells
    assert "Used: answered at" in pg.locator("#link-when").inner_text()
    flow.shot(pg, shots, "flow08_session_with_tlx", top=False)

    # The EMG import, on the EMG page for this participant and study (the running session's).
    emg_file = tmp_path / "f01_emg.csv"
    emg_file.write_text(_emg_csv())
    pg.goto(f"{base}/emg?participant_id={pid}", wait_until="domcontentloaded")
    pg.get_by_label("Study", exact=True).select_option(label="Flow study")
    pg.get_by_label("Participant", exact=True).select_option(label="F01 (not calibrated)")
    pg.get_by_label("EMG file").set_input_files(str(emg_file))
    pg.wait_for_function(
        "() => document.querySelector('#file-info').textContent.includes('EMG1, EMG2, EMG3')"
    )
    pg.get_by_label("Run 1 name").fill("rest")
    pg.get_by_label("Run 1 start (s)").fill("0")
    pg.get_by_label("Run 1 end (s)").fill("2")
    pg.get_by_role("button", name="Upload and analyse").click()
    pg.locator("#upload-error .notice-ok").wait_for(timeout=60_000)
    imports = api_request(base, f"/emg/imports?study_id={study_id}&participant_id={pid}")
    assert len(imports) == 1 and imports[0].get("session_id", sid) == sid
    import_id = imports[0]["id"]
    flow.shot(pg, shots, "flow09_emg_import")

    # The session again (its own address), with the import; then it is ended.
    pg.goto(f"{base}/sessions?session_id={sid}", wait_until="domcontentloaded")
    pg.locator("#emg-table tbody tr[data-emg-id]", has_text="f01_emg.csv").wait_for()
    assert pg.locator("#tlx-table tbody tr[data-tlx-id]").count() == 1
    pg.get_by_role("button", name="End session…").click()
    confirm = pg.locator("#end-confirm")
    assert f"End session {sid} of F01 now?" in confirm.inner_text()
    pg.get_by_role("button", name="Keep it running").click()
    assert confirm.is_hidden()
    assert api_request(base, f"/sessions/{sid}")["status"] == "running"
    pg.get_by_role("button", name="End session…").click()
    pg.get_by_role("button", name="Yes, end the session").click()
    pg.locator("#detail-error .notice-ok", has_text="ended").wait_for()
    assert "Ended" in pg.locator("#detail-status").inner_text()
    assert api_request(base, f"/sessions/{sid}")["status"] == "ended"
    assert pg.get_by_role("button", name="End session…").is_hidden()
    assert pg.get_by_label("Note for the event log").is_hidden()

    # The session's export, downloaded by the browser, CSV + Parquet.
    pg.get_by_label("Session export formats").select_option(label="CSV + Parquet")
    download_link = pg.get_by_role("link", name="Download session export")
    assert download_link.get_attribute("download") is not None
    with pg.expect_download(timeout=60_000) as info:
        download_link.click()
    pg.locator("#session-export-status", has_text="Download finished").wait_for()
    download = info.value
    assert download.failure() is None, download.failure()
    assert download.suggested_filename == f"vergence-study-{study_id}-ses-{sid}.zip"
    archive = tmp_path / download.suggested_filename
    download.save_as(str(archive))
    flow.shot(pg, shots, "flow10_session_ended_export", top=False)

    root = f"vergence-study-{study_id}-ses-{sid}/"
    ses = f"{root}sub-F01/ses-{sid}/sub-F01_ses-{sid}"
    with zipfile.ZipFile(archive) as z:
        names = set(z.namelist())
        assert all(n.startswith(root) for n in names), sorted(names)[:5]
        meta = json.loads(z.read(f"{ses}_session.json"))
        tlx_rows = list(csv.DictReader(io.StringIO(z.read(f"{ses}_tlx.tsv").decode()), delimiter="\t"))
        emg_dir = f"{root}sub-F01/ses-{sid}/emg/sub-F01_ses-{sid}_acq-import{import_id}_desc-envelope_emg"
        assert {f"{emg_dir}.csv", f"{emg_dir}.parquet", f"{emg_dir}.json"} <= names, sorted(names)
        envelope = z.read(f"{emg_dir}.csv").decode().splitlines()
        events = z.read(f"{ses}_events.tsv").decode()
    assert meta["status"] == "ended" and meta["operator"] == "clin", meta
    assert len(tlx_rows) == 1, tlx_rows
    assert {k: int(tlx_rows[0][k]) for k in RATINGS} == RATINGS
    assert float(tlx_rows[0]["raw"]) == pytest.approx(stored[0]["raw"])
    assert tlx_rows[0]["session_id"] == str(sid)
    assert next(csv.reader([envelope[0]]))[0] == "t_s" and len(envelope) > 100
    assert "participant ready" in events

    # The study export link carries the chosen formats.
    pg.get_by_label("Study export formats").select_option(label="Parquet only")
    href = pg.get_by_role("link", name="Download study export").get_attribute("href")
    assert href == f"/api/v1/studies/{study_id}/export?formats=parquet", href

    # On a 1024×768 tablet: nothing wider than the screen, the session still readable.
    pg.set_viewport_size(TABLET)
    pg.goto(f"{base}/sessions?session_id={sid}", wait_until="domcontentloaded")
    pg.locator("#tlx-table tbody tr[data-tlx-id]").wait_for()
    _fits(pg)
    flow.shot(pg, shots, "flow11_sessions_1024")
    clin.check()

    _analyst_cannot_start(browser, base, study_id, pid, shots)
    clin.close()
    print(f"screenshots: {shots}")


def test_accounts_page_tokens_password_admin_actions_and_session_paging(
    served: ServedApp, browser: Any, artifacts: Path
) -> None:
    import urllib.error
    import urllib.request

    from tests.authn import browser_login

    base = served.url
    store = served.app.state.store
    store.accounts.create_user("tok", "the token user's password", "clinician")

    def call(token: str) -> int:
        req = urllib.request.Request(f"{base}/api/v1/sessions", headers={"Authorization": f"Bearer {token}"})
        try:
            with urllib.request.urlopen(req, timeout=10) as resp:
                return int(resp.status)
        except urllib.error.HTTPError as exc:
            return int(exc.code)

    # A clinician: their own password and tokens; no admin parts.
    user = Browser(browser, TABLET)
    pg = user.page
    _login(pg, base, ("tok", "the token user's password"), "/accounts")
    pg.locator("#tokens-table tbody", has_text="No API tokens yet").wait_for()
    assert pg.locator("#admin-users").is_hidden() and pg.locator("#admin-log").is_hidden()
    pg.get_by_role("button", name="Make API token").click()
    assert "Give the token a name" in pg.locator("#tok-msg .notice-error").inner_text()
    pg.get_by_label("Token name").fill("R analysis")
    pg.get_by_role("button", name="Make API token").click()
    secret_field = pg.get_by_label("Your new API token")
    secret_field.wait_for()
    secret = secret_field.input_value()
    assert secret.startswith("vgt_"), secret
    example = pg.locator("#tok-example").inner_text()
    assert example == f'curl -H "Authorization: Bearer {secret}" {base}/api/v1/sessions', example
    assert call(secret) == 200
    pg.locator("#tokens-table tr[data-token-id]", has_text="R analysis").wait_for()
    _fits(pg)
    flow.shot(pg, artifacts, "flow13_accounts_token_1024")
    pg.get_by_role("button", name="Revoke token R analysis").click()
    pg.get_by_role("button", name="Yes, revoke").click()
    pg.locator("#tokens-table .badge", has_text="revoked").wait_for()
    assert call(secret) == 401
    assert secret_field.is_hidden()  # the revoked secret is off the page

    # The password: a wrong current one and two different new ones are refused, saying why.
    pg.get_by_label("Current password").fill("not my password")
    pg.get_by_label(re.compile(r"^New password —")).fill("a brand new password")
    pg.get_by_label("New password again").fill("a brand new password")
    pg.get_by_role("button", name="Change password").click()
    assert "current password is wrong" in pg.locator("#pw-msg .notice-error").inner_text()
    pg.get_by_label("Current password").fill("the token user's password")
    pg.get_by_label("New password again").fill("a different new password")
    pg.get_by_role("button", name="Change password").click()
    assert "differ" in pg.locator("#pw-msg .notice-error").inner_text()
    pg.get_by_label("New password again").fill("a brand new password")
    pg.get_by_role("button", name="Change password").click()
    pg.locator("#pw-msg .notice-ok", has_text="Password changed").wait_for()
    assert "other logins" in pg.locator("#pw-msg").inner_text()  # this login stays, the others end
    flow.shot(pg, artifacts, "flow14_password_changed_1024")
    user.check()
    user.close()
    assert store.accounts.verify_password("tok", "a brand new password") is not None

    # The admin: role, disable and enable, reset password; the export log is there.
    admin = Browser(browser, {"width": 1440, "height": 1000})
    browser_login(admin.context, base, store, "admin")
    pg = admin.page
    pg.goto(base + "/accounts", wait_until="domcontentloaded")
    row = pg.locator('#users-table tr[data-user="tok"]')
    row.wait_for()
    pg.get_by_label("Role of tok", exact=True).select_option("analyst")
    pg.get_by_role("button", name="Change role of tok").click()
    pg.locator("#users-msg .notice-ok", has_text="tok is now analyst").wait_for()
    pg.get_by_role("button", name="Disable tok").click()
    pg.locator("#users-msg .notice-ok", has_text="disabled").wait_for()
    assert "disabled" in pg.locator('#users-table tr[data-user="tok"]').inner_text()
    assert store.accounts.verify_password("tok", "a brand new password") is None
    pg.get_by_role("button", name="Enable tok").click()
    pg.locator("#users-msg .notice-ok", has_text="can log in again").wait_for()
    pg.get_by_role("button", name="Reset password of tok").click()
    pg.get_by_label("New password for tok").fill("reset by the admin")
    pg.get_by_role("button", name="Set the new password of tok").click()
    pg.locator("#users-msg .notice-ok", has_text="password is reset").wait_for()
    who = store.accounts.verify_password("tok", "reset by the admin")
    assert who is not None and who.role == "analyst" and who.active
    assert pg.locator("#log-table").is_visible()

    # Sessions, newest first, 20 at a time with "Show more".
    study = api_request(base, "/studies", {"name": "Paging study"})
    pid = api_request(base, "/participants", {"code": "PG01"})["id"]
    ids = []
    for _ in range(23):
        s = api_request(base, "/sessions", {"participant_id": pid, "study_id": study["id"], "record": False})
        api_request(base, f"/sessions/{s['id']}/end", {})
        ids.append(s["id"])
    pg.goto(base + "/sessions", wait_until="domcontentloaded")
    pg.get_by_label("Study", exact=True).select_option(label="Paging study")
    rows = pg.locator("#sessions-table tbody tr[data-session-id]")
    pg.wait_for_function(
        "() => document.querySelectorAll('#sessions-table tr[data-session-id]').length === 20"
    )
    assert rows.first.get_attribute("data-session-id") == str(ids[-1])
    assert "23 sessions, 20 shown" in pg.locator("#count").inner_text()
    pg.get_by_role("button", name="Show more").click()
    pg.wait_for_function(
        "() => document.querySelectorAll('#sessions-table tr[data-session-id]').length === 23"
    )
    assert rows.last.get_attribute("data-session-id") == str(ids[0])
    assert pg.get_by_role("button", name="Show more").is_hidden()
    pg.get_by_role("button", name=f"Show session {ids[0]} of PG01").click()
    pg.locator("#detail-title", has_text=f"Session {ids[0]} · PG01").wait_for()
    assert "records no device streams" in pg.locator("#rec-note").inner_text()
    flow.shot(pg, artifacts, "flow15_sessions_paged", top=False)
    admin.check()
    admin.close()


def test_the_admins_own_row_offers_no_disable_nor_role_change(served: ServedApp, browser: Any) -> None:
    """Issue 13: the signed-in admin's own row offered "Disable"; another admin's row keeps it."""
    from tests.authn import account, browser_login

    base = served.url
    store = served.app.state.store
    me = store.accounts.get_user(account(store, "admin"))
    store.accounts.create_user("other-admin", "the other admin's password", "admin")
    admin = Browser(browser, {"width": 1440, "height": 1000})
    browser_login(admin.context, base, store, "admin")
    pg = admin.page
    pg.goto(base + "/accounts", wait_until="domcontentloaded")
    own = pg.locator(f'#users-table tr[data-user="{me.username}"]')
    own.wait_for()
    assert "(you)" in own.inner_text()
    assert own.get_by_role("button").count() == 0, own.inner_html()  # no Disable, Change role, Reset
    assert own.locator("select").count() == 0
    assert "Another admin can change your role or disable you" in own.inner_text()
    other = pg.locator('#users-table tr[data-user="other-admin"]')
    assert other.get_by_role("button", name="Disable other-admin").is_visible()
    assert other.get_by_label("Role of other-admin", exact=True).is_visible()
    # Even sent by hand, the server refuses it with a sentence.
    refused = pg.evaluate(
        """async (id) => {
          const csrf = document.cookie.match(/vergence_csrf=([^;]+)/)[1];
          const r = await fetch(`/api/v1/users/${id}`, { method: 'PATCH', headers: { 'Content-Type': 'application/json', 'X-CSRF-Token': decodeURIComponent(csrf) }, body: JSON.stringify({ active: false }) });
          return [r.status, (await r.json()).detail];
        }""",
        me.id,
    )
    assert refused[0] == 409 and "you cannot disable your own account" in refused[1], refused
    assert store.accounts.get_user(me.id).active
    admin.check()
    admin.close()


def test_the_export_status_says_when_the_download_finished_or_failed(
    served: ServedApp, browser: Any, tmp_path: Path
) -> None:
    """Issue 13: after the download had finished, the status still said "Preparing the
    archive…". It says that it finished, with the archive's size, or why it failed and what to do."""
    from tests.authn import browser_login

    base = served.url
    store = served.app.state.store
    study = api_request(base, "/studies", {"name": "Export status study"})["id"]
    pid = api_request(base, "/participants", {"code": "EX01"})["id"]
    session = api_request(base, "/sessions", {"participant_id": pid, "study_id": study, "record": False})
    api_request(base, f"/sessions/{session['id']}/events", {"kind": "note", "detail": {"text": "export status"}})
    api_request(base, f"/sessions/{session['id']}/end", {})
    user = Browser(browser, {"width": 1280, "height": 800})
    browser_login(user.context, base, store, "clinician")
    pg = user.page
    pg.goto(f"{base}/sessions?session_id={session['id']}", wait_until="domcontentloaded")
    status = pg.locator("#session-export-status")
    link = pg.get_by_role("link", name="Download session export")
    link.wait_for()
    with pg.expect_download(timeout=60_000) as info:
        link.click()
    download = info.value
    assert download.failure() is None, download.failure()
    saved = tmp_path / download.suggested_filename
    download.save_as(str(saved))
    assert zipfile.ZipFile(saved).namelist()
    status.get_by_text("Download finished").wait_for()
    text = status.inner_text()
    assert "Preparing" not in text and download.suggested_filename in text, text
    size = saved.stat().st_size
    shown = f"{math.floor(size / 1000 + 0.5)} kB" if size < 1e6 else f"{size / 1e6:.1f} MB"  # as the page rounds
    assert shown in text, (shown, text)
    assert "press the button again" in text  # what to do if it is not in the downloads

    # The login ends (12 hours, or logged out elsewhere): the status says so, and what to do.
    cookie = next(c for c in user.context.cookies() if c["name"] == "vergence_session")
    store.accounts.close_login(cookie["value"])
    link.click()
    status.get_by_text("The download failed").wait_for()
    assert "logged out" in status.inner_text() and "Log in again" in status.inner_text(), status.inner_text()
    user.check()
    user.close()
