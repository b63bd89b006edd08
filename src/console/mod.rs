//! The operator console: model, update, view and the event loop around them.

pub mod gamepad;
pub mod jog;
pub mod mode;
pub mod model;
pub mod replay;
pub mod runtime;
pub mod session;
pub mod terminal;
pub mod theme;
pub mod trial;
pub mod view;

pub use crate::input::{keys, pad};
pub use model::{Input, KeyKind, Mode, Model, Msg};
pub use runtime::{Harness, Runtime, run};
pub use session::SessionRecorder;
