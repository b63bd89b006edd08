use super::*;
use crate::control::AxisJog;
use proptest::prelude::*;

/// A console as the gate sees it: frames with increasing sequence numbers,
/// its own clock `skew_s` ahead of the node's.
struct Console {
    id: &'static str,
    role: Role,
    seq: u64,
    epoch: u64,
    skew_s: f64,
    resume_seq: u64,
    estop: bool,
}

impl Console {
    fn new(id: &'static str, role: Role) -> Self {
        Console {
            id,
            role,
            seq: 0,
            epoch: 0,
            skew_s: 100.0,
            resume_seq: 0,
            estop: false,
        }
    }

    /// A frame sent at node time `t_s` jogging translation at `v` mm/s for
    /// 0.1 s, having seen state `seen`.
    fn frame(&mut self, t_s: f64, v: f64, seen: u64) -> CommandFrame {
        self.seq += 1;
        let now = t_s + self.skew_s;
        let mut command = OperatorCommand::halt(now);
        command.halt = false;
        command.jog.trans = AxisJog {
            velocity: v,
            until_s: now + 0.1,
            since_s: now,
            exact: false,
        };
        command.resume_seq = self.resume_seq;
        command.estop = self.estop;
        CommandFrame {
            version: WIRE_VERSION,
            console: self.id.into(),
            role: self.role,
            epoch: self.epoch,
            seq: self.seq,
            sent_s: now,
            seen_state_seq: seen,
            release: false,
            command,
        }
    }

    /// Takes up the epoch the gate granted it, as it would from a state.
    fn sync(&mut self, gate: &Gate) {
        if gate.holder().is_some_and(|h| h.console == self.id) {
            self.epoch = gate.epoch;
        }
    }
}

fn moving(c: &OperatorCommand) -> bool {
    !c.halt && c.jog.trans.velocity != 0.0
}

/// Runs `steps` control periods of 5 ms from `t`, the console sending every
/// 10 ms with velocity `v` and a loop `lag_s` old; returns the last command.
fn run(
    gate: &mut Gate,
    c: &mut Console,
    t: &mut f64,
    steps: usize,
    v: f64,
    lag_s: f64,
) -> OperatorCommand {
    let mut out = gate.step(*t);
    for i in 0..steps {
        let seq = gate.state_sent(*t);
        if i % 2 == 0 {
            let lag_steps = (lag_s / 0.005).round() as u64;
            let f = c.frame(*t, v, seq.saturating_sub(lag_steps).max(1));
            gate.receive(f, *t);
            c.sync(gate);
        }
        *t += 0.005;
        out = gate.step(*t);
    }
    out
}

/// Granted, then resumed with the input released: the gate passes commands.
fn granted_and_resumed(gate: &mut Gate, c: &mut Console, t: &mut f64) {
    run(gate, c, t, 4, 0.0, 0.0);
    assert_eq!(gate.holder().map(|h| h.console.as_str()), Some(c.id));
    assert!(gate.hold().is_some(), "a grant starts held");
    c.resume_seq += 1;
    run(gate, c, t, 4, 0.0, 0.0);
    assert_eq!(gate.hold(), None, "a released resume ends the HOLD");
}

#[test]
fn a_granted_console_moves_only_after_its_resume_and_in_node_time() {
    let mut gate = Gate::new(GateConfig::default());
    let mut a = Console::new("a", Role::Remote);
    let mut t = 1.0;
    let out = run(&mut gate, &mut a, &mut t, 10, 5.0, 0.0);
    assert!(!moving(&out), "held after the grant: {out:?}");
    granted_and_resumed(&mut gate, &mut a, &mut t);
    let out = run(&mut gate, &mut a, &mut t, 4, 5.0, 0.0);
    assert!(moving(&out));
    // The console's clock is 100 s ahead: its deadlines are mapped back.
    assert!(
        (out.jog.trans.until_s - (t + 0.1)).abs() < 0.02,
        "{out:?} at {t}"
    );
    assert!(out.issued_s <= t && out.issued_s > t - 0.02);
}

#[test]
fn after_a_resume_only_a_jog_begun_after_it_moves() {
    let mut gate = Gate::new(GateConfig::default());
    let mut a = Console::new("a", Role::Remote);
    let mut t = 1.0;
    granted_and_resumed(&mut gate, &mut a, &mut t);
    // A jog that began before the resume (its press earlier): nothing.
    let seen = gate.state_sent(t);
    let mut f = a.frame(t, 5.0, seen);
    f.command.jog.trans.since_s -= 1.0;
    gate.receive(f, t);
    assert!(!moving(&gate.step(t)));
    // One begun now moves.
    let f = a.frame(t, 5.0, seen);
    gate.receive(f, t);
    assert!(moving(&gate.step(t)));
}

