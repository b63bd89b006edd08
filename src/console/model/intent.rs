//! What the console asks of the robot: the operator command each control
//! period, from keys, gamepads and assists, and how stale input is dropped.

use super::*;

/// Key presses that waited too long before the model took them in (a
/// stalled console, a laggy SSH link) are dropped, never turned into
/// motion; the log says how many, once a second at most.
#[derive(Clone, Debug, PartialEq)]
pub struct StaleInput {
    /// Motion input older than this when taken in is dropped (s).
    pub max_age_s: f64,
    /// Dropped since the last log line.
    pub(super) dropped: u64,
    last_told_s: f64,
}

impl StaleInput {
    pub fn new(max_age_s: f64) -> Self {
        StaleInput {
            max_age_s,
            dropped: 0,
            last_told_s: f64::NEG_INFINITY,
        }
    }

    /// An age that cannot be known (NaN) is not taken for old.
    pub fn too_old(&self, age_s: f64) -> bool {
        !(age_s.is_nan() || age_s <= self.max_age_s)
    }

    /// The log line for what was dropped, when one is due.
    pub fn tell(&mut self, now_s: f64) -> Option<String> {
        if self.dropped == 0 || now_s - self.last_told_s < 1.0 {
            return None;
        }
        let n = std::mem::take(&mut self.dropped);
        self.last_told_s = now_s;
        Some(format!(
            "{n} key press{} older than {:.0} ms dropped: not turned into motion",
            if n == 1 { "" } else { "es" },
            self.max_age_s * 1000.0
        ))
    }
}

/// The gamepad's motion: whether the stick moves the instrument now, and
/// since when (its jog starts then).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PadMotion {
    pub moving: bool,
    pub since_s: f64,
}

impl Model {
    /// Jog speed per axis, in axis units per second.
    pub fn speed(&self) -> PerAxis<f64> {
        self.limits().map(|_, l| l * self.speed_pct / 100.0)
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

    pub(super) fn cruise_mm_s(&self) -> f64 {
        self.settings.assists.cruise_mm_s.min(self.limits().trans)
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
        let halt =
            self.stops.estop || self.stops.hold || self.stops.stopped || self.quitting.is_some();
        let mut jog = if self.pad_motion.moving {
            let v = self.pad_velocity(now_s);
            v.map(|_, v| AxisJog {
                velocity: v,
                until_s: now_s + PAD_DEADLINE_S,
                since_s: self.pad_motion.since_s,
                exact: false,
            })
        } else {
            self.jog.axes()
        };
        let a = &self.settings.assists;
        match self.assists.active {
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
        if self.assists.rotate_on_retract && trans_v < 0.0 && rot_idle {
            jog.rot = AxisJog {
                velocity: a.rotate_on_retract_deg_s,
                until_s: jog.trans.until_s,
                since_s: jog.trans.since_s,
                exact: false,
            };
        }
        let wiggle = match self.assists.wiggle {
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
            disable: self.stops.estop || self.stops.hold,
            reference: self.referencing.is_some(),
            estop: self.stops.estop,
            resume_seq: self.resume_seq,
        }
    }

    /// Keeps the gamepad's motion state and the rule that keyboard and
    /// gamepad never command together.
    pub(super) fn arbitrate(&mut self, now_s: f64) {
        if self.assists.wiggle.is_some() {
            let c = self.command(now_s);
            let advancing = now_s < c.jog.trans.until_s && c.jog.trans.velocity > 0.0;
            self.assists.advancing(advancing, now_s);
        }
        let v = self.pad_velocity(now_s);
        let pad_cmd = v.trans != 0.0 || v.rot != 0.0;
        let keyboard_motion = self.jog.active(now_s) || self.assists.active.is_some();
        if pad_cmd && keyboard_motion {
            // Assists included: none of them may go on after this stop.
            self.stop_both_at_once(now_s);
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
        if pad_cmd && !self.pad_motion.moving {
            self.pad_motion.since_s = now_s;
            self.stops.stopped = false;
            self.cancel_assist(now_s, "gamepad motion");
            if v.rot != 0.0 {
                self.cancel_modifiers(now_s, "gamepad rotation");
            }
        }
        if !pad_cmd && self.pad_motion.moving && !self.pads.alive(now_s) {
            self.log(
                now_s,
                Severity::Warning,
                "gamepad silent: motion stopped".into(),
            );
        }
        self.pad_motion.moving = pad_cmd;
    }

    pub(super) fn pad(&mut self, ev: PadEvent, now_s: f64) {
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
                        self.stops.stopped = false;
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
        if self.pad_motion.moving || self.pads.deflected() {
            self.dirty = true;
        }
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
        if !self.stale.too_old(age_s) {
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
        self.stale.dropped += 1;
    }

    pub(super) fn tell_dropped_inputs(&mut self, now_s: f64) {
        if let Some(text) = self.stale.tell(now_s) {
            self.log(now_s, Severity::Warning, text);
        }
    }
}
