//! The robot node's gate: which console controls the robot, and whether its
//! command may move it. Pure, time passed in; the control thread steps it
//! every period, so safety rests on the node, not on the network.
//!
//! - One lease holder; the bedside console pre-empts a remote one; an
//!   observer never holds (its E-STOP counts).
//! - A command moves the robot only from the holder, of the current epoch,
//!   newer than the last (replays and reordered frames are dropped).
//! - HOLD (axes to rest, grips kept) when the holder's stream is older than
//!   `stream_timeout_s`, or the operator loop (the age of the state the
//!   holder had seen) is older than `hold_loop_s`; speed scaled by
//!   `slow_scale` above `slow_loop_s`. A grant, a pre-emption, a release
//!   and an E-STOP hold too.
//! - HOLD latches: it ends only on a frame of the holder with a new
//!   `resume_seq`, its motion input released, no E-STOP asserted, and a
//!   fresh operator loop; motion needs a command after that.

use super::wire::{CommandFrame, Echo, GateStatus, Holder, Role, WIRE_VERSION, command_is_finite};
use crate::control::{OperatingState, OperatorCommand};
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// The gate's thresholds (`[remote]` in the configuration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GateConfig {
    pub stream_timeout_s: f64,
    pub slow_loop_s: f64,
    pub hold_loop_s: f64,
    pub slow_scale: f64,
    /// A holder not heard from for this long loses the lease.
    pub lease_s: f64,
}

impl Default for GateConfig {
    fn default() -> Self {
        GateConfig {
            stream_timeout_s: 0.050,
            slow_loop_s: 0.250,
            hold_loop_s: 0.400,
            slow_scale: 0.5,
            lease_s: 10.0,
        }
    }
}

/// Something the node reports (`wire::Event` without its times).
#[derive(Clone, Debug, PartialEq)]
pub struct GateEvent {
    pub event: &'static str,
    pub console: Option<String>,
    pub detail: Option<String>,
}

#[derive(Clone, Debug)]
struct Peer {
    seq: u64,
    arrival_s: f64,
    sent_s: f64,
    estop: bool,
    refused: bool,
}

/// States kept for the operator loop's age (by sequence).
const STATES_KEPT_S: f64 = 2.0;
/// The console-to-node clock offset: the smallest seen over this window.
const OFFSET_WINDOW_S: f64 = 1.0;

#[derive(Clone, Debug)]
pub struct Gate {
    cfg: GateConfig,
    peers: BTreeMap<String, Peer>,
    present: BTreeSet<String>,
    lease: Option<Holder>,
    epoch: u64,
    /// The holder's newest accepted frame and its arrival.
    latest: Option<(CommandFrame, f64)>,
    /// The newest command accepted from any holder: what a halt keeps of
    /// the instrument, the exchange and the sequences.
    kept: Option<OperatorCommand>,
    /// (arrival, arrival - sent) of the holder's frames, smallest offsets
    /// kept (a monotonic queue: the front is the window's minimum).
    offsets: VecDeque<(f64, f64)>,
    hold: Option<String>,
    holds: u64,
    estop: bool,
    /// The holder's `resume_seq` when the HOLD began (None: not yet seen).
    resume_mark: Option<u64>,
    states: VecDeque<(u64, f64)>,
    state_seq: u64,
    speed_scale: f64,
    loop_age_s: Option<f64>,
    refused: u64,
    events: Vec<GateEvent>,
    /// The resume's issue time in the holder's clock: a jog begun before
    /// it is not a fresh command and moves nothing.
    resumed_console_s: f64,
}

/// No motion input asserted: every jog at zero or past its deadline as of
/// the command's issue, no oscillation.
fn released(c: &OperatorCommand) -> bool {
    let idle = |j: &crate::control::AxisJog| j.velocity == 0.0 || j.until_s <= c.issued_s;
    idle(&c.jog.trans) && idle(&c.jog.rot) && c.wiggle.is_none()
}

