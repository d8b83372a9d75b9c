// The idhil operator console: renders the coordinator's snapshots (Server-Sent Events) and
// sends the operator's actions. Ours, no framework, no build step.
"use strict";

const $ = (id) => document.getElementById(id);
let session = null;   // {principal, csrf} once logged in
let last = null;      // the newest snapshot
// What the page has taken in and how long drawing it took (bench/console.py reads it).
window.consoleStats = { messages: 0, renderMs: 0, maxRenderMs: 0 };
const COLORS = ["#0b5cad", "#c8102e", "#1b6e2a", "#a15c00", "#6a3d9a", "#00838f", "#555"];

function fmt(x, digits = 3) { return x === null || x === undefined ? "–" : Number(x).toFixed(digits); }

function cell(tr, text, field, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (field) td.dataset.field = field;
  if (cls) td.className = cls;
  tr.appendChild(td);
}

function renderSites(sites) {
  const body = $("sites").tBodies[0];
  body.replaceChildren();
  for (const s of sites) {
    const tr = document.createElement("tr");
    tr.dataset.site = s.site;
    cell(tr, s.site, "site");
    cell(tr, s.state, "state", "state-" + s.state);
    cell(tr, s.connected ? "yes" : "no", "connected");
    cell(tr, s.armed ? "yes" : "no", "armed");
    cell(tr, s.estop ? `latched by ${s.estop.principal} (${s.estop.by})` : "–", "estop");
    cell(tr, s.offset_ms === null ? "–" : fmt(s.offset_ms, 2) + " ms", "offset");
    cell(tr, s.rtt_ms === null ? "–" : fmt(s.rtt_ms, 2) + " ms", "rtt");
    const p = s.progress;
    cell(tr, p ? `${p.k}/${p.steps}` : "–", "step");
    cell(tr, p ? String(p.late) : "–", "late");
    cell(tr, p ? String(p.missed) : "–", "missed");
    const loss = p ? Object.entries(p.links).map(([sig, l]) =>
      `${sig} ${(100 * l.lost / Math.max(l.lost + l.received, 1)).toFixed(1)} %`).join(", ") : "";
    cell(tr, loss || "–", "loss");
    cell(tr, p ? fmt(p.age_s, 1) + " s ago" : "–", "heard");
    cell(tr, s.detail || (s.cleared_by ? "cleared by " + s.cleared_by : ""), "detail", "detail");
    body.appendChild(tr);
  }
}

function renderRun(run, camp) {
  if (!run) {
    $("run-title").textContent = "(none under way)";
    $("bar-fill").style.width = "0";
    $("run-text").textContent = "";
    return;
  }
  const pct = run.steps ? Math.floor(100 * run.k / run.steps) : 0;
  $("run-title").textContent = `${run.iteration} (${run.phase})`;
  $("bar-fill").style.width = pct + "%";
  const lost = Object.entries(run.lost).map(([s, v]) => `${s} ${v.toFixed(1)} %`).join(", ");
  $("run-text").textContent = `run ${run.iteration}: step ${run.k}/${run.steps} (${pct} %)` +
    `  late ${run.late}  missed ${run.missed}  lost ${lost || "0"}`;
}

function axes(ctx, w, h, ymax, n) {
  ctx.clearRect(0, 0, w, h);
  ctx.strokeStyle = "#8890a0"; ctx.fillStyle = "#555"; ctx.font = "11px system-ui";
  ctx.beginPath(); ctx.moveTo(40, 10); ctx.lineTo(40, h - 25); ctx.lineTo(w - 10, h - 25); ctx.stroke();
  for (let i = 0; i <= 4; i++) {
    const v = ymax * i / 4, y = (h - 25) - (h - 35) * i / 4;
    ctx.fillText(v.toPrecision(2), 2, y + 4);
  }
  for (let m = 0; m < n; m++) ctx.fillText(String(m), x(m, n, w) - 3, h - 10);
}
function x(m, n, w) { return 40 + (w - 60) * (n > 1 ? m / (n - 1) : 0.5); }
function y(v, ymax, h) { return (h - 25) - (h - 35) * Math.min(v / ymax, 1.05); }

// One series per entry of `series` ({name: [[m, value], ...]}); the points drawn are kept
// in the canvas's data-points attribute (what a test of the page reads).
function plot(canvas, series, n, dashed) {
  const ctx = canvas.getContext("2d"), w = canvas.width, h = canvas.height;
  const values = Object.values(series).flat().map((p) => p[1]).concat(dashed ? [dashed] : []);
  const ymax = values.length ? Math.max(1e-9, ...values) * 1.1 : 1;
  axes(ctx, w, h, ymax, Math.max(n, 1));
  Object.entries(series).forEach(([name, pts], i) => {
    ctx.strokeStyle = ctx.fillStyle = COLORS[i % COLORS.length];
    ctx.beginPath();
    pts.forEach(([m, v], j) => (j ? ctx.lineTo : ctx.moveTo).call(ctx, x(m, n, w), y(v, ymax, h)));
    ctx.stroke();
    for (const [m, v] of pts) { ctx.beginPath(); ctx.arc(x(m, n, w), y(v, ymax, h), 3, 0, 7); ctx.fill(); }
    ctx.fillText(name, w - 150, 20 + 14 * i);
  });
  if (dashed) {
    ctx.setLineDash([5, 4]); ctx.strokeStyle = "#555"; ctx.beginPath();
    ctx.moveTo(40, y(dashed, ymax, h)); ctx.lineTo(w - 10, y(dashed, ymax, h)); ctx.stroke();
    ctx.setLineDash([]);
  }
  canvas.dataset.points = JSON.stringify(series);
}

