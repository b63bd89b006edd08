//! The whole console driven through the same event loop as in real use, on
//! ratatui's `TestBackend`, with the deterministic simulator and a virtual
//! clock: snapshots of each screen, the styles that carry safety meaning,
//! and behaviour through key presses.

mod common;

use common::Wire;
use crossterm::event::KeyCode;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::style::{Color, Modifier};
use roboevi::config::Config;
use roboevi::console::jog::ReleaseMode;
use roboevi::console::theme::Theme;
use roboevi::console::{Harness, Input, KeyKind, Mode, Model, run};
use roboevi::control::ControlLoop;
use roboevi::drive::Phase;
use roboevi::link::{Link, SimLink};
use roboevi::robot::{CartId, GripState, PerAxis};

struct App {
    model: Model,
    harness: Harness,
    terminal: Terminal<TestBackend>,
    now: f64,
}

impl App {
    fn new(width: u16, height: u16, mode: ReleaseMode, theme: Theme) -> App {
        let config = Config::default();
        App::with_link(width, height, mode, theme, Box::new(SimLink::new(&config)))
    }

    fn on_wire(wire: Wire) -> App {
        App::with_link(
            80,
            24,
            ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
            Theme::COLOR,
            Box::new(wire),
        )
    }

    fn with_link(
        width: u16,
        height: u16,
        mode: ReleaseMode,
        theme: Theme,
        link: Box<dyn Link>,
    ) -> App {
        let config = Config::default();
        let control = ControlLoop::new(&config, link);
        let model = Model::new(
            &config,
            config.keymap().unwrap(),
            mode,
            theme,
            control.link_name(),
        );
        App {
            model,
            harness: Harness::new(control),
            terminal: Terminal::new(TestBackend::new(width, height)).unwrap(),
            now: 0.0,
        }
    }

    fn repeat_mode() -> App {
        App::new(
            80,
            24,
            ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
            Theme::COLOR,
        )
    }

    /// Runs the console up to virtual time `t`.
    fn run_to(&mut self, t: f64) -> &mut Self {
        self.harness.until(t);
        run(&mut self.terminal, &mut self.model, &mut self.harness).unwrap();
        self.now = t;
        self
    }

    fn key(&mut self, code: KeyCode) -> &mut Self {
        let t = self.now + 1e-4;
        self.harness.input(t, Input::press(code));
        self.run_to(t)
    }

    /// Holds a key as auto-repeat does (no release events): presses every
    /// 33 ms for `duration_s`.
    fn hold_key(&mut self, code: KeyCode, duration_s: f64) -> &mut Self {
        let end = self.now + duration_s;
        let mut t = self.now;
        while t < end {
            t += 1.0 / 30.0;
            self.harness.input(t, Input::press(code));
        }
        self.run_to(end)
    }

    /// Runs in 5 ms steps until `done` holds (at most `max_s`).
    fn run_until(&mut self, max_s: f64, done: impl Fn(&Model) -> bool) -> &mut Self {
        let end = self.now + max_s;
        while self.now < end {
            let t = self.now + 0.005;
            self.run_to(t);
            if done(&self.model) {
                return self;
            }
        }
        panic!("condition not reached within {max_s} s");
    }

    fn render(&mut self, width: u16, height: u16) -> Terminal<TestBackend> {
        let mut t = Terminal::new(TestBackend::new(width, height)).unwrap();
        t.draw(|f| f.render_widget(&self.model, f.area())).unwrap();
        t
    }

    fn depth(&self) -> f64 {
        self.model.report.as_ref().unwrap().instrument.trans
    }

    fn angle(&self) -> f64 {
        self.model.report.as_ref().unwrap().instrument.rot
    }
}

fn text(buf: &Buffer) -> String {
    let area = buf.area;
    (0..area.height)
        .map(|y| {
            (0..area.width)
                .map(|x| buf[(x, y)].symbol())
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Position of the first cell where `needle` starts.
fn find(buf: &Buffer, needle: &str) -> Option<(u16, u16)> {
    let area = buf.area;
    for y in 0..area.height {
        let row: String = (0..area.width).map(|x| buf[(x, y)].symbol()).collect();
        if let Some(i) = row.find(needle) {
            return Some((row[..i].chars().count() as u16, y));
        }
    }
    None
}

/// The screen with its styles (colour carries meaning: alarms, modes),
/// as ratatui writes a buffer out: its text, then each change of style.
fn snapshot_styled(app: &mut App, name: &str) {
    let t = app.render(80, 24);
    insta::assert_snapshot!(
        format!("{name}_styled"),
        format!("{:?}", t.backend().buffer())
    );
}

fn snapshot_both(app: &mut App, name: &str) {
    for (w, h) in [(80, 24), (160, 48)] {
        let t = app.render(w, h);
        insta::assert_snapshot!(format!("{name}_{w}x{h}"), t.backend());
    }
}

#[test]
fn ready_screen() {
    let mut app = App::repeat_mode();
    app.run_to(0.5);
    assert_eq!(app.model.mode(), Mode::Ready);
    snapshot_both(&mut app, "ready");
}

/// Before the robot's first telemetry the console says it is waiting, not
/// ready: nothing is known of the carts yet.
#[test]
fn before_the_first_telemetry_the_console_is_waiting_not_ready() {
    let mut app = App::repeat_mode();
    assert_eq!(app.model.mode(), Mode::Waiting);
    let screen = text(app.render(80, 24).backend().buffer());
    assert!(screen.starts_with(" WAITING "), "{screen}");
    app.run_to(0.1);
    assert_eq!(app.model.mode(), Mode::Ready);
}

#[test]
fn running_with_the_leader_mid_stroke() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Tab);
    app.hold_key(KeyCode::Up, 0.4);
    let r = app.model.report.as_ref().unwrap();
    let tel = r.telemetry.unwrap();
    // At rest B went home behind the centre and clamped: the start found
    // it with more stroke than A (at the centre), so B leads.
    assert_eq!(r.drive.unwrap().leader, CartId::B);
    let b = tel.carts[CartId::B].axes.trans.position;
    assert!(b > 2.0 && b < 6.0, "cart B at {b} mm");
    assert_eq!(app.model.mode(), Mode::Run);
    snapshot_both(&mut app, "running");
}

#[test]
fn handover_in_progress() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Tab);
    let mut t = app.now;
    for _ in 0..90 {
        t += 1.0 / 30.0;
        app.harness.input(t, Input::press(KeyCode::Up));
    }
    app.run_until(3.0, |m| {
        let r = m.report.as_ref().unwrap();
        r.drive.is_some_and(|d| d.phase == Phase::Handover)
            && r.telemetry.unwrap().carts[CartId::B].grip == GripState::Clamping
    });
    snapshot_both(&mut app, "handover");
}

#[test]
fn hold_screen_and_motion_refused_while_held() {
    let mut app = App::repeat_mode();
    app.run_to(0.2)
        .hold_key(KeyCode::Up, 0.3)
        .key(KeyCode::Char('h'));
    app.run_to(app.now + 0.3);
    assert_eq!(app.model.mode(), Mode::Hold);
    let before = app.depth();
    app.hold_key(KeyCode::Up, 0.5);
    assert_eq!(app.depth(), before, "no motion in HOLD");
    snapshot_both(&mut app, "hold");
    app.key(KeyCode::Char('h')).hold_key(KeyCode::Up, 0.3);
    assert!(app.depth() > before, "motion again after resume");
}

