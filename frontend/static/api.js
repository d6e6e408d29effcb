// Talking to the console's JSON API (/api/v1) and small helpers shared by the pages.
// Every error that reaches the user says what to do next.

export const API = "/api/v1";

export class ApiError extends Error {
  constructor(message, status) {
    super(message);
    this.status = status;
  }
}

// Server messages are written as lower-case clauses ("no calibration is running"); show them
// as sentences.
export function sentence(text) {
  const t = String(text ?? "").trim();
  if (!t) return "";
  const first = t.charAt(0).toUpperCase() + t.slice(1);
  return /[.!?…]$/.test(first) ? first : `${first}.`;
}

const FIELD_NAMES = { code: "Code", notes: "Notes", participant_id: "Participant", method: "Method" };

// FastAPI answers 422 with a list of {loc, msg}; our own errors with a sentence.
function detailText(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail
      .map((d) => {
        const field = Array.isArray(d.loc) ? d.loc[d.loc.length - 1] : "";
        const name = FIELD_NAMES[field] || field;
        return name ? `${name}: ${d.msg}` : d.msg;
      })
      .join(". ");
  }
  return "";
}

// The login's CSRF token (a cookie the server sets at login), echoed on every request that
// changes something, so that another site cannot act through this browser's login.
export function csrfHeaders() {
  const m = document.cookie.match(/(?:^|;\s*)vergence_csrf=([^;]+)/);
  return m ? { "X-CSRF-Token": decodeURIComponent(m[1]) } : {};
}

const LOGGED_OUT =
  "You are logged out (a login lasts 12 hours, or it was ended). Log in again in a new tab (/login), then retry here: nothing on this page is lost.";

export async function api(path, { method = "GET", body, signal } = {}) {
  let resp;
  const headers = { ...(method === "GET" ? {} : csrfHeaders()), ...(body === undefined ? {} : { "Content-Type": "application/json" }) };
  try {
    resp = await fetch(API + path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      signal,
      cache: "no-store",
    });
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new ApiError(
      "The console server is not answering. Check that it is running, then reload this page.",
      0,
    );
  }
  let data = null;
  const text = await resp.text();
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = null;
    }
  }
  if (!resp.ok) throw errorOf(resp, data, path);
  return data;
}

function errorOf(resp, data, path) {
  if (resp.status === 401 && path !== "/auth/login") return new ApiError(LOGGED_OUT, 401);
  const msg =
    (data && detailText(data.detail)) ||
    `The server answered ${resp.status} ${resp.statusText || ""}. Reload the page and try again; if it persists, check the server log.`;
  return new ApiError(sentence(msg), resp.status);
}

// The ApiError for a response that is not ok (its JSON detail as a sentence), for callers that
// fetch something other than JSON (downloads).
export async function responseError(resp) {
  let data = null;
  try {
    data = JSON.parse(await resp.text());
  } catch {
    data = null;
  }
  return errorOf(resp, data, "");
}

// A size for people: "840 kB", "7.9 MB".
export function fmtBytes(n) {
  if (!Number.isFinite(n)) return "–";
  if (n < 1000) return `${n} B`;
  if (n < 1e6) return `${Math.round(n / 1000)} kB`;
  if (n < 1e9) return `${(n / 1e6).toFixed(1)} MB`;
  return `${(n / 1e9).toFixed(2)} GB`;
}

// Element helper: el("td", {class: "num"}, "1.2").
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

export const $ = (sel, root = document) => root.querySelector(sel);

export function fmt(x, digits = 1) {
  return typeof x === "number" && Number.isFinite(x) ? x.toFixed(digits) : "–";
}

export function fmtVec(v, digits = 1) {
  return Array.isArray(v) ? v.map((x) => fmt(x, digits)).join(", ") : "–";
}

export function fmtDuration(s) {
  if (typeof s !== "number" || !Number.isFinite(s) || s < 0) return "–";
  const m = Math.floor(s / 60);
  const sec = Math.floor(s % 60);
  return `${m}:${String(sec).padStart(2, "0")}`;
}

export function fmtDate(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return iso;
  return d.toLocaleString(undefined, { year: "numeric", month: "short", day: "numeric", hour: "2-digit", minute: "2-digit" });
}

export function pct(x) {
  return typeof x === "number" && Number.isFinite(x) ? `${(100 * x).toFixed(1)} %` : "–";
}

// A notice box (error, warn, ok, info) with a title and an optional next step.
export function showNotice(container, kind, title, text) {
  container.replaceChildren();
  if (!title && !text) {
    container.hidden = true;
    return;
  }
  container.hidden = false;
  container.append(el("div", { class: `notice notice-${kind}`, role: kind === "error" ? "alert" : "status" }, title ? el("strong", {}, title) : null, text || null));
}

