//! `report.html`: one self-contained page (inline CSS and SVG, no script, no network).

use std::fmt::Write as _;

use imupose_model::anthropometrics::Sex;
use imupose_pipeline::types::ANGLE_NAMES;

use super::{CURVE_POINTS, KNEE_60_DEG, RepMeasures, Report, mean_sd};

/// Human labels of the seven angles (contract order) and what positive means.
const LABELS: [(&str, &str); 7] = [
    ("Ankle internal rotation", "+ internal"),
    ("Ankle adduction", "+ knee medial over foot"),
    ("Ankle flexion", "+ dorsiflexion"),
    ("Knee flexion", "+ flexion"),
    ("Hip flexion", "+ flexion"),
    ("Hip adduction", "+ adduction"),
    ("Hip internal rotation", "+ internal"),
];

/// Most repetitions drawn one by one in a curve plot (keeps a long session's page small).
const MAX_REP_LINES: usize = 40;

const COLORS: [&str; 8] = [
    "#8c564b", "#9467bd", "#2ca02c", "#1f77b4", "#d62728", "#ff7f0e", "#17becf", "#e377c2",
];

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn f(v: f64, d: usize) -> String {
    if v.is_finite() {
        format!("{v:.d$}")
    } else {
        "–".into()
    }
}

fn msd(v: impl IntoIterator<Item = f64>, d: usize) -> String {
    let (m, s, n) = mean_sd(v);
    match n {
        0 => "–".into(),
        1 => f(m, d),
        _ => format!("{} ± {}", f(m, d), f(s, d)),
    }
}

/// Tick positions for a range: steps of 1, 2 or 5 × 10^k, about `want` of them.
fn ticks(lo: f64, hi: f64, want: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-9);
    let raw = span / want;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 * span {
        out.push(if t.abs() < 1e-12 { 0.0 } else { t });
        t += step;
    }
    out
}

/// A range that holds the finite values, padded and widened to at least `min_span`.
fn range(vals: impl Iterator<Item = f64>, min_span: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    if hi - lo < min_span {
        let c = 0.5 * (hi + lo);
        lo = c - 0.5 * min_span;
        hi = c + 0.5 * min_span;
    }
    let pad = 0.06 * (hi - lo);
    let t = ticks(lo - pad, hi + pad, 6.0);
    let step = if t.len() > 1 { t[1] - t[0] } else { 1.0 };
    (
        ((lo - pad) / step).floor() * step,
        ((hi + pad) / step).ceil() * step,
    )
}

