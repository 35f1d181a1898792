//! Real-body effects on top of the family (docs/simulator.md, "The realistic family"):
//! soft-tissue artefact (STA) as a linear map of hip and knee flexion, in rotation and in
//! translation, with a random term; tremor; impact vibration; a hip-centre error. Sizes
//! from ../shared/docs/real-sensor-effects.md (its reference numbers in brackets, [n]).
//!
//! The signals stay exact: every effect moves the sensor's world pose, and gyro and
//! accelerometer are central finite differences (h = 1e-4 s) of that pose
//! ([`signals_of_pose`]), so they carry the artefact's own motion.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rand::{RngExt, SeedableRng, rngs::StdRng};

use super::{AngleSource, DEG, SimConfig, joint_state, normal, soft_tissue_axis};
use imupose_model::kinematics::{GRAVITY, JointState, LegModel, N_JOINTS, Side, chain};

/// Real-body effects, all zero in [`Realism::NONE`] (every session but
/// [`SimConfig::realistic`]'s). Per sensor arrays are tibia, thigh, back; vectors are in the
/// segment frame (x anterior, y left, z up) as on a right leg (a left leg's are mirrored).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Realism {
    /// STA rotation of each sensor against its bone, a linear map of [hip flexion, knee
    /// flexion] (contract angles): rotation vector (rad) per rad of each. Thigh clusters
    /// turn 5–10° peak (3.8–9.1° RMS for IMUs) mostly about the medio-lateral axis, highly
    /// correlated with knee flexion; a model linear in hip and knee angles fits them
    /// (Leardini 2005 \[1\]; Barré 2017 \[3\]; Bonci 2014 \[4\]; Kamstra 2022 \[8\]); the shank's
    /// about half, the sacrum's small. On top of the family's `soft_tissue`.
    pub sta_rotation: [[[f64; 3]; 2]; 3],
    /// STA translation of each sensor (m) per rad of [hip flexion, knee flexion]: thigh
    /// 10–30 mm at full flexion, mostly proximo-distal (18.5 mm in single-leg flexion,
    /// Lahkar 2021 \[7\]; up to 27–31 mm, Andersen 2012 \[2\], Stagni 2005 \[12\]); shank about
    /// half (8 mm \[7\]); the sacrum slides with hip flexion on 2 cm of tissue (Mantovani 2016
    /// \[28\]; size unverified, 10–20 mm here).
    pub sta_translation: [[[f64; 3]; 2]; 3],
    /// Random STA term per subject and mounting, RMS rotation (rad, per axis) at full
    /// flexion (hip + knee = 180°), in proportion to flexion, 0.2–2 Hz ("a small random
    /// term", real-sensor-effects.md §1).
    pub sta_random_rotation: [f64; 3],
    /// The same for translation, m RMS per axis at full flexion.
    pub sta_random_translation: [f64; 3],
    /// Tremor and strap compliance all the time: RMS rotation per axis, rad, in
    /// `tremor_band_hz` (what the real standing's gyro innovations show above the sensor
    /// noise, docs/simulator.md).
    pub tremor_rotation: [f64; 3],
    /// Tremor translation, m RMS per axis.
    pub tremor_translation: [f64; 3],
    /// Band of the tremor, Hz.
    pub tremor_band_hz: (f64, f64),
    /// Soft-tissue wobble while moving: RMS rotation per axis (rad) per rad/s of joint
    /// speed (the norm of the ankle, knee and hip flexion rates), in `wobble_band_hz`: the
    /// soft-tissue compartments ring with muscle activity and the segments' accelerations,
    /// at frequencies that rise with muscle force (Wakeling & Nigg 2001 \[13\]; Wakeling
    /// 2002, 2003 \[14, 15\]). What makes the real exercise's innovations 10–25× the
    /// family's (docs/simulator.md, "Innovations matched to real data").
    pub wobble_rotation: [f64; 3],
    /// Its translation, m RMS per axis per rad/s of joint speed.
    pub wobble_translation: [f64; 3],
    /// Band of the wobble, Hz.
    pub wobble_band_hz: (f64, f64),
    /// Impact vibration: peak displacement of the soft tissue under each sensor after a
    /// unit impact (m; 0.5–2 mm, unverified in \[13–16\]), mostly normal to the skin, with a
    /// rocking rotation of displacement / 0.1 m.
    pub impact_amplitude: [f64; 3],
    /// Its frequency per sensor, Hz (10–50 Hz: Wakeling & Nigg 2001 \[13\]; heel-strike
    /// spectrum 25–35 Hz, foot–ankle resonance 15–25 Hz \[16b\]).
    pub impact_frequency_hz: [f64; 3],
    /// Its e-folding time, s (the burst lasts 3× this: 0.1–0.2 s, unverified).
    pub impact_decay_s: f64,
    /// Hip-centre error: where the true hip centre is against the stated model's, m, in
    /// the thigh frame (12.3 ± 5.9 mm Harrington, 25.0 ± 6.7 mm Davis, Mantovani 2016
    /// \[28\]; 13–22 mm, Hicks & Richards 2005 \[29\]). It moves the thigh's length and
    /// lateral offset and the back sensor's position from the hip in
    /// [`crate::SimSession::body`], not in the model the session states.
    pub hip_centre_error: [f64; 3],
}

