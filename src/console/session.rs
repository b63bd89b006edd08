//! The console's session on the recording: what the event loop hands the
//! recorder (each message, the model after it, the command that followed),
//! written on the topics the recording declares.

use super::model::{Model, Msg};
use crate::control::OperatorCommand;
use crate::input::pad::PadEvent;
use crate::record::{
    CommandBody, EventBody, InputBody, ModeBody, PadBody, Recorder, TextBody, Topic,
};

/// Writes a console session to its recording: what the event loop hands it: the message, the model
/// after it, and the command that followed.
pub struct SessionRecorder {
    pub recorder: Recorder,
    last_command: Option<OperatorCommand>,
    last_mode: Option<&'static str>,
    log_seen: u64,
    trial_seen: usize,
}

impl SessionRecorder {
    pub fn new(recorder: Recorder) -> Self {
        SessionRecorder {
            recorder,
            last_command: None,
            last_mode: None,
            log_seen: 0,
            trial_seen: 0,
        }
    }

    pub fn observe(&mut self, now_s: f64, msg: &Msg, model: &Model, command: &OperatorCommand) {
        let r = &mut self.recorder;
        match msg {
            Msg::Control(report) => r.write_report(report),
            Msg::Input(input) => r.write(Topic::Input, now_s, &InputBody { input }),
            Msg::Pad(event) => {
                // Heartbeats only say the pad thread lives.
                if *event != PadEvent::Heartbeat {
                    r.write(Topic::Pad, now_s, &PadBody { event })
                }
            }
            Msg::PadUnavailable(_) | Msg::RecordingProblem(_) | Msg::Tick => {}
        }
        // The command's issue time changes every update; record changes of
        // what it asks.
        let changed = self.last_command.is_none_or(|c| {
            OperatorCommand {
                issued_s: command.issued_s,
                ..c
            } != *command
        });
        if changed {
            r.write(Topic::Command, now_s, &CommandBody { command });
            self.last_command = Some(*command);
        }
        let mode = model.mode().label();
        if self.last_mode != Some(mode) {
            r.write(Topic::Mode, now_s, &ModeBody { mode });
            self.last_mode = Some(mode);
        }
        let new = (model.log.total() - self.log_seen).min(model.log.len() as u64) as usize;
        for e in model.log.iter().skip(model.log.len() - new) {
            r.write(
                Topic::Log,
                e.time_s,
                &TextBody {
                    severity: &e.severity,
                    text: &e.text,
                },
            );
        }
        self.log_seen = model.log.total();
        for e in &model.trials.events[self.trial_seen..] {
            r.write(Topic::Trial, e.time_s, &EventBody { event: e });
        }
        self.trial_seen = model.trials.events.len();
    }
}
