//! `imupose evaluate --whole-sessions`: the estimator over whole simulated clinic sessions
//! (`imupose_sim::Plans::session`: a first quiet standing, sets of single-leg squats, rests
//! with trunk turns, weight shifts, a relaxed knee, steps, walking away and back, sitting,
//! sensor slips and re-straps), both legs, scored per phase and per angle (RMS, largest
//! error, share valid), per squat set against the session's first set, while turned, in
//! free mode out of the model, and for each slip or re-strap whether and when it was
//! flagged (issue 23; docs/simulator.md, "Whole sessions").

use rayon::prelude::*;

use super::activities::{Mode, config_of, run};
use imupose_pipeline::RecipeOptions;
use imupose_pipeline::types::{FrameMode, JOINT_ANGLES, JointFrame, NullReason};
use imupose_sim::{Activity, MountChangeKind, PhaseKind, Plans, SimSession};

/// What to simulate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SessionOptions {
    /// Minutes per session (3–30).
    pub minutes: f64,
    /// The realistic bodies (`SimConfig::realistic`) instead of the family.
    pub realistic: bool,
    /// The placement the estimator is given.
    pub mode: Mode,
    /// The sensors' gyro bias random walk, rad/s/√s (`None`: the family's 0.005 °/s/√s).
    pub gyro_bias_walk: Option<f64>,
    /// Diagnosis: the same sessions without their slips and re-straps (a re-strap's
    /// standing kept; every other draw, hence the motion and the truth, the same).
    pub no_mount_changes: bool,
    /// The sensors stream their compass in a room of this kind (`None`: no compass; the
    /// field's draws are its own, every other signal the same).
    pub room: Option<imupose_sim::magnetic::Room>,
    /// Bursts of lost samples ([`imupose_sim::Dropouts::NONE`]: none; its draws are its
    /// own, every other signal the same).
    pub dropouts: imupose_sim::Dropouts,
}

/// Frames pooled: the share valid and the errors of the valid ones, per angle.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pool {
    /// Frames (200 Hz, after the first quiet standing).
    pub frames: usize,
    /// Of them, with every joint valid.
    pub valid: usize,
    /// Per angle: frames with the angle's joint valid.
    pub n: [usize; 7],
    /// Per angle: sum of squared errors over those, deg².
    pub se: [f64; 7],
    /// Per angle: the largest |error| over those, deg.
    pub max: [f64; 7],
}

impl Pool {
    fn add(&mut self, f: &JointFrame, truth: &[f64; 7]) {
        self.frames += 1;
        self.valid += usize::from(f.joint_valid == [true; 3]);
        for (j, range) in JOINT_ANGLES.iter().enumerate() {
            if !f.joint_valid[j] {
                continue;
            }
            for a in range.clone() {
                let e = (f.angles_deg[a] - truth[a]).abs();
                self.n[a] += 1;
                self.se[a] += e * e;
                self.max[a] = self.max[a].max(e);
            }
        }
    }

    fn merge(&mut self, o: &Pool) {
        self.frames += o.frames;
        self.valid += o.valid;
        for a in 0..7 {
            self.n[a] += o.n[a];
            self.se[a] += o.se[a];
            self.max[a] = self.max[a].max(o.max[a]);
        }
    }

    /// RMS error per angle over the frames where it is valid, deg.
    pub fn rms(&self) -> [Option<f64>; 7] {
        std::array::from_fn(|a| (self.n[a] > 0).then(|| (self.se[a] / self.n[a] as f64).sqrt()))
    }

    /// The share of frames with every joint valid.
    pub fn valid_share(&self) -> Option<f64> {
        (self.frames > 0).then(|| self.valid as f64 / self.frames as f64)
    }

    /// The largest RMS over the angles, deg.
    pub fn worst_rms(&self) -> Option<f64> {
        self.rms().iter().flatten().copied().reduce(f64::max)
    }
}

