//! Stops that hold whatever came before them, through the whole console
//! (model, control loop, simulator) in virtual time: stale input, the
//! gamepad after every way of resuming, quit during an exchange, a screen
//! too small to see, a stop key inside a prompt, job control.

use crossterm::event::{KeyCode, KeyModifiers};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use roboevi::config::Config;
use roboevi::console::jog::ReleaseMode;
use roboevi::console::model::Signal;
use roboevi::console::pad::{PadButton, PadEvent, PadStick};
use roboevi::console::theme::Theme;
use roboevi::console::{Harness, Input, KeyKind, Mode, Model, run};
use roboevi::control::ControlLoop;
use roboevi::drive::ExchangePhase;
mod common;

use common::Wire;
use roboevi::link::SimLink;

struct App {
    model: Model,
    harness: Harness,
    terminal: Terminal<TestBackend>,
    now: f64,
}

impl App {
    fn with(config: Config) -> App {
        let link = Box::new(SimLink::new(&config));
        App::with_link(config, link)
    }

    fn with_link(config: Config, link: Box<dyn roboevi::link::Link>) -> App {
        let control = ControlLoop::new(&config, link);
        let model = Model::new(
            &config,
            config.keymap().unwrap(),
            ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
            Theme::COLOR,
            control.link_name(),
        );
        App {
            model,
            harness: Harness::new(control),
            terminal: Terminal::new(TestBackend::new(120, 36)).unwrap(),
            now: 0.0,
        }
    }

    fn new() -> App {
        App::with(Config::default())
    }

    /// Key releases from the terminal (kitty protocol).
    fn native() -> App {
        let mut app = App::new();
        let config = Config::default();
        app.model = Model::new(
            &config,
            config.keymap().unwrap(),
            ReleaseMode::Native,
            Theme::COLOR,
            "SIM".into(),
        );
        app
    }

    fn run_to(&mut self, t: f64) -> &mut Self {
        self.harness.until(t);
        run(&mut self.terminal, &mut self.model, &mut self.harness).unwrap();
        self.now = t;
        self
    }

    fn wait(&mut self, dt: f64) -> &mut Self {
        let t = self.now + dt;
        self.run_to(t)
    }

    fn input(&mut self, input: Input) -> &mut Self {
        let t = self.now + 1e-4;
        self.harness.input(t, input);
        self.run_to(t)
    }

    fn key(&mut self, code: KeyCode) -> &mut Self {
        self.input(Input::press(code))
    }

    fn hold_key(&mut self, code: KeyCode, duration_s: f64) -> &mut Self {
        let end = self.now + duration_s;
        let mut t = self.now + 1.0 / 30.0;
        // Every repeat inside the hold: none is left to be taken in later.
        while t <= end {
            self.harness.input(t, Input::press(code));
            t += 1.0 / 30.0;
        }
        self.run_to(end)
    }

    fn depth(&self) -> f64 {
        self.model.report.as_ref().unwrap().instrument.trans
    }

    fn logged(&self, text: &str) -> bool {
        self.model.log.iter().any(|e| e.text.contains(text))
    }

    /// A connected pad with heartbeats until `to`, LB held and the stick
    /// full forward from `at`.
    fn pad_driving(&mut self, at: f64, to: f64) {
        let mut t = self.now;
        while t < to {
            self.harness.pad(t, PadEvent::Heartbeat);
            t += 0.05;
        }
        self.harness.pad(
            at,
            PadEvent::Connected {
                id: 0,
                name: "pad".into(),
            },
        );
        self.stick(at, 0.0);
        self.harness.pad(
            at + 0.01,
            PadEvent::Button {
                id: 0,
                button: PadButton::LeftTrigger,
                pressed: true,
            },
        );
        self.stick(at + 0.02, 1.0);
    }

    fn stick(&mut self, at: f64, y: f64) {
        for (stick, value) in [(PadStick::LeftX, 0.0), (PadStick::LeftY, y)] {
            self.harness.pad(
                at,
                PadEvent::Stick {
                    id: 0,
                    stick,
                    value,
                },
            );
        }
    }
}

#[test]
fn motion_keys_taken_in_late_are_dropped_and_said_so() {
    let mut app = App::new();
    app.run_to(0.5);
    // Keys read at 0.5 s but taken in only at 2.5 s (the console was stuck
    // drawing on a terminal that did not read).
    for i in 0..20 {
        let read = 0.5 + i as f64 * 0.03;
        app.harness
            .input_read(2.5 + i as f64 * 1e-4, read, Input::press(KeyCode::Up));
    }
    app.run_to(4.0);
    assert_eq!(app.depth(), 0.0, "stale keys moved the instrument");
    let dropped: u32 = app
        .model
        .log
        .iter()
        .filter(|e| e.text.contains("older than 120 ms dropped"))
        .map(|e| e.text.split(' ').next().unwrap().parse::<u32>().unwrap())
        .sum();
    assert_eq!(dropped, 20, "dropped keys not all told");
    // A stop key is never dropped, however late.
    app.harness.input_read(4.5, 3.0, Input::press(KeyCode::Esc));
    app.run_to(4.6);
    assert_eq!(app.model.mode(), Mode::EStop);
    // Fresh keys move.
    app.key(KeyCode::Char('r')).hold_key(KeyCode::Up, 0.5);
    assert!(app.depth() > 1.0);
}

