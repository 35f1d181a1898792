//! The neighbour test: a frame whose values passed the payload checksum and the range check
//! but jump from their neighbours in time the way a corrupted bit makes them jump is
//! refused ([`JumpCheck`]).
//!
//! # Why
//!
//! The 2.x checksum is the 8-bit sum of the payload. Two flipped bits at the same bit
//! position of two payload bytes, one 0→1 and one 1→0 (or both at bit 7 in the same
//! direction, ±256), leave it unchanged: about one double-bit error in sixteen passes. A
//! frame's six values are big-endian f32 (gyro rad/s, accelerometer g); such a pair can
//! change one value by two bits or two values by one bit each. A flip in the exponent makes
//! a huge or non-finite value (the range check in `stream.rs` refuses it); a flip in the
//! high mantissa bits makes a jump (this test); a flip in the low mantissa bits is a tiny
//! change that no test on the values can tell from the sensor's noise (counted and stated
//! in `docs/sensor-timing.md`).
//!
//! # Rule (per sensor, per value)
//!
//! Each frame the timestamp gate accepted is **held until the next one** of the same sensor
//! (one frame of latency: the median cost is one streaming interval; a held frame is
//! released by the processor after [`HOLD_MAX_US`] without a successor). With `P` the last
//! frame taken, `H` the held one and `N` the next, all on the sensor's clock:
//!
//! - the prediction `p` of each value of `H` is the linear interpolation between `P` and
//!   `N` at `H`'s time (both neighbours within [`FRESH_US`]); with only `P` (no successor
//!   in time, end of session) the linear extrapolation from the two frames before `H`;
//! - the *expected disagreement* `T` is the largest of
//!   - `NOISE_K` × the value's running mean absolute residual (the sensor's noise and the
//!     ordinary curvature of the motion; at least [`FLOOR_G`] / [`FLOOR_RAD_S`]),
//!   - `ROUGH_K` × the largest residual of the eight frames taken before `P` (a body in
//!     an impact rings for 30–60 ms: the residuals of its frames before this one say how
//!     rough the signal is now),
//!   - `ONSET_K` × how far `N` is from the straight line through the two frames before
//!     `H` (an impact that starts at `H` moves `N` too, a corrupted `H` does not);
//!
//!   none of these uses `H` itself, so a corrupted value cannot raise its own bound;
//! - `H` is refused when one or two of its values are further than `T` from their
//!   predictions **and** a checksum-cancelling pair explains them: for one value, one
//!   flipped bit or two at the same position of two of its bytes bring it within `T` of
//!   its prediction; for two values, one flipped bit in each, at the same bit of a byte
//!   (one 0→1 and one 1→0, or both at bit 7), brings both within their bounds. Three or
//!   more values off is an event of the body (an impact moves all axes), not a pair of
//!   flipped bits, and is taken; so is a departure that no flip explains. These conditions
//!   make the test specific to bit errors. Under the copies guard (`stream.rs`: gyro and
//!   accelerometer streamed twice and compared bit for bit) only what passes both copies
//!   and the checksum is looked for: one value off, explained by a flip of bit 31, 23, 15
//!   or 7 (the same bit 7 of a byte flipped in both copies; [`Explain::CopiedBit7`]).
//!
//! A frame without a fresh previous frame (the first of a session, or after more than
//! [`FRESH_US`] without one) has nothing to be compared with and is taken; it starts the
//! next comparisons. Refused frames never enter the history.
//!
//! # Thresholds
//!
//! Derived in `docs/sensor-timing.md` §6 from the impacts a body segment produces (to the
//! 3-Space's widest ±8 g and 20 rad/s, shank impacts ringing at 15–50 Hz for 30–60 ms, as
//! in `crates/sim/src/realism.rs`), the demo recording and the simulator, with no refusal on
//! any of them (`values::tests`).
//!
//! No allocation: fixed arrays.

/// Values per frame: gyro x, y, z (rad/s) then accelerometer x, y, z (g).
pub const VALUES: usize = 6;

/// Smallest expected disagreement of an accelerometer value, g: the resolution of the
/// 3-Space's accelerometer on its widest (±8 g) range, 4 mg per count, plus as much again
/// for the sensor's noise.
pub const FLOOR_G: f32 = 0.008;
/// Smallest expected disagreement of a gyro value, rad/s: the rate gyro's noise at 100 Hz
/// bandwidth (about 0.03 °/s/√Hz, ×10 ≈ 0.005 rad/s) doubled.
pub const FLOOR_RAD_S: f32 = 0.01;
/// A neighbour further than this in sensor time is not compared with, µs (40 ms: four
/// frames at 100 Hz; beyond it the linear interpolation of body motion is no longer a
/// prediction).
pub const FRESH_US: f64 = 40_000.0;
/// A held frame without a successor is judged against its past alone after this, µs of
/// host time (the processor's `release_stale`).
pub const HOLD_MAX_US: u64 = 30_000;
/// Multiple of the running mean absolute residual: about 9 σ for Gaussian noise (mean |r|
/// = 0.8 σ; the demo's noise has heavier tails, its largest residual is 6 mean |r|).
const NOISE_K: f32 = 7.0;
/// Multiple of the recent largest residual beyond noise (a ringing impact's residual at one
/// frame is at most about twice the largest of the frames one period before it, at
/// irregular 9–13 ms steps: (13/9)² ≈ 2.1).
const ROUGH_K: f32 = 3.0;
/// What noise alone makes of the largest of eight residuals, in mean |r| (2.6 on average,
/// 3.5 in one case in a hundred): only the excess counts as roughness.
const ROUGH_NOISE: f32 = 3.5;
/// Multiple of the next frame's distance from the line of the past beyond noise (an impact
/// starting at `H`: the residual is at most 1.75 times that distance,
/// `docs/sensor-timing.md` §6).
const ONSET_K: f32 = 2.5;
/// What noise alone makes of that distance, in mean |r| (its spread is 3.7 σ of one
/// sample, about 3.8 mean |r|: three of those).
const ONSET_NOISE: f32 = 12.0;
/// The running mean starts at this many times the floor (a new sensor's noise is not
/// known: the test starts lenient, 0.032 g / 0.04 rad/s, about 12 times the demo's residual
/// noise, and tightens within about half a second).
const NOISE_INIT: f32 = 4.0;
/// A frame is in an impact when some value's roughness bound exceeds this many times its
/// noise bound.
const EVENT_K: f32 = 2.0;
/// In an impact, a value counts as off only beyond this many times its bound (an impact's
/// own departures from the prediction reach about twice the bound in the simulated
/// impacts of `values::tests`).
const EVENT_MARGIN: f32 = 5.0;
/// Frames whose residuals make the roughness.
const ROUGH_N: usize = 8;
/// Weight of a new residual in the running mean (1/32: about 0.3 s at 100 Hz).
const NOISE_ALPHA: f32 = 1.0 / 32.0;

