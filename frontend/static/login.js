// The login form: on success, back to the page that sent the user here.
import { api, showNotice, $ } from "./api.js";

const form = $("#login-form");
const box = $("#login-error");

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const username = $("#username").value.trim();
  const password = $("#password").value;
  if (!username || !password) {
    showNotice(box, "error", "Enter your username and password.", null);
    return;
  }
  const btn = $("#login-submit");
  btn.disabled = true;
  btn.textContent = "Logging in…";
  try {
    await api("/auth/login", { method: "POST", body: { username, password } });
    const next = form.dataset.next || "/";
    window.location.assign(next.startsWith("/") && !next.startsWith("//") ? next : "/");
  } catch (err) {
    showNotice(box, "error", "You are not logged in.", err.message);
    $("#password").select();
    btn.disabled = false;
    btn.textContent = "Log in";
  }
});
$("#username").focus();
