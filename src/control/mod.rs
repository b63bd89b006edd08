//! The control loop: every control period, read telemetry from the link,
//! turn the operator's command into an intent, run the drive, write the
//! setpoint. It keeps its own fixed period on its own thread, independent of
//! rendering; tests call `ControlLoop::tick` directly in virtual time.
//!
//! Motion needs a live command stream: every axis of an operator command
//! moves only until its own deadline, and a command older than
//! `COMMAND_TTL_S` halts the robot. A UI that stalls therefore stops the
//! instrument within one deadline, without any help from the UI.

mod command;
mod report;
mod seam;
mod thread;

pub use command::{AxisJog, COMMAND_TTL_S, OperatorCommand, Wiggle};
pub use report::{ControlReport, OperatingState, RemoteView, Timing};
pub use seam::ControlSeam;
pub use thread::{ControlThread, PANIC_HALT, StopLatch, keep_time};

use crate::config::Config;
use crate::config::InstrumentProfile;
use crate::drive::{Drive, DriveOutput, Intent};
pub use crate::link::Clock;
use crate::link::{Link, LinkError};
use crate::robot::{Axis, CartId, GripState, PerAxis, Telemetry};
use std::collections::VecDeque;

pub struct ControlLoop {
    drive: Drive,
    link: Box<dyn Link>,
    period_s: f64,
    last_tick_s: Option<f64>,
    /// Time of the first step.
    started_s: Option<f64>,
    /// Times of the steps over the last second, for the rate.
    tick_times: VecDeque<f64>,
    /// (time, period) of the steps over the last few seconds that no later
    /// step's period has exceeded (longest first): the front is the
    /// longest period of the window, found without a scan each step.
    worst: VecDeque<(f64, f64)>,
    last_telemetry: Option<Telemetry>,
    /// Per instrument: travel since it was first loaded (mm, deg), and the
    /// reading of its zero.
    instruments: Vec<(PerAxis<f64>, PerAxis<f64>)>,
    active: usize,
    zero_seq: u64,
    arm_seq: u64,
    inserted_seq: u64,
    profiles: Vec<InstrumentProfile>,
    ideal: PerAxis<f64>,
    /// Per axis, the jog seen last (its `since_s`), how much later than its
    /// press it started, and (exact jogs) the time the drive's shortfalls
    /// have cost it.
    jog_start: PerAxis<(f64, f64, f64)>,
    /// Per axis, during an exact jog: the command and the leader's told
    /// velocity each through the acceleration limit, as the instrument
    /// follows them (see `count_exact_loss`).
    exact_ramps: PerAxis<(f64, f64)>,
}

const WORST_WINDOW_S: f64 = 5.0;

/// An axis at `v0` told `target` for `dt`, at the acceleration limit `a`:
/// it moves towards the target at `a` until there, then holds it. Its mean
/// velocity over `dt`, and its velocity at the end.
fn follow(v0: f64, target: f64, a: f64, dt: f64) -> (f64, f64) {
    let dv = target - v0;
    let ramp_s = (dv.abs() / a).min(dt);
    let end = v0 + dv.signum() * a * ramp_s;
    let mean = (0.5 * (v0 + end) * ramp_s + end * (dt - ramp_s)) / dt;
    (mean, end)
}

/// Room for the steps of `window_s` at `period_s` and a margin (a loop
/// running up to twice as fast as configured), so that the windows never
/// grow in the steady state.
fn window_room(window_s: f64, period_s: f64) -> usize {
    (2.0 * window_s / period_s.max(1e-4)).ceil() as usize + 64
}

/// A copy of `q` with room for `room` (a plain clone has room for what it
/// holds only).
fn copy_with_room<T: Copy>(q: &VecDeque<T>, room: usize) -> VecDeque<T> {
    let mut c = VecDeque::with_capacity(room.max(q.len()));
    c.extend(q.iter().copied());
    c
}

