//! The paper's motion-tracking experiment as a command: each step holds one
//! velocity on one axis over a distance, for each instrument, velocity and
//! repetition, through the same control loop the console uses, on the
//! simulator (in simulated time, much faster than real time) or on the real
//! robot (in real time). Each step's samples give the tracking error; the
//! report folder gets the table and the figures.

pub mod analyze;
pub mod plot;
pub mod report;
pub mod soak;
pub mod tracking;
pub mod transients;
pub mod trials;

use crate::config::Config;
use crate::control::{AxisJog, ControlLoop, ControlReport, OperatorCommand};
use crate::drive::ExchangeRequest;
pub use crate::record::events::{REST_S, Step, StepEvent};
use crate::record::{Recorder, Topic};
use crate::robot::{Axis, PerAxis};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};

/// What to run.
#[derive(Clone, Debug, PartialEq)]
pub struct Protocol {
    /// Translation velocities, mm/s, signed.
    pub trans_mm_s: Vec<f64>,
    pub distance_mm: f64,
    /// Rotation velocities, deg/s, signed.
    pub rot_deg_s: Vec<f64>,
    pub angle_deg: f64,
    pub repetitions: u32,
    /// Indices into the configured instrument profiles.
    pub instruments: Vec<usize>,
}

impl Protocol {
    /// The paper's: +-5, 10, 15, 19 mm/s over 200 mm; +-5, 20, 35, 52 deg/s
    /// over 360 deg; once each; every configured instrument.
    pub fn paper(config: &Config) -> Self {
        Protocol {
            trans_mm_s: vec![-19.0, -15.0, -10.0, -5.0, 5.0, 10.0, 15.0, 19.0],
            distance_mm: 200.0,
            rot_deg_s: vec![-52.0, -35.0, -20.0, -5.0, 5.0, 20.0, 35.0, 52.0],
            angle_deg: 360.0,
            repetitions: 1,
            instruments: (0..config.instruments.len()).collect(),
        }
    }

    /// Every step, in the order run: per instrument, translation then
    /// rotation, velocities as given, repetitions together.
    pub fn steps(&self, config: &Config) -> Vec<Step> {
        let mut out = Vec::new();
        for &i in &self.instruments {
            let name = config.instruments[i].name.clone();
            for (axis, velocities, distance) in [
                (Axis::Translation, &self.trans_mm_s, self.distance_mm),
                (Axis::Rotation, &self.rot_deg_s, self.angle_deg),
            ] {
                for v in run_order(velocities) {
                    for r in 0..self.repetitions {
                        out.push(Step {
                            index: out.len() as u32,
                            instrument: name.clone(),
                            instrument_index: i,
                            axis,
                            velocity: v,
                            distance,
                            repetition: r + 1,
                        });
                    }
                }
            }
        }
        out
    }

