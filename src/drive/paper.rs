//! The paper's Algorithm 1 (leader/follower velocity control), faithfully:
//! the clamped leader follows the commanded velocities; when it reaches the
//! end of its usable stroke and the follower is clamped, the roles swap; in
//! the handover phase the follower matches the velocity and then clamps; in
//! the normal phase it releases, coasts with the instrument until released,
//! and returns home, the centre of its stroke, (0, 0).
//!
//! What the paper leaves open is settled here:
//! - `StrokeEndReached(v)` is true when the leader, at |v|, has just enough
//!   stroke left for a handover started now: the follower accelerating from
//!   rest to v, clamping, the leader releasing, one control period of delay
//!   for each of those steps and for noticing the stroke end, and braking to
//!   rest. So the usable stroke shrinks as the speed rises.
//! - A follower that is itself at its stroke end for the commanded direction
//!   (possible after reversals) cannot take over: it is not swapped in, and
//!   it releases and returns home instead of matching the velocity.

use super::{DriveParams, Phase, Strategy, StrategyStep};
use crate::config::{AxisParams, StrategyName};
use crate::robot::{
    Axis, AxisCommand, CartId, CartSetpoint, CartTelemetry, GripCommand, GripState, PerAxis,
    PerCart, Setpoint, Telemetry,
};

/// Below this an axis is not commanded to move (axis units per second).
const MOVING: f64 = 1e-9;

pub struct Paper {
    leader: CartId,
}

impl Paper {
    pub fn new() -> Self {
        Paper { leader: CartId::A }
    }
}

/// Distance from home, in the direction of motion, at which the leader's
/// usable stroke ends for speed `speed` (>= 0).
pub(crate) fn usable_end(p: &AxisParams, d: &DriveParams, speed: f64) -> f64 {
    let lookahead_s =
        p.time_to_change_s(speed) + d.clamp_time_s + d.release_time_s + 4.0 * d.control_period_s;
    p.half_stroke() - p.end_margin - speed * lookahead_s - p.braking_distance(speed)
}

fn stroke_end_reached(cart: &CartTelemetry, v: PerAxis<f64>, d: &DriveParams) -> bool {
    Axis::ALL.iter().any(|&axis| {
        let va = v[axis];
        va.abs() > MOVING
            && va.signum() * cart.axes[axis].position >= usable_end(&d.axes[axis], d, va.abs())
    })
}

fn velocities(v: PerAxis<f64>, grip: GripCommand) -> CartSetpoint {
    CartSetpoint {
        axes: v.map(|_, v| AxisCommand::Velocity(v)),
        grip,
    }
}

impl Strategy for Paper {
    fn name(&self) -> StrategyName {
        StrategyName::Paper
    }

    fn leader(&self) -> CartId {
        self.leader
    }

    fn step(&mut self, v: PerAxis<f64>, telemetry: &Telemetry, d: &DriveParams) -> StrategyStep {
        let tel = &telemetry.carts;
        let (l, f) = (self.leader, self.leader.other());
        let mut swapped = false;
        if stroke_end_reached(&tel[l], v, d)
            && tel[f].grip == GripState::Clamped
            && !stroke_end_reached(&tel[f], v, d)
        {
            self.leader = f;
            swapped = true;
        }
        let (l, f) = (self.leader, self.leader.other());

        let mut carts = PerCart([velocities(v, GripCommand::Clamp); 2]);
        carts[l] = velocities(v, GripCommand::Clamp);
        let handover = stroke_end_reached(&tel[l], v, d) && !stroke_end_reached(&tel[f], v, d);
        carts[f] = if handover {
            let grip = if d.velocity_reached(&tel[f], v) {
                GripCommand::Clamp
            } else {
                GripCommand::Release
            };
            velocities(v, grip)
        } else if tel[f].grip == GripState::Released {
            CartSetpoint {
                axes: PerAxis::new(AxisCommand::Position(0.0), AxisCommand::Position(0.0)),
                grip: GripCommand::Release,
            }
        } else {
            // Coast with the instrument while the gripper opens.
            velocities(v, GripCommand::Release)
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
                (va.abs() > MOVING).then(|| va.signum() * usable_end(&d.axes[axis], d, va.abs()))
            }),
        }
    }
}
