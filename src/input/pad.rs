//! Gamepad input as a pure function of gamepad events: which pad is active,
//! whether its enabling button is held, what its sticks command.
//!
//! - The left stick commands velocity (Y: insert/retract, X: rotate),
//!   proportionally, through a radial deadzone and an expo curve; full
//!   deflection is the active speed (the speed preset of the limits).
//! - Sticks command motion only while the enabling button is held. After a
//!   connect, an enable press or any stop, the stick must first return to
//!   centre: no motion from a stick that is already deflected or drifting.
//! - Disconnecting the active pad stops its motion at once; reconnecting
//!   does not resume it.
//! - With several pads, one is active: the first connected, or the one whose
//!   enabling button was pressed last.

use crate::robot::PerAxis;
use std::fmt;

pub type PadId = usize;

/// Buttons, named by position as gilrs names them (South is A on an Xbox
/// pad, East B, North Y, West X; LeftTrigger is LB, LeftTrigger2 LT).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
pub enum PadButton {
    South,
    East,
    North,
    West,
    LeftTrigger,
    LeftTrigger2,
    RightTrigger,
    RightTrigger2,
    Select,
    Start,
    Mode,
    LeftThumb,
    RightThumb,
    DPadUp,
    DPadDown,
    DPadLeft,
    DPadRight,
}

impl PadButton {
    pub const ALL: [PadButton; 17] = [
        PadButton::South,
        PadButton::East,
        PadButton::North,
        PadButton::West,
        PadButton::LeftTrigger,
        PadButton::LeftTrigger2,
        PadButton::RightTrigger,
        PadButton::RightTrigger2,
        PadButton::Select,
        PadButton::Start,
        PadButton::Mode,
        PadButton::LeftThumb,
        PadButton::RightThumb,
        PadButton::DPadUp,
        PadButton::DPadDown,
        PadButton::DPadLeft,
        PadButton::DPadRight,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PadButton::South => "South",
            PadButton::East => "East",
            PadButton::North => "North",
            PadButton::West => "West",
            PadButton::LeftTrigger => "LeftTrigger",
            PadButton::LeftTrigger2 => "LeftTrigger2",
            PadButton::RightTrigger => "RightTrigger",
            PadButton::RightTrigger2 => "RightTrigger2",
            PadButton::Select => "Select",
            PadButton::Start => "Start",
            PadButton::Mode => "Mode",
            PadButton::LeftThumb => "LeftThumb",
            PadButton::RightThumb => "RightThumb",
            PadButton::DPadUp => "DPadUp",
            PadButton::DPadDown => "DPadDown",
            PadButton::DPadLeft => "DPadLeft",
            PadButton::DPadRight => "DPadRight",
        }
    }

    /// The label on an Xbox-style pad.
    pub fn xbox(self) -> &'static str {
        match self {
            PadButton::South => "A",
            PadButton::East => "B",
            PadButton::North => "Y",
            PadButton::West => "X",
            PadButton::LeftTrigger => "LB",
            PadButton::LeftTrigger2 => "LT",
            PadButton::RightTrigger => "RB",
            PadButton::RightTrigger2 => "RT",
            PadButton::Select => "View",
            PadButton::Start => "Menu",
            PadButton::Mode => "Guide",
            PadButton::LeftThumb => "LS",
            PadButton::RightThumb => "RS",
            PadButton::DPadUp => "D-pad up",
            PadButton::DPadDown => "D-pad down",
            PadButton::DPadLeft => "D-pad left",
            PadButton::DPadRight => "D-pad right",
        }
    }

    pub fn parse(s: &str) -> Option<PadButton> {
        PadButton::ALL
            .into_iter()
            .find(|b| b.name().eq_ignore_ascii_case(s.trim()))
    }

    fn index(self) -> usize {
        PadButton::ALL.iter().position(|&b| b == self).unwrap_or(0)
    }
}

impl fmt::Display for PadButton {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.xbox())
    }
}

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum PadStick {
    LeftX,
    LeftY,
}

