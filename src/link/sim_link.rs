//! The in-process simulated robot behind the `Link` trait: each read advances
//! the simulator to the console's time with the setpoint in force.
//!
//! It keeps the firmware's two limits: a setpoint applies for its lifetime
//! (`setpoint_ttl_s`, two control periods), after which every axis brakes
//! to rest with the grippers as they are until a newer one comes; and after
//! `WATCHDOG_S` without any setpoint the watchdog trips, and the robot stays
//! halted until the console re-arms it. A console that stalls gets exactly
//! what a real robot would do, not more of the stale setpoint.

use super::firmware::WATCHDOG_S;
use super::{Link, LinkError};
use crate::config::Config;
use crate::robot::{
    AxisCommand, CartId, CartSetpoint, GripCommand, PerAxis, PerCart, Setpoint, Telemetry,
};
use crate::sim::SimRobot;

/// Longest stretch the simulator is advanced in one read; a console that
/// stalled longer than this does not cost that much simulation (the robot
/// has long been at rest by then).
const MAX_STEP_S: f64 = 10.0;

#[derive(Clone)]
pub struct SimLink {
    sim: SimRobot,
    setpoint: Setpoint,
    /// Console time of the simulator's time 0.
    offset_s: Option<f64>,
    faults_seen: usize,
    /// Robot time until which the last setpoint applies, and of its
    /// watchdog; None before the first setpoint (the robot rests, clamped,
    /// as at power-up).
    valid_until_s: Option<(f64, f64)>,
    ttl_s: f64,
    /// The watchdog tripped: halted until re-armed.
    tripped: bool,
    /// Setpoints come enabled (false: every axis to rest, grips as they
    /// were commanded, whatever the setpoints say, as the firmware does).
    enabled: bool,
}

impl SimLink {
    pub fn new(config: &Config) -> Self {
        SimLink {
            sim: SimRobot::from_config(config),
            setpoint: Setpoint {
                carts: PerCart([CartSetpoint::rest(GripCommand::Clamp); 2]),
            },
            offset_s: None,
            faults_seen: 0,
            valid_until_s: None,
            ttl_s: super::setpoint_ttl_s(config.control_period_s()),
            tripped: false,
            enabled: true,
        }
    }

    /// The simulator, for tests and snapshots that set up a scene.
    pub fn sim_mut(&mut self) -> &mut SimRobot {
        &mut self.sim
    }

    pub fn sim(&self) -> &SimRobot {
        &self.sim
    }

    /// Whether the watchdog has tripped and waits for a re-arm.
    pub fn tripped(&self) -> bool {
        self.tripped
    }

    /// The setpoint a watchdog applies: every axis to rest, grips as they
    /// were commanded.
    fn halted(sp: &Setpoint) -> Setpoint {
        let mut h = *sp;
        for c in CartId::ALL {
            h.carts[c].axes = PerAxis::new(AxisCommand::Velocity(0.0), AxisCommand::Velocity(0.0));
        }
        h
    }
}

impl Link for SimLink {
    fn name(&self) -> String {
        "SIM".into()
    }

    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError> {
        let offset = *self.offset_s.get_or_insert(now_s - self.sim.time_s());
        let dt = (now_s - offset - self.sim.time_s()).min(MAX_STEP_S);
        if dt > 0.0 {
            let t0 = self.sim.time_s();
            match self.valid_until_s {
                Some((until, watchdog)) if !self.tripped && t0 + dt > until + 1e-12 => {
                    // The setpoint runs out inside this stretch: the rest of
                    // it the robot brakes by itself.
                    let on = (until - t0).max(0.0);
                    if on > 0.0 {
                        self.sim.step(&self.setpoint, on);
                    }
                    self.sim.step(&Self::halted(&self.setpoint), dt - on);
                    if t0 + dt > watchdog + 1e-12 {
                        self.tripped = true;
                        self.setpoint = Self::halted(&self.setpoint);
                    }
                }
                _ => self.sim.step(&self.setpoint, dt),
            }
        }
        // A stall longer than MAX_STEP_S is dropped from robot time.
        self.offset_s = Some(now_s - self.sim.time_s());
        let mut t = self.sim.telemetry();
        t.time_s = now_s;
        // Grip times are in robot time; bring them to console time.
        for c in CartId::ALL {
            t.carts[c].grip_since_s += now_s - self.sim.time_s();
        }
        if self.tripped {
            return Err(LinkError::Halted {
                why: format!(
                    "simulator watchdog: no setpoint for {:.0} ms: axes stopped, grips kept",
                    WATCHDOG_S * 1000.0
                ),
                telemetry: Some(Box::new(t)),
            });
        }
        Ok(t)
    }

