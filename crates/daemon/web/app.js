// imupose dashboard: reads the live stream as Server-Sent Events (/events), plots the
// seven angles (uPlot), draws the leg, tracks sensor states and repetitions, and
// starts patient sessions (/api/session) and guided calibrations (/api/calibration).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token");
const withToken = (u) => (TOKEN ? u + (u.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN) : u);
const api = (path, body) => fetch(withToken(path), body === undefined ? {} : {
  method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
});
const $ = (id) => document.getElementById(id);

const WINDOW_S = 10;        // plotted history, s
const RATE_HZ = 50;         // asked of the daemon
const REP_START = 25;       // knee flexion above this starts a repetition, deg
const REP_END = 15;         // ... below this ends it, deg
const REP_MIN_S = 0.6;      // shorter excursions are not repetitions, s

const ANGLES = ["ankle_internal_rotation", "ankle_adduction", "ankle_flexion", "knee_flexion",
  "hip_flexion", "hip_adduction", "hip_internal_rotation"];
const LABELS = {
  ankle_internal_rotation: "ankle internal rotation", ankle_adduction: "ankle adduction",
  ankle_flexion: "ankle flexion", knee_flexion: "knee flexion", hip_flexion: "hip flexion",
  hip_adduction: "hip adduction", hip_internal_rotation: "hip internal rotation",
};
const COLORS = ["#8e44ad", "#16a085", "#1f6feb", "#c62828", "#1f6feb", "#d35400", "#16a085"];
const GROUPS = [
  { el: "plot-ankle", idx: [0, 1, 2] },
  { el: "plot-knee", idx: [3] },
  { el: "plot-hip", idx: [4, 5, 6] },
];

const state = {
  names: ANGLES.slice(), leg: "right", t: [], a: ANGLES.map(() => []), last: null,
  samples: 0, settled: false, sensors: {}, lastMsgAt: 0, reps: [], rep: null, session: null,
  warning: null, connected: false,
};
window.imupose = state; // for tests and the curious

// ---------------------------------------------------------------------------------------
// Plots.

const plots = GROUPS.map((g) => {
  const el = $(g.el);
  const series = [{ label: "t (s)", value: (u, v) => (v == null ? "–" : v.toFixed(2)) }].concat(g.idx.map((i) => ({
    label: LABELS[ANGLES[i]], stroke: COLORS[i], width: 1.6,
    value: (u, v) => (v == null ? "–" : v.toFixed(1) + "°"),
  })));
  const opts = {
    width: el.clientWidth || 600, height: Math.max(60, (el.clientHeight || 120) - 28),
    series, legend: { live: false },
    scales: { x: { time: false } },
    axes: [
      { size: 28, font: "11px system-ui, sans-serif", stroke: "#5d6878", grid: { stroke: "#eef1f4" } },
      { size: 38, font: "11px system-ui, sans-serif", stroke: "#5d6878", grid: { stroke: "#eef1f4" } },
    ],
    cursor: { show: false },
  };
  const data = [[]].concat(g.idx.map(() => []));
  return { g, el, u: new uPlot(opts, data, el) };
});

function resizePlots() {
  for (const p of plots) {
    const legend = p.el.querySelector(".u-legend");
    const lh = legend ? legend.offsetHeight : 22;
    p.u.setSize({ width: p.el.clientWidth, height: Math.max(60, p.el.clientHeight - lh - 2) });
  }
}
window.addEventListener("resize", resizePlots);

// ---------------------------------------------------------------------------------------
// Angle table.

const angleRows = ANGLES.map((n, i) => {
  const tr = document.createElement("tr");
  tr.innerHTML = `<td><span class="swatch" style="background:${COLORS[i]}"></span>${LABELS[n]}</td><td class="val">–</td>`;
  $("angles").tBodies[0].appendChild(tr);
  return tr;
});

// ---------------------------------------------------------------------------------------
// Leg model for the stick figures and the frontal-plane knee angle (contract §1: x
// anterior, y left, z up; right leg; the left leg mirrors the x and z rotations).

const Rx = (d) => { const r = d * Math.PI / 180, c = Math.cos(r), s = Math.sin(r); return [[1, 0, 0], [0, c, -s], [0, s, c]]; };
const Ry = (d) => { const r = d * Math.PI / 180, c = Math.cos(r), s = Math.sin(r); return [[c, 0, s], [0, 1, 0], [-s, 0, c]]; };
const Rz = (d) => { const r = d * Math.PI / 180, c = Math.cos(r), s = Math.sin(r); return [[c, -s, 0], [s, c, 0], [0, 0, 1]]; };
const mul = (a, b) => a.map((row) => [0, 1, 2].map((j) => row[0] * b[0][j] + row[1] * b[1][j] + row[2] * b[2][j]));
const apply = (m, v) => m.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]);
const add = (a, b, k) => [a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2]];

