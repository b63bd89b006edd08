use super::*;

#[test]
fn built_in_configuration_is_valid_and_has_the_paper_figures() {
    let c = Config::from_toml("", "test").unwrap();
    assert_eq!(c.translation.stroke_mm, 17.5);
    assert_eq!(c.rotation.stroke_deg, 78.4);
    assert_eq!(c.translation.return_speed_mm_s, 100.0);
    assert_eq!(c.rotation.return_speed_deg_s, 180.0);
    for g in [c.gripper.a, c.gripper.b] {
        assert_eq!((g.clamp_time_ms, g.release_time_ms), (50.0, 50.0));
    }
    assert_eq!(c.translation.velocity_limit_mm_s, 19.0);
    assert_eq!(c.rotation.velocity_limit_deg_s, 52.0);
    assert_eq!(c.translation.acceleration_mm_s2, 1000.0);
    assert_eq!(c.rotation.acceleration_deg_s2, 1000.0);
    assert_eq!(c.drive.strategy, StrategyName::Adaptive);
}

/// A file from before the grippers had their own section is refused
/// with where each time now goes; the new keys take per-cart values,
/// and the drive plans with the slower gripper.
#[test]
fn gripper_times_belong_to_carts() {
    let old = "[translation]\nclamp_time_ms = 60.0\n[rotation]\nrelease_time_ms = 40.0\n";
    let e = Config::from_toml(old, "old.toml").unwrap_err();
    assert_eq!(e.problems.len(), 2, "{e}");
    assert!(
        e.problems[0].starts_with("translation.clamp_time_ms: ")
            && e.problems[0].contains("[gripper.a] and [gripper.b]"),
        "{e}"
    );
    assert!(
        e.problems[1].starts_with("rotation.release_time_ms: "),
        "{e}"
    );
    let c = Config::from_toml(
        "[gripper.a]\nclamp_time_ms = 70.0\n[gripper.b]\nrelease_time_ms = 65.0\n",
        "t",
    )
    .unwrap();
    assert_eq!(c.gripper.a.clamp_time_ms, 70.0);
    assert_eq!(c.gripper.b.clamp_time_ms, 50.0);
    assert_eq!(c.gripper_clamp_time_s(), 0.070);
    assert_eq!(c.gripper_release_time_s(), 0.065);
    let e = Config::from_toml("[gripper.b]\nclamp_time_ms = 0.0\n", "t").unwrap_err();
    assert!(
        e.problems[0].starts_with("gripper.b.clamp_time_ms = 0"),
        "{e}"
    );
}

#[test]
fn a_partial_file_keeps_the_other_built_in_values() {
    let c = Config::from_toml("[translation]\nvelocity_limit_mm_s = 10.0\n", "t").unwrap();
    assert_eq!(c.translation.velocity_limit_mm_s, 10.0);
    assert_eq!(c.translation.stroke_mm, 17.5);
    assert_eq!(c.rotation.velocity_limit_deg_s, 52.0);
}

#[test]
fn printed_configuration_reads_back_identically() {
    let c = Config::default();
    assert_eq!(Config::from_toml(&c.to_toml(), "t").unwrap(), c);
}

fn problems(text: &str) -> Vec<String> {
    Config::from_toml(text, "f.toml").unwrap_err().problems
}

#[test]
fn unknown_keys_are_rejected_with_their_path() {
    let p = problems("[translation]\nstroke_mn = 3.0\n");
    assert_eq!(p.len(), 1);
    assert!(
        p[0].contains("translation") && p[0].contains("stroke_mn"),
        "{p:?}"
    );
    let p = problems("speed = 3\n");
    assert!(p[0].contains("unknown field `speed`"), "{p:?}");
}

#[test]
fn out_of_range_values_name_key_value_and_range() {
    let p = problems("[translation]\nstroke_mm = -3.0\n");
    assert_eq!(
        p,
        vec!["translation.stroke_mm = -3: must be between 1 and 200 mm".to_string()]
    );
    let p = problems("control_period_ms = nan\n");
    assert!(
        p[0].starts_with("control_period_ms = nan: must be between"),
        "{p:?}"
    );
}

