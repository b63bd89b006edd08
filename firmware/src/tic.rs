//! One Pololu Tic 36v4 over I2C, as the machine uses it: the commands of
//! the Tic user's guide (Pololu document 0J71), section 8 "Command
//! reference", encoded as its section 10 "I²C command encoding" says, by
//! the `pololu_tic` crate; the variables read in two block reads (section
//! 7 "Variable reference").
//!
//! Why two block reads and not the crate's one-variable getters: a cycle
//! reads four variables of four Tics; one transfer per variable would be
//! sixteen transfers of up to 1.5 ms of clock stretching each (section
//! 10, "Clock stretching"), which a 5 ms cycle cannot afford.

use crate::machine::{DriverCommand, TicReading};
use crate::units::AxisUnits;
use core::time::Duration;
use pololu_tic::{Command, HandlerError, TicBase};

/// Variable offsets (section 7): operation state (u8) 0x00, misc flags 1
/// (u8) 0x01, error status (u16) 0x02; current position (i32) 0x22,
/// current velocity (i32) 0x26.
pub const STATUS_OFFSET: u8 = 0x00;
pub const MOTION_OFFSET: u8 = 0x22;

/// Section 10, "Block read": above the standard 100 kHz the bus must stay
/// idle for 100 µs after a block read.
pub const AFTER_READ: Duration = Duration::from_micros(100);

/// The default I2C addresses a roboEVI board gives its four Tics ("device
/// number", a Tic setting), `[cart][axis]`: 14 is the Tic's default.
pub const ADDRESSES: [[u8; 2]; 2] = [[14, 15], [16, 17]];

/// One Tic and what the machine asks of it.
pub struct Tic<T> {
    tic: T,
}

impl<T: TicBase> Tic<T> {
    pub fn new(tic: T) -> Self {
        Tic { tic }
    }

    /// The driver back (for tests and board code).
    pub fn release(self) -> T {
        self.tic
    }

    /// At boot: the speed and acceleration limits of the robot's
    /// parameters ("Set max speed", "Set max acceleration", "Set max
    /// deceleration": these last until the Tic resets; the board's stored
    /// settings should say the same).
    pub fn setup(&mut self, units: &AxisUnits) -> Result<(), HandlerError> {
        self.tic.set_max_speed(units.max_speed())?;
        self.tic.set_max_accel(units.max_acceleration())?;
        self.tic.set_max_decel(units.max_acceleration())
    }

    /// On arm: "Energize", then "Exit safe start".
    pub fn start(&mut self) -> Result<(), HandlerError> {
        self.tic.energize()?;
        self.tic.exit_safe_start()
    }

    /// This cycle's command, then "Reset command timeout" (the Tic's own
    /// command timeout is the firmware's second watchdog).
    pub fn command(&mut self, command: DriverCommand) -> Result<(), HandlerError> {
        match command {
            DriverCommand::Velocity(v) => self.tic.set_target_velocity(v)?,
            DriverCommand::Position(x) => self.tic.set_target_position(x)?,
            DriverCommand::GoHomeReverse => self.tic.go_home_reverse()?,
            DriverCommand::Homing => {}
            DriverCommand::Halt => self.tic.halt_and_hold()?,
        }
        self.tic.reset_command_timeout()
    }

    /// Its variables of this cycle.
    pub fn read(&mut self) -> Result<TicReading, HandlerError> {
        let mut status = [0u8; 4];
        self.tic
            .block_read(Command::GetVariable, STATUS_OFFSET, &mut status)?;
        self.tic.delay(AFTER_READ);
        let mut motion = [0u8; 8];
        self.tic
            .block_read(Command::GetVariable, MOTION_OFFSET, &mut motion)?;
        self.tic.delay(AFTER_READ);
        Ok(TicReading {
            misc_flags: status[1],
            error_status: u16::from_le_bytes([status[2], status[3]]),
            position: i32::from_le_bytes([motion[0], motion[1], motion[2], motion[3]]),
            velocity: i32::from_le_bytes([motion[4], motion[5], motion[6], motion[7]]),
        })
    }
}
