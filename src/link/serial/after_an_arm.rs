use super::*;
use crate::link::firmware::FirmwareSim;
use crate::robot::{CartSetpoint, GripCommand};
use serialport::SerialPort;
use std::sync::atomic::{AtomicBool, Ordering};

/// Marks the telemetry the fake firmware sends in its watchdog state.
const MARK_MM: f32 = 1.234;

/// A firmware that trips its watchdog as soon as it has applied the
/// first setpoint after an arm. Such a frame's state is from after the
/// arm (its applied_seq says so), so the host believes it at once: no
/// telemetry of that frame is ever taken as sound. (It once ignored
/// any fault state for 200 ms after an arm.)
/// The firmware simulator on a pseudo-terminal, in a thread, until
/// `done`; with `trip`, every frame after it applied a setpoint of seq
/// `trip` or more reports the watchdog state (marked by `MARK_MM`). It
/// reads what the host sent `lag` late, and meanwhile goes on sending
/// telemetry of its state before.
fn firmware(
    config: &Config,
    trip: Option<u32>,
    lag: Duration,
    done: Arc<AtomicBool>,
) -> (String, std::thread::JoinHandle<()>) {
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let config = config.clone();
    let thread = std::thread::spawn(move || {
        let _slave = slave;
        let _ = master.set_timeout(Duration::from_millis(1));
        let mut fw = FirmwareSim::new(&config, 9);
        let clock = Clock::start();
        let mut next = 0.0;
        let mut buf = [0u8; 512];
        let mut inbox: VecDeque<(f64, Vec<u8>)> = VecDeque::new();
        while !done.load(Ordering::Relaxed) {
            let now = clock.now_s();
            if let Ok(n) = master.read(&mut buf) {
                inbox.push_back((now, buf[..n].to_vec()));
            }
            while inbox
                .front()
                .is_some_and(|(at, _)| now - at >= lag.as_secs_f64())
            {
                let (_, bytes) = inbox.pop_front().unwrap();
                let reply = fw.receive(&bytes, now);
                let _ = master.write_all(&reply);
            }
            if now >= next {
                next += 0.005;
                let frame = fw.tick(now);
                let mut out = frame.clone();
                Decoder::new().feed(&frame, |m| {
                    if let Message::Telemetry {
                        applied_seq,
                        firmware_time_ms,
                        mut carts,
                        watchdog_trips,
                        bad_frames,
                        refused,
                        refusal,
                        unsent_frames,
                        air,
                        ..
                    } = m
                        && trip.is_some_and(|t| applied_seq >= t)
                    {
                        carts[0].trans_mm = MARK_MM;
                        out = Message::Telemetry {
                            applied_seq,
                            firmware_time_ms,
                            carts,
                            state: state::WATCHDOG,
                            watchdog_trips,
                            bad_frames,
                            refused,
                            refusal,
                            unsent_frames,
                            air,
                        }
                        .frame();
                    }
                });
                let _ = master.write_all(&out);
            }
        }
    });
    (path, thread)
}

fn rest() -> Setpoint {
    Setpoint {
        carts: PerCart([CartSetpoint::rest(GripCommand::Clamp); 2]),
    }
}

