//! Goal of the drive in real operation: after a change of command at any
//! phase of the handover cycle the instrument follows the
//! acceleration-limited command (stall <= 60 ms, shortfall <= 0.2 mm and
//! 0.5 deg), through the console's control loop on the simulator.

use roboevi::config::{Config, StrategyName};
use roboevi::experiment::transients::{changes, run_case};

/// Every change at the full velocity limits, where the shared cycle of
/// both axes has the least to spare (both at their limits are 90 % of the
/// combined bound), at 25 phases of the cycle. Each of these failed at some
/// phase before: adding rotation (up to 3.1 mm: the follower parked for
/// translation only, and its clamp waiting for the leader's rotation ramp),
/// removing it (0.6 mm), reversing both (0.7 mm: a leader that just took
/// over at its rear end, the follower already on its way back), a start
/// after retracting (1.9 mm: the leader at rest at its front end).
#[test]
fn every_change_at_the_limits_costs_nothing_at_any_phase() {
    let config = Config::default();
    let at_limits: Vec<_> = changes()
        .into_iter()
        .filter(|c| c.name.ends_with("at 100%"))
        .collect();
    assert_eq!(at_limits.len(), 7);
    let mut worst = Vec::new();
    for change in &at_limits {
        for i in 0..25 {
            let phase = f64::from(i) / 25.0;
            let c = run_case(&config, StrategyName::Adaptive, change, phase);
            assert_eq!(c.faults, 0, "{c:?}");
            if c.stall_ms > 60.0 || c.shortfall_mm > 0.2 || c.shortfall_deg > 0.5 {
                worst.push(format!(
                    "{} at phase {phase:.2}: {} ms, {:.3} mm, {:.2} deg",
                    c.change, c.stall_ms, c.shortfall_mm, c.shortfall_deg
                ));
            }
        }
    }
    assert!(worst.is_empty(), "{worst:#?}");
}

/// The paper's Algorithm 1, measured the same way, does fall behind: the
/// measurement can fail (a reversal of both axes at the limits costs it
/// millimetres at some phase).
#[test]
fn the_papers_algorithm_falls_behind_where_the_goal_is_not_met() {
    let config = Config::default();
    let change = changes()
        .into_iter()
        .find(|c| c.name == "reverse both at 100%")
        .unwrap();
    let worst = (0..25)
        .map(|i| run_case(&config, StrategyName::Paper, &change, f64::from(i) / 25.0))
        .map(|c| c.shortfall_mm)
        .fold(0.0, f64::max);
    assert!(worst > 1.0, "{worst}");
}
