//! Optimisation of the filters' noise parameters against reference angles
//! (algorithm.md §4.7): the parameter space, the objective (mean RMS over the seven
//! angles and the training sessions), and its parallel evaluation.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use anyhow::{Result, bail};
use imupose_model::filters::Tuning;
use imupose_pipeline::{Recipe, RecipeOptions};
use rayon::prelude::*;

use super::data::{SessionData, check_overlap, run_scored};
use super::optimise::{DeOptions, DeResult, minimise, nelder_mead};
use super::progress::Progress;

/// How the measurement noises are parametrised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseModel {
    /// One gyro and one accelerometer noise for all three filters (the sensors are the
    /// same hardware): 6 parameters with the three process noises and the yaw noise.
    Shared,
    /// A gyro and an accelerometer noise per filter: 10 parameters.
    PerFilter,
}

/// log10 bounds of each parameter group (algorithm.md §4.7 defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Process noise σ_j, log10 rad/s^2.5.
    pub jerk: (f64, f64),
    /// Gyro noise, log10 rad/s.
    pub gyro: (f64, f64),
    /// Accelerometer noise, log10 m/s².
    pub acc: (f64, f64),
    /// Virtual yaw sensor noise, log10 rad.
    pub yaw: (f64, f64),
}

impl Default for Bounds {
    fn default() -> Self {
        Bounds {
            jerk: (0.0, 4.0),
            gyro: (-3.0, 0.0),
            acc: (-2.0, 1.0),
            yaw: (-2.5, 0.0),
        }
    }
}

impl Bounds {
    /// Sets one group from `NAME=LO:HI` (NAME: jerk, gyro, acc, yaw; log10 values).
    pub fn set(&mut self, spec: &str) -> Result<()> {
        let parse = || -> Option<(&str, f64, f64)> {
            let (name, range) = spec.split_once('=')?;
            let (lo, hi) = range.split_once(':')?;
            Some((
                name.trim(),
                lo.trim().parse().ok()?,
                hi.trim().parse().ok()?,
            ))
        };
        let Some((name, lo, hi)) = parse() else {
            bail!("--bound {spec:?}: expected NAME=LO:HI with log10 values, e.g. gyro=-3:0");
        };
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            bail!("--bound {spec:?}: need finite LO < HI");
        }
        let slot = match name {
            "jerk" => &mut self.jerk,
            "gyro" => &mut self.gyro,
            "acc" => &mut self.acc,
            "yaw" => &mut self.yaw,
            o => bail!("--bound {o:?}: expected jerk, gyro, acc or yaw"),
        };
        *slot = (lo, hi);
        Ok(())
    }
}

/// The search space: names, log10 bounds, and the map to and from [`Tuning`].
#[derive(Clone, Debug)]
pub struct Space {
    /// Parametrisation.
    pub model: NoiseModel,
    /// Parameter names.
    pub names: Vec<String>,
    /// Bound group of each parameter (`jerk`, `gyro`, `acc`, `yaw`).
    pub groups: Vec<&'static str>,
    /// Lower log10 bounds.
    pub lower: Vec<f64>,
    /// Upper log10 bounds.
    pub upper: Vec<f64>,
}

const FILTERS: [&str; 3] = ["ankle", "knee", "hip"];

impl Space {
    /// The space for a parametrisation and bounds.
    pub fn new(model: NoiseModel, b: &Bounds) -> Space {
        let mut s = Space {
            model,
            names: vec![],
            groups: vec![],
            lower: vec![],
            upper: vec![],
        };
        let mut add = |name: String, g: &'static str, (lo, hi): (f64, f64)| {
            s.names.push(name);
            s.groups.push(g);
            s.lower.push(lo);
            s.upper.push(hi);
        };
        for f in FILTERS {
            add(format!("sigma_jerk_{f}"), "jerk", b.jerk);
        }
        match model {
            NoiseModel::Shared => {
                add("sigma_gyro".into(), "gyro", b.gyro);
                add("sigma_acc".into(), "acc", b.acc);
            }
            NoiseModel::PerFilter => {
                for f in FILTERS {
                    add(format!("sigma_gyro_{f}"), "gyro", b.gyro);
                }
                for f in FILTERS {
                    add(format!("sigma_acc_{f}"), "acc", b.acc);
                }
            }
        }
        add("sigma_yaw".into(), "yaw", b.yaw);
        s
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.names.len()
    }

    /// The tuning at log10 point `x` (other fields from `base`).
    pub fn tuning(&self, x: &[f64], base: &Tuning) -> Tuning {
        let p = |v: f64| 10f64.powf(v);
        let mut t = *base;
        t.sigma_jerk = [p(x[0]), p(x[1]), p(x[2])];
        match self.model {
            NoiseModel::Shared => {
                t.sigma_gyro = [p(x[3]); 3];
                t.sigma_acc = [p(x[4]); 3];
                t.sigma_yaw = p(x[5]);
            }
            NoiseModel::PerFilter => {
                t.sigma_gyro = [p(x[3]), p(x[4]), p(x[5])];
                t.sigma_acc = [p(x[6]), p(x[7]), p(x[8])];
                t.sigma_yaw = p(x[9]);
            }
        }
        t
    }

    /// The log10 point of a tuning; with shared noises, the mean log10 (geometric mean)
    /// of the three filters' values.
    pub fn point(&self, t: &Tuning) -> Vec<f64> {
        let l = |v: &[f64; 3]| v.map(f64::log10);
        let mean = |v: &[f64; 3]| l(v).iter().sum::<f64>() / 3.0;
        let mut x = l(&t.sigma_jerk).to_vec();
        match self.model {
            NoiseModel::Shared => {
                x.push(mean(&t.sigma_gyro));
                x.push(mean(&t.sigma_acc));
            }
            NoiseModel::PerFilter => {
                x.extend(l(&t.sigma_gyro));
                x.extend(l(&t.sigma_acc));
            }
        }
        x.push(t.sigma_yaw.log10());
        x
    }

    /// Errors (one line) if `x` lies outside the bounds.
    pub fn check_inside(&self, x: &[f64], what: &str) -> Result<()> {
        for (k, &v) in x.iter().enumerate().take(self.dim()) {
            if !(v >= self.lower[k] && v <= self.upper[k]) {
                bail!(
                    "{what}: {} = {:.4} (log10 {:.3}) lies outside the log10 bounds [{}, {}] of group {:?} (--bound {}=LO:HI)",
                    self.names[k],
                    10f64.powf(v),
                    v,
                    self.lower[k],
                    self.upper[k],
                    self.groups[k],
                    self.groups[k]
                );
            }
        }
        Ok(())
    }
}

