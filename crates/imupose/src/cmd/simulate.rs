//! `imupose simulate`: write a simulated single-leg-squat session.

use std::path::PathBuf;

use anyhow::{Result, bail};
use imupose_model::anthropometrics::Sex;
use imupose_model::kinematics::Side;
use imupose_sim::{Misplacement, SensorErrors, SimConfig, SimSession};

/// Arguments of `imupose simulate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output directory (recording.csv, calibration.csv, truth.csv, session.toml, session-true.toml).
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Squatting leg: right or left.
    #[arg(long, default_value = "right")]
    pub leg: String,
    /// Subject height, m.
    #[arg(long, default_value_t = 1.72)]
    pub height: f64,
    /// Subject sex: female or male.
    #[arg(long, default_value = "female")]
    pub sex: String,
    /// Sensor misplacement: realistic (tibia roll ±10°, thigh yaw ±10°, back roll ±5°, others ±4°, ±1.5 cm) or none.
    #[arg(long, default_value = "realistic")]
    pub misplacement: String,
    /// Sensor errors: default (noise gyro 0.02 °/s/√Hz, accel 225 µg/√Hz; biases N(0, 0.5 °/s),
    /// N(0, 20 mg); docs/simulator.md) or none.
    #[arg(long, default_value = "default")]
    pub noise: String,
    /// Soft-tissue artefact: extra sensor rotation at 90° knee flexion, degrees.
    #[arg(long, default_value_t = 0.0)]
    pub soft_tissue_deg: f64,
    /// Number of squats.
    #[arg(long, default_value_t = 5)]
    pub squats: usize,
    /// Knee flexion axis obliquity: tilt in the frontal plane, degrees (0 = ideal hinge).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub knee_axis_tilt_deg: f64,
    /// Knee flexion axis obliquity: turn in the transverse plane, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub knee_axis_turn_deg: f64,
    /// Fraction of samples dropped.
    #[arg(long, default_value_t = 0.01)]
    pub drop_rate: f64,
    /// Draw the subject from the simulator family (docs/simulator.md: height, sex, a knee
    /// with coupled secondary rotations and an oblique axis, soft-tissue artefact);
    /// replaces --height, --sex, --soft-tissue-deg and the knee-axis flags.
    #[arg(long)]
    pub family: bool,
    /// After the squats, this many seconds of walking and turning (motion the leg model
    /// does not describe: docs/simulator.md, "Walking"), then 3 s of quiet standing; the
    /// truth covers the squats only.
    #[arg(long, default_value_t = 0.0)]
    pub walk_s: f64,
}

/// Builds the simulator configuration from the arguments.
pub fn config(a: &Args) -> Result<SimConfig> {
    let side = match a.leg.as_str() {
        "right" => Side::Right,
        "left" => Side::Left,
        o => bail!("--leg {o:?}: expected right or left"),
    };
    let sex = match a.sex.as_str() {
        "female" => Sex::Female,
        "male" => Sex::Male,
        o => bail!("--sex {o:?}: expected female or male"),
    };
    let misplacement = match a.misplacement.as_str() {
        "realistic" => Misplacement::realistic(),
        "none" => Misplacement::NONE,
        o => bail!("--misplacement {o:?}: expected realistic or none"),
    };
    let errors = match a.noise.as_str() {
        "default" => SensorErrors::default(),
        "none" => SensorErrors::IDEAL,
        o => bail!("--noise {o:?}: expected default or none"),
    };
    if !(0.5..=2.6).contains(&a.height) {
        bail!("--height {} is out of range (0.5 to 2.6 m)", a.height);
    }
    if a.knee_axis_tilt_deg.abs() > 30.0 || a.knee_axis_turn_deg.abs() > 30.0 {
        bail!("--knee-axis-tilt-deg and --knee-axis-turn-deg must be within ±30°");
    }
    if !(0.0..0.5).contains(&a.drop_rate)
        || a.squats == 0
        || a.squats > 1000
        || !(0.0..=20.0).contains(&a.soft_tissue_deg)
    {
        bail!(
            "--drop-rate must be in [0, 0.5), --squats in 1..=1000, --soft-tissue-deg in [0, 20]"
        );
    }
    if !(0.0..=600.0).contains(&a.walk_s) {
        bail!("--walk-s {} is out of range (0 to 600 s)", a.walk_s);
    }
    if a.family {
        return Ok(SimConfig {
            misplacement,
            errors,
            squats: a.squats,
            drop_rate: a.drop_rate,
            ..SimConfig::family(a.seed, side)
        });
    }
    Ok(SimConfig {
        seed: a.seed,
        side,
        height: a.height,
        sex,
        misplacement,
        errors,
        soft_tissue: [a.soft_tissue_deg.to_radians(); 3],
        squats: a.squats,
        drop_rate: a.drop_rate,
        knee_axis_tilt: a.knee_axis_tilt_deg.to_radians(),
        knee_axis_turn: a.knee_axis_turn_deg.to_radians(),
        ..SimConfig::default()
    })
}

/// `--walk-s`: the turn's peak rate, rad/s (90 °/s), and the quiet standing after it, s.
const WALK_TURN_RAD_S: f64 = 1.57;
const WALK_STAND_S: f64 = 3.0;

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    let cfg = config(&args)?;
    let mut s = SimSession::generate(&cfg);
    if args.walk_s > 0.0 {
        let (samples, t_walk, t_stand) = s.with_walk(args.walk_s, WALK_TURN_RAD_S, WALK_STAND_S);
        s.recording = samples;
        println!(
            "walking and turning from {t_walk:.2} s, quiet standing from {t_stand:.2} s to {:.2} s",
            t_stand + WALK_STAND_S
        );
    }
    imupose_offline::simulate::write_session_dir(&s, &args.out)?;
    println!(
        "simulated {} s of {} squats ({} leg, seed {}) into {}",
        s.truth.last().map(|t| t.0).unwrap_or(0.0).round(),
        cfg.squats,
        cfg.side.name(),
        cfg.seed,
        args.out.display()
    );
    Ok(())
}
