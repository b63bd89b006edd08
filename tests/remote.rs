//! Remote operation, in separate processes over loopback: a robot node
//! (`roboevi serve --json`) and consoles (`roboevi --connect`) in
//! pseudo-terminals. The node's own event lines say when it decided what.

mod common;

use common::terminal::Console;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// One node at a time on this machine: the tests measure timing.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn wall_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// A port nobody listens on now.
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Node {
    child: Child,
    endpoint: String,
    events: Arc<Mutex<Vec<Value>>>,
}

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Node {
    fn start(extra: &[&str]) -> Node {
        let port = free_port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut child = Command::new(env!("CARGO_BIN_EXE_roboevi"))
            .args(["serve", "--json", "--listen", &endpoint])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the node starts");
        let out = child.stdout.take().unwrap();
        let events = Arc::new(Mutex::new(Vec::new()));
        let sink = events.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let v: Value = serde_json::from_str(&line)
                    .unwrap_or_else(|e| panic!("not one JSON object per line: {line:?}: {e}"));
                sink.lock().unwrap().push(v);
            }
        });
        let node = Node {
            child,
            endpoint,
            events,
        };
        let first = node.wait_event("listening", |_| true, Duration::from_secs(20));
        assert_eq!(first["endpoint"], node.endpoint.as_str());
        node
    }

    fn events(&self) -> Vec<Value> {
        self.events.lock().unwrap().clone()
    }

    /// The first event `kind` for which `pred` holds, waiting for it.
    fn wait_event(&self, kind: &str, pred: impl Fn(&Value) -> bool, timeout: Duration) -> Value {
        let end = Instant::now() + timeout;
        loop {
            if let Some(e) = self
                .events()
                .into_iter()
                .find(|e| e["event"] == kind && pred(e))
            {
                return e;
            }
            assert!(
                Instant::now() < end,
                "no {kind} event within {timeout:?}: {:#?}",
                self.events()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn count(&self, kind: &str) -> usize {
        self.events().iter().filter(|e| e["event"] == kind).count()
    }
}

fn connect(endpoint: &str, extra: &[&str]) -> Console {
    let mut args = vec![
        "--connect",
        endpoint,
        "--no-record",
        "--key-release",
        "repeat",
    ];
    args.extend_from_slice(extra);
    Console::start_direct(&args)
}

/// A console that took control and resumed: ready to jog at full speed.
fn controlling(node: &Node, extra: &[&str]) -> Console {
    let mut c = connect(&node.endpoint, extra);
    c.wait_for("control: this console", Duration::from_secs(20));
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    c.send(b"h");
    c.wait_for_mode("READY", Duration::from_secs(5));
    node.wait_event("resume", |_| true, Duration::from_secs(5));
    c.send(b"\t\t");
    c.wait_for("P3 100%", Duration::from_secs(5));
    c
}

/// Jogs with `w` as auto-repeat does until the depth passes `mm`.
fn jog_past(c: &mut Console, mm: f64, timeout: Duration) -> f64 {
    let end = Instant::now() + timeout;
    loop {
        c.hold_key(b"w", Duration::from_millis(300));
        let d = c.number_after("depth");
        if d > mm {
            return d;
        }
        assert!(
            Instant::now() < end,
            "depth {d} not past {mm}:\n{}",
            c.screen()
        );
    }
}

#[test]
fn a_remote_console_jogs_the_robot_and_an_observer_sees_it() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let node = Node::start(&[]);
    let mut c = controlling(&node, &[]);
    assert!(c.screen().contains("NODE"), "{}", c.screen());
    let depth = jog_past(&mut c, 5.0, Duration::from_secs(20));
    let mut obs = connect(&node.endpoint, &["--observe"]);
    obs.wait_for("observing", Duration::from_secs(20));
    // The observer sees the robot where the controller left it.
    obs.pump(Duration::from_millis(500));
    c.pump(Duration::from_millis(200));
    let seen = obs.number_after("depth");
    let here = c.number_after("depth");
    assert!(
        here >= depth && (seen - here).abs() < 0.05,
        "observer {seen}, console {here}"
    );
    // Its motion keys move nothing.
    obs.hold_key(b"w", Duration::from_millis(500));
    obs.wait_for("read-only", Duration::from_secs(5));
    obs.pump(Duration::from_millis(300));
    assert!((obs.number_after("depth") - seen).abs() < 0.05);
    // The round trip is shown, and measured.
    let rtt = c.number_after("round trip");
    assert!(rtt > 0.0 && rtt < 50.0, "round trip {rtt} ms");
    for kind in ["connect", "lease", "hold", "resume"] {
        assert!(
            node.count(kind) >= 1,
            "no {kind} event: {:#?}",
            node.events()
        );
    }
    for e in node.events() {
        assert!(
            e["wall_s"].as_f64().is_some() && e["t_s"].as_f64().is_some(),
            "{e}"
        );
    }
    c.send(b"q");
    c.wait_for("session ended", Duration::from_secs(10));
    node.wait_event(
        "lease",
        |e| e["detail"] == "released",
        Duration::from_secs(5),
    );
}

/// The HOLD decided after `before_s` (Unix time), with its delay.
fn hold_after(node: &Node, before_s: f64, why: &str) -> f64 {
    let e = node.wait_event(
        "hold",
        |e| {
            e["wall_s"].as_f64().unwrap() >= before_s && e["detail"].as_str().unwrap().contains(why)
        },
        Duration::from_secs(5),
    );
    e["wall_s"].as_f64().unwrap() - before_s
}

#[test]
fn killing_the_controlling_console_holds_the_robot_within_100_ms() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let node = Node::start(&[]);
    let mut c = controlling(&node, &[]);
    jog_past(&mut c, 2.0, Duration::from_secs(20));
    c.send(b"w");
    let before = wall_s();
    c.signal("KILL");
    let delay = hold_after(&node, before, "stream lost");
    eprintln!("kill -9: HOLD after {:.1} ms", delay * 1e3);
    assert!(delay <= 0.100, "held {:.1} ms after kill -9", delay * 1e3);
    // Nothing moves it again: another console finds it held, and held by
    // nobody once the lease has run out is not needed to see that.
    let mut obs = connect(&node.endpoint, &["--observe"]);
    obs.wait_for("PAUSED", Duration::from_secs(20));
}

