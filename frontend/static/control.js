// Live control: start/stop, the emergency stop (button, Space, Escape), live state, event log,
// and the simulated participant panel when the simulated backend is in use.
import { api, bindEmergencyStopKeys, el, fmt, fmtVec, fillParticipantSelect, poll, showNotice, $ } from "./api.js";

const select = $("#participant");
const startBtn = $("#start");
const stopBtn = $("#stop");
const estopBtn = $("#estop");
const resetBtn = $("#estop-reset");
const controlError = $("#control-error");
const banner = $("#state-banner");
const simPanel = $("#sim-panel");
const simObjects = $("#sim-objects");
const simError = $("#sim-error");

let participants = [];
let lastState = null;

// ---- emergency stop: always enabled, never waits for anything else ----
async function emergencyStop() {
  banner.className = "state-banner state-estop";
  banner.textContent = "EMERGENCY STOP — stopping the arm…";
  try {
    render(await api("/control/estop", { method: "POST" }));
  } catch (err) {
    banner.textContent = "EMERGENCY STOP REQUEST FAILED — use the arm's hardware stop now.";
    showNotice(controlError, "error", "The emergency stop did not reach the console.", `${err.message} Use the hardware stop on the arm, then check the connection.`);
  }
}

estopBtn.addEventListener("click", emergencyStop);
bindEmergencyStopKeys(emergencyStop, $("#key-hint"));

resetBtn.addEventListener("click", async () => {
  try {
    render(await api("/control/estop/reset", { method: "POST" }));
    showNotice(controlError, "info", "The emergency stop is reset.", "Live control stays stopped and the arm holds where it is: press Start live control when it is safe.");
  } catch (err) {
    showNotice(controlError, "error", "The emergency stop could not be reset.", err.message);
  }
});

startBtn.addEventListener("click", async () => {
  showNotice(controlError, "", null, null);
  if (!select.value) {
    showNotice(controlError, "error", "Choose a participant first.", "Pick the participant in the list, then press Start.");
    select.focus();
    return;
  }
  try {
    render(await api("/control/start", { method: "POST", body: { participant_id: Number(select.value) } }));
  } catch (err) {
    showNotice(controlError, "error", "Live control could not start.", err.message);
    if (err.status === 409 || err.status === 404) {
      controlError.querySelector(".notice")?.append(" ", el("a", { href: `/calibration?participant_id=${select.value}` }, "Go to calibration →"));
    }
  }
});

stopBtn.addEventListener("click", async () => {
  try {
    render(await api("/control/stop", { method: "POST" }));
  } catch (err) {
    showNotice(controlError, "error", "Live control could not be stopped.", `${err.message} If the arm is moving, press EMERGENCY STOP.`);
  }
});

// ---- rendering ----
function participantCode(id) {
  return participants.find((p) => p.id === id)?.code ?? `#${id}`;
}

function describeCommand(c) {
  if (!c) return "–";
  if (c.kind === "move") return `Move to (${fmtVec(c.xyz_cm)}) cm · t = ${fmt(c.t_s)} s`;
  if (c.kind === "gripper") return `${c.gripper_closed ? "Close" : "Open"} gripper · t = ${fmt(c.t_s)} s`;
  return `${c.kind} · t = ${fmt(c.t_s)} s`;
}

function describeDrift(d, now) {
  if (!d) return "–";
  if (!d.on) return d.note;
  const when = d.updated_t_s === null ? "never" : `${fmt(now - d.updated_t_s)} s ago (t = ${fmt(d.updated_t_s)} s)`;
  return `on · ${fmt(d.correction_cm)} cm at the gaze point · last updated ${when}`;
}

const PHASE_TEXT = {
  waiting: "waiting — the arm holds until the participant fixates a new target.",
  moving: "moving to the fixated target.",
  at_target: "at the target — holding until the participant fixates a new one.",
};

