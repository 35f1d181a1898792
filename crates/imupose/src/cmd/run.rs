//! `imupose run`: the daemon (docs/formats.md#daemon-config, #live-stream).

use std::path::PathBuf;

use anyhow::{Context as _, bail};
use imupose_model::kinematics::Side;

use imupose_daemon::config::{Config, SYSTEM_CONFIG, Source};
use imupose_daemon::hardware_source::HardwareSource;
use imupose_daemon::replay_source::ReplayFeed;
use imupose_daemon::{Daemon, DaemonParts, SampleSource};
use imupose_formats::recording::Recording;
use imupose_formats::session::Session;

/// Arguments of `imupose run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Daemon config file (TOML, docs/formats.md#daemon-config).
    #[arg(long, short, value_name = "FILE", default_value = SYSTEM_CONFIG)]
    pub config: PathBuf,
}

/// Runs the verb: serves until SIGTERM/SIGINT (exit 0), or until a non-looping replay ends.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = Config::load(&args.config)?;
    for w in &config.warnings {
        tracing::warn!("{w}");
    }
    let session = Session::load(&config.session)?;
    let calibration = match &config.calibration {
        Some(p) => Some(
            Recording::read_csv(p)
                .with_context(|| format!("{}: key `calibration`", config.path.display()))?,
        ),
        None => None,
    };
    let pipeline = imupose_offline::replay::build_pipeline(
        &session,
        calibration.as_ref(),
        config.tuning.as_deref(),
        config.estimator.compass,
    )
    .with_context(|| format!("{}: cannot build the estimator", config.path.display()))?;
    let source: Box<dyn SampleSource> = match &config.source {
        Source::Replay(r) => {
            let rec = Recording::read_csv(&r.recording)
                .with_context(|| format!("{}: key `replay.recording`", config.path.display()))?;
            let name = r.recording.display().to_string();
            Box::new(ReplayFeed::new(rec.samples, r.realtime, r.looping, &name)?)
        }
        Source::Wired(_) | Source::Dongle(_) => match HardwareSource::new(&config) {
            Some(h) => Box::new(h),
            None => bail!("{}: no sensors configured", config.path.display()),
        },
    };
    let leg = match session.side {
        Side::Right => "right",
        Side::Left => "left",
    };
    let daemon = Daemon::start(
        &config,
        DaemonParts {
            estimator: Box::new(pipeline),
            source,
            leg: leg.to_string(),
            session_text: Some(session.text.clone()),
        },
    )?;
    daemon.run_until_signal()
}
