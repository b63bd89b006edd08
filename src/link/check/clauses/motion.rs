//! The clauses that move referenced carts (within the check's limits),
//! every refusal built to be refused, the safe end, and the watches kept
//! throughout.

use super::super::probe::{Command, position, rest, velocity};
use super::{AIR, Check, HELLO, REFUSALS, STATES, TELEMETRY, TIMING, Verdict};
use crate::link::serial::instrument_limits;
use crate::protocol::{Message, WireCart, refusal, state};

const A: usize = 0;
const B: usize = 1;

fn moving(trans: f32, rot: f32, clamp: bool) -> WireCart {
    WireCart {
        trans: velocity(trans),
        rot: velocity(rot),
        clamp,
    }
}

impl Check<'_> {
    fn acceleration(&self) -> (f32, f32) {
        let p = self.parameters();
        (p.acceleration_mm_s2, p.acceleration_deg_s2)
    }

    /// Firmware-clock ms a change from rest to `v` (or back) may take: the
    /// acceleration, plus a cycle to apply and two to measure.
    fn ramp_ms(&self, v: f32, w: f32) -> f64 {
        let (a, b) = self.acceleration();
        f64::from((v.abs() / a).max(w.abs() / b)) * 1000.0 + 3.0 * f64::from(self.probe.cycle_ms)
    }

    /// Runs until cart `c` moves at (v, w) within the rest tolerances; the
    /// firmware-clock ms it took from the frame that first showed the
    /// setpoint applied.
    fn reach(&mut self, c: usize, v: f32, w: f32) -> Result<u32, String> {
        let first = self.probe.seq.wrapping_add(1);
        let Some(applied) = self.probe.until(0.1, |s| s.applied_seq >= first) else {
            return Err(format!("seq {first} not applied within 100 ms"));
        };
        let near = |s: &super::Seen| {
            (s.carts[c].trans_mm_s - v).abs() <= 0.05 && (s.carts[c].rot_deg_s - w).abs() <= 0.2
        };
        if near(&applied) {
            return Ok(0);
        }
        match self.probe.until(0.5, near) {
            Some(s) => Ok(s.time_ms.wrapping_sub(applied.time_ms)),
            None => {
                let l = self.latest().map(|s| s.velocity(c)).unwrap_or_default();
                Err(format!(
                    "cart {} at {:.2} mm/s, {:.1} deg/s 500 ms after being told {v} mm/s, {w} deg/s",
                    super::cart_name(c),
                    l.0,
                    l.1
                ))
            }
        }
    }

    /// Brings an engaged cart back to home by velocity (a position move of
    /// an engaged cart is refused, rule 4): 2 mm/s and 4 deg/s towards it,
    /// each axis stopped once within 0.05 mm and 0.2 deg.
    fn engaged_home(&mut self, c: usize) {
        for _ in 0..400 {
            let Some(s) = self.latest() else { return };
            let (x, r) = (s.carts[c].trans_mm, s.carts[c].rot_deg);
            let t = if x.abs() > 0.05 {
                -2.0 * x.signum()
            } else {
                0.0
            };
            let w = if r.abs() > 0.2 {
                -4.0 * r.signum()
            } else {
                0.0
            };
            let clamp = self.probe.command.carts[c].clamp;
            let cmd = self.with_cart(c, moving(t, w, clamp));
            self.set(cmd);
            if t == 0.0 && w == 0.0 || self.probe.must_stop().is_some() {
                break;
            }
            self.probe.run_for(0.005);
        }
        let cmd = self.with_cart(c, rest(self.probe.command.carts[c].clamp));
        self.set(cmd);
        self.probe.until(0.3, |s| s.at_rest());
    }

    /// A released cart to home by position, then at rest.
    fn released_home(&mut self, c: usize) {
        let cmd = self.with_cart(
            c,
            WireCart {
                trans: position(0.0),
                rot: position(0.0),
                clamp: false,
            },
        );
        self.set(cmd);
        self.probe.until(0.5, |s| {
            s.carts[c].trans_mm.abs() <= 0.01 && s.carts[c].rot_deg.abs() <= 0.1 && s.at_rest()
        });
        let cmd = self.with_cart(c, rest(false));
        self.set(cmd);
        self.probe.run_for(self.cycles(2.0));
    }

    pub(super) fn motion_velocity(&mut self) -> Verdict {
        let (v, w) = (3.0, 6.0);
        let go = self.with_cart(A, moving(v, w, true));
        self.set(go);
        let up = self.reach(A, v, w)?;
        self.probe.run_for(0.2);
        let steady = self.probe.seen[self.probe.seen.len().saturating_sub(20)..]
            .iter()
            .all(|s| (s.carts[A].trans_mm_s - v).abs() <= 0.05);
        let stop = self.with_cart(A, rest(true));
        self.set(stop);
        let down = self.reach(A, 0.0, 0.0)?;
        self.engaged_home(A);
        let allowed = self.ramp_ms(v, w);
        let saw = format!(
            "cart A told {v} mm/s and {w} deg/s: there in {up} ms, at rest again in {down} ms (firmware clock; {allowed:.0} ms allowed at the stated acceleration)"
        );
        if f64::from(up) > allowed || f64::from(down) > allowed {
            Err(saw)
        } else if !steady {
            Err(format!(
                "{saw}, but its velocity wandered by more than 0.05 mm/s"
            ))
        } else {
            Ok(saw)
        }
    }

    pub(super) fn motion_position(&mut self) -> Verdict {
        let (x, r) = (0.5, 2.0);
        let go = self.with_cart(
            B,
            WireCart {
                trans: position(x),
                rot: position(r),
                clamp: false,
            },
        );
        self.set(go);
        let start = self.probe.now_s();
        let there = self.probe.until(0.5, |s| {
            (s.carts[B].trans_mm - x).abs() <= 0.01
                && (s.carts[B].rot_deg - r).abs() <= 0.1
                && s.at_rest()
        });
        let took = self.probe.now_s() - start;
        let v = match there {
            Some(_) => Ok(format!(
                "released cart B told position {x} mm, {r} deg: there and at rest within {:.0} ms, then home",
                took * 1000.0
            )),
            None => {
                let l = self.latest().map(|s| s.carts[B]);
                Err(format!(
                    "cart B told position {x} mm, {r} deg: at {:?} mm, {:?} deg after 500 ms",
                    l.map(|c| c.trans_mm),
                    l.map(|c| c.rot_deg)
                ))
            }
        };
        self.released_home(B);
        v
    }

    pub(super) fn setpoint_lifetime(&mut self) -> Verdict {
        let v = 3.0;
        let go = self.with_cart(A, moving(v, 0.0, true));
        self.set(go);
        self.reach(A, v, 0.0)?;
        self.probe.run_for(0.05);
        let last = self.probe.seq;
        let from = self.probe.seen.len();
        // Silent for less than the watchdog's 50 ms: the setpoint's own
        // lifetime must stop the axis. The firmware sees the silence as
        // the host made it, whatever the link's delay; its frames tell the
        // rest, by its own clock.
        self.probe.feeding = false;
        self.probe.run_for(0.03);
        let rest_cmd = self.with_cart(A, rest(true));
        self.set(rest_cmd);
        let back = self.applied_next(0.3);
        let frames = &self.probe.seen[from..];
        let shown = frames
            .iter()
            .find(|s| s.applied_seq >= last)
            .map(|s| s.time_ms);
        let stopped = frames
            .iter()
            .find(|s| s.applied_seq == last && s.carts[A].trans_mm_s.abs() <= 0.05)
            .copied();
        let ttl = f64::from(self.probe.ttl_ms);
        let allowed = ttl + self.ramp_ms(v, 0.0);
        let v = match (stopped, shown) {
            (Some(s), Some(t)) => {
                let after = f64::from(s.time_ms.wrapping_sub(t));
                let saw = format!(
                    "no setpoint for 30 ms after seq {last} (ttl {ttl:.0} ms): cart A at rest {after:.0} ms after it showed applied (firmware clock; {allowed:.0} ms allowed), still armed"
                );
                if after > allowed || s.state != state::ARMED {
                    Err(saw)
                } else {
                    Ok(saw)
                }
            }
            _ => Err(format!(
                "no setpoint for 30 ms after seq {last} (ttl {ttl:.0} ms): cart A did not come to rest before the next setpoint"
            )),
        };
        if back.is_none() {
            return Err("after the silence the next setpoint was not applied".into());
        }
        self.engaged_home(A);
        v
    }

    /// Sends `bad` for 20 ms, then the command it replaced, and reads the
    /// firmware's frames of that time (by its clock, whatever the link's
    /// delay): Ok when the first was refused with `code`, none applied,
    /// the axes came to rest, and the next good setpoint applied.
    fn refuse(&mut self, bad: Command, code: u8, what: &str) -> Verdict {
        let Some(before) = self.latest() else {
            return Err("no telemetry".into());
        };
        let good = self.probe.command;
        let last_good = self.probe.seq;
        let moving_before = !before.at_rest();
        let from = self.probe.seen.len();
        self.set(bad);
        self.probe.run_for(0.02);
        let last_bad = self.probe.seq;
        self.set(good);
        let back = self.probe.until(0.3, |s| s.applied_seq > last_bad);
        let frames = &self.probe.seen[from..];
        let name = refusal::name(code).unwrap_or("?");
        let applied = frames
            .iter()
            .find(|s| s.applied_seq > last_good && s.applied_seq <= last_bad);
        if let Some(a) = applied {
            return Err(format!(
                "{what}: applied (applied_seq {}, sent as {}..={last_bad})",
                a.applied_seq,
                last_good + 1
            ));
        }
        let Some(g) = frames.iter().position(|s| s.refused > before.refused) else {
            return Err(format!(
                "{what}: not refused (refused stayed {}; seq {} to {last_bad} not applied either)",
                before.refused,
                last_good + 1
            ));
        };
        let first = frames[g];
        if first.refusal != code {
            return Err(format!(
                "{what}: refused with code {}, {code} due ({name})",
                first.refusal
            ));
        }
        let rest_ms = frames[g..]
            .iter()
            .take_while(|s| s.applied_seq <= last_bad)
            .find(|s| s.at_rest())
            .map(|s| s.time_ms.wrapping_sub(first.time_ms));
        let Some(rest_ms) = rest_ms else {
            return Err(format!(
                "{what}: refused {code}, but the axes did not come to rest before the next good setpoint"
            ));
        };
        let allowed = self.ramp_ms(3.0, 0.0);
        if f64::from(rest_ms) > allowed {
            return Err(format!(
                "{what}: refused {code}, at rest only {rest_ms} ms later ({allowed:.0} ms allowed)"
            ));
        }
        if back.is_none() {
            return Err(format!(
                "{what}: refused {code}; the next good setpoint was not applied"
            ));
        }
        Ok(format!(
            "{what}: refused {code} ({name}){}, none applied, the next good one applied",
            if moving_before {
                format!(", at rest {rest_ms} ms later")
            } else {
                String::new()
            }
        ))
    }

    pub(super) fn refusal_last_gripper(&mut self) -> Verdict {
        let bad = self.with_cart(A, rest(false));
        self.refuse(
            bad,
            refusal::LAST_GRIP,
            "releasing cart A, the only clamped one, outside an exchange",
        )
    }

    pub(super) fn refusal_instrument_limit(&mut self) -> Verdict {
        let bad = self.with_cart(
            A,
            WireCart {
                trans: position(0.5),
                rot: velocity(0.0),
                clamp: true,
            },
        );
        let first = self.refuse(
            bad,
            refusal::INSTRUMENT_LIMIT,
            "clamped cart A in position mode",
        )?;
        // Limits of 2 mm/s and 8 deg/s from an arm: 3 mm/s is over them,
        // 1.5 mm/s is not.
        if self.arm_with([2.0, 8.0]).is_none() {
            return Err("an arm with limits 2 mm/s, 8 deg/s did not arm".into());
        }
        let bad = self.with_cart(A, moving(3.0, 0.0, true));
        let second = self.refuse(
            bad,
            refusal::INSTRUMENT_LIMIT,
            "3 mm/s under an arm's 2 mm/s limit",
        );
        let refused = self.latest().map(|s| s.refused);
        let within = self.with_cart(A, moving(1.5, 0.0, true));
        self.set(within);
        let inside = self.reach(A, 1.5, 0.0);
        let after = self.latest().map(|s| s.refused);
        let stop = self.with_cart(A, rest(true));
        self.set(stop);
        self.probe.until(0.1, |s| s.at_rest());
        self.engaged_home(A);
        let rearmed = self.arm_with(instrument_limits(&self.config));
        let second = second?;
        if inside.is_err() || after != refused {
            return Err(format!(
                "{first}; {second}; but 1.5 mm/s, within the limit, was not taken"
            ));
        }
        if rearmed.is_none() {
            return Err("an arm back to the instrument's limits did not arm".into());
        }
        Ok(format!("{first}; {second}; 1.5 mm/s taken"))
    }

    pub(super) fn refusal_grip_at_speed(&mut self) -> Verdict {
        let go = self.with_cart(B, moving(3.0, 0.0, false));
        self.set(go);
        self.reach(B, 3.0, 0.0)?;
        let bad = self.with_cart(B, moving(3.0, 0.0, true));
        let v = self.refuse(
            bad,
            refusal::GRIP_AT_SPEED,
            "clamping cart B at 3 mm/s beside clamped cart A at rest",
        );
        let stop = self.with_cart(B, rest(false));
        self.set(stop);
        self.probe.until(0.1, |s| s.at_rest());
        self.released_home(B);
        v
    }

    /// Clamps or releases cart `c` at rest; Ok once it is there.
    fn grip_at_rest(&mut self, c: usize, clamp: bool) -> Result<(), String> {
        let cmd = self.with_cart(c, rest(clamp));
        self.set(cmd);
        let to = if clamp { 2 } else { 0 };
        match self.probe.until(0.5, |s| s.carts[c].grip == to) {
            Some(_) => Ok(()),
            None => Err(format!(
                "cart {} not {} within 500 ms at rest",
                super::cart_name(c),
                if clamp { "clamped" } else { "released" }
            )),
        }
    }

    /// Rules 3, 6 and 5, one state leading to the next; records each.
    pub(super) fn refusals_apart_no_grip_exchange(&mut self) -> Verdict {
        let three = self.grip_at_rest(B, true).and_then(|_| {
            let bad = self.with_cart(B, moving(2.0, 0.0, true));
            self.refuse(
                bad,
                refusal::CARTS_APART,
                "cart B at 2 mm/s, cart A at rest, both clamped",
            )
        });
        self.record("refusal.3-carts-apart", REFUSALS, three);
        let six = self
            .grip_at_rest(B, false)
            .and_then(|_| {
                self.probe.command.exchange = true;
                self.grip_at_rest(A, false)
            })
            .and_then(|_| {
                let mut bad = self.probe.command;
                bad.exchange = false;
                self.refuse(
                    bad,
                    refusal::NO_GRIP,
                    "both grippers open, the exchange bit clear",
                )
            });
        self.record("refusal.6-no-grip", REFUSALS, six);
        let mut bad = self.probe.command;
        bad.exchange = true;
        bad.carts[A] = moving(2.0, 0.0, false);
        let five = self.refuse(
            bad,
            refusal::EXCHANGE_AT_SPEED,
            "cart A at 2 mm/s, both open in an exchange",
        );
        self.record("refusal.5-exchange-at-speed", REFUSALS, five);
        self.skip(
            "refusal.7-driver-unknown",
            REFUSALS,
            "a host cannot make a driver stop answering; see the board's own tests".into(),
        );
        Ok(String::new())
    }

    /// The safe end: both carts at home, at rest, clamped as at boot, then
    /// enable = 0.
    pub(super) fn finish(&mut self) {
        self.probe.command.exchange = true;
        let _ = self.grip_at_rest(A, true);
        self.probe.command.exchange = false;
        self.released_home(B);
        let _ = self.grip_at_rest(B, true);
        self.stop_everything();
    }

    /// The clauses watched on every frame of the whole check.
    pub(super) fn throughout(&mut self) {
        const WATCHED: [(&str, &str); 9] = [
            ("telemetry.frames", super::FRAMING),
            ("telemetry.order", TELEMETRY),
            ("telemetry.sound", TELEMETRY),
            ("telemetry.flow", TIMING),
            ("boot.same", HELLO),
            ("watchdog.fed", TIMING),
            ("air.supply", AIR),
            ("drivers.quiet", TELEMETRY),
            ("safety.limits", STATES),
        ];
        // What was never seen was not kept either.
        if !self.probe.identified || self.probe.watch.frames == 0 {
            let why = if self.probe.identified {
                "not run: no telemetry frame at all"
            } else {
                "not run: the handshake did not complete"
            };
            for (clause, section) in WATCHED {
                if clause == "telemetry.flow" && self.probe.identified {
                    self.record(clause, section, Err("no telemetry frame at all".into()));
                } else {
                    self.skip(clause, section, why.into());
                }
            }
            return;
        }
        let again = if self.probe.watch.port.is_none() {
            let nonce = self.boot_id.unwrap_or(0) ^ 0x0BAD_CAFE;
            self.hello(nonce, 0.5)
        } else {
            None
        };
        let w = self.probe.watch.clone();
        let frames = w.frames;
        self.record(
            "telemetry.frames",
            super::FRAMING,
            match (w.bad_frames, &w.first_bad) {
                (0, _) => Ok(format!("{frames} telemetry frames, none bad")),
                (n, first) => Err(format!(
                    "{n} bad frames from the firmware (first: {})",
                    first.as_deref().unwrap_or("?")
                )),
            },
        );
        self.record(
            "telemetry.order",
            TELEMETRY,
            match w.clock_back.as_ref().or(w.clock_odd.as_ref()) {
                Some(e) => Err(e.clone()),
                None => Ok(format!(
                    "the clock stepped by whole cycles and never back; {} frames lost of {}{}",
                    w.lost_frames,
                    frames + w.lost_frames,
                    match w.largest_gap {
                        (0, _) => String::new(),
                        (n, at) => format!(" (the most at once: {n}, after {at} ms)"),
                    }
                )),
            },
        );
        self.record(
            "telemetry.sound",
            TELEMETRY,
            w.unsound
                .clone()
                .map_or(Ok("every value a number, every code defined".into()), Err),
        );
        self.record(
            "telemetry.flow",
            TIMING,
            match &w.port {
                Some(e) => Err(format!("the port failed: {e}")),
                None if w.longest_silence_s > 0.1 => {
                    Err(super::super::probe::silence(w.longest_silence_s))
                }
                None => Ok(format!(
                    "the longest time without telemetry: {:.0} ms",
                    w.longest_silence_s * 1000.0
                )),
            },
        );
        let same = match (&w.reboot, again) {
            (Some(e), _) => Err(e.clone()),
            (None, Some((_, Message::HelloReply { boot_id, .. })))
                if Some(boot_id) == self.boot_id =>
            {
                Ok(format!(
                    "boot_id 0x{boot_id:08X} at the end as at the start"
                ))
            }
            (None, Some((_, Message::HelloReply { boot_id, .. }))) => Err(format!(
                "boot_id 0x{boot_id:08X} at the end, 0x{:08X} at the start: the firmware restarted",
                self.boot_id.unwrap_or(0)
            )),
            (None, _) => Err("no hello_reply at the end".into()),
        };
        self.record("boot.same", HELLO, same);
        self.record(
            "watchdog.fed",
            TIMING,
            w.left_armed.clone().map_or(
                Ok("armed all the while setpoints went out every period".into()),
                Err,
            ),
        );
        self.record(
            "air.supply",
            AIR,
            w.air.clone().map_or(
                Ok(if self.probe.air_sensor {
                    "air 1 (up) in every frame".into()
                } else {
                    "air 0 (not monitored) in every frame, as air_sensor 0 says".into()
                }),
                Err,
            ),
        );
        self.record(
            "drivers.quiet",
            TELEMETRY,
            w.driver_errors
                .clone()
                .map_or(Ok("no driver error while armed".into()), Err),
        );
        self.record(
            "safety.limits",
            STATES,
            w.unsafe_seen.clone().map_or(
                Ok(format!(
                    "referenced carts stayed within {} mm and {} deg of home, under {} mm/s and {} deg/s",
                    super::super::TRAVEL_MM,
                    super::super::TRAVEL_DEG,
                    super::super::SPEED_MM_S,
                    super::super::SPEED_DEG_S
                )),
                Err,
            ),
        );
    }
}
