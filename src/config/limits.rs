//! How fast two alternating carts can move an instrument continuously.
//!
//! One cycle of a cart, instrument at V: clamping (t_c), fully clamped while
//! the other cart releases (t_r), sole leader (T_s), fully clamped while the
//! other clamps (t_c), releasing (t_r), free return (R). The other cart runs
//! the same cycle half a period later, so continuous holding needs T_s >= R,
//! and the travel while moving with the instrument, V (2 t_c + 2 t_r + R),
//! must fit the part of the stroke the homing leaves for it.
//!
//! With instant acceleration this gives the paper's eq. 5 (half the stroke,
//! follower homes to the centre) and its whole-stroke variant. With an
//! acceleration limit a, the free return must brake from +V, travel back and
//! reach +V again before clamping, and each end of the travel overshoots by
//! V^2 / (2a); the bound is then found by bisection on V.

use crate::robot::{Axis, AxisParams, PerAxis};
use serde::Serialize;

/// Where a released follower returns to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Homing {
    /// The centre of the stroke (the paper's home, (0, 0)): each cart drives
    /// over half its stroke per cycle, in either direction.
    Centre,
    /// The rear end of the stroke for the current direction: each cart drives
    /// over its whole stroke per cycle.
    WholeStroke,
}

/// Paper eq. 5 and its whole-stroke variant: instant acceleration.
pub fn instant_bound(p: &AxisParams, homing: Homing) -> f64 {
    let span = match homing {
        Homing::Centre => p.stroke / 2.0,
        Homing::WholeStroke => p.stroke,
    };
    span / (2.0 * p.clamp_time_s + 2.0 * p.release_time_s + span / p.return_speed)
}

/// Shortest rest-to-rest move over `distance` with acceleration `a` and top
/// speed `v_max` (a bang-bang profile, with a cruise when there is room).
pub fn rest_to_rest_time_s(distance: f64, a: f64, v_max: f64) -> f64 {
    let distance = distance.abs();
    if distance * a < v_max * v_max {
        2.0 * (distance / a).sqrt()
    } else {
        distance / v_max + v_max / a
    }
}

/// Whether instrument velocity `v` can be held continuously with the given
/// homing, accounting for the acceleration limit.
fn feasible_with_acceleration(p: &AxisParams, homing: Homing, v: f64) -> bool {
    feasible_guarded(p, homing, v, 0.0, 0.0)
}

/// The same, with the stroke's ends kept: `margin` clear of each hard end,
/// and at the front room to run on for `horizon_s` before braking (a
/// console that stalls; see `DriveParams::horizon_s`).
fn feasible_guarded(p: &AxisParams, homing: Homing, v: f64, margin: f64, horizon_s: f64) -> bool {
    let a = p.acceleration;
    let overshoot = v * v / (2.0 * a) + margin;
    // Only the leader's front end needs room to run on: a returning
    // follower is sent to a position, where the robot stops by itself.
    let front = v * horizon_s;
    // Travel while moving with the instrument. With centre homing the
    // follower approaches home from the other half of the stroke, so only
    // the braking overshoot past the far end has to fit in the half stroke.
    let travel = match homing {
        Homing::Centre => p.stroke / 2.0 - overshoot - front,
        Homing::WholeStroke => p.stroke - 2.0 * overshoot - front,
    };
    if travel <= 0.0 {
        return false;
    }
    // Free phase: brake from +V, return (rest to rest) over the travel and
    // both overshoots, accelerate to +V.
    let free_s = 2.0 * v / a + rest_to_rest_time_s(travel + 2.0 * overshoot, a, p.return_speed);
    v * (2.0 * p.clamp_time_s + 2.0 * p.release_time_s + free_s) <= travel
}

