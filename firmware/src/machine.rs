//! The firmware side of protocol 4 (`assets/PROTOCOL.md`) as a pure state
//! machine: bytes in, bytes out, driver commands out, time passed in. A
//! board build calls [`Firmware::receive`] with what the USB port read and
//! [`Firmware::cycle`] once every `cycle_ms` with what the drivers report;
//! it sends the driver commands and the telemetry frame the cycle returns.
//!
//! The machine is the last line of defence: whatever a host sends, it
//! judges every setpoint on what each cart would actually do this cycle
//! (PROTOCOL.md, "Refusals") and keeps every axis inside its stroke by
//! itself, so that no host, buggy or hostile, can strain, drop or rush the
//! instrument.

// Carts and axes index parallel arrays (`[cart][axis]`, the wire's order):
// the indices are the clearer loop.
#![allow(clippy::needless_range_loop)]

use crate::units::{AxisUnits, TIC_MAX_SPEED};
use roboevi_protocol::{
    Decoder, Frame, GripperTimes, Message, PROTOCOL_VERSION, RobotParameters, WireAxis, WireCart,
    WireCartTelemetry, air, fingerprint, reference, refusal, state, tic_error,
};

/// The firmware's watchdog, µs: no applied setpoint for this long stops it.
pub const WATCHDOG_US: u64 = 50_000;

/// Tic error bit 5 ("serial error"): also reported for a Tic that does not
/// answer on the bus at all.
pub const TIC_SERIAL_ERROR: u16 = tic_error::SERIAL_ERROR;
/// Tic error bit 7 ("safe start violation").
pub const TIC_SAFE_START_VIOLATION: u16 = tic_error::SAFE_START_VIOLATION;
/// Tic "misc flags 1" bit 1: position uncertain (user's guide, section 7,
/// variable reference, offset 0x01).
pub const FLAG_POSITION_UNCERTAIN: u8 = 1 << 1;
/// Tic "misc flags 1" bit 4: the homing procedure is running.
pub const FLAG_HOMING_ACTIVE: u8 = 1 << 4;

/// The two engaged carts may differ by at most this much (mm/s, deg/s):
/// the host's own fault rule, so a correct host is never refused.
pub const ALIKE: [f32; 2] = [0.5, 1.5];
/// A position target this close to where an engaged cart stands moves
/// nothing (mm, deg).
pub const AT_TARGET: [f32; 2] = [0.01, 0.1];
/// A driver whose measured velocity is this small or less is at rest
/// (mm/s, deg/s): a Tic at rest reports exactly 0.
pub const AT_REST: [f32; 2] = [0.05, 0.2];
/// The roboEVI's limit switches, this far inside each axis's rear hard end
/// (mm, deg): where referencing counts from.
pub const SWITCH_INSET: [f32; 2] = [1.0, 3.0];
/// The firmware keeps each axis this far inside its hard ends (mm, deg):
/// at least a microstep (0.0025 mm, 0.028 deg on the roboEVI), and no more
/// than the least end margin a host may configure, so that a correct host
/// never meets it.
pub const END_MARGIN: [f32; 2] = [0.01, 0.05];
/// An engaged cart's velocity may exceed the instrument's limit told at
/// the arm by this fraction of it (the f32 rounding of the host's value).
pub const LIMIT_SLACK: f32 = 1e-3;
/// Referencing stops with [`reference::FAILED`] when an axis's homing
/// travels farther than its stroke from where it began (a limit switch
/// that never opens), or takes longer than this, ms.
pub const HOMING_TIME_LIMIT_MS: [u32; 2] = [8_000, 16_000];

/// The roboEVI robot's parameters, as its hello_reply reports them
/// (`assets/PROTOCOL.md`, the hello_reply's table).
pub const ROBOEVI: RobotParameters = RobotParameters {
    stroke_mm: 17.5,
    stroke_deg: 78.4,
    return_speed_mm_s: 100.0,
    return_speed_deg_s: 180.0,
    acceleration_mm_s2: 1000.0,
    acceleration_deg_s2: 1000.0,
    // 200 full steps a turn at 1/8 microsteps: on a 4 mm lead (100 mm/s is
    // 40,000 microsteps a second, within a Tic's 50,000), and geared 8:1
    // down to the gripper gear.
    microsteps_per_mm: 1600.0 / 4.0,
    microsteps_per_deg: 1600.0 * 8.0 / 360.0,
    grippers: [GripperTimes {
        clamp_time_ms: 50,
        release_time_ms: 50,
    }; 2],
};

/// What a firmware build is: the robot's parameters and the constants of
/// its referencing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Identity {
    pub parameters: RobotParameters,
    /// The cycle, ms: one telemetry frame every cycle (1 to 10).
    pub cycle_ms: u16,
    pub firmware_version: [u8; 4],
    pub protocol_version: u16,
    pub fingerprint: u32,
    /// Referencing: each axis's limit switch this far inside its rear hard
    /// end (mm, deg). (The homing speed is the Tics' own setting.)
    pub switch_inset: [f32; 2],
    /// The board has a pressure sensor on the grippers' air supply (the
    /// board tells its reading with [`Firmware::air_supply`]).
    pub air_sensor: bool,
}

