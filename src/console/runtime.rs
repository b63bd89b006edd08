//! The console's event loop, generic over the ratatui `Backend` and over
//! where events come from: the terminal and the control thread in real use,
//! a script with a virtual clock in tests.

use super::model::{Model, Msg};
use crate::control::{ControlLoop, OperatorCommand};
use ratatui::Terminal;
use ratatui::backend::Backend;

/// What the event loop waits for.
pub enum AppEvent {
    Msg(Msg),
    /// Operator input, stamped with the console time at which it was read
    /// from its device: motion input that waited too long is dropped.
    Read {
        at_s: f64,
        msg: Msg,
    },
    /// Nothing left: end the loop (scripts end; real consoles quit).
    End,
}

/// At most this many events are taken in before the command is sent and
/// the screen drawn, however many are queued.
const MAX_BATCH: usize = 4096;

/// Where events come from and where operator commands go.
pub trait Runtime {
    fn now_s(&self) -> f64;
    /// Blocks until the next event.
    fn next_event(&mut self) -> AppEvent;
    /// The next event if one is already waiting: the loop takes in all that
    /// is queued (an E-STOP among it included) before it commands anything.
    fn poll_event(&mut self) -> Option<AppEvent> {
        None
    }
    /// Stops the process until it is continued (job control), with the
    /// terminal given back to the shell meanwhile and taken again after.
    fn suspend(&mut self) {}
    /// Takes the terminal's modes again (after the process was stopped and
    /// continued by someone else).
    fn reenter(&mut self) {}
    /// The operator command in force from now on.
    fn send(&mut self, command: OperatorCommand);
    /// Whether `observe` wants to see the messages (a recorder).
    fn observing(&self) -> bool {
        false
    }
    /// Sees each message after the model took it, with the command that
    /// followed.
    fn observe(&mut self, _now_s: f64, _msg: &Msg, _model: &Model, _command: &OperatorCommand) {}
}

/// Runs the console until it quits or the runtime ends. Takes in every
/// event already queued, then sends one command and renders, only when the
/// model changed, at most `max_fps` times a second, and a last time on the
/// way out.
pub fn run<B: Backend>(
    terminal: &mut Terminal<B>,
    model: &mut Model,
    rt: &mut impl Runtime,
) -> Result<(), B::Error> {
    let min_frame_s = 1.0 / model.settings.max_fps;
    let mut last_draw = f64::NEG_INFINITY;
    'outer: loop {
        let mut next = Some(rt.next_event());
        let mut now = rt.now_s();
        let mut is_input = false;
        let mut taken = 0;
        while let Some(event) = next.take() {
            now = rt.now_s();
            // Input counts from when it was read: a key repeat's deadline
            // runs from its arrival, however long the console took to see it.
            let (msg, at) = match event {
                AppEvent::End => break 'outer,
                AppEvent::Msg(msg) => (msg, now),
                AppEvent::Read { at_s, msg } => {
                    if model.stale_input(&msg, now - at_s) {
                        model.input_dropped(now);
                        continue;
                    }
                    (msg, at_s.min(now))
                }
            };
            is_input |= matches!(msg, Msg::Input(_) | Msg::Pad(_));
            let copy = rt.observing().then(|| msg.clone());
            model.update(msg, at);
            if let Some(msg) = copy {
                let command = model.command(now);
                rt.observe(now, &msg, model, &command);
            }
            taken += 1;
            if taken < MAX_BATCH && !model.quit_done {
                next = rt.poll_event();
            }
        }
        rt.send(model.command(now));
        if model.take_suspend(now) {
            // Drawn first, so that the screen says why, then the terminal
            // goes back to the shell until the process is continued.
            terminal.draw(|f| f.render_widget(&*model, f.area()))?;
            rt.suspend();
            repaint_all(terminal)?;
            let now = rt.now_s();
            model.update(
                Msg::Input(crate::input::Input::Signal(crate::input::Signal::Cont)),
                now,
            );
            rt.send(model.command(now));
            is_input = true;
        } else if model.take_reenter() {
            rt.reenter();
            repaint_all(terminal)?;
            is_input = true;
        }
        // Input is drawn at once; the rest at the frame cap.
        if model.dirty && (is_input || now - last_draw >= min_frame_s) {
            terminal.draw(|f| f.render_widget(&*model, f.area()))?;
            model.dirty = false;
            last_draw = now;
        }
        if model.quit_done {
            break;
        }
    }
    terminal.draw(|f| f.render_widget(&*model, f.area()))?;
    Ok(())
}

