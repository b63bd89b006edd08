//! The control loop allocates nothing in its steady state: a step that
//! waited for the allocator could miss its period, and the loop runs on a
//! real-time thread. Counted by dhat's heap profiler, which replaces the
//! global allocator in this test binary only, over every thread of the
//! console's side (the serial link's thread too); one test, since the
//! profiler counts the whole process.

use roboevi::config::Config;
use roboevi::control::{AxisJog, ControlLoop, OperatorCommand};
use roboevi::link::SimLink;
use roboevi::robot::PerAxis;

#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

/// Steady jogging on the simulated robot, through handovers, a stop and a
/// restart: after a warm-up (buffers grown to their working size), ten
/// seconds of control steps allocate no block.
#[test]
fn a_control_step_allocates_nothing_in_steady_state() {
    let _profiler = dhat::Profiler::builder().testing().build();
    on_the_simulated_robot();
    #[cfg(unix)]
    over_serial_to_the_firmware_simulator();
}

fn command(now_s: f64, v: f64) -> OperatorCommand {
    OperatorCommand {
        jog: PerAxis::new(
            AxisJog {
                velocity: v,
                until_s: f64::INFINITY,
                since_s: 0.0,
                exact: false,
            },
            AxisJog {
                velocity: 0.5 * v,
                until_s: f64::INFINITY,
                since_s: 0.0,
                exact: false,
            },
        ),
        halt: false,
        issued_s: now_s,
        ..OperatorCommand::halt(now_s)
    }
}

/// The velocity over a cycle: in, stop, out, stop.
fn velocity(t: f64) -> f64 {
    match (t / 2.0) as u64 % 4 {
        0 => 15.0,
        2 => -15.0,
        _ => 0.0,
    }
}

fn on_the_simulated_robot() {
    let config = Config::default();
    let mut control = ControlLoop::new(&config, Box::new(SimLink::new(&config)));
    let period = config.control_period_s();
    let mut handovers = 0;
    let mut t = 0.0;
    let mut run = |seconds: f64, control: &mut ControlLoop| {
        let end = t + seconds;
        while t < end {
            let r = control.tick(t, &command(t, velocity(t)));
            handovers = r.handovers;
            assert!(r.faults.is_empty() && r.link_error.is_none(), "{r:?}");
            t += period;
        }
    };
    run(10.0, &mut control);
    let before = dhat::HeapStats::get();
    run(10.0, &mut control);
    let after = dhat::HeapStats::get();
    assert!(handovers > 10, "{handovers} handovers");
    dhat::assert_eq!(
        after.total_blocks - before.total_blocks,
        0,
        "allocations over 2000 control steps"
    );
}

/// The same over the serial link, to `roboevi firmware-sim` in its own
/// process, in real time: the link's thread reads and writes every frame,
/// and nothing on the console's side allocates for it.
#[cfg(unix)]
fn over_serial_to_the_firmware_simulator() {
    use roboevi::control::Clock;
    use roboevi::link::serial::SerialLink;
    use std::io::BufRead;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["firmware-sim", "--referenced"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the firmware simulator starts");
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let path = line.trim().rsplit(' ').next().unwrap().to_string();
    let config = Config::default();
    let clock = Clock::start();
    let link = SerialLink::connect(&path, 115_200, &config, clock).unwrap();
    let mut control = ControlLoop::new(&config, Box::new(link));
    let period = std::time::Duration::from_secs_f64(config.control_period_s());
    let mut handovers = 0;
    // `stall_at_s`: once that far in, the loop stalls 40 ms and then
    // catches up, several steps back to back (as on a loaded machine).
    let mut run = |seconds: f64, stall_at_s: Option<f64>, control: &mut ControlLoop| {
        let start = clock.now_s();
        let mut next = std::time::Instant::now();
        let mut stall = stall_at_s;
        while clock.now_s() - start < seconds {
            let t = clock.now_s();
            let r = control.tick(t, &command(t, velocity(t - start)));
            assert!(r.faults.is_empty() && r.link_error.is_none(), "{r:?}");
            handovers = r.handovers;
            next += period;
            if stall.is_some_and(|s| t - start >= s) {
                stall = None;
                std::thread::sleep(std::time::Duration::from_millis(40));
            }
            std::thread::sleep(next.saturating_duration_since(std::time::Instant::now()));
        }
    };
    run(3.0, None, &mut control);
    let before = dhat::HeapStats::get();
    // The drive's queue of setpoints in flight once grew in such a burst:
    // an allocation, on a loaded machine now and then.
    run(4.0, Some(2.0), &mut control);
    let after = dhat::HeapStats::get();
    let _ = child.kill();
    let _ = child.wait();
    assert!(handovers > 3, "{handovers} handovers");
    dhat::assert_eq!(
        after.total_blocks - before.total_blocks,
        0,
        "allocations over 4 s of control steps over serial"
    );
}
