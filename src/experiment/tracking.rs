//! The paper's motion-tracking protocol, run headless on the simulator:
//! command a constant velocity until the ideal profile (the commanded
//! velocity integrated over time) has covered the distance, then stop and
//! let the robot settle. The drive and the simulator step together in
//! simulated time, much faster than real time.

use crate::config::{Config, StrategyName};
use crate::drive::{Drive, Intent, last_period_velocity};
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
    pub ideal: PerAxis<f64>,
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
    pub strategy: StrategyName,
    pub control_period_ms: f64,
    pub trans_mm_s: Option<f64>,
    pub distance_mm: Option<f64>,
    pub rot_deg_s: Option<f64>,
    pub angle_deg: Option<f64>,
    /// Mean absolute error between measured and ideal profile.
    pub mae_mm: f64,
    pub mae_deg: f64,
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

/// Runs the protocol; `on_sample` sees every control tick.
pub fn run(
    config: &Config,
    strategy: StrategyName,
    spec: &TrackingSpec,
    mut on_sample: impl FnMut(&Sample),
) -> TrackingReport {
    let mut sim = SimRobot::from_config(config);
    let mut drive = Drive::with_strategy(config, strategy);
    let period = config.control_period_s();
    let moves = PerAxis::new(spec.trans, spec.rot);
    let motion_s = moves
        .iter()
        .filter_map(|(_, m)| m.map(|m| m.distance / m.velocity.abs()))
        .fold(0.0, f64::max);
    let end_s = motion_s + SETTLE_S;

    let mut ideal: PerAxis<f64> = PerAxis::new(0.0, 0.0);
    let mut abs_err_sum = PerAxis::new(0.0, 0.0);
    let mut max_err = PerAxis::new(0.0_f64, 0.0_f64);
    let mut samples = 0u64;
    let mut guard_interventions = 0;
    let mut shortfall_steps = 0;
    // Idle first, commanding nothing.
    let mut pre = 0.0;
    while pre < PRE_ROLL_S - 1e-12 {
        let out = drive.step(&Intent::velocity(0.0, 0.0), &sim.telemetry());
        sim.step(&out.setpoint, period);
        pre += period;
    }
    let handovers_before = drive.handovers();
    let mut worst_dip_pct: f64 = 0.0;
    let mut steady_since = PerAxis::new(f64::INFINITY, f64::INFINITY);
    let mut last_cmd = PerAxis::new(f64::NAN, f64::NAN);
    let mut last_pos = sim.instrument().map(|_, s| s.position);
    let mut t = 0.0;
    while t < end_s - 1e-12 {
        let telemetry = sim.telemetry();
        // Each axis moves until its ideal profile has covered its distance:
        // a step profile, the last period shortened to end exactly on it.
        let fraction = moves.map(|axis, m| match m {
            Some(m) if ideal[axis].abs() < m.distance - 1e-9 => {
                ((m.distance - ideal[axis].abs()) / (m.velocity.abs() * period)).min(1.0)
            }
            _ => 0.0,
        });
        let velocity = moves.map(|axis, m| {
            let (f, v) = (fraction[axis], m.map_or(0.0, |m| m.velocity));
            if f >= 1.0 {
                v
            } else if f <= 0.0 {
                0.0
            } else {
                last_period_velocity(v, f, config.axes()[axis].acceleration, period)
            }
        });
        let out = drive.step(
            &Intent {
                velocity,
                ..Intent::velocity(0.0, 0.0)
            },
            &telemetry,
        );
        sim.step(&out.setpoint, period);
        t += period;
        for axis in Axis::ALL {
            let v = moves[axis].map_or(0.0, |m| m.velocity);
            ideal[axis] +=
                drive.params().clamp_velocity(PerAxis::new(v, v))[axis] * fraction[axis] * period;
        }
        let inst = sim.instrument();
        // Dips: once a command has been steady for longer than the axis takes
        // to reach it, the instrument should move at it.
        for axis in Axis::ALL {
            let c = out.commanded[axis];
            if c != last_cmd[axis] {
                steady_since[axis] = t;
                last_cmd[axis] = c;
            }
            let a = config.axes()[axis].acceleration;
            let v = (inst[axis].position - last_pos[axis]) / period;
            if c != 0.0 && t - steady_since[axis] > c.abs() / a + 2.0 * period {
                worst_dip_pct = worst_dip_pct.max(100.0 * (c.abs() - v * c.signum()) / c.abs());
            }
            last_pos[axis] = inst[axis].position;
        }
        for axis in Axis::ALL {
            let e = (inst[axis].position - ideal[axis]).abs();
            abs_err_sum[axis] += e;
            max_err[axis] = max_err[axis].max(e);
        }
        samples += 1;
        if out.guard.any() {
            guard_interventions += 1;
        }
        if out.fell_short() {
            shortfall_steps += 1;
        }
        let tel = sim.telemetry();
        let cart = |c: CartId| CartSample {
            trans_mm: tel.carts[c].axes.trans.position,
            rot_deg: tel.carts[c].axes.rot.position,
            grip: tel.carts[c].grip,
        };
        on_sample(&Sample {
            time_s: t,
            commanded: out.commanded,
            ideal,
            actual: PerAxis::new(inst.trans.position, inst.rot.position),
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
    let inst = sim.instrument();
    TrackingReport {
        strategy,
        control_period_ms: config.control_period_ms,
        trans_mm_s: spec.trans.map(|m| m.velocity),
        distance_mm: spec.trans.map(|m| m.distance),
        rot_deg_s: spec.rot.map(|m| m.velocity),
        angle_deg: spec.rot.map(|m| m.distance),
        mae_mm: mae.trans,
        mae_deg: mae.rot,
        max_error_mm: max_err.trans,
        max_error_deg: max_err.rot,
        relative_error_pct: relative,
        handovers: drive.handovers() - handovers_before,
        fault_events: sim.faults().len(),
        faults: sim.faults().to_vec(),
        min_clamped_grippers: sim.min_clamped(),
        guard_interventions,
        shortfall_steps,
        worst_dip_pct,
        duration_s: t,
        travel_mm: inst.trans.position,
        travel_deg: inst.rot.position,
    }
}

/// Header of the CSV time series.
pub const CSV_HEADER: &str = "time_s,cmd_trans_mm_s,cmd_rot_deg_s,ideal_mm,actual_mm,ideal_deg,actual_deg,\
a_trans_mm,a_rot_deg,a_grip,a_role,b_trans_mm,b_rot_deg,b_grip,b_role,event";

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
        "{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{},{:.5},{:.5},{},{},{}",
        s.time_s,
        s.commanded.trans,
        s.commanded.rot,
        s.ideal.trans,
        s.actual.trans,
        s.ideal.rot,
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
