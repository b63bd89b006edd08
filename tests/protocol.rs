//! The wire protocol: every message survives a round trip; garbage,
//! truncation and bit flips between and within frames never panic, are
//! counted, never yield a message that was not sent, and the decoder reads
//! the next whole frame; the specification's worked example is the code's.

use proptest::prelude::*;
use roboevi::link::protocol::*;
use roboevi::link::serial::arm_message;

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
    (
        finite(),
        finite(),
        finite(),
        finite(),
        0u8..4,
        any::<u16>(),
        0u8..3,
    )
        .prop_map(
            |(a, b, c, d, grip, driver_errors, reference)| WireCartTelemetry {
                trans_mm: a,
                trans_mm_s: b,
                rot_deg: c,
                rot_deg_s: d,
                grip,
                driver_errors,
                reference,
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
            (parameters(), any::<bool>())
        )
            .prop_map(|((v, f, n), fw, b, c, (p, air_sensor))| {
                Message::HelloReply {
                    protocol_version: v,
                    fingerprint: f,
                    host_nonce: n,
                    firmware_version: fw,
                    boot_id: b,
                    cycle_ms: c,
                    parameters: p,
                    air_sensor,
                }
            }),
        (
            any::<u32>(),
            any::<u16>(),
            (any::<bool>(), any::<bool>()),
            wire_cart(),
            wire_cart()
        )
            .prop_map(
                |(seq, ttl_ms, (enable, exchange), a, b)| Message::Setpoint {
                    seq,
                    ttl_ms,
                    enable,
                    exchange,
                    carts: [a, b]
                }
            ),
        (any::<u32>(), finite(), finite()).prop_map(|(seq, instrument_mm_s, instrument_deg_s)| {
            Message::Arm {
                seq,
                instrument_mm_s,
                instrument_deg_s,
            }
        }),
        any::<u8>().prop_map(|cart| Message::Reference { cart }),
        (
            any::<u32>(),
            any::<u32>(),
            cart_telemetry(),
            cart_telemetry(),
            (0u8..4, 0u8..3),
            (any::<u16>(), any::<u16>()),
            (any::<u16>(), 0u8..8, any::<u16>())
        )
            .prop_map(
                |(
                    applied_seq,
                    firmware_time_ms,
                    a,
                    b,
                    (state, air),
                    (watchdog_trips, bad_frames),
                    (refused, refusal, unsent_frames),
                )| {
                    Message::Telemetry {
                        applied_seq,
                        firmware_time_ms,
                        carts: [a, b],
                        state,
                        watchdog_trips,
                        bad_frames,
                        refused,
                        refusal,
                        unsent_frames,
                        air,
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
    let m = arm_message(1, [19.0, 52.0]);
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
    assert_eq!(lengths.len(), 6, "{lengths:?}");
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
        // A message's section ends at the next heading, of any level.
        let section = section.split("\n## ").next().unwrap();
        let heading = section.lines().next().unwrap();
        let Some((_, rest)) = heading.split_once(", type 0x") else {
            continue;
        };
        let kind = u8::from_str_radix(&rest[..2], 16).unwrap();
        let body: usize = rest
            .split(", body ")
            .nth(1)
            .and_then(|b| {
                b.trim_end_matches(" bytes")
                    .trim_end_matches(" byte")
                    .parse()
                    .ok()
            })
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

/// A frame as the specification shows it: hex bytes, 16 a line.
fn hex_lines(frame: &[u8]) -> String {
    frame
        .chunks(16)
        .map(|c| {
            c.iter()
                .map(|b| format!("{b:02x}"))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The worked session of the specification, generated: the firmware
/// simulator and the drive, exchanging the frames of the wire in lock
/// step (one setpoint and one telemetry frame per 5 ms cycle, no delay),
/// from the hello to the first handover. Returns (title, frame) in order.
fn worked_session() -> Vec<(String, Vec<u8>)> {
    use roboevi::config::{Config, StrategyName};
    use roboevi::drive::{Drive, Intent};
    use roboevi::link::firmware::FirmwareSim;
    use roboevi::robot::{AxisCommand, CartId, GripCommand, GripState, PerCart, Telemetry};
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 0xB007_1D00);
    fw.boot_unreferenced(&config, 0xB007_1D00);
    let mut out = Vec::new();
    let hello = Message::Hello {
        protocol_version: PROTOCOL_VERSION,
        fingerprint: fingerprint(),
        host_nonce: 0x1234_ABCD,
    }
    .frame();
    out.push((
        "host: hello, host_nonce 0x1234abcd".to_string(),
        hello.clone(),
    ));
    let reply = fw.receive(&hello, 0.0);
    out.push((
        "firmware: hello_reply, boot_id 0xb0071d00, cycle 5 ms, the roboEVI parameters".into(),
        reply,
    ));
    let decode = |frame: &[u8]| {
        let mut m = None;
        Decoder::new().feed(frame, |x| m = Some(x));
        m.expect("a frame of the firmware simulator decodes")
    };
    let boot = fw.tick(0.0);
    out.push((
        "firmware: telemetry at boot: disarmed, both grippers clamped, safe start (0x0080) on both carts, neither cart referenced, both counting from 0".into(),
        boot,
    ));
    let arm = arm_message(1, [19.0, 52.0]).frame();
    out.push(("host: arm, seq 1".into(), arm.clone()));
    fw.receive(&arm, 0.001);
    let mut drive = Drive::with_strategy(&config, StrategyName::Adaptive);
    // The operator confirms referencing at once, then inserts at 10 mm/s.
    let mut intent = Intent {
        reference: true,
        ..Intent::velocity(0.0, 0.0)
    };
    let mut last_reference = [0u8; 2];
    let grip = |code: u8| match code {
        0 => GripState::Released,
        1 => GripState::Clamping,
        2 => GripState::Clamped,
        _ => GripState::Releasing,
    };
    let mut since = [0.0f64; 2];
    let mut last_grip = [2u8; 2];
    let mut last_sent = [true; 2];
    let mut seq = 0u32;
    let mut firsts = 0;
    let mut t = 0.005;
    let mut released_once = false;
    while t < 30.0 {
        let frame = fw.tick(t);
        let Message::Telemetry {
            carts,
            firmware_time_ms,
            state,
            applied_seq,
            ..
        } = decode(&frame)
        else {
            panic!("telemetry expected");
        };
        let now = firmware_time_ms as f64 / 1000.0;
        for (i, c) in carts.iter().enumerate() {
            if c.grip != last_grip[i] {
                since[i] = now;
                last_grip[i] = c.grip;
            }
        }
        let cart = |i: usize| roboevi::link::serial::cart_telemetry(&carts[i], since[i]);
        let measured = Telemetry {
            time_s: now,
            carts: PerCart([cart(0), cart(1)]),
        };
        let o = drive.step(&intent, &measured);
        seq += 1;
        let sp = Message::Setpoint {
            seq,
            ttl_ms: 10,
            enable: true,
            exchange: false,
            carts: roboevi::link::serial::wire_carts(&o.setpoint),
        }
        .frame();
        let clamps = [
            o.setpoint.carts[CartId::A].grip == GripCommand::Clamp,
            o.setpoint.carts[CartId::B].grip == GripCommand::Clamp,
        ];
        let mut notes = Vec::new();
        if seq == 1 {
            notes.push("the first setpoint".to_string());
        }
        for i in 0..2 {
            if carts[i].reference != last_reference[i] {
                notes.push(format!(
                    "telemetry: cart {} now {}",
                    ["A", "B"][i],
                    ["not referenced", "referencing", "referenced"]
                        [usize::from(carts[i].reference.min(2))]
                ));
                last_reference[i] = carts[i].reference;
            }
        }
        if !o.unreferenced && intent.reference && o.reference.is_none() {
            notes.push("both carts referenced: driving resumes, and the operator inserts at 10 mm/s from the next setpoint on".into());
            intent = Intent::velocity(10.0, 0.0);
        }
        for i in 0..2 {
            if clamps[i] != last_sent[i] {
                notes.push(format!(
                    "cart {}'s grip changes to {}",
                    ["A", "B"][i],
                    if clamps[i] { "clamp" } else { "release" }
                ));
                firsts += 1;
                released_once |= !clamps[i];
            }
        }
        if o.handover {
            notes.push(format!("the roles swap: cart {} leads", o.leader));
        }
        if !notes.is_empty() {
            let describe = |c: CartId| {
                let s = o.setpoint.carts[c];
                let axis = |a: AxisCommand, unit: &str| match a {
                    AxisCommand::Velocity(v) => format!("velocity {v} {unit}/s"),
                    AxisCommand::Position(x) => format!("position {x} {unit}"),
                };
                format!(
                    "cart {c}: translation {}, rotation {}, {}",
                    axis(s.axes.trans, "mm"),
                    axis(s.axes.rot, "deg"),
                    if s.grip == GripCommand::Clamp {
                        "clamp"
                    } else {
                        "release"
                    }
                )
            };
            let m = |i: usize| {
                let c = &carts[i];
                format!(
                    "cart {}: translation {} mm at {} mm/s, {:?}",
                    ["A", "B"][i],
                    c.trans_mm,
                    c.trans_mm_s,
                    grip(c.grip)
                )
            };
            out.push((
                format!(
                    "firmware: telemetry at {firmware_time_ms} ms, state {state}, applied_seq {applied_seq}; {}; {}",
                    m(0),
                    m(1)
                ),
                frame.clone(),
            ));
            out.push((
                format!(
                    "host: setpoint seq {seq}, ttl 10 ms, enabled ({}); {}; {}",
                    notes.join("; "),
                    describe(CartId::A),
                    describe(CartId::B)
                ),
                sp.clone(),
            ));
        }
        last_sent = clamps;
        fw.receive(&sp, t + 0.0001);
        if let Some(c) = o.reference_request {
            let frame = Message::Reference {
                cart: c.index() as u8,
            }
            .frame();
            out.push((format!("host: reference, cart {c}"), frame.clone()));
            fw.receive(&frame, t + 0.0002);
        }
        if o.handover {
            break;
        }
        t += 0.005;
    }
    assert!(released_once && firsts >= 2, "no handover within 30 s");
    out
}

/// The specification's worked session is the code's, frame by frame
/// (`cargo test --test protocol -- --nocapture print_the_worked_session`
/// prints it).
#[test]
fn the_specifications_worked_session_is_the_codes() {
    let spec = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/PROTOCOL.md"))
        .unwrap();
    let session = worked_session();
    if std::env::var_os("ROBOEVI_PRINT_SESSION").is_some() {
        for (title, frame) in &session {
            println!("{title}\n\n```text\n{}\n```\n", hex_lines(frame));
        }
    }
    for (title, frame) in &session {
        assert!(
            spec.contains(&hex_lines(frame)),
            "PROTOCOL.md should show this frame ({title}):\n{}",
            hex_lines(frame)
        );
    }
}

/// A setpoint whose flags, modes or grips hold a code the protocol does not
/// define (a host's bug, or bits flipped with the CRC made to match) is a
/// bad frame, not a guess: neither "release" nor "velocity" is read into it.
#[test]
fn a_setpoint_with_an_undefined_code_is_a_bad_frame() {
    let cart = WireCart {
        trans: WireAxis {
            position_mode: false,
            value: 1.0,
        },
        rot: WireAxis {
            position_mode: true,
            value: 2.0,
        },
        clamp: true,
    };
    let good = Message::Setpoint {
        seq: 7,
        ttl_ms: 10,
        enable: true,
        exchange: false,
        carts: [cart; 2],
    };
    let frame = good.encode();
    let payload = cobs_decode(&frame[1..frame.len() - 1]).unwrap();
    let (type_and_body, _) = payload.split_at(payload.len() - 4);
    assert_eq!(decode_all(&frame).0, [good]);
    // Body offsets: flags, then each cart's modes and grip.
    for (offset, code) in [
        (6, 0b111),
        (6, 0x80),
        (7, 2),
        (12, 2),
        (17, 2),
        (18, 7),
        (23, 2),
        (28, 0xFF),
    ] {
        let mut p = type_and_body.to_vec();
        p[1 + offset] = code;
        p.extend_from_slice(&crc32(&p).to_le_bytes());
        let mut bytes = vec![0];
        cobs_encode(&p, &mut bytes);
        bytes.push(0);
        let (messages, d) = decode_all(&bytes);
        assert!(messages.is_empty(), "byte {offset} = {code}: {messages:?}");
        assert_eq!(d.bad_frames, 1);
        assert_eq!(
            d.last_error,
            Some(FrameError::Undefined { kind: 0x02, offset }),
            "byte {offset} = {code}"
        );
    }
}
