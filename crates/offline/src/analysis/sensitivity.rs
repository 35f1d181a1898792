//! One-at-a-time sensitivity of the joint-angle errors to the 24 model parameters of
//! \[K\] (algorithm.md §7, eq. 1), and its tables and picture.
//!
//! Each parameter is perturbed by ±5 % of its value in `session-true.toml`; parameters whose
//! nominal value is zero (offsets and sensor orientation offsets) by an absolute ±5 mm or
//! ±4.5°, with `Pm_ref` = 0.1 m or 90° in the denominator, so every perturbation is a
//! relative change of exactly ±0.05 and `S = 100 · |ΔErr/Err1| / 0.05` (%). How each
//! parameter moves the [`LegModel`] is in [`perturb`] and docs/sensitivity.md.

use std::fmt::Write as _;

use anyhow::{Result, bail};
use imupose_model::anthropometrics::offset_rotation;
use imupose_model::anthropometrics::{BodyMeasures, back_sensor_position};
use imupose_model::filters::Tuning;
use imupose_model::kinematics::LegModel;
use imupose_pipeline::types::ANGLE_NAMES;
use nalgebra::Vector3;
use rayon::prelude::*;

use super::data::{SessionData, rms};
use imupose_pipeline::RecipeOptions;

/// Number of parameters.
pub const N_PARAMS: usize = 24;

/// Parameter names, in the order of \[K\] Tables 2–3 (rows of `sensitivity.csv`).
pub const PARAMETERS: [&str; N_PARAMS] = [
    "tibia_sensor_to_knee",
    "calf_circumference",
    "tibia_sensor_z",
    "tibia_length",
    "knee_offset_y",
    "knee_offset_z",
    "thigh_sensor_to_knee",
    "thigh_circumference",
    "thigh_sensor_z",
    "thigh_length",
    "hip_offset_y",
    "hip_offset_z",
    "pelvic_width",
    "pelvic_depth",
    "leg_length",
    "tibia_roll",
    "tibia_pitch",
    "tibia_yaw",
    "thigh_roll",
    "thigh_pitch",
    "thigh_yaw",
    "back_roll",
    "back_pitch",
    "back_yaw",
];

/// The paper's row labels, same order.
pub const PAPER_LABELS: [&str; N_PARAMS] = [
    "L_Tib2Knee",
    "C_Tib",
    "Z_rS3",
    "L_tibia",
    "Y_r3",
    "Z_r3",
    "L_Thi2Knee",
    "C_Thi",
    "Z_rS4",
    "L_thigh",
    "Y_r4",
    "Z_r4",
    "PW",
    "PD",
    "LL",
    "Roll-tib",
    "Pitch-tib",
    "Yaw-tib",
    "Roll-thi",
    "Pitch-thi",
    "Yaw-thi",
    "Roll-bac",
    "Pitch-bac",
    "Yaw-bac",
];

/// \[K\] Tables 2 and 3, %, contract angle order (ankle IR, Abd/Add, Flex, knee, hip Flex,
/// Abd/Add, IR), for the side-by-side comparison.
pub const PAPER: [[f64; 7]; N_PARAMS] = [
    [3.4, 15.1, 5.8, 3.1, 2.7, 12.9, 30.8],
    [2.9, 2.5, 2.8, 2.3, 0.8, 13.4, 21.2],
    [6.1, 10.0, 1.1, 1.0, 1.8, 7.8, 10.6],
    [10.7, 43.6, 16.3, 9.5, 2.3, 22.8, 37.9],
    [0.0, 0.0, 0.0, 1.4, 0.6, 3.8, 9.0],
    [0.0, 0.0, 0.0, 0.1, 0.7, 2.7, 3.7],
    [0.0, 0.0, 0.0, 8.5, 4.2, 18.1, 50.6],
    [0.0, 0.0, 0.0, 4.4, 4.1, 4.2, 8.3],
    [0.0, 0.0, 0.0, 0.1, 0.2, 2.9, 2.5],
    [0.0, 0.0, 0.0, 0.0, 12.3, 14.1, 28.7],
    [0.0, 0.0, 0.0, 0.0, 0.3, 0.9, 2.0],
    [0.0, 0.0, 0.0, 0.0, 0.2, 1.1, 2.2],
    [0.0, 0.0, 0.0, 0.0, 1.5, 5.6, 20.6],
    [0.0, 0.0, 0.0, 0.0, 3.5, 18.1, 30.4],
    [0.0, 0.0, 0.0, 0.0, 1.1, 5.4, 4.9],
    [47.7, 309.5, 28.5, 38.9, 7.7, 167.5, 55.8],
    [24.6, 107.8, 2.2, 3.7, 1.2, 44.8, 12.3],
    [4.0, 1.3, 113.5, 51.4, 1.2, 3.1, 3.3],
    [0.0, 0.0, 0.0, 8.3, 7.6, 7.9, 13.5],
    [0.0, 0.0, 0.0, 1.6, 0.8, 0.2, 1.0],
    [0.0, 0.0, 0.0, 67.5, 89.4, 2.5, 7.6],
    [0.0, 0.0, 0.0, 0.0, 92.5, 33.4, 26.6],
    [0.0, 0.0, 0.0, 0.0, 6.3, 36.5, 4.7],
    [0.0, 0.0, 0.0, 0.0, 1.8, 23.4, 5.5],
];

