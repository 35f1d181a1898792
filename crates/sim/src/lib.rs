//! Synthetic single-leg-squat sessions (algorithm.md §9): smooth (C²) joint motion, ideal
//! sensor signals from a "true" body and misplaced sensors, MEMS sensor errors, irregular
//! ~90 Hz sample times with drops, and a calibration recording made as the protocol (§6)
//! prescribes. Deterministic for a given seed.
//!
//! The knee is not a hinge: [`KneeCoupling`] drives tibial internal rotation and
//! ab/adduction as smooth functions of flexion (screw-home), about an oblique flexion axis,
//! in Grood–Suntay order (`imupose_model::kinematics::knee_secondary_axes`); the truth is
//! converted to the contract's angles exactly (knee flexion = first angle of
//! `R_shank←thigh = Ry(−flex)·Rx·Rz`). [`SimConfig::family`] draws a subject (height, knee
//! curve shape, axis, posture, soft-tissue artefact) from the ranges of docs/simulator.md.
//!
//! [`SimConfig::realistic`] adds real-body effects ([`Realism`]: soft tissue driven by hip
//! and knee flexion in rotation and translation, tremor, motion-driven wobble, impact
//! vibration, a hip-centre error) sized to ../shared/docs/real-sensor-effects.md and to a
//! real trial's innovations; [`SimSession::generate_plan`] makes sessions of
//! [`Activity`]s, in and out of the fixed-foot model (walking, stepping, jumps, hops, a
//! stumble: the foot moves in the world), with [`Annotations`] of phases and foot
//! contacts. Sessions of [`SimSession::generate`] on [`SimConfig::family`] and
//! [`SimConfig::default`] are those of before, bit for bit.
//!
//! Angles are in radians inside; every public field states its unit.

pub use magnetic::MagField;
use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

pub use imupose_model::anthropometrics::offset_rotation;
use imupose_model::anthropometrics::{BodyMeasures, Sex, nominal_model};
use imupose_model::kinematics::{
    GRAVITY, JointState, LegModel, N_JOINTS, Side, chain, sensor_poses_of,
};
use imupose_types::{ImuSample, SensorId};

/// Sensor error model (algorithm.md §9.3); zero everywhere gives ideal signals.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorErrors {
    /// Gyro noise density, rad/s/√Hz.
    pub gyro_noise_density: f64,
    /// Accelerometer noise density, m/s²/√Hz.
    pub accel_noise_density: f64,
    /// Standard deviation of the constant gyro bias per axis, rad/s.
    pub gyro_bias_sd: f64,
    /// Standard deviation of the constant accelerometer bias per axis, m/s².
    pub accel_bias_sd: f64,
    /// Gyro bias random walk, rad/s/√s.
    pub gyro_bias_walk: f64,
    /// Accelerometer bias random walk, m/s²/√s.
    pub accel_bias_walk: f64,
    /// Standard deviation of the scale-factor error (fraction, e.g. 0.01 = 1%).
    pub scale_sd: f64,
    /// Standard deviation of the cross-axis coupling (fraction).
    pub cross_axis_sd: f64,
}

const DEG: f64 = std::f64::consts::PI / 180.0;
const MG: f64 = 1e-3 * GRAVITY;

impl SensorErrors {
    /// No errors at all.
    pub const IDEAL: SensorErrors = SensorErrors {
        gyro_noise_density: 0.0,
        accel_noise_density: 0.0,
        gyro_bias_sd: 0.0,
        accel_bias_sd: 0.0,
        gyro_bias_walk: 0.0,
        accel_bias_walk: 0.0,
        scale_sd: 0.0,
        cross_axis_sd: 0.0,
    };
}

impl Default for SensorErrors {
    /// The middle of algorithm.md §9.3: gyro 0.02 °/s/√Hz, accel 225 µg/√Hz, bias
    /// N(0, 0.5 °/s) and N(0, 20 mg), walks 0.005 °/s/√s and 0.1 mg/√s, 1% scale and cross-axis.
    fn default() -> Self {
        SensorErrors {
            gyro_noise_density: 0.02 * DEG,
            accel_noise_density: 225e-6 * GRAVITY,
            gyro_bias_sd: 0.5 * DEG,
            accel_bias_sd: 20.0 * MG,
            gyro_bias_walk: 0.005 * DEG,
            accel_bias_walk: 0.1 * MG,
            scale_sd: 0.01,
            cross_axis_sd: 0.01,
        }
    }
}

/// Sensor misplacement: uniform ± bounds of the orientation offsets (rad) about the
/// segment's long axis (roll, +z), anterior axis (pitch, +x) and medio-lateral axis (yaw,
/// +y), and of the position offset (m, per axis), for tibia, thigh, back.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Misplacement {
    /// Per sensor: (roll, pitch, yaw) bounds, rad.
    pub orientation: [[f64; 3]; 3],
    /// Per sensor: position bound per axis, m.
    pub position: [f64; 3],
}

impl Misplacement {
    /// Sensors exactly at their nominal placement.
    pub const NONE: Misplacement = Misplacement {
        orientation: [[0.0; 3]; 3],
        position: [0.0; 3],
    };

    /// Realistic misplacement (algorithm.md §9.2): tibia roll ±10°, thigh yaw ±10°, back
    /// roll ±5°, the other angles ±4°; positions ±1.5 cm.
    pub fn realistic() -> Misplacement {
        Misplacement {
            orientation: [
                [10.0 * DEG, 4.0 * DEG, 4.0 * DEG],
                [4.0 * DEG, 4.0 * DEG, 10.0 * DEG],
                [5.0 * DEG, 4.0 * DEG, 4.0 * DEG],
            ],
            position: [0.015; 3],
        }
    }
}

/// Everything that defines a simulated session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimConfig {
    /// Random seed: same seed, same session.
    pub seed: u64,
    /// Squatting leg.
    pub side: Side,
    /// Subject height, m.
    pub height: f64,
    /// Subject sex (table means).
    pub sex: Sex,
    /// Fractional uniform perturbation of the true body measures away from the tables.
    pub body_variation: f64,
    /// Sensor misplacement bounds.
    pub misplacement: Misplacement,
    /// Sensor errors.
    pub errors: SensorErrors,
    /// Soft-tissue artefact of tibia, thigh and back sensor: extra sensor rotation at 90°
    /// of knee flexion (proportional to flexion), rad.
    pub soft_tissue: [f64; 3],
    /// Number of squats.
    pub squats: usize,
    /// Quiet standing before the first squat, s.
    pub standing_before: f64,
    /// Quiet standing after the last squat, s.
    pub standing_after: f64,
    /// Lowest and highest per-sensor sample rate, Hz (intervals are 1/U(lo, hi)).
    pub rate_hz: (f64, f64),
    /// Probability that a sample is dropped.
    pub drop_rate: f64,
    /// Standard deviation of the standing posture's joint angles away from 0, rad.
    pub standing_offset_sd: f64,
    /// Per joint coordinate (ankle IR, Add, flexion, knee, hip flexion, Add, IR): its
    /// standing posture is drawn (diagnosis: `false` stands at 0 with every draw kept, so
    /// the rest of the session is the same).
    pub standing_offset_on: [bool; N_JOINTS],
    /// Per sensor (tibia, thigh, back): its accelerometer bias is drawn (diagnosis: `false`
    /// zeroes the drawn bias, its random walk kept, so the rest of the session is the same).
    pub accel_bias_on: [bool; 3],
    /// Obliquity of the knee's flexion axis: tilt in the frontal plane (about the anterior
    /// axis) and turn in the transverse plane (about the vertical), rad, as on a right leg;
    /// a left leg's is its mirror image (both negated in the shared segment frame, since
    /// 2026-12-21); 0 = the ideal medio-lateral hinge of the estimator's default model.
    pub knee_axis_tilt: f64,
    /// See `knee_axis_tilt`.
    pub knee_axis_turn: f64,
    /// Secondary knee motion coupled to flexion ([`KneeCoupling::NONE`]: a hinge).
    pub knee: KneeCoupling,
    /// Postural sway through the whole session: RMS of the ankle-flexion sway, rad (ankle
    /// adduction and hip flexion sway half as much, hip adduction 0.3×), each the sum of
    /// three sinusoids of 0.1–0.8 Hz; 0 = none. Drawn from its own random stream, so the
    /// session's other draws do not depend on it (docs/simulator.md, "Quiet standing
    /// sways").
    pub postural_sway: f64,
    /// The pelvis' turn about the vertical at the depth of each squat, rad, in proportion
    /// to the squat's progress (the squat profile), on top of the heading the leg's own
    /// rotations give it; positive turns a right leg's pelvis to the left (the left leg's
    /// is the mirror image). 0 = none (`SimConfig::default`). docs/simulator.md, "The pelvis
    /// turns".
    pub pelvis_turn: f64,
    /// Real-body effects the family leaves out (soft-tissue rotation and translation driven
    /// by hip and knee flexion, tremor, impact vibration, a hip-centre error);
    /// [`Realism::NONE`] everywhere but in [`SimConfig::realistic`]. docs/simulator.md,
    /// "The realistic family".
    pub realism: Realism,
    /// The room's magnetic field and the sensors' compasses ([`MagField::OFF`]: none
    /// streamed). Only plan sessions (`Plan`, `Plans`) read it; its draws are its own, so
    /// turning it on changes no other signal. docs/simulator.md, "The compass".
    pub mag: MagField,
    /// Bursts of lost samples (a wireless link's drop-outs: [`Dropouts::NONE`] everywhere
    /// but where asked for). Only plan sessions read it; its draws are its own, so turning
    /// it on removes samples and changes no other signal. docs/simulator.md, "Drop-outs".
    pub dropouts: Dropouts,
}

