use super::*;
use crate::robot::AxisCommand;

fn sim() -> SimRobot {
    SimRobot::from_config(&Config::default())
}

fn setpoint(a: CartSetpoint, b: CartSetpoint) -> Setpoint {
    Setpoint {
        carts: PerCart([a, b]),
    }
}

fn vel(trans: f64, rot: f64, grip: GripCommand) -> CartSetpoint {
    CartSetpoint {
        axes: PerAxis::new(AxisCommand::Velocity(trans), AxisCommand::Velocity(rot)),
        grip,
    }
}

#[test]
fn gripper_takes_the_clamp_time_to_release_and_clamp() {
    let mut s = sim();
    let hold = vel(0.0, 0.0, GripCommand::Clamp);
    let release = vel(0.0, 0.0, GripCommand::Release);
    s.step(&setpoint(hold, release), 0.049);
    assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Releasing);
    s.step(&setpoint(hold, release), 0.001);
    let t = s.telemetry();
    assert_eq!(t.carts[CartId::B].grip, GripState::Released);
    assert!((t.carts[CartId::B].grip_since_s - 0.050).abs() < 1e-9);
    s.step(&setpoint(hold, hold), 0.030);
    assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Clamping);
    s.step(&setpoint(hold, hold), 0.020);
    assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Clamped);
    assert!(s.faults().is_empty(), "{:?}", s.faults());
    assert_eq!(s.min_clamped(), 1);
}

/// Each cart's gripper keeps its own times.
#[test]
fn each_cart_has_its_own_gripper_times() {
    let c = Config::from_toml(
        "[gripper.a]\nrelease_time_ms = 80.0\n[gripper.b]\nrelease_time_ms = 30.0\n",
        "t",
    )
    .unwrap();
    let mut s = SimRobot::from_config(&c);
    let release = vel(0.0, 0.0, GripCommand::Release);
    // Both released: allowed here, no instrument is loaded for this.
    s.set_exchange(true);
    s.step(&setpoint(release, release), 0.030);
    let t = s.telemetry();
    assert_eq!(t.carts[CartId::A].grip, GripState::Releasing);
    assert_eq!(t.carts[CartId::B].grip, GripState::Released);
    s.step(&setpoint(release, release), 0.049);
    assert_eq!(s.telemetry().carts[CartId::A].grip, GripState::Releasing);
    s.step(&setpoint(release, release), 0.001);
    assert_eq!(s.telemetry().carts[CartId::A].grip, GripState::Released);
}

#[test]
fn reversing_a_clamp_midway_releases_from_where_it_was() {
    let mut s = sim();
    let hold = vel(0.0, 0.0, GripCommand::Clamp);
    let release = vel(0.0, 0.0, GripCommand::Release);
    s.step(&setpoint(hold, release), 0.050);
    s.step(&setpoint(hold, hold), 0.020); // 40 % engaged
    s.step(&setpoint(hold, release), 0.019);
    assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Releasing);
    s.step(&setpoint(hold, release), 0.001);
    assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Released);
}

#[test]
fn axis_reaches_velocity_at_the_acceleration_limit_exactly() {
    let mut s = sim();
    let go = vel(10.0, 0.0, GripCommand::Clamp);
    s.step(&setpoint(go, go), 0.020);
    let t = s.telemetry();
    assert!((t.carts[CartId::A].axes.trans.velocity - 10.0).abs() < 1e-12);
    // 10 ms of acceleration (0.05 mm) then 10 ms at 10 mm/s.
    assert!((t.carts[CartId::A].axes.trans.position - 0.15).abs() < 1e-9);
    // Two clamped carts moving alike carry the instrument, no fault.
    assert!((s.instrument().trans.position - 0.15).abs() < 1e-9);
    assert!(s.faults().is_empty());
}

#[test]
fn two_clamped_carts_moving_apart_is_a_fault() {
    let mut s = sim();
    s.step(
        &setpoint(
            vel(5.0, 0.0, GripCommand::Clamp),
            vel(0.0, 0.0, GripCommand::Clamp),
        ),
        0.1,
    );
    let f = s.faults();
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!(f[0].kind, FaultKind::ClampedCartsDiffer);
    assert!((f[0].magnitude - 5.0).abs() < 1e-6);
}

