//! Raw recordings in the contract's CSV (interfaces.md §2) and joint-angle CSV files
//! (§4): the one home of both formats. Readers report the file, line and column of any
//! fault in one line. The daemon's recorder (`imupose_daemon::recorder`) writes its rows and its
//! comment header with [`push_raw_row`] and [`push_header`]; it adds only the thread, the
//! file handling and the durability rules.
//!
//! Numbers are written with a fixed number of decimals and never as `-0.0…`: a value that
//! rounds to zero is written `0.0…`.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};
use imupose_pipeline::types::{ANGLE_NAMES, FrameMode, ImuSample, JointFrame, SensorId};

use crate::csvlines::{Line, Row, for_each_line};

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
/// The optional magnetometer columns (an extension of the contract's eight, documented in
/// docs/formats.md): the field in the sensor frame, µT, empty cells for a sample without
/// one. Readers find them by name anywhere after the eight.
pub const MAG_COLUMNS: [&str; 3] = ["mag_x", "mag_y", "mag_z"];
/// Comment line opening the session file embedded in a live recording's header.
pub const SESSION_BEGIN: &str = "# --- session file begin ---";
/// Comment line closing the embedded session file.
pub const SESSION_END: &str = "# --- session file end ---";

/// Appends a live recording's comment header and the CSV header line to `buf`:
/// `# imupose recording …`, `# started_utc: …`, one `# ` line per line of `comments`, the
/// session text between [`SESSION_BEGIN`] and [`SESSION_END`] when given, then
/// [`RAW_HEADER`].
pub fn push_header(
    buf: &mut String,
    started_utc: &str,
    comments: &[String],
    session_text: Option<&str>,
) {
    use std::fmt::Write as _;
    buf.push_str("# imupose recording (docs/formats.md#raw-recording-csv)\n");
    let _ = writeln!(buf, "# started_utc: {started_utc}");
    for c in comments {
        for l in c.lines() {
            let _ = writeln!(buf, "# {l}");
        }
    }
    if let Some(s) = session_text {
        buf.push_str(SESSION_BEGIN);
        buf.push('\n');
        for l in s.lines() {
            let _ = writeln!(buf, "# {l}");
        }
        buf.push_str(SESSION_END);
        buf.push('\n');
    }
    buf.push_str(RAW_HEADER);
    buf.push('\n');
}

/// The session text embedded in a recording's comment header (between [`SESSION_BEGIN`]
/// and [`SESSION_END`]), if any.
pub fn embedded_session(recording_text: &str) -> Option<String> {
    let mut out = String::new();
    let mut inside = false;
    for line in recording_text.lines() {
        if !line.starts_with('#') {
            break;
        }
        if line == SESSION_BEGIN {
            inside = true;
        } else if line == SESSION_END {
            return inside.then_some(out);
        } else if inside {
            let l = line
                .strip_prefix("# ")
                .unwrap_or(line.strip_prefix('#').unwrap_or(line));
            out.push_str(l);
            out.push('\n');
        }
    }
    None
}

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
        let mut mag_cols: Option<[usize; 3]> = None;
        let mut last_time = [f64::NEG_INFINITY; 3];
        for_each_line(text, path, |line| {
            let row = match line {
                Line::Comment(c) => {
                    rec.comments.push(c);
                    return Ok(());
                }
                Line::Row(row) => row,
            };
            let line_no = row.line;
            if !header_seen {
                let cols: Vec<&str> = (0..row.len()).map(|i| row.cell(i).1.trim()).collect();
                if cols.len() < 8 || cols[..8] != HEADER {
                    bail!("{p}:{line_no}: expected the header {RAW_HEADER}");
                }
                let at = MAG_COLUMNS.map(|m| cols.iter().position(|c| *c == m));
                mag_cols = match at {
                    [Some(x), Some(y), Some(z)] => Some([x, y, z]),
                    [None, None, None] => None,
                    _ => bail!(
                        "{p}:{line_no}: the magnetometer columns come as all three of {} or none",
                        MAG_COLUMNS.join(", ")
                    ),
                };
                header_seen = true;
                return Ok(());
            }
            match parse_row(&row, mag_cols) {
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
                Err(_) if row.unterminated_tail => rec.truncated_tail = true,
                Err((col, msg)) => bail!("{p}:{line_no}:{col}: {msg}"),
            }
            Ok(())
        })?;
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

    /// Whether any sample carries a magnetometer reading.
    pub fn has_mag(&self) -> bool {
        self.samples.iter().any(|s| s.mag.is_some())
    }

    /// Writes the recording as CSV (comments first); with the [`MAG_COLUMNS`] when any
    /// sample carries a magnetometer reading.
    pub fn write_csv(&self, path: &Path) -> Result<()> {
        let mut w = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("{}: cannot create", path.display()))?,
        );
        for c in &self.comments {
            writeln!(w, "#{c}")?;
        }
        let mag = self.has_mag();
        if mag {
            writeln!(w, "{RAW_HEADER},{}", MAG_COLUMNS.join(","))?;
        } else {
            writeln!(w, "{RAW_HEADER}")?;
        }
        let mut line = Vec::with_capacity(128);
        for s in &self.samples {
            line.clear();
            if mag {
                push_raw_row_mag(&mut line, s);
            } else {
                push_raw_row(&mut line, s);
            }
            w.write_all(&line)?;
        }
        w.flush()
            .with_context(|| format!("{}: write failed", path.display()))?;
        Ok(())
    }
}