#[test]
fn a_stopped_console_holds_and_stays_held_after_it_continues() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let node = Node::start(&[]);
    let mut c = controlling(&node, &[]);
    jog_past(&mut c, 2.0, Duration::from_secs(20));
    let before = wall_s();
    c.signal("STOP");
    let delay = hold_after(&node, before, "stream lost");
    eprintln!("SIGSTOP: HOLD after {:.1} ms", delay * 1e3);
    assert!(delay <= 0.100, "held {:.1} ms after SIGSTOP", delay * 1e3);
    std::thread::sleep(Duration::from_secs(2));
    let resumes = node.count("resume");
    c.signal("CONT");
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    // The screen drawn afresh after the continue.
    c.pump(Duration::from_millis(500));
    let depth = c.number_after("depth");
    // Jogging without a resume moves nothing.
    c.hold_key(b"w", Duration::from_millis(800));
    assert!(
        (c.number_after("depth") - depth).abs() < 0.05,
        "{}",
        c.screen()
    );
    assert_eq!(node.count("resume"), resumes, "no resume by itself");
    // The operator resumes: it moves again.
    c.send(b"h");
    c.wait_for_mode("READY", Duration::from_secs(5));
    node.wait_event("resume", |_| true, Duration::from_secs(5));
    jog_past(&mut c, depth + 1.0, Duration::from_secs(20));
}

#[test]
fn consoles_contend_for_control_and_the_bedside_pre_empts() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let node = Node::start(&[]);
    let mut a = controlling(&node, &[]);
    let mut b = connect(&node.endpoint, &[]);
    b.wait_for("(read-only here)", Duration::from_secs(20));
    b.hold_key(b"w", Duration::from_millis(300));
    b.wait_for("motion refused: control is held by", Duration::from_secs(5));
    assert_eq!(node.count("lease"), 1, "{:#?}", node.events());
    // The bedside console takes control: the robot holds, A is read-only.
    let mut bed = connect(&node.endpoint, &["--bedside"]);
    bed.wait_for("control: this console", Duration::from_secs(20));
    node.wait_event(
        "lease",
        |e| e["detail"].as_str().unwrap().starts_with("pre-empted"),
        Duration::from_secs(5),
    );
    a.wait_for("control: bedside-", Duration::from_secs(5));
    let depth = a.number_after("depth");
    a.hold_key(b"w", Duration::from_millis(300));
    a.pump(Duration::from_millis(200));
    assert!((a.number_after("depth") - depth).abs() < 0.05);
    // The bedside moves it after its own resume.
    bed.wait_for_mode("HOLD", Duration::from_secs(5));
    bed.send(b"h");
    bed.wait_for_mode("READY", Duration::from_secs(5));
    bed.send(b"\t\t");
    bed.wait_for("P3 100%", Duration::from_secs(5));
    jog_past(&mut bed, depth + 1.0, Duration::from_secs(20));
}