#[test]
fn the_gamepad_must_be_centred_again_after_every_resume() {
    // Each way of stopping and resuming, with LB held and the stick left at
    // full insertion throughout.
    type Resume = fn(&mut App);
    let cases: [(&str, Resume); 4] = [
        ("hold and resume", |app| {
            app.key(KeyCode::Char('h')).wait(0.5);
            app.key(KeyCode::Char('h'));
        }),
        ("E-STOP and reset", |app| {
            app.key(KeyCode::Esc).wait(0.5);
            app.key(KeyCode::Char('r'));
        }),
        ("stop key", |app| {
            app.key(KeyCode::Char(' '));
        }),
        ("suspend and continue", |app| {
            app.input(Input::Signal(Signal::Tstp)).wait(0.5);
            app.key(KeyCode::Char('h'));
        }),
    ];
    for (what, resume) in cases {
        let mut app = App::new();
        app.pad_driving(0.1, 6.0);
        app.run_to(1.5);
        assert!(app.depth() > 2.0, "{what}: the pad did not drive");
        resume(&mut app);
        app.wait(0.3);
        let depth = app.depth();
        app.wait(1.5);
        assert!(
            (app.depth() - depth).abs() < 1e-9,
            "{what}: the deflected stick moved the instrument {} mm after the resume",
            app.depth() - depth
        );
        // Centred and deflected again: it drives.
        app.stick(app.now + 0.01, 0.0);
        app.stick(app.now + 0.1, 1.0);
        app.wait(1.0);
        assert!(
            app.depth() > depth + 1.0,
            "{what}: no motion after centring"
        );
    }
}

#[test]
fn after_a_link_fault_the_gamepad_must_be_centred_before_it_drives() {
    let mut app = App::new();
    app.pad_driving(0.1, 8.0);
    app.run_to(1.5);
    assert!(app.depth() > 2.0);
    // The control loop stalls for 100 ms: the simulator's watchdog trips.
    app.harness.stall(app.now, 0.1);
    app.wait(0.5);
    assert!(
        app.model.stops.link_fault,
        "no link fault: {:?}",
        app.model.log.back()
    );
    assert_eq!(app.model.mode(), Mode::Hold);
    app.key(KeyCode::Char('h'));
    assert!(app.logged("re-armed"));
    app.wait(0.3);
    let depth = app.depth();
    app.wait(1.0);
    assert!((app.depth() - depth).abs() < 1e-9, "moved after the re-arm");
}

#[test]
fn quit_during_an_exchange_is_refused_with_the_reason() {
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
    let mut t = app.now;
    while app.model.report.as_ref().unwrap().exchange != Some(ExchangePhase::Free) {
        t += 0.05;
        app.run_to(t);
        assert!(t < 10.0, "the exchange never opened");
    }
    app.key(KeyCode::Char('q'));
    app.wait(3.0);
    assert!(!app.model.quit_done, "quit with both grippers open");
    assert!(app.logged("quit refused: an instrument exchange is open"));
    // A signal still ends the console, grips as they are, and says so.
    app.input(Input::Signal(Signal::Term));
    app.wait(3.0);
    assert!(app.model.quit_done);
    assert_eq!(app.model.ended_by, Some(Signal::Term));
    assert!(app.model.ended_in_exchange);
}

#[test]
fn no_motion_while_the_screen_is_too_small_to_show_it() {
    let mut app = App::new();
    app.input(Input::Size {
        cols: 120,
        rows: 36,
    });
    app.hold_key(KeyCode::Up, 1.0);
    assert!(app.depth() > 0.5);
    // Shrunk mid-jog: motion stops at once.
    app.input(Input::Size { cols: 79, rows: 23 });
    app.wait(0.3);
    let depth = app.depth();
    assert!(app.logged("terminal too small (79x23): motion stopped"));
    app.hold_key(KeyCode::Up, 1.0);
    assert_eq!(app.depth(), depth, "moved while nothing could be seen");
    assert!(app.logged("motion refused: the terminal is too small"));
    // E-STOP still works.
    app.key(KeyCode::Esc);
    assert_eq!(app.model.mode(), Mode::EStop);
    app.key(KeyCode::Char('r'));
    app.input(Input::Size { cols: 80, rows: 24 });
    app.hold_key(KeyCode::Up, 0.5);
    assert!(app.depth() > depth + 0.5);
}

