//! Line-by-line reading of the project's CSV files (raw recording, joint angles, phases)
//! on the `csv` crate, with each line's number and each cell's column for the readers'
//! one-line errors, and `#` comment lines kept as text.

use std::path::Path;

use anyhow::{Context, Result};

/// One line of a CSV file as [`for_each_line`] hands it over.
pub(crate) enum Line<'r> {
    /// A line that begins with `#`: its text after the `#`.
    Comment(String),
    /// Any other line that is not blank.
    Row(Row<'r>),
}

/// A row's cells, as the `csv` crate split them, with where they stand in the file.
pub(crate) struct Row<'r> {
    /// Line number, 1-based.
    pub(crate) line: u64,
    record: &'r csv::ByteRecord,
    /// The last line of a file that does not end with a newline (what a crash mid-write
    /// leaves).
    pub(crate) unterminated_tail: bool,
}

impl Row<'_> {
    pub(crate) fn len(&self) -> usize {
        self.record.len()
    }

    /// Cell `i` (0-based, untrimmed) with its column (1-based, in bytes from the line's
    /// start); `(column after the line, "")` past the last cell.
    pub(crate) fn cell(&self, i: usize) -> (usize, &str) {
        let col = 1
            + (0..i.min(self.record.len()))
                .map(|j| self.record[j].len() + 1)
                .sum::<usize>();
        let text = self
            .record
            .get(i)
            .map(|b| std::str::from_utf8(b).unwrap_or(""))
            .unwrap_or("");
        (col, text)
    }
}

/// Runs `on` over every comment and non-blank line of `text`, split into cells by the `csv`
/// crate: commas, `\n` or `\r\n` line ends (a cell may end in the `\r`: trim it), rows of any length (the readers check them), no
/// quoting (neither format quotes, and a `"` in a comment must not open a field that runs
/// over the following lines). Errors name `path`, the line and the column.
pub(crate) fn for_each_line(
    text: &str,
    path: &Path,
    mut on: impl FnMut(Line<'_>) -> Result<()>,
) -> Result<()> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .quoting(false)
        // `\n` alone ends a line and the `\r` of `\r\n` stays in the last cell (cells are
        // trimmed): with csv's default CRLF terminator, positions after a `\r\n` lag one line
        // and one byte (BurntSushi/rust-csv#395, open)
        .terminator(csv::Terminator::Any(b'\n'))
        .from_reader(text.as_bytes());
    // where the last line starts when the file does not end with a newline
    let tail_start = (!text.is_empty() && !text.ends_with('\n'))
        .then(|| text.rfind('\n').map_or(0, |i| i + 1) as u64);
    let mut record = csv::ByteRecord::new();
    loop {
        let more = reader
            .read_byte_record(&mut record)
            .with_context(|| format!("{}: unreadable CSV", path.display()))?;
        if !more {
            return Ok(());
        }
        let Some(pos) = record.position() else {
            continue;
        };
        if record.as_slice().is_empty() && record.len() <= 1 {
            continue;
        }
        if record.get(0).is_some_and(|c| c.starts_with(b"#")) {
            // no quoting: the cells joined by commas are the line as written
            let line = record
                .iter()
                .map(|c| String::from_utf8_lossy(c))
                .collect::<Vec<_>>()
                .join(",");
            let line = line.strip_suffix('\r').unwrap_or(&line);
            on(Line::Comment(line[1..].to_string()))?;
            continue;
        }
        if record.len() == 1 && record[0].iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        on(Line::Row(Row {
            line: pos.line(),
            record: &record,
            unterminated_tail: tail_start == Some(pos.byte()),
        }))?;
    }
}
