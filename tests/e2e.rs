//! The real binary in a pseudo-terminal, its screen read through a terminal
//! emulator: jog the instrument with keys, see it move and hand over, quit,
//! and find the terminal restored.

mod common;

use common::terminal::{Console, scratch_dir as scratch};

use std::time::{Duration, Instant};

#[test]
fn jog_hand_over_quit_and_the_terminal_is_restored() {
    // Not on a serial link, but its load would compete with one's 100 ms
    // telemetry deadline on a small machine.
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut c = Console::start("--key-release repeat");
    c.wait_for_mode("READY", Duration::from_secs(20));
    assert!(c.screen().contains("keys: repeat 120 ms"));
    assert_eq!(c.number_after("depth"), 0.0);

    // Full speed, then hold "w" as auto-repeat does, for 2 s.
    c.send(b"\t\t");
    c.wait_for("P3 100%", Duration::from_secs(5));
    c.hold_key(b"w", Duration::from_secs(2));
    c.wait_for("handover: cart", Duration::from_secs(5));
    c.pump(Duration::from_millis(500));
    let depth = c.number_after("depth");
    assert!(depth > 20.0, "moved only {depth} mm:\n{}", c.screen());
    assert!(c.number_after("handovers") >= 1.0);
    assert_eq!(c.number_after("faults"), 0.0);
    assert!(
        c.screen().contains("READY"),
        "at rest after the key stops:\n{}",
        c.screen()
    );

    // E-STOP blocks motion until reset.
    c.send(b"\x1b");
    c.wait_for_mode("E-STOP", Duration::from_secs(5));
    for _ in 0..10 {
        c.send(b"w");
        c.pump(Duration::from_millis(30));
    }
    c.wait_for("motion refused", Duration::from_secs(5));
    assert_eq!(c.number_after("depth"), depth);
    c.send(b"r");
    c.wait_for("E-STOP reset", Duration::from_secs(5));

    c.send(b"q");
    let after = c.wait_for_exit(Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");
    assert!(after.contains("session ended at depth"), "{after}");
    // Recorded by default, in the data directory, and closed whole.
    assert!(after.contains("recorded to "), "{after}");
    let files = c.recordings();
    assert_eq!(files.len(), 1, "{files:?}");
    let rec = roboevi::record::Recording::read(&files[0]).unwrap();
    assert_eq!(
        rec.damage, None,
        "a console that quits closes its recording"
    );
    assert!(rec.controls().count() > 100);
    // Raw mode is off again: canonical input and echo.
    assert!(
        after.contains(" icanon") && after.contains(" echo "),
        "{after}"
    );
    assert!(!after.contains("-icanon"), "{after}");
    // The alternate screen was left and the cursor shown, after it was entered.
    let raw = String::from_utf8_lossy(&c.raw);
    let entered = raw.find("\x1b[?1049h").expect("alternate screen entered");
    let left = raw.rfind("\x1b[?1049l").expect("alternate screen left");
    assert!(left > entered);
    assert!(raw[left..].contains("\x1b[?25h") || raw[entered..left].contains("\x1b[?25h"));
    let _ = c.child.wait();
}

#[test]
fn without_a_terminal_the_console_says_so() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("the console needs a terminal"), "{err}");
    assert_eq!(err.lines().count(), 1);
}

/// `roboevi firmware-sim` in the background; its device path.
struct FirmwareSim {
    child: std::process::Child,
    path: String,
    /// Where its stderr goes (the faults of its simulated robot).
    stderr: std::path::PathBuf,
    /// Kept open: the simulator stops when its output goes away.
    _stdout: std::io::BufReader<std::process::ChildStdout>,
}

impl FirmwareSim {
    /// A firmware simulator whose carts boot referenced (at home), as
    /// most tests want.
    fn start(args: &[&str]) -> FirmwareSim {
        let mut all = vec!["--referenced"];
        all.extend_from_slice(args);
        FirmwareSim::start_as_booted(&all)
    }

    /// As a robot powers up: carts where they were left, not referenced.
    fn start_as_booted(args: &[&str]) -> FirmwareSim {
        use std::io::BufRead;
        let stderr = scratch("fw").join("stderr");
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .arg("firmware-sim")
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .expect("the firmware simulator starts");
        let mut line = String::new();
        let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
        stdout.read_line(&mut line).unwrap();
        let path = line.trim().rsplit(' ').next().unwrap().to_string();
        assert!(path.starts_with("/dev/"), "{line}");
        FirmwareSim {
            child,
            path,
            stderr,
            _stdout: stdout,
        }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }
}

impl Drop for FirmwareSim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `roboevi --port` on `fw`, which must refuse it: its one-line message.
fn refusal(fw: &FirmwareSim) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["--port", &fw.path])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{err}");
    err
}

