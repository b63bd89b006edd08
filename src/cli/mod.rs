//! Command line: what each subcommand takes and does.

pub mod bench;
mod check;
mod experiment;
mod limits;
pub mod serve;

use crate::config::{Config, ConfigError, StrategyName};
use crate::experiment::tracking::{self, Move, TrackingReport, TrackingSpec};
use crate::robot::Axis;
use clap::{Args, Parser, Subcommand};
use std::fmt;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "roboevi",
    version,
    about = "Operator console for the roboEVI endovascular robot",
    long_about = "Operator console for the roboEVI endovascular robot: two alternating \
carts push, pull and turn a guidewire or catheter. Without a subcommand it opens the \
console on the built-in simulated robot."
)]
pub struct Cli {
    /// Configuration file (TOML), read in place of the built-in one; keys it
    /// leaves out keep their built-in values
    #[arg(long, global = true, value_name = "PATH")]
    pub config: Option<PathBuf>,

    /// How the console detects key releases: ask the terminal (auto), or
    /// force release events (native) or the repeat timeout (repeat)
    #[arg(long, value_enum, default_value = "auto")]
    pub key_release: crate::console::terminal::KeyRelease,

    /// Drive the robot on this serial port (see `roboevi ports`) instead of
    /// the built-in simulator
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,

    /// Baud rate for --port (USB serial ignores it; 1200 is refused)
    #[arg(long, value_name = "N", default_value_t = 115_200)]
    pub baud: u32,

    /// Do not record the console session
    #[arg(long)]
    pub no_record: bool,

    /// Record console sessions into DIR (default: the user's data
    /// directory, roboevi/recordings)
    #[arg(long, value_name = "DIR", conflicts_with = "no_record")]
    pub record_dir: Option<PathBuf>,

    /// Open the console on a robot node (`roboevi serve`) at this endpoint
    /// (tcp/HOST:PORT) instead of driving a robot from this process
    #[arg(long, value_name = "ENDPOINT", conflicts_with = "port")]
    pub connect: Option<String>,

    /// With --connect: read-only (this console's E-STOP still stops the robot)
    #[arg(long, requires = "connect")]
    pub observe: bool,

    /// With --connect: this is the bedside console, which takes control
    /// from a remote one
    #[arg(long, requires = "connect", conflicts_with = "observe")]
    pub bedside: bool,

    /// With --connect: the robot's name on the node
    #[arg(long, value_name = "NAME", default_value = crate::remote::DEFAULT_ROBOT, requires = "connect")]
    pub robot: String,

    #[command(subcommand)]
    pub command: Option<Command>,
}

