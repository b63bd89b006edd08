//! The link to the robot: the read/write half of the control cycle. Each
//! control period the control loop reads telemetry, computes setpoints and
//! writes them. The robot behind the link is the in-process simulator or,
//! later, the firmware over serial.

pub mod check;
mod clock;
pub mod firmware;
mod in_process;
pub mod monitor;
pub mod pty;
mod received;
pub mod serial;
mod sim_link;

pub use crate::protocol;
pub use crate::protocol::setpoint_ttl_s;
pub use clock::{Clock, ask_realtime};
pub use sim_link::SimLink;

use crate::robot::{PerAxis, Setpoint, Telemetry};
use std::fmt;

/// Why the link cannot deliver telemetry.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub enum LinkError {
    /// No valid telemetry for too long.
    Stale { age_s: f64 },
    /// Telemetry arrives but reports setpoints applied too long after they
    /// were sent: what it shows is that old.
    Late { round_trip_s: f64 },
    /// The robot went away (port closed, device unplugged).
    Lost(String),
    /// The robot reports what cannot be true (a value that is not a number,
    /// an undefined code): nothing it says is used.
    Bad(String),
    /// The link works but the robot has stopped itself (its watchdog, a
    /// restart) and waits for the operator to re-arm.
    Halted {
        why: String,
        /// What the robot reports while halted, where it still does.
        telemetry: Option<Box<Telemetry>>,
    },
}

impl fmt::Display for LinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkError::Stale { age_s } => write!(f, "no telemetry for {:.0} ms", age_s * 1000.0),
            LinkError::Late { round_trip_s } => {
                write!(
                    f,
                    "telemetry late: round trip {:.0} ms",
                    round_trip_s * 1000.0
                )
            }
            LinkError::Lost(why) => write!(f, "link lost: {why}"),
            LinkError::Bad(why) => write!(f, "{why}"),
            LinkError::Halted { why, .. } => write!(f, "{why}"),
        }
    }
}

/// A robot the control loop can drive.
pub trait Link: Send {
    /// Short name for the status bar: "SIM", or the serial port.
    fn name(&self) -> String;
    /// The latest telemetry at console time `now_s`.
    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError>;
    /// The setpoint to hold until the next write.
    fn write(&mut self, setpoint: &Setpoint, now_s: f64) -> Result<(), LinkError>;
    /// The instrument's true depth (mm) and angle (deg), where the link can
    /// know it (the simulator); a real robot cannot.
    fn instrument_truth(&self) -> Option<PerAxis<f64>> {
        None
    }
    /// Delay from a setpoint written to it acting on the robot, for the
    /// drive's schedule: 0 in process.
    fn latency_s(&self) -> f64 {
        0.0
    }
    /// How long the robot applies a setpoint by itself before it brakes
    /// every axis (the drive keeps every axis able to stop clear of its hard
    /// ends within that time): see `setpoint_ttl_s`. A robot that does not
    /// say is taken to run on for its whole watchdog time.
    fn setpoint_ttl_s(&self) -> f64 {
        firmware::WATCHDOG_S
    }
    /// The operator re-arms after a fault (the firmware's "exit safe start").
    fn arm(&mut self) {}
    /// Asks the robot to reference a cart (a robot whose positions are
    /// always known does nothing).
    fn reference(&mut self, _cart: crate::robot::CartId) {}
    /// An exchange has opened both grippers on purpose (or closed them again).
    fn set_exchange(&mut self, _instrument_free: bool) {}
    /// Setpoints from now on go out enabled or not (enable = 0: the robot
    /// brings every axis to rest by itself, keeps the grippers as they are,
    /// and applies nothing more until it is armed). Enabling again after a
    /// disabled stretch arms it: only an operator action ends such a stop.
    fn set_enabled(&mut self, _enabled: bool) {}
    /// Fault events the robot detected since the last call, as text.
    fn take_faults(&mut self) -> Vec<String> {
        Vec::new()
    }
    /// The simulated robot behind the link, where there is one: its fault
    /// record and grippers, for runs on the simulator that judge them.
    fn simulator(&self) -> Option<&crate::sim::SimRobot> {
        None
    }
    /// A copy of the robot in its present state, where the link can make
    /// one (the simulator), for tests that branch a run.
    fn try_clone(&self) -> Option<Box<dyn Link>> {
        None
    }
    /// How the link is doing, where there is a wire to watch.
    fn health(&self, _now_s: f64) -> Option<LinkHealth> {
        None
    }
}

/// The health of a serial link, for the screen.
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
pub struct LinkHealth {
    /// From a setpoint written to the telemetry that reports it applied.
    pub rtt_ms: Option<f64>,
    /// Worst round trip over the last second.
    pub rtt_max_ms: Option<f64>,
    /// Telemetry frames received over the last second.
    pub telemetry_hz: f64,
    /// Telemetry frames that never arrived (gaps in the firmware's clock).
    pub lost_frames: u64,
    /// Frames that failed their check: here, and as the firmware counts them.
    pub bad_frames_in: u64,
    pub bad_frames_out: u64,
    /// Telemetry that arrived after newer telemetry, dropped.
    pub out_of_order: u64,
    /// Age of the last valid telemetry.
    pub age_ms: f64,
    /// The delay the drive plans with, where the measured round trips made
    /// it longer than the link's stated minimum (the drive then slows the
    /// instrument as that delay needs). Recordings from before it read as
    /// none.
    #[serde(default)]
    pub slow_link_planned_ms: Option<f64>,
}
