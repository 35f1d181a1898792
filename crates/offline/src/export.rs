//! Joint angles for OpenSim (docs/export.md): the contract's seven angles
//! (interfaces.md §1) as the coordinates of the common OpenSim lower-limb models
//! (gait2392/gait2354, whose hip, knee and ankle coordinates Rajagopal 2015 shares by
//! name), written as `.mot`/`.sto` (Storage version 1, tab-separated, degrees).
//!
//! # Frames
//!
//! OpenSim's ground and body frames are x forward, y up, z right; the contract's are
//! x anterior, y left, z up. A vector's OpenSim components are `M · v` with
//! `M = [[1,0,0],[0,0,1],[0,−1,0]]` (x → x, contract z → y, contract y → −z), and a
//! rotation's `R_os = M · R · Mᵀ`.
//!
//! # Hip
//!
//! gait2392's `hip_r` CustomJoint rotates the femur in the pelvis frame by
//! `rotation1 = hip_flexion_r` about (0 0 1), `rotation2 = hip_adduction_r` about
//! (1 0 0), `rotation3 = hip_rotation_r` about (0 1 0), a body-fixed sequence
//! (`R_pelvis←femur = Rz(flex) · Rx(add) · Ry(rot)`); `hip_l` uses (0 0 1), (−1 0 0),
//! (0 −1 0). The contract's hip is `R_thigh←pelvis = Ry(flex) · Rx(−add) · Rz(−IR)` (right
//! leg; the left negates the x and z rotations), i.e. a Y–X–Z order in other axes, so the
//! rotation is rebuilt and decomposed in OpenSim's Z–X–Y order ([`hip_coordinates`]).
//!
//! # Knee and ankle
//!
//! gait2392's knee is one coordinate about the femur's z axis, `knee_angle = −knee_flexion`
//! (range −120° to 10°: negative in flexion). Its ankle coordinate `ankle_angle` turns
//! about the model's talocrural axis, positive in dorsiflexion: it takes the contract's
//! `ankle_flexion`; the contract's ankle internal rotation and adduction have no
//! coordinate there and go in extra columns `imupose_ankle_internal_rotation_{r,l}` and
//! `imupose_ankle_adduction_{r,l}` that OpenSim's tools ignore.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};
use imupose_model::kinematics::{Side, axes};
use imupose_pipeline::types::JointFrame;
use nalgebra::Matrix3;

use imupose_formats::recording::{AngleTable, AngleWriter};

/// Contract → OpenSim components (see the module docs).
pub fn contract_to_opensim() -> Matrix3<f64> {
    Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0)
}

