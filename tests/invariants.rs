//! Safety invariants of the alternating grip drive, checked on every control
//! step of the drive and the simulator stepping together, with random
//! operator intent (speeds up to and beyond the limits, reversals, zero
//! commands, halts, translation and rotation together) and random timing
//! (control periods that vary, late periods, a link delay, stalls of the
//! control loop within the robot's watchdog).

use std::collections::VecDeque;

use proptest::prelude::*;
use roboevi::config::limits::rest_to_rest_time_s;
use roboevi::config::{Config, StrategyName};
use roboevi::drive::{Drive, DriveOutput, Intent};
use roboevi::robot::{Axis, AxisCommand, AxisTelemetry, CartId, GripCommand, PerAxis, Setpoint};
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

/// Random plans on one axis alone (translation or rotation, each case).
fn single_axis_plan(max_fraction: f64) -> impl Strategy<Value = Vec<Segment>> {
    (plan(max_fraction, max_fraction), any::<bool>()).prop_map(|(mut v, translation)| {
        for s in v.iter_mut() {
            if translation {
                s.rot = 0.0;
            } else {
                s.trans = 0.0;
            }
        }
        v
    })
}

/// The worst period the console's status bar reports on a busy machine.
const LATE_S: f64 = 0.0076;

/// How the control loop and the link keep time in one case.
#[derive(Clone, Copy, Debug)]
struct Timing {
    /// With `on_schedule` (the console's control thread, which sleeps to
    /// absolute deadlines): each step wakes up to `spread` periods late,
    /// uniformly, and the next deadline stays on the schedule. Without it
    /// (a loop that runs slow): each period is the nominal one times
    /// 1 + spread * U(0, 1).
    spread: f64,
    on_schedule: bool,
    /// The fraction of periods that take LATE_S instead.
    late: f64,
    /// Delay from a setpoint leaving the drive to it acting on the robot
    /// (the drive is told, as the control loop tells it the link's).
    latency_s: f64,
    /// How much longer the delay the drive is told is than the real one
    /// (a link states its worst case; the firmware simulator's real delay
    /// is about a third of the serial link's stated 10 ms).
    told_extra_s: f64,
    /// Every so many steps the control loop stalls this long (within the
    /// robot's 50 ms watchdog: beyond it the robot stops and waits for a
    /// re-arm, which `tests/stall.rs` and the e2e tests cover).
    stall: Option<(u64, f64)>,
    seed: u64,
}

impl Timing {
    const NOMINAL: Timing = Timing {
        spread: 0.0,
        on_schedule: true,
        late: 0.0,
        latency_s: 0.0,
        told_extra_s: 0.0,
        stall: None,
        seed: 1,
    };

    fn longest_period_s(&self, nominal_s: f64) -> f64 {
        let mut p = nominal_s * (1.0 + self.spread);
        if self.late > 0.0 {
            p = p.max(LATE_S);
        }
        p
    }
}

/// Exact timing in half the cases; in the others a random mix of jitter
/// (up to `max_spread`, on the schedule or, unless `on_schedule_only`,
/// a loop that runs slow), late periods, a link delay up to the serial
/// link's and beyond, and stalls.
fn timing(max_spread: f64, on_schedule_only: bool) -> impl Strategy<Value = Timing> {
    prop_oneof![
        1 => Just(Timing::NOMINAL),
        1 => (
            prop_oneof![Just(0.0), 0.0..max_spread],
            any::<bool>(),
            prop_oneof![Just(0.0), Just(0.02)],
            // Link delays: one control period, the serial link's assumed
            // 10 ms, anything up to 12 ms.
            prop_oneof![Just(0.0), Just(0.005), Just(0.01), 0.0..0.012f64],
            prop_oneof![Just(0.0), Just(0.007), 0.0..0.008f64],
            prop_oneof![Just(None), (100u64..2000, 0.005..0.045f64).prop_map(Some)],
            any::<u64>(),
        )
            .prop_map(
                move |(spread, on_schedule, late, latency_s, told_extra_s, stall, seed)| Timing {
                    spread,
                    on_schedule: on_schedule || on_schedule_only,
                    late,
                    latency_s,
                    told_extra_s,
                    stall,
                    seed: seed | 1,
                },
            ),
    ]
}

