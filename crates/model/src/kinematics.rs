//! The 7-DoF leg chain (algorithm.md §1) and the prediction of each sensor's gyro and
//! specific force (§3), written directly in the contract's anatomical frames
//! (interfaces.md §1: x anterior, y left, z up).
//!
//! # Coordinates
//!
//! Internally the chain uses the *joint coordinates* `q` of algorithm.md §1.3: radians,
//! `anatomical angle = s_i · q_i` with `s = (+1, +1, +1, −1, +1, +1, +1)`, so only the knee's
//! sign differs from the contract's `knee_flexion`. Each joint `i` rotates its child frame
//! about a fixed coordinate axis `a_i` of its parent frame, `R_parent←child = Rot(a_i, q_i)`:
//!
//! | joint | right leg axis | left leg axis | contract factor (right) |
//! |---|---|---|---|
//! | 1 ankle IR | +z | −z | Rz(ankle_internal_rotation) |
//! | 2 ankle add | −x | +x | Rx(−ankle_adduction) |
//! | 3 ankle flex | +y | +y | Ry(ankle_flexion) |
//! | 4 knee | +y | +y | Ry(−knee_flexion) |
//! | 5 hip flex | +y | +y | Ry(hip_flexion) |
//! | 6 hip add | −x | +x | Rx(−hip_adduction) |
//! | 7 hip IR | −z | +z | Rz(−hip_internal_rotation) |
//!
//! This is the contract's formula for each leg (the left leg negates every rotation about x
//! and z) and, up to the constant rotation `M` of algorithm.md §0, exactly the DH table of
//! §1.2 (checked in the tests). Segment origins: ankle centre at the world origin, knee at
//! `tibia_length · z_shank`, hip at `thigh_length · z_thigh` above the knee.
//!
//! # Signals
//!
//! Angular velocity, angular acceleration and the linear acceleration of each segment's
//! origin are propagated joint by joint in world coordinates; a sensor reads
//! `gyro = R_S←W ω` (rad/s) and `accel = R_S←W (a − g)` (m/s², specific force), with
//! `g = (0, 0, −9.80665)` m/s².

use nalgebra::{Matrix3, Vector3};

/// Standard gravity, m/s² (algorithm.md §0.8).
pub const GRAVITY: f64 = 9.80665;

/// Number of joint coordinates of the chain.
pub const N_JOINTS: usize = 7;

/// Anatomical sign of each joint coordinate: `contract angle = SIGNS[i] · q[i]`.
pub const SIGNS: [f64; N_JOINTS] = [1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0];

/// The squatting leg.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    /// Right leg (+y = left is medial).
    Right,
    /// Left leg (+y = left is lateral).
    Left,
}

impl Side {
    /// +1 for the right leg, −1 for the left: the sign of the medial direction along +y.
    pub fn medial_sign(self) -> f64 {
        match self {
            Side::Right => 1.0,
            Side::Left => -1.0,
        }
    }

    /// `"right"` or `"left"`.
    pub fn name(self) -> &'static str {
        match self {
            Side::Right => "right",
            Side::Left => "left",
        }
    }
}

/// A coordinate axis with a sign: rotations about it are cheap and exact.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Axis {
    /// 0 = x, 1 = y, 2 = z.
    pub index: usize,
    /// +1 or −1.
    pub sign: i8,
}

impl Axis {
    const fn new(index: usize, sign: i8) -> Axis {
        Axis { index, sign }
    }

    /// The unit vector of the axis.
    pub fn unit(self) -> Vector3<f64> {
        let mut v = Vector3::zeros();
        v[self.index] = self.sign as f64;
        v
    }

    /// Rotation by `angle` (rad) about this axis (right-hand rule).
    pub fn rotation(self, angle: f64) -> Matrix3<f64> {
        let (s, c) = (self.sign as f64 * angle).sin_cos();
        match self.index {
            0 => Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c),
            1 => Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c),
            _ => Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
        }
    }
}

/// Joint axes of the right leg, in the parent frame (see the module table).
pub const RIGHT_AXES: [Axis; N_JOINTS] = [
    Axis::new(2, 1),
    Axis::new(0, -1),
    Axis::new(1, 1),
    Axis::new(1, 1),
    Axis::new(1, 1),
    Axis::new(0, -1),
    Axis::new(2, -1),
];

