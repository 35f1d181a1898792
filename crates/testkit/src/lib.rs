//! The test kit every package's tests share (a dev-dependency only, never published):
//! temporary directories ([`temp_dir`], on the `tempfile` crate), the built binary and the
//! CLI's error contract ([`bin`], [`stdout_of`], [`cli`]), the daemon launcher
//! ([`daemon`]), clients of the daemon's TCP stream ([`stream`]) and of its HTTP server:
//! plain requests, SSE and WebSocket ([`http`]), TLS clients ([`tls`]), network
//! namespaces for tests off loopback ([`netns`]), a PostgreSQL server in a temp dir
//! ([`pg`]), process and filesystem fixtures
//! ([`proc`]) and a counting allocator ([`alloc`]).
//!
//! Test outputs meant to be looked at afterwards (screenshots) go under the test's own
//! `CARGO_TARGET_TMPDIR` (`env!("CARGO_TARGET_TMPDIR")` in an integration test) or a
//! [`temp_dir`], never under a path computed from the repository's root.

use std::ffi::OsStr;
use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::process::Command;

pub mod alloc;
pub mod cli;
pub mod daemon;
pub mod http;
pub mod netns;
pub mod pg;
pub mod proc;
pub mod stream;
pub mod tls;

pub use cli::{assert_clean_failure, assert_no_panic, assert_one_line_error};

/// The repository's root directory (fixtures, the bundled demo, docs).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("the repository root")
}

/// Path of the built `imupose` binary (`<target>/<profile>/imupose`), found next to the
/// test executable (`<target>/<profile>/deps/<test>`), wherever `CARGO_TARGET_DIR` puts
/// it. A test of the `imupose` package has it built by cargo; other packages' tests rely
/// on the workspace build (`cargo test --workspace`).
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

/// `imupose` as a command to run.
pub fn bin() -> Command {
    Command::new(imupose_bin())
}

/// `imupose ARGS`, which must succeed: its standard output.
pub fn stdout_of<S: AsRef<OsStr>>(args: &[S]) -> String {
    ok_stdout(&bin().args(args).output().expect("run imupose"))
}

/// The standard output of a run that must have succeeded; fails the test with both
/// streams otherwise.
pub fn ok_stdout(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A fresh, empty temporary directory, removed when dropped (also when the test fails).
/// It derefs to its [`Path`]: `dir.join("x.csv")`, `&dir` where a `&Path` is wanted.
#[derive(Debug)]
pub struct TestDir(tempfile::TempDir);

impl TestDir {
    /// The directory.
    pub fn path(&self) -> &Path {
        self.0.path()
    }

    /// Keeps the directory on disk after the test and returns its path (for helpers that
    /// hand a prepared directory on).
    pub fn keep(self) -> PathBuf {
        self.0.keep()
    }
}

impl Deref for TestDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.0.path()
    }
}

impl AsRef<Path> for TestDir {
    fn as_ref(&self) -> &Path {
        self.0.path()
    }
}

impl AsRef<OsStr> for TestDir {
    fn as_ref(&self) -> &OsStr {
        self.0.path().as_os_str()
    }
}

/// A fresh temporary directory named after `tag` (`imupose-TAG-XXXXXX` under the system's
/// temporary directory), unique however often a test asks.
pub fn temp_dir(tag: &str) -> TestDir {
    TestDir(
        tempfile::Builder::new()
            .prefix(&format!("imupose-{tag}-"))
            .tempdir()
            .expect("create a temporary directory"),
    )
}
