// EMG imports (paper 001, section III-D and Fig. 5): upload a participant's recording with the
// channel-to-muscle mapping, the run windows and the alignment offset (with upload progress),
// list the participant's imports with the plot of the selected one, and compare two runs over
// the study's participants.
import { API, api, el, fillParticipantSelect, fmt, fmtDate, loadParticipants, showNotice, uploadWithProgress, $ } from "./api.js";

const MUSCLES = ["deltoid", "biceps brachii", "triceps brachii"];
const GLOBAL = "global";
const NONE = ""; // the "not recorded" choice of a mapping select

const studySelect = $("#study");
const participantSelect = $("#participant");
const whoError = $("#who-error");
const form = $("#upload-form");
const fileInput = $("#emg-file");
const fileInfo = $("#file-info");
const mapSelects = [...document.querySelectorAll(".emg-map select")];
const runsBody = $("#runs-table tbody");
const offsetInput = $("#offset");
const mvcInput = $("#mvc-file");
const sessionSelect = $("#emg-session");
const syncSelect = $("#sync-event");
const syncInFile = $("#sync-in-file");
const uploadBtn = $("#upload");
const uploadStatus = $("#upload-status");
const progress = $("#upload-progress");
const uploadError = $("#upload-error");
const importsBody = $("#imports-table tbody");
const importsError = $("#imports-error");
const figure = $("#plot-figure");
const plotImg = $("#emg-plot");
const plotCaption = $("#plot-caption");
const runA = $("#run-a");
const runB = $("#run-b");
const muscleSelect = $("#muscle");
const compareError = $("#compare-error");
const compareResult = $("#compare-result");

let studyId = null;
let imports = [];
let selectedId = null;
let fileChannels = null; // channel names read from the chosen file's header, or null

const norm = (s) => String(s).toLowerCase().replace(/[_-]/g, " ").split(/\s+/).filter(Boolean).join(" ");

// ---- study and participant ----
async function init() {
  try {
    const [studies, participants] = await Promise.all([api("/studies"), loadParticipants()]);
    studies.sort((a, b) => (a.name === "default" ? -1 : b.name === "default" ? 1 : a.id - b.id));
    studySelect.replaceChildren(...studies.map((s) => el("option", { value: String(s.id) }, s.name === "default" ? "default (the console's own study)" : s.name)));
    studyId = studies[0]?.id ?? null;
    const fromUrl = document.body.dataset.participantId || new URLSearchParams(location.search).get("participant_id");
    fillParticipantSelect(participantSelect, participants, fromUrl || undefined);
  } catch (err) {
    showNotice(whoError, "error", "The studies and participants could not be loaded.", err.message);
  }
  fillMapping();
  addRunRow();
  await loadImports();
  await loadRunNames();
  await loadSessions();
}

// ---- the session and its sync events ----
async function loadSessions() {
  const pid = participantSelect.value;
  sessionSelect.replaceChildren(el("option", { value: "" }, "The running session, if any"));
  if (!pid) return loadSyncEvents();
  try {
    const page = await api(`/sessions?participant_id=${pid}${studyId !== null ? `&study_id=${studyId}` : ""}&limit=500`);
    for (const s of page.items.slice().reverse()) {
      const label = `Session ${s.id}, ${fmtDate(s.started_at)}${s.status === "running" ? " (running)" : ""}`;
      sessionSelect.append(el("option", { value: String(s.id) }, label));
    }
  } catch (err) {
    showNotice(uploadError, "error", "The participant's sessions could not be loaded.", err.message);
  }
  await loadSyncEvents();
}

async function loadSyncEvents() {
  const sid = sessionSelect.value;
  syncSelect.replaceChildren(el("option", { value: "" }, "None: use the offset"));
  if (sid) {
    try {
      const page = await api(`/sessions/${sid}/events?limit=500`);
      for (const e of page.items) syncSelect.append(el("option", { value: String(e.id) }, `${e.kind} at ${fmt(e.t_s, 2)} s`));
    } catch (err) {
      showNotice(uploadError, "error", "The session's events could not be loaded.", err.message);
    }
  }
  syncChanged();
}

