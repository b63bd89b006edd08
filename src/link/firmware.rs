//! The robot's firmware, simulated: the firmware's own logic (the
//! `roboevi-firmware` crate, the code a board runs) on simulated Tic
//! drivers and valves that move the simulator's carts. Pure, with time
//! passed in: `roboevi firmware-sim` runs it on a pseudo-terminal in real
//! time, tests run it directly.

use crate::config::Config;
use crate::protocol::tic_error;
use crate::protocol::{Decoder, GripperTimes, Message, RobotParameters};
use crate::robot::{
    Axis, AxisCommand, CartId, CartSetpoint, GripCommand, PerAxis, PerCart, Setpoint,
};
use crate::sim::SimRobot;
use roboevi_firmware::machine::{FLAG_HOMING_ACTIVE, FLAG_POSITION_UNCERTAIN};
use roboevi_firmware::{DriverCommand, Firmware, Identity, Readings, TicReading};

pub use crate::protocol::WATCHDOG_S;

/// Referencing: each simulated Tic homes towards the rear end of its
/// stroke at this speed (mm/s, deg/s; the Tics' "homing speed towards"
/// setting) until its limit switch closes.
pub const HOMING_SPEED: PerAxis<f64> = PerAxis::new(5.0, 10.0);

/// The limit switches close this far inside the rear hard end (mm, deg):
/// the firmware's own figure.
pub const SWITCH_INSET: PerAxis<f64> = PerAxis::new(
    roboevi_firmware::machine::SWITCH_INSET[0] as f64,
    roboevi_firmware::machine::SWITCH_INSET[1] as f64,
);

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

/// One simulated Tic: its count, flags and what it was last told. The
/// cart's real position is the simulator's.
#[derive(Clone, Copy, Debug)]
struct SimTic {
    /// Where the axis really is minus where the Tic counts it (mm, deg).
    offset: f64,
    uncertain: bool,
    safe_start: bool,
    /// Homing: towards the switch (false) or settling on it (true).
    homing: Option<bool>,
    command: AxisCommand,
    /// Its command timeout tripped: no command for `TIC_COMMAND_TIMEOUT_S`.
    timed_out: bool,
}

impl SimTic {
    fn new() -> Self {
        SimTic {
            offset: 0.0,
            uncertain: false,
            safe_start: true,
            homing: None,
            command: AxisCommand::Velocity(0.0),
            timed_out: false,
        }
    }
}

/// The Tics' "command timeout" setting (`firmware/README.md`): a Tic that
/// hears nothing for this long stops its motor (decelerating) and reports
/// error bit 6, the second watchdog behind the firmware's own.
pub const TIC_COMMAND_TIMEOUT_S: f64 = 0.1;

pub struct FirmwareSim {
    sim: SimRobot,
    firmware: Firmware,
    pub(crate) parameters: RobotParameters,
    pub boot_id: u32,
    /// What it reports in hello_reply (a test can make it differ).
    pub fingerprint: u32,
    pub protocol_version: u16,
    /// Its cycle, ms: telemetry is sent once a cycle (told in hello_reply).
    pub cycle_ms: u16,
    /// `[cart][axis]`.
    tics: [[SimTic; 2]; 2],
    /// Per cart: its valve clamps (as the firmware last drove it).
    valves: [bool; 2],
    /// Booted with both grippers open (during an exchange) and neither
    /// closed since.
    booted_open: bool,
    time_s: f64,
    /// Console-clock time of the last boot: the firmware's clock counts from it.
    booted_at_s: f64,
    /// Untrue telemetry it sends (fault injection).
    pub lie: Option<Lie>,
    /// Per cart: its limit switches never close (fault injection).
    broken_switches: [bool; 2],
    /// It has a pressure sensor on the grippers' air supply (said in the
    /// handshake).
    pub air_sensor: bool,
    /// The air supply is up (fault injection takes it down).
    air: bool,
    faults_seen: usize,
}

fn us(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e6).round() as u64
}

