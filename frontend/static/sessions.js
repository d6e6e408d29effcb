// Sessions: choose the study (and a participant), list its sessions newest first a page at a
// time, and show one: its runs with their trials, the event log (with a note), the recorded
// streams, the NASA-TLX questionnaires and EMG imports filed with it, its export, and a
// one-time questionnaire link for the participant. Clinicians and admins start and end
// sessions; analysts read and export (the server refuses their changes anyway).
import { API, ApiError, api, copyField, el, fillParticipantSelect, fmt, fmtBytes, fmtDate, responseError, showNotice, $ } from "./api.js";

const PAGE = 20; // sessions per "Show more"
const EVENTS_PAGE = 500; // the API's largest page
const POLL_MS = 5000;
const TLX_KEYS = ["mental", "physical", "temporal", "performance", "effort", "frustration"];
const WRITE_ROLES = new Set(["admin", "clinician"]);

const studySelect = $("#study");
const filterSelect = $("#filter-participant");
const studyError = $("#study-error");
const startForm = $("#start-form");
const startParticipant = $("#start-participant");
const startError = $("#start-error");
const tbody = $("#sessions-table tbody");
const listError = $("#list-error");
const moreBtn = $("#show-more");
const detail = $("#detail");
const detailError = $("#detail-error");

let me = null;
let canWrite = false;
let studies = [];
let studyId = null;
let participants = [];
// The listed sessions, newest first; ``loadedFrom`` is the API offset of the oldest one shown.
let sessions = [];
let loadedFrom = 0;
let total = 0;
let listToken = 0; // a newer list request makes older answers stale
let current = null; // the session shown
let events = [];
let eventsTotal = 0;
let pollTimer = null;
let tlxIds = new Set(); // the questionnaires shown
let tlxBeforeLink = null; // those already there when the link shown was made (a new one: the link was used)
let tick = 0;

// ---- small helpers ----
function clock(s) {
  if (typeof s !== "number" || !Number.isFinite(s) || s < 0) return "–";
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  const sec = Math.floor(s % 60);
  return h ? `${h}:${String(m).padStart(2, "0")}:${String(sec).padStart(2, "0")}` : `${m}:${String(sec).padStart(2, "0")}`;
}

function durationOf(s) {
  if (s.duration_s !== null && s.duration_s !== undefined) return s.duration_s;
  if (s.status === "running") return (Date.now() - new Date(s.started_at).getTime()) / 1000;
  return null;
}

function statusBadge(s) {
  return s.status === "running" ? el("span", { class: "badge badge-ok" }, "Running") : el("span", { class: "badge badge-neutral" }, "Ended");
}

function streamNames(s) {
  if (!s.recorded) return el("span", { class: "muted" }, "not recorded");
  const names = Object.keys(s.recording?.streams ?? {});
  if (names.length) return names.join(", ");
  return el("span", { class: "muted" }, s.status === "running" ? "recording…" : "none");
}

function studyName(s) {
  return s.name === "default" ? "default (the console's own study)" : s.name;
}

function readOnlyReason() {
  const role = me?.role ?? "unknown";
  return `Your role (${role}) can look at sessions and export them, not change them: starting and ending sessions, notes and questionnaire links need a clinician or admin account. Ask an admin if you should have one.`;
}

// Every control that changes something carries data-write: analysts see it disabled, with the reason.
function applyRole() {
  for (const node of document.querySelectorAll("[data-write]")) {
    node.disabled = !canWrite;
    if (!canWrite) node.title = "Needs a clinician or admin account";
  }
  const note = $("#start-readonly");
  note.hidden = canWrite;
  if (!canWrite) {
    note.replaceChildren(el("strong", {}, "Read only."), readOnlyReason());
    $("#start-session").setAttribute("aria-describedby", "start-readonly");
  }
}

function setExportLink(a, status, url, filename) {
  a.href = url;
  a.setAttribute("download", filename);
  a.dataset.status = status.id;
}

