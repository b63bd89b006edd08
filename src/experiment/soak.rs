//! The soak: random operator sessions through the console's own control
//! loop on the simulator, in simulated time, for as long as asked. The
//! operator jogs (either axis or both, either way, at any preset), reverses,
//! speeds up, stops, E-STOPs and resets, turns the wiggle assist on and
//! off, exchanges the instrument, lets the input go stale; the console
//! stalls now and then (its periods jitter, some run late, some stop for
//! long enough to trip the robot's watchdog, after which the operator
//! re-arms). The simulator checks its invariants at every substep (no
//! instrument unheld, clamped carts moving alike, no clamp or release at a
//! velocity mismatch, no cart at a hard end); each fault it records is a
//! violation.

use crate::config::Config;
use crate::control::{AxisJog, ControlLoop, OperatorCommand, Wiggle};
use crate::drive::{ExchangePhase, ExchangeRequest};
use crate::link::{Link, SimLink};
use crate::robot::{Axis, PerAxis};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// What a soak found.
#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    pub seed: u64,
    pub sim_seconds: f64,
    /// Faults the simulator recorded: 0 is the only pass.
    pub violations: u64,
    /// The first faults, as the simulator words them, with their time.
    pub first_violations: Vec<String>,
    pub wall_seconds: f64,
    /// Simulated seconds per wall-clock second.
    pub ratio: f64,
    pub control_ticks: u64,
    pub handovers: u64,
    /// How often each operator action and console mishap came.
    pub actions: BTreeMap<&'static str, u64>,
}

/// The operator's presets, as fractions of the velocity limits.
const PRESETS: [f64; 4] = [0.25, 0.5, 0.75, 1.0];

/// What the operator is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Doing {
    Jog,
    Stop,
    EStop,
    /// Exchange: opening until the grippers are free, then closing.
    Exchange {
        closing: bool,
    },
    /// The input stops arriving (a frozen terminal, a gamepad gone).
    StaleInput,
}

struct Operator {
    rng: StdRng,
    command: OperatorCommand,
    doing: Doing,
    until_s: f64,
    /// Per axis: the last jog's direction (a new jog may reverse it).
    sign: PerAxis<f64>,
    actions: BTreeMap<&'static str, u64>,
    instruments: usize,
    limits: PerAxis<f64>,
}

impl Operator {
    fn count(&mut self, what: &'static str) {
        *self.actions.entry(what).or_default() += 1;
    }

    /// The next thing to do, from `now_s`, given whether the robot is at
    /// rest (an exchange starts only from rest).
    fn next(&mut self, now_s: f64, at_rest: bool) {
        let c = &mut self.command;
        c.halt = false;
        c.disable = false;
        c.exchange = ExchangeRequest::None;
        c.jog = PerAxis::default();
        let roll: f64 = self.rng.random();
        let (doing, seconds) = if roll < 0.62 {
            (Doing::Jog, self.rng.random_range(0.05..4.0))
        } else if roll < 0.77 {
            (Doing::Stop, self.rng.random_range(0.02..1.0))
        } else if roll < 0.84 {
            (Doing::EStop, self.rng.random_range(0.05..1.5))
        } else if roll < 0.90 && at_rest {
            (Doing::Exchange { closing: false }, 20.0)
        } else {
            (Doing::StaleInput, self.rng.random_range(0.05..0.6))
        };
        self.doing = doing;
        self.until_s = now_s + seconds;
        match doing {
            Doing::Jog => {
                self.count("jog");
                let preset = PRESETS[self.rng.random_range(0..PRESETS.len())];
                // One axis or both: translation, rotation, combined.
                let axes = self.rng.random_range(0..3);
                for a in Axis::ALL {
                    let moves = match a {
                        Axis::Translation => axes != 1,
                        Axis::Rotation => axes != 0,
                    };
                    if !moves {
                        continue;
                    }
                    if self.rng.random_bool(0.4) {
                        self.sign[a] = -self.sign[a];
                        self.count("reversal");
                    }
                    let v = self.sign[a] * preset * self.limits[a];
                    self.command.jog[a] = AxisJog {
                        velocity: v,
                        since_s: now_s,
                        until_s: self.until_s,
                        exact: false,
                    };
                }
                self.command.wiggle = if self.rng.random_bool(0.1) {
                    self.count("wiggle");
                    Some(Wiggle {
                        amplitude_deg: self.rng.random_range(1.0..10.0),
                        frequency_hz: self.rng.random_range(0.5..3.0),
                        since_s: now_s,
                    })
                } else {
                    None
                };
            }
            Doing::Stop => {
                self.count("stop");
                self.command.halt = true;
            }
            Doing::EStop => {
                self.count("e-stop");
                self.command.halt = true;
                self.command.disable = true;
            }
            Doing::Exchange { .. } => {
                self.count("exchange");
                self.command.wiggle = None;
                self.command.exchange = ExchangeRequest::Open;
            }
            Doing::StaleInput => self.count("stale input"),
        }
    }
}

/// Runs random sessions for `sim_seconds` of robot time from `seed`;
/// `progress` hears the simulated seconds done now and then.
pub fn run(config: &Config, sim_seconds: f64, seed: u64, progress: impl FnMut(f64)) -> SoakReport {
    run_on(
        config,
        Box::new(SimLink::new(config)),
        sim_seconds,
        seed,
        progress,
    )
}

