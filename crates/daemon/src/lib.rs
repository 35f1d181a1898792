//! The daemon's outer shell: config, live stream, recording, sd_notify, and the wiring of
//! a sample source through the estimator to them.
//!
//! Threads of a running daemon:
//!
//! - `imupose-est`: the estimator thread. It takes samples from the [`SampleSource`],
//!   pushes each into the estimator and the recorder's queue, pops the 200 Hz frames and
//!   publishes them. Every hand-off is a wait-free SPSC ring (rtrb); nothing on this
//!   thread blocks on another thread or allocates per frame (the batch buffer is reused).
//! - `imupose-net`: tokio current-thread runtime: serialisation, fan-out, clients.
//! - `imupose-rec`: the recording writer.
//! - `imupose-sup`: once per `status_interval_s`, sd_notify `STATUS=`; `WATCHDOG=1` while
//!   the estimator loop and the network task are alive, whatever the sensors do
//!   ([`notify::should_ping`]).
//! - the caller's thread waits for SIGTERM/SIGINT or the end of the source.

pub mod config;
pub mod hardware_source;
pub mod heap;
pub mod live;
pub mod net;
pub mod notify;
pub mod publish;
pub mod recorder;
pub mod replay_source;
pub mod sessions;
pub mod stats;

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::Context as _;
use imupose_pipeline::runner::{drive, drive_end};
use imupose_pipeline::types::{ImuSample, JointFrame, SensorId};

use config::Config;
use net::{StreamOptions, StreamServer, http};
use notify::{Liveness, Notifier};
use publish::FramePublisher;
use recorder::{Recorder, RecorderOptions, SampleTx};
use stats::Stats;

/// What the daemon needs of an estimator: raw samples in, 200 Hz frames out (the
/// pipeline crate's trait; the daemon runs an `imupose_pipeline::Runner`).
pub use imupose_pipeline::runner::Estimator;

/// What a source may use once the daemon is up (its counters and the stream's warnings).
#[derive(Clone)]
pub struct SourceContext {
    /// The daemon's counters; `stats.epoch()` is the live session clock's zero.
    pub stats: Arc<Stats>,
    /// Sends `warning` messages to stream clients.
    pub warner: publish::Warner,
}

/// Where samples come from: a recording ([`replay_source::ReplayFeed`]) or the 3-Space
/// driver ([`hardware_source::HardwareSource`]).
pub trait SampleSource: Send + 'static {
    /// Called once, after the stream is bound and before the estimator thread starts
    /// (sensor drivers start their reader threads here).
    fn start(&mut self, _ctx: &SourceContext) -> anyhow::Result<()> {
        Ok(())
    }
    /// Appends the next batch of samples to `out`, waiting (in slices of ≤ 20 ms that
    /// check `stop`) until they are due. Returns false when the source has ended or
    /// `stop` was raised.
    fn next_batch(&mut self, stop: &AtomicBool, out: &mut Vec<ImuSample>) -> bool;
    /// The sensors this source delivers.
    fn sensors(&self) -> Vec<SensorId>;
    /// True when the source paces itself (live sensors, real-time replay); false when it
    /// delivers as fast as it can, in which case the estimator thread waits for room in
    /// the stream's ring instead of dropping frames.
    fn paced(&self) -> bool;
    /// One line describing the source, for logs and recording headers.
    fn describe(&self) -> String;
}

/// Everything besides the config that [`Daemon::start`] needs.
pub struct DaemonParts {
    /// The estimator: the runner of the daemon's recipe (`imupose_offline::replay::build_pipeline`),
    /// or anything else behind [`Estimator`].
    pub estimator: Box<dyn Estimator + Send>,
    /// The source of samples.
    pub source: Box<dyn SampleSource>,
    /// The squatting leg, `right` or `left` (the `leg` of `hello`).
    pub leg: String,
    /// The session file's text, embedded in recordings.
    pub session_text: Option<String>,
}

