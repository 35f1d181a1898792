//! Resampling of the three irregular sensor streams (~90 ± 10 Hz, jitter, drops) onto one
//! 200 Hz grid `t_k = k · 5 ms` of the session clock, by linear interpolation between the
//! two samples that bracket each grid time (as \[K\] did).
//!
//! A grid time is emitted once every sensor has delivered a sample at or after it, or once
//! the newest sample of any sensor is more than [`MAX_WAIT_S`] past it (a silent sensor
//! never holds the others back). A sensor is *stale* at a grid time when its bracketing
//! samples are more than [`MAX_GAP_S`] apart, or when it has no sample after it: its
//! filter then predicts without update.
//!
//! Added latency: a grid time waits for the next sample of the slowest sensor, i.e. up to
//! one sample interval (≈ 11 ms at 90 Hz, 12.5 ms at 80 Hz) plus its delivery jitter; with
//! a silent sensor, [`MAX_WAIT_S`]. Fixed-size buffers; nothing allocates.

use crate::types::ImuSample;

/// Grid step, s (200 Hz).
pub const GRID_DT: f64 = 0.005;
/// Longest interval between two samples that is bridged by interpolation, s.
pub const MAX_GAP_S: f64 = 0.06;
/// Longest time a grid point waits for a lagging sensor, s.
pub const MAX_WAIT_S: f64 = 0.1;
/// Samples buffered per sensor.
const RING: usize = 64;

/// One grid point: interpolated signals of the three sensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridFrame {
    /// Grid index `k` (time = k · 5 ms).
    pub index: i64,
    /// Grid time, s.
    pub time_s: f64,
    /// Gyro per sensor, rad/s.
    pub gyro: [[f64; 3]; 3],
    /// Specific force per sensor, m/s².
    pub accel: [[f64; 3]; 3],
    /// Whether each sensor's values are interpolated from fresh samples.
    pub fresh: [bool; 3],
    /// Magnetic field per sensor, µT, where [`GridFrame::mag_fresh`] (zeros otherwise).
    pub mag: [[f64; 3]; 3],
    /// Whether each sensor's field is interpolated from two fresh samples that both carry
    /// one (a sensor without a compass never is).
    pub mag_fresh: [bool; 3],
}

#[derive(Clone, Copy)]
struct Ring {
    buf: [ImuSample; RING],
    head: usize,
    len: usize,
}

impl Ring {
    fn get(&self, i: usize) -> &ImuSample {
        &self.buf[(self.head + i) % RING]
    }
    fn push(&mut self, s: ImuSample) -> bool {
        let overflow = self.len == RING;
        if overflow {
            self.pop();
        }
        self.buf[(self.head + self.len) % RING] = s;
        self.len += 1;
        overflow
    }
    fn pop(&mut self) {
        self.head = (self.head + 1) % RING;
        self.len -= 1;
    }
    fn last(&self) -> Option<&ImuSample> {
        (self.len > 0).then(|| self.get(self.len - 1))
    }
}

/// Counters of the resampler, per sensor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ResampleStats {
    /// Samples accepted.
    pub samples: [u64; 3],
    /// Samples refused: time going backwards or not finite values.
    pub rejected: [u64; 3],
    /// Samples dropped because the buffer was full.
    pub overflow: [u64; 3],
    /// Grid points at which the sensor was stale.
    pub stale: [u64; 3],
}

/// The 200 Hz resampler.
pub struct Resampler {
    rings: [Ring; 3],
    next: Option<i64>,
    /// A grid point has been emitted (the grid's start is fixed).
    started: bool,
    newest: f64,
    /// Counters.
    pub stats: ResampleStats,
}

impl Default for Resampler {
    fn default() -> Self {
        Self::new()
    }
}

impl Resampler {
    /// An empty resampler.
    pub fn new() -> Resampler {
        let zero = ImuSample {
            sensor: crate::types::SensorId::Tibia,
            time_s: 0.0,
            gyro: [0.0; 3],
            accel: [0.0; 3],
            mag: None,
        };
        Resampler {
            rings: [Ring {
                buf: [zero; RING],
                head: 0,
                len: 0,
            }; 3],
            next: None,
            started: false,
            newest: f64::NEG_INFINITY,
            stats: ResampleStats::default(),
        }
    }

