//! The paper's motion-tracking protocol on the simulator: command a
//! constant velocity until the ideal profile (the commanded velocity
//! integrated over time) has covered the distance, then stop and let the
//! robot settle. It runs through the console's own control loop (the same
//! path as the console and `roboevi experiment tracking`) in simulated
//! time, much faster than real time.

use super::{Pace, Pacer, Reference};
use crate::config::{Config, StrategyName};
use crate::control::{AxisJog, ControlLoop, OperatorCommand};
use crate::robot::{Axis, CartId, GripState, PerAxis};
use crate::sim::{FaultEvent, SimRobot};
use serde::Serialize;
use std::io::{self, Write};

/// Time the robot is left to settle after the motion, in the run and in
/// the error figures.
pub const SETTLE_S: f64 = 0.5;

/// Time at rest before the motion starts, as a console idles before the
/// operator moves: the follower reaches where the strategy keeps it. Not
/// part of the error figures or the reported duration.
pub const PRE_ROLL_S: f64 = 0.5;

/// One axis of a run: a velocity held over a distance (its magnitude).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Move {
    /// Axis units per second, signed.
    pub velocity: f64,
    /// Axis units, > 0.
    pub distance: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TrackingSpec {
    pub trans: Option<Move>,
    pub rot: Option<Move>,
}

