use super::*;
use crate::link::SimLink;
use std::sync::Mutex;

fn control() -> ControlLoop {
    let c = Config::default();
    ControlLoop::new(&c, Box::new(SimLink::new(&c)))
}

fn jog(trans_mm_s: f64, until_s: f64, now_s: f64) -> OperatorCommand {
    OperatorCommand {
        jog: PerAxis::new(
            AxisJog {
                velocity: trans_mm_s,
                until_s,
                since_s: 0.0,
                exact: true,
            },
            AxisJog::default(),
        ),
        halt: false,
        issued_s: now_s,
        ..OperatorCommand::halt(now_s)
    }
}

/// A disabling stop goes out as enable = 0 on every setpoint while it
/// lasts, from the first; a plain halt (stale input, Space) does not.
#[test]
fn a_disabling_stop_sends_enable_0_throughout_and_a_halt_does_not() {
    let config = Config::default();
    let writes = std::sync::Arc::new(Mutex::new(Vec::new()));
    let link = Written {
        inner: SimLink::new(&config),
        enabled: true,
        writes: writes.clone(),
    };
    let mut c = ControlLoop::new(&config, Box::new(link));
    let mut t = 0.0;
    let run = |c: &mut ControlLoop, cmd: OperatorCommand, until: f64, t: &mut f64| {
        while *t < until {
            c.tick(
                *t,
                &OperatorCommand {
                    issued_s: *t,
                    ..cmd
                },
            );
            *t += 0.005;
        }
    };
    run(&mut c, jog(10.0, 100.0, 0.0), 1.0, &mut t);
    run(&mut c, OperatorCommand::halt(0.0), 1.5, &mut t);
    let stop_at = writes.lock().unwrap().len();
    let disabled = OperatorCommand {
        disable: true,
        ..OperatorCommand::halt(0.0)
    };
    run(&mut c, disabled, 2.0, &mut t);
    let during = writes.lock().unwrap().len();
    run(&mut c, jog(10.0, 100.0, 0.0), 2.5, &mut t);
    let w: Vec<bool> = writes.lock().unwrap().iter().map(|&(_, e, _)| e).collect();
    assert!(
        w[..stop_at].iter().all(|&e| e),
        "a halt is no disabling stop"
    );
    assert!(
        w[stop_at..during].iter().all(|&e| !e),
        "every setpoint of the stop"
    );
    assert!(w[during..].iter().all(|&e| e), "enabled again after it");
}

#[test]
fn a_step_covers_exactly_its_distance() {
    let mut c = control();
    // 1 mm at 10 mm/s: 100 ms, deadline inside a period on purpose.
    let cmd = jog(10.0, 0.1023, 0.0);
    let mut t = 0.0;
    let mut last = None;
    while t < 0.5 {
        let mut cmd = cmd;
        cmd.issued_s = t;
        last = Some(c.tick(t, &cmd));
        t += 0.005;
    }
    let r = last.unwrap();
    assert!((r.ideal.trans - 1.023).abs() < 1e-9, "{:?}", r.ideal);
    assert!(
        (r.instrument.trans - 1.023).abs() < 1e-6,
        "{:?}",
        r.instrument
    );
    // The instrument is at rest (the follower may still be on its way
    // to where the strategy keeps it).
    assert_eq!(r.instrument_velocity, PerAxis::new(0.0, 0.0));
}

#[test]
fn a_stale_command_halts_the_robot() {
    let mut c = control();
    let cmd = jog(10.0, 100.0, 0.0);
    let mut t = 0.0;
    let mut stale_seen = false;
    let mut moved_after_stale = 0.0;
    let mut at_stale = None;
    while t < 1.0 {
        let r = c.tick(t, &cmd);
        if r.stale_command {
            stale_seen = true;
            let pos = r.instrument.trans;
            let start = *at_stale.get_or_insert(pos);
            moved_after_stale = pos - start;
            assert_eq!(r.drive.unwrap().phase, crate::drive::Phase::Halted);
        }
        t += 0.005;
    }
    assert!(stale_seen);
    // From 10 mm/s it brakes within 0.05 mm at 1000 mm/s^2.
    assert!(moved_after_stale < 0.06, "{moved_after_stale}");
}