impl Cli {
    /// Where the console records, or None when told not to.
    pub fn record_dir(&self) -> Result<Option<PathBuf>, CliError> {
        if self.no_record {
            return Ok(None);
        }
        match &self.record_dir {
            Some(d) => Ok(Some(d.clone())),
            None => crate::record::default_dir()
                .map(Some)
                .map_err(CliError::Usage),
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Print the velocity bounds of the configured hardware
    Limits {
        /// Print one JSON object
        #[arg(long)]
        json: bool,
    },
    /// Run the paper's motion-tracking protocol on the simulator, headless
    Sim(SimArgs),
    /// Print the configuration in force, as TOML
    Config,
    /// List serial ports a robot may be on
    Ports,
    /// Simulate the robot's firmware on a pseudo-terminal, for --port
    FirmwareSim(FirmwareSimArgs),
    /// Check that the firmware on a port keeps the protocol
    /// (assets/PROTOCOL.md), clause by clause: PASS or FAIL each, exit 1 on
    /// any FAIL. It moves the robot: no instrument may be loaded
    FirmwareCheck(check::FirmwareCheckArgs),
    /// Benchmarks on the simulator
    Bench {
        #[command(subcommand)]
        which: BenchCommand,
    },
    /// Play a recorded session back on the console screen (drives no robot)
    Replay(ReplayArgs),
    /// Write a recording's time series as CSV
    Export(ExportArgs),
    /// The paper's experiments: motion tracking, external measurements,
    /// navigation trials
    Experiment {
        #[command(subcommand)]
        which: ExperimentCommand,
    },
    /// Random operator sessions through the console's control loop on the
    /// simulator, in simulated time, every invariant checked at every
    /// simulator substep; exits 1 on any violation
    Soak(SoakArgs),
    /// The robot node: drive the robot (serial, or the simulator) for
    /// consoles that connect over the network (`roboevi --connect`)
    Serve(serve::ServeArgs),
}

#[derive(Args, Debug)]
pub struct SoakArgs {
    /// Simulated hours to run
    #[arg(long, default_value_t = 1.0, value_parser = positive)]
    pub sim_hours: f64,
    /// Seed of the random sessions (the same seed runs the same sessions)
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Print one JSON object
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The recording (.mcap)
    pub file: PathBuf,
    /// Playback speed, 0.1 to 64 (changed with + and - while playing)
    #[arg(long, default_value_t = 1.0, value_parser = positive)]
    pub speed: f64,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The recording (.mcap)
    pub file: PathBuf,
    /// Write the control time series here as CSV ("-" for stdout)
    #[arg(long, value_name = "OUT")]
    pub csv: PathBuf,
}

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Run the motion-tracking protocol and write the report folder
    Tracking(TrackingArgs),
    /// Align an external measurement (CSV) to a tracking recording and write
    /// the report folder from it
    Analyze(AnalyzeArgs),
    /// Summarise the navigation trials of recorded console sessions
    Trials(TrialsArgs),
}

/// Which axes a tracking run moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum AxesChoice {
    Both,
    Translation,
    Rotation,
}

