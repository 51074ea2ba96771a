// exo-dashboard's web page: one WebSocket from the server that serves it, at most 10 updates a second
// (exo_daemon/dashboard/web.py); no other network. The message fields are the server's snapshot().
"use strict";

const PALETTE = ["#2b6cb0", "#2f855a", "#c05621", "#6b46c1", "#b83280", "#2c7a7b", "#975a16", "#4a5568", "#9b2c2c", "#276749"];
const PLOT_S = 20;
const SILENT_S = 1.0;
const $ = (id) => document.getElementById(id);

// What the page has seen; tests read it (window.exoDashboard).
const dash = { connected: false, updates: 0, lastAt: 0, last: null, terrains: [], signals: [], signal: 0, ws: null };
window.exoDashboard = dash;

const colour = (i) => (i === null || i === undefined ? "#a0aec0" : PALETTE[i % PALETTE.length]);
const fmt = (v, d = 2) => (v === null || v === undefined || Number.isNaN(v) ? "—" : Number(v).toFixed(d));

function text(id, value) {
  const el = $(id);
  if (el.textContent !== String(value)) el.textContent = value;
}

function kvTable(id, rows) {
  $(id).innerHTML = rows.map(([k, v]) => `<tr><td>${k}</td><td>${v}</td></tr>`).join("");
}

// --- liveliness ------------------------------------------------------------------------------------
function setAlive(state, label) {
  const el = $("alive");
  el.dataset.state = state;
  text("alive", label);
}

function showAlive(msg) {
  if (!dash.connected) return setAlive("offline", "no connection to the dashboard server");
  if (msg === null) return setAlive("unknown", "daemon: connecting…");
  if (msg.alive === false) return setAlive("lost", "daemon LOST (liveliness token gone)");
  if (msg.alive !== true) return setAlive("unknown", "daemon: unknown (no liveliness yet)");
  if (msg.mode_age_s === null) return setAlive("waiting", "daemon alive, no mode yet");
  if (msg.mode_age_s > SILENT_S) return setAlive("silent", `daemon alive but silent for ${fmt(msg.mode_age_s, 1)} s`);
  return setAlive("alive", "daemon alive");
}

// --- mode ------------------------------------------------------------------------------------------
function showMode(msg) {
  const m = msg.mode;
  const el = $("mode");
  if (!m) {
    text("mode", "no mode yet");
    el.dataset.terrain = "";
    return;
  }
  const name = m.terrain === null ? "no decision" : m.terrain;
  text("mode", name.replaceAll("_", " "));
  el.dataset.terrain = m.terrain === null ? "" : m.terrain;
  el.style.color = colour(m.index);
  text("confidence", fmt(m.confidence, 3));
  $("conf-bar").firstElementChild.style.width = `${Math.round(100 * (m.confidence || 0))}%`;
  const flags = [[m.manual, "manual", "MANUAL"], [m.safe, "safe", "SAFE MODE"], [m.fault, "fault", "FAULT"]];
  $("flags").innerHTML = flags.filter((f) => f[0]).map((f) => `<span class="flag ${f[1]}">${f[2]}</span>`).join("");
  text("tick", m.tick);
  text("mode-model", m.model_version);
  text("mode-age", `${fmt(msg.mode_age_s, 2)} s`);
}

// --- timeline --------------------------------------------------------------------------------------
function showTimeline(msg) {
  const tl = msg.timeline;
  const w = tl.window_s;
  const pos = (t) => Math.max(0, Math.min(100, (100 * (t + w)) / w));
  const seg = (a, b, i, title) =>
    `<div style="left:${pos(a)}%;width:${Math.max(0.3, pos(b) - pos(a))}%;background:${colour(i)}" title="${title}"></div>`;
  const name = (i) => (i === null ? "no decision" : msg.terrains[i] || `terrain[${i}]`);
  $("lane-mode").innerHTML = tl.modes.map(([a, b, i, manual]) => seg(a, b, i, name(i) + (manual ? " (manual)" : ""))).join("");
  const manual = tl.modes.filter((s) => s[3]).map(([a, b, i]) => seg(a, b, i, `selected: ${name(i)}`));
  const labels = tl.labels.map(([t, i]) =>
    `<div class="tick" style="left:${pos(t)}%" title="label: ${name(i)}"></div>`);
  $("lane-select").innerHTML = manual.concat(labels).join("");
  const sw = tl.switches || [];
  $("lane-mode").innerHTML += sw.map(([t, , a, b, contact]) =>
    `<div class="switch${contact ? " contact" : ""}" style="left:${pos(t)}%" title="${name(a)} → ${name(b)}: ${contact ? "at a foot contact" : "not at a foot contact"}"></div>`).join("");
  $("switches").innerHTML = sw.slice(-5).reverse().map(([t, tick, a, b, contact, manual]) =>
    `<li>${fmt(-t, 1)} s ago · tick ${tick}: ${name(a)} → ${name(b)} <span class="${contact ? "good" : "warn"}">` +
    `${contact ? "at a foot contact" : "not at a foot contact"}</span>${manual ? " (manual)" : ""}</li>`).join("") || "<li>none in the last minute</li>";
}

