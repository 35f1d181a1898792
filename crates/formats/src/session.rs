//! The session file (interfaces.md §3): subject, optional sensor placement, calibration
//! table pose. Unknown keys, wrong types and out-of-range values are errors that name the
//! file, the line and the key.

use std::path::{Path, PathBuf};

use crate::tomlfile::{
    self, Absent, KeySpec, Optional, Real, TomlTable, custom, fits, parsed, real, table,
};
use anyhow::{Context, Result};
use imupose_model::anthropometrics::{BodyMeasures, Sex, nominal_model};
use imupose_model::calibration::SensorCalibration;
use imupose_model::kinematics::{LegModel, Side, quat_to_matrix};
use nalgebra::{Matrix3, Vector3};

crate::toml_table! {
    /// The session file as declared: its three tables.
    struct SessionFile / RawSession () {
        subject: Subject = table(()), "a [subject] table";
        sensors: Sensors = table(()), "[sensors.tibia], [sensors.thigh] or [sensors.back] tables";
        calibration: Calibration = table(()), "a [calibration] table";
    }
}

crate::toml_table! {
    /// `[subject]`: who wears the sensors; the measured lengths override the tables.
    struct Subject / RawSubject () {
        height: f64 = real().within(0.5, 2.6).required(), "the subject's height in metres, 0.5 to 2.6 (e.g. height = 1.72)";
        sex: Sex as String = parsed(sex).or(Sex::Female), "\"female\" or \"male\" (selects the anthropometric table)";
        leg: Side as String = parsed(side).or(Side::Right), "\"right\" or \"left\" (the leg that wears the sensors)";
        tibia_length: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.42)";
        thigh_length: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.42)";
        pelvic_width: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.25)";
        pelvic_depth: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.15)";
        leg_length: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.9)";
        calf_circumference: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.36)";
        thigh_circumference: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.52)";
        tibia_sensor_to_knee: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.1)";
        thigh_sensor_to_knee: Option<f64> = length(), "a length in metres, above 0 and under 2 (e.g. 0.15)";
        // Extensions.
        knee_offset: [f64; 2] = real().above(-0.2).below(0.2).or([0.0; 2]), "two offsets [anterior, left] in metres, each under 0.2 either way (e.g. [0.0, 0.0])";
        hip_offset: [f64; 2] = real().above(-0.2).below(0.2).or([0.0; 2]), "two offsets [anterior, left] in metres, each under 0.2 either way (e.g. [0.0, 0.0])";
        knee_axis: Option<[f64; 3]> = fits(knee_axis).optional(), "a unit vector [x, y, z] within 45° of +y, medio-lateral in the shank frame (e.g. [0.0, 1.0, 0.0])";
        patient: Option<String> = custom(|p: &String| check_patient_id(p).map(|()| p.clone())).optional(), "the clinic's pseudonymous patient id: 1 to 64 characters of A-Z, a-z, 0-9, '.', '_', '-' in double quotes (e.g. patient = \"P-0042\")";
    }
}

crate::toml_table! {
    /// `[sensors.*]`: where each sensor sits, when known.
    struct Sensors / RawSensors () {
        tibia: Placement = table(()), "a table with orientation and/or position";
        thigh: Placement = table(()), "a table with orientation and/or position";
        back: Placement = table(()), "a table with orientation and/or position";
    }
}

crate::toml_table! {
    /// A sensor's placement as the session file gives it (`[sensors.tibia]`, …).
    #[derive(Clone, Copy, Debug, Default, PartialEq)]
    pub struct Placement / RawPlacement () {
        /// Unit quaternion `[w, x, y, z]` taking sensor-frame vectors into the segment
        /// frame (normalised).
        pub orientation: Option<[f64; 4]> = custom(unit_quaternion).optional(), "a unit quaternion [w, x, y, z] (sensor frame into segment frame)";
        /// Position in the segment frame, m (from ankle / knee / hip centre).
        pub position: Option<[f64; 3]> = real().above(-1.0).below(1.0).optional(), "three numbers [x, y, z] in metres, each within 1 m";
    }
}