#[derive(Args, Debug)]
pub struct TrackingArgs {
    /// Report folder (default: tracking-<start time> here); must be new or
    /// empty
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Translation velocities, comma-separated (default the paper's:
    /// -19,-15,-10,-5,5,10,15,19)
    #[arg(long, value_name = "MM_S,...", value_delimiter = ',', allow_hyphen_values = true, value_parser = finite)]
    pub trans_mm_s: Vec<f64>,
    /// Distance per translation step
    #[arg(long, value_name = "MM", default_value_t = 200.0, value_parser = positive)]
    pub distance_mm: f64,
    /// Rotation velocities, comma-separated (default the paper's:
    /// -52,-35,-20,-5,5,20,35,52)
    #[arg(long, value_name = "DEG_S,...", value_delimiter = ',', allow_hyphen_values = true, value_parser = finite)]
    pub rot_deg_s: Vec<f64>,
    /// Angle per rotation step
    #[arg(long, value_name = "DEG", default_value_t = 360.0, value_parser = positive)]
    pub angle_deg: f64,
    /// Runs of each velocity
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub repetitions: u32,
    /// Instrument profiles to run with, by name (default: every one)
    #[arg(long, value_name = "NAME")]
    pub instrument: Vec<String>,
    /// Axes to run
    #[arg(long, value_enum, default_value = "both")]
    pub axes: AxesChoice,
}

#[derive(Args, Debug)]
pub struct AnalyzeArgs {
    /// The recording of a tracking run (recording.mcap in its report folder)
    pub recording: PathBuf,
    /// Measurement CSV: a time_s column and depth_mm or angle_deg; once per
    /// axis measured
    #[arg(long, value_name = "FILE.csv", required = true)]
    pub measured: Vec<PathBuf>,
    /// Report folder (default: analysis-<start time> here); must be new or
    /// empty
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Analyse the steps the measurement covers and list the others, instead
    /// of refusing a measurement that misses part of a step
    #[arg(long)]
    pub partial: bool,
}

#[derive(Args, Debug)]
pub struct TrialsArgs {
    /// Recorded console sessions (.mcap)
    #[arg(required = true, value_name = "SESSION")]
    pub sessions: Vec<PathBuf>,
    /// Also write every trial as CSV
    #[arg(long, value_name = "OUT")]
    pub csv: Option<PathBuf>,
    /// Print one JSON object instead of the table
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct FirmwareSimArgs {
    /// Report this fingerprint instead of the right one (fault injection)
    #[arg(long, value_name = "HEX", value_parser = hex_u32)]
    pub fingerprint: Option<u32>,
    /// Report this protocol version instead of the right one (fault injection)
    #[arg(long, value_name = "N")]
    pub protocol_version: Option<u16>,
    /// Drop every Nth frame from the host (fault injection)
    #[arg(long, value_name = "N")]
    pub drop_every: Option<u32>,
    /// Stop answering this many seconds after the first hello, as if
    /// unplugged (fault injection; so do the other timed faults)
    #[arg(long, value_name = "S", value_parser = positive)]
    pub vanish_after_s: Option<f64>,
    /// Stop reading the host after this many seconds while still sending
    /// telemetry, so that the firmware's watchdog trips (fault injection)
    #[arg(long, value_name = "S", value_parser = positive)]
    pub stall_after_s: Option<f64>,
    /// Restart the firmware after this many seconds: new boot id, disarmed
    /// (fault injection)
    #[arg(long, value_name = "S", value_parser = positive)]
    pub reboot_after_s: Option<f64>,
    /// Lose the grippers' air supply after this many seconds: every
    /// membrane deflates, no gripper holds (fault injection)
    #[arg(long, value_name = "S", value_parser = positive)]
    pub air_loss_after_s: Option<f64>,
    /// With --air-loss-after-s: the air supply comes back after this many
    /// seconds (counted from the start)
    #[arg(long, value_name = "S", value_parser = positive, requires = "air_loss_after_s")]
    pub air_restore_after_s: Option<f64>,
    /// Flip one bit in every Nth telemetry frame (fault injection)
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub corrupt_every: Option<u32>,
    /// Send every Nth telemetry frame after the one that follows it (fault
    /// injection)
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(2..))]
    pub reorder_every: Option<u32>,
    /// Hold every telemetry frame this long before sending it (fault injection)
    #[arg(long, value_name = "MS", default_value_t = 0)]
    pub delay_ms: u64,
    /// Send telemetry that cannot be true (fault injection), from
    /// --lie-after-s on
    #[arg(long, value_name = "KIND")]
    pub lie: Option<crate::link::firmware::Lie>,
    /// The motors accelerate and brake at only this fraction of what the
    /// firmware reports (fault injection)
    #[arg(long, value_name = "F", value_parser = positive)]
    pub weak_acceleration: Option<f64>,
    /// When --lie starts, seconds after the first hello
    #[arg(long, value_name = "S", value_parser = positive)]
    pub lie_after_s: Option<f64>,
    /// Its cycle: telemetry every this many ms (the console takes 1 to 10)
    #[arg(long, value_name = "MS", default_value_t = 5, value_parser = clap::value_parser!(u16).range(1..=100))]
    pub cycle_ms: u16,
    /// Boot as if referenced, the carts at home (without it they boot
    /// where they were left, not referenced, as a real robot does)
    #[arg(long)]
    pub referenced: bool,
}

impl FirmwareSimArgs {
    /// The options of the firmware simulator these arguments ask for.
    pub fn options(&self) -> crate::link::pty::FirmwareSimOptions {
        crate::link::pty::FirmwareSimOptions {
            fingerprint: self.fingerprint,
            protocol_version: self.protocol_version,
            drop_every: self.drop_every,
            vanish_after_s: self.vanish_after_s,
            stall_after_s: self.stall_after_s,
            reboot_after_s: self.reboot_after_s,
            air_loss_after_s: self.air_loss_after_s,
            air_restore_after_s: self.air_restore_after_s,
            corrupt_every: self.corrupt_every,
            reorder_every: self.reorder_every,
            delay_ms: self.delay_ms,
            lie: self.lie,
            weak_acceleration: self.weak_acceleration,
            lie_after_s: self.lie_after_s,
            cycle_ms: self.cycle_ms,
            referenced: self.referenced,
        }
    }
}

