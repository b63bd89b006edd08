//! The console over the serial protocol to the firmware core in this
//! process, in simulated time (`experiment::Robot::Firmware`): the same
//! frames, checks and firmware code as over a port, deterministic.

use roboevi::config::{Config, StrategyName};
use roboevi::experiment::tracking::{self, Move, TrackingSpec};
use roboevi::experiment::{Robot, transients};
use roboevi::link::Link;
use roboevi::link::firmware::FirmwareSim;
use roboevi::link::serial::{InProcess, SerialLink};

fn translation(v: f64, distance: f64) -> TrackingSpec {
    TrackingSpec {
        trans: Some(Move {
            velocity: v,
            distance,
        }),
        rot: None,
    }
}

#[test]
fn steady_jogging_at_the_limit_never_slows_a_handover_at_any_firmware_cycle() {
    // The release is seen done a link delay after it is: a leader that
    // began to release where the in-process simulator lets it would reach
    // its end first, and the instrument would be slowed at every handover
    // (26 control periods in 100 mm at a 5 or 10 ms cycle).
    let config = Config::default();
    for cycle_ms in [1, 2, 5, 10] {
        for v in [10.0, -19.0, 19.0] {
            let spec = translation(v, 100.0);
            let mut config = config.clone();
            if v < 0.0 {
                // A retraction needs room behind the loading point.
                config.instruments[0].length_mm = None;
            }
            let r = tracking::run_on(
                &config,
                StrategyName::Adaptive,
                Robot::Firmware { cycle_ms },
                &spec,
                |_| {},
            )
            .unwrap();
            let at = format!("{v} mm/s, firmware cycle {cycle_ms} ms");
            assert_eq!(r.shortfall_steps, 0, "{at}: {r:?}");
            assert_eq!(r.fault_events, 0, "{at}: {:?}", r.faults);
            assert!(r.min_clamped_grippers >= 1, "{at}");
            // Handovers happened: a lead spans less than the 17.5 mm
            // stroke, so at least 6 in 100 mm.
            assert!(r.handovers >= 6, "{at}: {} handovers", r.handovers);
            // Within the last control periods the firmware's cycle skips.
            assert!(
                (r.travel_mm.abs() - 100.0).abs() < 0.15,
                "{at}: {}",
                r.travel_mm
            );
            // The error is the link's delay, at most a cycle and the wire.
            let delay_mm = v.abs() * (f64::from(cycle_ms) / 1000.0 + 0.002);
            assert!(r.mae_mm < delay_mm, "{at}: MAE {} mm", r.mae_mm);
        }
    }
}

#[test]
fn the_papers_algorithm_over_the_firmware_keeps_up_below_its_bound() {
    // Its leader, too, must leave room for the clamp and the release being
    // seen a link delay late: without that it was slowed even at 5 mm/s.
    let config = Config::default();
    for v in [5.0, 10.0, 15.0] {
        let r = tracking::run_on(
            &config,
            StrategyName::Paper,
            Robot::Firmware { cycle_ms: 5 },
            &translation(v, 60.0),
            |_| {},
        )
        .unwrap();
        assert_eq!(r.shortfall_steps, 0, "{v} mm/s: {r:?}");
        assert_eq!(r.fault_events, 0, "{v} mm/s: {:?}", r.faults);
        assert!(
            (r.travel_mm - 60.0).abs() < 0.05,
            "{v} mm/s: {}",
            r.travel_mm
        );
    }
}

/// One case of `bench transients` for `adaptive` over the firmware core,
/// its cycle `cycle_ms`, with every control step's lag passed to `trace`.
fn firmware_case(
    name: &str,
    cycle_ms: u16,
    phase: f64,
    trace: impl FnMut(&roboevi::control::ControlReport, roboevi::robot::PerAxis<f64>),
) -> transients::Case {
    let change = transients::changes()
        .into_iter()
        .find(|c| c.name == name)
        .unwrap();
    transients::run_case_on(
        &Config::default(),
        StrategyName::Adaptive,
        Robot::Firmware { cycle_ms },
        &change,
        phase,
        trace,
    )
    .unwrap()
}