impl Gate {
    pub fn new(cfg: GateConfig) -> Self {
        Gate {
            cfg,
            peers: BTreeMap::new(),
            present: BTreeSet::new(),
            lease: None,
            epoch: 0,
            latest: None,
            kept: None,
            offsets: VecDeque::with_capacity(256),
            // No holder yet: nothing moves until one is granted and resumes.
            hold: Some("no console holds control".into()),
            holds: 0,
            estop: false,
            resume_mark: None,
            states: VecDeque::with_capacity(1024),
            state_seq: 0,
            speed_scale: 1.0,
            loop_age_s: None,
            refused: 0,
            events: Vec::new(),
            resumed_console_s: f64::INFINITY,
        }
    }

    pub fn config(&self) -> GateConfig {
        self.cfg
    }

    fn event(&mut self, event: &'static str, console: Option<&str>, detail: String) {
        self.events.push(GateEvent {
            event,
            console: console.map(str::to_string),
            detail: Some(detail),
        });
    }

    /// What happened since the last call.
    pub fn take_events(&mut self) -> Vec<GateEvent> {
        std::mem::take(&mut self.events)
    }

    fn enter_hold(&mut self, why: String) {
        if self.hold.is_none() {
            self.holds += 1;
            self.event("hold", None, why.clone());
            self.hold = Some(why);
            // Only a resume sent after this counts.
            self.resume_mark = self.latest.as_ref().map(|(f, _)| f.command.resume_seq);
        }
    }

    fn refuse(&mut self, console: &str, why: &str) {
        self.refused += 1;
        // Said once per console; the count is in every state.
        let first = self
            .peers
            .get_mut(console)
            .map(|p| !std::mem::replace(&mut p.refused, true))
            .unwrap_or(true);
        if first {
            self.event("refused", Some(console), why.to_string());
        }
    }

    /// A frame that failed to decode (the node counts it).
    pub fn undecodable(&mut self, why: &str) {
        self.refused += 1;
        if self.refused == 1 || self.refused.is_power_of_two() {
            self.event("refused", None, format!("{why} ({} so far)", self.refused));
        }
    }

    /// A console's liveliness token appeared or vanished (presence only).
    pub fn presence(&mut self, console: &str, present: bool) {
        let changed = if present {
            self.present.insert(console.to_string())
        } else {
            self.present.remove(console)
        };
        if changed && !present {
            self.event("disconnect", Some(console), "liveliness token gone".into());
        }
    }

