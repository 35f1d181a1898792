//! The rules of docs/architecture.md, checked on the sources: the model and pipeline
//! crates do no I/O, and the 3-Space codec knows no ports.

use std::path::{Path, PathBuf};

use imupose_e2e::repo_root;

/// The non-test part of every `.rs` file under `dir`: files named `tests.rs` or
/// `*_tests.rs` are skipped, and each file is cut at its first `#[cfg(test)]`.
fn sources(dir: &Path) -> Vec<(PathBuf, String)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if !name.ends_with(".rs") || name == "tests.rs" || name.ends_with("_tests.rs") {
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            let cut = text.find("#[cfg(test)]").unwrap_or(text.len());
            out.push((p, text[..cut].to_string()));
        }
    }
    assert!(!out.is_empty(), "no sources under {}", dir.display());
    out
}

/// Lines of `dir`'s non-test sources that contain any of `words` (outside comments).
fn offending(dir: &Path, words: &[&str]) -> Vec<String> {
    let mut bad = Vec::new();
    for (p, text) in sources(dir) {
        for (i, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            if let Some(w) = words.iter().find(|w| code.contains(*w)) {
                bad.push(format!("{}:{}: `{w}`: {}", p.display(), i + 1, line.trim()));
            }
        }
    }
    bad
}

const IO: [&str; 9] = [
    "std::fs",
    "std::net",
    "std::io",
    "std::thread",
    "std::process",
    "std::env",
    "SystemTime",
    "Instant",
    "println!",
];

/// The keys of a manifest's `[dependencies]` table.
fn dependencies(manifest: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(manifest).unwrap();
    let mut inside = false;
    let mut out = Vec::new();
    for l in text.lines().map(str::trim) {
        if l.starts_with('[') {
            inside = l == "[dependencies]";
        } else if inside
            && !l.starts_with('#')
            && let Some((k, _)) = l.split_once('=')
        {
            out.push(k.trim().to_string());
        }
    }
    out
}

#[test]
fn the_model_crate_does_no_io() {
    let root = repo_root().join("crates/model");
    let bad = offending(&root.join("src"), &IO);
    assert!(
        bad.is_empty(),
        "I/O in the model crate:\n{}",
        bad.join("\n")
    );
    let deps = dependencies(&root.join("Cargo.toml"));
    for d in &deps {
        // imupose-types: the shared sample type, a crate with no dependencies (checked below)
        assert!(
            ["nalgebra", "imupose-types"].contains(&d.as_str()),
            "model depends on {d}: only math belongs there (the simulator and rand live in crates/sim)"
        );
    }
    let types = dependencies(&repo_root().join("crates/types/Cargo.toml"));
    assert!(
        types.is_empty(),
        "crates/types must stay dependency-free: {types:?}"
    );
    let bad = offending(&repo_root().join("crates/types/src"), &IO);
    assert!(
        bad.is_empty(),
        "I/O in the types crate:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_pipeline_crate_does_no_io() {
    let root = repo_root().join("crates/pipeline");
    let bad = offending(&root.join("src"), &IO);
    assert!(
        bad.is_empty(),
        "I/O in the pipeline crate:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_codec_knows_no_ports() {
    let codec = repo_root().join("crates/threespace/src/codec");
    let bad = offending(
        &codec,
        &[
            "serialport",
            "nix::",
            "std::fs",
            "std::net",
            "std::thread",
            "std::io::Read",
            "File::",
            "crate::driver",
            "crate::emulator",
        ],
    );
    assert!(
        bad.is_empty(),
        "the codec touches ports:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_scanner_sees_what_it_looks_for() {
    // The check itself: a source with I/O is caught, a comment or a test module is not.
    let dir = std::env::temp_dir().join(format!("imupose-e2e-{}-arch-rules", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("a.rs"),
        "// std::fs in a comment\nfn f() {}\n#[cfg(test)]\nmod t { use std::fs; }\n",
    )
    .unwrap();
    assert!(offending(&dir, &IO).is_empty());
    std::fs::write(
        dir.join("b.rs"),
        "fn g() { let _ = std::fs::read(\"x\"); }\n",
    )
    .unwrap();
    let bad = offending(&dir, &IO);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert!(bad[0].contains("b.rs:1"), "{bad:?}");
}
