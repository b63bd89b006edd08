//! Safety invariants of the alternating grip drive, checked on every control
//! step of the drive and the simulator stepping together, with random
//! operator intent: speeds up to (and beyond) the limits, reversals, zero
//! commands, halts, translation and rotation together.

use proptest::prelude::*;
use roboevi::config::{Config, StrategyName};
use roboevi::drive::{Drive, Intent};
use roboevi::robot::{Axis, AxisCommand, AxisTelemetry, PerAxis};
use roboevi::sim::{self, SimRobot};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Move,
    Zero,
    Halt,
}

#[derive(Clone, Copy, Debug)]
struct Segment {
    duration_s: f64,
    kind: Kind,
    /// Fractions of the velocity limits (may exceed 1 to test clamping).
    trans: f64,
    rot: f64,
}

fn segment(max_fraction: f64) -> impl Strategy<Value = Segment> {
    (
        0.02..2.5f64,
        prop_oneof![8 => Just(Kind::Move), 1 => Just(Kind::Zero), 1 => Just(Kind::Halt)],
        prop_oneof![
            3 => -max_fraction..max_fraction,
            1 => Just(0.0),
            1 => prop_oneof![Just(max_fraction), Just(-max_fraction)],
        ],
        prop_oneof![
            3 => -max_fraction..max_fraction,
            1 => Just(0.0),
            1 => prop_oneof![Just(max_fraction), Just(-max_fraction)],
        ],
    )
        .prop_map(|(duration_s, kind, trans, rot)| Segment {
            duration_s,
            kind,
            trans,
            rot,
        })
}

/// Seconds of robot time each case covers, at least.
const CASE_S: f64 = 20.0;

/// Random plans within `max_fraction` of each limit and, for combined
/// motion, within `max_sum` for the two fractions together.
fn plan(max_fraction: f64, max_sum: f64) -> impl Strategy<Value = Vec<Segment>> {
    prop::collection::vec(segment(max_fraction), 8..40).prop_map(move |mut v| {
        for s in v.iter_mut() {
            let sum = s.trans.abs() + s.rot.abs();
            if sum > max_sum {
                s.rot *= (max_sum - s.trans.abs()).max(0.0) / s.rot.abs();
            }
        }
        // Stretch short plans so that every case covers CASE_S.
        let total: f64 = v.iter().map(|s| s.duration_s).sum();
        if total < CASE_S {
            let k = CASE_S / total;
            v.iter_mut().for_each(|s| s.duration_s *= k);
        }
        v
    })
}

struct Outcome {
    steps: u64,
    /// Steps on which the instrument was told to move slower than commanded.
    short_steps: u64,
    /// The first guard intervention, described.
    first_guard: Option<String>,
    /// Largest distance between the instrument and the operator's command,
    /// integrated with the acceleration limit, before the guard first acted.
    max_error_from_intent: PerAxis<f64>,
}

/// Tolerances of the instrument's motion against a reference (mm, deg).
const TRACK_TOL: PerAxis<f64> = PerAxis::new(0.01, 0.05);

