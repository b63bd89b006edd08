//! The console's one owned model, updated by messages. `update` is pure:
//! time comes with each message; the screen is drawn from the model alone.

use super::jog::{Jog, ReleaseMode};
use super::keys::{Action, KeyMap};
use super::pad::{PadAction, PadEvent, PadNotice, Pads};
use super::theme::Theme;
use super::trial::{Outcome, TrialEvent, TrialKind, Trials};
use crate::config::{AssistsConfig, AxisParams, Config, InstrumentProfile, StrategyName};
use crate::control::Wiggle;
use crate::control::{AxisJog, ControlReport, OperatorCommand};
use crate::drive::{DriveParams, Phase};
use crate::drive::{ExchangePhase, ExchangeRequest};
use crate::robot::{Axis, CartId, GripState, PerAxis, PerCart};
use crossterm::event::{KeyCode, KeyModifiers};
use std::collections::VecDeque;

/// What the operator sees as the console's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Ready,
    Run,
    Hold,
    EStop,
    Exchange,
    /// A cart's positions are not known yet: nothing moves.
    Unreferenced,
    Referencing,
}

impl Mode {
    pub fn label(self) -> &'static str {
        match self {
            Mode::Ready => "READY",
            Mode::Run => "RUN",
            Mode::Hold => "HOLD",
            Mode::EStop => "E-STOP",
            Mode::Exchange => "EXCHANGE",
            Mode::Unreferenced => "NOT REFERENCED",
            Mode::Referencing => "REFERENCING",
        }
    }
}

/// A prompt waiting for the operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pending {
    /// Confirm to start an instrument exchange.
    StartExchange,
    /// Confirm to reference the carts.
    Reference,
    /// Confirm to zero depth and angle.
    Zero,
    /// A digit 1-4 names the slot to mark.
    Mark,
    /// A digit 1-4 names the slot to go to.
    GoTo,
    /// A digit names the target of a navigation trial to start.
    TrialTarget,
    /// After loading an instrument with a length: how far it is already
    /// inserted past the grippers, typed in mm (Enter alone: 0, the tip at
    /// the grippers). Its length stops count from there.
    InsertedLength,
}

impl Pending {
    pub fn prompt(self) -> &'static str {
        match self {
            Pending::StartExchange => {
                "Start an instrument exchange? Both grippers will open. Enter confirms, any other key cancels"
            }
            Pending::Reference => {
                "Reference the carts? Each in turn opens its gripper, finds its limit switches and returns home while the other holds the instrument still (both grippers open: only with no instrument loaded). Enter confirms, any other key cancels"
            }
            Pending::Zero => {
                "Zero the instrument's depth and angle here? Enter confirms, any other key cancels"
            }
            Pending::Mark => "Mark this position as 1, 2, 3 or 4?",
            Pending::GoTo => "Go to stored position 1, 2, 3 or 4?",
            Pending::TrialTarget => "Start a trial: which target?",
            Pending::InsertedLength => "How far is the instrument inserted (mm)?",
        }
    }
}

/// An instrument exchange, as the console runs it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExchangeUi {
    pub started_s: f64,
    /// The profile to load.
    pub selected: usize,
    pub request: ExchangeRequest,
    pub cancelled: bool,
    /// The phase the drive last reported.
    pub phase: Option<ExchangePhase>,
}

/// A motion assist that generates motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Assist {
    Cruise {
        since_s: f64,
    },
    Spin {
        since_s: f64,
    },
    /// Moving to `target` (depth mm, angle deg; None: that axis stays);
    /// `tries` corrections so far.
    Step {
        target: PerAxis<Option<f64>>,
        tries: u8,
    },
    GoTo {
        slot: usize,
        target: PerAxis<Option<f64>>,
        tries: u8,
    },
}

/// A step or return lands within this (mm, deg) of its target.
pub const LANDING: PerAxis<f64> = PerAxis::new(0.002, 0.01);

/// Positions the operator can store and return to.
pub const SLOTS: usize = 4;

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum KeyKind {
    Press,
    Repeat,
    Release,
}

/// Input from the operator's terminal.
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum Input {
    Key {
        #[schemars(with = "key_schema::KeyCode")]
        code: KeyCode,
        #[schemars(with = "key_schema::KeyModifiers")]
        modifiers: KeyModifiers,
        kind: KeyKind,
    },
    Focus(bool),
    Resize,
    /// The terminal's size in cells (at start and on every resize).
    Size {
        cols: u16,
        rows: u16,
    },
    /// An E-STOP read by the input thread, taken in ahead of everything
    /// queued with it.
    EStop,
    /// A signal from outside (session manager, shell, `kill`).
    Signal(Signal),
    /// Terminal input was dropped while the console was far behind (a key's
    /// release may have been among it).
    Lost,
}

/// The shapes crossterm's key types take in JSON (its `serde` feature),
/// for the recordings' schemas.
mod key_schema {
    #[allow(dead_code)]
    #[derive(schemars::JsonSchema)]
    pub enum KeyCode {
        Backspace,
        Enter,
        Left,
        Right,
        Up,
        Down,
        Home,
        End,
        PageUp,
        PageDown,
        Tab,
        BackTab,
        Delete,
        Insert,
        /// A function key by number.
        F(u8),
        Char(char),
        Null,
        Esc,
        CapsLock,
        ScrollLock,
        NumLock,
        PrintScreen,
        Pause,
        Menu,
        KeypadBegin,
        /// A media key by crossterm's name (`PlayPause`, `RaiseVolume`, ...).
        Media(String),
        /// A modifier key by crossterm's name (`LeftShift`, ...).
        Modifier(String),
    }

    /// Modifier names (`SHIFT`, `CONTROL`, `ALT`, `SUPER`, `HYPER`, `META`)
    /// joined by ` | `; empty for none.
    #[derive(schemars::JsonSchema)]
    #[schemars(transparent)]
    pub struct KeyModifiers(
        #[schemars(regex(pattern = r"^([A-Z]+( \| [A-Z]+)*)?$"))]
        #[allow(dead_code)]
        String,
    );
}

/// The signals the console handles.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum Signal {
    Term,
    Hup,
    Int,
    Quit,
    /// Job control: stop (Ctrl-Z in a shell that owns the terminal, `kill -TSTP`).
    Tstp,
    /// Continued after a stop (ours or `kill -STOP`).
    Cont,
}

impl Signal {
    pub fn name(self) -> &'static str {
        match self {
            Signal::Term => "SIGTERM",
            Signal::Hup => "SIGHUP",
            Signal::Int => "SIGINT",
            Signal::Quit => "SIGQUIT",
            Signal::Tstp => "SIGTSTP",
            Signal::Cont => "SIGCONT",
        }
    }

    /// The signal's number on this system.
    pub fn number(self) -> i32 {
        match self {
            Signal::Term => 15,
            Signal::Hup => 1,
            Signal::Int => 2,
            Signal::Quit => 3,
            Signal::Tstp => 20,
            Signal::Cont => 18,
        }
    }

    /// Whether it ends the console.
    pub fn terminates(self) -> bool {
        matches!(
            self,
            Signal::Term | Signal::Hup | Signal::Int | Signal::Quit
        )
    }
}

impl Input {
    pub fn press(code: KeyCode) -> Input {
        Input::Key {
            code,
            modifiers: KeyModifiers::NONE,
            kind: KeyKind::Press,
        }
    }

