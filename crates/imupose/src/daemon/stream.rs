//! The live stream (interfaces.md §6): newline-delimited JSON over TCP, many clients.
//!
//! Data path:
//!
//! ```text
//! estimator thread ──FramePublisher::publish (rtrb SPSC ring, wait-free, no allocation)──▶
//!   network thread (tokio current-thread runtime): the publisher wakes the hub task with
//!   one byte on a Unix datagram socket pair (a syscall, no lock, no allocation; dropped
//!   when the socket queue is full, the hub being awake then anyway); the hub drains the ring
//!   (and every HUB_PERIOD as a fallback),
//!   serialises each frame ONCE into a reused buffer, copies it into one `Bytes`
//!   ──tokio::sync::broadcast (≈ buffer_s of frames)──▶ one task per client
//! ```
//!
//! A client that does not keep up lags in the broadcast channel (its queue overflows); it
//! gets a `gap` line saying how many samples it missed, then resumes with the oldest frame
//! still buffered. A client whose socket accepts no bytes for `client_timeout_s` is
//! disconnected. Neither ever slows the estimator or the other clients. See docs/stream.md.

use std::io::Write as _;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use anyhow::Context as _;
use bytes::Bytes;
use imupose_pipeline::types::{ANGLE_NAMES, JOINT_NAMES, JointFrame, SensorId};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, mpsc, watch};

use super::stats::Stats;

/// The estimator's output rate, Hz; `seq` advances by one per step.
pub const BASE_RATE_HZ: u32 = 200;
/// Stream schema version (the `schema` field of `hello`).
pub const SCHEMA: u32 = 1;
/// Fallback period at which the network thread drains the estimator's ring when no wake-up
/// arrives (the publisher wakes it on every frame).
pub const HUB_PERIOD: Duration = Duration::from_millis(20);
/// Capacity of the estimator → network ring, frames (1.28 s at 200 Hz).
pub const RING_FRAMES: usize = 256;
/// How long a new client may take to send its optional `{"rate_hz": N}` line before
/// `hello` goes out.
pub const FIRST_LINE_WAIT: Duration = Duration::from_millis(150);

/// Options of the stream server.
#[derive(Debug, Clone)]
pub struct StreamOptions {
    /// Listening address (loopback 127.0.0.1:7600 by default).
    pub addr: SocketAddr,
    /// `leg` field of `hello`: `right` or `left`.
    pub leg: String,
    /// Most clients served at once.
    pub max_clients: usize,
    /// Per-client backlog before lagging, seconds of frames.
    pub buffer_s: f64,
    /// A client whose socket accepts nothing this long is closed, seconds.
    pub client_timeout_s: f64,
    /// Period of `status` messages, seconds.
    pub status_interval_s: f64,
    /// SO_SNDBUF of client sockets, bytes; `None` = kernel default.
    pub send_buffer_bytes: Option<usize>,
    /// Seconds a sensor may be silent before `status` calls it stale.
    pub stale_after_s: f64,
}

impl StreamOptions {
    /// Defaults of interfaces.md §7 for `addr`.
    pub fn new(addr: SocketAddr, leg: &str) -> StreamOptions {
        StreamOptions {
            addr,
            leg: leg.to_string(),
            max_clients: 32,
            buffer_s: 2.0,
            client_timeout_s: 10.0,
            status_interval_s: 1.0,
            send_buffer_bytes: None,
            stale_after_s: 0.25,
        }
    }

    /// From the daemon config.
    pub fn from_config(c: &super::config::Config, leg: &str) -> StreamOptions {
        StreamOptions {
            addr: c.serve.tcp,
            leg: leg.to_string(),
            max_clients: c.serve.max_clients,
            buffer_s: c.serve.buffer_s,
            client_timeout_s: c.serve.client_timeout_s,
            status_interval_s: c.serve.status_interval_s,
            send_buffer_bytes: c.serve.send_buffer_bytes,
            stale_after_s: c.sensors.stale_after_s,
        }
    }
}

/// One frame on its way from the estimator to the network thread.
#[derive(Clone, Copy, Debug)]
pub struct FrameMsg {
    /// The estimator's output.
    pub frame: JointFrame,
    /// [`Stats::now_ns`] when the newest input sample entered the estimator, 0 = unknown.
    pub input_ns: u64,
}