/// Drives the plan and checks the invariants that hold at every speed:
/// no fault event (no clamp or release at a velocity mismatch, no clamped
/// carts moving apart, no unheld instrument, no hard end), at least one
/// gripper clamped at every substep, the command within the limits, no
/// correction by the guard, and the instrument moving exactly as the drive
/// told the carts to move it: what the operator asked for, less only the
/// reported shortfalls.
fn drive_plan(
    config: &Config,
    strategy: StrategyName,
    plan: &[Segment],
) -> Result<Outcome, TestCaseError> {
    let mut robot = SimRobot::from_config(config);
    let mut drive = Drive::with_strategy(config, strategy);
    let axes = config.axes();
    let period = config.control_period_s();
    // The operator's command and the leader's command after the guard, each
    // integrated the way an axis follows a velocity.
    let mut from_intent = PerAxis::new(AxisTelemetry::default(), AxisTelemetry::default());
    let mut from_setpoint = from_intent;
    let mut out = Outcome {
        steps: 0,
        short_steps: 0,
        first_guard: None,
        max_error_from_intent: PerAxis::new(0.0, 0.0),
    };
    for seg in plan {
        let intent = match seg.kind {
            Kind::Move => Intent::velocity(
                seg.trans * axes.trans.velocity_limit,
                seg.rot * axes.rot.velocity_limit,
            ),
            Kind::Zero => Intent::velocity(0.0, 0.0),
            Kind::Halt => Intent::HALT,
        };
        let steps = (seg.duration_s / period).round().max(1.0) as u64;
        for _ in 0..steps {
            let tel = robot.telemetry();
            let o = drive.step(&intent, &tel);
            for axis in Axis::ALL {
                prop_assert!(
                    o.commanded[axis].abs() <= axes[axis].velocity_limit + 1e-9,
                    "commanded {} {} above the limit",
                    axis.name(),
                    o.commanded[axis]
                );
            }
            robot.step(&o.setpoint, period);
            out.steps += 1;
            // The strategy keeps every rule itself: the guard, the last line
            // of defence, never has to correct it.
            prop_assert!(
                !o.guard.any(),
                "guard corrected the strategy at {:.3} s, intent {:?}: {:?}, leader {}, phase {:?}, setpoint {:?}, telemetry {:?}",
                tel.time_s,
                intent,
                o.guard,
                o.leader,
                o.phase,
                o.setpoint,
                tel
            );
            if o.fell_short() {
                out.short_steps += 1;
                if out.first_guard.is_none() {
                    out.first_guard = Some(format!(
                        "at {:.3} s, intent {:?}: short {:?}, leader {}, phase {:?}, setpoint {:?}, telemetry {:?}",
                        tel.time_s, intent, o.shortfall, o.leader, o.phase, o.setpoint, tel
                    ));
                }
            }
            prop_assert!(
                robot.faults().is_empty(),
                "fault at {:.3} s: {}; intent {:?}, leader {}, phase {:?}, guard {:?}, setpoint {:?}, telemetry before {:?}, after {:?}",
                robot.time_s(),
                robot.faults()[0],
                intent,
                o.leader,
                o.phase,
                o.guard,
                o.setpoint,
                tel,
                robot.telemetry()
            );
            prop_assert!(robot.min_clamped() >= 1);
            let inst = robot.instrument();
            for axis in Axis::ALL {
                let a = axes[axis].acceleration;
                sim::integrate(&mut from_intent[axis], o.commanded[axis], a, period);
                let leader_v = match o.setpoint.carts[o.leader].axes[axis] {
                    AxisCommand::Velocity(v) => v,
                    AxisCommand::Position(_) => 0.0,
                };
                sim::integrate(&mut from_setpoint[axis], leader_v, a, period);
                let drift = (inst[axis].position - from_setpoint[axis].position).abs();
                prop_assert!(
                    drift <= TRACK_TOL[axis],
                    "at {:.3} s the instrument is {drift} {} off the leader's setpoints",
                    robot.time_s(),
                    axis.unit()
                );
                if out.first_guard.is_none() {
                    let e = (inst[axis].position - from_intent[axis].position).abs();
                    out.max_error_from_intent[axis] = out.max_error_from_intent[axis].max(e);
                }
            }
            // Once the stroke has run short the two references part; follow
            // the instrument from there on.
            if o.fell_short() {
                from_setpoint = inst;
            }
        }
    }
    Ok(out)
}

fn config() -> Config {
    Config::default()
}