fn hex_u32(s: &str) -> Result<u32, String> {
    u32::from_str_radix(s.trim_start_matches("0x"), 16)
        .map_err(|_| format!("'{s}' is not a hexadecimal number"))
}

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// The highest velocity each strategy holds, per control period and motion
    Drive {
        /// Drive the firmware core in process over the serial protocol, in
        /// simulated time, its cycle this many ms (default: the simulator)
        #[arg(long, value_name = "MS", value_parser = clap::value_parser!(u16).range(1..=1000))]
        firmware_cycle_ms: Option<u16>,
        /// Print one JSON object
        #[arg(long)]
        json: bool,
    },
    /// The control loop's period error on this machine (the real control
    /// thread on the simulator, jogging), under a load if asked
    Loop {
        /// How long to measure
        #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = positive)]
        seconds: f64,
        /// Busy processes to load the cores with meanwhile
        #[arg(long, value_name = "N", default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=64))]
        load: u32,
        /// Without real-time scheduling or locked memory (to compare)
        #[arg(long)]
        normal_priority: bool,
        /// Over the serial link to a firmware on PATH (`roboevi
        /// firmware-sim` prints one), counting its watchdog trips, instead
        /// of the built-in simulator
        #[arg(long, value_name = "PATH")]
        port: Option<String>,
        /// Print one JSON object
        #[arg(long)]
        json: bool,
    },
    /// What each change of command costs (reversals, speed-ups,
    /// stop-and-go, a second axis added or removed) at many phases of the
    /// handover cycle, each strategy, through the control loop in
    /// simulated time: stall and shortfall
    Transients {
        /// Phase offsets per change over one handover cycle
        #[arg(long, value_name = "N", default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=10_000))]
        phases: u32,
        /// Drive the firmware core in process over the serial protocol, in
        /// simulated time, its cycle this many ms (default: the simulator)
        #[arg(long, value_name = "MS", value_parser = clap::value_parser!(u16).range(1..=1000))]
        firmware_cycle_ms: Option<u16>,

        /// Print one JSON object (`summary`: one object per strategy; `cases`:
        /// every case)
        #[arg(long)]
        json: bool,
    },
    /// Remote operation: a robot node in its own process (`roboevi
    /// serve`) and a console's network side here, over loopback: command
    /// to node setpoint latency, round trip, CPU
    Remote {
        /// How long to measure
        #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = positive)]
        seconds: f64,
        /// Command frames per second
        #[arg(long, value_name = "HZ", default_value_t = 100.0, value_parser = positive)]
        rate_hz: f64,
        /// Print one JSON object
        #[arg(long)]
        json: bool,
    },
    /// The tracking protocol over the serial link to `roboevi firmware-sim`
    /// (started here, once per firmware cycle), in real time: translation
    /// through real handovers, with the link's own delays
    Serial {
        /// Firmware cycles to run at, comma-separated (ms)
        #[arg(long, value_name = "MS,...", value_delimiter = ',', default_values_t = [1u16, 2, 5, 10], value_parser = clap::value_parser!(u16).range(1..=100))]
        cycles_ms: Vec<u16>,
        /// Translation velocity (mm/s; the configured limit applies)
        #[arg(long, value_name = "MM_S", default_value_t = 10.0)]
        trans_mm_s: f64,
        /// Distance per run (mm)
        #[arg(long, value_name = "MM", default_value_t = 100.0, value_parser = positive)]
        distance_mm: f64,
        /// Print one JSON object
        #[arg(long)]
        json: bool,
    },
    /// A busy process (the load of `bench loop`)
    #[command(hide = true)]
    Spin {
        #[arg(long, value_parser = positive)]
        seconds: f64,
    },
}

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("motion").required(true).multiple(true).args(["trans_mm_s", "rot_deg_s"])))]
pub struct SimArgs {
    /// Translation velocity: + inserts, - retracts
    #[arg(long, value_name = "MM_S", allow_negative_numbers = true, value_parser = finite, requires = "distance_mm")]
    pub trans_mm_s: Option<f64>,
    /// Distance to translate
    #[arg(long, value_name = "MM", allow_negative_numbers = true, value_parser = positive, requires = "trans_mm_s")]
    pub distance_mm: Option<f64>,
    /// Rotation velocity, signed
    #[arg(long, value_name = "DEG_S", allow_negative_numbers = true, value_parser = finite, requires = "angle_deg")]
    pub rot_deg_s: Option<f64>,
    /// Angle to rotate
    #[arg(long, value_name = "DEG", allow_negative_numbers = true, value_parser = positive, requires = "rot_deg_s")]
    pub angle_deg: Option<f64>,
    /// Drive strategy (default: the configuration's)
    #[arg(long, value_enum)]
    pub strategy: Option<StrategyName>,
    /// Control period (default: the configuration's)
    #[arg(long, value_name = "MS", allow_negative_numbers = true, value_parser = finite)]
    pub control_period_ms: Option<f64>,
    /// Drive the firmware core in process over the serial protocol, in
    /// simulated time, its cycle this many ms (default: the simulator)
    #[arg(long, value_name = "MS", value_parser = clap::value_parser!(u16).range(1..=1000))]
    pub firmware_cycle_ms: Option<u16>,
    /// Write the time series as CSV to FILE
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Print one JSON object instead of the summary
    #[arg(long)]
    pub json: bool,
}

