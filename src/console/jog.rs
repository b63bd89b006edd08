//! Hold-to-jog that is safe in every terminal, as a pure function of timed
//! key events.
//!
//! - `Native`: the terminal reports key releases (kitty keyboard protocol).
//!   Motion lasts while the key is held and stops on its release. A held key
//!   keeps a short deadline that the console refreshes while the key is down,
//!   so a lost release (or a stalled console) still ends the motion.
//! - `RepeatTimeout`: no release events (tmux, SSH, most terminals). A single
//!   press moves one step; continuous motion runs only while auto-repeat keeps
//!   arriving, and stops `timeout` after the last repeat.
//!
//! Either way the result is a deadline per axis: the control loop stops the
//! axis at its deadline by itself.

use crate::control::AxisJog;
use crate::robot::{Axis, PerAxis};

/// How key releases are detected.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReleaseMode {
    Native,
    RepeatTimeout { timeout_s: f64 },
}

impl ReleaseMode {
    pub fn describe(&self) -> String {
        match self {
            ReleaseMode::Native => "native release".into(),
            ReleaseMode::RepeatTimeout { timeout_s } => {
                format!("repeat timeout {:.0} ms", timeout_s * 1000.0)
            }
        }
    }
}

/// How long a held key's motion lasts without a refresh (native mode).
pub const HELD_DEADLINE_S: f64 = 0.1;

/// A held key whose terminal sends neither a repeat nor a release for this
/// long counts as released (native mode): a lost release event cannot keep
/// the instrument moving. Longer than any auto-repeat delay (~660 ms).
pub const HELD_SILENCE_S: f64 = 0.7;

#[derive(Clone, Debug, PartialEq)]
pub struct Jog {
    mode: ReleaseMode,
    /// Direction (+1 or -1) of the key held down on each axis, with the time
    /// of its last press or repeat (native).
    held: PerAxis<Option<(f64, f64)>>,
    axes: PerAxis<AxisJog>,
}

impl Jog {
    pub fn new(mode: ReleaseMode) -> Self {
        Jog {
            mode,
            held: PerAxis::new(None, None),
            axes: PerAxis::default(),
        }
    }

    pub fn mode(&self) -> ReleaseMode {
        self.mode
    }

    /// A key press (in `RepeatTimeout` mode an auto-repeat looks the same).
    /// `speed` > 0 in axis units per second, `step` the single-press distance.
    pub fn press(&mut self, axis: Axis, dir: f64, speed: f64, step: f64, now_s: f64) {
        let j = &mut self.axes[axis];
        match self.mode {
            ReleaseMode::Native => self.hold(axis, dir, speed, now_s),
            ReleaseMode::RepeatTimeout { timeout_s } => {
                let moving_this_way = now_s < j.until_s && j.velocity * dir > 0.0;
                if moving_this_way {
                    j.velocity = dir * speed;
                    j.until_s = j.until_s.max(now_s + timeout_s);
                    // Auto-repeat: continuous motion now, not a step.
                    j.exact = false;
                } else {
                    *j = AxisJog {
                        velocity: dir * speed,
                        until_s: now_s + step / speed,
                        since_s: now_s,
                        exact: true,
                    };
                }
            }
        }
    }

    /// Exactly one step, whatever the mode (a gamepad's D-pad).
    pub fn step(&mut self, axis: Axis, dir: f64, speed: f64, step: f64, now_s: f64) {
        self.held[axis] = None;
        self.axes[axis] = AxisJog {
            velocity: dir * speed,
            until_s: now_s + step / speed,
            since_s: now_s,
            exact: true,
        };
    }

    /// A repeat event, reported as such (native mode only).
    pub fn repeat(&mut self, axis: Axis, dir: f64, speed: f64, now_s: f64) {
        if self.mode == ReleaseMode::Native {
            self.hold(axis, dir, speed, now_s);
        }
    }