/// One squat set of one session.
#[derive(Clone, Debug, PartialEq)]
pub struct SetScore {
    /// The session's seed.
    pub seed: u64,
    /// The set's index (0 = the first).
    pub set: usize,
    /// What the body did in the rest before it ([`rest_label`]s, in order, each once), and
    /// `slip` when a sensor slipped during the set.
    pub after: Vec<String>,
    /// Its frames.
    pub pool: Pool,
}

impl SetScore {
    /// Per angle, its RMS minus another set's (the session's first, say), deg (`None`
    /// where either has none).
    pub fn delta(&self, first: &SetScore) -> [Option<f64>; 7] {
        let (a, b) = (self.pool.rms(), first.pool.rms());
        std::array::from_fn(|i| Some(a[i]? - b[i]?))
    }
}

/// What a phase between two sets is called in [`SetScore::after`]: `turned`,
/// `weight_shift`, `relaxed_knee`, `stepping`, `walking` (walking and turning on the spot),
/// `sitting` (sitting down, seated, standing up), `restrap`, the other kinds' names;
/// `None` for quiet standing.
pub fn rest_label(kind: PhaseKind) -> Option<&'static str> {
    match kind {
        PhaseKind::Standing => None,
        PhaseKind::Walking | PhaseKind::Turning => Some("walking"),
        PhaseKind::Sitting | PhaseKind::SitToStand => Some("sitting"),
        k => Some(k.name()),
    }
}

/// Frames of phases out of the model (walking, stepping, turning on the spot).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FreeScore {
    /// Frames.
    pub frames: usize,
    /// Of them, flagged out of the model.
    pub flagged: usize,
    /// Of them, in free mode with a knee flexion among their free angles.
    pub with_free: usize,
    /// Knee flexion of the free angles against the truth, sum of squares (deg²) ...
    pub knee_se: f64,
    /// ... and the largest |error|, deg.
    pub knee_max: f64,
    /// Hip flexion of the free angles where given: sum of squares (deg²) and count.
    pub hip_se: f64,
    /// See `hip_se`.
    pub hip_n: usize,
    /// The chain's knee flexion on every such frame (what the angle CSV showed before free
    /// mode), sum of squares, deg².
    pub chain_knee_se: f64,
}

impl FreeScore {
    fn merge(&mut self, o: &FreeScore) {
        self.frames += o.frames;
        self.flagged += o.flagged;
        self.with_free += o.with_free;
        self.knee_se += o.knee_se;
        self.knee_max = self.knee_max.max(o.knee_max);
        self.hip_se += o.hip_se;
        self.hip_n += o.hip_n;
        self.chain_knee_se += o.chain_knee_se;
    }

    /// Free knee flexion RMS, deg.
    pub fn knee_rms(&self) -> Option<f64> {
        (self.with_free > 0).then(|| (self.knee_se / self.with_free as f64).sqrt())
    }

    /// Free hip flexion RMS, deg.
    pub fn hip_rms(&self) -> Option<f64> {
        (self.hip_n > 0).then(|| (self.hip_se / self.hip_n as f64).sqrt())
    }

    /// The chain's knee flexion RMS over every frame, deg.
    pub fn chain_knee_rms(&self) -> Option<f64> {
        (self.frames > 0).then(|| (self.chain_knee_se / self.frames as f64).sqrt())
    }
}

/// A slip or re-strap and what the estimator made of it.
#[derive(Clone, Debug, PartialEq)]
pub struct MountEvent {
    /// The session's seed.
    pub seed: u64,
    /// `tibia`, `thigh` or `back`.
    pub sensor: String,
    /// `slip` or `restrap`.
    pub kind: String,
    /// Its start, s.
    pub t0: f64,
    /// Its turn about the segment's long axis and its tilt, degrees.
    pub heading_deg: f64,
    /// See `heading_deg`.
    pub tilt_deg: f64,
    /// From its start to the first frame with a joint `inconsistent`, s (`None`: not in
    /// the 30 s after it, frames of out-of-model phases left out).
    pub flagged_after_s: Option<f64>,
    /// The share of the frames of in-model phases in those 30 s with a joint
    /// `inconsistent`.
    pub flagged_share: f64,
    /// From its start to the standing at which the mount check
    /// ([`imupose_pipeline::estimator::MOUNT_MOVE_DEG`]) found a move, s (`None`: not in
    /// the [`FOUND_WINDOW_S`] after it).
    pub found_after_s: Option<f64>,
    /// What the refit ([`imupose_pipeline::PipelineConfig::refit_mounts`]) made of the
    /// find: `tibia` or `thigh` (the mount it turned), `declined`, or `None` (not found,
    /// or found with no refit before the next find or the session's end).
    pub refit: Option<String>,
}