function legPoints(a, leg) {
  const m = leg === "left" ? -1 : 1; // mirror of rotations about x and z
  const v = (i) => (a[i] == null ? 0 : a[i]);
  const Rfs = mul(mul(Rz(m * v(0)), Rx(-m * v(1))), Ry(v(2)));
  const Rst = Ry(-v(3));
  const Rtp = mul(mul(Ry(v(4)), Rx(-m * v(5))), Rz(-m * v(6)));
  const Rws = Rfs, Rwt = mul(Rfs, Rst), Rwp = mul(Rwt, Rtp);
  const ankle = [0, 0, 0.08];
  const knee = add(ankle, apply(Rws, [0, 0, 1]), 0.43);
  const hip = add(knee, apply(Rwt, [0, 0, 1]), 0.43);
  const trunk = add(hip, apply(Rwp, [0, 0, 1]), 0.42);
  const pelvis = add(hip, apply(Rwp, [0, m, 0]), 0.17); // towards the other hip
  const toe = [0.2, 0, 0], heel = [-0.06, 0, 0];
  return { ankle, knee, hip, trunk, pelvis, toe, heel };
}

// Frontal-plane projection angle of the knee (FPPA), deg: 180° minus the angle at the
// knee between thigh and shank seen from the front; positive = knee medial of the
// hip–ankle line (dynamic valgus).
function fppa(p, leg) {
  const u = [p.hip[1] - p.knee[1], p.hip[2] - p.knee[2]];
  const w = [p.ankle[1] - p.knee[1], p.ankle[2] - p.knee[2]];
  const nu = Math.hypot(u[0], u[1]), nw = Math.hypot(w[0], w[1]);
  if (nu < 1e-9 || nw < 1e-9) return null;
  const cos = Math.max(-1, Math.min(1, (u[0] * w[0] + u[1] * w[1]) / (nu * nw)));
  const dev = 180 - Math.acos(cos) * 180 / Math.PI;
  const f = (p.knee[2] - p.ankle[2]) / ((p.hip[2] - p.ankle[2]) || 1e-9);
  const lineY = p.ankle[1] + f * (p.hip[1] - p.ankle[1]);
  const medial = (leg === "left" ? -1 : 1) * (p.knee[1] - lineY); // +y is medial for the right leg
  return medial >= 0 ? dev : -dev;
}

function drawFigure(canvas, p, plane, leg) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height;
  ctx.clearRect(0, 0, W, H);
  const k = (H - 16) / 1.45; // px per model unit (the standing figure is 1.36 tall)
  // Sagittal: anterior to the right. Frontal: seen from the front, the subject's left
  // (+y) on the viewer's right.
  const X = (q) => W / 2 + (plane === "sagittal" ? q[0] - 0.05 : q[1] - (leg === "left" ? -0.08 : 0.08)) * k;
  const Y = (q) => H - 8 - q[2] * k;
  ctx.strokeStyle = "#c5ccd6"; ctx.lineWidth = 1;
  ctx.beginPath(); ctx.moveTo(6, Y([0, 0, 0])); ctx.lineTo(W - 6, Y([0, 0, 0])); ctx.stroke();
  // Plumb line through the ankle.
  ctx.setLineDash([3, 3]); ctx.beginPath(); ctx.moveTo(X(p.ankle), Y([0, 0, 0])); ctx.lineTo(X(p.ankle), 6); ctx.stroke(); ctx.setLineDash([]);
  const seg = (a, b, col, w) => { ctx.strokeStyle = col; ctx.lineWidth = w; ctx.lineCap = "round"; ctx.beginPath(); ctx.moveTo(X(a), Y(a)); ctx.lineTo(X(b), Y(b)); ctx.stroke(); };
  if (plane === "sagittal") seg(p.heel, p.toe, "#5d6878", 5);
  else seg([p.ankle[0], p.ankle[1] - 0.04, 0], [p.ankle[0], p.ankle[1] + 0.04, 0], "#5d6878", 5);
  seg([p.ankle[0], p.ankle[1], 0], p.ankle, "#5d6878", 5);
  seg(p.ankle, p.knee, "#1f6feb", 7);
  seg(p.knee, p.hip, "#c62828", 7);
  seg(p.hip, p.trunk, "#16202e", 7);
  if (plane === "frontal") seg(p.hip, p.pelvis, "#16202e", 5);
  ctx.fillStyle = "#fff"; ctx.strokeStyle = "#16202e"; ctx.lineWidth = 2;
  for (const j of [p.ankle, p.knee, p.hip]) { ctx.beginPath(); ctx.arc(X(j), Y(j), 4.5, 0, 2 * Math.PI); ctx.fill(); ctx.stroke(); }
}

