//! Driver hot path: from the last byte of a streamed frame being read to the decoded,
//! validated, unit-converted and timestamp-mapped sample reaching the sink.
//!
//! `cargo bench -p imupose-threespace --bench driver`

use std::sync::Arc;
use std::time::{Duration, Instant};

use imupose_threespace::clock::{ClockConfig, ClockEstimator};
use imupose_threespace::codec::{HeaderFields, ResponseHeader, encode_reply};
use imupose_threespace::driver::{
    DriverEvent, DriverSample, Guard, PortCounters, SampleSink, SensorCounters, SensorId,
    StreamProcessor, StreamSensor,
};

fn main() {
    divan::main();
}

/// Keeps the last sample so the work cannot be optimised away.
struct Last(Option<DriverSample>);
impl SampleSink for Last {
    fn sample(&mut self, s: DriverSample) {
        self.0 = Some(s);
    }
    fn event(&mut self, _e: DriverEvent) {}
}

fn frame(fields: HeaderFields, ts: u32, lid: u8) -> Vec<u8> {
    // The driver's 3-slot frame: 0x25 (gyro, accelerometer, compass), 0x26, 0x27.
    let (g, a, m) = (
        [0.01f32, -0.02, 0.03],
        [0.0f32, 0.02, 1.0],
        [0.2f32, 0.0, -0.45],
    );
    let mut p = Vec::new();
    for v in g.iter().chain(&a).chain(&m).chain(&g).chain(&a) {
        p.extend_from_slice(&v.to_be_bytes());
    }
    let h = ResponseHeader {
        timestamp_us: ts,
        echo: 0xFF,
        logical_id: lid,
        ..Default::default()
    };
    let mut out = Vec::new();
    encode_reply(fields, &h, &p, &mut out).unwrap();
    out
}

/// A processor warmed up with 10 s of frames (clock estimate settled). Returns it, the
/// epoch and the first frame index not fed yet.
fn setup(fields: HeaderFields, lids: &[Option<u8>]) -> (StreamProcessor, Instant, u32) {
    let epoch = Instant::now();
    let sensors = [SensorId::Tibia, SensorId::Thigh, SensorId::Back]
        .iter()
        .zip(lids)
        .map(|(&role, &lid)| StreamSensor {
            role,
            lid,
            counters: Arc::new(SensorCounters::default()),
            guard: Guard::Copies,
        })
        .collect();
    let mut p = StreamProcessor::new(
        fields,
        5000,
        sensors,
        ClockConfig::default(),
        2.0,
        epoch,
        Arc::new(PortCounters::default()),
    );
    let mut sink = Last(None);
    for k in 0..2000u32 {
        for l in lids {
            let b = frame(fields, 1_000 + k * 5000, l.unwrap_or(0));
            p.feed(&b, at(epoch, k), &mut sink);
        }
    }
    assert!(sink.0.is_some());
    (p, epoch, 2000)
}

fn at(epoch: Instant, k: u32) -> Instant {
    epoch + Duration::from_micros(u64::from(k) * 5000 + 400)
}

/// Feeds frame `k` (timestamp written into the template: the header checksum covers only
/// the payload, so the frame stays valid) and returns the sample.
fn run(fields: HeaderFields, lids: &[Option<u8>], bencher: divan::Bencher) {
    let (mut p, epoch, mut k) = setup(fields, lids);
    let templates: Vec<Vec<u8>> = lids
        .iter()
        .map(|l| frame(fields, 0, l.unwrap_or(0)))
        .collect();
    let mut sink = Last(None);
    let mut j = 0usize;
    bencher.bench_local(|| {
        let mut b = [0u8; 80];
        let t = &templates[j];
        b[..t.len()].copy_from_slice(t);
        b[1..5].copy_from_slice(&(1_000 + k * 5000).to_be_bytes());
        p.feed(divan::black_box(&b[..t.len()]), at(epoch, k), &mut sink);
        j += 1;
        if j == templates.len() {
            j = 0;
            k += 1;
        }
        divan::black_box(sink.0.take()).expect("a sample per frame")
    });
}

#[divan::bench]
fn wired_frame_to_sample(bencher: divan::Bencher) {
    run(HeaderFields::ROBUST_WIRED, &[None], bencher);
}

#[divan::bench]
fn dongle_frame_to_sample(bencher: divan::Bencher) {
    run(
        HeaderFields::ROBUST_WIRELESS,
        &[Some(0), Some(1), Some(2)],
        bencher,
    );
}

/// The clock estimator alone, per sample (includes the once-per-bucket refit, amortised).
#[divan::bench]
fn clock_observe(bencher: divan::Bencher) {
    let mut est = ClockEstimator::new(ClockConfig::default());
    let mut k = 0u64;
    bencher.bench_local(|| {
        k += 1;
        est.observe(divan::black_box(k * 5000), 3.0 + k as f64 * 0.005)
    });
}

/// Through a real pty: the frame is written on the master, read by the driver's port layer
/// on the slave (one `read` call with the driver's timeout) and processed. Includes two
/// syscalls and the tty layer, so it bounds the full "bytes in the kernel → sample" path.
#[divan::bench]
fn pty_write_read_to_sample(bencher: divan::Bencher) {
    use imupose_threespace::driver::{Port, ReadOutcome};
    use serialport::{SerialPort, TTYPort};
    use std::io::Write;
    let (mut p, _epoch, mut k) = setup(HeaderFields::ROBUST_WIRED, &[None]);
    let (mut master, mut slave) = TTYPort::pair().expect("pty pair");
    slave.set_timeout(Duration::from_millis(100)).unwrap();
    let mut port = Port::from_tty("pty".into(), slave);
    let template = frame(HeaderFields::ROBUST_WIRED, 0, 0);
    let mut sink = Last(None);
    let mut buf = [0u8; 512];
    bencher.bench_local(|| {
        let mut b = [0u8; 80];
        b[..template.len()].copy_from_slice(&template);
        b[1..5].copy_from_slice(&(1_000 + k * 5000).to_be_bytes());
        k += 1;
        master.write_all(&b[..template.len()]).unwrap();
        loop {
            match port.read(&mut buf) {
                ReadOutcome::Data(n) => p.feed(&buf[..n], Instant::now(), &mut sink),
                other => panic!("pty read: {other:?}"),
            }
            if let Some(s) = sink.0.take() {
                return s;
            }
        }
    });
}