#[test]
fn a_lost_stream_holds_and_its_return_does_not_resume() {
    let mut gate = Gate::new(GateConfig::default());
    let mut a = Console::new("a", Role::Remote);
    let mut t = 1.0;
    granted_and_resumed(&mut gate, &mut a, &mut t);
    assert!(moving(&run(&mut gate, &mut a, &mut t, 4, 5.0, 0.0)));
    // Silent: held once the newest frame is older than 50 ms, not before.
    let mut held_after = None;
    for i in 1..40 {
        t += 0.005;
        let out = gate.step(t);
        if !moving(&out) && held_after.is_none() {
            held_after = Some(i as f64 * 0.005);
        }
    }
    let after = held_after.expect("held");
    assert!((0.045..=0.06).contains(&after), "held after {after} s");
    // The stream comes back (a continued process): still held.
    let out = run(&mut gate, &mut a, &mut t, 40, 5.0, 0.0);
    assert!(!moving(&out));
    assert!(gate.hold().unwrap().contains("stream lost"));
    // A resume with the input held is refused; released, it resumes.
    a.resume_seq += 1;
    assert!(!moving(&run(&mut gate, &mut a, &mut t, 10, 5.0, 0.0)));
    assert!(
        gate.take_events().iter().any(
            |e| e.detail.as_deref() == Some("resume refused: the motion input is not released")
        )
    );
    a.resume_seq += 1;
    run(&mut gate, &mut a, &mut t, 4, 0.0, 0.0);
    assert!(moving(&run(&mut gate, &mut a, &mut t, 4, 5.0, 0.0)));
}

#[test]
fn one_controller_at_a_time_and_the_bedside_pre_empts() {
    let mut gate = Gate::new(GateConfig::default());
    let (mut a, mut b) = (
        Console::new("a", Role::Remote),
        Console::new("b", Role::Remote),
    );
    let mut t = 1.0;
    granted_and_resumed(&mut gate, &mut a, &mut t);
    // b asks too: refused, and its commands move nothing.
    b.resume_seq = 5;
    let f = b.frame(t, 9.0, gate.state_sent(t));
    gate.receive(f, t);
    b.sync(&gate);
    assert_eq!(gate.holder().unwrap().console, "a");
    let out = run(&mut gate, &mut a, &mut t, 4, 5.0, 0.0);
    assert_eq!(out.jog.trans.velocity, 5.0, "a's command, not b's");
    // The bedside takes over: held, and a's commands no longer count.
    let mut bed = Console::new("bed", Role::Bedside);
    let f = bed.frame(t, 0.0, gate.state_sent(t));
    gate.receive(f, t);
    bed.sync(&gate);
    assert_eq!(gate.holder().unwrap().console, "bed");
    assert!(gate.hold().unwrap().contains("pre-empted"));
    a.resume_seq += 1;
    let out = run(&mut gate, &mut a, &mut t, 10, 0.0, 0.0);
    assert!(!moving(&out) && gate.hold().is_some());
    // A remote console cannot take it back from the bedside.
    assert_eq!(gate.holder().unwrap().console, "bed");
}

#[test]
fn an_observers_estop_stops_the_robot_until_cleared_and_resumed() {
    let mut gate = Gate::new(GateConfig::default());
    let mut a = Console::new("a", Role::Remote);
    let mut obs = Console::new("obs", Role::Observer);
    let mut t = 1.0;
    granted_and_resumed(&mut gate, &mut a, &mut t);
    obs.estop = true;
    let f = obs.frame(t, 0.0, gate.state_sent(t));
    gate.receive(f, t);
    assert_eq!(gate.status(t).state, OperatingState::Fault);
    assert!(!moving(&run(&mut gate, &mut a, &mut t, 4, 5.0, 0.0)));
    // The holder's resume is refused while the observer's E-STOP stands.
    a.resume_seq += 1;
    run(&mut gate, &mut a, &mut t, 4, 0.0, 0.0);
    assert!(gate.hold().is_some());
    obs.estop = false;
    let f = obs.frame(t, 0.0, gate.state_sent(t));
    gate.receive(f, t);
    a.resume_seq += 1;
    run(&mut gate, &mut a, &mut t, 4, 0.0, 0.0);
    assert_eq!(gate.status(t).state, OperatingState::Enabled);
    assert!(moving(&run(&mut gate, &mut a, &mut t, 4, 5.0, 0.0)));
}