#[test]
fn a_stop_key_inside_a_prompt_stops() {
    let mut config = Config::default();
    config.keys.estop = vec!["Esc".into(), "1".into()];
    config.validate("t").unwrap();
    let mut app = App::with(config);
    app.run_to(0.2);
    // The mark prompt waits for a digit: the digit bound to E-STOP stops.
    app.key(KeyCode::Char('m')).key(KeyCode::Char('1'));
    assert_eq!(app.model.mode(), Mode::EStop);
    assert!(
        app.model.assists.stored[0][0].is_none(),
        "1 was taken as a slot"
    );
    app.key(KeyCode::Char('r'));
    // During an exchange too: 1 is not profile 1.
    app.key(KeyCode::Char('x')).key(KeyCode::Enter);
    app.wait(3.0);
    app.key(KeyCode::Char('1'));
    assert_eq!(app.model.mode(), Mode::EStop);
}

#[test]
fn a_shifted_digit_chooses_nothing() {
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('m'));
    app.input(Input::Key {
        code: KeyCode::Char('1'),
        modifiers: KeyModifiers::SHIFT,
        kind: KeyKind::Press,
    });
    assert!(app.model.assists.stored[0][0].is_none());
}

#[test]
fn a_job_control_stop_holds_suspends_at_rest_and_continue_stays_held() {
    let mut app = App::new();
    app.hold_key(KeyCode::Up, 1.0);
    app.input(Input::Signal(Signal::Tstp));
    app.wait(0.5);
    assert_eq!(app.harness.suspended.len(), 1, "did not suspend");
    let at = app.harness.suspended[0];
    // It suspended only once the robot was at rest.
    let rest = app.model.report.as_ref().unwrap().at_rest;
    assert!(rest, "not at rest at {at}");
    assert_eq!(app.model.mode(), Mode::Hold);
    assert!(app.logged("continued: HOLD until h resumes"));
    let depth = app.depth();
    app.hold_key(KeyCode::Up, 0.5);
    assert_eq!(app.depth(), depth, "moved in HOLD after continuing");
    app.key(KeyCode::Char('h')).hold_key(KeyCode::Up, 0.5);
    assert!(app.depth() > depth + 0.5);
}

fn grips(app: &App) -> Option<(roboevi::robot::GripState, roboevi::robot::GripState)> {
    use roboevi::robot::CartId;
    let t = app.model.report.as_ref()?.telemetry.as_ref()?;
    Some((t.carts[CartId::A].grip, t.carts[CartId::B].grip))
}

fn both_open(app: &App) -> bool {
    use roboevi::robot::GripState::Released;
    grips(app) == Some((Released, Released))
}

/// Runs until the drive reports `phase` (at most `max_s`).
fn until_phase(app: &mut App, phase: ExchangePhase, max_s: f64) {
    let end = app.now + max_s;
    while app.model.report.as_ref().and_then(|r| r.exchange) != Some(phase) {
        assert!(app.now < end, "no {phase:?} within {max_s} s");
        app.wait(0.01);
    }
}

#[test]
fn a_cancelled_exchange_never_completes_later() {
    // The telemetry drops out while the follower goes to the loading pose.
    let config = Config::default();
    let link = Box::new(Wire::dropout(SimLink::new(&config), vec![(0.4, 0.9)]));
    let mut app = App::with_link(config, link);
    app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
    app.run_to(0.5);
    // The drop-out holds: HOLD shows through the exchange.
    assert_eq!(app.model.mode(), Mode::Hold);
    assert!(app.model.exchange.is_some());
    // Cancelled during the drop-out: nothing may claim it clamped.
    app.key(KeyCode::Char('n'));
    app.run_to(0.85);
    assert!(
        !app.logged("clamped again"),
        "claimed clamped without telemetry"
    );
    assert!(app.model.exchange.is_some());
    // The link is back: re-arm, and the drive ends the exchange by clamping.
    app.run_to(1.0).key(KeyCode::Char('h'));
    let mut t = app.now;
    while app.model.exchange.is_some() {
        t += 0.01;
        app.run_to(t);
        assert!(!both_open(&app), "both grippers open at {t:.2} s");
        assert!(t < 6.0, "the cancel never finished");
    }
    assert!(app.logged("clamped again"));
    // Motion afterwards never finishes the cancelled exchange.
    app.hold_key(KeyCode::Up, 1.0).wait(1.0);
    assert!(!both_open(&app));
    assert!(app.depth() > 0.5, "no motion after the cancelled exchange");
}

#[test]
fn enter_during_a_drop_out_does_not_claim_the_instrument_loaded() {
    let config = Config::default();
    let link = Box::new(Wire::dropout(SimLink::new(&config), vec![(4.0, 4.5)]));
    let mut app = App::with_link(config, link);
    app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
    until_phase(&mut app, ExchangePhase::Free, 3.5);
    app.run_to(4.1).key(KeyCode::Enter);
    app.run_to(4.45);
    assert!(!app.logged("loaded"), "claimed loaded without telemetry");
    app.run_to(4.6).key(KeyCode::Char('h'));
    let mut t = app.now;
    while app.model.exchange.is_some() {
        t += 0.01;
        app.run_to(t);
        assert!(t < 8.0, "the exchange never finished");
    }
    assert!(app.logged("loaded"));
    assert!(!both_open(&app));
}

