//! The robot's firmware, simulated behind the exact wire protocol
//! (`assets/PROTOCOL.md`): it answers hello, applies setpoints while armed,
//! reports telemetry every cycle, and has the firmware's own watchdog.
//! Pure, with time passed in: `roboevi firmware-sim` runs it on a
//! pseudo-terminal in real time, tests run it directly.

use crate::config::Config;
use crate::protocol::{
    Decoder, GripperTimes, Message, PROTOCOL_VERSION, RobotParameters, WireCart, WireCartTelemetry,
    fingerprint, reference, state,
};
use crate::robot::{
    Axis, AxisCommand, CartId, CartSetpoint, GripCommand, GripState, PerAxis, PerCart, Setpoint,
};
use crate::sim::SimRobot;

pub use crate::protocol::WATCHDOG_S;

pub struct FirmwareSim {
    sim: SimRobot,
    pub(crate) parameters: RobotParameters,
    pub boot_id: u32,
    /// What it reports in hello_reply (a test can make it differ).
    pub fingerprint: u32,
    pub protocol_version: u16,
    /// Its cycle, ms: telemetry is sent once a cycle (told in hello_reply).
    pub cycle_ms: u16,
    state: u8,
    setpoint: Setpoint,
    applied_seq: u32,
    /// The setpoint applies until then (its ttl); after it every axis
    /// brakes to rest, armed still.
    valid_until_s: f64,
    /// Without a valid setpoint until then the watchdog trips (latched).
    watchdog_at_s: f64,
    watchdog_trips: u16,
    decoder: Decoder,
    time_s: f64,
    /// Console-clock time of the last boot: the firmware's clock counts from it.
    booted_at_s: f64,
    /// Untrue telemetry it sends (fault injection).
    pub lie: Option<Lie>,

    faults_seen: usize,
    /// Per cart: referencing as reported (`protocol::reference`).
    reference: [u8; 2],
    /// Per cart and axis: where the cart really is minus where its driver
    /// counts it (a stepper driver counts from where it stood at power-up;
    /// 0 once referenced).
    offset: PerCart<PerAxis<f64>>,
    /// Per cart and axis while referencing: its limit switch found.
    switch_found: PerCart<PerAxis<bool>>,
}

/// Referencing: each axis moves towards the rear end of its stroke at
/// this speed (mm/s, deg/s) until its limit switch closes.
pub const HOMING_SPEED: PerAxis<f64> = PerAxis::new(5.0, 10.0);

/// The limit switches close this far inside the rear hard end (mm, deg).
pub const SWITCH_INSET: PerAxis<f64> = PerAxis::new(1.0, 3.0);

/// Telemetry a broken firmware might send (fault injection).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Lie {
    /// Cart A's translation position is not a number.
    Nan,
    /// Cart A reports a Tic driver error (low VIN, bit 2).
    DriverError,
    /// A firmware state the protocol does not define.
    State,
    /// A grip code the protocol does not define.
    Grip,
    /// The translation stroke in the handshake is not a number (from the
    /// first hello on).
    Parameters,
}

fn wire_to_cart(c: &WireCart) -> CartSetpoint {
    let axis = |a: crate::protocol::WireAxis| {
        let v = if a.value.is_finite() {
            a.value as f64
        } else {
            0.0
        };
        if a.position_mode {
            AxisCommand::Position(v)
        } else {
            AxisCommand::Velocity(v)
        }
    };
    CartSetpoint {
        axes: PerAxis::new(axis(c.trans), axis(c.rot)),
        grip: if c.clamp {
            GripCommand::Clamp
        } else {
            GripCommand::Release
        },
    }
}

fn grip_code(g: GripState) -> u8 {
    match g {
        GripState::Released => 0,
        GripState::Clamping => 1,
        GripState::Clamped => 2,
        GripState::Releasing => 3,
    }
}