/// Bursts of lost samples: windows in which a sensor's samples never arrive, as a wireless
/// link drops out (the 3-Space dongle shares one radio between its sensors and reports lost
/// reception, docs/threespace-protocol.md; issue 26's stand-in unplugged a port for 2 s).
/// Window starts are a Poisson process of `per_min` per minute over the session, each
/// `min_s`–`max_s` long (uniform); with `shared` every sensor loses the same windows (one
/// radio), otherwise each sensor has its own.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dropouts {
    /// Windows per minute (0: none).
    pub per_min: f64,
    /// Shortest window, s.
    pub min_s: f64,
    /// Longest window, s.
    pub max_s: f64,
    /// All sensors lose the same windows.
    pub shared: bool,
}

impl Dropouts {
    /// No drop-outs.
    pub const NONE: Dropouts = Dropouts {
        per_min: 0.0,
        min_s: 0.0,
        max_s: 0.0,
        shared: true,
    };

    /// The windows of one sensor over `duration` s (`k`: tibia, thigh, back), `(start, end)`
    /// in s, drawn from `seed` alone.
    pub fn windows(&self, seed: u64, k: usize, duration: f64) -> Vec<(f64, f64)> {
        let valid = self.per_min > 0.0
            && self.min_s >= 0.0
            && self
                .max_s
                .partial_cmp(&self.min_s)
                .is_some_and(|o| o.is_ge());
        if !valid {
            return Vec::new();
        }
        let stream = if self.shared { 0 } else { k as u64 + 1 };
        let mut rng = StdRng::seed_from_u64(seed ^ 0x6472_6f70_6f75_7473 ^ (stream << 56));
        let rate = self.per_min / 60.0;
        let mut out = Vec::new();
        let mut t = 0.0;
        loop {
            // exponential gaps between window starts
            t += -(1.0 - rng.random::<f64>()).ln() / rate;
            if t >= duration {
                return out;
            }
            let len = if self.max_s > self.min_s {
                rng.random_range(self.min_s..self.max_s)
            } else {
                self.min_s
            };
            out.push((t, t + len));
            t += len;
        }
    }
}

/// The knee's secondary rotations as functions of (contract) knee flexion θ, Grood–Suntay:
/// tibial internal rotation `IR(θ) = ir_offset + ir_gain · g(θ)` with `g(0) = 0`,
/// `g(90°) = 1`, rising as `1 − exp(−θₑ/ir_scale)` (steepest near extension), where the
/// effective flexion θₑ starts at `ir_onset` and saturates at `ir_plateau` (both smooth,
/// softplus of width 5°); adduction (varus +) a mid-range hump
/// `add_peak · (θ/add_peak_at) · exp(1 − θ/add_peak_at)`. Angles in rad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KneeCoupling {
    /// Tibial internal rotation gained from 0 to 90° flexion, rad.
    pub ir_gain: f64,
    /// Angular scale of the exponential rise, rad.
    pub ir_scale: f64,
    /// Flexion where the rise starts, rad.
    pub ir_onset: f64,
    /// Flexion above which the rotation stays constant, rad.
    pub ir_plateau: f64,
    /// Tibial rotation at full extension, rad.
    pub ir_offset: f64,
    /// Peak knee adduction (varus +, valgus −), rad.
    pub add_peak: f64,
    /// Flexion at the adduction peak, rad.
    pub add_peak_at: f64,
}

impl KneeCoupling {
    /// A hinge: no secondary motion.
    pub const NONE: KneeCoupling = KneeCoupling {
        ir_gain: 0.0,
        ir_scale: 40.0 * DEG,
        ir_onset: 0.0,
        ir_plateau: 10.0,
        ir_offset: 0.0,
        add_peak: 0.0,
        add_peak_at: 45.0 * DEG,
    };

    /// Walker et al. (1988), the coupling of the Rajagopal/Lai models: ≈9° at 30°, ≈13° at
    /// 60°, 15° at 90°, adduction ≤ 2° near 45°.
    pub const WALKER: KneeCoupling = KneeCoupling {
        ir_gain: 15.0 * DEG,
        ir_scale: 40.0 * DEG,
        ir_onset: 0.0,
        ir_plateau: 10.0,
        ir_offset: 0.0,
        add_peak: 2.0 * DEG,
        add_peak_at: 45.0 * DEG,
    };

    fn is_none(&self) -> bool {
        self.ir_gain == 0.0 && self.ir_offset == 0.0 && self.add_peak == 0.0
    }

    /// (tibial internal rotation, adduction) at knee flexion `theta`, rad.
    pub fn at(&self, theta: f64) -> [f64; 2] {
        let w = 5.0 * DEG;
        let softplus = |x: f64| {
            if x > 20.0 * w {
                x
            } else {
                w * (x / w).exp().ln_1p()
            }
        };
        let eff = |th: f64| {
            let e = softplus(th - self.ir_onset) - softplus(-self.ir_onset);
            let top = self.ir_plateau - self.ir_onset;
            top - softplus(top - e)
        };
        let g = |th: f64| 1.0 - (-eff(th) / self.ir_scale).exp();
        let (g0, g90) = (g(0.0), g(90.0 * DEG));
        let ir = if self.ir_gain == 0.0 {
            self.ir_offset
        } else {
            self.ir_offset + self.ir_gain * (g(theta) - g0) / (g90 - g0)
        };
        let x = theta / self.add_peak_at;
        [ir, self.add_peak * x * (1.0 - x).exp()]
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            side: Side::Right,
            height: 1.72,
            sex: Sex::Female,
            body_variation: 0.05,
            misplacement: Misplacement::realistic(),
            errors: SensorErrors::default(),
            soft_tissue: [0.0; 3],
            squats: 5,
            standing_before: 3.0,
            standing_after: 2.0,
            rate_hz: (80.0, 100.0),
            drop_rate: 0.01,
            standing_offset_sd: 1.0 * DEG,
            standing_offset_on: [true; N_JOINTS],
            accel_bias_on: [true; 3],
            knee_axis_tilt: 0.0,
            knee_axis_turn: 0.0,
            knee: KneeCoupling::NONE,
            postural_sway: 0.0,
            pelvis_turn: 0.0,
            realism: Realism::NONE,
            mag: MagField::OFF,
            dropouts: Dropouts::NONE,
        }
    }
}