    /// A frame from a console, arrived at node time `arrival_s`.
    pub fn receive(&mut self, frame: CommandFrame, arrival_s: f64) {
        let id = frame.console.clone();
        if frame.version != WIRE_VERSION {
            return self.refuse(&id, &format!("wire version {}", frame.version));
        }
        if !command_is_finite(&frame.command) || !frame.sent_s.is_finite() {
            return self.refuse(&id, "a number that is not finite");
        }
        match self.peers.get(&id) {
            Some(p) if frame.seq <= p.seq => {
                return self.refuse(
                    &id,
                    "a frame not newer than the last (replayed or reordered)",
                );
            }
            Some(_) => {}
            None => self.event("connect", Some(&id), frame.role.name().into()),
        }
        let refused = self.peers.get(&id).is_some_and(|p| p.refused);
        self.peers.insert(
            id.clone(),
            Peer {
                seq: frame.seq,
                arrival_s,
                sent_s: frame.sent_s,
                estop: frame.command.estop,
                refused,
            },
        );
        if frame.command.estop && !self.estop {
            self.estop = true;
            self.event("estop", Some(&id), "E-STOP".into());
            self.hold = None;
            self.enter_hold(format!("E-STOP from {id}"));
        }
        let holder = self.lease.as_ref().map(|h| h.console.clone());
        if frame.release {
            if holder.as_deref() == Some(id.as_str()) {
                self.lease = None;
                self.latest = None;
                self.event("lease", Some(&id), "released".into());
                self.enter_hold(format!("control released by {id}"));
            }
            return;
        }
        let grant = match (&self.lease, frame.role) {
            (_, Role::Observer) => false,
            (None, _) => true,
            (Some(h), Role::Bedside) => h.console != id && h.role != Role::Bedside,
            _ => false,
        };
        if grant {
            let before = self.lease.as_ref().map(|h| h.console.clone());
            self.epoch += 1;
            self.lease = Some(Holder {
                console: id.clone(),
                role: frame.role,
            });
            self.latest = None;
            self.offsets.clear();
            let detail = match &before {
                Some(b) => format!("pre-empted {b}: granted to {id} (epoch {})", self.epoch),
                None => format!("granted to {id} (epoch {})", self.epoch),
            };
            self.event("lease", Some(&id), detail);
            // A new holder starts held: it moves only after its own resume.
            self.hold = None;
            self.enter_hold(match before {
                Some(b) => format!("pre-empted: {b} lost control to {id}"),
                None => format!("control granted to {id}: resume to move"),
            });
            return;
        }
        if holder.as_deref() != Some(id.as_str()) || frame.epoch != self.epoch {
            return;
        }
        // The holder's command.
        let offset = arrival_s - frame.sent_s;
        while self.offsets.back().is_some_and(|&(_, o)| o >= offset) {
            self.offsets.pop_back();
        }
        self.offsets.push_back((arrival_s, offset));
        while self
            .offsets
            .front()
            .is_some_and(|&(t, _)| t < arrival_s - OFFSET_WINDOW_S)
        {
            self.offsets.pop_front();
        }
        if self.hold.is_some() {
            let seq = frame.command.resume_seq;
            match self.resume_mark {
                None => self.resume_mark = Some(seq),
                Some(mark) if seq > mark => {
                    let asserted = self
                        .peers
                        .iter()
                        .filter(|(_, p)| arrival_s - p.arrival_s <= self.cfg.lease_s)
                        .find(|(_, p)| p.estop)
                        .map(|(c, _)| c.clone());
                    let loop_age = self.state_age(frame.seen_state_seq, arrival_s);
                    let why_not = if !released(&frame.command) {
                        Some("the motion input is not released".to_string())
                    } else if let Some(c) = asserted {
                        Some(format!("E-STOP still set at {c}"))
                    } else if loop_age.is_none_or(|a| a > self.cfg.hold_loop_s) {
                        Some("the operator loop is too slow".to_string())
                    } else {
                        None
                    };
                    self.resume_mark = Some(seq);
                    match why_not {
                        None => {
                            let was = self.hold.take().unwrap_or_default();
                            self.resumed_console_s = frame.command.issued_s;
                            self.estop = false;
                            self.event("resume", Some(&id), format!("resumed from: {was}"));
                        }
                        Some(why) => {
                            self.event("refused", Some(&id), format!("resume refused: {why}"));
                            // Still held: a new HOLD for the console, which
                            // left its own on the resume.
                            self.holds += 1;
                            self.hold = Some(format!("resume refused: {why}"));
                        }
                    }
                }
                Some(_) => {}
            }
        }
        self.kept = Some(frame.command);
        self.latest = Some((frame, arrival_s));
    }

    /// Node time the state `seq` was sent, if still kept.
    fn state_age(&self, seq: u64, now_s: f64) -> Option<f64> {
        let (first, _) = *self.states.front()?;
        let i = usize::try_from(seq.checked_sub(first)?).ok()?;
        self.states.get(i).map(|&(_, t)| now_s - t)
    }

    /// A state frame goes out at `now_s`: its sequence number.
    pub fn state_sent(&mut self, now_s: f64) -> u64 {
        self.state_seq += 1;
        self.states.push_back((self.state_seq, now_s));
        while self
            .states
            .front()
            .is_some_and(|&(_, t)| t < now_s - STATES_KEPT_S)
        {
            self.states.pop_front();
        }
        self.state_seq
    }

