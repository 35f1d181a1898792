//! The three chained EKFs of algorithm.md §4: ankle (tibia sensor, q₁..q₃), knee (thigh
//! sensor, q₄, the ankle posterior as fixed input) and hip (back sensor plus the virtual
//! yaw sensor, q₅..q₇, ankle and knee posteriors as fixed inputs).
//!
//! The virtual yaw sensor (pelvis heading → its standing value) and an ankle counterpart
//! (tibial heading → its standing value) are firm only while a stance gate is open: every
//! gyro norm small and the knee near its standing flexion for a short run of steps (quiet
//! standing between repetitions); during motion the headings come from the gyros, the
//! pelvis' held weakly at the top of each squat (the knee near its standing flexion) and
//! hardly at all with the knee flexed, where a real pelvis turns.
//!
//! The knee filter can also carry the knee's two secondary rotations (Grood–Suntay tibial
//! internal rotation and adduction, [`crate::kinematics::knee_secondary_axes`]) as states,
//! so that the thigh's orientation, and with it the hip angles, follow the thigh sensor
//! instead of a hinge model ([`KneeModel::Secondary`], docs/estimator.md). Their prior is a
//! pseudo-measurement per step: tibial rotation `≈ k_IR · g(θ)` (Walker-shaped coupling to
//! flexion, `g(0) = 0`, `g(90°) = 1`) and adduction `≈ 0`, each with a standard deviation
//! `σ` that the filter accumulates over a time constant `τ` (per-step noise `σ·√(τ/Δt)`),
//! and physiological bounds.
//!
//! Joint coordinates are those of [`crate::kinematics`] (rad); limits are anatomical
//! (§1.4) converted with the signs `s_i`. Nothing here allocates.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::ekf::{CHI2_999, DT, Ekf, UpdateOutcome};
use crate::kinematics::{
    FrameState, JointAxis, JointState, LegModel, Mount, N_JOINTS, SIGNS, knee_secondary_axes,
    pelvis_frame, pelvis_heading, pelvis_heading_derivative, shank_frame, signals_jacobian,
    thigh_frame, thigh_frame_gs,
};

/// Noise parameters of the three filters (algorithm.md §4.2, §4.3, §4.7).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tuning {
    /// Process-noise density of the white-noise-jerk model per filter (ankle, knee, hip),
    /// rad/s^2.5.
    pub sigma_jerk: [f64; 3],
    /// Gyro measurement noise per filter (ankle, knee, hip), rad/s.
    pub sigma_gyro: [f64; 3],
    /// Accelerometer measurement noise per filter (ankle, knee, hip), m/s².
    pub sigma_acc: [f64; 3],
    /// Virtual yaw sensor noise (pelvis heading → its standing value) per 200 Hz step while
    /// the subject stands still and upright (the stance gate: [`Tuning::still_gyro`],
    /// [`Tuning::still_flexion`], [`Tuning::still_steps`]; the test protocol returns to quiet
    /// standing facing the start direction), rad. 0.75 rad: within ±3° over 1 s of
    /// standing. During motion [`Tuning::sigma_yaw_moving`] applies instead.
    pub sigma_yaw: f64,
    /// Virtual yaw sensor noise per step while the subject moves with the knee flexed
    /// (stance gate closed, outside [`Tuning::sigma_yaw_upright`]'s band), rad.
    /// A single-leg squat turns the pelvis by a few degrees: an always-on σ of 0.15 rad
    /// (±0.6° per second) forced that turn onto the hip's internal rotation, and 0.75 rad
    /// (±3° per second) still cost ≈ 0.8° of hip rotation on exact signals
    /// (docs/estimator.md). During motion the heading comes from the gyros and, with the
    /// hip flexed, from gravity in the back sensor; the default 10 rad (±40° over 1 s)
    /// only bounds a runaway drift. (2 rad, ±8° over 1 s, the default until 2026-12-21,
    /// was chosen on a simulator whose pelvis barely turned: on bodies whose pelvis turns
    /// with the leg by 10–12° per squat, as real pelvises turn by 4–8° each way, it put
    /// 2° of hip rotation into the estimate, docs/estimator.md "The pelvis turns".)
    pub sigma_yaw_moving: f64,
    /// Virtual yaw sensor noise per step while the subject moves upright (stance gate
    /// closed, the knee within [`Tuning::still_flexion`] of its standing flexion: the top
    /// of each squat, where the pelvis faces as it stood, however it turned at the depth),
    /// rad; infinite: [`Tuning::sigma_yaw_moving`] there too. Default 1 rad (±5° over 1 s
    /// at the tops): it bounds the heading's drift through squats without a quiet standing
    /// between them (a 10-minute run of 170 squats: hip IR 4.7° → 2.5°) and costs little
    /// where the pelvis turns with each squat (docs/estimator.md, "The pelvis turns").
    pub sigma_yaw_upright: f64,
    /// Initial standard deviations of angle (rad), rate (rad/s) and acceleration (rad/s²).
    pub p0_sigma: [f64; 3],
    /// Consecutive gated updates after which a filter accepts the measurement anyway.
    pub max_rejects: u32,
    /// How the knee filter represents the knee.
    pub knee_model: KneeModel,
    /// Process-noise density of the knee's secondary rotations, rad/s^2.5.
    pub sigma_jerk_knee2: f64,
    /// Prior of the secondary rotations around their coupling curve: standard deviation
    /// (IR, Add), rad.
    pub knee2_prior_sigma: [f64; 2],
    /// Time constant over which the prior accumulates, s.
    pub knee2_prior_tau: f64,
    /// Prior tibial internal rotation at 90° flexion, rad (coupling gain k_IR): the start
    /// value of the online fit ([`Tuning::learn_knee_ir_gain`], default), or the fixed
    /// gain without it. Default 0: knees differ (5–20° by 90°, knee-kinematics.md), and a
    /// fixed 15° (Walker et al. 1988) cost accuracy on subjects with less rotation
    /// (docs/estimator.md).
    pub knee_ir_gain: f64,
    /// Stance gate: every (bias-corrected) gyro norm below this, rad/s.
    pub still_gyro: f64,
    /// Stance gate: estimated flexion within this of its standing value, rad: the knee's
    /// for the hip's gate, the ankle's for the ankle's.
    pub still_flexion: f64,
    /// Stance gate: both conditions held for this many consecutive steps.
    pub still_steps: u32,
    /// Ankle internal rotation → its standing value while the stance gate is open (the
    /// foot does not move, so standing upright again the tibia faces as it stood): σ per
    /// step, rad (0.3: ±1.2° over 1 s); infinite switches it off.
    pub sigma_ankle_yaw_still: f64,
    /// Learn the coupling gain k_IR online (the prior's gain starts at
    /// [`Tuning::knee_ir_gain`]): a recursive least-squares fit, with forgetting over
    /// [`KNEE_GAIN_TAU_S`], of the knee filter's tibial rotation against `g(θ)` while the
    /// knee is flexed beyond 15°, clamped to [`KNEE2_LIMITS_DEG`]'s IR range.
    pub learn_knee_ir_gain: bool,
    /// Prior standard deviation of each accelerometer's bias, per sensor axis, m/s²: each
    /// filter carries its sensor's bias as three random-walk states, and the bias moves the
    /// sensor's mount as re-aligning its tilt with the corrected accelerometer would
    /// ([`FilterChain::set_bias_coupling`]). 0 switches the estimate off. Default 20 mg
    /// (0.196 m/s²): algorithm.md §9.3's constant bias of consumer MEMS of the 3-Space class.
    /// The thigh sensor's component along the knee axis starts at a prior of 0 (its random
    /// walk only): with the mount turn it implies, it is a second explanation of the knee's
    /// adduction, which the knee filter carries as a state under a prior that makes the bias
    /// the cheaper one (exact signals of a Walker knee: it took up 9 mg and put 0.3° into
    /// hip adduction, docs/estimator.md).
    pub accel_bias_sd: f64,
    /// Rate density of the accelerometer bias random walk, m/s²/√s. Default 0.1 mg/√s
    /// (algorithm.md §9.3).
    pub accel_bias_walk: f64,
}