impl SimConfig {
    /// A subject of the simulator family (docs/simulator.md): height U(1.50, 1.95) m, either
    /// sex; knee: tibial IR gain U(5°, 15°) by 90°, rise scale U(25°, 60°), a later onset
    /// U(5°, 25°) for a third of subjects, a plateau U(45°, 80°) for another third, an
    /// offset U(−3°, 3°); adduction hump ±U(1°, 5°) peaking at U(30°, 60°); flexion axis
    /// tilted N(0, 1.6°) in the frontal and N(0, 2.7°) in the transverse plane; soft-tissue
    /// artefact at 90° flexion thigh U(2°, 6°), shank U(1°, 3°), back U(0.5°, 1.5°);
    /// standing posture N(0, 1°) per angle; sensor errors of algorithm.md §9.3 (middle).
    pub fn family(seed: u64, side: Side) -> SimConfig {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x6b6e_6565_6661_6d31);
        let u = |rng: &mut StdRng, lo: f64, hi: f64| rng.random_range(lo..hi);
        let height = u(&mut rng, 1.50, 1.95);
        let sex = if rng.random::<bool>() {
            Sex::Male
        } else {
            Sex::Female
        };
        let shape = rng.random_range(0..3u32);
        let knee = KneeCoupling {
            ir_gain: u(&mut rng, 5.0, 15.0) * DEG,
            ir_scale: u(&mut rng, 25.0, 60.0) * DEG,
            ir_onset: if shape == 1 {
                u(&mut rng, 5.0, 25.0) * DEG
            } else {
                0.0
            },
            ir_plateau: if shape == 2 {
                u(&mut rng, 45.0, 80.0) * DEG
            } else {
                10.0
            },
            ir_offset: u(&mut rng, -3.0, 3.0) * DEG,
            add_peak: u(&mut rng, 1.0, 5.0) * DEG * if rng.random::<bool>() { 1.0 } else { -1.0 },
            add_peak_at: u(&mut rng, 30.0, 60.0) * DEG,
        };
        let tilt = (normal(&mut rng, 1.6 * DEG)).clamp(-6.0 * DEG, 6.0 * DEG);
        let turn = (normal(&mut rng, 2.7 * DEG)).clamp(-8.0 * DEG, 8.0 * DEG);
        let soft_tissue = [
            u(&mut rng, 1.0, 3.0) * DEG,
            u(&mut rng, 2.0, 6.0) * DEG,
            u(&mut rng, 0.5, 1.5) * DEG,
        ];
        // (drawn last: the draws above stay those of the family before the sway)
        let postural_sway = u(&mut rng, 0.1, 0.4) * DEG;
        // (and the pelvis' turn after it, since 2026-12-21, sixth session)
        let pelvis_turn = normal(&mut rng, 6.0 * DEG).clamp(-15.0 * DEG, 15.0 * DEG);
        SimConfig {
            seed,
            side,
            height,
            sex,
            soft_tissue,
            postural_sway,
            pelvis_turn,
            knee_axis_tilt: tilt,
            knee_axis_turn: turn,
            knee,
            ..SimConfig::default()
        }
    }
}

pub mod magnetic;
mod mount;
mod plan;
mod realism;
pub use plan::{
    Activity, Annotations, MountChange, MountChangeKind, Phase, PhaseKind, Plans, TurnMark,
};
pub use realism::{FD_STEP, Pose, Realism, signals_of_pose};

/// A simulated session.
#[derive(Clone, Debug)]
pub struct SimSession {
    /// The configuration it was made from.
    pub config: SimConfig,
    /// True body measures.
    pub measures: BodyMeasures,
    /// True model: measures and the sensors' true placement.
    pub model: LegModel,
    /// Secondary knee motion.
    pub knee: KneeCoupling,
    /// Trial recording, time-ordered.
    pub recording: Vec<ImuSample>,
    /// Calibration recording (table, move, stand), time-ordered, on its own clock from 0.
    pub calibration: Vec<ImuSample>,
    /// Table pose of the calibration: `R_W←S` of every sensor lying on the table.
    pub table_rotation: Matrix3<f64>,
    /// Reference contract angles on the 200 Hz grid: (time s, angles rad).
    pub truth: Vec<(f64, [f64; N_JOINTS])>,
    /// The body the signals come from: `model` but for the joint-centre error of
    /// [`Realism::hip_centre_error`] (the hip centre, and with it the thigh's length and the
    /// back sensor's position from the hip, are not where `model` says). Equal to `model`
    /// without realism. The truth's angles are the same on both.
    pub body: LegModel,
    /// Phases and foot contacts of a plan session ([`SimSession::generate_plan`]); empty
    /// for the squat sessions of [`SimSession::generate`].
    pub annotations: Annotations,
    motion: Motion,
    plan: Option<Box<plan::PlanMotion>>,
    real: realism::Realizer,
}

/// Smooth squat motion in contract angles (rad), C² everywhere.
#[derive(Clone, Debug)]
struct Motion {
    offsets: [f64; N_JOINTS],
    /// (start s, period s, amplitude per angle rad)
    cycles: Vec<(f64, f64, [f64; N_JOINTS])>,
    /// Coloured noise: per angle, sinusoids (amplitude rad, angular frequency rad/s, phase).
    wobble: Vec<[(f64, f64, f64); 4]>,
    /// Postural sway, all the time: per angle, sinusoids as `wobble`'s.
    sway: [[(f64, f64, f64); 3]; N_JOINTS],
    duration: f64,
    /// The pelvis' extra heading at the depth of a squat, rad (already mirrored for the
    /// left leg: a heading in the shared frame).
    pelvis_turn: f64,
}

/// One squat's profile `τ` (s) into a squat of `period` (s), with its first and second
/// time derivatives (1/s, 1/s²); `None` outside the squat. s = b², b = ½(1 − cos ωτ): 0 at
/// both ends, 1 at the depth, its second derivative 0 at both ends (C² motion, as the
/// accelerometer needs).
fn squat_profile(tau: f64, period: f64) -> Option<(f64, f64, f64)> {
    if tau <= 0.0 || tau >= period {
        return None;
    }
    let w = std::f64::consts::TAU / period;
    let (sn, cs) = (w * tau).sin_cos();
    let b = 0.5 * (1.0 - cs);
    let bd = 0.5 * w * sn;
    let bdd = 0.5 * w * w * cs;
    Some((b * b, 2.0 * b * bd, 2.0 * (bd * bd + b * bdd)))
}

/// What drives the chain: contract angles with their rates and accelerations, and the
/// pelvis' extra heading (the squat sessions' [`Motion`], a plan's [`plan::PlanMotion`]).
trait AngleSource {
    /// Contract angles (rad), rates (rad/s) and accelerations (rad/s²) at `t` (s).
    fn angles(&self, t: f64) -> ([f64; N_JOINTS], [f64; N_JOINTS], [f64; N_JOINTS]);
    /// Whether the pelvis takes an extra heading at all.
    fn turns(&self) -> bool;
    /// The pelvis' extra heading at `t`, rad, in the shared frame.
    fn turn_at(&self, t: f64) -> f64;
}

impl AngleSource for Motion {
    fn angles(&self, t: f64) -> ([f64; N_JOINTS], [f64; N_JOINTS], [f64; N_JOINTS]) {
        self.eval(t)
    }
    fn turns(&self) -> bool {
        self.pelvis_turn != 0.0
    }
    fn turn_at(&self, t: f64) -> f64 {
        self.pelvis_turn * self.depth(t)
    }
}

impl Motion {
    /// No motion at all (the placeholder of a plan session).
    fn still() -> Motion {
        Motion {
            offsets: [0.0; N_JOINTS],
            cycles: Vec::new(),
            wobble: Vec::new(),
            sway: [[(0.0, 0.0, 0.0); 3]; N_JOINTS],
            duration: 0.0,
            pelvis_turn: 0.0,
        }
    }

    /// The squats' progress at `t` (s): the squat profile, 0 standing, 1 at the depth.
    fn depth(&self, t: f64) -> f64 {
        self.cycles
            .iter()
            .filter_map(|&(start, period, _)| squat_profile(t - start, period))
            .map(|(s, _, _)| s)
            .sum()
    }

