//! The firmware's state machine, on its own: boot, handshake, arm, the
//! watchdog, enable = 0, restarts, bad frames, the refusals, the strokes,
//! referencing, drivers that do not answer.

use roboevi_firmware::machine::{
    END_MARGIN, FLAG_HOMING_ACTIVE, FLAG_POSITION_UNCERTAIN, TIC_SAFE_START_VIOLATION,
    TIC_SERIAL_ERROR,
};
use roboevi_firmware::units::TIC_MAX_SPEED;
use roboevi_firmware::{DriverCommand, Firmware, Identity, ROBOEVI, Readings, TicReading};
use roboevi_protocol::{
    Decoder, Message, PROTOCOL_VERSION, WireAxis, WireCart, fingerprint, reference, refusal, state,
};

fn id() -> Identity {
    Identity::roboevi(ROBOEVI)
}

const MS: u64 = 1000;

/// 5 mm/s of translation as a Tic's target velocity: microsteps per
/// 10,000 s at 400 microsteps per mm (`ROBOEVI`).
const FIVE_MM_S: DriverCommand = DriverCommand::Velocity(5 * 400 * 10_000);

/// The arm, with the roboEVI instrument's limits (19 mm/s, 52 deg/s).
fn arm(seq: u32) -> Message {
    Message::Arm {
        seq,
        instrument_mm_s: 19.0,
        instrument_deg_s: 52.0,
    }
}

/// Axis `a`'s Tic count where it stands `x` from home (mm, deg).
fn count_at(a: usize, x: f32) -> i32 {
    id().units(a).steps(x) + id().home_steps(a)
}

/// Four Tics at rest at home, started, certain.
fn still() -> Readings {
    let at_home = |a| {
        Some(TicReading {
            position: id().home_steps(a),
            ..TicReading::default()
        })
    };
    [[at_home(0), at_home(1)]; 2]
}

/// Every cart at `v_mm_s` (translation), as the Tic reports it.
fn moving(v_mm_s: f32) -> Readings {
    let mut r = still();
    for cart in &mut r {
        cart[0].as_mut().unwrap().velocity = (v_mm_s * 400.0 * 10_000.0) as i32;
    }
    r
}

fn velocity(v: f32) -> WireAxis {
    WireAxis {
        position_mode: false,
        value: v,
    }
}

fn cart(v_mm_s: f32, clamp: bool) -> WireCart {
    WireCart {
        trans: velocity(v_mm_s),
        rot: velocity(0.0),
        clamp,
    }
}

fn setpoint(seq: u32, carts: [WireCart; 2]) -> Message {
    Message::Setpoint {
        seq,
        ttl_ms: 10,
        enable: true,
        exchange: false,
        carts,
    }
}

fn send(fw: &mut Firmware, m: Message, now_us: u64) -> Vec<Message> {
    let mut replies = Vec::new();
    fw.receive(&m.encode(), now_us, |f| {
        Decoder::new().feed(f, |m| replies.push(m))
    });
    replies
}

/// The telemetry a cycle sends.
fn telemetry(out: &roboevi_firmware::CycleOutput) -> Message {
    let mut m = None;
    Decoder::new().feed(&out.telemetry, |x| m = Some(x));
    m.expect("a telemetry frame")
}

fn armed(now_us: u64) -> Firmware {
    let mut fw = Firmware::boot(id(), 0xB007, 0);
    fw.cycle(0, &still());
    assert!(fw.receive(&arm(1).encode(), now_us, |_| {}));
    fw
}