#[test]
fn releasing_while_moving_against_the_instrument_is_a_fault() {
    let mut s = sim();
    s.step(
        &setpoint(
            vel(5.0, 0.0, GripCommand::Clamp),
            vel(-5.0, 0.0, GripCommand::Release),
        ),
        0.1,
    );
    let kinds: Vec<_> = s.faults().iter().map(|f| (f.kind, f.cart)).collect();
    assert!(
        kinds.contains(&(FaultKind::ReleaseMismatch, Some(CartId::B))),
        "{kinds:?}"
    );
}

/// A released gripper that clamps while its cart moves at another
/// speed than the instrument; and the same clamp at matched speed, which
/// is none.
#[test]
fn clamping_onto_an_instrument_at_another_speed_is_a_fault() {
    for (b_speed, fault) in [(-5.0, true), (5.0, false)] {
        let mut s = sim();
        let lead = vel(5.0, 0.0, GripCommand::Clamp);
        s.step(&setpoint(lead, vel(5.0, 0.0, GripCommand::Release)), 0.1);
        assert!(s.faults().is_empty(), "{:?}", s.faults());
        s.step(
            &setpoint(lead, vel(b_speed, 0.0, GripCommand::Release)),
            0.1,
        );
        s.step(&setpoint(lead, vel(b_speed, 0.0, GripCommand::Clamp)), 0.02);
        let kinds: Vec<_> = s.faults().iter().map(|f| (f.kind, f.cart)).collect();
        assert_eq!(
            kinds.contains(&(FaultKind::ClampMismatch, Some(CartId::B))),
            fault,
            "cart B at {b_speed} mm/s: {kinds:?}"
        );
        if fault {
            let f = s.faults()[0];
            assert!((f.magnitude - 10.0).abs() < 1e-6, "{f:?}");
        }
    }
}

#[test]
fn an_unheld_instrument_is_a_fault_except_in_an_exchange() {
    let mut s = sim();
    let release = vel(0.0, 0.0, GripCommand::Release);
    s.step(&setpoint(release, release), 0.2);
    assert!(
        s.faults()
            .iter()
            .any(|f| f.kind == FaultKind::InstrumentUnheld)
    );
    assert_eq!(s.min_clamped(), 0);

    let mut s = sim();
    s.set_exchange(true);
    s.step(&setpoint(release, release), 0.2);
    assert!(s.faults().is_empty());
}

#[test]
fn a_cart_stops_at_its_hard_end_and_it_is_a_fault() {
    let mut s = sim();
    let hold = vel(0.0, 0.0, GripCommand::Clamp);
    let release = vel(0.0, 0.0, GripCommand::Release);
    s.step(&setpoint(hold, release), 0.05);
    s.step(&setpoint(hold, vel(50.0, 0.0, GripCommand::Release)), 1.0);
    let t = s.telemetry();
    assert_eq!(t.carts[CartId::B].axes.trans.position, 8.75);
    let ends: Vec<_> = s
        .faults()
        .iter()
        .filter(|f| f.kind == FaultKind::HardEnd)
        .collect();
    assert_eq!(ends.len(), 1, "one episode, however long: {:?}", s.faults());
    assert!(ends[0].magnitude > 40.0);
}

#[test]
fn position_command_arrives_at_rest() {
    let mut s = sim();
    let hold = vel(0.0, 0.0, GripCommand::Clamp);
    s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.05);
    let goto = CartSetpoint {
        axes: PerAxis::new(AxisCommand::Position(-6.0), AxisCommand::Position(30.0)),
        grip: GripCommand::Release,
    };
    s.step(&setpoint(hold, goto), 1.0);
    let b = s.telemetry().carts[CartId::B];
    assert!((b.axes.trans.position + 6.0).abs() < 1e-4, "{b:?}");
    assert!((b.axes.rot.position - 30.0).abs() < 1e-3, "{b:?}");
    assert!(
        b.axes.trans.velocity.abs() < 1e-6 && b.axes.rot.velocity.abs() < 1e-6,
        "{b:?}"
    );
    assert!(s.faults().is_empty());
}

#[test]
fn slip_loses_the_configured_fraction() {
    let mut c = Config::default();
    c.sim.slip_fraction_a = 0.1;
    let mut s = SimRobot::from_config(&c);
    let hold = vel(0.0, 0.0, GripCommand::Clamp);
    s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.05);
    s.step(
        &setpoint(
            vel(5.0, 0.0, GripCommand::Clamp),
            vel(0.0, 0.0, GripCommand::Release),
        ),
        1.0,
    );
    let a = s.telemetry().carts[CartId::A].axes.trans.position;
    assert!((s.instrument().trans.position - 0.9 * a).abs() < 1e-9);
}

