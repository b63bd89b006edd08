//! The configuration: the robot's parameters and how the console drives it.
//!
//! The default file, `assets/roboevi.toml`, is built into the binary. A file
//! given with `--config` is read in its place: the keys it sets replace the
//! built-in values, the keys it leaves out keep them, and a key the built-in
//! file does not have is an error. Every value is checked; each problem is
//! one line naming the key, the value and the allowed range.

use crate::input::keys::{Action, KeyMap};
use crate::input::pad::{PadButton, PadMapping};
pub mod limits;
mod validate;

pub use crate::robot::AxisParams;
use crate::robot::PerAxis;
use limits::Homing;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// The built-in configuration file.
pub const DEFAULT_TOML: &str = include_str!("../../assets/roboevi.toml");

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub control_period_ms: f64,
    pub drive: DriveConfig,
    pub translation: TranslationConfig,
    pub rotation: RotationConfig,
    pub gripper: GrippersConfig,
    pub sim: SimConfig,
    pub console: ConsoleConfig,
    pub keys: KeysConfig,
    pub gamepad: GamepadConfig,
    pub instruments: Vec<InstrumentProfile>,
    pub assists: AssistsConfig,
    pub trials: TrialsConfig,
}

/// How the instrument is moved in a trial (the paper compares both).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Robotic,
    Manual,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Method::Robotic => "robotic",
            Method::Manual => "manual",
        }
    }

    pub fn other(self) -> Method {
        match self {
            Method::Robotic => Method::Manual,
            Method::Manual => Method::Robotic,
        }
    }
}

/// Navigation trials (see `console::trial`).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TrialsConfig {
    pub targets: Vec<String>,
    pub time_limit_s: f64,
    pub method: Method,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum InstrumentKind {
    Guidewire,
    Catheter,
}

/// An instrument the robot can be loaded with.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct InstrumentProfile {
    pub name: String,
    pub kind: InstrumentKind,
    pub diameter_mm: f64,
    pub velocity_limit_mm_s: f64,
    pub velocity_limit_deg_s: f64,
    pub step_mm: f64,
    pub step_deg: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub length_mm: Option<f64>,
    #[serde(default = "default_reserve_mm")]
    pub reserve_mm: f64,
}

fn default_reserve_mm() -> f64 {
    50.0
}

