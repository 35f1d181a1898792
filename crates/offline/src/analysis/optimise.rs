//! Bounded global minimisation by differential evolution (DE/current-to-best/1/bin with
//! dithered F, Latin-hypercube start population seeded with the start point).
//!
//! Selection is one-to-one (a trial replaces its target only if strictly better), so a
//! trial's evaluation may stop as soon as it is known to be no better than its target: the
//! objective function receives that threshold and may return `None` ("not below it"). This
//! changes no decision of the algorithm, only its cost.

use rand::{RngExt, SeedableRng, rngs::StdRng};

/// The generator of a run: rand's `StdRng` seeded from [`DeOptions::seed`] (as the
/// simulator's), so a seed gives the same run on every platform for a given rand release.
fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// Options of [`minimise`].
#[derive(Clone, Debug)]
pub struct DeOptions {
    /// Maximum number of objective evaluations (stopped ones included).
    pub budget: usize,
    /// Population size (at least 4).
    pub population: usize,
    /// Seed.
    pub seed: u64,
    /// Crossover probability.
    pub cr: f64,
    /// Range of the dithered differential weight F (drawn per generation).
    pub f_range: (f64, f64),
    /// Stop when the population's objective values span less than this (objective units).
    pub tol: f64,
}

impl Default for DeOptions {
    fn default() -> Self {
        DeOptions {
            budget: 2000,
            population: 20,
            seed: 1,
            cr: 0.9,
            f_range: (0.5, 0.9),
            tol: 1e-3,
        }
    }
}

/// Outcome of [`minimise`].
#[derive(Clone, Debug)]
pub struct DeResult {
    /// Best point found.
    pub x: Vec<f64>,
    /// Its objective value.
    pub f: f64,
    /// Evaluations used.
    pub evaluations: usize,
    /// Evaluations that were stopped early (known not to improve on their target).
    pub stopped: usize,
    /// Generations completed.
    pub generations: usize,
    /// (evaluations so far, best value) after the start population and each generation.
    pub history: Vec<(usize, f64)>,
    /// Whether the tolerance was reached before the budget.
    pub converged: bool,
}

/// Minimises over the box `[lower, upper]`. `eval(points, thresholds)` evaluates a batch
/// (in parallel if it likes): for each point `Some(f)`, or `None` when a threshold is
/// given and `f` is known to be ≥ it. `start`, if given, joins the start population.
/// `progress(evaluations, best)` is called after each batch.
pub fn minimise(
    lower: &[f64],
    upper: &[f64],
    start: Option<&[f64]>,
    opts: &DeOptions,
    mut eval: impl FnMut(&[Vec<f64>], &[Option<f64>]) -> Vec<Option<f64>>,
    mut progress: impl FnMut(usize, f64),
) -> DeResult {
    let d = lower.len();
    let np = opts.population.max(4).min(opts.budget.max(4));
    let mut rng = rng(opts.seed);
    // Latin hypercube.
    let mut pop: Vec<Vec<f64>> = vec![vec![0.0; d]; np];
    for k in 0..d {
        let mut perm: Vec<usize> = (0..np).collect();
        for i in (1..np).rev() {
            perm.swap(i, rng.random_range(0..i + 1));
        }
        for i in 0..np {
            let u = (perm[i] as f64 + rng.random::<f64>()) / np as f64;
            pop[i][k] = lower[k] + u * (upper[k] - lower[k]);
        }
    }
    if let Some(s) = start {
        pop[0] = s.to_vec();
    }
    let fit: Vec<f64> = eval(&pop, &vec![None; np])
        .into_iter()
        .map(|f| f.unwrap_or(f64::INFINITY))
        .collect();
    let mut fit = fit;
    let mut evaluations = np;
    let mut stopped = 0;
    let best_of = |fit: &[f64]| {
        (0..fit.len())
            .min_by(|&a, &b| fit[a].total_cmp(&fit[b]))
            .unwrap_or(0)
    };
    let mut best = best_of(&fit);
    let mut history = vec![(evaluations, fit[best])];
    progress(evaluations, fit[best]);
    let mut generations = 0;
    let mut converged = false;
    while evaluations < opts.budget {
        let span = fit.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - fit[best];
        if span < opts.tol {
            converged = true;
            break;
        }
        let n = np.min(opts.budget - evaluations);
        let f = opts.f_range.0 + rng.random::<f64>() * (opts.f_range.1 - opts.f_range.0);
        let mut trials = Vec::with_capacity(n);
        let targets: Vec<usize> = (0..n).collect();
        for &i in &targets {
            let (mut r1, mut r2) = (rng.random_range(0..np), rng.random_range(0..np));
            while r1 == i {
                r1 = rng.random_range(0..np);
            }
            while r2 == i || r2 == r1 {
                r2 = rng.random_range(0..np);
            }
            let jr = rng.random_range(0..d);
            let x = &pop[i];
            let trial: Vec<f64> = (0..d)
                .map(|k| {
                    if k == jr || rng.random::<f64>() < opts.cr {
                        let v = x[k] + f * (pop[best][k] - x[k]) + f * (pop[r1][k] - pop[r2][k]);
                        // Out of the box: halfway between the parent and the violated bound.
                        if v < lower[k] {
                            0.5 * (x[k] + lower[k])
                        } else if v > upper[k] {
                            0.5 * (x[k] + upper[k])
                        } else {
                            v
                        }
                    } else {
                        x[k]
                    }
                })
                .collect();
            trials.push(trial);
        }
        let thresholds: Vec<Option<f64>> = targets.iter().map(|&i| Some(fit[i])).collect();
        let res = eval(&trials, &thresholds);
        evaluations += n;
        for (k, r) in res.into_iter().enumerate() {
            match r {
                Some(v) if v < fit[targets[k]] => {
                    pop[targets[k]] = trials[k].clone();
                    fit[targets[k]] = v;
                }
                Some(_) => {}
                None => stopped += 1,
            }
        }
        best = best_of(&fit);
        generations += 1;
        history.push((evaluations, fit[best]));
        progress(evaluations, fit[best]);
    }
    DeResult {
        x: pop[best].clone(),
        f: fit[best],
        evaluations,
        stopped,
        generations,
        history,
        converged,
    }
}

