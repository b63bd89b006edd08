//! The robot over USB serial, speaking `assets/PROTOCOL.md`. The port is
//! read and written on its own thread; the control loop sees the latest
//! telemetry (positions as the firmware measured them) and hands over
//! setpoints.

use super::Clock;
use super::firmware::FirmwareSim;
pub use super::in_process::InProcess;
use super::received::{Shared, WINDOW_ROOM, lock, take_bytes};
use super::{Link, LinkError, LinkHealth};
use crate::config::Config;
use crate::protocol::{
    Decoder, Frame, Message, PROTOCOL_VERSION, WireAxis, WireCart, WireCartTelemetry, fingerprint,
    state,
};
pub use crate::protocol::{LATENCY_S, MAX_FIRMWARE_CYCLE_MS, link_latency_s};
use crate::robot::{
    AxisCommand, AxisTelemetry, CartId, CartTelemetry, GripCommand, GripState, PerAxis, PerCart,
    Reference, Setpoint, Telemetry,
};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// No valid telemetry for this long is a lost link.
pub const TELEMETRY_TIMEOUT_S: f64 = 0.1;

/// Frames that may wait for the serial thread: 64 control periods. More
/// means the port takes no bytes, and the link is lost.
const OUTBOX: usize = 64;

/// How long a read waits for bytes before it looks whether the link is
/// still wanted.
const READ_WAIT: Duration = Duration::from_millis(100);

pub struct SerialLink {
    path: String,
    /// Frames for the serial thread to write, bounded and on the stack:
    /// a setpoint costs the control loop no allocation.
    port: Port,
    shared: Arc<Mutex<Shared>>,
    clock: Clock,
    seq: u32,
    armed_once: bool,
    /// Console time of the last arm: telemetry from before it may still be
    /// on its way.
    armed_at_s: f64,
    /// The seq the last arm named: a frame whose applied_seq has reached it
    /// was sent after the firmware took the arm (the arm and the setpoints
    /// travel in order on one line), so its state is the armed one.
    arm_seq: u32,
    /// This connection's handshake nonce.
    nonce: u32,
    /// Setpoints go out enabled (false: a stop that disarmed the firmware).
    enabled: bool,
    /// What the firmware said of itself.
    pub firmware: String,
    boot_id: u32,
    /// Send times of the recent setpoints, by sequence number.
    sent: VecDeque<(u32, f64)>,
    /// Round trips over the last second: (arrival, rtt).
    rtts: VecDeque<(f64, f64)>,
    /// The round trips of the window, sorted in place to find a high one
    /// (room for all of them, so that finding it never allocates).
    rtt_scratch: Vec<f64>,
    /// The delay the drive plans with: the stated minimum, or the high
    /// round trip the window measured, whichever is longer.
    planned_latency_s: f64,
    last_applied: u32,
    /// Per cart, the grip state last reported and since when (console time).
    grips: [(GripState, f64); 2],
    /// The simulator's fault rules, applied to the telemetry.
    monitor: super::monitor::TelemetryMonitor,
    /// The lifetime each setpoint is sent with (see `setpoint_ttl_s`).
    ttl_ms: u16,
    /// An operator-confirmed exchange frees the instrument: setpoints say
    /// so, and the firmware lets both grippers open.
    exchange: bool,
    /// The firmware's count of refused setpoints when first seen.
    refused_seen: Option<u16>,
    /// The least delay the drive plans for, from the firmware's cycle.
    stated_latency_s: f64,
    /// The instrument's speed limits (mm/s, deg/s), told to the firmware
    /// at every arm: it refuses to move an engaged cart faster.
    instrument_limits: [f32; 2],
    /// Each cart's reference code as last reported.
    references: [u8; 2],
    /// The robot watches its grippers' air supply (its handshake said so).
    air_sensor: bool,
}

use crate::protocol::tic_error;

/// The instrument's speed limits the firmware is told at every arm (mm/s,
/// deg/s): the configuration's, the fastest any profile may go.
pub fn instrument_limits(config: &Config) -> [f32; 2] {
    [
        config.translation.velocity_limit_mm_s as f32,
        config.rotation.velocity_limit_deg_s as f32,
    ]
}

/// The arm the console sends: the seq of its next setpoint and the
/// instrument's limits.
pub fn arm_message(seq: u32, limits: [f32; 2]) -> Message {
    Message::Arm {
        seq,
        instrument_mm_s: limits[0],
        instrument_deg_s: limits[1],
    }
}