// Run fn now and then every interval ms; at most one request in flight.
export function poll(fn, intervalMs) {
  let stopped = false;
  let timer = null;
  const tick = async () => {
    if (stopped) return;
    try {
      await fn();
    } finally {
      if (!stopped) timer = setTimeout(tick, intervalMs);
    }
  };
  tick();
  return () => {
    stopped = true;
    if (timer) clearTimeout(timer);
  };
}

export async function loadParticipants() {
  return api("/participants");
}

// Fill a <select> with participants, keeping or setting the chosen id.
export function fillParticipantSelect(select, participants, chosenId) {
  const keep = chosenId ?? select.value;
  select.replaceChildren(el("option", { value: "" }, participants.length ? "Choose a participant…" : "No participants yet"));
  for (const p of participants) {
    const label = p.accepted_calibration_id ? `${p.code}` : `${p.code} (not calibrated)`;
    select.append(el("option", { value: String(p.id) }, label));
  }
  if (keep !== undefined && keep !== null && keep !== "") select.value = String(keep);
}

export const HEALTH_LABEL = {
  ok: "OK",
  degraded: "Degraded",
  fault: "Fault",
  disconnected: "Disconnected",
  connecting: "Connecting",
};

// The emergency stop's keys: Space or Escape stop the arm from anywhere on the page (Space
// still types a space in a text box), and a hint says when the 3-D view (an iframe) has the
// keyboard, where key presses never reach this page. ``stop`` must never wait for anything.
function typingIn(t) {
  if (!t) return false;
  if (t.isContentEditable || t.tagName === "TEXTAREA") return true;
  return t.tagName === "INPUT" && !["radio", "checkbox", "button", "submit", "reset", "range"].includes(t.type);
}

export function bindEmergencyStopKeys(stop, keyHint) {
  window.addEventListener(
    "keydown",
    (ev) => {
      const space = ev.code === "Space" || ev.key === " ";
      if (ev.key === "Escape" || (space && !typingIn(ev.target))) {
        ev.preventDefault();
        ev.stopPropagation();
        if (!ev.repeat) stop();
      }
    },
    { capture: true },
  );
  // A focused button would otherwise also "click" on the Space key's release.
  window.addEventListener(
    "keyup",
    (ev) => {
      if ((ev.code === "Space" || ev.key === " ") && !typingIn(ev.target)) ev.preventDefault();
    },
    { capture: true },
  );
  if (!keyHint) return;
  window.addEventListener("blur", () => {
    setTimeout(() => {
      keyHint.hidden = !(document.activeElement && document.activeElement.tagName === "IFRAME");
    }, 0);
  });
  window.addEventListener("focus", () => {
    keyHint.hidden = true;
  });
}

// Copy to the clipboard; on a plain-http address the clipboard API is missing: select instead.
export async function copyField(input, button) {
  let ok = false;
  try {
    if (navigator.clipboard && window.isSecureContext) {
      await navigator.clipboard.writeText(input.value);
      ok = true;
    }
  } catch {
    ok = false;
  }
  if (!ok) {
    input.focus();
    input.select();
    try {
      ok = document.execCommand("copy");
    } catch {
      ok = false;
    }
  }
  const old = button.textContent;
  button.textContent = ok ? "Copied ✓" : "Press Ctrl+C";
  setTimeout(() => {
    button.textContent = old;
  }, 2500);
  return ok;
}

// POST a FormData with upload progress (fetch cannot report it): onProgress(fraction) while
// the bytes go out, onSent() once they are all sent and the server is working on them.
// Errors come back as ApiError sentences, like api()'s.
export function uploadWithProgress(path, body, { onProgress = () => {}, onSent = () => {} } = {}) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", API + path);
    for (const [k, v] of Object.entries(csrfHeaders())) xhr.setRequestHeader(k, v);
    xhr.upload.addEventListener("progress", (ev) => {
      if (ev.lengthComputable) onProgress(ev.loaded / ev.total);
    });
    xhr.upload.addEventListener("load", () => onSent());
    xhr.addEventListener("load", () => {
      let data = null;
      try {
        data = JSON.parse(xhr.responseText);
      } catch {
        data = null;
      }
      if (xhr.status >= 200 && xhr.status < 300) return resolve(data);
      const msg = (data && detailText(data.detail)) || `The server answered ${xhr.status}. Check the server log.`;
      reject(new ApiError(sentence(msg), xhr.status));
    });
    xhr.addEventListener("error", () => reject(new ApiError("The console server is not answering. Check that it is running, then try again.", 0)));
    xhr.send(body);
  });
}
