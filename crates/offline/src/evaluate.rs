//! `imupose evaluate`: accuracy on fresh simulated sessions, per angle, for the three ways
//! of placing the sensors (true placement given, calibration protocol, nominal placement).
//! By default the sessions are drawn from the simulator family (`SimConfig::family`, a knee
//! with coupled secondary rotations, docs/simulator.md) on seeds held out from development
//! (5000 on; odd seeds left leg).

use anyhow::{Result, bail};
use imupose_model::filters::{KneeModel, Tuning};
use imupose_model::kinematics::Side;
use imupose_pipeline::types::ANGLE_NAMES;
use imupose_sim::{SimConfig, SimSession};

use crate::replay::{pipeline_config, run_calibration};
use imupose_formats::recording::{AngleTable, rms_errors};
use imupose_formats::session::Session;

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
    /// Sensor errors: default (those of `imupose simulate --noise default`, docs/simulator.md)
    /// or none (diagnosis).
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
    /// axis (default 20, the σ of the simulated sensors' bias; 0: ablation, no bias estimate).
    #[arg(long)]
    pub accel_bias_mg: Option<f64>,
    /// Filters: rate density of the accelerometer bias random walk, mg/√s (default 0.1).
    #[arg(long)]
    pub accel_bias_walk_mg: Option<f64>,
    /// Score a recorded trial instead of simulated sessions: a directory with
    /// `recording.csv`, `truth.csv` (reference angles, empty cells allowed), one or more
    /// `session*.toml` placement variants and optionally `phases.csv`
    /// (docs/estimator.md, "Real trials").
    #[arg(long)]
    pub real: Option<std::path::PathBuf>,
    /// With --real: a window scored separately, NAME=START:END in seconds (repeatable).
    #[arg(long)]
    pub phase: Vec<String>,
    /// With --real: the whole-trial window starts this many seconds after the reference's.
    #[arg(long, default_value_t = 1.0)]
    pub real_skip_s: f64,
    /// With --real or --whole-sessions: also write the scores as JSON to this file.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    /// What decides that the motion left the model: fixed-foot (default), innovation (the
    /// previous detector) or off (ablation).
    #[arg(long, default_value = "fixed-foot")]
    pub detector: String,
    /// Ablation: no consistency check of the published angles against each sensor's own
    /// orientation.
    #[arg(long)]
    pub no_consistency: bool,
    /// Ablation: let the stance-gated heading aids pull a turn the sensors measured back to
    /// the standing's heading (the behaviour before 2026-12-24).
    #[arg(long)]
    pub no_keep_turns: bool,
    /// The mount check's threshold: a tibia or thigh sensor moved on its segment when the
    /// two sensors' relative orientation outside the knee's flexion changed by more than
    /// this between two standings, degrees (`inf`: never; docs/estimator.md, "Slips and
    /// re-straps")
    #[arg(long, default_value_t = imupose_pipeline::estimator::MOUNT_MOVE_DEG)]
    pub mount_move_deg: f64,
    /// Ablation: leave a mount the check found moved as it was (no refit from the knee
    /// over the next squats; docs/estimator.md, "The refit").
    #[arg(long)]
    pub no_refit_mounts: bool,
    /// Score the out-of-model detector on simulated plan sessions instead (squats slow to
    /// fast, sit-to-stands, sitting, lunges, step-downs, walking, stepping, jumps, hops, a
    /// stumble), per activity: share in the model and valid, RMS of the valid frames,
    /// detection delay after each foot-off. Seeds from --first-seed, --sessions of them.
    #[arg(long)]
    pub activities: bool,
    /// With --activities or --whole-sessions: the realistic bodies (`SimConfig::realistic`:
    /// soft tissue moving with hip and knee, tremor, wobble, impacts) instead of the family.
    #[arg(long)]
    pub realistic: bool,
    /// With --activities or --whole-sessions: the placement, known or nominal.
    #[arg(long, default_value = "known")]
    pub placement: String,
    /// Score whole simulated clinic sessions instead: a first quiet standing, sets of
    /// single-leg squats, rests with trunk turns, weight shifts, a relaxed knee, steps,
    /// walking away and back, sitting, sensor slips and re-straps; per phase and angle, per
    /// squat set against the first, while turned, in free mode, and whether each slip or
    /// re-strap was flagged. Seeds from --first-seed, --sessions of them, --minutes long.
    #[arg(long)]
    pub whole_sessions: bool,
    /// With --whole-sessions: minutes per session (3 to 30).
    #[arg(long, default_value_t = 5.0)]
    pub minutes: f64,
    /// With --whole-sessions: the sensors' gyro bias random walk, degrees per second per
    /// square-root second (default: the family's 0.005).
    #[arg(long)]
    pub gyro_bias_walk_deg: Option<f64>,
    /// With --whole-sessions, diagnosis: the same sessions without their sensor slips and
    /// re-straps (every other draw kept).
    #[arg(long)]
    pub no_slips: bool,
    /// With --whole-sessions: the sensors stream their compass in a simulated room:
    /// exact (diagnosis: the Earth's field, exact compasses), homogeneous (the Earth's
    /// field alone), table (a treatment table's steel frame beside
    /// the patient) or treadmill (steel under the feet); docs/simulator.md, "The compass".
    #[arg(long)]
    pub room: Option<String>,
    /// Use the sensors' compass where the recording or the room has it (each sensor's own
    /// orientation held at the field's heading where the field's norm and dip agree with
    /// the first standing's; docs/estimator.md, "The compass").
    #[arg(long)]
    pub compass: bool,
    /// With --whole-sessions: bursts of lost samples, windows per minute (a wireless
    /// link's drop-outs, 0.1–0.8 s each, all three sensors at once: one radio;
    /// docs/simulator.md, "Drop-outs"); 0: none.
    #[arg(long, default_value_t = 0.0)]
    pub dropouts_per_min: f64,
}

