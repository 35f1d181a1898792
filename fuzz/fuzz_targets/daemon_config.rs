//! Fuzzes the daemon config parser and validator (interfaces.md §7), as if the text were
//! the repository's config/dongle.toml (so relative paths in mutated seeds keep pointing
//! at real files and validation goes deep). Never a panic; an accepted config summarises.
#![no_main]

use std::path::PathBuf;
use std::sync::LazyLock;

use imupose_daemon::config::Config;
use libfuzzer_sys::fuzz_target;

static PATH: LazyLock<PathBuf> =
    LazyLock::new(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/fuzz.toml")));

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match Config::parse(&PATH, text) {
        Ok(c) => {
            let _ = c.summary();
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