/// The estimator's end of the stream: owns the producer side of a wait-free SPSC ring.
pub struct FramePublisher {
    tx: rtrb::Producer<FrameMsg>,
    stats: Arc<Stats>,
    wake: std::os::unix::net::UnixDatagram,
}

impl FramePublisher {
    /// Hands one frame to the network thread. Wait-free and allocation-free; returns
    /// false (and counts the drop) when the ring is full.
    pub fn publish(&mut self, frame: &JointFrame, input_ns: u64) -> bool {
        let now = self.stats.now_ns();
        self.stats.frames_produced.fetch_add(1, Relaxed);
        self.stats.last_frame_ns.store(now, Relaxed);
        match self.tx.push(FrameMsg {
            frame: *frame,
            input_ns,
        }) {
            Ok(()) => {
                // Wake the network thread now; a full socket queue means it is awake already.
                let _ = self.wake.send(&[1]);
                true
            }
            Err(_) => {
                self.stats.frames_dropped.fetch_add(1, Relaxed);
                false
            }
        }
    }

    /// Free slots in the ring, frames (for producers that want to pace themselves).
    pub fn free_slots(&self) -> usize {
        self.tx.slots()
    }
}

/// A cheap handle for sending `warning` messages to every client from any thread.
#[derive(Clone)]
pub struct Warner {
    tx: mpsc::UnboundedSender<String>,
}

impl Warner {
    /// Queues a `{"type":"warning","message":...}` for all clients. Never blocks.
    pub fn warn(&self, message: &str) {
        let _ = self.tx.send(message.to_string());
    }
}

/// The running stream server (its own thread with a tokio current-thread runtime).
pub struct StreamServer {
    local_addr: SocketAddr,
    shutdown: watch::Sender<bool>,
    warner: Warner,
    thread: Option<std::thread::JoinHandle<()>>,
    ended: Arc<tokio::sync::Notify>,
}

#[derive(Clone, Debug)]
enum Kind {
    Sample(u64),
    Other,
}

#[derive(Clone, Debug)]
struct Msg {
    kind: Kind,
    bytes: Bytes,
}

struct Shared {
    opts: StreamOptions,
    stats: Arc<Stats>,
    tx: broadcast::Sender<Msg>,
    shutdown: watch::Receiver<bool>,
}

impl StreamServer {
    /// Binds the listener (the error names the address) and starts serving. Returns the
    /// server and the estimator's publisher.
    pub fn start(
        opts: StreamOptions,
        stats: Arc<Stats>,
    ) -> anyhow::Result<(StreamServer, FramePublisher)> {
        let std_listener = std::net::TcpListener::bind(opts.addr)
            .with_context(|| format!("cannot listen on {} ([serve] tcp)", opts.addr))?;
        std_listener.set_nonblocking(true)?;
        let local_addr = std_listener.local_addr()?;
        if !local_addr.ip().is_loopback() {
            eprintln!(
                "imupose: warning: live stream on {local_addr} is reachable from the network"
            );
        }
        let (ptx, prx) = rtrb::RingBuffer::new(RING_FRAMES);
        let (wake_tx, wake_rx) = std::os::unix::net::UnixDatagram::pair()
            .context("cannot create the estimator wake-up socket")?;
        wake_tx.set_nonblocking(true)?;
        wake_rx.set_nonblocking(true)?;
        let (stx, srx) = watch::channel(false);
        let (wtx, wrx) = mpsc::unbounded_channel();
        let ended = Arc::new(tokio::sync::Notify::new());
        let ended2 = ended.clone();
        let cap = ((opts.buffer_s * f64::from(BASE_RATE_HZ)).ceil() as usize).max(16);
        let (btx, _) = broadcast::channel(cap);
        let shared = Arc::new(Shared {
            opts,
            stats: stats.clone(),
            tx: btx,
            shutdown: srx,
        });
        let thread = std::thread::Builder::new()
            .name("imupose-net".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        eprintln!("imupose: error: cannot start the network runtime: {e}");
                        return;
                    }
                };
                rt.block_on(async move {
                    let listener = match TcpListener::from_std(std_listener) {
                        Ok(l) => l,
                        Err(e) => {
                            eprintln!("imupose: error: listener: {e}");
                            return;
                        }
                    };
                    let wake = match tokio::net::UnixDatagram::from_std(wake_rx) {
                        Ok(w) => w,
                        Err(e) => {
                            eprintln!("imupose: error: wake-up socket: {e}");
                            return;
                        }
                    };
                    let hub = tokio::spawn(hub(shared.clone(), prx, wake, wrx, ended2));
                    accept_loop(shared.clone(), listener).await;
                    let _ = hub.await;
                    // Give client tasks a moment to send their `bye` and close.
                    let deadline = tokio::time::Instant::now() + Duration::from_millis(300);
                    while shared.stats.clients.load(Relaxed) > 0
                        && tokio::time::Instant::now() < deadline
                    {
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                });
            })?;
        Ok((
            StreamServer {
                local_addr,
                shutdown: stx,
                warner: Warner { tx: wtx },
                thread: Some(thread),
                ended,
            },
            FramePublisher {
                tx: ptx,
                stats,
                wake: wake_tx,
            },
        ))
    }

    /// The bound address (useful with port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// A handle that sends `warning` messages to all clients.
    pub fn warner(&self) -> Warner {
        self.warner.clone()
    }

    /// Resolves when the publisher was dropped and every frame it sent went out (the
    /// source ended); clients got an `end` message.
    pub async fn source_ended(&self) {
        self.ended.notified().await
    }

    /// Sends `bye` to every client, closes them and stops the network thread (≤ ~0.3 s).
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        let _ = self.shutdown.send(true);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for StreamServer {
    fn drop(&mut self) {
        self.stop();
    }
}