impl InstrumentProfile {
    /// Longest travel from where it was loaded, when its length is known.
    pub fn max_travel_mm(&self) -> Option<f64> {
        self.length_mm.map(|l| l - self.reserve_mm)
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AssistsConfig {
    pub step_mm: f64,
    pub step_deg: f64,
    pub cruise_mm_s: f64,
    pub rotate_on_retract_deg_s: f64,
    pub wiggle_amplitude_deg: f64,
    pub wiggle_frequency_hz: f64,
    pub spin_deg_s: f64,
    pub return_mm_s: f64,
    pub return_deg_s: f64,
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GamepadConfig {
    pub enabled: bool,
    pub deadzone: f64,
    pub expo: f64,
    pub enable_button: String,
    pub stop_button: String,
    pub hold_button: String,
    pub speed_preset_button: String,
    pub estop_button: String,
    pub reset_buttons: [String; 2],
    pub step_insert_button: String,
    pub step_retract_button: String,
    pub step_rotate_positive_button: String,
    pub step_rotate_negative_button: String,
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ConsoleConfig {
    pub repeat_timeout_ms: f64,
    pub speed_presets_pct: Vec<f64>,
    pub speed_step_pct: f64,
    pub max_fps: f64,
}

/// Key names per action (see `input::keys`).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct KeysConfig {
    pub insert: Vec<String>,
    pub retract: Vec<String>,
    pub rotate_positive: Vec<String>,
    pub rotate_negative: Vec<String>,
    pub speed_preset: Vec<String>,
    pub speed_up: Vec<String>,
    pub speed_down: Vec<String>,
    pub stop: Vec<String>,
    pub hold: Vec<String>,
    pub estop: Vec<String>,
    pub reset: Vec<String>,
    pub help: Vec<String>,
    pub quit: Vec<String>,
    pub exchange: Vec<String>,
    pub reference: Vec<String>,
    pub confirm: Vec<String>,
    pub cancel: Vec<String>,
    pub zero: Vec<String>,
    pub cruise: Vec<String>,
    pub rotate_on_retract: Vec<String>,
    pub wiggle: Vec<String>,
    pub spin: Vec<String>,
    pub step_in: Vec<String>,
    pub step_out: Vec<String>,
    pub step_rotate_positive: Vec<String>,
    pub step_rotate_negative: Vec<String>,
    pub mark: Vec<String>,
    pub go_to: Vec<String>,
    pub trial: Vec<String>,
    pub branch: Vec<String>,
    pub trial_success: Vec<String>,
    pub trial_failure: Vec<String>,
}

impl KeysConfig {
    pub fn names(&self, action: Action) -> &[String] {
        match action {
            Action::Insert => &self.insert,
            Action::Retract => &self.retract,
            Action::RotatePositive => &self.rotate_positive,
            Action::RotateNegative => &self.rotate_negative,
            Action::SpeedPreset => &self.speed_preset,
            Action::SpeedUp => &self.speed_up,
            Action::SpeedDown => &self.speed_down,
            Action::Stop => &self.stop,
            Action::Hold => &self.hold,
            Action::EStop => &self.estop,
            Action::Reset => &self.reset,
            Action::Help => &self.help,
            Action::Quit => &self.quit,
            Action::Exchange => &self.exchange,
            Action::Reference => &self.reference,
            Action::Confirm => &self.confirm,
            Action::Cancel => &self.cancel,
            Action::Zero => &self.zero,
            Action::Cruise => &self.cruise,
            Action::RotateOnRetract => &self.rotate_on_retract,
            Action::Wiggle => &self.wiggle,
            Action::Spin => &self.spin,
            Action::StepIn => &self.step_in,
            Action::StepOut => &self.step_out,
            Action::StepRotatePositive => &self.step_rotate_positive,
            Action::StepRotateNegative => &self.step_rotate_negative,
            Action::Mark => &self.mark,
            Action::GoTo => &self.go_to,
            Action::Trial => &self.trial,
            Action::Branch => &self.branch,
            Action::TrialSuccess => &self.trial_success,
            Action::TrialFailure => &self.trial_failure,
        }
    }
}

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum, schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum StrategyName {
    /// The paper's Algorithm 1: follower homes to the centre.
    Paper,
    /// Predictive handover; the follower homes just behind the centre, as
    /// far back as the speed needs.
    Adaptive,
}

impl StrategyName {
    pub fn as_str(self) -> &'static str {
        match self {
            StrategyName::Paper => "paper",
            StrategyName::Adaptive => "adaptive",
        }
    }

    /// Where this strategy's released follower returns to.
    pub fn homing(self) -> Homing {
        match self {
            StrategyName::Paper => Homing::Centre,
            StrategyName::Adaptive => Homing::WholeStroke,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DriveConfig {
    pub strategy: StrategyName,
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TranslationConfig {
    pub stroke_mm: f64,
    pub return_speed_mm_s: f64,
    pub acceleration_mm_s2: f64,
    pub microsteps_per_mm: f64,
    pub velocity_limit_mm_s: f64,
    pub end_margin_mm: f64,
    pub velocity_match_tolerance_mm_s: f64,
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RotationConfig {
    pub stroke_deg: f64,
    pub return_speed_deg_s: f64,
    pub acceleration_deg_s2: f64,
    pub microsteps_per_deg: f64,
    pub velocity_limit_deg_s: f64,
    pub end_margin_deg: f64,
    pub velocity_match_tolerance_deg_s: f64,
    pub loading_angle_deg: f64,
}

/// One cart's membrane gripper: a valve that clamps both of the cart's
/// axes onto the instrument at once.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    pub clamp_time_ms: f64,
    pub release_time_ms: f64,
}

/// The grippers of cart A and cart B (`[gripper.a]`, `[gripper.b]`).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GrippersConfig {
    pub a: GripperConfig,
    pub b: GripperConfig,
}

impl GrippersConfig {
    pub fn cart(&self, id: crate::robot::CartId) -> &GripperConfig {
        match id {
            crate::robot::CartId::A => &self.a,
            crate::robot::CartId::B => &self.b,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub slip_fraction_a: f64,
    pub slip_fraction_b: f64,
    pub fault_velocity_tolerance_mm_s: f64,
    pub fault_velocity_tolerance_deg_s: f64,
    pub substep_ms: f64,
}

impl Default for Config {
    fn default() -> Self {
        // The built-in file is checked by a unit test, so this cannot fail in
        // a released build.
        Config::from_toml(DEFAULT_TOML, "built-in configuration")
            .expect("the built-in configuration is valid")
    }
}

/// Everything wrong with a configuration, one problem a line.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    pub source: String,
    pub problems: Vec<String>,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, p) in self.problems.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{}: {}", self.source, p)?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigError {}

fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

/// One line from a TOML parse error: its message and line number.
fn syntax_problem(text: &str, err: &toml::de::Error) -> String {
    let message = err.message().trim().replace('\n', " ");
    match err.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            format!("line {line}: {message}")
        }
        None => message,
    }
}

impl Config {
    /// Reads `--config PATH`, or the built-in file when `path` is None.
    pub fn load(path: Option<&Path>) -> Result<Config, ConfigError> {
        match path {
            None => Ok(Config::default()),
            Some(path) => {
                let source = path.display().to_string();
                let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
                    source: source.clone(),
                    problems: vec![format!("cannot read the configuration file: {e}")],
                })?;
                Config::from_toml(&text, &source)
            }
        }
    }

    /// Parses `text` over the built-in values, then checks every value.
    pub fn from_toml(text: &str, source: &str) -> Result<Config, ConfigError> {
        let err = |problem: String| ConfigError {
            source: source.to_string(),
            problems: vec![problem],
        };
        let mut table: toml::Table = toml::from_str(DEFAULT_TOML).map_err(|e| {
            err(format!(
                "built-in configuration: {}",
                syntax_problem(DEFAULT_TOML, &e)
            ))
        })?;
        let user: toml::Table = toml::from_str(text).map_err(|e| err(syntax_problem(text, &e)))?;
        // Files written before the grippers had their own section: say where
        // each time went rather than only that the key is unknown.
        let moved: Vec<String> = ["translation", "rotation"]
            .iter()
            .flat_map(|axis| ["clamp_time_ms", "release_time_ms"].map(|key| (*axis, key)))
            .filter(|(axis, key)| {
                user.get(*axis)
                    .and_then(|t| t.as_table())
                    .is_some_and(|t| t.contains_key(*key))
            })
            .map(|(axis, key)| {
                format!(
                    "{axis}.{key}: a gripper belongs to a cart, not an axis: set {key} under [gripper.a] and [gripper.b] instead"
                )
            })
            .collect();
        if !moved.is_empty() {
            return Err(ConfigError {
                source: source.to_string(),
                problems: moved,
            });
        }
        merge(&mut table, user);
        let config: Config =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
                let path = e.path().to_string();
                let inner = e.into_inner().to_string().trim().replace('\n', " ");
                err(if path == "." || path.is_empty() {
                    inner
                } else {
                    format!("{path}: {inner}")
                })
            })?;
        config.validate(source)?;
        Ok(config)
    }

