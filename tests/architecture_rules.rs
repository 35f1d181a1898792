//! The rules of docs/architecture.md, checked on the sources and manifests: the model and
//! pipeline crates do no I/O, the 3-Space codec knows no ports, the formats and offline
//! crates hold no network, each crate depends only on the crates drawn below it, and no
//! two modules of a crate import each other in a circle.

use std::path::{Path, PathBuf};

use imupose_testkit::repo_root;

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

/// What only the daemon and the binary may touch: the network, threads of their own,
/// processes.
const NETWORK: [&str; 5] = [
    "std::net",
    "std::thread",
    "std::process",
    "tokio",
    "TcpStream",
];

#[test]
fn the_formats_offline_and_archive_crates_hold_no_network() {
    for dir in [
        "crates/formats/src",
        "crates/offline/src",
        "crates/archive/src",
    ] {
        let bad = offending(&repo_root().join(dir), &NETWORK);
        assert!(
            bad.is_empty(),
            "network, threads or processes in {dir} (they belong to the daemon or the binary):\n{}",
            bad.join("\n")
        );
    }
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
    let dir = imupose_testkit::temp_dir("arch-rules");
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
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert!(bad[0].contains("b.rs:1"), "{bad:?}");
}

// ---------------------------------------------------------------------------------------
// The crates' arrows (docs/architecture.md, "Crates"): which crate may depend on which.

/// Every workspace crate and the workspace crates it may name in `[dependencies]`, lowest
/// first: a crate names only crates above it in this list, so the arrows point one way.
const CRATES: [(&str, &str, &[&str]); 10] = [
    ("crates/types", "imupose-types", &[]),
    ("crates/model", "imupose-model", &["imupose-types"]),
    (
        "crates/sim",
        "imupose-sim",
        &["imupose-types", "imupose-model"],
    ),
    (
        "crates/threespace",
        "imupose-threespace",
        &["imupose-types"],
    ),
    (
        "crates/pipeline",
        "imupose-pipeline",
        &["imupose-types", "imupose-model"],
    ),
    (
        "crates/formats",
        "imupose-formats",
        &["imupose-types", "imupose-model", "imupose-pipeline"],
    ),
    (
        "crates/offline",
        "imupose-offline",
        &[
            "imupose-types",
            "imupose-model",
            "imupose-sim",
            "imupose-pipeline",
            "imupose-formats",
        ],
    ),
    (
        "crates/archive",
        "imupose-archive",
        &["imupose-types", "imupose-formats", "imupose-offline"],
    ),
    (
        "crates/daemon",
        "imupose-daemon",
        &[
            "imupose-types",
            "imupose-model",
            "imupose-pipeline",
            "imupose-threespace",
            "imupose-formats",
            "imupose-offline",
            "imupose-archive",
        ],
    ),
    (
        "crates/imupose",
        "imupose",
        &[
            "imupose-types",
            "imupose-model",
            "imupose-sim",
            "imupose-pipeline",
            "imupose-threespace",
            "imupose-formats",
            "imupose-offline",
            "imupose-archive",
            "imupose-daemon",
        ],
    ),
];

/// The keys of a manifest's `table` (`[dependencies]`, `[dev-dependencies]`).
fn table_keys(manifest: &Path, table: &str) -> Vec<String> {
    let text = std::fs::read_to_string(manifest).unwrap();
    let mut inside = false;
    let mut out = Vec::new();
    for l in text.lines().map(str::trim) {
        if l.starts_with('[') {
            inside = l == format!("[{table}]");
        } else if inside
            && !l.starts_with('#')
            && let Some((k, _)) = l.split_once('=')
        {
            out.push(k.trim().to_string());
        }
    }
    out
}

/// The workspace members of the root manifest.
fn members() -> Vec<String> {
    let text = std::fs::read_to_string(repo_root().join("Cargo.toml")).unwrap();
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("members"))
        .expect("members = [...] on one line");
    line.split('"')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect()
}