// The archive is built while it is sent, so its size is not known in advance. The page fetches
// it itself (instead of a plain link) so that it can say how far it got, that it finished and
// how large it was, or why it failed and what to do; the finished archive is then handed to
// the browser as a download.
async function exportClicked(ev) {
  const a = ev.currentTarget;
  ev.preventDefault();
  const href = a.getAttribute("href");
  if (!href || href === "#" || a.dataset.busy) return;
  const status = document.getElementById(a.dataset.status);
  const filename = a.getAttribute("download") || "vergence-export.zip";
  const say = (...parts) => {
    status.replaceChildren(...parts);
    status.classList.remove("muted", "ses-export-failed");
  };
  a.dataset.busy = "1";
  a.setAttribute("aria-disabled", "true");
  say(
    el("span", { class: "ses-spinner", "aria-hidden": "true" }),
    el("strong", {}, "Preparing the archive… "),
    "The server builds it while sending it; a long session can take a minute to start. You can keep working here.",
  );
  let received = 0;
  try {
    const resp = await fetch(href, { cache: "no-store" });
    if (!resp.ok) throw await responseError(resp);
    const reader = resp.body.getReader();
    const chunks = [];
    let shown = 0;
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      chunks.push(value);
      received += value.length;
      if (received - shown >= 1e6 || !shown) {
        shown = received;
        say(el("span", { class: "ses-spinner", "aria-hidden": "true" }), el("strong", {}, "Receiving the archive… "), `${fmtBytes(received)} so far.`);
      }
    }
    const url = URL.createObjectURL(new Blob(chunks, { type: "application/zip" }));
    const save = el("a", { href: url, download: filename, hidden: true });
    document.body.append(save);
    save.click();
    save.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60_000);
    const at = new Date().toLocaleTimeString(undefined, { hour: "2-digit", minute: "2-digit" });
    say(
      el("strong", {}, `Download finished at ${at}: ${filename}, ${fmtBytes(received)}. `),
      "It is in your browser's downloads. If it is not there, press the button again.",
    );
  } catch (err) {
    const why =
      err instanceof ApiError
        ? err.message
        : received
          ? `The connection broke after ${fmtBytes(received)}, so nothing was saved. Check that the console server is running, then press the button again.`
          : "The console server is not answering. Check that it is running, then press the button again.";
    say(el("strong", {}, "The download failed. "), why);
    status.classList.add("ses-export-failed");
  } finally {
    delete a.dataset.busy;
    a.removeAttribute("aria-disabled");
  }
}
$("#study-export").addEventListener("click", exportClicked);
$("#session-export").addEventListener("click", exportClicked);

function updateStudyExport() {
  if (studyId === null) return;
  const formats = $("#study-formats").value;
  setExportLink($("#study-export"), $("#study-export-status"), `${API}/studies/${studyId}/export?formats=${encodeURIComponent(formats)}`, `vergence-study-${studyId}.zip`);
}
$("#study-formats").addEventListener("change", updateStudyExport);

function updateSessionExport() {
  if (!current) return;
  const formats = $("#session-formats").value;
  setExportLink($("#session-export"), $("#session-export-status"), `${API}/sessions/${current.id}/export?formats=${encodeURIComponent(formats)}`, `vergence-study-${current.study_id}-ses-${current.id}.zip`);
}
$("#session-formats").addEventListener("change", updateSessionExport);

// ---- start: who, studies, participants ----
async function init() {
  try {
    me = await api("/auth/me");
  } catch (err) {
    showNotice(studyError, "error", "Your login could not be checked.", err.message);
  }
  canWrite = WRITE_ROLES.has(me?.role);
  applyRole();
  try {
    // Archived participants too: their sessions stay listed (and exportable), but none is started for them.
    [studies, participants] = await Promise.all([api("/studies"), api("/participants?archived=include")]);
  } catch (err) {
    showNotice(studyError, "error", "The studies and participants could not be loaded.", err.message);
    return;
  }
  fillStudies();
  const q = new URLSearchParams(location.search);
  const wantSession = Number(q.get("session_id"));
  let wantStudy = Number(q.get("study_id"));
  if (wantSession) {
    try {
      wantStudy = (await api(`/sessions/${wantSession}`)).study_id;
    } catch (err) {
      showNotice(listError, "error", `Session ${wantSession} could not be opened.`, err.message);
    }
  }
  if (studies.some((s) => s.id === wantStudy)) studySelect.value = String(wantStudy);
  studyId = Number(studySelect.value) || null;
  fillParticipants(document.body.dataset.participantId || q.get("participant_id") || "");
  updateStudyExport();
  await loadSessions();
  if (wantSession) await openSession(wantSession);
}