struct Frame {
    w: f64,
    h: f64,
    left: f64,
    right: f64,
    top: f64,
    bottom: f64,
    x: (f64, f64),
    y: (f64, f64),
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        self.left + (x - self.x.0) / (self.x.1 - self.x.0) * (self.w - self.left - self.right)
    }
    fn py(&self, y: f64) -> f64 {
        self.h
            - self.bottom
            - (y - self.y.0) / (self.y.1 - self.y.0) * (self.h - self.top - self.bottom)
    }
    /// Axes, grid and tick labels.
    fn axes(&self, out: &mut String, xlabel: &str, ylabel: &str, xticks: &[f64]) {
        let (x0, x1) = (self.px(self.x.0), self.px(self.x.1));
        let (y0, y1) = (self.py(self.y.0), self.py(self.y.1));
        for t in ticks(self.y.0, self.y.1, 4.0) {
            let y = self.py(t);
            let _ = write!(
                out,
                r##"<line x1="{x0:.1}" y1="{y:.1}" x2="{x1:.1}" y2="{y:.1}" stroke="#e3e6ea"/><text x="{:.1}" y="{:.1}" text-anchor="end" class="tick">{}</text>"##,
                x0 - 4.0,
                y + 3.5,
                trim(t)
            );
        }
        for &t in xticks {
            let x = self.px(t);
            let _ = write!(
                out,
                r##"<line x1="{x:.1}" y1="{y0:.1}" x2="{x:.1}" y2="{y1:.1}" stroke="#eef0f2"/><text x="{x:.1}" y="{:.1}" text-anchor="middle" class="tick">{}</text>"##,
                y0 + 13.0,
                trim(t)
            );
        }
        if self.y.0 < 0.0 && self.y.1 > 0.0 {
            let y = self.py(0.0);
            let _ = write!(
                out,
                r##"<line x1="{x0:.1}" y1="{y:.1}" x2="{x1:.1}" y2="{y:.1}" stroke="#9aa3ad"/>"##
            );
        }
        let _ = write!(
            out,
            r##"<rect x="{x0:.1}" y="{y1:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#9aa3ad"/><text x="{:.1}" y="{:.1}" text-anchor="middle" class="lab">{}</text><text transform="translate(11 {:.1}) rotate(-90)" text-anchor="middle" class="lab">{}</text>"##,
            x1 - x0,
            y0 - y1,
            0.5 * (x0 + x1),
            self.h - 3.0,
            esc(xlabel),
            0.5 * (y0 + y1),
            esc(ylabel)
        );
    }
    fn path(&self, xs: &[f64], ys: &[f64]) -> String {
        let mut d = String::new();
        let mut pen = false;
        for (x, y) in xs.iter().zip(ys) {
            if !y.is_finite() {
                pen = false;
                continue;
            }
            let _ = write!(
                d,
                "{}{:.1},{:.1}",
                if pen { "L" } else { "M" },
                self.px(*x),
                self.py(*y)
            );
            pen = true;
        }
        d
    }
}

fn trim(v: f64) -> String {
    let s = format!("{v:.1}");
    s.strip_suffix(".0").map(str::to_string).unwrap_or(s)
}

/// Time-normalised curves of one quantity: each rep thin, mean ± SD band, mean line.
fn curve_plot(title: &str, sub: &str, reps: &[[f64; CURVE_POINTS]], color: &str) -> String {
    let fr0 = Frame {
        w: 330.0,
        h: 190.0,
        left: 40.0,
        right: 14.0,
        top: 8.0,
        bottom: 30.0,
        x: (0.0, 100.0),
        y: (0.0, 1.0),
    };
    let mean: Vec<f64> = (0..CURVE_POINTS)
        .map(|j| mean_sd(reps.iter().map(|r| r[j])).0)
        .collect();
    let sd: Vec<f64> = (0..CURVE_POINTS)
        .map(|j| mean_sd(reps.iter().map(|r| r[j])).1)
        .collect();
    let y = range(
        reps.iter()
            .flat_map(|r| r.iter().copied())
            .chain(mean.iter().zip(&sd).flat_map(|(m, s)| [m + s, m - s])),
        4.0,
    );
    let fr = Frame { y, ..fr0 };
    let xs: Vec<f64> = (0..CURVE_POINTS).map(|j| j as f64).collect();
    let mut out = format!(
        r#"<figure class="plot"><figcaption><b>{}</b> <span>{}</span></figcaption><svg viewBox="0 0 {} {}" width="100%" role="img" aria-label="{}">"#,
        esc(title),
        esc(sub),
        fr.w,
        fr.h,
        esc(title)
    );
    fr.axes(
        &mut out,
        "% of repetition",
        "deg",
        &[0.0, 25.0, 50.0, 75.0, 100.0],
    );
    if reps.len() > 1 {
        let mut d = String::new();
        let mut first = true;
        for j in 0..CURVE_POINTS {
            if mean[j].is_finite() && sd[j].is_finite() {
                let _ = write!(
                    d,
                    "{}{:.1},{:.1}",
                    if first { "M" } else { "L" },
                    fr.px(xs[j]),
                    fr.py(mean[j] + sd[j])
                );
                first = false;
            }
        }
        for j in (0..CURVE_POINTS).rev() {
            if mean[j].is_finite() && sd[j].is_finite() {
                let _ = write!(d, "L{:.1},{:.1}", fr.px(xs[j]), fr.py(mean[j] - sd[j]));
            }
        }
        let _ = write!(
            out,
            r#"<path d="{d}Z" fill="{color}" fill-opacity="0.18" stroke="none"/>"#
        );
    }
    // each repetition in grey, up to MAX_REP_LINES of them (the band holds them all)
    for r in reps.iter().take(MAX_REP_LINES) {
        let _ = write!(
            out,
            r##"<path d="{}" fill="none" stroke="#8a939c" stroke-width="0.7" stroke-opacity="0.7"/>"##,
            fr.path(&xs, r)
        );
    }
    let _ = write!(
        out,
        r#"<path d="{}" fill="none" stroke="{color}" stroke-width="2.2"/></svg></figure>"#,
        fr.path(&xs, &mean)
    );
    out
}