/// Which corruptions a [`JumpCheck`] looks for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Explain {
    /// A checksum-cancelling pair inside one 24-byte copy of the values (the 2-slot
    /// stream): one value changed by one or two bits, or two values by one bit each.
    #[default]
    Pairs,
    /// The 3-slot stream, whose copies must be bit-identical (`stream.rs`): the only
    /// two-flip change that passes both the copies and the checksum is the same bit 7 of
    /// the same byte in both copies (+128 twice = 256 ≡ 0), i.e. one of bits 31 (sign),
    /// 23 (exponent's lowest), 15 or 7 of one value. Only that is looked for.
    CopiedBit7,
}

/// What became of one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JumpVerdict {
    /// Taken without comparison (no fresh neighbour before it).
    Unjudged,
    /// Compared and taken.
    Taken,
    /// Refused: value `index` (0–2 gyro, 3–5 accelerometer) jumped as a flipped bit does.
    Refused {
        /// Which value.
        index: usize,
    },
}

/// Counts of a [`JumpCheck`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct JumpCounts {
    /// Frames taken (compared or not).
    pub taken: u64,
    /// Of them, taken without a comparison.
    pub unjudged: u64,
    /// Frames refused.
    pub refused: u64,
}

#[derive(Clone, Copy, Debug)]
struct Obs {
    v: [f32; VALUES],
    t_us: f64,
    /// |residual| when it was judged two-sided (0 otherwise).
    r: [f32; VALUES],
}

#[derive(Clone, Copy, Debug)]
struct Held<T> {
    v: [f32; VALUES],
    t_us: f64,
    item: T,
}

/// The neighbour test of one sensor (module doc). `T` travels with each frame and is
/// handed back when the frame is taken.
#[derive(Clone, Debug)]
pub struct JumpCheck<T: Copy> {
    /// Taken frames, newest first (`hist[0]` = P).
    hist: [Option<Obs>; ROUGH_N + 2],
    held: Option<Held<T>>,
    /// Running mean |residual| per value.
    noise: [f32; VALUES],
    counts: JumpCounts,
    explain: Explain,
}

impl<T: Copy> Default for JumpCheck<T> {
    fn default() -> Self {
        Self::new()
    }
}

fn floor(i: usize) -> f32 {
    if i < 3 { FLOOR_RAD_S } else { FLOOR_G }
}

/// True when one flipped bit, or two at the same position of two different bytes, turns
/// `v` into a value within `tol` of `p` and at least `least` away from `v` (units of `v`;
/// a smaller change is below the size the test is for).
pub fn flip_explains(v: f32, p: f32, tol: f32, least: f32) -> bool {
    let u = v.to_bits();
    let near = |m: u32| {
        let c = f32::from_bits(u ^ m);
        c.is_finite() && (c - p).abs() <= tol && (c - v).abs() >= least
    };
    for b in 0..32 {
        if near(1 << b) {
            return true;
        }
    }
    for b1 in 0..32u32 {
        for b2 in ((b1 + 8)..32).step_by(8) {
            // A cancelling pair flips one 0 and one 1 (so the two bits differ before and
            // after), except at bit 7 of both bytes, where two equal flips add ±256.
            let differ = (u >> b1) & 1 != (u >> b2) & 1;
            if (differ || b1 % 8 == 7) && near((1 << b1) | (1 << b2)) {
                return true;
            }
        }
    }
    false
}

/// True when flipping one of bits 31, 23, 15 or 7 of `v` (bit 7 of one of its bytes)
/// brings it within `tol` of `p` and changes it by at least `least` (units of `v`).
pub fn bit7_explains(v: f32, p: f32, tol: f32, least: f32) -> bool {
    let u = v.to_bits();
    [31u32, 23, 15, 7].iter().any(|&b| {
        let c = f32::from_bits(u ^ (1 << b));
        c.is_finite() && (c - p).abs() <= tol && (c - v).abs() >= least
    })
}