// ---------------------------------------------------------------------------------------
// Repetitions.

const THR_KEY = "imupose.thresholds";
function thresholds() {
  const f = $("thresholds"), t = {};
  for (const el of f.elements) if (el.name) t[el.name] = el.value === "" ? null : Number(el.value);
  return t;
}
function loadThresholds() {
  try {
    const t = JSON.parse(localStorage.getItem(THR_KEY) || "{}");
    for (const el of $("thresholds").elements) if (el.name && t[el.name] != null) el.value = t[el.name];
  } catch (e) { /* first visit */ }
}
$("thresholds").addEventListener("input", () => {
  localStorage.setItem(THR_KEY, JSON.stringify(thresholds()));
  renderReps();
});

function trackRep(t, a, f) {
  const knee = a[3];
  if (knee == null) return;
  if (!state.rep && knee > REP_START) {
    state.rep = { start: t, end: t, knee: knee, hipFlex: a[4] ?? -Infinity, hipAdd: a[5] ?? -Infinity, fppa: f ?? -Infinity };
  } else if (state.rep) {
    const r = state.rep;
    r.end = t;
    r.knee = Math.max(r.knee, knee);
    if (a[4] != null) r.hipFlex = Math.max(r.hipFlex, a[4]);
    if (a[5] != null) r.hipAdd = Math.max(r.hipAdd, a[5]);
    if (f != null) r.fppa = Math.max(r.fppa, f);
    if (knee < REP_END) {
      if (r.end - r.start >= REP_MIN_S) state.reps.push(r);
      state.rep = null;
      renderReps();
    }
  }
}

function fmt(v) { return v == null || !isFinite(v) ? "–" : v.toFixed(1); }

function renderReps() {
  const th = thresholds();
  const tb = $("reps").tBodies[0];
  tb.innerHTML = "";
  const rows = state.reps.map((r, i) => ({ r, n: i + 1, live: false }));
  if (state.rep) rows.push({ r: state.rep, n: state.reps.length + 1, live: true });
  for (const { r, n, live } of rows.reverse()) {
    const cells = [
      [r.knee, th.knee_min != null && r.knee < th.knee_min && !live],
      [r.hipFlex, th.hip_flex_max != null && r.hipFlex > th.hip_flex_max],
      [r.hipAdd, th.hip_add_max != null && r.hipAdd > th.hip_add_max],
      [r.fppa, th.fppa_max != null && r.fppa > th.fppa_max],
    ];
    const tr = document.createElement("tr");
    if (live) tr.className = "live";
    if (cells.some((c) => c[1])) tr.classList.add("over");
    tr.innerHTML = `<td>${n}${live ? " (now)" : ""}</td><td>${(r.end - r.start).toFixed(1)}</td>` +
      cells.map(([v, over]) => `<td class="${over ? "over" : ""}">${fmt(v)}°</td>`).join("");
    tb.appendChild(tr);
  }
  if (!rows.length) tb.innerHTML = `<tr><td colspan="6" style="text-align:left;color:#5d6878">No repetition yet: squat below ${REP_START}° of knee flexion and back up.</td></tr>`;
}
$("reps-clear").addEventListener("click", () => { state.reps = []; state.rep = null; renderReps(); });

// ---------------------------------------------------------------------------------------
// Stream.