/// Joint axes of the left leg, in the parent frame: rotations about x and z negated.
pub const LEFT_AXES: [Axis; N_JOINTS] = [
    Axis::new(2, -1),
    Axis::new(0, 1),
    Axis::new(1, 1),
    Axis::new(1, 1),
    Axis::new(1, 1),
    Axis::new(0, 1),
    Axis::new(2, 1),
];

/// Axes of the knee's secondary rotations, in the shank frame at the knee, applied before
/// flexion (foot-up order of Grood & Suntay 1983: tibial axial rotation about the tibia's
/// long axis, then ab/adduction about the floating axis, then flexion about the femoral
/// axis): right leg `−z` (coordinate = tibial internal rotation) and `−x` (coordinate =
/// knee adduction, varus); left leg `+z`, `+x`. So `R_shank←thigh = Rot(−z, IR)·Rot(−x, Add)·
/// Rot(axis, q₄)`, i.e. `R_thigh←shank = Rot(axis, −q₄)·Rx(Add)·Rz(IR)` for the right leg:
/// flexion femur-fixed first, internal rotation tibia-fixed last.
pub fn knee_secondary_axes(side: Side) -> [Axis; 2] {
    match side {
        Side::Right => [Axis::new(2, -1), Axis::new(0, -1)],
        Side::Left => [Axis::new(2, 1), Axis::new(0, 1)],
    }
}

/// Joint axes for a leg.
pub fn axes(side: Side) -> &'static [Axis; N_JOINTS] {
    match side {
        Side::Right => &RIGHT_AXES,
        Side::Left => &LEFT_AXES,
    }
}

/// How a sensor sits on its segment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mount {
    /// Rotation taking sensor-frame vectors into the segment's anatomical frame
    /// (`R_seg←S`, interfaces.md §3 `orientation`).
    pub rotation: Matrix3<f64>,
    /// Sensor position in the segment's anatomical frame, metres, from the ankle centre
    /// (tibia), the knee centre (thigh) or the hip centre (back).
    pub position: Vector3<f64>,
}

/// The body measures and sensor placements the kinematics need.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LegModel {
    /// The squatting leg.
    pub side: Side,
    /// Ankle centre to knee centre, metres.
    pub tibia_length: f64,
    /// Knee centre to hip centre, metres.
    pub thigh_length: f64,
    /// Knee centre in the shank frame relative to `tibia_length · z`, metres: the `Y_r3`,
    /// `Z_r3` parameters of the sensitivity study (x = anterior, y = left); zero nominally.
    pub knee_offset: [f64; 2],
    /// Hip centre in the thigh frame relative to `thigh_length · z`, metres (`Y_r4`, `Z_r4`).
    pub hip_offset: [f64; 2],
    /// Knee flexion axis, unit vector in the shank frame: `+y` for the ideal medio-lateral
    /// hinge of algorithm.md §1; an identified functional axis may be oblique. Joint 4
    /// rotates the thigh about it (positive = hyperextension, as for `+y`).
    pub knee_axis: Vector3<f64>,
    /// Tibia, thigh and back sensor mounts.
    pub mounts: [Mount; 3],
}

impl LegModel {
    /// Knee centre relative to the ankle centre, shank frame, metres.
    pub fn knee_vector(&self) -> Vector3<f64> {
        Vector3::new(self.knee_offset[0], self.knee_offset[1], self.tibia_length)
    }

    /// Hip centre relative to the knee centre, thigh frame, metres.
    pub fn hip_vector(&self) -> Vector3<f64> {
        Vector3::new(self.hip_offset[0], self.hip_offset[1], self.thigh_length)
    }
}

/// Kinematic state of a frame moving with a segment, in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameState {
    /// Orientation `R_W←frame`.
    pub rotation: Matrix3<f64>,
    /// Angular velocity, rad/s, world coordinates.
    pub omega: Vector3<f64>,
    /// Angular acceleration, rad/s², world coordinates.
    pub alpha: Vector3<f64>,
    /// Position of the frame's origin, metres, world.
    pub position: Vector3<f64>,
    /// Linear acceleration of the origin (gravity not included), m/s², world.
    pub accel: Vector3<f64>,
}

