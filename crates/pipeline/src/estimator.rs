//! The estimator loop: raw samples in, 200 Hz [`JointFrame`]s out.
//!
//! `push` feeds the [`Resampler`]; every grid point it releases goes through gyro-bias
//! removal and the ankle → knee → hip [`FilterChain`]. Quiet standing (all three sensors
//! still for [`STILL_WINDOW_S`]) is detected online: each sensor's gyro bias is taken from
//! its still windows (algorithm.md §0.3), and at the first quiet standing the sensors the
//! recipe selects ([`PipelineConfig::align_tilt`]; all of them by default) have their tilt
//! aligned with gravity (the standing posture is taken as neutral), after which the filters
//! restart from the static pose. Both take effect from the grid time at which their still
//! window ended, so the frames depend only on the samples and their times, not on how the
//! three sensors' samples interleave on arrival: replay of a recording reproduces the live
//! stream (`tests/arrival_order.rs`). Replay and the daemon run exactly this code.
//! Fixed-size state: a step allocates nothing.
//!
//! Stale inputs (interfaces: no invented motion). A joint's inputs are its sensor and
//! every sensor upstream of it (tibia for the ankle; tibia and thigh for the knee; all
//! three for the hip). While they are stale its filter only predicts, and its rates and
//! accelerations decay with the time constant [`STALE_RATE_TAU_S`] and are zero after
//! [`STALE_RATE_ZERO_S`]: the angles hold. Such a joint is not fresh
//! ([`JointFrame::joint_fresh`]), and after [`INVALID_AFTER_S`] of stale inputs it is not
//! valid either ([`JointFrame::joint_valid`]: the stream sends its angles as `null`) until
//! it is re-acquired.
//! When the inputs return after more than [`REINIT_AFTER_S`], that filter alone restarts
//! from the static solution of the current accelerometers (the rest of the chain keeps
//! its state); after a gap of [`REACQUIRE_AFTER_S`] or more the joint stays not fresh for
//! [`REACQUIRE_HOLD_S`] while the filter converges. A joint is fresh only when its filter
//! and the ones upstream used their measurement on this step (not gated), none was
//! clamped at a joint limit, and its angles lie within the anatomical limits.

use imupose_model::filters::{ANATOMICAL_LIMITS_DEG, FilterChain, Measurement, StepReport, Tuning};
use imupose_model::kinematics::{LegModel, N_JOINTS, contract_angles};
use imupose_model::orientation::{MagReference, OrientationFilter, angle_between};
use nalgebra::{Matrix3, Vector3};

use crate::resample::{GridFrame, Resampler};
use crate::types::{FrameMode, ImuSample, JOINT_ANGLES, JointFrame, NullReason};

/// Length of a still window, s.
pub const STILL_WINDOW_S: f64 = 1.5;
const BLOCK_S: f64 = 0.5;
const BLOCKS: usize = 3;
/// A gyro bias is the mean over the whole run of still windows, not the latest window
/// alone: postural sway is a bounded angle, so its share of a mean rate falls as 1/T. Older
/// blocks of the run count less, with this time constant, s (docs/estimator.md, "Quiet
/// standing sways").
pub const BIAS_RUN_TAU_S: f64 = 10.0;
/// Gyro-norm standard deviation below which a window is still, rad/s.
pub const STILL_GYRO_SD: f64 = 0.02;
/// Gyro norm above which a window is not still whatever its spread, rad/s (≈ 3 °/s, far
/// above any bias).
pub const STILL_GYRO_MAX: f64 = 0.05;
const OUT_RING: usize = 256;
/// Motion the model does not describe: a filter whose mean squared innovation per
/// dimension, in units of the default measurement noise ([`StepReport::residual`], averaged
/// over [`MODEL_NIS_TAU_S`]), exceeds this is out of the model (dimensionless). Measured
/// (docs/estimator.md, "Motion the model does not describe"): ≤ 0.020 in 100 simulated
/// family sessions × 3 placements once moving, also with a tuning 5× tighter (≤ 0.031 with
/// one 3× looser), ≤ 0.031 in a real trial's quiet standing; 0.12 reached 0.34 s after its
/// walking began. (Until 2026-12-21 the filters' own NIS, which a tuned file scales: a
/// tuning of `imupose tune`'s kind flagged squats as walking.)
pub const MODEL_NIS_MAX: f64 = 0.12;
/// One step's squared innovation per dimension ([`StepReport::residual`]) counts at most
/// this much, so that a single wild sample cannot start an episode (dimensionless).
pub const MODEL_NIS_CAP: f64 = 1.0;
/// Time constant of the innovation mean, s.
pub const MODEL_NIS_TAU_S: f64 = 0.25;
/// The chain's error in the pelvis's heading relative to the thigh's at a moment in the
/// model, deg (1σ): what the hip's rotation re-acquired from a copy of the chain before an
/// episode inherits (the family's hip IR settles back over seconds after a squat: 0.6°
/// above the first standing's 1.5 s after one, `tests/out_of_model.rs`).
pub const HIP_HEADING_COPY_SD_DEG: f64 = 0.7;
/// How fast the sensors' own orientations' relative heading drifts from the chain's in the
/// model, deg/s: their gyros are integrated without a heading aid (the family's residual
/// bias after the still windows: 2.9° over 147 s of squats and rests, seed 7012).
pub const OWN_HEADING_DRIFT_DEG_PER_S: f64 = 0.02;
/// The chain's error in the pelvis's heading relative to the thigh's after a sensor's
/// gap in the model since the latest alignment, deg (1σ): the gap missed part of the
/// rotation the turn keeping measures. Chosen on drop-out sessions while a gap still
/// switched the turn keeping off for 3 s and a trunk turn held then (the family's: 5–25°)
/// was pulled back, with a gyro scale term since left out (5°: whole-session hip IR 5.13,
/// 10°: 5.02; docs/estimator.md); not chosen again since the turn keeping measures on
/// through a gap.
pub const CHAIN_HEADING_AFTER_GAP_SD_DEG: f64 = 10.0;
/// How far a patient who stands again stands with another hip rotation than before, deg
/// (1σ). An assumption: nothing here measures it (the simulator's bodies stand again
/// exactly as before); a self-chosen stance is not reproduced between sessions (Daffin et
/// al., Murdoch University: the feet opening angle), and toe-out is partly the hip's.
pub const STANDING_HIP_ROTATION_SD_DEG: f64 = 3.0;
/// While the model holds the chain is copied this often, s; an episode's end restores the
/// sensor biases from the older copy (taken 0.5–1 s before the episode was detected).
pub const MODEL_SNAPSHOT_S: f64 = 0.5;
/// A still pose ends an episode only if it is a standing: every angle gravity sees (ankle
/// adduction and flexion, knee flexion, hip flexion and adduction) within this of zero, deg.
pub const RECOVERY_POSE_MAX_DEG: f64 = 20.0;
/// An episode that calms down without a quiet standing (every mean below a quarter of
/// [`MODEL_NIS_MAX`] and no joint at its limit, this long) ends without a restart, s.
pub const MODEL_CALM_S: f64 = 2.0;

/// Time constant of the fixed-foot test's mean of the tibia's accelerometer innovation
/// vector, s (docs/estimator.md, "Real bodies").
pub const FOOT_TEST_TAU_S: f64 = 0.05;
/// The fixed-foot test fires when the norm of the tibia's accelerometer innovation vector
/// averaged over [`FOOT_TEST_TAU_S`] (m/s²) exceeds this many times the session's own
/// standing level ([`FOOT_TEST_LEVEL`]); dimensionless.
pub const FOOT_TEST_RATIO: f64 = 20.0;
/// The session's standing level of the fixed-foot test (its RMS over the quiet standings,
/// m/s²) is held within these bounds: the floor so
/// that a sensor quieter than any the realistic family draws does not make the test fire at
/// every fidget, the ceiling so that a fidgety standing cannot switch it off. Before the
/// first standing has been measured the floor is used.
pub const FOOT_TEST_LEVEL: (f64, f64) = (0.06, 0.1);
/// The fixed-foot test must stay above its limit this long before an episode starts, s:
/// a flight or a swing stays there for a tenth of a second and more, the ring of a heel
/// strike or a seat contact that survives the average crosses it for a few milliseconds.
pub const FOOT_TEST_HOLD_S: f64 = 0.03;
/// Time constant of the standing level's mean over quiet-standing frames, s.
pub const FOOT_LEVEL_TAU_S: f64 = 5.0;
/// A published frame whose chain puts a sensor's vertical further than this from the
/// sensor's own 6-axis orientation ([`OrientationFilter`]) is inconsistent: its joints
/// are not valid (`NullReason::Inconsistent`), deg (docs/estimator.md, "Real
/// bodies").
pub const CONSISTENCY_TOL_DEG: f64 = 10.0;
/// An inconsistent sensor is consistent again below this gap, deg (hysteresis).
pub const CONSISTENCY_CLEAR_DEG: f64 = 7.0;
/// A sensor back after a gap of [`REACQUIRE_AFTER_S`] or more restarts its own
/// orientation from its accelerometer and is left out of the check this long, while
/// gravity corrects that start (the body's own acceleration tilts it by a few degrees), s.
pub const CONSISTENCY_REACQUIRE_S: f64 = 1.0;
/// After a restart at a standing that ends an episode out of the model the joints are
/// not valid for this long while the filters converge (`NullReason::Settling`), s.
pub const SETTLE_AFTER_RESTART_S: f64 = 0.25;
/// A turn of the pelvis (the back sensor) or the tibia that the sensor's own orientation
/// measured since the chain's standing reference, found larger than this when a stance
/// gate opens, is a real one ([`PipelineConfig::keep_turns`]): the gated heading aid then
/// holds the turned heading instead of pulling it back; smaller ones are taken for drift
/// and the measure restarts from the standing, degrees. (Drift of a sensor's own heading
/// between two standings is its gyro bias's residual times the time, ≈ 0.02 °/s · 60 s.)
pub const TURN_KEEP_DEG: f64 = 2.0;
/// A sensor on the tibia or the thigh moved on its segment (slipped, re-strapped) when the
/// rotation between the two sensors' own orientations, outside the knee's flexion, differs
/// by more than this between two standings of the same stretch in the model, degrees
/// ([`Pipeline::mount_moves`]). Chosen by ablation on held-out whole sessions
/// (docs/estimator.md, "Slips and re-straps": at 4° 8 of 12 moves found, every one from
/// 5.4° on but one, and 3 false finds in 80 minutes without slips; 5 at 3°, 9 at 2.5°).
pub const MOUNT_MOVE_DEG: f64 = 4.0;
/// A standing is compared for [`MOUNT_MOVE_DEG`] once both stance gates have been open
/// this long, s (the mean over that second is the standing's).
pub const MOUNT_CHECK_S: f64 = 1.0;
/// After a found mount move ([`PipelineConfig::refit_mounts`]): grid steps in the model
/// with the knee flexed by more than [`REFIT_FLEXION_DEG`] (about two squats' worth) over
/// which the knee's rotation `R_thigh←tibia`, seen through the two sensors' own
/// orientations, is compared under four readings of the move (the tibia sensor's, the
/// thigh sensor's, neither's, the own orientations' heading drift) with the knee of
/// before the move at the same flexion (its
/// rotation outside the flexion, fitted against the flexion over the stretches between
/// standings that agreed: the body's oblique axis and coupled rotation). At a standing
/// the two sensors' readings give the same knee; flexed, a move left in the wrong
/// sensor's mount turns the knee's axis by about 2·sin(θ/2) times the move at flexion θ
/// (9° for an 8° move at 70°), so the reading that gives the knee of before names the
/// sensor. Also the fewest steps of that reference.
pub const REFIT_STEPS: u32 = 400;
/// See [`REFIT_STEPS`], degrees.
pub const REFIT_FLEXION_DEG: f64 = 30.0;
/// A mount's reading names the sensor only if its RMS difference from the knee of before
/// is below this fraction of the better of the two readings without a move ([`REFIT_STEPS`];
/// held out with drop-outs the three false finds a mount's reading won scored 0.65–0.91,
/// the real moves 0.22–0.43).
pub const REFIT_MARGIN: f64 = 0.6;
/// Steps whose knee flexion in the chain is more than this below [`REFIT_FLEXION_DEG`]
/// are not looked at for the refit, degrees (the own orientations' knee, which decides,
/// is within a few degrees of the chain's).
const REFIT_PREGATE_DEG: f64 = 5.0;

/// A kept turn is over when the sensors say the body is back within this of the standing
/// reference at an open stance gate, degrees.
pub const TURN_RETURN_DEG: f64 = 1.0;

/// The compass reference of a sensor is its world-frame field averaged over this long
/// after its orientation was first aligned with the chain at a standing, s (0.3 µT of
/// noise per axis averages to 0.03 µT, a tenth of a degree).
pub const COMPASS_REF_S: f64 = 0.5;

/// In the model, the compass corrects a sensor's own heading only while its gyro reads
/// less than this, rad/s, …
pub const COMPASS_QUIET_GYRO: f64 = 0.3;
/// … and its accelerometer's norm is within this of gravity, m/s² (its 6-axis tilt is then
/// within a fraction of a degree). Chosen by ablation (docs/estimator.md, "The compass").
pub const COMPASS_QUIET_ACCEL: f64 = 0.3;

/// A kept turn's offset is held this long once its stance gate closes (a fidget while
/// turned), then let go, s.
pub const TURN_HOLD_MOVING_S: f64 = 2.0;

