//! The types every imupose crate shares: which sensor ([`SensorId`]) and one raw inertial
//! sample ([`ImuSample`]). The recording reader, the simulator, the 3-Space driver, the
//! calibration protocol and the estimator all speak [`ImuSample`], so there is no
//! conversion between them. No dependencies.

/// The three body-worn sensors, in contract order (interfaces.md §2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SensorId {
    /// On the flat anteromedial tibial surface.
    Tibia = 0,
    /// On the anterior thigh, 10 cm above the patella.
    Thigh = 1,
    /// On the sacrum at S1; stands for the pelvis.
    Back = 2,
}

impl SensorId {
    /// All sensors in contract order.
    pub const ALL: [SensorId; 3] = [SensorId::Tibia, SensorId::Thigh, SensorId::Back];

    /// The contract's name: `tibia`, `thigh` or `back`.
    pub fn name(self) -> &'static str {
        match self {
            SensorId::Tibia => "tibia",
            SensorId::Thigh => "thigh",
            SensorId::Back => "back",
        }
    }

    /// The contract's name (same as [`SensorId::name`]).
    pub fn as_str(self) -> &'static str {
        self.name()
    }

    /// Parses a contract name.
    pub fn from_name(name: &str) -> Option<SensorId> {
        match name {
            "tibia" => Some(SensorId::Tibia),
            "thigh" => Some(SensorId::Thigh),
            "back" => Some(SensorId::Back),
            _ => None,
        }
    }

    /// Index 0, 1 or 2.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The sensor with index 0 (tibia), 1 (thigh) or 2 (back).
    pub fn from_index(i: usize) -> Option<SensorId> {
        SensorId::ALL.get(i).copied()
    }
}

impl std::fmt::Display for SensorId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not `tibia`, `thigh` or `back`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownSensor(pub String);

impl std::fmt::Display for UnknownSensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "unknown sensor name {:?} (expected tibia, thigh or back)",
            self.0
        )
    }
}

impl std::error::Error for UnknownSensor {}

impl std::str::FromStr for SensorId {
    type Err = UnknownSensor;
    fn from_str(s: &str) -> Result<SensorId, UnknownSensor> {
        SensorId::from_name(s).ok_or_else(|| UnknownSensor(s.to_string()))
    }
}

/// One raw inertial sample of one sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// Which sensor produced it.
    pub sensor: SensorId,
    /// Time in seconds on the session's clock (the host's monotonic clock since the
    /// driver's epoch for live data, the recording's clock in replay, the simulated
    /// session's clock for the simulator).
    pub time_s: f64,
    /// Angular velocity in the sensor frame, rad/s.
    pub gyro: [f64; 3],
    /// Specific force in the sensor frame, m/s² (reads +9.81 along up at rest).
    pub accel: [f64; 3],
    /// Magnetic flux density in the sensor frame, µT, when the sensor's compass is
    /// streamed or recorded (the optional `mag_*` columns of the raw recording); `None`
    /// otherwise. (The 3-Space reports gauss: 1 G = 100 µT.)
    pub mag: Option<[f64; 3]>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_indices_round_trip() {
        for (i, s) in SensorId::ALL.into_iter().enumerate() {
            assert_eq!(s.index(), i);
            assert_eq!(SensorId::from_index(i), Some(s));
            assert_eq!(s.name().parse::<SensorId>(), Ok(s));
            assert_eq!(s.to_string(), s.as_str());
        }
        assert_eq!(SensorId::from_index(3), None);
        let e = "knee".parse::<SensorId>().unwrap_err();
        assert!(e.to_string().contains("\"knee\""), "{e}");
    }
}