/// One g, m/s² (the milli-g of sensor data sheets: 1 mg = 9.806 65e-3 m/s²).
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// Bound of the accelerometer bias estimates, in prior standard deviations
/// ([`Tuning::accel_bias_sd`]): 5σ (100 mg at the default) is no longer a bias but a fault.
pub const ACCEL_BIAS_LIMIT_SD: f64 = 5.0;

/// Whether an accelerometer-bias estimate (m/s², per axis) sits at `bound` (m/s²,
/// [`Tuning::accel_bias_bound`]), where the filters hold it.
pub fn at_accel_bias_bound(bias: &[f64; 3], bound: f64) -> bool {
    bias.iter().any(|v| v.abs() >= bound * (1.0 - 1e-9))
}

/// First state of the accelerometer bias in the ankle, secondary-knee and hip filters.
const BIAS: usize = 9;

/// First state of the accelerometer bias in the hinge-knee filter.
const BIAS_HINGE: usize = 3;

/// Forgetting time constant of the online coupling-gain fit, s.
pub const KNEE_GAIN_TAU_S: f64 = 20.0;

/// Bound of the online thigh-mount heading ([`FilterChain::enable_thigh_heading`]), rad.
pub const THIGH_HEADING_LIMIT: f64 = 20.0 * std::f64::consts::PI / 180.0;

/// Online heading of the thigh mount about the thigh's long axis
/// ([`FilterChain::enable_thigh_heading`]).
#[derive(Clone, Copy, Debug, PartialEq)]
struct HeadingFit {
    on: bool,
    /// Normal equations of the joint fit of (k_IR, ψ), with forgetting: A₁₁, A₁₂, A₂₂, b₁, b₂.
    sums: [f64; 5],
    /// The heading in use, rad.
    psi: f64,
    /// The thigh mount the heading turns (`R_seg←S` before the turn).
    mount0: Matrix3<f64>,
}

/// The knee the knee filter estimates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KneeModel {
    /// One degree of freedom: flexion about the model's knee axis (algorithm.md §1).
    Hinge,
    /// Flexion plus tibial internal rotation and adduction as states.
    Secondary,
}

/// Angular scale of the Walker-shaped coupling `g(θ) = (1 − e^(−θ/s)) / (1 − e^(−90°/s))`,
/// rad (s = 40° reproduces Walker et al. 1988: ≈9° at 30°, ≈13° at 60°, 15° at 90°).
pub const COUPLING_SCALE: f64 = 40.0 * std::f64::consts::PI / 180.0;

/// Walker-shaped coupling of tibial rotation to knee flexion `theta` (rad), normalised to
/// 1 at 90°, and 0 for θ ≤ 0.
#[inline]
pub fn coupling(theta: f64) -> f64 {
    let th = theta.max(0.0);
    (1.0 - (-th / COUPLING_SCALE).exp())
        / (1.0 - (-std::f64::consts::FRAC_PI_2 / COUPLING_SCALE).exp())
}

/// Bounds of the secondary knee rotations (tibial IR, adduction), degrees
/// (knee-kinematics.md: IR 5–20° by 90°, Add rarely beyond ±6°).
pub const KNEE2_LIMITS_DEG: [(f64, f64); 2] = [(-10.0, 25.0), (-8.0, 8.0)];

impl Tuning {
    /// The bound the accelerometer-bias estimates are held within, m/s²
    /// ([`ACCEL_BIAS_LIMIT_SD`] prior standard deviations); `None` when they are not
    /// estimated.
    pub fn accel_bias_bound(&self) -> Option<f64> {
        (self.accel_bias_sd > 0.0).then_some(ACCEL_BIAS_LIMIT_SD * self.accel_bias_sd)
    }
}

impl Default for Tuning {
    fn default() -> Self {
        Tuning {
            sigma_jerk: [30.0, 30.0, 30.0],
            sigma_gyro: DEFAULT_SIGMA_GYRO,
            sigma_acc: DEFAULT_SIGMA_ACC,
            sigma_yaw: 0.75,
            sigma_yaw_moving: 10.0,
            sigma_yaw_upright: 1.0,
            p0_sigma: [0.1, 0.5, 5.0],
            max_rejects: 20,
            knee_model: KneeModel::Secondary,
            sigma_jerk_knee2: 10.0,
            knee2_prior_sigma: [3.0f64.to_radians(), 3.0f64.to_radians()],
            knee2_prior_tau: 1.0,
            knee_ir_gain: 0.0,
            still_gyro: 0.1,
            still_flexion: 10f64.to_radians(),
            still_steps: 20,
            sigma_ankle_yaw_still: 0.3,
            learn_knee_ir_gain: true,
            accel_bias_sd: 20e-3 * STANDARD_GRAVITY,
            accel_bias_walk: 0.1e-3 * STANDARD_GRAVITY,
        }
    }
}

/// Anatomical joint limits, degrees (algorithm.md §1.4), contract order; the filters clamp
/// their joints to them ([`joint_limits`]).
pub const ANATOMICAL_LIMITS_DEG: [(f64, f64); N_JOINTS] = [
    (-30.0, 30.0),
    (-30.0, 30.0),
    (-50.0, 40.0),
    (-10.0, 140.0),
    (-30.0, 130.0),
    (-40.0, 40.0),
    (-45.0, 45.0),
];

/// Limits in joint coordinates `q`, rad.
pub fn joint_limits() -> [(f64, f64); N_JOINTS] {
    std::array::from_fn(|i| {
        let (lo, hi) = ANATOMICAL_LIMITS_DEG[i];
        let (a, b) = (SIGNS[i] * lo.to_radians(), SIGNS[i] * hi.to_radians());
        (a.min(b), a.max(b))
    })
}

/// One 200 Hz frame of inputs for the chain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Gyro of tibia, thigh, back, rad/s, sensor frames.
    pub gyro: [Vector3<f64>; 3],
    /// Specific force of tibia, thigh, back, m/s², sensor frames.
    pub accel: [Vector3<f64>; 3],
    /// Whether each sensor has fresh data on this step; a stale sensor's filter only predicts.
    pub fresh: [bool; 3],
}

/// What the chain did with one frame.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct StepReport {
    /// Per filter (ankle, knee, hip): the measurement was used.
    pub updated: [bool; 3],
    /// Per filter: the measurement was refused by the gate or was singular.
    pub rejected: [bool; 3],
    /// Per filter: a joint limit was hit and clamped.
    pub clamped: [bool; 3],
    /// Per filter: the sensor's innovation before the update (gyro and accelerometer, six
    /// components), squared and averaged, in units of the default tuning's measurement
    /// noise ([`RESIDUAL_SCALE`]; dimensionless). Unlike the normalised innovation squared
    /// (`νᵀS⁻¹ν`, which the out-of-model detector used until 2026-12-21) it does not depend
    /// on the tuning in use: a tuned file with smaller noise (`imupose tune`) makes every
    /// NIS larger for the same motion, this not. 0 when the sensor was stale.
    pub residual: [f64; 3],
    /// Per filter: the sensor's raw innovation before the update, measured minus
    /// predicted, in the sensor frame: gyro x, y, z (rad/s), then accelerometer x, y, z
    /// (m/s²). Zero when the sensor was stale. What the out-of-model detector's fixed-foot
    /// test and the innovation statistics of `imupose evaluate` read.
    pub innovation: [[f64; 6]; 3],
}