fn finite(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("'{s}' is not a finite number"))
    }
}

fn positive(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("'{s}' must be greater than 0"))
    }
}

/// Why a command failed.
#[derive(Debug)]
pub enum CliError {
    /// The command line asks for something impossible.
    Usage(String),
    Config(ConfigError),
    /// Something outside the program failed (a file, the terminal, a port).
    Runtime(String),
    /// The operator interrupted a run; it was brought to a safe end.
    Interrupted(String),
}

impl CliError {
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Usage(_) | CliError::Config(_) => 2,
            CliError::Runtime(_) => 1,
            CliError::Interrupted(_) => 130,
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CliError::Usage(m) | CliError::Runtime(m) | CliError::Interrupted(m) => f.write_str(m),
            CliError::Config(e) => write!(f, "{e}"),
        }
    }
}

impl From<ConfigError> for CliError {
    fn from(e: ConfigError) -> Self {
        CliError::Config(e)
    }
}

pub fn load_config(cli: &Cli) -> Result<Config, CliError> {
    Ok(Config::load(cli.config.as_deref())?)
}

/// Runs a subcommand; the console itself is started by the binary.
pub fn run(cli: &Cli, out: &mut dyn Write) -> Result<(), CliError> {
    let config = load_config(cli)?;
    let io = |e: std::io::Error| CliError::Runtime(format!("cannot write the output: {e}"));
    match &cli.command {
        None => Err(CliError::Usage("no subcommand".into())),
        Some(Command::Config) => out.write_all(config.to_toml().as_bytes()).map_err(io),
        Some(Command::Ports) => {
            let ports = serialport::available_ports()
                .map_err(|e| CliError::Runtime(format!("cannot list serial ports: {e}")))?;
            if ports.is_empty() {
                return writeln!(out, "no serial ports found").map_err(io);
            }
            for p in ports {
                let what = match p.port_type {
                    serialport::SerialPortType::UsbPort(u) => format!(
                        "USB {:04x}:{:04x} serial {} {} {}",
                        u.vid,
                        u.pid,
                        u.serial_number.unwrap_or_else(|| "-".into()),
                        u.manufacturer.unwrap_or_default(),
                        u.product.unwrap_or_default()
                    ),
                    serialport::SerialPortType::PciPort => "PCI".into(),
                    serialport::SerialPortType::BluetoothPort => "Bluetooth".into(),
                    serialport::SerialPortType::Unknown => "unknown".into(),
                };
                writeln!(out, "{}  {}", p.port_name, what.trim()).map_err(io)?;
            }
            Ok(())
        }
        Some(Command::Replay(_)) => Err(CliError::Usage(
            "replay needs the terminal: run it as `roboevi replay FILE`".into(),
        )),
        Some(Command::Export(args)) => experiment::export(args, out),
        Some(Command::Experiment { which }) => match which {
            ExperimentCommand::Tracking(args) => {
                let port = cli.port.clone().map(|p| (p, cli.baud));
                experiment::tracking(&config, args, port, out)
            }
            ExperimentCommand::Analyze(args) => experiment::analyze(args, out),
            ExperimentCommand::Trials(args) => experiment::trials(args, out),
        },
        Some(Command::FirmwareCheck(args)) => check::run(&config, args, out),
        Some(Command::FirmwareSim(args)) => {
            crate::link::pty::serve(&config, &args.options(), out).map_err(CliError::Runtime)
        }
        Some(Command::Bench {
            which:
                BenchCommand::Drive {
                    firmware_cycle_ms,
                    json,
                },
        }) => {
            let b = bench::drive(&config, robot(*firmware_cycle_ms)).map_err(CliError::Runtime)?;
            let text = if *json {
                serde_json::to_string_pretty(&b).unwrap_or_default()
            } else {
                bench::drive_text(&b)
            };
            writeln!(out, "{text}").map_err(io)
        }
        Some(Command::Bench {
            which:
                BenchCommand::Loop {
                    seconds,
                    load,
                    normal_priority,
                    port,
                    json,
                },
        }) => {
            let b =
                bench::control_loop(&config, *seconds, *load, !*normal_priority, port.as_deref())
                    .map_err(CliError::Runtime)?;
            let text = if *json {
                serde_json::to_string(&b).unwrap_or_default()
            } else {
                bench::loop_text(&b)
            };
            writeln!(out, "{text}").map_err(io)
        }
        Some(Command::Bench {
            which:
                BenchCommand::Transients {
                    phases,
                    firmware_cycle_ms,
                    json,
                },
        }) => {
            let t = crate::experiment::transients::sweep(
                &config,
                *phases as usize,
                robot(*firmware_cycle_ms),
                experiment::fraction_progress("bench transients"),
            )
            .map_err(CliError::Runtime)?;
            let text = if *json {
                serde_json::to_string(&t).unwrap_or_default()
            } else {
                crate::experiment::transients::text(&t)
            };
            writeln!(out, "{text}").map_err(io)
        }
        Some(Command::Serve(args)) => serve::serve(&config, args, out),
        Some(Command::Bench {
            which:
                BenchCommand::Remote {
                    seconds,
                    rate_hz,
                    json,
                },
        }) => {
            let exe = std::env::current_exe()
                .map_err(|e| CliError::Runtime(format!("cannot find this program: {e}")))?;
            let b =
                crate::remote::bench::run(&exe, *seconds, *rate_hz).map_err(CliError::Runtime)?;
            let text = if *json {
                serde_json::to_string(&b).unwrap_or_default()
            } else {
                crate::remote::bench::text(&b)
            };
            writeln!(out, "{text}").map_err(io)
        }
        Some(Command::Soak(args)) => {
            let report = crate::experiment::soak::run(
                &config,
                args.sim_hours * 3600.0,
                args.seed,
                experiment::soak_progress(args.sim_hours * 3600.0),
            );
            let text = if args.json {
                serde_json::to_string(&report).unwrap_or_default()
            } else {
                crate::experiment::soak::text(&report)
            };
            writeln!(out, "{text}").map_err(io)?;
            if report.violations > 0 {
                return Err(CliError::Runtime(format!(
                    "the soak found {} violations",
                    report.violations
                )));
            }
            Ok(())
        }
        Some(Command::Bench {
            which:
                BenchCommand::Serial {
                    cycles_ms,
                    trans_mm_s,
                    distance_mm,
                    json,
                },
        }) => {
            #[cfg(unix)]
            {
                let limit = config.translation.velocity_limit_mm_s;
                if !trans_mm_s.is_finite() || trans_mm_s.abs() > limit {
                    return Err(CliError::Usage(format!(
                        "--trans-mm-s {trans_mm_s}: beyond the velocity limit of {limit} mm/s (translation.velocity_limit_mm_s)"
                    )));
                }
                let b = bench::serial(
                    &config,
                    cli.config.as_deref(),
                    cycles_ms,
                    *trans_mm_s,
                    *distance_mm,
                )
                .map_err(CliError::Runtime)?;
                if *json {
                    writeln!(out, "{}", serde_json::to_string(&b).unwrap_or_default()).map_err(io)
                } else {
                    write!(out, "{}", bench::serial_text(&b)).map_err(io)
                }
            }
            #[cfg(not(unix))]
            {
                let _ = (cycles_ms, trans_mm_s, distance_mm, json);
                Err(CliError::Runtime(
                    "bench serial needs pseudo-terminals (Unix)".into(),
                ))
            }
        }
        Some(Command::Bench {
            which: BenchCommand::Spin { seconds },
        }) => {
            bench::spin(*seconds);
            Ok(())
        }
        Some(Command::Limits { json }) => {
            let text = if *json {
                limits::json(&config)
            } else {
                limits::text(&config)
            };
            writeln!(out, "{text}").map_err(io)
        }
        Some(Command::Sim(args)) => {
            let (config, strategy, spec) = sim_setup(&config, args)?;
            let robot = robot(args.firmware_cycle_ms);
            let report = match &args.csv {
                None => tracking::run_on(&config, strategy, robot, &spec, |_| {})
                    .map_err(CliError::Runtime)?,
                Some(path) => {
                    let file = std::fs::File::create(path).map_err(|e| {
                        CliError::Runtime(format!("cannot create {}: {e}", path.display()))
                    })?;
                    let mut w = BufWriter::new(file);
                    let mut result = writeln!(w, "{}", tracking::CSV_HEADER);
                    let report = tracking::run_on(&config, strategy, robot, &spec, |s| {
                        if result.is_ok() {
                            result = tracking::write_csv_row(&mut w, s);
                        }
                    })
                    .map_err(CliError::Runtime)?;
                    result.and_then(|_| w.flush()).map_err(|e| {
                        CliError::Runtime(format!("cannot write {}: {e}", path.display()))
                    })?;
                    report
                }
            };
            let text = if args.json {
                serde_json::to_string_pretty(&report).unwrap_or_default()
            } else {
                sim_summary(&report)
            };
            writeln!(out, "{text}").map_err(io)
        }
    }
}

