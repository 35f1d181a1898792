//! Raw recordings in the contract's CSV (interfaces.md §2) and joint-angle CSV files
//! (§4). Readers report the file, line and column of any fault in one line.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};
use imupose_pipeline::types::{ANGLE_NAMES, ImuSample, JointFrame, SensorId};

/// A raw recording: samples of the three sensors, ordered by time (stable per sensor).
#[derive(Clone, Debug, Default)]
pub struct Recording {
    /// Samples, time-ordered.
    pub samples: Vec<ImuSample>,
    /// Comment lines (without the leading `#`), e.g. the session a live recording was made with.
    pub comments: Vec<String>,
    /// A truncated last line that was skipped (what a crash mid-write leaves), if any.
    pub truncated_tail: bool,
}

const HEADER: [&str; 8] = [
    "time_s", "sensor", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z",
];

/// Header line of the raw CSV.
pub const RAW_HEADER: &str = "time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z";

impl Recording {
    /// Reads a recording CSV.
    pub fn read_csv(path: &Path) -> Result<Recording> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read recording", path.display()))?;
        Recording::parse_csv(&text, path)
    }

    /// Parses recording CSV text; `path` names it in errors. Every sensor must be present;
    /// time must not go backwards per sensor; values must be finite. A last line without a
    /// newline that does not parse is skipped (flagged in `truncated_tail`).
    pub fn parse_csv(text: &str, path: &Path) -> Result<Recording> {
        let p = path.display();
        let mut rec = Recording::default();
        let mut header_seen = false;
        let mut last_time = [f64::NEG_INFINITY; 3];
        let ends_with_newline = text.ends_with('\n');
        let n_lines = text.lines().count();
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            let line = line.strip_suffix('\r').unwrap_or(line);
            if let Some(c) = line.strip_prefix('#') {
                rec.comments.push(c.to_string());
                continue;
            }
            if line.trim().is_empty() {
                continue;
            }
            if !header_seen {
                let cols: Vec<&str> = line.split(',').map(str::trim).collect();
                if cols.len() < 8 || cols[..8] != HEADER {
                    bail!("{p}:{line_no}: expected the header {RAW_HEADER}");
                }
                header_seen = true;
                continue;
            }
            let is_last = line_no == n_lines;
            match parse_row(line) {
                Ok(s) => {
                    let k = s.sensor.index();
                    if s.time_s < last_time[k] {
                        bail!(
                            "{p}:{line_no}:1: time goes backwards for sensor {} ({} after {})",
                            s.sensor,
                            s.time_s,
                            last_time[k]
                        );
                    }
                    last_time[k] = s.time_s;
                    rec.samples.push(s);
                }
                Err(_) if is_last && !ends_with_newline => rec.truncated_tail = true,
                Err((col, msg)) => bail!("{p}:{line_no}:{col}: {msg}"),
            }
        }
        if !header_seen {
            bail!("{p}: empty recording (no header line {RAW_HEADER})");
        }
        for (k, t) in last_time.iter().enumerate() {
            if !t.is_finite() {
                bail!(
                    "{p}: the recording has no samples for sensor {}",
                    SensorId::ALL[k]
                );
            }
        }
        rec.samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        Ok(rec)
    }

    /// Writes the recording as CSV (comments first).
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{}: cannot create", path.display()))?,
        );
        for c in &self.comments {
            writeln!(w, "#{c}")?;
        }
        writeln!(w, "{RAW_HEADER}")?;
        for s in &self.samples {
            write_row(&mut w, s)?;
        }
        w.flush()
            .with_context(|| format!("{}: write failed", path.display()))?;
        Ok(())
    }
}

/// Writes one raw CSV row.
pub fn write_row(w: &mut impl Write, s: &ImuSample) -> std::io::Result<()> {
    writeln!(
        w,
        "{:.6},{},{:.6},{:.6},{:.6},{:.5},{:.5},{:.5}",
        s.time_s, s.sensor, s.gyro[0], s.gyro[1], s.gyro[2], s.accel[0], s.accel[1], s.accel[2]
    )
}

/// Column (1-based) and message of a bad row.
fn parse_row(line: &str) -> std::result::Result<ImuSample, (usize, String)> {
    let mut cols = line.split(',');
    let mut col_start = 1;
    let mut next = |name: &str| -> std::result::Result<(usize, &str), (usize, String)> {
        let c = cols
            .next()
            .ok_or((col_start, format!("missing column {name} (truncated row)")))?;
        let at = col_start;
        col_start += c.len() + 1;
        Ok((at, c.trim()))
    };
    let num = |(at, v): (usize, &str), name: &str| -> std::result::Result<f64, (usize, String)> {
        let x: f64 = v
            .parse()
            .map_err(|_| (at, format!("{name} = {v:?} is not a number")))?;
        if !x.is_finite() {
            return Err((at, format!("{name} = {v} is not finite")));
        }
        Ok(x)
    };
    let time_s = num(next("time_s")?, "time_s")?;
    let (at, name) = next("sensor")?;
    let sensor = SensorId::from_name(name).ok_or((
        at,
        format!("unknown sensor {name:?} (expected tibia, thigh or back)"),
    ))?;
    let mut v = [0.0; 6];
    for (j, n) in HEADER[2..].iter().enumerate() {
        v[j] = num(next(n)?, n)?;
    }
    Ok(ImuSample {
        sensor,
        time_s,
        gyro: [v[0], v[1], v[2]],
        accel: [v[3], v[4], v[5]],
    })
}

