//! A faster strategy on the same hardware: predictive handover and homing
//! planned for the cycle the command needs.
//!
//! - **Homing**: a released follower returns to a home behind the centre
//!   for the direction of motion, as far back as one handover cycle needs
//!   and no further (`home_offsets`): near the centre at low speed, the
//!   rear end of the stroke only where the speed demands the whole stroke.
//!   The cycle is planned for the command scaled up to the velocity limits
//!   (the first axis to reach its limit sets the scale), so a speed-up
//!   finds the follower where it needs to be. With one axis moving, both
//!   axes also wait where the other axis, added at the same fraction of its
//!   limit, needs them (the shared cycle is longer).
//! - **Waiting ahead**: after the handover the released follower comes to
//!   rest near the end it released at and begins its return only when the
//!   rest of the leader's lead, at the planned speed, is what the return,
//!   the ramp and the clamp need. A reversal meanwhile finds it at the rear
//!   end for the new direction.
//! - **At rest** the follower goes home and clamps as well: a start either
//!   way finds clamped the cart with more stroke for it (it leads at once,
//!   the other releases moving with it). Its home at rest is behind the
//!   centre for the last direction, or on the other side from a leader
//!   that came to rest well off the centre, far enough back for a start at
//!   its limit either way.
//! - **Predictive handover**: each control step it counts the steps left
//!   before the leader must begin to release (to stop clear of its end) and
//!   the steps the follower needs to reach the instrument's velocity from
//!   rest (ramping so that it arrives exactly on a step), to clamp, and the
//!   link's latency, plus a step of slack; the same count at the planned
//!   speed as well, whichever is due first. The follower, settled at its
//!   home, launches when they meet, so it finishes clamping just before the
//!   leader needs relief, even if the operator speeds up meanwhile; the
//!   roles swap as soon as it is clamped. It ramps towards the leader's
//!   velocity a step ahead and clamps as soon as it moves alike with the
//!   leader, also while the leader is still ramping (a second axis added or
//!   removed during a handover).
//! - A follower that is late finishes its return first and the leader is
//!   slowed meanwhile, a reported shortfall: launching it from mid-stroke
//!   would shorten every following cycle.
//! - Translation and rotation share one schedule (one gripper clamps both):
//!   the cycle is the longest either axis needs, and the follower matches
//!   both axes.
//!
//! The rules it shares with `paper`: the leader and any follower touching
//! the instrument respect the braking envelope, the follower matches what
//! the leader is told, and after a reversal a follower that is clamping
//! releases while coasting with the instrument.

use super::{
    DriveParams, Phase, Strategy, StrategyStep, follower_standing_down, instrument_velocity,
    moves_alike, velocities,
};
use crate::config::{AxisParams, StrategyName};
use crate::robot::{
    Axis, AxisCommand, AxisTelemetry, CartId, CartSetpoint, CartTelemetry, GripCommand, GripState,
    PerAxis, PerCart, Setpoint, Telemetry,
};

/// Below this an axis is not commanded to move (axis units per second).
const MOVING: f64 = 1e-9;

/// A follower within this of its target (mm, deg), at rest, has arrived:
/// more than a microstep (the firmware holds a position to its nearest,
/// 0.0025 mm and 0.028 deg on the default hardware).
const SETTLED: PerAxis<f64> = PerAxis::new(0.01, 0.05);

#[derive(Clone)]
pub struct Adaptive {
    leader: CartId,
    /// Directions (signs per axis) for which the follower has launched.
    launched: Option<PerAxis<f64>>,
    /// Last commanded direction per axis (+1 before any motion).
    last_dir: PerAxis<f64>,
    /// The plan for the last command, kept while the command and the
    /// parameters stay the same (they mostly do: a search per step is not
    /// needed).
    planned: Option<(PerAxis<f64>, DriveParams, Plan)>,
    /// Directions (signs per axis) for which the follower has begun its
    /// return home (it waits ahead until then: see `step`).
    returning: Option<PerAxis<f64>>,
    /// The follower is held clamped at rest (see `step`).
    holds_at_rest: bool,
}

/// Where the follower waits and what the leader keeps stroke for.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Plan {
    /// The speeds planned for per axis (0 where the axis does not move).
    speeds: PerAxis<f64>,
    /// Home behind the centre per axis, while moving.
    offsets: PerAxis<f64>,
    /// Home behind the centre per axis at rest.
    rest_offsets: PerAxis<f64>,
    /// The shortest cycle at the command itself.
    cycle_now_s: f64,
}

