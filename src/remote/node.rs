//! `roboevi serve`: the robot node. It owns the link, the control loop and
//! the drive; the gate decides, on the control thread, what any console's
//! command may do. Consoles reach it over Zenoh.
//!
//! Threads: the control thread (fixed period, never awaits, never touches
//! the network), Zenoh's own (decode frames into a bounded queue), a state
//! publisher (drains a bounded queue; a full queue drops a state, never
//! waits) and an event writer (stdout and the `events` key).

use super::gate::{Gate, GateConfig, GateEvent};
use super::wire::{self, CommandFrame, Event, StateFrame, WIRE_VERSION};
use crate::config::Config;
use crate::control::{Clock, ControlLoop, ControlThread, StopLatch};
use crate::link::Link;
use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

/// What `roboevi serve` was asked.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    pub listen: String,
    pub robot: String,
    /// One JSON object per line on stdout for every event.
    pub json: bool,
    pub gate: GateConfig,
    /// The ROS 2 view (rmw_zenoh keys) in this ROS domain.
    pub ros_domain: Option<u32>,
    /// Record the node's session (every control report, every event) into
    /// this folder.
    pub record: Option<std::path::PathBuf>,
}

/// What reaches the control thread from Zenoh's threads.
enum Incoming {
    Frame(Box<CommandFrame>, f64),
    Bad(String),
    Presence(String, bool),
}

/// Frames waiting for the control thread; more are dropped (and counted).
const INCOMING: usize = 1024;
/// States waiting for the publisher.
const OUTGOING: usize = 64;

/// How the node ended.
#[derive(Debug, Default)]
pub struct NodeSummary {
    /// Where the node recorded, and how the recording ended.
    pub recording: Option<(std::path::PathBuf, Result<(), String>)>,
    pub states: u64,
    pub states_dropped: u64,
    pub frames_dropped: u64,
}

fn event_line(e: &Event, json: bool) -> String {
    if json {
        return serde_json::to_string(e).unwrap_or_default();
    }
    let mut line = format!("[{:9.3} s] {}", e.t_s, e.event);
    if let Some(c) = &e.console {
        line += &format!(" {c}");
    }
    if let Some(ep) = &e.endpoint {
        line += &format!(" {ep}");
    }
    if let Some(d) = &e.detail {
        line += &format!(": {d}");
    }
    line
}

fn to_event(e: GateEvent, t_s: f64) -> Event {
    Event {
        event: e.event.to_string(),
        wall_s: super::wall_s(),
        t_s,
        console: e.console,
        detail: e.detail,
        endpoint: None,
    }
}

