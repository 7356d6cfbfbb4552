// hftc operator panel: a client of the runtime's command API (no control logic here).
// Every button is one request; the server decides and answers (409/422/423 with a message).
"use strict";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
if (params.get("token")) {
  sessionStorage.setItem("hftc-token", params.get("token"));
  params.delete("token");
  history.replaceState(null, "", location.pathname + (params.toString() ? "?" + params : ""));
}
const TOKEN = sessionStorage.getItem("hftc-token") || "";
// the tab's client id (X-Hftc-Client) stays in this tab: other clients see only its label
let CLIENT = sessionStorage.getItem("hftc-client");
if (!CLIENT) {
  const rnd = new Uint32Array(4);
  crypto.getRandomValues(rnd);
  CLIENT = "c" + Array.from(rnd, (v) => v.toString(36)).join("");
  sessionStorage.setItem("hftc-client", CLIENT);
}
let LABEL = sessionStorage.getItem("hftc-label");
if (!LABEL) {
  LABEL = "panel " + Math.random().toString(36).slice(2, 6);  // not derived from CLIENT
  sessionStorage.setItem("hftc-label", LABEL);
}

// [bench field, label, unit, [lo, hi]]: from the fault catalogue (GET /panel/api/faults/catalogue)
let FAULTS = [];
// theta_i: label, factor SI -> display, display unit
const THETA = [
  ["\u03b81 mass", 1, "kg"], ["\u03b82 viscous", 1, "Ns/m"], ["\u03b83 Coulomb", 1, "N"],
  ["\u03b84 lumped force", 1, "N"], ["\u03b85 1/\u03b2", 1e9, "1/GPa"],
  ["\u03b86 leak flow 1", 6e4, "L/min"], ["\u03b87 leak flow 2", 6e4, "L/min"],
];
const WINDOW_S = 10;      // plotted history
const MAX_FRAMES = 1200;  // 100 Hz frames kept
// redraw at most every DRAW_MS (?fps=N, default 30 Hz), soon after new frames arrive: a
// fixed-rate timer beside the 50 Hz batches would beat with them and skip redraws
const DRAW_MS = 1000 / Math.min(60, Math.max(1, Number(params.get("fps")) || 30));
const PLOT_EVERY = 2;     // plot every 2nd 100 Hz frame (50 points per second of history)

const S = {
  status: null, state: null, holder: false, frames: 0, draws: 0, lastDraw: 0,
  dirty: false, buf: null, rateT0: performance.now(), rateDraws: 0, rateFrames: 0,
  nEvents: 0, ws: null, last: null, presetsLoaded: false, gainsLoadedFor: null,
  drawMsSum: 0, drawCount: 0, drawMsMax: 0, drawMsAvg: 0, lastDrawTs: 0,
};
window.hftc = S;  // for tests and curious operators

// ---------------------------------------------------------------- requests
async function api(method, path, body, opts = {}) {
  const headers = {"X-Hftc-Client": CLIENT};
  if (TOKEN) headers["Authorization"] = "Bearer " + TOKEN;
  let payload;
  if (opts.raw !== undefined) { payload = opts.raw; headers["Content-Type"] = opts.type || "text/plain"; }
  else if (body !== undefined) { payload = JSON.stringify(body); headers["Content-Type"] = "application/json"; }
  const r = await fetch(path, {method, headers, body: payload});
  if (opts.blob) {
    if (!r.ok) throw new Error(await detail(r));
    return r.blob();
  }
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (e) { data = {detail: text}; }
  if (!r.ok) {
    const d = data && data.detail;
    let msg = Array.isArray(d) ? d.map((x) => (x.loc || []).slice(1).join(".") + ": " + x.msg).join("; ") : (d || r.statusText);
    if (r.status === 401) msg += " (open the address `hftc rig serve` printed: .../panel/?token=...)";
    const err = new Error(msg); err.status = r.status; throw err;
  }
  return data;
}
async function detail(r) {
  try { const j = await r.json(); return j.detail || r.statusText; } catch (e) { return r.statusText; }
}
function say(id, text, ok) {
  const el = $(id);
  el.textContent = text || "";
  el.className = "msg" + (text ? (ok ? " ok" : " err") : "");
}
async function act(msgId, fn, okText) {
  say(msgId, "\u2026", true);
  try {
    const res = await fn();
    say(msgId, typeof okText === "function" ? okText(res) : (okText || "done"), true);
    refresh();
    return res;
  } catch (e) {
    say(msgId, e.message, false);
    return null;
  }
}

