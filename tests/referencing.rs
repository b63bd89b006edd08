//! Referencing at start-up, end to end on the wire in lock step: the
//! firmware simulator boots its carts where they were left, not
//! referenced; the drive refuses every motion until the operator confirms
//! referencing, then references one cart at a time while the other holds
//! the instrument still, and drives afterwards.

use roboevi::config::Config;
use roboevi::drive::{Drive, DriveOutput, Intent};
use roboevi::link::firmware::FirmwareSim;
use roboevi::link::protocol::*;
use roboevi::link::serial::{arm_message, instrument_limits};
use roboevi::robot::{
    AxisCommand, AxisTelemetry, CartId, CartTelemetry, GripCommand, GripState, PerAxis, PerCart,
    Telemetry,
};

/// The host's side of one 5 ms cycle: telemetry in, the drive, the
/// setpoint (and a reference request) out.
struct Host {
    drive: Drive,
    seq: u32,
    since: [f64; 2],
    last_grip: [u8; 2],
    /// `reference` messages reach the firmware (false: every one is lost).
    references_arrive: bool,
}

impl Host {
    fn new(config: &Config) -> Self {
        Host {
            drive: Drive::new(config),
            seq: 0,
            since: [0.0; 2],
            last_grip: [2; 2],
            references_arrive: true,
        }
    }

    fn cycle(&mut self, fw: &mut FirmwareSim, t: f64, intent: &Intent) -> (Telemetry, DriveOutput) {
        let mut m = None;
        Decoder::new().feed(&fw.tick(t), |x| m = Some(x));
        let Some(Message::Telemetry {
            carts,
            firmware_time_ms,
            ..
        }) = m
        else {
            panic!("telemetry expected");
        };
        let now = f64::from(firmware_time_ms) / 1000.0;
        let tel = Telemetry {
            time_s: now,
            carts: PerCart([0, 1].map(|i| {
                let c = &carts[i];
                if c.grip != self.last_grip[i] {
                    self.since[i] = now;
                    self.last_grip[i] = c.grip;
                }
                CartTelemetry {
                    axes: PerAxis::new(
                        AxisTelemetry {
                            position: f64::from(c.trans_mm),
                            velocity: f64::from(c.trans_mm_s),
                        },
                        AxisTelemetry {
                            position: f64::from(c.rot_deg),
                            velocity: f64::from(c.rot_deg_s),
                        },
                    ),
                    grip: roboevi::link::serial::grip(c.grip),
                    grip_since_s: self.since[i],
                    reference: roboevi::link::serial::reference_state(c.reference),
                }
            })),
        };
        let o = self.drive.step(intent, &tel);
        if self.seq == 0 {
            fw.receive(
                &arm_message(1, instrument_limits(&Config::default())).frame(),
                t,
            );
        }
        self.seq += 1;
        let sp = Message::Setpoint {
            seq: self.seq,
            ttl_ms: 10,
            enable: true,
            // As the control loop tells the link: the operator's
            // confirmation that no gripper holds the instrument.
            exchange: self.drive.instrument_free(),
            carts: roboevi::link::serial::wire_carts(&o.setpoint),
        };
        fw.receive(&sp.frame(), t);
        if let Some(c) = o.reference_request.filter(|_| self.references_arrive) {
            fw.receive(
                &Message::Reference {
                    cart: c.index() as u8,
                }
                .frame(),
                t,
            );
        }
        (tel, o)
    }
}