function showLegend(terrains) {
  $("legend").innerHTML = terrains.map((t, i) => `<span><i style="background:${colour(i)}"></i>${t}</span>`).join("")
    + `<span><i style="background:#111"></i>label sent on Zenoh</span>`;
}

// --- labels ----------------------------------------------------------------------------------------
function buildButtons(terrains) {
  const box = $("labels");
  box.innerHTML = "";
  terrains.forEach((t, i) => {
    const b = document.createElement("button");
    b.textContent = t.replaceAll("_", " ");
    b.dataset.terrain = t;
    b.style.background = colour(i);
    b.addEventListener("click", () => sendLabel(t));
    box.appendChild(b);
  });
}

function sendLabel(terrain) {
  if (!dash.ws || dash.ws.readyState !== WebSocket.OPEN) {
    return showAnswer({ ok: false, terrain, text: "refused: no connection to the dashboard server" });
  }
  dash.ws.send(JSON.stringify({ type: "label", terrain }));
  const el = $("label-answer");
  el.dataset.ok = "pending";
  el.textContent = `${terrain}: sending…`;
}

function showAnswer(a) {
  const el = $("label-answer");
  el.dataset.ok = String(a.ok);
  el.textContent = `${a.terrain}: ${a.text}`;
}

// --- probabilities ---------------------------------------------------------------------------------
function showProbs(msg) {
  const p = msg.probs;
  if (!p) return;
  const box = $("probs");
  if (box.children.length !== p.length) {
    box.innerHTML = p.map((_, i) =>
      `<div class="prob"><span>${msg.terrains[i] || i}</span><div class="bar"><div style="background:${colour(i)}"></div></div><span class="v"></span></div>`).join("");
  }
  p.forEach((v, i) => {
    const row = box.children[i];
    row.children[1].firstElementChild.style.width = `${Math.round(100 * (v || 0))}%`;
    row.children[2].textContent = fmt(v, 3);
  });
}

// --- the scrolling plot ----------------------------------------------------------------------------
const plot = { u: null, groups: -1, now: 0, x: [], actual: [], pred: [] };

function makePlot(groups) {
  if (plot.u) plot.u.destroy();
  const ago = (u, v) => (v === null || v === undefined ? "--" : `${(v - plot.now).toFixed(2)} s`);
  const series = [{ label: "time", value: ago }, { label: "actual", stroke: "#111", width: 2 }];
  for (let g = 0; g < groups; g++) {
    series.push({ label: groups > 1 ? `prediction (GVF group ${g})` : "prediction", stroke: PALETTE[g % PALETTE.length], width: 1.5 });
  }
  const width = Math.max(280, $("plot").clientWidth);
  plot.u = new uPlot({
    width, height: 240, series, legend: { show: true },
    scales: { x: { time: false, range: () => [plot.now - PLOT_S, plot.now] } },
    axes: [{ values: (u, splits) => splits.map((v) => `${(v - plot.now).toFixed(0)} s`) }, {}],
  }, [[], [], ...Array.from({ length: groups }, () => [])], $("plot"));
  plot.groups = groups;
}

function showPlot(pred) {
  if (!pred) return;
  const groups = pred.pred.length;
  if (groups !== plot.groups) makePlot(groups);
  if (pred.reset) {
    plot.x = []; plot.actual = []; plot.pred = Array.from({ length: groups }, () => []);
  }
  plot.x.push(...pred.t);
  plot.actual.push(...pred.actual);
  pred.pred.forEach((p, g) => plot.pred[g].push(...p));
  plot.now = pred.now;
  let cut = 0;
  while (cut < plot.x.length && plot.x[cut] < plot.now - PLOT_S) cut++;
  if (cut) {
    plot.x.splice(0, cut); plot.actual.splice(0, cut); plot.pred.forEach((p) => p.splice(0, cut));
  }
  plot.u.setData([plot.x, plot.actual, ...plot.pred]);
}

