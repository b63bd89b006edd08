//! `roboevi serve`: the robot node, and the options of a console that
//! connects to one.

use super::{CliError, positive};
use crate::config::Config;
use crate::remote::{GateConfig, ServeOptions};
use clap::Args;
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Drive the robot on this serial port instead of the built-in simulator
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Baud rate for --port (USB serial ignores it; 1200 is refused)
    #[arg(long, value_name = "N", default_value_t = 115_200)]
    pub baud: u32,
    /// The endpoint to listen on for consoles
    #[arg(long, value_name = "ENDPOINT", default_value = crate::remote::DEFAULT_LISTEN)]
    pub listen: String,
    /// The robot's name in the keys (consoles give the same with --robot)
    #[arg(long, value_name = "NAME", default_value = crate::remote::DEFAULT_ROBOT)]
    pub robot: String,
    /// Print one JSON object per line for every event
    #[arg(long)]
    pub json: bool,
    /// Publish the ROS 2 view (rmw_zenoh keys) in this ROS domain
    #[arg(long, value_name = "ID")]
    pub ros_domain: Option<u32>,
    /// HOLD when the controlling console's newest command is older than this
    #[arg(long, value_name = "MS", default_value_t = 50.0, value_parser = positive)]
    pub stream_timeout_ms: f64,
    /// Halve the speed when the operator loop (the age of the state the
    /// operator had seen) is older than this
    #[arg(long, value_name = "MS", default_value_t = 250.0, value_parser = positive)]
    pub slow_loop_ms: f64,
    /// HOLD when the operator loop is older than this
    #[arg(long, value_name = "MS", default_value_t = 400.0, value_parser = positive)]
    pub hold_loop_ms: f64,
    /// Record the node's session (every control report and event) into DIR
    #[arg(long, value_name = "DIR")]
    pub record_dir: Option<std::path::PathBuf>,
    /// A controlling console not heard from for this long loses control
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = positive)]
    pub lease_s: f64,
}

impl ServeArgs {
    pub fn options(&self) -> Result<ServeOptions, CliError> {
        crate::remote::check_endpoint(&self.listen).map_err(CliError::Usage)?;
        if self.slow_loop_ms >= self.hold_loop_ms {
            return Err(CliError::Usage(format!(
                "--slow-loop-ms ({}) must be below --hold-loop-ms ({})",
                self.slow_loop_ms, self.hold_loop_ms
            )));
        }
        if self.robot.is_empty() || self.robot.contains(['/', '*', '$', '?', '#', '@']) {
            return Err(CliError::Usage(format!(
                "--robot {:?}: a name without / * $ ? # @",
                self.robot
            )));
        }
        Ok(ServeOptions {
            listen: self.listen.clone(),
            robot: self.robot.clone(),
            json: self.json,
            gate: GateConfig {
                stream_timeout_s: self.stream_timeout_ms / 1e3,
                slow_loop_s: self.slow_loop_ms / 1e3,
                hold_loop_s: self.hold_loop_ms / 1e3,
                lease_s: self.lease_s,
                ..GateConfig::default()
            },
            ros_domain: self.ros_domain,
            record: self.record_dir.clone(),
        })
    }
}

/// The signals that end the node (the robot halted first).
const ENDING: [(i32, &str); 5] = [
    (signal_hook::consts::SIGTERM, "SIGTERM"),
    (signal_hook::consts::SIGINT, "SIGINT"),
    (signal_hook::consts::SIGHUP, "SIGHUP"),
    (signal_hook::consts::SIGQUIT, "SIGQUIT"),
    // A suspended node would leave its robot to the firmware's watchdog:
    // it ends instead, the robot at rest.
    (signal_hook::consts::SIGTSTP, "SIGTSTP"),
];

pub fn serve(config: &Config, args: &ServeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let opts = args.options()?;
    let clock = crate::control::Clock::start();
    let link: Box<dyn crate::link::Link> = match &args.port {
        Some(path) => Box::new(
            crate::link::serial::SerialLink::connect(path, args.baud, config, clock)
                .map_err(CliError::Runtime)?,
        ),
        None => Box::new(crate::link::SimLink::new(config)),
    };
    let stop = Arc::new(AtomicBool::new(false));
    let which = Arc::new(AtomicUsize::new(usize::MAX));
    let mut signals = signal_hook::iterator::Signals::new(ENDING.iter().map(|(s, _)| *s))
        .map_err(|e| CliError::Runtime(format!("cannot handle signals: {e}")))?;
    let (stop_flag, caught) = (stop.clone(), which.clone());
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                let i = ENDING.iter().position(|(s, _)| *s == sig).unwrap_or(0);
                caught.store(i, Ordering::SeqCst);
                stop_flag.store(true, Ordering::SeqCst);
            }
        })
        .map_err(|e| CliError::Runtime(format!("cannot handle signals: {e}")))?;
    let summary =
        crate::remote::serve(config, link, clock, &opts, stop, out).map_err(CliError::Runtime)?;
    let name = ENDING
        .get(which.load(Ordering::SeqCst))
        .map_or("a stop", |(_, n)| n);
    match &summary.recording {
        Some((path, Ok(()))) => eprintln!("roboevi: recorded to {}", path.display()),
        Some((path, Err(e))) => eprintln!("roboevi: recording {}: {e}", path.display()),
        None => {}
    }
    Err(CliError::Interrupted(format!(
        "ended by {name}: axes at rest, grips kept ({} states sent, {} dropped; {} command frames dropped)",
        summary.states, summary.states_dropped, summary.frames_dropped
    )))
}