    /// Problems that make the protocol unrunnable, each naming its value.
    pub fn check(&self, config: &Config) -> Result<(), String> {
        let mut problems = Vec::new();
        let axes = config.axes();
        for (name, list, limit, unit) in [
            (
                "translation",
                &self.trans_mm_s,
                axes.trans.velocity_limit,
                "mm/s",
            ),
            (
                "rotation",
                &self.rot_deg_s,
                axes.rot.velocity_limit,
                "deg/s",
            ),
        ] {
            for &v in list.iter() {
                if !v.is_finite() || v == 0.0 || v.abs() > limit {
                    problems.push(format!(
                        "{name} velocity {v} {unit}: must be non-zero and within the limit of +-{limit} {unit}"
                    ));
                    continue;
                }
                // The console caps a command at the instrument's limit too:
                // a step faster than it would run slower than its row says.
                for p in self
                    .instruments
                    .iter()
                    .filter_map(|&i| config.instruments.get(i))
                {
                    let (own, key) = if unit == "mm/s" {
                        (p.velocity_limit_mm_s, "velocity_limit_mm_s")
                    } else {
                        (p.velocity_limit_deg_s, "velocity_limit_deg_s")
                    };
                    if v.abs() > own {
                        problems.push(format!(
                            "{name} velocity {v} {unit}: above the limit of +-{own} {unit} of the instrument \"{}\" (its {key})",
                            p.name
                        ));
                    }
                }
            }
        }
        for (name, d, unit) in [
            ("distance", self.distance_mm, "mm"),
            ("angle", self.angle_deg, "deg"),
        ] {
            if !d.is_finite() || d <= 0.0 || d > 100_000.0 {
                problems.push(format!("{name} {d} {unit}: must be above 0"));
            }
        }
        // Translation travel from the loading point never goes below 0.
        let mut depth = 0.0;
        for v in run_order(&self.trans_mm_s) {
            depth += v.signum() * self.distance_mm * f64::from(self.repetitions.max(1));
            if depth < -1e-9 {
                problems.push(format!(
                    "translation velocity {v} mm/s: the retraction would pull the instrument back past where it was loaded; give as many insertions (positive velocities) as retractions"
                ));
                break;
            }
        }
        if self.repetitions == 0 {
            problems.push("repetitions: must be at least 1".into());
        }
        if self.trans_mm_s.is_empty() && self.rot_deg_s.is_empty() {
            problems.push("no velocities to run".into());
        }
        if self.instruments.is_empty() {
            problems.push("no instrument to run with".into());
        }
        if problems.is_empty() {
            // Bounded work, as for `roboevi sim`: the run, its samples and its
            // recording grow with the robot time.
            let total_s = self.duration_s(config);
            if total_s.is_nan() || total_s > MAX_RUN_S {
                problems.push(format!(
                    "the protocol takes {} of robot time; a run takes at most {:.0} s (an hour): use faster velocities, shorter distances or fewer repetitions",
                    if total_s.is_finite() && total_s < 1e7 {
                        format!("{total_s:.0} s")
                    } else {
                        format!("{total_s:.2e} s")
                    },
                    MAX_RUN_S
                ));
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems.join("; "))
        }
    }

    /// Robot time the steps take.
    ///
    /// (At most `MAX_RUN_S` for a run to be accepted.)
    pub fn duration_s(&self, config: &Config) -> f64 {
        self.steps(config).iter().map(Step::duration_s).sum()
    }
}

/// Longest run accepted, robot time.
pub const MAX_RUN_S: f64 = 3600.0;

/// Velocities by magnitude, each insertion before its retraction: the
/// console never pulls an instrument back past where it was loaded, so a
/// retraction needs the insertion before it.
pub fn run_order(velocities: &[f64]) -> Vec<f64> {
    let mut v = velocities.to_vec();
    v.sort_by(|a, b| a.abs().total_cmp(&b.abs()).then(b.total_cmp(a)));
    v
}

/// The robot a run in simulated time drives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum Robot {
    /// The in-process simulator, behind a link without delay.
    #[default]
    Simulator,
    /// The firmware core in process, over the serial protocol in virtual
    /// time (`link::serial::InProcess`): every frame encoded, delayed by
    /// `WIRE_S` each way, decoded and checked as from a real port, the
    /// firmware's cycle every `cycle_ms`.
    Firmware { cycle_ms: u16 },
}

/// One way over the simulated wire: about half a USB full-speed frame.
pub const WIRE_S: f64 = 0.0005;

/// The in-process firmware's first cycle, in cycles: its phase to the
/// host's control periods. At 0 each cycle runs at a control step, just
/// before that step's setpoint arrives: every setpoint waits a whole cycle
/// and every telemetry frame is a whole control period old when read, the
/// worst phase there is.
pub const FIRST_CYCLE: f64 = 0.0;

impl Robot {
    /// A control loop on this robot for `config`.
    pub fn control(self, config: &Config) -> Result<ControlLoop, String> {
        let link: Box<dyn crate::link::Link> = match self {
            Robot::Simulator => Box::new(crate::link::SimLink::new(config)),
            Robot::Firmware { cycle_ms } => {
                let mut firmware = crate::link::firmware::FirmwareSim::new(config, 1);
                firmware.cycle_ms = cycle_ms;
                let first_cycle_s = FIRST_CYCLE * f64::from(cycle_ms) / 1000.0;
                let wire = crate::link::serial::InProcess::new(firmware, WIRE_S, first_cycle_s);
                Box::new(crate::link::serial::SerialLink::in_process(wire, config)?)
            }
        };
        Ok(ControlLoop::new(config, link))
    }

