//! The drive benchmark: the highest velocity a strategy holds continuously
//! on the simulator, found by search.
//!
//! A velocity is held when a tracking run at it ends with a relative
//! tracking error under 1 %, zero fault events, at least one gripper clamped
//! at every substep, and the instrument never told to move slower than
//! commanded (a strategy that falls behind has to slow the leader before its
//! stroke runs out, so a shortfall means the velocity was not held) nor a
//! command corrected by the drive's guard. The search scans upwards in small steps and
//! reports the highest velocity below the first one that is not held, refined
//! by bisection: it never assumes that holding is monotone beyond that.

use crate::config::{Config, StrategyName};
use crate::experiment::Robot;
use crate::experiment::tracking::{self, Move, TrackingReport, TrackingSpec};
use serde::Serialize;

/// The motions of the benchmark.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Motion {
    /// Translation over 200 mm.
    Translation,
    /// Rotation over 720 deg.
    Rotation,
    /// Both at once, each at the same fraction of its bound.
    Combined,
}

pub const TRANSLATION_MM: f64 = 200.0;
pub const ROTATION_DEG: f64 = 720.0;

/// Relative tracking error a held velocity stays under.
pub const MAX_RELATIVE_ERROR_PCT: f64 = 1.0;

/// Whether `report` shows the velocity held.
pub fn held(report: &TrackingReport) -> bool {
    report.relative_error_pct < MAX_RELATIVE_ERROR_PCT
        && report.fault_events == 0
        && report.min_clamped_grippers >= 1
        && report.guard_interventions == 0
        && report.shortfall_steps == 0
}

/// A configuration that lets the operator command any speed the axes can
/// reach, so the search is not cut off by the configured limits.
pub fn unlimited(config: &Config) -> Config {
    let mut c = config.clone();
    c.translation.velocity_limit_mm_s = c.translation.return_speed_mm_s;
    c.rotation.velocity_limit_deg_s = c.rotation.return_speed_deg_s;
    // The control loop holds the instrument to its own profile's limits too.
    for i in &mut c.instruments {
        i.velocity_limit_mm_s = c.translation.velocity_limit_mm_s;
        i.velocity_limit_deg_s = c.rotation.velocity_limit_deg_s;
    }
    c
}

/// Tracking spec for `motion` at `scale` times `reference` (mm/s, deg/s).
pub fn spec(motion: Motion, scale: f64, reference: (f64, f64)) -> TrackingSpec {
    let trans = Some(Move {
        velocity: scale * reference.0,
        distance: TRANSLATION_MM,
    });
    let rot = Some(Move {
        velocity: scale * reference.1,
        distance: ROTATION_DEG,
    });
    match motion {
        Motion::Translation => TrackingSpec { trans, rot: None },
        Motion::Rotation => TrackingSpec { trans: None, rot },
        Motion::Combined => TrackingSpec { trans, rot },
    }
}

/// Runs `motion` at `scale` x `reference`.
pub fn run_at(
    config: &Config,
    strategy: StrategyName,
    robot: Robot,
    motion: Motion,
    scale: f64,
    reference: (f64, f64),
) -> Result<TrackingReport, String> {
    tracking::run_on(
        &unlimited(config),
        strategy,
        robot,
        &spec(motion, scale, reference),
        |_| {},
    )
}

/// Highest scale of `reference` that is held, searched in steps of `step`
/// up to `max_scale`, then refined by bisection to `step / 16`. Returns the
/// scale and the report of the run at that scale (None if even the first
/// step is not held).
pub fn max_held_scale(
    config: &Config,
    strategy: StrategyName,
    robot: Robot,
    motion: Motion,
    reference: (f64, f64),
    step: f64,
    max_scale: f64,
) -> Result<Option<(f64, TrackingReport)>, String> {
    let mut best: Option<(f64, TrackingReport)> = None;
    let mut scale = step;
    let mut failed_at = None;
    while scale <= max_scale + 1e-12 {
        let r = run_at(config, strategy, robot, motion, scale, reference)?;
        if held(&r) {
            best = Some((scale, r));
        } else {
            failed_at = Some(scale);
            break;
        }
        scale += step;
    }
    let Some((mut lo, mut lo_report)) = best else {
        return Ok(None);
    };
    if let Some(mut hi) = failed_at {
        while hi - lo > step / 16.0 {
            let mid = 0.5 * (lo + hi);
            let r = run_at(config, strategy, robot, motion, mid, reference)?;
            if held(&r) {
                lo = mid;
                lo_report = r;
            } else {
                hi = mid;
            }
        }
    }
    Ok(Some((lo, lo_report)))
}

