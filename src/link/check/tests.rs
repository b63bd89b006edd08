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
    /// Telemetry reports a referenced cart A this far from where it is.
    shift_mm: f32,
    /// A signal comes at this virtual time.
    signal_at: Option<(f64, std::sync::Arc<std::sync::atomic::AtomicBool>)>,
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
            shift_mm: 0.0,
            signal_at: None,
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
                    let telemetry = shifted(self.fw.tick(t), self.shift_mm);
                    self.to_host.push_back((t + self.wire_s, telemetry));
                    self.next_cycle_s += cycle_s;
                }
                _ => break,
            }
        }
        self.now_s = end;
        if let Some((at, flag)) = &self.signal_at
            && end >= *at
        {
            flag.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        let mut out = Vec::new();
        while self.to_host.front().is_some_and(|(t, _)| *t <= end) {
            out.extend(self.to_host.pop_front());
        }
        Ok(out)
    }
}

/// A telemetry frame with a referenced, moving cart A's position moved by
/// `shift_mm` (a cart that ran away while it moved).
fn shifted(frame: Vec<u8>, shift_mm: f32) -> Vec<u8> {
    use crate::protocol::{Decoder, Message, reference};
    let mut out = frame.clone();
    Decoder::new().feed(&frame, |m| {
        if let Message::Telemetry { mut carts, .. } = m.clone()
            && carts[0].reference == reference::REFERENCED
            && carts[0].trans_mm_s.abs() > 1.0
            && shift_mm != 0.0
        {
            carts[0].trans_mm += shift_mm;
            let Message::Telemetry {
                applied_seq,
                firmware_time_ms,
                state,
                watchdog_trips,
                bad_frames,
                refused,
                refusal,
                unsent_frames,
                air,
                ..
            } = m
            else {
                return;
            };
            out = Message::Telemetry {
                applied_seq,
                firmware_time_ms,
                carts,
                state,
                watchdog_trips,
                bad_frames,
                refused,
                refusal,
                unsent_frames,
                air,
            }
            .encode()
            .to_vec();
        }
    });
    out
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
    let report = run(
        &mut wire,
        "in process",
        &config,
        Options::default(),
        &mut |_| {},
    );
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

#[test]
fn a_cart_outside_the_checks_limits_stops_everything() {
    let config = Config::default();
    let mut wire = InProcess::new(booted(&config));
    // Cart A reported 4 mm out once it moves: past the check's 3 mm.
    wire.shift_mm = 4.0;
    let report = run(
        &mut wire,
        "in process",
        &config,
        Options::default(),
        &mut |_| {},
    );
    let text = report.text();
    let stopped = report.stopped.clone().unwrap_or_default();
    assert!(stopped.contains("outside the check's limits"), "{text}");
    let fail = |name: &str| {
        report
            .clauses
            .iter()
            .any(|o| o.clause == name && o.status == Status::Fail)
    };
    assert!(fail("safety.limits"), "{text}");
    // Nothing after it ran, and the firmware was stopped: disarmed by
    // enable = 0, every axis at rest, both grippers as they were.
    assert!(
        report
            .clauses
            .iter()
            .filter(|o| o.clause.starts_with("refusal.1"))
            .all(|o| o.status == Status::Skip),
        "{text}"
    );
    assert_eq!(wire.fw.state(), crate::protocol::state::DISARMED, "{text}");
    let t = wire.fw.sim().telemetry();
    for c in crate::robot::CartId::ALL {
        assert!(t.carts[c].axes.trans.velocity.abs() < 1e-6, "{text}");
    }
    assert!(!report.passed());
}

/// A terminating signal in mid-referencing (the carts moving): the check
/// stops everything with enable 0 at once and says why; the firmware ends
/// disarmed, every axis at rest, rather than left to its watchdog.
#[test]
fn a_signal_stops_everything_with_enable_0() {
    let config = Config::default();
    let mut wire = InProcess::new(booted(&config));
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    wire.signal_at = Some((3.5, flag.clone()));
    let options = Options {
        interrupt: Some(flag),
        ..Options::default()
    };
    let report = run(&mut wire, "in process", &config, options, &mut |_| {});
    let text = report.text();
    let stopped = report.stopped.clone().unwrap_or_default();
    assert!(stopped.contains("interrupted by a signal"), "{text}");
    assert!(stopped.contains("enable = 0"), "{text}");
    assert!(!report.passed(), "{text}");
    assert_eq!(wire.fw.state(), crate::protocol::state::DISARMED, "{text}");
    let t = wire.fw.sim().telemetry();
    for c in crate::robot::CartId::ALL {
        assert!(t.carts[c].axes.trans.velocity.abs() < 1e-6, "{text}");
    }
    // It stopped where the signal came: referencing never finished.
    assert!(
        report
            .clauses
            .iter()
            .any(|o| o.clause == "motion.velocity" && o.status == Status::Skip),
        "{text}"
    );
}