#[test]
fn the_crates_depend_as_drawn() {
    // The table is drawn one way: each crate names only crates listed before it.
    for (i, (_, name, allowed)) in CRATES.iter().enumerate() {
        for a in *allowed {
            assert!(
                CRATES[..i].iter().any(|(_, n, _)| n == a),
                "{name} may depend on {a}, which is not above it in CRATES"
            );
        }
    }
    // Every member is drawn (the test kit is dev-only: it is checked below).
    for m in members() {
        assert!(
            CRATES.iter().any(|(dir, _, _)| *dir == m) || m == "crates/testkit",
            "workspace member {m} is not drawn in CRATES (tests/architecture_rules.rs)"
        );
    }
    let internal = |k: &str| k.starts_with("imupose");
    for (dir, name, allowed) in CRATES {
        let manifest = repo_root().join(dir).join("Cargo.toml");
        for d in table_keys(&manifest, "dependencies") {
            if internal(&d) {
                assert!(
                    allowed.contains(&d.as_str()),
                    "{name} depends on {d}: not an arrow of docs/architecture.md (tests/architecture_rules.rs, CRATES)"
                );
            }
        }
        // A dev-dependency must not close a loop: the crate it names must not itself
        // depend, directly or not, on this crate.
        for d in table_keys(&manifest, "dev-dependencies") {
            if !internal(&d) || d == "imupose-testkit" {
                continue;
            }
            let mut stack = vec![d.clone()];
            let mut seen = Vec::new();
            while let Some(c) = stack.pop() {
                assert!(
                    c != name,
                    "{name} dev-depends on {d}, which depends on {name}: a loop through dev-dependencies"
                );
                if seen.contains(&c) {
                    continue;
                }
                if let Some((_, _, deps)) = CRATES.iter().find(|(_, n, _)| *n == c) {
                    stack.extend(deps.iter().map(|s| s.to_string()));
                }
                seen.push(c);
            }
        }
    }
    // No crate depends on the test kit outside its tests (the end-to-end package, the
    // root manifest, is test support itself: its lib, tests/support, may).
    for m in members() {
        let deps = table_keys(&repo_root().join(&m).join("Cargo.toml"), "dependencies");
        assert!(
            !deps.iter().any(|d| d == "imupose-testkit"),
            "{m} depends on the test kit outside [dev-dependencies]"
        );
    }
}

// ---------------------------------------------------------------------------------------
// No circle between modules.
//
// Inside each crate, the modules that share a parent must not import each other in a
// circle: `net::http` may use `net::stream`, but then nothing under `net::stream` may use
// `net::http`. A file counts as part of the module it sits in (`net/http/request.rs` is
// in `net::http`), and a module's own file (`lib.rs`, `mod.rs`) is the room its children
// are furniture in: the edges between a parent and its children are not counted.
// Edges are the paths a file names: `crate::a::b`, `super::x`, `self::x` (in `use` lines
// and in code, `{...}` groups included), outside comments and test modules.

/// The module path of each source file under `src` (`lib.rs` and `main.rs`: the root).
fn module_files(src: &Path) -> Vec<(Vec<String>, PathBuf, String)> {
    let mut out = Vec::new();
    for (p, text) in sources(src) {
        let rel = p.strip_prefix(src).unwrap();
        let mut segs: Vec<String> = rel
            .iter()
            .map(|s| s.to_string_lossy().trim_end_matches(".rs").to_string())
            .collect();
        let last = segs.pop().unwrap();
        if !["mod", "lib", "main"].contains(&last.as_str()) {
            segs.push(last);
        }
        out.push((segs, p, text));
    }
    out
}

/// The paths a source names, as segment lists, with the line they are on; `from` is the
/// file's module path (to resolve `super::` and `self::`).
fn named_paths(text: &str, from: &[String]) -> Vec<(Vec<String>, usize)> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        // Bytes: the paths are ASCII, the rest of the line need not be.
        let code = line.split("//").next().unwrap_or("").as_bytes();
        let ident = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
        let word = |r: &[u8]| -> String {
            String::from_utf8_lossy(&r[..r.iter().take_while(|c| ident(**c)).count()]).into_owned()
        };
        let mut i = 0;
        while i < code.len() {
            let start = i;
            let word_start = start == 0 || !(ident(code[start - 1]) || code[start - 1] == b':');
            let head = ["crate::", "super::", "self::"]
                .into_iter()
                .find(|h| code[start..].starts_with(h.as_bytes()));
            let (Some(h), true) = (head, word_start) else {
                i += 1;
                continue;
            };
            // Resolve the head: crate:: is the root, each super:: one level up.
            let mut segs: Vec<String> = match h {
                "crate::" => Vec::new(),
                "self::" => from.to_vec(),
                _ => from[..from.len().saturating_sub(1)].to_vec(),
            };
            i = start + h.len();
            while code[i..].starts_with(b"super::") {
                segs.pop();
                i += "super::".len();
            }
            loop {
                let rest = &code[i..];
                let w = word(rest);
                if !w.is_empty() {
                    i += w.len();
                    segs.push(w);
                    if code[i..].starts_with(b"::") {
                        i += 2;
                        continue;
                    }
                } else if rest.first() == Some(&b'{') {
                    // A group: each member names a path below `segs` (first segment).
                    let close = rest.iter().position(|c| *c == b'}').unwrap_or(rest.len());
                    for item in rest[1..close].split(|c| *c == b',') {
                        let item = item.trim_ascii_start();
                        let first = word(item);
                        if !first.is_empty() && first != "self" {
                            let mut s = segs.clone();
                            s.push(first);
                            out.push((s, n + 1));
                        }
                    }
                    i += close;
                }
                out.push((segs, n + 1));
                break;
            }
        }
    }
    out
}