/// Relative size of every perturbation: ±5 % (or δ/Pm_ref for nominal-zero parameters).
pub const STEP: f64 = 0.05;
/// Absolute offset step for nominal-zero offsets, m (5 % of Pm_ref = 0.1 m).
pub const OFFSET_STEP_M: f64 = 0.005;
/// Absolute angle step for orientation offsets, rad (5 % of Pm_ref = 90°).
pub const ANGLE_STEP_RAD: f64 = 4.5 * std::f64::consts::PI / 180.0;

/// How a parameter is perturbed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepKind {
    /// ±5 % of a nonzero nominal value.
    Relative,
    /// Nominal zero: ±5 mm, Pm_ref = 0.1 m.
    Offset,
    /// Nominal zero: ±4.5°, Pm_ref = 90°.
    Angle,
}

/// The kind of step of parameter `p` (index into [`PARAMETERS`]).
pub fn step_kind(p: usize) -> StepKind {
    match p {
        2 | 4 | 5 | 8 | 10 | 11 => StepKind::Offset,
        15.. => StepKind::Angle,
        _ => StepKind::Relative,
    }
}

/// Unit vector of a sensor's radial direction in the transverse (x, y) plane of its
/// segment, from its position, falling back to `fallback` at the axis.
fn radial(p: &Vector3<f64>, fallback: Vector3<f64>) -> Vector3<f64> {
    let v = Vector3::new(p.x, p.y, 0.0);
    if v.norm() > 1e-6 {
        v.normalize()
    } else {
        fallback
    }
}

