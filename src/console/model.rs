//! The console's one owned model, updated by messages. `update` is pure:
//! time comes with each message; the screen is drawn from the model alone.

use super::jog::{Jog, ReleaseMode};
use super::keys::{Action, KeyMap};
use super::pad::{PadAction, PadEvent, PadNotice, Pads};
use super::theme::Theme;
use crate::config::{AxisParams, Config, StrategyName};
use crate::control::{AxisJog, ControlReport, OperatorCommand};
use crate::drive::{DriveParams, Phase};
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
}

impl Mode {
    pub fn label(self) -> &'static str {
        match self {
            Mode::Ready => "READY",
            Mode::Run => "RUN",
            Mode::Hold => "HOLD",
            Mode::EStop => "E-STOP",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyKind {
    Press,
    Repeat,
    Release,
}

/// Input from the operator's terminal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Input {
    Key {
        code: KeyCode,
        modifiers: KeyModifiers,
        kind: KeyKind,
    },
    Focus(bool),
    Resize,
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
    Control(Box<ControlReport>),
    /// Regular UI tick: refresh held keys, check time-outs.
    Tick,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Severity {
    Info,
    Warning,
    Fault,
}

#[derive(Clone, Debug, PartialEq)]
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
    pub step: PerAxis<f64>,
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
            step: PerAxis::new(c.console.jog_step_mm, c.console.jog_step_deg),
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
    pub quitting: Option<f64>,
    pub quit_done: bool,
    pub help: bool,
    pub focused: bool,
    pub report: Option<ControlReport>,
    pub history: VecDeque<ChartSample>,
    /// (time, depth mm, angle deg) of each handover on the chart.
    pub handover_marks: VecDeque<(f64, PerAxis<f64>)>,
    pub log: VecDeque<LogEntry>,
    pub fault_count: usize,
    pub pads: Pads,
    pub pad_support: PadSupport,
    /// When the gamepad's current motion began.
    pad_since_s: f64,
    pad_moving: bool,
    /// Something on screen changed since the last draw.
    pub dirty: bool,
    last_grips: Option<PerCart<GripState>>,
    last_stale: bool,
    last_link_error: bool,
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
            quitting: None,
            quit_done: false,
            help: false,
            focused: true,
            report: None,
            history: VecDeque::with_capacity(1024),
            handover_marks: VecDeque::new(),
            log: VecDeque::with_capacity(LOG_LINES),
            fault_count: 0,
            pads: Pads::new(mapping),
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
            last_link_error: false,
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
        } else if self.hold || self.quitting.is_some() {
            Mode::Hold
        } else if self.moving() {
            Mode::Run
        } else {
            Mode::Ready
        }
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
        self.settings
            .axes
            .map(|_, p| p.velocity_limit * self.speed_pct / 100.0)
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
        let jog = if self.pad_moving {
            let v = self.pad_velocity(now_s);
            v.map(|_, v| AxisJog {
                velocity: v,
                until_s: now_s + PAD_DEADLINE_S,
                since_s: self.pad_since_s,
            })
        } else {
            self.jog.axes()
        };
        OperatorCommand {
            jog,
            halt,
            issued_s: now_s,
        }
    }

    /// Keeps the gamepad's motion state and the rule that keyboard and
    /// gamepad never command together.
    fn arbitrate(&mut self, now_s: f64) {
        let v = self.pad_velocity(now_s);
        let pad_cmd = v.trans != 0.0 || v.rot != 0.0;
        if pad_cmd && self.jog.active(now_s) {
            self.jog.stop_all(now_s);
            self.pads.disarm();
            self.pad_moving = false;
            self.log(
                now_s,
                Severity::Warning,
                "keyboard and gamepad at once: motion stopped; centre the stick".into(),
            );
            return;
        }
        if pad_cmd && !self.pad_moving {
            self.pad_since_s = now_s;
            self.stopped = false;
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
                        self.jog
                            .step(axis, dir, speed, self.settings.step[axis], now_s);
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
        if self.estop {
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
        } else {
            None
        }
    }

    fn refuse(&mut self, why: String, now_s: f64) {
        // Once a second at most, however fast the key repeats.
        if now_s - self.last_refusal_s > 1.0 {
            self.last_refusal_s = now_s;
            self.log(now_s, Severity::Warning, format!("motion refused: {why}"));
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
            Msg::PadUnavailable(why) => {
                self.log(
                    now_s,
                    Severity::Warning,
                    format!("gamepads unavailable: {why}"),
                );
                self.pad_support = PadSupport::Unavailable(why);
            }
            Msg::Tick => {
                let speed = self.speed();
                self.jog.refresh(speed, now_s);
                if let Some(since) = self.quitting {
                    if now_s - since > QUIT_TIMEOUT_S {
                        self.quit_done = true;
                    }
                }
                if self.jog.active(now_s) {
                    self.dirty = true;
                }
            }
        }
    }

    fn input(&mut self, input: Input, now_s: f64) {
        match input {
            Input::Resize => {}
            Input::Focus(focused) => {
                self.focused = focused;
                if !focused && self.jog.active(now_s) {
                    self.jog.stop_all(now_s);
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
                let Some(action) = self.keymap.action(code, modifiers) else {
                    return;
                };
                self.key(action, kind, now_s);
            }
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
            let refused = if self.estop {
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
            } else {
                None
            };
            if let Some(why) = refused {
                // Once a second at most, however fast the key repeats.
                if now_s - self.last_refusal_s > 1.0 {
                    self.last_refusal_s = now_s;
                    self.log(now_s, Severity::Warning, format!("motion refused: {why}"));
                }
                return;
            }
            self.stopped = false;
            let speed = self.speed()[axis];
            match kind {
                KeyKind::Repeat => self.jog.repeat(axis, dir, speed, now_s),
                _ => self
                    .jog
                    .press(axis, dir, speed, self.settings.step[axis], now_s),
            }
            return;
        }
        // Other actions act on presses only; repeats of them are ignored.
        if kind != KeyKind::Press {
            return;
        }
        match action {
            Action::Stop => {
                self.jog.stop_all(now_s);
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
                self.hold = !self.hold;
                self.jog.stop_all(now_s);
                let text = if self.hold {
                    "HOLD: axes to rest, grips kept"
                } else {
                    "resumed from HOLD"
                };
                self.log(now_s, Severity::Info, text.into());
            }
            Action::EStop => {
                self.jog.stop_all(now_s);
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
                    self.estop = false;
                    self.stopped = true;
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
                if self.quitting.is_none() {
                    self.jog.stop_all(now_s);
                    self.quitting = Some(now_s);
                    self.log(now_s, Severity::Info, "quit: stopping motion".into());
                }
            }
            Action::Insert | Action::Retract | Action::RotatePositive | Action::RotateNegative => {}
        }
    }

    fn control(&mut self, r: ControlReport, now_s: f64) {
        let t = r.time_s;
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
            self.log(t, Severity::Fault, format!("fault: {f}"));
        }
        if r.stale_command && !self.last_stale {
            self.log(t, Severity::Warning, "operator input stale: halted".into());
        }
        self.last_stale = r.stale_command;
        match (&r.link_error, self.last_link_error) {
            (Some(e), false) => self.log(t, Severity::Fault, format!("{e}: halted")),
            (None, true) => self.log(t, Severity::Info, "link back".into()),
            _ => {}
        }
        self.last_link_error = r.link_error.is_some();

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
        if self.quitting.is_some() && r.at_rest {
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
