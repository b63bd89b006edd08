//! Modes and stops: what refuses motion, the stop, hold and E-STOP paths,
//! signals and job control, and the prompts the operator confirms.

use super::*;

/// What holds the robot now, besides a prompt: the E-STOP latch, HOLD (by
/// the operator, a fault, a signal or a lost link), a stop key, and a link
/// fault that only a re-arm clears.
#[derive(Clone, Debug, PartialEq)]
pub struct Stops {
    pub estop: bool,
    pub hold: bool,
    /// Stopped by the stop key: halted until the next motion key.
    pub stopped: bool,
    /// The link failed: held until the operator re-arms (hold key).
    pub link_fault: bool,
    /// When the operator last re-armed after a link fault.
    pub(super) rearmed_s: f64,
}

impl Default for Stops {
    fn default() -> Self {
        Stops {
            estop: false,
            hold: false,
            stopped: false,
            link_fault: false,
            rearmed_s: f64::NEG_INFINITY,
        }
    }
}

impl Stops {
    /// Whether a report made at `time_s` may still carry a link fault that
    /// a re-arm cleared (it was computed before the re-arm reached the
    /// control loop).
    pub fn before_rearm(&self, time_s: f64, control_period_s: f64) -> bool {
        time_s < self.rearmed_s + 2.0 * control_period_s
    }
}

/// Job control: a stop asked by the shell (SIGTSTP) is carried out once the
/// robot is at rest (or after a second); a continue the console did not
/// expect means someone else stopped it, and the terminal's modes must be
/// set again.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JobControl {
    /// A job-control stop was asked at this time.
    asked_s: Option<f64>,
    /// Suspended by the console itself (the continue is expected).
    suspended_self: bool,
    /// The terminal's modes must be set again.
    reenter: bool,
}

impl JobControl {
    pub fn stop_asked(&mut self, now_s: f64) {
        self.asked_s = Some(now_s);
    }

    /// Whether to stop the process now.
    pub fn take_suspend(&mut self, now_s: f64, at_rest: bool) -> bool {
        let Some(since) = self.asked_s else {
            return false;
        };
        if at_rest || now_s - since > 1.0 {
            self.asked_s = None;
            self.suspended_self = true;
            return true;
        }
        false
    }

    pub fn continued(&mut self) {
        if !std::mem::take(&mut self.suspended_self) {
            self.reenter = true;
        }
    }

    pub fn take_reenter(&mut self) -> bool {
        std::mem::take(&mut self.reenter)
    }
}

impl Model {
    /// The robot says a cart is not referenced (the drive holds it).
    pub fn unreferenced(&self) -> bool {
        self.report
            .as_ref()
            .and_then(|r| r.drive)
            .is_some_and(|d| d.unreferenced)
    }

