//! `imupose sensitivity` and `imupose tune`: the parameter mapping, the structural zeros of
//! the chained filters, the outputs, the optimiser, the early-stopped objective, and bad
//! input giving one-line errors.

#![allow(clippy::needless_range_loop)]

use imupose_testkit::{TestDir, assert_clean_failure, bin, temp_dir};
use std::path::Path;

use imupose_formats::recording::rms_errors;
use imupose_formats::tuning::load_tuning;
use imupose_model::anthropometrics::back_sensor_position;
use imupose_model::filters::Tuning;
use imupose_model::kinematics::Side;
use imupose_offline::analysis::data::{PlacementSource, load_dir, rms};
use imupose_offline::analysis::optimise::{DeOptions, minimise, nelder_mead};
use imupose_offline::analysis::progress::Progress;
use imupose_offline::analysis::sensitivity::{
    N_PARAMS, PARAMETERS, TiltTreatment, csv, eq1, markdown, mean_over_sessions, perturb,
    session_sensitivity, session_sensitivity_with, svg,
};
use imupose_offline::analysis::tune::{Bounds, NoiseModel, Objective, Space};
use imupose_offline::replay::{estimate, estimate_recipe, pipeline_config};
use imupose_sim::{SimConfig, SimSession};

/// A short simulated session (one squat) written as a session directory.
fn session_dir(name: &str, seed: u64, side: Side) -> TestDir {
    let d = temp_dir(name);
    let sim = SimSession::generate(&SimConfig {
        seed,
        side,
        squats: 1,
        standing_before: 2.5,
        standing_after: 1.0,
        ..SimConfig::default()
    });
    imupose_offline::simulate::write_session_dir(&sim, &d).unwrap();
    d
}

