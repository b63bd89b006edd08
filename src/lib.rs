//! roboevi: the operator console for the roboEVI endovascular robot.
//!
//! Data flows one way: operator input -> intent -> drive (alternating grip
//! control) -> link (simulator or serial firmware) -> telemetry -> model ->
//! screen. The drive and the simulator are pure: time is passed in.

pub mod cli;
pub mod config;
pub mod console;
pub mod control;
pub mod drive;
pub mod experiment;
pub mod input;
pub mod link;
pub mod protocol;
pub mod record;
pub mod remote;
pub mod robot;
pub mod sim;
