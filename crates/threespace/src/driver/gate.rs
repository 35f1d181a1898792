//! Timestamp validation without a grid: a frame's header timestamp is accepted when it moves
//! forward and agrees with the frame's arrival under the sensor's clock estimate.
//!
//! # Why
//!
//! A 2.x sensor stamps each frame with the time its filter loop took the sample (u32 µs,
//! protocol doc §6). The stamps are not on the streaming grid: they jitter by the filter
//! loop period, and over the 2.4 GHz link a sensor delivers what its loop produced (the
//! paper measured 90 ± 10 Hz, intervals 9–13 ms) rather than the interval asked with 0x52.
//! The 2.x checksum covers only the payload, so a corrupted header timestamp decodes as a
//! valid frame; it must not be taken as real time. See `docs/sensor-timing.md`.
//!
//! # Rules (per sensor)
//!
//! Let `r = arrival − map(timestamp)` be the frame's *residual*: its arrival (host seconds)
//! minus the arrival the sensor's [`ClockEstimator`] predicts for a frame that travelled
//! with the link's minimum delay. Real frames have `r ≥ 0` (never before they were
//! sampled), spread by the delivery jitter (USB polling, radio bursts: a frame held in a
//! burst arrives up to the burst span late, the host's scheduling).
//!
//! 1. **Forward**: the timestamp must advance (u32, modulo 2³²) from the last accepted
//!    one by less than 2³¹ µs ([`TsReject::Backward`] otherwise).
//! 2. **In order within a read**: frames read together were sent in order; a frame whose
//!    step from the last accepted one is not ordinary (outside 0.5–1.5 typical steps) and
//!    whose timestamp is not below that of the next frame of the same sensor in the same
//!    read (while the next one is forward of the last accepted) is out of order
//!    ([`TsReject::Order`]). This catches a timestamp corrupted upwards inside a burst,
//!    without waiting for any later read; when the step is ordinary, the next frame is
//!    the suspect (it is then refused as backward).
//! 3. **Not ahead of its arrival**: `r ≥ −margin` ([`TsReject::Ahead`]); `margin` is
//!    [`GateConfig::margin_us`] (default 1 ms), plus half the jitter bound during the first
//!    second after anchoring (the clock estimate has not seen the link's minimum delay
//!    yet).
//! 4. **Not further behind than the link's jitter**: `r ≤ bound` ([`TsReject::Behind`]),
//!    where `bound` = 1.25 × the 99th percentile of the last 256 accepted residuals +
//!    `margin`, at least 3 ms (100 ms until 32 residuals were seen). A later frame is still
//!    accepted when its step from the last accepted one is ordinary (between 0.5 and 1.5
//!    typical steps), or, after a gap (frames missing), when the step to the next frame
//!    of the same sensor in the same read is: a host stall delays every frame behind it,
//!    each one step after the other, whereas a timestamp lowered by corruption shortens
//!    its own step and lengthens the next one. The last frame of a read after a gap is
//!    held instead: it is emitted (before it) when the next accepted frame is one
//!    ordinary step after it, and refused otherwise.
//!
//! Accepted frames feed the clock estimate; rejected ones do not.
//!
//! 5. **Confirmed when nothing in its read vouches for it**: after a gap (or a step
//!    shorter than half the typical one), the last frame of a read is held until the next
//!    frame, which confirms it when it is forward of it by at least half a typical step
//!    (after a short step: forward, and at most 1.5 times as long); otherwise it is refused
//!    ([`TsReject::Unconfirmed`]). A timestamp raised by corruption by less than the
//!    frame's delivery delay passes rules 1–4 but puts the next frame behind it or too
//!    close to it. Inside a chain of refused frames, a step shorter than half the typical
//!    one breaks the chain.
//!
//! The typical step is the lower median of the last 16 accepted steps (the smallest of
//! the first four): losses only lengthen steps.
//!
//! **Anchoring.** Before the first accepted frame there is no clock estimate: three
//! frames whose timestamps move forward and whose offsets (arrival − timestamp) agree
//! within 150 ms anchor it (and are all accepted). **Clock reset**: four consecutive
//! rejected frames that agree with each other the same way (steps forward, offsets within
//! the jitter bound) while disagreeing with the estimate mean the sensor's clock jumped
//! (power cycle, 0x5F, a firmware restart): the estimate restarts from them
//! ([`GateCounts::clock_resets`]) and they are accepted. Four consecutive frames rejected
//! only for being behind (a long host stall after a loss) are accepted on the current
//! estimate instead, without a reset.
//!
//! **What it cannot catch.** A corrupted timestamp whose error is smaller than the
//! disagreement the link itself produces: lowered by less than the step to the previous
//! frame, or raised by less than the frame's own delivery delay (the last frame of a read
//! has the smallest). Such a sample keeps its place in the order and its error is below
//! one sample interval.
//!
//! No allocation: fixed rings, no heap.

use crate::clock::{ClockConfig, ClockEstimator};