crate::toml_table! {
    /// `[calibration]`: the protocol's table pose.
    struct Calibration / RawCalibration () {
        table_orientation: [f64; 4] = custom(unit_quaternion).or([1.0, 0.0, 0.0, 0.0]), "a unit quaternion [w, x, y, z] (the calibration table's pose)";
    }
}

/// A measured length: above 0 and under 2 m, optional (the tables' value otherwise).
fn length() -> Optional<Real> {
    real().above(0.0).below(2.0).optional()
}

fn sex(s: &str) -> Option<Sex> {
    match s {
        "female" => Some(Sex::Female),
        "male" => Some(Sex::Male),
        _ => None,
    }
}

fn side(s: &str) -> Option<Side> {
    match s {
        "right" => Some(Side::Right),
        "left" => Some(Side::Left),
        _ => None,
    }
}

/// A knee axis within 45° of +y and of norm 1 (±1 %), normalised.
fn knee_axis(v: &[f64; 3]) -> Option<[f64; 3]> {
    let a = Vector3::from(*v);
    let n = a.norm();
    (a.iter().all(|x| x.is_finite()) && (n - 1.0).abs() < 0.01 && a.y / n > 0.7)
        .then(|| (a / n).into())
}

/// A quaternion of norm 1 (±0.001), normalised.
fn unit_quaternion(v: &[f64; 4]) -> std::result::Result<[f64; 4], String> {
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !v.iter().all(|x| x.is_finite()) || (n - 1.0).abs() > 1e-3 {
        return Err(format!(
            "expected a unit quaternion [w, x, y, z] (norm 1), found norm {n:.6}"
        ));
    }
    Ok(v.map(|x| x / n))
}

/// A validated session file.
#[derive(Clone, Debug)]
pub struct Session {
    /// Where it was read from.
    pub path: PathBuf,
    /// Its text (recorded into live recordings).
    pub text: String,
    /// Subject height, m.
    pub height: f64,
    /// Sex (table means); female when absent.
    pub sex: Sex,
    /// The squatting leg; right when absent.
    pub side: Side,
    /// Body measures: tables overridden by measured values.
    pub measures: BodyMeasures,
    /// Knee and hip centre offsets (extension keys), m.
    pub knee_offset: [f64; 2],
    /// Hip centre offset, m.
    pub hip_offset: [f64; 2],
    /// Knee flexion axis in the shank frame (extension key), unit; `None` = ideal (+y).
    pub knee_axis: Option<[f64; 3]>,
    /// Tibia, thigh, back placements.
    pub placements: [Placement; 3],
    /// Calibration table pose `R_W←S`; identity when absent.
    pub table_orientation: [f64; 4],
    /// The clinic's pseudonymous patient id (extension key `[subject] patient`), checked
    /// by [`check_patient_id`]; `None`: the session is filed as unassigned.
    pub patient: Option<String>,
}

/// Longest patient id, characters.
pub const PATIENT_ID_MAX: usize = 64;

/// Checks a patient id: 1 to [`PATIENT_ID_MAX`] characters of `A-Z a-z 0-9 . _ -`, not
/// `.` or `..` (so that it is safe anywhere, even though imupose never uses it raw in a
/// path). The error says what is wrong, in plain words, without repeating the value.
pub fn check_patient_id(id: &str) -> std::result::Result<(), String> {
    if id.is_empty() {
        return Err("expected a patient id of 1 to 64 characters, found an empty text".into());
    }
    if id.chars().count() > PATIENT_ID_MAX {
        return Err(format!(
            "expected a patient id of 1 to {PATIENT_ID_MAX} characters, found {}",
            id.chars().count()
        ));
    }
    if let Some(c) = id
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-')))
    {
        return Err(format!(
            "expected a patient id of the characters A-Z, a-z, 0-9, '.', '_' and '-' (e.g. \"P-0042\"), found {c:?}"
        ));
    }
    if id == "." || id == ".." {
        return Err("expected a patient id other than \".\" or \"..\"".into());
    }
    Ok(())
}