    /// How a report names it.
    pub fn describe(self) -> String {
        match self {
            Robot::Simulator => "the simulator".into(),
            Robot::Firmware { cycle_ms } => format!(
                "the firmware core over the serial protocol (cycle {cycle_ms} ms, wire {:.1} ms each way)",
                WIRE_S * 1000.0
            ),
        }
    }
}

/// The acceleration-limited command, the reference the tracking error is
/// measured against: each control period's commanded instrument velocity,
/// reached from the one before at the axis's configured acceleration. An
/// axis that keeps its acceleration limit can follow this and nothing
/// closer. The paper's ideal jumps to each velocity at once; every real axis
/// then trails it by v^2/2a for the whole motion (1.35 deg at 52 deg/s and
/// 1000 deg/s^2), a figure of the acceleration, not of the drive.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Ramp {
    pub velocity: f64,
    pub displacement: f64,
}

impl Ramp {
    /// Moves on by `dt_s` commanded at `commanded` (axis units per second).
    pub fn advance(&mut self, commanded: f64, dt_s: f64, acceleration: f64) {
        let commanded = if commanded.is_finite() {
            commanded
        } else {
            0.0
        };
        let dt = dt_s.max(0.0);
        let (v0, dv) = (self.velocity, commanded - self.velocity);
        let reach_s = if acceleration > 0.0 {
            dv.abs() / acceleration
        } else {
            f64::INFINITY
        };
        if reach_s <= dt {
            self.displacement += 0.5 * (v0 + commanded) * reach_s + commanded * (dt - reach_s);
            self.velocity = commanded;
        } else {
            let v1 = v0 + dv.signum() * acceleration * dt;
            self.displacement += 0.5 * (v0 + v1) * dt;
            self.velocity = v1;
        }
    }
}

/// The reference as control reports come: each report's command holds
/// from its time to the next report's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reference {
    ramp: Ramp,
    since_s: f64,
    commanded: f64,
    acceleration: f64,
}

impl Reference {
    /// From rest at `since_s`, where a report commanded `commanded`.
    pub fn new(since_s: f64, commanded: f64, acceleration: f64) -> Self {
        Reference {
            ramp: Ramp::default(),
            since_s,
            commanded,
            acceleration,
        }
    }

    /// The displacement at a report's `time_s`; that report commands
    /// `commanded` from then on.
    pub fn at(&mut self, time_s: f64, commanded: f64) -> f64 {
        self.ramp
            .advance(self.commanded, time_s - self.since_s, self.acceleration);
        self.since_s = time_s;
        self.commanded = commanded;
        self.ramp.displacement
    }
}

/// One control tick of a step, relative to the step's start.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepSample {
    /// Since the motion began.
    pub t_s: f64,
    /// Displacement of the paper's ideal profile, the commanded velocity
    /// integrated at once (axis units).
    pub ideal: f64,
    /// Displacement of the acceleration-limited command (`Ramp`): what the
    /// tracking error is measured against.
    pub reference: f64,
    /// Measured displacement: the simulator's truth, a camera's, or the
    /// console's estimate from the clamped carts.
    pub measured: f64,
    pub handover: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    pub step: Step,
    pub samples: Vec<StepSample>,
    pub handovers: u64,
}

impl StepResult {
    /// The tracking error: against the acceleration-limited command.
    pub fn abs_errors(&self) -> impl Iterator<Item = f64> + '_ {
        self.samples
            .iter()
            .map(|s| (s.measured - s.reference).abs())
    }

    /// Against the paper's instant ideal (its definition, for comparison).
    pub fn ideal_abs_errors(&self) -> impl Iterator<Item = f64> + '_ {
        self.samples.iter().map(|s| (s.measured - s.ideal).abs())
    }
}

/// Where a step's measurement comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Truth {
    /// The simulator's instrument.
    Simulator,
    /// The console's estimate (integrated clamped-cart motion), to be
    /// replaced by an external measurement with `experiment analyze`.
    Estimate,
}

/// How the run goes: simulated time or the wall clock.
pub enum Pace {
    Virtual,
    RealTime(crate::control::Clock),
}