/// Window after a slip or re-strap in which the mount check's find counts, s (a slip in
/// a set is seen at the next standing after it, which may come a set later).
pub const FOUND_WINDOW_S: f64 = 60.0;

/// Window after a slip or re-strap in which a flag counts, s.
pub const FLAG_WINDOW_S: f64 = 30.0;

/// Everything scored over the sessions.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SessionScores {
    /// Sessions run.
    pub sessions: usize,
    /// Their total length, s.
    pub seconds: f64,
    /// Per phase kind (name), in the order first met.
    pub kinds: Vec<(String, Pool)>,
    /// Every squat set, sessions in seed order.
    pub sets: Vec<SetScore>,
    /// The holds of the trunk turns (turning there and back left out).
    pub turned_hold: Pool,
    /// Out-of-model phases.
    pub free: FreeScore,
    /// Slips and re-straps.
    pub mount_events: Vec<MountEvent>,
    /// Moves the mount check found with no slip or re-strap in the [`FOUND_WINDOW_S`]
    /// before them (false alarms; a second find of one already found is not counted).
    pub mount_false: usize,
    /// Of those, the ones the refit gave to a sensor (a mount turned that had not moved).
    pub mount_false_refitted: usize,
    /// Every frame of the sessions (after the first quiet standing).
    pub whole: Pool,
    /// The frames in chain mode.
    pub chain_mode: Pool,
}

/// The groups of the report: name and the phase kinds pooled in it.
pub const GROUPS: [(&str, &[PhaseKind]); 6] = [
    ("squats", &[PhaseKind::Squat]),
    (
        "standing",
        &[
            PhaseKind::Standing,
            PhaseKind::WeightShift,
            PhaseKind::RelaxedKnee,
            PhaseKind::Restrap,
        ],
    ),
    ("turned", &[PhaseKind::Turned]),
    (
        "stepping/walking",
        &[PhaseKind::Walking, PhaseKind::Stepping, PhaseKind::Turning],
    ),
    ("sitting", &[PhaseKind::Sitting, PhaseKind::SitToStand]),
    (
        "other",
        &[
            PhaseKind::Lunge,
            PhaseKind::StepDown,
            PhaseKind::Jump,
            PhaseKind::DropLanding,
            PhaseKind::Hop,
            PhaseKind::Stumble,
        ],
    ),
];

impl SessionScores {
    /// The pool of a group of phase kinds.
    pub fn group(&self, kinds: &[PhaseKind]) -> Pool {
        let mut p = Pool::default();
        for k in kinds {
            if let Some((_, q)) = self.kinds.iter().find(|(n, _)| n == k.name()) {
                p.merge(q);
            }
        }
        p
    }

    /// The frames of every in-model phase kind.
    pub fn in_model(&self) -> Pool {
        let kinds: Vec<PhaseKind> = PhaseKind::ALL
            .into_iter()
            .filter(|k| k.in_model())
            .collect();
        self.group(&kinds)
    }

    /// The first set of the session of `seed`.
    pub fn first_set(&self, seed: u64) -> Option<&SetScore> {
        self.sets.iter().find(|s| s.seed == seed && s.set == 0)
    }

