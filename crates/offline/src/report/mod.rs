//! Single-leg-squat report (docs/report.md): repetitions found in a joint-angle series,
//! per-repetition peaks and clinical measures, `reps.csv`, `curves.csv` and a
//! self-contained `report.html`.
//!
//! The daemon calls [`write_report`] (or [`write_report_with`]) when a session ends; the
//! `imupose report` verb does the same for an angle CSV.

pub mod detect;
pub mod html;
pub mod recorded;

use std::fmt::Write as _;
use std::io::BufRead;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use imupose_model::anthropometrics::{BodyMeasures, Sex};
use imupose_model::kinematics::{Side, axes};
use imupose_pipeline::types::ANGLE_NAMES;
use nalgebra::{Matrix3, Vector3};

pub use detect::{DetectParams, Detection, Rejected, RepWindow};
use imupose_formats::session::Session;

/// Height assumed for segment lengths when no session gives one, m.
pub const DEFAULT_HEIGHT_M: f64 = 1.70;

/// Knee flexion at which the "at 60°" angles are read, degrees.
pub const KNEE_60_DEG: f64 = 60.0;

/// Number of points of a time-normalised repetition curve (0, 1, …, 100 %).
pub const CURVE_POINTS: usize = 101;

/// Moving-average window for the angles read at peaks and crossings, s (light: keeps a
/// peak within ≈0.05° of the unfiltered one for a 3 s squat).
pub const PEAK_SMOOTH_S: f64 = 0.05;

/// Who and what the report is about.
#[derive(Clone, Debug)]
pub struct ReportMeta {
    /// The squatting leg (decides the sign of medial for the frontal-plane measures).
    pub side: Side,
    /// Session identifier, if known.
    pub session_id: Option<String>,
    /// Date/time of the session (as the recording header gives it, e.g. UTC ISO 8601).
    pub date: Option<String>,
    /// Subject height, m.
    pub height_m: Option<f64>,
    /// Subject sex, if given.
    pub sex: Option<Sex>,
    /// Ankle-to-knee centre distance used for the frontal-plane geometry, m.
    pub tibia_length_m: f64,
    /// Knee-to-hip centre distance, m.
    pub thigh_length_m: f64,
    /// Files the report was made from (shown in the report).
    pub sources: Vec<String>,
    /// Notes shown in the report (e.g. assumed values).
    pub notes: Vec<String>,
}

impl ReportMeta {
    /// Metadata for a leg with table segment lengths for [`DEFAULT_HEIGHT_M`].
    pub fn for_side(side: Side) -> ReportMeta {
        let m = BodyMeasures::from_height(DEFAULT_HEIGHT_M, Sex::Female);
        ReportMeta {
            side,
            session_id: None,
            date: None,
            height_m: None,
            sex: None,
            tibia_length_m: m.tibia_length,
            thigh_length_m: m.thigh_length,
            sources: vec![],
            notes: vec![format!(
                "segment lengths for the frontal-plane measures from the tables for a {DEFAULT_HEIGHT_M:.2} m subject (no session given)"
            )],
        }
    }

    /// Metadata from a validated session file.
    pub fn from_session(s: &Session) -> ReportMeta {
        ReportMeta {
            side: s.side,
            session_id: None,
            date: None,
            height_m: Some(s.height),
            sex: Some(s.sex),
            tibia_length_m: s.measures.tibia_length,
            thigh_length_m: s.measures.thigh_length,
            sources: vec![s.path.display().to_string()],
            notes: vec![],
        }
    }