#[test]
fn estop_stops_keeps_grips_and_needs_a_reset() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Tab).key(KeyCode::Tab);
    app.hold_key(KeyCode::Up, 0.6);
    let grips_before = app
        .model
        .report
        .as_ref()
        .unwrap()
        .telemetry
        .unwrap()
        .carts
        .0
        .map(|c| c.grip);
    app.key(KeyCode::Esc);
    app.run_to(app.now + 0.2);
    assert_eq!(app.model.mode(), Mode::EStop);
    let r = app.model.report.as_ref().unwrap();
    assert_eq!(r.drive.unwrap().phase, Phase::Halted);
    // A returning follower at up to 180 deg/s brakes within 180 ms.
    assert!(r.at_rest, "every axis at rest 200 ms after E-STOP");
    // Grips as they were (a gripper in mid-transition finishes it, never reverses).
    let grips = r.telemetry.unwrap().carts.0.map(|c| c.grip);
    for (b, a) in grips_before.iter().zip(grips.iter()) {
        let same_way = b == a
            || (*b == GripState::Clamping && *a == GripState::Clamped)
            || (*b == GripState::Releasing && *a == GripState::Released);
        assert!(same_way, "{grips_before:?} -> {grips:?}");
    }
    app.run_to(app.now + 0.25);
    snapshot_both(&mut app, "estop");
    snapshot_styled(&mut app, "estop");
    let depth = app.depth();
    app.hold_key(KeyCode::Up, 0.5);
    assert_eq!(app.depth(), depth, "motion refused while E-STOP is latched");
    app.key(KeyCode::Char('r'));
    assert_eq!(app.model.mode(), Mode::Ready);
    app.hold_key(KeyCode::Up, 0.3);
    assert!(app.depth() > depth);
}

#[test]
fn help_overlay_lists_the_live_key_map() {
    let mut app = App::repeat_mode();
    app.run_to(0.1).key(KeyCode::Char('?'));
    snapshot_both(&mut app, "help");
    let t = app.render(80, 24);
    let screen = text(t.backend().buffer());
    for (action, _) in app.model.keymap.iter() {
        assert!(screen.contains(action.describe()), "{action:?} missing");
        assert!(
            screen.contains(&app.model.keymap.label(action)),
            "{action:?} keys missing"
        );
    }
}

#[test]
fn help_follows_a_rebound_key() {
    let mut config = Config::default();
    config.keys.estop = vec!["F2".into(), "Esc".into()];
    config.validate("t").unwrap();
    let control = ControlLoop::new(&config, Box::new(SimLink::new(&config)));
    let mut model = Model::new(
        &config,
        config.keymap().unwrap(),
        ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
        Theme::COLOR,
        "SIM".into(),
    );
    model.help = true;
    let mut t = Terminal::new(TestBackend::new(80, 24)).unwrap();
    let mut h = Harness::new(control);
    h.until(0.05);
    run(&mut t, &mut model, &mut h).unwrap();
    assert!(text(t.backend().buffer()).contains("F2/Esc"));
}

#[test]
fn too_small_says_what_it_needs() {
    let mut app = App::repeat_mode();
    app.run_to(0.1);
    for (w, h) in [(79, 24), (80, 23), (40, 10)] {
        let t = app.render(w, h);
        // The message may wrap on a very small terminal.
        let screen: String = text(t.backend().buffer())
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ");
        assert!(
            screen.contains(&format!("need 80x24, have {w}x{h}")),
            "{screen}"
        );
    }
    let t = app.render(79, 23);
    insta::assert_snapshot!("too_small_79x23", t.backend());
}

#[test]
fn safety_styles_are_unmistakable_in_colour_and_without() {
    for theme in [Theme::COLOR, Theme::MONO] {
        let mut app = App::new(
            80,
            24,
            ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
            theme,
        );
        app.run_to(0.2).hold_key(KeyCode::Up, 0.2).key(KeyCode::Esc);
        app.run_to(app.now + 0.1);
        let t = app.render(80, 24);
        let buf = t.backend().buffer();
        let (x, y) = find(buf, "E-STOP").expect("E-STOP shown");
        let estop = buf[(x, y)].style();
        let (lx, ly) = find(buf, "LEADER").expect("leader shown");
        let leader = buf[(lx, ly)].style();
        let (cx, cy) = find(buf, "CLAMPED").expect("clamped shown");
        let clamped = buf[(cx, cy)].style();
        let (fx, fy) = find(buf, "FOLLOWER").expect("follower shown");
        let follower = buf[(fx, fy)].style();
        assert!(estop.add_modifier.contains(Modifier::BOLD));
        assert!(leader.add_modifier.contains(Modifier::BOLD));
        assert!(clamped.add_modifier.contains(Modifier::BOLD));
        assert_ne!(leader, follower, "leader and follower look different");
        if theme == Theme::COLOR {
            assert_eq!(estop.bg, Some(Color::Red));
        } else {
            // Without colour the emphasis stays: reversed and bold, no colour.
            assert!(estop.add_modifier.contains(Modifier::REVERSED));
            assert!(leader.add_modifier.contains(Modifier::REVERSED));
            assert!(
                estop.fg.is_none_or(|c| c == Color::Reset)
                    && estop.bg.is_none_or(|c| c == Color::Reset)
            );
        }
    }
}

#[test]
fn a_single_press_moves_one_step_without_release_events() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Up);
    app.run_to(1.5);
    assert!((app.depth() - 1.0).abs() < 1e-6, "depth {}", app.depth());
    app.key(KeyCode::Char('w'));
    app.run_to(3.0);
    assert!((app.depth() - 2.0).abs() < 1e-6, "depth {}", app.depth());
    app.key(KeyCode::Left);
    app.run_to(5.5);
    assert!((app.angle() - 15.0).abs() < 1e-6, "angle {}", app.angle());
    // Back out (not to the load point itself: the instrument's travel window
    // keeps the tip in the grippers).
    app.key(KeyCode::Char('s'));
    app.run_to(7.0);
    assert!((app.depth() - 1.0).abs() < 1e-6, "depth {}", app.depth());
}

#[test]
fn held_keys_without_release_events_stop_within_150_ms_of_the_last_repeat() {
    let mut app = App::repeat_mode();
    app.run_to(0.2);
    let mut t = 0.2;
    for _ in 0..40 {
        t += 1.0 / 30.0;
        app.harness.input(t, Input::press(KeyCode::Up));
    }
    let last = t;
    app.run_to(last + 0.005);
    assert_eq!(app.model.mode(), Mode::Run);
    // The instrument is at rest within 150 ms of the last repeat.
    app.run_until(0.3, |m| {
        let r = m.report.as_ref().unwrap();
        r.drive.unwrap().commanded.trans == 0.0 && r.instrument_velocity.trans == 0.0
    });
    assert!(
        app.now - last <= 0.150,
        "at rest {} s after the last repeat",
        app.now - last
    );
}

#[test]
fn native_release_stops_motion_and_focus_loss_stops_it_too() {
    let mut app = App::new(80, 24, ReleaseMode::Native, Theme::COLOR);
    app.run_to(0.2);
    let press = Input::press(KeyCode::Up);
    app.harness.input(0.21, press);
    // The terminal repeats the held key.
    let mut t = 0.21 + 0.5;
    while t < 1.5 {
        app.harness.input(
            t,
            Input::Key {
                code: KeyCode::Up,
                modifiers: crossterm::event::KeyModifiers::NONE,
                kind: KeyKind::Repeat,
            },
        );
        t += 1.0 / 30.0;
    }
    app.run_to(1.5);
    assert_eq!(app.model.mode(), Mode::Run);
    let d = app.depth();
    assert!(d > 4.0, "moved {d} mm while held");
    app.harness.input(1.5001, Input::release(KeyCode::Up));
    app.run_to(1.505);
    assert_eq!(
        app.model
            .report
            .as_ref()
            .unwrap()
            .drive
            .unwrap()
            .commanded
            .trans,
        0.0
    );
    // Focus loss while holding a key stops motion.
    app.harness.input(2.0, press);
    app.harness.input(2.3, Input::Focus(false));
    app.run_to(2.31);
    assert_eq!(
        app.model
            .report
            .as_ref()
            .unwrap()
            .drive
            .unwrap()
            .commanded
            .trans,
        0.0
    );
    assert!(app.model.log.iter().any(|e| e.text.contains("focus lost")));
}