/// What decides that the motion has left the leg model (docs/estimator.md, "The
/// fixed-foot test").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Detector {
    /// The chain's own assumption tested: the tibia's accelerometer innovation (what a
    /// tibia turning about a fixed ankle cannot explain: the foot leaving the floor, a
    /// flight, a landing), against the session's standing level ([`FOOT_TEST_RATIO`],
    /// [`FOOT_TEST_LEVEL`]). The default since 2026-12-24.
    #[default]
    FixedFoot,
    /// Every filter's innovation mean against [`MODEL_NIS_MAX`] (until 2026-12-24): soft
    /// tissue and segment-model errors at the thigh and sacrum raise it too, so a real
    /// sit-to-stand was flagged from 19° of knee flexion on.
    Innovation,
    /// Nothing: every frame is in the model (ablation, and to measure what the
    /// consistency check alone catches).
    Off,
}

/// Time constant of the decay of a stale joint's rates and accelerations, s.
pub const STALE_RATE_TAU_S: f64 = 0.02;
/// A joint stale this long has its rates and accelerations set to zero, s.
pub const STALE_RATE_ZERO_S: f64 = 0.1;
/// A joint whose inputs are stale this long is not valid (its angles are sent as `null`)
/// until re-acquired, s.
pub const INVALID_AFTER_S: f64 = 1.0;
/// A gap of the inputs at least this long makes the returning filter restart from the
/// static pose, s.
pub const REINIT_AFTER_S: f64 = 1.0;
/// After a gap at least this long the joint is held not fresh for [`REACQUIRE_HOLD_S`], s.
pub const REACQUIRE_AFTER_S: f64 = 0.1;
/// How long a re-acquired joint stays not fresh while its filter converges, s.
pub const REACQUIRE_HOLD_S: f64 = 0.1;

/// How the pipeline treats the model it is given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PipelineConfig {
    /// Body measures and sensor placement.
    pub model: LegModel,
    /// Filter noise parameters.
    pub tuning: Tuning,
    /// Per sensor: align the mount's tilt with gravity at the first quiet standing (for
    /// orientations that came from the nominal table or the calibration protocol).
    pub align_tilt: [bool; 3],
    /// Per sensor: prior standard deviation of the aligned mount's tilt, rad
    /// ([`imupose_model::calibration::tilt_alignment`]): `FREE_MOUNT_SD` aligns it fully
    /// (nominal and calibrated orientations); `EXPLICIT_MOUNT_TILT_SD` weighs an explicit
    /// orientation's disagreement with gravity against the standing posture.
    pub tilt_sd: [f64; 3],
    /// Remove gyro biases measured during still windows.
    pub remove_bias: bool,
    /// Take each gyro bias as the mean over the whole run of consecutive still windows
    /// (older blocks weighted down, [`BIAS_RUN_TAU_S`]) instead of the latest window alone:
    /// postural sway's share of a window's mean rate falls as 1/T.
    pub bias_over_run: bool,
    /// Before the first quiet standing, align the tilt provisionally as soon as one
    /// `BLOCK_S` (0.5 s) block of every sensor is still (with `align_tilt`'s sensors); the first
    /// quiet standing then aligns again. Without it the frames until then carry the
    /// placement's tilt errors.
    pub early_tilt: bool,
    /// From the first quiet standing on, estimate the thigh mount's heading about the
    /// thigh's long axis online and turn the mount by it
    /// ([`FilterChain::enable_thigh_heading`]; for a nominal thigh orientation).
    pub thigh_heading: bool,
    /// What decides that the motion has left the model.
    pub detector: Detector,
    /// Check each published frame against the sensors' own 6-axis orientations
    /// ([`CONSISTENCY_TOL_DEG`]): a joint whose sensors disagree with the chain is not
    /// valid.
    pub consistency: bool,
    /// At a quiet standing, keep a turn of the pelvis or the tibia that their sensors' own
    /// gyros measured since the chain's standing reference, instead of letting the
    /// stance-gated heading aids pull it back ([`TURN_KEEP_DEG`]; docs/estimator.md).
    pub keep_turns: bool,
    /// Where the sensors stream their compass: hold each sensor's own orientation at the
    /// heading its field gives, while the field's norm and dip agree with the session's
    /// first standing ([`OrientationFilter::correct_heading`]); and give a sensor that
    /// restarted after a gap its heading back from the field. Without compass readings
    /// this changes nothing. docs/estimator.md, "The compass".
    pub compass: bool,
    /// The mount check ([`Pipeline::mount_moves`]): a sensor on the tibia or thigh moved on
    /// its segment when the two sensors' relative orientation outside the knee's flexion
    /// changed by more than this between two standings, degrees ([`MOUNT_MOVE_DEG`] by
    /// default; infinite: never).
    pub mount_move_deg: f64,
    /// Refit a mount the check found moved ([`REFIT_STEPS`]): the knee over the next
    /// squats, against the knee of before the move, tells which of the two sensors moved
    /// (or that neither did), and that sensor's mount is turned by the move the check
    /// measured (outside the knee's flexion axis) at the next quiet standing. Off: the
    /// chain goes on with the old mounts until a new session.
    pub refit_mounts: bool,
}

#[derive(Clone, Copy, Default)]
struct Block {
    n: u32,
    sum_g: [f64; 3],
    sum_a: [f64; 3],
    sum_norm: f64,
    sum_norm2: f64,
}

/// Rolling still-window statistics of one sensor, from its raw samples.
#[derive(Clone, Copy)]
struct StillDetector {
    blocks: [Block; BLOCKS],
    current: Block,
    block_start: f64,
    filled: usize,
    /// Mean gyro (rad/s) and accel (m/s²) of the latest still window.
    latest: Option<(f64, [f64; 3], [f64; 3])>,
    /// End time (s) and mean accel (m/s²) of the latest block that was still on its own
    /// (the same thresholds over one [`BLOCK_S`] block): the provisional tilt alignment.
    latest_block: Option<(f64, [f64; 3])>,
    /// The gyro sum over the current run of consecutive still windows, each block weighted
    /// by its age (time constant [`BIAS_RUN_TAU_S`]): (weighted samples, weighted sums
    /// rad/s); `None` when the latest window was not still.
    run: Option<(f64, [f64; 3])>,
    /// Mean gyro (rad/s) over the run of the latest still window.
    latest_run_g: [f64; 3],
}

impl StillDetector {
    fn new() -> Self {
        StillDetector {
            blocks: [Block::default(); BLOCKS],
            current: Block::default(),
            block_start: f64::NAN,
            filled: 0,
            latest: None,
            latest_block: None,
            run: None,
            latest_run_g: [0.0; 3],
        }
    }

    /// Returns true when a still window completed with this sample.
    fn push(&mut self, s: &ImuSample) -> bool {
        if self.block_start.is_nan() {
            self.block_start = s.time_s;
        }
        let mut completed = false;
        if s.time_s - self.block_start >= BLOCK_S {
            self.blocks.rotate_left(1);
            self.blocks[BLOCKS - 1] = self.current;
            if let Some(a) = still_mean(&[self.current]) {
                self.latest_block = Some((s.time_s, a.1));
            }
            self.current = Block::default();
            self.block_start = s.time_s;
            self.filled = (self.filled + 1).min(BLOCKS);
            if self.filled == BLOCKS {
                completed = self.evaluate(s.time_s);
            }
        }
        let n = (s.gyro[0].powi(2) + s.gyro[1].powi(2) + s.gyro[2].powi(2)).sqrt();
        let c = &mut self.current;
        c.n += 1;
        for j in 0..3 {
            c.sum_g[j] += s.gyro[j];
            c.sum_a[j] += s.accel[j];
        }
        c.sum_norm += n;
        c.sum_norm2 += n * n;
        completed
    }

    /// The window of the last [`BLOCKS`] blocks: if still, its mean gyro and gravity, and
    /// the mean gyro over the whole run of still windows it continues (older blocks
    /// weighted down with [`BIAS_RUN_TAU_S`]).
    fn evaluate(&mut self, t: f64) -> bool {
        match still_mean(&self.blocks) {
            Some((g, a)) => {
                let (w, sum) = match self.run {
                    // the run goes on: age it by a block and add the newest block
                    Some((w, sum)) => {
                        let keep = (-BLOCK_S / BIAS_RUN_TAU_S).exp();
                        let b = &self.blocks[BLOCKS - 1];
                        (
                            w * keep + f64::from(b.n),
                            std::array::from_fn(|j| sum[j] * keep + b.sum_g[j]),
                        )
                    }
                    // a new run: this window's blocks
                    None => {
                        let n = self.blocks.iter().map(|b| f64::from(b.n)).sum();
                        let sum = std::array::from_fn(|j| {
                            self.blocks.iter().map(|b| b.sum_g[j]).sum::<f64>()
                        });
                        (n, sum)
                    }
                };
                self.run = Some((w, sum));
                self.latest_run_g = sum.map(|x| x / w);
                self.latest = Some((t, g, a));
                true
            }
            None => {
                self.run = None;
                false
            }
        }
    }
}

/// Mean gyro and accel of `blocks` taken together if they are still (gyro-norm SD below
/// [`STILL_GYRO_SD`], mean norm below [`STILL_GYRO_MAX`], at least 10 samples per block).
fn still_mean(blocks: &[Block]) -> Option<([f64; 3], [f64; 3])> {
    let mut all = Block::default();
    for b in blocks {
        if b.n < 10 {
            return None;
        }
        all.n += b.n;
        for j in 0..3 {
            all.sum_g[j] += b.sum_g[j];
            all.sum_a[j] += b.sum_a[j];
        }
        all.sum_norm += b.sum_norm;
        all.sum_norm2 += b.sum_norm2;
    }
    let n = all.n as f64;
    let mean = all.sum_norm / n;
    let sd = (all.sum_norm2 / n - mean * mean).max(0.0).sqrt();
    (sd < STILL_GYRO_SD && mean < STILL_GYRO_MAX)
        .then(|| (all.sum_g.map(|v| v / n), all.sum_a.map(|v| v / n)))
}

/// Counters of the pipeline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PipelineStats {
    /// Frames produced.
    pub frames: u64,
    /// Per filter: updates refused by the gate or singular.
    pub rejected: [u64; 3],
    /// Per filter: joint-limit clamps.
    pub clamped: [u64; 3],
    /// Frames lost because nobody popped them.
    pub output_overflow: u64,
    /// Quiet-standing detections that updated the biases.
    pub bias_updates: u64,
    /// Per filter: restarts from the static pose after a long gap of its inputs.
    pub reacquired: [u64; 3],
    /// Episodes of motion the model does not describe ([`MODEL_NIS_MAX`]).
    pub model_episodes: u64,
    /// Of them, ended by a restart at a quiet standing ([`Pipeline`], "Motion the model
    /// does not describe").
    pub model_recoveries: u64,
    /// Frames produced while out of the model (their joints are not fresh).
    pub out_of_model_frames: u64,
    /// Per joint: frames in the model whose joint was not valid because the chain
    /// disagreed with its sensors' own orientations ([`CONSISTENCY_TOL_DEG`]).
    pub inconsistent_frames: [u64; 3],
    /// Per sensor: grid frames whose compass reading corrected its own orientation's
    /// heading ([`PipelineConfig::compass`]).
    pub compass_used: [u64; 3],
    /// Per sensor: grid frames whose compass reading was refused (its field's norm or dip
    /// away from the session's first standing: steel nearby).
    pub compass_refused: [u64; 3],
}

/// What the mount check ([`MOUNT_MOVE_DEG`]) found: a sensor on the tibia or the thigh
/// that moved on its segment. The chain goes on with the mounts of its standing; the
/// clinician is asked to check the strap and take a new standing.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MountMoves {
    /// Moves found.
    pub count: u64,
    /// The last one's rotation outside the knee's flexion, degrees (0 if none).
    pub last_deg: f64,
    /// Grid time of the standing that found it, s (0 if none).
    pub last_time_s: f64,
    /// Mounts refitted after a found move ([`PipelineConfig::refit_mounts`]), tibia and
    /// thigh sensor.
    pub refits: [u64; 2],
    /// Found moves the knee over the next squats gave to neither sensor, or that could not
    /// be weighed (no knee of before yet); their mounts are left as they were.
    pub refits_declined: u64,
}

/// A found mount move waiting for the knee motion that tells which sensor moved
/// ([`REFIT_STEPS`]).
struct MountRefit {
    /// The move the check measured (thigh segment frame, rad; flexion part left out) and
    /// the knee's rotation `R_thigh←tibia` at the standing that found it; `None`: nothing
    /// waits.
    pending: Option<(Vector3<f64>, Matrix3<f64>)>,
    /// Per reading (neither, tibia, thigh, the own orientations' drift): the sum over the
    /// flexed steps since of the squared difference between the knee's rotation outside
    /// its flexion, through the sensors' own orientations and that reading's mounts, and
    /// the reference's at that flexion (rad²); and the number of those steps.
    score: [f64; 4],
    steps: u32,
    /// The knee's rotation outside its flexion against the flexion, over the flexed steps
    /// since the last standing compared (`run`) and over the stretches between standings
    /// that agreed (`reference`: the body's knee, its oblique axis and coupled rotation,
    /// seen through mounts that had not moved).
    run: KneeFit,
    reference: KneeFit,
    /// The model with the refitted mount, to restart from at the next quiet standing (as
    /// a re-acquisition after an episode out of the model does), and the grid time it was
    /// decided, s.
    ready: Option<(LegModel, f64)>,
}

/// A straight-line fit of the knee's rotation outside its flexion (rotation vector, rad)
/// against the flexion (rad), from sums.
#[derive(Clone, Copy, Default)]
struct KneeFit {
    n: f64,
    st: f64,
    stt: f64,
    se: Vector3<f64>,
    ste: Vector3<f64>,
}