/// A running daemon.
pub struct Daemon {
    stats: Arc<Stats>,
    server: Option<StreamServer>,
    recorder: Option<Recorder>,
    estimator: Option<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    supervisor: Option<JoinHandle<()>>,
    sup_stop: Arc<AtomicBool>,
    notifier: Arc<Notifier>,
    sessions: Option<Arc<sessions::Sessions>>,
}

fn status_text(stats: &Stats, stale_after_s: f64) -> String {
    let (live, expected) = stats.streaming_count(stale_after_s);
    let mut s = format!(
        "{live}/{expected} sensors streaming, {} clients, {} frames",
        stats.clients.load(Relaxed),
        stats.frames_produced.load(Relaxed)
    );
    if let Some(e) = stats.record_error.lock().ok().and_then(|e| e.clone()) {
        s.push_str("; ");
        s.push_str(&e);
    }
    s
}

impl Daemon {
    /// Binds the stream, opens the recording (a failure there is a warning, not fatal),
    /// starts the estimator thread and, once all of that is up, sends `READY=1`.
    pub fn start(config: &Config, parts: DaemonParts) -> anyhow::Result<Daemon> {
        let stats = Arc::new(Stats::new());
        // the session archive's place (docs/archive.md): beside the recordings, or the
        // clinic's server of `[archive] url`, for the recorder's and the API's opens
        imupose_archive::set_process_store(config.archive.store());
        if let imupose_archive::Store::Postgres(s) = config.archive.store() {
            tracing::info!(
                "archive on {} as station {}",
                imupose_archive::redacted(&s.url),
                s.station
            );
        }
        for id in parts.source.sensors() {
            stats.sensors[id.index()].expected.store(true, Relaxed);
        }
        let notifier = Arc::new(Notifier::from_env());
        let mut opts = StreamOptions::from_config(config, &parts.leg)?;
        // Patient sessions come with the HTTP API ([serve] http).
        let (sessions, control) = match http::options_from_config(config)? {
            Some(h) => {
                opts.http = Some(h);
                let (s, rx) = sessions::Sessions::new(
                    config,
                    stats.clone(),
                    &parts.leg,
                    parts.session_text.as_deref().unwrap_or(""),
                    None,
                );
                (Some(s), Some(rx))
            }
            None => (None, None),
        };
        let (server, publisher) =
            StreamServer::start_with(opts, stats.clone(), sessions.clone())
                .with_context(|| format!("{}: key `serve.tcp`", config.path.display()))?;
        // The network thread is on the latency path too (newest input -> fan-out).
        for got in
            imupose_threespace::rt::raise_threads_named("imupose-net", config.realtime.priority)
        {
            tracing::info!("network thread: {got}");
        }
        let warner = server.warner();
        tracing::info!(
            "live stream on {} ({})",
            server.local_addr(),
            parts.source.describe()
        );
        if let Some(s) = &sessions {
            s.set_warner(warner.clone());
            if let Some(a) = server.http_addr() {
                tracing::info!("dashboard on {}://{a}/", server.http_scheme());
            }
        }

        let mut recorder = None;
        let mut sample_tx = None;
        if config.record.enabled {
            // With the HTTP API the config's session has an id like the API's (`S1-…`):
            // its recording is named by it and says it, as theirs do, so that the archive
            // and the report know the session.
            let first_id = sessions.as_ref().and_then(|s| s.current_id());
            let mut comments = Vec::new();
            if let Some(id) = &first_id {
                comments.push(format!("session id: {id} (the config's session)"));
            }
            let ropts = RecorderOptions {
                flush_interval_s: config.record.flush_interval_s,
                sync_interval_s: config.record.sync_interval_s,
                queue_samples: config.record.queue_samples,
                comments: [
                    comments,
                    vec![format!(
                        "config: {}",
                        std::fs::canonicalize(&config.path)
                            .unwrap_or(config.path.clone())
                            .display()
                    )],
                    vec![
                        format!("session: {}", config.session.display()),
                        format!("source: {}", parts.source.describe()),
                        "clock: time_s is the session clock (host monotonic seconds for live sensors)"
                            .into(),
                    ],
                ]
                .concat(),
                session_text: parts.session_text.clone(),
                file_stem: first_id,
                // (real sensors stream their compass: recorded for offline use)
                compass: config.source.is_hardware(),
            };
            let w = warner.clone();
            let warn = Box::new(move |m: &str| {
                tracing::warn!("{m}");
                w.warn(m);
            });
            match Recorder::start(&config.record.dir, ropts, stats.clone(), warn) {
                Ok((r, tx)) => {
                    match r.path() {
                        Some(p) => tracing::info!("recording to {}", p.display()),
                        None => tracing::warn!(
                            "recording to {} once it can be written",
                            config.record.dir.display()
                        ),
                    }
                    match &sessions {
                        Some(s) => s.adopt_recorder(r),
                        None => recorder = Some(r),
                    }
                    sample_tx = Some(tx);
                }
                Err(e) => {
                    let m = format!("recording disabled: {e:#}");
                    tracing::warn!("{m}");
                    warner.warn(&m);
                }
            }
        }

        let mut src = parts.source;
        src.start(&SourceContext {
            stats: stats.clone(),
            warner: warner.clone(),
        })?;
        let stop = Arc::new(AtomicBool::new(false));
        let live = Arc::new(Liveness::default());
        let estimator = {
            let stop = stop.clone();
            let stats = stats.clone();
            let est = parts.estimator;
            let live = live.clone();
            let warner = warner.clone();
            let priority = config.realtime.priority;
            std::thread::Builder::new()
                .name("imupose-est".into())
                .spawn(move || {
                    if priority > 0 {
                        let got = imupose_threespace::rt::raise_current_thread(priority);
                        tracing::info!("estimator thread: {got}");
                    }
                    estimator_loop(
                        est, src, publisher, sample_tx, &stats, &stop, live, control, warner,
                    )
                })?
        };

        notifier.ready(&status_text(&stats, config.sensors.stale_after_s));
        let sup_stop = Arc::new(AtomicBool::new(false));
        let supervisor = {
            let (stats, notifier, sup_stop) = (stats.clone(), notifier.clone(), sup_stop.clone());
            let stale = config.sensors.stale_after_s;
            let status_every = Duration::from_secs_f64(config.serve.status_interval_s);
            let warner = warner.clone();
            std::thread::Builder::new()
                .name("imupose-sup".into())
                .spawn(move || {
                    supervise(
                        &stats,
                        &notifier,
                        &sup_stop,
                        stale,
                        status_every,
                        &live,
                        &warner,
                    )
                })?
        };
        Ok(Daemon {
            stats,
            server: Some(server),
            recorder,
            estimator: Some(estimator),
            stop,
            supervisor: Some(supervisor),
            sup_stop,
            notifier,
            sessions,
        })
    }

