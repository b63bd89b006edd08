//! The control loop: every control period, read telemetry from the link,
//! turn the operator's command into an intent, run the drive, write the
//! setpoint. It keeps its own fixed period on its own thread, independent of
//! rendering; tests call `ControlLoop::tick` directly in virtual time.
//!
//! Motion needs a live command stream: every axis of an operator command
//! moves only until its own deadline, and a command older than
//! `COMMAND_TTL_S` halts the robot. A UI that stalls therefore stops the
//! instrument within one deadline, without any help from the UI.

use crate::config::InstrumentProfile;
use crate::config::{Config, StrategyName};
use crate::drive::{Drive, DriveOutput, ExchangePhase, ExchangeRequest, Intent};
pub use crate::link::Clock;
use crate::link::{Link, LinkError, LinkHealth};
use crate::robot::{Axis, CartId, GripState, PerAxis, Telemetry};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// An operator command older than this halts the robot.
pub const COMMAND_TTL_S: f64 = 0.25;

/// One axis of a jog: move at `velocity` (axis units per second) until
/// console time `until_s`, then stop. `since_s` is when the jog began (a
/// key press); the control loop starts it at its first step after that and
/// moves the deadline by the same delay, so that a step covers its whole
/// distance. Extending a jog (auto-repeat) keeps its `since_s`.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct AxisJog {
    pub velocity: f64,
    pub until_s: f64,
    pub since_s: f64,
    /// A step: it covers its distance even when the drive has to slow the
    /// instrument on the way (the deadline moves by the time lost).
    pub exact: bool,
}

/// A rotation oscillating as A sin(2 pi f (t - since)), added to the command.
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct Wiggle {
    pub amplitude_deg: f64,
    pub frequency_hz: f64,
    pub since_s: f64,
}

impl Wiggle {
    /// Rotation velocity at time `t_s`, deg/s.
    pub fn velocity_deg_s(&self, t_s: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * self.frequency_hz;
        self.amplitude_deg * w * (w * (t_s - self.since_s)).cos()
    }
}

/// What the operator asks of the control loop.
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct OperatorCommand {
    pub jog: PerAxis<AxisJog>,
    /// Every axis to rest, every gripper as it is: stop, hold, E-STOP, quit.
    pub halt: bool,
    /// Console time of issue.
    pub issued_s: f64,
    pub exchange: ExchangeRequest,
    /// The loaded instrument: an index into the configured profiles.
    pub instrument: usize,
    /// A new value zeroes the loaded instrument's depth and angle.
    pub zero_seq: u64,
    /// Rotation oscillation added to the command while set.
    pub wiggle: Option<Wiggle>,
    /// A new value re-arms the robot (after a link fault, on the operator's
    /// action).
    pub arm_seq: u64,
    /// (sequence, mm): a new sequence says the loaded instrument is inserted
    /// this far past the grippers (stated at loading): its travel and depth
    /// start there.
    #[serde(default)]
    pub inserted: (u64, f64),
    /// A stop that disarms the robot until the operator ends it (E-STOP,
    /// HOLD, the console's end, a signal): setpoints go out with enable = 0, so that the
    /// firmware itself brings every axis to rest and keeps the grippers as
    /// they are; ending the stop arms it again.
    #[serde(default)]
    pub disable: bool,
    /// The operator confirmed referencing the carts (while they are not
    /// referenced, nothing moves without it).
    #[serde(default)]
    pub reference: bool,
}

impl OperatorCommand {
    pub fn halt(now_s: f64) -> Self {
        OperatorCommand {
            disable: false,
            reference: false,
            jog: PerAxis::default(),
            halt: true,
            issued_s: now_s,
            exchange: ExchangeRequest::None,
            instrument: 0,
            zero_seq: 0,
            wiggle: None,
            arm_seq: 0,
            inserted: (0, 0.0),
        }
    }

    /// The ideal velocity over the control period that starts at `now_s`:
    /// an axis whose deadline falls inside the period moves for the part of
    /// the period before it, so a step's ideal covers exactly its distance.
    pub fn velocity_at(&self, now_s: f64, period_s: f64) -> PerAxis<f64> {
        self.jog
            .map(|_, j| j.velocity * self.fraction(j, now_s, period_s))
    }