#[test]
fn at_boot_it_is_disarmed_both_grippers_clamped_every_axis_still_and_telemetry_flows() {
    let mut fw = Firmware::boot(id(), 0xB007, 0);
    let mut r = still();
    for cart in &mut r {
        for axis in cart.iter_mut() {
            axis.as_mut().unwrap().error_status = TIC_SAFE_START_VIOLATION;
            axis.as_mut().unwrap().misc_flags = FLAG_POSITION_UNCERTAIN;
        }
    }
    let out = fw.cycle(0, &r);
    assert_eq!(out.drivers, [[DriverCommand::Velocity(0); 2]; 2]);
    assert_eq!(out.clamp, [true, true]);
    match telemetry(&out) {
        Message::Telemetry {
            applied_seq,
            firmware_time_ms,
            carts,
            state: s,
            watchdog_trips,
            bad_frames,
            refused,
            refusal: why,
            unsent_frames,
            air,
        } => {
            assert_eq!((applied_seq, firmware_time_ms, s), (0, 0, state::DISARMED));
            assert_eq!((watchdog_trips, bad_frames, refused, why), (0, 0, 0, 0));
            assert_eq!(unsent_frames, 0);
            assert_eq!(air, roboevi_protocol::air::NOT_MONITORED, "no sensor");
            for c in carts {
                assert_eq!(c.grip, 2, "clamped");
                assert_eq!(c.driver_errors, TIC_SAFE_START_VIOLATION, "as read");
                assert_eq!(c.reference, reference::UNREFERENCED);
            }
        }
        other => panic!("{other:?}"),
    }
    // The clock counts from boot, by the cycle's due time.
    let out = fw.cycle(5 * MS, &r);
    assert!(matches!(
        telemetry(&out),
        Message::Telemetry {
            firmware_time_ms: 5,
            ..
        }
    ));
}

/// Drivers that kept their power (and so their counts) and say their
/// position is certain: the carts are referenced from the first cycle.
#[test]
fn drivers_certain_of_their_position_at_boot_make_the_carts_referenced() {
    let mut fw = Firmware::boot(id(), 1, 0);
    let mut r = still();
    r[1][1].as_mut().unwrap().misc_flags = FLAG_POSITION_UNCERTAIN;
    fw.cycle(0, &r);
    assert_eq!(fw.reference(0), reference::REFERENCED);
    assert_eq!(fw.reference(1), reference::UNREFERENCED);
}

#[test]
fn every_hello_is_answered_with_its_nonce_the_boot_id_and_the_parameters() {
    let mut fw = Firmware::boot(id(), 0xB0071D00, 0);
    for nonce in [1, 0x1234ABCD] {
        // Even a hello of another version: the host compares and refuses.
        let replies = send(
            &mut fw,
            Message::Hello {
                protocol_version: 99,
                fingerprint: 7,
                host_nonce: nonce,
            },
            0,
        );
        assert_eq!(
            replies,
            vec![Message::HelloReply {
                protocol_version: PROTOCOL_VERSION,
                fingerprint: fingerprint(),
                host_nonce: nonce,
                firmware_version: [0, 4, 0, 0],
                boot_id: 0xB0071D00,
                cycle_ms: 5,
                parameters: ROBOEVI,
                air_sensor: false,
            }]
        );
    }
}

#[test]
fn disarmed_it_reads_setpoints_and_applies_none() {
    let mut fw = Firmware::boot(id(), 1, 0);
    fw.cycle(0, &still());
    send(&mut fw, setpoint(1, [cart(5.0, true); 2]), MS);
    let out = fw.cycle(5 * MS, &still());
    assert_eq!(out.drivers, [[DriverCommand::Velocity(0); 2]; 2]);
    assert_eq!(fw.applied_seq(), 0);
}

#[test]
fn an_arm_names_the_next_seq_and_older_or_repeated_setpoints_are_dropped() {
    let mut fw = Firmware::boot(id(), 1, 0);
    fw.cycle(0, &still());
    send(&mut fw, setpoint(9, [cart(5.0, true); 2]), 0);
    assert!(fw.receive(&arm(10).encode(), MS, |_| {}));
    assert_eq!(fw.state(), state::ARMED);
    assert_eq!(fw.applied_seq(), 9);
    // Until a setpoint comes, the axes hold.
    let out = fw.cycle(5 * MS, &still());
    assert_eq!(out.drivers[0][0], DriverCommand::Velocity(0));
    send(&mut fw, setpoint(9, [cart(-5.0, true); 2]), 6 * MS);
    assert_eq!(fw.applied_seq(), 9, "seq 9 is before the arm");
    send(&mut fw, setpoint(10, [cart(5.0, true); 2]), 6 * MS);
    send(&mut fw, setpoint(10, [cart(-5.0, true); 2]), 7 * MS);
    assert_eq!(fw.applied_seq(), 10);
    let out = fw.cycle(10 * MS, &still());
    assert_eq!(out.drivers[0][0], FIVE_MM_S);
    assert_eq!(out.drivers[1][0], FIVE_MM_S);
}