/// Within the goal of `bench transients`: stall and shortfall, no fault.
fn within_goal(c: &transients::Case) -> bool {
    c.stall_ms <= 60.0 && c.shortfall_mm <= 0.2 && c.faults == 0
}

#[test]
fn a_reversal_over_the_firmware_costs_what_it_costs_on_the_simulator() {
    for cycle_ms in [2, 5] {
        for phase in [0.0, 0.3, 0.7] {
            let c = firmware_case("reverse translation at 50%", cycle_ms, phase, |_, _| {});
            assert!(within_goal(&c), "cycle {cycle_ms} ms, phase {phase}: {c:?}");
        }
    }
}

/// Over a link the reference starts at the control step after the
/// instrument began to answer a change, up to a period late: reversing
/// rotation at 39 deg/s the instrument is then up to 0.4 deg ahead of it.
/// Ahead is no shortfall and no stall (it counted as one before).
#[test]
fn an_instrument_ahead_of_the_reference_is_not_a_shortfall() {
    for phase in [0.3, 0.5, 0.7] {
        let mut ahead = 0.0f64;
        let c = firmware_case("reverse rotation at 75%", 5, phase, |_, lag| {
            ahead = ahead.max(-lag.rot)
        });
        // The case this guards: the instrument is well ahead...
        assert!(ahead > 0.3, "phase {phase}: ahead {ahead} deg");
        // ...and that is not counted against it.
        assert_eq!(c.stall_ms, 0.0, "phase {phase}: {c:?}");
        assert!(c.shortfall_deg < 0.05, "phase {phase}: {c:?}");
    }
}

/// At rest the follower goes home and clamps as well, so a start finds
/// clamped the cart with the stroke for it. Over a 5 ms firmware a start
/// at the limit after retracting, where the retraction left the leader at
/// rest near its front end for insertion, slowed the instrument by up to
/// 1.8 mm at these phases when the follower waited released instead (its
/// release and launch seen a link delay late).
#[test]
fn a_start_towards_the_leaders_near_end_finds_the_other_cart_clamped() {
    for phase in [0.1, 0.12, 0.14, 0.16, 0.9, 0.92, 0.94, 0.96] {
        let c = firmware_case("start after retracting at 100%", 5, phase, |_, _| {});
        assert!(within_goal(&c), "phase {phase}: {c:?}");
    }
}

#[test]
fn the_in_process_link_shakes_hands_and_refuses_as_over_a_port() {
    let config = Config::default();
    let make = |edit: &dyn Fn(&mut FirmwareSim)| {
        let mut fw = FirmwareSim::new(&config, 7);
        fw.cycle_ms = 5;
        edit(&mut fw);
        SerialLink::in_process(InProcess::new(fw, 0.0005, 0.001), &config)
    };
    let link = make(&|_| {}).unwrap();
    assert!(link.firmware.contains("cycle 5 ms"), "{}", link.firmware);
    assert_eq!(link.latency_s(), roboevi::link::serial::link_latency_s(5));
    let e = make(&|fw| fw.fingerprint ^= 1).err().unwrap();
    assert!(e.contains("message definitions differ"), "{e}");
    let e = make(&|fw| fw.cycle_ms = 20).err().unwrap();
    assert!(e.contains("the firmware's cycle is 20 ms"), "{e}");
    let mut other = config.clone();
    other.translation.stroke_mm = 20.0;
    let mut fw = FirmwareSim::new(&other, 7);
    fw.cycle_ms = 5;
    let e = SerialLink::in_process(InProcess::new(fw, 0.0005, 0.0), &config)
        .err()
        .unwrap();
    assert!(
        e.contains("the robot differs from the configuration"),
        "{e}"
    );
}

/// A link to the firmware core at 5 ms, both carts referenced and clamped,
/// and a step of the console's control period: write `setpoint`, read.
fn armed_link(edit: impl FnOnce(&mut FirmwareSim)) -> SerialLink {
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 11);
    fw.cycle_ms = 5;
    edit(&mut fw);
    SerialLink::in_process(InProcess::new(fw, 0.0005, 0.001), &config).unwrap()
}

fn cart(v_mm_s: f64, grip: roboevi::robot::GripCommand) -> roboevi::robot::CartSetpoint {
    use roboevi::robot::{AxisCommand, CartSetpoint, PerAxis};
    CartSetpoint {
        axes: PerAxis::new(AxisCommand::Velocity(v_mm_s), AxisCommand::Velocity(0.0)),
        grip,
    }
}