function syncChanged() {
  const bySync = Boolean(syncSelect.value);
  $("#sync-file-field").hidden = !bySync;
  $("#offset-field").hidden = bySync;
}
sessionSelect.addEventListener("change", loadSyncEvents);
syncSelect.addEventListener("change", syncChanged);

studySelect.addEventListener("change", async () => {
  studyId = Number(studySelect.value);
  selectedId = null;
  await loadImports();
  await loadRunNames();
});
participantSelect.addEventListener("change", async () => {
  selectedId = null;
  await loadImports();
  await loadSessions();
});

// ---- the file's channels (CSV header or EDF/BDF header, read in the browser) ----
async function readChannels(file) {
  const head = new Uint8Array(await file.slice(0, 256 * 1024).arrayBuffer());
  const ascii = (a, b) => String.fromCharCode(...head.subarray(a, b)).trim();
  const name = file.name.toLowerCase();
  const edfLike = /\.(edf|bdf|rec)$/.test(name) || (head.length >= 8 && (ascii(0, 8) === "0" || head[0] === 0xff));
  if (edfLike) {
    if (head.length < 256) return null;
    const ns = parseInt(ascii(252, 256), 10);
    if (!Number.isFinite(ns) || ns <= 0 || head.length < 256 + 16 * ns) return null;
    const labels = [];
    for (let i = 0; i < ns; i += 1) labels.push(ascii(256 + 16 * i, 272 + 16 * i));
    return labels.filter((l) => l && !/annotations/i.test(l));
  }
  const text = new TextDecoder("utf-8").decode(head).replace(/^\ufeff/, "");
  const line = text.split(/\r?\n/).find((l) => l.trim());
  if (!line) return null;
  const delim = line.includes(",") ? "," : line.includes(";") ? ";" : line.includes("\t") ? "\t" : ",";
  const cells = line.split(delim).map((c) => c.trim().replace(/^"(.*)"$/, "$1"));
  const time = cells.findIndex((c) => ["t_s", "time_s", "time"].includes(c.toLowerCase()));
  if (time < 0) return null;
  return cells.filter((c, i) => i !== time && c);
}

function fillMapping() {
  const channels = fileChannels ?? MUSCLES;
  mapSelects.forEach((sel, k) => {
    const muscle = sel.dataset.muscle;
    const opts = [el("option", { value: NONE }, "not recorded"), ...channels.map((c) => el("option", { value: c }, c))];
    sel.replaceChildren(...opts);
    // The channel named after the muscle, else the k-th channel (EMG1, EMG2, EMG3 ...).
    const named = channels.find((c) => norm(c) === norm(muscle) || norm(c).includes(norm(muscle).split(" ")[0]));
    sel.value = named ?? channels[k] ?? NONE;
  });
}

fileInput.addEventListener("change", async () => {
  showNotice(uploadError, "", null, null);
  const file = fileInput.files?.[0];
  fileChannels = null;
  fileInfo.textContent = "";
  if (file) {
    try {
      fileChannels = await readChannels(file);
    } catch {
      fileChannels = null;
    }
    fileInfo.textContent = fileChannels
      ? `${(file.size / 1024).toFixed(0)} KiB; channels: ${fileChannels.join(", ")}`
      : `${(file.size / 1024).toFixed(0)} KiB; the channels could not be read here: the server will check the mapping.`;
  }
  fillMapping();
});

// ---- run windows ----
function addRunRow(name = "", start = "", end = "") {
  const n = runsBody.children.length + 1;
  const tr = el(
    "tr",
    { "data-run-row": "" },
    el("td", {}, el("input", { type: "text", class: "run-name", "aria-label": `Run ${n} name`, value: name, placeholder: "e.g. subroutine 1", maxlength: "64" })),
    el("td", {}, el("input", { type: "number", class: "run-start emg-num", "aria-label": `Run ${n} start (s)`, step: "any", min: "0", value: start, inputmode: "decimal" })),
    el("td", {}, el("input", { type: "number", class: "run-end emg-num", "aria-label": `Run ${n} end (s)`, step: "any", min: "0", value: end, inputmode: "decimal" })),
    el("td", {}, el("button", { type: "button", class: "btn btn-small btn-link", "aria-label": `Remove run ${n}`, onclick: () => tr.remove() }, "Remove")),
  );
  runsBody.append(tr);
  return tr;
}
$("#add-run").addEventListener("click", () => addRunRow().querySelector(".run-name").focus());

