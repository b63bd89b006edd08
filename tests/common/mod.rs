//! Helpers shared by the tests that drive the whole console.

use roboevi::link::{Link, LinkError, SimLink};
use roboevi::robot::{Setpoint, Telemetry};

/// The simulator behind a link that delivers no telemetry in given windows.
pub struct Dropout {
    pub sim: SimLink,
    /// Windows of console time without telemetry.
    pub off: Vec<(f64, f64)>,
}

impl Link for Dropout {
    fn name(&self) -> String {
        "DROPOUT".into()
    }
    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError> {
        let t = self.sim.read(now_s);
        match self.off.iter().find(|&&(a, b)| now_s >= a && now_s < b) {
            Some(&(a, _)) => Err(LinkError::Stale { age_s: now_s - a }),
            None => t,
        }
    }
    fn write(&mut self, sp: &Setpoint, now_s: f64) -> Result<(), LinkError> {
        self.sim.write(sp, now_s)
    }
    fn set_exchange(&mut self, free: bool) {
        self.sim.set_exchange(free)
    }
    fn arm(&mut self) {
        self.sim.arm()
    }
    fn take_faults(&mut self) -> Vec<String> {
        self.sim.take_faults()
    }
}