/// Pseudo-terminal pairs are not safe to create from several threads.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn over_serial_the_console_drives_the_firmware_and_holds_when_it_vanishes() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut fw = FirmwareSim::start(&[]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    assert!(c.screen().contains(&fw.path));
    c.send(b"\t\t");
    c.wait_for("P3 100%", Duration::from_secs(5));
    c.hold_key(b"w", Duration::from_secs(2));
    c.wait_for("handover: cart", Duration::from_secs(5));
    c.pump(Duration::from_millis(400));
    let depth = c.number_after("depth");
    assert!(
        depth > 20.0,
        "moved {depth} mm over serial:\n{}",
        c.screen()
    );
    assert_eq!(c.number_after("faults"), 0.0, "{}", c.screen());
    // The robot goes away: HOLD with the reason, fast.
    let _ = fw.child.kill();
    let t0 = Instant::now();
    let screen = c.wait_for("link lost: the port closed", Duration::from_secs(2));
    assert!(
        t0.elapsed() < Duration::from_millis(600),
        "{:?}",
        t0.elapsed()
    );
    assert_eq!(c.mode(), "HOLD", "{screen}");
    c.send(b"q");
    let after = c.wait_for("roboevi exited", Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");
}

/// An instrument exchange over serial, on the firmware's own logic: the
/// setpoints that open the second gripper carry the exchange bit, so the
/// firmware opens both (it refuses that otherwise); both close on the new
/// instrument; no fault on either side, nothing refused.
#[test]
fn an_exchange_over_serial_opens_both_grippers_with_the_firmwares_consent() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&[]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.send(b"x");
    c.wait_for("Enter", Duration::from_secs(5));
    c.send(b"\r");
    c.wait_for("open: load the instrument", Duration::from_secs(15));
    assert_eq!(c.mode(), "EXCHANGE", "{}", c.screen());
    c.send(b"2");
    c.pump(Duration::from_millis(200));
    c.send(b"\r");
    let screen = c.wait_for("exchange done", Duration::from_secs(10));
    assert_eq!(c.number_after("faults"), 0.0, "{screen}");
    assert!(!screen.contains("refused a setpoint"), "{screen}");
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
    let robot = fw.stderr();
    assert!(!robot.contains("fault"), "the robot: {robot}");
    let logged = logged_lines(&c);
    assert!(
        logged.iter().any(|l| l.contains("both grippers opening")),
        "{logged:#?}"
    );
    assert!(
        !logged
            .iter()
            .any(|l| l.starts_with("fault: ") || l.contains("refused a setpoint")),
        "{logged:#?}"
    );
}

/// A robot that powers up as a real one does, its carts where they were
/// left and not referenced: nothing moves, the console says how to go on;
/// confirmed, the carts reference one at a time, then it drives.
#[test]
fn a_robot_that_boots_unreferenced_moves_only_after_the_operator_references_it() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start_as_booted(&[]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for("NOT REFERENCED", Duration::from_secs(20));
    c.send(b"w");
    c.wait_for(
        "motion refused: the carts are not refer",
        Duration::from_secs(5),
    );
    assert_eq!(c.number_after("depth"), 0.0, "{}", c.screen());
    c.send(b"e");
    c.wait_for("Reference the carts?", Duration::from_secs(5));
    c.send(b"\r");
    c.wait_for_mode("REFERENCING", Duration::from_secs(5));
    c.wait_for("position unknown: referencing", Duration::from_secs(5));
    c.wait_for_mode("READY", Duration::from_secs(40));
    assert!(c.screen().contains("carts referenced"), "{}", c.screen());
    c.hold_key(b"w", Duration::from_secs(2));
    c.pump(Duration::from_millis(400));
    let depth = c.number_after("depth");
    assert!(depth > 5.0, "moved {depth} mm:\n{}", c.screen());
    assert_eq!(c.number_after("faults"), 0.0, "{}", c.screen());
    c.send(b"q");
    let after = c.wait_for("roboevi exited", Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");
}

/// An E-STOP in mid-referencing ends it (the firmware ends it too); after
/// the reset, `e` and `Enter` start it again and it finishes: the firmware
/// reports both carts referenced (READY), and a jog moves.
#[test]
fn referencing_stopped_by_an_e_stop_starts_again_after_the_reset() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start_as_booted(&[]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for("NOT REFERENCED", Duration::from_secs(20));
    c.send(b"e");
    c.wait_for("Reference the carts?", Duration::from_secs(5));
    c.send(b"\r");
    c.wait_for("position unknown: referencing", Duration::from_secs(5));
    c.send(b"\x1b");
    c.wait_for_mode("E-STOP", Duration::from_secs(2));
    c.send(b"r");
    c.wait_for(" NOT REFERENCED ", Duration::from_secs(2));
    c.send(b"e");
    c.wait_for("Reference the carts?", Duration::from_secs(5));
    c.send(b"\r");
    c.wait_for_mode("READY", Duration::from_secs(40));
    c.hold_key(b"w", Duration::from_secs(2));
    c.pump(Duration::from_millis(400));
    let depth = c.number_after("depth");
    assert!(depth > 5.0, "moved {depth} mm:\n{}", c.screen());
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
}

#[test]
fn a_firmware_with_other_message_definitions_is_refused() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--fingerprint", "12345678"]);
    let err = refusal(&fw);
    assert!(
        err.contains(
            "refusing to arm: message definitions differ: firmware fingerprint 0x12345678"
        ),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}

#[test]
fn opening_at_1200_baud_is_refused_with_the_reason() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["--port", "/dev/ttyACM0", "--baud", "1200"])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        err.contains("1200 baud would reboot an RP2040 into its bootloader"),
        "{err}"
    );
}

