//! `imupose emulate`: a 3-Space 2.x sensor (or a dongle with wireless sensors) behind a
//! pseudo-terminal, for running the driver and any other 3-Space client without hardware
//! (docs/formats.md#raw-recording-csv for `--recording`).

use anyhow::{Context, bail};
use imupose_pipeline::types::SensorId;
use imupose_threespace::emulator::{
    DeviceKind, Emulator, SensorSpec, TimestampMode, TrackSample,
    pty::{ServeOptions, SplitMix64, serve, stop_on_signals},
};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Arguments of `imupose emulate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Path of the symbolic link to create, pointing at the pseudo-terminal's slave.
    #[arg(long)]
    pub link: PathBuf,
    /// Emulate a wireless dongle with the sensors paired at logical ids 0, 1, 2.
    #[arg(long)]
    pub dongle: bool,
    /// Sensors, comma-separated (tibia, thigh, back). Wired: only the first is used.
    #[arg(long, default_value = "tibia", value_delimiter = ',')]
    pub sensors: Vec<String>,
    /// Raw recording (CSV, docs/formats.md#raw-recording-csv) whose rows each sensor plays,
    /// looping.
    /// Default: the built-in squat simulation.
    #[arg(long)]
    pub recording: Option<PathBuf>,
    /// Clock drift per sensor, ppm, comma-separated in --sensors order (one value: all).
    /// Default: random in ±100 ppm from --seed.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub clock_drift_ppm: Option<Vec<f64>>,
    /// Seed of the random clock offsets/drifts and of the fault injection.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Probability per sent byte of corruption (a flipped bit or an inserted garbage byte).
    #[arg(long, default_value_t = 0.0)]
    pub corrupt_rate: f64,
    /// Probability per sent bit that it is flipped, every bit independently (two flips can
    /// cancel in the 8-bit checksum; 1e-4 per bit ≈ 8e-4 per byte).
    #[arg(long, default_value_t = 0.0)]
    pub bit_flip_rate: f64,
    /// Probability per streamed frame that it is dropped.
    #[arg(long, default_value_t = 0.0)]
    pub drop_rate: f64,
    /// Wireless-style delivery: streamed frames in irregular bursts at ~90 ± 10 Hz.
    #[arg(long)]
    pub jitter: bool,
    /// Arrival jitter, ms: each frame (or burst) is written a random 0..=X ms after it is
    /// due, in order.
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Wireless delivery in bursts of up to N frames per sensor (random 1..=N each).
    #[arg(long, default_value_t = 0)]
    pub burst: usize,
    /// How frames are stamped: `grid` (frame k at start + k × interval, values interpolated)
    /// or `sample` (each frame is one row of the recording, stamped with the sensor clock at
    /// the row's own time: irregular, at the recording's rate; see docs/sensor-timing.md).
    #[arg(long, default_value = "grid")]
    pub timestamps: String,
    /// Serve at SCHED_FIFO priority N (1..=99; 0 = normal scheduling), so that a busy host
    /// does not delay the emulated device's output (real sensors do not stall with the
    /// host's load). Falls back to nice −10, then to normal scheduling, with a message.
    #[arg(long, default_value_t = 0)]
    pub realtime: u8,
    /// Make a sensor's clock jump while it streams: `SENSOR:AT_S[:TO_US]` (default TO_US 0:
    /// a restart of its timer). Repeatable.
    #[arg(long)]
    pub clock_reset: Vec<String>,
    /// Seconds after which the device is unplugged (pty closed, link removed); repeats.
    #[arg(long)]
    pub disconnect_after: Option<f64>,
    /// Seconds unplugged before it reappears as a new pty behind the same link (default 1).
    #[arg(long)]
    pub reconnect_after: Option<f64>,
    /// CSV log of every streamed frame as produced, before drops and corruption.
    #[arg(long)]
    pub sent_log: Option<PathBuf>,
    /// Stop by itself after this many seconds (alias --run-for).
    #[arg(long, alias = "run-for")]
    pub duration: Option<f64>,
    /// Make a sensor fall silent: `SENSOR:AFTER_S[:FOR_S]` (e.g. `thigh:2:1.5`): from AFTER_S
    /// its frames are lost and commands to it get no reply, for FOR_S seconds or for good.
    /// Repeatable.
    #[arg(long)]
    pub mute: Vec<String>,
    /// Make a sensor's firmware refuse a command as a streaming slot: `SENSOR:CMD` (e.g.
    /// `tibia:0x25`): setting slots that hold it fails. Repeatable.
    #[arg(long)]
    pub refuse_slot: Vec<String>,
    /// Make a sensor fill slot 0x25 from a sample 2 ms before its other slots (a firmware
    /// that samples slots apart: the copies of gyro and accelerometer differ in motion).
    /// Repeatable.
    #[arg(long)]
    pub copies_apart: Vec<String>,
}

/// Serial number of an emulated sensor, by name.
fn serial_of(id: SensorId) -> u32 {
    0x1000_0A01 + id.index() as u32
}

/// Runs the verb.
pub fn run(args: Args) -> anyhow::Result<()> {
    let ids = parse_sensors(&args.sensors)?;
    for (name, p) in [
        ("--corrupt-rate", args.corrupt_rate),
        ("--bit-flip-rate", args.bit_flip_rate),
        ("--drop-rate", args.drop_rate),
    ] {
        if !(0.0..=1.0).contains(&p) {
            bail!("{name} must be a probability in [0, 1], got {p}");
        }
    }
    for (name, v) in [
        ("--disconnect-after", args.disconnect_after),
        ("--reconnect-after", args.reconnect_after),
        ("--duration", args.duration),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && v > 0.0)
        {
            bail!("{name} must be a positive number of seconds, got {v}");
        }
    }
    let kind = if args.dongle {
        DeviceKind::Dongle
    } else {
        DeviceKind::Wired
    };
    let ids: Vec<SensorId> = if args.dongle {
        ids
    } else {
        ids.into_iter().take(1).collect()
    };
    let drifts = drifts(&args, ids.len())?;
    let tracks = tracks(&args, &ids)?;
    let mut rng = SplitMix64::new(args.seed);
    let specs: Vec<SensorSpec> = ids
        .iter()
        .zip(tracks)
        .zip(drifts)
        .map(|((id, track), drift)| SensorSpec {
            name: id.name().to_string(),
            serial: serial_of(*id),
            track: Arc::new(track),
            clock_offset_us: rng.next_u64() as u32,
            clock_drift_ppm: drift,
        })
        .collect();
    let mut emu = Emulator::new(kind, specs).map_err(anyhow::Error::msg)?;
    let mode = match args.timestamps.as_str() {
        "grid" => TimestampMode::Grid,
        "sample" => TimestampMode::Sample,
        other => bail!("--timestamps: '{other}' (expected grid or sample)"),
    };
    emu.set_timestamps(mode);
    if !(args.jitter_ms.is_finite() && (0.0..=1000.0).contains(&args.jitter_ms)) {
        bail!(
            "--jitter-ms must be within 0..=1000 ms, got {}",
            args.jitter_ms
        );
    }
    if args.burst > 64 {
        bail!("--burst must be at most 64 frames, got {}", args.burst);
    }
    for r in &args.clock_reset {
        let (sensor, at, to) = parse_clock_reset(r, &ids)?;
        emu.set_clock_reset(sensor, at, to)
            .map_err(|e| anyhow::anyhow!("--clock-reset {r}: {e}"))?;
    }
    for m in &args.mute {
        let (sensor, after, dur) = parse_mute(m, &ids)?;
        emu.set_mute(sensor, after, dur)
            .map_err(|e| anyhow::anyhow!("--mute {m}: {e}"))?;
    }
    for r in &args.refuse_slot {
        let (name, c) = r
            .split_once(':')
            .ok_or_else(|| anyhow::anyhow!("--refuse-slot {r}: expected SENSOR:CMD"))?;
        let c = c.trim_start_matches("0x").trim_start_matches("0X");
        let c = u8::from_str_radix(c, 16)
            .map_err(|e| anyhow::anyhow!("--refuse-slot {r}: command (hex): {e}"))?;
        emu.set_refused_slot(sensor_index(name, &ids, "--refuse-slot")?, c)
            .map_err(|e| anyhow::anyhow!("--refuse-slot {r}: {e}"))?;
    }
    for name in &args.copies_apart {
        emu.set_copies_apart(sensor_index(name, &ids, "--copies-apart")?, true)
            .map_err(|e| anyhow::anyhow!("--copies-apart {name}: {e}"))?;
    }
    if let Some(parent) = args.link.parent().filter(|p| !p.as_os_str().is_empty())
        && !parent.is_dir()
    {
        bail!(
            "--link {}: directory {} does not exist",
            args.link.display(),
            parent.display()
        );
    }
    let opts = ServeOptions {
        corrupt_rate: args.corrupt_rate,
        bit_flip_rate: args.bit_flip_rate,
        drop_rate: args.drop_rate,
        jitter: args.jitter,
        jitter_ms: args.jitter_ms,
        burst: args.burst,
        disconnect_after_s: args.disconnect_after,
        reconnect_after_s: args.reconnect_after,
        sent_log: args.sent_log.clone(),
        seed: args.seed,
        run_for_s: args.duration,
    };
    if args.realtime > 0 {
        let got = imupose_threespace::rt::raise_current_thread(args.realtime.min(99));
        if !matches!(got, imupose_threespace::rt::Scheduling::Fifo(_)) {
            eprintln!("imupose emulate: {got}");
        }
    }
    let stop = stop_on_signals().context("installing signal handlers")?;
    serve(emu, &args.link, &opts, stop, |link: &Path| {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{}", link.display());
        let _ = out.flush();
    })
    .with_context(|| format!("emulating on {}", args.link.display()))?;
    Ok(())
}

/// `SENSOR:AT_S[:TO_US]` → (index in `ids`, at s, new clock µs).
fn parse_clock_reset(r: &str, ids: &[SensorId]) -> anyhow::Result<(usize, f64, u32)> {
    let parts: Vec<&str> = r.split(':').map(str::trim).collect();
    if !(2..=3).contains(&parts.len()) {
        bail!("--clock-reset {r}: expected SENSOR:AT_S[:TO_US]");
    }
    let id = SensorId::from_name(parts[0])
        .with_context(|| format!("--clock-reset {r}: unknown sensor '{}'", parts[0]))?;
    let idx = ids
        .iter()
        .position(|i| *i == id)
        .with_context(|| format!("--clock-reset {r}: '{}' is not emulated", parts[0]))?;
    let at: f64 = parts[1].parse().with_context(|| {
        format!(
            "--clock-reset {r}: '{}' is not a number of seconds",
            parts[1]
        )
    })?;
    if !(at.is_finite() && at >= 0.0) {
        bail!("--clock-reset {r}: {at} is not a non-negative number of seconds");
    }
    let to: u32 = match parts.get(2) {
        Some(v) => v
            .parse()
            .with_context(|| format!("--clock-reset {r}: '{v}' is not a u32 µs value"))?,
        None => 0,
    };
    Ok((idx, at, to))
}

/// `SENSOR:AFTER_S[:FOR_S]` → (index in `ids`, after s, for s).
fn parse_mute(m: &str, ids: &[SensorId]) -> anyhow::Result<(usize, f64, Option<f64>)> {
    let parts: Vec<&str> = m.split(':').map(str::trim).collect();
    if !(2..=3).contains(&parts.len()) {
        bail!("--mute {m}: expected SENSOR:AFTER_S[:FOR_S]");
    }
    let id = SensorId::from_name(parts[0])
        .with_context(|| format!("--mute {m}: unknown sensor '{}'", parts[0]))?;
    let idx = ids
        .iter()
        .position(|i| *i == id)
        .with_context(|| format!("--mute {m}: '{}' is not emulated", parts[0]))?;
    let num = |s: &str| -> anyhow::Result<f64> {
        let v: f64 = s
            .parse()
            .with_context(|| format!("--mute {m}: '{s}' is not a number of seconds"))?;
        if !(v.is_finite() && v >= 0.0) {
            bail!("--mute {m}: {v} is not a non-negative number of seconds");
        }
        Ok(v)
    };
    let after = num(parts[1])?;
    let dur = parts.get(2).map(|s| num(s)).transpose()?;
    if dur == Some(0.0) {
        bail!("--mute {m}: the duration must be positive");
    }
    Ok((idx, after, dur))
}

fn parse_sensors(names: &[String]) -> anyhow::Result<Vec<SensorId>> {
    let mut ids = Vec::new();
    for n in names {
        let n = n.trim();
        let id = SensorId::from_name(n).with_context(|| {
            format!("--sensors: unknown sensor '{n}' (expected tibia, thigh or back)")
        })?;
        if ids.contains(&id) {
            bail!("--sensors: '{n}' given twice");
        }
        ids.push(id);
    }
    if ids.is_empty() {
        bail!("--sensors: at least one sensor is needed");
    }
    Ok(ids)
}

fn drifts(args: &Args, n: usize) -> anyhow::Result<Vec<f64>> {
    match &args.clock_drift_ppm {
        Some(v) if v.len() == 1 => Ok(vec![v[0]; n]),
        Some(v) if v.len() == n => Ok(v.clone()),
        Some(v) => bail!(
            "--clock-drift-ppm: {} values for {n} sensors (give one, or one per sensor)",
            v.len()
        ),
        None => {
            // Seeded, independent of the offsets' stream.
            let mut rng = SplitMix64::new(args.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0xD41F7);
            Ok((0..n)
                .map(|_| (rng.next_f64() * 2.0 - 1.0) * 100.0)
                .collect())
        }
    }
    .and_then(|v: Vec<f64>| {
        if let Some(bad) = v.iter().find(|d| !d.is_finite() || d.abs() > 10_000.0) {
            bail!("--clock-drift-ppm: {bad} is not a plausible drift (|ppm| <= 10000)");
        }
        Ok(v)
    })
}

/// One track per sensor: the recording's rows of that sensor (times from the recording's
/// first row, accel m/s² as in the file; the emulator sends g), or the built-in squat
/// simulation of `imupose simulate`.
fn tracks(args: &Args, ids: &[SensorId]) -> anyhow::Result<Vec<Vec<TrackSample>>> {
    let samples = match &args.recording {
        Some(path) => imupose_formats::recording::Recording::read_csv(path)?.samples,
        None => imupose_offline::simulate::builtin_recording(),
    };
    let t0 = samples
        .iter()
        .map(|s| s.time_s)
        .fold(f64::INFINITY, f64::min);
    let mut out = Vec::new();
    for id in ids {
        let track: Vec<TrackSample> = samples
            .iter()
            .filter(|s| s.sensor == *id)
            .map(|s| TrackSample {
                time_s: s.time_s - t0,
                gyro_rad_s: s.gyro.map(|v| v as f32),
                accel_m_s2: s.accel.map(|v| v as f32),
            })
            .collect();
        if track.is_empty() {
            let from = args
                .recording
                .as_ref()
                .map_or("the built-in simulation".to_string(), |p| {
                    p.display().to_string()
                });
            bail!("{from}: no samples for sensor '{}'", id.name());
        }
        out.push(track);
    }
    Ok(out)
}

/// Index in the emulated sensors of `name` (for option `opt`'s message).
fn sensor_index(name: &str, ids: &[SensorId], opt: &str) -> anyhow::Result<usize> {
    let id = SensorId::from_name(name.trim())
        .with_context(|| format!("{opt} {name}: unknown sensor '{name}'"))?;
    ids.iter()
        .position(|i| *i == id)
        .with_context(|| format!("{opt} {name}: '{name}' is not emulated"))
}
