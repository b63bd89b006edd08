//! The vocabulary shared by the drive, the link and the simulator: carts,
//! axes, grippers, setpoints (host to robot) and telemetry (robot to host).
//!
//! Per-axis values are in the axis's own unit: millimetres (and mm/s) for
//! translation, degrees (and deg/s) for rotation. `PerAxis` names its fields
//! `trans` and `rot` so the unit is never in doubt.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::{Index, IndexMut};

/// One of the two carts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub enum CartId {
    A,
    B,
}

impl CartId {
    pub const ALL: [CartId; 2] = [CartId::A, CartId::B];

    pub fn other(self) -> CartId {
        match self {
            CartId::A => CartId::B,
            CartId::B => CartId::A,
        }
    }

    pub fn index(self) -> usize {
        match self {
            CartId::A => 0,
            CartId::B => 1,
        }
    }
}

impl fmt::Display for CartId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            CartId::A => "A",
            CartId::B => "B",
        })
    }
}

/// The two axes of a cart.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub enum Axis {
    Translation,
    Rotation,
}

impl Axis {
    pub const ALL: [Axis; 2] = [Axis::Translation, Axis::Rotation];

    /// 0 translation, 1 rotation (the wire's and the firmware's order).
    pub fn index(self) -> usize {
        match self {
            Axis::Translation => 0,
            Axis::Rotation => 1,
        }
    }

    /// The other axis of a cart.
    pub fn other(self) -> Axis {
        match self {
            Axis::Translation => Axis::Rotation,
            Axis::Rotation => Axis::Translation,
        }
    }

    /// Unit of a position on this axis.
    pub fn unit(self) -> &'static str {
        match self {
            Axis::Translation => "mm",
            Axis::Rotation => "deg",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Axis::Translation => "translation",
            Axis::Rotation => "rotation",
        }
    }
}

/// A value for each axis: `trans` in mm (or mm/s ...), `rot` in deg.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct PerAxis<T> {
    pub trans: T,
    pub rot: T,
}

impl<T> PerAxis<T> {
    pub const fn new(trans: T, rot: T) -> Self {
        PerAxis { trans, rot }
    }

    pub fn map<U>(self, mut f: impl FnMut(Axis, T) -> U) -> PerAxis<U> {
        PerAxis {
            trans: f(Axis::Translation, self.trans),
            rot: f(Axis::Rotation, self.rot),
        }
    }

    pub fn zip<U>(self, other: PerAxis<U>) -> PerAxis<(T, U)> {
        PerAxis {
            trans: (self.trans, other.trans),
            rot: (self.rot, other.rot),
        }
    }

    pub fn iter(&self) -> impl Iterator<Item = (Axis, &T)> {
        [
            (Axis::Translation, &self.trans),
            (Axis::Rotation, &self.rot),
        ]
        .into_iter()
    }
}

impl<T> Index<Axis> for PerAxis<T> {
    type Output = T;
    fn index(&self, axis: Axis) -> &T {
        match axis {
            Axis::Translation => &self.trans,
            Axis::Rotation => &self.rot,
        }
    }
}

impl<T> IndexMut<Axis> for PerAxis<T> {
    fn index_mut(&mut self, axis: Axis) -> &mut T {
        match axis {
            Axis::Translation => &mut self.trans,
            Axis::Rotation => &mut self.rot,
        }
    }
}

/// A value for each cart, indexed by `CartId`.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
pub struct PerCart<T>(pub [T; 2]);

impl<T> Index<CartId> for PerCart<T> {
    type Output = T;
    fn index(&self, cart: CartId) -> &T {
        &self.0[cart.index()]
    }
}

impl<T> IndexMut<CartId> for PerCart<T> {
    fn index_mut(&mut self, cart: CartId) -> &mut T {
        &mut self.0[cart.index()]
    }
}

/// State of a membrane gripper, as the robot reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub enum GripState {
    Released,
    Clamping,
    Clamped,
    Releasing,
}

impl GripState {
    pub fn label(self) -> &'static str {
        match self {
            GripState::Released => "RELEASED",
            GripState::Clamping => "CLAMPING",
            GripState::Clamped => "CLAMPED",
            GripState::Releasing => "RELEASING",
        }
    }

    /// True while the membrane touches the instrument at all: the cart must
    /// then move with the instrument.
    pub fn is_engaged(self) -> bool {
        self != GripState::Released
    }
}

/// What the host asks a gripper to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, schemars::JsonSchema)]
pub enum GripCommand {
    Clamp,
    Release,
}

/// What the host asks an axis to do: hold a velocity (axis units per second)
/// or go to a position (axis units) at the return speed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum AxisCommand {
    Velocity(f64),
    Position(f64),
}

