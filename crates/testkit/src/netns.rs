//! Network namespaces for the tests of what the daemon does off loopback: each such test
//! runs inside a namespace it creates for itself (`ip netns add imupose-PID-N`, its `lo`
//! up with the private address [`ADDR`]/32 on it), the daemon and the clients both
//! inside, never against the machine's own interfaces. The namespace is deleted at the
//! end, also when the test fails ([`Netns`]'s `Drop`).
//!
//! [`isolated`] runs a test's body in the namespace by running the test binary itself
//! there (`ip netns exec NS TEST_BINARY --exact NAME`), with `IMUPOSE_NETNS` telling the
//! inner run that it is inside. Without the rights to make a namespace (not root, no `ip`)
//! the test says so and passes as skipped, except under `CI=true`, where it fails.

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

/// The namespace's address (on its own `lo`).
pub const ADDR: &str = "10.213.7.2";

/// Set in the inner run: the namespace's name.
const INSIDE: &str = "IMUPOSE_NETNS";

/// A network namespace, deleted on drop.
#[derive(Debug)]
pub struct Netns {
    /// Its name (`imupose-PID-N`).
    pub name: String,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run `ip`: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Netns {
    /// Creates a namespace with `lo` up and [`ADDR`]/32 on it; `Err(reason)` without the
    /// rights (or without `ip`).
    pub fn create() -> Result<Netns, String> {
        static N: AtomicU32 = AtomicU32::new(0);
        let name = format!(
            "imupose-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        );
        ip(&["netns", "add", &name])?;
        let ns = Netns { name };
        ip(&["netns", "exec", &ns.name, "ip", "link", "set", "lo", "up"])?;
        ip(&[
            "netns",
            "exec",
            &ns.name,
            "ip",
            "addr",
            "add",
            &format!("{ADDR}/32"),
            "dev",
            "lo",
        ])?;
        Ok(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        if let Err(e) = ip(&["netns", "del", &self.name]) {
            eprintln!("netns: {e}");
        }
    }
}

/// True inside the namespace of [`isolated`].
pub fn inside() -> bool {
    std::env::var_os(INSIDE).is_some()
}

/// Runs `body` inside a network namespace of its own: outside, makes the namespace and
/// runs this test (`test`: its name, as `cargo test` lists it) there and waits for it
/// (its output shown; its failure this test's); inside, runs `body`. Skips (says so) when
/// no namespace can be made, except under `CI=true`.
pub fn isolated(test: &str, body: impl FnOnce()) {
    if inside() {
        body();
        return;
    }
    let ns = match Netns::create() {
        Ok(ns) => ns,
        Err(why) => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "{test}: cannot make a network namespace under CI=true: {why}"
            );
            eprintln!("SKIPPED {test}: cannot make a network namespace ({why}); run as root");
            return;
        }
    };
    let exe = std::env::current_exe().expect("the test binary");
    let out = Command::new("ip")
        .args(["netns", "exec", &ns.name])
        .arg(exe)
        .args(["--exact", test, "--nocapture", "--test-threads=1"])
        .env(INSIDE, &ns.name)
        .stdin(Stdio::null())
        .output()
        .expect("ip netns exec");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "{test} inside network namespace {}: {}\n{text}",
        ns.name,
        out.status
    );
    assert!(
        text.contains("1 passed"),
        "{test} did not run inside {}: {text}",
        ns.name
    );
}