/// Appends one raw CSV row (with its `\n`) to `buf`: time (s) and gyro (rad/s) with 6
/// decimals, accelerometer (m/s²) with 5. Allocates nothing once `buf` has grown.
pub fn push_raw_row(buf: &mut Vec<u8>, s: &ImuSample) {
    push_fixed(buf, s.time_s, 6);
    buf.push(b',');
    buf.extend_from_slice(s.sensor.name().as_bytes());
    for g in s.gyro {
        buf.push(b',');
        push_fixed(buf, g, 6);
    }
    for a in s.accel {
        buf.push(b',');
        push_fixed(buf, a, 5);
    }
    buf.push(b'\n');
}

/// As [`push_raw_row`], followed by the three [`MAG_COLUMNS`] (µT, 3 decimals; empty cells
/// for a sample without a reading). Allocates nothing once `buf` has grown.
pub fn push_raw_row_mag(buf: &mut Vec<u8>, s: &ImuSample) {
    push_raw_row(buf, s);
    buf.pop();
    match s.mag {
        Some(m) => {
            for v in m {
                buf.push(b',');
                push_fixed(buf, v, 3);
            }
        }
        None => buf.extend_from_slice(b",,,"),
    }
    buf.push(b'\n');
}

/// Column (1-based) and message of a bad row.
fn parse_row(
    row: &Row<'_>,
    mag_cols: Option<[usize; 3]>,
) -> std::result::Result<ImuSample, (usize, String)> {
    let cell = |i: usize, name: &str| -> std::result::Result<(usize, &str), (usize, String)> {
        let (at, v) = row.cell(i);
        if i >= row.len() {
            return Err((at, format!("missing column {name} (truncated row)")));
        }
        Ok((at, v.trim()))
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
    let time_s = num(cell(0, "time_s")?, "time_s")?;
    let (at, name) = cell(1, "sensor")?;
    let sensor = SensorId::from_name(name).ok_or((
        at,
        format!("unknown sensor {name:?} (expected tibia, thigh or back)"),
    ))?;
    let mut v = [0.0; 6];
    for (j, n) in HEADER[2..].iter().enumerate() {
        v[j] = num(cell(2 + j, n)?, n)?;
    }
    let mut mag = None;
    if let Some(at) = mag_cols {
        // (by their place in the header; a row that ends before them has no reading)
        let empty = at
            .iter()
            .all(|&i| i >= row.len() || row.cell(i).1.trim().is_empty());
        if !empty {
            let mut m = [0.0; 3];
            for (j, n) in MAG_COLUMNS.iter().enumerate() {
                m[j] = num(cell(at[j], n)?, n)?;
            }
            mag = Some(m);
        }
    }
    Ok(ImuSample {
        sensor,
        time_s,
        gyro: [v[0], v[1], v[2]],
        accel: [v[3], v[4], v[5]],
        mag,
    })
}

/// Header of the joint-angle CSV (interfaces.md §4).
pub fn angles_header() -> String {
    format!("time_s,{}", ANGLE_NAMES.join(","))
}

/// The angle CSV's optional last column (an extension of the contract's eight, documented
/// in docs/formats.md): `chain` or `free` per row ([`FrameMode`]).
pub const MODE_COLUMN: &str = "mode";

/// Writes joint-angle rows (degrees) as they come: the contract's eight columns, then
/// [`MODE_COLUMN`].
pub struct AngleWriter<W: Write> {
    out: W,
    line: Vec<u8>,
    /// Write the [`MODE_COLUMN`] (replay's estimates); not for reference angles.
    mode: bool,
}

/// `s` as a recording stores it and a replay reads it back: time (s) and gyro (rad/s)
/// rounded to 6 decimals, accelerometer (m/s²) to 5, magnetometer (µT) to 3, bit for bit the value the CSV reader
/// parses from what [`push_raw_row`] writes. The daemon feeds the estimator these values,
/// so that a replay of its recording reproduces its live stream exactly: discrete
/// decisions (a still window, the timestamp of a bias update, a gated update) cannot flip on
/// a difference in the seventh decimal. Idempotent; allocates nothing.
pub fn as_recorded(s: &ImuSample) -> ImuSample {
    ImuSample {
        sensor: s.sensor,
        time_s: quantized(s.time_s, 6),
        gyro: s.gyro.map(|g| quantized(g, 6)),
        accel: s.accel.map(|a| quantized(a, 5)),
        mag: s.mag.map(|m| m.map(|v| quantized(v, 3))),
    }
}

/// `v` rounded to `decimals` (≤ 9) as [`push_fixed`] writes it, then read back: the nearest
/// `f64` to `round(v·10^d)/10^d` (one correctly rounded division of two exact values, as the
/// decimal parser's result), zero without a sign. Non-finite or huge values are unchanged.
pub fn quantized(v: f64, decimals: u32) -> f64 {
    let scale = 10f64.powi(decimals as i32);
    let scaled = (v * scale).round();
    if !scaled.is_finite() || scaled.abs() >= 9.0e15 {
        return v;
    }
    scaled / scale + 0.0
}

/// Appends `v` with exactly `decimals` (≤ 9) digits after the point, as `format!("{v:.N}")`
/// would for finite values of moderate size, except that a value rounding to zero is
/// written without a sign (`0.0000`, never `-0.0000`); without the formatting machinery
/// and without allocating (the replay writer's and the recorder's hot path). Non-finite or
/// huge values fall back to `format!`.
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
    }
    let n = n.unsigned_abs();
    let p = 10u64.pow(decimals);
    let (int, frac) = (n / p, n % p);
    push_digits(buf, int, 1);
    if decimals > 0 {
        buf.push(b'.');
        push_digits(buf, frac, decimals as usize);
    }
}