impl FirmwareSim {
    pub fn new(config: &Config, boot_id: u32) -> Self {
        let t = &config.translation;
        let r = &config.rotation;
        FirmwareSim {
            lie: None,
            faults_seen: 0,
            sim: SimRobot::from_config(config),
            parameters: RobotParameters {
                stroke_mm: t.stroke_mm as f32,
                stroke_deg: r.stroke_deg as f32,
                return_speed_mm_s: t.return_speed_mm_s as f32,
                return_speed_deg_s: r.return_speed_deg_s as f32,
                acceleration_mm_s2: t.acceleration_mm_s2 as f32,
                acceleration_deg_s2: r.acceleration_deg_s2 as f32,
                microsteps_per_mm: t.microsteps_per_mm as f32,
                microsteps_per_deg: r.microsteps_per_deg as f32,
                grippers: CartId::ALL.map(|c| {
                    let g = config.gripper.cart(c);
                    GripperTimes {
                        clamp_time_ms: g.clamp_time_ms.round() as u16,
                        release_time_ms: g.release_time_ms.round() as u16,
                    }
                }),
            },
            boot_id,
            fingerprint: fingerprint(),
            protocol_version: PROTOCOL_VERSION,
            cycle_ms: 5,
            state: state::DISARMED,
            setpoint: Setpoint {
                carts: PerCart([CartSetpoint::rest(GripCommand::Clamp); 2]),
            },
            applied_seq: 0,
            valid_until_s: 0.0,
            watchdog_at_s: 0.0,
            watchdog_trips: 0,
            decoder: Decoder::new(),
            time_s: 0.0,
            booted_at_s: 0.0,
            reference: [reference::REFERENCED; 2],
            offset: PerCart([PerAxis::new(0.0, 0.0); 2]),
            switch_found: PerCart([PerAxis::new(false, false); 2]),
        }
    }

    /// As a robot powers up: each cart wherever it was left (drawn from
    /// `seed`, anywhere clear of the switches), its drivers counting from
    /// there, not referenced.
    pub fn boot_unreferenced(&mut self, config: &Config, seed: u64) {
        let axes = config.axes();
        let mut x = seed | 1;
        let mut draw = || {
            // xorshift64*: any spread will do, reproducibly.
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
        };
        for c in CartId::ALL {
            let mut at = PerAxis::new(0.0, 0.0);
            for a in Axis::ALL {
                let room = axes[a].half_stroke() - SWITCH_INSET[a] - 0.5;
                at[a] = (2.0 * draw() - 1.0) * room;
            }
            self.sim.place_cart(c, at.trans, at.rot);
            self.offset[c] = at;
            self.reference[c.index()] = reference::UNREFERENCED;
        }
    }

    /// Both grippers open at power-up, as a firmware restarted during an
    /// exchange leaves them (for tests).
    pub fn boot_with_grippers_open(&mut self) {
        for c in CartId::ALL {
            self.setpoint.carts[c].grip = GripCommand::Release;
            self.sim.set_gripper(c, GripCommand::Release, 0.0);
        }
        self.sim.set_exchange(true);
    }

    /// How cart `c` is referenced (`protocol::reference`).
    pub fn reference(&self, c: CartId) -> u8 {
        self.reference[c.index()]
    }

    pub fn state(&self) -> u8 {
        self.state
    }

    pub fn watchdog_trips(&self) -> u16 {
        self.watchdog_trips
    }

    pub fn sim(&self) -> &SimRobot {
        &self.sim
    }

    /// Every axis to rest, grippers as commanded last.
    /// A restart (brown-out, reset button): the firmware comes back
    /// disarmed with a new boot id and its clock from zero. The mechanism
    /// stays where it was; the axes hold and the valves keep their state.
    pub fn restart(&mut self, boot_id: u32, now_s: f64) {
        self.boot_id = boot_id;
        self.state = state::DISARMED;
        self.applied_seq = 0;
        self.watchdog_trips = 0;
        self.decoder = Decoder::new();
        self.booted_at_s = now_s;
        self.hold();
    }

    fn hold(&mut self) {
        for c in CartId::ALL {
            self.setpoint.carts[c] = CartSetpoint::rest(self.setpoint.carts[c].grip);
        }
    }

