//! The firmware side of protocol 3 (`assets/PROTOCOL.md`) as a pure state
//! machine: bytes in, bytes out, driver commands out, time passed in. A
//! board build calls [`Firmware::receive`] with what the USB port read and
//! [`Firmware::cycle`] once every `cycle_ms` with what the drivers report;
//! it sends the driver commands and the telemetry frame the cycle returns.

// Carts and axes index parallel arrays (`[cart][axis]`, the wire's order):
// the indices are the clearer loop.
#![allow(clippy::needless_range_loop)]

use crate::units::{AxisUnits, TIC_MAX_SPEED};
use roboevi_protocol::{
    Decoder, Frame, GripperTimes, Message, PROTOCOL_VERSION, RobotParameters, WireAxis, WireCart,
    WireCartTelemetry, fingerprint, reference, refusal, state, tic_error,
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
/// The roboEVI's limit switches, this far inside each axis's rear hard end
/// (mm, deg): where referencing counts from.
pub const SWITCH_INSET: [f32; 2] = [1.0, 3.0];
/// The firmware keeps each axis this far inside its hard ends (mm, deg).
pub const END_MARGIN: [f32; 2] = [0.0005, 0.005];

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
}

impl Identity {
    /// The roboEVI robot (`assets/PROTOCOL.md`, hello_reply's table).
    pub fn roboevi(parameters: RobotParameters) -> Self {
        Identity {
            parameters,
            cycle_ms: 5,
            firmware_version: [0, 3, 0, 0],
            protocol_version: PROTOCOL_VERSION,
            fingerprint: fingerprint(),
            switch_inset: SWITCH_INSET,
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
    /// "Halt and set position" (the axis is at rest): its count becomes
    /// this, and "position uncertain" clears.
    SetPosition(i32),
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
    /// The Tic is done (switch found, position certain): its count is to
    /// be set to the switch's place.
    Homed,
    /// Counted from the switch; at rest until the other axis is too.
    Counted,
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
    decoder: Decoder,
    commanded: [CartCommand; 2],
    valves: [Valve; 2],
    referencing: [Referencing; 2],
    /// The last readings that arrived, per driver.
    last: [[TicReading; 2]; 2],
    /// Per driver: unreadable this cycle.
    lost: [[bool; 2]; 2],
    arm_pending: bool,
    /// The first cycle has run (the boot's referencing decided).
    started: bool,
    /// The setpoint in force came with the exchange bit.
    exchange: bool,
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
            decoder: Decoder::new(),
            commanded: [CartCommand {
                axes: [REST; 2],
                clamp: true,
            }; 2],
            valves: [clamped; 2],
            referencing: [Referencing::No; 2],
            last: [[TicReading::default(); 2]; 2],
            lost: [[false; 2]; 2],
            arm_pending: false,
            started: false,
            exchange: false,
        }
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

    /// Cart `c`'s referencing as telemetry reports it (`protocol::reference`).
    pub fn reference(&self, c: usize) -> u8 {
        match self.referencing[c] {
            Referencing::No => reference::UNREFERENCED,
            Referencing::Homing(_) | Referencing::Centring => reference::REFERENCING,
            Referencing::Yes => reference::REFERENCED,
        }
    }

    /// Cart `c`'s gripper as telemetry reports it (0 released, 1 clamping,
    /// 2 clamped, 3 releasing): from its valve and the gripper's time.
    pub fn grip(&self, c: usize, now_us: u64) -> u8 {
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
                }
                .encode(),
            ),
            Message::Arm { seq } => {
                self.state = state::ARMED;
                self.applied_seq = seq.wrapping_sub(1);
                self.valid_until_us = now_us;
                self.watchdog_at_us = now_us + WATCHDOG_US;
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
                    let axes = [finite(w.trans), finite(w.rot)];
                    if let Referencing::Homing(_) | Referencing::Centring = self.referencing[c] {
                        // Its own procedure drives it, released.
                        continue;
                    }
                    self.commanded[c] = CartCommand {
                        axes,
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
                let busy = self
                    .referencing
                    .iter()
                    .any(|r| matches!(r, Referencing::Homing(_) | Referencing::Centring));
                if released && !busy {
                    self.referencing[c] = Referencing::Homing([Homing::Tell; 2]);
                }
            }
            // A firmware ignores what only it sends.
            Message::HelloReply { .. } | Message::Telemetry { .. } => {}
        }
    }

    /// The firmware's own check of a setpoint against the rules the host's
    /// drive keeps (`assets/PROTOCOL.md`, "Refusals"): the refusal, if any.
    fn judge(&self, carts: &[WireCart; 2], exchange: bool, now_us: u64) -> Option<u8> {
        let grip = [self.grip(0, now_us), self.grip(1, now_us)];
        let engaged = [grip[0] != 0, grip[1] != 0];
        for c in 0..2 {
            let o = 1 - c;
            let releases = self.commanded[c].clamp && !carts[c].clamp;
            let other_holds = grip[o] == 2 && carts[o].clamp && self.commanded[o].clamp;
            if releases && !other_holds && !exchange {
                return Some(refusal::LAST_GRIP);
            }
        }
        for c in 0..2 {
            let o = 1 - c;
            let changes = self.commanded[c].clamp != carts[c].clamp;
            if changes && engaged[o] && !self.measured_alike() {
                return Some(refusal::GRIP_AT_SPEED);
            }
        }
        if engaged[0] && engaged[1] {
            // What each cart would do: one not referenced holds still,
            // whatever its fields say.
            let acts = |c: usize, a: usize| {
                if self.referencing[c] == Referencing::Yes {
                    axis(&carts[c], a)
                } else {
                    REST
                }
            };
            for a in 0..2 {
                let cmd = [acts(0, a), acts(1, a)];
                let moves = |c: usize| {
                    let p = self.id.units(a).position(self.last[c][a].position);
                    cmd[c].position_mode && libm::fabsf(finite(cmd[c]).value - p) > AT_TARGET[a]
                };
                let apart = match (cmd[0].position_mode, cmd[1].position_mode) {
                    (false, false) => {
                        let d = libm::fabsf(finite(cmd[0]).value - finite(cmd[1]).value);
                        d > ALIKE[a] || d.is_nan()
                    }
                    _ => moves(0) || moves(1),
                };
                if apart {
                    return Some(refusal::CARTS_APART);
                }
            }
        }
        None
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
        if !self.started {
            self.started = true;
            // Drivers that kept power know where they are.
            for c in 0..2 {
                let certain = (0..2).all(|a| {
                    readings[c][a].is_some_and(|r| r.misc_flags & FLAG_POSITION_UNCERTAIN == 0)
                });
                if certain {
                    self.referencing[c] = Referencing::Yes;
                }
            }
        }
        if self.state == state::ARMED && now_us > self.watchdog_at_us {
            self.state = state::WATCHDOG;
            self.watchdog_trips = self.watchdog_trips.saturating_add(1);
        }
        // A stop ends a referencing unfinished.
        if self.state != state::ARMED {
            for r in &mut self.referencing {
                if !matches!(r, Referencing::No | Referencing::Yes) {
                    *r = Referencing::No;
                }
            }
        }
        let any_lost = self.lost.iter().flatten().any(|&l| l);
        let expired = self.state != state::ARMED || now_us > self.valid_until_us || any_lost;
        if expired {
            self.hold();
        }
        // A valve switches with the cycle: from here its gripper takes its
        // clamp or release time.
        for (c, cmd) in self.commanded.iter().enumerate() {
            if self.valves[c].clamp != cmd.clamp {
                self.valves[c] = Valve {
                    clamp: cmd.clamp,
                    since_us: Some(now_us),
                };
            }
        }
        let mut drivers = [[DriverCommand::Velocity(0); 2]; 2];
        for (c, cart) in drivers.iter_mut().enumerate() {
            self.advance_referencing(c);
            for (a, d) in cart.iter_mut().enumerate() {
                *d = self.axis_command(c, a, expired);
            }
        }
        // Two engaged carts move alike: where keeping one inside its stroke
        // slows it, the other slows with it (the slower of the two).
        let engaged =
            (0..2).all(|c| self.grip(c, now_us) != 0 && self.referencing[c] == Referencing::Yes);
        if engaged {
            for a in 0..2 {
                if let (DriverCommand::Velocity(x), DriverCommand::Velocity(y)) =
                    (drivers[0][a], drivers[1][a])
                {
                    let v = if x.unsigned_abs() <= y.unsigned_abs() {
                        x
                    } else {
                        y
                    };
                    drivers[0][a] = DriverCommand::Velocity(v);
                    drivers[1][a] = DriverCommand::Velocity(v);
                }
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
        let r = self.last[c][a];
        let switch = self.switch_steps(a);
        match &mut self.referencing[c] {
            Referencing::No => DriverCommand::Velocity(0),
            Referencing::Homing(axes) => {
                match axes[a] {
                    // Paused: the next setpoint starts the Tic's homing again.
                    Homing::Told | Homing::Running if expired => {
                        axes[a] = Homing::Tell;
                        DriverCommand::Velocity(0)
                    }
                    Homing::Tell if expired => DriverCommand::Velocity(0),
                    Homing::Tell => {
                        axes[a] = Homing::Told;
                        DriverCommand::GoHomeReverse
                    }
                    Homing::Told | Homing::Running => DriverCommand::Homing,
                    Homing::Homed => {
                        axes[a] = Homing::Counted;
                        DriverCommand::SetPosition(switch)
                    }
                    Homing::Counted => DriverCommand::Velocity(0),
                }
            }
            Referencing::Centring if expired => DriverCommand::Velocity(0),
            Referencing::Centring => DriverCommand::Position(0),
            Referencing::Yes => {
                let cmd = self.commanded[c].axes[a];
                let end = 0.5 * u.stroke - END_MARGIN[a];
                if cmd.position_mode {
                    // Clamped in whole steps inside the margin: a target
                    // rounded to the nearest step could lie past it (by up
                    // to half a step, more than the margin itself).
                    let end_steps = libm::floorf(end * u.microsteps) as i32;
                    DriverCommand::Position(u.steps(cmd.value).clamp(-end_steps, end_steps))
                } else {
                    // Never past a hard end: no faster than it can brake
                    // from, a cycle's travel allowed for.
                    let at = u.position(r.position);
                    let v_now = libm::fabsf(u.velocity(r.velocity));
                    let room = if cmd.value > 0.0 { end - at } else { end + at };
                    let room = room - v_now * f32::from(self.id.cycle_ms) / 1000.0;
                    let most = libm::sqrtf(2.0 * u.acceleration * room.max(0.0));
                    let v = cmd.value.clamp(-most, most);
                    DriverCommand::Velocity(u.speed(v).clamp(-TIC_MAX_SPEED, TIC_MAX_SPEED))
                }
            }
        }
    }

    /// Referencing moves on as the Tics report.
    fn advance_referencing(&mut self, c: usize) {
        let last = self.last[c];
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
                // Counted from the switch last cycle, both: the count this
                // cycle's readings show is the switch's.
                if axes.iter().all(|&h| h == Homing::Counted)
                    && (0..2).all(|a| last[a].velocity == 0)
                {
                    self.referencing[c] = Referencing::Centring;
                }
            }
            Referencing::Centring => {
                if (0..2).all(|a| last[a].position == 0 && last[a].velocity == 0) {
                    self.referencing[c] = Referencing::Yes;
                }
            }
            Referencing::No | Referencing::Yes => {}
        }
    }

    /// The count a Tic is given where its homing ended: the switch's place.
    pub fn switch_steps(&self, a: usize) -> i32 {
        let u = self.id.units(a);
        u.steps(-(0.5 * u.stroke - self.id.switch_inset[a]))
    }

    fn telemetry(&self, now_us: u64) -> Frame {
        let cart = |c: usize| {
            let u = [self.id.units(0), self.id.units(1)];
            let r = self.last[c];
            let mut errors = r[0].error_status | r[1].error_status;
            if self.lost[c][0] || self.lost[c][1] {
                errors |= TIC_SERIAL_ERROR;
            }
            WireCartTelemetry {
                trans_mm: u[0].position(r[0].position),
                trans_mm_s: u[0].velocity(r[0].velocity),
                rot_deg: u[1].position(r[1].position),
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
        }
        .encode()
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
