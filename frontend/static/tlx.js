// NASA-TLX questionnaire, participant-facing (paper 001, section III-C).
// One subscale per screen (21 big tick buttons, arrow keys move the rating, Enter = Next), then,
// when the clinician enabled them (?pairs=1), the 15 pairwise comparisons, a review, Submit.
// ?results=1 shows the per-subroutine means as a bar chart (the paper's Fig. 4) instead.

import { api, el, $, fmt } from "./api.js";

const params = new URLSearchParams(window.location.search);
const intParam = (name) => {
  const v = params.get(name);
  if (v === null || v === "") return null;
  const n = Number(v);
  return Number.isInteger(n) ? n : NaN;
};
const ctx = {
  participant_id: intParam("participant_id"),
  study_id: intParam("study_id"),
  reaching_run_id: intParam("reaching_run_id"),
  subroutine: intParam("subroutine"),
  pairs: params.get("pairs") === "1",
  results: params.get("results") === "1",
};

const screenBox = $("#tlx-screen");
const errorBox = $("#tlx-error");
const progress = $("#tlx-progress");

let scales = [];
let pairs = [];
let step = 0;
const ratings = {};
const choices = []; // index -> chosen key
let submitting = false;
let saved = null;

function showError(title, next) {
  errorBox.replaceChildren();
  if (!title) {
    errorBox.hidden = true;
    return;
  }
  errorBox.hidden = false;
  errorBox.append(el("strong", {}, title), next ? el("p", {}, next) : null);
}

// The screens in order: six scales, the pairs if enabled, the review, the thank-you.
function screens() {
  const list = scales.map((s, i) => ({ kind: "scale", index: i }));
  if (ctx.pairs) pairs.forEach((_, i) => list.push({ kind: "pair", index: i }));
  list.push({ kind: "review" }, { kind: "done" });
  return list;
}

// Append to the screen, skipping the parts that do not apply (null).
function put(...nodes) {
  screenBox.append(...nodes.flat().filter((n) => n !== null && n !== undefined));
}

function bigButton(label, attrs = {}) {
  return el("button", { type: "button", class: "tlx-btn", ...attrs }, label);
}

function nav({ nextLabel = "Next", nextDisabled = false, onNext, back = true } = {}) {
  const row = el("div", { class: "tlx-nav" });
  row.append(
    back && step > 0
      ? bigButton("← Back", { id: "tlx-back", onclick: () => go(step - 1) })
      : el("span"),
  );
  if (onNext) {
    row.append(
      bigButton(nextLabel, {
        id: "tlx-next",
        class: "tlx-btn tlx-btn-primary",
        disabled: nextDisabled,
        onclick: onNext,
      }),
    );
  }
  return row;
}

function go(i) {
  const list = screens();
  step = Math.max(0, Math.min(list.length - 1, i));
  showError(null);
  render();
}

function render() {
  const list = screens();
  const sc = list[step];
  const nQuestions = list.length - 2;
  progress.textContent =
    sc.kind === "done" ? "" : sc.kind === "review" ? "Check your answers" : `Question ${step + 1} of ${nQuestions}`;
  screenBox.replaceChildren();
  if (sc.kind === "scale") renderScale(scales[sc.index]);
  else if (sc.kind === "pair") renderPair(sc.index);
  else if (sc.kind === "review") renderReview();
  else renderDone();
}

// -- one subscale ---------------------------------------------------------------------------
function setRating(key, value, focus = true) {
  ratings[key] = Math.max(0, Math.min(100, value));
  const ticks = screenBox.querySelectorAll(".tlx-tick");
  for (const t of ticks) {
    const on = Number(t.dataset.value) === ratings[key];
    t.setAttribute("aria-checked", on ? "true" : "false");
    t.tabIndex = on ? 0 : -1;
    if (on && focus) t.focus();
  }
  const shown = $("#tlx-value");
  if (shown) shown.textContent = String(ratings[key]);
  const next = $("#tlx-next");
  if (next) next.disabled = false;
}