/// Whether Algorithm 1 as written holds `v`: the follower waits at rest at
/// home and starts to match the velocity only when the leader reaches its
/// stroke end, so its acceleration time is spent out of the leader's stroke.
fn feasible_algorithm1(p: &AxisParams, v: f64) -> bool {
    let a = p.acceleration;
    let half = p.stroke / 2.0;
    // Travel from home (at rest) to rest past the far end:
    //   v^2/2a (accelerate) + v (t_c + t_r + T_s + v/a + t_c + t_r) + v^2/2a (brake)
    // with the sole-leader time T_s at least the free phase v/a + return.
    let sole_s = v / a + rest_to_rest_time_s(half, a, p.return_speed);
    let travel = v * v / a + v * (2.0 * p.clamp_time_s + 2.0 * p.release_time_s + v / a + sole_s);
    travel <= half
}

fn bisect(mut feasible: impl FnMut(f64) -> bool, upper: f64) -> f64 {
    let (mut lo, mut hi) = (0.0_f64, upper);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if feasible(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

/// Acceleration-aware bound for the given homing.
pub fn acceleration_bound(p: &AxisParams, homing: Homing) -> f64 {
    bisect(
        |v| feasible_with_acceleration(p, homing, v),
        instant_bound(p, homing),
    )
}

/// The bound the drive can really hold: acceleration-aware, with the end
/// margins and the stall horizon kept at the ends. Configured velocity
/// limits are checked against this.
pub fn guarded_bound(p: &AxisParams, homing: Homing, horizon_s: f64) -> f64 {
    bisect(
        |v| feasible_guarded(p, homing, v, p.end_margin, horizon_s),
        instant_bound(p, homing),
    )
}

/// Acceleration-aware bound of Algorithm 1 exactly as the paper writes it
/// (reactive handover), in continuous time: no control-period delays.
pub fn algorithm1_bound(p: &AxisParams) -> f64 {
    bisect(
        |v| feasible_algorithm1(p, v),
        instant_bound(p, Homing::Centre),
    )
}

/// Distance from home, in the direction of motion, at which a leader at
/// `speed` must begin to release: it coasts with the instrument while its
/// gripper opens, may run on for the stall horizon, and brakes, ending at
/// the end margin.
pub fn release_point(p: &AxisParams, speed: f64, release_s: f64, horizon_s: f64) -> f64 {
    p.half_stroke() - p.end_margin - speed * (release_s + horizon_s) - p.braking_distance(speed)
}

/// The shortest handover cycle that holds the instrument at `speeds` (per
/// axis, >= 0; 0: the axis does not move) when both axes share it (one
/// gripper per cart clamps both), seconds; infinite where none does. While
/// one cart leads, the other releases (coasting with the instrument),
/// brakes, returns over the cycle's travel and what it coasted and braked,
/// ramps up and clamps, so per moving axis
///
/// ```text
/// T >= t_release + 2 t_clamp + 2.5 v/a + return(v T + v t_release + v^2/2a) + slack
/// ```
///
/// and T is the smallest value that holds for every axis, found by
/// fixed-point iteration (it converges: the right side grows with T at
/// v / v_return < 1).
pub fn shared_cycle_s(
    speeds: PerAxis<f64>,
    axes: &PerAxis<AxisParams>,
    release_s: f64,
    clamp_s: f64,
    slack_s: f64,
) -> f64 {
    let moving = |a: Axis| speeds[a] > 1e-9;
    let demand = |t: f64| {
        Axis::ALL
            .iter()
            .filter(|&&a| moving(a))
            .map(|&a| {
                let (p, v) = (&axes[a], speeds[a]);
                let travel = v * t + v * release_s + p.braking_distance(v);
                release_s
                    + 2.0 * clamp_s
                    + 2.5 * p.time_to_change_s(v)
                    + rest_to_rest_time_s(travel, p.acceleration, p.return_speed)
                    + slack_s
            })
            .fold(0.0, f64::max)
    };
    if !Axis::ALL.iter().any(|&a| moving(a)) {
        return 0.0;
    }
    let mut t = 0.0;
    for _ in 0..200 {
        let next = demand(t);
        if (next - t).abs() < 1e-6 {
            return next;
        }
        t = next;
        if t > 60.0 {
            break;
        }
    }
    f64::INFINITY
}

/// Whether the shared cycle at `speeds` fits every axis's stroke with
/// `travel_slack` (a fraction of the cycle's travel) to spare: from the
/// centre (centre homing) or the rear end, less the margin (whole stroke),
/// to the leader's release point.
#[allow(clippy::too_many_arguments)]
pub fn shared_cycle_fits(
    speeds: PerAxis<f64>,
    axes: &PerAxis<AxisParams>,
    homing: Homing,
    release_s: f64,
    clamp_s: f64,
    horizon_s: f64,
    slack_s: f64,
    travel_slack: f64,
) -> bool {
    let t = shared_cycle_s(speeds, axes, release_s, clamp_s, slack_s);
    Axis::ALL.iter().all(|&a| {
        let (p, v) = (&axes[a], speeds[a]);
        let behind = match homing {
            Homing::Centre => 0.0,
            Homing::WholeStroke => p.half_stroke() - p.end_margin,
        };
        v <= 1e-9
            || v * t * (1.0 + travel_slack) <= release_point(p, v, release_s, horizon_s) + behind
    })
}

/// The combined bound along `direction` (per axis, >= 0, not both 0): the
/// largest factor k for which both axes, at k x `direction` together, share
/// a cycle that fits (acceleration, end margins and the stall horizon
/// kept; no control-period slack).
pub fn combined_bound(
    direction: PerAxis<f64>,
    axes: &PerAxis<AxisParams>,
    homing: Homing,
    horizon_s: f64,
) -> f64 {
    let release_s = axes.trans.release_time_s.max(axes.rot.release_time_s);
    let clamp_s = axes.trans.clamp_time_s.max(axes.rot.clamp_time_s);
    let upper = Axis::ALL
        .iter()
        .filter(|&&a| direction[a] > 1e-12)
        .map(|&a| axes[a].return_speed / direction[a])
        .fold(f64::INFINITY, f64::min);
    if !upper.is_finite() {
        return 0.0;
    }
    bisect(
        |k| {
            shared_cycle_fits(
                direction.map(|_, d| d * k),
                axes,
                homing,
                release_s,
                clamp_s,
                horizon_s,
                0.0,
                0.0,
            )
        },
        upper,
    )
}

/// All bounds of one axis, in that axis's velocity unit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AxisBounds {
    /// Paper eq. 5: centre homing, instant acceleration.
    pub paper_eq5: f64,
    /// Whole stroke, instant acceleration.
    pub whole_stroke: f64,
    /// Centre homing with the configured acceleration.
    pub centre_accel: f64,
    /// Whole stroke with the configured acceleration.
    pub whole_stroke_accel: f64,
    /// Algorithm 1 as written, with the configured acceleration.
    pub algorithm1_accel: f64,
    /// Whole stroke with the acceleration, the end margins and the stall
    /// horizon kept: what the adaptive drive can hold.
    pub whole_stroke_guarded: f64,
}

pub fn axis_bounds(p: &AxisParams, control_period_s: f64) -> AxisBounds {
    AxisBounds {
        paper_eq5: instant_bound(p, Homing::Centre),
        whole_stroke: instant_bound(p, Homing::WholeStroke),
        centre_accel: acceleration_bound(p, Homing::Centre),
        whole_stroke_accel: acceleration_bound(p, Homing::WholeStroke),
        algorithm1_accel: algorithm1_bound(p),
        whole_stroke_guarded: guarded_bound(
            p,
            Homing::WholeStroke,
            stall_horizon_s(control_period_s),
        ),
    }
}

/// The stall horizon the configuration is checked against, for a control
/// period: a setpoint's lifetime plus a serial link's delay (the longest of
/// the links).
pub fn stall_horizon_s(control_period_s: f64) -> f64 {
    crate::protocol::setpoint_ttl_s(control_period_s) + crate::protocol::LATENCY_S
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn paper_figures_for_the_default_hardware() {
        let axes = Config::default().axes();
        let t = axis_bounds(&axes.trans, 0.005);
        let r = axis_bounds(&axes.rot, 0.005);
        // Paper eq. 5 and drive-limits.md.
        assert!(close(t.paper_eq5, 30.43, 0.01), "{t:?}");
        assert!(close(r.paper_eq5, 93.83, 0.01), "{r:?}");
        assert!(close(t.whole_stroke, 46.67, 0.01), "{t:?}");
        assert!(close(r.whole_stroke, 123.36, 0.01), "{r:?}");
        assert!(close(t.centre_accel, 19.9, 0.1), "{t:?}");
        assert!(close(t.whole_stroke_accel, 30.8, 0.1), "{t:?}");
        assert!(close(r.centre_accel, 53.1, 0.1), "{r:?}");
        assert!(close(r.whole_stroke_accel, 75.3, 0.1), "{r:?}");
    }

    #[test]
    fn acceleration_bound_tends_to_the_instant_bound() {
        let mut p = Config::default().axes().trans;
        p.acceleration = 1e9;
        for homing in [Homing::Centre, Homing::WholeStroke] {
            let instant = instant_bound(&p, homing);
            let accel = acceleration_bound(&p, homing);
            assert!(
                close(instant, accel, 0.01),
                "{homing:?}: {instant} vs {accel}"
            );
        }
    }

    #[test]
    fn more_acceleration_raises_the_bound() {
        let mut p = Config::default().axes().trans;
        let at_1000 = acceleration_bound(&p, Homing::Centre);
        p.acceleration = 2000.0;
        let at_2000 = acceleration_bound(&p, Homing::Centre);
        assert!(at_2000 > at_1000);
        // drive-limits.md gives ~23.5 mm/s here; this model (the follower at
        // V when it reaches home) gives 23.7, Algorithm 1's reactive model
        // 23.5: the note's approximate figure lies within 1.5 %.
        assert!((at_2000 - 23.5).abs() / 23.5 < 0.015, "{at_2000}");
        assert!(close(algorithm1_bound(&p), 23.5, 0.05));
        assert!(close(
            acceleration_bound(&p, Homing::WholeStroke),
            36.5,
            0.05
        ));
    }

    #[test]
    fn algorithm1_is_below_the_centre_homing_bound() {
        let axes = Config::default().axes();
        for p in [axes.trans, axes.rot] {
            assert!(algorithm1_bound(&p) < acceleration_bound(&p, Homing::Centre));
        }
    }

    #[test]
    fn rest_to_rest_triangle_and_trapezoid() {
        // 8.75 mm at 1000 mm/s^2 never reaches 100 mm/s: triangle.
        assert!(close(
            rest_to_rest_time_s(8.75, 1000.0, 100.0),
            2.0 * 0.00875_f64.sqrt(),
            1e-12
        ));
        // 40 deg at 1000 deg/s^2 reaches 180 deg/s: trapezoid.
        assert!(close(
            rest_to_rest_time_s(40.0, 1000.0, 180.0),
            40.0 / 180.0 + 0.18,
            1e-12
        ));
    }

    /// The shared cycle on one axis is the single-axis problem: along
    /// translation or rotation alone the combined bound lands within 1 %
    /// of the whole-stroke bound with the ends kept. Both axes at once hold
    /// less of each than either alone (they share one free phase), and
    /// more than half.
    #[test]
    fn the_combined_bound_meets_the_single_axis_bounds_at_its_ends() {
        let c = Config::default();
        let axes = c.axes();
        let horizon = stall_horizon_s(c.control_period_s());
        let single = PerAxis::new(
            guarded_bound(&axes.trans, Homing::WholeStroke, horizon),
            guarded_bound(&axes.rot, Homing::WholeStroke, horizon),
        );
        let along = |t: f64, r: f64| {
            combined_bound(PerAxis::new(t, r), &axes, Homing::WholeStroke, horizon)
        };
        assert!(close(along(1.0, 0.0), single.trans, 0.01 * single.trans));
        assert!(close(along(0.0, 1.0), single.rot, 0.01 * single.rot));
        let both = along(single.trans, single.rot);
        assert!(both > 0.5 && both < 0.8, "{both}");
        // Centre homing leaves each cart half the stroke: lower still.
        let centre = combined_bound(
            PerAxis::new(single.trans, single.rot),
            &axes,
            Homing::Centre,
            horizon,
        );
        assert!(centre < 0.7 * both, "{centre} {both}");
    }
}