/// Any timing the properties are run with: the control thread's schedule
/// with wake-ups up to half a period late, or a loop running up to 1.5x
/// slow; 2 % of periods at the worst the status bar has shown; link delays
/// up to 12 ms; stalls within the watchdog.
fn any_timing() -> impl Strategy<Value = Timing> {
    timing(0.5, false)
}

/// The console's own timing: the control thread sleeps to absolute
/// deadlines, so its periods average the nominal one; each wake-up up to a
/// tenth of a period late (half a millisecond, several times what an idle
/// machine shows), late periods and stalls as above. No link delay: behind
/// one the drive waits for the robot's own word that a gripper holds or is
/// free, which costs handover time (safe, checked by the safety property).
fn console_timing() -> impl Strategy<Value = Timing> {
    timing(0.1, true).prop_map(|mut t| {
        t.latency_s = 0.0;
        t.told_extra_s = 0.0;
        t
    })
}

/// The robot behind a link: setpoints act after the link's delay and for
/// the setpoint's lifetime (two control periods), after which the robot
/// brakes by itself, grips kept, as the simulated link and the firmware do.
/// It also integrates what the drive told the leader, as applied, to check
/// the instrument against.
struct Link {
    robot: SimRobot,
    latency_s: f64,
    ttl_s: f64,
    queue: VecDeque<(f64, Setpoint, CartId)>,
    applied: (Setpoint, CartId),
    expires_s: f64,
    acceleration: PerAxis<f64>,
    from_setpoint: PerAxis<AxisTelemetry>,
}

fn braked(mut sp: Setpoint) -> Setpoint {
    for c in CartId::ALL {
        sp.carts[c].axes = PerAxis::new(AxisCommand::Velocity(0.0), AxisCommand::Velocity(0.0));
    }
    sp
}

fn leader_velocity(sp: &Setpoint, leader: CartId, axis: Axis) -> f64 {
    match sp.carts[leader].axes[axis] {
        AxisCommand::Velocity(v) => v,
        AxisCommand::Position(_) => 0.0,
    }
}

impl Link {
    fn new(config: &Config, latency_s: f64) -> Self {
        let robot = SimRobot::from_config(config);
        let hold = braked(Drive::new(config).hold_setpoint());
        Link {
            robot,
            latency_s,
            ttl_s: roboevi::link::setpoint_ttl_s(config.control_period_s()),
            queue: VecDeque::new(),
            applied: (hold, CartId::A),
            expires_s: 0.0,
            acceleration: config.axes().map(|_, p| p.acceleration),
            from_setpoint: PerAxis::new(AxisTelemetry::default(), AxisTelemetry::default()),
        }
    }

    fn write(&mut self, sp: Setpoint, leader: CartId) {
        let at = self.robot.time_s() + self.latency_s;
        self.queue.push_back((at, sp, leader));
    }

    /// Runs the robot until `until_s`.
    fn advance(&mut self, until_s: f64) {
        loop {
            let t = self.robot.time_s();
            if let Some(&(at, sp, leader)) = self.queue.front() {
                if at <= t + 1e-12 {
                    self.queue.pop_front();
                    self.applied = (sp, leader);
                    self.expires_s = at + self.ttl_s;
                    continue;
                }
            }
            if t >= self.expires_s - 1e-12 {
                self.applied.0 = braked(self.applied.0);
            }
            if t >= until_s - 1e-12 {
                return;
            }
            let mut next = until_s;
            if let Some(&(at, ..)) = self.queue.front() {
                next = next.min(at);
            }
            if self.expires_s > t + 1e-12 {
                next = next.min(self.expires_s);
            }
            let h = next - t;
            let (sp, leader) = self.applied;
            self.robot.step(&sp, h);
            for axis in Axis::ALL {
                let v = leader_velocity(&sp, leader, axis);
                sim::integrate(&mut self.from_setpoint[axis], v, self.acceleration[axis], h);
            }
        }
    }
}