function renderScale(s) {
  const value = ratings[s.key];
  const group = el("div", {
    class: "tlx-ticks",
    role: "radiogroup",
    "aria-label": `${s.title}: 0 (${s.low}) to 100 (${s.high})`,
  });
  for (let v = 0; v <= 100; v += 5) {
    const on = value === v;
    group.append(
      el(
        "button",
        {
          type: "button",
          class: `tlx-tick${v % 50 === 0 ? " major" : ""}`,
          role: "radio",
          "aria-checked": on ? "true" : "false",
          "aria-label": `${v}${v === 0 ? ` (${s.low})` : v === 100 ? ` (${s.high})` : ""}`,
          tabindex: on || (value === undefined && v === 0) ? "0" : "-1",
          "data-value": String(v),
          onclick: () => setRating(s.key, v),
        },
        el("span", { class: "tlx-tick-mark" }),
        el("span", { class: "tlx-tick-num" }, v % 10 === 0 ? String(v) : ""),
      ),
    );
  }
  const minus = bigButton("−", {
    class: "tlx-btn tlx-step",
    "aria-label": "Lower (−5)",
    onclick: () => setRating(s.key, (ratings[s.key] ?? 55) - 5),
  });
  const plus = bigButton("+", {
    class: "tlx-btn tlx-step",
    "aria-label": "Higher (+5)",
    onclick: () => setRating(s.key, (ratings[s.key] ?? 45) + 5),
  });
  put(
    el("h1", { class: "tlx-title", id: "tlx-title" }, s.title),
    el("p", { class: "tlx-question" }, s.question),
    el("p", { class: "tlx-desc" }, s.description),
    s.key === "performance"
      ? el(
          "p",
          { class: "tlx-note", id: "tlx-perf-note" },
          "On this scale LOW is good: the left end means you did the task perfectly, the right end means you failed.",
        )
      : null,
    el(
      "div",
      { class: "tlx-scale" },
      minus,
      el(
        "div",
        { class: "tlx-scale-body" },
        group,
        el(
          "div",
          { class: "tlx-anchors" },
          el("span", { class: "tlx-anchor low" }, s.low),
          el("span", { class: "tlx-anchor high" }, s.high),
        ),
      ),
      plus,
    ),
    el(
      "p",
      { class: "tlx-current" },
      "Your rating: ",
      el("strong", { id: "tlx-value" }, value === undefined ? "not chosen yet" : String(value)),
    ),
    nav({
      nextDisabled: value === undefined,
      onNext: () => next(),
    }),
    el("p", { class: "tlx-keys" }, "Keyboard: ← → change the rating, Enter goes on."),
  );
  const focusTarget = group.querySelector('[tabindex="0"]');
  if (focusTarget) focusTarget.focus();
}

// -- one pairwise comparison ------------------------------------------------------------------
function renderPair(i) {
  const [a, b] = pairs[i];
  const byKey = Object.fromEntries(scales.map((s) => [s.key, s]));
  const option = (key, side) =>
    el(
      "button",
      {
        type: "button",
        class: `tlx-choice${choices[i] === key ? " chosen" : ""}`,
        "data-key": key,
        "aria-pressed": choices[i] === key ? "true" : "false",
        onclick: () => choose(i, key),
      },
      el("span", { class: "tlx-choice-title" }, byKey[key].title),
      el("span", { class: "tlx-choice-desc" }, byKey[key].description),
      el("span", { class: "tlx-choice-key" }, side === "left" ? "← key" : "→ key"),
    );
  put(
    el("h1", { class: "tlx-title" }, "Which contributed more to your workload?"),
    el("p", { class: "tlx-question" }, `Comparison ${i + 1} of ${pairs.length}: choose one of the two.`),
    el("div", { class: "tlx-choices" }, option(a, "left"), option(b, "right")),
    nav({
      nextDisabled: choices[i] === undefined,
      onNext: choices[i] === undefined ? undefined : () => next(),
    }),
  );
  const chosen = screenBox.querySelector(".tlx-choice.chosen") || screenBox.querySelector(".tlx-choice");
  chosen.focus();
}