    fn merge(&mut self, o: SessionScores) {
        self.sessions += o.sessions;
        self.seconds += o.seconds;
        for (name, pool) in o.kinds {
            match self.kinds.iter_mut().find(|(n, _)| *n == name) {
                Some((_, p)) => p.merge(&pool),
                None => self.kinds.push((name, pool)),
            }
        }
        self.sets.extend(o.sets);
        self.turned_hold.merge(&o.turned_hold);
        self.free.merge(&o.free);
        self.mount_events.extend(o.mount_events);
        self.mount_false += o.mount_false;
        self.mount_false_refitted += o.mount_false_refitted;
        self.whole.merge(&o.whole);
        self.chain_mode.merge(&o.chain_mode);
    }
}

/// The session of `seed`: `Plans::session(seed, minutes)` on the body of
/// [`config_of`]`(seed, realistic)`, with the gyro bias walk of `options`.
pub fn session_of(seed: u64, options: &SessionOptions) -> SimSession {
    let mut cfg = config_of(seed, options.realistic);
    if let Some(w) = options.gyro_bias_walk {
        cfg.errors.gyro_bias_walk = w;
    }
    if let Some(room) = options.room {
        cfg.mag = imupose_sim::MagField::draw(room, seed);
    }
    cfg.dropouts = options.dropouts;
    let mut plan = Plans::session(seed, options.minutes);
    if options.no_mount_changes {
        plan = without_mount_changes(&plan);
    }
    SimSession::generate_plan(&cfg, &plan)
}

/// `plan` without its slips, its re-straps standing as long.
pub fn without_mount_changes(plan: &[Activity]) -> Vec<Activity> {
    plan.iter()
        .filter(|a| !matches!(a, Activity::Slip { .. }))
        .map(|a| match *a {
            Activity::Restrap { seconds, .. } => Activity::Standing {
                seconds: seconds.max(4.0),
            },
            a => a,
        })
        .collect()
}

/// Runs the estimator (`recipe`: the default pipeline recipe with the evaluate flags) over
/// the sessions of `seeds` (in parallel) and pools the scores.
pub fn evaluate(
    seeds: std::ops::Range<u64>,
    options: &SessionOptions,
    recipe: &RecipeOptions,
) -> SessionScores {
    let parts: Vec<SessionScores> = seeds
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|seed| score(seed, &session_of(seed, options), options.mode, recipe))
        .collect();
    let mut all = SessionScores::default();
    for p in parts {
        all.merge(p);
    }
    all
}