/// What the gamepad thread reports, gilrs-like.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub enum PadEvent {
    Connected {
        id: PadId,
        name: String,
    },
    Disconnected {
        id: PadId,
    },
    Button {
        id: PadId,
        button: PadButton,
        pressed: bool,
    },
    /// Deflection in [-1, 1]; Y is positive upwards.
    Stick {
        id: PadId,
        stick: PadStick,
        value: f64,
    },
    /// The gamepad thread is alive (sent at least every 50 ms).
    Heartbeat,
}

/// The mapping from the `[gamepad]` configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PadMapping {
    /// Radial deadzone, fraction of full deflection.
    pub deadzone: f64,
    /// 0 linear ... 1 cubic.
    pub expo: f64,
    pub enable: PadButton,
    pub stop: PadButton,
    pub hold: PadButton,
    pub speed_preset: PadButton,
    pub estop: PadButton,
    /// Held together: reset E-STOP.
    pub reset: [PadButton; 2],
    pub step_insert: PadButton,
    pub step_retract: PadButton,
    pub step_rotate_positive: PadButton,
    pub step_rotate_negative: PadButton,
}

/// A discrete action a button asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PadAction {
    Stop,
    Hold,
    SpeedPreset,
    EStop,
    Reset,
    /// One step on an axis: (axis is translation, direction).
    Step {
        translation: bool,
        dir: f64,
    },
}

/// What changed, for the event log.
#[derive(Clone, Debug, PartialEq)]
pub enum PadNotice {
    Connected(String),
    /// The active pad went away; `moving` if it was commanding motion.
    Disconnected {
        name: String,
        moving: bool,
    },
    Active(String),
    /// Enabled, but the stick is not centred: it must return first.
    WaitingForCentre,
}

#[derive(Clone, Debug, PartialEq)]
struct Pad {
    id: PadId,
    name: String,
    connected: bool,
    pressed: [bool; 17],
    stick: (f64, f64),
    /// Each stick component (x, y) has been reported since the pad
    /// connected: until both have, the stick counts as deflected (a fresh X
    /// of 0 next to an unknown Y is no centre).
    stick_seen: [bool; 2],
    /// The stick was centred since the last enable press (or connect).
    armed: bool,
}

/// All pads and the active one.
#[derive(Clone, Debug, PartialEq)]
pub struct Pads {
    pub mapping: PadMapping,
    pads: Vec<Pad>,
    active: Option<PadId>,
    last_heartbeat_s: f64,
    /// The active pad took over from one that went away: it commands
    /// nothing until its enabling button is pressed afresh (and its stick
    /// seen centred), whatever it held before.
    takeover: bool,
}

/// A pad whose thread has not been heard from for this long commands
/// nothing.
pub const PAD_SILENCE_S: f64 = 0.2;

impl Pads {
    pub fn new(mapping: PadMapping) -> Self {
        Pads {
            mapping,
            pads: Vec::new(),
            active: None,
            last_heartbeat_s: f64::NEG_INFINITY,
            takeover: false,
        }
    }

    fn pad(&self, id: PadId) -> Option<&Pad> {
        self.pads.iter().find(|p| p.id == id)
    }

    fn pad_mut(&mut self, id: PadId) -> Option<&mut Pad> {
        self.pads.iter_mut().find(|p| p.id == id)
    }

    pub fn active_name(&self) -> Option<&str> {
        self.active
            .and_then(|id| self.pad(id))
            .map(|p| p.name.as_str())
    }

    pub fn connected_count(&self) -> usize {
        self.pads.iter().filter(|p| p.connected).count()
    }

    /// Whether the active pad's enabling button is held.
    pub fn enabled(&self) -> bool {
        !self.takeover
            && self
                .active
                .and_then(|id| self.pad(id))
                .is_some_and(|p| p.pressed[self.mapping.enable.index()])
    }

    /// The active pad's stick (x, y), raw.
    pub fn stick(&self) -> (f64, f64) {
        self.active
            .and_then(|id| self.pad(id))
            .map_or((0.0, 0.0), |p| p.stick)
    }