/// Offsets of the anchoring frames must agree within this, µs.
const ANCHOR_SPREAD_US: f64 = 150_000.0;
/// Frames that anchor the estimate at the start of a session.
const ANCHOR_N: usize = 3;
/// Consecutive consistent rejected frames that re-anchor (clock reset).
const REANCHOR_N: usize = 4;
/// Residuals kept for the jitter bound.
const RESID_N: usize = 256;
/// The bound is refreshed every this many residuals.
const RESID_REFRESH: u32 = 32;
/// Steps kept for the typical step (median).
const STEP_N: usize = 16;
/// Jitter bound before enough residuals were seen, µs.
const BOUND_INIT_US: f64 = 100_000.0;
/// Smallest jitter bound, µs.
const BOUND_FLOOR_US: f64 = 3_000.0;
/// After (re-)anchoring, seconds during which frames may be ahead of the estimate by
/// half the bound.
const SETTLE_S: f64 = 1.0;

/// Why a frame's timestamp was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TsReject {
    /// Not forward of the last accepted timestamp.
    Backward,
    /// Not below the next frame's timestamp in the same read.
    Order,
    /// Ahead of its arrival under the clock estimate (it would have arrived before it was
    /// sampled).
    Ahead,
    /// Behind its arrival by more than the link's jitter bound, after a gap.
    Behind,
    /// Before anchoring: did not agree with its neighbours; or held after a gap as the
    /// last frame of its read and not confirmed by the next frame.
    Unconfirmed,
}

/// Tuning of [`TimestampGate`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GateConfig {
    /// Margin of the arrival agreement, µs (default 1000): how far ahead of the estimate a
    /// frame may be, and what is added to the jitter bound.
    pub margin_us: f64,
    /// The streaming interval asked of the sensor, µs (0 = unknown): only the first guess of
    /// the typical step, until three steps were measured.
    pub nominal_step_us: f64,
    /// The clock estimator's tuning.
    pub clock: ClockConfig,
}

impl Default for GateConfig {
    fn default() -> Self {
        GateConfig {
            margin_us: 1000.0,
            nominal_step_us: 0.0,
            clock: ClockConfig::default(),
        }
    }
}

/// Cumulative counts of a gate (since it was created; [`TimestampGate::reset`] keeps them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GateCounts {
    /// Frames accepted.
    pub accepted: u64,
    /// Accepted although behind the bound (no gap before them).
    pub late_accepted: u64,
    /// Refused: [`TsReject::Backward`].
    pub backward: u64,
    /// Refused: [`TsReject::Order`].
    pub order: u64,
    /// Refused: [`TsReject::Ahead`].
    pub ahead: u64,
    /// Refused: [`TsReject::Behind`].
    pub behind: u64,
    /// Refused: [`TsReject::Unconfirmed`].
    pub unconfirmed: u64,
    /// Gaps: steps longer than 1.5 typical steps between accepted frames.
    pub gaps: u64,
    /// Frames inferred missing inside those gaps (step / typical step − 1, rounded).
    pub lost: u64,
    /// Re-anchors on a clock that jumped.
    pub clock_resets: u64,
    /// Chains of late frames accepted on the current estimate: four in a row, or held
    /// ones vouched for by the next read.
    pub late_chains: u64,
}

impl GateCounts {
    /// All refused frames.
    pub fn rejected(&self) -> u64 {
        self.backward + self.order + self.ahead + self.behind + self.unconfirmed
    }
}

/// A frame the gate accepted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Accepted<T> {
    /// What the caller passed with the frame.
    pub item: T,
    /// Raw timestamp, µs.
    pub raw_us: u32,
    /// Unwrapped sensor time, µs (restarts at the raw value after a clock reset).
    pub sensor_us: u64,
    /// Mapped host time, seconds (non-decreasing).
    pub host_time_s: f64,
}

/// What became of one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GateOutcome {
    /// Accepted (emitted once).
    Accepted,
    /// Held: waiting for neighbours that confirm it (anchoring, or a possible clock
    /// reset); it is emitted later or counted as refused.
    Held,
    /// Held frames and this one were accepted (`frames` in all); `clock_reset` when the
    /// estimate restarted.
    Anchored {
        /// Frames emitted.
        frames: usize,
        /// True when this was a clock reset (not the session's first anchor).
        clock_reset: bool,
    },
    /// Refused now, for this reason (it may still be accepted if it starts a chain that
    /// re-anchors: it is held meanwhile and only counted as refused when the chain fails).
    Rejected(TsReject),
}

#[derive(Clone, Copy, Debug)]
struct Cand<T> {
    raw: u32,
    /// Unwrapped within the chain.
    us: u64,
    arrival_s: f64,
    reason: TsReject,
    item: T,
}

#[derive(Clone, Copy, Debug)]
struct Last {
    raw: u32,
    us: u64,
}

/// The per-sensor timestamp gate (module doc). `T` is carried with each frame (e.g. its
/// decoded values) and handed back when the frame is accepted.
#[derive(Clone, Debug)]
pub struct TimestampGate<T: Copy> {
    cfg: GateConfig,
    clock: ClockEstimator,
    last: Option<Last>,
    chain: [Option<Cand<T>>; REANCHOR_N],
    chain_len: usize,
    resid: [f64; RESID_N],
    resid_len: usize,
    resid_next: usize,
    resid_since: u32,
    bound_us: f64,
    steps: [f64; STEP_N],
    steps_len: usize,
    steps_next: usize,
    typical_step_us: f64,
    settle_until_s: f64,
    anchored_once: bool,
    counts: GateCounts,
}