function fillStudies(chooseId) {
  studies.sort((a, b) => (a.name === "default" ? -1 : b.name === "default" ? 1 : a.id - b.id));
  studySelect.replaceChildren(...studies.map((s) => el("option", { value: String(s.id) }, studyName(s))));
  if (chooseId !== undefined) studySelect.value = String(chooseId);
}

function fillParticipants(chosen) {
  filterSelect.replaceChildren(
    el("option", { value: "" }, "All participants"),
    ...participants.map((p) => el("option", { value: String(p.id) }, p.archived ? `${p.code} (archived)` : p.code)),
  );
  if (chosen) filterSelect.value = String(chosen);
  fillParticipantSelect(startParticipant, participants.filter((p) => !p.archived), chosen || startParticipant.value);
  // The calibration is not needed for a session: show plain codes.
  for (const o of startParticipant.options) {
    const p = participants.find((x) => String(x.id) === o.value);
    if (p) o.textContent = p.code;
  }
}

studySelect.addEventListener("change", async () => {
  studyId = Number(studySelect.value);
  updateStudyExport();
  closeDetail();
  await loadSessions();
});
filterSelect.addEventListener("change", async () => {
  if (filterSelect.value) startParticipant.value = filterSelect.value;
  closeDetail();
  await loadSessions();
});

$("#create-study").addEventListener("click", async () => {
  const input = $("#new-study");
  const name = input.value.trim();
  showNotice(studyError, "", null, null);
  if (!name) {
    showNotice(studyError, "error", "Type a name for the new study first.", "For example the project and the season, such as “Pilot spring 2025”.");
    input.focus();
    return;
  }
  const btn = $("#create-study");
  btn.disabled = true;
  try {
    const s = await api("/studies", { method: "POST", body: { name } });
    input.value = "";
    studies = await api("/studies");
    fillStudies(s.id);
    studyId = s.id;
    updateStudyExport();
    closeDetail();
    await loadSessions();
    showNotice(studyError, "ok", `Study “${s.name}” created and chosen.`, "Start its first session below.");
  } catch (err) {
    showNotice(studyError, "error", "The study could not be created.", err.message);
  } finally {
    btn.disabled = !canWrite;
  }
});
$("#new-study").addEventListener("keydown", (ev) => {
  if (ev.key === "Enter") {
    ev.preventDefault();
    $("#create-study").click();
  }
});

// ---- the list, newest first ----
function listQuery(offset, limit) {
  const q = new URLSearchParams({ offset: String(offset), limit: String(limit) });
  if (studyId !== null) q.set("study_id", String(studyId));
  if (filterSelect.value) q.set("participant_id", filterSelect.value);
  return `/sessions?${q}`;
}

async function loadSessions() {
  const token = ++listToken;
  try {
    let page = await api(listQuery(0, PAGE));
    if (page.total > PAGE) page = await api(listQuery(page.total - PAGE, PAGE));
    if (token !== listToken) return;
    total = page.total;
    loadedFrom = page.offset;
    sessions = page.items.slice().reverse();
    showNotice(listError, "", null, null);
  } catch (err) {
    if (token !== listToken) return;
    showNotice(listError, "error", "The sessions could not be loaded.", err.message);
    return;
  }
  renderList();
}

moreBtn.addEventListener("click", async () => {
  const from = Math.max(0, loadedFrom - PAGE);
  moreBtn.disabled = true;
  moreBtn.textContent = "Loading…";
  try {
    const page = await api(listQuery(from, loadedFrom - from));
    sessions = sessions.concat(page.items.slice().reverse());
    loadedFrom = from;
    total = page.total;
    renderList();
  } catch (err) {
    showNotice(listError, "error", "More sessions could not be loaded.", err.message);
  } finally {
    moreBtn.disabled = false;
    moreBtn.textContent = "Show more";
  }
});

