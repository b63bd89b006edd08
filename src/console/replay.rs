//! A recording played back on the console screen: the recorded messages
//! (control reports, keys, gamepad events) go through a fresh model in
//! their recorded order and times, so the screen shows what the operator
//! saw. No robot is driven: the commands the model produces go nowhere.
//! Pause, speed and seek; seeking back restarts from the nearest checkpoint
//! (a copy of the model taken every few seconds of playback).

use super::model::{Model, Msg};
use super::theme::Theme;
use crate::record::{Entry, Recording};
use crossterm::event::KeyCode;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Paragraph, Widget};
use std::path::Path;

const CHECKPOINT_EVERY_S: f64 = 5.0;
const UI_TICK_S: f64 = 0.02;
pub const SPEEDS: [f64; 10] = [0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];
pub const SEEK_S: f64 = 5.0;

pub struct Replay {
    messages: Vec<(f64, Msg)>,
    fresh: Model,
    pub model: Model,
    /// Next message to play.
    cursor: usize,
    next_tick_s: f64,
    /// Playback position, console time of the recording.
    pub time_s: f64,
    pub end_s: f64,
    pub speed: f64,
    pub paused: bool,
    checkpoints: Vec<(f64, usize, f64, Model)>,
    pub damage: Option<String>,
    pub name: String,
}

impl Replay {
    pub fn new(rec: &Recording) -> Result<Replay, String> {
        let config = rec
            .session
            .config()
            .map_err(|e| format!("the recording's configuration does not load: {e}"))?;
        let keymap = config.keymap().map_err(|p| p.join("; "))?;
        let mode = super::jog::ReleaseMode::RepeatTimeout {
            timeout_s: config.console.repeat_timeout_ms / 1000.0,
        };
        let mut fresh = Model::new(
            &config,
            keymap,
            mode,
            Theme::from_env(),
            format!("REPLAY {}", rec.session.link),
        );
        fresh.dirty = true;
        let messages: Vec<(f64, Msg)> = rec
            .entries
            .iter()
            .filter_map(|e| {
                let msg = match &e.entry {
                    Entry::Control(r) => Msg::Control(r.clone()),
                    Entry::Input(i) => Msg::Input(*i),
                    Entry::Pad(p) => Msg::Pad(p.clone()),
                    _ => return None,
                };
                Some((e.time_s, msg))
            })
            .collect();
        let end_s = messages.last().map_or(0.0, |m| m.0);
        let name = rec
            .path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        Ok(Replay {
            model: fresh.clone(),
            fresh,
            messages,
            cursor: 0,
            next_tick_s: 0.0,
            time_s: 0.0,
            end_s,
            speed: 1.0,
            paused: false,
            checkpoints: Vec::new(),
            damage: rec.damage.clone(),
            name,
        })
    }

    pub fn load(path: &Path) -> Result<Replay, String> {
        Replay::new(&Recording::read(path)?)
    }

    /// Plays every message up to `t`, with the UI ticks the console had.
    fn advance_to(&mut self, t: f64) {
        let t = t.min(self.end_s);
        loop {
            let next_msg = self
                .messages
                .get(self.cursor)
                .map_or(f64::INFINITY, |m| m.0);
            let next = next_msg.min(self.next_tick_s);
            if next > t {
                break;
            }
            if next_msg <= self.next_tick_s {
                let msg = self.messages[self.cursor].1.clone();
                self.cursor += 1;
                self.model.update(msg, next_msg);
            } else {
                self.model.update(Msg::Tick, self.next_tick_s);
                self.next_tick_s += UI_TICK_S;
            }
            // A recorded quit ends the session, not the replay.
            self.model.quit_done = false;
            let due = self
                .checkpoints
                .last()
                .map_or(CHECKPOINT_EVERY_S, |c| c.0 + CHECKPOINT_EVERY_S);
            if next >= due {
                self.checkpoints
                    .push((next, self.cursor, self.next_tick_s, self.model.clone()));
            }
        }
        self.time_s = t;
        self.model.dirty = true;
    }

    /// Moves the playback to `t` (clamped to the recording).
    pub fn seek(&mut self, t: f64) {
        let t = t.clamp(0.0, self.end_s);
        if t < self.time_s {
            match self.checkpoints.iter().rposition(|c| c.0 <= t) {
                Some(i) => {
                    let (_, cursor, tick, model) = self.checkpoints[i].clone();
                    self.checkpoints.truncate(i + 1);
                    self.cursor = cursor;
                    self.next_tick_s = tick;
                    self.model = model;
                }
                None => {
                    self.checkpoints.clear();
                    self.cursor = 0;
                    self.next_tick_s = 0.0;
                    self.model = self.fresh.clone();
                }
            }
        }
        self.advance_to(t);
    }

