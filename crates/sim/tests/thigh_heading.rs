//! The online thigh-mount heading (`FilterChain::enable_thigh_heading`) on exact signals.

use imupose_model::filters::{FilterChain, Measurement, Tuning};
use imupose_model::kinematics::{Side, contract_angles, sensor_signals};

/// Knee flexion RMS error (deg), the thigh heading estimated (deg), hip adduction RMS
/// error (deg), on exact signals of a hinge-knee squat session whose thigh sensor is turned
/// by `psi` about the thigh's long axis while the filter is given the nominal mount.
fn thigh_heading_run(side: Side, psi: f64, estimate: bool) -> (f64, f64, f64) {
    use imupose_sim::{Misplacement, SensorErrors, SimConfig, SimSession};
    let s = SimSession::generate(&SimConfig {
        side,
        errors: SensorErrors::IDEAL,
        misplacement: Misplacement::NONE,
        standing_offset_sd: 0.0,
        ..SimConfig::default()
    });
    let mut truth_model = s.model;
    let (sn, cs) = psi.sin_cos();
    let rz = nalgebra::Matrix3::new(cs, -sn, 0.0, sn, cs, 0.0, 0.0, 0.0, 1.0);
    truth_model.mounts[1].rotation = rz * s.model.mounts[1].rotation;
    // The heading fit alone: the accelerometer-bias states, which take up part of a mount
    // error, are off (with them, on these exact signals and a 10° turn, the heading reaches
    // 11.6° but the fit makes knee flexion worse, 0.66° → 1.28° RMS); `imupose evaluate
    // --thigh-heading` measures the two together on the family (an opt-in).
    let tuning = Tuning {
        accel_bias_sd: 0.0,
        ..Tuning::default()
    };
    let mut f = FilterChain::new(s.model, tuning);
    f.reset(&s.joint_state_at(0.0).q);
    if estimate {
        f.enable_thigh_heading();
    }
    let (mut se, mut sa, mut n) = (0.0, 0.0, 0.0);
    for (t, truth) in &s.truth {
        let js = s.joint_state_at(*t);
        let sig = sensor_signals(&truth_model, &js);
        f.step(&Measurement {
            gyro: [sig[0].gyro, sig[1].gyro, sig[2].gyro],
            accel: [sig[0].accel, sig[1].accel, sig[2].accel],
            fresh: [true; 3],
        });
        let (a, _, _) = contract_angles(f.model(), &f.state());
        se += (a[3] - truth[3]).powi(2);
        sa += (a[5] - truth[5]).powi(2);
        n += 1.0;
    }
    (
        (se / n).sqrt().to_degrees(),
        f.thigh_heading().to_degrees(),
        (sa / n).sqrt().to_degrees(),
    )
}

/// The thigh sensor turned ±10° about the thigh's long axis, the filter given the nominal
/// mount: the heading converges to the turn (within 2°), knee flexion improves, and on a
/// session without the turn the estimate stays near 0 and changes nothing that matters.
/// Both legs.
#[test]
fn thigh_heading_is_estimated_from_the_knee_states() {
    for side in [Side::Right, Side::Left] {
        let (kz0, _, _) = thigh_heading_run(side, 0.0, false);
        let (kz, hz, az) = thigh_heading_run(side, 0.0, true);
        eprintln!(
            "{side:?} psi 0: heading {hz:.2}°, knee RMS {kz0:.3} -> {kz:.3}°, hip add {az:.3}°"
        );
        assert!(hz.abs() < 0.5, "{side:?}: {hz:.2}°");
        assert!(kz < 0.05 && az < 0.05, "{side:?}: {kz:.3}° {az:.3}°");
        for psi_deg in [10.0f64, -10.0] {
            let psi = psi_deg.to_radians();
            let (k0, _, a0) = thigh_heading_run(side, psi, false);
            let (k1, h, a1) = thigh_heading_run(side, psi, true);
            eprintln!(
                "{side:?} psi {psi_deg}°: heading {h:.2}°, knee RMS {k0:.3} -> {k1:.3}°, hip add {a0:.3} -> {a1:.3}°"
            );
            assert!((h - psi_deg).abs() < 2.0, "{side:?} {psi_deg}°: {h:.2}°");
            assert!(k1 < 0.85 * k0, "{side:?} {psi_deg}°: {k0:.3} -> {k1:.3}°");
            assert!(a1 < a0, "{side:?} {psi_deg}°: {a0:.3} -> {a1:.3}°");
        }
    }
}