// The run windows, or a sentence saying what is wrong with them.
function readRuns() {
  const runs = [];
  const names = new Set();
  for (const [i, tr] of [...runsBody.children].entries()) {
    const name = tr.querySelector(".run-name").value.trim();
    const a = tr.querySelector(".run-start").value.trim();
    const b = tr.querySelector(".run-end").value.trim();
    if (!name && !a && !b) continue;
    if (!name) return `Run window ${i + 1} has no name.`;
    if (names.has(name)) return `Two run windows are named “${name}”; give each its own name.`;
    if (a === "" || b === "") return `Run “${name}” needs a start and an end in seconds.`;
    if (!(Number(b) > Number(a))) return `Run “${name}” ends (${b} s) before it starts (${a} s).`;
    names.add(name);
    runs.push([name, Number(a), Number(b)]);
  }
  return runs;
}

// ---- upload, with progress (fetch reports none) ----
function setProgress(fraction) {
  const pctv = Math.round(100 * fraction);
  progress.firstElementChild.style.width = `${pctv}%`;
  progress.setAttribute("aria-valuenow", String(pctv));
}

function upload(body) {
  return uploadWithProgress("/emg/imports", body, {
    onProgress: (f) => {
      setProgress(f);
      uploadStatus.textContent = `Uploading… ${Math.round(100 * f)} %`;
    },
    onSent: () => {
      setProgress(1);
      progress.classList.add("busy");
      uploadStatus.textContent = "Analysing… (band-pass, RMS envelopes, normalisation)";
    },
  });
}

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  showNotice(uploadError, "", null, null);
  const pid = participantSelect.value;
  const file = fileInput.files?.[0];
  if (!pid) return showNotice(uploadError, "error", "Choose a participant first.", "The import is stored with the participant chosen above.");
  if (!file) return showNotice(uploadError, "error", "Choose an EMG file first.", "A CSV with a time column, or an EDF, EDF+ or BDF recording.");
  const mapping = {};
  for (const sel of mapSelects) if (sel.value !== NONE) mapping[sel.dataset.muscle] = sel.value;
  if (!Object.keys(mapping).length) return showNotice(uploadError, "error", "Map at least one muscle to a channel.", null);
  const runs = readRuns();
  if (typeof runs === "string") return showNotice(uploadError, "error", "Check the run windows.", runs);
  const bySync = Boolean(syncSelect.value);
  const offset = bySync ? "" : offsetInput.value.trim();
  if (offset !== "" && !Number.isFinite(Number(offset))) return showNotice(uploadError, "error", "The alignment offset must be a number of seconds.", null);
  const syncText = syncInFile.value.trim();
  if (bySync && !syncText) return showNotice(uploadError, "error", "Say where the sync is in the file.", "Type the EDF+ annotation's text (e.g. “sync”) or its time in seconds on the recording's clock.");

  const body = new FormData();
  body.append("file", file, file.name);
  body.append("participant_id", pid);
  if (studyId !== null) body.append("study_id", String(studyId));
  body.append("mapping", JSON.stringify(mapping));
  body.append("runs", JSON.stringify(runs));
  if (offset !== "" && Number(offset) !== 0) body.append("offset_s", offset);
  if (sessionSelect.value) body.append("session_id", sessionSelect.value);
  if (bySync) {
    body.append("sync_session_event_id", syncSelect.value);
    body.append(Number.isFinite(Number(syncText)) ? "sync_recording_s" : "sync_event", syncText);
  }
  const mvc = mvcInput.files?.[0];
  if (mvc) body.append("mvc_file", mvc, mvc.name);

  uploadBtn.disabled = true;
  form.setAttribute("aria-busy", "true");
  progress.hidden = false;
  progress.classList.remove("busy", "ok");
  setProgress(0);
  uploadStatus.textContent = "Uploading… 0 %";
  try {
    const rec = await upload(body);
    // The table is refreshed before the success notice, so "imported" always
    // means the new row (and its plot) is already on the page.
    selectedId = rec.id;
    await loadImports();
    await loadRunNames();
    progress.classList.add("ok");
    uploadStatus.textContent = "";
    showNotice(uploadError, "ok", `“${rec.source_name}” imported.`, `${rec.muscles.length} muscles at ${fmt(rec.rate_hz, 0)} Hz, ${rec.runs.length} run windows; its plot is shown below.`);
  } catch (err) {
    uploadStatus.textContent = "";
    progress.hidden = true;
    showNotice(uploadError, "error", "The file was refused; nothing was stored.", err.message);
  } finally {
    progress.classList.remove("busy");
    uploadBtn.disabled = false;
    form.removeAttribute("aria-busy");
  }
});

