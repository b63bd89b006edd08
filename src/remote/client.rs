//! A console's side of a robot node: the same control seam as the
//! in-process control thread (commands in, reports out), over Zenoh.
//!
//! A sender thread publishes the command in force every 10 ms, whatever
//! the console's event loop is doing (the node holds when the stream stops
//! for 50 ms); states arrive on Zenoh's threads and go to the console as
//! reports, their times moved into the console's clock.

use super::wire::{self, CommandFrame, Role, StateFrame, WIRE_VERSION};
use crate::control::{
    Clock, ControlReport, ControlSeam, OperatorCommand, PANIC_HALT, RemoteView, StopLatch,
};
use crate::link::LinkError;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Where and as what a console connects.
#[derive(Clone, Debug)]
pub struct ConnectOptions {
    pub endpoint: String,
    pub robot: String,
    pub role: Role,
    /// The node must answer (a first state) within this.
    pub answer_within: Duration,
}

/// How often a console sends its command.
pub const SEND_PERIOD: Duration = Duration::from_millis(10);
/// At most one frame per this, however often the command changes.
const MIN_GAP: Duration = Duration::from_millis(2);
/// No state for this long: the console shows the node as lost.
const STATE_LOST_S: f64 = 0.2;

type Deliver = Box<dyn FnMut(ControlReport) -> bool + Send>;

/// What the state callback and the sender share.
struct Shared {
    console: String,
    endpoint: String,
    role: Role,
    epoch: AtomicU64,
    seen_seq: AtomicU64,
    /// Console time of the newest state (f64 bits).
    last_state_s: AtomicU64,
    last_report: Mutex<Option<ControlReport>>,
    /// (arrival, arrival - sent) of states: the node-to-console offset is
    /// the smallest over the last second.
    offsets: Mutex<VecDeque<(f64, f64)>>,
    deliver: Mutex<Deliver>,
    gone: AtomicBool,
}

impl Shared {
    fn deliver(&self, report: ControlReport) {
        let mut d = self.deliver.lock().unwrap_or_else(|p| p.into_inner());
        if !d(report) {
            self.gone.store(true, Ordering::SeqCst);
        }
    }

    fn offset(&self, arrival_s: f64, sent_s: f64) -> f64 {
        let mut q = self.offsets.lock().unwrap_or_else(|p| p.into_inner());
        let o = arrival_s - sent_s;
        while q.back().is_some_and(|&(_, b)| b >= o) {
            q.pop_back();
        }
        q.push_back((arrival_s, o));
        while q.front().is_some_and(|&(t, _)| t < arrival_s - 1.0) {
            q.pop_front();
        }
        q.front().map_or(o, |&(_, m)| m)
    }

    /// A state from the node, arrived at console time `arrival_s`.
    fn state(&self, frame: StateFrame, arrival_s: f64) {
        if frame.version != WIRE_VERSION {
            return;
        }
        let offset = self.offset(arrival_s, frame.sent_s);
        let gate = &frame.gate;
        let holds = gate
            .holder
            .as_ref()
            .is_some_and(|h| h.console == self.console);
        if holds {
            self.epoch.store(gate.epoch, Ordering::SeqCst);
        }
        self.seen_seq.store(frame.seq, Ordering::SeqCst);
        self.last_state_s
            .store(arrival_s.to_bits(), Ordering::SeqCst);
        let rtt_ms = gate
            .echoes
            .iter()
            .find(|e| e.console == self.console)
            .map(|e| (arrival_s - e.sent_s) * 1e3);
        let mut report = frame.report;
        report.time_s += offset;
        if let Some(t) = &mut report.telemetry {
            t.time_s += offset;
            for c in crate::robot::CartId::ALL {
                t.carts[c].grip_since_s += offset;
            }
        }
        report.remote = Some(RemoteView {
            robot: frame.robot,
            endpoint: self.endpoint.clone(),
            console: self.console.clone(),
            holds_control: holds,
            observer: self.role == Role::Observer,
            holder: gate
                .holder
                .as_ref()
                .map(|h| format!("{} ({})", h.console, h.role.name())),
            state: gate.state,
            hold: gate.hold.clone(),
            holds: gate.holds,
            rtt_ms,
            loop_age_ms: gate.loop_age_ms,
            speed_scale: gate.speed_scale,
            present: gate.present.clone(),
        });
        *self.last_report.lock().unwrap_or_else(|p| p.into_inner()) = Some(report.clone());
        self.deliver(report);
    }
}

/// A control loop on a robot node, as the console sees it.
pub struct RemoteSeam {
    command: Arc<Mutex<OperatorCommand>>,
    wake: std::sync::mpsc::SyncSender<()>,
    stop: Arc<AtomicBool>,
    sender: Option<std::thread::JoinHandle<()>>,
    session: zenoh::Session,
}

