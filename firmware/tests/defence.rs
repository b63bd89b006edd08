//! The firmware as the last line of defence (`assets/PROTOCOL.md`,
//! "Refusals", "Referencing", "Timing and the watchdog"): a host, buggy or
//! hostile, sends well-formed frames; a model of the four Tics moves the
//! carts. Every test watches what the robot does (the drivers' commands,
//! the valves, the carts the model moves), never what a host is told.

// Carts and axes index parallel arrays (`[cart][axis]`, the wire's order).
#![allow(clippy::needless_range_loop)]

use proptest::prelude::*;
use roboevi_firmware::machine::{
    ALIKE, END_MARGIN, FLAG_HOMING_ACTIVE, FLAG_POSITION_UNCERTAIN, HOMING_TIME_LIMIT_MS,
    LIMIT_SLACK,
};
use roboevi_firmware::{CycleOutput, DriverCommand, Firmware, Identity, ROBOEVI, TicReading};
use roboevi_protocol::{Decoder, Message, WireAxis, WireCart, reference, refusal, state};

const MS: u64 = 1000;
/// The instrument's limits the host tells at the arm (mm/s, deg/s).
const LIMITS: [f32; 2] = [19.0, 52.0];
/// The Tics' homing speed (mm/s, deg/s): a Tic setting, as on the roboEVI.
const HOMING_SPEED: [f64; 2] = [5.0, 10.0];
/// The model's time step within a cycle, s.
const SUB_S: f64 = 0.000_1;

fn id() -> Identity {
    Identity::roboevi(ROBOEVI)
}

fn vel(v: f32) -> WireAxis {
    WireAxis {
        position_mode: false,
        value: v,
    }
}

fn pos(x: f32) -> WireAxis {
    WireAxis {
        position_mode: true,
        value: x,
    }
}

fn cart(trans: WireAxis, rot: WireAxis, clamp: bool) -> WireCart {
    WireCart { trans, rot, clamp }
}

/// Translation at `v` mm/s, rotation still.
fn at(v: f32, clamp: bool) -> WireCart {
    cart(vel(v), vel(0.0), clamp)
}

fn telemetry(out: &CycleOutput) -> Message {
    let mut m = None;
    Decoder::new().feed(&out.telemetry, |x| m = Some(x));
    m.expect("a telemetry frame")
}

/// One Tic and the axis it drives, in microsteps: where the axis really
/// is (0 at its limit switch), what the Tic counts, and what it does.
#[derive(Clone, Copy, Debug)]
struct TicModel {
    /// The axis's real place, microsteps from its switch.
    at: f64,
    /// microsteps/s.
    v: f64,
    /// The real place minus the count.
    offset: f64,
    uncertain: bool,
    homing: bool,
    command: DriverCommand,
    /// The hard ends, microsteps from the switch; `None`: the motor turns
    /// without moving the axis to any end (a broken coupling).
    ends: Option<(f64, f64)>,
    /// The switch opens when the axis reaches it.
    switch_works: bool,
    top: f64,
    accel: f64,
    homing_speed: f64,
    /// Answers on its bus.
    answers: bool,
}

impl TicModel {
    /// Axis `a` at home, its count from the switch, certain: referenced.
    fn at_home(a: usize) -> Self {
        let u = id().units(a);
        let home = f64::from(id().home_steps(a));
        let half = f64::from(u.stroke * u.microsteps) / 2.0;
        TicModel {
            at: home,
            v: 0.0,
            offset: 0.0,
            uncertain: false,
            homing: false,
            command: DriverCommand::Velocity(0),
            ends: Some((home - half, home + half)),
            switch_works: true,
            top: f64::from(u.top_speed * u.microsteps),
            accel: f64::from(u.acceleration * u.microsteps),
            homing_speed: HOMING_SPEED[a] * f64::from(u.microsteps),
            answers: true,
        }
    }

    fn reading(&self) -> Option<TicReading> {
        let mut flags = 0;
        if self.uncertain {
            flags |= FLAG_POSITION_UNCERTAIN;
        }
        if self.homing {
            flags |= FLAG_HOMING_ACTIVE;
        }
        self.answers.then(|| TicReading {
            position: (self.at - self.offset).round() as i32,
            velocity: (self.v * 10_000.0).round() as i32,
            error_status: 0,
            misc_flags: flags,
        })
    }

    /// What the Tic makes of a command, as it arrives.
    fn tell(&mut self, command: DriverCommand) {
        if !self.answers {
            // Its bus is down: it runs on what it was told.
            return;
        }
        match command {
            DriverCommand::Homing => return,
            DriverCommand::GoHomeReverse => self.homing = true,
            DriverCommand::Halt => {
                self.v = 0.0;
                self.uncertain = true;
                self.homing = false;
            }
            _ => self.homing = false,
        }
        self.command = command;
    }

