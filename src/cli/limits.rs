//! `roboevi limits`: the velocity bounds of the configured hardware, per
//! axis and for both axes together.

use crate::config::Config;
use crate::config::limits::{self, AxisBounds, Homing};
use crate::robot::PerAxis;

/// Rotation over translation, as fractions of each axis's whole-stroke
/// bound, for the combined curve: translation alone to rotation alone.
pub const CURVE_RATIOS: [f64; 9] = [0.0, 0.25, 0.5, 0.75, 1.0, 1.333, 2.0, 4.0, f64::INFINITY];

/// The combined bound of `c`'s hardware (whole stroke, ends kept, the
/// stall horizon of its control period) along a ratio of rotation to
/// translation, each as a fraction of its single-axis whole-stroke bound:
/// (mm/s, deg/s).
pub fn combined_at(c: &Config, ratio: f64) -> PerAxis<f64> {
    let axes = c.axes();
    let single = single(c);
    let direction = if ratio.is_infinite() {
        PerAxis::new(0.0, single.rot)
    } else {
        PerAxis::new(single.trans, ratio * single.rot)
    };
    let horizon = limits::stall_horizon_s(c.control_period_s());
    let k = limits::combined_bound(direction, &axes, Homing::WholeStroke, horizon);
    direction.map(|_, d| k * d)
}

/// The single-axis whole-stroke bounds (mm/s, deg/s).
fn single(c: &Config) -> PerAxis<f64> {
    let axes = c.axes();
    PerAxis::new(
        limits::acceleration_bound(&axes.trans, Homing::WholeStroke),
        limits::acceleration_bound(&axes.rot, Homing::WholeStroke),
    )
}

/// The combined section of the text: the bound at the configured limits'
/// ratio and the curve.
fn combined_text(c: &Config) -> String {
    let axes = c.axes();
    let one = single(c);
    let limits_ratio =
        (axes.rot.velocity_limit / one.rot) / (axes.trans.velocity_limit / one.trans);
    let at_limits = combined_at(c, limits_ratio);
    let mut s = format!(
        "\n\nBoth axes at once share one handover cycle (whole stroke, ends kept, {:.0} ms stall horizon).\n\
         At the velocity limits' ratio: {:.1} mm/s with {:.1} deg/s, {:.0} % of the limits ({:.0} % of the single-axis bounds).\n\n",
        limits::stall_horizon_s(c.control_period_s()) * 1000.0,
        at_limits.trans,
        at_limits.rot,
        100.0 * at_limits.trans / axes.trans.velocity_limit,
        100.0 * at_limits.trans / one.trans,
    );
    s += "rotation/translation   translation      rotation   of single-axis bounds\n";
    for r in CURVE_RATIOS {
        let b = combined_at(c, r);
        let name = if r.is_infinite() {
            "rotation only".to_string()
        } else if r == 0.0 {
            "translation only".to_string()
        } else {
            format!("{r:.2}")
        };
        s += &format!(
            "{:<20} {:>8.1} mm/s {:>8.1} deg/s   {:>5.1} % / {:>5.1} %\n",
            name,
            b.trans,
            b.rot,
            100.0 * b.trans / one.trans,
            100.0 * b.rot / one.rot
        );
    }
    s
}

pub fn text(c: &Config) -> String {
    let axes = c.axes();
    let (t, r) = (
        limits::axis_bounds(&axes.trans, c.control_period_s()),
        limits::axis_bounds(&axes.rot, c.control_period_s()),
    );
    let accel = format!(
        "{} mm/s^2, {} deg/s^2",
        c.translation.acceleration_mm_s2, c.rotation.acceleration_deg_s2
    );
    let rows: [(String, f64, f64); 7] = [
        (
            "paper eq. 5: centre homing, instant acceleration".into(),
            t.paper_eq5,
            r.paper_eq5,
        ),
        (
            "whole stroke, instant acceleration".into(),
            t.whole_stroke,
            r.whole_stroke,
        ),
        (
            format!("centre homing, {accel} (paper)"),
            t.centre_accel,
            r.centre_accel,
        ),
        (
            format!("whole stroke, {accel} (adaptive aims here)"),
            t.whole_stroke_accel,
            r.whole_stroke_accel,
        ),
        (
            "Algorithm 1 as written (follower starts from rest)".into(),
            t.algorithm1_accel,
            r.algorithm1_accel,
        ),
        (
            format!(
                "whole stroke, ends kept (margins, {:.0} ms stall horizon)",
                limits::stall_horizon_s(c.control_period_s()) * 1000.0
            ),
            t.whole_stroke_guarded,
            r.whole_stroke_guarded,
        ),
        (
            "velocity limit in force".into(),
            axes.trans.velocity_limit,
            axes.rot.velocity_limit,
        ),
    ];
    let mut s = format!(
        "Velocity bounds of the configured hardware (strategy {}, control period {} ms)\n\
         stroke {} mm / {} deg, return {} mm/s / {} deg/s, clamp {} ms, release {} ms\n\n",
        c.drive.strategy.as_str(),
        c.control_period_ms,
        axes.trans.stroke,
        axes.rot.stroke,
        axes.trans.return_speed,
        axes.rot.return_speed,
        c.gripper_clamp_time_s() * 1000.0,
        c.gripper_release_time_s() * 1000.0,
    );
    s += &format!("{:<63} {:>12} {:>13}\n", "bound", "translation", "rotation");
    for (name, tv, rv) in rows {
        s += &format!("{:<63} {:>7.1} mm/s {:>7.1} deg/s\n", name, tv, rv);
    }
    s = s.trim_end().to_string();
    s += &combined_text(c);
    s.trim_end().to_string()
}

pub fn json(c: &Config) -> String {
    let axes = c.axes();
    let axis = |b: AxisBounds, limit: f64, suffix: &str| {
        let mut m = serde_json::Map::new();
        for (k, v) in [
            ("paper_eq5", b.paper_eq5),
            ("whole_stroke", b.whole_stroke),
            ("centre_accel", b.centre_accel),
            ("whole_stroke_accel", b.whole_stroke_accel),
            ("algorithm1_accel", b.algorithm1_accel),
            ("whole_stroke_guarded", b.whole_stroke_guarded),
            ("velocity_limit", limit),
        ] {
            m.insert(
                format!("{k}_{suffix}"),
                serde_json::json!((v * 1000.0).round() / 1000.0),
            );
        }
        serde_json::Value::Object(m)
    };
    let v = serde_json::json!({
        "strategy": c.drive.strategy.as_str(),
        "control_period_ms": c.control_period_ms,
        "translation": axis(limits::axis_bounds(&axes.trans, c.control_period_s()), axes.trans.velocity_limit, "mm_s"),
        "rotation": axis(limits::axis_bounds(&axes.rot, c.control_period_s()), axes.rot.velocity_limit, "deg_s"),
        "combined": CURVE_RATIOS.iter().map(|&r| {
            let b = combined_at(c, r);
            serde_json::json!({
                "rotation_over_translation": if r.is_finite() { serde_json::json!(r) } else { serde_json::Value::Null },
                "trans_mm_s": (b.trans * 1000.0).round() / 1000.0,
                "rot_deg_s": (b.rot * 1000.0).round() / 1000.0,
            })
        }).collect::<Vec<_>>(),
    });
    serde_json::to_string_pretty(&v).unwrap_or_default()
}
