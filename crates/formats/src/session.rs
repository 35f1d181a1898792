//! The session file (interfaces.md §3): subject, optional sensor placement, calibration
//! table pose. Unknown keys, wrong types and out-of-range values are errors that name the
//! file, the line and the key.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use imupose_model::anthropometrics::{BodyMeasures, Sex, nominal_model};
use imupose_model::calibration::SensorCalibration;
use imupose_model::kinematics::{LegModel, Side, quat_to_matrix};
use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

use crate::tomlfile::{self, KeySpec};

#[derive(Deserialize, Debug, Clone, Default)]
#[serde(deny_unknown_fields)]
struct RawSession {
    subject: Option<RawSubject>,
    sensors: Option<RawSensors>,
    calibration: Option<RawCalibration>,
}

#[derive(Deserialize, Debug, Clone, Default)]
#[serde(deny_unknown_fields)]
struct RawSubject {
    height: Option<toml::Spanned<f64>>,
    sex: Option<toml::Spanned<String>>,
    leg: Option<toml::Spanned<String>>,
    tibia_length: Option<toml::Spanned<f64>>,
    thigh_length: Option<toml::Spanned<f64>>,
    pelvic_width: Option<toml::Spanned<f64>>,
    pelvic_depth: Option<toml::Spanned<f64>>,
    leg_length: Option<toml::Spanned<f64>>,
    calf_circumference: Option<toml::Spanned<f64>>,
    thigh_circumference: Option<toml::Spanned<f64>>,
    tibia_sensor_to_knee: Option<toml::Spanned<f64>>,
    thigh_sensor_to_knee: Option<toml::Spanned<f64>>,
    /// Extension: knee centre offset from the shank axis, [anterior, left], m.
    knee_offset: Option<toml::Spanned<[f64; 2]>>,
    /// Extension: hip centre offset from the thigh axis, [anterior, left], m.
    hip_offset: Option<toml::Spanned<[f64; 2]>>,
    /// Extension: knee flexion axis in the shank frame (unit vector near +y).
    knee_axis: Option<toml::Spanned<[f64; 3]>>,
    /// Extension: the clinic's pseudonymous patient id ([`check_patient_id`]).
    patient: Option<toml::Spanned<String>>,
}

#[derive(Deserialize, Debug, Clone, Default)]
#[serde(deny_unknown_fields)]
struct RawSensors {
    tibia: Option<RawPlacement>,
    thigh: Option<RawPlacement>,
    back: Option<RawPlacement>,
}

#[derive(Deserialize, Debug, Clone, Default)]
#[serde(deny_unknown_fields)]
struct RawPlacement {
    orientation: Option<toml::Spanned<[f64; 4]>>,
    position: Option<toml::Spanned<[f64; 3]>>,
}

#[derive(Deserialize, Debug, Clone, Default)]
#[serde(deny_unknown_fields)]
struct RawCalibration {
    table_orientation: Option<toml::Spanned<[f64; 4]>>,
}

/// A sensor's placement as the session file gives it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Placement {
    /// Unit quaternion `[w, x, y, z]` taking sensor-frame vectors into the segment frame.
    pub orientation: Option<[f64; 4]>,
    /// Position in the segment frame, m (from ankle / knee / hip centre).
    pub position: Option<[f64; 3]>,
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