impl<T: Copy> TimestampGate<T> {
    /// A gate with `cfg`.
    pub fn new(cfg: GateConfig) -> Self {
        TimestampGate {
            cfg,
            clock: ClockEstimator::new(cfg.clock),
            last: None,
            chain: [None; REANCHOR_N],
            chain_len: 0,
            resid: [0.0; RESID_N],
            resid_len: 0,
            resid_next: 0,
            resid_since: 0,
            bound_us: BOUND_INIT_US,
            steps: [0.0; STEP_N],
            steps_len: 0,
            steps_next: 0,
            typical_step_us: cfg.nominal_step_us.max(0.0),
            settle_until_s: f64::NEG_INFINITY,
            anchored_once: false,
            counts: GateCounts::default(),
        }
    }

    /// Counts so far.
    pub fn counts(&self) -> GateCounts {
        self.counts
    }

    /// The clock estimate.
    pub fn clock(&self) -> &ClockEstimator {
        &self.clock
    }

    /// Current jitter bound (how far behind its arrival a frame may be after a gap), µs.
    pub fn bound_us(&self) -> f64 {
        self.bound_us
    }

    /// Typical step between accepted timestamps (the lower median of the last 16; the
    /// smallest of the first four), µs; 0 before any.
    pub fn typical_step_us(&self) -> f64 {
        self.typical_step_us
    }

    /// True once anchored.
    pub fn anchored(&self) -> bool {
        self.last.is_some()
    }

    /// Starts a new session (after a reconnect): the estimate and the anchor are
    /// forgotten, held frames are counted as refused; counts and the learned jitter bound
    /// are kept.
    pub fn reset(&mut self) {
        self.discard_chain();
        self.clock.reset();
        self.last = None;
        self.steps_len = 0;
        self.steps_next = 0;
        self.typical_step_us = self.cfg.nominal_step_us.max(0.0);
        self.anchored_once = false;
        self.settle_until_s = f64::NEG_INFINITY;
    }

    fn discard_chain(&mut self) {
        for c in self.chain.iter_mut().take(self.chain_len) {
            if let Some(c) = c.take() {
                match c.reason {
                    TsReject::Backward => self.counts.backward += 1,
                    TsReject::Order => self.counts.order += 1,
                    TsReject::Ahead => self.counts.ahead += 1,
                    TsReject::Behind => self.counts.behind += 1,
                    TsReject::Unconfirmed => self.counts.unconfirmed += 1,
                }
            }
        }
        self.chain_len = 0;
    }

    /// Judges the frame stamped `raw_us` (µs) that arrived at `arrival_s` (host seconds,
    /// the clock estimate's time base). `next_raw_us` is the timestamp of the next frame of
    /// the same sensor in the same read, if any. Accepted frames (held ones first, in
    /// order) go to `out`.
    pub fn check(
        &mut self,
        raw_us: u32,
        arrival_s: f64,
        next_raw_us: Option<u32>,
        item: T,
        out: &mut dyn FnMut(Accepted<T>),
    ) -> GateOutcome {
        if self.last.is_none() {
            return self.chain_push(raw_us, arrival_s, TsReject::Unconfirmed, item, out);
        }
        // A frame held for confirmation (rule 5) is decided by the next frame of its
        // sensor, whatever that frame's own verdict (it may be late: a stall).
        if self.chain_len > 0
            && self.chain[..self.chain_len]
                .iter()
                .all(|c| c.is_some_and(|c| c.reason == TsReject::Unconfirmed))
        {
            self.resolve_chain(raw_us, out);
        }
        let last = self.last.expect("anchored");
        let d = raw_us.wrapping_sub(last.raw);
        let typ = self.typical_step_us;
        let ordinary = self.ordinary_step(d);
        let verdict = if d == 0 || d >= 1 << 31 {
            Err(TsReject::Backward)
        } else if !ordinary
            && next_raw_us.is_some_and(|n| {
                let from_last = n.wrapping_sub(last.raw);
                let from_this = n.wrapping_sub(raw_us);
                from_last != 0 && from_last < 1 << 31 && (from_this == 0 || from_this >= 1 << 31)
            })
        {
            Err(TsReject::Order)
        } else {
            let us = last.us + u64::from(d);
            let mapped = self.clock.map(us).unwrap_or(arrival_s);
            let r_us = (arrival_s - mapped) * 1e6;
            let ahead_tol = self.cfg.margin_us
                + if arrival_s < self.settle_until_s {
                    0.5 * self.bound_us
                } else {
                    0.0
                };
            // A late frame is only believed when a step vouches for it: its own step, or
            // the step to the next frame of the same read (a host stall after frames were
            // lost delivers the frames behind it together, each one step before the next).
            // A timestamp lowered by corruption shortens its own step and lengthens the
            // next one, so neither is ordinary once the error exceeds half a step.
            let after_gap = typ > 0.0 && f64::from(d) > 1.5 * typ + 2.0 * self.cfg.margin_us;
            let ordinary_to_next = after_gap
                && next_raw_us.is_some_and(|n| self.ordinary_step(n.wrapping_sub(raw_us)));
            if r_us < -ahead_tol {
                Err(TsReject::Ahead)
            } else if r_us > self.bound_us && !ordinary && !ordinary_to_next {
                Err(TsReject::Behind)
            } else {
                Ok((us, r_us))
            }
        };
        match verdict {
            Ok((us, r_us)) => {
                // Late frames held since an earlier read (each the last of its read after
                // a gap) whose steps to the next, up to this accepted frame, are ordinary:
                // the same evidence as a next frame in the same read.
                self.resolve_chain(raw_us, out);
                let last = self.last.expect("anchored");
                let d = raw_us.wrapping_sub(last.raw);
                debug_assert_eq!(last.us + u64::from(d), us);
                if next_raw_us.is_none() && typ > 0.0 && !self.ordinary_step(d) {
                    // After a gap (or a short step), the last frame of a read has no
                    // neighbour to vouch for its order: a timestamp raised by corruption
                    // by less than the frame's delivery delay looks like this too. It
                    // waits for the next frame (the next read): forward of it, and not by
                    // a short step, confirms it; otherwise it is refused (Unconfirmed).
                    return match self.chain_push(
                        raw_us,
                        arrival_s,
                        TsReject::Unconfirmed,
                        item,
                        out,
                    ) {
                        GateOutcome::Rejected(_) => GateOutcome::Held,
                        o => o,
                    };
                }
                if r_us > self.bound_us {
                    self.counts.late_accepted += 1;
                }
                self.push_resid(r_us);
                self.accept(raw_us, us, f64::from(d), arrival_s, item, out);
                GateOutcome::Accepted
            }
            Err(reason) => self.chain_push(raw_us, arrival_s, reason, item, out),
        }
    }

