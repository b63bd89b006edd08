//! The binary as a user runs it: the paper's protocol through `roboevi sim`,
//! the bounds through `roboevi limits`, and bad input on purpose.

use std::path::PathBuf;
use std::process::{Command, Output};

fn roboevi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "exit {:?}: {}", o.status, stderr(o));
    serde_json::from_slice(&o.stdout).expect("valid JSON")
}

fn temp_file(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("roboevi-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// A failure that is one line on stderr, names `needle` and exits 2.
fn assert_one_line_error(o: &Output, needle: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.lines().count(), 1, "one line expected: {err}");
    assert!(err.starts_with("roboevi: "), "{err}");
    assert!(err.contains(needle), "{needle:?} not in {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn paper_protocol_translation_velocities_track_within_one_percent() {
    for v in ["5", "10", "15", "19", "-5", "-10", "-15", "-19"] {
        let r = json(&roboevi(&[
            "sim",
            "--json",
            "--strategy",
            "paper",
            "--trans-mm-s",
            v,
            "--distance-mm",
            "200",
        ]));
        assert_eq!(r["fault_events"], 0, "{v}: {r}");
        assert!(r["min_clamped_grippers"].as_u64().unwrap() >= 1, "{v}: {r}");
        assert!(r["relative_error_pct"].as_f64().unwrap() < 1.0, "{v}: {r}");
        // Each handover moves the instrument by less than a half stroke
        // (8.75 mm) and, at these speeds, by more than half of it.
        let h = r["handovers"].as_f64().unwrap();
        assert!(
            h > 200.0 / 8.75 - 1.0 && h < 200.0 / 4.375,
            "{v}: {h} handovers"
        );
        let travel = r["travel_mm"].as_f64().unwrap();
        assert!(
            (travel.abs() - 200.0).abs() < 0.1,
            "{v}: travelled {travel}"
        );
        assert_eq!(travel.signum(), v.parse::<f64>().unwrap().signum());
    }
}

#[test]
fn paper_protocol_rotation_velocities_track_within_one_percent() {
    for v in ["5", "20", "35", "52", "-5", "-20", "-35", "-52"] {
        let r = json(&roboevi(&[
            "sim",
            "--json",
            "--strategy",
            "paper",
            "--rot-deg-s",
            v,
            "--angle-deg",
            "360",
        ]));
        assert_eq!(r["fault_events"], 0, "{v}: {r}");
        assert!(r["min_clamped_grippers"].as_u64().unwrap() >= 1, "{v}: {r}");
        assert!(r["relative_error_pct"].as_f64().unwrap() < 1.0, "{v}: {r}");
        let h = r["handovers"].as_f64().unwrap();
        assert!(
            h > 360.0 / 39.2 - 1.0 && h < 360.0 / 19.6,
            "{v}: {h} handovers"
        );
    }
}

#[test]
fn adaptive_tracks_the_protocol_within_half_a_percent_and_never_falls_short() {
    let velocities = ["5", "10", "15", "19", "-5", "-10", "-15", "-19"];
    let angular = ["5", "20", "35", "52", "-5", "-20", "-35", "-52"];
    let runs = [
        ("--trans-mm-s", "--distance-mm", velocities, 200.0, 17.3),
        ("--rot-deg-s", "--angle-deg", angular, 360.0, 77.4),
    ];
    for (flag, dist_flag, vs, distance, usable_stroke) in runs {
        for v in vs {
            let d = distance.to_string();
            let r = json(&roboevi(&[
                "sim",
                "--json",
                "--strategy",
                "adaptive",
                flag,
                v,
                dist_flag,
                &d,
            ]));
            assert_eq!(r["fault_events"], 0, "{v}: {r}");
            assert!(r["min_clamped_grippers"].as_u64().unwrap() >= 1, "{v}: {r}");
            assert!(r["relative_error_pct"].as_f64().unwrap() < 0.5, "{v}: {r}");
            // At rest the follower waits near the centre, ready for a start
            // at the limit either way: no start falls short, in either
            // direction.
            assert_eq!(r["shortfall_steps"], 0, "{v}: {r}");
            // Each handover moves the instrument by at most the whole usable
            // stroke and at least a third of it (the follower homes near the
            // centre and clamps in time for a speed-up to the limit).
            let h = r["handovers"].as_f64().unwrap();
            assert!(
                h >= distance / usable_stroke - 1.0 && h <= 3.0 * distance / usable_stroke,
                "{v}: {h} handovers"
            );
        }
    }
}

#[test]
fn sim_reports_every_required_field_and_a_human_summary() {
    let r = json(&roboevi(&[
        "sim",
        "--json",
        "--trans-mm-s",
        "10",
        "--distance-mm",
        "20",
    ]));
    for key in [
        "mae_mm",
        "mae_deg",
        "relative_error_pct",
        "handovers",
        "fault_events",
        "min_clamped_grippers",
        "duration_s",
    ] {
        assert!(r.get(key).is_some(), "{key} missing: {r}");
    }
    let o = roboevi(&["sim", "--trans-mm-s", "10", "--distance-mm", "20"]);
    assert!(o.status.success());
    let text = stdout(&o);
    assert!(
        text.contains("handovers") && text.contains("relative tracking error"),
        "{text}"
    );
}

#[test]
fn sim_writes_a_csv_time_series_with_handovers() {
    let path = temp_file("run.csv", "");
    let o = roboevi(&[
        "sim",
        "--trans-mm-s",
        "15",
        "--distance-mm",
        "50",
        "--rot-deg-s",
        "10",
        "--angle-deg",
        "40",
        "--csv",
        path.to_str().unwrap(),
        "--json",
    ]);
    let report = json(&o);
    let csv = std::fs::read_to_string(&path).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "time_s");
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == header.len()));
    let handovers = rows
        .iter()
        .filter(|r| r.last() == Some(&"handover"))
        .count();
    assert!(handovers >= 2, "{handovers} handovers in the CSV");
    assert_eq!(handovers as u64, report["handovers"].as_u64().unwrap());
    let last = rows.last().unwrap();
    let actual_mm: f64 = last[4].parse().unwrap();
    assert!((actual_mm - 50.0).abs() < 0.1, "{actual_mm}");
}

