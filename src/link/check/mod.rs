//! `roboevi firmware-check`: the protocol's rules (`assets/PROTOCOL.md`),
//! clause by clause, against whatever firmware is on a port, as a board
//! author runs it before an instrument is ever loaded.
//!
//! The check is a host of its own, written against the frames rather than
//! the console's link, so that it can build what the console never sends
//! (bad frames, old seqs, setpoints made to be refused, silences that trip
//! the watchdog) and judge each answer by the firmware's own clock where
//! the host's would depend on its load.

mod clauses;
pub mod port;
mod probe;
#[cfg(test)]
mod tests;

use crate::config::Config;
use serde::Serialize;
use std::fmt::Write as _;

/// The far side of the check: bytes to the firmware, bytes from it, and
/// the host's time. The port's wall clock, or a firmware in this process
/// in virtual time.
pub trait Wire {
    /// Seconds since the wire opened.
    fn now_s(&self) -> f64;
    /// Hands bytes to the firmware; an error names why they cannot go.
    fn send(&mut self, bytes: &[u8]) -> Result<(), String>;
    /// Lets up to `dt_s` pass; the bytes that arrived meanwhile, each chunk
    /// with its arrival time.
    fn wait(&mut self, dt_s: f64) -> Result<Vec<(f64, Vec<u8>)>, String>;
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Status {
    Pass,
    Fail,
    /// Not checked: the reason says why (the host cannot provoke it, an
    /// option skipped it, or the check stopped before it).
    Skip,
}

/// One clause's result.
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    /// A short name (`watchdog.trip`).
    pub clause: &'static str,
    /// The section of PROTOCOL.md it checks.
    pub section: &'static str,
    pub status: Status,
    /// What the check saw.
    pub saw: String,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub port: String,
    /// The firmware as its hello_reply describes it.
    pub firmware: String,
    pub clauses: Vec<Outcome>,
    /// Why the check stopped early, if it did (and, once it had armed the
    /// firmware, that every axis was then stopped with enable = 0).
    pub stopped: Option<String>,
}

impl Report {
    pub fn count(&self, status: Status) -> usize {
        self.clauses.iter().filter(|o| o.status == status).count()
    }

    /// No clause failed, and the check ran to its end (an interrupted one
    /// passes nothing).
    pub fn passed(&self) -> bool {
        self.count(Status::Fail) == 0 && self.stopped.is_none() && !self.clauses.is_empty()
    }

    /// One line per clause, then the summary.
    pub fn text(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "firmware-check on {}", self.port);
        if !self.firmware.is_empty() {
            let _ = writeln!(out, "{}", self.firmware);
        }
        for o in &self.clauses {
            let _ = writeln!(out, "{}", o.line());
        }
        let _ = write!(out, "{}", self.summary());
        out
    }

    /// Why it stopped, if it did, and the counts.
    pub fn summary(&self) -> String {
        let mut out = String::new();
        if let Some(why) = &self.stopped {
            let _ = writeln!(out, "stopped: {why}");
        }
        let _ = write!(
            out,
            "{} clauses: {} PASS, {} FAIL, {} SKIP",
            self.clauses.len(),
            self.count(Status::Pass),
            self.count(Status::Fail),
            self.count(Status::Skip)
        );
        out
    }
}

/// The widest clause name: the lines' columns.
const CLAUSE_WIDTH: usize = 27;

impl Outcome {
    /// `PASS  clause  what it saw [section]`.
    pub fn line(&self) -> String {
        let status = match self.status {
            Status::Pass => "PASS",
            Status::Fail => "FAIL",
            Status::Skip => "SKIP",
        };
        format!(
            "{status}  {:CLAUSE_WIDTH$}  {} [{}]",
            self.clause, self.saw, self.section
        )
    }
}

/// How far the check moves a referenced cart, and how fast (the
/// referencing itself is the firmware's: whole strokes at its homing speed
/// and top speed). Past these the check stops everything.
pub const TRAVEL_MM: f32 = 3.0;
pub const TRAVEL_DEG: f32 = 10.0;
pub const SPEED_MM_S: f32 = 25.0;
pub const SPEED_DEG_S: f32 = 50.0;

#[derive(Clone, Debug, Default)]
pub struct Options {
    /// Carts that report referenced at connect are taken as they are: the
    /// referencing clauses are skipped.
    pub keep_reference: bool,
    /// Set by a terminating signal (Ctrl-C): the check stops everything
    /// with enable 0 at once, as on an unsafe observation, rather than
    /// leaving the robot to its firmware's watchdog.
    pub interrupt: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

/// Runs every clause against the firmware on `wire`, named `port`;
/// `progress` sees the report after each clause (a terminal prints the
/// lines as they come).
pub fn run(
    wire: &mut dyn Wire,
    port: &str,
    config: &Config,
    options: Options,
    progress: &mut dyn FnMut(&Report),
) -> Report {
    clauses::Check::new(wire, port, config, options, progress).run()
}
