//! Console benchmarks: `cargo bench --bench console`. Figures, not pass/fail.
//!
//! - full-frame render time at 160x48 and 240x70 (TestBackend, charts full);
//! - key event to setpoint latency through the real control thread;
//! - CPU of the running console (release binary in a pseudo-terminal), idle
//!   and while jogging, from /proc, on the simulator and on the serial link;
//! - round trip over the serial link to `roboevi firmware-sim` at the control
//!   rate: setpoint written to the telemetry reporting it applied;
//! - replay of a long recording streamed from its file: play-through rate,
//!   seeking back, memory against reading the recording whole.

use crossterm::event::KeyCode;
use portable_pty::{CommandBuilder, PtySize, native_pty_system};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use roboevi::config::Config;
use roboevi::console::jog::ReleaseMode;
use roboevi::console::theme::Theme;
use roboevi::console::{Harness, Input, Model, Msg, run};
use roboevi::control::{Clock, ControlLoop, ControlThread};
use roboevi::link::{Link, LinkError, SimLink};
use roboevi::robot::{AxisCommand, Setpoint, Telemetry};
use std::io::{Read, Write};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn busy_model(config: &Config) -> Model {
    let control = ControlLoop::new(config, Box::new(SimLink::new(config)));
    let mut model = Model::new(
        config,
        config.keymap().unwrap(),
        ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
        Theme::COLOR,
        "SIM".into(),
    );
    let mut h = Harness::new(control);
    let mut t = 0.1;
    h.input(t, Input::press(KeyCode::Tab));
    while t < 12.0 {
        t += 1.0 / 30.0;
        h.input(t, Input::press(KeyCode::Up));
        h.input(t + 0.001, Input::press(KeyCode::Left));
    }
    h.until(12.0);
    let mut term = Terminal::new(TestBackend::new(80, 24)).unwrap();
    run(&mut term, &mut model, &mut h).unwrap();
    model
}

