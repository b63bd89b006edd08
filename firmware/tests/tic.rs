//! Every Tic command the firmware sends, as the I2C bytes the Tic user's
//! guide (section 10, "I²C command encoding") gives for it, on
//! `embedded-hal-mock`; and one board cycle: four Tics, two valves.

use embedded_hal_mock::eh1::delay::NoopDelay;
use embedded_hal_mock::eh1::digital::{
    Mock as PinMock, State as PinState, Transaction as PinTransaction,
};
use embedded_hal_mock::eh1::i2c::{Mock as I2cMock, Transaction as I2c};
use pololu_tic::Product;
use roboevi_firmware::board::{AirThreshold, Board, ValvePolarity};
use roboevi_firmware::machine::TIC_SERIAL_ERROR;
use roboevi_firmware::tic::{ADDRESSES, Tic};
use roboevi_firmware::units::AxisUnits;
use roboevi_firmware::{DriverCommand, Firmware, Identity, ROBOEVI};
use roboevi_protocol::{Decoder, Message, WireAxis, WireCart};

type MockTic = pololu_tic::I2c<I2cMock, NoopDelay>;

/// A Tic on a mock bus expecting `expected`, and a handle on the bus
/// (clones of a mock share its expectations).
fn tic(address: u8, expected: &[I2c]) -> (Tic<MockTic>, I2cMock) {
    let bus = I2cMock::new(expected);
    let t = Tic::new(pololu_tic::I2c::new_with_address(
        bus.clone(),
        Product::Tic36v4,
        NoopDelay::new(),
        address,
    ));
    (t, bus)
}

const RESET_TIMEOUT: u8 = 0x8C;

fn w32(cmd: u8, v: i32) -> Vec<u8> {
    let mut b = vec![cmd];
    b.extend_from_slice(&v.to_le_bytes());
    b
}

/// The guide's own example (section 10, "32-bit write"): "Set target
/// position" 1,234,567,890 to the default address 14 is `0xE0 0xD2 0x02
/// 0x96 0x49`.
#[test]
fn the_guides_example_set_target_position() {
    let (mut t, mut bus) = tic(
        14,
        &[
            I2c::write(14, vec![0xE0, 0xD2, 0x02, 0x96, 0x49]),
            I2c::write(14, vec![RESET_TIMEOUT]),
        ],
    );
    t.command(DriverCommand::Position(1_234_567_890)).unwrap();
    bus.done();
}

#[test]
fn each_cycle_command_then_reset_command_timeout() {
    for (command, bytes) in [
        // Set target velocity 0xE3, microsteps per 10,000 s.
        (
            DriverCommand::Velocity(-160_000_000),
            Some(w32(0xE3, -160_000_000)),
        ),
        (DriverCommand::Position(-24_800), Some(w32(0xE0, -24_800))),
        // Go home 0x97, a 7-bit write: 0 reverse.
        (DriverCommand::GoHomeReverse, Some(vec![0x97, 0x00])),
        // Halt and hold 0x89, a quick command (it sets "position
        // uncertain": a homing ended this way is not taken as done).
        (DriverCommand::Halt, Some(vec![0x89])),
        // Homing: nothing that would end it.
        (DriverCommand::Homing, None),
    ] {
        let mut expected: Vec<I2c> = bytes.into_iter().map(|b| I2c::write(15, b)).collect();
        expected.push(I2c::write(15, vec![RESET_TIMEOUT]));
        let (mut t, mut bus) = tic(15, &expected);
        t.command(command).unwrap();
        bus.done();
    }
}

#[test]
fn setup_gives_the_limits_and_start_energizes_and_exits_safe_start() {
    let u = AxisUnits::new(3200.0, 17.5, 10.0, 1000.0);
    let (mut t, mut bus) = tic(
        14,
        &[
            // Set max speed 0xE6: 10 mm/s at 3200 microsteps/mm, per 10,000 s.
            I2c::write(14, w32(0xE6, 320_000_000)),
            // Set max acceleration 0xEA, max deceleration 0xE9: per second
            // per 100 s.
            I2c::write(14, w32(0xEA, 320_000_000)),
            I2c::write(14, w32(0xE9, 320_000_000)),
            // Energize 0x85, exit safe start 0x83.
            I2c::write(14, vec![0x85]),
            I2c::write(14, vec![0x83]),
        ],
    );
    t.setup(&u).unwrap();
    t.start().unwrap();
    bus.done();
}

