//! The machine on real hardware, one cycle at a time: read the four Tics,
//! run the machine, send each Tic its command, drive the two valves. What
//! a board build adds: the USB CDC port, a timer that calls
//! [`Board::cycle`] every `cycle_ms`, and the I2C bus shared by the four
//! Tics (for instance with `embedded-hal-bus`).

use crate::machine::{Firmware, Readings};
use crate::tic::Tic;
use embedded_hal::digital::OutputPin;
use pololu_tic::{HandlerError, TicBase};
use roboevi_protocol::Frame;

/// Which pin level a board's valves clamp at. Said once, per board: the
/// valve's own code tells which (Festo's "3/2O" is normally open, "3/2G"
/// normally closed), and the wrong setting releases where it should clamp.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ValvePolarity {
    /// The paper's Festo MHA2-M1H-3/2O-2-K: with its coil unpowered the
    /// supply reaches the membrane and the gripper clamps. Pin low (or an
    /// unpowered, booting board) clamps; high releases.
    #[default]
    NormallyOpen,
    /// A normally-closed valve ("3/2G"): pin high clamps, low releases.
    NormallyClosed,
}

impl ValvePolarity {
    /// The pin level that clamps (true: high).
    pub fn clamps_high(self) -> bool {
        self == ValvePolarity::NormallyClosed
    }
}

impl core::str::FromStr for ValvePolarity {
    type Err = &'static str;

    /// `normally-open` or `normally-closed`, as a board's setting says.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "normally-open" => Ok(ValvePolarity::NormallyOpen),
            "normally-closed" => Ok(ValvePolarity::NormallyClosed),
            _ => Err(
                "valve polarity: not a polarity this board knows (normally-open or normally-closed)",
            ),
        }
    }
}

/// A board's analog air-pressure sensor read against a threshold: the
/// supply is up while the pressure is at or above it. The paper's grippers
/// clamp at 1 bar; the threshold must lie within the range a membrane can
/// still hold at, `MIN_BAR` to `MAX_BAR`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AirThreshold {
    bar: f32,
}

impl AirThreshold {
    /// Below this a membrane holds nothing worth the name.
    pub const MIN_BAR: f32 = 0.2;
    /// Above the supply's own pressure the supply would never read as up.
    pub const MAX_BAR: f32 = 1.0;

    /// The threshold, or the one line that names what is wrong with it.
    pub fn new(bar: f32) -> Result<Self, &'static str> {
        if (Self::MIN_BAR..=Self::MAX_BAR).contains(&bar) {
            Ok(AirThreshold { bar })
        } else {
            Err(
                "air threshold: must be a pressure from 0.2 to 1.0 bar (the grippers clamp at 1 bar)",
            )
        }
    }

    /// The supply is up at this reading (bar); a reading that is not a
    /// number (a broken sensor) is not.
    pub fn up(&self, reading_bar: f32) -> bool {
        reading_bar >= self.bar
    }
}

/// Four Tics `[cart][axis]`, two valve outputs, the machine.
///
/// The board never waits on its USB port: a frame the port cannot take at
/// once is dropped and told to [`Firmware::frame_unsent`] (telemetry counts
/// it), since a cycle that waits on a write stops the watchdog and the
/// braking with it.
pub struct Board<T, P> {
    pub tics: [[Tic<T>; 2]; 2],
    pub valves: [P; 2],
    pub machine: Firmware,
    pub polarity: ValvePolarity,
}

impl<T: TicBase, P: OutputPin> Board<T, P> {
    /// At power-up: the valves as the machine has them (both clamped after
    /// [`Firmware::boot`]; as they were kept after
    /// [`Firmware::boot_with_valves`], so that a restart never closes a
    /// gripper on a cart that may still move), then each Tic's limits. The
    /// first cycle tells every Tic to rest. A Tic that does not answer is
    /// reported by the first cycle (as a serial error) rather than stopping
    /// the boot.
    pub fn new(
        machine: Firmware,
        tics: [[Tic<T>; 2]; 2],
        valves: [P; 2],
        polarity: ValvePolarity,
    ) -> Self {
        let mut board = Board {
            tics,
            valves,
            machine,
            polarity,
        };
        board.drive_valves(board.machine.valves());
        let units = [
            board.machine.identity().units(0),
            board.machine.identity().units(1),
        ];
        for cart in &mut board.tics {
            for (a, tic) in cart.iter_mut().enumerate() {
                let _ = tic.setup(&units[a]);
            }
        }
        board
    }

    /// Each valve straight to its level: a pin is set once, so a valve
    /// never passes through the other state on the way.
    fn drive_valves(&mut self, clamp: [bool; 2]) {
        let high = self.polarity.clamps_high();
        for (pin, clamp) in self.valves.iter_mut().zip(clamp) {
            // A pin that fails leaves its valve as it was: grips kept.
            let _ = if clamp == high {
                pin.set_high()
            } else {
                pin.set_low()
            };
        }
    }

    /// Bytes from the USB port.
    pub fn receive(&mut self, bytes: &[u8], now_us: u64, reply: impl FnMut(&[u8])) {
        if self.machine.receive(bytes, now_us, reply) {
            for tic in self.tics.iter_mut().flatten() {
                // One that fails still holds in safe start: the host sees
                // its bit and holds.
                let _ = tic.start();
            }
        }
    }

    /// One cycle due at `now_us`; returns the telemetry frame to send.
    pub fn cycle(&mut self, now_us: u64) -> Frame {
        let mut readings: Readings = [[None; 2]; 2];
        for (c, cart) in self.tics.iter_mut().enumerate() {
            for (a, tic) in cart.iter_mut().enumerate() {
                readings[c][a] = tic.read().ok();
            }
        }
        let out = self.machine.cycle(now_us, &readings);
        for (c, cart) in self.tics.iter_mut().enumerate() {
            for (a, tic) in cart.iter_mut().enumerate() {
                // A failed command shows next cycle, when the Tic's
                // variables cannot be read either.
                let _: Result<(), HandlerError> = tic.command(out.drivers[c][a]);
            }
        }
        self.drive_valves(out.clamp);
        out.telemetry
    }
}
