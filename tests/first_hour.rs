//! What got in the way of a new user's first hour (issue 12), each kept fixed: config and
//! session errors in plain words, session files recognised, missing ports and directories
//! as warnings, `init`, the log, and the small defects (watch gluing lines, help texts,
//! `tune --budget`, the busy-port message, `hello`'s key order, `-0.0000`, the docs'
//! commands).

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use imupose_testkit::daemon::{DaemonProc, demo_files};
use imupose_testkit::temp_dir;
use imupose_testkit::{imupose_bin, repo_root};

fn imupose(args: &[&str], dir: &Path) -> Output {
    Command::new(imupose_bin())
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Parser wording that must not reach the user.
const RAW_WORDING: [&str; 8] = [
    "invalid type",
    "expected i64",
    "expected literal string",
    "string values must be quoted",
    "expected a boolean",
    "unknown field",
    "missing field",
    "expected a string",
];

fn demo_session() -> PathBuf {
    demo_files().1
}

#[test]
fn config_errors_name_file_line_key_and_expectation_in_plain_words() {
    let d = temp_dir("fh-config-errors");
    let s = format!("session = {:?}\n", demo_session().display().to_string());
    let rec = format!(
        "[replay]\nrecording = {:?}\n",
        demo_files().0.display().to_string()
    );
    let cases: Vec<(String, usize, &str, &str)> = vec![
        (
            format!("{s}[serve]\ntcp = 127.0.0.1:7600\n{rec}"),
            3,
            "serve.tcp",
            "double quotes",
        ),
        (
            format!("{s}[serve]\nmax_clients = 3.5\n{rec}"),
            3,
            "serve.max_clients",
            "expected a whole number of clients, 1 to 10000, found the number 3.5",
        ),
        (
            format!("{s}{rec}realtime = \"yes\"\n"),
            4,
            "replay.realtime",
            "expected true or false, found the text \"yes\"",
        ),
        (
            format!("{s}[serve]\nmax_clientz = 3\n{rec}"),
            3,
            "serve.max_clientz",
            "unknown key `max_clientz`",
        ),
        (
            format!(
                "{s}[[dongle]]\nport = \"/dev/x\"\nsensors = {{ tibia = 0, thigh = \"1\", back = 2 }}\n"
            ),
            4,
            "dongle[0].sensors.thigh",
            "expected a logical id, a whole number 0 to 14, found the text \"1\"",
        ),
        (
            format!("{s}[[sensor]]\nname = \"tibia\"\n"),
            2,
            "sensor[0].port",
            "the required key `port` is missing",
        ),
        (
            format!("session = [\"a\"]\n{rec}"),
            1,
            "session",
            "expected the session file's path in double quotes",
        ),
    ];
    for (i, (body, line, key, words)) in cases.iter().enumerate() {
        let p = d.join(format!("c{i}.toml"));
        std::fs::write(&p, body).unwrap();
        let out = imupose(&["check-config", p.to_str().unwrap()], &d);
        let err = text(&out.stderr);
        assert!(!out.status.success(), "{body}");
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        let place = format!("{}:{line}:", p.display());
        assert!(err.contains(&place), "{body:?}: {err} lacks {place}");
        assert!(err.contains(&format!("key `{key}`")), "{body:?}: {err}");
        assert!(err.contains(words), "{body:?}: {err}");
        for raw in RAW_WORDING {
            assert!(
                !err.contains(raw),
                "{body:?}: parser wording `{raw}` in {err}"
            );
        }
    }
}

#[test]
fn session_errors_name_file_line_key_and_expectation_in_plain_words() {
    let d = temp_dir("fh-session-errors");
    let cases = [
        (
            "[subject]\nheight = \"tall\"\n",
            2,
            "subject.height",
            "found the text \"tall\"",
        ),
        (
            "[subject]\nheight = 1.7\nleg = \"middle\"\n",
            3,
            "subject.leg",
            "expected \"right\" or \"left\"",
        ),
        (
            "[subject]\nheight = 1.7\nheigth = 2\n",
            3,
            "subject.heigth",
            "unknown key `heigth`",
        ),
        (
            "[subject]\nheight = 1.7\n[sensors.tibia]\nposition = [0.1, 0.2]\n",
            4,
            "sensors.tibia.position",
            "expected three numbers [x, y, z] in metres",
        ),
    ];
    for (i, (body, line, key, words)) in cases.iter().enumerate() {
        let p = d.join(format!("s{i}.toml"));
        std::fs::write(&p, body).unwrap();
        let out = imupose(&["check-config", p.to_str().unwrap()], &d);
        let err = text(&out.stderr);
        assert!(!out.status.success(), "{body}");
        assert!(
            err.contains(&format!("{}:{line}:", p.display())),
            "{body:?}: {err}"
        );
        assert!(err.contains(&format!("key `{key}`")), "{body:?}: {err}");
        assert!(err.contains(words), "{body:?}: {err}");
        for raw in RAW_WORDING {
            assert!(!err.contains(raw), "{body:?}: `{raw}` in {err}");
        }
    }
    // The same fault reached through a daemon config names both files.
    let bad = d.join("s0.toml");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = \"s0.toml\"\n[replay]\nrecording = {:?}\n",
            demo_files().0.display().to_string()
        ),
    )
    .unwrap();
    let out = imupose(&["check-config", cfg.to_str().unwrap()], &d);
    let err = text(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("key `session`"), "{err}");
    assert!(err.contains(&format!("{}:2:", bad.display())), "{err}");
}