/// The grip words of both cart panels, in screen order.
fn grips(screen: &str) -> Vec<&str> {
    screen
        .split("grip ")
        .skip(1)
        .filter_map(|s| s.split_whitespace().next())
        .collect()
}

#[test]
fn a_stalled_firmware_trips_its_watchdog_and_the_console_holds_with_grips_kept() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--stall-after-s", "8"]);
    let mut c = Console::start_on_robot(&fw.path);

    c.wait_for_mode("READY", Duration::from_secs(20));
    // At rest the follower, once home, is held clamped as well.
    let end = std::time::Instant::now() + Duration::from_secs(5);
    while grips(&c.screen()) != ["CLAMPED", "CLAMPED"] {
        assert!(std::time::Instant::now() < end, "{}", c.screen());
        c.pump(Duration::from_millis(50));
    }
    let before: Vec<String> = grips(&c.screen()).iter().map(|s| s.to_string()).collect();
    c.wait_for("watchdog", Duration::from_secs(10));
    // The status bar's mode, not text that is always somewhere on screen.
    assert_eq!(c.mode(), "HOLD", "{}", c.screen());
    c.pump(Duration::from_millis(300));
    assert_eq!(grips(&c.screen()), before, "{}", c.screen());
    // Re-arming a firmware that still does not listen holds again.
    c.send(b"h");
    c.wait_for("re-armed", Duration::from_secs(2));
    c.pump(Duration::from_millis(500));
    assert_eq!(c.mode(), "HOLD", "{}", c.screen());
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
}

#[test]
fn a_firmware_restart_is_a_fault_until_the_operator_re_arms() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--reboot-after-s", "8"]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    let screen = c.wait_for("boot id", Duration::from_secs(10));
    assert!(screen.contains("firmware restarted"), "{screen}");
    assert_eq!(c.mode(), "HOLD", "{screen}");
    // It stays on HOLD by itself...
    c.pump(Duration::from_millis(500));
    assert_eq!(c.mode(), "HOLD", "{}", c.screen());
    // ...and the operator's re-arm accepts the new boot.
    c.send(b"h");
    c.wait_for_mode("READY", Duration::from_secs(3));
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
}

/// The grippers' air supply lost (a hose off): the console holds naming
/// it; a re-arm while it is still down holds again; once it is back the
/// operator's re-arm drives again.
#[test]
fn a_lost_air_supply_holds_until_it_is_back_and_the_operator_re_arms() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--air-loss-after-s", "8", "--air-restore-after-s", "14"]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    let screen = c.wait_for("air supply lost", Duration::from_secs(10));
    assert_eq!(c.mode(), "HOLD", "{screen}");
    // The screen tells the truth: no gripper holds, whatever the valves.
    let end = std::time::Instant::now() + Duration::from_secs(2);
    while grips(&c.screen()) != ["RELEASED", "RELEASED"] {
        assert!(std::time::Instant::now() < end, "{}", c.screen());
        c.pump(Duration::from_millis(50));
    }
    c.send(b"h");
    c.wait_for("re-armed", Duration::from_secs(2));
    c.pump(Duration::from_millis(500));
    assert_eq!(c.mode(), "HOLD", "still lost: {}", c.screen());
    // Back at 14 s from the firmware's start: the operator re-arms until
    // it takes (each try before then holds again, as above).
    let end = std::time::Instant::now() + Duration::from_secs(20);
    while c.mode() != "READY" {
        assert!(std::time::Instant::now() < end, "{}", c.screen());
        c.send(b"h");
        c.pump(Duration::from_millis(700));
    }
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
}

/// The README's figure: telemetry more than 100 ms old holds the robot.
/// Frames held back 60 ms (round trip about 65 ms) leave the console
/// READY and jogging; held back 150 ms, it holds and says why.
#[test]
fn telemetry_older_than_100_ms_holds_and_younger_does_not() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    for (delay_ms, holds) in [("60", false), ("150", true)] {
        let fw = FirmwareSim::start(&["--delay-ms", delay_ms]);
        let mut c = Console::start_on_robot(&fw.path);
        if holds {
            c.wait_for_mode("HOLD", Duration::from_secs(20));
            let screen = c.screen();
            assert!(
                screen.contains("telemetry") || screen.contains("round trip"),
                "{screen}"
            );
        } else {
            c.wait_for_mode("READY", Duration::from_secs(20));
            c.hold_key(b"w", Duration::from_millis(1500));
            c.pump(Duration::from_millis(300));
            let screen = c.screen();
            assert_eq!(c.mode(), "READY", "{delay_ms} ms:\n{screen}");
            assert!(c.number_after("depth") > 1.0, "{screen}");
            assert_eq!(c.number_after("faults"), 0.0, "{screen}");
            let rtt = c.number_after("round trip");
            assert!(
                (60.0..100.0).contains(&rtt),
                "round trip {rtt} ms:\n{screen}"
            );
        }
        c.send(b"q");
        c.wait_for("roboevi exited", Duration::from_secs(10));
    }
}

