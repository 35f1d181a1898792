//! `imupose evaluate --real DIR`: the estimator scored on a recorded trial with a reference
//! (docs/estimator.md, "Real trials").
//!
//! A trial directory holds, in the contract's formats (docs/formats.md):
//! - `recording.csv`: the raw recording;
//! - one or more session files `session.toml` / `session-NAME.toml` (placement variants:
//!   e.g. `session-known.toml` with measured orientations, `session-nominal.toml`), each
//!   scored on its own;
//! - `truth.csv` (or `reference.csv`): reference angles as an angle CSV, degrees, empty
//!   cells where an angle was not measured;
//! - optionally `phases.csv`: `phase,start_s,end_s` rows (e.g. `standing,1.0,10.7`),
//!   windows scored separately; more can be given on the command line.
//!
//! Per variant, per phase and per angle it reports the RMS error of every frame (what the
//! angle CSV holds) and of the frames the live stream would have sent as numbers (joint
//! valid), the share sent (a `null` is a miss), the share of frames in the model and
//! fresh, the repetitions the report would count (on the angle CSV, on the stream's view
//! and on the reference), and the lag of the knee-flexion estimate behind the reference
//! (the shift that minimises its RMS, ±100 ms, parabolic refinement).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use imupose_pipeline::RecipeOptions;
use imupose_pipeline::runner::run_offline;
use imupose_pipeline::types::{ANGLE_NAMES, FrameMode, JOINT_ANGLES, JointFrame};

use crate::report::detect::{DetectParams, detect};
pub use imupose_formats::phases::{Phase, read_phases};
use imupose_formats::recording::{AngleTable, Recording, read_angles_with};
use imupose_formats::session::Session;

/// A trial: its recording, reference, placement variants and phases.
#[derive(Debug)]
pub struct RealTrial {
    /// The directory it was read from.
    pub dir: PathBuf,
    /// The raw recording.
    pub recording: Recording,
    /// Reference angles (degrees; NaN where not measured).
    pub truth: AngleTable,
    /// Placement variants: (name, session), named by the file (`session-NAME.toml` →
    /// `NAME`, `session.toml` → `session`), in name order.
    pub sessions: Vec<(String, Session)>,
    /// Windows scored separately (`phases.csv`, then the command line's).
    pub phases: Vec<Phase>,
}

impl RealTrial {
    /// Reads the trial in `dir`, with `extra` phases after those of its `phases.csv`.
    pub fn load(dir: &Path, extra: &[Phase]) -> Result<RealTrial> {
        let recording = Recording::read_csv(&dir.join("recording.csv"))?;
        let truth_path = ["truth.csv", "reference.csv"]
            .iter()
            .map(|n| dir.join(n))
            .find(|p| p.is_file())
            .with_context(|| {
                format!(
                    "{}: no reference angles (truth.csv or reference.csv)",
                    dir.display()
                )
            })?;
        let (truth, _) = read_angles_with(&truth_path, true)?;
        if truth.len() < 2 {
            bail!("{}: fewer than two reference rows", truth_path.display());
        }
        let mut sessions = Vec::new();
        let entries =
            std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?;
        for e in entries {
            let path = e?.path();
            let Some(file) = path.file_name().and_then(|f| f.to_str()) else {
                continue;
            };
            let Some(stem) = file.strip_suffix(".toml") else {
                continue;
            };
            let name = if stem == "session" {
                "session".to_string()
            } else if let Some(n) = stem.strip_prefix("session-") {
                n.to_string()
            } else {
                continue;
            };
            sessions.push((name, Session::load(&path)?));
        }
        if sessions.is_empty() {
            bail!(
                "{}: no session file (session.toml or session-NAME.toml)",
                dir.display()
            );
        }
        sessions.sort_by(|a, b| a.0.cmp(&b.0));
        let mut phases = match dir.join("phases.csv") {
            p if p.is_file() => read_phases(&p)?,
            _ => Vec::new(),
        };
        phases.extend_from_slice(extra);
        Ok(RealTrial {
            dir: dir.to_path_buf(),
            recording,
            truth,
            sessions,
            phases,
        })
    }
}

