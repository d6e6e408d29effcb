// Gaze-assisted reaching (paper 001): the study, its gaze-button layout editor, a run on the
// rig with its live view, the emergency stop (button, Space, Escape), an audio confirmation
// of every selection, and the stored results as plots.
import { api, bindEmergencyStopKeys, el, fmt, fmtDate, pct, poll, showNotice, $ } from "./api.js";

const SVG_NS = "http://www.w3.org/2000/svg";
const SUBROUTINE = { 1: "without robot support", 2: "with robot support", 3: "with support and learning" };
const SUB_COLOUR = { 1: "#7a8797", 2: "#2c6eaa", 3: "#1e7d4f" };
const ACTION = {
  learn: { label: "Learning (L)", fill: "#dbe8f6", stroke: "#2c6eaa", text: "#1f5688" },
  stop: { label: "Stop (S)", fill: "#fbe3e1", stroke: "#c62828", text: "#8e1c1c" },
  rest: { label: "Resting position (RP)", fill: "#e0f2e8", stroke: "#1e7d4f", text: "#155a38" },
  custom: { label: "Custom", fill: "#efe6f8", stroke: "#7b4bb7", text: "#57308a" },
};
const MIN_SIZE_PX = 20;
const DEFAULT_DWELL_S = 1.0; // ButtonLayout's DEFAULT_DWELL_S
const POLL_MS = 200; // 5 Hz

// ---- small helpers ----
function svgEl(tag, attrs = {}, ...children) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

// Python's round(): halves to even, so the paper's layout matches ButtonLayout.paper_default.
function pyRound(x) {
  const f = Math.floor(x);
  const d = x - f;
  if (d > 0.5) return f + 1;
  if (d < 0.5) return f;
  return f % 2 === 0 ? f : f + 1;
}

const clamp = (v, lo, hi) => Math.min(Math.max(v, lo), hi);

function canonButton(b) {
  return { name: b.name, action: b.action, x_px: b.x_px, y_px: b.y_px, width_px: b.width_px, height_px: b.height_px, dwell_s: b.dwell_s };
}

function canonLayout(l) {
  return { plane_size_px: [l.plane_size_px[0], l.plane_size_px[1]], buttons: l.buttons.map(canonButton) };
}

const layoutKey = (l) => JSON.stringify(canonLayout(l));

// L, S and RP along the bottom of the plane, as ButtonLayout.paper_default (backend/control/buttons.py).
function paperLayout([w, h]) {
  const bw = pyRound(w / 6);
  const bh = pyRound(h / 8);
  const mx = pyRound(w / 12);
  const my = pyRound(h / 48);
  const y = h - my - bh;
  const b = (name, action, x) => ({ name, action, x_px: x, y_px: y, width_px: bw, height_px: bh, dwell_s: DEFAULT_DWELL_S });
  return { plane_size_px: [w, h], buttons: [b("L", "learn", mx), b("S", "stop", pyRound((w - bw) / 2)), b("RP", "rest", w - mx - bw)] };
}

function overlaps(a, b) {
  return a.x_px < b.x_px + b.width_px && b.x_px < a.x_px + a.width_px && a.y_px < b.y_px + b.height_px && b.y_px < a.y_px + a.height_px;
}

// The server's rule (no lit target near a gaze button): the target's centre inside the button
// grown by the target's radius on every side.
function rectTouchesCircle(r, c) {
  return r.x_px - c.radius_px < c.x_px && c.x_px < r.x_px + r.width_px + c.radius_px && r.y_px - c.radius_px < c.y_px && c.y_px < r.y_px + r.height_px + c.radius_px;
}

// ---- elements ----
const studySelect = $("#study");
const newStudyInput = $("#new-study");
const studyError = $("#study-error");
const layoutSvg = $("#layout-svg");
const layoutStatus = $("#layout-status");
const layoutError = $("#layout-error");
const formEmpty = $("#form-empty");
const formFields = $("#form-fields");
const fName = $("#b-name");
const fAction = $("#b-action");
const fDwell = $("#b-dwell");
const fDwellError = $("#b-dwell-error");
const fGeom = { x_px: $("#b-x"), y_px: $("#b-y"), width_px: $("#b-w"), height_px: $("#b-h") };
const deleteBtn = $("#delete-button");
const discardBtn = $("#discard-layout");
const participantSelect = $("#participant");
const startBtn = $("#start");
const stopBtn = $("#stop");
const estopBtn = $("#estop");
const resetBtn = $("#estop-reset");
const runError = $("#run-error");
const banner = $("#state-banner");
const liveSvg = $("#live-svg");
const selLog = $("#selections");
const audioHint = $("#audio-hint");

// ---- page state ----
let studies = [];
let studyId = null;
let workspace = null; // the server's answer: plane, stored layout, targets
let layout = null; // the layout being edited
let savedKey = null; // the stored (or default) layout, to tell unsaved changes
let selected = -1; // index into layout.buttons
let drag = null;
let justSaved = false;
let participants = [];
let runLayout = null; // the layout the running run uses (the saved one when it started)
let lastState = null;
let lastSavedId;
let beeps = 0;
const flashes = new Map(); // button name -> time until it is drawn highlighted
const gazeTrail = [];

const dirty = () => layout !== null && layoutKey(layout) !== savedKey;

// =====================================================================================
// Studies
// =====================================================================================
async function loadStudies(chooseId) {
  studies = await api("/studies");
  // The default study first, then the others in the order they were created.
  studies.sort((a, b) => (a.name === "default" ? -1 : b.name === "default" ? 1 : a.id - b.id));
  studySelect.replaceChildren(...studies.map((s) => el("option", { value: String(s.id) }, s.name === "default" ? "default (the console's own study)" : s.name)));
  const want = chooseId ?? studyId ?? studies[0]?.id;
  if (want !== undefined && want !== null) studySelect.value = String(want);
}