function onMessage(m) {
  state.lastMsgAt = performance.now();
  switch (m.type) {
    case "hello":
      if (m.angles && m.angles.length === 7) state.names = m.angles;
      state.leg = m.leg || "right";
      if (state.session !== null && m.session !== state.session) {
        // A new patient session: new numbering, fresh plots and repetitions.
        state.t = []; state.a = ANGLES.map(() => []); state.reps = []; state.rep = null; renderReps();
      }
      state.session = m.session ?? null;
      $("session-id").textContent = m.session || "–";
      $("leg").textContent = state.leg;
      $("rate").textContent = m.rate_hz;
      break;
    case "sample": {
      const t = m.time_s;
      // (absent from older daemons: in the model)
      const out = m.in_model === false;
      state.t.push(t);
      // Out of the model the angles are not measurements: the plots show a gap.
      for (let i = 0; i < 7; i++) state.a[i].push(out ? null : m.angles[i]);
      while (state.t.length && state.t[0] < t - WINDOW_S) { state.t.shift(); for (const s of state.a) s.shift(); }
      state.last = m; state.samples++;
      state.settled = !!m.settled;
      if (out !== !!state.outOfModel) { state.outOfModel = out; renderBanner(); }
      // Repetitions are counted only from motion the model describes.
      if (!out) {
        const p = legPoints(m.angles, state.leg);
        trackRep(t, m.angles, fppa(p, state.leg));
      }
      break;
    }
    case "status":
      state.sensors = m.sensors || {};
      renderSensors();
      break;
    case "warning":
      state.warning = m.message;
      renderBanner();
      break;
    case "gap":
      break;
    case "bye": case "end":
      setConn(false, m.type === "bye" ? "daemon stopped" : "source ended");
      break;
  }
}

function renderSensors() {
  const stale = [];
  for (const tr of $("sensors").tBodies[0].rows) {
    const name = tr.dataset.sensor, s = state.sensors[name];
    const st = s ? s.state : "absent";
    tr.querySelector(".state").innerHTML = `<span class="badge ${st}">${st}</span>`;
    tr.querySelector(".rate").textContent = s ? `${s.rate_hz.toFixed(0)} Hz` : "–";
    tr.classList.toggle("stale", st !== "streaming");
    if (st === "stale") stale.push(`${name} (no data for ${s.age_s != null ? s.age_s.toFixed(1) : "?"} s)`);
  }
  state.stale = stale;
  renderBanner();
}

function renderBanner() {
  const b = $("banner");
  const parts = [];
  if (state.stale && state.stale.length) parts.push(`Sensor stale: ${state.stale.join(", ")}: angles downstream are predicted only.`);
  if (state.outOfModel) parts.push("Out of the model (the foot left the floor: walking, turning): angles are not valid until the patient stands still for a moment.");
  if (state.warning) parts.push(`Warning: ${state.warning}`);
  b.textContent = parts.join("  ·  ");
  b.classList.toggle("hidden", parts.length === 0);
  requestAnimationFrame(resizePlots);
}

function setConn(ok, text) {
  state.connected = ok;
  const c = $("conn");
  c.textContent = text;
  c.className = "pill " + (ok ? "ok" : "bad");
}

let es = null;
function connect() {
  es = new EventSource(withToken(`/events?rate_hz=${RATE_HZ}`));
  es.onopen = () => setConn(true, "live");
  es.onerror = () => setConn(false, "reconnecting…");
  es.onmessage = (ev) => { try { onMessage(JSON.parse(ev.data)); } catch (e) { console.error(e); } };
}

// ---------------------------------------------------------------------------------------
// Render loop (≈ 15 frames per second; samples arrive at 50 Hz).

// The stream's `null_reason` per joint, as the angle table says it.
const REASON_TEXT = {
  stale: "no data",
  out_of_model: "outside model",
  inconsistent: "inconsistent",
  settling: "settling",
};
const REASON_TITLE = {
  stale: "A sensor of this joint has sent nothing for over a second.",
  out_of_model: "The motion is outside the leg model (the foot left the floor); angles return at the next quiet standing.",
  inconsistent: "The estimate disagrees with the sensors' own orientations; not shown until they agree again.",
  settling: "The estimator has just restarted at a standing and is converging.",
};

let lastDraw = 0;
function frame(now) {
  requestAnimationFrame(frame);
  if (now - lastDraw < 66) return;
  lastDraw = now;
  if (state.connected && now - state.lastMsgAt > 3000) setConn(false, "no data");
  else if (!state.connected && now - state.lastMsgAt < 500 && es && es.readyState === 1) setConn(true, "live");
  const m = state.last;
  if (!m) return;
  for (const p of plots) p.u.setData([state.t.slice()].concat(p.g.idx.map((i) => state.a[i].slice())));
  const fresh = m.joint_fresh || [true, true, true];
  const out = m.in_model === false;
  // (absent from older daemons: no reasons)
  const reasons = m.null_reason || [];
  ANGLES.forEach((n, i) => {
    const v = out ? null : m.angles[i];
    const joint = i < 3 ? 0 : i === 3 ? 1 : 2;
    const cell = angleRows[i].cells[1];
    cell.textContent = v == null ? "–" : v.toFixed(1) + "°";
    // Why a joint shows nothing (stream `null_reason`), as a label beside the dash.
    const why = v == null ? (REASON_TEXT[reasons[joint]] || (out ? REASON_TEXT.out_of_model : "")) : "";
    if (why) { cell.dataset.reason = why; cell.title = REASON_TITLE[reasons[joint] || "out_of_model"] || why; }
    else { delete cell.dataset.reason; cell.removeAttribute("title"); }
    angleRows[i].classList.toggle("stale", !fresh[joint]);
  });
  // Out of the model the figures keep the last pose the model described.
  if (!out) {
    const p = legPoints(m.angles, state.leg);
    drawFigure($("fig-sagittal"), p, "sagittal", state.leg);
    drawFigure($("fig-frontal"), p, "frontal", state.leg);
  }
  $("time").textContent = m.time_s.toFixed(1);
  const st = $("settled");
  st.textContent = state.settled ? "settled" : "not settled";
  st.className = "pill " + (state.settled ? "ok" : "warn");
  if (state.rep) renderReps();
}

