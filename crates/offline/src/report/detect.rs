//! Repetition detection on a single-leg-squat session (docs/report.md): peak prominence on
//! the smoothed knee-flexion signal, a minimum separation between peaks, and each
//! repetition's start and end where the knee comes back to its standing level.

/// The first angle (contract order) that sits at one of the estimator's joint limits
/// ([`imupose_model::filters::ANATOMICAL_LIMITS_DEG`], within 0.01°), if any.
fn at_joint_limit(a: &[f64; 7]) -> Option<usize> {
    a.iter()
        .zip(imupose_model::filters::ANATOMICAL_LIMITS_DEG)
        .position(|(v, (lo, hi))| (v - lo).abs() < 0.01 || (v - hi).abs() < 0.01)
}

/// Detection parameters. Angles in degrees, times in seconds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectParams {
    /// Centred moving-average window for the depth signal, s.
    pub smooth_s: f64,
    /// Smallest prominence a repetition's knee-flexion peak may have, degrees.
    pub min_prominence_deg: f64,
    /// Smallest prominence as a fraction of the session's depth (95th percentile minus the
    /// standing baseline); the larger of the two limits applies.
    pub rel_prominence: f64,
    /// Smallest time between two repetition peaks, s.
    pub min_separation_s: f64,
    /// Start/end level above the local standing valley, as a fraction of the rep's depth.
    pub standing_fraction: f64,
    /// Start/end level above the local standing valley, at least this many degrees.
    pub standing_margin_deg: f64,
    /// Missing stretches (NaN rows, time gaps, frozen values) up to this long are bridged
    /// by linear interpolation; longer ones split the session, s.
    pub max_gap_s: f64,
    /// Identical rows lasting at least this long while the knee is flexed count as stale
    /// (a frozen estimate), s.
    pub stale_s: f64,
    /// Shortest and longest plausible repetition, s.
    pub min_duration_s: f64,
    /// See `min_duration_s`.
    pub max_duration_s: f64,
    /// A repetition with more than this fraction of bridged samples is rejected.
    pub max_bridged_fraction: f64,
}

impl Default for DetectParams {
    fn default() -> Self {
        DetectParams {
            smooth_s: 0.2,
            min_prominence_deg: 10.0,
            rel_prominence: 0.35,
            min_separation_s: 1.0,
            standing_fraction: 0.05,
            standing_margin_deg: 2.0,
            max_gap_s: 0.5,
            stale_s: 0.25,
            min_duration_s: 0.8,
            max_duration_s: 30.0,
            max_bridged_fraction: 0.2,
        }
    }
}

/// The session on a uniform time grid.
#[derive(Clone, Debug)]
pub struct Grid {
    /// First grid time, s.
    pub t0: f64,
    /// Grid step, s.
    pub dt: f64,
    /// Seven angles per grid point, degrees; NaN where missing (also after bridging, for
    /// stretches longer than `max_gap_s`).
    pub angles: Vec<[f64; 7]>,
    /// True where the input had no usable value (NaN, time gap, stale) and the value was
    /// bridged or left NaN.
    pub missing: Vec<bool>,
}

impl Grid {
    /// Time of grid index `i`, s.
    pub fn time(&self, i: usize) -> f64 {
        self.t0 + self.dt * i as f64
    }
    /// Number of grid points.
    pub fn len(&self) -> usize {
        self.angles.len()
    }
    /// True when the grid has no points.
    pub fn is_empty(&self) -> bool {
        self.angles.is_empty()
    }
}

/// A detected repetition, as grid indices (inclusive) and times (s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RepWindow {
    /// Start index (knee back at its standing level before the peak).
    pub start: usize,
    /// Index of the knee-flexion peak of the depth signal.
    pub peak: usize,
    /// End index (standing level after the peak).
    pub end: usize,
    /// Start time, s (interpolated crossing of the standing level).
    pub start_s: f64,
    /// End time, s.
    pub end_s: f64,
    /// Prominence of the peak in the depth signal, degrees.
    pub prominence_deg: f64,
    /// False when the knee did not come back near standing between this rep and a
    /// neighbour (the boundary is then the lowest point between the two peaks).
    pub returned_to_standing: bool,
}

