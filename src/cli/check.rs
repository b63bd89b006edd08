//! `roboevi firmware-check`: the conformance check on a port.

use super::CliError;
use crate::config::Config;
use crate::link::check::{self, Options, SPEED_DEG_S, SPEED_MM_S, TRAVEL_DEG, TRAVEL_MM};
use clap::Args;
use std::io::{BufRead, IsTerminal, Write};

#[derive(Args, Debug)]
pub struct FirmwareCheckArgs {
    /// The serial port the firmware is on (see `roboevi ports`)
    #[arg(long, value_name = "PATH")]
    pub port: String,
    /// Baud rate (USB serial ignores it; 1200 is refused)
    #[arg(long, value_name = "N", default_value_t = 115_200)]
    pub baud: u32,
    /// Print one JSON object instead of the lines
    #[arg(long)]
    pub json: bool,
    /// Do not ask: the robot holds no instrument (the check moves both
    /// carts and opens both grippers)
    #[arg(long)]
    pub yes: bool,
    /// Take carts that report referenced at connect as they are, and skip
    /// the referencing clauses
    #[arg(long)]
    pub keep_reference: bool,
}

/// What the check does to the robot, as the operator is told before it.
pub fn what_it_moves() -> String {
    format!(
        "the check references both carts (each over its whole stroke, at the firmware's homing speed), opens and closes both grippers, and moves each cart within {TRAVEL_MM} mm and {TRAVEL_DEG} deg of home at up to {SPEED_MM_S} mm/s and {SPEED_DEG_S} deg/s"
    )
}

fn confirm(port: &str) -> Result<(), CliError> {
    if !std::io::stdin().is_terminal() || !std::io::stderr().is_terminal() {
        return Err(CliError::Usage(format!(
            "firmware-check moves the robot on {port}: {}. Run it at a terminal to confirm that no instrument is loaded, or pass --yes",
            what_it_moves()
        )));
    }
    eprintln!("roboevi firmware-check on {port}: {}.", what_it_moves());
    eprint!("No instrument may be loaded. Type yes to go on: ");
    let mut line = String::new();
    std::io::stdin()
        .lock()
        .read_line(&mut line)
        .map_err(|e| CliError::Runtime(format!("cannot read the answer: {e}")))?;
    if line.trim() == "yes" {
        Ok(())
    } else {
        Err(CliError::Usage(
            "not confirmed: nothing was sent to the robot".into(),
        ))
    }
}

pub fn run(config: &Config, args: &FirmwareCheckArgs, out: &mut dyn Write) -> Result<(), CliError> {
    if !args.yes {
        confirm(&args.port)?;
    }
    let mut wire = check::port::PortWire::open(&args.port, args.baud).map_err(CliError::Runtime)?;
    // Ctrl-C and the other terminating signals stop the robot (enable 0)
    // before the check ends, rather than leaving it to the watchdog.
    let interrupt = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
        signal_hook::consts::SIGQUIT,
    ] {
        signal_hook::flag::register(signal, interrupt.clone())
            .map_err(|e| CliError::Runtime(format!("cannot handle signals: {e}")))?;
    }
    // The lines as each clause ends (a run takes seconds); JSON at the end.
    let mut printed = 0;
    let mut header = false;
    let mut identified = false;
    let mut failed_write = None;
    let mut progress = |r: &check::Report| {
        if args.json {
            return;
        }
        let mut text = String::new();
        if !header {
            header = true;
            text.push_str(&format!("firmware-check on {}\n", r.port));
        }
        if !identified && !r.firmware.is_empty() {
            identified = true;
            text.push_str(&format!("{}\n", r.firmware));
        }
        for o in &r.clauses[printed..] {
            text.push_str(&o.line());
            text.push('\n');
        }
        printed = r.clauses.len();
        if let Err(e) = out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
            failed_write.get_or_insert(e);
        }
    };
    let report = check::run(
        &mut wire,
        &args.port,
        config,
        Options {
            keep_reference: args.keep_reference,
            interrupt: Some(interrupt),
        },
        &mut progress,
    );
    let io = |e: std::io::Error| CliError::Runtime(format!("cannot write the output: {e}"));
    if let Some(e) = failed_write {
        return Err(io(e));
    }
    let text = if args.json {
        serde_json::to_string_pretty(&report).unwrap_or_default()
    } else {
        report.summary()
    };
    writeln!(out, "{text}").map_err(io)?;
    if report.passed() {
        Ok(())
    } else if report.count(check::Status::Fail) == 0 {
        Err(CliError::Runtime(format!(
            "firmware-check on {}: {}",
            args.port,
            report.stopped.as_deref().unwrap_or("stopped")
        )))
    } else {
        Err(CliError::Runtime(format!(
            "firmware-check: {} of {} clauses FAIL on {}",
            report.count(check::Status::Fail),
            report.clauses.len(),
            args.port
        )))
    }
}