    /// An ordinary step between two timestamps `d` µs apart: 0.5–1.5 typical steps (plus
    /// margins).
    fn ordinary_step(&self, d: u32) -> bool {
        let typ = self.typical_step_us;
        typ > 0.0
            && f64::from(d) >= 0.5 * typ
            && f64::from(d) <= 1.5 * typ + 2.0 * self.cfg.margin_us
    }

    /// True when the held frames, in order, are vouched for by their successors, the last
    /// by `raw_us` (an accepted frame):
    /// - a frame refused for being late (Behind) needs an ordinary step to the next, and
    ///   the first held one must have come after a gap (a timestamp lowered by corruption
    ///   shortens its own step instead);
    /// - a frame held for confirmation (Unconfirmed) after a gap needs the next to be
    ///   forward of it by at least half a typical step (a timestamp raised by more than
    ///   that puts the next one behind it, or too close); after a short step it needs the
    ///   next step to be forward and at most 1.5 times as long (a faster sensor keeps its
    ///   short steps; a timestamp lowered by e turns s into s − e, then s + e).
    fn chain_vouched_by(&self, raw_us: u32) -> bool {
        let typ = self.typical_step_us;
        let Some(last) = self.last else {
            return false;
        };
        if self.chain_len == 0 || typ <= 0.0 {
            return false;
        }
        let long = |d: u32| d < 1 << 31 && f64::from(d) > 1.5 * typ + 2.0 * self.cfg.margin_us;
        let held = &self.chain[..self.chain_len];
        let mut prev = last.raw;
        for (i, c) in held.iter().enumerate() {
            let Some(c) = c else {
                return false;
            };
            let next = match held.get(i + 1) {
                Some(Some(n)) => n.raw,
                Some(None) => return false,
                None => raw_us,
            };
            let own = c.raw.wrapping_sub(prev);
            let to_next = next.wrapping_sub(c.raw);
            let ok = match c.reason {
                TsReject::Behind => (i > 0 || long(own)) && self.ordinary_step(to_next),
                TsReject::Unconfirmed if long(own) => {
                    to_next < 1 << 31 && f64::from(to_next) >= 0.5 * typ
                }
                // A short step, then one as short (or up to 1.5 times longer): the sensor
                // sends faster; a timestamp lowered by e makes it s − e, then s + e.
                TsReject::Unconfirmed => {
                    to_next != 0
                        && to_next < 1 << 31
                        && f64::from(to_next) <= 1.5 * f64::from(own) + 2.0 * self.cfg.margin_us
                }
                _ => false,
            };
            if !ok {
                return false;
            }
            prev = c.raw;
        }
        true
    }

    /// Held frames vouched for by the frame stamped `raw_us` are emitted, otherwise they
    /// are counted as refused.
    fn resolve_chain(&mut self, raw_us: u32, out: &mut dyn FnMut(Accepted<T>)) {
        if self.chain_vouched_by(raw_us) {
            self.emit_chain(out);
        } else {
            self.discard_chain();
        }
    }

    /// Emits every held frame, in order, on the current estimate.
    fn emit_chain(&mut self, out: &mut dyn FnMut(Accepted<T>)) {
        let chain = self.chain;
        let n = self.chain_len;
        self.chain = [None; REANCHOR_N];
        self.chain_len = 0;
        if chain[..n]
            .iter()
            .flatten()
            .any(|c| c.reason == TsReject::Behind)
        {
            self.counts.late_chains += 1;
        }
        for c in chain[..n].iter().flatten() {
            let last = self.last.expect("anchored");
            let dc = c.raw.wrapping_sub(last.raw);
            let cus = last.us + u64::from(dc);
            if c.reason == TsReject::Behind {
                self.counts.late_accepted += 1;
            }
            self.accept(c.raw, cus, f64::from(dc), c.arrival_s, c.item, out);
        }
    }

    fn accept(
        &mut self,
        raw: u32,
        us: u64,
        step_us: f64,
        arrival_s: f64,
        item: T,
        out: &mut dyn FnMut(Accepted<T>),
    ) {
        if step_us > 0.0 {
            if self.typical_step_us > 0.0 && step_us > 1.5 * self.typical_step_us {
                self.counts.gaps += 1;
                let missing = (step_us / self.typical_step_us).round() - 1.0;
                self.counts.lost += missing.max(1.0) as u64;
            }
            // Every step (gaps too): the median follows an interval that really changed
            // within 9 steps and ignores sporadic gaps.
            self.push_step(step_us);
        }
        let host_time_s = self.clock.observe(us, arrival_s);
        self.last = Some(Last { raw, us });
        self.counts.accepted += 1;
        out(Accepted {
            item,
            raw_us: raw,
            sensor_us: us,
            host_time_s,
        });
    }

