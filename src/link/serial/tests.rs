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

/// The arms a link has handed to its in-process wire, by seq.
fn arms_sent(link: &SerialLink) -> Vec<u32> {
    let Port::InProcess(w) = &link.port else {
        return Vec::new();
    };
    let mut seqs = Vec::new();
    let mut decoder = crate::protocol::Decoder::new();
    for (_, frame) in &w.to_firmware {
        decoder.feed(frame, |m| {
            if let Message::Arm { seq, .. } = m {
                seqs.push(seq);
            }
        });
    }
    seqs
}

/// A HOLD's end re-arms the firmware, and so may the operator's re-arm in
/// the same period: the firmware gets one arm for that seq, and the next
/// stop's end another with the next seq.
#[test]
fn a_resume_and_a_rearm_in_one_period_send_one_arm() {
    use crate::link::Link;
    let config = Config::default();
    let fw = crate::link::firmware::FirmwareSim::new(&config, 1);
    let mut link = SerialLink::in_process(InProcess::new(fw, 0.0005, 0.001), &config).unwrap();
    link.arm();
    assert_eq!(arms_sent(&link).len(), 1);
    let clamp = crate::robot::CartSetpoint::rest(crate::robot::GripCommand::Clamp);
    let hold = crate::robot::Setpoint {
        carts: crate::robot::PerCart([clamp; 2]),
    };
    link.write(&hold, 0.005).unwrap();
    link.set_enabled(false);
    link.write(&hold, 0.010).unwrap();
    link.set_enabled(true);
    link.arm();
    let arms = arms_sent(&link);
    assert_eq!(arms.len(), 2, "{arms:?}");
    assert_ne!(arms[0], arms[1], "{arms:?}");
}