/// What each key of a session file expects, in plain words (for error messages).
pub const SESSION_KEYS: &[KeySpec] = &[
    KeySpec {
        key: "subject",
        expect: "a [subject] table",
    },
    KeySpec {
        key: "subject.height",
        expect: "the subject's height in metres, 0.5 to 2.6 (e.g. height = 1.72)",
    },
    KeySpec {
        key: "subject.sex",
        expect: "\"female\" or \"male\" (selects the anthropometric table)",
    },
    KeySpec {
        key: "subject.leg",
        expect: "\"right\" or \"left\" (the leg that wears the sensors)",
    },
    KeySpec {
        key: "subject.tibia_length",
        expect: "a length in metres (e.g. 0.42)",
    },
    KeySpec {
        key: "subject.thigh_length",
        expect: "a length in metres (e.g. 0.42)",
    },
    KeySpec {
        key: "subject.pelvic_width",
        expect: "a length in metres (e.g. 0.25)",
    },
    KeySpec {
        key: "subject.pelvic_depth",
        expect: "a length in metres (e.g. 0.15)",
    },
    KeySpec {
        key: "subject.leg_length",
        expect: "a length in metres (e.g. 0.9)",
    },
    KeySpec {
        key: "subject.calf_circumference",
        expect: "a length in metres (e.g. 0.36)",
    },
    KeySpec {
        key: "subject.thigh_circumference",
        expect: "a length in metres (e.g. 0.52)",
    },
    KeySpec {
        key: "subject.tibia_sensor_to_knee",
        expect: "a length in metres (e.g. 0.1)",
    },
    KeySpec {
        key: "subject.thigh_sensor_to_knee",
        expect: "a length in metres (e.g. 0.15)",
    },
    KeySpec {
        key: "subject.knee_offset",
        expect: "two offsets [anterior, left] in metres, each under 0.2 (e.g. [0.0, 0.0])",
    },
    KeySpec {
        key: "subject.hip_offset",
        expect: "two offsets [anterior, left] in metres, each under 0.2 (e.g. [0.0, 0.0])",
    },
    KeySpec {
        key: "subject.knee_axis",
        expect: "a unit vector [x, y, z] within 45° of +y (e.g. [0.0, 1.0, 0.0])",
    },
    KeySpec {
        key: "subject.patient",
        expect: "the clinic's pseudonymous patient id: 1 to 64 characters of A-Z, a-z, 0-9, '.', '_', '-' in double quotes (e.g. patient = \"P-0042\")",
    },
    KeySpec {
        key: "sensors",
        expect: "[sensors.tibia], [sensors.thigh] or [sensors.back] tables",
    },
    KeySpec {
        key: "sensors.*",
        expect: "a table with orientation and/or position",
    },
    KeySpec {
        key: "sensors.*.orientation",
        expect: "a unit quaternion [w, x, y, z] (sensor frame into segment frame)",
    },
    KeySpec {
        key: "sensors.*.position",
        expect: "three numbers [x, y, z] in metres, each within 1 m",
    },
    KeySpec {
        key: "calibration",
        expect: "a [calibration] table",
    },
    KeySpec {
        key: "calibration.table_orientation",
        expect: "a unit quaternion [w, x, y, z] (the calibration table's pose)",
    },
];

/// A one-line TOML parse error naming the file, the line and the key, in plain words
/// (for TOML files without a key table of their own, e.g. tuning files).
pub fn toml_error(text: &str, path: &Path, e: &toml::de::Error) -> anyhow::Error {
    tomlfile::parse_error(path, text, e, &[]).into()
}

/// 1-based line of a byte offset.
pub fn line_of(text: &str, offset: usize) -> usize {
    tomlfile::line_col(text, offset).0
}

fn err_at(
    path: &Path,
    text: &str,
    span: std::ops::Range<usize>,
    key: &str,
    msg: String,
) -> anyhow::Error {
    tomlfile::error_at(path, text, span, key, msg).into()
}