impl Realism {
    /// None of it: the family and the default config.
    pub const NONE: Realism = Realism {
        sta_rotation: [[[0.0; 3]; 2]; 3],
        sta_translation: [[[0.0; 3]; 2]; 3],
        sta_random_rotation: [0.0; 3],
        sta_random_translation: [0.0; 3],
        tremor_rotation: [0.0; 3],
        tremor_translation: [0.0; 3],
        tremor_band_hz: (0.0, 0.0),
        wobble_rotation: [0.0; 3],
        wobble_translation: [0.0; 3],
        wobble_band_hz: (0.0, 0.0),
        impact_amplitude: [0.0; 3],
        impact_frequency_hz: [0.0; 3],
        impact_decay_s: 0.0,
        hip_centre_error: [0.0; 3],
    };

    /// Whether anything is switched on.
    pub fn is_active(&self) -> bool {
        *self != Realism::NONE
    }
}

impl Default for Realism {
    fn default() -> Self {
        Realism::NONE
    }
}

/// A unit vector near `main` (segment frame), with N(0, `spread`) of each other axis.
fn near(rng: &mut StdRng, main: Vector3<f64>, spread: f64) -> Vector3<f64> {
    let v = main
        + Vector3::new(
            normal(rng, spread),
            normal(rng, spread),
            normal(rng, spread),
        );
    v.normalize()
}

