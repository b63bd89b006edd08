//! An external measurement (camera tracking, as in the paper) aligned to an
//! experiment's recording: the recording gives each step's times and ideal
//! profile, the measurement the instrument's true displacement. The camera's
//! clock and zero are its own: the time offset is found by matching the
//! measured displacement of every step to the console's own estimate, and
//! each step's displacement counts from its start.

use super::{Step, StepEvent, StepResult, StepSample};
use crate::record::{Entry, Recording};
use crate::robot::Axis;
use std::path::Path;

/// A measurement: time (s, its own clock) and position (mm or deg).
#[derive(Clone, Debug, PartialEq)]
pub struct Measurement {
    pub name: String,
    pub axis: Axis,
    pub times_s: Vec<f64>,
    pub values: Vec<f64>,
}

impl Measurement {
    /// Parses a CSV whose header names a time column (`time_s`) and a
    /// position column whose name gives its unit: `..._mm` (translation) or
    /// `..._deg` (rotation).
    pub fn parse(name: &str, text: &str) -> Result<Measurement, String> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
        let Some((_, header)) = lines.next() else {
            return Err(format!(
                "{name}: empty file: expected a header such as \"time_s,depth_mm\""
            ));
        };
        let cols: Vec<String> = header
            .split(',')
            .map(|c| c.trim().to_ascii_lowercase())
            .collect();
        let time_col = cols
            .iter()
            .position(|c| c == "time_s" || c == "t_s")
            .ok_or_else(|| {
                format!("{name}: header \"{header}\" has no time column: name it time_s (seconds)")
            })?;
        let (value_col, axis) = cols
            .iter()
            .enumerate()
            .find_map(|(i, c)| {
                if c.ends_with("_mm") {
                    Some((i, Axis::Translation))
                } else if c.ends_with("_deg") {
                    Some((i, Axis::Rotation))
                } else {
                    None
                }
            })
            .ok_or_else(|| {
                format!("{name}: header \"{header}\" has no position column: name it with its unit, depth_mm (translation) or angle_deg (rotation)")
            })?;
        let mut times_s = Vec::new();
        let mut values = Vec::new();
        for (i, line) in lines {
            let n = i + 1;
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != cols.len() {
                return Err(format!(
                    "{name}: line {n} has {} fields, the header {} (is the file cut off?)",
                    fields.len(),
                    cols.len()
                ));
            }
            let num = |c: usize| -> Result<f64, String> {
                fields[c]
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        format!(
                            "{name}: line {n}, column {}: \"{}\" is not a number",
                            cols[c], fields[c]
                        )
                    })
            };
            let (t, v) = (num(time_col)?, num(value_col)?);
            if let Some(&prev) = times_s.last() {
                if t <= prev {
                    return Err(format!(
                        "{name}: line {n}: time {t} s is not after the line before it ({prev} s); the file must be sorted by time, without repeats"
                    ));
                }
            }
            times_s.push(t);
            values.push(v);
        }
        if times_s.len() < 10 {
            return Err(format!(
                "{name}: {} measurements; at least 10 are needed",
                times_s.len()
            ));
        }
        Ok(Measurement {
            name: name.into(),
            axis,
            times_s,
            values,
        })
    }

    pub fn read(path: &Path) -> Result<Measurement, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Measurement::parse(&path.display().to_string(), &text)
    }

    /// Linear interpolation at `t` (its own clock); None outside the file.
    pub fn at(&self, t: f64) -> Option<f64> {
        let ts = &self.times_s;
        if t < ts[0] || t > *ts.last()? {
            return None;
        }
        let i = ts.partition_point(|&x| x <= t).min(ts.len() - 1).max(1);
        let (t0, t1) = (ts[i - 1], ts[i]);
        let (v0, v1) = (self.values[i - 1], self.values[i]);
        Some(v0 + (v1 - v0) * ((t - t0) / (t1 - t0)).clamp(0.0, 1.0))
    }
}

/// A step of the recording: its times and, per control tick, the ideal and
/// the console's estimate of the displacement.
#[derive(Clone, Debug)]
struct RecordedStep {
    step: Step,
    start_s: f64,
    /// The last tick before the step: (console time, ideal, estimate), from
    /// which its displacements count, as in the run itself.
    base: (f64, f64, f64),
    /// (console time, ideal, estimate), absolute.
    ticks: Vec<(f64, f64, f64)>,
    handovers: Vec<bool>,
    handover_total: u64,
}

