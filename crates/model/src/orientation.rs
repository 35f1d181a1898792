//! One sensor's own orientation, without the leg model: a 6-axis complementary filter
//! (gyro integration with a gravity correction, Mahony et al., IEEE TAC 2008, "Nonlinear
//! complementary filters on the special orthogonal group", the proportional term only).
//!
//! It runs beside the chain, one per sensor, so that what the chain publishes can be
//! checked against what each sensor alone says (docs/estimator.md, "Real bodies"). Its
//! tilt (the vertical in the sensor frame) is absolute: gravity observes it, with the time
//! constant [`TILT_TAU_S`], through accelerometer readings whose norm is near gravity. Its
//! heading about the vertical is the gyro's integral: it drifts with the residual gyro
//! bias, unless a compass reading is given ([`OrientationFilter::correct_heading`]), which
//! holds the heading at which the field points where the field's norm and dip say it is
//! the one of the reference standing.
//!
//! Fixed size, no allocation.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::kinematics::GRAVITY;

/// Time constant of the gravity correction, s. The accelerometer's share of the tilt
/// falls off above about `1 / (2π · TILT_TAU_S)` ≈ 0.08 Hz, so the body's own
/// accelerations during a squat (0.2–1 m/s² at a tibia, 1–2 m/s² at a thigh, a few
/// tenths of a hertz) move the tilt by about a degree, not by `a/g` (6° per m/s²).
pub const TILT_TAU_S: f64 = 2.0;

/// Time constant of the gravity correction just after a
/// [`restart`](OrientationFilter::restart_keeping_heading), s, for [`RESTART_FAST_S`]
/// (a complementary filter's high initial gain: x-io Technologies' Fusion AHRS starts at
/// 10 × its gain and ramps it down over 3 s). Chosen on whole sessions with drop-outs
/// (docs/estimator.md, "A gap keeps the heading"): 0.5, 1 and 2 s of it read free knee
/// flexion 4.44, 4.50 and 4.50° RMS, against 4.82° without it.
pub const RESTART_TILT_TAU_S: f64 = 0.25;

/// How long the quicker correction lasts after a restart, s.
pub const RESTART_FAST_S: f64 = 1.0;

/// Accelerometer readings whose norm is further than this from gravity (m/s²) do not
/// correct the tilt at all; closer ones correct it with a weight falling linearly from 1
/// at gravity to 0 here (a free fall, an impact or a swing says nothing of the vertical).
pub const TILT_ACCEL_BAND: f64 = 2.0;

/// Time constant of the compass's heading correction ([`OrientationFilter::correct_heading`]),
/// s: slow against a squat (a field distorted, or a tilt error turning the field's
/// horizontal part, for a second moves the heading by a twentieth of it), quick against
/// gyro drift (0.05°/s is held to 1°). Chosen by ablation on whole sessions and the real
/// trial (4, 10, 20 and 60 s; docs/estimator.md, "The compass").
pub const MAG_TAU_S: f64 = 20.0;

/// A compass reading is trusted only while its field's norm is within this fraction of the
/// reference's (docs/real-sensor-effects.md: disturbance declared beyond 10 %; tighter
/// here, because a distortion that moves the norm by 3 % can turn the horizontal part by a
/// few degrees).
pub const MAG_NORM_TOL: f64 = 0.03;

/// … and its dip within this of the reference's, degrees (the same source says 10°).
pub const MAG_DIP_TOL_DEG: f64 = 2.0;

/// A compass reference: the field as one sensor saw it at a standing, in the frame its
/// orientation shares with the chain (heading of the horizontal part, rad), with its norm
/// (µT) and dip below the horizontal (rad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MagReference {
    /// Heading of the field's horizontal part in the world frame, rad from +x.
    pub heading: f64,
    /// Field norm, µT.
    pub norm: f64,
    /// Dip below the horizontal, rad.
    pub dip: f64,
}

impl MagReference {
    /// The reference a world-frame field `b` (µT) gives; `None` if it has no usable
    /// horizontal part (under a twentieth of its norm) or is not finite.
    pub fn of_world_field(b: &Vector3<f64>) -> Option<MagReference> {
        let h = (b.x * b.x + b.y * b.y).sqrt();
        let n = b.norm();
        (n.is_finite() && n > 1e-6 && h > 0.05 * n).then(|| MagReference {
            heading: b.y.atan2(b.x),
            norm: n,
            dip: (-b.z).atan2(h),
        })
    }