fn check_quat(path: &Path, text: &str, key: &str, q: &toml::Spanned<[f64; 4]>) -> Result<[f64; 4]> {
    let v = *q.get_ref();
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !v.iter().all(|x| x.is_finite()) || (n - 1.0).abs() > 1e-3 {
        return Err(err_at(
            path,
            text,
            q.span(),
            key,
            format!("expected a unit quaternion [w, x, y, z] (norm 1), found norm {n:.6}"),
        ));
    }
    Ok(v.map(|x| x / n))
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
        let raw: RawSession = tomlfile::from_str(path, text, SESSION_KEYS)?;
        let subject = raw.subject.unwrap_or_default();
        let at = |span: std::ops::Range<usize>, key: &str, msg: String| {
            err_at(path, text, span, key, msg)
        };
        let Some(height) = subject.height.as_ref() else {
            return Err(tomlfile::TomlError {
                file: path.to_path_buf(),
                line_col: None,
                key: Some("subject.height".into()),
                message: "the required key is missing: expected [subject] with height = the subject's height in metres (e.g. 1.72)".into(),
            }
            .into());
        };
        let h = *height.get_ref();
        if !(h.is_finite() && (0.5..=2.6).contains(&h)) {
            return Err(at(
                height.span(),
                "subject.height",
                format!("expected a height in metres, 0.5 to 2.6, found {h} (out of range)"),
            ));
        }
        let sex = match subject.sex.as_ref() {
            None => Sex::Female,
            Some(s) => match s.get_ref().as_str() {
                "female" => Sex::Female,
                "male" => Sex::Male,
                other => {
                    return Err(at(
                        s.span(),
                        "subject.sex",
                        format!("expected \"female\" or \"male\", found {other:?}"),
                    ));
                }
            },
        };
        let side = match subject.leg.as_ref() {
            None => Side::Right,
            Some(s) => match s.get_ref().as_str() {
                "right" => Side::Right,
                "left" => Side::Left,
                other => {
                    return Err(at(
                        s.span(),
                        "subject.leg",
                        format!("expected \"right\" or \"left\", found {other:?}"),
                    ));
                }
            },
        };
        let mut m = BodyMeasures::from_height(h, sex);
        let measured = |key: &str,
                        value: &Option<toml::Spanned<f64>>,
                        slot: &mut f64|
         -> Result<()> {
            if let Some(v) = value {
                let x = *v.get_ref();
                if !(x.is_finite() && x > 0.0 && x < 2.0) {
                    return Err(at(
                        v.span(),
                        &format!("subject.{key}"),
                        format!(
                            "expected a length in metres, above 0 and under 2, found {x} (out of range)"
                        ),
                    ));
                }
                *slot = x;
            }
            Ok(())
        };
        measured("tibia_length", &subject.tibia_length, &mut m.tibia_length)?;
        measured("thigh_length", &subject.thigh_length, &mut m.thigh_length)?;
        measured("pelvic_width", &subject.pelvic_width, &mut m.pelvic_width)?;
        measured("pelvic_depth", &subject.pelvic_depth, &mut m.pelvic_depth)?;
        measured("leg_length", &subject.leg_length, &mut m.leg_length)?;
        measured(
            "calf_circumference",
            &subject.calf_circumference,
            &mut m.calf_circumference,
        )?;
        measured(
            "thigh_circumference",
            &subject.thigh_circumference,
            &mut m.thigh_circumference,
        )?;
        measured(
            "tibia_sensor_to_knee",
            &subject.tibia_sensor_to_knee,
            &mut m.tibia_sensor_to_knee,
        )?;
        measured(
            "thigh_sensor_to_knee",
            &subject.thigh_sensor_to_knee,
            &mut m.thigh_sensor_to_knee,
        )?;
        let offset = |v: &Option<toml::Spanned<[f64; 2]>>, key: &str| -> Result<[f64; 2]> {
            match v {
                None => Ok([0.0; 2]),
                Some(s) if s.get_ref().iter().all(|x| x.is_finite() && x.abs() < 0.2) => {
                    Ok(*s.get_ref())
                }
                Some(s) => Err(at(
                    s.span(),
                    &format!("subject.{key}"),
                    "expected two offsets [anterior, left] in metres, each under 0.2 (out of range)".into(),
                )),
            }
        };
        let knee_offset = offset(&subject.knee_offset, "knee_offset")?;
        let hip_offset = offset(&subject.hip_offset, "hip_offset")?;
        let knee_axis = match &subject.knee_axis {
            None => None,
            Some(v) => {
                let a = Vector3::from(*v.get_ref());
                let n = a.norm();
                if !(a.iter().all(|x| x.is_finite()) && (n - 1.0).abs() < 0.01 && a.y / n > 0.7) {
                    return Err(at(
                        v.span(),
                        "subject.knee_axis",
                        "expected a unit vector [x, y, z] within 45° of +y (medio-lateral), e.g. [0.0, 1.0, 0.0]".into(),
                    ));
                }
                Some((a / n).into())
            }
        };
        let patient = match &subject.patient {
            None => None,
            Some(p) => {
                check_patient_id(p.get_ref())
                    .map_err(|msg| at(p.span(), "subject.patient", msg))?;
                Some(p.get_ref().clone())
            }
        };
        let sensors = raw.sensors.unwrap_or_default();
        let mut placements = [Placement::default(); 3];
        for (k, (name, pl)) in [
            ("tibia", &sensors.tibia),
            ("thigh", &sensors.thigh),
            ("back", &sensors.back),
        ]
        .into_iter()
        .enumerate()
        {
            let Some(pl) = pl else { continue };
            if let Some(q) = &pl.orientation {
                placements[k].orientation = Some(check_quat(
                    path,
                    text,
                    &format!("sensors.{name}.orientation"),
                    q,
                )?);
            }
            if let Some(pos) = &pl.position {
                let v = *pos.get_ref();
                if !v.iter().all(|x| x.is_finite() && x.abs() < 1.0) {
                    return Err(at(
                        pos.span(),
                        &format!("sensors.{name}.position"),
                        "expected three numbers [x, y, z] in metres, each within 1 m (out of range)".into(),
                    ));
                }
                placements[k].position = Some(v);
            }
        }
        let table_orientation = match raw.calibration.and_then(|c| c.table_orientation) {
            Some(q) => check_quat(path, text, "calibration.table_orientation", &q)?,
            None => [1.0, 0.0, 0.0, 0.0],
        };
        Ok(Session {
            path: path.to_path_buf(),
            text: text.to_string(),
            height: h,
            sex,
            side,
            measures: m,
            knee_offset,
            hip_offset,
            knee_axis,
            placements,
            table_orientation,
            patient,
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
                "key `subject.height`: the required key is missing",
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