function renderList() {
  $("#count").textContent = total === 1 ? "1 session" : `${total} sessions${sessions.length < total ? `, ${sessions.length} shown` : ""}`;
  moreBtn.hidden = loadedFrom <= 0;
  if (!sessions.length) {
    const who = filterSelect.value ? "this participant in this study" : "this study";
    tbody.replaceChildren(el("tr", {}, el("td", { colspan: "7", class: "muted" }, `No sessions of ${who} yet.${canWrite ? " Start one above." : ""}`)));
    return;
  }
  tbody.replaceChildren(
    ...sessions.map((s) =>
      el(
        "tr",
        { "data-session-id": String(s.id), class: current && current.id === s.id ? "selected" : null },
        el("td", {}, el("strong", {}, s.participant_code), el("div", { class: "small muted" }, `session ${s.id}`)),
        el("td", {}, fmtDate(s.started_at)),
        el("td", { class: "num" }, clock(durationOf(s))),
        el("td", {}, statusBadge(s)),
        el("td", {}, s.operator || "–"),
        el("td", { class: "small" }, streamNames(s)),
        el(
          "td",
          {},
          el(
            "button",
            { type: "button", class: "btn btn-small", "aria-label": `Show session ${s.id} of ${s.participant_code}`, "aria-pressed": String(Boolean(current && current.id === s.id)), onclick: () => openSession(s.id) },
            current && current.id === s.id ? "Shown" : "Show",
          ),
        ),
      ),
    ),
  );
}

// ---- starting a session ----
startForm.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  showNotice(startError, "", null, null);
  if (!canWrite) return showNotice(startError, "error", "You cannot start sessions.", readOnlyReason());
  const pid = startParticipant.value;
  if (!pid) return showNotice(startError, "error", "Choose the participant first.", "Participants are made on the Participants page.");
  if (studyId === null) return showNotice(startError, "error", "Choose a study first.", null);
  showNotice(studyError, "", null, null);
  const btn = $("#start-session");
  btn.disabled = true;
  btn.textContent = "Starting…";
  try {
    const s = await api("/sessions", {
      method: "POST",
      body: { participant_id: Number(pid), study_id: studyId, notes: $("#start-notes").value.trim(), record: $("#start-record").checked },
    });
    $("#start-notes").value = "";
    await loadSessions();
    await openSession(s.id);
    showNotice(
      startError,
      "ok",
      `Session ${s.id} of ${s.participant_code} started.`,
      s.recorded ? "Its device streams are being recorded. Its details are below." : "Its device streams are not recorded. Its details are below.",
    );
  } catch (err) {
    showNotice(startError, "error", "The session did not start.", err.message);
  } finally {
    btn.disabled = !canWrite;
    btn.textContent = "Start session";
  }
});

// ---- one session ----
function closeDetail() {
  current = null;
  stopPolling();
  detail.hidden = true;
}

function stopPolling() {
  if (pollTimer) clearTimeout(pollTimer);
  pollTimer = null;
}

function schedulePoll() {
  stopPolling();
  if (!current || current.status !== "running") return;
  pollTimer = setTimeout(async () => {
    pollTimer = null;
    if (!current) return;
    if (document.visibilityState === "visible") {
      tick += 1;
      await refreshDetail({ recording: tick % 3 === 0, quiet: true });
    }
    schedulePoll();
  }, POLL_MS);
}

async function openSession(id) {
  stopPolling();
  showNotice(detailError, "", null, null);
  let s;
  try {
    s = await api(`/sessions/${id}`);
  } catch (err) {
    showNotice(listError, "error", `Session ${id} could not be opened.`, err.message);
    return;
  }
  const changed = !current || current.id !== s.id;
  current = s;
  if (changed) {
    events = [];
    eventsTotal = 0;
    $("#events").replaceChildren();
    $("#link-out").hidden = true;
    tlxBeforeLink = null;
    tlxIds = new Set();
    showNotice($("#link-error"), "", null, null);
    showNotice($("#end-error"), "", null, null);
    showNotice($("#note-error"), "", null, null);
    $("#end-confirm").hidden = true;
    const st = $("#session-export-status");
    st.textContent = "The session's runs, events, recorded streams, questionnaires and EMG imports as one ZIP archive.";
    st.classList.remove("ses-export-failed");
    st.classList.add("muted");
  }
  detail.hidden = false;
  renderList();
  await refreshDetail({ recording: true, fresh: changed });
  if (changed) {
    await loadReachingRuns();
    detail.scrollIntoView({ behavior: "smooth", block: "start" });
  }
  schedulePoll();
}