    /// Whether a field `other` agrees with this reference in norm and dip
    /// ([`MAG_NORM_TOL`], [`MAG_DIP_TOL_DEG`]).
    pub fn agrees(&self, other: &MagReference) -> bool {
        (other.norm / self.norm - 1.0).abs() <= MAG_NORM_TOL
            && (other.dip - self.dip).abs() <= MAG_DIP_TOL_DEG.to_radians()
    }
}

/// A sensor's orientation `R_W←S` from its gyro and accelerometer alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientationFilter {
    q: UnitQuaternion<f64>,
    ready: bool,
    /// Set by [`restart_keeping_heading`](Self::restart_keeping_heading): the orientation
    /// whose heading the next first step keeps.
    keep_heading_of: Option<UnitQuaternion<f64>>,
    /// Time left at the restart's quicker gravity correction ([`RESTART_TILT_TAU_S`]), s.
    fast_left_s: f64,
}

impl Default for OrientationFilter {
    fn default() -> Self {
        OrientationFilter::new()
    }
}

impl OrientationFilter {
    /// A filter that takes its tilt from the first accelerometer reading it is given.
    pub const fn new() -> OrientationFilter {
        OrientationFilter {
            q: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(1.0, 0.0, 0.0, 0.0)),
            ready: false,
            keep_heading_of: None,
            fast_left_s: 0.0,
        }
    }

    /// Starts again from the next accelerometer reading's tilt, as a new filter does,
    /// but keeps the heading about the world's vertical that the orientation has now:
    /// after a gap in the data the tilt is taken afresh (the body moved meanwhile), while
    /// the heading, which gravity cannot give back, stays what the gyros had integrated,
    /// turned by `missed` (rad, a rotation vector in the sensor frame: the caller's
    /// estimate of the rotation in the gap; zero or non-finite for none). For
    /// [`RESTART_FAST_S`] after it the gravity correction is quicker
    /// ([`RESTART_TILT_TAU_S`]): one reading's tilt carries the body's acceleration at
    /// that instant (a swing, a heel strike). A filter without an orientation yet
    /// restarts as new.
    pub fn restart_keeping_heading(&mut self, missed: &Vector3<f64>) {
        let turn = if missed.iter().all(|x| x.is_finite()) {
            UnitQuaternion::from_scaled_axis(*missed)
        } else {
            UnitQuaternion::identity()
        };
        self.keep_heading_of = self.ready.then_some(self.q * turn);
        self.ready = false;
        self.fast_left_s = RESTART_FAST_S;
    }

    /// Whether the filter has an orientation (after its first step or a [`reset`](Self::reset)).
    pub fn ready(&self) -> bool {
        self.ready
    }

    /// Sets the orientation to `r` (`R_W←S`, a rotation matrix): e.g. what the chain
    /// says at a restart, so that both share a heading from there on.
    pub fn reset(&mut self, r: &Matrix3<f64>) {
        self.q = UnitQuaternion::from_matrix(r);
        self.ready = true;
        self.keep_heading_of = None;
    }

    /// One step of `dt` seconds with the bias-corrected gyro (rad/s) and the specific
    /// force (m/s²), both in the sensor frame. Non-finite inputs are ignored (the step
    /// only keeps the orientation).
    pub fn step(&mut self, gyro: &Vector3<f64>, accel: &Vector3<f64>, dt: f64) {
        let finite = gyro.iter().chain(accel.iter()).all(|x| x.is_finite()) && dt.is_finite();
        if !finite || dt < 0.0 {
            return;
        }
        let n = accel.norm();
        if !self.ready {
            if n < 1e-6 {
                return;
            }
            // The shortest rotation taking the measured up (sensor frame) onto world z.
            let up = accel / n;
            self.q = UnitQuaternion::rotation_between(&up, &Vector3::z()).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            });
            if let Some(old) = self.keep_heading_of.take() {
                // The turn about world z nearest to old · q⁻¹ (its twist about z): where
                // the two tilts agree it is that rotation exactly.
                let d = old * self.q.inverse();
                let psi = 2.0 * d.k.atan2(d.w);
                self.q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi) * self.q;
            }
            self.ready = true;
            return;
        }
        // The gyro first, so that the correction compares the measured vertical with the
        // estimate at the same instant (the other order lags by one step's rotation).
        self.q *= UnitQuaternion::from_scaled_axis(gyro * dt);
        let weight = (1.0 - (n - GRAVITY).abs() / TILT_ACCEL_BAND).clamp(0.0, 1.0);
        if weight > 0.0 && n > 1e-6 {
            // ω_c = k (â × v̂): turns the estimated up v̂ towards the measured â.
            let v = self.q.inverse_transform_vector(&Vector3::z());
            let tau = if self.fast_left_s > 0.0 {
                self.fast_left_s -= dt;
                RESTART_TILT_TAU_S
            } else {
                TILT_TAU_S
            };
            let wc = (weight / tau) * (accel / n).cross(&v);
            self.q *= UnitQuaternion::from_scaled_axis(wc * dt);
        }
        // (renormalised: the product of unit quaternions drifts off the unit sphere)
        self.q = UnitQuaternion::new_normalize(*self.q.quaternion());
    }

    /// The field `mag` (sensor frame, µT) in the world frame as this orientation sees it.
    pub fn world_field(&self, mag: &Vector3<f64>) -> Vector3<f64> {
        self.q.transform_vector(mag)
    }

    /// One step of the compass's heading correction over `dt` seconds: turns the
    /// orientation about the world's vertical towards the heading at which the field
    /// `mag` (sensor frame, µT) points as `reference` says, with the time constant
    /// [`MAG_TAU_S`]; the tilt is left alone. Skipped (returns `false`) unless the field
    /// agrees with `session` in norm and dip ([`MagReference::agrees`]), where `session`
    /// is this sensor's field at the session's first standing.
    pub fn correct_heading(
        &mut self,
        mag: &Vector3<f64>,
        reference: &MagReference,
        session: &MagReference,
        dt: f64,
    ) -> bool {
        if !self.ready || !dt.is_finite() || dt <= 0.0 {
            return false;
        }
        let Some(now) = MagReference::of_world_field(&self.world_field(mag)) else {
            return false;
        };
        if !session.agrees(&now) {
            return false;
        }
        let e = (reference.heading - now.heading + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), e * (dt / MAG_TAU_S));
        self.q = UnitQuaternion::new_normalize(*(turn * self.q).quaternion());
        true
    }

    /// The orientation `R_W←S`.
    pub fn rotation(&self) -> Matrix3<f64> {
        self.q.to_rotation_matrix().into_inner()
    }

    /// The world's vertical (+z, up) in the sensor frame (unit vector).
    pub fn up_in_sensor(&self) -> Vector3<f64> {
        self.q.inverse_transform_vector(&Vector3::z())
    }
}