impl ControlLoop {
    pub fn new(config: &Config, link: Box<dyn Link>) -> Self {
        let mut drive = Drive::new(config);
        drive.set_latency(link.latency_s());
        drive.set_setpoint_ttl(link.setpoint_ttl_s());
        ControlLoop {
            drive,
            link,
            period_s: config.control_period_s(),
            last_tick_s: None,
            started_s: None,
            tick_times: VecDeque::with_capacity(window_room(1.0, config.control_period_s())),
            worst: VecDeque::with_capacity(window_room(WORST_WINDOW_S, config.control_period_s())),
            last_telemetry: None,
            instruments: vec![
                (PerAxis::default(), PerAxis::default());
                config.instruments.len().max(1)
            ],
            active: 0,
            zero_seq: 0,
            arm_seq: 0,
            inserted_seq: 0,
            profiles: config.instruments.clone(),
            ideal: PerAxis::default(),
            jog_start: PerAxis::new((f64::NAN, 0.0, 0.0), (f64::NAN, 0.0, 0.0)),
            exact_ramps: PerAxis::new((0.0, 0.0), (0.0, 0.0)),
        }
    }

    /// The command with each jog's deadline moved by the delay between its
    /// press and the step that started it.
    /// (The ideal, the command for the drive): each jog's deadline moved by
    /// the delay between its press and the step that started it, and, for
    /// the drive, an exact jog's also by the time shortfalls cost it.
    fn started(
        &mut self,
        now_s: f64,
        command: &OperatorCommand,
    ) -> (OperatorCommand, OperatorCommand) {
        let (mut ideal, mut drive) = (*command, *command);
        for axis in Axis::ALL {
            let j = command.jog[axis];
            let (seen, delay, lost) = &mut self.jog_start[axis];
            if j.since_s != *seen {
                *seen = j.since_s;
                *delay = (now_s - j.since_s).clamp(0.0, self.period_s);
                *lost = 0.0;
                self.exact_ramps[axis] = (0.0, 0.0);
            }
            ideal.jog[axis].until_s += *delay;
            drive.jog[axis].until_s += *delay + if j.exact { *lost } else { 0.0 };
        }
        (ideal, drive)
    }

    /// Each axis's configured acceleration (axis units per second squared).
    pub fn acceleration(&self) -> PerAxis<f64> {
        self.drive.params().axes.map(|_, p| p.acceleration)
    }

    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// A copy in the same state, where the link can be copied (the
    /// simulator): tests branch one run into many from a common start.
    pub fn try_clone(&self) -> Option<ControlLoop> {
        Some(ControlLoop {
            drive: self.drive.clone(),
            link: self.link.try_clone()?,
            period_s: self.period_s,
            last_tick_s: self.last_tick_s,
            started_s: self.started_s,
            tick_times: copy_with_room(&self.tick_times, window_room(1.0, self.period_s)),
            worst: copy_with_room(&self.worst, window_room(WORST_WINDOW_S, self.period_s)),
            last_telemetry: self.last_telemetry,
            instruments: self.instruments.clone(),
            active: self.active,
            zero_seq: self.zero_seq,
            arm_seq: self.arm_seq,
            inserted_seq: self.inserted_seq,
            profiles: self.profiles.clone(),
            ideal: self.ideal,
            jog_start: self.jog_start,
            exact_ramps: self.exact_ramps,
        })
    }

    pub fn link_name(&self) -> String {
        self.link.name()
    }

    pub fn link(&self) -> &dyn Link {
        self.link.as_ref()
    }

    pub fn link_mut(&mut self) -> &mut dyn Link {
        self.link.as_mut()
    }