impl FrameState {
    /// The fixed base (the foot): world orientation, at rest, origin at the ankle centre.
    pub fn base() -> FrameState {
        FrameState {
            rotation: Matrix3::identity(),
            omega: Vector3::zeros(),
            alpha: Vector3::zeros(),
            position: Vector3::zeros(),
            accel: Vector3::zeros(),
        }
    }

    /// The child frame after a revolute joint about `axis` (parent coordinates) at this
    /// frame's origin, with joint angle `q` (rad), rate `qd` (rad/s), acceleration `qdd` (rad/s²).
    #[inline(always)]
    pub fn rotate(&self, axis: Axis, q: f64, qd: f64, qdd: f64) -> FrameState {
        let u = self.rotation.column(axis.index) * axis.sign as f64;
        // `R · Rot(axis, q)` mixes only the other two columns i, j (cyclic after the axis):
        // i' = c·i + s·j, j' = c·j − s·i (exactly the product's terms, without the zeros).
        let (s, c) = (axis.sign as f64 * q).sin_cos();
        let (i, j) = ((axis.index + 1) % 3, (axis.index + 2) % 3);
        let mut rotation = self.rotation;
        let (ci, cj) = (self.rotation.column(i), self.rotation.column(j));
        rotation.set_column(i, &(ci * c + cj * s));
        rotation.set_column(j, &(cj * c - ci * s));
        FrameState {
            rotation,
            omega: self.omega + u * qd,
            alpha: self.alpha + u * qdd + self.omega.cross(&u) * qd,
            position: self.position,
            accel: self.accel,
        }
    }

    /// The child frame after a revolute joint about the unit vector `u` (parent
    /// coordinates), angle `q` (rad), rate `qd` (rad/s), acceleration `qdd` (rad/s²).
    #[inline]
    pub fn rotate_about(&self, u: &Vector3<f64>, q: f64, qd: f64, qdd: f64) -> FrameState {
        let uw = self.rotation * u;
        let rot = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(*u), q);
        FrameState {
            rotation: self.rotation * rot.matrix(),
            omega: self.omega + uw * qd,
            alpha: self.alpha + uw * qdd + self.omega.cross(&uw) * qd,
            position: self.position,
            accel: self.accel,
        }
    }

    /// The same rigid body's frame moved to `offset` (metres, this frame's coordinates).
    #[inline]
    pub fn translate(&self, offset: &Vector3<f64>) -> FrameState {
        let r = self.rotation * offset;
        FrameState {
            position: self.position + r,
            accel: self.accel + self.alpha.cross(&r) + self.omega.cross(&self.omega.cross(&r)),
            ..*self
        }
    }

    /// Gyro (rad/s) and specific force (m/s²) of a sensor mounted on this frame's body,
    /// both in the sensor frame.
    #[inline]
    pub fn sensor_signals(&self, mount: &Mount) -> ImuSignals {
        let at = self.translate(&mount.position);
        let to_sensor = (self.rotation * mount.rotation).transpose();
        let f = at.accel + Vector3::new(0.0, 0.0, GRAVITY);
        ImuSignals {
            gyro: to_sensor * self.omega,
            accel: to_sensor * f,
        }
    }
}

/// The rotation axis of a revolute joint, in the parent frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointAxis {
    /// A coordinate axis ([`FrameState::rotate`]).
    Coord(Axis),
    /// A unit vector ([`FrameState::rotate_about`]).
    Unit(Vector3<f64>),
}

impl JointAxis {
    /// The knee's flexion axis of `model`: the coordinate axis for the ideal `+y`.
    pub fn knee(model: &LegModel) -> JointAxis {
        if model.knee_axis == Vector3::y() {
            JointAxis::Coord(axes(model.side)[3])
        } else {
            JointAxis::Unit(model.knee_axis)
        }
    }

    /// The child frame after this joint: exactly [`FrameState::rotate`] or
    /// [`FrameState::rotate_about`].
    #[inline(always)]
    pub fn apply(&self, f: &FrameState, q: f64, qd: f64, qdd: f64) -> FrameState {
        match self {
            JointAxis::Coord(a) => f.rotate(*a, q, qd, qdd),
            JointAxis::Unit(u) => f.rotate_about(u, q, qd, qdd),
        }
    }