    /// The HTTP server's address, when `[serve] http` is set.
    pub fn http_addr(&self) -> Option<std::net::SocketAddr> {
        self.server.as_ref().and_then(StreamServer::http_addr)
    }

    /// The stream's bound address.
    pub fn local_addr(&self) -> std::net::SocketAddr {
        self.server
            .as_ref()
            .map(StreamServer::local_addr)
            .expect("running")
    }

    /// The daemon's counters.
    pub fn stats(&self) -> &Arc<Stats> {
        &self.stats
    }

    /// The recording file, when recording.
    pub fn recording_path(&self) -> Option<std::path::PathBuf> {
        self.recorder
            .as_ref()
            .and_then(Recorder::path)
            .or_else(|| self.sessions.as_ref().and_then(|s| s.recording_path()))
    }

    /// Serves until SIGTERM or SIGINT (or the end of a non-looping source), then shuts
    /// down cleanly.
    pub fn run_until_signal(self) -> anyhow::Result<()> {
        use tokio::signal::unix::{SignalKind, signal};
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let why = rt.block_on(async {
            let mut term = signal(SignalKind::terminate())?;
            let mut int = signal(SignalKind::interrupt())?;
            let server = self.server.as_ref().expect("running");
            anyhow::Ok(tokio::select! {
                _ = term.recv() => "SIGTERM",
                _ = int.recv() => "SIGINT",
                _ = server.source_ended() => "end of source",
            })
        })?;
        tracing::info!("{why}: shutting down");
        let estimator_ok = self.shutdown();
        // A source only ends by itself for a non-looping replay; an estimator thread that
        // died is a failure (non-zero exit, so that systemd restarts the daemon).
        anyhow::ensure!(
            estimator_ok,
            "the estimator thread failed (see the log above)"
        );
        Ok(())
    }

