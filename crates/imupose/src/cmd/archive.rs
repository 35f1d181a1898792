//! `imupose archive`: the index of the recorded sessions beside the recordings, or on the
//! clinic's server of the config's `[archive] url` (docs/archive.md): list, show, export,
//! delete a patient, reindex. Each subcommand parses its arguments and calls
//! `imupose_archive`.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use imupose_archive::{Archive, PatientFilter, SessionSummary, Store};

/// Arguments of `imupose archive`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

/// Where the archive is: that of `--config` (default the service's config: its `[record]
/// dir`, and its `[archive] url` when it names a server), or the SQLite index in `--dir`.
#[derive(clap::Args, Debug, Clone)]
pub struct Place {
    /// The recording directory holding the archive (instead of the config's `[record] dir`).
    #[arg(long, conflicts_with = "config")]
    pub dir: Option<PathBuf>,
    /// The daemon config whose archive it is (`[record] dir`, `[archive]`).
    #[arg(long, default_value = imupose_daemon::config::SYSTEM_CONFIG)]
    pub config: PathBuf,
}

impl Place {
    /// The recording directory and where the archive is kept.
    fn resolve(&self) -> Result<(PathBuf, Store)> {
        if let Some(d) = &self.dir {
            return Ok((d.clone(), Store::Sqlite));
        }
        let c = imupose_daemon::config::Config::load(&self.config)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok((c.record.dir, c.archive.store()))
    }
}

/// The subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// The sessions (all, one patient's, or the unassigned ones), oldest first.
    List {
        /// Only this patient's sessions (`-` for the sessions without a patient).
        #[arg(long)]
        patient: Option<String>,
        #[command(flatten)]
        place: Place,
    },
    /// The patients: sessions, first and last, the last session's height, sex and leg.
    Patients {
        #[command(flatten)]
        place: Place,
    },
    /// One session with its repetitions.
    Show {
        /// The session (its recording's name without `.csv`, or its session id).
        session: String,
        /// As JSON (what `GET /api/sessions/{id}` will answer).
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        place: Place,
    },
    /// Copies a patient's recordings and reports into DIR, with sessions.csv and
    /// repetitions.csv (every repetition).
    Export {
        /// The patient.
        #[arg(long)]
        patient: String,
        /// Output directory (created).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        place: Place,
    },
    /// Deletes every file and row of a patient (recordings, reports, calibration
    /// recordings, index rows; the index vacuumed).
    Delete {
        /// The patient.
        #[arg(long)]
        patient: String,
        #[command(flatten)]
        place: Place,
    },
    /// Rebuilds the index of DIR from its recordings (metrics recomputed by this version);
    /// with `--config` naming a server (`[archive] url`), uploads this station's
    /// recordings there.
    Reindex {
        /// The recording directory.
        dir: PathBuf,
        /// A daemon config whose `[archive]` says where the archive is (default: the
        /// SQLite index in DIR).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn f(v: Option<f64>, d: usize) -> String {
    v.map(|x| format!("{x:.d$}")).unwrap_or_else(|| "–".into())
}

fn mean_sd(m: &imupose_archive::MeanSd) -> String {
    match (m.mean, m.sd) {
        (Some(a), Some(s)) => format!("{a:.1} ± {s:.1}"),
        (Some(a), None) => format!("{a:.1}"),
        _ => "–".into(),
    }
}

fn print_sessions(v: &[SessionSummary]) {
    println!(
        "{:<28} {:<10} {:<21} {:<8} {:<5} {:>4} {:>13} {:>11} {:>11}  quality",
        "session",
        "patient",
        "started (UTC)",
        "state",
        "leg",
        "reps",
        "knee flex °",
        "FPPA °",
        "hip add °"
    );
    for s in v {
        println!(
            "{:<28} {:<10} {:<21} {:<8} {:<5} {:>4} {:>13} {:>11} {:>11}  {}",
            s.id,
            s.patient.as_deref().unwrap_or("–"),
            s.started_utc.as_deref().unwrap_or("–"),
            s.state,
            s.leg.as_deref().unwrap_or("–"),
            s.reps.map(|n| n.to_string()).unwrap_or_else(|| "–".into()),
            mean_sd(&s.peak_knee_flexion_deg),
            mean_sd(&s.peak_fppa_deg),
            mean_sd(&s.peak_hip_adduction_deg),
            s.quality.as_deref().unwrap_or("not computed"),
        );
    }
    if v.is_empty() {
        println!("(no session)");
    }
}

fn open(place: &Place) -> Result<Archive> {
    let (dir, store) = place.resolve()?;
    Archive::open_existing_with(&dir, &store)
}