#[test]
fn corrupted_and_delayed_telemetry_is_counted_and_motion_goes_on() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--corrupt-every", "25", "--delay-ms", "15"]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.hold_key(b"w", Duration::from_millis(1500));
    c.pump(Duration::from_millis(400));
    let screen = c.screen();
    assert_eq!(c.mode(), "READY", "{screen}");
    assert!(!screen.contains("HOLD"), "{screen}");
    assert!(c.number_after("depth") > 5.0, "{screen}");
    assert_eq!(c.number_after("faults"), 0.0, "{screen}");
    // 200 frames a second, one in 25 corrupted: several caught by the CRC.
    assert!(c.number_after("bad in") >= 5.0, "{screen}");
    // The delay shows in the round trip.
    assert!(c.number_after("round trip") >= 15.0, "{screen}");
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
}

#[test]
fn a_firmware_speaking_another_protocol_version_is_refused() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--protocol-version", "9"]);
    let err = refusal(&fw);
    assert!(
        err.contains("refusing to arm: protocol version differs: firmware 9, console"),
        "{err}"
    );
}

/// E-STOP and HOLD over serial disarm the firmware (enable = 0: it brings
/// the axes to rest and keeps the grips by itself); ending them arms it
/// again, and the instrument moves as before, with no fault.
#[test]
fn an_e_stop_over_serial_disarms_the_firmware_and_its_reset_arms_it() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&[]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.hold_key(b"w", Duration::from_millis(600));
    c.pump(Duration::from_millis(300));
    let before = c.number_after("depth");
    assert!(before > 1.0, "{}", c.screen());
    c.send(b"\x1b");
    c.wait_for_mode("E-STOP", Duration::from_secs(5));
    c.pump(Duration::from_millis(300));
    c.send(b"r");
    c.wait_for("E-STOP reset", Duration::from_secs(5));
    c.hold_key(b"w", Duration::from_millis(600));
    c.pump(Duration::from_millis(300));
    let after = c.number_after("depth");
    assert!(
        after > before + 1.0,
        "{before} then {after}:\n{}",
        c.screen()
    );
    // HOLD and its resume, the same way.
    c.send(b"h");
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    c.pump(Duration::from_millis(300));
    c.send(b"h");
    c.wait_for("resumed from HOLD", Duration::from_secs(5));
    c.hold_key(b"w", Duration::from_millis(600));
    c.pump(Duration::from_millis(300));
    let last = c.number_after("depth");
    assert!(last > after + 1.0, "{after} then {last}:\n{}", c.screen());
    let screen = c.screen();
    assert!(!screen.contains("disarmed itself"), "{screen}");
    assert_eq!(c.number_after("faults"), 0.0, "{screen}");
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
}

/// The firmware's cycle comes from its handshake: a 2 ms firmware's 500
/// frames a second count no loss, a 10 ms firmware's 100 none either; one
/// slower than the console's latency budget is refused, saying why.
#[test]
fn the_firmware_cycle_is_told_in_the_handshake_and_used() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--cycle-ms", "2"]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.pump(Duration::from_millis(1500));
    let screen = c.screen();
    assert!(c.number_after("telemetry") > 400.0, "{screen}");
    assert_eq!(c.number_after("lost"), 0.0, "{screen}");
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
    drop(fw);
    let fw = FirmwareSim::start(&["--cycle-ms", "10"]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.pump(Duration::from_millis(1500));
    let screen = c.screen();
    let rate = c.number_after("telemetry");
    assert!((80.0..=120.0).contains(&rate), "{screen}");
    assert_eq!(c.number_after("lost"), 0.0, "{screen}");
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
    drop(fw);
    let fw = FirmwareSim::start(&["--cycle-ms", "20"]);
    let err = refusal(&fw);
    assert!(
        err.contains("refusing to arm: the firmware's cycle is 20 ms; roboevi needs 1 to 10 ms"),
        "{err}"
    );
}