    /// Whether the active pad may command motion now.
    pub fn armed(&self) -> bool {
        self.active
            .and_then(|id| self.pad(id))
            .is_some_and(|p| p.armed)
    }

    /// Radial deadzone and expo: the stick's deflection as fractions of full
    /// speed (translation from Y, rotation from X), each in [-1, 1].
    pub fn shaped(&self, (x, y): (f64, f64)) -> PerAxis<f64> {
        let m = x.hypot(y);
        let dz = self.mapping.deadzone;
        if !m.is_finite() || m <= dz {
            return PerAxis::new(0.0, 0.0);
        }
        let r = ((m - dz) / (1.0 - dz)).min(1.0);
        let e = self.mapping.expo;
        let out = (1.0 - e) * r + e * r * r * r;
        // The deadzone also per axis: a drift of one axis within it never
        // leaks into motion while the other axis is deflected.
        let axis = |v: f64| if v.abs() <= dz { 0.0 } else { v / m * out };
        // Rotation positive to the left, as the paper's gamepad: stick X
        // is positive to the right.
        // (0 - x, not -x: no negative zero on screen.)
        PerAxis::new(axis(y), 0.0 - axis(x))
    }

    /// Velocity fractions the active pad commands now: nothing unless
    /// connected, heard from, enabled and armed.
    pub fn command(&self, now_s: f64) -> PerAxis<f64> {
        if now_s - self.last_heartbeat_s > PAD_SILENCE_S || !self.enabled() || !self.armed() {
            return PerAxis::new(0.0, 0.0);
        }
        self.shaped(self.stick())
    }

    pub fn deflected(&self) -> bool {
        let s = self.shaped(self.stick());
        s.trans != 0.0 || s.rot != 0.0
    }

    /// Whether the pad thread has been heard from recently.
    pub fn alive(&self, now_s: f64) -> bool {
        now_s - self.last_heartbeat_s <= PAD_SILENCE_S
    }

    /// The stick must return to centre before it commands again.
    pub fn disarm(&mut self) {
        if let Some(id) = self.active {
            if let Some(p) = self.pad_mut(id) {
                p.armed = false;
            }
        }
    }