/// The paper's protocol velocities, per axis.
pub const PROTOCOL_MM_S: [f64; 4] = [5.0, 10.0, 15.0, 19.0];
pub const PROTOCOL_DEG_S: [f64; 4] = [5.0, 20.0, 35.0, 52.0];

/// The combined bound along `bound` (mm/s, deg/s) for the strategy's
/// homing, as a fraction of it: the shared cycle, with the stall horizon
/// of the simulator (a setpoint's lifetime, no link delay).
pub fn combined_fraction(config: &Config, strategy: StrategyName, bound: (f64, f64)) -> f64 {
    crate::config::limits::combined_bound(
        crate::robot::PerAxis::new(bound.0, bound.1),
        &config.axes(),
        strategy.homing(),
        crate::protocol::setpoint_ttl_s(config.control_period_s()),
    )
}

/// The bound a strategy aims at, per axis (mm/s, deg/s).
pub fn strategy_bound(config: &Config, strategy: StrategyName) -> (f64, f64) {
    let axes = config.axes();
    let homing = strategy.homing();
    (
        crate::config::limits::acceleration_bound(&axes.trans, homing),
        crate::config::limits::acceleration_bound(&axes.rot, homing),
    )
}

/// One row of the drive benchmark: what a strategy holds for a motion at a
/// control period.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HeldRow {
    pub motion: Motion,
    pub control_period_ms: f64,
    pub strategy: StrategyName,
    /// Highest velocity held (translation mm/s, rotation deg/s; both for
    /// combined motion), 0 if none.
    pub held_mm_s: Option<f64>,
    pub held_deg_s: Option<f64>,
    pub bound_mm_s: Option<f64>,
    pub bound_deg_s: Option<f64>,
    /// Held velocity over the bound, percent (the lower of the two axes).
    pub pct_of_bound: f64,
    /// Handovers per 200 mm or per 360 deg at the held velocity.
    pub handovers_per_200_mm: Option<f64>,
    pub handovers_per_360_deg: Option<f64>,
    pub worst_dip_pct: f64,
    pub relative_error_pct: f64,
}

/// Tracking at one of the paper's protocol velocities.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ProtocolRow {
    pub strategy: StrategyName,
    pub axis: crate::robot::Axis,
    /// mm/s or deg/s.
    pub velocity: f64,
    pub handovers_per_200_mm: Option<f64>,
    pub handovers_per_360_deg: Option<f64>,
    pub relative_error_pct: f64,
    pub worst_dip_pct: f64,
    pub fault_events: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DriveBench {
    /// What it drove.
    pub robot: String,
    pub held: Vec<HeldRow>,
    /// adaptive / paper, per motion and period, from `held`.
    pub ratios: Vec<(Motion, f64, f64)>,
    pub protocol: Vec<ProtocolRow>,
}

pub const BENCH_PERIODS_MS: [f64; 3] = [13.0, 5.0, 1.0];

