// Accounts: everyone changes their own password and keeps their own API tokens (a new token is
// shown once, with an example); admins also make accounts, change roles, disable and enable
// them, reset passwords, and read the export log.
import { api, copyField, el, fmtDate, showNotice, $ } from "./api.js";

const MIN_PASSWORD = 10;
const LOG_PAGE = 50;
const ROLE_TEXT = { admin: "admin", clinician: "clinician", analyst: "analyst" };

let me = null;
let users = [];
let logItems = [];
let logTotal = 0;
let shownTokenId = null; // the new token whose secret is on the page


function loginAgain(box, title) {
  showNotice(box, "ok", title, null);
  box.querySelector(".notice").append(" ", el("a", { class: "btn btn-small btn-primary", href: "/login?next=%2Faccounts" }, "Log in again →"));
}

async function init() {
  try {
    me = await api("/auth/me");
  } catch (err) {
    showNotice($("#me-error"), "error", "Your login could not be checked.", err.message);
    return;
  }
  await loadTokens();
  if (me.role === "admin") {
    $("#admin-users").hidden = false;
    $("#admin-log").hidden = false;
    await Promise.all([loadUsers(), loadLog(true)]);
  }
}

// ---- your password ----
$("#pw-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const box = $("#pw-msg");
  showNotice(box, "", null, null);
  const current = $("#pw-current").value;
  const next = $("#pw-new").value;
  if (!current) return showNotice(box, "error", "Type your current password first.", "It proves that it is you changing it.");
  if (next.length < MIN_PASSWORD) return showNotice(box, "error", `The new password needs at least ${MIN_PASSWORD} characters.`, "A short sentence is long enough and easy to remember.");
  if (next.trim() !== next) return showNotice(box, "error", "The new password must not begin or end with a space.", null);
  if (next !== $("#pw-repeat").value) return showNotice(box, "error", "The two new passwords differ.", "Type the new password twice, the same both times.");
  const btn = $("#pw-save");
  btn.disabled = true;
  try {
    await api("/auth/password", { method: "POST", body: { current_password: current, new_password: next } });
    $("#pw-form").reset();
    // A changed password ends the account's logins; this one may be among them.
    try {
      await api("/auth/me");
      showNotice(box, "ok", "Password changed.", "Your other logins (other browsers, tablets) have ended: log in there with the new password.");
    } catch {
      loginAgain(box, "Password changed. Every login of yours has ended, this one too: log in with the new password.");
    }
  } catch (err) {
    showNotice(box, "error", "The password was not changed.", err.message);
  } finally {
    btn.disabled = false;
  }
});

// ---- your API tokens ----
async function loadTokens() {
  const body = $("#tokens-table tbody");
  let tokens;
  try {
    tokens = await api("/auth/tokens");
  } catch (err) {
    showNotice($("#tok-msg"), "error", "Your API tokens could not be loaded.", err.message);
    return;
  }
  if (!tokens.length) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "5", class: "muted" }, "No API tokens yet.")));
    return;
  }
  tokens.sort((a, b) => (a.revoked_at ? 1 : 0) - (b.revoked_at ? 1 : 0) || b.id - a.id);
  body.replaceChildren(...tokens.map(tokenRow));
}

function tokenRow(t) {
  const cell = el("td", {});
  if (!t.revoked_at) {
    const btn = el("button", { type: "button", class: "btn btn-small", "aria-label": `Revoke token ${t.name}` }, "Revoke…");
    btn.addEventListener("click", () => confirmRevoke(t, cell));
    cell.append(btn);
  }
  return el(
    "tr",
    { "data-token-id": String(t.id), class: t.revoked_at ? "acc-revoked" : null },
    el("td", {}, el("strong", {}, t.name)),
    el("td", {}, fmtDate(t.created_at)),
    el("td", {}, t.last_used_at ? fmtDate(t.last_used_at) : el("span", { class: "muted" }, "never")),
    el("td", {}, t.revoked_at ? el("span", { class: "badge badge-neutral" }, `revoked ${fmtDate(t.revoked_at)}`) : el("span", { class: "badge badge-ok" }, "active")),
    cell,
  );
}

