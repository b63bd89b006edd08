//! The console in a real terminal: set-up and restore (on every exit path,
//! panics included), the keyboard protocol probe, the input thread, the
//! control thread, and the runtime that joins them for the event loop.

use super::jog::ReleaseMode;
use super::model::{Model, Msg};
use super::runtime::{self, AppEvent, Runtime};
use super::theme::Theme;
use crate::config::Config;
use crate::control::{
    Clock, ControlLoop, ControlReport, ControlSeam, ControlThread, OperatorCommand, PANIC_HALT,
    StopLatch,
};
use crate::input::keys::{Action, KeyMap};
use crate::input::{Input, KeyKind, Signal};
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
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Events queued for the console's event loop at most; the input thread
/// drops what does not fit (it would be stale by the time it is taken in)
/// and never blocks, so it always sees an E-STOP.
const QUEUE: usize = 1024;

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
    enter_terminal_modes(push_flags)?;
    Terminal::new(CrosstermBackend::new(io::stdout()))
}

/// Raw mode, the alternate screen, focus reports, the cursor hidden and, in
/// native key mode, the keyboard flags.
fn enter_terminal_modes(push_flags: bool) -> io::Result<()> {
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
                    // Shifted keys as the character they type ('}' rather
                    // than Shift+']'), so that the key table means the same
                    // in both key modes.
                    | KeyboardEnhancementFlags::REPORT_ALTERNATE_KEYS
            )
        )?;
        FLAGS_PUSHED.store(true, Ordering::SeqCst);
    }
    Ok(())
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

/// What the threads around the event loop hand it.
enum UiEvent {
    /// Input, with the console time it was read at.
    Read { at_s: f64, msg: Msg },
    /// A message that is not operator input.
    Msg(Msg),
    /// A control report (or a signal) is waiting: look at the mailbox.
    Wake,
}

/// Reads terminal events on its own thread. It lives as long as the process.
/// Each event is stamped where it is read; an E-STOP key is counted on the
/// latch at once, so the control loop halts within a period of the read,
/// whatever is queued before it.
fn spawn_input_thread(
    tx: SyncSender<UiEvent>,
    keymap: KeyMap,
    latch: Arc<StopLatch>,
    clock: Clock,
) {
    let _ = std::thread::Builder::new()
        .name("input".into())
        .spawn(move || {
            loop {
                let input = match event::read() {
                    Ok(Event::Key(k)) => key_input(k),
                    Ok(Event::FocusGained) => Input::Focus(true),
                    Ok(Event::FocusLost) => Input::Focus(false),
                    Ok(Event::Resize(cols, rows)) => Input::Size { cols, rows },
                    Ok(_) => continue,
                    // The terminal is gone: nothing will ever come again; the
                    // console stops motion as input goes stale.
                    Err(_) => return,
                };
                if let Input::Key {
                    code,
                    modifiers,
                    kind: KeyKind::Press,
                } = input
                {
                    if keymap.action(code, modifiers) == Some(Action::EStop) {
                        latch.estop_read();
                    }
                }
                let ev = UiEvent::Read {
                    at_s: clock.now_s(),
                    msg: Msg::Input(input),
                };
                match tx.try_send(ev) {
                    Ok(()) => {}
                    // Full: the console is far behind. This input would be
                    // stale when taken in (an E-STOP is on the latch), but it
                    // may be a key's release: the console is told, and stops.
                    Err(TrySendError::Full(_)) => latch.input_lost(),
                    Err(TrySendError::Disconnected(_)) => return,
                }
            }
        });
}

/// The latest control report, waiting for the event loop. A console that
/// falls behind sees the newest report, never a backlog; what the skipped
/// reports said that must not be lost (faults, handovers) is carried on.
#[derive(Default)]
struct Mailbox {
    report: Mutex<Option<ControlReport>>,
    /// Signals not yet taken in, oldest first.
    signals: Mutex<Vec<Signal>>,
}

impl Mailbox {
    /// Leaves `r` for the event loop; true if the box was empty (the loop
    /// must be woken).
    fn put(&self, mut r: ControlReport) -> bool {
        let mut slot = self.report.lock().unwrap_or_else(|p| p.into_inner());
        match slot.take() {
            None => {
                *slot = Some(r);
                true
            }
            Some(old) => {
                r.absorb(old);
                *slot = Some(r);
                false
            }
        }
    }