/// What a run on plan sessions (`--activities`, `--whole-sessions`) was: seeds, bodies,
/// placement, detector and the ablations that apply to it.
fn plan_run(args: &Args) -> String {
    format!(
        "seeds {}..{}, {} bodies, {} placement, detector {}{}{}{}",
        args.first_seed,
        args.first_seed + args.sessions,
        if args.realistic {
            "realistic"
        } else {
            "family"
        },
        args.placement,
        args.detector,
        if args.no_consistency {
            ", no consistency check"
        } else {
            ""
        },
        if args.no_keep_turns {
            ", turns not kept"
        } else {
            ""
        },
        match (&args.room, args.compass) {
            (Some(r), true) => format!(", compass in a {r} room, used"),
            (Some(r), false) => format!(", compass in a {r} room, not used"),
            (None, _) => String::new(),
        }
    )
}

/// Parses `--detector`.
pub fn detector_named(name: &str) -> Result<imupose_pipeline::estimator::Detector> {
    use imupose_pipeline::estimator::Detector;
    Ok(match name {
        "fixed-foot" => Detector::FixedFoot,
        "innovation" => Detector::Innovation,
        "off" => Detector::Off,
        o => bail!("--detector {o:?}: expected fixed-foot, innovation or off"),
    })
}

/// The recipe options of `--real` and `--activities`: the defaults with the flags that
/// apply to one recipe (detector, consistency check, bias, early tilt, thigh heading).
fn recipe_options(args: &Args, tuning: Tuning) -> Result<imupose_pipeline::RecipeOptions> {
    Ok(imupose_pipeline::RecipeOptions {
        tuning,
        early_tilt: !args.no_early_tilt,
        thigh_heading: args.thigh_heading,
        detector: detector_named(&args.detector)?,
        consistency: !args.no_consistency,
        keep_turns: !args.no_keep_turns,
        compass: args.compass,
        mount_move_deg: args.mount_move_deg,
        refit_mounts: !args.no_refit_mounts,
        remove_bias: !args.no_bias,
        bias_over_run: !args.bias_window_only,
        ..imupose_pipeline::RecipeOptions::default()
    })
}

/// `--real`: scores the trial in `dir` and prints (and with `--json` writes) the tables.
fn run_real(args: &Args, dir: &std::path::Path, tuning: Tuning) -> Result<()> {
    use crate::analysis::real;
    let phases = args
        .phase
        .iter()
        .map(|p| real::Phase::parse(p))
        .collect::<Result<Vec<_>>>()?;
    let trial = real::RealTrial::load(dir, &phases)?;
    let scores = real::evaluate(&trial, &recipe_options(args, tuning)?, args.real_skip_s)?;
    print!("{}", real::render(&trial, &scores));
    if let Some(p) = &args.json {
        let text = serde_json::to_string_pretty(&real::to_json(&scores))?;
        std::fs::write(p, text + "\n")
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", p.display()))?;
    }
    Ok(())
}

/// The placement of `--placement`.
fn placement_mode(name: &str) -> Result<crate::analysis::activities::Mode> {
    use crate::analysis::activities::Mode;
    Ok(match name {
        "known" => Mode::Known,
        "nominal" => Mode::Nominal,
        o => bail!("--placement {o:?}: expected known or nominal"),
    })
}