// ---- the participant's imports and the plot ----
function runActivity(r) {
  const names = Object.keys(r.summary);
  if (!names.length) return el("span", { class: "muted" }, "no run windows");
  return names.map((n) => el("span", { class: "emg-run-chip" }, `${n}: `, el("strong", {}, fmt(r.summary[n][GLOBAL], 2))));
}

async function loadImports() {
  const pid = participantSelect.value;
  $("#imports-who").textContent = pid ? `— ${participantSelect.selectedOptions[0]?.textContent ?? ""}` : "";
  if (!pid || studyId === null) {
    imports = [];
    importsBody.replaceChildren(el("tr", {}, el("td", { colspan: "7", class: "muted" }, "Choose a participant to see their imports.")));
    figure.hidden = true;
    return;
  }
  try {
    imports = await api(`/emg/imports?study_id=${studyId}&participant_id=${pid}`);
    showNotice(importsError, "", null, null);
  } catch (err) {
    showNotice(importsError, "error", "The imports could not be loaded.", err.message);
    return;
  }
  imports.sort((a, b) => b.id - a.id); // newest first
  if (!imports.length) {
    importsBody.replaceChildren(el("tr", {}, el("td", { colspan: "7", class: "muted" }, "No EMG imports for this participant yet: upload a recording above.")));
    figure.hidden = true;
    return;
  }
  if (!imports.some((r) => r.id === selectedId)) selectedId = imports[0].id;
  importsBody.replaceChildren(
    ...imports.map((r) =>
      el(
        "tr",
        { "data-import-id": String(r.id), class: r.id === selectedId ? "selected" : null },
        el("td", {}, fmtDate(r.created_at)),
        el("td", { class: "emg-file-name" }, r.source_name),
        el("td", { class: "num" }, `${fmt(r.rate_hz, 0)} Hz`),
        el("td", {}, r.muscles.join(", ")),
        el("td", {}, r.mvc_source === "mvc recording" ? "MVC recording" : "experiment maximum"),
        el("td", {}, runActivity(r)),
        el("td", {}, el("button", { type: "button", class: "btn btn-small", "aria-pressed": String(r.id === selectedId), onclick: () => showImport(r.id) }, r.id === selectedId ? "Shown" : "Show plot")),
      ),
    ),
  );
  showPlot();
}

function showImport(id) {
  selectedId = id;
  for (const tr of importsBody.querySelectorAll("tr[data-import-id]")) {
    const on = Number(tr.dataset.importId) === id;
    tr.classList.toggle("selected", on);
    const b = tr.querySelector("button");
    b.setAttribute("aria-pressed", String(on));
    b.textContent = on ? "Shown" : "Show plot";
  }
  showPlot();
}

