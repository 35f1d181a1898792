//! The WebSocket protocol (RFC 6455), the small part a server of text messages needs:
//! the opening handshake's accept key (SHA-1, RFC 3174, and base64, RFC 4648), unmasked
//! server frames, and a bounded, incremental parser of the client's masked frames
//! (fragments of a message are joined; a message over the limit is an error).

/// Continuation frame.
pub const OP_CONT: u8 = 0x0;
/// Text frame.
pub const OP_TEXT: u8 = 0x1;
/// Binary frame.
pub const OP_BINARY: u8 = 0x2;
/// Close frame.
pub const OP_CLOSE: u8 = 0x8;
/// Ping frame.
pub const OP_PING: u8 = 0x9;
/// Pong frame.
pub const OP_PONG: u8 = 0xA;

/// The GUID of RFC 6455 §1.3.
const GUID: &str = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";

/// SHA-1 of `data` (RFC 3174). Only for the handshake, where the RFC prescribes it.
pub fn sha1(data: &[u8]) -> [u8; 20] {
    let mut h: [u32; 5] = [0x67452301, 0xEFCDAB89, 0x98BADCFE, 0x10325476, 0xC3D2E1F0];
    let bit_len = (data.len() as u64).wrapping_mul(8);
    let mut msg = data.to_vec();
    msg.push(0x80);
    while msg.len() % 64 != 56 {
        msg.push(0);
    }
    msg.extend_from_slice(&bit_len.to_be_bytes());
    for chunk in msg.chunks_exact(64) {
        let mut w = [0u32; 80];
        for (i, word) in chunk.chunks_exact(4).enumerate() {
            w[i] = u32::from_be_bytes([word[0], word[1], word[2], word[3]]);
        }
        for i in 16..80 {
            w[i] = (w[i - 3] ^ w[i - 8] ^ w[i - 14] ^ w[i - 16]).rotate_left(1);
        }
        let [mut a, mut b, mut c, mut d, mut e] = h;
        for (i, wi) in w.iter().enumerate() {
            let (f, k) = match i {
                0..=19 => ((b & c) | (!b & d), 0x5A827999),
                20..=39 => (b ^ c ^ d, 0x6ED9EBA1),
                40..=59 => ((b & c) | (b & d) | (c & d), 0x8F1BBCDC),
                _ => (b ^ c ^ d, 0xCA62C1D6),
            };
            let t = a
                .rotate_left(5)
                .wrapping_add(f)
                .wrapping_add(e)
                .wrapping_add(k)
                .wrapping_add(*wi);
            e = d;
            d = c;
            c = b.rotate_left(30);
            b = a;
            a = t;
        }
        for (x, y) in h.iter_mut().zip([a, b, c, d, e]) {
            *x = x.wrapping_add(y);
        }
    }
    let mut out = [0u8; 20];
    for (i, x) in h.iter().enumerate() {
        out[i * 4..i * 4 + 4].copy_from_slice(&x.to_be_bytes());
    }
    out
}