    /// `dt` of motion: velocity mode ramps at the acceleration limit,
    /// position mode runs at the top speed and brakes onto its target.
    fn advance(&mut self, dt: f64) {
        let desired = if self.homing {
            // Towards the switch; once on it (behind its place), away from
            // it until it opens.
            if self.switch_works && self.at <= 0.0 {
                self.homing_speed
            } else {
                -self.homing_speed
            }
        } else {
            match self.command {
                DriverCommand::Velocity(s) => (f64::from(s) / 10_000.0).clamp(-self.top, self.top),
                DriverCommand::Position(p) => {
                    // The braking profile onto the target, as it will be
                    // after this step's motion (a Tic plans it exactly).
                    let d = f64::from(p) + self.offset - self.at;
                    let left = (d.abs() - (self.v.abs() + self.accel * dt) * dt).max(0.0);
                    d.signum() * (2.0 * self.accel * left).sqrt().min(self.top)
                }
                _ => 0.0,
            }
        };
        let (before, v_before) = (self.at, self.v);
        let dv = (desired - self.v).clamp(-self.accel * dt, self.accel * dt);
        self.v += dv;
        self.at += self.v * dt;
        if let DriverCommand::Position(p) = self.command {
            let target = f64::from(p) + self.offset;
            // A Tic plans its braking onto the target exactly: reaching it
            // on that plan, it stops there (one coming too fast overshoots).
            let on_plan = v_before.abs()
                <= (2.0 * self.accel * (target - before).abs()).sqrt() + 2.0 * self.accel * dt;
            if !self.homing && (before - target).signum() != (self.at - target).signum() && on_plan
            {
                self.at = target;
                self.v = 0.0;
            }
        }
        if self.homing && self.switch_works && before <= 0.0 && self.at > 0.0 {
            // Section 5.6: where the switch opens the Tic counts 0, certain.
            self.at = 0.0;
            self.v = 0.0;
            self.offset = 0.0;
            self.uncertain = false;
            self.homing = false;
            self.command = DriverCommand::Velocity(0);
        }
        if let Some((rear, front)) = self.ends
            && !(rear..=front).contains(&self.at)
        {
            // A hard end: the motor stalls, steps are lost.
            self.offset += self.at.clamp(rear, front) - self.at;
            self.at = self.at.clamp(rear, front);
            self.v = 0.0;
        }
    }
}

/// What a run saw the carts do, as the model moved them.
#[derive(Clone, Copy, Debug, Default)]
struct Seen {
    /// Both carts engaged: their velocities' largest difference, per axis
    /// (mm/s, deg/s), and how far apart they moved (mm, deg).
    engaged_apart_v: [f64; 2],
    engaged_apart_x: [f64; 2],
    /// An engaged cart's fastest, per axis.
    engaged_fastest: [f64; 2],
    /// A referenced axis's farthest from home, per axis (mm, deg).
    farthest: [f64; 2],
    /// Times the last fully clamped gripper opened outside an exchange, or
    /// while a cart moved.
    opened_unsafely: u32,
    /// Cycles with both valves open while no exchange was in force.
    open_without_exchange: u32,
}

struct Rig {
    fw: Firmware,
    tics: [[TicModel; 2]; 2],
    t_us: u64,
    seq: u32,
    cycle_us: u64,
    seen: Seen,
    /// Where each cart's axes were when both last became engaged.
    engaged_from: Option<[[f64; 2]; 2]>,
    last_clamp: [bool; 2],
    outputs: Vec<CycleOutput>,
}

impl Rig {
    /// Both carts at home, referenced, both grippers clamped, armed with
    /// the instrument's limits; a `cycle_ms` cycle.
    fn new(cycle_ms: u16) -> Self {
        let mut identity = id();
        identity.cycle_ms = cycle_ms;
        let fw = Firmware::boot(identity, 7, 0);
        Self::with(
            fw,
            [[TicModel::at_home(0), TicModel::at_home(1)]; 2],
            cycle_ms,
        )
    }

    fn with(fw: Firmware, tics: [[TicModel; 2]; 2], cycle_ms: u16) -> Self {
        let last_clamp = fw.valves();
        let mut rig = Rig {
            fw,
            tics,
            t_us: 0,
            seq: 1,
            cycle_us: u64::from(cycle_ms) * MS,
            seen: Seen::default(),
            engaged_from: None,
            last_clamp,
            outputs: Vec::new(),
        };
        rig.cycle();
        rig.arm(LIMITS);
        rig
    }

    fn arm(&mut self, limits: [f32; 2]) {
        let arm = Message::Arm {
            seq: self.seq,
            instrument_mm_s: limits[0],
            instrument_deg_s: limits[1],
        };
        self.fw.receive(&arm.encode(), self.t_us, |_| {});
    }

    /// A setpoint now, with a lifetime of `ttl_ms`.
    fn send_ttl(&mut self, carts: [WireCart; 2], exchange: bool, ttl_ms: u16) {
        let m = Message::Setpoint {
            seq: self.seq,
            ttl_ms,
            enable: true,
            exchange,
            carts,
        };
        self.seq += 1;
        self.fw.receive(&m.encode(), self.t_us, |_| {});
    }

    fn send(&mut self, carts: [WireCart; 2]) {
        self.send_ttl(carts, false, 10);
    }

    /// One setpoint, then one cycle.
    fn step(&mut self, carts: [WireCart; 2]) -> CycleOutput {
        self.send(carts);
        self.cycle()
    }

    /// Cart `c`'s axis `a` from home (mm, deg), where it really is.
    fn place(&self, c: usize, a: usize) -> f64 {
        let u = id().units(a);
        (self.tics[c][a].at - f64::from(id().home_steps(a))) / f64::from(u.microsteps)
    }