/// Faults that overlap in time are separate episodes, one per kind,
/// cart and axis, each extended only by itself.
#[test]
fn overlapping_faults_are_separate_episodes() {
    let mut s = sim();
    let hold = vel(0.0, 0.0, GripCommand::Clamp);
    // Both clamped, the carts apart on both axes at once.
    s.step(
        &setpoint(
            vel(5.0, 20.0, GripCommand::Clamp),
            vel(0.0, 0.0, GripCommand::Clamp),
        ),
        0.1,
    );
    s.step(&setpoint(hold, hold), 0.2);
    // B released, then driven into both of its ends, one after the
    // other; then both released (no exchange) and A into its end too.
    s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.1);
    s.step(&setpoint(hold, vel(50.0, 0.0, GripCommand::Release)), 0.4);
    s.step(
        &setpoint(hold, vel(50.0, -100.0, GripCommand::Release)),
        0.6,
    );
    let release = vel(0.0, 0.0, GripCommand::Release);
    s.step(
        &setpoint(release, vel(50.0, -100.0, GripCommand::Release)),
        0.3,
    );
    s.step(
        &setpoint(
            vel(50.0, 0.0, GripCommand::Release),
            vel(50.0, -100.0, GripCommand::Release),
        ),
        0.6,
    );
    let got: Vec<_> = s
        .faults()
        .iter()
        .map(|f| (f.kind, f.cart, f.axis))
        .collect();
    use Axis::{Rotation as R, Translation as T};
    use FaultKind::*;
    let want = [
        (ClampedCartsDiffer, None, Some(T)),
        (ClampedCartsDiffer, None, Some(R)),
        (HardEnd, Some(CartId::B), Some(T)),
        (HardEnd, Some(CartId::B), Some(R)),
        (InstrumentUnheld, None, None),
        (HardEnd, Some(CartId::A), Some(T)),
    ];
    assert_eq!(got.len(), want.len(), "{got:?}");
    for w in want {
        assert_eq!(
            got.iter().filter(|g| **g == w).count(),
            1,
            "{w:?} in {got:?}"
        );
    }
    // Each episode ends when its own condition does: B's ends last to
    // the end, the clamped carts' difference with their deceleration
    // after 0.1 s.
    let f = s.faults();
    assert!(f[0].end_s < 0.15 && f[1].end_s < 0.15, "{f:?}");
    let b_trans = f
        .iter()
        .find(|e| e.kind == HardEnd && e.cart == Some(CartId::B) && e.axis == Some(T))
        .unwrap();
    let a_trans = f
        .iter()
        .find(|e| e.kind == HardEnd && e.cart == Some(CartId::A))
        .unwrap();
    assert!(b_trans.start_s < 0.7 && a_trans.start_s > 1.7, "{f:?}");
    assert!((b_trans.end_s - s.telemetry().time_s).abs() < 1e-9, "{f:?}");
}

/// A step of no time (zero, negative, not a number) changes nothing.
#[test]
fn a_step_of_no_time_changes_nothing() {
    let mut s = sim();
    let go = vel(10.0, 10.0, GripCommand::Clamp);
    s.step(&setpoint(go, go), 0.05);
    let before = s.telemetry();
    for d in [0.0, -0.01, f64::NAN, f64::INFINITY] {
        s.step(&setpoint(go, vel(-10.0, 0.0, GripCommand::Release)), d);
        assert_eq!(s.telemetry(), before, "a step of {d} s");
    }
    assert!(s.faults().is_empty(), "{:?}", s.faults());
}

/// Two clamped carts carry the instrument at their mean velocity less
/// their mean slip.
#[test]
fn two_clamped_carts_slip_by_their_mean() {
    let mut c = Config::default();
    c.sim.slip_fraction_a = 0.1;
    c.sim.slip_fraction_b = 0.3;
    let mut s = SimRobot::from_config(&c);
    let go = vel(5.0, 20.0, GripCommand::Clamp);
    s.step(&setpoint(go, go), 1.0);
    let a = s.telemetry().carts[CartId::A].axes;
    let inst = s.instrument();
    assert!(
        (inst.trans.position - 0.8 * a.trans.position).abs() < 1e-9,
        "{inst:?} {a:?}"
    );
    assert!(
        (inst.rot.position - 0.8 * a.rot.position).abs() < 1e-9,
        "{inst:?} {a:?}"
    );
    assert!((inst.trans.velocity - 0.8 * 5.0).abs() < 1e-9, "{inst:?}");
}

