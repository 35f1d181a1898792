//! How a sensor moved on its segment in a plan session (a slip, a re-strap): what the
//! plan makes ([`crate::plan`]) and the realism applies ([`crate::realism`]), kept apart
//! from both so that neither imports the other for it.

use imupose_types::SensorId;

/// What moved a sensor on its segment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MountChangeKind {
    /// A slip during motion ([`crate::Activity::Slip`]).
    Slip,
    /// A re-strap while standing ([`crate::Activity::Restrap`]).
    Restrap,
}

impl MountChangeKind {
    /// "slip" or "restrap".
    pub fn name(self) -> &'static str {
        match self {
            MountChangeKind::Slip => "slip",
            MountChangeKind::Restrap => "restrap",
        }
    }
}

/// A change of a sensor's mount on its segment, from `t0` to `t1` (smoothstep in time),
/// kept after: a slip turns the mount by `rotation`, a re-strap turns it to `rotation`
/// from the session's first mount (undoing the slips before it). The body does not move.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MountChange {
    /// Which sensor.
    pub sensor: SensorId,
    /// Slip or re-strap.
    pub kind: MountChangeKind,
    /// Start, s.
    pub t0: f64,
    /// End, s.
    pub t1: f64,
    /// Rotation vector in the segment frame (x anterior, y left, z up), rad: tilts about x
    /// and y, the heading about the long axis z (for the tibia and the thigh the sensor's
    /// position turns about the long axis with it); a slip's is what it adds, a
    /// re-strap's the new mount's from the first.
    pub rotation: [f64; 3],
}