/// Runs the node until `stop` is set; every stop halts the robot (axes to
/// rest, grips kept) before it returns.
/// `clock` is the one `link` runs on. Event lines go to `out`.
pub fn serve(
    config: &Config,
    link: Box<dyn Link>,
    clock: Clock,
    opts: &ServeOptions,
    stop: Arc<AtomicBool>,
    out: &mut dyn Write,
) -> Result<NodeSummary, String> {
    super::check_endpoint(&opts.listen)?;
    let session = super::session(std::slice::from_ref(&opts.listen), &[])
        .map_err(|e| format!("cannot listen on {}: {e}", opts.listen))?;
    let robot = opts.robot.clone();
    let key = |what: &str| wire::key(&robot, what);

    let (tx_in, rx_in) = mpsc::sync_channel::<Incoming>(INCOMING);
    let frames_dropped = Arc::new(AtomicU64::new(0));
    let (tx, dropped) = (tx_in.clone(), frames_dropped.clone());
    let _commands = session
        .declare_subscriber(key("ctl/command"))
        .callback(move |sample| {
            let arrival = clock.now_s();
            let bytes = sample.payload().to_bytes();
            let item = match serde_json::from_slice::<CommandFrame>(&bytes) {
                Ok(f) => Incoming::Frame(Box::new(f), arrival),
                Err(e) => Incoming::Bad(format!("an undecodable command frame: {e}")),
            };
            if tx.try_send(item).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(|e| e.to_string())?;
    let tx = tx_in.clone();
    let prefix = key("alive/console/");
    let _presence = session
        .liveliness()
        .declare_subscriber(key("alive/console/*"))
        .history(true)
        .callback(move |sample| {
            let id = sample
                .key_expr()
                .as_str()
                .strip_prefix(&prefix)
                .unwrap_or("?")
                .to_string();
            let _ = tx.try_send(Incoming::Presence(id, sample.kind() == SampleKind::Put));
        })
        .wait()
        .map_err(|e| e.to_string())?;
    drop(tx_in);
    let _alive = session
        .liveliness()
        .declare_token(key("alive/robot"))
        .wait()
        .map_err(|e| e.to_string())?;
    let state_pub = super::control_publisher(&session, key("state"))?;
    let events_pub = session
        .declare_publisher(key("events"))
        .priority(Priority::InteractiveHigh)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| e.to_string())?;
    let ros = match opts.ros_domain {
        Some(domain) => Some(super::ros::RosView::new(&session, &robot, domain)?),
        None => None,
    };

    // The recording before the robot can move: a node asked to record that
    // cannot does not start.
    let recorder = match &opts.record {
        Some(dir) => {
            let link_name = link.name();
            let info = crate::record::SessionInfo::new("node", config, &link_name);
            let path = dir.join(crate::record::file_name("node", info.started_unix_s));
            Some(Arc::new(Mutex::new(crate::record::Recorder::create(
                &path, &info,
            )?)))
        }
        None => None,
    };
    let record_path = recorder
        .as_ref()
        .and_then(|r| r.lock().ok().map(|r| r.path().to_path_buf()));

    // Events: printed and published off the control thread.
    let (tx_ev, rx_ev) = mpsc::channel::<Event>();
    let json = opts.json;
    let _ = tx_ev.send(Event {
        event: "listening".into(),
        wall_s: super::wall_s(),
        t_s: clock.now_s(),
        console: None,
        detail: Some(format!("robot {robot}, wire version {WIRE_VERSION}")),
        endpoint: Some(opts.listen.clone()),
    });
    let (tx_line, rx_line) = mpsc::channel::<String>();
    let events_recorder = recorder.clone();
    let writer = std::thread::Builder::new()
        .name("node-events".into())
        .spawn(move || {
            for e in rx_ev {
                if let Some(r) = &events_recorder
                    && let Ok(mut r) = r.lock()
                {
                    r.write_event(
                        e.t_s,
                        &event_line(&e, false),
                        e.event == "fault" || e.event == "estop",
                    );
                }
                let _ = tx_line.send(event_line(&e, json));
                if let Ok(bytes) = serde_json::to_vec(&e) {
                    let _ = events_pub.put(bytes).wait();
                }
            }
        })
        .map_err(|e| e.to_string())?;
    let write = |out: &mut dyn Write, line: String| {
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
    };

    // States: published off the control thread.
    let (tx_state, rx_state) = mpsc::sync_channel::<StateFrame>(OUTGOING);
    let publisher = std::thread::Builder::new()
        .name("node-state".into())
        .spawn({
            let recorder = recorder.clone();
            move || publish_states(rx_state, state_pub, ros, recorder)
        })
        .map_err(|e| e.to_string())?;

    let gate = Arc::new(Mutex::new(Gate::new(opts.gate)));
    let control = ControlLoop::new(config, link);
    let latch = StopLatch::new();
    let (g, ev) = (gate.clone(), tx_ev.clone());
    let source = move |now_s: f64, _sent| {
        let mut gate = g.lock().unwrap_or_else(|p| p.into_inner());
        drain(&mut gate, &rx_in);
        let command = gate.step(now_s);
        for e in gate.take_events() {
            let _ = ev.send(to_event(e, now_s));
        }
        command
    };
    let states_dropped = Arc::new(AtomicU64::new(0));
    let states = Arc::new(AtomicU64::new(0));
    let (g, ev, sd, sc) = (gate, tx_ev.clone(), states_dropped.clone(), states.clone());
    let robot_name = robot.clone();
    let mut seen_error: Option<String> = None;
    let deliver = move |report: crate::control::ControlReport| {
        let now_s = report.time_s;
        for f in &report.faults {
            let _ = ev.send(to_event(
                GateEvent {
                    event: "fault",
                    console: None,
                    detail: Some(f.clone()),
                },
                now_s,
            ));
        }
        let error = report.link_error.as_ref().map(|e| e.to_string());
        if error.is_some() && seen_error.is_none() {
            let _ = ev.send(to_event(
                GateEvent {
                    event: "fault",
                    console: None,
                    detail: error.clone(),
                },
                now_s,
            ));
        }
        seen_error = error;
        let (seq, gate) = {
            let mut gate = g.lock().unwrap_or_else(|p| p.into_inner());
            (gate.state_sent(now_s), gate.status(now_s))
        };
        let frame = StateFrame {
            version: WIRE_VERSION,
            robot: robot_name.clone(),
            seq,
            sent_s: now_s,
            wall_s: super::wall_s(),
            gate,
            report,
        };
        sc.fetch_add(1, Ordering::Relaxed);
        if tx_state.try_send(frame).is_err() {
            sd.fetch_add(1, Ordering::Relaxed);
        }
        true
    };
    let thread = ControlThread::spawn_sourced(control, clock, latch, true, source, deliver);
    while !stop.load(Ordering::SeqCst) {
        if let Ok(line) = rx_line.recv_timeout(Duration::from_millis(10)) {
            write(out, line);
        }
    }
    // Halts the robot and waits for it to be at rest (or 2 s).
    thread.shutdown();
    let _ = tx_ev.send(Event {
        event: "stopped".into(),
        wall_s: super::wall_s(),
        t_s: clock.now_s(),
        console: None,
        detail: Some("axes at rest, grips kept".into()),
        endpoint: None,
    });
    drop(tx_ev);
    let _ = publisher.join();
    let _ = writer.join();
    let recording = match recorder.and_then(|r| Arc::try_unwrap(r).ok()) {
        Some(r) => {
            let r = r.into_inner().unwrap_or_else(|p| p.into_inner());
            Some((r.path().to_path_buf(), r.close()))
        }
        None => record_path.map(|p| (p, Err("still in use at the end".to_string()))),
    };
    for line in rx_line.try_iter() {
        write(out, line);
    }
    let _ = session.close().wait();
    Ok(NodeSummary {
        recording,
        states: states.load(Ordering::Relaxed),
        states_dropped: states_dropped.load(Ordering::Relaxed),
        frames_dropped: frames_dropped.load(Ordering::Relaxed),
    })
}

fn drain(gate: &mut Gate, rx: &Receiver<Incoming>) {
    while let Ok(item) = rx.try_recv() {
        match item {
            Incoming::Frame(f, arrival) => gate.receive(*f, arrival),
            Incoming::Bad(why) => gate.undecodable(&why),
            Incoming::Presence(id, present) => gate.presence(&id, present),
        }
    }
}

fn publish_states(
    rx: Receiver<StateFrame>,
    publisher: zenoh::pubsub::Publisher<'static>,
    mut ros: Option<super::ros::RosView>,
    recorder: Option<Arc<Mutex<crate::record::Recorder>>>,
) {
    for frame in rx {
        if let Some(r) = &recorder
            && let Ok(mut r) = r.lock()
        {
            r.write_report(&frame.report);
        }
        if let Ok(bytes) = serde_json::to_vec(&frame) {
            let _ = publisher.put(bytes).wait();
        }
        if let Some(r) = &mut ros {
            r.publish(&frame);
        }
    }
}
