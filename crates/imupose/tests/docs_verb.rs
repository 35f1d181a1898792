//! `imupose docs`: the pages compiled into the binary are the repository's `docs/` files,
//! byte for byte, so that the installed reference cannot drift from the one in the tree.

use imupose_testkit::{assert_clean_failure, bin, repo_root, stdout_of};

#[test]
fn printed_pages_are_the_files_in_the_repository() {
    for name in ["formats", "stream", "report", "archive", "estimator"] {
        let file = std::fs::read_to_string(repo_root().join(format!("docs/{name}.md")))
            .expect("read the page");
        let printed = stdout_of(&["docs", name]);
        assert!(
            printed == file,
            "`imupose docs {name}` differs from docs/{name}.md (rebuild the binary)"
        );
    }
    // `formats.md` is accepted for `formats`.
    assert_eq!(
        stdout_of(&["docs", "formats.md"]),
        stdout_of(&["docs", "formats"])
    );
}

#[test]
fn the_page_says_how_to_print_it() {
    let text = stdout_of(&["docs", "formats"]);
    assert!(text.contains("`imupose docs formats`"), "{}", &text[..400]);
    for anchor in [
        "## Raw recording CSV",
        "### Angle definitions",
        "## Session file",
        "## Live stream",
    ] {
        assert!(text.contains(anchor), "{anchor}");
    }
}

#[test]
fn without_a_page_it_lists_them() {
    let list = stdout_of(&["docs"]);
    for name in ["formats", "stream", "report", "archive", "estimator"] {
        assert!(
            list.lines().any(|l| l.starts_with(&format!("{name} "))),
            "{name} listed: {list}"
        );
    }
}

#[test]
fn an_unknown_page_fails_with_one_line_naming_the_known_ones() {
    let out = bin().args(["docs", "nope"]).output().expect("run imupose");
    assert_clean_failure(&out, &["nope", "formats", "stream", "estimator"]);
    assert!(out.stdout.is_empty());
}