/// Makes the next draw write every cell: after the process was stopped the
/// screen shows whatever the shell left there, not the last frame. (Not
/// `Terminal::clear`, which asks the terminal for the cursor position: the
/// input thread owns the terminal's input.)
fn repaint_all<B: Backend>(terminal: &mut Terminal<B>) -> Result<(), B::Error> {
    terminal.draw(|f| {
        let area = f.area();
        let buf = f.buffer_mut();
        for y in area.top()..area.bottom() {
            for x in area.left()..area.right() {
                if let Some(cell) = buf.cell_mut((x, y)) {
                    // A style no frame of the console ever uses: the next
                    // frame differs in every cell.
                    cell.set_symbol(" ").set_style(
                        ratatui::style::Style::new()
                            .bg(ratatui::style::Color::Indexed(53))
                            .add_modifier(ratatui::style::Modifier::SLOW_BLINK),
                    );
                }
            }
        }
    })?;
    Ok(())
}

/// A scripted runtime: input at given times, the control loop stepped inline
/// at its period, UI ticks every `ui_tick_s`, all in virtual time. The same
/// console runs deterministically in tests, snapshots and benchmarks.
pub struct Harness {
    pub control: ControlLoop,
    now_s: f64,
    next_control_s: f64,
    next_tick_s: f64,
    ui_tick_s: f64,
    script: std::collections::VecDeque<(f64, Msg)>,
    end_s: f64,
    command: OperatorCommand,
    /// Times at which each command was sent, with the command.
    pub sent: Vec<(f64, OperatorCommand)>,
    pub keep_sent: bool,
    /// Records the session as the terminal console does.
    pub recorder: Option<super::SessionRecorder>,
    /// (taken-in time, read time) of inputs queued with `input_read`.
    late: Vec<(f64, f64)>,
    /// Times at which the console suspended itself.
    pub suspended: Vec<f64>,
    /// (from, until): the control loop is not stepped in between (a control
    /// thread that was not scheduled, a machine that stalled).
    stalls: Vec<(f64, f64)>,
    /// (from, until): the console takes nothing in (blocked on a terminal
    /// that does not read); the control loop goes on, and afterwards the
    /// console sees its latest report only, as the terminal's mailbox does.
    freezes: Vec<(f64, f64)>,
    /// The latest report made while frozen.
    held_report: Option<crate::control::ControlReport>,
}

impl Harness {
    pub fn new(control: ControlLoop) -> Self {
        Harness {
            control,
            now_s: 0.0,
            next_control_s: 0.0,
            next_tick_s: 0.0,
            ui_tick_s: 0.02,
            script: Default::default(),
            end_s: 0.0,
            command: OperatorCommand::halt(0.0),
            sent: Vec::new(),
            keep_sent: false,
            recorder: None,
            late: Vec::new(),
            suspended: Vec::new(),
            stalls: Vec::new(),
            freezes: Vec::new(),
            held_report: None,
        }
    }

    /// Queues an input at virtual time `at_s` (in order).
    pub fn input(&mut self, at_s: f64, input: crate::input::Input) -> &mut Self {
        self.message(at_s, Msg::Input(input))
    }

    /// Queues an input read from its device at `read_s` but taken in only
    /// at `at_s` (a console that fell behind).
    pub fn input_read(&mut self, at_s: f64, read_s: f64, input: crate::input::Input) -> &mut Self {
        self.late.push((at_s, read_s));
        self.message(at_s, Msg::Input(input))
    }

