//! The daemon's log (`tracing`), set up once by `main`.
//!
//! - Level filter: `RUST_LOG` (tracing-subscriber's env-filter syntax, e.g.
//!   `RUST_LOG=debug` or `RUST_LOG=imupose_daemon::net::stream=debug,info`); `info` when unset.
//! - Under systemd (stderr is the journal stream named by `$JOURNAL_STREAM`): native
//!   journald records through `tracing-journald` (PRIORITY from the level, the event's
//!   target and fields as journal fields: `journalctl -u imupose -p warning`,
//!   `journalctl -u imupose TARGET=imupose_daemon::hardware_source`). Should the journal
//!   socket be out of reach, stderr lines with a syslog `<N>` level prefix, which journald
//!   turns into the record's priority.
//! - On a terminal: tracing-subscriber's human format (time, coloured level, target).
//! - Otherwise (piped, redirected: tests, scripts): one plain line per event,
//!   `imupose: MESSAGE`, `imupose: warning: MESSAGE`, `imupose: error: MESSAGE`, fields
//!   appended as `key=value`.
//!
//! The CLI verbs' one-line user errors (`imupose: error: …` from `main`) and the verbs'
//! own progress output stay plain stderr; the log is for the daemon's paths (`run`, the
//! stream server, the recorder, the sensor driver's events).

use std::fmt;
use std::io::IsTerminal as _;

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields, MakeWriter};
use tracing_subscriber::layer::SubscriberExt as _;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt as _;

/// Where the log goes, as decided from the environment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Output {
    /// Native journald records (stderr is the journal stream).
    Journald,
    /// stderr lines with `<N>` syslog priority prefixes (journal stream, socket unusable).
    SyslogPrefixed,
    /// tracing-subscriber's human format with colours (stderr is a terminal).
    Terminal,
    /// `imupose: [level: ]message` lines.
    Plain,
}

/// True when `journal_stream` (`$JOURNAL_STREAM`, `DEVICE:INODE`) names the file that
/// `stderr_dev_ino` describes: systemd connected stderr to the journal.
pub fn is_journal_stream(journal_stream: Option<&str>, stderr_dev_ino: Option<(u64, u64)>) -> bool {
    let (Some(js), Some((dev, ino))) = (journal_stream, stderr_dev_ino) else {
        return false;
    };
    let Some((d, i)) = js.trim().split_once(':') else {
        return false;
    };
    d.parse::<u64>().ok() == Some(dev) && i.parse::<u64>().ok() == Some(ino)
}

fn stderr_dev_ino() -> Option<(u64, u64)> {
    use std::os::fd::AsFd as _;
    use std::os::unix::fs::MetadataExt as _;
    let fd = std::io::stderr().as_fd().try_clone_to_owned().ok()?;
    let meta = std::fs::File::from(fd).metadata().ok()?;
    Some((meta.dev(), meta.ino()))
}

/// Level word of the plain format (none for info).
fn level_word(level: &Level) -> &'static str {
    match *level {
        Level::ERROR => "error: ",
        Level::WARN => "warning: ",
        Level::INFO => "",
        Level::DEBUG => "debug: ",
        Level::TRACE => "trace: ",
    }
}

/// syslog priority (sd-daemon(3)) of a level.
fn syslog_priority(level: &Level) -> u8 {
    match *level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 6,
        Level::DEBUG | Level::TRACE => 7,
    }
}

/// One line per event: `imupose: warning: MESSAGE key=value`, or with `syslog`
/// `<4>warning: MESSAGE key=value` (journald strips the prefix into the priority and
/// names the unit itself).
#[derive(Clone, Copy, Debug)]
pub struct PlainFormat {
    /// Prefix each line with `<N>` instead of `imupose: `.
    pub syslog: bool,
}

impl<S, N> FormatEvent<S, N> for PlainFormat
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let level = event.metadata().level();
        if self.syslog {
            write!(writer, "<{}>{}", syslog_priority(level), level_word(level))?;
        } else {
            write!(writer, "imupose: {}", level_word(level))?;
        }
        ctx.format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}