/// True when one flipped bit in each of `x` and `y` (value, prediction, bound, least
/// change), at the same bit of a byte and cancelling in the byte sum, brings both within
/// their bounds, one of them changing by at least its least change.
pub fn pair_explains(x: (f32, f32, f32, f32), y: (f32, f32, f32, f32)) -> bool {
    // Per bit: 1 = explains, 2 = explains with a change of at least `least`.
    let bits = |(v, p, tol, least): (f32, f32, f32, f32)| -> [u8; 32] {
        let u = v.to_bits();
        std::array::from_fn(|b| {
            let c = f32::from_bits(u ^ (1 << b));
            if !c.is_finite() || (c - p).abs() > tol {
                0
            } else if (c - v).abs() >= least {
                2
            } else {
                1
            }
        })
    };
    let (bx, by) = (bits(x), bits(y));
    let (ux, uy) = (x.0.to_bits(), y.0.to_bits());
    (0..32u32).filter(|&b| bx[b as usize] > 0).any(|b1| {
        (0..32u32).filter(|&b| by[b as usize] > 0).any(|b2| {
            b1 % 8 == b2 % 8
                && ((ux >> b1) & 1 != (uy >> b2) & 1 || b1 % 8 == 7)
                && bx[b1 as usize].max(by[b2 as usize]) == 2
        })
    })
}

/// The least change worth refusing a frame for, in the value's unit: the target sizes of
/// issue 26, 0.05 rad/s (gyro) and 0.02 g (accelerometer). A flip that changes a value by
/// less is below them and is not looked for (a genuine frame is never refused for it).
fn least(i: usize) -> f32 {
    if i < 3 { 0.05 } else { 0.02 }
}

impl<T: Copy> JumpCheck<T> {
    /// An empty check looking for [`Explain::Pairs`].
    pub fn new() -> Self {
        Self::looking_for(Explain::Pairs)
    }

    /// An empty check looking for `explain`.
    pub fn looking_for(explain: Explain) -> Self {
        JumpCheck {
            hist: [None; ROUGH_N + 2],
            held: None,
            noise: std::array::from_fn(|i| NOISE_INIT * floor(i) / NOISE_K),
            counts: JumpCounts::default(),
            explain,
        }
    }

    /// What the check looks for.
    pub fn explain(&self) -> Explain {
        self.explain
    }

    /// Changes what the check looks for from the next judged frame on (history, noise and
    /// counts are kept).
    pub fn set_explain(&mut self, explain: Explain) {
        self.explain = explain;
    }

    /// Counts so far.
    pub fn counts(&self) -> JumpCounts {
        self.counts
    }

    /// True while a frame is held.
    pub fn holding(&self) -> bool {
        self.held.is_some()
    }

    /// The held frame's item, if any (e.g. to see how long it waited).
    pub fn held_item(&self) -> Option<&T> {
        self.held.as_ref().map(|h| &h.item)
    }

    /// Takes the next frame: `v` its values (gyro rad/s, accelerometer g), `t_us` its
    /// sensor time (µs, unwrapped). The held frame, if any, is judged now; taken frames go
    /// to `out`. Returns the verdict on the frame that was held, if one was.
    pub fn push(
        &mut self,
        v: [f32; VALUES],
        t_us: u64,
        item: T,
        out: &mut dyn FnMut(T),
    ) -> Option<JumpVerdict> {
        let t = t_us as f64;
        let verdict = match self.held {
            Some(h) if t > h.t_us => {
                let n = (t - h.t_us <= FRESH_US).then_some((v, t));
                Some(self.judge(n, out))
            }
            Some(_) => {
                // The sensor's clock restarted: judge the held frame on its past, start
                // afresh.
                let v = self.judge(None, out);
                self.hist = [None; ROUGH_N + 2];
                Some(v)
            }
            None => None,
        };
        self.held = Some(Held { v, t_us: t, item });
        verdict
    }

    /// Judges the held frame on its past alone (end of session, or no successor for
    /// [`HOLD_MAX_US`]).
    pub fn flush(&mut self, out: &mut dyn FnMut(T)) -> Option<JumpVerdict> {
        self.held.is_some().then(|| self.judge(None, out))
    }

    /// Forgets the history (new session; the learned noise is kept); a held frame is
    /// judged first.
    pub fn reset(&mut self, out: &mut dyn FnMut(T)) {
        self.flush(out);
        self.hist = [None; ROUGH_N + 2];
    }

