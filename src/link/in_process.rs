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
            now_s: 0.0,
        }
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
                            self.to_host.push_back((t + self.wire_s, reply));
                        }
                    }
                }
                _ if cycle_at <= now_s => {
                    let telemetry = self.firmware.tick(cycle_at);
                    self.to_host.push_back((cycle_at + self.wire_s, telemetry));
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