/// Standard base64 with padding (RFC 4648 §4).
pub fn base64(data: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
            | u32::from(*c.get(2).unwrap_or(&0));
        s.push(T[(n >> 18) as usize & 63] as char);
        s.push(T[(n >> 12) as usize & 63] as char);
        s.push(if c.len() > 1 {
            T[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        s.push(if c.len() > 2 {
            T[n as usize & 63] as char
        } else {
            '='
        });
    }
    s
}

/// `Sec-WebSocket-Accept` for a client's `Sec-WebSocket-Key` (RFC 6455 §4.2.2).
pub fn accept_key(key: &str) -> String {
    base64(&sha1(format!("{}{GUID}", key.trim()).as_bytes()))
}

/// Appends one unmasked, final server frame (RFC 6455 §5.2).
pub fn write_frame(out: &mut Vec<u8>, opcode: u8, payload: &[u8]) {
    out.push(0x80 | opcode);
    let n = payload.len();
    if n < 126 {
        out.push(n as u8);
    } else if n <= 0xFFFF {
        out.push(126);
        out.extend_from_slice(&(n as u16).to_be_bytes());
    } else {
        out.push(127);
        out.extend_from_slice(&(n as u64).to_be_bytes());
    }
    out.extend_from_slice(payload);
}

/// One complete message (or control frame) from the client, unmasked.
#[derive(Debug, PartialEq, Eq)]
pub struct Frame {
    /// [`OP_TEXT`], [`OP_BINARY`], [`OP_CLOSE`], [`OP_PING`] or [`OP_PONG`].
    pub opcode: u8,
    /// The payload, joined over fragments.
    pub payload: Vec<u8>,
}

/// Incremental parser of client frames: [`Reader::feed`] bytes, take messages with
/// [`Reader::next_frame`]. Holds at most one frame's header, `max` payload bytes and
/// what was fed beyond them.
#[derive(Default, Debug)]
pub struct Reader {
    buf: Vec<u8>,
    message: Vec<u8>,
    message_op: Option<u8>,
}

impl Reader {
    /// A reader whose first bytes are `initial` (read together with the handshake).
    pub fn new(initial: &[u8]) -> Reader {
        Reader {
            buf: initial.to_vec(),
            ..Default::default()
        }
    }

    /// Adds bytes read from the socket.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete message, `Ok(None)` when more bytes are needed, `Err` for a
    /// protocol violation (unmasked client frame, reserved bits, bad opcode, control
    /// frame over 125 bytes or fragmented) or a message over `max` bytes.
    pub fn next_frame(&mut self, max: usize) -> Result<Option<Frame>, String> {
        loop {
            let Some((fin, op, payload_at, len)) = parse_header(&self.buf)? else {
                if self.buf.len() > 14 {
                    return Err("bad WebSocket frame header".into());
                }
                return Ok(None);
            };
            let limit = if op >= 0x8 { 125 } else { max };
            if len > limit as u64 || self.message.len() as u64 + len > max as u64 {
                return Err(format!("WebSocket message longer than {max} bytes"));
            }
            let len = len as usize;
            if self.buf.len() < payload_at + len {
                return Ok(None);
            }
            let mask = [
                self.buf[payload_at - 4],
                self.buf[payload_at - 3],
                self.buf[payload_at - 2],
                self.buf[payload_at - 1],
            ];
            let payload: Vec<u8> = self.buf[payload_at..payload_at + len]
                .iter()
                .enumerate()
                .map(|(i, b)| b ^ mask[i % 4])
                .collect();
            self.buf.drain(..payload_at + len);
            if op >= 0x8 {
                if !fin {
                    return Err("fragmented WebSocket control frame".into());
                }
                return Ok(Some(Frame {
                    opcode: op,
                    payload,
                }));
            }
            match (op, self.message_op) {
                (OP_CONT, None) => return Err("WebSocket continuation without a message".into()),
                (OP_CONT, Some(_)) => {}
                (_, Some(_)) => return Err("WebSocket message interleaved".into()),
                (o, None) => self.message_op = Some(o),
            }
            self.message.extend_from_slice(&payload);
            if fin {
                let opcode = self.message_op.take().unwrap_or(OP_TEXT);
                return Ok(Some(Frame {
                    opcode,
                    payload: std::mem::take(&mut self.message),
                }));
            }
        }
    }
}

/// (fin, opcode, offset of the payload, payload length) of the frame at the start of
/// `b`, `None` when the header is incomplete.
fn parse_header(b: &[u8]) -> Result<Option<(bool, u8, usize, u64)>, String> {
    if b.len() < 2 {
        return Ok(None);
    }
    let fin = b[0] & 0x80 != 0;
    if b[0] & 0x70 != 0 {
        return Err("WebSocket reserved bits set".into());
    }
    let op = b[0] & 0x0F;
    if !matches!(
        op,
        OP_CONT | OP_TEXT | OP_BINARY | OP_CLOSE | OP_PING | OP_PONG
    ) {
        return Err(format!("unknown WebSocket opcode {op}"));
    }
    if b[1] & 0x80 == 0 {
        return Err("unmasked WebSocket frame from a client".into());
    }
    let (len, at) = match b[1] & 0x7F {
        126 => {
            if b.len() < 4 {
                return Ok(None);
            }
            (u64::from(u16::from_be_bytes([b[2], b[3]])), 4)
        }
        127 => {
            if b.len() < 10 {
                return Ok(None);
            }
            let mut x = [0u8; 8];
            x.copy_from_slice(&b[2..10]);
            (u64::from_be_bytes(x), 10)
        }
        n => (u64::from(n), 2),
    };
    if b.len() < at + 4 {
        return Ok(None);
    }
    Ok(Some((fin, op, at + 4, len)))
}

/// A masked client frame (for tests and the dashboard test's client).
pub fn client_frame(opcode: u8, fin: bool, payload: &[u8], mask: [u8; 4]) -> Vec<u8> {
    let mut out = vec![if fin { 0x80 } else { 0 } | opcode];
    let n = payload.len();
    if n < 126 {
        out.push(0x80 | n as u8);
    } else if n <= 0xFFFF {
        out.push(0x80 | 126);
        out.extend_from_slice(&(n as u16).to_be_bytes());
    } else {
        out.push(0x80 | 127);
        out.extend_from_slice(&(n as u64).to_be_bytes());
    }
    out.extend_from_slice(&mask);
    out.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handshake_key_of_rfc6455() {
        // RFC 6455 §1.3's example.
        assert_eq!(
            accept_key("dGhlIHNhbXBsZSBub25jZQ=="),
            "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="
        );
        // RFC 3174 test vector "abc".
        assert_eq!(
            sha1(b"abc"),
            [
                0xA9, 0x99, 0x3E, 0x36, 0x47, 0x06, 0x81, 0x6A, 0xBA, 0x3E, 0x25, 0x71, 0x78, 0x50,
                0xC2, 0x6C, 0x9C, 0xD0, 0xD8, 0x9D
            ]
        );
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"f"), "Zg==");
    }

    #[test]
    fn frames_round_trip_fragmented_and_bounded() {
        let mut r = Reader::default();
        let mut bytes = client_frame(OP_TEXT, false, b"{\"rate", [1, 2, 3, 4]);
        bytes.extend(client_frame(OP_PING, true, b"p", [9, 9, 9, 9]));
        bytes.extend(client_frame(OP_CONT, true, b"_hz\":5}", [5, 6, 7, 8]));
        // Byte by byte: never a partial message.
        let mut got = vec![];
        for b in &bytes {
            r.feed(&[*b]);
            while let Some(f) = r.next_frame(4096).unwrap() {
                got.push(f);
            }
        }
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].opcode, OP_PING);
        assert_eq!(got[1].payload, b"{\"rate_hz\":5}");
        assert_eq!(got[1].opcode, OP_TEXT);
        // Over the limit, announced in the header: refused before the payload arrives.
        let mut r = Reader::new(&client_frame(OP_TEXT, true, &[b'x'; 5000], [0; 4])[..14]);
        assert!(r.next_frame(4096).is_err());
        // Unmasked frames are refused.
        let mut r = Reader::new(&[0x81, 0x01, b'x']);
        assert!(r.next_frame(4096).is_err());
        let mut out = vec![];
        write_frame(&mut out, OP_TEXT, &[b'a'; 300]);
        assert_eq!(&out[..4], &[0x81, 126, 1, 44]);
    }
}