    fn judge(&mut self, next: Option<([f32; VALUES], f64)>, out: &mut dyn FnMut(T)) -> JumpVerdict {
        let h = self.held.take().expect("a held frame");
        let fresh = |o: &Option<Obs>, t: f64| o.filter(|o| t - o.t_us <= FRESH_US && t > o.t_us);
        let Some(p) = fresh(&self.hist[0], h.t_us) else {
            self.counts.unjudged += 1;
            self.take(h, [0.0; VALUES], false, out);
            return JumpVerdict::Unjudged;
        };
        let a1 = fresh(&self.hist[1], p.t_us);
        let mut resid = [0f32; VALUES];
        // Per value: prediction, |residual|, bound from noise, bound from the signal's
        // roughness (None: not tested).
        let mut judged: [Option<(f32, f32, f32, f32)>; VALUES] = [None; VALUES];
        for i in 0..VALUES {
            // Straight line through the two frames before H, evaluated at time `at`.
            let line = |at: f64| -> Option<f32> {
                let a = a1?;
                let s = f64::from(p.v[i] - a.v[i]) / (p.t_us - a.t_us);
                Some((f64::from(p.v[i]) + s * (at - p.t_us)) as f32)
            };
            let (pred, onset) = match next {
                Some((nv, nt)) => {
                    let (x0, t0) = (f64::from(p.v[i]), p.t_us);
                    let (x1, t1) = (f64::from(nv[i]), nt);
                    let th = h.t_us;
                    let pred = (x0 + (th - t0) / (t1 - t0) * (x1 - x0)) as f32;
                    (pred, line(nt).map_or(0.0, |l| (nv[i] - l).abs()))
                }
                None => match line(h.t_us) {
                    Some(l) => (l, 0.0),
                    None => {
                        // Only P: nothing to extrapolate with; no test on this value.
                        continue;
                    }
                },
            };
            let rough = self.hist[1..]
                .iter()
                .flatten()
                .filter(|o| h.t_us - o.t_us <= FRESH_US * 4.0)
                .map(|o| o.r[i])
                .fold(0f32, f32::max);
            let one_sided = if next.is_none() { 2.0 } else { 1.0 };
            let n = self.noise[i];
            let base = one_sided * (NOISE_K * n).max(floor(i));
            let rough = one_sided
                * (ROUGH_K * (rough - ROUGH_NOISE * n).max(0.0)
                    + ONSET_K * (onset - ONSET_NOISE * n).max(0.0));
            let r = (h.v[i] - pred).abs();
            if next.is_some() {
                resid[i] = r;
            }
            judged[i] = Some((pred, r, base, rough));
        }
        // An impact shakes all three axes of a sensor: each value's roughness bound is the
        // largest of its kind (gyro, accelerometer).
        for kind in [0..3, 3..6] {
            let most = judged[kind.clone()]
                .iter()
                .flatten()
                .map(|j| j.3)
                .fold(0f32, f32::max);
            for j in judged[kind].iter_mut().flatten() {
                j.3 = most;
            }
        }
        // An impact (some value rough beyond EVENT_K times its noise bound) shakes every
        // axis: there, only departures EVENT_MARGIN times beyond the bound count.
        let event = judged
            .iter()
            .flatten()
            .any(|&(_, _, base, rough)| rough > EVENT_K * base);
        let margin = if event { EVENT_MARGIN } else { 1.0 };
        // Values further from their prediction than expected: (index, prediction, bound).
        let mut off: [(usize, f32, f32); VALUES] = [(0, 0.0, 0.0); VALUES];
        let mut n_off = 0;
        for (i, j) in judged.iter().enumerate() {
            if let Some((pred, r, base, rough)) = *j
                && r > margin * (base + rough)
            {
                off[n_off] = (i, pred, base + rough);
                n_off += 1;
            }
        }
        // A cancelling pair changes one value (two bits) or two values (one bit each, at the
        // same bit of a byte): three or more values beyond their noise is an event of the
        // body (an impact), not a corrupted frame.
        // (Judged on its past alone, the extrapolation's own misses exceed the noise: the
        // rule is for frames between two neighbours.)
        let beyond_noise = if next.is_some() {
            judged
                .iter()
                .flatten()
                .filter(|&&(_, r, base, _)| r > base)
                .count()
        } else {
            0
        };
        let refused = match (
            self.explain,
            &off[..if beyond_noise >= 3 { 0 } else { n_off }],
        ) {
            (Explain::CopiedBit7, [(i, pred, tol)]) => {
                bit7_explains(h.v[*i], *pred, *tol, least(*i)).then_some(*i)
            }
            (Explain::CopiedBit7, _) => None,
            (Explain::Pairs, [(i, pred, tol)]) => {
                flip_explains(h.v[*i], *pred, *tol, least(*i)).then_some(*i)
            }
            (Explain::Pairs, [a, b]) => pair_explains(
                (h.v[a.0], a.1, a.2, least(a.0)),
                (h.v[b.0], b.1, b.2, least(b.0)),
            )
            .then_some(a.0),
            (Explain::Pairs, _) => None,
        };
        if let Some(index) = refused {
            self.counts.refused += 1;
            return JumpVerdict::Refused { index };
        }
        self.take(h, resid, next.is_some(), out);
        JumpVerdict::Taken
    }

