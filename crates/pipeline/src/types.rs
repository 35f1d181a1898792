//! Sample and estimate types shared by the drivers, the estimator and the publishers.

pub use imupose_types::{ImuSample, SensorId, UnknownSensor};

/// The three joints, each estimated by its own filter (ankle → knee → hip).
pub const JOINT_NAMES: [&str; 3] = ["ankle", "knee", "hip"];

/// Which of the seven contract angles belong to each joint (ankle, knee, hip).
pub const JOINT_ANGLES: [std::ops::Range<usize>; 3] = [0..3, 3..4, 4..7];

/// The seven contract angles, in contract order (interfaces.md §1).
pub const ANGLE_NAMES: [&str; 7] = [
    "ankle_internal_rotation",
    "ankle_adduction",
    "ankle_flexion",
    "knee_flexion",
    "hip_flexion",
    "hip_adduction",
    "hip_internal_rotation",
];

/// One estimator step's output on the 200 Hz grid: what the publishers and writers see.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointFrame {
    /// Step number, from 0 at the start of the stream, +1 per 200 Hz step.
    pub seq: u64,
    /// Grid time in seconds on the session's clock.
    pub time_s: f64,
    /// The seven contract angles, degrees, contract order.
    pub angles_deg: [f64; 7],
    /// Their time derivatives, deg/s.
    pub velocities_deg_s: [f64; 7],
    /// Their second time derivatives, deg/s².
    pub accelerations_deg_s2: [f64; 7],
    /// Per sensor (tibia, thigh, back): true when the sensor had fresh data for this step;
    /// false when the step was bridged over a gap (the filter predicted without update).
    pub sensor_fresh: [bool; 3],
    /// Per joint (ankle, knee, hip): true when its filter and all filters upstream of it
    /// were updated with fresh data on this step (not gated, not clamped at a joint
    /// limit, angles within the anatomical limits, not re-acquiring after a gap); false
    /// marks its angles stale (held, not moving, when the inputs are stale).
    pub joint_fresh: [bool; 3],
    /// Per joint: false from [`crate::estimator::INVALID_AFTER_S`] (1 s) of stale inputs
    /// until the filter has re-acquired them, and for every joint while out of the model
    /// ([`JointFrame::in_model`]): its angles (numbers here) are not to be shown; the live
    /// stream sends them as `null`.
    pub joint_valid: [bool; 3],
    /// True once the estimator has found the first quiet standing (gyro biases measured,
    /// tilt aligned, filters restarted from the static pose); before that the angles rest
    /// on the uncorrected placement and are only indicative.
    pub settled: bool,
    /// False while the filters' innovations say the subject moves in a way the model does
    /// not describe (the foot off the ground: walking, turning, a stumble), from its
    /// detection until the next quiet standing restarts the filters; such frames' joints
    /// are neither fresh nor valid (the stream sends their angles as `null`).
    pub in_model: bool,
    /// Per joint (ankle, knee, hip): why it is not valid ([`JointFrame::joint_valid`]),
    /// [`NullReason::None`] when it is.
    pub null_reason: [NullReason; 3],
    /// Which estimate the frame carries: [`FrameMode::Chain`] (the fixed-foot chain's, in
    /// [`JointFrame::angles_deg`]) or [`FrameMode::Free`] (out of the model, the chain's
    /// angles not valid: [`JointFrame::free_angles_deg`] from each segment's own
    /// orientation).
    pub mode: FrameMode,
    /// The seven contract angles from the segments' own orientations (each sensor's 6-axis
    /// filter and its mount), degrees, contract order; `NaN` where they cannot be had (the
    /// ankle's three always: no foot sensor; every entry before the first quiet standing,
    /// and every entry in the model, where the chain's angles stand).
    pub free_angles_deg: [f64; 7],
}

/// What a [`JointFrame`]'s published angles come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FrameMode {
    /// The fixed-foot chain (the model holds, or its angles are simply not valid).
    #[default]
    Chain,
    /// Out of the model (walking, stepping): the angles between the segments' own
    /// orientations ([`JointFrame::free_angles_deg`]), knee and hip only.
    Free,
}

impl FrameMode {
    /// The stream's and the angle CSV's name: `chain` or `free`.
    pub fn as_str(self) -> &'static str {
        match self {
            FrameMode::Chain => "chain",
            FrameMode::Free => "free",
        }
    }
}

/// Why a joint's angles are not valid (sent as `null` on the stream).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NullReason {
    /// Valid.
    #[default]
    None,
    /// Its inputs have been stale for 1 s and are not re-acquired
    /// ([`crate::estimator::INVALID_AFTER_S`]).
    Stale,
    /// The motion is outside the leg model ([`JointFrame::in_model`] false).
    OutOfModel,
    /// The chain's angles disagree with its sensors' own orientations
    /// ([`crate::estimator::CONSISTENCY_TOL_DEG`]).
    Inconsistent,
    /// The filters restarted at a standing and are converging
    /// ([`crate::estimator::SETTLE_AFTER_RESTART_S`]).
    Settling,
}

impl NullReason {
    /// The stream's name of the reason (`null` for [`NullReason::None`] is the caller's).
    pub fn as_str(self) -> &'static str {
        match self {
            NullReason::None => "none",
            NullReason::Stale => "stale",
            NullReason::OutOfModel => "out_of_model",
            NullReason::Inconsistent => "inconsistent",
            NullReason::Settling => "settling",
        }
    }
}
