//! The archive's routes (docs/stream.md, "HTTP API"; docs/archive.md): the patients, a
//! patient's sessions, one session with its repetitions, its time-normalised repetition
//! curves and its report's files, each one call into `imupose_archive` on the index
//! beside the daemon's recordings (`[record] dir`) or on the clinic's server
//! (`[archive] url`, every station's sessions), run off the network thread.
//!
//! Behind the same middleware as every route (token, `Host`, `Origin`). Ids in a path are
//! checked first: 1 to 64 of `A-Z a-z 0-9 . _ -`, not `.` or `..` (400 otherwise); an
//! unknown one is a 404. A report file is named by its plain file name and found by
//! listing the session's report directory ([`imupose_archive::Archive::report_file`]),
//! or on the archive server by that name ([`imupose_archive::Archive::report_bytes`]):
//! no path is ever built from the request. Nothing here logs a patient id.

use std::path::Path as FsPath;
use std::sync::Arc;

use axum::Router;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::Response;
use axum::routing::get;
use imupose_archive::{Archive, PatientFilter};
use imupose_formats::session::check_patient_id;

use super::{JSON, Server, error, respond};

/// The archive's routes, added to the server's router.
pub(super) fn routes(r: Router<Arc<Server>>) -> Router<Arc<Server>> {
    r.route("/api/patients", get(patients))
        .route("/api/patients/{id}/sessions", get(patient_sessions))
        .route("/api/sessions/{id}", get(session))
        .route("/api/sessions/{id}/curves", get(curves))
        .route("/api/sessions/{id}/report", get(report_index))
        .route("/api/sessions/{id}/report/{file}", get(report_file))
}

/// The policy of a served report page: its own inline style and SVG, nothing fetched.
const REPORT_CSP: &str =
    "default-src 'none'; style-src 'unsafe-inline'; img-src data:; frame-ancestors 'none'";