/// The watchdog at its figure: armed 49 ms after the last setpoint,
/// tripped after 50; every axis to rest, the valves as they were, latched
/// until an arm.
#[test]
fn without_setpoints_the_watchdog_trips_at_50_ms_brakes_keeps_the_valves_and_latches() {
    let mut fw = armed(0);
    let mut t = 0;
    let mut seq = 1;
    while t < 100 * MS {
        send(
            &mut fw,
            setpoint(seq, [cart(5.0, true), cart(5.0, false)]),
            t,
        );
        fw.cycle(t, &moving(5.0));
        seq += 1;
        t += 5 * MS;
    }
    let last = t - 5 * MS;
    fw.cycle(last + 49 * MS, &moving(5.0));
    assert_eq!(fw.state(), state::ARMED);
    let out = fw.cycle(last + 51 * MS, &moving(5.0));
    assert_eq!(fw.state(), state::WATCHDOG);
    assert_eq!(fw.watchdog_trips(), 1);
    assert_eq!(out.drivers, [[DriverCommand::Velocity(0); 2]; 2]);
    assert_eq!(out.clamp, [true, false]);
    send(
        &mut fw,
        setpoint(seq, [cart(5.0, true), cart(5.0, true)]),
        last + 52 * MS,
    );
    let out = fw.cycle(last + 55 * MS, &still());
    assert_eq!(out.drivers[0][0], DriverCommand::Velocity(0), "latched");
    assert_eq!(out.clamp, [true, false], "no grip change while latched");
    assert!(matches!(
        telemetry(&out),
        Message::Telemetry {
            state: state::WATCHDOG,
            watchdog_trips: 1,
            ..
        }
    ));
    assert!(fw.receive(&arm(seq + 1).encode(), last + 56 * MS, |_| {}));
    send(
        &mut fw,
        setpoint(seq + 1, [cart(5.0, true); 2]),
        last + 57 * MS,
    );
    let out = fw.cycle(last + 60 * MS, &still());
    assert_eq!(fw.state(), state::ARMED);
    assert_eq!(out.drivers[0][0], FIVE_MM_S);
}

/// A setpoint past its lifetime brakes every axis, armed still; the next
/// one resumes.
#[test]
fn a_setpoint_past_its_ttl_brakes_and_the_next_one_resumes() {
    let mut fw = armed(0);
    send(&mut fw, setpoint(1, [cart(5.0, true); 2]), 0);
    let out = fw.cycle(5 * MS, &still());
    assert_ne!(out.drivers[0][0], DriverCommand::Velocity(0));
    let out = fw.cycle(15 * MS, &still());
    assert_eq!(out.drivers[0][0], DriverCommand::Velocity(0), "ttl 10 ms");
    assert_eq!(fw.state(), state::ARMED);
    send(&mut fw, setpoint(2, [cart(5.0, true); 2]), 16 * MS);
    let out = fw.cycle(20 * MS, &still());
    assert_ne!(out.drivers[0][0], DriverCommand::Velocity(0));
}

#[test]
fn enable_0_brakes_ignores_the_grip_fields_and_disarms() {
    let mut fw = armed(0);
    send(&mut fw, setpoint(1, [cart(5.0, true), cart(5.0, false)]), 0);
    fw.cycle(5 * MS, &moving(5.0));
    let Message::Setpoint { carts, .. } = setpoint(2, [cart(5.0, false), cart(5.0, true)]) else {
        unreachable!()
    };
    send(
        &mut fw,
        Message::Setpoint {
            seq: 2,
            ttl_ms: 10,
            enable: false,
            exchange: false,
            carts,
        },
        6 * MS,
    );
    let out = fw.cycle(10 * MS, &moving(5.0));
    assert_eq!(fw.state(), state::DISARMED);
    assert_eq!(out.drivers, [[DriverCommand::Velocity(0); 2]; 2]);
    assert_eq!(out.clamp, [true, false]);
}