#[test]
fn perturbations_move_the_model_as_documented() {
    let d = session_dir("perturb", 3, Side::Right);
    let data = load_dir(&d, PlacementSource::True).unwrap();
    let (model, _) = data.session.leg_model(None);
    let m = data.session.measures;
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    // Every perturbation changes the model, and only one thing about it.
    for p in 0..N_PARAMS {
        for sign in [-1.0, 1.0] {
            assert_ne!(perturb(&model, &m, p, sign), model, "{}", PARAMETERS[p]);
        }
    }
    // tibia_sensor_to_knee: the sensor 5 % of L_Tib2knee nearer the ankle.
    let t = perturb(&model, &m, 0, 1.0);
    assert!(close(
        t.mounts[0].position.z,
        model.mounts[0].position.z - 0.05 * m.tibia_sensor_to_knee
    ));
    assert_eq!(t.tibia_length, model.tibia_length);
    // calf circumference: radial by ΔC/2π, not along the shank.
    let t = perturb(&model, &m, 1, 1.0);
    let dp = t.mounts[0].position - model.mounts[0].position;
    assert!(close(
        dp.norm(),
        0.05 * m.calf_circumference / std::f64::consts::TAU
    ));
    assert!(close(dp.z, 0.0));
    let radial =
        nalgebra::Vector3::new(model.mounts[0].position.x, model.mounts[0].position.y, 0.0);
    assert!(close(dp.normalize().dot(&radial.normalize()), 1.0));
    // tibia_length: knee and the tibia sensor (placed from the knee) move together.
    let t = perturb(&model, &m, 3, -1.0);
    assert!(close(t.tibia_length, 0.95 * model.tibia_length));
    assert!(close(
        t.tibia_length - t.mounts[0].position.z,
        model.tibia_length - model.mounts[0].position.z
    ));
    // offsets: 5 mm.
    let t = perturb(&model, &m, 5, 1.0);
    assert!(close(t.knee_offset[1] - model.knee_offset[1], 0.005));
    // thigh_length moves only the hip.
    let t = perturb(&model, &m, 9, 1.0);
    assert!(close(t.thigh_length, 1.05 * model.thigh_length));
    assert_eq!(t.mounts, model.mounts);
    // pelvic depth: the Harrington position's change.
    let t = perturb(&model, &m, 13, 1.0);
    let mut m2 = m;
    m2.pelvic_depth *= 1.05;
    let want = back_sensor_position(&m2, Side::Right) - back_sensor_position(&m, Side::Right);
    assert!((t.mounts[2].position - model.mounts[2].position - want).amax() < 1e-12);
    // orientations: a 4.5° rotation of that sensor only.
    for p in 15..24 {
        let t = perturb(&model, &m, p, 1.0);
        let k = (p - 15) / 3;
        let r = t.mounts[k].rotation * model.mounts[k].rotation.transpose();
        let angle = ((r.trace() - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees();
        assert!((angle - 4.5).abs() < 1e-9, "{}: {angle}", PARAMETERS[p]);
        for j in 0..3 {
            if j != k {
                assert_eq!(t.mounts[j], model.mounts[j]);
            }
        }
    }
}

#[test]
fn eq1_values() {
    assert_eq!(eq1(2.0, 2.0), 0.0);
    // a 5 % change of the error for a 5 % change of the parameter is 100 %.
    assert!((eq1(2.0, 2.1) - 100.0).abs() < 1e-9);
    assert!((eq1(2.0, 1.9) - 100.0).abs() < 1e-9);
    assert!((eq1(1.0, 1.5) - 1000.0).abs() < 1e-9);
}

/// The chained filters: parameters of a downstream sensor give exactly 0.0 on upstream
/// joints ([K] Table 2), and upstream parameters do reach downstream joints.
#[test]
fn structural_zeros_hold_exactly_on_both_legs() {
    for (name, seed, side) in [("zeros-r", 5, Side::Right), ("zeros-l", 6, Side::Left)] {
        let d = session_dir(name, seed, side);
        let data = load_dir(&d, PlacementSource::True).unwrap();
        let all: Vec<usize> = (0..N_PARAMS).collect();
        // (replay's default: the explicit orientations' tilt weighed against the posture)
        let r = session_sensitivity(&data, Tuning::default(), &all, TiltTreatment::Replay).unwrap();
        let idx = |n: &str| PARAMETERS.iter().position(|p| *p == n).unwrap();
        let thigh_and_back = [6, 7, 8, 9, 10, 11, 12, 13, 14, 18, 19, 20, 21, 22, 23];
        for &p in &thigh_and_back {
            for a in 0..3 {
                assert_eq!(r.s[p][a], 0.0, "{} on ankle angle {a}", PARAMETERS[p]);
                assert_eq!(r.perturbed_rms[p][0][a], r.nominal_rms[a]);
            }
        }
        for p in [9, 10, 11, 12, 13, 14, 21, 22, 23] {
            assert_eq!(r.s[p][3], 0.0, "{} on the knee", PARAMETERS[p]);
        }
        // Not everything is zero: the chain does propagate.
        assert!(r.s[idx("tibia_roll")][1] > 1.0);
        assert!(r.s[idx("tibia_roll")][5] > 1.0);
        assert!(r.s[idx("thigh_roll")][3] > 1.0);
        assert!(r.s[idx("thigh_roll")][4] > 1.0);
        assert!(r.s[idx("back_roll")][4..7].iter().any(|v| *v > 1.0));
        assert!(r.s[idx("thigh_sensor_to_knee")][3] > 0.0);
        // The same holds with full tilt alignment at quiet standing and with none, and the
        // three treatments differ.
        let sub = [idx("thigh_yaw"), idx("back_pitch"), idx("thigh_length")];
        let mut knee_yaw = Vec::new();
        for tilt in [
            TiltTreatment::Full,
            TiltTreatment::Off,
            TiltTreatment::Replay,
        ] {
            let r = session_sensitivity(&data, Tuning::default(), &sub, tilt).unwrap();
            for a in 0..3 {
                assert_eq!(r.s[sub[0]][a], 0.0, "{tilt:?}");
            }
            assert_eq!(r.s[sub[1]][3], 0.0, "{tilt:?}");
            assert_eq!(r.s[sub[2]][3], 0.0, "{tilt:?}");
            knee_yaw.push(r.s[sub[0]][3]);
        }
        // (a thigh turned about its flexion axis is a tilt: used as given it reaches the
        // knee one to one, aligned fully it is gone, weighed against the posture an explicit
        // orientation keeps part of it, σ_mount 1.15° against σ_posture 1°)
        eprintln!(
            "{name}: knee sensitivity to thigh_yaw full / as given / weighed {knee_yaw:.1?} %"
        );
        let [full, given, weighed] = knee_yaw[..] else {
            unreachable!()
        };
        assert!(
            3.0 * full < weighed && 3.0 * weighed < given,
            "{knee_yaw:?}"
        );
        let r = session_sensitivity(&data, Tuning::default(), &sub, TiltTreatment::Replay).unwrap();
        // The thigh's yaw (about its medio-lateral axis) is a tilt: the alignment removes it,
        // and what reached the knee was the frames before the first quiet standing (1.5 s),
        // which the provisional alignment on the first still half second now covers too.
        // Without it (`early_tilt: false`), replay's default recipe (and so sensitivity's)
        // lets a thigh-yaw error reach the knee; the opt-in knee pre-pass (`replay
        // --knee-axis`), whose model is tilt-aligned from the first frame, lessens it.
        let r0 = session_sensitivity_with(
            &data,
            &imupose_pipeline::RecipeOptions::default(),
            &sub,
            TiltTreatment::Replay,
        )
        .unwrap();
        assert_eq!(r0.s, r.s, "sensitivity runs replay's default recipe");
        let late = imupose_pipeline::RecipeOptions {
            early_tilt: false,
            ..Default::default()
        };
        let r0_late = session_sensitivity_with(&data, &late, &sub, TiltTreatment::Replay).unwrap();
        eprintln!(
            "{name}: knee sensitivity to thigh_yaw {:.2} % with the provisional alignment, {:.2} % without",
            r0.s[sub[0]][3], r0_late.s[sub[0]][3]
        );
        assert!(r0.s[sub[0]][3] < r0_late.s[sub[0]][3]);
        let r0 = r0_late;
        assert!(r0.s[sub[0]][3] > 1.0, "{}", r0.s[sub[0]][3]);
        let knee = imupose_pipeline::RecipeOptions {
            knee_axis: true,
            ..late
        };
        let r1 = session_sensitivity_with(&data, &knee, &sub, TiltTreatment::Replay).unwrap();
        eprintln!(
            "{name}: knee sensitivity to thigh_yaw {:.2} % with the knee pre-pass, {:.2} % without",
            r1.s[sub[0]][3], r0.s[sub[0]][3]
        );
        assert!(r1.s[sub[0]][3] < r0.s[sub[0]][3]);

        // Outputs.
        let (mean, delta) = mean_over_sessions(&[r]);
        let text = csv(&mean);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 25);
        assert!(lines[0].starts_with("parameter,ankle_internal_rotation,"));
        for (p, l) in lines[1..].iter().enumerate() {
            assert!(l.starts_with(&format!("{},", PARAMETERS[p])));
            assert_eq!(l.split(',').count(), 8);
        }
        let md = markdown(&mean, &delta, "test");
        assert!(md.contains("Table 2") && md.contains("Table 3") && md.contains("Ankle average"));
        let pic = svg(&mean, "t");
        assert!(pic.starts_with("<svg") && pic.trim_end().ends_with("</svg>"));
        for p in PARAMETERS {
            assert!(pic.contains(p));
        }
    }
}

#[test]
fn streaming_errors_match_rms_errors_and_stop_early() {
    let d = session_dir("stream", 7, Side::Left);
    let data = load_dir(&d, PlacementSource::Calibration).unwrap();
    assert!(data.calibration.is_some());
    // the scored run is the recipe it is given: replay's default (no knee stage) ...
    let default = data.recipe(&imupose_pipeline::RecipeOptions::default());
    assert_eq!(default.knee_stage, imupose_pipeline::KneeStage::Off);
    // ... or, here, replay --knee-axis, knee pre-pass included
    let recipe = data.recipe(&imupose_pipeline::RecipeOptions {
        knee_axis: true,
        ..Default::default()
    });
    assert_eq!(recipe.knee_stage, imupose_pipeline::KneeStage::PrePass);
    let a = rms(&recipe, &data).unwrap();
    let (b, _) = rms_errors(&estimate_recipe(&recipe, &data.samples), &data.truth, 0.5).unwrap();
    let cfg = pipeline_config(&data.session, data.calibration.as_ref(), Tuning::default());
    let (c, _) = rms_errors(&estimate(cfg, &data.samples), &data.truth, 0.5).unwrap();
    assert_ne!(b, c, "the knee stage changes the estimate");
    for i in 0..7 {
        assert!((a[i] - b[i]).abs() < 1e-9, "{a:?} {b:?}");
    }
    // tune's objective scores replay's default recipe
    let a0 = rms(&default, &data).unwrap();
    let obj = Objective::new(vec![data], Tuning::default()).unwrap();
    let t = Tuning::default();
    let j = obj.value(&t);
    assert!((j - a0.iter().sum::<f64>() / 7.0).abs() < 1e-9);
    let other = Tuning {
        sigma_yaw: 0.5,
        ..t
    };
    let (v, steps) = obj.batch(&[t, other, t], &[None, Some(1e9), Some(0.0)]);
    assert!((v[0].unwrap() - j).abs() < 1e-9);
    assert!((v[1].unwrap() - obj.value(&other)).abs() < 1e-9);
    assert_eq!(v[2], None, "a threshold of 0 stops the run");
    assert!(
        steps < 3 * obj.steps(),
        "the stopped run did not run to the end"
    );
}

fn rosenbrock(x: &[f64]) -> f64 {
    x.windows(2)
        .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
        .sum()
}

#[test]
fn differential_evolution_finds_minima_and_early_stopping_changes_nothing() {
    let lo = vec![-2.0; 4];
    let hi = vec![2.0; 4];
    let sphere = |x: &[f64]| x.iter().map(|v| (v - 0.7).powi(2)).sum::<f64>();
    let opts = DeOptions {
        budget: 3000,
        population: 20,
        seed: 3,
        tol: 1e-12,
        ..DeOptions::default()
    };
    let full = |f: &dyn Fn(&[f64]) -> f64| {
        minimise(
            &lo,
            &hi,
            Some(&[0.0; 4]),
            &opts,
            |p, _| p.iter().map(|x| Some(f(x))).collect(),
            |_, _| {},
        )
    };
    let r = full(&sphere);
    assert!(r.f < 1e-6, "{r:?}");
    assert!(r.x.iter().all(|v| (v - 0.7).abs() < 1e-2));
    // Rosenbrock's curved valley: a run may converge early on its floor (seed 3 of rand's
    // StdRng does, at 0.71); most seeds must reach the minimum
    let reached: Vec<f64> = (0..12u64)
        .map(|seed| {
            let o = DeOptions {
                seed,
                ..opts.clone()
            };
            minimise(
                &lo,
                &hi,
                Some(&[0.0; 4]),
                &o,
                |p, _| p.iter().map(|x| Some(rosenbrock(x))).collect(),
                |_, _| {},
            )
            .f
        })
        .collect();
    assert!(
        reached.iter().filter(|f| **f < 1e-2).count() >= 9,
        "rosenbrock from 12 seeds: {reached:?}"
    );
    let r = full(&rosenbrock);
    // Returning None for a trial no better than its threshold gives the same search.
    let stopped = minimise(
        &lo,
        &hi,
        Some(&[0.0; 4]),
        &opts,
        |p, th| {
            p.iter()
                .zip(th)
                .map(|(x, t)| {
                    let v = rosenbrock(x);
                    match t {
                        Some(t) if v >= *t => None,
                        _ => Some(v),
                    }
                })
                .collect()
        },
        |_, _| {},
    );
    assert_eq!(stopped.x, r.x);
    assert_eq!(stopped.f, r.f);
    assert!(stopped.stopped > 0);
    // Bounds are respected and the budget is not exceeded.
    let r = minimise(
        &[1.0, 1.0],
        &[2.0, 3.0],
        None,
        &DeOptions {
            budget: 200,
            ..opts.clone()
        },
        |p, _| {
            p.iter()
                .map(|x| {
                    assert!(x[0] >= 1.0 && x[0] <= 2.0 && x[1] >= 1.0 && x[1] <= 3.0);
                    Some(x[0] + x[1])
                })
                .collect()
        },
        |_, _| {},
    );
    assert!(r.evaluations <= 200);
    assert!(r.f < 2.05);
}

#[test]
fn nelder_mead_polishes_inside_the_box() {
    let batch = |f: fn(&[f64]) -> f64| move |p: &[Vec<f64>]| p.iter().map(|x| f(x)).collect();
    let r = nelder_mead(
        &[-2.0; 2],
        &[2.0; 2],
        &[-1.0, 1.0],
        rosenbrock(&[-1.0, 1.0]),
        0.1,
        600,
        batch(rosenbrock),
    );
    assert!(r.f < 1e-4 && r.evaluations <= 600, "{r:?}");
    assert!(
        (r.x[0] - 1.0).abs() < 0.02 && (r.x[1] - 1.0).abs() < 0.04,
        "{r:?}"
    );
    // An optimum outside the box ends on its bound.
    let f = |x: &[f64]| (x[0] - 3.0).powi(2) + (x[1] + 0.5).powi(2);
    let r = nelder_mead(
        &[0.0, -1.0],
        &[2.0, 1.0],
        &[0.5, 0.5],
        f(&[0.5, 0.5]),
        0.1,
        300,
        batch(f),
    );
    assert!(
        (r.x[0] - 2.0).abs() < 1e-3 && (r.x[1] + 0.5).abs() < 1e-2,
        "{r:?}"
    );
    // Never worse than the start, never over budget.
    let r = nelder_mead(
        &[0.0, -1.0],
        &[2.0, 1.0],
        &[2.0, -0.5],
        f(&[2.0, -0.5]),
        0.1,
        5,
        batch(f),
    );
    assert!(r.f <= f(&[2.0, -0.5]) && r.evaluations <= 5);
}

#[test]
fn space_round_trip_and_bounds() {
    let b = Bounds::default();
    for model in [NoiseModel::Shared, NoiseModel::PerFilter] {
        let s = Space::new(model, &b);
        assert_eq!(s.dim(), if model == NoiseModel::Shared { 6 } else { 10 });
        let t = Tuning {
            sigma_gyro: [0.1; 3],
            sigma_acc: [1.0; 3],
            ..Tuning::default()
        };
        let back = s.tuning(&s.point(&t), &Tuning::default());
        assert!((back.sigma_jerk[1] - t.sigma_jerk[1]).abs() < 1e-9);
        assert!((back.sigma_gyro[2] - 0.1).abs() < 1e-12);
        assert!((back.sigma_yaw - t.sigma_yaw).abs() < 1e-12);
        s.check_inside(&s.point(&Tuning::default()), "start")
            .unwrap();
    }
    let mut b = Bounds::default();
    b.set("gyro=-0.5:0").unwrap();
    let s = Space::new(NoiseModel::Shared, &b);
    let e = s
        .check_inside(&s.point(&Tuning::default()), "start point")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("sigma_gyro") && e.contains("outside") && e.contains("--bound gyro"),
        "{e}"
    );
    for bad in ["gyro", "gyro=1:0", "spin=0:1", "acc=a:b"] {
        assert!(b.set(bad).is_err(), "{bad}");
    }
}

