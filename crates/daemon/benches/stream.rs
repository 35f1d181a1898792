//! Live-stream costs per 200 Hz frame: serialising a `sample` line into a reused buffer,
//! the one `Bytes` copy, the estimator-side ring push, and the broadcast fan-out to N
//! receivers (each receiver taking its copy-free `Bytes` handle, as a client task does).
//!
//! `cargo bench -p imupose-daemon --bench stream`

use bytes::Bytes;
use imupose_daemon::net::stream::write_sample;
use imupose_daemon::stats::Stats;
use imupose_pipeline::types::JointFrame;
use std::sync::Arc;

fn main() {
    divan::main();
}

fn frame(seq: u64) -> JointFrame {
    JointFrame {
        seq,
        time_s: 1234.5 + seq as f64 * 0.005,
        angles_deg: [1.234, -0.456, 10.101, 35.0, 20.2, 3.1, -2.0],
        velocities_deg_s: [0.12, -0.4, 3.1, 55.0, 20.2, 1.0, 0.3],
        accelerations_deg_s2: [0.0; 7],
        sensor_fresh: [true, true, false],
        joint_fresh: [true, false, false],
        joint_valid: [true; 3],
        settled: true,
        in_model: true,
        null_reason: Default::default(),
        mode: Default::default(),
        free_angles_deg: [f64::NAN; 7],
    }
}

/// Serialise one frame into a reused buffer (no allocation).
#[divan::bench]
fn serialise_sample(b: divan::Bencher) {
    let mut buf = Vec::with_capacity(512);
    let mut seq = 0;
    b.bench_local(|| {
        buf.clear();
        write_sample(&mut buf, &frame(seq));
        seq += 1;
        divan::black_box(buf.len())
    });
}

/// Serialise plus the one copy into `Bytes` (the one allocation per frame).
#[divan::bench]
fn serialise_and_copy(b: divan::Bencher) {
    let mut buf = Vec::with_capacity(512);
    let mut seq = 0;
    b.bench_local(|| {
        buf.clear();
        write_sample(&mut buf, &frame(seq));
        seq += 1;
        divan::black_box(Bytes::copy_from_slice(&buf))
    });
}

/// The estimator thread's publish: push into the SPSC ring (and pop on the other side
/// so the ring never fills).
#[divan::bench]
fn ring_push_pop(b: divan::Bencher) {
    let (mut tx, mut rx) = rtrb::RingBuffer::<(JointFrame, u64)>::new(256);
    let stats = Arc::new(Stats::new());
    b.bench_local(|| {
        let _ = tx.push((frame(1), stats.now_ns()));
        divan::black_box(rx.pop().ok())
    });
}

/// One frame through `tokio::sync::broadcast` to `n` receivers, each receiving it.
#[divan::bench(args = [1, 10, 50])]
fn broadcast_fanout(b: divan::Bencher, n: usize) {
    let (tx, _) = tokio::sync::broadcast::channel::<Bytes>(512);
    let mut rxs: Vec<_> = (0..n).map(|_| tx.subscribe()).collect();
    let bytes = Bytes::from(vec![b'x'; 300]);
    b.bench_local(|| {
        let _ = tx.send(bytes.clone());
        for r in &mut rxs {
            divan::black_box(r.try_recv().ok());
        }
    });
}
