// The page beside the table: live by server-sent events (/api/events), the
// actions as JSON POSTs (the control socket's requests), the history from
// the store. Text from the station goes in with textContent only.
"use strict";

const $ = (id) => document.getElementById(id);

// One parameter's series: t (IMU s since the first estimate), value, sigma.
let series = new Map();
let seriesRun = null;
let stepMarks = [];
let lastStep = null;
let lastT = null;
let status = null;

const FAMILIES = [
  { prefix: "gyro.bias.", title: "gyro bias" },
  { prefix: "gyro.scale_factor.", title: "gyro scale factor" },
  { prefix: "gyro.misalignment.", title: "gyro misalignment" },
  { prefix: "accel.bias.", title: "accel bias" },
  { prefix: "accel_stage1.bias.", title: "accel bias (stage 1)" },
  { prefix: "accel_stage1.scale_factor.", title: "accel scale factor (stage 1)" },
  { prefix: "accel_stage1.misalignment.", title: "accel misalignment (stage 1)" },
];
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf"];

function fmtNum(x) {
  if (x === null || x === undefined || !isFinite(x)) return "–";
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return x.toExponential(2);
  return x.toPrecision(3);
}

function fmtTime(s) {
  if (!isFinite(s)) return "–";
  s = Math.max(0, Math.round(s));
  const m = Math.floor(s / 60), r = s % 60;
  return m + ":" + String(r).padStart(2, "0");
}

function toast(text, bad) {
  const t = $("toast");
  t.textContent = text;
  t.className = bad ? "toast bad" : "toast";
  t.hidden = false;
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => { t.hidden = true; }, 6000);
}

function log(text, kind) {
  const li = document.createElement("li");
  li.className = kind || "";
  li.textContent = new Date().toLocaleTimeString() + "  " + text;
  const ul = $("log");
  ul.prepend(li);
  while (ul.children.length > 50) ul.lastChild.remove();
}

async function post(path, body) {
  const r = await fetch(path, {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body || {}),
    credentials: "same-origin",
  });
  const j = await r.json().catch(() => ({}));
  if (r.status === 401) showLogin(j.error);
  if (!r.ok) throw new Error(j.error || r.statusText);
  return j;
}

function showLogin(why) {
  $("login-why").textContent = why || "";
  $("login").hidden = false;
  $("login-token").focus();
}

// ---- the live view ----

function resetSeries(run) {
  series = new Map();
  seriesRun = run;
  stepMarks = [];
  lastStep = null;
  lastT = null;
}

function loadHistory(run, conv) {
  resetSeries(run);
  if (!conv) return;
  const t = conv.t_s.map((x) => x - conv.t0_s);
  for (const p of conv.parameters) {
    series.set(p.id, { unit: p.unit, symbol: p.id, t: t.slice(), v: p.value.slice(), s: p.sigma.slice() });
  }
  stepMarks = conv.steps.map((m) => m.t_s - conv.t0_s);
  if (t.length) lastT = t[t.length - 1];
}

function addPoint(pt) {
  if (pt.run !== seriesRun) resetSeries(pt.run);
  for (const p of pt.params) {
    let s = series.get(p.id);
    if (!s) { s = { unit: p.unit, symbol: p.symbol, t: [], v: [], s: [] }; series.set(p.id, s); }
    s.symbol = p.symbol;
    s.t.push(pt.t_s); s.v.push(p.value); s.s.push(p.sigma);
    // Bounded: every other point goes when a series grows long.
    if (s.t.length > 1500) {
      const keep = (_, i) => i % 2 === 0 || i === s.t.length - 1;
      s.t = s.t.filter(keep); s.v = s.v.filter(keep); s.s = s.s.filter(keep);
    }
  }
  lastT = pt.t_s;
  renderSigmas(pt.params);
  drawPlots();
}

let listedRun = null;

function renderStatus(s) {
  status = s;
  // A new run shows in the run list at once (as running).
  if (s.run && s.run !== listedRun) { listedRun = s.run; loadRuns(); }
  const st = $("state");
  st.textContent = s.state.replace("_", " ");
  st.dataset.state = s.state;
  $("unit").textContent = s.serial_number ? s.serial_number + (s.stage ? " · stage " + (s.stage === "gyro" ? "2 (gyro)" : "1 (accel)") : "") + (s.mode ? " · " + s.mode : "") : "no run";
  $("run").textContent = s.run ? "run " + s.run : "";
  const p = s.progress;
  if (p) {
    $("step").textContent = "step " + (p.step + 1) + " of " + p.steps + ": " + p.step_name;
    $("activity").textContent = p.activity;
    $("bar-fill").style.width = Math.round(100 * Math.min(1, Math.max(0, p.fraction))) + "%";
    $("left").textContent = fmtTime(p.remaining_s);
    $("elapsed").textContent = fmtTime(p.elapsed_s);
    $("samples").textContent = String(p.samples);
    $("lost").textContent = String(p.lost_samples);
    $("lost").className = p.lost_samples > 0 ? "warn" : "";
    if (lastStep !== null && p.step !== lastStep && lastT !== null) stepMarks.push(lastT);
    lastStep = p.step;
  } else if (s.state === "idle") {
    $("step").textContent = "idle";
    $("activity").textContent = s.run ? "" : "waiting for a run: start one below or with `station ctl start`";
  } else {
    $("step").textContent = s.state;
  }
  const pr = s.prompt;
  if (pr && pr.confirm) {
    $("prompt-step").textContent = "step " + (pr.step + 1) + (s.run ? " · run " + s.run : "");
    $("prompt-text").textContent = pr.text;
    $("prompt").dataset.id = String(pr.id);
    $("prompt").hidden = false;
  } else {
    if (!$("prompt").hidden) log("prompt confirmed", "ok");
    $("prompt").hidden = true;
    if (pr) $("activity").textContent = pr.text; // what the table is doing
  }
  const busy = s.state !== "idle";
  $("start-button").disabled = busy;
  $("abort-button").disabled = !busy;
  if (s.last) renderOutcome(s.last);
}