studySelect.addEventListener("change", async () => {
  const next = Number(studySelect.value);
  if (dirty() && !window.confirm("The gaze-button layout has unsaved changes. Switch study and lose them?")) {
    studySelect.value = String(studyId);
    return;
  }
  await selectStudy(next);
});

async function selectStudy(id) {
  studyId = id;
  studySelect.value = String(id);
  await loadWorkspace();
  await loadResults();
}

$("#create-study").addEventListener("click", async () => {
  const name = newStudyInput.value.trim();
  showNotice(studyError, "", null, null);
  if (!name) {
    showNotice(studyError, "error", "Type a name for the new study first.", "For example the project and the season, such as “Pilot spring 2025”.");
    newStudyInput.focus();
    return;
  }
  if (dirty() && !window.confirm("The gaze-button layout has unsaved changes. Create and switch to the new study and lose them?")) return;
  try {
    const s = await api("/studies", { method: "POST", body: { name } });
    newStudyInput.value = "";
    await loadStudies(s.id);
    await selectStudy(s.id);
    showNotice(studyError, "ok", `Study “${s.name}” created.`, "It starts with the paper's gaze-button layout; change it below and press Save layout.");
  } catch (err) {
    showNotice(studyError, "error", "The study could not be created.", err.message);
  }
});
newStudyInput.addEventListener("keydown", (ev) => {
  if (ev.key === "Enter") $("#create-study").click();
});

// =====================================================================================
// The layout editor
// =====================================================================================
async function loadWorkspace() {
  try {
    workspace = await api(`/reaching/workspace?study_id=${studyId}`);
  } catch (err) {
    showNotice(layoutError, "error", "The workspace could not be loaded.", `${err.message} Reload the page to try again.`);
    return;
  }
  layout = canonLayout(workspace.layout);
  savedKey = layoutKey(layout);
  selected = -1;
  justSaved = false;
  const [w, h] = workspace.plane_size_px;
  for (const svg of [layoutSvg, liveSvg]) {
    svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
    svg.style.aspectRatio = `${w} / ${h}`;
  }
  showNotice(layoutError, "", null, null);
  renderEditor();
  renderForm();
  renderPlane();
  if (!lastState?.running) renderLive(lastState);
}

const planeStatus = $("#plane-status");
const planeError = $("#plane-error");
const measureBtn = $("#measure-plane");

function renderPlane() {
  if (!workspace) return;
  planeStatus.textContent = workspace.plane_measured
    ? `Measured ${fmtDate(workspace.plane_measured_at)}: the touched corners fit a ${workspace.plane_size_cm[0]} × ${workspace.plane_size_cm[1]} cm rectangle to ${fmt(workspace.plane_rms_mm, 1)} mm (RMS).`
    : "Not measured for this study: the rig's nominal placement is used. Measure it before the first run.";
}

measureBtn.addEventListener("click", async () => {
  measureBtn.disabled = true;
  const label = measureBtn.textContent;
  measureBtn.textContent = "Touching the corners…";
  showNotice(planeError, "", null, null);
  try {
    const fit = await api(`/reaching/plane/measure?study_id=${studyId}`, { method: "POST" });
    await loadWorkspace();
    const worst = Math.max(...fit.errors_mm);
    if (worst > 5) {
      showNotice(planeError, "warn", `One corner is ${fmt(worst, 1)} mm off the fitted rectangle.`, "Touch the corners again, more carefully, and measure once more.");
    }
  } catch (err) {
    showNotice(planeError, "error", "The plane could not be measured.", err.message);
  } finally {
    measureBtn.disabled = false;
    measureBtn.textContent = label;
  }
});

function planeBase(svg, lit) {
  const [w, h] = workspace.plane_size_px;
  const step = 128;
  const grid = [];
  for (let x = step; x < w; x += step) grid.push(svgEl("line", { x1: x, y1: 0, x2: x, y2: h, class: "plane-grid" }));
  for (let y = step; y < h; y += step) grid.push(svgEl("line", { x1: 0, y1: y, x2: w, y2: y, class: "plane-grid" }));
  svg.append(svgEl("rect", { x: 0, y: 0, width: w, height: h, class: "plane-bg" }), ...grid);
  for (const t of workspace.targets) {
    const on = t.name === lit;
    svg.append(
      svgEl(
        "g",
        { class: `plane-target${on ? " lit" : ""}`, "data-target": t.name },
        on ? svgEl("circle", { cx: t.x_px, cy: t.y_px, r: t.radius_px * 1.45, class: "halo" }) : null,
        svgEl("circle", { cx: t.x_px, cy: t.y_px, r: t.radius_px }),
        svgEl("text", { x: t.x_px, y: t.y_px, "dominant-baseline": "central", "text-anchor": "middle" }, t.name),
      ),
    );
  }
}