/// The default tuning's gyro measurement noise per filter (ankle, knee, hip), rad/s.
pub const DEFAULT_SIGMA_GYRO: [f64; 3] = [0.1, 0.15, 0.15];
/// The default tuning's accelerometer measurement noise per filter, m/s².
pub const DEFAULT_SIGMA_ACC: [f64; 3] = [1.0, 1.5, 1.5];

/// The reference noise of [`StepReport::residual`] per filter (ankle, knee, hip): the
/// default tuning's gyro (rad/s) and accelerometer (m/s²) noise.
pub const RESIDUAL_SCALE: [(f64, f64); 3] = [
    (DEFAULT_SIGMA_GYRO[0], DEFAULT_SIGMA_ACC[0]),
    (DEFAULT_SIGMA_GYRO[1], DEFAULT_SIGMA_ACC[1]),
    (DEFAULT_SIGMA_GYRO[2], DEFAULT_SIGMA_ACC[2]),
];

/// [`StepReport::residual`] of one innovation whose first six components are the gyro and
/// accelerometer ones.
fn residual<const NZ: usize>(nu: &SVector<f64, NZ>, (sg, sa): (f64, f64)) -> f64 {
    debug_assert!(NZ >= 6);
    let g = (nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2]) / (sg * sg);
    let a = (nu[3] * nu[3] + nu[4] * nu[4] + nu[5] * nu[5]) / (sa * sa);
    (g + a) / 6.0
}

/// The first six components (gyro, accelerometer) of an innovation.
fn first6<const NZ: usize>(nu: &SVector<f64, NZ>) -> [f64; 6] {
    std::array::from_fn(|i| nu[i])
}

/// The ankle → knee → hip filter chain.
#[derive(Clone, Debug)]
pub struct FilterChain {
    model: LegModel,
    tuning: Tuning,
    limits: [(f64, f64); N_JOINTS],
    limits_knee3: [(f64, f64); 3],
    ankle: Ekf<12>,
    knee: Ekf<6>,
    knee3: Ekf<12>,
    hip: Ekf<12>,
    /// Standing pose of the last reset: ankle internal rotation, ankle flexion, knee
    /// flexion and pelvis heading (rad), the references of the stance-gated aids.
    stand: [f64; 4],
    /// What the stance-gated aids add to the standing's ankle internal rotation
    /// (coordinate q₁) and pelvis heading (rad): a turn the sensors measured since the
    /// standing ([`FilterChain::set_heading_offsets`]).
    heading_offset: [f64; 2],
    /// Consecutive steps the stance gate's conditions held: the hip's (all sensors) and
    /// the ankle's (the tibia sensor alone, so that the ankle stays upstream of the rest).
    still_run: [u32; 2],
    /// Online coupling-gain fit: Σg², Σ IR·g (with forgetting) and the gain in use, rad.
    gain_fit: [f64; 3],
    /// Online thigh-mount heading, when enabled.
    heading: HeadingFit,
    /// The mounts' turns (segment frame, rad) per unit change of the sensors'
    /// accelerometers (m/s², sensor frames) in the tilt alignment, `[mount][sensor]`
    /// ([`FilterChain::set_bias_coupling`]).
    bias_coupling: [[Matrix3<f64>; 3]; 3],
}

/// The ankle filter's measurement: tibia gyro and specific force for the state `x`
/// (q₁..q₃ joint-major), and its Jacobian in closed form
/// ([`crate::kinematics::signals_jacobian`]); also the shank frame.
#[inline]
fn ankle_measurement<const NX: usize>(
    model: &LegModel,
    mount: &Mount,
    x: &SVector<f64, NX>,
) -> (SVector<f64, 6>, SMatrix<f64, 6, NX>, FrameState) {
    let a = crate::kinematics::axes(model.side);
    let j = signals_jacobian(
        &FrameState::base(),
        &[
            JointAxis::Coord(a[0]),
            JointAxis::Coord(a[1]),
            JointAxis::Coord(a[2]),
        ],
        &[joint(x, 0), joint(x, 1), joint(x, 2)],
        mount,
    );
    let mut jac = SMatrix::<f64, 6, NX>::zeros();
    for (k, cols) in j.cols.iter().enumerate() {
        set_cols(&mut jac, 3 * k, cols);
    }
    (SVector::<f64, 6>::from(j.signals), jac, j.frame)
}

/// The hinge knee filter's measurement (thigh sensor; `x` = q₄, q̇₄, q̈₄) and its Jacobian.
#[inline]
fn knee_measurement<const NX: usize>(
    model: &LegModel,
    mount: &Mount,
    shank: &FrameState,
    x: &SVector<f64, NX>,
) -> (SVector<f64, 6>, SMatrix<f64, 6, NX>) {
    let j = signals_jacobian(
        &shank.translate(&model.knee_vector()),
        &[JointAxis::knee(model)],
        &[[x[0], x[1], x[2]]],
        mount,
    );
    let mut jac = SMatrix::<f64, 6, NX>::zeros();
    set_cols(&mut jac, 0, &j.cols[0]);
    (SVector::<f64, 6>::from(j.signals), jac)
}

/// The secondary-knee filter's measurement: thigh sensor, then the two priors (tibial
/// rotation − k_IR·g(flexion), adduction), for `x` = (flexion, IR, Add) joint-major; the
/// chain turns IR, Add, then flexion ([`thigh_frame_gs`]). With its Jacobian.
#[inline]
fn knee3_measurement<const NX: usize>(
    model: &LegModel,
    mount: &Mount,
    shank: &FrameState,
    gain: f64,
    x: &SVector<f64, NX>,
) -> (SVector<f64, 8>, SMatrix<f64, 8, NX>) {
    let a = knee_secondary_axes(model.side);
    let j = signals_jacobian(
        &shank.translate(&model.knee_vector()),
        &[
            JointAxis::Coord(a[0]),
            JointAxis::Coord(a[1]),
            JointAxis::knee(model),
        ],
        &[joint(x, 1), joint(x, 2), joint(x, 0)],
        mount,
    );
    let mut jac = SMatrix::<f64, 8, NX>::zeros();
    set_cols(&mut jac, 0, &j.cols[2]);
    set_cols(&mut jac, 3, &j.cols[0]);
    set_cols(&mut jac, 6, &j.cols[1]);
    let s = j.signals;
    let hx = SVector::<f64, 8>::from_column_slice(&[
        s[0],
        s[1],
        s[2],
        s[3],
        s[4],
        s[5],
        x[3] - gain * coupling(-x[0]),
        x[6],
    ]);
    jac[(6, 3)] = 1.0;
    jac[(6, 0)] = gain * coupling_slope(-x[0]);
    jac[(7, 6)] = 1.0;
    (hx, jac)
}

/// The hip filter's measurement: back sensor, then the pelvis heading (the virtual yaw
/// sensor), for `x` = q₅..q₇ joint-major, with its Jacobian.
#[inline]
fn hip_measurement<const NX: usize>(
    model: &LegModel,
    mount: &Mount,
    thigh: &FrameState,
    x: &SVector<f64, NX>,
) -> (SVector<f64, 7>, SMatrix<f64, 7, NX>) {
    let a = crate::kinematics::axes(model.side);
    let j = signals_jacobian(
        &thigh.translate(&model.hip_vector()),
        &[
            JointAxis::Coord(a[4]),
            JointAxis::Coord(a[5]),
            JointAxis::Coord(a[6]),
        ],
        &[joint(x, 0), joint(x, 1), joint(x, 2)],
        mount,
    );
    let mut jac = SMatrix::<f64, 7, NX>::zeros();
    for (k, cols) in j.cols.iter().enumerate() {
        set_cols(&mut jac, 3 * k, cols);
        jac[(6, 3 * k)] = pelvis_heading_derivative(&j.frame, &j.axes[k]);
    }
    let s = j.signals;
    let hx = SVector::<f64, 7>::from_column_slice(&[
        s[0],
        s[1],
        s[2],
        s[3],
        s[4],
        s[5],
        pelvis_heading(&j.frame),
    ]);
    (hx, jac)
}

