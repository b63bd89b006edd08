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
    /// Nothing left: end the loop (scripts end; real consoles quit).
    End,
}

/// Where events come from and where operator commands go.
pub trait Runtime {
    fn now_s(&self) -> f64;
    /// Blocks until the next event.
    fn next_event(&mut self) -> AppEvent;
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

/// Runs the console until it quits or the runtime ends. Renders only when
/// the model changed, at most `max_fps` times a second, and a last time on
/// the way out.
pub fn run<B: Backend>(
    terminal: &mut Terminal<B>,
    model: &mut Model,
    rt: &mut impl Runtime,
) -> Result<(), B::Error> {
    let min_frame_s = 1.0 / model.settings.max_fps;
    let mut last_draw = f64::NEG_INFINITY;
    loop {
        let event = rt.next_event();
        let now = rt.now_s();
        match event {
            AppEvent::End => break,
            AppEvent::Msg(msg) => {
                let is_input = matches!(msg, Msg::Input(_) | Msg::Pad(_));
                let copy = rt.observing().then(|| msg.clone());
                model.update(msg, now);
                let command = model.command(now);
                if let Some(msg) = copy {
                    rt.observe(now, &msg, model, &command);
                }
                rt.send(command);
                // Input is drawn at once; the rest at the frame cap.
                if model.dirty && (is_input || now - last_draw >= min_frame_s) {
                    terminal.draw(|f| f.render_widget(&*model, f.area()))?;
                    model.dirty = false;
                    last_draw = now;
                }
            }
        }
        if model.quit_done {
            break;
        }
    }
    terminal.draw(|f| f.render_widget(&*model, f.area()))?;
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
    pub recorder: Option<crate::record::SessionRecorder>,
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
        }
    }

    /// Queues an input at virtual time `at_s` (in order).
    pub fn input(&mut self, at_s: f64, input: super::model::Input) -> &mut Self {
        self.message(at_s, Msg::Input(input))
    }

    /// Queues a gamepad event at virtual time `at_s` (in order).
    pub fn pad(&mut self, at_s: f64, event: super::pad::PadEvent) -> &mut Self {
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
        let next_input = self.script.front().map_or(f64::INFINITY, |&(t, _)| t);
        let t = next_input.min(self.next_control_s).min(self.next_tick_s);
        if t > self.end_s {
            return AppEvent::End;
        }
        self.now_s = t;
        if next_input <= t {
            let (_, msg) = self.script.pop_front().expect("an input is due");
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

    fn send(&mut self, command: OperatorCommand) {
        if self.keep_sent && command != self.command {
            self.sent.push((self.now_s, command));
        }
        self.command = command;
    }
}