    /// Metadata from a raw recording's comment header (interfaces.md §2): the embedded
    /// session file (daemon recordings; the session id is then the file's stem unless a
    /// `session_id:` line gives it), `started_utc`, or a simulator comment naming the leg.
    /// `None` when the header names no leg.
    pub fn from_recording(path: &Path) -> Result<Option<ReportMeta>> {
        let f = std::fs::File::open(path)
            .with_context(|| format!("{}: cannot read recording", path.display()))?;
        let mut header = String::new();
        for line in std::io::BufReader::new(f).lines() {
            let line = line.with_context(|| format!("{}: cannot read", path.display()))?;
            if !line.starts_with('#') {
                break;
            }
            header.push_str(&line);
            header.push('\n');
        }
        let mut meta = match imupose_formats::recording::embedded_session(&header) {
            Some(text) => {
                let s = Session::parse(&text, &path.with_extension("csv (embedded session)"))?;
                let mut m = ReportMeta::from_session(&s);
                m.sources.clear();
                // a live recording is named after its session; a header line wins below
                m.session_id = path.file_stem().map(|s| s.to_string_lossy().into_owned());
                m
            }
            None => {
                let Some(side) = leg_in_comments(header.lines()) else {
                    return Ok(None);
                };
                ReportMeta::for_side(side)
            }
        };
        let (id, date) = ids_in_comments(header.lines());
        if id.is_some() {
            meta.session_id = id;
        }
        if date.is_some() {
            meta.date = date;
        }
        if meta.session_id.is_none() {
            // a simulated or hand-made recording: its file name is what names it
            meta.session_id = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        }
        meta.sources.push(path.display().to_string());
        Ok(Some(meta))
    }

    /// Fills the session id and date that are still unknown from comment lines (an angle
    /// file's, with or without the `#`): `session_id: X` (or `session id: X`), `started_utc: T`.
    pub fn fill_from_comments<'a>(&mut self, lines: impl Iterator<Item = &'a str>) {
        let (id, date) = ids_in_comments(lines);
        if self.session_id.is_none() {
            self.session_id = id;
        }
        if self.date.is_none() {
            self.date = date;
        }
    }
}

/// The session id and start date named in comment lines: `session_id: X`,
/// `session id: X (POST /api/session)` (the daemon's header), `session_id = "X"`, and
/// `started_utc: T`. The last of each wins.
pub fn ids_in_comments<'a>(
    lines: impl Iterator<Item = &'a str>,
) -> (Option<String>, Option<String>) {
    let (mut id, mut date) = (None, None);
    for line in lines {
        let l = line.trim_start_matches('#').trim();
        if let Some(v) = l.strip_prefix("started_utc:") {
            date = Some(v.trim().to_string());
        }
        for key in ["session_id:", "session id:", "session_id ="] {
            if let Some(v) = l.strip_prefix(key) {
                // `S2-… (POST /api/session)`: the id is the first word
                let v = v.trim().trim_matches('"');
                let v = v.split_whitespace().next().unwrap_or("");
                if !v.is_empty() {
                    id = Some(v.to_string());
                }
            }
        }
    }
    (id, date)
}

/// The leg named in comment lines such as `leg right`, `leg: left`, `leg = "left"`.
pub fn leg_in_comments<'a>(lines: impl Iterator<Item = &'a str>) -> Option<Side> {
    for line in lines {
        let l = line.to_ascii_lowercase();
        let mut rest = l.as_str();
        while let Some(i) = rest.find("leg") {
            let after = rest[i + 3..].trim_start_matches([' ', ':', '=', '"']);
            if after.starts_with("right") {
                return Some(Side::Right);
            }
            if after.starts_with("left") {
                return Some(Side::Left);
            }
            rest = &rest[i + 3..];
        }
    }
    None
}

/// Measures of one repetition. Angles in degrees, times in seconds, displacement in mm;
/// NaN where not defined (e.g. the "at 60°" values of a rep shallower than 60°).
#[derive(Clone, Debug)]
pub struct RepMeasures {
    /// 1-based repetition number.
    pub rep: usize,
    /// Start, peak-knee-flexion and end times, s.
    pub start_s: f64,
    /// See `start_s`.
    pub peak_s: f64,
    /// See `start_s`.
    pub end_s: f64,
    /// Peak of each of the seven angles over the repetition (contract order), degrees.
    pub peak: [f64; 7],
    /// The seven angles at peak knee flexion, degrees.
    pub at_peak_knee: [f64; 7],
    /// The seven angles when the knee first reaches 60° on the way down, degrees.
    pub at_knee60: [f64; 7],
    /// Time of the 60° crossing, s.
    pub knee60_s: f64,
    /// Frontal-plane projection angle (valgus positive) at peak knee flexion, degrees.
    pub fppa_at_peak_knee: f64,
    /// Largest FPPA over the repetition, degrees.
    pub peak_fppa: f64,
    /// FPPA at the 60° crossing, degrees.
    pub fppa_at_knee60: f64,
    /// Knee medial displacement over the foot relative to the repetition's start, at
    /// peak knee flexion, mm (medial positive).
    pub kmd_at_peak_knee_mm: f64,
    /// Largest knee medial displacement over the repetition, mm.
    pub peak_kmd_mm: f64,
    /// Knee flexion range of motion (peak minus the lower of start and end), degrees.
    pub knee_rom: f64,
    /// False when the knee did not come back near standing next to this repetition.
    pub returned_to_standing: bool,
    /// The seven angles over the repetition, time-normalised to 101 points (0–100 %).
    pub curves: [[f64; CURVE_POINTS]; 7],
    /// FPPA over the repetition, 101 points, degrees.
    pub fppa_curve: [f64; CURVE_POINTS],
}