fn recorded_steps(rec: &Recording) -> Vec<RecordedStep> {
    let mut out: Vec<RecordedStep> = Vec::new();
    let mut current: Option<RecordedStep> = None;
    let mut last_handovers = 0;
    let mut base = None;
    let mut last_tick = None;
    for e in &rec.entries {
        match &e.entry {
            Entry::Experiment(StepEvent::Start { step }) => {
                let a = step.axis;
                current = Some(RecordedStep {
                    step: step.clone(),
                    start_s: e.time_s,
                    base: last_tick
                        .map_or((e.time_s, 0.0, 0.0), |r: &crate::control::ControlReport| {
                            (r.time_s, r.ideal[a], r.instrument[a])
                        }),
                    ticks: Vec::new(),
                    handovers: Vec::new(),
                    handover_total: 0,
                });
                base = Some(last_handovers);
            }
            Entry::Experiment(StepEvent::End { .. }) => {
                if let Some(s) = current.take() {
                    out.push(s);
                }
            }
            Entry::Experiment(StepEvent::Interrupted { .. }) => current = None,
            Entry::Control(r) => {
                last_handovers = r.handovers;
                last_tick = Some(r.as_ref());
                if let Some(s) = &mut current {
                    let a = s.step.axis;
                    s.ticks.push((r.time_s, r.ideal[a], r.instrument[a]));
                    s.handovers.push(r.drive.is_some_and(|d| d.handover));
                    s.handover_total = r.handovers - base.unwrap_or(r.handovers);
                }
            }
            _ => {}
        }
    }
    out
}

/// The offset (console time = measurement time + offset) that best matches
/// the measured displacement of every step to the estimate, and how well.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    pub offset_s: f64,
    /// RMS difference between measured and estimated displacement.
    pub rms: f64,
    pub steps: usize,
}

fn cost(m: &Measurement, steps: &[&RecordedStep], offset: f64, stride: usize) -> Option<f64> {
    let mut sum = 0.0;
    let mut n = 0usize;
    for s in steps {
        let (t0, _, e0) = s.base;
        let m0 = m.at(t0 - offset)?;
        for &(t, _, e) in s.ticks.iter().step_by(stride) {
            let v = m.at(t - offset)?;
            sum += ((v - m0) - (e - e0)).powi(2);
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// Finds the time offset; errors name what does not fit.
pub fn align(m: &Measurement, rec: &Recording) -> Result<(Alignment, Vec<StepResult>), String> {
    let all = recorded_steps(rec);
    let steps: Vec<&RecordedStep> = all
        .iter()
        .filter(|s| s.step.axis == m.axis && !s.ticks.is_empty())
        .collect();
    let axis_name = m.axis.name();
    if steps.is_empty() {
        return Err(format!(
            "{}: the recording has no completed {axis_name} step to compare it with",
            m.name
        ));
    }
    let first = steps[0].base.0;
    let last = steps
        .last()
        .and_then(|s| s.ticks.last())
        .map_or(first, |t| t.0);
    let (m_first, m_last) = (m.times_s[0], *m.times_s.last().unwrap_or(&0.0));
    let span_rec = last - first;
    let span_m = m_last - m_first;
    if span_m + 1e-6 < span_rec {
        return Err(format!(
            "{}: the measurement covers {span_m:.1} s ({m_first:.2} to {m_last:.2} s) but the recording's {} {axis_name} steps span {span_rec:.1} s: the measurement is partial",
            m.name,
            steps.len()
        ));
    }
    // Every offset that puts all steps inside the measurement, coarse then
    // fine.
    let (lo, hi) = (first - m_first, last - m_last);
    let (lo, hi) = (hi.min(lo), hi.max(lo));
    let search = |from: f64, to: f64, step: f64, stride: usize| {
        let mut best: Option<(f64, f64)> = None;
        let mut o = from;
        while o <= to + 1e-9 {
            if let Some(c) = cost(m, &steps, o, stride) {
                if best.is_none_or(|(_, b)| c < b) {
                    best = Some((o, c));
                }
            }
            o += step;
        }
        best
    };
    let coarse_step = 0.1;
    let (o, _) = search(lo, hi, coarse_step, 20).ok_or_else(|| {
        format!(
            "{}: no time offset puts every {axis_name} step inside the measurement",
            m.name
        )
    })?;
    let (o, _) = search((o - 0.2).max(lo), (o + 0.2).min(hi), 0.002, 4).unwrap_or((o, 0.0));
    let (offset_s, _) =
        search((o - 0.004).max(lo), (o + 0.004).min(hi), 0.0002, 1).unwrap_or((o, 0.0));
    let rms = cost(m, &steps, offset_s, 1).unwrap_or(f64::INFINITY);
    let distance = steps.iter().map(|s| s.step.distance).fold(0.0, f64::max);
    let limit = 0.1 * distance;
    if rms.is_nan() || rms > limit {
        return Err(format!(
            "{}: the measurement does not match the recording: the best time offset ({offset_s:+.3} s) leaves an RMS difference of {rms:.2} {} from the console's estimate, above {limit:.1} {} (10 % of the step distance); is it the right file, axis and sign?",
            m.name,
            m.axis.unit(),
            m.axis.unit()
        ));
    }
    let results = steps
        .iter()
        .map(|s| {
            let (t0, i0, _) = s.base;
            let m0 = m.at(t0 - offset_s).unwrap_or(0.0);
            let samples = s
                .ticks
                .iter()
                .zip(&s.handovers)
                .filter_map(|(&(t, i, _), &h)| {
                    Some(StepSample {
                        t_s: t - s.start_s,
                        ideal: i - i0,
                        measured: m.at(t - offset_s)? - m0,
                        handover: h,
                    })
                })
                .collect();
            StepResult {
                step: s.step.clone(),
                samples,
                handovers: s.handover_total,
            }
        })
        .collect();
    Ok((
        Alignment {
            offset_s,
            rms,
            steps: steps.len(),
        },
        results,
    ))
}