#[test]
fn odometry_follows_the_clamped_carts_through_handovers() {
    let c = Config::default();
    let mut ctl = ControlLoop::new(&c, Box::new(SimLink::new(&c)));
    let mut odo = 0.0;
    let mut t = 0.0;
    let mut prev: Option<Telemetry> = None;
    while t < 3.0 {
        let cmd = jog(15.0, t + 1.0, t);
        let r = ctl.tick(t, &cmd);
        // Recompute odometry independently from the telemetry.
        if let (Some(tel), Some(p)) = (r.telemetry, prev) {
            let held: Vec<_> = CartId::ALL
                .into_iter()
                .filter(|&k| {
                    tel.carts[k].grip == GripState::Clamped && p.carts[k].grip == GripState::Clamped
                })
                .collect();
            if let Some(&k) = held.first() {
                odo += tel.carts[k].axes.trans.position - p.carts[k].axes.trans.position;
            }
        }
        prev = r.telemetry;
        t += 0.005;
    }
    let truth = ctl.link().instrument_truth().unwrap().trans;
    assert!(ctl.drive.handovers() >= 3);
    assert!(
        (odo - truth).abs() < 0.05,
        "odometry {odo} vs truth {truth}"
    );
}

#[test]
fn the_rate_after_a_stall_counts_the_steps_of_the_last_second() {
    let mut c = control();
    let mut t = 0.0;
    let mut r = None;
    while t < 2.0 {
        r = Some(c.tick(t, &OperatorCommand::halt(t)));
        t += 0.005;
    }
    let rate = r.unwrap().rate_hz;
    assert!((rate - 200.0).abs() <= 1.0, "{rate}");
    // Three seconds without a step, then two at once.
    t += 3.0;
    c.tick(t, &OperatorCommand::halt(t));
    let r = c.tick(t + 20e-6, &OperatorCommand::halt(t));
    assert_eq!(r.rate_hz, 2.0);
    assert!(r.worst_period_s > 2.9);
}

/// A link that replays telemetry frames, one per read, and accepts every
/// setpoint.
struct Frames(std::collections::VecDeque<Telemetry>);
impl Link for Frames {
    fn name(&self) -> String {
        "FRAMES".into()
    }
    fn read(&mut self, _now_s: f64) -> Result<Telemetry, crate::link::LinkError> {
        let t = self.0.front().copied().expect("a frame");
        if self.0.len() > 1 {
            self.0.pop_front();
        }
        Ok(t)
    }
    fn write(&mut self, _: &crate::robot::Setpoint, _: f64) -> Result<(), crate::link::LinkError> {
        Ok(())
    }
}

/// A handover that finishes inside one control period (cart B clamping
/// at its start and clamped at its end, cart A clamped at its start and
/// releasing at its end: no cart clamped at both) still moves the
/// instrument's estimate by what cart B moved, as a firmware faster than
/// the loop reports it; a cart released meanwhile (free, on its way home)
/// does not count.
#[test]
fn odometry_keeps_a_handover_inside_one_period() {
    let c = Config::default();
    let frame = |t: f64, a: (f64, GripState), b: (f64, GripState)| {
        let mut tel = SimLink::new(&c).read(0.0).unwrap();
        tel.time_s = t;
        for (cart, (x, grip)) in [(CartId::A, a), (CartId::B, b)] {
            tel.carts[cart].axes.trans.position = x;
            tel.carts[cart].axes.trans.velocity = 10.0;
            tel.carts[cart].grip = grip;
        }
        tel
    };
    use GripState::*;
    let frames = [
        frame(0.000, (1.00, Clamped), (-2.00, Clamping)),
        frame(0.005, (1.05, Releasing), (-1.95, Clamped)),
        frame(0.010, (1.10, Releasing), (-1.90, Clamped)),
        frame(0.015, (1.15, Clamping), (-1.85, Clamped)),
        // A stalled period: the next handover done inside it, A clamped,
        // B released and on its way home.
        frame(0.060, (1.60, Clamped), (-3.00, Released)),
    ];
    let mut ctl = ControlLoop::new(&c, Box::new(Frames(frames.into_iter().collect())));
    let mut moved = Vec::new();
    for t in [0.0, 0.005, 0.010, 0.015, 0.060] {
        moved.push(ctl.tick(t, &OperatorCommand::halt(t)).instrument.trans);
    }
    assert!(
        (moved[2] - 0.10).abs() < 1e-9,
        "estimate moved {moved:?} mm"
    );
    // 0.015 -> 0.060: only A carried it (+0.45 mm), not B's return.
    assert!(
        (moved[4] - 0.60).abs() < 1e-9,
        "estimate moved {moved:?} mm"
    );
}