/// One window's scores for one variant.
#[derive(Clone, Debug, PartialEq)]
pub struct PhaseScore {
    /// The window's name (`whole` for the whole trial after the skip).
    pub name: String,
    /// Its bounds, s.
    pub start_s: f64,
    /// See `start_s`.
    pub end_s: f64,
    /// Estimator frames in it.
    pub frames: usize,
    /// Share of them in the model with every joint fresh (0–1).
    pub in_model_fresh: f64,
    /// Share of them with every joint valid (sent as numbers on the stream; 0–1).
    pub valid: f64,
    /// Per angle: RMS error (deg) over every frame with a reference value (the angle CSV's
    /// view); `None` without reference.
    pub rms_all: [Option<f64>; 7],
    /// Per angle: RMS error (deg) over the frames the stream sent as numbers.
    pub rms_sent: [Option<f64>; 7],
    /// Per angle: share of the frames with a reference value that the stream sent (0–1;
    /// the rest were `null`: misses).
    pub sent: [Option<f64>; 7],
    /// Share of the frames in free mode (out of the model, the segments' own angles
    /// published instead; 0–1).
    pub free: f64,
    /// Per angle: RMS error (deg) of the free angles over the free-mode frames.
    pub rms_free: [Option<f64>; 7],
}

/// What the angle CSV holds for a frame: the chain's angles, or in free mode the free
/// angles (ankle `NaN`).
fn csv_angles(f: &JointFrame) -> [f64; 7] {
    match f.mode {
        FrameMode::Chain => f.angles_deg,
        FrameMode::Free => f.free_angles_deg,
    }
}

/// One placement variant's result.
#[derive(Clone, Debug, PartialEq)]
pub struct VariantScore {
    /// The variant's name (from its session file).
    pub name: String,
    /// The whole trial (after the skip), then each phase.
    pub phases: Vec<PhaseScore>,
    /// Repetitions the report counts on the angle CSV, on the stream's view (invalid
    /// joints as missing) and on the reference.
    pub reps: [usize; 3],
    /// Knee-flexion estimate behind the reference, ms (positive: later); `None` without
    /// enough overlap.
    pub knee_lag_ms: Option<f64>,
    /// Episodes out of the model and frames in them.
    pub episodes: (u64, u64),
    /// Per joint: frames not valid because inconsistent with the sensors' orientations.
    pub inconsistent_frames: [u64; 3],
    /// Per sensor: grid frames whose compass reading held its orientation's heading, and
    /// frames whose reading was refused (`PipelineStats::compass_used`, `compass_refused`;
    /// zeros without `--compass` or without compass columns).
    pub compass: [[u64; 3]; 2],
}

/// The reference at time `t` (s), linearly interpolated; NaN where a neighbour is NaN or
/// outside the table.
fn truth_at(truth: &AngleTable, t: f64) -> [f64; 7] {
    let i = truth.partition_point(|r| r.0 < t);
    if i < truth.len() && (truth[i].0 - t).abs() < 1e-6 {
        return truth[i].1;
    }
    if i == 0 || i >= truth.len() {
        return [f64::NAN; 7];
    }
    let (a, b) = (&truth[i - 1], &truth[i]);
    let w = (t - a.0) / (b.0 - a.0);
    std::array::from_fn(|k| a.1[k] + w * (b.1[k] - a.1[k]))
}

