//! The serial link's far side in this process: the firmware core across a
//! simulated wire, stepped by the console's time (see `InProcess`).

use super::firmware::FirmwareSim;
use super::received::{Shared, lock, take_bytes};
use crate::protocol::{Decoder, Frame};
use std::collections::VecDeque;
use std::sync::Mutex;

/// The firmware core in this process, across a simulated wire, in virtual
/// time: the console's frames, decoding and checks and the firmware's own
/// code, without a thread or a clock. What `roboevi firmware-sim` runs on a
/// pseudo-terminal at the wall clock, stepped by the host's time instead,
/// so that a bench or a test over the real protocol is deterministic.
pub struct InProcess {
    pub firmware: FirmwareSim,
    decoder: Decoder,
    counted_bad: u64,
    /// Bytes on their way to the firmware and to the host: (arrival, bytes).
    pub(super) to_firmware: VecDeque<(f64, Frame)>,
    to_host: VecDeque<(f64, Vec<u8>)>,
    /// When the firmware's next cycle is due.
    next_cycle_s: f64,
    cycle_s: f64,
    /// One way over the wire.
    pub(super) wire_s: f64,
    /// Up to this much more, drawn per frame (each direction keeps its
    /// order, as a serial line does).
    jitter_s: f64,
    rng: rand::rngs::StdRng,
    /// The latest arrival so far each way: (to the firmware, to the host).
    last_arrival: (f64, f64),
    /// (from, wire_s): the wire's delay changes at these times.
    changes: std::collections::VecDeque<(f64, f64)>,
    /// The host's time, as last told.
    pub(super) now_s: f64,
}

impl InProcess {
    /// `firmware` with its cycle set; `wire_s` each way; its first cycle at
    /// `first_cycle_s` (a firmware's cycles keep their own phase to the
    /// host's control periods).
    pub fn new(firmware: FirmwareSim, wire_s: f64, first_cycle_s: f64) -> Self {
        let cycle_s = f64::from(firmware.cycle_ms.max(1)) / 1000.0;
        InProcess {
            firmware,
            decoder: Decoder::new(),
            counted_bad: 0,
            to_firmware: VecDeque::new(),
            to_host: VecDeque::new(),
            next_cycle_s: first_cycle_s.max(0.0),
            cycle_s,
            wire_s: wire_s.max(0.0),
            jitter_s: 0.0,
            rng: rand::SeedableRng::seed_from_u64(0),
            last_arrival: (0.0, 0.0),
            changes: std::collections::VecDeque::new(),
            now_s: 0.0,
        }
    }

    /// Jitter of up to `jitter_s` on every frame, both ways, drawn from
    /// `seed`.
    pub fn with_jitter(mut self, jitter_s: f64, seed: u64) -> Self {
        self.jitter_s = jitter_s.max(0.0);
        self.rng = rand::SeedableRng::seed_from_u64(seed);
        self
    }

    /// The wire's delay each way changes to `wire_s` at each `from` (a
    /// link that slows down or recovers during a run), in time order.
    pub fn with_wire_changes(mut self, changes: &[(f64, f64)]) -> Self {
        let mut c = changes.to_vec();
        c.sort_by(|a, b| a.0.total_cmp(&b.0));
        self.changes = c.into();
        self
    }

    /// When a frame sent at `t` arrives: the wire, its jitter, never
    /// before the frame ahead of it.
    fn arrival(&mut self, t: f64, to_firmware: bool) -> f64 {
        use rand::RngExt;
        while self.changes.front().is_some_and(|&(from, _)| from <= t) {
            if let Some((_, w)) = self.changes.pop_front() {
                self.wire_s = w.max(0.0);
            }
        }
        let jitter = if self.jitter_s > 0.0 {
            self.rng.random_range(0.0..self.jitter_s)
        } else {
            0.0
        };
        let last = if to_firmware {
            &mut self.last_arrival.0
        } else {
            &mut self.last_arrival.1
        };
        *last = (t + self.wire_s + jitter).max(*last);
        *last
    }

    /// A frame from the host, sent now.
    pub(super) fn send(&mut self, frame: Frame) {
        let at = self.arrival(self.now_s, true);
        self.to_firmware.push_back((at, frame));
    }

    /// Runs the firmware up to `now_s`, in time order: the host's frames as
    /// they arrive, its cycles as they fall due; the host takes in what has
    /// reached it by then.
    pub(super) fn advance(&mut self, shared: &Mutex<Shared>, now_s: f64) {
        loop {
            let frame_at = self.to_firmware.front().map(|f| f.0);
            let cycle_at = self.next_cycle_s;
            match frame_at {
                Some(t) if t <= cycle_at && t <= now_s => {
                    if let Some((_, frame)) = self.to_firmware.pop_front() {
                        let reply = self.firmware.receive(&frame, t);
                        if !reply.is_empty() {
                            let at = self.arrival(t, false);
                            self.to_host.push_back((at, reply));
                        }
                    }
                }
                _ if cycle_at <= now_s => {
                    let telemetry = self.firmware.tick(cycle_at);
                    let at = self.arrival(cycle_at, false);
                    self.to_host.push_back((at, telemetry));
                    self.next_cycle_s += self.cycle_s;
                }
                _ => break,
            }
        }
        // The robot as it is now, between cycles: the truth for checks.
        self.firmware.advance(now_s);
        let mut s = lock(shared);
        while self.to_host.front().is_some_and(|(t, _)| *t <= now_s) {
            if let Some((t, bytes)) = self.to_host.pop_front() {
                take_bytes(&mut s, &mut self.decoder, &mut self.counted_bad, &bytes, t);
            }
        }
        self.now_s = self.now_s.max(now_s);
    }
}