/// Time for the drive to be back in step after any change of command (or
/// a stall), from the robot's physics alone, in the worst case: the
/// follower was clamping when the command changed, so it releases while
/// coasting with the instrument; stops from full return speed; crosses the
/// whole stroke from rest to rest; ramps to the instrument's fastest
/// velocity and clamps. Meanwhile the leader may have run to its stroke end
/// and stopped, so it must release before the instrument ramps up again.
/// Both axes share the one gripper, so the slower axis sets the time. Plus
/// two of the longest periods (the step that sees the change and the one
/// that acts on it) and the link's delay.
fn settle_s(config: &Config, timing: &Timing) -> f64 {
    let axes = config.axes();
    let worst = Axis::ALL
        .iter()
        .map(|&axis| {
            let p = axes[axis];
            p.return_speed / p.acceleration
                + rest_to_rest_time_s(p.stroke, p.acceleration, p.return_speed)
                + 2.0 * p.velocity_limit / p.acceleration
        })
        .fold(0.0, f64::max);
    worst
        + config.gripper_clamp_time_s()
        + 2.0 * config.gripper_release_time_s()
        + 2.0 * timing.longest_period_s(config.control_period_s())
        + timing.latency_s
}

struct Outcome {
    steps: u64,
    /// Steps on which the instrument was told to move slower than commanded,
    /// all inside settling windows.
    short_steps: u64,
    /// Steps inside settling windows.
    window_steps: u64,
    /// The first step outside a settling window on which the instrument did
    /// not follow the operator's command, described.
    first_miss: Option<String>,
    /// Largest distance between the instrument and the operator's command
    /// (integrated with the acceleration limit, re-based at the end of each
    /// settling window), outside the windows.
    max_error_from_intent: PerAxis<f64>,
}

/// Tolerances of the instrument's motion against a reference (mm, deg).
const TRACK_TOL: PerAxis<f64> = PerAxis::new(0.01, 0.05);