impl KneeFit {
    fn add(&mut self, theta: f64, e: &Vector3<f64>) {
        self.n += 1.0;
        self.st += theta;
        self.stt += theta * theta;
        self.se += e;
        self.ste += e * theta;
    }

    fn merge(&mut self, o: &KneeFit) {
        self.n += o.n;
        self.st += o.st;
        self.stt += o.stt;
        self.se += o.se;
        self.ste += o.ste;
    }

    /// The fit's line `(a, b)`: the rotation at flexion θ (rad) is `a + b·θ`; `None` with
    /// fewer than [`REFIT_STEPS`] steps or too narrow a range of flexion.
    fn line(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let det = self.n * self.stt - self.st * self.st;
        // (a spread of flexion of at least 5° about its mean)
        if self.n < f64::from(REFIT_STEPS) || det < self.n * self.n * 5f64.to_radians().powi(2) {
            return None;
        }
        let b = (self.ste * self.n - self.se * self.st) / det;
        Some(((self.se - b * self.st) / self.n, b))
    }
}

/// The knee's flexion (rad, about the segments' y axis) and its rotation outside it
/// (rotation vector, rad) of `R_thigh←tibia`.
fn knee_residual(k: &Matrix3<f64>) -> (f64, Vector3<f64>) {
    let theta = k[(0, 2)].atan2(k[(2, 2)]);
    let ry = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), theta);
    (
        theta,
        imupose_model::orientation::rotation_vector(&(ry.matrix().transpose() * k)),
    )
}

/// Online identification of the knee axis (see [`Pipeline::enable_online_knee`]).
struct OnlineKnee {
    tibia: Vec<Vector3<f64>>,
    thigh: Vec<Vector3<f64>>,
    /// Heading corrections applied so far (tibia, thigh), rad, once identified.
    applied: Option<[f64; 2]>,
    /// Index into [`ONLINE_KNEE_STAGES`] of the next identification.
    stage: usize,
    /// Turn the tilt-aligned tibia/thigh mounts to the identified axis.
    set_headings: bool,
    /// Also make the identified axis the model's knee hinge.
    set_axis: bool,
}

/// Gyro pairs (with knee motion) after which the online knee-axis identification runs:
/// about two squats (≈ 220 pairs each), then again with about seven squats' worth.
pub const ONLINE_KNEE_STAGES: [usize; 2] = [450, 1500];

/// A gyro bias (rad/s) and the grid time (s) from which it applies.
type TimedBias = (f64, [f64; 3]);

/// Removes and returns the oldest of two queued biases (the newer one moves up).
fn take_oldest(slots: &mut [Option<TimedBias>; 2]) -> Option<TimedBias> {
    let oldest = slots[0].take();
    slots[0] = slots[1].take();
    oldest
}

/// The estimation pipeline.
pub struct Pipeline {
    config: PipelineConfig,
    resampler: Resampler,
    chain: FilterChain,
    still: [StillDetector; 3],
    bias: [[f64; 3]; 3],
    /// The first quiet standing was detected (its alignment may still be pending).
    standing_found: bool,
    /// Per sensor: bias estimates waiting for their grid time (window end, s), oldest
    /// first. See [`Pipeline::apply_pending`].
    pending_bias: [[Option<TimedBias>; 2]; 3],
    /// The first quiet standing: the grid time from which it applies (s) and each
    /// sensor's mean specific force over its still window (m/s²).
    pending_standing: Option<(f64, [Vector3<f64>; 3])>,
    /// The provisional tilt alignment ([`PipelineConfig::early_tilt`]) was found.
    early_done: bool,
    /// The provisional tilt alignment: the grid time from which it applies (s) and each
    /// sensor's mean specific force over its still block (m/s²).
    pending_early: Option<(f64, [Vector3<f64>; 3])>,
    out: [JointFrame; OUT_RING],
    out_head: usize,
    out_len: usize,
    seq: u64,
    /// [`finish`](Self::finish) was called: grid points no longer wait for lagging sensors.
    finishing: bool,
    knee: Option<Box<OnlineKnee>>,
    /// Per joint: consecutive steps with stale inputs.
    stale_steps: [u32; 3],
    /// Per joint: steps left in the re-acquisition hold.
    hold_steps: [u32; 3],
    /// Per joint: its inputs were stale for [`INVALID_AFTER_S`] and it is not re-acquired.
    invalid: [bool; 3],
    /// Per filter: exponential mean of the sensor's squared innovation per dimension in
    /// units of the default noise ([`StepReport::residual`], capped at [`MODEL_NIS_CAP`];
    /// time constant [`MODEL_NIS_TAU_S`]).
    nis_mean: [f64; 3],
    /// The largest of those means while the model held (after the first quiet standing),
    /// committed as the chain copies age: the part of the motion the model is known to
    /// have described.
    nis_peak: f64,
    /// The largest mean since the newer chain copy, and between the older and the newer
    /// one: committed to `nis_peak` when the copies turn over, dropped when an episode
    /// starts (its first 0.5–1 s, before the detection, was already motion the model did
    /// not describe: the restart takes the older copy for the same reason).
    nis_pending: [f64; 2],
    /// Out of the model since this grid time (s).
    out_of_model: Option<f64>,
    /// Consecutive steps out of the model with every mean below a quarter of
    /// [`MODEL_NIS_MAX`] and no joint at its limit.
    calm_steps: u32,
    /// Copies of the chain taken every [`MODEL_SNAPSHOT_S`] while the model held (older
    /// first): what an episode's end restores the sensor biases from.
    snapshots: Box<[FilterChain; 2]>,
    /// Steps since the latest snapshot.
    snapshot_age: u32,
    /// Per snapshot: the pelvis's heading relative to the thigh's, rad, from the sensors'
    /// own orientations when it was taken ([`Pipeline::own_hip_heading`]), and
    /// `own_gaps` then. A recovery adds the change since the older copy to that copy's hip
    /// rotation.
    snapshot_own: [(f64, [u32; 3]); 2],
    /// Per sensor: gaps in its own orientation (runs of grid frames without its fresh
    /// samples: the rotation in them is missed; after 0.1 s its tilt restarts from gravity,
    /// its heading kept).
    own_gaps: [u32; 3],
    /// `own_gaps` at the latest alignment with the chain.
    align_gaps: [u32; 3],
    /// Grid steps since that alignment.
    since_alignment: u32,
    /// The pelvis's heading relative to the thigh's at the session's first standing (the
    /// chain's start), rad.
    first_hip_heading: f64,
    /// End time (s) of the latest set of still blocks a recovery was tried on.
    recovery_tried: f64,
    /// What the chain did with the latest grid frame.
    last_report: StepReport,
    /// Fixed-foot test: exponential mean of the tibia's accelerometer innovation vector,
    /// m/s², sensor frame ([`FOOT_TEST_TAU_S`]).
    foot_vec: [f64; 3],
    /// Consecutive steps with the test above its limit.
    foot_above: u32,
    /// The session's standing level of the test's squared norm, m²/s⁴ (NaN until
    /// measured).
    foot_level2: f64,
    /// The largest fixed-foot test RMS (m/s²) while the model held, after the first
    /// quiet standing (committed as `nis_peak` is).
    foot_peak: f64,
    /// `foot_peak`'s pending values (as `nis_pending`).
    foot_pending: [f64; 2],
    /// Each sensor's own orientation (tibia, thigh, back).
    orientation: [OrientationFilter; 3],
    /// Per sensor: the angle between the chain's and the sensor's own vertical, rad.
    tilt_gap: [f64; 3],
    /// Per sensor: its gap exceeded [`CONSISTENCY_TOL_DEG`] and has not fallen below
    /// [`CONSISTENCY_CLEAR_DEG`] since.
    inconsistent: [bool; 3],
    /// Steps left in the settling hold after a restart at a standing.
    settle_steps: u32,
    /// Per sensor: consecutive grid steps without fresh data.
    sensor_gap: [u32; 3],
    /// Per sensor: steps left before its consistency is checked again after a gap.
    check_hold: [u32; 3],
    /// Per sensor: its own orientation shares the chain's heading (aligned at the last
    /// (re)start; false after a gap, whose restart keeps the heading only up to what the
    /// gap missed).
    aligned: [bool; 3],
    /// Turn keeping, tibia then pelvis: the segment heading (from the sensor's own
    /// orientation, rad) that corresponds to the chain's standing reference.
    turn_base: [f64; 2],
    /// The latest measured turn from the reference, rad.
    turn_delta: [f64; 2],
    /// Steps the kept turn's stance gate has been closed.
    turn_moving: [u32; 2],
    /// The kept turn at the last step its gate was open, rad.
    turn_held: [f64; 2],
    /// The thigh's segment heading when the tibia's base was set, rad (a tibia turn is
    /// kept only when the thigh turned with it).
    thigh_base: f64,
    /// A turn is being kept.
    turned: [bool; 2],
    /// The stance gate (ankle's, hip's) was open at the previous step.
    turn_gate: [bool; 2],
    /// Per sensor: the bias-corrected gyro of its last fresh grid frame, rad/s (a gap's
    /// missed rotation is taken as the mean of it and the first one after the gap).
    last_gyro: [Vector3<f64>; 3],
    /// The mount check ([`MOUNT_MOVE_DEG`]): the tibia sensor's orientation in the thigh
    /// sensor's (their own filters) at the first standing since the last alignment.
    mount_ref: Option<Matrix3<f64>>,
    /// Steps of the current standing and the sum of its rotation vectors from
    /// `mount_ref`, in the thigh's segment frame (rad).
    mount_run: (u32, Vector3<f64>),
    /// The mean rotation of the last standing compared (rad); NaN until one was.
    mount_prev: Vector3<f64>,
    /// Moves found: count, the last one's size (degrees) and grid time (s).
    mount_moves: MountMoves,
    /// A found move waiting to be refitted.
    refit: MountRefit,
    /// The mounts (`R_seg←S`) in use at the last alignment: turns are measured through
    /// them, not through mounts that the chain's accelerometer-bias coupling keeps turning.
    turn_mounts: [Matrix3<f64>; 3],
    /// Per sensor: the compass reference in the frame its orientation shares with the
    /// chain (taken over [`COMPASS_REF_S`] after the first alignment, turned with the
    /// orientation at every later one).
    mag_ref: [Option<MagReference>; 3],
    /// Per sensor: its field at the session's first standing (norm and dip: the trust
    /// test).
    mag_session: [Option<MagReference>; 3],
    /// Per sensor: world-frame field sum (µT) and count while the reference is taken.
    mag_acc: [(Vector3<f64>, u32); 3],
    /// Per sensor: its orientation restarted after a gap (its heading kept only up to
    /// what the gap missed) and waits for a trusted compass reading to get it back.
    mag_snap: [bool; 3],
    /// Counters.
    pub stats: PipelineStats,
}

/// The pelvis's heading relative to the thigh's in `chain`'s joint state, rad.
fn hip_heading_of(chain: &FilterChain) -> f64 {
    hip_heading_at(chain.model(), &chain.state())
}

/// The pelvis's heading relative to the thigh's at joint state `s` of `model`, rad.
fn hip_heading_at(model: &LegModel, s: &imupose_model::kinematics::JointState) -> f64 {
    use imupose_model::kinematics::{chain as forward, pelvis_heading};
    let c = forward(model, s);
    let r = &c.thigh.rotation;
    wrap_angle(pelvis_heading(&c.pelvis) - r[(1, 0)].atan2(r[(0, 0)]))
}