#[test]
fn no_stop_freezes_an_exchange() {
    type Stop = fn(&mut App);
    let stops: [(&str, Stop); 3] = [
        ("stop key", |app| {
            app.key(KeyCode::Char(' '));
        }),
        ("E-STOP and reset", |app| {
            app.key(KeyCode::Esc).wait(0.3);
            app.key(KeyCode::Char('r'));
        }),
        ("hold and resume", |app| {
            app.key(KeyCode::Char('h')).wait(0.3);
            app.key(KeyCode::Char('h'));
        }),
    ];
    // Enter under a latched E-STOP is taken; the reset lets it clamp.
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
    until_phase(&mut app, ExchangePhase::Free, 4.0);
    app.key(KeyCode::Esc).wait(0.2).key(KeyCode::Enter);
    assert!(app.logged("exchange: the grippers clamp once E-STOP is reset"));
    app.wait(0.5);
    assert!(both_open(&app), "clamped under E-STOP");
    app.key(KeyCode::Char('r'));
    let end = app.now + 3.0;
    while app.model.exchange.is_some() {
        assert!(
            app.now < end,
            "E-STOP reset: stuck: {:?}",
            app.model.log.back()
        );
        app.wait(0.01);
    }
    assert!(!both_open(&app));
    for (what, stop) in stops {
        // Stopped while open: Enter still clamps the instrument.
        let mut app = App::new();
        app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
        until_phase(&mut app, ExchangePhase::Free, 4.0);
        stop(&mut app);
        app.wait(0.3).key(KeyCode::Char('2')).key(KeyCode::Enter);
        let end = app.now + 3.0;
        while app.model.exchange.is_some() {
            assert!(app.now < end, "{what}: stuck: {:?}", app.model.log.back());
            app.wait(0.01);
        }
        assert!(!both_open(&app), "{what}");
        assert_eq!(app.model.profile().name, "Catheter 5.2 Fr", "{what}");
        // Stopped on the way to the pose: `n` clamps again.
        let mut app = App::new();
        app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
        app.wait(0.05);
        stop(&mut app);
        app.wait(0.3).key(KeyCode::Char('n'));
        let end = app.now + 4.0;
        while app.model.exchange.is_some() {
            assert!(
                app.now < end,
                "{what}: stuck on the way: {:?}",
                app.model.log.back()
            );
            app.wait(0.01);
        }
        assert!(!both_open(&app), "{what}");
    }
}

#[test]
fn an_assist_never_resumes_after_the_console_froze() {
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('c'));
    app.wait(1.0);
    let moving = app.depth();
    assert!(moving > 2.0, "no cruise: {moving}");
    // The console freezes for 5 s (a terminal that stops reading): the
    // control loop halts on the stale command.
    app.harness.freeze(app.now, 5.0);
    app.wait(5.0);
    app.wait(0.2);
    let depth = app.depth();
    assert!(
        app.model.assists.active.is_none(),
        "the cruise survived the halt"
    );
    app.wait(3.0);
    assert_eq!(app.depth(), depth, "moved by itself after the freeze");
    assert!(app.logged("operator input stale: halted; assists ended"));
}

#[test]
fn assists_obey_the_arbitration_rules() {
    use roboevi::console::pad::{PadButton, PadEvent};
    // With the stick driving, `c` stops everything instead of cruising.
    let mut app = App::new();
    app.pad_driving(0.1, 6.0);
    app.run_to(1.0);
    app.key(KeyCode::Char('c'));
    assert!(app.model.assists.active.is_none());
    assert!(app.logged("keyboard and gamepad at once: motion stopped"));
    app.wait(0.5);
    let depth = app.depth();
    app.wait(1.0);
    assert_eq!(app.depth(), depth, "moved after the conflict stop");

    // A step, then the stick: the conflict stop ends the step too.
    let mut app = App::new();
    app.pad_driving(0.1, 6.0);
    app.harness.pad(
        0.02,
        PadEvent::Button {
            id: 0,
            button: PadButton::LeftTrigger,
            pressed: false,
        },
    );
    app.run_to(0.5).key(KeyCode::Char(']'));
    app.stick(app.now + 0.05, 0.0);
    app.harness.pad(
        app.now + 0.1,
        PadEvent::Button {
            id: 0,
            button: PadButton::LeftTrigger,
            pressed: true,
        },
    );
    app.stick(app.now + 0.15, 1.0);
    app.wait(0.3);
    assert!(
        app.model.assists.active.is_none(),
        "the step survived the conflict"
    );

    // Focus lost stops a cruise.
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('c')).wait(0.5);
    app.input(Input::Focus(false));
    assert!(app.model.assists.active.is_none());
    app.wait(0.3);
    let depth = app.depth();
    app.wait(1.0);
    assert_eq!(app.depth(), depth, "cruised on after focus was lost");
}

