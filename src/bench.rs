//! The drive benchmark: the highest velocity a strategy holds continuously
//! on the simulator, found by search.
//!
//! A velocity is held when a tracking run at it ends with a relative
//! tracking error under 1 %, zero fault events, at least one gripper clamped
//! at every substep, and the instrument never told to move slower than
//! commanded (a strategy that falls behind has to slow the leader before its
//! stroke runs out, so a shortfall means the velocity was not held) nor a
//! command corrected by the drive's guard. The search scans upwards in small steps and
//! reports the highest velocity below the first one that is not held, refined
//! by bisection: it never assumes that holding is monotone beyond that.

use crate::config::{Config, StrategyName};
use crate::tracking::{self, Move, TrackingReport, TrackingSpec};
use serde::Serialize;

/// The motions of the benchmark.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Motion {
    /// Translation over 200 mm.
    Translation,
    /// Rotation over 720 deg.
    Rotation,
    /// Both at once, each at the same fraction of its bound.
    Combined,
}

pub const TRANSLATION_MM: f64 = 200.0;
pub const ROTATION_DEG: f64 = 720.0;

/// Relative tracking error a held velocity stays under.
pub const MAX_RELATIVE_ERROR_PCT: f64 = 1.0;

/// Whether `report` shows the velocity held.
pub fn held(report: &TrackingReport) -> bool {
    report.relative_error_pct < MAX_RELATIVE_ERROR_PCT
        && report.fault_events == 0
        && report.min_clamped_grippers >= 1
        && report.guard_interventions == 0
        && report.shortfall_steps == 0
}

/// A configuration that lets the operator command any speed the axes can
/// reach, so the search is not cut off by the configured limits.
pub fn unlimited(config: &Config) -> Config {
    let mut c = config.clone();
    c.translation.velocity_limit_mm_s = c.translation.return_speed_mm_s;
    c.rotation.velocity_limit_deg_s = c.rotation.return_speed_deg_s;
    c
}

/// Tracking spec for `motion` at `scale` times `reference` (mm/s, deg/s).
pub fn spec(motion: Motion, scale: f64, reference: (f64, f64)) -> TrackingSpec {
    let trans = Some(Move {
        velocity: scale * reference.0,
        distance: TRANSLATION_MM,
    });
    let rot = Some(Move {
        velocity: scale * reference.1,
        distance: ROTATION_DEG,
    });
    match motion {
        Motion::Translation => TrackingSpec { trans, rot: None },
        Motion::Rotation => TrackingSpec { trans: None, rot },
        Motion::Combined => TrackingSpec { trans, rot },
    }
}

/// Runs `motion` at `scale` x `reference`.
pub fn run_at(
    config: &Config,
    strategy: StrategyName,
    motion: Motion,
    scale: f64,
    reference: (f64, f64),
) -> TrackingReport {
    tracking::run(
        &unlimited(config),
        strategy,
        &spec(motion, scale, reference),
        |_| {},
    )
}

/// Highest scale of `reference` that is held, searched in steps of `step`
/// up to `max_scale`, then refined by bisection to `step / 16`. Returns the
/// scale and the report of the run at that scale (None if even the first
/// step is not held).
pub fn max_held_scale(
    config: &Config,
    strategy: StrategyName,
    motion: Motion,
    reference: (f64, f64),
    step: f64,
    max_scale: f64,
) -> Option<(f64, TrackingReport)> {
    let mut best: Option<(f64, TrackingReport)> = None;
    let mut scale = step;
    let mut failed_at = None;
    while scale <= max_scale + 1e-12 {
        let r = run_at(config, strategy, motion, scale, reference);
        if held(&r) {
            best = Some((scale, r));
        } else {
            failed_at = Some(scale);
            break;
        }
        scale += step;
    }
    let (mut lo, mut lo_report) = best?;
    if let Some(mut hi) = failed_at {
        while hi - lo > step / 16.0 {
            let mid = 0.5 * (lo + hi);
            let r = run_at(config, strategy, motion, mid, reference);
            if held(&r) {
                lo = mid;
                lo_report = r;
            } else {
                hi = mid;
            }
        }
    }
    Some((lo, lo_report))
}
