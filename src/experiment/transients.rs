//! What a change of command costs: reversals, speed-ups, stop-and-go, a
//! start after motion the other way, adding or removing the second axis,
//! each at many phases of the handover cycle, through the console's own
//! control loop on the simulator in simulated time.
//!
//! From the instant of the change the instrument should follow the
//! acceleration-limited command: the reference starts where the instrument
//! is, at its velocity, and ramps to each new command at the axis's
//! acceleration. The **stall** is the time the instrument lags that
//! reference by more than 0.1 mm or 0.3 deg; the **shortfall** is what it
//! lags by at the end of the run, per axis (0 where it is ahead).

use super::{Pace, Pacer, Ramp, Robot};
use crate::config::{Config, StrategyName};
use crate::control::{AxisJog, ControlLoop, OperatorCommand};
use crate::robot::{Axis, PerAxis};
use serde::Serialize;

/// The lag that counts as a stall (mm, deg).
pub const STALL_LAG: PerAxis<f64> = PerAxis::new(0.1, 0.3);
/// Each run's instrument is inserted this far (mm) when it starts: no run
/// reaches the retraction limit at depth 0.
pub const INSERTED_MM: f64 = 500.0;
/// How long each run goes on after the change, seconds.
pub const AFTER_S: f64 = 2.5;
/// Motion before the change starts from rest this long before the phase
/// offsets begin (past its own start-up transient).
pub const SETTLE_S: f64 = 1.0;

/// One change of command: `before` (fractions of the velocity limits),
/// then each of `after` for its duration (the last one to the end).
#[derive(Clone, Debug, PartialEq)]
pub struct Change {
    pub name: String,
    pub before: PerAxis<f64>,
    pub after: Vec<(f64, PerAxis<f64>)>,
}

/// The changes the bench sweeps.
pub fn changes() -> Vec<Change> {
    let mut out = Vec::new();
    let only = |t: f64, r: f64| PerAxis::new(t, r);
    for s in [0.25, 0.5, 0.75, 1.0] {
        let pct = (s * 100.0) as u32;
        let mut add = |name: &str, before: PerAxis<f64>, after: Vec<(f64, PerAxis<f64>)>| {
            out.push(Change {
                name: format!("{name} at {pct}%"),
                before,
                after,
            })
        };
        add(
            "reverse translation",
            only(s, 0.0),
            vec![(0.0, only(-s, 0.0))],
        );
        add("reverse rotation", only(0.0, s), vec![(0.0, only(0.0, -s))]);
        add("reverse both", only(s, s), vec![(0.0, only(-s, -s))]);
        add(
            "stop and go",
            only(s, 0.0),
            vec![(0.3, only(0.0, 0.0)), (0.0, only(s, 0.0))],
        );
        add(
            "start after retracting",
            only(-s, 0.0),
            vec![(0.5, only(0.0, 0.0)), (0.0, only(s, 0.0))],
        );
        add("add rotation", only(s, 0.0), vec![(0.0, only(s, s))]);
        add("remove rotation", only(s, s), vec![(0.0, only(s, 0.0))]);
    }
    let presets = [0.25, 0.5, 0.75, 1.0];
    for (i, &from) in presets.iter().enumerate() {
        for &to in &presets[i + 1..] {
            let name = |axis: &str| {
                format!(
                    "speed-up {axis} {}% to {}%",
                    (from * 100.0) as u32,
                    (to * 100.0) as u32
                )
            };
            out.push(Change {
                name: name("translation"),
                before: only(from, 0.0),
                after: vec![(0.0, only(to, 0.0))],
            });
            out.push(Change {
                name: name("rotation"),
                before: only(0.0, from),
                after: vec![(0.0, only(0.0, to))],
            });
        }
    }
    out
}

/// One case's outcome.
#[derive(Clone, Debug, Serialize)]
pub struct Case {
    pub strategy: &'static str,
    pub change: String,
    /// Where in the handover cycle the change came, 0 to 1.
    pub phase: f64,
    pub stall_ms: f64,
    pub shortfall_mm: f64,
    pub shortfall_deg: f64,
    pub faults: usize,
}

/// Per strategy, the worst over its cases.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub strategy: &'static str,
    pub max_stall_ms: f64,
    pub max_shortfall_mm: f64,
    pub max_shortfall_deg: f64,
    pub faults: usize,
    pub cases: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct Transients {
    /// What it drove.
    pub robot: String,
    pub summary: Vec<Summary>,
    pub cases: Vec<Case>,
}