    pub(super) fn moving(&self) -> bool {
        if self.jog.active(self.now_s) || self.pad_motion.moving {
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

    pub(super) fn motion_refusal(&self) -> Option<String> {
        if self.pending == Some(Pending::InsertedLength) {
            Some(format!(
                "state how far the instrument is inserted first (type mm, {})",
                self.keymap.label(Action::Confirm)
            ))
        } else if self.exchange.is_some() {
            Some("instrument exchange in progress".to_string())
        } else if self.referencing.is_some() {
            Some("referencing the carts".to_string())
        } else if self.unreferenced() && !self.stops.estop && !self.stops.hold {
            Some(format!(
                "the carts are not referenced: press {} to reference them",
                self.keymap.label(Action::Reference)
            ))
        } else if self.stops.estop {
            Some(format!(
                "E-STOP is latched: press {} to reset",
                self.keymap.label(Action::Reset)
            ))
        } else if self.stops.hold {
            Some(format!(
                "HOLD: press {} to resume",
                self.keymap.label(Action::Hold)
            ))
        } else if let Some(v) = self.report.as_ref().and_then(|r| r.remote.as_ref())
            && !v.holds_control
        {
            Some(match (&v.holder, v.observer) {
                (_, true) => "observing: read-only".to_string(),
                (Some(h), false) => format!("control is held by {h}: read-only"),
                (None, false) => "waiting for control of the robot node".to_string(),
            })
        } else if self.quitting.is_some() {
            Some("quitting".to_string())
        } else if let Some((cols, rows)) = self.too_small() {
            Some(format!(
                "the terminal is too small to show the robot ({cols}x{rows}, need {}x{})",
                MIN_WIDTH, MIN_HEIGHT
            ))
        } else {
            None
        }
    }

    /// Enter or `n` during an exchange: both lead to clamping, the safe
    /// direction, so they are taken whatever stop is in force. A stop key or
    /// a reset E-STOP is lifted by them (they are the operator's way on);
    /// under HOLD or a latched E-STOP the clamping waits for the resume.
    pub(super) fn exchange_go_on(&mut self, now_s: f64) {
        let wait = if self.stops.estop {
            Some(format!(
                "once E-STOP is reset ({})",
                self.keymap.label(Action::Reset)
            ))
        } else if self.stops.hold {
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
            None => self.stops.stopped = false,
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
            None => self.seen.grips.filter(|&g| none_clamped(g)).map(|_| true),
        }
    }

    /// Whether the console should stop itself now (a job-control stop was
    /// asked and the robot is at rest, or a second has passed).
    pub fn take_suspend(&mut self, now_s: f64) -> bool {
        let at_rest = self.report.as_ref().is_none_or(|r| r.at_rest);
        self.job.take_suspend(now_s, at_rest)
    }

    /// Whether the terminal's modes must be set again.
    pub fn take_reenter(&mut self) -> bool {
        self.job.take_reenter()
    }

    /// Every motion to rest and the stick disarmed: the common part of all
    /// stops (keys, pad, signals, link faults, a screen too small).
    pub(super) fn stop_motion(&mut self, now_s: f64, why: &str) {
        // A stop ends a referencing (the drive ends it too); the operator
        // starts it again.
        self.referencing = None;
        self.cancel_assist(now_s, why);
        self.cancel_modifiers(now_s, why);
        self.jog.stop_all(now_s);
        self.pads.disarm();
        self.pad_motion.moving = false;
    }

    /// Keyboard (or an assist) and gamepad never command together: both
    /// at once stop every motion until the stick is centred.
    pub(super) fn stop_both_at_once(&mut self, now_s: f64) {
        self.stop_motion(now_s, "keyboard and gamepad at once");
        self.log(
            now_s,
            Severity::Warning,
            "keyboard and gamepad at once: motion stopped; centre the stick".into(),
        );
    }

    pub(super) fn signal(&mut self, sig: Signal, now_s: f64) {
        match sig {
            Signal::Tstp => {
                self.stop_motion(now_s, sig.name());
                self.stops.hold = true;
                self.job.stop_asked(now_s);
                self.log(
                    now_s,
                    Severity::Warning,
                    format!("{}: HOLD, axes to rest, grips kept; suspending", sig.name()),
                );
            }
            Signal::Cont => {
                self.stop_motion(now_s, sig.name());
                self.stops.hold = true;
                self.job.continued();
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

    pub(super) fn refuse(&mut self, why: String, now_s: f64) {
        // Once a second at most, however fast the key repeats.
        if now_s - self.last_refusal_s > 1.0 {
            self.last_refusal_s = now_s;
            self.log(now_s, Severity::Warning, format!("motion refused: {why}"));
        }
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
                "{}: inserted {}_ mm past the grippers? (0: tip there) {}",
                self.profile().name,
                self.length_typed,
                self.keymap.label(Action::Confirm)
            ),
            other => other.prompt().to_string(),
        })
    }

    pub(super) fn confirm(&mut self, p: Pending, now_s: f64) {
        match p {
            Pending::Reference => {
                if self.stops.estop
                    || self.stops.hold
                    || self.exchange.is_some()
                    || !self.unreferenced()
                {
                    return;
                }
                self.stop_motion(now_s, "referencing");
                self.referencing = Some(None);
                // The confirmation is the operator's action that ends a plain
                // stop (the one an E-STOP reset leaves): otherwise the drive
                // is told to halt and the referencing never starts.
                self.stops.stopped = false;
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
                if self.pad_motion.moving || self.mode() != Mode::Ready {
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
                self.stops.stopped = false;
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
                for m in self.assists.stored[self.instrument].iter_mut().flatten() {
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
}

#[cfg(test)]
mod tests {
    use super::JobControl;

    #[test]
    fn a_stop_waits_for_rest_or_a_second_and_its_own_continue_needs_no_reentry() {
        let mut job = JobControl::default();
        assert!(!job.take_suspend(0.0, true), "nothing asked");
        job.stop_asked(10.0);
        assert!(!job.take_suspend(10.5, false), "moving, within a second");
        assert!(job.take_suspend(11.01, false), "a second has passed");
        assert!(!job.take_suspend(11.02, true), "once per stop");
        job.continued();
        assert!(!job.take_reenter(), "our own stop: the terminal is ours");
        job.stop_asked(20.0);
        assert!(job.take_suspend(20.0, true), "at rest: at once");
    }

    #[test]
    fn a_continue_nobody_here_asked_for_sets_the_terminal_again_once() {
        let mut job = JobControl::default();
        job.continued();
        assert!(job.take_reenter());
        assert!(!job.take_reenter());
    }
}