    /// The axis in world coordinates when the parent frame is `f`.
    #[inline]
    fn world(&self, f: &FrameState) -> Vector3<f64> {
        match self {
            JointAxis::Coord(a) => f.rotation.column(a.index) * a.sign as f64,
            JointAxis::Unit(u) => f.rotation * u,
        }
    }
}

/// Sensor signals after `N` revolute joints at one point and their exact derivatives with
/// respect to each joint's angle, rate and acceleration ([`signals_jacobian`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalJacobian<const N: usize> {
    /// The frame after the last joint.
    pub frame: FrameState,
    /// Gyro (rad/s) then specific force (m/s²), sensor frame.
    pub signals: [f64; 6],
    /// Each joint's axis, world coordinates.
    pub axes: [Vector3<f64>; N],
    /// `cols[j][d]`: derivative of `signals` with respect to joint `j`'s angle (`d = 0`,
    /// per rad), rate (`d = 1`, per rad/s) and acceleration (`d = 2`, per rad/s²).
    pub cols: [[[f64; 6]; 3]; N],
}

/// Sensor signals of `mount` on the body reached from `base` by the joints `axes` (all
/// rotating about `base`'s origin, in order), with joint states `s[j] = (q, q̇, q̈)` (rad,
/// rad/s, rad/s²), and their Jacobian in closed form. `base` is a fixed input (its own
/// motion does not depend on these joints), e.g. the shank frame moved to the knee.
///
/// With `u_j` the axis of joint `j`, `ω_j`, `α_j` the angular velocity and acceleration
/// after it, `ω`, `α` those of the body, `r` the sensor's lever arm and `S = R M` its
/// orientation, all in sensor coordinates (`Sᵀ·`, where `r = Mᵀ p` is constant):
/// - `∂/∂q̈_j`: `α += u_j`, so `∂acc = u_j × r`, `∂gyro = 0`;
/// - `∂/∂q̇_j`: `∂ω = u_j`, `∂α = ω_{j−1} × u_j + u_j × (ω − ω_j)`;
/// - `∂/∂q_j`: the body and the sensor frame turn about `u_j`, so in sensor coordinates
///   only the world-fixed parts turn, by `−u_j × v`: `∂ω = −u_j × ω_j`,
///   `∂α = −u_j × α_j + ∂ω × (ω − ω_j)` (the `ω_j` inside `α − α_j`), and the origin's
///   `a + g` by `−u_j × (a + g)`.
#[inline(always)]
pub fn signals_jacobian<const N: usize>(
    base: &FrameState,
    axes: &[JointAxis; N],
    s: &[[f64; 3]; N],
    mount: &Mount,
) -> SignalJacobian<N> {
    let z = Vector3::zeros();
    let mut u = [z; N];
    let mut w_after = [z; N];
    let mut a_after = [z; N];
    let mut f = *base;
    for j in 0..N {
        u[j] = axes[j].world(&f);
        f = axes[j].apply(&f, s[j][0], s[j][1], s[j][2]);
        w_after[j] = f.omega;
        a_after[j] = f.alpha;
    }
    // In the sensor frame (cross products commute with rotations) the lever arm is the
    // constant `r = Mᵀ p`; turning joint j turns the body and the sensor frame, so only the
    // world-fixed parts change there, by `−u_j × v`: `ω_j`, `α_j`, the origin's `a + g`,
    // and `ω_j` inside `α − α_j = (body-fixed) + ω_j × (ω − ω_j)`.
    let st = (f.rotation * mount.rotation).transpose();
    let r = mount.rotation.transpose() * mount.position;
    let w = st * f.omega;
    let al = st * f.alpha;
    let f0 = st * (f.accel + Vector3::new(0.0, 0.0, GRAVITY));
    let wr = w.cross(&r);
    let force = f0 + al.cross(&r) + w.cross(&wr);
    let col = |g: Vector3<f64>, a: Vector3<f64>| [g.x, g.y, g.z, a.x, a.y, a.z];
    let mut cols = [[[0.0; 6]; 3]; N];
    let mut wb = st * base.omega; // ω before joint j
    for j in 0..N {
        let uj = st * u[j];
        let wj = st * w_after[j];
        let aj = st * a_after[j];
        let dw_rel = w - wj;
        let ur = uj.cross(&r);
        let wur = w.cross(&ur);
        // angle
        let dw = -uj.cross(&wj);
        let dal = dw.cross(&dw_rel) - uj.cross(&aj);
        let df = dal.cross(&r) + dw.cross(&wr) + w.cross(&dw.cross(&r)) - uj.cross(&f0);
        cols[j][0] = col(dw, df);
        // rate
        let dal = wb.cross(&uj) + uj.cross(&dw_rel);
        let df = dal.cross(&r) + uj.cross(&wr) + wur;
        cols[j][1] = col(uj, df);
        // acceleration
        cols[j][2] = col(z, ur);
        wb = wj;
    }
    let (gyro, acc) = (w, force);
    SignalJacobian {
        frame: f,
        signals: col(gyro, acc),
        axes: u,
        cols,
    }
}

