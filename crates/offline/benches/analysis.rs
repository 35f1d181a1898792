//! Cost of the offline analyses on the default 23 s simulated session:
//! one session's 49 sensitivity runs, and one tuning evaluation (one objective value, and a
//! batch of 20 candidates as one differential-evolution generation runs it).
//! `cargo bench -p imupose-offline --bench analysis`

use imupose_model::filters::Tuning;
use imupose_offline::analysis::data::{PlacementSource, load_dir};
use imupose_offline::analysis::sensitivity::{N_PARAMS, TiltTreatment, session_sensitivity};
use imupose_offline::analysis::tune::Objective;
use imupose_sim::{SimConfig, SimSession};

fn main() {
    divan::main();
}

fn session(tag: &str) -> imupose_offline::analysis::data::SessionData {
    let dir = std::env::temp_dir().join(format!(
        "imupose-bench-analysis-{}-{tag}",
        std::process::id()
    ));
    let sim = SimSession::generate(&SimConfig::default());
    imupose_offline::simulate::write_session_dir(&sim, &dir).unwrap();
    let placement = if tag == "sens" {
        PlacementSource::True
    } else {
        PlacementSource::Calibration
    };
    load_dir(&dir, placement).unwrap()
}

#[divan::bench(sample_count = 5, sample_size = 1)]
fn sensitivity_one_session_49_runs(bencher: divan::Bencher) {
    let data = session("sens");
    let all: Vec<usize> = (0..N_PARAMS).collect();
    bencher.bench_local(|| {
        session_sensitivity(&data, Tuning::default(), &all, TiltTreatment::Replay).unwrap()
    });
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn tune_one_evaluation(bencher: divan::Bencher) {
    let obj = Objective::new(vec![session("tune1")], Tuning::default()).unwrap();
    bencher.bench_local(|| obj.value(&Tuning::default()));
}

#[divan::bench(sample_count = 5, sample_size = 1)]
fn tune_generation_of_20(bencher: divan::Bencher) {
    let obj = Objective::new(vec![session("tune20")], Tuning::default()).unwrap();
    let tunings: Vec<Tuning> = (0..20)
        .map(|k| Tuning {
            sigma_yaw: 0.05 + 0.02 * k as f64,
            ..Tuning::default()
        })
        .collect();
    bencher.bench_local(|| obj.batch(&tunings, &[None; 20]));
}
