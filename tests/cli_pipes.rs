//! An offline verb whose reader goes away (`imupose evaluate | head -1`) ends quietly, as
//! Unix filters do (SIGPIPE), not with a panic from `println!` ("failed printing to
//! stdout: Broken pipe"), which it did before.

use std::os::unix::process::ExitStatusExt as _;
use std::process::{Command, Stdio};

use imupose_testkit::cli::assert_no_panic;

#[test]
fn an_offline_verb_whose_reader_is_gone_ends_without_a_panic() {
    let mut child = Command::new(imupose_testkit::imupose_bin())
        .args(["evaluate", "--sessions", "1", "--per-session"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("imupose runs");
    // The reader goes away before the first line.
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("imupose ends");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_no_panic(&err);
    assert_eq!(
        out.status.signal(),
        Some(SIGPIPE),
        "ended by SIGPIPE: {:?}, stderr: {err}",
        out.status
    );
}

/// SIGPIPE's number on Linux.
const SIGPIPE: i32 = 13;