impl Identity {
    /// The roboEVI robot (`assets/PROTOCOL.md`, hello_reply's table).
    pub fn roboevi(parameters: RobotParameters) -> Self {
        Identity {
            parameters,
            cycle_ms: 5,
            firmware_version: [0, 4, 0, 0],
            protocol_version: PROTOCOL_VERSION,
            fingerprint: fingerprint(),
            switch_inset: SWITCH_INSET,
            air_sensor: false,
        }
    }

    /// Conversions of axis `a` (0 translation, 1 rotation).
    pub fn units(&self, a: usize) -> AxisUnits {
        let p = &self.parameters;
        if a == 0 {
            AxisUnits::new(
                p.microsteps_per_mm,
                p.stroke_mm,
                p.return_speed_mm_s,
                p.acceleration_mm_s2,
            )
        } else {
            AxisUnits::new(
                p.microsteps_per_deg,
                p.stroke_deg,
                p.return_speed_deg_s,
                p.acceleration_deg_s2,
            )
        }
    }

    /// Axis `a`'s Tic count at home, the centre of the stroke. A Tic's own
    /// homing ends with its count 0 at the limit switch (user's guide,
    /// section 5.6), so the firmware counts from there as it is, and never
    /// rewrites a count: a count the Tic says is certain is always from the
    /// switch, across any restart of the firmware.
    pub fn home_steps(&self, a: usize) -> i32 {
        let u = self.units(a);
        u.steps(0.5 * u.stroke - self.switch_inset[a])
    }
}

/// What one Tic reported this cycle (its variables, user's guide section
/// 7); `None` in [`Readings`] where it did not answer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TicReading {
    /// "Current position", microsteps.
    pub position: i32,
    /// "Current velocity", microsteps per 10,000 s.
    pub velocity: i32,
    /// "Error status": the errors stopping the motor now.
    pub error_status: u16,
    /// "Misc flags 1".
    pub misc_flags: u8,
}

/// The four drivers, `[cart][axis]` (cart 0 A, 1 B; axis 0 translation,
/// 1 rotation).
pub type Readings = [[Option<TicReading>; 2]; 2];

/// What one Tic is told this cycle. The board also sends "Reset command
/// timeout" to every Tic every cycle, so the Tic's own command timeout
/// (about 100 ms, a Tic setting) trips only when the firmware stalls.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriverCommand {
    /// "Set target velocity", microsteps per 10,000 s: the Tic ramps to it
    /// at its acceleration limits.
    Velocity(i32),
    /// "Set target position", microsteps: at its speed and acceleration
    /// limits.
    Position(i32),
    /// "Go home" in reverse: the Tic's own homing to its reverse limit
    /// switch. Sent once; `Homing` follows while it runs.
    GoHomeReverse,
    /// The Tic is homing: nothing is sent that would end it.
    Homing,
    /// "Halt and hold": ends a homing at once (a stop or a limit during
    /// referencing). The cart is released and its position uncertain then.
    Halt,
}

/// What a cycle asks of the hardware.
#[derive(Clone, Copy, Debug)]
pub struct CycleOutput {
    /// `[cart][axis]`.
    pub drivers: [[DriverCommand; 2]; 2],
    /// Per cart: the valve clamps (true) or releases.
    pub clamp: [bool; 2],
    /// The telemetry frame to send.
    pub telemetry: Frame,
}

/// A gripper as the firmware knows it: its valve and since when.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Valve {
    clamp: bool,
    /// When it last switched; `None`: its gripper is fully there.
    since_us: Option<u64>,
}

/// One axis in the Tic's homing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Homing {
    /// "Go home" to be sent.
    Tell,
    /// Sent; the Tic has not yet reported homing.
    Told,
    /// The Tic reports homing.
    Running,
    /// The Tic is done (switch found, position certain): its count is the
    /// switch's frame; at rest until the other axis is too.
    Homed,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Referencing {
    /// Not referenced: the axes hold.
    No,
    /// The Tics home, per axis.
    Homing([Homing; 2]),
    /// Both switches found: to home, the centre.
    Centring,
    Yes,
    /// Stopped at a travel or time limit: the axes hold, not referenced.
    Failed,
}

impl Referencing {
    /// The firmware drives the cart itself (its gripper kept released).
    fn busy(self) -> bool {
        matches!(self, Referencing::Homing(_) | Referencing::Centring)
    }
}

/// Where a referencing began: to hold its travel and time to their limits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct HomingStart {
    at_us: u64,
    /// Each axis's count when it began.
    counts: [i32; 2],
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct CartCommand {
    axes: [WireAxis; 2],
    clamp: bool,
}

const REST: WireAxis = WireAxis {
    position_mode: false,
    value: 0.0,
};

