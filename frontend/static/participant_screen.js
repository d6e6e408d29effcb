// Participant screen: very large instruction, countdown, points collected, audio cues.
// Sound needs a user gesture in every browser, hence the "Tap to enable sound" button.
import { api, poll, $ } from "./api.js";

const INSTRUCTION = {
  idle: "Please wait",
  preparing: "Get ready",
  trajectory: "Follow the marker with your eyes",
  validation: "Look at the marker and hold still",
  fitting: "Rest",
  done: "Rest",
  failed: "Rest",
  cancelled: "Rest",
};

const body = document.body;
const soundBtn = $("#sound");
const countdown = $("#countdown");
const instruction = $("#instruction");
const detail = $("#detail");
const points = $("#points");
const progress = $("#progress");
const status = $("#status");

// ---- audio: short sine beeps generated here, nothing is downloaded ----
let audio = null;

function beep(freq, durS = 0.15, delayS = 0, volume = 0.25) {
  if (!audio) return;
  const t0 = audio.currentTime + delayS;
  const osc = audio.createOscillator();
  const gain = audio.createGain();
  osc.type = "sine";
  osc.frequency.value = freq;
  gain.gain.setValueAtTime(0.0001, t0);
  gain.gain.exponentialRampToValueAtTime(volume, t0 + 0.015);
  gain.gain.exponentialRampToValueAtTime(0.0001, t0 + durS);
  osc.connect(gain).connect(audio.destination);
  osc.start(t0);
  osc.stop(t0 + durS + 0.02);
}

const CUES = {
  tick: () => beep(660, 0.12),
  go: () => beep(880, 0.45, 0, 0.3),
  point: () => {
    beep(660, 0.12);
    beep(880, 0.18, 0.14);
  },
  rest: () => {
    beep(880, 0.16);
    beep(660, 0.16, 0.18);
    beep(523, 0.3, 0.36);
  },
  problem: () => beep(330, 0.4),
};

soundBtn.addEventListener("click", async () => {
  try {
    if (!audio) audio = new (window.AudioContext || window.webkitAudioContext)();
    if (audio.state === "suspended") await audio.resume();
    $("#sound-label").textContent = "Sound on";
    soundBtn.classList.add("on");
    soundBtn.setAttribute("aria-pressed", "true");
    CUES.point();
  } catch {
    $("#sound-label").textContent = "Sound is not available on this device";
  }
});

// ---- state → screen ----
let prev = { state: null, count: null, validation: null };

function cueFor(p) {
  const count = p.state === "preparing" ? Math.ceil(p.countdown_s || 0) : null;
  if (p.state !== prev.state) {
    if (p.state === "trajectory") CUES.go();
    else if (p.state === "validation") CUES.point();
    else if (p.state === "fitting" || p.state === "done") CUES.rest();
    else if (p.state === "failed" || p.state === "cancelled") CUES.problem();
    else if (p.state === "preparing" && count > 0) CUES.tick();
  } else if (p.state === "preparing" && count !== prev.count && count > 0) {
    CUES.tick();
  } else if (p.state === "validation" && p.validation_index !== prev.validation) {
    CUES.point();
  }
  prev = { state: p.state, count, validation: p.validation_index };
}

function render(p) {
  body.className = `participant phase-${p.state}`;
  const text = (p.state === "trajectory" || p.state === "validation") && p.instruction ? p.instruction : INSTRUCTION[p.state] || p.instruction || "Please wait";
  instruction.textContent = text;

  const showCount = p.state === "preparing" && p.countdown_s > 0;
  countdown.hidden = !showCount;
  if (showCount) countdown.textContent = String(Math.ceil(p.countdown_s));

  points.textContent = "";
  switch (p.state) {
    case "idle":
      detail.textContent = "The calibration will start soon.";
      break;
    case "preparing":
      detail.textContent = "Look at the marker on the robot arm.";
      break;
    case "trajectory":
      detail.textContent = "Keep your head still.";
      points.textContent = `${p.accepted_points ?? 0} points collected`;
      break;
    case "validation":
      detail.textContent = `Point ${Math.max(1, p.validation_index ?? 1)} of ${p.validation_total || "?"}`;
      points.textContent = `${p.accepted_points ?? 0} points collected`;
      break;
    case "fitting":
      detail.textContent = "Thank you. The calibration is being calculated.";
      break;
    case "done":
      detail.textContent = "Thank you. The calibration is finished.";
      break;
    default:
      detail.textContent = "Thank you. Please wait for the clinician.";
  }
  const showBar = p.state === "trajectory" || p.state === "validation";
  progress.hidden = !showBar;
  if (showBar) progress.querySelector("div").style.width = `${(100 * Math.max(0, Math.min(1, p.fraction || 0))).toFixed(1)}%`;
}

poll(async () => {
  try {
    const p = await api("/calibration/session");
    cueFor(p);
    render(p);
    status.textContent = "";
  } catch {
    status.textContent = "Connection to the console lost — trying again…";
  }
}, 250);