#[test]
fn a_second_pad_starts_nothing_when_the_first_goes() {
    use roboevi::console::pad::{PadButton, PadEvent, PadStick};
    let mut app = App::new();
    let mut t = 0.0;
    while t < 4.0 {
        app.harness.pad(t, PadEvent::Heartbeat);
        t += 0.05;
    }
    for id in [0, 1] {
        app.harness.pad(
            0.1,
            PadEvent::Connected {
                id,
                name: format!("pad {id}"),
            },
        );
        for stick in [PadStick::LeftX, PadStick::LeftY] {
            app.harness.pad(
                0.1,
                PadEvent::Stick {
                    id,
                    stick,
                    value: 0.0,
                },
            );
        }
    }
    let press = |app: &mut App, at: f64, id: usize, pressed: bool| {
        app.harness.pad(
            at,
            PadEvent::Button {
                id,
                button: PadButton::LeftTrigger,
                pressed,
            },
        );
    };
    // Pad 1: LB held, stick deflected (something resting on it).
    press(&mut app, 0.2, 1, true);
    app.harness.pad(
        0.3,
        PadEvent::Stick {
            id: 1,
            stick: PadStick::LeftY,
            value: 0.8,
        },
    );
    // Pad 0 takes over, centred; then its cable comes out.
    press(&mut app, 0.5, 0, true);
    app.harness.pad(1.0, PadEvent::Disconnected { id: 0 });
    app.run_to(1.5);
    let depth = app.depth();
    assert!(depth < 0.6, "pad 1 drove after the failover: {depth}");
    // Its stick centred and deflected again, LB still held from before:
    // still nothing without a fresh press.
    app.harness.pad(
        1.6,
        PadEvent::Stick {
            id: 1,
            stick: PadStick::LeftY,
            value: 0.0,
        },
    );
    app.harness.pad(
        1.7,
        PadEvent::Stick {
            id: 1,
            stick: PadStick::LeftY,
            value: 0.8,
        },
    );
    app.run_to(2.5);
    assert_eq!(
        app.depth(),
        depth,
        "pad 1 drove without a fresh enabling press"
    );
    // A fresh press, centred, deflected: now it drives.
    press(&mut app, 2.6, 1, false);
    app.harness.pad(
        2.6,
        PadEvent::Stick {
            id: 1,
            stick: PadStick::LeftY,
            value: 0.0,
        },
    );
    press(&mut app, 2.7, 1, true);
    app.harness.pad(
        2.8,
        PadEvent::Stick {
            id: 1,
            stick: PadStick::LeftY,
            value: 0.8,
        },
    );
    app.run_to(3.8);
    assert!(app.depth() > depth + 1.0, "no motion after a fresh press");
}

#[test]
fn marks_follow_a_zero() {
    let mut app = App::new();
    app.run_to(0.2);
    // 10 mm in, mark it, zero there, return to the mark: no motion.
    app.key(KeyCode::Char(']')).wait(3.0);
    let before = app.depth();
    assert!((before - 10.0).abs() < 0.01, "{before}");
    app.key(KeyCode::Char('m')).key(KeyCode::Char('1'));
    app.key(KeyCode::Char('z')).key(KeyCode::Enter).wait(0.1);
    assert!(app.depth().abs() < 1e-9);
    app.key(KeyCode::Char('j'))
        .key(KeyCode::Char('1'))
        .wait(2.0);
    assert!(
        app.depth().abs() < 0.01,
        "went to {} after the zero",
        app.depth()
    );
}

#[test]
fn a_drift_within_the_deadzone_moves_nothing_on_its_axis() {
    let config = Config::default();
    let pads = roboevi::console::pad::Pads::new(config.pad_mapping().unwrap());
    // Rotating full right with a 0.12 drift forward (inside the 15 % zone).
    let v = pads.shaped((1.0, 0.12));
    assert_eq!(v.trans, 0.0, "{v:?}");
    assert!(v.rot < -0.9);
    let v = pads.shaped((0.12, 1.0));
    assert_eq!(v.rot, 0.0, "{v:?}");
}

fn screen(app: &App, w: u16, h: u16) -> String {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| f.render_widget(&app.model, f.area())).unwrap();
    let buf = t.backend().buffer();
    (0..h)
        .map(|y| (0..w).map(|x| buf[(x, y)].symbol()).collect::<String>())
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn an_exchange_cannot_be_confirmed_while_the_stick_drives_or_under_a_stop() {
    // The prompt is open, then the stick drives: the prompt goes.
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('x'));
    assert!(app.model.pending.is_some());
    app.pad_driving(0.3, 3.0);
    app.run_to(1.0).key(KeyCode::Enter);
    assert!(
        app.model.exchange.is_none(),
        "confirmed while the stick drove"
    );
    // The prompt is open, then an E-STOP: Enter confirms nothing.
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('x'));
    app.model.pending = Some(roboevi::console::model::Pending::StartExchange);
    app.input(Input::EStop).key(KeyCode::Enter);
    assert!(app.model.exchange.is_none(), "confirmed under E-STOP");
}