/// Scores one session, frame by frame as the estimator gives them (nothing kept but the
/// sums).
pub fn score(seed: u64, sim: &SimSession, mode: Mode, recipe: &RecipeOptions) -> SessionScores {
    let ann = &sim.annotations;
    let mut out = SessionScores {
        sessions: 1,
        seconds: sim.duration(),
        ..SessionScores::default()
    };
    // per phase: its kind's slot
    let mut slot_of = Vec::with_capacity(ann.phases.len());
    for p in &ann.phases {
        let name = p.kind.name();
        let i = match out.kinds.iter().position(|(n, _)| n == name) {
            Some(i) => i,
            None => {
                out.kinds.push((name.to_string(), Pool::default()));
                out.kinds.len() - 1
            }
        };
        slot_of.push(i);
    }
    // the sets, with what came before each
    let mut set_of = vec![None; ann.phases.len()];
    let mut since: Vec<String> = Vec::new();
    for (i, p) in ann.phases.iter().enumerate() {
        match p.set {
            Some(set) => {
                let mut after = std::mem::take(&mut since);
                if after.is_empty() && set > 0 {
                    after.push("standing only".into());
                }
                if ann
                    .mount_changes
                    .iter()
                    .any(|c| c.kind == MountChangeKind::Slip && c.t0 >= p.t0 && c.t0 < p.t1)
                {
                    after.push("slip".into());
                }
                set_of[i] = Some(out.sets.len());
                out.sets.push(SetScore {
                    seed,
                    set,
                    after,
                    pool: Pool::default(),
                });
            }
            None => {
                if let Some(name) = rest_label(p.kind)
                    && !since.iter().any(|x| x == name)
                {
                    since.push(name.to_string());
                }
            }
        }
    }
    let mut events: Vec<MountEvent> = ann
        .mount_changes
        .iter()
        .map(|c| {
            let r = nalgebra::Vector3::from(c.rotation);
            MountEvent {
                seed,
                sensor: c.sensor.name().to_string(),
                kind: c.kind.name().to_string(),
                t0: c.t0,
                heading_deg: r.z.to_degrees(),
                tilt_deg: r.xy().norm().to_degrees(),
                flagged_after_s: None,
                flagged_share: 0.0,
                found_after_s: None,
                refit: None,
            }
        })
        .collect();
    let mut event_frames = vec![(0usize, 0usize); events.len()];
    let t_first = sim.truth.first().map_or(0.0, |r| r.0);
    let mut cursor = 0usize;
    let mut moves_seen = 0;
    let mut moves: Vec<f64> = Vec::new();
    // (per find, in order: what its refit did)
    let mut refits: Vec<Option<&'static str>> = Vec::new();
    let mut refits_seen = ([0u64; 2], 0u64);
    run(sim, mode, recipe, |p, f| {
        let m = p.mount_moves();
        if m.count > moves_seen {
            moves_seen = m.count;
            moves.push(m.last_time_s);
            refits.push(None);
        }
        if (m.refits, m.refits_declined) != refits_seen {
            let what = if m.refits[0] > refits_seen.0[0] {
                "tibia"
            } else if m.refits[1] > refits_seen.0[1] {
                "thigh"
            } else {
                "declined"
            };
            refits_seen = (m.refits, m.refits_declined);
            if let Some(last) = refits.last_mut() {
                *last = Some(what);
            }
        }
        if !f.settled {
            return;
        }
        let t = f.time_s;
        while cursor + 1 < ann.phases.len() && t >= ann.phases[cursor].t1 {
            cursor += 1;
        }
        let Some(phase) = ann.phases.get(cursor) else {
            return;
        };
        let i = ((t - t_first) * 200.0).round() as usize;
        let Some((_, truth)) = sim.truth.get(i.min(sim.truth.len().saturating_sub(1))) else {
            return;
        };
        let truth = truth.map(f64::to_degrees);
        out.kinds[slot_of[cursor]].1.add(f, &truth);
        out.whole.add(f, &truth);
        if f.mode == FrameMode::Chain {
            out.chain_mode.add(f, &truth);
        }
        if let Some(s) = set_of[cursor] {
            out.sets[s].pool.add(f, &truth);
        }
        if ann.turns.iter().any(|m| t >= m.hold_from && t < m.hold_to) {
            out.turned_hold.add(f, &truth);
        }
        if !phase.kind.in_model() {
            let fr = &mut out.free;
            fr.frames += 1;
            fr.flagged += usize::from(!f.in_model);
            fr.chain_knee_se += (f.angles_deg[3] - truth[3]).powi(2);
            if f.mode == FrameMode::Free && f.free_angles_deg[3].is_finite() {
                let e = (f.free_angles_deg[3] - truth[3]).abs();
                fr.with_free += 1;
                fr.knee_se += e * e;
                fr.knee_max = fr.knee_max.max(e);
                if f.free_angles_deg[4].is_finite() {
                    fr.hip_se += (f.free_angles_deg[4] - truth[4]).powi(2);
                    fr.hip_n += 1;
                }
            }
        } else {
            let inconsistent = f.null_reason.contains(&NullReason::Inconsistent);
            for (e, n) in events.iter_mut().zip(event_frames.iter_mut()) {
                if t < e.t0 || t >= e.t0 + FLAG_WINDOW_S {
                    continue;
                }
                n.0 += 1;
                if inconsistent {
                    n.1 += 1;
                    e.flagged_after_s.get_or_insert(t - e.t0);
                }
            }
        }
    });
    for (e, n) in events.iter_mut().zip(&event_frames) {
        e.flagged_share = if n.0 > 0 {
            n.1 as f64 / n.0 as f64
        } else {
            0.0
        };
    }
    for (t, refit) in moves.into_iter().zip(refits) {
        let within = |e: &MountEvent| t >= e.t0 && t < e.t0 + FOUND_WINDOW_S;
        let near = events.iter().any(within);
        match events
            .iter_mut()
            .find(|e| e.found_after_s.is_none() && within(e))
        {
            Some(e) => {
                e.found_after_s = Some(t - e.t0);
                e.refit = refit.map(str::to_string);
            }
            // (a second find of a change already found, e.g. a re-strap in two moves)
            None if near => {}
            None => {
                out.mount_false += 1;
                if matches!(refit, Some("tibia" | "thigh")) {
                    out.mount_false_refitted += 1;
                }
            }
        }
    }
    out.mount_events = events;
    out
}