    /// Contract angles, rates and accelerations at time `t` (s).
    fn eval(&self, t: f64) -> ([f64; N_JOINTS], [f64; N_JOINTS], [f64; N_JOINTS]) {
        let mut a = self.offsets;
        let mut v = [0.0; N_JOINTS];
        let mut acc = [0.0; N_JOINTS];
        for (i, waves) in self.sway.iter().enumerate() {
            for &(amp, w, ph) in waves {
                let (sn, cs) = (w * t + ph).sin_cos();
                a[i] += amp * sn;
                v[i] += amp * w * cs;
                acc[i] -= amp * w * w * sn;
            }
        }
        for &(start, period, amp) in &self.cycles {
            let Some((s, sd, sdd)) = squat_profile(t - start, period) else {
                continue;
            };
            for i in 0..N_JOINTS {
                a[i] += amp[i] * s;
                v[i] += amp[i] * sd;
                acc[i] += amp[i] * sdd;
            }
        }
        // Coloured noise, faded in and out around the squats so that quiet standing is quiet.
        let (first, last) = match (self.cycles.first(), self.cycles.last()) {
            (Some(f), Some(l)) => (f.0, l.0 + l.1),
            _ => return (a, v, acc),
        };
        let ramp = 0.5;
        let (e1, e1d, e1dd) = smoothstep7((t - first) / ramp);
        let (e2, e2d, e2dd) = smoothstep7((last - t) / ramp);
        let (e, ed, edd) = (
            e1 * e2,
            (e1d * e2 - e1 * e2d) / ramp,
            (e1dd * e2 - 2.0 * e1d * e2d + e1 * e2dd) / (ramp * ramp),
        );
        if e == 0.0 && ed == 0.0 && edd == 0.0 {
            return (a, v, acc);
        }
        for (i, waves) in self.wobble.iter().enumerate() {
            let (mut w0, mut w1, mut w2) = (0.0, 0.0, 0.0);
            for &(amp, w, ph) in waves {
                let (sn, cs) = (w * t + ph).sin_cos();
                w0 += amp * sn;
                w1 += amp * w * cs;
                w2 -= amp * w * w * sn;
            }
            a[i] += e * w0;
            v[i] += ed * w0 + e * w1;
            acc[i] += edd * w0 + 2.0 * ed * w1 + e * w2;
        }
        (a, v, acc)
    }
}

// A bound or spread of 0 still takes its draw from the stream (and returns 0): switching
// one source off (`SensorErrors`, `Misplacement`, `standing_offset_sd`) keeps every later
// draw, the sample times, the table pose, the noise of the other sources, as they were.
// (Until 2026-12-21 it took none, so a diagnosis that zeroed one source also re-drew the
// rest of the session.) The draw is the same as a non-zero one's, so sessions without a
// zero are unchanged.
fn uniform(rng: &mut StdRng, bound: f64) -> f64 {
    if bound > 0.0 {
        rng.random_range(-bound..bound)
    } else {
        let _ = rng.random_range(-1.0..1.0);
        0.0
    }
}

fn normal(rng: &mut StdRng, sd: f64) -> f64 {
    if sd > 0.0 {
        Normal::new(0.0, sd).unwrap().sample(rng)
    } else {
        let _: f64 = rng.sample(rand_distr::StandardNormal);
        0.0
    }
}

/// Per-sensor error realisation.
#[derive(Clone, Copy, Debug)]
struct ErrorState {
    gyro_m: Matrix3<f64>,
    accel_m: Matrix3<f64>,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
}

fn draw_errors(rng: &mut StdRng, e: &SensorErrors) -> ErrorState {
    let mat = |rng: &mut StdRng| {
        Matrix3::from_fn(|r, c| {
            if r == c {
                1.0 + normal(rng, e.scale_sd)
            } else {
                normal(rng, e.cross_axis_sd)
            }
        })
    };
    let gyro_m = mat(rng);
    let accel_m = mat(rng);
    let gyro_bias = Vector3::from_fn(|_, _| normal(rng, e.gyro_bias_sd));
    let accel_bias = Vector3::from_fn(|_, _| normal(rng, e.accel_bias_sd));
    ErrorState {
        gyro_m,
        accel_m,
        gyro_bias,
        accel_bias,
    }
}

/// Adds errors to ideal signals sampled at `times` (one sensor), advancing its bias walks.
fn corrupt(
    rng: &mut StdRng,
    e: &SensorErrors,
    st: &mut ErrorState,
    dt: f64,
    rate_hz: f64,
    gyro: Vector3<f64>,
    accel: Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let sq = dt.max(0.0).sqrt();
    for i in 0..3 {
        st.gyro_bias[i] += normal(rng, e.gyro_bias_walk * sq);
        st.accel_bias[i] += normal(rng, e.accel_bias_walk * sq);
    }
    let gn = e.gyro_noise_density * rate_hz.sqrt();
    let an = e.accel_noise_density * rate_hz.sqrt();
    let g = st.gyro_m * gyro + st.gyro_bias + Vector3::from_fn(|_, _| normal(rng, gn));
    let a = st.accel_m * accel + st.accel_bias + Vector3::from_fn(|_, _| normal(rng, an));
    (g, a)
}

fn sample_times(rng: &mut StdRng, cfg: &SimConfig, duration: f64) -> Vec<f64> {
    let (lo, hi) = cfg.rate_hz;
    let mut t = rng.random_range(0.0..1.0 / hi);
    let mut out = Vec::with_capacity((duration * hi) as usize + 2);
    while t < duration {
        if cfg.drop_rate <= 0.0 || rng.random::<f64>() >= cfg.drop_rate {
            out.push(t);
        }
        t += 1.0
            / if hi > lo {
                rng.random_range(lo..hi)
            } else {
                lo
            };
    }
    out
}