/// An exact step keeps its distance where the drive slows the instrument
/// (the paper's algorithm at every handover, asked for more than it
/// keeps up with): the
/// time the slowing cost is added to the step, so it still covers exactly
/// what was asked.
#[test]
fn an_exact_step_covers_its_distance_where_the_drive_slows_it() {
    for v in [22.0, 30.0] {
        let mut config = Config::default();
        config.drive.strategy = crate::config::StrategyName::Paper;
        // Faster than the paper's algorithm keeps up with.
        config.translation.velocity_limit_mm_s = v;
        for p in &mut config.instruments {
            p.velocity_limit_mm_s = v;
        }
        let mut c = ControlLoop::new(&config, Box::new(SimLink::new(&config)));
        // 20 mm, through several handovers, each slowed.
        let cmd = jog(v, 20.0 / v, 0.0);
        let mut t = 0.0;
        let mut last = None;
        let mut slowed = 0.0;
        while t < 4.0 {
            let mut cmd = cmd;
            cmd.issued_s = t;
            let r = c.tick(t, &cmd);
            slowed += r.drive.map_or(0.0, |d| d.shortfall.trans) * 0.005;
            last = Some(r);
            t += 0.005;
        }
        let r = last.unwrap();
        assert!(
            slowed > 0.5,
            "{v} mm/s: the drive never slowed the step ({slowed} mm)"
        );
        assert!(
            (r.instrument.trans - 20.0).abs() < 1e-6,
            "{v} mm/s: {} mm of 20 (the drive's told velocity fell {slowed:.3} mm short)",
            r.instrument.trans
        );
    }
}

/// A link that records each setpoint written: (console time, enabled,
/// every axis told to rest).
struct Written {
    inner: SimLink,
    enabled: bool,
    writes: std::sync::Arc<Mutex<Vec<(f64, bool, bool)>>>,
}
impl Link for Written {
    fn name(&self) -> String {
        "WRITTEN".into()
    }
    fn read(&mut self, now_s: f64) -> Result<Telemetry, crate::link::LinkError> {
        self.inner.read(now_s)
    }
    fn write(
        &mut self,
        sp: &crate::robot::Setpoint,
        now_s: f64,
    ) -> Result<(), crate::link::LinkError> {
        let rests = crate::robot::CartId::ALL.iter().all(|&c| {
            let a = sp.carts[c].axes;
            a.trans == crate::robot::AxisCommand::Velocity(0.0)
                && a.rot == crate::robot::AxisCommand::Velocity(0.0)
        });
        self.writes
            .lock()
            .unwrap()
            .push((now_s, self.enabled, rests));
        self.inner.write(sp, now_s)
    }
    fn set_enabled(&mut self, enabled: bool) {
        self.enabled = enabled;
        self.inner.set_enabled(enabled);
    }
}

/// An E-STOP read from a device (the input thread's latch) halts and
/// disables the robot from the control thread's next period on, while the
/// console, which has not taken it in (a busy or frozen event loop), still
/// sends its jog: the latch's head start, watched where the setpoints go.
#[test]
fn an_e_stop_read_halts_the_control_thread_before_the_console_takes_it_in() {
    let config = Config::default();
    let writes = std::sync::Arc::new(Mutex::new(Vec::new()));
    let link = Written {
        inner: SimLink::new(&config),
        enabled: true,
        writes: writes.clone(),
    };
    let control = ControlLoop::new(&config, Box::new(link));
    let clock = crate::link::Clock::start();
    let latch = thread::StopLatch::new();
    let t = ControlThread::spawn_with(control, clock, latch.clone(), false, |_| true);
    let jog_for = |t: &ControlThread, s: f64| {
        let end = clock.now_s() + s;
        while clock.now_s() < end {
            let now = clock.now_s();
            t.send(jog(10.0, now + 100.0, now));
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    };
    jog_for(&t, 0.5);
    let tripped_at = clock.now_s();
    latch.estop_read();
    jog_for(&t, 0.3);
    t.shutdown();
    let w = writes.lock().unwrap().clone();
    assert!(
        w.iter().any(|&(at, _, rests)| at < tripped_at && !rests),
        "the jog never moved anything"
    );
    // The period under way when the latch was set may still write its
    // setpoint; every one after it halts and disables.
    let after: Vec<_> = w
        .iter()
        .filter(|&&(at, ..)| at > tripped_at)
        .skip(1)
        .collect();
    assert!(
        after.len() > 20,
        "{} setpoints after the E-STOP",
        after.len()
    );
    for &&(at, enabled, rests) in &after {
        assert!(
            rests && !enabled,
            "{:.1} ms after the E-STOP was read: enabled {enabled}, rests {rests}",
            (at - tripped_at) * 1e3
        );
    }
}