    /// Bytes from the host at firmware time `now_s`; returns bytes to send.
    pub fn receive(&mut self, bytes: &[u8], now_s: f64) -> Vec<u8> {
        let mut messages = Vec::new();
        self.decoder.feed(bytes, |m| messages.push(m));
        let mut out = Vec::new();
        for m in messages {
            match m {
                Message::Hello { host_nonce, .. } => out.extend(
                    Message::HelloReply {
                        protocol_version: self.protocol_version,
                        fingerprint: self.fingerprint,
                        host_nonce,
                        firmware_version: [0, 2, 0, 0],
                        boot_id: self.boot_id,
                        cycle_ms: self.cycle_ms,
                        parameters: match self.lie {
                            Some(Lie::Parameters) => RobotParameters {
                                stroke_mm: f32::NAN,
                                ..self.parameters
                            },
                            _ => self.parameters,
                        },
                    }
                    .frame(),
                ),
                Message::Arm { seq } => {
                    self.state = state::ARMED;
                    self.applied_seq = seq.wrapping_sub(1);
                    self.valid_until_s = now_s;
                    self.watchdog_at_s = now_s + WATCHDOG_S;
                }
                Message::Setpoint {
                    seq,
                    ttl_ms,
                    enable,
                    carts,
                } => {
                    if self.state != state::ARMED || seq <= self.applied_seq {
                        continue;
                    }
                    self.applied_seq = seq;
                    self.valid_until_s = now_s + WATCHDOG_S.min(ttl_ms as f64 / 1000.0);
                    self.watchdog_at_s = now_s + WATCHDOG_S;
                    if enable {
                        for c in CartId::ALL {
                            self.setpoint.carts[c] = wire_to_cart(&carts[c.index()]);
                        }
                    } else {
                        // To rest, grips as they were commanded (an
                        // enable=0 setpoint's grip fields are ignored), and
                        // nothing more applies until an arm.
                        self.hold();
                        self.state = state::DISARMED;
                    }
                }
                Message::Reference { cart } => {
                    // Only armed, only a released cart told to stay so,
                    // one cart at a time: referencing moves the cart over
                    // its stroke, which it must not do holding anything.
                    let Some(&c) = CartId::ALL.get(usize::from(cart)) else {
                        continue;
                    };
                    let released = self.sim.telemetry().carts[c].grip == GripState::Released
                        && self.setpoint.carts[c].grip == GripCommand::Release;
                    let busy = self.reference.contains(&reference::REFERENCING);
                    if self.state == state::ARMED && released && !busy {
                        self.reference[c.index()] = reference::REFERENCING;
                        self.switch_found[c] = PerAxis::new(false, false);
                    }
                }
                // A firmware ignores what only it sends.
                Message::HelloReply { .. } | Message::Telemetry { .. } => {}
            }
        }
        out
    }

    /// What the carts do this cycle: the setpoint in force, except that an
    /// unreferenced cart's axes hold (no motion before referencing; its
    /// gripper still obeys), and a referencing cart follows its procedure,
    /// its gripper released: each axis to its rear limit switch at the
    /// homing speed, where its count is set to the switch's place; then
    /// home, the centre. A setpoint that expired pauses it.
    fn acting(&mut self, expired: bool) -> Setpoint {
        let mut acting = self.setpoint;
        let physical = self.sim.telemetry();
        for c in CartId::ALL {
            match self.reference[c.index()] {
                reference::REFERENCED => {}
                reference::UNREFERENCED => {
                    acting.carts[c].axes =
                        PerAxis::new(AxisCommand::Velocity(0.0), AxisCommand::Velocity(0.0));
                }
                _ => {
                    acting.carts[c].grip = GripCommand::Release;
                    let axes = self.sim.params().axes;
                    for a in Axis::ALL {
                        let switch = -(axes[a].half_stroke() - SWITCH_INSET[a]);
                        if !self.switch_found[c][a] && physical.carts[c].axes[a].position <= switch
                        {
                            // The switch closes: the count is set to where it is.
                            self.switch_found[c][a] = true;
                            self.offset[c][a] = 0.0;
                        }
                    }
                    let found = self.switch_found[c];
                    for a in Axis::ALL {
                        acting.carts[c].axes[a] = if expired {
                            AxisCommand::Velocity(0.0)
                        } else if !found[a] {
                            AxisCommand::Velocity(-HOMING_SPEED[a])
                        } else if found.trans && found.rot {
                            AxisCommand::Position(0.0)
                        } else {
                            AxisCommand::Velocity(0.0)
                        };
                    }
                    let home = Axis::ALL.iter().all(|&a| {
                        let s = physical.carts[c].axes[a];
                        s.position == 0.0 && s.velocity == 0.0
                    });
                    if found.trans && found.rot && home {
                        self.reference[c.index()] = reference::REFERENCED;
                    }
                }
            }
        }
        acting
    }

    /// Its motors accelerate and brake only at `fraction` of what it reports
    /// (a heavier load, a tired motor: fault injection). The console plans
    /// its braking for the reported figure, so carts overshoot.
    pub fn weaken_acceleration(&mut self, config: &Config, fraction: f64) {
        let mut weak = config.clone();
        weak.translation.acceleration_mm_s2 *= fraction;
        weak.rotation.acceleration_deg_s2 *= fraction;
        self.sim = SimRobot::from_config(&weak);
    }

    /// Fault events of its simulated robot since the last call, as text.
    pub fn take_faults(&mut self) -> Vec<String> {
        self.sim.faults_since(&mut self.faults_seen)
    }