    /// The command in force over the control period starting at `now_s`,
    /// in node time.
    pub fn step(&mut self, now_s: f64) -> OperatorCommand {
        if let Some((frame, arrival)) = &self.latest {
            let stream_age = now_s - arrival;
            let loop_age = self.state_age(frame.seen_state_seq, now_s);
            self.loop_age_s = loop_age;
            if stream_age > self.cfg.lease_s {
                let id = frame.console.clone();
                self.lease = None;
                self.latest = None;
                self.event("lease", Some(&id), "expired: not heard from".into());
                self.enter_hold(format!("{id} not heard from: control freed"));
            } else if stream_age > self.cfg.stream_timeout_s {
                self.enter_hold(format!(
                    "command stream lost ({:.0} ms old)",
                    stream_age * 1e3
                ));
            } else {
                match loop_age {
                    Some(a) if a <= self.cfg.hold_loop_s => {}
                    Some(a) => self.enter_hold(format!(
                        "operator loop too slow ({:.0} ms > {:.0} ms)",
                        a * 1e3,
                        self.cfg.hold_loop_s * 1e3
                    )),
                    None => self.enter_hold("operator loop unknown".into()),
                }
            }
            self.speed_scale = match loop_age {
                Some(a) if a <= self.cfg.slow_loop_s => 1.0,
                _ => self.cfg.slow_scale,
            };
        } else {
            self.loop_age_s = None;
        }
        let quiet = self.cfg.lease_s;
        let gone: Vec<String> = self
            .peers
            .iter()
            .filter(|(c, p)| now_s - p.arrival_s > quiet && !self.present.contains(*c))
            .map(|(c, _)| c.clone())
            .collect();
        for c in gone {
            self.peers.remove(&c);
            self.event("disconnect", Some(&c), "not heard from".into());
        }
        match (&self.hold, &self.latest) {
            (None, Some((frame, _))) => {
                let offset = self.offsets.front().map_or(0.0, |&(_, o)| o);
                let mut c = frame.command;
                let scale = self.speed_scale;
                c.issued_s += offset;
                for axis in crate::robot::Axis::ALL {
                    let j = &mut c.jog[axis];
                    if j.since_s < self.resumed_console_s {
                        *j = Default::default();
                    }
                    j.until_s += offset;
                    j.since_s += offset;
                    j.velocity *= scale;
                }
                if c.wiggle.is_some_and(|w| w.since_s < self.resumed_console_s) {
                    c.wiggle = None;
                }
                if let Some(w) = &mut c.wiggle {
                    w.since_s += offset;
                    w.amplitude_deg *= scale;
                }
                c
            }
            _ => self.halted(now_s),
        }
    }

    /// Every axis to rest, grips kept, the robot disarmed; what the last
    /// command said of the instrument and an exchange is kept.
    fn halted(&self, now_s: f64) -> OperatorCommand {
        let mut c = self.kept.unwrap_or(OperatorCommand::halt(now_s));
        c.jog = Default::default();
        c.wiggle = None;
        c.halt = true;
        c.disable = true;
        c.issued_s = now_s;
        c
    }

    pub fn holder(&self) -> Option<&Holder> {
        self.lease.as_ref()
    }

    pub fn hold(&self) -> Option<&str> {
        self.hold.as_deref()
    }

    pub fn status(&self, now_s: f64) -> GateStatus {
        let state = if self.estop {
            OperatingState::Fault
        } else if self.hold.is_some() {
            OperatingState::Paused
        } else {
            OperatingState::Enabled
        };
        let mut present: Vec<String> = self.present.iter().cloned().collect();
        for c in self.peers.keys() {
            if !self.present.contains(c) {
                present.push(c.clone());
            }
        }
        GateStatus {
            holder: self.lease.clone(),
            epoch: self.epoch,
            state,
            hold: self.hold.clone(),
            holds: self.holds,
            speed_scale: self.speed_scale,
            stream_age_ms: self.latest.as_ref().map(|(_, a)| (now_s - a) * 1e3),
            loop_age_ms: self.loop_age_s.map(|a| a * 1e3),
            echoes: self
                .peers
                .iter()
                .map(|(c, p)| Echo {
                    console: c.clone(),
                    seq: p.seq,
                    sent_s: p.sent_s + (now_s - p.arrival_s),
                })
                .collect(),
            present,
            refused: self.refused,
        }
    }
}

#[cfg(test)]
mod tests;