function renderHead() {
  const s = current;
  $("#detail-title").textContent = `Session ${s.id} · ${s.participant_code}`;
  $("#detail-status").replaceWith(Object.assign(statusBadge(s), { id: "detail-status" }));
  const kv = [
    ["Started", fmtDate(s.started_at)],
    [s.status === "running" ? "Running for" : "Lasted", clock(durationOf(s))],
    ["Ended", s.ended_at ? fmtDate(s.ended_at) : "still running"],
    ["Operator", s.operator || "–"],
    ["Calibration", s.calibration_id ? `#${s.calibration_id}` : "none in force"],
    ["Devices", s.devices?.length ? s.devices.map((d) => `${d.name} (${d.health})`).join(", ") : "–"],
    ["Notes", s.notes || "–"],
  ];
  $("#detail-kv").replaceChildren(...kv.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
  const running = s.status === "running";
  $("#end-box").hidden = !running;
  $("#note-form").hidden = !running;
  $("#link-ended").hidden = running;
  $("#emg-link").href = `/emg?participant_id=${s.participant_id}&study_id=${s.study_id}&session_id=${s.id}`;
  updateSessionExport();
  if (!canWrite && !detailError.querySelector(".notice")) showNotice(detailError, "info", "Read only.", readOnlyReason());
}

async function refreshDetail({ recording = false, fresh = false, quiet = false } = {}) {
  if (!current) return;
  const id = current.id;
  try {
    const s = await api(`/sessions/${id}`);
    if (!current || current.id !== id) return;
    current = s;
    const i = sessions.findIndex((x) => x.id === s.id);
    if (i >= 0) {
      sessions[i] = s;
      renderList();
    }
  } catch (err) {
    if (!quiet) showNotice(detailError, "error", "The session could not be refreshed.", err.message);
    return;
  }
  renderHead();
  const jobs = [loadRuns(), loadEvents(fresh), loadTlx(), loadEmg()];
  if (recording) jobs.push(loadRecording());
  await Promise.all(jobs);
}

$("#refresh").addEventListener("click", async () => {
  const btn = $("#refresh");
  btn.disabled = true;
  await refreshDetail({ recording: true });
  btn.disabled = false;
});

// Runs, with their trials on demand.
async function loadRuns() {
  const box = $("#runs");
  let runs;
  try {
    runs = await api(`/sessions/${current.id}/runs`);
  } catch (err) {
    box.replaceChildren(el("p", { class: "field-error" }, `The runs could not be loaded. ${err.message}`));
    return;
  }
  const open = new Set([...box.querySelectorAll("details[open]")].map((d) => d.dataset.runId));
  if (!runs.length) {
    box.replaceChildren(el("p", { class: "muted small" }, "No runs yet. A guided-reaching run or a calibration in this session appears here."));
    return;
  }
  box.replaceChildren(
    ...runs.map((r) => {
      const d = el(
        "details",
        { class: "ses-run", "data-run-id": String(r.id) },
        el(
          "summary",
          {},
          el("strong", {}, r.name),
          ` · ${r.kind}${r.condition ? ` · ${r.condition}` : ""} · ${r.n_trials} trial${r.n_trials === 1 ? "" : "s"}`,
          r.ended_at ? "" : el("span", { class: "badge badge-pending ses-inline-badge" }, "running"),
        ),
        el("div", { class: "ses-trials" }, el("p", { class: "muted small" }, "Loading trials…")),
      );
      d.addEventListener("toggle", () => {
        if (d.open) loadTrials(r, d.querySelector(".ses-trials"));
      });
      if (open.has(String(r.id))) {
        d.open = true;
      }
      return d;
    }),
  );
}

async function loadTrials(run, box) {
  let trials;
  try {
    trials = await api(`/runs/${run.id}/trials`);
  } catch (err) {
    box.replaceChildren(el("p", { class: "field-error" }, `The trials could not be loaded. ${err.message}`));
    return;
  }
  if (!trials.length) {
    box.replaceChildren(el("p", { class: "muted small" }, "No trials in this run."));
    return;
  }
  const ok = trials.filter((t) => t.success).length;
  box.replaceChildren(
    el("p", { class: "small" }, `${ok} of ${trials.length} successful.`),
    el(
      "table",
      { class: "ses-trial-table" },
      el("thead", {}, el("tr", {}, el("th", { class: "num" }, "#"), el("th", {}, "Target"), el("th", {}, "Success"), el("th", { class: "num" }, "Duration"))),
      el(
        "tbody",
        {},
        trials.map((t) =>
          el(
            "tr",
            {},
            el("td", { class: "num" }, String(t.index + 1)),
            el("td", {}, t.target || "–"),
            el("td", {}, t.success ? el("span", { class: "badge badge-ok" }, "yes") : el("span", { class: "badge badge-fault" }, "no")),
            el("td", { class: "num" }, t.started_s !== null && t.ended_s !== null ? `${fmt(t.ended_s - t.started_s, 2)} s` : "–"),
          ),
        ),
      ),
    ),
  );
}

// The event log: fetched once, then only what is new.
function eventDetail(e) {
  const d = e.detail || {};
  if (e.kind === "note" && typeof d.text === "string") return d.text;
  const parts = Object.entries(d).map(([k, v]) => `${k}: ${typeof v === "object" ? JSON.stringify(v) : v}`);
  return parts.join(", ");
}

function eventItem(e) {
  return el("li", { "data-event-id": String(e.id), class: `ses-ev-${e.kind}` }, el("span", { class: "t" }, clock(e.t_s)), el("span", { class: "k" }, e.kind.replace(/_/g, " ")), el("span", {}, eventDetail(e)));
}

async function loadEvents(fresh = false) {
  const list = $("#events");
  if (fresh) {
    events = [];
    list.replaceChildren();
  }
  let page;
  try {
    page = await api(`/sessions/${current.id}/events?offset=${events.length}&limit=${EVENTS_PAGE}`);
  } catch (err) {
    list.replaceChildren(el("li", { class: "field-error" }, `The event log could not be loaded. ${err.message}`));
    return;
  }
  const known = new Set(events.map((e) => e.id));
  const fresh_ = page.items.filter((e) => !known.has(e.id));
  const atBottom = list.scrollHeight - list.scrollTop - list.clientHeight < 24;
  events = events.concat(fresh_);
  eventsTotal = page.total;
  if (!events.length) list.replaceChildren(el("li", { class: "muted ses-log-empty" }, "No events yet."));
  else {
    list.querySelector(".ses-log-empty")?.remove();
    list.append(...fresh_.map(eventItem));
  }
  if (atBottom || fresh) list.scrollTop = list.scrollHeight;
  $("#events-count").textContent = `— ${eventsTotal} event${eventsTotal === 1 ? "" : "s"}, times since the session started`;
  $("#events-more").hidden = events.length >= eventsTotal;
}
$("#events-more").addEventListener("click", () => loadEvents());
$("#note-text").addEventListener("input", () => showNotice($("#note-error"), "", null, null));

$("#note-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const box = $("#note-error");
  showNotice(box, "", null, null);
  const text = $("#note-text").value.trim();
  if (!text) return showNotice(box, "error", "Type the note first.", null);
  const btn = $("#log-note");
  btn.disabled = true;
  try {
    await api(`/sessions/${current.id}/events`, { method: "POST", body: { kind: "note", detail: { text } } });
    $("#note-text").value = "";
    await loadEvents();
    showNotice(box, "ok", "Note logged.", null);
  } catch (err) {
    showNotice(box, "error", "The note was not logged.", err.message);
  } finally {
    btn.disabled = !canWrite;
  }
});