/// Everything the report shows.
#[derive(Clone, Debug)]
pub struct Report {
    /// Who and what.
    pub meta: ReportMeta,
    /// The detection (grid, depth signal, windows, rejected peaks).
    pub detection: Detection,
    /// Measures per counted repetition.
    pub reps: Vec<RepMeasures>,
}

/// Frontal-plane geometry of the leg for one row of angles (degrees), with the foot flat
/// and fixed (foot frame = world, interfaces.md §1): the knee and hip centres (m) from the
/// chain ankle → knee → hip with the given segment lengths.
pub fn leg_points(
    side: Side,
    a: &[f64; 7],
    tibia: f64,
    thigh: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let ax = axes(side);
    let r = |i: usize, deg: f64| ax[i].rotation(deg.to_radians());
    // joint coordinate q = SIGNS · angle; only the knee's sign differs (kinematics.rs)
    let r_shank: Matrix3<f64> = r(0, a[0]) * r(1, a[1]) * r(2, a[2]);
    let r_thigh = r_shank * r(3, -a[3]);
    let knee = r_shank * Vector3::new(0.0, 0.0, tibia);
    let hip = knee + r_thigh * Vector3::new(0.0, 0.0, thigh);
    (knee, hip)
}

/// Frontal-plane projection angle, degrees: 180° minus the angle at the knee between the
/// hip–knee and knee–ankle lines projected on the frontal (y–z) plane of the foot, as a
/// 2D video seen from the front measures it (Munro et al. 2012); positive when the knee
/// lies medial of the hip–ankle line (dynamic valgus).
pub fn fppa_deg(side: Side, knee: &Vector3<f64>, hip: &Vector3<f64>) -> f64 {
    let m = side.medial_sign();
    // frontal-plane coordinates: (medial, up)
    let k = (m * knee.y, knee.z);
    let h = (m * hip.y, hip.z);
    let up = (h.0 - k.0, h.1 - k.1); // knee → hip
    let down = (-k.0, -k.1); // knee → ankle (origin)
    let cross = up.0 * down.1 - up.1 * down.0;
    let dot = up.0 * down.0 + up.1 * down.1;
    let inner = cross.abs().atan2(dot).to_degrees(); // 0..180
    let dev = 180.0 - inner;
    // knee medial of the hip–ankle line: its medial coordinate exceeds the line's at the
    // knee's height
    let f = if h.1.abs() > 1e-9 { k.1 / h.1 } else { 0.0 };
    let line_med = f * h.0;
    if k.0 >= line_med { dev } else { -dev }
}

