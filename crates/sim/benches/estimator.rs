//! One estimator step: all three filters on one 200 Hz frame.
//! `cargo bench -p imupose-sim --bench estimator`

use imupose_model::filters::{FilterChain, Measurement, Tuning};
use imupose_model::kinematics::sensor_signals;
use imupose_sim::{SimConfig, SimSession};

fn main() {
    divan::main();
}

fn frames_for(cfg: SimConfig) -> (FilterChain, Vec<Measurement>) {
    let s = SimSession::generate(&cfg);
    let frames = s
        .truth
        .iter()
        .map(|(t, _)| {
            let sig = sensor_signals(&s.model, &s.joint_state_at(*t));
            Measurement {
                gyro: sig.map(|x| x.gyro),
                accel: sig.map(|x| x.accel),
                fresh: [true; 3],
            }
        })
        .collect();
    (FilterChain::new(s.model, Tuning::default()), frames)
}

fn frames() -> (FilterChain, Vec<Measurement>) {
    frames_for(SimConfig::default())
}

/// Throughput: steps per second = 1 / (time per iteration).
#[divan::bench]
fn chain_step(bencher: divan::Bencher) {
    let (mut chain, frames) = frames();
    let mut i = 0;
    bencher.bench_local(|| {
        let r = chain.step(divan::black_box(&frames[i % frames.len()]));
        i += 1;
        r
    });
}

/// The same with an oblique knee hinge (the replay and daemon default once the axis is
/// identified): the knee rotation is a general axis-angle rotation.
#[divan::bench]
fn chain_step_oblique_knee(bencher: divan::Bencher) {
    let (mut chain, frames) = frames_for(SimConfig {
        knee_axis_tilt: 0.1,
        ..SimConfig::default()
    });
    let mut i = 0;
    bencher.bench_local(|| {
        let r = chain.step(divan::black_box(&frames[i % frames.len()]));
        i += 1;
        r
    });
}

/// The knee filter as a hinge (`KneeModel::Hinge`, the previous default): for comparison.
#[divan::bench]
fn chain_step_hinge_knee_filter(bencher: divan::Bencher) {
    let (chain, frames) = frames();
    let mut chain = FilterChain::new(
        *chain.model(),
        Tuning {
            knee_model: imupose_model::filters::KneeModel::Hinge,
            ..Tuning::default()
        },
    );
    let mut i = 0;
    bencher.bench_local(|| {
        let r = chain.step(divan::black_box(&frames[i % frames.len()]));
        i += 1;
        r
    });
}