impl FirmwareSim {
    pub fn new(config: &Config, boot_id: u32) -> Self {
        let t = &config.translation;
        let r = &config.rotation;
        let parameters = RobotParameters {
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
        };
        let id = Identity::roboevi(parameters);
        // Drivers that kept power since they last homed: each counts from
        // its switch, 0 there, as a Tic's homing leaves it.
        let mut tics = [[SimTic::new(); 2]; 2];
        for cart in &mut tics {
            for (a, tic) in Axis::ALL.iter().zip(cart.iter_mut()) {
                tic.offset = -(config.axes()[*a].half_stroke() - SWITCH_INSET[*a]);
            }
        }
        FirmwareSim {
            lie: None,
            broken_switches: [false; 2],
            air_sensor: true,
            air: true,
            faults_seen: 0,
            sim: SimRobot::from_config(config),
            firmware: Firmware::boot(id, boot_id, 0),
            parameters,
            boot_id,
            fingerprint: id.fingerprint,
            protocol_version: id.protocol_version,
            cycle_ms: id.cycle_ms,
            tics,
            valves: [true; 2],
            booted_open: false,
            time_s: 0.0,
            booted_at_s: 0.0,
        }
    }

    /// The firmware's identity as this simulator's fields say (a test or a
    /// fault flag may have changed them since boot).
    fn sync_identity(&mut self) {
        let mut id = Identity::roboevi(self.parameters);
        id.fingerprint = self.fingerprint;
        id.protocol_version = self.protocol_version;
        id.cycle_ms = self.cycle_ms;
        id.air_sensor = self.air_sensor;
        if *self.firmware.identity() != id {
            self.firmware.set_identity(id);
        }
    }

    /// As a robot powers up: each cart wherever it was left (drawn from
    /// `seed`, anywhere clear of the switches), its drivers counting from
    /// there, their positions uncertain: not referenced.
    pub fn boot_unreferenced(&mut self, config: &Config, seed: u64) {
        use rand::{RngExt, SeedableRng};
        let axes = config.axes();
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        for c in CartId::ALL {
            let mut at = PerAxis::new(0.0, 0.0);
            for a in Axis::ALL {
                let room = axes[a].half_stroke() - SWITCH_INSET[a] - 0.5;
                at[a] = rng.random_range(-room..room);
                let tic = &mut self.tics[c.index()][a.index()];
                tic.offset = at[a];
                tic.uncertain = true;
            }
            self.sim.place_cart(c, at.trans, at.rot);
        }
        self.reboot(self.boot_id, self.booted_at_s, None);
    }

    /// Both grippers open at power-up, as a firmware restarted during an
    /// exchange leaves them (for tests).
    pub fn boot_with_grippers_open(&mut self) {
        for c in CartId::ALL {
            self.sim.set_gripper(c, GripCommand::Release, 0.0);
        }
        self.sim.set_exchange(true);
        self.reboot(self.boot_id, self.booted_at_s, Some([false, false]));
        self.valves = [false, false];
        self.booted_open = true;
    }

    fn reboot(&mut self, boot_id: u32, now_s: f64, valves: Option<[bool; 2]>) {
        self.sync_identity();
        let id = *self.firmware.identity();
        let at = us(now_s);
        self.firmware = match valves {
            Some(v) => Firmware::boot_with_valves(id, boot_id, at, v),
            None => Firmware::boot(id, boot_id, at),
        };
        self.boot_id = boot_id;
        self.booted_at_s = now_s;
    }

    /// How cart `c` is referenced (`protocol::reference`).
    pub fn reference(&self, c: CartId) -> u8 {
        self.firmware.reference(c.index())
    }

    pub fn state(&self) -> u8 {
        self.firmware.state()
    }

    pub fn watchdog_trips(&self) -> u16 {
        self.firmware.watchdog_trips()
    }

    /// Setpoints refused since boot, and why the last was.
    pub fn refused(&self) -> (u16, u8) {
        self.firmware.refused()
    }

    pub fn sim(&self) -> &SimRobot {
        &self.sim
    }

