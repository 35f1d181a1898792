//! Simulated sessions written in the contract's formats: the directory layout that
//! `imupose replay`, `sensitivity` and `tune` read.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use imupose_model::anthropometrics::Sex;
use imupose_model::kinematics::matrix_to_quat;
use imupose_pipeline::types::ImuSample;
use imupose_sim::{SimConfig, SimSession};

use imupose_formats::recording::{AngleWriter, Recording};

/// The built-in squat session (seed 1, default config): what the emulator streams
/// without a recording.
pub fn builtin_recording() -> Vec<ImuSample> {
    SimSession::generate(&SimConfig::default()).recording
}

/// The session file of a simulated session: subject only, or with the true measures and
/// placements (`session-true.toml`).
pub fn session_text(s: &SimSession, with_truth: bool) -> String {
    let c = &s.config;
    let mut t = String::new();
    let sex = match c.sex {
        Sex::Female => "female",
        Sex::Male => "male",
    };
    writeln!(
        t,
        "[subject]\nheight = {}\nsex = \"{sex}\"\nleg = \"{}\"",
        c.height,
        c.side.name()
    )
    .unwrap();
    if with_truth {
        let m = &s.measures;
        for (k, v) in [
            ("tibia_length", m.tibia_length),
            ("thigh_length", m.thigh_length),
            ("pelvic_width", m.pelvic_width),
            ("pelvic_depth", m.pelvic_depth),
            ("leg_length", m.leg_length),
            ("calf_circumference", m.calf_circumference),
            ("thigh_circumference", m.thigh_circumference),
            ("tibia_sensor_to_knee", m.tibia_sensor_to_knee),
            ("thigh_sensor_to_knee", m.thigh_sensor_to_knee),
        ] {
            writeln!(t, "{k} = {v:.6}").unwrap();
        }
        let ka = s.model.knee_axis;
        if ka != nalgebra::Vector3::y() {
            writeln!(t, "knee_axis = [{:.9}, {:.9}, {:.9}]", ka.x, ka.y, ka.z).unwrap();
        }
        for (k, name) in ["tibia", "thigh", "back"].iter().enumerate() {
            let q = matrix_to_quat(&s.model.mounts[k].rotation);
            let p = s.model.mounts[k].position;
            writeln!(
                t,
                "\n[sensors.{name}]\norientation = [{:.9}, {:.9}, {:.9}, {:.9}]\nposition = [{:.6}, {:.6}, {:.6}]",
                q[0], q[1], q[2], q[3], p.x, p.y, p.z
            )
            .unwrap();
        }
    }
    let q = matrix_to_quat(&s.table_rotation);
    writeln!(
        t,
        "\n[calibration]\ntable_orientation = [{:.9}, {:.9}, {:.9}, {:.9}]",
        q[0], q[1], q[2], q[3]
    )
    .unwrap();
    t
}

/// Writes `recording.csv`, `calibration.csv`, `truth.csv`, `session.toml` and
/// `session-true.toml` into `dir`.
pub fn write_session_dir(s: &SimSession, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create directory", dir.display()))?;
    let comment = format!(
        " imupose simulate: seed {}, leg {}",
        s.config.seed,
        s.config.side.name()
    );
    let rec = Recording {
        samples: s.recording.clone(),
        comments: vec![comment.clone()],
        truncated_tail: false,
    };
    rec.write_csv(&dir.join("recording.csv"))?;
    let cal = Recording {
        samples: s.calibration.clone(),
        comments: vec![format!("{comment}, calibration protocol")],
        truncated_tail: false,
    };
    cal.write_csv(&dir.join("calibration.csv"))?;
    let path = dir.join("truth.csv");
    let file = std::fs::File::create(&path)
        .with_context(|| format!("{}: cannot create", path.display()))?;
    let mut w = AngleWriter::without_mode(std::io::BufWriter::new(file))?;
    for (i, (t, a)) in s.truth.iter().enumerate() {
        let f = imupose_pipeline::types::JointFrame {
            seq: i as u64,
            time_s: *t,
            angles_deg: a.map(f64::to_degrees),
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
        };
        w.write(&f)?;
    }
    w.finish()?;
    std::fs::write(dir.join("session.toml"), session_text(s, false))?;
    std::fs::write(dir.join("session-true.toml"), session_text(s, true))?;
    Ok(())
}