/// Runs the link at 5 ms periods from `t` for `seconds` on `setpoint`;
/// returns the first link error and when it came.
fn run_until_error(
    link: &mut SerialLink,
    t: &mut f64,
    seconds: f64,
    setpoint: roboevi::robot::Setpoint,
) -> Option<(f64, roboevi::link::LinkError)> {
    let end = *t + seconds;
    while *t < end {
        let read = link.read(*t);
        link.write(&setpoint, *t).unwrap();
        *t += 0.005;
        if let Err(e) = read {
            return Some((*t, e));
        }
    }
    None
}

/// A driver that resets in mid-jog (its count from 0, uncertain): the
/// firmware takes the cart for not referenced and stops it, both clamped
/// carts with it; the console holds and says why, once.
#[test]
fn a_driver_reset_in_mid_jog_stops_the_carts_and_holds_naming_it() {
    use roboevi::robot::{Axis, CartId, GripCommand::Clamp, PerCart, Setpoint};
    let mut link = armed_link(|_| {});
    let jog = Setpoint {
        carts: PerCart([cart(5.0, Clamp), cart(5.0, Clamp)]),
    };
    let mut t = 0.0;
    assert!(run_until_error(&mut link, &mut t, 0.5, jog).is_none());
    let fw = link.in_process_firmware().unwrap();
    assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.velocity > 4.9);
    link.in_process_firmware_mut()
        .unwrap()
        .reset_driver(CartId::A, Axis::Translation);
    let (at, e) = run_until_error(&mut link, &mut t, 0.2, jog).expect("a hold");
    assert!(
        e.to_string().contains("cart A lost its reference"),
        "{e} at {at}"
    );
    // What reached the robot: the firmware holds both carts still.
    run_until_error(&mut link, &mut t, 0.1, jog);
    let fw = link.in_process_firmware().unwrap();
    assert_eq!(
        fw.reference(CartId::A),
        roboevi::protocol::reference::UNREFERENCED
    );
    for c in CartId::ALL {
        let v = fw.sim().telemetry().carts[c].axes.trans.velocity;
        assert!(v.abs() < 1e-9, "cart {c} at {v} mm/s");
    }
    assert!(fw.sim().faults().is_empty(), "{:?}", fw.sim().faults());
}

/// A limit switch that never closes: the firmware's homing stops at its
/// time limit, the cart halted where its end stopped it; the console holds
/// naming the failed referencing.
#[test]
fn a_referencing_whose_switch_never_closes_stops_at_its_limit_and_holds() {
    use roboevi::robot::{CartId, GripCommand::*, PerCart, Setpoint};
    let mut link = armed_link(|fw| fw.break_switches(CartId::B));
    let b_released = Setpoint {
        carts: PerCart([cart(0.0, Clamp), cart(0.0, Release)]),
    };
    let mut t = 0.0;
    assert!(run_until_error(&mut link, &mut t, 0.1, b_released).is_none());
    link.reference(CartId::B);
    let started = t;
    let (at, e) = run_until_error(&mut link, &mut t, 20.0, b_released).expect("a hold");
    assert!(e.to_string().contains("cart B's referencing failed"), "{e}");
    let limit = f64::from(roboevi_firmware::machine::HOMING_TIME_LIMIT_MS[0]) / 1000.0;
    assert!(at - started <= limit + 0.05, "after {} s", at - started);
    let fw = link.in_process_firmware().unwrap();
    assert_eq!(
        fw.reference(CartId::B),
        roboevi::protocol::reference::FAILED
    );
    let b = fw.sim().telemetry().carts[CartId::B];
    assert!(b.axes.trans.velocity.abs() < 1e-9 && b.axes.rot.velocity.abs() < 1e-9);
}

