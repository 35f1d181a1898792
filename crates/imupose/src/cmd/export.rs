//! `imupose export`: joint angles as an OpenSim `.mot`/`.sto` or as the contract CSV
//! (docs/export.md).

use std::path::PathBuf;

use anyhow::Result;

use imupose_formats::recording::read_angles_with;
use imupose_offline::export::{Format, Window, export};

/// Arguments of `imupose export`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Joint angles (CSV, docs/formats.md#angle-csv).
    pub angles: PathBuf,
    /// mot, sto (OpenSim, gait2392 coordinate names and signs) or csv
    /// (docs/formats.md#angle-csv).
    #[arg(long)]
    pub format: String,
    /// Output file.
    #[arg(long)]
    pub out: PathBuf,
    /// The squatting leg (right or left); else from --session, --recording or the file.
    #[arg(long)]
    pub leg: Option<String>,
    /// Session file (docs/formats.md#session-file) naming the leg.
    #[arg(long)]
    pub session: Option<PathBuf>,
    /// Raw recording whose header names the session and leg.
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// Keep rows from this time on, s.
    #[arg(long, allow_hyphen_values = true)]
    pub from: Option<f64>,
    /// Keep rows up to this time, s.
    #[arg(long, allow_hyphen_values = true)]
    pub to: Option<f64>,
    /// Shift times so that the first exported row is at 0 s.
    #[arg(long)]
    pub zero_time: bool,
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    let format = Format::parse(&args.format)?;
    let (angles, comments) = read_angles_with(&args.angles, true)?;
    let side = if format == Format::Csv {
        // the CSV keeps the contract's angles: no leg needed unless given
        args.leg
            .as_deref()
            .map(crate::cmd::report::parse_leg)
            .transpose()?
            .unwrap_or(imupose_model::kinematics::Side::Right)
    } else {
        crate::cmd::report::meta_from_args(
            args.recording.as_deref(),
            args.session.as_deref(),
            args.leg.as_deref(),
            &comments,
        )?
        .side
    };
    let name = args
        .angles
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "imupose".into());
    let p = args.angles.display();
    let e = export(
        &angles,
        side,
        format,
        Window {
            from_s: args.from,
            to_s: args.to,
            zero_time: args.zero_time,
        },
        &name,
        &args.out,
    )
    .map_err(|e| anyhow::anyhow!("{p}: {e:#}"))?;
    let drop = if e.dropped_nan > 0 {
        format!(" ({} rows with NaN angles left out)", e.dropped_nan)
    } else {
        String::new()
    };
    let leg = if format == Format::Csv {
        String::new()
    } else {
        format!(" ({} leg)", side.name())
    };
    println!("wrote {} rows{leg} to {}{drop}", e.rows, args.out.display());
    Ok(())
}