    fn speed(&self, c: usize, a: usize) -> f64 {
        self.tics[c][a].v / f64::from(id().units(a).microsteps)
    }

    /// The cycle due now, then the Tics on its commands until the next.
    fn cycle(&mut self) -> CycleOutput {
        let readings = [0, 1].map(|c| [0, 1].map(|a| self.tics[c][a].reading()));
        let out = self.fw.cycle(self.t_us, &readings);
        for c in 0..2 {
            for a in 0..2 {
                self.tics[c][a].tell(out.drivers[c][a]);
            }
        }
        self.watch_valves(&out);
        let subs = (self.cycle_us as f64 / 1e6 / SUB_S).round() as u64;
        for k in 1..=subs {
            for tic in self.tics.iter_mut().flatten() {
                tic.advance(SUB_S);
            }
            self.watch(self.t_us + k * self.cycle_us / subs);
        }
        self.t_us += self.cycle_us;
        self.outputs.push(out);
        out
    }

    fn watch_valves(&mut self, out: &CycleOutput) {
        let still = (0..2).all(|c| (0..2).all(|a| self.speed(c, a) == 0.0));
        let held_before = self.last_clamp.iter().any(|&v| v);
        if held_before && out.clamp == [false, false] && !(self.fw.exchange() && still) {
            self.seen.opened_unsafely += 1;
        }
        if out.clamp == [false, false] && !self.fw.exchange() {
            self.seen.open_without_exchange += 1;
        }
        self.last_clamp = out.clamp;
    }

    fn watch(&mut self, now_us: u64) {
        let engaged = (0..2).all(|c| self.fw.grip(c, now_us) != 0);
        let places = [0, 1].map(|c| [0, 1].map(|a| self.place(c, a)));
        if engaged {
            let from = *self.engaged_from.get_or_insert(places);
            for a in 0..2 {
                let dv = (self.speed(0, a) - self.speed(1, a)).abs();
                let s = &mut self.seen;
                s.engaged_apart_v[a] = s.engaged_apart_v[a].max(dv);
                let moved = |c: usize| places[c][a] - from[c][a];
                s.engaged_apart_x[a] = s.engaged_apart_x[a].max((moved(0) - moved(1)).abs());
            }
        } else {
            self.engaged_from = None;
        }
        for c in 0..2 {
            let referenced = self.fw.reference(c) == reference::REFERENCED;
            for a in 0..2 {
                if self.fw.grip(c, now_us) != 0 {
                    let v = self.speed(c, a).abs();
                    let s = &mut self.seen;
                    s.engaged_fastest[a] = s.engaged_fastest[a].max(v);
                }
                if referenced {
                    let s = &mut self.seen;
                    s.farthest[a] = s.farthest[a].max(places[c][a].abs());
                }
            }
        }
    }

    /// Cart B released, both at rest: the follower's state between
    /// handovers.
    fn b_released(cycle_ms: u16) -> Self {
        let mut rig = Rig::new(cycle_ms);
        for _ in 0..(80 / cycle_ms) {
            rig.step([at(0.0, true), at(0.0, false)]);
        }
        assert_eq!(rig.fw.grip(1, rig.t_us), 0, "B released");
        rig
    }
}

/// F1: both carts clamped, cart A held in position mode where it stands
/// while cart B is told 10 mm/s and 10 deg/s, every 5 ms for 1 s. Every
/// such setpoint is refused, and the carts never move apart.
#[test]
fn a_position_hold_beside_a_velocity_is_two_engaged_carts_apart() {
    let mut rig = Rig::new(5);
    let mut none_applied = rig.fw.applied_seq();
    for _ in 0..200 {
        if rig.fw.state() != state::ARMED {
            // Only refused setpoints: the watchdog trips; this host re-arms.
            rig.arm(LIMITS);
            none_applied = rig.fw.applied_seq();
        }
        rig.step([
            cart(pos(0.0), pos(0.0), true),
            cart(vel(10.0), vel(10.0), true),
        ]);
        assert_eq!(rig.fw.applied_seq(), none_applied, "none applied");
    }
    let (refused, why) = rig.fw.refused();
    assert!(
        refused >= 180 && why == refusal::CARTS_APART,
        "{refused} {why}"
    );
    assert!(rig.seen.engaged_apart_x[0] < 1e-3, "{:?}", rig.seen);
    assert!(rig.seen.engaged_apart_x[1] < 1e-2, "{:?}", rig.seen);
    // Both carts in position mode to the same far target: a joint move at
    // the top speed is refused too, as a move faster than the instrument.
    rig.step([
        cart(pos(5.0), pos(0.0), true),
        cart(pos(5.0), pos(0.0), true),
    ]);
    assert_eq!(rig.fw.refused(), (refused + 1, refusal::INSTRUMENT_LIMIT));
    assert!(rig.place(0, 0).abs() < 1e-3 && rig.place(1, 0).abs() < 1e-3);
}