    /// The velocity to command for that period so that an axis limited to
    /// `acceleration` really covers the ideal distance (see
    /// `drive::last_period_velocity`).
    pub fn command_at(
        &self,
        now_s: f64,
        period_s: f64,
        acceleration: PerAxis<f64>,
    ) -> PerAxis<f64> {
        self.jog.map(|axis, j| {
            let f = self.fraction(j, now_s, period_s);
            if f >= 1.0 || f <= 0.0 {
                j.velocity * f
            } else {
                crate::drive::last_period_velocity(j.velocity, f, acceleration[axis], period_s)
            }
        })
    }

    fn fraction(&self, j: AxisJog, now_s: f64, period_s: f64) -> f64 {
        (j.until_s - now_s).clamp(0.0, period_s) / period_s
    }
}

/// What one control step did, for the console model.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct ControlReport {
    pub time_s: f64,
    pub telemetry: Option<Telemetry>,
    pub drive: Option<DriveOutput>,
    pub link_error: Option<LinkError>,
    /// The operator command had expired (stale input).
    pub stale_command: bool,
    /// The loaded instrument's depth (mm) and angle (deg), integrated from
    /// the clamped carts' motion, from its zero.
    pub instrument: PerAxis<f64>,
    /// The instrument's true depth and angle where the link knows them (the
    /// simulator), for checks; never shown as the measurement.
    pub truth: Option<PerAxis<f64>>,
    /// The loaded instrument (profile index).
    pub instrument_index: usize,
    /// The exchange in progress.
    pub exchange: Option<ExchangePhase>,
    /// The integral of the commanded velocity.
    pub ideal: PerAxis<f64>,
    /// Instrument velocity: of the clamped cart(s).
    pub instrument_velocity: PerAxis<f64>,
    pub handovers: u64,
    pub strategy: StrategyName,
    /// Fault events the robot reported on this step.
    pub faults: Vec<String>,
    /// Control steps per second over the last second.
    pub rate_hz: f64,
    /// Longest period between two steps over the last five seconds.
    pub worst_period_s: f64,
    /// Every axis of both carts at rest.
    pub at_rest: bool,
    /// Round trip, rates and errors of a serial link.
    pub link_health: Option<LinkHealth>,
    /// What the control thread was granted to keep time (none: the loop is
    /// stepped by something else, a test or a replay).
    #[serde(default)]
    pub timing: Option<Timing>,
}

/// What the control thread was granted to keep its period on a loaded
/// machine.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct Timing {
    /// Real-time scheduling (SCHED_FIFO): the loop runs ahead of every
    /// normal process.
    pub realtime: bool,
    /// The console's memory is locked in RAM: no page fault waits for the
    /// disk.
    pub memory_locked: bool,
}

/// The real-time priority asked for (SCHED_FIFO, 1 to 99): above the
/// kernel's threaded interrupt handlers' default of 50 would starve them,
/// so just below it.
const REALTIME_PRIORITY: u8 = 40;

/// Asks, for the calling thread, real-time scheduling, and for the process
/// locked memory, each where the system grants it (root; or CAP_SYS_NICE,
/// and an unlimited RLIMIT_MEMLOCK).
pub fn keep_time() -> Timing {
    #[cfg(target_os = "linux")]
    {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
            ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
        };
        let realtime = ThreadPriorityValue::try_from(REALTIME_PRIORITY).is_ok_and(|p| {
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(p),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .is_ok()
        });
        use nix::sys::mman::{MlockAllFlags, mlockall};
        use nix::sys::resource::{RLIM_INFINITY, Resource, getrlimit};
        // Future allocations are locked too only where no limit can make
        // them fail: an unlimited RLIMIT_MEMLOCK, or root (which the limit
        // does not bind).
        let unbounded = nix::unistd::geteuid().is_root()
            || getrlimit(Resource::RLIMIT_MEMLOCK).is_ok_and(|(soft, _)| soft == RLIM_INFINITY);
        let memory_locked =
            unbounded && mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).is_ok();
        Timing {
            realtime,
            memory_locked,
        }
    }
    #[cfg(not(target_os = "linux"))]
    Timing::default()
}

impl ControlReport {
    /// This report stands for an older one that nobody will see (the
    /// console fell behind): what that one said and must not be lost, its
    /// faults and a handover, is carried on.
    pub fn absorb(&mut self, older: ControlReport) {
        let mut faults = older.faults;
        faults.append(&mut self.faults);
        self.faults = faults;
        if let (Some(d), Some(o)) = (&mut self.drive, &older.drive) {
            d.handover |= o.handover;
        }
    }
}

