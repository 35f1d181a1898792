//! `imupose compare`: RMS error per angle between a joint-angle CSV and reference angles.

use std::path::PathBuf;

use anyhow::Result;
use imupose_pipeline::types::ANGLE_NAMES;

use imupose_formats::recording::{read_angles, read_angles_with, rms_errors};

/// Arguments of `imupose compare`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Estimated angles (CSV, docs/formats.md#angle-csv).
    pub angles: PathBuf,
    /// Reference angles, same format.
    pub reference: PathBuf,
    /// Seconds at the start to leave out (filter convergence).
    #[arg(long, default_value_t = 0.5)]
    pub skip: f64,
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    let est = read_angles_with(&args.angles, true)?.0;
    let reference = read_angles(&args.reference)?;
    let (rms, n) = rms_errors(&est, &reference, args.skip)?;
    for i in 0..7 {
        println!("{:<24} {:>7.3}", ANGLE_NAMES[i], rms[i]);
    }
    println!(
        "{:<24} {:>7.3}   ({n} rows)",
        "mean",
        rms.iter().sum::<f64>() / 7.0
    );
    Ok(())
}
