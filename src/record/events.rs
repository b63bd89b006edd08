//! What a session's recording holds besides the control reports: the
//! console's log, the navigation trials' events and the tracking
//! experiment's steps. The console and the experiment write them; replay,
//! export and analysis read them back.

use crate::config::Method;
use crate::robot::Axis;
use serde::{Deserialize, Serialize};

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum Severity {
    Info,
    Warning,
    Fault,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LogEntry {
    pub time_s: f64,
    pub severity: Severity,
    pub text: String,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The operator marked the target reached.
    Success,
    /// The operator gave up.
    Failure,
    /// The time limit ran out.
    TimeLimit,
}

impl Outcome {
    pub fn succeeded(self) -> bool {
        self == Outcome::Success
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TrialKind {
    Started {
        number: u32,
        target: String,
        method: Method,
        time_limit_s: f64,
    },
    BranchInsertion {
        number: u32,
        count: u32,
    },
    Ended {
        number: u32,
        target: String,
        method: Method,
        outcome: Outcome,
        /// From start to the end mark (or the limit).
        duration_s: f64,
        branch_insertions: u32,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TrialEvent {
    pub time_s: f64,
    #[serde(flatten)]
    pub kind: TrialKind,
}

/// At rest before each step's motion, and after it to let the robot settle
/// (the settle time counts in the error, as in `roboevi sim`).
pub const REST_S: f64 = 0.5;

/// One velocity held on one axis over a distance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Step {
    pub index: u32,
    pub instrument: String,
    pub instrument_index: usize,
    #[serde(with = "axis_name")]
    #[schemars(schema_with = "axis_name::schema")]
    pub axis: Axis,
    /// Axis units per second, signed.
    pub velocity: f64,
    /// Axis units, > 0.
    pub distance: f64,
    pub repetition: u32,
}

impl Step {
    pub fn motion_s(&self) -> f64 {
        self.distance / self.velocity.abs()
    }

    pub fn duration_s(&self) -> f64 {
        2.0 * REST_S + self.motion_s() + REST_S
    }

    pub fn label(&self) -> String {
        format!(
            "{} {} {:+} {}/s",
            self.instrument,
            self.axis.name(),
            self.velocity,
            self.axis.unit()
        )
    }
}

mod axis_name {
    use crate::robot::Axis;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(a: &Axis, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(match a {
            Axis::Translation => "translation",
            Axis::Rotation => "rotation",
        })
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Axis, D::Error> {
        match String::deserialize(d)?.as_str() {
            "translation" => Ok(Axis::Translation),
            "rotation" => Ok(Axis::Rotation),
            other => Err(serde::de::Error::custom(format!("unknown axis {other:?}"))),
        }
    }

    pub fn schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({"type": "string", "enum": ["translation", "rotation"]})
    }
}

/// A step's start (its motion begins) and end (settled), on `/experiment`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StepEvent {
    Start { step: Step },
    End { index: u32 },
    Interrupted { index: u32 },
}