/// Slack on the planned cycle: the follower's home leaves this fraction
/// of the cycle's travel to spare.
const HOME_SLACK: f64 = 0.1;

/// Control periods of slack in a planned cycle.
const CYCLE_SLACK_PERIODS: f64 = 3.0;

/// Control periods of slack, beyond the cycle's, on a follower's return
/// begun from where it waits ahead.
const RETURN_SLACK_PERIODS: f64 = 2.0;

impl Adaptive {
    pub fn new() -> Self {
        Adaptive {
            leader: CartId::A,
            launched: None,
            last_dir: PerAxis::new(1.0, 1.0),
            planned: None,
            returning: None,
            holds_at_rest: false,
        }
    }

    /// The plan for command `v`: the homes and the leader's relief are
    /// planned for the command scaled up towards the velocity limits (the
    /// first axis to reach its limit sets the scale), so that whatever the
    /// operator does next along the same line (speed up, reverse, stop and
    /// go) the follower is where it needs to be and the leader has stroke
    /// left for it; no further than a cycle can be held at all (limits
    /// raised beyond the bound are not planned for). At rest the next start
    /// may come on either axis, at its limit: each waits far enough back
    /// for that too.
    fn plan(&mut self, v: PerAxis<f64>, d: &DriveParams) -> Plan {
        if let Some((pv, pd, plan)) = self.planned
            && pv == v
            && pd == *d
        {
            return plan;
        }
        let speeds = feasible_plan(v.map(|_, x| x.abs()), d);
        let mut offsets = home_offsets(speeds, d);
        // With one axis moving, each axis also waits where adding the other
        // at the same fraction of its limit finds it: a second axis added at
        // speed needs the shared cycle's longer leads at once, and a lead too
        // short for it shortens every one after (the return is too slow to
        // catch up). Only as far as the command's own speed demands: deeper
        // homes leave a leader that just took over less room to reverse.
        let moving = speeds.map(|_, x| x > MOVING);
        if moving.trans != moving.rot {
            let a = if moving.trans {
                Axis::Translation
            } else {
                Axis::Rotation
            };
            let b = a.other();
            let fraction = v[a].abs() / d.axes[a].velocity_limit;
            let mut both = v.map(|_, x| x.abs());
            both[b] = fraction * d.axes[b].velocity_limit;
            if cycle_fits(both, d) {
                let ready = home_offsets(both, d);
                offsets = offsets.map(|b, o| o.max(ready[b]));
            }
        }
        let rest_offsets = offsets.map(|a, o| {
            let mut alone = PerAxis::new(0.0, 0.0);
            alone[a] = d.axes[a].velocity_limit;
            o.max(home_offsets(feasible_plan(alone, d), d)[a])
        });
        let plan = Plan {
            speeds,
            offsets,
            rest_offsets,
            cycle_now_s: cycle_s(v.map(|_, x| x.abs()), d),
        };
        self.planned = Some((v, *d, plan));
        plan
    }
}

/// Whether a cycle at `speeds` fits the stroke on every axis, with the
/// home slack to spare.
fn cycle_fits(speeds: PerAxis<f64>, d: &DriveParams) -> bool {
    crate::config::limits::shared_cycle_fits(
        speeds,
        &d.axes,
        crate::config::limits::Homing::WholeStroke,
        release_seen_s(d),
        d.clamp_time_s,
        d.horizon_s(),
        CYCLE_SLACK_PERIODS * d.control_period_s + d.latency_s,
        HOME_SLACK,
    )
}

