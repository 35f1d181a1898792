//! `imupose`: IMU-based lower-limb joint angles. See `imupose --help`.

use clap::{Parser, Subcommand};
use imupose::cmd;

/// Counts live heap bytes for `status.memory` (see `imupose_daemon::heap`).
#[global_allocator]
static HEAP: imupose_daemon::heap::Gauge = imupose_daemon::heap::Gauge;

#[derive(Parser)]
#[command(
    name = "imupose",
    version,
    about = "Lower-limb joint angles from three body-worn IMUs"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the estimation pipeline over a recording and write joint angles (CSV).
    Replay(cmd::replay::Args),
    /// Write a simulated single-leg-squat session (recording, calibration, truth, session files).
    Simulate(cmd::simulate::Args),
    /// Compare a joint-angle CSV with reference angles and print RMS errors per angle.
    Compare(cmd::compare::Args),
    /// Accuracy on fresh simulated sessions for true, calibrated and nominal placement.
    Evaluate(Box<cmd::evaluate::Args>),
    /// The daemon: sensors -> 200 Hz pipeline -> live TCP stream and recordings.
    Run(cmd::run::Args),
    /// Validate a daemon config (or a session file) and exit.
    CheckConfig(cmd::check_config::Args),
    /// Write a commented daemon config and session file to start from.
    Init(cmd::init::Args),
    /// Emulate a 3-Space sensor (or a wireless dongle) behind a pseudo-terminal.
    Emulate(cmd::emulate::Args),
    /// Show the live joint angles of a running daemon.
    Watch(cmd::watch::Args),
    /// Start or show the patient session of a running daemon (its HTTP API).
    Session(cmd::session::Args),
    /// One-at-a-time sensitivity of accuracy to the 24 placement and body parameters.
    Sensitivity(cmd::sensitivity::Args),
    /// Tune the filters' noise parameters against reference angles.
    Tune(cmd::tune::Args),
    /// Single-leg-squat report: repetitions, peaks, curves (reps.csv, report.html).
    Report(cmd::report::Args),
    /// Export joint angles for OpenSim (.mot/.sto, model coordinate names) or as CSV.
    Export(cmd::export::Args),
    /// Print the reference pages compiled into the binary (`imupose docs formats`).
    Docs(cmd::docs::Args),
    /// The index of recorded sessions: list, show, export or delete a patient, reindex.
    Archive(cmd::archive::Args),
}

/// Offline verbs print their results on stdout; when the reader goes away (`| head`) they
/// end as Unix filters do, by SIGPIPE, instead of panicking in `println!` (Rust ignores
/// SIGPIPE so that a write returns `EPIPE`). The daemon and the verbs that hold sockets or
/// a pseudo-terminal keep that: a client that disconnects is an error they handle.
fn restore_default_sigpipe() {
    // SAFETY: called once at the start of `main`, before any thread exists; it only sets
    // the disposition of SIGPIPE back to the kernel's default.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() {
    let cli = Cli::parse();
    let holds_connections = match &cli.command {
        Command::Run(_) | Command::Watch(_) | Command::Session(_) | Command::Emulate(_) => true,
        Command::Replay(a) => a.serve.is_some(),
        _ => false,
    };
    if !holds_connections {
        restore_default_sigpipe();
    }
    // The daemon's log (`RUST_LOG`, journald under systemd): see `imupose::logging`.
    imupose::logging::init();
    let result = match cli.command {
        Command::Replay(a) => cmd::replay::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Compare(a) => cmd::compare::run(a),
        Command::Evaluate(a) => cmd::evaluate::run(*a),
        Command::Run(a) => cmd::run::run(a),
        Command::CheckConfig(a) => cmd::check_config::run(a),
        Command::Init(a) => cmd::init::run(a),
        Command::Emulate(a) => cmd::emulate::run(a),
        Command::Watch(a) => cmd::watch::run(a),
        Command::Session(a) => cmd::session::run(a),
        Command::Sensitivity(a) => cmd::sensitivity::run(a),
        Command::Tune(a) => cmd::tune::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Export(a) => cmd::export::run(a),
        Command::Docs(a) => cmd::docs::run(a),
        Command::Archive(a) => cmd::archive::run(a),
    };
    if let Err(e) = result {
        // One line, the whole context chain, no backtrace.
        let msg = format!("{e:#}").replace('\n', " ");
        eprintln!("imupose: error: {msg}");
        std::process::exit(1);
    }
}
