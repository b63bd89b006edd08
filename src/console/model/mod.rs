//! The console's one owned model, updated by messages. `update` is pure:
//! time comes with each message; the screen is drawn from the model alone.

mod assists;
mod chart;
mod intent;
mod keys;
mod log;
mod report;
mod stops;

use super::jog::{Jog, ReleaseMode};
pub use super::mode::Mode;
use super::theme::Theme;
use super::trial::{Outcome, TrialEvent, TrialKind, Trials};
use crate::config::{AssistsConfig, AxisParams, Config, InstrumentProfile, StrategyName};
use crate::control::Wiggle;
use crate::control::{AxisJog, ControlReport, OperatorCommand};
use crate::drive::{DriveParams, Phase};
use crate::drive::{ExchangePhase, ExchangeRequest};
use crate::input::keys::{Action, KeyMap};
use crate::input::pad::{PadAction, PadEvent, PadNotice, Pads};
pub use crate::input::{Input, KeyKind, Signal};
pub use crate::record::events::{LogEntry, Severity};
use crate::robot::{Axis, CartId, GripState, PerAxis, PerCart};
pub use chart::{CHART_WINDOW_S, Chart, ChartSample};
use crossterm::event::{KeyCode, KeyModifiers};
pub use log::EventLog;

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

/// The smallest terminal the screen is drawn in (columns, rows); a smaller
/// one shows a notice in its place.
pub const MIN_WIDTH: u16 = 80;
pub const MIN_HEIGHT: u16 = 24;

/// Positions the operator can store and return to.
pub const SLOTS: usize = 4;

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
    /// E-STOP, HOLD, a stop and a link fault: what holds the robot now.
    pub stops: stops::Stops,
    /// The signal that ended the session, if one did.
    pub ended_by: Option<Signal>,
    /// The session ended by a signal while an exchange had the grippers open.
    pub ended_in_exchange: bool,
    /// Job control: a stop asked by the shell, a continue.
    job: stops::JobControl,
    /// The terminal's size, once known.
    pub screen_size: Option<(u16, u16)>,
    /// What the operator has typed of the inserted length.
    pub length_typed: String,
    /// (sequence, mm): the latest inserted length stated, for the control
    /// loop (a new sequence sets the loaded instrument's travel).
    inserted: (u64, f64),
    /// Motion input that waited too long is dropped, and said so.
    stale: intent::StaleInput,
    pub quitting: Option<f64>,
    pub quit_done: bool,
    pub help: bool,
    pub focused: bool,
    pub report: Option<ControlReport>,
    /// The last seconds of depth and angle, for the chart.
    pub chart: Chart,
    pub log: EventLog,
    pub trials: Trials,
    pub fault_count: usize,
    pub pads: Pads,
    pub pad_support: PadSupport,
    /// The loaded instrument: index into the profiles.
    pub instrument: usize,
    zero_seq: u64,
    arm_seq: u64,
    /// Counts the resumes from HOLD (a robot node's HOLD ends on one).
    resume_seq: u64,
    pub pending: Option<Pending>,
    pub exchange: Option<ExchangeUi>,
    /// The operator confirmed referencing; the phase the drive last
    /// reported.
    pub referencing: Option<Option<crate::drive::ReferencePhase>>,
    /// The assists in force and the stored positions.
    pub assists: assists::Assists,
    /// The gamepad's motion now.
    pad_motion: intent::PadMotion,
    /// Something on screen changed since the last draw.
    pub dirty: bool,
    /// What the reports before showed: the log tells changes only.
    seen: report::Seen,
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
            stops: stops::Stops::default(),
            ended_by: None,
            ended_in_exchange: false,
            job: stops::JobControl::default(),
            screen_size: None,
            stale: intent::StaleInput::new(config.console.repeat_timeout_ms / 1000.0),
            length_typed: String::new(),
            inserted: (0, 0.0),
            quitting: None,
            quit_done: false,
            help: false,
            focused: true,
            report: None,
            chart: Chart::default(),
            log: EventLog::default(),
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
            resume_seq: 0,
            pending: None,
            exchange: None,
            referencing: None,
            assists: assists::Assists::new(config.instruments.len().max(1)),
            pad_support: if config.gamepad.enabled {
                PadSupport::On
            } else {
                PadSupport::Off
            },
            pad_motion: intent::PadMotion::default(),
            dirty: true,
            seen: report::Seen::default(),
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

    /// A console started on a robot that may hold an instrument already (a
    /// real one: the console may have been restarted mid-procedure) does
    /// not assume the tip is at the grippers: where the instrument has
    /// length stops, it asks, and nothing moves until the operator types
    /// the length (0 included).
    pub fn ask_inserted_length_at_start(&mut self) {
        if self.profile().max_travel_mm().is_some() {
            self.length_typed.clear();
            self.pending = Some(Pending::InsertedLength);
            let name = self.profile().name.clone();
            self.log(
                0.0,
                Severity::Warning,
                format!("{name}: how far is it inserted past the grippers? Type mm, then confirm"),
            );
        }
    }

    pub fn mode(&self) -> Mode {
        if self.stops.estop {
            Mode::EStop
        } else if self.stops.hold {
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
        } else if self.report.as_ref().is_none_or(|r| r.telemetry.is_none()) {
            Mode::Waiting
        } else if self.moving() {
            Mode::Run
        } else {
            Mode::Ready
        }
    }

    pub fn profile(&self) -> &InstrumentProfile {
        &self.settings.profiles[self.instrument.min(self.settings.profiles.len() - 1)]
    }

    /// The instrument's depth and angle as last reported.
    pub fn position(&self) -> PerAxis<f64> {
        self.report
            .as_ref()
            .map_or(PerAxis::default(), |r| r.instrument)
    }

    /// The terminal's size while it is too small to show the console.
    pub fn too_small(&self) -> Option<(u16, u16)> {
        self.screen_size
            .filter(|&(c, r)| c < MIN_WIDTH || r < MIN_HEIGHT)
    }

    fn log(&mut self, time_s: f64, severity: Severity, text: String) {
        self.log.push(time_s, severity, text);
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
                if matches!(
                    self.assists.active,
                    Some(Assist::Step { .. } | Assist::GoTo { .. })
                ) {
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
                if self.too_small().is_some() && (self.moving() || self.assists.active.is_some()) {
                    self.stop_motion(now_s, "terminal too small");
                    self.stops.stopped = true;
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
                self.stops.stopped = true;
                self.log(
                    now_s,
                    Severity::Warning,
                    "terminal input lost while the console was behind: motion stopped".into(),
                );
            }
            Input::Signal(sig) => self.signal(sig, now_s),
            Input::Focus(focused) => {
                self.focused = focused;
                if !focused
                    && (self.jog.active(now_s)
                        || self.assists.active.is_some()
                        || self.pad_motion.moving)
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
}
