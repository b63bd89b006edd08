//! The alternating grip drive: operator intent and telemetry in, setpoints
//! out. Pure: no I/O and no clock; the time of each step is passed in.
//!
//! A `Drive` runs a strategy (which cart leads, when to hand over, where the
//! follower returns) and then a guard that every strategy's output passes
//! through: the safety rules hold whatever a strategy asks for.

mod adaptive;
pub mod exchange;
pub mod guard;
mod paper;
mod predict;
mod reference;

pub use exchange::{ExchangePhase, ExchangeRequest};
pub use guard::GuardReport;
pub use reference::{ReferencePhase, START_TIMEOUT_S as REFERENCE_START_TIMEOUT_S};

use crate::config::{AxisParams, Config, StrategyName};
use crate::robot::{
    Axis, AxisCommand, CartId, CartSetpoint, CartTelemetry, GripCommand, GripState, PerAxis,
    PerCart, Reference, Setpoint, Telemetry,
};
use serde::{Deserialize, Serialize};

/// What the operator wants the instrument to do.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Intent {
    /// Instrument velocity: mm/s insertion (+) or retraction (-), deg/s.
    pub velocity: PerAxis<f64>,
    /// Decelerate every axis to rest and keep every gripper as it is.
    pub halt: bool,
    /// An instrument exchange: open (go to the loading pose and release) or
    /// close (clamp and finish).
    pub exchange: ExchangeRequest,
    /// The operator confirmed referencing the carts that are not
    /// referenced (and, with both grippers open, that no instrument is
    /// loaded). Without it no cart that is not referenced moves, nor any
    /// other.
    #[serde(default)]
    pub reference: bool,
}

impl Intent {
    pub const HALT: Intent = Intent {
        velocity: PerAxis::new(0.0, 0.0),
        halt: true,
        exchange: ExchangeRequest::None,
        reference: false,
    };

    pub fn velocity(trans_mm_s: f64, rot_deg_s: f64) -> Self {
        Intent {
            velocity: PerAxis::new(trans_mm_s, rot_deg_s),
            halt: false,
            exchange: ExchangeRequest::None,
            reference: false,
        }
    }

    pub fn exchange(request: ExchangeRequest) -> Self {
        Intent {
            exchange: request,
            ..Intent::velocity(0.0, 0.0)
        }
    }
}

/// What the drive is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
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
    /// Delay from a setpoint leaving the console to it acting on the robot:
    /// 0 on the simulator; a real link measures it.
    pub latency_s: f64,
    /// How long the robot keeps applying a setpoint by itself (its watchdog)
    /// when no newer one comes: a console that stalls leaves every axis at
    /// its last velocity that long before the robot brakes.
    pub setpoint_ttl_s: f64,
}

impl DriveParams {
    pub fn from_config(c: &Config) -> Self {
        DriveParams {
            axes: c.axes(),
            control_period_s: c.control_period_s(),
            clamp_time_s: c.gripper_clamp_time_s(),
            release_time_s: c.gripper_release_time_s(),
            latency_s: 0.0,
            setpoint_ttl_s: crate::protocol::setpoint_ttl_s(c.control_period_s()),
        }
    }