// The recorded streams, as on disk now (while running) or as stored when the session ended.
async function loadRecording() {
  const body = $("#recording-table tbody");
  const note = $("#rec-note");
  if (!current.recorded) {
    note.textContent = "This session records no device streams (it was started without “Record device streams”).";
    body.replaceChildren();
    $("#recording-table").hidden = true;
    return;
  }
  $("#recording-table").hidden = false;
  let rec;
  try {
    rec = await api(`/sessions/${current.id}/recording`);
  } catch (err) {
    note.textContent = `The recording could not be read. ${err.message}`;
    return;
  }
  const streams = Object.entries(rec.streams ?? {});
  const size = typeof rec.total_bytes === "number" ? ` · ${(rec.total_bytes / (1024 * 1024)).toFixed(1)} MiB on disk` : "";
  note.textContent = rec.note ? `${rec.note[0].toUpperCase()}${rec.note.slice(1)}.` : `${streams.length} stream${streams.length === 1 ? "" : "s"}${size}${current.status === "running" ? " · updated every 15 s while the session runs" : ""}.`;
  if (!streams.length) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "6", class: "muted" }, current.status === "running" ? "No stream has been written yet." : "No streams were recorded.")));
    return;
  }
  body.replaceChildren(
    ...streams.map(([name, st]) => {
      const rate = st.rate_hz ?? st.nominal_rate_hz;
      let complete;
      if (st.error) complete = el("span", { class: "badge badge-fault" }, `unreadable: ${st.error}`);
      else if (st.truncated) complete = el("span", { class: "badge badge-degraded", title: "The file ends in an incomplete message; every whole batch before it is kept." }, "truncated");
      else if (st.closed === false && current.status === "running") complete = el("span", { class: "badge badge-ok" }, "being written");
      else complete = el("span", { class: "badge badge-ok" }, "complete");
      return el(
        "tr",
        { "data-stream": name },
        el("td", {}, el("strong", {}, name)),
        el("td", { class: "small" }, st.device || st.kind || "–"),
        el("td", { class: "num" }, typeof st.rows === "number" ? st.rows.toLocaleString() : "–"),
        el("td", { class: "num" }, typeof rate === "number" ? `${fmt(rate, rate < 10 ? 1 : 0)} Hz` : "–"),
        el("td", { class: "num" }, clock(st.duration_s)),
        el("td", {}, complete),
      );
    }),
  );
}