/// True when `text` is TOML with the tables of a session file (`[subject]`, a
/// `[calibration]` table, `[sensors.tibia|thigh|back]`) and none of the daemon config's
/// keys: what `check-config` and `run --config` use to say "this is a session file".
pub fn looks_like_session(text: &str) -> bool {
    let Ok(t) = text.parse::<toml::Table>() else {
        return false;
    };
    let config_keys = [
        "session", "serve", "record", "sensor", "dongle", "replay", "tuning",
    ];
    if config_keys.iter().any(|k| t.contains_key(*k)) {
        return false;
    }
    t.get("subject").is_some_and(toml::Value::is_table)
        || t.get("calibration").is_some_and(toml::Value::is_table)
        || t.get("sensors")
            .and_then(toml::Value::as_table)
            .is_some_and(|s| {
                ["tibia", "thigh", "back"]
                    .iter()
                    .any(|k| s.contains_key(*k))
            })
}

/// What each key of a session file expects, in plain words (for error messages): the
/// table [`toml_table!`](crate::toml_table) writes from the declarations above.
pub const SESSION_KEYS: &[KeySpec] = <SessionFile as TomlTable>::KEYS;

/// A one-line TOML parse error naming the file, the line and the key, in plain words
/// (for TOML files without a key table of their own, e.g. tuning files).
pub fn toml_error(text: &str, path: &Path, e: &toml::de::Error) -> anyhow::Error {
    tomlfile::parse_error(path, text, e, &[]).into()
}

/// 1-based line of a byte offset.
pub fn line_of(text: &str, offset: usize) -> usize {
    tomlfile::line_col(text, offset).0
}

