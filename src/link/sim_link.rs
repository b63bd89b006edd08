//! The in-process simulated robot behind the `Link` trait: each read advances
//! the simulator to the console's time with the setpoint in force.

use super::{Link, LinkError};
use crate::config::Config;
use crate::robot::{CartId, CartSetpoint, GripCommand, PerAxis, PerCart, Setpoint, Telemetry};
use crate::sim::SimRobot;

/// Longest stretch the simulator is advanced in one read; a console that
/// stalled longer than this does not make the robot jump.
const MAX_STEP_S: f64 = 0.1;

pub struct SimLink {
    sim: SimRobot,
    setpoint: Setpoint,
    /// Console time of the simulator's time 0.
    offset_s: Option<f64>,
    faults_seen: usize,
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
        }
    }

    /// The simulator, for tests and snapshots that set up a scene.
    pub fn sim_mut(&mut self) -> &mut SimRobot {
        &mut self.sim
    }

    pub fn sim(&self) -> &SimRobot {
        &self.sim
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
            self.sim.step(&self.setpoint, dt);
        }
        // A stall longer than MAX_STEP_S is dropped from robot time.
        self.offset_s = Some(now_s - self.sim.time_s());
        let mut t = self.sim.telemetry();
        t.time_s = now_s;
        // Grip times are in robot time; bring them to console time.
        for c in CartId::ALL {
            t.carts[c].grip_since_s += now_s - self.sim.time_s();
        }
        Ok(t)
    }

    fn write(&mut self, setpoint: &Setpoint, _now_s: f64) -> Result<(), LinkError> {
        self.setpoint = *setpoint;
        Ok(())
    }

    fn set_exchange(&mut self, instrument_free: bool) {
        self.sim.set_exchange(instrument_free);
    }

    fn instrument_truth(&self) -> Option<PerAxis<f64>> {
        let i = self.sim.instrument();
        Some(PerAxis::new(i.trans.position, i.rot.position))
    }

    fn take_faults(&mut self) -> Vec<String> {
        let faults = self.sim.faults();
        let new = faults[self.faults_seen.min(faults.len())..]
            .iter()
            .map(|f| f.to_string())
            .collect();
        self.faults_seen = faults.len();
        new
    }
}
