//! Sessions made before the realistic family and the activity plans must stay bit for bit
//! the same (the project's published figures are measured on them): fingerprints of the
//! recording, the calibration and the truth, computed with the code of 156247c.

use imupose_model::kinematics::Side;
use imupose_sim::{SimConfig, SimSession};

/// FNV-1a over the bits of every sample (time, sensor, gyro, accel), every calibration
/// sample and every truth row.
fn fingerprint(s: &SimSession) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |x: u64| {
        for b in x.to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for r in s.recording.iter().chain(&s.calibration) {
        eat(r.time_s.to_bits());
        eat(r.sensor.index() as u64);
        for x in r.gyro.iter().chain(&r.accel) {
            eat(x.to_bits());
        }
    }
    for (t, a) in &s.truth {
        eat(t.to_bits());
        for x in a {
            eat(x.to_bits());
        }
    }
    h
}

fn walk_fingerprint(w: &[imupose_types::ImuSample]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for r in w {
        for x in [
            r.time_s, r.gyro[0], r.gyro[1], r.gyro[2], r.accel[0], r.accel[1], r.accel[2],
        ] {
            for b in x.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        }
    }
    h
}

/// The fingerprints of 156247c (before `Realism` and `generate_plan`).
#[test]
fn family_and_default_sessions_are_bit_for_bit_unchanged() {
    let want = [
        ("default", 0x12f6_9bc1_3ddb_18f1_u64),
        ("family 5000 R", 0xe68e_c3cc_c860_5c5d),
        ("family 5001 L", 0x43f1_1b0c_5611_7cb6),
        ("family 1042 R", 0xc942_962d_80e6_8346),
    ];
    for ((name, cfg), (wname, w)) in cases().into_iter().zip(want) {
        assert_eq!(name, wname);
        let got = fingerprint(&SimSession::generate(&cfg));
        assert_eq!(got, w, "{name}: {got:#018x}");
    }
    let s = SimSession::generate(&SimConfig::family(5002, Side::Right));
    let (w, a, b) = s.with_walk(6.0, 1.5, 3.0);
    // (the walk's fingerprint since 6130874, whose gyro composes the turn and the leg
    // swing exactly; 0xc68f_fd9b_d77b_2176 at 156247c)
    assert_eq!(walk_fingerprint(&w), 0xf00e_79a5_eb38_5c39);
    assert_eq!((a, b), (22.175329327580883, 28.175329327580883));
}

/// `SimConfig::realistic` is the family plus realism: every family field the same.
#[test]
fn realistic_is_the_family_plus_realism() {
    for seed in [5000, 5001, 77] {
        let side = if seed % 2 == 0 {
            Side::Right
        } else {
            Side::Left
        };
        let r = SimConfig::realistic(seed, side);
        let f = SimConfig::family(seed, side);
        assert!(r.realism.is_active());
        assert_eq!(
            SimConfig {
                realism: f.realism,
                ..r
            },
            f
        );
        // and the realism switched off gives the family session bit for bit
        let off = SimSession::generate(&SimConfig {
            realism: imupose_sim::Realism::NONE,
            ..r
        });
        assert_eq!(fingerprint(&off), fingerprint(&SimSession::generate(&f)));
    }
}

fn cases() -> Vec<(&'static str, SimConfig)> {
    vec![
        ("default", SimConfig::default()),
        ("family 5000 R", SimConfig::family(5000, Side::Right)),
        ("family 5001 L", SimConfig::family(5001, Side::Left)),
        ("family 1042 R", SimConfig::family(1042, Side::Right)),
    ]
}

/// Plan sessions of the activities that existed before the whole-session activities
/// (turns, weight shifts, slips, ...; issue 23) stay bit for bit those of 89977fb: new
/// activities draw from the plan's stream only when a plan has them. (The realistic one's
/// since a7f23c7: 17 of its samples were NaN where `Rotation3::scaled_axis` was NaN;
/// 0xaae4_9aed_092a_05e6 before. `rotation_vector` changes only such values, so every
/// other bit is the same.)
#[test]
fn plan_sessions_of_the_existing_activities_are_unchanged() {
    let want = [
        ("family 5000 R", 0x8a05_4af0_8d9a_bdab_u64),
        ("realistic 5001 L", 0xce00_527c_7075_e209),
    ];
    let cfgs = [
        SimConfig::family(5000, Side::Right),
        SimConfig::realistic(5001, Side::Left),
    ];
    let got: Vec<u64> = cfgs
        .iter()
        .map(|cfg| {
            fingerprint(&SimSession::generate_plan(
                cfg,
                &imupose_sim::Plans::everything(),
            ))
        })
        .collect();
    for (g, (name, w)) in got.iter().zip(want) {
        assert_eq!(*g, w, "{name}: {g:#018x} (all: {got:#018x?})");
    }
}
