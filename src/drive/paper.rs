//! The paper's Algorithm 1 (leader/follower velocity control), faithfully:
//! the clamped leader follows the commanded velocities; when it reaches the
//! end of its usable stroke and the follower is clamped, the roles swap; in
//! the handover phase the follower matches the velocity and then clamps; in
//! the normal phase it releases, coasts with the instrument until released,
//! and returns home, the centre of its stroke, (0, 0).
//!
//! What the paper leaves open is settled here:
//! - `StrokeEndReached(v)` is true when the leader, at |v|, has just enough
//!   stroke left for a handover started now: the follower reaching v from
//!   rest on every commanded axis and braking to rest on an axis that is not
//!   commanded but on which it is still returning (see `match_s`), clamping,
//!   the leader releasing, one control period of delay for each of those
//!   steps and for noticing the stroke end, and braking to rest. So the
//!   usable stroke shrinks as the speed rises.
//! - A handover, once started, runs to the swap unless the command changes:
//!   while the follower accelerates, the leader's remaining stroke and the
//!   follower's remaining matching time shrink together, and re-deciding on
//!   every step would flip between the phases on rounding.
//! - A follower that is itself at its stroke end for the commanded direction
//!   (possible after reversals) cannot take over: it is not swapped in, and
//!   it releases and returns home instead of matching the velocity.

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

#[derive(Clone)]
pub struct Paper {
    leader: CartId,
    /// The command for which a handover is under way.
    handover_for: Option<PerAxis<f64>>,
}

impl Paper {
    pub fn new() -> Self {
        Paper {
            leader: CartId::A,
            handover_for: None,
        }
    }
}

/// Distance from home, in the direction of motion, at which the leader's
/// usable stroke ends for speed `speed` (>= 0), when the follower needs
/// `match_s` to reach the instrument's velocity.
pub(crate) fn usable_end(p: &AxisParams, d: &DriveParams, speed: f64, match_s: f64) -> f64 {
    // The stall horizon: the guard's envelope keeps that much of the stroke.
    // Over a link the follower's clamp and the leader's release are each
    // seen done a link delay and a control step after they are.
    let seen_late_s = 2.0 * (super::adaptive::release_seen_s(d) - d.release_time_s);
    let lookahead_s = match_s
        + d.clamp_time_s
        + d.release_time_s
        + seen_late_s
        + 4.0 * d.control_period_s
        + d.horizon_s();
    p.half_stroke() - p.end_margin - speed * lookahead_s - p.braking_distance(speed)
}

/// Time for a follower at rest to reach `v` on every axis.
fn match_from_rest_s(v: PerAxis<f64>, d: &DriveParams) -> f64 {
    Axis::ALL
        .iter()
        .map(|&a| d.axes[a].time_to_change_s(v[a]))
        .fold(0.0, f64::max)
}

/// Time the follower needs to reach `v` on every axis. On a commanded axis
/// its return home is part of the cycle: a follower that is not back in
/// time means the speed is beyond what the strategy holds, so the time is
/// counted from rest. On an axis that is not commanded, a follower still
/// returning (after an earlier rotation, say) has to brake first; stopping
/// that return early costs the current motion nothing.
fn match_s(follower: &CartTelemetry, v: PerAxis<f64>, d: &DriveParams) -> f64 {
    Axis::ALL
        .iter()
        .map(|&a| {
            if v[a].abs() > MOVING {
                d.axes[a].time_to_change_s(v[a])
            } else {
                d.axes[a].time_to_change_s(follower.axes[a].velocity)
            }
        })
        .fold(0.0, f64::max)
}

fn stroke_end_reached(
    cart: &CartTelemetry,
    v: PerAxis<f64>,
    match_s: f64,
    d: &DriveParams,
) -> bool {
    Axis::ALL.iter().any(|&axis| {
        let va = v[axis];
        va.abs() > MOVING
            && va.signum() * cart.axes[axis].position
                >= usable_end(&d.axes[axis], d, va.abs(), match_s)
    })
}

impl Strategy for Paper {
    fn name(&self) -> StrategyName {
        StrategyName::Paper
    }

    fn leader(&self) -> CartId {
        self.leader
    }

    fn box_clone(&self) -> Box<dyn Strategy> {
        Box::new(self.clone())
    }

    fn step(&mut self, v: PerAxis<f64>, telemetry: &Telemetry, d: &DriveParams) -> StrategyStep {
        let tel = &telemetry.carts;
        if let Some(v0) = self.handover_for {
            if Axis::ALL
                .iter()
                .any(|&a| (v[a] - v0[a]).abs() > d.axes[a].match_tolerance)
            {
                self.handover_for = None;
            }
        }
        // Whether the leader needs relief, and whether the follower could
        // take over (it could not when it is itself at its stroke end).
        let at_end = |l: CartId, this: &Self| {
            this.handover_for.is_some()
                || stroke_end_reached(&tel[l], v, match_s(&tel[l.other()], v, d), d)
        };
        let can_lead = |c: CartId| !stroke_end_reached(&tel[c], v, match_from_rest_s(v, d), d);

        let (l, f) = (self.leader, self.leader.other());
        let mut swapped = false;
        if at_end(l, self) && tel[f].grip == GripState::Clamped && can_lead(f) {
            self.leader = f;
            self.handover_for = None;
            swapped = true;
        }
        let (l, f) = (self.leader, self.leader.other());
        let handover = at_end(l, self) && can_lead(f);
        self.handover_for = handover.then_some(v);

        let lead_v = instrument_velocity(v, tel, l, d);
        let mut carts = PerCart([velocities(lead_v, GripCommand::Clamp); 2]);
        carts[f] = if handover {
            let grip = if moves_with_leader(tel, l, lead_v, d) {
                GripCommand::Clamp
            } else {
                GripCommand::Release
            };
            velocities(lead_v, grip)
        } else if tel[f].grip == GripState::Released {
            CartSetpoint {
                axes: PerAxis::new(AxisCommand::Position(0.0), AxisCommand::Position(0.0)),
                grip: GripCommand::Release,
            }
        } else {
            follower_standing_down(tel, l, lead_v, d)
        };

        StrategyStep {
            setpoint: Setpoint { carts },
            leader: l,
            phase: if handover {
                Phase::Handover
            } else {
                Phase::Normal
            },
            swapped,
            usable_end: v.map(|axis, va| {
                (va.abs() > MOVING).then(|| {
                    va.signum() * usable_end(&d.axes[axis], d, va.abs(), match_from_rest_s(v, d))
                })
            }),
        }
    }
}