/// `speeds` (>= 0) scaled up by the largest factor that keeps every axis
/// within its velocity limit and a cycle within the stroke (never down:
/// a command beyond what can be held is planned for as it is).
fn feasible_plan(speeds: PerAxis<f64>, d: &DriveParams) -> PerAxis<f64> {
    let most = Axis::ALL
        .iter()
        .filter(|&&a| speeds[a] > MOVING)
        .map(|&a| d.axes[a].velocity_limit / speeds[a])
        .fold(f64::INFINITY, f64::min);
    if !most.is_finite() {
        return speeds;
    }
    let scaled = |k: f64| speeds.map(|_, x| x * k);
    let k = if most <= 1.0 || cycle_fits(scaled(most), d) {
        most.max(1.0)
    } else if !cycle_fits(speeds, d) {
        1.0
    } else {
        let (mut lo, mut hi) = (1.0, most);
        for _ in 0..20 {
            let mid = 0.5 * (lo + hi);
            if cycle_fits(scaled(mid), d) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    };
    scaled(k)
}

/// From a release sent to it seen done: the gripper's release time and,
/// over a link, the link's delay (the command's way out, the telemetry's
/// way back) and the control step that reads it. The releasing cart coasts
/// with the instrument until then; the cycle and the release point count
/// it whole.
pub(crate) fn release_seen_s(d: &DriveParams) -> f64 {
    if d.latency_s > 0.0 {
        d.release_time_s + d.latency_s + d.control_period_s
    } else {
        d.release_time_s
    }
}

/// Distance from home, in the direction of motion, at which a leader at
/// `speed` must begin to release (after the coasting release it must still
/// be able to run on for the stall horizon and brake: the guard's envelope).
/// Over a link the release is seen done a link delay later than it is
/// (the release command's way out and the telemetry's way back), and the
/// cart coasts until it is seen: that time counts as part of the release.
pub(crate) fn release_point(p: &AxisParams, d: &DriveParams, speed: f64) -> f64 {
    crate::config::limits::release_point(p, speed, release_seen_s(d), d.horizon_s())
}

/// Whole control steps before `cart`, moving at `v`, reaches its release
/// point on the axis that gets there first (None: no axis moves).
fn steps_left(cart: &CartTelemetry, v: PerAxis<f64>, d: &DriveParams) -> Option<f64> {
    steps_left_planned(cart, v, PerAxis::new(0.0, 0.0), d)
}

/// `steps_left`, to the release point of the planned speed where that is
/// higher: a leader relieved there keeps room for a speed-up.
fn steps_left_planned(
    cart: &CartTelemetry,
    v: PerAxis<f64>,
    plan: PerAxis<f64>,
    d: &DriveParams,
) -> Option<f64> {
    Axis::ALL
        .iter()
        .filter(|&&a| v[a].abs() > MOVING)
        .map(|&a| {
            let speed = v[a].abs();
            let end = release_point(&d.axes[a], d, speed.max(plan[a]));
            let room = end - v[a].signum() * cart.axes[a].position;
            (room / (speed * d.control_period_s)).floor()
        })
        .reduce(f64::min)
}

/// Steps a released follower needs from now to be clamped at `v`: ramp at
/// the acceleration limit on every axis, then clamp, then the latency.
fn steps_needed(follower: &CartTelemetry, v: PerAxis<f64>, d: &DriveParams) -> f64 {
    let ramp = Axis::ALL
        .iter()
        .map(|&a| {
            let dv = (v[a] - follower.axes[a].velocity).abs();
            (dv / (d.axes[a].acceleration * d.control_period_s) - 1e-9)
                .ceil()
                .max(0.0)
        })
        .fold(0.0, f64::max);
    let clamp = (d.clamp_time_s / d.control_period_s - 1e-9).ceil();
    let latency = (d.latency_s / d.control_period_s).ceil();
    ramp + clamp + latency
}

/// Where an axis comes to rest if it brakes now at its acceleration.
fn rest_position(s: AxisTelemetry, p: &AxisParams) -> f64 {
    s.position + s.velocity * s.velocity.abs() / (2.0 * p.acceleration)
}

/// The same cart at rest where it is.
fn at_rest(cart: &CartTelemetry) -> CartTelemetry {
    let mut c = *cart;
    for a in Axis::ALL {
        c.axes[a].velocity = 0.0;
    }
    c
}

/// The shortest handover cycle at `speeds` (see
/// `limits::shared_cycle_s`), with three control periods and the link's
/// delay of slack: the launch waits for a step, the clamp is sent a step
/// after the match, the swap a step after the clamp.
pub(crate) fn cycle_s(speeds: PerAxis<f64>, d: &DriveParams) -> f64 {
    crate::config::limits::shared_cycle_s(
        speeds,
        &d.axes,
        release_seen_s(d),
        d.clamp_time_s,
        CYCLE_SLACK_PERIODS * d.control_period_s + d.latency_s,
    )
}

/// How far behind the centre, against the direction of motion, the
/// follower waits on each axis for a cycle at `speeds`: as close to the
/// centre as the cycle's travel allows (a leader taking over there has
/// room both ways, so a reversal costs nothing), up to the rear end where
/// the speed demands the whole stroke.
pub(crate) fn home_offsets(speeds: PerAxis<f64>, d: &DriveParams) -> PerAxis<f64> {
    let t = cycle_s(speeds, d);
    speeds.map(|a, v| {
        let p = &d.axes[a];
        if v <= MOVING {
            return 0.0;
        }
        let travel = v * t * (1.0 + HOME_SLACK);
        (travel - release_point(p, d, v)).clamp(0.0, p.half_stroke() - p.end_margin)
    })
}

fn signs(v: PerAxis<f64>) -> PerAxis<f64> {
    v.map(|_, x| if x.abs() > MOVING { x.signum() } else { 0.0 })
}

/// One step of a ramp from `from` towards `to`, no faster than the axis can
/// follow within a control period: the follower reaches `to` exactly on a
/// step.
fn ramp(from: PerAxis<f64>, to: PerAxis<f64>, d: &DriveParams) -> PerAxis<f64> {
    from.zip(to).map(|a, (f, t)| {
        let dv = d.axes[a].acceleration * d.control_period_s;
        f + (t - f).clamp(-dv, dv)
    })
}

impl Strategy for Adaptive {
    fn name(&self) -> StrategyName {
        StrategyName::Adaptive
    }

    fn leader(&self) -> CartId {
        self.leader
    }

    fn box_clone(&self) -> Box<dyn Strategy> {
        Box::new(self.clone())
    }

    fn step(&mut self, v: PerAxis<f64>, telemetry: &Telemetry, d: &DriveParams) -> StrategyStep {
        let tel = &telemetry.carts;
        // A launch holds while relief is still coming (see below); it is not
        // called off because a second axis, oscillating, changes direction.
        for a in Axis::ALL {
            if v[a].abs() > MOVING {
                self.last_dir[a] = v[a].signum();
            }
        }
        let Plan {
            speeds: plan,
            offsets,
            rest_offsets,
            cycle_now_s,
        } = self.plan(v, d);
        let lead_v = instrument_velocity(v, tel, self.leader, d);

        let f = self.leader.other();
        let mut swapped = false;
        // A clamped follower takes over unless it would need relief at once.
        let room = steps_left(&tel[f], lead_v, d).is_none_or(|left| left > 2.0);
        // With both carts clamped (at start, after an exchange) the one with
        // more room for the command leads.
        let roomier = match (
            steps_left(&tel[f], v, d),
            steps_left(&tel[self.leader], v, d),
        ) {
            (Some(fl), Some(ll)) => fl > ll,
            _ => false,
        };
        let both_clamped =
            tel[f].grip == GripState::Clamped && tel[self.leader].grip == GripState::Clamped;
        // A launched follower that has clamped takes over, unless the
        // command has turned meanwhile and the leader now has more room
        // ahead than it: then the leader keeps leading and the follower
        // stands down (releases, moving with it) to home for the new
        // direction, rather than leading from where it has no room.
        let leader_roomier = both_clamped
            && match (
                steps_left(&tel[f], lead_v, d),
                steps_left(&tel[self.leader], lead_v, d),
            ) {
                (Some(fl), Some(ll)) => ll > fl,
                _ => false,
            };
        if self.launched.is_some() && leader_roomier {
            self.launched = None;
        }
        if tel[f].grip == GripState::Clamped
            && room
            && (self.launched.is_some() || (both_clamped && roomier))
        {
            self.leader = f;
            self.launched = None;
            self.returning = None;
            swapped = true;
        }
        let (l, f) = (self.leader, self.leader.other());
        let lead_v = instrument_velocity(v, tel, l, d);
        // Home: behind the centre by the planned offset, for the direction
        // of motion (at rest: the last one). An axis that is not commanded
        // while another moves waits behind the centre for its last
        // direction, where the plan makes it ready to be added, or else
        // stays where it comes to rest.
        let any_moving = Axis::ALL.iter().any(|&a| v[a].abs() > MOVING);
        let home = v.map(|a, va| {
            let p = &d.axes[a];
            let s = tel[f].axes[a];
            // Where the follower comes to rest if it stops now.
            let stop = rest_position(s, p);
            if va.abs() > MOVING {
                -va.signum() * offsets[a]
            } else if any_moving {
                if offsets[a] > 0.0 {
                    -self.last_dir[a] * offsets[a]
                } else {
                    stop
                }
            } else {
                // Behind the centre for the last direction, or, where the
                // leader came to rest well off the centre, on the other side
                // from it: a start towards the leader's near end then finds
                // the follower (held clamped at rest) with the stroke.
                let lead_at = tel[l].axes[a].position;
                let side = if lead_at.abs() > rest_offsets[a] {
                    -lead_at.signum()
                } else {
                    -self.last_dir[a]
                };
                side * rest_offsets[a]
            }
        });
        // The command at the planned speed (see `margin` below).
        let v_plan = v.map(|a, va| {
            if va.abs() > MOVING {
                va.signum() * plan[a].max(va.abs())
            } else {
                0.0
            }
        });
        // While the leader has time to spare, a released follower waits
        // where it comes to rest on the moving axes, ahead by the stroke it
        // just led over (the rear end for a reversal: a leader taking over
        // there has the whole stroke), and begins its return only when the
        // rest of the leader's lead at the planned speed is what the return,
        // the ramp and the clamp need, with slack. Once begun, the return
        // goes on to the end for the same directions (no stop half-way).
        let lead_left_s = steps_left(&tel[l], v_plan, d).map(|n| n * d.control_period_s);
        let return_s = Axis::ALL
            .iter()
            .filter(|&&a| v[a].abs() > MOVING)
            .map(|&a| {
                let (p, s) = (&d.axes[a], tel[f].axes[a]);
                let stop = rest_position(s, p);
                p.time_to_change_s(s.velocity)
                    + crate::config::limits::rest_to_rest_time_s(
                        stop - home[a],
                        p.acceleration,
                        p.return_speed,
                    )
                    + p.time_to_change_s(plan[a].max(v[a].abs()))
            })
            .fold(0.0, f64::max)
            + d.clamp_time_s
            + (CYCLE_SLACK_PERIODS + RETURN_SLACK_PERIODS) * d.control_period_s
            + d.latency_s;
        let waits_ahead = any_moving
            && self.launched.is_none()
            && tel[f].grip == GripState::Released
            && self.returning != Some(signs(v))
            && lead_left_s.is_some_and(|left| left > return_s);
        if any_moving && tel[f].grip == GripState::Released && !waits_ahead {
            self.returning = Some(signs(v));
        }
        // Where the follower will be once ramped up and clamped: it must have
        // room to lead from there, or it does not launch (and a launch that
        // a new command has made pointless is called off).
        let mut at_clamp = tel[f];
        for a in Axis::ALL {
            let (s, p) = (tel[f].axes[a], &d.axes[a]);
            // Travel while ramping at the limit from its velocity to the
            // leader's (through zero, if it must turn).
            let dv = lead_v[a] - s.velocity;
            let ramp = if dv == 0.0 {
                0.0
            } else {
                (lead_v[a] * lead_v[a] - s.velocity * s.velocity)
                    / (2.0 * p.acceleration * dv.signum())
            };
            at_clamp.axes[a].position = s.position + ramp + lead_v[a] * d.clamp_time_s;
        }
        let can_lead_after_clamp = steps_left(&at_clamp, v, d).is_none_or(|left| left > 2.0);
        // Room ahead, from where a cart clamps, for a whole cycle at the
        // command (less the ramp and clamp already behind it there).
        let roomy = |cart: &CartTelemetry| {
            Axis::ALL.iter().all(|&a| {
                let speed = v[a].abs();
                speed <= MOVING || {
                    let p = &d.axes[a];
                    let room = release_point(p, d, plan[a].max(speed))
                        - v[a].signum() * cart.axes[a].position;
                    room >= speed * (cycle_now_s - d.clamp_time_s - 0.5 * p.time_to_change_s(speed))
                }
            })
        };
        // Called off when the follower could not lead from where it would
        // clamp, or when relief is no longer coming (a reversal gave the
        // leader its stroke back): a few steps of hysteresis against flicker.
        // Timed both on the command and as if it were already at the
        // planned speed (a leader relieved in time for that is relieved in
        // time for a speed-up during the handover): whichever is due first.
        let margin = |cart: &CartTelemetry, rest: bool| {
            let from = if rest { at_rest(cart) } else { *cart };
            [
                (v, steps_left_planned(&tel[l], v, plan, d)),
                (v_plan, steps_left(&tel[l], v_plan, d)),
            ]
            .iter()
            .filter_map(|(vv, left)| left.map(|left| left - steps_needed(&from, *vv, d)))
            .reduce(f64::min)
        };
        let relief_far = margin(&tel[f], true).is_none_or(|m| m > 6.0);
        if self.launched.is_some()
            && tel[f].grip == GripState::Released
            && (!can_lead_after_clamp || relief_far)
        {
            self.launched = None;
        }
        if self.launched.is_none() && tel[f].grip == GripState::Released && can_lead_after_clamp {
            let settled = Axis::ALL.iter().all(|&a| {
                let s = tel[f].axes[a];
                s.velocity.abs() <= d.axes[a].match_tolerance
                    && (s.position - home[a]).abs() <= SETTLED[a]
            });
            // Counted on the command: a leader already slowed at its end has
            // no time left at all.
            let due_from_rest = margin(&tel[f], true).is_some_and(|m| m <= 1.0);
            let due_from_here = margin(&tel[f], false).is_some_and(|m| m <= 1.0);
            // Settled at home, or (after a new command moved home further
            // away) still on the way but with room enough from where it will
            // clamp: then its ramp from where it is counts.
            if (settled && due_from_rest) || (due_from_here && roomy(&at_clamp)) {
                self.launched = Some(signs(v));
            }
        }

        // At rest the follower, once home, clamps as well: a start either
        // way then finds clamped the cart with more stroke in the new
        // direction (the roomier one leads at once, the other releases
        // moving with it), wherever the last motion left the leader. Both
        // carts are at rest with the instrument, so they move alike. A
        // follower clamped elsewhere at rest (after referencing, a stop
        // during a handover) releases and goes home first: held at the
        // centre, it would leave the next start half a stroke to lead.
        let still = |c: &CartTelemetry| {
            Axis::ALL
                .iter()
                .all(|&a| c.axes[a].velocity.abs() <= d.axes[a].match_tolerance)
        };
        let home_reached = Axis::ALL
            .iter()
            .all(|&a| (tel[f].axes[a].position - home[a]).abs() <= SETTLED[a]);
        // Once decided it holds while both stay at rest (a clamp over a
        // link waits until every setpoint still acting told both alike).
        let hold_at_rest = !any_moving
            && self.launched.is_none()
            && still(&tel[l])
            && still(&tel[f])
            && (self.holds_at_rest || home_reached);
        self.holds_at_rest = hold_at_rest;

        let mut carts = PerCart([velocities(lead_v, GripCommand::Clamp); 2]);
        carts[f] = if hold_at_rest {
            velocities(PerAxis::new(0.0, 0.0), GripCommand::Clamp)
        } else if self.launched.is_some() {
            let grip = if moves_alike(tel, l, d) {
                GripCommand::Clamp
            } else {
                GripCommand::Release
            };
            let current = tel[f].axes.map(|_, s| s.velocity);
            let target = if grip == GripCommand::Clamp || tel[f].grip.is_engaged() {
                lead_v
            } else {
                // The ramp towards the leader's velocity a step from now (it
                // may itself still be ramping: a second axis added or
                // removed), kept clear of the follower's own hard ends.
                let leader_next = ramp(tel[l].axes.map(|_, s| s.velocity), lead_v, d);
                ramp(current, leader_next, d).map(|a, vr| {
                    super::guard::envelope(vr, tel[f].axes[a].position, &d.axes[a], d.horizon_s())
                })
            };
            velocities(target, grip)
        } else if tel[f].grip == GripState::Released {
            let target = home.map(|a, h| {
                if waits_ahead && v[a].abs() > MOVING {
                    rest_position(tel[f].axes[a], &d.axes[a])
                } else {
                    h
                }
            });
            CartSetpoint {
                axes: target.map(|_, x| AxisCommand::Position(x)),
                grip: GripCommand::Release,
            }
        } else {
            follower_standing_down(tel, l, lead_v, d)
        };

        StrategyStep {
            setpoint: Setpoint { carts },
            leader: l,
            phase: if self.launched.is_some() {
                Phase::Handover
            } else {
                Phase::Normal
            },
            swapped,
            usable_end: v.map(|a, va| {
                (va.abs() > MOVING).then(|| va.signum() * release_point(&d.axes[a], d, va.abs()))
            }),
        }
    }
}