#[test]
fn stop_key_halts_until_the_next_motion_key() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Tab);
    app.hold_key(KeyCode::Up, 0.5).key(KeyCode::Char(' '));
    app.run_to(app.now + 0.1);
    let r = app.model.report.as_ref().unwrap();
    assert_eq!(r.drive.unwrap().phase, Phase::Halted);
    assert!(r.at_rest);
    app.hold_key(KeyCode::Up, 0.3);
    assert_ne!(
        app.model.report.as_ref().unwrap().drive.unwrap().phase,
        Phase::Halted
    );
}

#[test]
fn quit_stops_motion_first_then_ends() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Tab).key(KeyCode::Tab);
    let mut t = app.now;
    for _ in 0..30 {
        t += 1.0 / 30.0;
        app.harness.input(t, Input::press(KeyCode::Up));
    }
    app.harness
        .input(t + 0.001, Input::press(KeyCode::Char('q')));
    // The loop ends by itself once the robot is at rest.
    app.harness.until(t + 5.0);
    run(&mut app.terminal, &mut app.model, &mut app.harness).unwrap();
    assert!(app.model.quit_done);
    let r = app.model.report.as_ref().unwrap();
    assert!(r.at_rest);
    assert!(r.time_s < t + 0.2, "quit took {} s", r.time_s - t);
}

#[test]
fn speed_presets_and_steps_change_the_jog_speed() {
    let mut app = App::repeat_mode();
    assert_eq!(app.model.speed().trans, 19.0 * 0.25);
    app.key(KeyCode::Tab);
    assert_eq!(app.model.speed().trans, 19.0 * 0.5);
    app.key(KeyCode::Char('+'));
    assert!((app.model.speed().trans - 19.0 * 0.55).abs() < 1e-9);
    app.key(KeyCode::Tab).key(KeyCode::Tab);
    assert_eq!(app.model.speed().trans, 19.0 * 0.25);
    for _ in 0..30 {
        app.key(KeyCode::Char('-'));
    }
    assert_eq!(app.model.speed_pct, 1.0);
}

#[test]
fn a_long_jog_hands_over_and_the_screen_shows_it() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Tab).key(KeyCode::Tab);
    app.hold_key(KeyCode::Up, 3.0);
    let handovers = app.model.report.as_ref().unwrap().handovers;
    assert!(handovers >= 4, "{handovers} handovers");
    assert!(app.model.fault_count == 0);
    let t = app.render(80, 24);
    let screen = text(t.backend().buffer());
    assert!(
        screen.contains(&format!("handovers {handovers}")),
        "{screen}"
    );
    assert!(screen.contains("handover: cart"));
}

mod gamepad {
    use super::*;
    use roboevi::console::pad::{PadButton, PadEvent, PadStick};

    fn connect(app: &mut App, at: f64) {
        app.harness.pad(
            at,
            PadEvent::Connected {
                id: 0,
                name: "Xbox Wireless Controller".into(),
            },
        );
    }

    fn stick(app: &mut App, at: f64, x: f64, y: f64) {
        app.harness.pad(
            at,
            PadEvent::Stick {
                id: 0,
                stick: PadStick::LeftX,
                value: x,
            },
        );
        app.harness.pad(
            at,
            PadEvent::Stick {
                id: 0,
                stick: PadStick::LeftY,
                value: y,
            },
        );
    }

    fn button(app: &mut App, at: f64, button: PadButton, pressed: bool) {
        app.harness.pad(
            at,
            PadEvent::Button {
                id: 0,
                button,
                pressed,
            },
        );
    }

    /// Heartbeats as the gamepad thread sends them, every 50 ms.
    fn heartbeats(app: &mut App, from: f64, to: f64) {
        let mut t = from;
        while t < to {
            app.harness.pad(t, PadEvent::Heartbeat);
            t += 0.05;
        }
    }

    fn commanded(app: &App) -> f64 {
        app.model
            .report
            .as_ref()
            .unwrap()
            .drive
            .unwrap()
            .commanded
            .trans
    }