/// `d coupling / dθ`, 1/rad (0 for θ ≤ 0).
#[inline]
fn coupling_slope(theta: f64) -> f64 {
    if theta <= 0.0 {
        return 0.0;
    }
    (-theta / COUPLING_SCALE).exp()
        / (COUPLING_SCALE * (1.0 - (-std::f64::consts::FRAC_PI_2 / COUPLING_SCALE).exp()))
}

/// Joint `j`'s (angle, rate, acceleration) of a joint-major state.
#[inline]
fn joint<const NX: usize>(x: &SVector<f64, NX>, j: usize) -> [f64; 3] {
    [x[3 * j], x[3 * j + 1], x[3 * j + 2]]
}

/// Writes one joint's three signal columns into rows 0..6 of `jac` from column `c0`.
#[inline]
fn set_cols<const NZ: usize, const NX: usize>(
    jac: &mut SMatrix<f64, NZ, NX>,
    c0: usize,
    cols: &[[f64; 6]; 3],
) {
    for (d, col) in cols.iter().enumerate() {
        for (r, v) in col.iter().enumerate() {
            jac[(r, c0 + d)] = *v;
        }
    }
}

/// The first three joints of a joint-major state: angles, rates, accelerations.
fn split3<const NX: usize>(x: &SVector<f64, NX>) -> ([f64; 3], [f64; 3], [f64; 3]) {
    ([x[0], x[3], x[6]], [x[1], x[4], x[7]], [x[2], x[5], x[8]])
}

#[cfg(test)]
fn signals6(f: &FrameState, mount: &crate::kinematics::Mount) -> SVector<f64, 6> {
    let s = f.sensor_signals(mount);
    SVector::<f64, 6>::new(
        s.gyro.x, s.gyro.y, s.gyro.z, s.accel.x, s.accel.y, s.accel.z,
    )
}

/// The mount in use for accelerometer bias estimates: `mount` turned by `turn` (rad, segment
/// frame: `−Σⱼ D[i][j]·bⱼ`, [`FilterChain::set_bias_coupling`]), as re-aligning the tilt with
/// the accelerometers less their biases would turn it.
#[inline]
fn biased_mount(mount: &Mount, turn: &Vector3<f64>) -> Mount {
    let turn = *turn;
    if turn == Vector3::zeros() {
        return *mount;
    }
    Mount {
        rotation: nalgebra::Rotation3::from_scaled_axis(turn).into_inner() * mount.rotation,
        position: mount.position,
    }
}

/// Adds the accelerometer bias `b` (m/s², sensor frame) to the predicted specific force of
/// `hx` (rows 3..6; rows 0..6 the signals predicted with `mount`, the [`biased_mount`] turned
/// by `turn`, rad) and writes the signals' derivative in `b` into columns `c0..c0 + 3`: the
/// bias itself plus the mount's turn, `−D` per unit of bias, which moves a predicted signal
/// `y` by `−[y]× Rᵀ J(turn) D` (`R` the mount's `R_seg←S`, `J` the left Jacobian of
/// SO(3): a change of the turn's vector is a turn of `J·change` on top of it).
#[inline]
fn add_bias<const NZ: usize, const NX: usize>(
    hx: &mut SVector<f64, NZ>,
    jac: &mut SMatrix<f64, NZ, NX>,
    c0: usize,
    b: &Vector3<f64>,
    mount: &Mount,
    turn: &Vector3<f64>,
    d: &Matrix3<f64>,
) {
    let w = turn.cross_matrix();
    let th2 = turn.norm_squared();
    // J = I + (1 − cos θ)/θ² [δ]× + (θ − sin θ)/θ³ [δ]×², by its series for the small turns here
    let (c1, c2) = if th2 < 1e-4 {
        (0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0)
    } else {
        let th = th2.sqrt();
        ((1.0 - th.cos()) / th2, (th - th.sin()) / (th2 * th))
    };
    let jl = Matrix3::identity() + w * c1 + w * w * c2;
    let rtd = mount.rotation.tr_mul(&(jl * d));
    for (r0, accel) in [(0, false), (3, true)] {
        let y = Vector3::new(hx[r0], hx[r0 + 1], hx[r0 + 2]);
        let m = -(y.cross_matrix() * rtd);
        for r in 0..3 {
            for c in 0..3 {
                jac[(r0 + r, c0 + c)] = m[(r, c)] + if accel && r == c { 1.0 } else { 0.0 };
            }
        }
    }
    for r in 0..3 {
        hx[3 + r] += b[r];
    }
}

/// A sensor's mount for the filters' bias estimates, with what [`add_bias`] needs.
struct SensorBias {
    /// The mount turned for the biases ([`biased_mount`]).
    mount: Mount,
    /// The turn, rad, segment frame.
    turn: Vector3<f64>,
    /// The sensor's own bias estimate, m/s², sensor frame.
    bias: Vector3<f64>,
    /// Its own block of the coupling, rad per m/s².
    coupling: Matrix3<f64>,
    /// Whether the bias is estimated at all.
    on: bool,
}

impl SensorBias {
    /// [`add_bias`] into `hx` and `jac`'s columns from `c0`, when the bias is estimated.
    #[inline]
    fn apply<const NZ: usize, const NX: usize>(
        &self,
        hx: &mut SVector<f64, NZ>,
        jac: &mut SMatrix<f64, NZ, NX>,
        c0: usize,
    ) {
        if self.on {
            add_bias(
                hx,
                jac,
                c0,
                &self.bias,
                &self.mount,
                &self.turn,
                &self.coupling,
            );
        }
    }
}

fn z6(gyro: &Vector3<f64>, accel: &Vector3<f64>) -> SVector<f64, 6> {
    SVector::<f64, 6>::new(gyro.x, gyro.y, gyro.z, accel.x, accel.y, accel.z)
}

fn r_diag<const NZ: usize>(sg: f64, sa: f64, yaw: f64) -> SVector<f64, NZ> {
    SVector::<f64, NZ>::from_fn(|i, _| match i {
        0..=2 => sg * sg,
        3..=5 => sa * sa,
        _ => yaw * yaw,
    })
}

