// The trace review page: one canvas timeline (inputs, state bands, taps, outputs)
// over a shared, zoomable time axis; a tick inspector; corrections; repair.
// Plain browser JavaScript, no build step. State lives in `review` (exposed on
// window for the browser tests).
"use strict";

const review = {
  names: [],          // recordings listed by the server
  data: null,         // the selected recording (GET /api/recordings/NAME)
  view: { t0: 0, t1: 1 },
  cursorMs: null,
  drag: null,         // {kind: "mark" | "pan", startMs, nowMs, startView}
  repair: null,       // last POST /api/repair result
  diagram: null,      // the state diagram's <svg> (GET /api/diagram), or null
  diagramAsked: 0,    // requests for the diagram so far (only the latest is shown)
  highlight: { state: null, edge: null },  // what the diagram shows as current
  rows: [],           // canvas layout: {key, label, y, h, kind}
  xOf: null,
  msOf: null,
};
window.review = review;

const LEFT = 130;     // px for row labels
const PALETTE = ["#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948",
  "#b07aa1", "#ff9da7", "#9c755f", "#bab0ac"];

const $ = (id) => document.getElementById(id);
const canvas = $("timeline");
const ctx = canvas.getContext("2d");

function setStatus(text, isError = false) {
  const el = $("status");
  el.textContent = text;
  el.className = isError ? "error" : "";
}

// The access token the page was opened with (?token=...), sent with every API call;
// changes always go as same-origin JSON (the server refuses anything else).
const TOKEN = new URLSearchParams(location.search).get("token");

async function api(method, url, body) {
  const init = { method, headers: {}, credentials: "same-origin" };
  if (TOKEN) init.headers["X-Sortsketch-Token"] = TOKEN;
  if (body !== undefined || method !== "GET") {
    init.body = JSON.stringify(body === undefined ? {} : body);
    init.headers["Content-Type"] = "application/json";
  }
  const resp = await fetch(url, init);
  let data;
  try { data = await resp.json(); } catch (e) { data = { error: resp.statusText }; }
  if (!resp.ok) throw new Error(data.error || resp.statusText);
  return data;
}

function stateColor(state) {
  const i = review.data ? review.data.states_declared.indexOf(state) : -1;
  return PALETTE[(i < 0 ? 0 : i) % PALETTE.length];
}

