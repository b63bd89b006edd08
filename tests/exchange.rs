//! The instrument exchange as a state machine, on the drive and the
//! simulator: every step in order, cancel at every step, a halt in every
//! step, and the one exception to "a gripper always holds" exactly during
//! the free phases and nowhere else.

use roboevi::config::{Config, StrategyName};
use roboevi::drive::{Drive, ExchangePhase, ExchangeRequest, Intent};
use roboevi::robot::{CartId, GripState, PerAxis};
use roboevi::sim::SimRobot;

struct Rig {
    robot: SimRobot,
    drive: Drive,
    period: f64,
    /// Phases seen, in order, without repeats.
    phases: Vec<ExchangePhase>,
}

impl Rig {
    /// A robot that has moved for a while, so that the carts are away from
    /// the loading pose and the follower somewhere along its stroke.
    fn moved(strategy: StrategyName) -> Rig {
        let config = Config::default();
        let mut rig = Rig {
            robot: SimRobot::from_config(&config),
            drive: Drive::with_strategy(&config, strategy),
            period: config.control_period_s(),
            phases: Vec::new(),
        };
        rig.run(Intent::velocity(12.0, 30.0), 1.7);
        rig.run(Intent::velocity(0.0, 0.0), 0.3);
        rig
    }

    /// Steps for `duration_s`, checking the invariants on every step.
    fn run(&mut self, intent: Intent, duration_s: f64) {
        for _ in 0..(duration_s / self.period).round() as usize {
            let tel = self.robot.telemetry();
            let o = self.drive.step(&intent, &tel);
            // The simulator is told while the instrument is free on purpose.
            let free = o.exchange.is_some_and(|p| p.instrument_free());
            self.robot.set_exchange(free);
            self.robot.step(&o.setpoint, self.period);
            let clamped = self.robot.telemetry().clamped_count();
            if clamped == 0 {
                assert!(
                    free,
                    "no gripper holds outside the free phases: {:?}",
                    o.exchange
                );
            }
            if let Some(p) = o.exchange {
                if self.phases.last() != Some(&p) {
                    self.phases.push(p);
                }
            }
            assert!(
                !o.guard.any() || free,
                "guard corrected the exchange: {:?} in {:?}",
                o.guard,
                o.exchange
            );
            assert!(self.robot.faults().is_empty(), "{}", self.robot.faults()[0]);
        }
    }

    fn run_until(&mut self, intent: Intent, phase: ExchangePhase, max_s: f64) {
        let mut t = 0.0;
        while self.phases.last() != Some(&phase) {
            assert!(t < max_s, "{phase:?} not reached; seen {:?}", self.phases);
            self.run(intent, self.period);
            t += self.period;
        }
    }

    fn instrument(&self) -> PerAxis<f64> {
        let i = self.robot.instrument();
        PerAxis::new(i.trans.position, i.rot.position)
    }

    fn both_clamped(&self) -> bool {
        let t = self.robot.telemetry();
        CartId::ALL
            .iter()
            .all(|&c| t.carts[c].grip == GripState::Clamped)
    }
}

const OPEN: Intent = Intent {
    exchange: ExchangeRequest::Open,
    ..Intent::HALT
};

fn open() -> Intent {
    Intent {
        halt: false,
        ..OPEN
    }
}

fn close() -> Intent {
    Intent {
        exchange: ExchangeRequest::Close,
        ..open()
    }
}