/// The rotation vector (unit axis × angle, rad, the angle in [0, π]) of a rotation matrix,
/// finite for every rotation. nalgebra's `Rotation3::scaled_axis` takes the angle as the
/// arccosine of (trace − 1)/2, which is NaN when rounding lifts the trace of a rotation
/// near the identity above 3 (nalgebra issue #793, open); there this goes through the
/// quaternion, whose angle is an arctangent. Where nalgebra's is finite it is returned
/// as is, so that the simulator's sessions stay bit for bit those the published figures
/// were measured on (`crates/sim/tests/unchanged.rs`).
pub fn rotation_vector(r: &Matrix3<f64>) -> Vector3<f64> {
    let m = nalgebra::Rotation3::from_matrix_unchecked(*r);
    let v = m.scaled_axis();
    if v.iter().all(|x| x.is_finite()) {
        v
    } else {
        UnitQuaternion::from_rotation_matrix(&m).scaled_axis()
    }
}

/// The angle between two directions (unit vectors or not), rad, in [0, π].
pub fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    // atan2 of |a × b| and a·b: accurate at small angles, unlike acos.
    a.cross(b).norm().atan2(a.dot(b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn a_restart_keeping_heading_takes_the_new_tilt_and_the_old_heading() {
        let rz = |deg: f64| Rotation3::from_axis_angle(&Vector3::z_axis(), deg.to_radians());
        let ry = |deg: f64| Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians());
        let mut f = OrientationFilter::new();
        f.reset(&(rz(40.0) * ry(20.0)).into_inner());
        f.restart_keeping_heading(&Vector3::zeros());
        assert!(!f.ready());
        // the body moved during the gap: now pitched 25°, same heading
        let now = rz(40.0) * ry(25.0);
        let accel = now.inverse() * Vector3::new(0.0, 0.0, GRAVITY);
        f.step(&Vector3::zeros(), &accel, 0.005);
        assert!(f.ready());
        let err = (f.rotation() - now.into_inner()).norm();
        assert!(err < 1e-9, "{err}");
        // a new filter's heading is whatever the shortest tilt gives: 0 here, not 40°
        let mut g = OrientationFilter::new();
        g.step(&Vector3::zeros(), &accel, 0.005);
        let r = g.rotation();
        assert!(r[(1, 0)].atan2(r[(0, 0)]).abs() < 1e-9);
        // the rotation the gap missed turns the kept heading: 30° about the sensor's z,
        // here the world's vertical turned by the 25° pitch, of which the heading keeps
        // the twist about world z
        let mut m = OrientationFilter::new();
        m.reset(&(rz(40.0) * ry(25.0)).into_inner());
        let missed = Vector3::z() * 30f64.to_radians();
        m.restart_keeping_heading(&missed);
        m.step(&Vector3::zeros(), &accel, 0.005);
        let turned = (rz(40.0) * ry(25.0) * Rotation3::from_scaled_axis(missed)).into_inner();
        let heading = |r: &Matrix3<f64>| {
            // (the twist about world z of r against the 25° pitch)
            let d = UnitQuaternion::from_matrix(r) * UnitQuaternion::from(ry(25.0)).inverse();
            (2.0 * d.k.atan2(d.w)).to_degrees()
        };
        let (got, want) = (heading(&m.rotation()), heading(&turned));
        assert!(
            (got - want).abs() < 1e-6 && (want - 40.0).abs() > 20.0,
            "{got} {want}"
        );
        assert!((m.up_in_sensor() - now.inverse() * Vector3::z()).norm() < 1e-9);
        // a non-finite estimate of the missed rotation is taken as none
        let mut nan = OrientationFilter::new();
        nan.reset(&(rz(40.0) * ry(20.0)).into_inner());
        nan.restart_keeping_heading(&Vector3::new(f64::NAN, 0.0, 1.0));
        nan.step(&Vector3::zeros(), &accel, 0.005);
        assert!((nan.rotation() - now.into_inner()).norm() < 1e-9);
        // without an orientation to keep, the restart is a new filter's
        let mut h = OrientationFilter::new();
        h.restart_keeping_heading(&Vector3::zeros());
        h.step(&Vector3::zeros(), &accel, 0.005);
        assert_eq!(h.rotation(), g.rotation());
    }

    #[test]
    fn rotation_vectors_are_finite_where_the_trace_rounds_above_three() {
        // a 1e-8 rad turn about z whose diagonal rounded up: (trace − 1)/2 = 1 + 2⁻⁵², where
        // `Rotation3::scaled_axis` is NaN (nalgebra #793)
        let e = 1.0 + f64::EPSILON;
        let r = Matrix3::new(e, -1e-8, 0.0, 1e-8, e, 0.0, 0.0, 0.0, e);
        assert!(
            Rotation3::from_matrix_unchecked(r).scaled_axis()[2].is_nan(),
            "nalgebra #793 fixed? then rotation_vector may call it alone"
        );
        let v = rotation_vector(&r);
        assert!(v.iter().all(|x| x.is_finite()), "{v}");
        assert!((v - Vector3::new(0.0, 0.0, 1e-8)).norm() < 1e-12, "{v}");
        // and exact elsewhere: 170° about an oblique axis, the identity
        let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
        let big = Rotation3::from_scaled_axis(axis * 170f64.to_radians()).into_inner();
        assert!((rotation_vector(&big) - axis * 170f64.to_radians()).norm() < 1e-12);
        assert_eq!(rotation_vector(&Matrix3::identity()), Vector3::zeros());
    }

    #[test]
    fn takes_its_tilt_from_gravity_and_tracks_a_rotation() {
        let mut f = OrientationFilter::new();
        // a sensor pitched 30° about y, still
        let r0 = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_6)
            .into_inner();
        let g = r0.transpose() * Vector3::new(0.0, 0.0, GRAVITY);
        f.step(&Vector3::zeros(), &g, 0.005);
        assert!(angle_between(&f.up_in_sensor(), &g) < 1e-9);
        // turning at 1 rad/s about the sensor's x for 1 s with exact signals: the tilt
        // follows the true one within a fraction of a degree
        let w = Vector3::new(1.0, 0.0, 0.0);
        let mut r = r0;
        for _ in 0..200 {
            r *= Rotation3::from_scaled_axis(w * 0.005).into_inner();
            let a = r.transpose() * Vector3::new(0.0, 0.0, GRAVITY);
            f.step(&w, &a, 0.005);
        }
        let truth = r.transpose() * Vector3::z();
        let e = angle_between(&f.up_in_sensor(), &truth);
        assert!(e < 1e-3, "{e}");
    }

    #[test]
    fn gravity_pulls_a_wrong_tilt_back_with_its_time_constant() {
        let mut f = OrientationFilter::new();
        let wrong = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.2).into_inner();
        f.reset(&wrong);
        let g = Vector3::new(0.0, 0.0, GRAVITY);
        let e0 = angle_between(&f.up_in_sensor(), &g);
        for _ in 0..(TILT_TAU_S / 0.005) as usize {
            f.step(&Vector3::zeros(), &g, 0.005);
        }
        let e1 = angle_between(&f.up_in_sensor(), &g);
        // one time constant: e^-1 of the error left (small-angle dynamics)
        assert!((e1 / e0 - (-1.0f64).exp()).abs() < 0.03, "{e0} -> {e1}");
        // a free fall does not correct it
        let before = f.up_in_sensor();
        for _ in 0..100 {
            f.step(&Vector3::zeros(), &Vector3::new(0.0, 0.0, 0.3), 0.005);
        }
        assert!(angle_between(&f.up_in_sensor(), &before) < 1e-12);
    }

    #[test]
    fn the_compass_holds_the_heading_and_refuses_a_distorted_field() {
        let earth = Vector3::new(20.0, 5.0, -45.0);
        let reference = MagReference::of_world_field(&earth).unwrap();
        let truth = Rotation3::from_euler_angles(0.1, -0.2, 0.7).into_inner();
        let mag = truth.transpose() * earth;
        let g = truth.transpose() * Vector3::new(0.0, 0.0, GRAVITY);
        // 10° of heading off: one time constant leaves e^-1 of it
        let mut f = OrientationFilter::new();
        let off = Rotation3::from_axis_angle(&Vector3::z_axis(), 10f64.to_radians()).into_inner();
        f.reset(&(off * truth));
        let yaw = |f: &OrientationFilter| {
            let d = f.rotation() * truth.transpose();
            d[(1, 0)].atan2(d[(0, 0)])
        };
        let e0 = yaw(&f);
        for _ in 0..(MAG_TAU_S / 0.005) as usize {
            f.step(&Vector3::zeros(), &g, 0.005);
            assert!(f.correct_heading(&mag, &reference, &reference, 0.005));
        }
        let e1 = yaw(&f);
        assert!((e1 / e0 - (-1.0f64).exp()).abs() < 0.02, "{e0} -> {e1}");
        // the tilt is not touched
        assert!(angle_between(&f.up_in_sensor(), &g) < 1e-6);
        // a field 5 % stronger, or dipping 3° more, is refused and moves nothing
        let stronger = mag * 1.05;
        let before = f.rotation();
        assert!(!f.correct_heading(&stronger, &reference, &reference, 0.005));
        let tilted = Rotation3::from_axis_angle(&Vector3::y_axis(), 3f64.to_radians()) * earth;
        assert!(!f.correct_heading(&(truth.transpose() * tilted), &reference, &reference, 0.005));
        assert_eq!(f.rotation(), before);
        // a vertical field has no heading
        assert!(MagReference::of_world_field(&Vector3::new(0.0, 0.0, -50.0)).is_none());
    }

    #[test]
    fn non_finite_inputs_keep_the_orientation() {
        let mut f = OrientationFilter::new();
        f.step(&Vector3::zeros(), &Vector3::new(0.0, 0.0, GRAVITY), 0.005);
        let r = f.rotation();
        f.step(&Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::z(), 0.005);
        f.step(
            &Vector3::zeros(),
            &Vector3::new(0.0, f64::INFINITY, 0.0),
            0.005,
        );
        assert_eq!(f.rotation(), r);
    }
}