    /// The command within the loaded instrument's velocity limits, and
    /// translation kept inside its depth window (braking to stop at its ends).
    fn instrument_limits(&self, v: PerAxis<f64>) -> PerAxis<f64> {
        let Some(p) = self.profiles.get(self.active) else {
            return v;
        };
        let lim = PerAxis::new(p.velocity_limit_mm_s, p.velocity_limit_deg_s);
        let mut out = v.map(|a, x| x.clamp(-lim[a], lim[a]));
        let travel = self.instruments[self.active].0.trans;
        if let Some(max) = p.max_travel_mm() {
            let params = &self.drive.params().axes.trans;
            // The depth window as a stroke: centre and half-width.
            let (lo, hi) = (0.0, max);
            let half = 0.5 * (hi - lo);
            // Kept 0.2 mm inside: the envelope takes the command as applied at
            // once, the axis still brakes from its last velocity for a step.
            let window = crate::config::AxisParams {
                stroke: 2.0 * half,
                end_margin: 0.2,
                ..*params
            };
            out.trans = crate::drive::guard::envelope(
                out.trans,
                travel - (lo + half),
                &window,
                self.period_s,
            );
        }
        out
    }

    /// One control step at console time `now_s`.
    /// One control period: read telemetry, take in the operator's command,
    /// run the drive (with its guard) and write its setpoint, follow the
    /// instrument, report.
    pub fn tick(&mut self, now_s: f64, command: &OperatorCommand) -> ControlReport {
        let (rate_hz, worst_period_s) = self.count_period(now_s);
        let stale_command = now_s - command.issued_s > COMMAND_TTL_S;
        let (ideal_command, command) = self.started(now_s, command);
        self.take_in_instrument(&command);
        self.tell_link(&command);
        let (telemetry, link_error) = self.read_telemetry(now_s);
        // The delay the drive plans with is the link's as it is measured
        // now (a serial link's high round trip), never only the stated one.
        self.drive.set_latency(self.link.latency_s());
        // The ideal as of now, the telemetry's time: what the operator's
        // command has covered up to the period this tick begins.
        let ideal_now = self.ideal;
        let drive = match &telemetry {
            Some(tel) => {
                // A halted robot is only ever told to hold.
                let halt = command.halt || stale_command || link_error.is_some();
                Some(self.drive_and_write(now_s, &command, &ideal_command, tel, halt))
            }
            None => {
                // Nothing to decide on (no telemetry, or telemetry that
                // cannot be true): the robot is still told to rest, grips as
                // they are, rather than left to its watchdog.
                let _ = self.link.write(&self.drive.hold_setpoint(), now_s);
                None
            }
        };
        let instrument_velocity = self.follow_instrument(telemetry.as_ref());
        if telemetry.is_some() {
            self.last_telemetry = telemetry;
        }
        let at_rest = telemetry.as_ref().is_some_and(|t| {
            CartId::ALL.iter().all(|&c| {
                Axis::ALL
                    .iter()
                    .all(|&a| t.carts[c].axes[a].velocity.abs() < 1e-6)
            })
        });
        let (travel, zero) = self.instruments[self.active];
        ControlReport {
            time_s: now_s,
            telemetry,
            drive,
            link_error,
            stale_command,
            instrument: travel.zip(zero).map(|_, (t, z)| t - z),
            truth: self.link.instrument_truth(),
            instrument_index: self.active,
            exchange: drive.and_then(|d| d.exchange),
            ideal: ideal_now,
            instrument_velocity,
            handovers: self.drive.handovers(),
            strategy: self.drive.strategy_name(),
            faults: self.link.take_faults(),
            rate_hz,
            worst_period_s,
            at_rest,
            link_health: self.link.health(now_s),
            timing: None,
            remote: None,
        }
    }