fn score_window(
    frames: &[JointFrame],
    truth: &AngleTable,
    name: &str,
    lo: f64,
    hi: f64,
) -> PhaseScore {
    let mut n = 0usize;
    let (mut fresh, mut valid) = (0usize, 0usize);
    let mut se_all = [0.0; 7];
    let mut n_all = [0usize; 7];
    let mut se_sent = [0.0; 7];
    let mut n_sent = [0usize; 7];
    let mut se_free = [0.0; 7];
    let mut n_free = [0usize; 7];
    let mut free = 0usize;
    for f in frames.iter().filter(|f| f.time_s >= lo && f.time_s <= hi) {
        n += 1;
        fresh += usize::from(f.in_model && f.joint_fresh == [true; 3]);
        valid += usize::from(f.joint_valid == [true; 3]);
        let is_free = f.mode == FrameMode::Free;
        free += usize::from(is_free);
        let r = truth_at(truth, f.time_s);
        let csv = csv_angles(f);
        for (j, range) in JOINT_ANGLES.iter().enumerate() {
            for i in range.clone() {
                if !r[i].is_finite() || !csv[i].is_finite() {
                    continue;
                }
                let e2 = (csv[i] - r[i]).powi(2);
                se_all[i] += e2;
                n_all[i] += 1;
                if f.joint_valid[j] {
                    se_sent[i] += e2;
                    n_sent[i] += 1;
                }
                if is_free {
                    se_free[i] += e2;
                    n_free[i] += 1;
                }
            }
        }
    }
    let rms = |se: f64, n: usize| (n > 0).then(|| (se / n as f64).sqrt());
    let share = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    PhaseScore {
        name: name.to_string(),
        start_s: lo,
        end_s: hi,
        frames: n,
        in_model_fresh: share(fresh, n),
        valid: share(valid, n),
        rms_all: std::array::from_fn(|i| rms(se_all[i], n_all[i])),
        rms_sent: std::array::from_fn(|i| rms(se_sent[i], n_sent[i])),
        sent: std::array::from_fn(|i| (n_all[i] > 0).then(|| share(n_sent[i], n_all[i]))),
        free: share(free, n),
        rms_free: std::array::from_fn(|i| rms(se_free[i], n_free[i])),
    }
}

/// The knee-flexion lag of `frames` behind `truth`, ms: the shift (5-ms steps within
/// ±100 ms, then a parabola through the best three) that minimises the RMS difference
/// over the frames whose knee is valid; `None` if the knee moves less than 10° there or
/// for less than 2 s faster than 10 °/s.
fn knee_lag_ms(frames: &[JointFrame], truth: &AngleTable) -> Option<f64> {
    const K: usize = 3;
    // Frames the stream sends the knee for; the knee must move there (10° of range).
    let sent = || frames.iter().filter(|f| f.joint_valid[1]);
    let (lo, hi) = sent()
        .map(|f| truth_at(truth, f.time_s)[K])
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    // (NaN-safe: no finite reference leaves the fold at ±∞, a difference of -∞ or NaN)
    if (hi - lo).partial_cmp(&10.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    // ... and for 2 s faster than 10 °/s: a lag is a shift of motion, and a tenth of a
    // second of heel rise at a walk's start does not measure it.
    let moving = sent()
        .filter(|f| {
            let (a, b) = (
                truth_at(truth, f.time_s - 0.005)[K],
                truth_at(truth, f.time_s + 0.005)[K],
            );
            ((b - a) / 0.01).abs() > 10.0
        })
        .count();
    if moving < 400 {
        return None;
    }
    let cost = |shift: f64| -> Option<f64> {
        let (mut se, mut n) = (0.0, 0usize);
        for f in sent() {
            let r = truth_at(truth, f.time_s - shift)[K];
            if r.is_finite() && f.angles_deg[K].is_finite() {
                se += (f.angles_deg[K] - r).powi(2);
                n += 1;
            }
        }
        (n > 200).then(|| se / n as f64)
    };
    let shifts: Vec<f64> = (-20..=20).map(|k| k as f64 * 0.005).collect();
    let costs: Vec<Option<f64>> = shifts.iter().map(|&s| cost(s)).collect();
    let (best, _) = costs
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.map(|c| (i, c)))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    if best == 0 || best == shifts.len() - 1 {
        return Some(shifts[best] * 1e3);
    }
    let (a, b, c) = (costs[best - 1]?, costs[best]?, costs[best + 1]?);
    let denom = a - 2.0 * b + c;
    let off = if denom > 0.0 {
        0.5 * (a - c) / denom
    } else {
        0.0
    };
    Some((shifts[best] + off.clamp(-1.0, 1.0) * 0.005) * 1e3)
}