fn wrap_pi(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

impl FilterChain {
    /// A chain for `model` with noise `tuning`, started at neutral standing (q = 0).
    pub fn new(model: LegModel, tuning: Tuning) -> FilterChain {
        let p0 = tuning.p0_sigma.map(|s| s * s);
        let walk = if tuning.accel_bias_sd > 0.0 {
            (tuning.accel_bias_sd, tuning.accel_bias_walk)
        } else {
            (0.0, 0.0)
        };
        let walks = [walk; 3];
        let mut chain = FilterChain {
            model,
            tuning,
            limits: joint_limits(),
            limits_knee3: {
                let l = joint_limits();
                let d = |v: (f64, f64)| (v.0.to_radians(), v.1.to_radians());
                [l[3], d(KNEE2_LIMITS_DEG[0]), d(KNEE2_LIMITS_DEG[1])]
            },
            ankle: Ekf::with_walks(SVector::zeros(), p0, &[tuning.sigma_jerk[0]; 3], &walks, DT),
            knee: Ekf::with_walks(SVector::zeros(), p0, &[tuning.sigma_jerk[1]], &walks, DT),
            knee3: {
                let mut e = Ekf::with_walks(
                    SVector::zeros(),
                    p0,
                    &[
                        tuning.sigma_jerk[1],
                        tuning.sigma_jerk_knee2,
                        tuning.sigma_jerk_knee2,
                    ],
                    &walks,
                    DT,
                );
                for j in 1..3 {
                    let s = tuning.knee2_prior_sigma[j - 1];
                    e.p[(3 * j, 3 * j)] = s * s;
                }
                e
            },
            hip: Ekf::with_walks(SVector::zeros(), p0, &[tuning.sigma_jerk[2]; 3], &walks, DT),
            stand: [0.0; 4],
            heading_offset: [0.0; 2],
            still_run: [0; 2],
            gain_fit: [0.0, 0.0, tuning.knee_ir_gain],
            heading: HeadingFit {
                on: false,
                sums: [0.0; 5],
                psi: 0.0,
                mount0: model.mounts[1].rotation,
            },
            bias_coupling: [[Matrix3::zeros(); 3]; 3],
        };
        // The thigh's bias prior without its component along the knee axis (sensor frame).
        let u = model.mounts[1].rotation.tr_mul(&model.knee_axis);
        if u.norm() > 0.0 {
            let u = u.normalize();
            let block = (Matrix3::identity() - u * u.transpose()) * (walk.0 * walk.0);
            for r in 0..3 {
                for c in 0..3 {
                    chain.knee3.p[(BIAS + r, BIAS + c)] = block[(r, c)];
                    chain.knee.p[(BIAS_HINGE + r, BIAS_HINGE + c)] = block[(r, c)];
                }
            }
        }
        chain
    }

    /// Sets how the tilt alignment that made the model's mounts turns them when the
    /// sensors' standing accelerometers change: `d[i][j]`, the turn of mount `i` (tibia,
    /// thigh, back) in its segment frame (rad) per m/s² of change of sensor `j`'s
    /// accelerometer in its frame, 0 for `j > i`
    /// ([`crate::calibration::tilt_alignment_coupling`]; 0 for a mount that was not
    /// aligned). Each filter then predicts with the mount that re-aligning with the
    /// accelerometers less their estimated biases (its own, and the upstream filters'
    /// posteriors) would give, so that a bias and the tilt it was taken up as at the
    /// standing do not count twice. Keeps the states. A non-finite block is taken as 0
    /// (that mount then stays as aligned).
    pub fn set_bias_coupling(&mut self, d: [[Matrix3<f64>; 3]; 3]) {
        self.bias_coupling = d.map(|row| {
            row.map(|m| {
                if m.iter().all(|v| v.is_finite()) {
                    m
                } else {
                    Matrix3::zeros()
                }
            })
        });
    }

    /// The accelerometer biases in use, per sensor (tibia, thigh, back), m/s², sensor frames.
    pub fn accel_bias(&self) -> [Vector3<f64>; 3] {
        let knee = if self.secondary() {
            self.knee3.x.fixed_rows::<3>(BIAS).into_owned()
        } else {
            self.knee.x.fixed_rows::<3>(BIAS_HINGE).into_owned()
        };
        [
            self.ankle.x.fixed_rows::<3>(BIAS).into_owned(),
            knee,
            self.hip.x.fixed_rows::<3>(BIAS).into_owned(),
        ]
    }

    /// The mounts the filters predict with (the model's, turned for the bias estimates:
    /// [`FilterChain::set_bias_coupling`]).
    pub fn mounts_in_use(&self) -> [Mount; 3] {
        let b = self.accel_bias();
        std::array::from_fn(|i| self.mount_for(i, &b).0)
    }

    /// Sensor `i`'s mount for the biases `b` (its own and those upstream of it), and the
    /// turn (rad, segment frame) that made it from the model's.
    fn mount_for(&self, i: usize, b: &[Vector3<f64>; 3]) -> (Mount, Vector3<f64>) {
        let d = &self.bias_coupling[i];
        let mut turn = Vector3::zeros();
        for j in 0..=i {
            turn -= d[j] * b[j];
        }
        (biased_mount(&self.model.mounts[i], &turn), turn)
    }

    /// Sensor `i`'s mount and bias for its filter's measurement, from the current estimates
    /// (its own filter's prior, the upstream filters' posteriors).
    fn sensor_bias(&self, i: usize) -> SensorBias {
        let b = self.accel_bias();
        let (mount, turn) = self.mount_for(i, &b);
        SensorBias {
            mount,
            turn,
            bias: b[i],
            coupling: self.bias_coupling[i][i],
            on: self.bias_on(),
        }
    }

    fn bias_on(&self) -> bool {
        self.tuning.accel_bias_sd > 0.0
    }

    /// Estimates the thigh mount's heading about the thigh's long axis online and turns the
    /// mount by it (for a mount whose orientation is nominal: standing, tilt alignment
    /// cannot see it). A thigh turned by ψ about its long axis, its heading at rest taken
    /// by the filters, shows in the knee filter as the small rotation ψ·(t − v) in the
    /// shank frame (t the thigh's long axis, v the vertical, shank coordinates): tibial
    /// rotation ψ·(t − v)·a_IR and adduction ψ·(t − v)·a_Add. While the knee is flexed
    /// beyond 15°, a recursive least-squares fit with forgetting over [`KNEE_GAIN_TAU_S`]
    /// of the filter's own (IR, Add), plus the heading already applied, against
    /// (k_IR·g(θ) + ψ·c_IR, ψ·c_Add) gives k_IR and ψ jointly (replacing the gain fit of
    /// [`Tuning::learn_knee_ir_gain`]); ψ is bounded by [`THIGH_HEADING_LIMIT`]. Secondary
    /// knee model only. The fit starts from the current mount.
    pub fn enable_thigh_heading(&mut self) {
        self.heading = HeadingFit {
            on: self.secondary(),
            sums: [0.0; 5],
            psi: 0.0,
            mount0: self.model.mounts[1].rotation,
        };
    }

    /// The thigh-mount heading in use, rad (0 unless enabled).
    pub fn thigh_heading(&self) -> f64 {
        self.heading.psi
    }

    fn fit_heading(&mut self, shank: &FrameState, thigh: &FrameState) {
        let theta = -self.knee3.x[0];
        if theta < 15f64.to_radians() {
            return;
        }
        let rs = &shank.rotation;
        // (t − v) in shank coordinates.
        let d = rs.tr_mul(&(thigh.rotation.column(2) - Vector3::z()));
        let a = knee_secondary_axes(self.model.side);
        let c = a.map(|ax| f64::from(ax.sign) * d[ax.index]);
        let g = coupling(theta);
        let h = &mut self.heading;
        let y = [
            self.knee3.x[3] + h.psi * c[0],
            self.knee3.x[6] + h.psi * c[1],
        ];
        let keep = (-DT / KNEE_GAIN_TAU_S).exp();
        let f = &mut h.sums;
        f[0] = f[0] * keep + g * g;
        f[1] = f[1] * keep + g * c[0];
        f[2] = f[2] * keep + c[0] * c[0] + c[1] * c[1];
        f[3] = f[3] * keep + g * y[0];
        f[4] = f[4] * keep + c[0] * y[0] + c[1] * y[1];
        let det = f[0] * f[2] - f[1] * f[1];
        if f[0] > 50.0 && f[2] > 5.0 && det > 1e-3 * f[0] * f[2] {
            let psi = if self.tuning.learn_knee_ir_gain {
                let (lo, hi) = self.limits_knee3[1];
                self.gain_fit[2] = ((f[2] * f[3] - f[1] * f[4]) / det).clamp(lo, hi);
                (f[0] * f[4] - f[1] * f[3]) / det
            } else {
                (f[4] - self.gain_fit[2] * f[1]) / f[2]
            };
            h.psi = psi.clamp(-THIGH_HEADING_LIMIT, THIGH_HEADING_LIMIT);
            let (sn, cs) = h.psi.sin_cos();
            let rz = Matrix3::new(cs, -sn, 0.0, sn, cs, 0.0, 0.0, 0.0, 1.0);
            self.model.mounts[1].rotation = rz * h.mount0;
        }
    }

    /// The coupling gain the knee prior uses, rad (learned online with
    /// [`Tuning::learn_knee_ir_gain`]).
    pub fn knee_ir_gain(&self) -> f64 {
        self.gain_fit[2]
    }

    fn fit_gain(&mut self) {
        let theta = -self.knee3.x[0];
        if theta < 15f64.to_radians() {
            return;
        }
        let g = coupling(theta);
        let keep = (-DT / KNEE_GAIN_TAU_S).exp();
        let f = &mut self.gain_fit;
        f[0] = f[0] * keep + g * g;
        f[1] = f[1] * keep + g * self.knee3.x[3];
        // About half a second of deep flexion before the fit replaces the start value.
        if f[0] > 50.0 {
            let (lo, hi) = self.limits_knee3[1];
            f[2] = (f[1] / f[0]).clamp(lo, hi);
        }
    }

    /// Whether the hip's stance gate is open: the subject has stood still (every gyro
    /// norm below [`Tuning::still_gyro`]) with the knee near its standing flexion
    /// ([`Tuning::still_flexion`]) for [`Tuning::still_steps`] steps.
    pub fn standing_still(&self) -> bool {
        self.still_run[0] >= self.tuning.still_steps
    }

    /// Whether the ankle's stance gate is open: the tibia sensor alone still, and the
    /// ankle near its standing flexion, for [`Tuning::still_steps`] steps.
    pub fn tibia_standing_still(&self) -> bool {
        self.still_run[1] >= self.tuning.still_steps
    }

    /// Whether the knee filter's flexion is within [`Tuning::still_flexion`] of the
    /// standing's: part of the hip's stance gate, and the band of
    /// [`Tuning::sigma_yaw_upright`].
    fn knee_near_standing(&self) -> bool {
        let knee = if self.secondary() {
            self.knee3.x[0]
        } else {
            self.knee.x[0]
        };
        (knee - self.stand[2]).abs() < self.tuning.still_flexion
    }

    fn update_still_gates(&mut self, m: &Measurement) {
        let knee_upright = self.knee_near_standing();
        let t = &self.tuning;
        let slow = |g: &Vector3<f64>| g.norm_squared() < t.still_gyro * t.still_gyro;
        let tibia = m.fresh[0]
            && slow(&m.gyro[0])
            && (self.ankle.x[6] - self.stand[1]).abs() < t.still_flexion;
        let all = tibia && m.fresh.iter().all(|&f| f) && m.gyro.iter().all(slow) && knee_upright;
        let next = |run: u32, ok: bool| if ok { run.saturating_add(1) } else { 0 };
        self.still_run = [next(self.still_run[0], all), next(self.still_run[1], tibia)];
    }

    /// The model the chain runs on.
    pub fn model(&self) -> &LegModel {
        &self.model
    }

    /// Replaces the model (e.g. refined sensor headings) and keeps the filters' states and
    /// covariances, so the estimate carries on without a restart.
    pub fn set_model(&mut self, model: LegModel) {
        self.model = model;
        if self.heading.on {
            // the heading in use stays applied on top of the new mount
            let (sn, cs) = (-self.heading.psi).sin_cos();
            let rz = Matrix3::new(cs, -sn, 0.0, sn, cs, 0.0, 0.0, 0.0, 1.0);
            self.heading.mount0 = rz * model.mounts[1].rotation;
        }
    }

    /// The noise parameters in use.
    pub fn tuning(&self) -> &Tuning {
        &self.tuning
    }

    /// Restarts all three filters at joint coordinates `q` (rad) at rest, with the
    /// initial covariance of the tuning.
    pub fn reset(&mut self, q: &[f64; N_JOINTS]) {
        let (heading, bias_coupling) = (self.heading, self.bias_coupling);
        *self = FilterChain::new(self.model, self.tuning);
        self.heading = heading;
        self.bias_coupling = bias_coupling;
        for j in 0..3 {
            self.ankle.x[3 * j] = q[j];
            self.hip.x[3 * j] = q[4 + j];
        }
        self.knee.x[0] = q[3];
        self.knee3.x[0] = q[3];
        self.knee3.x[3] = self.tuning.knee_ir_gain * coupling(-q[3]);
        let zero3 = [0.0; 3];
        let shank = shank_frame(self.model.side, &[q[0], q[1], q[2]], &zero3, &zero3);
        let thigh = if self.secondary() {
            thigh_frame_gs(
                &self.model,
                &shank,
                [q[3], 0.0, 0.0],
                [[self.knee3.x[3], 0.0, 0.0], [0.0; 3]],
            )
        } else {
            thigh_frame(&self.model, &shank, q[3], 0.0, 0.0)
        };
        let pelvis = pelvis_frame(&self.model, &thigh, &[q[4], q[5], q[6]], &zero3, &zero3);
        self.stand = [q[0], q[2], q[3], pelvis_heading(&pelvis)];
    }

    fn secondary(&self) -> bool {
        self.tuning.knee_model == KneeModel::Secondary
    }

    /// Current estimate: joint coordinates, rates and accelerations.
    pub fn state(&self) -> JointState {
        let mut s = JointState::default();
        for j in 0..3 {
            s.q[j] = self.ankle.x[3 * j];
            s.qd[j] = self.ankle.x[3 * j + 1];
            s.qdd[j] = self.ankle.x[3 * j + 2];
            s.q[4 + j] = self.hip.x[3 * j];
            s.qd[4 + j] = self.hip.x[3 * j + 1];
            s.qdd[4 + j] = self.hip.x[3 * j + 2];
        }
        if self.secondary() {
            let k = &self.knee3.x;
            s.q[3] = k[0];
            s.qd[3] = k[1];
            s.qdd[3] = k[2];
            s.knee2 = [k[3], k[6]];
            s.knee2d = [k[4], k[7]];
            s.knee2dd = [k[5], k[8]];
        } else {
            s.q[3] = self.knee.x[0];
            s.qd[3] = self.knee.x[1];
            s.qdd[3] = self.knee.x[2];
        }
        s
    }

    /// Holds each joint angle within its limits; true if one was outside. Joints before
    /// `soft_from` meet a hard stop: the angle is set to the limit and its rate and
    /// acceleration to zero (a joint at its anatomical limit stops). From `soft_from` on
    /// (the knee's secondary rotations, bounded by physiology but pushed against their
    /// bounds by misplacement and soft tissue, not by a stop), the estimate is projected
    /// onto the bound along its covariance (Simon & Chia 2002, estimate projection: every
    /// state moves by its covariance with the angle over the angle's variance), so that
    /// the rates stay consistent with the gyros: zeroing them while the measurements kept
    /// pushing raised the knee filter's innovations tenfold on a simulated nominal session
    /// and started a false episode out of the model.
    fn clamp<const NX: usize>(ekf: &mut Ekf<NX>, limits: &[(f64, f64)], soft_from: usize) -> bool {
        let mut hit = false;
        for (j, &(lo, hi)) in limits.iter().enumerate() {
            let i = 3 * j;
            let q = ekf.x[i];
            if q < lo || q > hi {
                let bound = q.clamp(lo, hi);
                let pii = ekf.p[(i, i)];
                if j >= soft_from && pii > 0.0 && pii.is_finite() {
                    let dq = bound - q;
                    for r in 0..NX {
                        ekf.x[r] += ekf.p[(r, i)] / pii * dq;
                    }
                } else {
                    ekf.x[i + 1] = 0.0;
                    ekf.x[i + 2] = 0.0;
                }
                ekf.x[i] = bound;
                hit = true;
            }
        }
        hit
    }

    fn record(outcome: UpdateOutcome, report: &mut StepReport, i: usize) {
        match outcome {
            UpdateOutcome::Applied => report.updated[i] = true,
            UpdateOutcome::Gated | UpdateOutcome::Singular => report.rejected[i] = true,
        }
    }

    /// One 200 Hz step: predict all three filters, then update each with its sensor if
    /// fresh, in chain order.
    pub fn step(&mut self, m: &Measurement) -> StepReport {
        let mut report = StepReport::default();
        let model = self.model;
        let t = self.tuning;
        let side = model.side;
        self.update_still_gates(m);
        let still = self.standing_still();
        let tibia_still = self.tibia_standing_still();

        // Ankle.
        self.ankle.predict();
        if m.fresh[0] {
            let sb = self.sensor_bias(0);
            let (mut hx, mut jac, _) = ankle_measurement(&model, &sb.mount, &self.ankle.x);
            sb.apply(&mut hx, &mut jac, BIAS);
            let nu = z6(&m.gyro[0], &m.accel[0]) - hx;
            report.residual[0] = residual(&nu, RESIDUAL_SCALE[0]);
            report.innovation[0] = first6(&nu);
            let r = r_diag::<6>(t.sigma_gyro[0], t.sigma_acc[0], 0.0);
            let out = self.ankle.update(&nu, &jac, &r, CHI2_999[6], t.max_rejects);
            Self::record(out, &mut report, 0);
            if tibia_still && t.sigma_ankle_yaw_still.is_finite() {
                // The foot does not move: standing still, the tibia faces as it stood.
                let mut h1 = SMatrix::<f64, 1, 12>::zeros();
                h1[0] = 1.0;
                let nu1 = SVector::<f64, 1>::new(
                    self.stand[0] + self.heading_offset[0] - self.ankle.x[0],
                );
                let r1 = SVector::<f64, 1>::new(t.sigma_ankle_yaw_still.powi(2));
                let _ = self.ankle.update(&nu1, &h1, &r1, f64::INFINITY, 0);
            }
        }
        report.clamped[0] = Self::clamp(&mut self.ankle, &self.limits[0..3], 3);
        let (q, qd, qdd) = split3(&self.ankle.x);
        let shank = shank_frame(side, &q, &qd, &qdd);

        // Knee.
        let thigh = if self.secondary() {
            self.knee3.predict();
            if m.fresh[1] {
                let sb = self.sensor_bias(1);
                let (mut hx, mut jac) =
                    knee3_measurement(&model, &sb.mount, &shank, self.gain_fit[2], &self.knee3.x);
                sb.apply(&mut hx, &mut jac, BIAS);
                let g = &m.gyro[1];
                let a = &m.accel[1];
                let nu =
                    SVector::<f64, 8>::from_column_slice(&[g.x, g.y, g.z, a.x, a.y, a.z, 0.0, 0.0])
                        - hx;
                report.residual[1] = residual(&nu, RESIDUAL_SCALE[1]);
                report.innovation[1] = first6(&nu);
                let per_step = (t.knee2_prior_tau / DT).max(1.0).sqrt();
                let mut r = r_diag::<8>(t.sigma_gyro[1], t.sigma_acc[1], 0.0);
                r[6] = (t.knee2_prior_sigma[0] * per_step).powi(2);
                r[7] = (t.knee2_prior_sigma[1] * per_step).powi(2);
                let out = self.knee3.update(&nu, &jac, &r, CHI2_999[8], t.max_rejects);
                Self::record(out, &mut report, 1);
            }
            report.clamped[1] = Self::clamp(&mut self.knee3, &self.limits_knee3, 1);
            if t.learn_knee_ir_gain && m.fresh[1] && !self.heading.on {
                self.fit_gain();
            }
            let (q, qd, qdd) = split3(&self.knee3.x);
            let thigh = thigh_frame_gs(
                &model,
                &shank,
                [q[0], qd[0], qdd[0]],
                [[q[1], qd[1], qdd[1]], [q[2], qd[2], qdd[2]]],
            );
            if self.heading.on && m.fresh[1] {
                self.fit_heading(&shank, &thigh);
            }
            thigh
        } else {
            self.knee.predict();
            if m.fresh[1] {
                let sb = self.sensor_bias(1);
                let (mut hx, mut jac) = knee_measurement(&model, &sb.mount, &shank, &self.knee.x);
                sb.apply(&mut hx, &mut jac, BIAS_HINGE);
                let nu = z6(&m.gyro[1], &m.accel[1]) - hx;
                report.residual[1] = residual(&nu, RESIDUAL_SCALE[1]);
                report.innovation[1] = first6(&nu);
                let r = r_diag::<6>(t.sigma_gyro[1], t.sigma_acc[1], 0.0);
                let out = self.knee.update(&nu, &jac, &r, CHI2_999[6], t.max_rejects);
                Self::record(out, &mut report, 1);
            }
            report.clamped[1] = Self::clamp(&mut self.knee, &self.limits[3..4], 1);
            thigh_frame(
                &model,
                &shank,
                self.knee.x[0],
                self.knee.x[1],
                self.knee.x[2],
            )
        };

        // Hip, with the virtual yaw sensor: pelvis heading → its standing value, weakly
        // during motion and firmly while the stance gate is open.
        self.hip.predict();
        if m.fresh[2] {
            let sb = self.sensor_bias(2);
            let (mut hx, mut jac) = hip_measurement(&model, &sb.mount, &thigh, &self.hip.x);
            sb.apply(&mut hx, &mut jac, BIAS);
            let g = &m.gyro[2];
            let a = &m.accel[2];
            let mut nu =
                SVector::<f64, 7>::from_column_slice(&[g.x, g.y, g.z, a.x, a.y, a.z, 0.0]) - hx;
            nu[6] = wrap_pi(self.stand[3] + self.heading_offset[1] - hx[6]);
            report.residual[2] = residual(&nu, RESIDUAL_SCALE[2]);
            report.innovation[2] = first6(&nu);
            let sigma_yaw = if still {
                t.sigma_yaw
            } else if t.sigma_yaw_upright.is_finite() && self.knee_near_standing() {
                t.sigma_yaw_upright
            } else {
                t.sigma_yaw_moving
            };
            let r = r_diag::<7>(t.sigma_gyro[2], t.sigma_acc[2], sigma_yaw);
            let out = self.hip.update(&nu, &jac, &r, CHI2_999[7], t.max_rejects);
            Self::record(out, &mut report, 2);
        }
        report.clamped[2] = Self::clamp(&mut self.hip, &self.limits[4..7], 3);
        if let Some(limit) = t.accel_bias_bound() {
            Self::clamp_walks(&mut self.ankle, limit);
            Self::clamp_walks(&mut self.knee, limit);
            Self::clamp_walks(&mut self.knee3, limit);
            Self::clamp_walks(&mut self.hip, limit);
        }
        report
    }

    /// Bounds a filter's random-walk states (the accelerometer biases) to ±`limit`.
    fn clamp_walks<const NX: usize>(ekf: &mut Ekf<NX>, limit: f64) {
        for i in 3 * ekf.joints()..NX {
            ekf.x[i] = ekf.x[i].clamp(-limit, limit);
        }
    }

    /// Coasting over stale inputs without inventing motion: scales the rate and
    /// acceleration states (rad/s, rad/s²) of each filter (ankle, knee, hip) by
    /// `factor[i]` (1 = unchanged, 0 = stopped) and keeps the angles. Meant for
    /// predict-only steps; the covariances stay as the predictions grew them, so the
    /// returning measurement is weighted as uncertain. The accelerometer biases are kept.
    pub fn damp_rates(&mut self, factor: [f64; 3]) {
        fn damp<const NX: usize>(ekf: &mut Ekf<NX>, f: f64) {
            if f != 1.0 {
                for j in 0..ekf.joints() {
                    ekf.x[3 * j + 1] *= f;
                    ekf.x[3 * j + 2] *= f;
                }
            }
        }
        damp(&mut self.ankle, factor[0]);
        damp(&mut self.knee, factor[1]);
        damp(&mut self.knee3, factor[1]);
        damp(&mut self.hip, factor[2]);
    }

    /// Restarts one filter (0 ankle, 1 knee, 2 hip) as [`FilterChain::reset`] would, at
    /// joint coordinates `q` (rad; only that filter's are used) at rest with the tuning's
    /// initial covariance, but for its accelerometer bias estimate (kept, with its
    /// variance); the other filters keep their states (re-acquiring a sensor after a long
    /// gap without restarting the chain).
    pub fn restart_filter(&mut self, filter: usize, q: &[f64; N_JOINTS]) {
        let mut fresh = self.clone();
        fresh.reset(q);
        // The sensor is the same: its accelerometer bias estimate carries over.
        match filter {
            0 => self.ankle = fresh.ankle.keeping_walks_of(&self.ankle),
            1 => {
                self.knee = fresh.knee.keeping_walks_of(&self.knee);
                self.knee3 = fresh.knee3.keeping_walks_of(&self.knee3);
            }
            _ => self.hip = fresh.hip.keeping_walks_of(&self.hip),
        }
    }

    /// Restarts all three filters at joint coordinates `q` (rad) at rest, with the tuning's
    /// initial covariance, as [`FilterChain::reset`] would, but keeping what the chain has
    /// learned of the sensors and the knee: the accelerometer-bias estimates (with their
    /// variances), the knee coupling gain's fit and the thigh heading. The standing
    /// references (the stance gates' flexions, the ankle's and the pelvis's standing
    /// headings) become those of `q`: a new standing after motion the model does not
    /// describe (walking, a turn).
    pub fn restart_all(&mut self, q: &[f64; N_JOINTS]) {
        let mut fresh = self.clone();
        fresh.reset(q);
        self.ankle = fresh.ankle.keeping_walks_of(&self.ankle);
        self.knee = fresh.knee.keeping_walks_of(&self.knee);
        self.knee3 = fresh.knee3.keeping_walks_of(&self.knee3);
        self.hip = fresh.hip.keeping_walks_of(&self.hip);
        self.stand = fresh.stand;
        self.heading_offset = [0.0; 2];
        self.still_run = [0; 2];
    }

    /// Sets what the stance-gated heading aids add to the standing's references: `[ankle
    /// internal rotation coordinate q₁, pelvis heading]`, rad. With 0 (the default, and
    /// after every reset) the ankle aid holds the tibia and the pelvis aid the pelvis
    /// facing as at the standing; a caller that measured a turn since (the sensors' own
    /// gyros: a trunk turned over the stance foot, held) moves the references by it, so
    /// that the aids keep the turn instead of erasing it.
    pub fn set_heading_offsets(&mut self, offsets: [f64; 2]) {
        self.heading_offset = offsets;
    }

    /// The offsets in use ([`FilterChain::set_heading_offsets`]), rad.
    pub fn heading_offsets(&self) -> [f64; 2] {
        self.heading_offset
    }

    /// The standing references of the stance-gated aids: ankle internal rotation
    /// coordinate q₁ and pelvis heading, rad (without [`FilterChain::heading_offsets`]).
    pub fn standing_headings(&self) -> [f64; 2] {
        [self.stand[0], self.stand[3]]
    }

    /// Takes the accelerometer-bias estimates (values and variances, no correlation with
    /// the joints) of `other`, e.g. an earlier copy of this chain, in place of the current
    /// ones; the joint states are kept.
    pub fn restore_accel_bias_of(&mut self, other: &FilterChain) {
        self.ankle = self.ankle.keeping_walks_of(&other.ankle);
        self.knee = self.knee.keeping_walks_of(&other.knee);
        self.knee3 = self.knee3.keeping_walks_of(&other.knee3);
        self.hip = self.hip.keeping_walks_of(&other.hip);
    }

    /// A static pose from the three accelerometers (sensor frames, m/s², less the biases
    /// estimated so far, with the mounts in use: [`FilterChain::mounts_in_use`]), by Gauss–Newton on
    /// the gravity direction: ankle adduction and flexion from the tibia, knee from the
    /// thigh, hip flexion and adduction from the back; the rotations about the vertical
    /// (ankle and hip internal rotation), which gravity cannot see, stay 0. Returns joint
    /// coordinates, rad, clamped to the limits.
    pub fn static_pose(&self, accel: &[Vector3<f64>; 3]) -> [f64; N_JOINTS] {
        self.static_pose_with_rotations(accel, 0.0, 0.0)
    }

    /// [`FilterChain::static_pose`] with the rotations about the vertical given: ankle
    /// and hip internal rotation (rad) are held at `ankle_ir` and `hip_ir` while the other
    /// coordinates are fitted to gravity (a hip rotated by `hip_ir` tilts the pelvis
    /// differently for the same flexion and adduction).
    pub fn static_pose_with_rotations(
        &self,
        accel: &[Vector3<f64>; 3],
        ankle_ir: f64,
        hip_ir: f64,
    ) -> [f64; N_JOINTS] {
        // With the mounts in use and the accelerometers less their estimated biases.
        let mut model = self.model;
        model.mounts = self.mounts_in_use();
        let bias = self.accel_bias();
        let accel: [Vector3<f64>; 3] = std::array::from_fn(|i| accel[i] - bias[i]);
        let accel = &accel;
        let zero3 = [0.0; 3];
        let mut q = [0.0; N_JOINTS];
        q[0] = ankle_ir;
        q[6] = hip_ir;
        // Generic damped Gauss–Newton over the free coordinates `free` of `q`.
        let fit =
            |q: &mut [f64; N_JOINTS], free: &[usize], sensor: usize, target: &Vector3<f64>| {
                let predict = |q: &[f64; N_JOINTS]| -> Vector3<f64> {
                    let shank = shank_frame(model.side, &[q[0], q[1], q[2]], &zero3, &zero3);
                    let f = match sensor {
                        0 => shank,
                        1 => thigh_frame(&model, &shank, q[3], 0.0, 0.0),
                        _ => {
                            let thigh = thigh_frame(&model, &shank, q[3], 0.0, 0.0);
                            pelvis_frame(&model, &thigh, &[q[4], q[5], q[6]], &zero3, &zero3)
                        }
                    };
                    let s = f.sensor_signals(&model.mounts[sensor]);
                    s.accel.normalize()
                };
                let target = target.normalize();
                for _ in 0..20 {
                    let r0 = target - predict(q);
                    let mut jac = nalgebra::Matrix3x2::<f64>::zeros();
                    for (c, &i) in free.iter().enumerate() {
                        let mut qp = *q;
                        qp[i] += 1e-6;
                        jac.set_column(c, &((predict(&qp) - predict(q)) / 1e-6));
                    }
                    let jtj = jac.transpose() * jac + nalgebra::Matrix2::identity() * 1e-9;
                    let step = jtj.try_inverse().map(|inv| inv * jac.transpose() * r0);
                    let Some(step) = step else { break };
                    for (c, &i) in free.iter().enumerate() {
                        q[i] += step[c].clamp(-0.3, 0.3);
                    }
                    if step.amax() < 1e-10 {
                        break;
                    }
                }
            };
        let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite()) && v.norm() > 1.0;
        if finite(&accel[0]) {
            fit(&mut q, &[1, 2], 0, &accel[0]);
        }
        if finite(&accel[1]) {
            fit(&mut q, &[3], 1, &accel[1]);
        }
        if finite(&accel[2]) {
            fit(&mut q, &[4, 5], 2, &accel[2]);
        }
        for (i, v) in q.iter_mut().enumerate() {
            *v = v.clamp(self.limits[i].0, self.limits[i].1);
        }
        q
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod jacobian_tests;
