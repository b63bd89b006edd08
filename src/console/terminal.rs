//! The console in a real terminal: set-up and restore (on every exit path,
//! panics included), the keyboard protocol probe, the input thread, the
//! control thread, and the runtime that joins them for the event loop.

use super::jog::ReleaseMode;
use super::model::{Input, KeyKind, Model, Msg};
use super::runtime::{self, AppEvent, Runtime};
use super::theme::Theme;
use crate::config::Config;
use crate::control::{Clock, ControlLoop, ControlThread, OperatorCommand, PANIC_HALT};
use crate::link::SimLink;
use crossterm::event::{
    self, Event, KeyEventKind, KeyboardEnhancementFlags, PopKeyboardEnhancementFlags,
    PushKeyboardEnhancementFlags,
};
use crossterm::{cursor, execute, terminal};
use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use std::io::{self, IsTerminal, Stdout};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// How the console detects key releases.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum KeyRelease {
    /// Ask the terminal (kitty keyboard protocol) and use what it offers.
    Auto,
    /// Release events from the terminal (kitty keyboard protocol).
    Native,
    /// No release events: one press one step, auto-repeat keeps moving.
    Repeat,
}

/// Keyboard flags were pushed and must be popped on the way out.
static FLAGS_PUSHED: AtomicBool = AtomicBool::new(false);
static TERMINAL_SET_UP: AtomicBool = AtomicBool::new(false);

/// Puts the terminal back as it was: keyboard flags popped, focus reports
/// off, alternate screen left, cursor shown, raw mode off. Safe to call more
/// than once and from the panic hook.
pub fn restore_terminal() {
    if !TERMINAL_SET_UP.swap(false, Ordering::SeqCst) {
        return;
    }
    let mut out = io::stdout();
    if FLAGS_PUSHED.swap(false, Ordering::SeqCst) {
        let _ = execute!(out, PopKeyboardEnhancementFlags);
    }
    let _ = execute!(
        out,
        event::DisableFocusChange,
        terminal::LeaveAlternateScreen,
        cursor::Show
    );
    let _ = terminal::disable_raw_mode();
}

pub(crate) fn set_up_terminal(push_flags: bool) -> io::Result<Terminal<CrosstermBackend<Stdout>>> {
    terminal::enable_raw_mode()?;
    TERMINAL_SET_UP.store(true, Ordering::SeqCst);
    let mut out = io::stdout();
    execute!(
        out,
        terminal::EnterAlternateScreen,
        event::EnableFocusChange,
        cursor::Hide
    )?;
    if push_flags {
        execute!(
            out,
            PushKeyboardEnhancementFlags(
                KeyboardEnhancementFlags::DISAMBIGUATE_ESCAPE_CODES
                    | KeyboardEnhancementFlags::REPORT_EVENT_TYPES
                    | KeyboardEnhancementFlags::REPORT_ALL_KEYS_AS_ESCAPE_CODES
            )
        )?;
        FLAGS_PUSHED.store(true, Ordering::SeqCst);
    }
    Terminal::new(CrosstermBackend::new(io::stdout()))
}

/// Every panic halts the robot and restores the terminal before the report
/// is printed.
fn install_panic_hook(period_s: f64) {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANIC_HALT.store(true, Ordering::SeqCst);
        // Give the control loop two periods to send the halt.
        std::thread::sleep(Duration::from_secs_f64(2.0 * period_s));
        restore_terminal();
        previous(info);
    }));
}

fn key_input(e: event::KeyEvent) -> Input {
    let kind = match e.kind {
        KeyEventKind::Press => KeyKind::Press,
        KeyEventKind::Repeat => KeyKind::Repeat,
        KeyEventKind::Release => KeyKind::Release,
    };
    Input::Key {
        code: e.code,
        modifiers: e.modifiers,
        kind,
    }
}

/// Reads terminal events on its own thread. It lives as long as the process.
fn spawn_input_thread(tx: mpsc::Sender<Msg>) {
    let _ = std::thread::Builder::new()
        .name("input".into())
        .spawn(move || {
            loop {
                let input = match event::read() {
                    Ok(Event::Key(k)) => key_input(k),
                    Ok(Event::FocusGained) => Input::Focus(true),
                    Ok(Event::FocusLost) => Input::Focus(false),
                    Ok(Event::Resize(..)) => Input::Resize,
                    Ok(_) => continue,
                    // The terminal is gone: nothing will ever come again; the
                    // console stops motion as input goes stale.
                    Err(_) => return,
                };
                if tx.send(Msg::Input(input)).is_err() {
                    return;
                }
            }
        });
}

struct TerminalRuntime {
    recorder: Option<crate::record::SessionRecorder>,
    clock: Clock,
    rx: Receiver<Msg>,
    control: Option<ControlThread>,
    ui_tick: Duration,
    next_tick: Instant,
}

