// Participants page: create form (errors inline) and the list with each participant's calibrations;
// archive a participant (their data stays, they leave the pickers) and bring them back.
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
const showArchived = $("#show-archived");
const listOk = $("#list-ok");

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

function archivedNote(p) {
  return el(
    "div",
    { class: "small muted" },
    el("span", { class: "badge badge-neutral" }, "Archived"),
    ` ${fmtDate(p.archived_at)}${p.archived_by ? ` by ${p.archived_by}` : ""}`,
  );
}

async function setArchived(p, archived) {
  showNotice(listError, "", null, null);
  listOk.textContent = "";
  try {
    await api(`/participants/${p.id}/${archived ? "archive" : "unarchive"}`, { method: "POST" });
    await refresh();
    listOk.textContent = archived
      ? `${p.code} is archived: their sessions, calibrations and runs are kept and can still be exported. Tick “Show archived participants” to see them.`
      : `${p.code} is back in use: they can be calibrated and recorded again.`;
  } catch (err) {
    await refresh();
    showNotice(listError, "error", `${p.code} was not ${archived ? "archived" : "un-archived"}.`, err.message);
  }
}

function confirmArchive(p, cell) {
  const yes = el("button", { type: "button", class: "btn btn-small btn-primary" }, `Yes, archive ${p.code}`);
  const no = el("button", { type: "button", class: "btn btn-small" }, "Keep in use");
  cell.replaceChildren(
    el(
      "div",
      { class: "small", role: "alertdialog", "aria-label": `Archive ${p.code}?` },
      `Archive ${p.code}? Nothing is deleted: their data stays and can be exported, but they leave the participant lists and cannot be calibrated or recorded until un-archived.`,
      el("div", { class: "row acc-confirm" }, yes, no),
    ),
  );
  yes.focus();
  no.addEventListener("click", () => refresh());
  yes.addEventListener("click", () => {
    yes.disabled = true;
    setArchived(p, true);
  });
}

function actions(p) {
  const cell = el("td", {});
  if (p.archived) {
    const back = el("button", { type: "button", class: "btn btn-small", "aria-label": `Un-archive ${p.code}` }, "Un-archive");
    back.addEventListener("click", () => {
      back.disabled = true;
      setArchived(p, false);
    });
    cell.append(el("div", { class: "row", style: "gap:0.4rem" }, back));
    return cell;
  }
  const archive = el("button", { type: "button", class: "btn btn-small", "aria-label": `Archive ${p.code}` }, "Archive…");
  archive.addEventListener("click", () => confirmArchive(p, cell));
  cell.append(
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
      archive,
    ),
  );
  return cell;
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
    { "data-participant": p.code, class: p.archived ? "acc-revoked" : null },
    el("td", {}, el("strong", {}, p.code), p.archived ? archivedNote(p) : null),
    el("td", { class: "small" }, fmtDate(p.created_at)),
    el("td", { class: "small" }, p.notes || el("span", { class: "muted" }, "–")),
    el("td", {}, calError ? el("span", { class: "field-error" }, calError) : calibrationList(p, calibrations)),
    actions(p),
  );
}

async function refresh() {
  try {
    const participants = await api(`/participants?archived=${showArchived.checked ? "include" : "exclude"}`);
    const nArchived = participants.filter((p) => p.archived).length;
    count.textContent =
      (participants.length === 1 ? "1 participant" : `${participants.length} participants`) + (nArchived ? `, ${nArchived} archived` : "");
    if (!participants.length) {
      tbody.replaceChildren(
        el(
          "tr",
          {},
          el("td", { colspan: 5, class: "muted" }, showArchived.checked ? "No participants yet. Create the first one with the form above." : "No participants in use. Create one with the form above; archived ones are listed with “Show archived participants”."),
        ),
      );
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
showArchived.addEventListener("change", () => {
  listOk.textContent = "";
  refresh();
});
refresh();