/// `--whole-sessions`: scores whole simulated clinic sessions and prints (and with `--json`
/// writes) the tables.
fn run_sessions(args: &Args, tuning: Tuning) -> Result<()> {
    use crate::analysis::sessions;
    if !(3.0..=30.0).contains(&args.minutes) {
        bail!("--minutes {}: expected 3 to 30", args.minutes);
    }
    let walk = match args.gyro_bias_walk_deg {
        Some(d) if !(d.is_finite() && (0.0..=1.0).contains(&d)) => {
            bail!("--gyro-bias-walk-deg {d}: expected 0 to 1")
        }
        d => d.map(f64::to_radians),
    };
    if !(args.dropouts_per_min.is_finite() && (0.0..=60.0).contains(&args.dropouts_per_min)) {
        bail!(
            "--dropouts-per-min {}: expected 0 to 60",
            args.dropouts_per_min
        );
    }
    let options = sessions::SessionOptions {
        dropouts: imupose_sim::Dropouts {
            per_min: args.dropouts_per_min,
            min_s: 0.1,
            max_s: 0.8,
            shared: true,
        },
        minutes: args.minutes,
        realistic: args.realistic,
        mode: placement_mode(&args.placement)?,
        gyro_bias_walk: walk,
        no_mount_changes: args.no_slips,
        room: match &args.room {
            None => None,
            Some(r) => Some(imupose_sim::magnetic::Room::from_name(r).ok_or_else(|| {
                anyhow::anyhow!("--room {r:?}: expected exact, homogeneous, table or treadmill")
            })?),
        },
    };
    let scores = sessions::evaluate(
        args.first_seed..args.first_seed + args.sessions,
        &options,
        &recipe_options(args, tuning)?,
    );
    println!(
        "whole sessions of {} min{}, {}, gyro bias walk {} °/s/√s{}",
        args.minutes,
        if args.no_slips {
            " without slips and re-straps"
        } else {
            ""
        },
        plan_run(args),
        args.gyro_bias_walk_deg.unwrap_or(0.005),
        if args.dropouts_per_min > 0.0 {
            format!(
                ", {} drop-outs per minute (0.1–0.8 s, all sensors)",
                args.dropouts_per_min
            )
        } else {
            String::new()
        },
    );
    print!("{}", sessions::render(&scores));
    if let Some(p) = &args.json {
        let text = serde_json::to_string_pretty(&sessions::to_json(&scores))?;
        std::fs::write(p, text + "\n")
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", p.display()))?;
    }
    Ok(())
}

/// Switches the named error sources off (`--errors-off`).
pub fn errors_off(
    mut e: imupose_sim::SensorErrors,
    names: &[String],
) -> Result<imupose_sim::SensorErrors> {
    for n in names {
        match n.as_str() {
            "gyro-noise" => e.gyro_noise_density = 0.0,
            "accel-noise" => e.accel_noise_density = 0.0,
            "gyro-bias" => e.gyro_bias_sd = 0.0,
            "accel-bias" => e.accel_bias_sd = 0.0,
            "gyro-walk" => e.gyro_bias_walk = 0.0,
            "accel-walk" => e.accel_bias_walk = 0.0,
            "scale" => e.scale_sd = 0.0,
            "cross-axis" => e.cross_axis_sd = 0.0,
            o => bail!("--errors-off {o:?}: unknown error source"),
        }
    }
    Ok(e)
}

/// Switches the named misplacement components off (`--misplacement-off`). The bound
/// becomes negligible rather than 0, so the simulator still draws it and every other
/// random draw of the session stays the same.
pub fn misplacement_off(
    mut m: imupose_sim::Misplacement,
    names: &[String],
) -> Result<imupose_sim::Misplacement> {
    const OFF: f64 = 1e-12;
    for n in names {
        if n == "position" {
            m.position = [OFF; 3];
            continue;
        }
        let (sensor, angle) = n.split_once('-').unwrap_or((n, ""));
        let k = match sensor {
            "tibia" => 0,
            "thigh" => 1,
            "back" => 2,
            _ => bail!("--misplacement-off {n:?}: unknown sensor"),
        };
        let a = match angle {
            "roll" => 0,
            "pitch" => 1,
            "yaw" => 2,
            _ => bail!("--misplacement-off {n:?}: unknown angle"),
        };
        m.orientation[k][a] = OFF;
    }
    Ok(m)
}

/// The sensors named (`tibia`, `thigh`, `back`) in a list given to `flag`.
pub fn sensors_named(names: &[String], flag: &str) -> Result<[bool; 3]> {
    const NAMES: [&str; 3] = ["tibia", "thigh", "back"];
    let mut on = [false; 3];
    for n in names {
        match NAMES.iter().position(|s| s == n) {
            Some(i) => on[i] = true,
            None => bail!("{flag} {n:?}: expected tibia, thigh or back"),
        }
    }
    Ok(on)
}

