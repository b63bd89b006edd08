//! The console's event log: the last lines for the screen, and how many
//! were ever written (the session's recording takes the new ones).

use crate::record::events::{LogEntry, Severity};
use std::collections::VecDeque;

/// Lines kept for the screen.
const LOG_LINES: usize = 200;

#[derive(Clone, Debug, PartialEq)]
pub struct EventLog {
    entries: VecDeque<LogEntry>,
    total: u64,
}

impl Default for EventLog {
    fn default() -> Self {
        EventLog {
            entries: VecDeque::with_capacity(LOG_LINES),
            total: 0,
        }
    }
}

impl EventLog {
    pub fn push(&mut self, time_s: f64, severity: Severity, text: String) {
        if self.entries.len() == LOG_LINES {
            self.entries.pop_front();
        }
        self.entries.push_back(LogEntry {
            time_s,
            severity,
            text,
        });
        self.total += 1;
    }

    /// The lines kept, oldest first.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = &LogEntry> + ExactSizeIterator {
        self.entries.iter()
    }

    pub fn back(&self) -> Option<&LogEntry> {
        self.entries.back()
    }

    /// Lines kept.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Lines ever written, kept or not.
    pub fn total(&self) -> u64 {
        self.total
    }
}