function confirmRevoke(t, cell) {
  const yes = el("button", { type: "button", class: "btn btn-small btn-primary" }, "Yes, revoke");
  const no = el("button", { type: "button", class: "btn btn-small" }, "Keep it");
  cell.replaceChildren(el("div", { class: "small", role: "alertdialog", "aria-label": `Revoke token ${t.name}?` }, `Scripts using “${t.name}” stop working at once.`, el("div", { class: "row acc-confirm" }, yes, no)));
  yes.focus();
  no.addEventListener("click", () => loadTokens());
  yes.addEventListener("click", async () => {
    yes.disabled = true;
    try {
      await api(`/auth/tokens/${t.id}`, { method: "DELETE" });
      if (t.id === shownTokenId) {
        $("#tok-new").hidden = true;
        $("#tok-secret").value = "";
        shownTokenId = null;
      }
      await loadTokens();
      showNotice($("#tok-msg"), "ok", `Token “${t.name}” revoked.`, "Scripts using it are refused from now on.");
    } catch (err) {
      await loadTokens();
      showNotice($("#tok-msg"), "error", "The token was not revoked.", err.message);
    }
  });
}

$("#tok-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const box = $("#tok-msg");
  showNotice(box, "", null, null);
  const name = $("#tok-name").value.trim();
  if (!name) {
    $("#tok-name").focus();
    return showNotice(box, "error", "Give the token a name first.", "Say what it is for, so you know which one to revoke later.");
  }
  const btn = $("#tok-create");
  btn.disabled = true;
  try {
    const t = await api("/auth/tokens", { method: "POST", body: { name } });
    $("#tok-name").value = "";
    $("#tok-secret").value = t.token;
    shownTokenId = t.id;
    $("#tok-example").textContent = `curl -H "Authorization: Bearer ${t.token}" ${location.origin}/api/v1/sessions`;
    $("#tok-new").hidden = false;
    showNotice(box, "ok", `Token “${t.name}” made.`, "Copy it now: it is not shown again. Anyone with it can read the study data as you.");
    await loadTokens();
    $("#tok-secret").focus();
    $("#tok-secret").select();
  } catch (err) {
    showNotice(box, "error", "The token was not made.", err.message);
  } finally {
    btn.disabled = false;
  }
});
$("#tok-copy").addEventListener("click", () => copyField($("#tok-secret"), $("#tok-copy")));

// ---- accounts (admin) ----
async function loadUsers() {
  try {
    users = await api("/users");
  } catch (err) {
    showNotice($("#users-msg"), "error", "The accounts could not be loaded.", err.message);
    return;
  }
  $("#users-table tbody").replaceChildren(...users.map(userRow));
}

function userRow(u) {
  const self = me?.user?.id === u.id;
  if (self) {
    // Nobody disables or demotes themselves (the server refuses it too): the console must keep an admin.
    return el(
      "tr",
      { "data-user": u.username },
      el("td", {}, el("strong", {}, u.username), el("span", { class: "muted" }, " (you)")),
      el("td", {}, ROLE_TEXT[u.role] || u.role),
      el("td", {}, el("span", { class: "badge badge-ok" }, "active")),
      el("td", {}, fmtDate(u.created_at)),
      el("td", { class: "small muted" }, "Your own account: change your password above. Another admin can change your role or disable you."),
    );
  }
  const roleSel = el("select", { "aria-label": `Role of ${u.username}`, class: "acc-role" }, ...Object.keys(ROLE_TEXT).map((r) => el("option", { value: r }, ROLE_TEXT[r])));
  roleSel.value = u.role;
  const saveRole = el("button", { type: "button", class: "btn btn-small", disabled: true }, "Change role");
  saveRole.setAttribute("aria-label", `Change role of ${u.username}`);
  roleSel.addEventListener("change", () => {
    saveRole.disabled = roleSel.value === u.role;
  });
  saveRole.addEventListener("click", () => patchUser(u, { role: roleSel.value }, `${u.username} is now ${roleSel.value}.`));
  const toggle = el("button", { type: "button", class: "btn btn-small", "aria-label": `${u.active ? "Disable" : "Enable"} ${u.username}` }, u.active ? "Disable" : "Enable");
  toggle.addEventListener("click", () =>
    patchUser(u, { active: !u.active }, u.active ? `${u.username} is disabled: their logins and API tokens have ended.` : `${u.username} can log in again (their old API tokens stay revoked).`),
  );
  const reset = el("button", { type: "button", class: "btn btn-small", "aria-label": `Reset password of ${u.username}` }, "Reset password…");
  const actions = el("td", {}, el("div", { class: "row acc-actions" }, reset, toggle));
  reset.addEventListener("click", () => {
    const input = el("input", { type: "text", class: "acc-input", "aria-label": `New password for ${u.username}`, autocomplete: "off", spellcheck: "false" });
    const set = el("button", { type: "button", class: "btn btn-small btn-primary", "aria-label": `Set the new password of ${u.username}` }, "Set password");
    const cancel = el("button", { type: "button", class: "btn btn-small" }, "Cancel");
    const form = el("div", { class: "acc-reset" }, input, el("div", { class: "row acc-confirm" }, set, cancel));
    actions.append(form);
    reset.disabled = true;
    input.focus();
    cancel.addEventListener("click", () => {
      form.remove();
      reset.disabled = false;
    });
    set.addEventListener("click", () => {
      if (input.value.length < MIN_PASSWORD) return showNotice($("#users-msg"), "error", `A password needs at least ${MIN_PASSWORD} characters.`, null);
      patchUser(u, { password: input.value }, `${u.username}'s password is reset: tell them the new one in person. Their logins have ended.`);
    });
  });
  return el(
    "tr",
    { "data-user": u.username, class: u.active ? null : "acc-revoked" },
    el("td", {}, el("strong", {}, u.username)),
    el("td", {}, el("div", { class: "row acc-actions" }, roleSel, saveRole)),
    el("td", {}, u.active ? el("span", { class: "badge badge-ok" }, "active") : el("span", { class: "badge badge-neutral" }, "disabled")),
    el("td", {}, fmtDate(u.created_at)),
    actions,
  );
}