/// The model with parameter `p` perturbed in direction `sign` (+1 or −1), starting from
/// `model` (the session's true model) and its body `measures`:
///
/// - lengths and circumferences: ±5 % of the measure; `tibia_sensor_to_knee` moves the tibia
///   sensor along the shank (`z = L_tibia − L_Tib2knee`), `tibia_length` moves the knee and,
///   because the sensor is placed from the knee, the tibia sensor with it; `thigh_length`
///   moves only the hip (the thigh sensor is measured from the knee, the back sensor from
///   the hip); circumferences move the sensor radially by `ΔC/2π`;
/// - `*_sensor_z`: the sensor's medio-lateral (y) position ±5 mm;
/// - `knee_offset_y/z`, `hip_offset_y/z` (\[K\]'s Y_r, Z_r in the DH link frame, y = −A,
///   z = +L): the knee (hip) centre ∓5 mm anterior or ±5 mm left;
/// - PW, PD, LL: ±5 %, the back sensor moved by the change of the Harrington position
///   `back_sensor_position(m′) − back_sensor_position(m)`;
/// - roll, pitch, yaw: `offset_rotation` of the true rotation by ±4.5° (roll about the
///   segment's long axis z, pitch about x, yaw about the medio-lateral y).
pub fn perturb(model: &LegModel, measures: &BodyMeasures, p: usize, sign: f64) -> LegModel {
    let mut m = *model;
    let rel = sign * STEP;
    let off = sign * OFFSET_STEP_M;
    let ang = sign * ANGLE_STEP_RAD;
    let c = std::f64::consts::FRAC_1_SQRT_2;
    let med = model.side.medial_sign();
    let back = |mm: BodyMeasures, m: &mut LegModel| {
        m.mounts[2].position +=
            back_sensor_position(&mm, model.side) - back_sensor_position(measures, model.side);
    };
    match p {
        0 => m.mounts[0].position.z -= rel * measures.tibia_sensor_to_knee,
        1 => {
            let u = radial(&m.mounts[0].position, Vector3::new(c, med * c, 0.0));
            m.mounts[0].position += u * (rel * measures.calf_circumference / std::f64::consts::TAU);
        }
        2 => m.mounts[0].position.y += off,
        3 => {
            let d = rel * model.tibia_length;
            m.tibia_length += d;
            m.mounts[0].position.z += d;
        }
        4 => m.knee_offset[0] -= off,
        5 => m.knee_offset[1] += off,
        6 => m.mounts[1].position.z += rel * measures.thigh_sensor_to_knee,
        7 => {
            let u = radial(&m.mounts[1].position, Vector3::x());
            m.mounts[1].position +=
                u * (rel * measures.thigh_circumference / std::f64::consts::TAU);
        }
        8 => m.mounts[1].position.y += off,
        9 => m.thigh_length += rel * model.thigh_length,
        10 => m.hip_offset[0] -= off,
        11 => m.hip_offset[1] += off,
        12 => back(
            BodyMeasures {
                pelvic_width: measures.pelvic_width * (1.0 + rel),
                ..*measures
            },
            &mut m,
        ),
        13 => back(
            BodyMeasures {
                pelvic_depth: measures.pelvic_depth * (1.0 + rel),
                ..*measures
            },
            &mut m,
        ),
        14 => back(
            BodyMeasures {
                leg_length: measures.leg_length * (1.0 + rel),
                ..*measures
            },
            &mut m,
        ),
        _ => {
            let k = (p - 15) / 3;
            let r = &m.mounts[k].rotation;
            m.mounts[k].rotation = match (p - 15) % 3 {
                0 => offset_rotation(r, ang, 0.0, 0.0),
                1 => offset_rotation(r, 0.0, ang, 0.0),
                _ => offset_rotation(r, 0.0, 0.0, ang),
            };
        }
    }
    m
}

/// Eq. (1) for one perturbation: `100 · |(e2 − e1)/e1| / 0.05`, %.
pub fn eq1(e1: f64, e2: f64) -> f64 {
    if e2 == e1 {
        return 0.0;
    }
    100.0 * ((e2 - e1) / e1).abs() / STEP
}

/// Sensitivities of one session.
#[derive(Clone, Debug)]
pub struct SessionSensitivity {
    /// Nominal RMS error per angle, degrees (`Err1`).
    pub nominal_rms: [f64; 7],
    /// RMS errors of the perturbed runs, degrees: `[parameter][0 = −, 1 = +][angle]`.
    pub perturbed_rms: Vec<[[f64; 7]; 2]>,
    /// Sensitivity per parameter and angle, %, mean of − and +.
    pub s: [[f64; 7]; N_PARAMS],
    /// Mean absolute change of the RMS error, degrees, mean of − and +.
    pub delta_deg: [[f64; 7]; N_PARAMS],
}

/// How a sensitivity run treats the tilt of the session's (explicit) orientations at the
/// first quiet standing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TiltTreatment {
    /// What `replay` does by default: each explicit orientation's tilt is weighed against
    /// the standing posture (`calibration::tilt_alignment`).
    #[default]
    Replay,
    /// Aligned fully with gravity, the standing taken as neutral, on every sensor: what
    /// the pipeline does for orientations from the calibration protocol or the nominal
    /// table (`--align-tilt`).
    Full,
    /// Not aligned: the orientations used exactly as given (`--as-given`; the default
    /// before explicit orientations were aligned).
    Off,
}

/// Runs the nominal model and the 48 perturbed ones over a session (in parallel) and
/// evaluates eq. (1). `params` restricts the parameters run (others get 0 and no runs).
/// The pipeline is the recipe `replay` runs on the session by default (the knee pre-pass,
/// run on each perturbed model as `replay` would), with the tilt treated as `tilt` says.
pub fn session_sensitivity(
    data: &SessionData,
    tuning: Tuning,
    params: &[usize],
    tilt: TiltTreatment,
) -> Result<SessionSensitivity> {
    let options = RecipeOptions {
        tuning,
        ..RecipeOptions::default()
    };
    session_sensitivity_with(data, &options, params, tilt)
}

