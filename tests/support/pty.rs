//! Helpers for the driver's end-to-end tests: a temporary directory, an `imupose emulate`
//! child process behind a pty link, and the emulator's `--sent-log`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};

use imupose_testkit::imupose_bin;

/// A running `imupose emulate --link LINK ...` process. Dropping it kills it.
pub struct EmulatorProcess {
    child: Child,
    /// The link the emulator serves on.
    pub link: PathBuf,
}

impl EmulatorProcess {
    /// Starts `imupose emulate --link LINK ARGS...` and waits (up to 20 s) until it prints
    /// the link on standard output (its readiness signal).
    ///
    /// Unless `args` say otherwise, the emulator runs with `--realtime 20`: real sensors do
    /// not stall when the host is busy, and a test of the driver must not depend on how
    /// loaded the machine running it is (without the privilege it falls back to nice −10,
    /// then to normal scheduling).
    pub fn spawn(link: &Path, args: &[&str]) -> anyhow::Result<EmulatorProcess> {
        let realtime: &[&str] = if args.contains(&"--realtime") {
            &[]
        } else {
            &["--realtime", "20"]
        };
        let mut child = Command::new(imupose_bin())
            .arg("emulate")
            .arg("--link")
            .arg(link)
            .args(args)
            .args(realtime)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("spawn imupose emulate")?;
        let stdout = child.stdout.take().context("emulator stdout")?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let want = link.to_string_lossy().to_string();
        let deadline = Instant::now() + Duration::from_secs(20);
        let mut proc = EmulatorProcess {
            child,
            link: link.to_path_buf(),
        };
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(line) if line.trim() == want => return Ok(proc),
                Ok(_) => {}
                Err(_) => {
                    let status = proc.child.try_wait()?;
                    bail!("emulator never printed its link {want} (status {status:?})");
                }
            }
            if let Some(status) = proc.child.try_wait()? {
                bail!("emulator exited early: {status}");
            }
        }
    }

    /// The child's process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Waits up to `timeout` for the process to exit by itself.
    pub fn wait_timeout(&mut self, timeout: Duration) -> anyhow::Result<Option<ExitStatus>> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.child.try_wait()? {
                return Ok(Some(s));
            }
            if Instant::now() >= end {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Asks the emulator to stop with SIGTERM (so it flushes its sent-log) and waits up to
    /// 5 s; kills it if it does not exit.
    pub fn terminate(mut self) -> anyhow::Result<ExitStatus> {
        if let Some(s) = self.child.try_wait()? {
            return Ok(s);
        }
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        if let Some(s) = self.wait_timeout(Duration::from_secs(5))? {
            return Ok(s);
        }
        self.child.kill()?;
        Ok(self.child.wait()?)
    }
}

impl Drop for EmulatorProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The driver's configuration in these tests, before the ports: its reader threads at
/// SCHED_FIFO priority 10, as the daemon runs them (`[realtime] priority`, default 10), so
/// that a loaded test machine does not delay the frames they time-stamp on arrival.
pub fn driver_defaults() -> imupose_threespace::driver::DriverConfig {
    imupose_threespace::driver::DriverConfig {
        realtime_priority: 10,
        ..Default::default()
    }
}

/// [`driver_defaults`] with one dongle on `link` carrying the three sensors at logical ids
/// 0, 1, 2 (tibia, thigh, back), as `imupose emulate --dongle` pairs them.
pub fn dongle_of_three(link: &std::path::Path) -> imupose_threespace::driver::DriverConfig {
    use imupose_threespace::driver::{DongleConfig, DongleSensor, SensorMatch};
    imupose_threespace::driver::DriverConfig {
        dongles: vec![DongleConfig {
            port: link.to_path_buf(),
            sensors: imupose_threespace::driver::SensorId::ALL
                .iter()
                .enumerate()
                .map(|(i, &role)| DongleSensor {
                    role,
                    matcher: SensorMatch::LogicalId(i as u8),
                })
                .collect(),
        }],
        ..driver_defaults()
    }
}