/// Repetitions the report's detection finds in `rows`: it reads knee flexion (a missing
/// one is a gap); the other angles are left out (a column the reference does not measure
/// would otherwise make every row missing).
fn count_reps(rows: &[(f64, [f64; 7])]) -> usize {
    let knee: Vec<(f64, [f64; 7])> = rows
        .iter()
        .map(|&(t, a)| {
            let mut k = [0.0; 7];
            k[3] = a[3];
            (t, k)
        })
        .collect();
    detect(&knee, &DetectParams::default()).map_or(0, |d| d.reps.len())
}

/// Scores every variant of `trial` with `options`, skipping the first `skip_s` seconds in
/// the whole-trial window.
pub fn evaluate(
    trial: &RealTrial,
    options: &RecipeOptions,
    skip_s: f64,
) -> Result<Vec<VariantScore>> {
    let t0 = trial.truth.first().map_or(0.0, |r| r.0) + skip_s;
    let t1 = trial.truth.last().map_or(0.0, |r| r.0);
    let mut out = Vec::new();
    for (name, session) in &trial.sessions {
        let recipe = crate::replay::recipe(session, None, options);
        let mut frames = Vec::new();
        let runner = run_offline(&recipe, &trial.recording.samples, |f| frames.push(*f));
        let stats = runner.pipeline().stats;
        let mut phases = vec![score_window(&frames, &trial.truth, "whole", t0, t1)];
        for p in &trial.phases {
            phases.push(score_window(
                &frames,
                &trial.truth,
                &p.name,
                p.start_s,
                p.end_s,
            ));
        }
        let csv_rows: Vec<(f64, [f64; 7])> = frames
            .iter()
            .filter(|f| f.mode == FrameMode::Chain)
            .map(|f| (f.time_s, f.angles_deg))
            .collect();
        let stream_rows: Vec<(f64, [f64; 7])> = frames
            .iter()
            .map(|f| {
                let mut a = f.angles_deg;
                for (j, range) in JOINT_ANGLES.iter().enumerate() {
                    if !f.joint_valid[j] {
                        for i in range.clone() {
                            a[i] = f64::NAN;
                        }
                    }
                }
                (f.time_s, a)
            })
            .collect();
        out.push(VariantScore {
            name: name.clone(),
            phases,
            reps: [
                count_reps(&csv_rows),
                count_reps(&stream_rows),
                count_reps(&trial.truth),
            ],
            knee_lag_ms: knee_lag_ms(&frames, &trial.truth),
            episodes: (stats.model_episodes, stats.out_of_model_frames),
            inconsistent_frames: stats.inconsistent_frames,
            compass: [stats.compass_used, stats.compass_refused],
        });
    }
    Ok(out)
}

fn cell(x: Option<f64>) -> String {
    x.map_or_else(|| "-".to_string(), |v| format!("{v:.2}"))
}