    fn write(&mut self, setpoint: &Setpoint, _now_s: f64) -> Result<(), LinkError> {
        // A tripped robot ignores setpoints until it is armed again.
        if !self.tripped {
            self.setpoint = if self.enabled {
                *setpoint
            } else {
                Self::halted(&self.setpoint)
            };
            let now = self.sim.time_s();
            self.valid_until_s = Some((now + self.ttl_s, now + WATCHDOG_S));
        }
        Ok(())
    }

    fn arm(&mut self) {
        if self.tripped {
            self.tripped = false;
            // Armed at rest: the next setpoint starts the watchdog again.
            self.valid_until_s = None;
            self.setpoint = Self::halted(&self.setpoint);
        }
    }

    fn setpoint_ttl_s(&self) -> f64 {
        self.ttl_s
    }

    fn try_clone(&self) -> Option<Box<dyn Link>> {
        Some(Box::new(self.clone()))
    }

    fn set_exchange(&mut self, instrument_free: bool) {
        self.sim.set_exchange(instrument_free);
    }

    fn set_enabled(&mut self, enabled: bool) {
        self.enabled = enabled;
    }

    fn simulator(&self) -> Option<&SimRobot> {
        Some(&self.sim)
    }

    fn instrument_truth(&self) -> Option<PerAxis<f64>> {
        let i = self.sim.instrument();
        Some(PerAxis::new(i.trans.position, i.rot.position))
    }

    fn take_faults(&mut self) -> Vec<String> {
        self.sim.faults_since(&mut self.faults_seen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::GripState;

    fn jog(v: f64) -> Setpoint {
        let mut sp = Setpoint {
            carts: PerCart([CartSetpoint::rest(GripCommand::Clamp); 2]),
        };
        for c in CartId::ALL {
            sp.carts[c].axes.trans = AxisCommand::Velocity(v);
        }
        sp
    }

    /// A link driven at 10 mm/s every 5 ms for half a second; the time of
    /// its last read and write, and what that read said.
    fn jogging() -> (SimLink, f64, crate::robot::AxisTelemetry) {
        let mut l = SimLink::new(&Config::default());
        let mut t = 0.0;
        while t < 0.5 {
            l.read(t).unwrap();
            l.write(&jog(10.0), t).unwrap();
            t += 0.005;
        }
        let at = l.read(t).unwrap().carts[CartId::A].axes.trans;
        l.write(&jog(10.0), t).unwrap();
        (l, t, at)
    }

    #[test]
    fn a_stale_setpoint_runs_out_after_the_watchdog_and_the_robot_brakes_and_latches() {
        let (mut l, t, before) = jogging();
        // The console stalls for a second.
        let after = match l.read(t + 1.0) {
            Err(LinkError::Halted {
                telemetry: Some(tel),
                ..
            }) => tel,
            other => panic!("expected a watchdog halt, got {other:?}"),
        };
        let a = after.carts[CartId::A];
        assert_eq!(a.axes.trans.velocity, 0.0);
        assert_eq!(a.grip, GripState::Clamped);
        // 10 ms (two periods) at 10 mm/s, then braking at 1000 mm/s^2
        // (0.05 mm).
        let ran = a.axes.trans.position - before.position;
        assert!((ran - (0.1 + 0.05)).abs() < 0.01, "ran {ran} mm");
        // Setpoints are ignored until re-armed; then they apply again.
        l.write(&jog(10.0), t + 1.0).unwrap();
        assert!(l.read(t + 1.1).is_err());
        l.arm();
        l.write(&jog(10.0), t + 1.1).unwrap();
        let tel = l.read(t + 1.108).unwrap();
        assert!(tel.carts[CartId::A].axes.trans.velocity > 5.0);
    }

    #[test]
    fn a_late_setpoint_brakes_the_robot_without_latching() {
        let (mut l, t, _) = jogging();
        // 15 ms late: past the setpoint's 10 ms, inside the 50 ms watchdog:
        // 5 ms of braking at 1000 mm/s^2.
        let tel = l.read(t + 0.015).expect("no latch within the watchdog");
        let v = tel.carts[CartId::A].axes.trans.velocity;
        assert!((v - 5.0).abs() < 0.3, "braking: {v}");
        l.write(&jog(10.0), t + 0.015).unwrap();
        let tel = l.read(t + 0.018).unwrap();
        assert!(tel.carts[CartId::A].axes.trans.velocity > v, "resumed");
    }

    #[test]
    fn before_the_first_setpoint_nothing_trips() {
        let c = Config::default();
        let mut l = SimLink::new(&c);
        assert!(l.read(0.0).is_ok());
        assert!(l.read(5.0).is_ok());
    }
}