/// The time of one handover cycle at `v` (fractions of the limits): the
/// stroke over the speed of the faster-cycling axis.
fn cycle_s(config: &Config, v: PerAxis<f64>, limits: PerAxis<f64>) -> f64 {
    let strokes = PerAxis::new(config.translation.stroke_mm, config.rotation.stroke_deg);
    Axis::ALL
        .iter()
        .filter(|&&a| v[a] != 0.0)
        .map(|&a| strokes[a] / (v[a].abs() * limits[a]))
        .fold(f64::INFINITY, f64::min)
        .min(10.0)
}

/// Runs `change` for `strategy` with the change at `phase` of the cycle.
pub fn run_case(config: &Config, strategy: StrategyName, change: &Change, phase: f64) -> Case {
    run_case_traced(config, strategy, change, phase, |_, _| {})
}

/// `run_case`, with every control period's report and the lag at it (zero
/// before the change) passed to `trace`.
pub fn run_case_traced(
    config: &Config,
    strategy: StrategyName,
    change: &Change,
    phase: f64,
    trace: impl FnMut(&crate::control::ControlReport, PerAxis<f64>),
) -> Case {
    run_case_on(config, strategy, Robot::Simulator, change, phase, trace)
        .unwrap_or_else(|e| unreachable!("the in-process simulator always connects: {e}"))
}

/// `run_case_traced` on `robot`, in simulated time.
pub fn run_case_on(
    config: &Config,
    strategy: StrategyName,
    robot: Robot,
    change: &Change,
    phase: f64,
    trace: impl FnMut(&crate::control::ControlReport, PerAxis<f64>),
) -> Result<Case, String> {
    let mut config = config.clone();
    config.drive.strategy = strategy;
    let control = robot.control(&config)?;
    Ok(run_case_with(
        &config,
        control,
        Pace::Virtual,
        change,
        phase,
        trace,
    ))
}