/// Parses `--standing-off`: contract angle names, comma-separated.
pub fn standing_off(names: &[String]) -> Result<[bool; 7]> {
    let mut off = [false; 7];
    for n in names {
        let Some(i) = ANGLE_NAMES.iter().position(|a| a == n) else {
            bail!(
                "--standing-off {n:?}: not an angle name (expected one of {})",
                ANGLE_NAMES.join(", ")
            );
        };
        off[i] = true;
    }
    Ok(off)
}

/// What an evaluation switches off or on, and the simulated knee.
#[derive(Clone, Copy, Debug, Default)]
pub struct EvalOptions {
    /// Keep gyro biases.
    pub no_bias: bool,
    /// Gyro biases from the latest still window alone.
    pub bias_window_only: bool,
    /// Override of the postural sway (RMS of ankle flexion), rad.
    pub postural_sway: Option<f64>,
    /// No tilt alignment.
    pub no_tilt: bool,
    /// No knee-axis heading refinement.
    pub no_knee_axis: bool,
    /// Also use the identified axis as the model's (possibly oblique) knee hinge.
    pub knee_axis: bool,
    /// Simulated knee axis tilt (frontal plane) and turn (transverse plane), rad.
    pub sim_knee_axis: [f64; 2],
    /// Nominal mode with the daemon's online knee-axis headings.
    pub online_knee: bool,
    /// Simulate the hinge-knee family (`SimConfig::default`) instead of `SimConfig::family`.
    pub hinge_sim: bool,
    /// Override of the soft-tissue artefact (all sensors), rad at 90° flexion.
    pub soft_tissue: Option<f64>,
    /// Simulate ideal sensors.
    pub ideal_sensors: bool,
    /// Keep explicit orientations' tilt (no alignment for the true placement).
    pub no_tilt_explicit: bool,
    /// Align explicit orientations' tilt fully (the previous default).
    pub full_tilt_explicit: bool,
    /// Sensor errors to use instead of the configuration's (diagnosis).
    pub errors: Option<imupose_sim::SensorErrors>,
    /// Override of the standing posture's spread, rad (diagnosis).
    pub standing_offset: Option<f64>,
    /// Angles whose standing posture is switched off (diagnosis).
    pub standing_off: [bool; 7],
    /// Sensors (tibia, thigh, back) whose accelerometer bias the simulator zeroes.
    pub accel_bias_off: [bool; 3],
    /// Family knees without the coupling's offset at full extension (diagnosis).
    pub no_knee_ir_offset: bool,
    /// Print the constant and varying parts of the error.
    pub split_offsets: bool,
    /// Family subjects with a hinge knee (diagnosis).
    pub no_knee_coupling: bool,
    /// Family subjects with the ideal flexion axis (diagnosis).
    pub straight_knee_axis: bool,
    /// Sensors at their nominal placement (diagnosis).
    pub no_misplacement: bool,
    /// Misplacement to use instead of the realistic one (diagnosis).
    pub misplacement: Option<imupose_sim::Misplacement>,
    /// Print per-session results.
    pub per_session: bool,
    /// No provisional tilt alignment before the first quiet standing.
    pub no_early_tilt: bool,
    /// Nominal mode: online thigh-mount heading.
    pub thigh_heading: bool,
    /// Score from this many seconds after the start (0.5 unless a diagnosis asks).
    pub score_from_s: Option<f64>,
    /// Print the information floor ([`information_floor`]).
    pub floor: bool,
    /// What decides that the motion left the model.
    pub detector: imupose_pipeline::estimator::Detector,
    /// Without the consistency check.
    pub no_consistency: bool,
    /// Without turn keeping.
    pub no_keep_turns: bool,
}

fn dump_table(path: &std::path::Path, table: &AngleTable) -> Result<()> {
    use std::fmt::Write as _;
    let mut s = String::from("time_s");
    for n in ANGLE_NAMES {
        s.push(',');
        s.push_str(n);
    }
    s.push('\n');
    for (t, a) in table {
        let _ = write!(s, "{t:.3}");
        for v in a {
            let _ = write!(s, ",{v:.4}");
        }
        s.push('\n');
    }
    std::fs::write(path, s)?;
    Ok(())
}

/// Mean RMS error per angle (degrees) for each mode over the sessions.
pub fn evaluate(
    seeds: impl Iterator<Item = u64>,
    tuning: Tuning,
    ablation: EvalOptions,
) -> Result<[[f64; 7]; 3]> {
    evaluate_dump(seeds, tuning, ablation, None)
}