impl SimConfig {
    /// A subject of the realistic family: [`SimConfig::family`]`(seed, side)` (every draw
    /// the same) plus [`Realism`] drawn from its own stream, with the sizes of
    /// ../shared/docs/real-sensor-effects.md (docs/simulator.md, "The realistic family"):
    /// - STA rotation at 90°: thigh U(2°, 5°) per 90° of knee and U(1°, 3°) per 90° of hip
    ///   flexion, about axes near the medio-lateral (on top of the family's 2–6°: 4–14° at
    ///   full flexion \[1, 3, 8\]); shank half the knee's; sacrum U(1°, 3°) per 90° of hip;
    /// - STA translation: thigh U(8, 20) mm per 90° of knee and U(2, 10) mm per 90° of hip,
    ///   mostly proximo-distal \[2, 7\]; shank U(4, 10) mm per 90° of knee; sacrum U(10, 20)
    ///   mm per 90° of hip flexion, sliding along the back \[28\];
    /// - a random STA term U(0.3°, 1°) and U(1, 3) mm RMS at full flexion, 0.2–2 Hz;
    /// - tremor and strap compliance 3–12 Hz (thigh and back 0.11–0.22 mrad and 12–32 µm RMS
    ///   per axis, shank less), sized to the real trial's standing innovations;
    /// - soft-tissue wobble 3–8 Hz in proportion to joint speed (thigh 0.6–1.3 mrad and
    ///   0.12–0.32 mm RMS per rad/s), sized to the real exercise's innovation means \[13–15\];
    /// - impact vibration U(0.5, 2) mm, thigh and back U(10, 25) Hz, shank U(15, 50) Hz,
    ///   e-folding U(0.03, 0.06) s \[13–16\];
    /// - a hip-centre error of U(12, 25) mm in a random direction \[28, 29\].
    pub fn realistic(seed: u64, side: Side) -> SimConfig {
        let base = SimConfig::family(seed, side);
        let mut rng = StdRng::seed_from_u64(seed ^ 0x7265_616c_6973_6d31);
        let u = |rng: &mut StdRng, lo: f64, hi: f64| rng.random_range(lo..hi);
        let per90 = |x: f64| x / (90.0 * DEG);
        let y = Vector3::y();
        let z = Vector3::z();
        let mut r = Realism::NONE;
        // rotation: thigh knee and hip terms, shank half the thigh's knee term, sacrum hip
        let thigh_knee = near(&mut rng, y, 0.5) * per90(u(&mut rng, 2.0, 5.0) * DEG);
        let thigh_hip = near(&mut rng, y, 0.5) * per90(u(&mut rng, 1.0, 3.0) * DEG);
        let shank_knee = near(&mut rng, y, 0.7) * 0.5 * thigh_knee.norm();
        let back_hip = near(&mut rng, y, 0.5) * per90(u(&mut rng, 1.0, 3.0) * DEG);
        r.sta_rotation[1] = [thigh_hip.into(), thigh_knee.into()];
        r.sta_rotation[0] = [[0.0; 3], shank_knee.into()];
        r.sta_rotation[2] = [back_hip.into(), [0.0; 3]];
        // translation, mostly proximo-distal (z; the sign of the slide drawn)
        let sign = |rng: &mut StdRng| if rng.random::<bool>() { 1.0 } else { -1.0 };
        let slide = |rng: &mut StdRng, lo: f64, hi: f64| {
            let dir = z * sign(rng);
            near(rng, dir, 0.3) * per90(u(rng, lo, hi))
        };
        let tk = slide(&mut rng, 8e-3, 20e-3);
        let th = slide(&mut rng, 2e-3, 10e-3);
        let sk = slide(&mut rng, 4e-3, 10e-3);
        let bh = slide(&mut rng, 10e-3, 20e-3);
        r.sta_translation[1] = [th.into(), tk.into()];
        r.sta_translation[0] = [[0.0; 3], sk.into()];
        r.sta_translation[2] = [bh.into(), [0.0; 3]];
        let rr = u(&mut rng, 0.3, 1.0) * DEG;
        r.sta_random_rotation = [0.5 * rr, rr, 0.5 * rr];
        let rt = u(&mut rng, 1e-3, 3e-3);
        r.sta_random_translation = [0.5 * rt, rt, rt];
        r.tremor_rotation = [
            u(&mut rng, 0.07, 0.14) * 1e-3,
            u(&mut rng, 0.11, 0.22) * 1e-3,
            u(&mut rng, 0.11, 0.22) * 1e-3,
        ];
        r.tremor_translation = [
            u(&mut rng, 0.004, 0.012) * 1e-3,
            u(&mut rng, 0.012, 0.024) * 1e-3,
            u(&mut rng, 0.016, 0.032) * 1e-3,
        ];
        r.tremor_band_hz = (3.0, 12.0);
        r.impact_amplitude = std::array::from_fn(|_| u(&mut rng, 0.5e-3, 2e-3));
        r.impact_frequency_hz = [
            u(&mut rng, 15.0, 50.0),
            u(&mut rng, 10.0, 25.0),
            u(&mut rng, 10.0, 25.0),
        ];
        r.impact_decay_s = u(&mut rng, 0.03, 0.06);
        let dir = near(&mut rng, Vector3::zeros(), 1.0);
        r.hip_centre_error = (dir * u(&mut rng, 12e-3, 25e-3)).into();
        let w = u(&mut rng, WOBBLE_ROT.0, WOBBLE_ROT.1);
        r.wobble_rotation = [0.6 * w, w, 0.8 * w];
        let w = u(&mut rng, WOBBLE_TR.0, WOBBLE_TR.1);
        r.wobble_translation = [0.5 * w, w, 0.8 * w];
        r.wobble_band_hz = (3.0, 8.0);
        SimConfig { realism: r, ..base }
    }
}

/// The wobble's rotation per rad/s of joint speed, rad (thigh; shank 0.6×, back 0.8×).
const WOBBLE_ROT: (f64, f64) = (0.6e-3, 1.3e-3);
/// The wobble's translation per rad/s of joint speed, m (thigh; shank 0.5×, back 0.8×).
const WOBBLE_TR: (f64, f64) = (0.12e-3, 0.32e-3);