/// A restart while the valves kept their state (B released, as after an
/// exchange): disarmed, a new boot id, the clock from 0, counters reset,
/// each gripper as it was.
#[test]
fn a_restart_comes_back_disarmed_with_its_valves_as_they_were() {
    let mut fw = Firmware::boot_with_valves(id(), 2, 1_000 * MS, [true, false]);
    let out = fw.cycle(1_000 * MS, &still());
    assert_eq!(out.clamp, [true, false]);
    match telemetry(&out) {
        Message::Telemetry {
            firmware_time_ms,
            state: s,
            carts,
            ..
        } => {
            assert_eq!((firmware_time_ms, s), (0, state::DISARMED));
            assert_eq!((carts[0].grip, carts[1].grip), (2, 0));
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(fw.boot_id(), 2);
}

#[test]
fn bad_frames_are_counted_and_the_next_good_one_is_read() {
    let mut fw = Firmware::boot(id(), 1, 0);
    let mut bytes = arm(1).encode().to_vec();
    bytes[3] ^= 0x40;
    bytes.extend_from_slice(&[0x13, 0x37, 0x00]);
    bytes.extend_from_slice(&arm(1).encode());
    assert!(fw.receive(&bytes, 0, |_| {}));
    assert_eq!(fw.bad_frames(), 2);
    assert_eq!(fw.state(), state::ARMED);
    let out = fw.cycle(5 * MS, &still());
    assert!(matches!(
        telemetry(&out),
        Message::Telemetry { bad_frames: 2, .. }
    ));
}

/// A grip change takes effect with the next cycle, and telemetry shows
/// the gripper on its way for its time, then there.
#[test]
fn a_valve_switches_with_the_cycle_and_the_grip_takes_its_time() {
    let mut fw = armed(0);
    send(
        &mut fw,
        setpoint(1, [cart(0.0, true), cart(0.0, false)]),
        MS,
    );
    let grip_b = |out: &roboevi_firmware::CycleOutput| match telemetry(out) {
        Message::Telemetry { carts, .. } => carts[1].grip,
        _ => unreachable!(),
    };
    let out = fw.cycle(5 * MS, &still());
    assert_eq!((out.clamp, grip_b(&out)), ([true, false], 3), "releasing");
    let mut seq = 2;
    let mut t = 10 * MS;
    while t < 55 * MS {
        send(
            &mut fw,
            setpoint(seq, [cart(0.0, true), cart(0.0, false)]),
            t - MS,
        );
        assert_eq!(grip_b(&fw.cycle(t, &still())), 3, "at {t} µs");
        seq += 1;
        t += 5 * MS;
    }
    send(
        &mut fw,
        setpoint(seq, [cart(0.0, true), cart(0.0, false)]),
        t - MS,
    );
    assert_eq!(grip_b(&fw.cycle(t, &still())), 0, "released after 50 ms");
}

mod refusals {
    use super::*;

    /// Drives the firmware to: A clamped, B released, both at rest.
    fn a_holds() -> (Firmware, u32, u64) {
        let mut fw = armed(0);
        let mut t = 0;
        let mut seq = 1;
        while t <= 60 * MS {
            send(
                &mut fw,
                setpoint(seq, [cart(0.0, true), cart(0.0, false)]),
                t,
            );
            fw.cycle(t, &still());
            seq += 1;
            t += 5 * MS;
        }
        assert_eq!(fw.grip(1, t), 0);
        (fw, seq, t)
    }

    fn refused(fw: &Firmware) -> (u16, u8) {
        fw.refused()
    }

    #[test]
    fn opening_the_last_clamped_gripper_is_refused_and_brakes() {
        let (mut fw, seq, t) = a_holds();
        send(
            &mut fw,
            setpoint(seq, [cart(3.0, false), cart(0.0, false)]),
            t,
        );
        assert_eq!(refused(&fw), (1, refusal::LAST_GRIP));
        assert_eq!(fw.applied_seq(), seq - 1, "not applied");
        let out = fw.cycle(t + 5 * MS, &still());
        assert_eq!(out.clamp, [true, false], "A still clamps");
        assert_eq!(out.drivers, [[DriverCommand::Velocity(0); 2]; 2]);
        assert!(matches!(
            telemetry(&out),
            Message::Telemetry {
                refused: 1,
                refusal: refusal::LAST_GRIP,
                ..
            }
        ));
        // So is opening one while the other is still on its way to clamp.
        let (mut fw, seq, t) = a_holds();
        send(
            &mut fw,
            setpoint(seq, [cart(0.0, true), cart(0.0, true)]),
            t,
        );
        fw.cycle(t + 5 * MS, &still());
        send(
            &mut fw,
            setpoint(seq + 1, [cart(0.0, false), cart(0.0, true)]),
            t + 10 * MS,
        );
        assert_eq!(refused(&fw), (1, refusal::LAST_GRIP), "B only clamping");
    }

    #[test]
    fn in_an_exchange_both_may_open() {
        let (mut fw, seq, t) = a_holds();
        send(
            &mut fw,
            Message::Setpoint {
                seq,
                ttl_ms: 10,
                enable: true,
                exchange: true,
                carts: [cart(0.0, false), cart(0.0, false)],
            },
            t,
        );
        assert_eq!(refused(&fw), (0, refusal::NONE));
        assert_eq!(fw.cycle(t + 5 * MS, &still()).clamp, [false, false]);
    }

    /// B clamps onto the instrument A drives at 5 mm/s while B itself
    /// still stands: refused; once B moves with A it is taken.
    #[test]
    fn clamping_a_cart_moving_unlike_the_engaged_one_is_refused() {
        let (mut fw, seq, t) = a_holds();
        send(
            &mut fw,
            setpoint(seq, [cart(5.0, true), cart(5.0, false)]),
            t,
        );
        let mut r = still();
        r[0][0].as_mut().unwrap().velocity = 5 * 400 * 10_000;
        fw.cycle(t + 5 * MS, &r);
        send(
            &mut fw,
            setpoint(seq + 1, [cart(5.0, true), cart(5.0, true)]),
            t + 6 * MS,
        );
        assert_eq!(refused(&fw), (1, refusal::GRIP_AT_SPEED));
        fw.cycle(t + 10 * MS, &moving(5.0));
        send(
            &mut fw,
            setpoint(seq + 2, [cart(5.0, true), cart(5.0, true)]),
            t + 11 * MS,
        );
        assert_eq!(refused(&fw), (1, refusal::GRIP_AT_SPEED), "taken");
        assert_eq!(fw.applied_seq(), seq + 2);
    }

    #[test]
    fn moving_two_engaged_carts_apart_is_refused() {
        let mut fw = armed(0);
        send(&mut fw, setpoint(1, [cart(5.0, true), cart(5.3, true)]), 0);
        assert_eq!(refused(&fw), (0, refusal::NONE), "within 0.5 mm/s");
        send(&mut fw, setpoint(2, [cart(5.0, true), cart(6.0, true)]), MS);
        assert_eq!(refused(&fw), (1, refusal::CARTS_APART));
        // A position move of one clamped cart is a move apart too.
        let mut carts = [cart(0.0, true), cart(0.0, true)];
        carts[1].rot = WireAxis {
            position_mode: true,
            value: 10.0,
        };
        send(&mut fw, setpoint(3, carts), 2 * MS);
        assert_eq!(refused(&fw), (2, refusal::CARTS_APART));
    }

    /// A cart not referenced holds still whatever its fields say: two
    /// engaged carts told to move alike while one of them cannot move are
    /// apart; both unreferenced, nothing moves, nothing is refused.
    #[test]
    fn carts_apart_counts_what_an_unreferenced_cart_would_do() {
        let mut fw = Firmware::boot(id(), 1, 0);
        let mut r = still();
        r[1][0].as_mut().unwrap().misc_flags = FLAG_POSITION_UNCERTAIN;
        fw.cycle(0, &r);
        fw.receive(&arm(1).encode(), 0, |_| {});
        send(&mut fw, setpoint(1, [cart(5.0, true); 2]), 0);
        assert_eq!(
            refused(&fw),
            (1, refusal::CARTS_APART),
            "A would move, B not"
        );
        let mut fw = Firmware::boot(id(), 1, 0);
        r[0][0].as_mut().unwrap().misc_flags = FLAG_POSITION_UNCERTAIN;
        fw.cycle(0, &r);
        fw.receive(&arm(1).encode(), 0, |_| {});
        send(&mut fw, setpoint(1, [cart(5.0, true), cart(-5.0, true)]), 0);
        assert_eq!(refused(&fw), (0, refusal::NONE));
    }

    /// Only refused setpoints: nothing feeds the watchdog.
    #[test]
    fn a_host_that_sends_only_refused_setpoints_trips_the_watchdog() {
        let (mut fw, mut seq, mut t) = a_holds();
        let start = t;
        while t < start + 60 * MS {
            send(
                &mut fw,
                setpoint(seq, [cart(0.0, false), cart(0.0, false)]),
                t,
            );
            fw.cycle(t, &still());
            seq += 1;
            t += 5 * MS;
        }
        assert_eq!(fw.state(), state::WATCHDOG);
        assert_eq!(fw.cycle(t, &still()).clamp, [true, false]);
    }
}

/// A clamped, B released, both at rest, armed: the seq and time next.
fn b_released() -> (Firmware, u32, u64) {
    let mut fw = armed(0);
    let mut t = 0;
    for seq in 1..=12 {
        send(
            &mut fw,
            setpoint(seq, [cart(0.0, true), cart(0.0, false)]),
            t,
        );
        fw.cycle(t, &still());
        t += 5 * MS;
    }
    (fw, 13, t)
}

/// Whatever the host asks, no axis is told to pass its hard end: near it
/// the velocity is no more than the axis can brake from after a cycle.
#[test]
fn the_firmware_keeps_every_axis_inside_its_stroke() {
    let (mut fw, seq, t) = b_released();
    send(
        &mut fw,
        setpoint(seq, [cart(0.0, true), cart(50.0, false)]),
        t,
    );
    let end = 8.75 - END_MARGIN[0];
    for (at_mm, most_mm_s) in [(0.0, 50.0), (8.0, 40.0), (8.7, 10.0), (end, 0.0)] {
        let mut r = still();
        r[1][0].as_mut().unwrap().position = count_at(0, at_mm);
        let out = fw.cycle(t + MS, &r);
        let DriverCommand::Velocity(v) = out.drivers[1][0] else {
            panic!("{:?}", out.drivers[1][0])
        };
        let v_mm_s = v as f32 / 400.0 / 10_000.0;
        assert!(v_mm_s <= most_mm_s + 1e-3, "at {at_mm} mm: {v_mm_s} mm/s");
        // A cycle at that speed, then braking at 1000 mm/s^2.
        let stop_at = at_mm + v_mm_s * 0.005 + v_mm_s * v_mm_s / 2000.0;
        assert!(
            stop_at <= end + 1e-4,
            "at {at_mm} mm: stops at {stop_at} mm"
        );
    }
    // A position past the end is the end; a speed beyond a Tic is a Tic's.
    let mut carts = [cart(0.0, true), cart(0.0, false)];
    carts[1].trans = WireAxis {
        position_mode: true,
        value: 30.0,
    };
    let (mut fw, seq, t) = b_released();
    send(&mut fw, setpoint(seq, carts), t);
    let out = fw.cycle(t + MS, &still());
    assert_eq!(fw.refused().0, 0);
    assert_eq!(
        out.drivers[1][0],
        DriverCommand::Position((end * 400.0).floor() as i32 + id().home_steps(0))
    );
    let (mut fw, seq, t) = b_released();
    send(
        &mut fw,
        setpoint(seq, [cart(0.0, true), cart(-200.0, false)]),
        t,
    );
    let out = fw.cycle(t + MS, &still());
    assert_eq!(out.drivers[1][0], DriverCommand::Velocity(-TIC_MAX_SPEED));
}

/// Both carts clamped, told 10 mm/s, cart A 0.02 mm from where the
/// firmware keeps it off its front end, cart B mid-stroke: A is slowed to
/// what it can brake from, and B with it; the two never move apart.
#[test]
fn keeping_one_clamped_cart_inside_its_stroke_slows_the_other_alike() {
    let mut fw = armed(0);
    send(&mut fw, setpoint(1, [cart(10.0, true); 2]), 0);
    let mut r = still();
    r[0][0].as_mut().unwrap().position = count_at(0, 8.73);
    let out = fw.cycle(MS, &r);
    let DriverCommand::Velocity(a) = out.drivers[0][0] else {
        panic!("{:?}", out.drivers[0][0])
    };
    assert!(a < 10 * 400 * 10_000, "A not slowed: {a}");
    assert_eq!(out.drivers[1][0], out.drivers[0][0], "B moves as A");
    // One of them released: each keeps its own.
    let mut fw = armed(0);
    let mut t = 0;
    for seq in 1..=12 {
        send(
            &mut fw,
            setpoint(seq, [cart(0.0, true), cart(0.0, false)]),
            t,
        );
        fw.cycle(t, &r);
        t += 5 * MS;
    }
    send(
        &mut fw,
        setpoint(13, [cart(10.0, true), cart(10.0, false)]),
        t,
    );
    let out = fw.cycle(t + MS, &r);
    assert_ne!(out.drivers[1][0], out.drivers[0][0]);
    assert_eq!(
        out.drivers[1][0],
        DriverCommand::Velocity(10 * 400 * 10_000)
    );
}

#[test]
fn values_that_are_not_numbers_are_rest() {
    let mut fw = armed(0);
    send(
        &mut fw,
        setpoint(1, [cart(f32::NAN, true), cart(f32::NAN, true)]),
        0,
    );
    let out = fw.cycle(MS, &still());
    assert_eq!(out.drivers[0][0], DriverCommand::Velocity(0));
}

/// A Tic that does not answer: its cart reports a serial error and every
/// axis brakes until it answers again.
#[test]
fn a_driver_that_does_not_answer_is_reported_and_stops_the_axes() {
    let mut fw = armed(0);
    send(&mut fw, setpoint(1, [cart(5.0, true); 2]), 0);
    let mut r = still();
    r[1][1] = None;
    let out = fw.cycle(MS, &r);
    assert_eq!(out.drivers[0][0], DriverCommand::Velocity(0));
    match telemetry(&out) {
        Message::Telemetry { carts, .. } => {
            assert_eq!(carts[0].driver_errors, 0);
            assert_eq!(carts[1].driver_errors, TIC_SERIAL_ERROR);
        }
        other => panic!("{other:?}"),
    }
    send(&mut fw, setpoint(2, [cart(5.0, true); 2]), 2 * MS);
    let out = fw.cycle(5 * MS, &still());
    assert_ne!(out.drivers[0][0], DriverCommand::Velocity(0));
}

/// Referencing cart B (released): each Tic homes by itself and counts from
/// its switch, then the cart goes to the centre; referenced there.
/// Cart A, unreferenced too, holds still meanwhile.
#[test]
fn referencing_homes_each_axis_and_centres() {
    let mut fw = Firmware::boot(id(), 1, 0);
    let mut r = still();
    for cart in &mut r {
        for axis in cart.iter_mut() {
            axis.as_mut().unwrap().misc_flags = FLAG_POSITION_UNCERTAIN;
        }
    }
    fw.cycle(0, &r);
    fw.receive(&arm(1).encode(), 0, |_| {});
    let mut seq = 1;
    let clock = std::cell::Cell::new(0u64);
    let mut step = |fw: &mut Firmware, r: &Readings, carts: [WireCart; 2]| {
        send(fw, setpoint(seq, carts), clock.get());
        seq += 1;
        clock.set(clock.get() + 5 * MS);
        fw.cycle(clock.get(), r)
    };
    // B releases, at rest; it cannot reference while clamped.
    fw.receive(&Message::Reference { cart: 1 }.encode(), 0, |_| {});
    assert_eq!(fw.reference(1), reference::UNREFERENCED);
    for _ in 0..12 {
        step(&mut fw, &r, [cart(0.0, true), cart(0.0, false)]);
    }
    fw.receive(
        &Message::Reference { cart: 1 }.encode(),
        clock.get(),
        |_| {},
    );
    assert_eq!(fw.reference(1), reference::REFERENCING);
    let out = step(&mut fw, &r, [cart(0.0, true), cart(0.0, false)]);
    assert_eq!(out.drivers[1], [DriverCommand::GoHomeReverse; 2]);
    assert_eq!(
        out.drivers[0],
        [DriverCommand::Velocity(0); 2],
        "A unreferenced: holds"
    );
    for cart in &mut r[1] {
        cart.as_mut().unwrap().misc_flags = FLAG_POSITION_UNCERTAIN | FLAG_HOMING_ACTIVE;
    }
    let out = step(&mut fw, &r, [cart(0.0, true), cart(0.0, false)]);
    assert_eq!(
        out.drivers[1],
        [DriverCommand::Homing; 2],
        "nothing ends its homing"
    );
    // The Tics are done: each counts 0 at its switch, certain; the firmware
    // takes that count as it is and brings the cart home.
    for cart in &mut r[1] {
        let reading = cart.as_mut().unwrap();
        reading.misc_flags = 0;
        reading.position = 0;
    }
    step(&mut fw, &r, [cart(0.0, true), cart(0.0, false)]);
    let out = step(&mut fw, &r, [cart(0.0, true), cart(0.0, false)]);
    assert_eq!(
        out.drivers[1],
        [
            DriverCommand::Position(7.75f32.mul_add(400.0, 0.0).round() as i32),
            DriverCommand::Position((36.2f32 * 35.5556).round() as i32),
        ],
        "to the centre, 7.75 mm and 36.2 deg from the switches"
    );
    assert_eq!(fw.reference(1), reference::REFERENCING);
    r[1] = still()[1];
    step(&mut fw, &r, [cart(0.0, true), cart(0.0, false)]);
    assert_eq!(fw.reference(1), reference::REFERENCED);
    assert_eq!(fw.reference(0), reference::UNREFERENCED);
}

/// A stop during referencing ends it: the cart is not referenced.
#[test]
fn enable_0_during_referencing_leaves_the_cart_unreferenced() {
    let mut fw = Firmware::boot_with_valves(id(), 1, 0, [true, false]);
    let mut r = still();
    r[1][0].as_mut().unwrap().misc_flags = FLAG_POSITION_UNCERTAIN;
    fw.cycle(0, &r);
    fw.receive(&arm(1).encode(), 0, |_| {});
    send(&mut fw, setpoint(1, [cart(0.0, true), cart(0.0, false)]), 0);
    fw.receive(&Message::Reference { cart: 1 }.encode(), 0, |_| {});
    assert_eq!(fw.reference(1), reference::REFERENCING);
    fw.cycle(5 * MS, &r);
    send(
        &mut fw,
        Message::Setpoint {
            seq: 2,
            ttl_ms: 10,
            enable: false,
            exchange: false,
            carts: [cart(0.0, true), cart(0.0, false)],
        },
        6 * MS,
    );
    let out = fw.cycle(10 * MS, &r);
    assert_eq!(fw.reference(1), reference::UNREFERENCED);
    assert_eq!(
        out.drivers[1],
        [DriverCommand::Halt; 2],
        "a homing Tic is halted"
    );
}

/// A board whose valves release unpowered switches them at boot: its
/// grippers are reported clamping for their clamp time, then clamped; one
/// whose valves clamp unpowered reports them clamped from the first frame.
#[test]
fn a_boot_that_switches_the_valves_reports_the_grippers_clamping_first() {
    let grips = |fw: &mut Firmware, at_ms: u64| match telemetry(&fw.cycle(at_ms * MS, &still())) {
        Message::Telemetry { carts, .. } => [carts[0].grip, carts[1].grip],
        other => panic!("{other:?}"),
    };
    let mut switching = Firmware::boot_switching_valves(id(), 1, 0);
    assert_eq!(grips(&mut switching, 0), [1, 1]);
    assert_eq!(grips(&mut switching, 45), [1, 1]);
    assert_eq!(grips(&mut switching, 50), [2, 2]);
    let mut clamped = Firmware::boot(id(), 1, 0);
    assert_eq!(grips(&mut clamped, 0), [2, 2]);
}