/// [`session_sensitivity`] for the recipe of other `options` (e.g. without the knee stage).
pub fn session_sensitivity_with(
    data: &SessionData,
    options: &RecipeOptions,
    params: &[usize],
    tilt: TiltTreatment,
) -> Result<SessionSensitivity> {
    let mut base = data.recipe(options);
    match tilt {
        TiltTreatment::Replay => {}
        TiltTreatment::Full => {
            base.align_tilt = [true; 3];
            base.tilt_sd = [imupose_model::calibration::FREE_MOUNT_SD; 3];
        }
        TiltTreatment::Off => {
            base.align_tilt = [false; 3];
            base.early_tilt = false;
        }
    }
    let measures = data.session.measures;
    let mut jobs: Vec<Option<(usize, f64)>> = vec![None];
    for &p in params {
        if p >= N_PARAMS {
            bail!("parameter index {p} out of range");
        }
        jobs.push(Some((p, -1.0)));
        jobs.push(Some((p, 1.0)));
    }
    let results: Vec<Result<[f64; 7]>> = jobs
        .par_iter()
        .map(|job| {
            let mut cfg = base;
            if let Some((p, sign)) = job {
                cfg.model = perturb(&base.model, &measures, *p, *sign);
            }
            rms(&cfg, data)
        })
        .collect();
    let mut it = results.into_iter();
    let nominal_rms = it.next().expect("nominal job")?;
    if let Some(i) = nominal_rms.iter().position(|e| *e <= 0.0) {
        bail!(
            "{}: the nominal run's {} error is exactly 0: sensitivity undefined",
            data.dir.display(),
            ANGLE_NAMES[i]
        );
    }
    let mut perturbed_rms = vec![[[0.0; 7]; 2]; N_PARAMS];
    let mut s = [[0.0; 7]; N_PARAMS];
    let mut delta_deg = [[0.0; 7]; N_PARAMS];
    for &p in params {
        let minus = it.next().expect("job")?;
        let plus = it.next().expect("job")?;
        perturbed_rms[p] = [minus, plus];
        for a in 0..7 {
            s[p][a] = 0.5 * (eq1(nominal_rms[a], minus[a]) + eq1(nominal_rms[a], plus[a]));
            delta_deg[p][a] =
                0.5 * ((minus[a] - nominal_rms[a]).abs() + (plus[a] - nominal_rms[a]).abs());
        }
    }
    Ok(SessionSensitivity {
        nominal_rms,
        perturbed_rms,
        s,
        delta_deg,
    })
}

/// Mean of the sessions' sensitivities (%) and of their error changes (degrees).
pub fn mean_over_sessions(
    all: &[SessionSensitivity],
) -> ([[f64; 7]; N_PARAMS], [[f64; 7]; N_PARAMS]) {
    let mut m = [[0.0; 7]; N_PARAMS];
    let mut d = [[0.0; 7]; N_PARAMS];
    for s in all {
        for p in 0..N_PARAMS {
            for a in 0..7 {
                m[p][a] += s.s[p][a] / all.len() as f64;
                d[p][a] += s.delta_deg[p][a] / all.len() as f64;
            }
        }
    }
    (m, d)
}

/// Per-joint means (ankle = its 3 angles, knee, hip = its 3) and the overall mean of 7.
pub fn joint_means(row: &[f64; 7]) -> [f64; 4] {
    [
        (row[0] + row[1] + row[2]) / 3.0,
        row[3],
        (row[4] + row[5] + row[6]) / 3.0,
        row.iter().sum::<f64>() / 7.0,
    ]
}

/// `sensitivity.csv`: header `parameter` + the seven angle names, one row per parameter, %.
pub fn csv(s: &[[f64; 7]; N_PARAMS]) -> String {
    let mut t = format!("parameter,{}\n", ANGLE_NAMES.join(","));
    for (p, row) in s.iter().enumerate() {
        write!(t, "{}", PARAMETERS[p]).unwrap();
        for v in row {
            write!(t, ",{v:.4}").unwrap();
        }
        t.push('\n');
    }
    t
}