function choose(i, key) {
  choices[i] = key;
  go(step + 1);
}

// -- review, submit, thank-you ---------------------------------------------------------------
function renderReview() {
  const rows = scales.map((s, i) =>
    el(
      "tr",
      { "data-key": s.key },
      el("th", { scope: "row" }, s.title),
      el("td", { class: "num" }, ratings[s.key] === undefined ? "–" : String(ratings[s.key])),
      el("td", { class: "small" }, `${s.low} (0) – ${s.high} (100)`),
      el("td", {}, bigButton("Change", { class: "tlx-btn tlx-btn-small", onclick: () => go(i) })),
    ),
  );
  const missing = scales.filter((s) => ratings[s.key] === undefined);
  const pairsLeft = ctx.pairs ? pairs.filter((_, i) => choices[i] === undefined).length : 0;
  put(
    el("h1", { class: "tlx-title" }, "Check your answers"),
    el("table", { class: "tlx-review" }, el("tbody", {}, rows)),
    ctx.pairs
      ? el(
          "p",
          { class: "tlx-desc" },
          pairsLeft ? `${pairsLeft} comparisons are not answered yet.` : "All 15 comparisons are answered.",
        )
      : null,
    missing.length || pairsLeft
      ? el("p", { class: "tlx-note" }, "Go back and answer every question before submitting.")
      : null,
    nav({
      nextLabel: "Submit",
      nextDisabled: Boolean(missing.length || pairsLeft),
      onNext: () => submit(),
    }),
  );
  const s = $("#tlx-next");
  if (s && !s.disabled) s.focus();
}

async function submit() {
  if (submitting) return;
  submitting = true;
  const btn = $("#tlx-next");
  if (btn) {
    btn.disabled = true;
    btn.textContent = "Saving…";
  }
  const body = { participant_id: ctx.participant_id, ratings: { ...ratings } };
  for (const k of ["study_id", "reaching_run_id", "subroutine"]) if (ctx[k] !== null) body[k] = ctx[k];
  if (ctx.pairs) body.pairwise = pairs.map(([a, b], i) => [a, b, choices[i]]);
  try {
    saved = await api("/tlx/responses", { method: "POST", body });
    go(step + 1);
  } catch (err) {
    showError(
      `Your answers were not saved. ${err.message}`,
      "Nothing was lost: correct the answer named above (use Change or Back) and press Submit again. If it happens again, please ask the clinician.",
    );
    if (btn) {
      btn.disabled = false;
      btn.textContent = "Submit";
    }
  } finally {
    submitting = false;
  }
}

function renderDone() {
  put(
    el("h1", { class: "tlx-title tlx-thanks", id: "tlx-thanks" }, "Thank you!"),
    el("p", { class: "tlx-question" }, "Your answers are saved. Please tell the clinician you have finished."),
    saved
      ? el(
          "p",
          { class: "tlx-desc", id: "tlx-score" },
          `For the clinician: raw TLX ${fmt(saved.raw, 1)}`,
          saved.weighted === null ? "" : `, weighted TLX ${fmt(saved.weighted, 1)}`,
          ` (response ${saved.id}).`,
        )
      : null,
  );
}

function next() {
  const sc = screens()[step];
  if (sc.kind === "scale" && ratings[scales[sc.index].key] === undefined) {
    showError("Choose a point on the scale first.", "Tap one of the marks, or use the − and + buttons or the arrow keys.");
    return;
  }
  if (sc.kind === "pair" && choices[sc.index] === undefined) {
    showError("Choose one of the two first.", "Tap the one that contributed more to your workload.");
    return;
  }
  if (sc.kind === "review") {
    submit();
    return;
  }
  go(step + 1);
}

