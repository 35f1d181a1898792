// imupose dashboard: reads the live stream as Server-Sent Events (/events), plots the
// seven angles (uPlot), draws the leg, tracks sensor states and repetitions, starts
// patient sessions (/api/session) and guided calibrations (/api/calibration), and shows
// a patient's history from the archive (/api/patients, /api/sessions/…).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token");
// The y axes' labels, degrees: as many decimals as the tick step has (at least one, zeros
// trimmed): with one decimal, ticks 0.05° apart read "2.1" twice and 0.25° apart "0.3".
const stepDecimals = (incr) => {
  for (let d = 1; d < 4; d++) if (Math.abs(incr * 10 ** d - Math.round(incr * 10 ** d)) < 1e-6) return d;
  return 4;
};
const yLabels = (u, splits, axis, space, incr) =>
  splits.map((v) => (Math.abs(v) < 1e-9 ? "0" : String(+v.toFixed(stepDecimals(incr)))));
const withToken = (u) => (TOKEN ? u + (u.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN) : u);
const api = (path, body) => fetch(withToken(path), body === undefined ? {} : {
  method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
});
const $ = (id) => document.getElementById(id);

const WINDOW_S = 10;        // plotted history, s
const RATE_HZ = 50;         // asked of the daemon
const REPS_EVERY_MS = 300; // the repetition table is recomputed at most this often
const PLOT_MIN_PX = 150;    // no plot (axes included) is drawn lower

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
  names: ANGLES.slice(), leg: "right", t: [], a: ANGLES.map(() => []), f: ANGLES.map(() => []), last: null,
  samples: 0, settled: false, sensors: {}, lastMsgAt: 0, reps: [], rep: null, session: null,
  warning: null, mountMoves: 0, connected: false,
  // the whole session as received (times, seven angles or nulls): the repetitions' input
  hist: { t: [], a: [] }, histDone: 0, repsAt: 0, subject: null, notCounted: 0,
};
window.imupose = state; // for tests and the curious

// ---------------------------------------------------------------------------------------
// Plots.

// The series' names go in each card's title (the key), not in a legend under the plot:
// the plot keeps the card's height (docs/dashboard.md, "Laid out for ...").
// (on a narrow screen "internal rotation" reads "int. rotation": style.css)
const SHORT = (n) => LABELS[n].replace(/^(ankle|knee|hip) /, "")
  .replace("internal ", '<span class="full">internal </span><span class="abbr">int. </span>');
const plots = GROUPS.map((g) => {
  const el = $(g.el);
  const keys = document.querySelector(`.keys[data-for="${g.el}"]`);
  if (keys) keys.innerHTML = g.idx.map((i) => `<span class="key"><span class="swatch" style="background:${COLORS[i]}"></span>${SHORT(ANGLES[i])}</span>`).join("");
  // (then each angle's free estimate, dashed: out of the model, from the segments' own
  // orientations; stream `free_angles`)
  const series = [{ label: "t (s)" }].concat(g.idx.map((i) => ({
    label: LABELS[ANGLES[i]], stroke: COLORS[i], width: 1.6,
  })), g.idx.map((i) => ({
    label: LABELS[ANGLES[i]] + " (free)", stroke: COLORS[i], width: 1.2, dash: [5, 4],
  })));
  const font = "11px system-ui, sans-serif";
  const opts = {
    width: el.clientWidth || 600, height: Math.max(PLOT_MIN_PX, el.clientHeight || 180),
    series, legend: { show: false },
    scales: { x: { time: false } },
    axes: [
      { size: 24, font, stroke: "#5d6878", grid: { stroke: "#eef1f4" }, ticks: { size: 4 } },
      // at least one labelled tick every 40 px: three or more on any plot the layout gives
      { size: 40, font, stroke: "#5d6878", grid: { stroke: "#eef1f4" }, ticks: { size: 4 }, space: 24,
        values: yLabels },
    ],
    cursor: { show: false },
  };
  const data = [[]].concat(g.idx.map(() => []), g.idx.map(() => []));
  return { g, el, u: new uPlot(opts, data, el) };
});
state.plots = plots; // for tests: their sizes and ticks