/// Runs the verb.
pub fn run(args: Args) -> Result<()> {
    match args.command {
        Command::List { patient, place } => {
            let filter = match patient.as_deref() {
                None => PatientFilter::All,
                Some("-") => PatientFilter::Unassigned,
                Some(p) => {
                    imupose_formats::session::check_patient_id(p)
                        .map_err(|e| anyhow::anyhow!("--patient: {e}"))?;
                    PatientFilter::Patient(p.to_string())
                }
            };
            print_sessions(&open(&place)?.sessions(&filter)?);
        }
        Command::Patients { place } => {
            let a = open(&place)?;
            println!(
                "{:<16} {:>8} {:<21} {:<21} last height, sex, leg",
                "patient", "sessions", "first (UTC)", "last (UTC)"
            );
            for p in a.patients()? {
                println!(
                    "{:<16} {:>8} {:<21} {:<21} {} m, {}, {}",
                    p.patient,
                    p.sessions,
                    p.first_utc.as_deref().unwrap_or("–"),
                    p.last_utc.as_deref().unwrap_or("–"),
                    f(p.last_height_m, 2),
                    p.last_sex.as_deref().unwrap_or("–"),
                    p.last_leg.as_deref().unwrap_or("–"),
                );
            }
        }
        Command::Show {
            session,
            json,
            place,
        } => {
            let a = open(&place)?;
            let Some(d) = a.session(&session)? else {
                bail!("no session {session:?} in {}", a.place());
            };
            if json {
                println!("{}", serde_json::to_string_pretty(&d)?);
                return Ok(());
            }
            let s = &d.summary;
            println!("session      {}", s.id);
            if let Some(id) = &s.session_id {
                println!("session id   {id}");
            }
            if let Some(st) = &s.station {
                println!("station      {st}");
            }
            println!(
                "patient      {}",
                s.patient.as_deref().unwrap_or("unassigned")
            );
            println!(
                "started      {}   ended {}",
                s.started_utc.as_deref().unwrap_or("–"),
                s.ended_utc.as_deref().unwrap_or("–")
            );
            println!(
                "state        {}{}",
                s.state,
                if s.state == "crashed" {
                    " (the daemon stopped while recording it: the recording holds what was written up to then)"
                } else {
                    ""
                }
            );
            println!(
                "subject      {} m, {}, {} leg",
                f(s.height_m, 2),
                s.sex.as_deref().unwrap_or("–"),
                s.leg.as_deref().unwrap_or("–")
            );
            println!("recording    {}", s.recording.display());
            println!(
                "report       {}",
                s.report
                    .as_ref()
                    .map(|p| p.join("report.html").display().to_string())
                    .unwrap_or_else(|| "–".into())
            );
            println!(
                "quality      {} (valid frames {}, standing baseline drift {}°)",
                s.quality.as_deref().unwrap_or("not computed"),
                s.valid_share
                    .map(|v| format!("{:.1} %", 100.0 * v))
                    .unwrap_or_else(|| "–".into()),
                f(s.baseline_drift_deg, 1)
            );
            println!(
                "metrics by  {}; {}",
                s.software.as_deref().unwrap_or("–"),
                s.recipe.as_deref().unwrap_or("–")
            );
            println!(
                "\n{:>3} {:>9} {:>9} {:>7} {:>10} {:>10} {:>10} {:>10} {:>7}",
                "rep",
                "start s",
                "end s",
                "dur s",
                "knee flex",
                "hip flex",
                "hip add",
                "ankle flex",
                "FPPA"
            );
            for r in &d.repetitions {
                println!(
                    "{:>3} {:>9.3} {:>9.3} {:>7.2} {:>10} {:>10} {:>10} {:>10} {:>7}{}",
                    r.rep,
                    r.start_s,
                    r.end_s,
                    r.duration_s,
                    f(r.peak_knee_flexion_deg, 1),
                    f(r.peak_hip_flexion_deg, 1),
                    f(r.peak_hip_adduction_deg, 1),
                    f(r.peak_ankle_flexion_deg, 1),
                    f(r.peak_fppa_deg, 1),
                    if r.returned_to_standing { "" } else { " *" }
                );
            }
        }
        Command::Export {
            patient,
            out,
            place,
        } => {
            let e = open(&place)?.export_patient(&patient, &out)?;
            println!(
                "exported {} session(s), {} repetition(s) into {}",
                e.sessions,
                e.repetitions,
                out.display()
            );
        }
        Command::Delete { patient, place } => {
            let a = open(&place)?;
            let d = a.delete_patient(&patient)?;
            println!(
                "deleted {} session(s) from the index and {} file(s) or folder(s); the index was vacuumed",
                d.sessions,
                d.files.len()
            );
            if !d.other_stations.is_empty() {
                println!(
                    "recorded on other stations too: {} (their own recordings stay there: run this delete on each)",
                    d.other_stations.join(", ")
                );
            }
            if let Some(n) = &d.note {
                println!("note: {n}");
            }
        }
        Command::Reindex { dir, config } => {
            let store = match config {
                Some(c) => imupose_daemon::config::Config::load(&c)
                    .map_err(|e| anyhow::anyhow!("{e}"))?
                    .archive
                    .store(),
                None => Store::Sqlite,
            };
            reindex(&dir, &store)?
        }
    }
    Ok(())
}

fn reindex(dir: &Path, store: &Store) -> Result<()> {
    if !dir.is_dir() {
        bail!("{}: no such directory", dir.display());
    }
    let (a, r) = Archive::reindex_with(dir, store)?;
    if let Some(p) = &r.moved_aside {
        println!("the index was damaged: moved aside to {}", p.display());
    }
    for (file, why) in &r.skipped {
        println!("{file}: no metrics: {why}");
    }
    println!(
        "indexed {} recording(s) with {} ({} being recorded left as they are, {} row(s) of vanished recordings dropped); {}",
        r.indexed,
        imupose_archive::SOFTWARE,
        r.live,
        r.dropped,
        a.place()
    );
    Ok(())
}