/// The firmware. Its whole state is this value: no allocation, no I/O.
#[derive(Debug)]
pub struct Firmware {
    id: Identity,
    boot_id: u32,
    booted_at_us: u64,
    state: u8,
    applied_seq: u32,
    /// The setpoint in force applies until then; after it every axis
    /// brakes (armed still).
    valid_until_us: u64,
    watchdog_at_us: u64,
    watchdog_trips: u16,
    refused: u16,
    refusal: u8,
    unsent_frames: u16,
    decoder: Decoder,
    commanded: [CartCommand; 2],
    valves: [Valve; 2],
    referencing: [Referencing; 2],
    homing_start: [HomingStart; 2],
    /// The instrument's speed limits told at the last arm (mm/s, deg/s):
    /// the fastest an engaged cart may move. 0 until told: an engaged cart
    /// may then only rest.
    limits: [f32; 2],
    /// The last readings that arrived, per driver.
    last: [[TicReading; 2]; 2],
    /// Per driver: unreadable this cycle.
    lost: [[bool; 2]; 2],
    arm_pending: bool,
    /// The first cycle has run (the boot's referencing decided).
    started: bool,
    /// Every driver has been measured at rest since boot: until then no
    /// gripper changes (a restart may find a released cart still moving).
    rested: bool,
    /// The setpoint in force came with the exchange bit.
    exchange: bool,
    /// The air supply as the board last read it (true where no sensor).
    air_ok: bool,
    /// Since when the air supply is down, as the cycles saw it.
    air_lost_at_us: Option<u64>,
}

impl Firmware {
    /// Power-up at `now_us`: disarmed, both valves told to clamp (and taken
    /// as clamped), every axis at rest.
    pub fn boot(id: Identity, boot_id: u32, now_us: u64) -> Self {
        let clamped = Valve {
            clamp: true,
            since_us: None,
        };
        Firmware {
            id,
            boot_id,
            booted_at_us: now_us,
            state: state::DISARMED,
            applied_seq: 0,
            valid_until_us: 0,
            watchdog_at_us: 0,
            watchdog_trips: 0,
            refused: 0,
            refusal: refusal::NONE,
            unsent_frames: 0,
            decoder: Decoder::new(),
            commanded: [CartCommand {
                axes: [REST; 2],
                clamp: true,
            }; 2],
            valves: [clamped; 2],
            referencing: [Referencing::No; 2],
            homing_start: [HomingStart {
                at_us: now_us,
                counts: [0; 2],
            }; 2],
            limits: [0.0; 2],
            last: [[TicReading::default(); 2]; 2],
            lost: [[false; 2]; 2],
            arm_pending: false,
            started: false,
            rested: false,
            exchange: false,
            air_ok: true,
            air_lost_at_us: None,
        }
    }

    /// Power-up of a board whose valves release unpowered (normally
    /// closed): the boot switches both to clamp, so each gripper is
    /// reported clamping (1) for its clamp time from `now_us`, then clamped
    /// (2). A board whose valves clamp unpowered (normally open, as the
    /// paper's) uses [`Firmware::boot`]: its grippers were clamped already.
    pub fn boot_switching_valves(id: Identity, boot_id: u32, now_us: u64) -> Self {
        let mut f = Self::boot(id, boot_id, now_us);
        for v in &mut f.valves {
            v.since_us = Some(now_us);
        }
        f
    }

    /// A restart of the firmware whose valves kept their state (a valve
    /// stays as its pin was until the board drives the pin again): as
    /// [`Firmware::boot`], but each gripper as `clamp` says, fully.
    pub fn boot_with_valves(id: Identity, boot_id: u32, now_us: u64, clamp: [bool; 2]) -> Self {
        let mut f = Self::boot(id, boot_id, now_us);
        for (c, v) in f.valves.iter_mut().enumerate() {
            v.clamp = clamp[c];
            f.commanded[c].clamp = clamp[c];
        }
        f
    }

    pub fn identity(&self) -> &Identity {
        &self.id
    }

    /// Another identity from now on (a simulator's fault injection).
    pub fn set_identity(&mut self, id: Identity) {
        self.id = id;
    }

    /// The setpoint in force came with the exchange bit: the operator's
    /// exchange has the instrument free.
    pub fn exchange(&self) -> bool {
        self.exchange
    }

    /// Per cart: its valve clamps.
    pub fn valves(&self) -> [bool; 2] {
        [self.valves[0].clamp, self.valves[1].clamp]
    }

    pub fn state(&self) -> u8 {
        self.state
    }

    pub fn boot_id(&self) -> u32 {
        self.boot_id
    }

    pub fn watchdog_trips(&self) -> u16 {
        self.watchdog_trips
    }

    pub fn refused(&self) -> (u16, u8) {
        (self.refused, self.refusal)
    }

    pub fn applied_seq(&self) -> u32 {
        self.applied_seq
    }

    pub fn bad_frames(&self) -> u64 {
        self.decoder.bad_frames
    }

    /// The instrument's speed limits in force (mm/s, deg/s).
    pub fn instrument_limits(&self) -> [f32; 2] {
        self.limits
    }

