//! The alternating grip drive: operator intent and telemetry in, setpoints
//! out. Pure: no I/O and no clock; the time of each step is passed in.
//!
//! A `Drive` runs a strategy (which cart leads, when to hand over, where the
//! follower returns) and then a guard that every strategy's output passes
//! through: the safety rules hold whatever a strategy asks for.

pub mod guard;
mod paper;

pub use guard::GuardReport;

use crate::config::{AxisParams, Config, StrategyName};
use crate::robot::{
    Axis, AxisCommand, CartId, CartSetpoint, CartTelemetry, GripCommand, PerAxis, PerCart,
    Setpoint, Telemetry,
};
use serde::Serialize;

/// What the operator wants the instrument to do.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Intent {
    /// Instrument velocity: mm/s insertion (+) or retraction (-), deg/s.
    pub velocity: PerAxis<f64>,
    /// Decelerate every axis to rest and keep every gripper as it is.
    pub halt: bool,
}

impl Intent {
    pub const HALT: Intent = Intent {
        velocity: PerAxis::new(0.0, 0.0),
        halt: true,
    };

    pub fn velocity(trans_mm_s: f64, rot_deg_s: f64) -> Self {
        Intent {
            velocity: PerAxis::new(trans_mm_s, rot_deg_s),
            halt: false,
        }
    }
}

/// What the drive is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Phase {
    /// The leader drives; the follower releases and returns home.
    Normal,
    /// The leader is near its stroke end; the follower matches the
    /// instrument's velocity and clamps.
    Handover,
    /// Every axis decelerates to rest; grippers are kept as they are.
    Halted,
}

/// The parameters a strategy works with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveParams {
    pub axes: PerAxis<AxisParams>,
    pub control_period_s: f64,
    pub clamp_time_s: f64,
    pub release_time_s: f64,
}

impl DriveParams {
    pub fn from_config(c: &Config) -> Self {
        DriveParams {
            axes: c.axes(),
            control_period_s: c.control_period_s(),
            clamp_time_s: c.gripper_clamp_time_s(),
            release_time_s: c.gripper_release_time_s(),
        }
    }

    /// The operator's velocity clamped to the limits (Algorithm 1, lines 1-2).
    /// A value that is not a number commands nothing.
    pub fn clamp_velocity(&self, v: PerAxis<f64>) -> PerAxis<f64> {
        v.map(|axis, v| {
            let limit = self.axes[axis].velocity_limit;
            if v.is_finite() {
                v.clamp(-limit, limit)
            } else {
                0.0
            }
        })
    }

    /// Whether a cart moves at `v` on every axis, within tolerance.
    pub fn velocity_reached(&self, cart: &CartTelemetry, v: PerAxis<f64>) -> bool {
        Axis::ALL
            .iter()
            .all(|&a| (cart.axes[a].velocity - v[a]).abs() <= self.axes[a].match_tolerance)
    }
}

/// A strategy's decision for one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StrategyStep {
    pub setpoint: Setpoint,
    pub leader: CartId,
    pub phase: Phase,
    /// The roles swapped on this step.
    pub swapped: bool,
    /// Where each cart's usable stroke ends for the commanded direction, in
    /// axis units from home (None on an axis that is not commanded to move).
    pub usable_end: PerAxis<Option<f64>>,
}

/// An alternating grip strategy.
pub trait Strategy: Send {
    fn name(&self) -> StrategyName;
    /// One control step. `v` is already clamped to the limits.
    fn step(
        &mut self,
        v: PerAxis<f64>,
        telemetry: &Telemetry,
        params: &DriveParams,
    ) -> StrategyStep;
    fn leader(&self) -> CartId;
}

pub fn strategy(name: StrategyName) -> Box<dyn Strategy> {
    match name {
        StrategyName::Paper => Box::new(paper::Paper::new()),
    }
}

/// The drive's output for one control period.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DriveOutput {
    pub setpoint: Setpoint,
    pub leader: CartId,
    pub phase: Phase,
    /// Instrument velocity commanded on this step, after the limits: zero
    /// while halted.
    pub commanded: PerAxis<f64>,
    /// The roles swapped on this step.
    pub handover: bool,
    pub usable_end: PerAxis<Option<f64>>,
    /// How much slower than commanded the leader was told to move, per axis
    /// (axis units per second, >= 0): the stroke ran short. Zero while the
    /// strategy keeps up.
    pub shortfall: PerAxis<f64>,
    pub guard: GuardReport,
}

impl DriveOutput {
    /// The instrument was told to move slower than the operator asked.
    pub fn fell_short(&self) -> bool {
        Axis::ALL.iter().any(|&a| self.shortfall[a] > 1e-9)
    }
}

/// A strategy behind the safety guard.
pub struct Drive {
    params: DriveParams,
    strategy: Box<dyn Strategy>,
    last: Setpoint,
    handovers: u64,
}

impl Drive {
    pub fn new(config: &Config) -> Self {
        Drive::with_strategy(config, config.drive.strategy)
    }

    pub fn with_strategy(config: &Config, name: StrategyName) -> Self {
        Drive {
            params: DriveParams::from_config(config),
            strategy: strategy(name),
            last: Setpoint {
                carts: PerCart([CartSetpoint::rest(GripCommand::Clamp); 2]),
            },
            handovers: 0,
        }
    }

    pub fn params(&self) -> &DriveParams {
        &self.params
    }

    pub fn strategy_name(&self) -> StrategyName {
        self.strategy.name()
    }

    pub fn handovers(&self) -> u64 {
        self.handovers
    }

    pub fn leader(&self) -> CartId {
        self.strategy.leader()
    }

    /// One control step at robot time `now_s` (the time of `telemetry`).
    pub fn step(&mut self, intent: &Intent, telemetry: &Telemetry) -> DriveOutput {
        let (step, commanded) = if intent.halt {
            (self.halt_step(), PerAxis::new(0.0, 0.0))
        } else {
            let v = self.params.clamp_velocity(intent.velocity);
            (self.strategy.step(v, telemetry, &self.params), v)
        };
        let (setpoint, guard) = guard::apply(step.setpoint, telemetry, &self.params);
        let shortfall = commanded.map(|axis, c| {
            let told = commanded_velocity(setpoint.carts[step.leader].axes[axis]).unwrap_or(0.0);
            if c.signum() == told.signum() || told == 0.0 {
                (c.abs() - told.abs()).max(0.0)
            } else {
                c.abs()
            }
        });
        if step.swapped {
            self.handovers += 1;
        }
        self.last = setpoint;
        DriveOutput {
            setpoint,
            leader: step.leader,
            phase: step.phase,
            commanded,
            handover: step.swapped,
            usable_end: step.usable_end,
            shortfall,
            guard,
        }
    }

    /// Every axis to rest, every gripper as last commanded.
    fn halt_step(&self) -> StrategyStep {
        let mut setpoint = self.last;
        for id in CartId::ALL {
            setpoint.carts[id] = CartSetpoint::rest(self.last.carts[id].grip);
        }
        StrategyStep {
            setpoint,
            leader: self.strategy.leader(),
            phase: Phase::Halted,
            swapped: false,
            usable_end: PerAxis::new(None, None),
        }
    }
}

/// Velocity part of an axis command, if it is one.
pub(crate) fn commanded_velocity(c: AxisCommand) -> Option<f64> {
    match c {
        AxisCommand::Velocity(v) => Some(v),
        AxisCommand::Position(_) => None,
    }
}
