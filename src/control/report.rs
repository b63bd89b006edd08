//! What one control step did, for the console, the recording and the
//! experiments.

use crate::config::StrategyName;
use crate::drive::{DriveOutput, ExchangePhase};
use crate::link::{LinkError, LinkHealth};
use crate::robot::{PerAxis, Telemetry};

/// What one control step did, for the console model.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct ControlReport {
    pub time_s: f64,
    pub telemetry: Option<Telemetry>,
    pub drive: Option<DriveOutput>,
    pub link_error: Option<LinkError>,
    /// The operator command had expired (stale input).
    pub stale_command: bool,
    /// The loaded instrument's depth (mm) and angle (deg), integrated from
    /// the clamped carts' motion, from its zero.
    pub instrument: PerAxis<f64>,
    /// The instrument's true depth and angle where the link knows them (the
    /// simulator), for checks; never shown as the measurement.
    pub truth: Option<PerAxis<f64>>,
    /// The loaded instrument (profile index).
    pub instrument_index: usize,
    /// The exchange in progress.
    pub exchange: Option<ExchangePhase>,
    /// The integral of the commanded velocity up to `time_s` (the period
    /// this report's setpoint commands is not in it yet), to compare with
    /// `instrument` and `truth` at the same time.
    pub ideal: PerAxis<f64>,
    /// Instrument velocity: of the clamped cart(s).
    pub instrument_velocity: PerAxis<f64>,
    pub handovers: u64,
    pub strategy: StrategyName,
    /// Fault events the robot reported on this step.
    pub faults: Vec<String>,
    /// Control steps per second over the last second.
    pub rate_hz: f64,
    /// Longest period between two steps over the last five seconds.
    pub worst_period_s: f64,
    /// Every axis of both carts at rest.
    pub at_rest: bool,
    /// Round trip, rates and errors of a serial link.
    pub link_health: Option<LinkHealth>,
    /// What the control thread was granted to keep time (none: the loop is
    /// stepped by something else, a test or a replay).
    #[serde(default)]
    pub timing: Option<Timing>,
    /// The robot node's view when the control loop runs elsewhere (a
    /// console connected to `roboevi serve`): who holds control, the node's
    /// own HOLD, the round trip.
    #[serde(default)]
    pub remote: Option<RemoteView>,
}

/// A robot node's operating state, as CRTK names it: HOLD is `Paused`
/// (power on, no motion, an explicit resume needed), an E-STOP `Fault`.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum OperatingState {
    Enabled,
    #[default]
    Paused,
    Fault,
}

/// What a console connected to a robot node shows of it.
#[derive(
    Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub struct RemoteView {
    /// The node's robot name and the endpoint the console reached it on.
    pub robot: String,
    pub endpoint: String,
    /// This console's id and whether it holds the control lease.
    pub console: String,
    pub holds_control: bool,
    /// Observing: read-only (its E-STOP still stops the robot).
    pub observer: bool,
    /// The lease holder (console id and role), if any.
    pub holder: Option<String>,
    pub state: OperatingState,
    /// Why the node holds, while it does.
    pub hold: Option<String>,
    /// Counts the node's HOLDs: a new one holds this console too.
    pub holds: u64,
    /// Command round trip (console -> node -> console), ms.
    pub rtt_ms: Option<f64>,
    /// Age of the state the operator saw when the node last heard from the
    /// holder (the operator loop), ms.
    pub loop_age_ms: Option<f64>,
    /// The node's speed scale (1, or 0.5 on a slow operator loop).
    pub speed_scale: f64,
    /// Consoles present (liveliness), ids.
    pub present: Vec<String>,
}

/// What the control thread was granted to keep its period on a loaded
/// machine.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub struct Timing {
    /// Real-time scheduling (SCHED_FIFO): the loop runs ahead of every
    /// normal process.
    pub realtime: bool,
    /// The console's memory is locked in RAM: no page fault waits for the
    /// disk.
    pub memory_locked: bool,
}

impl ControlReport {
    /// This report stands for an older one that nobody will see (the
    /// console fell behind): what that one said and must not be lost, its
    /// faults and a handover, is carried on.
    pub fn absorb(&mut self, older: ControlReport) {
        let mut faults = older.faults;
        faults.append(&mut self.faults);
        self.faults = faults;
        if let (Some(d), Some(o)) = (&mut self.drive, &older.drive) {
            d.handover |= o.handover;
        }
    }
}