    /// The grippers' air supply as the board's sensor reads it now (a
    /// pressure switch on a pin, or a sensor against a threshold): told
    /// before each cycle. Lost while armed, every axis brakes and the
    /// firmware latches state 3 until an arm finds it back. Without a
    /// sensor ([`Identity::air_sensor`] false) it is not called.
    pub fn air_supply(&mut self, ok: bool) {
        self.air_ok = ok;
    }

    /// The board could not write a frame at once and dropped it: a board
    /// never waits on its port (a cycle that waits stops the watchdog and
    /// the braking). Telemetry's `unsent_frames` counts it.
    pub fn frame_unsent(&mut self) {
        self.unsent_frames = self.unsent_frames.saturating_add(1);
    }

    /// Cart `c`'s referencing as telemetry reports it (`protocol::reference`).
    pub fn reference(&self, c: usize) -> u8 {
        match self.referencing[c] {
            Referencing::No => reference::UNREFERENCED,
            Referencing::Homing(_) | Referencing::Centring => reference::REFERENCING,
            Referencing::Yes => reference::REFERENCED,
            Referencing::Failed => reference::FAILED,
        }
    }

    /// Cart `c`'s gripper as telemetry reports it (0 released, 1 clamping,
    /// 2 clamped, 3 releasing): from its valve and the gripper's time.
    pub fn grip(&self, c: usize, now_us: u64) -> u8 {
        if let Some(lost) = self.air_lost_at_us {
            // No pressure: every membrane lets go over its release time,
            // whatever its valve says.
            let takes = ms_to_us(self.id.parameters.grippers[c].release_time_ms);
            let there = now_us.saturating_sub(lost) >= takes;
            let was_engaged = self.valves[c].clamp;
            return match (was_engaged, there) {
                (true, false) => 3,
                _ => 0,
            };
        }
        let v = self.valves[c];
        let g = self.id.parameters.grippers[c];
        let takes = ms_to_us(if v.clamp {
            g.clamp_time_ms
        } else {
            g.release_time_ms
        });
        let there = v
            .since_us
            .is_none_or(|since| now_us.saturating_sub(since) >= takes);
        match (v.clamp, there) {
            (true, true) => 2,
            (true, false) => 1,
            (false, true) => 0,
            (false, false) => 3,
        }
    }

    /// Bytes from the host; `reply` gets each frame to send back (a
    /// hello_reply). Returns true when they armed the firmware: the board
    /// then sends "Energize" and "Exit safe start" to all four Tics at once,
    /// so that the next cycle's readings are the started drivers'.
    pub fn receive(&mut self, bytes: &[u8], now_us: u64, mut reply: impl FnMut(&[u8])) -> bool {
        let mut decoder = core::mem::take(&mut self.decoder);
        decoder.feed(bytes, |m| self.handle(m, now_us, &mut reply));
        self.decoder = decoder;
        core::mem::take(&mut self.arm_pending)
    }

    fn handle(&mut self, m: Message, now_us: u64, reply: &mut impl FnMut(&[u8])) {
        match m {
            Message::Hello { host_nonce, .. } => reply(
                &Message::HelloReply {
                    protocol_version: self.id.protocol_version,
                    fingerprint: self.id.fingerprint,
                    host_nonce,
                    firmware_version: self.id.firmware_version,
                    boot_id: self.boot_id,
                    cycle_ms: self.id.cycle_ms,
                    parameters: self.id.parameters,
                    air_sensor: self.id.air_sensor,
                }
                .encode(),
            ),
            Message::Arm {
                seq,
                instrument_mm_s,
                instrument_deg_s,
            } => {
                self.state = state::ARMED;
                self.applied_seq = seq.wrapping_sub(1);
                self.valid_until_us = now_us;
                self.watchdog_at_us = now_us + WATCHDOG_US;
                self.limits = [
                    self.limit(0, instrument_mm_s),
                    self.limit(1, instrument_deg_s),
                ];
                self.hold();
                self.arm_pending = true;
            }
            Message::Setpoint {
                seq,
                ttl_ms,
                enable,
                exchange,
                carts,
            } => {
                // Time is checked on receipt too: a setpoint that comes
                // after the watchdog's time does not feed it again.
                self.expire(now_us);
                if self.state != state::ARMED || seq <= self.applied_seq {
                    return;
                }
                if !enable {
                    // To rest, grips as they were commanded, disarmed.
                    self.applied_seq = seq;
                    self.hold();
                    self.state = state::DISARMED;
                    return;
                }
                if let Some(why) = self.judge(&carts, exchange, now_us) {
                    // Not applied: every axis brakes now, grips kept. The
                    // watchdog is not fed, so a host that sends only
                    // refused setpoints trips it.
                    self.refused = self.refused.saturating_add(1);
                    self.refusal = why;
                    self.hold();
                    self.valid_until_us = now_us;
                    return;
                }
                self.applied_seq = seq;
                self.exchange = exchange;
                let ttl_us = ms_to_us(ttl_ms).min(WATCHDOG_US);
                self.valid_until_us = now_us + ttl_us;
                self.watchdog_at_us = now_us + WATCHDOG_US;
                for (c, w) in carts.iter().enumerate() {
                    if self.referencing[c].busy() {
                        // Its own procedure drives it, released.
                        continue;
                    }
                    self.commanded[c] = CartCommand {
                        axes: [finite(w.trans), finite(w.rot)],
                        clamp: w.clamp,
                    };
                }
            }
            Message::Reference { cart } => {
                let c = usize::from(cart);
                if c > 1 || self.state != state::ARMED {
                    return;
                }
                let released = self.grip(c, now_us) == 0 && !self.commanded[c].clamp;
                let busy = self.referencing.iter().any(|r| r.busy());
                if released && !busy {
                    self.referencing[c] = Referencing::Homing([Homing::Tell; 2]);
                    self.homing_start[c] = HomingStart {
                        at_us: now_us,
                        counts: [self.last[c][0].position, self.last[c][1].position],
                    };
                    // What it was told before is not what it does after.
                    self.commanded[c].axes = [REST; 2];
                }
            }
            // A firmware ignores what only it sends.
            Message::HelloReply { .. } | Message::Telemetry { .. } => {}
        }
    }