function renderOutcome(r) {
  const o = $("outcome");
  o.hidden = false;
  o.className = "outcome " + (r.status === "completed" ? (r.spec_failures && r.spec_failures.length ? "bad" : "ok") : "bad");
  let text = "run " + r.run + ": " + r.status;
  if (r.status === "completed") text += r.spec_failures && r.spec_failures.length ? " (out of spec: " + r.spec_failures.join("; ") + ")" : " (within spec)";
  if (r.reason) text += " — " + r.reason;
  o.textContent = text;
}

function renderSigmas(params) {
  const fam = $("families");
  fam.textContent = "";
  for (const f of FAMILIES) {
    const ps = params.filter((p) => p.id.startsWith(f.prefix));
    if (!ps.length) continue;
    const sig = ps.map((p) => p.sigma).filter((x) => x !== null);
    const div = document.createElement("div");
    div.className = "family";
    const h = document.createElement("div");
    h.className = "family-title";
    h.textContent = f.title;
    const v = document.createElement("div");
    v.className = "family-sigma";
    v.dataset.family = f.prefix;
    v.textContent = sig.length ? fmtNum(Math.max(...sig)) + " " + ps[0].unit : "unobservable yet";
    const sub = document.createElement("div");
    sub.className = "muted";
    sub.textContent = "largest of " + ps.length;
    div.append(h, v, sub);
    fam.append(div);
  }
  const tb = $("params").tBodies[0];
  tb.textContent = "";
  for (const p of params) {
    const tr = document.createElement("tr");
    for (const x of [p.symbol, fmtNum(p.value), fmtNum(p.sigma), p.unit]) {
      const td = document.createElement("td");
      td.textContent = x;
      tr.append(td);
    }
    tb.append(tr);
  }
}

function drawPlots() {
  const box = $("plots");
  for (const f of FAMILIES) {
    const ids = [...series.keys()].filter((id) => id.startsWith(f.prefix));
    let c = box.querySelector('canvas[data-family="' + f.prefix + '"]');
    if (!ids.length) { if (c) c.parentElement.remove(); continue; }
    if (!c) {
      const fig = document.createElement("figure");
      const cap = document.createElement("figcaption");
      cap.textContent = f.title + ": 1-sigma (" + series.get(ids[0]).unit + ", log) over IMU minutes";
      c = document.createElement("canvas");
      c.dataset.family = f.prefix;
      fig.append(cap, c);
      box.append(fig);
    }
    drawFamily(c, ids.map((id) => series.get(id)));
  }
}

function drawFamily(c, list) {
  const w = c.clientWidth || 300, h = c.clientHeight || 160, dpr = window.devicePixelRatio || 1;
  if (c.width !== Math.round(w * dpr)) { c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); }
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  let tmax = 0, lo = Infinity, hi = -Infinity;
  for (const s of list) {
    if (s.t.length) tmax = Math.max(tmax, s.t[s.t.length - 1]);
    for (const x of s.s) if (x !== null && x > 0) { lo = Math.min(lo, x); hi = Math.max(hi, x); }
  }
  const L = 44, R = 6, T = 6, B = 18;
  g.strokeStyle = "#999"; g.lineWidth = 1;
  g.strokeRect(L, T, w - L - R, h - T - B);
  if (!isFinite(lo) || tmax <= 0) return;
  let l0 = Math.floor(Math.log10(lo)), l1 = Math.ceil(Math.log10(hi));
  if (l1 <= l0) l1 = l0 + 1;
  const X = (t) => L + (w - L - R) * t / tmax;
  const Y = (v) => T + (h - T - B) * (l1 - Math.log10(v)) / (l1 - l0);
  g.fillStyle = "#555"; g.font = "11px sans-serif";
  for (let e = l0; e <= l1; e++) { g.fillText("1e" + e, 2, Y(Math.pow(10, e)) + 4); }
  g.fillText(fmtNum(tmax / 60) + " min", w - R - 48, h - 4);
  g.strokeStyle = "#ccc";
  for (const m of stepMarks) { g.beginPath(); g.moveTo(X(m), T); g.lineTo(X(m), h - B); g.stroke(); }
  list.forEach((s, k) => {
    g.strokeStyle = COLORS[k % COLORS.length]; g.lineWidth = 1.6;
    g.beginPath();
    let pen = false;
    for (let i = 0; i < s.t.length; i++) {
      const v = s.s[i];
      if (v === null || !(v > 0)) { pen = false; continue; }
      if (pen) g.lineTo(X(s.t[i]), Y(v)); else g.moveTo(X(s.t[i]), Y(v));
      pen = true;
    }
    g.stroke();
  });
}