function buttonShape(b, i, { editable, isSelected, flash }) {
  const a = ACTION[b.action] || ACTION.custom;
  const fontSize = clamp(Math.min(b.height_px * 0.42, b.width_px * 0.34), 12, 44);
  const showDwell = editable && b.height_px > 50;
  const g = svgEl(
    "g",
    {
      class: `gbtn${isSelected ? " selected" : ""}${flash ? " flash" : ""}`,
      "data-index": i,
      "data-name": b.name,
      "data-action": b.action,
      tabindex: editable ? 0 : null,
      role: editable ? "button" : null,
      "aria-label": `${b.name || "(no name)"}: ${a.label}, left ${b.x_px}, top ${b.y_px}, ${b.width_px} by ${b.height_px} px, dwell ${b.dwell_s} s`,
    },
    svgEl("rect", { x: b.x_px, y: b.y_px, width: b.width_px, height: b.height_px, rx: 6, fill: flash ? a.stroke : a.fill, stroke: a.stroke, class: "gbtn-rect" }),
    svgEl("text", { x: b.x_px + b.width_px / 2, y: b.y_px + b.height_px / 2 - (showDwell ? fontSize * 0.18 : 0), "text-anchor": "middle", "dominant-baseline": "central", "font-size": fontSize, fill: flash ? "#fff" : a.text, class: "gbtn-name" }, b.name),
    showDwell
      ? svgEl("text", { x: b.x_px + b.width_px / 2, y: b.y_px + b.height_px / 2 + fontSize * 0.62, "text-anchor": "middle", "dominant-baseline": "central", "font-size": clamp(fontSize * 0.45, 11, 18), fill: flash ? "#fff" : a.text, class: "gbtn-dwell" }, `${fmt(Number(b.dwell_s), 1)} s`)
      : null,
  );
  if (editable) {
    const hs = 22;
    g.append(svgEl("rect", { x: b.x_px + b.width_px - hs, y: b.y_px + b.height_px - hs, width: hs, height: hs, rx: 3, class: "gbtn-handle", fill: a.stroke, "aria-hidden": "true" }));
  }
  return g;
}

function renderEditor() {
  if (!workspace || !layout) return;
  const hadFocus = layoutSvg.contains(document.activeElement);
  layoutSvg.replaceChildren();
  planeBase(layoutSvg, null);
  layout.buttons.forEach((b, i) => layoutSvg.append(buttonShape(b, i, { editable: true, isSelected: i === selected })));
  if (hadFocus && selected >= 0) layoutSvg.querySelector(`.gbtn[data-index="${selected}"]`)?.focus({ preventScroll: true });
  $("#layout-legend").replaceChildren(
    ...Object.values(ACTION).map((a) => el("span", {}, el("span", { class: "legend-dot", style: `background:${a.stroke}` }), a.label)),
    el("span", {}, el("span", { class: "legend-dot legend-ring" }), "lit push-button (not editable)"),
  );
  updateLayoutStatus();
}

function updateLayoutStatus() {
  let text;
  let cls;
  if (dirty()) {
    text = "Unsaved changes";
    cls = "badge-pending";
    justSaved = false;
  } else if (justSaved) {
    text = "Saved";
    cls = "badge-ok";
  } else if (workspace?.stored) {
    text = "Saved layout of this study";
    cls = "badge-ok";
  } else {
    text = "The paper's layout (not yet saved for this study)";
    cls = "badge-neutral";
  }
  layoutStatus.className = `badge ${cls}`;
  layoutStatus.textContent = text;
  discardBtn.disabled = !dirty();
  deleteBtn.disabled = selected < 0;
}

function renderForm() {
  const b = layout?.buttons[selected];
  formFields.hidden = !b;
  formEmpty.hidden = Boolean(b);
  if (!b) return;
  fName.value = b.name;
  fAction.value = b.action;
  fDwell.value = String(b.dwell_s);
  fDwell.removeAttribute("aria-invalid");
  fDwellError.hidden = true;
  for (const [k, input] of Object.entries(fGeom)) {
    input.value = String(b[k]);
    input.removeAttribute("aria-invalid");
  }
}

function renderGeom() {
  const b = layout?.buttons[selected];
  if (!b) return;
  for (const [k, input] of Object.entries(fGeom)) if (document.activeElement !== input) input.value = String(b[k]);
}

function select(i) {
  selected = i;
  renderEditor();
  renderForm();
}

function changed() {
  renderEditor();
  renderGeom();
}

// -- pointer: drag to move, drag the corner handle to resize --
function toPlane(ev) {
  const pt = layoutSvg.createSVGPoint();
  pt.x = ev.clientX;
  pt.y = ev.clientY;
  const p = pt.matrixTransform(layoutSvg.getScreenCTM().inverse());
  return { x: p.x, y: p.y };
}

layoutSvg.addEventListener("pointerdown", (ev) => {
  if (ev.button !== 0 || !layout) return;
  const g = ev.target.closest?.(".gbtn");
  if (!g) {
    if (selected >= 0) select(-1);
    return;
  }
  ev.preventDefault();
  const i = Number(g.dataset.index);
  const b = layout.buttons[i];
  const p = toPlane(ev);
  drag = { i, resize: ev.target.classList.contains("gbtn-handle"), dx: p.x - b.x_px, dy: p.y - b.y_px, pointerId: ev.pointerId };
  layoutSvg.setPointerCapture(ev.pointerId);
  selected = i;
  renderEditor();
  renderForm();
  layoutSvg.querySelector(`.gbtn[data-index="${i}"]`)?.focus({ preventScroll: true });
});

layoutSvg.addEventListener("pointermove", (ev) => {
  if (!drag || ev.pointerId !== drag.pointerId) return;
  const [w, h] = workspace.plane_size_px;
  const b = layout.buttons[drag.i];
  const p = toPlane(ev);
  if (drag.resize) {
    b.width_px = clamp(Math.round(p.x - b.x_px), MIN_SIZE_PX, w - b.x_px);
    b.height_px = clamp(Math.round(p.y - b.y_px), MIN_SIZE_PX, h - b.y_px);
  } else {
    b.x_px = clamp(Math.round(p.x - drag.dx), 0, w - b.width_px);
    b.y_px = clamp(Math.round(p.y - drag.dy), 0, h - b.height_px);
  }
  changed();
});

function endDrag(ev) {
  if (!drag || ev.pointerId !== drag.pointerId) return;
  drag = null;
  if (layoutSvg.hasPointerCapture(ev.pointerId)) layoutSvg.releasePointerCapture(ev.pointerId);
  layoutSvg.querySelector(`.gbtn[data-index="${selected}"]`)?.focus({ preventScroll: true });
}
layoutSvg.addEventListener("pointerup", endDrag);
layoutSvg.addEventListener("pointercancel", endDrag);