/// Detects repetitions and computes their measures.
pub fn analyse(angles: &[(f64, [f64; 7])], meta: &ReportMeta, p: &DetectParams) -> Result<Report> {
    let usable = angles
        .iter()
        .filter(|r| r.0.is_finite() && r.1.iter().all(|x| x.is_finite()))
        .count();
    if usable < 2 {
        bail!("no usable joint-angle rows (all rows have NaN angles)");
    }
    let (t_lo, t_hi) = angles
        .iter()
        .filter(|r| r.0.is_finite() && r.1.iter().all(|x| x.is_finite()))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
            (a.min(r.0), b.max(r.0))
        });
    if t_hi - t_lo < p.min_duration_s {
        bail!(
            "only {:.2} s of usable joint angles: too short for a repetition (at least {:.1} s)",
            (t_hi - t_lo).max(0.0),
            p.min_duration_s
        );
    }
    let Some(detection) = detect::detect(angles, p) else {
        bail!(
            "cannot put the rows on a uniform time grid (times not increasing, or more than 10 million steps)"
        );
    };
    let g = &detection.grid;
    let half = ((PEAK_SMOOTH_S / g.dt) / 2.0).round() as usize;
    let sm: Vec<Vec<f64>> = (0..7)
        .map(|c| {
            let x: Vec<f64> = g.angles.iter().map(|a| a[c]).collect();
            detect::smooth(&x, half)
        })
        .collect();
    let row = |i: usize| -> [f64; 7] { std::array::from_fn(|c| sm[c][i]) };
    let geo = |a: &[f64; 7]| {
        let (k, h) = leg_points(meta.side, a, meta.tibia_length_m, meta.thigh_length_m);
        (fppa_deg(meta.side, &k, &h), k)
    };
    let interp_row = |t: f64| -> [f64; 7] {
        let x = ((t - g.t0) / g.dt).clamp(0.0, (g.len() - 1) as f64);
        let i = (x.floor() as usize).min(g.len().saturating_sub(2));
        let f = x - i as f64;
        std::array::from_fn(|c| sm[c][i] + f * (sm[c][i + 1] - sm[c][i]))
    };
    let mut reps = Vec::new();
    for w in &detection.reps {
        let (a, b) = (w.start, w.end);
        let mut peak = [f64::NEG_INFINITY; 7];
        let mut ipk = a;
        for (c, (series, pk)) in sm.iter().zip(peak.iter_mut()).enumerate() {
            for (i, &v) in series.iter().enumerate().take(b + 1).skip(a) {
                if v > *pk {
                    *pk = v;
                    if c == 3 {
                        ipk = i;
                    }
                }
            }
        }
        let at_peak = row(ipk);
        let (fppa_pk, knee_pk) = geo(&at_peak);
        let start_row = interp_row(w.start_s);
        let (_, knee0) = geo(&start_row);
        let m = meta.side.medial_sign();
        let mut peak_fppa = f64::NEG_INFINITY;
        let mut peak_kmd = f64::NEG_INFINITY;
        for i in a..=b {
            let (f, k) = geo(&row(i));
            peak_fppa = peak_fppa.max(f);
            peak_kmd = peak_kmd.max(m * (k.y - knee0.y) * 1000.0);
        }
        // first crossing of 60° on the way down
        let mut at60 = [f64::NAN; 7];
        let mut t60 = f64::NAN;
        let mut f60 = f64::NAN;
        for i in a.max(1)..=ipk {
            let (k0, k1) = (sm[3][i - 1], sm[3][i]);
            if k0 < KNEE_60_DEG && k1 >= KNEE_60_DEG {
                let f = (KNEE_60_DEG - k0) / (k1 - k0);
                at60 = std::array::from_fn(|c| sm[c][i - 1] + f * (sm[c][i] - sm[c][i - 1]));
                t60 = g.time(i - 1) + f * g.dt;
                f60 = geo(&at60).0;
                break;
            }
        }
        let mut curves = [[0.0; CURVE_POINTS]; 7];
        let mut fppa_curve = [0.0; CURVE_POINTS];
        for j in 0..CURVE_POINTS {
            let t = w.start_s + (w.end_s - w.start_s) * j as f64 / (CURVE_POINTS - 1) as f64;
            let r = interp_row(t);
            for c in 0..7 {
                curves[c][j] = r[c];
            }
            fppa_curve[j] = geo(&r).0;
        }
        let end_row = interp_row(w.end_s);
        reps.push(RepMeasures {
            rep: reps.len() + 1,
            start_s: w.start_s,
            peak_s: g.time(ipk),
            end_s: w.end_s,
            peak,
            at_peak_knee: at_peak,
            at_knee60: at60,
            knee60_s: t60,
            fppa_at_peak_knee: fppa_pk,
            peak_fppa,
            fppa_at_knee60: f60,
            kmd_at_peak_knee_mm: m * (knee_pk.y - knee0.y) * 1000.0,
            peak_kmd_mm: peak_kmd,
            knee_rom: peak[3] - start_row[3].min(end_row[3]),
            returned_to_standing: w.returned_to_standing,
            curves,
            fppa_curve,
        });
    }
    Ok(Report {
        meta: meta.clone(),
        detection,
        reps,
    })
}

