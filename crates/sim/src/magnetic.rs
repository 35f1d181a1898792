//! The magnetic field of a clinic room and what a 3-Space compass reads in it
//! (docs/simulator.md, "The compass").
//!
//! The field is the Earth's, homogeneous, plus the fields of up to [`MAX_DIPOLES`] point
//! dipoles standing for steel near the patient: a treatment table's frame beside them, a
//! treadmill's motor and deck under their feet. A dipole of moment `m` (A·m²) at `r` (m)
//! from a sensor adds `B = μ₀/4π · (3 (m·r̂) r̂ − m) / |r|³`, i.e. `0.1 · (…)/|r|³` µT.
//! A 5 A·m² frame adds about 1 µT at 1 m (a degree of heading against a 20 µT horizontal
//! Earth field) and 8 µT at 0.5 m: distortion grows with the inverse cube of distance,
//! which is why indoor magnetometry is trusted only where the field's norm and dip agree
//! with a reference (docs/real-sensor-effects.md, gating after Sabatini \[45\]).
//!
//! The sensor reads the field in its own frame through what its calibration left: a
//! residual hard-iron offset (fixed in the sensor frame, µT), a residual soft-iron scale
//! error per axis, and white noise. Sizes are assumptions of the order of consumer MEMS
//! compasses after a field calibration (noise floors of 0.2–0.5 µT, residual offsets of a
//! microtesla); they are stated here so that a reader can vary them.
//!
//! The field's draws come from their own random stream: turning the compass on changes no
//! other signal of a session.

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

/// Most dipoles a room holds.
pub const MAX_DIPOLES: usize = 3;

/// What steel the room holds near the patient.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Room {
    /// Diagnosis: the Earth's field alone, read by exact compasses (no noise, no residual
    /// hard or soft iron).
    Exact,
    /// The Earth's field alone.
    #[default]
    Homogeneous,
    /// A treatment table's steel frame 0.6–1.2 m beside the patient, 0.5–0.8 m high.
    TreatmentTable,
    /// A treadmill under the feet: motor and deck 0.1–0.3 m below the floor.
    Treadmill,
}

impl Room {
    /// Every room.
    pub const ALL: [Room; 4] = [
        Room::Exact,
        Room::Homogeneous,
        Room::TreatmentTable,
        Room::Treadmill,
    ];

    /// Lower-case name (`homogeneous`, `table`, `treadmill`).
    pub fn name(self) -> &'static str {
        match self {
            Room::Exact => "exact",
            Room::Homogeneous => "homogeneous",
            Room::TreatmentTable => "table",
            Room::Treadmill => "treadmill",
        }
    }

    /// The room of a name given by [`Room::name`].
    pub fn from_name(s: &str) -> Option<Room> {
        Room::ALL.into_iter().find(|r| r.name() == s)
    }
}

/// A point dipole: position in the session's world frame (m) and moment (A·m²).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Dipole {
    /// Position, world frame, m.
    pub position: [f64; 3],
    /// Moment, world frame, A·m².
    pub moment: [f64; 3],
}

/// A room's field and the compasses' errors; `on: false` (the default) makes no readings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MagField {
    /// Whether the sensors stream their compass.
    pub on: bool,
    /// The room (what [`MagField::draw`] places).
    pub room: Room,
    /// Earth's field in the world frame, µT.
    pub earth: [f64; 3],
    /// Dipoles in use (the first `n_dipoles`).
    pub dipoles: [Dipole; MAX_DIPOLES],
    /// How many of `dipoles` are in use.
    pub n_dipoles: usize,
    /// White noise per axis, µT (standard deviation).
    pub noise_ut: f64,
    /// Bound of the residual hard-iron offset per axis, µT (drawn uniformly per sensor).
    pub hard_iron_ut: f64,
    /// Bound of the residual soft-iron scale error per axis (drawn uniformly per sensor).
    pub soft_iron: f64,
}

impl Default for MagField {
    fn default() -> Self {
        MagField::OFF
    }
}

