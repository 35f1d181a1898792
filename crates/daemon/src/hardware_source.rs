//! `[[sensor]]` / `[[dongle]]`: the 3-Space serial driver as a sample source.
//!
//! The driver runs one reader thread per port. Each gets its own sink, the producer end
//! of a wait-free SPSC ring (rtrb) to the estimator thread: a reader never blocks or
//! allocates for a sample; a full ring drops the sample and counts it per sensor. Driver
//! events (connects, disconnects, silent sensors) are rare: they are logged, counted and
//! sent to stream clients as `warning`/`sensor` messages from the reader thread.
//!
//! The driver's per-sensor counters (every frame received, accepted or refused by reason)
//! are linked into the daemon's [`Stats`] for the `status` message, and a monitor thread
//! (`imupose-acc`) warns when a sensor's acceptance over 5 s falls under 95 %
//! ([`AcceptanceMonitor`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::time::Duration;

use imupose_pipeline::types::{ImuSample, SensorId};
use imupose_threespace::driver::{
    DongleConfig, DongleSensor, Driver, DriverConfig, DriverEvent, DriverHandle, DriverSample,
    SampleSink, SensorMatch, WiredSensor,
};

use crate::config::{Config, Source};
use crate::stats::{AcceptanceMonitor, DriverLink, Stats};
use crate::{SampleSource, SourceContext};

/// Capacity of each port's ring, samples (≥ 2 s of three sensors at 200 Hz).
pub const PORT_RING: usize = 2048;
/// How long the estimator thread sleeps when every ring is empty.
const POLL: Duration = Duration::from_millis(1);

/// The driver configuration for a hardware source of the daemon config.
pub fn driver_config(config: &Config) -> Option<DriverConfig> {
    let mut dc = DriverConfig {
        interval_us: config.sensors.stream_interval_us,
        realtime_priority: config.realtime.priority,
        ..DriverConfig::default()
    };
    match &config.source {
        Source::Wired(ws) => {
            dc.wired = ws
                .iter()
                .map(|w| WiredSensor {
                    role: w.id,
                    port: w.port.clone(),
                    serial: w.serial,
                })
                .collect();
        }
        Source::Dongle(ds) => {
            dc.dongles = ds
                .iter()
                .map(|d| DongleConfig {
                    port: d.port.clone(),
                    sensors: d
                        .sensors
                        .iter()
                        .map(|(id, lid)| DongleSensor {
                            role: *id,
                            matcher: SensorMatch::LogicalId(*lid),
                        })
                        .collect(),
                })
                .collect();
        }
        Source::Replay(_) => return None,
    }
    Some(dc)
}

struct RingSink {
    tx: rtrb::Producer<DriverSample>,
    ctx: SourceContext,
    port: String,
    connected_once: [bool; 3],
}

impl SampleSink for RingSink {
    fn sample(&mut self, s: DriverSample) {
        if self.tx.push(s).is_err() {
            self.ctx.stats.sensors[s.sample.sensor.index()]
                .dropped
                .fetch_add(1, Relaxed);
        }
    }

    fn event(&mut self, e: DriverEvent) {
        let msg = match &e {
            DriverEvent::Connected {
                role,
                serial,
                lid,
                firmware,
                device_type,
                guard,
                ..
            } => {
                let k = role.index();
                if self.connected_once[k] {
                    self.ctx.stats.sensors[k].reconnects.fetch_add(1, Relaxed);
                }
                self.connected_once[k] = true;
                let lid = lid.map(|l| format!(", logical id {l}")).unwrap_or_default();
                tracing::info!(
                    "{role}: connected on {} ({device_type} {serial:08X}{lid}, firmware {firmware}; \
                     frames guarded by {})",
                    self.port,
                    guard.as_str()
                );
                return;
            }
            DriverEvent::ConnectFailed {
                port,
                error,
                retry_in,
            } => {
                if retry_in.is_zero() {
                    // The driver waits for the device node and reopens it when it is back.
                    format!("{}: cannot connect: {error}", port.display())
                } else {
                    format!(
                        "{}: cannot connect: {error}; retrying in {:.1} s",
                        port.display(),
                        retry_in.as_secs_f64()
                    )
                }
            }
            DriverEvent::Disconnected {
                role, port, reason, ..
            } => {
                format!(
                    "{role}: disconnected from {} ({reason}); reconnecting",
                    port.display()
                )
            }
            DriverEvent::SensorMissing {
                role, port, error, ..
            } => {
                format!(
                    "{role}: not found behind {} ({error}); retrying",
                    port.display()
                )
            }
            DriverEvent::SensorSilent {
                role,
                since_last_frame,
            } => {
                format!(
                    "{role}: silent for {:.2} s; re-arming",
                    since_last_frame.as_secs_f64()
                )
            }
            DriverEvent::SensorResumed { role } => format!("{role}: streaming again"),
            DriverEvent::Scheduling { port, outcome } => {
                tracing::info!("reader thread of {}: {outcome}", port.display());
                return;
            }
            DriverEvent::ClockReset { role, reason } => format!("{role}: clock reset ({reason})"),
            DriverEvent::GuardFallback { role, reason } => {
                format!("{role}: frames guarded by the neighbour test ({reason})")
            }
        };
        tracing::warn!("{msg}");
        self.ctx.warner.warn(&msg);
    }
}