/// Mean and sample standard deviation of the finite values (NaN if none; SD NaN for one).
pub fn mean_sd(v: impl IntoIterator<Item = f64>) -> (f64, f64, usize) {
    let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    let sd = if n > 1 {
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        f64::NAN
    };
    (mean, sd, n)
}

/// The first columns of `reps.csv`, fixed by the issue.
pub const REPS_FIRST_COLUMNS: [&str; 7] = [
    "rep",
    "start_s",
    "end_s",
    "peak_knee_flexion_deg",
    "peak_hip_flexion_deg",
    "peak_hip_adduction_deg",
    "peak_ankle_flexion_deg",
];

/// The angles (contract indices) whose peaks come after the first columns: the three
/// that [`REPS_FIRST_COLUMNS`] leaves out (knee flexion, hip flexion, hip adduction and
/// ankle flexion are there already; each column name appears once).
const PEAKS_AFTER: [usize; 3] = [0, 1, 6];

fn num(out: &mut String, v: f64, decimals: usize) {
    out.push(',');
    if v.is_finite() {
        let _ = write!(out, "{v:.decimals$}");
    }
}

/// `reps.csv`: one row per repetition; empty cells where a value is not defined.
pub fn reps_csv(r: &Report) -> String {
    let mut h: Vec<String> = REPS_FIRST_COLUMNS.iter().map(|s| s.to_string()).collect();
    h.extend(
        [
            "duration_s",
            "peak_knee_flexion_time_s",
            "knee_flexion_rom_deg",
            "peak_fppa_deg",
            "peak_knee_medial_displacement_mm",
            "fppa_at_peak_knee_flexion_deg",
            "knee_medial_displacement_at_peak_knee_flexion_mm",
        ]
        .map(String::from),
    );
    h.extend(
        ANGLE_NAMES
            .iter()
            .map(|n| format!("{n}_at_peak_knee_flexion_deg")),
    );
    h.push("knee60_time_s".into());
    h.push("fppa_at_knee60_deg".into());
    h.extend(ANGLE_NAMES.iter().map(|n| format!("{n}_at_knee60_deg")));
    // the peaks of the three angles the first columns do not have
    h.extend(
        PEAKS_AFTER
            .iter()
            .map(|&c| format!("peak_{}_deg", ANGLE_NAMES[c])),
    );
    h.push("returned_to_standing".into());
    let mut out = h.join(",");
    out.push('\n');
    for m in &r.reps {
        let _ = write!(out, "{}", m.rep);
        num(&mut out, m.start_s, 3);
        num(&mut out, m.end_s, 3);
        for c in [3, 4, 5, 2] {
            num(&mut out, m.peak[c], 2);
        }
        num(&mut out, m.end_s - m.start_s, 3);
        num(&mut out, m.peak_s, 3);
        num(&mut out, m.knee_rom, 2);
        num(&mut out, m.peak_fppa, 2);
        num(&mut out, m.peak_kmd_mm, 1);
        num(&mut out, m.fppa_at_peak_knee, 2);
        num(&mut out, m.kmd_at_peak_knee_mm, 1);
        for v in m.at_peak_knee {
            num(&mut out, v, 2);
        }
        num(&mut out, m.knee60_s, 3);
        num(&mut out, m.fppa_at_knee60, 2);
        for v in m.at_knee60 {
            num(&mut out, v, 2);
        }
        for c in PEAKS_AFTER {
            num(&mut out, m.peak[c], 2);
        }
        let _ = writeln!(out, ",{}", m.returned_to_standing);
    }
    out
}