impl Session {
    /// Reads and validates a session file.
    pub fn load(path: &Path) -> Result<Session> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read session file", path.display()))?;
        Session::parse(&text, path)
    }

    /// Parses and validates session text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Session> {
        let (file, _) = tomlfile::read::<SessionFile>(path, text, ())?;
        let subject = file.subject;
        let mut m = BodyMeasures::from_height(subject.height, subject.sex);
        for (measured, slot) in [
            (subject.tibia_length, &mut m.tibia_length),
            (subject.thigh_length, &mut m.thigh_length),
            (subject.pelvic_width, &mut m.pelvic_width),
            (subject.pelvic_depth, &mut m.pelvic_depth),
            (subject.leg_length, &mut m.leg_length),
            (subject.calf_circumference, &mut m.calf_circumference),
            (subject.thigh_circumference, &mut m.thigh_circumference),
            (subject.tibia_sensor_to_knee, &mut m.tibia_sensor_to_knee),
            (subject.thigh_sensor_to_knee, &mut m.thigh_sensor_to_knee),
        ] {
            if let Some(x) = measured {
                *slot = x;
            }
        }
        Ok(Session {
            path: path.to_path_buf(),
            text: text.to_string(),
            height: subject.height,
            sex: subject.sex,
            side: subject.leg,
            measures: m,
            knee_offset: subject.knee_offset,
            hip_offset: subject.hip_offset,
            knee_axis: subject.knee_axis,
            placements: [file.sensors.tibia, file.sensors.thigh, file.sensors.back],
            table_orientation: file.calibration.table_orientation,
            patient: subject.patient,
        })
    }

    /// Table pose of the calibration protocol, `R_W←S`.
    pub fn table_rotation(&self) -> Matrix3<f64> {
        quat_to_matrix(self.table_orientation)
    }

    /// The leg model: anthropometric body, explicit placements, else the calibration's
    /// orientation (`R_seg←S = R_W←S` at neutral standing), else the nominal table.
    /// Also returns, per sensor, whether its orientation was given explicitly.
    pub fn leg_model(&self, calibration: Option<&[SensorCalibration; 3]>) -> (LegModel, [bool; 3]) {
        let mut model = nominal_model(&self.measures, self.side);
        model.knee_offset = self.knee_offset;
        model.hip_offset = self.hip_offset;
        if let Some(a) = self.knee_axis {
            model.knee_axis = Vector3::from(a);
        }
        let mut explicit = [false; 3];
        for k in 0..3 {
            if let Some(q) = self.placements[k].orientation {
                model.mounts[k].rotation = quat_to_matrix(q);
                explicit[k] = true;
            } else if let Some(c) = calibration {
                model.mounts[k].rotation = c[k].world_from_sensor;
            }
            if let Some(p) = self.placements[k].position {
                model.mounts[k].position = Vector3::from(p);
            }
        }
        (model, explicit)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Session> {
        Session::parse(s, Path::new("s.toml"))
    }

    #[test]
    fn minimal_and_full_sessions() {
        let s = parse("[subject]\nheight = 1.72\n").unwrap();
        assert_eq!(s.side, Side::Right);
        assert!((s.measures.thigh_length - 0.245 * 1.72).abs() < 1e-12);
        let s = parse("[subject]\nheight = 1.8\nsex = \"male\"\nleg = \"left\"\nthigh_length = 0.5\n[sensors.tibia]\norientation = [0.2706, -0.6533, -0.2706, -0.6533]\nposition = [0.043, 0.043, 0.36]\n[calibration]\ntable_orientation = [1.0, 0.0, 0.0, 0.0]\n").unwrap();
        assert_eq!(s.side, Side::Left);
        assert_eq!(s.measures.thigh_length, 0.5);
        let (m, explicit) = s.leg_model(None);
        assert_eq!(explicit, [true, false, false]);
        assert!((m.mounts[0].position - Vector3::new(0.043, 0.043, 0.36)).norm() < 1e-12);
        let s = parse("[subject]\nheight = 1.7\nknee_axis = [0.0, 0.995, 0.1]\n").unwrap();
        let (m, _) = s.leg_model(None);
        assert!((m.knee_axis.norm() - 1.0).abs() < 1e-12 && m.knee_axis.z > 0.09);
    }

    #[test]
    fn the_key_table_and_the_shape_agree() {
        tomlfile::keys_agree::<SessionFile>().unwrap();
        assert_eq!(
            tomlfile::expectation(SESSION_KEYS, "sensors.back.position"),
            Some("three numbers [x, y, z] in metres, each within 1 m")
        );
        // Every declared key is accepted by a file that sets it.
        let full = "[subject]\nheight = 1.7\nsex = \"male\"\nleg = \"left\"\ntibia_length = 0.4\n\
            thigh_length = 0.41\npelvic_width = 0.3\npelvic_depth = 0.2\nleg_length = 0.9\n\
            calf_circumference = 0.35\nthigh_circumference = 0.5\ntibia_sensor_to_knee = 0.1\n\
            thigh_sensor_to_knee = 0.12\nknee_offset = [0.01, 0.0]\nhip_offset = [0.0, -0.01]\n\
            knee_axis = [0.0, 2.0, 0.0]\npatient = \"P-1\"\n\
            [sensors.tibia]\norientation = [0.0, 0.0, 0.0, 1.0]\nposition = [0.0, 0.05, 0.3]\n\
            [sensors.thigh]\norientation = [1.0, 0.0, 0.0, 0.0]\n[sensors.back]\nposition = [0.1, 0.0, 0.0]\n\
            [calibration]\ntable_orientation = [0.0, 1.0, 0.0, 0.0]\n";
        let e = format!("{:#}", parse(full).unwrap_err());
        assert!(e.contains("s.toml:16:") && e.contains("knee_axis"), "{e}");
        let s = parse(&full.replace("[0.0, 2.0, 0.0]", "[0.0, 1.0, 0.0]")).unwrap();
        assert_eq!((s.sex, s.side), (Sex::Male, Side::Left));
        assert_eq!(s.measures.thigh_sensor_to_knee, 0.12);
        assert_eq!(s.measures.calf_circumference, 0.35);
        assert_eq!((s.knee_offset, s.hip_offset), ([0.01, 0.0], [0.0, -0.01]));
        assert_eq!(s.placements[2].position, Some([0.1, 0.0, 0.0]));
        assert_eq!(s.placements[0].orientation, Some([0.0, 0.0, 0.0, 1.0]));
        assert_eq!(s.table_orientation, [0.0, 1.0, 0.0, 0.0]);
        assert_eq!(s.patient.as_deref(), Some("P-1"));
        let doc: toml::Table = full.parse().unwrap();
        for k in SESSION_KEYS {
            let t = doc[k.key].as_table().unwrap();
            for sub in k.sub {
                assert!(t.contains_key(sub.key), "`{}.{}` not set", k.key, sub.key);
            }
        }
    }

    #[test]
    fn the_patient_key_is_optional_and_checked() {
        assert_eq!(parse("[subject]\nheight = 1.7\n").unwrap().patient, None);
        let s = parse("[subject]\nheight = 1.7\npatient = \"P-0042\"\n").unwrap();
        assert_eq!(s.patient.as_deref(), Some("P-0042"));
        assert!(check_patient_id(&"a".repeat(64)).is_ok());
        assert!(check_patient_id(&"a".repeat(65)).is_err());
        for bad in ["", ".", "..", "P 1", "P/1", "P\\1", "é", "P\n"] {
            assert!(check_patient_id(bad).is_err(), "{bad:?}");
        }
        for good in ["P-0042", "a.b_c-D9", "..x"] {
            assert!(check_patient_id(good).is_ok(), "{good:?}");
        }
    }

    #[test]
    fn errors_name_file_line_and_key() {
        let cases = [
            (
                "[subject]\nheight = 1.7\nheigth = 2\n",
                "s.toml:3",
                "heigth",
            ),
            (
                "[subject]\nheight = \"tall\"\n",
                "s.toml:2",
                "expected the subject's height in metres, 0.5 to 2.6 (e.g. height = 1.72), found the text \"tall\"",
            ),
            ("[subject]\nheight = -1.7\n", "s.toml:2", "height"),
            (
                "[subject]\nheight = 1.7\n[sensors.thigh]\norientation = [1.0, 1.0, 0.0, 0.0]\n",
                "s.toml:4",
                "unit quaternion",
            ),
            (
                "[subject]\nheight = 1.7\nleg = \"middle\"\n",
                "s.toml:3",
                "leg",
            ),
            (
                "[subject]\nsex = \"male\"\n",
                "s.toml",
                "key `subject.height`: the required key `height` is missing: expected the subject's height in metres",
            ),
            ("[subject]\nheight = nan\n", "s.toml:2", "out of range"),
            ("[sensors.knee]\n", "s.toml:1", "knee"),
            (
                "[subject]\nheight = 1.7\nknee_axis = [1.0, 0.0, 0.0]\n",
                "s.toml:3",
                "knee_axis",
            ),
            (
                "[subject]\nheight = 1.7\npatient = \"../etc/passwd\"\n",
                "s.toml:3",
                "key `subject.patient`: expected a patient id of the characters",
            ),
            (
                "[subject]\nheight = 1.7\npatient = \"\"\n",
                "s.toml:3",
                "found an empty text",
            ),
            (
                "[subject]\nheight = 1.7\npatient = 42\n",
                "s.toml:3",
                "subject.patient",
            ),
        ];
        for (text, place, word) in cases {
            let e = format!("{:#}", parse(text).unwrap_err());
            assert!(e.contains(place) && e.contains(word), "{text:?} -> {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }
}