/// The whole session's depth signal with the counted repetitions shaded and numbered and
/// the rejected peaks marked.
fn session_plot(r: &Report) -> String {
    let d = &r.detection;
    let g = &d.grid;
    let n = g.len();
    // at most ~1500 points: max of each bucket keeps the peaks visible
    let bucket = n.div_ceil(1500).max(1);
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for b in (0..n).step_by(bucket) {
        let e = (b + bucket).min(n);
        let seg = &d.depth[b..e];
        let v = seg
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(f64::NAN, f64::max);
        xs.push(g.time(b + (e - b) / 2));
        ys.push(v);
    }
    let x = (g.time(0), g.time(n - 1).max(g.time(0) + 1.0));
    let y = range(ys.iter().copied().chain([0.0]), 10.0);
    let fr = Frame {
        w: 1000.0,
        h: 210.0,
        left: 40.0,
        right: 16.0,
        top: 10.0,
        bottom: 30.0,
        x,
        y,
    };
    let mut out = format!(
        r#"<svg viewBox="0 0 {} {}" width="100%" role="img" aria-label="knee flexion over the session">"#,
        fr.w, fr.h
    );
    // rep numbers where they fit: every k-th repetition so that labels are ≥ 22 px apart
    let mean_w = r
        .reps
        .iter()
        .map(|x| fr.px(x.end_s) - fr.px(x.start_s))
        .sum::<f64>()
        / r.reps.len().max(1) as f64;
    let gap = (fr.w - fr.left - fr.right) / r.reps.len().max(1) as f64;
    let every = (22.0 / gap.min(mean_w.max(gap)).max(1e-3)).ceil().max(1.0) as usize;
    for (i, rep) in r.reps.iter().enumerate() {
        let (a, b) = (fr.px(rep.start_s), fr.px(rep.end_s));
        let _ = write!(
            out,
            r##"<rect x="{a:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}" fill-opacity="0.10"/>"##,
            fr.py(y.1),
            (b - a).max(1.0),
            fr.py(y.0) - fr.py(y.1),
            if i % 2 == 0 { "#1f77b4" } else { "#2ca02c" },
        );
        if rep.rep == 1 || rep.rep % every == 0 {
            let _ = write!(
                out,
                r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" class="repno">{}</text>"##,
                0.5 * (a + b),
                fr.py(y.0) - 5.0,
                rep.rep
            );
        }
    }
    fr.axes(
        &mut out,
        "time (s)",
        "knee flexion (deg)",
        &ticks(x.0, x.1, 10.0),
    );
    let _ = write!(
        out,
        r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#6c757d" stroke-dasharray="4 3"/>"##,
        fr.px(x.0),
        fr.py(d.baseline_deg),
        fr.px(x.1),
        fr.py(d.baseline_deg)
    );
    let _ = write!(
        out,
        r##"<path d="{}" fill="none" stroke="#1f4e79" stroke-width="1.3"/>"##,
        fr.path(&xs, &ys)
    );
    for rep in &r.reps {
        let _ = write!(
            out,
            r##"<circle cx="{:.1}" cy="{:.1}" r="3" fill="#d62728"/>"##,
            fr.px(rep.peak_s),
            fr.py(rep.peak[3])
        );
    }
    for rj in &d.rejected {
        let (cx, cy) = (fr.px(rj.time_s), fr.py(rj.knee_deg));
        let _ = write!(
            out,
            r##"<path d="M{:.1},{:.1}l8,8m0,-8l-8,8" stroke="#c0392b" stroke-width="2"/>"##,
            cx - 4.0,
            cy - 4.0
        );
    }
    out.push_str("</svg>");
    out
}

