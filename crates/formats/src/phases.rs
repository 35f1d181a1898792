//! Phase windows (`phases.csv` in a real trial's directory, docs/formats.md): named spans of
//! the recording's clock scored separately by `imupose evaluate --real`, and the command
//! line's `NAME=START:END` form.

use std::path::Path;

use anyhow::{Context, Result, bail};

use crate::csvlines::{Line, for_each_line};

/// A scored window of a trial.
#[derive(Clone, Debug, PartialEq)]
pub struct Phase {
    /// Its name (e.g. `standing`, `walking`, `sit_to_stand`).
    pub name: String,
    /// Start, s (recording clock).
    pub start_s: f64,
    /// End, s.
    pub end_s: f64,
}

impl Phase {
    /// Parses `NAME=START:END` (seconds), the command line's form.
    pub fn parse(text: &str) -> Result<Phase> {
        let (name, range) = text
            .split_once('=')
            .with_context(|| format!("phase {text:?}: expected NAME=START:END (seconds)"))?;
        let (a, b) = range
            .split_once(':')
            .with_context(|| format!("phase {text:?}: expected NAME=START:END (seconds)"))?;
        let num = |v: &str| -> Result<f64> {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .with_context(|| format!("phase {text:?}: {v:?} is not a number of seconds"))
        };
        let p = Phase {
            name: name.trim().to_string(),
            start_s: num(a)?,
            end_s: num(b)?,
        };
        if p.name.is_empty() || p.end_s <= p.start_s {
            bail!("phase {text:?}: needs a name and an end after its start");
        }
        Ok(p)
    }
}

/// Reads a `phases.csv`: `#` comments, the header `phase,start_s,end_s`, then one row per
/// window (seconds on the recording's clock). Errors name the file and the line.
pub fn read_phases(path: &Path) -> Result<Vec<Phase>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let p = path.display();
    let mut out = Vec::new();
    let mut header = false;
    for_each_line(&text, path, |line| {
        let Line::Row(row) = line else {
            return Ok(());
        };
        let line_no = row.line;
        let cols: Vec<&str> = (0..row.len()).map(|i| row.cell(i).1.trim()).collect();
        if !header {
            if cols != ["phase", "start_s", "end_s"] {
                bail!("{p}:{line_no}: expected the header phase,start_s,end_s");
            }
            header = true;
            return Ok(());
        }
        if cols.len() != 3 {
            bail!("{p}:{line_no}: expected 3 columns, found {}", cols.len());
        }
        out.push(
            Phase::parse(&format!("{}={}:{}", cols[0], cols[1], cols[2]))
                .with_context(|| format!("{p}:{line_no}"))?,
        );
        Ok(())
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<Vec<Phase>> {
        let dir = imupose_testkit::temp_dir("phases");
        let path = dir.join("phases.csv");
        std::fs::write(&path, text).unwrap();
        read_phases(&path)
    }

    #[test]
    fn rows_comments_crlf_and_spaces() {
        let p = read("# windows\r\nphase, start_s, end_s\r\nstanding,1.0,10.7\r\n\r\nwalking , 10.72 , 21.93\r\n")
            .unwrap();
        assert_eq!(
            p,
            vec![
                Phase {
                    name: "standing".into(),
                    start_s: 1.0,
                    end_s: 10.7
                },
                Phase {
                    name: "walking".into(),
                    start_s: 10.72,
                    end_s: 21.93
                },
            ]
        );
    }

    #[test]
    fn faults_name_the_line() {
        for (text, want) in [
            ("phase,start,end\n", "phases.csv:1: expected the header"),
            (
                "# c\nphase,start_s,end_s\nstanding,1,2,3\n",
                "phases.csv:3: expected 3 columns",
            ),
            ("phase,start_s,end_s\nstanding,1,x\n", "phases.csv:2"),
            ("phase,start_s,end_s\nstanding,2,1\n", "phases.csv:2"),
        ] {
            let e = format!("{:#}", read(text).unwrap_err());
            assert!(e.contains(want), "{text:?} -> {e}");
        }
        assert!(read("").unwrap().is_empty());
    }
}
