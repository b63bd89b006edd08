//! The roboEVI robot's firmware logic, written once: a board build wraps
//! it (USB CDC, I2C, two output pins, a timer), and `roboevi firmware-sim`
//! runs the same code with simulated drivers and valves.
//!
//! - [`machine`]: protocol 3's firmware side (`assets/PROTOCOL.md`) as a
//!   pure state machine, time passed in.
//! - [`tic`]: the Pololu Tic 36v4 drivers over I2C, on `embedded-hal` 1.0.
//! - [`board`]: one cycle on real hardware: read the drivers, run the
//!   machine, send its commands, drive the valves.
//!
//! `#![no_std]`, no allocation: the machine's whole state is one value
//! whose size `cargo bench -p roboevi-firmware` reports.

#![cfg_attr(not(test), no_std)]

pub mod board;
pub mod machine;
pub mod tic;
pub mod units;

pub use machine::{CycleOutput, DriverCommand, Firmware, Identity, ROBOEVI, Readings, TicReading};