/// Derivative of [`pelvis_heading`] when the frame turns about the world axis `u` (rad/rad).
#[inline]
pub fn pelvis_heading_derivative(pelvis: &FrameState, u: &Vector3<f64>) -> f64 {
    let c = pelvis.rotation.column(0);
    let d = u.cross(&c.into_owned());
    (c[0] * d[1] - c[1] * d[0]) / (c[0] * c[0] + c[1] * c[1])
}

/// What one IMU reads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSignals {
    /// Angular velocity in the sensor frame, rad/s.
    pub gyro: Vector3<f64>,
    /// Specific force in the sensor frame, m/s².
    pub accel: Vector3<f64>,
}

/// Frames of the three segments for a full joint state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChainState {
    /// Shank frame, origin at the ankle centre.
    pub shank: FrameState,
    /// Thigh frame, origin at the knee centre.
    pub thigh: FrameState,
    /// Pelvis frame, origin at the hip centre.
    pub pelvis: FrameState,
}

/// Joint-space state: angles (rad), rates (rad/s), accelerations (rad/s²) in joint
/// coordinates `q` (module docs), plus the knee's secondary rotations.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct JointState {
    /// Joint coordinates, rad.
    pub q: [f64; N_JOINTS],
    /// Their rates, rad/s.
    pub qd: [f64; N_JOINTS],
    /// Their accelerations, rad/s².
    pub qdd: [f64; N_JOINTS],
    /// Knee secondary rotations (tibial internal rotation, knee adduction), rad, about
    /// [`knee_secondary_axes`]; zero for a hinge knee.
    pub knee2: [f64; 2],
    /// Their rates, rad/s.
    pub knee2d: [f64; 2],
    /// Their accelerations, rad/s².
    pub knee2dd: [f64; 2],
}

impl JointState {
    /// Converts contract angles (rad, rad/s, rad/s²) into joint coordinates.
    pub fn from_anatomical(
        angles: &[f64; N_JOINTS],
        rates: &[f64; N_JOINTS],
        accels: &[f64; N_JOINTS],
    ) -> JointState {
        let mut s = JointState::default();
        for i in 0..N_JOINTS {
            s.q[i] = SIGNS[i] * angles[i];
            s.qd[i] = SIGNS[i] * rates[i];
            s.qdd[i] = SIGNS[i] * accels[i];
        }
        s
    }
}

/// Shank frame (at the ankle) from the base.
#[inline]
pub fn shank_frame(side: Side, q: &[f64; 3], qd: &[f64; 3], qdd: &[f64; 3]) -> FrameState {
    let a = axes(side);
    FrameState::base()
        .rotate(a[0], q[0], qd[0], qdd[0])
        .rotate(a[1], q[1], qd[1], qdd[1])
        .rotate(a[2], q[2], qd[2], qdd[2])
}

/// Thigh frame (at the knee) from the shank frame (at the ankle), hinge knee.
#[inline]
pub fn thigh_frame(model: &LegModel, shank: &FrameState, q: f64, qd: f64, qdd: f64) -> FrameState {
    let at_knee = shank.translate(&model.knee_vector());
    flex(model, &at_knee, q, qd, qdd)
}