    #[test]
    fn the_stick_drives_while_enabled_and_stops_within_one_period_of_release() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 3.0);
        connect(&mut app, 0.1);
        stick(&mut app, 0.1, 0.0, 0.0);
        button(&mut app, 0.2, PadButton::LeftTrigger, true);
        stick(&mut app, 0.3, 0.0, 1.0);
        app.run_to(1.3);
        // Full deflection = the active speed (first preset, 25 % of 19 mm/s).
        assert_eq!(commanded(&app), 19.0 * 0.25);
        assert!(app.depth() > 4.0, "{}", app.depth());
        assert_eq!(app.model.mode(), Mode::Run);
        snapshot_both(&mut app, "pad_enabled");
        button(&mut app, 1.3001, PadButton::LeftTrigger, false);
        app.run_to(1.3001 + 0.005);
        assert_eq!(commanded(&app), 0.0, "stopped at the next control step");
        snapshot_both(&mut app, "pad_connected");
    }

    #[test]
    fn no_motion_on_connect_from_a_deflected_stick() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 2.0);
        connect(&mut app, 0.1);
        stick(&mut app, 0.1, 0.0, 0.8);
        button(&mut app, 0.2, PadButton::LeftTrigger, true);
        app.run_to(1.0);
        assert_eq!(app.depth(), 0.0);
        assert!(
            app.model
                .log
                .iter()
                .any(|e| e.text.contains("centre the stick"))
        );
        stick(&mut app, 1.0, 0.0, 0.0);
        stick(&mut app, 1.1, 0.0, 0.8);
        app.run_to(1.8);
        assert!(app.depth() > 0.5);
    }

    #[test]
    fn disconnect_during_motion_stops_at_once_and_reconnect_does_not_resume() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 3.0);
        connect(&mut app, 0.1);
        stick(&mut app, 0.1, 0.0, 0.0);
        button(&mut app, 0.2, PadButton::LeftTrigger, true);
        stick(&mut app, 0.3, 0.0, 1.0);
        app.run_to(1.0);
        assert!(commanded(&app) > 0.0);
        app.harness.pad(1.0001, PadEvent::Disconnected { id: 0 });
        app.run_to(1.0001 + 0.005);
        assert_eq!(commanded(&app), 0.0);
        assert!(
            app.model
                .log
                .iter()
                .any(|e| e.text.contains("disconnected during motion"))
        );
        snapshot_both(&mut app, "pad_disconnected");
        // At rest, then back with the trigger still held and the stick
        // deflected: nothing.
        app.run_to(1.4);
        let d = app.depth();
        connect(&mut app, 1.5);
        button(&mut app, 1.5, PadButton::LeftTrigger, true);
        stick(&mut app, 1.5, 0.0, 1.0);
        app.run_to(2.5);
        assert_eq!(app.depth(), d);
    }

    #[test]
    fn a_silent_gamepad_thread_stops_motion() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 1.0);
        connect(&mut app, 0.1);
        stick(&mut app, 0.1, 0.0, 0.0);
        button(&mut app, 0.2, PadButton::LeftTrigger, true);
        stick(&mut app, 0.3, 0.0, 1.0);
        app.run_to(0.9);
        assert!(commanded(&app) > 0.0);
        // No more events after 1.0 s: stopped 0.2 s later at the latest.
        app.run_to(1.25);
        assert_eq!(commanded(&app), 0.0);
        assert!(
            app.model
                .log
                .iter()
                .any(|e| e.text.contains("gamepad silent"))
        );
    }

    #[test]
    fn keyboard_and_gamepad_at_once_stop_and_say_why() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 3.0);
        connect(&mut app, 0.1);
        stick(&mut app, 0.1, 0.0, 0.0);
        button(&mut app, 0.2, PadButton::LeftTrigger, true);
        stick(&mut app, 0.3, 0.0, 1.0);
        app.run_to(0.8);
        app.key(KeyCode::Left);
        app.run_to(0.85);
        assert_eq!(commanded(&app), 0.0);
        let r = app.model.report.as_ref().unwrap().drive.unwrap().commanded;
        assert_eq!(r.rot, 0.0);
        assert!(
            app.model
                .log
                .iter()
                .any(|e| e.text.contains("keyboard and gamepad at once"))
        );
    }

    #[test]
    fn gamepad_estop_wins_and_reset_needs_the_two_button_gesture() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 3.0);
        connect(&mut app, 0.1);
        app.run_to(0.2).hold_key(KeyCode::Up, 0.3);
        let t = app.now + 0.001;
        button(&mut app, t, PadButton::East, true);
        app.run_to(app.now + 0.01);
        assert_eq!(app.model.mode(), Mode::EStop);
        let t = app.now + 0.001;
        button(&mut app, t, PadButton::Start, true);
        app.run_to(app.now + 0.01);
        assert_eq!(app.model.mode(), Mode::EStop, "one button does not reset");
        let t = app.now + 0.001;
        button(&mut app, t, PadButton::Select, true);
        app.run_to(app.now + 0.01);
        assert_ne!(app.model.mode(), Mode::EStop);
    }

    #[test]
    fn dpad_steps_need_the_enabling_button() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 4.0);
        connect(&mut app, 0.1);
        button(&mut app, 0.2, PadButton::DPadUp, true);
        app.run_to(1.0);
        assert_eq!(app.depth(), 0.0);
        button(&mut app, 1.0, PadButton::LeftTrigger, true);
        button(&mut app, 1.1, PadButton::DPadUp, true);
        app.run_to(2.0);
        assert!((app.depth() - 1.0).abs() < 1e-6, "{}", app.depth());
    }

    /// The stick as a hand holds it: deflected at `(x, y)` with a little
    /// jitter, reported every 16 ms (a pad's report rate), for `seconds`.
    fn hold_stick(app: &mut App, from: f64, seconds: f64, at: impl Fn(f64) -> (f64, f64)) {
        let mut t = from;
        let mut i = 0u32;
        while t < from + seconds {
            let (x, y) = at(t - from);
            // +-0.01, deterministic: a thumb is never quite still.
            let jitter = 0.01 * (f64::from(i % 5) - 2.0) / 2.0;
            let (x, y) = (
                if x == 0.0 { 0.0 } else { x + jitter },
                if y == 0.0 { 0.0 } else { y - jitter },
            );
            stick(app, t, x.clamp(-1.0, 1.0), y.clamp(-1.0, 1.0));
            t += 0.016;
            i += 1;
        }
    }

    /// A console with a connected pad, its stick centred, `tabs` presses of
    /// Tab (the speed preset) and the enabling button held from 0.3 s;
    /// heartbeats until `until_s`.
    fn enabled_pad(tabs: usize, until_s: f64) -> App {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, until_s);
        connect(&mut app, 0.1);
        stick(&mut app, 0.1, 0.0, 0.0);
        app.run_to(0.2);
        for _ in 0..tabs {
            app.key(KeyCode::Tab);
        }
        button(&mut app, 0.3, PadButton::LeftTrigger, true);
        app
    }

    fn handovers(app: &App) -> usize {
        app.model
            .log
            .iter()
            .filter(|e| e.text.starts_with("handover"))
            .count()
    }

    fn slowed(app: &App) -> Vec<String> {
        app.model
            .log
            .iter()
            .filter(|e| e.text.contains("stroke ran short"))
            .map(|e| format!("{:.2} {}", e.time_s, e.text))
            .collect()
    }

    /// Steady jogging with the stick never slows the instrument at a
    /// handover: at every preset, full and part deflection, translation,
    /// rotation or both (the diagonal), then reversing translation at the
    /// top preset, the log names handovers and never "stroke ran short".
    /// A retraction comes after an insertion at the same speed (the depth
    /// window stops a retraction from where the instrument was loaded):
    /// a start from rest after motion the other way.
    #[test]
    fn steady_stick_jogging_at_every_preset_never_slows_a_handover() {
        let presets = Config::default().console.speed_presets_pct.len();
        let holds: [(f64, f64); 5] = [
            (0.0, 1.0),
            (0.0, -0.6),
            (-1.0, 0.0),
            (0.7, 0.7),
            (-0.5, -0.9),
        ];
        for preset in 0..presets {
            for (x, y) in holds {
                let mut app = enabled_pad(preset, 14.5);
                let mut t = 0.4;
                if y < 0.0 {
                    hold_stick(&mut app, t, 7.0, |_| (0.0, 1.0));
                    stick(&mut app, t + 7.0, 0.0, 0.0);
                    t += 7.5;
                }
                hold_stick(&mut app, t, 6.0, |_| (x, y));
                app.run_to(t + 5.9);
                let c = app.model.report.as_ref().unwrap().drive.unwrap().commanded;
                assert!(
                    (c.trans != 0.0) == (y != 0.0)
                        && (c.rot != 0.0) == (x != 0.0)
                        && c.trans * y >= 0.0
                        && c.rot * x <= 0.0,
                    "preset {preset} ({x}, {y}): the stick commands {c:?}"
                );
                app.run_to(t + 6.5);
                let handovers = handovers(&app);
                assert!(
                    handovers >= 1,
                    "preset {preset} ({x}, {y}): {handovers} handovers"
                );
                assert!(
                    slowed(&app).is_empty(),
                    "preset {preset} ({x}, {y}): {:?}",
                    slowed(&app)
                );
            }
        }
        // Reversing translation at the top preset every 1.3 s, through
        // the centre as a thumb does (a short ramp, not a jump).
        let mut app = enabled_pad(presets - 1, 9.5);
        hold_stick(&mut app, 0.4, 8.0, |since| {
            let phase = since % 2.6;
            let y = if phase < 1.3 { 1.0 } else { -1.0 };
            // 100 ms through zero at each turn.
            let edge = (phase - 1.3).abs().min(phase).min(2.6 - phase);
            (0.0, y * (edge / 0.05).min(1.0))
        });
        app.run_to(8.4);
        let handovers = handovers(&app);
        assert!(handovers >= 3, "{handovers} handovers");
        assert!(slowed(&app).is_empty(), "{:?}", slowed(&app));
    }

    #[test]
    fn help_shows_the_pad_mapping() {
        let mut app = App::repeat_mode();
        heartbeats(&mut app, 0.0, 0.5);
        connect(&mut app, 0.1);
        app.run_to(0.3).key(KeyCode::Char('?'));
        let t = app.render(80, 24);
        let screen = text(t.backend().buffer());
        assert!(
            screen.contains("pad LB held") && screen.contains("B E-STOP"),
            "{screen}"
        );
        snapshot_both(&mut app, "pad_help");
    }
}

mod exchange_and_assists {
    use super::*;
    use roboevi::drive::ExchangePhase;

    fn logged(app: &App, text: &str) -> bool {
        app.model.log.iter().any(|e| e.text.contains(text))
    }

