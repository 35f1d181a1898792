//! The hub: drains the estimator's ring, serialises each frame once, fans every message
//! out to the clients through one `tokio::sync::broadcast` channel (a client that lags
//! there is told by a `gap`, see [`super::client`]), and produces `status` and `warning`
//! messages.

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use bytes::Bytes;
use imupose_pipeline::types::SensorId;
use tokio::sync::mpsc;

use super::wire::write_sample;
use super::{HUB_PERIOD, Shared};
use crate::publish::FrameMsg;

/// What a fanned-out message is, for the per-client filter.
#[derive(Clone, Debug)]
pub(crate) enum Kind {
    /// A `sample` with its `seq` (decimated per client).
    Sample(u64),
    /// A new patient session began: each client writes its own `hello` (its rate).
    Hello,
    /// Anything else, sent as is.
    Other,
}

/// One fanned-out message: the serialised line (with its `\n`) and its kind.
#[derive(Clone, Debug)]
pub(crate) struct Msg {
    pub(crate) kind: Kind,
    pub(crate) bytes: Bytes,
}

fn status_line(shared: &Shared, lat: &mut LatencyWindow, sent_at_last: &mut [u64; 3]) -> String {
    let st = &shared.stats;
    let now = st.now_ns();
    let (p50, p99) = lat.percentiles_us();
    st.latency_p50_us.store(p50, Relaxed);
    st.latency_p99_us.store(p99, Relaxed);
    let mut sensors = serde_json::Map::new();
    for id in SensorId::ALL {
        let n = st.sensors[id.index()].samples_in.load(Relaxed);
        let rate = (n - sent_at_last[id.index()]) as f64 / shared.opts.status_interval_s;
        sent_at_last[id.index()] = n;
        let block = st.sensor_status_json(id, now, shared.opts.stale_after_s, rate);
        sensors.insert(id.name().into(), block);
    }
    let mut v = serde_json::json!({
        "type": "status",
        "uptime_s": (st.now_s() * 1000.0).round() / 1000.0,
        "clients": st.clients.load(Relaxed),
        "frames": {
            "produced": st.frames_produced.load(Relaxed),
            "sent": st.frames_sent.load(Relaxed),
            "dropped": st.frames_dropped.load(Relaxed),
        },
        "estimator": st.estimator_json(),
        "latency_ms": {"p50": p50 as f64 / 1000.0, "p99": p99 as f64 / 1000.0},
        "sensors": sensors,
        "clients_missed": st.client_missed.load(Relaxed),
        "clients_dropped_slow": st.clients_dropped_slow.load(Relaxed),
        "memory": memory_json(),
        "recording": {
            "file": st.record_file.lock().map(|f| f.clone()).unwrap_or(None),
            "samples": st.record_written.load(Relaxed),
            "dropped": st.record_dropped.load(Relaxed),
            "errors": st.record_errors.load(Relaxed),
            "error": st.record_error.lock().map(|e| e.clone()).unwrap_or(None),
        },
    });
    if let Some(t) = &shared.opts.security.tls {
        v["tls"] = t.info().status_json(crate::net::tls::now_unix_s());
    }
    if shared.access.tokens.is_some() {
        v["tokens"] = shared.access.status_json();
    }
    format!("{v}\n")
}

/// `status.memory`: the process's resident set (kB) and, when the binary installed the heap
/// gauge, the heap's live and peak bytes and allocation count (`imupose_daemon::heap`).
fn memory_json() -> serde_json::Value {
    let heap = crate::heap::stats();
    serde_json::json!({
        "rss_kb": crate::heap::rss_kb(),
        "heap_live_bytes": heap.map(|h| h.live_bytes),
        "heap_peak_bytes": heap.map(|h| h.peak_bytes),
        "allocations": heap.map(|h| h.allocations),
    })
}

/// Latencies of the last 1024 frames, microseconds.
struct LatencyWindow {
    buf: Vec<u32>,
    next: usize,
    filled: bool,
    scratch: Vec<u32>,
}