#[test]
fn an_observers_estop_stops_the_robot() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let node = Node::start(&[]);
    let mut c = controlling(&node, &[]);
    let mut obs = connect(&node.endpoint, &["--observe"]);
    obs.wait_for("observing", Duration::from_secs(20));
    jog_past(&mut c, 2.0, Duration::from_secs(20));
    obs.send(b"\x1b");
    node.wait_event("estop", |_| true, Duration::from_secs(5));
    c.wait_for("FAULT", Duration::from_secs(5));
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    let depth = c.number_after("depth");
    c.hold_key(b"w", Duration::from_millis(500));
    assert!((c.number_after("depth") - depth).abs() < 0.05);
    // While the observer's E-STOP stands, a resume is refused.
    c.send(b"h");
    node.wait_event(
        "refused",
        |e| e["detail"].as_str().unwrap().contains("E-STOP still set"),
        Duration::from_secs(5),
    );
    // The console is held again (it left its own HOLD on the resume).
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    obs.send(b"r");
    obs.wait_for("E-STOP reset", Duration::from_secs(5));
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    c.send(b"h");
    node.wait_event(
        "resume",
        |e| e["detail"].as_str().unwrap().contains("E-STOP"),
        Duration::from_secs(5),
    );
    jog_past(&mut c, depth + 1.0, Duration::from_secs(20));
}

/// A TCP forwarder between a console and the node that delays every byte
/// by `delay_ms` each way, or holds them all while `stalled`.
struct Proxy {
    endpoint: String,
    delay_ms: Arc<AtomicU64>,
    stalled: Arc<AtomicBool>,
}

impl Proxy {
    fn start(to: &str) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let endpoint = format!("tcp/{}", listener.local_addr().unwrap());
        let target = to.trim_start_matches("tcp/").to_string();
        let delay_ms = Arc::new(AtomicU64::new(0));
        let stalled = Arc::new(AtomicBool::new(false));
        let (d, s) = (delay_ms.clone(), stalled.clone());
        std::thread::spawn(move || {
            for inbound in listener.incoming().map_while(Result::ok) {
                let Ok(outbound) = TcpStream::connect(&target) else {
                    continue;
                };
                let _ = inbound.set_nodelay(true);
                let _ = outbound.set_nodelay(true);
                for (from, to) in [
                    (inbound.try_clone().unwrap(), outbound.try_clone().unwrap()),
                    (outbound, inbound),
                ] {
                    forward(from, to, d.clone(), s.clone());
                }
            }
        });
        Proxy {
            endpoint,
            delay_ms,
            stalled,
        }
    }
}

impl Proxy {
    /// Moves the delay to `ms` a millisecond per 10 ms.
    fn ramp_to(&self, ms: u64) {
        loop {
            let now = self.delay_ms.load(Ordering::SeqCst);
            if now == ms {
                return;
            }
            let next = if now < ms { now + 1 } else { now - 1 };
            self.delay_ms.store(next, Ordering::SeqCst);
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

fn forward(
    mut from: TcpStream,
    mut to: TcpStream,
    delay_ms: Arc<AtomicU64>,
    stalled: Arc<AtomicBool>,
) {
    let (tx, rx) = std::sync::mpsc::channel::<(Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        let mut buf = [0u8; 65536];
        while let Ok(n) = from.read(&mut buf) {
            if n == 0 {
                break;
            }
            let due = Instant::now() + Duration::from_millis(delay_ms.load(Ordering::SeqCst));
            if tx.send((due, buf[..n].to_vec())).is_err() {
                break;
            }
        }
    });
    std::thread::spawn(move || {
        for (due, bytes) in rx {
            while stalled.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(1));
            }
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
            if to.write_all(&bytes).is_err() {
                break;
            }
        }
    });
}