/// [`evaluate`], optionally writing each session's true-placement estimate and truth to
/// `dump` (diagnosis).
pub fn evaluate_dump(
    seeds: impl Iterator<Item = u64>,
    tuning: Tuning,
    ablation: EvalOptions,
    dump: Option<&std::path::Path>,
) -> Result<[[f64; 7]; 3]> {
    let mut sums = [[0.0; 7]; 3];
    // (constant and varying parts of the error, for `split_offsets`)
    let mut parts = [[[0.0; 7]; 3]; 2];
    let mut n = 0.0;
    // Frames the out-of-model detector flagged, per mode: squat sessions should have none.
    let mut out_of_model = [0u64; 3];
    let mut nis_peak = [0.0_f64; 3];
    let mut floor = [[0.0; 7]; 4];
    for seed in seeds {
        let side = if seed % 2 == 1 {
            Side::Left
        } else {
            Side::Right
        };
        let mut cfg = if ablation.hinge_sim {
            SimConfig {
                seed,
                side,
                knee_axis_tilt: ablation.sim_knee_axis[0],
                knee_axis_turn: ablation.sim_knee_axis[1],
                ..SimConfig::default()
            }
        } else {
            SimConfig::family(seed, side)
        };
        if ablation.ideal_sensors {
            cfg.errors = imupose_sim::SensorErrors::IDEAL;
        }
        if let Some(e) = ablation.errors {
            cfg.errors = e;
        }
        if let Some(sd) = ablation.standing_offset {
            cfg.standing_offset_sd = sd;
        }
        for (on, off) in cfg.standing_offset_on.iter_mut().zip(ablation.standing_off) {
            *on &= !off;
        }
        for (on, off) in cfg.accel_bias_on.iter_mut().zip(ablation.accel_bias_off) {
            *on &= !off;
        }
        if ablation.no_knee_ir_offset {
            cfg.knee.ir_offset = 0.0;
        }
        if ablation.no_knee_coupling {
            cfg.knee = imupose_sim::KneeCoupling::NONE;
        }
        if ablation.straight_knee_axis {
            cfg.knee_axis_tilt = 0.0;
            cfg.knee_axis_turn = 0.0;
        }
        if let Some(mp) = ablation.misplacement {
            cfg.misplacement = mp;
        }
        if ablation.no_misplacement {
            cfg.misplacement = imupose_sim::Misplacement::NONE;
        }
        if let Some(st) = ablation.soft_tissue {
            cfg.soft_tissue = [st; 3];
        }
        if let Some(sw) = ablation.postural_sway {
            cfg.postural_sway = sw;
        }
        let sim = SimSession::generate(&cfg);
        let dir = std::env::temp_dir();
        let text_true = crate::simulate::session_text(&sim, true);
        let text_min = crate::simulate::session_text(&sim, false);
        let s_true = Session::parse(&text_true, &dir.join("session-true.toml"))?;
        let s_min = Session::parse(&text_min, &dir.join("session.toml"))?;
        let samples = sim.recording.clone();
        let cal_rec = imupose_formats::recording::Recording {
            samples: sim.calibration.clone(),
            ..Default::default()
        };
        let cal = run_calibration(&s_min, &cal_rec, &dir.join("calibration.csv"))?;
        let truth: AngleTable = sim
            .truth
            .iter()
            .map(|(t, a)| (*t, a.map(f64::to_degrees)))
            .collect();
        let configs = [
            pipeline_config(&s_true, None, tuning),
            pipeline_config(&s_min, Some(&cal), tuning),
            pipeline_config(&s_min, None, tuning),
        ];
        if ablation.floor {
            let skip = ablation.score_from_s.unwrap_or(0.5);
            let f = information_floor(&sim, &configs[2].model, skip)?;
            for (sum, v) in floor.iter_mut().zip(f) {
                for i in 0..7 {
                    sum[i] += v[i];
                }
            }
        }
        for (m, mut c) in configs.into_iter().enumerate() {
            c.detector = ablation.detector;
            c.consistency = !ablation.no_consistency;
            c.keep_turns = !ablation.no_keep_turns;
            c.remove_bias &= !ablation.no_bias;
            c.bias_over_run &= !ablation.bias_window_only;
            c.early_tilt &= !ablation.no_early_tilt;
            if ablation.full_tilt_explicit {
                c.tilt_sd = [imupose_model::calibration::FREE_MOUNT_SD; 3];
            }
            // (the nominal mode is the one whose thigh orientation is nominal)
            c.thigh_heading |= ablation.thigh_heading && m == 2;
            // (the true placement gives every orientation explicitly)
            if ablation.no_tilt || (ablation.no_tilt_explicit && m == 0) {
                c.align_tilt = [false; 3];
                c.early_tilt = false;
            }
            if m == 2 && ablation.online_knee {
                let mut p = imupose_pipeline::Pipeline::new(c);
                p.enable_online_knee(true, ablation.knee_axis);
                let mut est = Vec::new();
                crate::replay::run_offline(&mut p, &samples, |f| {
                    est.push((f.time_s, f.angles_deg))
                });
                out_of_model[m] += p.stats.out_of_model_frames;
                nis_peak[m] = nis_peak[m].max(p.model_nis_peak());
                let (rms, _) = rms_errors(&est, &truth, ablation.score_from_s.unwrap_or(0.5))?;
                for i in 0..7 {
                    sums[m][i] += rms[i];
                }
                continue;
            }
            if !ablation.no_knee_axis {
                let headings = m == 2;
                let axis = m != 0 && ablation.knee_axis;
                if headings || axis {
                    let given = c.model;
                    let report = crate::replay::refine_knee(&mut c, &samples, headings, axis);
                    if ablation.per_session && headings {
                        // The tibia mount's turn about the segment's long axis: what the
                        // identified axis applied, and what the truth needed.
                        let turn = |r: &nalgebra::Matrix3<f64>| {
                            let d = r * given.mounts[0].rotation.transpose();
                            d[(1, 0)].atan2(d[(0, 0)]).to_degrees()
                        };
                        println!(
                            "seed {seed} nominal tibia heading: needed {:+.2}, identified {}",
                            turn(&sim.model.mounts[0].rotation),
                            match report {
                                Some(_) => format!("{:+.2}", turn(&c.model.mounts[0].rotation)),
                                None => "none (axis not identifiable)".into(),
                            }
                        );
                    }
                }
            }
            let mut est = Vec::with_capacity(samples.len() * 3 / 4);
            let run = imupose_pipeline::runner::run_offline(
                &imupose_pipeline::Recipe::from_config(c),
                &samples,
                |f| est.push((f.time_s, f.angles_deg)),
            );
            out_of_model[m] += run.pipeline().stats.out_of_model_frames;
            nis_peak[m] = nis_peak[m].max(run.pipeline().model_nis_peak());
            if let (Some(d), 0) = (dump, m) {
                dump_table(&d.join(format!("est-{seed}.csv")), &est)?;
                dump_table(&d.join(format!("truth-{seed}.csv")), &truth)?;
            }
            let skip = ablation.score_from_s.unwrap_or(0.5);
            let (rms, _) = rms_errors(&est, &truth, skip)?;
            for i in 0..7 {
                sums[m][i] += rms[i];
            }
            if ablation.split_offsets {
                let (mean, _) = imupose_formats::recording::mean_errors(&est, &truth, skip)?;
                for i in 0..7 {
                    parts[0][m][i] += mean[i].abs();
                    parts[1][m][i] += (rms[i].powi(2) - mean[i].powi(2)).max(0.0).sqrt();
                }
            }
            if ablation.per_session {
                println!(
                    "seed {seed} mode {m}: mean {:.2} hip IR {:.2} ankle IR {:.2} knee {:.2}",
                    rms.iter().sum::<f64>() / 7.0,
                    rms[6],
                    rms[0],
                    rms[3]
                );
            }
        }
        n += 1.0;
    }
    if n == 0.0 {
        bail!("no sessions");
    }
    println!(
        "frames out of the model (true / calibration / nominal; squats: none expected): {} / {} / {}",
        out_of_model[0], out_of_model[1], out_of_model[2]
    );
    println!(
        "largest innovation mean in the model (an episode starts above {}): {:.3} / {:.3} / {:.3}",
        imupose_pipeline::estimator::MODEL_NIS_MAX,
        nis_peak[0],
        nis_peak[1],
        nis_peak[2]
    );
    if ablation.floor {
        println!(
            "information floor, mean RMS (deg): the sensors' exact orientations through their \
             true mounts (soft tissue) / also without the standing headings / the standing \
             taken as neutral (calibration) / the nominal mounts aligned in tilt at the \
             standing (nominal)"
        );
        for i in 0..7 {
            println!(
                "{:<24} {:>6.2} {:>6.2} {:>6.2} {:>6.2}",
                ANGLE_NAMES[i],
                floor[0][i] / n,
                floor[1][i] / n,
                floor[2][i] / n,
                floor[3][i] / n
            );
        }
        let mean = |v: &[f64; 7]| v.iter().sum::<f64>() / 7.0 / n;
        println!(
            "{:<24} {:>6.2} {:>6.2} {:>6.2} {:>6.2}",
            "mean",
            mean(&floor[0]),
            mean(&floor[1]),
            mean(&floor[2]),
            mean(&floor[3])
        );
    }
    if ablation.split_offsets {
        println!("error split (deg): constant over a session |mean| / varying sd about it");
        println!(
            "{:<24} {:>13} {:>13} {:>13}",
            "angle", "true", "calibration", "nominal"
        );
        for i in 0..7 {
            let cell = |m: usize| format!("{:.2} / {:.2}", parts[0][m][i] / n, parts[1][m][i] / n);
            println!(
                "{:<24} {:>13} {:>13} {:>13}",
                ANGLE_NAMES[i],
                cell(0),
                cell(1),
                cell(2)
            );
        }
    }
    Ok(sums.map(|r| r.map(|v| v / n)))
}

