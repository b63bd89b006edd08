//! Whether a firmware's hello_reply describes the configured robot.

use crate::config::Config;
use crate::protocol::RobotParameters;

/// Every robot parameter of a hello_reply that differs from the
/// configuration, each as "key: firmware X, configuration Y" (PROTOCOL.md,
/// hello_reply: "must match").
pub(crate) fn parameters_differ(p: &RobotParameters, config: &Config) -> Vec<String> {
    let mut differ = Vec::new();
    let t = &config.translation;
    let r = &config.rotation;
    // f32 values agree to 0.1 % (the wire rounds them); times in whole
    // milliseconds to the nearest millisecond.
    enum Agree {
        Relative,
        WholeMs,
    }
    for (name, firmware, ours, kind) in [
        (
            "translation.stroke_mm",
            p.stroke_mm as f64,
            t.stroke_mm,
            Agree::Relative,
        ),
        (
            "rotation.stroke_deg",
            p.stroke_deg as f64,
            r.stroke_deg,
            Agree::Relative,
        ),
        (
            "translation.return_speed_mm_s",
            p.return_speed_mm_s as f64,
            t.return_speed_mm_s,
            Agree::Relative,
        ),
        (
            "rotation.return_speed_deg_s",
            p.return_speed_deg_s as f64,
            r.return_speed_deg_s,
            Agree::Relative,
        ),
        (
            "translation.acceleration_mm_s2",
            p.acceleration_mm_s2 as f64,
            t.acceleration_mm_s2,
            Agree::Relative,
        ),
        (
            "rotation.acceleration_deg_s2",
            p.acceleration_deg_s2 as f64,
            r.acceleration_deg_s2,
            Agree::Relative,
        ),
        (
            "translation.microsteps_per_mm",
            p.microsteps_per_mm as f64,
            t.microsteps_per_mm,
            Agree::Relative,
        ),
        (
            "rotation.microsteps_per_deg",
            p.microsteps_per_deg as f64,
            r.microsteps_per_deg,
            Agree::Relative,
        ),
        (
            "gripper.a.clamp_time_ms",
            p.grippers[0].clamp_time_ms as f64,
            config.gripper.a.clamp_time_ms,
            Agree::WholeMs,
        ),
        (
            "gripper.a.release_time_ms",
            p.grippers[0].release_time_ms as f64,
            config.gripper.a.release_time_ms,
            Agree::WholeMs,
        ),
        (
            "gripper.b.clamp_time_ms",
            p.grippers[1].clamp_time_ms as f64,
            config.gripper.b.clamp_time_ms,
            Agree::WholeMs,
        ),
        (
            "gripper.b.release_time_ms",
            p.grippers[1].release_time_ms as f64,
            config.gripper.b.release_time_ms,
            Agree::WholeMs,
        ),
    ] {
        // A value that is not a number never matches.
        let diff = (firmware - ours).abs();
        let tolerance = match kind {
            Agree::Relative => 1e-3 * ours.abs().max(1.0),
            Agree::WholeMs => 0.5,
        };
        if diff.is_nan() || diff > tolerance {
            differ.push(format!("{name}: firmware {firmware}, configuration {ours}"));
        }
    }
    differ
}