/// Outcome of [`nelder_mead`].
#[derive(Clone, Debug)]
pub struct NmResult {
    /// Best point.
    pub x: Vec<f64>,
    /// Its objective value.
    pub f: f64,
    /// Evaluations used.
    pub evaluations: usize,
}

/// Local polish by Nelder–Mead in the box `[lower, upper]` (points clamped to it), from
/// `x0` with value `f0`, initial simplex steps of `step` × the box width, at most `budget`
/// evaluations. `eval` evaluates a batch (the initial simplex and shrinks are batches).
/// Clamping can flatten the simplex against a bound, so when a simplex has collapsed it
/// restarts around the best point, as long as restarts improve and budget is left.
pub fn nelder_mead(
    lower: &[f64],
    upper: &[f64],
    x0: &[f64],
    f0: f64,
    step: f64,
    budget: usize,
    mut eval: impl FnMut(&[Vec<f64>]) -> Vec<f64>,
) -> NmResult {
    let d = x0.len();
    let clamp = |x: Vec<f64>| -> Vec<f64> {
        x.into_iter()
            .enumerate()
            .map(|(k, v)| v.clamp(lower[k], upper[k]))
            .collect()
    };
    let mut evaluations = 0;
    let mut best_x = x0.to_vec();
    let mut best_f = f0;
    while evaluations + d < budget {
        let start_f = best_f;
        let mut simplex: Vec<Vec<f64>> = vec![best_x.clone()];
        for k in 0..d {
            let mut v = best_x.clone();
            let h = step * (upper[k] - lower[k]);
            v[k] = if v[k] + h <= upper[k] {
                v[k] + h
            } else {
                v[k] - h
            };
            simplex.push(clamp(v));
        }
        let mut fs = vec![best_f];
        fs.extend(eval(&simplex[1..]));
        evaluations += d;
        while evaluations < budget {
            let mut order: Vec<usize> = (0..=d).collect();
            order.sort_by(|&a, &b| fs[a].total_cmp(&fs[b]));
            simplex = order.iter().map(|&i| simplex[i].clone()).collect();
            fs = order.iter().map(|&i| fs[i]).collect();
            if fs[d] - fs[0] < 1e-6 {
                break;
            }
            let centroid: Vec<f64> = (0..d)
                .map(|k| simplex[..d].iter().map(|p| p[k]).sum::<f64>() / d as f64)
                .collect();
            let along = |t: f64| -> Vec<f64> {
                clamp(
                    (0..d)
                        .map(|k| centroid[k] + t * (simplex[d][k] - centroid[k]))
                        .collect(),
                )
            };
            let xr = along(-1.0);
            let fr = eval(std::slice::from_ref(&xr))[0];
            evaluations += 1;
            if fr < fs[0] && evaluations < budget {
                let xe = along(-2.0);
                let fe = eval(std::slice::from_ref(&xe))[0];
                evaluations += 1;
                if fe < fr {
                    simplex[d] = xe;
                    fs[d] = fe;
                } else {
                    simplex[d] = xr;
                    fs[d] = fr;
                }
                continue;
            }
            if fr < fs[d - 1] {
                simplex[d] = xr;
                fs[d] = fr;
                continue;
            }
            if evaluations >= budget {
                break;
            }
            let xc = if fr < fs[d] { along(-0.5) } else { along(0.5) };
            let fc = eval(std::slice::from_ref(&xc))[0];
            evaluations += 1;
            if fc < fs[d].min(fr) {
                simplex[d] = xc;
                fs[d] = fc;
                continue;
            }
            // Shrink towards the best.
            if evaluations + d > budget {
                break;
            }
            let best = simplex[0].clone();
            let shrunk: Vec<Vec<f64>> = simplex[1..]
                .iter()
                .map(|p| (0..d).map(|k| best[k] + 0.5 * (p[k] - best[k])).collect())
                .collect();
            let fsh = eval(&shrunk);
            evaluations += d;
            for (i, (p, f)) in shrunk.into_iter().zip(fsh).enumerate() {
                simplex[i + 1] = p;
                fs[i + 1] = f;
            }
        }
        let b = (0..=d)
            .min_by(|&a, &b| fs[a].total_cmp(&fs[b]))
            .unwrap_or(0);
        if fs[b] < best_f {
            best_f = fs[b];
            best_x = simplex[b].clone();
        }
        if start_f - best_f < 1e-9 {
            break;
        }
    }
    NmResult {
        x: best_x,
        f: best_f,
        evaluations,
    }
}