/// Header of the joint-angle CSV (interfaces.md §4).
pub fn angles_header() -> String {
    format!("time_s,{}", ANGLE_NAMES.join(","))
}

/// Writes joint-angle rows (degrees) as they come.
pub struct AngleWriter<W: Write> {
    out: W,
    line: Vec<u8>,
}

/// Appends `v` with exactly `decimals` (≤ 9) digits after the point, as `format!("{v:.N}")`
/// would for finite values of moderate size, without the formatting machinery (the replay
/// writer's hot path). Non-finite or huge values fall back to `format!`.
pub fn push_fixed(buf: &mut Vec<u8>, v: f64, decimals: u32) {
    let scale = 10f64.powi(decimals as i32);
    let scaled = (v * scale).round();
    if !scaled.is_finite() || scaled.abs() >= 9.0e15 {
        buf.extend_from_slice(format!("{v:.*}", decimals as usize).as_bytes());
        return;
    }
    let n = scaled as i64;
    if n < 0 {
        buf.push(b'-');
    } else if v.is_sign_negative() && n == 0 {
        // format! keeps the sign of a negative value that rounds to zero
        buf.push(b'-');
    }
    let n = n.unsigned_abs();
    let p = 10u64.pow(decimals);
    let (int, frac) = (n / p, n % p);
    let mut tmp = itoa_u64(int);
    buf.append(&mut tmp);
    if decimals > 0 {
        buf.push(b'.');
        let digits = itoa_u64(frac);
        for _ in digits.len()..decimals as usize {
            buf.push(b'0');
        }
        buf.extend_from_slice(&digits);
    }
}

