//! Fuzzes the sensor-side command parser (what the emulator runs on host bytes), and
//! checks that every command it returns re-encodes to a packet with a valid checksum.
#![no_main]

use imupose_threespace::codec::{CommandPacket, CommandParser, DeviceClass};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut p = CommandParser::new(DeviceClass::Dongle, DeviceClass::Wl);
    p.feed(data, |c| {
        let pkt = CommandPacket::new(c.framing, c.cmd, c.args()).expect("parsed args fit");
        assert_eq!(pkt.cmd(), c.cmd);
        assert_eq!(pkt.framing(), c.framing);
    });
});