/// What a handler's blocking part answers.
enum Answer {
    Json(Vec<u8>),
    /// A report file: its content type and bytes.
    File(&'static str, Vec<u8>),
    Error(StatusCode, String),
}

/// A path id (patient or session): the 400 for a malformed one.
fn checked(what: &str, id: Result<Path<String>, PathRejection>) -> Result<String, Response> {
    let id = match id {
        Ok(Path(id)) => id,
        Err(e) => return Err(error(StatusCode::BAD_REQUEST, &format!("{what}: {e}"))),
    };
    check_patient_id(&id).map_err(|e| error(StatusCode::BAD_REQUEST, &format!("{what}: {e}")))?;
    Ok(id)
}

/// Runs `f` on the archive of the daemon's recording directory, off the network thread.
/// `f` gets `None` when there is no index yet.
async fn with_archive(
    server: &Server,
    f: impl FnOnce(Option<&Archive>) -> anyhow::Result<Answer> + Send + 'static,
) -> Response {
    let Some(dir) = server
        .sessions
        .as_ref()
        .map(|s| s.archive_dir().to_path_buf())
    else {
        return error(StatusCode::NOT_FOUND, "no archive on this server");
    };
    let r = tokio::task::spawn_blocking(move || {
        // SQLite: no index file yet, nothing recorded; a server: always there
        if !Archive::exists(&dir) {
            return f(None);
        }
        let a = Archive::open(&dir)?;
        f(Some(&a))
    })
    .await;
    match r {
        Ok(Ok(Answer::Json(body))) => respond(StatusCode::OK, JSON, body),
        Ok(Ok(Answer::File(ctype, body))) => {
            let mut r = respond(StatusCode::OK, ctype, body);
            r.headers_mut().insert(
                header::CONTENT_SECURITY_POLICY,
                HeaderValue::from_static(REPORT_CSP),
            );
            r
        }
        Ok(Ok(Answer::Error(code, reason))) => error(code, &reason),
        Ok(Err(e)) => {
            tracing::warn!("archive: {e:#}");
            error(
                StatusCode::INTERNAL_SERVER_ERROR,
                &format!("archive: {e:#}").replace('\n', " "),
            )
        }
        Err(e) => error(
            StatusCode::INTERNAL_SERVER_ERROR,
            &format!("archive query failed: {e}"),
        ),
    }
}

fn json(v: &impl serde::Serialize) -> anyhow::Result<Answer> {
    let mut b = serde_json::to_vec(v)?;
    b.push(b'\n');
    Ok(Answer::Json(b))
}

fn unknown(what: &str) -> anyhow::Result<Answer> {
    Ok(Answer::Error(
        StatusCode::NOT_FOUND,
        format!("no such {what}"),
    ))
}

/// `GET /api/patients`: `{"patients": [PatientSummary…]}` (empty before the first
/// recording).
async fn patients(State(server): State<Arc<Server>>) -> Response {
    with_archive(&server, |a| match a {
        Some(a) => json(&serde_json::json!({ "patients": a.patients()? })),
        None => json(&serde_json::json!({ "patients": [] })),
    })
    .await
}

/// `GET /api/patients/{id}/sessions`: `{"patient": id, "sessions": [SessionSummary…]}`,
/// oldest first; 404 for a patient without sessions.
async fn patient_sessions(
    State(server): State<Arc<Server>>,
    id: Result<Path<String>, PathRejection>,
) -> Response {
    let id = match checked("patient id", id) {
        Ok(id) => id,
        Err(r) => return r,
    };
    with_archive(&server, move |a| {
        let Some(a) = a else {
            return unknown("patient");
        };
        let s = a.sessions(&PatientFilter::Patient(id.clone()))?;
        if s.is_empty() {
            return unknown("patient");
        }
        json(&serde_json::json!({ "patient": id, "sessions": s }))
    })
    .await
}

/// `GET /api/sessions/{id}`: the session with its repetitions (`SessionDetail`, as
/// `imupose archive show --json` prints it).
async fn session(
    State(server): State<Arc<Server>>,
    id: Result<Path<String>, PathRejection>,
) -> Response {
    let id = match checked("session id", id) {
        Ok(id) => id,
        Err(r) => return r,
    };
    with_archive(&server, move |a| {
        match a.map(|a| a.session(&id)).transpose()? {
            Some(Some(d)) => json(&d),
            _ => unknown("session"),
        }
    })
    .await
}

/// `GET /api/sessions/{id}/curves`: the session's time-normalised repetition curves
/// (`SessionCurves`).
async fn curves(
    State(server): State<Arc<Server>>,
    id: Result<Path<String>, PathRejection>,
) -> Response {
    let id = match checked("session id", id) {
        Ok(id) => id,
        Err(r) => return r,
    };
    with_archive(&server, move |a| {
        match a.map(|a| a.curves(&id)).transpose()? {
            Some(Some(c)) => json(&c),
            _ => unknown("session"),
        }
    })
    .await
}

/// `GET /api/sessions/{id}/report`: the session's report page.
async fn report_index(
    State(server): State<Arc<Server>>,
    id: Result<Path<String>, PathRejection>,
) -> Response {
    let id = match checked("session id", id) {
        Ok(id) => id,
        Err(r) => return r,
    };
    report(&server, id, "report.html".into()).await
}

/// `GET /api/sessions/{id}/report/{file}`: one file of the session's report directory
/// (`report.html`, `reps.csv`, `curves.csv`).
async fn report_file(
    State(server): State<Arc<Server>>,
    ids: Result<Path<(String, String)>, PathRejection>,
) -> Response {
    let (id, file) = match ids {
        Ok(Path(p)) => p,
        Err(e) => return error(StatusCode::BAD_REQUEST, &format!("report file: {e}")),
    };
    let id = match checked("session id", Ok(Path(id))) {
        Ok(id) => id,
        Err(r) => return r,
    };
    if check_patient_id(&file).is_err() || file.starts_with('.') {
        return error(
            StatusCode::BAD_REQUEST,
            "report file: expected a plain file name (A-Z a-z 0-9 . _ -, not starting with '.')",
        );
    }
    report(&server, id, file).await
}

async fn report(server: &Server, id: String, file: String) -> Response {
    with_archive(server, move |a| {
        let Some(a) = a else {
            return unknown("session");
        };
        if a.session(&id)?.is_none() {
            return unknown("session");
        }
        // from the report directory (SQLite) or the server (any station's report)
        match a.report_bytes(&id, &file) {
            Ok(Some(body)) => Ok(Answer::File(content_type(FsPath::new(&file)), body)),
            Ok(None) => unknown("report file"),
            // a file listed but gone or unreadable beside the recordings: not found, with
            // the reason; a server's failure is the server's (500)
            Err(e) if a.station().is_none() => Ok(Answer::Error(
                StatusCode::NOT_FOUND,
                format!("report file cannot be read: {e:#}"),
            )),
            Err(e) => Err(e),
        }
    })
    .await
}

fn content_type(p: &FsPath) -> &'static str {
    match p.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("csv") => "text/csv; charset=utf-8",
        Some("json") => JSON,
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        _ => "application/octet-stream",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_checked_before_any_query() {
        for good in [
            "P-0042",
            "S2-2026-12-16T19-20-00Z",
            "a.b_c",
            &"x".repeat(64),
        ] {
            assert!(checked("id", Ok(Path(good.to_string()))).is_ok(), "{good}");
        }
        for bad in [
            "",
            ".",
            "..",
            "../x",
            "a/b",
            "a b",
            "é",
            &"x".repeat(65),
            "a%2Fb",
        ] {
            let r = checked("id", Ok(Path(bad.to_string()))).expect_err(bad);
            assert_eq!(r.status(), StatusCode::BAD_REQUEST, "{bad}");
        }
    }

    #[test]
    fn content_types() {
        assert_eq!(
            content_type(FsPath::new("x/report.html")),
            "text/html; charset=utf-8"
        );
        assert_eq!(
            content_type(FsPath::new("reps.csv")),
            "text/csv; charset=utf-8"
        );
        assert_eq!(content_type(FsPath::new("x")), "application/octet-stream");
    }
}