/// One line of the emulator's `--sent-log`.
#[derive(Clone, Debug, PartialEq)]
pub struct SentFrame {
    /// CLOCK_MONOTONIC seconds when the frame was due.
    pub wall_s: f64,
    /// Sensor name (`tibia`, `thigh`, `back`).
    pub sensor: String,
    /// Logical id (dongle), None when wired.
    pub lid: Option<u8>,
    /// The u32 header timestamp, µs.
    pub timestamp_us: u32,
    /// Gyro rad/s as encoded, if in the slots.
    pub gyro: Option<[f32; 3]>,
    /// Accelerometer g as encoded, if in the slots.
    pub accel_g: Option<[f32; 3]>,
    /// Never sent (`--drop-rate`).
    pub dropped: bool,
    /// At least one byte of it corrupted (`--corrupt-rate`).
    pub corrupted: bool,
}

/// Reads a sent-log (CSV with `#` comments and a header line).
pub fn read_sent_log(path: &Path) -> anyhow::Result<Vec<SentFrame>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
    let mut lines = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty());
    let header: Vec<&str> = lines.next().context("empty sent-log")?.split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("sent-log has no column {name}"))
    };
    let (c_wall, c_sensor, c_lid, c_ts) = (
        col("wall_s")?,
        col("sensor")?,
        col("lid")?,
        col("timestamp_us")?,
    );
    let c_g = [col("gyro_x")?, col("gyro_y")?, col("gyro_z")?];
    let c_a = [col("accel_x")?, col("accel_y")?, col("accel_z")?];
    let (c_drop, c_corr) = (col("dropped")?, col("corrupted")?);
    let mut out = Vec::new();
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let get = |c: usize| {
            f.get(c)
                .copied()
                .with_context(|| format!("sent-log row {i}: too few fields"))
        };
        let v3 = |cs: [usize; 3]| -> anyhow::Result<Option<[f32; 3]>> {
            let s = [get(cs[0])?, get(cs[1])?, get(cs[2])?];
            if s.iter().any(|x| x.is_empty()) {
                return Ok(None);
            }
            Ok(Some([s[0].parse()?, s[1].parse()?, s[2].parse()?]))
        };
        let lid = get(c_lid)?;
        out.push(SentFrame {
            wall_s: get(c_wall)?.parse()?,
            sensor: get(c_sensor)?.to_string(),
            lid: if lid.is_empty() {
                None
            } else {
                Some(lid.parse()?)
            },
            timestamp_us: get(c_ts)?.parse()?,
            gyro: v3(c_g)?,
            accel_g: v3(c_a)?,
            dropped: get(c_drop)? == "1",
            corrupted: get(c_corr)? == "1",
        });
    }
    Ok(out)
}

/// A driver sink recording every sample and event (with the instant it came), shared with
/// the test through a mutex.
#[derive(Clone, Default)]
pub struct Recorder(pub std::sync::Arc<std::sync::Mutex<Recorded>>);

/// What a [`Recorder`] got.
#[derive(Clone, Default)]
pub struct Recorded {
    /// Samples in arrival order (per port thread).
    pub samples: Vec<imupose_threespace::driver::DriverSample>,
    /// Events with the instant they were reported.
    pub events: Vec<(Instant, imupose_threespace::driver::DriverEvent)>,
}

impl Recorder {
    /// A copy of what was recorded so far.
    pub fn snapshot(&self) -> Recorded {
        self.0.lock().expect("recorder lock").clone()
    }

    /// Polls (every 10 ms) until `pred` holds for what was recorded; panics naming `what`
    /// after `timeout`.
    pub fn wait_for(&self, what: &str, timeout: Duration, mut pred: impl FnMut(&Recorded) -> bool) {
        imupose_testkit::proc::wait_until(what, timeout, || {
            pred(&self.0.lock().expect("recorder lock"))
        });
    }
}

impl Recorded {
    /// Samples of `role` so far.
    pub fn count(&self, role: imupose_threespace::driver::SensorId) -> usize {
        self.samples
            .iter()
            .filter(|s| s.sample.sensor == role)
            .count()
    }
}

impl imupose_threespace::driver::SampleSink for Recorder {
    fn sample(&mut self, s: imupose_threespace::driver::DriverSample) {
        self.0.lock().expect("recorder lock").samples.push(s);
    }
    fn event(&mut self, e: imupose_threespace::driver::DriverEvent) {
        self.0
            .lock()
            .expect("recorder lock")
            .events
            .push((Instant::now(), e));
    }
}