// Questionnaires and EMG imports carry their session; older servers without session_id:
// the ones made while this session ran (a participant has one running session at a time).
function inSession(r) {
  if (r.session_id !== undefined) return r.session_id === current.id;
  const t = new Date(r.created_at).getTime();
  const a = new Date(current.started_at).getTime();
  const b = current.ended_at ? new Date(current.ended_at).getTime() : Infinity;
  return t >= a && t <= b;
}

async function loadTlx() {
  const body = $("#tlx-table tbody");
  let rows;
  try {
    rows = (await api(`/tlx/responses?study_id=${current.study_id}&participant_id=${current.participant_id}`)).filter(inSession);
  } catch (err) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "10", class: "field-error" }, `The questionnaires could not be loaded. ${err.message}`)));
    return;
  }
  tlxIds = new Set(rows.map((r) => r.id));
  if (tlxBeforeLink && !$("#link-out").hidden) {
    const answered = rows.find((r) => !tlxBeforeLink.has(r.id));
    if (answered) {
      $("#link-when").replaceChildren(el("strong", {}, `Used: answered at ${fmtDate(answered.created_at)}. `), "The answers are in the table above; the link cannot be opened again.");
      $("#link-out").classList.add("ses-link-used");
      tlxBeforeLink = null;
    }
  }
  if (!rows.length) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "10", class: "muted" }, "No questionnaire answered in this session yet. Make a link below for the participant.")));
    return;
  }
  body.replaceChildren(
    ...rows.map((r) =>
      el(
        "tr",
        { "data-tlx-id": String(r.id) },
        el("td", {}, fmtDate(r.created_at)),
        el("td", {}, r.subroutine ? String(r.subroutine) : "–"),
        ...TLX_KEYS.map((k) => el("td", { class: "num" }, String(r.ratings?.[k] ?? "–"))),
        el("td", { class: "num" }, el("strong", {}, fmt(r.raw, 1))),
        el("td", { class: "num" }, r.weighted === null || r.weighted === undefined ? "–" : fmt(r.weighted, 1)),
      ),
    ),
  );
}

async function loadEmg() {
  const body = $("#emg-table tbody");
  let rows;
  try {
    rows = (await api(`/emg/imports?study_id=${current.study_id}&participant_id=${current.participant_id}`)).filter(inSession);
  } catch (err) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "5", class: "field-error" }, `The EMG imports could not be loaded. ${err.message}`)));
    return;
  }
  if (!rows.length) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "5", class: "muted" }, "No EMG recording imported for this session.")));
    return;
  }
  body.replaceChildren(
    ...rows.map((r) =>
      el(
        "tr",
        { "data-emg-id": String(r.id) },
        el("td", {}, fmtDate(r.created_at)),
        el("td", { class: "ses-file" }, r.source_name),
        el("td", { class: "num" }, `${fmt(r.rate_hz, 0)} Hz`),
        el("td", {}, r.muscles.join(", ")),
        el("td", { class: "small" }, r.runs?.length ? r.runs.map((w) => `${w.name} (${fmt(w.start_s, 1)}–${fmt(w.end_s, 1)} s)`).join(", ") : "none"),
      ),
    ),
  );
}

