//! The wire's units (mm, deg, per second) and the Tic's (microsteps,
//! microsteps per 10,000 s, microsteps per second per 100 s: Tic user's
//! guide, section 8, "Set target velocity", "Set max speed", "Set max
//! acceleration").

/// The Tic 36v4's highest "max speed" setting: 500,000,000 microsteps per
/// 10,000 s, a 50 kHz step rate (user's guide, section 4.3 / 8).
pub const TIC_MAX_SPEED: i32 = 500_000_000;

/// One axis's conversions and limits, in the wire's units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisUnits {
    /// Microsteps per mm (translation) or per deg (rotation).
    pub microsteps: f32,
    /// Stroke: hard ends at +-stroke/2.
    pub stroke: f32,
    pub top_speed: f32,
    pub acceleration: f32,
}

impl AxisUnits {
    pub fn new(microsteps: f32, stroke: f32, top_speed: f32, acceleration: f32) -> Self {
        AxisUnits {
            microsteps,
            stroke,
            top_speed,
            acceleration,
        }
    }

    /// A position in microsteps (rounded, saturating).
    pub fn steps(&self, x: f32) -> i32 {
        round_to_i32(x * self.microsteps)
    }

    /// A velocity in microsteps per 10,000 s (rounded, saturating).
    pub fn speed(&self, v: f32) -> i32 {
        round_to_i32(v * self.microsteps * 10_000.0)
    }

    /// A count of microsteps as a position.
    pub fn position(&self, steps: i32) -> f32 {
        steps as f32 / self.microsteps
    }

    /// A Tic velocity as mm/s or deg/s.
    pub fn velocity(&self, speed: i32) -> f32 {
        speed as f32 / (self.microsteps * 10_000.0)
    }

    /// The Tic's "max speed" for the top speed, capped at what a Tic can do.
    pub fn max_speed(&self) -> u32 {
        self.speed(self.top_speed).clamp(0, TIC_MAX_SPEED) as u32
    }

    /// The Tic's "max acceleration" and "max deceleration": microsteps per
    /// second per 100 s.
    pub fn max_acceleration(&self) -> u32 {
        round_to_i32(self.acceleration * self.microsteps * 100.0).max(0) as u32
    }
}

fn round_to_i32(x: f32) -> i32 {
    // `as` saturates and maps NaN to 0.
    libm::roundf(x) as i32
}