    /// Adds one raw sample. Samples whose time goes backwards for their sensor, or with
    /// non-finite values, are refused and counted (returns false).
    /// A non-finite magnetometer reading is dropped, the sample kept.
    pub fn push(&mut self, mut s: ImuSample) -> bool {
        if s.mag.is_some_and(|m| m.iter().any(|v| !v.is_finite())) {
            s.mag = None;
        }
        let k = s.sensor.index();
        let finite =
            s.time_s.is_finite() && s.gyro.iter().chain(s.accel.iter()).all(|v| v.is_finite());
        let backwards = self.rings[k].last().is_some_and(|l| s.time_s < l.time_s);
        if !finite || backwards {
            self.stats.rejected[k] += 1;
            return false;
        }
        // The grid starts at the earliest sample's time, whichever sensor's sample happens
        // to arrive first: until a grid point is emitted, an earlier sample moves the start
        // back (the emitted frames then do not depend on how the sensors interleave).
        let first = (s.time_s / GRID_DT).ceil() as i64;
        match self.next {
            None => self.next = Some(first),
            Some(k) if !self.started && first < k => self.next = Some(first),
            Some(_) => {}
        }
        if self.rings[k].push(s) {
            self.stats.overflow[k] += 1;
        }
        self.stats.samples[k] += 1;
        self.newest = self.newest.max(s.time_s);
        true
    }

