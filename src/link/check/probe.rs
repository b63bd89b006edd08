//! The check's host side: frames out, telemetry in, and the watch kept on
//! every telemetry frame whatever clause is running.

use super::Wire;
use crate::protocol::{Decoder, Message, WireAxis, WireCart, WireCartTelemetry, reference, state};

/// One telemetry frame as it arrived.
#[derive(Clone, Copy, Debug)]
pub(super) struct Seen {
    /// The host's time of arrival, s.
    pub at_s: f64,
    pub applied_seq: u32,
    pub time_ms: u32,
    pub carts: [WireCartTelemetry; 2],
    pub state: u8,
    pub watchdog_trips: u16,
    pub bad_frames: u16,
    pub refused: u16,
    pub refusal: u8,
    pub air: u8,
}

impl Seen {
    /// Cart `c`'s measured velocities, (mm/s, deg/s).
    pub fn velocity(&self, c: usize) -> (f32, f32) {
        (self.carts[c].trans_mm_s, self.carts[c].rot_deg_s)
    }

    /// Both carts at rest: every axis within 0.05 mm/s and 0.2 deg/s
    /// ("Refusals": at rest).
    pub fn at_rest(&self) -> bool {
        (0..2).all(|c| {
            let (t, r) = self.velocity(c);
            t.abs() <= 0.05 && r.abs() <= 0.2
        })
    }
}

/// What every setpoint carries until a clause changes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Command {
    pub enable: bool,
    pub exchange: bool,
    pub carts: [WireCart; 2],
}

pub(super) const fn velocity(value: f32) -> WireAxis {
    WireAxis {
        position_mode: false,
        value,
    }
}

pub(super) const fn position(value: f32) -> WireAxis {
    WireAxis {
        position_mode: true,
        value,
    }
}

/// A cart at rest with its grip.
pub(super) const fn rest(clamp: bool) -> WireCart {
    WireCart {
        trans: velocity(0.0),
        rot: velocity(0.0),
        clamp,
    }
}

/// How far the check lets a referenced cart go, and how fast, before it
/// stops everything.
#[derive(Clone, Copy, Debug)]
pub(super) struct Envelope {
    pub trans_mm: f32,
    pub rot_deg: f32,
    pub trans_mm_s: f32,
    pub rot_deg_s: f32,
}

/// What the watch saw, first occurrence of each.
#[derive(Clone, Debug, Default)]
pub(super) struct Watch {
    pub bad_frames: u64,
    pub first_bad: Option<String>,
    pub clock_back: Option<String>,
    pub clock_odd: Option<String>,
    pub reboot: Option<String>,
    pub unsound: Option<String>,
    /// The longest time without telemetry, s, and when it ended.
    pub longest_silence_s: f64,
    pub frames: u64,
    pub lost_frames: u64,
    /// The largest gap in the firmware's clock: frames lost, and after
    /// which firmware time.
    pub largest_gap: (u32, u32),
    /// The firmware left state 1 while the check fed it.
    pub left_armed: Option<String>,
    pub air: Option<String>,
    pub driver_errors: Option<String>,
    /// An observation that stops the check at once.
    pub unsafe_seen: Option<String>,
    pub port: Option<String>,
}

