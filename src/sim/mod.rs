//! The simulated robot: pure and deterministic, stepped with time passed in.
//!
//! Per cart, two axes with an acceleration limit and hard stroke ends, and a
//! membrane gripper that moves the instrument only when fully clamped. The
//! simulator never resolves a mistake silently: a clamp or release while the
//! cart and the instrument move at different speeds, two clamped carts moving
//! apart, an instrument that no gripper holds, and a cart at a hard stroke
//! end are each recorded as a fault event with its time and magnitude.

use crate::config::{AxisParams, Config};
use crate::robot::{
    Axis, AxisTelemetry, CartId, CartSetpoint, CartTelemetry, GripCommand, GripState, PerAxis,
    PerCart, Setpoint, Telemetry,
};
use serde::Serialize;
use std::fmt;

/// What the simulator needs to know about the robot.
#[derive(Clone, Debug, PartialEq)]
pub struct SimParams {
    pub axes: PerAxis<AxisParams>,
    /// Each cart's gripper.
    pub grippers: PerCart<GripperTimes>,
    /// Fraction of a gripper's motion lost to slip, per cart.
    pub slip: PerCart<f64>,
    /// Velocity differences above these are faults (axis units per second).
    pub fault_tolerance: PerAxis<f64>,
    pub substep_s: f64,
}

impl SimParams {
    pub fn from_config(c: &Config) -> Self {
        SimParams {
            axes: c.axes(),
            grippers: PerCart(CartId::ALL.map(|id| {
                let g = c.gripper.cart(id);
                GripperTimes {
                    clamp_time_s: g.clamp_time_ms / 1000.0,
                    release_time_s: g.release_time_ms / 1000.0,
                }
            })),
            slip: PerCart([c.sim.slip_fraction_a, c.sim.slip_fraction_b]),
            fault_tolerance: PerAxis::new(
                c.sim.fault_velocity_tolerance_mm_s,
                c.sim.fault_velocity_tolerance_deg_s,
            ),
            substep_s: c.sim.substep_ms / 1000.0,
        }
    }
}

/// Kinds of fault the simulator detects.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
pub enum FaultKind {
    /// A gripper clamped while its cart and the instrument moved at
    /// different velocities.
    ClampMismatch,
    /// A gripper released while its cart and the instrument moved at
    /// different velocities.
    ReleaseMismatch,
    /// Both grippers clamped while the carts moved at different velocities.
    ClampedCartsDiffer,
    /// No gripper held the instrument.
    InstrumentUnheld,
    /// A cart reached a hard stroke end.
    HardEnd,
}

impl FaultKind {
    const ALL: [FaultKind; 5] = [
        FaultKind::ClampMismatch,
        FaultKind::ReleaseMismatch,
        FaultKind::ClampedCartsDiffer,
        FaultKind::InstrumentUnheld,
        FaultKind::HardEnd,
    ];

    pub fn describe(self) -> &'static str {
        match self {
            FaultKind::ClampMismatch => "clamp at a velocity mismatch",
            FaultKind::ReleaseMismatch => "release at a velocity mismatch",
            FaultKind::ClampedCartsDiffer => "clamped carts moving differently",
            FaultKind::InstrumentUnheld => "instrument held by no gripper",
            FaultKind::HardEnd => "cart at a hard stroke end",
        }
    }
}

/// One fault episode: from the first substep the condition held to the
/// last, with its largest magnitude (a velocity difference in axis units per
/// second, or for `HardEnd` the speed at which the cart reached the end).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FaultEvent {
    pub kind: FaultKind,
    pub cart: Option<CartId>,
    pub axis: Option<Axis>,
    pub start_s: f64,
    pub end_s: f64,
    pub magnitude: f64,
}

impl fmt::Display for FaultEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.3} s: {}", self.start_s, self.kind.describe())?;
        if let Some(cart) = self.cart {
            write!(f, ", cart {cart}")?;
        }
        if let Some(axis) = self.axis {
            write!(
                f,
                ", {} ({:.3} {}{})",
                axis.name(),
                self.magnitude,
                axis.unit(),
                if self.kind == FaultKind::HardEnd {
                    "/s at impact"
                } else {
                    "/s"
                }
            )?;
        }
        Ok(())
    }
}

/// How long a cart's gripper takes to clamp fully and to release fully.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperTimes {
    pub clamp_time_s: f64,
    pub release_time_s: f64,
}