/// The robot a run in simulated time drives: the firmware core at this
/// cycle, or the simulator.
fn robot(firmware_cycle_ms: Option<u16>) -> crate::experiment::Robot {
    firmware_cycle_ms.map_or(crate::experiment::Robot::Simulator, |cycle_ms| {
        crate::experiment::Robot::Firmware { cycle_ms }
    })
}

fn sim_setup(
    config: &Config,
    args: &SimArgs,
) -> Result<(Config, StrategyName, TrackingSpec), CliError> {
    let mut config = config.clone();
    if let Some(ms) = args.control_period_ms {
        config.control_period_ms = ms;
        config
            .validate("--control-period-ms")
            .map_err(CliError::Config)?;
    }
    let strategy = args.strategy.unwrap_or(config.drive.strategy);
    let axes = config.axes();
    // The simulator's instrument is the first profile; the console caps a
    // command at its limit as well as the axis's, so a faster one is
    // refused here rather than run slower than asked.
    let instrument = config.instruments.first();
    let check = |flag: &str, v: f64, axis: Axis| {
        let (limit, unit, key) = match axis {
            Axis::Translation => (
                axes.trans.velocity_limit,
                "mm/s",
                "translation.velocity_limit_mm_s",
            ),
            Axis::Rotation => (
                axes.rot.velocity_limit,
                "deg/s",
                "rotation.velocity_limit_deg_s",
            ),
        };
        let own = instrument.map(|p| match axis {
            Axis::Translation => (p.velocity_limit_mm_s, "velocity_limit_mm_s", &p.name),
            Axis::Rotation => (p.velocity_limit_deg_s, "velocity_limit_deg_s", &p.name),
        });
        if v == 0.0 {
            Err(CliError::Usage(format!("--{flag} must not be 0")))
        } else if v.abs() > limit {
            Err(CliError::Usage(format!(
                "--{flag} {v}: above the velocity limit of {limit} {unit} ({key}; raise it in a --config file)"
            )))
        } else if let Some((l, k, name)) = own.filter(|(l, _, _)| v.abs() > *l) {
            Err(CliError::Usage(format!(
                "--{flag} {v}: above the velocity limit of {l} {unit} of the instrument \"{name}\" (its {k} in [[instruments]]; raise it in a --config file)"
            )))
        } else {
            Ok(())
        }
    };
    let trans = match (args.trans_mm_s, args.distance_mm) {
        (Some(v), Some(d)) => {
            check("trans-mm-s", v, Axis::Translation)?;
            Some(Move {
                velocity: v,
                distance: d,
            })
        }
        _ => None,
    };
    let rot = match (args.rot_deg_s, args.angle_deg) {
        (Some(v), Some(d)) => {
            check("rot-deg-s", v, Axis::Rotation)?;
            Some(Move {
                velocity: v,
                distance: d,
            })
        }
        _ => None,
    };
    const MAX_SIM_S: f64 = 3600.0;
    for m in [trans, rot].into_iter().flatten() {
        if m.distance / m.velocity.abs() > MAX_SIM_S {
            return Err(CliError::Usage(format!(
                "that run would last {:.0} s of robot time; the simulator runs at most {MAX_SIM_S:.0} s",
                m.distance / m.velocity.abs()
            )));
        }
    }
    Ok((config, strategy, TrackingSpec { trans, rot }))
}