impl MagField {
    /// No compass readings.
    pub const OFF: MagField = MagField {
        on: false,
        room: Room::Homogeneous,
        earth: [0.0; 3],
        dipoles: [Dipole {
            position: [0.0; 3],
            moment: [0.0; 3],
        }; MAX_DIPOLES],
        n_dipoles: 0,
        noise_ut: 0.0,
        hard_iron_ut: 0.0,
        soft_iron: 0.0,
    };

    /// An exact compass in the Earth's field alone: norm (µT), dip below the horizontal
    /// (rad) and the heading of its horizontal part in the world frame (rad from +x).
    pub fn exact(norm_ut: f64, dip: f64, heading: f64) -> MagField {
        MagField {
            on: true,
            earth: [
                norm_ut * dip.cos() * heading.cos(),
                norm_ut * dip.cos() * heading.sin(),
                -norm_ut * dip.sin(),
            ],
            ..MagField::OFF
        }
    }

    /// A room of kind `room` drawn from `seed`: Earth's field of 45–60 µT at a dip of
    /// 55–70°, any heading; the room's steel at a random side; compass noise 0.3 µT,
    /// residual hard iron within ±1 µT, soft iron within ±1.5 %.
    pub fn draw(room: Room, seed: u64) -> MagField {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x6d61_676e_6574_6963);
        let u = |rng: &mut StdRng, lo: f64, hi: f64| rng.random_range(lo..hi);
        let tau = std::f64::consts::TAU;
        let (norm, dip, heading) = (
            u(&mut rng, 45.0, 60.0),
            u(&mut rng, 55.0, 70.0).to_radians(),
            u(&mut rng, 0.0, tau),
        );
        let mut f = MagField::exact(norm, dip, heading);
        f.room = room;
        if room == Room::Exact {
            return f;
        }
        f.noise_ut = 0.3;
        f.hard_iron_ut = 1.0;
        f.soft_iron = 0.015;
        let moment = |rng: &mut StdRng, m_lo: f64, m_hi: f64| {
            // a random direction, magnitude in [m_lo, m_hi] A·m²
            let (az, el) = (u(rng, 0.0, tau), u(rng, -1.0f64, 1.0).asin());
            let m = u(rng, m_lo, m_hi);
            [
                m * el.cos() * az.cos(),
                m * el.cos() * az.sin(),
                m * el.sin(),
            ]
        };
        match room {
            Room::Exact | Room::Homogeneous => {}
            Room::TreatmentTable => {
                let (side, dist, h) = (
                    u(&mut rng, 0.0, tau),
                    u(&mut rng, 0.6, 1.2),
                    u(&mut rng, 0.5, 0.8),
                );
                // two ends of the frame, 0.6 m apart along the table
                for (i, along) in [-0.3, 0.3].into_iter().enumerate() {
                    let (c, s) = (side.cos(), side.sin());
                    f.dipoles[i] = Dipole {
                        position: [dist * c - along * s, dist * s + along * c, h],
                        moment: moment(&mut rng, 2.0, 8.0),
                    };
                }
                f.n_dipoles = 2;
            }
            Room::Treadmill => {
                let (dx, dy, depth) = (
                    u(&mut rng, -0.3, 0.3),
                    u(&mut rng, -0.2, 0.2),
                    u(&mut rng, 0.1, 0.3),
                );
                f.dipoles[0] = Dipole {
                    position: [dx, dy, -depth],
                    moment: moment(&mut rng, 1.0, 4.0),
                };
                f.n_dipoles = 1;
            }
        }
        f
    }

    /// The field at `p` (world frame, m), µT, world frame.
    pub fn at(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let mut b = Vector3::from(self.earth);
        for d in &self.dipoles[..self.n_dipoles.min(MAX_DIPOLES)] {
            let r = p - Vector3::from(d.position);
            let n = r.norm().max(0.05);
            let rh = r / n;
            let m = Vector3::from(d.moment);
            b += 0.1 * (3.0 * m.dot(&rh) * rh - m) / (n * n * n);
        }
        b
    }
}

/// One sensor's compass errors, drawn once per session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompassErrors {
    /// Residual hard-iron offset, sensor frame, µT.
    pub hard_iron: Vector3<f64>,
    /// Residual soft-iron scale per axis (1 = none).
    pub scale: Vector3<f64>,
}