// -- keyboard: Tab to a button selects it, the arrows nudge it, Delete removes it --
layoutSvg.addEventListener("focusin", (ev) => {
  const g = ev.target.closest?.(".gbtn");
  if (g && Number(g.dataset.index) !== selected) select(Number(g.dataset.index));
});

layoutSvg.addEventListener("keydown", (ev) => {
  if (selected < 0 || !layout) return;
  const moves = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };
  if (moves[ev.key]) {
    ev.preventDefault();
    const step = ev.shiftKey ? 10 : 1;
    const [w, h] = workspace.plane_size_px;
    const b = layout.buttons[selected];
    b.x_px = clamp(Math.round(b.x_px + moves[ev.key][0] * step), 0, Math.max(0, w - b.width_px));
    b.y_px = clamp(Math.round(b.y_px + moves[ev.key][1] * step), 0, Math.max(0, h - b.height_px));
    changed();
  } else if (ev.key === "Delete" || ev.key === "Backspace") {
    ev.preventDefault();
    deleteSelected();
  }
});

// -- the form --
fName.addEventListener("input", () => {
  if (selected < 0) return;
  layout.buttons[selected].name = fName.value.trim();
  changed();
});
fAction.addEventListener("change", () => {
  if (selected < 0) return;
  layout.buttons[selected].action = fAction.value;
  changed();
});
fDwell.addEventListener("input", () => {
  if (selected < 0) return;
  const v = Number.parseFloat(fDwell.value);
  const bad = !Number.isFinite(v);
  fDwell.setAttribute("aria-invalid", String(bad));
  fDwellError.hidden = !bad;
  fDwellError.textContent = bad ? "Type the dwell time in seconds, for example 1.0." : "";
  if (bad) return;
  layout.buttons[selected].dwell_s = v;
  changed();
});
for (const [k, input] of Object.entries(fGeom)) {
  input.addEventListener("input", () => {
    if (selected < 0) return;
    const v = Number.parseFloat(input.value);
    const bad = !Number.isFinite(v);
    input.setAttribute("aria-invalid", String(bad));
    if (bad) return;
    layout.buttons[selected][k] = Math.round(v);
    changed();
  });
}

// -- the tools --
function uniqueName(base) {
  const names = new Set(layout.buttons.map((b) => b.name));
  for (let n = 1; ; n += 1) if (!names.has(`${base} ${n}`)) return `${base} ${n}`;
}

$("#add-button").addEventListener("click", () => {
  if (!layout) return;
  const [w, h] = workspace.plane_size_px;
  const size = { width_px: pyRound(w / 8), height_px: pyRound(h / 10) };
  let spot = null;
  let fallback = null;
  outer: for (let y = 16; y + size.height_px <= h; y += 16) {
    for (let x = 16; x + size.width_px <= w; x += 16) {
      const r = { x_px: x, y_px: y, ...size };
      if (layout.buttons.some((b) => overlaps(b, r))) continue;
      if (!workspace.targets.some((t) => rectTouchesCircle(r, t))) {
        spot = r;
        break outer;
      }
      fallback ??= r;
    }
  }
  spot ??= fallback;
  if (!spot) {
    showNotice(layoutError, "error", "There is no free space for another button.", "Make a button smaller or delete one, then add the new button.");
    return;
  }
  layout.buttons.push({ name: uniqueName("Custom"), action: "custom", ...spot, dwell_s: DEFAULT_DWELL_S });
  select(layout.buttons.length - 1);
  fName.focus();
  fName.select();
});

function deleteSelected() {
  if (selected < 0) return;
  layout.buttons.splice(selected, 1);
  select(-1);
}
deleteBtn.addEventListener("click", deleteSelected);

$("#reset-layout").addEventListener("click", () => {
  if (!workspace) return;
  layout = paperLayout(workspace.plane_size_px);
  showNotice(layoutError, "info", "The paper's layout is back in the picture.", "L, S and RP along the bottom. Press Save layout to keep it for this study.");
  select(-1);
});

discardBtn.addEventListener("click", () => {
  if (!window.confirm("Discard your changes and go back to the saved layout?")) return;
  layout = canonLayout(workspace.layout);
  showNotice(layoutError, "", null, null);
  select(-1);
});

$("#save-layout").addEventListener("click", async () => {
  if (!layout) return;
  showNotice(layoutError, "", null, null);
  try {
    workspace = await api(`/reaching/layout?study_id=${studyId}`, { method: "PUT", body: canonLayout(layout) });
    layout = canonLayout(workspace.layout);
    savedKey = layoutKey(layout);
    justSaved = true;
    renderEditor();
    renderForm();
    showNotice(layoutError, "ok", "Saved.", "The next run in this study uses this layout.");
    if (!lastState?.running) renderLive(lastState);
  } catch (err) {
    if (err.status === 422) {
      showNotice(layoutError, "error", "The layout was not saved.", `${err.message} Change that, then press Save layout again; your other changes are kept.`);
      const named = /button '([^']*)'|buttons '([^']*)'/.exec(err.message);
      const name = named && (named[1] ?? named[2]);
      const i = name !== null && name !== undefined ? layout.buttons.findIndex((b) => b.name === name) : -1;
      if (i >= 0 && i !== selected) select(i);
    } else {
      showNotice(layoutError, "error", "The layout was not saved.", `${err.message} Your changes are still here; press Save layout again.`);
    }
    updateLayoutStatus();
  }
});

window.addEventListener("beforeunload", (ev) => {
  if (dirty()) {
    ev.preventDefault();
    ev.returnValue = "";
  }
});

// =====================================================================================
// Audio confirmation of every selection (paper 001: "a speaker is embedded to be sure of the selection")
// =====================================================================================
let audio = null;

function updateAudioHint() {
  audioHint.hidden = Boolean(audio && audio.state === "running");
}

