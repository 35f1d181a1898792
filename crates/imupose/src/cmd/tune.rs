//! `imupose tune`: global optimisation of the filters' noise parameters (algorithm.md
//! §4.7) against reference angles on training sessions, with held-out sessions reported
//! separately.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use imupose_model::filters::Tuning;
use imupose_pipeline::types::ANGLE_NAMES;

use imupose_formats::tuning::{load_tuning, tuning_toml};
use imupose_offline::analysis::data::{PlacementSource, load_dirs};
use imupose_offline::analysis::optimise::DeOptions;
use imupose_offline::analysis::progress::Progress;
use imupose_offline::analysis::tune::{Bounds, NoiseModel, Objective, Search, Space, search};

/// Arguments of `imupose tune`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Training session directories (recording.csv, truth.csv, session.toml or
    /// session-true.toml, optional calibration.csv).
    #[arg(long, num_args = 0.., required = true)]
    pub train: Vec<PathBuf>,
    /// Held-out session directories, reported separately and never used by the search.
    #[arg(long, num_args = 0..)]
    pub holdout: Vec<PathBuf>,
    /// Output tuning file (what `imupose replay --tuning` reads).
    #[arg(long)]
    pub out: PathBuf,
    /// Placement given to the estimator: true (session-true.toml), calibration
    /// (session.toml + calibration.csv when present), nominal (session.toml alone).
    #[arg(long, value_enum, default_value = "calibration")]
    pub placement: PlacementSource,
    /// Measurement-noise parametrisation: shared (one gyro and one accelerometer noise,
    /// 6 parameters) or per-filter (10 parameters).
    #[arg(long, value_enum, default_value = "shared")]
    pub noise: NoiseModel,
    /// Evaluation budget (one evaluation = all training sessions once).
    #[arg(long, default_value_t = 2000)]
    pub budget: usize,
    /// Evaluations of the budget kept for a Nelder–Mead polish from the best point the
    /// differential evolution found (0: none) [default: 200, or half of --budget when
    /// that is less].
    #[arg(long)]
    pub polish: Option<usize>,
    /// Differential-evolution population size.
    #[arg(long, default_value_t = 20)]
    pub population: usize,
    /// Random seed of the search.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Stop early when the population's objective values span less than this, degrees.
    #[arg(long, default_value_t = 1e-3)]
    pub tol: f64,
    /// Log10 bounds of a parameter group, NAME=LO:HI with NAME jerk (rad/s^2.5), gyro
    /// (rad/s), acc (m/s²) or yaw (rad); defaults jerk=0:4 gyro=-3:0 acc=-2:1 yaw=-2.5:0.
    #[arg(long = "bound", value_name = "NAME=LO:HI")]
    pub bounds: Vec<String>,
    /// Start point and "before" reference: a tuning file (default: the built-in tuning).
    #[arg(long)]
    pub start: Option<PathBuf>,
}

/// The Nelder–Mead polish's share of `budget` evaluations: `--polish` when given (it
/// must leave at least one evaluation to the differential evolution), else 200, or half
/// of the budget when that is less (so that `--budget 20` alone works).
fn polish_evals(budget: usize, polish: Option<usize>) -> Result<usize> {
    match polish {
        Some(p) if p >= budget => bail!(
            "tune: --polish {p} must be below --budget {budget} (the differential evolution needs at least one evaluation)"
        ),
        Some(p) => Ok(p),
        None => Ok(200.min(budget / 2)),
    }
}