/// Two block reads ("Get variable" 0xA1): offsets 0x00 (operation state,
/// misc flags 1, error status) and 0x22 (current position, velocity).
#[test]
fn a_reading_is_two_block_reads() {
    let mut status = vec![10, 0b0001_0010];
    status.extend_from_slice(&0x0084u16.to_le_bytes());
    let mut motion = (-12_345i32).to_le_bytes().to_vec();
    motion.extend_from_slice(&7_000_000i32.to_le_bytes());
    let (mut t, mut bus) = tic(
        16,
        &[
            I2c::write_read(16, vec![0xA1, 0x00], status),
            I2c::write_read(16, vec![0xA1, 0x22], motion),
        ],
    );
    let r = t.read().unwrap();
    assert_eq!(r.misc_flags, 0b0001_0010);
    assert_eq!(r.error_status, 0x0084);
    assert_eq!(r.position, -12_345);
    assert_eq!(r.velocity, 7_000_000);
    bus.done();
}

/// A board at power-up and its first cycle, with cart B's rotation Tic not
/// answering: valves driven to clamp, every Tic's limits set, each read,
/// each told to stand still; the telemetry reports B's serial error.
#[test]
fn a_board_cycle_reads_commands_and_drives_the_valves() {
    let id = Identity::roboevi(ROBOEVI);
    let limits = |a: usize, addr: u8| {
        let u = id.units(a);
        vec![
            I2c::write(addr, w32(0xE6, u.max_speed() as i32)),
            I2c::write(addr, w32(0xEA, u.max_acceleration() as i32)),
            I2c::write(addr, w32(0xE9, u.max_acceleration() as i32)),
        ]
    };
    let reading = |addr: u8| {
        vec![
            I2c::write_read(addr, vec![0xA1, 0x00], vec![10, 0, 0x80, 0]),
            I2c::write_read(addr, vec![0xA1, 0x22], vec![0; 8]),
        ]
    };
    let still = |addr: u8| {
        vec![
            I2c::write(addr, w32(0xE3, 0)),
            I2c::write(addr, vec![RESET_TIMEOUT]),
        ]
    };
    let mut tics = Vec::new();
    let mut buses = Vec::new();
    for (c, cart) in ADDRESSES.iter().enumerate() {
        for (a, &addr) in cart.iter().enumerate() {
            let mut e = limits(a, addr);
            if (c, a) == (1, 1) {
                e.push(
                    I2c::write_read(addr, vec![0xA1, 0x00], vec![0; 4])
                        .with_error(embedded_hal::i2c::ErrorKind::Other),
                );
            } else {
                e.extend(reading(addr));
            }
            e.extend(still(addr));
            let (t, bus) = tic(addr, &e);
            tics.push(t);
            buses.push(bus);
        }
    }
    let mut tics = tics.into_iter();
    let mut next = || tics.next().unwrap();
    let tics = [[next(), next()], [next(), next()]];
    // Normally closed: high clamps, at power-up, then as the cycle says.
    let valve = || {
        PinMock::new(&[
            PinTransaction::set(PinState::High),
            PinTransaction::set(PinState::High),
        ])
    };
    let mut pins = [valve(), valve()];
    let mut board = Board::new(
        Firmware::boot(id, 1, 0),
        tics,
        pins.clone(),
        ValvePolarity::NormallyClosed,
    );
    let frame = board.cycle(0);
    let mut telemetry = None;
    Decoder::new().feed(&frame, |m| telemetry = Some(m));
    let Some(Message::Telemetry { carts, .. }) = telemetry else {
        panic!("{telemetry:?}")
    };
    assert_eq!(carts[0].driver_errors, 0x80);
    assert_eq!(carts[1].driver_errors, 0x80 | TIC_SERIAL_ERROR);
    drop(board);
    for mut bus in buses {
        bus.done();
    }
    for v in &mut pins {
        v.done();
    }
}

/// Four Tics on mock buses that answer `cycles` board cycles at rest, each
/// told to stand still: the board's I2C traffic when nothing moves.
fn quiet_tics(id: &Identity, cycles: usize) -> ([[Tic<MockTic>; 2]; 2], Vec<I2cMock>) {
    let mut tics = Vec::new();
    let mut buses = Vec::new();
    for cart in ADDRESSES.iter() {
        for (a, &addr) in cart.iter().enumerate() {
            let u = id.units(a);
            let mut e = vec![
                I2c::write(addr, w32(0xE6, u.max_speed() as i32)),
                I2c::write(addr, w32(0xEA, u.max_acceleration() as i32)),
                I2c::write(addr, w32(0xE9, u.max_acceleration() as i32)),
            ];
            for _ in 0..cycles {
                e.extend([
                    I2c::write_read(addr, vec![0xA1, 0x00], vec![0; 4]),
                    I2c::write_read(addr, vec![0xA1, 0x22], vec![0; 8]),
                    I2c::write(addr, w32(0xE3, 0)),
                    I2c::write(addr, vec![RESET_TIMEOUT]),
                ]);
            }
            let (t, bus) = tic(addr, &e);
            tics.push(t);
            buses.push(bus);
        }
    }
    let mut tics = tics.into_iter();
    let mut next = || tics.next().unwrap();
    ([[next(), next()], [next(), next()]], buses)
}