impl RemoteSeam {
    /// Connects to the node at `opts.endpoint` and waits for its first
    /// state; every report from then on goes to `deliver`.
    pub fn connect(
        opts: &ConnectOptions,
        clock: Clock,
        latch: Arc<StopLatch>,
        deliver: impl FnMut(ControlReport) -> bool + Send + 'static,
    ) -> Result<Self, String> {
        super::check_endpoint(&opts.endpoint)?;
        let session = super::session(&[], std::slice::from_ref(&opts.endpoint))
            .map_err(|e| format!("cannot connect to {}: {e}", opts.endpoint))?;
        let mut nonce = [0u8; 3];
        let _ = getrandom::fill(&mut nonce);
        let console = format!(
            "{}-{}-{:02x}{:02x}{:02x}",
            opts.role.name(),
            std::process::id(),
            nonce[0],
            nonce[1],
            nonce[2]
        );
        let shared = Arc::new(Shared {
            console: console.clone(),
            endpoint: opts.endpoint.clone(),
            role: opts.role,
            epoch: AtomicU64::new(0),
            seen_seq: AtomicU64::new(0),
            last_state_s: AtomicU64::new(f64::NEG_INFINITY.to_bits()),
            last_report: Mutex::new(None),
            offsets: Mutex::new(VecDeque::with_capacity(512)),
            deliver: Mutex::new(Box::new(deliver)),
            gone: AtomicBool::new(false),
        });
        let key = |what: &str| wire::key(&opts.robot, what);
        let s = shared.clone();
        let first = Arc::new(AtomicBool::new(false));
        let f = first.clone();
        let subscriber = session
            .declare_subscriber(key("state"))
            .callback(move |sample| {
                let arrival = clock.now_s();
                if let Ok(frame) =
                    serde_json::from_slice::<StateFrame>(&sample.payload().to_bytes())
                {
                    f.store(true, Ordering::SeqCst);
                    s.state(frame, arrival);
                }
            })
            .wait()
            .map_err(|e| e.to_string())?;
        let token = session
            .liveliness()
            .declare_token(key(&format!("alive/console/{console}")))
            .wait()
            .map_err(|e| e.to_string())?;
        let publisher = super::control_publisher(&session, key("ctl/command"))?;
        let deadline = Instant::now() + opts.answer_within;
        while !first.load(Ordering::SeqCst) {
            if Instant::now() > deadline {
                let _ = session.close().wait();
                return Err(format!(
                    "no roboevi node answered at {} within {:.0} s (is `roboevi serve` running there, for robot {:?}?)",
                    opts.endpoint,
                    opts.answer_within.as_secs_f64(),
                    opts.robot
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let command = Arc::new(Mutex::new(OperatorCommand::halt(clock.now_s())));
        let (wake, wake_rx) = std::sync::mpsc::sync_channel::<()>(1);
        let stop = Arc::new(AtomicBool::new(false));
        let (cmd, stop_flag, s) = (command.clone(), stop.clone(), shared.clone());
        let role = opts.role;
        let sender = std::thread::Builder::new()
            .name("remote-send".into())
            .spawn(move || {
                // Declared here, dropped (undeclared) when the sender ends.
                let (_subscriber, _token) = (subscriber, token);
                let mut seq = 0u64;
                let mut last_send = Instant::now() - SEND_PERIOD;
                let mut last_lost_s = f64::NEG_INFINITY;
                let send = |seq: u64, command: OperatorCommand, release: bool| {
                    let frame = CommandFrame {
                        version: WIRE_VERSION,
                        console: s.console.clone(),
                        role,
                        epoch: s.epoch.load(Ordering::SeqCst),
                        seq,
                        sent_s: clock.now_s(),
                        seen_state_seq: s.seen_seq.load(Ordering::SeqCst),
                        release,
                        command,
                    };
                    if let Ok(bytes) = serde_json::to_vec(&frame) {
                        let _ = publisher.put(bytes).wait();
                    }
                };
                loop {
                    // A new command goes out at once (at most one per
                    // MIN_GAP); the same one again every SEND_PERIOD.
                    let wait = (last_send + SEND_PERIOD).saturating_duration_since(Instant::now());
                    if !wait.is_zero() && wake_rx.recv_timeout(wait).is_ok() {
                        let since = last_send.elapsed();
                        if since < MIN_GAP {
                            std::thread::sleep(MIN_GAP - since);
                        }
                    }
                    last_send = Instant::now();
                    let now = clock.now_s();
                    let mut command = *cmd.lock().unwrap_or_else(|p| p.into_inner());
                    if PANIC_HALT.load(Ordering::Relaxed) || latch.halting() {
                        command.halt = true;
                        command.disable = true;
                        command.issued_s = now;
                    }
                    command.estop |= latch.estop_pending();
                    let stopping =
                        stop_flag.load(Ordering::SeqCst) || s.gone.load(Ordering::SeqCst);
                    seq += 1;
                    if stopping {
                        // Give control back: the node holds (axes to rest,
                        // grips kept). Sent a few times: a frame may drop.
                        command.halt = true;
                        command.disable = true;
                        for _ in 0..3 {
                            send(seq, command, true);
                            seq += 1;
                            std::thread::sleep(SEND_PERIOD);
                        }
                        break;
                    }
                    send(seq, command, false);
                    // A node that went quiet is shown as a lost link.
                    let last = f64::from_bits(s.last_state_s.load(Ordering::SeqCst));
                    if now - last > STATE_LOST_S && now - last_lost_s > 0.1 {
                        last_lost_s = now;
                        let report = s
                            .last_report
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .clone();
                        if let Some(mut r) = report {
                            r.time_s = now;
                            r.link_error = Some(LinkError::Lost(format!(
                                "no state from the robot node for {:.0} ms",
                                (now - last) * 1e3
                            )));
                            r.faults.clear();
                            if let Some(v) = &mut r.remote {
                                v.rtt_ms = None;
                            }
                            s.deliver(r);
                        }
                    }
                }
            })
            .map_err(|e| e.to_string())?;
        Ok(RemoteSeam {
            command,
            wake,
            stop,
            sender: Some(sender),
            session,
        })
    }
}

impl ControlSeam for RemoteSeam {
    fn send(&self, command: OperatorCommand) {
        *self.command.lock().unwrap_or_else(|p| p.into_inner()) = command;
        let _ = self.wake.try_send(());
    }

    fn shutdown(mut self: Box<Self>) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.sender.take() {
            let _ = h.join();
        }
        let _ = self.session.close().wait();
    }
}