/// The Tic error bits in `bits`, named.
pub fn driver_errors(bits: u16) -> String {
    let named: Vec<String> = (0..16)
        .filter(|b| bits & (1 << b) != 0)
        .map(|b| match tic_error::NAMES.get(b) {
            Some(name) => (*name).to_string(),
            None => format!("bit {b}"),
        })
        .collect();
    format!("0x{bits:04x} ({})", named.join(", "))
}

/// Telemetry that cannot be true: not a number, codes the protocol does not
/// define. The robot is then halted as on a lost link.
pub(crate) fn implausible(carts: &[WireCartTelemetry; 2], fw_state: u8) -> Option<String> {
    for (c, w) in CartId::ALL.iter().zip(carts) {
        for (name, v) in [
            ("translation position", w.trans_mm),
            ("translation velocity", w.trans_mm_s),
            ("rotation position", w.rot_deg),
            ("rotation velocity", w.rot_deg_s),
        ] {
            if !v.is_finite() {
                return Some(format!("telemetry not a number: cart {c} {name} is {v}"));
            }
        }
        if w.grip > 3 {
            return Some(format!(
                "telemetry: cart {c} grip code {} is not defined",
                w.grip
            ));
        }
        if w.reference > crate::protocol::reference::FAILED {
            return Some(format!(
                "telemetry: cart {c} reference code {} is not defined",
                w.reference
            ));
        }
    }
    if fw_state > state::AIR_LOST {
        return Some(format!(
            "telemetry: firmware state {fw_state} is not defined"
        ));
    }
    None
}

/// Writes the frames it is given, as they come: a setpoint leaves the
/// moment the control loop hands it over.
fn writer_thread(
    mut port: Box<dyn serialport::SerialPort>,
    rx: Receiver<Frame>,
    shared: Arc<Mutex<Shared>>,
) {
    // Ends when the link is dropped (the sender with it).
    for frame in rx {
        if let Err(e) = port.write_all(&frame) {
            lock(&shared).lost = Some(if e.kind() == std::io::ErrorKind::TimedOut {
                format!("the port took no bytes: {e}")
            } else {
                closed(&e)
            });
            return;
        }
    }
}

/// A port that failed other than by a time-out is gone (unplugged, the
/// device removed): one wording whichever side saw it first, with the
/// system's reason.
fn closed(e: &std::io::Error) -> String {
    format!("the port closed ({e})")
}