/// Drives the plan with the given timing and checks, on every step, what
/// holds at every speed: no fault event (no clamp or release at a velocity
/// mismatch, no clamped carts moving apart, no unheld instrument, no hard
/// end), at least one gripper clamped at every substep, every velocity the
/// carts are told within what they may do (a cart touching the instrument
/// at most the instrument's limit, a free one at most its return speed),
/// positions told inside the stroke, the instrument never faster than its
/// limit, no correction by the guard, and the instrument moving exactly as
/// the drive told the leader to move it. It also measures how the
/// instrument follows the operator (`Outcome`), for the properties to judge.
fn drive_plan(
    config: &Config,
    strategy: StrategyName,
    plan: &[Segment],
    timing: &Timing,
) -> Result<Outcome, TestCaseError> {
    let mut link = Link::new(config, timing.latency_s);
    let mut drive = Drive::with_strategy(config, strategy);
    drive.set_latency(timing.latency_s + timing.told_extra_s);
    let axes = config.axes();
    let period = config.control_period_s();
    let settle = settle_s(config, timing);
    let mut from_intent = PerAxis::new(AxisTelemetry::default(), AxisTelemetry::default());
    let mut window_end_s = settle;
    let mut in_window = true;
    let mut last_command: Option<PerAxis<f64>> = None;
    let mut rng = timing.seed;
    let mut lateness = 0.0;
    let mut out = Outcome {
        steps: 0,
        short_steps: 0,
        window_steps: 0,
        first_miss: None,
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
        // What the operator asked for, within the limits: the reference
        // (never the drive's own account of it).
        let command = if intent.halt {
            PerAxis::new(0.0, 0.0)
        } else {
            intent
                .velocity
                .map(|a, v| v.clamp(-axes[a].velocity_limit, axes[a].velocity_limit))
        };
        let mut seg_left_s = seg.duration_s;
        while seg_left_s > 0.5 * period {
            let now = link.robot.time_s();
            if last_command != Some(command) {
                window_end_s = window_end_s.max(now + settle);
                last_command = Some(command);
            }
            let tel = link.robot.telemetry();
            let o = drive.step(&intent, &tel);
            check_output(config, &o, &tel, now, &intent)?;
            link.write(o.setpoint, o.leader);
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (rng >> 11) as f64 / (1u64 << 53) as f64;
            let mut dt = if timing.on_schedule {
                // This step's wake-up lateness against the schedule.
                let late_now = if u < timing.late {
                    LATE_S - period
                } else {
                    timing.spread * period * (u / (1.0 - timing.late).max(1e-9)).min(1.0)
                };
                let dt = period + late_now - lateness;
                lateness = late_now;
                dt
            } else if u < timing.late {
                LATE_S
            } else {
                period * (1.0 + timing.spread * u)
            };
            out.steps += 1;
            if let Some((every, stall_s)) = timing.stall {
                if out.steps.is_multiple_of(every) {
                    dt += stall_s;
                    window_end_s = window_end_s.max(now + dt + settle);
                }
            }
            seg_left_s -= dt;
            link.advance(now + dt);
            let robot = &link.robot;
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
                sim::integrate(
                    &mut from_intent[axis],
                    command[axis],
                    axes[axis].acceleration,
                    dt,
                );
                let drift = (inst[axis].position - link.from_setpoint[axis].position).abs();
                prop_assert!(
                    drift <= TRACK_TOL[axis],
                    "at {:.3} s the instrument is {drift} {} off the leader's setpoints",
                    robot.time_s(),
                    axis.unit()
                );
                prop_assert!(
                    inst[axis].velocity.abs()
                        <= axes[axis].velocity_limit + axes[axis].match_tolerance,
                    "at {:.3} s the instrument moves at {} {}/s",
                    robot.time_s(),
                    inst[axis].velocity,
                    axis.unit()
                );
            }
            let window_now = now < window_end_s;
            if window_now {
                out.window_steps += 1;
                if o.fell_short() {
                    out.short_steps += 1;
                }
            } else {
                if in_window {
                    // A window just ended: follow the command from where the
                    // instrument is.
                    for axis in Axis::ALL {
                        from_intent[axis].position = inst[axis].position;
                    }
                }
                // A shortfall here that costs less than the tracking
                // tolerance (a step's cut near a stroke end) is no miss: the
                // operator's command is followed to within it.
                let mut miss = false;
                for axis in Axis::ALL {
                    let e = (inst[axis].position - from_intent[axis].position).abs();
                    out.max_error_from_intent[axis] = out.max_error_from_intent[axis].max(e);
                    miss |= e > TRACK_TOL[axis];
                }
                if miss && out.first_miss.is_none() {
                    out.first_miss = Some(format!(
                        "at {:.3} s ({:.3} s after the settling window), intent {:?}: short {:?}, instrument {:?}, command integrated {:?}, leader {}, phase {:?}, setpoint {:?}, telemetry {:?}",
                        now,
                        now - window_end_s,
                        intent,
                        o.shortfall,
                        inst,
                        from_intent,
                        o.leader,
                        o.phase,
                        o.setpoint,
                        tel
                    ));
                }
            }
            in_window = window_now;
        }
    }
    Ok(out)
}

/// What the drive told the carts on one step, against what they may do.
fn check_output(
    config: &Config,
    o: &DriveOutput,
    tel: &roboevi::robot::Telemetry,
    now: f64,
    intent: &Intent,
) -> Result<(), TestCaseError> {
    let axes = config.axes();
    // The strategy keeps every rule itself: the guard, the last line of
    // defence, never has to correct it.
    prop_assert!(
        !o.guard.any(),
        "guard corrected the strategy at {now:.3} s, intent {intent:?}: {:?}, leader {}, phase {:?}, setpoint {:?}, telemetry {tel:?}",
        o.guard,
        o.leader,
        o.phase,
        o.setpoint
    );
    for cart in CartId::ALL {
        let touching =
            tel.carts[cart].grip.is_engaged() || o.setpoint.carts[cart].grip == GripCommand::Clamp;
        for axis in Axis::ALL {
            let p = axes[axis];
            match o.setpoint.carts[cart].axes[axis] {
                AxisCommand::Velocity(v) => {
                    let limit = if touching {
                        p.velocity_limit
                    } else {
                        p.return_speed
                    };
                    prop_assert!(
                        v.is_finite() && v.abs() <= limit + 1e-9,
                        "at {now:.3} s cart {cart} is told {v} {}/s on {} (limit {limit}, touching the instrument: {touching})",
                        axis.unit(),
                        axis.name()
                    );
                }
                AxisCommand::Position(x) => prop_assert!(
                    x.is_finite() && x.abs() <= p.half_stroke() - p.end_margin + 1e-9,
                    "at {now:.3} s cart {cart} is told to go to {x} {} on {}",
                    axis.unit(),
                    axis.name()
                ),
            }
        }
    }
    Ok(())
}