/// The grippers' air supply lost in mid-jog: the firmware brakes every
/// axis and latches "air lost", the console holds naming it, and the
/// simulated membranes let the instrument go (a fault the simulator
/// counts); a re-arm while the air is still down holds again; with the air
/// back a re-arm drives again.
#[test]
fn a_lost_air_supply_stops_the_carts_and_holds_until_it_is_back() {
    use roboevi::protocol::state;
    use roboevi::robot::{CartId, GripCommand::Clamp, PerCart, Setpoint};
    let mut link = armed_link(|_| {});
    assert!(!link.name().contains("not monitored"), "{}", link.name());
    let jog = Setpoint {
        carts: PerCart([cart(5.0, Clamp), cart(5.0, Clamp)]),
    };
    let mut t = 0.0;
    assert!(run_until_error(&mut link, &mut t, 0.3, jog).is_none());
    link.in_process_firmware_mut()
        .unwrap()
        .set_air_supply(false);
    let (_, e) = run_until_error(&mut link, &mut t, 0.1, jog).expect("a hold");
    assert_eq!(
        e.to_string(),
        "air supply lost: no gripper can hold the instrument"
    );
    run_until_error(&mut link, &mut t, 0.2, jog);
    let fw = link.in_process_firmware().unwrap();
    assert_eq!(fw.state(), state::AIR_LOST);
    for c in CartId::ALL {
        let v = fw.sim().telemetry().carts[c].axes.trans.velocity;
        assert!(v.abs() < 1e-9, "cart {c} at {v} mm/s");
    }
    assert!(
        fw.sim()
            .faults()
            .iter()
            .any(|f| format!("{f:?}").contains("InstrumentUnheld")),
        "{:?}",
        fw.sim().faults()
    );
    link.arm();
    let (_, e) = run_until_error(&mut link, &mut t, 0.3, jog).expect("held again");
    assert!(e.to_string().starts_with("air supply lost"), "{e}");
    link.in_process_firmware_mut().unwrap().set_air_supply(true);
    link.arm();
    // Once the membranes hold again, the jog goes on.
    run_until_error(&mut link, &mut t, 0.2, jog);
    assert!(run_until_error(&mut link, &mut t, 0.3, jog).is_none());
    let fw = link.in_process_firmware().unwrap();
    assert_eq!(fw.state(), state::ARMED);
    assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.velocity > 4.9);
}

/// A robot whose handshake says it has no sensor on its air supply: the
/// console names the link with it.
#[test]
fn a_robot_without_an_air_sensor_says_so_where_its_link_is_named() {
    let link = armed_link(|fw| fw.air_sensor = false);
    assert!(
        link.name().ends_with("(air supply not monitored)"),
        "{}",
        link.name()
    );
    assert!(
        link.firmware.contains("air supply not monitored"),
        "{}",
        link.firmware
    );
}

/// Jogs at (`v_mm_s`, `w_deg_s`) for `duration_s` over the firmware core
/// behind `wire` (its cycle `cycle_ms`): (translation travelled, the
/// simulated robot's faults, every link error the console saw).
fn jog_over(
    wire: impl FnOnce(FirmwareSim) -> InProcess,
    cycle_ms: u16,
    v_mm_s: f64,
    w_deg_s: f64,
    duration_s: f64,
) -> (f64, Vec<String>, Vec<String>) {
    use roboevi::control::{AxisJog, OperatorCommand};
    let config = Config::default();
    let mut fw = FirmwareSim::new(&config, 1);
    fw.cycle_ms = cycle_ms;
    let link = SerialLink::in_process(wire(fw), &config).unwrap();
    let mut control = roboevi::control::ControlLoop::new(&config, Box::new(link));
    let period = config.control_period_s();
    let (start, end) = (0.5, 0.5 + duration_s);
    let mut errors = Vec::new();
    let mut first = None;
    let mut last = 0.0;
    let mut t = 0.0;
    let jog = |velocity| AxisJog {
        velocity,
        since_s: start,
        until_s: end,
        exact: false,
    };
    while t < end + 1.0 {
        let mut command = OperatorCommand::halt(t);
        command.halt = false;
        command.inserted = (1, 1.0);
        if t >= start {
            command.jog.trans = jog(v_mm_s);
            command.jog.rot = jog(w_deg_s);
        }
        let r = control.tick(t, &command);
        if let Some(e) = &r.link_error {
            errors.push(format!("{t:.3} s: {e}"));
        }
        if t >= start {
            first.get_or_insert(r.instrument.trans);
            last = r.instrument.trans;
        }
        t += period;
    }
    let faults = control
        .link()
        .simulator()
        .map(|s| {
            s.faults()
                .iter()
                .map(|f| format!("{:?} {:.2}", f.kind, f.magnitude))
                .collect()
        })
        .unwrap_or_default();
    (last - first.unwrap_or(0.0), faults, errors)
}