fn build_motion(rng: &mut StdRng, cfg: &SimConfig) -> Motion {
    let offsets: [f64; N_JOINTS] = std::array::from_fn(|i| {
        let x = normal(rng, cfg.standing_offset_sd);
        if cfg.standing_offset_on[i] { x } else { 0.0 }
    });
    // Peak ranges, degrees (algorithm.md §9.1): IR, Add, DF, knee, hip flex (+5° trunk
    // lean), hip add, hip IR.
    let ranges: [(f64, f64); N_JOINTS] = [
        (2.0, 5.0),
        (3.0, 6.0),
        (20.0, 30.0),
        (60.0, 90.0),
        (35.0, 65.0),
        (5.0, 10.0),
        (3.0, 8.0),
    ];
    let base: [f64; N_JOINTS] =
        std::array::from_fn(|i| rng.random_range(ranges[i].0..ranges[i].1) * DEG);
    let mut cycles = Vec::with_capacity(cfg.squats);
    let mut t = cfg.standing_before;
    for _ in 0..cfg.squats {
        let period = 3.5 * rng.random_range(0.9..1.1);
        let amp: [f64; N_JOINTS] = std::array::from_fn(|i| base[i] * rng.random_range(0.9..1.1));
        cycles.push((t, period, amp));
        t += period;
    }
    let duration = t + cfg.standing_after;
    // ≈0.5° RMS of smooth coloured noise per angle while squatting: four sinusoids between
    // 0.2 and 1.2 Hz with random amplitudes and phases.
    let wobble = (0..N_JOINTS)
        .map(|_| {
            std::array::from_fn(|_| {
                (
                    normal(rng, 0.35 * DEG),
                    std::f64::consts::TAU * rng.random_range(0.2..1.2),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
        })
        .collect();
    // Postural sway, from its own stream: per angle three sinusoids of 0.1–0.8 Hz whose
    // amplitudes give the angle's RMS (ankle flexion `postural_sway`, ankle adduction and
    // hip flexion half of it, hip adduction 0.3 of it).
    let mut sway_rng = StdRng::seed_from_u64(cfg.seed ^ 0x7377_6179_5f5f_5f31);
    let share = [0.0, 0.5, 1.0, 0.0, 0.5, 0.3, 0.0];
    let sway = std::array::from_fn(|i| {
        std::array::from_fn(|_| {
            (
                // three sinusoids of amplitude A have RMS A·√(3/2)
                cfg.postural_sway * share[i] / 1.5f64.sqrt(),
                std::f64::consts::TAU * sway_rng.random_range(0.1..0.8),
                sway_rng.random_range(0.0..std::f64::consts::TAU),
            )
        })
    });
    Motion {
        offsets,
        cycles,
        wobble,
        sway,
        duration,
        pelvis_turn: match cfg.side {
            Side::Right => cfg.pelvis_turn,
            Side::Left => -cfg.pelvis_turn,
        },
    }
}

/// The C³ smoothstep `35x⁴ − 84x⁵ + 70x⁶ − 20x⁷` on \[0, 1\] (0 below, 1 above) with its
/// first and second derivatives.
fn smoothstep7(x: f64) -> (f64, f64, f64) {
    if x <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if x >= 1.0 {
        return (1.0, 0.0, 0.0);
    }
    let (x2, x3) = (x * x, x * x * x);
    (
        x2 * x2 * (35.0 - 84.0 * x + 70.0 * x2 - 20.0 * x3),
        x3 * (140.0 - 420.0 * x + 420.0 * x2 - 140.0 * x3),
        x2 * (420.0 - 1680.0 * x + 2100.0 * x2 - 840.0 * x3),
    )
}

/// Contract angles of the motion at `t` for `model` (rad).
fn truth_angles<M: AngleSource>(
    model: &LegModel,
    knee: &KneeCoupling,
    motion: &M,
    t: f64,
) -> [f64; N_JOINTS] {
    imupose_model::kinematics::contract_angles(model, &joint_state(model, knee, motion, t)).0
}

/// Joint coordinates of the motion at `t` (no hip counter-rotation), with the knee's
/// secondary angles from the coupling at the motion's flexion.
fn raw_state<M: AngleSource>(knee: &KneeCoupling, motion: &M, t: f64) -> JointState {
    let (a, v, acc) = motion.angles(t);
    let mut js = JointState::from_anatomical(&a, &v, &acc);
    if !knee.is_none() {
        let h = 1e-4;
        let f = |t: f64| knee.at(motion.angles(t).0[3]);
        let (k0, kp, km) = (f(t), f(t + h), f(t - h));
        for i in 0..2 {
            js.knee2[i] = k0[i];
            js.knee2d[i] = (kp[i] - km[i]) / (2.0 * h);
            js.knee2dd[i] = (kp[i] - 2.0 * k0[i] + km[i]) / (h * h);
        }
    }
    js
}

/// Joint coordinates of the motion at `t`. With an oblique or non-hinge knee the hip's
/// internal rotation is counter-rotated so that the pelvis heading stays what it would be
/// with the ideal hinge, instead of being turned by the knee's obliquity and screw-home
/// rotation (the foot is fixed, so the femur turns externally over the tibia and the hip
/// takes it up), plus the session's own pelvis turn ([`SimConfig::pelvis_turn`]: a real
/// pelvis turns by several degrees in a single-leg squat, docs/simulator.md). Its rate
/// and acceleration come from central differences of that correction (smooth, since the
/// motion is).
fn joint_state<M: AngleSource>(
    model: &LegModel,
    knee: &KneeCoupling,
    motion: &M,
    t: f64,
) -> JointState {
    let mut js = raw_state(knee, motion, t);
    if model.knee_axis == Vector3::y() && knee.is_none() && !motion.turns() {
        return js;
    }
    let h = 1e-3;
    let d0 = hip_counter_rotation(model, knee, motion, t);
    let (dp, dm) = (
        hip_counter_rotation(model, knee, motion, t + h),
        hip_counter_rotation(model, knee, motion, t - h),
    );
    js.q[6] += d0;
    js.qd[6] += (dp - dm) / (2.0 * h);
    js.qdd[6] += (dp - 2.0 * d0 + dm) / (h * h);
    js
}

/// The change of q₇ (rad) that gives the pelvis, on the real-knee model, the heading it
/// has on the ideal-hinge model plus the session's pelvis turn at the squat's progress
/// (Newton steps).
fn hip_counter_rotation<M: AngleSource>(
    model: &LegModel,
    knee: &KneeCoupling,
    motion: &M,
    t: f64,
) -> f64 {
    let full = raw_state(knee, motion, t);
    let statics = |mut s: JointState| {
        s.qd = [0.0; N_JOINTS];
        s.qdd = [0.0; N_JOINTS];
        s.knee2d = [0.0; 2];
        s.knee2dd = [0.0; 2];
        s
    };
    let full = statics(full);
    let ideal_model = LegModel {
        knee_axis: Vector3::y(),
        ..*model
    };
    let ideal = JointState {
        knee2: [0.0; 2],
        ..full
    };
    let heading = |m: &LegModel, s: &JointState, q7: f64| {
        let mut s = *s;
        s.q[6] = q7;
        imupose_model::kinematics::pelvis_heading(&chain(m, &s).pelvis)
    };
    let target = heading(&ideal_model, &ideal, full.q[6]) + motion.turn_at(t);
    let mut q7 = full.q[6];
    for _ in 0..4 {
        let f = heading(model, &full, q7) - target;
        let df = (heading(model, &full, q7 + 1e-6) - heading(model, &full, q7 - 1e-6)) / 2e-6;
        if df.abs() < 1e-6 {
            break;
        }
        q7 -= f / df;
    }
    q7 - full.q[6]
}

/// Axis of the soft-tissue extra rotation of sensor `k`, in the segment frame (x anterior,
/// y left, z up): thigh clusters rotate mainly about the medio-lateral axis in step with
/// flexion, with some axial rotation (Barré et al. 2017; Akbarshahi et al. 2010); the
/// shank's artefact is smaller and mostly axial; the sacrum's is small. Given for the
/// right leg; the left leg's is its mirror image in the sagittal plane (a rotation axis
/// is a pseudovector: (x, y, z) → (−x, y, −z), the same angle), so that an artefact turns
/// both legs the same way anatomically (internally, say) and not the same way in the
/// room.
fn soft_tissue_axis(k: usize, side: Side) -> Vector3<f64> {
    let right = match k {
        0 => Vector3::new(0.2, 0.3, 1.0),
        1 => Vector3::new(0.2, 1.0, 0.4),
        _ => Vector3::new(0.3, 1.0, 0.2),
    };
    let u = match side {
        Side::Right => right,
        Side::Left => Vector3::new(-right.x, right.y, -right.z),
    };
    u.normalize()
}

/// Soft-tissue artefact of sensor `k` at `t`: its axis in the segment frame, its angle
/// (rad) and rate (rad/s), `φ = soft_tissue[k] · knee flexion / 90°`.
fn soft_tissue_rotation<M: AngleSource>(
    cfg: &SimConfig,
    motion: &M,
    k: usize,
    t: f64,
) -> (Vector3<f64>, f64, f64) {
    let (a, v, _) = motion.angles(t);
    let scale = cfg.soft_tissue[k] / (90.0 * DEG);
    (soft_tissue_axis(k, cfg.side), scale * a[3], scale * v[3])
}

impl SimSession {
    /// Simulates a whole session.
    pub fn generate(cfg: &SimConfig) -> SimSession {
        let mut rng = StdRng::seed_from_u64(cfg.seed);
        let (measures, model) = Self::draw_body(&mut rng, cfg);
        let motion = build_motion(&mut rng, cfg);
        let body = realism::body_of(&model, &cfg.realism);
        let mut errors: [ErrorState; 3] = std::array::from_fn(|k| {
            let mut e = draw_errors(&mut rng, &cfg.errors);
            if !cfg.accel_bias_on[k] {
                e.accel_bias = Vector3::zeros();
            }
            e
        });

        // Table pose: sensors flat, x forward, z up, with a random heading within ±20°.
        let table_rotation =
            Rotation3::from_axis_angle(&Vector3::z_axis(), uniform(&mut rng, 20.0 * DEG))
                .into_inner();
        let calibration = Self::calibration_recording(
            &mut rng,
            cfg,
            &model,
            &joint_state(&model, &cfg.knee, &motion, 0.0),
            &table_rotation,
            &mut errors,
        );

        let real = realism::Realizer::new(cfg, Vec::new());
        let mut recording = Vec::new();
        for (k, err) in errors.iter_mut().enumerate() {
            let times = sample_times(&mut rng, cfg, motion.duration);
            let mut last = 0.0;
            for &t in &times {
                let (gyro, accel) = if real.active() {
                    let pose = |t: f64| {
                        real.sensor_pose(cfg, &body, &motion, &realism::Pose::IDENTITY, k, t)
                    };
                    realism::signals_of_pose(pose, t)
                } else {
                    Self::ideal(cfg, &model, &motion, k, t)
                };
                let (g, a) = corrupt(&mut rng, &cfg.errors, err, t - last, 90.0, gyro, accel);
                last = t;
                recording.push(ImuSample {
                    sensor: SensorId::ALL[k],
                    time_s: t,
                    gyro: g.into(),
                    accel: a.into(),
                    mag: None,
                });
            }
        }
        recording.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        let steps = (motion.duration / 0.005).floor() as usize;
        let truth = (0..=steps)
            .map(|i| {
                let t = i as f64 * 0.005;
                (t, truth_angles(&model, &cfg.knee, &motion, t))
            })
            .collect();
        SimSession {
            config: *cfg,
            measures,
            model,
            knee: cfg.knee,
            recording,
            calibration,
            table_rotation,
            truth,
            body,
            annotations: Annotations::default(),
            motion,
            plan: None,
            real,
        }
    }

    /// The true body measures and model (sensor placement, knee axis) of a session: the
    /// first draws of its main stream, shared by [`SimSession::generate`] and
    /// [`SimSession::generate_plan`] (same seed, same body).
    fn draw_body(rng: &mut StdRng, cfg: &SimConfig) -> (BodyMeasures, LegModel) {
        let mut measures = BodyMeasures::from_height(cfg.height, cfg.sex);
        let v = cfg.body_variation;
        let mut vary = |x: &mut f64| *x *= 1.0 + uniform(rng, v);
        vary(&mut measures.tibia_length);
        vary(&mut measures.thigh_length);
        vary(&mut measures.pelvic_width);
        vary(&mut measures.pelvic_depth);
        vary(&mut measures.leg_length);
        vary(&mut measures.calf_circumference);
        vary(&mut measures.thigh_circumference);
        let mut model = nominal_model(&measures, cfg.side);
        for k in 0..3 {
            let [r, p, y] = cfg.misplacement.orientation[k];
            let mount = &mut model.mounts[k];
            mount.rotation = offset_rotation(
                &mount.rotation,
                uniform(rng, r),
                uniform(rng, p),
                uniform(rng, y),
            );
            let b = cfg.misplacement.position[k];
            mount.position += Vector3::new(uniform(rng, b), uniform(rng, b), uniform(rng, b));
        }
        if cfg.knee_axis_tilt != 0.0 || cfg.knee_axis_turn != 0.0 {
            // Anatomical: the left knee's obliquity is the mirror image of the right's
            // (rotations about x and z negate, as the contract's angles do).
            let mirror = match cfg.side {
                Side::Right => 1.0,
                Side::Left => -1.0,
            };
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), mirror * cfg.knee_axis_turn)
                * Rotation3::from_axis_angle(&Vector3::x_axis(), mirror * cfg.knee_axis_tilt);
            model.knee_axis = (r * Vector3::y()).normalize();
        }
        (measures, model)
    }

    /// The segment orientations (`R_W←segment` of shank, thigh, pelvis, the frames of
    /// [`chain`]) that the sensors' exact orientations at `t` (s) imply through their true
    /// mounts: the bones turned by each sensor's soft-tissue artefact, `R_seg · Rot(u, φ)`.
    /// What an estimator without a model of the soft tissue sees at best.
    pub fn segments_seen_at(&self, t: f64) -> [Matrix3<f64>; 3] {
        let c = chain(&self.model, &self.joint_state_at(t));
        let root = self.root_at(t).r;
        let segs = [c.shank.rotation, c.thigh.rotation, c.pelvis.rotation].map(|r| root * r);
        let (a, v, _) = match &self.plan {
            Some(p) => p.angles(t),
            None => self.motion.angles(t),
        };
        let eps = 0.05;
        let speed = (v[2] * v[2] + v[3] * v[3] + v[4] * v[4] + eps * eps).sqrt() - eps;
        std::array::from_fn(|k| {
            // the realism's rotation against the bone (none without it), and a slip's or
            // re-strap's turn of the mount (seen as the segment's through the first mount)
            let (rot, _) = self.real.offset(k, t, a[4], a[3], speed);
            let mut real = Rotation3::from_scaled_axis(rot).into_inner();
            if let Some((m, _)) = self.real.mount_change(k, t) {
                real *= m;
            }
            if self.config.soft_tissue[k] == 0.0 {
                return segs[k] * real;
            }
            let (u, phi, _) = match &self.plan {
                Some(p) => soft_tissue_rotation(&self.config, &**p, k, t),
                None => soft_tissue_rotation(&self.config, &self.motion, k, t),
            };
            segs[k]
                * Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(u), phi).into_inner()
                * real
        })
    }

    /// The motion's joint coordinates at `t` (s): what drives the chain.
    pub fn joint_state_at(&self, t: f64) -> JointState {
        match &self.plan {
            Some(p) => joint_state(&self.model, &self.knee, &**p, t),
            None => joint_state(&self.model, &self.knee, &self.motion, t),
        }
    }

    /// The session's duration, s.
    pub fn duration(&self) -> f64 {
        match &self.plan {
            Some(p) => p.duration,
            None => self.motion.duration,
        }
    }

    /// Ideal signals of sensor `k` at time `t`, with soft-tissue artefact.
    fn ideal(
        cfg: &SimConfig,
        model: &LegModel,
        motion: &Motion,
        k: usize,
        t: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let js = joint_state(model, &cfg.knee, motion, t);
        let c = chain(model, &js);
        let seg = [c.shank, c.thigh, c.pelvis][k];
        let s = seg.sensor_signals(&model.mounts[k]);
        if cfg.soft_tissue[k] == 0.0 {
            return (s.gyro, s.accel);
        }
        // Extra rotation R_st = Rot(u, φ) in the sensor frame, φ = soft_tissue · knee/90°,
        // about the segment-frame axis expressed in the sensor frame.
        let (u_seg, phi, phid) = soft_tissue_rotation(cfg, motion, k, t);
        let u = model.mounts[k].rotation.transpose() * u_seg;
        let rst = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(u), phi).into_inner();
        (
            rst.transpose() * s.gyro + u * phid,
            rst.transpose() * s.accel,
        )
    }

    /// The calibration protocol's recording (§6): table (3 s still), each sensor carried
    /// to the body along a smooth path with a random excursion (12 s), then standing (5 s)
    /// in the posture at the start of the trial.
    fn calibration_recording(
        rng: &mut StdRng,
        cfg: &SimConfig,
        model: &LegModel,
        start: &JointState,
        table: &Matrix3<f64>,
        errors: &mut [ErrorState; 3],
    ) -> Vec<ImuSample> {
        let (t_table, t_move, t_stand) = (3.0, 12.0, 5.0);
        let stand = JointState {
            qd: [0.0; N_JOINTS],
            qdd: [0.0; N_JOINTS],
            knee2d: [0.0; 2],
            knee2dd: [0.0; 2],
            ..*start
        };
        let finals = sensor_poses_of(model, &stand);
        let mut out = Vec::new();
        for k in 0..3 {
            let r_final = finals[k].0;
            let total = imupose_model::orientation::rotation_vector(&(table.transpose() * r_final));
            let exc_axis =
                Vector3::new(normal(rng, 1.0), normal(rng, 1.0), normal(rng, 1.0)).normalize();
            let exc = exc_axis * rng.random_range(0.3..1.0);
            let lift = Vector3::new(
                normal(rng, 0.3),
                normal(rng, 0.3),
                0.4 + rng.random_range(0.0..0.4),
            );
            let smooth = |x: f64| smoothstep7(x).0;
            let pose = |t: f64| -> (Matrix3<f64>, Vector3<f64>) {
                let x = ((t - t_table) / t_move).clamp(0.0, 1.0);
                let s = smooth(x);
                let bump = (std::f64::consts::PI * s).sin().powi(2);
                let r = table
                    * Rotation3::from_scaled_axis(total * s).into_inner()
                    * Rotation3::from_scaled_axis(exc * bump).into_inner();
                (r, lift * bump)
            };
            let times = sample_times(rng, cfg, t_table + t_move + t_stand);
            let mut last = 0.0;
            let h = 1e-4;
            for &t in &times {
                let (r, _) = pose(t);
                let (rp, pp) = pose(t + h);
                let (rm, pm) = pose(t - h);
                let (_, p0) = pose(t);
                let rdot = (rp - rm) / (2.0 * h);
                let w = r.transpose() * rdot;
                let gyro = Vector3::new(
                    w[(2, 1)] - w[(1, 2)],
                    w[(0, 2)] - w[(2, 0)],
                    w[(1, 0)] - w[(0, 1)],
                ) * 0.5;
                let acc_world = (pp - 2.0 * p0 + pm) / (h * h);
                let accel = r.transpose() * (acc_world + Vector3::new(0.0, 0.0, GRAVITY));
                let (g, a) = corrupt(
                    rng,
                    &cfg.errors,
                    &mut errors[k],
                    t - last,
                    90.0,
                    gyro,
                    accel,
                );
                last = t;
                out.push(ImuSample {
                    sensor: SensorId::ALL[k],
                    time_s: t,
                    gyro: g.into(),
                    accel: a.into(),
                    mag: None,
                });
            }
        }
        out.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        out
    }
}

