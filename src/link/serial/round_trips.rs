//! The round trips the link measures, and the high one the drive plans
//! with.

use super::SerialLink;

impl SerialLink {
    /// The 95th percentile of the last second's round trips (setpoint
    /// written to the telemetry that shows it applied), 0 with none: what
    /// a setpoint takes to act and its effect to be seen, as this link
    /// and this host really are, with room for their jitter.
    pub(super) fn high_round_trip_s(&mut self) -> f64 {
        self.rtt_scratch.clear();
        self.rtt_scratch.extend(self.rtts.iter().map(|&(_, r)| r));
        let n = self.rtt_scratch.len();
        if n == 0 {
            return 0.0;
        }
        let k = ((n - 1) as f64 * 0.95).round() as usize;
        let (_, high, _) = self.rtt_scratch.select_nth_unstable_by(k, f64::total_cmp);
        *high
    }

    /// The round trips of the last second: (arrival time, seconds).
    pub fn round_trips(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.rtts.iter().copied()
    }
}