// ---- ending ----
$("#end-session").addEventListener("click", () => {
  $("#end-confirm-text").textContent = `End session ${current.id} of ${current.participant_code} now? Its recording is closed and finished; nothing more can be logged in it. The participant's next visit is a new session.`;
  $("#end-confirm").hidden = false;
  $("#end-yes").focus();
});
$("#end-no").addEventListener("click", () => {
  $("#end-confirm").hidden = true;
  $("#end-session").focus();
});
$("#end-yes").addEventListener("click", async () => {
  const box = $("#end-error");
  showNotice(box, "", null, null);
  const yes = $("#end-yes");
  yes.disabled = true;
  yes.textContent = "Ending… (closing the recording)";
  try {
    const s = await api(`/sessions/${current.id}/end`, { method: "POST" });
    current = s;
    $("#end-confirm").hidden = true;
    stopPolling();
    await refreshDetail({ recording: true });
    showNotice(detailError, "ok", `Session ${s.id} ended after ${clock(s.duration_s)}.`, "Its export below now holds everything it recorded.");
  } catch (err) {
    showNotice(box, "error", "The session did not end.", err.message);
  } finally {
    yes.disabled = false;
    yes.textContent = "Yes, end the session";
  }
});

// ---- the questionnaire link ----
async function loadReachingRuns() {
  const sel = $("#link-run");
  sel.replaceChildren(el("option", { value: "" }, "none"));
  try {
    const runs = await api(`/reaching/results?study_id=${current.study_id}&participant_id=${current.participant_id}`);
    for (const r of runs.slice().reverse()) {
      sel.append(el("option", { value: String(r.id), "data-subroutine": String(r.subroutine) }, `Run ${r.id}: subroutine ${r.subroutine}, ${fmtDate(r.created_at)}`));
    }
  } catch {
    // The link works without a run; the select just stays at "none".
  }
}
$("#link-run").addEventListener("change", () => {
  const sub = $("#link-run").selectedOptions[0]?.dataset.subroutine;
  if (sub) $("#link-subroutine").value = sub;
});

$("#link-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const box = $("#link-error");
  showNotice(box, "", null, null);
  const minutes = Number($("#link-minutes").value);
  if (!Number.isFinite(minutes) || minutes < 1 || minutes > 10080) {
    return showNotice(box, "error", "Check how long the link stays valid.", "Between 1 minute and 10080 minutes (one week).");
  }
  const body = { participant_id: current.participant_id, study_id: current.study_id, purpose: "tlx", pairs: $("#link-pairs").checked, minutes };
  if ($("#link-run").value) body.reaching_run_id = Number($("#link-run").value);
  if ($("#link-subroutine").value) body.subroutine = Number($("#link-subroutine").value);
  const btn = $("#make-link");
  btn.disabled = true;
  try {
    const link = await api("/participant-links", { method: "POST", body });
    tlxBeforeLink = new Set(tlxIds);
    $("#link-out").classList.remove("ses-link-used");
    $("#link-url").value = link.url;
    const until = new Date(link.expires_at);
    const when = until.toLocaleString(undefined, { weekday: "short", day: "numeric", month: "short", hour: "2-digit", minute: "2-digit" });
    $("#link-when").replaceChildren(
      el("strong", {}, `Works once, until ${when}. `),
      `Open it on the participant's tablet or send it to them: it opens ${current.participant_code}'s questionnaire${body.pairs ? " with the 15 comparisons" : ""} without a login, and cannot be opened a second time. Make a new link if it is lost.`,
    );
    if (current.status !== "running") $("#link-when").append(" This session has ended: the answers will not be filed with it.");
    $("#link-out").hidden = false;
    $("#copy-status")?.remove();
    $("#link-url").focus();
    $("#link-url").select();
  } catch (err) {
    showNotice(box, "error", "The link was not made.", err.message);
  } finally {
    btn.disabled = !canWrite;
  }
});

$("#copy-link").addEventListener("click", () => copyField($("#link-url"), $("#copy-link")));

document.addEventListener("visibilitychange", () => {
  if (document.visibilityState === "visible" && current && current.status === "running") refreshDetail({ quiet: true });
});

init();
