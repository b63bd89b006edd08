//! The wire protocol: every message survives a round trip; garbage,
//! truncation and bit flips between and within frames never panic, are
//! counted, never yield a message that was not sent, and the decoder reads
//! the next whole frame; the specification's worked example is the code's.

use proptest::prelude::*;
use roboevi::link::protocol::*;

fn finite() -> impl Strategy<Value = f32> {
    -1.0e4f32..1.0e4f32
}

fn wire_axis() -> impl Strategy<Value = WireAxis> {
    (any::<bool>(), finite()).prop_map(|(position_mode, value)| WireAxis {
        position_mode,
        value,
    })
}

fn wire_cart() -> impl Strategy<Value = WireCart> {
    (wire_axis(), wire_axis(), any::<bool>()).prop_map(|(trans, rot, clamp)| WireCart {
        trans,
        rot,
        clamp,
    })
}

fn cart_telemetry() -> impl Strategy<Value = WireCartTelemetry> {
    (finite(), finite(), finite(), finite(), 0u8..4, any::<u16>()).prop_map(
        |(a, b, c, d, grip, driver_errors)| WireCartTelemetry {
            trans_mm: a,
            trans_mm_s: b,
            rot_deg: c,
            rot_deg_s: d,
            grip,
            driver_errors,
        },
    )
}

fn parameters() -> impl Strategy<Value = RobotParameters> {
    (prop::array::uniform8(finite()), any::<[u16; 4]>()).prop_map(|(f, t)| RobotParameters {
        stroke_mm: f[0],
        stroke_deg: f[1],
        return_speed_mm_s: f[2],
        return_speed_deg_s: f[3],
        acceleration_mm_s2: f[4],
        acceleration_deg_s2: f[5],
        microsteps_per_mm: f[6],
        microsteps_per_deg: f[7],
        grippers: [
            GripperTimes {
                clamp_time_ms: t[0],
                release_time_ms: t[1],
            },
            GripperTimes {
                clamp_time_ms: t[2],
                release_time_ms: t[3],
            },
        ],
    })
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (any::<u16>(), any::<u32>(), any::<u32>()).prop_map(|(v, f, n)| Message::Hello {
            protocol_version: v,
            fingerprint: f,
            host_nonce: n
        }),
        (
            (any::<u16>(), any::<u32>(), any::<u32>()),
            any::<[u8; 4]>(),
            any::<u32>(),
            any::<u16>(),
            parameters()
        )
            .prop_map(|((v, f, n), fw, b, c, p)| {
                Message::HelloReply {
                    protocol_version: v,
                    fingerprint: f,
                    host_nonce: n,
                    firmware_version: fw,
                    boot_id: b,
                    cycle_ms: c,
                    parameters: p,
                }
            }),
        (
            any::<u32>(),
            any::<u16>(),
            any::<bool>(),
            wire_cart(),
            wire_cart()
        )
            .prop_map(|(seq, ttl_ms, enable, a, b)| Message::Setpoint {
                seq,
                ttl_ms,
                enable,
                carts: [a, b]
            }),
        any::<u32>().prop_map(|seq| Message::Arm { seq }),
        (
            any::<u32>(),
            any::<u32>(),
            cart_telemetry(),
            cart_telemetry(),
            0u8..3,
            any::<u16>(),
            any::<u16>()
        )
            .prop_map(
                |(applied_seq, firmware_time_ms, a, b, state, watchdog_trips, bad_frames)| {
                    Message::Telemetry {
                        applied_seq,
                        firmware_time_ms,
                        carts: [a, b],
                        state,
                        watchdog_trips,
                        bad_frames,
                    }
                }
            ),
    ]
}