// ---------------------------------------------------------------- lease
async function lease(force = false) {
  try {
    const r = await api("POST", "/panel/api/lease", force ? {label: LABEL, force: true} : {label: LABEL});
    S.holder = !!r.you;
    S.leaseMsg = "";
  } catch (e) {
    if (S.holder) {  // lost it: say to whom (from the server's message)
      const m = /taken over by (.*?) at \S*T(\d\d:\d\d:\d\d)/.exec(e.message);
      S.leaseMsg = m ? `control taken over by ${m[1]} (${m[2]} UTC)` : e.message;
    }
    S.holder = false;
  }
  document.body.classList.toggle("watching", !S.holder);
  $("btn-lease").hidden = S.holder;
}

async function takeControl() {
  const holder = S.state && S.state.lease && S.state.lease.holder;
  // taking the lease from another panel is explicit, and that panel is told who took it
  if (holder && !confirm(`${holder} controls the bench. Take control from it?`)) return;
  await lease(!!holder);
  refresh();
}

// ---------------------------------------------------------------- status
const fmt = (v, d = 2) => (v === null || v === undefined || Number.isNaN(v)) ? "-" : Number(v).toFixed(d);

async function refresh() {
  try {
    const [st, ps] = await Promise.all([api("GET", "/status"), api("GET", "/panel/api/state")]);
    S.status = st; S.state = ps;
    const m = $("mode");
    m.textContent = st.mode;
    m.className = "badge mode-" + st.mode;
    $("latch").textContent = st.mode === "fault" ? "latched: " + st.latch_reason : (st.latches ? st.latches + " latch(es) so far" : "");
    const info = ps.info || {};
    $("backend").textContent = info.backend + (info.backend === "virtual" ? " (simulated plant)" : "");
    $("bench").textContent = info.bench + (info.plant_bench && info.plant_bench !== info.bench ? " / plant " + info.plant_bench : "");
    const files = (ps.recording && ps.recording.files) || {};
    $("recording").textContent = (files.tdms || files.parquet || "-") + " (" + (st.rows_recorded || 0) + " rows)";
    $("recording").title = Object.values(files).join("\n");
    $("sample").textContent = st.sample;
    $("trajtime").textContent = st.mode === "running" || st.mode === "stopping"
      ? fmt(st.trajectory_time_s, 1) + " s (" + st.ref_index + " / " + st.ref_samples + ")" : "-";
    $("valves").textContent = st.volts.map((v) => fmt(v, 3) + " V").join(", ");
    const ch = st.choice || {};
    $("traj-current").textContent = (ch.trajectory || "scenario's") + (ch.duration_s ? ", " + ch.duration_s + " s" : "") + "; scenario " + ch.scenario;
    const holder = ps.lease && ps.lease.holder;
    $("lease-text").textContent = S.holder ? "you control the bench (" + LABEL + ")"
      : (S.leaseMsg ? "watching: " + S.leaseMsg : (holder ? "watching: " + holder + " controls" : "watching (nobody controls)"));
    $("btn-lease").hidden = S.holder;
    $("btn-lease").textContent = holder && !S.holder ? "Take over\u2026" : "Take control";
    const idle = st.mode === "idle" || st.mode === "armed";
    $("idle-note").style.color = idle ? "" : "#b71c1c";
    for (const id of ["btn-presets", "btn-gains", "btn-traj-load", "traj-file"]) $(id).disabled = !idle;
    $("btn-arm").disabled = st.mode !== "idle";
    $("btn-start").disabled = st.mode !== "armed";
    $("btn-stop").disabled = !(st.mode === "running" || st.mode === "armed");
    $("btn-reset").disabled = st.mode !== "fault";
    const virt = info.backend === "virtual";
    for (const b of ["btn-fault-apply", "btn-fault-clear"]) $(b).disabled = !virt;
    $("btn-plant-reset").disabled = !virt || st.mode !== "idle";
    renderLatches(ps.latch_history || []);
    renderBench(ps.bench_status || {});
    if (!S.presetsLoaded) loadPresets();
    if (S.gainsLoadedFor !== ch.gains) loadGains();
  } catch (e) {
    $("mode").textContent = "offline";
    $("mode").className = "badge mode-fault";
    $("latch").textContent = e.message;
  }
}

