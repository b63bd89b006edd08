//! The wire protocol between the console and the robot's firmware, as
//! specified in `assets/PROTOCOL.md`: frames of COBS-encoded bytes ending in
//! a zero, each carrying one message and its CRC-32; fixed little-endian
//! layouts; a handshake that compares protocol versions and a fingerprint
//! of these very layouts.

#![cfg_attr(not(test), no_std)]

#[cfg(feature = "alloc")]
extern crate alloc;

#[cfg(feature = "alloc")]
use alloc::{vec, vec::Vec};
use core::fmt;

/// Version of the protocol; both ends must agree.
pub const PROTOCOL_VERSION: u16 = 4;

/// Every message's layout, in the order of its fields. The fingerprint is
/// the CRC-32 of this text: a build whose layouts differ in any way has
/// another fingerprint, and the handshake refuses it.
pub const LAYOUTS: &str = "\
hello 0x01: protocol_version u16, fingerprint u32, host_nonce u32
hello_reply 0x81: protocol_version u16, fingerprint u32, host_nonce u32, firmware_version u8 u8 u8 u8, \
boot_id u32, cycle_ms u16, stroke_mm f32, stroke_deg f32, return_speed_mm_s f32, return_speed_deg_s f32, acceleration_mm_s2 f32, \
acceleration_deg_s2 f32, microsteps_per_mm f32, microsteps_per_deg f32, \
cart a: clamp_time_ms u16 release_time_ms u16; cart b: the same; air_sensor u8
setpoint 0x02: seq u32, ttl_ms u16, flags u8 (bit 0 enable, bit 1 exchange), \
cart a: trans mode u8 value f32, rot mode u8 value f32, grip u8; cart b: the same
arm 0x03: seq u32, instrument_mm_s f32, instrument_deg_s f32
reference 0x04: cart u8
telemetry 0x82: applied_seq u32, firmware_time_ms u32, \
cart a: trans position f32 velocity f32, rot position f32 velocity f32, grip u8, driver_errors u16, reference u8; \
cart b: the same; state u8, watchdog_trips u16, bad_frames u16, refused u16, refusal u8, unsent_frames u16, air u8
";

/// The firmware's watchdog: without a valid setpoint for this long (or the
/// setpoint's own time-to-live when shorter) it brakes every axis.
pub const WATCHDOG_S: f64 = 0.05;

/// The longest firmware cycle a host accepts. Telemetry up to one cycle old
/// and a setpoint waiting up to one cycle make two (`link_latency_s`); at
/// 10 ms that is 20 ms, well inside the 100 ms after which a host takes
/// telemetry for lost and the 50 ms watchdog.
pub const MAX_FIRMWARE_CYCLE_MS: u16 = 10;

/// Delay from a setpoint sent to it acting on the robot with a firmware
/// cycle of 5 ms or less: telemetry is up to one firmware cycle old and a
/// setpoint waits up to one cycle to be applied. (The USB transfer itself
/// takes well under a millisecond and is in the slack of this figure.)
pub const LATENCY_S: f64 = 0.010;

/// The delay a host plans for with a firmware cycle of `cycle_ms`: two
/// cycles, never less than `LATENCY_S` (a shorter cycle does not make the
/// host's own period or the transfer any shorter).
pub fn link_latency_s(cycle_ms: u16) -> f64 {
    LATENCY_S.max(2.0 * f64::from(cycle_ms) / 1000.0)
}

/// How long a setpoint stays valid on the robot: two control periods (so one
/// late period costs nothing), never longer than the watchdog. Past it the
/// robot brakes every axis by itself, grips kept, until a newer setpoint
/// comes; the drive keeps every axis able to stop clear of its hard ends
/// within this time, so a console that stalls never drives a cart into one.
pub fn setpoint_ttl_s(control_period_s: f64) -> f64 {
    (2.0 * control_period_s).min(WATCHDOG_S)
}