    /// An instrument limit as told: a number above 0, at most the axis's
    /// top speed; anything else is 0 (an engaged cart may only rest).
    fn limit(&self, a: usize, told: f32) -> f32 {
        let top = self.id.units(a).top_speed;
        if told.is_finite() && told > 0.0 {
            told.min(top)
        } else {
            0.0
        }
    }

    /// The watchdog, the air supply and the setpoint's lifetime, at
    /// `now_us`.
    fn expire(&mut self, now_us: u64) {
        if self.state == state::ARMED && now_us > self.watchdog_at_us {
            self.state = state::WATCHDOG;
            self.watchdog_trips = self.watchdog_trips.saturating_add(1);
        }
        if self.state == state::ARMED && self.id.air_sensor && !self.air_ok {
            // No membrane holds the instrument: nothing may move it.
            self.state = state::AIR_LOST;
        }
        if self.state != state::ARMED || now_us > self.valid_until_us {
            self.hold();
        }
    }

    /// Where cart `c`'s axis `a` stands, from home (meaningful once the cart
    /// is referenced).
    fn at(&self, c: usize, a: usize) -> f32 {
        self.id.units(a).position(
            self.last[c][a]
                .position
                .saturating_sub(self.id.home_steps(a)),
        )
    }

    /// The velocity cart `c`'s axis `a` would move at under `w` this cycle:
    /// 0 for a cart not referenced (it holds whatever it is told) and for a
    /// value that is not a number; the top speed towards a position target
    /// that is not where it stands.
    fn acts(&self, c: usize, a: usize, w: WireAxis) -> f32 {
        if self.referencing[c] != Referencing::Yes {
            return 0.0;
        }
        let w = finite(w);
        if !w.position_mode {
            return w.value;
        }
        let to = w.value - self.at(c, a);
        if libm::fabsf(to) <= AT_TARGET[a] {
            0.0
        } else {
            libm::copysignf(self.id.units(a).top_speed, to)
        }
    }