#[test]
fn limits_print_the_paper_bounds_and_the_acceleration_aware_ones() {
    let o = roboevi(&["limits"]);
    assert!(o.status.success());
    let text = stdout(&o);
    for figure in [
        "30.4 mm/s",
        "93.8 deg/s",
        "46.7 mm/s",
        "123.4 deg/s",
        "19.9 mm/s",
        "53.1 deg/s",
        "30.8 mm/s",
        "75.3 deg/s",
    ] {
        assert!(text.contains(figure), "{figure} missing:\n{text}");
    }
    let j = json(&roboevi(&["limits", "--json"]));
    assert_eq!(
        j["translation"]["paper_eq5_mm_s"]
            .as_f64()
            .unwrap()
            .to_string(),
        "30.435"
    );
    assert!((j["rotation"]["paper_eq5_deg_s"].as_f64().unwrap() - 93.83).abs() < 0.01);
    assert!((j["rotation"]["whole_stroke_deg_s"].as_f64().unwrap() - 123.36).abs() < 0.01);
    // The combined curve, from translation alone to rotation alone: each
    // point holds less of one axis the more it holds of the other.
    let curve = j["combined"].as_array().unwrap();
    assert_eq!(curve.len(), 9);
    let points: Vec<(f64, f64)> = curve
        .iter()
        .map(|p| {
            (
                p["trans_mm_s"].as_f64().unwrap(),
                p["rot_deg_s"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(points[0].1, 0.0);
    assert_eq!(points[8].0, 0.0);
    assert!(points[0].0 > 29.0 && points[8].1 > 72.0, "{points:?}");
    for w in points.windows(2) {
        assert!(
            w[1].0 <= w[0].0 + 1e-9 && w[1].1 >= w[0].1 - 1e-9,
            "{points:?}"
        );
    }
    assert!(text.contains("Both axes at once share one handover cycle"));
}

#[test]
fn limits_follow_the_configuration() {
    let cfg = temp_file("accel.toml", "[translation]\nacceleration_mm_s2 = 2000.0\n");
    let j = json(&roboevi(&[
        "--config",
        cfg.to_str().unwrap(),
        "limits",
        "--json",
    ]));
    let centre = j["translation"]["centre_accel_mm_s"].as_f64().unwrap();
    assert!(centre > 23.0 && centre < 24.0, "{centre}");
    // Eq. 5 ignores acceleration.
    assert!((j["translation"]["paper_eq5_mm_s"].as_f64().unwrap() - 30.435).abs() < 0.001);
}

#[test]
fn bad_configuration_is_one_line_naming_the_problem() {
    let unknown = temp_file("unknown.toml", "[translation]\nstroke_mn = 17.5\n");
    assert_one_line_error(
        &roboevi(&["--config", unknown.to_str().unwrap(), "limits"]),
        "stroke_mn",
    );

    let range = temp_file("range.toml", "control_period_ms = 0\n");
    let o = roboevi(&["--config", range.to_str().unwrap(), "limits"]);
    assert_one_line_error(&o, "control_period_ms = 0: must be between 0.5 and 20 ms");

    // The bound follows the strategy: 60 deg/s is fine for adaptive (75.3),
    // not for paper (53.1).
    let paper = temp_file(
        "paper60.toml",
        "[drive]\nstrategy = \"paper\"\n[rotation]\nvelocity_limit_deg_s = 60.0\n",
    );
    let o = roboevi(&["--config", paper.to_str().unwrap(), "limits"]);
    assert_one_line_error(
        &o,
        "53.1 deg/s, what this hardware holds with centre homing and its acceleration",
    );
    let fast = temp_file("fast.toml", "[rotation]\nvelocity_limit_deg_s = 80.0\n");
    let o = roboevi(&[
        "--config",
        fast.to_str().unwrap(),
        "sim",
        "--rot-deg-s",
        "5",
        "--angle-deg",
        "10",
    ]);
    assert_one_line_error(&o, "rotation.velocity_limit_deg_s = 80");

    let syntax = temp_file("syntax.toml", "[translation\n");
    assert_one_line_error(
        &roboevi(&["--config", syntax.to_str().unwrap(), "limits"]),
        "line 1",
    );

    let o = roboevi(&["--config", "/nonexistent/roboevi.toml", "limits"]);
    assert_one_line_error(&o, "cannot read the configuration file");
}

#[test]
fn bad_arguments_are_one_line_and_never_run() {
    assert_one_line_error(
        &roboevi(&["sim", "--trans-mm-s", "fast", "--distance-mm", "1"]),
        "'fast' is not a number",
    );
    assert_one_line_error(
        &roboevi(&["sim", "--trans-mm-s", "5", "--distance-mm", "-1"]),
        "must be greater than 0",
    );
    assert_one_line_error(&roboevi(&["sim", "--trans-mm-s", "5"]), "--distance-mm");
    assert_one_line_error(&roboevi(&["sim"]), "required");
    assert_one_line_error(
        &roboevi(&["sim", "--trans-mm-s", "25", "--distance-mm", "1"]),
        "above the velocity limit of 19 mm/s",
    );
    assert_one_line_error(
        &roboevi(&["sim", "--trans-mm-s", "0", "--distance-mm", "1"]),
        "must not be 0",
    );
    assert_one_line_error(
        &roboevi(&["sim", "--trans-mm-s", "inf", "--distance-mm", "1"]),
        "not a finite number",
    );
    assert_one_line_error(
        &roboevi(&[
            "sim",
            "--trans-mm-s",
            "5",
            "--distance-mm",
            "1",
            "--control-period-ms",
            "90",
        ]),
        "control_period_ms = 90",
    );
    assert_one_line_error(&roboevi(&["frobnicate"]), "frobnicate");
    assert_one_line_error(
        &roboevi(&["sim", "--rot-deg-s", "1", "--angle-deg", "1e9"]),
        "at most 3600 s",
    );
    // The axis's limit raised but not the instrument's: the console would
    // cap the command at the instrument's, so the run is refused, not run
    // slower than asked.
    let axis_only = temp_file(
        "axis-only.toml",
        "[translation]\nvelocity_limit_mm_s = 25\n",
    );
    let config = axis_only.to_str().unwrap();
    assert_one_line_error(
        &roboevi(&[
            "--config",
            config,
            "sim",
            "--trans-mm-s",
            "22",
            "--distance-mm",
            "1",
        ]),
        "above the velocity limit of 19 mm/s of the instrument \"Guidewire 0.035 in stiff\"",
    );
    let o = roboevi(&[
        "--config",
        config,
        "experiment",
        "tracking",
        "--trans-mm-s",
        "22",
        "--axes",
        "translation",
    ]);
    assert_one_line_error(
        &o,
        "translation velocity 22 mm/s: above the limit of +-19 mm/s of the instrument",
    );
}

#[test]
fn printed_configuration_is_a_valid_configuration_file() {
    let o = roboevi(&["config"]);
    assert!(o.status.success());
    let path = temp_file("printed.toml", &stdout(&o));
    let again = roboevi(&["--config", path.to_str().unwrap(), "config"]);
    assert_eq!(stdout(&o), stdout(&again));
}

/// Recording options: contradictory flags, a file that is not there, a
/// folder that cannot be made; each refused before anything moves, naming
/// the problem. (Without HOME the data directory comes from the user
/// database, as `directories` finds it.)
#[test]
fn a_console_that_cannot_record_where_asked_does_not_start() {
    let o = roboevi(&["--no-record", "--record-dir", "/tmp/x"]);
    assert_one_line_error(&o, "'--no-record' cannot be used with '--record-dir <DIR>'");
    // Replay and export of a file that is not there.
    let o = roboevi(&["export", "/nonexistent/s.mcap", "--csv", "-"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("cannot read the recording /nonexistent/s.mcap"),
        "{}",
        stderr(&o)
    );
    let o = roboevi(&["replay", "/nonexistent/s.mcap"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("cannot read the recording /nonexistent/s.mcap"),
        "{}",
        stderr(&o)
    );
    // A real recording, but no terminal to play it on.
    let dir = std::env::temp_dir().join(format!("roboevi-cli-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_string_lossy().into_owned();
    let o = roboevi(&[
        "experiment",
        "tracking",
        "--axes",
        "rotation",
        "--rot-deg-s",
        "30",
        "--angle-deg",
        "30",
        "--instrument",
        "guidewire",
        "--out",
        &out,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = roboevi(&["replay", &format!("{out}/recording.mcap")]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("replay needs a terminal"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bench transients`: per strategy a summary of the worst case, and every
/// case; each change swept at the phases asked for.
#[test]
fn bench_transients_sums_up_each_strategy_and_lists_every_case() {
    let o = roboevi(&["bench", "transients", "--phases", "2", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = json(&o);
    let summary = j["summary"].as_array().unwrap();
    let names: Vec<&str> = summary
        .iter()
        .map(|s| s["strategy"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["paper", "adaptive"]);
    let cases = j["cases"].as_array().unwrap();
    for s in summary {
        let mine: Vec<_> = cases
            .iter()
            .filter(|c| c["strategy"] == s["strategy"])
            .collect();
        assert_eq!(s["cases"].as_u64(), Some(mine.len() as u64), "{s}");
        // 40 changes, 2 phases each.
        assert_eq!(mine.len(), 80);
        let worst = |key: &str| {
            mine.iter()
                .map(|c| c[key].as_f64().unwrap())
                .fold(0.0, f64::max)
        };
        for (key, max) in [
            ("stall_ms", "max_stall_ms"),
            ("shortfall_mm", "max_shortfall_mm"),
            ("shortfall_deg", "max_shortfall_deg"),
        ] {
            assert_eq!(s[max].as_f64(), Some(worst(key)), "{max}: {s}");
        }
        assert_eq!(s["faults"], 0, "{s}");
    }
    assert_one_line_error(
        &roboevi(&["bench", "transients", "--phases", "0"]),
        "0 is not in 1..=10000",
    );
}

/// `bench loop` measures the real control thread, loaded if asked, and
/// says whether it ran real-time; its busy processes end with it.
#[test]
fn bench_loop_reports_the_period_error_under_load() {
    let o = roboevi(&["bench", "loop", "--seconds", "1", "--load", "1", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j = json(&o);
    for key in ["p50_ms", "p99_ms", "max_ms"] {
        let v = j[key].as_f64().unwrap_or(-1.0);
        assert!((0.0..1000.0).contains(&v), "{key}: {j}");
    }
    assert!(j["p50_ms"].as_f64() <= j["p99_ms"].as_f64(), "{j}");
    assert!(j["p99_ms"].as_f64() <= j["max_ms"].as_f64(), "{j}");
    assert_eq!(j["load"], 1);
    assert!(
        j["realtime"].is_boolean() && j["memory_locked"].is_boolean(),
        "{j}"
    );
    // About 200 periods in a second at 5 ms.
    let n = j["periods"].as_u64().unwrap();
    assert!((150..=210).contains(&n), "{n} periods");
    let o = roboevi(&[
        "bench",
        "loop",
        "--seconds",
        "1",
        "--normal-priority",
        "--json",
    ]);
    assert_eq!(json(&o)["realtime"], false);
    assert_one_line_error(
        &roboevi(&["bench", "loop", "--load", "500"]),
        "500 is not in 0..=64",
    );
    assert_one_line_error(&roboevi(&["bench", "loop", "--seconds=0"]), "--seconds");
}

/// One row over the serial link to the firmware simulator, in real time:
/// handovers, nothing slowed, no fault, the distance covered, and a
/// reversal's cost reported; a velocity beyond the limit is refused with
/// the reason.
#[cfg(unix)]
#[test]
fn bench_serial_runs_the_protocol_over_the_firmware_simulator() {
    let j = json(&roboevi(&[
        "bench",
        "serial",
        "--cycles-ms",
        "2",
        "--distance-mm",
        "30",
        "--json",
    ]));
    let rows = j["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    let r = &rows[0];
    assert_eq!(r["firmware_cycle_ms"], 2);
    assert_eq!(r["fault_events"], 0, "{r}");
    assert_eq!(r["shortfall_steps"], 0, "{r}");
    assert_eq!(r["min_clamped_grippers"], 1, "{r}");
    assert!(r["handovers"].as_u64().unwrap() >= 2, "{r}");
    let travelled = r["travelled_mm"].as_f64().unwrap();
    assert!((travelled - 30.0).abs() < 0.3, "{r}");
    // And a reversal of translation at the same speed, in real time: no
    // fault, and its cost reported. What it costs in time depends on the
    // machine's load: a benchmark's figure, reported, not asserted here
    // (`transients` asserts the cost in simulated time).
    let c = &j["changes"][0];
    assert_eq!(c["faults"], 0, "{c}");
    let stall_ms = c["stall_ms"].as_f64().unwrap();
    let shortfall_mm = c["shortfall_mm"].as_f64().unwrap();
    assert!(stall_ms.is_finite() && stall_ms >= 0.0, "{c}");
    assert!(shortfall_mm.is_finite() && shortfall_mm >= 0.0, "{c}");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["bench", "serial", "--trans-mm-s", "25"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("beyond the velocity limit of 19 mm/s"),
        "{err}"
    );
}

/// `roboevi firmware-sim` in the background, killed when dropped.
#[cfg(unix)]
struct FirmwareSim {
    child: std::process::Child,
    port: String,
    _stdout: std::io::BufReader<std::process::ChildStdout>,
}

#[cfg(unix)]
impl FirmwareSim {
    fn start(args: &[&str]) -> FirmwareSim {
        use std::io::BufRead;
        let mut child = Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .arg("firmware-sim")
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("the firmware simulator starts");
        let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        let port = line.trim().rsplit(' ').next().unwrap().to_string();
        assert!(port.starts_with("/dev/"), "{line}");
        FirmwareSim {
            child,
            port,
            _stdout: stdout,
        }
    }
}

#[cfg(unix)]
impl Drop for FirmwareSim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `roboevi firmware-check --yes --json` on the simulator's port: its exit
/// code and report.
#[cfg(unix)]
fn firmware_check(sim: &FirmwareSim, extra: &[&str]) -> (Option<i32>, serde_json::Value) {
    let o = Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["firmware-check", "--port", &sim.port, "--yes", "--json"])
        .args(extra)
        .stdin(std::process::Stdio::null())
        .output()
        .expect("the binary runs");
    let report = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{e}: {} / {}", stdout(&o), stderr(&o)));
    (o.status.code(), report)
}

/// Each clause's status in a report: (clause, status).
fn statuses(report: &serde_json::Value) -> Vec<(String, String)> {
    report["clauses"]
        .as_array()
        .expect("clauses")
        .iter()
        .map(|c| {
            (
                c["clause"].as_str().unwrap().to_string(),
                c["status"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

/// Against the firmware simulator as a robot powers up (carts not
/// referenced), every clause a host can check passes, the carts are
/// referenced on the way, and it exits 0.
#[cfg(unix)]
#[test]
fn firmware_check_passes_every_clause_on_the_firmware_simulator() {
    let sim = FirmwareSim::start(&[]);
    let (code, report) = firmware_check(&sim, &[]);
    let all = statuses(&report);
    let not_passed: Vec<_> = all.iter().filter(|(_, s)| s != "PASS").collect();
    assert_eq!(
        not_passed,
        [&("refusal.7-driver-unknown".to_string(), "SKIP".to_string())],
        "{report:#}"
    );
    assert_eq!(code, Some(0), "{report:#}");
    assert!(report["stopped"].is_null(), "{report:#}");
    // Every part of the protocol a host can see, referencing included.
    for clause in [
        "handshake.parameters",
        "frames.bad",
        "setpoint.each",
        "watchdog.trip",
        "enable.zero",
        "reference.cart-a",
        "reference.cart-b",
        "setpoint.lifetime",
        "refusal.1-last-gripper",
        "refusal.5-exchange-at-speed",
        "telemetry.order",
    ] {
        assert!(all.iter().any(|(c, _)| c == clause), "{clause}: {report:#}");
    }
}

/// Each fault the firmware simulator can inject fails the clause that
/// checks what it breaks, by name, and the check exits 1.
#[cfg(unix)]
#[test]
fn firmware_check_fails_the_clause_each_fault_breaks() {
    // (simulator flags, check flags, the clause that must fail). The timed
    // faults come 4 s after the hello, while the carts are referenced
    // (the check feeds setpoints all through); the others on carts that
    // boot referenced, kept, for speed.
    let keep = &["--keep-reference"][..];
    let cases: &[(&[&str], &[&str], &str)] = &[
        (
            &["--referenced", "--fingerprint", "1234"],
            keep,
            "handshake.fingerprint",
        ),
        (
            &["--referenced", "--protocol-version", "3"],
            keep,
            "handshake.version",
        ),
        (
            &["--referenced", "--cycle-ms", "20"],
            keep,
            "handshake.cycle",
        ),
        (
            &["--referenced", "--lie", "parameters"],
            keep,
            "handshake.parameters",
        ),
        (
            &["--referenced", "--drop-every", "10"],
            keep,
            "setpoint.each",
        ),
        (&["--referenced", "--delay-ms", "30"], keep, "link.delay"),
        (
            &["--referenced", "--corrupt-every", "50"],
            keep,
            "telemetry.frames",
        ),
        (
            &["--referenced", "--reorder-every", "50"],
            keep,
            "telemetry.order",
        ),
        (
            &["--referenced", "--lie", "nan", "--lie-after-s", "1"],
            keep,
            "telemetry.sound",
        ),
        (
            &["--referenced", "--lie", "state", "--lie-after-s", "1"],
            keep,
            "telemetry.sound",
        ),
        (
            &["--referenced", "--lie", "grip", "--lie-after-s", "1"],
            keep,
            "telemetry.sound",
        ),
        (
            &[
                "--referenced",
                "--lie",
                "driver-error",
                "--lie-after-s",
                "1",
            ],
            keep,
            "drivers.quiet",
        ),
        (
            &["--referenced", "--weak-acceleration", "0.1"],
            keep,
            "motion.velocity",
        ),
        (&["--vanish-after-s", "4"], &[], "telemetry.flow"),
        (&["--stall-after-s", "4"], &[], "watchdog.fed"),
        (&["--reboot-after-s", "4"], &[], "boot.same"),
        (&["--air-loss-after-s", "4"], &[], "air.supply"),
    ];
    let mut wrong = Vec::new();
    // A few at a time: the check's own timing clauses want a machine that
    // is not flooded by the test itself.
    for batch in cases.chunks(5) {
        let results: Vec<_> = std::thread::scope(|s| {
            let handles: Vec<_> = batch
                .iter()
                .map(|(sim_args, check_args, clause)| {
                    s.spawn(move || {
                        let sim = FirmwareSim::start(sim_args);
                        let (code, report) = firmware_check(&sim, check_args);
                        (sim_args, clause, code, report)
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (sim_args, clause, code, report) in results {
            let failed = statuses(&report)
                .iter()
                .any(|(c, s)| c == clause && s == "FAIL");
            if !failed || code != Some(1) {
                wrong.push(format!(
                    "{sim_args:?}: {clause} not FAIL (exit {code:?}): {report:#}"
                ));
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n\n"));
}

/// Without --yes and without a terminal to confirm at, nothing is sent.
#[cfg(unix)]
#[test]
fn firmware_check_moves_nothing_unconfirmed() {
    let o = Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["firmware-check", "--port", "/dev/null"])
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    assert_one_line_error(&o, "pass --yes");
    assert!(
        stderr(&o).contains("no instrument is loaded"),
        "{}",
        stderr(&o)
    );
    assert!(stdout(&o).is_empty());
}