// ---------------------------------------------------------------------------------------
// Serialisation: into a caller's reused buffer, no allocation once it has grown.

fn num(buf: &mut Vec<u8>, v: f64, decimals: usize) {
    if v.is_finite() {
        let _ = write!(buf, "{v:.decimals$}");
    } else {
        buf.extend_from_slice(b"null");
    }
}

fn num_list(buf: &mut Vec<u8>, vs: &[f64], decimals: usize) {
    buf.push(b'[');
    for (i, v) in vs.iter().enumerate() {
        if i > 0 {
            buf.push(b',');
        }
        num(buf, *v, decimals);
    }
    buf.push(b']');
}

fn bool_list(buf: &mut Vec<u8>, vs: &[bool]) {
    buf.push(b'[');
    for (i, v) in vs.iter().enumerate() {
        if i > 0 {
            buf.push(b',');
        }
        buf.extend_from_slice(if *v { b"true" } else { b"false" });
    }
    buf.push(b']');
}

/// Appends one `sample` line (with its `\n`) for `f` to `buf`: angles to 0.001 deg,
/// velocities to 0.01 deg/s, time to 1 µs; non-finite numbers become `null`.
pub fn write_sample(buf: &mut Vec<u8>, f: &JointFrame) {
    let _ = write!(buf, "{{\"type\":\"sample\",\"seq\":{},\"time_s\":", f.seq);
    num(buf, f.time_s, 6);
    buf.extend_from_slice(b",\"angles\":");
    num_list(buf, &f.angles_deg, 3);
    buf.extend_from_slice(b",\"velocities\":");
    num_list(buf, &f.velocities_deg_s, 2);
    buf.extend_from_slice(b",\"sensor_fresh\":");
    bool_list(buf, &f.sensor_fresh);
    buf.extend_from_slice(b",\"joint_fresh\":");
    bool_list(buf, &f.joint_fresh);
    buf.extend_from_slice(if f.settled {
        b",\"settled\":true}\n"
    } else {
        b",\"settled\":false}\n"
    });
}

/// The `hello` line for a client that receives every `decimation`-th step.
pub fn hello_line(leg: &str, decimation: u32) -> String {
    let v = serde_json::json!({
        "type": "hello",
        "schema": SCHEMA,
        "rate_hz": f64::from(BASE_RATE_HZ) / f64::from(decimation),
        "base_rate_hz": BASE_RATE_HZ,
        "decimation": decimation,
        "leg": leg,
        "angles": ANGLE_NAMES,
        "velocities": ANGLE_NAMES,
        "sensors": SensorId::ALL.map(SensorId::name),
        "joints": JOINT_NAMES,
        "units": {"angles": "deg", "velocities": "deg/s", "time": "s"},
        "server": concat!("imupose ", env!("CARGO_PKG_VERSION")),
    });
    format!("{v}\n")
}