fn itoa_u64(mut n: u64) -> Vec<u8> {
    let mut d = [0u8; 20];
    let mut i = d.len();
    loop {
        i -= 1;
        d[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    d[i..].to_vec()
}

impl<W: Write> AngleWriter<W> {
    /// Starts a file with its header.
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{}", angles_header())?;
        Ok(AngleWriter {
            out,
            line: Vec::with_capacity(96),
        })
    }

    /// One row: time with 3 decimals (the 5 ms grid), angles with 4.
    pub fn write(&mut self, f: &JointFrame) -> std::io::Result<()> {
        self.line.clear();
        push_fixed(&mut self.line, f.time_s, 3);
        for a in &f.angles_deg {
            self.line.push(b',');
            push_fixed(&mut self.line, *a, 4);
        }
        self.line.push(b'\n');
        self.out.write_all(&self.line)
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// A joint-angle table: (time s, seven angles in degrees).
pub type AngleTable = Vec<(f64, [f64; 7])>;

/// Reads a joint-angle CSV (interfaces.md §4), e.g. reference angles `truth.csv`.
pub fn read_angles(path: &Path) -> Result<AngleTable> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read angle file", path.display()))?;
    let p = path.display();
    let mut out = Vec::new();
    let mut header = false;
    for (i, line) in text.lines().enumerate() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        if !header {
            if line.trim() != angles_header() {
                bail!("{p}:{}: expected the header {}", i + 1, angles_header());
            }
            header = true;
            continue;
        }
        let vals: Vec<&str> = line.split(',').collect();
        if vals.len() < 8 {
            bail!("{p}:{}: expected 8 columns, found {}", i + 1, vals.len());
        }
        let mut row = [0.0; 8];
        for (j, v) in vals[..8].iter().enumerate() {
            row[j] = v
                .trim()
                .parse()
                .ok()
                .filter(|x: &f64| x.is_finite())
                .with_context(|| {
                    format!("{p}:{}:{}: {v:?} is not a finite number", i + 1, j + 1)
                })?;
        }
        out.push((
            row[0],
            [row[1], row[2], row[3], row[4], row[5], row[6], row[7]],
        ));
    }
    if out.is_empty() {
        bail!("{p}: no joint-angle rows");
    }
    Ok(out)
}

/// RMS difference per angle (degrees) between `est` and `reference`, matched by time
/// (within 1 ms), skipping estimates before `skip_s` seconds after the first reference row.
/// Returns the RMS per angle and the number of matched rows.
pub fn rms_errors(
    est: &AngleTable,
    reference: &AngleTable,
    skip_s: f64,
) -> Result<([f64; 7], usize)> {
    let t0 = reference.first().map(|r| r.0).unwrap_or(0.0);
    let mut j = 0;
    let mut sum = [0.0; 7];
    let mut n = 0usize;
    for (t, a) in est {
        if *t < t0 + skip_s {
            continue;
        }
        while j < reference.len() && reference[j].0 < t - 5e-4 {
            j += 1;
        }
        if j < reference.len() && (reference[j].0 - t).abs() <= 5e-4 {
            for i in 0..7 {
                sum[i] += (a[i] - reference[j].1[i]).powi(2);
            }
            n += 1;
        }
    }
    if n == 0 {
        bail!("no estimated row matches a reference row in time (different clocks or lengths?)");
    }
    Ok((sum.map(|s| (s / n as f64).sqrt()), n))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(t: &str) -> Result<Recording> {
        Recording::parse_csv(t, Path::new("r.csv"))
    }

    const OK: &str = "# c\ntime_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z,extra\n0.0,tibia,0,0,0,9.8,0,0,1\n0.01,thigh,0,0,0,9.8,0,0\n0.005,back,0,0,0,9.8,0,0\n";

    #[test]
    fn reads_a_valid_file_with_extra_columns_and_comments() {
        let r = parse(OK).unwrap();
        assert_eq!(r.samples.len(), 3);
        assert_eq!(r.comments, vec![" c".to_string()]);
        assert!(r.samples.windows(2).all(|w| w[0].time_s <= w[1].time_s));
    }

    #[test]
    fn faults_name_line_and_column() {
        let cases = [
            (
                OK.replace("0.01,thigh", "0.01,knee"),
                "r.csv:4:6",
                "unknown sensor",
            ),
            (
                OK.replace("0.01,thigh,0,0,0,9.8,0,0", "0.01,thigh,0,x,0,9.8,0,0"),
                "r.csv:4:",
                "not a number",
            ),
            (
                OK.replace("0.01,thigh,0,0,0,9.8,0,0", "0.01,thigh,0,NaN,0,9.8,0,0"),
                "r.csv:4:",
                "not finite",
            ),
            (
                OK.replace("0.01,thigh,0,0,0,9.8,0,0", "0.01,thigh,0,0"),
                "r.csv:4:",
                "truncated",
            ),
            (
                format!("{OK}0.001,thigh,0,0,0,9.8,0,0\n"),
                "r.csv:6:1",
                "backwards",
            ),
            (
                OK.replace("0.005,back,0,0,0,9.8,0,0\n", ""),
                "r.csv",
                "no samples for sensor back",
            ),
            ("time_s,sensor\n".to_string(), "r.csv:1", "header"),
            (String::new(), "r.csv", "empty"),
        ];
        for (text, place, word) in cases {
            let e = format!("{:#}", parse(&text).unwrap_err());
            assert!(e.contains(place) && e.contains(word), "{text:?} -> {e}");
        }
    }

    #[test]
    fn truncated_last_line_without_newline_is_skipped() {
        let r = parse(&format!("{OK}0.02,tibia,0.1,0.")).unwrap();
        assert!(r.truncated_tail);
        assert_eq!(r.samples.len(), 3);
    }

    #[test]
    fn fixed_formatting_matches_format() {
        let mut rng_state = 12345u64;
        let mut next = || {
            rng_state = rng_state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng_state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut cases = vec![
            0.0,
            -0.0,
            0.00004,
            -0.00004,
            -0.00005,
            0.99995,
            -179.99996,
            1e7,
            123.45675,
            f64::NAN,
            f64::INFINITY,
        ];
        for _ in 0..20000 {
            cases.push((next() - 0.5) * 400.0);
        }
        for v in cases {
            for d in [3u32, 4] {
                let mut b = Vec::new();
                push_fixed(&mut b, v, d);
                let ours = String::from_utf8(b).unwrap();
                let theirs = format!("{v:.*}", d as usize);
                // both round half away from zero or to even at exact ties; compare values
                if ours != theirs {
                    let (x, y): (f64, f64) = (ours.parse().unwrap(), theirs.parse().unwrap());
                    assert!(
                        (x - y).abs() <= 1.01 * 10f64.powi(-(d as i32)),
                        "{v}: {ours} vs {theirs}"
                    );
                }
            }
        }
    }

    #[test]
    fn write_read_round_trip() {
        // Its own directory: other tests (recorder.rs) run in parallel in this process.
        let dir = std::env::temp_dir().join(format!(
            "imupose-recording-{}-write_read_round_trip",
            std::process::id()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let r = parse(OK).unwrap();
        let path = dir.join("r.csv");
        r.write_csv(&path).unwrap();
        let back = Recording::read_csv(&path).unwrap();
        assert_eq!(back.samples, r.samples);
        std::fs::remove_dir_all(&dir).ok();
    }
}