/// Runs the whole drive benchmark on `config`'s robot.
pub fn drive(config: &Config, robot: Robot) -> Result<DriveBench, String> {
    let mut held = Vec::new();
    let mut ratios = Vec::new();
    for motion in [Motion::Translation, Motion::Rotation, Motion::Combined] {
        for period in BENCH_PERIODS_MS {
            let mut c = config.clone();
            c.control_period_ms = period;
            let mut pct = [0.0; 2];
            for (i, strategy) in [StrategyName::Paper, StrategyName::Adaptive]
                .into_iter()
                .enumerate()
            {
                let bound = strategy_bound(&c, strategy);
                // Search in fractions of the strategy's own bound.
                let found = max_held_scale(&c, strategy, robot, motion, bound, 0.01, 1.2)?;
                let (scale, report) = match found {
                    Some((s, r)) => (s, Some(r)),
                    None => (0.0, None),
                };
                let per = |distance: Option<f64>, norm: f64| {
                    report
                        .as_ref()
                        .and(distance)
                        .map(|d| report.as_ref().map_or(0.0, |r| r.handovers as f64) * norm / d)
                };
                let (t, r) = match motion {
                    Motion::Translation => (true, false),
                    Motion::Rotation => (false, true),
                    Motion::Combined => (true, true),
                };
                pct[i] = 100.0 * scale;
                // Both axes share one handover cycle: their bound together
                // is that of the shared cycle along the same direction.
                let combined = if motion == Motion::Combined {
                    combined_fraction(&c, strategy, bound)
                } else {
                    1.0
                };
                held.push(HeldRow {
                    motion,
                    control_period_ms: period,
                    strategy,
                    held_mm_s: t.then_some(scale * bound.0),
                    held_deg_s: r.then_some(scale * bound.1),
                    bound_mm_s: t.then_some(combined * bound.0),
                    bound_deg_s: r.then_some(combined * bound.1),
                    pct_of_bound: 100.0 * scale / combined,
                    handovers_per_200_mm: if t && !r {
                        per(Some(TRANSLATION_MM), 200.0)
                    } else {
                        None
                    },
                    handovers_per_360_deg: if r && !t {
                        per(Some(ROTATION_DEG), 360.0)
                    } else {
                        None
                    },
                    worst_dip_pct: report.as_ref().map_or(0.0, |r| r.worst_dip_pct),
                    relative_error_pct: report.as_ref().map_or(0.0, |r| r.relative_error_pct),
                });
            }
            // Same units: the fractions are of different bounds.
            let paper = strategy_bound(&c, StrategyName::Paper);
            let adaptive = strategy_bound(&c, StrategyName::Adaptive);
            let ratio = |p: f64, a: f64, pb: f64, ab: f64| {
                if p > 0.0 {
                    (a * ab) / (p * pb)
                } else {
                    f64::INFINITY
                }
            };
            let r = match motion {
                Motion::Rotation => ratio(pct[0], pct[1], paper.1, adaptive.1),
                _ => ratio(pct[0], pct[1], paper.0, adaptive.0),
            };
            ratios.push((motion, period, r));
        }
    }
    let mut protocol = Vec::new();
    for strategy in [StrategyName::Paper, StrategyName::Adaptive] {
        for (axis, velocities) in [
            (crate::robot::Axis::Translation, PROTOCOL_MM_S),
            (crate::robot::Axis::Rotation, PROTOCOL_DEG_S),
        ] {
            for v in velocities {
                let spec = match axis {
                    crate::robot::Axis::Translation => TrackingSpec {
                        trans: Some(Move {
                            velocity: v,
                            distance: TRANSLATION_MM,
                        }),
                        rot: None,
                    },
                    crate::robot::Axis::Rotation => TrackingSpec {
                        trans: None,
                        rot: Some(Move {
                            velocity: v,
                            distance: 360.0,
                        }),
                    },
                };
                // With the configured limits: what the operator gets.
                let r = tracking::run_on(config, strategy, robot, &spec, |_| {})?;
                protocol.push(ProtocolRow {
                    strategy,
                    axis,
                    velocity: v,
                    handovers_per_200_mm: (axis == crate::robot::Axis::Translation)
                        .then_some(r.handovers as f64),
                    handovers_per_360_deg: (axis == crate::robot::Axis::Rotation)
                        .then_some(r.handovers as f64),
                    relative_error_pct: r.relative_error_pct,
                    worst_dip_pct: r.worst_dip_pct,
                    fault_events: r.fault_events,
                });
            }
        }
    }
    Ok(DriveBench {
        robot: robot.describe(),
        held,
        ratios,
        protocol,
    })
}

fn motion_name(m: Motion) -> &'static str {
    match m {
        Motion::Translation => "translation 200 mm",
        Motion::Rotation => "rotation 720 deg",
        Motion::Combined => "combined",
    }
}

