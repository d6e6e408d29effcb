// Devices page: the status table, polled every second.
import { api, el, fmt, poll, showNotice, HEALTH_LABEL, $ } from "./api.js";

const tbody = $("#devices tbody");
const errorBox = $("#devices-error");
const updated = $("#updated");
const simCard = $("#sim-card");

function isSimulated(d) {
  return /sim/i.test(d.kind) || /sim/i.test(d.name) || /simulat/i.test(d.detail || "");
}

function render(devices) {
  if (!devices.length) {
    tbody.replaceChildren(el("tr", {}, el("td", { colspan: 5, class: "muted" }, "No devices are configured. Check the console's settings and restart it.")));
    return;
  }
  tbody.replaceChildren(
    ...devices.map((d) =>
      el(
        "tr",
        { "data-device": d.name },
        el("td", {}, el("strong", {}, d.name)),
        el("td", {}, d.kind),
        el("td", {}, el("span", { class: `badge badge-${d.health}` }, HEALTH_LABEL[d.health] || d.health)),
        el("td", { class: "num" }, d.rate_hz ? `${fmt(d.rate_hz, 1)} Hz` : "–"),
        el("td", { class: "small" }, d.detail || ""),
      ),
    ),
  );
  simCard.hidden = !devices.some(isSimulated);
}

poll(async () => {
  try {
    const devices = await api("/devices");
    render(devices);
    showNotice(errorBox, "", null, null);
    updated.textContent = `Updated ${new Date().toLocaleTimeString()}`;
  } catch (err) {
    showNotice(errorBox, "error", "Device status is not available.", err.message);
  }
}, 1000);
