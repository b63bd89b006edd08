//! The robot over USB serial, speaking `assets/PROTOCOL.md`. The port is
//! read and written on its own thread; the control loop sees the latest
//! telemetry (positions as the firmware measured them) and hands over
//! setpoints.

use super::protocol::{Decoder, Message, PROTOCOL_VERSION, WireAxis, WireCart, fingerprint, state};
use super::{Link, LinkError};
use crate::config::Config;
use crate::control::Clock;
use crate::robot::{
    AxisCommand, AxisTelemetry, CartId, CartTelemetry, GripCommand, GripState, PerAxis, PerCart,
    Setpoint, Telemetry,
};
use std::io::{Read, Write};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// No valid telemetry for this long is a lost link.
pub const TELEMETRY_TIMEOUT_S: f64 = 0.1;
/// Time-to-live given to every setpoint.
pub const SETPOINT_TTL_MS: u16 = 50;

#[derive(Default)]
struct Shared {
    telemetry: Option<(Message, f64)>,
    hello_reply: Option<Message>,
    lost: Option<String>,
    received: u64,
}

pub struct SerialLink {
    path: String,
    to_port: Sender<Vec<u8>>,
    shared: Arc<Mutex<Shared>>,
    clock: Clock,
    seq: u32,
    armed_once: bool,
    /// Console time of the last arm: telemetry from before it may still be
    /// on its way.
    armed_at_s: f64,
    /// What the firmware said of itself.
    pub firmware: String,
}