    #[test]
    fn an_exchange_step_by_step_on_screen() {
        let mut app = App::repeat_mode();
        app.run_to(0.2).hold_key(KeyCode::Up, 0.6);
        app.run_to(app.now + 0.6);
        let guidewire_depth = app.depth();
        assert!(guidewire_depth > 2.0);
        app.key(KeyCode::Char('x'));
        snapshot_both(&mut app, "exchange_confirm");
        app.key(KeyCode::Enter);
        assert_eq!(app.model.mode(), Mode::Exchange);
        app.run_until(1.0, |m| {
            m.report.as_ref().unwrap().exchange == Some(ExchangePhase::FollowerToPose)
        });
        snapshot_both(&mut app, "exchange_to_pose");
        app.run_until(3.0, |m| {
            m.report.as_ref().unwrap().exchange == Some(ExchangePhase::Free)
        });
        assert_eq!(
            app.model
                .report
                .as_ref()
                .unwrap()
                .telemetry
                .unwrap()
                .clamped_count(),
            0
        );
        // Motion is refused while the instrument is free.
        app.hold_key(KeyCode::Up, 0.3);
        assert_eq!(app.depth(), guidewire_depth);
        assert!(logged(
            &app,
            "motion refused: instrument exchange in progress"
        ));
        app.key(KeyCode::Char('2'));
        snapshot_both(&mut app, "exchange_free");
        let t = app.render(80, 24);
        assert!(text(t.backend().buffer()).contains("NO GRIPPER HOLDS THE INSTRUMENT"));
        app.key(KeyCode::Enter);
        app.run_until(1.0, |m| m.exchange.is_none());
        assert_eq!(app.model.mode(), Mode::Ready);
        assert_eq!(app.model.profile().name, "Catheter 5.2 Fr");
        assert!(logged(&app, "exchange done in"));
        assert!(
            app.model
                .report
                .as_ref()
                .unwrap()
                .telemetry
                .unwrap()
                .clamped_count()
                == 2
        );
        // The catheter has its own depth; the guidewire keeps its own.
        assert_eq!(app.depth(), 0.0);
        snapshot_both(&mut app, "exchange_done");
        // 0: the catheter's tip is at the grippers.
        app.key(KeyCode::Char('0')).key(KeyCode::Enter);
        app.hold_key(KeyCode::Up, 0.4);
        assert!(app.depth() > 1.0);
        app.run_to(app.now + 0.5)
            .key(KeyCode::Char('x'))
            .key(KeyCode::Enter);
        app.run_until(4.0, |m| {
            m.report.as_ref().unwrap().exchange == Some(ExchangePhase::Free)
        });
        app.key(KeyCode::Char('1')).key(KeyCode::Enter);
        app.run_until(1.0, |m| m.exchange.is_none());
        assert_eq!(app.model.profile().name, "Guidewire 0.035 in stiff");
        // Loaded again, it does not get its old travel back by itself: the
        // operator says where it is (here: still where it was, to 0.1 mm).
        let said = format!("{:.1}", guidewire_depth);
        for c in said.chars() {
            app.key(KeyCode::Char(c));
        }
        app.key(KeyCode::Enter);
        app.run_to(app.now + 0.05);
        assert!(
            (app.depth() - said.parse::<f64>().unwrap()).abs() < 1e-9,
            "{} vs {said}",
            app.depth()
        );
        assert_eq!(app.model.fault_count, 0);
    }