/// Reads and decodes telemetry as it arrives. The read waits for bytes up
/// to `READ_WAIT`; telemetry comes every firmware cycle, so in operation a
/// read never times out (a time-out builds an error message, which would
/// cost the link's thread an allocation every cycle).
fn reader_thread(
    mut port: Box<dyn serialport::SerialPort>,
    shared: Arc<Mutex<Shared>>,
    clock: Clock,
) {
    let mut decoder = Decoder::new();
    let mut counted_bad = 0;
    let mut buf = [0u8; 512];
    loop {
        // Nobody holds the link any more: done.
        if Arc::strong_count(&shared) == 1 {
            return;
        }
        match port.read(&mut buf) {
            Ok(0) => {
                lock(&shared).lost = Some("the port closed".into());
                return;
            }
            Ok(n) => {
                let now = clock.now_s();
                take_bytes(
                    &mut lock(&shared),
                    &mut decoder,
                    &mut counted_bad,
                    &buf[..n],
                    now,
                );
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => {
                lock(&shared).lost = Some(closed(&e));
                return;
            }
        }
    }
}

/// A grip code (0-3; others are refused before this is asked).
pub fn grip(code: u8) -> GripState {
    match code {
        1 => GripState::Clamping,
        2 => GripState::Clamped,
        3 => GripState::Releasing,
        _ => GripState::Released,
    }
}

/// A cart's reference code (`protocol::reference`; others read as not
/// referenced).
pub fn reference_state(code: u8) -> Reference {
    match code {
        crate::protocol::reference::REFERENCED => Reference::Referenced,
        crate::protocol::reference::REFERENCING => Reference::Referencing,
        _ => Reference::Unreferenced,
    }
}

/// A cart's telemetry as the wire carries it, in the console's terms; the
/// time its grip state began is the host's to know.
pub fn cart_telemetry(c: &crate::protocol::WireCartTelemetry, grip_since_s: f64) -> CartTelemetry {
    CartTelemetry {
        axes: PerAxis::new(
            AxisTelemetry {
                position: c.trans_mm as f64,
                velocity: c.trans_mm_s as f64,
            },
            AxisTelemetry {
                position: c.rot_deg as f64,
                velocity: c.rot_deg_s as f64,
            },
        ),
        grip: grip(c.grip),
        grip_since_s,
        reference: reference_state(c.reference),
    }
}

/// A setpoint's carts as the wire carries them.
pub fn wire_carts(setpoint: &Setpoint) -> [WireCart; 2] {
    CartId::ALL.map(|c| {
        let s = setpoint.carts[c];
        let axis = |a: AxisCommand| match a {
            AxisCommand::Velocity(v) => WireAxis {
                position_mode: false,
                value: v as f32,
            },
            AxisCommand::Position(x) => WireAxis {
                position_mode: true,
                value: x as f32,
            },
        };
        WireCart {
            trans: axis(s.axes.trans),
            rot: axis(s.axes.rot),
            clamp: s.grip == GripCommand::Clamp,
        }
    })
}

/// Where the frames go: a port's writer thread, or a firmware in this
/// process.
enum Port {
    Threads(SyncSender<Frame>),
    InProcess(Box<InProcess>),
}

impl SerialLink {
    /// Opens `path` and shakes hands; refuses what it cannot drive safely.
    pub fn connect(
        path: &str,
        baud: u32,
        config: &Config,
        clock: Clock,
    ) -> Result<SerialLink, String> {
        if baud == 1200 {
            return Err("1200 baud would reboot an RP2040 into its bootloader; USB serial ignores the rate, so use any other (default 115200)".into());
        }
        let mut port = serialport::new(path, baud)
            .timeout(Duration::from_millis(2))
            .open()
            .map_err(|e| format!("cannot open {path}: {e}"))?;
        // Firmware may wait for DTR. A pseudo-terminal has no modem lines.
        let _ = port.write_data_terminal_ready(true);
        let (tx, rx) = mpsc::sync_channel(OUTBOX);
        let link = SerialLink::new(path, Port::Threads(tx), config, clock);
        let writer = port
            .try_clone()
            .map_err(|e| format!("cannot open {path} for writing: {e}"))?;
        let _ = port.set_timeout(READ_WAIT);
        let s = link.shared.clone();
        std::thread::Builder::new()
            .name("serial write".into())
            .spawn(move || writer_thread(writer, rx, s))
            .map_err(|e| format!("cannot start the serial thread: {e}"))?;
        let s = link.shared.clone();
        std::thread::Builder::new()
            .name("serial read".into())
            .spawn(move || reader_thread(port, s, clock))
            .map_err(|e| format!("cannot start the serial thread: {e}"))?;
        link.handshake(config)
    }

    /// The same handshake and link to a firmware in this process, in
    /// virtual time from 0 (see `InProcess`).
    pub fn in_process(wire: InProcess, config: &Config) -> Result<SerialLink, String> {
        let link = SerialLink::new(
            "firmware in process",
            Port::InProcess(Box::new(wire)),
            config,
            Clock::start(),
        );
        link.handshake(config)
    }

    /// The firmware in this process, where it is.
    pub fn in_process_firmware(&self) -> Option<&FirmwareSim> {
        match &self.port {
            Port::InProcess(w) => Some(&w.firmware),
            Port::Threads(_) => None,
        }
    }

    /// The same, to change (fault injection in tests).
    pub fn in_process_firmware_mut(&mut self) -> Option<&mut FirmwareSim> {
        match &mut self.port {
            Port::InProcess(w) => Some(&mut w.firmware),
            _ => None,
        }
    }

    fn new(path: &str, port: Port, config: &Config, clock: Clock) -> SerialLink {
        // Room for the one-second windows however the frames bunch (a
        // stalled machine delivers a backlog at once): the steady state
        // never grows them, so it never allocates.
        let shared = Arc::new(Mutex::new(Shared {
            arrivals: VecDeque::with_capacity(WINDOW_ROOM),
            ..Shared::default()
        }));
        SerialLink {
            path: path.to_string(),
            port,
            shared,
            clock,
            seq: 0,
            armed_once: false,
            armed_at_s: 0.0,
            arm_seq: 0,
            firmware: String::new(),
            nonce: 0,
            enabled: true,
            boot_id: 0,
            sent: VecDeque::with_capacity(WINDOW_ROOM),
            rtts: VecDeque::with_capacity(WINDOW_ROOM),
            rtt_scratch: Vec::with_capacity(WINDOW_ROOM),
            planned_latency_s: LATENCY_S,
            last_applied: 0,
            grips: [(GripState::Released, 0.0); 2],
            monitor: super::monitor::TelemetryMonitor::new(config),
            ttl_ms: (super::setpoint_ttl_s(config.control_period_s()) * 1000.0).ceil() as u16,
            exchange: false,
            refused_seen: None,
            stated_latency_s: LATENCY_S,
            instrument_limits: instrument_limits(config),
            references: [crate::protocol::reference::UNREFERENCED; 2],
            air_sensor: false,
        }
    }

    /// The console's time: the wall clock's, or the virtual time last told.
    fn now(&self) -> f64 {
        match &self.port {
            Port::Threads(_) => self.clock.now_s(),
            Port::InProcess(w) => w.now_s,
        }
    }

    /// Lets `dt` pass while waiting for the firmware.
    fn wait(&mut self, dt: Duration) {
        match &mut self.port {
            Port::Threads(_) => std::thread::sleep(dt),
            Port::InProcess(w) => {
                let t = w.now_s + dt.as_secs_f64();
                w.advance(&self.shared, t);
            }
        }
    }

    /// Hands a frame to the wire; an error if it takes none.
    fn send(&mut self, frame: Frame) -> Result<(), LinkError> {
        match &mut self.port {
            Port::Threads(tx) => tx.try_send(frame).map_err(|e| {
                LinkError::Lost(match e {
                    TrySendError::Full(_) => {
                        format!("the serial port took none of the last {OUTBOX} frames")
                    }
                    TrySendError::Disconnected(_) => "the serial thread ended".into(),
                })
            }),
            Port::InProcess(w) => {
                w.send(frame);
                Ok(())
            }
        }
    }

    /// Hello, the firmware's answer checked, telemetry flowing.
    fn handshake(mut self, config: &Config) -> Result<SerialLink, String> {
        let path = self.path.clone();
        // A reply is to this connection's hello only if it echoes this.
        let nonce =
            getrandom::u32().map_err(|e| format!("no random number for the handshake: {e}"))?;
        self.nonce = nonce;
        let hello = Message::Hello {
            protocol_version: PROTOCOL_VERSION,
            fingerprint: fingerprint(),
            host_nonce: nonce,
        };
        let start = self.now();
        let mut sent = f64::NEG_INFINITY;
        let reply = loop {
            {
                let mut s = lock(&self.shared);
                match &s.hello_reply {
                    Some(Message::HelloReply { host_nonce, .. }) if *host_nonce == nonce => {
                        break s.hello_reply.clone().unwrap_or_else(|| unreachable!());
                    }
                    // An answer to someone else's hello (an earlier session).
                    Some(_) => s.hello_reply = None,
                    None => {}
                }
            }
            if let Some(e) = lock(&self.shared).lost.clone() {
                return Err(format!("{path}: {e}"));
            }
            if self.now() - start > 2.0 {
                return Err(format!(
                    "no answer from a roboevi firmware on {path} within 2 s"
                ));
            }
            if self.now() - sent >= 0.1 {
                let _ = self.send(hello.encode());
                sent = self.now();
            }
            self.wait(Duration::from_millis(5));
        };
        let Message::HelloReply {
            protocol_version,
            fingerprint: fp,
            firmware_version: v,
            boot_id,
            cycle_ms,
            parameters: p,
            air_sensor,
            ..
        } = reply
        else {
            unreachable!("only a hello reply is kept as one");
        };
        if protocol_version != PROTOCOL_VERSION {
            return Err(format!(
                "refusing to arm: protocol version differs: firmware {protocol_version}, console {PROTOCOL_VERSION}"
            ));
        }
        if fp != fingerprint() {
            return Err(format!(
                "refusing to arm: message definitions differ: firmware fingerprint 0x{fp:08X}, console 0x{:08X}",
                fingerprint()
            ));
        }
        if cycle_ms == 0 || cycle_ms > MAX_FIRMWARE_CYCLE_MS {
            return Err(format!(
                "refusing to arm: the firmware's cycle is {cycle_ms} ms; roboevi needs 1 to {MAX_FIRMWARE_CYCLE_MS} ms (telemetry every cycle, so that a setpoint acts within {:.0} ms of being sent)",
                link_latency_s(MAX_FIRMWARE_CYCLE_MS) * 1000.0
            ));
        }
        let differ = parameters_differ(&p, config);
        if !differ.is_empty() {
            return Err(format!(
                "refusing to arm: the robot differs from the configuration: {}",
                differ.join("; ")
            ));
        }
        // A robot that cannot see its air supply says so, once, here: its
        // grippers may lose their hold with no warning from it.
        self.firmware = format!(
            "firmware {}.{}.{}, boot {boot_id:08x}, cycle {cycle_ms} ms{}",
            v[0],
            v[1],
            v[2],
            if air_sensor {
                ", air supply monitored"
            } else {
                ", air supply not monitored"
            }
        );
        self.boot_id = boot_id;
        self.air_sensor = air_sensor;
        self.stated_latency_s = link_latency_s(cycle_ms);
        self.planned_latency_s = self.stated_latency_s;
        {
            // Frames the firmware sent before anyone listened are not lost
            // from this session.
            let mut s = lock(&self.shared);
            s.lost_frames = 0;
            s.bad_frames = 0;
        }
        // Return once telemetry flows, so that the first control step has
        // positions to go by. Arming waits for the first setpoint: the
        // firmware's watchdog starts counting with it.
        let start = self.now();
        loop {
            {
                let s = lock(&self.shared);
                if let Some((Message::Telemetry { applied_seq, .. }, _)) = &s.telemetry {
                    // Go on from the firmware's count (a previous session's
                    // setpoints): the arm's seq is then above every seq the
                    // firmware applied before it, so a frame that shows one
                    // at least that high was sent after the arm.
                    let applied = *applied_seq;
                    drop(s);
                    self.seq = applied;
                    self.last_applied = applied;
                    break;
                }
                if let Some(e) = &s.lost {
                    return Err(format!("{path}: {e}"));
                }
            }
            if self.now() - start > 1.0 {
                return Err(format!(
                    "the firmware on {path} answered the handshake but sent no telemetry within 1 s"
                ));
            }
            self.wait(Duration::from_millis(2));
        }
        Ok(self)
    }
}

impl Link for SerialLink {
    fn name(&self) -> String {
        // A robot that cannot see its air supply says so wherever its link
        // is named (the status bar, the recording).
        if self.air_sensor {
            self.path.clone()
        } else {
            format!("{} (air supply not monitored)", self.path)
        }
    }

    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError> {
        if let Port::InProcess(w) = &mut self.port {
            w.advance(&self.shared, now_s);
        }
        let shared = self.shared.clone();
        let mut s = lock(&shared);
        if let Some(why) = &s.lost {
            return Err(LinkError::Lost(why.clone()));
        }
        if let Some(Message::HelloReply { boot_id, .. }) = &s.hello_reply
            && *boot_id != self.boot_id
        {
            return Err(LinkError::Halted {
                why: format!(
                    "firmware restarted: boot id {:08x}, was {:08x}",
                    boot_id, self.boot_id
                ),
                telemetry: None,
            });
        }
        if s.restarted {
            // Ask who it is now; the reply names the new boot id.
            s.hello_reply = None;
            let _ = self.send(
                Message::Hello {
                    protocol_version: PROTOCOL_VERSION,
                    fingerprint: fingerprint(),
                    host_nonce: self.nonce,
                }
                .encode(),
            );
            return Err(LinkError::Halted {
                why: "firmware restarted (its clock went back)".into(),
                telemetry: None,
            });
        }
        // Until a frame shows a setpoint sent after the arm applied, the
        // state it reports may be from before the arm (frames on their way,
        // the firmware's last cycle before it read the arm): a watchdog or
        // disarmed state there is not believed, for at most the telemetry
        // timeout. From the first frame that shows the arm taken, and after
        // that deadline (an arm lost on the line), the state is believed.
        let arm_seq = self.arm_seq;
        let arm_taken = |applied: u32| applied >= arm_seq;
        let Some((
            Message::Telemetry {
                carts,
                state: fw_state,
                applied_seq,
                refused,
                refusal: why_refused,
                ..
            },
            at,
        )) = &s.telemetry
        else {
            return Err(LinkError::Stale {
                age_s: now_s - self.armed_at_s,
            });
        };
        let age_s = now_s - at;
        if age_s > TELEMETRY_TIMEOUT_S {
            return Err(LinkError::Stale { age_s });
        }
        if *applied_seq != self.last_applied {
            self.last_applied = *applied_seq;
            while self.sent.front().is_some_and(|&(q, _)| q < *applied_seq) {
                self.sent.pop_front();
            }
            if let Some(&(q, sent_s)) = self.sent.front()
                && q == *applied_seq
            {
                if self.rtts.len() >= WINDOW_ROOM {
                    self.rtts.pop_front();
                }
                self.rtts.push_back((*at, (at - sent_s).max(0.0)));
            }
        }
        while self.rtts.front().is_some_and(|&(t, _)| t < now_s - 1.0) {
            self.rtts.pop_front();
        }
        self.planned_latency_s = self.stated_latency_s.max(self.high_round_trip_s());
        // Frames that arrive steadily but late are as old as their round
        // trip says, however fresh their arrival.
        if let Some(&(_, rtt)) = self.rtts.back()
            && rtt > TELEMETRY_TIMEOUT_S
        {
            return Err(LinkError::Late { round_trip_s: rtt });
        }
        if let Some(why) = implausible(carts, *fw_state) {
            return Err(LinkError::Bad(why));
        }
        // Time in the grip state: since the first frame that reported it.
        for (i, w) in carts.iter().enumerate() {
            let g = grip(w.grip);
            if self.grips[i].0 != g {
                self.grips[i] = (g, *at);
            }
        }
        let grips = self.grips;
        let cart = |i: usize, c: &crate::protocol::WireCartTelemetry| cart_telemetry(c, grips[i].1);
        let telemetry = Telemetry {
            time_s: now_s,
            carts: PerCart([cart(0, &carts[0]), cart(1, &carts[1])]),
        };
        self.monitor.check(&telemetry);
        // A halted firmware still reports truthfully where it stopped.
        let halted = |why: &str| {
            Err(LinkError::Halted {
                why: why.into(),
                telemetry: Some(Box::new(telemetry)),
            })
        };
        // Before the first arm the state is a previous session's.
        let settling = !self.armed_once
            || (!arm_taken(*applied_seq) && now_s - self.armed_at_s < TELEMETRY_TIMEOUT_S);
        // A Tic reports a safe-start violation until it is told to exit safe
        // start, which the firmware does on arm: not an error while the
        // firmware is not (yet) armed.
        let believed_armed = *fw_state == state::ARMED && !settling;
        let errors: Vec<String> = CartId::ALL
            .iter()
            .zip(carts)
            .map(|(c, w)| {
                let bits = if believed_armed {
                    w.driver_errors
                } else {
                    w.driver_errors & !tic_error::SAFE_START_VIOLATION
                };
                (c, bits)
            })
            .filter(|&(_, bits)| bits != 0)
            .map(|(c, bits)| format!("cart {c} {}", driver_errors(bits)))
            .collect();
        // A setpoint of ours refused: the firmware's own rules caught what
        // the drive should never have sent. It braked; this is a fault. (A
        // count that went down is a restarted firmware's, told as such.)
        let refused_now = self.refused_seen.is_some_and(|n| *refused > n);
        self.refused_seen = Some(*refused);
        if refused_now {
            return halted(&format!(
                "firmware refused a setpoint: {}",
                crate::protocol::refusal::name(*why_refused).unwrap_or("an unknown reason")
            ));
        }
        // A cart that stops being referenced outside a referencing lost its
        // count (a driver reset); one whose referencing failed hit its
        // travel or time limit. Either is a fault, once, as it happens.
        let was = std::mem::replace(
            &mut self.references,
            [carts[0].reference, carts[1].reference],
        );
        for (c, (&before, w)) in CartId::ALL.iter().zip(was.iter().zip(carts)) {
            use crate::protocol::reference::{FAILED, REFERENCED, UNREFERENCED};
            if before == REFERENCED && w.reference == UNREFERENCED && !settling {
                return halted(&format!(
                    "cart {c} lost its reference: a driver's position is uncertain (a driver reset?); reference the carts again"
                ));
            }
            if before != FAILED && w.reference == FAILED {
                return halted(&format!(
                    "cart {c}'s referencing failed: a limit switch was not found within the axis's travel or time limit (a switch broken or unplugged?)"
                ));
            }
        }
        match *fw_state {
            state::WATCHDOG if !settling => halted("firmware watchdog: axes stopped, grips kept"),
            state::AIR_LOST if !settling => {
                halted("air supply lost: no gripper can hold the instrument")
            }
            // Disarmed by our own enable = 0 is no fault.
            state::DISARMED if self.armed_once && self.enabled && !settling => {
                halted("firmware disarmed itself (restarted?)")
            }
            _ if !errors.is_empty() => halted(&format!("driver error: {}", errors.join("; "))),
            _ => Ok(telemetry),
        }
    }

    fn write(&mut self, setpoint: &Setpoint, now_s: f64) -> Result<(), LinkError> {
        if let Port::InProcess(w) = &mut self.port {
            w.now_s = w.now_s.max(now_s);
        }
        if !self.armed_once {
            self.arm();
        }
        self.seq = self.seq.wrapping_add(1);
        self.sent.push_back((self.seq, self.now()));
        if self.sent.len() > 256 {
            self.sent.pop_front();
        }
        let frame = Message::Setpoint {
            seq: self.seq,
            ttl_ms: self.ttl_ms,
            enable: self.enabled,
            exchange: self.exchange,
            carts: wire_carts(setpoint),
        }
        .encode();
        self.send(frame)
    }

    fn setpoint_ttl_s(&self) -> f64 {
        f64::from(self.ttl_ms) / 1000.0
    }

    fn reference(&mut self, cart: CartId) {
        let _ = self.send(
            Message::Reference {
                cart: cart.index() as u8,
            }
            .encode(),
        );
    }

    fn latency_s(&self) -> f64 {
        self.planned_latency_s
    }

    fn set_enabled(&mut self, enabled: bool) {
        let resumed = enabled && !self.enabled;
        self.enabled = enabled;
        // The stop disarmed the firmware; the operator ended it.
        if resumed && self.armed_once {
            self.arm();
        }
    }

    fn set_exchange(&mut self, instrument_free: bool) {
        self.exchange = instrument_free;
        self.monitor.set_exchange(instrument_free);
    }

    fn take_faults(&mut self) -> Vec<String> {
        self.monitor.take()
    }

    /// In process, the firmware's simulated robot: its instrument as of the
    /// firmware's last cycle, its record of faults and grippers.
    fn simulator(&self) -> Option<&crate::sim::SimRobot> {
        self.in_process_firmware().map(FirmwareSim::sim)
    }

    fn instrument_truth(&self) -> Option<PerAxis<f64>> {
        self.simulator().map(|sim| {
            let i = sim.instrument();
            PerAxis::new(i.trans.position, i.rot.position)
        })
    }

    fn health(&self, now_s: f64) -> Option<LinkHealth> {
        let s = lock(&self.shared);
        let (bad_out, age_s) = match &s.telemetry {
            Some((Message::Telemetry { bad_frames, .. }, at)) => (*bad_frames as u64, now_s - at),
            _ => (0, now_s - self.armed_at_s),
        };
        Some(LinkHealth {
            rtt_ms: self.rtts.back().map(|&(_, r)| r * 1000.0),
            rtt_max_ms: self.rtts.iter().map(|&(_, r)| r * 1000.0).reduce(f64::max),
            telemetry_hz: s.arrivals.iter().filter(|&&t| t >= now_s - 1.0).count() as f64,
            lost_frames: s.lost_frames,
            bad_frames_in: s.bad_frames,
            bad_frames_out: bad_out,
            out_of_order: s.out_of_order,
            age_ms: age_s.max(0.0) * 1000.0,
            slow_link_planned_ms: (self.planned_latency_s > self.stated_latency_s + 1e-3)
                .then_some(self.planned_latency_s * 1000.0),
        })
    }

    fn arm(&mut self) {
        // One arm per seq: a resume that re-arms and the operator's re-arm
        // in the same period are one arm, not two with the same seq.
        if self.armed_once && self.arm_seq == self.seq.wrapping_add(1) {
            return;
        }
        self.armed_once = true;
        {
            // Re-arming accepts a restarted firmware, once it said who it is.
            let mut s = lock(&self.shared);
            s.restarted = false;
            if let Some(Message::HelloReply { boot_id, .. }) = &s.hello_reply {
                self.boot_id = *boot_id;
            }
        }
        self.arm_seq = self.seq.wrapping_add(1);
        let _ = self.send(arm_message(self.arm_seq, self.instrument_limits).encode());
        self.armed_at_s = self.now();
    }
}

mod parameters;
mod round_trips;
pub(crate) use parameters::parameters_differ;

#[cfg(test)]
mod tests;

#[cfg(all(test, unix))]
mod after_an_arm;