/// Motion the leg model does not describe, for tests and diagnosis of the estimator's
/// out-of-model handling (docs/simulator.md, "Walking").
impl SimSession {
    /// Each sensor's mean gyro and accel over the session's first second (quiet standing).
    fn standing_means(&self) -> [([f64; 3], [f64; 3]); 3] {
        std::array::from_fn(|k| {
            let xs: Vec<_> = self
                .recording
                .iter()
                .filter(|s| s.sensor.index() == k && s.time_s < 1.0)
                .collect();
            let n = xs.len() as f64;
            let mut g = [0.0; 3];
            let mut a = [0.0; 3];
            for s in &xs {
                for i in 0..3 {
                    g[i] += s.gyro[i] / n;
                    a[i] += s.accel[i] / n;
                }
            }
            (g, a)
        })
    }

    /// `seconds` of samples from `t0` (s): the standing pose, still if `moving` is false,
    /// else the walk of [`SimSession::with_walk`] turning at up to `turn` rad/s.
    fn walk_segment(
        &self,
        means: &[([f64; 3], [f64; 3]); 3],
        t0: f64,
        seconds: f64,
        moving: bool,
        turn: f64,
    ) -> Vec<ImuSample> {
        let mut out = Vec::new();
        let mut rng = StdRng::seed_from_u64(self.config.seed ^ 0x7761_6c6b ^ t0.to_bits());
        let mut noise = || rng.random_range(-0.5..0.5);
        let n = (seconds * 100.0).round() as usize;
        for i in 0..n {
            for (k, &sensor) in SensorId::ALL.iter().enumerate() {
                let t = t0 + i as f64 * 0.01 + k as f64 * 0.003;
                let (g0, a0) = means[k];
                // world (= segment at the standing) axes in this sensor's frame
                let r = self.model.mounts[k].rotation.transpose();
                let (fwd, up) = (r * Vector3::x(), r * Vector3::z());
                let mut g = Vector3::from(g0);
                let mut a = Vector3::from(a0);
                if moving {
                    use std::f64::consts::PI;
                    let tau = t - t0;
                    let yaw_rate = turn * (PI * tau / seconds).sin();
                    // specific force in the world: gravity (as stood) plus the sway
                    let sway =
                        fwd * 3.0 * (2.0 * PI * tau).sin() + up * 2.0 * (4.0 * PI * tau).sin();
                    // the legs swing about their medio-lateral axes at 1 Hz (tibia ±17°,
                    // thigh ±23°), the pelvis does not: the sensor turns with its segment
                    let amp = [0.3, 0.4, 0.0][k];
                    let phi = amp * (2.0 * PI * tau).sin();
                    let dphi = amp * 2.0 * PI * (2.0 * PI * tau).cos();
                    let side = r * Vector3::y();
                    // The sensor turns as R_W←S(t) = Rz(ψ)·R_W←S(standing)·Rot(side, φ): its
                    // angular velocity is the turn seen through the swing plus the swing.
                    // (Until 2026-12-24 the turn was added unrotated, `up · ψ'`, a first-order
                    // composition whose integral left the swinging segments 14° off in
                    // heading after a 6-s walk, although the standing after it was the first.)
                    let swing_s =
                        Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(side), phi);
                    g += swing_s.inverse() * (up * yaw_rate) + side * dphi;
                    let swing = Rotation3::from_axis_angle(&Vector3::y_axis(), phi);
                    let world =
                        self.model.mounts[k].rotation * Vector3::from(a0) + r.transpose() * sway;
                    a = r * (swing.inverse() * world);
                }
                out.push(ImuSample {
                    sensor,
                    time_s: t,
                    gyro: [
                        g.x + 0.01 * noise(),
                        g.y + 0.01 * noise(),
                        g.z + 0.01 * noise(),
                    ],
                    accel: [
                        a.x + 0.04 * noise(),
                        a.y + 0.04 * noise(),
                        a.z + 0.04 * noise(),
                    ],
                    mag: None,
                });
            }
        }
        out
    }

    /// The session's recording, then `walk_s` seconds of a walk-like motion the leg model
    /// does not describe, then `stand_s` seconds of quiet standing in the session's first
    /// pose; returns the time-ordered samples and the walk's and the standing's start
    /// times (s). The walk: the body turning about the vertical (up to `turn` rad/s, a
    /// half-sine over the walk) and swaying (±3 m/s² forward at 1 Hz, ±2 m/s² vertically at
    /// 2 Hz, directions fixed in the body), the legs swinging about their medio-lateral
    /// axes at 1 Hz (tibia ±17°, thigh ±23°) with their sensors' gravity turning with them
    /// (the turn and the swing composed exactly in the gyro); 100 Hz per sensor, a
    /// little deterministic noise (±0.005 rad/s, ±0.02 m/s²). Quiet standing is taken from
    /// the session's first second.
    pub fn with_walk(&self, walk_s: f64, turn: f64, stand_s: f64) -> (Vec<ImuSample>, f64, f64) {
        let mut samples = self.recording.clone();
        samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        let t_walk = samples.last().map_or(0.0, |s| s.time_s + 0.01);
        let means = self.standing_means();
        samples.extend(self.walk_segment(&means, t_walk, walk_s, true, turn));
        let t_stand = t_walk + walk_s;
        samples.extend(self.walk_segment(&means, t_stand, stand_s, false, 0.0));
        samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        (samples, t_walk, t_stand)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_session_and_rates_are_about_90_hz() {
        let cfg = SimConfig {
            seed: 42,
            ..SimConfig::default()
        };
        let a = SimSession::generate(&cfg);
        let b = SimSession::generate(&cfg);
        assert_eq!(a.recording, b.recording);
        let n_tibia = a
            .recording
            .iter()
            .filter(|s| s.sensor == SensorId::Tibia)
            .count() as f64;
        let rate = n_tibia / a.motion.duration;
        assert!((80.0..100.0).contains(&rate), "rate {rate}");
        assert!(a.recording.windows(2).all(|w| w[0].time_s <= w[1].time_s));
    }

    #[test]
    fn motion_is_smooth_and_in_range() {
        let s = SimSession::generate(&SimConfig::default());
        let max_knee = s.truth.iter().map(|(_, a)| a[3]).fold(f64::MIN, f64::max);
        assert!((55.0 * DEG..100.0 * DEG).contains(&max_knee), "{max_knee}");
        // derivatives match finite differences (C¹ and C² checks)
        for i in 0..2000 {
            let t = i as f64 * 0.0123;
            let h = 1e-5;
            let (ap, vp, _) = s.motion.eval(t + h);
            let (am, vm, _) = s.motion.eval(t - h);
            let (_, v, acc) = s.motion.eval(t);
            for j in 0..N_JOINTS {
                assert!(((ap[j] - am[j]) / (2.0 * h) - v[j]).abs() < 1e-6);
                assert!(((vp[j] - vm[j]) / (2.0 * h) - acc[j]).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn oblique_knee_does_not_turn_the_pelvis() {
        let cfg = SimConfig {
            knee_axis_tilt: 0.14,
            knee_axis_turn: 0.09,
            ..SimConfig::default()
        };
        let s = SimSession::generate(&cfg);
        let ideal = SimSession::generate(&SimConfig::default());
        let mut worst: f64 = 0.0;
        for i in 0..400 {
            let t = i as f64 * 0.05;
            let h = |x: &SimSession| {
                imupose_model::kinematics::pelvis_heading(
                    &chain(&x.model, &x.joint_state_at(t)).pelvis,
                )
            };
            worst = worst.max((h(&s) - h(&ideal)).abs());
        }
        assert!(worst < 1e-6, "{worst}");
        // and the motion stays smooth: q7's rate matches its finite difference
        for i in 1..200 {
            let t = i as f64 * 0.1;
            let (a, b) = (s.joint_state_at(t - 1e-4), s.joint_state_at(t + 1e-4));
            let fd = (b.q[6] - a.q[6]) / 2e-4;
            assert!((fd - s.joint_state_at(t).qd[6]).abs() < 1e-4);
        }
    }

    /// Switching one joint's standing posture off zeroes that joint's posture and nothing
    /// else: the other angles, the motion's timing and the sampling stay as drawn.
    #[test]
    fn a_posture_switched_off_stands_at_zero_and_keeps_every_other_draw() {
        let base = SimConfig {
            standing_offset_sd: 2.0 * DEG,
            ..SimConfig::family(5003, Side::Left)
        };
        let mut cfg = base;
        cfg.knee.ir_offset = 0.0;
        cfg.standing_offset_on[0] = false;
        cfg.standing_offset_on[6] = false;
        let (a, b) = (SimSession::generate(&base), SimSession::generate(&cfg));
        assert_eq!(a.truth.len(), b.truth.len());
        // (a non-zero posture and offset were drawn for what is switched off)
        assert!(a.truth[0].1[0].abs() > 0.5 * DEG && a.truth[0].1[6].abs() > 0.5 * DEG);
        // (what stays of the hip's rotation is the coupling's at the standing's knee angle)
        assert!(b.truth[0].1[0].abs() < 1e-12 && b.truth[0].1[6].abs() < 0.3 * DEG);
        for ((ta, xa), (tb, xb)) in a.truth.iter().zip(&b.truth) {
            assert_eq!(ta, tb);
            for j in [1, 2, 4, 5] {
                assert!((xa[j] - xb[j]).abs() < 1e-9, "joint {j} at {ta} s");
            }
            // (the knee's contract flexion sees the coupling's offset through the
            // decomposition, a second-order term)
            assert!((xa[3] - xb[3]).abs() < 0.02 * DEG, "knee at {ta} s");
        }
        let times = |s: &SimSession| s.recording.iter().map(|r| r.time_s).collect::<Vec<_>>();
        assert_eq!(times(&a), times(&b));
    }

    /// A sensor's accelerometer bias switched off: that sensor's specific force moves by one
    /// constant vector of the size the family draws (20 mg per axis, the bias's walk kept),
    /// every other signal, sensor and sample time stays bit for bit.
    #[test]
    fn an_accelerometer_bias_switched_off_keeps_every_other_draw() {
        let base = SimConfig::family(5002, Side::Right);
        let mut cfg = base;
        cfg.accel_bias_on[1] = false;
        let (a, b) = (SimSession::generate(&base), SimSession::generate(&cfg));
        assert_eq!(a.recording.len(), b.recording.len());
        let mut offset: Option<Vector3<f64>> = None;
        for (ra, rb) in a.recording.iter().zip(&b.recording) {
            assert_eq!(
                (ra.sensor, ra.time_s, ra.gyro),
                (rb.sensor, rb.time_s, rb.gyro)
            );
            if ra.sensor != SensorId::Thigh {
                assert_eq!(ra.accel, rb.accel);
                continue;
            }
            let d = Vector3::from(ra.accel) - Vector3::from(rb.accel);
            let o = *offset.get_or_insert(d);
            assert!((d - o).norm() < 1e-9, "{d} against {o}");
        }
        let o = offset.expect("thigh samples");
        assert!(o.norm() > 0.05 && o.amax() < 5.0 * 20.0 * MG, "{o}");
    }

    /// An error source switched off by a zero spread (`imupose evaluate --errors-off`,
    /// `--noise none`, `--no-misplacement`, `--standing-offset-deg 0`) still takes its
    /// draws: the sample times, the other sources' signals and the motion stay as drawn.
    #[test]
    fn a_zero_spread_keeps_every_other_draw() {
        let base = SimConfig::family(5009, Side::Left);
        let times = |s: &SimSession| s.recording.iter().map(|r| r.time_s).collect::<Vec<_>>();
        let a = SimSession::generate(&base);
        // The gyro bias off: every accelerometer sample bit for bit, every gyro moved.
        let b = SimSession::generate(&SimConfig {
            errors: SensorErrors {
                gyro_bias_sd: 0.0,
                ..base.errors
            },
            ..base
        });
        assert!(
            times(&a) == times(&b),
            "the gyro bias off moved the sample times"
        );
        assert_eq!(a.table_rotation, b.table_rotation);
        for (ra, rb) in a.recording.iter().zip(&b.recording) {
            assert_eq!(ra.accel, rb.accel);
            assert_ne!(ra.gyro, rb.gyro);
        }
        // Ideal sensors and no misplacement or standing posture: the same sampling, the
        // same squats.
        let c = SimSession::generate(&SimConfig {
            errors: SensorErrors::IDEAL,
            misplacement: Misplacement::NONE,
            standing_offset_sd: 0.0,
            ..base
        });
        assert!(
            times(&a) == times(&c),
            "ideal sensors moved the sample times"
        );
        assert_eq!(a.table_rotation, c.table_rotation);
        let peak = |s: &SimSession| s.truth.iter().map(|(_, x)| x[3]).fold(f64::MIN, f64::max);
        assert!(
            (peak(&a) - peak(&c)).abs() < 2.0 * DEG,
            "{} {}",
            peak(&a),
            peak(&c)
        );
        assert_eq!(a.truth.len(), c.truth.len());
    }

    #[test]
    fn ideal_standing_accelerometer_reads_gravity() {
        let cfg = SimConfig {
            errors: SensorErrors::IDEAL,
            ..SimConfig::default()
        };
        let s = SimSession::generate(&cfg);
        let first = s.recording.iter().find(|r| r.time_s > 0.5).unwrap();
        let n = Vector3::from(first.accel).norm();
        assert!((n - GRAVITY).abs() < 0.05, "{n}");
        let g = Vector3::from(first.gyro).norm();
        assert!(g < 0.05, "{g}");
    }
}

#[cfg(test)]
mod sway_tests {
    use super::*;

    #[test]
    fn postural_sway_moves_only_the_swaying_angles_by_its_rms() {
        // (a long session: the RMS of three sinusoids of random frequency settles)
        let with = SimConfig {
            postural_sway: 0.3 * DEG,
            squats: 40,
            ..SimConfig::family(5000, Side::Right)
        };
        let without = SimConfig {
            postural_sway: 0.0,
            ..with
        };
        let (a, b) = (SimSession::generate(&with), SimSession::generate(&without));
        assert_eq!(
            a.model, b.model,
            "the other draws do not depend on the sway"
        );
        assert_eq!(a.truth.len(), b.truth.len());
        let mut sum2 = [0.0; N_JOINTS];
        for ((_, x), (_, y)) in a.truth.iter().zip(&b.truth) {
            for i in 0..N_JOINTS {
                sum2[i] += (x[i] - y[i]).powi(2);
            }
        }
        let rms = sum2.map(|s| (s / a.truth.len() as f64).sqrt() / DEG);
        for i in [0, 3] {
            assert_eq!(rms[i], 0.0, "angle {i} does not sway");
        }
        // (hip rotation only through the hip's share of the knee's rotation, which follows
        // the swaying joints' frames)
        assert!(rms[6] < 0.01, "hip IR {}°", rms[6]);
        // ankle flexion 0.3° RMS, adduction and hip flexion half, hip adduction 0.3×
        // (within 35 %)
        for (i, share) in [(2, 1.0), (1, 0.5), (4, 0.5), (5, 0.3)] {
            let want = 0.3 * share;
            assert!(
                (rms[i] - want).abs() < 0.35 * want,
                "angle {i}: {:.3}° RMS, want {want:.3}°",
                rms[i]
            );
        }
    }
}