    /// Adds a refused frame to the chain of candidates; anchors or re-anchors when the
    /// chain is long enough.
    fn chain_push(
        &mut self,
        raw: u32,
        arrival_s: f64,
        reason: TsReject,
        item: T,
        out: &mut dyn FnMut(Accepted<T>),
    ) -> GateOutcome {
        let anchored = self.last.is_some();
        let spread_us = if anchored {
            self.bound_us + self.cfg.margin_us
        } else {
            ANCHOR_SPREAD_US
        };
        let mut us = u64::from(raw);
        if self.chain_len > 0 {
            let first = self.chain[0].expect("chain head");
            let prev = self.chain[self.chain_len - 1].expect("chain tail");
            let d = raw.wrapping_sub(prev.raw);
            let forward = d != 0 && d < 1 << 31;
            us = prev.us + u64::from(d);
            let offset = |a: f64, u: u64| a * 1e6 - u as f64;
            // While anchored, a step shorter than half the typical one inside a chain is
            // a corrupted timestamp (raised, or the next one lowered), not a stall.
            let short =
                anchored && self.typical_step_us > 0.0 && f64::from(d) < 0.5 * self.typical_step_us;
            let consistent = forward
                && !short
                && f64::from(d) <= (arrival_s - prev.arrival_s) * 1e6 * 1.01 + spread_us
                && (offset(arrival_s, us) - offset(first.arrival_s, first.us)).abs() <= spread_us;
            if !consistent {
                self.discard_chain();
                us = u64::from(raw);
            }
        }
        self.chain[self.chain_len] = Some(Cand {
            raw,
            us,
            arrival_s,
            reason,
            item,
        });
        self.chain_len += 1;
        let need = if anchored { REANCHOR_N } else { ANCHOR_N };
        if self.chain_len < need {
            return if anchored {
                GateOutcome::Rejected(reason)
            } else {
                GateOutcome::Held
            };
        }
        let n = self.chain_len;
        // Late frames, or frames held for confirmation followed by late ones (a host stall
        // after a gap), each forward of the one before (the chain is consistent).
        let all_behind = anchored
            && self.chain[..n].iter().all(|c| {
                c.is_some_and(|c| matches!(c.reason, TsReject::Behind | TsReject::Unconfirmed))
            });
        let chain = self.chain;
        self.chain = [None; REANCHOR_N];
        self.chain_len = 0;
        if all_behind {
            // A long stall after a loss: genuine late frames, accepted on the estimate.
            self.counts.late_chains += 1;
            for c in chain[..n].iter().flatten() {
                let last = self.last.expect("anchored");
                let d = c.raw.wrapping_sub(last.raw);
                let us = last.us + u64::from(d);
                self.counts.late_accepted += 1;
                self.accept(c.raw, us, f64::from(d), c.arrival_s, c.item, out);
            }
            return GateOutcome::Anchored {
                frames: n,
                clock_reset: false,
            };
        }
        let clock_reset = self.anchored_once;
        if clock_reset {
            self.counts.clock_resets += 1;
            self.clock.reset();
            self.steps_len = 0;
            self.steps_next = 0;
            self.typical_step_us = self.cfg.nominal_step_us.max(0.0);
        }
        self.anchored_once = true;
        self.settle_until_s = arrival_s + SETTLE_S;
        self.last = None;
        let base = chain[0].expect("chain head").us;
        let mut prev: Option<u64> = None;
        for c in chain[..n].iter().flatten() {
            // Sensor time restarts at the first frame's raw value.
            let us = u64::from(chain[0].expect("head").raw) + (c.us - base);
            let step = prev.map_or(0.0, |p| (us - p) as f64);
            prev = Some(us);
            self.accept(c.raw, us, step, c.arrival_s, c.item, out);
        }
        GateOutcome::Anchored {
            frames: n,
            clock_reset,
        }
    }

    fn push_resid(&mut self, r_us: f64) {
        self.resid[self.resid_next] = r_us;
        self.resid_next = (self.resid_next + 1) % RESID_N;
        self.resid_len = (self.resid_len + 1).min(RESID_N);
        self.resid_since += 1;
        if self.resid_since >= RESID_REFRESH && self.resid_len >= RESID_REFRESH as usize {
            self.resid_since = 0;
            let mut tmp = [0.0f64; RESID_N];
            let s = &mut tmp[..self.resid_len];
            s.copy_from_slice(&self.resid[..self.resid_len]);
            let k = ((s.len() - 1) as f64 * 0.99).round() as usize;
            let (_, q, _) = s.select_nth_unstable_by(k, f64::total_cmp);
            self.bound_us = (1.25 * q.max(0.0) + self.cfg.margin_us).max(BOUND_FLOOR_US);
        }
    }