    /// A restart (brown-out, reset button): the firmware comes back
    /// disarmed with a new boot id and its clock from zero. The mechanism
    /// stays where it was; the drivers keep power (and their counts), the
    /// valves keep their state.
    pub fn restart(&mut self, boot_id: u32, now_s: f64) {
        let valves = self.firmware.valves();
        self.reboot(boot_id, now_s, Some(valves));
        for tic in self.tics.iter_mut().flatten() {
            // Its motor holds: a firmware that restarts sends nothing.
            tic.command = AxisCommand::Velocity(0.0);
            tic.homing = None;
        }
    }

    /// Bytes from the host at firmware time `now_s`; returns bytes to send.
    pub fn receive(&mut self, bytes: &[u8], now_s: f64) -> Vec<u8> {
        self.sync_identity();
        let mut out = Vec::new();
        let lie = self.lie;
        let armed = self.firmware.receive(bytes, us(now_s), |frame| match lie {
            Some(lie) => out.extend(lie_in(frame, lie)),
            None => out.extend_from_slice(frame),
        });
        if armed {
            for tic in self.tics.iter_mut().flatten() {
                tic.safe_start = false;
            }
        }
        out
    }

    /// The grippers' air supply goes down or comes back (fault injection: a
    /// hose off, the compressor stopped): the membranes follow it, and the
    /// firmware's sensor reads it.
    pub fn set_air_supply(&mut self, on: bool) {
        self.air = on;
        self.sim.set_air_supply(on);
    }

    /// A frame its port could not take at once was dropped: telemetry
    /// counts it (`unsent_frames`).
    pub fn frame_unsent(&mut self) {
        self.firmware.frame_unsent();
    }

    /// Cart `c`'s driver of axis `a` resets (a brown-out of its logic
    /// supply, an ESD reset): its count starts from 0 where the axis
    /// stands, its position uncertain (fault injection).
    pub fn reset_driver(&mut self, c: CartId, a: Axis) {
        let at = self.sim.telemetry().carts[c].axes[a].position;
        let tic = &mut self.tics[c.index()][a.index()];
        tic.offset = at;
        tic.uncertain = true;
    }