    /// The console takes nothing in from `at_s` for `duration_s`.
    pub fn freeze(&mut self, at_s: f64, duration_s: f64) -> &mut Self {
        self.freezes.push((at_s, at_s + duration_s));
        self
    }

    /// The control loop takes no step from `at_s` for `duration_s`.
    pub fn stall(&mut self, at_s: f64, duration_s: f64) -> &mut Self {
        self.stalls.push((at_s, at_s + duration_s));
        self
    }

    /// Queues a gamepad event at virtual time `at_s` (in order).
    pub fn pad(&mut self, at_s: f64, event: crate::input::pad::PadEvent) -> &mut Self {
        self.message(at_s, Msg::Pad(event))
    }

    fn message(&mut self, at_s: f64, msg: Msg) -> &mut Self {
        // Keep the script in time order.
        let i = self
            .script
            .iter()
            .position(|(t, _)| *t > at_s)
            .unwrap_or(self.script.len());
        self.script.insert(i, (at_s, msg));
        self
    }

    /// The next `run` ends at virtual time `end_s`; inputs queued for later
    /// wait for a later run.
    pub fn until(&mut self, end_s: f64) -> &mut Self {
        self.end_s = end_s;
        self
    }
}

impl Runtime for Harness {
    fn now_s(&self) -> f64 {
        self.now_s
    }

    fn next_event(&mut self) -> AppEvent {
        loop {
            for &(from, until) in &self.stalls {
                if self.next_control_s >= from && self.next_control_s < until {
                    self.next_control_s = until;
                }
            }
            let next_input = self.script.front().map_or(f64::INFINITY, |&(t, _)| t);
            let t = next_input.min(self.next_control_s).min(self.next_tick_s);
            if t > self.end_s {
                return AppEvent::End;
            }
            self.now_s = t;
            let frozen = self
                .freezes
                .iter()
                .find(|&&(from, until)| t >= from && t < until)
                .copied();
            let Some((_, until)) = frozen else { break };
            // Only the control loop runs; input and ticks wait.
            if self.next_control_s <= t {
                self.next_control_s += self.control.period_s();
                let mut report = self.control.tick(t, &self.command);
                if let Some(older) = self.held_report.take() {
                    report.absorb(older);
                }
                self.held_report = Some(report);
            } else {
                self.next_tick_s = self.next_tick_s.max(until);
                if next_input <= t {
                    // Input read meanwhile waits too (in time order).
                    if let Some((_, msg)) = self.script.pop_front() {
                        self.message(until, msg);
                    }
                }
            }
        }
        let next_input = self.script.front().map_or(f64::INFINITY, |&(t, _)| t);
        let t = self.now_s;
        if let Some(report) = self.held_report.take() {
            return AppEvent::Msg(Msg::Control(Box::new(report)));
        }
        if next_input <= t {
            let (at_s, msg) = self.script.pop_front().expect("an input is due");
            if let Some(i) = self.late.iter().position(|&(a, _)| a == at_s) {
                let (_, read_s) = self.late.remove(i);
                return AppEvent::Read { at_s: read_s, msg };
            }
            return AppEvent::Msg(msg);
        }
        if self.next_control_s <= t {
            self.next_control_s += self.control.period_s();
            let report = self.control.tick(t, &self.command);
            return AppEvent::Msg(Msg::Control(Box::new(report)));
        }
        self.next_tick_s += self.ui_tick_s;
        AppEvent::Msg(Msg::Tick)
    }

    fn observing(&self) -> bool {
        self.recorder.is_some()
    }

    fn observe(&mut self, now_s: f64, msg: &Msg, model: &Model, command: &OperatorCommand) {
        if let Some(r) = &mut self.recorder {
            r.observe(now_s, msg, model, command);
        }
    }

    fn suspend(&mut self) {
        self.suspended.push(self.now_s);
    }

    fn send(&mut self, command: OperatorCommand) {
        if self.keep_sent && command != self.command {
            self.sent.push((self.now_s, command));
        }
        self.command = command;
    }
}
