//! Operator input, the first floor of the data path: what the terminal and
//! the gamepads send, the key bindings and the gamepad's shaping and arming.
//! Nothing here knows the robot beyond its axes.

pub mod keys;
pub mod pad;
mod terminal;

pub use terminal::{Input, KeyKind, Signal};
