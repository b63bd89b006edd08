//! A control loop that stalls (the scheduler, a loaded machine, SIGSTOP,
//! a USB hiccup) never drives a cart into a hard end, never clamps or
//! releases at a velocity mismatch: the robot brakes by itself once its
//! setpoint's lifetime runs out, and the drive keeps every axis able to stop
//! clear of its ends after running on for that long.
//!
//! Each case jogs on the simulated robot through the console's own control
//! loop, then freezes the loop once, at one of 400 instants spread over a
//! whole handover cycle, for 20, 50, 100 or 1000 ms; after the freeze the
//! command is either stale (the console froze too) or fresh (only the
//! control thread was late). Both strategies, every speed preset,
//! translation, rotation and both at once.

use roboevi::config::{Config, StrategyName};
use roboevi::control::{AxisJog, ControlLoop, OperatorCommand};
use roboevi::link::SimLink;
use roboevi::robot::{Axis, PerAxis};

const STALLS_S: [f64; 4] = [0.02, 0.05, 0.1, 1.0];
const INSTANTS: usize = 400;

fn jog(v: PerAxis<f64>, now_s: f64) -> OperatorCommand {
    let axis = |velocity: f64| AxisJog {
        velocity,
        until_s: now_s + 0.12,
        since_s: 0.0,
        exact: false,
    };
    OperatorCommand {
        jog: PerAxis::new(axis(v.trans), axis(v.rot)),
        halt: false,
        issued_s: now_s,
        ..OperatorCommand::halt(now_s)
    }
}

/// Fault events over every stall instant of one motion: (instants with a
/// fault, instants tried, examples).
fn sweep(strategy: StrategyName, v: PerAxis<f64>) -> (usize, usize, Vec<String>) {
    let mut config = Config::default();
    config.drive.strategy = strategy;
    let period = config.control_period_s();
    let mut base = ControlLoop::new(&config, Box::new(SimLink::new(&config)));
    // Into steady motion first.
    let mut t = 0.0;
    while t < 1.0 {
        let r = base.tick(t, &jog(v, t));
        assert!(
            r.faults.is_empty(),
            "a fault before any stall: {:?}",
            r.faults
        );
        t += period;
    }
    // One handover cycle: the leader's stroke at the slower of the axes'
    // speeds (as a fraction of their strokes).
    let axes = config.axes();
    let cycle_s = Axis::ALL
        .iter()
        .filter(|&&a| v[a] != 0.0)
        .map(|&a| axes[a].stroke / v[a].abs())
        .fold(0.0, f64::max);
    let every = ((cycle_s / INSTANTS as f64 / period).floor() as usize).max(1);
    let (mut bad, mut tried, mut examples) = (0, 0, Vec::new());
    let mut k = 0;
    while tried < INSTANTS {
        if k % every == 0 {
            for stall_s in STALLS_S {
                for stale_after in [true, false] {
                    let mut c = base.try_clone().expect("the simulator can be copied");
                    let mut faults = Vec::new();
                    faults.extend(c.tick(t, &jog(v, t)).faults);
                    let frozen = jog(v, t);
                    let mut u = t + stall_s;
                    while u < t + stall_s + 0.3 {
                        let cmd = if stale_after { frozen } else { jog(v, u) };
                        faults.extend(c.tick(u, &cmd).faults);
                        u += period;
                    }
                    if !faults.is_empty() {
                        bad += 1;
                        if examples.len() < 3 {
                            examples.push(format!(
                                "{stall_s} s stall at {t:.3} s (command {}): {}",
                                if stale_after { "stale" } else { "fresh" },
                                faults.join("; ")
                            ));
                        }
                    }
                }
            }
            tried += 1;
        }
        let r = base.tick(t, &jog(v, t));
        assert!(
            r.faults.is_empty(),
            "a fault without a stall: {:?}",
            r.faults
        );
        t += period;
        k += 1;
    }
    (bad, tried, examples)
}