fn rx(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}
fn ry(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}
fn rz(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// `R_pelvis←thigh` in the contract's frames for the contract hip angles (radians):
/// flexion, adduction, internal rotation.
pub fn contract_hip_matrix(side: Side, hip: [f64; 3]) -> Matrix3<f64> {
    let a = axes(side);
    let r_thigh_pelvis = a[4].rotation(hip[0]) * a[5].rotation(hip[1]) * a[6].rotation(hip[2]);
    r_thigh_pelvis.transpose()
}

/// Sign of gait2392's rotation2 and rotation3 axes (x, y) for the leg: +1 right, −1 left.
fn leg_sign(side: Side) -> f64 {
    match side {
        Side::Right => 1.0,
        Side::Left => -1.0,
    }
}

/// `R_pelvis←femur` in OpenSim's frames for OpenSim hip coordinates (radians:
/// `hip_flexion`, `hip_adduction`, `hip_rotation`), composed as gait2392's CustomJoint
/// does with its axes for the leg.
pub fn opensim_hip_matrix(side: Side, q: [f64; 3]) -> Matrix3<f64> {
    let s = leg_sign(side);
    rz(q[0]) * rx(s * q[1]) * ry(s * q[2])
}

/// OpenSim hip coordinates (radians: flexion, adduction, rotation) for the contract hip
/// angles (radians: flexion, adduction, internal rotation). Exact up to the gimbal-lock
/// case of ±90° adduction.
pub fn hip_coordinates(side: Side, hip: [f64; 3]) -> [f64; 3] {
    let m = contract_to_opensim();
    let r = m * contract_hip_matrix(side, hip) * m.transpose();
    // R = Rz(a) · Rx(b) · Ry(c):
    //   R[2][1] = sin b, R[0][1] = −sin a cos b, R[1][1] = cos a cos b,
    //   R[2][0] = −cos b sin c, R[2][2] = cos b cos c
    let b = r[(2, 1)].clamp(-1.0, 1.0).asin();
    let a = (-r[(0, 1)]).atan2(r[(1, 1)]);
    let c = (-r[(2, 0)]).atan2(r[(2, 2)]);
    let s = leg_sign(side);
    [a, s * b, s * c]
}

/// Coordinates of one row for the OpenSim model, degrees, in [`column_names`] order:
/// hip flexion, adduction, rotation, knee angle, ankle angle, then the two extra ankle
/// columns (internal rotation, adduction).
pub fn opensim_row(side: Side, a: &[f64; 7]) -> [f64; 7] {
    let h = hip_coordinates(side, [a[4], a[5], a[6]].map(f64::to_radians)).map(f64::to_degrees);
    [h[0], h[1], h[2], -a[3], a[2], a[0], a[1]]
}

/// Column names (after `time`) of the `.mot`/`.sto` file for the leg.
pub fn column_names(side: Side) -> [String; 7] {
    let l = match side {
        Side::Right => "r",
        Side::Left => "l",
    };
    [
        format!("hip_flexion_{l}"),
        format!("hip_adduction_{l}"),
        format!("hip_rotation_{l}"),
        format!("knee_angle_{l}"),
        format!("ankle_angle_{l}"),
        format!("imupose_ankle_internal_rotation_{l}"),
        format!("imupose_ankle_adduction_{l}"),
    ]
}

/// Output format of `imupose export`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// OpenSim motion file (Storage version 1).
    Mot,
    /// OpenSim storage file (same content, `.sto`).
    Sto,
    /// The contract's joint-angle CSV (interfaces.md §4).
    Csv,
}

impl Format {
    /// Parses `mot`, `sto` or `csv`.
    pub fn parse(s: &str) -> Result<Format> {
        match s {
            "mot" => Ok(Format::Mot),
            "sto" => Ok(Format::Sto),
            "csv" => Ok(Format::Csv),
            o => bail!("--format {o:?}: expected mot, sto or csv"),
        }
    }
}

/// Which rows to export.
#[derive(Clone, Copy, Debug, Default)]
pub struct Window {
    /// Keep rows at or after this time, s.
    pub from_s: Option<f64>,
    /// Keep rows at or before this time, s.
    pub to_s: Option<f64>,
    /// Shift times so that the first exported row is at 0 s.
    pub zero_time: bool,
}

/// What [`export`] wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exported {
    /// Rows written.
    pub rows: usize,
    /// Rows left out because an angle was NaN.
    pub dropped_nan: usize,
}