/// At either hard end a cart stops there (its velocity 0 while it is
/// pushed on) and leaves it as soon as it is told to.
#[test]
fn a_cart_stops_at_either_end_and_leaves_it() {
    for dir in [1.0, -1.0] {
        let mut s = sim();
        let hold = vel(0.0, 0.0, GripCommand::Clamp);
        s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.05);
        s.step(
            &setpoint(hold, vel(dir * 50.0, 0.0, GripCommand::Release)),
            1.0,
        );
        let b = s.telemetry().carts[CartId::B].axes.trans;
        assert_eq!(b.position, dir * 8.75, "pushed toward {dir}");
        assert_eq!(b.velocity, 0.0, "pushed toward {dir}");
        s.step(
            &setpoint(hold, vel(-dir * 5.0, 0.0, GripCommand::Release)),
            0.1,
        );
        let b = s.telemetry().carts[CartId::B].axes.trans;
        assert!(dir * b.position < 8.75 - 0.1, "left the end {dir}: {b:?}");
        assert!((b.velocity + dir * 5.0).abs() < 1e-9, "{b:?}");
    }
}

/// A fault's magnitude is the velocity difference; its episode starts
/// at the start of the substep in which it was first seen.
#[test]
fn a_fault_is_timed_and_sized() {
    let mut s = sim();
    let sub = s.params.substep_s;
    let apart = setpoint(
        vel(5.0, 0.0, GripCommand::Clamp),
        vel(2.0, 0.0, GripCommand::Clamp),
    );
    let mut before = s.telemetry().time_s;
    while s.faults().is_empty() {
        before = s.telemetry().time_s;
        s.step(&apart, sub);
    }
    let f = s.faults()[0];
    assert!(
        (f.start_s - before).abs() < 1e-12,
        "{f:?} first seen after {before} s"
    );
    s.step(&apart, 0.2);
    let f = s.faults()[0];
    assert!((f.magnitude - 3.0).abs() < 1e-6, "{f:?}");
    assert!((f.end_s - s.telemetry().time_s).abs() < 1e-12, "{f:?}");
}

/// No gripper holding while one closes onto the instrument at another
/// speed: two faults at once, each its own episode.
#[test]
fn an_unheld_instrument_and_a_clamp_mismatch_at_once_are_two_episodes() {
    let mut s = sim();
    let release = vel(0.0, 0.0, GripCommand::Release);
    s.step(&setpoint(release, release), 0.06);
    s.step(
        &setpoint(vel(5.0, 0.0, GripCommand::Release), release),
        0.05,
    );
    s.step(&setpoint(vel(5.0, 0.0, GripCommand::Clamp), release), 0.03);
    let got: Vec<_> = s
        .faults()
        .iter()
        .map(|f| (f.kind, f.cart, f.axis))
        .collect();
    assert!(
        got.contains(&(FaultKind::InstrumentUnheld, None, None)),
        "{got:?}"
    );
    assert!(
        got.contains(&(
            FaultKind::ClampMismatch,
            Some(CartId::A),
            Some(Axis::Translation)
        )),
        "{got:?}"
    );
}

/// Every fault key has its own episode slot, inside the table.
#[test]
fn every_fault_key_has_its_own_slot() {
    let mut seen = std::collections::HashMap::new();
    for kind in FaultKind::ALL {
        for cart in [None, Some(CartId::A), Some(CartId::B)] {
            for axis in [None, Some(Axis::Translation), Some(Axis::Rotation)] {
                // Keys without a cart or axis share the slot of cart A
                // or translation: no fault kind has both forms.
                let key = (
                    kind,
                    cart.unwrap_or(CartId::A),
                    axis.unwrap_or(Axis::Translation),
                );
                let sl = slot(kind, cart, axis);
                assert!(sl < 20, "{key:?} -> {sl}");
                if let Some(other) = seen.insert(sl, key) {
                    assert_eq!(other, key, "slot {sl}");
                }
            }
        }
    }
}