const SHORT: [&str; 7] = ["aIR", "aAdd", "aFlex", "knee", "hFlex", "hAdd", "hIR"];

fn cell(x: Option<f64>) -> String {
    x.map_or_else(|| "-".into(), |v| format!("{v:.2}"))
}

fn pct(x: Option<f64>) -> String {
    x.map_or_else(|| "-".into(), |v| format!("{:.1}%", 100.0 * v))
}

fn pool_rows(s: &mut String, rows: &[(String, Pool)]) {
    use std::fmt::Write;
    let _ = writeln!(
        s,
        "{:<18} {:>8} {:>7}  {}",
        "phase",
        "frames",
        "valid",
        SHORT.map(|n| format!("{n:>6}")).join(" ")
    );
    for (name, p) in rows {
        let _ = writeln!(
            s,
            "{:<18} {:>8} {:>7}  {}   RMS",
            name,
            p.frames,
            pct(p.valid_share()),
            p.rms().map(|x| format!("{:>6}", cell(x))).join(" ")
        );
        let _ = writeln!(
            s,
            "{:<18} {:>8} {:>7}  {}   max",
            "",
            "",
            "",
            std::array::from_fn::<_, 7, _>(|a| (p.n[a] > 0).then_some(p.max[a]))
                .map(|x| format!("{:>6}", cell(x)))
                .join(" ")
        );
    }
}

