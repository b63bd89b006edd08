//! What each key does, in each mode.

use super::*;

impl Model {
    pub(super) fn motion_axis(action: Action) -> Option<(Axis, f64)> {
        match action {
            Action::Insert => Some((Axis::Translation, 1.0)),
            Action::Retract => Some((Axis::Translation, -1.0)),
            Action::RotatePositive => Some((Axis::Rotation, 1.0)),
            Action::RotateNegative => Some((Axis::Rotation, -1.0)),
            _ => None,
        }
    }

    pub(super) fn key(&mut self, action: Action, kind: KeyKind, now_s: f64) {
        if let Some((axis, dir)) = Self::motion_axis(action) {
            self.motion_key(axis, dir, kind, now_s);
            return;
        }
        // Other actions act on presses only; repeats of them are ignored.
        if kind != KeyKind::Press {
            return;
        }
        match action {
            Action::Stop => {
                self.stop_motion(now_s, "stop");
                self.stops.stopped = true;
                self.log(
                    now_s,
                    Severity::Info,
                    "stop: motion to rest, grips kept".into(),
                );
            }
            Action::Hold => self.hold_key(now_s),
            Action::EStop => {
                self.stop_motion(now_s, "E-STOP");
                if !self.stops.estop {
                    self.stops.estop = true;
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
                if self.stops.estop {
                    self.pads.disarm();
                    self.stops.estop = false;
                    // Halted until the next operator action, except an
                    // exchange already asked to clamp: that goes on, towards
                    // the safe state only.
                    let closing = self
                        .exchange
                        .is_some_and(|e| e.request == ExchangeRequest::Close);
                    self.stops.stopped = !closing;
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
                } else if self.stops.estop || self.stops.hold || self.exchange.is_some() {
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
            | Action::StepRotateNegative => self.assist_key(action, now_s),
            Action::RotateOnRetract => {
                let s = if self.assists.toggle_rotate_on_retract() {
                    "on"
                } else {
                    "off"
                };
                self.log(now_s, Severity::Info, format!("rotate on retract {s}"));
            }
            Action::Wiggle => {
                let s = if self.assists.toggle_wiggle(now_s) {
                    "on"
                } else {
                    "off"
                };
                self.log(now_s, Severity::Info, format!("wiggle {s}"));
            }
            Action::Insert | Action::Retract | Action::RotatePositive | Action::RotateNegative => {}
        }
    }

    /// A motion key: pressed, repeated or released.
    fn motion_key(&mut self, axis: Axis, dir: f64, kind: KeyKind, now_s: f64) {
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
        self.stops.stopped = false;
        let speed = self.speed()[axis];
        match kind {
            KeyKind::Repeat => self.jog.repeat(axis, dir, speed, now_s),
            _ => {
                let step = self.step()[axis];
                self.jog.press(axis, dir, speed, step, now_s)
            }
        }
    }

    /// The hold key: HOLD, or a resume (and a re-arm after a link fault).
    fn hold_key(&mut self, now_s: f64) {
        if self.stops.estop {
            return;
        }
        if self.stops.hold && self.stops.link_fault {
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
            self.stops.link_fault = false;
            self.arm_seq += 1;
            self.stops.rearmed_s = now_s;
            self.log(now_s, Severity::Info, "re-armed".into());
        }
        self.stops.hold = !self.stops.hold;
        if !self.stops.hold {
            self.resume_seq += 1;
        }
        // Into HOLD and out of it: the stick must be centred again
        // before it commands anything.
        self.stop_motion(now_s, "hold");
        let text = if self.stops.hold {
            "HOLD: axes to rest, grips kept"
        } else {
            "resumed from HOLD"
        };
        self.log(now_s, Severity::Info, text.into());
    }
}