/// `run_case_traced` on any control loop (its configuration `config`, the
/// strategy that of `config`), at either pace: in real time over a link to
/// firmware the lag is measured on the console's own estimate, and the
/// case starts once the robot answers.
pub fn run_case_with(
    config: &Config,
    mut control: ControlLoop,
    pace: Pace,
    change: &Change,
    phase: f64,
    mut trace: impl FnMut(&crate::control::ControlReport, PerAxis<f64>),
) -> Case {
    let strategy = config.drive.strategy;
    let period = config.control_period_s();
    let limits = PerAxis::new(
        config.translation.velocity_limit_mm_s,
        config.rotation.velocity_limit_deg_s,
    );
    let accel = PerAxis::new(
        config.translation.acceleration_mm_s2,
        config.rotation.acceleration_deg_s2,
    );
    let mut clock = Pacer::new(pace, period);
    let mut command = OperatorCommand::halt(clock.now_s());
    command.halt = false;
    // Inserted far enough that no run retracts it to its limit.
    command.inserted = (1, INSERTED_MM);
    let (t0, _) = super::idle_until_ready(&mut control, &mut command, &mut clock, 0.2);
    let change_at = t0 + SETTLE_S + phase * cycle_s(config, change.before, limits);
    let jog = |v: PerAxis<f64>, since_s: f64| PerAxis {
        trans: AxisJog {
            velocity: v.trans * limits.trans,
            since_s,
            until_s: f64::INFINITY,
            exact: false,
        },
        rot: AxisJog {
            velocity: v.rot * limits.rot,
            since_s,
            until_s: f64::INFINITY,
            exact: false,
        },
    };
    command.jog = jog(change.before, t0);
    // The segments after the change: (start, velocity as a fraction).
    let mut segments = Vec::new();
    let mut t = change_at;
    for (d, v) in &change.after {
        segments.push((t, *v));
        t += d;
    }
    let end_s = t + AFTER_S;
    // Over a link the robot hears of the change up to its delay later: the
    // reference starts when the instrument first answers the change, at
    // the latest one link delay after it (a drive that does not answer is
    // measured from there).
    let link_delay_s = control.link().latency_s();
    let mut last_truth: Option<PerAxis<f64>> = None;
    let mut steady_velocity = PerAxis::new(0.0, 0.0);
    let mut now = t0;
    let mut reference: Option<PerAxis<Ramp>> = None;
    let mut segment = 0;
    let mut stalled_s = 0.0;
    let mut lag = PerAxis::new(0.0, 0.0);
    let mut faults = 0;
    while now < end_s {
        if segment < segments.len() && now >= segments[segment].0 {
            command.jog = jog(segments[segment].1, now);
            segment += 1;
        }
        command.issued_s = now;
        let report = control.tick(now, &command);
        faults += report.faults.len();
        let next = clock.next();
        // In real time the periods vary: the reference moves on by each.
        let dt = next - now;
        let truth = report.truth.unwrap_or(report.instrument);
        let truth_velocity = last_truth.map_or(report.instrument_velocity, |l| {
            truth.map(|a, x| (x - l[a]) / period)
        });
        let before = last_truth.unwrap_or(truth);
        last_truth = Some(truth);
        if segment == 0 {
            steady_velocity = truth_velocity;
        }
        let answered = Axis::ALL
            .iter()
            .any(|&a| (truth_velocity[a] - steady_velocity[a]).abs() > 0.5 * accel[a] * period);
        // Only where the truth is known (in simulated time): the console's
        // own estimate over a real-time link is itself late and uneven, and
        // is measured from the change as it stands.
        let wait_s = if report.truth.is_some() {
            link_delay_s
        } else {
            0.0
        };
        if segment > 0 && (reference.is_some() || answered || now - change_at >= wait_s - 1e-9) {
            let target = segments[segment - 1].1;
            let start = |x: PerAxis<f64>| {
                x.map(|a, x| Ramp {
                    velocity: steady_velocity[a],
                    displacement: x,
                })
            };
            // The reference moves on at the acceleration-limited command.
            let advance = |r: &mut PerAxis<Ramp>, dt: f64| {
                for a in Axis::ALL {
                    r[a].advance(target[a] * limits[a], dt, accel[a]);
                }
            };
            let r = reference.get_or_insert_with(|| {
                if answered && wait_s > 0.0 {
                    // From the tick before the answer: it began in that
                    // period.
                    let mut r = start(before);
                    advance(&mut r, period);
                    r
                } else {
                    start(truth)
                }
            });
            lag = Axis::ALL.iter().fold(PerAxis::new(0.0, 0.0), |mut l, &a| {
                l[a] = (r[a].displacement - truth[a]) * x_sign(r[a].velocity, target[a]);
                l
            });
            // Only a lag counts: over a link the reference starts at the
            // control step after the instrument began to answer, up to a
            // period late, and the instrument is then ahead of it by up to
            // that period's ramp (0.4 deg reversing 39 deg/s at 5 ms).
            if Axis::ALL.iter().any(|&a| lag[a] > STALL_LAG[a]) {
                stalled_s += dt;
            }
            trace(&report, lag);
            advance(r, dt);
        }
        now = next;
    }
    Case {
        strategy: strategy.as_str(),
        change: change.name.clone(),
        phase,
        stall_ms: (stalled_s * 1e6).round() / 1e3,
        shortfall_mm: lag.trans.max(0.0),
        shortfall_deg: lag.rot.max(0.0),
        faults,
    }
}

/// A lag counts the same whichever way the axis moves.
fn x_sign(v: f64, target: f64) -> f64 {
    if target != 0.0 {
        target.signum()
    } else if v != 0.0 {
        v.signum()
    } else {
        1.0
    }
}

/// The sweep: every change, `phases` phase offsets, each strategy.
pub fn sweep(
    config: &Config,
    phases: usize,
    robot: Robot,
    mut progress: impl FnMut(f64),
) -> Result<Transients, String> {
    let changes = changes();
    let strategies = [StrategyName::Paper, StrategyName::Adaptive];
    let total = (changes.len() * phases * strategies.len()) as f64;
    let mut cases = Vec::new();
    for &s in &strategies {
        for c in &changes {
            for k in 0..phases {
                let phase = k as f64 / phases as f64;
                cases.push(run_case_on(config, s, robot, c, phase, |_, _| {})?);
                progress(cases.len() as f64 / total);
            }
        }
    }
    let summary = strategies
        .iter()
        .map(|s| {
            let mine: Vec<&Case> = cases.iter().filter(|c| c.strategy == s.as_str()).collect();
            let max = |f: fn(&Case) -> f64| mine.iter().map(|c| f(c)).fold(0.0, f64::max);
            Summary {
                strategy: s.as_str(),
                max_stall_ms: max(|c| c.stall_ms),
                max_shortfall_mm: max(|c| c.shortfall_mm),
                max_shortfall_deg: max(|c| c.shortfall_deg),
                faults: mine.iter().map(|c| c.faults).sum(),
                cases: mine.len(),
            }
        })
        .collect();
    Ok(Transients {
        robot: robot.describe(),
        summary,
        cases,
    })
}