#[test]
fn check_config_recognises_a_session_file() {
    let out = imupose(&["check-config", "config/demo/session.toml"], &repo_root());
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        stdout.contains("ok: session file (not a daemon config)"),
        "{stdout}"
    );
    assert!(stdout.contains("1.72 m"), "{stdout}");
    // `run` given a session file says what it is instead of a type error.
    let out = imupose(
        &["run", "--config", "config/demo/session.toml"],
        &repo_root(),
    );
    let err = text(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("this is a session file"), "{err}");
    assert!(!err.contains("invalid type"), "{err}");
}

#[test]
fn missing_ports_and_directories_are_warnings() {
    let d = temp_dir("fh-warnings");
    std::fs::copy(demo_session(), d.join("session.toml")).unwrap();
    let wired = std::fs::read_to_string(repo_root().join("config/wired.toml"))
        .unwrap()
        .replace("demo/session.toml", "session.toml")
        .replace("[record]\n", "[record]\ndir = \"no/such/dir\"\n");
    let p = d.join("wired.toml");
    std::fs::write(&p, wired).unwrap();
    let out = imupose(&["check-config", p.to_str().unwrap()], &d);
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains(": ok: 3 wired sensors"), "{stdout}");
    for port in ["/dev/imu/tibia", "/dev/imu/thigh", "/dev/imu/back"] {
        assert!(
            stderr
                .lines()
                .any(|l| l.contains("warning") && l.contains(port) && l.contains(".port`")),
            "{port}: {stderr}"
        );
    }
    assert!(
        stderr.lines().any(|l| l.contains("key `record.dir`")
            && l.contains("warning")
            && l.contains("no/such/dir")
            && l.contains("does not exist")),
        "{stderr}"
    );
    assert_eq!(stderr.lines().count(), 4, "{stderr}");
    // A port that exists is not warned about.
    let existing = std::fs::read_to_string(&p)
        .unwrap()
        .replace("/dev/imu/tibia", "/dev/null");
    std::fs::write(&p, existing).unwrap();
    let out = imupose(&["check-config", p.to_str().unwrap()], &d);
    let stderr = text(&out.stderr);
    assert!(out.status.success());
    assert!(!stderr.contains("/dev/null"), "{stderr}");
    assert_eq!(stderr.lines().count(), 3, "{stderr}");
}