/// A rigid pose: `R_W←frame` and the frame's origin, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Orientation.
    pub r: Matrix3<f64>,
    /// Position, m.
    pub p: Vector3<f64>,
}

impl Pose {
    /// The world frame itself (the fixed foot of the squat sessions).
    pub const IDENTITY: Pose = Pose {
        r: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        p: Vector3::new(0.0, 0.0, 0.0),
    };

    /// `self ∘ other` (other expressed in this frame).
    pub fn then(&self, r: &Matrix3<f64>, p: &Vector3<f64>) -> (Matrix3<f64>, Vector3<f64>) {
        (self.r * r, self.p + self.r * p)
    }
}

/// The body the signals come from: `model` with the hip centre moved by
/// [`Realism::hip_centre_error`] (thigh frame): the thigh's hip vector takes it, and the
/// back sensor, fixed on the pelvis, sits that much closer to the new centre.
pub fn body_of(model: &LegModel, r: &Realism) -> LegModel {
    let e = Vector3::from(r.hip_centre_error);
    if e == Vector3::zeros() {
        return *model;
    }
    let e = mirror(e, model.side);
    let mut b = *model;
    b.hip_offset[0] += e.x;
    b.hip_offset[1] += e.y;
    b.thigh_length += e.z;
    b.mounts[2].position -= e;
    b
}

/// A right-leg vector mirrored for the left leg (a displacement: y negates).
fn mirror(v: Vector3<f64>, side: Side) -> Vector3<f64> {
    match side {
        Side::Right => v,
        Side::Left => Vector3::new(v.x, -v.y, v.z),
    }
}

/// A right-leg rotation vector mirrored for the left leg (a pseudovector: x and z negate).
fn mirror_rot(v: Vector3<f64>, side: Side) -> Vector3<f64> {
    match side {
        Side::Right => v,
        Side::Left => Vector3::new(-v.x, v.y, -v.z),
    }
}

/// An impact that sets the soft tissue ringing: time (s) and a weight per sensor (1 = a
/// landing).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Impact {
    /// When, s.
    pub t: f64,
    /// Per sensor (tibia, thigh, back), multiplying [`Realism::impact_amplitude`].
    pub weight: [f64; 3],
}

type Waves = Vec<[(f64, f64, f64); 3]>;

/// A realisation of [`Realism`] for one session: the random terms' sinusoids and the
/// impacts.
#[derive(Clone, Debug)]
pub struct Realizer {
    r: Realism,
    side: Side,
    soft_tissue: [f64; 3],
    /// per sensor: (rotation, translation) of the tremor, sinusoids per axis
    tremor: [(Waves, Waves); 3],
    /// per sensor: (rotation, translation) of the random STA term
    random: [(Waves, Waves); 3],
    /// per sensor: (rotation, translation) of the wobble
    wobble: [(Waves, Waves); 3],
    /// per sensor: the impact's displacement direction (segment frame) and rocking axis
    impact_dirs: [(Vector3<f64>, Vector3<f64>); 3],
    impacts: Vec<Impact>,
    /// Slips and re-straps of a plan session (none elsewhere), in time order.
    pub(crate) mount_changes: Vec<crate::mount::MountChange>,
}