/// Longest payload (message and CRC) a decoder accepts.
pub const MAX_PAYLOAD: usize = 128;

/// CRC-32/ISO-HDLC (the CRC of zlib and Ethernet): reflected polynomial
/// 0xEDB88320, initial value and final XOR 0xFFFFFFFF. Check value of
/// "123456789" is 0xCBF43926.
const CRC_32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

pub fn crc32(bytes: &[u8]) -> u32 {
    CRC_32.checksum(bytes)
}

/// The fingerprint of this build's message layouts.
pub fn fingerprint() -> u32 {
    crc32(LAYOUTS.as_bytes())
}

/// COBS: replaces every zero so that the only zero is the frame delimiter.
#[cfg(feature = "alloc")]
pub fn cobs_encode(data: &[u8], out: &mut Vec<u8>) {
    let at = out.len();
    out.resize(at + cobs::max_encoding_length(data.len()), 0);
    let n = cobs::encode(data, &mut out[at..]);
    out.truncate(at + n);
}

/// Decodes one COBS block (without its delimiter); None if malformed.
#[cfg(feature = "alloc")]
pub fn cobs_decode(data: &[u8]) -> Option<Vec<u8>> {
    let mut out = vec![0; data.len()];
    let n = cobs_decode_into(data, &mut out)?;
    out.truncate(n);
    Some(out)
}

/// `cobs_decode` into `out` (at least as long as `data`): the decoded
/// length, or None if the block is malformed.
pub fn cobs_decode_into(data: &[u8], out: &mut [u8]) -> Option<usize> {
    if data.contains(&0) || out.len() < data.len() {
        return None;
    }
    let report = cobs::decode(data, out).ok()?;
    // The whole block, not a frame that ends early within it.
    if report.parsed_size() != data.len() {
        return None;
    }
    Some(report.frame_size())
}

/// One axis command on the wire: mode 0 velocity, 1 position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WireAxis {
    pub position_mode: bool,
    /// mm, mm/s, deg or deg/s.
    pub value: f32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WireCart {
    pub trans: WireAxis,
    pub rot: WireAxis,
    pub clamp: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WireCartTelemetry {
    pub trans_mm: f32,
    pub trans_mm_s: f32,
    pub rot_deg: f32,
    pub rot_deg_s: f32,
    /// 0 released, 1 clamping, 2 clamped, 3 releasing.
    pub grip: u8,
    pub driver_errors: u16,
    /// 0 not referenced, 1 referencing, 2 referenced, 3 referencing
    /// failed (see `reference`).
    pub reference: u8,
}

/// A cart's referencing as telemetry reports it.
pub mod reference {
    /// Positions are counted from wherever the cart stood at power-up.
    pub const UNREFERENCED: u8 = 0;
    /// The firmware is finding the cart's limit switches.
    pub const REFERENCING: u8 = 1;
    /// Positions are from home, as the wire defines them.
    pub const REFERENCED: u8 = 2;
    /// The last referencing stopped at its travel or time limit (a limit
    /// switch that never opened): not referenced, until the next
    /// `reference` starts again.
    pub const FAILED: u8 = 3;
}

/// The robot's parameters, as the firmware reports them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobotParameters {
    pub stroke_mm: f32,
    pub stroke_deg: f32,
    pub return_speed_mm_s: f32,
    pub return_speed_deg_s: f32,
    pub acceleration_mm_s2: f32,
    pub acceleration_deg_s2: f32,
    pub microsteps_per_mm: f32,
    pub microsteps_per_deg: f32,
    /// Each cart's gripper, cart A first.
    pub grippers: [GripperTimes; 2],
}

/// A cart's gripper as the firmware reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperTimes {
    pub clamp_time_ms: u16,
    pub release_time_ms: u16,
}