/// Sleeps until one period after `next` and moves `next` there; a tick
/// already late goes on from now (never two at once after a late one).
pub(crate) fn sleep_until_next(next: &mut std::time::Instant, period_s: f64) {
    *next += std::time::Duration::from_secs_f64(period_s);
    let wait = next.saturating_duration_since(std::time::Instant::now());
    if wait.is_zero() {
        *next = std::time::Instant::now();
    } else {
        std::thread::sleep(wait);
    }
}

/// Control ticks at a pace: in simulated time one period after another,
/// in real time at the wall clock's next period (never two at once after a
/// late one: the loop goes on from where it is).
pub(crate) struct Pacer {
    pace: Pace,
    pub(crate) period_s: f64,
    now_s: f64,
    next: std::time::Instant,
}

impl Pacer {
    pub(crate) fn new(pace: Pace, period_s: f64) -> Self {
        let now_s = match &pace {
            Pace::Virtual => 0.0,
            Pace::RealTime(c) => {
                // A control loop at the wall clock keeps its period as the
                // console's does: ahead of every normal process, where
                // granted.
                crate::link::ask_realtime();
                c.now_s()
            }
        };
        Pacer {
            pace,
            period_s,
            now_s,
            next: std::time::Instant::now(),
        }
    }

    pub(crate) fn now_s(&self) -> f64 {
        self.now_s
    }

    /// Waits for the next tick; its time.
    pub(crate) fn next(&mut self) -> f64 {
        match &self.pace {
            Pace::Virtual => self.now_s += self.period_s,
            Pace::RealTime(clock) => {
                sleep_until_next(&mut self.next, self.period_s);
                self.now_s = clock.now_s();
            }
        }
        self.now_s
    }
}

/// How long a run waits for the robot to answer well before it starts
/// anyway (and its report shows what went wrong).
const READY_WITHIN_S: f64 = 10.0;

/// Ticks `command` (motion or not, as it says) until the robot has
/// answered well for `settle_s` in a row (telemetry and no link error: a
/// link to firmware first says hello and arms), or `READY_WITHIN_S` has
/// passed. The time of the next tick and the last report.
pub(crate) fn idle_until_ready(
    control: &mut ControlLoop,
    command: &mut OperatorCommand,
    clock: &mut Pacer,
    settle_s: f64,
) -> (f64, Option<ControlReport>) {
    let mut now = clock.now_s();
    let begin_s = now;
    let mut ready_since = None;
    loop {
        command.issued_s = now;
        let r = control.tick(now, command);
        let good = r.drive.is_some() && r.link_error.is_none();
        let since = if good {
            *ready_since.get_or_insert(now)
        } else {
            ready_since = None;
            now
        };
        now = clock.next();
        if now - since >= settle_s - 1e-9 || now - begin_s > READY_WITHIN_S {
            return (now, Some(r));
        }
    }
}

/// What a run reports as it goes.
pub trait Progress {
    fn step(&mut self, step: &Step, of: usize, fraction: f64, left_s: f64);
}

impl<F: FnMut(&Step, usize, f64, f64)> Progress for F {
    fn step(&mut self, step: &Step, of: usize, fraction: f64, left_s: f64) {
        self(step, of, fraction, left_s)
    }
}

pub struct Run {
    pub results: Vec<StepResult>,
    /// Interrupted by the operator (the robot brought to rest first).
    pub interrupted: bool,
    /// Faults and link errors seen, with their times.
    pub problems: Vec<String>,
}

/// Makes the control loop for an instrument: on the simulator a fresh robot
/// per instrument (as if it were exchanged); on a real robot the one link.
pub type MakeControl<'a> = dyn FnMut(usize) -> Result<ControlLoop, String> + 'a;

/// The instrument velocity a report's step commanded on `axis` (none: at
/// rest).
pub(crate) fn commanded(r: &ControlReport, axis: Axis) -> f64 {
    r.drive.map_or(0.0, |d| d.commanded[axis])
}

/// One control tick at the pace's next time: the command re-issued, the
/// report recorded.
struct Ticker<'a> {
    clock: Pacer,
    now: f64,
    recorder: Option<&'a mut Recorder>,
}