pub(super) struct Probe<'w> {
    wire: &'w mut dyn Wire,
    decoder: Decoder,
    pub cycle_ms: u16,
    pub air_sensor: bool,
    /// The hello_reply has been read: the cycle and the sensor are known.
    pub identified: bool,
    pub period_s: f64,
    pub ttl_ms: u16,
    /// Every telemetry frame, in arrival order.
    pub seen: Vec<Seen>,
    /// Every hello_reply, with its arrival.
    pub replies: Vec<(f64, Message)>,
    pub watch: Watch,
    pub seq: u32,
    /// Setpoints go out every period while this is set.
    pub feeding: bool,
    pub command: Command,
    last_sent_s: f64,
    /// The seq of each setpoint sent and when.
    pub sent: Vec<(u32, f64)>,
    /// The firmware must stay armed from this arm seq on, while fed.
    pub armed_from: Option<u32>,
    /// An arm went out: a stop must disarm.
    pub armed_ever: bool,
    pub envelope: Option<Envelope>,
    /// Set by a terminating signal.
    pub interrupt: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl<'w> Probe<'w> {
    pub fn new(wire: &'w mut dyn Wire, period_s: f64, ttl_ms: u16) -> Self {
        Probe {
            wire,
            decoder: Decoder::new(),
            cycle_ms: 0,
            air_sensor: false,
            identified: false,
            period_s,
            ttl_ms,
            seen: Vec::new(),
            replies: Vec::new(),
            watch: Watch::default(),
            seq: 0,
            feeding: false,
            command: Command {
                enable: true,
                exchange: false,
                carts: [rest(true); 2],
            },
            last_sent_s: f64::NEG_INFINITY,
            sent: Vec::new(),
            armed_from: None,
            armed_ever: false,
            envelope: None,
            interrupt: None,
        }
    }

    pub fn now_s(&self) -> f64 {
        self.wire.now_s()
    }

    pub fn cycle_s(&self) -> f64 {
        f64::from(self.cycle_ms.max(1)) / 1000.0
    }

    pub fn latest(&self) -> Option<Seen> {
        self.seen.last().copied()
    }

    /// A terminating signal came.
    pub fn interrupted(&self) -> bool {
        self.interrupt
            .as_ref()
            .is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst))
    }

    /// The check cannot go on: a signal, the port, the robot or its
    /// telemetry.
    pub fn must_stop(&self) -> Option<String> {
        if self.interrupted() {
            return Some("interrupted by a signal".into());
        }
        let w = &self.watch;
        w.unsafe_seen
            .clone()
            .or_else(|| w.port.clone())
            .or_else(|| w.unsound.clone())
            .or_else(|| w.reboot.clone())
            .or_else(|| w.left_armed.clone())
            .or_else(|| w.driver_errors.clone())
            .or_else(|| (w.longest_silence_s > 0.1).then(|| silence(w.longest_silence_s)))
    }

    pub fn send_bytes(&mut self, bytes: &[u8]) {
        if let Err(e) = self.wire.send(bytes) {
            self.watch.port.get_or_insert(e);
        }
    }

    pub fn send(&mut self, m: &Message) {
        self.armed_ever |= matches!(m, Message::Arm { .. });
        self.send_bytes(&m.encode());
    }

    /// One setpoint of the command in force, with the next seq.
    pub fn send_setpoint(&mut self) -> u32 {
        self.seq = self.seq.wrapping_add(1);
        let c = self.command;
        let m = Message::Setpoint {
            seq: self.seq,
            ttl_ms: self.ttl_ms,
            enable: c.enable,
            exchange: c.exchange,
            carts: c.carts,
        };
        self.send(&m);
        let now = self.now_s();
        self.sent.push((self.seq, now));
        self.last_sent_s = now;
        self.seq
    }

    /// Lets `dt_s` pass in steps of at most 1 ms, feeding setpoints every
    /// period if asked to, taking in what arrives.
    pub fn run_for(&mut self, dt_s: f64) {
        let end = self.now_s() + dt_s;
        loop {
            let now = self.now_s();
            if self.feeding && now - self.last_sent_s >= self.period_s - 1e-6 {
                self.send_setpoint();
            }
            let left = end - self.now_s();
            if left <= 0.0 || self.watch.port.is_some() {
                return;
            }
            let next_send = if self.feeding {
                self.last_sent_s + self.period_s - self.now_s()
            } else {
                left
            };
            self.step(left.min(next_send.max(0.0)).min(0.001));
        }
    }

    /// Runs until a telemetry frame arriving from now on satisfies `pred`,
    /// at most `timeout_s`; that frame.
    pub fn until(&mut self, timeout_s: f64, pred: impl Fn(&Seen) -> bool) -> Option<Seen> {
        let mut from = self.seen.len();
        let end = self.now_s() + timeout_s;
        loop {
            if let Some(s) = self.seen[from..].iter().find(|s| pred(s)) {
                return Some(*s);
            }
            from = self.seen.len();
            if self.now_s() >= end || self.watch.port.is_some() || self.interrupted() {
                return None;
            }
            self.run_for(0.001);
        }
    }

    /// The next telemetry frame.
    pub fn next(&mut self) -> Option<Seen> {
        self.until(0.1, |_| true)
    }

    fn step(&mut self, dt_s: f64) {
        match self.wire.wait(dt_s) {
            Ok(chunks) => {
                for (at, bytes) in chunks {
                    self.take(at, &bytes);
                }
            }
            Err(e) => {
                self.watch.port.get_or_insert(e);
            }
        }
    }

    fn take(&mut self, at_s: f64, bytes: &[u8]) {
        let mut messages = Vec::new();
        self.decoder.feed(bytes, |m| messages.push(m));
        if self.decoder.bad_frames > self.watch.bad_frames {
            self.watch.bad_frames = self.decoder.bad_frames;
            if self.watch.first_bad.is_none() {
                self.watch.first_bad = self.decoder.last_error.map(|e| e.to_string());
            }
        }
        for m in messages {
            match m {
                Message::HelloReply { .. } => self.replies.push((at_s, m)),
                Message::Telemetry {
                    applied_seq,
                    firmware_time_ms,
                    carts,
                    state,
                    watchdog_trips,
                    bad_frames,
                    refused,
                    refusal,
                    air,
                    ..
                } => self.watched(Seen {
                    at_s,
                    applied_seq,
                    time_ms: firmware_time_ms,
                    carts,
                    state,
                    watchdog_trips,
                    bad_frames,
                    refused,
                    refusal,
                    air,
                }),
                // A firmware sends no host's message; a terminal that
                // echoes ours would.
                _ => {
                    self.watch.first_bad.get_or_insert_with(|| {
                        "the port sent back a message of the host's (an echo?)".into()
                    });
                    self.watch.bad_frames += 1;
                }
            }
        }
    }

    /// One telemetry frame through every watch.
    fn watched(&mut self, s: Seen) {
        let w = &mut self.watch;
        w.frames += 1;
        // The clock is judged against the cycle the hello_reply states.
        if let Some(prev) = self.seen.last().filter(|_| self.identified) {
            w.longest_silence_s = w.longest_silence_s.max(s.at_s - prev.at_s);
            let cycle = u32::from(self.cycle_ms.max(1));
            if s.time_ms < prev.time_ms {
                let back = prev.time_ms - s.time_ms;
                if back > 500 {
                    w.reboot.get_or_insert(format!(
                        "the firmware's clock went back from {} to {} ms: a restart",
                        prev.time_ms, s.time_ms
                    ));
                } else {
                    w.clock_back.get_or_insert(format!(
                        "a frame of {} ms came after one of {} ms",
                        s.time_ms, prev.time_ms
                    ));
                }
            } else {
                let step = s.time_ms - prev.time_ms;
                if step == 0 || !step.is_multiple_of(cycle) {
                    w.clock_odd.get_or_insert(format!(
                        "the clock stepped {step} ms ({} to {} ms) at a {cycle} ms cycle",
                        prev.time_ms, s.time_ms
                    ));
                } else {
                    let lost = step / cycle - 1;
                    w.lost_frames += u64::from(lost);
                    if lost > w.largest_gap.0 {
                        w.largest_gap = (lost, prev.time_ms);
                    }
                }
            }
        }
        if let Some(why) = super::super::serial::implausible(&s.carts, s.state) {
            w.unsound.get_or_insert(why);
        }
        let expected_air = if self.air_sensor {
            crate::protocol::air::OK
        } else {
            crate::protocol::air::NOT_MONITORED
        };
        if self.identified && s.air != expected_air {
            w.air.get_or_insert(format!(
                "air {} at {} ms ({}; air_sensor {})",
                s.air,
                s.time_ms,
                match s.air {
                    2 => "the supply is down",
                    1 => "a supply reported up by a robot without a sensor",
                    0 => "not monitored, from a robot with a sensor",
                    _ => "a code the protocol does not define",
                },
                u8::from(self.air_sensor)
            ));
        }
        // The arm has been taken once a setpoint sent after it applied.
        let armed_now = self.armed_from.is_some_and(|a| s.applied_seq >= a);
        if armed_now && self.feeding && s.state != state::ARMED {
            w.left_armed.get_or_insert(format!(
                "state {} ({}) at {} ms while a setpoint went out every {:.0} ms",
                s.state,
                state_name(s.state),
                s.time_ms,
                self.period_s * 1000.0
            ));
        }
        if armed_now && s.state == state::ARMED {
            for (c, cart) in s.carts.iter().enumerate() {
                if cart.driver_errors != 0 {
                    w.driver_errors.get_or_insert(format!(
                        "cart {} driver_errors {} while armed",
                        cart_name(c),
                        super::super::serial::driver_errors(cart.driver_errors)
                    ));
                }
            }
        }
        if let Some(e) = self.envelope {
            for (c, cart) in s.carts.iter().enumerate() {
                // Before it is referenced a cart counts from anywhere, and
                // while it references the firmware drives it itself.
                if cart.reference != reference::REFERENCED {
                    continue;
                }
                let out_of = cart.trans_mm.abs() > e.trans_mm
                    || cart.rot_deg.abs() > e.rot_deg
                    || cart.trans_mm_s.abs() > e.trans_mm_s
                    || cart.rot_deg_s.abs() > e.rot_deg_s;
                if out_of {
                    w.unsafe_seen.get_or_insert(format!(
                        "cart {} at {:.3} mm, {:.2} deg, moving {:.2} mm/s, {:.1} deg/s: outside the check's limits (within {} mm and {} deg of home, at most {} mm/s and {} deg/s)",
                        cart_name(c),
                        cart.trans_mm,
                        cart.rot_deg,
                        cart.trans_mm_s,
                        cart.rot_deg_s,
                        e.trans_mm,
                        e.rot_deg,
                        e.trans_mm_s,
                        e.rot_deg_s
                    ));
                }
            }
        }
        self.seen.push(s);
    }
}

pub(super) fn silence(s: f64) -> String {
    format!(
        "no telemetry for {:.0} ms (the host holds after 100 ms)",
        s * 1000.0
    )
}

pub(super) fn cart_name(c: usize) -> char {
    if c == 0 { 'A' } else { 'B' }
}

pub(super) fn state_name(code: u8) -> &'static str {
    match code {
        state::DISARMED => "disarmed",
        state::ARMED => "armed",
        state::WATCHDOG => "watchdog",
        state::AIR_LOST => "air supply lost",
        _ => "undefined",
    }
}