/// The bits of a Pololu Tic's "error status" variable that telemetry's
/// `driver_errors` carries (Tic user's guide, section 5.4 "Error handling",
/// and the variable reference, offset 0x02; `assets/PROTOCOL.md`).
pub mod tic_error {
    /// Their names, bit 0 first; bits 9 to 15 are the Tic's reserved ones.
    pub const NAMES: [&str; 9] = [
        "intentionally de-energized",
        "motor driver error",
        "low VIN",
        "kill switch active",
        "required input invalid",
        "serial error",
        "command timeout",
        "safe start violation",
        "ERR line high",
    ];
    pub const LOW_VIN: u16 = 1 << 2;
    /// Also set by the firmware for a Tic that does not answer on its bus.
    pub const SERIAL_ERROR: u16 = 1 << 5;
    pub const COMMAND_TIMEOUT: u16 = 1 << 6;
    pub const SAFE_START_VIOLATION: u16 = 1 << 7;
}

/// Why the firmware refused a setpoint (telemetry's `refusal`): the
/// firmware's own check of the rules the host's drive keeps. A refused
/// setpoint is not applied; every axis brakes to rest, grips as they were.
pub mod refusal {
    /// Nothing refused since boot.
    pub const NONE: u8 = 0;
    /// It would open the last fully clamped gripper outside an exchange.
    pub const LAST_GRIP: u8 = 1;
    /// It would clamp or release a cart whose velocity differs from the
    /// other engaged cart's.
    pub const GRIP_AT_SPEED: u8 = 2;
    /// It would move two engaged (clamped, clamping or releasing) carts
    /// differently.
    pub const CARTS_APART: u8 = 3;
    /// It would move an engaged cart faster than the instrument's limits
    /// told at the arm, or in position mode.
    pub const INSTRUMENT_LIMIT: u8 = 4;
    /// Its exchange bit would open the last clamped gripper while a cart
    /// moves or is told to.
    pub const EXCHANGE_AT_SPEED: u8 = 5;
    /// No gripper would be clamped and its exchange bit is clear.
    pub const NO_GRIP: u8 = 6;
    /// It would clamp or release while a driver did not answer.
    pub const DRIVER_UNKNOWN: u8 = 7;

    /// The refusal's name, as the host shows it.
    pub fn name(code: u8) -> Option<&'static str> {
        Some(match code {
            NONE => "none",
            LAST_GRIP => "it would open the last clamped gripper outside an exchange",
            GRIP_AT_SPEED => "it would clamp or release a cart moving unlike the instrument",
            CARTS_APART => "it would move two engaged carts differently",
            INSTRUMENT_LIMIT => {
                "it would move an engaged cart faster than the instrument's limits, or in position mode"
            }
            EXCHANGE_AT_SPEED => "it would open the last clamped gripper while a cart moves",
            NO_GRIP => "no gripper would hold the instrument outside an exchange",
            DRIVER_UNKNOWN => "it would clamp or release while a driver does not answer",
            _ => return None,
        })
    }
}

/// Firmware state in telemetry.
pub mod state {
    /// Powered, not armed: axes hold, no setpoint is applied.
    pub const DISARMED: u8 = 0;
    /// Applying setpoints.
    pub const ARMED: u8 = 1;
    /// No valid setpoint within its time-to-live: axes decelerated to hold,
    /// grippers kept; latched until an Arm.
    pub const WATCHDOG: u8 = 2;
    /// The air supply was lost: no membrane can hold the instrument. Axes
    /// decelerated to rest, valves kept; latched until an Arm with the air
    /// back.
    pub const AIR_LOST: u8 = 3;
}

/// The compressed-air supply of the grippers, as telemetry's `air` reports
/// it.
pub mod air {
    /// The robot has no pressure sensor (hello_reply's `air_sensor` 0).
    pub const NOT_MONITORED: u8 = 0;
    /// The supply is up.
    pub const OK: u8 = 1;
    /// The supply is down: no gripper holds, whatever its valve.
    pub const LOST: u8 = 2;
}

