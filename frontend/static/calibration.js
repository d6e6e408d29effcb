// Calibration wizard: set up, live progress, results (tables and plots), accept or redo.
import { api, el, fmt, fmtDate, fmtDuration, fillParticipantSelect, pct, poll, sentence, showNotice, $ } from "./api.js";

const ACTIVE = new Set(["preparing", "trajectory", "validation", "fitting"]);
const PHASE_LABEL = {
  idle: "Idle",
  preparing: "Getting ready (countdown)",
  trajectory: "Following the moving marker",
  validation: "Checking still points",
  fitting: "Fitting the model",
  done: "Finished",
  failed: "Failed",
  cancelled: "Cancelled",
};
const STEP_ORDER = ["preparing", "trajectory", "validation", "fitting", "done"];
const METHOD_LABEL = { gp: "Gaussian process", poly: "Polynomial" };
const REASON_LABEL = {
  pupil_invalid: "pupil not found (blink or lost track)",
  blink_edge: "just before or after a blink",
  saccade: "fast eye movement",
  no_marker: "no marker position",
  rate_limit: "skipped to keep points 0.1 s apart",
  outlier: "outliers",
};

const select = $("#participant");
const startBtn = $("#start");
const cancelBtn = $("#cancel");
const setupError = $("#setup-error");
const runMessage = $("#run-message");
const bar = $("#progress");
const results = $("#results");
const decision = $("#decision");
const acceptBtn = $("#accept");
const redoBtn = $("#redo");

let shownCalibrationId = null;
let lastState = null;
let lastMethod = "gp";
let lastParticipant = null;

function method() {
  return document.querySelector('input[name="method"]:checked')?.value || "gp";
}

async function loadParticipants() {
  try {
    const participants = await api("/participants");
    const fromQuery = document.body.dataset.participantId;
    fillParticipantSelect(select, participants, select.value || fromQuery || undefined);
    $("#no-participants").hidden = participants.length > 0;
  } catch (err) {
    showNotice(setupError, "error", "The participant list could not be loaded.", err.message);
  }
}

function renderProgress(p) {
  const active = ACTIVE.has(p.state);
  startBtn.disabled = active;
  select.disabled = active;
  document.querySelectorAll('input[name="method"]').forEach((r) => (r.disabled = active));
  cancelBtn.hidden = !active || p.state === "fitting";

  const idx = STEP_ORDER.indexOf(p.state);
  document.querySelectorAll("#steps li").forEach((li, i) => {
    li.classList.toggle("now", i === idx && p.state !== "done");
    li.classList.toggle("done", idx >= 0 && (i < idx || p.state === "done"));
  });
  const fraction = Math.max(0, Math.min(1, p.fraction || 0));
  bar.querySelector("div").style.width = `${(100 * fraction).toFixed(1)}%`;
  bar.setAttribute("aria-valuenow", String(Math.round(100 * fraction)));
  bar.classList.toggle("ok", p.state === "done");

  $("#phase").textContent = PHASE_LABEL[p.state] || p.state;
  if (p.state === "preparing" && p.countdown_s > 0) $("#phase").textContent += ` — starts in ${Math.ceil(p.countdown_s)} s`;
  $("#time").textContent = p.state === "idle" ? "–" : `${fmtDuration(p.elapsed_s)} / ${active ? fmtDuration(p.remaining_s) : "0:00"}`;
  $("#accepted").textContent = p.state === "idle" ? "–" : String(p.accepted_points ?? 0);
  $("#validation").textContent = validationText(p);
  renderRejected(p);
  $("#instruction").textContent = active
    ? `Participant sees: “${p.instruction || PHASE_LABEL[p.state]}”`
    : p.state === "idle"
      ? "No calibration is running. Choose a participant and press Start."
      : p.state === "done"
        ? "Finished. Review the result below."
        : "";

  if (p.state === "failed") {
    showNotice(runMessage, "error", "The calibration failed.", `${sentence(p.message) || "No reason was given."} Check the participant can see the marker, then press Start to try again.`);
  } else if (p.state === "cancelled") {
    showNotice(runMessage, "warn", "The calibration was cancelled.", `${p.message ? sentence(p.message) + " " : ""}Press Start to run it again.`);
  } else if (active && p.message) {
    showNotice(runMessage, "info", null, sentence(p.message));
  } else {
    showNotice(runMessage, "", null, null);
  }

  if (p.participant_id) lastParticipant = p.participant_id;
  if (p.method) lastMethod = p.method;
  if (p.state === "done" && p.calibration_id && p.calibration_id !== shownCalibrationId) {
    showResults(p.calibration_id);
  }
  if (ACTIVE.has(p.state) && !ACTIVE.has(lastState)) {
    results.hidden = true;
    shownCalibrationId = null;
  }
  lastState = p.state;
}

