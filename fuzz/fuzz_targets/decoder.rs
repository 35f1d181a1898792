//! Fuzzes the sensor → host streaming decoder: the first bytes pick the configuration and
//! the chunk size, the rest is the byte stream. It must never panic, the buffer must stay
//! bounded, and every byte must be accounted for.
#![no_main]

use imupose_threespace::codec::{
    DECODER_CAPACITY, Decoder, DecoderConfig, Expect, HeaderFields, Item,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let cfg = DecoderConfig {
        header: HeaderFields(data[0] & 0x7F),
        stream_payload_len: if data[1] == 0 { None } else { Some(data[1]) },
        strict_replies: data[0] & 0x80 != 0,
    };
    let chunk = usize::from(data[2]).max(1);
    let mut d = Decoder::new(cfg);
    for k in 0..(data[3] % 4) {
        let _ = d.expect(if k % 2 == 0 {
            Expect::Mini { cmd: 0x56, lid: k }
        } else {
            Expect::Plain { cmd: 0xED, len: 4 }
        });
    }
    let bytes = &data[4..];
    let mut decoded = 0u64;
    for part in bytes.chunks(chunk) {
        d.feed(part, |i| {
            decoded += match i {
                Item::Frame(f) => (f.header.fields.size() + f.payload.len()) as u64,
                Item::Reply(r) => {
                    (r.header.fields.size() + r.mini.map_or(0, |m| m.size()) + r.payload.len())
                        as u64
                }
            };
        });
        assert!(d.buffered() <= DECODER_CAPACITY);
    }
    assert_eq!(d.stats().bytes_in, bytes.len() as u64);
    assert_eq!(
        decoded + d.stats().skipped_bytes + d.buffered() as u64,
        bytes.len() as u64
    );
});
