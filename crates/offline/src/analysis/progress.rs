//! A one-line progress bar with ETA on standard error, drawn only when standard error is
//! a terminal (nothing is written to pipes and log files).

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// Progress of a known amount of work.
pub struct Progress {
    label: String,
    total: usize,
    start: Instant,
    last: Option<Instant>,
    enabled: bool,
}

impl Progress {
    /// A bar for `total` units of work; drawn only if stderr is a terminal.
    pub fn new(label: &str, total: usize) -> Progress {
        Progress {
            label: label.to_string(),
            total: total.max(1),
            start: Instant::now(),
            last: None,
            enabled: std::io::stderr().is_terminal(),
        }
    }

    /// The line for `done` units and a free-form `note`.
    pub fn line(&self, done: usize, note: &str, elapsed: Duration) -> String {
        let frac = (done as f64 / self.total as f64).clamp(0.0, 1.0);
        let width = 28;
        let filled = (frac * width as f64).round() as usize;
        let eta = if done > 0 && done < self.total {
            let s = elapsed.as_secs_f64() * (self.total - done) as f64 / done as f64;
            format!("ETA {}:{:02}", s as u64 / 60, s as u64 % 60)
        } else {
            format!("{:.1} s", elapsed.as_secs_f64())
        };
        format!(
            "{} [{}{}] {done}/{} {note} {eta}",
            self.label,
            "#".repeat(filled),
            ".".repeat(width - filled),
            self.total
        )
    }

    /// Redraws the bar (at most every 100 ms, and always at the end).
    pub fn update(&mut self, done: usize, note: &str) {
        if !self.enabled {
            return;
        }
        let now = Instant::now();
        if done < self.total
            && self
                .last
                .is_some_and(|l| now.duration_since(l) < Duration::from_millis(100))
        {
            return;
        }
        self.last = Some(now);
        let line = self.line(done, note, now.duration_since(self.start));
        let mut e = std::io::stderr().lock();
        let _ = write!(e, "\r\x1b[2K{line}");
        let _ = e.flush();
    }

    /// Prints a message line on stderr (clearing the bar first when it is drawn).
    pub fn message(&mut self, text: &str) {
        let mut e = std::io::stderr().lock();
        if self.enabled {
            let _ = write!(e, "\r\x1b[2K");
        }
        let _ = writeln!(e, "{text}");
    }

    /// Ends the line.
    pub fn finish(&mut self) {
        if self.enabled {
            let _ = writeln!(std::io::stderr());
        }
    }
}
