//! `imupose docs`: prints a page of the repository's `docs/`, compiled into the binary so
//! that an installed `imupose` carries the reference of its own formats.

use anyhow::{Result, bail};

/// Arguments of `imupose docs`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The page to print (Markdown, on stdout): formats, stream, report, archive or estimator. Without it,
    /// the list of pages.
    #[arg(value_name = "PAGE")]
    pub page: Option<String>,
}

/// The pages compiled in: name, what it is, its text (docs/NAME.md, byte for byte).
pub const PAGES: &[(&str, &str, &str)] = &[
    (
        "formats",
        "data formats and conventions: recording and angle CSV, session, tuning and config files, angle definitions, the live stream",
        include_str!("../../../../docs/formats.md"),
    ),
    (
        "stream",
        "the live stream's behaviour: TCP, Server-Sent Events, WebSocket, rates, slow clients",
        include_str!("../../../../docs/stream.md"),
    ),
    (
        "report",
        "the single-leg-squat report: how repetitions are found, the measures, reps.csv and curves.csv",
        include_str!("../../../../docs/report.md"),
    ),
    (
        "archive",
        "the archive: sessions by patient, what is stored, crashes, reindex, export and delete",
        include_str!("../../../../docs/archive.md"),
    ),
    (
        "estimator",
        "the estimator: what each step does, what it buys, how fast and how accurate it is",
        include_str!("../../../../docs/estimator.md"),
    ),
];

/// The text of page `name`, if the binary has it.
pub fn page(name: &str) -> Option<&'static str> {
    let name = name.strip_suffix(".md").unwrap_or(name);
    PAGES
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|(_, _, text)| *text)
}

/// Runs the verb: the page on stdout, or the list of pages; an unknown page is one error
/// line naming the known ones.
pub fn run(args: Args) -> Result<()> {
    match args.page {
        None => {
            let width = PAGES.iter().map(|(n, _, _)| n.len()).max().unwrap_or(0);
            for (name, about, _) in PAGES {
                println!("{name:<width$}  {about}");
            }
            println!("print one with `imupose docs PAGE` (Markdown; the same as docs/PAGE.md)");
        }
        Some(name) => match page(&name) {
            Some(text) => print!("{text}"),
            None => {
                let known: Vec<&str> = PAGES.iter().map(|(n, _, _)| *n).collect();
                bail!("no page `{name}`: the pages are {}", known.join(", "));
            }
        },
    }
    Ok(())
}