/// The table: per strategy and change, the worst case.
pub fn text(t: &Transients) -> String {
    let mut s = format!(
        "On {}, in simulated time:\n\nstrategy  change                                   stall ms  shortfall mm  shortfall deg  faults\n",
        t.robot
    );
    for sum in &t.summary {
        let mut names: Vec<&str> = Vec::new();
        for c in t.cases.iter().filter(|c| c.strategy == sum.strategy) {
            if !names.contains(&c.change.as_str()) {
                names.push(&c.change);
            }
        }
        for name in names {
            let these: Vec<&Case> = t
                .cases
                .iter()
                .filter(|c| c.strategy == sum.strategy && c.change == name)
                .collect();
            let max = |f: fn(&Case) -> f64| these.iter().map(|c| f(c)).fold(0.0, f64::max);
            s += &format!(
                "{:<9} {:<40} {:>8.0} {:>13.3} {:>14.2} {:>7}\n",
                sum.strategy,
                name,
                max(|c| c.stall_ms),
                max(|c| c.shortfall_mm),
                max(|c| c.shortfall_deg),
                these.iter().map(|c| c.faults).sum::<usize>()
            );
        }
        s += &format!(
            "{:<9} {:<40} {:>8.0} {:>13.3} {:>14.2} {:>7}  ({} cases)\n",
            sum.strategy,
            "WORST",
            sum.max_stall_ms,
            sum.max_shortfall_mm,
            sum.max_shortfall_deg,
            sum.faults,
            sum.cases
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steady motion, no change of speed at all: nothing lags, nothing
    /// stalls (the measurement itself adds nothing).
    #[test]
    fn a_change_to_the_same_command_costs_nothing() {
        let same = Change {
            name: "none".into(),
            before: PerAxis::new(0.5, 0.0),
            after: vec![(0.0, PerAxis::new(0.5, 0.0))],
        };
        let c = run_case(&Config::default(), StrategyName::Adaptive, &same, 0.3);
        assert_eq!(c.faults, 0);
        assert!(c.shortfall_mm < 0.02, "{c:?}");
        assert_eq!(c.stall_ms, 0.0, "{c:?}");
    }

    /// A command of twice the velocity limit: the console holds the
    /// instrument to the limit, the reference does not, so the instrument
    /// falls behind for good; the measurement sees it (a stall of most of
    /// the run, a shortfall of about the limit times the run).
    #[test]
    fn an_instrument_that_falls_behind_is_a_stall_and_a_shortfall() {
        let config = Config::default();
        let change = Change {
            name: "beyond the limit".into(),
            before: PerAxis::new(0.5, 0.0),
            after: vec![(0.0, PerAxis::new(2.0, 0.0))],
        };
        let c = run_case(&config, StrategyName::Adaptive, &change, 0.0);
        assert!(c.stall_ms > 0.8 * AFTER_S * 1000.0, "{c:?}");
        let behind = 19.0 * AFTER_S;
        assert!(c.shortfall_mm > 0.8 * behind, "{c:?}");
    }

    /// Both axes reversed while the follower is clamping near its rear end
    /// (phases 0.2 to 0.3 of the cycle at 75 % of both limits): the leader
    /// has the room in the new direction and keeps leading; the follower
    /// stands down. Taking over from where it stood cost 0.56 mm.
    #[test]
    fn a_reversal_during_a_handover_keeps_the_leader_with_the_room() {
        let config = Config::default();
        let change = changes()
            .into_iter()
            .find(|c| c.name == "reverse both at 75%")
            .unwrap();
        for i in 0..=10 {
            let phase = 0.2 + 0.01 * f64::from(i);
            let c = run_case(&config, StrategyName::Adaptive, &change, phase);
            assert_eq!(c.faults, 0, "{c:?}");
            assert!(c.shortfall_mm <= 0.2 && c.shortfall_deg <= 0.5, "{c:?}");
            assert!(c.stall_ms <= 60.0, "{c:?}");
        }
    }
}