// validation_index counts the points: during validation it is the 1-based number of the point
// being held; before validation 0; after it, the total.
export function validationText(p) {
  if (!p.validation_total) return "–";
  return `${Math.max(0, Math.min(p.validation_index ?? 0, p.validation_total))} of ${p.validation_total}`;
}

// Rejected samples by reason, one per line; samples skipped only to space the points out
// are not a quality problem and are listed last, muted.
function renderRejected(p) {
  const box = $("#rejected");
  const entries = Object.entries(p.rejected || {}).filter(([, n]) => n > 0);
  if (!entries.length) {
    box.textContent = p.state === "idle" ? "–" : "none";
    return;
  }
  entries.sort(([a, na], [b, nb]) => (a === "rate_limit") - (b === "rate_limit") || nb - na);
  box.replaceChildren(
    el(
      "ul",
      { style: "margin:0;padding:0;list-style:none" },
      entries.map(([r, n]) => el("li", { class: r === "rate_limit" ? "muted small" : "", "data-reason": r }, `${n} ${REASON_LABEL[r] || r.replaceAll("_", " ")}`)),
    ),
  );
}

function cell(m, key) {
  if (!m) return "–";
  switch (key) {
    case "x":
    case "y":
    case "z": {
      const i = { x: 0, y: 1, z: 2 }[key];
      return `${fmt(m.mae_cm?.[i])} ± ${fmt(m.sd_cm?.[i])}`;
    }
    case "euclid":
      return `${fmt(m.euclid_mean_cm)} ± ${fmt(m.euclid_sd_cm)}`;
    case "over4":
      return `${pct(m.share_over_4cm)} (${m.n_over_4cm ?? "–"})`;
    case "outside95":
      return m.n_over_4cm_outside_95 === null || m.n_over_4cm_outside_95 === undefined
        ? "no interval"
        : `${m.n_over_4cm_outside_95} of ${m.n_over_4cm ?? "–"}`;
    case "n":
      return String(m.n_points ?? "–");
    default:
      return "–";
  }
}

const ROWS = [
  ["x", "x, left–right (cm)"],
  ["y", "y, depth (cm)"],
  ["z", "z, up–down (cm)"],
  ["euclid", "3-D distance (cm)"],
  ["over4", "Errors over 4 cm"],
  ["outside95", "…of those outside the 95 % interval"],
  ["n", "Points scored"],
];

function metricsTable(table, mine, baseline, methodName) {
  const cols = [METHOD_LABEL[methodName] || methodName];
  if (baseline !== undefined) cols.push("Polynomial baseline");
  table.replaceChildren(
    el("thead", {}, el("tr", {}, el("th", {}, "Measure"), ...cols.map((c) => el("th", { class: "num" }, c)))),
    el(
      "tbody",
      {},
      ROWS.map(([key, label]) =>
        el("tr", { "data-metric": key }, el("td", {}, label), el("td", { class: "num" }, cell(mine, key)), baseline !== undefined ? el("td", { class: "num" }, cell(baseline, key)) : null),
      ),
    ),
  );
}

function advice(cal) {
  const v = cal.validation?.euclid_mean_cm;
  const box = $("#result-advice");
  if (typeof v !== "number") {
    showNotice(box, "", null, null);
  } else if (v <= 2.5) {
    showNotice(box, "ok", `Good calibration: ${fmt(v)} cm mean 3-D error on the still points.`, "Accept it to use it for live control.");
  } else if (v <= 4) {
    showNotice(box, "warn", `Usable calibration: ${fmt(v)} cm mean 3-D error on the still points.`, "Accept it, or redo it if the participant moved or lost the marker.");
  } else {
    showNotice(box, "error", `Poor calibration: ${fmt(v)} cm mean 3-D error on the still points.`, "Redo it: check the participant's head is still and they can see the marker throughout.");
  }
}