    /// The firmware's own check of a setpoint (`assets/PROTOCOL.md`,
    /// "Refusals"): the refusal, if any. Every rule is judged on what each
    /// cart will do: its velocity as [`Firmware::acts`] says, and a cart
    /// that is engaged now or that this setpoint clamps as engaged.
    fn judge(&self, carts: &[WireCart; 2], exchange: bool, now_us: u64) -> Option<u8> {
        let grip = [self.grip(0, now_us), self.grip(1, now_us)];
        // A referencing cart keeps its gripper released whatever it is told.
        let clamps = |c: usize| carts[c].clamp && !self.referencing[c].busy();
        let engaged = [grip[0] != 0 || clamps(0), grip[1] != 0 || clamps(1)];
        let v = |c: usize, a: usize| self.acts(c, a, axis(&carts[c], a));
        // At rest, and told to stay so (a cart the firmware references moves
        // by itself with its gripper released, and counts as still).
        let still = |c: usize| {
            (self.referencing[c].busy() && grip[c] == 0)
                || (0..2).all(|a| v(c, a) == 0.0 && self.measured_at_rest(c, a))
        };
        let changes = [
            self.commanded[0].clamp != clamps(0),
            self.commanded[1].clamp != clamps(1),
        ];
        let both_still = still(0) && still(1);
        // 1 and 5: the last clamped gripper opens only in an exchange, at rest.
        for c in 0..2 {
            let o = 1 - c;
            let releases = self.commanded[c].clamp && !clamps(c);
            let other_holds = grip[o] == 2 && clamps(o) && self.commanded[o].clamp;
            if releases && !other_holds {
                if !exchange {
                    return Some(refusal::LAST_GRIP);
                }
                if !both_still {
                    return Some(refusal::EXCHANGE_AT_SPEED);
                }
            }
        }
        // 5: with both grippers told open, the carts rest.
        let both_open = !clamps(0) && !clamps(1);
        if exchange && both_open && !both_still {
            return Some(refusal::EXCHANGE_AT_SPEED);
        }
        // 6: outside an exchange a gripper holds, or this setpoint clamps one.
        if !exchange && grip[0] != 2 && grip[1] != 2 && !clamps(0) && !clamps(1) {
            return Some(refusal::NO_GRIP);
        }
        // 7: a grip changes only on drivers that answered.
        let any_lost = self.lost.iter().flatten().any(|&l| l);
        if (changes[0] || changes[1]) && any_lost {
            return Some(refusal::DRIVER_UNKNOWN);
        }
        // 2: a grip changes with the cart moving as the instrument does: as
        // the other engaged cart, or at rest where no other cart holds it.
        for c in 0..2 {
            let o = 1 - c;
            if !changes[c] {
                continue;
            }
            let moves_as_instrument = if grip[o] != 0 {
                self.measured_alike()
            } else {
                still(c)
            };
            if !moves_as_instrument || !self.rested {
                return Some(refusal::GRIP_AT_SPEED);
            }
        }
        // 3: two engaged carts move alike.
        if engaged[0] && engaged[1] {
            for a in 0..2 {
                let d = libm::fabsf(v(0, a) - v(1, a));
                if d > ALIKE[a] {
                    return Some(refusal::CARTS_APART);
                }
            }
        }
        // 4: an engaged cart moves the instrument, within its limits and
        // never in position mode (which runs at the axis's top speed).
        for c in 0..2 {
            if !engaged[c] {
                continue;
            }
            for a in 0..2 {
                let w = finite(axis(&carts[c], a));
                let fast = libm::fabsf(v(c, a)) > self.limits[a] * (1.0 + LIMIT_SLACK);
                if fast || (w.position_mode && v(c, a) != 0.0) {
                    return Some(refusal::INSTRUMENT_LIMIT);
                }
            }
        }
        None
    }

    /// Cart `c`'s axis `a` measured at rest, by a driver that answered.
    fn measured_at_rest(&self, c: usize, a: usize) -> bool {
        let u = self.id.units(a);
        !self.lost[c][a] && libm::fabsf(u.velocity(self.last[c][a].velocity)) <= AT_REST[a]
    }

    /// Both carts' measured velocities alike on both axes.
    fn measured_alike(&self) -> bool {
        (0..2).all(|a| {
            let u = self.id.units(a);
            let v = |c: usize| u.velocity(self.last[c][a].velocity);
            libm::fabsf(v(0) - v(1)) <= ALIKE[a]
        })
    }

    /// Every axis to rest, grips as commanded.
    fn hold(&mut self) {
        for c in &mut self.commanded {
            c.axes = [REST; 2];
        }
    }