fn decode_all(bytes: &[u8]) -> (Vec<Message>, Decoder) {
    let mut d = Decoder::new();
    let mut out = Vec::new();
    d.feed(bytes, |m| out.push(m));
    (out, d)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, .. ProptestConfig::default() })]

    #[test]
    fn every_message_survives_a_round_trip(m in message()) {
        let frame = m.frame();
        // Only the two delimiters are zero.
        prop_assert_eq!(frame.iter().filter(|&&b| b == 0).count(), 2);
        let (msgs, d) = decode_all(&frame);
        prop_assert_eq!(msgs, vec![m]);
        prop_assert_eq!(d.bad_frames, 0);
    }

    #[test]
    fn garbage_between_frames_is_counted_and_the_frames_still_arrive(
        a in message(), b in message(),
        g1 in prop::collection::vec(any::<u8>(), 0..200),
        g2 in prop::collection::vec(any::<u8>(), 0..200),
    ) {
        let mut stream = g1.clone();
        stream.extend(a.frame());
        stream.extend(&g2);
        stream.extend(b.frame());
        let (msgs, d) = decode_all(&stream);
        // Both frames arrive; garbage yields nothing that was not sent
        // (a CRC-32 lets random bytes through about once in 4 billion).
        prop_assert!(msgs.len() >= 2, "{:?}", msgs);
        prop_assert_eq!(&msgs[msgs.len() - 1], &b);
        prop_assert!(msgs.contains(&a));
        for m in &msgs {
            prop_assert!(m == &a || m == &b, "garbage made {:?}", m);
        }
        if g2.iter().any(|&x| x != 0) {
            prop_assert!(d.bad_frames >= 1);
        }
    }

    #[test]
    fn a_bit_flip_never_yields_another_message(m in message(), next in message(), bit in 0usize..4096) {
        let mut frame = m.frame();
        let i = 1 + bit / 8 % (frame.len() - 2);
        frame[i] ^= 1 << (bit % 8);
        frame.extend(next.frame());
        let (msgs, d) = decode_all(&frame);
        prop_assert!(d.bad_frames >= 1);
        prop_assert_eq!(msgs.last(), Some(&next));
        prop_assert!(!msgs[..msgs.len() - 1].iter().any(|x| x != &m), "{:?}", msgs);
        prop_assert!(msgs.len() <= 2);
    }

    #[test]
    fn a_truncated_frame_is_lost_and_the_next_one_read(m in message(), next in message(), cut in 1usize..80) {
        let frame = m.frame();
        let keep = frame.len().saturating_sub(cut).max(1);
        let mut stream = frame[..keep].to_vec();
        stream.extend(next.frame());
        let (msgs, _) = decode_all(&stream);
        prop_assert_eq!(msgs.last(), Some(&next));
        for x in &msgs {
            prop_assert!(x == &next || x == &m);
        }
    }

    #[test]
    fn any_bytes_at_all_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
        let (msgs, d) = decode_all(&bytes);
        prop_assert!(msgs.len() as u64 + d.bad_frames <= bytes.len() as u64);
    }
}

#[test]
fn the_fingerprint_covers_the_layouts() {
    assert_eq!(fingerprint(), crc32(LAYOUTS.as_bytes()));
    assert_ne!(
        fingerprint(),
        crc32(LAYOUTS.replace("u16", "u32").as_bytes())
    );
}

/// The worked example in assets/PROTOCOL.md is what this code sends.
#[test]
fn the_specifications_worked_example_is_the_codes() {
    let m = Message::Arm { seq: 1 };
    let hex: Vec<String> = m.frame().iter().map(|b| format!("{b:02x}")).collect();
    let frame = hex.join(" ");
    let crc = crc32(&m.payload());
    let spec = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/PROTOCOL.md"))
        .unwrap();
    assert!(
        spec.contains(&frame),
        "PROTOCOL.md should show the frame {frame}"
    );
    assert!(
        spec.contains(&format!("0x{crc:08X}")),
        "PROTOCOL.md should show the CRC 0x{crc:08X}"
    );
    assert!(
        spec.contains(&format!("0x{:08X}", fingerprint())),
        "PROTOCOL.md should show the fingerprint 0x{:08X}",
        fingerprint()
    );
    for line in LAYOUTS.lines() {
        assert!(
            spec.contains(line),
            "PROTOCOL.md should quote the layout {line}"
        );
    }
}

/// The specification's version, message sizes and table offsets are the
/// code's: each "type 0xNN, body N bytes" heading has the length this code
/// writes, and each table's rows follow one another without gaps.
#[test]
fn the_specifications_sizes_and_offsets_are_the_codes() {
    let spec = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/PROTOCOL.md"))
        .unwrap();
    assert!(
        spec.starts_with(&format!(
            "# roboevi firmware protocol, version {PROTOCOL_VERSION}\n"
        )),
        "the title names another version"
    );
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let mut lengths = std::collections::BTreeMap::new();
    for _ in 0..200 {
        let m = proptest::strategy::ValueTree::current(&message().new_tree(&mut runner).unwrap());
        lengths.insert(m.kind(), m.payload().len() - 1);
    }
    assert_eq!(lengths.len(), 5, "{lengths:?}");
    let size = |t: &str| match t {
        "u8" => 1,
        "u16" => 2,
        "u32" | "f32" => 4,
        "4 x u8" => 4,
        other => other
            .trim_end_matches(" bytes")
            .parse::<usize>()
            .unwrap_or_else(|_| panic!("a field of type {other}")),
    };
    for section in spec.split("\n### ").skip(1) {
        let heading = section.lines().next().unwrap();
        let Some((_, rest)) = heading.split_once(", type 0x") else {
            continue;
        };
        let kind = u8::from_str_radix(&rest[..2], 16).unwrap();
        let body: usize = rest
            .split(", body ")
            .nth(1)
            .and_then(|b| b.trim_end_matches(" bytes").parse().ok())
            .unwrap_or_else(|| panic!("no body size in {heading}"));
        assert_eq!(Some(&body), lengths.get(&kind), "{heading}");
        // The table: | offset | field | type | meaning |, rows in order.
        let mut at = 0;
        for row in section
            .lines()
            .filter(|l| l.starts_with("| ") && !l.starts_with("| offset"))
        {
            let cells: Vec<&str> = row.split('|').map(str::trim).collect();
            let offset: usize = cells[1].parse().unwrap_or_else(|_| panic!("{row}"));
            assert_eq!(offset, at, "{heading}: {row}");
            at += size(cells[3]);
        }
        assert_eq!(at, body, "{heading}: the rows cover {at} of {body} bytes");
    }
}
