//! The generated static command table equals `shared/docs/threespace-command-table.json`
//! (vendored as `tests/data/threespace-command-table.json`).

use imupose_threespace::codec::DeviceClass;

#[test]
fn static_table_matches_the_json_for_every_class() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/threespace-command-table.json"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let obj = json.as_object().unwrap();
    assert_eq!(obj.len(), DeviceClass::ALL.len());
    for class in DeviceClass::ALL {
        let entries = obj[class.vendor_name()]
            .as_object()
            .unwrap_or_else(|| panic!("{} missing", class.vendor_name()));
        assert_eq!(
            entries.len(),
            class.table().len(),
            "{:?}: entry count",
            class
        );
        for (name, e) in entries {
            let spec = class
                .by_name(name)
                .unwrap_or_else(|| panic!("{class:?}: {name} missing"));
            let cmd = e["cmd"].as_u64().unwrap() as u8;
            assert_eq!(spec.cmd, cmd, "{class:?} {name}");
            assert_eq!(
                spec.in_len as u64,
                e["in_len"].as_u64().unwrap(),
                "{class:?} {name}"
            );
            assert_eq!(
                spec.out_len as u64,
                e["out_len"].as_u64().unwrap(),
                "{class:?} {name}"
            );
            assert_eq!(
                spec.min_compat as u64,
                e["min_compat"].as_u64().unwrap(),
                "{class:?} {name}"
            );
            assert_eq!(spec.in_struct, e["in_struct"].as_str(), "{class:?} {name}");
            assert_eq!(
                spec.out_struct,
                e["out_struct"].as_str(),
                "{class:?} {name}"
            );
            assert_eq!(
                class.lookup(cmd).map(|s| s.name),
                Some(name.as_str()),
                "{class:?} lookup 0x{cmd:02X}"
            );
        }
        assert!(
            class.table().windows(2).all(|w| w[0].cmd < w[1].cmd),
            "{class:?} sorted"
        );
    }
}

#[test]
fn table_spot_checks_from_the_protocol_doc() {
    let usb = DeviceClass::Usb;
    assert_eq!(usb.lookup(0x25).map(|s| s.out_len), Some(36));
    assert_eq!(usb.lookup(0x52).map(|s| s.in_len), Some(12));
    assert_eq!(usb.lookup(0xE6).map(|s| s.out_len), Some(32));
    assert_eq!(DeviceClass::Dongle.lookup(0xD1).map(|s| s.in_len), Some(5));
    assert_eq!(DeviceClass::Dongle.lookup(0xB7).map(|s| s.out_len), Some(2));
    assert!(DeviceClass::Wl.lookup(0xC9).is_some(), "battery on WL");
    assert!(usb.lookup(0xC9).is_none(), "no battery on USB");
}
