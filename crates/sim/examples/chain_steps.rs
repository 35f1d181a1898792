//! Runs N estimator steps (all three filters) over a simulated session, for instruction
//! counts that do not depend on the machine's load:
//!
//! ```text
//! cargo build --release -p imupose-sim --example chain_steps
//! valgrind --tool=callgrind --toggle-collect='chain_steps::run*' \
//!     target/release/examples/chain_steps 2000 [secondary|hinge|oblique]
//! ```
//!
//! Ir of the collected span / N = instructions per step. `dump` as a third argument prints
//! every step's state (17 significant digits) to compare two builds' results.

use imupose_model::filters::{FilterChain, KneeModel, Measurement, Tuning};
use imupose_model::kinematics::sensor_signals;
use imupose_sim::{SimConfig, SimSession};

fn frames_for(cfg: SimConfig, knee_model: KneeModel) -> (FilterChain, Vec<Measurement>) {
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
    let tuning = Tuning {
        knee_model,
        ..Tuning::default()
    };
    (FilterChain::new(s.model, tuning), frames)
}

#[inline(never)]
fn run(chain: &mut FilterChain, frames: &[Measurement], n: usize, dump: bool) -> f64 {
    let mut acc = 0.0;
    for i in 0..n {
        let r = chain.step(std::hint::black_box(&frames[i % frames.len()]));
        let s = chain.state();
        acc += s.q.iter().sum::<f64>() + r.updated.iter().filter(|u| **u).count() as f64;
        if dump {
            let v: Vec<String> =
                s.q.iter()
                    .chain(&s.knee2)
                    .map(|x| format!("{x:.17e}"))
                    .collect();
            println!("{i},{}", v.join(","));
        }
    }
    acc
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(2000);
    let mode = args.get(2).map(String::as_str).unwrap_or("secondary");
    let dump = args.get(3).map(String::as_str) == Some("dump");
    let (cfg, knee) = match mode {
        "hinge" => (SimConfig::default(), KneeModel::Hinge),
        "oblique" => (
            SimConfig {
                knee_axis_tilt: 0.1,
                ..SimConfig::default()
            },
            KneeModel::Secondary,
        ),
        _ => (SimConfig::default(), KneeModel::Secondary),
    };
    let (mut chain, frames) = frames_for(cfg, knee);
    let acc = run(&mut chain, &frames, n, dump);
    eprintln!("{n} steps ({mode}), checksum {acc:.17e}");
}
