//! Fuzzes the tuning-file parser (`imupose tune` output, docs/tuning.md): never a panic;
//! an accepted tuning holds only finite, positive noise parameters and round-trips through
//! `tuning_toml` (7 significant digits).
#![no_main]

use std::path::Path;

use imupose_formats::tuning::{parse_tuning, tuning_toml};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(t) = parse_tuning(text, Path::new("fuzz-tuning.toml")) {
        let again = parse_tuning(&tuning_toml(&t, "fuzz"), Path::new("again.toml"))
            .expect("written tuning parses");
        let all = |t: &imupose_model::filters::Tuning| {
            let mut v = Vec::from(t.sigma_jerk);
            v.extend(t.sigma_gyro);
            v.extend(t.sigma_acc);
            v.push(t.sigma_yaw);
            v
        };
        for (a, b) in all(&again).into_iter().zip(all(&t)) {
            assert!(a.is_finite() && a > 0.0);
            assert!((a - b).abs() <= 1e-6 * b.abs(), "{a} vs {b}");
        }
    }
});