    /// A key held (native): moving while it stays down, the same motion
    /// going on across repeats.
    fn hold(&mut self, axis: Axis, dir: f64, speed: f64, now_s: f64) {
        let j = &mut self.axes[axis];
        let same = self.held[axis].is_some_and(|(d, _)| d == dir) && now_s < j.until_s;
        let since_s = if same { j.since_s } else { now_s };
        self.held[axis] = Some((dir, now_s));
        *j = AxisJog {
            velocity: dir * speed,
            until_s: now_s + HELD_DEADLINE_S,
            since_s,
            exact: false,
        };
    }

    /// A key release (native mode only): motion on that axis stops now.
    pub fn release(&mut self, axis: Axis, dir: f64, now_s: f64) {
        if self.held[axis].is_some_and(|(d, _)| d == dir) {
            self.held[axis] = None;
            self.axes[axis].until_s = now_s;
        }
    }

    /// Everything stops now: stop key, focus lost, E-STOP.
    pub fn stop_all(&mut self, now_s: f64) {
        self.held = PerAxis::new(None, None);
        for axis in Axis::ALL {
            self.axes[axis].until_s = self.axes[axis].until_s.min(now_s);
        }
    }

    /// Called regularly: keeps held keys moving (native) at `speed`.
    pub fn refresh(&mut self, speed: PerAxis<f64>, now_s: f64) {
        for axis in Axis::ALL {
            if let Some((dir, last_s)) = self.held[axis] {
                if now_s - last_s < HELD_SILENCE_S {
                    let j = &mut self.axes[axis];
                    j.velocity = dir * speed[axis];
                    j.until_s = now_s + HELD_DEADLINE_S;
                } else {
                    self.held[axis] = None;
                }
            } else if now_s < self.axes[axis].until_s {
                // A speed change applies to motion under way.
                let v = self.axes[axis].velocity;
                self.axes[axis].velocity = v.signum() * speed[axis];
                if speed[axis] > 0.0 && v != 0.0 && self.mode != ReleaseMode::Native {
                    // Keep a step's distance when its speed changes.
                    let left = self.axes[axis].until_s - now_s;
                    self.axes[axis].until_s = now_s + left * v.abs() / speed[axis];
                }
            }
        }
    }

    pub fn axes(&self) -> PerAxis<AxisJog> {
        self.axes
    }

    /// Whether any axis is asked to move at `now_s`.
    pub fn active(&self, now_s: f64) -> bool {
        Axis::ALL
            .iter()
            .any(|&a| now_s < self.axes[a].until_s && self.axes[a].velocity != 0.0)
    }