    #[test]
    fn an_exchange_needs_rest_and_confirmation_and_can_be_cancelled() {
        let mut app = App::repeat_mode();
        app.run_to(0.2);
        // While moving: refused.
        let mut t = app.now;
        for _ in 0..15 {
            t += 1.0 / 30.0;
            app.harness.input(t, Input::press(KeyCode::Up));
        }
        app.harness.input(t - 0.1, Input::press(KeyCode::Char('x')));
        app.run_to(t + 0.01);
        assert!(logged(&app, "exchange refused: only from rest"));
        assert!(app.model.exchange.is_none());
        // Any other key drops the prompt.
        app.run_to(app.now + 0.5)
            .key(KeyCode::Char('x'))
            .key(KeyCode::Char('w'));
        assert!(app.model.pending.is_none() && app.model.exchange.is_none());
        // Cancel once open: clamps again, same instrument, same depth.
        app.run_to(app.now + 0.5);
        let depth = app.depth();
        app.run_to(app.now + 0.5)
            .key(KeyCode::Char('x'))
            .key(KeyCode::Enter);
        app.run_until(4.0, |m| {
            m.report.as_ref().unwrap().exchange == Some(ExchangePhase::Free)
        });
        app.key(KeyCode::Char('2')).key(KeyCode::Char('n'));
        app.run_until(1.0, |m| m.exchange.is_none());
        assert_eq!(app.model.profile().name, "Guidewire 0.035 in stiff");
        assert!(logged(&app, "exchange cancelled after"));
        assert!(
            (app.depth() - depth).abs() < 1e-9,
            "{} vs {depth}; log {:?}",
            app.depth(),
            app.model
                .log
                .iter()
                .rev()
                .take(30)
                .map(|e| format!("{:.2} {}", e.time_s, e.text))
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn zeroing_needs_confirmation() {
        let mut app = App::repeat_mode();
        app.run_to(0.2).hold_key(KeyCode::Up, 0.5);
        app.run_to(app.now + 0.3);
        let depth = app.depth();
        app.key(KeyCode::Char('z')).key(KeyCode::Char('a'));
        app.run_to(app.now + 0.5);
        assert!(app.depth() != 0.0, "not zeroed without confirmation");
        app.key(KeyCode::Char('z')).key(KeyCode::Enter);
        app.run_to(app.now + 0.05);
        assert_eq!(app.depth(), 0.0);
        assert!(depth > 0.0);
    }

    #[test]
    fn a_step_assist_moves_exactly_its_distance() {
        let mut app = App::repeat_mode();
        app.run_to(0.2).key(KeyCode::Char(']'));
        app.run_to(4.0);
        assert!((app.depth() - 10.0).abs() < 1e-6, "{}", app.depth());
        // 90 deg at 25 % of 52 deg/s takes 6.9 s.
        app.key(KeyCode::Char('{'));
        app.run_to(12.0);
        assert!((app.angle() + 90.0).abs() < 1e-6, "{}", app.angle());
        assert!(app.model.assists.active.is_none());
        assert_eq!(app.model.fault_count, 0);
    }

    #[test]
    fn cruise_holds_its_velocity_until_cancelled_by_any_input() {
        for (cancel, name) in [
            (KeyCode::Up, "motion input"),
            (KeyCode::Char(' '), "stop"),
            (KeyCode::Char('h'), "hold"),
            (KeyCode::Esc, "E-STOP"),
        ] {
            let mut app = App::repeat_mode();
            app.run_to(0.2).key(KeyCode::Char('c'));
            app.run_to(2.2);
            let r = app.model.report.as_ref().unwrap();
            assert_eq!(r.drive.unwrap().commanded.trans, 5.0, "{name}");
            // 2 s at 5 mm/s, less the start-up lag v^2/2a.
            assert!((app.depth() - 10.0).abs() < 0.1, "{name}: {}", app.depth());
            let t = app.render(80, 24);
            assert!(text(t.backend().buffer()).contains("ASSIST cruise 5 mm/s"));
            app.key(cancel);
            app.run_to(app.now + 0.05);
            assert!(app.model.assists.active.is_none(), "{name}");
            assert!(logged(&app, "assist cancelled"), "{name}");
            let c = app
                .model
                .report
                .as_ref()
                .unwrap()
                .drive
                .unwrap()
                .commanded
                .trans;
            assert_ne!(c, 5.0, "{name}: cruise still commanded");
        }
    }

    #[test]
    fn wiggle_oscillates_by_its_amplitude_and_frequency_while_advancing() {
        let mut app = App::repeat_mode();
        app.run_to(0.2).key(KeyCode::Char('g'));
        // Advance for 5 s (two periods at 0.4 Hz), sampling the angle.
        let mut t = app.now;
        let end = t + 5.0;
        let mut angles = Vec::new();
        while t < end {
            t += 1.0 / 30.0;
            app.harness.input(t, Input::press(KeyCode::Up));
            app.run_to(t + 0.001);
            angles.push(app.angle());
        }
        let (lo, hi) = angles
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &a| (l.min(a), h.max(a)));
        // A sin: peak to peak 2 A (the centre may shift by the lag of the
        // first velocity step, v^2/2a = 1.3 deg).
        assert!(((hi - lo) / 2.0 - 20.0).abs() < 0.5, "range {lo} .. {hi}");
        assert!(((hi + lo) / 2.0).abs() < 1.5, "centre {}", (hi + lo) / 2.0);
        // 0.4 Hz over 5 s: two periods, so the angle crosses its centre
        // about four times.
        let centre = (hi + lo) / 2.0;
        let crossings = angles
            .windows(2)
            .filter(|w| (w[0] - centre).signum() != (w[1] - centre).signum())
            .count();
        assert!((3..=5).contains(&crossings), "{crossings} crossings");
        assert!(
            app.depth() > 20.0,
            "depth {} after 5 s; log {:?}",
            app.depth(),
            app.model
                .log
                .iter()
                .rev()
                .take(8)
                .map(|e| e.text.clone())
                .collect::<Vec<_>>()
        );
        // Rotation input ends it.
        app.key(KeyCode::Left);
        assert!(app.model.assists.wiggle.is_none());
        assert_eq!(app.model.fault_count, 0);
    }

    #[test]
    fn rotate_on_retract_turns_while_retracting_only() {
        let mut app = App::repeat_mode();
        app.run_to(0.2).key(KeyCode::Char('o'));
        app.hold_key(KeyCode::Up, 1.0);
        assert!(app.angle().abs() < 1e-9, "no rotation while inserting");
        app.run_to(app.now + 0.3);
        let a0 = app.angle();
        app.hold_key(KeyCode::Down, 2.0);
        let turned = app.angle() - a0;
        assert!(
            (turned - 40.0).abs() < 2.0,
            "turned {turned} deg in 2 s at 20 deg/s"
        );
        app.key(KeyCode::Char(' '));
        assert!(!app.model.assists.rotate_on_retract);
    }

    #[test]
    fn spin_rotates_continuously_until_stopped() {
        let mut app = App::repeat_mode();
        app.run_to(0.2).key(KeyCode::Char('p'));
        app.run_to(2.2);
        // 2 s at 30 deg/s, less the start-up lag (v^2/2a = 0.45 deg) and up
        // to one control period before the spin starts.
        let a = app.angle();
        assert!(
            a > 60.0 - 0.45 - 30.0 * 0.005 - 1e-6 && a < 60.0 - 0.45 + 1e-6,
            "{a}"
        );
        app.key(KeyCode::Char('h'));
        app.run_to(app.now + 0.3);
        let a = app.angle();
        app.run_to(app.now + 1.0);
        assert_eq!(app.angle(), a);
    }

    #[test]
    fn stored_positions_are_returned_to_exactly() {
        let mut app = App::repeat_mode();
        app.run_to(0.2).hold_key(KeyCode::Up, 0.8);
        app.hold_key(KeyCode::Left, 0.5);
        app.run_to(app.now + 0.3);
        let marked = PerAxis::new(app.depth(), app.angle());
        app.key(KeyCode::Char('m')).key(KeyCode::Char('2'));
        assert!(logged(&app, "position 2 marked"));
        app.hold_key(KeyCode::Up, 1.0);
        app.hold_key(KeyCode::Right, 1.0);
        app.run_to(app.now + 0.3);
        app.key(KeyCode::Char('j')).key(KeyCode::Char('2'));
        app.run_to(app.now + 5.0);
        assert!(
            (app.depth() - marked.trans).abs() < 1e-6,
            "{} vs {}",
            app.depth(),
            marked.trans
        );
        assert!(
            (app.angle() - marked.rot).abs() < 1e-6,
            "{} vs {}",
            app.angle(),
            marked.rot
        );
        // An empty slot is refused with a message.
        app.key(KeyCode::Char('j')).key(KeyCode::Char('4'));
        assert!(logged(&app, "position 4 is not marked"));
        assert_eq!(app.model.fault_count, 0);
    }
}

#[test]
fn an_instruments_length_stops_insertion_and_retraction_before_its_ends() {
    let mut config = Config::default();
    // 60 mm long with 50 mm kept behind the grippers: 10 mm of travel.
    config.instruments[0].length_mm = Some(60.0);
    config.instruments[0].reserve_mm = 50.0;
    config.validate("test").unwrap();
    let control = ControlLoop::new(&config, Box::new(SimLink::new(&config)));
    let mut model = Model::new(
        &config,
        config.keymap().unwrap(),
        ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
        Theme::COLOR,
        "SIM".into(),
    );
    let mut h = Harness::new(control);
    let mut t = 0.1;
    h.input(t, Input::press(KeyCode::Tab));
    h.input(t, Input::press(KeyCode::Tab));
    while t < 3.0 {
        t += 1.0 / 30.0;
        h.input(t, Input::press(KeyCode::Up));
    }
    h.until(3.5);
    let mut term = Terminal::new(TestBackend::new(80, 24)).unwrap();
    run(&mut term, &mut model, &mut h).unwrap();
    let depth = model.report.as_ref().unwrap().instrument.trans;
    assert!(depth <= 10.0 && depth > 9.6, "stopped at {depth} mm");
    // Retraction stops where the instrument was loaded.
    while t < 6.5 {
        t += 1.0 / 30.0;
        h.input(t, Input::press(KeyCode::Down));
    }
    h.until(7.0);
    run(&mut term, &mut model, &mut h).unwrap();
    let depth = model.report.as_ref().unwrap().instrument.trans;
    assert!((0.0..0.4).contains(&depth), "stopped at {depth} mm");
    assert_eq!(model.fault_count, 0);
}

/// The walkthrough of the README: wiggle while advancing, rotate on retract,
/// exchange to the catheter, step 10 mm, return to a stored position.
#[test]
fn the_readme_walkthrough() {
    let mut app = App::repeat_mode();
    // 1. The guidewire at start-up.
    app.run_to(0.2);
    assert!(
        app.model.profile().name.contains("uidewire"),
        "{}",
        app.model.profile().name
    );
    // 2. 50 %, wiggle, hold Up: it advances while turning both ways.
    app.key(KeyCode::Tab).key(KeyCode::Char('g'));
    assert!(
        text(app.render(80, 24).backend().buffer()).contains("50%"),
        "P2 50 % after one Tab"
    );
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    let end = app.now + 3.0;
    while app.now < end {
        app.hold_key(KeyCode::Up, 0.1);
        lo = lo.min(app.angle());
        hi = hi.max(app.angle());
    }
    let advanced = app.depth();
    assert!(advanced > 20.0, "advanced {advanced} mm");
    assert!(lo < -5.0 && hi > 5.0, "turned {lo} .. {hi} deg");
    app.run_to(app.now + 0.3).key(KeyCode::Char('g'));
    // 3. Rotate on retract: holding Down retracts and turns at 20 deg/s.
    app.key(KeyCode::Char('o'));
    let angle = app.angle();
    app.hold_key(KeyCode::Down, 1.3);
    let retracted = advanced - app.depth();
    let turned = (app.angle() - angle).abs();
    assert!(retracted > 5.0, "retracted {retracted} mm");
    assert!(
        (20.0..=28.0).contains(&turned),
        "turned {turned} deg in 1.3 s"
    );
    app.run_to(app.now + 0.3).key(KeyCode::Char('o'));
    // 4. The exchange.
    app.key(KeyCode::Char('x')).key(KeyCode::Enter);
    app.run_until(4.0, |m| {
        m.report.as_ref().unwrap().exchange == Some(roboevi::drive::ExchangePhase::Free)
    });
    app.key(KeyCode::Char('2')).key(KeyCode::Enter);
    app.run_until(1.0, |m| m.exchange.is_none());
    // The console asks where the catheter is. Enter alone states nothing
    // (no length is assumed); 0: its tip at the grippers.
    assert_eq!(
        app.model.pending,
        Some(roboevi::console::model::Pending::InsertedLength)
    );
    app.key(KeyCode::Enter);
    assert_eq!(
        app.model.pending,
        Some(roboevi::console::model::Pending::InsertedLength)
    );
    app.key(KeyCode::Char('0')).key(KeyCode::Enter);
    assert_eq!(app.model.pending, None);
    app.run_to(app.now + 0.05);
    // The catheter starts where it was loaded, its tip at the grippers: it
    // cannot retract from there. Insert it a little, then mark.
    assert_eq!(app.depth(), 0.0);
    app.hold_key(KeyCode::Down, 0.5);
    assert!(
        app.depth() > -0.25,
        "retracted {} past the load point",
        app.depth()
    );
    app.hold_key(KeyCode::Up, 1.5);
    app.run_to(app.now + 0.5);
    app.key(KeyCode::Char('m')).key(KeyCode::Char('1'));
    let marked = app.depth();
    assert!(marked > 5.0);
    app.key(KeyCode::Char(']'));
    app.run_to(app.now + 3.0);
    assert!(
        (app.depth() - marked - 10.0).abs() < 0.002,
        "step: {}",
        app.depth() - marked
    );
    app.key(KeyCode::Char('j')).key(KeyCode::Char('1'));
    app.run_to(app.now + 3.0);
    assert!(
        (app.depth() - marked).abs() < 0.002,
        "returned to {} instead of {marked}; tel {:?}; drive {:?}; log {:?}",
        app.depth(),
        app.model.report.as_ref().unwrap().telemetry,
        app.model
            .report
            .as_ref()
            .unwrap()
            .drive
            .map(|d| (d.leader, d.phase, d.setpoint)),
        app.model
            .log
            .iter()
            .rev()
            .take(12)
            .map(|e| format!("{:.2} {}", e.time_s, e.text))
            .collect::<Vec<_>>()
    );
    assert_eq!(app.model.fault_count, 0);
}

/// The simulator behind a wire whose health the test sets.
struct WiredSim {
    inner: SimLink,
    health: std::sync::Arc<std::sync::Mutex<roboevi::link::LinkHealth>>,
}

impl roboevi::link::Link for WiredSim {
    fn name(&self) -> String {
        "/dev/ttyACM0".into()
    }
    fn read(&mut self, now_s: f64) -> Result<roboevi::robot::Telemetry, roboevi::link::LinkError> {
        self.inner.read(now_s)
    }
    fn write(
        &mut self,
        setpoint: &roboevi::robot::Setpoint,
        now_s: f64,
    ) -> Result<(), roboevi::link::LinkError> {
        self.inner.write(setpoint, now_s)
    }
    fn health(&self, _now_s: f64) -> Option<roboevi::link::LinkHealth> {
        Some(*self.health.lock().unwrap())
    }
}

#[test]
fn a_serial_link_shows_its_health_and_an_old_telemetry_age_as_an_alarm() {
    use roboevi::link::{Link, LinkHealth};
    let config = Config::default();
    let health = std::sync::Arc::new(std::sync::Mutex::new(LinkHealth {
        rtt_ms: Some(4.2),
        rtt_max_ms: Some(6.0),
        telemetry_hz: 199.0,
        lost_frames: 3,
        bad_frames_in: 2,
        bad_frames_out: 1,
        out_of_order: 5,
        age_ms: 4.0,
        slow_link_planned_ms: None,
    }));
    let link = WiredSim {
        inner: SimLink::new(&config),
        health: health.clone(),
    };
    let name = link.name();
    let control = ControlLoop::new(&config, Box::new(link));
    let mut app = App {
        model: Model::new(
            &config,
            config.keymap().unwrap(),
            ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
            Theme::COLOR,
            name,
        ),
        harness: Harness::new(control),
        terminal: Terminal::new(TestBackend::new(100, 30)).unwrap(),
        now: 0.0,
    };
    app.run_to(0.2);
    let t = app.render(100, 30);
    let screen = text(t.backend().buffer());
    let line = screen.lines().nth(1).unwrap();
    assert!(line.contains("LINK"), "{screen}");
    assert!(line.contains("round trip 4.2 ms (max 6.0 ms)"), "{line}");
    assert!(line.contains("telemetry 199 Hz"), "{line}");
    assert!(line.contains("lost 3  bad in 2 out 1  late 5"), "{line}");
    let buf = t.backend().buffer();
    let (x, y) = find(buf, "age 4 ms").unwrap();
    assert_ne!(buf[(x, y)].style().bg, Some(Color::Red));
    // The carts come right below, as on the simulator's screen.
    assert!(
        screen.lines().nth(2).unwrap().contains("Cart A"),
        "{screen}"
    );

    health.lock().unwrap().age_ms = 150.0;
    app.run_to(0.3);
    let t = app.render(100, 30);
    let buf = t.backend().buffer();
    let (x, y) = find(buf, "age 150 ms").expect("the age shown");
    assert_eq!(
        buf[(x, y)].style().bg,
        Some(Color::Red),
        "old telemetry is an alarm"
    );
    assert!(!text(buf).contains("SLOW LINK"));
    // Round trips longer than the link's stated delay: the drive plans for
    // them and slows; the screen says so.
    health.lock().unwrap().slow_link_planned_ms = Some(52.4);
    app.run_to(0.4);
    let t = app.render(140, 30);
    let buf = t.backend().buffer();
    let (x, y) = find(buf, "SLOW LINK: planned for 52 ms").expect("the slow link shown");
    assert_eq!(buf[(x, y)].style().bg, Some(Color::Red));
}

/// A navigation trial: the target prompt, then the trial on the status bar
/// with its clock and branch insertions.
#[test]
fn trial_prompt_and_running_trial() {
    let mut app = App::repeat_mode();
    app.run_to(0.5);
    app.key(KeyCode::Char('t'));
    snapshot_both(&mut app, "trial_prompt");
    app.key(KeyCode::Char('2'));
    app.hold_key(KeyCode::Char('w'), 1.0);
    app.key(KeyCode::Char('b'));
    app.run_to(35.6);
    let a = app.model.trials.active.as_ref().expect("a trial runs");
    assert_eq!((a.number, a.branch_insertions), (1, 1));
    snapshot_both(&mut app, "trial_running");
}

/// A link that stops delivering telemetry while jogging: HOLD, the reason on
/// screen, every axis braked; then the wire's health line.
#[test]
fn hold_after_link_loss_on_a_serial_screen() {
    let config = Config::default();
    let mut app = App::on_wire(Wire {
        off: vec![(0.8, 60.0)],
        ..Wire::serial(SimLink::new(&config))
    });
    app.run_to(0.2);
    app.hold_key(KeyCode::Up, 0.55);
    app.run_until(1.0, |m| m.mode() == Mode::Hold);
    app.run_to(app.now + 0.3);
    assert_eq!(app.model.mode(), Mode::Hold);
    let screen = text(app.render(80, 24).backend().buffer());
    assert!(screen.contains("/dev/ttyACM0"), "{screen}");
    assert!(screen.contains("HOLD"), "{screen}");
    // Counted once, however long the link stays lost.
    assert_eq!(app.model.fault_count, 1, "{screen}");
    assert!(screen.contains("faults 1"), "{screen}");
    snapshot_styled(&mut app, "hold_link_lost");
}

/// A fault the robot reports (here the firmware's own detector): counted,
/// logged as a fault, and the robot held.
#[test]
fn a_reported_fault_is_on_screen() {
    let config = Config::default();
    let mut app = App::on_wire(Wire {
        faults: vec![(
            0.6,
            "0.600 s: clamp at a velocity mismatch, cart B, translation (1.200 mm/s)".into(),
        )],
        ..Wire::serial(SimLink::new(&config))
    });
    app.run_to(0.2);
    app.hold_key(KeyCode::Up, 0.6);
    app.run_to(app.now + 0.3);
    assert_eq!(app.model.mode(), Mode::Hold);
    let screen = text(app.render(80, 24).backend().buffer());
    assert!(screen.contains("faults 1"), "{screen}");
    assert!(screen.contains("fault: 0.600 s"), "{screen}");
    snapshot_both(&mut app, "fault");
    snapshot_styled(&mut app, "fault");
}

/// A stop in the middle of a handover: every axis to rest, both grippers as
/// they were (the follower's clamp finishes), the screen says STOPPED.
#[test]
fn a_stop_mid_handover() {
    let mut app = App::repeat_mode();
    app.run_to(0.2).key(KeyCode::Tab);
    // Held (auto-repeat) until the follower begins to clamp, then Space.
    let clamping = |m: &Model| {
        let r = m.report.as_ref().unwrap();
        r.drive.is_some_and(|d| d.phase == Phase::Handover)
            && r.telemetry.unwrap().carts[CartId::B].grip == GripState::Clamping
    };
    let end = app.now + 3.0;
    while !clamping(&app.model) {
        assert!(app.now < end, "no handover within 3 s");
        // A press now, none queued for later: the stop below is the last
        // word.
        app.key(KeyCode::Up);
        let t = app.now + 1.0 / 30.0;
        app.run_until(0.04, |m| {
            clamping(m) || m.report.as_ref().unwrap().time_s >= t
        });
    }
    app.key(KeyCode::Char(' '));
    app.run_to(app.now + 0.3);
    let r = app.model.report.as_ref().unwrap();
    assert!(
        r.at_rest,
        "{:?} {:?}",
        app.model.mode(),
        r.drive.map(|d| d.phase)
    );
    let grips = r.telemetry.unwrap().carts.0.map(|c| c.grip);
    assert_eq!(grips, [GripState::Clamped, GripState::Clamped]);
    snapshot_both(&mut app, "halt_mid_handover");
}

/// Without colour (NO_COLOR) the same fault and HOLD stand out by reverse
/// video and bold alone.
#[test]
fn a_reported_fault_without_colour() {
    let config = Config::default();
    let mut app = App::with_link(
        80,
        24,
        ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
        Theme::MONO,
        Box::new(Wire {
            faults: vec![(
                0.6,
                "0.600 s: cart at a hard stroke end, cart A, translation (3.000 mm/s at impact)"
                    .into(),
            )],
            ..Wire::serial(SimLink::new(&config))
        }),
    );
    app.run_to(0.2);
    app.hold_key(KeyCode::Up, 0.6);
    app.run_to(app.now + 0.3);
    assert_eq!(app.model.mode(), Mode::Hold);
    let buf = app.render(80, 24);
    let buf = buf.backend().buffer();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            let c = &buf[(x, y)];
            assert!(
                matches!(c.fg, Color::Reset) && matches!(c.bg, Color::Reset),
                "a colour at {x},{y} without colour: {c:?}"
            );
        }
    }
    snapshot_styled(&mut app, "fault_no_colour");
}