function resizePlots() {
  for (const p of plots) p.u.setSize({ width: p.el.clientWidth, height: Math.max(PLOT_MIN_PX, p.el.clientHeight) });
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

function legPoints(a, leg, tibia = 0.43, thigh = 0.43) {
  const m = leg === "left" ? -1 : 1; // mirror of rotations about x and z
  const v = (i) => (a[i] == null ? 0 : a[i]);
  const Rfs = mul(mul(Rz(m * v(0)), Rx(-m * v(1))), Ry(v(2)));
  const Rst = Ry(-v(3));
  const Rtp = mul(mul(Ry(v(4)), Rx(-m * v(5))), Rz(-m * v(6)));
  const Rws = Rfs, Rwt = mul(Rfs, Rst), Rwp = mul(Rwt, Rtp);
  const ankle = [0, 0, 0.08];
  const knee = add(ankle, apply(Rws, [0, 0, 1]), tibia);
  const hip = add(knee, apply(Rwt, [0, 0, 1]), thigh);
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

// Repetitions: the report's own definition (docs/report.md, "Repetition detection";
// crates/offline/src/report/detect.rs), run on everything this page has received of the
// session so far. A repetition the report would count if the session ended now is a row;
// the one in progress (its peak not yet followed by the return to standing) is the
// provisional row in italics. tests/dashboard_browser.rs compares the table with the
// session's report.

const REP = {
  smooth_s: 0.2, min_prominence_deg: 10, rel_prominence: 0.35, min_separation_s: 1.0,
  standing_fraction: 0.05, standing_margin_deg: 2.0, max_gap_s: 0.5, stale_s: 0.25,
  min_duration_s: 0.8, max_duration_s: 30, max_bridged_fraction: 0.2, peak_smooth_s: 0.05,
};
// ANATOMICAL_LIMITS_DEG (docs/formats.md#angle-limits): a value within 0.01° is a clamp.
const LIMITS = [[-30, 30], [-30, 30], [-50, 40], [-10, 140], [-30, 130], [-40, 40], [-45, 45]];
const KNEE = 3;

function percentile(x, q) {
  const v = x.filter((y) => Number.isFinite(y)).sort((a, b) => a - b);
  if (!v.length) return null;
  return v[Math.round((v.length - 1) * q)];
}

// Centred moving average over `half` samples each side, ignoring NaN; NaN at NaN.
function smooth(x, half) {
  const n = x.length, sum = new Float64Array(n + 1), cnt = new Uint32Array(n + 1);
  for (let i = 0; i < n; i++) {
    const ok = Number.isFinite(x[i]);
    sum[i + 1] = sum[i] + (ok ? x[i] : 0); cnt[i + 1] = cnt[i] + (ok ? 1 : 0);
  }
  const out = new Array(n);
  for (let i = 0; i < n; i++) {
    if (!Number.isFinite(x[i])) { out[i] = NaN; continue; }
    const a = Math.max(0, i - half), b = Math.min(n, i + half + 1);
    out[i] = (sum[b] - sum[a]) / (cnt[b] - cnt[a]);
  }
  return out;
}

// Rows (times t[], angle rows a[] of seven numbers, NaN/null missing) on a uniform grid
// at their median step, short gaps bridged, frozen stretches marked (detect.rs to_grid).
function toGrid(t, rows, p) {
  const idx = [];
  for (let i = 0; i < t.length; i++) if (Number.isFinite(t[i])) idx.push(i);
  if (idx.length < 2) return null;
  const steps = [];
  for (let k = 1; k < idx.length; k++) { const d = t[idx[k]] - t[idx[k - 1]]; if (d > 0) steps.push(d); }
  if (!steps.length) return null;
  steps.sort((a, b) => a - b);
  const dt = steps[Math.floor(steps.length / 2)], t0 = t[idx[0]];
  const n = Math.round((t[idx[idx.length - 1]] - t0) / dt) + 1;
  if (n > 10000000) return null;
  const angles = new Array(n);
  for (let i = 0; i < n; i++) angles[i] = null;
  for (const i of idx) {
    const g = Math.round((t[i] - t0) / dt);
    if (g >= 0 && g < n) angles[g] = rows[i].map((v) => (v == null ? NaN : v));
  }
  for (let i = 0; i < n; i++) if (!angles[i]) angles[i] = [NaN, NaN, NaN, NaN, NaN, NaN, NaN];
  const missing = angles.map((a) => a.some((x) => !Number.isFinite(x)));
  const base = percentile(angles.map((a) => a[KNEE]), 0.10) ?? 0;
  const staleLen = Math.max(2, Math.ceil(p.stale_s / dt));
  const same = (x, y) => x.every((v, c) => v === y[c]);
  for (let i = 0; i < n;) {
    let j = i + 1;
    while (j < n && !missing[i] && same(angles[j], angles[i])) j++;
    if (j - i >= staleLen && angles[i][KNEE] > base + p.min_prominence_deg * 0.5) for (let m = i; m < j; m++) missing[m] = true;
    i = j;
  }
  const maxGap = Math.round(p.max_gap_s / dt);
  for (let i = 0; i < n;) {
    if (!missing[i]) { i++; continue; }
    let j = i;
    while (j < n && missing[j]) j++;
    if (i > 0 && j < n && j - i <= maxGap) {
      const a = angles[i - 1], b = angles[j];
      for (let k = i; k < j; k++) { const f = (k - i + 1) / (j - i + 1); angles[k] = a.map((v, c) => v + f * (b[c] - v)); }
    } else {
      for (let k = i; k < j; k++) angles[k] = [NaN, NaN, NaN, NaN, NaN, NaN, NaN];
    }
    i = j;
  }
  return { t0, dt, angles, missing, time: (i) => t0 + dt * i };
}

function argmin(d, a, b) {
  let best = [d[a], a];
  for (let i = a; i <= b; i++) if (d[i] < best[0]) best = [d[i], i];
  return best;
}

// The report's detection (detect.rs detect): counted repetitions, peaks not counted,
// and `open`, the repetition still in progress at the end of the data (a peak whose
// knee has not come back, or a knee going down), if any.
function detectReps(t, rows, p = REP) {
  const grid = toGrid(t, rows, p);
  if (!grid) return null;
  const knee = grid.angles.map((a) => a[KNEE]);
  const depth = smooth(knee, Math.round(p.smooth_s / grid.dt / 2));
  const baseline = percentile(depth, 0.10), top = percentile(depth, 0.95);
  if (baseline == null) return null;
  const prominence = Math.max(p.min_prominence_deg, p.rel_prominence * (top - baseline));
  const n = depth.length, sep = Math.round(p.min_separation_s / grid.dt);
  const segments = [];
  for (let i = 0; i < n;) {
    if (!Number.isFinite(depth[i])) { i++; continue; }
    let j = i;
    while (j < n && Number.isFinite(depth[j])) j++;
    segments.push([i, j]);
    i = j;
  }
  const reps = [], rejected = [], covered = segments.map(() => [false, false]);
  let open = null;
  segments.forEach(([s0, s1], si) => {
    const d = depth.slice(s0, s1), m = d.length, cands = [];
    for (let k = 1; k + 1 < m;) {
      if (d[k] > d[k - 1]) {
        let e = k;
        while (e + 1 < m && d[e + 1] === d[k]) e++;
        if (e + 1 < m && d[e + 1] < d[k]) cands.push(k);
        k = e + 1;
      } else k++;
    }
    let peaks = [];
    for (const c of cands) {
      const h = d[c];
      let lmin = h, a = c, rmin = h, b = c;
      while (a > 0 && d[a - 1] <= h) { a--; lmin = Math.min(lmin, d[a]); }
      while (b + 1 < m && d[b + 1] <= h) { b++; rmin = Math.min(rmin, d[b]); }
      const prom = h - Math.max(lmin, rmin);
      if (prom >= prominence && h >= baseline + prominence) peaks.push([c, prom]);
    }
    peaks.sort((x, y) => d[y[0]] - d[x[0]]);
    const kept = [];
    for (const pk of peaks) if (kept.every((k) => Math.abs(k[0] - pk[0]) >= sep)) kept.push(pk);
    kept.sort((x, y) => x[0] - y[0]);
    const last = si + 1 === segments.length;
    kept.forEach(([pk, prom], q) => {
      const lo = q === 0 ? 0 : kept[q - 1][0], hi = q + 1 === kept.length ? m - 1 : kept[q + 1][0];
      const h = d[pk];
      const [lv, li] = argmin(d, lo, pk), [rv, ri] = argmin(d, pk, hi);
      const tPeak = grid.time(s0 + pk);
      const nearStanding = baseline + 0.2 * (h - baseline);
      const cutL = li === 0 && lv > nearStanding, cutR = ri === m - 1 && rv > nearStanding;
      const levelL = lv + Math.max(p.standing_margin_deg, p.standing_fraction * (h - lv));
      const levelR = rv + Math.max(p.standing_margin_deg, p.standing_fraction * (h - rv));
      let a = pk, b = pk;
      while (a > li && d[a] > levelL) a--;
      while (b < ri && d[b] > levelR) b++;
      const cross = (i, j, level) => {
        const x = d[i], y = d[j];
        const f = Math.abs(y - x) > 1e-12 ? Math.min(1, Math.max(0, (level - x) / (y - x))) : 0;
        return grid.time(s0 + i) + f * (grid.time(s0 + j) - grid.time(s0 + i));
      };
      const startS = d[a] <= levelL && a < pk ? cross(a, a + 1, levelL) : grid.time(s0 + a);
      if (cutL || cutR) {
        covered[si][0] ||= cutL; covered[si][1] ||= cutR;
        const atEnd = (cutL && si === 0) || (cutR && last);
        rejected.push({ time_s: tPeak, knee_deg: h, reason: atEnd ? "partial repetition at the start or end of the recording" : "interrupted by missing data" });
        if (cutR && last && !cutL) open = { start: s0 + a, start_s: startS };
        return;
      }
      const endS = d[b] <= levelR && b > pk ? cross(b - 1, b, levelR) : grid.time(s0 + b);
      const returned = lv <= baseline + prominence * 0.5 && rv <= baseline + prominence * 0.5;
      const dur = endS - startS;
      if (!(dur >= p.min_duration_s && dur <= p.max_duration_s)) {
        rejected.push({ time_s: tPeak, knee_deg: h, reason: `implausible duration ${dur.toFixed(3)} s` });
        return;
      }
      let bridged = 0;
      for (let i = s0 + a; i <= s0 + b; i++) if (grid.missing[i]) bridged++;
      if (bridged > p.max_bridged_fraction * (b - a + 1)) {
        rejected.push({ time_s: tPeak, knee_deg: h, reason: `${(100 * bridged / (b - a + 1)).toFixed(0)} % of the repetition is missing data` });
        return;
      }
      for (let i = s0 + a; i <= s0 + b; i++) {
        const c = grid.angles[i].findIndex((v, k) => Math.abs(v - LIMITS[k][0]) < 0.01 || Math.abs(v - LIMITS[k][1]) < 0.01);
        if (c >= 0) {
          rejected.push({ time_s: tPeak, knee_deg: h, reason: `${ANGLES[c].replace(/_/g, " ")} reaches the estimator's joint limit` });
          return;
        }
      }
      reps.push({ start: s0 + a, peak: s0 + pk, end: s0 + b, start_s: startS, end_s: endS, returned });
    });
  });
  // A knee going down at the end of the data, no peak yet: the repetition in progress.
  if (!open && segments.length) {
    const s1 = segments[segments.length - 1][1];
    const lastRep = reps.length ? reps[reps.length - 1].end : -1;
    if (depth[s1 - 1] > baseline + 0.5 * prominence && s1 - 1 > lastRep) {
      // its start as the report will find it: the standing valley since the last
      // repetition, and 5 % of the depth so far (at least 2°) above it
      const floor = Math.max(lastRep, segments[segments.length - 1][0]);
      const [v] = argmin(depth, floor, s1 - 1);
      const level = v + Math.max(p.standing_margin_deg, p.standing_fraction * (depth[s1 - 1] - v));
      let a = s1 - 1;
      while (a > floor && depth[a] > level) a--;
      open = { start: a, start_s: grid.time(a) };
    }
  }
  return { grid, depth, baseline, prominence, reps, rejected, open };
}

// Leg lengths of the report's frontal-plane measures: the session's, else the tables
// (docs/formats.md#session-subject: tibia 0.246 × height, thigh 0.245 × height).
function segmentLengths(subject) {
  const h = (subject && subject.height) || 1.70;
  return { tibia: (subject && subject.tibia_length) || 0.246 * h, thigh: (subject && subject.thigh_length) || 0.245 * h };
}

// The report's measures of one window [a, b] (grid indices) from angles smoothed over
// 0.05 s: peaks of knee flexion, hip flexion, hip adduction and the FPPA (report/mod.rs).
function repMeasures(det, a, b, leg, len, p = REP) {
  const g = det.grid, half = Math.round(p.peak_smooth_s / g.dt / 2);
  // smoothed as the whole series is: the window with its neighbours
  const lo = Math.max(0, a - half), hi = Math.min(g.angles.length - 1, b + half);
  const sm = [0, 1, 2, 3, 4, 5, 6].map((c) => smooth(g.angles.slice(lo, hi + 1).map((r) => r[c]), half).slice(a - lo, b - lo + 1));
  const peak = (c) => Math.max(...sm[c].filter(Number.isFinite));
  let f = -Infinity;
  for (let i = 0; i <= b - a; i++) {
    const row = sm.map((s) => s[i]);
    if (row.every(Number.isFinite)) {
      const v = fppa(legPoints(row, leg, len.tibia, len.thigh), leg);
      if (v != null) f = Math.max(f, v);
    }
  }
  return { knee: peak(3), hipFlex: peak(4), hipAdd: peak(5), fppa: f };
}

// The table's rows from the session so far.
function repRows(t, rows, leg, subject) {
  const det = detectReps(t, rows);
  if (!det) return { reps: [], open: null, rejected: [] };
  const len = segmentLengths(subject);
  const reps = det.reps.map((r) => Object.assign({ start: r.start_s, end: r.end_s, returned: r.returned }, repMeasures(det, r.start, r.end, leg, len)));
  let open = null;
  if (det.open) {
    const last = det.grid.angles.length - 1;
    open = Object.assign({ start: det.open.start_s, end: det.grid.time(last) }, repMeasures(det, det.open.start, last, leg, len));
  }
  return { reps, open, rejected: det.rejected };
}

// Recomputes the table from the session so far (at most every REPS_EVERY_MS).
function updateReps(force) {
  const h = state.hist, now = performance.now();
  if (!force && (h.t.length === state.histDone || now - state.repsAt < REPS_EVERY_MS)) return;
  state.histDone = h.t.length; state.repsAt = now;
  const r = repRows(h.t, h.a, state.leg, state.subject);
  state.reps = r.reps; state.rep = r.open;
  state.notCounted = r.rejected.length - (r.open && r.rejected.length && r.rejected[r.rejected.length - 1].time_s >= r.open.start ? 1 : 0);
  renderReps();
}

function resetReps() {
  state.hist = { t: [], a: [] }; state.histDone = 0; state.reps = []; state.rep = null; state.notCounted = 0;
  renderReps();
}

// A value to 0.1 ("0.0", not "-0.0", for one that rounds to zero from below), "–" if none.
function fmt(v) {
  if (v == null || !isFinite(v)) return "–";
  const s = v.toFixed(1);
  return s === "-0.0" ? "0.0" : s;
}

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
    tr.innerHTML = `<td>${n}${live ? " (now)" : ""}${!live && r.returned === false ? " *" : ""}</td><td>${(r.end - r.start).toFixed(1)}</td>` +
      cells.map(([v, over]) => `<td class="${over ? "over" : ""}">${fmt(v)}°</td>`).join("");
    tb.appendChild(tr);
  }
  if (!rows.length) tb.innerHTML = `<tr><td colspan="6" style="text-align:left;color:#5d6878">No repetition yet: squat and stand back up.</td></tr>`;
  $("reps-rejected").textContent = state.notCounted ? `${state.notCounted} not counted (as the report will list them)` : "";
}
$("reps-clear").addEventListener("click", resetReps);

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
        state.t = []; state.a = ANGLES.map(() => []); state.f = ANGLES.map(() => []); resetReps();
      }
      if (m.session !== state.session || state.subject === null) loadSubject();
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
      // Free mode (stream `mode`, `free_angles`; absent from older daemons): the segments'
      // own angles, drawn dashed beside the gap.
      const free = m.mode === "free" && Array.isArray(m.free_angles) ? m.free_angles : null;
      for (let i = 0; i < 7; i++) state.f[i].push(free ? free[i] : null);
      while (state.t.length && state.t[0] < t - WINDOW_S) { state.t.shift(); for (const s of state.a) s.shift(); for (const s of state.f) s.shift(); }
      state.last = m; state.samples++;
      state.settled = !!m.settled;
      if (out !== !!state.outOfModel) { state.outOfModel = out; renderBanner(); }
      // Repetitions are counted only from motion the model describes: out of it the
      // angles are missing, as a NaN row is to the report.
      state.hist.t.push(t);
      state.hist.a.push(out ? [null, null, null, null, null, null, null] : m.angles);
      break;
    }
    case "status":
      state.sensors = m.sensors || {};
      // (the mount check's finds this session: a page opened after the `warning` still
      // asks for the new standing)
      state.mountMoves = (m.estimator && m.estimator.mount_moves) || 0;
      renderSensors();
      break;
    case "warning":
      state.warning = m.message;
      renderBanner();
      break;
    case "gap":
      break;
    case "bye": case "end":
      updateReps(true);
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
  else if (state.mountMoves > 0) parts.push(`A sensor on the tibia or thigh moved on the leg this session (${state.mountMoves}×): check its strap, then start a new session from a quiet standing.`);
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

