//! The clauses of the handshake and the telemetry's cadence: what a host
//! sees before it arms anything.

use super::{Check, Verdict};
use crate::link::serial::parameters_differ;
use crate::protocol::{MAX_FIRMWARE_CYCLE_MS, Message, PROTOCOL_VERSION, fingerprint};

impl Check<'_> {
    pub(super) fn hello(&mut self, nonce: u32, timeout_s: f64) -> Option<(f64, Message)> {
        let hello = Message::Hello {
            protocol_version: PROTOCOL_VERSION,
            fingerprint: fingerprint(),
            host_nonce: nonce,
        };
        let start = self.probe.now_s();
        let mut sent = f64::NEG_INFINITY;
        while self.probe.now_s() - start < timeout_s {
            if self.probe.now_s() - sent >= 0.1 {
                self.probe.send(&hello);
                sent = self.probe.now_s();
            }
            self.probe.run_for(0.002);
            let found = self.probe.replies.iter().find(|(_, m)| {
                matches!(m, Message::HelloReply { host_nonce, .. } if *host_nonce == nonce)
            });
            if let Some((at, m)) = found {
                return Some((*at - start, m.clone()));
            }
            if self.probe.watch.port.is_some() {
                return None;
            }
        }
        None
    }

    pub(super) fn reply(&self) -> Option<&Message> {
        self.probe.replies.first().map(|(_, m)| m)
    }

    pub(super) fn handshake_reply(&mut self) -> Verdict {
        let nonce = getrandom::u32().unwrap_or(0x5EED_1234);
        match self.hello(nonce, 2.0) {
            Some((after, _)) => {
                // Keep only the answer to this hello as the reply.
                self.probe
                    .replies
                    .retain(|(_, m)| matches!(m, Message::HelloReply { host_nonce, .. } if *host_nonce == nonce));
                self.identify();
                Ok(format!(
                    "hello answered in {:.0} ms, echoing host_nonce 0x{nonce:08X}",
                    after * 1000.0
                ))
            }
            None => Err(match &self.probe.watch.port {
                Some(e) => format!("the port failed: {e}"),
                None => "no hello_reply echoing the hello's host_nonce within 2 s".into(),
            }),
        }
    }

    /// What the hello_reply says of the firmware, for the report and the
    /// watches.
    pub(super) fn identify(&mut self) {
        let Some(Message::HelloReply {
            protocol_version,
            firmware_version: v,
            boot_id,
            cycle_ms,
            air_sensor,
            ..
        }) = self.reply().cloned()
        else {
            return;
        };
        self.report.firmware = format!(
            "firmware {}.{}.{}, protocol {protocol_version}, boot 0x{boot_id:08X}, cycle {cycle_ms} ms, air supply {}",
            v[0],
            v[1],
            v[2],
            if air_sensor {
                "monitored"
            } else {
                "not monitored"
            }
        );
        self.boot_id = Some(boot_id);
        self.probe.cycle_ms = cycle_ms;
        self.probe.air_sensor = air_sensor;
        self.probe.identified = true;
    }

    pub(super) fn handshake_version(&mut self) -> Verdict {
        let Some(Message::HelloReply {
            protocol_version, ..
        }) = self.reply()
        else {
            return Err("no hello_reply".into());
        };
        let protocol_version = *protocol_version;
        if protocol_version == PROTOCOL_VERSION {
            Ok(format!("protocol_version {protocol_version}"))
        } else {
            Err(format!(
                "protocol_version {protocol_version}, the check's {PROTOCOL_VERSION}"
            ))
        }
    }

    pub(super) fn handshake_fingerprint(&mut self) -> Verdict {
        let Some(Message::HelloReply {
            fingerprint: fp, ..
        }) = self.reply()
        else {
            return Err("no hello_reply".into());
        };
        if *fp == fingerprint() {
            Ok(format!("fingerprint 0x{fp:08X}"))
        } else {
            Err(format!(
                "fingerprint 0x{fp:08X}, the layouts' 0x{:08X}",
                fingerprint()
            ))
        }
    }

    pub(super) fn handshake_cycle(&mut self) -> Verdict {
        let c = self.probe.cycle_ms;
        if (1..=MAX_FIRMWARE_CYCLE_MS).contains(&c) {
            Ok(format!("cycle_ms {c}"))
        } else {
            Err(format!(
                "cycle_ms {c}, outside 1 to {MAX_FIRMWARE_CYCLE_MS}"
            ))
        }
    }

    pub(super) fn handshake_parameters(&mut self) -> Verdict {
        let Some(Message::HelloReply { parameters, .. }) = self.reply() else {
            return Err("no hello_reply".into());
        };
        let differ = parameters_differ(parameters, &self.config);
        if differ.is_empty() {
            Ok("every parameter matches the configuration".into())
        } else {
            Err(differ.join("; "))
        }
    }

    pub(super) fn hello_every(&mut self) -> Verdict {
        let before = self.latest().map(|s| s.state);
        let nonce = self.boot_id.unwrap_or(0).rotate_left(7) ^ 0xA5A5_0F0F;
        let Some((after, Message::HelloReply { boot_id, .. })) = self.hello(nonce, 0.5) else {
            return Err(format!(
                "a second hello (host_nonce 0x{nonce:08X}) got no reply echoing it within 0.5 s"
            ));
        };
        let now = self.probe.next().map(|s| s.state);
        if Some(boot_id) != self.boot_id {
            return Err(format!("the second reply's boot_id is 0x{boot_id:08X}"));
        }
        if now != before {
            return Err(format!(
                "a hello changed the state from {before:?} to {now:?}"
            ));
        }
        Ok(format!(
            "a second hello answered in {:.0} ms with its own nonce; the state stayed",
            after * 1000.0
        ))
    }

    pub(super) fn telemetry_cadence(&mut self) -> Verdict {
        let from = self.probe.seen.len();
        let start = self.probe.now_s();
        self.probe.run_for(1.0);
        let took = self.probe.now_s() - start;
        let frames = &self.probe.seen[from..];
        let cycle = f64::from(self.probe.cycle_ms.max(1));
        let expected = took * 1000.0 / cycle;
        let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
            return Err(format!("no telemetry in {took:.2} s"));
        };
        let span = f64::from(last.time_ms.wrapping_sub(first.time_ms));
        let saw = format!(
            "{} frames in {took:.2} s at a {cycle} ms cycle ({expected:.0} due); the firmware's clock spans {span:.0} ms",
            frames.len()
        );
        if (frames.len() as f64) < 0.9 * expected {
            Err(format!("{saw}: fewer than 90 % of the cycles"))
        } else if let Some(odd) = &self.probe.watch.clock_odd {
            Err(format!("{saw}; {odd}"))
        } else {
            Ok(saw)
        }
    }
}