/// Appends the decimal digits of `n`, left-padded with zeros to at least `width`.
fn push_digits(buf: &mut Vec<u8>, mut n: u64, width: usize) {
    let mut d = [b'0'; 20];
    let mut i = d.len();
    loop {
        i -= 1;
        d[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    let start = i.min(d.len() - width.min(d.len()));
    buf.extend_from_slice(&d[start..]);
}

impl<W: Write> AngleWriter<W> {
    /// Starts a file with its header.
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{},{MODE_COLUMN}", angles_header())?;
        Ok(AngleWriter {
            out,
            line: Vec::with_capacity(96),
            mode: true,
        })
    }

    /// Starts a file of the contract's eight columns only (reference angles, exports):
    /// rows as [`AngleWriter::write`] writes them, without the mode column.
    pub fn without_mode(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{}", angles_header())?;
        Ok(AngleWriter {
            out,
            line: Vec::with_capacity(96),
            mode: false,
        })
    }

    /// One row: time with 3 decimals (the 5 ms grid), angles with 4.
    ///
    /// A [`FrameMode::Free`] frame carries its free angles
    /// ([`JointFrame::free_angles_deg`]) in the angle columns, the ones it does not have
    /// (the ankle's) empty; the last column says `chain` or `free`.
    pub fn write(&mut self, f: &JointFrame) -> std::io::Result<()> {
        self.line.clear();
        push_fixed(&mut self.line, f.time_s, 3);
        let angles = match f.mode {
            FrameMode::Chain => &f.angles_deg,
            FrameMode::Free => &f.free_angles_deg,
        };
        for a in angles {
            self.line.push(b',');
            if a.is_finite() || f.mode == FrameMode::Chain {
                push_fixed(&mut self.line, *a, 4);
            }
        }
        if self.mode {
            self.line.push(b',');
            self.line.extend_from_slice(f.mode.as_str().as_bytes());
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
    Ok(read_angles_with(path, false)?.0)
}

/// Reads a joint-angle CSV and its `#` comment lines (without the `#`). With
/// `allow_missing`, a value that is `NaN`, non-finite or empty is kept as `NaN` (a row the
/// estimator could not fill) instead of being an error; anything else that is not a
/// number is still an error naming the line and column.
pub fn read_angles_with(path: &Path, allow_missing: bool) -> Result<(AngleTable, Vec<String>)> {
    let f = read_angle_file(path, allow_missing)?;
    Ok((f.rows, f.comments))
}

/// A joint-angle CSV as read: rows, each row's mode, `#` comments.
#[derive(Clone, Debug, Default)]
pub struct AngleFile {
    /// (time s, seven angles in degrees).
    pub rows: AngleTable,
    /// Per row: [`FrameMode::Free`] where the file's [`MODE_COLUMN`] says `free`, else
    /// (no such column, `chain`, anything else) [`FrameMode::Chain`].
    pub modes: Vec<FrameMode>,
    /// The comment lines, without their `#`.
    pub comments: Vec<String>,
}

/// Reads a joint-angle CSV as [`read_angles_with`] does, with each row's mode. The header
/// must begin with the contract's eight columns; columns after them are allowed (a reader
/// that does not know them ignores them), among them [`MODE_COLUMN`].
pub fn read_angle_file(path: &Path, allow_missing: bool) -> Result<AngleFile> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read angle file", path.display()))?;
    let p = path.display();
    let mut out = Vec::new();
    let mut comments = Vec::new();
    let mut modes = Vec::new();
    let mut mode_col = None;
    let mut header = false;
    for_each_line(&text, path, |line| {
        let row = match line {
            Line::Comment(c) => {
                comments.push(c);
                return Ok(());
            }
            Line::Row(row) => row,
        };
        let line_no = row.line;
        if !header {
            let names: Vec<&str> = (0..row.len()).map(|i| row.cell(i).1.trim()).collect();
            if names.len() < 8 || names[..8].join(",") != angles_header() {
                bail!("{p}:{line_no}: expected the header {}", angles_header());
            }
            mode_col = names.iter().position(|&n| n == MODE_COLUMN);
            header = true;
            return Ok(());
        }
        if row.len() < 8 {
            bail!("{p}:{line_no}: expected 8 columns, found {}", row.len());
        }
        let mut vals = [0.0; 8];
        for (j, x) in vals.iter_mut().enumerate() {
            let v = row.cell(j).1.trim();
            let parsed: Option<f64> = v.parse().ok();
            *x = match parsed {
                Some(x) if x.is_finite() => x,
                _ if allow_missing && j > 0 && (v.is_empty() || parsed.is_some()) => f64::NAN,
                _ => bail!("{p}:{line_no}:{}: {v:?} is not a finite number", j + 1),
            };
        }
        out.push((
            vals[0],
            [
                vals[1], vals[2], vals[3], vals[4], vals[5], vals[6], vals[7],
            ],
        ));
        let free = mode_col.is_some_and(|c| c < row.len() && row.cell(c).1.trim() == "free");
        modes.push(if free {
            FrameMode::Free
        } else {
            FrameMode::Chain
        });
        Ok(())
    })?;
    if !header {
        bail!("{p}: empty angle file (no header line {})", angles_header());
    }
    if out.is_empty() {
        bail!("{p}: no joint-angle rows");
    }
    Ok(AngleFile {
        rows: out,
        modes,
        comments,
    })
}

/// RMS difference per angle (degrees) between `est` and `reference`, matched by time
/// (within ±0.5 ms), skipping estimates before `skip_s` seconds after the first reference row.
/// Returns the RMS per angle and the number of matched rows.
pub fn rms_errors(
    est: &AngleTable,
    reference: &AngleTable,
    skip_s: f64,
) -> Result<([f64; 7], usize)> {
    let (sum, per, n) = error_sums(est, reference, skip_s, |e| e * e)?;
    Ok((std::array::from_fn(|i| (sum[i] / per[i] as f64).sqrt()), n))
}

/// Mean signed error per angle (estimate − reference, the reference's units) over the
/// rows [`rms_errors`] scores, and their number.
pub fn mean_errors(
    est: &AngleTable,
    reference: &AngleTable,
    skip_s: f64,
) -> Result<([f64; 7], usize)> {
    let (sum, per, n) = error_sums(est, reference, skip_s, |e| e)?;
    Ok((std::array::from_fn(|i| sum[i] / per[i] as f64), n))
}

/// Sums `f(estimate − reference)` per angle over the estimated rows at or after the
/// reference's start + `skip_s` (s) that match a reference row in time (±0.5 ms), cells
/// that are `NaN` on either side (missing) left out: the sums, their counts per angle, and
/// the rows matched.
fn error_sums(
    est: &AngleTable,
    reference: &AngleTable,
    skip_s: f64,
    f: impl Fn(f64) -> f64,
) -> Result<([f64; 7], [usize; 7], usize)> {
    let t0 = reference.first().map(|r| r.0).unwrap_or(0.0);
    let mut j = 0;
    let mut sum = [0.0; 7];
    let mut per = [0usize; 7];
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
                let e = a[i] - reference[j].1[i];
                if !e.is_nan() {
                    sum[i] += f(e);
                    per[i] += 1;
                }
            }
            n += 1;
        }
    }
    if n == 0 {
        bail!("no estimated row matches a reference row in time (different clocks or lengths?)");
    }
    Ok((sum, per, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(t: &str) -> Result<Recording> {
        Recording::parse_csv(t, Path::new("r.csv"))
    }

    /// Values the fixed-point path cannot take (non-finite, or too large for it) are left
    /// as they are by `quantized` and written by `format!` by `push_fixed`, and the text
    /// reads back to the same value: the two agree there too.
    #[test]
    fn quantized_and_push_fixed_pass_non_finite_and_huge_values_through() {
        for v in [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e300,
            -2.5e16,
            9.1e9,
            -9.0e9,
        ] {
            let q = quantized(v, 6);
            assert!(
                q.to_bits() == v.to_bits() || (q.is_nan() && v.is_nan()),
                "{v}: {q}"
            );
            let mut buf = Vec::new();
            push_fixed(&mut buf, v, 6);
            let text = String::from_utf8(buf).unwrap();
            assert_eq!(text, format!("{v:.6}"));
            let back: f64 = text.parse().unwrap();
            assert!(back == v || (back.is_nan() && v.is_nan()), "{v}: {text}");
        }
        // (just below the bound the fixed-point path still rounds)
        assert_eq!(quantized(8.9e8 + 0.123_456_7, 6), 8.9e8 + 0.123_457);
    }

    /// The mean and RMS of the same matched rows: a constant error of 0.5 with ±1 about
    /// it gives mean 0.5 and RMS √1.25; rows before `skip_s` and unmatched ones count in
    /// neither.
    #[test]
    fn mean_and_rms_errors_score_the_same_rows() {
        let reference: AngleTable = (0..100).map(|i| (i as f64 * 0.005, [1.0; 7])).collect();
        let mut est: AngleTable = (0..100)
            .map(|i| {
                let e = 0.5 + if i % 2 == 0 { 1.0 } else { -1.0 };
                (i as f64 * 0.005, [1.0 + e; 7])
            })
            .collect();
        // before the skip, and off the reference's clock: neither is scored
        est[0].1 = [50.0; 7];
        est.push((0.5023, [-40.0; 7]));
        let (mean, n) = mean_errors(&est, &reference, 0.004).unwrap();
        let (rms, n2) = rms_errors(&est, &reference, 0.004).unwrap();
        assert_eq!((n, n2), (99, 99));
        for i in 0..7 {
            // 99 rows from the second: 49 at +1.5, 50 at −0.5
            let m = (49.0 * 1.5 - 50.0 * 0.5) / 99.0;
            let r = ((49.0 * 2.25 + 50.0 * 0.25) / 99.0f64).sqrt();
            assert!((mean[i] - m).abs() < 1e-12 && (rms[i] - r).abs() < 1e-12);
        }
        assert!(mean_errors(&est, &[(9.0, [0.0; 7])].into_iter().collect(), 0.0).is_err());
    }

    /// What the daemon feeds its estimator is bit for bit what a replay reads back from
    /// the recording, over values of every size and sign (and rounding to zero).
    #[test]
    fn as_recorded_is_what_the_reader_reads_back() {
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut samples = Vec::new();
        let mut t = 0.0;
        for i in 0..20_000 {
            t += 0.011 * next();
            let scale = [1e-7, 1e-6, 5e-6, 0.01, 1.0, 30.0, 160.0][i % 7];
            let mut v = || (2.0 * next() - 1.0) * scale;
            samples.push(ImuSample {
                sensor: SensorId::ALL[i % 3],
                time_s: t + if i % 11 == 0 { 4294.0 } else { 0.0 },
                gyro: [v(), v(), v()],
                accel: [v(), v(), v()],
                mag: None,
            });
        }
        samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        let mut text = format!("{RAW_HEADER}\n").into_bytes();
        for s in &samples {
            push_raw_row(&mut text, s);
        }
        let read = parse(std::str::from_utf8(&text).unwrap()).unwrap();
        assert_eq!(read.samples.len(), samples.len());
        for (r, s) in read.samples.iter().zip(&samples) {
            let q = as_recorded(s);
            assert_eq!(q.time_s.to_bits(), r.time_s.to_bits(), "time {}", s.time_s);
            for j in 0..3 {
                assert_eq!(
                    q.gyro[j].to_bits(),
                    r.gyro[j].to_bits(),
                    "gyro {}",
                    s.gyro[j]
                );
                assert_eq!(
                    q.accel[j].to_bits(),
                    r.accel[j].to_bits(),
                    "accel {}",
                    s.accel[j]
                );
            }
            let qq = as_recorded(&q);
            assert_eq!(
                qq.gyro.map(f64::to_bits),
                q.gyro.map(f64::to_bits),
                "idempotent"
            );
            assert_eq!(
                qq.accel.map(f64::to_bits),
                q.accel.map(f64::to_bits),
                "idempotent"
            );
        }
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
    fn crlf_blank_lines_and_comments_with_quotes_anywhere() {
        // a quote or a comma in a comment opens no field; CRLF and blank lines are read
        // as the writer's own LF file; a comment after the rows (the recorder's trailer)
        // is kept in order
        let text = format!(
            "# name = \"a, b\n{}\n   \n# ended: \"ok\"\n",
            OK.replace("# c\n", "").replace('\n', "\r\n")
        );
        let r = parse(&text).unwrap();
        assert_eq!(r.samples.len(), 3);
        assert!(!r.truncated_tail);
        assert_eq!(
            r.comments,
            vec![" name = \"a, b".to_string(), " ended: \"ok\"".to_string()]
        );
        let lf = parse(OK).unwrap();
        for (a, b) in r.samples.iter().zip(&lf.samples) {
            assert_eq!(
                (a.sensor, a.time_s, a.gyro, a.accel),
                (b.sensor, b.time_s, b.gyro, b.accel)
            );
        }
        // a fault after CRLF lines still names its line and column
        let bad = text.replace("0.01,thigh,0,0,0", "0.01,thigh,0,zz,0");
        let e = format!("{:#}", parse(&bad).unwrap_err());
        assert!(e.contains("r.csv:4:") && e.contains("gyro_y"), "{e}");
        // a good last row without its newline is read, not skipped
        let r = parse(OK.trim_end()).unwrap();
        assert_eq!((r.samples.len(), r.truncated_tail), (3, false));
    }

    #[test]
    fn angle_files_read_with_crlf_missing_cells_and_the_mode_column() {
        let dir = imupose_testkit::temp_dir("angles-crlf");
        let path = dir.join("a.csv");
        let text = format!(
            "# from a spreadsheet\r\n{},mode\r\n0.0,1,2,3,4,5,6,7,chain\r\n0.005,1,,3,4,5,6,7,free\r\n",
            angles_header()
        );
        std::fs::write(&path, &text).unwrap();
        let f = read_angle_file(&path, true).unwrap();
        assert_eq!(f.rows.len(), 2);
        assert_eq!(f.modes, vec![FrameMode::Chain, FrameMode::Free]);
        assert!(f.rows[1].1[1].is_nan() && f.rows[1].1[6] == 7.0);
        assert_eq!(f.comments, vec![" from a spreadsheet".to_string()]);
        // without missing cells allowed, the empty cell is named by line and column
        let e = format!("{:#}", read_angle_file(&path, false).unwrap_err());
        assert!(e.contains("a.csv:4:3"), "{e}");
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
    fn free_rows_round_trip_with_the_mode_column() {
        let frame = |t: f64, mode: FrameMode| {
            let mut free = [f64::NAN; 7];
            free[3] = 30.0 + t;
            free[4] = 5.0;
            JointFrame {
                seq: 0,
                time_s: t,
                angles_deg: [1.0; 7],
                velocities_deg_s: [0.0; 7],
                accelerations_deg_s2: [0.0; 7],
                sensor_fresh: [true; 3],
                joint_fresh: [true; 3],
                joint_valid: [mode == FrameMode::Chain; 3],
                settled: true,
                in_model: mode == FrameMode::Chain,
                null_reason: Default::default(),
                mode,
                free_angles_deg: free,
            }
        };
        let mut w = AngleWriter::new(Vec::new()).unwrap();
        w.write(&frame(0.0, FrameMode::Chain)).unwrap();
        w.write(&frame(0.005, FrameMode::Free)).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{},mode", angles_header()));
        assert_eq!(
            lines[1],
            "0.000,1.0000,1.0000,1.0000,1.0000,1.0000,1.0000,1.0000,chain"
        );
        assert_eq!(
            lines[2], "0.005,,,,30.0050,5.0000,,,free",
            "free angles, ankle empty"
        );
        let dir = imupose_testkit::temp_dir("free-rows");
        let path = dir.join("a.csv");
        std::fs::write(&path, &text).unwrap();
        assert!(
            read_angles(&path).is_err(),
            "empty cells need allow_missing"
        );
        let f = read_angle_file(&path, true).unwrap();
        assert_eq!(f.modes, vec![FrameMode::Chain, FrameMode::Free]);
        assert_eq!(f.rows[1].1[3], 30.005);
        assert!(f.rows[1].1[0].is_nan());
        // A file of the contract's eight columns reads as chain rows; other extra columns
        // are ignored; a header that does not begin with the eight is refused.
        let plain = format!("{}\n0.0,1,2,3,4,5,6,7\n", angles_header());
        std::fs::write(&path, &plain).unwrap();
        assert_eq!(
            read_angle_file(&path, false).unwrap().modes,
            vec![FrameMode::Chain]
        );
        std::fs::write(
            &path,
            format!("{},note\n0.0,1,2,3,4,5,6,7,x\n", angles_header()),
        )
        .unwrap();
        assert_eq!(read_angles(&path).unwrap().len(), 1);
        std::fs::write(&path, "time_s,knee_flexion\n0,1\n").unwrap();
        assert!(
            read_angles(&path)
                .unwrap_err()
                .to_string()
                .contains("expected the header")
        );
        // Scores leave the missing cells out, per angle.
        let est = vec![(0.0, [f64::NAN, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0])];
        let reference = vec![(0.0, [0.0; 7])];
        let (rms, n) = rms_errors(&est, &reference, 0.0).unwrap();
        assert_eq!(n, 1);
        assert!(rms[0].is_nan() && rms[3] == 2.0);
    }

    #[test]
    fn no_negative_zero() {
        for v in [-0.0, -0.00004, -1e-12, -0.000049] {
            let mut b = Vec::new();
            push_fixed(&mut b, v, 4);
            assert_eq!(b, b"0.0000", "{v}");
        }
        let mut b = Vec::new();
        push_fixed(&mut b, -0.00005, 4);
        assert_eq!(b, b"-0.0001");
        let mut row = Vec::new();
        push_raw_row(
            &mut row,
            &ImuSample {
                sensor: SensorId::Thigh,
                time_s: 1.5,
                gyro: [-1e-9, 0.25, -0.0],
                accel: [-0.000001, 9.80665, -3.0],
                mag: None,
            },
        );
        assert_eq!(
            String::from_utf8(row).unwrap(),
            "1.500000,thigh,0.000000,0.250000,0.000000,0.00000,9.80665,-3.00000\n"
        );
        let mut out = AngleWriter::new(Vec::new()).unwrap();
        let f = JointFrame {
            seq: 0,
            time_s: -0.0001,
            angles_deg: [-0.00001, -0.0, 0.0, 1.0, -2.5, -0.00004, -0.00006],
            velocities_deg_s: [0.0; 7],
            accelerations_deg_s2: [0.0; 7],
            sensor_fresh: [true; 3],
            joint_fresh: [true; 3],
            joint_valid: [true; 3],
            settled: true,
            in_model: true,
            null_reason: Default::default(),
            mode: Default::default(),
            free_angles_deg: [f64::NAN; 7],
        };
        out.write(&f).unwrap();
        let text = String::from_utf8(out.finish().unwrap()).unwrap();
        let row = text.lines().nth(1).unwrap();
        assert_eq!(
            row,
            "0.000,0.0000,0.0000,0.0000,1.0000,-2.5000,0.0000,-0.0001,chain"
        );
        assert!(!text.contains("-0.0000"), "{text}");
    }

    #[test]
    fn magnetometer_columns_are_optional_and_round_trip() {
        // Columns after the eight, by name, in any place; empty cells: no reading.
        let text = "time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z,note,mag_z,mag_x,mag_y\n\
                    0.0,tibia,0,0,0,9.8,0,0,a,-40.5,20.25,1\n\
                    0.01,thigh,0,0,0,9.8,0,0,b,,,\n\
                    0.005,back,0,0,0,9.8,0,0\n";
        let rec = Recording::parse_csv(text, Path::new("m.csv")).unwrap();
        assert_eq!(rec.samples[0].mag, Some([20.25, 1.0, -40.5]));
        assert_eq!(rec.samples[1].mag, None);
        assert_eq!(rec.samples[2].mag, None);
        assert!(rec.has_mag());
        // Written back: the three columns after the eight, read back equal.
        let dir = std::env::temp_dir().join(format!("imupose-mag-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("r.csv");
        rec.write_csv(&f).unwrap();
        let written = std::fs::read_to_string(&f).unwrap();
        assert!(
            written.contains(&format!("{RAW_HEADER},mag_x,mag_y,mag_z\n")),
            "{written}"
        );
        let back = Recording::read_csv(&f).unwrap();
        assert_eq!(
            back.samples.iter().map(|s| s.mag).collect::<Vec<_>>(),
            rec.samples.iter().map(|s| s.mag).collect::<Vec<_>>()
        );
        std::fs::remove_dir_all(&dir).ok();
        // Half a set of columns, a bad number, a row cut short: named errors.
        let two = "time_s,sensor,gyro_x,gyro_y,gyro_z,accel_x,accel_y,accel_z,mag_x,mag_y\n";
        let e = Recording::parse_csv(two, Path::new("m.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("all three of mag_x, mag_y, mag_z"), "{e}");
        let bad = format!("{RAW_HEADER},mag_x,mag_y,mag_z\n0.0,tibia,0,0,0,9.8,0,0,1,x,3\n");
        let e = Recording::parse_csv(&bad, Path::new("m.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.csv:2:") && e.contains("mag_y"), "{e}");
        let cut = format!(
            "{RAW_HEADER},mag_x,mag_y,mag_z\n0.0,tibia,0,0,0,9.8,0,0,1,2\n0.1,tibia,0,0,0,9.8,0,0\n"
        );
        let e = Recording::parse_csv(&cut, Path::new("m.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.csv:2:") && e.contains("mag_z"), "{e}");
        // as_recorded keeps the reading at the written resolution
        let q = as_recorded(&ImuSample {
            mag: Some([12.34567, -0.0004, 3.0]),
            ..rec.samples[0]
        });
        assert_eq!(q.mag, Some([12.346, 0.0, 3.0]));
    }

    #[test]
    fn header_embeds_the_session_and_reads_it_back() {
        let mut h = String::new();
        let session = "[subject]\nheight = 1.7\n";
        push_header(
            &mut h,
            "2026-12-14T03:21:42Z",
            &["config: /x.toml".to_string()],
            Some(session),
        );
        assert!(h.starts_with("# imupose recording"), "{h}");
        assert!(h.contains("# config: /x.toml\n"), "{h}");
        assert!(h.ends_with(&format!("{RAW_HEADER}\n")), "{h}");
        assert_eq!(embedded_session(&h).as_deref(), Some(session));
        let rec = Recording::parse_csv(
            &format!(
                "{h}0.0,tibia,0,0,0,0,0,9.8\n0.0,thigh,0,0,0,0,0,9.8\n0.0,back,0,0,0,0,0,9.8\n"
            ),
            Path::new("r.csv"),
        )
        .unwrap();
        assert_eq!(rec.samples.len(), 3);
        assert_eq!(embedded_session("time_s,sensor\n"), None);
    }

    #[test]
    fn write_read_round_trip() {
        let dir = imupose_testkit::temp_dir("recording");
        let r = parse(OK).unwrap();
        let path = dir.join("r.csv");
        r.write_csv(&path).unwrap();
        let back = Recording::read_csv(&path).unwrap();
        assert_eq!(back.samples, r.samples);
    }
}