impl Ticker<'_> {
    fn tick(&mut self, control: &mut ControlLoop, command: &mut OperatorCommand) -> ControlReport {
        self.now = self.clock.next();
        command.issued_s = self.now;
        let report = control.tick(self.now, command);
        if let Some(r) = self.recorder.as_deref_mut() {
            r.write_report(&report);
        }
        report
    }

    fn event(&mut self, event: &StepEvent) {
        let now = self.now;
        if let Some(r) = self.recorder.as_deref_mut() {
            r.write(Topic::Experiment, now, &crate::record::EventBody { event });
        }
    }

    /// Every axis to rest, grippers as they are.
    fn halt(&mut self, control: &mut ControlLoop, command: &mut OperatorCommand) {
        command.halt = true;
        command.jog = PerAxis::default();
        let until = self.now + 2.0;
        while self.now < until {
            if self.tick(control, command).at_rest {
                break;
            }
        }
    }
}

/// Runs the steps. Every control report goes to the recorder. An interrupt
/// (or a link fault) brings the robot to rest and ends the run after the
/// steps completed so far.
pub fn run(
    make_control: &mut MakeControl,
    steps: &[Step],
    truth: Truth,
    pace: Pace,
    recorder: Option<&mut Recorder>,
    interrupt: &AtomicBool,
    progress: &mut dyn Progress,
) -> Run {
    let total_s: f64 = steps.iter().map(Step::duration_s).sum();
    let mut done_s = 0.0;
    let clock = Pacer::new(pace, 0.0);
    let now = clock.now_s();
    let mut t = Ticker {
        clock,
        now,
        recorder,
    };
    let mut out = Run {
        results: Vec::new(),
        interrupted: false,
        problems: Vec::new(),
    };
    let mut control: Option<(usize, ControlLoop)> = None;
    let mut command = OperatorCommand::halt(now);
    'steps: for (k, step) in steps.iter().enumerate() {
        if control
            .as_ref()
            .is_none_or(|(i, _)| *i != step.instrument_index)
        {
            if let Some((_, c)) = &mut control {
                t.halt(c, &mut command);
            }
            match make_control(step.instrument_index) {
                Ok(c) => {
                    t.clock.period_s = c.period_s();
                    control = Some((step.instrument_index, c));
                }
                Err(e) => {
                    out.problems.push(e);
                    break 'steps;
                }
            }
            command = OperatorCommand::halt(t.now);
            command.instrument = step.instrument_index;
        }
        let Some((_, c)) = &mut control else { break };
        let axis = step.axis;
        command.halt = false;
        command.exchange = ExchangeRequest::None;
        command.jog = PerAxis::default();
        command.zero_seq += 1;
        // Rest: the follower reaches where the strategy keeps it.
        let rest_until = t.now + 2.0 * REST_S;
        let mut last = None;
        while t.now < rest_until - 1e-9 {
            last = Some(t.tick(c, &mut command));
        }
        let start_s = t.now;
        let measured_of = |r: &ControlReport| match truth {
            Truth::Simulator => r.truth.unwrap_or(r.instrument)[axis],
            Truth::Estimate => r.instrument[axis],
        };
        let (ideal0, measured0) = last
            .as_ref()
            .map_or((0.0, 0.0), |r| (r.ideal[axis], measured_of(r)));
        let handovers0 = last.as_ref().map_or(0, |r| r.handovers);
        // The reference from rest at the step's start; each report's
        // command covers the time to the next report.
        let acceleration = c.acceleration()[axis];
        let mut reference = last
            .as_ref()
            .map_or(Reference::new(start_s, 0.0, acceleration), |r| {
                Reference::new(r.time_s, commanded(r, axis), acceleration)
            });
        t.event(&StepEvent::Start { step: step.clone() });
        command.jog[axis] = AxisJog {
            velocity: step.velocity,
            until_s: start_s + step.motion_s(),
            since_s: start_s,
            exact: false,
        };
        let end_s = start_s + step.motion_s() + REST_S;
        let mut result = StepResult {
            step: step.clone(),
            samples: Vec::new(),
            handovers: 0,
        };
        let mut last_progress = f64::NEG_INFINITY;
        while t.now < end_s - 1e-9 {
            if interrupt.load(Ordering::Relaxed) {
                out.interrupted = true;
                t.event(&StepEvent::Interrupted { index: step.index });
                break 'steps;
            }
            let r = t.tick(c, &mut command);
            if let Some(e) = &r.link_error {
                out.problems.push(format!("{:.2} s: {e}", r.time_s));
                t.event(&StepEvent::Interrupted { index: step.index });
                break 'steps;
            }
            for f in &r.faults {
                out.problems.push(format!("{:.2} s: {f}", r.time_s));
            }
            result.samples.push(StepSample {
                t_s: t.now - start_s,
                ideal: r.ideal[axis] - ideal0,
                reference: reference.at(r.time_s, commanded(&r, axis)),
                measured: measured_of(&r) - measured0,
                handover: r.drive.is_some_and(|d| d.handover),
            });
            result.handovers = r.handovers - handovers0;
            if t.now - last_progress > 0.1 {
                last_progress = t.now;
                let into = 2.0 * REST_S + (t.now - start_s);
                progress.step(
                    step,
                    steps.len(),
                    (k as f64 + into / step.duration_s()) / steps.len() as f64,
                    (total_s - done_s - into).max(0.0),
                );
            }
        }
        t.event(&StepEvent::End { index: step.index });
        done_s += step.duration_s();
        out.results.push(result);
    }
    // To rest, grippers as they are, however the run ended.
    if let Some((_, c)) = &mut control {
        t.halt(c, &mut command);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::Ramp;

    /// Stepped in `n` periods of `dt` at `v`.
    fn ramped(steps: &[(f64, usize)], dt: f64, a: f64) -> Ramp {
        let mut r = Ramp::default();
        for &(v, n) in steps {
            for _ in 0..n {
                r.advance(v, dt, a);
            }
        }
        r
    }

    #[test]
    fn the_reference_trails_a_step_by_v2_over_2a_and_makes_it_up_at_the_stop() {
        // 52 deg/s at 1000 deg/s^2 for 2 s: 104 deg commanded, 52^2/2000
        // behind while moving; the stop gives it back.
        let (v, a, dt) = (52.0, 1000.0, 0.005);
        let moving = ramped(&[(v, 400)], dt, a);
        assert!((moving.velocity - v).abs() < 1e-12);
        assert!((moving.displacement - (104.0 - v * v / (2.0 * a))).abs() < 1e-9);
        let stopped = ramped(&[(v, 400), (0.0, 100)], dt, a);
        assert_eq!(stopped.velocity, 0.0);
        assert!((stopped.displacement - 104.0).abs() < 1e-9);
    }

    #[test]
    fn a_reversal_brakes_through_zero_at_the_acceleration() {
        // From +20 to -20 at 1000: 40 ms to turn, 0 net travel in it.
        let (a, dt) = (1000.0, 0.001);
        let at_speed = ramped(&[(20.0, 100)], dt, a);
        let turned = ramped(&[(20.0, 100), (-20.0, 40)], dt, a);
        assert!((turned.velocity + 20.0).abs() < 1e-9);
        assert!((turned.displacement - at_speed.displacement).abs() < 1e-9);
        // Halfway through the turn it is at rest, 0.2 mm further on.
        let half = ramped(&[(20.0, 100), (-20.0, 20)], dt, a);
        assert!(half.velocity.abs() < 1e-9);
        assert!((half.displacement - at_speed.displacement - 0.2).abs() < 1e-9);
    }

    #[test]
    fn a_period_that_reaches_the_command_inside_it_is_integrated_in_two_parts() {
        // 0 -> 3 at 1000 in 3 ms of a 5 ms period: 4.5 um ramping, then 6 um.
        let mut r = Ramp::default();
        r.advance(3.0, 0.005, 1000.0);
        assert_eq!(r.velocity, 3.0);
        assert!((r.displacement - (0.0045 + 0.006)).abs() < 1e-12);
        // Not a number commands rest; no time moves nothing.
        r.advance(f64::NAN, 0.0, 1000.0);
        assert!((r.displacement - 0.0105).abs() < 1e-12);
        r.advance(f64::NAN, 0.003, 1000.0);
        assert_eq!(r.velocity, 0.0);
    }
}
