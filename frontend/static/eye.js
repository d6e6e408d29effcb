// The bionic eye live: start/stop the simulated rig's loop, its camera with the tracker's box,
// the error over time, and an emergency stop (button, Space or Escape) that always works.
import { API, api, bindEmergencyStopKeys, el, fmt, poll, showNotice, $ } from "./api.js";

const SVG = "http://www.w3.org/2000/svg";
const msg = $("#run-msg");
let state = null;
let frameUrl = null;
let fetchingFrame = false;

function svg(tag, attrs = {}) {
  const n = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, String(v));
  return n;
}

async function call(path, body) {
  try {
    state = await api(path, { method: "POST", body });
    showNotice(msg, "", null, null);
    render();
  } catch (err) {
    showNotice(msg, "error", "The eye did not do that.", err.message);
  }
}

$("#start").addEventListener("click", () => call("/eye/start", { vor: $("#vor").checked, tracker: $("#tracker").value }));
$("#stop").addEventListener("click", () => call("/eye/stop"));
$("#estop-reset").addEventListener("click", () => call("/eye/estop/reset"));
async function emergencyStop() {
  // Public route: it works even when the login has lapsed.
  try {
    const r = await fetch(`${API}/eye/estop`, { method: "POST" });
    state = await r.json();
    showNotice(msg, "error", "Emergency stop: the eye holds where it is.", "Reset the emergency stop when it is safe, then start again.");
    render();
  } catch {
    showNotice(msg, "error", "The emergency stop did not reach the server.", "Check that the console is running; switch the rig off at its power switch.");
  }
}
$("#estop").addEventListener("click", emergencyStop);
bindEmergencyStopKeys(emergencyStop);

function render() {
  if (!state) return;
  $("#start").disabled = state.running || state.estopped;
  $("#stop").disabled = !state.running;
  $("#estop-reset").disabled = !state.estopped || state.running;
  if (state.failure) showNotice(msg, "error", "The eye's loop stopped.", `${state.failure} Start it again; if it happens again, check the server log.`);
  const [w, h] = state.image_size_px;
  const overlay = $("#eye-overlay");
  overlay.setAttribute("viewBox", `0 0 ${w} ${h}`);
  const cx = (w - 1) / 2, cy = (h - 1) / 2;
  const items = [
    svg("rect", { x: cx - 30, y: cy - 30, width: 60, height: 60, class: "eye-band" }),
    svg("line", { x1: cx - 8, y1: cy, x2: cx + 8, y2: cy, class: "eye-cross" }),
    svg("line", { x1: cx, y1: cy - 8, x2: cx, y2: cy + 8, class: "eye-cross" }),
  ];
  for (const [px, py] of state.particles_px) items.push(svg("circle", { cx: px, cy: py, r: 1.6, class: "eye-particle" }));
  if (state.box_px) {
    const [x, y, bw, bh] = state.box_px;
    items.push(svg("rect", { x, y, width: bw, height: bh, class: "eye-box", "data-box": "1" }));
  }
  if (state.target_px) items.push(svg("circle", { cx: state.target_px[0], cy: state.target_px[1], r: 4, class: "eye-truth" }));
  overlay.replaceChildren(...items);
  const share = state.share_within_px;
  const rows = [
    ["Frames within 30 px", share === null ? "–" : `${fmt(100 * share, 2)} %`, "paper 002: 98.37 %"],
    ["RMS image error", state.rms_px === null ? "–" : `${fmt(state.rms_px, 1)} px`, ""],
    ["Error now (x, y)", state.error_px ? `${fmt(state.error_px[0], 1)}, ${fmt(state.error_px[1], 1)} px` : "no target", ""],
    ["Frames lost by the tracker", String(state.lost_frames), ""],
    ["Eye pan, tilt, roll", state.eye_deg.map((v) => `${fmt(v, 1)}°`).join(", "), ""],
    ["SPM motors", state.motor_deg.map((v) => `${fmt(v, 1)}°`).join(", "), ""],
    ["Base roll, pitch, yaw", state.base_rpy_deg.map((v) => `${fmt(v, 1)}°`).join(", "), ""],
    ["Simulated time", `${fmt(state.t_s, 1)} s`, state.realtime_factor ? `${fmt(state.realtime_factor, 2)}× real time` : ""],
    ["VOR", state.vor ? "on" : "off", state.tracker === "pf" ? "particle filter" : "simulator's truth"],
  ];
  $("#stats").replaceChildren(...rows.map(([k, v, n]) => el("tr", {}, el("th", { scope: "row" }, k), el("td", { class: "num" }, v), el("td", { class: "small muted" }, n))));
  drawPlot();
}

function drawPlot() {
  const plot = $("#err-plot");
  const W = 900, H = 220, m = { l: 50, r: 12, t: 10, b: 28 };
  const hist = state.history;
  const t1 = hist.length ? hist[hist.length - 1][0] : 20;
  const t0 = t1 - 20;
  const lim = Math.max(60, ...hist.map((p) => Math.max(Math.abs(p[1]), Math.abs(p[2])))) * 1.1;
  const x = (t) => m.l + ((t - t0) / 20) * (W - m.l - m.r);
  const y = (v) => m.t + ((lim - v) / (2 * lim)) * (H - m.t - m.b);
  const nodes = [
    svg("rect", { x: m.l, y: y(30), width: W - m.l - m.r, height: y(-30) - y(30), class: "eye-plot-band" }),
    svg("line", { x1: m.l, y1: y(0), x2: W - m.r, y2: y(0), class: "eye-plot-axis" }),
  ];
  for (const v of [-30, 0, 30]) {
    const t = svg("text", { x: m.l - 6, y: y(v) + 4, "text-anchor": "end", class: "eye-plot-label" });
    t.textContent = `${v}`;
    nodes.push(t);
  }
  const label = svg("text", { x: W - m.r, y: H - 8, "text-anchor": "end", class: "eye-plot-label" });
  label.textContent = `time [s], now ${fmt(t1, 1)} s`;
  nodes.push(label);
  for (const [k, cls] of [[1, "eye-plot-x"], [2, "eye-plot-y"]]) {
    const pts = hist.filter((p) => p[0] >= t0).map((p) => `${x(p[0]).toFixed(1)},${y(p[k]).toFixed(1)}`).join(" ");
    if (pts) nodes.push(svg("polyline", { points: pts, class: cls }));
  }
  plot.replaceChildren(...nodes);
}

async function refreshFrame() {
  if (!state || !state.running || fetchingFrame) return;
  fetchingFrame = true;
  try {
    const r = await fetch(`${API}/eye/frame.jpg`, { cache: "no-store" });
    if (r.status === 200) {
      const url = URL.createObjectURL(await r.blob());
      $("#eye-frame").src = url;
      if (frameUrl) URL.revokeObjectURL(frameUrl);
      frameUrl = url;
      $("#eye-idle").hidden = true;
    }
  } finally {
    fetchingFrame = false;
  }
}

poll(async () => {
  try {
    state = await api("/eye/state");
    render();
  } catch (err) {
    showNotice(msg, "error", "The eye's state could not be read.", err.message);
  }
}, 250);
setInterval(refreshFrame, 120);