// An angle to 0.1°, as `fmt`.
function deg1(v) { return fmt(v) + "°"; }

// The stream's `null_reason` per joint, as the angle table says it.
const REASON_TEXT = {
  stale: "no data",
  out_of_model: "outside model",
  inconsistent: "inconsistent",
  settling: "settling",
  free: "free (segments)",
};
const REASON_TITLE = {
  stale: "A sensor of this joint has sent nothing for over a second.",
  out_of_model: "The motion is outside the leg model (the foot left the floor); angles return at the next quiet standing.",
  inconsistent: "The estimate disagrees with the sensors' own orientations; not shown until they agree again.",
  settling: "The estimator has just restarted at a standing and is converging.",
  free: "Outside the leg model (walking, stepping): the angle between the segments' own orientations, less accurate than the model's; no ankle without a foot sensor.",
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
  for (const p of plots) p.u.setData([state.t.slice()].concat(p.g.idx.map((i) => state.a[i].slice()), p.g.idx.map((i) => state.f[i].slice())));
  const fresh = m.joint_fresh || [true, true, true];
  const out = m.in_model === false;
  // (absent from older daemons: no reasons)
  const reasons = m.null_reason || [];
  const free = m.mode === "free" && Array.isArray(m.free_angles) ? m.free_angles : null;
  ANGLES.forEach((n, i) => {
    const v = out ? null : m.angles[i];
    const fv = v == null && free ? free[i] : null;
    const joint = i < 3 ? 0 : i === 3 ? 1 : 2;
    const cell = angleRows[i].cells[1];
    cell.textContent = v != null ? deg1(v) : fv != null ? deg1(fv) : "–";
    // Why a joint shows nothing (stream `null_reason`), as a label beside the dash; a free
    // estimate is marked as such.
    const why = fv != null ? REASON_TEXT.free
      : v == null ? (REASON_TEXT[reasons[joint]] || (out ? REASON_TEXT.out_of_model : "")) : "";
    if (why) { cell.dataset.reason = why; cell.title = fv != null ? REASON_TITLE.free : REASON_TITLE[reasons[joint] || "out_of_model"] || why; }
    else { delete cell.dataset.reason; cell.removeAttribute("title"); }
    cell.classList.toggle("free", fv != null);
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
  updateReps(false);
}

// The subject's segment lengths for the frontal-plane angle, as the report takes them.
async function loadSubject() {
  try {
    const r = await api("/api/session");
    if (r.ok) { const j = await r.json(); state.subject = (j.session && j.session.subject) || {}; }
    else state.subject = {};
  } catch (e) { state.subject = {}; }
}

// ---------------------------------------------------------------------------------------
// Patient session and guided calibration.

const dlg = $("session-dialog");
$("open-session").addEventListener("click", () => { dlg.classList.remove("hidden"); pollCalibration(); });
// (and the archive's patients for the patient id: below)
$("session-cancel").addEventListener("click", () => dlg.classList.add("hidden"));

$("session-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = ev.target.elements;
  const subject = { height: Number(f.height.value), sex: f.sex.value, leg: f.leg.value };
  // the archive's patient id ([subject] patient); the daemon checks it as a session file's
  if (f.patient.value.trim() !== "") subject.patient = f.patient.value.trim();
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

// ---------------------------------------------------------------------------------------
// The session form's patient id: the archive's patients (GET /api/patients) offered as
// the field's suggestions; a known id fills in the patient's last height, sex and leg.

let knownPatients = [];
async function loadPatientList() {
  try {
    const r = await api("/api/patients");
    knownPatients = r.ok ? (await r.json()).patients || [] : [];
  } catch (e) { knownPatients = []; }
  const dl = $("patient-ids");
  dl.innerHTML = "";
  for (const p of knownPatients) { const o = document.createElement("option"); o.value = p.patient; dl.appendChild(o); }
  return knownPatients;
}
const shortUtc = (u) => (u ? u.replace("T", " ").replace(/:\d\dZ$/, "") : "–");
function prefillPatient() {
  const f = $("session-form").elements, id = f.patient.value.trim(), out = $("patient-prefill");
  const p = knownPatients.find((x) => x.patient === id);
  if (!p) { out.textContent = id ? "new patient: no session in the archive yet" : ""; return; }
  if (p.last_height_m != null) f.height.value = p.last_height_m.toFixed(2);
  if (p.last_sex) f.sex.value = p.last_sex;
  if (p.last_leg) f.leg.value = p.last_leg;
  out.textContent = `last session ${shortUtc(p.last_utc)}: ${p.last_height_m != null ? p.last_height_m.toFixed(2) + " m" : "–"}, ${p.last_sex || "–"}, ${p.last_leg || "–"} leg (filled in)`;
}
$("session-form").elements.patient.addEventListener("input", prefillPatient);
$("session-form").elements.patient.addEventListener("change", prefillPatient);
$("open-session").addEventListener("click", () => loadPatientList().then(prefillPatient));

// ---------------------------------------------------------------------------------------
// History: one patient's sessions from the archive (GET /api/patients/{id}/sessions), the
// progress of the key measures across them (mean ± SD per session), two sessions'
// time-normalised curves overlaid (GET /api/sessions/{id}/curves), each report a click
// away (GET /api/sessions/{id}/report).

const HIST = { open: false, patients: [], patient: null, sessions: [], curves: {}, plots: null, ready: false, error: null };
state.history = HIST; // for tests
const enc = encodeURIComponent;
const esc = (t) => String(t).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
const CA = "#1f6feb", CB = "#d35400";
const PROGRESS = [
  { el: "prog-knee", key: "peak_knee_flexion_deg", color: "#c62828" },
  { el: "prog-fppa", key: "peak_fppa_deg", color: "#8e44ad" },
  { el: "prog-hipadd", key: "peak_hip_adduction_deg", color: "#d35400" },
  { el: "prog-reps", key: "reps", color: "#16202e" },
];
const CURVES = [
  { el: "curve-knee", q: "knee_flexion" },
  { el: "curve-hipflex", q: "hip_flexion" },
  { el: "curve-hipadd", q: "hip_adduction" },
];
const HFONT = "11px system-ui, sans-serif";
const yAxis = () => ({ size: 40, font: HFONT, stroke: "#5d6878", grid: { stroke: "#eef1f4" }, ticks: { size: 4 }, space: 22,
  values: yLabels });
const plotSize = (el) => ({ width: Math.max(80, el.clientWidth), height: Math.max(60, el.clientHeight) });

// A y-range holding [lo, hi] with 5 % margins, at least `span` tall (centred; from 0 for
// counts).
function yRange(lo, hi, span, fromZero) {
  if (lo == null || hi == null) return fromZero ? [0, span] : [-span / 2, span / 2];
  if (fromZero) return [0, Math.max(span, hi + 1)];
  const pad = 0.05 * (hi - lo), mid = (lo + hi) / 2;
  const half = Math.max(span / 2, (hi - lo) / 2 + pad);
  return [mid - half, mid + half];
}

function makeHistoryPlots() {
  const progress = PROGRESS.map((p) => {
    const el = $(p.el);
    const band = p.key !== "reps";
    const series = [{ label: "session" },
      { label: "mean", stroke: p.color, width: 1.6, points: { show: true, size: 6, fill: p.color } }];
    if (band) series.push({ label: "mean + SD", stroke: p.color + "55", width: 1 }, { label: "mean − SD", stroke: p.color + "55", width: 1 });
    const opts = Object.assign(plotSize(el), {
      series, legend: { show: false }, cursor: { show: false },
      bands: band ? [{ series: [2, 3], fill: p.color + "22" }] : [],
      scales: { x: { time: false, range: (u, lo, hi) => [Math.min(lo, 1) - 0.5, Math.max(hi, 1) + 0.5] },
        // at least 10° (4 repetitions) tall: a fraction of a degree between sessions is not
        // drawn as a trend
        y: { range: (u, lo, hi) => yRange(lo, hi, band ? 10 : 4, !band) } },
      axes: [
        { size: 22, font: HFONT, stroke: "#5d6878", grid: { show: false }, ticks: { size: 3 }, space: 26, incrs: [1, 2, 5, 10, 20, 50, 100],
          values: (u, splits) => splits.map((v) => (Number.isInteger(v) ? "#" + v : "")) },
        yAxis(),
      ],
    });
    return { p, el, u: new uPlot(opts, [[]].concat(series.slice(1).map(() => [])), el) };
  });
  const curves = CURVES.map((c) => {
    const el = $(c.el);
    const series = [{ label: "% of repetition" }];
    for (const [name, col] of [["A", CA], ["B", CB]]) {
      series.push({ label: `${name} mean`, stroke: col, width: 1.8 },
        { label: `${name} + SD`, stroke: col + "44", width: 1 }, { label: `${name} − SD`, stroke: col + "44", width: 1 });
    }
    const opts = Object.assign(plotSize(el), {
      series, legend: { show: false }, cursor: { show: false },
      bands: [{ series: [2, 3], fill: CA + "22" }, { series: [5, 6], fill: CB + "22" }],
      scales: { x: { time: false, range: [0, 100] } },
      axes: [{ size: 22, font: HFONT, stroke: "#5d6878", grid: { stroke: "#eef1f4" }, ticks: { size: 3 }, space: 40,
        values: (u, splits) => splits.map((v) => v + " %") }, yAxis()],
    });
    return { c, el, u: new uPlot(opts, [[]].concat(series.slice(1).map(() => [])), el) };
  });
  HIST.plots = { progress, curves };
}

function resizeHistory() {
  if (!HIST.plots || !HIST.open) return;
  for (const p of HIST.plots.progress.concat(HIST.plots.curves)) p.u.setSize(plotSize(p.el));
}
window.addEventListener("resize", resizeHistory);

function showHistory(open) {
  HIST.open = open;
  document.querySelector("main").classList.toggle("hidden", open);
  $("history").classList.toggle("hidden", !open);
  $("open-history").textContent = open ? "Live" : "History";
  if (open) {
    if (!HIST.plots) makeHistoryPlots();
    resizeHistory();
    loadHistory();
  } else requestAnimationFrame(resizePlots);
}
$("open-history").addEventListener("click", () => showHistory(!HIST.open));
$("hist-back").addEventListener("click", () => showHistory(false));

function histMessage(text, err) {
  const m = $("hist-msg");
  m.textContent = text || "";
  m.className = "result" + (err ? " err" : "");
}

async function getJson(path) {
  const r = await api(path);
  const j = await r.json().catch(() => ({}));
  if (!r.ok) throw new Error(`${r.status}: ${j.error || "error"}`);
  return j;
}

// The patients; the one shown: the chosen one, else the current session's, else the first.
async function loadHistory() {
  HIST.ready = false; HIST.error = null;
  try {
    HIST.patients = (await getJson("/api/patients")).patients || [];
  } catch (e) { HIST.error = String(e); histMessage(`archive: ${e.message}`, true); return; }
  const sel = $("hist-patient");
  sel.innerHTML = HIST.patients.map((p) => `<option value="${esc(p.patient)}">${esc(p.patient)} (${p.sessions})</option>`).join("");
  if (!HIST.patients.length) {
    histMessage("No patient in the archive yet: sessions started with a patient id appear here.");
    renderSessions([]); HIST.ready = true; return;
  }
  const current = state.subject && state.subject.patient;
  const pick = [HIST.patient, current, HIST.patients[0].patient].find((p) => p && HIST.patients.some((x) => x.patient === p));
  sel.value = pick;
  await loadPatient(pick);
}
$("hist-patient").addEventListener("change", (ev) => loadPatient(ev.target.value));

async function loadPatient(id) {
  HIST.ready = false; HIST.patient = id;
  histMessage("loading…");
  let j;
  try { j = await getJson(`/api/patients/${enc(id)}/sessions`); } catch (e) { HIST.error = String(e); histMessage(e.message, true); return; }
  if (HIST.patient !== id) return; // another patient chosen meanwhile
  HIST.sessions = j.sessions || [];
  const p = HIST.patients.find((x) => x.patient === id) || {};
  $("hist-summary").textContent = `${HIST.sessions.length} session(s), ${shortUtc(p.first_utc)} to ${shortUtc(p.last_utc)}; last: ${p.last_height_m != null ? p.last_height_m.toFixed(2) + " m" : "–"}, ${p.last_sex || "–"}, ${p.last_leg || "–"} leg`;
  renderSessions(HIST.sessions);
  renderProgress(HIST.sessions);
  const withReps = HIST.sessions.filter((s) => s.reps > 0);
  // (short: the month, day and time of the start; the whole start and id on hover)
  const opts = withReps.map((s) => `<option value="${esc(s.id)}" title="${esc(s.id)}, ${esc(s.started_utc || "")}">#${HIST.sessions.indexOf(s) + 1} ${esc(shortUtc(s.started_utc).slice(5))}</option>`).join("");
  $("curve-a").innerHTML = opts; $("curve-b").innerHTML = opts;
  if (withReps.length) {
    $("curve-a").value = withReps[0].id;
    $("curve-b").value = withReps[withReps.length - 1].id;
  }
  await renderCurves();
  histMessage(withReps.length ? "" : "No repetition in these sessions yet.");
  HIST.ready = true;
}
$("curve-a").addEventListener("change", () => renderCurves());
$("curve-b").addEventListener("change", () => renderCurves());

const meanSd = (m) => (m && m.mean != null ? `${m.mean.toFixed(1)}${m.sd != null ? " ± " + m.sd.toFixed(1) : ""}` : "–");

// The station column (a server archive's station, `[archive] station`) only when the
// sessions come from more than one: a one-station clinic (SQLite: none) sees no column.
function severalStations(list) {
  return new Set(list.map((s) => s.station ?? "")).size > 1;
}

function renderSessions(list) {
  const tb = $("hist-sessions").tBodies[0];
  const a = $("curve-a").value, b = $("curve-b").value;
  $("hist-sessions").classList.toggle("stations", severalStations(list));
  tb.innerHTML = list.map((s, i) => {
    const q = s.quality == null ? ["none", "not computed"] : s.quality === "ok" ? ["ok", "ok"] : ["check", s.quality];
    const cls = [s.id === a && s.id === b ? "ab" : s.id === a ? "a" : s.id === b ? "b" : ""].join(" ");
    const report = s.report ? `<a href="${withToken(`/api/sessions/${enc(s.id)}/report`)}" target="_blank" rel="noopener">open</a>` : "–";
    const started = shortUtc(s.started_utc).replace(/^(\d{4}-)/, '<span class="year">$1</span>');
    return `<tr class="${cls}" data-id="${esc(s.id)}" title="session ${esc(s.id)}"><td>${i + 1}</td>` +
      `<td>${started}${s.state !== "ended" ? " <small>" + esc(s.state) + "</small>" : ""}</td>` +
      `<td class="station" title="${esc(s.station ? "recorded on station " + s.station : "")}">${esc(s.station || "–")}</td>` +
      `<td>${esc(s.leg || "–")}</td><td class="reps">${s.reps == null ? "–" : s.reps}</td>` +
      `<td class="knee">${meanSd(s.peak_knee_flexion_deg)}</td><td class="fppa">${meanSd(s.peak_fppa_deg)}</td><td class="hipadd">${meanSd(s.peak_hip_adduction_deg)}</td>` +
      `<td class="q"><span class="quality ${q[0]}" title="${esc(q[1])}">${esc(q[0] === "check" ? "check" : q[1])}</span></td><td class="report">${report}</td></tr>`;
  }).join("") || `<tr><td colspan="10" style="text-align:left;color:#5d6878">No session.</td></tr>`;
}

function renderProgress(list) {
  const x = list.map((s, i) => i + 1);
  for (const { p, u } of HIST.plots.progress) {
    if (p.key === "reps") { u.setData([x, list.map((s) => s.reps)]); continue; }
    const m = list.map((s) => s[p.key] || {});
    const mean = m.map((v) => v.mean ?? null);
    const hi = m.map((v) => (v.mean != null && v.sd != null ? v.mean + v.sd : null));
    const lo = m.map((v) => (v.mean != null && v.sd != null ? v.mean - v.sd : null));
    u.setData([x, mean, hi, lo]);
  }
}

async function sessionCurves(id) {
  if (!id) return null;
  if (!HIST.curves[id]) HIST.curves[id] = await getJson(`/api/sessions/${enc(id)}/curves`);
  return HIST.curves[id];
}

async function renderCurves() {
  const ids = [$("curve-a").value, $("curve-b").value];
  let cs;
  try { cs = await Promise.all(ids.map(sessionCurves)); } catch (e) { histMessage(e.message, true); return; }
  const x = Array.from({ length: 101 }, (_, i) => i);
  for (const { c, u } of HIST.plots.curves) {
    const data = [x];
    for (const k of [0, 1]) {
      const set = cs[k] && cs[k].curves[c.q];
      const mean = set ? set.mean : x.map(() => null);
      const sd = set ? set.sd : x.map(() => null);
      data.push(mean, mean.map((v, i) => (v != null && sd[i] != null ? v + sd[i] : null)), mean.map((v, i) => (v != null && sd[i] != null ? v - sd[i] : null)));
    }
    u.setData(data);
  }
  HIST.shown = ids;
  renderSessions(HIST.sessions);
}

// for tests: the detection itself, to run on a whole recording's angles
state.repRows = repRows;

loadThresholds();
renderReps();
renderSensors();
resizePlots();
connect();
requestAnimationFrame(frame);