fn config() -> Config {
    Config::default()
}

/// The properties judge what `drive_plan` measured.
fn follows(o: &Outcome) -> Result<(), TestCaseError> {
    prop_assert!(
        o.first_miss.is_none(),
        "the instrument did not follow the command outside the settling windows ({} of {} steps inside them, {} short there; largest error outside {:?}): {}",
        o.window_steps,
        o.steps,
        o.short_steps,
        o.max_error_from_intent,
        o.first_miss.clone().unwrap_or_default()
    );
    Ok(())
}

macro_rules! invariants_for {
    ($name:ident, $strategy:expr, $combined:expr, $combined_timing:expr) => {
        mod $name {
            use super::*;

            proptest! {
                #![proptest_config(ProptestConfig { cases: 256, max_shrink_iters: 200, .. ProptestConfig::default() })]

                /// Up to 1.3 x the limits (clamped by the drive), with any
                /// timing: every step's checks in `drive_plan`.
                #[test]
                fn safety_holds_at_any_commanded_speed_and_timing(plan in plan(1.3, 2.6), timing in any_timing()) {
                    drive_plan(&config(), $strategy, &plan, &timing)?;
                }

                /// One axis at up to 0.9 of its limit, with the console's
                /// timing: outside the settling window after each change of
                /// command, the instrument within 0.01 mm / 0.05 deg of the
                /// command (integrated with the acceleration limit from
                /// where the window left it).
                #[test]
                fn instrument_follows_the_command_on_one_axis(plan in single_axis_plan(0.9), timing in console_timing()) {
                    follows(&drive_plan(&config(), $strategy, &plan, &timing)?)?;
                }

                /// Both axes together, within the strategy's fraction of the
                /// limits in all, with its timing: as on one axis.
                #[test]
                fn instrument_follows_combined_motion(plan in plan($combined, $combined), timing in $combined_timing) {
                    follows(&drive_plan(&config(), $strategy, &plan, &timing)?)?;
                }
            }
        }
    };
}

// Combined motion, tried at: `adaptive` within 0.8 of both limits with the
// console's timing; `paper` (Algorithm 1 as written, centre homing) within
// 0.6 at exact timing: both axes at 0.8 of both limits at once lie beyond
// what centre homing holds (`roboevi bench drive`, combined: about 0.68 of
// its single-axis bounds).
invariants_for!(paper, StrategyName::Paper, 0.6, Just(Timing::NOMINAL));
invariants_for!(adaptive, StrategyName::Adaptive, 0.8, console_timing());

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

/// A boot state: per cart its gripper's command and engagement, and its
/// position within the stroke.
fn boot_state() -> impl Strategy<Value = [(bool, f64, f64, f64); 2]> {
    let cart = (
        any::<bool>(),
        prop_oneof![Just(0.0), Just(1.0), 0.0..1.0],
        -0.45..0.45f64,
        -0.45..0.45f64,
    );
    [cart.clone(), cart]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// From any boot state of the grippers (released, clamped, on their
    /// way) and the carts, under any first command, a gripper's command
    /// changes at most once per clamp or release time: a valve never
    /// chatters, at boot or after.
    #[test]
    fn no_grip_command_ever_toggles(
        boot in boot_state(),
        strategy in prop_oneof![Just(StrategyName::Adaptive), Just(StrategyName::Paper)],
        first in prop_oneof![
            Just(Intent::HALT),
            Just(Intent::velocity(0.0, 0.0)),
            (-10.0..10.0f64, -30.0..30.0f64).prop_map(|(t, r)| Intent::velocity(t, r)),
        ],
    ) {
        let config = config();
        let period = config.control_period_s();
        let mut robot = SimRobot::from_config(&config);
        for (c, &(clamp, engaged, t, r)) in CartId::ALL.into_iter().zip(&boot) {
            let cmd = if clamp { GripCommand::Clamp } else { GripCommand::Release };
            robot.set_gripper(c, cmd, engaged);
            robot.place_cart(c, t * config.translation.stroke_mm, r * config.rotation.stroke_deg);
        }
        let mut drive = Drive::with_strategy(&config, strategy);
        let min_time_s = config.gripper_clamp_time_s().min(config.gripper_release_time_s());
        // What each valve was told at boot, long ago.
        let mut last = boot.map(|(clamp, ..)| {
            (if clamp { GripCommand::Clamp } else { GripCommand::Release }, f64::NEG_INFINITY)
        });
        let mut t = 0.0;
        for step in 0..400 {
            let intent = if step < 200 { first } else { Intent::velocity(5.0, 0.0) };
            let o = drive.step(&intent, &robot.telemetry());
            for c in CartId::ALL {
                let g = o.setpoint.carts[c].grip;
                let (was, since) = last[c.index()];
                if was != g {
                    prop_assert!(
                        t - since >= min_time_s - 1e-9,
                        "cart {c} grip {was:?} -> {g:?} after {:.0} ms at step {step}",
                        (t - since) * 1e3
                    );
                    last[c.index()] = (g, t);
                }
            }
            robot.step(&o.setpoint, period);
            t += period;
        }
    }
}

