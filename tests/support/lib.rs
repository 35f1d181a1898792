//! Shared helpers for the end-to-end tests in `tests/`.

use std::path::PathBuf;

/// Path of the built `imupose` binary (`target/<profile>/imupose`), found next to the test
/// executable (`target/<profile>/deps/<test>`).
pub fn imupose_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    let bin = dir.join(format!("imupose{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "imupose binary not built at {}",
        bin.display()
    );
    bin
}

/// The repository's root directory.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub mod pty;

pub mod daemon;

pub mod alloc;

pub mod cli;

pub mod proc;

pub mod http;
