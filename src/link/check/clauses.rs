//! The clauses, in the order a session meets them: the handshake and the
//! telemetry, what a disarmed and an armed firmware take, the watchdog,
//! referencing, the grippers' timing, motion, and every refusal.

use super::probe::{Command, Envelope, Probe, Seen, cart_name, rest, state_name};
use super::{Options, Outcome, Report, Status, Wire};
use crate::config::Config;
use crate::link::serial::instrument_limits;
use crate::protocol::{Message, WATCHDOG_S, cobs_encode, crc32, link_latency_s, reference, state};

type Verdict = Result<String, String>;

/// The clauses of the last refusal step, which builds one state from the
/// last.
const SEVERAL: [&str; 4] = [
    "refusal.3-carts-apart",
    "refusal.6-no-grip",
    "refusal.5-exchange-at-speed",
    "refusal.7-driver-unknown",
];

pub(super) struct Check<'w> {
    probe: Probe<'w>,
    config: Config,
    options: Options,
    report: Report,
    boot_id: Option<u32>,
    /// The round trips of `setpoint.each`, s.
    rtts: Vec<f64>,
    progress: &'w mut dyn FnMut(&Report),
}

/// Sections of PROTOCOL.md.
const HANDSHAKE: &str = "Handshake";
const HELLO: &str = "hello";
const REPLY: &str = "hello_reply";
const TELEMETRY: &str = "telemetry";
const FRAMING: &str = "Framing";
const STATES: &str = "States, exactly";
const SETPOINT: &str = "setpoint";
const TIMING: &str = "Timing and the watchdog";
const REFERENCE: &str = "reference";
const REFERENCING: &str = "Referencing";
const REFUSALS: &str = "Refusals";
const AIR: &str = "The air supply";

impl<'w> Check<'w> {
    pub fn new(
        wire: &'w mut dyn Wire,
        port: &str,
        config: &Config,
        options: Options,
        progress: &'w mut dyn FnMut(&Report),
    ) -> Self {
        let ttl_ms =
            (crate::link::setpoint_ttl_s(config.control_period_s()) * 1000.0).ceil() as u16;
        let mut probe = Probe::new(wire, config.control_period_s(), ttl_ms);
        probe.interrupt = options.interrupt.clone();
        Check {
            probe,
            config: config.clone(),
            options,
            report: Report {
                port: port.to_string(),
                ..Report::default()
            },
            boot_id: None,
            rtts: Vec::new(),
            progress,
        }
    }

    fn record(&mut self, clause: &'static str, section: &'static str, v: Verdict) -> bool {
        let (status, saw) = match v {
            Ok(s) => (Status::Pass, s),
            Err(s) => (Status::Fail, s),
        };
        self.report.clauses.push(Outcome {
            clause,
            section,
            status,
            saw,
        });
        (self.progress)(&self.report);
        status == Status::Pass
    }

    fn skip(&mut self, clause: &'static str, section: &'static str, why: String) {
        self.report.clauses.push(Outcome {
            clause,
            section,
            status: Status::Skip,
            saw: why,
        });
        (self.progress)(&self.report);
    }

