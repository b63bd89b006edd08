//! Referencing the carts (`assets/PROTOCOL.md`, "Referencing"): until both
//! carts' positions are known no axis moves; on the operator's
//! confirmation the firmware finds each cart's limit switches in turn.
//!
//! Referencing moves a cart over its whole stroke, so it must hold nothing:
//! with an instrument held, one cart at a time references while the other
//! holds the instrument still (clamping first if it was not), and clamps
//! again at home before the other cart's turn; with no instrument (both
//! grippers open, confirmed by the operator) each cart references in turn,
//! both grippers staying open. Every axis is told to rest throughout: the
//! firmware moves the referencing cart by itself.

use crate::robot::{
    CartId, CartSetpoint, GripCommand, GripState, PerCart, Reference, Setpoint, Telemetry,
};
use serde::{Deserialize, Serialize};

/// Where the referencing is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub enum ReferencePhase {
    /// This cart clamps, at rest, to hold the instrument for the other.
    HolderClamps(CartId),
    /// This cart releases, at rest; the other holds.
    Releases(CartId),
    /// The firmware is asked to reference this cart.
    Requested(CartId),
    /// The firmware finds this cart's limit switches and brings it home.
    Homing(CartId),
    /// The firmware did not start referencing this cart within
    /// `START_TIMEOUT_S`: the host stopped asking; every axis holds until
    /// the operator stops (which ends the referencing) and starts it again.
    Unanswered(CartId),
    /// Referenced, at home: this cart clamps again.
    Clamps(CartId),
    /// Both carts referenced.
    Done,
}

impl ReferencePhase {
    pub fn describe(self) -> String {
        match self {
            ReferencePhase::HolderClamps(c) => format!("cart {c} clamps to hold the instrument"),
            ReferencePhase::Releases(c) => format!("cart {c} releases"),
            ReferencePhase::Requested(c) => format!("cart {c}: asking the firmware"),
            ReferencePhase::Homing(c) => format!("cart {c} finds its limit switches"),
            ReferencePhase::Unanswered(c) => format!(
                "cart {c}: the firmware did not start referencing within {START_TIMEOUT_S:.0} s; stop, then start referencing again to retry"
            ),
            ReferencePhase::Clamps(c) => format!("cart {c} clamps at home"),
            ReferencePhase::Done => "done".into(),
        }
    }
}

/// The referencing in progress.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Referencing {
    pub phase: ReferencePhase,
    /// An instrument is held (a gripper was engaged at the start): one cart
    /// at a time, the other clamped.
    held: bool,
    /// Robot time the last `reference` message was asked for.
    asked_s: f64,
    /// Robot time the present `Requested` phase began.
    requested_s: f64,
}

/// The `reference` message is repeated this often while the firmware has
/// not started (a frame lost on the line).
const ASK_AGAIN_S: f64 = 0.2;

/// How long the firmware may take to start referencing a cart once asked
/// (it starts at the next message it reads): past this the host gives up
/// and says so, instead of asking for ever.
pub const START_TIMEOUT_S: f64 = 2.0;

fn referenced(tel: &Telemetry, c: CartId) -> bool {
    tel.carts[c].reference == Reference::Referenced
}

impl Referencing {
    /// Starts from the grippers as they are: any engaged means an
    /// instrument is held.
    pub fn new(tel: &Telemetry) -> Self {
        let held = CartId::ALL
            .iter()
            .any(|&c| tel.carts[c].grip != GripState::Released);
        let mut r = Referencing {
            phase: ReferencePhase::Done,
            held,
            asked_s: f64::NEG_INFINITY,
            requested_s: tel.time_s,
        };
        r.phase = r.next(tel);
        r
    }

    /// No instrument is held: the operator confirmed referencing with both
    /// grippers open, so the robot is told that none holds on purpose.
    pub fn instrument_free(&self) -> bool {
        !self.held
    }

    /// The first step for the next cart that is not referenced.
    fn next(&self, tel: &Telemetry) -> ReferencePhase {
        let Some(&c) = CartId::ALL.iter().find(|&&c| !referenced(tel, c)) else {
            return ReferencePhase::Done;
        };
        if !self.held {
            ReferencePhase::Requested(c)
        } else if tel.carts[c.other()].grip != GripState::Clamped {
            ReferencePhase::HolderClamps(c.other())
        } else {
            ReferencePhase::Releases(c)
        }
    }

    /// One control step: the phase advanced from the telemetry, the
    /// setpoint for it (every axis at rest) and the cart to send a
    /// `reference` message for, if one is due.
    pub fn step(&mut self, tel: &Telemetry, last: &Setpoint) -> (Setpoint, Option<CartId>) {
        use ReferencePhase::*;
        let grip = |c: CartId| tel.carts[c].grip;
        let before = self.phase;
        self.phase = match self.phase {
            HolderClamps(h) if grip(h) == GripState::Clamped => self.next(tel),
            Releases(c) if grip(c) == GripState::Released => Requested(c),
            Requested(c) if tel.carts[c].reference == Reference::Referencing => Homing(c),
            Requested(c) | Homing(c) if referenced(tel, c) => {
                if self.held {
                    Clamps(c)
                } else {
                    self.next(tel)
                }
            }
            // Ended unfinished by the firmware (a stop): ask again.
            Homing(c) if tel.carts[c].reference == Reference::Unreferenced => Requested(c),
            Clamps(c) if grip(c) == GripState::Clamped => self.next(tel),
            Requested(c) if tel.time_s - self.requested_s >= START_TIMEOUT_S => Unanswered(c),
            p => p,
        };
        if matches!(self.phase, Requested(_)) && !matches!(before, Requested(_)) {
            self.requested_s = tel.time_s;
        }
        // Grips: as they were, except what the phase changes; with no
        // instrument, both open throughout.
        let mut grips = PerCart(CartId::ALL.map(|c| {
            if self.held {
                last.carts[c].grip
            } else {
                GripCommand::Release
            }
        }));
        match self.phase {
            HolderClamps(h) => grips[h] = GripCommand::Clamp,
            Releases(c) | Requested(c) | Homing(c) | Unanswered(c) => {
                grips[c] = GripCommand::Release;
                if self.held {
                    grips[c.other()] = GripCommand::Clamp;
                }
            }
            Clamps(c) => {
                grips[c] = GripCommand::Clamp;
                grips[c.other()] = GripCommand::Clamp;
            }
            Done => {}
        }
        let ask = match self.phase {
            Requested(c) if tel.time_s - self.asked_s >= ASK_AGAIN_S => {
                self.asked_s = tel.time_s;
                Some(c)
            }
            _ => None,
        };
        let setpoint = Setpoint {
            carts: PerCart(CartId::ALL.map(|c| CartSetpoint::rest(grips[c]))),
        };
        (setpoint, ask)
    }
}
