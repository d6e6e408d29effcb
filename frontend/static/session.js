// The top bar's login box: log out ends this login on the server, then shows the login page.
import { api } from "./api.js";

document.getElementById("logout")?.addEventListener("click", async () => {
  try {
    await api("/auth/logout", { method: "POST" });
  } catch {
    // Already logged out: the login page is where this ends either way.
  }
  window.location.assign("/login");
});
