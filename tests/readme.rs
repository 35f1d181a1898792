//! Every command in the README's code blocks is run here, or, for the few that are cargo's
//! own (build, install, bench), checked to name what exists; a command this file does not
//! know fails [`every_readme_command_is_covered`].
//!
//! - The first command (`run --config config/replay.toml`) runs on a copy of that config
//!   whose only change is `[serve] tcp` on port 0: the daemon binds the port itself and
//!   logs the address it got (`imupose: live stream on ADDR`), which the stream clients
//!   of the README (`watch`, bash `/dev/tcp`) are then pointed at. No port is picked by
//!   the test, so none can be taken in between.
//! - `imupose …` commands run in a fresh directory holding a copy of `config/`, in
//!   README order.
//! - The "Other verbs" table: each verb's `--help` names each flag of its row.

use std::io::{BufRead, BufReader, Read};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use imupose_testkit::daemon::DaemonProc;
use imupose_testkit::temp_dir;
use imupose_testkit::{imupose_bin, repo_root};

/// What a README command is, and so how this file exercises it.
#[derive(Debug, Clone, PartialEq)]
enum Kind {
    /// `imupose run …`: the daemon.
    Daemon(Vec<String>),
    /// `imupose watch …`: a client of the running daemon.
    Watch(Vec<String>),
    /// `bash -c SCRIPT` talking to 127.0.0.1:7600.
    Bash(String),
    /// Any other `imupose` verb, run in a scratch directory.
    Local(Vec<String>),
    /// `cargo test …`: what `.ci/run` runs.
    CargoTest(String),
    /// `cargo install --locked --path DIR` (`--locked`: the versions of Cargo.lock, so
    /// that the release build is reused).
    CargoInstall(String),
    /// `cargo bench -p PACKAGE --bench NAME`.
    CargoBench(String, String),
}

/// The README's fenced code blocks without a language tag: one command per line.
fn readme_commands() -> Vec<String> {
    let text = std::fs::read_to_string(repo_root().join("README.md")).unwrap();
    let mut out = Vec::new();
    let mut inside = false;
    for line in text.lines() {
        if let Some(tag) = line.strip_prefix("```") {
            if !inside {
                assert!(
                    tag.trim().is_empty() || tag.trim() == "sh",
                    "README code block ```{tag}: use ``` or ```sh for commands (all are run)"
                );
            }
            inside = !inside;
            continue;
        }
        let l = line.trim();
        if inside && !l.is_empty() && !l.starts_with('#') {
            out.push(l.to_string());
        }
    }
    assert!(!inside, "unclosed code block in README.md");
    out
}