    /// The gamepad mapping; every problem one line naming its key.
    pub fn pad_mapping(&self) -> Result<PadMapping, Vec<String>> {
        let g = &self.gamepad;
        let mut problems = Vec::new();
        let names: Vec<String> = PadButton::ALL
            .iter()
            .map(|b| b.name().to_string())
            .collect();
        let mut parse = |key: &str, value: &str| match PadButton::parse(value) {
            Some(b) => b,
            None => {
                problems.push(format!(
                    "gamepad.{key} = \"{value}\": not a button; use one of {}",
                    names.join(", ")
                ));
                PadButton::Mode
            }
        };
        let m = PadMapping {
            deadzone: g.deadzone,
            expo: g.expo,
            enable: parse("enable_button", &g.enable_button),
            stop: parse("stop_button", &g.stop_button),
            hold: parse("hold_button", &g.hold_button),
            speed_preset: parse("speed_preset_button", &g.speed_preset_button),
            estop: parse("estop_button", &g.estop_button),
            reset: [
                parse("reset_buttons[0]", &g.reset_buttons[0]),
                parse("reset_buttons[1]", &g.reset_buttons[1]),
            ],
            step_insert: parse("step_insert_button", &g.step_insert_button),
            step_retract: parse("step_retract_button", &g.step_retract_button),
            step_rotate_positive: parse(
                "step_rotate_positive_button",
                &g.step_rotate_positive_button,
            ),
            step_rotate_negative: parse(
                "step_rotate_negative_button",
                &g.step_rotate_negative_button,
            ),
        };
        if problems.is_empty() {
            let used = [
                ("enable_button", m.enable),
                ("stop_button", m.stop),
                ("hold_button", m.hold),
                ("speed_preset_button", m.speed_preset),
                ("estop_button", m.estop),
                ("reset_buttons[0]", m.reset[0]),
                ("reset_buttons[1]", m.reset[1]),
                ("step_insert_button", m.step_insert),
                ("step_retract_button", m.step_retract),
                ("step_rotate_positive_button", m.step_rotate_positive),
                ("step_rotate_negative_button", m.step_rotate_negative),
            ];
            for (i, (a, b)) in used.iter().enumerate() {
                for (c, d) in &used[i + 1..] {
                    if b == d {
                        problems.push(format!("gamepad: {} is both {a} and {c}", b.name()));
                    }
                }
            }
        }
        if problems.is_empty() {
            Ok(m)
        } else {
            Err(problems)
        }
    }

