//! An external measurement (camera tracking, as in the paper) aligned to an
//! experiment's recording: the recording gives each step's times and ideal
//! profile, the measurement the instrument's true displacement. The camera's
//! clock and zero are its own. The time offset is the one at which the
//! measured displacement best matches the console's own estimate over the
//! steps' motion, searched over every offset at which the camera spans at
//! least half of it, so a camera that misses part of a step still aligns;
//! such a step is then left out by name, never fitted. Each step counts
//! from the mean of the camera's frames at rest before it, and its errors
//! are taken at the camera's own frames (the ideal interpolated to them).
//! The spread of those rest frames is the camera's noise.

use super::{Step, StepEvent, StepResult, StepSample};
use crate::record::{Entry, Recording};
use crate::robot::{Axis, PerAxis};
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
        let mut rows = csv::ReaderBuilder::new()
            .has_headers(false)
            .comment(Some(b'#'))
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(text.as_bytes());
        let mut records = rows.records();
        let line = |r: &csv::StringRecord| r.position().map_or(0, |p| p.line());
        let header = match records.next() {
            Some(Ok(h)) => h,
            Some(Err(e)) => return Err(format!("{name}: {e}")),
            None => {
                return Err(format!(
                    "{name}: empty file: expected a header such as \"time_s,depth_mm\""
                ));
            }
        };
        let shown = header.iter().collect::<Vec<_>>().join(",");
        let cols: Vec<String> = header.iter().map(|c| c.to_ascii_lowercase()).collect();
        let time_col = cols
            .iter()
            .position(|c| c == "time_s" || c == "t_s")
            .ok_or_else(|| {
                format!("{name}: header \"{shown}\" has no time column: name it time_s (seconds)")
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
                format!("{name}: header \"{shown}\" has no position column: name it with its unit, depth_mm (translation) or angle_deg (rotation)")
            })?;
        let mut times_s = Vec::new();
        let mut values = Vec::new();
        for r in records {
            let r = r.map_err(|e| format!("{name}: {e}"))?;
            let n = line(&r);
            if r.len() != cols.len() {
                return Err(format!(
                    "{name}: line {n} has {} fields, the header {} (is the file cut off?)",
                    r.len(),
                    cols.len()
                ));
            }
            let num = |c: usize| -> Result<f64, String> {
                r[c].parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        format!(
                            "{name}: line {n}, column {}: \"{}\" is not a number",
                            cols[c], &r[c]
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
            let n = times_s.len();
            return Err(format!(
                "{name}: {n} measurement{}; at least 10 are needed",
                if n == 1 { "" } else { "s" }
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
}

/// The camera's frames from this long before a step's start until
/// `REST_UNTIL_S` before it show the instrument at rest (the run rests
/// `2 * REST_S` before each step, the last step's settling included): they
/// give the step's zero and the camera's noise.
pub const REST_FROM_S: f64 = 2.0 * super::REST_S - 0.1;
/// Keeps the rest clear of the motion's start even when the offset is a few
/// milliseconds off.
const REST_UNTIL_S: f64 = 0.02;
/// At least this many rest frames make a step's zero.
const MIN_REST_FRAMES: usize = 3;

/// A control tick of a recorded step, absolute.
#[derive(Clone, Copy, Debug)]
struct Tick {
    time_s: f64,
    ideal: f64,
    /// The acceleration-limited command (`super::Ramp`), from the step's
    /// start.
    reference: f64,
    estimate: f64,
    handover: bool,
}

/// A step of the recording: its times and, per control tick, the ideal, the
/// reference and the console's estimate of the displacement.
#[derive(Clone, Debug)]
struct RecordedStep {
    step: Step,
    start_s: f64,
    /// The first is the last tick before the step, at rest, from which its
    /// displacements count, as in the run itself.
    ticks: Vec<Tick>,
    handover_total: u64,
    /// The reference as of the last tick.
    reference: super::Reference,
}

impl RecordedStep {
    fn base(&self) -> Tick {
        self.ticks[0]
    }

    fn end_s(&self) -> f64 {
        self.ticks.last().map_or(self.start_s, |t| t.time_s)
    }

    fn rest_s(&self) -> (f64, f64) {
        (self.start_s - REST_FROM_S, self.start_s - REST_UNTIL_S)
    }

    /// Ideal, reference and estimate at console time `t`, linearly between
    /// ticks (held before the first and after the last), and whether the
    /// tick at or before `t` was in a handover.
    fn at(&self, t: f64) -> Tick {
        let ts = &self.ticks;
        let i = ts.partition_point(|x| x.time_s <= t);
        if i == 0 {
            return ts[0];
        }
        if i == ts.len() {
            return ts[i - 1];
        }
        let (a, b) = (ts[i - 1], ts[i]);
        let f = (t - a.time_s) / (b.time_s - a.time_s);
        let lerp = |x: f64, y: f64| x + (y - x) * f;
        Tick {
            time_s: t,
            ideal: lerp(a.ideal, b.ideal),
            reference: lerp(a.reference, b.reference),
            estimate: lerp(a.estimate, b.estimate),
            handover: a.handover,
        }
    }
}

/// The steps of a recording, read once (as a stream: a recording of any
/// length holds only its steps' ticks, about 40 bytes each, 29 MB for an
/// hour of steps at 200 Hz), for every measurement to be aligned to.
pub struct Steps(Vec<RecordedStep>);

impl Steps {
    /// `acceleration`: each axis's, from the recording's configuration, for
    /// the reference.
    pub fn of(
        stamps: impl IntoIterator<Item = crate::record::Stamp>,
        acceleration: PerAxis<f64>,
    ) -> Steps {
        let mut out: Vec<RecordedStep> = Vec::new();
        let mut current: Option<RecordedStep> = None;
        let mut last_handovers = 0;
        let mut base_handovers = 0;
        let mut last_report: Option<Box<crate::control::ControlReport>> = None;
        for e in stamps {
            match e.entry {
                Entry::Experiment(StepEvent::Start { step }) => {
                    let a = step.axis;
                    let (base, commanded) = last_report.as_ref().map_or(
                        (
                            Tick {
                                time_s: e.time_s,
                                ideal: 0.0,
                                reference: 0.0,
                                estimate: 0.0,
                                handover: false,
                            },
                            0.0,
                        ),
                        |r| {
                            (
                                Tick {
                                    time_s: r.time_s,
                                    ideal: r.ideal[a],
                                    reference: 0.0,
                                    estimate: r.instrument[a],
                                    handover: false,
                                },
                                super::commanded(r, a),
                            )
                        },
                    );
                    let reference = super::Reference::new(base.time_s, commanded, acceleration[a]);
                    current = Some(RecordedStep {
                        step,
                        start_s: e.time_s,
                        ticks: vec![base],
                        handover_total: 0,
                        reference,
                    });
                    base_handovers = last_handovers;
                }
                Entry::Experiment(StepEvent::End { .. }) => {
                    if let Some(s) = current.take() {
                        out.push(s);
                    }
                }
                Entry::Experiment(StepEvent::Interrupted { .. }) => current = None,
                Entry::Control(r) => {
                    last_handovers = r.handovers;
                    if let Some(s) = &mut current {
                        let a = s.step.axis;
                        let reference = s.reference.at(r.time_s, super::commanded(&r, a));
                        s.ticks.push(Tick {
                            time_s: r.time_s,
                            ideal: r.ideal[a],
                            reference,
                            estimate: r.instrument[a],
                            handover: r.drive.is_some_and(|d| d.handover),
                        });
                        s.handover_total = r.handovers - base_handovers;
                    }
                    last_report = Some(r);
                }
                _ => {}
            }
        }
        Steps(out)
    }
}

impl Measurement {
    /// The frames from `from` to `to` (its own clock), both included.
    fn frames(&self, from: f64, to: f64) -> std::ops::Range<usize> {
        let lo = self.times_s.partition_point(|&t| t < from);
        let hi = self.times_s.partition_point(|&t| t <= to);
        lo..hi.max(lo)
    }

    fn first_s(&self) -> f64 {
        self.times_s[0]
    }

    fn last_s(&self) -> f64 {
        self.times_s[self.times_s.len() - 1]
    }

    /// The camera's frames at rest before a step, at `offset_s`: their mean,
    /// count and sum of squared deviations.
    fn rest(&self, s: &RecordedStep, offset_s: f64) -> (f64, usize, f64) {
        let (a, b) = s.rest_s();
        let v = &self.values[self.frames(a - offset_s, b - offset_s)];
        let n = v.len();
        let mean = v.iter().sum::<f64>() / n.max(1) as f64;
        (mean, n, v.iter().map(|x| (x - mean).powi(2)).sum())
    }

    fn negated(&self) -> Measurement {
        Measurement {
            values: self.values.iter().map(|v| -v).collect(),
            ..self.clone()
        }
    }

    /// The typical interval between frames.
    fn median_interval_s(&self) -> f64 {
        let mut d: Vec<f64> = self.times_s.windows(2).map(|w| w[1] - w[0]).collect();
        let mid = d.len() / 2;
        *d.select_nth_unstable_by(mid, f64::total_cmp).1
    }
}

/// How well the measurement matches the console's estimate at one offset:
/// over the motion of every step it reaches (from its start to its last
/// tick), each step zeroed on its rest frames (or, without them, on the
/// mean difference, so that a camera that starts late still aligns).
#[derive(Clone, Copy, Debug, Default)]
struct Fit {
    sum_sq: f64,
    frames: usize,
    /// Seconds of the steps' motion the measurement spans.
    covered_s: f64,
}

impl Fit {
    fn rms(&self) -> f64 {
        (self.sum_sq / self.frames.max(1) as f64).sqrt()
    }
}

fn fit(m: &Measurement, steps: &[&RecordedStep], offset_s: f64, stride: usize) -> Fit {
    let mut f = Fit::default();
    let (first, last) = (m.first_s() + offset_s, m.last_s() + offset_s);
    for s in steps {
        let (start, end) = (s.start_s, s.end_s());
        f.covered_s += (end.min(last) - start.max(first)).max(0.0);
        let r = m.frames(start - offset_s, end - offset_s);
        if r.is_empty() {
            continue;
        }
        let estimate = |j: usize| s.at(m.times_s[j] + offset_s).estimate;
        let (rest, n_rest, _) = m.rest(s, offset_s);
        let zero = if n_rest >= MIN_REST_FRAMES {
            rest - s.base().estimate
        } else {
            let n = r.clone().step_by(stride).count() as f64;
            r.clone()
                .step_by(stride)
                .map(|j| m.values[j] - estimate(j))
                .sum::<f64>()
                / n
        };
        for j in r.step_by(stride) {
            f.sum_sq += (m.values[j] - zero - estimate(j)).powi(2);
            f.frames += 1;
        }
    }
    f
}

/// The offset (console time = measurement time + offset) that best matches
/// the measurement to the console's estimate, over every offset at which it
/// spans at least half of the steps' motion: a coarse scan over the whole
/// range, then finer around the best. Where two minima fit about as well
/// (repeated steps shifted by one), the one that explains more of the
/// motion wins.
fn search(m: &Measurement, steps: &[&RecordedStep]) -> Option<(f64, Fit)> {
    let motion_s: f64 = steps.iter().map(|s| s.end_s() - s.start_s).sum();
    let shortest = steps
        .iter()
        .map(|s| s.end_s() - s.start_s)
        .fold(f64::INFINITY, f64::min);
    let (lo, hi) = (
        steps[0].start_s - REST_FROM_S - m.last_s(),
        steps[steps.len() - 1].end_s() - m.first_s(),
    );
    let valid = |f: &Fit| f.covered_s >= 0.5 * motion_s - 1e-9 && f.frames >= 10;
    let rate = m.times_s.len() as f64 / (m.last_s() - m.first_s()).max(1e-9);
    let stride = ((rate * motion_s / 3000.0).ceil() as usize).max(1);
    let h = (shortest / 20.0).clamp(0.005, 0.05);
    let n = ((hi - lo) / h).ceil().max(0.0) as usize;
    let grid: Vec<(f64, Fit)> = (0..=n)
        .map(|k| {
            let o = lo + k as f64 * h;
            (o, fit(m, steps, o, stride))
        })
        .collect();
    let ok = |k: usize| valid(&grid[k].1);
    let minima: Vec<usize> = (0..grid.len())
        .filter(|&k| ok(k))
        .filter(|&k| {
            let r = grid[k].1.rms();
            (k == 0 || !ok(k - 1) || grid[k - 1].1.rms() >= r)
                && (k + 1 == grid.len() || !ok(k + 1) || grid[k + 1].1.rms() > r)
        })
        .collect();
    let best = minima
        .iter()
        .map(|&k| grid[k].1.rms())
        .fold(f64::INFINITY, f64::min);
    let &k = minima
        .iter()
        .filter(|&&k| grid[k].1.rms() <= 1.5 * best)
        .max_by(|&&a, &&b| {
            let (fa, fb) = (grid[a].1, grid[b].1);
            if (fa.covered_s - fb.covered_s).abs() > 1e-6 {
                fa.covered_s.total_cmp(&fb.covered_s)
            } else {
                fb.rms().total_cmp(&fa.rms())
            }
        })?;
    let refine = |centre: f64, half: f64, step: f64| -> (f64, Fit) {
        let n = (2.0 * half / step).round() as usize;
        (0..=n)
            .map(|i| centre - half + i as f64 * step)
            .map(|o| (o, fit(m, steps, o, 1)))
            .filter(|(_, f)| valid(f))
            .min_by(|a, b| a.1.rms().total_cmp(&b.1.rms()))
            .unwrap_or((centre, fit(m, steps, centre, 1)))
    };
    let (o, _) = refine(grid[k].0, 1.5 * h, 0.001);
    Some(refine(o, 0.0015, 0.0001))
}

/// The measurement's noise, from its frames at rest before the steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Noise {
    /// Standard deviation about each rest's mean (axis units).
    pub sd: f64,
    /// Rest frames it is estimated from.
    pub frames: usize,
    pub steps: usize,
}

impl Noise {
    /// Whether the noise hides an MAE: what it gives by itself is a third
    /// of it or more (it adds to every frame's error), so the MAE says more
    /// about the camera than about the robot.
    pub fn hides(&self, mae: f64) -> bool {
        self.implied_mae() * 3.0 >= mae
    }

    /// The mean absolute error the noise alone gives a perfectly tracking
    /// robot: a Gaussian's mean absolute value, sd * sqrt(2/pi), with the
    /// zero's own uncertainty (the mean of a rest's frames) added.
    pub fn implied_mae(&self) -> f64 {
        let per_step = self.frames as f64 / self.steps.max(1) as f64;
        self.sd * (2.0 / std::f64::consts::PI).sqrt() * (1.0 + 1.0 / per_step.max(1.0)).sqrt()
    }
}

/// A measurement aligned to a recording, and the steps' errors at its own
/// frames.
#[derive(Clone, Debug)]
pub struct Analysis {
    /// Console time minus measurement time, s.
    pub offset_s: f64,
    /// RMS difference between the measured displacement and the console's
    /// estimate over the analysed steps' motion.
    pub rms: f64,
    /// Frames compared.
    pub frames: usize,
    pub noise: Noise,
    /// The analysed steps.
    pub results: Vec<StepResult>,
    /// Steps the measurement does not fully cover, each with the reason.
    pub left_out: Vec<String>,
    /// Steps of this axis in the recording.
    pub steps_recorded: usize,
}

/// Why the measurement does not cover a step (its rest before, its motion
/// and its settling) at `offset_s`; times on both clocks. A camera samples:
/// ends within one frame interval of the step's count as covering it.
fn coverage_problem(
    m: &Measurement,
    s: &RecordedStep,
    offset_s: f64,
    frame_s: f64,
) -> Option<String> {
    let max_gap_s = (5.0 * frame_s).max(0.1);
    let (from, to) = (s.rest_s().0, s.end_s());
    let both = |t: f64| format!("{t:.2} s console time, {:.2} s camera time", t - offset_s);
    let label = format!("step {} ({})", s.step.index + 1, s.step.label());
    if m.first_s() + offset_s > from + frame_s {
        return Some(format!(
            "{label}: the measurement starts at {}, after the step's rest begins at {}",
            both(m.first_s() + offset_s),
            both(from)
        ));
    }
    if m.last_s() + offset_s < to - frame_s {
        return Some(format!(
            "{label}: the measurement ends at {}, before the step ends at {}",
            both(m.last_s() + offset_s),
            both(to)
        ));
    }
    let r = m.frames(from - offset_s, to - offset_s);
    let (lo, hi) = (r.start.saturating_sub(1), (r.end + 1).min(m.times_s.len()));
    if let Some(w) = m.times_s[lo..hi]
        .windows(2)
        .find(|w| w[1] - w[0] > max_gap_s)
    {
        return Some(format!(
            "{label}: the measurement has no frame for {:.2} s from {}",
            w[1] - w[0],
            both(w[0] + offset_s)
        ));
    }
    let (_, n, _) = m.rest(s, offset_s);
    if n < MIN_REST_FRAMES {
        return Some(format!(
            "{label}: {n} frames at rest before it, at least {MIN_REST_FRAMES} are needed for its zero"
        ));
    }
    None
}

/// Aligns the measurement to a recording read whole.
pub fn analyze(m: &Measurement, rec: &Recording) -> Result<Analysis, String> {
    let acceleration = recorded_acceleration(&rec.session).map_err(|e| e.to_string())?;
    analyze_steps(m, &Steps::of(rec.entries.iter().cloned(), acceleration))
}

/// Each axis's acceleration in the recording's configuration.
pub fn recorded_acceleration(session: &crate::record::SessionInfo) -> Result<PerAxis<f64>, String> {
    crate::config::Config::from_toml(&session.config_toml, "the recording's configuration")
        .map(|c| c.axes().map(|_, p| p.acceleration))
        .map_err(|e| {
            format!("cannot read the recording's configuration for the axes' accelerations: {e}")
        })
}

/// Aligns the measurement to the recording's steps and computes each
/// step's error at the measurement's frames; errors name what does not fit.
pub fn analyze_steps(m: &Measurement, all: &Steps) -> Result<Analysis, String> {
    let steps: Vec<&RecordedStep> = all
        .0
        .iter()
        .filter(|s| s.step.axis == m.axis && s.ticks.len() > 1)
        .collect();
    let axis_name = m.axis.name();
    let unit = m.axis.unit();
    if steps.is_empty() {
        return Err(format!(
            "{}: the recording has no completed {axis_name} step to compare it with",
            m.name
        ));
    }
    let motion_s: f64 = steps.iter().map(|s| s.end_s() - s.start_s).sum();
    let span_m = m.last_s() - m.first_s();
    if span_m < 0.5 * motion_s {
        return Err(format!(
            "{}: the measurement covers {span_m:.1} s (camera time {:.2} to {:.2} s), less than half of the {motion_s:.1} s the recording's {} {axis_name} step{} move and settle: the measurement is partial",
            m.name,
            m.first_s(),
            m.last_s(),
            steps.len(),
            if steps.len() == 1 { "" } else { "s" }
        ));
    }
    let distance = steps.iter().map(|s| s.step.distance).fold(0.0, f64::max);
    let limit = 0.1 * distance;
    let fits = |f: &Fit| f.rms() <= limit;
    let Some((offset_s, best)) = search(m, &steps) else {
        return Err(format!(
            "{}: no time offset lets the measurement span half of the {axis_name} steps' motion",
            m.name
        ));
    };
    if !fits(&best) {
        let flipped = search(&m.negated(), &steps).filter(|(_, f)| fits(f));
        return Err(match flipped {
            Some((o, f)) => format!(
                "{}: the measurement matches the recording only with its sign reversed (time offset {o:+.3} s, RMS difference {:.3} {unit}): the camera counts the other way; negate its values so that they count as the console does (insertion positive for translation)",
                m.name,
                f.rms()
            ),
            None => format!(
                "{}: the measurement does not match the recording: the best time offset ({offset_s:+.3} s) leaves an RMS difference of {:.2} {unit} from the console's estimate, above {limit:.1} {unit} (10 % of the step distance); is it the right file, axis and sign?",
                m.name,
                best.rms()
            ),
        });
    }
    let frame_s = m.median_interval_s();
    let mut left_out = Vec::new();
    let mut analysed = Vec::new();
    for s in &steps {
        match coverage_problem(m, s, offset_s, frame_s) {
            Some(p) => left_out.push(p),
            None => analysed.push(*s),
        }
    }
    let (mut ss, mut dof, mut rest_frames) = (0.0, 0usize, 0usize);
    let mut results = Vec::new();
    for s in &analysed {
        let (zero, n, dev) = m.rest(s, offset_s);
        ss += dev;
        dof += n - 1;
        rest_frames += n;
        let i0 = s.base().ideal;
        let samples = m
            .frames(s.start_s - offset_s, s.end_s() - offset_s)
            .map(|j| {
                let t = m.times_s[j] + offset_s;
                let at = s.at(t);
                StepSample {
                    t_s: t - s.start_s,
                    ideal: at.ideal - i0,
                    reference: at.reference,
                    measured: m.values[j] - zero,
                    handover: at.handover,
                }
            })
            .collect();
        results.push(StepResult {
            step: s.step.clone(),
            samples,
            handovers: s.handover_total,
        });
    }
    let analysed_fit = fit(m, &analysed, offset_s, 1);
    Ok(Analysis {
        offset_s,
        rms: if analysed.is_empty() {
            best.rms()
        } else {
            analysed_fit.rms()
        },
        frames: analysed_fit.frames,
        noise: Noise {
            sd: if dof > 0 {
                (ss / dof as f64).sqrt()
            } else {
                f64::NAN
            },
            frames: rest_frames,
            steps: analysed.len(),
        },
        results,
        left_out,
        steps_recorded: steps.len(),
    })
}