#[test]
fn progress_line_shows_an_eta() {
    let p = Progress::new("tune", 100);
    let l = p.line(25, "evals", std::time::Duration::from_secs(10));
    assert!(l.contains("25/100") && l.contains("ETA 0:30"), "{l}");
    let l = p.line(100, "", std::time::Duration::from_secs(10));
    assert!(l.contains("10.0 s"), "{l}");
}

#[test]
fn tune_end_to_end_writes_a_tuning_file_replay_accepts() {
    let train = session_dir("tune-train", 8, Side::Right);
    let hold = session_dir("tune-hold", 9, Side::Left);
    let out_dir = temp_dir("tune-out");
    let out_file = out_dir.join("tuning.toml");
    let out = bin()
        .args(["tune", "--train"])
        .arg(&train)
        .arg("--holdout")
        .arg(&hold)
        .arg("--out")
        .arg(&out_file)
        .args([
            "--budget",
            "16",
            "--polish",
            "8",
            "--population",
            "4",
            "--seed",
            "2",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("train, before") && stdout.contains("held-out, after"),
        "{stdout}"
    );
    let t = load_tuning(&out_file).unwrap();
    assert!(t.sigma_yaw >= 10f64.powf(-2.5) && t.sigma_yaw <= 1.0);
    assert!(t.sigma_jerk.iter().all(|v| (1.0..=1e4).contains(v)));
    // replay reads it.
    let angles = out_dir.join("angles.csv");
    let r = bin()
        .arg("replay")
        .arg(train.join("recording.csv"))
        .arg("--session")
        .arg(train.join("session.toml"))
        .arg("--tuning")
        .arg(&out_file)
        .arg("--out")
        .arg(&angles)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
}

#[test]
fn sensitivity_cli_writes_the_three_outputs() {
    let d = session_dir("sens-cli", 10, Side::Right);
    let out_dir = temp_dir("sens-out");
    let out = bin()
        .arg("sensitivity")
        .arg(&d)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["sensitivity.csv", "sensitivity.md", "sensitivity.svg"] {
        let text = std::fs::read_to_string(out_dir.join(f)).unwrap();
        assert!(text.len() > 500, "{f}");
    }
    // The three tilt treatments give three different studies, each saying which it is;
    // two at once are refused.
    let mut tables = Vec::new();
    for (flag, says) in [
        (None, "weighed against the standing posture"),
        (Some("--align-tilt"), "`--align-tilt`"),
        (Some("--as-given"), "`--as-given`"),
    ] {
        let o = temp_dir("sens-tilt");
        let mut c = bin();
        c.arg("sensitivity").arg(&d).arg("--out").arg(&o);
        c.args(flag);
        let out = c.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let md = std::fs::read_to_string(o.join("sensitivity.md")).unwrap();
        assert!(md.contains(says), "{flag:?}: {}", &md[..300.min(md.len())]);
        // (the heat map's title says it too)
        let pic = std::fs::read_to_string(o.join("sensitivity.svg")).unwrap();
        let named = match flag {
            None => "as replay does",
            Some(f) => f,
        };
        assert!(
            pic.contains(named),
            "{flag:?}: the heat map does not say {named:?}"
        );
        tables.push(std::fs::read_to_string(o.join("sensitivity.csv")).unwrap());
    }
    assert!(tables[0] != tables[1] && tables[1] != tables[2] && tables[0] != tables[2]);
    let out = bin()
        .args(["sensitivity", "--align-tilt", "--as-given", "--out"])
        .arg(temp_dir("sens-both"))
        .arg(&d)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--as-given") && !err.contains("panicked"),
        "{err}"
    );
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

#[test]
fn bad_input_gives_one_line_errors() {
    let good = session_dir("bad-good", 11, Side::Right);
    let out_dir = temp_dir("bad-out");
    let sens = |dirs: &[&Path]| {
        let mut c = bin();
        c.arg("sensitivity");
        for d in dirs {
            c.arg(d);
        }
        c.arg("--out").arg(&out_dir).output().unwrap()
    };
    // Empty DIR list.
    assert_clean_failure(&sens(&[]), &["no session directories"]);
    let out = bin()
        .args(["tune", "--train", "--out"])
        .arg(out_dir.join("t.toml"))
        .output()
        .unwrap();
    assert_clean_failure(&out, &["no training session directories"]);
    // No reference angles.
    let no_truth = temp_dir("bad-no-truth");
    copy_dir(&good, &no_truth);
    std::fs::remove_file(no_truth.join("truth.csv")).unwrap();
    assert_clean_failure(&sens(&[&no_truth]), &["truth.csv", "reference angles"]);
    let out = bin()
        .arg("tune")
        .arg("--train")
        .arg(&no_truth)
        .arg("--out")
        .arg(out_dir.join("t.toml"))
        .output()
        .unwrap();
    assert_clean_failure(&out, &["truth.csv"]);
    // Truth and recording not overlapping in time.
    let shifted = temp_dir("bad-shifted");
    copy_dir(&good, &shifted);
    let truth = std::fs::read_to_string(good.join("truth.csv")).unwrap();
    let moved: String = truth
        .lines()
        .map(|l| match l.split_once(',') {
            Some((t, rest)) if t.parse::<f64>().is_ok() => {
                format!("{:.6},{rest}\n", t.parse::<f64>().unwrap() + 1000.0)
            }
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(shifted.join("truth.csv"), moved).unwrap();
    assert_clean_failure(&sens(&[&shifted]), &["do not overlap"]);
    // Truth on a different time grid (half a sample period off): nothing matches.
    let offgrid = temp_dir("bad-offgrid");
    copy_dir(&good, &offgrid);
    let moved: String = truth
        .lines()
        .map(|l| match l.split_once(',') {
            Some((t, rest)) if t.parse::<f64>().is_ok() => {
                format!("{:.6},{rest}\n", t.parse::<f64>().unwrap() + 0.0025)
            }
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(offgrid.join("truth.csv"), moved).unwrap();
    assert_clean_failure(&sens(&[&offgrid]), &["match truth.csv", "do not overlap"]);
    // Bounds that exclude the start point.
    let out = bin()
        .arg("tune")
        .arg("--train")
        .arg(&good)
        .arg("--out")
        .arg(out_dir.join("t.toml"))
        .args(["--bound", "yaw=-2.5:-1.5"])
        .output()
        .unwrap();
    assert_clean_failure(&out, &["sigma_yaw", "outside", "--bound yaw"]);
    let out = bin()
        .arg("tune")
        .arg("--train")
        .arg(&good)
        .arg("--out")
        .arg(out_dir.join("t.toml"))
        .args(["--bound", "yaw=0:-1"])
        .output()
        .unwrap();
    assert_clean_failure(&out, &["--bound", "LO < HI"]);
    // A directory that is not there.
    assert_clean_failure(
        &sens(&[Path::new("/nonexistent/session")]),
        &["/nonexistent/session"],
    );
    assert!(!out_dir.join("t.toml").exists());
}