    fn take(&self) -> Option<ControlReport> {
        self.report.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    fn signal(&self, s: Signal) {
        self.signals
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(s);
    }

    fn take_signal(&self) -> Option<Signal> {
        let mut v = self.signals.lock().unwrap_or_else(|p| p.into_inner());
        (!v.is_empty()).then(|| v.remove(0))
    }
}

/// Signals on a thread of their own (signal-hook): each is handed to the
/// event loop, and those that stop the console halt the robot at once, on
/// the latch, before the event loop has seen them.
fn spawn_signal_thread(
    mailbox: Arc<Mailbox>,
    tx: SyncSender<UiEvent>,
    latch: Arc<StopLatch>,
) -> io::Result<()> {
    use signal_hook::consts::signal::{SIGCONT, SIGHUP, SIGINT, SIGQUIT, SIGTERM, SIGTSTP};
    let mut signals =
        signal_hook::iterator::Signals::new([SIGTERM, SIGHUP, SIGINT, SIGQUIT, SIGTSTP, SIGCONT])?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            let mut ending = false;
            for n in signals.forever() {
                let sig = match n {
                    SIGTERM => Signal::Term,
                    SIGHUP => Signal::Hup,
                    SIGINT => Signal::Int,
                    SIGQUIT => Signal::Quit,
                    SIGTSTP => Signal::Tstp,
                    _ => Signal::Cont,
                };
                if sig.terminates() {
                    latch.set_halt(true);
                    if !std::mem::replace(&mut ending, true) {
                        // An event loop that cannot take it in (blocked on a
                        // terminal that does not read) still ends: the robot
                        // is halted by the latch and has had time to stop.
                        std::thread::spawn(move || {
                            std::thread::sleep(Duration::from_secs(5));
                            restore_terminal();
                            eprintln!(
                                "roboevi: {}: the console did not end within 5 s; axes halted, grips kept",
                                sig.name()
                            );
                            std::process::exit(128 + sig.number());
                        });
                    }
                } else if sig == Signal::Tstp {
                    latch.set_halt(true);
                }
                mailbox.signal(sig);
                let _ = tx.try_send(UiEvent::Wake);
            }
        })?;
    Ok(())
}

struct TerminalRuntime {
    recorder: Option<super::SessionRecorder>,
    clock: Clock,
    rx: Receiver<UiEvent>,
    mailbox: Arc<Mailbox>,
    latch: Arc<StopLatch>,
    /// E-STOPs read and handed to the model; acknowledged to the control
    /// thread with the command that follows.
    estops_delivered: u64,
    /// The control loop behind the seam: commands in, reports out.
    control: Option<Box<dyn ControlSeam>>,
    ui_tick: Duration,
    next_tick: Instant,
    native: bool,
    /// A SIGCONT before then ends our own suspension (already handled).
    own_cont_until: Option<Instant>,
}

impl TerminalRuntime {
    /// What is waiting, most urgent first: an E-STOP read ahead of the
    /// queue, a signal, queued input and messages, the latest report.
    fn ready(&mut self) -> Option<AppEvent> {
        let read = self.latch.estops_read();
        if read > self.estops_delivered {
            self.estops_delivered = read;
            return Some(AppEvent::Msg(Msg::Input(Input::EStop)));
        }
        while let Some(sig) = self.mailbox.take_signal() {
            if sig == Signal::Cont && self.own_cont_until.is_some_and(|t| Instant::now() < t) {
                self.own_cont_until = None;
                continue;
            }
            return Some(AppEvent::Msg(Msg::Input(Input::Signal(sig))));
        }
        loop {
            match self.rx.try_recv() {
                Ok(UiEvent::Read { at_s, msg }) => return Some(AppEvent::Read { at_s, msg }),
                Ok(UiEvent::Msg(msg)) => return Some(AppEvent::Msg(msg)),
                Ok(UiEvent::Wake) => continue,
                Err(_) => break,
            }
        }
        // After what was queued before the loss: the loss came after it.
        if self.latch.take_input_lost() {
            return Some(AppEvent::Msg(Msg::Input(Input::Lost)));
        }
        self.mailbox
            .take()
            .map(|r| AppEvent::Msg(Msg::Control(Box::new(r))))
    }
}

impl Runtime for TerminalRuntime {
    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    fn next_event(&mut self) -> AppEvent {
        if let Some(why) = self.recorder.as_mut().and_then(|r| r.recorder.problem()) {
            return AppEvent::Msg(Msg::RecordingProblem(why));
        }
        loop {
            if let Some(ev) = self.ready() {
                return ev;
            }
            let wait = self.next_tick.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(wait) {
                Ok(UiEvent::Read { at_s, msg }) => return AppEvent::Read { at_s, msg },
                Ok(UiEvent::Msg(msg)) => return AppEvent::Msg(msg),
                Ok(UiEvent::Wake) => continue,
                Err(RecvTimeoutError::Timeout) => {
                    self.next_tick = Instant::now() + self.ui_tick;
                    return AppEvent::Msg(Msg::Tick);
                }
                Err(RecvTimeoutError::Disconnected) => return AppEvent::End,
            }
        }
    }

    fn poll_event(&mut self) -> Option<AppEvent> {
        self.ready()
    }

    fn send(&mut self, command: OperatorCommand) {
        if let Some(c) = &self.control {
            c.send(command);
        }
        // The model has taken in the E-STOPs delivered so far and halts by
        // itself from now on.
        self.latch.estops_seen(self.estops_delivered);
    }

