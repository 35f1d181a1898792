//! Shared by the pipeline's integration tests: motion the model does not describe, cut
//! into a simulated session (see `out_of_model.rs`).

use imupose_pipeline::types::{ImuSample, SensorId};
use imupose_sim::SimSession;
use nalgebra::Vector3;

const SENSORS: [SensorId; 3] = [SensorId::Tibia, SensorId::Thigh, SensorId::Back];

/// Each sensor's mean gyro and accel over the session's first second (quiet standing).
fn standing_means(sim: &SimSession) -> [([f64; 3], [f64; 3]); 3] {
    std::array::from_fn(|k| {
        let xs: Vec<_> = sim
            .recording
            .iter()
            .filter(|s| s.sensor.index() == k && s.time_s < 1.0)
            .collect();
        let n = xs.len() as f64;
        let mut g = [0.0; 3];
        let mut a = [0.0; 3];
        for s in &xs {
            for i in 0..3 {
                g[i] += s.gyro[i] / n;
                a[i] += s.accel[i] / n;
            }
        }
        (g, a)
    })
}

/// `seconds` of 100 Hz samples per sensor from `t0` (s): the standing pose, still if
/// `moving` is false, else a walk-like motion: the body turning about the vertical (up to
/// `turn` rad/s) and swaying (±3 m/s² forward at 1 Hz, ±2 m/s² vertically at 2 Hz, directions
/// fixed in the body), the legs swinging about their medio-lateral axes at 1 Hz, each leg
/// sensor's specific force turning with its segment (the turn and the swing composed to
/// first order in the gyro). A little white noise on both (0.005 rad/s, 0.02 m/s²), deterministic.
fn segment(sim: &SimSession, t0: f64, seconds: f64, moving: bool, turn: f64) -> Vec<ImuSample> {
    let means = standing_means(sim);
    let mut out = Vec::new();
    let mut state = 0x9e37_79b9_7f4a_7c15_u64;
    let mut noise = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let n = (seconds * 100.0).round() as usize;
    for i in 0..n {
        for (k, &sensor) in SENSORS.iter().enumerate() {
            let t = t0 + i as f64 * 0.01 + k as f64 * 0.003;
            let (g0, a0) = means[k];
            // world (= segment at the standing) axes in this sensor's frame
            let r = sim.model.mounts[k].rotation.transpose();
            let (fwd, up) = (r * Vector3::x(), r * Vector3::z());
            let mut g = Vector3::from(g0);
            let mut a = Vector3::from(a0);
            if moving {
                use std::f64::consts::PI;
                let tau = t - t0;
                let yaw_rate = turn * (PI * tau / seconds).sin();
                g += up * yaw_rate;
                // specific force in the world: gravity (as stood) plus the sway
                let sway = fwd * 3.0 * (2.0 * PI * tau).sin() + up * 2.0 * (4.0 * PI * tau).sin();
                // the legs swing about their medio-lateral axes at 1 Hz (tibia ±17°,
                // thigh ±23°), the pelvis does not: the sensor turns with its segment
                let amp = [0.3, 0.4, 0.0][k];
                let phi = amp * (2.0 * PI * tau).sin();
                let dphi = amp * 2.0 * PI * (2.0 * PI * tau).cos();
                let side = r * Vector3::y();
                g += side * dphi;
                let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), phi);
                let world = sim.model.mounts[k].rotation * Vector3::from(a0) + r.transpose() * sway;
                a = r * (turn.inverse() * world);
            }
            out.push(ImuSample {
                sensor,
                time_s: t,
                gyro: [
                    g.x + 0.01 * noise(),
                    g.y + 0.01 * noise(),
                    g.z + 0.01 * noise(),
                ],
                accel: [
                    a.x + 0.04 * noise(),
                    a.y + 0.04 * noise(),
                    a.z + 0.04 * noise(),
                ],
            });
        }
    }
    out
}

/// A squat session, then `walk_s` of the walk-like motion turning at up to `turn` rad/s
/// ([`segment`]), then `stand_s` of quiet standing; with the walk's and the standing's start
/// times (s).
pub fn with_walk(
    sim: &SimSession,
    walk_s: f64,
    turn: f64,
    stand_s: f64,
) -> (Vec<ImuSample>, f64, f64) {
    let mut samples = sim.recording.clone();
    samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    let t_walk = samples.last().unwrap().time_s + 0.01;
    samples.extend(segment(sim, t_walk, walk_s, true, turn));
    let t_stand = t_walk + walk_s;
    samples.extend(segment(sim, t_stand, stand_s, false, 0.0));
    samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    (samples, t_walk, t_stand)
}