function fmt(v) {
  if (v === null || v === undefined) return "nan";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(3).replace(/0+$/, "");
  if (typeof v === "string") return JSON.stringify(v);
  if (Array.isArray(v)) return "[" + v.map(fmt).join(", ") + "]";
  return String(v);
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v; else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

// ---- loading ---------------------------------------------------------------

async function loadList() {
  const { recordings } = await api("GET", "/api/recordings");
  review.names = recordings.map((r) => r.name);
  const select = $("recording");
  select.replaceChildren(...recordings.map((r) => el("option", { value: r.name },
    r.name + (r.program ? ` (${r.program})` : "") + (r.has_corrections ? " ✎" : ""))));
  const box = $("repair-recordings");
  box.replaceChildren(...recordings.map((r) => el("label", {},
    Object.assign(el("input", { type: "checkbox", value: r.name }), { checked: true }), r.name)));
  if (recordings.length) await loadRecording(recordings[0].name);
  else setStatus("no recordings in this review session", true);
}

async function loadRecording(name) {
  setStatus(`loading ${name}…`);
  const width = Math.max(200, canvas.clientWidth - LEFT);
  review.data = await api("GET", `/api/recordings/${encodeURIComponent(name)}?max_points=${2 * width}`);
  review.view = { t0: 0, t1: Math.max(review.data.duration_ms, review.data.tick_ms) };
  review.repair = null;
  $("correction-state").replaceChildren(...review.data.states_declared.map((s) =>
    el("option", { value: s }, s)));
  renderCorrections();
  layout();
  draw();
  review.highlight = { state: null, edge: null };
  loadDiagram(name).catch(fail);
  setStatus(`${name}: ${review.data.program}, ${review.data.n_ticks} ticks of ${review.data.tick_ms} ms`);
}

// ---- state diagram -----------------------------------------------------------

// The SVG Graphviz drew for the recording's sketch and holes: nodes are
// <g id="state-NAME">, edges <g id="edge-K"> as the tick inspector names them.
// `holes` is "recorded" (the holes the recording ran with) or, after Repair,
// "repaired". Without Graphviz the server answers 503 and the page says so in one line.
async function loadDiagram(name, holes = "recorded") {
  const box = $("diagram");
  const asked = ++review.diagramAsked;  // the latest request wins, whichever answers last
  review.diagram = null;
  const headers = TOKEN ? { "X-Sortsketch-Token": TOKEN } : {};
  const query = holes === "recorded" ? "" : `&holes=${holes}`;
  const resp = await fetch(`/api/diagram?recording=${encodeURIComponent(name)}${query}`,
    { headers, credentials: "same-origin" });
  if (asked !== review.diagramAsked) return;  // another recording or holes since
  box.dataset.holes = holes;
  $("diagram-holes").textContent = holes === "repaired"
    ? "with the repaired holes" : "with the holes the recording ran with";
  if (!resp.ok) {
    let message = resp.statusText;
    try { message = (await resp.json()).error || message; } catch (e) { /* not JSON */ }
    box.replaceChildren(el("p", { class: "hint", id: "diagram-note" }, `No state diagram: ${message}`));
    return;
  }
  const doc = new DOMParser().parseFromString(await resp.text(), "image/svg+xml");
  const svg = doc.documentElement;
  if (svg.nodeName !== "svg") {
    box.replaceChildren(el("p", { class: "hint", id: "diagram-note" }, "No state diagram: not an SVG"));
    return;
  }
  const natural = parseFloat(svg.getAttribute("width")) * 4 / 3;  // Graphviz gives pt
  svg.removeAttribute("width");
  svg.removeAttribute("height");
  if (natural > 0) {
    svg.style.width = "100%";
    svg.style.minWidth = `${Math.round(0.6 * natural)}px`;
    svg.style.maxWidth = `${Math.round(natural)}px`;
  }
  review.diagram = document.importNode(svg, true);
  box.replaceChildren(review.diagram);
  highlight(review.highlight.state, review.highlight.edge);
}

function diagramPart(id) {
  if (!review.diagram || id === null) return null;
  // by attribute, not a CSS selector: a state name may hold any character
  return [...review.diagram.querySelectorAll("g.node, g.edge")].find((g) => g.id === id) || null;
}

function highlight(state, edge) {
  review.highlight = { state, edge };
  if (!review.diagram) return;
  for (const g of review.diagram.querySelectorAll(".current, .fired")) g.classList.remove("current", "fired");
  const node = diagramPart(state === null ? null : `state-${state}`);
  if (node) node.classList.add("current");
  const fired = diagramPart(edge);
  if (fired) fired.classList.add("fired");
}

// ---- layout and drawing ----------------------------------------------------

function layout() {
  const d = review.data;
  const rows = [];
  let y = 24;
  const add = (key, label, kind, h) => { rows.push({ key, label, kind, y, h }); y += h + 6; };
  for (const [name, inp] of Object.entries(d.inputs)) {
    if (inp.kind === "number") add(name, name, "plot", 64);
  }
  for (const [name, inp] of Object.entries(d.inputs)) {
    if (inp.kind === "bool") add(name, name, "bool", 16);
  }
  add("taps", "taps", "taps", 22);
  add("states", "state", "band", 26);
  add("corrected", "corrected ✎", "band", 26);
  if (review.repair && repairedFor(d.name)) add("repaired", "repaired", "band", 26);
  add("outputs", "outputs", "outputs", 14 * Math.max(1, new Set(d.outputs.map((o) => o.output)).size));
  review.rows = rows;
  const cssHeight = y + 4;
  const ratio = window.devicePixelRatio || 1;
  canvas.style.height = cssHeight + "px";
  canvas.width = Math.round(canvas.clientWidth * ratio);
  canvas.height = Math.round(cssHeight * ratio);
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  const span = () => review.view.t1 - review.view.t0;
  const plotW = () => canvas.clientWidth - LEFT - 8;
  review.xOf = (ms) => LEFT + ((ms - review.view.t0) / span()) * plotW();
  review.msOf = (x) => review.view.t0 + ((x - LEFT) / plotW()) * span();
}

function repairedFor(name) {
  return review.repair && review.repair.recordings.find((r) => r.name === name);
}

function drawBand(row, segs, tickMs) {
  for (const s of segs) {
    const x0 = Math.max(LEFT, review.xOf(s.from * tickMs));
    const x1 = Math.min(canvas.clientWidth - 8, review.xOf(s.to * tickMs));
    if (x1 <= x0) continue;
    ctx.fillStyle = stateColor(s.state);
    ctx.fillRect(x0, row.y, x1 - x0, row.h);
    if (x1 - x0 > ctx.measureText(s.state).width + 6) {
      ctx.fillStyle = "#fff";
      ctx.fillText(s.state, x0 + 3, row.y + row.h / 2 + 4);
    }
  }
}

function drawPlot(row, series) {
  const vals = series.v.filter((v) => v !== null);
  let lo = Math.min(...vals, 0), hi = Math.max(...vals, 0);
  if (hi === lo) hi = lo + 1;
  const yOf = (v) => row.y + row.h - ((v - lo) / (hi - lo)) * row.h;
  ctx.strokeStyle = "#e4e7ee";
  ctx.beginPath(); ctx.moveTo(LEFT, yOf(0)); ctx.lineTo(canvas.clientWidth - 8, yOf(0)); ctx.stroke();
  ctx.strokeStyle = "#2a62d6";
  ctx.beginPath();
  let pen = false;
  for (let i = 0; i < series.t.length; i++) {
    const v = series.v[i];
    if (v === null) { pen = false; continue; }
    const x = review.xOf(series.t[i]), yy = yOf(v);
    if (pen) ctx.lineTo(x, yy); else ctx.moveTo(x, yy);
    pen = true;
  }
  ctx.stroke();
  ctx.fillStyle = "#687086";
  ctx.fillText(fmt(hi), LEFT - 40, row.y + 9);
  ctx.fillText(fmt(lo), LEFT - 40, row.y + row.h);
}

function drawAxis() {
  const { t0, t1 } = review.view;
  const raw = (t1 - t0) / 8;
  const step = [100, 200, 500, 1000, 2000, 5000, 10000, 30000, 60000, 300000, 600000]
    .find((s) => s >= raw) || 600000;
  ctx.fillStyle = "#687086";
  ctx.strokeStyle = "#eef0f4";
  for (let t = Math.ceil(t0 / step) * step; t <= t1; t += step) {
    const x = review.xOf(t);
    ctx.beginPath(); ctx.moveTo(x, 16); ctx.lineTo(x, canvas.clientHeight); ctx.stroke();
    ctx.fillText((t / 1000).toFixed(step < 1000 ? 1 : 0) + " s", x + 2, 12);
  }
}

function draw() {
  const d = review.data;
  if (!d) return;
  const W = canvas.clientWidth, H = canvas.clientHeight;
  ctx.clearRect(0, 0, W, H);
  ctx.font = "11px system-ui, sans-serif";
  drawAxis();
  ctx.save();
  ctx.beginPath(); ctx.rect(LEFT, 0, W - LEFT - 8, H); ctx.clip();
  for (const row of review.rows) {
    if (row.kind === "plot") drawPlot(row, d.inputs[row.key]);
    else if (row.kind === "bool") {
      drawBand(row, d.inputs[row.key].segments.filter((s) => s.state === "True")
        .map((s) => ({ ...s, state: "on" })), d.tick_ms);
    } else if (row.kind === "band") {
      const segs = row.key === "repaired" ? repairedFor(d.name).repaired : d[row.key];
      drawBand(row, segs, d.tick_ms);
    } else if (row.kind === "taps") {
      for (const f of d.feedback) {
        ctx.fillStyle = f.kind === "back" ? "#e15759" : "#59a14f";
        for (const t of d.inputs[f.input].t) {
          const x = review.xOf(t);
          ctx.beginPath(); ctx.moveTo(x, row.y); ctx.lineTo(x - 5, row.y + row.h);
          ctx.lineTo(x + 5, row.y + row.h); ctx.fill();
        }
      }
      ctx.fillStyle = "#1d2330";
      for (const [name, inp] of Object.entries(d.inputs)) {
        if (inp.kind !== "event" || d.feedback.some((f) => f.input === name)) continue;
        for (const t of inp.t) ctx.fillRect(review.xOf(t) - 1, row.y + 4, 2, row.h - 8);
      }
    } else if (row.kind === "outputs") {
      // One lane per output; each label is clipped where the lane's next event starts.
      const lanes = [...new Set(d.outputs.map((o) => o.output))];
      const laneH = row.h / Math.max(1, lanes.length);
      lanes.forEach((name, lane) => {
        const events = d.outputs.filter((o) => o.output === name);
        const y0 = row.y + lane * laneH;
        events.forEach((o, i) => {
          const x = review.xOf(o.t_ms);
          const next = i + 1 < events.length ? review.xOf(events[i + 1].t_ms) : W;
          ctx.fillStyle = "#9c755f";
          ctx.fillRect(x, y0 + 1, 1.5, laneH - 2);
          ctx.save();
          ctx.beginPath(); ctx.rect(x, y0, Math.max(0, next - x - 3), laneH); ctx.clip();
          ctx.fillStyle = "#1d2330";
          ctx.fillText(`${o.output}: ${fmt(o.value)}`, x + 3, y0 + laneH - 3);
          ctx.restore();
        });
      });
    }
  }
  if (review.drag && review.drag.kind === "mark") {
    const row = review.rows.find((r) => r.key === "corrected");
    const a = review.xOf(Math.min(review.drag.startMs, review.drag.nowMs));
    const b = review.xOf(Math.max(review.drag.startMs, review.drag.nowMs));
    ctx.fillStyle = stateColor($("correction-state").value);
    ctx.globalAlpha = 0.6;
    ctx.fillRect(a, row.y - 3, b - a, row.h + 6);
    ctx.globalAlpha = 1;
  }
  if (review.cursorMs !== null) {
    const x = review.xOf(review.cursorMs);
    ctx.strokeStyle = "#1d2330";
    ctx.beginPath(); ctx.moveTo(x, 16); ctx.lineTo(x, H); ctx.stroke();
  }
  ctx.restore();
  ctx.fillStyle = "#1d2330";
  for (const row of review.rows) {
    ctx.fillText(row.label, 6, row.y + Math.min(row.h, 26) / 2 + 4);
  }
}

// ---- interaction -----------------------------------------------------------

function pointer(ev) {
  const r = canvas.getBoundingClientRect();
  return { x: ev.clientX - r.left, y: ev.clientY - r.top };
}

function tickAt(ms) {
  const d = review.data;
  return Math.min(d.n_ticks - 1, Math.max(0, Math.floor(ms / d.tick_ms)));
}

function rowAt(y) {
  return review.rows.find((r) => y >= r.y - 3 && y <= r.y + r.h + 3);
}

canvas.addEventListener("mousedown", (ev) => {
  if (!review.data) return;
  const p = pointer(ev);
  const row = rowAt(p.y);
  if (ev.shiftKey || !row || row.key !== "corrected") {
    review.drag = { kind: "pan", startX: p.x, startView: { ...review.view } };
  } else {
    const ms = review.msOf(p.x);
    review.drag = { kind: "mark", startMs: ms, nowMs: ms };
  }
});

window.addEventListener("mousemove", (ev) => {
  if (!review.data) return;
  const p = pointer(ev);
  const drag = review.drag;
  if (drag && drag.kind === "pan") {
    const perPx = (drag.startView.t1 - drag.startView.t0) / (canvas.clientWidth - LEFT - 8);
    const shift = (drag.startX - p.x) * perPx;
    review.view = { t0: drag.startView.t0 + shift, t1: drag.startView.t1 + shift };
  } else if (drag) {
    drag.nowMs = review.msOf(p.x);
  }
  if (p.x >= LEFT && p.y >= 0 && p.y <= canvas.clientHeight) {
    review.cursorMs = review.msOf(p.x);
    scheduleTick(tickAt(review.cursorMs));
  }
  draw();
});

window.addEventListener("mouseup", async () => {
  const drag = review.drag;
  review.drag = null;
  if (!drag || drag.kind !== "mark") return;
  const d = review.data;
  const snap = (ms) => Math.max(0, Math.min(d.duration_ms, Math.round(ms / d.tick_ms) * d.tick_ms));
  const from = snap(Math.min(drag.startMs, drag.nowMs));
  const to = snap(Math.max(drag.startMs, drag.nowMs));
  if (to <= from) { draw(); return; }
  await saveCorrections([...d.corrections, { from_ms: from, to_ms: to, state: $("correction-state").value }]);
});

canvas.addEventListener("wheel", (ev) => {
  if (!review.data) return;
  ev.preventDefault();
  const ms = review.msOf(pointer(ev).x);
  const k = Math.exp(ev.deltaY * 0.002);
  const { t0, t1 } = review.view;
  const minSpan = review.data.tick_ms * 10;
  const span = Math.max(minSpan, (t1 - t0) * k);
  const f = (ms - t0) / (t1 - t0);
  review.view = { t0: ms - f * span, t1: ms - f * span + span };
  draw();
}, { passive: false });

$("zoom-reset").addEventListener("click", () => {
  review.view = { t0: 0, t1: Math.max(review.data.duration_ms, review.data.tick_ms) };
  draw();
});

$("recording").addEventListener("change", (ev) => loadRecording(ev.target.value).catch(fail));

let tickTimer = null, shownTick = null;
function scheduleTick(t) {
  if (t === shownTick) return;
  shownTick = t;
  clearTimeout(tickTimer);
  tickTimer = setTimeout(() => showTick(t).catch(fail), 60);
}

async function showTick(t) {
  const d = review.data;
  const info = await api("GET", `/api/recordings/${encodeURIComponent(d.name)}/ticks/${t}`);
  if (info.tick !== shownTick) return;
  $("tick-title").textContent = `${info.tick} (${(info.t_ms / 1000).toFixed(1)} s): ` +
    `${info.state_before} → ${info.state}`;
  highlight(info.state, info.edge);
  const table = (obj) => el("table", {}, ...Object.entries(obj).map(([k, v]) =>
    el("tr", {}, el("td", {}, k), el("td", {}, fmt(v)))));
  const branches = el("ol", { id: "branches" }, ...info.branches.map((b) => el("li", {},
    el("span", { class: b.held ? "held" : "not-held" }, b.held ? "✔ " : "✘ "),
    el("code", {}, `if (${b.guard})`), ` line ${b.line}`,
    el("div", { class: "terms" }, b.terms.map((x) => `${x.name} (${x.kind}) = ${fmt(x.value)}`)
      .join(" · ")))));
  $("tick").replaceChildren(
    el("h3", {}, "transition"), branches,
    el("h3", {}, "lets"), table(info.lets),
    el("h3", {}, "inputs"), table(info.inputs),
    el("h3", {}, "holes"), table(info.holes),
    el("h3", {}, "outputs"),
    info.outputs.length ? table(Object.fromEntries(info.outputs.map((o) => [o.output, o.value])))
      : el("p", { class: "hint" }, "none"));
}

// ---- corrections -----------------------------------------------------------

async function saveCorrections(list) {
  const d = review.data;
  const result = await api("PUT", `/api/recordings/${encodeURIComponent(d.name)}/corrections`, list)
    .catch((e) => { fail(e); return null; });
  if (!result) { draw(); return; }
  d.corrections = result.corrections;
  d.corrected = result.corrected;
  $("corrections-file").textContent = `saved to ${result.file}`;
  renderCorrections();
  draw();
  setStatus(`saved ${result.corrections.length} correction(s) to ${result.file}`);
}

function renderCorrections() {
  const d = review.data;
  $("corrections").replaceChildren(...d.corrections.map((c, i) => {
    const pick = el("select", { "aria-label": `state of correction ${i}` },
      ...d.states_declared.map((s) => el("option", { value: s }, s)));
    pick.value = c.state;
    pick.addEventListener("change", () => saveCorrections(
      d.corrections.map((x, j) => (j === i ? { ...x, state: pick.value } : x))));
    const del = el("button", { type: "button" }, "delete");
    del.addEventListener("click", () => saveCorrections(d.corrections.filter((_, j) => j !== i)));
    return el("li", { class: "correction" },
      el("span", { class: "swatch", style: `background:${stateColor(c.state)}` }),
      `${(c.from_ms / 1000).toFixed(1)}–${(c.to_ms / 1000).toFixed(1)} s → `, pick, del);
  }));
  if (!d.corrections.length) $("corrections").append(el("li", { class: "hint" }, "none yet"));
}

// ---- repair ----------------------------------------------------------------

$("repair").addEventListener("click", async () => {
  const names = [...document.querySelectorAll("#repair-recordings input:checked")].map((i) => i.value);
  setStatus(`repairing over ${names.length} recording(s)…`);
  $("repair").disabled = true;
  try {
    review.repair = await api("POST", "/api/repair", { recordings: names, method: $("repair-method").value });
    renderRepair();
    layout();
    draw();
    if (repairedFor(review.data.name)) loadDiagram(review.data.name, "repaired").catch(fail);
    $("save").disabled = false;
    setStatus(`repaired by ${review.repair.method} (${settingsText(review.repair.settings)}) ` +
      `over ${review.repair.grid_size} grid points in ${review.repair.seconds.toFixed(2)} s`);
  } catch (e) { fail(e); } finally { $("repair").disabled = false; }
});

$("save").addEventListener("click", async () => {
  try {
    const saved = await api("POST", "/api/repair/save");
    setStatus(`saved holes to ${saved.holes}` + (saved.posterior ? `, posterior to ${saved.posterior}` : "") +
      (saved.replaced_posterior ? ` (the older posterior kept as ${saved.replaced_posterior})` : ""));
  } catch (e) { fail(e); }
});

// The settings the repair went on with (a behaviour folder's posterior records them).
function settingsText(s) {
  const parts = [`λ = ${s.forget}`, `ε = ${s.feedback_error}`];
  if (s.decision) parts.push(s.decision === "expected" ? `expected overlap, β = ${s.sharpness}` : "MAP");
  return parts.join(", ");
}

function renderRepair() {
  const r = review.repair;
  const holes = el("table", { id: "repaired-holes" },
    el("tr", {}, el("th", {}, "hole"), el("th", {}, "old"), el("th", {}, ""), el("th", {}, "new")),
    ...r.holes.map((h) => el("tr", { class: h.changed ? "changed" : "" },
      el("td", {}, h.name), el("td", {}, fmt(h.old)), el("td", {}, "→"), el("td", { class: "new" }, fmt(h.new)))));
  const overlaps = el("table", { id: "overlaps" },
    el("tr", {}, el("th", {}, "recording"), el("th", {}, "overlap before"), el("th", {}, "after")),
    ...r.recordings.map((x) => el("tr", {}, el("td", {}, x.name),
      el("td", {}, x.overlap_before.toFixed(3)), el("td", {}, x.overlap_after.toFixed(3)))));
  const charts = el("div", { class: "marginals" }, ...Object.entries(r.marginals).map(([name, m]) => {
    const c = el("canvas", { width: 260, height: 90, "data-hole": name });
    barChart(c, m, r.holes.find((h) => h.name === name).new);
    return el("div", { class: "marginal" },
      el("h3", {}, `${name} (${r.method === "bayes" ? "posterior" : "relative score"})`), c);
  }));
  $("repair-result").replaceChildren(holes, overlaps, charts);
}

function barChart(c, m, chosen) {
  const g = c.getContext("2d");
  const n = m.probs.length, top = Math.max(...m.probs, 1e-12);
  const w = (c.width - 10) / n;
  g.font = "10px system-ui, sans-serif";
  for (let i = 0; i < n; i++) {
    const h = (m.probs[i] / top) * (c.height - 24);
    g.fillStyle = m.values[i] === chosen ? "#e15759" : "#4e79a7";
    g.fillRect(5 + i * w, c.height - 14 - h, Math.max(1, w - 1), h);
  }
  g.fillStyle = "#687086";
  g.fillText(fmt(m.values[0]), 5, c.height - 2);
  const last = fmt(m.values[n - 1]);
  g.fillText(last, c.width - 5 - g.measureText(last).width, c.height - 2);
}

function fail(e) {
  setStatus(String(e.message || e), true);
}

window.addEventListener("resize", () => { if (review.data) { layout(); draw(); } });
loadList().catch(fail);
