//! The daemon's estimator thread does not allocate per frame in steady state: it takes
//! samples from the replay source, pushes them into the estimator and the recorder's
//! queue, pops frames and publishes them to the stream's ring. A counting global
//! allocator keeps a per-thread count; a probe estimator (wrapping the real pipeline)
//! records the count at every frame, on the estimator thread, into pre-reserved memory.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use imupose_daemon::config::Config;
use imupose_daemon::replay_source::ReplayFeed;
use imupose_daemon::{Daemon, DaemonParts, Estimator};
use imupose_pipeline::types::{ImuSample, JointFrame};
use imupose_testkit::alloc::allocations_on_this_thread;
use imupose_testkit::daemon::demo_files;
use imupose_testkit::temp_dir;

#[global_allocator]
static GLOBAL: imupose_testkit::alloc::Counting = imupose_testkit::alloc::Counting;

const CAP: usize = 8000;

struct Probe {
    inner: imupose_pipeline::Runner,
    rows: Vec<u64>,
    out: Arc<Mutex<Vec<u64>>>,
}

impl Estimator for Probe {
    fn push(&mut self, s: ImuSample) -> bool {
        self.inner.push(s)
    }
    fn pop(&mut self) -> Option<JointFrame> {
        let f = self.inner.pop();
        if f.is_some() && self.rows.len() < CAP {
            self.rows.push(allocations_on_this_thread());
        }
        f
    }
    fn finish(&mut self) {
        self.inner.finish()
    }
}

impl Drop for Probe {
    fn drop(&mut self) {
        *self.out.lock().unwrap() = std::mem::take(&mut self.rows);
    }
}

#[test]
fn estimator_thread_does_not_allocate_per_frame() {
    let d = temp_dir("alloc");
    let (rec_path, session_path) = demo_files();
    let cfg_path = d.join("imupose.toml");
    let text = format!(
        "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\n[record]\nenabled = true\ndir = \"recs\"\n[replay]\nrecording = {:?}\nrealtime = false\nloop = false\n",
        session_path.display().to_string(),
        rec_path.display().to_string()
    );
    std::fs::write(&cfg_path, &text).unwrap();
    let config = Config::load(&cfg_path).unwrap();
    let session = imupose_formats::session::Session::load(&session_path).unwrap();
    let pipeline = imupose_offline::replay::build_pipeline(&session, None, None, false).unwrap();
    let rec = imupose_formats::recording::Recording::read_csv(&rec_path).unwrap();
    let out = Arc::new(Mutex::new(Vec::new()));
    let probe = Probe {
        inner: pipeline,
        rows: Vec::with_capacity(CAP),
        out: out.clone(),
    };
    let daemon = Daemon::start(
        &config,
        DaemonParts {
            estimator: Box::new(probe),
            source: Box::new(ReplayFeed::new(rec.samples, false, false, "demo").unwrap()),
            leg: "right".into(),
            session_text: Some(session.text.clone()),
        },
    )
    .unwrap();
    // Wait for the whole recording to go through (the probe is dropped at the end of the
    // estimator thread, which hands over its rows).
    let t = Instant::now();
    while out.lock().unwrap().is_empty() {
        assert!(t.elapsed() < Duration::from_secs(60), "the replay finishes");
        std::thread::sleep(Duration::from_millis(20));
    }
    daemon.shutdown();
    let rows = out.lock().unwrap().clone();
    assert!(rows.len() > 2000, "{} frames", rows.len());
    let warm = 200;
    let steady = &rows[warm..];
    let grew = steady.last().unwrap() - steady[0];
    eprintln!(
        "{} frames; allocations on the estimator thread: {} before frame {warm}, +{grew} after",
        rows.len(),
        steady[0]
    );
    assert_eq!(
        grew,
        0,
        "the estimator thread allocated {grew} times over {} frames in steady state",
        steady.len()
    );
}