fn lock(m: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    match m.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

fn io_thread(
    mut port: Box<dyn serialport::SerialPort>,
    rx: Receiver<Vec<u8>>,
    shared: Arc<Mutex<Shared>>,
    clock: Clock,
) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 512];
    loop {
        loop {
            match rx.try_recv() {
                Ok(frame) => {
                    if let Err(e) = port.write_all(&frame) {
                        lock(&shared).lost = Some(format!("cannot write to the port: {e}"));
                        return;
                    }
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return,
            }
        }
        match port.read(&mut buf) {
            Ok(0) => {
                lock(&shared).lost = Some("the port closed".into());
                return;
            }
            Ok(n) => {
                let now = clock.now_s();
                let mut s = lock(&shared);
                decoder.feed(&buf[..n], |m| match m {
                    Message::Telemetry { .. } => {
                        s.telemetry = Some((m, now));
                        s.received += 1;
                    }
                    Message::HelloReply { .. } => s.hello_reply = Some(m),
                    _ => {}
                });
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(e) => {
                lock(&shared).lost = Some(format!("the port failed: {e}"));
                return;
            }
        }
    }
}

fn grip(code: u8) -> GripState {
    match code {
        1 => GripState::Clamping,
        2 => GripState::Clamped,
        3 => GripState::Releasing,
        _ => GripState::Released,
    }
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
        let (tx, rx) = mpsc::channel();
        let shared = Arc::new(Mutex::new(Shared::default()));
        let s = shared.clone();
        std::thread::Builder::new()
            .name("serial".into())
            .spawn(move || io_thread(port, rx, s, clock))
            .map_err(|e| format!("cannot start the serial thread: {e}"))?;
        let hello = Message::Hello {
            protocol_version: PROTOCOL_VERSION,
            fingerprint: fingerprint(),
            host_nonce: 0,
        };
        let start = Instant::now();
        let mut sent = Instant::now() - Duration::from_secs(1);
        let reply = loop {
            if let Some(r) = lock(&shared).hello_reply.clone() {
                break r;
            }
            if let Some(e) = lock(&shared).lost.clone() {
                return Err(format!("{path}: {e}"));
            }
            if start.elapsed() > Duration::from_secs(2) {
                return Err(format!(
                    "no answer from a roboevi firmware on {path} within 2 s"
                ));
            }
            if sent.elapsed() >= Duration::from_millis(100) {
                let _ = tx.send(hello.frame());
                sent = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        let Message::HelloReply {
            protocol_version,
            fingerprint: fp,
            firmware_version: v,
            boot_id,
            parameters: p,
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
        let mut differ = Vec::new();
        let t = &config.translation;
        let r = &config.rotation;
        for (name, firmware, ours) in [
            ("translation.stroke_mm", p.stroke_mm as f64, t.stroke_mm),
            ("rotation.stroke_deg", p.stroke_deg as f64, r.stroke_deg),
            (
                "translation.return_speed_mm_s",
                p.return_speed_mm_s as f64,
                t.return_speed_mm_s,
            ),
            (
                "rotation.return_speed_deg_s",
                p.return_speed_deg_s as f64,
                r.return_speed_deg_s,
            ),
            (
                "translation.acceleration_mm_s2",
                p.acceleration_mm_s2 as f64,
                t.acceleration_mm_s2,
            ),
            (
                "rotation.acceleration_deg_s2",
                p.acceleration_deg_s2 as f64,
                r.acceleration_deg_s2,
            ),
            (
                "clamp time ms",
                p.clamp_time_ms as f64,
                config.gripper_clamp_time_s() * 1000.0,
            ),
            (
                "release time ms",
                p.release_time_ms as f64,
                config.gripper_release_time_s() * 1000.0,
            ),
        ] {
            if (firmware - ours).abs() > 1e-3 * ours.abs().max(1.0) {
                differ.push(format!("{name}: firmware {firmware}, configuration {ours}"));
            }
        }
        if !differ.is_empty() {
            return Err(format!(
                "refusing to arm: the robot differs from the configuration: {}",
                differ.join("; ")
            ));
        }
        let mut link = SerialLink {
            path: path.to_string(),
            to_port: tx,
            shared,
            clock,
            seq: 0,
            armed_once: false,
            armed_at_s: 0.0,
            firmware: format!("firmware {}.{}.{}, boot {boot_id:08x}", v[0], v[1], v[2]),
        };
        link.arm();
        Ok(link)
    }
}

impl Link for SerialLink {
    fn name(&self) -> String {
        self.path.clone()
    }

    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError> {
        let s = lock(&self.shared);
        if let Some(why) = &s.lost {
            return Err(LinkError::Lost(why.clone()));
        }
        let settling = now_s - self.armed_at_s < 2.0 * TELEMETRY_TIMEOUT_S;
        let Some((
            Message::Telemetry {
                carts,
                state: fw_state,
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
        match *fw_state {
            state::WATCHDOG if !settling => {
                return Err(LinkError::Halted(
                    "the firmware's watchdog stopped the axes, grippers kept".into(),
                ));
            }
            state::DISARMED if self.armed_once && !settling => {
                return Err(LinkError::Halted(
                    "the firmware disarmed by itself (did it restart?)".into(),
                ));
            }
            _ => {}
        }
        let cart = |c: &super::protocol::WireCartTelemetry| CartTelemetry {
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
            grip_since_s: now_s,
        };
        Ok(Telemetry {
            time_s: now_s,
            carts: PerCart([cart(&carts[0]), cart(&carts[1])]),
        })
    }

    fn write(&mut self, setpoint: &Setpoint, _now_s: f64) -> Result<(), LinkError> {
        self.seq = self.seq.wrapping_add(1);
        let cart = |c: CartId| {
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
        };
        let frame = Message::Setpoint {
            seq: self.seq,
            ttl_ms: SETPOINT_TTL_MS,
            enable: true,
            carts: [cart(CartId::A), cart(CartId::B)],
        }
        .frame();
        self.to_port
            .send(frame)
            .map_err(|_| LinkError::Lost("the serial thread ended".into()))
    }

    fn latency_s(&self) -> f64 {
        // Telemetry is up to one firmware cycle old and a setpoint waits up
        // to one cycle to be applied.
        0.010
    }

    fn arm(&mut self) {
        self.armed_once = true;
        let _ = self.to_port.send(
            Message::Arm {
                seq: self.seq.wrapping_add(1),
            }
            .frame(),
        );
        self.armed_at_s = self.clock.now_s();
    }
}