fn cell(v: f64) -> String {
    if v > 30.0 {
        format!("**{v:.1}**")
    } else {
        format!("{v:.1}")
    }
}

/// Parameters ranked by overall mean sensitivity (index, value), most sensitive first.
pub fn ranking(s: &[[f64; 7]; N_PARAMS]) -> Vec<(usize, f64)> {
    let mut r: Vec<(usize, f64)> = (0..N_PARAMS).map(|p| (p, joint_means(&s[p])[3])).collect();
    r.sort_by(|a, b| b.1.total_cmp(&a.1));
    r
}

/// `sensitivity.md`: the layout of \[K\] Tables 2 (ankle and knee) and 3 (hip), then the
/// overall ranking beside the paper's. `header` describes the sessions.
pub fn markdown(s: &[[f64; 7]; N_PARAMS], delta: &[[f64; 7]; N_PARAMS], header: &str) -> String {
    let mut t = String::new();
    writeln!(
        t,
        "# Sensitivity of the joint-angle errors to the model parameters\n"
    )
    .unwrap();
    writeln!(t, "{header}\n").unwrap();
    writeln!(
        t,
        "Eq. (1) of [K], S = 100·|ΔErr/Err1| / |ΔPm/Pm| in %, averaged over −5 % and +5 % and over the sessions. \
Parameters with a nominal value of zero (the *_z and knee/hip offsets, all roll/pitch/yaw) are perturbed by an absolute \
±5 mm or ±4.5° with Pm_ref = 0.1 m or 90° in the denominator. Values above 30 % in bold.\n"
    )
    .unwrap();
    let col = |t: &mut String,
               idx: &[usize],
               names: &[&str],
               avg: &dyn Fn(&[f64; 7]) -> f64,
               avg_name: &str| {
        write!(t, "| Parameter |").unwrap();
        for n in names {
            write!(t, " {n} |").unwrap();
        }
        writeln!(t, " {avg_name} |").unwrap();
        writeln!(t, "|---|{}---:|", "---:|".repeat(names.len())).unwrap();
        let mut sums = vec![0.0; idx.len() + 1];
        for p in 0..N_PARAMS {
            write!(t, "| {} (`{}`) |", PAPER_LABELS[p], PARAMETERS[p]).unwrap();
            for (j, &a) in idx.iter().enumerate() {
                write!(t, " {} |", cell(s[p][a])).unwrap();
                sums[j] += s[p][a] / N_PARAMS as f64;
            }
            let av = avg(&s[p]);
            sums[idx.len()] += av / N_PARAMS as f64;
            writeln!(t, " **{av:.1}** |").unwrap();
        }
        write!(t, "| Average |").unwrap();
        for v in &sums {
            write!(t, " **{v:.1}** |").unwrap();
        }
        t.push_str("\n\n");
    };
    writeln!(t, "## Ankle and knee (layout of [K] Table 2)\n").unwrap();
    col(
        &mut t,
        &[0, 1, 2, 3],
        &[
            "Ankle IR/ER",
            "Ankle Abd/Add",
            "Ankle Flex/Ext",
            "Knee Flex/Ext",
        ],
        &|r| joint_means(r)[0],
        "Ankle average",
    );
    writeln!(t, "## Hip (layout of [K] Table 3)\n").unwrap();
    col(
        &mut t,
        &[4, 5, 6],
        &["Hip Flex/Ext", "Hip Abd/Add", "Hip IR/ER"],
        &|r| joint_means(r)[2],
        "Hip average",
    );
    writeln!(
        t,
        "## Change of the RMS error itself, degrees\n\nEq. (1) divides by the nominal error Err1, so it grows as the estimator gets better; \
this is the mean |Err2 − Err1| (degrees) behind it, which does not.\n"
    )
    .unwrap();
    writeln!(
        t,
        "| Parameter | ankle (3) | knee | hip (3) | all 7 |\n|---|---:|---:|---:|---:|"
    )
    .unwrap();
    for p in 0..N_PARAMS {
        let j = joint_means(&delta[p]);
        writeln!(
            t,
            "| `{}` | {:.3} | {:.3} | {:.3} | {:.3} |",
            PARAMETERS[p], j[0], j[1], j[2], j[3]
        )
        .unwrap();
    }
    t.push('\n');
    writeln!(
        t,
        "## Ranking (overall mean of the seven angles) beside [K]\n"
    )
    .unwrap();
    writeln!(
        t,
        "| rank | ours | S % | [K] | S % |\n|---:|---|---:|---|---:|"
    )
    .unwrap();
    let ours = ranking(s);
    let paper = ranking(&PAPER);
    for k in 0..N_PARAMS {
        writeln!(
            t,
            "| {} | {} | {:.1} | {} | {:.1} |",
            k + 1,
            PARAMETERS[ours[k].0],
            ours[k].1,
            PARAMETERS[paper[k].0],
            paper[k].1
        )
        .unwrap();
    }
    t
}