fn jog_over_a_slow_link(
    cycle_ms: u16,
    wire_ms: f64,
    v: f64,
    distance: f64,
) -> (f64, Vec<String>, Vec<String>) {
    jog_over(
        |fw| InProcess::new(fw, wire_ms / 1000.0, 0.0),
        cycle_ms,
        v,
        0.0,
        distance / v,
    )
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 48, ..Default::default() })]

    /// Any link delay up to 35 ms each way, with up to 5 ms of jitter
    /// both ways, changing once during the run, at any firmware cycle,
    /// at every speed preset on both axes at once: no fault and no
    /// refusal; the drive plans with what it measures.
    #[test]
    fn no_link_delay_up_to_35_ms_each_way_makes_a_fault_or_a_refusal(
        cycle_ms in proptest::sample::select(vec![1u16, 2, 5, 10]),
        wire_ms in 0.0..35.0f64,
        then_ms in 0.0..35.0f64,
        change_s in 0.5..3.0f64,
        jitter_ms in 0.0..5.0f64,
        preset in proptest::sample::select(vec![0.25, 0.5, 0.75, 1.0]),
        rotate in proptest::bool::ANY,
        seed in 0u64..1000,
    ) {
        let (v, w) = (19.0 * preset, if rotate { 52.0 * preset } else { 0.0 });
        let (travel, faults, errors) = jog_over(
            |fw| {
                InProcess::new(fw, wire_ms / 1000.0, 0.0)
                    .with_jitter(jitter_ms / 1000.0, seed)
                    .with_wire_changes(&[(change_s, then_ms / 1000.0)])
            },
            cycle_ms,
            v,
            w,
            3.0,
        );
        proptest::prop_assert!(faults.is_empty(), "faults {faults:?}");
        proptest::prop_assert!(errors.is_empty(), "link errors {errors:?}");
        // It drives: slower at worst, never to a stop.
        proptest::prop_assert!(travel > 0.5 * v * 3.0, "travel {travel:.2} mm at {v} mm/s for 3 s");
    }
}

/// A link too slow to drive at all (its round trips above 100 ms) holds
/// with the reason before anything faults.
#[test]
fn a_link_too_slow_to_drive_holds_naming_its_round_trip() {
    let (_, faults, errors) = jog_over(|fw| InProcess::new(fw, 0.06, 0.0), 5, 19.0, 0.0, 2.0);
    assert!(faults.is_empty(), "{faults:?}");
    assert!(
        errors
            .iter()
            .any(|e| e.contains("round trip") || e.contains("late")),
        "{errors:?}"
    );
}

/// The drive plans with the link delay it measures: over the firmware
/// core with a wire of 0.5 to 25 ms each way, at a 5 and a 10 ms cycle, at
/// the instrument's limit and below, no fault and no refusal ever (a drive
/// planning for a fixed 10 ms drove carts into the hard ends at 3-7 mm/s
/// and clamped at a 4-7 mm/s mismatch); a slower link costs speed instead.
#[test]
fn a_link_slower_than_planned_costs_speed_never_a_fault() {
    let mut report = Vec::new();
    let mut wrong = false;
    for cycle_ms in [5u16, 10] {
        for wire_ms in [0.5, 6.0, 10.0, 20.0, 25.0] {
            for v in [10.0, 19.0] {
                let (travel, faults, errors) = jog_over_a_slow_link(cycle_ms, wire_ms, v, 60.0);
                wrong |= !faults.is_empty() || !errors.is_empty() || travel < 30.0;
                report.push(format!(
                    "cycle {cycle_ms} ms, wire {wire_ms} ms each way, {v} mm/s: travel {travel:.2} mm, faults {faults:?}, link errors {errors:?}"
                ));
            }
        }
    }
    assert!(!wrong, "{}", report.join("\n"));
    println!("{}", report.join("\n"));
}