    /// Keeps the periods of the last few seconds: the steps per second and
    /// the longest period, for the report.
    fn count_period(&mut self, now_s: f64) -> (f64, f64) {
        let dt = self.last_tick_s.map_or(self.period_s, |t| now_s - t);
        self.last_tick_s = Some(now_s);
        // (A step exactly one second ago is outside, however its time rounds.)
        self.tick_times.push_back(now_s);
        while self
            .tick_times
            .front()
            .is_some_and(|&t| t <= now_s - 1.0 + 1e-6)
        {
            self.tick_times.pop_front();
        }
        while self.worst.back().is_some_and(|&(_, p)| p <= dt) {
            self.worst.pop_back();
        }
        self.worst.push_back((now_s, dt));
        while self
            .worst
            .front()
            .is_some_and(|&(t, _)| t < now_s - WORST_WINDOW_S)
        {
            self.worst.pop_front();
        }
        // Steps per second: those of the last second, once the loop has run
        // that long (after a stall that is what it is, never a rate from two
        // steps a few microseconds apart); before, from the span they cover.
        let started_s = *self.started_s.get_or_insert(now_s);
        let n = self.tick_times.len();
        let first = self.tick_times.front().copied().unwrap_or(now_s);
        let rate_hz = if now_s - started_s >= 1.0 {
            n as f64
        } else if n > 1 && now_s > first {
            (n - 1) as f64 / (now_s - first)
        } else {
            0.0
        };
        let worst_period_s = self.worst.front().map_or(0.0, |&(_, p)| p);
        (rate_hz, worst_period_s)
    }

    /// What the command says of the loaded instrument: which one it is, its
    /// stated inserted length, a new zero.
    fn take_in_instrument(&mut self, command: &OperatorCommand) {
        if command.instrument != self.active && command.instrument < self.instruments.len() {
            // A new instrument: its own depth and angle; the chart's ideal
            // starts from where it stands.
            self.active = command.instrument;
            let (t, z) = self.instruments[self.active];
            self.ideal = t.zip(z).map(|_, (t, z)| t - z);
        }
        if command.inserted.0 != self.inserted_seq {
            self.inserted_seq = command.inserted.0;
            let entry = &mut self.instruments[self.active];
            entry.0.trans = command.inserted.1;
            entry.1.trans = 0.0;
            self.ideal.trans = command.inserted.1;
        }
        if command.zero_seq != self.zero_seq {
            self.zero_seq = command.zero_seq;
            let entry = &mut self.instruments[self.active];
            entry.1 = entry.0;
            self.ideal = PerAxis::default();
        }
    }

    /// What the link passes on besides setpoints: an exchange that frees the
    /// instrument, the enable bit, a re-arm.
    fn tell_link(&mut self, command: &OperatorCommand) {
        self.tell_exchange();
        self.link.set_enabled(!command.disable);
        if command.arm_seq != self.arm_seq {
            self.arm_seq = command.arm_seq;
            self.link.arm();
        }
    }

    fn tell_exchange(&mut self) {
        self.link.set_exchange(self.drive.instrument_free());
    }

    /// This period's telemetry and what went wrong on the link. A halted
    /// robot's telemetry is still taken (the robot is told to hold on it).
    fn read_telemetry(&mut self, now_s: f64) -> (Option<Telemetry>, Option<LinkError>) {
        match self.link.read(now_s) {
            Ok(t) => (Some(t), None),
            Err(LinkError::Halted {
                why,
                telemetry: Some(t),
            }) => (
                Some(*t),
                Some(LinkError::Halted {
                    why,
                    telemetry: None,
                }),
            ),
            Err(e) => (None, Some(e)),
        }
    }

    /// Time an exact jog lost to the drive slowing it: its deadline moves
    /// by as much. The loss is what the instrument covers less than it
    /// would have: the command and the leader's told velocity each through
    /// the acceleration limit (as the carts follow them), the difference
    /// integrated. Counting the told velocity alone misses the leader's
    /// ramp back up after a slowed handover (told the command at once, it
    /// takes v/a to get there), and counting the measured velocity would
    /// count the start's ramp, which the stop at the end gives back.
    fn count_exact_loss(
        &mut self,
        now_s: f64,
        command: &OperatorCommand,
        out: &DriveOutput,
        accel: PerAxis<f64>,
    ) {
        for axis in Axis::ALL {
            let j = command.jog[axis];
            let v = j.velocity.abs();
            if !j.exact || v <= 0.0 || now_s >= j.until_s {
                continue;
            }
            let c = out.commanded[axis];
            let told = crate::drive::commanded_velocity(out.setpoint.carts[out.leader].axes[axis])
                .unwrap_or(0.0);
            let (c_ramp, told_ramp) = &mut self.exact_ramps[axis];
            let (c_mean, c_end) = follow(*c_ramp, c, accel[axis], self.period_s);
            let (told_mean, told_end) = follow(*told_ramp, told, accel[axis], self.period_s);
            (*c_ramp, *told_ramp) = (c_end, told_end);
            let lost_mm = (c_mean.abs() - told_mean.abs()).max(0.0) * self.period_s;
            self.jog_start[axis].2 += lost_mm / v;
        }
    }