function unlockAudio() {
  const Ctx = window.AudioContext || window.webkitAudioContext;
  if (!Ctx) {
    audioHint.replaceChildren(el("strong", {}, "This browser cannot play the confirmation beeps."), "Use a current Chrome, Edge or Firefox to hear each selection.");
    return;
  }
  if (!audio) {
    audio = new Ctx();
    audio.addEventListener("statechange", updateAudioHint);
  }
  if (audio.state === "suspended") audio.resume().then(updateAudioHint, updateAudioHint);
  updateAudioHint();
}
document.addEventListener("pointerdown", unlockAudio, { capture: true });
document.addEventListener("keydown", unlockAudio, { capture: true });

function tone(freq, durS, { type = "sine", gain = 0.2, atS = 0 } = {}) {
  const t0 = audio.currentTime + atS;
  const osc = audio.createOscillator();
  const g = audio.createGain();
  osc.type = type;
  osc.frequency.value = freq;
  g.gain.setValueAtTime(0.0001, t0);
  g.gain.exponentialRampToValueAtTime(gain, t0 + 0.01);
  g.gain.setValueAtTime(gain, t0 + durS - 0.03);
  g.gain.exponentialRampToValueAtTime(0.0001, t0 + durS);
  osc.connect(g).connect(audio.destination);
  osc.start(t0);
  osc.stop(t0 + durS + 0.02);
}

// Accepted button: high tone; target: lower tone; not accepted: a short low buzz.
function beep(sel, atS) {
  if (!audio || audio.state !== "running") return;
  if (!sel.accepted) tone(150, 0.18, { type: "square", gain: 0.06, atS });
  else if (sel.kind === "button") tone(1175, 0.15, { atS });
  else tone(587, 0.15, { atS });
  beeps += 1;
  selLog.dataset.beeps = String(beeps);
}

// =====================================================================================
// Runs: start, stop, emergency stop
// =====================================================================================
async function emergencyStop() {
  banner.className = "state-banner reach-banner state-estop";
  banner.textContent = "EMERGENCY STOP — stopping the arm…";
  try {
    const s = await api("/reaching/estop", { method: "POST" });
    render(s);
    if (s.subroutine === null || s.subroutine === undefined) {
      showNotice(runError, "info", "No run was going on; the emergency stop is latched all the same.", "No run can start until you press “Reset emergency stop”.");
    }
  } catch (err) {
    banner.textContent = "EMERGENCY STOP REQUEST FAILED — use the arm's hardware stop now.";
    showNotice(runError, "error", "The emergency stop did not reach the console.", `${err.message} Use the hardware stop on the arm, then check the connection.`);
  }
}

estopBtn.addEventListener("click", emergencyStop);
bindEmergencyStopKeys(emergencyStop, $("#key-hint"));

resetBtn.addEventListener("click", async () => {
  try {
    render(await api("/reaching/estop/reset", { method: "POST" }));
    showNotice(runError, "", null, null);
  } catch (err) {
    showNotice(runError, "error", "The emergency stop could not be reset.", err.message);
  }
});

startBtn.addEventListener("click", async () => {
  showNotice(runError, "", null, null);
  if (!participantSelect.value) {
    showNotice(runError, "error", "Choose a participant first.", participants.length ? "Pick the participant in the list, then press Start run." : "There are no participants yet: create one on the Participants page, then come back.");
    participantSelect.focus();
    return;
  }
  if (dirty()) {
    showNotice(runError, "error", "The gaze-button layout has unsaved changes.", "Press Save layout (or Discard changes) first, so that the run uses the layout you see.");
    return;
  }
  const sub = Number(document.querySelector('input[name="subroutine"]:checked')?.value || 2);
  try {
    const s = await api("/reaching/runs", { method: "POST", body: { participant_id: Number(participantSelect.value), subroutine: sub, study_id: studyId } });
    runLayout = canonLayout(workspace.layout);
    selLog.replaceChildren();
    gazeTrail.length = 0;
    render(s);
  } catch (err) {
    if (err.status === 409) showNotice(runError, "error", "A run is already in progress.", `${err.message} Press Stop run to end it, or wait until it finishes.`);
    else if (err.status === 404) showNotice(runError, "error", "The run could not start.", `${err.message} Reload the page to refresh the lists.`);
    else showNotice(runError, "error", "The run could not start.", err.message);
  }
});

stopBtn.addEventListener("click", async () => {
  try {
    render(await api("/reaching/stop", { method: "POST" }));
    showNotice(runError, "", null, null);
  } catch (err) {
    showNotice(runError, "error", "The run could not be stopped.", `${err.message} If the arm is moving, press EMERGENCY STOP.`);
  }
});

// =====================================================================================
// Rendering the run
// =====================================================================================
function participantCode(id) {
  return participants.find((p) => p.id === id)?.code ?? `#${id}`;
}