/// The benchmark as text tables.
pub fn drive_text(b: &DriveBench) -> String {
    let mut s = format!(
        "Highest velocity held (relative tracking error < 1 %, no fault event, a gripper clamped\n\
         at every instant, the instrument never slowed), found by search on {}:\n\n",
        b.robot
    );
    s += &format!(
        "{:<19} {:>6}  {:<9} {:>24}  {:>24}  {:>7}  {:>10}  {:>6}\n",
        "motion", "period", "strategy", "held", "bound", "% bound", "handovers", "dip"
    );
    let fmt_pair = |t: Option<f64>, r: Option<f64>| match (t, r) {
        (Some(t), Some(r)) => format!("{t:.1} mm/s + {r:.1} deg/s"),
        (Some(t), None) => format!("{t:.1} mm/s"),
        (None, Some(r)) => format!("{r:.1} deg/s"),
        (None, None) => "-".into(),
    };
    for h in &b.held {
        let handovers = match (h.handovers_per_200_mm, h.handovers_per_360_deg) {
            (Some(n), _) => format!("{n:.1}/200mm"),
            (_, Some(n)) => format!("{n:.1}/360deg"),
            _ => "-".into(),
        };
        s += &format!(
            "{:<19} {:>3} ms  {:<9} {:>24}  {:>24}  {:>6.1}%  {:>10}  {:>5.2}%\n",
            motion_name(h.motion),
            h.control_period_ms,
            h.strategy.as_str(),
            fmt_pair(h.held_mm_s, h.held_deg_s),
            fmt_pair(h.bound_mm_s, h.bound_deg_s),
            h.pct_of_bound,
            handovers,
            h.worst_dip_pct
        );
    }
    s += "\nadaptive / paper, held velocity, same run:\n";
    for (m, p, r) in &b.ratios {
        // Where `paper` holds nothing there is no ratio to give.
        let r = if r.is_finite() {
            format!("{r:.2}x")
        } else {
            "- (paper holds none)".into()
        };
        s += &format!("  {:<19} {:>3} ms  {r}\n", motion_name(*m), p);
    }
    s += "\nAt the paper's protocol velocities (200 mm, 360 deg):\n";
    s += &format!(
        "{:<9} {:>12}  {:>10}  {:>10}  {:>7}  {:>6}\n",
        "strategy", "velocity", "handovers", "rel. error", "dip", "faults"
    );
    for p in &b.protocol {
        let (v, n) = match p.axis {
            crate::robot::Axis::Translation => (
                format!("{} mm/s", p.velocity),
                p.handovers_per_200_mm.unwrap_or(0.0),
            ),
            crate::robot::Axis::Rotation => (
                format!("{} deg/s", p.velocity),
                p.handovers_per_360_deg.unwrap_or(0.0),
            ),
        };
        s += &format!(
            "{:<9} {:>12}  {:>10.0}  {:>9.3}%  {:>6.2}%  {:>6}\n",
            p.strategy.as_str(),
            v,
            n,
            p.relative_error_pct,
            p.worst_dip_pct,
            p.fault_events
        );
    }
    s.trim_end().to_string()
}

/// The control loop's timing on this machine: the period error of the real
/// control thread (on the simulator, jogging), with `load` busy processes
/// loading the cores.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LoopBench {
    pub seconds: f64,
    pub load: u32,
    pub periods: usize,
    pub period_ms: f64,
    /// Error of each period between two control steps against the nominal
    /// one, absolute: median, 99th percentile, worst.
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// Periods more than 10 ms late (the firmware's setpoints live 10 ms).
    pub late_over_10_ms: usize,
    pub realtime: bool,
    pub memory_locked: bool,
    /// The serial port measured over, if not the built-in simulator.
    pub port: Option<String>,
    /// Each episode of a link error during the measurement (over serial: a
    /// firmware watchdog trip, telemetry late or lost), by its message.
    pub link_errors: Vec<String>,
}

/// Busy processes: this program spinning (`bench spin`), one per `n`.
struct Load(Vec<std::process::Child>);

