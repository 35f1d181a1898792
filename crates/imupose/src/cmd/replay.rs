//! `imupose replay`: the estimation pipeline over a recording (docs/formats.md).

use std::io::Write;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use imupose_model::filters::{STANDARD_GRAVITY, Tuning, at_accel_bias_bound};
use imupose_pipeline::RecipeOptions;
use imupose_pipeline::runner::{KneePrePass, Runner, drive, drive_end};
use imupose_pipeline::types::{ANGLE_NAMES, JointFrame};

use imupose_formats::recording::{
    AngleWriter, Recording, read_angles, read_angles_with, rms_errors,
};
use imupose_formats::session::Session;

/// Arguments of `imupose replay`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Raw recording (CSV, docs/formats.md#raw-recording-csv).
    pub recording: PathBuf,
    /// Session file (docs/formats.md#session-file).
    #[arg(long)]
    pub session: PathBuf,
    /// Calibration-protocol recording: sensor orientations for sensors the session does not place.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Joint-angle CSV to write (docs/formats.md#angle-csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Pace the replay at recording speed.
    #[arg(long)]
    pub realtime: bool,
    /// Also publish the live stream on this address (e.g. 127.0.0.1:7600); at full speed the
    /// replay waits for the stream to take each frame (none is dropped).
    #[arg(long)]
    pub serve: Option<String>,
    /// Filter noise parameters (a file written by `imupose tune`).
    #[arg(long)]
    pub tuning: Option<PathBuf>,
    /// Identify the knee's functional axis from the squats (to set the nominal tibia and
    /// thigh headings, and as the model's knee hinge when the session gives none). Off by
    /// default: on knees that are not hinges it costs accuracy (docs/estimator.md, ablation).
    #[arg(long)]
    pub knee_axis: bool,
    /// Do not identify the knee axis (the default; kept for compatibility).
    #[arg(long)]
    pub no_knee_axis: bool,
    /// Keep the ideal medio-lateral knee hinge (by default the knee hinges about the axis
    /// identified from the squats when the session gives none; see docs/estimator.md).
    #[arg(long)]
    pub ideal_knee: bool,
    /// Refine the nominal knee headings online, exactly as the daemon does (after about two
    /// and seven squats), instead of the default pre-pass over the whole recording.
    #[arg(long)]
    pub online_knee: bool,
    /// Do not align the tilt provisionally on the first still half second (the frames until
    /// the first quiet standing then keep the placement as given).
    #[arg(long)]
    pub no_early_tilt: bool,
    /// Align the tilt of orientations the session gives explicitly fully at the first
    /// quiet standing, taking the standing as neutral (the previous default), instead of
    /// weighing it against the standing posture (docs/estimator.md).
    #[arg(long)]
    pub full_tilt_explicit: bool,
    /// Estimate a nominal thigh mount's heading about the thigh's long axis online (off by
    /// default: on the simulator family it absorbs the tibia's heading and costs the hip,
    /// docs/estimator.md).
    #[arg(long)]
    pub thigh_heading: bool,
    /// Reference angles (CSV like the output) to print RMS errors against.
    #[arg(long)]
    pub truth: Option<PathBuf>,
}