/// `run` on a given link (a test gives it a robot that is not what the
/// configuration says).
pub fn run_on(
    config: &Config,
    link: Box<dyn Link>,
    sim_seconds: f64,
    seed: u64,
    mut progress: impl FnMut(f64),
) -> SoakReport {
    let started = Instant::now();
    let period = config.control_period_s();
    let mut control = ControlLoop::new(config, link);
    let limits = PerAxis::new(
        config.translation.velocity_limit_mm_s,
        config.rotation.velocity_limit_deg_s,
    );
    let mut op = Operator {
        rng: StdRng::seed_from_u64(seed),
        command: OperatorCommand::halt(0.0),
        doing: Doing::Stop,
        until_s: 0.5,
        sign: PerAxis::new(1.0, 1.0),
        actions: BTreeMap::new(),
        instruments: config.instruments.len().max(1),
        limits,
    };
    let mut now = 0.0;
    let mut ticks = 0u64;
    let mut violations = 0u64;
    let mut first = Vec::new();
    let mut handovers = 0;
    let mut at_rest = true;
    let mut next_progress = 0.0;
    // After a link fault the operator looks, then re-arms.
    let mut rearm_at: Option<f64> = None;
    while now < sim_seconds {
        if now >= op.until_s {
            match op.doing {
                // An exchange ends when the drive says so, not on a clock.
                Doing::Exchange { .. } if now < op.until_s + 30.0 => {}
                _ => op.next(now, at_rest),
            }
        }
        if op.doing != Doing::StaleInput {
            op.command.issued_s = now;
        }
        let report = control.tick(now, &op.command);
        ticks += 1;
        handovers = report.handovers;
        at_rest = report.at_rest;
        for f in &report.faults {
            violations += 1;
            if first.len() < 10 {
                first.push(format!("{now:.3} s: {f}"));
            }
        }
        if let Doing::Exchange { closing } = op.doing {
            match report.exchange {
                Some(ExchangePhase::Free) if !closing => {
                    op.command.instrument = (op.command.instrument + 1) % op.instruments;
                    op.command.exchange = ExchangeRequest::Close;
                    op.doing = Doing::Exchange { closing: true };
                }
                None | Some(ExchangePhase::Done) if closing => {
                    op.command.exchange = ExchangeRequest::None;
                    op.count("exchange done");
                    // A look at the new instrument before going on.
                    op.doing = Doing::Stop;
                    op.command.halt = true;
                    op.until_s = now + 0.2;
                }
                _ => {}
            }
        }
        if report.link_error.is_some() && rearm_at.is_none() {
            rearm_at = Some(now + op.rng.random_range(0.1..1.0));
        }
        if rearm_at.is_some_and(|t| now >= t) {
            rearm_at = None;
            op.command.arm_seq += 1;
            op.count("re-arm");
        }
        // The console's period: a little jitter, now and then a late one,
        // rarely a stall long enough for the robot's own stops.
        let r: f64 = op.rng.random();
        let dt = if r < 0.0005 {
            op.count("console stall");
            op.rng.random_range(0.03..0.4)
        } else if r < 0.01 {
            op.count("late period");
            period * op.rng.random_range(1.5..4.0)
        } else {
            period * (1.0 + op.rng.random_range(-0.03..0.03))
        };
        now += dt;
        if now >= next_progress {
            progress(now);
            next_progress = now + 60.0;
        }
    }
    progress(sim_seconds.max(now));
    let wall_seconds = started.elapsed().as_secs_f64();
    SoakReport {
        seed,
        sim_seconds: now,
        violations,
        first_violations: first,
        wall_seconds,
        ratio: now / wall_seconds.max(1e-9),
        control_ticks: ticks,
        handovers,
        actions: op.actions,
    }
}

/// The report as the console prints it.
pub fn text(r: &SoakReport) -> String {
    let mut s = format!(
        "soak, seed {}: {:.0} simulated s in {:.1} s wall ({:.0}x real time), {} control periods, {} handovers\n",
        r.seed, r.sim_seconds, r.wall_seconds, r.ratio, r.control_ticks, r.handovers
    );
    let actions: Vec<String> = r.actions.iter().map(|(k, n)| format!("{k} {n}")).collect();
    s += &format!("  {}\n", actions.join(", "));
    s += &format!("violations: {}\n", r.violations);
    for v in &r.first_violations {
        s += &format!("  {v}\n");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SimRobot;

    /// The same seed runs the same sessions; another seed, others.
    #[test]
    fn a_seed_gives_the_same_sessions() {
        let config = Config::default();
        let a = run(&config, 120.0, 7, |_| {});
        let b = run(&config, 120.0, 7, |_| {});
        let c = run(&config, 120.0, 8, |_| {});
        assert_eq!(a.actions, b.actions);
        assert_eq!(
            (a.handovers, a.control_ticks),
            (b.handovers, b.control_ticks)
        );
        assert_ne!(a.actions, c.actions);
        assert_eq!(a.violations, 0, "{:?}", a.first_violations);
        // Every kind of action came up in two minutes.
        for kind in [
            "jog",
            "reversal",
            "stop",
            "e-stop",
            "stale input",
            "late period",
        ] {
            assert!(
                a.actions.get(kind).is_some_and(|&n| n > 0),
                "{kind}: {:?}",
                a.actions
            );
        }
    }

    /// Motors that brake at a tenth of what the configuration says: the
    /// drive plans for the figure it was told, carts run into their ends,
    /// and the soak counts each fault the simulator flags.
    #[test]
    fn what_the_simulator_flags_is_a_violation() {
        let config = Config::default();
        let mut weak = config.clone();
        weak.translation.acceleration_mm_s2 *= 0.1;
        weak.rotation.acceleration_deg_s2 *= 0.1;
        let mut link = SimLink::new(&config);
        *link.sim_mut() = SimRobot::from_config(&weak);
        let r = run_on(&config, Box::new(link), 120.0, 7, |_| {});
        assert!(r.violations > 0, "{r:?}");
        assert!(
            r.first_violations[0].contains("hard stroke end"),
            "{:?}",
            r.first_violations
        );
    }
}
