//! What crosses the network between consoles and a robot node: one JSON
//! object per Zenoh sample (`assets/PROTOCOL.md`, "Remote operation").

use crate::control::{ControlReport, OperatingState, OperatorCommand};

/// Frames of another version are refused (and counted).
pub const WIRE_VERSION: u32 = 1;

/// The keys, under `roboevi/@v1/<robot>/`: `@v1` is a verbatim chunk, so no
/// other application's wildcard matches them.
pub fn key(robot: &str, what: &str) -> String {
    format!("roboevi/@v1/{robot}/{what}")
}

/// A console's role: the bedside console may always take control, a remote
/// one only when nobody holds it, an observer never (its E-STOP counts).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Bedside,
    Remote,
    Observer,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Bedside => "bedside",
            Role::Remote => "remote",
            Role::Observer => "observer",
        }
    }
}

/// Console -> node, every 10 ms from every console (observers included):
/// the command in force and what the node needs to judge it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CommandFrame {
    pub version: u32,
    /// The console's id, unique per process.
    pub console: String,
    pub role: Role,
    /// The lease epoch the console was granted (0: none yet); a command of
    /// another epoch never moves the robot.
    pub epoch: u64,
    /// Increases by one per frame; a frame not newer than the last one
    /// taken from this console is dropped.
    pub seq: u64,
    /// Console clock at sending, s (only differences of it are used).
    pub sent_s: f64,
    /// The newest state frame the console had received (the operator loop).
    pub seen_state_seq: u64,
    /// The console gives control back (it is closing).
    #[serde(default)]
    pub release: bool,
    /// Times in the console's clock.
    pub command: OperatorCommand,
}

/// The lease holder.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Holder {
    pub console: String,
    pub role: Role,
}

/// The node's gate, published with every state.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GateStatus {
    pub holder: Option<Holder>,
    pub epoch: u64,
    pub state: OperatingState,
    /// Why the node holds (HOLD is latched), while it does.
    pub hold: Option<String>,
    /// Counts the HOLDs so far.
    pub holds: u64,
    /// 1, or less while the operator loop is slow.
    pub speed_scale: f64,
    /// Age of the holder's newest command at the node, ms.
    pub stream_age_ms: Option<f64>,
    /// Age of the state the holder had seen when it sent it, ms.
    pub loop_age_ms: Option<f64>,
    /// Per console, its newest frame taken in (by this period's step).
    pub echoes: Vec<Echo>,
    /// Consoles heard from (or present by liveliness).
    pub present: Vec<String>,
    /// Frames refused so far (malformed, other version, replayed).
    pub refused: u64,
}

/// A console's newest frame, as the node echoes it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Echo {
    pub console: String,
    pub seq: u64,
    /// The frame's `sent_s` plus the time it has spent at the node since it
    /// arrived: a round trip is the console's clock now minus this.
    pub sent_s: f64,
}

/// Node -> everyone, every control period.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StateFrame {
    pub version: u32,
    pub robot: String,
    pub seq: u64,
    /// Node clock at sending, s.
    pub sent_s: f64,
    /// Unix time at sending, s.
    pub wall_s: f64,
    pub gate: GateStatus,
    /// Times in the node's clock.
    pub report: ControlReport,
}

/// Something that happened at the node: published on `events` and, with
/// `--json`, printed as one line.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Event {
    /// `listening`, `connect`, `disconnect`, `lease`, `hold`, `estop`,
    /// `resume`, `fault`, `refused`.
    pub event: String,
    /// Unix time, s.
    pub wall_s: f64,
    /// Node time, s.
    pub t_s: f64,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub console: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub detail: Option<String>,
    /// `listening`: the endpoint the node listens on.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub endpoint: Option<String>,
}

/// Whether every number in a command is finite (a NaN or an infinity
/// never reaches the drive).
pub fn command_is_finite(c: &OperatorCommand) -> bool {
    let jogs = [c.jog.trans, c.jog.rot]
        .iter()
        .all(|j| j.velocity.is_finite() && j.until_s.is_finite() && j.since_s.is_finite());
    let wiggle = c.wiggle.is_none_or(|w| {
        w.amplitude_deg.is_finite() && w.frequency_hz.is_finite() && w.since_s.is_finite()
    });
    jogs && wiggle && c.issued_s.is_finite() && c.inserted.1.is_finite()
}
