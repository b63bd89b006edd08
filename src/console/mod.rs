//! The operator console: model, update, view and the event loop around them.

pub mod gamepad;
pub mod jog;
pub mod keys;
pub mod model;
pub mod pad;
pub mod replay;
pub mod runtime;
pub mod terminal;
pub mod theme;
pub mod trial;
pub mod view;

pub use model::{Input, KeyKind, Mode, Model, Msg};
pub use runtime::{Harness, Runtime, run};