fn filter() -> EnvFilter {
    EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"))
}

/// A subscriber writing `output`'s text format (not [`Output::Journald`]) to
/// `make_writer`, through `filter`.
pub fn text_subscriber<W>(
    output: Output,
    filter: EnvFilter,
    make_writer: W,
) -> Box<dyn Subscriber + Send + Sync>
where
    W: for<'a> MakeWriter<'a> + Send + Sync + 'static,
{
    let base = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(make_writer);
    match output {
        Output::Terminal => Box::new(base.with_ansi(true).finish()),
        Output::SyslogPrefixed => Box::new(
            base.with_ansi(false)
                .event_format(PlainFormat { syslog: true })
                .finish(),
        ),
        Output::Plain | Output::Journald => Box::new(
            base.with_ansi(false)
                .event_format(PlainFormat { syslog: false })
                .finish(),
        ),
    }
}

/// Sets up the process's log as the module documentation says; returns where it goes.
/// Calling it twice keeps the first set-up.
pub fn init() -> Output {
    let journal = is_journal_stream(
        std::env::var("JOURNAL_STREAM").ok().as_deref(),
        stderr_dev_ino(),
    );
    if journal {
        if let Ok(layer) = tracing_journald::layer() {
            let ok = tracing_subscriber::registry()
                .with(filter())
                .with(layer.with_syslog_identifier("imupose".into()))
                .try_init()
                .is_ok();
            if ok {
                return Output::Journald;
            }
        }
        let _ = tracing::subscriber::set_global_default(text_subscriber(
            Output::SyslogPrefixed,
            filter(),
            std::io::stderr,
        ));
        return Output::SyslogPrefixed;
    }
    let output = if std::io::stderr().is_terminal() {
        Output::Terminal
    } else {
        Output::Plain
    };
    let _ =
        tracing::subscriber::set_global_default(text_subscriber(output, filter(), std::io::stderr));
    output
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);
    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn capture(output: Output) -> String {
        let buf = Buf::default();
        let w = buf.clone();
        let sub = text_subscriber(output, EnvFilter::new("info"), move || w.clone());
        tracing::subscriber::with_default(sub, || {
            tracing::info!("live stream on 127.0.0.1:7600 (replay)");
            tracing::warn!(sensor = "thigh", "thigh: silent for 0.30 s; re-arming");
            tracing::error!("listener: boom");
            tracing::debug!("not shown at the default level");
        });
        String::from_utf8(buf.0.lock().unwrap().clone()).unwrap()
    }

    #[test]
    fn plain_lines_keep_the_daemon_log_format() {
        let out = capture(Output::Plain);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(
            lines,
            [
                "imupose: live stream on 127.0.0.1:7600 (replay)",
                "imupose: warning: thigh: silent for 0.30 s; re-arming sensor=\"thigh\"",
                "imupose: error: listener: boom",
            ],
            "{out}"
        );
    }

    #[test]
    fn journal_lines_carry_syslog_priorities() {
        let out = capture(Output::SyslogPrefixed);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines.len(), 3, "{out}");
        assert_eq!(lines[0], "<6>live stream on 127.0.0.1:7600 (replay)");
        assert!(lines[1].starts_with("<4>warning: thigh: silent"), "{out}");
        assert_eq!(lines[2], "<3>error: listener: boom");
    }

    #[test]
    fn terminal_format_is_human() {
        let out = capture(Output::Terminal);
        assert!(out.contains("INFO"), "{out}");
        assert!(out.contains("WARN"), "{out}");
        assert!(out.contains("live stream on 127.0.0.1:7600"), "{out}");
        assert!(!out.contains("not shown"), "{out}");
    }

    #[test]
    fn journal_stream_must_name_stderr() {
        assert!(is_journal_stream(Some("8:1234"), Some((8, 1234))));
        assert!(!is_journal_stream(Some("8:1234"), Some((8, 1235))));
        assert!(!is_journal_stream(Some("garbage"), Some((8, 1234))));
        assert!(!is_journal_stream(None, Some((8, 1234))));
        assert!(!is_journal_stream(Some("8:1234"), None));
    }
}
