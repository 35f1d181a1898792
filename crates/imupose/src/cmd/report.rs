//! `imupose report`: repetitions and clinical measures of a single-leg-squat session
//! (reps.csv, curves.csv, report.html; docs/report.md).

use std::path::PathBuf;

use anyhow::{Result, bail};
use imupose_model::kinematics::Side;

use imupose_formats::recording::read_angle_file;
use imupose_formats::session::Session;
use imupose_offline::report::{ReportMeta, leg_in_comments, write_report_with};
use imupose_pipeline::types::FrameMode;

/// Arguments of `imupose report`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Joint angles (CSV, docs/formats.md#angle-csv); rows with NaN angles are allowed.
    pub angles: PathBuf,
    /// The raw recording the angles came from: its header gives the session (subject,
    /// leg), date and session id.
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// A session file (docs/formats.md#session-file) for the subject and leg, if the
    /// recording has none.
    #[arg(long)]
    pub session: Option<PathBuf>,
    /// The squatting leg (right or left); overrides the recording and session.
    #[arg(long)]
    pub leg: Option<String>,
    /// Output directory (created if needed).
    #[arg(long)]
    pub out: PathBuf,
}

/// Parses a `--leg` value.
pub fn parse_leg(s: &str) -> Result<Side> {
    match s {
        "right" => Ok(Side::Right),
        "left" => Ok(Side::Left),
        o => bail!("--leg {o:?}: expected right or left"),
    }
}

/// The report metadata from the flags, in order of precedence: `--session`, then
/// `--recording`'s header, then comments of the angle file; `--leg` overrides the leg.
pub fn meta_from_args(
    recording: Option<&std::path::Path>,
    session: Option<&std::path::Path>,
    leg: Option<&str>,
    angle_comments: &[String],
) -> Result<ReportMeta> {
    let leg = leg.map(parse_leg).transpose()?;
    let from_rec = match recording {
        Some(p) => ReportMeta::from_recording(p)?,
        None => None,
    };
    let mut meta = match (session, from_rec) {
        (Some(s), rec) => {
            let mut m = ReportMeta::from_session(&Session::load(s)?);
            if let Some(r) = rec {
                m.date = r.date;
                m.session_id = r.session_id;
                m.sources.extend(r.sources);
            } else if let Some(p) = recording {
                m.sources.push(p.display().to_string());
            }
            m
        }
        (None, Some(m)) => m,
        (None, None) => {
            let side = leg
                .or_else(|| leg_in_comments(angle_comments.iter().map(String::as_str)))
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "the squatting leg is not known: give --leg right|left, --session FILE or --recording REC.csv"
                    )
                })?;
            let mut m = ReportMeta::for_side(side);
            if let Some(p) = recording {
                m.sources.push(p.display().to_string());
            }
            m
        }
    };
    if let Some(side) = leg {
        meta.side = side;
    }
    // what the recording did not say, the angle file's comments may
    meta.fill_from_comments(angle_comments.iter().map(String::as_str));
    Ok(meta)
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    let file = read_angle_file(&args.angles, true)?;
    let comments = file.comments;
    // Free-mode rows (out of the fixed-foot model: walking, stepping) are no repetition's:
    // the report sees them as missing.
    let mut angles = file.rows;
    for (row, mode) in angles.iter_mut().zip(&file.modes) {
        if *mode == FrameMode::Free {
            row.1 = [f64::NAN; 7];
        }
    }
    let mut meta = meta_from_args(
        args.recording.as_deref(),
        args.session.as_deref(),
        args.leg.as_deref(),
        &comments,
    )?;
    meta.sources.insert(0, args.angles.display().to_string());
    if meta.session_id.is_none() {
        // nothing names the session: the angle file's name does (`S2-….angles.csv`)
        meta.session_id = args
            .angles
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned());
    }
    let p = args.angles.display();
    let w =
        write_report_with(&angles, &meta, &args.out).map_err(|e| anyhow::anyhow!("{p}: {e:#}"))?;
    if w.reps == 0 {
        println!("no complete repetition found (see the report for the knee-flexion range)");
    }
    println!(
        "{} repetition(s) counted, {} peak(s) not counted; wrote {}",
        w.reps,
        w.rejected,
        w.files
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