impl Args {
    /// The recipe options these flags ask for.
    pub fn options(&self, tuning: imupose_model::filters::Tuning) -> RecipeOptions {
        RecipeOptions {
            tuning,
            knee_axis: self.knee_axis && !self.no_knee_axis,
            ideal_knee: self.ideal_knee,
            online_knee: self.online_knee,
            early_tilt: !self.no_early_tilt,
            weigh_explicit_tilt: !self.full_tilt_explicit,
            thigh_heading: self.thigh_heading,
            ..RecipeOptions::default()
        }
    }
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    // SIGINT/SIGTERM end the replay as they end `imupose run`: no new frames, the `--out`
    // CSV holds every frame streamed and is flushed, clients get `bye`, exit 0. Installed
    // first, so that a signal during the loading and the knee pre-pass is honoured too.
    let stop = imupose_threespace::emulator::pty::stop_on_signals()
        .context("installing SIGINT/SIGTERM handlers")?;
    let session = Session::load(&args.session)?;
    let recording = Recording::read_csv(&args.recording)?;
    if recording.truncated_tail {
        eprintln!(
            "imupose: warning: {}: skipped a truncated last line",
            args.recording.display()
        );
    }
    let calibration = match &args.calibration {
        Some(p) => Some((Recording::read_csv(p)?, p.clone())),
        None => None,
    };
    let tuning = match &args.tuning {
        Some(p) => imupose_formats::tuning::load_tuning(p)?,
        None => imupose_model::filters::Tuning::default(),
    };
    let cal = match &calibration {
        Some((rec, path)) => Some(imupose_offline::replay::run_calibration(
            &session, rec, path,
        )?),
        None => None,
    };
    let recipe = imupose_offline::replay::recipe(&session, cal.as_ref(), &args.options(tuning));
    let mut runner = Runner::offline(&recipe, &recording.samples);
    match runner.prepass() {
        KneePrePass::Identified(r) => println!(
            "knee axis from the squats: tibia heading {:+.1} deg, thigh {:+.1} deg, axis {} ({} gyro pairs, residual {:.3} rad/s)",
            r.heading_deg[0],
            r.heading_deg[1],
            r.knee_axis
                .map(|a| format!("[{:.3}, {:.3}, {:.3}]", a[0], a[1], a[2]))
                .unwrap_or_else(|| "kept".into()),
            r.samples,
            r.rms_residual
        ),
        KneePrePass::NotIdentifiable => println!(
            "knee axis: not identifiable from this recording (no quiet standing or too little knee motion); model kept"
        ),
        KneePrePass::NotRun => {}
    }
    let mut server = match &args.serve {
        Some(addr) => Some(imupose_daemon::live::FrameServer::bind(
            addr,
            &session,
            args.realtime,
        )?),
        None => None,
    };
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let mut writer = AngleWriter::new(std::io::BufWriter::new(file))?;
    let mut stats = Summary::default();
    let start = Instant::now();
    let t0 = recording.samples.first().map(|s| s.time_s).unwrap_or(0.0);
    let mut write_err: Option<std::io::Error> = None;
    let mut emit = |f: &JointFrame, server: &mut Option<imupose_daemon::live::FrameServer>| {
        if write_err.is_none()
            && let Err(e) = writer.write(f)
        {
            write_err = Some(e);
        }
        stats.add(&f.angles_deg);
        if let Some(s) = server.as_mut() {
            s.publish(f);
        }
    };
    let stopped = |stop: &std::sync::atomic::AtomicBool| stop.load(Ordering::Relaxed);
    let mut go = |f: &JointFrame| {
        emit(f, &mut server);
        if stopped(stop) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    if args.realtime {
        'samples: for s in &recording.samples {
            if stopped(stop) {
                break;
            }
            let due = Duration::from_secs_f64((s.time_s - t0).max(0.0));
            // Sleep in slices of at most 20 ms so that a signal is acted on promptly.
            while let Some(wait) = due.checked_sub(start.elapsed()) {
                if stopped(stop) {
                    break 'samples;
                }
                std::thread::sleep(wait.min(Duration::from_millis(20)));
            }
            if drive(&mut runner, std::slice::from_ref(s), |_| {}, &mut go).is_break() {
                break;
            }
        }
    } else {
        let _ = drive(&mut runner, &recording.samples, |_| {}, &mut go);
    }
    let interrupted = stopped(stop);
    if interrupted {
        eprintln!("imupose: signal received: stopping the replay");
    } else {
        let _ = drive_end(&mut runner, &mut go);
    }
    let elapsed = start.elapsed();
    if let Some(e) = write_err {
        return Err(e).with_context(|| format!("{}: write failed", args.out.display()));
    }
    writer
        .finish()
        .with_context(|| format!("{}: write failed", args.out.display()))?
        .flush()
        .with_context(|| format!("{}: write failed", args.out.display()))?;
    // Clients get `bye` once every frame is written out.
    drop(server);
    if interrupted {
        println!(
            "interrupted: wrote the {} frames estimated so far ({:.1} s of the recording)",
            stats.n,
            stats.n as f64 / 200.0
        );
    }
    println!(
        "wrote {} frames (200 Hz, {:.1} s) to {} in {:.3} s",
        stats.n,
        stats.n as f64 / 200.0,
        args.out.display(),
        elapsed.as_secs_f64()
    );
    let rms = match &args.truth {
        Some(p) => {
            let est = read_angles_with(&args.out, true)?.0;
            let reference = read_angles(p)?;
            Some(rms_errors(&est, &reference, 0.5)?.0)
        }
        None => None,
    };
    println!(
        "{:<24} {:>9} {:>9} {:>9}{}",
        "angle (deg)",
        "min",
        "mean",
        "max",
        if rms.is_some() { "  rms err" } else { "" }
    );
    for i in 0..7 {
        let r = rms.map(|r| format!(" {:>8.2}", r[i])).unwrap_or_default();
        println!(
            "{:<24} {:>9.2} {:>9.2} {:>9.2}{r}",
            ANGLE_NAMES[i],
            stats.min[i],
            stats.sum[i] / stats.n.max(1) as f64,
            stats.max[i]
        );
    }
    if let Some(r) = rms {
        println!("mean rms error {:.2} deg", r.iter().sum::<f64>() / 7.0);
    }
    let ps = runner.pipeline().stats;
    let rs = runner.pipeline().resample_stats();
    println!(
        "stale grid points per sensor {:?}, gated updates per filter {:?}",
        rs.stale, ps.rejected
    );
    if ps.model_episodes > 0 {
        println!(
            "motion the model does not describe (the foot off the ground): {} episode(s), \
             {:.2} s of frames not fresh, {} ended by a restart at a quiet standing",
            ps.model_episodes,
            ps.out_of_model_frames as f64 * imupose_pipeline::resample::GRID_DT,
            ps.model_recoveries
        );
    }
    println!(
        "largest innovation mean in the model {:.4} (an episode starts above {})",
        runner.pipeline().model_nis_peak(),
        imupose_pipeline::estimator::MODEL_NIS_MAX
    );
    print!(
        "{}",
        accel_bias_lines(&runner.pipeline().accel_bias(), runner.pipeline().tuning())
    );
    Ok(())
}