fn bench_render(config: &Config) {
    let model = busy_model(config);
    for (w, h) in [(80u16, 24u16), (160, 48), (240, 70)] {
        let mut term = Terminal::new(TestBackend::new(w, h)).unwrap();
        let mut times = Vec::new();
        for i in 0..600 {
            // Force a full redraw every frame: the worst case.
            term.clear().unwrap();
            let t0 = Instant::now();
            term.draw(|f| f.render_widget(&model, f.area())).unwrap();
            if i >= 100 {
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        times.sort_by(f64::total_cmp);
        println!(
            "render {w}x{h}: median {:.3} ms, p99 {:.3} ms ({} frames, history {} samples)",
            percentile(&times, 0.5),
            percentile(&times, 0.99),
            times.len(),
            model.chart.samples.len()
        );
    }
}

/// SimLink that notes when the first moving setpoint is written.
struct Recording {
    inner: SimLink,
    first_motion: Arc<Mutex<Option<Instant>>>,
}

impl Link for Recording {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn read(&mut self, now_s: f64) -> Result<Telemetry, LinkError> {
        self.inner.read(now_s)
    }
    fn write(&mut self, setpoint: &Setpoint, now_s: f64) -> Result<(), LinkError> {
        let moving = setpoint
            .carts
            .0
            .iter()
            .any(|c| matches!(c.axes.trans, AxisCommand::Velocity(v) if v > 0.0));
        if moving {
            let mut m = self.first_motion.lock().unwrap();
            if m.is_none() {
                *m = Some(Instant::now());
            }
        }
        self.inner.write(setpoint, now_s)
    }
}

fn bench_latency(config: &Config) {
    let first = Arc::new(Mutex::new(None));
    let link = Recording {
        inner: SimLink::new(config),
        first_motion: first.clone(),
    };
    let clock = Clock::start();
    let control = ControlThread::spawn(
        ControlLoop::new(config, Box::new(link)),
        clock,
        roboevi::control::StopLatch::new(),
        |_| true,
    );
    let mut model = Model::new(
        config,
        config.keymap().unwrap(),
        ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
        Theme::COLOR,
        "SIM".into(),
    );
    let mut lat = Vec::new();
    let mut seed = 12345u64;
    for _ in 0..150 {
        *first.lock().unwrap() = None;
        // A random phase against the control period.
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        std::thread::sleep(Duration::from_micros(100_000 + (seed >> 33) % 10_000));
        let t0 = Instant::now();
        let now = clock.now_s();
        model.update(Msg::Input(Input::press(KeyCode::Up)), now);
        control.send(model.command(now));
        while first.lock().unwrap().is_none() {
            std::thread::sleep(Duration::from_micros(50));
        }
        let at = first.lock().unwrap().unwrap();
        lat.push((at - t0).as_secs_f64() * 1e3);
        // Stop, and let the carts come to rest before the next press.
        let now = clock.now_s();
        model.update(Msg::Input(Input::press(KeyCode::Char(' '))), now);
        control.send(model.command(now));
        std::thread::sleep(Duration::from_millis(150));
    }
    control.shutdown();
    lat.sort_by(f64::total_cmp);
    println!(
        "key to setpoint: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms over {} presses (control period {} ms)",
        percentile(&lat, 0.5),
        percentile(&lat, 0.99),
        lat.last().unwrap(),
        lat.len(),
        config.control_period_ms
    );
}

/// utime + stime of a process in seconds.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = f.get(11).and_then(|s| s.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    // USER_HZ is 100 on Linux.
    ticks / 100.0
}

/// `roboevi firmware-sim` in the background, and its device path.
struct FirmwareSim(std::process::Child, String);

impl FirmwareSim {
    fn start() -> FirmwareSim {
        use std::io::BufRead;
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .args(["firmware-sim", "--referenced"])
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("the firmware simulator starts");
        let mut line = String::new();
        let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
        out.read_line(&mut line).unwrap();
        let path = line.trim().rsplit(' ').next().unwrap().to_string();
        // Keep its output open: it stops when that goes away.
        std::thread::spawn(move || {
            let mut sink = String::new();
            while out.read_line(&mut sink).is_ok_and(|n| n > 0) {}
        });
        FirmwareSim(child, path)
    }
}

impl Drop for FirmwareSim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn bench_link_rtt(config: &Config) {
    use roboevi::link::serial::SerialLink;
    use roboevi::robot::{CartSetpoint, GripCommand, PerCart};
    let fw = FirmwareSim::start();
    let clock = Clock::start();
    let mut link = SerialLink::connect(&fw.1, 115_200, config, clock).expect("connects");
    let hold = Setpoint {
        carts: PerCart([CartSetpoint::rest(GripCommand::Clamp); 2]),
    };
    let period = Duration::from_secs_f64(config.control_period_ms / 1000.0);
    let mut next = Instant::now();
    let mut rtt_ms = Vec::new();
    let mut seen = 0.0;
    let mut errors = 0;
    let end = Instant::now() + Duration::from_secs(10);
    while Instant::now() < end {
        let now = clock.now_s();
        if link.read(now).is_err() {
            errors += 1;
        }
        for (at, rtt) in link.round_trips() {
            if at > seen {
                rtt_ms.push(rtt * 1000.0);
                seen = at;
            }
        }
        let _ = link.write(&hold, now);
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    rtt_ms.sort_by(f64::total_cmp);
    println!(
        "serial round trip over a pseudo-terminal to firmware-sim ({} ms period, 10 s): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms, {} samples, {errors} reads in error",
        config.control_period_ms,
        percentile(&rtt_ms, 0.5),
        percentile(&rtt_ms, 0.99),
        rtt_ms.last().copied().unwrap_or(f64::NAN),
        rtt_ms.len()
    );
}

fn bench_cpu() {
    // Sessions record by default; with and without, to see what it costs.
    let dir = std::env::temp_dir().join(format!("roboevi-bench-{}", std::process::id()));
    let dir_s = dir.to_string_lossy().into_owned();
    bench_cpu_with(&["--no-record"], "simulator, not recording");
    bench_cpu_with(&["--record-dir", &dir_s], "simulator, recording");
    let fw = FirmwareSim::start();
    bench_cpu_with(
        &["--record-dir", &dir_s, "--port", &fw.1],
        "serial link to firmware-sim, recording",
    );
    let bytes: u64 = std::fs::read_dir(&dir)
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0);
    println!(
        "recordings of those two sessions (about 22 s each): {:.2} MB",
        bytes as f64 / 1e6
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The recorder's own cost: control reports of a jog, written (serialised,
/// compressed, to a file) as fast as it takes them.
fn bench_record(config: &Config) {
    use roboevi::control::{AxisJog, OperatorCommand};
    use roboevi::record::{Recorder, SessionInfo};
    let mut control = ControlLoop::new(config, Box::new(SimLink::new(config)));
    let mut reports = Vec::new();
    let mut t = 0.0;
    for i in 0..20_000 {
        t += control.period_s();
        let mut c = OperatorCommand::halt(t);
        c.halt = false;
        // Insert and rotate, reversing every 10 s: handovers throughout.
        let dir = if (i / 2000) % 2 == 0 { 1.0 } else { -1.0 };
        c.jog.trans = AxisJog {
            velocity: 10.0 * dir,
            until_s: t + 1.0,
            since_s: 0.0,
            exact: false,
        };
        c.jog.rot = AxisJog {
            velocity: 30.0 * dir,
            until_s: t + 1.0,
            since_s: 0.0,
            exact: false,
        };
        reports.push(control.tick(t, &c));
    }
    let path = std::env::temp_dir().join(format!("roboevi-bench-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let start = Instant::now();
    let mut r = Recorder::create(&path, &SessionInfo::new("bench", config, "SIM"))
        .unwrap()
        .lossless();
    for rep in &reports {
        r.write_report(rep);
    }
    r.close().unwrap();
    let s = start.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    let json: usize = reports
        .iter()
        .map(|r| serde_json::to_vec(r).unwrap().len())
        .sum();
    let _ = std::fs::remove_file(&path);
    let n = reports.len() as f64;
    println!(
        "recorder: {:.1} us per control report (serialise, compress, write), {:.0} bytes each on disk ({:.0} as JSON, {:.1}x compressed): {:.0} kB/s, {:.0} MB an hour at 200 Hz",
        1e6 * s / n,
        bytes as f64 / n,
        json as f64 / n,
        json as f64 / bytes as f64,
        bytes as f64 / n * 200.0 / 1e3,
        bytes as f64 / n * 200.0 * 3600.0 / 1e6
    );
}

/// This process's resident memory, bytes (Linux; 0 elsewhere).
fn resident_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// A recording of `minutes` of jogging (both axes, reversing every 10 s)
/// as the console writes it, with a key press every second.
fn long_recording(config: &Config, minutes: f64) -> std::path::PathBuf {
    use roboevi::control::{AxisJog, OperatorCommand};
    use roboevi::record::{Recorder, SessionInfo, Topic};
    let path =
        std::env::temp_dir().join(format!("roboevi-bench-replay-{}.mcap", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let mut control = ControlLoop::new(config, Box::new(SimLink::new(config)));
    let mut r = Recorder::create(&path, &SessionInfo::new("console", config, "SIM"))
        .unwrap()
        .lossless();
    let steps = (minutes * 60.0 / control.period_s()) as usize;
    let mut t = 0.0;
    for i in 0..steps {
        t += control.period_s();
        let dir = if (i / 2000) % 2 == 0 { 1.0 } else { -1.0 };
        let jog = |v: f64| AxisJog {
            velocity: v * dir,
            until_s: t + 1.0,
            since_s: 0.0,
            exact: false,
        };
        let mut c = OperatorCommand::halt(t);
        c.halt = false;
        c.jog.trans = jog(10.0);
        c.jog.rot = jog(30.0);
        r.write_report(&control.tick(t, &c));
        if i % 200 == 0 {
            #[derive(serde::Serialize)]
            struct Body {
                input: Input,
            }
            let input = Input::press(KeyCode::Char('w'));
            r.write(Topic::Input, t, &Body { input });
        }
    }
    r.close().unwrap();
    path
}

fn bench_replay(config: &Config) {
    use roboevi::console::replay::Replay;
    let minutes = 30.0;
    let path = long_recording(config, minutes);
    let mb = std::fs::metadata(&path).map_or(0, |m| m.len()) as f64 / 1e6;
    let before = resident_bytes();
    let start = Instant::now();
    let mut replay = Replay::open(&path).unwrap();
    let open_ms = start.elapsed().as_secs_f64() * 1e3;
    let start = Instant::now();
    replay.seek(f64::INFINITY);
    let play_s = start.elapsed().as_secs_f64();
    let played = replay.played;
    let streamed = resident_bytes().saturating_sub(before);
    let mut back_ms: Vec<f64> = [0.9, 0.5, 0.1, 0.75]
        .iter()
        .map(|f| {
            replay.seek(f64::INFINITY);
            let start = Instant::now();
            replay.seek(replay.end_s * f);
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    back_ms.sort_by(f64::total_cmp);
    drop(replay);
    let before = resident_bytes();
    let rec = roboevi::record::Recording::read(&path).unwrap();
    let whole = resident_bytes().saturating_sub(before);
    drop(rec);
    let _ = std::fs::remove_file(&path);
    println!(
        "replay of a {minutes:.0} min recording ({mb:.1} MB, {played} messages): opened in {open_ms:.1} ms; played through in {play_s:.2} s ({:.0} messages/s, {:.0}x real time); seeking back {:.0} to {:.0} ms; memory grew {:.1} MB streamed, against {:.1} MB to read it whole",
        played as f64 / play_s,
        minutes * 60.0 / play_s,
        back_ms[0],
        back_ms[back_ms.len() - 1],
        streamed as f64 / 1e6,
        whole as f64 / 1e6,
    );
}

fn bench_cpu_with(extra: &[&str], label: &str) {
    let pty = native_pty_system()
        .openpty(PtySize {
            rows: 48,
            cols: 160,
            pixel_width: 0,
            pixel_height: 0,
        })
        .unwrap();
    let mut cmd = CommandBuilder::new(env!("CARGO_BIN_EXE_roboevi"));
    cmd.args(["--key-release", "repeat"]);
    cmd.args(extra);
    cmd.env("TERM", "xterm-256color");
    let mut child = pty.slave.spawn_command(cmd).unwrap();
    let pid = child.process_id().unwrap();
    let mut reader = pty.master.try_clone_reader().unwrap();
    let mut writer = pty.master.take_writer().unwrap();
    std::thread::spawn(move || {
        let mut buf = [0u8; 65536];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 {
                break;
            }
        }
    });
    std::thread::sleep(Duration::from_secs(2));
    let window = Duration::from_secs(10);
    let (c0, t0) = (cpu_s(pid), Instant::now());
    std::thread::sleep(window);
    let idle = (cpu_s(pid) - c0) / t0.elapsed().as_secs_f64() * 100.0;
    writer.write_all(b"\t\t").unwrap();
    let (c0, t0) = (cpu_s(pid), Instant::now());
    while t0.elapsed() < window {
        writer.write_all(b"wa").unwrap();
        writer.flush().unwrap();
        std::thread::sleep(Duration::from_millis(30));
    }
    let moving = (cpu_s(pid) - c0) / t0.elapsed().as_secs_f64() * 100.0;
    writer.write_all(b"q").unwrap();
    let _ = child.wait();
    println!(
        "console CPU on the {label} (release, 160x48 pseudo-terminal, {} s each): idle {idle:.1} % of one core, jogging both axes {moving:.1} %",
        window.as_secs()
    );
}

fn main() {
    // `cargo bench` passes --bench; a name filter may follow.
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let want = |name: &str| filter.as_deref().is_none_or(|f| name.contains(f));
    let config = Config::default();
    if want("render") {
        bench_render(&config);
    }
    if want("latency") {
        bench_latency(&config);
    }
    if want("cpu") {
        bench_cpu();
    }
    if want("record") {
        bench_record(&config);
    }
    if want("rtt") {
        bench_link_rtt(&config);
    }
    if want("replay") {
        bench_replay(&config);
    }
}