pub struct ControlLoop {
    drive: Drive,
    link: Box<dyn Link>,
    period_s: f64,
    last_tick_s: Option<f64>,
    /// Time of the first step.
    started_s: Option<f64>,
    /// (time, period) of the steps over the last few seconds.
    periods: VecDeque<(f64, f64)>,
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
}

const WORST_WINDOW_S: f64 = 5.0;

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
            periods: VecDeque::with_capacity(2048),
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
            }
            ideal.jog[axis].until_s += *delay;
            drive.jog[axis].until_s += *delay + if j.exact { *lost } else { 0.0 };
        }
        (ideal, drive)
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
            periods: self.periods.clone(),
            last_telemetry: self.last_telemetry,
            instruments: self.instruments.clone(),
            active: self.active,
            zero_seq: self.zero_seq,
            arm_seq: self.arm_seq,
            inserted_seq: self.inserted_seq,
            profiles: self.profiles.clone(),
            ideal: self.ideal,
            jog_start: self.jog_start,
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
    pub fn tick(&mut self, now_s: f64, command: &OperatorCommand) -> ControlReport {
        let dt = self.last_tick_s.map_or(self.period_s, |t| now_s - t);
        self.last_tick_s = Some(now_s);
        self.periods.push_back((now_s, dt));
        while self
            .periods
            .front()
            .is_some_and(|&(t, _)| t < now_s - WORST_WINDOW_S)
        {
            self.periods.pop_front();
        }
        // Steps per second: those of the last second, once the loop has run
        // that long (after a stall that is what it is, never a rate from two
        // steps a few microseconds apart); before, from the span they cover.
        let started_s = *self.started_s.get_or_insert(now_s);
        // (A step exactly one second ago is outside, however its time rounds.)
        let recent = self
            .periods
            .iter()
            .filter(|&&(t, _)| t > now_s - 1.0 + 1e-6);
        let (n, first) = recent.fold((0usize, now_s), |(n, first), &(t, _)| (n + 1, first.min(t)));
        let rate_hz = if now_s - started_s >= 1.0 {
            n as f64
        } else if n > 1 && now_s > first {
            (n - 1) as f64 / (now_s - first)
        } else {
            0.0
        };
        let worst_period_s = self.periods.iter().map(|&(_, p)| p).fold(0.0, f64::max);

        let stale_command = now_s - command.issued_s > COMMAND_TTL_S;
        let (ideal_command, command) = self.started(now_s, command);
        let command = &command;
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
        let free = self
            .drive
            .exchange_phase()
            .is_some_and(|p| p.instrument_free());
        self.link.set_exchange(free);
        self.link.set_enabled(!command.disable);
        if command.arm_seq != self.arm_seq {
            self.arm_seq = command.arm_seq;
            self.link.arm();
        }
        let read = self.link.read(now_s);
        let (telemetry, link_error) = match read {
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
        };
        let mut drive_out = None;
        if let Some(tel) = &telemetry {
            // A halted robot is only ever told to hold.
            let halt = command.halt || stale_command || link_error.is_some();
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
            if let Some(c) = out.reference_request {
                self.link.reference(c);
            }
            // Time an exact jog lost to the drive slowing it: its deadline
            // moves by as much.
            for axis in Axis::ALL {
                let j = command.jog[axis];
                let v = j.velocity.abs();
                if j.exact && v > 0.0 && now_s < j.until_s && out.shortfall[axis] > 0.0 {
                    self.jog_start[axis].2 += out.shortfall[axis] / v * self.period_s;
                }
            }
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
            drive_out = Some(out);
        } else {
            // Nothing to decide on (no telemetry, or telemetry that cannot be
            // true): the robot is still told to rest, grips as they are,
            // rather than left to its watchdog.
            let _ = self.link.write(&self.drive.hold_setpoint(), now_s);
        }

        // The instrument moves with the cart(s) clamped over the whole step.
        let mut velocity = PerAxis::new(0.0, 0.0);
        if let (Some(tel), Some(prev)) = (&telemetry, &self.last_telemetry) {
            let held = |c: CartId| {
                tel.carts[c].grip == GripState::Clamped && prev.carts[c].grip == GripState::Clamped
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
            drive: drive_out,
            link_error,
            stale_command,
            instrument: travel.zip(zero).map(|_, (t, z)| t - z),
            truth: self.link.instrument_truth(),
            instrument_index: self.active,
            exchange: drive_out.and_then(|d| d.exchange),
            ideal: self.ideal,
            instrument_velocity: velocity,
            handovers: self.drive.handovers(),
            strategy: self.drive.strategy_name(),
            faults: self.link.take_faults(),
            rate_hz,
            worst_period_s,
            at_rest,
            link_health: self.link.health(now_s),
            timing: None,
        }
    }
}