#[test]
fn init_writes_a_config_and_session_that_check_config_accepts() {
    let d = temp_dir("fh-init");
    for (flag, dir, what) in [
        ("--wired", "w", "3 wired sensors"),
        ("--dongle", "g", "1 dongle(s)"),
    ] {
        let out = imupose(&["init", "--out", dir, flag], &d);
        assert!(out.status.success(), "{}", text(&out.stderr));
        for f in ["imupose.toml", "session.toml"] {
            let body = std::fs::read_to_string(d.join(dir).join(f)).unwrap();
            assert!(
                body.lines().filter(|l| l.contains('#')).count() >= 5,
                "{f} commented: {body}"
            );
            let out = imupose(&["check-config", &format!("{dir}/{f}")], &d);
            assert!(out.status.success(), "{f}: {}", text(&out.stderr));
            assert!(text(&out.stdout).contains(": ok:"), "{}", text(&out.stdout));
        }
        let out = imupose(&["check-config", &format!("{dir}/imupose.toml")], &d);
        assert!(text(&out.stdout).contains(what), "{}", text(&out.stdout));
        assert!(
            text(&out.stderr).contains("warning"),
            "ports: {}",
            text(&out.stderr)
        );
        // Not overwritten without --force.
        let out = imupose(&["init", "--out", dir, flag], &d);
        assert!(!out.status.success());
        assert!(
            text(&out.stderr).contains("--force"),
            "{}",
            text(&out.stderr)
        );
        let out = imupose(&["init", "--out", dir, flag, "--force"], &d);
        assert!(out.status.success());
    }
    let out = imupose(&["init", "--out", "x", "--wired", "--dongle"], &d);
    assert!(!out.status.success());
}

#[test]
fn rust_log_filters_the_daemon_log_and_levels_show() {
    let d = temp_dir("fh-log");
    let (rec, session) = demo_files();
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\n[replay]\nrecording = {:?}\nrealtime = false\nloop = false\n",
            session.display().to_string(),
            rec.display().to_string()
        ),
    )
    .unwrap();
    let run = |env: &[(&str, &str)]| -> String {
        let mut c = Command::new(imupose_bin());
        c.args(["run", "--config"]).arg(&cfg).stdin(Stdio::null());
        c.env_remove("RUST_LOG").env_remove("JOURNAL_STREAM");
        for (k, v) in env {
            c.env(k, v);
        }
        let out = c.output().unwrap();
        assert!(out.status.success(), "{}", text(&out.stderr));
        text(&out.stderr)
    };
    let info = run(&[]);
    assert!(
        info.lines()
            .any(|l| l.starts_with("imupose: live stream on 127.0.0.1:")),
        "{info}"
    );
    assert!(
        info.contains("imupose: end of source: shutting down"),
        "{info}"
    );
    let quiet = run(&[("RUST_LOG", "warn")]);
    assert!(!quiet.contains("live stream on"), "{quiet}");
    // A JOURNAL_STREAM that is not our stderr (a pipe here) changes nothing.
    let other = run(&[("JOURNAL_STREAM", "1:1")]);
    assert!(
        other
            .lines()
            .any(|l| l.starts_with("imupose: live stream on")),
        "{other}"
    );
}

#[test]
fn under_systemd_without_a_journal_socket_lines_carry_priorities() {
    if Path::new("/run/systemd/journal/socket").exists() {
        println!("skipped: a journald socket exists here; its records are native, not <N> lines");
        return;
    }
    use std::os::unix::fs::MetadataExt as _;
    let d = temp_dir("fh-journal");
    let (rec, session) = demo_files();
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"127.0.0.1:0\"\n[replay]\nrecording = {:?}\nrealtime = false\nloop = false\n",
            session.display().to_string(),
            rec.display().to_string()
        ),
    )
    .unwrap();
    // stderr is a file whose device:inode is in JOURNAL_STREAM, as systemd sets it.
    let log = d.join("stderr.log");
    let f = std::fs::File::create(&log).unwrap();
    let meta = f.metadata().unwrap();
    let st = Command::new(imupose_bin())
        .args(["run", "--config"])
        .arg(&cfg)
        .env_remove("RUST_LOG")
        .env("JOURNAL_STREAM", format!("{}:{}", meta.dev(), meta.ino()))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(f)
        .status()
        .unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.lines()
            .any(|l| l.starts_with("<6>live stream on 127.0.0.1:")),
        "{text}"
    );
    assert!(text.lines().all(|l| l.starts_with('<')), "{text}");
}

