//! A console session recorded through the same event loop as in real use
//! (virtual clock, simulator, `TestBackend`): navigation trials marked with
//! keys, the recording read back, the trial summary, and the replay showing
//! what the live console showed.

use crossterm::event::KeyCode;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use roboevi::config::Config;
use roboevi::console::SessionRecorder;
use roboevi::console::jog::ReleaseMode;
use roboevi::console::replay::Replay;
use roboevi::console::theme::Theme;
use roboevi::console::trial::{Method, Outcome};
use roboevi::console::{Harness, Input, Model, run};
use roboevi::control::{ControlLoop, ControlReport};
use roboevi::record::{Entry, Recorder, Recording, SessionInfo};
use std::path::PathBuf;

mod common;

struct Session {
    model: Model,
    harness: Harness,
    terminal: Terminal<TestBackend>,
    now: f64,
    path: PathBuf,
}

impl Session {
    fn new(name: &str) -> Session {
        let config = Config::default();
        Session::on(name, Box::new(roboevi::link::SimLink::new(&config)))
    }

    fn on(name: &str, link: Box<dyn roboevi::link::Link>) -> Session {
        let config = Config::default();
        let control = ControlLoop::new(&config, link);
        let model = Model::new(
            &config,
            config.keymap().unwrap(),
            ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
            Theme::MONO,
            control.link_name(),
        );
        // Tests run at once: a file each.
        static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!(
            "roboevi-replay-{}-{name}-{n}.mcap",
            std::process::id()
        ));
        let _ = std::fs::remove_file(&path);
        let mut harness = Harness::new(control);
        let info = SessionInfo::new("console", &config, "SIM");
        harness.recorder = Some(SessionRecorder::new(
            Recorder::create(&path, &info).unwrap().lossless(),
        ));
        Session {
            model,
            harness,
            terminal: Terminal::new(TestBackend::new(160, 48)).unwrap(),
            now: 0.0,
            path,
        }
    }

    fn run_to(&mut self, t: f64) -> &mut Self {
        self.harness.until(t);
        run(&mut self.terminal, &mut self.model, &mut self.harness).unwrap();
        self.now = t;
        self
    }

    fn key(&mut self, code: KeyCode) -> &mut Self {
        let t = self.now + 1e-3;
        self.harness.input(t, Input::press(code));
        self.run_to(t)
    }

    fn hold(&mut self, code: KeyCode, duration_s: f64) -> &mut Self {
        let end = self.now + duration_s;
        let mut t = self.now;
        while t < end {
            t += 1.0 / 30.0;
            self.harness.input(t, Input::press(code));
        }
        self.run_to(end)
    }

    fn screen(&self) -> String {
        let buf = self.terminal.backend().buffer();
        (0..buf.area.height)
            .map(|y| {
                (0..buf.area.width)
                    .map(|x| buf[(x, y)].symbol())
                    .collect::<String>()
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Closes the recording and reads it back.
    fn close(&mut self) -> Recording {
        let r = self.harness.recorder.take().unwrap();
        r.recorder.close().unwrap();
        Recording::read(&self.path).unwrap()
    }
}

fn trials_session() -> (Recording, Vec<(f64, ControlReport)>) {
    let mut s = Session::new("trials");
    let mut snapshots = Vec::new();
    s.run_to(0.5);
    // Trial 1: aortic root, robotic; one branch insertion; reached.
    s.key(KeyCode::Char('t'));
    assert!(
        s.screen()
            .contains("Trial target: 1 aortic root, 2 vertebral artery V2 (robotic"),
        "{}",
        s.screen()
    );
    s.key(KeyCode::Char('1'));
    s.hold(KeyCode::Char('w'), 1.5);
    assert!(
        s.screen().contains("TRIAL 1 aortic root 0:01/2:00 br 0"),
        "{}",
        s.screen()
    );
    s.key(KeyCode::Char('b'));
    s.run_to(2.5);
    snapshots.push((2.5, s.model.report.clone().unwrap()));
    s.key(KeyCode::Char('y'));
    // Trial 2: vertebral artery, runs out of time.
    s.run_to(4.0);
    s.key(KeyCode::Char('t'));
    s.key(KeyCode::Char('2'));
    s.hold(KeyCode::Char('w'), 1.0);
    s.key(KeyCode::Char('b'));
    s.key(KeyCode::Char('b'));
    s.run_to(125.5);
    assert!(s.model.trials.active.is_none(), "the time limit ended it");
    // Trial 3: manual (the trial key switches the method in the prompt),
    // given up.
    s.key(KeyCode::Char('t'));
    s.key(KeyCode::Char('t'));
    assert!(s.screen().contains("(manual;"), "{}", s.screen());
    s.key(KeyCode::Char('1'));
    s.run_to(135.0);
    s.key(KeyCode::Char('f'));
    s.run_to(136.0);
    snapshots.push((136.0, s.model.report.clone().unwrap()));
    // Marks without a trial are refused, with the key that starts one.
    s.key(KeyCode::Char('y'));
    assert!(
        s.screen().contains("no trial runs: t starts one"),
        "{}",
        s.screen()
    );
    s.run_to(137.0);
    // The file stays for the caller (rec.path) to read and remove.
    (s.close(), snapshots)
}

#[test]
fn trials_are_recorded_and_summarised_per_target_and_method() {
    let (rec, _) = trials_session();
    let _ = std::fs::remove_file(&rec.path);
    assert_eq!(rec.damage, None);
    let results = roboevi::experiment::trials::trial_results(&rec);
    assert_eq!(results.len(), 3, "{results:?}");
    let r1 = &results[0];
    assert_eq!(
        (r1.target.as_str(), r1.method, r1.outcome),
        ("aortic root", Method::Robotic, Outcome::Success)
    );
    assert_eq!(r1.branch_insertions, 1);
    // Started at 0.502 s, reached at 2.501 s.
    assert!((r1.duration_s - 1.999).abs() < 0.002, "{}", r1.duration_s);
    let r2 = &results[1];
    assert_eq!(
        (r2.target.as_str(), r2.outcome),
        ("vertebral artery V2", Outcome::TimeLimit)
    );
    assert_eq!(r2.duration_s, 120.0);
    assert_eq!(r2.branch_insertions, 2);
    let r3 = &results[2];
    assert_eq!((r3.method, r3.outcome), (Method::Manual, Outcome::Failure));

    // Through the binary, from two copies of the session: per target and
    // method, success rate, time and branch insertions.
    let dir = std::env::temp_dir().join(format!("roboevi-trials-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bytes = {
        // Write the recording again: `rec` was read from a removed file.
        let config = Config::default();
        let p = dir.join("a.mcap");
        let mut w = Recorder::create(&p, &SessionInfo::new("console", &config, "SIM")).unwrap();
        for e in &rec.entries {
            if let roboevi::record::Entry::Trial(t) = &e.entry {
                w.write(
                    roboevi::record::Topic::Trial,
                    e.time_s,
                    &serde_json::json!({"event": t}),
                );
            }
        }
        w.close().unwrap();
        std::fs::read(&p).unwrap()
    };
    std::fs::write(dir.join("b.mcap"), &bytes).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["experiment", "trials"])
        .arg(dir.join("a.mcap"))
        .arg(dir.join("b.mcap"))
        .arg("--csv")
        .arg(dir.join("trials.csv"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let row = |start: &str| {
        out.lines()
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("no row {start:?} in\n{out}"))
            .to_string()
    };
    let aortic = row("| aortic root | robotic |");
    assert!(
        aortic.contains("| 2 | 2/2 (100 %) | 2.0 +- 0.0 | 2 (1.0 per trial) |"),
        "{aortic}"
    );
    let vertebral = row("| vertebral artery V2 | robotic |");
    assert!(
        vertebral.contains("| 2 | 0/2 (0 %) | - | 4 (2.0 per trial) |"),
        "{vertebral}"
    );
    let manual = row("| aortic root | manual |");
    assert!(manual.contains("0/2 (0 %)"), "{manual}");
    let csv = std::fs::read_to_string(dir.join("trials.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 6);
    assert!(
        csv.contains(",vertebral artery V2,robotic,TimeLimit,120.00,2"),
        "{csv}"
    );
    // A session without trials says how to make one.
    let config = Config::default();
    let empty = dir.join("empty.mcap");
    Recorder::create(&empty, &SessionInfo::new("console", &config, "SIM"))
        .unwrap()
        .close()
        .unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_roboevi"))
        .args(["experiment", "trials"])
        .arg(&empty)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no finished trial"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_replay_shows_what_the_live_console_showed_and_seeks_both_ways() {
    let (rec, snapshots) = trials_session();
    let _ = std::fs::remove_file(&rec.path);
    let mut replay = Replay::new(&rec).unwrap();
    for &(t, ref live) in &snapshots {
        replay.seek(t);
        assert_eq!(replay.model.report.as_ref(), Some(live), "at {t} s");
    }
    // Back, then forward again to the same instant: the same state.
    replay.seek(1.0);
    assert!(replay.model.report.as_ref().unwrap().time_s <= 1.0);
    assert_eq!(
        replay.model.trials.active.as_ref().map(|a| a.number),
        Some(1)
    );
    replay.seek(snapshots[0].0);
    assert_eq!(replay.model.report.as_ref(), Some(&snapshots[0].1));
    // The trial events were replayed from the keys: the same log lines.
    replay.seek(replay.end_s);
    let log: Vec<&str> = replay.model.log.iter().map(|e| e.text.as_str()).collect();
    assert!(
        log.iter()
            .any(|l| l.starts_with("trial 2 failed: time limit")),
        "{log:?}"
    );
    // Keys: pause, speed, the status line says so; q quits.
    replay.seek(10.0);
    assert!(!replay.key(KeyCode::Char(' ')));
    assert!(replay.paused);
    replay.elapse(5.0);
    assert_eq!(replay.time_s, 10.0, "paused");
    replay.key(KeyCode::Char('+'));
    replay.key(KeyCode::Char('+'));
    assert_eq!(replay.speed, 4.0);
    replay.key(KeyCode::Char(' '));
    replay.elapse(0.5);
    assert!((replay.time_s - 12.0).abs() < 1e-9);
    replay.key(KeyCode::Left);
    assert!((replay.time_s - 7.0).abs() < 1e-9);
    let mut t = Terminal::new(TestBackend::new(160, 48)).unwrap();
    t.draw(|f| f.render_widget(&replay, f.area())).unwrap();
    let buf = t.backend().buffer();
    let last: String = (0..160).map(|x| buf[(x, 47)].symbol()).collect();
    assert!(
        last.contains("REPLAY") && last.contains("7.0 /") && last.contains("x4 PLAYING"),
        "{last}"
    );
    let top: String = (0..160).map(|x| buf[(x, 0)].symbol()).collect();
    assert!(top.contains("REPLAY SIM"), "{top}");
    assert!(replay.key(KeyCode::Char('q')));
}

#[test]
fn a_damaged_recording_replays_up_to_the_damage_and_says_so() {
    let (mut rec, _) = trials_session();
    let _ = std::fs::remove_file(&rec.path);
    let whole = Replay::new(&rec).unwrap();
    assert!(!whole.status().contains("damaged"), "{}", whole.status());
    // As the reader leaves a cut file: the entries up to the cut, and why.
    let keep = rec.entries.len() / 2;
    rec.entries.truncate(keep);
    rec.damage = Some("x.mcap is truncated at byte 100".into());
    let mut cut = Replay::new(&rec).unwrap();
    assert!(cut.end_s < whole.end_s);
    cut.seek(f64::INFINITY);
    assert_eq!(cut.time_s, cut.end_s);
    assert!(
        cut.status().contains("(damaged: read up to here)"),
        "{}",
        cut.status()
    );
}

/// The screen a replay shows.
fn drawn(replay: &Replay) -> ratatui::buffer::Buffer {
    let mut t = Terminal::new(TestBackend::new(160, 48)).unwrap();
    t.draw(|f| f.render_widget(replay, f.area())).unwrap();
    t.backend().buffer().clone()
}

/// Streamed from its file (bounded memory), a replay shows at every instant
/// what one held in memory shows, seeking either way; a cut file plays to
/// its last whole chunk and says so.
#[test]
fn a_replay_streamed_from_its_file_shows_what_one_in_memory_shows() {
    let (rec, snapshots) = trials_session();
    let mut memory = Replay::new(&rec).unwrap();
    let mut file = Replay::open(&rec.path).unwrap();
    assert_eq!(file.damage, None);
    assert!(
        (file.end_s - memory.end_s).abs() < 1e-6,
        "{} {}",
        file.end_s,
        memory.end_s
    );
    for t in [
        2.5, 136.0, 1.0, 60.0, 0.0, 137.5, 30.0, 125.9, 2.5, 3.0, 131.2,
    ] {
        memory.seek(t);
        file.seek(t);
        assert_eq!(file.time_s, memory.time_s);
        // Every message up to the instant played, none twice.
        let due = rec
            .entries
            .iter()
            .filter(|e| {
                e.time_s <= file.time_s
                    && matches!(e.entry, Entry::Control(_) | Entry::Input(_) | Entry::Pad(_))
            })
            .count();
        assert_eq!((file.played, memory.played), (due, due), "at {t} s");
        assert_eq!(file.model.report, memory.model.report, "at {t} s");
        assert_eq!(file.model.log, memory.model.log, "at {t} s");
        assert_eq!(
            file.model.trials.events, memory.model.trials.events,
            "at {t} s"
        );
        assert_eq!(drawn(&file), drawn(&memory), "at {t} s");
    }
    file.seek(snapshots[1].0);
    assert_eq!(file.model.report.as_ref(), Some(&snapshots[1].1));
    // Played on in steps, as the terminal does.
    memory.seek(100.0);
    file.seek(100.0);
    for _ in 0..50 {
        memory.elapse(0.033);
        file.elapse(0.033);
    }
    assert_eq!(drawn(&file), drawn(&memory));

    // A long seek by key goes on frame by frame, and ends where a seek at
    // once does.
    file.seek(0.0);
    assert!(!file.key(KeyCode::End));
    assert_eq!(file.seeking, Some(file.end_s));
    assert!(
        file.status().contains("SEEKING to 137.0 s"),
        "{}",
        file.status()
    );
    let mut frames = 1;
    while file.seeking.is_some() {
        let before = file.time_s;
        file.elapse(0.033);
        assert!(file.time_s > before, "a frame moves it on");
        frames += 1;
        assert!(frames < 100);
    }
    assert!(frames > 2, "{frames} frames");
    memory.seek(f64::INFINITY);
    assert_eq!(file.time_s, memory.time_s);
    assert_eq!(drawn(&file), drawn(&memory));

    // As a kill leaves it: the first half of the file.
    let bytes = std::fs::read(&rec.path).unwrap();
    let cut_path = rec.path.with_extension("cut.mcap");
    std::fs::write(&cut_path, &bytes[..bytes.len() / 2]).unwrap();
    let cut_rec = Recording::read(&cut_path).unwrap();
    let mut cut = Replay::open(&cut_path).unwrap();
    assert!(
        cut.damage.as_deref().unwrap().contains("was not closed"),
        "{:?}",
        cut.damage
    );
    assert!(
        (cut.end_s - cut_rec.end_s()).abs() < 1e-6,
        "{} {}",
        cut.end_s,
        cut_rec.end_s()
    );
    assert!(cut.end_s < memory.end_s - 10.0);
    cut.seek(f64::INFINITY);
    assert_eq!(cut.time_s, cut.end_s);
    let mut cut_memory = Replay::new(&cut_rec).unwrap();
    cut_memory.seek(f64::INFINITY);
    assert_eq!(drawn(&cut), drawn(&cut_memory));
    assert!(
        cut.status().contains("(damaged: read up to here)"),
        "{}",
        cut.status()
    );
    let _ = std::fs::remove_file(&cut_path);
    let _ = std::fs::remove_file(&rec.path);
}

/// Validates every message of a recording, read by Foxglove's `mcap` crate,
/// against the JSON Schema of its channel; returns messages per topic.
fn validate_all(path: &std::path::Path) -> std::collections::BTreeMap<String, usize> {
    let bytes = std::fs::read(path).unwrap();
    let mut validators = std::collections::HashMap::new();
    let mut counts = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        let v = validators.entry(topic.clone()).or_insert_with(|| {
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            assert_eq!(schema.encoding, "jsonschema");
            let schema: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            jsonschema::draft202012::new(&schema)
                .unwrap_or_else(|e| panic!("{topic}: the schema is not valid: {e}"))
        });
        let message: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let errors: Vec<String> = v
            .iter_errors(&message)
            .map(|e| format!("{} at {}", e, e.instance_path()))
            .collect();
        assert!(errors.is_empty(), "{topic}: {errors:#?}\n{message}");
        *counts.entry(topic).or_default() += 1;
    }
    counts
}

/// Every message of a console session on a serial-like link (keys, jog,
/// gamepad, trials, a fault, a link loss and its HOLD, a re-arm) and of a
/// tracking experiment validates against its channel's schema.
#[test]
fn every_recorded_message_validates_against_its_channel_schema() {
    use roboevi::console::pad::{PadButton, PadEvent, PadStick};
    let config = Config::default();
    let wire = common::Wire {
        sim: roboevi::link::SimLink::new(&config),
        name: "/dev/ttyACM0".into(),
        health: true,
        off: vec![(3.0, 3.4)],
        faults: vec![(1.5, "driver error on cart A translation".into())],
    };
    let mut s = Session::on("schemas", Box::new(wire));
    s.run_to(0.3);
    s.hold(KeyCode::Char('w'), 1.0);
    s.hold(KeyCode::Char('d'), 0.5);
    s.key(KeyCode::Char('t')).key(KeyCode::Char('1'));
    s.key(KeyCode::Char('b')).key(KeyCode::Char('y'));
    let t = s.now;
    s.harness
        .pad(
            t + 0.01,
            PadEvent::Connected {
                id: 0,
                name: "Xbox Wireless Controller".into(),
            },
        )
        .pad(
            t + 0.02,
            PadEvent::Button {
                id: 0,
                button: PadButton::South,
                pressed: true,
            },
        )
        .pad(
            t + 0.03,
            PadEvent::Stick {
                id: 0,
                stick: PadStick::LeftY,
                value: 0.6,
            },
        )
        .pad(
            t + 0.50,
            PadEvent::Stick {
                id: 0,
                stick: PadStick::LeftY,
                value: 0.0,
            },
        )
        .pad(t + 0.60, PadEvent::Disconnected { id: 0 });
    s.run_to(t + 0.7);
    s.harness
        .input(s.now + 0.01, Input::Focus(false))
        .input(
            s.now + 0.02,
            Input::Size {
                cols: 100,
                rows: 30,
            },
        )
        .input(
            s.now + 0.03,
            Input::Signal(roboevi::console::model::Signal::Cont),
        )
        .input(s.now + 0.04, Input::Lost);
    s.run_to(4.0);
    s.key(KeyCode::Char('h'));
    s.hold(KeyCode::Char('s'), 0.5);
    s.key(KeyCode::Esc);
    s.run_to(5.0);
    let rec = s.close();
    let counts = validate_all(&s.path);
    let _ = std::fs::remove_file(&s.path);
    for topic in [
        "/session", "/control", "/input", "/pad", "/command", "/log", "/mode", "/trial",
    ] {
        assert!(
            counts.get(topic) > Some(&0),
            "nothing on {topic}: {counts:?}"
        );
    }
    // What the schemas must allow was written: a lost link, no truth, faults.
    let reports: Vec<_> = rec.controls().collect();
    assert!(
        reports
            .iter()
            .any(|r| r.telemetry.is_none() && r.link_error.is_some())
    );
    assert!(reports.iter().any(|r| !r.faults.is_empty()));
    assert!(reports.iter().any(|r| r.link_health.is_some()));

    let dir = common::scratch("schemas");
    let (_, rec) = common::run_recorded(&dir, &common::translation_steps(10.0, 2.0, 1));
    let counts = validate_all(&rec.path);
    assert!(counts.get("/experiment") > Some(&0), "{counts:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Keys of every kind crossterm has validate against the `/input` schema,
/// and a wrong shape does not.
#[test]
fn the_input_schema_takes_every_key_and_refuses_other_shapes() {
    use crossterm::event::{KeyModifiers, MediaKeyCode, ModifierKeyCode};
    let schema = roboevi::record::Topic::Input.schema();
    let v = jsonschema::draft202012::new(&schema).unwrap();
    let codes = [
        KeyCode::Backspace,
        KeyCode::Enter,
        KeyCode::Left,
        KeyCode::Right,
        KeyCode::Up,
        KeyCode::Down,
        KeyCode::Home,
        KeyCode::End,
        KeyCode::PageUp,
        KeyCode::PageDown,
        KeyCode::Tab,
        KeyCode::BackTab,
        KeyCode::Delete,
        KeyCode::Insert,
        KeyCode::F(12),
        KeyCode::Char('w'),
        KeyCode::Char('\u{e9}'),
        KeyCode::Null,
        KeyCode::Esc,
        KeyCode::CapsLock,
        KeyCode::ScrollLock,
        KeyCode::NumLock,
        KeyCode::PrintScreen,
        KeyCode::Pause,
        KeyCode::Menu,
        KeyCode::KeypadBegin,
        KeyCode::Media(MediaKeyCode::PlayPause),
        KeyCode::Modifier(ModifierKeyCode::LeftShift),
    ];
    for code in codes {
        for modifiers in [
            KeyModifiers::NONE,
            KeyModifiers::SHIFT,
            KeyModifiers::CONTROL | KeyModifiers::ALT,
        ] {
            let input = Input::Key {
                code,
                modifiers,
                kind: roboevi::console::KeyKind::Press,
            };
            let m = serde_json::json!({"time_s": 1.0, "input": input});
            assert!(v.is_valid(&m), "{m}");
        }
    }
    for wrong in [
        serde_json::json!({"time_s": 1.0, "input": {"Key": {"code": {"Char": "ab"}, "modifiers": "", "kind": "Press"}}}),
        serde_json::json!({"time_s": 1.0, "input": {"Key": {"code": "Enter", "modifiers": "shift", "kind": "Press"}}}),
        serde_json::json!({"time_s": 1.0, "input": {"Key": {"code": "Enter", "modifiers": "", "kind": "Hold"}}}),
        serde_json::json!({"time_s": "1", "input": "Resize"}),
        serde_json::json!({"input": "Resize"}),
    ] {
        assert!(!v.is_valid(&wrong), "{wrong}");
    }
}