/// Thigh frame (at the knee) from the shank frame (at the ankle) for a knee with secondary
/// rotations `s2 = [(IR, rate, accel), (Add, rate, accel)]` (rad, rad/s, rad/s²) about
/// [`knee_secondary_axes`] before the flexion `q` about the model's knee axis.
#[inline]
pub fn thigh_frame_gs(
    model: &LegModel,
    shank: &FrameState,
    q: [f64; 3],
    s2: [[f64; 3]; 2],
) -> FrameState {
    let a = knee_secondary_axes(model.side);
    let at_knee = shank
        .translate(&model.knee_vector())
        .rotate(a[0], s2[0][0], s2[0][1], s2[0][2])
        .rotate(a[1], s2[1][0], s2[1][1], s2[1][2]);
    flex(model, &at_knee, q[0], q[1], q[2])
}

#[inline]
fn flex(model: &LegModel, at_knee: &FrameState, q: f64, qd: f64, qdd: f64) -> FrameState {
    if model.knee_axis == Vector3::y() {
        at_knee.rotate(axes(model.side)[3], q, qd, qdd)
    } else {
        at_knee.rotate_about(&model.knee_axis, q, qd, qdd)
    }
}

/// The contract's `knee_flexion` (rad) for joint coordinate `q4` (rad): the first angle
/// of the decomposition `R_shank←thigh = Ry(−knee_flexion) · Rx(·) · Rz(·)` of the rotation
/// about the model's knee axis (interfaces.md §1); exactly `−q4` for the ideal axis.
pub fn knee_flexion(model: &LegModel, q4: f64) -> f64 {
    knee_flexion_gs(model, q4, [0.0; 2])
}

/// `R_shank←thigh` for flexion coordinate `q4` and secondary rotations `s2` (rad).
pub fn knee_rotation(model: &LegModel, q4: f64, s2: [f64; 2]) -> Matrix3<f64> {
    let r = if model.knee_axis == Vector3::y() {
        Axis::new(1, 1).rotation(q4)
    } else {
        *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(model.knee_axis), q4)
            .matrix()
    };
    if s2 == [0.0; 2] {
        return r;
    }
    let a = knee_secondary_axes(model.side);
    a[0].rotation(s2[0]) * a[1].rotation(s2[1]) * r
}

/// The contract's `knee_flexion` (rad) for flexion coordinate `q4` and secondary rotations
/// `s2` (rad): the first angle of `R_shank←thigh = Ry(−knee_flexion)·Rx(·)·Rz(·)`.
pub fn knee_flexion_gs(model: &LegModel, q4: f64, s2: [f64; 2]) -> f64 {
    if model.knee_axis == Vector3::y() && s2 == [0.0; 2] {
        return -q4;
    }
    let m = knee_rotation(model, q4, s2);
    -m[(0, 2)].atan2(m[(2, 2)])
}

/// Contract angles (rad), their rates (rad/s) and accelerations (rad/s²) for a joint state:
/// `SIGNS · q` for all joints but the knee, whose angle is [`knee_flexion_gs`] (its rate and
/// acceleration by the chain rule, with directional central differences of the map).
pub fn contract_angles(
    model: &LegModel,
    s: &JointState,
) -> ([f64; N_JOINTS], [f64; N_JOINTS], [f64; N_JOINTS]) {
    let mut a: [f64; N_JOINTS] = std::array::from_fn(|i| SIGNS[i] * s.q[i]);
    let mut v: [f64; N_JOINTS] = std::array::from_fn(|i| SIGNS[i] * s.qd[i]);
    let mut acc: [f64; N_JOINTS] = std::array::from_fn(|i| SIGNS[i] * s.qdd[i]);
    if model.knee_axis != Vector3::y() || s.knee2 != [0.0; 2] || s.knee2d != [0.0; 2] {
        let f = |d: [f64; 3], e: f64| {
            knee_flexion_gs(
                model,
                s.q[3] + e * d[0],
                [s.knee2[0] + e * d[1], s.knee2[1] + e * d[2]],
            )
        };
        let vel = [s.qd[3], s.knee2d[0], s.knee2d[1]];
        let accel = [s.qdd[3], s.knee2dd[0], s.knee2dd[1]];
        let h = 1e-5;
        let (k0, kp, km) = (f(vel, 0.0), f(vel, h), f(vel, -h));
        a[3] = k0;
        v[3] = (kp - km) / (2.0 * h);
        acc[3] = (kp - 2.0 * k0 + km) / (h * h) + (f(accel, h) - f(accel, -h)) / (2.0 * h);
    }
    (a, v, acc)
}

