//! The operator command: what the console asks of the control loop, each
//! axis with its own deadline, so that a console that stops sending stops
//! the instrument by itself.

use crate::drive::ExchangeRequest;
use crate::robot::PerAxis;

/// An operator command older than this halts the robot.
pub const COMMAND_TTL_S: f64 = 0.25;

/// One axis of a jog: move at `velocity` (axis units per second) until
/// console time `until_s`, then stop. `since_s` is when the jog began (a
/// key press); the control loop starts it at its first step after that and
/// moves the deadline by the same delay, so that a step covers its whole
/// distance. Extending a jog (auto-repeat) keeps its `since_s`.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct AxisJog {
    pub velocity: f64,
    pub until_s: f64,
    pub since_s: f64,
    /// A step: it covers its distance even when the drive has to slow the
    /// instrument on the way (the deadline moves by the time lost).
    pub exact: bool,
}

/// A rotation oscillating as A sin(2 pi f (t - since)), added to the command.
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct Wiggle {
    pub amplitude_deg: f64,
    pub frequency_hz: f64,
    pub since_s: f64,
}

impl Wiggle {
    /// Rotation velocity at time `t_s`, deg/s.
    pub fn velocity_deg_s(&self, t_s: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * self.frequency_hz;
        self.amplitude_deg * w * (w * (t_s - self.since_s)).cos()
    }
}

/// What the operator asks of the control loop.
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct OperatorCommand {
    pub jog: PerAxis<AxisJog>,
    /// Every axis to rest, every gripper as it is: stop, hold, E-STOP, quit.
    pub halt: bool,
    /// Console time of issue.
    pub issued_s: f64,
    pub exchange: ExchangeRequest,
    /// The loaded instrument: an index into the configured profiles.
    pub instrument: usize,
    /// A new value zeroes the loaded instrument's depth and angle.
    pub zero_seq: u64,
    /// Rotation oscillation added to the command while set.
    pub wiggle: Option<Wiggle>,
    /// A new value re-arms the robot (after a link fault, on the operator's
    /// action).
    pub arm_seq: u64,
    /// (sequence, mm): a new sequence says the loaded instrument is inserted
    /// this far past the grippers (stated at loading): its travel and depth
    /// start there.
    #[serde(default)]
    pub inserted: (u64, f64),
    /// A stop that disarms the robot until the operator ends it (E-STOP,
    /// HOLD, the console's end, a signal): setpoints go out with enable = 0, so that the
    /// firmware itself brings every axis to rest and keeps the grippers as
    /// they are; ending the stop arms it again.
    #[serde(default)]
    pub disable: bool,
    /// The operator confirmed referencing the carts (while they are not
    /// referenced, nothing moves without it).
    #[serde(default)]
    pub reference: bool,
    /// The operator's E-STOP is latched (the in-process loop halts on
    /// `halt` and `disable`; a robot node also stops for any console's).
    #[serde(default)]
    pub estop: bool,
    /// Counts the operator's resumes from HOLD: a robot node leaves its own
    /// HOLD only on a new value, sent with the motion input released.
    #[serde(default)]
    pub resume_seq: u64,
}

impl OperatorCommand {
    pub fn halt(now_s: f64) -> Self {
        OperatorCommand {
            disable: false,
            reference: false,
            jog: PerAxis::default(),
            halt: true,
            issued_s: now_s,
            exchange: ExchangeRequest::None,
            instrument: 0,
            zero_seq: 0,
            wiggle: None,
            arm_seq: 0,
            inserted: (0, 0.0),
            estop: false,
            resume_seq: 0,
        }
    }

    /// The ideal velocity over the control period that starts at `now_s`:
    /// an axis whose deadline falls inside the period moves for the part of
    /// the period before it, so a step's ideal covers exactly its distance.
    pub fn velocity_at(&self, now_s: f64, period_s: f64) -> PerAxis<f64> {
        self.jog
            .map(|_, j| j.velocity * self.fraction(j, now_s, period_s))
    }

    /// The velocity to command for that period so that an axis limited to
    /// `acceleration` really covers the ideal distance (see
    /// `drive::last_period_velocity`).
    pub fn command_at(
        &self,
        now_s: f64,
        period_s: f64,
        acceleration: PerAxis<f64>,
    ) -> PerAxis<f64> {
        self.jog.map(|axis, j| {
            let f = self.fraction(j, now_s, period_s);
            if f >= 1.0 || f <= 0.0 {
                j.velocity * f
            } else {
                crate::drive::last_period_velocity(j.velocity, f, acceleration[axis], period_s)
            }
        })
    }

    fn fraction(&self, j: AxisJog, now_s: f64, period_s: f64) -> f64 {
        (j.until_s - now_s).clamp(0.0, period_s) / period_s
    }
}