/// The control loop on its own thread, at its own period.
pub struct ControlThread {
    pub command: Arc<Mutex<OperatorCommand>>,
    pub stop: Arc<AtomicBool>,
    pub handle: std::thread::JoinHandle<()>,
}

/// Set by a panic anywhere in the console: the control loop halts the robot.
pub static PANIC_HALT: AtomicBool = AtomicBool::new(false);

/// Stops that reach the control thread directly, without waiting for the
/// console's event loop (which may be busy drawing, blocked on a terminal
/// that stopped reading, or far behind a burst of input).
///
/// - An E-STOP key is counted by the input thread the moment it is read;
///   the control loop halts while any E-STOP read has not yet been taken in
///   by the console model (`estops_seen`), after which the model's own latch
///   keeps the halt (and its reset ends it, as an operator action).
/// - `halt` is set by a signal (terminate, suspend): the robot halts until
///   it is cleared.
#[derive(Debug, Default)]
pub struct StopLatch {
    estops_read: std::sync::atomic::AtomicU64,
    estops_seen: std::sync::atomic::AtomicU64,
    halt: AtomicBool,
    /// Input from the terminal had to be dropped (the console was far
    /// behind): a release may be among it.
    input_lost: AtomicBool,
    /// Every axis was at rest on the last control step.
    at_rest: AtomicBool,
}

impl StopLatch {
    pub fn new() -> Arc<Self> {
        Arc::new(StopLatch::default())
    }

    /// An E-STOP was read from an input device.
    pub fn estop_read(&self) {
        self.estops_read.fetch_add(1, Ordering::SeqCst);
    }

    /// The E-STOPs read so far, for the console to take in.
    pub fn estops_read(&self) -> u64 {
        self.estops_read.load(Ordering::SeqCst)
    }

    /// The console has taken in the E-STOPs up to `n` (and commands the halt
    /// itself from now on).
    pub fn estops_seen(&self, n: u64) {
        self.estops_seen.fetch_max(n, Ordering::SeqCst);
    }

    pub fn set_halt(&self, halt: bool) {
        self.halt.store(halt, Ordering::SeqCst);
    }

    /// Whether the control loop must halt whatever the command says.
    pub fn halting(&self) -> bool {
        self.halt.load(Ordering::SeqCst)
            || self.estops_read.load(Ordering::SeqCst) > self.estops_seen.load(Ordering::SeqCst)
    }

    /// Input was dropped before the console could take it in.
    pub fn input_lost(&self) {
        self.input_lost.store(true, Ordering::SeqCst);
    }

    /// Whether input was dropped since the last call.
    pub fn take_input_lost(&self) -> bool {
        self.input_lost.swap(false, Ordering::SeqCst)
    }

    pub fn at_rest(&self) -> bool {
        self.at_rest.load(Ordering::SeqCst)
    }
}

impl ControlThread {
    /// Starts `control` stepping every period, handing each report to
    /// `deliver` (false: nobody listens any more). It ends when `stop` is set
    /// or nobody listens, halting the robot first.
    pub fn spawn(
        control: ControlLoop,
        clock: Clock,
        latch: Arc<StopLatch>,
        deliver: impl FnMut(ControlReport) -> bool + Send + 'static,
    ) -> Self {
        Self::spawn_with(control, clock, latch, true, deliver)
    }