impl Load {
    fn start(n: u32, seconds: f64) -> Result<Load, String> {
        let exe = std::env::current_exe().map_err(|e| format!("cannot start the load: {e}"))?;
        let mut children = Vec::new();
        for _ in 0..n {
            let child = std::process::Command::new(&exe)
                .args(["bench", "spin", "--seconds", &format!("{}", seconds + 5.0)])
                .stdin(std::process::Stdio::null())
                .stdout(std::process::Stdio::null())
                .spawn()
                .map_err(|e| format!("cannot start the load: {e}"))?;
            children.push(child);
        }
        Ok(Load(children))
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Spins for `seconds`: the load of `bench loop --load`.
pub fn spin(seconds: f64) {
    let end = std::time::Instant::now() + std::time::Duration::from_secs_f64(seconds);
    let mut x = 0u64;
    while std::time::Instant::now() < end {
        for _ in 0..10_000 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    }
}

pub fn control_loop(
    config: &Config,
    seconds: f64,
    load: u32,
    realtime: bool,
    port: Option<&str>,
) -> Result<LoopBench, String> {
    use crate::control::{AxisJog, Clock, ControlLoop, ControlThread, OperatorCommand, StopLatch};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};
    let clock = Clock::start();
    let link: Box<dyn crate::link::Link> = match port {
        None => Box::new(crate::link::SimLink::new(config)),
        Some(path) => Box::new(crate::link::serial::SerialLink::connect(
            path, 115_200, config, clock,
        )?),
    };
    let _load = Load::start(load, seconds)?;
    let control = ControlLoop::new(config, link);
    let period_s = control.period_s();
    // Filled by the control thread; room for every step, so that the
    // measurement allocates nothing while it runs.
    let steps = Arc::new(Mutex::new(Vec::with_capacity(
        (seconds / period_s) as usize + 1000,
    )));
    let timing = Arc::new(Mutex::new(None));
    // Steps are counted over the window only, not the halt after it.
    let measuring = Arc::new(std::sync::atomic::AtomicBool::new(true));
    // Each episode of a link error (a firmware watchdog trip, telemetry
    // late), by its message; the run re-arms after each, as an operator
    // would, so that it goes on measuring.
    let episodes: Arc<Mutex<Vec<String>>> = Arc::new(Mutex::new(Vec::with_capacity(64)));
    let in_error = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (s, t, m) = (steps.clone(), timing.clone(), measuring.clone());
    let (ep, err) = (episodes.clone(), in_error.clone());
    let thread = ControlThread::spawn_with(
        control,
        clock,
        Arc::new(StopLatch::default()),
        realtime,
        move |report| {
            if let Ok(mut s) = s.lock() {
                if m.load(std::sync::atomic::Ordering::Relaxed) && s.len() < s.capacity() {
                    s.push(Instant::now());
                }
            }
            if let Ok(mut t) = t.lock() {
                *t = report.timing;
            }
            let failing = report.link_error.is_some();
            if failing
                && !err.swap(true, std::sync::atomic::Ordering::Relaxed)
                && m.load(std::sync::atomic::Ordering::Relaxed)
            {
                if let (Ok(mut e), Some(why)) = (ep.lock(), &report.link_error) {
                    e.push(why.to_string());
                }
            }
            if !failing {
                err.store(false, std::sync::atomic::Ordering::Relaxed);
            }
            true
        },
    );
    let mut arm_seq = 0;
    // Jogging back and forth, as an operator does: handovers throughout.
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        let now = clock.now_s();
        let dir = if ((now / 4.0) as u64).is_multiple_of(2) {
            1.0
        } else {
            -1.0
        };
        let jog = |v: f64| AxisJog {
            velocity: v * dir,
            until_s: now + 0.2,
            since_s: now,
            exact: false,
        };
        let mut c = OperatorCommand::halt(now);
        c.halt = false;
        c.jog.trans = jog(10.0);
        c.jog.rot = jog(30.0);
        if in_error.load(std::sync::atomic::Ordering::Relaxed) {
            arm_seq += 1;
        }
        c.arm_seq = arm_seq;
        thread.send(c);
        std::thread::sleep(Duration::from_millis(50));
    }
    measuring.store(false, std::sync::atomic::Ordering::Relaxed);
    thread.shutdown();
    let times = steps.lock().map(|s| s.clone()).unwrap_or_default();
    let timing = timing.lock().ok().and_then(|t| *t).unwrap_or_default();
    let mut errors: Vec<f64> = times
        .windows(2)
        .map(|w| ((w[1] - w[0]).as_secs_f64() - period_s).abs() * 1e3)
        .collect();
    errors.sort_by(f64::total_cmp);
    let at = |p: f64| {
        errors
            .get(((errors.len() as f64 - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    Ok(LoopBench {
        seconds,
        load,
        periods: errors.len(),
        period_ms: period_s * 1e3,
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        max_ms: errors.last().copied().unwrap_or(0.0),
        late_over_10_ms: errors.iter().filter(|&&e| e > 10.0).count(),
        realtime: timing.realtime,
        memory_locked: timing.memory_locked,
        port: port.map(str::to_string),
        link_errors: episodes.lock().map(|e| e.clone()).unwrap_or_default(),
    })
}

pub fn loop_text(b: &LoopBench) -> String {
    format!(
        "control loop, {:.0} s at {:.1} ms with {} busy process{} on {} core{}: period error p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; {} periods over 10 ms late of {}; real-time scheduling {}, memory {}",
        b.seconds,
        b.period_ms,
        b.load,
        if b.load == 1 { "" } else { "es" },
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        if std::thread::available_parallelism().map_or(1, |n| n.get()) == 1 {
            ""
        } else {
            "s"
        },
        b.p50_ms,
        b.p99_ms,
        b.max_ms,
        b.late_over_10_ms,
        b.periods,
        if b.realtime { "granted" } else { "not granted" },
        if b.memory_locked {
            "locked"
        } else {
            "not locked"
        },
    ) + &match &b.port {
        None => String::new(),
        Some(p) => format!(
            "; over serial {p}: {} link error{}{}",
            b.link_errors.len(),
            if b.link_errors.len() == 1 { "" } else { "s" },
            if b.link_errors.is_empty() {
                String::new()
            } else {
                format!(" ({})", b.link_errors.join("; "))
            }
        ),
    }
}

/// One run of the tracking protocol over the serial link to `roboevi
/// firmware-sim` in its own process, in real time.
#[derive(Clone, Debug, Serialize)]
pub struct SerialRow {
    pub firmware_cycle_ms: u16,
    pub trans_mm_s: f64,
    pub distance_mm: f64,
    pub handovers: u64,
    /// Control steps on which the drive slowed the instrument.
    pub shortfall_steps: u64,
    /// From the console's own estimate (a real robot has no other).
    pub mae_mm: f64,
    pub relative_error_pct: f64,
    /// How far the instrument went (the console's estimate): short of the
    /// distance where the robot could not move as fast as it was told.
    pub travelled_mm: f64,
    pub fault_events: usize,
    pub min_clamped_grippers: usize,
    pub duration_s: f64,
}

/// A reversal of translation over the serial link, in real time: the
/// stall and shortfall of `bench transients` for one case.
#[derive(Clone, Debug, Serialize)]
pub struct SerialChange {
    pub firmware_cycle_ms: u16,
    pub change: String,
    pub phase: f64,
    pub stall_ms: f64,
    pub shortfall_mm: f64,
    pub faults: usize,
}

/// What `bench serial` measured.
#[derive(Clone, Debug, Serialize)]
pub struct SerialBench {
    pub rows: Vec<SerialRow>,
    pub changes: Vec<SerialChange>,
}

/// Starts `roboevi firmware-sim` at firmware cycle `cycle` (with
/// `config_path` passed on, so both sides describe the same robot), gives
/// `run` a control loop over the serial link to it and its clock, and stops
/// it again.
#[cfg(unix)]
fn with_firmware_sim<T>(
    config: &Config,
    config_path: Option<&std::path::Path>,
    cycle: u16,
    run: impl FnOnce(crate::control::ControlLoop, crate::control::Clock) -> T,
) -> Result<T, String> {
    use crate::control::{Clock, ControlLoop};
    use crate::link::serial::SerialLink;
    use std::io::BufRead;
    let exe = std::env::current_exe().map_err(|e| format!("cannot find this program: {e}"))?;
    let mut cmd = std::process::Command::new(&exe);
    if let Some(p) = config_path {
        cmd.arg("--config").arg(p);
    }
    let mut child = cmd
        .args(["firmware-sim", "--referenced", "--cycle-ms"])
        .arg(cycle.to_string())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start the firmware simulator: {e}"))?;
    // Its first line names the device: "... on /dev/pts/N". Its output
    // stays open for the run (it writes more, and a closed pipe ends it).
    let mut line = String::new();
    let mut output = child.stdout.take().map(std::io::BufReader::new);
    let read = output.as_mut().map(|out| out.read_line(&mut line));
    let path = line
        .trim()
        .rsplit(' ')
        .next()
        .unwrap_or_default()
        .to_string();
    let result = match read {
        Some(Ok(_)) if path.starts_with('/') => {
            let clock = Clock::start();
            SerialLink::connect(&path, 115_200, config, clock)
                .map(|link| run(ControlLoop::new(config, Box::new(link)), clock))
        }
        _ => Err(format!(
            "the firmware simulator did not say its device: {:?}",
            line.trim()
        )),
    };
    let _ = child.kill();
    let _ = child.wait();
    drop(output);
    result
}

/// Runs translation at `trans_mm_s` over `distance_mm` with the configured
/// strategy, over a pseudo-terminal to a firmware simulator started for
/// each cycle in `cycles_ms`, and then a reversal of translation at
/// `trans_mm_s` (at `REVERSAL_PHASE` of the cycle) at the first cycle.
#[cfg(unix)]
pub fn serial(
    config: &Config,
    config_path: Option<&std::path::Path>,
    cycles_ms: &[u16],
    trans_mm_s: f64,
    distance_mm: f64,
) -> Result<SerialBench, String> {
    use crate::experiment::Pace;
    use crate::experiment::transients::{Change, run_case_with};
    let spec = TrackingSpec {
        trans: Some(Move {
            velocity: trans_mm_s,
            distance: distance_mm,
        }),
        rot: None,
    };
    let mut rows = Vec::new();
    for &cycle in cycles_ms {
        let r = with_firmware_sim(config, config_path, cycle, |control, clock| {
            tracking::run_with(config, control, Pace::RealTime(clock), &spec, |_| {})
        })?;
        rows.push(SerialRow {
            firmware_cycle_ms: cycle,
            trans_mm_s,
            distance_mm,
            handovers: r.handovers,
            shortfall_steps: r.shortfall_steps,
            mae_mm: r.mae_mm,
            relative_error_pct: r.relative_error_pct,
            travelled_mm: r.travel_mm,
            fault_events: r.fault_events,
            min_clamped_grippers: r.min_clamped_grippers,
            duration_s: r.duration_s,
        });
    }
    let mut changes = Vec::new();
    if let Some(&cycle) = cycles_ms.first() {
        let fraction = trans_mm_s / config.translation.velocity_limit_mm_s;
        let change = Change {
            name: format!("reverse translation at {trans_mm_s} mm/s"),
            before: crate::robot::PerAxis::new(fraction, 0.0),
            after: vec![(0.0, crate::robot::PerAxis::new(-fraction, 0.0))],
        };
        let c = with_firmware_sim(config, config_path, cycle, |control, clock| {
            run_case_with(
                config,
                control,
                Pace::RealTime(clock),
                &change,
                REVERSAL_PHASE,
                |_, _| {},
            )
        })?;
        changes.push(SerialChange {
            firmware_cycle_ms: cycle,
            change: c.change,
            phase: c.phase,
            stall_ms: c.stall_ms,
            shortfall_mm: c.shortfall_mm,
            faults: c.faults,
        });
    }
    Ok(SerialBench { rows, changes })
}

/// Where in the handover cycle `bench serial`'s reversal comes.
pub const REVERSAL_PHASE: f64 = 0.3;

pub fn serial_text(b: &SerialBench) -> String {
    let rows = &b.rows;
    let mut s = String::from(
        "Over the serial link to roboevi firmware-sim (a pseudo-terminal), in real time:\n\n\
         firmware cycle   velocity   distance  travelled  handovers  slowed steps    MAE mm  rel. error  faults  clamped\n",
    );
    for r in rows {
        s += &format!(
            "{:>11} ms {:>6.1} mm/s {:>7.0} mm {:>7.1} mm {:>10} {:>13} {:>9.3} {:>10.3}% {:>7} {:>8}\n",
            r.firmware_cycle_ms,
            r.trans_mm_s,
            r.distance_mm,
            r.travelled_mm,
            r.handovers,
            r.shortfall_steps,
            r.mae_mm,
            r.relative_error_pct,
            r.fault_events,
            r.min_clamped_grippers
        );
    }
    for c in &b.changes {
        s += &format!(
            "\n{} at {:.1} of the cycle, firmware cycle {} ms: stall {:.0} ms, shortfall {:.3} mm, {} faults\n",
            c.change, c.phase, c.firmware_cycle_ms, c.stall_ms, c.shortfall_mm, c.faults
        );
    }
    s
}