/// One control tick of a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Sample {
    pub time_s: f64,
    pub commanded: PerAxis<f64>,
    /// The paper's instant ideal.
    pub ideal: PerAxis<f64>,
    /// The acceleration-limited command (`super::Ramp`), the error's
    /// reference.
    pub reference: PerAxis<f64>,
    pub actual: PerAxis<f64>,
    pub carts: [CartSample; 2],
    pub leader: CartId,
    pub handover: bool,
    pub guard: bool,
    /// The instrument was told to move slower than commanded.
    pub short: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CartSample {
    pub trans_mm: f64,
    pub rot_deg: f64,
    pub grip: GripState,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrackingReport {
    /// What it drove.
    pub robot: String,
    pub strategy: StrategyName,
    pub control_period_ms: f64,
    pub trans_mm_s: Option<f64>,
    pub distance_mm: Option<f64>,
    pub rot_deg_s: Option<f64>,
    pub angle_deg: Option<f64>,
    /// Mean absolute error between measured and the acceleration-limited
    /// command (`super::Ramp`).
    pub mae_mm: f64,
    pub mae_deg: f64,
    /// The same against the paper's instant ideal.
    pub ideal_mae_mm: f64,
    pub ideal_mae_deg: f64,
    pub max_error_mm: f64,
    pub max_error_deg: f64,
    /// MAE over the commanded travel, the largest of the moving axes.
    pub relative_error_pct: f64,
    pub handovers: u64,
    pub fault_events: usize,
    pub faults: Vec<FaultEvent>,
    pub min_clamped_grippers: usize,
    /// Control steps on which the drive's guard had to intervene.
    pub guard_interventions: u64,
    /// Control steps on which the instrument was told to move slower than
    /// commanded because a cart's stroke ran short.
    pub shortfall_steps: u64,
    /// Worst drop of the instrument's velocity below a steady command, in
    /// percent of the command (0 when the strategy keeps up): handovers
    /// that do not hold the velocity show here.
    pub worst_dip_pct: f64,
    pub duration_s: f64,
    /// Instrument travel actually achieved.
    pub travel_mm: f64,
    pub travel_deg: f64,
}

/// Runs the protocol through the console's own control loop on the
/// simulator, in simulated time; `on_sample` sees every control tick.
pub fn run(
    config: &Config,
    strategy: StrategyName,
    spec: &TrackingSpec,
    on_sample: impl FnMut(&Sample),
) -> TrackingReport {
    run_on(config, strategy, super::Robot::Simulator, spec, on_sample)
        .unwrap_or_else(|e| unreachable!("the in-process simulator always connects: {e}"))
}

/// The same on `robot`, in simulated time; an error if its link cannot be
/// made (a firmware that refuses the configuration).
pub fn run_on(
    config: &Config,
    strategy: StrategyName,
    robot: super::Robot,
    spec: &TrackingSpec,
    on_sample: impl FnMut(&Sample),
) -> Result<TrackingReport, String> {
    let mut config = config.clone();
    config.drive.strategy = strategy;
    let control = robot.control(&config)?;
    let mut report = run_with(&config, control, Pace::Virtual, spec, on_sample);
    report.robot = robot.describe();
    Ok(report)
}

/// The same on any control loop (its configuration `config`, its strategy
/// that of `config`), at either pace: on the simulator in simulated time,
/// or in real time over a link to firmware (then the measurement is the
/// console's own estimate, and the faults are those the firmware reports).
pub fn run_with(
    config: &Config,
    mut control: ControlLoop,
    pace: Pace,
    spec: &TrackingSpec,
    mut on_sample: impl FnMut(&Sample),
) -> TrackingReport {
    let strategy = config.drive.strategy;
    let period = config.control_period_s();
    let mut clock = Pacer::new(pace, period);
    let moves = PerAxis::new(spec.trans, spec.rot);
    let motion_s = moves
        .iter()
        .filter_map(|(_, m)| m.map(|m| m.distance / m.velocity.abs()))
        .fold(0.0, f64::max);
    let end_s = motion_s + SETTLE_S;

    let mut command = OperatorCommand::halt(0.0);
    command.halt = false;
    // A retraction starts as deep as it goes (the instrument's tip must not
    // leave the grippers), an insertion from where it was loaded.
    let retract_mm = spec
        .trans
        .filter(|m| m.velocity < 0.0)
        .map_or(0.0, |m| m.distance);
    command.inserted = (1, retract_mm + 1.0);
    // Idle first, commanding nothing, until the robot has answered well
    // for the pre-roll (a link to firmware first says hello and arms).
    let (mut now, last) =
        super::idle_until_ready(&mut control, &mut command, &mut clock, PRE_ROLL_S);
    let start_s = now;
    let (ideal0, truth0, handovers_before) = last
        .as_ref()
        .map_or((PerAxis::new(0.0, 0.0), PerAxis::new(0.0, 0.0), 0), |r| {
            (r.ideal, r.truth.unwrap_or(r.instrument), r.handovers)
        });
    command.jog = moves.map(|_, m| match m {
        Some(m) => AxisJog {
            velocity: m.velocity,
            since_s: start_s,
            until_s: start_s + m.distance / m.velocity.abs(),
            exact: false,
        },
        None => AxisJog::default(),
    });

    let mut abs_err_sum = PerAxis::new(0.0, 0.0);
    let mut ideal_err_sum = PerAxis::new(0.0, 0.0);
    let acceleration = control.acceleration();
    let mut references = acceleration.map(|axis, a| {
        last.as_ref().map_or(Reference::new(start_s, 0.0, a), |r| {
            Reference::new(r.time_s, super::commanded(r, axis), a)
        })
    });
    let mut max_err = PerAxis::new(0.0_f64, 0.0_f64);
    let mut samples = 0u64;
    let mut guard_interventions = 0;
    let mut shortfall_steps = 0;
    let mut handovers = 0;
    let mut worst_dip_pct: f64 = 0.0;
    let mut steady_since = PerAxis::new(f64::INFINITY, f64::INFINITY);
    let mut last_cmd = PerAxis::new(f64::NAN, f64::NAN);
    let mut last_pos = PerAxis::new(0.0, 0.0);
    let mut actual = PerAxis::new(0.0, 0.0);
    let mut reported_faults = Vec::new();
    let mut fewest_clamped = 2;
    let mut t = 0.0;
    while t < end_s - 1e-12 {
        command.issued_s = now;
        let r = control.tick(now, &command);
        reported_faults.extend(r.faults.iter().cloned());
        now = clock.next();
        t = now - start_s;
        let (Some(out), Some(tel)) = (r.drive, r.telemetry) else {
            continue;
        };
        fewest_clamped = fewest_clamped.min(
            CartId::ALL
                .iter()
                .filter(|&&c| tel.carts[c].grip == GripState::Clamped)
                .count(),
        );
        let ideal = r.ideal.map(|a, x| x - ideal0[a]);
        let reference = out
            .commanded
            .map(|axis, c| references[axis].at(r.time_s, c));
        actual = r.truth.unwrap_or(r.instrument).map(|a, x| x - truth0[a]);
        handovers = r.handovers - handovers_before;
        // Dips: once a command has been steady for longer than the axis takes
        // to reach it, the instrument should move at it. (The report comes
        // before the period it commands: its truth is where the last one
        // left the instrument.)
        for axis in Axis::ALL {
            let c = out.commanded[axis];
            if c != last_cmd[axis] {
                steady_since[axis] = t;
                last_cmd[axis] = c;
            }
            let a = config.axes()[axis].acceleration;
            let v = (actual[axis] - last_pos[axis]) / period;
            if c != 0.0 && t - steady_since[axis] > c.abs() / a + 3.0 * period {
                worst_dip_pct = worst_dip_pct.max(100.0 * (c.abs() - v * c.signum()) / c.abs());
            }
            last_pos[axis] = actual[axis];
        }
        for axis in Axis::ALL {
            let e = (actual[axis] - reference[axis]).abs();
            abs_err_sum[axis] += e;
            max_err[axis] = max_err[axis].max(e);
            ideal_err_sum[axis] += (actual[axis] - ideal[axis]).abs();
        }
        samples += 1;
        if out.guard.any() {
            guard_interventions += 1;
        }
        if out.fell_short() {
            shortfall_steps += 1;
        }
        let cart = |c: CartId| CartSample {
            trans_mm: tel.carts[c].axes.trans.position,
            rot_deg: tel.carts[c].axes.rot.position,
            grip: tel.carts[c].grip,
        };
        on_sample(&Sample {
            time_s: t - period,
            commanded: out.commanded,
            ideal,
            reference,
            actual,
            carts: [cart(CartId::A), cart(CartId::B)],
            leader: out.leader,
            handover: out.handover,
            guard: out.guard.any(),
            short: out.fell_short(),
        });
    }
    let n = samples.max(1) as f64;
    let mae = abs_err_sum.map(|_, s| s / n);
    let relative = moves
        .iter()
        .filter_map(|(axis, m)| m.map(|m| 100.0 * mae[axis] / m.distance))
        .fold(0.0, f64::max);
    // On the simulator its own record (each event with its time and
    // magnitude); over a link to firmware what the firmware reported.
    let sim = control.link().simulator();
    let faults = sim.map(|s| s.faults().to_vec()).unwrap_or_default();
    let fault_events = if sim.is_some() {
        faults.len()
    } else {
        reported_faults.len()
    };
    TrackingReport {
        robot: control.link_name(),
        strategy,
        control_period_ms: config.control_period_ms,
        trans_mm_s: spec.trans.map(|m| m.velocity),
        distance_mm: spec.trans.map(|m| m.distance),
        rot_deg_s: spec.rot.map(|m| m.velocity),
        angle_deg: spec.rot.map(|m| m.distance),
        mae_mm: mae.trans,
        mae_deg: mae.rot,
        ideal_mae_mm: ideal_err_sum.trans / n,
        ideal_mae_deg: ideal_err_sum.rot / n,
        max_error_mm: max_err.trans,
        max_error_deg: max_err.rot,
        relative_error_pct: relative,
        handovers,
        fault_events,
        faults,
        // The simulator checks every substep; elsewhere every telemetry.
        min_clamped_grippers: sim.map_or(fewest_clamped, SimRobot::min_clamped),
        guard_interventions,
        shortfall_steps,
        worst_dip_pct,
        duration_s: t,
        travel_mm: actual.trans,
        travel_deg: actual.rot,
    }
}

/// Header of the CSV time series.
pub const CSV_HEADER: &str = "time_s,cmd_trans_mm_s,cmd_rot_deg_s,ideal_mm,reference_mm,actual_mm,\
ideal_deg,reference_deg,actual_deg,a_trans_mm,a_rot_deg,a_grip,a_role,b_trans_mm,b_rot_deg,b_grip,b_role,event";

pub fn write_csv_row(w: &mut impl Write, s: &Sample) -> io::Result<()> {
    let role = |c: CartId| if s.leader == c { "leader" } else { "follower" };
    let event = if s.handover {
        "handover"
    } else if s.guard {
        "guard"
    } else if s.short {
        "short"
    } else {
        ""
    };
    let [a, b] = s.carts;
    writeln!(
        w,
        "{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{:.5},{:.5},{},{},{}",
        s.time_s,
        s.commanded.trans,
        s.commanded.rot,
        s.ideal.trans,
        s.reference.trans,
        s.actual.trans,
        s.ideal.rot,
        s.reference.rot,
        s.actual.rot,
        a.trans_mm,
        a.rot_deg,
        a.grip.label(),
        role(CartId::A),
        b.trans_mm,
        b.rot_deg,
        b.grip.label(),
        role(CartId::B),
        event
    )
}
