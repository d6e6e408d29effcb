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
// Why samples were not taken, in plain words, and what share of all samples is usual.
// Blinks: 10-20 a minute (Bentivoglio et al. 1997) lose the pupil for 0.1-0.4 s each
// (Caffier et al. 2003), 2-13 % of the time, and low-cost trackers lose about 1 % of frames
// per eye besides. Every blink or lost frame also costs 0.1 s either side (the lid moves
// the pupil's centre): 0.2 s each, up to about a quarter of the samples when frames are
// lost in short bursts. Smooth pursuit of the marker (about 13 deg/s) needs few catch-up
// jumps. Above ``usual`` the line says what to check.
const REASONS = {
  pupil_invalid: {
    label: "pupil not found",
    means: "the camera did not find one or both pupils: the eyes were closed (a blink) or a pupil was out of view",
    usual: 0.15,
    check: "Check the eye cameras' view and lighting, and that the participant's head stays in place.",
  },
  blink_edge: {
    label: "just before or after a blink",
    means: "for 0.1 s either side of a blink or a lost camera frame the lid moves over the pupil and shifts its centre, so these samples are dropped too",
    usual: 0.25,
    check: "The cameras lose many frames: check their view and lighting.",
  },
  saccade: {
    label: "fast eye movement",
    means: "the eye jumped instead of following the marker smoothly (a catch-up jump, or a reflection taken for the pupil), so it did not show where the marker was",
    usual: 0.05,
    check: "Check the participant can see the marker all along the path and follows it calmly.",
  },
  no_marker: {
    label: "no marker position",
    means: "the marker's position was not known at that moment (its tracking had a gap)",
    usual: 0.01,
    check: "Check the marker source on the Devices page.",
  },
  outlier: {
    label: "outliers",
    means: "far from where the pupils said the marker was",
    usual: 0.05,
    check: "Check the participant kept looking at the marker.",
  },
  rate_limit: {
    label: "skipped to keep points 0.1 s apart",
    means: "not a quality problem: neighbouring camera frames carry the same information, so at most 10 points a second are kept",
    usual: 1,
    check: "",
  },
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

// Start, cancel and redo change the run. A progress poll sent before one of them answers
// with the state before it: its answer is dropped, or it would undo what the action showed
// (a cancelled run shown running, a finished result shown again after Redo).
let actionSeq = 0;
let acting = 0;

async function act(fn) {
  acting += 1;
  actionSeq += 1;
  try {
    return await fn();
  } finally {
    actionSeq += 1;
    acting -= 1;
  }
}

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
  lastActive = active;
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
  $("#accepted").textContent = p.state === "idle" ? "–" : count(p.accepted_points ?? 0);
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

const count = (n) => Number(n).toLocaleString("en-GB");

// Rejected samples by reason, one per line with its share of all the samples the cameras
// gave, what it means and whether that share is usual; samples skipped only to space the
// points out are not a quality problem and are listed last, muted.
export function rejectedLines(accepted, rejected) {
  const entries = Object.entries(rejected || {}).filter(([, n]) => n > 0);
  const total = (accepted || 0) + entries.reduce((sum, [, n]) => sum + n, 0);
  entries.sort(([a, na], [b, nb]) => (a === "rate_limit") - (b === "rate_limit") || nb - na);
  return {
    total,
    lines: entries.map(([reason, n]) => {
      const r = REASONS[reason] || { label: reason.replaceAll("_", " "), means: "", usual: 1, check: "" };
      const share = total ? n / total : 0;
      return { reason, n, share, label: r.label, means: r.means, usual: share <= r.usual, usualMax: r.usual, check: r.check };
    }),
  };
}

function sharePct(x) {
  return x < 0.01 && x > 0 ? "under 1 %" : `${Math.round(100 * x)} %`;
}

function renderRejected(p) {
  const box = $("#rejected");
  const { total, lines } = rejectedLines(p.accepted_points, p.rejected);
  if (!lines.length) {
    box.textContent = p.state === "idle" ? "–" : "none";
    return;
  }
  box.replaceChildren(
    el("div", { class: "small muted" }, `of ${count(total)} camera samples${ACTIVE.has(p.state) ? " so far" : ""} (each a pair of pupil positions):`),
    el(
      "ul",
      { style: "margin:0.2rem 0 0;padding:0;list-style:none" },
      lines.map((l) => {
        const verdict =
          l.reason === "rate_limit"
            ? null
            : l.usual
              ? el("span", { class: "badge badge-ok", "data-verdict": "usual" }, `usual (up to ${Math.round(100 * l.usualMax)} %)`)
              : el("span", { class: "badge badge-pending", "data-verdict": "high" }, `more than usual (over ${Math.round(100 * l.usualMax)} %)`);
        return el(
          "li",
          { class: l.reason === "rate_limit" ? "muted small" : "", "data-reason": l.reason, style: "margin-bottom:0.35rem" },
          el("span", {}, el("strong", {}, count(l.n)), ` (${sharePct(l.share)}) ${l.label} `, verdict),
          el("div", { class: "small muted" }, `${l.means.charAt(0).toUpperCase()}${l.means.slice(1)}.${l.usual ? "" : ` ${l.check}`}`),
        );
      }),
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
    const redo =
      cal.inputs === "pupil+head"
        ? "Redo it: ask the participant to move their head a little (a few cm, a few degrees) now and then while following the path, as the head's geometry is learnt from that movement, and check on the Devices page that the head pose source tracks the head."
        : "Redo it: check the participant's head is still and they can see the marker throughout.";
    showNotice(box, "error", `Poor calibration: ${fmt(v)} cm mean 3-D error on the still points.`, redo);
  }
}

async function showResults(id) {
  shownCalibrationId = id;
  let cal;
  try {
    cal = await api(`/calibrations/${id}`);
  } catch (err) {
    if (shownCalibrationId === id) shownCalibrationId = null;
    showNotice(runMessage, "error", "The result could not be loaded.", err.message);
    return;
  }
  // A new run started while the result loaded: it is not this page's result any more.
  if (shownCalibrationId !== id) return;
  results.hidden = false;
  results.dataset.calibrationId = String(cal.id);
  const b = cal.baseline;
  metricsTable($("#table-split"), cal.split, b ? b.split : undefined, cal.method);
  metricsTable($("#table-validation"), cal.validation, b ? b.validation : undefined, cal.method);
  $("#result-meta").textContent = `Calibration #${cal.id} · ${METHOD_LABEL[cal.method] || cal.method} · ${fmtDate(cal.created_at)}`;
  $("#result-points").textContent = pointsText(cal);
  $("#result-inputs").textContent = inputsText(cal);
  renderStatus(cal);
  advice(cal);
  const bust = `?v=${cal.id}`;
  $("#plot-tvp").src = (cal.plots?.true_vs_predicted || `/api/v1/calibrations/${cal.id}/plots/true_vs_predicted.png`) + bust;
  $("#plot-hist").src = (cal.plots?.histogram || `/api/v1/calibrations/${cal.id}/plots/histogram.png`) + bust;
  lastParticipant = cal.participant_id;
  lastMethod = cal.method;
}

const plural = (n, one, many) => `${count(n)} ${n === 1 ? one : many}`;

// What the model maps, in the clinician's words: glints (the LED's reflections) let the
// calibration follow a head that drifts; pupils alone do not.
export function inputsText(cal) {
  const share = typeof cal.glint_share === "number" ? `${Math.round(100 * cal.glint_share)} %` : null;
  if (cal.inputs === "pupil+head") {
    return "Inputs: pupils and the head pose; the head's movement, measured by the head pose source, is taken out, so the cursor follows a head that moves.";
  }
  if (cal.inputs === "pupil+cr") {
    return `Inputs: pupils and glints (glints found in ${share ?? "most"} of the frames); head drift is measured by the glints and taken out.`;
  }
  if (share !== null && cal.glint_share > 0) {
    return `Inputs: pupils alone; glints were found in only ${share} of the frames, too few to measure head drift. Check the eye cameras' IR lights.`;
  }
  return "Inputs: pupils alone (this tracker reports no glints); keep the head still in the chin rest.";
}

// Every count of points the page shows, and how each leads to the next: the progress's
// "accepted" count, the fit's own selection, the outliers it removed, the 70/30 split.
export function pointsText(cal) {
  const c = cal.points;
  if (!c) return `${count(cal.n_points)} points selected for the fit.`;
  const parts = [];
  const selected = plural(c.selected, "point", "points");
  if (c.accepted_during_run === null || c.accepted_during_run === undefined) {
    parts.push(`${selected} selected for the fit`);
  } else if (c.accepted_during_run === c.selected) {
    parts.push(`${plural(c.accepted_during_run, "point", "points")} accepted during the run, all of them selected for the fit`);
  } else {
    const lag = typeof cal.lag_s === "number" ? ` (${Math.round(1000 * cal.lag_s)} ms)` : "";
    parts.push(
      `${plural(c.accepted_during_run, "point", "points")} accepted during the run; ${count(c.selected)} selected for the fit, ` +
        `re-checked with the marker's lag the fit measured${lag} and this recording's own limit for fast eye movements`,
    );
  }
  if (c.fitted < c.selected) parts.push(`the model was fitted on a random ${count(c.fitted)} of them`);
  parts.push(
    c.outliers
      ? `${count(c.used)} used after removing ${plural(c.outliers, "outlier", "outliers")} (far from where the pupils said the marker was)`
      : `all ${count(c.used)} used, no outliers`,
  );
  return `Points: ${parts.join("; ")}. The 70/30 split trains on ${count(c.split_train)} and scores the other ${count(c.split_test)}.`;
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

// The participant's newest calibration when nobody has decided on it yet, else null.
async function pendingCalibration(participantId) {
  const list = await api(`/participants/${participantId}/calibrations`);
  const latest = list.reduce((a, c) => (a === null || c.id > a.id ? c : a), null);
  return latest && latest.status === "pending" ? latest : null;
}

function hideConfirm() {
  const box = $("#pending-confirm");
  box.hidden = true;
  box.replaceChildren();
}

// A result nobody has decided on is never buried under a new one (the server refuses):
// ask whether to reject it and start, or to look at it first.
function askToReplace(pending, participantId, m) {
  const box = $("#pending-confirm");
  const when = fmtDate(pending.created_at);
  const error = typeof pending.validation_mean_cm === "number" ? `, ${fmt(pending.validation_mean_cm)} cm mean error on the still points` : "";
  const yes = el("button", { type: "button", class: "btn btn-primary", id: "reject-and-start" }, "Reject it and start a new one");
  const review = el("button", { type: "button", class: "btn", id: "review-pending" }, "Keep it and review it");
  yes.addEventListener("click", async () => {
    yes.disabled = true;
    review.disabled = true;
    try {
      await act(() => api(`/calibrations/${pending.id}/reject`, { method: "POST" }));
    } catch (err) {
      yes.disabled = false;
      review.disabled = false;
      showNotice(setupError, "error", "The last calibration could not be rejected.", err.message);
      return;
    }
    hideConfirm();
    if (shownCalibrationId === pending.id) results.hidden = true;
    await start(participantId, m);
  });
  review.addEventListener("click", async () => {
    hideConfirm();
    await showResults(pending.id);
    results.scrollIntoView({ behavior: "smooth" });
  });
  box.replaceChildren(
    el("p", { style: "margin:0" }, el("strong", {}, "The last calibration is awaiting review: reject it and start a new one?")),
    el("p", { class: "small", style: "margin:0.3rem 0 0" }, `Calibration #${pending.id} (${when}${error}) has been neither accepted nor rejected. Rejecting it keeps it on record, marked rejected; it is never used for live control.`),
    el("div", { class: "row acc-confirm" }, yes, review),
  );
  box.hidden = false;
  yes.focus();
}

async function start(participantId, m) {
  showNotice(setupError, "", null, null);
  hideConfirm();
  if (!participantId) {
    showNotice(setupError, "error", "Choose a participant first.", "Pick one in the list above, or create one on the Participants page.");
    select.focus();
    return;
  }
  startBtn.disabled = true;
  let failure;
  await act(async () => {
    try {
      const p = await api("/calibration/session", { method: "POST", body: { participant_id: Number(participantId), method: m } });
      results.hidden = true;
      shownCalibrationId = null;
      renderProgress(p);
    } catch (err) {
      failure = err;
    }
  });
  if (!failure) return;
  startBtn.disabled = false;
  if (failure.status === 409) {
    let pending = null;
    try {
      pending = await pendingCalibration(participantId);
    } catch {
      pending = null;
    }
    if (pending) {
      askToReplace(pending, participantId, m);
      return;
    }
  }
  showNotice(setupError, "error", "The calibration could not start.", failure.message);
}

startBtn.addEventListener("click", () => start(select.value, method()));

cancelBtn.addEventListener("click", async () => {
  try {
    renderProgress(await act(() => api("/calibration/session/cancel", { method: "POST" })));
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
      if (cal.status === "pending") await act(() => api(`/calibrations/${id}/reject`, { method: "POST" }));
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

// "about 3 min 15 s": rounded to 5 s, never to zero.
export function aboutDuration(s) {
  const r = Math.max(5, Math.round(s / 5) * 5);
  const m = Math.floor(r / 60);
  const sec = r % 60;
  return m ? `about ${m} min${sec ? ` ${sec} s` : ""}` : `about ${sec} s`;
}

function spell(s) {
  const r = Math.round(s);
  const m = Math.floor(r / 60);
  const sec = r % 60;
  return m ? `${m} min${sec ? ` ${sec} s` : ""}` : `${sec} s`;
}

async function loadPlan() {
  let plan;
  try {
    plan = await api("/calibration/plan");
  } catch {
    return; // the page works without it; the progress shows the time left once started
  }
  const phases = [`a ${spell(plan.countdown_s)} countdown`, `${spell(plan.path_s)} following the moving marker`];
  if (plan.validation_points) phases.push(`${plural(plan.validation_points, "still point", "still points")} (${spell(plan.validation_s)} with the moves between them)`);
  phases.push(`${aboutDuration(plan.fitting_s)} of fitting`);
  const box = $("#duration");
  box.dataset.totalS = String(plan.total_s);
  box.replaceChildren(
    "With the current settings a calibration takes ",
    el("strong", { id: "duration-total" }, aboutDuration(plan.total_s)),
    `: ${phases.join(", ")}.`,
    plan.time_scale && plan.time_scale !== 1 ? ` The simulation runs ${plan.time_scale}× faster than real time; these are real minutes and seconds, the progress below counts simulated ones.` : "",
  );
  box.hidden = false;
}

// What the calibration has to work with before Start: glints per eye, the head pose source, and
// a warning when the head moves more than those inputs tolerate (GET /calibration/inputs).
export function inputsLines(i) {
  const share = (x) => (x === null || x === undefined ? "eye not seen" : `${Math.round(100 * x)} % of frames`);
  const lines = [
    `Glints: left eye ${share(i.glint_share_left)}, right eye ${share(i.glint_share_right)}.`,
    i.head_pose_source ? `Head pose: ${i.head_pose_source}, ${fmt(i.head_pose_rate_hz, 0)} Hz.` : "No head pose source: the head's movement is not measured.",
  ];
  if (i.head_translation_mm !== null && i.head_translation_mm !== undefined)
    lines.push(`The head moved ${fmt(i.head_translation_mm, 1)} mm and ${fmt(i.head_rotation_deg, 1)}° in the last ${fmt(i.window_s, 0)} s (${i.mode_label} tolerate ${i.tolerance_mm} mm).`);
  if (i.note) lines.push(i.note);
  return lines;
}

let lastActive = false;

async function loadInputs() {
  const box = $("#inputs");
  if (lastActive) {
    box.hidden = true;
    return;
  }
  let i;
  try {
    i = await api("/calibration/inputs");
  } catch {
    box.hidden = true; // the page works without it
    return;
  }
  box.replaceChildren(
    el("p", { id: "inputs-summary" }, `Inputs: ${i.mode_label}. `, ...inputsLines(i).map((t) => `${t} `)),
    ...(i.warning ? [el("p", { class: "notice notice-warn", id: "inputs-warning", role: "alert" }, i.warning)] : []),
  );
  box.hidden = false;
}

await loadParticipants();
loadPlan();
loadInputs();
poll(loadInputs, 1000);
poll(async () => {
  if (acting) return;
  const seq = actionSeq;
  try {
    const p = await api("/calibration/session");
    if (seq === actionSeq && !acting) renderProgress(p);
  } catch (err) {
    showNotice(runMessage, "error", "Progress is not available.", err.message);
  }
}, 500);