function buildSignals(signals) {
  const sel = $("signal");
  sel.innerHTML = signals.map((s, i) => `<option value="${i}">${s}</option>`).join("");
  sel.value = String(dash.signal);
}

// --- status panels ---------------------------------------------------------------------------------
function showStatus(msg) {
  const s = msg.status || {};
  const faults = s.faults || [];
  const details = s.fault_details || [];
  $("faults").innerHTML = faults.length
    ? `<div class="fault-list">${faults.map((f, i) => `<span title="${details[i] || ""}">${f}</span>`).join("")}</div>`
    : (msg.status ? `<span class="okay">no active faults</span>` : "no status yet");
  const can = faults.filter((f) => f.startsWith("CAN_"));
  const z = s.zenoh || {};
  kvTable("health", [
    ["CAN bus", can.length ? can.join(", ") : (msg.status ? "OK" : "—")],
    ["safe mode", (s.safe_mode ?? msg.mode?.safe) === undefined ? "—" : ((s.safe_mode ?? msg.mode.safe) ? "yes" : "no")],
    ["Zenoh links of this dashboard", msg.links === null ? "—" : msg.links],
    ["published / publish errors", `${z.published ?? "—"} / ${z.publish_errors ?? "—"}`],
    ["labels accepted / rejected / rate-limited", `${z.labels_accepted ?? "—"} / ${z.labels_rejected ?? "—"} / ${z.labels_rate_limited ?? "—"}`],
    ["messages refused here", msg.bad_messages + (msg.last_error ? ` (${msg.last_error})` : "")],
    ["status age", msg.status_age_s === null ? "—" : `${fmt(msg.status_age_s, 1)} s`],
  ]);
  const t = s.timing || {};
  kvTable("timing", [
    ["deadline misses", t.misses ?? "—"],
    ["late ticks / skipped periods", `${t.late_ticks ?? "—"} / ${t.skipped_periods ?? "—"}`],
    ["tick p50", `${fmt(t.work_p50_ms)} ms`],
    ["tick p99", `${fmt(t.work_p99_ms)} ms`],
    ["tick max", `${fmt(t.work_max_ms)} ms`],
    ["jitter p99", `${fmt(t.jitter_p99_ms)} ms`],
  ]);
  const l = s.learning || {};
  kvTable("learning", [
    ["model version", s.model_version ?? (msg.mode ? msg.mode.model_version : "—")],
    ["learner updates", l.updates ?? "—"],
    ["labels used / from Zenoh", `${l.labels_used ?? "—"} / ${l.labels_zenoh ?? "—"}`],
    ["replay buffer", l.replay_size ?? "—"],
    ["last loss", fmt(l.last_loss, 4)],
  ]);
}

// --- one update ------------------------------------------------------------------------------------
function render(msg) {
  text("prefix", `prefix ${msg.prefix}`);
  if (msg.terrains.join() !== dash.terrains.join()) {
    dash.terrains = msg.terrains;
    buildButtons(msg.terrains);
    showLegend(msg.terrains);
  }
  if (msg.signals.join() !== dash.signals.join()) {
    dash.signals = msg.signals;
    buildSignals(msg.signals);
  }
  showAlive(msg);
  showMode(msg);
  showTimeline(msg);
  showProbs(msg);
  showPlot(msg.pred);
  showStatus(msg);
  (msg.label_answers || []).forEach(showAnswer);
}

// --- the connection --------------------------------------------------------------------------------
let counted = [];
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  dash.ws = ws;
  ws.onopen = () => {
    dash.connected = true;
    if (dash.signal) ws.send(JSON.stringify({ type: "signal", index: dash.signal }));
  };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    dash.updates += 1;
    dash.lastAt = performance.now();
    counted.push(dash.lastAt);
    dash.last = msg;
    render(msg);
  };
  ws.onclose = () => {
    dash.connected = false;
    showAlive(null);
    setTimeout(connect, 1000);
  };
}

$("signal").addEventListener("change", (ev) => {
  dash.signal = Number(ev.target.value);
  if (dash.ws && dash.ws.readyState === WebSocket.OPEN) dash.ws.send(JSON.stringify({ type: "signal", index: dash.signal }));
});

setInterval(() => {  // the server went quiet (it sends 10 a second): say so instead of showing old news
  const now = performance.now();
  counted = counted.filter((t) => t > now - 1000);
  text("rate", counted.length);
  if (dash.connected && now - dash.lastAt > 1000) setAlive("offline", "no updates from the dashboard server");
}, 250);

window.addEventListener("resize", () => {
  if (plot.u) plot.u.setSize({ width: Math.max(280, $("plot").clientWidth), height: 240 });
});

connect();