/// The circles among sibling modules of the crate whose sources are under `src`, each as
/// `a -> b -> a` with the places that draw its edges.
fn module_circles(src: &Path) -> Vec<String> {
    use std::collections::{BTreeMap, BTreeSet};
    let files = module_files(src);
    let modules: BTreeSet<Vec<String>> = files.iter().map(|(m, _, _)| m.clone()).collect();
    // parent module -> (child, child) -> where
    let mut edges: BTreeMap<Vec<String>, BTreeMap<(String, String), String>> = BTreeMap::new();
    for (from, path, text) in &files {
        for (segs, line) in named_paths(text, from) {
            // The longest prefix that is a module of this crate.
            let Some(to) = (0..=segs.len())
                .rev()
                .map(|k| segs[..k].to_vec())
                .find(|p| modules.contains(p))
            else {
                continue;
            };
            let k = from.iter().zip(&to).take_while(|(a, b)| a == b).count();
            if k == from.len() || k == to.len() {
                continue; // the same module, a parent or a child
            }
            edges
                .entry(from[..k].to_vec())
                .or_default()
                .entry((from[k].clone(), to[k].clone()))
                .or_insert_with(|| format!("{}:{line}", path.display()));
        }
    }
    let mut circles = Vec::new();
    for (parent, es) in &edges {
        let nodes: BTreeSet<&String> = es.keys().flat_map(|(a, b)| [a, b]).collect();
        // Depth-first search for a back edge; each circle is reported once per start.
        fn visit<'a>(
            n: &'a String,
            es: &'a BTreeMap<(String, String), String>,
            path: &mut Vec<&'a String>,
            done: &mut BTreeSet<&'a String>,
            found: &mut Vec<Vec<&'a String>>,
        ) {
            if let Some(i) = path.iter().position(|p| *p == n) {
                found.push(path[i..].to_vec());
                return;
            }
            if done.contains(n) {
                return;
            }
            path.push(n);
            for (a, b) in es.keys() {
                if a == n {
                    visit(b, es, path, done, found);
                }
            }
            path.pop();
            done.insert(n);
        }
        let mut done = BTreeSet::new();
        let mut found = Vec::new();
        for n in nodes {
            visit(n, es, &mut Vec::new(), &mut done, &mut found);
        }
        let room = if parent.is_empty() {
            "crate".to_string()
        } else {
            format!("crate::{}", parent.join("::"))
        };
        for c in found {
            let mut s = format!("in {room}: ");
            for (i, a) in c.iter().enumerate() {
                let b = c[(i + 1) % c.len()];
                s += &format!("{a} -> {b} ({}); ", es[&((*a).clone(), b.clone())]);
            }
            circles.push(s);
        }
    }
    circles
}

#[test]
fn no_circle_between_modules() {
    let mut bad = Vec::new();
    for m in members() {
        bad.extend(module_circles(&repo_root().join(&m).join("src")));
    }
    assert!(
        bad.is_empty(),
        "modules that import each other in a circle:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_circle_finder_sees_a_circle() {
    let dir = imupose_testkit::temp_dir("arch-circles");
    std::fs::create_dir_all(dir.join("net")).unwrap();
    let w = |p: &str, t: &str| std::fs::write(dir.join(p), t).unwrap();
    w(
        "lib.rs",
        "pub mod a;\npub mod b;\npub mod net;\nuse a::X;\n",
    );
    // a -> b through a group, b -> a through `super::`: a circle at the root.
    w("a.rs", "use crate::{b::Y, net};\npub struct X;\n");
    w("b.rs", "pub struct Y;\nfn f() { let _ = super::a::X; }\n");
    // Inside net: http -> stream only, and children using their parent: no circle.
    w(
        "net/mod.rs",
        "pub mod http;\npub mod stream;\npub struct Opts;\nuse stream::S;\n",
    );
    w("net/http.rs", "use super::stream::S;\nuse super::Opts;\n");
    w(
        "net/stream.rs",
        "pub struct S;\n// crate::net::http in a comment\nuse crate::net::Opts;\n#[cfg(test)]\nmod t { use crate::net::http; }\n",
    );
    let found = module_circles(&dir);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(found[0].starts_with("in crate: a -> b"), "{found:?}");
    assert!(found[0].contains("b.rs:2"), "{found:?}");
}