/// The summary's accelerometer-bias lines: the filters' final estimates per sensor (mg,
/// sensor axes) and, for an estimate at its bound ([`Tuning::accel_bias_bound`]: 5 prior standard
/// deviations), a warning: a bias that large is a fault of the sensor or of its mounting,
/// not a bias. Nothing when the estimate is off.
pub fn accel_bias_lines(bias: &[[f64; 3]; 3], tuning: &Tuning) -> String {
    use std::fmt::Write as _;
    let Some(limit) = tuning.accel_bias_bound() else {
        return String::new();
    };
    let mg = STANDARD_GRAVITY * 1e-3;
    let mut out = String::from("accelerometer bias estimates (mg, sensor axes):");
    for (name, b) in ["tibia", "thigh", "back"].iter().zip(bias) {
        write!(
            out,
            " {name} [{:.1}, {:.1}, {:.1}]",
            b[0] / mg,
            b[1] / mg,
            b[2] / mg
        )
        .unwrap();
    }
    out.push('\n');
    for (name, b) in ["tibia", "thigh", "back"].iter().zip(bias) {
        if at_accel_bias_bound(b, limit) {
            writeln!(
                out,
                "warning: the {name} accelerometer's bias estimate is at its bound ({:.0} mg): \
                 check the sensor and its strap",
                limit / mg
            )
            .unwrap();
        }
    }
    out
}

struct Summary {
    n: u64,
    min: [f64; 7],
    max: [f64; 7],
    sum: [f64; 7],
}

impl Default for Summary {
    fn default() -> Self {
        Summary {
            n: 0,
            min: [f64::INFINITY; 7],
            max: [f64::NEG_INFINITY; 7],
            sum: [0.0; 7],
        }
    }
}

impl Summary {
    fn add(&mut self, a: &[f64; 7]) {
        self.n += 1;
        for (i, &v) in a.iter().enumerate() {
            self.min[i] = self.min[i].min(v);
            self.max[i] = self.max[i].max(v);
            self.sum[i] += v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use imupose_model::filters::ACCEL_BIAS_LIMIT_SD;

    #[test]
    fn the_bias_lines_list_every_sensor_and_warn_at_the_bound() {
        let t = Tuning::default();
        let mg = STANDARD_GRAVITY * 1e-3;
        let ok = accel_bias_lines(&[[0.1, -0.05, 0.0], [0.0; 3], [0.02, 0.0, -0.1]], &t);
        assert_eq!(
            ok,
            format!(
                "accelerometer bias estimates (mg, sensor axes): tibia [{:.1}, {:.1}, 0.0] \
                 thigh [0.0, 0.0, 0.0] back [{:.1}, 0.0, {:.1}]\n",
                0.1 / mg,
                -0.05 / mg,
                0.02 / mg,
                -0.1 / mg
            )
        );
        let limit = ACCEL_BIAS_LIMIT_SD * t.accel_bias_sd;
        let bad = accel_bias_lines(&[[0.0; 3], [0.0, -limit, 0.0], [0.0; 3]], &t);
        let warnings: Vec<&str> = bad.lines().filter(|l| l.starts_with("warning:")).collect();
        assert_eq!(warnings.len(), 1, "{bad}");
        assert!(
            warnings[0].contains("thigh") && warnings[0].contains("100 mg"),
            "{bad}"
        );
        let off = Tuning {
            accel_bias_sd: 0.0,
            ..Tuning::default()
        };
        assert_eq!(accel_bias_lines(&[[0.0; 3]; 3], &off), "");
    }
}