window.addEventListener("keydown", (ev) => {
  if (ctx.results || !scales.length) return;
  const sc = screens()[step];
  const t = ev.target;
  const onOtherButton = t instanceof HTMLButtonElement && !t.classList.contains("tlx-tick");
  if (sc.kind === "scale") {
    const key = scales[sc.index].key;
    const cur = ratings[key];
    const moves = { ArrowLeft: -5, ArrowDown: -5, ArrowRight: 5, ArrowUp: 5 };
    if (ev.key in moves) {
      ev.preventDefault();
      setRating(key, cur === undefined ? 50 : cur + moves[ev.key]);
    } else if (ev.key === "Home" || ev.key === "End") {
      ev.preventDefault();
      setRating(key, ev.key === "Home" ? 0 : 100);
    } else if (ev.key === "Enter" && !onOtherButton) {
      ev.preventDefault();
      if (t instanceof HTMLButtonElement && t.classList.contains("tlx-tick")) setRating(key, Number(t.dataset.value), false);
      next();
    }
  } else if (sc.kind === "pair") {
    const [a, b] = pairs[sc.index];
    if (ev.key === "ArrowLeft" || ev.key === "1") {
      ev.preventDefault();
      choose(sc.index, a);
    } else if (ev.key === "ArrowRight" || ev.key === "2") {
      ev.preventDefault();
      choose(sc.index, b);
    }
  } else if (sc.kind === "review" && ev.key === "Enter" && !onOtherButton) {
    ev.preventDefault();
    submit();
  }
});

// -- results: per-subroutine means (paper 001, Fig. 4) ---------------------------------------
const SVG = "http://www.w3.org/2000/svg";
function svg(tag, attrs = {}, text) {
  const n = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, String(v));
  if (text !== undefined) n.textContent = text;
  return n;
}
const GROUP_COLOUR = { 1: "#8a96a3", 2: "#2c6eaa", 3: "#c0392b", null: "#9a6200" };
const groupLabel = (g) => (g.subroutine === null ? "No subroutine" : `Subroutine ${g.subroutine}`);

function chart(summary) {
  const W = 960;
  const H = 420;
  const m = { l: 56, r: 16, t: 20, b: 56 };
  const cats = [...summary.subscales.map((s) => ({ key: s.key, label: s.abbrev })), { key: "raw", label: "Raw TLX" }];
  const root = svg("svg", { viewBox: `0 0 ${W} ${H}`, class: "chart-svg tlx-chart", role: "img", id: "tlx-chart" });
  root.append(svg("title", {}, "NASA-TLX means per subroutine (0 = low workload, 100 = high; Performance: 0 = perfect)"));
  const y = (v) => m.t + (H - m.t - m.b) * (1 - v / 100);
  for (let v = 0; v <= 100; v += 20) {
    root.append(svg("line", { x1: m.l, x2: W - m.r, y1: y(v), y2: y(v), class: "gridline" }));
    root.append(svg("text", { x: m.l - 8, y: y(v) + 4, "text-anchor": "end", class: "tick" }, String(v)));
  }
  root.append(svg("line", { x1: m.l, x2: W - m.r, y1: y(0), y2: y(0), class: "axis" }));
  const groups = summary.groups;
  const band = (W - m.l - m.r) / cats.length;
  const barW = Math.min(48, (band * 0.8) / Math.max(1, groups.length));
  cats.forEach((c, ci) => {
    const x0 = m.l + band * ci + (band - barW * groups.length) / 2;
    groups.forEach((g, gi) => {
      const v = c.key === "raw" ? g.raw : g.means[c.key];
      const bar = svg("rect", {
        x: x0 + gi * barW,
        y: y(v),
        width: barW - 3,
        height: y(0) - y(v),
        fill: GROUP_COLOUR[g.subroutine] || "#57308a",
        "data-cat": c.key,
        "data-subroutine": g.subroutine === null ? "" : g.subroutine,
      });
      bar.append(svg("title", {}, `${groupLabel(g)}, ${c.label}: ${fmt(v, 1)}`));
      root.append(bar);
      root.append(
        svg("text", { x: x0 + gi * barW + (barW - 3) / 2, y: y(v) - 5, "text-anchor": "middle", class: "bar-value" }, fmt(v, 0)),
      );
    });
    root.append(svg("text", { x: m.l + band * ci + band / 2, y: H - m.b + 22, "text-anchor": "middle", class: "cat" }, c.label));
  });
  root.append(svg("text", { x: 14, y: m.t + (H - m.t - m.b) / 2, class: "axis-label", transform: `rotate(-90 14 ${m.t + (H - m.t - m.b) / 2})`, "text-anchor": "middle" }, "Mean rating (0–100)"));
  return root;
}