// While a run goes on, the banner follows the run (the lit target, which reach of how many) as
// well as the robot's mode: the mode alone is "idle" whenever the arm is not moving, which is
// most of a run (waiting for a fixation, pressing the button, the next target lighting).
function bannerFor(s) {
  if (!s) return ["state-idle", "Live state unavailable."];
  if (s.estopped) return ["state-estop", "EMERGENCY STOP active — the arm is stopped and the run was abandoned (nothing is saved). Press “Reset emergency stop” when it is safe, then start the run again."];
  if (s.running) {
    const total = s.total || 0;
    const reach = total ? `reach ${Math.min(s.done + 1, total)} of ${total}` : "";
    const where = s.lit ? `target ${s.lit}, ${reach}` : total ? `${s.done} of ${total} reached, the next target lights in a moment` : "starting";
    if (s.subroutine === 1) return ["state-mode-idle", `Subroutine 1 (${where}) — the participant reaches with their own hand; the robot stays at rest.`];
    const stopName = (runLayout || layout)?.buttons.find((b) => b.action === "stop")?.name || "S";
    const learnName = (runLayout || layout)?.buttons.find((b) => b.action === "learn")?.name || "L";
    switch (s.mode) {
      case "reaching":
        return ["state-mode-reaching", `Reaching (${where}) — the robot carries the hand to where the participant looks.`];
      case "learning":
        return ["state-mode-learning", `Learning (${where}) — ${s.learned} target${s.learned === 1 ? "" : "s"} recorded. The participant looks at ${learnName} again to finish.`];
      case "replaying":
        return ["state-mode-replaying", `Replaying the learned sequence of ${s.learned} (${where}) — looking at ${stopName} ends it.`];
      case "resting":
        return ["state-mode-resting", `Resting (${where}) — the arm goes to its resting position.`];
      default:
        return ["state-mode-idle", s.lit ? `Target ${s.lit} is lit (${reach}) — waiting for the participant to look at it.` : `Run in progress (${where}).`];
    }
  }
  if (s.error) return ["state-fault", `The run stopped on a fault: ${s.error}. The arm was stopped; check the server log, then start a new run.`];
  if (s.subroutine !== null && s.subroutine !== undefined) {
    if (s.phase === "done" && s.saved_run_id !== null && s.saved_run_id !== undefined) return ["state-done", `Run finished and saved (run ${s.saved_run_id}) — see the results below.`];
    if (s.phase === "done" && s.save_error) return ["state-fault", `The run finished but could not be saved: ${s.save_error}`];
    return ["state-idle", "Run stopped — it was not saved. Press Start run to begin a new one."];
  }
  return ["state-idle", "No run yet — choose a participant and a subroutine, then press Start run."];
}

function renderLive(s) {
  if (!workspace) return;
  const lay = (s?.running && runLayout) || canonLayout(workspace.layout);
  const now = performance.now();
  liveSvg.replaceChildren();
  planeBase(liveSvg, s?.running || s?.phase === "lit" ? s.lit : null);
  lay.buttons.forEach((b, i) => liveSvg.append(buttonShape(b, i, { editable: false, isSelected: false, flash: (flashes.get(b.name) || 0) > now })));
  if (gazeTrail.length > 1) {
    liveSvg.append(svgEl("polyline", { points: gazeTrail.map(([x, y]) => `${x},${y}`).join(" "), class: "gaze-trail" }));
  }
  if (s?.hand_px) {
    const [x, y] = s.hand_px;
    liveSvg.append(svgEl("g", { class: "hand-mark" }, svgEl("circle", { cx: x, cy: y, r: 26 }), svgEl("circle", { cx: x, cy: y, r: 7, class: "dot" })));
  }
  if (s?.gaze_px) {
    const [x, y] = s.gaze_px;
    liveSvg.append(svgEl("g", { class: "gaze-mark" }, svgEl("circle", { cx: x, cy: y, r: 13 }), svgEl("line", { x1: x - 22, y1: y, x2: x + 22, y2: y }), svgEl("line", { x1: x, y1: y - 22, x2: x, y2: y + 22 })));
  }
}

function logSelections(list) {
  if (!list.length) return;
  selLog.querySelector("li.muted")?.remove();
  list.forEach((sel, k) => {
    beep(sel, k * 0.22);
    if (sel.kind === "button") flashes.set(sel.name, performance.now() + 600);
    const what = sel.kind === "button" ? `button ${sel.name}` : "lit target";
    selLog.prepend(
      el(
        "li",
        { "data-kind": sel.kind, "data-accepted": String(sel.accepted) },
        el("span", { class: "t" }, `${fmt(sel.t_s)} s`),
        el("span", { class: `k ${sel.accepted ? "k-ok" : "k-refused"}` }, sel.accepted ? "selected" : "no effect"),
        el("span", {}, what, sel.detail ? ` — ${sel.detail}` : ""),
      ),
    );
  });
  while (selLog.children.length > 40) selLog.lastElementChild.remove();
}

function render(s) {
  lastState = s;
  const [cls, text] = bannerFor(s);
  // Only on a change: the banner is read out by screen readers (aria-live).
  if (banner.textContent !== text) banner.textContent = text;
  banner.className = `state-banner reach-banner ${cls}`;
  banner.dataset.mode = s.running ? s.mode || "" : "";
  const running = Boolean(s.running);
  resetBtn.disabled = !s.estopped;
  startBtn.disabled = running || s.estopped;
  stopBtn.disabled = !running;
  participantSelect.disabled = running;
  studySelect.disabled = running;
  for (const r of document.querySelectorAll('input[name="subroutine"]')) r.disabled = running;

  const total = s.total || 0;
  const frac = total ? s.done / total : 0;
  const bar = $("#progress");
  bar.querySelector("div").style.width = `${(100 * frac).toFixed(0)}%`;
  bar.setAttribute("aria-valuenow", String(Math.round(100 * frac)));
  bar.classList.toggle("ok", total > 0 && s.done === total);
  $("#done").textContent = total ? `${s.done} of ${total}` : "–";
  $("#lit").textContent = running && s.lit ? s.lit : "–";
  $("#run-sub").textContent = s.subroutine ? `${s.subroutine} · ${SUBROUTINE[s.subroutine]}` : "–";
  $("#run-time").textContent = typeof s.t_s === "number" ? `${fmt(s.t_s)} s` : "–";
  $("#last-refusal").replaceChildren(s.last_refusal ? el("span", { class: "field-error", style: "margin:0" }, s.last_refusal) : "–");

  if (!running) gazeTrail.length = 0;
  else if (s.gaze_px) {
    gazeTrail.push(s.gaze_px);
    while (gazeTrail.length > 12) gazeTrail.shift();
  }
  renderLive(s);
}