fn waves(rng: &mut StdRng, rms: f64, band: (f64, f64), n: usize) -> Waves {
    // n sinusoids of amplitude A have RMS A·√(n/2)
    let amp = if n > 0 {
        rms / (n as f64 / 2.0).sqrt()
    } else {
        0.0
    };
    (0..n)
        .map(|_| {
            std::array::from_fn(|_| {
                let f = if band.1 > band.0 {
                    rng.random_range(band.0..band.1)
                } else {
                    band.0
                };
                (
                    amp,
                    std::f64::consts::TAU * f,
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
        })
        .collect()
}

fn eval_waves(w: &Waves, t: f64) -> Vector3<f64> {
    let mut v = Vector3::zeros();
    for axes in w {
        for (i, &(a, om, ph)) in axes.iter().enumerate() {
            v[i] += a * (om * t + ph).sin();
        }
    }
    v
}

impl Realizer {
    /// The session's realisation (own random stream from the seed) with its impacts.
    pub fn new(cfg: &SimConfig, impacts: Vec<Impact>) -> Realizer {
        let r = cfg.realism;
        let mut rng = StdRng::seed_from_u64(cfg.seed ^ 0x7265_616c_7761_7665);
        let n = if r.is_active() { 5 } else { 0 };
        let tremor = std::array::from_fn(|k| {
            (
                waves(&mut rng, r.tremor_rotation[k], r.tremor_band_hz, n),
                waves(&mut rng, r.tremor_translation[k], r.tremor_band_hz, n),
            )
        });
        let random = std::array::from_fn(|k| {
            (
                waves(&mut rng, r.sta_random_rotation[k], (0.2, 2.0), n),
                waves(&mut rng, r.sta_random_translation[k], (0.2, 2.0), n),
            )
        });
        let wobble = std::array::from_fn(|k| {
            (
                waves(&mut rng, r.wobble_rotation[k], r.wobble_band_hz, n),
                waves(&mut rng, r.wobble_translation[k], r.wobble_band_hz, n),
            )
        });
        let impact_dirs = std::array::from_fn(|_| {
            let d = near(&mut rng, Vector3::x(), 0.4);
            let a = near(&mut rng, Vector3::y(), 0.4);
            (d, a)
        });
        Realizer {
            r,
            side: cfg.side,
            soft_tissue: cfg.soft_tissue,
            tremor,
            random,
            wobble,
            impact_dirs,
            impacts: if r.is_active() { impacts } else { Vec::new() },
            mount_changes: Vec::new(),
        }
    }

    /// The turn of sensor `k`'s mount on its segment at `t` from the slips and re-straps
    /// begun by then (segment frame, applied after the mount: `R · R_seg←S`), with the
    /// turn about the long axis (rad) its position has taken; `None` before the first. A
    /// slip adds its rotation; a re-strap goes from the turn before it to its own (from the
    /// first mount).
    pub(crate) fn mount_change(&self, k: usize, t: f64) -> Option<(Matrix3<f64>, f64)> {
        use crate::mount::MountChangeKind;
        let mut out: Option<(Matrix3<f64>, f64)> = None;
        for c in &self.mount_changes {
            if c.sensor.index() != k || t <= c.t0 {
                continue;
            }
            let (e, _, _) = crate::smoothstep7((t - c.t0) / (c.t1 - c.t0));
            let v = Vector3::from(c.rotation);
            let (acc, z) = out.unwrap_or((Matrix3::identity(), 0.0));
            out = Some(match c.kind {
                MountChangeKind::Slip => (
                    Rotation3::from_scaled_axis(v * e).into_inner() * acc,
                    z + v.z * e,
                ),
                MountChangeKind::Restrap => {
                    let to = Rotation3::from_scaled_axis(v).into_inner();
                    let step = imupose_model::orientation::rotation_vector(&(to * acc.transpose()));
                    (
                        Rotation3::from_scaled_axis(step * e).into_inner() * acc,
                        z + (v.z - z) * e,
                    )
                }
            });
        }
        out
    }

    /// Whether the realism is switched on.
    pub fn active(&self) -> bool {
        self.r.is_active()
    }

    /// The sensor's offset against its bone at `t`: rotation vector (rad) and translation
    /// (m), segment frame, from the realism alone (not the family's `soft_tissue`).
    pub fn offset(
        &self,
        k: usize,
        t: f64,
        hip: f64,
        knee: f64,
        speed: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        if !self.active() {
            return (Vector3::zeros(), Vector3::zeros());
        }
        let r = &self.r;
        let lin = |m: &[[f64; 3]; 2]| Vector3::from(m[0]) * hip + Vector3::from(m[1]) * knee;
        let mut rot = lin(&r.sta_rotation[k]);
        let mut tr = lin(&r.sta_translation[k]);
        let flex = ((hip.abs() + knee.abs()) / std::f64::consts::PI).min(1.5);
        rot += eval_waves(&self.random[k].0, t) * flex;
        tr += eval_waves(&self.random[k].1, t) * flex;
        rot += eval_waves(&self.wobble[k].0, t) * speed;
        tr += eval_waves(&self.wobble[k].1, t) * speed;
        rot += eval_waves(&self.tremor[k].0, t);
        tr += eval_waves(&self.tremor[k].1, t);
        let (dir, axis) = self.impact_dirs[k];
        let (f, tau) = (r.impact_frequency_hz[k], r.impact_decay_s);
        for imp in &self.impacts {
            let dt = t - imp.t;
            if dt <= 0.0 || dt > 8.0 * tau {
                continue;
            }
            let x = imp.weight[k]
                * r.impact_amplitude[k]
                * (-dt / tau).exp()
                * (std::f64::consts::TAU * f * dt).sin();
            tr += dir * x;
            rot += axis * (x / 0.1);
        }
        (mirror_rot(rot, self.side), mirror(tr, self.side))
    }

    /// World pose (`R_W←S`, position) of sensor `k` at `t`: the chain of `body` at the
    /// motion's joint state, placed on `root`, with the family's soft-tissue rotation and
    /// this realism's offsets.
    pub fn sensor_pose<M: AngleSource>(
        &self,
        cfg: &SimConfig,
        body: &LegModel,
        motion: &M,
        root: &Pose,
        k: usize,
        t: f64,
    ) -> (Matrix3<f64>, Vector3<f64>) {
        let js = statics(&joint_state(body, &cfg.knee, motion, t));
        let (a, v, _) = motion.angles(t);
        // joint speed, smoothed at 0 (C² in time)
        let eps = 0.05;
        let speed = (v[2] * v[2] + v[3] * v[3] + v[4] * v[4] + eps * eps).sqrt() - eps;
        self.pose_at(body, &js, [a[4], a[3], speed], root, k, t)
    }

    /// [`Realizer::sensor_pose`] for a given joint state, contract hip and knee flexion
    /// (rad) and joint speed (rad/s).
    pub fn pose_at(
        &self,
        body: &LegModel,
        js: &JointState,
        [hip, knee, speed]: [f64; 3],
        root: &Pose,
        k: usize,
        t: f64,
    ) -> (Matrix3<f64>, Vector3<f64>) {
        let c = chain(body, js);
        let seg = [c.shank, c.thigh, c.pelvis][k];
        let mount = &body.mounts[k];
        let mut r_seg = seg.rotation;
        if self.soft_tissue[k] != 0.0 {
            let phi = self.soft_tissue[k] / (90.0 * DEG) * knee;
            let u = Unit::new_normalize(soft_tissue_axis(k, self.side));
            r_seg *= Rotation3::from_axis_angle(&u, phi).into_inner();
        }
        let (rot, tr) = self.offset(k, t, hip, knee, speed);
        let (m_rot, m_pos) = match self.mount_change(k, t) {
            None => (mount.rotation, mount.position),
            // a slip or re-strap: the sensor turned on the segment; round a limb its place
            // turns about the long axis with it
            Some((r, z)) => (
                r * mount.rotation,
                if k < 2 {
                    Rotation3::from_axis_angle(&Vector3::z_axis(), z) * mount.position
                } else {
                    mount.position
                },
            ),
        };
        let r_local = r_seg * Rotation3::from_scaled_axis(rot).into_inner() * m_rot;
        let p_local = seg.position + seg.rotation * (m_pos + tr);
        root.then(&r_local, &p_local)
    }
}

/// A joint state's angles with rates and accelerations zeroed (poses need no more).
pub fn statics(js: &JointState) -> JointState {
    JointState {
        qd: [0.0; N_JOINTS],
        qdd: [0.0; N_JOINTS],
        knee2d: [0.0; 2],
        knee2dd: [0.0; 2],
        ..*js
    }
}

/// Step of the central differences of [`signals_of_pose`], s.
pub const FD_STEP: f64 = 1e-4;

/// Gyro (rad/s) and specific force (m/s²), sensor frame, of a sensor whose world pose is
/// `pose(t)`: central differences with h = 1e-4 s, as the calibration recording makes them.
pub fn signals_of_pose(
    pose: impl Fn(f64) -> (Matrix3<f64>, Vector3<f64>),
    t: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let h = FD_STEP;
    let (r, p0) = pose(t);
    let (rp, pp) = pose(t + h);
    let (rm, pm) = pose(t - h);
    let w = r.transpose() * ((rp - rm) / (2.0 * h));
    let gyro = Vector3::new(
        w[(2, 1)] - w[(1, 2)],
        w[(0, 2)] - w[(2, 0)],
        w[(1, 0)] - w[(0, 1)],
    ) * 0.5;
    let acc_world = (pp - 2.0 * p0 + pm) / (h * h);
    let accel = r.transpose() * (acc_world + Vector3::new(0.0, 0.0, GRAVITY));
    (gyro, accel)
}