/// Colour-scale ticks, %.
const TICKS: [f64; 15] = [
    0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6,
];

/// Top of the heat map's colour scale, %: 300 or the next 1-3-10 step above the largest value.
fn scale_top(max: f64) -> f64 {
    TICKS
        .into_iter()
        .find(|t| *t >= 300.0 && *t >= max)
        .unwrap_or(TICKS[TICKS.len() - 1])
}

/// Colour of a sensitivity value on the heat map's log scale (0.1 % … `top` %); also
/// whether the cell is dark (white text).
fn colour(v: f64, top: f64) -> (String, bool) {
    if v == 0.0 {
        return ("#e8e8e8".into(), false);
    }
    let t = ((v.max(0.1).log10() + 1.0) / (top.log10() + 1.0)).clamp(0.0, 1.0);
    // white-yellow → orange → red → dark purple
    let stops = [
        (0.0, (255.0, 255.0, 224.0)),
        (0.35, (254.0, 217.0, 118.0)),
        (0.55, (253.0, 141.0, 60.0)),
        (0.75, (227.0, 26.0, 28.0)),
        (1.0, (73.0, 0.0, 106.0)),
    ];
    let mut rgb = stops[stops.len() - 1].1;
    for w in stops.windows(2) {
        let (a, ca) = w[0];
        let (b, cb) = w[1];
        if t <= b {
            let f = (t - a) / (b - a);
            rgb = (
                ca.0 + f * (cb.0 - ca.0),
                ca.1 + f * (cb.1 - ca.1),
                ca.2 + f * (cb.2 - ca.2),
            );
            break;
        }
    }
    (
        format!("#{:02x}{:02x}{:02x}", rgb.0 as u8, rgb.1 as u8, rgb.2 as u8),
        t > 0.7,
    )
}

/// A heat-map column: its label's value from a row of seven sensitivities.
type Column = Box<dyn Fn(&[f64; 7]) -> f64>;