/// A robot whose motors brake at a twentieth of what the configuration
/// says: no drive keeps its carts off their ends. The simulated robot
/// records each hard end; the console counts it, logs it and holds.
#[test]
fn a_robot_that_cannot_brake_as_configured_faults_and_the_console_holds() {
    let config = Config::default();
    let mut weak = config.clone();
    weak.translation.acceleration_mm_s2 /= 20.0;
    let mut app = App::with_link(
        80,
        24,
        ReleaseMode::RepeatTimeout { timeout_s: 0.12 },
        Theme::COLOR,
        Box::new(SimLink::new(&weak)),
    );
    app.run_to(0.2).key(KeyCode::Tab).key(KeyCode::Tab);
    app.hold_key(KeyCode::Up, 3.0);
    app.run_to(app.now + 0.3);
    let screen = text(app.render(80, 24).backend().buffer());
    assert_eq!(app.model.mode(), Mode::Hold, "{screen}");
    assert!(app.model.fault_count > 0, "{screen}");
    assert!(
        app.model
            .log
            .iter()
            .any(|l| l.text.starts_with("fault: ") && l.text.contains("hard stroke end")),
        "{:#?}",
        app.model.log
    );
}

/// Every link fault holds, the second as the first: after a re-arm, a new
/// drop-out holds again and motion stops until the next re-arm.
#[test]
fn a_second_link_fault_after_a_re_arm_holds_again() {
    let config = Config::default();
    let mut app = App::on_wire(Wire {
        off: vec![(0.5, 0.7), (1.6, 1.8)],
        ..Wire::serial(SimLink::new(&config))
    });
    app.run_to(0.2);
    app.hold_key(KeyCode::Up, 0.2);
    app.run_until(0.5, |m| m.mode() == Mode::Hold);
    app.run_to(0.9).key(KeyCode::Char('h'));
    app.run_to(1.0);
    assert_eq!(
        app.model.mode(),
        Mode::Ready,
        "re-armed once the link is back"
    );
    app.hold_key(KeyCode::Up, 0.5);
    let depth = app.depth();
    assert!(depth > 0.5, "moving again after the re-arm: {depth}");
    app.hold_key(KeyCode::Up, 0.4);
    assert_eq!(
        app.model.mode(),
        Mode::Hold,
        "the second drop-out holds too"
    );
    app.run_to(1.9);
    let held = app.depth();
    app.hold_key(KeyCode::Up, 0.5);
    assert_eq!(app.model.mode(), Mode::Hold);
    assert!((app.depth() - held).abs() < 1e-9, "no motion while held");
}