/// A peak that was not counted, with the reason.
#[derive(Clone, Debug, PartialEq)]
pub struct Rejected {
    /// Time of the peak, s.
    pub time_s: f64,
    /// Knee flexion of the depth signal at the peak, degrees.
    pub knee_deg: f64,
    /// Why it was not counted.
    pub reason: String,
}

/// What detection found.
#[derive(Clone, Debug)]
pub struct Detection {
    /// The grid the indices refer to.
    pub grid: Grid,
    /// Smoothed knee flexion (the depth signal), degrees, NaN where missing.
    pub depth: Vec<f64>,
    /// Standing baseline of the depth signal (10th percentile), degrees.
    pub baseline_deg: f64,
    /// Prominence threshold used, degrees.
    pub prominence_deg: f64,
    /// Counted repetitions, in time order.
    pub reps: Vec<RepWindow>,
    /// Peaks that were not counted (partial at the ends, gaps, implausible duration).
    pub rejected: Vec<Rejected>,
}

const KNEE: usize = 3;

/// Puts rows (time s, seven angles in degrees, NaN allowed) on a uniform grid at their
/// median step, bridges missing stretches up to `max_gap_s` and marks stale stretches.
/// Rows with a non-finite time are ignored; rows must be in time order (later rows at
/// the same grid point replace earlier ones). `None` for fewer than two rows, no
/// increasing step, or more than 10 million grid points.
pub fn to_grid(rows: &[(f64, [f64; 7])], p: &DetectParams) -> Option<Grid> {
    let rows: Vec<&(f64, [f64; 7])> = rows.iter().filter(|r| r.0.is_finite()).collect();
    if rows.len() < 2 {
        return None;
    }
    let mut steps: Vec<f64> = rows
        .windows(2)
        .map(|w| w[1].0 - w[0].0)
        .filter(|d| *d > 0.0)
        .collect();
    if steps.is_empty() {
        return None;
    }
    steps.sort_by(f64::total_cmp);
    let dt = steps[steps.len() / 2];
    let t0 = rows[0].0;
    let span = rows[rows.len() - 1].0 - t0;
    let n = (span / dt).round() as usize + 1;
    if n > 10_000_000 {
        return None;
    }
    let mut angles = vec![[f64::NAN; 7]; n];
    for r in &rows {
        let i = ((r.0 - t0) / dt).round();
        if i >= 0.0 && (i as usize) < n {
            angles[i as usize] = r.1;
        }
    }
    // A row is usable when all seven angles are finite.
    let mut missing: Vec<bool> = angles
        .iter()
        .map(|a| a.iter().any(|x| !x.is_finite()))
        .collect();
    // Stale: identical rows for stale_s or longer. Marked only where the knee is flexed
    // well above the session's low values (quiet standing can be exactly constant in
    // synthetic data); decided after the baseline below.
    let mut knee: Vec<f64> = angles.iter().map(|a| a[KNEE]).collect();
    let base = percentile(&knee, 0.10).unwrap_or(0.0);
    let stale_len = (p.stale_s / dt).ceil().max(2.0) as usize;
    let mut i = 0;
    while i < n {
        let mut j = i + 1;
        while j < n && !missing[i] && angles[j] == angles[i] {
            j += 1;
        }
        if j - i >= stale_len && angles[i][KNEE] > base + p.min_prominence_deg * 0.5 {
            for m in &mut missing[i..j] {
                *m = true;
            }
        }
        i = j;
    }
    for (k, m) in knee.iter_mut().zip(&missing) {
        if *m {
            *k = f64::NAN;
        }
    }
    // Bridge short missing stretches, per angle, linearly.
    let max_gap = (p.max_gap_s / dt).round() as usize;
    let mut i = 0;
    while i < n {
        if !missing[i] {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < n && missing[j] {
            j += 1;
        }
        // missing on [i, j)
        if i > 0 && j < n && j - i <= max_gap {
            let (a, b) = (angles[i - 1], angles[j]);
            for (k, row) in angles[i..j].iter_mut().enumerate() {
                let f = (k + 1) as f64 / (j - i + 1) as f64;
                *row = std::array::from_fn(|c| a[c] + f * (b[c] - a[c]));
            }
        } else {
            for a in &mut angles[i..j] {
                *a = [f64::NAN; 7];
            }
        }
        i = j;
    }
    Some(Grid {
        t0,
        dt,
        angles,
        missing,
    })
}

/// Centred moving average over `half` samples each side, ignoring NaN; NaN where the
/// centre is NaN.
pub fn smooth(x: &[f64], half: usize) -> Vec<f64> {
    let n = x.len();
    let mut sum = vec![0.0; n + 1];
    let mut cnt = vec![0usize; n + 1];
    for i in 0..n {
        let ok = x[i].is_finite();
        sum[i + 1] = sum[i] + if ok { x[i] } else { 0.0 };
        cnt[i + 1] = cnt[i] + ok as usize;
    }
    (0..n)
        .map(|i| {
            if !x[i].is_finite() {
                return f64::NAN;
            }
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(n));
            // keep the window symmetric near NaN and the ends so peaks are not shifted
            let c = cnt[b] - cnt[a];
            (sum[b] - sum[a]) / c as f64
        })
        .collect()
}

