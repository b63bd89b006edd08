//! Every value of a configuration checked, each problem one line naming the
//! key, the value and the allowed range, including the values that would
//! make the robot fault (a velocity the strokes cannot hold, a period the
//! firmware's watchdog would not survive).

use super::*;

/// The fastest a Tic 36v4 steps, microsteps per second: its highest "max
/// speed" setting, which the firmware clamps to (in microsteps per
/// 10,000 s).
pub const DRIVER_MAX_STEPS_S: f64 = roboevi_firmware::units::TIC_MAX_SPEED as f64 / 10_000.0;

impl Config {
    /// Checks every value against its allowed range.
    pub fn validate(&self, source: &str) -> Result<(), ConfigError> {
        let mut c = Checker::default();
        // At most 2/5 of the firmware's setpoint lifetime: a robot that gets
        // a setpoint every period never reaches its watchdog, even with a
        // period or two late.
        let period_max_ms = (0.4 * crate::protocol::WATCHDOG_S * 1000.0).round();
        if !(self.control_period_ms >= 0.5 && self.control_period_ms <= period_max_ms) {
            c.problems.push(format!(
                "control_period_ms = {}: must be between 0.5 and {period_max_ms} ms (the robot's watchdog stops it {:.0} ms after the last setpoint)",
                fmt_value(self.control_period_ms),
                crate::protocol::WATCHDOG_S * 1000.0
            ));
        }
        let t = &self.translation;
        c.range("translation.stroke_mm", t.stroke_mm, 1.0, 200.0, "mm");
        c.range(
            "translation.return_speed_mm_s",
            t.return_speed_mm_s,
            1.0,
            1000.0,
            "mm/s",
        );
        c.range(
            "translation.acceleration_mm_s2",
            t.acceleration_mm_s2,
            10.0,
            100_000.0,
            "mm/s^2",
        );
        c.range(
            "translation.microsteps_per_mm",
            t.microsteps_per_mm,
            1.0,
            1_000_000.0,
            "microsteps/mm",
        );
        // Above 0: a cart that stops exactly at its hard end has hit it.
        c.range(
            "translation.end_margin_mm",
            t.end_margin_mm,
            0.01,
            5.0,
            "mm",
        );
        c.range(
            "translation.velocity_match_tolerance_mm_s",
            t.velocity_match_tolerance_mm_s,
            0.001,
            5.0,
            "mm/s",
        );
        let r = &self.rotation;
        c.range("rotation.stroke_deg", r.stroke_deg, 1.0, 360.0, "deg");
        c.range(
            "rotation.return_speed_deg_s",
            r.return_speed_deg_s,
            1.0,
            3600.0,
            "deg/s",
        );
        c.range(
            "rotation.acceleration_deg_s2",
            r.acceleration_deg_s2,
            10.0,
            1_000_000.0,
            "deg/s^2",
        );
        c.range(
            "rotation.microsteps_per_deg",
            r.microsteps_per_deg,
            0.01,
            100_000.0,
            "microsteps/deg",
        );
        // The drivers must be able to step as fast as the axes are asked to
        // go (the return speed is the fastest): a Tic asked for more runs at
        // its own top speed, and the drive's timing would no longer hold.
        for (axis, speed_key, speed, steps_key, steps, unit) in [
            (
                "translation",
                if t.return_speed_mm_s >= t.velocity_limit_mm_s {
                    "translation.return_speed_mm_s"
                } else {
                    "translation.velocity_limit_mm_s"
                },
                t.return_speed_mm_s.max(t.velocity_limit_mm_s),
                "translation.microsteps_per_mm",
                t.microsteps_per_mm,
                "mm",
            ),
            (
                "rotation",
                if r.return_speed_deg_s >= r.velocity_limit_deg_s {
                    "rotation.return_speed_deg_s"
                } else {
                    "rotation.velocity_limit_deg_s"
                },
                r.return_speed_deg_s.max(r.velocity_limit_deg_s),
                "rotation.microsteps_per_deg",
                r.microsteps_per_deg,
                "deg",
            ),
        ] {
            let rate = speed * steps;
            if rate.is_finite() && rate > DRIVER_MAX_STEPS_S {
                c.problems.push(format!(
                    "{speed_key} = {} at {steps_key} = {} is {rate:.0} microsteps/s, more than the {DRIVER_MAX_STEPS_S:.0} a Tic 36v4 steps: the {axis} axis reaches at most {:.1} {unit}/s at this step resolution; use at most {:.0} microsteps/{unit} (a coarser step mode or a longer lead) or a lower speed",
                    fmt_value(speed),
                    fmt_value(steps),
                    DRIVER_MAX_STEPS_S / steps,
                    (DRIVER_MAX_STEPS_S / speed).floor(),
                ));
            }
        }
        for (key, g) in [
            ("gripper.a", &self.gripper.a),
            ("gripper.b", &self.gripper.b),
        ] {
            c.range(
                &format!("{key}.clamp_time_ms"),
                g.clamp_time_ms,
                1.0,
                2000.0,
                "ms",
            );
            c.range(
                &format!("{key}.release_time_ms"),
                g.release_time_ms,
                1.0,
                2000.0,
                "ms",
            );
        }
        c.range(
            "rotation.end_margin_deg",
            r.end_margin_deg,
            0.05,
            20.0,
            "deg",
        );
        c.range(
            "rotation.velocity_match_tolerance_deg_s",
            r.velocity_match_tolerance_deg_s,
            0.001,
            20.0,
            "deg/s",
        );
        let s = &self.sim;
        // A clamp begins once the follower matches within the tolerance and
        // must stay within the fault tolerance for the whole clamp time:
        // matching must be much tighter than what counts as a fault.
        for (key, tol, fault_key, fault, unit) in [
            (
                "translation.velocity_match_tolerance_mm_s",
                t.velocity_match_tolerance_mm_s,
                "sim.fault_velocity_tolerance_mm_s",
                s.fault_velocity_tolerance_mm_s,
                "mm/s",
            ),
            (
                "rotation.velocity_match_tolerance_deg_s",
                r.velocity_match_tolerance_deg_s,
                "sim.fault_velocity_tolerance_deg_s",
                s.fault_velocity_tolerance_deg_s,
                "deg/s",
            ),
        ] {
            if tol.is_finite() && fault.is_finite() && tol > 0.5 * fault {
                c.problems.push(format!(
                    "{key} = {}: must be at most {} {unit}, half of {fault_key} (a clamp that starts at the tolerance would count as a fault)",
                    fmt_value(tol),
                    fmt_value(0.5 * fault)
                ));
            }
        }
        // The loading pose lies inside the rotation stroke, clear of its ends.
        let reach = 0.5 * r.stroke_deg - r.end_margin_deg;
        if !(r.loading_angle_deg.is_finite() && r.loading_angle_deg.abs() <= reach) {
            c.problems.push(format!(
                "rotation.loading_angle_deg = {}: must be between {} and {} deg (within the stroke, less the end margin)",
                fmt_value(r.loading_angle_deg),
                fmt_value(-reach),
                fmt_value(reach)
            ));
        }
        c.range("sim.slip_fraction_a", s.slip_fraction_a, 0.0, 0.5, "");
        c.range("sim.slip_fraction_b", s.slip_fraction_b, 0.0, 0.5, "");
        c.range(
            "sim.fault_velocity_tolerance_mm_s",
            s.fault_velocity_tolerance_mm_s,
            0.01,
            20.0,
            "mm/s",
        );
        c.range(
            "sim.fault_velocity_tolerance_deg_s",
            s.fault_velocity_tolerance_deg_s,
            0.01,
            60.0,
            "deg/s",
        );
        c.range("sim.substep_ms", s.substep_ms, 0.01, 1.0, "ms");
        let k = &self.console;
        c.range(
            "console.repeat_timeout_ms",
            k.repeat_timeout_ms,
            50.0,
            150.0,
            "ms",
        );
        c.range("console.speed_step_pct", k.speed_step_pct, 1.0, 50.0, "%");
        c.range("console.max_fps", k.max_fps, 1.0, 120.0, "frames/s");
        if k.speed_presets_pct.is_empty() || k.speed_presets_pct.len() > 9 {
            c.problems.push(format!(
                "console.speed_presets_pct = {:?}: must list 1 to 9 presets",
                k.speed_presets_pct
            ));
        }
        for (i, &p) in k.speed_presets_pct.iter().enumerate() {
            c.range(
                &format!("console.speed_presets_pct[{i}]"),
                p,
                1.0,
                100.0,
                "%",
            );
        }
        if let Err(problems) = self.keymap() {
            c.problems.extend(problems);
        }
        if self.instruments.is_empty() {
            c.problems
                .push("instruments: at least one instrument profile is needed".into());
        }
        // An exchange chooses a profile with the digits 1 to 9.
        if self.instruments.len() > 9 {
            c.problems.push(format!(
                "instruments: {} profiles, at most 9 (an exchange chooses one with the keys 1 to 9)",
                self.instruments.len()
            ));
        }
        for (i, p) in self.instruments.iter().enumerate() {
            if let Some(j) = self.instruments[..i]
                .iter()
                .position(|q| q.name.trim() == p.name.trim())
            {
                c.problems.push(format!(
                    "instruments[{i}].name = {:?}: the same as instruments[{j}].name (the screen and recordings name profiles)",
                    p.name
                ));
            }
        }
        for (i, p) in self.instruments.iter().enumerate() {
            let key = |k: &str| format!("instruments[{i}].{k}");
            if p.name.trim().is_empty() {
                c.problems
                    .push(format!("{}: must not be empty", key("name")));
            }
            c.range(&key("diameter_mm"), p.diameter_mm, 0.1, 5.0, "mm");
            c.range(
                &key("velocity_limit_mm_s"),
                p.velocity_limit_mm_s,
                0.1,
                1000.0,
                "mm/s",
            );
            c.range(
                &key("velocity_limit_deg_s"),
                p.velocity_limit_deg_s,
                0.1,
                3600.0,
                "deg/s",
            );
            c.range(&key("step_mm"), p.step_mm, 0.01, 20.0, "mm");
            c.range(&key("step_deg"), p.step_deg, 0.1, 90.0, "deg");
            c.range(&key("reserve_mm"), p.reserve_mm, 0.0, 500.0, "mm");
            if let Some(l) = p.length_mm {
                c.range(&key("length_mm"), l, p.reserve_mm + 1.0, 5000.0, "mm");
            }
        }
        let a = &self.assists;
        c.range("assists.step_mm", a.step_mm, 0.1, 200.0, "mm");
        c.range("assists.step_deg", a.step_deg, 1.0, 720.0, "deg");
        // The velocity limits first: the assists' ranges depend on them, and
        // a limit that is not a number must be named itself.
        let t_ok = t.velocity_limit_mm_s.is_finite() && t.velocity_limit_mm_s > 0.0;
        let r_ok = r.velocity_limit_deg_s.is_finite() && r.velocity_limit_deg_s > 0.0;
        if !t_ok {
            c.problems.push(format!(
                "translation.velocity_limit_mm_s = {}: must be a number above 0 mm/s",
                fmt_value(t.velocity_limit_mm_s)
            ));
        }
        if !r_ok {
            c.problems.push(format!(
                "rotation.velocity_limit_deg_s = {}: must be a number above 0 deg/s",
                fmt_value(r.velocity_limit_deg_s)
            ));
        }
        c.range(
            "assists.wiggle_amplitude_deg",
            a.wiggle_amplitude_deg,
            1.0,
            180.0,
            "deg",
        );
        c.range(
            "assists.wiggle_frequency_hz",
            a.wiggle_frequency_hz,
            0.05,
            5.0,
            "Hz",
        );
        if t_ok {
            c.range(
                "assists.cruise_mm_s",
                a.cruise_mm_s,
                0.1,
                t.velocity_limit_mm_s,
                "mm/s",
            );
            c.range(
                "assists.return_mm_s",
                a.return_mm_s,
                0.1,
                t.velocity_limit_mm_s,
                "mm/s",
            );
        }
        if r_ok {
            c.range(
                "assists.rotate_on_retract_deg_s",
                a.rotate_on_retract_deg_s,
                -r.velocity_limit_deg_s,
                r.velocity_limit_deg_s,
                "deg/s",
            );
            c.range(
                "assists.spin_deg_s",
                a.spin_deg_s,
                -r.velocity_limit_deg_s,
                r.velocity_limit_deg_s,
                "deg/s",
            );
            c.range(
                "assists.return_deg_s",
                a.return_deg_s,
                0.1,
                r.velocity_limit_deg_s,
                "deg/s",
            );
        }
        let peak = 2.0 * std::f64::consts::PI * a.wiggle_frequency_hz * a.wiggle_amplitude_deg;
        if r_ok && peak.is_finite() && peak > r.velocity_limit_deg_s {
            c.problems.push(format!(
                "assists.wiggle_amplitude_deg = {} with assists.wiggle_frequency_hz = {}: peak rotation 2 pi f A = {peak:.1} deg/s is above rotation.velocity_limit_deg_s = {}",
                a.wiggle_amplitude_deg, a.wiggle_frequency_hz, r.velocity_limit_deg_s
            ));
        }
        let tr = &self.trials;
        c.range("trials.time_limit_s", tr.time_limit_s, 1.0, 3600.0, "s");
        if tr.targets.is_empty() || tr.targets.len() > 9 {
            c.problems.push(format!(
                "trials.targets: needs 1 to 9 targets (chosen by digit), has {}",
                tr.targets.len()
            ));
        }
        if let Some(t) = tr.targets.iter().find(|t| t.trim().is_empty()) {
            c.problems.push(format!(
                "trials.targets: a target has an empty name ({t:?})"
            ));
        }
        let g = &self.gamepad;
        c.range("gamepad.deadzone", g.deadzone, 0.0, 0.5, "");
        c.range("gamepad.expo", g.expo, 0.0, 1.0, "");
        if let Err(problems) = self.pad_mapping() {
            c.problems.extend(problems);
        }

        // The velocity limits are checked against the hardware's bound only
        // when the parameters that bound depends on are sane.
        if c.problems.is_empty() {
            let axes = self.axes();
            let homing = self.drive.strategy.homing();
            for (key, unit, p) in [
                ("translation.velocity_limit_mm_s", "mm/s", axes.trans),
                ("rotation.velocity_limit_deg_s", "deg/s", axes.rot),
            ] {
                // The adaptive drive is held to what it can keep with the
                // stall horizon reserved at the ends; `paper`, Algorithm 1 as
                // written, to the paper's acceleration-aware bound (above the
                // guarded one it slows the instrument, a reported shortfall,
                // never a fault).
                let bound = match homing {
                    Homing::WholeStroke => limits::guarded_bound(
                        &p,
                        homing,
                        limits::stall_horizon_s(self.control_period_s()),
                    ),
                    Homing::Centre => limits::acceleration_bound(&p, homing),
                };
                let homing_name = match homing {
                    Homing::Centre => "centre homing",
                    Homing::WholeStroke => "whole-stroke homing",
                };
                if !p.velocity_limit.is_finite()
                    || p.velocity_limit <= 0.0
                    || p.velocity_limit > bound
                {
                    c.problems.push(format!(
                        "{key} = {}: must be above 0 and at most {bound:.1} {unit}, what this hardware holds with {homing_name}{} (strategy \"{}\"; see `roboevi limits`)",
                        fmt_value(p.velocity_limit),
                        match homing {
                            Homing::WholeStroke => format!(
                                ", its acceleration, end margins and {:.0} ms stall horizon",
                                limits::stall_horizon_s(self.control_period_s()) * 1000.0
                            ),
                            Homing::Centre => " and its acceleration".into(),
                        },
                        self.drive.strategy.as_str(),
                    ));
                }
            }
        }
        if c.problems.is_empty() {
            Ok(())
        } else {
            Err(ConfigError {
                source: source.to_string(),
                problems: c.problems,
            })
        }
    }
}

#[derive(Default)]
struct Checker {
    problems: Vec<String>,
}

impl Checker {
    fn range(&mut self, key: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !(value.is_finite() && value >= min && value <= max) {
            let unit = if unit.is_empty() {
                String::new()
            } else {
                format!(" {unit}")
            };
            self.problems.push(format!(
                "{key} = {}: must be between {min} and {max}{unit}",
                fmt_value(value)
            ));
        }
    }
}
