// The eye camera's calibration wizard: upload chessboard pictures (with progress), see the fit,
// every picture with its detected corners and error, then accept or reject.
import { api, el, fmt, fmtDate, showNotice, uploadWithProgress, $ } from "./api.js";

const form = $("#cal-form");
const errorBox = $("#cal-error");
const progress = $("#cal-progress");
const status = $("#cal-status");
const submit = $("#cal-submit");
let shown = null;

const VERDICT = {
  good: ["ok", "A good fit.", "The corners reproject within half a pixel on average: accept it to use it for the eye."],
  fair: ["ok", "A usable fit.", "Under a pixel on average. More pictures near the image corners and at steeper angles usually make it better."],
  poor: ["error", "A poor fit.", "Over a pixel on average: check the square size and the corner counts, use sharper pictures of a flat board, and calibrate again."],
};

function setProgress(f) {
  progress.setAttribute("aria-valuenow", String(Math.round(100 * f)));
  progress.firstElementChild.style.width = `${Math.round(100 * f)}%`;
}

function upload(body) {
  return uploadWithProgress("/camera-calibrations", body, {
    onProgress: (f) => {
      setProgress(f);
      status.textContent = `Uploading… ${Math.round(100 * f)} %`;
    },
    onSent: () => {
      setProgress(1);
      progress.classList.add("busy");
      status.textContent = "Finding the corners and fitting the camera…";
    },
  });
}

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  showNotice(errorBox, "", null, null);
  const files = [...($("#cam-pictures").files || [])];
  if (files.length < 3) return showNotice(errorBox, "error", "Choose at least 3 pictures.", "10–20 pictures of the whole board at varied angles give a good fit.");
  const cols = Number($("#cam-cols").value), rows = Number($("#cam-rows").value), square = Number($("#cam-square").value);
  if (!(cols >= 2 && rows >= 2)) return showNotice(errorBox, "error", "Count the inner corners.", "At least 2 across and 2 down: the corners where four squares meet, not the squares.");
  if (!(square > 0)) return showNotice(errorBox, "error", "Give the square size in millimetres.", "Measure one printed square with a ruler.");
  const body = new FormData();
  for (const f of files) body.append("pictures", f, f.name);
  body.append("columns", String(cols));
  body.append("rows", String(rows));
  body.append("square_mm", String(square));
  body.append("camera", $("#cam-name").value.trim() || "eye camera");
  submit.disabled = true;
  progress.hidden = false;
  progress.classList.remove("busy");
  setProgress(0);
  try {
    const rec = await upload(body);
    status.textContent = "";
    progress.hidden = true;
    await loadList();
    show(rec);
  } catch (err) {
    status.textContent = "";
    progress.hidden = true;
    showNotice(errorBox, "error", "The camera was not calibrated; nothing was stored.", err.message);
  } finally {
    submit.disabled = false;
    progress.classList.remove("busy");
  }
});

function show(rec) {
  shown = rec;
  $("#result").hidden = false;
  const [kind, title, text] = VERDICT[rec.verdict];
  const used = rec.pictures.filter((p) => p.found).length;
  showNotice($("#result-verdict"), kind, `${title} RMS reprojection error ${fmt(rec.rms_px, 3)} px over ${used} of ${rec.pictures.length} pictures.`, text);
  const d = rec.distortion.map((v) => fmt(v, 4)).join(", ");
  $("#intrinsics").replaceChildren(
    ...[
      ["Image size", `${rec.width_px} × ${rec.height_px} px`],
      ["Focal length fx, fy", `${fmt(rec.fx_px, 1)}, ${fmt(rec.fy_px, 1)} px`],
      ["Image centre u0, v0", `${fmt(rec.u0_px, 1)}, ${fmt(rec.v0_px, 1)} px`],
      ["Horizontal field of view", `${fmt((2 * Math.atan(rec.width_px / (2 * rec.fx_px)) * 180) / Math.PI, 1)}°`],
      ["Distortion k1, k2, p1, p2, k3", d],
      ["Chessboard", `${rec.board.columns} × ${rec.board.rows} inner corners, ${fmt(rec.board.square_mm, 1)} mm squares`],
      ["Status", rec.status],
    ].map(([k, v]) => el("tr", {}, el("th", { scope: "row" }, k), el("td", {}, v))),
  );
  const worst = Math.max(1e-9, ...rec.pictures.filter((p) => p.found).map((p) => p.rms_px));
  $("#pictures").replaceChildren(
    ...rec.pictures.map((p) =>
      el(
        "figure",
        { class: `cam-picture${p.found ? "" : " cam-missing"}`, "data-index": String(p.index) },
        el("a", { href: p.url, target: "_blank", rel: "noopener" }, el("img", { src: p.url, alt: `${p.name} with its detected corners`, loading: "lazy" })),
        el(
          "figcaption",
          {},
          el("span", { class: "cam-pic-name" }, p.name),
          p.found
            ? el("span", { class: "cam-bar", title: `${fmt(p.rms_px, 3)} px` }, el("span", { style: `width:${Math.round((100 * p.rms_px) / worst)}%` }), ` ${fmt(p.rms_px, 2)} px`)
            : el("strong", { class: "cam-none" }, "no board found: not used"),
        ),
      ),
    ),
  );
  const pending = rec.status === "pending";
  $("#accept").disabled = !pending || rec.verdict === "poor";
  $("#reject").disabled = !pending;
  $("#result").scrollIntoView({ behavior: "smooth", block: "start" });
}

async function decide(what) {
  if (!shown) return;
  try {
    const rec = await api(`/camera-calibrations/${shown.id}/${what}`, { method: "POST" });
    await loadList();
    show(rec);
    showNotice($("#result-verdict"), "ok", what === "accept" ? "Accepted." : "Rejected.", what === "accept" ? "The eye uses this calibration from its next start." : "Take new pictures and calibrate again.");
  } catch (err) {
    showNotice($("#result-verdict"), "error", "Nothing was changed.", err.message);
  }
}
$("#accept").addEventListener("click", () => decide("accept"));
$("#reject").addEventListener("click", () => decide("reject"));

async function loadList() {
  const body = $("#cal-table tbody");
  let rows;
  try {
    rows = await api("/camera-calibrations");
  } catch (err) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "8" }, err.message)));
    return;
  }
  if (!rows.length) {
    body.replaceChildren(el("tr", {}, el("td", { colspan: "8", class: "muted" }, "None yet: calibrate the camera above.")));
    return;
  }
  rows.sort((a, b) => b.id - a.id);
  body.replaceChildren(
    ...rows.map((r) =>
      el(
        "tr",
        { "data-calibration-id": String(r.id) },
        el("td", {}, fmtDate(r.created_at)),
        el("td", {}, r.camera),
        el("td", { class: "num" }, `${r.width_px} × ${r.height_px}`),
        el("td", { class: "num" }, `${fmt(r.fx_px, 1)}, ${fmt(r.fy_px, 1)}`),
        el("td", { class: "num" }, `${fmt(r.u0_px, 1)}, ${fmt(r.v0_px, 1)}`),
        el("td", { class: "num" }, `${fmt(r.rms_px, 3)} px`),
        el("td", {}, r.status),
        el("td", {}, el("button", { type: "button", class: "btn btn-small", onclick: () => show(r) }, "Show")),
      ),
    ),
  );
}

loadList();