/// The divisor of 200 nearest to `requested_hz` (ties go to the higher rate), returned
/// as the decimation factor 200 / rate. `None` for a non-positive or non-finite request.
pub fn decimation_for(requested_hz: f64) -> Option<u32> {
    if !requested_hz.is_finite() || requested_hz <= 0.0 {
        return None;
    }
    let mut best = (f64::INFINITY, 1u32);
    for rate in (1..=BASE_RATE_HZ)
        .rev()
        .filter(|r| BASE_RATE_HZ.is_multiple_of(*r))
    {
        let d = (f64::from(rate) - requested_hz).abs();
        if d < best.0 {
            best = (d, BASE_RATE_HZ / rate);
        }
    }
    Some(best.1)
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
    let v = serde_json::json!({
        "type": "status",
        "uptime_s": (st.now_s() * 1000.0).round() / 1000.0,
        "clients": st.clients.load(Relaxed),
        "frames": {
            "produced": st.frames_produced.load(Relaxed),
            "sent": st.frames_sent.load(Relaxed),
            "dropped": st.frames_dropped.load(Relaxed),
        },
        "latency_ms": {"p50": p50 as f64 / 1000.0, "p99": p99 as f64 / 1000.0},
        "sensors": sensors,
        "clients_missed": st.client_missed.load(Relaxed),
        "clients_dropped_slow": st.clients_dropped_slow.load(Relaxed),
        "recording": {
            "file": st.record_file.lock().map(|f| f.clone()).unwrap_or(None),
            "samples": st.record_written.load(Relaxed),
            "dropped": st.record_dropped.load(Relaxed),
            "errors": st.record_errors.load(Relaxed),
        },
    });
    format!("{v}\n")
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

// ---------------------------------------------------------------------------------------

async fn hub(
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
                let line = status_line(&shared, &mut lat, &mut last_counts);
                let _ = shared.tx.send(Msg { kind: Kind::Other, bytes: Bytes::from(line) });
            }
            Some(w) = warnings.recv() => {
                let line = format!("{}\n", serde_json::json!({"type": "warning", "message": w}));
                let _ = shared.tx.send(Msg { kind: Kind::Other, bytes: Bytes::from(line) });
            }
        }
    }
}

