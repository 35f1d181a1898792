//! `imupose evaluate`: accuracy on fresh simulated sessions, per angle, for the three ways
//! of placing the sensors (true placement given, calibration protocol, nominal placement).
//! By default the sessions are drawn from the simulator family (`SimConfig::family`, a knee
//! with coupled secondary rotations, docs/simulator.md) on seeds held out from development
//! (5000 on; odd seeds left leg).

use anyhow::{Result, bail};
use imupose_model::filters::{KneeModel, Tuning};
use imupose_pipeline::types::ANGLE_NAMES;

use imupose_offline::evaluate::{
    EvalOptions, errors_off, evaluate_dump, misplacement_off, sensors_named, standing_off,
};

/// Arguments of `imupose evaluate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// First seed (5000 on are held out from development; 1000–1099 were used for it).
    #[arg(long, default_value_t = 5000)]
    pub first_seed: u64,
    /// Number of sessions (seeds first_seed..first_seed+n; odd seeds use the left leg).
    #[arg(long, default_value_t = 20)]
    pub sessions: u64,
    /// Filter tuning file.
    #[arg(long)]
    pub tuning: Option<std::path::PathBuf>,
    /// Soft-tissue artefact on all three sensors, degrees at 90° knee flexion (default: the
    /// family's per-subject draw; 0 with --hinge-sim).
    #[arg(long)]
    pub soft_tissue_deg: Option<f64>,
    /// Simulate the previous family instead: ideal hinge knee (or the --knee-axis-* flags),
    /// height 1.72 m, no soft-tissue artefact.
    #[arg(long)]
    pub hinge_sim: bool,
    /// Sensor errors: default (algorithm.md §9.3) or none (diagnosis).
    #[arg(long, default_value = "default")]
    pub noise: String,
    /// Ablation: the knee filter estimates flexion only (a hinge), not the secondary
    /// rotations.
    #[arg(long)]
    pub hinge_filter: bool,
    /// Knee filter prior: tibial internal rotation at 90° flexion, degrees (the start of
    /// the online fit, or fixed with --fixed-knee-ir-gain).
    #[arg(long, allow_hyphen_values = true)]
    pub knee_ir_gain_deg: Option<f64>,
    /// Knee filter prior: standard deviation of the secondary rotations around the
    /// coupling curve, degrees.
    #[arg(long)]
    pub knee2_prior_deg: Option<f64>,
    /// Knee filter prior: time constant, s.
    #[arg(long)]
    pub knee2_prior_tau_s: Option<f64>,
    /// Virtual yaw sensor noise while standing still (stance gate open), rad per step.
    #[arg(long)]
    pub sigma_yaw: Option<f64>,
    /// Ablation: do not align the tilt of orientations given explicitly (true placement)
    /// at the first quiet standing (the previous default).
    #[arg(long)]
    pub no_tilt_explicit: bool,
    /// Ablation: align explicit orientations' tilt fully at the standing, taking it as
    /// neutral (the previous default), instead of weighing their tilt against the
    /// standing posture.
    #[arg(long)]
    pub full_tilt_explicit: bool,
    /// Knee filter: process-noise density of the secondary rotations, rad/s^2.5.
    #[arg(long)]
    pub sigma_jerk_knee2: Option<f64>,
    /// Ablation: do not remove gyro biases measured during still windows.
    #[arg(long)]
    pub no_bias: bool,
    /// Ablation: take each gyro bias from the latest still window alone (1.5 s), not over
    /// the whole run of still windows (the previous default).
    #[arg(long)]
    pub bias_window_only: bool,
    /// Diagnosis: postural sway, RMS of the ankle-flexion sway in degrees (default: the
    /// family's per-subject draw U(0.1°, 0.4°); 0 with --hinge-sim); 0 switches it off.
    #[arg(long)]
    pub postural_sway_deg: Option<f64>,
    /// Ablation: do not align the tilt of nominal or calibrated sensors at quiet standing.
    #[arg(long)]
    pub no_tilt: bool,
    /// Ablation: identify the knee axis from the squats to set the nominal tibia and thigh
    /// headings (`imupose replay --knee-axis`; off by default).
    #[arg(long)]
    pub knee_axis: bool,
    /// Ablation: also make the identified axis the knee hinge in the calibration and
    /// nominal modes (with --knee-axis; `imupose replay --knee-axis` without --ideal-knee).
    #[arg(long)]
    pub identified_hinge: bool,
    /// Nominal mode as the daemon runs it: knee-axis headings identified online after ~15 s
    /// of squatting instead of by the replay pre-pass over the whole recording.
    #[arg(long)]
    pub online_knee: bool,
    /// Simulate an oblique knee: axis tilt in the frontal plane, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub knee_axis_tilt_deg: f64,
    /// Simulate an oblique knee: axis turn in the transverse plane, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub knee_axis_turn_deg: f64,
    /// Diagnosis: switch sensor error sources off, comma-separated (gyro-noise,
    /// accel-noise, gyro-bias, accel-bias, gyro-walk, accel-walk, scale, cross-axis).
    #[arg(long, value_delimiter = ',')]
    pub errors_off: Vec<String>,
    /// Diagnosis: standard deviation of the standing posture away from neutral, degrees per
    /// angle (default: the simulator's 1°).
    #[arg(long)]
    pub standing_offset_deg: Option<f64>,
    /// Diagnosis: angles whose standing posture is switched off (they stand at 0; every
    /// other draw is kept), comma-separated contract names, e.g.
    /// `ankle_internal_rotation,hip_internal_rotation`.
    #[arg(long, value_delimiter = ',')]
    pub standing_off: Vec<String>,
    /// Diagnosis: family knees without the tibial rotation at full extension (the
    /// coupling's offset; every other draw is kept).
    #[arg(long)]
    pub no_knee_ir_offset: bool,
    /// Also print, per angle and mode, how much of the error is constant over a session
    /// (mean over sessions of |mean error|) and how much varies (mean of the error's
    /// standard deviation about it), degrees.
    #[arg(long)]
    pub split_offsets: bool,
    /// Diagnosis: family subjects with a hinge knee (no coupled secondary rotation).
    #[arg(long)]
    pub no_knee_coupling: bool,
    /// Diagnosis: family subjects with the ideal medio-lateral flexion axis.
    #[arg(long)]
    pub straight_knee_axis: bool,
    /// Diagnosis: sensors exactly at their nominal placement.
    #[arg(long)]
    pub no_misplacement: bool,
    /// Diagnosis: switch single misplacement components off, comma-separated
    /// (`<sensor>-<angle>` with sensor tibia, thigh, back and angle roll, pitch, yaw, or
    /// `position`); the other components keep their random draws.
    #[arg(long, value_delimiter = ',')]
    pub misplacement_off: Vec<String>,
    /// Virtual yaw sensor noise while moving (stance gate closed), rad per step.
    #[arg(long)]
    pub sigma_yaw_moving: Option<f64>,
    /// Virtual yaw sensor noise while moving upright (knee near its standing flexion),
    /// rad per step (`inf`: the moving value).
    #[arg(long)]
    pub sigma_yaw_upright: Option<f64>,
    /// Stance gate: gyro norm threshold, deg/s.
    #[arg(long)]
    pub still_gyro_deg_s: Option<f64>,
    /// Stance gate: knee (hip gate) and ankle (ankle gate) flexion within this of
    /// standing, degrees.
    #[arg(long)]
    pub still_flexion_deg: Option<f64>,
    /// Stance gate: consecutive 200 Hz steps.
    #[arg(long)]
    pub still_steps: Option<u32>,
    /// Ankle internal rotation → standing value while the tibia's stance gate is open, σ
    /// per step, rad (`inf`: off).
    #[arg(long)]
    pub sigma_ankle_yaw_still: Option<f64>,
    /// Diagnosis: write each session's estimate (true placement) and truth to this
    /// directory (`est-<seed>.csv`, `truth-<seed>.csv`, degrees).
    #[arg(long)]
    pub dump: Option<std::path::PathBuf>,
    /// Also print the information floor per angle: what the sensors' exact orientations
    /// say of the joints, with no estimator, when the soft tissue is all that separates
    /// them from the bones; then also without the standing headings (ankle and hip
    /// internal rotation, which no sensor sees at rest); then with the standing posture
    /// taken as neutral, as the calibration protocol takes it (docs/estimator.md, "The
    /// information floor").
    #[arg(long)]
    pub floor: bool,
    /// Ablation: keep the knee coupling gain fixed at --knee-ir-gain-deg (default 0)
    /// instead of learning it online from the squats.
    #[arg(long)]
    pub fixed_knee_ir_gain: bool,
    /// Print each session's mean RMS, hip and ankle internal rotation and knee flexion per
    /// mode; with --knee-axis also the nominal tibia heading the identified axis applied
    /// beside the one the true placement needed.
    #[arg(long)]
    pub per_session: bool,
    /// Ablation: no provisional tilt alignment on the first still half second; the
    /// frames until the first quiet standing (1.5 s) keep the placement as given.
    #[arg(long)]
    pub no_early_tilt: bool,
    /// Nominal mode: estimate the thigh mount's heading about the thigh's long axis online
    /// (off by default).
    #[arg(long)]
    pub thigh_heading: bool,
    /// Diagnosis: score from this many seconds after the session's start (default 0.5).
    #[arg(long, default_value_t = 0.5)]
    pub score_from_s: f64,
    /// Diagnosis: sensors whose constant accelerometer bias is switched off (drawn, then
    /// zeroed; every other draw kept), comma-separated: tibia, thigh, back.
    #[arg(long, value_delimiter = ',')]
    pub accel_bias_off: Vec<String>,
    /// Filters: prior standard deviation of the accelerometer biases they estimate, mg per
    /// axis (default 20, algorithm.md §9.3; 0: ablation, no bias estimate).
    #[arg(long)]
    pub accel_bias_mg: Option<f64>,
    /// Filters: rate density of the accelerometer bias random walk, mg/√s (default 0.1).
    #[arg(long)]
    pub accel_bias_walk_mg: Option<f64>,
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    let mut tuning = match &args.tuning {
        Some(p) => imupose_formats::tuning::load_tuning(p)?,
        None => Tuning::default(),
    };
    if args.hinge_filter {
        tuning.knee_model = KneeModel::Hinge;
    }
    if let Some(v) = args.knee_ir_gain_deg {
        tuning.knee_ir_gain = v.to_radians();
    }
    if let Some(v) = args.knee2_prior_deg {
        tuning.knee2_prior_sigma = [v.to_radians(); 2];
    }
    if let Some(v) = args.knee2_prior_tau_s {
        tuning.knee2_prior_tau = v;
    }
    if let Some(v) = args.sigma_yaw {
        tuning.sigma_yaw = v;
    }
    if args.fixed_knee_ir_gain {
        tuning.learn_knee_ir_gain = false;
    }
    if let Some(v) = args.sigma_yaw_moving {
        tuning.sigma_yaw_moving = v;
    }
    if let Some(v) = args.sigma_yaw_upright {
        tuning.sigma_yaw_upright = v;
    }
    if let Some(v) = args.still_gyro_deg_s {
        tuning.still_gyro = v.to_radians();
    }
    if let Some(v) = args.still_flexion_deg {
        tuning.still_flexion = v.to_radians();
    }
    if let Some(v) = args.still_steps {
        tuning.still_steps = v;
    }
    if let Some(v) = args.sigma_ankle_yaw_still {
        tuning.sigma_ankle_yaw_still = v;
    }
    if let Some(v) = args.sigma_jerk_knee2 {
        tuning.sigma_jerk_knee2 = v;
    }
    let mg = imupose_model::filters::STANDARD_GRAVITY * 1e-3;
    if let Some(v) = args.accel_bias_mg {
        if !(v.is_finite() && v >= 0.0) {
            bail!("--accel-bias-mg {v}: expected a finite value ≥ 0");
        }
        tuning.accel_bias_sd = v * mg;
    }
    if let Some(v) = args.accel_bias_walk_mg {
        if !(v.is_finite() && v >= 0.0) {
            bail!("--accel-bias-walk-mg {v}: expected a finite value ≥ 0");
        }
        tuning.accel_bias_walk = v * mg;
    }
    let ablation = EvalOptions {
        no_bias: args.no_bias,
        bias_window_only: args.bias_window_only,
        postural_sway: match args.postural_sway_deg {
            Some(d) if !(0.0..=5.0).contains(&d) => {
                bail!("--postural-sway-deg {d}: expected 0 to 5 degrees")
            }
            d => d.map(f64::to_radians),
        },
        no_tilt: args.no_tilt,
        no_knee_axis: !args.knee_axis,
        knee_axis: args.identified_hinge,
        online_knee: args.online_knee,
        hinge_sim: args.hinge_sim,
        no_tilt_explicit: args.no_tilt_explicit,
        full_tilt_explicit: args.full_tilt_explicit,
        ideal_sensors: match args.noise.as_str() {
            "default" => false,
            "none" => true,
            o => bail!("--noise {o:?}: expected default or none"),
        },
        soft_tissue: args.soft_tissue_deg.map(f64::to_radians),
        errors: if args.errors_off.is_empty() {
            None
        } else {
            Some(errors_off(
                imupose_sim::SensorErrors::default(),
                &args.errors_off,
            )?)
        },
        standing_offset: args.standing_offset_deg.map(f64::to_radians),
        standing_off: standing_off(&args.standing_off)?,
        accel_bias_off: sensors_named(&args.accel_bias_off, "--accel-bias-off")?,
        no_knee_ir_offset: args.no_knee_ir_offset,
        split_offsets: args.split_offsets,
        no_knee_coupling: args.no_knee_coupling,
        straight_knee_axis: args.straight_knee_axis,
        no_misplacement: args.no_misplacement,
        misplacement: if args.misplacement_off.is_empty() {
            None
        } else {
            Some(misplacement_off(
                imupose_sim::Misplacement::realistic(),
                &args.misplacement_off,
            )?)
        },
        per_session: args.per_session,
        no_early_tilt: args.no_early_tilt,
        thigh_heading: args.thigh_heading,
        score_from_s: Some(args.score_from_s),
        floor: args.floor,
        sim_knee_axis: [
            args.knee_axis_tilt_deg.to_radians(),
            args.knee_axis_turn_deg.to_radians(),
        ],
    };
    if let Some(d) = &args.dump {
        std::fs::create_dir_all(d)?;
    }
    let res = evaluate_dump(
        args.first_seed..args.first_seed + args.sessions,
        tuning,
        ablation,
        args.dump.as_deref(),
    )?;
    println!(
        "mean RMS error (deg) over {} simulated sessions ({}), seeds {}..{}",
        args.sessions,
        if args.hinge_sim {
            "hinge-knee simulator"
        } else {
            "simulator family"
        },
        args.first_seed,
        args.first_seed + args.sessions - 1
    );
    println!(
        "{:<24} {:>10} {:>12} {:>10}",
        "angle", "true", "calibration", "nominal"
    );
    for i in 0..7 {
        println!(
            "{:<24} {:>10.2} {:>12.2} {:>10.2}",
            ANGLE_NAMES[i], res[0][i], res[1][i], res[2][i]
        );
    }
    let mean = |m: usize| res[m].iter().sum::<f64>() / 7.0;
    let max = |m: usize| res[m].iter().cloned().fold(0.0, f64::max);
    println!(
        "{:<24} {:>10.2} {:>12.2} {:>10.2}",
        "mean",
        mean(0),
        mean(1),
        mean(2)
    );
    println!(
        "{:<24} {:>10.2} {:>12.2} {:>10.2}",
        "worst angle",
        max(0),
        max(1),
        max(2)
    );
    Ok(())
}
