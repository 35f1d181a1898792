//! The contract fixtures that tests read are vendored into the repository (so that the
//! suite passes in a clone with nothing beside it), and each vendored copy is byte for
//! byte the file of `../shared/docs` it was taken from, whenever `../shared` sits beside
//! the checkout (as in CI). Without `../shared` the comparison is skipped, and says so.

use std::path::{Path, PathBuf};

use imupose_testkit::repo_root;

/// (vendored copy, relative to the repository; source, relative to `shared/`).
const VENDORED: [(&str, &str); 3] = [
    (
        "crates/model/tests/data/kinematics-golden.json",
        "docs/kinematics-golden.json",
    ),
    (
        "crates/threespace/tests/data/threespace-command-table.json",
        "docs/threespace-command-table.json",
    ),
    (
        "crates/threespace/tests/data/threespace-test-vectors.json",
        "docs/threespace-test-vectors.json",
    ),
];

/// `$IMUPOSE_SHARED` when set, else `../shared` beside the repository.
fn shared_dir() -> PathBuf {
    match std::env::var_os("IMUPOSE_SHARED") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => repo_root().join("../shared"),
    }
}

/// Differences between the vendored copies and `shared`, one line each.
fn differences(root: &Path, shared: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for (copy, source) in VENDORED {
        let copy_p = root.join(copy);
        let source_p = shared.join(source);
        let a = match std::fs::read(&copy_p) {
            Ok(a) => a,
            Err(e) => {
                out.push(format!(
                    "{}: cannot read the vendored copy: {e}",
                    copy_p.display()
                ));
                continue;
            }
        };
        match std::fs::read(&source_p) {
            Ok(b) if a == b => {}
            Ok(_) => out.push(format!(
                "{copy} differs from {}: copy it again (cp {} {copy})",
                source_p.display(),
                source_p.display()
            )),
            Err(e) => out.push(format!("{}: cannot read: {e}", source_p.display())),
        }
    }
    out
}

#[test]
fn every_vendored_fixture_exists_in_the_repository() {
    for (copy, _) in VENDORED {
        let p = repo_root().join(copy);
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        serde_json::from_str::<serde_json::Value>(&text)
            .unwrap_or_else(|e| panic!("{}: not JSON: {e}", p.display()));
    }
}

#[test]
fn vendored_fixtures_equal_shared_when_it_is_beside_the_checkout() {
    let shared = shared_dir();
    if !shared.join("docs").is_dir() {
        println!(
            "skipped: {} is not there (a clone with nothing beside it); the vendored copies are used as they are",
            shared.display()
        );
        return;
    }
    let diffs = differences(&repo_root(), &shared);
    assert!(diffs.is_empty(), "{}", diffs.join("\n"));
}

#[test]
fn the_comparison_catches_a_changed_copy() {
    // A fake `shared/` whose files equal the copies but one, which differs by one byte.
    let dir = imupose_testkit::temp_dir("vendored-changed");
    std::fs::create_dir_all(dir.join("docs")).unwrap();
    for (copy, source) in VENDORED {
        std::fs::copy(repo_root().join(copy), dir.join(source)).unwrap();
    }
    assert!(differences(&repo_root(), &dir).is_empty());
    let changed = dir.join(VENDORED[1].1);
    let mut bytes = std::fs::read(&changed).unwrap();
    bytes.push(b'\n');
    std::fs::write(&changed, bytes).unwrap();
    let diffs = differences(&repo_root(), &dir);
    assert_eq!(diffs.len(), 1, "{diffs:?}");
    assert!(
        diffs[0].contains("threespace-command-table.json differs"),
        "{diffs:?}"
    );
}