/// Values that each passed once and then caused faults, or a robot that
/// cannot be jogged: refused, naming the key, the value and the bound.
#[test]
fn values_that_would_cause_faults_are_refused() {
    for (toml, expect) in [
        (
            "[translation]\nvelocity_match_tolerance_mm_s = 5.0\n",
            "translation.velocity_match_tolerance_mm_s = 5: must be at most 0.25 mm/s, half of sim.fault_velocity_tolerance_mm_s",
        ),
        (
            "[rotation]\nvelocity_match_tolerance_deg_s = 20\n",
            "rotation.velocity_match_tolerance_deg_s = 20: must be at most 0.75 deg/s",
        ),
        (
            "[translation]\nend_margin_mm = 0\n",
            "translation.end_margin_mm = 0: must be between 0.01 and 5 mm",
        ),
        (
            "[rotation]\nend_margin_deg = 0\n",
            "rotation.end_margin_deg = 0: must be between 0.05 and 20 deg",
        ),
        (
            "control_period_ms = 50\n",
            "control_period_ms = 50: must be between 0.5 and 20 ms",
        ),
        (
            "[rotation]\nloading_angle_deg = nan\n",
            "rotation.loading_angle_deg = nan: must be between -38.7 and 38.7 deg",
        ),
        (
            "[rotation]\nloading_angle_deg = 1e9\n",
            "rotation.loading_angle_deg = 1000000000: must be between",
        ),
        (
            "[rotation]\nloading_angle_deg = -inf\n",
            "rotation.loading_angle_deg = -inf: must be between",
        ),
    ] {
        let p = problems(toml);
        assert_eq!(p.len(), 1, "{toml}: {p:?}");
        assert!(p[0].starts_with(expect), "{toml}: {p:?}");
    }
    // Within the bounds all is well.
    assert!(
        Config::from_toml(
            "control_period_ms = 20\n[translation]\nend_margin_mm = 0.01\nvelocity_match_tolerance_mm_s = 0.25\n[rotation]\nloading_angle_deg = 38.7\n",
            "t"
        )
        .is_ok()
    );
}

/// A velocity limit that is not a number is named itself, not the
/// assists whose ranges it bounds.
#[test]
fn a_bad_velocity_limit_names_its_own_key() {
    for (toml, key) in [
        (
            "[translation]\nvelocity_limit_mm_s = nan\n",
            "translation.velocity_limit_mm_s = nan",
        ),
        (
            "[translation]\nvelocity_limit_mm_s = -5\n",
            "translation.velocity_limit_mm_s = -5",
        ),
        (
            "[rotation]\nvelocity_limit_deg_s = nan\n",
            "rotation.velocity_limit_deg_s = nan",
        ),
        (
            "[rotation]\nvelocity_limit_deg_s = 0\n",
            "rotation.velocity_limit_deg_s = 0",
        ),
    ] {
        let p = problems(toml);
        assert_eq!(p.len(), 1, "{toml}: {p:?}");
        assert!(p[0].starts_with(key), "{p:?}");
    }
}

#[test]
fn more_than_nine_profiles_or_a_repeated_name_are_refused() {
    let one = |name: &str| {
        format!(
            "[[instruments]]\nname = \"{name}\"\nkind = \"guidewire\"\ndiameter_mm = 0.9\nvelocity_limit_mm_s = 10\nvelocity_limit_deg_s = 30\nstep_mm = 1\nstep_deg = 15\n"
        )
    };
    let ten: String = (0..10).map(|i| one(&format!("wire {i}"))).collect();
    let p = problems(&ten);
    assert!(
        p.iter()
            .any(|l| l.starts_with("instruments: 10 profiles, at most 9")),
        "{p:?}"
    );
    let p = problems(&(one("wire") + &one("wire")));
    assert!(
        p.iter()
            .any(|l| l
                .starts_with("instruments[1].name = \"wire\": the same as instruments[0].name")),
        "{p:?}"
    );
}

#[test]
fn every_problem_is_reported_on_its_own_line() {
    let e = Config::from_toml(
        "[translation]\nstroke_mm = 0.0\n[gripper.a]\nclamp_time_ms = 0.0\n",
        "f.toml",
    )
    .unwrap_err();
    assert_eq!(e.problems.len(), 2, "{e}");
    assert_eq!(e.to_string().lines().count(), 2);
    assert!(e.to_string().lines().all(|l| l.starts_with("f.toml: ")));
}