    /// The time an axis may run on at its commanded velocity before the
    /// robot brakes by itself: the setpoint's lifetime plus the link's
    /// delay, never less than one control period. Every velocity near a
    /// hard end is kept low enough to brake clear of it after that long, so
    /// no stall of the console (up to the watchdog and beyond) reaches one.
    pub fn horizon_s(&self) -> f64 {
        (self.setpoint_ttl_s + self.latency_s).max(self.control_period_s)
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
    /// A copy in the same state (for tests that branch a run).
    fn box_clone(&self) -> Box<dyn Strategy>;
}

/// Velocity to command for the last control period of a motion at `v`, so
/// that an axis limited to acceleration `a` covers `fraction` of a period's
/// travel more than it would stopping now, with the start-up lag given back.
///
/// Moving at V and commanded c < V for one period T, then 0, the axis covers
/// V^2/2a + cT - c(V - c)/a for c > V - aT (and V^2/2a for smaller c: the
/// rest is lost in braking). Asking for V^2/2a + f V T gives
/// c = ((V - aT) + sqrt((V - aT)^2 + 4 f V T a)) / 2, which lies in
/// [max(0, V - aT), V]. A plain f V would lose the fraction whenever braking
/// takes longer than a period.
pub fn last_period_velocity(v: f64, fraction: f64, a: f64, period_s: f64) -> f64 {
    let speed = v.abs();
    let f = fraction.clamp(0.0, 1.0);
    let b = speed - a * period_s;
    let c = 0.5 * (b + (b * b + 4.0 * f * speed * period_s * a).sqrt());
    v.signum() * c.clamp(0.0, speed)
}

/// Where the usable stroke ends (distance from home) at `speed` on `axis`
/// for the given strategy, with the follower ready at home; None where the
/// strategy has no fixed end.
pub fn usable_end_at(name: StrategyName, d: &DriveParams, axis: Axis, speed: f64) -> Option<f64> {
    match name {
        StrategyName::Paper => {
            let p = &d.axes[axis];
            Some(paper::usable_end(p, d, speed, p.time_to_change_s(speed)))
        }
        StrategyName::Adaptive => Some(adaptive::release_point(&d.axes[axis], d, speed)),
    }
}

impl Clone for Box<dyn Strategy> {
    fn clone(&self) -> Self {
        self.box_clone()
    }
}

pub fn strategy(name: StrategyName) -> Box<dyn Strategy> {
    match name {
        StrategyName::Paper => Box::new(paper::Paper::new()),
        StrategyName::Adaptive => Box::new(adaptive::Adaptive::new()),
    }
}

/// The drive's output for one control period.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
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
    /// The exchange in progress, if any.
    pub exchange: Option<ExchangePhase>,
    /// How much slower than commanded the leader was told to move, per axis
    /// (axis units per second, >= 0): the stroke ran short. Zero while the
    /// strategy keeps up.
    pub shortfall: PerAxis<f64>,
    pub guard: GuardReport,
    /// The referencing in progress, if any.
    #[serde(default)]
    pub reference: Option<ReferencePhase>,
    /// Ask the firmware to reference this cart now.
    #[serde(default)]
    pub reference_request: Option<CartId>,
    /// Some cart is not referenced: nothing moves.
    #[serde(default)]
    pub unreferenced: bool,
}

impl DriveOutput {
    /// The instrument was told to move slower than the operator asked.
    pub fn fell_short(&self) -> bool {
        Axis::ALL.iter().any(|&a| self.shortfall[a] > 1e-9)
    }
}