#[test]
fn watch_ends_its_table_before_saying_it_reconnects() {
    let d = temp_dir("fh-watch");
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    // A daemon stand-in: hello, one sample, then it closes the connection.
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let hello = imupose_daemon::net::stream::hello_line("right", 20, None);
        s.write_all(hello.as_bytes()).unwrap();
        s.write_all(br#"{"type":"sample","seq":0,"time_s":0.0,"angles":[1,2,3,4,5,6,7],"velocities":[0,0,0,0,0,0,0],"sensor_fresh":[true,true,true],"joint_fresh":[true,true,true]}"#).unwrap();
        s.write_all(b"\n").unwrap();
        std::thread::sleep(Duration::from_millis(200));
    });
    let log = d.join("out.log");
    let f = std::fs::File::create(&log).unwrap();
    let mut child = Command::new(imupose_bin())
        .args(["watch", &addr.to_string()])
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap();
    server.join().unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let out = loop {
        let t = std::fs::read_to_string(&log).unwrap_or_default();
        if t.contains("reconnecting") {
            break t;
        }
        assert!(Instant::now() < deadline, "no reconnect message: {t:?}");
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = child.kill();
    let _ = child.wait();
    assert!(out.contains("(Ctrl-C quits)"), "{out:?}");
    assert!(!out.contains("quits)imupose"), "glued: {out:?}");
    let line = out.lines().find(|l| l.contains("reconnecting")).unwrap();
    assert!(line.starts_with("imupose watch: "), "{line:?}");
}

#[test]
fn evaluate_help_has_no_type_names() {
    let out = imupose(&["evaluate", "--help"], &repo_root());
    let help = text(&out.stdout);
    assert!(out.status.success());
    assert!(help.contains("--no-bias"), "{help}");
    assert!(!help.contains("EvalOptions"), "{help}");
}

#[test]
fn tune_with_a_small_budget_alone_works() {
    let d = temp_dir("fh-tune");
    let out = imupose(&["simulate", "--out", "s1", "--seed", "3"], &d);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let out = imupose(
        &[
            "tune",
            "--train",
            "s1",
            "--out",
            "t.toml",
            "--budget",
            "20",
            "--population",
            "4",
        ],
        &d,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(d.join("t.toml").is_file());
    let out = imupose(
        &[
            "tune", "--train", "s1", "--out", "t.toml", "--budget", "20", "--polish", "20",
        ],
        &d,
    );
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("--polish 20 must be below --budget 20"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn a_busy_port_is_blamed_on_what_asked_for_it() {
    let d = temp_dir("fh-busy");
    let holder = TcpListener::bind("127.0.0.1:0").unwrap();
    let busy = holder.local_addr().unwrap().to_string();
    let (rec, session) = demo_files();
    let out = imupose(
        &[
            "replay",
            rec.to_str().unwrap(),
            "--session",
            session.to_str().unwrap(),
            "--out",
            "a.csv",
            "--serve",
            &busy,
        ],
        &d,
    );
    let err = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!("--serve: cannot listen on {busy}")),
        "{err}"
    );
    assert!(!err.contains("[serve]"), "{err}");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "session = {:?}\n[serve]\ntcp = \"{busy}\"\n[replay]\nrecording = {:?}\n",
            session.display().to_string(),
            rec.display().to_string()
        ),
    )
    .unwrap();
    let out = imupose(&["run", "--config", cfg.to_str().unwrap()], &d);
    let err = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!(
            "{}: key `serve.tcp`: cannot listen on {busy}",
            cfg.display()
        )),
        "{err}"
    );
    drop(holder);
}

/// Top-level keys of a JSON object text, in order.
fn top_level_keys(json: &str) -> Vec<String> {
    let mut keys = Vec::new();
    let (mut depth, mut in_str, mut esc) = (0, false, false);
    let mut cur = String::new();
    let mut last_str = String::new();
    for c in json.chars() {
        if in_str {
            if esc {
                esc = false;
            } else if c == '\\' {
                esc = true;
            } else if c == '"' {
                in_str = false;
                last_str = std::mem::take(&mut cur);
                continue;
            }
            cur.push(c);
            continue;
        }
        match c {
            '"' => in_str = true,
            '{' | '[' => depth += 1,
            '}' | ']' => depth -= 1,
            ':' if depth == 1 => keys.push(std::mem::take(&mut last_str)),
            _ => {}
        }
    }
    keys
}