#[test]
fn a_stop_during_an_exchange_shows_and_says_the_way_on() {
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
    until_phase(&mut app, ExchangePhase::Free, 4.0);
    app.key(KeyCode::Char('h'));
    assert_eq!(app.model.mode(), Mode::Hold);
    let s = screen(&app, 160, 48);
    assert!(
        s.contains("HOLD: h resumes; Enter or n clamp after that"),
        "{s}"
    );
    assert!(!s.contains("clamps it (ready)"), "{s}");
}

#[test]
fn no_gripper_holding_is_shown_without_telemetry_and_on_a_small_screen() {
    let config = Config::default();
    let link = Box::new(Wire::dropout(SimLink::new(&config), vec![(4.0, 10.0)]));
    let mut app = App::with_link(config, link);
    app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
    until_phase(&mut app, ExchangePhase::Free, 3.5);
    app.run_to(4.5);
    assert!(app.model.report.as_ref().unwrap().telemetry.is_none());
    let s = screen(&app, 160, 48);
    assert!(
        s.contains("NO GRIPPER HOLDS THE INSTRUMENT (last telemetry)"),
        "{s}"
    );
    let s = screen(&app, 60, 10);
    assert!(s.contains("NO GRIPPER HOLDS THE INSTRUMENT"), "{s}");
    assert!(s.contains("terminal too small"), "{s}");
}

#[test]
fn loading_asks_where_the_instrument_is_and_its_length_stops_count_from_there() {
    use roboevi::console::model::Pending;
    let mut app = App::new();
    // Travel with the guidewire first, so that an old travel could linger.
    app.hold_key(KeyCode::Up, 1.0);
    app.wait(0.5).key(KeyCode::Char('x')).key(KeyCode::Enter);
    until_phase(&mut app, ExchangePhase::Free, 4.0);
    app.key(KeyCode::Char('2')).key(KeyCode::Enter);
    let end = app.now + 3.0;
    while app.model.exchange.is_some() {
        assert!(app.now < end);
        app.wait(0.01);
    }
    assert_eq!(app.model.pending, Some(Pending::InsertedLength));
    // Motion waits for the answer.
    app.hold_key(KeyCode::Up, 0.5);
    assert_eq!(app.depth(), 0.0);
    assert!(app.logged("state how far the instrument is inserted first"));
    // More than the catheter can be inserted (1000 - 50 mm): refused.
    for c in "960".chars() {
        app.key(KeyCode::Char(c));
    }
    app.key(KeyCode::Enter);
    assert!(app.logged("must be a number of mm from 0 to 950"));
    assert_eq!(app.model.pending, Some(Pending::InsertedLength));
    // Nothing typed states nothing: no length is assumed.
    app.key(KeyCode::Enter);
    assert!(app.logged("inserted length: type it in mm"));
    assert_eq!(app.model.pending, Some(Pending::InsertedLength));
    // A stop stops and keeps the question.
    app.key(KeyCode::Char(' '));
    assert_eq!(app.model.pending, Some(Pending::InsertedLength));
    for c in "948.5".chars() {
        app.key(KeyCode::Char(c));
    }
    app.key(KeyCode::Enter).wait(0.05);
    assert_eq!(app.model.pending, None);
    assert!((app.depth() - 948.5).abs() < 1e-9, "{}", app.depth());
    // The length stop is 1.5 mm ahead.
    app.key(KeyCode::Tab).key(KeyCode::Tab);
    app.hold_key(KeyCode::Up, 1.5).wait(0.5);
    assert!(
        app.depth() <= 950.0 + 1e-6,
        "past the stop: {}",
        app.depth()
    );
    assert!(app.depth() > 949.0, "{}", app.depth());
}

#[test]
fn lost_terminal_input_stops_a_key_held_down() {
    // Native releases: Up pressed and held, its repeats arriving; then the
    // console learns input was dropped (its release may be among it).
    let mut app = App::native();
    app.run_to(0.2);
    let mut t = 0.2;
    app.harness.input(t, Input::press(KeyCode::Up));
    // The last repeat before the loss; none after (the key was released,
    // and the release is what was lost).
    while t + 0.03 < 1.0 {
        t += 0.03;
        app.harness.input(
            t,
            Input::Key {
                code: KeyCode::Up,
                modifiers: KeyModifiers::NONE,
                kind: KeyKind::Repeat,
            },
        );
    }
    app.run_to(1.0);
    assert!(app.depth() > 2.0);
    app.input(Input::Lost).wait(0.3);
    let depth = app.depth();
    app.wait(1.0);
    assert_eq!(app.depth(), depth, "the held key went on after lost input");
    assert!(app.logged("terminal input lost while the console was behind"));
}