function showPlot() {
  const r = imports.find((x) => x.id === selectedId);
  if (!r) {
    figure.hidden = true;
    return;
  }
  figure.hidden = false;
  plotImg.src = `${API}/emg/imports/${r.id}/plot.png`;
  const by =
    r.mvc_source === "mvc recording"
      ? "the participant's maximum voluntary contraction (MVC) of that muscle, from a separate MVC recording"
      : "the largest value of that muscle's envelope in this recording (the experiment's maximum, as paper 001 when no MVC recording was made)";
  plotCaption.textContent =
    `${r.source_name}: each muscle's RMS envelope (band-pass 20–450 Hz, 100 ms window) divided by ${by}, so 1 is that level. ` +
    `The black line is the global activity, the mean of the normalised muscles; the shaded bands are the run windows, on the session clock.`;
}

// ---- comparing two runs over the study's participants ----
async function loadRunNames() {
  if (studyId === null) return;
  let all = [];
  try {
    all = await api(`/emg/imports?study_id=${studyId}`);
  } catch {
    return;
  }
  const names = [...new Set(all.flatMap((r) => Object.keys(r.summary)))];
  const muscles = [...new Set(all.flatMap((r) => r.muscles))];
  const keepA = runA.value;
  const keepB = runB.value;
  const keepM = muscleSelect.value;
  const opts = () => (names.length ? names.map((n) => el("option", { value: n }, n)) : [el("option", { value: "" }, "no runs imported yet")]);
  runA.replaceChildren(...opts());
  runB.replaceChildren(...opts());
  runA.value = names.includes(keepA) ? keepA : names[0] ?? "";
  runB.value = names.includes(keepB) ? keepB : names[1] ?? names[0] ?? "";
  muscleSelect.replaceChildren(el("option", { value: GLOBAL }, "global activity"), ...muscles.map((m) => el("option", { value: m }, m)));
  muscleSelect.value = [GLOBAL, ...muscles].includes(keepM) ? keepM : GLOBAL;
  $("#compare").disabled = names.length < 2;
}

const fmtP = (p) => (p < 0.001 ? "< 0.001" : fmt(p, 3));

$("#compare").addEventListener("click", async () => {
  showNotice(compareError, "", null, null);
  compareResult.hidden = true;
  const a = runA.value;
  const b = runB.value;
  if (!a || !b || a === b) return showNotice(compareError, "error", "Choose two different runs.", null);
  const q = new URLSearchParams({ run_a: a, run_b: b, muscle: muscleSelect.value, study_id: String(studyId) });
  let c;
  try {
    c = await api(`/emg/compare?${q}`);
  } catch (err) {
    return showNotice(compareError, "error", "The runs could not be compared.", err.message);
  }
  const what = c.muscle === GLOBAL ? "Global activity" : `The ${c.muscle}'s activity`;
  const test = c.test === "wilcoxon" ? "Wilcoxon signed-rank" : "paired t-test";
  const stats = `(${test}, p = ${fmtP(c.p_value)}, n = ${c.n})`;
  const dir = c.mean_difference < 0 ? "lower" : c.mean_difference > 0 ? "higher" : "the same";
  let text =
    dir === "the same"
      ? `${what} was the same in “${b}” as in “${a}” ${stats}.`
      : `${what} was ${dir} in “${b}” than in “${a}” ${stats}`;
  if (dir !== "the same") text += c.p_value < 0.05 ? "; the difference is significant at the 5 % level." : "; the difference is not significant at the 5 % level.";
  $("#compare-sentence").textContent = text;
  $("#c-test").textContent = test;
  $("#c-stat").textContent = c.statistic === null ? (c.mean_difference < 0 ? "−∞ (every participant changed by the same amount)" : "∞ (every participant changed by the same amount)") : fmt(c.statistic, 3);
  $("#c-p").textContent = fmtP(c.p_value);
  $("#c-mean-a").textContent = `${fmt(c.mean_a, 3)} (${a})`;
  $("#c-mean-b").textContent = `${fmt(c.mean_b, 3)} (${b})`;
  $("#c-diff").textContent = fmt(c.mean_difference, 3);
  $("#c-n").textContent = String(c.n);
  compareResult.hidden = false;
});

init();