    /// Stops the source and estimator, flushes and syncs the recording, says `bye` to
    /// clients and closes them. Takes well under a second. Returns false when the
    /// estimator thread had panicked.
    pub fn shutdown(mut self) -> bool {
        self.stop_all()
    }

    fn stop_all(&mut self) -> bool {
        self.notifier.stopping();
        self.stop.store(true, Relaxed);
        let mut ok = true;
        if let Some(t) = self.estimator.take() {
            ok = t.join().is_ok();
        }
        if let Some(s) = self.sessions.take() {
            // Closes the session's recording and calls the session-end hook.
            s.end_current();
        }
        if let Some(r) = self.recorder.take()
            && let Some(p) = r.finish()
        {
            tracing::info!(
                "recording {} closed ({} samples, {} lost)",
                p.display(),
                self.stats.record_written.load(Relaxed),
                self.stats.record_dropped.load(Relaxed)
            );
        }
        if let Some(s) = self.server.take() {
            s.shutdown();
        }
        self.sup_stop.store(true, Relaxed);
        if let Some(t) = self.supervisor.take() {
            t.thread().unpark();
            let _ = t.join();
        }
        ok
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if self.estimator.is_some() || self.server.is_some() {
            self.stop_all();
        }
    }
}

/// The `warning` a sensor's move on its segment sends ([`imupose_pipeline::estimator::MountMoves`]).
pub fn mount_move_warning(m: &imupose_pipeline::estimator::MountMoves) -> String {
    format!(
        "the tibia or thigh sensor moved on the leg ({:.1}° since the last standing, at {:.1} s): \
         check its strap, then start a new session from a quiet standing so that the mounts are \
         measured again; until then the estimator refits the mount that moved from the next \
         squats, where it can tell which one it was",
        m.last_deg, m.last_time_s
    )
}