/// The report: per group and per phase kind (RMS and max |error| per angle of the valid
/// frames, share valid), the squat sets against each session's first, the turned holds'
/// hip rotation, free mode, the slips and re-straps.
pub fn render(sc: &SessionScores) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} sessions, {:.1} min in all; errors of the valid frames, deg; valid: every joint valid",
        sc.sessions,
        sc.seconds / 60.0
    );
    let mut rows: Vec<(String, Pool)> = GROUPS
        .iter()
        .map(|(n, k)| (n.to_string(), sc.group(k)))
        .filter(|(_, p)| p.frames > 0)
        .collect();
    rows.push(("in the model".into(), sc.in_model()));
    rows.push(("chain mode".into(), sc.chain_mode.clone()));
    rows.push(("whole session".into(), sc.whole.clone()));
    pool_rows(&mut s, &rows);
    let _ = writeln!(s, "\nper phase kind");
    pool_rows(&mut s, &sc.kinds);

    // squat sets against each session's first
    let _ = writeln!(
        s,
        "\nsquat sets: RMS minus the session's first set's (and the previous set's), worst angle (deg); within 0.2: sets no worse than the first by more than 0.2° on every angle"
    );
    let _ = writeln!(
        s,
        "{:<16} {:>5} {:>10} {:>10} {:>10} {:>11} {:>15}",
        "after", "sets", "within 0.2", "mean", "worst", "worst angle", "previous m/w"
    );
    let mut labels: Vec<String> = vec!["any".into()];
    for set in &sc.sets {
        for a in &set.after {
            if !labels.contains(a) {
                labels.push(a.clone());
            }
        }
    }
    let worst_of = |d: [Option<f64>; 7]| {
        d.iter()
            .enumerate()
            .filter_map(|(a, v)| v.map(|v| (v, a)))
            .max_by(|x, y| x.0.total_cmp(&y.0))
    };
    for label in &labels {
        let mut worst: Vec<(f64, usize)> = Vec::new();
        let mut prev: Vec<f64> = Vec::new();
        for set in sc.sets.iter().filter(|x| x.set > 0) {
            if label != "any" && !set.after.contains(label) {
                continue;
            }
            let Some(first) = sc.first_set(set.seed) else {
                continue;
            };
            if let Some(w) = worst_of(set.delta(first)) {
                worst.push(w);
            }
            if let Some(p) = sc
                .sets
                .iter()
                .find(|x| x.seed == set.seed && x.set + 1 == set.set)
                && let Some(w) = worst_of(set.delta(p))
            {
                prev.push(w.0);
            }
        }
        if worst.is_empty() {
            continue;
        }
        let within = worst.iter().filter(|w| w.0 <= 0.2).count();
        let mean = worst.iter().map(|w| w.0).sum::<f64>() / worst.len() as f64;
        let top = worst
            .iter()
            .copied()
            .max_by(|x, y| x.0.total_cmp(&y.0))
            .unwrap();
        let prev_worst = prev.iter().copied().reduce(f64::max);
        let _ = writeln!(
            s,
            "{:<16} {:>5} {:>10} {:>10.2} {:>10.2} {:>11} {:>15}",
            label,
            worst.len(),
            within,
            mean,
            top.0,
            SHORT[top.1],
            prev_worst.map_or_else(
                || "-".into(),
                |w| format!(
                    "{:.2} / {w:.2}",
                    prev.iter().sum::<f64>() / prev.len() as f64
                )
            )
        );
    }
    let _ = writeln!(s, "per set index, pooled over sessions (RMS, deg)");
    let _ = writeln!(
        s,
        "{:<5} {:>5}  {}",
        "set",
        "n",
        SHORT.map(|n| format!("{n:>6}")).join(" ")
    );
    let top = sc.sets.iter().map(|x| x.set).max().unwrap_or(0);
    for i in 0..=top {
        let mut p = Pool::default();
        let mut n = 0;
        for set in sc.sets.iter().filter(|x| x.set == i) {
            p.merge(&set.pool);
            n += 1;
        }
        if n > 0 {
            let _ = writeln!(
                s,
                "{:<5} {:>5}  {}",
                i,
                n,
                p.rms().map(|x| format!("{:>6}", cell(x))).join(" ")
            );
        }
    }

    let h = &sc.turned_hold;
    let _ = writeln!(
        s,
        "\nwhile turned (holds only): hip IR RMS {} (max {}), ankle IR RMS {}, valid {}",
        cell(h.rms()[6]),
        cell((h.n[6] > 0).then_some(h.max[6])),
        cell(h.rms()[0]),
        pct(h.valid_share())
    );
    let f = &sc.free;
    let share = |x: usize| (f.frames > 0).then(|| x as f64 / f.frames as f64);
    let _ = writeln!(
        s,
        "out of the model (walking, stepping, turning; {} frames): flagged {}, free angles {}, free knee flexion RMS {} (max {}), free hip flexion RMS {}; the chain's knee flexion over them {}",
        f.frames,
        pct(share(f.flagged)),
        pct(share(f.with_free)),
        cell(f.knee_rms()),
        cell((f.with_free > 0).then_some(f.knee_max)),
        cell(f.hip_rms()),
        cell(f.chain_knee_rms())
    );
    if sc.mount_events.is_empty() {
        let _ = writeln!(
            s,
            "\nno slips or re-straps; moves the mount check found: {} (refitted: {})",
            sc.mount_false, sc.mount_false_refitted
        );
    } else {
        let _ = writeln!(
            s,
            "\nslips and re-straps (flagged: the first frame with a joint inconsistent within {FLAG_WINDOW_S:.0} s; found: the mount check's move within {FOUND_WINDOW_S:.0} s); moves found with none before them: {} (refitted: {})",
            sc.mount_false, sc.mount_false_refitted
        );
        let _ = writeln!(
            s,
            "{:>6} {:<8} {:<6} {:>8} {:>8} {:>6} {:>14} {:>8} {:>10} {:>8}",
            "seed",
            "kind",
            "sensor",
            "at s",
            "heading",
            "tilt",
            "flagged after",
            "share",
            "found after",
            "refit"
        );
        for e in &sc.mount_events {
            let _ = writeln!(
                s,
                "{:>6} {:<8} {:<6} {:>8.1} {:>8.1} {:>6.1} {:>14} {:>8} {:>10} {:>8}",
                e.seed,
                e.kind,
                e.sensor,
                e.t0,
                e.heading_deg,
                e.tilt_deg,
                e.flagged_after_s
                    .map_or_else(|| "not flagged".into(), |d| format!("{d:.2} s")),
                pct(Some(e.flagged_share)),
                e.found_after_s
                    .map_or_else(|| "no".into(), |d| format!("{d:.1} s")),
                e.refit.as_deref().unwrap_or("-")
            );
        }
    }
    s
}