function render(s) {
  lastState = s;
  banner.dataset.phase = s.estopped ? "estopped" : s.phase;
  if (s.estopped) {
    banner.className = "state-banner state-estop";
    banner.textContent = "EMERGENCY STOP active — the arm is stopped. Press “Reset emergency stop” when it is safe to continue.";
  } else if (s.running) {
    banner.className = "state-banner state-running";
    banner.textContent = `Running — participant ${participantCode(s.participant_id)}, calibration #${s.calibration_id}: ${PHASE_TEXT[s.phase] || s.phase}`;
  } else {
    banner.className = "state-banner state-idle";
    banner.textContent = "Stopped — choose a participant and press Start live control.";
  }
  resetBtn.disabled = !s.estopped;
  startBtn.disabled = s.running || s.estopped;
  stopBtn.disabled = !s.running;
  select.disabled = s.running;
  if (s.running && s.participant_id && select.value !== String(s.participant_id)) select.value = String(s.participant_id);

  const g = s.gaze;
  $("#gaze").textContent = g ? `(${fmtVec(g.xyz_cm)}) cm` : s.running ? "no valid gaze" : "–";
  $("#gaze-sd").textContent = g ? `± ${fmtVec(g.sd_cm)} cm  (3-D ${fmt(Math.hypot(...g.sd_cm))} cm)` : "–";
  const fix = Math.max(0, Math.min(1, s.fixation_progress || 0));
  const fixBar = $("#fixation");
  fixBar.querySelector("div").style.width = `${(100 * fix).toFixed(0)}%`;
  fixBar.setAttribute("aria-valuenow", String(Math.round(100 * fix)));
  fixBar.classList.toggle("ok", fix >= 1);
  $("#last-command").textContent = describeCommand(s.last_command);
  const r = s.last_refusal;
  $("#last-refusal").replaceChildren(r ? el("span", { class: "field-error", style: "margin:0" }, `${r.reason}${r.count > 1 ? ` (${r.count} times in a row)` : ""} · t = ${fmt(r.t_s)} s`) : "–");
  const arm = s.arm || {};
  $("#gripper").replaceChildren(el("span", { class: `badge ${arm.gripper === "closed" ? "badge-pending" : "badge-neutral"}` }, arm.gripper || "–"));
  $("#arm").textContent = arm.ee_xyz_cm ? `${arm.stopped ? "stopped" : arm.moving ? "moving" : "still"} at (${fmtVec(arm.ee_xyz_cm)}) cm` : "–";

  $("#drift").textContent = describeDrift(s.drift, s.now_s);

  const events = (s.events || []).slice().reverse();
  const log = $("#events");
  if (!events.length) {
    log.replaceChildren(el("li", { class: "muted", style: "display:block" }, "No events yet."));
  } else {
    log.replaceChildren(...events.map((e) => el("li", {}, el("span", { class: "t" }, `${fmt(e.t_s)} s`), el("span", { class: `k k-${e.kind}` }, e.kind), el("span", {}, e.detail))));
  }
}

// ---- simulated participant ----
async function simAction(path, body) {
  try {
    await api(path, { method: "POST", body });
    showNotice(simError, "", null, null);
    await refreshSim();
  } catch (err) {
    showNotice(simError, "error", "The simulated participant did not respond.", err.message);
  }
}

function renderSim(sim) {
  const targets = [
    ...sim.objects.map((o) => ({ name: o.name, target: o.name, label: o.name.replaceAll("_", " ") })),
    { name: "__nothing", target: null, label: "Nothing (look away)" },
  ];
  const existing = simObjects.querySelectorAll("button").length;
  if (existing !== targets.length) {
    simObjects.replaceChildren(
      ...targets.map((t) =>
        el("button", { type: "button", class: "btn", "data-target": t.name, onclick: () => simAction("/sim/look", { target: t.target }) }, t.target ? `Look at ${t.label}` : t.label),
      ),
    );
  }
  for (const b of simObjects.querySelectorAll("button")) {
    const t = b.dataset.target;
    b.setAttribute("aria-pressed", String(t === "__nothing" ? sim.attending === null : sim.attending === t));
  }
}

async function refreshSim() {
  try {
    renderSim(await api("/sim"));
    simPanel.hidden = false;
  } catch (err) {
    if (err.status === 404 || err.status === 405) simPanel.hidden = true;
  }
}

$("#wink-left").addEventListener("click", () => simAction("/sim/wink", { eye: "left", duration_s: 0.4 }));
$("#wink-right").addEventListener("click", () => simAction("/sim/wink", { eye: "right", duration_s: 0.4 }));
$("#sim-reset").addEventListener("click", async () => {
  try {
    renderSim(await api("/sim/reset", { method: "POST" }));
    showNotice(simError, "ok", "Every object is back in its place.", null);
  } catch (err) {
    showNotice(simError, "error", "The scene could not be reset.", err.message);
  }
});

// ---- start ----
try {
  participants = await api("/participants");
  fillParticipantSelect(select, participants, document.body.dataset.participantId || undefined);
} catch (err) {
  showNotice(controlError, "error", "The participant list could not be loaded.", err.message);
}
poll(async () => {
  try {
    render(await api("/control/state"));
  } catch (err) {
    banner.className = "state-banner state-idle";
    banner.textContent = `Live state unavailable: ${err.message}`;
  }
}, 200);
poll(refreshSim, 2000);
export { lastState };