    /// Cart `c`'s limit switches never close (broken, unplugged): its
    /// homing runs until the firmware's limits stop it (fault injection).
    pub fn break_switches(&mut self, c: CartId) {
        self.broken_switches[c.index()] = true;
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

    /// What the four Tics report now.
    fn readings(&self) -> Readings {
        let t = self.sim.telemetry();
        let id = *self.firmware.identity();
        let mut r: Readings = [[None; 2]; 2];
        for c in CartId::ALL {
            for a in Axis::ALL {
                let u = id.units(a.index());
                let tic = &self.tics[c.index()][a.index()];
                let s = t.carts[c].axes[a];
                let mut flags = 0;
                if tic.uncertain {
                    flags |= FLAG_POSITION_UNCERTAIN;
                }
                if tic.homing.is_some() {
                    flags |= FLAG_HOMING_ACTIVE;
                }
                r[c.index()][a.index()] = Some(TicReading {
                    position: u.steps((s.position - tic.offset) as f32),
                    velocity: u.speed(s.velocity as f32),
                    error_status: if tic.safe_start {
                        tic_error::SAFE_START_VIOLATION
                    } else {
                        0
                    } | if tic.timed_out {
                        tic_error::COMMAND_TIMEOUT
                    } else {
                        0
                    },
                    misc_flags: flags,
                });
            }
        }
        r
    }

    /// What each Tic makes of its command, as the simulator's axis command.
    fn drive_tics(&mut self, drivers: &[[DriverCommand; 2]; 2]) {
        let t = self.sim.telemetry();
        let id = *self.firmware.identity();
        for c in CartId::ALL {
            for a in Axis::ALL {
                let u = id.units(a.index());
                let k = f64::from(u.microsteps);
                let at = t.carts[c].axes[a];
                let switch = if self.broken_switches[c.index()] {
                    f64::NEG_INFINITY
                } else {
                    -(self.sim.params().axes[a].half_stroke() - SWITCH_INSET[a])
                };
                let tic = &mut self.tics[c.index()][a.index()];
                let cmd = drivers[c.index()][a.index()];
                // Every cycle ends with "Reset command timeout".
                tic.timed_out = false;
                if !matches!(cmd, DriverCommand::Homing) {
                    tic.homing = None;
                }
                tic.command = match cmd {
                    DriverCommand::Velocity(v) => AxisCommand::Velocity(f64::from(v) / (k * 1e4)),
                    DriverCommand::Position(x) => {
                        AxisCommand::Position(f64::from(x) / k + tic.offset)
                    }
                    DriverCommand::Halt => {
                        // "Halt and hold": stops, and the count is uncertain.
                        tic.uncertain = true;
                        AxisCommand::Velocity(0.0)
                    }
                    DriverCommand::GoHomeReverse => {
                        tic.homing = Some(false);
                        AxisCommand::Velocity(-HOMING_SPEED[a])
                    }
                    DriverCommand::Homing => match tic.homing {
                        // Towards the switch until it closes, then back onto
                        // it; at rest there the count is 0 and certain.
                        Some(false) if at.position <= switch => {
                            tic.homing = Some(true);
                            AxisCommand::Position(switch)
                        }
                        Some(true) if at.position == switch && at.velocity == 0.0 => {
                            tic.homing = None;
                            tic.offset = switch;
                            tic.uncertain = false;
                            AxisCommand::Velocity(0.0)
                        }
                        _ => tic.command,
                    },
                };
                // Safe start: a Tic that was not told to exit it holds.
                if tic.safe_start {
                    tic.command = AxisCommand::Velocity(0.0);
                }
            }
        }
    }

    /// Advances the robot to `now_s` on what its drivers and valves were
    /// told, runs the firmware's cycle and returns its telemetry frame.
    pub fn tick(&mut self, now_s: f64) -> Vec<u8> {
        self.sync_identity();
        self.advance(now_s);
        let readings = self.readings();
        if self.air_sensor {
            self.firmware.air_supply(self.air);
        }
        let out = self.firmware.cycle(us(now_s), &readings);
        self.drive_tics(&out.drivers);
        self.valves = out.clamp;
        match self.lie {
            None => out.telemetry.to_vec(),
            Some(lie) => lie_in(&out.telemetry, lie),
        }
    }

    /// Advances the robot to `now_s` on what its drivers and valves were
    /// told, without a firmware cycle (the robot between two cycles: its
    /// true state at any time).
    pub fn advance(&mut self, now_s: f64) {
        let dt = now_s - self.time_s;
        // Below a nanosecond is rounding (a cycle due at the time just
        // reached), not time: a step that short would take the rounding
        // of positions for velocities.
        if dt > 1e-9 {
            // The instrument is free when the host says so (the exchange
            // bit of the setpoint in force), or after a boot with both
            // grippers open until one closes.
            if self.valves.iter().any(|&v| v) {
                self.booted_open = false;
            }
            self.sim
                .set_exchange(self.firmware.exchange() || self.booted_open);
            // The Tics act on their last command until their own command
            // timeout; a firmware that stalled longer finds them stopped.
            let live = dt.min(TIC_COMMAND_TIMEOUT_S);
            self.sim.step(&self.tics_setpoint(), live);
            if dt > live {
                for tic in self.tics.iter_mut().flatten() {
                    tic.command = AxisCommand::Velocity(0.0);
                    tic.homing = None;
                    tic.timed_out = true;
                }
                // Braking to rest takes well under a second.
                self.sim.step(&self.tics_setpoint(), (dt - live).min(1.0));
            }
            self.time_s = now_s;
        }
    }

    /// What the Tics and valves are doing, as a setpoint of the simulator.
    fn tics_setpoint(&self) -> Setpoint {
        Setpoint {
            carts: PerCart(CartId::ALL.map(|c| {
                let tics = &self.tics[c.index()];
                CartSetpoint {
                    axes: PerAxis::new(tics[0].command, tics[1].command),
                    grip: self.valve(c),
                }
            })),
        }
    }

    fn valve(&self, c: CartId) -> GripCommand {
        if self.valves[c.index()] {
            GripCommand::Clamp
        } else {
            GripCommand::Release
        }
    }
}

/// A frame the firmware sent, made untrue as `lie` says (the firmware
/// itself stays truthful: the lie is told on the way out).
fn lie_in(frame: &[u8], lie: Lie) -> Vec<u8> {
    let mut m = None;
    Decoder::new().feed(frame, |x| m = Some(x));
    match (&mut m, lie) {
        (Some(Message::Telemetry { carts, .. }), Lie::Nan) => carts[0].trans_mm = f32::NAN,
        (Some(Message::Telemetry { carts, .. }), Lie::DriverError) => {
            carts[0].driver_errors |= tic_error::LOW_VIN
        }
        (Some(Message::Telemetry { state, .. }), Lie::State) => *state = 7,
        (Some(Message::Telemetry { carts, .. }), Lie::Grip) => carts[1].grip = 9,
        (Some(Message::HelloReply { parameters, .. }), Lie::Parameters) => {
            parameters.stroke_mm = f32::NAN
        }
        _ => return frame.to_vec(),
    }
    m.map_or_else(|| frame.to_vec(), |m| m.frame())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{WireAxis, WireCart, state};
    use crate::robot::GripState;

    /// The built-in configuration's instrument limits, told at each arm.
    const LIMITS: [f32; 2] = [19.0, 52.0];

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
            exchange: false,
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

    /// The roboEVI parameters a firmware build is given are the
    /// console's built-in configuration: the two cannot drift apart.
    #[test]
    fn the_firmware_crates_roboevi_is_the_built_in_configuration() {
        let fw = FirmwareSim::new(&Config::default(), 7);
        assert_eq!(fw.parameters, roboevi_firmware::ROBOEVI);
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
        fw.receive(&crate::link::serial::arm_message(1, LIMITS).frame(), 0.0);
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
        fw.receive(
            &crate::link::serial::arm_message(seq + 1, LIMITS).frame(),
            t + 0.03,
        );
        fw.receive(&setpoint(seq + 1, 10.0), t + 0.03);
        // Applied at the next cycle, moving from there on.
        fw.tick(t + 0.035);
        fw.tick(t + 0.06);
        assert_eq!(fw.state(), state::ARMED);
        assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.position > p);
    }