#[test]
fn a_slow_operator_loop_halves_the_speed_then_holds() {
    let mut gate = Gate::new(GateConfig::default());
    let mut a = Console::new("a", Role::Remote);
    let mut t = 1.0;
    granted_and_resumed(&mut gate, &mut a, &mut t);
    // A second of states first, so that a lag of up to 0.45 s points at one.
    run(&mut gate, &mut a, &mut t, 200, 0.0, 0.0);
    let out = run(&mut gate, &mut a, &mut t, 10, 8.0, 0.2);
    assert_eq!(out.jog.trans.velocity, 8.0);
    let out = run(&mut gate, &mut a, &mut t, 10, 8.0, 0.3);
    assert_eq!(out.jog.trans.velocity, 4.0, "halved above 250 ms");
    let out = run(&mut gate, &mut a, &mut t, 10, 8.0, 0.45);
    assert!(!moving(&out));
    assert!(gate.hold().unwrap().contains("operator loop"));
}

#[test]
fn replayed_foreign_and_non_finite_frames_are_refused() {
    let mut gate = Gate::new(GateConfig::default());
    let mut a = Console::new("a", Role::Remote);
    let mut t = 1.0;
    granted_and_resumed(&mut gate, &mut a, &mut t);
    let seen = gate.state_sent(t);
    let f = a.frame(t, 5.0, seen);
    gate.receive(f.clone(), t);
    let before = gate.status(t).refused;
    gate.receive(f.clone(), t + 0.001);
    let mut old = f.clone();
    old.version = 2;
    old.seq += 10;
    gate.receive(old, t);
    let mut nan = a.frame(t, f64::NAN, seen);
    nan.command.jog.rot.velocity = f64::NAN;
    gate.receive(nan, t);
    assert_eq!(gate.status(t).refused, before + 3);
    assert_eq!(gate.step(t).jog.trans.velocity, 5.0, "the good frame only");
}

#[derive(Clone, Debug)]
enum Op {
    Frame {
        who: usize,
        v: f64,
        resume: bool,
        estop: bool,
        lag_ms: u16,
    },
    Wait {
        ms: u16,
    },
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        4 => (0usize..3, prop_oneof![Just(0.0), -10.0..10.0f64], proptest::bool::weighted(0.1),
              proptest::bool::weighted(0.03), 0u16..500)
            .prop_map(|(who, v, resume, estop, lag_ms)| Op::Frame { who, v, resume, estop, lag_ms }),
        1 => (1u16..120).prop_map(|ms| Op::Wait { ms }),
    ]
}

proptest! {
    /// Whatever the consoles send and whenever: the robot moves only on the
    /// holder's fresh command, after a released resume that followed the
    /// last HOLD, never faster than asked.
    #[test]
    fn motion_needs_a_fresh_command_after_a_released_resume(ops in proptest::collection::vec(op(), 1..200)) {
        let cfg = GateConfig::default();
        let mut gate = Gate::new(cfg);
        let mut consoles = [Console::new("a", Role::Remote), Console::new("b", Role::Bedside), Console::new("o", Role::Observer)];
        let mut t = 1.0;
        let mut last_holder_frame: Option<(f64, f64)> = None;
        let mut resumed_since_hold = false;
        for op in ops {
            let (dt, frame) = match op {
                Op::Frame { who, v, resume, estop, lag_ms } => {
                    let c = &mut consoles[who];
                    if resume { c.resume_seq += 1; }
                    if estop { c.estop = !c.estop; }
                    let seq = gate.state_sent(t);
                    let lag = u64::from(lag_ms) / 5;
                    (0.005, Some((who, c.frame(t, v, seq.saturating_sub(lag).max(1)))))
                }
                Op::Wait { ms } => (f64::from(ms) / 1000.0, None),
            };
            let mut received_v = None;
            if let Some((who, f)) = frame {
                let v = f.command.jog.trans.velocity;
                received_v = Some(v);
                gate.receive(f, t);
                consoles[who].sync(&gate);
                if gate.holder().is_some_and(|h| h.console == consoles[who].id) && consoles[who].epoch == gate.epoch {
                    last_holder_frame = Some((t, v));
                }
            }
            for e in gate.take_events() {
                match e.event {
                    "hold" => resumed_since_hold = false,
                    "resume" => {
                        // Only a frame with the motion input released resumes.
                        prop_assert_eq!(received_v, Some(0.0), "resumed with the input held");
                        resumed_since_hold = true;
                    }
                    _ => {}
                }
            }
            t += dt;
            let out = gate.step(t);
            for e in gate.take_events() {
                if e.event == "hold" { resumed_since_hold = false; }
            }
            if moving(&out) {
                prop_assert!(resumed_since_hold, "moving without a resume after the last HOLD");
                let (at, v) = last_holder_frame.expect("a holder frame");
                prop_assert!(t - at <= cfg.stream_timeout_s + 1e-9, "moving on a stale stream");
                prop_assert!(out.jog.trans.velocity.abs() <= v.abs() + 1e-9);
                prop_assert!(gate.status(t).state == OperatingState::Enabled);
            }
        }
    }
}