/// The recorder survives a kill at any point: the console is killed (no
/// chance to close the file) at several moments while jogging, and every
/// file reads back up to at most a second before the kill.
#[test]
fn a_killed_console_leaves_a_recording_readable_to_its_last_second() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    for (k, kill_after_ms) in [300u64, 1300, 2700].into_iter().enumerate() {
        let dir = scratch(&format!("kill{k}"));
        let dir_s = dir.to_string_lossy().into_owned();
        let mut c = Console::start_direct(&["--key-release", "repeat", "--record-dir", &dir_s]);
        c.wait_for_mode("READY", Duration::from_secs(20));
        let shown = Instant::now();
        c.hold_key(b"w", Duration::from_millis(kill_after_ms));
        let before_kill = shown.elapsed().as_secs_f64();
        let pid = c.child.process_id().expect("a pid") as i32;
        let status = std::process::Command::new("kill")
            .args(["-KILL", &pid.to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let _ = c.child.wait();
        let files: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
        assert_eq!(files.len(), 1, "one recording in {dir:?}");
        let rec = roboevi::record::Recording::read(&files[0].path())
            .unwrap_or_else(|e| panic!("killed after {kill_after_ms} ms: {e}"));
        // Killed: no summary or footer, so the reader says where the file
        // ends: after a whole chunk ("not closed"), or, killed while
        // writing one, inside it.
        let damage = rec
            .damage
            .clone()
            .expect("a killed recording is incomplete");
        assert!(
            damage.contains("is not closed: it ends after byte")
                || damage.contains("truncated inside the record at byte"),
            "{damage}"
        );
        assert_eq!(rec.session.kind, "console");
        // The console's clock started before its screen showed; the recorder
        // flushes every quarter second, and at most the last second may be
        // lost.
        assert!(
            rec.end_s() > before_kill - 1.0,
            "killed after {before_kill:.2} s on screen, recording ends at {:.2} s",
            rec.end_s()
        );
        // Key presses made it too (the operator's input).
        let keys = rec
            .entries
            .iter()
            .filter(|e| matches!(e.entry, roboevi::record::Entry::Input(_)))
            .count();
        if kill_after_ms > 1000 {
            assert!(keys > 0, "no input recorded");
            assert!(rec.controls().count() > 100, "too few control reports");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// A recording played back in a real terminal: the console's screen with
/// the replay's line, pause and seek, and the terminal restored after.
#[test]
fn a_recording_replays_in_the_terminal() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let dir = scratch("replay");
    let out = dir.join("run");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args([
            "experiment",
            "tracking",
            "--axes",
            "translation",
            "--trans-mm-s",
            "15",
        ])
        .args(["--distance-mm", "60", "--instrument", "catheter", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let file = out.join("recording.mcap");
    let mut c = Console::start(&format!("replay {} --speed 2", file.display()));
    let s = c.wait_for("REPLAY recording.mcap", Duration::from_secs(20));
    assert!(s.contains("x2 PLAYING"), "{s}");
    // It plays: the instrument goes in, handing over on the way.
    c.wait_for("handover: cart", Duration::from_secs(10));
    c.send(b" ");
    let paused = c.wait_for("PAUSED", Duration::from_secs(5));
    let depth = c.number_after("depth");
    c.pump(Duration::from_millis(500));
    assert_eq!(c.number_after("depth"), depth, "paused:\n{paused}");
    // End, then Home: back to the start, at rest.
    c.send(b"\x1b[4~");
    c.wait_for("END", Duration::from_secs(5));
    assert!(c.number_after("depth") > 59.0, "{}", c.screen());
    // Still paused (since the space above): Home goes to the start and
    // stays there.
    c.send(b"\x1b[1~");
    c.wait_for(
        "recording.mcap 0.0 / 5.5 s x2 PAUSED",
        Duration::from_secs(5),
    );
    c.pump(Duration::from_millis(300));
    assert!(
        c.screen().contains("0.0 / 5.5 s x2 PAUSED"),
        "{}",
        c.screen()
    );
    c.send(b"q");
    let after = c.wait_for_exit(Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");
    assert!(
        after.contains(" icanon") && !after.contains("-icanon"),
        "{after}"
    );
    let _ = c.child.wait();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The recording the console made, read whole.
fn only_recording(c: &Console) -> roboevi::record::Recording {
    let files = c.recordings();
    assert_eq!(files.len(), 1, "{files:?}");
    roboevi::record::Recording::read(&files[0]).unwrap()
}

/// The event log's lines of the console's only recording.
fn logged_lines(c: &Console) -> Vec<String> {
    only_recording(c)
        .entries
        .iter()
        .filter_map(|s| match &s.entry {
            roboevi::record::Entry::Log(l) => Some(l.text.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn a_burst_of_motion_keys_then_esc_stops_within_a_period_and_nothing_moves_after() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut c = Console::start("--key-release repeat");
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.send(b"\t\t");
    c.wait_for("P3 100%", Duration::from_secs(5));
    // 4 KiB of insert keys and an E-STOP in one write: a paste, or a laggy
    // link delivering what was typed all at once.
    let mut burst = vec![b'w'; 4096];
    burst.push(0x1b);
    c.send(&burst);
    c.wait_for_mode("E-STOP", Duration::from_secs(2));
    c.pump(Duration::from_millis(800));
    let depth = c.number_after("depth");
    assert!(depth.abs() < 0.2, "moved {depth} mm:\n{}", c.screen());
    // Another key releases nothing stranded.
    c.send(b"d");
    c.pump(Duration::from_millis(500));
    assert_eq!(c.number_after("depth"), depth);
    assert_eq!(c.mode(), "E-STOP");
    c.send(b"q");
    let after = c.wait_for("roboevi exited", Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");

    // In the recording: from the first key of the burst taken in, the robot
    // was halted within one control period and stayed so.
    let rec = only_recording(&c);
    use roboevi::record::Entry;
    let first_key = rec
        .entries
        .iter()
        .find(|s| {
            matches!(
                s.entry,
                Entry::Input(roboevi::console::Input::Key {
                    code: crossterm::event::KeyCode::Char('w'),
                    ..
                })
            )
        })
        .map(|s| s.time_s)
        .unwrap();
    let halted = |r: &roboevi::control::ControlReport| {
        r.drive
            .is_some_and(|d| d.phase == roboevi::drive::Phase::Halted)
    };
    let after_burst: Vec<_> = rec.controls().filter(|r| r.time_s > first_key).collect();
    // Counted in control steps, not milliseconds: the loop's own period
    // jitters on a loaded machine. At most the one step under way when the
    // E-STOP was read went out unhalted.
    let unhalted = after_burst.iter().take_while(|r| !halted(r)).count();
    assert!(
        unhalted <= 1,
        "{unhalted} control steps after the burst before the halt"
    );
    let first_halt = after_burst.iter().find(|r| halted(r)).unwrap().time_s;
    let moving_after: Vec<_> = after_burst
        .iter()
        .filter(|r| r.time_s > first_halt && !halted(r))
        .map(|r| r.time_s)
        .collect();
    assert!(moving_after.is_empty(), "not halted at {moving_after:?}");
}

#[test]
fn a_terminal_that_stops_reading_gets_no_replayed_motion_and_memory_stays_bounded() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut c = Console::start("--key-release repeat");
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.send(b"\t\t");
    c.wait_for("P3 100%", Duration::from_secs(5));
    c.hold_key(b"w", Duration::from_millis(600));
    // Nobody reads the console's output for a minute; the operator keeps
    // holding the key for all but the last second of it.
    c.paused.store(true, std::sync::atomic::Ordering::SeqCst);
    std::thread::sleep(Duration::from_secs(2));
    let rss_before = c.rss_kb();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(59) {
        c.send(b"w");
        std::thread::sleep(Duration::from_millis(30));
    }
    std::thread::sleep(Duration::from_secs(1));
    let rss_after = c.rss_kb();
    c.paused.store(false, std::sync::atomic::Ordering::SeqCst);
    c.pump(Duration::from_secs(3));
    let screen = c.screen();
    let _ = screen;
    assert!(
        rss_after < rss_before + 2048,
        "memory grew from {rss_before} kB to {rss_after} kB while the terminal did not read"
    );
    c.send(b"q");
    let after = c.wait_for("roboevi exited", Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");

    // The recording has a gap where the console could not take anything in;
    // after it, nothing moved: the keys typed meanwhile were not replayed.
    let rec = only_recording(&c);
    let controls: Vec<_> = rec.controls().collect();
    let (i, gap) = controls
        .windows(2)
        .enumerate()
        .map(|(i, w)| (i, w[1].time_s - w[0].time_s))
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    assert!(gap > 30.0, "no gap in the recording ({gap} s)");
    let told: Vec<&str> = rec
        .entries
        .iter()
        .filter_map(|s| match &s.entry {
            roboevi::record::Entry::Log(l) if l.text.contains("older than 120 ms dropped") => {
                Some(l.text.as_str())
            }
            _ => None,
        })
        .collect();
    assert!(!told.is_empty(), "the dropped keys were not told");
    // More keys came than the queue holds: the loss itself is a stop.
    assert!(
        rec.entries.iter().any(|s| matches!(&s.entry,
            roboevi::record::Entry::Log(l) if l.text.starts_with("terminal input lost"))),
        "the lost input was not told"
    );
    let resumed = &controls[i + 1..];
    let depth0 = resumed[0].instrument.trans;
    for r in resumed {
        assert!(
            (r.instrument.trans - depth0).abs() < 1e-6,
            "moved to {} mm at {:.2} s after the terminal read again (from {depth0})",
            r.instrument.trans,
            r.time_s
        );
    }
}

#[test]
fn terminating_signals_halt_close_the_recording_and_restore_the_terminal() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    for (signal, code) in [("TERM", 143), ("HUP", 129), ("INT", 130), ("QUIT", 131)] {
        let mut c = Console::start("--key-release repeat");
        c.wait_for_mode("READY", Duration::from_secs(20));
        c.send(b"\t\t");
        c.wait_for("P3 100%", Duration::from_secs(5));
        c.hold_key(b"w", Duration::from_millis(500));
        c.signal(signal);
        let after = c.wait_for_exit(Duration::from_secs(10));
        assert!(
            after.contains(&format!("roboevi exited {code}")),
            "{signal}: {after}"
        );
        assert!(
            after.contains(&format!("ended by SIG{signal}: axes at rest, grips kept")),
            "{after}"
        );
        assert!(
            after.contains(" icanon") && after.contains(" echo ") && !after.contains("-icanon"),
            "{signal}: {after}"
        );
        let raw = String::from_utf8_lossy(&c.raw);
        let entered = raw.find("\x1b[?1049h").expect("alternate screen entered");
        let left = raw.rfind("\x1b[?1049l").expect("alternate screen left");
        assert!(left > entered, "{signal}");
        assert!(
            raw[entered..].contains("\x1b[?25h"),
            "{signal}: cursor not shown"
        );
        // Halted before the end: the last report is at rest.
        let rec = only_recording(&c);
        assert_eq!(rec.damage, None, "{signal}: recording not closed");
        let last = rec.controls().last().unwrap();
        assert!(last.at_rest, "{signal}: not at rest at the end");
        let _ = c.child.wait();
    }
}

#[test]
fn a_job_control_stop_halts_gives_the_terminal_back_and_continue_holds() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut c = Console::start("--key-release repeat --no-record");
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.hold_key(b"w", Duration::from_millis(400));
    let pid = c.console_pid();
    let state = || {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
        stat.rsplit(')')
            .next()
            .unwrap()
            .split_whitespace()
            .next()
            .unwrap()
            .to_string()
    };
    let leaves = |c: &Console| {
        String::from_utf8_lossy(&c.raw)
            .matches("\x1b[?1049l")
            .count()
    };
    let enters = |c: &Console| {
        String::from_utf8_lossy(&c.raw)
            .matches("\x1b[?1049h")
            .count()
    };
    let (left0, entered0) = (leaves(&c), enters(&c));
    c.signal("TSTP");
    let end = Instant::now() + Duration::from_secs(3);
    while state() != "T" {
        assert!(Instant::now() < end, "not stopped: state {}", state());
        c.pump(Duration::from_millis(20));
    }
    c.pump(Duration::from_millis(200));
    assert!(
        leaves(&c) > left0,
        "the terminal was not given back before stopping"
    );
    c.signal("CONT");
    c.wait_for("continued: HOLD until h resumes", Duration::from_secs(5));
    assert!(enters(&c) > entered0, "the screen was not taken again");
    c.wait_for_mode("HOLD", Duration::from_secs(2));
    // Keys arrive one by one again (raw mode): motion is refused in HOLD,
    // and an E-STOP is an E-STOP.
    let depth = c.number_after("depth");
    c.hold_key(b"w", Duration::from_millis(300));
    assert_eq!(c.number_after("depth"), depth);
    c.send(b"\x1b");
    c.wait_for_mode("E-STOP", Duration::from_secs(2));

    // Stopped from outside (SIGSTOP cannot be caught) and continued: the
    // same HOLD, modes back.
    c.send(b"r");
    c.wait_for("E-STOP reset", Duration::from_secs(2));
    c.signal("STOP");
    std::thread::sleep(Duration::from_millis(300));
    c.signal("CONT");
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    c.send(b"\x1b");
    c.wait_for_mode("E-STOP", Duration::from_secs(2));
    c.send(b"q");
    let after = c.wait_for_exit(Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");
    assert!(!after.contains("-icanon"), "{after}");
}

#[test]
fn shifted_keys_in_a_kitty_terminal_do_what_the_key_table_says() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let mut c = Console::start("--key-release native --no-record");
    c.wait_for_mode("READY", Duration::from_secs(20));
    let raw = String::from_utf8_lossy(&c.raw).into_owned();
    // DISAMBIGUATE | REPORT_EVENT_TYPES | REPORT_ALTERNATE_KEYS |
    // REPORT_ALL_KEYS_AS_ESCAPE_CODES = 1 + 2 + 4 + 8.
    assert!(raw.contains("\x1b[>15u"), "keyboard flags not pushed");
    // Shift+] with its alternate key, as kitty sends it: press, release.
    c.send(b"\x1b[93:125;2u\x1b[93:125;2:3u");
    c.wait_for("assist: step", Duration::from_secs(2));
    c.wait_for_number("angle", 90.0, Duration::from_secs(10));
    assert_eq!(c.number_after("depth"), 0.0, "{}", c.screen());
    // Shift+[ : the other way.
    c.send(b"\x1b[91:123;2u\x1b[91:123;2:3u");
    c.wait_for_number("angle", 0.0, Duration::from_secs(10));
    assert_eq!(c.number_after("angle"), 0.0, "{}", c.screen());
    assert_eq!(c.number_after("depth"), 0.0);
    // A terminal that reports only the base key with Shift: nothing moves.
    c.send(b"\x1b[93;2u\x1b[93;2:3u");
    c.pump(Duration::from_millis(800));
    assert_eq!(c.number_after("depth"), 0.0, "{}", c.screen());
    assert_eq!(c.number_after("angle"), 0.0);
    // Shift+/ opens the help.
    c.send(b"\x1b[47:63;2u\x1b[47:63;2:3u");
    c.wait_for("Keys (? closes)", Duration::from_secs(2));
    c.send(b"\x1b[113u\x1b[113;1:3u");
    let after = c.wait_for("roboevi exited", Duration::from_secs(10));
    assert!(after.contains("roboevi exited 0"), "{after}");
}

#[test]
fn telemetry_that_cannot_be_true_holds_the_robot_and_says_why() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    for (lie, why, rearm) in [
        (
            "nan",
            "telemetry not a number: cart A translation position is NaN",
            false,
        ),
        (
            "driver-error",
            "driver error: cart A 0x0004 (low VIN)",
            true,
        ),
        ("state", "telemetry: firmware state 7 is not defined", false),
        (
            "grip",
            "telemetry: cart B grip code 9 is not defined",
            false,
        ),
    ] {
        let fw = FirmwareSim::start(&["--lie", lie, "--lie-after-s", "2"]);
        let mut c = Console::start_on_robot(&fw.path);
        c.wait_for_mode("READY", Duration::from_secs(20));
        c.send(b"\t\t");
        c.hold_key(b"w", Duration::from_secs(3));
        c.wait_for_mode("HOLD", Duration::from_secs(4));
        c.pump(Duration::from_millis(300));
        let depth = c.number_after("depth");
        c.hold_key(b"w", Duration::from_millis(500));
        assert_eq!(c.number_after("depth"), depth, "{lie}: moved in HOLD");
        // Re-arming works only where the telemetry itself is sound (a
        // driver error is reported truthfully: re-armed, it halts again).
        c.send(b"h");
        if rearm {
            c.wait_for("re-armed", Duration::from_secs(2));
        } else {
            c.wait_for(
                "the link is still down: cannot re-arm",
                Duration::from_secs(2),
            );
        }
        c.wait_for_mode("HOLD", Duration::from_secs(2));
        c.send(b"q");
        let after = c.wait_for("roboevi exited", Duration::from_secs(10));
        assert!(after.contains("roboevi exited 0"), "{lie}: {after}");
        // The reason, whole, in the event log.
        let logged = logged_lines(&c);
        assert!(
            logged
                .iter()
                .any(|l| l.starts_with(&format!("{why}: HOLD"))),
            "{lie}: {logged:#?}"
        );
    }
}

#[test]
fn faults_over_serial_are_the_faults_the_robot_suffers() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    // Motors that brake at a twentieth of what the firmware claims: no drive
    // can keep the carts off their ends. The console sees it from telemetry
    // alone, as the firmware simulator's own robot does.
    let fw = FirmwareSim::start(&["--weak-acceleration", "0.05"]);
    let mut c = Console::start_on_robot(&fw.path);
    c.wait_for_mode("READY", Duration::from_secs(20));
    c.send(b"\t\t");
    c.wait_for("P3 100%", Duration::from_secs(5));
    c.hold_key(b"w", Duration::from_secs(3));
    c.pump(Duration::from_millis(500));
    let faults = c.number_after("faults");
    let screen = c.screen();
    c.send(b"q");
    c.wait_for("roboevi exited", Duration::from_secs(10));
    let robot = fw.stderr();
    let robot_faults = robot.matches("firmware-sim: fault:").count();
    assert!(robot_faults > 0, "the robot suffered no fault: {robot}");
    assert!(faults > 0.0, "the console counted no fault:\n{screen}");
    let logged: Vec<String> = only_recording(&c)
        .entries
        .iter()
        .filter_map(|s| match &s.entry {
            roboevi::record::Entry::Log(l) if l.text.starts_with("fault: ") => Some(l.text.clone()),
            _ => None,
        })
        .collect();
    assert!(
        robot.contains("cart at a hard stroke end")
            && logged
                .iter()
                .any(|l| l.contains("cart at a hard stroke end")),
        "robot: {robot}\nconsole: {logged:#?}"
    );
}

#[test]
fn a_terminal_that_stops_output_never_stalls_a_real_robot_tracking_run() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&[]);
    let out = scratch("xoff");
    let out_dir = out.join("report");
    let mut c = Console::start_direct(&[
        "--port",
        &fw.path,
        "experiment",
        "tracking",
        "--out",
        out_dir.to_str().unwrap(),
        "--trans-mm-s",
        "10,-10",
        "--distance-mm",
        "20",
        "--axes",
        "translation",
        "--instrument",
        "guidewire",
    ]);
    c.wait_for("Type yes to start", Duration::from_secs(20));
    c.send(b"yes\r");
    c.wait_for("step 1/2", Duration::from_secs(5));
    // Ctrl-S: the terminal stops taking output (flow control) for 2 s.
    c.send(b"\x13");
    std::thread::sleep(Duration::from_secs(2));
    c.send(b"\x11");
    c.wait_for("report in", Duration::from_secs(30));
    let status = c.child.wait().unwrap();
    let raw = String::from_utf8_lossy(&c.raw).into_owned();
    assert!(status.success(), "{raw}");
    assert!(!raw.contains("the run stopped"), "{raw}");
    assert!(!raw.contains("telemetry late"), "{raw}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn robot_parameters_that_are_not_numbers_are_refused() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let fw = FirmwareSim::start(&["--lie", "parameters"]);
    let err = refusal(&fw);
    assert!(
        err.contains("refusing to arm: the robot differs from the configuration")
            && err.contains("translation.stroke_mm: firmware NaN, configuration 17.5"),
        "{err}"
    );
}