    /// enable = 0: the axes brake to rest, the setpoint's grip fields are
    /// ignored and the firmware disarms: nothing applies until an arm.
    #[test]
    fn a_disabled_setpoint_brakes_and_keeps_the_grips() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&crate::link::serial::arm_message(1, LIMITS).frame(), 0.0);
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
        fw.receive(&crate::link::serial::arm_message(101, LIMITS).frame(), t);
        for seq in 101..=140 {
            fw.receive(&setpoint_grips(seq, 5.0, [true, false]), t);
            fw.tick(t);
            t += 0.005;
        }
        assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.velocity > 4.0);
    }

    /// A firmware that stops cycling altogether (hung, not restarted): the
    /// Tics' own command timeout stops the motors 100 ms after the last
    /// command, grips as they were, and each reports error bit 6.
    #[test]
    fn a_firmware_that_hangs_is_stopped_by_the_tics_command_timeout() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&crate::link::serial::arm_message(1, LIMITS).frame(), 0.0);
        let mut t = 0.0;
        for seq in 1..=60 {
            fw.receive(&setpoint_grips(seq, 10.0, [true, false]), t);
            fw.tick(t);
            t += 0.005;
        }
        let before = fw.sim().telemetry().carts[CartId::A].axes.trans;
        assert!(before.velocity > 9.9, "{before:?}");
        let last = t - 0.005;
        // Half a second without a cycle.
        let frame = fw.tick(last + 0.5);
        let after = fw.sim().telemetry().carts[CartId::A];
        assert_eq!(after.axes.trans.velocity, 0.0);
        // 100 ms at 10 mm/s, then braking from it at 1000 mm/s^2.
        let most = 10.0 * TIC_COMMAND_TIMEOUT_S + 10.0 * 10.0 / 2000.0;
        let went = after.axes.trans.position - before.position;
        assert!(went <= most + 1e-6, "{went} mm, at most {most}");
        assert!(went > 0.9 * most, "{went} mm: stopped before its timeout");
        assert_eq!(after.grip, GripState::Clamped);
        assert_eq!(
            fw.sim().telemetry().carts[CartId::B].grip,
            GripState::Released
        );
        match telemetry(&frame) {
            Message::Telemetry { carts, .. } => {
                for c in carts {
                    assert_eq!(
                        c.driver_errors & tic_error::COMMAND_TIMEOUT,
                        tic_error::COMMAND_TIMEOUT
                    );
                }
            }
            other => panic!("{other:?}"),
        }
        // The next cycle's commands reset it.
        match telemetry(&fw.tick(last + 0.505)) {
            Message::Telemetry { carts, .. } => assert_eq!(carts[0].driver_errors, 0),
            other => panic!("{other:?}"),
        }
    }

    /// The instrument is free only while the host's setpoints carry the
    /// exchange bit: both grippers open without it is the simulated robot's
    /// fault (the firmware refuses to open the second gripper without it).
    #[test]
    fn both_grippers_open_is_an_exchange_only_when_the_host_says_so() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&crate::link::serial::arm_message(1, LIMITS).frame(), 0.0);
        // (next seq, time)
        let mut at = (1u32, 0.0f64);
        let run = |fw: &mut FirmwareSim, at: &mut (u32, f64), clamp, exchange, cycles| {
            for _ in 0..cycles {
                let mut m = telemetry(&setpoint_grips(at.0, 0.0, clamp));
                if let Message::Setpoint { exchange: x, .. } = &mut m {
                    *x = exchange;
                }
                fw.receive(&m.frame(), at.1);
                fw.tick(at.1);
                *at = (at.0 + 1, at.1 + 0.005);
            }
        };
        run(&mut fw, &mut at, [true, false], false, 20);
        run(&mut fw, &mut at, [false, false], false, 20);
        // Refused until the watchdog, unfed, trips 50 ms on.
        assert_eq!(fw.refused(), (11, crate::protocol::refusal::LAST_GRIP));
        assert_eq!(fw.state(), state::WATCHDOG);
        assert_eq!(
            fw.sim().telemetry().carts[CartId::A].grip,
            GripState::Clamped
        );
        fw.receive(
            &crate::link::serial::arm_message(at.0, LIMITS).frame(),
            at.1,
        );
        run(&mut fw, &mut at, [false, false], true, 20);
        assert_eq!(
            fw.sim().telemetry().carts[CartId::A].grip,
            GripState::Released
        );
        assert!(fw.sim().faults().is_empty(), "{:?}", fw.sim().faults());
        // Without the bit, both open is refused: the instrument is free only
        // as long as the host says so.
        run(&mut fw, &mut at, [false, false], false, 2);
        assert_eq!(fw.refused(), (13, crate::protocol::refusal::NO_GRIP));
        assert!(fw.sim().faults().is_empty(), "{:?}", fw.sim().faults());
    }

    #[test]
    fn old_and_repeated_setpoints_are_dropped() {
        let mut fw = FirmwareSim::new(&Config::default(), 7);
        fw.receive(&crate::link::serial::arm_message(5, LIMITS).frame(), 0.0);
        fw.receive(&setpoint(5, 10.0), 0.0);
        fw.receive(&setpoint(4, -10.0), 0.001);
        fw.receive(&setpoint(5, -10.0), 0.002);
        fw.tick(0.005);
        fw.tick(0.03);
        assert!(fw.sim().telemetry().carts[CartId::A].axes.trans.velocity > 0.0);
    }
}