/// The frame as assets/REMOTE.md gives it, field for field.
#[test]
fn a_command_frame_is_the_json_the_spec_gives() {
    let mut c = Console::new("remote-1-abcdef", Role::Remote);
    let v = serde_json::to_value(c.frame(1.0, 2.5, 7)).unwrap();
    for key in [
        "version",
        "console",
        "role",
        "epoch",
        "seq",
        "sent_s",
        "seen_state_seq",
        "release",
        "command",
    ] {
        assert!(v.get(key).is_some(), "{key} in {v}");
    }
    assert_eq!(v["role"], "remote");
    assert_eq!(v["version"], 1);
    let cmd = &v["command"];
    assert_eq!(cmd["jog"]["trans"]["velocity"], 2.5);
    for key in ["until_s", "since_s", "exact"] {
        assert!(cmd["jog"]["rot"].get(key).is_some(), "{key} in {cmd}");
    }
    assert_eq!(cmd["exchange"], "None");
    assert_eq!(cmd["wiggle"], serde_json::Value::Null);
    for key in [
        "halt",
        "issued_s",
        "instrument",
        "zero_seq",
        "arm_seq",
        "inserted",
        "disable",
        "reference",
        "estop",
        "resume_seq",
    ] {
        assert!(cmd.get(key).is_some(), "{key} in {cmd}");
    }
    // A frame written from the spec alone, defaults left out, is read.
    let minimal = r#"{"version":1,"console":"x","role":"observer","epoch":0,"seq":1,"sent_s":0.5,
        "seen_state_seq":0,"command":{"jog":{"trans":{"velocity":0,"until_s":0,"since_s":0,"exact":false},
        "rot":{"velocity":0,"until_s":0,"since_s":0,"exact":false}},"halt":true,"issued_s":0.5,
        "exchange":"None","instrument":0,"zero_seq":0,"wiggle":null,"arm_seq":0,"estop":true}}"#;
    let f: CommandFrame = serde_json::from_str(minimal).unwrap();
    assert!(f.command.estop && f.role == Role::Observer && !f.release);
}

/// An observer is never granted control, not even while nobody holds it:
/// its frames, resume and jog alike, move nothing.
#[test]
fn an_observer_is_never_granted_control_even_when_nobody_holds_it() {
    let mut gate = Gate::new(GateConfig::default());
    let mut o = Console::new("watcher", Role::Observer);
    let mut t = 1.0;
    run(&mut gate, &mut o, &mut t, 4, 0.0, 0.0);
    o.resume_seq += 1;
    run(&mut gate, &mut o, &mut t, 4, 0.0, 0.0);
    let out = run(&mut gate, &mut o, &mut t, 20, 5.0, 0.0);
    assert!(gate.holder().is_none(), "{:?}", gate.holder());
    assert!(!moving(&out));
}

/// A frame of an earlier lease of the same console (its old epoch, still
/// on its way when the console released and was granted again) neither
/// resumes the new lease nor moves the robot.
#[test]
fn a_frame_of_an_earlier_lease_neither_resumes_nor_moves() {
    let mut gate = Gate::new(GateConfig::default());
    let mut a = Console::new("a", Role::Remote);
    let mut t = 1.0;
    granted_and_resumed(&mut gate, &mut a, &mut t);
    let old_epoch = a.epoch;
    let mut f = a.frame(t, 0.0, gate.state_sent(t));
    f.release = true;
    gate.receive(f, t);
    assert!(gate.holder().is_none());
    // Asked again: a new lease, held until its own resume.
    run(&mut gate, &mut a, &mut t, 4, 0.0, 0.0);
    assert!(a.epoch > old_epoch && gate.hold().is_some());
    // The old lease's frames, newer seqs: a released resume, then a jog.
    let mut out = gate.step(t);
    for i in 0..24 {
        let v = if i < 4 { 0.0 } else { 5.0 };
        let mut f = a.frame(t, v, gate.state_sent(t));
        f.epoch = old_epoch;
        f.command.resume_seq = a.resume_seq + 1;
        gate.receive(f, t);
        t += 0.005;
        out = gate.step(t);
    }
    assert!(
        gate.hold().is_some(),
        "an old lease's frame resumed the new one"
    );
    assert!(!moving(&out));
}
