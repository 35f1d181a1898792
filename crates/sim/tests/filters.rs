//! The filter chain against the simulator: tracking of exact signals on both legs, with a
//! hinge, an oblique axis, and a knee with coupled secondary rotations.

use imupose_model::filters::{FilterChain, KneeModel, Measurement, Tuning};
use imupose_model::kinematics::{Side, contract_angles, sensor_signals};
use imupose_sim::{KneeCoupling, Misplacement, SensorErrors, SimConfig, SimSession};
use nalgebra::Vector3;

/// Runs the chain on exact signals at 200 Hz from a noise-free session and returns RMS
/// error per angle, degrees.
fn rms_on_exact_signals(side: Side, knee_axis_tilt: f64, knee: KneeCoupling) -> [f64; 7] {
    let cfg = SimConfig {
        side,
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        knee_axis_tilt,
        knee_axis_turn: 0.5 * knee_axis_tilt,
        knee,
        ..SimConfig::default()
    };
    let s = SimSession::generate(&cfg);
    // The virtual yaw sensor assumes a pelvis that does not turn, which the simulated
    // motion does not obey exactly; switch it off to test tracking alone.
    let tuning = Tuning {
        sigma_yaw: 10.0,
        sigma_yaw_moving: 10.0,
        // the coupling prior as the simulated knee has it: this tests tracking
        knee_ir_gain: knee.ir_gain,
        ..Tuning::default()
    };
    let mut f = FilterChain::new(s.model, tuning);
    // Rotations about the vertical are unobservable at rest: start from the true pose.
    f.reset(&s.joint_state_at(0.0).q);
    let mut sum = [0.0; 7];
    let mut n = 0.0;
    for (i, (t, truth)) in s.truth.iter().enumerate() {
        let mut m = Measurement {
            gyro: [Vector3::zeros(); 3],
            accel: [Vector3::zeros(); 3],
            fresh: [true; 3],
        };
        for k in 0..3 {
            let (g, a) = exact(&s, k, *t);
            m.gyro[k] = g;
            m.accel[k] = a;
        }
        f.step(&m);
        if i > 100 {
            let est = contract_angles(&s.model, &f.state()).0;
            for j in 0..7 {
                sum[j] += (est[j] - truth[j]).powi(2);
            }
            n += 1.0;
        }
    }
    sum.map(|v| (v / n).sqrt().to_degrees())
}

fn exact(s: &SimSession, k: usize, t: f64) -> (Vector3<f64>, Vector3<f64>) {
    let js = s.joint_state_at(t);
    let sig = sensor_signals(&s.model, &js)[k];
    (sig.gyro, sig.accel)
}

#[test]
fn chain_tracks_exact_signals_closely_on_both_legs() {
    for (side, tilt, knee) in [
        (Side::Right, 0.0, KneeCoupling::NONE),
        (Side::Left, 0.0, KneeCoupling::NONE),
        (Side::Right, 0.15, KneeCoupling::NONE),
        (Side::Left, -0.15, KneeCoupling::NONE),
        (Side::Right, 0.05, KneeCoupling::WALKER),
        (Side::Left, -0.05, KneeCoupling::WALKER),
    ] {
        let rms = rms_on_exact_signals(side, tilt, knee);
        println!("{side:?} tilt {tilt} knee {}: {rms:.3?}", knee.ir_gain);
        for (j, r) in rms.iter().enumerate() {
            assert!(
                *r < // rotations about the vertical are gyro-only (yaw sensor off here)
                if j == 0 || j == 6 { 0.4 } else { 0.2 },
                "{side:?} angle {j}: rms {r:.3}° ({rms:?})"
            );
        }
    }
}

/// The knee filter's secondary states on a screw-home knee (Walker's coupling, exact
/// signals, both legs): with the literature's coupling prior the tibial rotation is tracked
/// and the hip keeps its internal rotation; a hinge knee filter puts the knee's rotation
/// into the hip.
#[test]
fn secondary_knee_states_track_a_screw_home_knee() {
    for side in [Side::Right, Side::Left] {
        let mut hip_ir = [0.0; 2];
        for (n, knee_model) in [KneeModel::Secondary, KneeModel::Hinge]
            .into_iter()
            .enumerate()
        {
            let cfg = SimConfig {
                side,
                errors: SensorErrors::IDEAL,
                misplacement: Misplacement::NONE,
                knee: KneeCoupling::WALKER,
                ..SimConfig::default()
            };
            let s = SimSession::generate(&cfg);
            let tuning = Tuning {
                knee_model,
                knee_ir_gain: 15f64.to_radians(),
                sigma_yaw: 10.0,
                sigma_yaw_moving: 10.0,
                ..Tuning::default()
            };
            let mut f = FilterChain::new(s.model, tuning);
            f.reset(&s.joint_state_at(0.0).q);
            let (mut e_ir, mut e_hip, mut truth_ir, mut count) = (0.0, 0.0, 0.0f64, 0.0);
            for (t, truth) in s.truth.iter() {
                let js = s.joint_state_at(*t);
                let sig = sensor_signals(&s.model, &js);
                f.step(&Measurement {
                    gyro: sig.map(|x| x.gyro),
                    accel: sig.map(|x| x.accel),
                    fresh: [true; 3],
                });
                let st = f.state();
                let est = contract_angles(f.model(), &st).0;
                e_ir += (st.knee2[0] - js.knee2[0]).powi(2);
                e_hip += (est[6] - truth[6]).powi(2);
                truth_ir = truth_ir.max(js.knee2[0].abs());
                count += 1.0;
            }
            let rms = |v: f64| (v / count).sqrt().to_degrees();
            hip_ir[n] = rms(e_hip);
            if knee_model == KneeModel::Secondary {
                assert!(truth_ir.to_degrees() > 10.0, "{}", truth_ir.to_degrees());
                assert!(rms(e_ir) < 1.5, "{side:?}: tibial IR rms {:.2}°", rms(e_ir));
            }
        }
        println!(
            "{side:?}: hip IR rms secondary {:.2}°, hinge {:.2}°",
            hip_ir[0], hip_ir[1]
        );
        assert!(hip_ir[0] < 1.0, "{side:?}: {hip_ir:?}");
        assert!(hip_ir[1] > 2.0 * hip_ir[0], "{side:?}: {hip_ir:?}");
    }
}