/// Every bus and pin had exactly the transactions it expected.
fn all_done(buses: Vec<I2cMock>, pins: &mut [PinMock; 2]) {
    for mut bus in buses {
        bus.done();
    }
    for v in pins {
        v.done();
    }
}

/// The pin levels a valve of `polarity` is set to, in order, for a run of
/// clamp (true) and release.
fn levels(polarity: ValvePolarity, clamps: &[bool]) -> PinMock {
    let level = |clamp: bool| {
        if clamp == polarity.clamps_high() {
            PinState::High
        } else {
            PinState::Low
        }
    };
    let t: Vec<_> = clamps
        .iter()
        .map(|&c| PinTransaction::set(level(c)))
        .collect();
    PinMock::new(&t)
}

/// Every valve transition on both polarities, boot included: the pin goes
/// straight to the level of its state (normally open: low clamps), never
/// through the other. Boot clamps both; B releases; B clamps again.
#[test]
fn the_valves_clamp_and_release_at_their_polaritys_levels() {
    let id = Identity::roboevi(ROBOEVI);
    for polarity in [ValvePolarity::NormallyOpen, ValvePolarity::NormallyClosed] {
        let (tics, buses) = quiet_tics(&id, 3);
        let mut pins = [
            levels(polarity, &[true, true, true, true]),
            levels(polarity, &[true, true, false, true]),
        ];
        let mut board = Board::new(Firmware::boot(id, 1, 0), tics, pins.clone(), polarity);
        board.cycle(0);
        let arm = Message::Arm {
            seq: 1,
            instrument_mm_s: 19.0,
            instrument_deg_s: 52.0,
        };
        board.machine.receive(&arm.encode(), 1_000, |_| {});
        let setpoint = |seq: u32, clamp_b: bool| {
            let cart = |clamp| WireCart {
                trans: WireAxis {
                    position_mode: false,
                    value: 0.0,
                },
                rot: WireAxis {
                    position_mode: false,
                    value: 0.0,
                },
                clamp,
            };
            Message::Setpoint {
                seq,
                ttl_ms: 10,
                enable: true,
                exchange: false,
                carts: [cart(true), cart(clamp_b)],
            }
            .encode()
        };
        board.machine.receive(&setpoint(1, false), 2_000, |_| {});
        board.cycle(5_000);
        board.machine.receive(&setpoint(2, true), 6_000, |_| {});
        board.cycle(10_000);
        assert_eq!(board.machine.refused().0, 0, "{polarity:?}");
        drop(board);
        all_done(buses, &mut pins);
    }
}

/// A restart of a board whose valves kept their state (cart B released):
/// `Board::new` drives each valve as the machine has it, B at its release
/// level, never through a clamp; the first cycle tells every Tic to rest.
#[test]
fn a_board_restarted_with_its_valves_kept_drives_them_as_they_were() {
    let id = Identity::roboevi(ROBOEVI);
    for polarity in [ValvePolarity::NormallyOpen, ValvePolarity::NormallyClosed] {
        let (tics, buses) = quiet_tics(&id, 1);
        let mut pins = [
            levels(polarity, &[true, true]),
            levels(polarity, &[false, false]),
        ];
        let machine = Firmware::boot_with_valves(id, 2, 0, [true, false]);
        let mut board = Board::new(machine, tics, pins.clone(), polarity);
        board.cycle(0);
        drop(board);
        all_done(buses, &mut pins);
    }
}

#[test]
fn a_polarity_the_board_does_not_know_is_named() {
    assert_eq!("normally-open".parse(), Ok(ValvePolarity::NormallyOpen));
    assert_eq!("normally-closed".parse(), Ok(ValvePolarity::NormallyClosed));
    let e = "high".parse::<ValvePolarity>().unwrap_err();
    assert!(e.contains("normally-open or normally-closed"), "{e}");
}

/// An air-pressure threshold the grippers cannot hold at (or that the
/// supply never reaches) is refused, naming it; a reading below it, or one
/// that is not a number, is the supply down.
#[test]
fn an_air_threshold_out_of_range_is_named_and_a_broken_reading_is_down() {
    for bad in [0.0, 0.1, 1.5, -1.0, f32::NAN] {
        let e = AirThreshold::new(bad).unwrap_err();
        assert!(e.starts_with("air threshold: "), "{bad}: {e}");
    }
    let t = AirThreshold::new(0.6).unwrap();
    assert!(t.up(1.0) && t.up(0.6));
    assert!(!t.up(0.59) && !t.up(0.0) && !t.up(f32::NAN));
}
