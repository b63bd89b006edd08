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
use roboevi::link::SimLink;

struct App {
    model: Model,
    harness: Harness,
    terminal: Terminal<TestBackend>,
    now: f64,
}

impl App {
    fn with(config: Config) -> App {
        let control = ControlLoop::new(&config, Box::new(SimLink::new(&config)));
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
        let mut t = self.now;
        while t < end {
            t += 1.0 / 30.0;
            self.harness.input(t, Input::press(code));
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
        app.model.link_fault,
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
    assert!(app.model.stored[0][0].is_none(), "1 was taken as a slot");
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
    assert!(app.model.stored[0][0].is_none());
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