/// The compasses of the three sensors and their noise stream.
pub struct Compasses {
    field: MagField,
    errors: [CompassErrors; 3],
    rng: StdRng,
}

impl Compasses {
    /// The compasses of a session with seed `seed` in `field` (their own random stream).
    pub fn new(field: &MagField, seed: u64) -> Compasses {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x636f_6d70_6173_7365);
        let errors = std::array::from_fn(|_| {
            let mut u = |b: f64| {
                if b > 0.0 {
                    rng.random_range(-b..b)
                } else {
                    0.0
                }
            };
            CompassErrors {
                hard_iron: Vector3::new(
                    u(field.hard_iron_ut),
                    u(field.hard_iron_ut),
                    u(field.hard_iron_ut),
                ),
                scale: Vector3::new(
                    1.0 + u(field.soft_iron),
                    1.0 + u(field.soft_iron),
                    1.0 + u(field.soft_iron),
                ),
            }
        });
        Compasses {
            field: *field,
            errors,
            rng,
        }
    }

    /// What sensor `k` at orientation `r` (`R_W←S`) and position `p` (world, m) reads,
    /// µT, sensor frame; `None` when the compass is off.
    pub fn read(&mut self, k: usize, r: &Matrix3<f64>, p: &Vector3<f64>) -> Option<[f64; 3]> {
        if !self.field.on {
            return None;
        }
        let e = &self.errors[k];
        let b = r.transpose() * self.field.at(p);
        let mut m = b.component_mul(&e.scale) + e.hard_iron;
        if self.field.noise_ut > 0.0 {
            let n = Normal::new(0.0, self.field.noise_ut).expect("finite noise");
            for v in m.iter_mut() {
                *v += n.sample(&mut self.rng);
            }
        }
        Some(m.into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_earths_field_has_its_norm_dip_and_heading() {
        let f = MagField::exact(50.0, 60f64.to_radians(), 0.3);
        let b = f.at(&Vector3::new(3.0, -2.0, 1.0));
        assert!((b.norm() - 50.0).abs() < 1e-9);
        let dip = (-b.z).atan2((b.x * b.x + b.y * b.y).sqrt());
        assert!((dip - 60f64.to_radians()).abs() < 1e-12);
        assert!((b.y.atan2(b.x) - 0.3).abs() < 1e-12);
    }

    #[test]
    fn a_dipole_falls_off_with_the_cube_of_distance() {
        let mut f = MagField::exact(50.0, 1.0, 0.0);
        f.dipoles[0] = Dipole {
            position: [0.0; 3],
            moment: [0.0, 0.0, 5.0],
        };
        f.n_dipoles = 1;
        let earth = Vector3::from(f.earth);
        // on its axis: 2 · 0.1 · m / r³
        let d1 = (f.at(&Vector3::new(0.0, 0.0, 1.0)) - earth).norm();
        let d2 = (f.at(&Vector3::new(0.0, 0.0, 0.5)) - earth).norm();
        assert!((d1 - 1.0).abs() < 1e-12, "{d1}");
        assert!((d2 / d1 - 8.0).abs() < 1e-9, "{d2}");
    }

    #[test]
    fn rooms_draw_their_steel_and_the_compass_reads_in_the_sensor_frame() {
        for room in Room::ALL {
            let f = MagField::draw(room, 7);
            assert!(f.on && (f.noise_ut > 0.0) == (room != Room::Exact));
            assert_eq!(f.n_dipoles, [0, 0, 2, 1][room as usize]);
            assert_eq!(Room::from_name(room.name()), Some(room));
        }
        let exact = MagField::exact(50.0, 1.0, 0.5);
        let mut c = Compasses::new(&exact, 3);
        let r = nalgebra::Rotation3::from_euler_angles(0.2, -0.4, 1.1).into_inner();
        let m = Vector3::from(c.read(1, &r, &Vector3::zeros()).unwrap());
        assert!((r * m - Vector3::from(exact.earth)).norm() < 1e-9);
        assert!(
            Compasses::new(&MagField::OFF, 3)
                .read(0, &r, &Vector3::zeros())
                .is_none()
        );
    }
}
