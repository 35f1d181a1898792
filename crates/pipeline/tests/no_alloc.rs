//! The estimator's per-frame path allocates nothing: a counting global allocator over a
//! few thousand frames of a simulated session (samples in, frames out).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};

use imupose_model::anthropometrics::nominal_model;
use imupose_model::filters::Tuning;
use imupose_pipeline::types::{ImuSample, SensorId};
use imupose_pipeline::{Pipeline, PipelineConfig};
use imupose_sim::{SimConfig, SimSession};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.load(Relaxed) {
            ALLOCS.fetch_add(1, Relaxed);
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.load(Relaxed) {
            ALLOCS.fetch_add(1, Relaxed);
        }
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn pipeline_steps_do_not_allocate() {
    let sim = SimSession::generate(&SimConfig::default());
    let samples: Vec<ImuSample> = sim
        .recording
        .iter()
        .map(|r| ImuSample {
            sensor: SensorId::ALL[r.sensor],
            time_s: r.time_s,
            gyro: r.gyro,
            accel: r.accel,
        })
        .collect();
    let model = nominal_model(&sim.measures, sim.config.side);
    let mut p = Pipeline::new(PipelineConfig {
        model,
        tuning: Tuning::default(),
        align_tilt: [true; 3],
        remove_bias: true,
    });
    // the online knee-axis identification runs inside the measured span too
    p.enable_online_knee(true, true);
    let mut frames = 0u64;
    let mut knee_max: f64 = 0.0;
    let mut settled_at = None;
    COUNTING.store(true, Relaxed);
    for s in &samples {
        p.push(*s);
        while let Some(f) = p.pop() {
            frames += 1;
            knee_max = knee_max.max(f.angles_deg[3]);
            if f.settled && settled_at.is_none() {
                settled_at = Some(f.time_s);
            }
        }
    }
    COUNTING.store(false, Relaxed);
    assert!(frames > 4000, "{frames}");
    assert!(knee_max > 40.0, "the squats were estimated: {knee_max}");
    assert_eq!(
        ALLOCS.load(Relaxed),
        0,
        "allocations on the estimator path over {frames} frames"
    );
}
