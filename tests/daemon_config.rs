//! `imupose check-config`: the shipped configs pass; bad configs fail with one line naming
//! the file, the line and the key.

use std::path::Path;
use std::process::Command;

use imupose_testkit::cli::assert_one_line_error;
use imupose_testkit::daemon::demo_files;
use imupose_testkit::temp_dir;
use imupose_testkit::{imupose_bin, repo_root};

fn check(path: &Path) -> (bool, String, String) {
    let out = Command::new(imupose_bin())
        .arg("check-config")
        .arg(path)
        .output()
        .expect("run check-config");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn write(dir: &Path, text: &str) -> std::path::PathBuf {
    let p = dir.join("imupose.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn replay_base() -> String {
    let (rec, session) = demo_files();
    format!(
        "session = {:?}\n[replay]\nrecording = {:?}\n",
        session.display().to_string(),
        rec.display().to_string()
    )
}

#[test]
fn shipped_configs_pass() {
    for name in ["replay.toml", "wired.toml", "dongle.toml"] {
        let p = repo_root().join("config").join(name);
        let (ok, out, err) = check(&p);
        assert!(ok, "{name}: {err}");
        assert_eq!(out.lines().count(), 1, "one line: {out}");
        assert!(out.contains(": ok: "), "{out}");
        assert!(out.contains("127.0.0.1:7600"), "{out}");
    }
    let (_, out, _) = check(&repo_root().join("config/replay.toml"));
    assert!(
        out.contains("demo/recording.csv"),
        "replay.toml plays the bundled recording: {out}"
    );
}

#[test]
fn unknown_key() {
    let d = temp_dir("cfg-unknown");
    let p = write(
        &d,
        &format!(
            "{}[serve]\ntcp = \"127.0.0.1:7600\"\nmax_clientz = 3\n",
            replay_base()
        ),
    );
    let (ok, _, err) = check(&p);
    assert!(!ok);
    assert_one_line_error(&err, &p, 6, "serve.max_clientz");
}

#[test]
fn wrong_type() {
    let d = temp_dir("cfg-type");
    let p = write(
        &d,
        &format!("{}[serve]\nmax_clients = \"many\"\n", replay_base()),
    );
    let (ok, _, err) = check(&p);
    assert!(!ok);
    assert_one_line_error(&err, &p, 5, "serve.max_clients");
}

#[test]
fn bad_tcp_address() {
    let d = temp_dir("cfg-tcp");
    let p = write(&d, &format!("{}[serve]\ntcp = \"7600\"\n", replay_base()));
    let (ok, _, err) = check(&p);
    assert!(!ok);
    assert_one_line_error(&err, &p, 5, "serve.tcp");
}

#[test]
fn missing_files() {
    let d = temp_dir("cfg-missing");
    // The config itself.
    let (ok, _, err) = check(&d.join("nope.toml"));
    assert!(!ok);
    assert!(
        err.contains("nope.toml") && err.contains("cannot read"),
        "{err}"
    );
    // A referenced file, on line 2.
    let (rec, _) = demo_files();
    let p = write(
        &d,
        &format!(
            "# daemon\nsession = \"absent-session.toml\"\n[replay]\nrecording = {:?}\n",
            rec.display().to_string()
        ),
    );
    let (ok, _, err) = check(&p);
    assert!(!ok);
    assert_one_line_error(&err, &p, 2, "session");
    assert!(
        err.contains(&d.join("absent-session.toml").display().to_string()),
        "resolved against the config dir: {err}"
    );
}

#[test]
fn relative_paths_resolve_against_the_config_file() {
    let d = temp_dir("cfg-relative");
    let (rec, session) = demo_files();
    std::fs::create_dir_all(d.join("sub")).unwrap();
    std::fs::copy(&rec, d.join("sub/rec.csv")).unwrap();
    std::fs::copy(&session, d.join("s.toml")).unwrap();
    let p = write(
        &d,
        "session = \"s.toml\"\n[replay]\nrecording = \"sub/rec.csv\"\n",
    );
    // Run from another directory: paths still resolve against the config's directory.
    let out = Command::new(imupose_bin())
        .current_dir("/")
        .arg("check-config")
        .arg(&p)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(&d.join("sub/rec.csv").display().to_string()),
        "{stdout}"
    );
    assert!(
        stdout.contains(&d.join("s.toml").display().to_string()),
        "{stdout}"
    );
}

#[test]
fn hardware_config_validation() {
    let d = temp_dir("cfg-hw");
    let (_, session) = demo_files();
    let s = session.display().to_string();
    let p = write(
        &d,
        &format!(
            "session = {s:?}\n[[sensor]]\nname = \"tibia\"\nport = \"/dev/a\"\n[[sensor]]\nname = \"thigh\"\nport = \"/dev/b\"\n[[sensor]]\nname = \"tibia\"\nport = \"/dev/c\"\n"
        ),
    );
    let (ok, _, err) = check(&p);
    assert!(!ok);
    assert_one_line_error(&err, &p, 9, "sensor[2].name");
    let p = write(
        &d,
        &format!(
            "session = {s:?}\n[[dongle]]\nport = \"/dev/ttyACM0\"\nsensors = {{ tibia = 0, thigh = 1 }}\n"
        ),
    );
    let (ok, _, err) = check(&p);
    assert!(!ok);
    assert!(err.contains("missing: back"), "{err}");
}
