//! Body measures from height and sex (algorithm.md §5) and the nominal sensor placement
//! of the protocol (interfaces.md §3, algorithm.md §0.1–0.2). Sources of every value are in
//! `docs/anthropometrics.md`.

use nalgebra::{Matrix3, Vector3};

use crate::kinematics::{LegModel, Mount, Side};

/// Sex of the subject: selects table means.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Sex {
    /// Female table means.
    Female,
    /// Male table means.
    Male,
}

/// Body measures of the model, metres (algorithm.md §2, §5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyMeasures {
    /// Ankle centre to knee centre, m (Winter: 0.246 H).
    pub tibia_length: f64,
    /// Knee centre to hip centre, m (Winter: 0.245 H).
    pub thigh_length: f64,
    /// Pelvic width PW (inter-ASIS), m (Winter's hip width 0.191 H, as \[K\] used).
    pub pelvic_width: f64,
    /// Pelvic depth PD (mid-ASIS to mid-PSIS), m.
    pub pelvic_depth: f64,
    /// Leg length LL (ASIS to medial malleolus), m (0.53 H).
    pub leg_length: f64,
    /// Maximal calf circumference, m (McDowell et al. 2008 NHANES means).
    pub calf_circumference: f64,
    /// Mid-thigh circumference, m (McDowell et al. 2008 NHANES means).
    pub thigh_circumference: f64,
    /// Knee centre to the tibia sensor along the shank, m (tibial tuberosity level).
    pub tibia_sensor_to_knee: f64,
    /// Knee centre to the thigh sensor along the thigh, m (10 cm above the patella).
    pub thigh_sensor_to_knee: f64,
}

/// Winter (2009) segment-length fractions of height.
pub const THIGH_FRACTION: f64 = 0.245;
/// Winter (2009): knee to ankle.
pub const TIBIA_FRACTION: f64 = 0.246;
/// Winter (2009): hip width.
pub const HIP_WIDTH_FRACTION: f64 = 0.191;
/// Leg length as a fraction of height (Winter's hip height 0.530 H).
pub const LEG_LENGTH_FRACTION: f64 = 0.530;

impl BodyMeasures {
    /// Table defaults for a subject of `height` metres.
    pub fn from_height(height: f64, sex: Sex) -> BodyMeasures {
        // McDowell et al. 2008 (NHANES 2003–2006, adults ≥ 20 y), overall means.
        let (calf, thigh) = match sex {
            Sex::Male => (0.389, 0.534),
            Sex::Female => (0.377, 0.528),
        };
        // Pelvic depth scaled with height from the 0.16 m of a 1.75 m adult.
        let pelvic_depth = 0.16 * height / 1.75;
        BodyMeasures {
            tibia_length: TIBIA_FRACTION * height,
            thigh_length: THIGH_FRACTION * height,
            pelvic_width: HIP_WIDTH_FRACTION * height,
            pelvic_depth,
            leg_length: LEG_LENGTH_FRACTION * height,
            calf_circumference: calf,
            thigh_circumference: thigh,
            tibia_sensor_to_knee: 0.07,
            thigh_sensor_to_knee: 0.13,
        }
    }
}

/// Hip joint centre relative to the mid-ASIS point, Harrington et al. (2007), in the
/// contract's pelvis frame (x anterior, y left, z up), metres.
pub fn harrington_hip_centre(m: &BodyMeasures, side: Side) -> Vector3<f64> {
    let (pd, pw, ll) = (
        m.pelvic_depth * 1e3,
        m.pelvic_width * 1e3,
        m.leg_length * 1e3,
    );
    let ap = -0.24 * pd - 9.9; // anterior
    let vert = -0.16 * pw - 0.04 * ll - 7.1; // superior
    let ml_right = 0.28 * pd + 0.16 * pw + 7.9; // to the right for the right hip
    let y = match side {
        Side::Right => -ml_right,
        Side::Left => ml_right,
    };
    Vector3::new(ap, y, vert) * 1e-3
}

/// Back sensor position relative to the squatting leg's hip centre, pelvis frame, metres:
/// `r_S7 = V1 + V2` of algorithm.md §5.3 (the sensor on the midline at S1, PD behind the
/// mid-ASIS point).
pub fn back_sensor_position(m: &BodyMeasures, side: Side) -> Vector3<f64> {
    let hjc = harrington_hip_centre(m, side);
    Vector3::new(-m.pelvic_depth, 0.0, 0.0) - hjc
}

