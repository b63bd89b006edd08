//! A faster strategy on the same hardware: predictive handover and
//! direction-aware homing.
//!
//! - **Homing**: a released follower returns to the rear end of its stroke
//!   for the direction of motion, so the next time it leads it drives over
//!   the whole stroke. At rest, and on an axis that is not commanded, it
//!   waits at the rear for that axis's last direction (insertion and
//!   positive rotation before any motion): from the centre, a start much
//!   faster than the centre-homing bound could not be held, since its first
//!   cycle would only have half a stroke. The price: the first fast start of
//!   a session against that direction falls short in its first cycle. At low speeds the follower reaches
//!   either end long before it is needed, so the rear costs no readiness for
//!   a reversal and halves the handovers.
//! - **Predictive handover**: each control step it counts the steps left
//!   before the leader must begin to release (to stop clear of its end) and
//!   the steps the follower needs to reach the instrument's velocity from
//!   rest (ramping so that it arrives exactly on a step), to clamp, and the
//!   link's latency, plus a step of slack. The follower, settled at its
//!   rear, launches when the two meet, so it finishes clamping just before
//!   the leader needs relief; the roles swap as soon as it is clamped.
//! - A follower that is late (after a reversal or a speed-up) finishes its
//!   return first and the leader is slowed meanwhile, a reported shortfall:
//!   launching it from mid-stroke would shorten every following cycle.
//! - Translation and rotation share one schedule: the axis that runs out
//!   first sets the time, and the follower matches both axes.
//!
//! The rules it shares with `paper`: the leader and any follower touching
//! the instrument respect the braking envelope, the follower matches what
//! the leader is told, and after a reversal a follower that is clamping
//! releases while coasting with the instrument.

use super::{
    DriveParams, Phase, Strategy, StrategyStep, follower_standing_down, instrument_velocity,
    moves_with_leader, velocities,
};
use crate::config::{AxisParams, StrategyName};
use crate::robot::{
    Axis, AxisCommand, CartId, CartSetpoint, CartTelemetry, GripCommand, GripState, PerAxis,
    PerCart, Setpoint, Telemetry,
};

/// Below this an axis is not commanded to move (axis units per second).
const MOVING: f64 = 1e-9;

/// A follower within this of its target (axis units), at rest, has arrived.
const SETTLED: f64 = 0.01;

#[derive(Clone)]
pub struct Adaptive {
    leader: CartId,
    /// Directions (signs per axis) for which the follower has launched.
    launched: Option<PerAxis<f64>>,
    /// Last commanded direction per axis (+1 before any motion).
    last_dir: PerAxis<f64>,
    /// Robot time of each axis's last change of direction.
    reversed_at: PerAxis<f64>,
    /// The axis has been commanded at all (the first direction is no
    /// reversal of the assumed one).
    commanded: PerAxis<bool>,
}

/// An axis whose command changed direction this recently counts as
/// oscillating (a wiggle, back-and-forth jogging): its net travel is small,
/// it needs room both ways, so the follower keeps it at the centre.
const OSCILLATING_S: f64 = 3.0;

impl Adaptive {
    pub fn new() -> Self {
        Adaptive {
            leader: CartId::A,
            launched: None,
            last_dir: PerAxis::new(1.0, 1.0),
            reversed_at: PerAxis::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
            commanded: PerAxis::new(false, false),
        }
    }
}

/// Distance from home, in the direction of motion, at which a leader at
/// `speed` must begin to release: releasing and braking then end at the
/// end margin.
pub(crate) fn release_point(p: &AxisParams, d: &DriveParams, speed: f64) -> f64 {
    // After the coasting release the leader must still be able to run on for
    // the stall horizon and brake (the guard's envelope).
    p.half_stroke()
        - p.end_margin
        - speed * (d.release_time_s + d.horizon_s())
        - p.braking_distance(speed)
}