#[test]
fn the_inserted_length_prompt_lets_the_operator_quit_and_read_the_keys() {
    use roboevi::console::model::Pending;
    let mut app = App::new();
    app.run_to(0.2).key(KeyCode::Char('x')).key(KeyCode::Enter);
    until_phase(&mut app, ExchangePhase::Free, 4.0);
    app.key(KeyCode::Char('2')).key(KeyCode::Enter);
    let end = app.now + 3.0;
    while app.model.exchange.is_some() {
        assert!(app.now < end);
        app.wait(0.01);
    }
    assert_eq!(app.model.pending, Some(Pending::InsertedLength));
    app.key(KeyCode::Char('?'));
    assert!(app.model.help);
    app.key(KeyCode::Char('q')).wait(2.5);
    assert!(app.model.quit_done, "could not quit while asked the length");
}

/// The console on `link`, with what reaches the link recorded.
fn tapped(link: Box<dyn roboevi::link::Link>) -> (App, TapLog) {
    let (tap, sent) = common::Tap::new(link);
    (App::with_link(Config::default(), Box::new(tap)), sent)
}

type TapLog = std::sync::Arc<std::sync::Mutex<Vec<common::Sent>>>;

fn setpoints_between(sent: &TapLog, from_s: f64, to_s: f64) -> Vec<common::Sent> {
    sent.lock()
        .unwrap()
        .iter()
        .filter(|s| matches!(s, common::Sent::Setpoint { .. }))
        .filter(|s| s.at_s() > from_s && s.at_s() < to_s)
        .cloned()
        .collect()
}

fn enabled(s: &common::Sent) -> bool {
    matches!(s, common::Sent::Setpoint { enabled: true, .. })
}

/// The simulator, halted (as a firmware's driver error or watchdog halts a
/// serial link) from `from_s` to `to_s`: telemetry still comes with the
/// error, as it does from a firmware.
struct Halting {
    sim: SimLink,
    from_s: f64,
    to_s: f64,
}

impl roboevi::link::Link for Halting {
    fn name(&self) -> String {
        "/dev/ttyACM0".into()
    }
    fn read(&mut self, now_s: f64) -> Result<roboevi::robot::Telemetry, roboevi::link::LinkError> {
        let t = self.sim.read(now_s)?;
        if now_s >= self.from_s && now_s < self.to_s {
            return Err(roboevi::link::LinkError::Halted {
                why: "driver error: cart A 0x0004 (low VIN)".into(),
                telemetry: Some(Box::new(t)),
            });
        }
        Ok(t)
    }
    fn write(
        &mut self,
        sp: &roboevi::robot::Setpoint,
        now_s: f64,
    ) -> Result<(), roboevi::link::LinkError> {
        self.sim.write(sp, now_s)
    }
}

/// A link error halts the drive in the very period it is read, before the
/// console's HOLD comes back to the control loop: every setpoint written
/// in a period whose read failed tells every axis to rest, whether the
/// link brought telemetry with its error (a firmware's driver error) or
/// none (a drop-out).
#[test]
fn every_setpoint_written_while_the_link_fails_tells_every_axis_to_rest() {
    let config = Config::default();
    let links: [(&str, Box<dyn roboevi::link::Link>); 2] = [
        (
            "drop-out",
            Box::new(Wire::dropout(SimLink::new(&config), vec![(1.5, 1.8)])),
        ),
        (
            "halted",
            Box::new(Halting {
                sim: SimLink::new(&config),
                from_s: 1.5,
                to_s: 1.8,
            }),
        ),
    ];
    for (what, link) in links {
        let (mut app, sent) = tapped(link);
        app.run_to(0.2).key(KeyCode::Tab).key(KeyCode::Tab);
        app.hold_key(KeyCode::Up, 2.0);
        let all = setpoints_between(&sent, 0.0, f64::INFINITY);
        let failed: Vec<_> = all
            .iter()
            .filter(|s| {
                matches!(
                    s,
                    common::Sent::Setpoint {
                        read_failed: true,
                        ..
                    }
                )
            })
            .collect();
        assert!(
            failed.len() >= 20,
            "{what}: {} periods failed",
            failed.len()
        );
        for s in &failed {
            assert!(s.rests(), "{what}: written while the link failed: {s:?}");
        }
        // The operator was jogging: the setpoints moved the carts before.
        assert!(
            setpoints_between(&sent, 1.0, 1.5)
                .iter()
                .any(|s| !s.rests()),
            "{what}: nothing moved before the link failed"
        );
    }
}