async function onState(s) {
  const was = lastState;
  render(s);
  logSelections(s.selections || []);
  if (was?.running && !s.running) {
    if (s.error) showNotice(runError, "error", "The run stopped on a fault.", `${s.error} The arm was stopped. Check the server log, then start a new run.`);
    else if (s.save_error) showNotice(runError, "error", "The run finished but could not be saved.", `${s.save_error} Check the disk and the server log.`);
  }
  const saved = s.saved_run_id ?? null;
  if (lastSavedId === undefined) lastSavedId = saved;
  else if (saved !== null && saved !== lastSavedId) {
    lastSavedId = saved;
    await loadResults();
  }
}

// =====================================================================================
// Results: table, mean total time per subroutine, time per reach
// =====================================================================================
function niceStep(max, n = 5) {
  const raw = max / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 2.5, 5, 10].find((m) => m * mag >= raw) * mag;
}

function axes(svg, { W, H, m, yMax, yLabel, xLabel }) {
  const step = niceStep(yMax);
  const top = Math.ceil(yMax / step) * step;
  const y = (v) => m.t + (H - m.t - m.b) * (1 - v / top);
  for (let v = 0; v <= top + 1e-9; v += step) {
    svg.append(
      svgEl("line", { x1: m.l, x2: W - m.r, y1: y(v), y2: y(v), class: v === 0 ? "axis" : "gridline" }),
      svgEl("text", { x: m.l - 8, y: y(v), "text-anchor": "end", "dominant-baseline": "central", class: "tick" }, Number(v.toFixed(2)).toString()),
    );
  }
  svg.append(
    svgEl("text", { x: 14, y: (m.t + H - m.b) / 2, transform: `rotate(-90 14 ${(m.t + H - m.b) / 2})`, "text-anchor": "middle", class: "axis-label" }, yLabel),
    svgEl("text", { x: (m.l + W - m.r) / 2, y: H - 6, "text-anchor": "middle", class: "axis-label" }, xLabel),
  );
  return y;
}

function chartEmpty(svg, text) {
  svg.setAttribute("viewBox", "0 0 600 320");
  svg.replaceChildren(svgEl("text", { x: 300, y: 160, "text-anchor": "middle", class: "empty" }, text));
}

function renderTotalChart(runs) {
  const svg = $("#chart-total");
  if (!runs.length) return chartEmpty(svg, "No runs yet for this participant.");
  const W = 600;
  const H = 320;
  const m = { l: 64, r: 16, t: 28, b: 74 };
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.replaceChildren();
  const groups = [1, 2, 3].map((sub) => {
    const xs = runs.filter((r) => r.subroutine === sub).map((r) => r.total_s);
    return { sub, n: xs.length, mean: xs.length ? xs.reduce((a, b) => a + b, 0) / xs.length : null };
  });
  const yMax = Math.max(...groups.map((g) => g.mean || 0), 1) * 1.12;
  const y = axes(svg, { W, H, m, yMax, yLabel: "Total time (s)", xLabel: "" });
  const slot = (W - m.l - m.r) / 3;
  groups.forEach((g, k) => {
    const cx = m.l + slot * (k + 0.5);
    const bw = slot * 0.5;
    if (g.mean !== null) {
      svg.append(
        svgEl("rect", { x: cx - bw / 2, y: y(g.mean), width: bw, height: y(0) - y(g.mean), fill: SUB_COLOUR[g.sub], rx: 3, "data-subroutine": g.sub }),
        svgEl("text", { x: cx, y: y(g.mean) - 8, "text-anchor": "middle", class: "bar-value" }, `${fmt(g.mean, 1)} s`),
      );
    } else {
      svg.append(svgEl("text", { x: cx, y: y(0) - 12, "text-anchor": "middle", class: "tick" }, "no runs"));
    }
    svg.append(
      svgEl("text", { x: cx, y: H - m.b + 18, "text-anchor": "middle", class: "cat" }, `Subroutine ${g.sub}`),
      svgEl("text", { x: cx, y: H - m.b + 35, "text-anchor": "middle", class: "tick" }, SUBROUTINE[g.sub]),
      svgEl("text", { x: cx, y: H - m.b + 52, "text-anchor": "middle", class: "tick" }, `n = ${g.n} run${g.n === 1 ? "" : "s"}`),
    );
  });
}

function renderReachChart(runs) {
  const svg = $("#chart-reach");
  const withReaches = runs.filter((r) => r.reaches.length);
  if (!withReaches.length) return chartEmpty(svg, "No reaches yet for this participant.");
  const W = 600;
  const H = 320;
  const m = { l: 64, r: 16, t: 34, b: 44 };
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.replaceChildren();
  const n = Math.max(...withReaches.map((r) => r.reaches.length));
  const durations = withReaches.flatMap((r) => r.reaches.map((x) => x.duration_s).filter((d) => typeof d === "number"));
  const yMax = Math.max(...durations, 0.5) * 1.1;
  const y = axes(svg, { W, H, m, yMax, yLabel: "Time per reach (s)", xLabel: "Reach number" });
  const x = (i) => m.l + ((W - m.l - m.r) * (i + 0.5)) / n;
  const every = Math.max(1, Math.ceil(n / 12));
  for (let i = 0; i < n; i += every) svg.append(svgEl("text", { x: x(i), y: H - m.b + 16, "text-anchor": "middle", class: "tick" }, String(i + 1)));
  const spread = Math.min(10, (W - m.l - m.r) / n / 3);
  withReaches.forEach((run, k) => {
    const off = withReaches.length > 1 ? ((k / (withReaches.length - 1)) * 2 - 1) * spread : 0;
    const colour = SUB_COLOUR[run.subroutine];
    for (const r of run.reaches) {
      const cx = x(r.index) + off;
      if (typeof r.duration_s === "number") {
        svg.append(svgEl("circle", { cx, cy: y(r.duration_s), r: 5, fill: colour, class: "reach-dot" }, svgEl("title", {}, `Run ${run.id}, reach ${r.index + 1} (${r.target}): ${fmt(r.duration_s, 2)} s`)));
      } else {
        const cy = m.t - 6;
        svg.append(svgEl("path", { d: `M${cx - 5} ${cy - 5}L${cx + 5} ${cy + 5}M${cx - 5} ${cy + 5}L${cx + 5} ${cy - 5}`, stroke: colour, "stroke-width": 2.5 }, svgEl("title", {}, `Run ${run.id}, reach ${r.index + 1} (${r.target}): timed out`)));
      }
    }
  });
  const subs = [...new Set(withReaches.map((r) => r.subroutine))].sort();
  subs.forEach((sub, k) => {
    const lx = W - m.r - 150 * (subs.length - k);
    svg.append(svgEl("circle", { cx: lx + 6, cy: 12, r: 5, fill: SUB_COLOUR[sub] }), svgEl("text", { x: lx + 16, y: 12, "dominant-baseline": "central", class: "tick" }, `subroutine ${sub}`));
  });
}

