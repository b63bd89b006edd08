//! Instrument exchange (top loading): both carts go to the loading pose,
//! then both grippers open so the instrument can be lifted out and another
//! laid in from above; on confirmation (or cancel) both clamp again.
//!
//! The instrument must not move during the exchange, so the carts reach the
//! pose one at a time while the other holds it still: the follower goes to
//! the pose and clamps, then the leader releases, goes to the pose and
//! clamps. Only then do both release: from that moment until both have
//! clamped again no gripper holds the instrument, the one exception to the
//! rule that one always does.

use super::DriveParams;
use crate::robot::{
    Axis, AxisCommand, CartId, CartSetpoint, GripCommand, GripState, PerAxis, PerCart, Setpoint,
    Telemetry,
};
use serde::{Deserialize, Serialize};

/// Where the exchange is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum ExchangePhase {
    /// The follower goes to the loading pose; the leader holds the
    /// instrument still.
    FollowerToPose,
    FollowerClamps,
    /// The leader releases; the follower, at the pose, holds.
    LeaderReleases,
    LeaderToPose,
    LeaderClamps,
    /// Both grippers open: from here no gripper holds the instrument.
    Releasing,
    /// Open: lift the instrument out, lay the next one in.
    Free,
    /// Both grippers close on the instrument.
    Clamping,
    /// Both clamped at the pose; driving resumes.
    Done,
}

impl ExchangePhase {
    /// The phases in which no gripper may hold the instrument.
    pub fn instrument_free(self) -> bool {
        matches!(
            self,
            ExchangePhase::Releasing | ExchangePhase::Free | ExchangePhase::Clamping
        )
    }

    pub fn describe(self) -> &'static str {
        match self {
            ExchangePhase::FollowerToPose => "follower to the loading pose",
            ExchangePhase::FollowerClamps => "follower clamps at the pose",
            ExchangePhase::LeaderReleases => "leader releases",
            ExchangePhase::LeaderToPose => "leader to the loading pose",
            ExchangePhase::LeaderClamps => "leader clamps at the pose",
            ExchangePhase::Releasing => "both grippers opening",
            ExchangePhase::Free => "open: load the instrument from above",
            ExchangePhase::Clamping => "both grippers closing",
            ExchangePhase::Done => "done",
        }
    }
}

/// What the operator asks of an exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum ExchangeRequest {
    /// No exchange.
    None,
    /// Go to the loading pose and open both grippers.
    Open,
    /// Clamp both and finish (confirmed with a new instrument, or cancelled).
    Close,
}

/// The exchange in progress.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exchange {
    pub phase: ExchangePhase,
    pub leader: CartId,
    /// Translation (mm) and rotation (deg) of the loading pose.
    pub pose: PerAxis<f64>,
}

/// Position within this of the pose (axis units), at rest, is at the pose.
const AT_POSE: f64 = 0.01;

fn at_rest(tel: &Telemetry, c: CartId, d: &DriveParams) -> bool {
    Axis::ALL
        .iter()
        .all(|&a| tel.carts[c].axes[a].velocity.abs() <= d.axes[a].match_tolerance)
}

fn at_pose(tel: &Telemetry, c: CartId, pose: PerAxis<f64>, d: &DriveParams) -> bool {
    at_rest(tel, c, d)
        && Axis::ALL
            .iter()
            .all(|&a| (tel.carts[c].axes[a].position - pose[a]).abs() <= AT_POSE)
}

fn go(pose: PerAxis<f64>) -> CartSetpoint {
    CartSetpoint {
        axes: pose.map(|_, x| AxisCommand::Position(x)),
        grip: GripCommand::Release,
    }
}

impl Exchange {
    pub fn new(leader: CartId, pose: PerAxis<f64>) -> Self {
        Exchange {
            phase: ExchangePhase::FollowerToPose,
            leader,
            pose,
        }
    }

    /// One control step: advances the phase from the telemetry and returns
    /// the setpoint for it.
    pub fn step(&mut self, request: ExchangeRequest, tel: &Telemetry, d: &DriveParams) -> Setpoint {
        use ExchangePhase::*;
        let (l, f) = (self.leader, self.leader.other());
        let grip = |c: CartId| tel.carts[c].grip;
        // A request that is not "open" any more (closed, or gone: the
        // console no longer knows of the exchange) ends it the one safe way:
        // both grippers clamp at rest. Nothing advances towards releasing
        // unless the console still asks for it.
        if request != ExchangeRequest::Open && self.phase != Done {
            self.phase = Clamping;
        }
        // Advance as far as the telemetry allows.
        loop {
            let next = match self.phase {
                FollowerToPose
                    if grip(f) == GripState::Released && at_pose(tel, f, self.pose, d) =>
                {
                    FollowerClamps
                }
                FollowerClamps if grip(f) == GripState::Clamped => LeaderReleases,
                LeaderReleases if grip(l) == GripState::Released => LeaderToPose,
                LeaderToPose if at_pose(tel, l, self.pose, d) => LeaderClamps,
                LeaderClamps if grip(l) == GripState::Clamped => Releasing,
                Releasing if grip(l) == GripState::Released && grip(f) == GripState::Released => {
                    Free
                }
                Clamping if grip(l) == GripState::Clamped && grip(f) == GripState::Clamped => Done,
                p => p,
            };
            if next == self.phase {
                break;
            }
            self.phase = next;
        }
        let rest = |g| CartSetpoint::rest(g);
        let mut carts = PerCart([rest(GripCommand::Clamp); 2]);
        match self.phase {
            FollowerToPose => {
                // A follower still touching the instrument opens first, at rest.
                carts[f] = if grip(f) == GripState::Released {
                    go(self.pose)
                } else {
                    rest(GripCommand::Release)
                };
            }
            FollowerClamps => carts[f] = rest(GripCommand::Clamp),
            LeaderReleases => carts[l] = rest(GripCommand::Release),
            LeaderToPose => carts[l] = go(self.pose),
            LeaderClamps => {}
            Releasing | Free => carts = PerCart([rest(GripCommand::Release); 2]),
            Clamping | Done => {
                // Each cart clamps once it is at rest; one still moving stops first.
                for c in CartId::ALL {
                    carts[c] = rest(if at_rest(tel, c, d) {
                        GripCommand::Clamp
                    } else {
                        grip_as(grip(c))
                    });
                }
            }
        }
        Setpoint { carts }
    }
}

/// Keeps a gripper as it is: clamped or clamping stays clamping, the rest
/// stays released.
fn grip_as(g: GripState) -> GripCommand {
    match g {
        GripState::Clamped | GripState::Clamping => GripCommand::Clamp,
        GripState::Released | GripState::Releasing => GripCommand::Release,
    }
}
