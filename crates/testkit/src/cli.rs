//! Checks of the CLI's error contract (interfaces.md §5): a failure is a non-zero exit with
//! exactly one line on standard error, naming the place, and never a panic.

use std::path::Path;
use std::process::Output;

/// The command failed cleanly: non-zero status, one line on stderr containing every word
/// of `words`, no panic or backtrace.
pub fn assert_clean_failure(out: &Output, words: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected failure, stderr: {err}");
    assert_no_panic(&err);
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    for w in words {
        assert!(err.contains(w), "{w:?} not in {err}");
    }
}

/// `err` is one line naming `file:line:` and the key `key`, without a panic.
pub fn assert_one_line_error(err: &str, file: &Path, line: usize, key: &str) {
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(
        err.contains(&format!("{}:{line}:", file.display())),
        "names file and line {line}: {err}"
    );
    assert!(
        err.contains(&format!("key `{key}`")),
        "names key {key}: {err}"
    );
    assert_no_panic(err);
}

/// No panic message or backtrace hint in `stderr`.
pub fn assert_no_panic(stderr: &str) {
    assert!(
        !stderr.contains("panicked") && !stderr.contains("RUST_BACKTRACE"),
        "{stderr}"
    );
}