async function showResults() {
  progress.textContent = "Results";
  const q = new URLSearchParams();
  if (ctx.participant_id !== null) q.set("participant_id", String(ctx.participant_id));
  if (ctx.study_id !== null) q.set("study_id", String(ctx.study_id));
  const summary = await api(`/tlx/summary?${q}`);
  screenBox.replaceChildren(el("h1", { class: "tlx-title" }, "NASA-TLX results per subroutine"));
  if (!summary.groups.length) {
    put(el("p", { class: "tlx-question" }, "No questionnaires are stored for this choice yet."));
    return;
  }
  const legend = el(
    "p",
    { class: "tlx-legend" },
    summary.groups.map((g) =>
      el("span", {}, el("span", { class: "tlx-swatch", style: `background:${GROUP_COLOUR[g.subroutine] || "#57308a"}` }), ` ${groupLabel(g)} (n = ${g.n})`),
    ),
  );
  const head = el("tr", {}, el("th", {}, "Group"), summary.subscales.map((s) => el("th", { class: "num", title: s.title }, s.abbrev)), el("th", { class: "num" }, "Raw"), el("th", { class: "num" }, "Weighted"));
  const rows = summary.groups.map((g) =>
    el(
      "tr",
      { "data-subroutine": g.subroutine === null ? "" : String(g.subroutine) },
      el("th", { scope: "row" }, `${groupLabel(g)} (n = ${g.n})`),
      summary.subscales.map((s) => el("td", { class: "num" }, fmt(g.means[s.key], 1))),
      el("td", { class: "num" }, fmt(g.raw, 1)),
      el("td", { class: "num" }, g.weighted === null ? "–" : `${fmt(g.weighted, 1)} (n = ${g.n_weighted})`),
    ),
  );
  put(
    legend,
    chart(summary),
    el("p", { class: "tlx-desc" }, "Every scale: 0 = low workload, 100 = high. Performance: 0 = perfect, 100 = failure (low is good on all six)."),
    el("table", { class: "tlx-review", id: "tlx-summary" }, el("thead", {}, head), el("tbody", {}, rows)),
  );
}

async function start() {
  if (Number.isNaN(ctx.participant_id) || Number.isNaN(ctx.study_id) || Number.isNaN(ctx.reaching_run_id) || Number.isNaN(ctx.subroutine)) {
    showError("The address of this page has a value that is not a whole number.", "Open the questionnaire again from the console, or correct participant_id, study_id, reaching_run_id or subroutine in the address.");
    screenBox.replaceChildren();
    return;
  }
  try {
    if (ctx.results) {
      await showResults();
      return;
    }
    if (ctx.participant_id === null) {
      showError("This questionnaire is not linked to a participant.", "Open it from the console, or add ?participant_id=<id> to the address (the id is on the Participants page).");
      screenBox.replaceChildren();
      return;
    }
    const data = await api("/tlx/scales");
    scales = data.subscales;
    pairs = data.pairs;
    render();
  } catch (err) {
    showError(err.message, "Reload the page; if it persists, ask the clinician to check the console.");
    screenBox.replaceChildren();
  }
}

start();