#[test]
fn a_slow_link_halves_the_speed_a_slower_one_and_a_stall_hold() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let node = Node::start(&[]);
    let proxy = Proxy::start(&node.endpoint);
    // Through the proxy, with no delay: full speed.
    let mut c = Console::start_direct(&[
        "--connect",
        &proxy.endpoint,
        "--no-record",
        "--key-release",
        "repeat",
    ]);
    c.wait_for("control: this console", Duration::from_secs(20));
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    c.send(b"h");
    node.wait_event("resume", |_| true, Duration::from_secs(5));
    c.send(b"\t\t");
    c.wait_for("P3 100%", Duration::from_secs(5));
    jog_past(&mut c, 1.0, Duration::from_secs(20));
    assert!(!c.screen().contains("SPEED x0.5"));
    // 150 ms each way: the operator loop is over 250 ms, the speed halved.
    // (Raised a millisecond per 10 ms: a sudden step would also be a gap in
    // the stream, which holds by itself.)
    proxy.ramp_to(150);
    let holds = node.count("hold");
    c.wait_for("SPEED x0.5", Duration::from_secs(5));
    c.pump(Duration::from_secs(1));
    assert_eq!(
        node.count("hold"),
        holds,
        "no HOLD at 300 ms: {:#?}",
        node.events()
    );
    let loop_ms = c.number_after("loop");
    assert!((250.0..400.0).contains(&loop_ms), "loop {loop_ms} ms");
    // 250 ms each way: over 400 ms, HOLD.
    let before = wall_s();
    proxy.ramp_to(250);
    hold_after(&node, before, "operator loop too slow");
    // A stall of the link for 150 ms: the stream is lost, HOLD.
    proxy.ramp_to(0);
    c.wait_for_mode("HOLD", Duration::from_secs(5));
    c.send(b"h");
    node.wait_event(
        "resume",
        |e| e["wall_s"].as_f64().unwrap() > before,
        Duration::from_secs(5),
    );
    let before = wall_s();
    proxy.stalled.store(true, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(150));
    proxy.stalled.store(false, Ordering::SeqCst);
    let delay = hold_after(&node, before, "stream lost");
    assert!(delay < 0.1, "{delay}");
}

#[test]
fn the_node_records_its_session_and_ends_at_rest_on_sigterm() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = common::scratch("node-record");
    let node = Node::start(&["--record-dir", dir.to_str().unwrap()]);
    let mut c = controlling(&node, &[]);
    jog_past(&mut c, 1.0, Duration::from_secs(20));
    let pid = node.child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    node.wait_event("stopped", |_| true, Duration::from_secs(10));
    // The recording is closed last, before the node exits.
    let mut node = node;
    let end = Instant::now() + Duration::from_secs(20);
    while node.child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < end, "the node did not exit");
        std::thread::sleep(Duration::from_millis(20));
    }
    let files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let rec = roboevi::record::Recording::read(&files[0]).unwrap();
    assert_eq!(rec.damage, None, "closed whole");
    let controls: Vec<_> = rec.controls().collect();
    let last = controls.last().unwrap();
    // Every control period's report, none dropped (5 ms periods).
    let span_s = last.time_s - controls[0].time_s;
    let expected = span_s / 0.005;
    assert!(
        controls.len() > 50 && controls.len() as f64 >= 0.95 * expected,
        "{} control reports over {span_s:.2} s",
        controls.len()
    );
    assert!(last.at_rest, "at rest at the end");
    assert!(
        last.instrument.trans > 1.0,
        "it moved: {}",
        last.instrument.trans
    );
    let logs: Vec<String> = rec
        .entries
        .iter()
        .filter_map(|s| match &s.entry {
            roboevi::record::Entry::Log(l) => Some(l.text.clone()),
            _ => None,
        })
        .collect();
    for what in ["listening", "lease", "resume", "stopped"] {
        assert!(
            logs.iter().any(|l| l.contains(what)),
            "{what} not in {logs:#?}"
        );
    }
}