#[test]
fn wrong_types_and_syntax_errors_are_one_line() {
    let p = problems("[translation]\nstroke_mm = \"long\"\n");
    assert!(p[0].starts_with("translation.stroke_mm: "), "{p:?}");
    assert!(!p[0].contains('\n'));
    let p = problems("[translation\nstroke_mm = 1\n");
    assert!(p[0].starts_with("line 1: "), "{p:?}");
    assert!(!p[0].contains('\n'));
    let p = problems("[drive]\nstrategy = \"fast\"\n");
    assert!(
        p[0].contains("drive.strategy") && p[0].contains("fast"),
        "{p:?}"
    );
}

#[test]
fn bad_buttons_and_keys_are_named() {
    let p = problems("[gamepad]\nestop_button = \"Red\"\n");
    assert!(
        p[0].starts_with("gamepad.estop_button = \"Red\": not a button; use one of South"),
        "{p:?}"
    );
    let p = problems("[gamepad]\nstop_button = \"LeftTrigger\"\n");
    assert_eq!(
        p,
        vec!["gamepad: LeftTrigger is both enable_button and stop_button".to_string()]
    );
    let p = problems("[gamepad]\ndeadzone = 0.9\n");
    assert_eq!(
        p,
        vec!["gamepad.deadzone = 0.9: must be between 0 and 0.5".to_string()]
    );
    let p = problems("[trials]\ntargets = []\n");
    assert_eq!(
        p,
        vec!["trials.targets: needs 1 to 9 targets (chosen by digit), has 0".to_string()]
    );
    let p = problems("[trials]\ntime_limit_s = 0\n");
    assert!(p[0].starts_with("trials.time_limit_s = 0"), "{p:?}");
    let p = problems("[keys]\nestop = []\n");
    assert_eq!(p, vec!["keys.estop: needs at least one key".to_string()]);
    let p = problems("[keys]\nhold = [\"Uup\"]\n");
    assert!(p[0].starts_with("keys.hold: unknown key \"Uup\""), "{p:?}");
}

/// A step resolution at which the drivers cannot step as fast as the axis
/// must return is named, with what would do.
#[test]
fn a_step_resolution_the_drivers_cannot_step_at_speed_is_refused() {
    let p = problems("[translation]\nmicrosteps_per_mm = 3200.0\n");
    assert_eq!(
        p,
        vec![
            "translation.return_speed_mm_s = 100 at translation.microsteps_per_mm = 3200 is 320000 microsteps/s, more than the 50000 a Tic 36v4 steps: the translation axis reaches at most 15.6 mm/s at this step resolution; use at most 500 microsteps/mm (a coarser step mode or a longer lead) or a lower speed"
                .to_string()
        ]
    );
    let p = problems("[rotation]\nmicrosteps_per_deg = 300.0\n");
    assert!(
        p[0].starts_with("rotation.return_speed_deg_s = 180 at rotation.microsteps_per_deg = 300 is 54000 microsteps/s"),
        "{p:?}"
    );
    // The built-in resolutions step fast enough.
    assert!(Config::from_toml("", "f.toml").is_ok());
}

#[test]
fn a_velocity_limit_above_the_hardware_bound_is_refused() {
    // The bound depends on the strategy: whole stroke with the ends kept
    // for adaptive (29.9 mm/s; 30.8 without the margins and the 20 ms
    // stall horizon), centre homing for paper (19.9 mm/s).
    assert!(Config::from_toml("[translation]\nvelocity_limit_mm_s = 29.5\n", "t").is_ok());
    let p = problems("[translation]\nvelocity_limit_mm_s = 30.0\n");
    assert!(
        p[0].contains("29.9 mm/s")
            && p[0].contains("whole-stroke homing")
            && p[0].contains("20 ms stall horizon"),
        "{p:?}"
    );
    let p = problems("[drive]\nstrategy = \"paper\"\n[translation]\nvelocity_limit_mm_s = 25.0\n");
    assert_eq!(p.len(), 1);
    assert!(
        p[0].starts_with("translation.velocity_limit_mm_s = 25: "),
        "{p:?}"
    );
    assert!(
        p[0].contains("19.9 mm/s") && p[0].contains("centre homing"),
        "{p:?}"
    );
    // More acceleration raises the bound, so the same limit is accepted.
    assert!(
        Config::from_toml(
            "[translation]\nvelocity_limit_mm_s = 22.0\nacceleration_mm_s2 = 2000.0\n",
            "t"
        )
        .is_ok()
    );
}