/// `curves.csv`: mean and SD over the repetitions of each angle and the FPPA at each
/// percent of the repetition (101 rows).
pub fn curves_csv(r: &Report) -> String {
    let mut out = String::from("percent");
    let names: Vec<String> = ANGLE_NAMES
        .iter()
        .map(|s| s.to_string())
        .chain(std::iter::once("fppa".to_string()))
        .collect();
    for n in &names {
        let _ = write!(out, ",{n}_mean_deg,{n}_sd_deg");
    }
    out.push('\n');
    for j in 0..CURVE_POINTS {
        let _ = write!(out, "{j}");
        for c in 0..8 {
            let (m, s, _) = mean_sd(r.reps.iter().map(|rep| {
                if c < 7 {
                    rep.curves[c][j]
                } else {
                    rep.fppa_curve[j]
                }
            }));
            num(&mut out, m, 3);
            num(&mut out, s, 3);
        }
        out.push('\n');
    }
    out
}

/// What [`write_report`] wrote.
#[derive(Clone, Debug)]
pub struct Written {
    /// Number of counted repetitions.
    pub reps: usize,
    /// Peaks not counted.
    pub rejected: usize,
    /// Paths of `reps.csv`, `curves.csv` and `report.html`.
    pub files: Vec<PathBuf>,
}

/// Writes `reps.csv`, `curves.csv` and `report.html` into `out_dir` (created if needed)
/// for angle rows (time s, the seven contract angles in degrees; NaN rows allowed), with
/// metadata read from the raw recording's header when one is given. Errors when the leg
/// is unknown (no recording, or its header names none: use [`write_report_with`]).
pub fn write_report(
    angles: &[(f64, [f64; 7])],
    recording: Option<&Path>,
    out_dir: &Path,
) -> Result<Written> {
    let meta = match recording {
        Some(p) => ReportMeta::from_recording(p)?.with_context(|| {
            format!(
                "{}: the header names no session or leg; give the leg explicitly",
                p.display()
            )
        })?,
        None => bail!("the leg is not known: give a recording whose header has the session"),
    };
    write_report_with(angles, &meta, out_dir)
}