#[test]
fn nothing_moves_before_referencing_and_the_instrument_stays_still_during_it() {
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 5);
    fw.boot_unreferenced(&config, 0xC0FFEE);
    let mut host = Host::new(&config);
    let jog = Intent::velocity(10.0, 20.0);
    let mut t = 0.0;
    // The operator jogs without referencing: nothing moves.
    let start = fw.sim().telemetry();
    for _ in 0..200 {
        let (_, o) = host.cycle(&mut fw, t, &jog);
        assert!(o.unreferenced && o.reference.is_none());
        // The drive asks for no motion, and the firmware would refuse it.
        for c in CartId::ALL {
            assert_eq!(
                o.setpoint.carts[c].axes,
                PerAxis::new(AxisCommand::Velocity(0.0), AxisCommand::Velocity(0.0))
            );
        }
        t += 0.005;
    }
    let still = fw.sim().telemetry();
    for c in CartId::ALL {
        assert_eq!(still.carts[c].axes, start.carts[c].axes, "cart {c} moved");
    }
    // Confirmed: each cart in turn, the other holding.
    let confirmed = Intent {
        reference: true,
        ..Intent::velocity(0.0, 0.0)
    };
    let instrument = fw.sim().instrument();
    let mut phases = Vec::new();
    let mut done = false;
    while t < 30.0 {
        let (tel, o) = host.cycle(&mut fw, t, &confirmed);
        if let Some(p) = o.reference
            && phases.last() != Some(&p)
        {
            phases.push(p);
        }
        t += 0.005;
        if !o.unreferenced && o.reference.is_none() {
            done = CartId::ALL
                .iter()
                .all(|&c| tel.carts[c].grip == GripState::Clamped);
            break;
        }
    }
    assert!(done, "not referenced within 30 s: {phases:?}");
    let sim = fw.sim();
    assert!(sim.faults().is_empty(), "{:?}", sim.faults());
    assert!(sim.min_clamped() >= 1, "the instrument was let go");
    for a in [0, 1] {
        let (before, after) = match a {
            0 => (instrument.trans, sim.instrument().trans),
            _ => (instrument.rot, sim.instrument().rot),
        };
        assert!(
            (before.position - after.position).abs() < 1e-9,
            "the instrument moved during referencing: {before:?} -> {after:?}"
        );
    }
    // Both carts at home, their drivers counting from there: to within
    // half a microstep (a Tic counts whole ones, so the switch's place is
    // given to it rounded).
    let config = Config::default();
    let half_step = PerAxis::new(
        0.5 / config.translation.microsteps_per_mm,
        0.5 / config.rotation.microsteps_per_deg,
    );
    for c in CartId::ALL {
        assert_eq!(fw.reference(c), reference::REFERENCED);
        let s = sim.telemetry().carts[c].axes;
        assert!(
            s.trans.position.abs() <= half_step.trans + 1e-9
                && s.rot.position.abs() <= half_step.rot + 1e-9,
            "{s:?}"
        );
    }
    use roboevi::drive::ReferencePhase::*;
    assert_eq!(
        phases,
        [
            Releases(CartId::A),
            Requested(CartId::A),
            Homing(CartId::A),
            Clamps(CartId::A),
            Releases(CartId::B),
            Requested(CartId::B),
            Homing(CartId::B),
            Clamps(CartId::B),
            Done
        ]
    );
    // Then it drives.
    for _ in 0..400 {
        host.cycle(&mut fw, t, &jog);
        t += 0.005;
    }
    assert!(fw.sim().instrument().trans.position > 10.0 * 1.5);
    assert!(fw.sim().faults().is_empty(), "{:?}", fw.sim().faults());
}

/// The firmware refuses to reference a cart whose gripper holds, and a
/// stop ends a referencing unfinished.
#[test]
fn the_firmware_references_only_a_released_cart_and_a_stop_ends_it() {
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 5);
    fw.boot_unreferenced(&config, 7);
    let mut host = Host::new(&config);
    let hold = Intent::velocity(0.0, 0.0);
    let mut t = 0.0;
    for _ in 0..20 {
        host.cycle(&mut fw, t, &hold);
        t += 0.005;
    }
    // Both clamped (as booted): asked directly, the firmware does not start.
    fw.receive(&Message::Reference { cart: 0 }.frame(), t);
    fw.receive(&Message::Reference { cart: 9 }.frame(), t);
    host.cycle(&mut fw, t, &hold);
    assert_eq!(fw.reference(CartId::A), reference::UNREFERENCED);
    // Confirmed: it starts; a halt ends it, the cart not referenced.
    let confirmed = Intent {
        reference: true,
        ..hold
    };
    while fw.reference(CartId::A) != reference::REFERENCING {
        host.cycle(&mut fw, t, &confirmed);
        t += 0.005;
        assert!(t < 5.0, "referencing did not start");
    }
    let setpoint = Message::Setpoint {
        seq: 100_000,
        ttl_ms: 10,
        enable: false,
        exchange: false,
        carts: [WireCart {
            trans: WireAxis {
                position_mode: false,
                value: 0.0,
            },
            rot: WireAxis {
                position_mode: false,
                value: 0.0,
            },
            clamp: false,
        }; 2],
    };
    fw.receive(&setpoint.frame(), t);
    fw.tick(t + 0.005);
    assert_eq!(fw.reference(CartId::A), reference::UNREFERENCED);
}