/// `a` (rad) wrapped into [−π, π).
fn wrap_angle(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn steps(seconds: f64) -> u32 {
    (seconds / crate::resample::GRID_DT).round() as u32
}

impl Pipeline {
    /// A pipeline for `config`.
    pub fn new(config: PipelineConfig) -> Pipeline {
        let empty = JointFrame {
            seq: 0,
            time_s: 0.0,
            angles_deg: [0.0; 7],
            velocities_deg_s: [0.0; 7],
            accelerations_deg_s2: [0.0; 7],
            sensor_fresh: [false; 3],
            joint_fresh: [false; 3],
            joint_valid: [false; 3],
            settled: false,
            in_model: true,
            null_reason: [NullReason::None; 3],
            mode: FrameMode::Chain,
            free_angles_deg: [f64::NAN; 7],
        };
        let chain0 = FilterChain::new(config.model, config.tuning);
        Pipeline {
            config,
            resampler: Resampler::new(),
            chain: chain0.clone(),
            still: [StillDetector::new(); 3],
            bias: [[0.0; 3]; 3],
            standing_found: false,
            pending_bias: [[None; 2]; 3],
            pending_standing: None,
            early_done: false,
            pending_early: None,
            out: [empty; OUT_RING],
            out_head: 0,
            out_len: 0,
            seq: 0,
            finishing: false,
            knee: None,
            stale_steps: [0; 3],
            hold_steps: [0; 3],
            invalid: [false; 3],
            nis_mean: [0.0; 3],
            nis_peak: 0.0,
            nis_pending: [0.0; 2],
            out_of_model: None,
            calm_steps: 0,
            snapshots: Box::new([chain0.clone(), chain0]),
            snapshot_age: 0,
            snapshot_own: [(0.0, [0; 3]); 2],
            own_gaps: [0; 3],
            align_gaps: [0; 3],
            first_hip_heading: 0.0,
            since_alignment: 0,
            recovery_tried: f64::NEG_INFINITY,
            last_report: StepReport::default(),
            foot_vec: [0.0; 3],
            foot_above: 0,
            foot_level2: f64::NAN,
            foot_peak: 0.0,
            foot_pending: [0.0; 2],
            orientation: [OrientationFilter::new(); 3],
            tilt_gap: [0.0; 3],
            inconsistent: [false; 3],
            settle_steps: 0,
            sensor_gap: [0; 3],
            check_hold: [0; 3],
            aligned: [false; 3],
            turn_base: [0.0; 2],
            turn_delta: [0.0; 2],
            thigh_base: 0.0,
            turn_moving: [0; 2],
            turn_held: [0.0; 2],
            turned: [false; 2],
            turn_gate: [false; 2],
            last_gyro: [Vector3::zeros(); 3],
            mount_ref: None,
            mount_run: (0, Vector3::zeros()),
            mount_prev: Vector3::repeat(f64::NAN),
            mount_moves: MountMoves::default(),
            refit: MountRefit {
                pending: None,
                score: [0.0; 4],
                steps: 0,
                run: KneeFit::default(),
                reference: KneeFit::default(),
                ready: None,
            },
            turn_mounts: [Matrix3::identity(); 3],
            mag_ref: [None; 3],
            mag_session: [None; 3],
            mag_acc: [(Vector3::zeros(), 0); 3],
            mag_snap: [false; 3],
            stats: PipelineStats::default(),
        }
    }

    /// Live counterpart of the replay pre-pass: after the first quiet standing, collect
    /// bias-corrected tibia/thigh gyro pairs during knee motion, identify the knee's flexion
    /// axis ([`imupose_model::hinge`]) at each of [`ONLINE_KNEE_STAGES`]; with
    /// `set_headings` turn the tibia and thigh mounts that are tilt-aligned (not given
    /// explicitly) about the vertical so the axis is medio-lateral (for the nominal table's
    /// placement), and with `set_axis` make the (possibly oblique) axis the
    /// model's knee hinge. The filters keep their state. Buffers are
    /// allocated here, not per step; each identification runs on the estimator thread
    /// (a few milliseconds, twice per session).
    pub fn enable_online_knee(&mut self, set_headings: bool, set_axis: bool) {
        let cap = ONLINE_KNEE_STAGES[ONLINE_KNEE_STAGES.len() - 1];
        self.knee = Some(Box::new(OnlineKnee {
            tibia: Vec::with_capacity(cap),
            thigh: Vec::with_capacity(cap),
            applied: None,
            stage: 0,
            set_headings,
            set_axis,
        }));
    }

    /// Heading corrections (tibia, thigh; degrees) the online knee-axis identification
    /// applied, once it has identified the axis.
    pub fn online_knee_headings(&self) -> Option<[f64; 2]> {
        self.knee
            .as_ref()
            .and_then(|k| k.applied)
            .map(|a| a.map(f64::to_degrees))
    }

    fn collect_knee(&mut self, m: &Measurement, index: i64) {
        // Settled, and in the model (out of it the gyro pairs are not knee flexion about a
        // fixed foot).
        let collecting = self.settled() && self.out_of_model.is_none();
        let Some(k) = self.knee.as_mut() else { return };
        if k.stage >= ONLINE_KNEE_STAGES.len()
            || !collecting
            || !(m.fresh[0] && m.fresh[1])
            || index % 2 != 0
        {
            return;
        }
        if m.gyro[0].norm() + m.gyro[1].norm() > 0.4 {
            k.tibia.push(m.gyro[0]);
            k.thigh.push(m.gyro[1]);
        }
        if k.tibia.len() < ONLINE_KNEE_STAGES[k.stage] {
            return;
        }
        k.stage += 1;
        let model = *self.chain.model();
        let init = |i: usize| model.mounts[i].rotation.transpose() * Vector3::y();
        let turnable = [self.config.align_tilt[0], self.config.align_tilt[1]];
        if let Some(c) = imupose_model::hinge::identify(&k.tibia, &k.thigh, &init(0), &init(1))
            .and_then(|h| {
                imupose_model::hinge::correct_model(
                    &model,
                    &h,
                    turnable,
                    k.set_headings,
                    k.set_axis,
                )
            })
        {
            self.chain.set_model(c.model);
            let before = k.applied.unwrap_or([0.0; 2]);
            k.applied = Some([before[0] + c.heading[0], before[1] + c.heading[1]]);
        }
    }

    /// The model in use (after any tilt alignment).
    pub fn model(&self) -> &LegModel {
        self.chain.model()
    }

    /// Gyro biases in use, rad/s, per sensor.
    pub fn gyro_bias(&self) -> [[f64; 3]; 3] {
        self.bias
    }

    /// The filters' noise parameters in use.
    pub fn tuning(&self) -> &imupose_model::filters::Tuning {
        &self.config.tuning
    }

    /// The largest mean squared innovation (dimensionless, per dimension,
    /// [`StepReport::residual`]; an episode starts above [`MODEL_NIS_MAX`]) seen while the
    /// model held, after the first quiet standing: how close the run came to an episode.
    /// Committed 0.5–1 s late ([`MODEL_SNAPSHOT_S`]), when the chain copies turn over, so
    /// that the rise of the innovations in the moments before an episode is detected does
    /// not count as motion the model described; the last second of a run is not counted.
    pub fn model_nis_peak(&self) -> f64 {
        self.nis_peak
    }

    /// Accelerometer biases the filters estimate, m/s², per sensor (tibia, thigh, back),
    /// sensor frames ([`FilterChain::accel_bias`]).
    pub fn accel_bias(&self) -> [[f64; 3]; 3] {
        self.chain.accel_bias().map(|b| [b.x, b.y, b.z])
    }

    /// The fixed-foot test now (m/s²: the norm of the tibia's accelerometer innovation
    /// vector averaged over [`FOOT_TEST_TAU_S`]) and the limit above which an episode starts
    /// (m/s²: [`FOOT_TEST_RATIO`] × the session's standing level within
    /// [`FOOT_TEST_LEVEL`]).
    pub fn foot_test(&self) -> (f64, f64) {
        (self.foot_norm2().sqrt(), self.foot_limit())
    }

    /// The largest fixed-foot test RMS (m/s²) seen while the model held, after the first
    /// quiet standing (committed 0.5–1 s late, as [`Pipeline::model_nis_peak`]).
    pub fn foot_test_peak(&self) -> f64 {
        self.foot_peak
    }

    /// Per sensor (tibia, thigh, back): the angle between the chain's vertical and the
    /// sensor's own 6-axis orientation's, degrees (the consistency check).
    pub fn tilt_gap_deg(&self) -> [f64; 3] {
        self.tilt_gap.map(f64::to_degrees)
    }

    /// The sensors' own 6-axis orientations `R_W←S` (tibia, thigh, back), aligned with
    /// the chain at every (re)start.
    pub fn sensor_orientations(&self) -> [Matrix3<f64>; 3] {
        self.orientation.each_ref().map(OrientationFilter::rotation)
    }

    /// The fixed-foot test's squared norm, m²/s⁴.
    fn foot_norm2(&self) -> f64 {
        self.foot_vec.iter().map(|x| x * x).sum()
    }

    fn foot_limit(&self) -> f64 {
        let (lo, hi) = FOOT_TEST_LEVEL;
        let level = if self.foot_level2.is_nan() {
            lo
        } else {
            self.foot_level2.sqrt().clamp(lo, hi)
        };
        FOOT_TEST_RATIO * level
    }

    /// `R_W←S` of each sensor for the chain's joint `state` (through the mounts in use).
    fn chain_sensor_rotations(
        &self,
        state: &imupose_model::kinematics::JointState,
    ) -> [Matrix3<f64>; 3] {
        let c = imupose_model::kinematics::chain(self.chain.model(), state);
        let m = self.chain.mounts_in_use();
        [
            c.shank.rotation * m[0].rotation,
            c.thigh.rotation * m[1].rotation,
            c.pelvis.rotation * m[2].rotation,
        ]
    }

    /// The pelvis's heading relative to the thigh's, rad, from the sensors' own
    /// orientations through `mounts`.
    fn own_hip_heading(&self, mounts: &[imupose_model::kinematics::Mount; 3]) -> f64 {
        let heading = |k: usize| {
            let r = self.orientation[k].rotation() * mounts[k].rotation.transpose();
            r[(1, 0)].atan2(r[(0, 0)])
        };
        wrap_angle(heading(2) - heading(1))
    }

    /// Aligns the sensors' own orientations with the chain's (after a restart).
    fn align_orientations(&mut self) {
        let r = self.chain_sensor_rotations(&self.chain.state());
        for (k, (f, r)) in self.orientation.iter_mut().zip(&r).enumerate() {
            // The compass reference turns with the orientation (the field has not moved;
            // the frame the orientation shares with the chain has).
            match &mut self.mag_ref[k] {
                Some(m) if f.ready() && !self.mag_snap[k] => {
                    let d = r * f.rotation().transpose();
                    m.heading = wrap_angle(m.heading + d[(1, 0)].atan2(d[(0, 0)]));
                }
                _ => {
                    // (none yet, or its heading uncertain since a restart after a gap: the
                    // reference is taken again from here)
                    self.mag_ref[k] = None;
                    self.mag_acc[k] = (Vector3::zeros(), 0);
                    self.mag_snap[k] = false;
                }
            }
            f.reset(r);
        }
        self.inconsistent = [false; 3];
        self.aligned = [true; 3];
        self.align_gaps = self.own_gaps;
        self.since_alignment = 0;
        self.turn_mounts = self.chain.mounts_in_use().map(|m| m.rotation);
        self.turn_base = [0, 2].map(|k| self.segment_heading(k));
        self.thigh_base = self.segment_heading(1);
        self.turn_delta = [0.0; 2];
        self.turned = [false; 2];
        self.chain.set_heading_offsets([0.0; 2]);
        // The copies' own headings as if the orientations had been aligned when each was
        // taken (a recovery then adds the change since this alignment).
        for (own, c) in self.snapshot_own.iter_mut().zip(self.snapshots.iter()) {
            *own = (hip_heading_of(c), self.own_gaps);
        }
        // (the orientations now share the chain's pose: a new stretch of standings)
        self.mount_ref = None;
        self.mount_run = (0, Vector3::zeros());
        self.mount_prev = Vector3::repeat(f64::NAN);
        self.refit.run = KneeFit::default();
    }

    /// Sensor `k`'s segment orientation `R_W←seg` from the sensor's own filter and the
    /// mount in use.
    fn segment_rotation(&self, k: usize) -> Matrix3<f64> {
        self.orientation[k].rotation() * self.chain.mounts_in_use()[k].rotation.transpose()
    }

    /// Heading (rad) of sensor `k`'s segment's anterior axis, from the sensor's own
    /// orientation and the mount of the last alignment (as
    /// [`imupose_model::kinematics::pelvis_heading`] takes the chain's).
    fn segment_heading(&self, k: usize) -> f64 {
        let r = self.orientation[k].rotation() * self.turn_mounts[k].transpose();
        r[(1, 0)].atan2(r[(0, 0)])
    }

    /// The mount check ([`MOUNT_MOVE_DEG`]): at every standing (both stance gates open for
    /// [`MOUNT_CHECK_S`]) the rotation between the tibia's and the thigh's sensors, each
    /// from its own gyro-carried orientation, against the previous standing's. A body that
    /// stands again stands with the same knee, up to its flexion (a relaxed knee) and a
    /// little coupled rotation; a sensor that slipped round the limb or was strapped on
    /// again turns it about the other two axes. Between two alignments only (a restart
    /// aligns the orientations with the chain again, and a move before it is not seen).
    fn check_mounts(&mut self, t: f64) {
        let open = self.chain.standing_still() && self.chain.tibia_standing_still();
        if !open {
            self.mount_run = (0, Vector3::zeros());
            return;
        }
        if self.mount_run.0 >= steps(MOUNT_CHECK_S) {
            // (this standing was compared; nothing more to do until the next one)
            return;
        }
        let q = self.orientation[1].rotation().transpose() * self.orientation[0].rotation();
        let Some(r) = self.mount_ref else {
            self.mount_ref = Some(q);
            return;
        };
        let v = imupose_model::orientation::rotation_vector(&(q * r.transpose()));
        self.mount_run.0 += 1;
        self.mount_run.1 += self.turn_mounts[1] * v;
        if self.mount_run.0 != steps(MOUNT_CHECK_S) {
            return;
        }
        let mean = self.mount_run.1 / f64::from(self.mount_run.0);
        let d = mean - self.mount_prev;
        // (x: the segment's anterior axis, z its long axis; y, the flexion axis, left out)
        let moved = d.x.hypot(d.z).to_degrees();
        let found = moved > self.config.mount_move_deg;
        // (the knee since the last standing compared is the body's if its mounts did not
        // move: the refit's reference)
        if !found {
            let run = self.refit.run;
            self.refit.reference.merge(&run);
        }
        self.refit.run = KneeFit::default();
        if found {
            self.mount_moves.count += 1;
            self.mount_moves.last_deg = moved;
            self.mount_moves.last_time_s = t;
            if self.config.refit_mounts {
                // (a move found while another waits adds to it; the weighing starts again)
                let before = self.refit.pending.map_or(Vector3::zeros(), |p| p.0);
                let knee = self.segment_rotation(1).transpose() * self.segment_rotation(0);
                self.refit.pending = Some((before + Vector3::new(d.x, 0.0, d.z), knee));
                self.refit.score = [0.0; 4];
                self.refit.steps = 0;
            }
        }
        self.mount_prev = mean;
    }

    /// Adds the flexed knee to the refit's run while no move waits; while one does, weighs
    /// its readings ([`REFIT_STEPS`]) and, once the knee has been flexed long enough,
    /// gives the move to the sensor whose reading gives the knee of before (the refitted
    /// model is applied at the next quiet standing, `recover_at_standing`).
    fn weigh_refit(&mut self, fresh: &[bool; 3], knee_rad: f64, t: f64) {
        // (the chain's knee first, which costs nothing: most steps are not flexed, and
        // the own orientations' knee is within a few degrees of it)
        if !(fresh[0] && fresh[1])
            || knee_rad.abs() < (REFIT_FLEXION_DEG - REFIT_PREGATE_DEG).to_radians()
        {
            return;
        }
        let turn = |v: Vector3<f64>| nalgebra::Rotation3::new(v).into_inner();
        let m = self.chain.mounts_in_use().map(|m| m.rotation);
        // The knee R_thigh←tibia from the own orientations (R_S1←S0) through the mounts.
        let q = self.orientation[1].rotation().transpose() * self.orientation[0].rotation();
        let k_as_is = m[1] * q * m[0].transpose();
        let (theta, e) = knee_residual(&k_as_is);
        if theta.abs() < REFIT_FLEXION_DEG.to_radians() {
            return;
        }
        let Some((d, knee)) = self.refit.pending else {
            self.refit.run.add(theta, &e);
            return;
        };
        let Some((a, b)) = self.refit.reference.line() else {
            // (no knee of before to compare with: the move is left as it is)
            self.refit.pending = None;
            self.mount_moves.refits_declined += 1;
            return;
        };
        // Each reading's knee: the mounts as they are, the tibia's turned by
        // R_tibia←thigh·d, the thigh's by −d.
        let d_tibia = knee.transpose() * d;
        // ... and, for a find that was no move, the two own orientations drifted apart in
        // heading (about the world's vertical, which at the standing is the segments' long
        // axis: the same find there, not when flexed).
        let k = [
            k_as_is,
            k_as_is * turn(d_tibia).transpose(),
            turn(-d) * k_as_is,
            m[1] * self.orientation[1].rotation().transpose()
                * turn(Vector3::z() * -d.z)
                * self.orientation[0].rotation()
                * m[0].transpose(),
        ];
        for (sum, k) in self.refit.score.iter_mut().zip(&k) {
            let (theta, e) = knee_residual(k);
            *sum += (e - (a + b * theta)).norm_squared();
        }
        self.refit.steps += 1;
        if self.refit.steps < REFIT_STEPS {
            return;
        }
        self.refit.pending = None;
        let e = self.refit.score;
        let best = (0..4).min_by(|&a, &b| e[a].total_cmp(&e[b])).unwrap_or(0);
        // (a mount's reading must explain the knee clearly better than both readings
        // without a move: a drift the gaps' restarts left is near the tibia's reading)
        // (and a non-finite score names nobody)
        let clear = e[best] <= REFIT_MARGIN.powi(2) * e[0].min(e[3]);
        if best == 0 || best == 3 || !clear {
            self.mount_moves.refits_declined += 1;
            return;
        }
        let k = best - 1;
        let r = if k == 0 { turn(d_tibia) } else { turn(-d) };
        let mut model = self.refit.ready.map_or(*self.chain.model(), |r| r.0);
        model.mounts[k].rotation = r * model.mounts[k].rotation;
        self.refit.ready = Some((model, t));
        self.mount_moves.refits[k] += 1;
    }

    /// Compass readings used and refused so far, per sensor (tibia, thigh, back), when
    /// the compass is on ([`PipelineConfig::compass`]); `None` when it is off.
    pub fn compass_counts(&self) -> Option<([u64; 3], [u64; 3])> {
        self.config
            .compass
            .then_some((self.stats.compass_used, self.stats.compass_refused))
    }

    /// Moves of the tibia or thigh sensor on its segment found so far
    /// ([`MOUNT_MOVE_DEG`]).
    pub fn mount_moves(&self) -> MountMoves {
        self.mount_moves
    }

    /// Turn keeping ([`PipelineConfig::keep_turns`]): measures the tibia's and the
    /// pelvis's turn since the standing reference with the sensors' own orientations and
    /// moves the stance-gated aids' references by it while it is kept.
    fn track_turns(&mut self) {
        let gates = [
            self.chain.tibia_standing_still(),
            self.chain.standing_still(),
        ];
        let (keep, back) = (TURN_KEEP_DEG.to_radians(), TURN_RETURN_DEG.to_radians());
        // A tibia turning over the planted foot turns the extended knee's thigh with it; a
        // tibia sensor whose heading moves alone was re-strapped or slipped.
        let thigh = self.segment_heading(1);
        let mut offsets = [0.0; 2];
        for (i, k) in [(0usize, 0usize), (1, 2)] {
            let h = self.segment_heading(k);
            let mut delta = wrap_angle(h - self.turn_base[i]);
            let open = gates[i];
            if open {
                if !self.turn_gate[i] && !self.turned[i] && delta.abs() <= keep {
                    // A standing begins facing as the reference: what the sensor's heading
                    // gained meanwhile is drift.
                    self.turn_base[i] = h;
                    delta = 0.0;
                    if i == 0 {
                        self.thigh_base = thigh;
                    }
                } else if self.turned[i] && delta.abs() < back {
                    self.turned[i] = false;
                    self.turn_base[i] = h;
                    delta = 0.0;
                    if i == 0 {
                        self.thigh_base = thigh;
                    }
                } else if delta.abs() > keep
                    && (i == 1 || (wrap_angle(thigh - self.thigh_base) - delta).abs() < keep)
                {
                    self.turned[i] = true;
                }
            }
            self.turn_gate[i] = open;
            self.turn_delta[i] = delta;
            // A kept turn acts while the body stands still in it (the sensors' own
            // headings drift through motion: a squat's accelerations tilt them, soft
            // tissue turns them); moving, the offset of the last still step is held for
            // TURN_HOLD_MOVING_S (a fidget), then the turn is let go and the next
            // standing judges again from the reference.
            if self.turned[i] {
                if open {
                    self.turn_moving[i] = 0;
                    self.turn_held[i] = delta;
                } else {
                    self.turn_moving[i] += 1;
                    if self.turn_moving[i] > steps(TURN_HOLD_MOVING_S) {
                        self.turned[i] = false;
                    }
                }
                if self.turned[i] {
                    offsets[i] = self.turn_held[i];
                }
            }
        }
        // (the ankle's reference is its rotation coordinate, about ±z: heading = sign·q₁)
        let sign = imupose_model::kinematics::axes(self.chain.model().side)[0].sign as f64;
        self.chain
            .set_heading_offsets([sign * offsets[0], offsets[1]]);
    }

    /// The free angles (deg): [`imupose_model::kinematics::segment_angles`] of the
    /// sensors' own segment orientations (aligned with the chain at the first standing,
    /// before which nothing asks for them, and at every restart; a gap keeps their
    /// headings); `NaN` for a joint one of whose sensors is not fresh (its orientation
    /// held since its last sample).
    fn free_angles(&self, fresh: &[bool; 3]) -> [f64; 7] {
        let segs = [0, 1, 2].map(|k| self.segment_rotation(k));
        let mut a = imupose_model::kinematics::segment_angles(self.chain.model().side, &segs)
            .map(f64::to_degrees);
        if !(fresh[0] && fresh[1]) {
            a[3] = f64::NAN;
        }
        if !(fresh[1] && fresh[2]) {
            a[4..7].fill(f64::NAN);
        }
        a
    }

    /// The turns being kept, tibia and pelvis, degrees (0 when none).
    pub fn kept_turns_deg(&self) -> [f64; 2] {
        std::array::from_fn(|i| {
            if self.turned[i] {
                self.turn_delta[i].to_degrees()
            } else {
                0.0
            }
        })
    }

    /// What the chain did with the latest grid frame (innovations, gates, clamps).
    pub fn last_report(&self) -> &StepReport {
        &self.last_report
    }

    /// Resampler counters.
    pub fn resample_stats(&self) -> &crate::resample::ResampleStats {
        &self.resampler.stats
    }

    /// Feeds one raw sample; any 200 Hz frames it completes become available to [`pop`](Self::pop).
    /// Returns false if the sample was refused (time going backwards, non-finite values).
    pub fn push(&mut self, s: ImuSample) -> bool {
        if !self.resampler.push(s) {
            return false;
        }
        let k = s.sensor.index();
        let still = self.still[k].push(&s);
        if still {
            self.on_still(k);
        }
        self.early_alignment();
        self.finishing = false;
        self.fill();
        true
    }

    /// End of input: emits the grid points still waiting for lagging sensors (as
    /// [`pop`](Self::pop) takes them).
    pub fn finish(&mut self) {
        self.finishing = true;
        self.fill();
    }

    /// Processes completed grid points while the output ring has room. One sample can
    /// complete many (after all sensors were silent, every grid point of the outage at
    /// once, 200 per second of it): those beyond the ring's room stay in the resampler
    /// until [`pop`](Self::pop) has made room, so no frame is ever overwritten.
    fn fill(&mut self) {
        while self.out_len < OUT_RING {
            let Some(g) = self.resampler.pop(self.finishing) else {
                break;
            };
            self.process(&g);
        }
    }

    /// The oldest frame not yet taken.
    pub fn pop(&mut self) -> Option<JointFrame> {
        if self.out_len == 0 {
            self.fill();
        }
        if self.out_len == 0 {
            return None;
        }
        let f = self.out[self.out_head];
        self.out_head = (self.out_head + 1) % OUT_RING;
        self.out_len -= 1;
        Some(f)
    }

    /// A still window of sensor `k` completed. What it implies (a gyro bias, the first
    /// quiet standing) is queued with the window's end time and applied by
    /// [`apply_pending`](Self::apply_pending) to the first grid frame at or after it, not
    /// now: live, samples of the three sensors arrive interleaved by the ports and the
    /// host, so the grid frames already processed when a window completes differ from a
    /// replay's (time-sorted) order. Applied by grid time, the estimate depends only on
    /// the samples and their times, and a replay of a recording reproduces the live stream.
    fn on_still(&mut self, k: usize) {
        if !self.config.remove_bias && self.standing_found {
            return;
        }
        let Some((t_window, window_g, _)) = self.still[k].latest else {
            return;
        };
        let g = if self.config.bias_over_run {
            self.still[k].latest_run_g
        } else {
            window_g
        };
        if self.config.remove_bias {
            let slots = &mut self.pending_bias[k];
            if slots[1].is_some() {
                // Two already wait (a sensor far ahead of the others): the oldest is due.
                if let Some((_, b)) = take_oldest(slots) {
                    self.bias[k] = b;
                }
            }
            let free = usize::from(slots[0].is_some());
            slots[free] = Some((t_window, g));
            self.stats.bias_updates += 1;
        }
        if self.standing_found {
            return;
        }
        // First quiet standing: all three still within the last window.
        let all_still = self.still.iter().all(|d| {
            d.latest
                .is_some_and(|l| (t_window - l.0).abs() <= BLOCK_S + 1e-9)
        });
        if !all_still {
            return;
        }
        self.standing_found = true;
        // It applies from the end of the latest of the three windows, whichever sensor's
        // sample happened to arrive last.
        let mut t_apply = t_window;
        let mut accel = [Vector3::zeros(); 3];
        for (i, d) in self.still.iter().enumerate() {
            if let Some(l) = d.latest {
                t_apply = t_apply.max(l.0);
                accel[i] = Vector3::from(l.2);
            }
        }
        self.pending_standing = Some((t_apply, accel));
    }

    /// Provisional tilt alignment ([`PipelineConfig::early_tilt`]): before the first quiet
    /// standing, once the latest single block ([`BLOCK_S`]) of every sensor was still and
    /// the three end within one block of each other, align with those blocks' gravity and
    /// restart the filters, so that the frames until the first quiet standing (which
    /// aligns again from the placement as given) do not carry the tilt misplacement. Once;
    /// like the standing, applied from the latest block's end by grid time.
    fn early_alignment(&mut self) {
        if self.standing_found || self.early_done || !self.config.early_tilt {
            return;
        }
        let Some(t) = self
            .still
            .iter()
            .map(|d| d.latest_block.map(|b| b.0))
            .try_fold(f64::NEG_INFINITY, |m, t| t.map(|t| m.max(t)))
        else {
            return;
        };
        if !self
            .still
            .iter()
            .all(|d| d.latest_block.is_some_and(|b| t - b.0 <= BLOCK_S + 1e-9))
        {
            return;
        }
        self.early_done = true;
        let accel = self
            .still
            .each_ref()
            .map(|d| Vector3::from(d.latest_block.map(|b| b.1).unwrap_or([0.0; 3])));
        self.pending_early = Some((t, accel));
    }

    /// The first quiet standing's alignment has been applied to the filters (found and
    /// no longer pending).
    fn settled(&self) -> bool {
        self.standing_found && self.pending_standing.is_none()
    }

    /// Applies the biases, the provisional alignment and the first quiet standing whose
    /// time has come at grid time `t` (s).
    fn apply_pending(&mut self, t: f64) {
        for k in 0..3 {
            let slots = &mut self.pending_bias[k];
            while slots[0].is_some_and(|(tb, _)| tb <= t + 1e-9) {
                if let Some((_, b)) = take_oldest(slots) {
                    self.bias[k] = b;
                }
            }
        }
        if let Some((te, accel)) = self.pending_early
            && te <= t + 1e-9
        {
            self.pending_early = None;
            // Not once the standing itself has been applied (it supersedes this).
            if !self.settled() {
                self.align_and_restart(&accel);
            }
        }
        let Some((ts, accel)) = self.pending_standing else {
            return;
        };
        if ts > t + 1e-9 {
            return;
        }
        self.pending_standing = None;
        self.align_and_restart(&accel);
        if self.config.thigh_heading {
            self.chain.enable_thigh_heading();
        }
    }

    /// Tilt-aligns the placement as given ([`PipelineConfig::model`]) with the mean
    /// specific forces `accel` of a still standing (sensors with
    /// [`PipelineConfig::align_tilt`]) and restarts the filters from their static pose.
    fn align_and_restart(&mut self, accel: &[Vector3<f64>; 3]) {
        use imupose_model::calibration::{
            STANDING_POSTURE_SD, tilt_alignment, tilt_alignment_coupling,
        };
        let mut model = self.config.model;
        // Down the chain: a free mount (nominal, calibrated) aligned fully, an explicit one
        // weighed against the standing posture, one not to align left as it is.
        let sd = std::array::from_fn(|i| {
            if self.config.align_tilt[i] {
                self.config.tilt_sd[i]
            } else {
                0.0
            }
        });
        let mounts = tilt_alignment(&model, accel, sd, STANDING_POSTURE_SD);
        for (m, r) in model.mounts.iter_mut().zip(mounts) {
            m.rotation = r;
        }
        let mut chain = FilterChain::new(model, self.config.tuning);
        if self.config.tuning.accel_bias_sd > 0.0 {
            // The accelerometer bias the filters estimate moves each mount as this
            // alignment would have moved it.
            chain.set_bias_coupling(tilt_alignment_coupling(
                &self.config.model,
                accel,
                sd,
                STANDING_POSTURE_SD,
            ));
        }
        let q = chain.static_pose(accel);
        chain.reset(&q);
        self.snapshots[0].clone_from(&chain);
        self.snapshots[1].clone_from(&chain);
        self.snapshot_age = 0;
        self.first_hip_heading = hip_heading_of(&chain);
        self.chain = chain;
        // (the mounts are measured afresh: so is the knee the refit compares with)
        self.refit.reference = KneeFit::default();
        self.refit.pending = None;
        self.refit.ready = None;
        self.align_orientations();
    }

    /// Watches the filters' innovations for motion the model does not describe (the foot
    /// leaving the ground: walking, a turn, a stumble). An episode starts when one filter's
    /// mean squared innovation ([`MODEL_NIS_MAX`]) is exceeded after the first quiet
    /// standing; its frames are neither fresh nor valid and carry `in_model = false`. It
    /// ends at the next quiet standing ([`Pipeline::recover_at_standing`]), or, if the
    /// innovations calm down (and no joint is at its limit) for [`MODEL_CALM_S`] first,
    /// without a restart; either way the accelerometer biases (which the episode would
    /// otherwise have bent to its motion) are restored from the copy of the chain taken
    /// 0.5–1 s before it was detected. While the model holds, the chain is copied every
    /// [`MODEL_SNAPSHOT_S`].
    fn watch_model(&mut self, rep: &StepReport, t: f64) {
        let alpha = crate::resample::GRID_DT / MODEL_NIS_TAU_S;
        for (m, &v) in self.nis_mean.iter_mut().zip(&rep.residual) {
            let v = if v.is_nan() {
                MODEL_NIS_CAP
            } else {
                v.min(MODEL_NIS_CAP)
            };
            *m += alpha * (v - *m);
        }
        let worst = self.nis_mean.iter().fold(0.0_f64, |a, &b| a.max(b));
        // The fixed-foot test: the tibia's accelerometer innovation (0 while stale).
        // The innovation vector is averaged before its norm is taken: what a tibia turning
        // about a fixed ankle cannot explain persists (a flight's missing gravity, a swing's
        // acceleration), a soft-tissue ring after a heel strike or seat contact (10–50 Hz,
        // zero mean) averages out.
        // Each sample counts at most twice the limit per axis: an impact's spike of one or
        // two samples (a seat contact rang the tibia at 17 g on a realistic body) moves
        // the average by less than the limit, a flight's or a swing's lasting residual
        // takes it over within a few hundredths of a second.
        let a = &rep.innovation[0];
        let cap = 2.0 * self.foot_limit();
        let beta = crate::resample::GRID_DT / FOOT_TEST_TAU_S;
        for (m, &x) in self.foot_vec.iter_mut().zip(&a[3..6]) {
            let x = if x.is_finite() {
                x.clamp(-cap, cap)
            } else {
                cap
            };
            *m += beta * (x - *m);
        }
        let foot2 = self.foot_norm2();
        if !self.settled() {
            return;
        }
        // The session's standing level: quiet standing (the stance gate open) in the model.
        if self.out_of_model.is_none() && self.chain.standing_still() {
            if self.foot_level2.is_nan() {
                self.foot_level2 = foot2;
            } else {
                self.foot_level2 +=
                    crate::resample::GRID_DT / FOOT_LEVEL_TAU_S * (foot2 - self.foot_level2);
            }
        }
        let foot = foot2.sqrt();
        let limit = self.foot_limit();
        self.foot_above = if foot > limit {
            self.foot_above.saturating_add(1)
        } else {
            0
        };
        // (flagged, calm enough to end an episode, quiet enough for a copy of the chain)
        let (flagged, calm, quiet) = match self.config.detector {
            Detector::FixedFoot => (
                self.foot_above >= steps(FOOT_TEST_HOLD_S).max(1),
                foot < limit / 3.0 && worst < MODEL_NIS_MAX,
                foot < limit / 2.0,
            ),
            Detector::Innovation => (
                worst > MODEL_NIS_MAX,
                worst < 0.25 * MODEL_NIS_MAX,
                worst < 0.5 * MODEL_NIS_MAX,
            ),
            Detector::Off => (false, true, true),
        };
        if self.out_of_model.is_some() {
            let clamped = rep.clamped.iter().any(|&c| c);
            let consistent = !self.inconsistent.iter().any(|&x| x);
            self.calm_steps = if calm && !clamped && consistent {
                self.calm_steps + 1
            } else {
                0
            };
            if self.calm_steps >= steps(MODEL_CALM_S) {
                self.chain.restore_accel_bias_of(&self.snapshots[0]);
                self.out_of_model = None;
                self.snapshot_age = 0;
            }
            return;
        }
        if flagged {
            self.out_of_model = Some(t);
            self.calm_steps = 0;
            self.stats.model_episodes += 1;
            self.nis_pending = [0.0; 2];
            self.foot_pending = [0.0; 2];
            return;
        }
        self.nis_pending[0] = self.nis_pending[0].max(worst);
        self.foot_pending[0] = self.foot_pending[0].max(foot);
        self.snapshot_age += 1;
        if self.snapshot_age >= steps(MODEL_SNAPSHOT_S) && quiet {
            let [older, newer] = &mut *self.snapshots;
            older.clone_from(newer);
            newer.clone_from(&self.chain);
            self.snapshot_own[0] = self.snapshot_own[1];
            self.snapshot_own[1] = (
                self.own_hip_heading(&self.chain.mounts_in_use()),
                self.own_gaps,
            );
            self.snapshot_age = 0;
            self.nis_peak = self.nis_peak.max(self.nis_pending[1]);
            self.nis_pending = [0.0, self.nis_pending[0]];
            self.foot_peak = self.foot_peak.max(self.foot_pending[1]);
            self.foot_pending = [0.0, self.foot_pending[0]];
        }
    }

    /// The consistency check: steps each sensor's own 6-axis orientation with this grid
    /// frame's (bias-corrected) signals and compares its vertical with the chain's
    /// ([`CONSISTENCY_TOL_DEG`], hysteresis down to [`CONSISTENCY_CLEAR_DEG`]); with the
    /// compass ([`PipelineConfig::compass`]) each orientation's heading is held by it.
    fn check_consistency(
        &mut self,
        g: &GridFrame,
        m: &Measurement,
        sensor_fresh: &[bool; 3],
        state: &imupose_model::kinematics::JointState,
    ) {
        let settled = self.settled();
        let out_of_model = self.out_of_model.is_some();
        for (k, f) in self.orientation.iter_mut().enumerate() {
            if !sensor_fresh[k] {
                if self.sensor_gap[k] == 0 {
                    self.own_gaps[k] = self.own_gaps[k].wrapping_add(1);
                }
                self.sensor_gap[k] = self.sensor_gap[k].saturating_add(1);
                continue;
            }
            if self.sensor_gap[k] >= steps(REACQUIRE_AFTER_S) {
                // Back after a gap: the body moved meanwhile; the tilt starts again from
                // gravity, the heading is kept, turned by the rotation the gap missed as the
                // rates at its two ends say: the free angles, the mount check and the turn
                // keeping go on with it (a turn held through a drop-out stays kept), the
                // hip's rotation at a re-acquisition leaves a reading across a gap out.
                let missed = (self.last_gyro[k] + m.gyro[k])
                    * (0.5 * f64::from(self.sensor_gap[k]) * crate::resample::GRID_DT);
                f.restart_keeping_heading(&missed);
                self.check_hold[k] = steps(CONSISTENCY_REACQUIRE_S);
                self.aligned[k] = false;
                self.mag_snap[k] = self.mag_ref[k].is_some();
            }
            self.sensor_gap[k] = 0;
            self.check_hold[k] = self.check_hold[k].saturating_sub(1);
            f.step(&m.gyro[k], &m.accel[k], crate::resample::GRID_DT);
            self.last_gyro[k] = m.gyro[k];
            if self.config.compass && g.mag_fresh[k] && f.ready() {
                let b = Vector3::from(g.mag[k]);
                match (self.mag_ref[k], self.mag_session[k]) {
                    (Some(r), Some(sref)) => {
                        // A sensor that restarted after a gap gets its heading back at
                        // once (the correction over one time constant), the others are
                        // held at theirs. In the model only a quiet sensor's reading
                        // corrects (its tilt is right then; through a squat a tilt error
                        // of a degree turns the field's horizontal part by tan(dip) ≈ 2×
                        // as much). Out of the model (walking, stepping) every reading
                        // does: the segments' own orientations are then what is published
                        // and what the next standing re-acquires the hip's rotation from.
                        let quiet = out_of_model
                            || (m.gyro[k].norm() < COMPASS_QUIET_GYRO
                                && (m.accel[k].norm() - imupose_model::kinematics::GRAVITY).abs()
                                    < COMPASS_QUIET_ACCEL);
                        let dt = if self.mag_snap[k] {
                            imupose_model::orientation::MAG_TAU_S
                        } else {
                            crate::resample::GRID_DT
                        };
                        if !quiet && !self.mag_snap[k] {
                            // (moving in the model: not asked)
                        } else if f.correct_heading(&b, &r, &sref, dt) {
                            self.stats.compass_used[k] += 1;
                            if self.mag_snap[k] {
                                self.mag_snap[k] = false;
                                self.aligned[k] = true;
                            }
                        } else {
                            self.stats.compass_refused[k] += 1;
                        }
                    }
                    _ if self.aligned[k] && settled => {
                        // the reference: the mean world-frame field over COMPASS_REF_S after
                        // the first alignment at a standing
                        let acc = &mut self.mag_acc[k];
                        acc.0 += f.world_field(&b);
                        acc.1 += 1;
                        if acc.1 >= steps(COMPASS_REF_S) {
                            let mean = acc.0 / acc.1 as f64;
                            self.mag_ref[k] = MagReference::of_world_field(&mean);
                            if self.mag_session[k].is_none() {
                                self.mag_session[k] = self.mag_ref[k];
                            }
                            *acc = (Vector3::zeros(), 0);
                        }
                    }
                    _ => {}
                }
            }
        }
        if !self.settled() {
            return;
        }
        let r = self.chain_sensor_rotations(state);
        let (tol, clear) = (
            CONSISTENCY_TOL_DEG.to_radians(),
            CONSISTENCY_CLEAR_DEG.to_radians(),
        );
        for k in 0..3 {
            let chain_up = r[k].transpose() * Vector3::z();
            let gap = angle_between(&chain_up, &self.orientation[k].up_in_sensor());
            self.tilt_gap[k] = gap;
            if !sensor_fresh[k] || self.check_hold[k] > 0 {
                // Stale, or restarting after a gap: not checked (staleness has its own rules).
                self.inconsistent[k] = false;
            } else if gap > tol {
                self.inconsistent[k] = true;
            } else if gap < clear {
                self.inconsistent[k] = false;
            }
        }
    }

    /// Ends an episode out of the model at the first quiet standing after it was detected:
    /// one [`BLOCK_S`] block of every sensor still, the three ending within one block of
    /// each other and after the detection, due at grid time `t` (s), and a standing pose
    /// ([`RECOVERY_POSE_MAX_DEG`]; a still seated pose is not one). The chain is
    /// taken from the copy before the episode (its biases, the knee coupling fit, the
    /// model in use kept) and restarted from the static pose of those blocks' gravity, with
    /// that standing as the new reference ([`FilterChain::restart_all`]). A refitted
    /// mount ([`PipelineConfig::refit_mounts`]) is applied at the same standing: a tibia
    /// sensor's by that restart, a thigh sensor's by giving the chain the model with it.
    fn recover_at_standing(&mut self, t: f64) {
        // (a refitted mount restarts the chain the same way, from the standing after it)
        let refit = self.refit.ready;
        let Some(since) = self.out_of_model.or(refit.map(|r| r.1)) else {
            return;
        };
        let mut end = f64::NEG_INFINITY;
        let mut accel = [Vector3::zeros(); 3];
        for (i, d) in self.still.iter().enumerate() {
            match d.latest_block {
                Some((te, a)) if te > since && te <= t + 1e-9 => {
                    end = end.max(te);
                    accel[i] = Vector3::from(a);
                }
                _ => return,
            }
        }
        if end <= self.recovery_tried
            || !self
                .still
                .iter()
                .all(|d| d.latest_block.is_some_and(|b| end - b.0 <= BLOCK_S + 1e-9))
        {
            return;
        }
        // Each set of blocks is tried once.
        self.recovery_tried = end;
        if let Some((model, _)) = refit
            && self.out_of_model.is_none()
            && model.mounts[0] == self.chain.model().mounts[0]
        {
            // A refit of the thigh sensor in the model: the chain goes on, its joint state
            // kept, with the refitted mount (and the turns are measured through it). The
            // thigh's heading in the chain follows the tibia's through the knee's hinge,
            // so the sensor's move had not turned it; a tibia sensor's move turned the
            // whole leg's, and its refit restarts from this standing's pose.
            let old = self.chain.model().mounts.map(|m| m.rotation);
            self.chain.set_model(model);
            for (k, (t, o)) in self.turn_mounts.iter_mut().zip(old).enumerate() {
                *t = model.mounts[k].rotation * o.transpose() * *t;
            }
            self.refit.ready = None;
            return;
        }
        let mut chain = self.snapshots[0].clone();
        let model = refit.map_or(*self.chain.model(), |r| r.0);
        if chain.model() != &model {
            chain.set_model(model);
        }
        let q = chain.static_pose(&accel);
        // Still, but not standing (sitting, a held squat): not the reference to restart
        // from; wait for a standing.
        let limit = RECOVERY_POSE_MAX_DEG.to_radians();
        if [1, 2, 3, 4, 5].iter().any(|&i| q[i].abs() > limit) {
            return;
        }
        let mut q = q;
        // (after a refit the copy's own heading was taken through the old mounts)
        let copy_own = refit.is_none();
        if self.config.consistency
            && let Some(mut ir) = self.hip_rotation_from_sensors(&chain, &q, copy_own)
        {
            // The hip's rotation the gyros measured through the episode, not 0: a patient
            // who walked and stands again need not stand as at first. Hip flexion and
            // adduction are fitted to gravity again with that rotation (the pelvis's tilt
            // depends on it), and the rotation solved again at that pose.
            for _ in 0..2 {
                let q2 = chain.static_pose_with_rotations(&accel, 0.0, ir);
                match self.hip_rotation_from_sensors(&chain, &q2, copy_own) {
                    Some(i2) => {
                        q = q2;
                        ir = i2;
                    }
                    None => break,
                }
            }
            q[6] = ir;
        }
        chain.restart_all(&q);
        self.chain = chain;
        self.align_orientations();
        self.settle_steps = steps(SETTLE_AFTER_RESTART_S);
        self.nis_mean = [0.0; 3];
        self.foot_vec = [0.0; 3];
        if self.out_of_model.take().is_some() {
            self.stats.model_recoveries += 1;
        }
        self.refit.ready = None;
        self.refit.pending = None;
        self.snapshot_age = 0;
    }

    /// The hip's internal rotation (rad) at the static pose `q` (its other coordinates
    /// kept) that gives the pelvis, relative to the thigh, the heading it has now: the
    /// chain's before the episode turned by what the two sensors' own orientations
    /// ([`OrientationFilter`], gyro-integrated through it) measured since, weighed with
    /// their reading since their alignment and the session's first standing (docs/
    /// estimator.md, "The hip's rotation at a re-acquisition"); `None` if it cannot be
    /// solved or lies beyond the hip's rotation limits. Ankle rotation has no such witness
    /// (no foot sensor) and restarts at 0. Without `copy_own` the reading through the
    /// copy's own headings is left out (after a refit they were taken through the old
    /// mounts).
    fn hip_rotation_from_sensors(
        &self,
        chain: &FilterChain,
        q: &[f64; N_JOINTS],
        copy_own: bool,
    ) -> Option<f64> {
        use imupose_model::kinematics::JointState;
        let wrap = wrap_angle;
        // The pelvis's heading relative to the thigh's now, from three readings weighed by
        // their uncertainties (deg, 1σ):
        // - the chain's in the copy taken before the episode, turned by what the sensors'
        //   own orientations measured since: off by the chain's error then
        //   (HIP_HEADING_COPY_SD_DEG);
        // - the own orientations' alone, as aligned with the chain at the latest restart:
        //   off by their gyro drift since (OWN_HEADING_DRIFT_DEG_PER_S, growing with the
        //   time in the model; minutes of squats carry degrees);
        // - the session's first standing's: a patient who stands again stands with the
        //   hip's rotation of before within STANDING_HIP_ROTATION_SD_DEG.
        // An orientation with a gap since missed the rotation in it (a drop-out through a
        // walk's turn misses tens of degrees; its restart keeps only an estimate of it):
        // its readings are not taken, and after such a gap since the alignment the
        // chain's own heading is suspect (CHAIN_HEADING_AFTER_GAP_SD_DEG).
        let now = self.own_hip_heading(&chain.mounts_in_use());
        let copy = hip_heading_of(&self.snapshots[0]);
        let (own0, gaps0) = self.snapshot_own[0];
        let unbroken = |gaps: &[u32; 3]| gaps[1..] == self.own_gaps[1..];
        // (after a gap since the alignment the turn keeping took the gap's missed rotation
        // from the rates at its ends: the chain's heading is less sure)
        let sd_copy = if unbroken(&self.align_gaps) {
            HIP_HEADING_COPY_SD_DEG
        } else {
            CHAIN_HEADING_AFTER_GAP_SD_DEG
        };
        // (offset from the copy, variance)
        let mut readings = [(0.0, 0.0); 3];
        readings[0] = (
            wrap(self.first_hip_heading - copy).to_degrees(),
            STANDING_HIP_ROTATION_SD_DEG.powi(2),
        );
        let mut n = 1;
        if copy_own && unbroken(&gaps0) {
            readings[n] = (wrap(now - own0).to_degrees(), sd_copy.powi(2));
            n += 1;
        }
        if unbroken(&self.align_gaps) {
            let drift = OWN_HEADING_DRIFT_DEG_PER_S
                * f64::from(self.since_alignment)
                * crate::resample::GRID_DT;
            readings[n] = (wrap(now - copy).to_degrees(), drift.powi(2));
            n += 1;
        }
        let (sw, swx) = readings[..n].iter().fold((0.0, 0.0), |(sw, swx), &(x, v)| {
            (sw + 1.0 / v.max(1e-12), swx + x / v.max(1e-12))
        });
        let measured = wrap(copy + (swx / sw).to_radians());
        let model = chain.model();
        let rel = |q6: f64| {
            let mut js = JointState {
                q: *q,
                ..JointState::default()
            };
            js.q[6] = q6;
            hip_heading_at(model, &js)
        };
        let mut q6 = 0.0;
        for _ in 0..6 {
            let f = wrap(rel(q6) - measured);
            let d = (rel(q6 + 1e-6) - rel(q6 - 1e-6)) / 2e-6;
            if !d.is_finite() || d.abs() < 1e-3 {
                return None;
            }
            q6 -= f / d;
        }
        let (lo, hi) = ANATOMICAL_LIMITS_DEG[6];
        (wrap(rel(q6) - measured).abs() < 1e-6 && q6.to_degrees() > lo && q6.to_degrees() < hi)
            .then_some(q6)
    }

    fn process(&mut self, g: &GridFrame) {
        self.since_alignment = self.since_alignment.saturating_add(1);
        self.apply_pending(g.time_s);
        self.recover_at_standing(g.time_s);
        // A joint's inputs: its sensor and every sensor upstream of it.
        let inputs = [
            g.fresh[0],
            g.fresh[0] && g.fresh[1],
            g.fresh[0] && g.fresh[1] && g.fresh[2],
        ];
        let mut m = Measurement {
            gyro: [Vector3::zeros(); 3],
            accel: [Vector3::zeros(); 3],
            fresh: inputs,
        };
        for i in 0..3 {
            m.gyro[i] = Vector3::from(g.gyro[i]) - Vector3::from(self.bias[i]);
            m.accel[i] = Vector3::from(g.accel[i]);
        }
        // Inputs back after a gap: re-acquire (a long gap restarts that filter alone from
        // the static pose of the current accelerometers).
        let mut static_q = None;
        for (j, &input) in inputs.iter().enumerate() {
            if !input {
                continue;
            }
            let gap = self.stale_steps[j];
            if gap >= steps(REINIT_AFTER_S) {
                let q = *static_q.get_or_insert_with(|| self.chain.static_pose(&m.accel));
                self.chain.restart_filter(j, &q);
                self.stats.reacquired[j] += 1;
            }
            if gap >= steps(REACQUIRE_AFTER_S) {
                self.hold_steps[j] = steps(REACQUIRE_HOLD_S);
            }
            self.stale_steps[j] = 0;
        }
        self.collect_knee(&m, g.index);
        let rep: StepReport = self.chain.step(&m);
        for i in 0..3 {
            self.stats.rejected[i] += rep.rejected[i] as u64;
            self.stats.clamped[i] += rep.clamped[i] as u64;
        }
        self.watch_model(&rep, g.time_s);
        self.last_report = rep;
        // Stale inputs: the prediction coasts to a stop.
        if !(inputs[0] && inputs[1] && inputs[2]) {
            let mut factor = [1.0; 3];
            let decay = (-crate::resample::GRID_DT / STALE_RATE_TAU_S).exp();
            for j in 0..3 {
                if !inputs[j] {
                    self.stale_steps[j] = self.stale_steps[j].saturating_add(1);
                    factor[j] = if self.stale_steps[j] >= steps(STALE_RATE_ZERO_S) {
                        0.0
                    } else {
                        decay
                    };
                }
            }
            self.chain.damp_rates(factor);
        }
        let s = self.chain.state();
        // (after the damping, which changes rates only: the check reads orientations)
        self.check_consistency(g, &m, &g.fresh, &s);
        let settled = self.settled();
        if settled && self.config.keep_turns {
            self.track_turns();
        }
        if settled && self.out_of_model.is_none() {
            self.check_mounts(g.time_s);
            self.weigh_refit(&g.fresh, s.q[3], g.time_s);
        }
        // (only where they are published: out of the model)
        let free_angles_deg = if settled && self.out_of_model.is_some() {
            self.free_angles(&g.fresh)
        } else {
            [f64::NAN; 7]
        };
        let (a, v, acc) = contract_angles(self.chain.model(), &s);
        let deg = |x: [f64; N_JOINTS]| -> [f64; 7] { x.map(f64::to_degrees) };
        let angles_deg = deg(a);
        let in_model = self.out_of_model.is_none();
        self.stats.out_of_model_frames += u64::from(!in_model);
        let mut joint_fresh = [false; 3];
        let mut joint_valid = [false; 3];
        let mut null_reason = [NullReason::None; 3];
        let mut upstream = true;
        for j in 0..3 {
            let within = JOINT_ANGLES[j].clone().all(|i| {
                let (lo, hi) = ANATOMICAL_LIMITS_DEG[i];
                angles_deg[i] >= lo - 1e-9 && angles_deg[i] <= hi + 1e-9
            });
            let ok = inputs[j]
                && rep.updated[j]
                && !rep.clamped[j]
                && within
                && self.hold_steps[j] == 0
                && in_model;
            upstream &= ok;
            joint_fresh[j] = upstream;
            // (stale inputs, or re-acquiring after them: the chain holds or converges
            // while its other sensors move on; staleness has its own rules)
            let checkable = inputs[j] && self.hold_steps[j] == 0;
            self.hold_steps[j] = self.hold_steps[j].saturating_sub(u32::from(inputs[j]));
            // Not valid from 1 s of stale inputs until re-acquired (inputs back, hold over).
            if self.stale_steps[j] >= steps(INVALID_AFTER_S) {
                self.invalid[j] = true;
            } else if inputs[j] && self.hold_steps[j] == 0 {
                self.invalid[j] = false;
            }
            // Out of the model nothing is valid: the stream sends null, not a 130° hip;
            // nor is a joint whose sensors' own orientations disagree with the chain.
            let inconsistent = self.config.consistency
                && self.settled()
                && checkable
                && self.inconsistent[..=j].iter().any(|&x| x);
            null_reason[j] = if self.invalid[j] {
                NullReason::Stale
            } else if !in_model {
                NullReason::OutOfModel
            } else if inconsistent {
                NullReason::Inconsistent
            } else if self.settle_steps > 0 {
                NullReason::Settling
            } else {
                NullReason::None
            };
            if null_reason[j] == NullReason::Inconsistent {
                self.stats.inconsistent_frames[j] += 1;
            }
            joint_valid[j] = null_reason[j] == NullReason::None;
        }
        self.settle_steps = self.settle_steps.saturating_sub(1);
        let frame = JointFrame {
            seq: self.seq,
            time_s: g.time_s,
            angles_deg,
            velocities_deg_s: deg(v),
            accelerations_deg_s2: deg(acc),
            sensor_fresh: g.fresh,
            joint_fresh,
            joint_valid,
            settled: self.settled(),
            in_model,
            null_reason,
            mode: if !in_model && free_angles_deg[3].is_finite() {
                FrameMode::Free
            } else {
                FrameMode::Chain
            },
            free_angles_deg,
        };
        self.seq += 1;
        self.stats.frames += 1;
        if self.out_len == OUT_RING {
            self.out_head = (self.out_head + 1) % OUT_RING;
            self.out_len -= 1;
            self.stats.output_overflow += 1;
        }
        self.out[(self.out_head + self.out_len) % OUT_RING] = frame;
        self.out_len += 1;
    }
}

#[cfg(test)]
mod tests {
    use crate::runner::run_offline;
    use crate::{Placement, Recipe, RecipeOptions};
    use imupose_model::anthropometrics::nominal_model;
    use imupose_model::kinematics::Side;
    use imupose_sim::{Misplacement, SensorErrors, SimConfig, SimSession};

    /// Knee flexion error (deg) of each frame, with its time and `settled` flag.
    fn knee_errors(sim: &SimSession, early_tilt: bool) -> Vec<(f64, bool, f64)> {
        let recipe = Recipe::new(
            &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
            &RecipeOptions {
                early_tilt,
                ..RecipeOptions::default()
            },
        );
        let t0 = sim.truth[0].0;
        let mut out = Vec::new();
        run_offline(&recipe, &sim.recording, |f| {
            let i = ((f.time_s - t0) * 200.0).round() as usize;
            let truth = sim.truth[i.min(sim.truth.len() - 1)].1[3].to_degrees();
            out.push((f.time_s, f.settled, f.angles_deg[3] - truth));
        });
        out
    }

    /// Exact signals of a hinge knee with the thigh sensor turned on the skin (about the
    /// medio-lateral axis, ±10°, and the other tilts ±4°): tilt alignment removes it at the
    /// first quiet standing (1.5 s); before that the nominal mount reads it as knee
    /// flexion one to one, unless the first still half second aligns it provisionally.
    /// After the first quiet standing both runs are the same, bit for bit.
    #[test]
    fn early_tilt_alignment_removes_the_misplacement_before_the_first_standing() {
        let mut misplacement = Misplacement::NONE;
        misplacement.orientation[1] = [0.0, 4f64.to_radians(), 10f64.to_radians()];
        misplacement.orientation[0] = [0.0, 4f64.to_radians(), 4f64.to_radians()];
        for side in [Side::Right, Side::Left] {
            // the first seed whose thigh sensor sits more than 6° off its nominal tilt
            let sim = (1..)
                .map(|seed| {
                    SimSession::generate(&SimConfig {
                        seed,
                        side,
                        misplacement,
                        errors: SensorErrors::IDEAL,
                        standing_offset_sd: 0.0,
                        ..SimConfig::default()
                    })
                })
                .find(|sim| {
                    let nominal = nominal_model(&sim.measures, side).mounts[1].rotation;
                    let off = nominal * sim.model.mounts[1].rotation.transpose();
                    ((off.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos() > 6f64.to_radians()
                })
                .unwrap();
            let late = knee_errors(&sim, false);
            let early = knee_errors(&sim, true);
            assert_eq!(late.len(), early.len());
            let window = |e: &[(f64, bool, f64)]| {
                e.iter()
                    .filter(|f| f.0 > 0.6 && !f.1)
                    .map(|f| f.2.abs())
                    .fold(0.0, f64::max)
            };
            let n_window = early.iter().filter(|f| f.0 > 0.6 && !f.1).count();
            let (w_late, w_early) = (window(&late), window(&early));
            assert!(
                n_window > 100,
                "{side:?}: {n_window} frames before settling"
            );
            assert!(w_late > 2.0, "{side:?}: without it {w_late:.2} deg");
            assert!(w_early < 0.2, "{side:?}: with it {w_early:.3} deg");
            for (a, b) in late.iter().zip(&early) {
                if a.1 {
                    assert!(b.1 && a.2 == b.2, "{side:?}: settled frames differ");
                }
            }
            eprintln!(
                "{side:?}: knee flexion error before the first standing, worst {w_late:.2} -> {w_early:.3} deg ({n_window} frames)"
            );
        }
    }

    /// The restart at the standing after a walk takes the chain from the copy made before
    /// the walk, but the model in use at the restart (the online knee stage or a tilt
    /// alignment may have changed it since the copy): here the thigh mount turned by 2°
    /// during the walk stays turned.
    #[test]
    fn a_restart_keeps_the_model_in_use_not_the_copys() {
        let sim = SimSession::generate(&SimConfig {
            squats: 2,
            ..SimConfig::default()
        });
        let (samples, _, _) = sim.with_walk(4.0, 1.57, 3.0);
        let recipe = Recipe::new(
            &Placement::nominal(nominal_model(&sim.measures, sim.config.side)),
            &RecipeOptions::default(),
        );
        let mut p = super::Pipeline::new(recipe.pipeline_config());
        let mut changed = None;
        for s in &samples {
            p.push(*s);
            while p.pop().is_some() {}
            if changed.is_none() && p.out_of_model.is_some() {
                let mut m = *p.chain.model();
                let turn = nalgebra::Rotation3::from_axis_angle(
                    &nalgebra::Vector3::z_axis(),
                    2f64.to_radians(),
                );
                m.mounts[1].rotation = turn.into_inner() * m.mounts[1].rotation;
                assert_ne!(&m, p.snapshots[0].model());
                p.chain.set_model(m);
                changed = Some(m);
            }
        }
        p.finish();
        while p.pop().is_some() {}
        assert_eq!(p.stats.model_episodes, 1, "{:?}", p.stats);
        assert_eq!(p.stats.model_recoveries, 1, "{:?}", p.stats);
        assert_eq!(p.model(), &changed.expect("an episode"));
    }
}

#[cfg(test)]
mod bias_run_tests {
    use super::*;
    use crate::types::SensorId;

    /// 20 s of a still sensor with gyro bias `b` and a postural sway about one axis (a
    /// bounded angle of ±0.3° at 0.35 Hz, so its rate peaks at 13 mrad/s), 100 Hz: the
    /// worst bias error over the still windows after the first 5 s, rad/s, for the latest
    /// window alone and for the run.
    fn worst_errors() -> (f64, f64) {
        let b = [0.004, -0.002, 0.003];
        let mut d = StillDetector::new();
        let (mut window, mut run) = (0.0_f64, 0.0_f64);
        for i in 0..2000 {
            let t = i as f64 * 0.01;
            let w = 0.3_f64.to_radians() * 2.2 * (2.2 * t).cos();
            let s = ImuSample {
                sensor: SensorId::Tibia,
                time_s: t,
                gyro: [b[0], b[1] + w, b[2]],
                accel: [9.81, 0.0, 0.0],
                mag: None,
            };
            if d.push(&s) && t > 5.0 {
                let (_, g, _) = d.latest.unwrap();
                let e = |m: [f64; 3]| (0..3).map(|j| (m[j] - b[j]).abs()).fold(0.0, f64::max);
                window = window.max(e(g));
                run = run.max(e(d.latest_run_g));
            }
        }
        (window, run)
    }

    #[test]
    fn the_run_mean_removes_most_of_the_sway_from_the_bias() {
        let (window, run) = worst_errors();
        eprintln!("worst bias error: window {window:.5}, run {run:.5} rad/s");
        // the window's mean rate carries up to Δθ/1.5 s of the sway
        assert!(window > 2e-3, "window error {window} rad/s");
        assert!(
            run < window / 3.0,
            "run {run} against window {window} rad/s"
        );
    }

    #[test]
    fn a_movement_starts_a_new_run() {
        let mut d = StillDetector::new();
        let mut push = |t: f64, g: [f64; 3]| {
            d.push(&ImuSample {
                sensor: SensorId::Tibia,
                time_s: t,
                gyro: g,
                accel: [9.81, 0.0, 0.0],
                mag: None,
            })
        };
        // 5 s still at bias 0.01, 1 s of motion, 5 s still at bias 0.02 (a new run)
        for i in 0..500 {
            push(i as f64 * 0.01, [0.01, 0.0, 0.0]);
        }
        for i in 500..600 {
            push(i as f64 * 0.01, [0.0, 1.0, 0.0]);
        }
        for i in 600..1100 {
            push(i as f64 * 0.01, [0.02, 0.0, 0.0]);
        }
        assert!(
            (d.latest_run_g[0] - 0.02).abs() < 1e-9,
            "{:?}",
            d.latest_run_g
        );
    }

    /// The pipeline takes the run's mean by default and the latest window's with
    /// `bias_over_run` off (`evaluate --bias-window-only`): three sensors standing still
    /// for 20 s, each with its bias and the sway of [`worst_errors`]; the bias in use at the
    /// end is off by less than 1.5 mrad/s with the run, by more than 2 with the window.
    #[test]
    fn the_pipeline_uses_the_run_or_the_window_as_configured() {
        let b = [
            [0.004, -0.002, 0.003],
            [-0.003, 0.001, 0.002],
            [0.002, 0.003, -0.001],
        ];
        let run = |over_run: bool| {
            let model = imupose_model::anthropometrics::nominal_model(
                &imupose_model::anthropometrics::BodyMeasures::from_height(
                    1.75,
                    imupose_model::anthropometrics::Sex::Male,
                ),
                imupose_model::kinematics::Side::Right,
            );
            let recipe = crate::Recipe::new(
                &crate::Placement::nominal(model),
                &crate::RecipeOptions {
                    bias_over_run: over_run,
                    ..crate::RecipeOptions::default()
                },
            );
            let mut p = Pipeline::new(recipe.pipeline_config());
            let mut worst = 0.0_f64;
            for i in 0..2000 {
                let t = i as f64 * 0.01;
                let w = 0.3_f64.to_radians() * 2.2 * (2.2 * t).cos();
                for (k, sensor) in [SensorId::Tibia, SensorId::Thigh, SensorId::Back]
                    .into_iter()
                    .enumerate()
                {
                    // gravity along each sensor's nominal up, so the pose is the standing
                    let up = model.mounts[k].rotation.transpose() * Vector3::z() * 9.81;
                    p.push(ImuSample {
                        sensor,
                        time_s: t + 0.001 * k as f64,
                        gyro: [b[k][0], b[k][1] + w, b[k][2]],
                        accel: [up.x, up.y, up.z],
                        mag: None,
                    });
                }
                while p.pop().is_some() {}
                if t > 10.0 {
                    for (got, want) in p.gyro_bias().iter().zip(&b) {
                        for (g, w) in got.iter().zip(want) {
                            worst = worst.max((g - w).abs());
                        }
                    }
                }
            }
            worst
        };
        let (with_run, with_window) = (run(true), run(false));
        eprintln!("worst bias error after 10 s: run {with_run:.5}, window {with_window:.5} rad/s");
        assert!(with_run < 1.5e-3, "run {with_run} rad/s");
        assert!(with_window > 2e-3, "window {with_window} rad/s");
    }
}

#[cfg(test)]
mod refit_tests {
    use super::*;
    use nalgebra::Rotation3;

    fn rot(v: Vector3<f64>) -> Matrix3<f64> {
        Rotation3::new(v).into_inner()
    }

    /// A knee that flexes about y with a coupled rotation about the tibia's long axis: the
    /// residual gives the flexion back and the coupling as the rotation outside it.
    #[test]
    fn the_knee_residual_splits_flexion_from_the_rest() {
        for deg in [-80.0_f64, -35.0, 0.0, 40.0, 75.0] {
            let theta = deg.to_radians();
            let psi = 0.1 * theta;
            let k = rot(Vector3::y() * theta) * rot(Vector3::z() * psi);
            let (t, e) = knee_residual(&k);
            assert!((t - theta).abs() < 1e-9, "{t} against {theta}");
            assert!((e - Vector3::z() * psi).norm() < 1e-9, "{e:?} at {deg}°");
        }
    }

    /// The straight-line fit gives the line back, and nothing until it has enough steps
    /// over a wide enough range of flexion.
    #[test]
    fn the_knee_fit_is_a_line_over_enough_flexion() {
        let line = |t: f64| Vector3::new(0.01 + 0.05 * t, 0.0, -0.02 + 0.1 * t);
        let mut f = KneeFit::default();
        for i in 0..REFIT_STEPS - 1 {
            let t = 0.6 + 0.6 * f64::from(i) / f64::from(REFIT_STEPS);
            f.add(t, &line(t));
        }
        assert!(f.line().is_none(), "too few steps");
        let mut g = KneeFit::default();
        g.add(1.2, &line(1.2));
        f.merge(&g);
        let (a, b) = f.line().expect("enough steps");
        let at = a + b * 0.9;
        assert!((at - line(0.9)).norm() < 1e-9, "{at:?}");
        let mut narrow = KneeFit::default();
        for _ in 0..2 * REFIT_STEPS {
            narrow.add(1.0, &line(1.0));
        }
        assert!(narrow.line().is_none(), "one flexion only");
    }

    /// The two readings of a move at a standing give the same knee, and flexed they part:
    /// the thigh sensor turned by δ about the thigh's long axis, read as the tibia's, turns
    /// the knee's axis by about 2·sin(θ/2)·δ.
    #[test]
    fn a_move_in_the_wrong_mount_turns_the_flexed_knee() {
        let delta = Vector3::new(0.0, 0.0, 8f64.to_radians());
        // the knee through the thigh sensor's old mount: R_thigh←tibia seen = Rot(−δ)·K
        let seen = |theta: f64| rot(-delta) * rot(Vector3::y() * theta);
        // the check's d (thigh segment frame) is −δ; the two readings' knees
        let d = -delta;
        let thigh = |k: Matrix3<f64>| rot(-d) * k;
        let tibia = |k: Matrix3<f64>| k * rot(d).transpose();
        let upright = seen(0.0);
        assert!((thigh(upright) - tibia(upright)).norm() < 1e-12);
        let theta = 70f64.to_radians();
        let (_, right) = knee_residual(&thigh(seen(theta)));
        let (_, wrong) = knee_residual(&tibia(seen(theta)));
        assert!(right.norm() < 1e-9, "{right:?}");
        let expect = 2.0 * (theta / 2.0).sin() * delta.norm();
        assert!(
            (wrong.norm() - expect).abs() < 0.05 * expect,
            "{} against {expect}",
            wrong.norm()
        );
    }
}