/// Writes the report files for angle rows with the given metadata (see [`write_report`]).
pub fn write_report_with(
    angles: &[(f64, [f64; 7])],
    meta: &ReportMeta,
    out_dir: &Path,
) -> Result<Written> {
    let report = analyse(angles, meta, &DetectParams::default())?;
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("{}: cannot create directory", out_dir.display()))?;
    let files = vec![
        out_dir.join("reps.csv"),
        out_dir.join("curves.csv"),
        out_dir.join("report.html"),
    ];
    for (path, text) in files.iter().zip([
        reps_csv(&report),
        curves_csv(&report),
        html::render(&report),
    ]) {
        std::fs::write(path, text).with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(Written {
        reps: report.reps.len(),
        rejected: report.detection.rejected.len(),
        files,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fppa_is_zero_standing_and_positive_in_valgus() {
        for side in [Side::Right, Side::Left] {
            let (k, h) = leg_points(side, &[0.0; 7], 0.42, 0.42);
            assert!(fppa_deg(side, &k, &h).abs() < 1e-9);
            // ankle adduction tilts the knee's flexion plane about x: the knee moves
            // medially over the foot, but hip, knee and ankle stay in one plane seen
            // edge-on from the front (no projection angle)
            let (k, h) = leg_points(side, &[0.0, 8.0, 20.0, 60.0, 50.0, 0.0, 0.0], 0.42, 0.42);
            assert!(fppa_deg(side, &k, &h).abs() < 1e-9);
            assert!(side.medial_sign() * k.y > 0.05, "knee medial");
            // shank internal rotation with knee flexion turns the flexion plane inwards:
            // the hip swings out over the knee, valgus
            let (k, h) = leg_points(side, &[10.0, 0.0, 20.0, 60.0, 50.0, 0.0, 0.0], 0.42, 0.42);
            let f = fppa_deg(side, &k, &h);
            assert!(f > 3.0, "{side:?}: {f}");
            // external rotation: varus, negative
            let (k, h) = leg_points(side, &[-10.0, 3.0, 20.0, 60.0, 50.0, 0.0, 0.0], 0.42, 0.42);
            assert!(fppa_deg(side, &k, &h) < -3.0);
            // with the foot fixed, the hip angles move the pelvis, not the three points
            let (k2, h2) = leg_points(side, &[-10.0, 3.0, 20.0, 60.0, 70.0, 12.0, 9.0], 0.42, 0.42);
            assert!((k - k2).norm() < 1e-12 && (h - h2).norm() < 1e-12);
        }
    }

    #[test]
    fn pure_sagittal_squat_has_no_fppa() {
        let (k, h) = leg_points(
            Side::Right,
            &[0.0, 0.0, 25.0, 80.0, 60.0, 0.0, 0.0],
            0.42,
            0.42,
        );
        assert!(fppa_deg(Side::Right, &k, &h).abs() < 1e-9);
        assert!(k.x > 0.0 && h.x < k.x, "knee forward, hip behind it");
    }

    #[test]
    fn reps_csv_names_each_column_once() {
        let rows: Vec<(f64, [f64; 7])> = (0..1600)
            .map(|i| {
                let t = i as f64 * 0.005;
                let k = 60.0 * (-((t - 4.0) / 0.6).powi(2)).exp();
                (t, [1.0, 2.0, 0.3 * k, k, 0.6 * k, 3.0, 4.0])
            })
            .collect();
        let r = analyse(
            &rows,
            &ReportMeta::for_side(Side::Right),
            &DetectParams::default(),
        )
        .unwrap();
        let text = reps_csv(&r);
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let mut seen = std::collections::HashSet::new();
        for h in &header {
            assert!(seen.insert(*h), "{h} twice in {header:?}");
        }
        for n in ANGLE_NAMES {
            assert!(header.contains(&format!("peak_{n}_deg").as_str()), "{n}");
        }
        let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
        assert_eq!(row.len(), header.len());
        let col = |n: &str| row[header.iter().position(|h| *h == n).unwrap()];
        assert_eq!(col("peak_ankle_internal_rotation_deg"), "1.00");
        assert_eq!(col("peak_hip_internal_rotation_deg"), "4.00");
    }

    #[test]
    fn ids_in_comments_reads_the_daemon_header_and_angle_comments() {
        let (id, date) = ids_in_comments(
            [
                "# started_utc: 2026-12-16T19:20:00Z",
                "# session id: S2-2026-12-16T19-20-00Z (POST /api/session)",
            ]
            .into_iter(),
        );
        assert_eq!(id.as_deref(), Some("S2-2026-12-16T19-20-00Z"));
        assert_eq!(date.as_deref(), Some("2026-12-16T19:20:00Z"));
        let mut m = ReportMeta::for_side(Side::Left);
        m.fill_from_comments([" session_id: P1", " started_utc: 2027-01-02T03:04:05Z"].into_iter());
        assert_eq!(m.session_id.as_deref(), Some("P1"));
        assert_eq!(m.date.as_deref(), Some("2027-01-02T03:04:05Z"));
    }

    #[test]
    fn leg_in_comments_reads_simulator_and_session_forms() {
        assert_eq!(
            leg_in_comments([" imupose simulate: seed 3, leg left"].into_iter()),
            Some(Side::Left)
        );
        assert_eq!(
            leg_in_comments(["leg = \"right\""].into_iter()),
            Some(Side::Right)
        );
        assert_eq!(leg_in_comments(["legacy"].into_iter()), None);
    }

    #[test]
    fn peaks_all_rejected_are_said_so_not_called_no_repetition_found() {
        // Two squats, each with hip flexion clamped at the estimator's limit.
        let rows: Vec<(f64, [f64; 7])> = (0..2400)
            .map(|i| {
                let t = i as f64 * 0.005;
                let b = |c: f64| (-((t - c) / 0.6).powi(2)).exp();
                let k = 70.0 * (b(4.0) + b(8.0));
                let hip = if k > 60.0 { 130.0 } else { 0.6 * k };
                (t, [0.0, 0.0, 0.3 * k, k, hip, 0.0, 0.0])
            })
            .collect();
        let r = analyse(
            &rows,
            &ReportMeta::for_side(Side::Right),
            &DetectParams::default(),
        )
        .unwrap();
        assert!(
            r.reps.is_empty() && r.detection.rejected.len() == 2,
            "{:?}",
            r.detection.rejected
        );
        let html = super::html::render(&r);
        assert!(
            html.contains("No repetition counted.</b> 2 peak(s)"),
            "banner"
        );
        assert!(!html.contains("No complete repetition found"));
    }
}