#[test]
fn every_step_in_order_and_the_instrument_does_not_move() {
    for strategy in [StrategyName::Paper, StrategyName::Adaptive] {
        let mut rig = Rig::moved(strategy);
        let before = rig.instrument();
        rig.run_until(open(), ExchangePhase::Free, 5.0);
        use ExchangePhase::*;
        // In order, each once; a step already done (a follower waiting at
        // home, which is the pose, for `paper`) passes at once.
        let order = [
            FollowerToPose,
            FollowerClamps,
            LeaderReleases,
            LeaderToPose,
            LeaderClamps,
            Releasing,
            Free,
        ];
        let expected: Vec<_> = order
            .iter()
            .copied()
            .filter(|p| rig.phases.contains(p))
            .collect();
        assert_eq!(rig.phases, expected, "{strategy:?}");
        for p in [
            FollowerClamps,
            LeaderReleases,
            LeaderClamps,
            Releasing,
            Free,
        ] {
            assert!(
                rig.phases.contains(&p),
                "{strategy:?}: {p:?} missing from {:?}",
                rig.phases
            );
        }
        if strategy == StrategyName::Adaptive {
            assert_eq!(rig.phases.len(), order.len());
        }
        // Both carts at the loading pose, both open.
        let t = rig.robot.telemetry();
        for c in CartId::ALL {
            assert!(
                t.carts[c].axes.trans.position.abs() < 0.02,
                "{c}: {:?}",
                t.carts[c]
            );
            assert!(
                t.carts[c].axes.rot.position.abs() < 0.02,
                "{c}: {:?}",
                t.carts[c]
            );
            assert_eq!(t.carts[c].grip, GripState::Released);
        }
        let during = rig.instrument();
        assert!(
            (during.trans - before.trans).abs() < 1e-9 && (during.rot - before.rot).abs() < 1e-9
        );
        // Free for as long as the operator takes.
        rig.run(open(), 2.0);
        assert_eq!(rig.robot.telemetry().clamped_count(), 0);
        rig.run_until(close(), Done, 1.0);
        assert!(rig.both_clamped());
        // Driving resumes.
        rig.run(Intent::velocity(10.0, 0.0), 2.0);
        assert!(rig.instrument().trans > during.trans + 15.0);
        assert_eq!(rig.drive.exchange_phase(), None);
    }
}

#[test]
fn cancel_at_every_step_clamps_again_without_moving_the_instrument() {
    use ExchangePhase::*;
    for at in [
        FollowerToPose,
        FollowerClamps,
        LeaderReleases,
        LeaderToPose,
        LeaderClamps,
        Releasing,
        Free,
    ] {
        let mut rig = Rig::moved(StrategyName::Adaptive);
        let before = rig.instrument();
        rig.run_until(open(), at, 5.0);
        rig.run_until(close(), Done, 2.0);
        assert!(rig.both_clamped(), "cancelled in {at:?}");
        let after = rig.instrument();
        assert!(
            (after.trans - before.trans).abs() < 1e-9,
            "{at:?}: moved {}",
            after.trans - before.trans
        );
        assert!((after.rot - before.rot).abs() < 1e-9);
        // The exception happened only if the grippers had begun to open.
        let opened = rig.phases.contains(&Releasing);
        assert_eq!(
            opened,
            matches!(at, Releasing | Free),
            "{at:?}: {:?}",
            rig.phases
        );
        rig.run(Intent::velocity(-10.0, 20.0), 1.5);
        // Driving resumes. Its first cycle starts from wherever the cancel
        // left the carts clamped, so the instrument may be slowed briefly:
        // at least 14 of the 15 mm.
        let moved = rig.instrument().trans - after.trans;
        assert!(
            moved < -14.0 && moved > -15.0,
            "{at:?}: moved {moved} after the cancel"
        );
    }
}

#[test]
fn a_halt_in_any_step_stops_the_axes_and_keeps_the_grippers() {
    use ExchangePhase::*;
    for at in [
        FollowerToPose,
        FollowerClamps,
        LeaderReleases,
        LeaderToPose,
        LeaderClamps,
        Releasing,
        Free,
    ] {
        let mut rig = Rig::moved(StrategyName::Adaptive);
        rig.run_until(open(), at, 5.0);
        let grips_before = rig.robot.telemetry().carts.0.map(|c| c.grip);
        rig.run(Intent::HALT, 0.5);
        let t = rig.robot.telemetry();
        for c in CartId::ALL {
            assert!(
                t.carts[c].axes.trans.velocity == 0.0 && t.carts[c].axes.rot.velocity == 0.0,
                "{at:?} {c}"
            );
            let (b, a) = (grips_before[c.index()], t.carts[c].grip);
            let same_way = b == a
                || (b == GripState::Clamping && a == GripState::Clamped)
                || (b == GripState::Releasing && a == GripState::Released);
            assert!(same_way, "{at:?} {c}: {b:?} -> {a:?}");
        }
        // The halt does not advance the exchange.
        assert_eq!(rig.drive.exchange_phase(), Some(at), "halted in {at:?}");
        // After the halt the exchange goes on where it was.
        rig.run_until(open(), Free, 5.0);
        rig.run_until(close(), Done, 2.0);
        assert!(rig.both_clamped());
    }
}
