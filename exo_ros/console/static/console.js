// exo_ros console: polls /api/state, draws master vs leg with the limits, sends the actions.
// No library and no request outside this server (the CSP forbids them too).
"use strict";
const TOKEN = new URLSearchParams(location.search).get("token") || "";
const HISTORY_S = 10;
const JOINTS = ["knee", "ankle"];
const history = { knee: [], ankle: [] };
let config = null;
let lastState = null;

function $(id) { return document.getElementById(id); }

async function api(path, body) {
  const opts = { headers: { "X-Exo-Token": TOKEN } };
  if (body !== undefined) {
    opts.method = "POST";
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  const r = await fetch(path, opts);
  return r.json();
}

function say(text, ok) {
  const m = $("message");
  m.textContent = text;
  m.className = ok ? "message ok" : "message";
}

function fmt(x, digits) { return x === null || x === undefined ? "–" : x.toFixed(digits); }

function showPatient() {
  const p = config.patients.find(q => q.key === $("patient").value);
  const box = $("patient-info");
  box.textContent = "";
  if (!p) return;
  if (p.error) { box.textContent = "invalid patient file: " + p.error; return; }
  const lines = [`${p.id}: ${p.mass_kg} kg, ${p.height_m} m, ${p.side} leg`];
  for (const [j, l] of Object.entries(p.limits)) {
    lines.push(`${j}: ${l.min_deg}° to ${l.max_deg}°, up to ${l.max_effort} N·m`);
  }
  for (const line of lines) {
    const d = document.createElement("div");
    d.textContent = line;
    box.appendChild(d);
  }
}

function fill(select, values) {
  select.textContent = "";
  for (const v of values) {
    const o = document.createElement("option");
    o.value = typeof v === "string" ? v : v.key;
    o.textContent = typeof v === "string" ? v : `${v.id || v.key}${v.error ? " (invalid)" : ""}`;
    select.appendChild(o);
  }
}

async function loadConfig() {
  config = await api("/api/config");
  fill($("patient"), config.patients);
  fill($("exercise"), config.exercises);
  fill($("mode"), config.modes);
  fill($("assistance"), config.assistance);
  $("assistance").value = "normal";
  const steps = $("release-steps");
  steps.textContent = "";
  for (const s of config.release_steps) {
    const li = document.createElement("li");
    li.textContent = s.replace(/^\d+\. /, "");
    steps.appendChild(li);
  }
  showPatient();
}

function draw(joint, limits) {
  const c = $(joint + "-plot");
  const g = c.getContext("2d");
  const h = history[joint];
  g.clearRect(0, 0, c.width, c.height);
  let lo = limits.min_deg, hi = limits.max_deg;
  if (lo === undefined) { lo = -90; hi = 150; }
  const pad = 0.1 * (hi - lo);
  const y0 = lo - pad, y1 = hi + pad;
  const now = performance.now() / 1000;
  const X = t => c.width * (1 - (now - t) / HISTORY_S);
  const Y = v => c.height * (1 - (v - y0) / (y1 - y0));
  g.strokeStyle = "#c00"; g.setLineDash([4, 4]);
  for (const v of [lo, hi]) { g.beginPath(); g.moveTo(0, Y(v)); g.lineTo(c.width, Y(v)); g.stroke(); }
  g.setLineDash([]);
  for (const [key, color] of [["m", "#888"], ["s", "#15a"]]) {
    g.strokeStyle = color; g.lineWidth = 2; g.beginPath();
    let pen = false;
    for (const p of h) {
      if (p[key] === null) { pen = false; continue; }
      if (pen) g.lineTo(X(p.t), Y(p[key])); else g.moveTo(X(p.t), Y(p[key]));
      pen = true;
    }
    g.stroke();
  }
  g.fillStyle = "#555"; g.font = "11px sans-serif";
  g.fillText(`grey: master, blue: leg; red: limits ${lo}°..${hi}°`, 4, 12);
}

function selectedLimits(joint) {
  // Before a session starts the console knows the limits from the picked patient's file.
  const p = config && config.patients.find(q => q.key === $("patient").value);
  return p && p.limits[joint] ? p.limits[joint] : {};
}

function render(s) {
  lastState = s;
  $("status").textContent = s.status;
  document.body.dataset.estop = s.estop.engaged ? "true" : "false";
  const now = performance.now() / 1000;
  for (const j of JOINTS) {
    const d = s.joints[j];
    if (!Object.keys(d.limits).length) d.limits = selectedLimits(j);
    $(j + "-master").textContent = fmt(d.master_deg, 1);
    $(j + "-slave").textContent = fmt(d.slave_deg, 1);
    $(j + "-torque").textContent = fmt(d.torque, 2);
    const limit = d.limits.max_effort;
    $(j + "-limit").textContent = limit === undefined ? "–" : limit.toFixed(1);
    const share = limit && d.torque !== null ? Math.min(1, Math.abs(d.torque) / limit) : 0;
    $(j + "-bar").style.width = (100 * share).toFixed(0) + "%";
    history[j].push({ t: now, m: d.master_deg, s: d.slave_deg });
    while (history[j].length && history[j][0].t < now - HISTORY_S) history[j].shift();
    draw(j, d.limits);
  }
  $("live-mode").textContent = s.mode || "–";
  $("engage").textContent = s.engage || "–";
  const ul = $("faults");
  ul.textContent = "";
  if (!s.faults.length) {
    const li = document.createElement("li"); li.className = "none"; li.textContent = "none";
    ul.appendChild(li);
  }
  for (const f of s.faults) {
    const li = document.createElement("li");
    li.className = "l" + f.level; li.dataset.key = f.key;
    li.textContent = f.what;
    const next = document.createElement("span");
    next.className = "next"; next.textContent = "What to do: " + f.next;
    li.appendChild(next);
    ul.appendChild(li);
  }
  $("release-box").hidden = !s.estop.engaged && !s.faults.some(f => f.level >= 2);
  const st = s.session;
  $("session-state").dataset.state = st.state;
  $("session-state").textContent = st.state === "idle" ? "no session" :
    `${st.state}${st.request ? ": " + st.request : ""}`;
}

async function poll() {
  // 10 Hz while the leg can move (a session running, or the controller in a mode with
  // torque), 2 Hz otherwise: an idle page leaves the computer to the device and the report.
  let fast = true;
  try {
    const s = await api("/api/state");
    render(s);
    fast = s.session.state === "running" || (s.mode !== null && s.mode !== "off");
  } catch (e) {
    $("status").textContent = "console not reachable (the device is not affected)";
  }
  setTimeout(poll, fast ? 100 : 500);
}

async function showReport() {
  const r = (await api("/api/report")).report;
  const box = $("report");
  box.textContent = "";
  if (!r) { box.textContent = "no report yet"; return; }
  const table = document.createElement("table");
  table.id = "report-table";
  const head = table.insertRow();
  for (const h of ["joint", "range of motion °", "tracking RMS ° (following)", "peak torque N·m", "limit N·m"]) {
    const th = document.createElement("th"); th.textContent = h; head.appendChild(th);
  }
  for (const [j, m] of Object.entries(r.metrics.joints)) {
    const row = table.insertRow();
    const deg = x => x === null || x === undefined ? "–" : (x * 180 / Math.PI).toFixed(1);
    for (const v of [j, deg(m.range_of_motion), deg(m.following_rms_error),
      fmt(m.peak_torque, 2), fmt(m.torque_limit, 1)]) row.insertCell().textContent = v;
  }
  box.appendChild(table);
  const ev = document.createElement("div");
  ev.id = "report-events";
  ev.textContent = `${r.metrics.events.length} events; saved in ${r.folder}`;
  box.appendChild(ev);
  for (const p of r.plots) {
    const img = document.createElement("img");
    img.src = "/api/report/" + p + (TOKEN ? "?token=" + encodeURIComponent(TOKEN) : "");
    img.alt = p;
    box.appendChild(img);
  }
  const pre = document.createElement("pre"); pre.textContent = r.markdown; box.appendChild(pre);
}

async function act(path, body, after) {
  say("…", true);
  const r = await api(path, body);
  if (r.ok) say(r.message, true); else say(r.error, false);
  if (r.ok && after) await after();
}

window.addEventListener("DOMContentLoaded", async () => {
  $("stop").addEventListener("click", () => act("/api/stop", {}));
  $("release").addEventListener("click", () => act("/api/release", {}));
  $("reset").addEventListener("click", () => act("/api/reset", {}));
  $("patient").addEventListener("change", showPatient);
  $("start").addEventListener("click", () => act("/api/session/start", {
    patient: $("patient").value, exercise: $("exercise").value,
    rom_scale: parseFloat($("rom").value), mode: $("mode").value,
    assistance: $("assistance").value }));
  $("finish").addEventListener("click", () => act("/api/session/finish", {}, showReport));
  $("progress-btn").addEventListener("click", async () => {
    const r = await api("/api/progress/" + encodeURIComponent($("patient").value));
    const box = $("progress");
    box.textContent = "";
    if (!r.ok) { box.textContent = r.error; return; }
    const img = document.createElement("img");
    img.src = `/api/progress/${encodeURIComponent($("patient").value)}/progress.png` +
      (TOKEN ? "?token=" + encodeURIComponent(TOKEN) : "");
    img.alt = "progress";
    box.appendChild(img);
    const pre = document.createElement("pre"); pre.textContent = r.markdown; box.appendChild(pre);
  });
  await loadConfig();
  poll();
});