#[test]
fn hello_keys_come_in_the_documented_order() {
    let doc = std::fs::read_to_string(repo_root().join("docs/stream.md")).unwrap();
    let start = doc
        .find("{\"type\":\"hello\"")
        .expect("hello example in docs/stream.md");
    let end = start + doc[start..].find("```").unwrap();
    let documented = top_level_keys(&doc[start..end]);
    assert!(documented.len() >= 8, "{documented:?}");
    let d = temp_dir("fh-hello");
    let cfg = imupose_testkit::daemon::write_replay_config(
        &d,
        true,
        true,
        "[serve]\ntcp = \"127.0.0.1:0\"\n",
    );
    let daemon = DaemonProc::spawn(&cfg, &[]);
    let s = std::net::TcpStream::connect(daemon.addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).unwrap();
    assert_eq!(top_level_keys(&line), documented, "{line}");
    // `units` too.
    let u = line.find("\"units\":").unwrap();
    assert!(
        line[u..]
            .starts_with("\"units\":{\"angles\":\"deg\",\"velocities\":\"deg/s\",\"time\":\"s\"}"),
        "{line}"
    );
}

#[test]
fn angle_csv_has_no_negative_zero() {
    let d = temp_dir("fh-negzero");
    // A noise-free simulation holds still at exact zeros, where rounding gave `-0.0000`.
    let out = imupose(
        &[
            "simulate",
            "--out",
            "s",
            "--seed",
            "5",
            "--noise",
            "none",
            "--misplacement",
            "none",
        ],
        &d,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let out = imupose(
        &[
            "replay",
            "s/recording.csv",
            "--session",
            "s/session-true.toml",
            "--out",
            "a.csv",
        ],
        &d,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let csv = std::fs::read_to_string(d.join("a.csv")).unwrap();
    assert!(csv.lines().count() > 1000);
    let neg_zero = csv
        .lines()
        .flat_map(|l| l.split(','))
        .filter(|v| v.starts_with("-0.") && v.trim_start_matches("-0.").bytes().all(|b| b == b'0'))
        .count();
    assert_eq!(neg_zero, 0, "negative zeros in the angle CSV");
}

#[test]
fn docs_use_commands_the_image_has() {
    let mut files = vec![repo_root().join("README.md")];
    for e in std::fs::read_dir(repo_root().join("docs")).unwrap() {
        files.push(e.unwrap().path());
    }
    for f in files {
        let t = std::fs::read_to_string(&f).unwrap();
        for (i, l) in t.lines().enumerate() {
            assert!(
                !(l.contains("`nc ") || l.starts_with("nc ") || l.contains("| nc ")),
                "{}:{}: nc is not installed here; use `imupose watch --plain` or bash /dev/tcp: {l}",
                f.display(),
                i + 1
            );
        }
    }
}

#[test]
fn the_units_documentation_is_installed_by_the_install_guide() {
    let unit = std::fs::read_to_string(repo_root().join("systemd/imupose.service")).unwrap();
    let install = std::fs::read_to_string(repo_root().join("docs/install.md")).unwrap();
    let docs: Vec<&str> = unit
        .lines()
        .filter_map(|l| l.strip_prefix("Documentation="))
        .flat_map(str::split_whitespace)
        .collect();
    assert!(!docs.is_empty());
    for d in docs {
        if let Some(path) = d.strip_prefix("file://") {
            assert!(
                install
                    .lines()
                    .any(|l| l.contains("install") && l.contains(path)),
                "Documentation={d}: docs/install.md installs nothing there"
            );
        } else {
            assert!(d.starts_with("man:") || d.starts_with("https://"), "{d}");
        }
    }
    // Step 2 says where the session file comes from.
    let step2 = &install[install.find("## 2.").unwrap()..install.find("## 3.").unwrap()];
    assert!(step2.contains("imupose init"), "{step2}");
}