/// A membrane gripper. Its engagement runs from 0 (released) to 1 (clamped)
/// over the clamp time, and back over the release time; a new command in
/// mid-transition turns it around from where it is.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Gripper {
    command: GripCommand,
    /// Engagement when `command` was given.
    from: f64,
    since_s: f64,
    state: GripState,
    state_since_s: f64,
}

impl Gripper {
    fn clamped(time_s: f64) -> Self {
        Gripper {
            command: GripCommand::Clamp,
            from: 1.0,
            since_s: time_s,
            state: GripState::Clamped,
            state_since_s: time_s,
        }
    }

    /// Time at which the current command completes.
    fn completes_at_s(&self, p: &GripperTimes) -> f64 {
        match self.command {
            GripCommand::Clamp => self.since_s + (1.0 - self.from) * p.clamp_time_s,
            GripCommand::Release => self.since_s + self.from * p.release_time_s,
        }
    }

    fn engagement(&self, t: f64, p: &GripperTimes) -> f64 {
        let dt = t - self.since_s;
        match self.command {
            GripCommand::Clamp => (self.from + dt / p.clamp_time_s).min(1.0),
            GripCommand::Release => (self.from - dt / p.release_time_s).max(0.0),
        }
    }

    fn command(&mut self, command: GripCommand, t: f64, p: &GripperTimes) {
        if command == self.command {
            return;
        }
        self.from = self.engagement(t, p);
        self.command = command;
        self.since_s = t;
        self.update_state(t, p);
    }