function fmtTotal(s) {
  if (typeof s !== "number") return "–";
  if (s < 60) return `${fmt(s, 1)} s`;
  return `${fmt(s, 0)} s (${Math.floor(s / 60)} min ${String(Math.round(s % 60)).padStart(2, "0")} s)`;
}

async function loadResults() {
  const tbody = $("#results-table tbody");
  const pid = participantSelect.value;
  const who = $("#results-who");
  if (!pid || studyId === null) {
    who.textContent = "";
    tbody.replaceChildren(el("tr", {}, el("td", { colspan: 7, class: "muted" }, "Choose a participant to see their runs.")));
    renderTotalChart([]);
    renderReachChart([]);
    return;
  }
  who.textContent = `— participant ${participantCode(Number(pid))}, study ${studies.find((s) => s.id === studyId)?.name ?? studyId}`;
  let runs;
  try {
    runs = await api(`/reaching/results?study_id=${studyId}&participant_id=${pid}`);
    showNotice($("#results-error"), "", null, null);
  } catch (err) {
    showNotice($("#results-error"), "error", "The results could not be loaded.", `${err.message} Reload the page to try again.`);
    return;
  }
  runs.sort((a, b) => b.id - a.id);
  if (!runs.length) {
    tbody.replaceChildren(el("tr", {}, el("td", { colspan: 7, class: "muted" }, "No runs stored yet for this participant in this study. Start a run above; it appears here when it finishes.")));
  } else {
    tbody.replaceChildren(
      ...runs.map((r) =>
        el(
          "tr",
          { "data-run-id": r.id, "data-subroutine": r.subroutine },
          el("td", { class: "num" }, String(r.id)),
          el("td", {}, el("span", { class: "legend-dot", style: `background:${SUB_COLOUR[r.subroutine]};margin-left:0` }), ` ${r.subroutine} · ${SUBROUTINE[r.subroutine] ?? ""}`),
          el("td", {}, fmtDate(r.created_at)),
          el("td", { class: "num" }, fmtTotal(r.total_s)),
          el("td", { class: "num" }, pct(r.success_rate)),
          el("td", { class: "num" }, typeof r.mean_reach_s === "number" ? `${fmt(r.mean_reach_s, 2)} s` : "–"),
          el(
            "td",
            {},
            el(
              "a",
              {
                href: `/tlx?participant_id=${pid}&study_id=${studyId}&reaching_run_id=${r.id}&subroutine=${r.subroutine}&pairs=1`,
                target: "_blank",
                rel: "noopener",
              },
              "NASA-TLX",
            ),
          ),
        ),
      ),
    );
  }
  $("#tlx-results").href = `/tlx?results=1&participant_id=${pid}&study_id=${studyId}`;
  renderTotalChart(runs);
  renderReachChart(runs);
}

participantSelect.addEventListener("change", loadResults);

// =====================================================================================
// Start
// =====================================================================================
try {
  await loadStudies();
  studyId = Number(studySelect.value);
  await loadWorkspace();
} catch (err) {
  showNotice(studyError, "error", "The studies could not be loaded.", `${err.message}`);
}
try {
  participants = await api("/participants");
  participantSelect.replaceChildren(el("option", { value: "" }, participants.length ? "Choose a participant…" : "No participants yet: create one on the Participants page"));
  for (const p of participants) participantSelect.append(el("option", { value: String(p.id) }, p.code));
  const chosen = document.body.dataset.participantId;
  if (chosen) participantSelect.value = chosen;
  else if (participants.length === 1) participantSelect.value = String(participants[0].id);
} catch (err) {
  showNotice(runError, "error", "The participant list could not be loaded.", err.message);
}
await loadResults();
updateAudioHint();
// Each console keeps its own place in the run's selections, so two open consoles both beep.
let cursor = { run: null, t: null };
poll(async () => {
  try {
    const q = cursor.t === null ? "" : `?since_s=${cursor.t}`;
    let s = await api(`/reaching/state${q}`);
    if (s.run_number !== cursor.run) {
      if (cursor.run === null) {
        s.selections = []; // the first poll after loading: no beeps for what happened before
      } else if (q) {
        s = await api("/reaching/state"); // a new run: its clock restarted, take all of its selections
      }
      cursor = { run: s.run_number, t: null };
    }
    const last = (s.selections || []).at(-1);
    if (last) cursor.t = last.t_s;
    else if (cursor.t === null && typeof s.t_s === "number") cursor.t = s.t_s;
    await onState(s);
  } catch (err) {
    banner.className = "state-banner reach-banner state-idle";
    banner.textContent = `Live state unavailable: ${err.message}`;
  }
}, POLL_MS);