fn sweep_strategy(strategy: StrategyName) {
    let config = Config::default();
    let limits = config.axes().map(|_, p| p.velocity_limit);
    let mut report = Vec::new();
    for pct in config.console.speed_presets_pct.clone() {
        let f = pct / 100.0;
        for v in [
            PerAxis::new(f * limits.trans, 0.0),
            PerAxis::new(0.0, -f * limits.rot),
            PerAxis::new(-f * limits.trans, f * limits.rot),
        ] {
            let (bad, tried, examples) = sweep(strategy, v);
            if bad > 0 {
                report.push(format!(
                    "{} at {:+.1} mm/s, {:+.1} deg/s: {bad} of {tried} instants fault, e.g. {examples:#?}",
                    strategy.as_str(),
                    v.trans,
                    v.rot
                ));
            }
        }
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
}

#[test]
fn adaptive_never_faults_when_the_control_loop_stalls() {
    sweep_strategy(StrategyName::Adaptive);
}

#[test]
fn paper_never_faults_when_the_control_loop_stalls() {
    sweep_strategy(StrategyName::Paper);
}

/// Ordinary jitter: the console's periods vary. Random operator plans on the
/// drive and the simulator, the robot stepped by the period that really
/// passed while the drive assumes the nominal one: no fault, ever, and one
/// gripper always clamped.
mod jitter {
    use proptest::prelude::*;
    use roboevi::config::{Config, StrategyName};
    use roboevi::drive::{Drive, Intent};
    use roboevi::sim::SimRobot;

    /// The worst period the status bar reports on a busy machine.
    const LATE_S: f64 = 0.0076;

    /// (seconds, halt if 0, translation and rotation as fractions of the limits)
    fn segment() -> impl Strategy<Value = (f64, u8, f64, f64)> {
        (0.02..2.0f64, 0u8..10, -1.0..1.0f64, -1.0..1.0f64)
    }

    /// `late`: the fraction of periods that take LATE_S; `spread`: otherwise
    /// each period is the nominal one times 1 + spread * U(0, 1).
    fn run(
        strategy: StrategyName,
        plan: &[(f64, u8, f64, f64)],
        late: f64,
        spread: f64,
        seed: u64,
    ) -> Result<(), TestCaseError> {
        let config = Config::default();
        let mut robot = SimRobot::from_config(&config);
        let mut drive = Drive::with_strategy(&config, strategy);
        let axes = config.axes();
        let period = config.control_period_s();
        let mut s = seed | 1;
        for &(d, k, t, r) in plan {
            let intent = if k == 0 {
                Intent::HALT
            } else {
                Intent::velocity(t * axes.trans.velocity_limit, r * axes.rot.velocity_limit)
            };
            for _ in 0..((d / period).round().max(1.0) as u64) {
                let o = drive.step(&intent, &robot.telemetry());
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (s >> 11) as f64 / (1u64 << 53) as f64;
                let dt = if u < late {
                    LATE_S
                } else {
                    period * (1.0 + spread * u)
                };
                robot.step(&o.setpoint, dt);
                prop_assert!(robot.faults().is_empty(), "fault: {}", robot.faults()[0]);
                prop_assert!(robot.min_clamped() >= 1);
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 160, max_shrink_iters: 50, failure_persistence: None, .. ProptestConfig::default() })]
        #[test]
        fn adaptive_rare_late_periods(plan in prop::collection::vec(segment(), 6..24), seed in any::<u64>()) {
            run(StrategyName::Adaptive, &plan, 0.02, 0.0, seed)?;
        }
        #[test]
        fn paper_rare_late_periods(plan in prop::collection::vec(segment(), 6..24), seed in any::<u64>()) {
            run(StrategyName::Paper, &plan, 0.02, 0.0, seed)?;
        }
        #[test]
        fn adaptive_periods_up_to_half_longer(plan in prop::collection::vec(segment(), 6..24), seed in any::<u64>()) {
            run(StrategyName::Adaptive, &plan, 0.0, 0.5, seed)?;
        }
        #[test]
        fn paper_periods_up_to_half_longer(plan in prop::collection::vec(segment(), 6..24), seed in any::<u64>()) {
            run(StrategyName::Paper, &plan, 0.0, 0.5, seed)?;
        }
    }
}