    fn suspend(&mut self) {
        restore_terminal();
        // The SIGCONT that wakes us is ours: the screen is set up below.
        self.own_cont_until = Some(Instant::now() + Duration::from_secs(365 * 24 * 3600));
        // Stops every thread of the process; the robot is at rest and its own
        // watchdog holds it meanwhile. Returns once the process is continued.
        let _ = signal_hook::low_level::raise(signal_hook::consts::signal::SIGSTOP);
        self.own_cont_until = Some(Instant::now() + Duration::from_secs(1));
        self.reenter();
    }

    fn reenter(&mut self) {
        // Modes may be half set (a shell put its own back): start afresh.
        restore_terminal();
        TERMINAL_SET_UP.store(true, Ordering::SeqCst);
        let _ = enter_terminal_modes(self.native);
        // Motion stays halted: the model is in HOLD until the operator resumes.
        self.latch.set_halt(false);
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
    /// The signal that ended the session, and whether an exchange was open.
    pub signal: Option<(Signal, bool)>,
    /// What the grippers reported last (A, B).
    pub grips: Option<(&'static str, &'static str)>,
}

/// Opens the console on the simulated robot and runs it until the operator
/// quits.
/// The robot the console drives.
pub enum LinkChoice {
    Sim,
    Serial {
        path: String,
        baud: u32,
    },
    /// A robot node elsewhere (`roboevi serve`).
    Remote(crate::remote::ConnectOptions),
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
    let link: Option<Box<dyn crate::link::Link>> = match &choice {
        LinkChoice::Sim => Some(Box::new(SimLink::new(config))),
        LinkChoice::Serial { path, baud } => Some(Box::new(
            crate::link::serial::SerialLink::connect(path, *baud, config, clock)?,
        )),
        LinkChoice::Remote(_) => None,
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

    let control = link.map(|link| ControlLoop::new(config, link));
    let link_name = match (&control, &choice) {
        (Some(c), _) => c.link_name(),
        (None, LinkChoice::Remote(o)) => format!("node {} {}", o.robot, o.endpoint),
        (None, _) => String::new(),
    };
    // The recording before the robot can move: a session that cannot be
    // recorded does not start (the operator asked for a recording).
    let recorder = match record {
        Some(dir) => {
            let info = crate::record::SessionInfo::new("console", config, &link_name);
            let path = dir.join(crate::record::file_name("session", info.started_unix_s));
            Some(super::SessionRecorder::new(
                crate::record::Recorder::create(&path, &info)?,
            ))
        }
        None => None,
    };
    install_panic_hook(config.control_period_s());

    let (tx, rx) = mpsc::sync_channel(QUEUE);
    let mailbox = Arc::new(Mailbox::default());
    let latch = StopLatch::new();
    let (wake, boxed) = (tx.clone(), mailbox.clone());
    let deliver = move |r| {
        if boxed.put(r) {
            return !matches!(
                wake.try_send(UiEvent::Wake),
                Err(TrySendError::Disconnected(_))
            );
        }
        true
    };
    // The bedside console's control loop in this process, or a robot
    // node's behind the same seam.
    // A real robot in this process may hold an instrument whose depth
    // nobody told this console (a node keeps its own).
    let serial = matches!(choice, LinkChoice::Serial { .. });
    let control: Box<dyn ControlSeam> = match (control, choice) {
        (Some(control), _) => {
            Box::new(ControlThread::spawn(control, clock, latch.clone(), deliver))
        }
        (None, LinkChoice::Remote(opts)) => Box::new(crate::remote::RemoteSeam::connect(
            &opts,
            clock,
            latch.clone(),
            deliver,
        )?),
        (None, _) => return Err("no robot to drive".into()),
    };
    if let Err(e) = spawn_signal_thread(mailbox.clone(), tx.clone(), latch.clone()) {
        control.shutdown();
        return Err(format!("cannot handle signals: {e}"));
    }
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
        let pads = tx.clone();
        let estop = config
            .pad_mapping()
            .map(|m| m.estop)
            .unwrap_or(crate::input::pad::PadButton::East);
        super::gamepad::spawn(
            move |msg| pads.send(UiEvent::Msg(msg)).is_ok(),
            estop,
            latch.clone(),
        );
    }
    spawn_input_thread(tx, keymap.clone(), latch.clone(), clock);
    let mut model = Model::new(config, keymap, mode, Theme::from_env(), link_name);
    if serial {
        model.ask_inserted_length_at_start();
    }
    if let Ok((cols, rows)) = terminal::size() {
        model.update(Msg::Input(Input::Size { cols, rows }), clock.now_s());
    }
    let mut rt = TerminalRuntime {
        recorder,
        clock,
        rx,
        mailbox,
        latch,
        estops_delivered: 0,
        control: Some(control),
        ui_tick: Duration::from_millis(20),
        next_tick: Instant::now(),
        native,
        own_cont_until: None,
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
        signal: model.ended_by.map(|s| (s, model.ended_in_exchange)),
        grips: r.and_then(|r| r.telemetry.as_ref()).map(|t| {
            use crate::robot::CartId;
            (
                t.carts[CartId::A].grip.label(),
                t.carts[CartId::B].grip.label(),
            )
        }),
    })
}