// ---------------------------------------------------------------------------------------
// Patient session and guided calibration.

const dlg = $("session-dialog");
$("open-session").addEventListener("click", () => { dlg.classList.remove("hidden"); pollCalibration(); });
$("session-cancel").addEventListener("click", () => dlg.classList.add("hidden"));

$("session-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target.elements;
  const subject = { height: Number(f.height.value), sex: f.sex.value, leg: f.leg.value };
  for (const k of ["tibia_length", "thigh_length", "pelvic_width", "pelvic_depth", "leg_length", "calf_circumference"]) {
    if (f[k].value !== "") subject[k] = Number(f[k].value);
  }
  const body = { subject };
  const placement = f.placement.value;
  if (placement === "last") body.calibration = { recording: "last" };
  if (placement === "file") body.calibration = { recording: f.calibration_file.value };
  const out = $("session-result");
  out.className = "result"; out.textContent = "starting…";
  $("session-start").disabled = true;
  try {
    const r = await api("/api/session", body);
    const j = await r.json();
    if (r.ok) { out.className = "result ok"; out.textContent = `session ${j.id} started`; }
    else { out.className = "result err"; out.textContent = `${r.status}: ${j.error}`; }
  } catch (e) {
    out.className = "result err"; out.textContent = String(e);
  } finally {
    $("session-start").disabled = false;
  }
});

const NEXT = { idle: ["begin", "Begin (sensors on the table)"], table: ["body", "Sensors are on the body"],
  body: ["standing", "Subject is standing still"], standing: ["finish", "Finish and calibrate"],
  done: ["begin", "Run again"], failed: ["begin", "Run again"] };
let calPhase = "idle", calTimer = null;

function renderCalibration(c) {
  calPhase = c.phase;
  for (const li of $("cal-steps").children) {
    const s = c.steps.find((x) => x.step === li.dataset.step);
    li.className = s ? s.state.replace(" ", "-") : "";
    li.querySelector(".st").textContent = s ? s.state : "pending";
    const d = li.querySelector(".detail");
    if (d) {
      const list = li.dataset.step === "table" ? c.table : c.standing;
      d.textContent = list && list.length ? "still: " + list.map((x) => `${x.sensor} ${x.still_s.toFixed(1)} s`).join(", ") + ` (need ${c.need_still_s} s)` : "";
    }
  }
  const [, label] = NEXT[c.phase] || NEXT.idle;
  $("cal-next").textContent = label;
  const m = $("cal-msg");
  m.textContent = c.message || "";
  m.className = "result " + (c.phase === "failed" ? "err" : c.phase === "done" ? "ok" : "");
}

async function pollCalibration() {
  clearTimeout(calTimer);
  try {
    const r = await api("/api/calibration");
    if (r.ok) renderCalibration(await r.json());
  } catch (e) { /* daemon away */ }
  if (!dlg.classList.contains("hidden")) calTimer = setTimeout(pollCalibration, 700);
}

$("cal-next").addEventListener("click", async () => {
  const [action] = NEXT[calPhase] || NEXT.idle;
  const r = await api("/api/calibration", { action });
  const j = await r.json();
  if (r.ok) renderCalibration(j); else { $("cal-msg").className = "result err"; $("cal-msg").textContent = j.error; }
});
$("cal-cancel").addEventListener("click", async () => {
  const r = await api("/api/calibration", { action: "cancel" });
  if (r.ok) renderCalibration(await r.json());
});

loadThresholds();
renderReps();
renderSensors();
resizePlots();
connect();
requestAnimationFrame(frame);