    /// The velocity asked for at `now_s` (for display).
    pub fn velocity(&self, now_s: f64) -> PerAxis<f64> {
        self.axes
            .map(|_, j| if now_s < j.until_s { j.velocity } else { 0.0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: Axis = Axis::Translation;
    const R: Axis = Axis::Rotation;

    fn repeat_mode() -> Jog {
        Jog::new(ReleaseMode::RepeatTimeout { timeout_s: 0.15 })
    }

    /// Distance covered by a jog's deadline at its velocity, from `from_s`.
    fn reach(j: &Jog, axis: Axis, from_s: f64) -> f64 {
        let a = j.axes()[axis];
        a.velocity * (a.until_s - from_s).max(0.0)
    }

    #[test]
    fn a_single_press_without_release_events_is_one_step() {
        let mut j = repeat_mode();
        j.press(T, 1.0, 10.0, 1.0, 2.0);
        assert!((reach(&j, T, 2.0) - 1.0).abs() < 1e-12);
        assert!(j.active(2.09) && !j.active(2.1001));
        j.press(R, -1.0, 30.0, 15.0, 3.0);
        assert!((reach(&j, R, 3.0) + 15.0).abs() < 1e-12);
    }

    #[test]
    fn auto_repeat_keeps_moving_and_stops_within_the_timeout() {
        let mut j = repeat_mode();
        j.press(T, 1.0, 10.0, 1.0, 0.0);
        // Typical auto-repeat: first after 250 ms... the step (100 ms) has
        // ended by then, so the first repeat starts a new step ...
        j.press(T, 1.0, 10.0, 1.0, 0.25);
        // ... and repeats at 30 Hz keep it going.
        let mut t = 0.25;
        for _ in 0..30 {
            t += 1.0 / 30.0;
            j.press(T, 1.0, 10.0, 1.0, t);
            assert!(j.active(t + 0.14));
        }
        // After the last repeat motion ends within 150 ms at most.
        assert!(j.active(t + 0.149));
        assert!(!j.active(t + 0.150));
    }

    #[test]
    fn a_press_the_other_way_reverses_at_once_with_one_step() {
        let mut j = repeat_mode();
        j.press(T, 1.0, 10.0, 1.0, 0.0);
        j.press(T, -1.0, 10.0, 1.0, 0.05);
        assert_eq!(j.velocity(0.06).trans, -10.0);
        assert!((reach(&j, T, 0.05) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn native_motion_lasts_while_held_and_stops_on_release() {
        let mut j = Jog::new(ReleaseMode::Native);
        j.press(T, 1.0, 10.0, 1.0, 0.0);
        let mut t: f64 = 0.0;
        while t < 2.0 {
            t += 0.02;
            // The terminal repeats a held key every 33 ms after 500 ms.
            if t > 0.5 && ((t - 0.5) / 0.033).fract() < 0.6 {
                j.repeat(T, 1.0, 10.0, t);
            }
            j.refresh(PerAxis::new(10.0, 30.0), t);
            assert!(j.active(t + 0.05), "{t}");
        }
        j.release(T, 1.0, 2.0);
        assert!(!j.active(2.0));
        // A release of the other direction does not stop this one.
        j.press(T, 1.0, 10.0, 1.0, 3.0);
        j.release(T, -1.0, 3.01);
        assert!(j.active(3.02));
    }

    #[test]
    fn a_native_hold_without_refresh_expires() {
        let mut j = Jog::new(ReleaseMode::Native);
        j.press(T, 1.0, 10.0, 1.0, 0.0);
        assert!(j.active(HELD_DEADLINE_S - 0.001));
        assert!(!j.active(HELD_DEADLINE_S));
    }

    #[test]
    fn a_held_key_that_goes_silent_stops_even_without_its_release() {
        let mut j = Jog::new(ReleaseMode::Native);
        j.press(T, 1.0, 10.0, 1.0, 0.0);
        let mut t = 0.0;
        let mut stopped_at = None;
        while t < 2.0 {
            t += 0.02;
            j.refresh(PerAxis::new(10.0, 30.0), t);
            if !j.active(t) && stopped_at.is_none() {
                stopped_at = Some(t);
            }
        }
        let s = stopped_at.expect("motion stops");
        assert!(s <= HELD_SILENCE_S + HELD_DEADLINE_S + 0.02, "{s}");
    }

    #[test]
    fn stop_all_ends_every_axis_now() {
        let mut j = repeat_mode();
        j.press(T, 1.0, 10.0, 5.0, 0.0);
        j.press(R, 1.0, 10.0, 15.0, 0.0);
        j.stop_all(0.1);
        assert!(!j.active(0.1));
    }

    #[test]
    fn a_speed_change_keeps_the_steps_distance() {
        let mut j = repeat_mode();
        j.press(T, 1.0, 10.0, 1.0, 0.0);
        // Half way, the speed halves: the remaining 0.5 mm takes 100 ms.
        j.refresh(PerAxis::new(5.0, 30.0), 0.05);
        assert_eq!(j.velocity(0.06).trans, 5.0);
        assert!((reach(&j, T, 0.05) - 0.5).abs() < 1e-12);
    }
}