/// Splits a command line on spaces, keeping a single-quoted argument whole.
fn words(cmd: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    for c in cmd.chars() {
        match c {
            '\'' => quoted = !quoted,
            ' ' if !quoted => {
                if !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
            }
            _ => cur.push(c),
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

fn classify(cmd: &str) -> Option<Kind> {
    let w = words(cmd);
    let w: Vec<&str> = w.iter().map(String::as_str).collect();
    let imupose_args: Option<Vec<String>> = match w.as_slice() {
        [
            "cargo",
            "run",
            "--release",
            "-p",
            "imupose",
            "--",
            rest @ ..,
        ] => Some(rest),
        ["target/release/imupose", rest @ ..] | ["imupose", rest @ ..] => Some(rest),
        _ => None,
    }
    .map(|r| r.iter().map(|s| s.to_string()).collect());
    if let Some(a) = imupose_args {
        return Some(match a.first().map(String::as_str) {
            Some("run") => Kind::Daemon(a),
            Some("watch") => Kind::Watch(a),
            Some(_) => Kind::Local(a),
            None => return None,
        });
    }
    match w.as_slice() {
        ["cargo", "test", ..] => Some(Kind::CargoTest(cmd.to_string())),
        ["cargo", "install", "--locked", "--path", dir] => {
            Some(Kind::CargoInstall(dir.to_string()))
        }
        ["cargo", "bench", "-p", pkg, "--bench", name] => {
            Some(Kind::CargoBench(pkg.to_string(), name.to_string()))
        }
        ["bash", "-c", script] if script.contains("/dev/tcp/127.0.0.1/7600") => {
            Some(Kind::Bash(script.to_string()))
        }
        _ => None,
    }
}

fn kinds() -> Vec<Kind> {
    readme_commands()
        .iter()
        .map(|c| classify(c).unwrap_or_else(|| panic!("README command not covered: {c}")))
        .collect()
}

#[test]
fn every_readme_command_is_covered() {
    let k = kinds();
    assert!(k.len() >= 10, "{k:?}");
    // The first command is the daemon on the demo config, as the README says.
    assert_eq!(
        k[0],
        Kind::Daemon(vec![
            "run".into(),
            "--config".into(),
            "config/replay.toml".into()
        ])
    );
}

/// A copy of `config/` in a fresh directory.
fn config_copy(name: &str) -> imupose_testkit::TestDir {
    let dir = temp_dir(name);
    copy_dir(&repo_root().join("config"), &dir.join("config"));
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// `text` with the `[serve] tcp` line's port set to 0 (and the dashboard's `http` line's,
/// so that a demo running beside the tests is not disturbed), and the `tcp` line changed.
fn on_port_zero(text: &str) -> (String, String) {
    let mut changed = None;
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("tcp = \"127.0.0.1:7600\"") {
                changed = Some(l.to_string());
                l.replace("127.0.0.1:7600", "127.0.0.1:0")
            } else if l.trim_start().starts_with("http = \"127.0.0.1:7601\"") {
                l.replace("127.0.0.1:7601", "127.0.0.1:0")
            } else {
                l.to_string()
            }
        })
        .collect();
    (
        out.join("\n") + "\n",
        changed.expect("the config serves on 127.0.0.1:7600 as documented"),
    )
}

/// Lines of a child's stdout, as they come.
fn stdout_lines(child: &mut Child) -> mpsc::Receiver<String> {
    let out = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits up to `limit` for the child to exit; kills it and panics after that.
fn wait_exit(child: &mut Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            return st;
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            panic!("{what}: still running after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn watch_args(args: &[String], addr: SocketAddr) -> Vec<String> {
    let mut a: Vec<String> = args.to_vec();
    match a.iter().position(|x| x == "127.0.0.1:7600") {
        Some(i) => a[i] = addr.to_string(),
        None => a.insert(1, addr.to_string()),
    }
    a
}

fn run_watch(args: &[String], addr: SocketAddr) {
    let a = watch_args(args, addr);
    let counted = a.iter().any(|x| x == "--count");
    let mut child = Command::new(imupose_bin())
        .args(&a)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = stdout_lines(&mut child);
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut seen = Vec::new();
    if counted {
        let st = wait_exit(&mut child, Duration::from_secs(30), "watch --count");
        seen.extend(lines.try_iter());
        assert!(st.success(), "{a:?}: {st:?}, {seen:?}");
        let n: usize = a[a.iter().position(|x| x == "--count").unwrap() + 1]
            .parse()
            .unwrap();
        let samples = seen.iter().filter(|l| l.starts_with("seq=")).count();
        assert_eq!(samples, n, "{a:?}: {seen:#?}");
        assert!(
            seen.iter().any(|l| l.contains("knee_flexion=")),
            "{seen:#?}"
        );
    } else {
        // The table: redrawn until Ctrl-C, which exits 0.
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match lines.recv_timeout(left) {
                Ok(l)
                    if l.contains("knee_flexion")
                        && seen.iter().any(|s: &String| s.contains("deg/s")) =>
                {
                    break;
                }
                Ok(l) => seen.push(l),
                Err(_) => {
                    let _ = child.kill();
                    panic!("{a:?}: no table; stdout {seen:#?}");
                }
            }
        }
        let st = Command::new("kill")
            .arg("-INT")
            .arg(child.id().to_string())
            .status()
            .unwrap();
        assert!(st.success());
        let st = wait_exit(&mut child, Duration::from_secs(5), "watch after SIGINT");
        assert!(st.success(), "{a:?} after Ctrl-C: {st:?}");
    }
}

fn run_bash(script: &str, addr: SocketAddr) {
    let script = script.replace("127.0.0.1/7600", &format!("{}/{}", addr.ip(), addr.port()));
    let mut child = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let st = wait_exit(&mut child, Duration::from_secs(20), &script);
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(st.success(), "{script}: {st:?} {out}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 3, "{out}");
    let hello: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
    assert_eq!(hello["type"], "hello", "{out}");
    assert!(lines[0].starts_with("{\"type\":\"hello\""), "{out}");
    for l in &lines[1..] {
        let m: serde_json::Value = serde_json::from_str(l).unwrap();
        assert!(m["type"].is_string(), "{l}");
    }
}

#[test]
fn the_first_command_serves_the_demo_and_the_watch_commands_show_it() {
    let ks = kinds();
    let dir = config_copy("readme-daemon");
    let Kind::Daemon(args) = &ks[0] else {
        panic!("{ks:?}")
    };
    // The README's own config, rewritten only in its port.
    let config_arg = args.iter().position(|a| a == "--config").unwrap() + 1;
    let original = std::fs::read_to_string(repo_root().join(&args[config_arg])).unwrap();
    let (text, changed) = on_port_zero(&original);
    assert!(changed.contains("tcp"), "{changed}");
    let diff: Vec<(&str, &str)> = original
        .lines()
        .zip(text.lines())
        .filter(|(a, b)| a != b)
        .collect();
    // the stream's and the dashboard's ports, nothing else
    assert_eq!(diff.len(), 2, "{diff:?}");
    assert!(
        diff.iter()
            .all(|(a, _)| a.trim_start().starts_with("tcp =")
                || a.trim_start().starts_with("http =")),
        "{diff:?}"
    );
    let config = dir.join(&args[config_arg]);
    std::fs::write(&config, text).unwrap();
    // `check-config` accepts it as it is.
    let out = Command::new(imupose_bin())
        .arg("check-config")
        .arg(repo_root().join(&args[config_arg]))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let mut daemon = DaemonProc::spawn(&config, &[]);
    let addr = daemon.addr;
    assert_eq!(addr.ip().to_string(), "127.0.0.1");
    assert_ne!(addr.port(), 0);
    let mut clients = 0;
    for k in &ks {
        match k {
            Kind::Watch(a) => {
                run_watch(a, addr);
                clients += 1;
            }
            Kind::Bash(s) => {
                run_bash(s, addr);
                clients += 1;
            }
            _ => {}
        }
    }
    assert!(clients >= 3, "{ks:?}");
    // Still serving; SIGINT stops it cleanly (what Ctrl-C does).
    daemon.signal("INT");
    let (code, took) = daemon.wait_exit(Duration::from_secs(5));
    assert_eq!(
        code,
        Some(0),
        "exit after SIGINT ({took:?}): {:?}",
        daemon.drain_log()
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_imupose_commands_run_in_a_fresh_directory() {
    let dir = config_copy("readme-local");
    let mut ran = Vec::new();
    for k in kinds() {
        let Kind::Local(args) = k else { continue };
        let out = Command::new(imupose_bin())
            .args(&args)
            .current_dir(&dir)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "imupose {args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        if args[0] == "check-config" {
            assert!(stdout.contains(": ok:"), "imupose {args:?}: {stdout}");
        }
        ran.push(args[0].clone());
    }
    for verb in ["init", "check-config", "replay"] {
        assert!(
            ran.iter().any(|v| v == verb),
            "{verb} not in the README: {ran:?}"
        );
    }
    // What they wrote: the config and session of `init`, the angles of `replay`.
    assert!(dir.join("my-setup/imupose.toml").is_file());
    let angles = std::fs::read_to_string(dir.join("angles.csv")).unwrap();
    assert!(angles.lines().count() > 4000);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_cargo_commands_name_what_exists() {
    let ci = std::fs::read_to_string(repo_root().join(".ci/run")).unwrap();
    let mut seen = [false; 3];
    for k in kinds() {
        match k {
            Kind::CargoTest(cmd) => {
                seen[0] = true;
                assert!(
                    ci.lines().any(|l| l.trim() == cmd),
                    ".ci/run must run `{cmd}`"
                );
            }
            Kind::CargoInstall(dir) => {
                seen[1] = true;
                // `cargo install --locked --path DIR` installs DIR's binaries: the package
                // `imupose`, whose src/main.rs is the `imupose` binary.
                let manifest =
                    std::fs::read_to_string(repo_root().join(&dir).join("Cargo.toml")).unwrap();
                assert!(manifest.contains("name = \"imupose\""), "{manifest}");
                assert!(
                    !manifest.contains("[[bin]]"),
                    "the binary keeps the package name"
                );
                assert!(repo_root().join(&dir).join("src/main.rs").is_file());
                assert!(imupose_bin().ends_with("imupose"));
            }
            Kind::CargoBench(pkg, name) => {
                seen[2] = true;
                let crate_dir = [
                    "crates/model",
                    "crates/sim",
                    "crates/threespace",
                    "crates/pipeline",
                    "crates/offline",
                    "crates/daemon",
                    "crates/imupose",
                ]
                .iter()
                .map(|d| repo_root().join(d))
                .find(|d| {
                    std::fs::read_to_string(d.join("Cargo.toml"))
                        .is_ok_and(|m| m.contains(&format!("name = \"{pkg}\"")))
                })
                .unwrap_or_else(|| panic!("no package {pkg}"));
                let manifest = std::fs::read_to_string(crate_dir.join("Cargo.toml")).unwrap();
                assert!(
                    manifest.contains(&format!("[[bench]]\nname = \"{name}\"")),
                    "{pkg}: no bench {name}"
                );
                assert!(crate_dir.join(format!("benches/{name}.rs")).is_file());
            }
            _ => {}
        }
    }
    assert_eq!(seen, [true; 3]);
}

#[test]
fn the_other_verbs_table_matches_their_help() {
    let text = std::fs::read_to_string(repo_root().join("README.md")).unwrap();
    let rows: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("| `imupose "))
        .collect();
    assert!(rows.len() >= 10, "{rows:?}");
    for row in rows {
        let synopsis = row.split('`').nth(1).unwrap();
        // the verb and any subcommand (`session start`): the lowercase words after `imupose`
        let verb: Vec<&str> = synopsis
            .split_whitespace()
            .skip(1)
            .take_while(|w| {
                !w.starts_with('-') && w.chars().all(|c| c.is_ascii_lowercase() || c == '-')
            })
            .collect();
        let verb = verb.join(" ");
        let out = Command::new(imupose_bin())
            .args(verb.split(' ').chain(["--help"]))
            .output()
            .unwrap();
        let help = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "imupose {verb} --help");
        for flag in synopsis
            .split(|c: char| c.is_whitespace() || c == '[' || c == ']' || c == '|' || c == '\\')
            .filter(|w| w.starts_with("--"))
        {
            assert!(
                help.contains(flag),
                "README row `{synopsis}`: `imupose {verb} --help` has no {flag}"
            );
        }
    }
}
