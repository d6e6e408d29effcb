// Participants page: create form (errors inline) and the list with each participant's calibrations.
import { api, el, fmt, fmtDate, showNotice, $ } from "./api.js";

const form = $("#create-form");
const codeInput = $("#code");
const notesInput = $("#notes");
const codeError = $("#code-error");
const createBtn = $("#create-btn");
const createOk = $("#create-ok");
const tbody = $("#participants tbody");
const listError = $("#list-error");
const count = $("#count");

const METHOD_LABEL = { gp: "Gaussian process", poly: "Polynomial" };
const STATUS_LABEL = { pending: "Awaiting review", accepted: "Accepted", rejected: "Rejected" };

function setCodeError(msg) {
  codeError.hidden = !msg;
  codeError.textContent = msg || "";
  codeInput.setAttribute("aria-invalid", msg ? "true" : "false");
}

function calibrationList(p, calibrations) {
  if (!calibrations.length) return el("span", { class: "muted small" }, "Not calibrated yet");
  const rows = calibrations
    .slice()
    .sort((a, b) => String(b.created_at).localeCompare(String(a.created_at)))
    .map((c) =>
      el(
        "li",
        { class: "small", "data-calibration": c.id },
        el("span", { class: `badge badge-${c.status}` }, STATUS_LABEL[c.status] || c.status),
        " ",
        METHOD_LABEL[c.method] || c.method,
        " · ",
        fmtDate(c.created_at),
        " · ",
        c.validation_mean_cm === null || c.validation_mean_cm === undefined
          ? "no validation error"
          : `validation error ${fmt(c.validation_mean_cm, 1)} cm`,
        c.id === p.accepted_calibration_id ? el("strong", {}, " (in use)") : null,
      ),
    );
  return el("ul", { style: "margin:0;padding-left:0;list-style:none;display:grid;gap:0.3rem" }, rows);
}

async function row(p) {
  let calibrations = [];
  let calError = null;
  try {
    calibrations = await api(`/participants/${p.id}/calibrations`);
  } catch (err) {
    calError = err.message;
  }
  return el(
    "tr",
    { "data-participant": p.code },
    el("td", {}, el("strong", {}, p.code)),
    el("td", { class: "small" }, fmtDate(p.created_at)),
    el("td", { class: "small" }, p.notes || el("span", { class: "muted" }, "–")),
    el("td", {}, calError ? el("span", { class: "field-error" }, calError) : calibrationList(p, calibrations)),
    el(
      "td",
      {},
      el(
        "div",
        { class: "row", style: "gap:0.4rem" },
        el("a", { class: "btn btn-small", href: `/calibration?participant_id=${p.id}` }, "Calibrate"),
        el(
          "a",
          {
            class: `btn btn-small${p.accepted_calibration_id ? " btn-primary" : ""}`,
            href: `/control?participant_id=${p.id}`,
            title: p.accepted_calibration_id ? "" : "Needs an accepted calibration first",
          },
          "Live control",
        ),
      ),
    ),
  );
}

async function refresh() {
  try {
    const participants = await api("/participants");
    count.textContent = participants.length === 1 ? "1 participant" : `${participants.length} participants`;
    if (!participants.length) {
      tbody.replaceChildren(el("tr", {}, el("td", { colspan: 5, class: "muted" }, "No participants yet. Create the first one with the form above.")));
    } else {
      const rows = await Promise.all(participants.map(row));
      tbody.replaceChildren(...rows);
    }
    showNotice(listError, "", null, null);
  } catch (err) {
    showNotice(listError, "error", "The participant list could not be loaded.", err.message);
  }
}

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  createOk.textContent = "";
  const code = codeInput.value.trim();
  if (!code) {
    setCodeError("Enter a code, for example P07.");
    codeInput.focus();
    return;
  }
  setCodeError(null);
  createBtn.disabled = true;
  try {
    const p = await api("/participants", { method: "POST", body: { code, notes: notesInput.value.trim() } });
    form.reset();
    createOk.replaceChildren(
      el("span", { class: "badge badge-ok" }, `Created ${p.code}`),
      " ",
      el("a", { href: `/calibration?participant_id=${p.id}` }, "Calibrate now →"),
    );
    await refresh();
  } catch (err) {
    setCodeError(err.message);
    codeInput.focus();
  } finally {
    createBtn.disabled = false;
  }
});

codeInput.addEventListener("input", () => setCodeError(null));
refresh();