function renderLatches(list) {
  const ol = $("latch-list");
  ol.innerHTML = "";
  if (!list.length) { ol.innerHTML = "<li>none</li>"; return; }
  for (const l of list.slice().reverse()) {
    const li = document.createElement("li");
    li.textContent = `${l.reason} at t = ${fmt(l.t_s, 3)} s (sample ${l.sample})`;
    ol.appendChild(li);
  }
}

function renderBench(bs) {
  const f = bs.faults || {};
  for (const [k] of FAULTS) {
    const cur = $("cur-" + k);
    if (cur) cur.textContent = f[k] === undefined ? "" : "now " + (+f[k]).toPrecision(4);
  }
  S.benchStatus = bs;
}

async function timing() {
  try {
    const t = await api("GET", "/panel/api/timing?seconds=5");
    const bs = S.benchStatus || {};
    const rows = [
      ["watchdog (bench)", bs.watchdog_active === undefined ? "-" : (bs.watchdog_active ? "ACTIVE: valves held at 0 V" : "ok") + ", " + (bs.watchdog_trips || 0) + " trips"],
      ["bench stalls", bs.stalls === undefined ? "-" : bs.stalls + " (" + (bs.skipped_periods || 0) + " periods)"],
      ["deadline misses", (t.deadline_misses ?? "-") + " in " + fmt(t.window_s, 1) + " s, " + t.finished_late_total + " total"],
      ["period p50 / p99 / max", t.period_ms ? `${fmt(t.period_ms.p50, 3)} / ${fmt(t.period_ms.p99, 3)} / ${fmt(t.period_ms.max, 2)} ms` : "-"],
      ["lateness p99 / max", t.lateness_ms ? `${fmt(t.lateness_ms.p99, 3)} / ${fmt(t.lateness_ms.max, 2)} ms` : "-"],
      ["compute p50 / p99", t.compute_us ? `${fmt(t.compute_us.p50, 0)} / ${fmt(t.compute_us.p99, 0)} \u00b5s` : "-"],
      ["real-time", realtimeText(t.realtime)],
    ];
    $("health-kv").innerHTML = rows.map(([k, v]) => `<span>${k}</span><b>${escapeHtml(String(v))}</b>`).join("");
    if (t.period_hist) {
      const e = t.period_hist.edges_ms;
      const x = e.slice(0, -1).map((v, i) => (v + e[i + 1]) / 2);
      const y = t.period_hist.counts.map((c) => (c > 0 ? c : null));
      if (!CHARTS.hist) {
        const el = $("plot-hist");
        CHARTS.hist = new uPlot({
          width: Math.max(200, el.clientWidth), height: 160, title: "loop period, last 5 s",
          scales: {x: {time: false, range: [0, 3]}, y: {distr: 3}},
          axes: [{label: "period [ms]", size: 34, labelSize: 12}, {label: "samples", size: 50, labelSize: 12}],
          series: [{}, {label: "samples", fill: "#3e7cb1", stroke: "#3e7cb1", paths: uPlot.paths.bars({size: [0.9, 40]}), points: {show: false}}],
          cursor: {show: false}, legend: {show: false},
        }, [x, y], el);
        CHARTS.hist._el = el;
      } else {
        CHARTS.hist.setData([x, y]);
      }
    }
  } catch (e) { /* shown by refresh */ }
}
function realtimeText(rt) {
  if (!rt) return "-";
  const parts = [];
  if (rt.affinity !== undefined) parts.push("affinity " + JSON.stringify(rt.affinity));
  if (rt.policy) parts.push(rt.policy);
  if (rt.notes && rt.notes.length) parts.push(rt.notes.join("; "));
  return parts.join(", ") || JSON.stringify(rt);
}
function escapeHtml(s) {
  return s.replace(/[&<>"]/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]));
}

async function events() {
  try {
    const r = await api("GET", "/panel/api/events?since=0");
    if (r.n === S.nEvents) return;
    S.nEvents = r.n;
    const ol = $("event-list");
    ol.innerHTML = "";
    for (const e of r.events.slice(-30).reverse()) {
      const li = document.createElement("li");
      const extra = e.kind === "fault" ? " " + JSON.stringify(e.set) : (e.name ? " " + e.name : (e.file ? " " + e.file : ""));
      li.textContent = `t = ${fmt(e.t_s, 3)} s  ${e.kind}${extra}`;
      ol.appendChild(li);
    }
  } catch (e) { /* shown by refresh */ }
}

async function recordings() {
  try {
    const r = await api("GET", "/panel/api/recordings");
    const tb = $("rec-table");
    tb.innerHTML = "<tr><th>session</th><th>size</th><th></th></tr>";
    for (const rec of r.recordings) {
      const tr = document.createElement("tr");
      const mb = Object.values(rec.files).reduce((a, b) => a + b, 0) / 1e6;
      tr.innerHTML = `<td>${rec.name}${rec.active ? " <i>(this session)</i>" : ""}</td><td>${mb.toFixed(1)} MB</td><td></td>`;
      const cell = tr.lastChild;
      const add = (label, fn, enabled = true, title = "") => {
        const b = document.createElement("button");
        b.className = "small"; b.textContent = label; b.disabled = !enabled; b.title = title;
        b.dataset.rec = rec.name; b.dataset.what = label.toLowerCase();
        b.onclick = fn; cell.appendChild(b);
      };
      add("TDMS", () => download(rec.name, "tdms"), "tdms" in rec.files);
      add("Parquet", () => download(rec.name, "parquet"), rec.parquet_complete,
        rec.active ? "completed when the session ends (hftc rig serve exits)" : "");
      add("Events", () => download(rec.name, "events"), "events" in rec.files);
      add("Figure", () => figure(rec.name));
      tb.appendChild(tr);
    }
  } catch (e) { say("rec-msg", e.message, false); }
}

function download(name, what) {
  // a plain link (the browser streams the file to disk); the token rides in the query
  const a = document.createElement("a");
  a.href = `/panel/api/recordings/${encodeURIComponent(name)}/${what}` + (TOKEN ? "?token=" + encodeURIComponent(TOKEN) : "");
  a.download = `${name}_${what === "events" ? "events.jsonl" : "recording." + what}`;
  document.body.appendChild(a); a.click(); a.remove();
  say("rec-msg", `downloading ${what} of ${name}`, true);
}

let plotlyLoading = null;
function loadPlotly() {  // plotly.js (from the plotly package) only when a figure is opened
  if (window.Plotly) return Promise.resolve();
  if (!plotlyLoading) {
    plotlyLoading = new Promise((resolve, reject) => {
      const sc = document.createElement("script");
      sc.src = "vendor/plotly.min.js"; sc.onload = resolve; sc.onerror = () => reject(new Error("cannot load plotly.js"));
      document.head.appendChild(sc);
    });
  }
  return plotlyLoading;
}

async function figure(name) {
  await act("rec-msg", async () => {
    await loadPlotly();
    const fig = await api("GET", `/panel/api/recordings/${encodeURIComponent(name)}/figure`);
    $("fig-title").textContent = "recording " + name;
    $("fig-dialog").showModal();
    await Plotly.newPlot("fig-plot", fig.data, fig.layout, {responsive: true});
  }, "figure opened");
}

// ---------------------------------------------------------------- presets, gains, faults
async function loadPresets() {
  try {
    const p = await api("GET", "/presets");
    S.presetsLoaded = true;
    const fill = (id, names, sel) => {
      const s = $(id); s.innerHTML = "";
      for (const n of names) { const o = document.createElement("option"); o.value = o.textContent = n; s.appendChild(o); }
      if (sel !== undefined && sel !== null) {
        if (!names.includes(sel)) { const o = document.createElement("option"); o.value = o.textContent = sel; s.appendChild(o); }
        s.value = sel;
      }
    };
    fill("sel-scenario", p.scenarios, p.selected.scenario);
    fill("sel-gains", p.gains, p.selected.gains);
    fill("sel-estimator", p.estimator, p.selected.estimator);
    fill("sel-ranges", p.ranges, p.selected.ranges);
  } catch (e) { say("ctrl-msg", e.message, false); }
}

async function loadGains() {
  try {
    const g = await api("GET", "/panel/api/gains");
    S.gainsLoadedFor = g.selected;
    const tb = $("gains-table");
    tb.innerHTML = "";
    for (const [k, v] of Object.entries(g.values)) {
      const f = g.fields[k] || {};
      const tr = document.createElement("tr");
      tr.innerHTML = `<td>${k}</td><td><input id="gain-${k}" type="text" value="${v === null ? "" : v}"></td><td>${escapeHtml(f.description || "")}</td>`;
      tb.appendChild(tr);
    }
  } catch (e) { say("ctrl-msg", e.message, false); }
}

async function buildFaultTable() {
  const tb = $("fault-table");
  try {
    const cat = await api("GET", "/panel/api/faults/catalogue");
    FAULTS = cat.faults.map((f) => [f.bench_field, f.label, f.unit.replace("mm2", "mm\u00b2"), f.range]);
  } catch (e) { say("fault-msg", "fault catalogue: " + e.message, false); return; }
  for (const [k, label, unit, [lo, hi]] of FAULTS) {
    const tr = document.createElement("tr");
    tr.innerHTML = `<td>${escapeHtml(label)} [${escapeHtml(unit)}]</td><td><input id="fault-${k}" type="text" placeholder="keep" title="${lo} to ${hi}"></td><td id="cur-${k}"></td>`;
    tb.appendChild(tr);
  }
}

function numberOrText(s) {
  const t = s.trim();
  if (t === "") return null;
  const n = Number(t);
  return Number.isFinite(n) ? n : t;  // text goes to the server, which names the field
}

// ---------------------------------------------------------------- live plots
function newBuf() {
  const b = {t: [], x: [], xref: [], err: [], p1: [], p2: [], p3: [], p4: [], ut: [], ul: [], th: [], tt: []};
  for (let i = 0; i < 7; i++) { b.th.push([]); b.tt.push([]); }
  return b;
}
S.buf = newBuf();

function push(arr, v) { arr.push(v); if (arr.length > MAX_FRAMES) arr.shift(); }

function onBatch(m) {
  // m: {n, <column>: [n values], error: [n], theta_true: [7][n]} from WS /panel/monitor
  for (let i = 0; i < m.n; i++) {
    const f = {};
    for (const k in m) if (Array.isArray(m[k]) && k !== "theta_true") f[k] = m[k][i];
    f.theta_true = m.theta_true ? m.theta_true.map((a) => a[i]) : null;
    f.latch = m.latch;
    onFrame(f);
  }
}

function onFrame(f) {
  if (!f || f.t === undefined || f.t === null) return;
  const b = S.buf;
  if (b.t.length && f.t < b.t[b.t.length - 1]) S.buf = newBuf();  // restarted runtime
  if (b.t.length && f.t === b.t[b.t.length - 1]) return;  // same sample
  S.frames++;
  S.last = f;
  const mm = (v) => (v === null ? null : v * 1e3);
  const B = S.buf;
  push(B.t, f.t);
  push(B.x, mm(f.x_meas));
  push(B.xref, f.mode === 2 || f.mode === 3 ? mm(f.x_ref) : null);
  push(B.err, mm(f.error));
  push(B.p1, f.p1_meas * 1e-5); push(B.p2, f.p2_meas * 1e-5);
  push(B.p3, f.p3_meas * 1e-5); push(B.p4, f.p4_meas * 1e-5);
  push(B.ut, f.u_t_v); push(B.ul, f.u_l_v);
  for (let i = 0; i < 7; i++) {
    const v = f.mode >= 2 ? f["theta" + (i + 1) + "_hat"] : null;  // idle/armed: no estimator
    push(B.th[i], v === null ? null : v * THETA[i][1]);
    const tv = f.theta_true ? f.theta_true[i] : null;
    push(B.tt[i], tv === null || tv === undefined ? null : tv * THETA[i][1]);
  }
  S.dirty = true;
  scheduleDraw();
}

function scheduleDraw() {
  if (S.drawTimer) return;
  const wait = Math.max(0, S.lastDraw + DRAW_MS - performance.now());
  S.drawTimer = setTimeout(() => { S.drawTimer = null; draw(); }, wait);
}

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/panel/monitor` + (TOKEN ? "?token=" + encodeURIComponent(TOKEN) : ""));
  S.ws = ws;
  ws.onmessage = (ev) => { try { onBatch(JSON.parse(ev.data)); } catch (e) { /* skip */ } };
  ws.onclose = () => setTimeout(connect, 1000);
}

// uPlot charts (canvas): one per quantity, x = runtime time [s]
const CHARTS = {};
S.charts = CHARTS;
function mkChart(el, key, title, ylabel, series, height, yRange) {
  const opts = {
    title, width: Math.max(200, el.clientWidth), height,
    scales: {x: {time: false}, y: yRange ? {range: yRange} : {auto: true}},
    axes: [{size: 28}, {label: ylabel, size: 62, labelSize: 14}],
    series: [{label: "t [s]"}].concat(series.map(([label, color, dash]) => ({
      label, stroke: color, width: 1.3, dash: dash ? [4, 3] : undefined, spanGaps: false, points: {show: false}}))),
    cursor: {show: false}, legend: {live: false},
  };
  const data = [[]].concat(series.map(() => []));
  CHARTS[key] = new uPlot(opts, data, el);
  CHARTS[key]._el = el;
  CHARTS[key]._visible = true;
  VISIBILITY.observe(el);
}
// charts scrolled out of view are not redrawn (they catch up when they come back)
const VISIBILITY = new IntersectionObserver((entries) => {
  for (const e of entries) {
    for (const c of Object.values(CHARTS)) if (c._el === e.target) c._visible = e.isIntersecting;
    if (e.isIntersecting) S.dirty = true;
  }
});
function buildCharts() {
  const W = 140;
  mkChart($("plot-pos"), "pos", "position and reference", "x [mm]", [["x", "#1f77b4"], ["x_ref", "#ff7f0e", true]], W);
  mkChart($("plot-err"), "err", "tracking error", "x - x_ref [mm]", [["error", "#d62728"]], 110);
  mkChart($("plot-p"), "p", "pressures", "p [bar]", [["p1", "#1f77b4"], ["p2", "#2ca02c"], ["p3", "#9467bd"], ["p4", "#8c564b"]], W);
  mkChart($("plot-u"), "u", "valve commands", "[V]", [["u_t", "#17becf"], ["u_l", "#bcbd22"]], 110, [-10.5, 10.5]);
  const g = $("plot-theta");
  for (let i = 0; i < 7; i++) {
    const el = document.createElement("div");
    el.id = "plot-theta" + (i + 1);
    g.appendChild(el);
    mkChart(el, "th" + (i + 1), THETA[i][0], "[" + THETA[i][2] + "]", [["estimate", "#1f77b4"], ["true", "#2ca02c", true]], 115);
  }
  window.addEventListener("resize", () => {
    for (const c of Object.values(CHARTS)) c.setSize({width: Math.max(200, c._el.clientWidth), height: c.height});
  });
}

function draw() {
  const now = performance.now();
  if (drawCharts(now)) {
    const ms = performance.now() - now;  // main-thread time of one redraw of every chart
    S.drawMsSum += ms; S.drawCount++;
    S.drawMsMax = Math.max(S.drawMsMax, ms);
    S.drawMsAvg = S.drawMsAvg ? 0.95 * S.drawMsAvg + 0.05 * ms : ms;
  }
}

function drawCharts(now) {
  if (now - S.rateT0 > 2000) {
    const dt = (now - S.rateT0) / 1000;
    S.rateHz = (S.draws - S.rateDraws) / dt;
    S.frameHz = (S.frames - S.rateFrames) / dt;
    $("rate").textContent = `plots ${S.rateHz.toFixed(0)} Hz from ${S.frameHz.toFixed(0)} Hz monitor frames (redraw ${S.drawMsAvg.toFixed(1)} ms)`;
    S.rateT0 = now; S.rateDraws = S.draws; S.rateFrames = S.frames;
  }
  if (!S.dirty) return false;
  S.dirty = false;
  const b = S.buf;
  const tEnd = b.t[b.t.length - 1];
  let i0 = 0;
  while (i0 < b.t.length && b.t[i0] < tEnd - WINDOW_S) i0++;
  const sl = (a) => { const o = []; for (let i = i0; i < a.length; i += PLOT_EVERY) o.push(a[i]); return o; };
  const t = sl(b.t);
  const set = (c, series) => { if (c._visible) c.setData([t].concat(series.map(sl))); };
  set(CHARTS.pos, [b.x, b.xref]);
  set(CHARTS.err, [b.err]);
  set(CHARTS.p, [b.p1, b.p2, b.p3, b.p4]);
  set(CHARTS.u, [b.ut, b.ul]);
  for (let i = 0; i < 7; i++) set(CHARTS["th" + (i + 1)], [b.th[i], b.tt[i]]);
  S.draws++;
  S.lastDraw = now;
  readouts();
  return true;
}

function readouts() {
  const f = S.last;
  if (!f) return;
  const rows = [
    ["ro-x_meas", "x", fmt(f.x_meas * 1e3, 3), "mm"],
    ["ro-x_ref", "x_ref", fmt(f.x_ref * 1e3, 3), "mm"],
    ["ro-error", "x - x_ref", f.error === null ? "-" : fmt(f.error * 1e3, 3), "mm"],
    ["ro-p", "p1 / p2 / p3 / p4", [f.p1_meas, f.p2_meas, f.p3_meas, f.p4_meas].map((v) => fmt(v * 1e-5, 1)).join(" / "), "bar"],
    ["ro-ps", "supply", fmt(f.ps_meas * 1e-5, 1), "bar"],
    ["ro-u_t_v", "test valve", fmt(f.u_t_v, 3), "V"],
    ["ro-u_l_v", "load valve", fmt(f.u_l_v, 3), "V"],
  ];
  for (let i = 0; i < 7; i++) {
    const v = f["theta" + (i + 1) + "_hat"];
    const tv = f.theta_true ? f.theta_true[i] : null;
    rows.push(["ro-theta" + (i + 1) + "_hat", THETA[i][0],
      (v === null ? "-" : (v * THETA[i][1]).toPrecision(4)) + (tv === null || tv === undefined ? "" : "  (true " + (tv * THETA[i][1]).toPrecision(4) + ")"), THETA[i][2]]);
  }
  const tb = $("readouts");
  if (!tb.rows.length) {
    for (const [id, label, , unit] of rows) {
      const r = tb.insertRow();
      r.innerHTML = `<td>${label}</td><td class="v" id="${id}"></td><td>${unit}</td>`;
    }
  }
  for (const [id, , val] of rows) $(id).textContent = val;
  for (const [id, , val] of rows.slice(5, 7)) $(id).dataset.value = val;
  $("truth-note").textContent = f.theta_true ? "(dotted: true values of the virtual bench)" : "";
}

// ---------------------------------------------------------------- wiring
function wire() {
  $("btn-estop").onclick = () => act("run-msg", () => api("POST", "/command/estop"), "E-stop: valves at the safe command, latched");
  $("btn-arm").onclick = () => act("run-msg", () => api("POST", "/command/arm"), "armed");
  $("btn-start").onclick = () => act("run-msg", () => api("POST", "/command/start"),
    (r) => `started: approach ${fmt(r.approach_s, 1)} s, then the trajectory`);
  $("btn-stop").onclick = () => act("run-msg", () => api("POST", "/command/stop"), "stopping: hold, then 0 V");
  $("btn-reset").onclick = () => {
    const hist = (S.state && S.state.latch_history) || [];
    const l = hist[hist.length - 1];
    $("reset-why").textContent = S.status && S.status.mode === "fault"
      ? `Tripped by: ${S.status.latch_reason}` + (l ? ` at t = ${fmt(l.t_s, 3)} s (sample ${l.sample}).` : ".")
      : "The runtime is not latched.";
    $("reset-dialog").showModal();
  };
  $("btn-reset-cancel").onclick = () => $("reset-dialog").close();
  $("btn-reset-confirm").onclick = async () => {
    $("reset-dialog").close();
    await act("run-msg", () => api("POST", "/command/reset"), "latch reset: idle");
  };
  $("btn-lease").onclick = takeControl;
  $("btn-traj-load").onclick = () => {
    const d = $("traj-duration").value.trim();
    return act("traj-msg", () => api("POST", "/trajectory", {trajectory: $("traj-select").value, duration_s: d === "" ? null : Number(d)}),
      () => "loaded " + $("traj-select").value);
  };
  $("traj-file").onchange = async (ev) => {
    const file = ev.target.files[0];
    if (!file) return;
    const text = await file.text();
    await act("traj-msg", () => api("POST", "/panel/api/trajectory/upload?name=" + encodeURIComponent(file.name), undefined, {raw: text, type: "text/csv"}),
      () => "loaded " + file.name);
    ev.target.value = "";
  };
  $("btn-presets").onclick = () => act("ctrl-msg", () => api("POST", "/presets", {
    scenario: $("sel-scenario").value, gains: $("sel-gains").value,
    estimator: $("sel-estimator").value, ranges: $("sel-ranges").value}), "presets applied");
  $("btn-gains").onclick = () => {
    const values = {};
    for (const inp of document.querySelectorAll("#gains-table input")) values[inp.id.slice(5)] = numberOrText(inp.value);
    return act("ctrl-msg", async () => { const r = await api("POST", "/panel/api/gains", {values}); S.gainsLoadedFor = null; return r; },
      "gains applied");
  };
  $("btn-fault-apply").onclick = () => {
    const set = {};
    for (const [k] of FAULTS) { const v = numberOrText($("fault-" + k).value); if (v !== null) set[k] = v; }
    return act("fault-msg", () => api("POST", "/panel/api/faults", {set}),
      (r) => `injected at t = ${fmt(r.event.t_s, 3)} s: ` + JSON.stringify(set));
  };
  $("btn-fault-clear").onclick = () => act("fault-msg", () => api("POST", "/panel/api/faults/clear"),
    (r) => `cleared at t = ${fmt(r.event.t_s, 3)} s`);
  $("btn-plant-reset").onclick = () => act("fault-msg", () => api("POST", "/panel/api/bench/reset_plant"),
    (r) => `plant reset at t = ${fmt(r.event.t_s, 3)} s`);
  $("btn-fig-close").onclick = () => $("fig-dialog").close();
}

buildFaultTable();
buildCharts();
wire();
lease().then(refresh);
connect();
recordings();
setInterval(refresh, 500);
setInterval(timing, 1000);
setInterval(events, 1000);
setInterval(recordings, 5000);
setInterval(() => { if (S.holder) lease(); }, 3000);
setInterval(draw, 1000);  // the rate readout, also when no frames arrive