    /// Wall time passed: playback moves on at its speed unless paused.
    pub fn elapse(&mut self, wall_s: f64) {
        if !self.paused && self.time_s < self.end_s {
            self.advance_to(self.time_s + wall_s * self.speed);
        }
    }

    /// A key; true to quit.
    pub fn key(&mut self, code: KeyCode) -> bool {
        let i = SPEEDS
            .iter()
            .position(|&s| s >= self.speed - 1e-9)
            .unwrap_or(SPEEDS.len() - 1);
        match code {
            KeyCode::Char('q') | KeyCode::Esc => return true,
            KeyCode::Char(' ') => {
                if self.time_s >= self.end_s {
                    self.seek(0.0);
                    self.paused = false;
                } else {
                    self.paused = !self.paused;
                }
            }
            KeyCode::Char('+') | KeyCode::Char('=') | KeyCode::Up => {
                self.speed = SPEEDS[(i + 1).min(SPEEDS.len() - 1)]
            }
            KeyCode::Char('-') | KeyCode::Down => self.speed = SPEEDS[i.saturating_sub(1)],
            KeyCode::Right => self.seek(self.time_s + SEEK_S),
            KeyCode::Left => self.seek(self.time_s - SEEK_S),
            KeyCode::PageDown => self.seek(self.time_s + 60.0),
            KeyCode::PageUp => self.seek(self.time_s - 60.0),
            KeyCode::Home => self.seek(0.0),
            KeyCode::End => self.seek(self.end_s),
            _ => {}
        }
        self.model.dirty = true;
        false
    }

    pub fn status(&self) -> String {
        let state = if self.time_s >= self.end_s {
            "END (Space plays again)"
        } else if self.paused {
            "PAUSED"
        } else {
            "PLAYING"
        };
        // A damaged file plays up to the damage; the line says so.
        let damaged = if self.damage.is_some() {
            " (damaged: read up to here)"
        } else {
            ""
        };
        format!(
            " REPLAY {} {:.1} / {:.1} s{damaged} x{} {state} | Space pause, +/- speed, Left/Right 5 s, PgUp/PgDn 60 s, Home/End, q quit ",
            self.name, self.time_s, self.end_s, self.speed
        )
    }
}

impl Widget for &Replay {
    fn render(self, area: Rect, buf: &mut Buffer) {
        (&self.model).render(area, buf);
        if area.height < 2 {
            return;
        }
        // The footer's line: what is playing and the keys of the replay.
        let line = Rect {
            y: area.bottom() - 1,
            height: 1,
            ..area
        };
        for x in line.left()..line.right() {
            buf[(x, line.y)].reset();
        }
        let style: Style = self.model.theme.alarm();
        Paragraph::new(Line::from(Span::styled(self.status(), style))).render(line, buf);
    }
}

/// The replay in the real terminal.
pub fn run_terminal(path: &Path, speed: f64) -> Result<(), String> {
    use crossterm::event::{self, Event, KeyEventKind};
    use std::io::IsTerminal;
    use std::time::{Duration, Instant};
    let rec = Recording::read(path)?;
    if let Some(d) = &rec.damage {
        eprintln!("roboevi: warning: {d}");
    }
    let mut replay = Replay::new(&rec)?;
    replay.speed = speed.clamp(SPEEDS[0], SPEEDS[SPEEDS.len() - 1]);
    if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
        return Err(
            "replay needs a terminal on stdin and stdout; for the data use `roboevi export`".into(),
        );
    }
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        super::terminal::restore_terminal();
        previous(info);
    }));
    let mut terminal = super::terminal::set_up_terminal(false)
        .map_err(|e| format!("cannot set up the terminal: {e}"))?;
    let frame = Duration::from_millis(33);
    let mut last = Instant::now();
    let result = (|| -> Result<(), String> {
        loop {
            if replay.model.dirty {
                terminal
                    .draw(|f| f.render_widget(&replay, f.area()))
                    .map_err(|e| format!("terminal error: {e}"))?;
                replay.model.dirty = false;
            }
            if event::poll(frame).map_err(|e| format!("terminal error: {e}"))? {
                if let Event::Key(k) = event::read().map_err(|e| format!("terminal error: {e}"))? {
                    let ctrl_c = k.code == KeyCode::Char('c')
                        && k.modifiers.contains(event::KeyModifiers::CONTROL);
                    if k.kind != KeyEventKind::Release && (ctrl_c || replay.key(k.code)) {
                        return Ok(());
                    }
                } else {
                    replay.model.dirty = true;
                }
            }
            let now = Instant::now();
            replay.elapse((now - last).as_secs_f64());
            last = now;
        }
    })();
    super::terminal::restore_terminal();
    result
}