/// Holds the keys `keys(time since start)` names down for `seconds` as
/// auto-repeat does (each every 33 ms, a millisecond apart), then runs on
/// half a second.
fn auto_repeat<'k>(app: &mut App, seconds: f64, keys: impl Fn(f64) -> &'k [KeyCode]) {
    let start = app.now;
    let mut t = start;
    while t < start + seconds {
        t += 1.0 / 30.0;
        for (i, &k) in keys(t - start).iter().enumerate() {
            app.harness.input(t + 1e-3 * i as f64, Input::press(k));
        }
    }
    app.run_to(start + seconds + 0.5);
}

/// Steady jogging never slows the instrument at a handover: at every speed
/// preset, translation, rotation or both held down with auto-repeat keys
/// (both keys repeating, as two held keys do), and reversing translation
/// back and forth, for several handovers each, the log names handovers
/// and never "stroke ran short". (The stick: `gamepad::steady_stick_...`.)
#[test]
fn steady_jogging_at_every_preset_never_slows_a_handover() {
    let config = Config::default();
    let presets = config.console.speed_presets_pct.len();
    let held: [&[KeyCode]; 4] = [
        &[KeyCode::Up],
        &[KeyCode::Left],
        &[KeyCode::Up, KeyCode::Left],
        &[KeyCode::Down, KeyCode::Right],
    ];
    for preset in 0..presets {
        for keys in held {
            let mut app = App::repeat_mode();
            app.run_to(0.5);
            for _ in 0..preset {
                app.key(KeyCode::Tab);
            }
            // A retraction after an insertion (the depth window stops one
            // from where the instrument was loaded): a start from rest after
            // motion the other way.
            if keys.contains(&KeyCode::Down) {
                auto_repeat(&mut app, 8.5, |_| &[KeyCode::Up]);
            }
            let depth = app.depth();
            // 8 s of auto-repeat, each key every 33 ms.
            auto_repeat(&mut app, 8.0, |_| keys);
            if keys.contains(&KeyCode::Down) {
                assert!(app.depth() < depth - 1.0, "preset {preset}: retracted");
            }
            let handovers = app
                .model
                .log
                .iter()
                .filter(|e| e.text.starts_with("handover"))
                .count();
            let slowed: Vec<String> = app
                .model
                .log
                .iter()
                .filter(|e| e.text.contains("stroke ran short"))
                .map(|e| format!("{:.2} {}", e.time_s, e.text))
                .collect();
            assert!(
                handovers >= 1,
                "preset {preset} {keys:?}: {handovers} handovers"
            );
            assert!(slowed.is_empty(), "preset {preset} {keys:?}: {slowed:?}");
        }
    }
    // Reversing translation at the top preset, every 1.3 s, for 8 s.
    let mut app = App::repeat_mode();
    app.run_to(0.5);
    for _ in 1..presets {
        app.key(KeyCode::Tab);
    }
    auto_repeat(&mut app, 8.0, |since| {
        if ((since / 1.3) as u64).is_multiple_of(2) {
            &[KeyCode::Up]
        } else {
            &[KeyCode::Down]
        }
    });
    let slowed = app
        .model
        .log
        .iter()
        .filter(|e| e.text.contains("stroke ran short"))
        .count();
    assert_eq!(slowed, 0);
}