impl Runtime for TerminalRuntime {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    fn next_event(&mut self) -> AppEvent {
        if let Some(why) = self.recorder.as_mut().and_then(|r| r.recorder.problem()) {
            return AppEvent::Msg(Msg::RecordingProblem(why));
        }
        let wait = self.next_tick.saturating_duration_since(Instant::now());
        match self.rx.recv_timeout(wait) {
            Ok(msg) => AppEvent::Msg(msg),
            Err(RecvTimeoutError::Timeout) => {
                self.next_tick = Instant::now() + self.ui_tick;
                AppEvent::Msg(Msg::Tick)
            }
            Err(RecvTimeoutError::Disconnected) => AppEvent::End,
        }
    }

    fn send(&mut self, command: OperatorCommand) {
        if let Some(c) = &self.control {
            c.send(command);
        }
    }

    fn observing(&self) -> bool {
        self.recorder.is_some()
    }

    fn observe(&mut self, now_s: f64, msg: &Msg, model: &Model, command: &OperatorCommand) {
        if let Some(r) = &mut self.recorder {
            r.observe(now_s, msg, model, command);
        }
    }
}

/// Summary printed after the console closed.
pub struct Session {
    /// Where the session was recorded, and how the recording ended.
    pub recording: Option<(std::path::PathBuf, Result<(), String>)>,
    pub depth_mm: f64,
    pub angle_deg: f64,
    pub handovers: u64,
    pub faults: usize,
}

/// Opens the console on the simulated robot and runs it until the operator
/// quits.
/// The robot the console drives.
pub enum LinkChoice {
    Sim,
    Serial { path: String, baud: u32 },
}

pub fn run_console(
    config: &Config,
    release: KeyRelease,
    choice: LinkChoice,
    record: Option<&std::path::Path>,
) -> Result<Session, String> {
    let clock = Clock::start();
    // The link first: a robot that does not answer, or answers wrongly, is
    // refused with its reason before anything else.
    let link: Box<dyn crate::link::Link> = match choice {
        LinkChoice::Sim => Box::new(SimLink::new(config)),
        LinkChoice::Serial { path, baud } => Box::new(crate::link::serial::SerialLink::connect(
            &path, baud, config, clock,
        )?),
    };
    if !io::stdout().is_terminal() || !io::stdin().is_terminal() {
        return Err("the console needs a terminal on stdin and stdout; for a headless run use `roboevi sim`".into());
    }
    let keymap = config.keymap().map_err(|p| p.join("; "))?;
    // Probed once, before the first draw and before reading any event.
    let native = match release {
        KeyRelease::Native => true,
        KeyRelease::Repeat => false,
        KeyRelease::Auto => terminal::supports_keyboard_enhancement().unwrap_or(false),
    };
    let mode = if native {
        ReleaseMode::Native
    } else {
        ReleaseMode::RepeatTimeout {
            timeout_s: config.console.repeat_timeout_ms / 1000.0,
        }
    };

    let control = ControlLoop::new(config, link);
    let link_name = control.link_name();
    // The recording before the robot can move: a session that cannot be
    // recorded does not start (the operator asked for a recording).
    let recorder = match record {
        Some(dir) => {
            let info = crate::record::SessionInfo::new("console", config, &link_name);
            let path = dir.join(crate::record::file_name("session", info.started_unix_s));
            Some(crate::record::SessionRecorder::new(
                crate::record::Recorder::create(&path, &info)?,
            ))
        }
        None => None,
    };
    install_panic_hook(config.control_period_s());

    let (tx, rx) = mpsc::channel();
    let control_tx = tx.clone();
    let control = ControlThread::spawn(control, clock, move |r| {
        control_tx.send(Msg::Control(Box::new(r))).is_ok()
    });
    // The terminal first: setting it up reads replies from the terminal,
    // which the input thread would otherwise take.
    let mut terminal = match set_up_terminal(native) {
        Ok(t) => t,
        Err(e) => {
            control.shutdown();
            restore_terminal();
            return Err(format!("cannot set up the terminal: {e}"));
        }
    };
    if config.gamepad.enabled {
        super::gamepad::spawn(tx.clone());
    }
    spawn_input_thread(tx);
    let mut model = Model::new(config, keymap, mode, Theme::from_env(), link_name);
    let mut rt = TerminalRuntime {
        recorder,
        clock,
        rx,
        control: Some(control),
        ui_tick: Duration::from_millis(20),
        next_tick: Instant::now(),
    };
    let result = runtime::run(&mut terminal, &mut model, &mut rt);
    if let Some(c) = rt.control.take() {
        c.shutdown();
    }
    restore_terminal();
    let recording = rt.recorder.take().map(|r| {
        let path = r.recorder.path().to_path_buf();
        let dropped = r.recorder.dropped;
        let closed = r.recorder.close().and_then(|()| match dropped {
            0 => Ok(()),
            n => Err(format!(
                "{n} messages could not be recorded (the disk fell behind)"
            )),
        });
        (path, closed)
    });
    result.map_err(|e| format!("terminal error: {e}"))?;
    let r = model.report.as_ref();
    Ok(Session {
        recording,
        depth_mm: r.map_or(0.0, |r| r.instrument.trans),
        angle_deg: r.map_or(0.0, |r| r.instrument.rot),
        handovers: r.map_or(0, |r| r.handovers),
        faults: model.fault_count,
    })
}
