//! Fuzzes the session-file parser and validator (interfaces.md §3): any text gives a
//! session or an error, never a panic; an accepted session yields a leg model.
#![no_main]

use std::path::Path;

use imupose_formats::session::Session;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(s) = Session::parse(text, Path::new("fuzz-session.toml")) {
        let _ = s.table_rotation();
        let _ = s.leg_model(None);
    }
});
