//! Assists and marks: cruise, stepped moves, stored positions and the
//! return to them, and the inserted length typed by the operator.

use super::*;

/// The assists in force and the operator's stored positions. The model
/// decides when an assist starts and ends (it knows the keys, the stops and
/// the robot); this holds their state and the updates that need nothing
/// else.
#[derive(Clone, Debug, PartialEq)]
pub struct Assists {
    /// The assist that generates motion (cruise, spin, a step, a return).
    pub active: Option<Assist>,
    pub rotate_on_retract: bool,
    /// Wiggle on: the start of its phase (reset whenever advancing starts,
    /// so each advance begins at the centre of the oscillation).
    pub wiggle: Option<f64>,
    wiggle_advancing: bool,
    /// A step or return has been settled since then (landing check).
    settled_since: Option<f64>,
    /// Stored (depth mm, angle deg), per instrument.
    pub stored: Vec<[Option<PerAxis<f64>>; SLOTS]>,
}

impl Assists {
    pub fn new(instruments: usize) -> Self {
        Assists {
            active: None,
            rotate_on_retract: false,
            wiggle: None,
            wiggle_advancing: false,
            settled_since: None,
            stored: vec![[None; SLOTS]; instruments],
        }
    }

    /// Ends the assists that add rotation; whether one was on.
    pub fn end_modifiers(&mut self) -> bool {
        let was = self.rotate_on_retract || self.wiggle.is_some();
        self.rotate_on_retract = false;
        self.wiggle = None;
        was
    }

    /// Rotate-on-retract on or off; whether it is now on.
    pub fn toggle_rotate_on_retract(&mut self) -> bool {
        self.rotate_on_retract = !self.rotate_on_retract;
        self.rotate_on_retract
    }

    /// Wiggle on (its phase from now) or off; whether it is now on.
    pub fn toggle_wiggle(&mut self, now_s: f64) -> bool {
        self.wiggle = match self.wiggle {
            Some(_) => None,
            None => Some(now_s),
        };
        self.wiggle.is_some()
    }

    /// Each advance starts the wiggle's phase afresh.
    pub fn advancing(&mut self, advancing: bool, now_s: f64) {
        if self.wiggle.is_some() {
            if advancing && !self.wiggle_advancing {
                self.wiggle = Some(now_s);
            }
            self.wiggle_advancing = advancing;
        }
    }

    /// Whether the robot has stayed settled long enough (0.15 s) to check a
    /// step's landing; a movement starts the wait again.
    pub fn settled_for_landing(&mut self, settled_now: bool, now_s: f64) -> bool {
        if !settled_now {
            self.settled_since = None;
            return false;
        }
        let since = *self.settled_since.get_or_insert(now_s);
        if now_s - since < 0.15 {
            return false;
        }
        self.settled_since = None;
        true
    }
}

impl Model {
    /// What the active assists do, for the screen.
    pub fn assist_label(&self) -> Option<String> {
        let a = &self.settings.assists;
        let mut parts = Vec::new();
        match self.assists.active {
            Some(Assist::Cruise { .. }) => {
                parts.push(format!("cruise {} mm/s", self.cruise_mm_s()))
            }
            Some(Assist::Spin { .. }) => parts.push(format!("spin {} deg/s", a.spin_deg_s)),
            Some(Assist::Step { .. }) => parts.push("step".to_string()),
            Some(Assist::GoTo { slot, .. }) => parts.push(format!("to position {}", slot + 1)),
            None => {}
        }
        if self.assists.rotate_on_retract {
            parts.push(format!(
                "rotate on retract {} deg/s",
                a.rotate_on_retract_deg_s
            ));
        }
        if self.assists.wiggle.is_some() {
            parts.push(format!(
                "wiggle {} deg {} Hz",
                a.wiggle_amplitude_deg, a.wiggle_frequency_hz
            ));
        }
        (!parts.is_empty()).then(|| parts.join(", "))
    }

    /// Ends the assists that generate motion (and their motion).
    pub(super) fn cancel_assist(&mut self, now_s: f64, why: &str) {
        if self.assists.active.take().is_some() {
            self.jog.stop_all(now_s);
            self.log(now_s, Severity::Info, format!("assist cancelled: {why}"));
        }
    }

    /// Ends the assists that add rotation.
    pub(super) fn cancel_modifiers(&mut self, now_s: f64, why: &str) {
        if self.assists.end_modifiers() {
            self.log(
                now_s,
                Severity::Info,
                format!("rotation assist cancelled: {why}"),
            );
        }
    }

    /// A key while the inserted length is asked for: digits and a point
    /// build it, Backspace takes one back, Enter confirms; nothing else
    /// drops the question (stops still stop).
    pub(super) fn length_key(&mut self, code: KeyCode, action: Option<Action>, now_s: f64) {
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
                if typed.is_empty() {
                    // No default: a length assumed is a length stop moved.
                    self.log(
                        now_s,
                        Severity::Warning,
                        "inserted length: type it in mm (0 if the tip is at the grippers), then confirm"
                            .into(),
                    );
                    return;
                }
                let value = typed.parse::<f64>().ok().filter(|v| v.is_finite());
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

    /// A digit: a slot for a pending mark or go-to, or a profile during an
    /// exchange. True if it was used.
    pub(super) fn digit(&mut self, i: usize, now_s: f64) -> bool {
        match self.pending {
            Some(Pending::Mark) if i < SLOTS => {
                self.pending = None;
                let at = self.position();
                self.assists.stored[self.instrument][i] = Some(at);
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
    pub(super) fn land(&mut self, now_s: f64) {
        let (target, tries) = match self.assists.active {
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
        if !self.assists.settled_for_landing(settled_now, now_s) {
            return;
        }
        let here = self.position();
        let residual = target.map(|a, t| t.map(|t| t - here[a]).filter(|r| r.abs() > LANDING[a]));
        if residual.trans.is_none() && residual.rot.is_none() {
            self.assists.active = None;
            return;
        }
        if tries >= 3 {
            self.assists.active = None;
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
            self.assists.active = None;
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
        match &mut self.assists.active {
            Some(Assist::Step { tries, .. }) | Some(Assist::GoTo { tries, .. }) => *tries += 1,
            _ => {}
        }
    }

    pub(super) fn go_to(&mut self, slot: usize, now_s: f64) {
        let Some(target) = self.assists.stored[self.instrument][slot] else {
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
        if self.pad_motion.moving {
            self.stop_both_at_once(now_s);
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
        self.stops.stopped = false;
        self.assists.active = Some(Assist::GoTo {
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

    /// An assist's key: cruise and spin toggle, a step starts.
    pub(super) fn assist_key(&mut self, action: Action, now_s: f64) {
        let toggling_off = matches!(
            (action, self.assists.active),
            (Action::Cruise, Some(Assist::Cruise { .. }))
                | (Action::Spin, Some(Assist::Spin { .. }))
        );
        self.cancel_assist(now_s, "new assist");
        if toggling_off {
            return;
        }
        if self.pad_motion.moving {
            // The stick commands motion: keyboard and gamepad never
            // command together, an assist no more than a key.
            self.stop_both_at_once(now_s);
            return;
        }
        if let Some(why) = self.motion_refusal() {
            self.refuse(why, now_s);
            return;
        }
        self.stops.stopped = false;
        let a = self.settings.assists.clone();
        self.assists.active = Some(match action {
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
}
