//! Replay throughput on a 10-minute simulated session, CSV parsing included.
//! `cargo bench -p imupose-offline --bench replay`

use imupose_formats::recording::Recording;
use imupose_formats::session::Session;
use imupose_model::filters::Tuning;
use imupose_offline::replay::{estimate, estimate_recipe, pipeline_config, recipe};
use imupose_pipeline::RecipeOptions;
use imupose_sim::{SimConfig, SimSession};

fn main() {
    divan::main();
}

struct Fixture {
    path: std::path::PathBuf,
    session: Session,
}

fn fixture() -> Fixture {
    let dir = std::env::temp_dir().join(format!("imupose-bench-{}", std::process::id()));
    // 170 squats of ~3.5 s ≈ 600 s.
    let sim = SimSession::generate(&SimConfig {
        squats: 170,
        ..SimConfig::default()
    });
    imupose_offline::simulate::write_session_dir(&sim, &dir).unwrap();
    let session = Session::load(&dir.join("session.toml")).unwrap();
    Fixture {
        path: dir.join("recording.csv"),
        session,
    }
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn ten_minute_session_csv_to_angles(bencher: divan::Bencher) {
    let f = fixture();
    bencher.bench_local(|| {
        let rec = Recording::read_csv(&f.path).unwrap();
        let out = estimate(
            pipeline_config(&f.session, None, Tuning::default()),
            &rec.samples,
        );
        assert!(out.len() > 100_000);
        out.len()
    });
    std::fs::remove_dir_all(f.path.parent().unwrap()).ok();
}

/// Reading the same recording alone (the raw CSV reader, docs/formats.md): 160k rows,
/// 11 MB.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn ten_minute_session_csv_only(bencher: divan::Bencher) {
    let f = fixture();
    bencher.bench_local(|| {
        let rec = Recording::read_csv(&f.path).unwrap();
        assert!(rec.samples.len() > 100_000);
        rec.samples.len()
    });
    std::fs::remove_dir_all(f.path.parent().unwrap()).ok();
}

/// What `imupose replay` runs by default: the same session with the recipe's knee
/// pre-pass (one extra resampling pass and the hinge fit) before the estimate.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn ten_minute_session_default_recipe(bencher: divan::Bencher) {
    let f = fixture();
    bencher.bench_local(|| {
        let rec = Recording::read_csv(&f.path).unwrap();
        let r = recipe(&f.session, None, &RecipeOptions::default());
        let out = estimate_recipe(&r, &rec.samples);
        assert!(out.len() > 100_000);
        out.len()
    });
    std::fs::remove_dir_all(f.path.parent().unwrap()).ok();
}