/// `sensitivity.svg`: a heat map of parameters × angles (and joint means), log colour
/// scale, values written in the cells, exact zeros in grey.
pub fn svg(s: &[[f64; 7]; N_PARAMS], title: &str) -> String {
    let cols: Vec<(&str, Column)> = vec![
        ("ankle IR", Box::new(|r| r[0])),
        ("ankle add", Box::new(|r| r[1])),
        ("ankle flex", Box::new(|r| r[2])),
        ("knee flex", Box::new(|r| r[3])),
        ("hip flex", Box::new(|r| r[4])),
        ("hip add", Box::new(|r| r[5])),
        ("hip IR", Box::new(|r| r[6])),
        ("ankle", Box::new(|r| joint_means(r)[0])),
        ("knee", Box::new(|r| joint_means(r)[1])),
        ("hip", Box::new(|r| joint_means(r)[2])),
        ("overall", Box::new(|r| joint_means(r)[3])),
    ];
    let (left, top, cw, ch) = (170.0, 90.0, 62.0, 22.0);
    let max = s
        .iter()
        .flat_map(|r| cols.iter().map(move |(_, f)| f(r)))
        .fold(0.0, f64::max);
    let vtop = scale_top(max);
    let gap = |c: usize| if c >= 7 { 14.0 } else { 0.0 };
    let rgap = |p: usize| (p / 3) as f64 * 4.0;
    let width = left + cw * cols.len() as f64 + 14.0 + 120.0;
    let height = top + ch * N_PARAMS as f64 + rgap(N_PARAMS - 1) + 60.0;
    let mut t = String::new();
    writeln!(
        t,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">"#
    )
    .unwrap();
    writeln!(t, r#"<rect width="100%" height="100%" fill="white"/>"#).unwrap();
    writeln!(
        t,
        r#"<text x="10" y="22" font-size="15" font-weight="bold">{}</text>"#,
        xml(title)
    )
    .unwrap();
    writeln!(
        t,
        r#"<text x="10" y="40" fill="dimgray">Sensitivity S (%) of each angle's RMS error to ±5 % of each parameter (eq. 1 of Kianifar et al. 2019); grey = exactly 0</text>"#
    )
    .unwrap();
    for (c, (name, _)) in cols.iter().enumerate() {
        let x = left + cw * c as f64 + gap(c) + cw / 2.0;
        writeln!(
            t,
            r#"<text x="{x}" y="{}" text-anchor="middle" font-weight="{}">{name}</text>"#,
            top - 10.0,
            if c >= 7 { "bold" } else { "normal" }
        )
        .unwrap();
    }
    writeln!(
        t,
        r#"<text x="{}" y="{}" text-anchor="middle" fill="dimgray">joint means</text>"#,
        left + cw * 9.0 + 14.0,
        top - 26.0
    )
    .unwrap();
    for p in 0..N_PARAMS {
        let y = top + ch * p as f64 + rgap(p);
        writeln!(
            t,
            r#"<text x="{}" y="{}" text-anchor="end">{}</text>"#,
            left - 6.0,
            (y + ch * 0.68).round(),
            PARAMETERS[p]
        )
        .unwrap();
        for (c, (_, f)) in cols.iter().enumerate() {
            let v = f(&s[p]);
            let x = left + cw * c as f64 + gap(c);
            let (fill, dark) = colour(v, vtop);
            writeln!(
                t,
                r#"<rect x="{x}" y="{y}" width="{cw}" height="{ch}" fill="{fill}" stroke="white"/><text x="{}" y="{}" text-anchor="middle" fill="{}">{}</text>"#,
                x + cw / 2.0,
                (y + ch * 0.68).round(),
                if dark { "white" } else { "black" },
                if v == 0.0 {
                    "0".to_string()
                } else if v >= 10.0 {
                    format!("{v:.0}")
                } else {
                    format!("{v:.1}")
                }
            )
            .unwrap();
        }
    }
    // Colour scale.
    let sx = left + cw * cols.len() as f64 + 14.0 + 30.0;
    let sh = ch * N_PARAMS as f64 + rgap(N_PARAMS - 1);
    writeln!(
        t,
        r#"<defs><linearGradient id="scale" x1="0" y1="1" x2="0" y2="0">"#
    )
    .unwrap();
    for k in 0..=20 {
        let f = k as f64 / 20.0;
        let v = 10f64.powf(f * (vtop.log10() + 1.0) - 1.0);
        writeln!(
            t,
            r#"<stop offset="{f}" stop-color="{}"/>"#,
            colour(v, vtop).0
        )
        .unwrap();
    }
    writeln!(t, "</linearGradient></defs>").unwrap();
    writeln!(
        t,
        r#"<rect x="{sx}" y="{top}" width="18" height="{sh}" fill="url(#scale)" stroke="gray"/>"#
    )
    .unwrap();
    for v in TICKS.into_iter().filter(|v| *v <= vtop * 1.0001) {
        let f = (f64::log10(v) + 1.0) / (vtop.log10() + 1.0);
        let y = top + sh * (1.0 - f);
        writeln!(
            t,
            r#"<line x1="{}" y1="{y:.1}" x2="{}" y2="{y:.1}" stroke="dimgray"/><text x="{}" y="{:.1}">{v} %</text>"#,
            sx + 18.0,
            sx + 23.0,
            sx + 26.0,
            y + 4.0
        )
        .unwrap();
    }
    writeln!(
        t,
        r#"<text x="{left}" y="{:.1}" fill="dimgray">colour: log scale from ≤ 0.1 % to ≥ {vtop} %; rows grouped by three as in [K] Tables 2–3</text>"#,
        top + sh + rgap(N_PARAMS - 1) + 24.0
    )
    .unwrap();
    t.push_str("</svg>\n");
    t
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