/// Sensors behind the 3-Space driver.
pub struct HardwareSource {
    config: DriverConfig,
    sensors: Vec<SensorId>,
    rings: Vec<rtrb::Consumer<DriverSample>>,
    handle: Option<DriverHandle>,
    stats: Option<Arc<Stats>>,
    describe: String,
    monitor: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
}

impl HardwareSource {
    /// For a daemon config with `[[sensor]]` or `[[dongle]]` entries; None for `[replay]`.
    pub fn new(config: &Config) -> Option<HardwareSource> {
        let dc = driver_config(config)?;
        let sensors: Vec<SensorId> = dc
            .wired
            .iter()
            .map(|w| w.role)
            .chain(
                dc.dongles
                    .iter()
                    .flat_map(|d| d.sensors.iter().map(|s| s.role)),
            )
            .collect();
        let describe = if dc.dongles.is_empty() {
            format!("{} wired 3-Space sensors", dc.wired.len())
        } else {
            format!(
                "{} dongle(s), {} wireless 3-Space sensors",
                dc.dongles.len(),
                sensors.len()
            )
        };
        Some(HardwareSource {
            config: dc,
            sensors,
            rings: Vec::new(),
            handle: None,
            stats: None,
            describe,
            monitor: None,
        })
    }
}

impl SampleSource for HardwareSource {
    fn start(&mut self, ctx: &SourceContext) -> anyhow::Result<()> {
        let mut cfg = self.config.clone();
        // Sample times on the daemon's clock.
        cfg.epoch = Some(ctx.stats.epoch());
        let mut rings = Vec::new();
        let handle = Driver::start_with(cfg, |port| {
            let (tx, rx) = rtrb::RingBuffer::new(PORT_RING);
            rings.push(rx);
            Box::new(RingSink {
                tx,
                ctx: ctx.clone(),
                port: port.display().to_string(),
                connected_once: [false; 3],
            })
        })
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let handles = handle.counter_handles();
        for (role, sensor, port) in &handles {
            let sensors_on_port = handles
                .iter()
                .filter(|(_, _, p)| Arc::ptr_eq(p, port))
                .count();
            let _ = ctx.stats.sensors[role.index()].link.set(DriverLink {
                sensor: sensor.clone(),
                port: port.clone(),
                sensors_on_port,
            });
        }
        self.rings = rings;
        self.handle = Some(handle);
        self.stats = Some(ctx.stats.clone());
        let stop = Arc::new(AtomicBool::new(false));
        let (stop2, ctx2) = (stop.clone(), ctx.clone());
        let monitor = std::thread::Builder::new()
            .name("imupose-acc".into())
            .spawn(move || {
                let mut m = AcceptanceMonitor::default();
                let mut next = std::time::Instant::now();
                while !stop2.load(Relaxed) {
                    next += Duration::from_secs(1);
                    while !stop2.load(Relaxed) && std::time::Instant::now() < next {
                        std::thread::sleep(Duration::from_millis(50));
                    }
                    for msg in m.tick(&ctx2.stats, ctx2.stats.now_s()) {
                        tracing::warn!("{msg}");
                        ctx2.warner.warn(&msg);
                    }
                }
            })?;
        self.monitor = Some((stop, monitor));
        Ok(())
    }

    fn next_batch(&mut self, stop: &AtomicBool, out: &mut Vec<ImuSample>) -> bool {
        loop {
            if stop.load(Relaxed) {
                if let Some(h) = self.handle.take() {
                    h.stop();
                }
                return false;
            }
            'drain: for r in &mut self.rings {
                while let Ok(s) = r.pop() {
                    out.push(s.sample);
                    if out.len() >= 1024 {
                        break 'drain;
                    }
                }
            }
            if !out.is_empty() {
                // In time order (then sensor order), as `replay` reads the recording: with
                // one reader thread per port, a batch holds each port's samples in turn, and
                // which sensor's sample comes first decides where the 200 Hz grid starts.
                // Stable (a sensor's samples with equal times, held by a clock estimate
                // that moved back, keep their order), in place, no allocation: an
                // insertion sort, cheap on a few sorted runs.
                for i in 1..out.len() {
                    let mut j = i;
                    while j > 0 && {
                        let (a, b) = (&out[j - 1], &out[j]);
                        a.time_s
                            .total_cmp(&b.time_s)
                            .then(a.sensor.index().cmp(&b.sensor.index()))
                            .is_gt()
                    } {
                        out.swap(j - 1, j);
                        j -= 1;
                    }
                }
                return true;
            }
            std::thread::sleep(POLL);
        }
    }

    fn sensors(&self) -> Vec<SensorId> {
        self.sensors.clone()
    }

    fn paced(&self) -> bool {
        true
    }

    fn describe(&self) -> String {
        self.describe.clone()
    }
}

impl Drop for HardwareSource {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop();
        }
        if let Some((stop, t)) = self.monitor.take() {
            stop.store(true, Relaxed);
            let _ = t.join();
        }
    }
}