    /// Brings `state` up to time `t`. A tiny slack absorbs rounding in the
    /// accumulated time, so a 50 ms clamp reads as done at a tick 50 ms on.
    fn update_state(&mut self, t: f64, p: &GripperTimes) {
        let done = t + 1e-9 >= self.completes_at_s(p);
        let state = match (self.command, done) {
            (GripCommand::Clamp, true) => GripState::Clamped,
            (GripCommand::Clamp, false) => GripState::Clamping,
            (GripCommand::Release, true) => GripState::Released,
            (GripCommand::Release, false) => GripState::Releasing,
        };
        if state != self.state {
            self.state_since_s = if done {
                self.completes_at_s(p).min(t)
            } else {
                t
            };
            self.state = state;
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct SimCart {
    axes: PerAxis<AxisTelemetry>,
    gripper: Gripper,
    command: CartSetpoint,
}

pub use crate::robot::integrate;

#[derive(Clone, Copy, PartialEq, Eq)]
enum Holders {
    None,
    One(CartId),
    Both,
}

/// The simulated robot.
#[derive(Clone, Debug)]
pub struct SimRobot {
    params: SimParams,
    time_s: f64,
    carts: PerCart<SimCart>,
    instrument: PerAxis<AxisTelemetry>,
    /// True while no instrument is loaded or an exchange is under way: an
    /// unheld instrument is then expected, not a fault.
    exchange: bool,
    /// The grippers' compressed-air supply is up. Down, every membrane
    /// loses its pressure over its release time, whatever its valve, and
    /// regains it over its clamp time once the supply is back.
    air: bool,
    faults: Vec<FaultEvent>,
    /// Index into `faults` of each open episode, by `slot()`.
    open: [Option<usize>; 20],
    min_clamped: usize,
}

fn slot(kind: FaultKind, cart: Option<CartId>, axis: Option<Axis>) -> usize {
    let k = FaultKind::ALL.iter().position(|&x| x == kind).unwrap_or(0);
    let c = cart.map_or(0, CartId::index);
    let a = match axis {
        Some(Axis::Rotation) => 1,
        _ => 0,
    };
    k * 4 + c * 2 + a
}

impl SimRobot {
    /// Both carts at home with the instrument clamped by both grippers.
    pub fn new(params: SimParams) -> Self {
        let cart = SimCart {
            axes: PerAxis::default(),
            gripper: Gripper::clamped(0.0),
            command: CartSetpoint::rest(GripCommand::Clamp),
        };
        SimRobot {
            params,
            time_s: 0.0,
            carts: PerCart([cart, cart]),
            instrument: PerAxis::default(),
            exchange: false,
            air: true,
            faults: Vec::new(),
            open: [None; 20],
            min_clamped: 2,
        }
    }

    pub fn from_config(c: &Config) -> Self {
        SimRobot::new(SimParams::from_config(c))
    }

    pub fn params(&self) -> &SimParams {
        &self.params
    }

    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The instrument's true insertion depth (mm) and rotation (deg),
    /// cumulative, with their velocities.
    pub fn instrument(&self) -> PerAxis<AxisTelemetry> {
        self.instrument
    }

    /// The fault events after the first `seen`, as text; `seen` moves on.
    pub fn faults_since(&self, seen: &mut usize) -> Vec<String> {
        let faults = self.faults();
        let new = faults[(*seen).min(faults.len())..]
            .iter()
            .map(|f| f.to_string())
            .collect();
        *seen = faults.len();
        new
    }

    pub fn faults(&self) -> &[FaultEvent] {
        &self.faults
    }

    /// Fewest fully clamped grippers seen at any substep so far.
    pub fn min_clamped(&self) -> usize {
        self.min_clamped
    }

    /// The grippers' air supply goes down (false) or comes back (fault
    /// injection). With it down no gripper holds the instrument, and an
    /// instrument no gripper holds is a fault outside an exchange.
    pub fn set_air_supply(&mut self, on: bool) {
        self.air = on;
    }

    /// Allows (or forbids again) an instrument that no gripper holds.
    pub fn set_exchange(&mut self, exchange: bool) {
        self.exchange = exchange;
    }

    /// Sets a cart's gripper, as a robot may boot with it, for tests: a
    /// command (clamp or release) and how far engaged it is (0 released,
    /// 1 clamped; in between it is on its way).
    pub fn set_gripper(&mut self, cart: CartId, command: GripCommand, engagement: f64) {
        let t = self.time_s;
        let p = &self.params.grippers[cart];
        let g = &mut self.carts[cart].gripper;
        g.command = command;
        g.from = engagement.clamp(0.0, 1.0);
        g.since_s = t;
        g.state_since_s = t;
        g.state = GripState::Clamping;
        g.update_state(t, p);
        g.state_since_s = t;
    }

    /// Places a cart, for tests and snapshots. Its gripper keeps its state.
    pub fn place_cart(&mut self, cart: CartId, trans_mm: f64, rot_deg: f64) {
        let c = &mut self.carts[cart];
        c.axes.trans = AxisTelemetry {
            position: trans_mm,
            velocity: 0.0,
        };
        c.axes.rot = AxisTelemetry {
            position: rot_deg,
            velocity: 0.0,
        };
    }

    pub fn telemetry(&self) -> Telemetry {
        let cart = |c: &SimCart| CartTelemetry {
            axes: c.axes,
            grip: c.gripper.state,
            grip_since_s: c.gripper.state_since_s,
            reference: crate::robot::Reference::Referenced,
        };
        Telemetry {
            time_s: self.time_s,
            carts: PerCart([cart(&self.carts.0[0]), cart(&self.carts.0[1])]),
        }
    }

    /// Applies `setpoint` for `duration_s` of robot time.
    pub fn step(&mut self, setpoint: &Setpoint, duration_s: f64) {
        if !(duration_s.is_finite() && duration_s > 0.0) {
            return;
        }
        for id in CartId::ALL {
            let (params, cart) = (&self.params.grippers[id], &mut self.carts[id]);
            cart.command = setpoint.carts[id];
            // A membrane holds only with the supply's pressure behind it.
            let grip = if self.air {
                setpoint.carts[id].grip
            } else {
                GripCommand::Release
            };
            cart.gripper.command(grip, self.time_s, params);
        }
        let n = (duration_s / self.params.substep_s).ceil().max(1.0) as usize;
        let h = duration_s / n as f64;
        let start = self.time_s;
        for i in 0..n {
            self.substep(h, start + (i + 1) as f64 * h);
        }
    }

    fn substep(&mut self, h: f64, t1: f64) {
        let p = &self.params;
        let clamped_at_start: PerCart<bool> =
            PerCart([0, 1].map(|i| self.carts.0[i].gripper.state == GripState::Clamped));
        let transitioning: PerCart<bool> = PerCart([0, 1].map(|i| {
            matches!(
                self.carts.0[i].gripper.state,
                GripState::Clamping | GripState::Releasing
            )
        }));

        // Axes.
        let mut mean_velocity: PerCart<PerAxis<f64>> = PerCart::default();
        let mut hit_end: [[Option<f64>; 2]; 2] = [[None; 2]; 2];
        for id in CartId::ALL {
            let cart = &mut self.carts[id];
            for axis in Axis::ALL {
                let ap = &p.axes[axis];
                let s = &mut cart.axes[axis];
                let before = s.position;
                crate::robot::follow(
                    s,
                    cart.command.axes[axis],
                    ap.return_speed,
                    ap.acceleration,
                    h,
                );
                let half = ap.half_stroke();
                if s.position.abs() >= half - 1e-9 {
                    let speed = s.velocity.abs();
                    s.position = s.position.clamp(-half, half);
                    if s.velocity * s.position > 0.0 {
                        s.velocity = 0.0;
                    }
                    hit_end[id.index()][axis as usize] = Some(speed);
                }
                mean_velocity[id][axis] = (s.position - before) / h;
            }
        }

        // The instrument moves with the fully clamped cart(s).
        let mut fault_now: [(FaultKind, Option<CartId>, Option<Axis>, f64); 12] =
            [(FaultKind::HardEnd, None, None, 0.0); 12];
        let mut n_faults = 0;
        let mut flag = |k, c, a, m| {
            if n_faults < fault_now.len() {
                fault_now[n_faults] = (k, c, a, m);
                n_faults += 1;
            }
        };
        let holders = match (clamped_at_start[CartId::A], clamped_at_start[CartId::B]) {
            (true, true) => Holders::Both,
            (true, false) => Holders::One(CartId::A),
            (false, true) => Holders::One(CartId::B),
            (false, false) => Holders::None,
        };
        let mut inst_v = PerAxis::new(0.0, 0.0);
        for axis in Axis::ALL {
            let tol = p.fault_tolerance[axis];
            inst_v[axis] = match holders {
                Holders::One(c) => mean_velocity[c][axis] * (1.0 - p.slip[c]),
                Holders::Both => {
                    let (va, vb) = (
                        mean_velocity[CartId::A][axis],
                        mean_velocity[CartId::B][axis],
                    );
                    if (va - vb).abs() > tol {
                        flag(
                            FaultKind::ClampedCartsDiffer,
                            None,
                            Some(axis),
                            (va - vb).abs(),
                        );
                    }
                    0.5 * (va + vb) * (1.0 - 0.5 * (p.slip[CartId::A] + p.slip[CartId::B]))
                }
                Holders::None => 0.0,
            };
            for id in CartId::ALL {
                if transitioning[id] {
                    let diff = (mean_velocity[id][axis] - inst_v[axis]).abs();
                    if diff > tol {
                        let kind = if self.carts[id].gripper.command == GripCommand::Clamp {
                            FaultKind::ClampMismatch
                        } else {
                            FaultKind::ReleaseMismatch
                        };
                        flag(kind, Some(id), Some(axis), diff);
                    }
                }
                if let Some(speed) = hit_end[id.index()][axis as usize] {
                    flag(FaultKind::HardEnd, Some(id), Some(axis), speed);
                }
            }
        }
        if holders == Holders::None && !self.exchange {
            flag(FaultKind::InstrumentUnheld, None, None, 0.0);
        }
        for axis in Axis::ALL {
            let s = &mut self.instrument[axis];
            s.position += inst_v[axis] * h;
            s.velocity = inst_v[axis];
        }

        // Grippers advance to the end of the substep.
        self.time_s = t1;
        for id in CartId::ALL {
            let params = &self.params.grippers[id];
            self.carts[id].gripper.update_state(t1, params);
        }
        let clamped = CartId::ALL
            .iter()
            .filter(|&&c| self.carts[c].gripper.state == GripState::Clamped)
            .count();
        // An exchange frees the instrument on purpose; count only the time an
        // instrument is meant to be held.
        if !self.exchange {
            self.min_clamped = self.min_clamped.min(clamped);
        }

        // Fault episodes: open new ones, extend continuing ones, close the rest.
        let mut still_open = [false; 20];
        for &(kind, cart, axis, magnitude) in &fault_now[..n_faults] {
            let s = slot(kind, cart, axis);
            still_open[s] = true;
            match self.open[s] {
                Some(i) => {
                    let e = &mut self.faults[i];
                    e.end_s = t1;
                    e.magnitude = e.magnitude.max(magnitude);
                }
                None => {
                    self.open[s] = Some(self.faults.len());
                    self.faults.push(FaultEvent {
                        kind,
                        cart,
                        axis,
                        start_s: t1 - h,
                        end_s: t1,
                        magnitude,
                    });
                }
            }
        }
        for (s, open) in self.open.iter_mut().enumerate() {
            if !still_open[s] {
                *open = None;
            }
        }
    }
}

#[cfg(test)]
mod tests;
