use super::*;

/// The firmware simulator reports the configuration it was built from:
/// nothing differs. Each value that differs is named by its key, with
/// both values; whole milliseconds round, f32 values agree to 0.1 %.
#[test]
fn every_parameter_that_differs_is_named_by_its_key() {
    let config = Config::default();
    let reported = super::super::firmware::FirmwareSim::new(&config, 1).parameters;
    assert_eq!(parameters_differ(&reported, &config), Vec::<String>::new());
    let mut p = reported;
    p.grippers[1].clamp_time_ms = 70;
    p.microsteps_per_mm = 800.0;
    p.stroke_deg = f32::NAN;
    assert_eq!(
        parameters_differ(&p, &config),
        [
            "rotation.stroke_deg: firmware NaN, configuration 78.4",
            "translation.microsteps_per_mm: firmware 800, configuration 400",
            "gripper.b.clamp_time_ms: firmware 70, configuration 50",
        ]
    );
    let mut near = config.clone();
    near.gripper.a.release_time_ms = 50.4;
    near.translation.stroke_mm = 17.5 * 1.0009;
    assert!(parameters_differ(&reported, &near).is_empty());
    near.gripper.a.release_time_ms = 50.6;
    near.translation.stroke_mm = 17.5 * 1.0011;
    assert_eq!(parameters_differ(&reported, &near).len(), 2);
}