/// F2: B clamps and, in the same setpoint, is sent 5 mm / 20 deg away in
/// position mode with the longest lifetime; the host then says nothing.
/// Refused: B never drags the instrument that A holds still.
#[test]
fn a_clamp_sent_with_the_clamping_carts_own_move_is_refused() {
    let mut rig = Rig::b_released(5);
    rig.send_ttl([at(0.0, true), cart(pos(5.0), pos(20.0), true)], false, 50);
    for _ in 0..9 {
        rig.cycle();
    }
    assert_eq!(rig.fw.refused(), (1, refusal::CARTS_APART));
    assert_eq!(rig.fw.valves(), [true, false], "B never clamped");
    assert!(rig.place(1, 0).abs() < 1e-6 && rig.place(1, 1).abs() < 1e-6);
}

/// F3: the instrument's limits hold below the host: a clamped cart told
/// 100 mm/s, or sent 8.7 mm in position mode, is refused; at the limit it
/// runs; armed without limits it may only rest.
#[test]
fn an_engaged_cart_moves_no_faster_than_the_instruments_limits() {
    let mut rig = Rig::b_released(5);
    rig.step([at(100.0, true), at(0.0, false)]);
    assert_eq!(rig.fw.refused(), (1, refusal::INSTRUMENT_LIMIT));
    rig.step([cart(pos(8.7), pos(0.0), true), at(0.0, false)]);
    assert_eq!(rig.fw.refused(), (2, refusal::INSTRUMENT_LIMIT));
    rig.step([cart(vel(0.0), vel(60.0), true), at(0.0, false)]);
    assert_eq!(rig.fw.refused(), (3, refusal::INSTRUMENT_LIMIT));
    for _ in 0..40 {
        rig.step([cart(vel(19.0), vel(-52.0), true), at(0.0, false)]);
    }
    assert_eq!(rig.fw.refused().0, 3, "at the limits: taken");
    assert!((rig.speed(0, 0) - 19.0).abs() < 0.01 && (rig.speed(0, 1) + 52.0).abs() < 0.01);
    // A released cart is not the instrument's: its return may be fast.
    for _ in 0..10 {
        rig.step([at(0.0, true), at(-100.0, false)]);
    }
    assert_eq!(rig.fw.refused().0, 3);
    assert!(rig.seen.engaged_fastest[0] <= 19.0 * (1.0 + f64::from(LIMIT_SLACK)));
    // No limits told (not a number): an engaged cart only rests.
    let mut rig = Rig::b_released(5);
    rig.arm([f32::NAN, 0.0]);
    rig.step([at(1.0, true), at(0.0, false)]);
    assert_eq!(rig.fw.refused(), (1, refusal::INSTRUMENT_LIMIT));
    rig.step([at(0.0, true), at(0.0, false)]);
    assert_eq!(rig.fw.refused().0, 1, "rest is taken");
}

/// F4: the exchange bit alone opens nothing while a cart moves; at rest it
/// opens both; with both open, a setpoint without it is refused unless it
/// clamps one.
#[test]
fn the_exchange_bit_opens_the_last_gripper_only_at_rest() {
    let mut rig = Rig::b_released(5);
    for _ in 0..10 {
        rig.step([at(10.0, true), at(10.0, false)]);
    }
    rig.send_ttl([at(10.0, false), at(10.0, false)], true, 10);
    let out = rig.cycle();
    assert_eq!(rig.fw.refused(), (1, refusal::EXCHANGE_AT_SPEED));
    assert_eq!(out.clamp, [true, false]);
    // Told to rest with the bit (both open): refused while they still move.
    rig.send_ttl([at(0.0, false), at(0.0, false)], true, 10);
    assert_eq!(rig.fw.refused(), (2, refusal::EXCHANGE_AT_SPEED));
    for _ in 0..10 {
        rig.step([at(0.0, true), at(0.0, false)]);
    }
    for _ in 0..12 {
        rig.send_ttl([at(0.0, false), at(0.0, false)], true, 10);
        rig.cycle();
    }
    assert_eq!(rig.fw.refused().0, 2, "at rest: taken");
    assert_eq!(rig.fw.valves(), [false, false]);
    assert!(rig.fw.exchange());
    // Both open: moving them needs no bit... but every setpoint without
    // it is refused unless it clamps a gripper.
    rig.step([at(0.0, false), at(0.0, false)]);
    assert_eq!(rig.fw.refused(), (3, refusal::NO_GRIP));
    rig.send_ttl([at(3.0, false), at(0.0, false)], true, 10);
    assert_eq!(rig.fw.refused(), (4, refusal::EXCHANGE_AT_SPEED));
    rig.step([at(0.0, true), at(0.0, false)]);
    assert_eq!(rig.fw.refused().0, 4, "a clamp at rest is taken");
    assert_eq!(rig.fw.valves(), [true, false]);
    assert_eq!(rig.seen.opened_unsafely, 0);
    assert_eq!(rig.seen.open_without_exchange, 0);
}