    /// The command as an intent, the drive's step on it, the setpoint
    /// written; the ideal advanced by what the operator asked.
    fn drive_and_write(
        &mut self,
        now_s: f64,
        command: &OperatorCommand,
        ideal_command: &OperatorCommand,
        tel: &Telemetry,
        halt: bool,
    ) -> DriveOutput {
        let accel = self.drive.params().axes.map(|_, p| p.acceleration);
        let intent = if halt {
            Intent::HALT
        } else {
            let mut velocity = command.command_at(now_s, self.period_s, accel);
            if let Some(w) = command.wiggle {
                velocity.rot += w.velocity_deg_s(now_s + 0.5 * self.period_s);
            }
            Intent {
                velocity: self.instrument_limits(velocity),
                halt: false,
                exchange: command.exchange,
                reference: command.reference,
            }
        };
        let out = self.drive.step(&intent, tel);
        // The setpoint that opens both grippers already says it belongs to
        // an exchange: the firmware refuses it otherwise.
        self.tell_exchange();
        if let Some(c) = out.reference_request {
            self.link.reference(c);
        }
        self.count_exact_loss(now_s, command, &out, accel);
        // A write that fails shows up as a link error on the next read.
        let _ = self.link.write(&out.setpoint, now_s);
        if !halt {
            let mut v = ideal_command.velocity_at(now_s, self.period_s);
            if let Some(w) = command.wiggle {
                v.rot += w.velocity_deg_s(now_s + 0.5 * self.period_s);
            }
            let ideal = self.instrument_limits(self.drive.params().clamp_velocity(v));
            for axis in Axis::ALL {
                self.ideal[axis] += ideal[axis] * self.period_s;
            }
        }
        out
    }

    /// The instrument moves with the cart(s) clamped over the whole step:
    /// its travel advances by theirs; its velocity is theirs.
    fn follow_instrument(&mut self, telemetry: Option<&Telemetry>) -> PerAxis<f64> {
        let mut velocity = PerAxis::new(0.0, 0.0);
        if let (Some(tel), Some(prev)) = (telemetry, &self.last_telemetry) {
            let clamped_in = |t: &Telemetry, c: CartId| t.carts[c].grip == GripState::Clamped;
            let throughout = |c: CartId| clamped_in(tel, c) && clamped_in(prev, c);
            // A handover can finish inside one period (a firmware faster
            // than the loop, or a loop that stalled): no cart clamped at
            // both ends. The cart clamped at its end was closing on the
            // instrument at its start, which a gripper only does while its
            // cart moves with it: it carried the instrument throughout. (The
            // cart clamped at the start may have been released and sent home
            // meanwhile: its motion is not the instrument's.)
            let none_throughout = !CartId::ALL.iter().any(|&c| throughout(c));
            let held = |c: CartId| {
                throughout(c)
                    || (none_throughout
                        && clamped_in(tel, c)
                        && prev.carts[c].grip == GripState::Clamping)
            };
            let n = CartId::ALL.iter().filter(|&&c| held(c)).count();
            if n > 0 {
                for axis in Axis::ALL {
                    let (mut moved, mut v) = (0.0, 0.0);
                    for c in CartId::ALL.into_iter().filter(|&c| held(c)) {
                        moved +=
                            tel.carts[c].axes[axis].position - prev.carts[c].axes[axis].position;
                        v += tel.carts[c].axes[axis].velocity;
                    }
                    self.instruments[self.active].0[axis] += moved / n as f64;
                    velocity[axis] = v / n as f64;
                }
            }
        }
        velocity
    }
}

#[cfg(test)]
mod tests;
