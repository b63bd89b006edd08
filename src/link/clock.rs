//! Real time for the edges: the control loop and the serial link read it;
//! the drive and the simulator are given time, never read it.

use std::time::Instant;

/// A console clock: seconds since the console started.
#[derive(Clone, Copy, Debug)]
pub struct Clock {
    start: Instant,
}

impl Clock {
    pub fn start() -> Self {
        Clock {
            start: Instant::now(),
        }
    }

    pub fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

impl Default for Clock {
    fn default() -> Self {
        Clock::start()
    }
}