/// A session prepared for repeated evaluation.
pub struct Prepared {
    /// The session.
    pub data: SessionData,
    /// Its recipe: what `replay` runs by default, knee pre-pass already done (it does not
    /// depend on the tuning, which is replaced per evaluation).
    pub recipe: Recipe,
    /// Matched reference rows (independent of the tuning).
    pub n: usize,
    /// Estimator steps per run.
    pub steps: usize,
}

/// The objective over a set of sessions.
pub struct Objective {
    /// The sessions.
    pub sessions: Vec<Prepared>,
}

/// Frames between early-stop checks.
const CHECK_EVERY: usize = 400;

impl Objective {
    /// Prepares sessions: one run with `tuning` each (in parallel) to check that the
    /// reference overlaps the recording and to count the matched rows.
    pub fn new(data: Vec<SessionData>, tuning: Tuning) -> Result<Objective> {
        let sessions: Vec<Result<Prepared>> = data
            .into_par_iter()
            .map(|d| {
                let recipe = d.recipe(&RecipeOptions {
                    tuning,
                    ..RecipeOptions::default()
                });
                let (recipe, _) = imupose_pipeline::runner::prepare(&recipe, &d.samples);
                let mut steps = 0usize;
                let sums = run_scored(&recipe, &d, 1, |_| {
                    steps += 1;
                    false
                })
                .expect("not aborted");
                check_overlap(&sums, &d)?;
                Ok(Prepared {
                    n: sums.n,
                    steps,
                    recipe,
                    data: d,
                })
            })
            .collect();
        Ok(Objective {
            sessions: sessions.into_iter().collect::<Result<_>>()?,
        })
    }

    /// Estimator steps of one full evaluation (all sessions).
    pub fn steps(&self) -> usize {
        self.sessions.iter().map(|s| s.steps).sum()
    }

    /// RMS per angle (degrees), per session, for a tuning; sessions in parallel.
    pub fn per_session(&self, tuning: &Tuning) -> Vec<[f64; 7]> {
        self.sessions
            .par_iter()
            .map(|s| {
                let r = Recipe {
                    tuning: *tuning,
                    ..s.recipe
                };
                run_scored(&r, &s.data, 0, |_| false)
                    .expect("not aborted")
                    .rms(s.n)
            })
            .collect()
    }

    /// Mean RMS per angle over the sessions, degrees.
    pub fn per_angle(&self, tuning: &Tuning) -> [f64; 7] {
        let all = self.per_session(tuning);
        let mut m = [0.0; 7];
        for r in &all {
            for i in 0..7 {
                m[i] += r[i] / all.len() as f64;
            }
        }
        m
    }

    /// The objective J: mean over the sessions and the seven angles of the RMS error, deg.
    pub fn value(&self, tuning: &Tuning) -> f64 {
        self.per_angle(tuning).iter().sum::<f64>() / 7.0
    }