/// An E-STOP disarms the robot (enable = 0 on every setpoint, every axis
/// to rest) until the reset enables it again, once (a serial link arms the
/// firmware on that change); a HOLD the same way.
#[test]
fn an_e_stop_or_a_hold_disarms_the_robot_until_its_end_arms_it_once() {
    for (stop, end) in [(KeyCode::Esc, 'r'), (KeyCode::Char('h'), 'h')] {
        let (mut app, sent) = tapped(Box::new(SimLink::new(&Config::default())));
        app.run_to(0.2).key(KeyCode::Tab).key(KeyCode::Tab);
        app.hold_key(KeyCode::Up, 1.0);
        let stopped_at = app.now;
        app.key(stop).wait(1.0);
        let ended_at = app.now;
        app.key(KeyCode::Char(end)).wait(0.5);
        assert!(
            setpoints_between(&sent, 0.0, stopped_at)
                .iter()
                .all(enabled)
        );
        // From the period after the key was taken in, to the end.
        let during = setpoints_between(&sent, stopped_at + 0.011, ended_at);
        assert!(during.len() > 150, "{stop:?}: {}", during.len());
        for s in &during {
            assert!(!enabled(s) && s.rests(), "{stop:?}: under the stop: {s:?}");
        }
        // One way back to enabled (the link arms the robot on it), at the
        // operator's end of the stop.
        let since = setpoints_between(&sent, stopped_at, f64::INFINITY);
        let resumes: Vec<f64> = since
            .windows(2)
            .filter(|w| !enabled(&w[0]) && enabled(&w[1]))
            .map(|w| w[1].at_s())
            .collect();
        assert_eq!(resumes.len(), 1, "{stop:?}: {resumes:?}");
        assert!(resumes[0] >= ended_at, "{stop:?}: enabled under the stop");
        let after = setpoints_between(&sent, ended_at + 0.011, f64::INFINITY);
        assert!(!after.is_empty() && after.iter().all(enabled), "{stop:?}");
    }
}

/// After an E-STOP reset nothing moves until the operator acts again: the
/// follower a jog left on its way home stays where the stop left it.
#[test]
fn after_an_e_stop_reset_every_axis_rests_until_the_operator_acts() {
    let (mut app, sent) = tapped(Box::new(SimLink::new(&Config::default())));
    app.run_to(0.2)
        .key(KeyCode::Tab)
        .key(KeyCode::Tab)
        .key(KeyCode::Tab);
    app.hold_key(KeyCode::Up, 1.3);
    app.key(KeyCode::Esc).wait(0.5);
    let reset_at = app.now;
    app.key(KeyCode::Char('r')).wait(1.0);
    let quiet = setpoints_between(&sent, reset_at, app.now);
    assert!(quiet.len() > 150);
    for s in &quiet {
        assert!(
            s.rests(),
            "moved after the reset with no operator action: {s:?}"
        );
    }
    let acted_at = app.now;
    app.hold_key(KeyCode::Up, 0.5);
    assert!(
        setpoints_between(&sent, acted_at, app.now)
            .iter()
            .any(|s| !s.rests()),
        "the operator's jog did not move anything"
    );
}

/// A console started on a real robot (one that may hold an instrument
/// already inserted) asks how far, and nothing reaches the robot but rest
/// until the operator types it; the depth then counts from there.
#[test]
fn a_console_started_on_a_robot_asks_the_inserted_length_before_any_motion() {
    use roboevi::console::model::Pending;
    let config = Config::default();
    let (tap, sent) = common::Tap::new(Box::new(Wire::serial(SimLink::new(&config))));
    let mut app = App::with_link(config, Box::new(tap));
    app.model.ask_inserted_length_at_start();
    assert_eq!(app.model.pending, Some(Pending::InsertedLength));
    app.run_to(0.2).hold_key(KeyCode::Up, 1.0);
    assert!(app.logged("state how far the instrument is inserted first"));
    // Nothing that holds the instrument moves (a released cart may still
    // go where the drive keeps it).
    let asked = setpoints_between(&sent, 0.0, app.now);
    assert!(asked.len() > 150);
    let still = roboevi::robot::PerAxis::new(
        roboevi::robot::AxisCommand::Velocity(0.0),
        roboevi::robot::AxisCommand::Velocity(0.0),
    );
    for s in &asked {
        let common::Sent::Setpoint { setpoint, .. } = s else {
            continue;
        };
        for c in roboevi::robot::CartId::ALL {
            let cart = setpoint.carts[c];
            if cart.grip == roboevi::robot::GripCommand::Clamp {
                assert_eq!(
                    cart.axes, still,
                    "a clamped cart moved before the length was stated: {s:?}"
                );
            }
        }
    }
    assert_eq!(app.depth(), 0.0);
    for c in "940".chars() {
        app.key(KeyCode::Char(c));
    }
    app.key(KeyCode::Enter).wait(0.05);
    assert_eq!(app.model.pending, None);
    assert!(app.logged("inserted 940.0 mm past the grippers"));
    assert!((app.depth() - 940.0).abs() < 1e-9, "{}", app.depth());
    let stated_at = app.now;
    app.hold_key(KeyCode::Up, 0.5);
    assert!(
        setpoints_between(&sent, stated_at, app.now)
            .iter()
            .any(|s| !s.rests())
    );
    assert!(app.depth() > 940.0);
}