/// F5: a Tic that resets mid-session (count 0, position uncertain) makes
/// its cart not referenced: its axes hold, and so does the other engaged
/// cart; telemetry says so.
#[test]
fn a_driver_that_loses_its_count_loses_the_carts_reference() {
    let mut rig = Rig::new(5);
    for _ in 0..40 {
        rig.step([at(10.0, true), at(10.0, true)]);
    }
    let tic = &mut rig.tics[0][0];
    tic.offset = tic.at;
    tic.uncertain = true;
    let out = rig.cycle();
    assert_eq!(rig.fw.reference(0), reference::UNREFERENCED);
    let Message::Telemetry { carts, .. } = telemetry(&out) else {
        unreachable!()
    };
    assert_eq!(carts[0].reference, reference::UNREFERENCED);
    assert_eq!(out.drivers[0][0], DriverCommand::Velocity(0));
    assert_eq!(
        out.drivers[1][0],
        DriverCommand::Velocity(0),
        "B holds with A"
    );
    for _ in 0..20 {
        rig.step([at(10.0, true), at(10.0, true)]);
    }
    assert!(rig.speed(0, 0).abs() < 1e-9 && rig.speed(1, 0).abs() < 1e-9);
    assert!(rig.seen.engaged_apart_v[0] <= f64::from(ALIKE[0]));
}

/// F6: no axis passes its margin, at every cycle from 1 to 10 ms, from any
/// place and speed, whatever velocity or position the host asks each cycle.
#[test]
fn stroke_keeping_holds_every_axis_inside_its_margin() {
    proptest!(ProptestConfig::with_cases(64), |(
        cycle_ms in 1u16..=10,
        start in -8.0f32..8.0,
        asks in proptest::collection::vec((any::<bool>(), -1000.0f32..1000.0, -10.0f32..10.0), 20..120),
    )| {
        let mut rig = Rig::b_released(cycle_ms);
        rig.tics[1][0].at += f64::from(start * 400.0);
        rig.tics[1][1].at += f64::from(start * 4.0 * 35.5556);
        for (position, v, x) in asks {
            let trans = if position { pos(x) } else { vel(v) };
            let rot = if position { pos(x * 4.0) } else { vel(v * 2.0) };
            rig.step([at(0.0, true), cart(trans, rot, false)]);
        }
        for a in 0..2 {
            let u = id().units(a);
            let end = f64::from(0.5 * u.stroke - END_MARGIN[a]);
            // Whole steps: the count is the axis's place.
            let step = 1.0 / f64::from(u.microsteps);
            prop_assert!(rig.seen.farthest[a] <= end + step * 0.01,
                "axis {a}: {} past {end} at a {cycle_ms} ms cycle", rig.seen.farthest[a]);
        }
    });
}

/// F7: a clamp while a driver does not answer is refused: the lost
/// driver's last reading says nothing of what its motor does now.
#[test]
fn a_grip_change_while_a_driver_does_not_answer_is_refused() {
    let mut rig = Rig::b_released(5);
    for _ in 0..20 {
        rig.step([at(10.0, true), at(10.0, false)]);
    }
    rig.tics[1][1].answers = false;
    rig.step([at(10.0, true), at(10.0, false)]);
    rig.send([at(10.0, true), at(10.0, true)]);
    assert_eq!(rig.fw.refused(), (1, refusal::DRIVER_UNKNOWN));
    assert_eq!(rig.cycle().clamp, [true, false]);
}

/// F8: a firmware that restarts with its valves kept, while the released
/// follower still runs on its last command at 100 mm/s: no gripper closes
/// on it; the first clamp is taken once every driver was seen at rest.
#[test]
fn a_restart_never_clamps_a_cart_that_moves() {
    let mut tics = [[TicModel::at_home(0), TicModel::at_home(1)]; 2];
    tics[1][0].v = -100.0 * 400.0;
    tics[1][0].command = DriverCommand::Velocity(-100 * 400 * 10_000);
    let fw = Firmware::boot_with_valves(id(), 9, 0, [true, false]);
    let mut rig = Rig::with(fw, tics, 5);
    assert_eq!(rig.outputs[0].clamp, [true, false], "valves as they were");
    assert_eq!(
        rig.outputs[0].drivers,
        [[DriverCommand::Velocity(0); 2]; 2],
        "every driver told to rest at the first cycle"
    );
    rig.step([at(0.0, true), at(0.0, true)]);
    assert_eq!(rig.fw.refused(), (1, refusal::GRIP_AT_SPEED));
    assert_eq!(rig.fw.valves(), [true, false]);
    for _ in 0..30 {
        rig.step([at(0.0, true), at(0.0, false)]);
    }
    rig.step([at(0.0, true), at(0.0, true)]);
    assert_eq!(rig.fw.refused().0, 1, "at rest: the clamp is taken");
    assert_eq!(rig.fw.valves(), [true, true]);
    // Even carts that move alike (a handover under way when it restarted):
    // nothing clamps before every driver was seen at rest.
    let mut tics = [[TicModel::at_home(0), TicModel::at_home(1)]; 2];
    for cart in &mut tics {
        cart[0].v = 10.0 * 400.0;
        cart[0].command = DriverCommand::Velocity(10 * 400 * 10_000);
    }
    let fw = Firmware::boot_with_valves(id(), 10, 0, [true, false]);
    let mut rig = Rig::with(fw, tics, 5);
    rig.step([at(10.0, true), at(10.0, true)]);
    assert_eq!(rig.fw.refused(), (1, refusal::GRIP_AT_SPEED));
    assert_eq!(rig.fw.valves(), [true, false]);
}