async function patchUser(u, body, okText) {
  const box = $("#users-msg");
  showNotice(box, "", null, null);
  // The table is refreshed before the notice, so what the notice says is already in the table.
  try {
    await api(`/users/${u.id}`, { method: "PATCH", body });
    await loadUsers();
    showNotice(box, "ok", okText, null);
  } catch (err) {
    await loadUsers();
    showNotice(box, "error", `${u.username} was not changed.`, err.message);
  }
}

$("#user-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const box = $("#users-msg");
  showNotice(box, "", null, null);
  const username = $("#new-username").value.trim().toLowerCase();
  const password = $("#new-password").value;
  const role = $("#new-role").value;
  if (username.length < 2) return showNotice(box, "error", "Type a username of 2 to 32 characters.", "Lower-case letters, digits, “.”, “_” or “-”, e.g. a.smith.");
  if (password.length < MIN_PASSWORD) return showNotice(box, "error", `The initial password needs at least ${MIN_PASSWORD} characters.`, "They can change it on this page after logging in.");
  const btn = $("#create-user");
  btn.disabled = true;
  try {
    const u = await api("/users", { method: "POST", body: { username, password, role } });
    $("#user-form").reset();
    await loadUsers();
    showNotice(box, "ok", `Account “${u.username}” (${u.role}) made.`, "Tell them the initial password in person; they can change it here after logging in.");
  } catch (err) {
    showNotice(box, "error", "The account was not made.", err.message);
  } finally {
    btn.disabled = false;
  }
});

// ---- the export log (admin) ----
async function loadLog(reset) {
  const box = $("#log-msg");
  try {
    const page = await api(`/exports/log?offset=${reset ? 0 : logItems.length}&limit=${LOG_PAGE}`);
    logItems = reset ? page.items : logItems.concat(page.items);
    logTotal = page.total;
    showNotice(box, "", null, null);
  } catch (err) {
    showNotice(box, "error", "The export log could not be loaded.", err.message);
    return;
  }
  const body = $("#log-table tbody");
  if (!logItems.length) body.replaceChildren(el("tr", {}, el("td", { colspan: "5", class: "muted" }, "Nothing has been exported yet.")));
  else
    body.replaceChildren(
      ...logItems.map((e) =>
        el(
          "tr",
          { "data-log-id": String(e.id) },
          el("td", {}, fmtDate(e.at)),
          el("td", {}, e.username),
          el("td", {}, e.what === "session" ? el("a", { href: `/sessions?session_id=${e.object_id}` }, `session ${e.object_id}`) : `${e.what} ${e.object_id}`),
          el("td", {}, e.formats || "–"),
          el("td", {}, e.via === "token" ? "API token (script)" : e.via === "console" ? "console" : e.via),
        ),
      ),
    );
  $("#log-more").hidden = logItems.length >= logTotal;
  $("#log-count").textContent = logTotal ? `${logItems.length} of ${logTotal} shown` : "";
}
$("#log-more").addEventListener("click", () => loadLog(false));
$("#log-refresh").addEventListener("click", () => loadLog(true));

init();