/// Pelvis frame (at the hip) from the thigh frame (at the knee).
#[inline]
pub fn pelvis_frame(
    model: &LegModel,
    thigh: &FrameState,
    q: &[f64; 3],
    qd: &[f64; 3],
    qdd: &[f64; 3],
) -> FrameState {
    let a = axes(model.side);
    thigh
        .translate(&model.hip_vector())
        .rotate(a[4], q[0], qd[0], qdd[0])
        .rotate(a[5], q[1], qd[1], qdd[1])
        .rotate(a[6], q[2], qd[2], qdd[2])
}

fn three(v: &[f64; N_JOINTS], start: usize) -> [f64; 3] {
    [v[start], v[start + 1], v[start + 2]]
}

/// Forward kinematics of the whole chain.
pub fn chain(model: &LegModel, s: &JointState) -> ChainState {
    let shank = shank_frame(
        model.side,
        &three(&s.q, 0),
        &three(&s.qd, 0),
        &three(&s.qdd, 0),
    );
    let thigh = thigh_frame_gs(
        model,
        &shank,
        [s.q[3], s.qd[3], s.qdd[3]],
        [
            [s.knee2[0], s.knee2d[0], s.knee2dd[0]],
            [s.knee2[1], s.knee2d[1], s.knee2dd[1]],
        ],
    );
    let pelvis = pelvis_frame(
        model,
        &thigh,
        &three(&s.q, 4),
        &three(&s.qd, 4),
        &three(&s.qdd, 4),
    );
    ChainState {
        shank,
        thigh,
        pelvis,
    }
}

/// Predicted signals of the tibia, thigh and back sensors for a joint state.
pub fn sensor_signals(model: &LegModel, s: &JointState) -> [ImuSignals; 3] {
    let c = chain(model, s);
    [
        c.shank.sensor_signals(&model.mounts[0]),
        c.thigh.sensor_signals(&model.mounts[1]),
        c.pelvis.sensor_signals(&model.mounts[2]),
    ]
}

/// World pose of each sensor (orientation `R_W←S` and position, metres): used by the
/// simulator and the finite-difference tests.
pub fn sensor_poses(model: &LegModel, q: &[f64; N_JOINTS]) -> [(Matrix3<f64>, Vector3<f64>); 3] {
    sensor_poses_of(
        model,
        &JointState {
            q: *q,
            ..Default::default()
        },
    )
}

/// World pose of each sensor (orientation `R_W←S` and position, metres) for a joint state
/// (secondary knee rotations included).
pub fn sensor_poses_of(model: &LegModel, s: &JointState) -> [(Matrix3<f64>, Vector3<f64>); 3] {
    let c = chain(model, s);
    let pose = |f: &FrameState, m: &Mount| {
        (
            f.rotation * m.rotation,
            f.position + f.rotation * m.position,
        )
    };
    [
        pose(&c.shank, &model.mounts[0]),
        pose(&c.thigh, &model.mounts[1]),
        pose(&c.pelvis, &model.mounts[2]),
    ]
}

