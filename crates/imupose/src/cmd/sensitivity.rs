//! `imupose sensitivity`: one-at-a-time ±5 % sensitivity of the joint-angle errors to the
//! 24 model parameters (\[K\] §2.3, algorithm.md §7) over sessions with reference angles.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use imupose_model::filters::Tuning;
use imupose_pipeline::types::ANGLE_NAMES;

use imupose_offline::analysis::data::{PlacementSource, load_dir};
use imupose_offline::analysis::progress::Progress;
use imupose_offline::analysis::sensitivity::{
    N_PARAMS, PARAMETERS, SessionSensitivity, TiltTreatment, csv, joint_means, markdown,
    mean_over_sessions, ranking, session_sensitivity, svg,
};

/// Arguments of `imupose sensitivity`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Session directories (recording.csv, truth.csv, session-true.toml as the nominal
    /// parameters, optional calibration.csv).
    pub dirs: Vec<PathBuf>,
    /// Output directory: sensitivity.csv, sensitivity.md, sensitivity.svg.
    #[arg(long)]
    pub out: PathBuf,
    /// Filter tuning file (default: the built-in tuning).
    #[arg(long)]
    pub tuning: Option<PathBuf>,
    /// Align every sensor's tilt fully with gravity at the first quiet standing, taking
    /// it as neutral (what the pipeline does for orientations from the calibration
    /// protocol or the nominal table); by default the explicit orientations' tilt is
    /// weighed against the standing posture, as `replay` does.
    #[arg(long, conflicts_with = "as_given")]
    pub align_tilt: bool,
    /// Use the explicit orientations exactly as given: no tilt alignment at all.
    #[arg(long)]
    pub as_given: bool,
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    if args.dirs.is_empty() {
        anyhow::bail!("sensitivity: no session directories given");
    }
    let tuning = match &args.tuning {
        Some(p) => imupose_formats::tuning::load_tuning(p)?,
        None => Tuning::default(),
    };
    let tilt = if args.align_tilt {
        TiltTreatment::Full
    } else if args.as_given {
        TiltTreatment::Off
    } else {
        TiltTreatment::Replay
    };
    let start = Instant::now();
    let all_params: Vec<usize> = (0..N_PARAMS).collect();
    let mut results: Vec<SessionSensitivity> = Vec::new();
    let mut bar = Progress::new("sensitivity", args.dirs.len());
    let mut sides = Vec::new();
    for (k, dir) in args.dirs.iter().enumerate() {
        bar.update(k, &dir.display().to_string());
        let t = Instant::now();
        let data = load_dir(dir, PlacementSource::True)?;
        sides.push(data.session.side.name());
        let r = session_sensitivity(&data, tuning, &all_params, tilt)?;
        bar.update(k + 1, "");
        bar.message(&format!(
            "{}: nominal RMS {} deg; 49 runs in {:.2} s",
            dir.display(),
            r.nominal_rms
                .iter()
                .map(|v| format!("{v:.2}"))
                .collect::<Vec<_>>()
                .join(" "),
            t.elapsed().as_secs_f64()
        ));
        results.push(r);
    }
    bar.finish();
    let (mean, delta) = mean_over_sessions(&results);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create output directory", args.out.display()))?;
    let nominal: Vec<f64> = (0..7)
        .map(|a| results.iter().map(|r| r.nominal_rms[a]).sum::<f64>() / results.len() as f64)
        .collect();
    let header = format!(
        "{} session(s) ({}): {}.{}\n\nNominal (true-parameter) RMS error per angle, mean over the sessions, degrees: {}.",
        results.len(),
        sides.join(", "),
        args.dirs
            .iter()
            .map(|d| format!("`{}`", d.display()))
            .collect::<Vec<_>>()
            .join(", "),
        match tilt {
            TiltTreatment::Full =>
                " Tilt aligned fully with gravity at quiet standing (`--align-tilt`).",
            TiltTreatment::Off => " Orientations used as given, no tilt alignment (`--as-given`).",
            TiltTreatment::Replay =>
                " Explicit orientations' tilt weighed against the standing posture, as `replay` does.",
        },
        ANGLE_NAMES
            .iter()
            .zip(&nominal)
            .map(|(n, v)| format!("{n} {v:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let write = |name: &str, text: String| -> Result<()> {
        let p = args.out.join(name);
        std::fs::write(&p, text).with_context(|| format!("{}: cannot write", p.display()))
    };
    write("sensitivity.csv", csv(&mean))?;
    write("sensitivity.md", markdown(&mean, &delta, &header))?;
    write(
        "sensitivity.svg",
        svg(
            &mean,
            &format!(
                "imupose sensitivity, {} session(s), {}",
                results.len(),
                match tilt {
                    TiltTreatment::Replay => "tilt weighed as replay does",
                    TiltTreatment::Full => "tilt aligned fully (--align-tilt)",
                    TiltTreatment::Off => "orientations as given (--as-given)",
                }
            ),
        ),
    )?;
    println!(
        "{} session(s), {} runs in {:.2} s; wrote {}/sensitivity.{{csv,md,svg}}",
        results.len(),
        results.len() * 49,
        start.elapsed().as_secs_f64(),
        args.out.display()
    );
    println!("most sensitive (overall mean %, ankle / knee / hip):");
    for (p, v) in ranking(&mean).into_iter().take(8) {
        let j = joint_means(&mean[p]);
        println!(
            "  {:<22} {v:7.1}   {:7.1} {:7.1} {:7.1}",
            PARAMETERS[p], j[0], j[1], j[2]
        );
    }
    Ok(())
}