    /// Advances the robot to `now_s`, runs the watchdog and returns the
    /// telemetry frame of this cycle.
    pub fn tick(&mut self, now_s: f64) -> Vec<u8> {
        if self.state == state::ARMED && now_s > self.watchdog_at_s {
            self.state = state::WATCHDOG;
            self.watchdog_trips = self.watchdog_trips.saturating_add(1);
        }
        // A stop ends a referencing unfinished: that cart is not referenced.
        if self.state != state::ARMED {
            for r in &mut self.reference {
                if *r == reference::REFERENCING {
                    *r = reference::UNREFERENCED;
                }
            }
        }
        // A setpoint past its ttl: brake, grips kept; the next one resumes.
        let expired = self.state != state::ARMED || now_s > self.valid_until_s;
        if expired {
            self.hold();
        }
        // Both grippers told to open only happens in an exchange.
        let both_open = CartId::ALL
            .iter()
            .all(|&c| self.setpoint.carts[c].grip == GripCommand::Release);
        self.sim.set_exchange(both_open);
        let dt = now_s - self.time_s;
        if dt > 0.0 {
            let acting = self.acting(expired);
            self.sim.step(&acting, dt.min(0.1));
            self.time_s = now_s;
        }
        let t = self.sim.telemetry();
        let cart = |c: CartId| {
            let s = t.carts[c];
            WireCartTelemetry {
                // As its drivers count.
                trans_mm: (s.axes.trans.position - self.offset[c].trans) as f32,
                trans_mm_s: s.axes.trans.velocity as f32,
                rot_deg: (s.axes.rot.position - self.offset[c].rot) as f32,
                rot_deg_s: s.axes.rot.velocity as f32,
                grip: grip_code(s.grip),
                // As a Tic does: safe start holds its motor until the
                // "Exit safe start" an arm sends.
                driver_errors: if self.state == state::ARMED {
                    0
                } else {
                    super::serial::TIC_SAFE_START_VIOLATION
                },
                reference: self.reference[c.index()],
            }
        };
        let mut carts = [cart(CartId::A), cart(CartId::B)];
        let mut fw_state = self.state;
        match self.lie {
            Some(Lie::Nan) => carts[0].trans_mm = f32::NAN,
            Some(Lie::DriverError) => carts[0].driver_errors |= 1 << 2,
            Some(Lie::State) => fw_state = 7,
            Some(Lie::Grip) => carts[1].grip = 9,
            Some(Lie::Parameters) | None => {}
        }
        Message::Telemetry {
            applied_seq: self.applied_seq,
            firmware_time_ms: ((now_s - self.booted_at_s).max(0.0) * 1000.0).round() as u32,
            carts,
            state: fw_state,
            watchdog_trips: self.watchdog_trips,
            bad_frames: self.decoder.bad_frames.min(u16::MAX as u64) as u16,
        }
        .frame()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::WireAxis;

    fn setpoint(seq: u32, v_mm_s: f32) -> Vec<u8> {
        setpoint_grips(seq, v_mm_s, [true, true])
    }

    fn setpoint_grips(seq: u32, v_mm_s: f32, clamp: [bool; 2]) -> Vec<u8> {
        let cart = |clamp| WireCart {
            trans: WireAxis {
                position_mode: false,
                value: v_mm_s,
            },
            rot: WireAxis {
                position_mode: false,
                value: 0.0,
            },
            clamp,
        };
        Message::Setpoint {
            seq,
            ttl_ms: 50,
            enable: true,
            carts: [cart(clamp[0]), cart(clamp[1])],
        }
        .frame()
    }

    /// The message a frame holds.
    fn telemetry(frame: &[u8]) -> Message {
        let mut out = None;
        Decoder::new().feed(frame, |m| out = Some(m));
        out.expect("a telemetry frame")
    }

    #[test]
    fn disarmed_it_ignores_setpoints() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&setpoint(1, 5.0), 0.0);
        fw.tick(0.1);
        assert_eq!(
            fw.sim().telemetry().carts[CartId::A].axes.trans.position,
            0.0
        );
        assert_eq!(fw.state(), state::DISARMED);
    }

    /// The watchdog at its figure: armed 49 ms after the last setpoint,
    /// tripped at 51 ms; the axes stopped and each gripper as it was (cart A
    /// clamped, cart B released), latched until an arm.
    #[test]
    fn without_setpoints_its_watchdog_stops_the_axes_keeps_the_grips_and_latches() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&Message::Arm { seq: 1 }.frame(), 0.0);
        let mut t = 0.0;
        let mut seq = 1;
        while t < 0.3 {
            fw.receive(&setpoint_grips(seq, 10.0, [true, false]), t);
            fw.tick(t);
            seq += 1;
            t += 0.005;
        }
        assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.velocity > 9.0);
        // The host falls silent after its last setpoint.
        let last = t - 0.005;
        fw.tick(last + WATCHDOG_S - 0.001);
        assert_eq!(fw.state(), state::ARMED, "tripped before {WATCHDOG_S} s");
        fw.tick(last + WATCHDOG_S + 0.001);
        assert_eq!(
            fw.state(),
            state::WATCHDOG,
            "not tripped after {WATCHDOG_S} s"
        );
        t = last + WATCHDOG_S + 0.001;
        while t < last + 0.3 {
            fw.tick(t);
            t += 0.005;
        }
        assert_eq!(fw.watchdog_trips(), 1);
        let tel = fw.sim().telemetry();
        assert_eq!(tel.carts[CartId::A].axes.trans.velocity, 0.0);
        assert_eq!(tel.carts[CartId::A].grip, GripState::Clamped);
        assert_eq!(tel.carts[CartId::B].grip, GripState::Released);
        // Latched: new setpoints are ignored until an arm.
        let p = tel.carts[CartId::A].axes.trans.position;
        fw.receive(&setpoint(seq, 10.0), t);
        fw.tick(t + 0.01);
        assert_eq!(fw.sim().telemetry().carts[CartId::A].axes.trans.position, p);
        match telemetry(&fw.tick(t + 0.02)) {
            Message::Telemetry {
                state: s,
                watchdog_trips,
                ..
            } => {
                assert_eq!(s, state::WATCHDOG);
                assert_eq!(watchdog_trips, 1);
            }
            other => panic!("{other:?}"),
        }
        fw.receive(&Message::Arm { seq: seq + 1 }.frame(), t + 0.03);
        fw.receive(&setpoint(seq + 1, 10.0), t + 0.03);
        fw.tick(t + 0.06);
        assert_eq!(fw.state(), state::ARMED);
        assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.position > p);
    }

    /// enable = 0: the axes brake to rest, the setpoint's grip fields are
    /// ignored and the firmware disarms: nothing applies until an arm.
    #[test]
    fn a_disabled_setpoint_brakes_and_keeps_the_grips() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&Message::Arm { seq: 1 }.frame(), 0.0);
        let mut t = 0.0;
        for seq in 1..=40 {
            fw.receive(&setpoint_grips(seq, 5.0, [true, false]), t);
            fw.tick(t);
            t += 0.005;
        }
        let moving = fw.sim().telemetry().carts[CartId::A].axes.trans.velocity;
        assert!(moving > 4.0, "{moving}");
        // Sent every period, as the host does, asking to open A and move.
        for seq in 41..=80 {
            let mut disabled = telemetry(&setpoint_grips(seq, 5.0, [false, true]));
            if let Message::Setpoint { enable, .. } = &mut disabled {
                *enable = false;
            }
            fw.receive(&disabled.frame(), t);
            fw.tick(t);
            t += 0.005;
        }
        let tel = fw.sim().telemetry();
        assert_eq!(tel.carts[CartId::A].axes.trans.velocity, 0.0);
        assert_eq!(tel.carts[CartId::A].grip, GripState::Clamped);
        assert_eq!(tel.carts[CartId::B].grip, GripState::Released);
        assert_eq!(fw.state(), state::DISARMED);
        // Enabled setpoints move nothing until an arm; after one they do.
        for seq in 81..=100 {
            fw.receive(&setpoint_grips(seq, 5.0, [true, false]), t);
            fw.tick(t);
            t += 0.005;
        }
        assert_eq!(
            fw.sim().telemetry().carts[CartId::A].axes.trans.velocity,
            0.0
        );
        fw.receive(&Message::Arm { seq: 101 }.frame(), t);
        for seq in 101..=140 {
            fw.receive(&setpoint_grips(seq, 5.0, [true, false]), t);
            fw.tick(t);
            t += 0.005;
        }
        assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.velocity > 4.0);
    }

    #[test]
    fn old_and_repeated_setpoints_are_dropped() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&Message::Arm { seq: 5 }.frame(), 0.0);
        fw.receive(&setpoint(5, 10.0), 0.0);
        fw.receive(&setpoint(4, -10.0), 0.001);
        fw.receive(&setpoint(5, -10.0), 0.002);
        fw.tick(0.03);
        assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.velocity > 0.0);
    }
}