function renderIterations(its, camp) {
  const n = Math.max(camp.runs, 1);
  const done = its.filter((r) => !r.aborted && r.E_ratio !== null);
  const e = { "E/E0": done.map((r) => [r.index, r.E_ratio]) };
  if (done.some((r) => r.E_ratio_internet !== null))
    e["E/E0 Internet"] = done.filter((r) => r.E_ratio_internet !== null).map((r) => [r.index, r.E_ratio_internet]);
  plot($("plot-e"), e, n, camp.floor_ratio);
  const ref = {};
  const base = done.length ? done[0].reference_rms : {};
  for (const sig of Object.keys(base)) {
    if (!base[sig]) continue;
    ref[sig] = done.filter((r) => r.reference_rms[sig] !== null).map((r) => [r.index, 100 * r.reference_rms[sig] / base[sig]]);
  }
  plot($("plot-ref"), ref, n, null);
  const body = $("iterations").tBodies[0];
  body.replaceChildren();
  for (const r of its) {
    const tr = document.createElement("tr");
    tr.dataset.iteration = r.index;
    cell(tr, String(r.index), "index");
    cell(tr, fmt(r.E_ratio, 4), "E_ratio");
    cell(tr, fmt(r.E_ratio_internet, 4), "E_ratio_internet");
    cell(tr, r.aborted ? "aborted: " + r.reason : (r.reason || "complete"), "outcome", r.aborted ? "state-aborted detail" : "detail");
    cell(tr, r.guard.join("; ") || "–", "guard", "detail");
    body.appendChild(tr);
  }
}

function renderActions(snap) {
  const acting = session !== null;
  for (const b of document.querySelectorAll("button[data-action]")) {
    const why = snap.allowed[b.dataset.action];
    b.disabled = !acting || why !== "" || (b.id === "clear" && !$("ack").checked);
    b.title = !acting ? "read-only: log in to act" : why;
  }
  $("readonly").hidden = acting;
  const l = snap.estop;
  $("latch").hidden = !l;
  if (l) {
    if ($("latch").dataset.id !== l.id) { $("ack").checked = false; $("latch").dataset.id = l.id; }
    $("latch-principal").textContent = l.principal;
    $("latch-by").textContent = l.by;
    $("latch-reason").textContent = l.reason;
    $("latch-sites").textContent = l.sites.length ? "latched at: " + l.sites.join(", ") : "";
  }
}

function render(snap) {
  last = snap;
  const c = snap.campaign;
  $("campaign").textContent = c.name;
  const m = snap.run ? snap.run.iteration : c.next;
  $("iteration").textContent = `iteration ${Math.min(m, c.runs - 1)} of ${c.runs - 1}`;
  $("waiting").textContent = { start: "waiting for a start", clear: "waiting for the e-stop to be cleared",
    run: "run under way", "": "" }[c.waiting] + (c.auto ? " (auto)" : "");
  $("link").textContent = c.connected ? "broker up" : "broker down";
  $("link").className = "pill " + (c.connected ? "up" : "down");
  renderSites(snap.sites);
  renderRun(snap.run, c);
  renderIterations(snap.iterations, c);
  renderActions(snap);
}

function setSession(s) {
  session = s;
  $("login").hidden = !!s;
  $("principal").hidden = $("logout").hidden = !s;
  $("principal").textContent = s ? s.principal : "";
  if (last) renderActions(last);
}

function say(ok, text) { $("answer").textContent = text; $("answer").className = ok ? "good" : "bad"; }

function requestId() {
  const b = new Uint8Array(16);
  crypto.getRandomValues(b);
  return Array.from(b, (v) => v.toString(16).padStart(2, "0")).join("");
}

async function post(path, body, csrf) {
  const headers = { "Content-Type": "application/json" };
  if (csrf) headers["X-Idhil-Csrf"] = csrf;
  try {
    const r = await fetch(path, { method: "POST", headers, body: JSON.stringify(body), credentials: "same-origin" });
    const j = await r.json();
    return { status: r.status, ...j };
  } catch (err) {
    return { status: 0, ok: false, message: "the console did not answer: " + err };
  }
}

async function act(action) {
  const body = { action, id: requestId() };
  if (action === "estop") body.reason = $("estop-reason").value;
  if (action === "clear") body.ack = last && last.estop ? last.estop.id : "";
  const r = await post("/api/action", body, session && session.csrf);
  say(r.ok, `${action}: ${r.message} (${r.status})`);
  if (r.status === 401) setSession(null);
}

function connect() {
  const es = new EventSource("/api/events");
  es.onmessage = (ev) => {
    const t0 = performance.now();
    render(JSON.parse(ev.data));
    const st = window.consoleStats, ms = performance.now() - t0;
    st.messages += 1; st.renderMs = ms; st.maxRenderMs = Math.max(st.maxRenderMs, ms);
  };
  es.onerror = () => { $("link").textContent = "console unreachable: retrying"; $("link").className = "pill down"; };
}

window.addEventListener("DOMContentLoaded", async () => {
  for (const b of document.querySelectorAll("button[data-action]")) b.addEventListener("click", () => act(b.dataset.action));
  $("ack").addEventListener("change", () => last && renderActions(last));
  $("login").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const r = await post("/api/login", { token: $("token").value, name: $("name").value });
    $("token").value = "";
    say(r.ok, r.message);
    if (r.ok) setSession(r.session);
  });
  $("logout").addEventListener("click", async () => {
    await post("/api/logout", {});
    setSession(null);
    say(true, "logged out: read-only");
  });
  try {
    const r = await fetch("/api/state", { credentials: "same-origin" });
    const snap = await r.json();
    setSession(snap.session);
    render(snap);
  } catch (err) { say(false, "the console did not answer: " + err); }
  connect();
});
