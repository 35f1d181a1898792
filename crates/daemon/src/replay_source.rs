//! `[replay]`: a recording's samples stand in for the sensors, paced at recording speed
//! (or as fast as possible), optionally looping with the time shifted each loop so that
//! `time_s` keeps increasing.

use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::time::{Duration, Instant};

use imupose_pipeline::types::{ImuSample, SensorId};

use crate::SampleSource;

/// Most samples handed over per batch when not paced.
const FAST_BATCH: usize = 64;

/// A recording played as a sample source.
pub struct ReplayFeed {
    samples: Vec<ImuSample>,
    next: usize,
    /// Added to the recording's times in the current loop, seconds.
    offset_s: f64,
    /// Time shift per loop: the recording's span plus one mean sample interval, seconds.
    period_s: f64,
    realtime: bool,
    looping: bool,
    start: Option<Instant>,
    t0: f64,
    name: String,
}

impl ReplayFeed {
    /// `samples` sorted by time (as `Recording::read_csv` gives them). An empty recording
    /// is an error.
    pub fn new(
        samples: Vec<ImuSample>,
        realtime: bool,
        looping: bool,
        name: &str,
    ) -> anyhow::Result<ReplayFeed> {
        anyhow::ensure!(
            !samples.is_empty(),
            "replay recording {name} has no samples"
        );
        let t0 = samples[0].time_s;
        let t1 = samples[samples.len() - 1].time_s;
        anyhow::ensure!(
            t0.is_finite() && t1.is_finite() && t1 >= t0,
            "replay recording {name}: times are not finite and sorted"
        );
        let n_sensors = SensorId::ALL
            .iter()
            .filter(|id| samples.iter().any(|s| s.sensor == **id))
            .count()
            .max(1);
        let per_sensor = samples.len().div_ceil(n_sensors).max(2);
        let mean_dt = if t1 > t0 {
            (t1 - t0) / (per_sensor - 1) as f64
        } else {
            0.01
        };
        Ok(ReplayFeed {
            samples,
            next: 0,
            offset_s: 0.0,
            period_s: (t1 - t0) + mean_dt,
            realtime,
            looping,
            start: None,
            t0,
            name: name.to_string(),
        })
    }

    /// Recording seconds elapsed on the replay clock, or None before the first batch.
    fn elapsed_s(&self) -> Option<f64> {
        self.start.map(|s| s.elapsed().as_secs_f64())
    }

    fn wrap(&mut self) -> bool {
        if self.next < self.samples.len() {
            return true;
        }
        if !self.looping {
            return false;
        }
        self.next = 0;
        self.offset_s += self.period_s;
        true
    }
}

impl SampleSource for ReplayFeed {
    fn next_batch(&mut self, stop: &AtomicBool, out: &mut Vec<ImuSample>) -> bool {
        if stop.load(Relaxed) || !self.wrap() {
            return false;
        }
        if !self.realtime {
            let start_len = out.len();
            while out.len() - start_len < FAST_BATCH && self.wrap() {
                let mut s = self.samples[self.next];
                s.time_s += self.offset_s;
                out.push(s);
                self.next += 1;
            }
            return true;
        }
        let start = *self.start.get_or_insert_with(Instant::now);
        // Wait until the next sample is due, rounded up to the estimator's 5 ms grid: one
        // wake-up per grid step at most (not one per sample of each sensor), at no cost in
        // latency since the grid point waits for its next samples anyway.
        let due =
            ((self.samples[self.next].time_s + self.offset_s - self.t0) / 0.005).ceil() * 0.005;
        loop {
            if stop.load(Relaxed) {
                return false;
            }
            let now = self.elapsed_s().unwrap_or(0.0);
            if now >= due {
                break;
            }
            std::thread::sleep(Duration::from_secs_f64((due - now).min(0.02)));
        }
        // Everything due by now (at least one sample), as one batch.
        let now = start.elapsed().as_secs_f64();
        let start_len = out.len();
        while self.wrap() {
            let t = self.samples[self.next].time_s + self.offset_s;
            if out.len() > start_len && t - self.t0 > now {
                break;
            }
            let mut s = self.samples[self.next];
            s.time_s = t;
            out.push(s);
            self.next += 1;
            if out.len() - start_len >= 256 {
                break;
            }
        }
        true
    }

    fn sensors(&self) -> Vec<SensorId> {
        SensorId::ALL
            .into_iter()
            .filter(|id| self.samples.iter().any(|s| s.sensor == *id))
            .collect()
    }

    fn paced(&self) -> bool {
        self.realtime
    }

    fn describe(&self) -> String {
        format!(
            "replay of {}{}{}",
            self.name,
            if self.realtime {
                ", realtime"
            } else {
                ", as fast as possible"
            },
            if self.looping { ", looping" } else { "" }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec() -> Vec<ImuSample> {
        (0..30)
            .map(|i| ImuSample {
                sensor: SensorId::ALL[i % 3],
                time_s: 10.0 + (i / 3) as f64 * 0.01,
                gyro: [0.0; 3],
                accel: [0.0, 0.0, 9.81],
                mag: None,
            })
            .collect()
    }

    #[test]
    fn loops_with_increasing_time() {
        let mut f = ReplayFeed::new(rec(), false, true, "t").unwrap();
        let stop = AtomicBool::new(false);
        let mut all = Vec::new();
        while all.len() < 90 {
            assert!(f.next_batch(&stop, &mut all));
        }
        for id in SensorId::ALL {
            let ts: Vec<f64> = all
                .iter()
                .filter(|s| s.sensor == id)
                .map(|s| s.time_s)
                .collect();
            for w in ts.windows(2) {
                assert!(w[1] > w[0], "{:?}", w);
                assert!(
                    (w[1] - w[0] - 0.01).abs() < 1e-9,
                    "uniform across the loop seam: {w:?}"
                );
            }
        }
        assert_eq!(f.sensors().len(), 3);
    }

    #[test]
    fn ends_without_loop_and_stops_on_flag() {
        let mut f = ReplayFeed::new(rec(), false, false, "t").unwrap();
        let stop = AtomicBool::new(false);
        let mut all = Vec::new();
        while f.next_batch(&stop, &mut all) {}
        assert_eq!(all.len(), 30);
        let mut f = ReplayFeed::new(rec(), true, true, "t").unwrap();
        stop.store(true, Relaxed);
        assert!(!f.next_batch(&stop, &mut all));
        assert!(ReplayFeed::new(vec![], true, true, "e").is_err());
    }

    #[test]
    fn realtime_paces() {
        let mut f = ReplayFeed::new(rec(), true, false, "t").unwrap();
        let stop = AtomicBool::new(false);
        let t = Instant::now();
        let mut all = Vec::new();
        while f.next_batch(&stop, &mut all) {}
        let el = t.elapsed().as_secs_f64();
        assert!(
            el >= 0.085,
            "10 samples per sensor 10 ms apart take 90 ms, took {el}"
        );
        assert_eq!(all.len(), 30);
    }
}