#[derive(Clone, Debug, PartialEq)]
pub enum Message {
    Hello {
        protocol_version: u16,
        fingerprint: u32,
        host_nonce: u32,
    },
    HelloReply {
        protocol_version: u16,
        fingerprint: u32,
        /// The nonce of the hello answered.
        host_nonce: u32,
        firmware_version: [u8; 4],
        boot_id: u32,
        /// The firmware's cycle: one telemetry frame every this many ms.
        cycle_ms: u16,
        parameters: RobotParameters,
        /// The robot watches its grippers' air supply (telemetry's `air`).
        air_sensor: bool,
    },
    Setpoint {
        seq: u32,
        ttl_ms: u16,
        enable: bool,
        /// The operator has confirmed an exchange: both grippers may open.
        exchange: bool,
        carts: [WireCart; 2],
    },
    /// Arms the firmware; carries the instrument's speed limits, the
    /// fastest an engaged cart may move (mm/s, deg/s).
    Arm {
        seq: u32,
        instrument_mm_s: f32,
        instrument_deg_s: f32,
    },
    /// Asks the firmware to reference a cart (0 A, 1 B).
    Reference { cart: u8 },
    Telemetry {
        applied_seq: u32,
        firmware_time_ms: u32,
        carts: [WireCartTelemetry; 2],
        state: u8,
        watchdog_trips: u16,
        bad_frames: u16,
        /// Setpoints the firmware refused since boot (`refusal`).
        refused: u16,
        /// Why it refused the last one (`refusal::*`; 0 before any).
        refusal: u8,
        /// Frames the firmware dropped since boot because its port could
        /// not take them at once (it never waits on a write).
        unsent_frames: u16,
        /// The grippers' air supply (`air::*`).
        air: u8,
    },
}

/// Why bytes did not make a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    Cobs,
    TooShort,
    TooLong,
    Crc,
    UnknownType(u8),
    Length {
        kind: u8,
        len: usize,
    },
    /// A field the protocol gives a few codes holds another (a setpoint's
    /// mode or grip above 1, a flag bit above 1): at this body offset.
    Undefined {
        kind: u8,
        offset: usize,
    },
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::Cobs => f.write_str("malformed COBS"),
            FrameError::TooShort => f.write_str("frame too short"),
            FrameError::TooLong => f.write_str("frame too long"),
            FrameError::Crc => f.write_str("CRC mismatch"),
            FrameError::UnknownType(t) => write!(f, "unknown message type 0x{t:02x}"),
            FrameError::Length { kind, len } => write!(f, "message 0x{kind:02x} with {len} bytes"),
            FrameError::Undefined { kind, offset } => {
                write!(
                    f,
                    "message 0x{kind:02x} with an undefined code at byte {offset}"
                )
            }
        }
    }
}

/// A payload being written, on the stack (every payload fits
/// `MAX_PAYLOAD`): encoding a message never touches the heap.
struct Writer {
    buf: [u8; MAX_PAYLOAD],
    len: usize,
}

impl Writer {
    fn new() -> Self {
        Writer {
            buf: [0; MAX_PAYLOAD],
            len: 0,
        }
    }
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.len..self.len + b.len()].copy_from_slice(b);
        self.len += b.len();
    }
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.bytes(&v.to_le_bytes());
    }
    fn as_slice(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

/// Longest frame on the wire: the COBS encoding of the longest payload
/// between two delimiters.
pub const MAX_FRAME: usize = cobs::max_encoding_length(MAX_PAYLOAD) + 2;

/// One encoded frame, delimiters included, held without the heap.
#[derive(Clone, Copy)]
pub struct Frame {
    bytes: [u8; MAX_FRAME],
    len: usize,
}

impl core::ops::Deref for Frame {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame({:02x?})", &**self)
    }
}

struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.0[..N]);
        self.0 = &self.0[N..];
        a
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

