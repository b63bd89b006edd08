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
            cart.gripper
                .command(setpoint.carts[id].grip, self.time_s, params);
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
mod tests {
    use super::*;
    use crate::robot::AxisCommand;

    fn sim() -> SimRobot {
        SimRobot::from_config(&Config::default())
    }

    fn setpoint(a: CartSetpoint, b: CartSetpoint) -> Setpoint {
        Setpoint {
            carts: PerCart([a, b]),
        }
    }

    fn vel(trans: f64, rot: f64, grip: GripCommand) -> CartSetpoint {
        CartSetpoint {
            axes: PerAxis::new(AxisCommand::Velocity(trans), AxisCommand::Velocity(rot)),
            grip,
        }
    }

    #[test]
    fn gripper_takes_the_clamp_time_to_release_and_clamp() {
        let mut s = sim();
        let hold = vel(0.0, 0.0, GripCommand::Clamp);
        let release = vel(0.0, 0.0, GripCommand::Release);
        s.step(&setpoint(hold, release), 0.049);
        assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Releasing);
        s.step(&setpoint(hold, release), 0.001);
        let t = s.telemetry();
        assert_eq!(t.carts[CartId::B].grip, GripState::Released);
        assert!((t.carts[CartId::B].grip_since_s - 0.050).abs() < 1e-9);
        s.step(&setpoint(hold, hold), 0.030);
        assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Clamping);
        s.step(&setpoint(hold, hold), 0.020);
        assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Clamped);
        assert!(s.faults().is_empty(), "{:?}", s.faults());
        assert_eq!(s.min_clamped(), 1);
    }

    /// Each cart's gripper keeps its own times.
    #[test]
    fn each_cart_has_its_own_gripper_times() {
        let c = Config::from_toml(
            "[gripper.a]\nrelease_time_ms = 80.0\n[gripper.b]\nrelease_time_ms = 30.0\n",
            "t",
        )
        .unwrap();
        let mut s = SimRobot::from_config(&c);
        let release = vel(0.0, 0.0, GripCommand::Release);
        // Both released: allowed here, no instrument is loaded for this.
        s.set_exchange(true);
        s.step(&setpoint(release, release), 0.030);
        let t = s.telemetry();
        assert_eq!(t.carts[CartId::A].grip, GripState::Releasing);
        assert_eq!(t.carts[CartId::B].grip, GripState::Released);
        s.step(&setpoint(release, release), 0.049);
        assert_eq!(s.telemetry().carts[CartId::A].grip, GripState::Releasing);
        s.step(&setpoint(release, release), 0.001);
        assert_eq!(s.telemetry().carts[CartId::A].grip, GripState::Released);
    }

    #[test]
    fn reversing_a_clamp_midway_releases_from_where_it_was() {
        let mut s = sim();
        let hold = vel(0.0, 0.0, GripCommand::Clamp);
        let release = vel(0.0, 0.0, GripCommand::Release);
        s.step(&setpoint(hold, release), 0.050);
        s.step(&setpoint(hold, hold), 0.020); // 40 % engaged
        s.step(&setpoint(hold, release), 0.019);
        assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Releasing);
        s.step(&setpoint(hold, release), 0.001);
        assert_eq!(s.telemetry().carts[CartId::B].grip, GripState::Released);
    }

    #[test]
    fn axis_reaches_velocity_at_the_acceleration_limit_exactly() {
        let mut s = sim();
        let go = vel(10.0, 0.0, GripCommand::Clamp);
        s.step(&setpoint(go, go), 0.020);
        let t = s.telemetry();
        assert!((t.carts[CartId::A].axes.trans.velocity - 10.0).abs() < 1e-12);
        // 10 ms of acceleration (0.05 mm) then 10 ms at 10 mm/s.
        assert!((t.carts[CartId::A].axes.trans.position - 0.15).abs() < 1e-9);
        // Two clamped carts moving alike carry the instrument, no fault.
        assert!((s.instrument().trans.position - 0.15).abs() < 1e-9);
        assert!(s.faults().is_empty());
    }

    #[test]
    fn two_clamped_carts_moving_apart_is_a_fault() {
        let mut s = sim();
        s.step(
            &setpoint(
                vel(5.0, 0.0, GripCommand::Clamp),
                vel(0.0, 0.0, GripCommand::Clamp),
            ),
            0.1,
        );
        let f = s.faults();
        assert_eq!(f.len(), 1, "{f:?}");
        assert_eq!(f[0].kind, FaultKind::ClampedCartsDiffer);
        assert!((f[0].magnitude - 5.0).abs() < 1e-6);
    }

    #[test]
    fn releasing_while_moving_against_the_instrument_is_a_fault() {
        let mut s = sim();
        s.step(
            &setpoint(
                vel(5.0, 0.0, GripCommand::Clamp),
                vel(-5.0, 0.0, GripCommand::Release),
            ),
            0.1,
        );
        let kinds: Vec<_> = s.faults().iter().map(|f| (f.kind, f.cart)).collect();
        assert!(
            kinds.contains(&(FaultKind::ReleaseMismatch, Some(CartId::B))),
            "{kinds:?}"
        );
    }

    /// A released gripper that clamps while its cart moves at another
    /// speed than the instrument; and the same clamp at matched speed, which
    /// is none.
    #[test]
    fn clamping_onto_an_instrument_at_another_speed_is_a_fault() {
        for (b_speed, fault) in [(-5.0, true), (5.0, false)] {
            let mut s = sim();
            let lead = vel(5.0, 0.0, GripCommand::Clamp);
            s.step(&setpoint(lead, vel(5.0, 0.0, GripCommand::Release)), 0.1);
            assert!(s.faults().is_empty(), "{:?}", s.faults());
            s.step(
                &setpoint(lead, vel(b_speed, 0.0, GripCommand::Release)),
                0.1,
            );
            s.step(&setpoint(lead, vel(b_speed, 0.0, GripCommand::Clamp)), 0.02);
            let kinds: Vec<_> = s.faults().iter().map(|f| (f.kind, f.cart)).collect();
            assert_eq!(
                kinds.contains(&(FaultKind::ClampMismatch, Some(CartId::B))),
                fault,
                "cart B at {b_speed} mm/s: {kinds:?}"
            );
            if fault {
                let f = s.faults()[0];
                assert!((f.magnitude - 10.0).abs() < 1e-6, "{f:?}");
            }
        }
    }

    #[test]
    fn an_unheld_instrument_is_a_fault_except_in_an_exchange() {
        let mut s = sim();
        let release = vel(0.0, 0.0, GripCommand::Release);
        s.step(&setpoint(release, release), 0.2);
        assert!(
            s.faults()
                .iter()
                .any(|f| f.kind == FaultKind::InstrumentUnheld)
        );
        assert_eq!(s.min_clamped(), 0);

        let mut s = sim();
        s.set_exchange(true);
        s.step(&setpoint(release, release), 0.2);
        assert!(s.faults().is_empty());
    }

    #[test]
    fn a_cart_stops_at_its_hard_end_and_it_is_a_fault() {
        let mut s = sim();
        let hold = vel(0.0, 0.0, GripCommand::Clamp);
        let release = vel(0.0, 0.0, GripCommand::Release);
        s.step(&setpoint(hold, release), 0.05);
        s.step(&setpoint(hold, vel(50.0, 0.0, GripCommand::Release)), 1.0);
        let t = s.telemetry();
        assert_eq!(t.carts[CartId::B].axes.trans.position, 8.75);
        let ends: Vec<_> = s
            .faults()
            .iter()
            .filter(|f| f.kind == FaultKind::HardEnd)
            .collect();
        assert_eq!(ends.len(), 1, "one episode, however long: {:?}", s.faults());
        assert!(ends[0].magnitude > 40.0);
    }

    #[test]
    fn position_command_arrives_at_rest() {
        let mut s = sim();
        let hold = vel(0.0, 0.0, GripCommand::Clamp);
        s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.05);
        let goto = CartSetpoint {
            axes: PerAxis::new(AxisCommand::Position(-6.0), AxisCommand::Position(30.0)),
            grip: GripCommand::Release,
        };
        s.step(&setpoint(hold, goto), 1.0);
        let b = s.telemetry().carts[CartId::B];
        assert!((b.axes.trans.position + 6.0).abs() < 1e-4, "{b:?}");
        assert!((b.axes.rot.position - 30.0).abs() < 1e-3, "{b:?}");
        assert!(
            b.axes.trans.velocity.abs() < 1e-6 && b.axes.rot.velocity.abs() < 1e-6,
            "{b:?}"
        );
        assert!(s.faults().is_empty());
    }

    #[test]
    fn slip_loses_the_configured_fraction() {
        let mut c = Config::default();
        c.sim.slip_fraction_a = 0.1;
        let mut s = SimRobot::from_config(&c);
        let hold = vel(0.0, 0.0, GripCommand::Clamp);
        s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.05);
        s.step(
            &setpoint(
                vel(5.0, 0.0, GripCommand::Clamp),
                vel(0.0, 0.0, GripCommand::Release),
            ),
            1.0,
        );
        let a = s.telemetry().carts[CartId::A].axes.trans.position;
        assert!((s.instrument().trans.position - 0.9 * a).abs() < 1e-9);
    }

    /// Faults that overlap in time are separate episodes, one per kind,
    /// cart and axis, each extended only by itself.
    #[test]
    fn overlapping_faults_are_separate_episodes() {
        let mut s = sim();
        let hold = vel(0.0, 0.0, GripCommand::Clamp);
        // Both clamped, the carts apart on both axes at once.
        s.step(
            &setpoint(
                vel(5.0, 20.0, GripCommand::Clamp),
                vel(0.0, 0.0, GripCommand::Clamp),
            ),
            0.1,
        );
        s.step(&setpoint(hold, hold), 0.2);
        // B released, then driven into both of its ends, one after the
        // other; then both released (no exchange) and A into its end too.
        s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.1);
        s.step(&setpoint(hold, vel(50.0, 0.0, GripCommand::Release)), 0.4);
        s.step(
            &setpoint(hold, vel(50.0, -100.0, GripCommand::Release)),
            0.6,
        );
        let release = vel(0.0, 0.0, GripCommand::Release);
        s.step(
            &setpoint(release, vel(50.0, -100.0, GripCommand::Release)),
            0.3,
        );
        s.step(
            &setpoint(
                vel(50.0, 0.0, GripCommand::Release),
                vel(50.0, -100.0, GripCommand::Release),
            ),
            0.6,
        );
        let got: Vec<_> = s
            .faults()
            .iter()
            .map(|f| (f.kind, f.cart, f.axis))
            .collect();
        use Axis::{Rotation as R, Translation as T};
        use FaultKind::*;
        let want = [
            (ClampedCartsDiffer, None, Some(T)),
            (ClampedCartsDiffer, None, Some(R)),
            (HardEnd, Some(CartId::B), Some(T)),
            (HardEnd, Some(CartId::B), Some(R)),
            (InstrumentUnheld, None, None),
            (HardEnd, Some(CartId::A), Some(T)),
        ];
        assert_eq!(got.len(), want.len(), "{got:?}");
        for w in want {
            assert_eq!(
                got.iter().filter(|g| **g == w).count(),
                1,
                "{w:?} in {got:?}"
            );
        }
        // Each episode ends when its own condition does: B's ends last to
        // the end, the clamped carts' difference with their deceleration
        // after 0.1 s.
        let f = s.faults();
        assert!(f[0].end_s < 0.15 && f[1].end_s < 0.15, "{f:?}");
        let b_trans = f
            .iter()
            .find(|e| e.kind == HardEnd && e.cart == Some(CartId::B) && e.axis == Some(T))
            .unwrap();
        let a_trans = f
            .iter()
            .find(|e| e.kind == HardEnd && e.cart == Some(CartId::A))
            .unwrap();
        assert!(b_trans.start_s < 0.7 && a_trans.start_s > 1.7, "{f:?}");
        assert!((b_trans.end_s - s.telemetry().time_s).abs() < 1e-9, "{f:?}");
    }

    /// A step of no time (zero, negative, not a number) changes nothing.
    #[test]
    fn a_step_of_no_time_changes_nothing() {
        let mut s = sim();
        let go = vel(10.0, 10.0, GripCommand::Clamp);
        s.step(&setpoint(go, go), 0.05);
        let before = s.telemetry();
        for d in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            s.step(&setpoint(go, vel(-10.0, 0.0, GripCommand::Release)), d);
            assert_eq!(s.telemetry(), before, "a step of {d} s");
        }
        assert!(s.faults().is_empty(), "{:?}", s.faults());
    }

    /// Two clamped carts carry the instrument at their mean velocity less
    /// their mean slip.
    #[test]
    fn two_clamped_carts_slip_by_their_mean() {
        let mut c = Config::default();
        c.sim.slip_fraction_a = 0.1;
        c.sim.slip_fraction_b = 0.3;
        let mut s = SimRobot::from_config(&c);
        let go = vel(5.0, 20.0, GripCommand::Clamp);
        s.step(&setpoint(go, go), 1.0);
        let a = s.telemetry().carts[CartId::A].axes;
        let inst = s.instrument();
        assert!(
            (inst.trans.position - 0.8 * a.trans.position).abs() < 1e-9,
            "{inst:?} {a:?}"
        );
        assert!(
            (inst.rot.position - 0.8 * a.rot.position).abs() < 1e-9,
            "{inst:?} {a:?}"
        );
        assert!((inst.trans.velocity - 0.8 * 5.0).abs() < 1e-9, "{inst:?}");
    }

    /// At either hard end a cart stops there (its velocity 0 while it is
    /// pushed on) and leaves it as soon as it is told to.
    #[test]
    fn a_cart_stops_at_either_end_and_leaves_it() {
        for dir in [1.0, -1.0] {
            let mut s = sim();
            let hold = vel(0.0, 0.0, GripCommand::Clamp);
            s.step(&setpoint(hold, vel(0.0, 0.0, GripCommand::Release)), 0.05);
            s.step(
                &setpoint(hold, vel(dir * 50.0, 0.0, GripCommand::Release)),
                1.0,
            );
            let b = s.telemetry().carts[CartId::B].axes.trans;
            assert_eq!(b.position, dir * 8.75, "pushed toward {dir}");
            assert_eq!(b.velocity, 0.0, "pushed toward {dir}");
            s.step(
                &setpoint(hold, vel(-dir * 5.0, 0.0, GripCommand::Release)),
                0.1,
            );
            let b = s.telemetry().carts[CartId::B].axes.trans;
            assert!(dir * b.position < 8.75 - 0.1, "left the end {dir}: {b:?}");
            assert!((b.velocity + dir * 5.0).abs() < 1e-9, "{b:?}");
        }
    }

    /// A fault's magnitude is the velocity difference; its episode starts
    /// at the start of the substep in which it was first seen.
    #[test]
    fn a_fault_is_timed_and_sized() {
        let mut s = sim();
        let sub = s.params.substep_s;
        let apart = setpoint(
            vel(5.0, 0.0, GripCommand::Clamp),
            vel(2.0, 0.0, GripCommand::Clamp),
        );
        let mut before = s.telemetry().time_s;
        while s.faults().is_empty() {
            before = s.telemetry().time_s;
            s.step(&apart, sub);
        }
        let f = s.faults()[0];
        assert!(
            (f.start_s - before).abs() < 1e-12,
            "{f:?} first seen after {before} s"
        );
        s.step(&apart, 0.2);
        let f = s.faults()[0];
        assert!((f.magnitude - 3.0).abs() < 1e-6, "{f:?}");
        assert!((f.end_s - s.telemetry().time_s).abs() < 1e-12, "{f:?}");
    }

    /// No gripper holding while one closes onto the instrument at another
    /// speed: two faults at once, each its own episode.
    #[test]
    fn an_unheld_instrument_and_a_clamp_mismatch_at_once_are_two_episodes() {
        let mut s = sim();
        let release = vel(0.0, 0.0, GripCommand::Release);
        s.step(&setpoint(release, release), 0.06);
        s.step(
            &setpoint(vel(5.0, 0.0, GripCommand::Release), release),
            0.05,
        );
        s.step(&setpoint(vel(5.0, 0.0, GripCommand::Clamp), release), 0.03);
        let got: Vec<_> = s
            .faults()
            .iter()
            .map(|f| (f.kind, f.cart, f.axis))
            .collect();
        assert!(
            got.contains(&(FaultKind::InstrumentUnheld, None, None)),
            "{got:?}"
        );
        assert!(
            got.contains(&(
                FaultKind::ClampMismatch,
                Some(CartId::A),
                Some(Axis::Translation)
            )),
            "{got:?}"
        );
    }

    /// Every fault key has its own episode slot, inside the table.
    #[test]
    fn every_fault_key_has_its_own_slot() {
        let mut seen = std::collections::HashMap::new();
        for kind in FaultKind::ALL {
            for cart in [None, Some(CartId::A), Some(CartId::B)] {
                for axis in [None, Some(Axis::Translation), Some(Axis::Rotation)] {
                    // Keys without a cart or axis share the slot of cart A
                    // or translation: no fault kind has both forms.
                    let key = (
                        kind,
                        cart.unwrap_or(CartId::A),
                        axis.unwrap_or(Axis::Translation),
                    );
                    let sl = slot(kind, cart, axis);
                    assert!(sl < 20, "{key:?} -> {sl}");
                    if let Some(other) = seen.insert(sl, key) {
                        assert_eq!(other, key, "slot {sl}");
                    }
                }
            }
        }
    }
}