fn pool_json(p: &Pool) -> serde_json::Value {
    use imupose_pipeline::types::ANGLE_NAMES;
    let per = |f: &dyn Fn(usize) -> Option<f64>| {
        serde_json::Value::Object(
            (0..7)
                .map(|a| (ANGLE_NAMES[a].to_string(), serde_json::json!(f(a))))
                .collect(),
        )
    };
    let rms = p.rms();
    serde_json::json!({
        "frames": p.frames,
        "valid_share": p.valid_share(),
        "rms_deg": per(&|a| rms[a]),
        "max_abs_deg": per(&|a| (p.n[a] > 0).then_some(p.max[a])),
        "valid_share_per_angle": per(&|a| (p.frames > 0).then(|| p.n[a] as f64 / p.frames as f64)),
    })
}

/// The scores as JSON (`--json`).
pub fn to_json(sc: &SessionScores) -> serde_json::Value {
    use serde_json::json;
    let groups: serde_json::Map<String, serde_json::Value> = GROUPS
        .iter()
        .map(|(n, k)| (n.to_string(), pool_json(&sc.group(k))))
        .chain([
            ("in_model".to_string(), pool_json(&sc.in_model())),
            ("chain_mode".to_string(), pool_json(&sc.chain_mode)),
            ("whole_session".to_string(), pool_json(&sc.whole)),
        ])
        .collect();
    let kinds: serde_json::Map<String, serde_json::Value> = sc
        .kinds
        .iter()
        .map(|(n, p)| (n.clone(), pool_json(p)))
        .collect();
    let sets: Vec<serde_json::Value> = sc
        .sets
        .iter()
        .map(|x| {
            let d = sc.first_set(x.seed).map(|f| x.delta(f));
            let dp = sc
                .sets
                .iter()
                .find(|p| p.seed == x.seed && p.set + 1 == x.set)
                .map(|p| x.delta(p));
            json!({
                "seed": x.seed,
                "set": x.set,
                "after": x.after,
                "scores": pool_json(&x.pool),
                "rms_minus_first_deg": d,
                "rms_minus_previous_deg": dp,
            })
        })
        .collect();
    let f = &sc.free;
    json!({
        "sessions": sc.sessions,
        "seconds": sc.seconds,
        "groups": groups,
        "kinds": kinds,
        "sets": sets,
        "turned_hold": pool_json(&sc.turned_hold),
        "free": {
            "frames": f.frames,
            "flagged": f.flagged,
            "with_free_angles": f.with_free,
            "free_knee_flexion_rms_deg": f.knee_rms(),
            "free_hip_flexion_rms_deg": f.hip_rms(),
            "chain_knee_flexion_rms_deg": f.chain_knee_rms(),
        },
        "mount_events": sc.mount_events.iter().map(|e| json!({
            "seed": e.seed,
            "kind": e.kind,
            "sensor": e.sensor,
            "t0_s": e.t0,
            "heading_deg": e.heading_deg,
            "tilt_deg": e.tilt_deg,
            "flagged_after_s": e.flagged_after_s,
            "flagged_share": e.flagged_share,
            "found_after_s": e.found_after_s,
            "refit": e.refit,
        })).collect::<Vec<_>>(),
        "mount_false": sc.mount_false,
        "mount_false_refitted": sc.mount_false_refitted,
    })
}
