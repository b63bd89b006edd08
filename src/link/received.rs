//! What the serial link has received, shared between the thread (or the
//! in-process wire) that decodes the bytes and the control loop that reads
//! it: the latest telemetry and hello reply, and the counts the link's
//! health shows.

use crate::protocol::{Decoder, Message};
use std::collections::VecDeque;
use std::sync::Mutex;

/// A firmware clock this far behind the last telemetry means a restart, not
/// a late frame.
pub(super) const RESTART_JUMP_MS: u32 = 500;

/// Entries a one-second window of frames (arrivals, round trips) keeps at
/// most, the oldest going first: a second's worth at the fastest cycle
/// (1 ms), five at the roboEVI's 5 ms, more than any backlog brings.
pub(super) const WINDOW_ROOM: usize = 1024;

#[derive(Default)]
pub(super) struct Shared {
    pub(super) telemetry: Option<(Message, f64)>,
    pub(super) hello_reply: Option<Message>,
    pub(super) lost: Option<String>,
    /// Arrival times of telemetry over the last second.
    pub(super) arrivals: VecDeque<f64>,
    pub(super) last_firmware_ms: Option<u32>,
    pub(super) lost_frames: u64,
    pub(super) bad_frames: u64,
    /// The firmware's clock went back: it restarted. Cleared by an arm.
    pub(super) restarted: bool,
    /// Telemetry older than some already received, dropped.
    pub(super) out_of_order: u64,
    /// The firmware's cycle, from its hello_reply: one telemetry frame each.
    pub(super) cycle_ms: f64,
}

pub(super) fn lock(m: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    match m.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

/// Decodes bytes that arrived at console time `now` into the shared state:
/// telemetry (newest wins; gaps counted as lost frames), hello replies, bad
/// frames.
pub(super) fn take_bytes(
    s: &mut Shared,
    decoder: &mut Decoder,
    counted_bad: &mut u64,
    bytes: &[u8],
    now: f64,
) {
    decoder.feed(bytes, |m| match m {
        Message::Telemetry {
            firmware_time_ms, ..
        } => {
            if let Some(last) = s.last_firmware_ms {
                if firmware_time_ms.saturating_add(RESTART_JUMP_MS) < last {
                    // Its clock went back by far more than any
                    // frame can be late: a restart.
                    s.restarted = true;
                } else if firmware_time_ms <= last {
                    // Late or repeated: never replaces newer
                    // telemetry.
                    s.out_of_order += 1;
                    // Its gap was counted as a loss.
                    s.lost_frames = s.lost_frames.saturating_sub(1);
                    return;
                } else {
                    // One frame per firmware cycle: a longer
                    // gap is frames lost on the way.
                    let gap = firmware_time_ms - last;
                    let cycle = if s.cycle_ms > 0.0 { s.cycle_ms } else { 1.0 };
                    let cycles = (gap as f64 / cycle).round() as u64;
                    s.lost_frames += cycles.saturating_sub(1);
                }
            }
            s.last_firmware_ms = Some(firmware_time_ms);
            s.telemetry = Some((m, now));
            while s.arrivals.front().is_some_and(|&t| t < now - 1.0)
                || s.arrivals.len() >= WINDOW_ROOM
            {
                s.arrivals.pop_front();
            }
            s.arrivals.push_back(now);
        }
        Message::HelloReply { cycle_ms, .. } => {
            s.cycle_ms = f64::from(cycle_ms);
            s.hello_reply = Some(m);
        }
        _ => {}
    });
    s.bad_frames += decoder.bad_frames - *counted_bad;
    *counted_bad = decoder.bad_frames;
}