/// Writes `angles` (time s, seven contract angles in degrees) to `out` in `format` for
/// the leg. Rows with a NaN angle are left out (counted); errors when no row remains.
pub fn export(
    angles: &AngleTable,
    side: Side,
    format: Format,
    window: Window,
    name: &str,
    out: &Path,
) -> Result<Exported> {
    let in_window = |t: f64| {
        window.from_s.is_none_or(|f| t >= f - 1e-9) && window.to_s.is_none_or(|e| t <= e + 1e-9)
    };
    let rows: Vec<&(f64, [f64; 7])> = angles.iter().filter(|r| in_window(r.0)).collect();
    let kept: Vec<&(f64, [f64; 7])> = rows
        .iter()
        .copied()
        .filter(|r| r.1.iter().all(|x| x.is_finite()))
        .collect();
    let dropped_nan = rows.len() - kept.len();
    if kept.is_empty() {
        bail!(
            "no rows to export ({} in the time window, {dropped_nan} with NaN angles)",
            rows.len()
        );
    }
    let t0 = if window.zero_time { kept[0].0 } else { 0.0 };
    let file =
        std::fs::File::create(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let res: std::io::Result<()> = (|| {
        match format {
            Format::Csv => {
                let mut aw = AngleWriter::without_mode(&mut w)?;
                for (i, r) in kept.iter().enumerate() {
                    aw.write(&JointFrame {
                        seq: i as u64,
                        time_s: r.0 - t0,
                        angles_deg: r.1,
                        velocities_deg_s: [0.0; 7],
                        accelerations_deg_s2: [0.0; 7],
                        sensor_fresh: [true; 3],
                        joint_fresh: [true; 3],
                        joint_valid: [true; 3],
                        settled: true,
                        in_model: true,
                        null_reason: Default::default(),
                        mode: Default::default(),
                        free_angles_deg: [f64::NAN; 7],
                    })?;
                }
                aw.finish()?;
            }
            Format::Mot | Format::Sto => {
                let names = column_names(side);
                writeln!(w, "{name}")?;
                writeln!(w, "version=1")?;
                writeln!(w, "nRows={}", kept.len())?;
                writeln!(w, "nColumns={}", names.len() + 1)?;
                writeln!(w, "inDegrees=yes")?;
                writeln!(w, "endheader")?;
                writeln!(w, "time\t{}", names.join("\t"))?;
                let mut line = Vec::with_capacity(128);
                for r in &kept {
                    line.clear();
                    imupose_formats::recording::push_fixed(&mut line, r.0 - t0, 6);
                    for v in opensim_row(side, &r.1) {
                        line.push(b'\t');
                        imupose_formats::recording::push_fixed(&mut line, v, 6);
                    }
                    line.push(b'\n');
                    w.write_all(&line)?;
                }
            }
        }
        w.flush()
    })();
    res.with_context(|| format!("{}: write failed", out.display()))?;
    Ok(Exported {
        rows: kept.len(),
        dropped_nan,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(s: &mut u64) -> f64 {
        *s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*s >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn hip_round_trip_through_opensim_axes() {
        let m = contract_to_opensim();
        assert!((m.determinant() - 1.0).abs() < 1e-15, "proper rotation");
        let mut s = 42u64;
        for side in [Side::Right, Side::Left] {
            for _ in 0..20_000 {
                let hip = [
                    (lcg(&mut s) * 150.0 - 30.0).to_radians(),
                    (lcg(&mut s) * 80.0 - 40.0).to_radians(),
                    (lcg(&mut s) * 100.0 - 50.0).to_radians(),
                ];
                let q = hip_coordinates(side, hip);
                let back = m.transpose() * opensim_hip_matrix(side, q) * m;
                let err = (back - contract_hip_matrix(side, hip)).abs().max();
                assert!(err < 1e-6, "{side:?} {hip:?} -> {q:?}: {err}");
            }
        }
    }

    #[test]
    fn single_axis_hip_angles_keep_their_value_and_sign() {
        for side in [Side::Right, Side::Left] {
            for k in 0..3 {
                let mut hip = [0.0; 3];
                hip[k] = 0.5;
                let q = hip_coordinates(side, hip);
                for (j, v) in q.iter().enumerate() {
                    let want = if j == k { 0.5 } else { 0.0 };
                    assert!((v - want).abs() < 1e-12, "{side:?} {k}: {q:?}");
                }
            }
        }
    }

    #[test]
    fn combined_hip_differs_from_the_contract_angles() {
        // the orders differ: with flexion and adduction together the coordinates move
        let q = hip_coordinates(Side::Right, [70f64.to_radians(), 15f64.to_radians(), 0.0]);
        let d = q.map(f64::to_degrees);
        assert!((d[0] - 70.0).abs() > 0.5 || (d[2]).abs() > 0.5, "{d:?}");
    }

    #[test]
    fn knee_and_ankle_signs() {
        let r = opensim_row(Side::Right, &[3.0, 4.0, 20.0, 70.0, 0.0, 0.0, 0.0]);
        assert_eq!(r[3], -70.0);
        assert_eq!(r[4], 20.0);
        assert_eq!((r[5], r[6]), (3.0, 4.0));
        assert_eq!(column_names(Side::Left)[3], "knee_angle_l");
    }
}