/// A clamp judged on the last cycle's readings is judged again on the
/// cycle's own before its valve switches: the follower, alike at the last
/// reading, has been braking since (told to return), so it clamps only
/// once it moves with the leader again.
#[test]
fn a_valve_switches_only_on_the_cycles_own_readings() {
    let mut rig = Rig::b_released(5);
    for _ in 0..20 {
        rig.step([at(10.0, true), at(10.0, false)]);
    }
    // Told to return, then, before the next cycle, to clamp at 10 mm/s.
    rig.send([at(10.0, true), at(-100.0, false)]);
    rig.cycle();
    rig.send([at(10.0, true), at(10.0, true)]);
    assert_eq!(rig.fw.refused().0, 0, "alike at the last reading");
    let out = rig.cycle();
    assert_eq!(out.clamp, [true, false], "5 mm/s behind now: it waits");
    for _ in 0..5 {
        rig.step([at(10.0, true), at(10.0, true)]);
    }
    assert_eq!(rig.fw.valves(), [true, true], "clamped once alike");
    assert!(
        rig.seen.engaged_apart_v[0] <= f64::from(ALIKE[0]),
        "{:?}",
        rig.seen
    );
}

/// Drives cart B's referencing to its end, setpoints resting throughout;
/// returns the cycles' outputs from the `reference` on.
fn reference_b(rig: &mut Rig, seconds: f64) -> Vec<CycleOutput> {
    rig.fw
        .receive(&Message::Reference { cart: 1 }.encode(), rig.t_us, |_| {});
    let mut outs = Vec::new();
    let cycles = (seconds * 1e6 / rig.cycle_us as f64) as usize;
    for _ in 0..cycles {
        outs.push(rig.step([at(0.0, true), at(0.0, false)]));
        if rig.fw.reference(1) != reference::REFERENCING {
            break;
        }
    }
    outs
}

/// F9: after referencing, a cart does not run what it was told before the
/// `reference`: every setpoint since said rest.
#[test]
fn a_command_from_before_referencing_never_resumes_after_it() {
    let mut rig = Rig::b_released(5);
    for _ in 0..5 {
        rig.step([at(0.0, true), at(5.0, false)]);
    }
    let outs = reference_b(&mut rig, 30.0);
    assert_eq!(rig.fw.reference(1), reference::REFERENCED);
    let home = [0, 1].map(|a| DriverCommand::Position(id().home_steps(a)));
    assert_eq!(outs[outs.len() - 2].drivers[1], home, "centring");
    // Its first referenced cycle, and the next: at rest, as every
    // setpoint since the `reference` said.
    assert_eq!(
        outs[outs.len() - 1].drivers[1],
        [DriverCommand::Velocity(0); 2]
    );
    let out = rig.step([at(0.0, true), at(0.0, false)]);
    assert_eq!(out.drivers[1], [DriverCommand::Velocity(0); 2]);
    assert!(rig.place(1, 0).abs() < 1e-3 && rig.place(1, 1).abs() < 0.03);
}

/// F16: the MCU restarts during referencing and the Tics' homing finished
/// meanwhile (count 0 at the switch, certain): the cart is referenced where
/// it really stands, at the switch, never at the centre.
#[test]
fn a_restart_in_mid_referencing_takes_the_switch_for_the_switch() {
    let mut tics = [[TicModel::at_home(0), TicModel::at_home(1)]; 2];
    for tic in &mut tics[1] {
        tic.at = 0.0;
    }
    let fw = Firmware::boot_with_valves(id(), 3, 0, [true, false]);
    let rig = Rig::with(fw, tics, 5);
    let Message::Telemetry { carts, .. } = telemetry(&rig.outputs[0]) else {
        unreachable!()
    };
    assert_eq!(carts[1].reference, reference::REFERENCED);
    assert!(
        (carts[1].trans_mm + 7.75).abs() < 1e-3,
        "{}",
        carts[1].trans_mm
    );
    assert!(
        (carts[1].rot_deg + 36.2).abs() < 0.03,
        "{}",
        carts[1].rot_deg
    );
}

/// Referencing has a limit: a switch that never opens stops the homing at
/// its time limit (the cart stalled at its end), and a motor that turns
/// without an end stops at its travel limit; the Tics are halted, the cart
/// reports failed and holds; a new `reference` starts again.
#[test]
fn a_homing_that_never_finds_its_switch_stops_at_its_limits() {
    let mut rig = Rig::b_released(5);
    for tic in &mut rig.tics[1] {
        tic.switch_works = false;
    }
    let outs = reference_b(&mut rig, 20.0);
    assert_eq!(rig.fw.reference(1), reference::FAILED);
    let took_ms = outs.len() as u64 * 5;
    assert!(
        took_ms <= u64::from(HOMING_TIME_LIMIT_MS[0]) + 10,
        "stopped after {took_ms} ms"
    );
    assert_eq!(outs.last().unwrap().drivers[1], [DriverCommand::Halt; 2]);
    let out = rig.step([at(0.0, true), at(3.0, false)]);
    assert_eq!(out.drivers[1], [DriverCommand::Velocity(0); 2], "holds");
    let Message::Telemetry { carts, .. } = telemetry(&out) else {
        unreachable!()
    };
    assert_eq!(carts[1].reference, reference::FAILED);
    // With the switch mended, referencing again succeeds.
    for tic in &mut rig.tics[1] {
        tic.switch_works = true;
    }
    reference_b(&mut rig, 30.0);
    assert_eq!(rig.fw.reference(1), reference::REFERENCED);

    let mut rig = Rig::b_released(5);
    for tic in &mut rig.tics[1] {
        tic.switch_works = false;
        tic.ends = None;
    }
    let outs = reference_b(&mut rig, 20.0);
    assert_eq!(rig.fw.reference(1), reference::FAILED);
    let took_s = outs.len() as f64 * 0.005;
    // 17.5 mm at 5 mm/s: past the stroke after 3.5 s, well before 8 s.
    assert!((3.5..4.0).contains(&took_s), "stopped after {took_s} s");
}