    /// As `spawn`; `realtime` asks for real-time scheduling and locked
    /// memory first (`keep_time`).
    pub fn spawn_with(
        mut control: ControlLoop,
        clock: Clock,
        latch: Arc<StopLatch>,
        realtime: bool,
        mut deliver: impl FnMut(ControlReport) -> bool + Send + 'static,
    ) -> Self {
        let command = Arc::new(Mutex::new(OperatorCommand::halt(clock.now_s())));
        let stop = Arc::new(AtomicBool::new(false));
        let (cmd, stop_flag) = (command.clone(), stop.clone());
        let period = Duration::from_secs_f64(control.period_s());
        let handle = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || {
                let timing = if realtime {
                    keep_time()
                } else {
                    Timing::default()
                };
                let mut next = Instant::now();
                let mut halting_since: Option<f64> = None;
                loop {
                    next += period;
                    let now = clock.now_s();
                    let stopping = stop_flag.load(Ordering::Relaxed);
                    let mut command = match cmd.lock() {
                        Ok(c) => *c,
                        Err(p) => *p.into_inner(),
                    };
                    if stopping || PANIC_HALT.load(Ordering::Relaxed) || latch.halting() {
                        // Halt, keeping what the command says of the loaded
                        // instrument and of an exchange.
                        command.halt = true;
                        command.disable = true;
                        command.issued_s = now;
                    }
                    let mut report = control.tick(now, &command);
                    report.timing = Some(timing);
                    let at_rest = report.at_rest;
                    latch.at_rest.store(at_rest, Ordering::SeqCst);
                    if !deliver(report) && !stopping {
                        // The console is gone: halt the robot, then end.
                        stop_flag.store(true, Ordering::Relaxed);
                    }
                    if stopping {
                        let since = *halting_since.get_or_insert(now);
                        if at_rest || now - since > 2.0 {
                            break;
                        }
                    }
                    let sleep = next.saturating_duration_since(Instant::now());
                    if sleep.is_zero() {
                        // Fell behind: start the schedule afresh.
                        next = Instant::now();
                    } else {
                        std::thread::sleep(sleep);
                    }
                }
            })
            .expect("the control thread starts");
        ControlThread {
            command,
            stop,
            handle,
        }
    }

    pub fn send(&self, command: OperatorCommand) {
        match self.command.lock() {
            Ok(mut c) => *c = command,
            Err(p) => *p.into_inner() = command,
        }
    }

    /// Halts the robot and waits for the thread to end.
    pub fn shutdown(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.handle.join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::SimLink;

    fn control() -> ControlLoop {
        let c = Config::default();
        ControlLoop::new(&c, Box::new(SimLink::new(&c)))
    }

    fn jog(trans_mm_s: f64, until_s: f64, now_s: f64) -> OperatorCommand {
        OperatorCommand {
            jog: PerAxis::new(
                AxisJog {
                    velocity: trans_mm_s,
                    until_s,
                    since_s: 0.0,
                    exact: true,
                },
                AxisJog::default(),
            ),
            halt: false,
            issued_s: now_s,
            ..OperatorCommand::halt(now_s)
        }
    }

    /// A link that tells, per write, whether it went out enabled.
    struct Told {
        inner: SimLink,
        enabled: bool,
        writes: std::sync::Arc<Mutex<Vec<bool>>>,
    }
    impl Link for Told {
        fn name(&self) -> String {
            "TOLD".into()
        }
        fn read(&mut self, now_s: f64) -> Result<Telemetry, crate::link::LinkError> {
            self.inner.read(now_s)
        }
        fn write(
            &mut self,
            sp: &crate::robot::Setpoint,
            now_s: f64,
        ) -> Result<(), crate::link::LinkError> {
            self.writes.lock().unwrap().push(self.enabled);
            self.inner.write(sp, now_s)
        }
        fn set_enabled(&mut self, enabled: bool) {
            self.enabled = enabled;
            self.inner.set_enabled(enabled);
        }
    }

    /// A disabling stop goes out as enable = 0 on every setpoint while it
    /// lasts, from the first; a plain halt (stale input, Space) does not.
    #[test]
    fn a_disabling_stop_sends_enable_0_throughout_and_a_halt_does_not() {
        let config = Config::default();
        let writes = std::sync::Arc::new(Mutex::new(Vec::new()));
        let link = Told {
            inner: SimLink::new(&config),
            enabled: true,
            writes: writes.clone(),
        };
        let mut c = ControlLoop::new(&config, Box::new(link));
        let mut t = 0.0;
        let run = |c: &mut ControlLoop, cmd: OperatorCommand, until: f64, t: &mut f64| {
            while *t < until {
                c.tick(
                    *t,
                    &OperatorCommand {
                        issued_s: *t,
                        ..cmd
                    },
                );
                *t += 0.005;
            }
        };
        run(&mut c, jog(10.0, 100.0, 0.0), 1.0, &mut t);
        run(&mut c, OperatorCommand::halt(0.0), 1.5, &mut t);
        let stop_at = writes.lock().unwrap().len();
        let disabled = OperatorCommand {
            disable: true,
            ..OperatorCommand::halt(0.0)
        };
        run(&mut c, disabled, 2.0, &mut t);
        let during = writes.lock().unwrap().len();
        run(&mut c, jog(10.0, 100.0, 0.0), 2.5, &mut t);
        let w = writes.lock().unwrap().clone();
        assert!(
            w[..stop_at].iter().all(|&e| e),
            "a halt is no disabling stop"
        );
        assert!(
            w[stop_at..during].iter().all(|&e| !e),
            "every setpoint of the stop"
        );
        assert!(w[during..].iter().all(|&e| e), "enabled again after it");
    }

    #[test]
    fn a_step_covers_exactly_its_distance() {
        let mut c = control();
        // 1 mm at 10 mm/s: 100 ms, deadline inside a period on purpose.
        let cmd = jog(10.0, 0.1023, 0.0);
        let mut t = 0.0;
        let mut last = None;
        while t < 0.5 {
            let mut cmd = cmd;
            cmd.issued_s = t;
            last = Some(c.tick(t, &cmd));
            t += 0.005;
        }
        let r = last.unwrap();
        assert!((r.ideal.trans - 1.023).abs() < 1e-9, "{:?}", r.ideal);
        assert!(
            (r.instrument.trans - 1.023).abs() < 1e-6,
            "{:?}",
            r.instrument
        );
        // The instrument is at rest (the follower may still be on its way
        // to where the strategy keeps it).
        assert_eq!(r.instrument_velocity, PerAxis::new(0.0, 0.0));
    }

    #[test]
    fn a_stale_command_halts_the_robot() {
        let mut c = control();
        let cmd = jog(10.0, 100.0, 0.0);
        let mut t = 0.0;
        let mut stale_seen = false;
        let mut moved_after_stale = 0.0;
        let mut at_stale = None;
        while t < 1.0 {
            let r = c.tick(t, &cmd);
            if r.stale_command {
                stale_seen = true;
                let pos = r.instrument.trans;
                let start = *at_stale.get_or_insert(pos);
                moved_after_stale = pos - start;
                assert_eq!(r.drive.unwrap().phase, crate::drive::Phase::Halted);
            }
            t += 0.005;
        }
        assert!(stale_seen);
        // From 10 mm/s it brakes within 0.05 mm at 1000 mm/s^2.
        assert!(moved_after_stale < 0.06, "{moved_after_stale}");
    }

    #[test]
    fn odometry_follows_the_clamped_carts_through_handovers() {
        let c = Config::default();
        let mut ctl = ControlLoop::new(&c, Box::new(SimLink::new(&c)));
        let mut odo = 0.0;
        let mut t = 0.0;
        let mut prev: Option<Telemetry> = None;
        while t < 3.0 {
            let cmd = jog(15.0, t + 1.0, t);
            let r = ctl.tick(t, &cmd);
            // Recompute odometry independently from the telemetry.
            if let (Some(tel), Some(p)) = (r.telemetry, prev) {
                let held: Vec<_> = CartId::ALL
                    .into_iter()
                    .filter(|&k| {
                        tel.carts[k].grip == GripState::Clamped
                            && p.carts[k].grip == GripState::Clamped
                    })
                    .collect();
                if let Some(&k) = held.first() {
                    odo += tel.carts[k].axes.trans.position - p.carts[k].axes.trans.position;
                }
            }
            prev = r.telemetry;
            t += 0.005;
        }
        let truth = ctl.link().instrument_truth().unwrap().trans;
        assert!(ctl.drive.handovers() >= 3);
        assert!(
            (odo - truth).abs() < 0.05,
            "odometry {odo} vs truth {truth}"
        );
    }

    #[test]
    fn the_rate_after_a_stall_counts_the_steps_of_the_last_second() {
        let mut c = control();
        let mut t = 0.0;
        let mut r = None;
        while t < 2.0 {
            r = Some(c.tick(t, &OperatorCommand::halt(t)));
            t += 0.005;
        }
        let rate = r.unwrap().rate_hz;
        assert!((rate - 200.0).abs() <= 1.0, "{rate}");
        // Three seconds without a step, then two at once.
        t += 3.0;
        c.tick(t, &OperatorCommand::halt(t));
        let r = c.tick(t + 20e-6, &OperatorCommand::halt(t));
        assert_eq!(r.rate_hz, 2.0);
        assert!(r.worst_period_s > 2.9);
    }
}