/// Control steps on which the drive may run short over a plan. Shortfalls
/// are the exception, a few steps after a change of command, never a habit:
/// at most 150 ms per change. A reversal may cost more: the follower waits
/// at the rear for the old direction (or, after a recent reversal, at the
/// centre), and a late follower first finishes its return, up to the whole
/// stroke at return speed, and clamps, while the leader is slowed (the
/// adaptive strategy's documented price; found by this property at 0.9 of
/// the translation limit with rotation whose follower came round from its
/// far end). So each reversal adds the longest such return among the axes
/// it reverses, and a clamp.
fn shortfall_budget(config: &Config, plan: &[Segment]) -> u64 {
    let period = config.control_period_s();
    let axes = config.axes();
    let mut last = PerAxis::new(0.0_f64, 0.0_f64);
    let mut budget_s = 0.0;
    for seg in plan {
        budget_s += 0.150;
        if seg.kind != Kind::Move {
            continue;
        }
        let mut reversal_s: f64 = 0.0;
        for (axis, f) in [(Axis::Translation, seg.trans), (Axis::Rotation, seg.rot)] {
            if f == 0.0 {
                continue;
            }
            if last[axis] != 0.0 && f.signum() != last[axis] {
                let p = axes[axis];
                reversal_s =
                    reversal_s.max(p.stroke / p.return_speed + config.gripper_clamp_time_s());
            }
            last[axis] = f.signum();
        }
        budget_s += reversal_s;
    }
    (budget_s / period).round() as u64
}

macro_rules! invariants_for {
    ($name:ident, $strategy:expr) => {
        mod $name {
            use super::*;

            proptest! {
                #![proptest_config(ProptestConfig { cases: 256, max_shrink_iters: 200, .. ProptestConfig::default() })]

                /// Up to 1.3 x the limits (clamped by the drive): no fault,
                /// one gripper always clamped, the command within limits.
                #[test]
                fn safety_holds_at_any_commanded_speed(plan in plan(1.3, 2.6)) {
                    drive_plan(&config(), $strategy, &plan)?;
                }

                /// At speeds the strategy holds, the instrument follows the
                /// operator's command, integrated with the acceleration limit,
                /// until the stroke first runs short (a speed-up close to a
                /// stroke end can need that). `paper` holds each axis alone up
                /// to about 0.95 of its limit at 5 ms, and combined motion while
                /// the two fractions add up to about 1.45 (`roboevi bench`):
                /// the follower must bring both axes home within one half
                /// cycle. These plans stay at 0.9 each and 1.3 together.
                #[test]
                fn instrument_follows_the_command_at_held_speeds(plan in plan(0.9, 1.3)) {
                    let o = drive_plan(&config(), $strategy, &plan)?;
                    for axis in Axis::ALL {
                        prop_assert!(
                            o.max_error_from_intent[axis] <= TRACK_TOL[axis],
                            "{} error {} {}", axis.name(), o.max_error_from_intent[axis], axis.unit()
                        );
                    }
                    let budget = shortfall_budget(&config(), &plan);
                    prop_assert!(
                        o.short_steps <= budget,
                        "short on {} of {} steps (budget {}), first {}", o.short_steps, o.steps, budget, o.first_guard.unwrap_or_default()
                    );
                }
            }
        }
    };
}

invariants_for!(paper, StrategyName::Paper);
invariants_for!(adaptive, StrategyName::Adaptive);

/// The adaptive follower waits at rest at the rear for the last direction:
/// after a short slow retraction and a pause, a fast retraction from
/// standstill is held from its first cycle; without that retraction (the
/// follower waiting for insertion) the same start falls short at first.
#[test]
fn adaptive_waits_for_the_last_direction() {
    let mut config = config();
    config.translation.velocity_limit_mm_s = 29.0;
    config.validate("test").unwrap();
    let period = config.control_period_s();
    let short_in_fast_start = |retract_first: bool| {
        let mut robot = SimRobot::from_config(&config);
        let mut drive = Drive::with_strategy(&config, StrategyName::Adaptive);
        let mut short = 0;
        let slow = if retract_first { -5.0 } else { 0.0 };
        for (intent, duration_s, fast) in [
            (Intent::velocity(slow, 0.0), 0.4, false),
            (Intent::velocity(0.0, 0.0), 1.0, false),
            (Intent::velocity(-29.0, 0.0), 4.0, true),
        ] {
            for _ in 0..(duration_s / period) as usize {
                let o = drive.step(&intent, &robot.telemetry());
                robot.step(&o.setpoint, period);
                if fast && o.fell_short() {
                    short += 1;
                }
            }
        }
        assert!(robot.faults().is_empty());
        assert!(drive.handovers() >= 5, "{} handovers", drive.handovers());
        short
    };
    assert_eq!(short_in_fast_start(true), 0);
    assert!(short_in_fast_start(false) > 0);
}