/// Body length of each message type (without the type byte).
fn body_len(kind: u8) -> Option<usize> {
    Some(match kind {
        0x01 => 10,
        0x81 => 2 + 4 + 4 + 4 + 4 + 2 + 6 * 4 + 2 * 4 + 2 * (2 + 2) + 1,
        0x02 => 4 + 2 + 1 + 2 * 11,
        0x03 => 4 + 4 + 4,
        0x04 => 1,
        0x82 => 4 + 4 + 2 * 20 + 1 + 2 + 2 + 2 + 1 + 2 + 1,
        _ => return None,
    })
}

impl Message {
    pub fn kind(&self) -> u8 {
        match self {
            Message::Hello { .. } => 0x01,
            Message::HelloReply { .. } => 0x81,
            Message::Setpoint { .. } => 0x02,
            Message::Arm { .. } => 0x03,
            Message::Reference { .. } => 0x04,
            Message::Telemetry { .. } => 0x82,
        }
    }

    /// Type byte and body.
    #[cfg(feature = "alloc")]
    pub fn payload(&self) -> Vec<u8> {
        let mut w = Writer::new();
        self.write_payload(&mut w);
        w.as_slice().to_vec()
    }

    fn write_payload(&self, w: &mut Writer) {
        w.u8(self.kind());
        match self {
            Message::Hello {
                protocol_version,
                fingerprint,
                host_nonce,
            } => {
                w.u16(*protocol_version);
                w.u32(*fingerprint);
                w.u32(*host_nonce);
            }
            Message::HelloReply {
                protocol_version,
                fingerprint,
                host_nonce,
                firmware_version,
                boot_id,
                cycle_ms,
                parameters: p,
                air_sensor,
            } => {
                w.u16(*protocol_version);
                w.u32(*fingerprint);
                w.u32(*host_nonce);
                for b in firmware_version {
                    w.u8(*b);
                }
                w.u32(*boot_id);
                w.u16(*cycle_ms);
                for v in [
                    p.stroke_mm,
                    p.stroke_deg,
                    p.return_speed_mm_s,
                    p.return_speed_deg_s,
                    p.acceleration_mm_s2,
                    p.acceleration_deg_s2,
                ] {
                    w.f32(v);
                }
                w.f32(p.microsteps_per_mm);
                w.f32(p.microsteps_per_deg);
                for g in &p.grippers {
                    w.u16(g.clamp_time_ms);
                    w.u16(g.release_time_ms);
                }
                w.u8(u8::from(*air_sensor));
            }
            Message::Setpoint {
                seq,
                ttl_ms,
                enable,
                exchange,
                carts,
            } => {
                w.u32(*seq);
                w.u16(*ttl_ms);
                w.u8(u8::from(*enable) | (u8::from(*exchange) << 1));
                for c in carts {
                    for a in [c.trans, c.rot] {
                        w.u8(u8::from(a.position_mode));
                        w.f32(a.value);
                    }
                    w.u8(u8::from(c.clamp));
                }
            }
            Message::Arm {
                seq,
                instrument_mm_s,
                instrument_deg_s,
            } => {
                w.u32(*seq);
                w.f32(*instrument_mm_s);
                w.f32(*instrument_deg_s);
            }
            Message::Reference { cart } => w.u8(*cart),
            Message::Telemetry {
                applied_seq,
                firmware_time_ms,
                carts,
                state,
                watchdog_trips,
                bad_frames,
                refused,
                refusal,
                unsent_frames,
                air,
            } => {
                w.u32(*applied_seq);
                w.u32(*firmware_time_ms);
                for c in carts {
                    for v in [c.trans_mm, c.trans_mm_s, c.rot_deg, c.rot_deg_s] {
                        w.f32(v);
                    }
                    w.u8(c.grip);
                    w.u16(c.driver_errors);
                    w.u8(c.reference);
                }
                w.u8(*state);
                w.u16(*watchdog_trips);
                w.u16(*bad_frames);
                w.u16(*refused);
                w.u8(*refusal);
                w.u16(*unsent_frames);
                w.u8(*air);
            }
        }
    }

