//! The check against the firmware core in this process, in virtual time.

use super::{Options, Status, Wire, run};
use crate::config::Config;
use crate::link::firmware::FirmwareSim;
use std::collections::VecDeque;

/// The firmware core across a wire of `wire_s` each way, in virtual time.
struct InProcess {
    fw: FirmwareSim,
    now_s: f64,
    next_cycle_s: f64,
    wire_s: f64,
    to_fw: VecDeque<(f64, Vec<u8>)>,
    to_host: VecDeque<(f64, Vec<u8>)>,
}

impl InProcess {
    fn new(fw: FirmwareSim) -> Self {
        InProcess {
            fw,
            now_s: 0.0,
            next_cycle_s: 0.0005,
            wire_s: 0.0005,
            to_fw: VecDeque::new(),
            to_host: VecDeque::new(),
        }
    }
}

impl Wire for InProcess {
    fn now_s(&self) -> f64 {
        self.now_s
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.to_fw
            .push_back((self.now_s + self.wire_s, bytes.to_vec()));
        Ok(())
    }

    fn wait(&mut self, dt_s: f64) -> Result<Vec<(f64, Vec<u8>)>, String> {
        let end = self.now_s + dt_s.max(1e-6);
        let cycle_s = f64::from(self.fw.cycle_ms.max(1)) / 1000.0;
        loop {
            let frame_at = self.to_fw.front().map(|f| f.0);
            match frame_at {
                Some(t) if t <= self.next_cycle_s && t <= end => {
                    let (t, bytes) = self.to_fw.pop_front().unwrap_or_default();
                    let reply = self.fw.receive(&bytes, t);
                    if !reply.is_empty() {
                        self.to_host.push_back((t + self.wire_s, reply));
                    }
                }
                _ if self.next_cycle_s <= end => {
                    let t = self.next_cycle_s;
                    let telemetry = self.fw.tick(t);
                    self.to_host.push_back((t + self.wire_s, telemetry));
                    self.next_cycle_s += cycle_s;
                }
                _ => break,
            }
        }
        self.now_s = end;
        let mut out = Vec::new();
        while self.to_host.front().is_some_and(|(t, _)| *t <= end) {
            out.extend(self.to_host.pop_front());
        }
        Ok(out)
    }
}

fn booted(config: &Config) -> FirmwareSim {
    let mut fw = FirmwareSim::new(config, 0xB007);
    fw.boot_unreferenced(config, 7);
    fw
}

#[test]
fn every_clause_passes_on_the_firmware_core() {
    let config = Config::default();
    let mut wire = InProcess::new(booted(&config));
    let report = run(&mut wire, "in process", &config, Options::default());
    let text = report.text();
    if std::env::var_os("ROBOEVI_PRINT_CHECK").is_some() {
        println!("{text}");
    }
    assert!(report.passed(), "{text}");
    assert_eq!(report.stopped, None, "{text}");
    // Only the rule a host cannot provoke is skipped.
    let skipped: Vec<_> = report
        .clauses
        .iter()
        .filter(|o| o.status == Status::Skip)
        .map(|o| o.clause)
        .collect();
    assert_eq!(skipped, ["refusal.7-driver-unknown"], "{text}");
    // The robot ends at home, clamped, disarmed.
    let t = wire.fw.sim().telemetry();
    for c in crate::robot::CartId::ALL {
        let cart = &t.carts[c];
        assert!(cart.axes.trans.position.abs() < 0.1, "{text}");
        assert_eq!(cart.grip, crate::robot::GripState::Clamped, "{text}");
    }
    assert_eq!(wire.fw.state(), crate::protocol::state::DISARMED);
}