/// The firmware itself refuses motion of a cart that is not referenced,
/// whatever the host sends; its gripper still obeys.
#[test]
fn the_firmware_moves_no_unreferenced_cart() {
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 5);
    fw.boot_unreferenced(&config, 11);
    fw.receive(
        &arm_message(1, instrument_limits(&Config::default())).frame(),
        0.0,
    );
    let before = fw.sim().telemetry();
    let cart = |clamp| WireCart {
        trans: WireAxis {
            position_mode: false,
            value: 10.0,
        },
        rot: WireAxis {
            position_mode: true,
            value: 20.0,
        },
        clamp,
    };
    for i in 0..100u32 {
        let t = f64::from(i) * 0.005;
        let sp = Message::Setpoint {
            seq: i + 1,
            ttl_ms: 10,
            enable: true,
            exchange: false,
            carts: [cart(true), cart(false)],
        };
        fw.receive(&sp.frame(), t);
        fw.tick(t + 0.0049);
    }
    let after = fw.sim().telemetry();
    for c in CartId::ALL {
        assert_eq!(after.carts[c].axes, before.carts[c].axes, "cart {c} moved");
    }
    assert_eq!(after.carts[CartId::B].grip, GripState::Released);
    assert_eq!(fw.reference(CartId::A), reference::UNREFERENCED);
}

/// With no instrument held (both grippers open), both carts reference in
/// turn and no gripper is ever told to clamp.
#[test]
fn with_no_instrument_both_carts_reference_with_their_grippers_open() {
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 5);
    fw.boot_unreferenced(&config, 3);
    fw.boot_with_grippers_open();
    let mut host = Host::new(&config);
    let confirmed = Intent {
        reference: true,
        ..Intent::velocity(0.0, 0.0)
    };
    let mut t = 0.0;
    let mut phases = Vec::new();
    loop {
        let (_, o) = host.cycle(&mut fw, t, &confirmed);
        if !o.unreferenced && o.reference.is_none() {
            break;
        }
        for c in CartId::ALL {
            assert_eq!(
                o.setpoint.carts[c].grip,
                GripCommand::Release,
                "{:?}",
                o.reference
            );
        }
        if let Some(p) = o.reference
            && phases.last() != Some(&p)
        {
            phases.push(p);
        }
        t += 0.005;
        assert!(t < 30.0, "not referenced within 30 s: {phases:?}");
    }
    use roboevi::drive::ReferencePhase::*;
    assert_eq!(
        phases,
        [
            Requested(CartId::A),
            Homing(CartId::A),
            Requested(CartId::B),
            Homing(CartId::B),
            Done
        ]
    );
    assert!(fw.sim().faults().is_empty(), "{:?}", fw.sim().faults());
}

/// A firmware that never starts referencing (every `reference` lost, or a
/// firmware that ignores it): the host asks every 0.2 s for 2 s, then stops
/// asking and says so; nothing moves meanwhile.
#[test]
fn the_host_gives_up_on_a_firmware_that_never_starts_referencing() {
    use roboevi::drive::REFERENCE_START_TIMEOUT_S as START_TIMEOUT_S;
    use roboevi::drive::ReferencePhase;
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 5);
    fw.boot_unreferenced(&config, 9);
    let mut host = Host::new(&config);
    host.references_arrive = false;
    let confirmed = Intent {
        reference: true,
        ..Intent::velocity(0.0, 0.0)
    };
    let mut asked = Vec::new();
    let mut t = 0.0;
    let mut last = None;
    while t < 4.0 {
        let (_, o) = host.cycle(&mut fw, t, &confirmed);
        if o.reference_request.is_some() {
            asked.push(t);
        }
        last = o.reference;
        t += 0.005;
    }
    assert!(
        matches!(last, Some(ReferencePhase::Unanswered(_))),
        "{last:?}"
    );
    let first = asked[0];
    assert!(
        asked.iter().all(|&a| a - first <= START_TIMEOUT_S),
        "asked at {asked:?}"
    );
    assert!(asked.len() >= 9, "asked {} times", asked.len());
    assert!(
        last.unwrap()
            .describe()
            .contains("did not start referencing within 2 s"),
        "{}",
        last.unwrap().describe()
    );
    for c in CartId::ALL {
        let v = fw.sim().telemetry().carts[c].axes.trans.velocity;
        assert_eq!(v, 0.0, "cart {c} moves");
    }
}