async function showResults(id) {
  shownCalibrationId = id;
  let cal;
  try {
    cal = await api(`/calibrations/${id}`);
  } catch (err) {
    shownCalibrationId = null;
    showNotice(runMessage, "error", "The result could not be loaded.", err.message);
    return;
  }
  results.hidden = false;
  results.dataset.calibrationId = String(cal.id);
  const b = cal.baseline;
  metricsTable($("#table-split"), cal.split, b ? b.split : undefined, cal.method);
  metricsTable($("#table-validation"), cal.validation, b ? b.validation : undefined, cal.method);
  $("#result-meta").textContent = `Calibration #${cal.id} · ${METHOD_LABEL[cal.method] || cal.method} · ${fmtDate(cal.created_at)} · ${cal.n_points} training points`;
  renderStatus(cal);
  advice(cal);
  const bust = `?v=${cal.id}`;
  $("#plot-tvp").src = (cal.plots?.true_vs_predicted || `/api/v1/calibrations/${cal.id}/plots/true_vs_predicted.png`) + bust;
  $("#plot-hist").src = (cal.plots?.histogram || `/api/v1/calibrations/${cal.id}/plots/histogram.png`) + bust;
  lastParticipant = cal.participant_id;
  lastMethod = cal.method;
}

function renderStatus(cal) {
  const label = { pending: "Awaiting your decision", accepted: "Accepted", rejected: "Rejected" }[cal.status] || cal.status;
  $("#result-status").replaceChildren(el("span", { class: `badge badge-${cal.status}` }, label));
  acceptBtn.disabled = cal.status === "accepted";
  if (cal.status === "accepted") {
    decision.replaceChildren(
      el("span", {}, "In use for live control. "),
      el("a", { class: "btn btn-primary btn-small", href: `/control?participant_id=${cal.participant_id}`, id: "go-control" }, "Go to live control →"),
    );
  } else if (cal.status === "rejected") {
    decision.textContent = "Rejected: it will not be used. Press Redo to calibrate again.";
  } else {
    decision.textContent = "";
  }
}

async function start(participantId, m) {
  showNotice(setupError, "", null, null);
  if (!participantId) {
    showNotice(setupError, "error", "Choose a participant first.", "Pick one in the list above, or create one on the Participants page.");
    select.focus();
    return;
  }
  startBtn.disabled = true;
  try {
    const p = await api("/calibration/session", { method: "POST", body: { participant_id: Number(participantId), method: m } });
    results.hidden = true;
    shownCalibrationId = null;
    renderProgress(p);
  } catch (err) {
    startBtn.disabled = false;
    showNotice(setupError, "error", "The calibration could not start.", err.message);
  }
}

startBtn.addEventListener("click", () => start(select.value, method()));

cancelBtn.addEventListener("click", async () => {
  try {
    renderProgress(await api("/calibration/session/cancel", { method: "POST" }));
  } catch (err) {
    showNotice(setupError, "error", "The calibration could not be cancelled.", err.message);
  }
});

$("#open-participant").addEventListener("click", () => {
  const w = window.open("/calibration/participant", "vergence-participant", "popup,width=1100,height=760");
  if (!w) {
    showNotice(setupError, "warn", "The browser blocked the new window.", "Allow pop-ups for this page, or open /calibration/participant on the participant's screen.");
  }
});

acceptBtn.addEventListener("click", async () => {
  const id = shownCalibrationId;
  if (!id) return;
  acceptBtn.disabled = true;
  try {
    await api(`/calibrations/${id}/accept`, { method: "POST" });
    renderStatus(await api(`/calibrations/${id}`));
    await loadParticipants();
  } catch (err) {
    acceptBtn.disabled = false;
    showNotice($("#result-advice"), "error", "The calibration could not be accepted.", err.message);
  }
});

redoBtn.addEventListener("click", async () => {
  const id = shownCalibrationId;
  try {
    if (id) {
      const cal = await api(`/calibrations/${id}`);
      if (cal.status === "pending") await api(`/calibrations/${id}/reject`, { method: "POST" });
    }
  } catch (err) {
    showNotice($("#result-advice"), "error", "The calibration could not be rejected.", err.message);
    return;
  }
  const pid = lastParticipant || select.value;
  if (pid) select.value = String(pid);
  const m = lastMethod || method();
  const radio = document.querySelector(`input[name="method"][value="${m}"]`);
  if (radio) radio.checked = true;
  window.scrollTo({ top: 0, behavior: "smooth" });
  await start(pid, m);
});

await loadParticipants();
poll(async () => {
  try {
    renderProgress(await api("/calibration/session"));
  } catch (err) {
    showNotice(runMessage, "error", "Progress is not available.", err.message);
  }
}, 500);