    fn take(&mut self, h: Held<T>, r: [f32; VALUES], two_sided: bool, out: &mut dyn FnMut(T)) {
        if two_sided {
            for (n, r) in self.noise.iter_mut().zip(r) {
                // Winsorised: one large residual (an impact) moves the mean by at most 3×.
                let r = r.min(3.0 * *n);
                *n += NOISE_ALPHA * (r - *n);
            }
        }
        self.hist.rotate_right(1);
        self.hist[0] = Some(Obs {
            v: h.v,
            t_us: h.t_us,
            r,
        });
        self.counts.taken += 1;
        out(h.item);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::driver::test_rng::Rng;

    /// One sensor's frames: sensor time µs and the six values as sent.
    type Stream = Vec<(u64, [f32; VALUES])>;

    /// Runs `s` through a check; returns the refused frames' indices and the count of
    /// unjudged ones.
    fn run(s: &Stream) -> (Vec<usize>, JumpCounts) {
        run_looking_for(s, Explain::Pairs)
    }

    fn run_looking_for(s: &Stream, explain: Explain) -> (Vec<usize>, JumpCounts) {
        let mut c = JumpCheck::<usize>::looking_for(explain);
        let mut taken = Vec::new();
        for (k, (t, v)) in s.iter().enumerate() {
            c.push(*v, *t, k, &mut |k| taken.push(k));
        }
        c.flush(&mut |k| taken.push(k));
        let refused = (0..s.len()).filter(|k| !taken.contains(k)).collect();
        (refused, c.counts())
    }

    /// Every recording in the repository (`config/`, the fuzz seeds): time_s, sensor,
    /// gyro rad/s, accelerometer m/s², per sensor.
    fn repository_recordings() -> Vec<(String, Stream)> {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let mut files = Vec::new();
        for dir in ["config/demo", "fuzz/seeds/recording_csv"] {
            for e in std::fs::read_dir(root.join(dir)).expect("recordings directory") {
                let p = e.unwrap().path();
                if p.extension().is_some_and(|x| x == "csv") {
                    files.push(p);
                }
            }
        }
        let mut out = Vec::new();
        for p in files {
            let text = std::fs::read_to_string(&p).unwrap();
            if !text.lines().any(|l| l.starts_with("time_s,sensor,gyro_x")) {
                continue; // not a raw recording (e.g. the truth's angles)
            }
            let mut per: std::collections::BTreeMap<String, Stream> = Default::default();
            for line in text.lines().filter(|l| !l.starts_with('#')) {
                let f: Vec<&str> = line.trim_end_matches('\r').split(',').collect();
                if f.len() < 8 || f[0] == "time_s" {
                    continue;
                }
                let Ok(t) = f[0].parse::<f64>() else { continue };
                let Ok(v) = f[2..8]
                    .iter()
                    .map(|x| x.parse::<f64>())
                    .collect::<Result<Vec<_>, _>>()
                else {
                    continue;
                };
                let g = 9.806_65;
                let vals = [v[0], v[1], v[2], v[3] / g, v[4] / g, v[5] / g].map(|x| x as f32);
                per.entry(f[1].to_string())
                    .or_default()
                    .push(((t * 1e6).round() as u64, vals));
            }
            for (s, st) in per {
                out.push((format!("{}:{s}", p.display()), st));
            }
        }
        assert!(out.len() >= 6, "recordings found: {}", out.len());
        out
    }

    /// Impacts to the sensor's range: a leg swinging (gyro to 6 rad/s, accelerometer
    /// ±1.5 g about gravity) with a heel strike every 0.5–1.2 s: a half-sine shock of
    /// 20–50 ms (tibial shock in running) to 7 g along a random direction, the rotation
    /// stopped by up to 10 rad/s over the same time, then ringing at 15–50 Hz decaying in
    /// 30–60 ms (the simulator's shank, `crates/sim/src/realism.rs`) to 6 g and 8 rad/s,
    /// all saturated at ±8 g / ±20 rad/s; sensor noise 3 mg and 0.005 rad/s; frames at
    /// irregular steps in `[lo_ms, hi_ms]`.
    /// (`with_hits` false: the same swing and noise without heel strikes.)
    fn impacts(seed: u64, n: usize, (lo_ms, hi_ms): (f64, f64), with_hits: bool) -> Stream {
        let mut rng = Rng(seed);
        let dir = |rng: &mut Rng| {
            let v = [rng.normal(), rng.normal(), rng.normal()];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            v.map(|x| x / n)
        };
        struct Hit {
            t: f64,
            dur: f64,
            pa: [f64; 3],
            pg: [f64; 3],
            f: f64,
            tau: f64,
            ra: [f64; 3],
            rg: [f64; 3],
            phase: f64,
        }
        let mut hits = Vec::new();
        let mut t = 0.3;
        while with_hits && t < n as f64 * hi_ms * 1e-3 {
            let (d1, d2, d3, d4) = (dir(&mut rng), dir(&mut rng), dir(&mut rng), dir(&mut rng));
            // Tibial shock: 20–50 ms (running) pulses; the soft tissue then rings.
            let (a, g) = (rng.u(0.5, 7.0), rng.u(0.5, 10.0));
            let (ra, rg) = (rng.u(0.2, 6.0), rng.u(0.2, 8.0));
            hits.push(Hit {
                t,
                dur: rng.u(0.020, 0.050),
                pa: d1.map(|x| x * a),
                pg: d2.map(|x| x * g),
                f: rng.u(15.0, 50.0),
                tau: rng.u(0.03, 0.06),
                ra: d3.map(|x| x * ra),
                rg: d4.map(|x| x * rg),
                phase: rng.u(0.0, std::f64::consts::TAU),
            });
            t += rng.u(0.5, 1.2);
        }
        let swing = [rng.u(1.0, 6.0), rng.u(0.5, 3.0), rng.u(0.2, 2.0)];
        let mut out = Vec::with_capacity(n);
        let mut t = 0.0;
        for _ in 0..n {
            t += rng.u(lo_ms, hi_ms) * 1e-3;
            let w = std::f64::consts::TAU * 0.9;
            let mut g = [0.0; 3];
            let mut a = [0.0; 3];
            for i in 0..3 {
                g[i] = swing[i] * (w * t + i as f64).sin();
                a[i] = [0.0, 0.0, 1.0][i] + 1.5 / (1.0 + i as f64) * (2.0 * w * t + i as f64).sin();
            }
            for h in hits.iter().filter(|h| t >= h.t && t < h.t + 0.4) {
                let s = t - h.t;
                let pulse = if s < h.dur {
                    (std::f64::consts::PI * s / h.dur).sin()
                } else {
                    0.0
                };
                // The segment's rotation is stopped: a smooth step over the pulse.
                let step = 0.5 - 0.5 * (std::f64::consts::PI * (s / h.dur).min(1.0)).cos();
                // A damped oscillation set off by the blow: the displacement starts at
                // zero (so does the acceleration), the rocking rate starts at its largest.
                let decay = (-s / h.tau).exp();
                let ph = std::f64::consts::TAU * h.f * s;
                let (ring_a, ring_g) = (decay * ph.sin(), decay * (ph + h.phase * 0.0).cos());
                for i in 0..3 {
                    a[i] += h.pa[i] * pulse + h.ra[i] * ring_a;
                    g[i] += h.pg[i] * step + h.rg[i] * ring_g;
                }
            }
            let v: [f64; 6] = std::array::from_fn(|i| {
                if i < 3 {
                    (g[i] + 0.005 * rng.normal()).clamp(-20.0, 20.0)
                } else {
                    (a[i - 3] + 0.003 * rng.normal()).clamp(-8.0, 8.0)
                }
            });
            out.push(((t * 1e6) as u64, v.map(|x| x as f32)));
        }
        out
    }

    #[test]
    fn one_and_two_bit_flips_are_recognised() {
        let v = f32::from_bits(0x3F80_1000); // 1.0 and bit 12
        assert!(flip_explains(
            f32::from_bits(v.to_bits() ^ (1 << 20)),
            v,
            1e-6,
            0.1
        ));
        // Below the least change worth looking for (bit 20 of 1.0 is 0.125).
        assert!(!flip_explains(
            f32::from_bits(v.to_bits() ^ (1 << 20)),
            v,
            1e-6,
            0.2
        ));
        // Bit 20 0→1 and bit 12 1→0: +16 and −16 in two bytes, a cancelling pair.
        let two = f32::from_bits(v.to_bits() ^ (1 << 20) ^ (1 << 12));
        assert!(flip_explains(two, v, 1e-6, 0.1));
        // Both 0→1 (bits 20 and 4): +16 + 16, the checksum sees it; not a cancelling pair.
        assert!(!flip_explains(
            f32::from_bits(v.to_bits() ^ (1 << 20) ^ (1 << 4)),
            v,
            1e-6,
            0.0
        ));
        // Two bits at positions that are not the same bit of two bytes: no cancelling pair.
        assert!(!flip_explains(
            f32::from_bits(v.to_bits() ^ (1 << 20) ^ (1 << 13)),
            v,
            1e-6,
            0.0
        ));
        // A value far from the prediction that no flip explains.
        assert!(!flip_explains(1.7, 1.0, 0.01, 0.0));
        // Across two values: bit 20 of x (0→1) with bit 4 of y (1→0).
        let (x, y) = (1.0f32, f32::from_bits(0x3F80_0010));
        let (cx, cy) = (
            f32::from_bits(x.to_bits() ^ (1 << 20)),
            f32::from_bits(y.to_bits() ^ (1 << 4)),
        );
        assert!(pair_explains((cx, x, 1e-6, 0.1), (cy, y, 1e-6, 0.1)));
        // Bit 20 with bit 5: not the same bit of a byte.
        let cy5 = f32::from_bits(y.to_bits() ^ (1 << 5));
        assert!(!pair_explains((cx, x, 1e-6, 0.1), (cy5, y, 1e-6, 0.1)));
    }

    #[test]
    fn no_recording_in_the_repository_loses_a_frame() {
        let mut frames = 0;
        for (name, s) in repository_recordings() {
            let (refused, counts) = run(&s);
            assert!(refused.is_empty(), "{name}: refused {refused:?}");
            assert_eq!(counts.taken as usize, s.len(), "{name}");
            frames += s.len();
        }
        eprintln!("{frames} frames of recordings, none refused");
        assert!(frames > 10_000, "{frames} frames");
    }

    #[test]
    fn impacts_to_the_sensors_range_lose_no_frame() {
        let (mut frames, mut bad) = (0, Vec::new());
        for seed in 1..=40u64 {
            for steps in [(9.0, 13.0), (5.0, 5.0), (4.0, 6.0)] {
                let s = impacts(seed * 7919, 3000, steps, true);
                let (refused, _) = run(&s);
                if !refused.is_empty() {
                    bad.push((seed, steps, refused));
                }
                frames += s.len();
            }
        }
        eprintln!("{frames} frames with impacts, refused: {bad:?}");
        assert!(bad.is_empty(), "genuine frames refused: {bad:?}");
    }

    /// Every checksum-cancelling bit pair (one 0→1 and one 1→0 at the same bit of two
    /// payload bytes, or both at bit 7) in sampled frames of streams with and without
    /// impacts: what is taken and how far it is from what was sent.
    #[test]
    fn cancelling_bit_pairs_are_refused_or_small() {
        let mut report = Vec::new();
        for (name, streams) in [
            (
                "recordings",
                repository_recordings()
                    .into_iter()
                    .map(|x| x.1)
                    .collect::<Vec<_>>(),
            ),
            (
                "walking",
                (1..=4u64)
                    .map(|s| impacts(s * 31, 3000, (9.0, 13.0), false))
                    .collect(),
            ),
            (
                "impacts",
                (1..=4u64)
                    .map(|s| impacts(s * 31, 3000, (9.0, 13.0), true))
                    .collect(),
            ),
        ] {
            let (mut pairs, mut taken, mut big) = (0u64, 0u64, 0u64);
            let (mut worst_g, mut worst_a) = (0f32, 0f32);
            let mut hist_a = [0u64; 8]; // taken accel errors by size: <1e-4, <1e-3, <0.005, <0.01, <0.02, <0.05, <0.2, more
            for s in &streams {
                let mut c = JumpCheck::<usize>::new();
                for k in 0..s.len().saturating_sub(1) {
                    if k > 20 && k % 37 == 0 {
                        let mut bytes = [0u8; 24];
                        for (i, v) in s[k].1.iter().enumerate() {
                            bytes[4 * i..4 * i + 4].copy_from_slice(&v.to_be_bytes());
                        }
                        for i in 0..24 {
                            for j in i + 1..24 {
                                for b in 0..8 {
                                    let (bi, bj) = ((bytes[i] >> b) & 1, (bytes[j] >> b) & 1);
                                    if bi == bj && b != 7 {
                                        continue;
                                    }
                                    let mut x = bytes;
                                    x[i] ^= 1 << b;
                                    x[j] ^= 1 << b;
                                    debug_assert_eq!(
                                        crate::codec::checksum(&x),
                                        crate::codec::checksum(&bytes)
                                    );
                                    let v: [f32; 6] = std::array::from_fn(|q| {
                                        f32::from_be_bytes(x[4 * q..4 * q + 4].try_into().unwrap())
                                    });
                                    pairs += 1;
                                    // The range check of `stream.rs`.
                                    let in_range = v[..3]
                                        .iter()
                                        .all(|g| g.is_finite() && g.abs() <= 40.0)
                                        && v[3..].iter().all(|a| a.is_finite() && a.abs() <= 9.0);
                                    if !in_range {
                                        continue;
                                    }
                                    let mut cc = c.clone();
                                    let mut got = None;
                                    cc.push(v, s[k].0, 1, &mut |_| {});
                                    cc.push(s[k + 1].1, s[k + 1].0, 2, &mut |i| {
                                        if i == 1 {
                                            got = Some(());
                                        }
                                    });
                                    if got.is_some() {
                                        taken += 1;
                                        let eg = (0..3)
                                            .map(|q| (v[q] - s[k].1[q]).abs())
                                            .fold(0f32, f32::max);
                                        let ea = (3..6)
                                            .map(|q| (v[q] - s[k].1[q]).abs())
                                            .fold(0f32, f32::max);
                                        worst_g = worst_g.max(eg);
                                        worst_a = worst_a.max(ea);
                                        if eg > 0.05 || ea > 0.02 {
                                            big += 1;
                                        }
                                        let bin = [1e-4, 1e-3, 0.005, 0.01, 0.02, 0.05, 0.2]
                                            .iter()
                                            .position(|&l| ea < l)
                                            .unwrap_or(7);
                                        hist_a[bin] += 1;
                                    }
                                }
                            }
                        }
                    }
                    c.push(s[k].1, s[k].0, k, &mut |_| {});
                }
            }
            eprintln!(
                "{name}: {pairs} cancelling pairs, {taken} taken, {big} beyond 0.05 rad/s / 0.02 g; worst {worst_g} rad/s {worst_a} g; accel error bins {hist_a:?}"
            );
            report.push((name, pairs, taken, big, worst_g, worst_a));
        }
        // The repository's recordings: at most one taken pair in 10⁴ beyond the target
        // sizes, none beyond 0.05 rad/s / 0.035 g. A leg swinging fast (6 rad/s, ±1.5 g at
        // 1.8 Hz: linear interpolation misses by up to 0.012 g): at most 1 in 30, none
        // beyond 0.15 rad/s / 0.15 g. In impacts the signal's own departures hide changes of
        // their size: reported, not bounded (docs/sensor-timing.md §6).
        for (&(name, pairs, taken, big, worst_g, worst_a), (per, g, a)) in
            report.iter().zip([(10_000, 0.05, 0.035), (30, 0.15, 0.15)])
        {
            assert!(pairs > 100_000 && taken > 0, "{name}");
            assert!(
                big * per <= pairs,
                "{name}: {big} of {pairs} beyond the targets"
            );
            assert!(
                worst_g <= g && worst_a <= a,
                "{name}: {worst_g} rad/s {worst_a} g"
            );
        }
    }

    #[test]
    fn copies_mode_loses_no_genuine_frame() {
        let mut frames = 0;
        for (name, s) in repository_recordings() {
            let (refused, counts) = run_looking_for(&s, Explain::CopiedBit7);
            assert!(refused.is_empty(), "{name}: refused {refused:?}");
            assert_eq!(counts.taken as usize, s.len(), "{name}");
            frames += s.len();
        }
        let mut bad = Vec::new();
        for seed in 1..=40u64 {
            for steps in [(9.0, 13.0), (5.0, 5.0), (4.0, 6.0)] {
                let s = impacts(seed * 7919, 3000, steps, true);
                let (refused, _) = run_looking_for(&s, Explain::CopiedBit7);
                if !refused.is_empty() {
                    bad.push((seed, steps, refused));
                }
                frames += s.len();
            }
        }
        eprintln!("copies mode: {frames} frames of recordings and impacts, refused: {bad:?}");
        assert!(bad.is_empty(), "genuine frames refused: {bad:?}");
    }

    /// The 3-slot payload the driver streams: 0x25 (gyro, accelerometer, compass), then
    /// 0x26 (gyro) and 0x27 (accelerometer) again, big-endian f32.
    fn copies_payload(v: &[f32; VALUES], mag: [f32; 3]) -> [u8; 60] {
        let mut b = [0u8; 60];
        let all = v.iter().chain(&mag).chain(v.iter());
        for (k, x) in all.enumerate() {
            b[4 * k..4 * k + 4].copy_from_slice(&x.to_be_bytes());
        }
        b
    }

    /// Every pair of flipped bits that leaves the 8-bit checksum of a 3-slot frame
    /// unchanged, in sampled frames of the repository's recordings, a leg swinging fast and
    /// the same with impacts: which pass the copies (`stream.rs`: 0x25's gyro and
    /// accelerometer bit-identical to 0x26/0x27's) and the range check, what the neighbour
    /// test ([`Explain::CopiedBit7`]) refuses of them, and what is taken beyond the targets.
    #[test]
    fn copies_refuse_every_pair_but_the_same_bit_7_in_both() {
        let mut total_beyond = 0u64;
        for (name, streams) in [
            (
                "recordings",
                repository_recordings()
                    .into_iter()
                    .map(|x| x.1)
                    .collect::<Vec<_>>(),
            ),
            (
                "walking",
                (1..=4u64)
                    .map(|s| impacts(s * 31, 3000, (9.0, 13.0), false))
                    .collect(),
            ),
            (
                "impacts",
                (1..=4u64)
                    .map(|s| impacts(s * 31, 3000, (9.0, 13.0), true))
                    .collect(),
            ),
        ] {
            // Pairs that pass the checksum; of them passing the copies; of those in the
            // compass only (gyro and accelerometer intact); taken by the neighbour test
            // after the range check; taken beyond the targets (without and with the
            // neighbour test).
            let (mut pairs, mut through, mut mag_only, mut checked) = (0u64, 0u64, 0u64, 0u64);
            let (mut taken, mut beyond_without, mut beyond) = (0u64, 0u64, 0u64);
            let mut sampled = 0u64;
            let (mut worst_g, mut worst_a) = (0f32, 0f32);
            for s in &streams {
                let mut c = JumpCheck::<usize>::looking_for(Explain::CopiedBit7);
                for k in 0..s.len().saturating_sub(1) {
                    if k > 20 && k % 37 == 0 {
                        sampled += 1;
                        let mag = [0.21, -0.03, -0.44];
                        let bytes = copies_payload(&s[k].1, mag);
                        for i in 0..480 {
                            for j in i + 1..480 {
                                let (bi, bj) = ((i / 8, i % 8), (j / 8, j % 8));
                                if bi.1 != bj.1 {
                                    continue;
                                }
                                let mut x = bytes;
                                x[bi.0] ^= 1 << bi.1;
                                x[bj.0] ^= 1 << bj.1;
                                if crate::codec::checksum(&x) != crate::codec::checksum(&bytes) {
                                    continue;
                                }
                                pairs += 1;
                                if x[..24] != x[36..] {
                                    continue; // the copies differ: refused
                                }
                                through += 1;
                                if x[36..] == bytes[36..] {
                                    mag_only += 1;
                                    continue;
                                }
                                let v: [f32; 6] = std::array::from_fn(|q| {
                                    f32::from_be_bytes(
                                        x[36 + 4 * q..40 + 4 * q].try_into().unwrap(),
                                    )
                                });
                                let in_range =
                                    v[..3].iter().all(|g| g.is_finite() && g.abs() <= 40.0)
                                        && v[3..].iter().all(|a| a.is_finite() && a.abs() <= 9.0);
                                let eg = (0..3)
                                    .map(|q| (v[q] - s[k].1[q]).abs())
                                    .fold(0f32, f32::max);
                                let ea = (3..6)
                                    .map(|q| (v[q] - s[k].1[q]).abs())
                                    .fold(0f32, f32::max);
                                let big = eg > 0.05 || ea > 0.02;
                                if !in_range {
                                    continue;
                                }
                                checked += 1;
                                if big {
                                    beyond_without += 1;
                                }
                                let mut cc = c.clone();
                                let mut got = false;
                                cc.push(v, s[k].0, 1, &mut |_| {});
                                cc.push(s[k + 1].1, s[k + 1].0, 2, &mut |i| got |= i == 1);
                                if got {
                                    taken += 1;
                                    worst_g = worst_g.max(eg);
                                    worst_a = worst_a.max(ea);
                                    if big {
                                        beyond += 1;
                                    }
                                }
                            }
                        }
                    }
                    c.push(s[k].1, s[k].0, k, &mut |_| {});
                }
            }
            eprintln!(
                "{name}: {sampled} frames, {pairs} checksum-passing pairs ({:.0} per frame), \
                 {through} pass the copies ({:.1} per frame; {mag_only} change only the \
                 compass), {checked} in range; taken by the neighbour test {taken}; beyond \
                 0.05 rad/s / 0.02 g: {beyond_without} without the neighbour test, {beyond} \
                 with it; largest taken error {worst_g} rad/s, {worst_a} g",
                pairs as f64 / sampled as f64,
                through as f64 / sampled as f64
            );
            // Only the same bit 7 of the same byte in both copies passes them (24 places
            // per frame) and, without a copy, two flips inside the compass.
            assert!(pairs > 100_000, "{name}: {pairs}");
            assert!(
                through - mag_only <= 24 * sampled,
                "{name}: {through} passed the copies"
            );
            // Without a neighbour test a third of them would be taken beyond the targets
            // (sign and exponent flips); with it, none on the recordings, and in fast
            // motion only small values' flips (within the line's own misses) and never
            // more than 0.15; in impacts: reported (docs/sensor-timing.md §6).
            assert!(
                beyond_without * 5 > checked,
                "{name}: {beyond_without} of {checked}"
            );
            match name {
                "recordings" => assert_eq!(beyond, 0, "{name}: taken beyond the targets"),
                "walking" => assert!(
                    beyond * 100 <= checked && worst_g <= 0.15 && worst_a <= 0.15,
                    "{name}: {beyond} of {checked}; {worst_g} rad/s {worst_a} g"
                ),
                _ => {}
            }
            total_beyond += beyond;
        }
        eprintln!("taken beyond the targets in all: {total_beyond}");
    }
}