// ---- the history ----

async function loadRuns() {
  const r = await fetch("/api/runs", { credentials: "same-origin" });
  if (r.status === 401) { showLogin((await r.json().catch(() => ({}))).error); return; }
  if (!r.ok) return;
  const runs = await r.json();
  const tb = $("runs").tBodies[0];
  tb.textContent = "";
  for (const run of runs) {
    const tr = document.createElement("tr");
    tr.dataset.run = String(run.id);
    const cell = (text) => { const td = document.createElement("td"); td.textContent = text; tr.append(td); return td; };
    cell(String(run.id));
    cell(run.started);
    const unit = cell("");
    const a = document.createElement("a");
    a.href = "#history";
    a.textContent = run.serial_number;
    a.className = "unit-link";
    a.addEventListener("click", (ev) => { ev.preventDefault(); showHistory(run.serial_number); });
    unit.append(a);
    cell(run.stage);
    cell(run.status + (run.reason ? ": " + run.reason : "")).className = "status-" + run.status;
    const links = cell("");
    if (run.status === "completed") {
      const link = (href, text, cls) => {
        const l = document.createElement("a");
        l.href = href; l.textContent = text; if (cls) l.className = cls;
        links.append(l, " ");
      };
      link("/runs/" + run.id + "/report", "certificate", "certificate");
      link("/runs/" + run.id + "/export/json", "json");
      link("/runs/" + run.id + "/export/csv", "csv");
      link("/runs/" + run.id + "/export/comp", "comp");
    }
    tb.append(tr);
  }
}

function showHistory(serial) {
  $("history").hidden = false;
  $("history-title").textContent = "History of " + serial;
  $("history-plot").src = "/units/" + encodeURIComponent(serial) + "/history.svg?" + Date.now();
}

// ---- wiring ----

function connect() {
  const es = new EventSource("/api/events");
  es.addEventListener("open", () => { $("link").textContent = "live"; $("link").className = "link ok"; });
  es.addEventListener("error", async () => {
    $("link").textContent = "reconnecting…"; $("link").className = "link bad";
    const r = await fetch("/api/status", { credentials: "same-origin" }).catch(() => null);
    if (r && r.status === 401) { es.close(); showLogin((await r.json().catch(() => ({}))).error); }
  });
  es.addEventListener("live", (ev) => {
    const d = JSON.parse(ev.data);
    loadHistory(d.run, d.convergence);
    renderStatus(d.status);
    drawPlots();
  });
  es.addEventListener("status", (ev) => renderStatus(JSON.parse(ev.data)));
  es.addEventListener("estimate", (ev) => addPoint(JSON.parse(ev.data)));
  es.addEventListener("result", (ev) => {
    const r = JSON.parse(ev.data);
    renderOutcome(r);
    log("run " + r.run + ": " + r.status + (r.reason ? " — " + r.reason : ""), r.status === "completed" ? "ok" : "bad");
    loadRuns();
  });
  es.addEventListener("warning", (ev) => log(JSON.parse(ev.data).message, "warn"));
  es.addEventListener("run_error", (ev) => log(JSON.parse(ev.data).message, "bad"));
}

window.addEventListener("DOMContentLoaded", () => {
  $("confirm-button").addEventListener("click", async () => {
    try {
      await post("/api/confirm");
      toast("confirmed");
    } catch (e) {
      toast(e.message, true);
      log(e.message, "bad");
    }
  });
  const abort = async () => {
    if (!confirm("Abort the run? The table is stopped and the run ends as aborted.")) return;
    try { await post("/api/abort", { reason: "operator at the page" }); toast("aborting"); } catch (e) { toast(e.message, true); }
  };
  $("prompt-abort-button").addEventListener("click", abort);
  $("abort-button").addEventListener("click", abort);
  $("start-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const body = { serial_number: $("start-serial").value.trim(), stage: $("start-stage").value };
    if ($("start-mode").value) body.mode = $("start-mode").value;
    try { await post("/api/start", body); toast("run started"); log("run started from the page", "ok"); } catch (e) { toast(e.message, true); log(e.message, "bad"); }
  });
  $("login-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    try {
      await post("/api/login", { token: $("login-token").value });
      $("login").hidden = true;
      location.reload();
    } catch (e) { $("login-why").textContent = e.message; }
  });
  window.addEventListener("resize", drawPlots);
  connect();
  loadRuns();
});
