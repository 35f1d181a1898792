//! Publishing frames from a non-daemon run (`imupose replay --serve ADDR`) through the
//! daemon's stream server (`net::StreamServer`).

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::{Context, Result};
use imupose_pipeline::types::JointFrame;

use crate::net::{StreamOptions, StreamServer};
use crate::publish::FramePublisher;
use crate::stats::Stats;
use imupose_formats::session::Session;

/// A live-stream server fed frame by frame.
pub struct FrameServer {
    server: Option<StreamServer>,
    publisher: FramePublisher,
    paced: bool,
}

impl FrameServer {
    /// Binds the stream on `addr` (e.g. `127.0.0.1:7600`). With `paced` (real-time replay)
    /// a full hand-off ring drops the frame and counts it, as the daemon does; without, the
    /// producer waits for room, so a fast replay is slowed to what the stream takes rather
    /// than losing frames.
    pub fn bind(addr: &str, session: &Session, paced: bool) -> Result<FrameServer> {
        let addr: SocketAddr = addr.parse().with_context(|| {
            format!("--serve {addr}: not a socket address (e.g. 127.0.0.1:7600)")
        })?;
        let (server, publisher) = StreamServer::start(
            StreamOptions::new(addr, session.side.name()),
            Arc::new(Stats::new()),
        )
        .context("--serve")?;
        tracing::info!("serving the live stream on {}", server.local_addr());
        Ok(FrameServer {
            server: Some(server),
            publisher,
            paced,
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.server.as_ref().map(|s| s.local_addr())
    }

    /// Publishes one frame (see [`FrameServer::bind`] for what a full ring does).
    pub fn publish(&mut self, f: &JointFrame) {
        if !self.paced {
            while self.publisher.free_slots() == 0 {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        }
        self.publisher.publish(f, 0);
    }
}

impl Drop for FrameServer {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            s.shutdown();
        }
    }
}
