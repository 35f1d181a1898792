//! The README's first commands stay true: the first runs the daemon on the embedded
//! default (a replay config that serves the bundled recording), the second is the test
//! command that `.ci/run` calls. This runs that daemon config for a moment and reads the
//! stream.

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use imupose_e2e::{imupose_bin, repo_root};

fn first_block() -> Vec<String> {
    let text = std::fs::read_to_string(repo_root().join("README.md")).unwrap();
    let mut lines = text.lines().skip_while(|l| !l.starts_with("```")).skip(1);
    lines
        .by_ref()
        .take_while(|l| !l.starts_with("```"))
        .map(str::to_string)
        .collect()
}

#[test]
fn readme_first_commands_are_the_daemon_and_the_ci_test_command() {
    let block = first_block();
    assert_eq!(block.len(), 2, "{block:?}");
    assert!(
        block[0].contains("-p imupose -- run --config config/replay.toml"),
        "{}",
        block[0]
    );
    let ci = std::fs::read_to_string(repo_root().join(".ci/run")).unwrap();
    assert!(
        ci.lines().any(|l| l.trim() == block[1].trim()),
        ".ci/run must call `{}`",
        block[1]
    );
}

#[test]
fn the_embedded_default_config_serves_the_bundled_recording() {
    let config = repo_root().join("config/replay.toml");
    let out = Command::new(imupose_bin())
        .arg("check-config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Same config on another port so as not to collide with a running demo.
    let dir = std::env::temp_dir().join(format!("imupose-readme-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(&config)
        .unwrap()
        .replace("127.0.0.1:7600", "127.0.0.1:0")
        .replace(
            "\"demo/",
            &format!("\"{}/config/demo/", repo_root().display()),
        );
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let text = text
        .replace("127.0.0.1:0", &format!("127.0.0.1:{port}"))
        // The dashboard ([serve] http) on an ephemeral port too.
        .replace("127.0.0.1:7601", "127.0.0.1:0");
    let cfg = dir.join("replay.toml");
    std::fs::write(&cfg, text).unwrap();
    let mut child = Command::new(imupose_bin())
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let stream = loop {
        if let Ok(s) = TcpStream::connect(("127.0.0.1", port)) {
            break s;
        }
        assert!(Instant::now() < deadline, "daemon did not listen");
        std::thread::sleep(Duration::from_millis(50));
    };
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut lines = BufReader::new(stream).lines();
    let hello = lines.next().unwrap().unwrap();
    assert!(hello.contains("\"type\":\"hello\""), "{hello}");
    let mut samples = 0;
    for line in lines.by_ref().take(400) {
        if line.unwrap().contains("\"type\":\"sample\"") {
            samples += 1;
        }
    }
    child.kill().ok();
    child.wait().ok();
    std::fs::remove_dir_all(&dir).ok();
    assert!(samples > 300, "{samples} samples");
}
