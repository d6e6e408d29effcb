// Eye cameras: each eye's image with the detector's fit, refreshed live, and the detector's
// settings (threshold, search rectangle, shape limits) changed while it runs.
import { api, API, el, fmt, poll, showNotice, $ } from "./api.js";

const errorBox = $("#cams-error");
const EYES = ["left", "right"];
const settings = { left: null, right: null };
const pending = { left: null, right: null };

function fitText(fit) {
  if (!fit) return "No pupil found in the newest frame. Check the lighting and the threshold.";
  return `Pupil at (${fmt(fit.x_px, 1)}, ${fmt(fit.y_px, 1)}) px · ${fmt(fit.major_px, 1)} × ${fmt(fit.minor_px, 1)} px at ${fmt(fit.angle_deg, 0)}° · confidence ${fmt(fit.confidence, 2)}`;
}

function fillForm(eye, s) {
  settings[eye] = s;
  const auto = s.threshold === null;
  $(`#${eye}-auto`).checked = auto;
  const slider = $(`#${eye}-threshold`);
  slider.disabled = auto;
  if (!auto) slider.value = s.threshold;
  $(`#${eye}-threshold-value`).textContent = auto ? "auto" : String(s.threshold);
  $(`#${eye}-roi`).textContent = s.roi ? `x ${s.roi[0]}, y ${s.roi[1]}, ${s.roi[2]} × ${s.roi[3]} px` : "Whole image";
  $(`#${eye}-open`).value = s.open_kernel_px;
  $(`#${eye}-close`).value = s.close_kernel_px;
  $(`#${eye}-dmin`).value = s.min_diameter_frac;
  $(`#${eye}-dmax`).value = s.max_diameter_frac;
  $(`#${eye}-conf`).value = s.min_confidence;
}

async function send(eye, changes) {
  const body = { ...settings[eye], ...changes };
  try {
    const out = await api(`/devices/eye-cameras/${eye}/settings`, { method: "PUT", body });
    fillForm(eye, out.settings);
    showNotice($(`#${eye}-error`), "", null, null);
  } catch (err) {
    showNotice($(`#${eye}-error`), "error", "The setting was not applied.", err.message);
    fillForm(eye, settings[eye]);
  }
}

function sendSoon(eye, changes, delayMs = 150) {
  clearTimeout(pending[eye]);
  pending[eye] = setTimeout(() => send(eye, changes), delayMs);
}

function wire(eye) {
  const slider = $(`#${eye}-threshold`);
  slider.addEventListener("input", () => {
    $(`#${eye}-threshold-value`).textContent = slider.value;
    sendSoon(eye, { threshold: Number(slider.value) });
  });
  $(`#${eye}-auto`).addEventListener("change", (ev) => {
    send(eye, { threshold: ev.target.checked ? null : Number(slider.value) });
  });
  $(`#${eye}-roi-clear`).addEventListener("click", () => send(eye, { roi: null }));
  for (const [id, key, cast] of [
    ["open", "open_kernel_px", Math.round],
    ["close", "close_kernel_px", Math.round],
    ["dmin", "min_diameter_frac", Number],
    ["dmax", "max_diameter_frac", Number],
    ["conf", "min_confidence", Number],
  ]) {
    $(`#${eye}-${id}`).addEventListener("change", (ev) => send(eye, { [key]: cast(Number(ev.target.value)) }));
  }
  // Drawing the search rectangle: drag on the image (coordinates in the camera's pixels).
  const img = $(`#${eye}-image`);
  const box = $(`#${eye}-roi-box`);
  const holder = img.parentElement;
  let start = null;
  const toImage = (ev) => {
    const r = img.getBoundingClientRect();
    const sx = (img.naturalWidth || r.width) / r.width;
    const sy = (img.naturalHeight || r.height) / r.height;
    return { x: Math.max(0, (ev.clientX - r.left) * sx), y: Math.max(0, (ev.clientY - r.top) * sy), sx, sy };
  };
  holder.addEventListener("pointerdown", (ev) => {
    start = toImage(ev);
    holder.setPointerCapture(ev.pointerId);
    ev.preventDefault();
  });
  holder.addEventListener("pointermove", (ev) => {
    if (!start) return;
    const p = toImage(ev);
    Object.assign(box.style, {
      left: `${Math.min(start.x, p.x) / p.sx}px`,
      top: `${Math.min(start.y, p.y) / p.sy}px`,
      width: `${Math.abs(p.x - start.x) / p.sx}px`,
      height: `${Math.abs(p.y - start.y) / p.sy}px`,
    });
    box.hidden = false;
  });
  holder.addEventListener("pointerup", (ev) => {
    if (!start) return;
    const p = toImage(ev);
    const x = Math.round(Math.min(start.x, p.x));
    const y = Math.round(Math.min(start.y, p.y));
    const w = Math.round(Math.abs(p.x - start.x));
    const h = Math.round(Math.abs(p.y - start.y));
    start = null;
    box.hidden = true;
    if (w >= 8 && h >= 8) send(eye, { roi: [x, y, w, h] });
  });
}

async function refreshImage(eye) {
  const img = $(`#${eye}-image`);
  const resp = await fetch(`${API}/devices/eye-cameras/${eye}/image.jpg`, { cache: "no-store" });
  if (!resp.ok) return;
  const url = URL.createObjectURL(await resp.blob());
  const old = img.dataset.url;
  img.src = url;
  img.dataset.url = url;
  img.hidden = false; // no empty (broken) image before the first frame
  if (old) URL.revokeObjectURL(old);
}

// The cameras' images show only once the cameras answer. While the answer is "not available"
// (409: simulated devices, or no GT3D cameras connected), the page says how to get them and
// asks nothing more until the clinician presses "Check again": asking 4 times a second would
// not change the answer.
const camsBox = $("#cams");
let loaded = false;
let stopPolling = null;

function notAvailable(message) {
  showNotice(errorBox, "info", "The eye cameras are not available.", message);
  const again = el("button", { type: "button", class: "btn btn-small", id: "cams-retry" }, "Check again");
  again.addEventListener("click", () => {
    again.disabled = true;
    startPolling();
  });
  errorBox.querySelector(".notice").append(" ", again);
}

async function tick() {
  try {
    const cams = await api("/devices/eye-cameras");
    camsBox.hidden = false;
    for (const c of cams) {
      if (!loaded) fillForm(c.eye, c.settings);
      $(`#${c.eye}-fit`).textContent = c.has_image ? fitText(c.fit) : "No frame from this camera yet: check that it is plugged in.";
    }
    loaded = true;
    showNotice(errorBox, "", null, null);
    await Promise.all(EYES.map(refreshImage));
  } catch (err) {
    if (err.status === 409) {
      stopPolling?.();
      stopPolling = null;
      camsBox.hidden = true;
      notAvailable(err.message);
    } else {
      showNotice(errorBox, "error", "The eye cameras could not be read.", err.message);
    }
  }
}

function startPolling() {
  stopPolling?.();
  stopPolling = poll(tick, 250);
}

startPolling();
EYES.forEach(wire);
