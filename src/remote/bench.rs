//! `roboevi bench remote`: a robot node in its own process (on the
//! simulator) and a console's network side here, over loopback TCP. For
//! each command frame: when the node's control step took it in (the first
//! state echoing it; that step's setpoint carries it), and when that state
//! was back here. Both processes read one host's clock. CPU from
//! /proc (Linux).

use super::wire::{self, CommandFrame, Role, StateFrame, WIRE_VERSION};
use crate::control::OperatorCommand;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Percentiles {
    pub p50_ms: f64,
    pub p90_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

impl Percentiles {
    fn of(mut v: Vec<f64>) -> Percentiles {
        if v.is_empty() {
            return Percentiles::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] * 1e3;
        Percentiles {
            p50_ms: at(0.5),
            p90_ms: at(0.9),
            p99_ms: at(0.99),
            max_ms: at(1.0),
        }
    }
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct RemoteBench {
    pub seconds: f64,
    pub rate_hz: f64,
    pub frames: usize,
    /// Frames no state ever echoed (lost, or still in flight at the end).
    pub not_taken_in: usize,
    /// Command frame sent -> the node's control step that applied it.
    pub setpoint: Percentiles,
    /// Command frame sent -> the state of that step back here.
    pub round_trip: Percentiles,
    /// Share of one core over the run.
    pub node_cpu_pct: f64,
    pub console_cpu_pct: f64,
}

/// utime + stime of a process, s (USER_HZ is 100 on Linux).
fn cpu_s(pid: &str) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name may hold spaces: fields count from after its ')'.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub fn run(exe: &Path, seconds: f64, rate_hz: f64) -> Result<RemoteBench, String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| format!("no free port on loopback: {e}"))?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let child = Child(
        std::process::Command::new(exe)
            .args(["serve", "--listen", &endpoint])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .map_err(|e| format!("cannot start the node ({}): {e}", exe.display()))?,
    );
    let node_pid = child.0.id().to_string();
    let session = super::session(&[], std::slice::from_ref(&endpoint))?;
    let robot = super::DEFAULT_ROBOT;
    let console = format!("bench-{}", std::process::id());
    // (arrival here, the state's wall time, the echoed seq of our frames).
    let states: Arc<Mutex<Vec<(f64, f64, u64)>>> =
        Arc::new(Mutex::new(Vec::with_capacity((seconds * 1000.0) as usize)));
    let epoch = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let (into, me, ep) = (states.clone(), console.clone(), epoch.clone());
    let _sub = session
        .declare_subscriber(wire::key(robot, "state"))
        .callback(move |sample| {
            let arrival = super::wall_s();
            let Ok(f) = serde_json::from_slice::<StateFrame>(&sample.payload().to_bytes()) else {
                return;
            };
            if f.gate.holder.as_ref().is_some_and(|h| h.console == me) {
                ep.store(f.gate.epoch, std::sync::atomic::Ordering::SeqCst);
            }
            let seq = f
                .gate
                .echoes
                .iter()
                .find(|e| e.console == me)
                .map_or(0, |e| e.seq);
            if let Ok(mut s) = into.lock() {
                s.push((arrival, f.wall_s, seq));
            }
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let publisher = super::control_publisher(&session, wire::key(robot, "ctl/command"))?;
    // The node answers first.
    let ready = Instant::now() + Duration::from_secs(20);
    while states.lock().map_or(0, |s| s.len()) == 0 {
        if Instant::now() > ready {
            return Err("the node did not answer within 20 s".into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let clock = crate::control::Clock::start();
    let mut sent = Vec::with_capacity((seconds * rate_hz) as usize + 1);
    let (cpu_node0, cpu_self0) = (cpu_s(&node_pid), cpu_s("self"));
    let start = Instant::now();
    // Frames at random phases of the node's control period (a fixed period
    // here would lock onto it and measure one phase only): gaps uniform in
    // 0.5 to 1.5 periods, the given rate on average.
    let mut rng = StdRng::seed_from_u64(1);
    let mut seq = 0;
    while start.elapsed().as_secs_f64() < seconds {
        seq += 1;
        let now = clock.now_s();
        let frame = CommandFrame {
            version: WIRE_VERSION,
            console: console.clone(),
            role: Role::Remote,
            epoch: epoch.load(std::sync::atomic::Ordering::SeqCst),
            seq,
            sent_s: now,
            seen_state_seq: 0,
            release: false,
            command: OperatorCommand::halt(now),
        };
        let bytes = serde_json::to_vec(&frame).map_err(|e| e.to_string())?;
        sent.push((seq, super::wall_s()));
        let _ = publisher.put(bytes).wait();
        std::thread::sleep(period.mul_f64(rng.random_range(0.5..1.5)));
    }
    std::thread::sleep(Duration::from_millis(200));
    let elapsed = start.elapsed().as_secs_f64();
    let cpu = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => 100.0 * (b - a) / elapsed,
        _ => f64::NAN,
    };
    let node_cpu_pct = cpu(cpu_node0, cpu_s(&node_pid));
    let console_cpu_pct = cpu(cpu_self0, cpu_s("self"));
    let _ = session.close().wait();
    drop(child);
    let states = states.lock().map_err(|_| "poisoned")?.clone();
    let (mut setpoint, mut round_trip) = (Vec::new(), Vec::new());
    let mut not_taken_in = 0;
    let mut i = 0;
    for (seq, wall) in &sent {
        // States arrive in order; the first echoing this frame or a later one.
        while i < states.len() && states[i].2 < *seq {
            i += 1;
        }
        match states.get(i) {
            Some(&(arrival, state_wall, _)) => {
                setpoint.push(state_wall - wall);
                round_trip.push(arrival - wall);
            }
            None => not_taken_in += 1,
        }
    }
    Ok(RemoteBench {
        seconds,
        rate_hz,
        frames: sent.len(),
        not_taken_in,
        setpoint: Percentiles::of(setpoint),
        round_trip: Percentiles::of(round_trip),
        node_cpu_pct,
        console_cpu_pct,
    })
}

pub fn text(b: &RemoteBench) -> String {
    let p = |p: &Percentiles| {
        format!(
            "p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            p.p50_ms, p.p90_ms, p.p99_ms, p.max_ms
        )
    };
    format!(
        "remote: {} command frames at {:.0} Hz for {:.0} s over loopback TCP, node on the simulator\n\
         command -> node setpoint: {} ({} not taken in)\n\
         round trip (command -> setpoint -> state here): {}\n\
         CPU (share of one core): node {:.1} %, console side {:.1} %",
        b.frames,
        b.rate_hz,
        b.seconds,
        p(&b.setpoint),
        b.not_taken_in,
        p(&b.round_trip),
        b.node_cpu_pct,
        b.console_cpu_pct
    )
}
