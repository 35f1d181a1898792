//! Session directories with reference angles, as `imupose simulate` writes them
//! (`recording.csv`, `truth.csv`, `session.toml`, `session-true.toml`, optional
//! `calibration.csv`), and the error of an estimate against the reference.

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow, bail};
use imupose_model::calibration::SensorCalibration;
use std::ops::ControlFlow;

use imupose_pipeline::runner::{Runner, drive, drive_end};
use imupose_pipeline::types::{ImuSample, JointFrame};
use imupose_pipeline::{Recipe, RecipeOptions};

use crate::replay::run_calibration;
use imupose_formats::recording::{AngleTable, Recording, read_angles};
use imupose_formats::session::Session;

/// Estimates earlier than this after the first reference row are not scored, s
/// (the filters start before the first quiet standing is found; as `imupose evaluate`).
pub const SKIP_S: f64 = 0.5;

/// Which placement the estimator is given (`--placement`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlacementSource {
    /// `session-true.toml`: the true measures and sensor placements.
    True,
    /// `session.toml` plus the calibration protocol on `calibration.csv` when the
    /// directory has one, else `session.toml` alone: what a clinic would have.
    Calibration,
    /// `session.toml` alone: anthropometric tables and the nominal placement.
    Nominal,
}

/// One session directory, loaded.
#[derive(Clone, Debug)]
pub struct SessionData {
    /// The directory.
    pub dir: PathBuf,
    /// The session file used (see [`PlacementSource`]).
    pub session: Session,
    /// The calibration protocol's result, if it was run.
    pub calibration: Option<[SensorCalibration; 3]>,
    /// The raw recording.
    pub samples: Vec<ImuSample>,
    /// Reference angles, degrees.
    pub truth: AngleTable,
}

fn need(dir: &Path, name: &str, what: &str) -> Result<PathBuf> {
    let p = dir.join(name);
    if !p.is_file() {
        bail!("{}: no {name} ({what})", dir.display());
    }
    Ok(p)
}

impl SessionData {
    /// The recipe `imupose replay` would run on this session with `options` (by default
    /// with its knee pre-pass).
    pub fn recipe(&self, options: &RecipeOptions) -> Recipe {
        crate::replay::recipe(&self.session, self.calibration.as_ref(), options)
    }
}

/// Loads one session directory for `placement`. Errors are one line naming the
/// directory or file at fault.
pub fn load_dir(dir: &Path, placement: PlacementSource) -> Result<SessionData> {
    if !dir.is_dir() {
        bail!("{}: not a session directory", dir.display());
    }
    let rec_path = need(dir, "recording.csv", "the raw recording")?;
    let truth_path = need(
        dir,
        "truth.csv",
        "reference angles; sensitivity and tune need sessions with reference angles",
    )?;
    let session_name = match placement {
        PlacementSource::True => "session-true.toml",
        _ => "session.toml",
    };
    let session_path = need(dir, session_name, "the session file")?;
    let session = Session::load(&session_path)?;
    let rec = Recording::read_csv(&rec_path)?;
    if rec.samples.is_empty() {
        bail!("{}: no samples", rec_path.display());
    }
    let truth = read_angles(&truth_path)?;
    let cal_path = dir.join("calibration.csv");
    let calibration = if placement != PlacementSource::Nominal && cal_path.is_file() {
        let c = Recording::read_csv(&cal_path)?;
        Some(run_calibration(&session, &c, &cal_path)?)
    } else {
        None
    };
    let (t0, t1) = (
        rec.samples[0].time_s,
        rec.samples[rec.samples.len() - 1].time_s,
    );
    let (r0, r1) = (truth[0].0, truth[truth.len() - 1].0);
    if r1 < t0 || r0 > t1 {
        bail!(
            "{}: truth.csv ({r0:.3}–{r1:.3} s) and recording.csv ({t0:.3}–{t1:.3} s) do not overlap in time",
            dir.display()
        );
    }
    Ok(SessionData {
        dir: dir.to_path_buf(),
        session,
        calibration,
        samples: rec.samples,
        truth,
    })
}

/// Loads every directory; an empty list is an error.
pub fn load_dirs(
    dirs: &[PathBuf],
    placement: PlacementSource,
    what: &str,
) -> Result<Vec<SessionData>> {
    if dirs.is_empty() {
        bail!("{what}: no session directories given");
    }
    dirs.iter().map(|d| load_dir(d, placement)).collect()
}

/// Squared-error sums of a run against the reference, matched by time as
/// [`imupose_formats::recording::rms_errors`] does.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorSums {
    /// Per angle, sum of squared differences, deg².
    pub sse: [f64; 7],
    /// Matched rows.
    pub n: usize,
}

impl ErrorSums {
    /// RMS per angle, degrees, over `n` rows (`n` = `self.n` for a complete run).
    pub fn rms(&self, n: usize) -> [f64; 7] {
        self.sse.map(|s| (s / n.max(1) as f64).sqrt())
    }
}

/// Runs `recipe` (its knee pre-pass included, when it has one) over the session's
/// recording and accumulates the error against the reference. Every `check_every` frames,
/// `abort(&sums)` may stop the run (returns `None`).
pub fn run_scored(
    recipe: &Recipe,
    data: &SessionData,
    check_every: usize,
    mut abort: impl FnMut(&ErrorSums) -> bool,
) -> Option<ErrorSums> {
    let truth = &data.truth;
    let t0 = truth[0].0;
    let mut j = 0usize;
    let mut sums = ErrorSums::default();
    let mut frames = 0usize;
    let mut runner = Runner::offline(recipe, &data.samples);
    let mut take = |f: &JointFrame| {
        let t = f.time_s;
        frames += 1;
        if t >= t0 + SKIP_S {
            while j < truth.len() && truth[j].0 < t - 5e-4 {
                j += 1;
            }
            if j < truth.len() && (truth[j].0 - t).abs() <= 5e-4 {
                for (i, s) in sums.sse.iter_mut().enumerate() {
                    *s += (f.angles_deg[i] - truth[j].1[i]).powi(2);
                }
                sums.n += 1;
            }
        }
        if check_every > 0 && frames.is_multiple_of(check_every) && abort(&sums) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    if drive(&mut runner, &data.samples, |_| {}, &mut take).is_break()
        || drive_end(&mut runner, &mut take).is_break()
    {
        return None;
    }
    Some(sums)
}

/// RMS error per angle (degrees) of `recipe` on the session, with the checks that the
/// estimate and the reference overlap.
pub fn rms(recipe: &Recipe, data: &SessionData) -> Result<[f64; 7]> {
    let sums = run_scored(recipe, data, 0, |_| false)
        .ok_or_else(|| anyhow!("{}: run aborted", data.dir.display()))?;
    check_overlap(&sums, data)?;
    Ok(sums.rms(sums.n))
}

/// Errors if fewer than half of the reference rows (after [`SKIP_S`]) within the
/// recording's time span were matched by an estimate.
pub fn check_overlap(sums: &ErrorSums, data: &SessionData) -> Result<()> {
    let (t0, t1) = (
        data.samples[0].time_s,
        data.samples[data.samples.len() - 1].time_s,
    );
    let r0 = data.truth[0].0 + SKIP_S;
    let expected = data
        .truth
        .iter()
        .filter(|r| r.0 >= r0 && r.0 >= t0 && r.0 <= t1)
        .count();
    if sums.n == 0 || sums.n * 2 < expected {
        bail!(
            "{}: only {} estimated rows match truth.csv in time ({} expected): truth and recording do not overlap",
            data.dir.display(),
            sums.n,
            expected
        );
    }
    Ok(())
}