fn sim_summary(r: &TrackingReport) -> String {
    let mut motion = Vec::new();
    if let (Some(v), Some(d)) = (r.trans_mm_s, r.distance_mm) {
        motion.push(format!("translation {v} mm/s over {d} mm"));
    }
    if let (Some(v), Some(d)) = (r.rot_deg_s, r.angle_deg) {
        motion.push(format!("rotation {v} deg/s over {d} deg"));
    }
    let mut s = format!(
        "{} strategy, {} ms control period: {}\n",
        r.strategy.as_str(),
        r.control_period_ms,
        motion.join(" and ")
    );
    if r.robot != crate::experiment::Robot::Simulator.describe() {
        s += &format!("  on {}\n", r.robot);
    }
    s += &format!(
        "  {:.2} s of robot time, {} handovers, {} fault events, fewest clamped grippers {}\n",
        r.duration_s, r.handovers, r.fault_events, r.min_clamped_grippers
    );
    if r.distance_mm.is_some() {
        s += &format!(
            "  translation: travelled {:.3} mm, MAE {:.4} mm, max error {:.4} mm (instant ideal: MAE {:.4} mm)\n",
            r.travel_mm, r.mae_mm, r.max_error_mm, r.ideal_mae_mm
        );
    }
    if r.angle_deg.is_some() {
        s += &format!(
            "  rotation: turned {:.3} deg, MAE {:.4} deg, max error {:.4} deg (instant ideal: MAE {:.4} deg)\n",
            r.travel_deg, r.mae_deg, r.max_error_deg, r.ideal_mae_deg
        );
    }
    s += &format!("  relative tracking error {:.4} %", r.relative_error_pct);
    if r.shortfall_steps > 0 {
        s += &format!(
            "\n  on {} control steps the stroke ran short and the instrument was slowed: this speed is beyond what the strategy holds",
            r.shortfall_steps
        );
    }
    if r.guard_interventions > 0 {
        s += &format!(
            "\n  the drive's safety guard corrected the strategy on {} control steps",
            r.guard_interventions
        );
    }
    for f in r.faults.iter().take(10) {
        s += &format!("\n  fault: {f}");
    }
    if r.faults.len() > 10 {
        s += &format!("\n  ... and {} more faults", r.faults.len() - 10);
    }
    s
}