/// The scores as text tables: per variant, one row per angle and columns per window
/// (RMS of every frame / RMS of the frames sent, and the share sent).
pub fn render(trial: &RealTrial, scores: &[VariantScore]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "real trial {} ({} samples, reference {:.1}-{:.1} s)",
        trial.dir.display(),
        trial.recording.samples.len(),
        trial.truth.first().map_or(0.0, |r| r.0),
        trial.truth.last().map_or(0.0, |r| r.0)
    );
    for v in scores {
        let _ = writeln!(
            s,
            "\n== {}: {} episode(s) out of the model ({} frames); inconsistent frames ankle/knee/hip {:?}; reps counted csv/stream/reference {}/{}/{}; knee lag {} ms",
            v.name,
            v.episodes.0,
            v.episodes.1,
            v.inconsistent_frames,
            v.reps[0],
            v.reps[1],
            v.reps[2],
            v.knee_lag_ms
                .map_or_else(|| "-".to_string(), |x| format!("{x:.1}"))
        );
        if v.compass != [[0; 3]; 2] {
            let _ = writeln!(
                s,
                "compass frames used / refused, tibia thigh back: {:?} / {:?}",
                v.compass[0], v.compass[1]
            );
        }
        let _ = write!(s, "{:<26}", "window");
        for p in &v.phases {
            let _ = write!(
                s,
                " {:>22}",
                format!("{} {:.1}-{:.1}", p.name, p.start_s, p.end_s)
            );
        }
        let _ = writeln!(s);
        let _ = write!(s, "{:<26}", "in model+fresh / valid %");
        for p in &v.phases {
            let _ = write!(
                s,
                " {:>22}",
                format!("{:.1} / {:.1}", 100.0 * p.in_model_fresh, 100.0 * p.valid)
            );
        }
        let _ = writeln!(s);
        let _ = write!(s, "{:<26}", "free mode % / knee RMS");
        for p in &v.phases {
            let _ = write!(
                s,
                " {:>22}",
                format!("{:.1} / {}", 100.0 * p.free, cell(p.rms_free[3]))
            );
        }
        let _ = writeln!(s);
        for (i, name) in ANGLE_NAMES.iter().enumerate() {
            let _ = write!(s, "{name:<26}");
            for p in &v.phases {
                let sent =
                    p.sent[i].map_or_else(|| "-".to_string(), |x| format!("{:.0}%", 100.0 * x));
                let _ = write!(
                    s,
                    " {:>22}",
                    format!("{} / {} ({sent})", cell(p.rms_all[i]), cell(p.rms_sent[i]))
                );
            }
            let _ = writeln!(s);
        }
    }
    let _ = writeln!(
        s,
        "\ncells: RMS error of every frame of the angle CSV (free rows: the free angles) / of the frames the stream sends as numbers in `angles`, deg (share sent; nulls are misses); free mode: share of frames, RMS of their free knee flexion"
    );
    s
}

/// The scores as JSON (for tools and `.ci/run`).
pub fn to_json(scores: &[VariantScore]) -> serde_json::Value {
    use serde_json::json;
    let arr = |x: &[Option<f64>; 7]| -> serde_json::Value {
        ANGLE_NAMES
            .iter()
            .zip(x)
            .map(|(n, v)| ((*n).to_string(), json!(v)))
            .collect::<serde_json::Map<_, _>>()
            .into()
    };
    json!(
        scores
            .iter()
            .map(|v| json!({
                "variant": v.name,
                "episodes_out_of_model": v.episodes.0,
                "frames_out_of_model": v.episodes.1,
                "inconsistent_frames": v.inconsistent_frames,
                "compass_used": v.compass[0],
                "compass_refused": v.compass[1],
                "reps": {"csv": v.reps[0], "stream": v.reps[1], "reference": v.reps[2]},
                "knee_lag_ms": v.knee_lag_ms,
                "phases": v.phases.iter().map(|p| json!({
                    "phase": p.name, "start_s": p.start_s, "end_s": p.end_s, "frames": p.frames,
                    "in_model_fresh": p.in_model_fresh, "valid": p.valid,
                    "rms_all_deg": arr(&p.rms_all), "rms_sent_deg": arr(&p.rms_sent),
                    "sent": arr(&p.sent),
                    "free": p.free, "rms_free_deg": arr(&p.rms_free),
                })).collect::<Vec<_>>(),
            }))
            .collect::<Vec<_>>()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_parse_and_refuse() {
        let p = Phase::parse("walking=10.72:21.93").unwrap();
        assert_eq!(
            p,
            Phase {
                name: "walking".into(),
                start_s: 10.72,
                end_s: 21.93
            }
        );
        for bad in ["walking", "w=1", "w=a:2", "w=3:2", "=1:2", "w=1:nan"] {
            assert!(Phase::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn truth_interpolates_and_keeps_missing_cells_missing() {
        let t: AngleTable = vec![
            (0.0, [0.0, f64::NAN, 1.0, 2.0, 3.0, 4.0, 5.0]),
            (0.01, [1.0, f64::NAN, 3.0, 2.0, 3.0, 4.0, 5.0]),
        ];
        let r = truth_at(&t, 0.005);
        assert!((r[0] - 0.5).abs() < 1e-12 && (r[2] - 2.0).abs() < 1e-12);
        assert!(r[1].is_nan());
        assert!(truth_at(&t, 0.02)[0].is_nan());
        assert_eq!(truth_at(&t, 0.01)[0], 1.0);
    }
}
