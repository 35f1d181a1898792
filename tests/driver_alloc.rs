//! The driver's reader thread does not allocate per sample in steady state. A counting
//! global allocator keeps a per-thread count; the sink, which runs on the reader thread,
//! records the count at every sample (into pre-reserved memory, so it allocates nothing
//! itself).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use imupose_e2e::pty::EmulatorProcess;
use imupose_testkit::alloc::{allocations_on_this_thread, arm_trace, disarm_trace, traces};
use imupose_testkit::proc::wait_until;
use imupose_testkit::temp_dir;
use imupose_threespace::driver::{
    ChannelSink, Driver, DriverConfig, DriverEvent, DriverSample, Port, ReadOutcome, SampleSink,
    SensorId, WiredSensor, channel,
};

#[global_allocator]
static GLOBAL: imupose_testkit::alloc::Counting = imupose_testkit::alloc::Counting;

const CAP: usize = 4000;
/// Samples skipped before steady state (the clock window and first buckets fill).
const STEADY: usize = 100;

/// Forwards each sample to the crate's [`ChannelSink`] (so its sending path is measured
/// too), then records (sensor time, allocations so far on this thread, events so far),
/// without allocating while below capacity.
struct AllocProbe {
    forward: ChannelSink,
    rows: Vec<(u64, u64, u64)>,
    out: Arc<Mutex<Vec<(u64, u64, u64)>>>,
    events: u64,
}

impl SampleSink for AllocProbe {
    fn sample(&mut self, s: DriverSample) {
        self.forward.sample(s);
        if self.rows.len() < CAP {
            self.rows
                .push((s.sensor_time_us, allocations_on_this_thread(), self.events));
        }
        // In steady state, the next allocation on this thread records where it was made.
        if self.rows.len() > STEADY && self.rows.len() < CAP {
            arm_trace();
        } else {
            disarm_trace();
        }
    }
    fn event(&mut self, _e: DriverEvent) {
        self.events += 1;
    }
}

impl Drop for AllocProbe {
    fn drop(&mut self) {
        if let Ok(mut o) = self.out.lock() {
            *o = std::mem::take(&mut self.rows);
        }
    }
}

#[test]
fn reader_thread_does_not_allocate_per_sample() {
    let dir = temp_dir("alloc");
    let link = dir.join("tibia");
    let emu = EmulatorProcess::spawn(&link, &["--sensors", "tibia", "--duration", "30"])
        .expect("emulator");
    let out = Arc::new(Mutex::new(Vec::new()));
    let out2 = out.clone();
    let (tx, rx) = channel(2 * CAP);
    let h = Driver::start_with(
        DriverConfig {
            wired: vec![WiredSensor {
                role: SensorId::Tibia,
                port: link.clone(),
                serial: None,
            }],
            ..imupose_e2e::pty::driver_defaults()
        },
        move |_| {
            Box::new(AllocProbe {
                forward: tx.clone(),
                rows: Vec::with_capacity(CAP),
                out: out2.clone(),
                events: 0,
            })
        },
    )
    .expect("driver");
    // Until 600 samples went through (2.5 s on a quiet machine), however loaded it is.
    wait_until(
        "600 samples from the emulator",
        Duration::from_secs(90),
        || h.counters(SensorId::Tibia).is_some_and(|c| c.frames >= 600),
    );
    let c = h.counters(SensorId::Tibia).unwrap();
    h.stop(); // joins the reader thread, which drops the probe
    drop(emu);
    let rows = out.lock().unwrap().clone();
    let mut forwarded = Vec::new();
    rx.recv_batch(&mut forwarded, 2 * CAP, Duration::from_millis(100));
    assert_eq!(
        forwarded.len(),
        rows.len(),
        "every sample went through the channel"
    );
    assert_eq!(rx.dropped(), 0);
    assert_eq!(c.reconnects, 0, "{c:?}");
    assert!(rows.len() > 300, "only {} samples", rows.len());
    // Skip the first 100 samples (the clock window and first buckets fill); after that,
    // no allocation at all between one sample and the next.
    // The probe does count on this thread: connecting allocated (strings, events).
    assert!(rows[0].1 > 0, "the allocation counter saw nothing at all");
    let steady = &rows[STEADY..];
    let allocs = steady.last().unwrap().1 - steady[0].1;
    let events = steady.last().unwrap().2 - steady[0].2;
    // Between two samples with no driver event in between (an event, such as a sensor
    // falling silent while the host stalls, carries strings and may allocate), nothing.
    let per_sample: u64 = steady
        .windows(2)
        .filter(|w| w[1].2 == w[0].2)
        .map(|w| w[1].1 - w[0].1)
        .sum();
    eprintln!(
        "{} steady-state samples, {allocs} allocations on the reader thread, {events} events; {c:?}",
        steady.len()
    );
    if per_sample != 0 {
        for (n, trace) in traces() {
            eprintln!("allocation #{n} on the reader thread in steady state:\n{trace}");
        }
    }
    assert_eq!(
        per_sample, 0,
        "the reader thread allocated in steady state between samples (backtraces above)"
    );
    assert!(
        events <= 2,
        "{events} driver events in steady state on a clean link"
    );
}

/// A read that times out on a silent port allocates nothing (`serialport`'s own timeout
/// path boxes an error message: six allocations per silent read, 120 in these 20 before the
/// fix, which the reader thread made whenever a sensor paused longer than the read
/// timeout, e.g. a stalled host).
#[test]
fn a_read_timeout_on_a_silent_port_does_not_allocate() {
    let dir = temp_dir("alloc-silent");
    let link = dir.join("tibia");
    // The emulator sends nothing until it is asked to.
    let _emu = EmulatorProcess::spawn(&link, &["--sensors", "tibia", "--duration", "30"])
        .expect("emulator");
    let mut port = Port::open(&link, Duration::from_millis(3)).expect("port");
    let mut buf = [0u8; 256];
    let _ = port.read(&mut buf); // first use of the thread's locals, outside the count
    let before = allocations_on_this_thread();
    let mut timeouts = 0;
    for _ in 0..20 {
        match port.read(&mut buf) {
            ReadOutcome::Timeout => timeouts += 1,
            other => panic!("a silent port read {other:?}"),
        }
    }
    let allocs = allocations_on_this_thread() - before;
    assert_eq!(timeouts, 20);
    assert_eq!(allocs, 0, "{allocs} allocations in 20 silent reads");
}