/// Nominal rotation `R_seg←S` of each sensor (interfaces.md §3 table): columns are the
/// sensor's x, y, z axes in the segment frame.
pub fn nominal_rotation(sensor: usize, side: Side) -> Matrix3<f64> {
    let c = std::f64::consts::FRAC_1_SQRT_2;
    let m = side.medial_sign();
    let (x, z) = match sensor {
        0 => (Vector3::z(), Vector3::new(c, m * c, 0.0)),
        1 => (Vector3::z(), Vector3::x()),
        _ => (Vector3::z(), -Vector3::x()),
    };
    let y = z.cross(&x);
    Matrix3::from_columns(&[x, y, z])
}

/// Nominal sensor positions (algorithm.md §0.2, §2.1, §5.3), segment frames, metres.
pub fn nominal_positions(m: &BodyMeasures, side: Side) -> [Vector3<f64>; 3] {
    let c = std::f64::consts::FRAC_1_SQRT_2;
    let r_tib = m.calf_circumference / std::f64::consts::TAU;
    let r_thi = m.thigh_circumference / std::f64::consts::TAU;
    let med = side.medial_sign();
    [
        Vector3::new(
            r_tib * c,
            med * r_tib * c,
            m.tibia_length - m.tibia_sensor_to_knee,
        ),
        Vector3::new(r_thi, 0.0, m.thigh_sensor_to_knee),
        back_sensor_position(m, side),
    ]
}

/// Orientation offset of a sensor in its segment frame: roll about +z (long axis), pitch
/// about +x (anterior), yaw about +y (medio-lateral), all rad, applied as
/// `Rz(roll)·Rx(pitch)·Ry(yaw)·R`.
pub fn offset_rotation(r: &Matrix3<f64>, roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    use nalgebra::Rotation3;
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), roll);
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), pitch);
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw);
    (rz * rx * ry).into_inner() * r
}

/// The leg model with nominal placement for `measures`.
pub fn nominal_model(m: &BodyMeasures, side: Side) -> LegModel {
    let p = nominal_positions(m, side);
    LegModel {
        side,
        tibia_length: m.tibia_length,
        thigh_length: m.thigh_length,
        knee_offset: [0.0; 2],
        hip_offset: [0.0; 2],
        knee_axis: Vector3::y(),
        mounts: std::array::from_fn(|k| Mount {
            rotation: nominal_rotation(k, side),
            position: p[k],
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::quat_to_matrix;

    #[test]
    fn nominal_tibia_matches_the_contract_quaternion() {
        let r = quat_to_matrix([0.2706, -0.6533, -0.2706, -0.6533]);
        assert!((r - nominal_rotation(0, Side::Right)).amax() < 1e-3);
        for k in 0..3 {
            for side in [Side::Right, Side::Left] {
                let r = nominal_rotation(k, side);
                assert!((r * r.transpose() - Matrix3::identity()).amax() < 1e-12);
                assert!((r.determinant() - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn harrington_check_value_of_the_spec() {
        // algorithm.md §5.3: PD = 160, PW = 240, LL = 900 mm → r_S7 in frame 7
        // (x=−U, y=−A, z=+L) ≈ (−81.5, +111.7, +91.1) mm, i.e. (A, L, U) = (−111.7, 91.1, 81.5).
        let m = BodyMeasures {
            pelvic_depth: 0.16,
            pelvic_width: 0.24,
            leg_length: 0.9,
            ..BodyMeasures::from_height(1.75, Sex::Male)
        };
        let r = back_sensor_position(&m, Side::Right) * 1e3;
        assert!((r - Vector3::new(-111.7, 91.1, 81.5)).amax() < 0.1, "{r}");
        let l = back_sensor_position(&m, Side::Left) * 1e3;
        assert!((l - Vector3::new(-111.7, -91.1, 81.5)).amax() < 0.1, "{l}");
    }

    #[test]
    fn winter_fractions() {
        let m = BodyMeasures::from_height(2.0, Sex::Female);
        assert!((m.thigh_length - 0.49).abs() < 1e-12);
        assert!((m.tibia_length - 0.492).abs() < 1e-12);
        assert!((m.pelvic_width - 0.382).abs() < 1e-12);
    }
}