/// A second session on a firmware the first left disarmed (enable = 0
/// at its end) and with a high applied_seq: the frames from before the
/// new arm say "disarmed", and are not believed; the new session's seq
/// goes on from the firmware's, so its arm is told apart. (A session
/// numbering from 0 again took the old frames for armed ones and held
/// with "firmware disarmed itself".)
#[test]
fn a_second_session_is_not_misled_by_the_first_ones_frames() {
    let config = Config::default();
    let done = Arc::new(AtomicBool::new(false));
    let (path, fw) = firmware(&config, None, Duration::from_millis(30), done.clone());
    let clock = Clock::start();
    let mut first = SerialLink::connect(&path, 115_200, &config, clock).unwrap();
    for _ in 0..60 {
        first.write(&rest(), clock.now_s()).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        first.read(clock.now_s()).unwrap();
    }
    first.set_enabled(false);
    for _ in 0..10 {
        first.write(&rest(), clock.now_s()).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(first);
    std::thread::sleep(Duration::from_millis(150));
    let mut second = SerialLink::connect(&path, 115_200, &config, clock).unwrap();
    let start = clock.now_s();
    while clock.now_s() - start < 0.4 {
        second.write(&rest(), clock.now_s()).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        if let Err(e) = second.read(clock.now_s()) {
            done.store(true, Ordering::Relaxed);
            panic!("{e}");
        }
    }
    done.store(true, Ordering::Relaxed);
    fw.join().unwrap();
}

/// A firmware that trips its watchdog as soon as it has applied the
/// first setpoint after an arm. Such a frame's state is from after the
/// arm (its applied_seq says so), so the host believes it at once: no
/// telemetry of that frame is ever taken as sound. (It once ignored
/// any fault state for 200 ms after an arm.)
#[test]
fn a_fault_state_after_the_arm_was_taken_is_believed_at_once() {
    let config = Config::default();
    let done = Arc::new(AtomicBool::new(false));
    let (path, firmware) = firmware(&config, Some(1), Duration::ZERO, done.clone());
    let clock = Clock::start();
    let mut link = SerialLink::connect(&path, 115_200, &config, clock).unwrap();
    let mut outcome = None;
    while clock.now_s() < 2.0 && outcome.is_none() {
        link.write(&rest(), clock.now_s()).unwrap();
        std::thread::sleep(Duration::from_millis(2));
        match link.read(clock.now_s()) {
            Ok(t) => assert_ne!(
                t.carts[CartId::A].axes.trans.position,
                MARK_MM as f64,
                "telemetry of a watchdog state taken as sound"
            ),
            Err(e) => outcome = Some(e),
        }
    }
    done.store(true, Ordering::Relaxed);
    firmware.join().unwrap();
    match outcome {
        Some(LinkError::Halted { why, telemetry }) => {
            assert!(why.contains("watchdog"), "{why}");
            let t = telemetry.unwrap();
            assert_eq!(t.carts[CartId::A].axes.trans.position, MARK_MM as f64);
        }
        other => panic!("{other:?}"),
    }
}

/// A setpoint the firmware's own rules refuse (both grippers told to open
/// without the exchange bit): the link halts at once, naming the refusal;
/// the firmware kept both grippers clamped.
#[test]
fn a_refused_setpoint_halts_the_link_naming_the_refusal() {
    let config = Config::default();
    let done = Arc::new(AtomicBool::new(false));
    let (path, firmware) = firmware(&config, None, Duration::ZERO, done.clone());
    let clock = Clock::start();
    let mut link = SerialLink::connect(&path, 115_200, &config, clock).unwrap();
    let start = clock.now_s();
    while clock.now_s() - start < 0.2 {
        link.write(&rest(), clock.now_s()).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        if let Err(e) = link.read(clock.now_s()) {
            done.store(true, Ordering::Relaxed);
            panic!("at rest: {e}");
        }
    }
    let open = Setpoint {
        carts: PerCart([CartSetpoint::rest(GripCommand::Release); 2]),
    };
    let mut outcome = None;
    while clock.now_s() - start < 1.0 && outcome.is_none() {
        link.write(&open, clock.now_s()).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        outcome = link.read(clock.now_s()).err();
    }
    done.store(true, Ordering::Relaxed);
    firmware.join().unwrap();
    match outcome {
        Some(LinkError::Halted { why, telemetry }) => {
            assert_eq!(
                why,
                "firmware refused a setpoint: it would open the last clamped gripper outside an exchange"
            );
            let t = telemetry.unwrap();
            for c in CartId::ALL {
                assert_eq!(t.carts[c].grip, GripState::Clamped);
            }
        }
        other => panic!("{other:?}"),
    }
}