/// Joint coordinates whose chain has the given segment orientations (`R_W←shank`,
/// `R_W←thigh`, `R_W←pelvis`, the frames of [`chain`]): the seven coordinates plus the
/// knee's two secondary rotations, nine unknowns for nine orientation components, by
/// Newton steps from `guess` (rates and accelerations are not solved: they are those of
/// `guess`). Diagnosis (what a set of segment orientations says of the joints, e.g. the
/// orientations a sensor's soft-tissue artefact implies); `None` if it does not converge
/// to 1e-10 rad in 30 steps.
pub fn joint_state_of_segments(
    model: &LegModel,
    target: &[Matrix3<f64>; 3],
    guess: &JointState,
) -> Option<JointState> {
    use nalgebra::{SMatrix, SVector};
    let residual = |s: &JointState| -> SVector<f64, 9> {
        let c = chain(model, s);
        let mut r = SVector::<f64, 9>::zeros();
        for (k, f) in [c.shank, c.thigh, c.pelvis].iter().enumerate() {
            // sin(angle) · axis of the remaining rotation: 0 exactly at the solution.
            let d = target[k].transpose() * f.rotation;
            r[3 * k] = 0.5 * (d[(2, 1)] - d[(1, 2)]);
            r[3 * k + 1] = 0.5 * (d[(0, 2)] - d[(2, 0)]);
            r[3 * k + 2] = 0.5 * (d[(1, 0)] - d[(0, 1)]);
        }
        r
    };
    let nudge = |s: &JointState, i: usize, e: f64| {
        let mut s = *s;
        if i < N_JOINTS {
            s.q[i] += e;
        } else {
            s.knee2[i - N_JOINTS] += e;
        }
        s
    };
    let mut s = *guess;
    for _ in 0..30 {
        let r = residual(&s);
        if r.amax() < 1e-10 {
            return Some(s);
        }
        let h = 1e-7;
        let mut jac = SMatrix::<f64, 9, 9>::zeros();
        for i in 0..9 {
            let d = (residual(&nudge(&s, i, h)) - residual(&nudge(&s, i, -h))) / (2.0 * h);
            jac.set_column(i, &d);
        }
        let step = jac.lu().solve(&(-r))?;
        for i in 0..9 {
            s = nudge(&s, i, step[i]);
        }
    }
    (residual(&s).amax() < 1e-10).then_some(s)
}

/// The contract angles (rad) that segment orientations `R_W←shank`, `R_W←thigh`,
/// `R_W←pelvis` (the frames of [`chain`]) imply, in closed form: knee flexion as
/// [`knee_flexion_gs`] decomposes `R_shank←thigh`, the hip's three as the chain composes
/// `R_thigh←pelvis` from its axes; the ankle's three `NaN` (its rotation relative to a
/// foot that has no sensor). For the chain's own segments this is exactly
/// [`contract_angles`] of the knee and hip; for orientations measured segment by segment
/// (each sensor's own filter) it needs no fixed foot. No allocation.
pub fn segment_angles(side: Side, segs: &[Matrix3<f64>; 3]) -> [f64; N_JOINTS] {
    let mut out = [f64::NAN; N_JOINTS];
    let knee = segs[0].transpose() * segs[1];
    out[3] = -knee[(0, 2)].atan2(knee[(2, 2)]);
    let hip = segs[1].transpose() * segs[2];
    let a = axes(side);
    let q = tait_bryan(&hip, [a[4].index, a[5].index, a[6].index]);
    for k in 0..3 {
        out[4 + k] = SIGNS[4 + k] * q[k] * a[4 + k].sign as f64;
    }
    out
}

/// Angles `[α, β, γ]` (rad) with `r = R_i(α)·R_j(β)·R_k(γ)` about the principal axes
/// `[i, j, k]` (a permutation of x, y, z), β in [−π/2, π/2].
fn tait_bryan(r: &Matrix3<f64>, [i, j, k]: [usize; 3]) -> [f64; 3] {
    // parity of the permutation: +1 for x-y-z and its cyclic shifts
    let e = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let b = (e * r[(i, k)]).clamp(-1.0, 1.0).asin();
    let a = (-e * r[(j, k)]).atan2(r[(k, k)]);
    let c = (-e * r[(i, j)]).atan2(r[(i, i)]);
    [a, b, c]
}

/// Heading of the pelvis, rad: `atan2` of its anterior axis projected on the horizontal
/// plane (0 = facing +x). The virtual yaw sensor's measurement (algorithm.md §0.4).
pub fn pelvis_heading(pelvis: &FrameState) -> f64 {
    let fwd = pelvis.rotation.column(0);
    fwd[1].atan2(fwd[0])
}

/// Unit quaternion `[w, x, y, z]` to rotation matrix.
pub fn quat_to_matrix(q: [f64; 4]) -> Matrix3<f64> {
    let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[0], q[1], q[2], q[3],
    ));
    uq.to_rotation_matrix().into_inner()
}

/// Rotation matrix to unit quaternion `[w, x, y, z]` with `w ≥ 0`.
pub fn matrix_to_quat(r: &Matrix3<f64>) -> [f64; 4] {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(*r);
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// Skew-symmetric cross-product matrix `[v]×`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

#[cfg(test)]
mod tests;
