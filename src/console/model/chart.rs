//! The chart's memory: the last seconds of the instrument's depth and angle
//! against the ideal (the integral of what the operator asked), and where
//! each handover happened.

use crate::robot::PerAxis;
use std::collections::VecDeque;

/// Seconds of history on the chart.
pub const CHART_WINDOW_S: f64 = 10.0;
/// At most one sample this often: the chart is narrower than the control
/// rate.
const CHART_SAMPLE_S: f64 = 0.02;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChartSample {
    pub time_s: f64,
    pub ideal: PerAxis<f64>,
    pub actual: PerAxis<f64>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Chart {
    pub samples: VecDeque<ChartSample>,
    /// (time, depth mm and angle deg) of each handover.
    pub handovers: VecDeque<(f64, PerAxis<f64>)>,
}

impl Default for Chart {
    fn default() -> Self {
        Chart {
            samples: VecDeque::with_capacity(1024),
            handovers: VecDeque::new(),
        }
    }
}

impl Chart {
    /// Takes in where the instrument is at `time_s` and where the ideal is;
    /// forgets what has left the window.
    pub fn sample(&mut self, time_s: f64, ideal: PerAxis<f64>, actual: PerAxis<f64>) {
        if self
            .samples
            .back()
            .is_none_or(|s| time_s - s.time_s >= CHART_SAMPLE_S)
        {
            self.samples.push_back(ChartSample {
                time_s,
                ideal,
                actual,
            });
        }
        let start = time_s - CHART_WINDOW_S;
        while self.samples.front().is_some_and(|s| s.time_s < start) {
            self.samples.pop_front();
        }
        while self.handovers.front().is_some_and(|&(h, _)| h < start) {
            self.handovers.pop_front();
        }
    }

    pub fn handover(&mut self, time_s: f64, at: PerAxis<f64>) {
        self.handovers.push_back((time_s, at));
    }

    /// A new instrument: its depth and angle count afresh.
    pub fn clear(&mut self) {
        self.samples.clear();
        self.handovers.clear();
    }
}
