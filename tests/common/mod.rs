//! Helpers shared by the tests that drive the whole console. Each test
//! binary uses its own part of them.
#![allow(dead_code)]

pub mod terminal;

use roboevi::config::Config;
use roboevi::control::ControlLoop;
use roboevi::experiment::{self, Pace, Protocol, Truth};
use roboevi::link::{Link, LinkError, LinkHealth, SimLink};
use roboevi::record::{Recorder, Recording, SessionInfo};
use roboevi::robot::{Setpoint, Telemetry};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// Translation only, at one velocity, the first instrument; checked.
pub fn translation_steps(mm_s: f64, distance_mm: f64, repetitions: u32) -> Protocol {
    let p = Protocol {
        trans_mm_s: vec![mm_s],
        distance_mm,
        rot_deg_s: vec![],
        angle_deg: 1.0,
        repetitions,
        instruments: vec![0],
    };
    p.check(&Config::default()).unwrap();
    p
}

/// A fresh scratch folder for one test.
pub fn scratch(what: &str) -> PathBuf {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!(
        "roboevi-experiment-{}-{what}-{n}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs the protocol on the simulator, recording into `dir`.
pub fn run_recorded(dir: &Path, p: &Protocol) -> (experiment::Run, Recording) {
    run_recorded_with(dir, p, &Config::default())
}

/// The same on a simulator of `config`.
pub fn run_recorded_with(
    dir: &Path,
    p: &Protocol,
    config: &Config,
) -> (experiment::Run, Recording) {
    let config = config.clone();
    let path = dir.join("recording.mcap");
    let info = SessionInfo::new("experiment tracking", &config, "simulator");
    let mut recorder = Recorder::create(&path, &info).unwrap().lossless();
    let mut make = |_: usize| Ok(ControlLoop::new(&config, Box::new(SimLink::new(&config))));
    let mut progress = |_: &experiment::Step, _: usize, _: f64, _: f64| {};
    let run = experiment::run(
        &mut make,
        &p.steps(&config),
        Truth::Simulator,
        Pace::Virtual,
        Some(&mut recorder),
        &AtomicBool::new(false),
        &mut progress,
    );
    recorder.close().unwrap();
    let rec = Recording::read(&path).unwrap();
    assert_eq!(rec.damage, None, "a closed recording reads whole");
    (run, rec)
}

/// The simulator behind a scripted wire: a port name, windows of console
/// time without telemetry, faults reported at given robot times, and (as a
/// serial port shows it) link health.
pub struct Wire {
    pub sim: SimLink,
    pub name: String,
    pub health: bool,
    /// Windows of console time without telemetry.
    pub off: Vec<(f64, f64)>,
    /// Faults to report, each once its robot time has come.
    pub faults: Vec<(f64, String)>,
}

impl Wire {
    /// The simulator with drop-outs only.
    pub fn dropout(sim: SimLink, off: Vec<(f64, f64)>) -> Wire {
        Wire {
            sim,
            name: "DROPOUT".into(),
            health: false,
            off,
            faults: Vec::new(),
        }
    }

    /// The simulator as a serial port would show it.
    pub fn serial(sim: SimLink) -> Wire {
        Wire {
            sim,
            name: "/dev/ttyACM0".into(),
            health: true,
            off: Vec::new(),
            faults: Vec::new(),
        }
    }

    fn lost_since(&self, now_s: f64) -> Option<f64> {
        self.off
            .iter()
            .find(|&&(a, b)| now_s >= a && now_s < b)
            .map(|&(a, _)| a)
    }
}

impl Link for Wire {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError> {
        let t = self.sim.read(now_s);
        match self.lost_since(now_s) {
            Some(a) => Err(LinkError::Stale { age_s: now_s - a }),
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
        let now = self.sim.sim().time_s();
        let (due, later): (Vec<_>, Vec<_>) = self.faults.drain(..).partition(|(t, _)| *t <= now);
        self.faults = later;
        let mut out: Vec<String> = due.into_iter().map(|(_, f)| f).collect();
        out.extend(self.sim.take_faults());
        out
    }
    fn health(&self, now_s: f64) -> Option<LinkHealth> {
        let lost_since = self.lost_since(now_s);
        self.health.then_some(LinkHealth {
            rtt_ms: Some(3.1),
            rtt_max_ms: Some(6.4),
            telemetry_hz: if lost_since.is_some() { 0.0 } else { 200.0 },
            lost_frames: 0,
            bad_frames_in: 0,
            bad_frames_out: 0,
            out_of_order: 0,
            age_ms: lost_since.map_or(2.0, |a| (now_s - a) * 1e3),
            slow_link_planned_ms: None,
        })
    }
}

/// What a console handed its link, as the robot would get it.
#[derive(Clone, Debug)]
pub enum Sent {
    /// A setpoint written at `at_s`; `enabled` as the link would send it;
    /// `read_failed`: the same period's read returned an error.
    Setpoint {
        at_s: f64,
        setpoint: Setpoint,
        enabled: bool,
        read_failed: bool,
    },
    Arm {
        at_s: f64,
    },
}

impl Sent {
    /// Every axis of both carts told velocity 0.
    pub fn rests(&self) -> bool {
        use roboevi::robot::{AxisCommand, CartId};
        match self {
            Sent::Setpoint { setpoint, .. } => CartId::ALL.iter().all(|&c| {
                let a = setpoint.carts[c].axes;
                a.trans == AxisCommand::Velocity(0.0) && a.rot == AxisCommand::Velocity(0.0)
            }),
            Sent::Arm { .. } => true,
        }
    }

    pub fn at_s(&self) -> f64 {
        match self {
            Sent::Setpoint { at_s, .. } | Sent::Arm { at_s } => *at_s,
        }
    }
}

/// A link that records what reaches it, for tests that watch the robot's
/// side rather than the screen; everything is passed on to `inner`.
pub struct Tap {
    pub inner: Box<dyn Link>,
    pub sent: std::sync::Arc<std::sync::Mutex<Vec<Sent>>>,
    enabled: bool,
    read_failed: bool,
}

impl Tap {
    pub fn new(inner: Box<dyn Link>) -> (Tap, std::sync::Arc<std::sync::Mutex<Vec<Sent>>>) {
        let sent = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        (
            Tap {
                inner,
                sent: sent.clone(),
                enabled: true,
                read_failed: false,
            },
            sent,
        )
    }
}

impl Link for Tap {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError> {
        let r = self.inner.read(now_s);
        self.read_failed = r.is_err();
        r
    }
    fn write(&mut self, setpoint: &Setpoint, now_s: f64) -> Result<(), LinkError> {
        self.sent.lock().unwrap().push(Sent::Setpoint {
            at_s: now_s,
            setpoint: *setpoint,
            enabled: self.enabled,
            read_failed: self.read_failed,
        });
        self.inner.write(setpoint, now_s)
    }
    fn instrument_truth(&self) -> Option<roboevi::robot::PerAxis<f64>> {
        self.inner.instrument_truth()
    }
    fn latency_s(&self) -> f64 {
        self.inner.latency_s()
    }
    fn setpoint_ttl_s(&self) -> f64 {
        self.inner.setpoint_ttl_s()
    }
    fn arm(&mut self) {
        let at_s = self.sent.lock().unwrap().last().map_or(0.0, Sent::at_s);
        self.sent.lock().unwrap().push(Sent::Arm { at_s });
        self.inner.arm()
    }
    fn reference(&mut self, cart: roboevi::robot::CartId) {
        self.inner.reference(cart)
    }
    fn set_exchange(&mut self, free: bool) {
        self.inner.set_exchange(free)
    }
    fn set_enabled(&mut self, enabled: bool) {
        self.enabled = enabled;
        self.inner.set_enabled(enabled)
    }
    fn take_faults(&mut self) -> Vec<String> {
        self.inner.take_faults()
    }
    fn simulator(&self) -> Option<&roboevi::sim::SimRobot> {
        self.inner.simulator()
    }
    fn health(&self, now_s: f64) -> Option<LinkHealth> {
        self.inner.health(now_s)
    }
}