/// Desired state of one cart.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CartSetpoint {
    pub axes: PerAxis<AxisCommand>,
    pub grip: GripCommand,
}

impl CartSetpoint {
    /// Both axes to rest, gripper as given.
    pub fn rest(grip: GripCommand) -> Self {
        CartSetpoint {
            axes: PerAxis::new(AxisCommand::Velocity(0.0), AxisCommand::Velocity(0.0)),
            grip,
        }
    }
}

/// Desired state of the whole robot for one control period.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Setpoint {
    pub carts: PerCart<CartSetpoint>,
}

/// Measured state of one axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct AxisTelemetry {
    /// Axis units (mm or deg), 0 at home, the centre of the stroke.
    pub position: f64,
    /// Axis units per second.
    pub velocity: f64,
}

/// Whether a cart's positions are known: a stepper driver counts from
/// wherever it stood at power-up until the firmware has found the cart's
/// limit switches (`assets/PROTOCOL.md`, "Referencing").
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
pub enum Reference {
    /// Positions are from home.
    #[default]
    Referenced,
    /// The firmware is finding the limit switches.
    Referencing,
    /// Positions mean nothing yet; the cart may not move.
    Unreferenced,
}

/// Measured state of one cart.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CartTelemetry {
    pub axes: PerAxis<AxisTelemetry>,
    pub grip: GripState,
    /// Robot time at which `grip` was entered.
    pub grip_since_s: f64,
    /// Recordings from before referencing existed read as referenced.
    #[serde(default)]
    pub reference: Reference,
}

/// Measured state of the robot at one instant.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Telemetry {
    /// Robot time of the measurement.
    pub time_s: f64,
    pub carts: PerCart<CartTelemetry>,
}

impl Telemetry {
    pub fn clamped_count(&self) -> usize {
        CartId::ALL
            .iter()
            .filter(|&&c| self.carts[c].grip == GripState::Clamped)
            .count()
    }
}

/// Advances one axis by `h` towards `target` velocity at acceleration `a`,
/// exactly (constant acceleration, then constant velocity).
pub fn integrate(s: &mut AxisTelemetry, target: f64, a: f64, h: f64) {
    let dv = target - s.velocity;
    let t_acc = dv.abs() / a;
    if t_acc >= h {
        let v1 = s.velocity + dv.signum() * a * h;
        s.position += 0.5 * (s.velocity + v1) * h;
        s.velocity = v1;
    } else {
        s.position += 0.5 * (s.velocity + target) * t_acc + target * (h - t_acc);
        s.velocity = target;
    }
}

/// How an axis follows its command over a short step `h` (a fraction of a
/// millisecond): a velocity within the return speed, reached at the
/// acceleration limit; or a position, approached at up to the return speed
/// and braked onto at the acceleration limit (the stepper drivers' own
/// motion control). The simulated robot moves its axes with this, and the
/// drive predicts them with it across the link's delay.
pub fn follow(s: &mut AxisTelemetry, command: AxisCommand, return_speed: f64, a: f64, h: f64) {
    let target = match command {
        AxisCommand::Velocity(v) => v.clamp(-return_speed, return_speed),
        AxisCommand::Position(x) => {
            let e = x - s.position;
            // Within a micrometre (a fraction of a microstep) and slow
            // enough to stop in two steps: arrived.
            if e.abs() < 1e-3 && s.velocity.abs() <= 2.0 * a * h {
                s.position = x;
                s.velocity = 0.0;
                0.0
            } else {
                // Fastest speed from which braking in steps of h still stops
                // at the target.
                let brake = a * (-0.5 * h + (0.25 * h * h + 2.0 * e.abs() / a).sqrt());
                e.signum() * return_speed.min(brake)
            }
        }
    };
    if s.velocity != 0.0 || target != 0.0 {
        integrate(s, target, a, h);
    }
}

/// The parameters of one axis in that axis's unit (mm or deg), times in s.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisParams {
    pub stroke: f64,
    pub return_speed: f64,
    pub acceleration: f64,
    pub clamp_time_s: f64,
    pub release_time_s: f64,
    pub velocity_limit: f64,
    pub end_margin: f64,
    pub match_tolerance: f64,
}

impl AxisParams {
    /// Distance from home to either hard end.
    pub fn half_stroke(&self) -> f64 {
        self.stroke / 2.0
    }

    /// Time to change velocity by `dv` at the acceleration limit.
    pub fn time_to_change_s(&self, dv: f64) -> f64 {
        dv.abs() / self.acceleration
    }

    /// Distance to come to rest from velocity `v`.
    pub fn braking_distance(&self, v: f64) -> f64 {
        v * v / (2.0 * self.acceleration)
    }
}