async fn accept_loop(shared: Arc<Shared>, listener: TcpListener) {
    let mut shutdown = shared.shutdown.clone();
    loop {
        tokio::select! {
            _ = shutdown.changed() => break,
            r = listener.accept() => match r {
                Ok((sock, peer)) => {
                    if shared.stats.clients.load(Relaxed) >= shared.opts.max_clients {
                        tokio::spawn(refuse(sock, shared.opts.max_clients));
                        continue;
                    }
                    shared.stats.clients.fetch_add(1, Relaxed);
                    shared.stats.clients_total.fetch_add(1, Relaxed);
                    let rx = shared.tx.subscribe();
                    let sh = shared.clone();
                    tokio::spawn(async move {
                        if let Err(e) = client(sh.clone(), sock, rx).await {
                            eprintln!("imupose: client {peer}: {e}");
                        }
                        sh.stats.clients.fetch_sub(1, Relaxed);
                    });
                }
                Err(e) => {
                    // EMFILE and friends: back off instead of spinning.
                    eprintln!("imupose: accept: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        }
    }
}

async fn refuse(mut sock: TcpStream, max: usize) {
    let line = format!(
        "{}\n",
        serde_json::json!({"type": "error", "message": format!("too many clients (max_clients = {max})")})
    );
    let _ = tokio::time::timeout(Duration::from_millis(500), sock.write_all(line.as_bytes())).await;
    let _ = sock.shutdown().await;
}

/// Parses a client's control line: `{"rate_hz": N}`. Returns the decimation or an error.
fn parse_control(line: &[u8]) -> Result<u32, String> {
    let v: serde_json::Value =
        serde_json::from_slice(line.trim_ascii()).map_err(|e| format!("not JSON: {e}"))?;
    let r = v
        .get("rate_hz")
        .and_then(serde_json::Value::as_f64)
        .ok_or("expected {\"rate_hz\": N}")?;
    decimation_for(r).ok_or_else(|| format!("rate_hz must be positive, got {r}"))
}

enum WriteEnd {
    Stop,
    TimedOut,
    Failed,
}

async fn write_all_or_stop(
    wr: &mut tokio::net::tcp::OwnedWriteHalf,
    buf: &[u8],
    timeout: Duration,
    shutdown: &mut watch::Receiver<bool>,
) -> Result<(), WriteEnd> {
    tokio::select! {
        r = tokio::time::timeout(timeout, wr.write_all(buf)) => match r {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(WriteEnd::Failed),
            Err(_) => Err(WriteEnd::TimedOut),
        },
        _ = shutdown.wait_for(|s| *s) => Err(WriteEnd::Stop),
    }
}

async fn client(
    shared: Arc<Shared>,
    sock: TcpStream,
    mut rx: broadcast::Receiver<Msg>,
) -> std::io::Result<()> {
    sock.set_nodelay(true)?;
    if let Some(n) = shared.opts.send_buffer_bytes {
        socket2::SockRef::from(&sock).set_send_buffer_size(n)?;
    }
    let (rd, mut wr) = sock.into_split();
    let mut rd = BufReader::new(rd);
    let mut line: Vec<u8> = Vec::new();
    let mut out: Vec<u8> = Vec::with_capacity(16 * 1024);
    let mut decimation = 1u32;
    let mut pending: Vec<u8> = Vec::new();
    // Optional first line.
    if let Ok(r) =
        tokio::time::timeout(FIRST_LINE_WAIT, read_line_limited(&mut rd, &mut line)).await
    {
        match r {
            Ok(0) => return Ok(()),
            Ok(_) => match parse_control(&line) {
                Ok(d) => decimation = d,
                Err(e) => pending.extend_from_slice(error_line(&e).as_bytes()),
            },
            Err(e) => return Err(e),
        }
        line.clear();
    }
    let timeout = Duration::from_secs_f64(shared.opts.client_timeout_s);
    let mut shutdown = shared.shutdown.clone();
    out.extend_from_slice(hello_line(&shared.opts.leg, decimation).as_bytes());
    out.extend_from_slice(&pending);
    let mut last_seq: Option<u64> = None;
    let mut lagged: Option<u64> = None;
    let mut reader_open = true;
    let mut closed = false;
    loop {
        if closed {
            let _ = tokio::time::timeout(Duration::from_millis(200), wr.write_all(&out)).await;
            return Ok(());
        }
        if !out.is_empty() {
            match write_all_or_stop(&mut wr, &out, timeout, &mut shutdown).await {
                Ok(()) => out.clear(),
                Err(WriteEnd::Stop) => break,
                Err(WriteEnd::TimedOut) => {
                    shared.stats.clients_dropped_slow.fetch_add(1, Relaxed);
                    return Ok(());
                }
                Err(WriteEnd::Failed) => return Ok(()),
            }
        }
        tokio::select! {
            biased;
            _ = shutdown.wait_for(|s| *s) => break,
            r = rx.recv() => {
                let mut next = Some(r);
                while let Some(r) = next.take() {
                    match r {
                        Ok(m) => {
                            if let Kind::Sample(seq) = m.kind {
                                if !seq.is_multiple_of(u64::from(decimation)) {
                                    // decimated away
                                } else {
                                    if let Some(n) = lagged.take() {
                                        let missed = match last_seq {
                                            Some(l) if seq > l => (seq - l) / u64::from(decimation) - 1,
                                            _ => n,
                                        };
                                        let _ = writeln!(
                                            out,
                                            "{{\"type\":\"gap\",\"missed\":{missed},\"last_seq\":{},\"next_seq\":{seq}}}",
                                            last_seq.map_or("null".to_string(), |l| l.to_string())
                                        );
                                    }
                                    last_seq = Some(seq);
                                    out.extend_from_slice(&m.bytes);
                                }
                            } else {
                                out.extend_from_slice(&m.bytes);
                            }
                        }
                        Err(broadcast::error::RecvError::Lagged(n)) => {
                            shared.stats.client_missed.fetch_add(n, Relaxed);
                            *lagged.get_or_insert(0) += n;
                        }
                        Err(broadcast::error::RecvError::Closed) => closed = true,
                    }
                    if out.len() < 64 * 1024 && !closed {
                        next = match rx.try_recv() {
                            Ok(m) => Some(Ok(m)),
                            Err(broadcast::error::TryRecvError::Lagged(n)) => Some(Err(broadcast::error::RecvError::Lagged(n))),
                            Err(_) => None,
                        };
                    }
                }
            }
            r = read_line_limited(&mut rd, &mut line), if reader_open => {
                match r {
                    Ok(0) => return Ok(()), // client closed
                    Ok(_) => {
                        match parse_control(&line) {
                            Ok(d) => {
                                decimation = d;
                                let _ = writeln!(
                                    out,
                                    "{{\"type\":\"rate\",\"rate_hz\":{},\"decimation\":{d}}}",
                                    f64::from(BASE_RATE_HZ) / f64::from(d)
                                );
                            }
                            Err(e) => out.extend_from_slice(error_line(&e).as_bytes()),
                        }
                        line.clear();
                    }
                    Err(_) => reader_open = false,
                }
            }
        }
    }
    // Shutdown: a last `bye`, best effort.
    out.extend_from_slice(b"{\"type\":\"bye\",\"reason\":\"shutdown\"}\n");
    let _ = tokio::time::timeout(Duration::from_millis(200), wr.write_all(&out)).await;
    let _ = wr.shutdown().await;
    Ok(())
}

fn error_line(msg: &str) -> String {
    format!("{}\n", serde_json::json!({"type": "error", "message": msg}))
}

/// Reads one line of at most 4 KiB (longer lines are an error: clients send tiny ones).
/// Cancel-safe: bytes read before a cancellation stay in `line` and the next call goes on.
async fn read_line_limited<R: tokio::io::AsyncBufRead + Unpin>(
    rd: &mut R,
    line: &mut Vec<u8>,
) -> std::io::Result<usize> {
    let n = rd.read_until(b'\n', line).await?;
    if line.len() > 4096 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "control line too long",
        ));
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(seq: u64) -> JointFrame {
        JointFrame {
            seq,
            time_s: seq as f64 / 200.0,
            angles_deg: [1.0, -2.5, 3.25, 40.0, 20.0, f64::NAN, 0.0],
            velocities_deg_s: [0.0; 7],
            accelerations_deg_s2: [0.0; 7],
            sensor_fresh: [true, false, true],
            joint_fresh: [true, false, false],
            settled: true,
        }
    }

    #[test]
    fn sample_line_is_json_with_contract_fields() {
        let mut buf = Vec::new();
        write_sample(&mut buf, &frame(7));
        assert_eq!(*buf.last().unwrap(), b'\n');
        let v: serde_json::Value = serde_json::from_slice(&buf).unwrap();
        assert_eq!(v["type"], "sample");
        assert_eq!(v["seq"], 7);
        assert_eq!(v["time_s"], 0.035);
        assert_eq!(v["angles"].as_array().unwrap().len(), 7);
        assert_eq!(v["angles"][2], 3.25);
        assert!(v["angles"][5].is_null(), "NaN becomes null");
        assert_eq!(v["sensor_fresh"][1], false);
    }

    #[test]
    fn serialising_reuses_the_buffer() {
        let mut buf = Vec::with_capacity(1024);
        let ptr = buf.as_ptr();
        for s in 0..100 {
            buf.clear();
            write_sample(&mut buf, &frame(s));
        }
        assert_eq!(ptr, buf.as_ptr(), "no reallocation");
    }

    #[test]
    fn hello_is_contract_shaped() {
        let v: serde_json::Value = serde_json::from_str(&hello_line("left", 4)).unwrap();
        assert_eq!(v["type"], "hello");
        assert_eq!(v["schema"], 1);
        assert_eq!(v["rate_hz"], 50.0);
        assert_eq!(v["leg"], "left");
        assert_eq!(v["angles"][0], "ankle_internal_rotation");
        assert_eq!(v["units"]["angles"], "deg");
        assert_eq!(v["units"]["time"], "s");
    }

    #[test]
    fn decimation_picks_nearest_divisor() {
        assert_eq!(decimation_for(50.0), Some(4));
        assert_eq!(decimation_for(200.0), Some(1));
        assert_eq!(decimation_for(1000.0), Some(1));
        assert_eq!(decimation_for(60.0), Some(4)); // 50 Hz is nearest
        assert_eq!(decimation_for(30.0), Some(8)); // 25 Hz (5 away) beats 40 Hz (10 away)
        assert_eq!(decimation_for(0.1), Some(200));
        assert_eq!(decimation_for(0.0), None);
        assert_eq!(decimation_for(f64::NAN), None);
        assert_eq!(parse_control(b"{\"rate_hz\": 10}"), Ok(20));
        assert!(parse_control(b"hello").is_err());
        assert!(parse_control(b"{\"rate_hz\": -1}").is_err());
    }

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