    fn push_step(&mut self, step_us: f64) {
        self.steps[self.steps_next] = step_us;
        self.steps_next = (self.steps_next + 1) % STEP_N;
        self.steps_len = (self.steps_len + 1).min(STEP_N);
        if self.steps_len < 3 && self.cfg.nominal_step_us > 0.0 {
            self.typical_step_us = self.cfg.nominal_step_us;
            return;
        }
        let mut tmp = [0.0f64; STEP_N];
        let s = &mut tmp[..self.steps_len];
        s.copy_from_slice(&self.steps[..self.steps_len]);
        // Losses only lengthen steps: the smallest of the first four steps, then the lower
        // median. (The upper median of four steps, two of them across a lost frame, was a
        // double step, and the next single loss then went uncounted.)
        let k = if s.len() <= 4 { 0 } else { (s.len() - 1) / 2 };
        let (_, m, _) = s.select_nth_unstable_by(k, f64::total_cmp);
        self.typical_step_us = *m;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A gate that has seen 400 frames every 10 ms, each arriving 0.5–1.5 ms after it was
    /// stamped; returns it with the last timestamp.
    fn warmed() -> (TimestampGate<u32>, u32) {
        let mut g = TimestampGate::new(GateConfig::default());
        let mut ts = 1_000_000u32;
        for k in 0..400u32 {
            let arrival = f64::from(ts) * 1e-6 + 0.0005 + f64::from(k % 7) * 0.00015;
            g.check(ts, arrival, None, k, &mut |_| {});
            ts += 10_000;
        }
        assert_eq!(g.counts().rejected(), 0);
        (g, ts - 10_000)
    }

    /// Frames `stamps` all read at once at `arrival_s`; returns how many were accepted.
    fn read_together(g: &mut TimestampGate<u32>, stamps: &[u32], arrival_s: f64) -> usize {
        let mut n = 0;
        for (i, &ts) in stamps.iter().enumerate() {
            g.check(ts, arrival_s, stamps.get(i + 1).copied(), ts, &mut |_| {
                n += 1
            });
        }
        n
    }

    #[test]
    fn a_host_stall_after_a_lost_frame_keeps_every_frame() {
        let (mut g, last) = warmed();
        // One frame lost, then the host does not read for 300 ms: 30 frames in one read.
        let stamps: Vec<u32> = (2..32).map(|k| last + k * 10_000).collect();
        let arrival = f64::from(*stamps.last().unwrap()) * 1e-6 + 0.001;
        let n = read_together(&mut g, &stamps, arrival);
        assert_eq!(n, stamps.len(), "{:?}", g.counts());
        assert_eq!(g.counts().lost, 1);
    }

    /// The last frame of a read after a loss, late (the host stalled), is vouched for by
    /// the next read: it is emitted, in order, before that read's first frame.
    #[test]
    fn a_late_last_frame_after_a_loss_is_vouched_for_by_the_next_read() {
        let (mut g, last) = warmed();
        let late = last + 20_000; // one frame lost before it
        let mut got = Vec::new();
        // Read alone 40 ms after it was stamped (far beyond the ~2.6 ms bound).
        let out = g.check(late, f64::from(late) * 1e-6 + 0.040, None, late, &mut |a| {
            got.push(a.raw_us)
        });
        assert_eq!(out, GateOutcome::Rejected(TsReject::Behind));
        assert!(got.is_empty());
        let next = late + 10_000;
        g.check(next, f64::from(next) * 1e-6 + 0.001, None, next, &mut |a| {
            got.push(a.raw_us)
        });
        assert_eq!(got, vec![late, next], "{:?}", g.counts());
        assert_eq!(g.counts().rejected(), 0);
        assert_eq!((g.counts().gaps, g.counts().lost), (1, 1));
    }

    /// Reads of one frame each, `delay_s` after each was stamped; returns what was accepted.
    fn one_per_read(g: &mut TimestampGate<u32>, frames: &[(u32, u32)], delay_s: f64) -> Vec<u32> {
        let mut got = Vec::new();
        for &(stamp, real) in frames {
            g.check(
                stamp,
                f64::from(real) * 1e-6 + delay_s,
                None,
                stamp,
                &mut |a| got.push(a.raw_us),
            );
        }
        got
    }

    /// After a lost frame, a frame whose timestamp was raised by corruption (bits 12–13:
    /// 4–12 ms) and that arrives last in its read, 15 ms late (a host stall: its raised
    /// stamp is still not ahead of its arrival): held, then refused when the next frame
    /// (the next read) lands behind it or less than half a step after it. Every genuine
    /// frame is kept.
    #[test]
    fn a_raised_timestamp_after_a_loss_is_refused_by_the_next_read() {
        for raise in [6_000u32, 8_192, 12_288] {
            let (mut g, last) = warmed();
            let real = last + 20_000; // one frame lost before it
            let frames = [
                (real + raise, real),
                (real + 10_000, real + 10_000),
                (real + 20_000, real + 20_000),
            ];
            // Only the raised frame's read is late.
            let mut got = one_per_read(&mut g, &frames[..1], 0.015);
            got.extend(one_per_read(&mut g, &frames[1..], 0.001));
            let want = vec![real + 10_000, real + 20_000];
            assert_eq!(got, want, "+{raise}: {:?}", g.counts());
            assert_eq!(g.counts().rejected(), 1, "+{raise}");
            // The stall goes on: every read 15 ms late, until four late frames in a row
            // are taken as a stall; the raised one is still refused.
            let (mut g, last) = warmed();
            let real = last + 20_000;
            let mut frames = vec![(real + raise, real)];
            frames.extend((1..=5).map(|k| (real + k * 10_000, real + k * 10_000)));
            let got = one_per_read(&mut g, &frames, 0.015);
            let want: Vec<u32> = (1..=5).map(|k| real + k * 10_000).collect();
            assert_eq!(got, want, "+{raise}, stall: {:?}", g.counts());
            assert_eq!(g.counts().rejected(), 1, "+{raise}, stall");
            assert_eq!(g.counts().clock_resets, 0);
        }
    }

    /// Genuine frames, each last in its read, each after a loss: all kept, in order (each
    /// waits for the next read).
    #[test]
    fn frames_between_losses_are_all_kept() {
        let (mut g, last) = warmed();
        let stamps: Vec<u32> = [2u32, 4, 6, 7, 9, 10]
            .iter()
            .map(|k| last + k * 10_000)
            .collect();
        let frames: Vec<(u32, u32)> = stamps.iter().map(|&t| (t, t)).collect();
        let got = one_per_read(&mut g, &frames, 0.001);
        // Each one after a loss waited for the next read; the last, one ordinary step
        // after the one before, did not need to.
        assert_eq!(got, stamps, "{:?}", g.counts());
        assert_eq!(g.counts().rejected(), 0);
        assert_eq!(g.counts().lost, 4);
    }

    /// A frame after a loss, last of its read, then a host stall: the next frame arrives
    /// late. The held frame is confirmed by it all the same, and the late frame, one
    /// ordinary step after it, is accepted (loop run 5 on 5ab3a4d lost the held frame:
    /// the late frame was refused as behind and its offset disagreed with the held one).
    #[test]
    fn a_held_frame_is_confirmed_by_a_late_next_frame() {
        let (mut g, last) = warmed();
        let a = last + 20_000; // one lost before it
        let mut got = Vec::new();
        let mut feed = |g: &mut TimestampGate<u32>, ts: u32, delay_s: f64, next: Option<u32>| {
            g.check(ts, f64::from(ts) * 1e-6 + delay_s, next, ts, &mut |x| {
                got.push(x.raw_us)
            });
        };
        feed(&mut g, a, 0.001, None);
        // The stall: the next frame is read alone, 30 ms late; then normal again.
        feed(&mut g, a + 10_000, 0.030, None);
        feed(&mut g, a + 20_000, 0.001, None);
        let want: Vec<u32> = (0..3).map(|k| a + k * 10_000).collect();
        assert_eq!(got, want, "{:?}", g.counts());
        assert_eq!(g.counts().rejected(), 0);
    }

    /// The documented limit: a frame between two losses, delivered later than the jitter
    /// bound (a host stall), has no ordinary step on either side to vouch for it; a
    /// timestamp lowered by corruption looks the same. It is refused and counted, and the
    /// two gaps become one (CI on cc67936 lost one genuine frame in 501 this way,
    /// `driver_stream::lost_wireless_frames_are_counted_exactly`).
    #[test]
    fn a_late_frame_between_two_losses_is_refused_and_counted() {
        let (mut g, last) = warmed();
        let before = g.counts();
        let a = last + 20_000; // one lost before it
        let b = a + 20_000; // one lost after it
        let mut got = Vec::new();
        // A read alone, 30 ms late (well beyond the bound); B on time in the next read.
        g.check(a, f64::from(a) * 1e-6 + 0.030, None, a, &mut |x| {
            got.push(x.raw_us)
        });
        for ts in [b, b + 10_000] {
            g.check(ts, f64::from(ts) * 1e-6 + 0.001, None, ts, &mut |x| {
                got.push(x.raw_us)
            });
        }
        assert_eq!(got, vec![b, b + 10_000], "{:?}", g.counts());
        let c = g.counts();
        assert_eq!(c.behind - before.behind, 1, "{c:?}");
        assert_eq!(c.rejected() - before.rejected(), 1, "{c:?}");
        // One gap of three missing frames: the two lost and the refused one.
        assert_eq!(
            (c.gaps - before.gaps, c.lost - before.lost),
            (1, 3),
            "{c:?}"
        );
    }

    /// Two of the first four steps across a lost frame: the next single loss is still a
    /// gap (the upper median of those four steps was a double step).
    #[test]
    fn losses_among_the_first_steps_are_all_counted() {
        let mut g = TimestampGate::new(GateConfig {
            nominal_step_us: 10_000.0,
            ..GateConfig::default()
        });
        // Frame indices sent (10 ms apart); 2, 4 and 7 lost.
        let ks = [0u32, 1, 3, 5, 6, 8, 9, 10, 11, 12, 13];
        for &k in &ks {
            let ts = 1_000_000 + k * 10_000;
            g.check(ts, f64::from(ts) * 1e-6 + 0.001, None, k, &mut |_| {});
        }
        let c = g.counts();
        assert_eq!((c.gaps, c.lost, c.accepted), (3, 3, 11), "{c:?}");
    }

    /// A late frame after three lost ones with its timestamp lowered by 16 ms (bit 14
    /// flipped) is not vouched for: its step to the next read's frame is 2.6 typical steps.
    #[test]
    fn a_lowered_last_frame_is_not_vouched_for_by_the_next_read() {
        let (mut g, last) = warmed();
        let real = last + 40_000;
        let lowered = real - 16_384;
        let mut got = Vec::new();
        g.check(
            lowered,
            f64::from(real) * 1e-6 + 0.040,
            None,
            lowered,
            &mut |a| got.push(a.raw_us),
        );
        // The next two frames, a read each: the first comes after a gap from the last
        // accepted frame and waits for the second.
        for next in [real + 10_000, real + 20_000] {
            g.check(next, f64::from(next) * 1e-6 + 0.001, None, next, &mut |a| {
                got.push(a.raw_us)
            });
        }
        assert_eq!(got, vec![real + 10_000, real + 20_000], "{:?}", g.counts());
        assert_eq!(g.counts().behind, 1);
    }

    /// A timestamp lowered by more than half a step below where an ordinary step would
    /// put it is refused in a stall too; (frames lost before it, bit flipped 1 → 0). One
    /// lost frame and a flip of 8192 µs would land on an ordinary step (11.8 ms): that
    /// error is below the link's own ambiguity (module doc, "What it cannot catch").
    #[test]
    fn a_lowered_timestamp_is_refused_even_in_a_stall() {
        for (lost, flip) in [(0u32, 8192u32), (0, 16_384), (1, 16_384), (1, 32_768)] {
            let (mut g, last) = warmed();
            // The frames after the loss, read together after a 300 ms stall; the first
            // one's timestamp lowered by `flip` µs.
            let mut stamps: Vec<u32> = (1 + lost..31 + lost).map(|k| last + k * 10_000).collect();
            let arrival = f64::from(*stamps.last().unwrap()) * 1e-6 + 0.001;
            stamps[0] -= flip;
            let mut got = Vec::new();
            for (i, &ts) in stamps.iter().enumerate() {
                g.check(ts, arrival, stamps.get(i + 1).copied(), ts, &mut |a| {
                    got.push(a.raw_us)
                });
            }
            assert!(
                !got.contains(&stamps[0]),
                "{lost} lost, lowered by {flip} µs: accepted; {:?}",
                g.counts()
            );
            assert_eq!(
                got.len(),
                stamps.len() - 1,
                "{lost} lost, {flip}: {:?}",
                g.counts()
            );
        }
    }

    /// Arbitrary streams (deterministic pseudo-random): losses, host stalls, bursts,
    /// flipped timestamp bits, clock jumps and session resets. The gate never panics,
    /// every frame is emitted once or counted as refused (or is still held, at most
    /// four), sensor times strictly increase within a session and mapped host times
    /// never go back.
    #[test]
    fn any_stream_is_accounted_for_and_kept_in_order() {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut rnd = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for round in 0..40 {
            let mut g = TimestampGate::new(GateConfig {
                nominal_step_us: if round % 2 == 0 { 5000.0 } else { 0.0 },
                ..GateConfig::default()
            });
            let step = [5_000u32, 11_000, 2_500, 20_000][round % 4];
            let mut ts = rnd() as u32;
            let mut t_s = 1.0f64;
            let (mut fed, mut emitted) = (0u64, 0u64);
            let mut last_us: Option<u64> = None;
            let mut last_host = f64::NEG_INFINITY;
            let mut resets = 0u64;
            for _ in 0..3000 {
                // One read: 1–6 frames, some lost before it, delivered late by a stall.
                let n = 1 + (rnd() % 6) as usize;
                let mut stamps = Vec::with_capacity(n);
                for _ in 0..n {
                    let skip = if rnd() % 20 == 0 { 1 + rnd() % 4 } else { 0 } as u32;
                    ts = ts.wrapping_add(step * (1 + skip) + (rnd() % 600) as u32);
                    t_s += f64::from(step * (1 + skip)) * 1e-6;
                    let mut stamp = ts;
                    if rnd() % 50 == 0 {
                        stamp ^= 1 << (rnd() % 32);
                    }
                    stamps.push(stamp);
                }
                if rnd() % 500 == 0 {
                    ts = rnd() as u32; // the sensor's clock jumps
                }
                let stall = if rnd() % 30 == 0 {
                    (rnd() % 300) as f64 * 1e-3
                } else {
                    0.0
                };
                t_s += stall;
                let arrival = t_s + 0.0005 + (rnd() % 3000) as f64 * 1e-6;
                for i in 0..n {
                    fed += 1;
                    let mut out = Vec::new();
                    let o = g.check(
                        stamps[i],
                        arrival,
                        stamps.get(i + 1).copied(),
                        0u8,
                        &mut |a| out.push(a),
                    );
                    if let GateOutcome::Anchored {
                        clock_reset: true, ..
                    } = o
                    {
                        last_us = None; // sensor time restarts at a clock reset
                    }
                    for a in out {
                        emitted += 1;
                        assert!(
                            last_us.is_none_or(|l| a.sensor_us > l),
                            "round {round}: sensor time went back"
                        );
                        assert!(
                            a.host_time_s >= last_host,
                            "round {round}: host time went back"
                        );
                        last_us = Some(a.sensor_us);
                        last_host = a.host_time_s;
                    }
                }
                if rnd() % 1000 == 0 {
                    g.reset(); // a reconnect: a new session
                    last_us = None;
                    resets += 1;
                }
            }
            let c = g.counts();
            assert_eq!(c.accepted, emitted, "round {round}");
            let held = fed - emitted - c.rejected();
            assert!(held <= REANCHOR_N as u64, "round {round}: {fed} fed, {c:?}");
            assert!(
                emitted * 10 >= fed * 8,
                "round {round}: {emitted} of {fed}; {c:?}"
            );
            if round < 4 {
                eprintln!("round {round}: {fed} fed, {emitted} emitted, {resets} resets, {c:?}");
            }
        }
    }
}