impl LatencyWindow {
    fn new() -> Self {
        LatencyWindow {
            buf: vec![0; 1024],
            next: 0,
            filled: false,
            scratch: Vec::with_capacity(1024),
        }
    }
    fn push(&mut self, us: u32) {
        self.buf[self.next] = us;
        self.next = (self.next + 1) % self.buf.len();
        self.filled |= self.next == 0;
    }
    fn percentiles_us(&mut self) -> (u64, u64) {
        let n = if self.filled {
            self.buf.len()
        } else {
            self.next
        };
        if n == 0 {
            return (0, 0);
        }
        self.scratch.clear();
        self.scratch.extend_from_slice(&self.buf[..n]);
        self.scratch.sort_unstable();
        let p = |q: f64| u64::from(self.scratch[((n - 1) as f64 * q).round() as usize]);
        (p(0.5), p(0.99))
    }
}

pub(crate) async fn hub(
    shared: Arc<Shared>,
    mut rx: rtrb::Consumer<FrameMsg>,
    wake: tokio::net::UnixDatagram,
    mut warnings: mpsc::UnboundedReceiver<String>,
    ended: Arc<tokio::sync::Notify>,
) {
    let mut tick = tokio::time::interval(HUB_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let status_period = Duration::from_secs_f64(shared.opts.status_interval_s);
    let mut status_tick =
        tokio::time::interval_at(tokio::time::Instant::now() + status_period, status_period);
    status_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut shutdown = shared.shutdown.clone();
    let mut buf: Vec<u8> = Vec::with_capacity(512);
    let mut lat = LatencyWindow::new();
    let mut last_counts = [0u64; 3];
    let mut source_done = false;
    let mut scratch = [0u8; 64];
    // False once the publisher's end of the wake-up socket is gone (a zero-length read);
    // from then on only the fallback tick drains the ring.
    let mut wake_open = true;
    let mut generation = 0u32;
    loop {
        tokio::select! {
            biased;
            _ = shutdown.changed() => break,
            woke = async {
                if wake_open {
                    tokio::select! {
                        r = wake.readable() => r.is_ok(),
                        _ = tick.tick() => false,
                    }
                } else {
                    tick.tick().await;
                    false
                }
            } => {
                if woke {
                    loop {
                        match wake.try_recv(&mut scratch) {
                            Ok(0) => {
                                wake_open = false;
                                break;
                            }
                            Ok(_) => {}
                            Err(_) => break,
                        }
                    }
                }
                while let Ok(m) = rx.pop() {
                    if m.generation != generation {
                        // The estimator runs a new patient session from this frame on.
                        generation = m.generation;
                        let _ = shared.tx.send(Msg { kind: Kind::Hello, bytes: Bytes::new() });
                    }
                    buf.clear();
                    write_sample(&mut buf, &m.frame);
                    let bytes = Bytes::copy_from_slice(&buf);
                    let st = &shared.stats;
                    for id in SensorId::ALL {
                        let c = &st.sensors[id.index()];
                        if m.frame.sensor_fresh[id.index()] {
                            c.fresh_frames.fetch_add(1, Relaxed);
                        } else {
                            c.stale_frames.fetch_add(1, Relaxed);
                        }
                    }
                    let _ = shared.tx.send(Msg { kind: Kind::Sample(m.frame.seq), bytes });
                    st.frames_sent.fetch_add(1, Relaxed);
                    if m.input_ns != 0 {
                        let us = st.now_ns().saturating_sub(m.input_ns) / 1000;
                        lat.push(us.min(u64::from(u32::MAX)) as u32);
                    }
                }
                if !source_done && rx.is_abandoned() && rx.is_empty() {
                    source_done = true;
                    let _ = shared.tx.send(Msg { kind: Kind::Other, bytes: Bytes::from_static(b"{\"type\":\"end\"}\n") });
                    ended.notify_one();
                }
            }
            _ = status_tick.tick() => {
                let line = Bytes::from(status_line(&shared, &mut lat, &mut last_counts));
                if let Ok(mut s) = shared.last_status.lock() {
                    *s = Some(line.clone());
                }
                let _ = shared.tx.send(Msg { kind: Kind::Other, bytes: line });
            }
            Some(w) = warnings.recv() => {
                let line = format!("{}\n", serde_json::json!({"type": "warning", "message": w}));
                let _ = shared.tx.send(Msg { kind: Kind::Other, bytes: Bytes::from(line) });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_percentiles() {
        let mut w = LatencyWindow::new();
        assert_eq!(w.percentiles_us(), (0, 0));
        for i in 1..=100 {
            w.push(i);
        }
        let (p50, p99) = w.percentiles_us();
        assert!((50..=51).contains(&p50));
        assert_eq!(p99, 99);
    }
}