    /// Applies one event at `now_s`; returns the action a button asked for
    /// and what to log.
    pub fn event(&mut self, ev: PadEvent, now_s: f64) -> (Option<PadAction>, Option<PadNotice>) {
        // Any event shows the thread is alive.
        self.last_heartbeat_s = now_s;
        match ev {
            PadEvent::Heartbeat => (None, None),
            PadEvent::Connected { id, name } => {
                match self.pad_mut(id) {
                    Some(p) => {
                        p.connected = true;
                        p.name = name.clone();
                        p.armed = false;
                        p.stick_seen = [false; 2];
                        p.pressed = [false; 17];
                    }
                    None => self.pads.push(Pad {
                        id,
                        name: name.clone(),
                        connected: true,
                        pressed: [false; 17],
                        stick: (0.0, 0.0),
                        stick_seen: [false; 2],
                        armed: false,
                    }),
                }
                if self.active.is_none() {
                    self.active = Some(id);
                }
                (None, Some(PadNotice::Connected(name)))
            }
            PadEvent::Disconnected { id } => {
                let moving =
                    self.active == Some(id) && self.command(now_s) != PerAxis::new(0.0, 0.0);
                let name = self.pad(id).map(|p| p.name.clone()).unwrap_or_default();
                if let Some(p) = self.pad_mut(id) {
                    p.connected = false;
                    p.armed = false;
                    p.pressed = [false; 17];
                    p.stick = (0.0, 0.0);
                }
                if self.active == Some(id) {
                    self.active = self.pads.iter().find(|p| p.connected).map(|p| p.id);
                    if self.active.is_some() {
                        // Another pad takes over: nothing it does before a
                        // fresh enabling press counts.
                        self.takeover = true;
                        for p in &mut self.pads {
                            p.armed = false;
                        }
                    }
                    return (None, Some(PadNotice::Disconnected { name, moving }));
                }
                (None, None)
            }
            PadEvent::Stick { id, stick, value } => {
                let value = if value.is_finite() {
                    value.clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                let shaped_zero = {
                    let Some(p) = self.pad_mut(id) else {
                        return (None, None);
                    };
                    match stick {
                        PadStick::LeftX => {
                            p.stick.0 = value;
                            p.stick_seen[0] = true;
                        }
                        PadStick::LeftY => {
                            p.stick.1 = value;
                            p.stick_seen[1] = true;
                        }
                    }
                    if p.stick_seen != [true; 2] {
                        return (None, None);
                    }
                    p.stick
                };
                if self.shaped(shaped_zero) == PerAxis::new(0.0, 0.0) {
                    if let Some(p) = self.pad_mut(id) {
                        p.armed = true;
                    }
                }
                (None, None)
            }
            PadEvent::Button {
                id,
                button,
                pressed,
            } => {
                let m = self.mapping;
                let Some(idx) = self.pads.iter().position(|p| p.id == id) else {
                    return (None, None);
                };
                self.pads[idx].pressed[button.index()] = pressed;
                let stick = self.pads[idx].stick;
                let mut notice = None;
                if button == m.enable && pressed {
                    self.takeover = false;
                    // The pad whose enabling button is pressed becomes active;
                    // its stick must be centred first.
                    let centred = self.pads[idx].stick_seen == [true; 2]
                        && self.shaped(stick) == PerAxis::new(0.0, 0.0);
                    self.pads[idx].armed = centred;
                    if self.active != Some(id) {
                        self.active = Some(id);
                        notice = Some(PadNotice::Active(self.pads[idx].name.clone()));
                    } else if !centred {
                        notice = Some(PadNotice::WaitingForCentre);
                    }
                }
                // Only the active pad's buttons act, E-STOP from any pad.
                if !pressed || (self.active != Some(id) && button != m.estop) {
                    return (None, notice);
                }
                let both_reset = self.pad(id).is_some_and(|p| {
                    p.pressed[m.reset[0].index()] && p.pressed[m.reset[1].index()]
                });
                let action = if button == m.estop {
                    Some(PadAction::EStop)
                } else if m.reset.contains(&button) && both_reset {
                    Some(PadAction::Reset)
                } else if button == m.stop {
                    Some(PadAction::Stop)
                } else if button == m.hold {
                    Some(PadAction::Hold)
                } else if button == m.speed_preset {
                    Some(PadAction::SpeedPreset)
                } else if button == m.step_insert {
                    Some(PadAction::Step {
                        translation: true,
                        dir: 1.0,
                    })
                } else if button == m.step_retract {
                    Some(PadAction::Step {
                        translation: true,
                        dir: -1.0,
                    })
                } else if button == m.step_rotate_positive {
                    Some(PadAction::Step {
                        translation: false,
                        dir: 1.0,
                    })
                } else if button == m.step_rotate_negative {
                    Some(PadAction::Step {
                        translation: false,
                        dir: -1.0,
                    })
                } else {
                    None
                };
                (action, notice)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mapping() -> PadMapping {
        PadMapping {
            deadzone: 0.15,
            expo: 0.5,
            enable: PadButton::LeftTrigger,
            stop: PadButton::South,
            hold: PadButton::North,
            speed_preset: PadButton::West,
            estop: PadButton::East,
            reset: [PadButton::Select, PadButton::Start],
            step_insert: PadButton::DPadUp,
            step_retract: PadButton::DPadDown,
            step_rotate_positive: PadButton::DPadLeft,
            step_rotate_negative: PadButton::DPadRight,
        }
    }

    fn connected(t: f64) -> Pads {
        let mut p = Pads::new(mapping());
        p.event(
            PadEvent::Connected {
                id: 0,
                name: "Xbox Controller".into(),
            },
            t,
        );
        p
    }

    #[test]
    fn a_stick_not_yet_reported_is_not_centred() {
        let mut p = connected(0.0);
        // Only X reported (0): Y unknown, so no centre yet.
        p.event(
            PadEvent::Stick {
                id: 0,
                stick: PadStick::LeftX,
                value: 0.0,
            },
            0.1,
        );
        button(&mut p, 0, PadButton::LeftTrigger, true, 0.2);
        p.event(
            PadEvent::Stick {
                id: 0,
                stick: PadStick::LeftY,
                value: 0.9,
            },
            0.3,
        );
        assert_eq!(p.command(0.3), PerAxis::new(0.0, 0.0));
    }

    fn stick(p: &mut Pads, id: PadId, x: f64, y: f64, t: f64) {
        p.event(
            PadEvent::Stick {
                id,
                stick: PadStick::LeftX,
                value: x,
            },
            t,
        );
        p.event(
            PadEvent::Stick {
                id,
                stick: PadStick::LeftY,
                value: y,
            },
            t,
        );
    }

    fn button(p: &mut Pads, id: PadId, b: PadButton, pressed: bool, t: f64) -> Option<PadAction> {
        p.event(
            PadEvent::Button {
                id,
                button: b,
                pressed,
            },
            t,
        )
        .0
    }

    #[test]
    fn radial_deadzone_and_expo() {
        let p = connected(0.0);
        assert_eq!(
            p.shaped((0.1, 0.1)),
            PerAxis::new(0.0, 0.0),
            "inside the deadzone"
        );
        let full = p.shaped((0.0, 1.0));
        assert!((full.trans - 1.0).abs() < 1e-12 && full.rot == 0.0);
        // Half way between deadzone and full: expo 0.5 gives 0.5*0.5 + 0.5*0.125.
        let half = p.shaped((0.0, 0.575));
        assert!((half.trans - 0.3125).abs() < 1e-9, "{half:?}");
        // Diagonal keeps its direction; left is positive rotation.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let d = p.shaped((-h, h));
        assert!(d.trans > 0.0 && d.rot > 0.0 && (d.trans - d.rot).abs() < 1e-9);
        // Beyond the unit circle stays at full.
        let over = p.shaped((1.0, 1.0));
        assert!((over.trans.hypot(over.rot) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn sticks_command_only_while_the_enabling_button_is_held() {
        let mut p = connected(0.0);
        stick(&mut p, 0, 0.0, 0.0, 0.0);
        stick(&mut p, 0, 0.0, 1.0, 0.1);
        assert_eq!(p.command(0.1), PerAxis::new(0.0, 0.0), "not enabled");
        stick(&mut p, 0, 0.0, 0.0, 0.2);
        button(&mut p, 0, PadButton::LeftTrigger, true, 0.3);
        stick(&mut p, 0, 0.0, 1.0, 0.4);
        assert_eq!(p.command(0.4).trans, 1.0);
        button(&mut p, 0, PadButton::LeftTrigger, false, 0.5);
        assert_eq!(p.command(0.5), PerAxis::new(0.0, 0.0), "released: stops");
    }

    #[test]
    fn a_deflected_stick_must_return_to_centre_first() {
        let mut p = connected(0.0);
        // Drifting stick at connect, then enabled: no motion.
        stick(&mut p, 0, 0.0, 0.6, 0.1);
        button(&mut p, 0, PadButton::LeftTrigger, true, 0.2);
        assert_eq!(p.command(0.2), PerAxis::new(0.0, 0.0));
        stick(&mut p, 0, 0.0, 0.9, 0.3);
        assert_eq!(p.command(0.3), PerAxis::new(0.0, 0.0));
        // Centre, then deflect: motion.
        stick(&mut p, 0, 0.0, 0.05, 0.4);
        stick(&mut p, 0, 0.0, 0.9, 0.5);
        assert!(p.command(0.5).trans > 0.5);
        // A new enable press while deflected needs the centre again.
        button(&mut p, 0, PadButton::LeftTrigger, false, 0.6);
        button(&mut p, 0, PadButton::LeftTrigger, true, 0.7);
        assert_eq!(p.command(0.7), PerAxis::new(0.0, 0.0));
    }

    #[test]
    fn disconnect_stops_and_reconnect_does_not_resume() {
        let mut p = connected(0.0);
        stick(&mut p, 0, 0.0, 0.0, 0.0);
        button(&mut p, 0, PadButton::LeftTrigger, true, 0.1);
        stick(&mut p, 0, 0.0, 1.0, 0.2);
        assert!(p.command(0.2).trans > 0.0);
        let (_, n) = p.event(PadEvent::Disconnected { id: 0 }, 0.3);
        assert_eq!(
            n,
            Some(PadNotice::Disconnected {
                name: "Xbox Controller".into(),
                moving: true
            })
        );
        assert_eq!(p.command(0.3), PerAxis::new(0.0, 0.0));
        p.event(
            PadEvent::Connected {
                id: 0,
                name: "Xbox Controller".into(),
            },
            0.4,
        );
        // The OS may report the held trigger and deflected stick again.
        button(&mut p, 0, PadButton::LeftTrigger, true, 0.41);
        stick(&mut p, 0, 0.0, 1.0, 0.42);
        assert_eq!(p.command(0.42), PerAxis::new(0.0, 0.0));
    }

    #[test]
    fn a_silent_pad_thread_commands_nothing() {
        let mut p = connected(0.0);
        stick(&mut p, 0, 0.0, 0.0, 0.0);
        button(&mut p, 0, PadButton::LeftTrigger, true, 0.0);
        stick(&mut p, 0, 0.0, 1.0, 0.0);
        assert!(p.command(0.1).trans > 0.0);
        assert_eq!(
            p.command(0.1 + PAD_SILENCE_S + 0.01),
            PerAxis::new(0.0, 0.0)
        );
        p.event(PadEvent::Heartbeat, 0.5);
        assert!(p.command(0.5).trans > 0.0);
    }

    #[test]
    fn the_pad_whose_enable_is_pressed_becomes_active() {
        let mut p = connected(0.0);
        p.event(
            PadEvent::Connected {
                id: 1,
                name: "Second".into(),
            },
            0.0,
        );
        assert_eq!(p.active_name(), Some("Xbox Controller"));
        // The inactive pad's buttons do nothing, but its E-STOP does.
        assert_eq!(button(&mut p, 1, PadButton::South, true, 0.1), None);
        assert_eq!(
            button(&mut p, 1, PadButton::East, true, 0.1),
            Some(PadAction::EStop)
        );
        let (_, n) = p.event(
            PadEvent::Button {
                id: 1,
                button: PadButton::LeftTrigger,
                pressed: true,
            },
            0.2,
        );
        assert_eq!(n, Some(PadNotice::Active("Second".into())));
        assert_eq!(p.active_name(), Some("Second"));
    }

    #[test]
    fn buttons_map_to_actions_and_reset_needs_both_buttons() {
        let mut p = connected(0.0);
        assert_eq!(
            button(&mut p, 0, PadButton::South, true, 0.0),
            Some(PadAction::Stop)
        );
        assert_eq!(
            button(&mut p, 0, PadButton::North, true, 0.0),
            Some(PadAction::Hold)
        );
        assert_eq!(
            button(&mut p, 0, PadButton::West, true, 0.0),
            Some(PadAction::SpeedPreset)
        );
        assert_eq!(
            button(&mut p, 0, PadButton::East, true, 0.0),
            Some(PadAction::EStop)
        );
        assert_eq!(button(&mut p, 0, PadButton::Select, true, 0.0), None);
        assert_eq!(
            button(&mut p, 0, PadButton::Start, true, 0.0),
            Some(PadAction::Reset)
        );
        assert_eq!(
            button(&mut p, 0, PadButton::DPadLeft, true, 0.0),
            Some(PadAction::Step {
                translation: false,
                dir: 1.0
            })
        );
        // Releases do nothing.
        assert_eq!(button(&mut p, 0, PadButton::South, false, 0.0), None);
    }
}