    /// The whole frame: 0x00, COBS(payload, CRC-32 little-endian), 0x00.
    /// The leading zero ends any garbage before it, so the frame is read
    /// whatever came first.
    #[cfg(feature = "alloc")]
    pub fn frame(&self) -> Vec<u8> {
        self.encode().to_vec()
    }

    /// The frame, as `frame` gives it, without allocating.
    pub fn encode(&self) -> Frame {
        let mut w = Writer::new();
        self.write_payload(&mut w);
        let crc = crc32(w.as_slice());
        w.u32(crc);
        // Zeros around the encoding: the delimiters.
        let mut f = Frame {
            bytes: [0; MAX_FRAME],
            len: 0,
        };
        let n = cobs::encode(w.as_slice(), &mut f.bytes[1..MAX_FRAME - 1]);
        f.len = n + 2;
        f
    }

    /// Parses a payload with its CRC (a decoded COBS block).
    pub fn parse(block: &[u8]) -> Result<Message, FrameError> {
        if block.len() < 5 {
            return Err(FrameError::TooShort);
        }
        if block.len() > MAX_PAYLOAD {
            return Err(FrameError::TooLong);
        }
        let (payload, crc) = block.split_at(block.len() - 4);
        if crc32(payload) != u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]) {
            return Err(FrameError::Crc);
        }
        let kind = payload[0];
        let body = &payload[1..];
        let expected = body_len(kind).ok_or(FrameError::UnknownType(kind))?;
        if body.len() != expected {
            return Err(FrameError::Length {
                kind,
                len: body.len(),
            });
        }
        // A setpoint whose codes are not the protocol's is not guessed at:
        // it is a bad frame (flags bits 2 to 7, modes and grips above 1).
        if kind == 0x02 {
            if body[6] & !0b11 != 0 {
                return Err(FrameError::Undefined { kind, offset: 6 });
            }
            if let Some(&offset) = [7, 12, 17, 18, 23, 28].iter().find(|&&o| body[o] > 1) {
                return Err(FrameError::Undefined { kind, offset });
            }
        }
        let mut r = Reader(body);
        Ok(match kind {
            0x01 => Message::Hello {
                protocol_version: r.u16(),
                fingerprint: r.u32(),
                host_nonce: r.u32(),
            },
            0x81 => {
                let protocol_version = r.u16();
                let fingerprint = r.u32();
                let host_nonce = r.u32();
                let firmware_version = [r.u8(), r.u8(), r.u8(), r.u8()];
                let boot_id = r.u32();
                let cycle_ms = r.u16();
                let parameters = RobotParameters {
                    stroke_mm: r.f32(),
                    stroke_deg: r.f32(),
                    return_speed_mm_s: r.f32(),
                    return_speed_deg_s: r.f32(),
                    acceleration_mm_s2: r.f32(),
                    acceleration_deg_s2: r.f32(),
                    microsteps_per_mm: r.f32(),
                    microsteps_per_deg: r.f32(),
                    grippers: [(); 2].map(|()| GripperTimes {
                        clamp_time_ms: r.u16(),
                        release_time_ms: r.u16(),
                    }),
                };
                Message::HelloReply {
                    protocol_version,
                    fingerprint,
                    host_nonce,
                    firmware_version,
                    boot_id,
                    cycle_ms,
                    parameters,
                    air_sensor: r.u8() != 0,
                }
            }
            0x02 => {
                let seq = r.u32();
                let ttl_ms = r.u16();
                let flags = r.u8();
                let enable = flags & 1 == 1;
                let exchange = flags & 2 == 2;
                let mut cart = || {
                    let mut axis = || WireAxis {
                        position_mode: r.u8() == 1,
                        value: r.f32(),
                    };
                    let trans = axis();
                    let rot = axis();
                    WireCart {
                        trans,
                        rot,
                        clamp: r.u8() == 1,
                    }
                };
                let a = cart();
                let b = cart();
                Message::Setpoint {
                    seq,
                    ttl_ms,
                    enable,
                    exchange,
                    carts: [a, b],
                }
            }
            0x03 => Message::Arm {
                seq: r.u32(),
                instrument_mm_s: r.f32(),
                instrument_deg_s: r.f32(),
            },
            0x04 => Message::Reference { cart: r.u8() },
            _ => {
                let applied_seq = r.u32();
                let firmware_time_ms = r.u32();
                let mut cart = || WireCartTelemetry {
                    trans_mm: r.f32(),
                    trans_mm_s: r.f32(),
                    rot_deg: r.f32(),
                    rot_deg_s: r.f32(),
                    grip: r.u8(),
                    driver_errors: r.u16(),
                    reference: r.u8(),
                };
                let a = cart();
                let b = cart();
                Message::Telemetry {
                    applied_seq,
                    firmware_time_ms,
                    carts: [a, b],
                    state: r.u8(),
                    watchdog_trips: r.u16(),
                    bad_frames: r.u16(),
                    refused: r.u16(),
                    refusal: r.u8(),
                    unsent_frames: r.u16(),
                    air: r.u8(),
                }
            }
        })
    }
}