/// A strategy behind the safety guard.
#[derive(Clone)]
pub struct Drive {
    params: DriveParams,
    strategy: Box<dyn Strategy>,
    last: Setpoint,
    handovers: u64,
    exchange: Option<exchange::Exchange>,
    referencing: Option<reference::Referencing>,
    /// Translation (mm) and rotation (deg) of the loading pose.
    loading_pose: PerAxis<f64>,
    /// The setpoints on their way to the robot, to decide on the state in
    /// which the next one acts.
    predictor: predict::Predictor,
    /// Robot time of each gripper's last command change (none yet: the
    /// first step takes the grippers' commands from the robot as it is).
    grip_changed_s: Option<PerCart<f64>>,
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
            exchange: None,
            referencing: None,
            loading_pose: PerAxis::new(0.0, config.rotation.loading_angle_deg),
            predictor: predict::Predictor::default(),
            grip_changed_s: None,
        }
    }

    pub fn params(&self) -> &DriveParams {
        &self.params
    }

    /// What to tell the robot when there is no telemetry to decide on:
    /// every axis to rest, every gripper as last commanded. What was on
    /// its way is no longer known to have arrived, so the next prediction
    /// starts afresh from the measurement.
    pub fn hold_setpoint(&mut self) -> Setpoint {
        self.predictor.clear();
        let mut sp = self.last;
        for c in CartId::ALL {
            sp.carts[c].axes = PerAxis::new(AxisCommand::Velocity(0.0), AxisCommand::Velocity(0.0));
        }
        sp
    }

    /// The link's delay from setpoint to robot, for the handover schedule.
    pub fn set_latency(&mut self, latency_s: f64) {
        self.params.latency_s = latency_s.max(0.0);
    }

    /// How long the link's robot keeps a setpoint without a newer one.
    pub fn set_setpoint_ttl(&mut self, ttl_s: f64) {
        self.params.setpoint_ttl_s = ttl_s.max(0.0);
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

    /// The exchange in progress, if any.
    pub fn exchange_phase(&self) -> Option<ExchangePhase> {
        self.exchange.map(|e| e.phase)
    }

    /// The operator has confirmed that no gripper holds the instrument: an
    /// exchange has it free, or referencing runs with no instrument loaded.
    /// The robot is told so (the exchange bit), and only then lets both
    /// grippers be open.
    pub fn instrument_free(&self) -> bool {
        self.exchange.is_some_and(|e| e.phase.instrument_free())
            || self.referencing.is_some_and(|r| r.instrument_free())
    }

    /// One control step at robot time `now_s` (the time of `telemetry`).
    pub fn step(&mut self, intent: &Intent, measured: &Telemetry) -> DriveOutput {
        // Every decision below is taken on the robot as it will be when
        // this setpoint acts (the measurement itself without a link delay).
        let predicted = self.predictor.predict(measured, &self.params);
        let telemetry = &predicted;
        if intent.exchange == ExchangeRequest::Open && self.exchange.is_none() && !intent.halt {
            self.exchange = Some(exchange::Exchange::new(
                self.strategy.leader(),
                self.loading_pose,
            ));
        }
        let exchanging = self.exchange.is_some();
        // Referencing: asked for by the operator while a cart is not
        // referenced; a halt or the operator's withdrawal ends it.
        let unreferenced = CartId::ALL
            .iter()
            .any(|&c| measured.carts[c].reference != Reference::Referenced);
        if intent.halt || !intent.reference {
            self.referencing = None;
        } else if self.referencing.is_none() && unreferenced && !exchanging {
            self.referencing = Some(reference::Referencing::new(measured));
        }
        let mut reference_request = None;
        let (mut step, commanded) = if intent.halt {
            (self.halt_step(), PerAxis::new(0.0, 0.0))
        } else if let Some(r) = &mut self.referencing {
            let (setpoint, ask) = r.step(measured, &self.last);
            reference_request = ask;
            let step = StrategyStep {
                setpoint,
                leader: self.strategy.leader(),
                phase: Phase::Halted,
                swapped: false,
                usable_end: PerAxis::new(None, None),
            };
            (step, PerAxis::new(0.0, 0.0))
        } else if unreferenced {
            // No motion before referencing: every axis holds, grips kept.
            (self.halt_step(), PerAxis::new(0.0, 0.0))
        } else if let Some(ex) = &mut self.exchange {
            let setpoint = ex.step(intent.exchange, telemetry, &self.params);
            let step = StrategyStep {
                setpoint,
                leader: ex.leader,
                phase: Phase::Normal,
                swapped: false,
                usable_end: PerAxis::new(None, None),
            };
            (step, PerAxis::new(0.0, 0.0))
        } else {
            let v = self.params.clamp_velocity(intent.velocity);
            (self.strategy.step(v, telemetry, &self.params), v)
        };
        self.clamp_only_when_matched_as_measured(&mut step.setpoint, measured);
        self.dwell(&mut step.setpoint, measured);
        let free = self.exchange.is_some_and(|e| e.phase.instrument_free());
        let (setpoint, guard) = guard::apply(step.setpoint, telemetry, &self.params, free);
        if let Some(changed) = &mut self.grip_changed_s {
            for c in CartId::ALL {
                if setpoint.carts[c].grip != self.last.carts[c].grip {
                    changed[c] = measured.time_s;
                }
            }
        }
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
        let reference_now = self.referencing.map(|r| r.phase);
        if reference_now == Some(ReferencePhase::Done) {
            // Both referenced: driving starts afresh from the grippers as
            // they are.
            self.referencing = None;
            self.strategy = strategy(self.strategy.name());
        }
        let phase_now = self.exchange.map(|e| e.phase);
        // Done stays reported until the console has seen it (its request
        // falls back to none); driving then resumes afresh with both carts
        // clamped at the pose.
        if phase_now == Some(ExchangePhase::Done) && intent.exchange == ExchangeRequest::None {
            self.exchange = None;
            self.strategy = strategy(self.strategy.name());
        }
        self.last = setpoint;
        self.predictor.record(measured.time_s, setpoint);
        DriveOutput {
            setpoint,
            leader: step.leader,
            phase: step.phase,
            commanded,
            handover: step.swapped,
            usable_end: step.usable_end,
            exchange: if exchanging { phase_now } else { None },
            shortfall,
            guard,
            reference: reference_now,
            reference_request,
            unreferenced,
        }
    }

    /// A gripper's command changes at most once per clamp or release time,
    /// so that no valve chatters: a change the strategy wants sooner waits
    /// where waiting is safe (the guard, after this, may still force one). At the
    /// first step the commands start from the grippers as the robot reports
    /// them (clamping or clamped: clamp), not from an assumption, and a
    /// gripper reported on its way counts as changed when first seen so.
    fn dwell(&mut self, setpoint: &mut Setpoint, measured: &Telemetry) {
        let changed = match self.grip_changed_s {
            Some(changed) => changed,
            None => {
                let mut since = PerCart([f64::NEG_INFINITY; 2]);
                for c in CartId::ALL {
                    let m = &measured.carts[c];
                    self.last.carts[c].grip = match m.grip {
                        GripState::Clamped | GripState::Clamping => GripCommand::Clamp,
                        GripState::Released | GripState::Releasing => GripCommand::Release,
                    };
                    // A gripper on its way was switched moments ago (by a
                    // session before this one): that change counts as the
                    // last, from when it was first seen so.
                    if matches!(m.grip, GripState::Clamping | GripState::Releasing) {
                        since[c] = m.grip_since_s.min(measured.time_s);
                    }
                }
                self.grip_changed_s = Some(since);
                since
            }
        };
        let dwell_s = self.params.clamp_time_s.min(self.params.release_time_s);
        for c in CartId::ALL {
            let last = self.last.carts[c].grip;
            let wanted = setpoint.carts[c].grip;
            if wanted == last || measured.time_s - changed[c] >= dwell_s - 1e-9 {
                continue;
            }
            // Only where waiting is safe: a clamp put off (the guard still
            // forces one where a gripper must hold), or a release put off
            // of a gripper fully clamped, which the guard keeps moving with
            // the other. A clamp called off before it took hold never
            // waits: closing on carts that no longer move alike would be a
            // fault.
            let safe = match wanted {
                GripCommand::Clamp => true,
                GripCommand::Release => measured.carts[c].grip == GripState::Clamped,
            };
            if safe {
                setpoint.carts[c].grip = last;
            }
        }
    }

    /// A clamp onto an instrument the other cart holds is first sent only
    /// once the follower moves with that cart as measured, not only as
    /// predicted, and every setpoint that may still act before the clamp
    /// told the two carts the same velocities. The link's real delay may
    /// be anything up to the one it states (the firmware simulator's is
    /// about a third of the serial link's 10 ms), so the clamp may act at
    /// any instant of that delay, on whatever the setpoints on their way
    /// have made of the follower by then (a follower still settling on its
    /// home position moves back and forth at several deg/s). Two axes told
    /// alike from velocities alike stay alike (each follows its command at
    /// the same acceleration limit, which never widens a difference), and
    /// from the clamp on the guard tells both the same. Behind a delay this
    /// costs a handover up to that delay; without one, measured is
    /// predicted, nothing is on its way, and nothing changes.
    fn clamp_only_when_matched_as_measured(&self, setpoint: &mut Setpoint, measured: &Telemetry) {
        let tolerance = self.params.axes.map(|_, p| p.match_tolerance);
        for id in CartId::ALL {
            let first_clamp = setpoint.carts[id].grip == GripCommand::Clamp
                && self.last.carts[id].grip == GripCommand::Release;
            let onto_held = measured.carts[id.other()].grip == GripState::Clamped;
            if first_clamp
                && (guard::clamp_at_a_mismatch(measured, id, &self.params)
                    || (onto_held && !self.predictor.told_alike(id, tolerance)))
            {
                setpoint.carts[id].grip = GripCommand::Release;
            }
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

/// Both axes at the given velocities, gripper as given.
pub(crate) fn velocities(v: PerAxis<f64>, grip: GripCommand) -> CartSetpoint {
    CartSetpoint {
        axes: v.map(|_, v| AxisCommand::Velocity(v)),
        grip,
    }
}

/// The velocity the leader is told: the command, cut only where the leader
/// (or a follower whose gripper still touches the instrument, which moves
/// with it) would otherwise run out of stroke before it could stop. The
/// follower matches this, the instrument's velocity, not the raw command.
pub(crate) fn instrument_velocity(
    v: PerAxis<f64>,
    tel: &PerCart<CartTelemetry>,
    leader: CartId,
    d: &DriveParams,
) -> PerAxis<f64> {
    let f = leader.other();
    v.map(|a, va| {
        let cut =
            |c: CartId| guard::envelope(va, tel[c].axes[a].position, &d.axes[a], d.horizon_s());
        let lead = cut(leader);
        if tel[f].grip.is_engaged() {
            let follow = cut(f);
            if follow.abs() < lead.abs() {
                follow
            } else {
                lead
            }
        } else {
            lead
        }
    })
}

/// Whether `follower` moves with the leader and at `lead_v` on every axis:
/// the condition for its gripper to clamp.
pub(crate) fn moves_with_leader(
    tel: &PerCart<CartTelemetry>,
    leader: CartId,
    lead_v: PerAxis<f64>,
    d: &DriveParams,
) -> bool {
    // Moving with the leader now, and able to reach the leader's next
    // command within the step as the leader does: both then move alike. (A
    // command that changes every step, a wiggle, is followed this way.) A
    // follower whose gripper is already closing gets the leader's command
    // as the leader does, from the same velocity, so the two stay alike:
    // it keeps closing while they match, and a late period that leaves the
    // leader more than one period's change to make does not reopen it (a
    // clamp command undone one step after it was given, which the guard
    // then has to stop from releasing the other gripper).
    let closing = tel[leader.other()].grip.is_engaged();
    moves_alike(tel, leader, d)
        && (closing
            || Axis::ALL.iter().all(|&a| {
                let vl = tel[leader].axes[a].velocity;
                (lead_v[a] - vl).abs() <= d.axes[a].acceleration * d.control_period_s
            }))
}

/// Whether `follower` moves with the leader now on every axis, also while
/// the leader is still ramping to its command: a follower told to clamp is
/// told the leader's command from then on, as the leader is, so from the
/// same velocity the two move alike (a second axis added during a handover
/// need not wait for the leader's ramp). Over a link the clamp also waits
/// until every setpoint still acting told the two alike
/// (`Drive::clamp_only_when_matched_as_measured`). `paper` keeps
/// `moves_with_leader`: Algorithm 1 matches the commanded velocity.
pub(crate) fn moves_alike(tel: &PerCart<CartTelemetry>, leader: CartId, d: &DriveParams) -> bool {
    let f = leader.other();
    Axis::ALL.iter().all(|&a| {
        (tel[f].axes[a].velocity - tel[leader].axes[a].velocity).abs() <= d.axes[a].match_tolerance
    })
}

/// The follower's setpoint outside a handover while its gripper is not
/// open: it coasts with the instrument and opens, except that a clamp under
/// way (a handover called off by a new command) is finished while the carts
/// move alike, and that it keeps holding while the leader does not hold
/// (yet). So no grip command is undone a step after it was given, and the
/// guard never has to keep the last holding gripper closed.
pub(crate) fn follower_standing_down(
    tel: &PerCart<CartTelemetry>,
    leader: CartId,
    lead_v: PerAxis<f64>,
    d: &DriveParams,
) -> CartSetpoint {
    let f = leader.other();
    let hold = (tel[f].grip == GripState::Clamping && moves_with_leader(tel, leader, lead_v, d))
        || tel[leader].grip != GripState::Clamped;
    velocities(
        lead_v,
        if hold {
            GripCommand::Clamp
        } else {
            GripCommand::Release
        },
    )
}

/// Velocity part of an axis command, if it is one.
pub(crate) fn commanded_velocity(c: AxisCommand) -> Option<f64> {
    match c {
        AxisCommand::Velocity(v) => Some(v),
        AxisCommand::Position(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{AxisTelemetry, GripState};
    use crate::sim::integrate;

    /// A strategy that breaks every rule the guard enforces: it releases
    /// the gripper of whichever cart is clamped, clamps a released one at
    /// once, and drives the two carts apart, toward their hard ends.
    #[derive(Clone)]
    struct Reckless {
        step: u64,
    }

    impl Strategy for Reckless {
        fn name(&self) -> StrategyName {
            StrategyName::Adaptive
        }
        fn step(&mut self, v: PerAxis<f64>, tel: &Telemetry, _d: &DriveParams) -> StrategyStep {
            self.step += 1;
            let grip = |c: CartId| match tel.carts[c].grip {
                GripState::Clamped | GripState::Clamping => GripCommand::Release,
                _ => GripCommand::Clamp,
            };
            let speed = |c: CartId| {
                if c == CartId::A {
                    3.0 * v.trans
                } else {
                    -v.trans
                }
            };
            let cart = |c: CartId| velocities(PerAxis::new(speed(c), v.rot), grip(c));
            StrategyStep {
                setpoint: Setpoint {
                    carts: PerCart([cart(CartId::A), cart(CartId::B)]),
                },
                leader: CartId::A,
                phase: Phase::Normal,
                swapped: false,
                usable_end: PerAxis::new(None, None),
            }
        }
        fn leader(&self) -> CartId {
            CartId::A
        }
        fn box_clone(&self) -> Box<dyn Strategy> {
            Box::new(self.clone())
        }
    }

    /// The guard keeps a strategy that breaks every rule safe, on the
    /// simulated robot, step after step: no fault, a gripper always
    /// clamped, and it says what it corrected. (The grip dwell before it
    /// keeps the strategy's grips from flipping every step, so both carts
    /// touch the instrument at different commanded velocities, and get
    /// unified, on about 150 of the 2000 steps rather than most.)
    #[test]
    fn the_guard_keeps_a_reckless_strategy_safe() {
        let config = Config::default();
        let mut drive = Drive::new(&config);
        drive.strategy = Box::new(Reckless { step: 0 });
        let mut robot = crate::sim::SimRobot::from_config(&config);
        let period = config.control_period_s();
        let (mut vetoed, mut unified, mut enveloped) = (0, 0, 0);
        for k in 0..2000 {
            let v = if (k / 300) % 2 == 0 { 19.0 } else { -19.0 };
            let o = drive.step(&Intent::velocity(v, 30.0), &robot.telemetry());
            let v_now = o.guard.grip_vetoed.0.iter().any(|&x| x);
            let e_now = o.guard.envelope.0.iter().any(|&x| x);
            // What the guard did is what it reports (the property tests
            // rely on `any` to see a correction).
            assert_eq!(o.guard.any(), v_now || o.guard.unified || e_now, "step {k}");
            vetoed += usize::from(v_now);
            unified += usize::from(o.guard.unified);
            enveloped += usize::from(e_now);
            robot.step(&o.setpoint, period);
            assert!(robot.faults().is_empty(), "step {k}: {}", robot.faults()[0]);
            assert!(robot.min_clamped() >= 1, "step {k}");
        }
        assert!(
            vetoed > 1000 && unified > 100 && enveloped > 0,
            "{vetoed} {unified} {enveloped}"
        );
    }

    /// An axis at V, commanded `last_period_velocity` for one period and then
    /// 0, ends exactly f V T beyond where it would have ended stopping now.
    #[test]
    fn the_last_period_delivers_its_fraction_exactly() {
        let (a, period) = (1000.0, 0.005);
        for v in [2.0, 5.0, 10.0, 19.0, -19.0, 52.0] {
            for f in [0.05, 0.3, 0.5, 0.77, 0.99] {
                let run = |first: f64| {
                    let mut s = AxisTelemetry {
                        position: 0.0,
                        velocity: v,
                    };
                    integrate(&mut s, first, a, period);
                    integrate(&mut s, 0.0, a, 10.0);
                    s.position
                };
                let stop_now = run(0.0);
                let with = run(last_period_velocity(v, f, a, period));
                let want = f * v * period;
                assert!(
                    (with - stop_now - want).abs() < 1e-9,
                    "v {v} f {f}: {} vs {want}",
                    with - stop_now
                );
            }
        }
    }

    /// The clamp gate waits while any setpoint still on its way told the
    /// two carts apart by more than the match tolerance, even where they
    /// measure alike (a follower ramping through the leader's velocity):
    /// here by twice the tolerance. With the setpoints in flight alike, it
    /// clamps.
    #[test]
    fn a_clamp_waits_while_a_setpoint_in_flight_told_the_carts_apart() {
        let config = Config::default();
        let mut drive = Drive::new(&config);
        drive.set_latency(0.010);
        let tol = drive.params.axes.trans.match_tolerance;
        let cart = |v: f64, grip| CartTelemetry {
            axes: PerAxis::new(
                AxisTelemetry {
                    position: 0.0,
                    velocity: v,
                },
                AxisTelemetry {
                    position: 0.0,
                    velocity: 0.0,
                },
            ),
            grip,
            grip_since_s: 0.0,
            reference: crate::robot::Reference::default(),
        };
        let measured = Telemetry {
            time_s: 1.0,
            carts: PerCart([
                cart(10.0, GripState::Clamped),
                cart(10.0, GripState::Released),
            ]),
        };
        let told = |b: f64, b_grip| Setpoint {
            carts: PerCart([
                velocities(PerAxis::new(10.0, 0.0), GripCommand::Clamp),
                velocities(PerAxis::new(b, 0.0), b_grip),
            ]),
        };
        for (in_flight_b, clamps) in [(10.0 + 2.0 * tol, false), (10.0, true)] {
            drive.predictor.clear();
            drive
                .predictor
                .record(0.995, told(in_flight_b, GripCommand::Release));
            drive.last = told(10.0, GripCommand::Release);
            let mut sp = told(10.0, GripCommand::Clamp);
            drive.clamp_only_when_matched_as_measured(&mut sp, &measured);
            assert_eq!(
                sp.carts[CartId::B].grip == GripCommand::Clamp,
                clamps,
                "cart B told {in_flight_b} mm/s in flight beside A's 10"
            );
        }
    }
}