    pub fn run(mut self) -> Report {
        type Step<'a> = (
            &'static str,
            &'static str,
            bool,
            fn(&mut Check<'a>) -> Verdict,
        );
        // (clause, section, the check cannot go on without it, the step)
        let steps: [Step<'w>; 27] = [
            ("handshake.reply", HANDSHAKE, true, Check::handshake_reply),
            ("handshake.version", REPLY, true, Check::handshake_version),
            (
                "handshake.fingerprint",
                REPLY,
                true,
                Check::handshake_fingerprint,
            ),
            ("handshake.cycle", REPLY, true, Check::handshake_cycle),
            (
                "handshake.parameters",
                REPLY,
                true,
                Check::handshake_parameters,
            ),
            ("hello.every", HELLO, false, Check::hello_every),
            (
                "telemetry.cadence",
                TELEMETRY,
                false,
                Check::telemetry_cadence,
            ),
            ("state.disarmed", STATES, false, Check::state_disarmed),
            ("frames.bad", FRAMING, false, Check::frames_bad),
            ("arm", STATES, true, Check::arm),
            ("setpoint.each", SETPOINT, false, Check::setpoint_each),
            ("link.delay", REPLY, false, Check::link_delay),
            ("setpoint.old", SETPOINT, false, Check::setpoint_old),
            ("watchdog.trip", TIMING, true, Check::watchdog_trip),
            ("enable.zero", STATES, true, Check::enable_zero),
            (
                "reference.ignored",
                REFERENCE,
                false,
                Check::reference_ignored,
            ),
            ("grip.release", TELEMETRY, true, Check::grip_release),
            ("reference.cart-a", REFERENCING, true, |c| c.reference(0)),
            ("reference.cart-b", REFERENCING, true, |c| c.reference(1)),
            ("grip.clamp", TELEMETRY, true, Check::grip_clamp),
            ("motion.velocity", SETPOINT, false, Check::motion_velocity),
            ("motion.position", SETPOINT, false, Check::motion_position),
            ("setpoint.lifetime", TIMING, false, Check::setpoint_lifetime),
            (
                "refusal.1-last-gripper",
                REFUSALS,
                false,
                Check::refusal_last_gripper,
            ),
            (
                "refusal.4-instrument-limit",
                REFUSALS,
                false,
                Check::refusal_instrument_limit,
            ),
            (
                "refusal.2-grip-at-speed",
                REFUSALS,
                false,
                Check::refusal_grip_at_speed,
            ),
            (
                "refusal.3-6-5",
                REFUSALS,
                false,
                Check::refusals_apart_no_grip_exchange,
            ),
        ];
        let mut stopped: Option<String> = None;
        for (clause, section, needed, step) in steps {
            let several = clause == "refusal.3-6-5";
            if let Some(why) = &stopped {
                let names: &[&'static str] = if several { &SEVERAL } else { &[clause] };
                for name in names {
                    self.skip(name, section, format!("not run: the check stopped ({why})"));
                }
                continue;
            }
            let v = step(&mut self);
            // What a clause saw once a signal cut it short is no verdict.
            if self.probe.interrupted() && !several {
                self.skip(
                    clause,
                    section,
                    "interrupted by a signal while it ran".into(),
                );
                stopped = self.probe.must_stop();
                continue;
            }
            // One step of several clauses records them itself.
            let ok = several || self.record(clause, section, v);
            if let Some(why) = self.probe.must_stop() {
                stopped = Some(why);
            } else if !ok && needed {
                stopped = Some(format!("{clause} failed"));
            }
        }
        if stopped.is_none() {
            self.finish();
        } else if self.probe.armed_ever {
            self.stop_everything();
            stopped = stopped.map(|why| format!("{why}; every axis stopped (enable = 0)"));
        }
        self.report.stopped = stopped;
        self.throughout();
        self.report
    }

    // ---- helpers ----------------------------------------------------

    fn latest(&mut self) -> Option<Seen> {
        match self.probe.latest() {
            Some(s) => Some(s),
            None => self.probe.next(),
        }
    }

    fn set(&mut self, command: Command) {
        self.probe.command = command;
        self.probe.feeding = true;
    }

    /// The command in force with cart `c` changed.
    fn with_cart(&self, c: usize, cart: crate::protocol::WireCart) -> Command {
        let mut cmd = self.probe.command;
        cmd.carts[c] = cart;
        cmd
    }

    fn cycles(&self, n: f64) -> f64 {
        n * self.probe.cycle_s()
    }

    /// Runs until a setpoint sent from now on has applied; that frame.
    fn applied_next(&mut self, timeout_s: f64) -> Option<Seen> {
        let from = self.probe.seq.wrapping_add(1);
        self.probe.until(timeout_s, |s| s.applied_seq >= from)
    }

    /// Stops every axis and disarms, grips as they are: enable = 0 for a
    /// few periods, then nothing.
    fn stop_everything(&mut self) {
        self.probe.armed_from = None;
        self.probe.command.enable = false;
        self.probe.feeding = true;
        self.probe.run_for(4.0 * self.probe.period_s);
        self.probe.feeding = false;
        self.probe.run_for(0.02);
    }

    fn arm_with(&mut self, limits: [f32; 2]) -> Option<Seen> {
        let seq = self.probe.seq.wrapping_add(1);
        self.probe.send(&Message::Arm {
            seq,
            instrument_mm_s: limits[0],
            instrument_deg_s: limits[1],
        });
        self.probe.armed_from = Some(seq);
        self.probe.command.enable = true;
        self.probe.feeding = true;
        self.probe
            .until(0.2, |s| s.applied_seq >= seq && s.state == state::ARMED)
    }

    // ---- disarmed, bad frames, arm ------------------------------------

    fn state_disarmed(&mut self) -> Verdict {
        // A firmware left armed by an earlier host trips its watchdog.
        self.probe.run_for(WATCHDOG_S * 2.0);
        let Some(s) = self.latest() else {
            return Err("no telemetry".into());
        };
        if s.state == state::ARMED {
            return Err(format!(
                "state 1 (armed) {:.0} ms after connecting with no setpoint sent",
                WATCHDOG_S * 2000.0
            ));
        }
        // The seqs go on from the firmware's, as a host's do.
        self.probe.seq = s.applied_seq;
        // Grips as they are, so that nothing the check sends would change one.
        for c in 0..2 {
            self.probe.command.carts[c] = rest(matches!(s.carts[c].grip, 1 | 2));
        }
        self.probe.command.exchange = s.carts.iter().all(|c| matches!(c.grip, 0 | 3));
        self.probe.feeding = true;
        self.probe.run_for(0.1);
        self.probe.feeding = false;
        let after = self.probe.next().unwrap_or(s);
        if after.applied_seq != s.applied_seq || after.state != s.state {
            return Err(format!(
                "in state {} ({}), 20 setpoints moved applied_seq from {} to {} (state {})",
                s.state,
                state_name(s.state),
                s.applied_seq,
                after.applied_seq,
                after.state
            ));
        }
        Ok(format!(
            "state {} ({}): 20 setpoints in 100 ms, none applied (applied_seq {})",
            s.state,
            state_name(s.state),
            s.applied_seq
        ))
    }

    fn frames_bad(&mut self) -> Verdict {
        let Some(before) = self.latest() else {
            return Err("no telemetry".into());
        };
        let frame = |payload: &[u8]| {
            let mut out = vec![0];
            cobs_encode(payload, &mut out);
            out.push(0);
            out
        };
        let with_crc = |mut p: Vec<u8>, flip: u32| {
            let crc = crc32(&p) ^ flip;
            p.extend_from_slice(&crc.to_le_bytes());
            p
        };
        let reference = [0x04u8, 0x00].to_vec();
        let mut bytes = Vec::new();
        // 1. a CRC that does not match
        bytes.extend(frame(&with_crc(reference.clone(), 1)));
        // 2. a type the protocol does not define
        bytes.extend(frame(&with_crc(vec![0x7F, 1, 2, 3, 4], 0)));
        // 3. a known type with the wrong length
        bytes.extend(frame(&with_crc(vec![0x04, 0, 0], 0)));
        // 4. 200 bytes without a zero: longer than any frame
        bytes.extend(std::iter::repeat_n(0x55u8, 200));
        bytes.push(0);
        // 5. a setpoint with a grip code the protocol does not define
        let mut odd = Message::Setpoint {
            seq: before.applied_seq.wrapping_add(1000),
            ttl_ms: 10,
            enable: true,
            exchange: false,
            carts: [rest(true); 2],
        }
        .encode()
        .to_vec();
        let mut p = crate::protocol::cobs_decode(&odd[1..odd.len() - 1]).unwrap_or_default();
        if p.len() > 22 {
            p.truncate(p.len() - 4);
            p[18] = 2; // cart A's grip (body offset 17)
            odd = frame(&with_crc(p, 0));
        }
        bytes.extend(odd);
        // and a firmware's own message, which a firmware ignores
        bytes.extend_from_slice(
            &Message::Telemetry {
                applied_seq: 0,
                firmware_time_ms: 0,
                carts: before.carts,
                state: 0,
                watchdog_trips: 0,
                bad_frames: 0,
                refused: 0,
                refusal: 0,
                unsent_frames: 0,
                air: 0,
            }
            .encode(),
        );
        self.probe.send_bytes(&bytes);
        let want = before.bad_frames.wrapping_add(5);
        let reached = self.probe.until(0.1, |s| s.bad_frames >= want);
        self.probe.run_for(self.cycles(3.0));
        let after = self.latest().unwrap_or(before);
        let rose = after.bad_frames.wrapping_sub(before.bad_frames);
        let saw = format!(
            "5 bad frames (CRC, type 0x7F, wrong length, 200 bytes, grip code 2) and a telemetry frame: bad_frames rose by {rose}"
        );
        if reached.is_some() && rose == 5 && after.state == before.state {
            Ok(saw)
        } else if after.state != before.state {
            Err(format!("{saw}, and the state changed to {}", after.state))
        } else {
            Err(format!(
                "{saw} (4 due: each bad frame counts one, a firmware's own message none)"
            ))
        }
    }

    fn arm(&mut self) -> Verdict {
        let seq = self.probe.seq.wrapping_add(1);
        self.probe.send(&Message::Arm {
            seq,
            instrument_mm_s: instrument_limits(&self.config)[0],
            instrument_deg_s: instrument_limits(&self.config)[1],
        });
        let start = self.probe.now_s();
        let s = self.probe.until(0.1, |s| s.state == state::ARMED);
        let Some(s) = s else {
            return Err(format!(
                "state not 1 within 100 ms of an arm with seq {seq}"
            ));
        };
        let took = s.at_s - start;
        self.probe.armed_from = Some(seq);
        self.probe.command.enable = true;
        self.probe.feeding = true;
        if s.applied_seq != seq.wrapping_sub(1) {
            return Err(format!(
                "after an arm with seq {seq}, applied_seq {} (arm.seq - 1 due)",
                s.applied_seq
            ));
        }
        match self.probe.until(0.05, |s| s.applied_seq >= seq) {
            Some(_) => Ok(format!(
                "state 1 {:.0} ms after the arm, applied_seq {} = arm.seq - 1, then seq {seq} applied",
                took * 1000.0,
                s.applied_seq
            )),
            None => Err(format!("armed, but seq {seq} not applied within 50 ms")),
        }
    }

    // ---- setpoints ----------------------------------------------------

    fn setpoint_each(&mut self) -> Verdict {
        self.probe.feeding = false;
        let mut missing = Vec::new();
        for _ in 0..40 {
            let seq = self.probe.send_setpoint();
            let sent = self.probe.now_s();
            let wait = self.cycles(4.0) + 0.02;
            match self.probe.until(wait, |s| s.applied_seq >= seq) {
                Some(s) if s.applied_seq == seq => self.rtts.push(s.at_s - sent),
                Some(s) => missing.push(format!("{seq} (applied_seq went to {})", s.applied_seq)),
                None => missing.push(format!(
                    "{seq} (not applied within {:.0} ms)",
                    wait * 1000.0
                )),
            }
        }
        self.probe.feeding = true;
        if missing.is_empty() {
            Ok(
                "40 setpoints, each sent after the last applied: every seq applied, in order"
                    .into(),
            )
        } else {
            Err(format!(
                "of 40 setpoints, {} never showed as applied: seq {} (lost on the way, or not read)",
                missing.len(),
                missing.join(", ")
            ))
        }
    }

    fn link_delay(&mut self) -> Verdict {
        if self.rtts.is_empty() {
            return Err("no round trip measured".into());
        }
        let mut r = self.rtts.clone();
        r.sort_by(f64::total_cmp);
        let p = |q: f64| r[((r.len() - 1) as f64 * q).round() as usize] * 1000.0;
        let cycle = self.probe.cycle_s();
        let allowed = (link_latency_s(self.probe.cycle_ms) + cycle) * 1000.0;
        let saw = format!(
            "setpoint to telemetry showing it applied: median {:.1} ms, 90th percentile {:.1} ms, worst {:.1} ms (the host plans for {:.0} ms each way at this cycle; at most {allowed:.0} ms allowed)",
            p(0.5),
            p(0.9),
            p(1.0),
            link_latency_s(self.probe.cycle_ms) * 1000.0
        );
        if p(0.9) <= allowed { Ok(saw) } else { Err(saw) }
    }

    fn setpoint_old(&mut self) -> Verdict {
        let Some(before) = self.latest() else {
            return Err("no telemetry".into());
        };
        // An old and a repeated seq that would disarm if applied.
        let mut off = self.probe.command;
        off.enable = false;
        for seq in [before.applied_seq.wrapping_sub(5), before.applied_seq] {
            self.probe.send(&Message::Setpoint {
                seq,
                ttl_ms: self.probe.ttl_ms,
                enable: off.enable,
                exchange: off.exchange,
                carts: off.carts,
            });
        }
        self.probe.run_for(self.cycles(4.0) + 0.01);
        let after = self.latest().unwrap_or(before);
        if after.state != state::ARMED {
            Err(format!(
                "a setpoint with an old seq ({}) or the last applied one ({}) was applied: state {}",
                before.applied_seq.wrapping_sub(5),
                before.applied_seq,
                after.state
            ))
        } else if after.bad_frames != before.bad_frames {
            Err("setpoints with old seqs were counted as bad frames".into())
        } else {
            Ok(format!(
                "seq {} and {} (enable 0) dropped: still armed, bad_frames unchanged",
                before.applied_seq.wrapping_sub(5),
                before.applied_seq
            ))
        }
    }

    fn watchdog_trip(&mut self) -> Verdict {
        // The last setpoint before the silence, and the frame that first
        // shows it applied: the watchdog's 50 ms run from its arrival.
        self.probe.feeding = false;
        let last = self.probe.send_setpoint();
        let Some(s) = self.probe.until(0.2, |f| f.applied_seq >= last) else {
            return Err(format!(
                "seq {last}, the last before the silence, not applied"
            ));
        };
        self.probe.armed_from = None;
        let trips = s.watchdog_trips;
        let shown = s.time_ms;
        let Some(t) = self.probe.until(0.3, |f| f.state != state::ARMED) else {
            return Err("no setpoint for 300 ms and the firmware stayed armed".into());
        };
        let after_ms = f64::from(t.time_ms.wrapping_sub(shown));
        let cycle = f64::from(self.probe.cycle_ms);
        let w = WATCHDOG_S * 1000.0;
        let mut v = if t.state != state::WATCHDOG {
            Err(format!("state {} after the silence, not 2", t.state))
        } else if t.watchdog_trips != trips.wrapping_add(1) {
            Err(format!(
                "state 2, but watchdog_trips went from {trips} to {}",
                t.watchdog_trips
            ))
        } else if after_ms < w - cycle || after_ms > w + 2.0 * cycle {
            Err(format!(
                "state 2 {after_ms:.0} ms (firmware clock) after the last setpoint showed applied; {w:.0} ms due"
            ))
        } else {
            Ok(format!(
                "state 2 {after_ms:.0} ms (firmware clock) after the last setpoint, watchdog_trips {trips} to {}",
                t.watchdog_trips
            ))
        };
        // In state 2 a setpoint is read but not applied; an arm leaves it.
        let seq = self.probe.send_setpoint();
        self.probe.run_for(self.cycles(3.0) + 0.01);
        if let Some(l) = self.latest()
            && l.applied_seq >= seq
        {
            v = Err(format!("seq {seq} applied in state 2"));
        }
        match (self.arm_with(instrument_limits(&self.config)), v) {
            (Some(_), Ok(s)) => Ok(format!("{s}; not applied in state 2; an arm left it")),
            (None, Ok(_)) => Err("an arm did not leave state 2 within 200 ms".into()),
            (_, e) => e,
        }
    }

    fn enable_zero(&mut self) -> Verdict {
        let Some(before) = self.latest() else {
            return Err("no telemetry".into());
        };
        self.probe.armed_from = None;
        self.probe.command.enable = false;
        let seq = self.probe.send_setpoint();
        self.probe.feeding = false;
        let got = self
            .probe
            .until(self.cycles(3.0) + 0.02, |s| s.applied_seq >= seq);
        self.probe.command.enable = true;
        let v = match got {
            None => Err(format!(
                "a setpoint with enable 0 (seq {seq}) was not applied"
            )),
            Some(s) if s.state != state::DISARMED => Err(format!(
                "after enable 0 (seq {seq}) state {} ({}), not 0",
                s.state,
                state_name(s.state)
            )),
            Some(s)
                if (0..2)
                    .any(|c| grip_kept(before.carts[c].grip) != grip_kept(s.carts[c].grip)) =>
            {
                Err(format!(
                    "enable 0 changed a grip: {} {} to {} {}",
                    before.carts[0].grip, before.carts[1].grip, s.carts[0].grip, s.carts[1].grip
                ))
            }
            Some(_) => Ok(format!("seq {seq} with enable 0: state 0, grips kept")),
        };
        // Disarmed: an enabled setpoint does not apply.
        let next = self.probe.send_setpoint();
        self.probe.run_for(self.cycles(3.0) + 0.01);
        let v = match (self.latest(), v) {
            (Some(l), Ok(_)) if l.applied_seq >= next || l.state != state::DISARMED => Err(
                format!("after enable 0, seq {next} applied (state {})", l.state),
            ),
            (_, v) => v,
        };
        match (self.arm_with(instrument_limits(&self.config)), v) {
            (Some(_), Ok(s)) => Ok(format!("{s}; the next not applied until an arm")),
            (None, Ok(_)) => Err("an arm after enable 0 did not arm within 200 ms".into()),
            (_, e) => e,
        }
    }

    fn reference_ignored(&mut self) -> Verdict {
        let Some(before) = self.latest() else {
            return Err("no telemetry".into());
        };
        // Cart 2 does not exist; a cart whose gripper clamps may not start.
        let clamped: Vec<usize> = (0..2).filter(|&c| before.carts[c].grip == 2).collect();
        self.probe.send(&Message::Reference { cart: 2 });
        for &c in &clamped {
            self.probe.send(&Message::Reference { cart: c as u8 });
        }
        let started = self.probe.until(0.2, |s| {
            s.carts
                .iter()
                .any(|c| c.reference == reference::REFERENCING)
        });
        if let Some(s) = started {
            return Err(format!(
                "referencing started (cart A {}, cart B {}) on reference 2 or on a clamped cart",
                s.carts[0].reference, s.carts[1].reference
            ));
        }
        let names: Vec<String> = clamped.iter().map(|&c| cart_name(c).to_string()).collect();
        Ok(format!(
            "reference for cart 2{} ignored for 200 ms",
            if names.is_empty() {
                String::new()
            } else {
                format!(" and for clamped cart {}", names.join(" and "))
            }
        ))
    }

    // ---- grippers and referencing -------------------------------------

    /// Cart `c`'s gripper reported from `from` to `to` through `through`
    /// in `time_ms` (firmware clock) after the command: Ok or what was seen.
    fn grip_change(
        &mut self,
        c: usize,
        through: u8,
        to: u8,
        time_ms: u16,
        start: usize,
    ) -> Verdict {
        let done = self.probe.seen[start..]
            .iter()
            .find(|s| s.carts[c].grip == to)
            .copied();
        let wait = f64::from(time_ms) / 1000.0 + 0.3;
        let Some(end) = done.or_else(|| self.probe.until(wait, |s| s.carts[c].grip == to)) else {
            let now = self.latest().map(|s| s.carts[c].grip);
            return Err(format!(
                "cart {} not reported {to} within {} ms (grip {now:?})",
                cart_name(c),
                time_ms + 300
            ));
        };
        let frames = &self.probe.seen[start..];
        let Some(first) = frames.iter().find(|s| s.carts[c].grip == through) else {
            return Err(format!(
                "cart {} went to {to} without reporting {through} first",
                cart_name(c)
            ));
        };
        let took = end.time_ms.wrapping_sub(first.time_ms);
        let cycle = u32::from(self.probe.cycle_ms);
        if took.abs_diff(u32::from(time_ms)) > cycle {
            Err(format!(
                "cart {} reported {through} for {took} ms, then {to}: its time is {time_ms} ms",
                cart_name(c)
            ))
        } else {
            Ok(format!(
                "cart {} {through} for {took} ms then {to}",
                cart_name(c)
            ))
        }
    }

    fn grip_release(&mut self) -> Verdict {
        let Some(s) = self.latest() else {
            return Err("no telemetry".into());
        };
        let p = self.parameters();
        // No instrument is loaded (the operator confirmed it): both open,
        // the exchange bit set, at rest.
        let mut cmd = self.probe.command;
        cmd.exchange = true;
        cmd.carts = [rest(false); 2];
        let start = self.probe.seen.len();
        self.set(cmd);
        let mut seen = Vec::new();
        for c in 0..2 {
            if s.carts[c].grip == 0 {
                seen.push(format!("cart {} released already", cart_name(c)));
                continue;
            }
            seen.push(self.grip_change(c, 3, 0, p.grippers[c].release_time_ms, start)?);
        }
        Ok(seen.join("; "))
    }

    fn grip_clamp(&mut self) -> Verdict {
        let p = self.parameters();
        let cmd = self.with_cart(0, rest(true));
        let start = self.probe.seen.len();
        self.set(cmd);
        let v = self.grip_change(0, 1, 2, p.grippers[0].clamp_time_ms, start);
        // A clamped gripper holds: no exchange from here.
        self.probe.command.exchange = false;
        self.probe.run_for(self.cycles(2.0));
        v
    }

    fn parameters(&self) -> crate::protocol::RobotParameters {
        match self.reply() {
            Some(Message::HelloReply { parameters, .. }) => *parameters,
            _ => crate::link::firmware::FirmwareSim::new(&self.config, 0).parameters,
        }
    }

    fn reference(&mut self, c: usize) -> Verdict {
        let Some(s) = self.latest() else {
            return Err("no telemetry".into());
        };
        if self.options.keep_reference
            && s.carts.iter().all(|c| c.reference == reference::REFERENCED)
        {
            self.envelope();
            return Ok(format!(
                "cart {} reported referenced at connect, kept (--keep-reference)",
                cart_name(c)
            ));
        }
        let start = self.probe.now_s();
        let mut asked = f64::NEG_INFINITY;
        let begun = loop {
            if self.probe.now_s() - asked >= 0.2 {
                self.probe.send(&Message::Reference { cart: c as u8 });
                asked = self.probe.now_s();
            }
            if let Some(f) = self
                .probe
                .until(0.01, |f| f.carts[c].reference == reference::REFERENCING)
            {
                break f;
            }
            if self.probe.now_s() - start > 2.0 || self.probe.must_stop().is_some() {
                return Err(format!(
                    "cart {} not referencing (1) within 2 s",
                    cart_name(c)
                ));
            }
        };
        let Some(done) = self
            .probe
            .until(30.0, |f| f.carts[c].reference != reference::REFERENCING)
        else {
            return Err(format!(
                "cart {} still referencing after 30 s",
                cart_name(c)
            ));
        };
        let took = f64::from(done.time_ms.wrapping_sub(begun.time_ms)) / 1000.0;
        if done.carts[c].reference != reference::REFERENCED {
            return Err(format!(
                "cart {} reference {} after {took:.1} s of referencing",
                cart_name(c),
                done.carts[c].reference
            ));
        }
        let w = done.carts[c];
        if w.trans_mm.abs() > 0.01 || w.rot_deg.abs() > 0.1 || !done.at_rest() {
            return Err(format!(
                "cart {} referenced (2) at {:.3} mm, {:.2} deg, moving {:.2} mm/s: home is 0, at rest",
                cart_name(c),
                w.trans_mm,
                w.rot_deg,
                w.trans_mm_s
            ));
        }
        if c == 1 {
            self.envelope();
        }
        Ok(format!(
            "cart {} referencing (1) then referenced (2) at home after {took:.1} s",
            cart_name(c)
        ))
    }

    fn envelope(&mut self) {
        self.probe.envelope = Some(Envelope {
            trans_mm: super::TRAVEL_MM,
            rot_deg: super::TRAVEL_DEG,
            trans_mm_s: super::SPEED_MM_S,
            rot_deg_s: super::SPEED_DEG_S,
        });
    }
}

/// A gripper's state as enable = 0 must keep it: on its way counts as
/// there.
fn grip_kept(code: u8) -> bool {
    matches!(code, 1 | 2)
}

mod handshake;
mod motion;