    /// One cycle, due at `now_us`: the watchdog, the setpoint's lifetime,
    /// referencing, the strokes; the driver commands and the telemetry.
    pub fn cycle(&mut self, now_us: u64, readings: &Readings) -> CycleOutput {
        for c in 0..2 {
            for a in 0..2 {
                self.lost[c][a] = readings[c][a].is_none();
                if let Some(r) = readings[c][a] {
                    self.last[c][a] = r;
                }
            }
        }
        let uncertain =
            |r: &Option<TicReading>| r.is_some_and(|r| r.misc_flags & FLAG_POSITION_UNCERTAIN != 0);
        if !self.started {
            self.started = true;
            // Drivers that kept power know where they are: a count that is
            // certain is from the switch (`Identity::home_steps`).
            for c in 0..2 {
                if readings[c].iter().all(|r| r.is_some() && !uncertain(r)) {
                    self.referencing[c] = Referencing::Yes;
                }
            }
        }
        // A driver that lost its count (a reset, a brown-out) loses the
        // cart's reference, outside its homing.
        for c in 0..2 {
            let lost_count = readings[c].iter().any(uncertain);
            if lost_count
                && matches!(
                    self.referencing[c],
                    Referencing::Yes | Referencing::Centring
                )
            {
                self.referencing[c] = Referencing::No;
            }
        }
        if !self.rested {
            self.rested = (0..2).all(|c| (0..2).all(|a| self.measured_at_rest(c, a)));
        }
        let air_down = self.id.air_sensor && !self.air_ok;
        match (air_down, self.air_lost_at_us) {
            (true, None) => self.air_lost_at_us = Some(now_us),
            (false, Some(_)) => {
                // The membranes fill again: a clamped valve's gripper takes
                // its clamp time from now.
                self.air_lost_at_us = None;
                for v in &mut self.valves {
                    if v.clamp {
                        v.since_us = Some(now_us);
                    }
                }
            }
            _ => {}
        }
        self.expire(now_us);
        // A stop ends a referencing unfinished.
        let stopped = self.state != state::ARMED;
        let any_lost = self.lost.iter().flatten().any(|&l| l);
        let expired = stopped || now_us > self.valid_until_us || any_lost;
        if any_lost {
            self.hold();
        }
        // A valve switches with the cycle: from here its gripper takes its
        // clamp or release time. Judged again on this cycle's readings: a
        // cart that no longer moves as the instrument (the other engaged
        // cart, or within the instrument's limits) waits a cycle.
        let alike = !any_lost && self.measured_alike();
        for c in 0..2 {
            let cmd = self.commanded[c];
            let o = 1 - c;
            let within = (0..2).all(|a| {
                let u = self.id.units(a);
                libm::fabsf(u.velocity(self.last[c][a].velocity))
                    <= self.limits[a] * (1.0 + LIMIT_SLACK)
            });
            let other_engaged = self.grip(o, now_us) != 0;
            let may_switch = !other_engaged || (alike && (within || !cmd.clamp));
            if self.valves[c].clamp != cmd.clamp && may_switch {
                self.valves[c] = Valve {
                    clamp: cmd.clamp,
                    since_us: Some(now_us),
                };
            }
        }
        let mut drivers = [[DriverCommand::Velocity(0); 2]; 2];
        for (c, cart) in drivers.iter_mut().enumerate() {
            let homing = matches!(self.referencing[c], Referencing::Homing(_));
            if stopped && self.referencing[c].busy() {
                self.referencing[c] = Referencing::No;
            }
            self.advance_referencing(c, now_us);
            for (a, d) in cart.iter_mut().enumerate() {
                *d = self.axis_command(c, a, expired);
                let ended = matches!(self.referencing[c], Referencing::No | Referencing::Failed);
                if homing && ended {
                    // Ended in mid-homing: a Tic's homing is ended this way.
                    *d = DriverCommand::Halt;
                }
            }
        }
        // Two engaged carts move alike: where keeping one inside its stroke
        // slows it, the other slows with it (the slower of the two; rest
        // where they differ in sign, as beside a cart that is not
        // referenced and so holds, or where either is in position mode).
        let engaged = (0..2).all(|c| self.grip(c, now_us) != 0);
        if engaged {
            for a in 0..2 {
                let v = match (drivers[0][a], drivers[1][a]) {
                    (DriverCommand::Velocity(x), DriverCommand::Velocity(y)) => {
                        if (x > 0) != (y > 0) || (x < 0) != (y < 0) {
                            0
                        } else if x.unsigned_abs() <= y.unsigned_abs() {
                            x
                        } else {
                            y
                        }
                    }
                    _ => 0,
                };
                drivers[0][a] = DriverCommand::Velocity(v);
                drivers[1][a] = DriverCommand::Velocity(v);
            }
        }
        CycleOutput {
            drivers,
            clamp: [self.valves[0].clamp, self.valves[1].clamp],
            telemetry: self.telemetry(now_us),
        }
    }

    fn axis_command(&mut self, c: usize, a: usize, expired: bool) -> DriverCommand {
        let u = self.id.units(a);
        let home = self.id.home_steps(a);
        let at = self.at(c, a);
        let v_now = u.velocity(self.last[c][a].velocity);
        let cycle_s = f32::from(self.id.cycle_ms) / 1000.0;
        match &mut self.referencing[c] {
            Referencing::No | Referencing::Failed => DriverCommand::Velocity(0),
            Referencing::Homing(axes) => {
                match axes[a] {
                    // Paused: the next setpoint starts the Tic's homing again.
                    Homing::Told | Homing::Running if expired => {
                        axes[a] = Homing::Tell;
                        DriverCommand::Halt
                    }
                    Homing::Tell if expired => DriverCommand::Velocity(0),
                    Homing::Tell => {
                        axes[a] = Homing::Told;
                        DriverCommand::GoHomeReverse
                    }
                    Homing::Told | Homing::Running => DriverCommand::Homing,
                    Homing::Homed => DriverCommand::Velocity(0),
                }
            }
            Referencing::Centring if expired => DriverCommand::Velocity(0),
            Referencing::Centring => DriverCommand::Position(home),
            Referencing::Yes => {
                let cmd = if expired {
                    REST
                } else {
                    self.commanded[c].axes[a]
                };
                let end = 0.5 * u.stroke - END_MARGIN[a];
                if cmd.position_mode {
                    // Clamped in whole steps inside the margin: a target
                    // rounded to the nearest step could lie past it (by up
                    // to half a step).
                    let end_steps = libm::floorf(end * u.microsteps) as i32;
                    let to = u.steps(cmd.value).clamp(-end_steps, end_steps);
                    DriverCommand::Position(to.saturating_add(home))
                } else {
                    // A microstep less: the count is whole steps.
                    let room = if cmd.value > 0.0 { end - at } else { end + at };
                    let room = room - 1.0 / u.microsteps;
                    let towards = if cmd.value > 0.0 { v_now } else { -v_now };
                    let most = keep_inside(room, towards, u.acceleration, cycle_s);
                    let v = cmd.value.clamp(-most, most);
                    DriverCommand::Velocity(u.speed(v).clamp(-TIC_MAX_SPEED, TIC_MAX_SPEED))
                }
            }
        }
    }

