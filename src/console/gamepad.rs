//! The gamepad thread: gilrs events, turned into `PadEvent`s for the model.
//! It waits on gilrs with a timeout and sends a heartbeat each time it
//! wakes, so the console notices a thread that has died.

use super::model::Msg;
use crate::input::pad::{PadButton, PadEvent, PadStick};
use gilrs::{Axis, Button, EventType, GilrsBuilder};
use std::time::Duration;

fn button(b: Button) -> Option<PadButton> {
    Some(match b {
        Button::South => PadButton::South,
        Button::East => PadButton::East,
        Button::North => PadButton::North,
        Button::West => PadButton::West,
        Button::LeftTrigger => PadButton::LeftTrigger,
        Button::LeftTrigger2 => PadButton::LeftTrigger2,
        Button::RightTrigger => PadButton::RightTrigger,
        Button::RightTrigger2 => PadButton::RightTrigger2,
        Button::Select => PadButton::Select,
        Button::Start => PadButton::Start,
        Button::Mode => PadButton::Mode,
        Button::LeftThumb => PadButton::LeftThumb,
        Button::RightThumb => PadButton::RightThumb,
        Button::DPadUp => PadButton::DPadUp,
        Button::DPadDown => PadButton::DPadDown,
        Button::DPadLeft => PadButton::DPadLeft,
        Button::DPadRight => PadButton::DPadRight,
        _ => return None,
    })
}

/// Events for one gilrs event (a D-pad reported as an axis gives presses).
fn events(id: usize, ev: EventType, out: &mut Vec<PadEvent>) {
    match ev {
        EventType::ButtonPressed(b, _) | EventType::ButtonReleased(b, _) => {
            if let Some(button) = button(b) {
                let pressed = matches!(ev, EventType::ButtonPressed(..));
                out.push(PadEvent::Button {
                    id,
                    button,
                    pressed,
                });
            }
        }
        EventType::AxisChanged(Axis::LeftStickX, v, _) => out.push(PadEvent::Stick {
            id,
            stick: PadStick::LeftX,
            value: v as f64,
        }),
        EventType::AxisChanged(Axis::LeftStickY, v, _) => out.push(PadEvent::Stick {
            id,
            stick: PadStick::LeftY,
            value: v as f64,
        }),
        EventType::AxisChanged(axis @ (Axis::DPadX | Axis::DPadY), v, _) => {
            let (neg, pos) = if axis == Axis::DPadX {
                (PadButton::DPadLeft, PadButton::DPadRight)
            } else {
                (PadButton::DPadDown, PadButton::DPadUp)
            };
            out.push(PadEvent::Button {
                id,
                button: neg,
                pressed: v < -0.5,
            });
            out.push(PadEvent::Button {
                id,
                button: pos,
                pressed: v > 0.5,
            });
        }
        EventType::Disconnected => out.push(PadEvent::Disconnected { id }),
        _ => {}
    }
}

/// Starts reading gamepads. If gilrs cannot start, the console is told why
/// and runs on the keyboard.
///
/// `send` blocks while the console is behind (the gamepad's state changes
/// are never dropped: the last one is where the stick is). `estop`: the
/// E-STOP button, counted on `latch` the moment it is read.
pub fn spawn(
    send: impl Fn(Msg) -> bool + Send + 'static,
    estop: PadButton,
    latch: std::sync::Arc<crate::control::StopLatch>,
) {
    let _ = std::thread::Builder::new()
        .name("gamepad".into())
        .spawn(move || {
            // Our own deadzone and expo apply, not the device's.
            let mut gilrs = match GilrsBuilder::new().with_default_filters(false).build() {
                Ok(g) => g,
                Err(e) => {
                    let _ = send(Msg::PadUnavailable(e.to_string()));
                    return;
                }
            };
            let mut out = Vec::new();
            let connected = |out: &mut Vec<PadEvent>, id: usize, pad: gilrs::Gamepad<'_>| {
                out.push(PadEvent::Connected {
                    id,
                    name: pad.name().to_string(),
                });
                // Where the stick is now: it must be seen centred before it may
                // command anything.
                for (axis, stick) in [
                    (Axis::LeftStickX, PadStick::LeftX),
                    (Axis::LeftStickY, PadStick::LeftY),
                ] {
                    out.push(PadEvent::Stick {
                        id,
                        stick,
                        value: pad.value(axis) as f64,
                    });
                }
            };
            for (id, pad) in gilrs.gamepads() {
                connected(&mut out, usize::from(id), pad);
            }
            loop {
                match gilrs.next_event_blocking(Some(Duration::from_millis(50))) {
                    Some(ev) => {
                        let id = usize::from(ev.id);
                        if ev.event == EventType::Connected {
                            connected(&mut out, id, gilrs.gamepad(ev.id));
                        } else {
                            events(id, ev.event, &mut out);
                        }
                    }
                    None => out.push(PadEvent::Heartbeat),
                }
                for e in out.drain(..) {
                    if let PadEvent::Button {
                        button,
                        pressed: true,
                        ..
                    } = e
                    {
                        if button == estop {
                            latch.estop_read();
                        }
                    }
                    if !send(Msg::Pad(e)) {
                        return;
                    }
                }
            }
        });
}