/// Whole control steps before `cart`, moving at `v`, reaches its release
/// point on the axis that gets there first (None: no axis moves).
fn steps_left(cart: &CartTelemetry, v: PerAxis<f64>, d: &DriveParams) -> Option<f64> {
    Axis::ALL
        .iter()
        .filter(|&&a| v[a].abs() > MOVING)
        .map(|&a| {
            let speed = v[a].abs();
            let room = release_point(&d.axes[a], d, speed) - v[a].signum() * cart.axes[a].position;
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

/// The same cart at rest where it is.
fn at_rest(cart: &CartTelemetry) -> CartTelemetry {
    let mut c = *cart;
    for a in Axis::ALL {
        c.axes[a].velocity = 0.0;
    }
    c
}

/// How long a leader must be able to go on after taking over: the other
/// cart releases, brakes, returns across its whole stroke, ramps up and
/// clamps, with two steps of slack.
fn cycle_demand_s(p: &AxisParams, d: &DriveParams, speed: f64) -> f64 {
    d.release_time_s
        + 2.0 * p.time_to_change_s(speed)
        + crate::config::limits::rest_to_rest_time_s(
            p.stroke - 2.0 * p.end_margin,
            p.acceleration,
            p.return_speed,
        )
        + d.clamp_time_s
        + 2.0 * d.control_period_s
        + d.latency_s
}

/// The rear end of the stroke for `dir`, less the end margin.
fn rear(p: &AxisParams, dir: f64) -> f64 {
    -dir * (p.half_stroke() - p.end_margin)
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
                if v[a].signum() != self.last_dir[a] && self.commanded[a] {
                    self.reversed_at[a] = telemetry.time_s;
                }
                self.last_dir[a] = v[a].signum();
                self.commanded[a] = true;
            }
        }
        let oscillating = self
            .reversed_at
            .map(|_, t| telemetry.time_s - t < OSCILLATING_S);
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
        if tel[f].grip == GripState::Clamped
            && room
            && (self.launched.is_some() || (both_clamped && roomier))
        {
            self.leader = f;
            self.launched = None;
            swapped = true;
        }
        let (l, f) = (self.leader, self.leader.other());
        let lead_v = instrument_velocity(v, tel, l, d);
        // Home. A cycle lasts as long as the axis that runs out first takes
        // to cross its whole stroke; that axis returns to the rear. Every
        // other moving axis needs only room ahead for a cycle's travel (a
        // slow rotation beside a fast translation need not cross its stroke
        // each time): it stays where it comes to rest unless that room is
        // missing. An axis that is not commanded while another moves stays
        // too; at rest, each waits at the rear of its last direction.
        let any_moving = Axis::ALL.iter().any(|&a| v[a].abs() > MOVING);
        let span = |a: Axis, speed: f64| {
            let p = &d.axes[a];
            release_point(p, d, speed) + p.half_stroke() - p.end_margin
        };
        let cycle_s = Axis::ALL
            .iter()
            .filter(|&&a| v[a].abs() > MOVING && !oscillating[a])
            .map(|&a| span(a, v[a].abs()) / v[a].abs())
            .fold(f64::INFINITY, f64::min);
        let home = v.map(|a, va| {
            let p = &d.axes[a];
            let s = tel[f].axes[a];
            // Where the follower comes to rest if it stops now.
            let stop = s.position + s.velocity * s.velocity.abs() / (2.0 * p.acceleration);
            if va.abs() > MOVING && oscillating[a] {
                0.0
            } else if va.abs() > MOVING {
                let (dir, speed) = (va.signum(), va.abs());
                let back = speed * cycle_s * 1.1;
                if back >= span(a, speed) {
                    // The axis that runs out first: the whole stroke.
                    rear(p, dir)
                } else {
                    // Enough room ahead for a cycle's travel: stay, or move
                    // back only as far as that needs.
                    dir * (dir * stop).min(release_point(p, d, speed) - back)
                }
            } else if any_moving {
                stop
            } else {
                rear(p, self.last_dir[a])
            }
        });
        // Where the follower will be once ramped up and clamped: it must have
        // room to lead from there, or it does not launch (and a launch that
        // a new command has made pointless is called off).
        let mut at_clamp = tel[f];
        for a in Axis::ALL {
            let (s, p) = (tel[f].axes[a], &d.axes[a]);
            let ramp = (lead_v[a] * lead_v[a].abs() - s.velocity * s.velocity.abs())
                / (2.0 * p.acceleration);
            at_clamp.axes[a].position = s.position + ramp + lead_v[a] * d.clamp_time_s;
        }
        let can_lead_after_clamp = steps_left(&at_clamp, v, d).is_none_or(|left| left > 2.0);
        // Room ahead, from a cart's position, for the next cycle's demand.
        let roomy = |cart: &CartTelemetry| {
            Axis::ALL.iter().all(|&a| {
                let speed = v[a].abs();
                speed <= MOVING || {
                    let room =
                        release_point(&d.axes[a], d, speed) - v[a].signum() * cart.axes[a].position;
                    room >= speed * cycle_demand_s(&d.axes[a], d, speed)
                }
            })
        };
        // Called off when the follower could not lead from where it would
        // clamp, or when relief is no longer coming (a reversal gave the
        // leader its stroke back): a few steps of hysteresis against flicker.
        let relief_far = steps_left(&tel[l], v, d)
            .is_none_or(|left| left > steps_needed(&at_rest(&tel[f]), v, d) + 6.0);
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
                    && (s.position - home[a]).abs() <= SETTLED
            });
            // Counted on the command: a leader already slowed at its end has
            // no time left at all.
            let left = steps_left(&tel[l], v, d);
            let due_from_rest =
                left.is_some_and(|left| left <= steps_needed(&at_rest(&tel[f]), v, d) + 1.0);
            let due_from_here = left.is_some_and(|left| left <= steps_needed(&tel[f], v, d) + 1.0);
            // Settled at home, or (after a new command moved home further
            // away) still on the way but with room enough from where it will
            // clamp: then its ramp from where it is counts.
            if (settled && due_from_rest) || (due_from_here && roomy(&at_clamp)) {
                self.launched = Some(signs(v));
            }
        }

        let mut carts = PerCart([velocities(lead_v, GripCommand::Clamp); 2]);
        carts[f] = if self.launched.is_some() {
            let grip = if moves_with_leader(tel, l, lead_v, d) {
                GripCommand::Clamp
            } else {
                GripCommand::Release
            };
            let current = tel[f].axes.map(|_, s| s.velocity);
            let target = if grip == GripCommand::Clamp || tel[f].grip.is_engaged() {
                lead_v
            } else {
                // The ramp, kept clear of the follower's own hard ends.
                ramp(current, lead_v, d).map(|a, vr| {
                    super::guard::envelope(vr, tel[f].axes[a].position, &d.axes[a], d.horizon_s())
                })
            };
            velocities(target, grip)
        } else if tel[f].grip == GripState::Released {
            CartSetpoint {
                axes: PerAxis::new(
                    AxisCommand::Position(home.trans),
                    AxisCommand::Position(home.rot),
                ),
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