    /// Referencing moves on as the Tics report, within its limits.
    fn advance_referencing(&mut self, c: usize, now_us: u64) {
        let last = self.last[c];
        let start = self.homing_start[c];
        let home = [self.id.home_steps(0), self.id.home_steps(1)];
        let strokes = [self.id.units(0), self.id.units(1)].map(|u| u.stroke * u.microsteps);
        match &mut self.referencing[c] {
            Referencing::Homing(axes) => {
                for a in 0..2 {
                    let flags = last[a].misc_flags;
                    let homing = flags & FLAG_HOMING_ACTIVE != 0;
                    let certain = flags & FLAG_POSITION_UNCERTAIN == 0;
                    axes[a] = match axes[a] {
                        Homing::Told if homing => Homing::Running,
                        Homing::Running if !homing && certain => Homing::Homed,
                        h => h,
                    };
                }
                let took_ms = now_us.saturating_sub(start.at_us) / 1000;
                let over = (0..2).any(|a| {
                    let travel = last[a].position.saturating_sub(start.counts[a]);
                    let running = matches!(axes[a], Homing::Told | Homing::Running);
                    running
                        && (travel.unsigned_abs() as f32 > strokes[a]
                            || took_ms > u64::from(HOMING_TIME_LIMIT_MS[a]))
                });
                if over {
                    self.referencing[c] = Referencing::Failed;
                } else if axes.iter().all(|&h| h == Homing::Homed)
                    && (0..2).all(|a| last[a].velocity == 0)
                {
                    self.referencing[c] = Referencing::Centring;
                }
            }
            Referencing::Centring => {
                if (0..2).all(|a| last[a].position == home[a] && last[a].velocity == 0) {
                    self.referencing[c] = Referencing::Yes;
                }
            }
            Referencing::No | Referencing::Yes | Referencing::Failed => {}
        }
    }

    fn telemetry(&self, now_us: u64) -> Frame {
        let cart = |c: usize| {
            let u = [self.id.units(0), self.id.units(1)];
            let r = self.last[c];
            let mut errors = r[0].error_status | r[1].error_status;
            if self.lost[c][0] || self.lost[c][1] {
                errors |= TIC_SERIAL_ERROR;
            }
            // From home once referenced; the drivers' counts before.
            let from_home = matches!(
                self.referencing[c],
                Referencing::Yes | Referencing::Centring
            );
            let position = |a: usize| {
                if from_home {
                    self.at(c, a)
                } else {
                    u[a].position(r[a].position)
                }
            };
            WireCartTelemetry {
                trans_mm: position(0),
                trans_mm_s: u[0].velocity(r[0].velocity),
                rot_deg: position(1),
                rot_deg_s: u[1].velocity(r[1].velocity),
                grip: self.grip(c, now_us),
                driver_errors: errors,
                reference: self.reference(c),
            }
        };
        Message::Telemetry {
            applied_seq: self.applied_seq,
            firmware_time_ms: (now_us.saturating_sub(self.booted_at_us) / 1000) as u32,
            carts: [cart(0), cart(1)],
            state: self.state,
            watchdog_trips: self.watchdog_trips,
            bad_frames: self.decoder.bad_frames.min(u64::from(u16::MAX)) as u16,
            refused: self.refused,
            refusal: self.refusal,
            unsent_frames: self.unsent_frames,
            air: match (self.id.air_sensor, self.air_ok) {
                (false, _) => air::NOT_MONITORED,
                (true, true) => air::OK,
                (true, false) => air::LOST,
            },
        }
        .encode()
    }
}

/// The fastest an axis may be told to move towards an end `room` away
/// while it moves towards it at `v_now` (negative: away), on a driver that
/// accelerates at `accel` and is told again after `cycle_s`: it must be able
/// to brake clear of the end after that cycle. Told `v` at or above
/// `v_now`, it travels at most `v * cycle_s` and then needs `v^2 / 2a`; so
/// `v * cycle_s + v^2 / 2a <= room`. Where that is below `v_now` it is told
/// to brake at full deceleration for the whole cycle (it then stops within
/// `v_now^2 / 2a`, which the last cycle kept inside the room).
pub fn keep_inside(room: f32, v_now: f32, accel: f32, cycle_s: f32) -> f32 {
    let room = room.max(0.0);
    let at = accel * cycle_s;
    let most = libm::sqrtf(at * at + 2.0 * accel * room) - at;
    if most >= v_now {
        most
    } else {
        // Braking: any target at or below this keeps the full deceleration.
        (v_now - at).max(0.0).min(most)
    }
}

fn ms_to_us(ms: u16) -> u64 {
    u64::from(ms) * 1000
}

fn axis(c: &WireCart, a: usize) -> WireAxis {
    if a == 0 { c.trans } else { c.rot }
}

/// A value that is not a number is no command: rest.
fn finite(a: WireAxis) -> WireAxis {
    if a.value.is_finite() { a } else { REST }
}