#[allow(clippy::too_many_arguments)] // the loop's inputs, each from its own owner
fn estimator_loop(
    mut est: Box<dyn Estimator + Send>,
    mut src: Box<dyn SampleSource>,
    mut publ: FramePublisher,
    mut rec: Option<SampleTx>,
    stats: &Stats,
    stop: &AtomicBool,
    live: Arc<Liveness>,
    mut control: Option<sessions::ControlRx>,
    warner: publish::Warner,
) {
    let live = notify::ExitGuard(live);
    let mut batch: Vec<ImuSample> = Vec::with_capacity(256);
    // The guided calibration's copy of the samples (daemon::sessions).
    let mut tap: Option<SampleTx> = None;
    let paced = src.paced();
    let mut ended = false;
    let mut bias_at = 0_u64;
    while !ended {
        if let Some(c) = &mut control {
            // A new patient session (POST /api/session) or the calibration tap.
            sessions::apply_controls(c, &mut est, &mut rec, &mut tap, &mut publ);
        }
        batch.clear();
        live.0.in_source(true);
        let more = src.next_batch(stop, &mut batch);
        live.0.in_source(false);
        if !more {
            if stop.load(Relaxed) {
                break;
            }
            ended = true;
        }
        let now = stats.now_ns();
        // The estimator gets the values the recording stores (6, 5 and 3 decimals), so
        // that a replay of the recording reproduces this stream exactly. Real sensors'
        // recordings carry the compass (slot 0x25) in the optional mag columns; the daemon's
        // estimator uses it only with `[estimator] compass = true` (off by default:
        // docs/estimator.md, "The compass"); `imupose evaluate --real --compass` can too.
        for s in batch.iter_mut() {
            *s = imupose_formats::recording::as_recorded(s);
        }
        for s in &batch {
            stats.sample_in(s.sensor, now);
            if let Some(r) = rec.as_mut() {
                r.push(s);
            }
            if let Some(t) = tap.as_mut() {
                t.push(s);
            }
        }
        // Live, a batch may complete hundreds of frames at once (the first sample after
        // every sensor was silent completes the whole outage): wait up to 100 ms per batch
        // for the network thread to make room before a frame is dropped (and counted; the
        // clients get a `gap`). As fast as possible (unpaced replay): wait for room.
        let mut wait_budget_ms: u32 = if paced { 100 } else { u32::MAX };
        let mut publish = |f: &JointFrame| {
            while publ.free_slots() == 0 && !stop.load(Relaxed) && wait_budget_ms > 0 {
                std::thread::sleep(Duration::from_millis(1));
                wait_budget_ms -= 1;
            }
            publ.publish(f, now);
            ControlFlow::Continue(())
        };
        let refused = |s: &ImuSample| {
            stats.sensors[s.sensor.index()]
                .refused
                .fetch_add(1, Relaxed);
        };
        let _ = drive(&mut est, &batch, refused, &mut publish);
        if ended {
            // The source ended: flush what waits for lagging sensors.
            let _ = drive_end(&mut est, &mut publish);
        }
        // The bias estimates for `status`, a few times a second (18 atomic stores).
        if now.saturating_sub(bias_at) > 200_000_000 {
            bias_at = now;
            if let Some(peak) = est.innovation_peak() {
                stats.set_innovation_peak(peak);
            }
            if let Some((b, bound)) = est.accel_bias() {
                stats.set_accel_bias(&b, bound);
            }
            let compass = est.compass_counts();
            stats.compass_on.store(compass.is_some(), Relaxed);
            if let Some((used, refused)) = compass {
                for k in 0..3 {
                    stats.compass_used[k].store(used[k], Relaxed);
                    stats.compass_refused[k].store(refused[k], Relaxed);
                }
            }
            if let Some(m) = est.mount_moves() {
                for (k, n) in [m.refits[0], m.refits[1], m.refits_declined]
                    .into_iter()
                    .enumerate()
                {
                    stats.mount_refits[k].store(n, Relaxed);
                }
                let before = stats.mount_moves.swap(m.count, Relaxed);
                if m.count > before {
                    // (a new session's estimator starts again from 0)
                    let text = mount_move_warning(&m);
                    tracing::warn!("{text}");
                    warner.warn(&text);
                }
            }
        }
        live.0.beat();
    }
}

fn supervise(
    stats: &Stats,
    notifier: &Notifier,
    stop: &AtomicBool,
    stale_after_s: f64,
    status_every: Duration,
    live: &Liveness,
    warner: &publish::Warner,
) {
    let watchdog = notifier.watchdog();
    let tick = watchdog
        .map_or(status_every, |w| (w / 4).min(status_every))
        .max(Duration::from_millis(10));
    let mut last_status = std::time::Instant::now();
    let mut last_text = String::new();
    while !stop.load(Relaxed) {
        // Woken early by `unpark` on shutdown.
        std::thread::park_timeout(tick);
        if stop.load(Relaxed) {
            break;
        }
        if let Some(w) = watchdog
            && notify::should_ping(live, warner.is_connected(), w)
        {
            notifier.watchdog_ping();
        }
        if last_status.elapsed() >= status_every {
            last_status = std::time::Instant::now();
            let text = status_text(stats, stale_after_s);
            if text != last_text {
                notifier.status(&text);
                last_text = text;
            }
        }
    }
}