/// The `q` quantile (0–1) of the finite values, or `None` if there are none.
pub fn percentile(x: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = x.iter().copied().filter(|v| v.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    Some(v[k])
}

/// Runs the detection on rows (time s, seven angles in degrees).
pub fn detect(rows: &[(f64, [f64; 7])], p: &DetectParams) -> Option<Detection> {
    let grid = to_grid(rows, p)?;
    let knee: Vec<f64> = grid.angles.iter().map(|a| a[KNEE]).collect();
    let half = ((p.smooth_s / grid.dt) / 2.0).round() as usize;
    let depth = smooth(&knee, half);
    let baseline = percentile(&depth, 0.10)?;
    let top = percentile(&depth, 0.95)?;
    let prominence = p
        .min_prominence_deg
        .max(p.rel_prominence * (top - baseline));
    let n = depth.len();
    let sep = (p.min_separation_s / grid.dt).round() as usize;

    // Valid segments (runs of finite depth).
    let mut segments = Vec::new();
    let mut i = 0;
    while i < n {
        if !depth[i].is_finite() {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < n && depth[j].is_finite() {
            j += 1;
        }
        segments.push((i, j)); // [i, j)
        i = j;
    }

    let mut reps = Vec::new();
    let mut rejected = Vec::new();
    // per segment: (left edge covered by a rejected peak, right edge covered)
    let mut covered = vec![(false, false); segments.len()];
    for (si, &(s0, s1)) in segments.iter().enumerate() {
        let d = &depth[s0..s1];
        // Local maxima (plateaus: their first sample).
        let mut cands = Vec::new();
        let m = d.len();
        let mut k = 1;
        while k + 1 < m {
            if d[k] > d[k - 1] {
                let mut e = k;
                while e + 1 < m && d[e + 1] == d[k] {
                    e += 1;
                }
                if e + 1 < m && d[e + 1] < d[k] {
                    cands.push(k);
                }
                k = e + 1;
            } else {
                k += 1;
            }
        }
        // Prominence (as scipy.signal.peak_prominences).
        let mut peaks: Vec<(usize, f64)> = cands
            .into_iter()
            .filter_map(|c| {
                let h = d[c];
                let mut lmin = h;
                let mut a = c;
                while a > 0 && d[a - 1] <= h {
                    a -= 1;
                    lmin = lmin.min(d[a]);
                }
                let mut rmin = h;
                let mut b = c;
                while b + 1 < m && d[b + 1] <= h {
                    b += 1;
                    rmin = rmin.min(d[b]);
                }
                let prom = h - lmin.max(rmin);
                (prom >= prominence && h >= baseline + prominence).then_some((c, prom))
            })
            .collect();
        // Minimum separation: keep the highest peaks first.
        peaks.sort_by(|a, b| d[b.0].total_cmp(&d[a.0]));
        let mut kept: Vec<(usize, f64)> = Vec::new();
        for pk in peaks {
            if kept.iter().all(|k| k.0.abs_diff(pk.0) >= sep) {
                kept.push(pk);
            }
        }
        kept.sort_by_key(|k| k.0);
        for (q, &(pk, prom)) in kept.iter().enumerate() {
            let lo = if q == 0 { 0 } else { kept[q - 1].0 };
            let hi = if q + 1 == kept.len() {
                m - 1
            } else {
                kept[q + 1].0
            };
            let h = d[pk];
            let (lv, li) = argmin(d, lo, pk);
            let (rv, ri) = argmin(d, pk, hi);
            let t_peak = grid.time(s0 + pk);
            // Partial at a segment end: the lowest point on that side is the segment's
            // first/last sample and the knee is not back near standing there (within
            // 20 % of the depth).
            let near_standing = baseline + 0.2 * (h - baseline);
            let cut_left = li == 0 && lv > near_standing;
            let cut_right = ri == m - 1 && rv > near_standing;
            if cut_left || cut_right {
                covered[si].0 |= cut_left;
                covered[si].1 |= cut_right;
                let at_file_end = (cut_left && si == 0) || (cut_right && si + 1 == segments.len());
                rejected.push(Rejected {
                    time_s: t_peak,
                    knee_deg: h,
                    reason: if at_file_end {
                        "partial repetition at the start or end of the recording".into()
                    } else {
                        "interrupted by missing data".into()
                    },
                });
                continue;
            }
            let level_l = lv + p.standing_margin_deg.max(p.standing_fraction * (h - lv));
            let level_r = rv + p.standing_margin_deg.max(p.standing_fraction * (h - rv));
            let mut a = pk;
            while a > li && d[a] > level_l {
                a -= 1;
            }
            let mut b = pk;
            while b < ri && d[b] > level_r {
                b += 1;
            }
            let cross = |i: usize, j: usize, level: f64| -> f64 {
                // time where the depth crosses `level` between samples i and j
                let (x, y) = (d[i], d[j]);
                let f = if (y - x).abs() > 1e-12 {
                    ((level - x) / (y - x)).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                grid.time(s0 + i) + f * (grid.time(s0 + j) - grid.time(s0 + i))
            };
            let start_s = if d[a] <= level_l && a < pk {
                cross(a, a + 1, level_l)
            } else {
                grid.time(s0 + a)
            };
            let end_s = if d[b] <= level_r && b > pk {
                cross(b - 1, b, level_r)
            } else {
                grid.time(s0 + b)
            };
            let returned = lv <= baseline + prominence * 0.5 && rv <= baseline + prominence * 0.5;
            let dur = end_s - start_s;
            if !(p.min_duration_s..=p.max_duration_s).contains(&dur) {
                rejected.push(Rejected {
                    time_s: t_peak,
                    knee_deg: h,
                    reason: format!(
                        "implausible duration {dur:.3} s (expected {:.1} to {:.0} s)",
                        p.min_duration_s, p.max_duration_s
                    ),
                });
                continue;
            }
            let bridged = grid.missing[s0 + a..=s0 + b].iter().filter(|m| **m).count();
            if bridged as f64 > p.max_bridged_fraction * (b - a + 1) as f64 {
                rejected.push(Rejected {
                    time_s: t_peak,
                    knee_deg: h,
                    reason: format!(
                        "{:.0} % of the repetition is missing data",
                        100.0 * bridged as f64 / (b - a + 1) as f64
                    ),
                });
                continue;
            }
            // An angle at one of the estimator's joint limits is a value the filters were
            // clamped to, not a measurement (a walk or a turn drives them there,
            // docs/estimator.md "Motion the model does not describe").
            if let Some(i) = (s0 + a..=s0 + b).find_map(|i| at_joint_limit(&grid.angles[i])) {
                rejected.push(Rejected {
                    time_s: t_peak,
                    knee_deg: h,
                    reason: format!(
                        "{} reaches the estimator's joint limit (a clamped value, not a measurement)",
                        imupose_pipeline::types::ANGLE_NAMES[i].replace('_', " ")
                    ),
                });
                continue;
            }
            reps.push(RepWindow {
                start: s0 + a,
                peak: s0 + pk,
                end: s0 + b,
                start_s,
                end_s,
                prominence_deg: prom,
                returned_to_standing: returned,
            });
        }
    }
    // Segment edges in the middle of a squat that no peak accounted for (the peak itself
    // fell in the missing stretch, or the file starts or ends while going down or up).
    let in_rep = |i: usize| {
        reps.iter()
            .any(|r: &RepWindow| r.start <= i + 1 && i <= r.end + 1)
    };
    let high = |i: usize| depth[i] > baseline + 0.5 * prominence && !in_rep(i);
    for (si, &(s0, s1)) in segments.iter().enumerate() {
        if si == 0 && !covered[si].0 && high(s0) {
            rejected.push(Rejected {
                time_s: grid.time(s0),
                knee_deg: depth[s0],
                reason: "partial repetition at the start or end of the recording".into(),
            });
        }
        if si + 1 == segments.len() {
            if !covered[si].1 && high(s1 - 1) {
                rejected.push(Rejected {
                    time_s: grid.time(s1 - 1),
                    knee_deg: depth[s1 - 1],
                    reason: "partial repetition at the start or end of the recording".into(),
                });
            }
        } else {
            let next = segments[si + 1].0;
            let open_r = !covered[si].1 && high(s1 - 1);
            let open_l = !covered[si + 1].0 && high(next);
            if (open_r || open_l) && !covered[si].1 && !covered[si + 1].0 {
                rejected.push(Rejected {
                    time_s: grid.time(s1),
                    knee_deg: depth[s1 - 1].max(depth[next]),
                    reason: format!(
                        "interrupted by missing data ({:.2} s)",
                        grid.time(next) - grid.time(s1)
                    ),
                });
            }
        }
    }
    rejected.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    Some(Detection {
        grid,
        depth,
        baseline_deg: baseline,
        prominence_deg: prominence,
        reps,
        rejected,
    })
}

/// Minimum of `d[a..=b]` and its index.
fn argmin(d: &[f64], a: usize, b: usize) -> (f64, usize) {
    let mut best = (d[a], a);
    for (i, &v) in d.iter().enumerate().take(b + 1).skip(a) {
        if v < best.0 {
            best = (v, i);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Squats of `amp` degrees (s = b² profile as the simulator's), `period` s, with
    /// standing before and after.
    fn session(amps: &[f64], period: f64, before: f64, after: f64) -> Vec<(f64, [f64; 7])> {
        let dt = 0.005;
        let dur = before + period * amps.len() as f64 + after;
        let n = (dur / dt) as usize;
        (0..n)
            .map(|i| {
                let t = i as f64 * dt;
                let mut k = 2.0;
                for (j, a) in amps.iter().enumerate() {
                    let tau = t - before - j as f64 * period;
                    if tau > 0.0 && tau < period {
                        let b = 0.5 * (1.0 - (std::f64::consts::TAU * tau / period).cos());
                        k += a * b * b;
                    }
                }
                (t, [0.0, 0.0, k * 0.3, k, k * 0.7, k * 0.1, 0.0])
            })
            .collect()
    }

    #[test]
    fn a_repetition_at_a_joint_limit_is_not_counted() {
        // The second of three: hip flexion clamped at the estimator's 130° for 0.1 s, as
        // the filters do when the patient walks.
        let mut rows = session(&[70.0, 80.0, 75.0], 3.5, 3.0, 2.0);
        for r in rows.iter_mut().filter(|r| (8.2..8.3).contains(&r.0)) {
            r.1[4] = 130.0;
        }
        let d = detect(&rows, &DetectParams::default()).unwrap();
        assert_eq!(d.reps.len(), 2, "{:?}", d.rejected);
        assert_eq!(d.rejected.len(), 1, "{:?}", d.rejected);
        assert!(
            d.rejected[0]
                .reason
                .contains("hip flexion reaches the estimator's joint limit"),
            "{:?}",
            d.rejected
        );
        // 129.9° is a measurement
        for r in rows.iter_mut().filter(|r| (8.2..8.3).contains(&r.0)) {
            r.1[4] = 129.9;
        }
        let d = detect(&rows, &DetectParams::default()).unwrap();
        assert_eq!(d.reps.len(), 3, "{:?}", d.rejected);
    }

    #[test]
    fn finds_back_to_back_squats_and_their_peaks() {
        let rows = session(&[70.0, 80.0, 75.0, 65.0, 72.0], 3.5, 3.0, 2.0);
        let d = detect(&rows, &DetectParams::default()).unwrap();
        assert_eq!(d.reps.len(), 5, "{:?}", d.rejected);
        for (j, r) in d.reps.iter().enumerate() {
            let t_peak = 3.0 + 3.5 * j as f64 + 1.75;
            assert!((d.grid.time(r.peak) - t_peak).abs() < 0.02);
            assert!(r.start_s < t_peak - 1.0 && r.end_s > t_peak + 1.0);
        }
        for w in d.reps.windows(2) {
            assert!(w[0].end_s <= w[1].start_s);
        }
    }

    #[test]
    fn noise_does_not_make_extra_reps() {
        let mut rows = session(&[60.0, 60.0, 60.0], 3.0, 2.0, 2.0);
        let mut s = 7u64;
        for r in &mut rows {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            r.1[KNEE] += 6.0 * u; // ±3° white noise
        }
        let d = detect(&rows, &DetectParams::default()).unwrap();
        assert_eq!(d.reps.len(), 3);
    }

    #[test]
    fn partial_reps_at_the_ends_are_rejected() {
        let rows = session(&[70.0, 70.0, 70.0, 70.0], 3.0, 0.0, 0.0);
        // cut in the middle of the first and last squat
        let cut: Vec<_> = rows
            .into_iter()
            .filter(|r| r.0 > 1.0 && r.0 < 11.0)
            .collect();
        let d = detect(&cut, &DetectParams::default()).unwrap();
        assert_eq!(d.reps.len(), 2, "{:?}", d.rejected);
        assert_eq!(d.rejected.len(), 2);
        assert!(d.rejected[0].reason.contains("partial"));
    }

    #[test]
    fn nan_rows_and_stale_stretches() {
        let mut rows = session(&[70.0, 70.0, 70.0], 3.5, 2.0, 2.0);
        // short NaN burst in rep 1 (bridged), long frozen stretch in rep 3 (rejected)
        for r in rows.iter_mut().filter(|r| r.0 > 3.0 && r.0 < 3.2) {
            r.1 = [f64::NAN; 7];
        }
        let frozen = rows.iter().find(|r| r.0 >= 10.0).unwrap().1;
        for r in rows.iter_mut().filter(|r| r.0 >= 10.0 && r.0 < 11.5) {
            r.1 = frozen;
        }
        let d = detect(&rows, &DetectParams::default()).unwrap();
        let miss = d.grid.missing.iter().filter(|m| **m).count();
        assert_eq!(d.reps.len(), 2, "{:?} {miss}", d.rejected);
        assert_eq!(d.rejected.len(), 1, "{:?} {miss} {:?}", d.rejected, d.reps);
    }

    #[test]
    fn no_squat_no_rep() {
        let rows: Vec<_> = (0..2000).map(|i| (i as f64 * 0.005, [1.0; 7])).collect();
        let d = detect(&rows, &DetectParams::default()).unwrap();
        assert!(d.reps.is_empty());
    }
}