const CSS: &str = r#"
*{box-sizing:border-box}
body{font:13px/1.45 "DejaVu Sans","Helvetica Neue",Arial,sans-serif;color:#1d2733;background:#f4f6f8;margin:0}
main{max-width:1040px;margin:0 auto;background:#fff;padding:26px 34px 30px;box-shadow:0 0 8px rgba(0,0,0,.06)}
header{display:flex;justify-content:space-between;align-items:flex-end;border-bottom:3px solid #1f4e79;padding-bottom:8px;margin-bottom:14px}
h1{font-size:22px;margin:0;color:#1f4e79}
h1 small{display:block;font-size:12px;color:#5b6770;font-weight:normal;margin-top:2px}
h2{font-size:15px;color:#1f4e79;border-bottom:1px solid #d5dbe1;padding-bottom:3px;margin:22px 0 8px}
.meta{display:grid;grid-template-columns:repeat(4,auto);gap:2px 18px;font-size:12px}
.meta dt{color:#5b6770}.meta dd{margin:0;font-weight:600}
table{border-collapse:collapse;width:100%;font-size:12px;font-variant-numeric:tabular-nums}
th,td{padding:3px 7px;border-bottom:1px solid #e3e6ea;text-align:right;white-space:nowrap}
th{background:#eef2f6;color:#33414e;font-weight:600;white-space:normal;vertical-align:bottom}
td.l,th.l{text-align:left}
td:first-child,th:first-child{text-align:left}
tr.mean td{font-weight:700;border-top:2px solid #9aa3ad;background:#f8fafc}
.kpis{display:grid;grid-template-columns:repeat(4,1fr);gap:10px;margin:6px 0 4px}
.kpi{border:1px solid #d5dbe1;border-radius:6px;padding:8px 10px;background:#fbfcfd}
.kpi .v{font-size:20px;font-weight:700;color:#1f4e79}
.kpi .l{font-size:11px;color:#5b6770}
.kpi .r{font-size:10.5px;color:#6c757d;margin-top:2px}
.plots{display:grid;grid-template-columns:repeat(3,1fr);gap:4px 8px}
figure.plot{margin:0}
figcaption{font-size:12px;margin:0 0 0 40px}figcaption span{color:#6c757d;font-size:11px}
svg text.tick{font-size:10px;fill:#5b6770}svg text.lab{font-size:10.5px;fill:#33414e}
svg text.repno{font-size:11px;fill:#1f4e79;font-weight:700}
.note{font-size:11.5px;color:#5b6770}
.warn{background:#fff4e5;border-left:4px solid #f0a030;padding:6px 10px;margin:8px 0;font-size:12px}
.cols{display:grid;grid-template-columns:1fr 1fr;gap:18px}
footer{margin-top:22px;border-top:1px solid #d5dbe1;padding-top:6px;font-size:11px;color:#6c757d}
@media print{body{background:#fff}main{box-shadow:none;padding:0}}
"#;

/// The report page.
pub fn render(r: &Report) -> String {
    let m = &r.meta;
    let reps = &r.reps;
    let mut o = String::with_capacity(200_000);
    let _ = write!(
        o,
        r#"<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width,initial-scale=1"><title>Single-leg squat report{}</title><style>{CSS}</style></head><body><main>"#,
        m.session_id
            .as_deref()
            .map(|s| format!(" – {}", esc(s)))
            .unwrap_or_default()
    );
    let leg = match m.side {
        imupose_model::kinematics::Side::Right => "Right",
        imupose_model::kinematics::Side::Left => "Left",
    };
    let _ = write!(
        o,
        r#"<header><h1>Single-leg squat report<small>Lower-limb joint angles from three body-worn IMUs (imupose {})</small></h1><dl class="meta"><dt>Session</dt><dd>{}</dd><dt>Date</dt><dd>{}</dd><dt>Squatting leg</dt><dd>{leg}</dd><dt>Height</dt><dd>{}</dd><dt>Sex</dt><dd>{}</dd><dt>Repetitions</dt><dd>{}</dd></dl></header>"#,
        env!("CARGO_PKG_VERSION"),
        m.session_id
            .as_deref()
            .map(esc)
            .unwrap_or_else(|| "–".into()),
        m.date
            .as_deref()
            .map(esc)
            .unwrap_or_else(|| "not recorded (the recording has no start time)".into()),
        m.height_m
            .map(|h| format!("{h:.2} m"))
            .unwrap_or_else(|| "–".into()),
        match m.sex {
            Some(Sex::Female) => "female",
            Some(Sex::Male) => "male",
            None => "–",
        },
        reps.len()
    );
    if reps.is_empty() && !r.detection.rejected.is_empty() {
        let _ = write!(
            o,
            r#"<div class="warn"><b>No repetition counted.</b> {} peak(s) of knee flexion were found and none could be counted: the reasons are listed under the session plot.</div>"#,
            r.detection.rejected.len()
        );
    } else if reps.is_empty() {
        let _ = write!(
            o,
            r#"<div class="warn"><b>No complete repetition found.</b> Knee flexion ranged from {} to {}° (a repetition needs a peak at least {}° above standing and a return to standing on both sides).</div>"#,
            f(
                super::detect::percentile(&r.detection.depth, 0.0).unwrap_or(f64::NAN),
                0
            ),
            f(
                super::detect::percentile(&r.detection.depth, 1.0).unwrap_or(f64::NAN),
                0
            ),
            f(r.detection.prominence_deg, 0)
        );
    }
    for n in &m.notes {
        let _ = write!(o, r#"<p class="note">Note: {}</p>"#, esc(n));
    }

    // Key figures
    let kpi = |o: &mut String,
               label: &str,
               vals: Vec<f64>,
               d: usize,
               unit: &str,
               reference: &str| {
        let _ = write!(
            o,
            r#"<div class="kpi"><div class="l">{}</div><div class="v">{}{}</div><div class="r">{}</div></div>"#,
            esc(label),
            msd(vals, d),
            unit,
            reference
        );
    };
    o.push_str(r#"<h2>Summary (mean ± SD over repetitions)</h2><div class="kpis">"#);
    kpi(
        &mut o,
        "Peak knee flexion",
        reps.iter().map(|x| x.peak[3]).collect(),
        1,
        "°",
        "depth of the squat",
    );
    kpi(
        &mut o,
        "Peak hip adduction",
        reps.iter().map(|x| x.peak[5]).collect(),
        1,
        "°",
        "SLS: 10.8 ± 5.6° controls, 14.8 ± 7.8° PFP [1]",
    );
    kpi(
        &mut o,
        "Peak frontal-plane projection angle",
        reps.iter().map(|x| x.peak_fppa).collect(),
        1,
        "°",
        "valgus +; 8.4 ± 5.1° controls, 16.8 ± 5.4° PFP [2]",
    );
    kpi(
        &mut o,
        "Peak knee medial displacement",
        reps.iter().map(|x| x.peak_kmd_mm).collect(),
        0,
        " mm",
        "knee over the foot, from standing",
    );
    o.push_str("</div>");

    // Session overview
    let _ = write!(
        o,
        r#"<h2>Session: knee flexion and detected repetitions</h2>{}<p class="note">Shaded: counted repetitions (start and end where the knee is back at its standing level); red dots: peak knee flexion; dashed: standing baseline ({}°){}.</p>"#,
        session_plot(r),
        f(r.detection.baseline_deg, 1),
        if r.detection.rejected.is_empty() {
            String::new()
        } else {
            format!(
                "; ×: not counted ({})",
                r.detection
                    .rejected
                    .iter()
                    .map(|x| format!("{:.1} s: {}", x.time_s, esc(&x.reason)))
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        }
    );

    // Per-repetition table
    o.push_str(r#"<h2>Repetitions</h2><table><thead><tr><th>Rep</th><th>Start (s)</th><th>End (s)</th><th>Duration (s)</th><th>Peak knee flex (°)</th><th>Peak hip flex (°)</th><th>Peak hip add (°)</th><th>Peak ankle DF (°)</th><th>Peak FPPA (°)</th><th>FPPA at peak knee (°)</th><th>Knee medial disp. (mm)</th></tr></thead><tbody>"#);
    let row = |o: &mut String, x: &RepMeasures| {
        let _ = write!(
            o,
            "<tr><td>{}{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            x.rep,
            if x.returned_to_standing { "" } else { " *" },
            f(x.start_s, 2),
            f(x.end_s, 2),
            f(x.end_s - x.start_s, 2),
            f(x.peak[3], 1),
            f(x.peak[4], 1),
            f(x.peak[5], 1),
            f(x.peak[2], 1),
            f(x.peak_fppa, 1),
            f(x.fppa_at_peak_knee, 1),
            f(x.peak_kmd_mm, 0)
        );
    };
    for x in reps {
        row(&mut o, x);
    }
    let col = |g: &dyn Fn(&RepMeasures) -> f64, d: usize| msd(reps.iter().map(g), d);
    let _ = write!(
        o,
        r#"<tr class="mean"><td>Mean ± SD</td><td></td><td></td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr></tbody></table>"#,
        col(&|x| x.end_s - x.start_s, 2),
        col(&|x| x.peak[3], 1),
        col(&|x| x.peak[4], 1),
        col(&|x| x.peak[5], 1),
        col(&|x| x.peak[2], 1),
        col(&|x| x.peak_fppa, 1),
        col(&|x| x.fppa_at_peak_knee, 1),
        col(&|x| x.peak_kmd_mm, 0)
    );
    if reps.iter().any(|x| !x.returned_to_standing) {
        o.push_str(r#"<p class="note">* the knee did not come back near standing next to this repetition; its boundary is the lowest knee flexion between the peaks.</p>"#);
    }

    // Angles at peak knee flexion and at 60°
    let n60 = reps.iter().filter(|x| x.knee60_s.is_finite()).count();
    let _ = write!(
        o,
        r#"<h2>Angles at peak knee flexion and at {KNEE_60_DEG:.0}° knee flexion (mean ± SD)</h2><table><thead><tr><th>Angle</th><th class="l">Positive</th><th>At peak knee flexion (n = {})</th><th>At {KNEE_60_DEG:.0}° knee flexion, descent (n = {n60})</th><th>Peak over the repetition</th></tr></thead><tbody>"#,
        reps.len()
    );
    for (i, (label, pos)) in LABELS.iter().enumerate() {
        let _ = write!(
            o,
            "<tr><td>{label}</td><td class=l>{pos}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            msd(reps.iter().map(|x| x.at_peak_knee[i]), 1),
            if i == 3 {
                if n60 > 0 {
                    "60.0".to_string()
                } else {
                    "–".into()
                }
            } else {
                msd(reps.iter().map(|x| x.at_knee60[i]), 1)
            },
            msd(reps.iter().map(|x| x.peak[i]), 1)
        );
    }
    let _ = write!(
        o,
        "<tr><td>Frontal-plane projection angle</td><td class=l>+ valgus</td><td>{}</td><td>{}</td><td>{}</td></tr>",
        msd(reps.iter().map(|x| x.fppa_at_peak_knee), 1),
        msd(reps.iter().map(|x| x.fppa_at_knee60), 1),
        msd(reps.iter().map(|x| x.peak_fppa), 1)
    );
    let _ = write!(
        o,
        "<tr><td>Knee medial displacement (mm)</td><td class=l>+ medial</td><td>{}</td><td></td><td>{}</td></tr></tbody></table>",
        msd(reps.iter().map(|x| x.kmd_at_peak_knee_mm), 0),
        msd(reps.iter().map(|x| x.peak_kmd_mm), 0)
    );
    if n60 < reps.len() {
        let _ = write!(
            o,
            r#"<p class="note">{} repetition(s) did not reach {KNEE_60_DEG:.0}° of knee flexion.</p>"#,
            reps.len() - n60
        );
    }

    // Curves
    let _ = write!(
        o,
        r#"<h2>Time-normalised curves (0–100 % of the repetition; mean, ± 1 SD band, {} in grey)</h2><div class="plots">"#,
        if reps.len() > MAX_REP_LINES {
            format!("the first {MAX_REP_LINES} repetitions")
        } else {
            "each repetition".to_string()
        }
    );
    let order = [3usize, 4, 5, 2, 6, 1, 0];
    for &i in &order {
        let curves: Vec<[f64; CURVE_POINTS]> = reps.iter().map(|x| x.curves[i]).collect();
        o.push_str(&curve_plot(LABELS[i].0, LABELS[i].1, &curves, COLORS[i]));
    }
    let fp: Vec<[f64; CURVE_POINTS]> = reps.iter().map(|x| x.fppa_curve).collect();
    o.push_str(&curve_plot(
        "Frontal-plane projection angle",
        "+ valgus",
        &fp,
        COLORS[7],
    ));
    o.push_str("</div>");

    // Method
    let _ = write!(
        o,
        r#"<h2>Method</h2><p class="note">Repetitions: peaks of knee flexion (smoothed over 0.2 s) with a prominence of at least {}° and at least 1 s apart; a repetition starts and ends where knee flexion comes back to within 5 % of its depth (at least 2°) of the standing level on each side; peaks cut by the start or end of the recording or by missing data are not counted. Peaks and the angles at peak knee flexion and at {KNEE_60_DEG:.0}° are read from angles smoothed over 0.05 s. Frontal-plane projection angle: the angle between the hip–knee and knee–ankle lines seen from the front, from the joint angles and the segment lengths (tibia {:.3} m, thigh {:.3} m) with the foot fixed; knee medial displacement: the knee centre's medial movement over the foot since the start of the repetition. Angle conventions: imupose's own documentation, <code>docs/formats.md</code> section Angle definitions (printed by <code>imupose docs formats</code>; a running daemon serves it at <code>/docs/formats.md</code>); this report's method and columns: <code>docs/report.md</code> (<code>imupose docs report</code>).</p><p class="note">[1] Nakagawa et al. 2012, JOSPT 42 (single-leg squat, with vs without patellofemoral pain; marker-based). [2] Herrington 2014, Knee 21 (2D FPPA, female controls vs patellofemoral pain); smallest detectable change of 2D FPPA 7.5–8.9° (Munro et al. 2012).</p>"#,
        f(r.detection.prominence_deg, 0),
        m.tibia_length_m,
        m.thigh_length_m
    );
    let _ = writeln!(
        o,
        "<footer>Sources: {}. Columns of reps.csv and curves.csv: docs/report.md (imupose docs report). Angles: {}.</footer></main></body></html>",
        if m.sources.is_empty() {
            "–".into()
        } else {
            m.sources
                .iter()
                .map(|s| esc(s))
                .collect::<Vec<_>>()
                .join(", ")
        },
        ANGLE_NAMES.join(", ")
    );
    o
}