    /// The next grid point, if it can be emitted now. With `flush`, do not wait for
    /// lagging sensors (end of a recording): emit everything up to the newest sample.
    pub fn pop(&mut self, flush: bool) -> Option<GridFrame> {
        let k = self.next?;
        let t = k as f64 * GRID_DT;
        if t > self.newest {
            return None;
        }
        let timed_out = flush || self.newest > t + MAX_WAIT_S;
        // Wait while a sensor with recent data has not reached t yet.
        for r in &self.rings {
            if let Some(last) = r.last()
                && last.time_s < t
                && !timed_out
            {
                return None;
            }
        }
        if !timed_out && self.rings.iter().any(|r| r.len == 0) {
            return None;
        }
        let mut f = GridFrame {
            index: k,
            time_s: t,
            gyro: [[0.0; 3]; 3],
            accel: [[0.0; 3]; 3],
            fresh: [false; 3],
            mag: [[0.0; 3]; 3],
            mag_fresh: [false; 3],
        };
        for (i, r) in self.rings.iter_mut().enumerate() {
            while r.len >= 2 && r.get(1).time_s <= t {
                r.pop();
            }
            if r.len >= 2 && r.get(0).time_s <= t {
                let (a, b) = (*r.get(0), *r.get(1));
                let span = b.time_s - a.time_s;
                if span <= MAX_GAP_S {
                    let w = if span > 0.0 {
                        (t - a.time_s) / span
                    } else {
                        0.0
                    };
                    for j in 0..3 {
                        f.gyro[i][j] = a.gyro[j] + w * (b.gyro[j] - a.gyro[j]);
                        f.accel[i][j] = a.accel[j] + w * (b.accel[j] - a.accel[j]);
                    }
                    f.fresh[i] = true;
                    if let (Some(ma), Some(mb)) = (a.mag, b.mag) {
                        for j in 0..3 {
                            f.mag[i][j] = ma[j] + w * (mb[j] - ma[j]);
                        }
                        f.mag_fresh[i] = true;
                    }
                }
            } else if r.len == 1 && r.get(0).time_s == t {
                f.gyro[i] = r.get(0).gyro;
                f.accel[i] = r.get(0).accel;
                f.fresh[i] = true;
                if let Some(m) = r.get(0).mag {
                    f.mag[i] = m;
                    f.mag_fresh[i] = true;
                }
            }
            if !f.fresh[i] {
                self.stats.stale[i] += 1;
            }
        }
        self.next = Some(k + 1);
        self.started = true;
        Some(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::SensorId;

    fn s(sensor: SensorId, t: f64, v: f64) -> ImuSample {
        ImuSample {
            sensor,
            time_s: t,
            gyro: [v; 3],
            accel: [v; 3],
            mag: None,
        }
    }

    #[test]
    fn interpolates_linear_signals_exactly() {
        let mut r = Resampler::new();
        let mut out = Vec::new();
        // three sensors at different irregular rates; value = 2·t
        let mut times: [f64; 3] = [0.001, 0.004, 0.0];
        let steps = [0.011, 0.0093, 0.0121];
        while times.iter().any(|&t| t < 1.0) {
            let i = (0..3)
                .min_by(|&a, &b| times[a].total_cmp(&times[b]))
                .unwrap();
            r.push(s(SensorId::ALL[i], times[i], 2.0 * times[i]));
            times[i] += steps[i];
            while let Some(f) = r.pop(false) {
                out.push(f);
            }
        }
        assert!(out.len() > 180);
        for f in &out {
            for i in 0..3 {
                if f.fresh[i] {
                    assert!((f.gyro[i][0] - 2.0 * f.time_s).abs() < 1e-9);
                }
            }
        }
        // consecutive grid indices
        assert!(out.windows(2).all(|w| w[1].index == w[0].index + 1));
        // all fresh once all sensors have started
        assert!(
            out.iter()
                .filter(|f| f.time_s > 0.02)
                .all(|f| f.fresh == [true; 3])
        );
    }

    #[test]
    fn long_gap_is_stale_and_silent_sensor_does_not_block() {
        let mut r = Resampler::new();
        let mut out = Vec::new();
        for i in 0..200 {
            let t = i as f64 * 0.01;
            r.push(s(SensorId::Tibia, t, 0.0));
            r.push(s(SensorId::Thigh, t, 0.0));
            // back: silent between 0.5 s and 1.2 s
            if !(0.5..1.2).contains(&t) {
                r.push(s(SensorId::Back, t, 0.0));
            }
            while let Some(f) = r.pop(false) {
                out.push(f);
            }
        }
        let gap: Vec<_> = out
            .iter()
            .filter(|f| f.time_s > 0.52 && f.time_s < 1.17)
            .collect();
        assert!(!gap.is_empty());
        assert!(gap.iter().all(|f| !f.fresh[2] && f.fresh[0] && f.fresh[1]));
        assert!(out.iter().filter(|f| f.time_s > 1.25).all(|f| f.fresh[2]));
        // during the silence the grid kept moving (at most MAX_WAIT behind)
        assert!(out.iter().any(|f| (f.time_s - 1.0).abs() < 1e-9));
    }

    #[test]
    fn refuses_backwards_time_and_nan() {
        let mut r = Resampler::new();
        assert!(r.push(s(SensorId::Tibia, 1.0, 0.0)));
        assert!(!r.push(s(SensorId::Tibia, 0.5, 0.0)));
        assert!(!r.push(s(SensorId::Tibia, 1.1, f64::NAN)));
        assert_eq!(r.stats.rejected[0], 2);
    }

    #[test]
    fn interpolates_the_compass_where_both_neighbours_carry_it_and_drops_a_bad_reading() {
        let with = |sensor, t: f64, m: Option<[f64; 3]>| ImuSample {
            mag: m,
            ..s(sensor, t, 0.0)
        };
        let mut r = Resampler::new();
        let mut out = Vec::new();
        for k in 0..=20 {
            let t = k as f64 * 0.01;
            // the tibia's compass: 10·t µT on x, but one non-finite reading at 0.1 s
            let tibia = if k == 10 {
                Some([f64::NAN, 0.0, 0.0])
            } else {
                Some([10.0 * t, 0.0, 0.0])
            };
            assert!(
                r.push(with(SensorId::Tibia, t, tibia)),
                "the sample is kept"
            );
            assert!(r.push(with(SensorId::Thigh, t, None)));
            assert!(r.push(with(SensorId::Back, t, Some([1.0, 2.0, 3.0]))));
            while let Some(f) = r.pop(false) {
                out.push(f);
            }
        }
        assert!(out.len() > 30);
        for f in &out {
            assert!(f.fresh == [true; 3]);
            // no compass on the thigh, the back's constant
            assert!(!f.mag_fresh[1]);
            assert!(f.mag_fresh[2] && f.mag[2] == [1.0, 2.0, 3.0]);
            // the tibia's: interpolated, except next to the dropped reading
            let near_bad = (f.time_s - 0.1).abs() < 0.01 - 1e-9;
            assert_eq!(f.mag_fresh[0], !near_bad, "{}", f.time_s);
            if f.mag_fresh[0] {
                assert!((f.mag[0][0] - 10.0 * f.time_s).abs() < 1e-9);
            }
        }
        assert_eq!(r.stats.rejected, [0; 3]);
    }
}