/// A case found by the safety property (`adaptive`): the follower matched
/// the clamped leader, as measured and as predicted, when its clamp was
/// sent, but a setpoint still on its way (the real delay shorter than the
/// one the drive is told) was ramping it towards the operator's velocity
/// while the leader, at both its ends, was braking; the clamp acted on a
/// follower moving 3.8 deg/s otherwise.
#[test]
fn adaptive_no_clamp_while_a_setpoint_in_flight_ramps_the_follower() {
    let seg = |duration_s, trans, rot| Segment {
        duration_s,
        kind: Kind::Move,
        trans,
        rot,
    };
    let plan = [
        seg(0.42560189288987976, 0.5616645435165132, 0.0),
        seg(2.580087884960767, -1.1392587230889268, 0.0),
        seg(1.0686548037189663, 0.0, 1.2897121749452995),
        seg(1.1011453588435303, 0.0, -1.3),
        seg(0.5721535844976338, -0.9091000748200759, 0.8461880877690459),
        seg(2.3655986648751375, -1.3, 0.016427310017478748),
        seg(1.6712203564465182, 0.0, -0.12354536274283538),
        seg(2.4063559128956507, 1.2722629955430982, -0.982768374923626),
        seg(1.1075900731486736, 0.0, 0.0),
    ];
    let timing = Timing {
        spread: 0.0,
        on_schedule: false,
        late: 0.0,
        latency_s: 0.003736067073212487,
        told_extra_s: 0.007,
        stall: None,
        seed: 1,
    };
    if let Err(e) = drive_plan(&config(), StrategyName::Adaptive, &plan, &timing) {
        panic!("{e}");
    }
}

/// A console that starts while a gripper is still on its way (a session
/// before it had just told it to release) counts that change as the last:
/// the drive does not tell it to clamp again within a release time of when
/// it was first seen releasing, whichever cart leads, at rest or jogging.
#[test]
fn a_gripper_releasing_at_start_is_not_clamped_again_within_its_release_time() {
    let config = config();
    let period = config.control_period_s();
    let dwell_s = config
        .gripper_clamp_time_s()
        .min(config.gripper_release_time_s());
    for strategy in [StrategyName::Adaptive, StrategyName::Paper] {
        for releasing in CartId::ALL {
            for intent in [Intent::velocity(0.0, 0.0), Intent::velocity(8.0, 0.0)] {
                let mut robot = SimRobot::from_config(&config);
                robot.set_gripper(releasing, GripCommand::Release, 0.6);
                let mut drive = Drive::with_strategy(&config, strategy);
                let mut t = 0.0;
                while t < 2.0 * dwell_s {
                    let o = drive.step(&intent, &robot.telemetry());
                    if o.setpoint.carts[releasing].grip == GripCommand::Clamp {
                        assert!(
                            t >= dwell_s - 1e-9,
                            "{strategy:?}, cart {releasing} releasing at start, {intent:?}: told to clamp after {:.0} ms",
                            t * 1e3
                        );
                        break;
                    }
                    robot.step(&o.setpoint, period);
                    t += period;
                }
            }
        }
    }
}