/// F10: the watchdog is checked when a setpoint arrives, not only at a
/// cycle: a setpoint 54 ms after the last, before the next cycle, finds it
/// tripped and is not applied.
#[test]
fn a_setpoint_after_the_watchdogs_time_does_not_feed_it() {
    let mut rig = Rig::new(5);
    rig.step([at(5.0, true), at(5.0, true)]);
    let applied = rig.fw.applied_seq();
    rig.t_us += 54 * MS;
    rig.send([at(5.0, true), at(5.0, true)]);
    assert_eq!(rig.fw.state(), state::WATCHDOG);
    assert_eq!(rig.fw.watchdog_trips(), 1);
    assert_eq!(rig.fw.applied_seq(), applied);
}

/// A frame the board could not write at once is counted in telemetry.
#[test]
fn frames_the_port_could_not_take_are_counted() {
    let mut rig = Rig::new(5);
    for _ in 0..3 {
        rig.fw.frame_unsent();
    }
    let Message::Telemetry { unsent_frames, .. } = telemetry(&rig.cycle()) else {
        unreachable!()
    };
    assert_eq!(unsent_frames, 3);
}

/// One random well-formed command of a host that may be anything.
#[derive(Clone, Debug)]
enum Host {
    Setpoint {
        carts: [WireCart; 2],
        exchange: bool,
        ttl_ms: u16,
    },
    Silence,
    Disable,
    Arm,
    Reference(u8),
}

fn wire_axis() -> impl Strategy<Value = WireAxis> {
    prop_oneof![
        4 => (-60.0f32..60.0).prop_map(vel),
        1 => (-200.0f32..200.0).prop_map(vel),
        1 => (-10.0f32..10.0).prop_map(pos),
        1 => Just(vel(f32::NAN)),
    ]
}