    pub fn release(code: KeyCode) -> Input {
        Input::Key {
            code,
            modifiers: KeyModifiers::NONE,
            kind: KeyKind::Release,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub enum Msg {
    Input(Input),
    Pad(PadEvent),
    /// Gamepads cannot be read on this machine (why).
    PadUnavailable(String),
    /// The session's recording stopped or lost messages (why).
    RecordingProblem(String),
    Control(Box<ControlReport>),
    /// Regular UI tick: refresh held keys, check time-outs.
    Tick,
}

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

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChartSample {
    pub time_s: f64,
    pub ideal: PerAxis<f64>,
    pub actual: PerAxis<f64>,
}

/// What the console needs from the configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    pub axes: PerAxis<AxisParams>,
    pub drive: DriveParams,
    pub strategy: StrategyName,
    pub profiles: Vec<InstrumentProfile>,
    pub assists: AssistsConfig,
    pub presets_pct: Vec<f64>,
    pub speed_step_pct: f64,
    pub max_fps: f64,
    pub control_period_s: f64,
}

impl Settings {
    pub fn from_config(c: &Config) -> Self {
        Settings {
            axes: c.axes(),
            drive: DriveParams::from_config(c),
            strategy: c.drive.strategy,
            profiles: c.instruments.clone(),
            assists: c.assists.clone(),
            presets_pct: c.console.speed_presets_pct.clone(),
            speed_step_pct: c.console.speed_step_pct,
            max_fps: c.console.max_fps,
            control_period_s: c.control_period_s(),
        }
    }
}

/// Whether the console reads gamepads.
#[derive(Clone, Debug, PartialEq)]
pub enum PadSupport {
    Off,
    On,
    Unavailable(String),
}

/// A gamepad command lasts this long unless refreshed (every UI update).
pub const PAD_DEADLINE_S: f64 = 0.1;

/// Seconds of history on the chart.
pub const CHART_WINDOW_S: f64 = 10.0;
const CHART_SAMPLE_S: f64 = 0.02;
const LOG_LINES: usize = 200;
/// Loop statistics and times in state are redrawn this often when idle.
const STATS_REFRESH_S: f64 = 0.2;
/// A quit that has not come to rest by then ends anyway.
const QUIT_TIMEOUT_S: f64 = 2.0;

#[derive(Clone, Debug)]
pub struct Model {
    pub settings: Settings,
    pub keymap: KeyMap,
    pub theme: Theme,
    pub link_name: String,
    pub now_s: f64,
    pub jog: Jog,
    pub speed_pct: f64,
    pub preset: usize,
    pub estop: bool,
    pub hold: bool,
    /// Stopped by the stop key: halted until the next motion key.
    pub stopped: bool,
    /// The signal that ended the session, if one did.
    pub ended_by: Option<Signal>,
    /// The session ended by a signal while an exchange had the grippers open.
    pub ended_in_exchange: bool,
    /// A job-control stop was asked at this time: the console suspends
    /// itself once the robot is at rest.
    suspend_asked: Option<f64>,
    /// Suspended by the console itself (the continue is expected).
    suspended_self: bool,
    /// The terminal's modes must be set again (continued by someone else).
    reenter: bool,
    /// The terminal's size, once known.
    pub screen_size: Option<(u16, u16)>,
    /// What the operator has typed of the inserted length.
    pub length_typed: String,
    /// (sequence, mm): the latest inserted length stated, for the control
    /// loop (a new sequence sets the loaded instrument's travel).
    inserted: (u64, f64),
    /// When the operator last re-armed after a link fault.
    rearmed_s: f64,
    /// Motion input older than this when taken in is dropped (s).
    stale_input_s: f64,
    /// Stale inputs dropped since the last log line, and that line's time.
    dropped_inputs: u64,
    last_drop_log_s: f64,
    pub quitting: Option<f64>,
    pub quit_done: bool,
    pub help: bool,
    pub focused: bool,
    pub report: Option<ControlReport>,
    pub history: VecDeque<ChartSample>,
    /// (time, depth mm, angle deg) of each handover on the chart.
    pub handover_marks: VecDeque<(f64, PerAxis<f64>)>,
    pub log: VecDeque<LogEntry>,
    /// Entries ever logged (the log keeps only the last ones).
    pub log_total: u64,
    pub trials: Trials,
    pub fault_count: usize,
    pub pads: Pads,
    pub pad_support: PadSupport,
    /// The loaded instrument: index into the profiles.
    pub instrument: usize,
    zero_seq: u64,
    arm_seq: u64,
    /// The link failed: held until the operator re-arms (hold key).
    pub link_fault: bool,
    pub pending: Option<Pending>,
    pub exchange: Option<ExchangeUi>,
    /// The operator confirmed referencing; the phase the drive last
    /// reported.
    pub referencing: Option<Option<crate::drive::ReferencePhase>>,
    pub assist: Option<Assist>,
    pub rotate_on_retract: bool,
    /// Wiggle on: the start of its phase (reset whenever advancing starts,
    /// so each advance begins at the centre of the oscillation).
    pub wiggle: Option<f64>,
    wiggle_advancing: bool,
    /// A step or return has been settled since then (landing check).
    settled_since: Option<f64>,
    /// Stored (depth mm, angle deg), per instrument.
    pub stored: Vec<[Option<PerAxis<f64>>; SLOTS]>,
    /// When the gamepad's current motion began.
    pad_since_s: f64,
    pad_moving: bool,
    /// Something on screen changed since the last draw.
    pub dirty: bool,
    last_grips: Option<PerCart<GripState>>,
    last_stale: bool,
    last_link_error: Option<String>,
    last_short: bool,
    last_stats_s: f64,
    last_refusal_s: f64,
}

impl Model {
    pub fn new(
        config: &Config,
        keymap: KeyMap,
        mode: ReleaseMode,
        theme: Theme,
        link_name: String,
    ) -> Self {
        let settings = Settings::from_config(config);
        // The configuration is validated before a model is built.
        let mapping = config.pad_mapping().unwrap_or_else(|_| {
            Config::default()
                .pad_mapping()
                .expect("the built-in gamepad mapping is valid")
        });
        let speed_pct = settings.presets_pct.first().copied().unwrap_or(25.0);
        let mut m = Model {
            settings,
            keymap,
            theme,
            link_name,
            now_s: 0.0,
            jog: Jog::new(mode),
            speed_pct,
            preset: 0,
            estop: false,
            hold: false,
            stopped: false,
            ended_by: None,
            ended_in_exchange: false,
            suspend_asked: None,
            suspended_self: false,
            reenter: false,
            screen_size: None,
            stale_input_s: config.console.repeat_timeout_ms / 1000.0,
            rearmed_s: f64::NEG_INFINITY,
            length_typed: String::new(),
            inserted: (0, 0.0),
            dropped_inputs: 0,
            last_drop_log_s: f64::NEG_INFINITY,
            quitting: None,
            quit_done: false,
            help: false,
            focused: true,
            report: None,
            history: VecDeque::with_capacity(1024),
            handover_marks: VecDeque::new(),
            log: VecDeque::with_capacity(LOG_LINES),
            log_total: 0,
            trials: Trials::new(
                config.trials.targets.clone(),
                config.trials.time_limit_s,
                config.trials.method,
            ),
            fault_count: 0,
            pads: Pads::new(mapping),
            instrument: 0,
            zero_seq: 0,
            arm_seq: 0,
            link_fault: false,
            pending: None,
            exchange: None,
            referencing: None,
            assist: None,
            rotate_on_retract: false,
            wiggle: None,
            wiggle_advancing: false,
            settled_since: None,
            stored: vec![[None; SLOTS]; config.instruments.len().max(1)],
            pad_support: if config.gamepad.enabled {
                PadSupport::On
            } else {
                PadSupport::Off
            },
            pad_since_s: 0.0,
            pad_moving: false,
            dirty: true,
            last_grips: None,
            last_stale: false,
            last_link_error: None,
            last_short: false,
            last_stats_s: f64::NEG_INFINITY,
            last_refusal_s: f64::NEG_INFINITY,
        };
        m.log(
            0.0,
            Severity::Info,
            format!(
                "console started: {}, strategy {}",
                m.link_name,
                m.settings.strategy.as_str()
            ),
        );
        m
    }

    pub fn mode(&self) -> Mode {
        if self.estop {
            Mode::EStop
        } else if self.hold {
            // HOLD shows through an exchange too: nothing moves until resumed.
            Mode::Hold
        } else if self.exchange.is_some() {
            Mode::Exchange
        } else if self.referencing.is_some() {
            Mode::Referencing
        } else if self.unreferenced() {
            Mode::Unreferenced
        } else if self.quitting.is_some() {
            Mode::Hold
        } else if self.moving() {
            Mode::Run
        } else {
            Mode::Ready
        }
    }

    /// The robot says a cart is not referenced (the drive holds it).
    pub fn unreferenced(&self) -> bool {
        self.report
            .as_ref()
            .and_then(|r| r.drive)
            .is_some_and(|d| d.unreferenced)
    }

    fn moving(&self) -> bool {
        if self.jog.active(self.now_s) || self.pad_moving {
            return true;
        }
        self.report
            .as_ref()
            .is_some_and(|r| !r.at_rest && r.drive.is_some_and(|d| d.phase != Phase::Halted))
            && self.report.as_ref().is_some_and(|r| {
                Axis::ALL
                    .iter()
                    .any(|&a| r.instrument_velocity[a].abs() > 1e-6)
            })
    }

    /// Jog speed per axis, in axis units per second.
    pub fn speed(&self) -> PerAxis<f64> {
        self.limits().map(|_, l| l * self.speed_pct / 100.0)
    }

    pub fn profile(&self) -> &InstrumentProfile {
        &self.settings.profiles[self.instrument.min(self.settings.profiles.len() - 1)]
    }

    /// The loaded instrument's velocity limits (mm/s, deg/s).
    /// The loaded instrument's limits, never above the axes'.
    pub fn limits(&self) -> PerAxis<f64> {
        let p = self.profile();
        let axes = &self.settings.axes;
        PerAxis::new(
            p.velocity_limit_mm_s.min(axes.trans.velocity_limit),
            p.velocity_limit_deg_s.min(axes.rot.velocity_limit),
        )
    }

    /// A single press's step (mm, deg), the loaded instrument's.
    pub fn step(&self) -> PerAxis<f64> {
        let p = self.profile();
        PerAxis::new(p.step_mm, p.step_deg)
    }

    /// The instrument's depth and angle as last reported.
    pub fn position(&self) -> PerAxis<f64> {
        self.report
            .as_ref()
            .map_or(PerAxis::default(), |r| r.instrument)
    }

    /// What the active assists do, for the screen.
    pub fn assist_label(&self) -> Option<String> {
        let a = &self.settings.assists;
        let mut parts = Vec::new();
        match self.assist {
            Some(Assist::Cruise { .. }) => {
                parts.push(format!("cruise {} mm/s", self.cruise_mm_s()))
            }
            Some(Assist::Spin { .. }) => parts.push(format!("spin {} deg/s", a.spin_deg_s)),
            Some(Assist::Step { .. }) => parts.push("step".to_string()),
            Some(Assist::GoTo { slot, .. }) => parts.push(format!("to position {}", slot + 1)),
            None => {}
        }
        if self.rotate_on_retract {
            parts.push(format!(
                "rotate on retract {} deg/s",
                a.rotate_on_retract_deg_s
            ));
        }
        if self.wiggle.is_some() {
            parts.push(format!(
                "wiggle {} deg {} Hz",
                a.wiggle_amplitude_deg, a.wiggle_frequency_hz
            ));
        }
        (!parts.is_empty()).then(|| parts.join(", "))
    }

    fn cruise_mm_s(&self) -> f64 {
        self.settings.assists.cruise_mm_s.min(self.limits().trans)
    }

    /// Ends the assists that generate motion (and their motion).
    fn cancel_assist(&mut self, now_s: f64, why: &str) {
        if self.assist.take().is_some() {
            self.jog.stop_all(now_s);
            self.log(now_s, Severity::Info, format!("assist cancelled: {why}"));
        }
    }

    /// Ends the assists that add rotation.
    fn cancel_modifiers(&mut self, now_s: f64, why: &str) {
        if self.rotate_on_retract || self.wiggle.is_some() {
            self.rotate_on_retract = false;
            self.wiggle = None;
            self.log(
                now_s,
                Severity::Info,
                format!("rotation assist cancelled: {why}"),
            );
        }
    }

    pub fn speed_name(&self) -> String {
        match self
            .settings
            .presets_pct
            .iter()
            .position(|&p| (p - self.speed_pct).abs() < 1e-9)
        {
            Some(i) => format!("P{} {:.0}%", i + 1, self.speed_pct),
            None => format!("{:.0}%", self.speed_pct),
        }
    }

    /// What the gamepad commands now, axis units per second.
    pub fn pad_velocity(&self, now_s: f64) -> PerAxis<f64> {
        if self.pad_support != PadSupport::On {
            return PerAxis::new(0.0, 0.0);
        }
        let f = self.pads.command(now_s);
        let speed = self.speed();
        PerAxis::new(f.trans * speed.trans, f.rot * speed.rot)
    }

    /// The command for the control loop at `now_s`: the gamepad's while it
    /// commands motion, else the keyboard's.
    pub fn command(&self, now_s: f64) -> OperatorCommand {
        let halt = self.estop || self.hold || self.stopped || self.quitting.is_some();
        let mut jog = if self.pad_moving {
            let v = self.pad_velocity(now_s);
            v.map(|_, v| AxisJog {
                velocity: v,
                until_s: now_s + PAD_DEADLINE_S,
                since_s: self.pad_since_s,
                exact: false,
            })
        } else {
            self.jog.axes()
        };
        let a = &self.settings.assists;
        match self.assist {
            Some(Assist::Cruise { since_s }) => {
                jog.trans = AxisJog {
                    velocity: self.cruise_mm_s(),
                    until_s: now_s + PAD_DEADLINE_S,
                    since_s,
                    exact: false,
                };
            }
            Some(Assist::Spin { since_s }) => {
                let v = a.spin_deg_s.clamp(-self.limits().rot, self.limits().rot);
                jog.rot = AxisJog {
                    velocity: v,
                    until_s: now_s + PAD_DEADLINE_S,
                    since_s,
                    exact: false,
                };
            }
            _ => {}
        }
        let trans_v = if now_s < jog.trans.until_s {
            jog.trans.velocity
        } else {
            0.0
        };
        let rot_idle = now_s >= jog.rot.until_s || jog.rot.velocity == 0.0;
        if self.rotate_on_retract && trans_v < 0.0 && rot_idle {
            jog.rot = AxisJog {
                velocity: a.rotate_on_retract_deg_s,
                until_s: jog.trans.until_s,
                since_s: jog.trans.since_s,
                exact: false,
            };
        }
        let wiggle = match self.wiggle {
            Some(since_s) if trans_v > 0.0 && rot_idle => Some(Wiggle {
                amplitude_deg: a.wiggle_amplitude_deg,
                frequency_hz: a.wiggle_frequency_hz,
                since_s,
            }),
            _ => None,
        };
        OperatorCommand {
            jog,
            halt,
            issued_s: now_s,
            exchange: self.exchange.map_or(ExchangeRequest::None, |e| e.request),
            instrument: self.instrument,
            zero_seq: self.zero_seq,
            wiggle,
            arm_seq: self.arm_seq,
            inserted: self.inserted,
            // A quit prompt can lapse by itself, and only an operator's
            // action may arm the robot again: the quit itself disables (the
            // control thread's shutdown), the prompt does not.
            disable: self.estop || self.hold,
            reference: self.referencing.is_some(),
        }
    }

    /// Keeps the gamepad's motion state and the rule that keyboard and
    /// gamepad never command together.
    fn arbitrate(&mut self, now_s: f64) {
        if self.wiggle.is_some() {
            let c = self.command(now_s);
            let advancing = now_s < c.jog.trans.until_s && c.jog.trans.velocity > 0.0;
            if advancing && !self.wiggle_advancing {
                self.wiggle = Some(now_s);
            }
            self.wiggle_advancing = advancing;
        }
        let v = self.pad_velocity(now_s);
        let pad_cmd = v.trans != 0.0 || v.rot != 0.0;
        let keyboard_motion = self.jog.active(now_s) || self.assist.is_some();
        if pad_cmd && keyboard_motion {
            // Assists included: none of them may go on after this stop.
            self.stop_motion(now_s, "keyboard and gamepad at once");
            self.log(
                now_s,
                Severity::Warning,
                "keyboard and gamepad at once: motion stopped; centre the stick".into(),
            );
            return;
        }
        if pad_cmd && self.pending == Some(Pending::StartExchange) {
            self.pending = None;
            self.log(
                now_s,
                Severity::Info,
                "prompt cancelled: the gamepad commands motion".into(),
            );
        }
        if pad_cmd && !self.pad_moving {
            self.pad_since_s = now_s;
            self.stopped = false;
            self.cancel_assist(now_s, "gamepad motion");
            if v.rot != 0.0 {
                self.cancel_modifiers(now_s, "gamepad rotation");
            }
        }
        if !pad_cmd && self.pad_moving && !self.pads.alive(now_s) {
            self.log(
                now_s,
                Severity::Warning,
                "gamepad silent: motion stopped".into(),
            );
        }
        self.pad_moving = pad_cmd;
    }

    fn pad(&mut self, ev: PadEvent, now_s: f64) {
        let (action, notice) = self.pads.event(ev, now_s);
        if let Some(n) = notice {
            self.dirty = true;
            match n {
                PadNotice::Connected(name) => {
                    self.log(now_s, Severity::Info, format!("gamepad connected: {name}"))
                }
                PadNotice::Disconnected { name, moving } => {
                    let text = if moving {
                        format!("gamepad disconnected during motion: {name}; motion stopped")
                    } else {
                        format!("gamepad disconnected: {name}")
                    };
                    self.log(now_s, Severity::Warning, text);
                }
                PadNotice::Active(name) => {
                    self.log(now_s, Severity::Info, format!("gamepad active: {name}"))
                }
                PadNotice::WaitingForCentre => self.log(
                    now_s,
                    Severity::Warning,
                    "gamepad: centre the stick to enable motion".into(),
                ),
            }
        }
        if let Some(a) = action {
            self.dirty = true;
            match a {
                PadAction::EStop => self.key(Action::EStop, KeyKind::Press, now_s),
                PadAction::Reset => self.key(Action::Reset, KeyKind::Press, now_s),
                PadAction::Stop => self.key(Action::Stop, KeyKind::Press, now_s),
                PadAction::Hold => self.key(Action::Hold, KeyKind::Press, now_s),
                PadAction::SpeedPreset => self.key(Action::SpeedPreset, KeyKind::Press, now_s),
                PadAction::Step { translation, dir } => {
                    if !self.pads.enabled() {
                        self.log(
                            now_s,
                            Severity::Warning,
                            format!(
                                "gamepad step refused: hold {} to enable",
                                self.pads.mapping.enable
                            ),
                        );
                    } else if let Some(why) = self.motion_refusal() {
                        self.refuse(why, now_s);
                    } else {
                        let axis = if translation {
                            Axis::Translation
                        } else {
                            Axis::Rotation
                        };
                        self.stopped = false;
                        let speed = self.speed()[axis];
                        let step = self.step()[axis];
                        self.jog.step(axis, dir, speed, step, now_s);
                    }
                }
            }
            // Any stop ends the stick's motion until it is centred again.
            if matches!(a, PadAction::EStop | PadAction::Stop | PadAction::Hold) {
                self.pads.disarm();
            }
        }
        if self.pad_moving || self.pads.deflected() {
            self.dirty = true;
        }
    }

    fn motion_refusal(&self) -> Option<String> {
        if self.pending == Some(Pending::InsertedLength) {
            Some(format!(
                "state how far the instrument is inserted first (type mm, {})",
                self.keymap.label(Action::Confirm)
            ))
        } else if self.exchange.is_some() {
            Some("instrument exchange in progress".to_string())
        } else if self.referencing.is_some() {
            Some("referencing the carts".to_string())
        } else if self.unreferenced() && !self.estop && !self.hold {
            Some(format!(
                "the carts are not referenced: press {} to reference them",
                self.keymap.label(Action::Reference)
            ))
        } else if self.estop {
            Some(format!(
                "E-STOP is latched: press {} to reset",
                self.keymap.label(Action::Reset)
            ))
        } else if self.hold {
            Some(format!(
                "HOLD: press {} to resume",
                self.keymap.label(Action::Hold)
            ))
        } else if self.quitting.is_some() {
            Some("quitting".to_string())
        } else if let Some((cols, rows)) = self.too_small() {
            Some(format!(
                "the terminal is too small to show the robot ({cols}x{rows}, need {}x{})",
                super::view::MIN_WIDTH,
                super::view::MIN_HEIGHT
            ))
        } else {
            None
        }
    }

    /// Enter or `n` during an exchange: both lead to clamping, the safe
    /// direction, so they are taken whatever stop is in force. A stop key or
    /// a reset E-STOP is lifted by them (they are the operator's way on);
    /// under HOLD or a latched E-STOP the clamping waits for the resume.
    fn exchange_go_on(&mut self, now_s: f64) {
        let wait = if self.estop {
            Some(format!(
                "once E-STOP is reset ({})",
                self.keymap.label(Action::Reset)
            ))
        } else if self.hold {
            Some(format!(
                "once resumed from HOLD ({})",
                self.keymap.label(Action::Hold)
            ))
        } else {
            None
        };
        match wait {
            Some(when) => self.log(
                now_s,
                Severity::Warning,
                format!("exchange: the grippers clamp {when}"),
            ),
            None => self.stopped = false,
        }
    }

    /// No gripper holds the instrument: Some(false) as the telemetry says
    /// now, Some(true) as the last telemetry said (none at the moment).
    pub fn unheld(&self) -> Option<bool> {
        let none_clamped =
            |g: PerCart<GripState>| CartId::ALL.iter().all(|&c| g[c] != GripState::Clamped);
        match self.report.as_ref().and_then(|r| r.telemetry.as_ref()) {
            Some(tel) => {
                none_clamped(PerCart(CartId::ALL.map(|c| tel.carts[c].grip))).then_some(false)
            }
            None => self.last_grips.filter(|&g| none_clamped(g)).map(|_| true),
        }
    }

    /// The terminal's size while it is too small to show the console.
    pub fn too_small(&self) -> Option<(u16, u16)> {
        self.screen_size
            .filter(|&(c, r)| c < super::view::MIN_WIDTH || r < super::view::MIN_HEIGHT)
    }

    /// Whether an input read `age_s` ago is motion input too old to act on:
    /// a key that a stalled console (or a burst from a laggy link) would
    /// otherwise turn into fresh motion. Releases, stops and everything that
    /// is not a key are always taken in.
    pub fn stale_input(&self, msg: &Msg, age_s: f64) -> bool {
        let Msg::Input(Input::Key {
            code,
            modifiers,
            kind: KeyKind::Press | KeyKind::Repeat,
        }) = msg
        else {
            return false;
        };
        if age_s.is_nan() || age_s <= self.stale_input_s {
            return false;
        }
        !matches!(
            self.keymap.action(*code, *modifiers),
            Some(Action::EStop | Action::Stop | Action::Hold | Action::Quit)
        )
    }

    /// A stale input was dropped: said in the log (on the next tick, so a
    /// burst is one line; once a second at most).
    pub fn input_dropped(&mut self, _now_s: f64) {
        self.dropped_inputs += 1;
    }

    fn tell_dropped_inputs(&mut self, now_s: f64) {
        if self.dropped_inputs > 0 && now_s - self.last_drop_log_s >= 1.0 {
            let n = std::mem::take(&mut self.dropped_inputs);
            self.last_drop_log_s = now_s;
            self.log(
                now_s,
                Severity::Warning,
                format!(
                    "{n} key press{} older than {:.0} ms dropped: not turned into motion",
                    if n == 1 { "" } else { "es" },
                    self.stale_input_s * 1000.0
                ),
            );
        }
    }

    /// Whether the console should stop itself now (a job-control stop was
    /// asked and the robot is at rest, or a second has passed).
    pub fn take_suspend(&mut self, now_s: f64) -> bool {
        let Some(since) = self.suspend_asked else {
            return false;
        };
        let at_rest = self.report.as_ref().is_none_or(|r| r.at_rest);
        if at_rest || now_s - since > 1.0 {
            self.suspend_asked = None;
            self.suspended_self = true;
            return true;
        }
        false
    }

    /// Whether the terminal's modes must be set again.
    pub fn take_reenter(&mut self) -> bool {
        std::mem::take(&mut self.reenter)
    }

    /// Every motion to rest and the stick disarmed: the common part of all
    /// stops (keys, pad, signals, link faults, a screen too small).
    fn stop_motion(&mut self, now_s: f64, why: &str) {
        // A stop ends a referencing (the drive ends it too); the operator
        // starts it again.
        self.referencing = None;
        self.cancel_assist(now_s, why);
        self.cancel_modifiers(now_s, why);
        self.jog.stop_all(now_s);
        self.pads.disarm();
        self.pad_moving = false;
    }

    fn signal(&mut self, sig: Signal, now_s: f64) {
        match sig {
            Signal::Tstp => {
                self.stop_motion(now_s, sig.name());
                self.hold = true;
                self.suspend_asked = Some(now_s);
                self.log(
                    now_s,
                    Severity::Warning,
                    format!("{}: HOLD, axes to rest, grips kept; suspending", sig.name()),
                );
            }
            Signal::Cont => {
                self.stop_motion(now_s, sig.name());
                self.hold = true;
                if !std::mem::take(&mut self.suspended_self) {
                    self.reenter = true;
                }
                self.log(
                    now_s,
                    Severity::Warning,
                    format!(
                        "continued: HOLD until {} resumes",
                        self.keymap.label(Action::Hold)
                    ),
                );
            }
            _ => {
                self.stop_motion(now_s, sig.name());
                if self.ended_by.is_none() {
                    self.ended_by = Some(sig);
                    self.ended_in_exchange = self.exchange.is_some();
                    let text = if self.ended_in_exchange {
                        format!(
                            "{}: axes to rest, then the console ends; the exchange stays open, grippers as they are",
                            sig.name()
                        )
                    } else {
                        format!(
                            "{}: axes to rest, grips kept, then the console ends",
                            sig.name()
                        )
                    };
                    self.log(now_s, Severity::Fault, text);
                }
                if self.quitting.is_none() {
                    self.quitting = Some(now_s);
                }
            }
        }
    }

    fn refuse(&mut self, why: String, now_s: f64) {
        // Once a second at most, however fast the key repeats.
        if now_s - self.last_refusal_s > 1.0 {
            self.last_refusal_s = now_s;
            self.log(now_s, Severity::Warning, format!("motion refused: {why}"));
        }
    }

    /// The event log line of a trial event.
    fn trial_logged(&mut self, e: &TrialEvent) {
        let text = match &e.kind {
            TrialKind::Started {
                number,
                target,
                method,
                time_limit_s,
            } => format!(
                "trial {number} started: {target}, {}, limit {time_limit_s:.0} s",
                method.as_str()
            ),
            TrialKind::BranchInsertion { number, count } => {
                format!("trial {number}: unintended branch insertion {count}")
            }
            TrialKind::Ended {
                number,
                target,
                outcome,
                duration_s,
                branch_insertions,
                ..
            } => format!(
                "trial {number} {}: {target} in {duration_s:.1} s, {branch_insertions} branch insertions",
                match outcome {
                    Outcome::Success => "reached the target",
                    Outcome::Failure => "failed",
                    Outcome::TimeLimit => "failed: time limit",
                }
            ),
        };
        self.log(e.time_s, Severity::Info, text);
    }

    /// The prompt waiting for the operator, in full.
    pub fn prompt_text(&self) -> Option<String> {
        let p = self.pending?;
        Some(match p {
            Pending::TrialTarget => {
                let targets: Vec<String> = self
                    .trials
                    .targets
                    .iter()
                    .enumerate()
                    .map(|(i, t)| format!("{} {t}", i + 1))
                    .collect();
                format!(
                    "Trial target: {} ({}; {} switches)",
                    targets.join(", "),
                    self.trials.method.as_str(),
                    self.keymap.label(Action::Trial)
                )
            }
            Pending::InsertedLength => format!(
                "{}: inserted {}_ mm past the grippers? {} confirms (alone: 0)",
                self.profile().name,
                self.length_typed,
                self.keymap.label(Action::Confirm)
            ),
            other => other.prompt().to_string(),
        })
    }

    /// A key while the inserted length is asked for: digits and a point
    /// build it, Backspace takes one back, Enter confirms; nothing else
    /// drops the question (stops still stop).
    fn length_key(&mut self, code: KeyCode, action: Option<Action>, now_s: f64) {
        match code {
            KeyCode::Char(c @ ('0'..='9' | '.')) if self.length_typed.len() < 8 => {
                self.length_typed.push(c);
                self.dirty = true;
            }
            KeyCode::Backspace => {
                self.length_typed.pop();
                self.dirty = true;
            }
            _ if action == Some(Action::Confirm) => {
                let typed = self.length_typed.trim();
                let value = if typed.is_empty() {
                    Some(0.0)
                } else {
                    typed.parse::<f64>().ok().filter(|v| v.is_finite())
                };
                let max = self.profile().max_travel_mm().unwrap_or(f64::INFINITY);
                match value {
                    Some(v) if (0.0..=max).contains(&v) => {
                        self.pending = None;
                        self.inserted = (self.inserted.0 + 1, v);
                        let name = self.profile().name.clone();
                        self.log(
                            now_s,
                            Severity::Info,
                            format!(
                                "{name}: inserted {v:.1} mm past the grippers; its length stops count from there"
                            ),
                        );
                    }
                    _ => {
                        self.log(
                            now_s,
                            Severity::Warning,
                            format!(
                                "inserted length {typed:?}: must be a number of mm from 0 to {max:.0}"
                            ),
                        );
                        self.length_typed.clear();
                    }
                }
            }
            // Leaving, or reading the keys, needs no answer first.
            _ if matches!(action, Some(Action::Quit | Action::Help)) => {
                if let Some(action) = action {
                    self.key(action, KeyKind::Press, now_s);
                }
            }
            _ => {
                if let Some(why) = self.motion_refusal() {
                    self.refuse(why, now_s);
                }
            }
        }
    }

    fn log(&mut self, time_s: f64, severity: Severity, text: String) {
        if self.log.len() == LOG_LINES {
            self.log.pop_front();
        }
        self.log.push_back(LogEntry {
            time_s,
            severity,
            text,
        });
        self.log_total += 1;
        self.dirty = true;
    }

    pub fn update(&mut self, msg: Msg, now_s: f64) {
        self.now_s = now_s;
        self.update_inner(msg, now_s);
        self.arbitrate(now_s);
    }

    fn update_inner(&mut self, msg: Msg, now_s: f64) {
        match msg {
            Msg::Input(input) => {
                self.dirty = true;
                self.input(input, now_s);
            }
            Msg::Control(report) => self.control(*report, now_s),
            Msg::Pad(ev) => self.pad(ev, now_s),
            Msg::RecordingProblem(why) => {
                // Not a fault of the robot: motion is unaffected.
                self.log(now_s, Severity::Warning, format!("recording: {why}"));
            }
            Msg::PadUnavailable(why) => {
                self.log(
                    now_s,
                    Severity::Warning,
                    format!("gamepads unavailable: {why}"),
                );
                self.pad_support = PadSupport::Unavailable(why);
            }
            Msg::Tick => {
                self.tell_dropped_inputs(now_s);
                let speed = self.speed();
                if matches!(self.assist, Some(Assist::Step { .. } | Assist::GoTo { .. })) {
                    self.land(now_s);
                } else {
                    self.jog.refresh(speed, now_s);
                }
                if let Some(since) = self.quitting {
                    if now_s - since > QUIT_TIMEOUT_S {
                        self.quit_done = true;
                    }
                }
                if self.jog.active(now_s) {
                    self.dirty = true;
                }
                if let Some(e) = self.trials.check_limit(now_s).cloned() {
                    self.trial_logged(&e);
                }
                if self.trials.active.is_some() {
                    // The trial clock on screen.
                    self.dirty = true;
                }
            }
        }
    }

    fn input(&mut self, input: Input, now_s: f64) {
        match input {
            Input::Resize => {}
            Input::Size { cols, rows } => {
                self.screen_size = Some((cols, rows));
                if self.too_small().is_some() && (self.moving() || self.assist.is_some()) {
                    self.stop_motion(now_s, "terminal too small");
                    self.stopped = true;
                    self.log(
                        now_s,
                        Severity::Warning,
                        format!("terminal too small ({cols}x{rows}): motion stopped"),
                    );
                }
            }
            Input::EStop => self.key(Action::EStop, KeyKind::Press, now_s),
            Input::Lost => {
                // A key held down could have lost its release: nothing that
                // input started goes on.
                self.stop_motion(now_s, "input lost");
                self.stopped = true;
                self.log(
                    now_s,
                    Severity::Warning,
                    "terminal input lost while the console was behind: motion stopped".into(),
                );
            }
            Input::Signal(sig) => self.signal(sig, now_s),
            Input::Focus(focused) => {
                self.focused = focused;
                if !focused && (self.jog.active(now_s) || self.assist.is_some() || self.pad_moving)
                {
                    self.stop_motion(now_s, "focus lost");
                    self.log(
                        now_s,
                        Severity::Warning,
                        "focus lost: motion stopped".into(),
                    );
                } else if !focused {
                    self.jog.stop_all(now_s);
                }
            }
            Input::Key {
                code,
                modifiers,
                kind,
            } => {
                let action = self.keymap.action(code, modifiers);
                // A stop is a stop whatever a prompt waits for.
                let stop = matches!(action, Some(Action::EStop | Action::Stop | Action::Hold));
                if stop && kind == KeyKind::Press {
                    // The inserted length stays asked for: it must be known.
                    if self.pending != Some(Pending::InsertedLength)
                        && self.pending.take().is_some()
                    {
                        self.log(now_s, Severity::Info, "prompt cancelled".into());
                    }
                    if let Some(action) = action {
                        self.key(action, kind, now_s);
                    }
                    return;
                }
                if self.pending == Some(Pending::InsertedLength) {
                    if kind == KeyKind::Press {
                        self.length_key(code, action, now_s);
                    }
                    return;
                }
                if kind == KeyKind::Press && !modifiers.contains(KeyModifiers::SHIFT) {
                    if let KeyCode::Char(c @ '1'..='9') = code {
                        if self.digit(c as usize - '1' as usize, now_s) {
                            return;
                        }
                    }
                }
                // A prompt waits for its answer; any other key drops it (and
                // still does what it does: E-STOP always works).
                if let (Some(p), KeyKind::Press) = (self.pending, kind) {
                    if p == Pending::TrialTarget && action == Some(Action::Trial) {
                        self.trials.method = self.trials.method.other();
                        return;
                    }
                    if action == Some(Action::Confirm) {
                        self.pending = None;
                        self.confirm(p, now_s);
                        return;
                    }
                    self.pending = None;
                    self.log(now_s, Severity::Info, "prompt cancelled".into());
                }
                let Some(action) = action else { return };
                self.key(action, kind, now_s);
            }
        }
    }

    /// A digit: a slot for a pending mark or go-to, or a profile during an
    /// exchange. True if it was used.
    fn digit(&mut self, i: usize, now_s: f64) -> bool {
        match self.pending {
            Some(Pending::Mark) if i < SLOTS => {
                self.pending = None;
                let at = self.position();
                self.stored[self.instrument][i] = Some(at);
                self.log(
                    now_s,
                    Severity::Info,
                    format!(
                        "position {} marked: depth {:+.2} mm, angle {:+.1} deg",
                        i + 1,
                        at.trans,
                        at.rot
                    ),
                );
                return true;
            }
            Some(Pending::GoTo) if i < SLOTS => {
                self.pending = None;
                self.go_to(i, now_s);
                return true;
            }
            Some(Pending::TrialTarget) if i < self.trials.targets.len() => {
                self.pending = None;
                if let Some(e) = self.trials.start(i, now_s).cloned() {
                    self.trial_logged(&e);
                }
                return true;
            }
            _ => {}
        }
        if let Some(e) = &mut self.exchange {
            if i < self.settings.profiles.len() && e.request == ExchangeRequest::Open {
                e.selected = i;
                let name = self.settings.profiles[i].name.clone();
                self.log(now_s, Severity::Info, format!("exchange: {name} selected"));
                return true;
            }
        }
        false
    }

    /// A step or return whose motion is done: at rest, a residual beyond
    /// `LANDING` gets a correction step (the drive may have slowed the
    /// instrument on the way), at most three times.
    fn land(&mut self, now_s: f64) {
        let (target, tries) = match self.assist {
            Some(Assist::Step { target, tries }) | Some(Assist::GoTo { target, tries, .. }) => {
                (target, tries)
            }
            _ => return,
        };
        // Settled: the instrument at rest, no handover under way and nothing
        // slowed, for a while (the control loop extends a step the drive had
        // to slow, past the model's own deadline).
        let settled_now = !self.jog.active(now_s)
            && self.report.as_ref().is_some_and(|r| {
                r.instrument_velocity.trans == 0.0
                    && r.instrument_velocity.rot == 0.0
                    && r.drive
                        .is_some_and(|d| d.phase == Phase::Normal && !d.fell_short())
            });
        if !settled_now {
            self.settled_since = None;
            return;
        }
        let since = *self.settled_since.get_or_insert(now_s);
        if now_s - since < 0.15 {
            return;
        }
        self.settled_since = None;
        let here = self.position();
        let residual = target.map(|a, t| t.map(|t| t - here[a]).filter(|r| r.abs() > LANDING[a]));
        if residual.trans.is_none() && residual.rot.is_none() {
            self.assist = None;
            return;
        }
        if tries >= 3 {
            self.assist = None;
            self.log(
                now_s,
                Severity::Warning,
                format!(
                    "assist: {:.3} mm / {:.2} deg short of the target",
                    residual.trans.unwrap_or(0.0),
                    residual.rot.unwrap_or(0.0)
                ),
            );
            return;
        }
        // A correction is for the last hundredths that braking left over,
        // never a second journey: more than a step is left as it is.
        let step = self.step();
        if let Some(axis) = Axis::ALL
            .into_iter()
            .find(|&a| residual[a].is_some_and(|r| r.abs() > step[a]))
        {
            self.assist = None;
            self.log(
                now_s,
                Severity::Warning,
                format!(
                    "assist: {:+.3} {} short of the target; not corrected (more than a step)",
                    residual[axis].unwrap_or(0.0),
                    axis.unit()
                ),
            );
            return;
        }
        for axis in Axis::ALL {
            if let Some(r) = residual[axis] {
                let slow = self.speed()[axis].min(self.limits()[axis] * 0.1);
                self.jog.step(axis, r.signum(), slow, r.abs(), now_s);
            }
        }
        match &mut self.assist {
            Some(Assist::Step { tries, .. }) | Some(Assist::GoTo { tries, .. }) => *tries += 1,
            _ => {}
        }
    }

    fn go_to(&mut self, slot: usize, now_s: f64) {
        let Some(target) = self.stored[self.instrument][slot] else {
            self.log(
                now_s,
                Severity::Warning,
                format!("position {} is not marked", slot + 1),
            );
            return;
        };
        if let Some(why) = self.motion_refusal() {
            self.refuse(why, now_s);
            return;
        }
        if self.pad_moving {
            self.stop_motion(now_s, "keyboard and gamepad at once");
            self.log(
                now_s,
                Severity::Warning,
                "keyboard and gamepad at once: motion stopped; centre the stick".into(),
            );
            return;
        }
        self.cancel_assist(now_s, "new assist");
        let here = self.position();
        let speed = PerAxis::new(
            self.settings.assists.return_mm_s.min(self.limits().trans),
            self.settings.assists.return_deg_s.min(self.limits().rot),
        );
        for axis in Axis::ALL {
            let d = target[axis] - here[axis];
            if d.abs() > 1e-6 {
                self.jog.step(axis, d.signum(), speed[axis], d.abs(), now_s);
            }
        }
        self.stopped = false;
        self.assist = Some(Assist::GoTo {
            slot,
            target: target.map(|_, x| Some(x)),
            tries: 0,
        });
        self.log(
            now_s,
            Severity::Info,
            format!(
                "returning to position {}: depth {:+.2} mm, angle {:+.1} deg ({:+.2} mm, {:+.1} deg from here)",
                slot + 1,
                target.trans,
                target.rot,
                target.trans - here.trans,
                target.rot - here.rot
            ),
        );
    }

    fn confirm(&mut self, p: Pending, now_s: f64) {
        match p {
            Pending::Reference => {
                if self.estop || self.hold || self.exchange.is_some() || !self.unreferenced() {
                    return;
                }
                self.stop_motion(now_s, "referencing");
                self.referencing = Some(None);
                self.log(
                    now_s,
                    Severity::Warning,
                    "REFERENCING: each cart in turn to its limit switches and home".into(),
                );
            }
            Pending::StartExchange => {
                // Checked again: the prompt may have waited while something
                // started or stopped.
                if let Some(why) = self.motion_refusal() {
                    self.refuse(why, now_s);
                    return;
                }
                if self.pad_moving || self.mode() != Mode::Ready {
                    self.log(
                        now_s,
                        Severity::Warning,
                        "exchange refused: only from rest".into(),
                    );
                    return;
                }
                self.jog.stop_all(now_s);
                self.cancel_assist(now_s, "exchange");
                self.cancel_modifiers(now_s, "exchange");
                self.exchange = Some(ExchangeUi {
                    started_s: now_s,
                    selected: self.instrument,
                    request: ExchangeRequest::Open,
                    cancelled: false,
                    phase: None,
                });
                self.stopped = false;
                self.log(
                    now_s,
                    Severity::Warning,
                    "EXCHANGE: carts to the loading pose, then both grippers open".into(),
                );
            }
            Pending::Zero => {
                self.zero_seq += 1;
                // Marks keep pointing at the same places: shifted into the
                // new frame, where here is 0.
                let here = self.position();
                for m in self.stored[self.instrument].iter_mut().flatten() {
                    *m = m.zip(here).map(|_, (m, h)| m - h);
                }
                self.log(
                    now_s,
                    Severity::Info,
                    format!("{}: depth and angle zeroed here", self.profile().name),
                );
            }
            Pending::Mark | Pending::GoTo | Pending::TrialTarget | Pending::InsertedLength => {}
        }
    }

    fn motion_axis(action: Action) -> Option<(Axis, f64)> {
        match action {
            Action::Insert => Some((Axis::Translation, 1.0)),
            Action::Retract => Some((Axis::Translation, -1.0)),
            Action::RotatePositive => Some((Axis::Rotation, 1.0)),
            Action::RotateNegative => Some((Axis::Rotation, -1.0)),
            _ => None,
        }
    }

    fn key(&mut self, action: Action, kind: KeyKind, now_s: f64) {
        if let Some((axis, dir)) = Self::motion_axis(action) {
            if kind == KeyKind::Release {
                self.jog.release(axis, dir, now_s);
                return;
            }
            if let Some(why) = self.motion_refusal() {
                self.refuse(why, now_s);
                return;
            }
            // Operator motion input ends the assists that generate motion,
            // and rotation input those that add rotation.
            self.cancel_assist(now_s, "operator motion input");
            if axis == Axis::Rotation {
                self.cancel_modifiers(now_s, "operator rotation input");
            }
            self.stopped = false;
            let speed = self.speed()[axis];
            match kind {
                KeyKind::Repeat => self.jog.repeat(axis, dir, speed, now_s),
                _ => {
                    let step = self.step()[axis];
                    self.jog.press(axis, dir, speed, step, now_s)
                }
            }
            return;
        }
        // Other actions act on presses only; repeats of them are ignored.
        if kind != KeyKind::Press {
            return;
        }
        match action {
            Action::Stop => {
                self.stop_motion(now_s, "stop");
                self.stopped = true;
                self.log(
                    now_s,
                    Severity::Info,
                    "stop: motion to rest, grips kept".into(),
                );
            }
            Action::Hold => {
                if self.estop {
                    return;
                }
                if self.hold && self.link_fault {
                    let down = self
                        .report
                        .as_ref()
                        .and_then(|r| r.link_error.as_ref())
                        .is_some_and(|e| !matches!(e, crate::link::LinkError::Halted { .. }));
                    if down {
                        self.log(
                            now_s,
                            Severity::Warning,
                            "the link is still down: cannot re-arm".into(),
                        );
                        return;
                    }
                    self.link_fault = false;
                    self.arm_seq += 1;
                    self.rearmed_s = now_s;
                    self.log(now_s, Severity::Info, "re-armed".into());
                }
                self.hold = !self.hold;
                // Into HOLD and out of it: the stick must be centred again
                // before it commands anything.
                self.stop_motion(now_s, "hold");
                let text = if self.hold {
                    "HOLD: axes to rest, grips kept"
                } else {
                    "resumed from HOLD"
                };
                self.log(now_s, Severity::Info, text.into());
            }
            Action::EStop => {
                self.stop_motion(now_s, "E-STOP");
                if !self.estop {
                    self.estop = true;
                    self.log(
                        now_s,
                        Severity::Fault,
                        format!(
                            "E-STOP: controlled stop, grips kept; {} resets",
                            self.keymap.label(Action::Reset)
                        ),
                    );
                }
            }
            Action::Reset => {
                if self.estop {
                    self.pads.disarm();
                    self.estop = false;
                    // Halted until the next operator action, except an
                    // exchange already asked to clamp: that goes on, towards
                    // the safe state only.
                    let closing = self
                        .exchange
                        .is_some_and(|e| e.request == ExchangeRequest::Close);
                    self.stopped = !closing;
                    self.log(now_s, Severity::Info, "E-STOP reset: READY".into());
                }
            }
            Action::SpeedPreset => {
                let n = self.settings.presets_pct.len().max(1);
                self.preset = (self.preset + 1) % n;
                self.speed_pct = self
                    .settings
                    .presets_pct
                    .get(self.preset)
                    .copied()
                    .unwrap_or(25.0);
                let speed = self.speed();
                self.jog.refresh(speed, now_s);
            }
            Action::SpeedUp | Action::SpeedDown => {
                let step = if action == Action::SpeedUp {
                    self.settings.speed_step_pct
                } else {
                    -self.settings.speed_step_pct
                };
                self.speed_pct = (self.speed_pct + step).clamp(1.0, 100.0);
                let speed = self.speed();
                self.jog.refresh(speed, now_s);
            }
            Action::Help => self.help = !self.help,
            Action::Quit => {
                if self.exchange.is_some() {
                    // Quitting now would leave the instrument unheld.
                    self.log(
                        now_s,
                        Severity::Warning,
                        format!(
                            "quit refused: an instrument exchange is open; finish it ({}) or cancel it ({}) first",
                            self.keymap.label(Action::Confirm),
                            self.keymap.label(Action::Cancel)
                        ),
                    );
                } else if self.quitting.is_none() {
                    self.jog.stop_all(now_s);
                    self.quitting = Some(now_s);
                    self.log(now_s, Severity::Info, "quit: stopping motion".into());
                }
            }
            Action::Exchange => {
                if self.exchange.is_some() {
                    return;
                }
                if let Some(why) = self.motion_refusal() {
                    self.refuse(why, now_s);
                } else if self.mode() != Mode::Ready {
                    self.log(
                        now_s,
                        Severity::Warning,
                        "exchange refused: only from rest".into(),
                    );
                } else {
                    self.pending = Some(Pending::StartExchange);
                }
            }
            Action::Reference => {
                if self.referencing.is_some() {
                    return;
                }
                if !self.unreferenced() {
                    self.log(now_s, Severity::Info, "the carts are referenced".into());
                } else if self.estop || self.hold || self.exchange.is_some() {
                    self.log(
                        now_s,
                        Severity::Warning,
                        "referencing refused: end the stop first".into(),
                    );
                } else {
                    self.pending = Some(Pending::Reference);
                }
            }
            Action::Confirm => {
                if self.exchange.is_some() {
                    self.exchange_go_on(now_s);
                }
                if let Some(e) = &mut self.exchange {
                    if e.request == ExchangeRequest::Open && e.phase == Some(ExchangePhase::Free) {
                        e.request = ExchangeRequest::Close;
                        self.instrument = e.selected;
                        let name = self.settings.profiles[e.selected].name.clone();
                        self.log(now_s, Severity::Info, format!("exchange: clamping {name}"));
                    } else if e.request == ExchangeRequest::Open {
                        self.log(
                            now_s,
                            Severity::Warning,
                            "exchange: wait until both grippers are open".into(),
                        );
                    }
                }
            }
            Action::Cancel => {
                if self.exchange.is_some() {
                    self.exchange_go_on(now_s);
                }
                if let Some(e) = &mut self.exchange {
                    if e.request == ExchangeRequest::Open {
                        e.request = ExchangeRequest::Close;
                        e.cancelled = true;
                        self.log(
                            now_s,
                            Severity::Info,
                            "exchange cancelled: clamping again".into(),
                        );
                    }
                }
            }
            Action::Zero => {
                if self.exchange.is_none() {
                    self.pending = Some(Pending::Zero);
                }
            }
            Action::Mark => self.pending = Some(Pending::Mark),
            Action::GoTo => self.pending = Some(Pending::GoTo),
            Action::Trial => match &self.trials.active {
                None => self.pending = Some(Pending::TrialTarget),
                Some(a) => {
                    let text = format!(
                        "trial {} runs: {} to end it as reached, {} as failed",
                        a.number,
                        self.keymap.label(Action::TrialSuccess),
                        self.keymap.label(Action::TrialFailure)
                    );
                    self.log(now_s, Severity::Info, text);
                }
            },
            Action::Branch | Action::TrialSuccess | Action::TrialFailure => {
                let event = match action {
                    Action::Branch => self.trials.branch(now_s),
                    Action::TrialSuccess => self.trials.end(Outcome::Success, now_s),
                    _ => self.trials.end(Outcome::Failure, now_s),
                }
                .cloned();
                match event {
                    Some(e) => self.trial_logged(&e),
                    None => {
                        let text = format!(
                            "no trial runs: {} starts one",
                            self.keymap.label(Action::Trial)
                        );
                        self.log(now_s, Severity::Warning, text);
                    }
                }
            }
            Action::Cruise
            | Action::Spin
            | Action::StepIn
            | Action::StepOut
            | Action::StepRotatePositive
            | Action::StepRotateNegative => {
                let toggling_off = matches!(
                    (action, self.assist),
                    (Action::Cruise, Some(Assist::Cruise { .. }))
                        | (Action::Spin, Some(Assist::Spin { .. }))
                );
                self.cancel_assist(now_s, "new assist");
                if toggling_off {
                    return;
                }
                if self.pad_moving {
                    // The stick commands motion: keyboard and gamepad never
                    // command together, an assist no more than a key.
                    self.stop_motion(now_s, "keyboard and gamepad at once");
                    self.log(
                        now_s,
                        Severity::Warning,
                        "keyboard and gamepad at once: motion stopped; centre the stick".into(),
                    );
                    return;
                }
                if let Some(why) = self.motion_refusal() {
                    self.refuse(why, now_s);
                    return;
                }
                self.stopped = false;
                let a = self.settings.assists.clone();
                self.assist = Some(match action {
                    Action::Cruise => Assist::Cruise { since_s: now_s },
                    Action::Spin => {
                        self.cancel_modifiers(now_s, "spin");
                        Assist::Spin { since_s: now_s }
                    }
                    _ => {
                        let (axis, dir, dist) = match action {
                            Action::StepIn => (Axis::Translation, 1.0, a.step_mm),
                            Action::StepOut => (Axis::Translation, -1.0, a.step_mm),
                            Action::StepRotatePositive => (Axis::Rotation, 1.0, a.step_deg),
                            _ => (Axis::Rotation, -1.0, a.step_deg),
                        };
                        let speed = self.speed()[axis];
                        self.jog.step(axis, dir, speed, dist, now_s);
                        let mut target = PerAxis::new(None, None);
                        target[axis] = Some(self.position()[axis] + dir * dist);
                        Assist::Step { target, tries: 0 }
                    }
                });
                if let Some(label) = self.assist_label() {
                    self.log(now_s, Severity::Info, format!("assist: {label}"));
                }
            }
            Action::RotateOnRetract => {
                self.rotate_on_retract = !self.rotate_on_retract;
                let s = if self.rotate_on_retract { "on" } else { "off" };
                self.log(now_s, Severity::Info, format!("rotate on retract {s}"));
            }
            Action::Wiggle => {
                self.wiggle = if self.wiggle.is_some() {
                    None
                } else {
                    Some(now_s)
                };
                let s = if self.wiggle.is_some() { "on" } else { "off" };
                self.log(now_s, Severity::Info, format!("wiggle {s}"));
            }
            Action::Insert | Action::Retract | Action::RotatePositive | Action::RotateNegative => {}
        }
    }

    fn control(&mut self, r: ControlReport, now_s: f64) {
        let t = r.time_s;
        if let (Some(shown), Some(d)) = (self.referencing, &r.drive) {
            if d.reference != shown && d.reference.is_some() {
                let phase = d.reference.map(|p| p.describe()).unwrap_or_default();
                self.log(t, Severity::Info, format!("referencing: {phase}"));
                self.referencing = Some(d.reference);
            } else if d.reference.is_none() && shown.is_some() {
                // The drive ended it: done, or a stop.
                self.referencing = None;
                if d.unreferenced {
                    self.log(t, Severity::Warning, "referencing ended unfinished".into());
                } else {
                    self.log(t, Severity::Info, "carts referenced: READY".into());
                }
            }
        }
        if let Some(d) = &r.drive {
            if d.handover {
                self.log(
                    t,
                    Severity::Info,
                    format!("handover: cart {} leads", d.leader),
                );
                self.handover_marks.push_back((t, r.instrument));
            }
            let short = d.fell_short();
            if short && !self.last_short {
                self.log(
                    t,
                    Severity::Warning,
                    "stroke ran short: instrument slowed".into(),
                );
            }
            self.last_short = short;
        }
        if let Some(tel) = &r.telemetry {
            let grips = PerCart(CartId::ALL.map(|c| tel.carts[c].grip));
            if let Some(prev) = self.last_grips {
                for c in CartId::ALL {
                    if grips[c] != prev[c] {
                        self.log(t, Severity::Info, format!("cart {c} {}", grips[c].label()));
                    }
                }
            }
            self.last_grips = Some(grips);
        }
        for f in &r.faults {
            self.fault_count += 1;
            // A fault is a stop like any other: the robot is held (grips
            // kept) until the operator has looked and resumes.
            if self.hold {
                self.log(t, Severity::Fault, format!("fault: {f}"));
            } else {
                self.hold = true;
                self.stop_motion(now_s, "fault");
                let key = self.keymap.label(Action::Hold);
                self.log(
                    t,
                    Severity::Fault,
                    format!("fault: {f}: HOLD; {key} resumes"),
                );
            }
        }
        if r.stale_command && !self.last_stale {
            // A stop like any other: nothing that generates motion (an assist,
            // a correction) resumes by itself when the console comes back.
            let had_assist = self.assist.is_some();
            self.stop_motion(now_s, "operator input stale");
            self.stopped = true;
            self.log(
                t,
                Severity::Warning,
                if had_assist {
                    "operator input stale: halted; assists ended".into()
                } else {
                    "operator input stale: halted".into()
                },
            );
        }
        self.last_stale = r.stale_command;
        // A stale link's age grows every step; any other change of error
        // (a watchdog trip, then a restart) is news.
        let error_key = r.link_error.as_ref().map(|e| match e {
            crate::link::LinkError::Stale { .. } => "stale".to_string(),
            crate::link::LinkError::Late { .. } => "late".to_string(),
            e => e.to_string(),
        });
        // Reports computed before a re-arm reached the control loop still
        // carry the fault it cleared.
        let before_rearm = t < self.rearmed_s + 2.0 * self.settings.control_period_s;
        match &r.link_error {
            Some(e) if !(before_rearm || self.hold && self.link_fault) => {
                // HOLD until the operator re-arms: motion never resumes by
                // itself; and a fault still there after a re-arm holds again.
                self.hold = true;
                self.link_fault = true;
                self.stop_motion(now_s, "link fault");
                let key = self.keymap.label(Action::Hold);
                self.log(
                    t,
                    Severity::Fault,
                    format!("{e}: HOLD; {key} re-arms once the link is back"),
                );
            }
            Some(e) if self.last_link_error.is_some() && error_key != self.last_link_error => {
                self.log(t, Severity::Fault, format!("{e}"));
            }
            None if self.last_link_error.is_some() => {
                self.log(t, Severity::Info, "link back".into())
            }
            _ => {}
        }
        self.last_link_error = error_key;

        if self
            .history
            .back()
            .is_none_or(|s| t - s.time_s >= CHART_SAMPLE_S)
        {
            self.history.push_back(ChartSample {
                time_s: t,
                ideal: r.ideal,
                actual: r.instrument,
            });
        }
        while self
            .history
            .front()
            .is_some_and(|s| s.time_s < t - CHART_WINDOW_S)
        {
            self.history.pop_front();
        }
        while self
            .handover_marks
            .front()
            .is_some_and(|&(h, _)| h < t - CHART_WINDOW_S)
        {
            self.handover_marks.pop_front();
        }
        if let Some(e) = &mut self.exchange {
            if r.exchange != e.phase {
                if let Some(p) = r.exchange {
                    if p != ExchangePhase::Done {
                        let text = format!("exchange: {}", p.describe());
                        e.phase = Some(p);
                        let sev = if p.instrument_free() {
                            Severity::Warning
                        } else {
                            Severity::Info
                        };
                        self.log(t, sev, text);
                    }
                }
            }
            let e = self.exchange.unwrap_or_else(|| unreachable!());
            // Only the drive says an exchange is over: a report without
            // telemetry (the drive not stepped) says nothing of it.
            let finished =
                e.request == ExchangeRequest::Close && r.exchange == Some(ExchangePhase::Done);
            if finished {
                let took = t - e.started_s;
                let text = if e.cancelled {
                    format!(
                        "exchange cancelled after {took:.1} s: {} clamped again",
                        self.profile().name
                    )
                } else {
                    format!(
                        "exchange done in {took:.1} s: {} loaded",
                        self.profile().name
                    )
                };
                self.exchange = None;
                self.stopped = true;
                self.log(t, Severity::Info, text);
                if !e.cancelled {
                    // The chart is the loaded instrument's: the next one's
                    // depth and angle count afresh, not as a drop.
                    self.history.clear();
                    self.handover_marks.clear();
                }
                // Its length stops need to know where its tip is.
                if !e.cancelled && self.profile().max_travel_mm().is_some() {
                    self.length_typed.clear();
                    self.pending = Some(Pending::InsertedLength);
                }
            }
        }
        // At rest, or nothing more to stop: the link is gone (the
        // firmware's watchdog holds the robot).
        if self.quitting.is_some() && (r.at_rest || r.link_error.is_some()) {
            self.quit_done = true;
        }
        if self.visible_change(&r) || now_s - self.last_stats_s >= STATS_REFRESH_S {
            self.last_stats_s = now_s;
            self.dirty = true;
        }
        self.report = Some(r);
    }

    /// Whether a new report changes what the screen shows.
    fn visible_change(&self, new: &ControlReport) -> bool {
        let Some(old) = &self.report else { return true };
        let counts = |h: Option<crate::link::LinkHealth>| {
            h.map(|h| (h.lost_frames, h.bad_frames_in, h.bad_frames_out))
        };
        if counts(old.link_health) != counts(new.link_health) {
            return true;
        }
        let moved = |a: f64, b: f64| (a - b).abs() >= 0.005;
        match (&old.telemetry, &new.telemetry) {
            (Some(o), Some(n)) => {
                CartId::ALL.iter().any(|&c| {
                    o.carts[c].grip != n.carts[c].grip
                        || Axis::ALL.iter().any(|&a| {
                            moved(o.carts[c].axes[a].position, n.carts[c].axes[a].position)
                                || moved(o.carts[c].axes[a].velocity, n.carts[c].axes[a].velocity)
                        })
                }) || old.drive.map(|d| (d.leader, d.phase))
                    != new.drive.map(|d| (d.leader, d.phase))
                    || Axis::ALL.iter().any(|&a| moved(old.ideal[a], new.ideal[a]))
            }
            (None, None) => false,
            _ => true,
        }
    }
}