fn row(label: &str, v: &[f64; 7]) -> String {
    let mut s = format!("{label:<26}");
    for x in v {
        s.push_str(&format!(" {x:>7.2}"));
    }
    s.push_str(&format!(" {:>7.2}", v.iter().sum::<f64>() / 7.0));
    s
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    if args.train.is_empty() {
        bail!("tune: no training session directories given (--train DIR...)");
    }
    if args.budget == 0 {
        bail!("tune: --budget must be at least 1");
    }
    let polish = polish_evals(args.budget, args.polish)?;
    if !(args.tol.is_finite() && args.tol >= 0.0) {
        bail!("tune: --tol must be finite and ≥ 0");
    }
    let mut bounds = Bounds::default();
    for b in &args.bounds {
        bounds.set(b)?;
    }
    let start_tuning = match &args.start {
        Some(p) => load_tuning(p)?,
        None => Tuning::default(),
    };
    let space = Space::new(args.noise, &bounds);
    let x0 = space.point(&start_tuning);
    let what = match &args.start {
        Some(p) => format!("start point {}", p.display()),
        None => "start point (built-in tuning)".to_string(),
    };
    space.check_inside(&x0, &what)?;
    if let Some(d) = args.train.iter().find(|d| args.holdout.contains(d)) {
        bail!(
            "tune: {} is both a training and a held-out session",
            d.display()
        );
    }

    let t_load = Instant::now();
    let train = Objective::new(
        load_dirs(&args.train, args.placement, "tune --train")?,
        start_tuning,
    )?;
    let holdout = if args.holdout.is_empty() {
        None
    } else {
        Some(Objective::new(
            load_dirs(&args.holdout, args.placement, "tune --holdout")?,
            start_tuning,
        )?)
    };
    let load_s = t_load.elapsed().as_secs_f64();
    if args.placement == PlacementSource::Calibration {
        let with = |o: &Objective| {
            o.sessions
                .iter()
                .filter(|s| s.data.calibration.is_some())
                .count()
        };
        eprintln!(
            "tune: calibration protocol run on {}/{} training and {}/{} held-out sessions (the others use the nominal placement)",
            with(&train),
            train.sessions.len(),
            holdout.as_ref().map_or(0, with),
            holdout.as_ref().map_or(0, |h| h.sessions.len())
        );
    }
    let steps_per_eval = train.steps();
    eprintln!(
        "tune: {} training session(s), {} held-out, {} estimator steps per evaluation, placement {:?}, {} parameters ({}); loaded in {load_s:.1} s",
        train.sessions.len(),
        holdout.as_ref().map_or(0, |h| h.sessions.len()),
        steps_per_eval,
        args.placement,
        space.dim(),
        space.names.join(", ")
    );

    let before_train = train.per_angle(&start_tuning);
    let before_hold = holdout.as_ref().map(|h| h.per_angle(&start_tuning));

    let opts = DeOptions {
        budget: args.budget - polish,
        population: args.population,
        seed: args.seed,
        tol: args.tol,
        ..DeOptions::default()
    };
    let t_opt = Instant::now();
    let bar = Mutex::new(Progress::new("tune", args.budget));
    let Search {
        res,
        polish: polished,
        steps_run,
    } = search(&train, &space, &x0, &start_tuning, &opts, polish, &bar);
    let polish_note = polished
        .map(|(n, de_f, nm_f)| {
            format!("; Nelder–Mead polish: {n} evaluations, J {de_f:.4} -> {nm_f:.4} deg")
        })
        .unwrap_or_default();
    if let Ok(mut b) = bar.lock() {
        b.finish();
    }
    let opt_s = t_opt.elapsed().as_secs_f64();
    let best = space.tuning(&res.x, &start_tuning);
    let after_train = train.per_angle(&best);
    let after_hold = holdout.as_ref().map(|h| h.per_angle(&best));

    let full_equiv = steps_run as f64 / steps_per_eval.max(1) as f64;
    let comment = format!(
        "imupose tune: {} train / {} held-out sessions, placement {:?}, noise {:?}, seed {}, {} evaluations; train mean RMS {:.3} -> {:.3} deg{}",
        train.sessions.len(),
        holdout.as_ref().map_or(0, |h| h.sessions.len()),
        args.placement,
        args.noise,
        args.seed,
        res.evaluations,
        before_train.iter().sum::<f64>() / 7.0,
        after_train.iter().sum::<f64>() / 7.0,
        match (&before_hold, &after_hold) {
            (Some(b), Some(a)) => format!(
                ", held-out {:.3} -> {:.3} deg",
                b.iter().sum::<f64>() / 7.0,
                a.iter().sum::<f64>() / 7.0
            ),
            _ => String::new(),
        }
    );
    std::fs::write(&args.out, tuning_toml(&best, &comment))
        .with_context(|| format!("{}: cannot write tuning file", args.out.display()))?;

    println!(
        "search: {} evaluations in {:.1} s ({} stopped early; {:.0} full-evaluation equivalents of {} steps), {} generations{}",
        res.evaluations,
        opt_s,
        res.stopped,
        full_equiv,
        steps_per_eval,
        res.generations,
        if res.converged {
            ", converged"
        } else {
            ", budget used up"
        }
    );
    if !polish_note.is_empty() {
        println!("{}", polish_note.trim_start_matches("; "));
    }
    let mut marks = vec![];
    for m in [100usize, 250, 500, 1000, 1500, 2000, 3000, 5000] {
        if m >= res.evaluations {
            break;
        }
        if let Some(h) = res.history.iter().rev().find(|h| h.0 <= m) {
            marks.push(format!("{}: {:.4}", h.0, h.1));
        }
    }
    marks.push(format!("{}: {:.4}", res.evaluations, res.f));
    println!("best J (deg) after evaluations: {}", marks.join(", "));
    println!("best J = {:.4} deg at", res.f);
    for (k, name) in space.names.iter().enumerate() {
        println!(
            "  {name:<18} {:.4e} (log10 {:+.3})",
            10f64.powf(res.x[k]),
            res.x[k]
        );
    }
    println!("RMS error, degrees:");
    let mut head = format!("{:<26}", "");
    for n in ANGLE_NAMES {
        head.push_str(&format!(" {:>7}", &n[..n.len().min(7)]));
    }
    head.push_str(&format!(" {:>7}", "mean"));
    println!("{head}");
    println!("{}", row("train, before", &before_train));
    println!("{}", row("train, after", &after_train));
    if let (Some(b), Some(a)) = (&before_hold, &after_hold) {
        println!("{}", row("held-out, before", b));
        println!("{}", row("held-out, after", a));
    } else {
        println!("(no held-out sessions: the train figures are optimistic)");
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::polish_evals;

    #[test]
    fn a_small_budget_alone_works_and_an_explicit_polish_is_checked() {
        assert_eq!(polish_evals(2000, None).unwrap(), 200);
        assert_eq!(polish_evals(400, None).unwrap(), 200);
        assert_eq!(polish_evals(20, None).unwrap(), 10);
        assert_eq!(polish_evals(1, None).unwrap(), 0);
        assert_eq!(polish_evals(20, Some(0)).unwrap(), 0);
        let e = polish_evals(20, Some(20)).unwrap_err().to_string();
        assert!(e.contains("--polish 20 must be below --budget 20"), "{e}");
    }
}