fn host() -> impl Strategy<Value = Host> {
    let wire_cart = || {
        (wire_axis(), wire_axis(), any::<bool>()).prop_map(|(trans, rot, clamp)| WireCart {
            trans,
            rot,
            clamp,
        })
    };
    prop_oneof![
        30 => ([wire_cart(), wire_cart()], proptest::bool::weighted(0.2), 1u16..=50)
            .prop_map(|(carts, exchange, ttl_ms)| Host::Setpoint { carts, exchange, ttl_ms }),
        4 => Just(Host::Silence),
        1 => Just(Host::Disable),
        2 => Just(Host::Arm),
        1 => (0u8..3).prop_map(Host::Reference),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Whatever a host sends, as the carts really move: two engaged carts
    /// never move unlike each other, an engaged cart never exceeds the
    /// instrument's limits, no gripper opens outside an exchange at rest,
    /// and no axis passes its margin.
    #[test]
    fn no_host_can_strain_drop_or_rush_the_instrument(
        cycle_ms in 1u16..=10,
        commands in proptest::collection::vec((host(), 1usize..4), 10..160),
    ) {
        let mut rig = Rig::new(cycle_ms);
        for (command, cycles) in commands {
            match command {
                Host::Setpoint { carts, exchange, ttl_ms } => rig.send_ttl(carts, exchange, ttl_ms),
                Host::Silence => {}
                Host::Disable => {
                    let m = Message::Setpoint {
                        seq: rig.seq,
                        ttl_ms: 10,
                        enable: false,
                        exchange: false,
                        carts: [at(0.0, true); 2],
                    };
                    rig.seq += 1;
                    rig.fw.receive(&m.encode(), rig.t_us, |_| {});
                }
                Host::Arm => rig.arm(LIMITS),
                Host::Reference(c) => {
                    rig.fw.receive(&Message::Reference { cart: c }.encode(), rig.t_us, |_| {});
                }
            }
            for _ in 0..cycles {
                rig.cycle();
            }
        }
        let s = rig.seen;
        for a in 0..2 {
            let u = id().units(a);
            // Two clamped carts are let clamp alike within the host's fault
            // rule and then told the same: their difference never grows.
            prop_assert!(s.engaged_apart_v[a] <= f64::from(ALIKE[a]) + 1e-6, "{s:?}");
            prop_assert!(
                s.engaged_fastest[a] <= f64::from(LIMITS[a] * (1.0 + LIMIT_SLACK)) + 1e-6,
                "{s:?}"
            );
            let end = f64::from(0.5 * u.stroke - END_MARGIN[a]);
            prop_assert!(s.farthest[a] <= end + 0.01 / f64::from(u.microsteps), "{s:?}");
        }
        prop_assert_eq!(s.opened_unsafely, 0, "{:?}", s);
        prop_assert_eq!(s.open_without_exchange, 0, "{:?}", s);
    }
}

/// During referencing the firmware drives the homing cart itself: a host
/// that tells it to clamp (the instrument would be dragged the length of
/// the stroke) or to move is not heard for that cart.
#[test]
fn a_referencing_cart_ignores_its_grip_and_axis_fields() {
    let mut rig = Rig::b_released(5);
    rig.fw
        .receive(&Message::Reference { cart: 1 }.encode(), rig.t_us, |_| {});
    for _ in 0..100 {
        let out = rig.step([at(0.0, true), cart(vel(10.0), vel(30.0), true)]);
        assert_eq!(out.clamp, [true, false], "B's gripper stays released");
    }
    assert_eq!(rig.fw.reference(1), reference::REFERENCING);
    assert!(rig.speed(1, 0) < 0.0, "homing towards its switch");
    assert_eq!(rig.fw.refused().0, 0);
}

/// A Tic whose homing ends with its position still uncertain (a homing
/// that stopped short: "Halt and hold", an error) has not found its
/// switch: the axis is not taken as homed, and the cart is not referenced.
#[test]
fn a_homing_that_ends_uncertain_is_not_a_reference() {
    let mut rig = Rig::b_released(5);
    rig.fw
        .receive(&Message::Reference { cart: 1 }.encode(), rig.t_us, |_| {});
    for _ in 0..20 {
        rig.step([at(0.0, true), at(0.0, false)]);
    }
    // Both Tics stop homing on their own, uncertain, where they are.
    for tic in &mut rig.tics[1] {
        tic.homing = false;
        tic.uncertain = true;
        tic.v = 0.0;
        tic.command = DriverCommand::Velocity(0);
    }
    for _ in 0..200 {
        let out = rig.step([at(0.0, true), at(0.0, false)]);
        assert!(
            !out.drivers[1]
                .iter()
                .any(|d| matches!(d, DriverCommand::Position(_))),
            "centring on an uncertain count"
        );
    }
    assert_ne!(rig.fw.reference(1), reference::REFERENCED);
}

/// The air supply of a board with a sensor: lost while armed, every axis
/// brakes, the valves stay, and the firmware latches state 3; an arm while
/// it is still lost finds it so again; with the air back an arm resumes.
/// Without a sensor the telemetry says it is not monitored.
#[test]
fn a_lost_air_supply_stops_everything_until_an_arm_finds_it_back() {
    use roboevi_protocol::air;
    let mut identity = id();
    identity.air_sensor = true;
    let fw = Firmware::boot(identity, 4, 0);
    let mut rig = Rig::with(fw, [[TicModel::at_home(0), TicModel::at_home(1)]; 2], 5);
    for _ in 0..20 {
        rig.step([at(10.0, true), at(10.0, true)]);
    }
    rig.fw.air_supply(false);
    let out = rig.step([at(10.0, true), at(10.0, true)]);
    assert_eq!(rig.fw.state(), state::AIR_LOST);
    assert_eq!(out.drivers, [[DriverCommand::Velocity(0); 2]; 2]);
    assert_eq!(out.clamp, [true, true], "valves kept");
    let Message::Telemetry {
        air: a,
        state: s,
        carts,
        ..
    } = telemetry(&out)
    else {
        unreachable!()
    };
    assert_eq!((a, s), (air::LOST, state::AIR_LOST));
    // The membranes let go, whatever the valves: telemetry says so.
    assert_eq!((carts[0].grip, carts[1].grip), (3, 3), "releasing");
    for _ in 0..20 {
        rig.step([at(10.0, true), at(10.0, true)]);
    }
    assert!(rig.speed(0, 0).abs() < 1e-9 && rig.speed(1, 0).abs() < 1e-9);
    assert_eq!((rig.fw.grip(0, rig.t_us), rig.fw.grip(1, rig.t_us)), (0, 0));
    rig.arm(LIMITS);
    rig.step([at(10.0, true), at(10.0, true)]);
    assert_eq!(rig.fw.state(), state::AIR_LOST, "still lost");
    assert!(rig.speed(0, 0).abs() < 1e-9);
    rig.fw.air_supply(true);
    rig.step([at(10.0, true), at(10.0, true)]);
    assert_eq!(rig.fw.state(), state::AIR_LOST, "latched until an arm");
    assert_eq!(rig.fw.grip(0, rig.t_us), 1, "clamping again");
    rig.arm(LIMITS);
    for _ in 0..20 {
        rig.step([at(10.0, true), at(10.0, true)]);
    }
    assert_eq!(rig.fw.state(), state::ARMED);
    assert_eq!((rig.fw.grip(0, rig.t_us), rig.fw.grip(1, rig.t_us)), (2, 2));
    assert!((rig.speed(0, 0) - 10.0).abs() < 0.01);

    let mut rig = Rig::new(5);
    rig.fw.air_supply(false);
    let Message::Telemetry {
        air: a, state: s, ..
    } = telemetry(&rig.cycle())
    else {
        unreachable!()
    };
    assert_eq!((a, s), (air::NOT_MONITORED, state::ARMED), "no sensor");
}