    /// The key bindings.
    pub fn keymap(&self) -> Result<KeyMap, Vec<String>> {
        KeyMap::from_names(|a| self.keys.names(a).to_vec())
    }

    pub fn control_period_s(&self) -> f64 {
        self.control_period_ms / 1000.0
    }

    /// Per-axis parameters in axis units.
    pub fn axes(&self) -> PerAxis<AxisParams> {
        let t = &self.translation;
        let r = &self.rotation;
        PerAxis {
            trans: AxisParams {
                stroke: t.stroke_mm,
                return_speed: t.return_speed_mm_s,
                acceleration: t.acceleration_mm_s2,
                clamp_time_s: self.gripper_clamp_time_s(),
                release_time_s: self.gripper_release_time_s(),
                velocity_limit: t.velocity_limit_mm_s,
                end_margin: t.end_margin_mm,
                match_tolerance: t.velocity_match_tolerance_mm_s,
            },
            rot: AxisParams {
                stroke: r.stroke_deg,
                return_speed: r.return_speed_deg_s,
                acceleration: r.acceleration_deg_s2,
                clamp_time_s: self.gripper_clamp_time_s(),
                release_time_s: self.gripper_release_time_s(),
                velocity_limit: r.velocity_limit_deg_s,
                end_margin: r.end_margin_deg,
                match_tolerance: r.velocity_match_tolerance_deg_s,
            },
        }
    }

    /// The drive plans every handover with the slower gripper: the longer
    /// of the two carts' clamp times.
    pub fn gripper_clamp_time_s(&self) -> f64 {
        self.gripper
            .a
            .clamp_time_ms
            .max(self.gripper.b.clamp_time_ms)
            / 1000.0
    }

    /// The longer of the two carts' release times.
    pub fn gripper_release_time_s(&self) -> f64 {
        self.gripper
            .a
            .release_time_ms
            .max(self.gripper.b.release_time_ms)
            / 1000.0
    }

    /// The configuration as TOML, for `roboevi config`.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot print the configuration: {e}\n"))
    }
}

fn fmt_value(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        format!("{v}").to_lowercase()
    }
}

#[cfg(test)]
mod tests;
