//! A client of the daemon's TCP stream: newline-delimited JSON, one message a line.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

/// A line-oriented stream client.
pub struct Client {
    /// Buffered reader over the socket.
    pub rd: BufReader<TcpStream>,
}

impl Client {
    /// Connects (retrying for up to 5 s), optionally sending a first control line.
    pub fn connect(addr: SocketAddr, first_line: Option<&str>) -> Client {
        let t = Instant::now();
        let s = loop {
            match TcpStream::connect(addr) {
                Ok(s) => break s,
                Err(e) if t.elapsed() < Duration::from_secs(5) => {
                    let _ = e;
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => panic!("connect {addr}: {e}"),
            }
        };
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        if let Some(l) = first_line {
            (&s).write_all(format!("{l}\n").as_bytes()).unwrap();
        }
        Client {
            rd: BufReader::new(s),
        }
    }

    /// The next message, parsed; panics on timeout or EOF.
    pub fn msg(&mut self) -> serde_json::Value {
        self.try_msg().expect("a message before timeout/EOF")
    }

    /// The next message, or None at EOF / timeout.
    pub fn try_msg(&mut self) -> Option<serde_json::Value> {
        let mut line = String::new();
        match self.rd.read_line(&mut line) {
            Ok(0) | Err(_) => None,
            Ok(_) => Some(
                serde_json::from_str(&line)
                    .unwrap_or_else(|e| panic!("bad JSON line {line:?}: {e}")),
            ),
        }
    }

    /// The next `sample` message (skipping status/warning lines).
    pub fn next_sample(&mut self) -> serde_json::Value {
        loop {
            let m = self.msg();
            if m["type"] == "sample" {
                return m;
            }
        }
    }
}