/// Splits a byte stream into messages. Garbage, truncated and corrupted
/// frames are counted and skipped; the next zero starts afresh, so the
/// decoder resynchronises on the next frame without any other state.
#[derive(Debug)]
pub struct Decoder {
    /// The block being collected (bounded: a longer one is a bad frame),
    /// and room to decode it into: decoding never touches the heap.
    buf: [u8; MAX_PAYLOAD + 2],
    len: usize,
    decoded: [u8; MAX_PAYLOAD + 2],
    overflow: bool,
    pub bad_frames: u64,
    pub last_error: Option<FrameError>,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder {
            buf: [0; MAX_PAYLOAD + 2],
            len: 0,
            decoded: [0; MAX_PAYLOAD + 2],
            overflow: false,
            bad_frames: 0,
            last_error: None,
        }
    }
}

impl Decoder {
    pub fn new() -> Self {
        Decoder::default()
    }

    /// Feeds bytes; calls `on_message` for each valid message.
    pub fn feed(&mut self, bytes: &[u8], mut on_message: impl FnMut(Message)) {
        for &b in bytes {
            if b != 0 {
                if self.len < self.buf.len() {
                    self.buf[self.len] = b;
                    self.len += 1;
                } else {
                    self.overflow = true;
                }
                continue;
            }
            if self.len == 0 && !self.overflow {
                // Back-to-back delimiters: nothing in between.
                continue;
            }
            let result = if self.overflow {
                Err(FrameError::TooLong)
            } else {
                cobs_decode_into(&self.buf[..self.len], &mut self.decoded)
                    .ok_or(FrameError::Cobs)
                    .and_then(|n| Message::parse(&self.decoded[..n]))
            };
            match result {
                Ok(m) => on_message(m),
                Err(e) => {
                    self.bad_frames += 1;
                    self.last_error = Some(e);
                }
            }
            self.len = 0;
            self.overflow = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn cobs_known_vectors() {
        let cases: [(&[u8], &[u8]); 5] = [
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (raw, enc) in cases {
            let mut out = Vec::new();
            cobs_encode(raw, &mut out);
            assert_eq!(out, enc, "{raw:02x?}");
            assert_eq!(cobs_decode(enc).unwrap(), raw);
        }
        // 254 non-zero bytes: one full block.
        let raw: Vec<u8> = (1..=254).collect();
        let mut out = Vec::new();
        cobs_encode(&raw, &mut out);
        assert_eq!(out[0], 0xFF);
        assert_eq!(cobs_decode(&out).unwrap(), raw);
        // Blocks that are not COBS: a code past the end, a zero inside,
        // nothing at all.
        for bad in [&[0x05, 0x11][..], &[0x02, 0x00], &[0x03, 0x11, 0x00], &[]] {
            assert_eq!(cobs_decode(bad), None, "{bad:02x?}");
        }
    }
}