    /// Evaluates a batch of tunings over every session, all (tuning, session) pairs in
    /// parallel. With a threshold, the runs of a tuning stop as soon as the errors
    /// accumulated so far (a lower bound of the final J) reach it, and it gets `None`.
    /// Also returns the estimator steps actually run.
    pub fn batch(
        &self,
        tunings: &[Tuning],
        thresholds: &[Option<f64>],
    ) -> (Vec<Option<f64>>, usize) {
        let ns = self.sessions.len();
        let norm = 1.0 / (7.0 * ns as f64);
        let slots: Vec<AtomicU64> = (0..tunings.len() * ns).map(|_| AtomicU64::new(0)).collect();
        let dead: Vec<AtomicBool> = (0..tunings.len()).map(|_| AtomicBool::new(false)).collect();
        let steps = AtomicU64::new(0);
        let pairs: Vec<(usize, usize)> = (0..tunings.len())
            .flat_map(|t| (0..ns).map(move |s| (t, s)))
            .collect();
        let out: Vec<Option<f64>> = pairs
            .par_iter()
            .map(|&(t, s)| {
                let sess = &self.sessions[s];
                let r = Recipe {
                    tuning: tunings[t],
                    ..sess.recipe
                };
                let n = sess.n as f64;
                let mut frames = 0u64;
                let r = run_scored(&r, &sess.data, CHECK_EVERY, |sums| {
                    frames += CHECK_EVERY as u64;
                    let Some(th) = thresholds[t] else {
                        return false;
                    };
                    if dead[t].load(Ordering::Relaxed) {
                        return true;
                    }
                    let mine: f64 = sums.sse.iter().map(|e| (e / n).sqrt()).sum();
                    slots[t * ns + s].store(mine.to_bits(), Ordering::Relaxed);
                    let total: f64 = (0..ns)
                        .map(|k| f64::from_bits(slots[t * ns + k].load(Ordering::Relaxed)))
                        .sum();
                    if total * norm >= th {
                        dead[t].store(true, Ordering::Relaxed);
                        true
                    } else {
                        false
                    }
                });
                steps.fetch_add(
                    if r.is_some() {
                        sess.steps as u64
                    } else {
                        frames
                    },
                    Ordering::Relaxed,
                );
                r.map(|sums| sums.sse.iter().map(|e| (e / n).sqrt()).sum::<f64>())
            })
            .collect();
        let mut res = vec![Some(0.0); tunings.len()];
        for (k, &(t, _)) in pairs.iter().enumerate() {
            res[t] = match (res[t], out[k]) {
                (Some(a), Some(b)) => Some(a + b * norm),
                _ => None,
            };
        }
        (res, steps.load(Ordering::Relaxed) as usize)
    }
}

/// What [`search`] found: the optimiser's result, the polish folded in, and its cost.
pub struct Search {
    /// The best point and its objective, evaluations, generations, history.
    pub res: DeResult,
    /// The Nelder–Mead polish, when it ran: its evaluations and J before and after, deg.
    pub polish: Option<(usize, f64, f64)>,
    /// Estimator steps run in all (an evaluation stopped early runs fewer).
    pub steps_run: usize,
}

/// `imupose tune`'s search over `space` on `train`: differential evolution from `x0`
/// (`opts`), then, with `polish` > 0, a Nelder–Mead polish of that many evaluations from
/// its best point, kept when it improves; `bar` shows the progress.
pub fn search(
    train: &Objective,
    space: &Space,
    x0: &[f64],
    start_tuning: &Tuning,
    opts: &DeOptions,
    polish: usize,
    bar: &Mutex<Progress>,
) -> Search {
    let mut steps_run = 0usize;
    let mut res = minimise(
        &space.lower,
        &space.upper,
        Some(x0),
        opts,
        |points, thresholds| {
            let tunings: Vec<Tuning> = points
                .iter()
                .map(|x| space.tuning(x, start_tuning))
                .collect();
            let (v, steps) = train.batch(&tunings, thresholds);
            steps_run += steps;
            v
        },
        |done, best| {
            if let Ok(mut b) = bar.lock() {
                b.update(done, &format!("evals, best {best:.3} deg"));
            }
        },
    );
    let mut polished = None;
    if polish > 0 {
        let de = (res.evaluations, res.f);
        let mut done = res.evaluations;
        let mut best = res.f;
        let nm = nelder_mead(
            &space.lower,
            &space.upper,
            &res.x,
            res.f,
            0.05,
            polish,
            |points| {
                let tunings: Vec<Tuning> = points
                    .iter()
                    .map(|x| space.tuning(x, start_tuning))
                    .collect();
                let (v, steps) = train.batch(&tunings, &vec![None; tunings.len()]);
                steps_run += steps;
                done += v.len();
                let v: Vec<f64> = v.into_iter().map(|f| f.unwrap_or(f64::INFINITY)).collect();
                best = v.iter().cloned().fold(best, f64::min);
                if let Ok(mut b) = bar.lock() {
                    b.update(done, &format!("evals (polish), best {best:.3} deg"));
                }
                v
            },
        );
        polished = Some((nm.evaluations, de.1, nm.f));
        res.evaluations += nm.evaluations;
        if nm.f < res.f {
            res.x = nm.x;
            res.f = nm.f;
        }
        res.history.push((res.evaluations, res.f));
    }
    Search {
        res,
        polish: polished,
        steps_run,
    }
}
