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
    /// Predictive handover, follower homes towards the rear end.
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

    /// Checks every value against its allowed range.
    pub fn validate(&self, source: &str) -> Result<(), ConfigError> {
        let mut c = Checker::default();
        // At most 2/5 of the firmware's setpoint lifetime: a robot that gets
        // a setpoint every period never reaches its watchdog, even with a
        // period or two late.
        let period_max_ms = (0.4 * crate::protocol::WATCHDOG_S * 1000.0).round();
        if !(self.control_period_ms >= 0.5 && self.control_period_ms <= period_max_ms) {
            c.problems.push(format!(
                "control_period_ms = {}: must be between 0.5 and {period_max_ms} ms (the robot's watchdog stops it {:.0} ms after the last setpoint)",
                fmt_value(self.control_period_ms),
                crate::protocol::WATCHDOG_S * 1000.0
            ));
        }
        let t = &self.translation;
        c.range("translation.stroke_mm", t.stroke_mm, 1.0, 200.0, "mm");
        c.range(
            "translation.return_speed_mm_s",
            t.return_speed_mm_s,
            1.0,
            1000.0,
            "mm/s",
        );
        c.range(
            "translation.acceleration_mm_s2",
            t.acceleration_mm_s2,
            10.0,
            100_000.0,
            "mm/s^2",
        );
        c.range(
            "translation.microsteps_per_mm",
            t.microsteps_per_mm,
            1.0,
            1_000_000.0,
            "microsteps/mm",
        );
        // Above 0: a cart that stops exactly at its hard end has hit it.
        c.range(
            "translation.end_margin_mm",
            t.end_margin_mm,
            0.01,
            5.0,
            "mm",
        );
        c.range(
            "translation.velocity_match_tolerance_mm_s",
            t.velocity_match_tolerance_mm_s,
            0.001,
            5.0,
            "mm/s",
        );
        let r = &self.rotation;
        c.range("rotation.stroke_deg", r.stroke_deg, 1.0, 360.0, "deg");
        c.range(
            "rotation.return_speed_deg_s",
            r.return_speed_deg_s,
            1.0,
            3600.0,
            "deg/s",
        );
        c.range(
            "rotation.acceleration_deg_s2",
            r.acceleration_deg_s2,
            10.0,
            1_000_000.0,
            "deg/s^2",
        );
        c.range(
            "rotation.microsteps_per_deg",
            r.microsteps_per_deg,
            0.01,
            100_000.0,
            "microsteps/deg",
        );
        for (key, g) in [
            ("gripper.a", &self.gripper.a),
            ("gripper.b", &self.gripper.b),
        ] {
            c.range(
                &format!("{key}.clamp_time_ms"),
                g.clamp_time_ms,
                1.0,
                2000.0,
                "ms",
            );
            c.range(
                &format!("{key}.release_time_ms"),
                g.release_time_ms,
                1.0,
                2000.0,
                "ms",
            );
        }
        c.range(
            "rotation.end_margin_deg",
            r.end_margin_deg,
            0.05,
            20.0,
            "deg",
        );
        c.range(
            "rotation.velocity_match_tolerance_deg_s",
            r.velocity_match_tolerance_deg_s,
            0.001,
            20.0,
            "deg/s",
        );
        let s = &self.sim;
        // A clamp begins once the follower matches within the tolerance and
        // must stay within the fault tolerance for the whole clamp time:
        // matching must be much tighter than what counts as a fault.
        for (key, tol, fault_key, fault, unit) in [
            (
                "translation.velocity_match_tolerance_mm_s",
                t.velocity_match_tolerance_mm_s,
                "sim.fault_velocity_tolerance_mm_s",
                s.fault_velocity_tolerance_mm_s,
                "mm/s",
            ),
            (
                "rotation.velocity_match_tolerance_deg_s",
                r.velocity_match_tolerance_deg_s,
                "sim.fault_velocity_tolerance_deg_s",
                s.fault_velocity_tolerance_deg_s,
                "deg/s",
            ),
        ] {
            if tol.is_finite() && fault.is_finite() && tol > 0.5 * fault {
                c.problems.push(format!(
                    "{key} = {}: must be at most {} {unit}, half of {fault_key} (a clamp that starts at the tolerance would count as a fault)",
                    fmt_value(tol),
                    fmt_value(0.5 * fault)
                ));
            }
        }
        // The loading pose lies inside the rotation stroke, clear of its ends.
        let reach = 0.5 * r.stroke_deg - r.end_margin_deg;
        if !(r.loading_angle_deg.is_finite() && r.loading_angle_deg.abs() <= reach) {
            c.problems.push(format!(
                "rotation.loading_angle_deg = {}: must be between {} and {} deg (within the stroke, less the end margin)",
                fmt_value(r.loading_angle_deg),
                fmt_value(-reach),
                fmt_value(reach)
            ));
        }
        c.range("sim.slip_fraction_a", s.slip_fraction_a, 0.0, 0.5, "");
        c.range("sim.slip_fraction_b", s.slip_fraction_b, 0.0, 0.5, "");
        c.range(
            "sim.fault_velocity_tolerance_mm_s",
            s.fault_velocity_tolerance_mm_s,
            0.01,
            20.0,
            "mm/s",
        );
        c.range(
            "sim.fault_velocity_tolerance_deg_s",
            s.fault_velocity_tolerance_deg_s,
            0.01,
            60.0,
            "deg/s",
        );
        c.range("sim.substep_ms", s.substep_ms, 0.01, 1.0, "ms");
        let k = &self.console;
        c.range(
            "console.repeat_timeout_ms",
            k.repeat_timeout_ms,
            50.0,
            150.0,
            "ms",
        );
        c.range("console.speed_step_pct", k.speed_step_pct, 1.0, 50.0, "%");
        c.range("console.max_fps", k.max_fps, 1.0, 120.0, "frames/s");
        if k.speed_presets_pct.is_empty() || k.speed_presets_pct.len() > 9 {
            c.problems.push(format!(
                "console.speed_presets_pct = {:?}: must list 1 to 9 presets",
                k.speed_presets_pct
            ));
        }
        for (i, &p) in k.speed_presets_pct.iter().enumerate() {
            c.range(
                &format!("console.speed_presets_pct[{i}]"),
                p,
                1.0,
                100.0,
                "%",
            );
        }
        if let Err(problems) = self.keymap() {
            c.problems.extend(problems);
        }
        if self.instruments.is_empty() {
            c.problems
                .push("instruments: at least one instrument profile is needed".into());
        }
        // An exchange chooses a profile with the digits 1 to 9.
        if self.instruments.len() > 9 {
            c.problems.push(format!(
                "instruments: {} profiles, at most 9 (an exchange chooses one with the keys 1 to 9)",
                self.instruments.len()
            ));
        }
        for (i, p) in self.instruments.iter().enumerate() {
            if let Some(j) = self.instruments[..i]
                .iter()
                .position(|q| q.name.trim() == p.name.trim())
            {
                c.problems.push(format!(
                    "instruments[{i}].name = {:?}: the same as instruments[{j}].name (the screen and recordings name profiles)",
                    p.name
                ));
            }
        }
        for (i, p) in self.instruments.iter().enumerate() {
            let key = |k: &str| format!("instruments[{i}].{k}");
            if p.name.trim().is_empty() {
                c.problems
                    .push(format!("{}: must not be empty", key("name")));
            }
            c.range(&key("diameter_mm"), p.diameter_mm, 0.1, 5.0, "mm");
            c.range(
                &key("velocity_limit_mm_s"),
                p.velocity_limit_mm_s,
                0.1,
                1000.0,
                "mm/s",
            );
            c.range(
                &key("velocity_limit_deg_s"),
                p.velocity_limit_deg_s,
                0.1,
                3600.0,
                "deg/s",
            );
            c.range(&key("step_mm"), p.step_mm, 0.01, 20.0, "mm");
            c.range(&key("step_deg"), p.step_deg, 0.1, 90.0, "deg");
            c.range(&key("reserve_mm"), p.reserve_mm, 0.0, 500.0, "mm");
            if let Some(l) = p.length_mm {
                c.range(&key("length_mm"), l, p.reserve_mm + 1.0, 5000.0, "mm");
            }
        }
        let a = &self.assists;
        c.range("assists.step_mm", a.step_mm, 0.1, 200.0, "mm");
        c.range("assists.step_deg", a.step_deg, 1.0, 720.0, "deg");
        // The velocity limits first: the assists' ranges depend on them, and
        // a limit that is not a number must be named itself.
        let t_ok = t.velocity_limit_mm_s.is_finite() && t.velocity_limit_mm_s > 0.0;
        let r_ok = r.velocity_limit_deg_s.is_finite() && r.velocity_limit_deg_s > 0.0;
        if !t_ok {
            c.problems.push(format!(
                "translation.velocity_limit_mm_s = {}: must be a number above 0 mm/s",
                fmt_value(t.velocity_limit_mm_s)
            ));
        }
        if !r_ok {
            c.problems.push(format!(
                "rotation.velocity_limit_deg_s = {}: must be a number above 0 deg/s",
                fmt_value(r.velocity_limit_deg_s)
            ));
        }
        c.range(
            "assists.wiggle_amplitude_deg",
            a.wiggle_amplitude_deg,
            1.0,
            180.0,
            "deg",
        );
        c.range(
            "assists.wiggle_frequency_hz",
            a.wiggle_frequency_hz,
            0.05,
            5.0,
            "Hz",
        );
        if t_ok {
            c.range(
                "assists.cruise_mm_s",
                a.cruise_mm_s,
                0.1,
                t.velocity_limit_mm_s,
                "mm/s",
            );
            c.range(
                "assists.return_mm_s",
                a.return_mm_s,
                0.1,
                t.velocity_limit_mm_s,
                "mm/s",
            );
        }
        if r_ok {
            c.range(
                "assists.rotate_on_retract_deg_s",
                a.rotate_on_retract_deg_s,
                -r.velocity_limit_deg_s,
                r.velocity_limit_deg_s,
                "deg/s",
            );
            c.range(
                "assists.spin_deg_s",
                a.spin_deg_s,
                -r.velocity_limit_deg_s,
                r.velocity_limit_deg_s,
                "deg/s",
            );
            c.range(
                "assists.return_deg_s",
                a.return_deg_s,
                0.1,
                r.velocity_limit_deg_s,
                "deg/s",
            );
        }
        let peak = 2.0 * std::f64::consts::PI * a.wiggle_frequency_hz * a.wiggle_amplitude_deg;
        if r_ok && peak.is_finite() && peak > r.velocity_limit_deg_s {
            c.problems.push(format!(
                "assists.wiggle_amplitude_deg = {} with assists.wiggle_frequency_hz = {}: peak rotation 2 pi f A = {peak:.1} deg/s is above rotation.velocity_limit_deg_s = {}",
                a.wiggle_amplitude_deg, a.wiggle_frequency_hz, r.velocity_limit_deg_s
            ));
        }
        let tr = &self.trials;
        c.range("trials.time_limit_s", tr.time_limit_s, 1.0, 3600.0, "s");
        if tr.targets.is_empty() || tr.targets.len() > 9 {
            c.problems.push(format!(
                "trials.targets: needs 1 to 9 targets (chosen by digit), has {}",
                tr.targets.len()
            ));
        }
        if let Some(t) = tr.targets.iter().find(|t| t.trim().is_empty()) {
            c.problems.push(format!(
                "trials.targets: a target has an empty name ({t:?})"
            ));
        }
        let g = &self.gamepad;
        c.range("gamepad.deadzone", g.deadzone, 0.0, 0.5, "");
        c.range("gamepad.expo", g.expo, 0.0, 1.0, "");
        if let Err(problems) = self.pad_mapping() {
            c.problems.extend(problems);
        }

        // The velocity limits are checked against the hardware's bound only
        // when the parameters that bound depends on are sane.
        if c.problems.is_empty() {
            let axes = self.axes();
            let homing = self.drive.strategy.homing();
            for (key, unit, p) in [
                ("translation.velocity_limit_mm_s", "mm/s", axes.trans),
                ("rotation.velocity_limit_deg_s", "deg/s", axes.rot),
            ] {
                // The adaptive drive is held to what it can keep with the
                // stall horizon reserved at the ends; `paper`, Algorithm 1 as
                // written, to the paper's acceleration-aware bound (above the
                // guarded one it slows the instrument, a reported shortfall,
                // never a fault).
                let bound = match homing {
                    Homing::WholeStroke => limits::guarded_bound(
                        &p,
                        homing,
                        limits::stall_horizon_s(self.control_period_s()),
                    ),
                    Homing::Centre => limits::acceleration_bound(&p, homing),
                };
                let homing_name = match homing {
                    Homing::Centre => "centre homing",
                    Homing::WholeStroke => "whole-stroke homing",
                };
                if !p.velocity_limit.is_finite()
                    || p.velocity_limit <= 0.0
                    || p.velocity_limit > bound
                {
                    c.problems.push(format!(
                        "{key} = {}: must be above 0 and at most {bound:.1} {unit}, what this hardware holds with {homing_name}{} (strategy \"{}\"; see `roboevi limits`)",
                        fmt_value(p.velocity_limit),
                        match homing {
                            Homing::WholeStroke => format!(
                                ", its acceleration, end margins and {:.0} ms stall horizon",
                                limits::stall_horizon_s(self.control_period_s()) * 1000.0
                            ),
                            Homing::Centre => " and its acceleration".into(),
                        },
                        self.drive.strategy.as_str(),
                    ));
                }
            }
        }
        if c.problems.is_empty() {
            Ok(())
        } else {
            Err(ConfigError {
                source: source.to_string(),
                problems: c.problems,
            })
        }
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

#[derive(Default)]
struct Checker {
    problems: Vec<String>,
}

impl Checker {
    fn range(&mut self, key: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !(value.is_finite() && value >= min && value <= max) {
            let unit = if unit.is_empty() {
                String::new()
            } else {
                format!(" {unit}")
            };
            self.problems.push(format!(
                "{key} = {}: must be between {min} and {max}{unit}",
                fmt_value(value)
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_configuration_is_valid_and_has_the_paper_figures() {
        let c = Config::from_toml("", "test").unwrap();
        assert_eq!(c.translation.stroke_mm, 17.5);
        assert_eq!(c.rotation.stroke_deg, 78.4);
        assert_eq!(c.translation.return_speed_mm_s, 100.0);
        assert_eq!(c.rotation.return_speed_deg_s, 180.0);
        for g in [c.gripper.a, c.gripper.b] {
            assert_eq!((g.clamp_time_ms, g.release_time_ms), (50.0, 50.0));
        }
        assert_eq!(c.translation.velocity_limit_mm_s, 19.0);
        assert_eq!(c.rotation.velocity_limit_deg_s, 52.0);
        assert_eq!(c.translation.acceleration_mm_s2, 1000.0);
        assert_eq!(c.rotation.acceleration_deg_s2, 1000.0);
        assert_eq!(c.drive.strategy, StrategyName::Adaptive);
    }

    /// A file from before the grippers had their own section is refused
    /// with where each time now goes; the new keys take per-cart values,
    /// and the drive plans with the slower gripper.
    #[test]
    fn gripper_times_belong_to_carts() {
        let old = "[translation]\nclamp_time_ms = 60.0\n[rotation]\nrelease_time_ms = 40.0\n";
        let e = Config::from_toml(old, "old.toml").unwrap_err();
        assert_eq!(e.problems.len(), 2, "{e}");
        assert!(
            e.problems[0].starts_with("translation.clamp_time_ms: ")
                && e.problems[0].contains("[gripper.a] and [gripper.b]"),
            "{e}"
        );
        assert!(
            e.problems[1].starts_with("rotation.release_time_ms: "),
            "{e}"
        );
        let c = Config::from_toml(
            "[gripper.a]\nclamp_time_ms = 70.0\n[gripper.b]\nrelease_time_ms = 65.0\n",
            "t",
        )
        .unwrap();
        assert_eq!(c.gripper.a.clamp_time_ms, 70.0);
        assert_eq!(c.gripper.b.clamp_time_ms, 50.0);
        assert_eq!(c.gripper_clamp_time_s(), 0.070);
        assert_eq!(c.gripper_release_time_s(), 0.065);
        let e = Config::from_toml("[gripper.b]\nclamp_time_ms = 0.0\n", "t").unwrap_err();
        assert!(
            e.problems[0].starts_with("gripper.b.clamp_time_ms = 0"),
            "{e}"
        );
    }

    #[test]
    fn a_partial_file_keeps_the_other_built_in_values() {
        let c = Config::from_toml("[translation]\nvelocity_limit_mm_s = 10.0\n", "t").unwrap();
        assert_eq!(c.translation.velocity_limit_mm_s, 10.0);
        assert_eq!(c.translation.stroke_mm, 17.5);
        assert_eq!(c.rotation.velocity_limit_deg_s, 52.0);
    }

    #[test]
    fn printed_configuration_reads_back_identically() {
        let c = Config::default();
        assert_eq!(Config::from_toml(&c.to_toml(), "t").unwrap(), c);
    }

    fn problems(text: &str) -> Vec<String> {
        Config::from_toml(text, "f.toml").unwrap_err().problems
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_path() {
        let p = problems("[translation]\nstroke_mn = 3.0\n");
        assert_eq!(p.len(), 1);
        assert!(
            p[0].contains("translation") && p[0].contains("stroke_mn"),
            "{p:?}"
        );
        let p = problems("speed = 3\n");
        assert!(p[0].contains("unknown field `speed`"), "{p:?}");
    }

    #[test]
    fn out_of_range_values_name_key_value_and_range() {
        let p = problems("[translation]\nstroke_mm = -3.0\n");
        assert_eq!(
            p,
            vec!["translation.stroke_mm = -3: must be between 1 and 200 mm".to_string()]
        );
        let p = problems("control_period_ms = nan\n");
        assert!(
            p[0].starts_with("control_period_ms = nan: must be between"),
            "{p:?}"
        );
    }

    /// Values that each passed once and then caused faults, or a robot that
    /// cannot be jogged: refused, naming the key, the value and the bound.
    #[test]
    fn values_that_would_cause_faults_are_refused() {
        for (toml, expect) in [
            (
                "[translation]\nvelocity_match_tolerance_mm_s = 5.0\n",
                "translation.velocity_match_tolerance_mm_s = 5: must be at most 0.25 mm/s, half of sim.fault_velocity_tolerance_mm_s",
            ),
            (
                "[rotation]\nvelocity_match_tolerance_deg_s = 20\n",
                "rotation.velocity_match_tolerance_deg_s = 20: must be at most 0.75 deg/s",
            ),
            (
                "[translation]\nend_margin_mm = 0\n",
                "translation.end_margin_mm = 0: must be between 0.01 and 5 mm",
            ),
            (
                "[rotation]\nend_margin_deg = 0\n",
                "rotation.end_margin_deg = 0: must be between 0.05 and 20 deg",
            ),
            (
                "control_period_ms = 50\n",
                "control_period_ms = 50: must be between 0.5 and 20 ms",
            ),
            (
                "[rotation]\nloading_angle_deg = nan\n",
                "rotation.loading_angle_deg = nan: must be between -38.7 and 38.7 deg",
            ),
            (
                "[rotation]\nloading_angle_deg = 1e9\n",
                "rotation.loading_angle_deg = 1000000000: must be between",
            ),
            (
                "[rotation]\nloading_angle_deg = -inf\n",
                "rotation.loading_angle_deg = -inf: must be between",
            ),
        ] {
            let p = problems(toml);
            assert_eq!(p.len(), 1, "{toml}: {p:?}");
            assert!(p[0].starts_with(expect), "{toml}: {p:?}");
        }
        // Within the bounds all is well.
        assert!(
            Config::from_toml(
                "control_period_ms = 20\n[translation]\nend_margin_mm = 0.01\nvelocity_match_tolerance_mm_s = 0.25\n[rotation]\nloading_angle_deg = 38.7\n",
                "t"
            )
            .is_ok()
        );
    }

    /// A velocity limit that is not a number is named itself, not the
    /// assists whose ranges it bounds.
    #[test]
    fn a_bad_velocity_limit_names_its_own_key() {
        for (toml, key) in [
            (
                "[translation]\nvelocity_limit_mm_s = nan\n",
                "translation.velocity_limit_mm_s = nan",
            ),
            (
                "[translation]\nvelocity_limit_mm_s = -5\n",
                "translation.velocity_limit_mm_s = -5",
            ),
            (
                "[rotation]\nvelocity_limit_deg_s = nan\n",
                "rotation.velocity_limit_deg_s = nan",
            ),
            (
                "[rotation]\nvelocity_limit_deg_s = 0\n",
                "rotation.velocity_limit_deg_s = 0",
            ),
        ] {
            let p = problems(toml);
            assert_eq!(p.len(), 1, "{toml}: {p:?}");
            assert!(p[0].starts_with(key), "{p:?}");
        }
    }

    #[test]
    fn more_than_nine_profiles_or_a_repeated_name_are_refused() {
        let one = |name: &str| {
            format!(
                "[[instruments]]\nname = \"{name}\"\nkind = \"guidewire\"\ndiameter_mm = 0.9\nvelocity_limit_mm_s = 10\nvelocity_limit_deg_s = 30\nstep_mm = 1\nstep_deg = 15\n"
            )
        };
        let ten: String = (0..10).map(|i| one(&format!("wire {i}"))).collect();
        let p = problems(&ten);
        assert!(
            p.iter()
                .any(|l| l.starts_with("instruments: 10 profiles, at most 9")),
            "{p:?}"
        );
        let p = problems(&(one("wire") + &one("wire")));
        assert!(
            p.iter().any(|l| l
                .starts_with("instruments[1].name = \"wire\": the same as instruments[0].name")),
            "{p:?}"
        );
    }

    #[test]
    fn every_problem_is_reported_on_its_own_line() {
        let e = Config::from_toml(
            "[translation]\nstroke_mm = 0.0\n[gripper.a]\nclamp_time_ms = 0.0\n",
            "f.toml",
        )
        .unwrap_err();
        assert_eq!(e.problems.len(), 2, "{e}");
        assert_eq!(e.to_string().lines().count(), 2);
        assert!(e.to_string().lines().all(|l| l.starts_with("f.toml: ")));
    }

    #[test]
    fn wrong_types_and_syntax_errors_are_one_line() {
        let p = problems("[translation]\nstroke_mm = \"long\"\n");
        assert!(p[0].starts_with("translation.stroke_mm: "), "{p:?}");
        assert!(!p[0].contains('\n'));
        let p = problems("[translation\nstroke_mm = 1\n");
        assert!(p[0].starts_with("line 1: "), "{p:?}");
        assert!(!p[0].contains('\n'));
        let p = problems("[drive]\nstrategy = \"fast\"\n");
        assert!(
            p[0].contains("drive.strategy") && p[0].contains("fast"),
            "{p:?}"
        );
    }

    #[test]
    fn bad_buttons_and_keys_are_named() {
        let p = problems("[gamepad]\nestop_button = \"Red\"\n");
        assert!(
            p[0].starts_with("gamepad.estop_button = \"Red\": not a button; use one of South"),
            "{p:?}"
        );
        let p = problems("[gamepad]\nstop_button = \"LeftTrigger\"\n");
        assert_eq!(
            p,
            vec!["gamepad: LeftTrigger is both enable_button and stop_button".to_string()]
        );
        let p = problems("[gamepad]\ndeadzone = 0.9\n");
        assert_eq!(
            p,
            vec!["gamepad.deadzone = 0.9: must be between 0 and 0.5".to_string()]
        );
        let p = problems("[trials]\ntargets = []\n");
        assert_eq!(
            p,
            vec!["trials.targets: needs 1 to 9 targets (chosen by digit), has 0".to_string()]
        );
        let p = problems("[trials]\ntime_limit_s = 0\n");
        assert!(p[0].starts_with("trials.time_limit_s = 0"), "{p:?}");
        let p = problems("[keys]\nestop = []\n");
        assert_eq!(p, vec!["keys.estop: needs at least one key".to_string()]);
        let p = problems("[keys]\nhold = [\"Uup\"]\n");
        assert!(p[0].starts_with("keys.hold: unknown key \"Uup\""), "{p:?}");
    }

    #[test]
    fn a_velocity_limit_above_the_hardware_bound_is_refused() {
        // The bound depends on the strategy: whole stroke with the ends kept
        // for adaptive (29.9 mm/s; 30.8 without the margins and the 20 ms
        // stall horizon), centre homing for paper (19.9 mm/s).
        assert!(Config::from_toml("[translation]\nvelocity_limit_mm_s = 29.5\n", "t").is_ok());
        let p = problems("[translation]\nvelocity_limit_mm_s = 30.0\n");
        assert!(
            p[0].contains("29.9 mm/s")
                && p[0].contains("whole-stroke homing")
                && p[0].contains("20 ms stall horizon"),
            "{p:?}"
        );
        let p =
            problems("[drive]\nstrategy = \"paper\"\n[translation]\nvelocity_limit_mm_s = 25.0\n");
        assert_eq!(p.len(), 1);
        assert!(
            p[0].starts_with("translation.velocity_limit_mm_s = 25: "),
            "{p:?}"
        );
        assert!(
            p[0].contains("19.9 mm/s") && p[0].contains("centre homing"),
            "{p:?}"
        );
        // More acceleration raises the bound, so the same limit is accepted.
        assert!(
            Config::from_toml(
                "[translation]\nvelocity_limit_mm_s = 22.0\nacceleration_mm_s2 = 2000.0\n",
                "t"
            )
            .is_ok()
        );
    }
}