/// The information floor of one simulated session: RMS error per angle (degrees, scored
/// from `skip_s`) of the joint angles that the sensors' exact orientations imply, with no
/// estimator and no sensor error, for four states of knowledge: (0) the sensors' true
/// mounts and headings, so the soft-tissue artefact is the only error
/// ([`SimSession::segments_seen_at`], inverted with
/// [`imupose_model::kinematics::joint_state_of_segments`]); (1) as (0), but the ankle's
/// and the hip's internal rotation read relative to their values at the first frame (no
/// sensor sees a heading at rest: without magnetometers an estimator takes the standing
/// headings as its reference); (2) every segment's orientation read relative to the first
/// frame, the standing posture taken as neutral (what the calibration protocol assumes),
/// read through `reader`'s knee axis; (3) the sensors read through `reader`'s mounts (the
/// nominal placement) aligned in tilt with their exact gravity at the first frame
/// ([`imupose_model::calibration::tilt_alignment`], the standing taken as neutral), the
/// ankle's and hip's internal rotation relative to the first frame as in (1): what the
/// nominal placement gives without identifying the mounts' headings.
pub fn information_floor(
    sim: &SimSession,
    reader: &imupose_model::kinematics::LegModel,
    skip_s: f64,
) -> Result<[[f64; 7]; 4]> {
    use imupose_model::calibration::{FREE_MOUNT_SD, STANDING_POSTURE_SD, tilt_alignment};
    use imupose_model::kinematics::{
        GRAVITY, JointState, contract_angles, joint_state_of_segments,
    };
    let truth: AngleTable = sim
        .truth
        .iter()
        .map(|(t, a)| (*t, a.map(f64::to_degrees)))
        .collect();
    let Some(&(t0, _)) = sim.truth.first() else {
        bail!("a simulated session without frames");
    };
    let seen0 = sim.segments_seen_at(t0);
    // The sensors' orientations, and the nominal mounts aligned with their gravity at t0.
    let sensors = |seen: &[nalgebra::Matrix3<f64>; 3]| -> [nalgebra::Matrix3<f64>; 3] {
        std::array::from_fn(|k| seen[k] * sim.model.mounts[k].rotation)
    };
    let up = nalgebra::Vector3::new(0.0, 0.0, GRAVITY);
    let accel0 = sensors(&seen0).map(|r| r.transpose() * up);
    let aligned = tilt_alignment(reader, &accel0, [FREE_MOUNT_SD; 3], STANDING_POSTURE_SD);
    let mut tables: [AngleTable; 4] = Default::default();
    let mut standing: [Option<[f64; 7]>; 2] = [None; 2];
    let mut guess_neutral = JointState::default();
    let mut guess_nominal = JointState::default();
    let solve = |model, seen: &[nalgebra::Matrix3<f64>; 3], guess: &JointState, t: f64| {
        joint_state_of_segments(model, seen, guess)
            .ok_or_else(|| anyhow::anyhow!("information floor: no joint state at {t:.3} s"))
    };
    let headings_from_first = |a: [f64; 7], first: &mut Option<[f64; 7]>| {
        let st = *first.get_or_insert(a);
        let mut rel = a;
        rel[0] -= st[0];
        rel[6] -= st[6];
        rel
    };
    for &(t, _) in &sim.truth {
        let seen = sim.segments_seen_at(t);
        let js = solve(&sim.model, &seen, &sim.joint_state_at(t), t)?;
        let a = contract_angles(&sim.model, &js).0.map(f64::to_degrees);
        let rel = headings_from_first(a, &mut standing[0]);
        let from_standing: [nalgebra::Matrix3<f64>; 3] =
            std::array::from_fn(|k| seen[k] * seen0[k].transpose());
        guess_neutral = solve(reader, &from_standing, &guess_neutral, t)?;
        let neutral = contract_angles(reader, &guess_neutral)
            .0
            .map(f64::to_degrees);
        let s = sensors(&seen);
        let through_nominal: [nalgebra::Matrix3<f64>; 3] =
            std::array::from_fn(|k| s[k] * aligned[k].transpose());
        guess_nominal = solve(reader, &through_nominal, &guess_nominal, t)?;
        let nominal = contract_angles(reader, &guess_nominal)
            .0
            .map(f64::to_degrees);
        tables[0].push((t, a));
        tables[1].push((t, rel));
        tables[2].push((t, neutral));
        tables[3].push((t, headings_from_first(nominal, &mut standing[1])));
    }
    let mut out = [[0.0; 7]; 4];
    for (o, table) in out.iter_mut().zip(&tables) {
        *o = rms_errors(table, &truth, skip_s)?.0;
    }
    Ok(out)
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
    if let Some(dir) = &args.real {
        return run_real(&args, dir, tuning);
    }
    if args.whole_sessions {
        return run_sessions(&args, tuning);
    }
    if args.activities {
        use crate::analysis::activities;
        let mode = placement_mode(&args.placement)?;
        let kinds = activities::evaluate(
            args.first_seed..args.first_seed + args.sessions,
            args.realistic,
            mode,
            &recipe_options(&args, tuning)?,
        );
        println!("plan sessions, {}", plan_run(&args));
        print!("{}", activities::render(&kinds));
        return Ok(());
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
        detector: detector_named(&args.detector)?,
        no_consistency: args.no_consistency,
        no_keep_turns: args.no_keep_turns,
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

#[cfg(test)]
mod floor_tests {
    use super::*;

    /// Without soft tissue the sensors' orientations give the bones exactly: the first
    /// floor is 0 on every angle; reading the ankle's and hip's rotation from the first
    /// frame leaves exactly their values there as a constant error; with a neutral
    /// standing all four are 0; the thigh's artefact shows in the knee and hip flexion and
    /// leaves the ankle (below the thigh) exact.
    #[test]
    fn the_floor_is_the_soft_tissue_and_the_standing_references() {
        for side in [Side::Right, Side::Left] {
            let cfg = SimConfig {
                side,
                squats: 2,
                ..SimConfig::default()
            };
            let sim = SimSession::generate(&cfg);
            let f = information_floor(&sim, &sim.model, 0.0).unwrap();
            let first = sim.truth[0].1.map(f64::to_degrees);
            for i in 0..7 {
                assert!(f[0][i] < 1e-6, "{side:?} {}: {}", ANGLE_NAMES[i], f[0][i]);
            }
            for i in [0, 6] {
                assert!(first[i].abs() > 0.05, "{side:?}: standing {}", first[i]);
                assert!(
                    (f[1][i] - first[i].abs()).abs() < 1e-6,
                    "{side:?} {i}: {} {}",
                    f[1][i],
                    first[i]
                );
            }
            assert!(f[2].iter().all(|v| *v > 0.01), "{side:?}: {:?}", f[2]);

            // Standing exactly neutral: every reader that takes the standing as its
            // reference reads the bones exactly too (the true mounts as the reader's).
            let neutral = SimSession::generate(&SimConfig {
                standing_offset_sd: 0.0,
                ..cfg
            });
            let f = information_floor(&neutral, &neutral.model, 0.0).unwrap();
            for (v, row) in f.iter().enumerate() {
                for i in 0..7 {
                    assert!(
                        row[i] < 1e-5,
                        "{side:?} floor {v} {}: {}",
                        ANGLE_NAMES[i],
                        row[i]
                    );
                }
            }

            let thigh = SimSession::generate(&SimConfig {
                soft_tissue: [0.0, 4f64.to_radians(), 0.0],
                ..cfg
            });
            let f = information_floor(&thigh, &thigh.model, 0.0).unwrap();
            for i in 0..3 {
                assert!(f[0][i] < 1e-6, "{side:?} {}: {}", ANGLE_NAMES[i], f[0][i]);
            }
            for i in [3, 4] {
                assert!(f[0][i] > 0.5, "{side:?} {}: {}", ANGLE_NAMES[i], f[0][i]);
            }
        }
    }
}

#[cfg(test)]
mod session_arg_tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    /// `--whole-sessions`' ranges refuse a bad value with one line naming it, before any
    /// session is simulated.
    #[test]
    fn whole_session_arguments_out_of_range_are_refused() {
        for (flag, value, words) in [
            (
                "--dropouts-per-min",
                "-1",
                "--dropouts-per-min -1: expected 0 to 60",
            ),
            (
                "--dropouts-per-min",
                "NaN",
                "--dropouts-per-min NaN: expected 0 to 60",
            ),
            (
                "--dropouts-per-min",
                "61",
                "--dropouts-per-min 61: expected 0 to 60",
            ),
            ("--minutes", "2", "--minutes 2: expected 3 to 30"),
            (
                "--gyro-bias-walk-deg",
                "inf",
                "--gyro-bias-walk-deg inf: expected 0 to 1",
            ),
        ] {
            let cli =
                Cli::try_parse_from(["evaluate", "--whole-sessions", &format!("{flag}={value}")])
                    .unwrap_or_else(|e| panic!("{flag} {value}: {e}"));
            let e = run_sessions(&cli.args, Tuning::default())
                .unwrap_err()
                .to_string();
            assert_eq!(e, words, "{flag} {value}");
        }
    }
}
