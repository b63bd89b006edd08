//! A recording played back on the console screen: the recorded messages
//! (control reports, keys, gamepad events) go through a fresh model in
//! their recorded order and times, so the screen shows what the operator
//! saw. No robot is driven: the commands the model produces go nowhere.
//! Pause, speed and seek; seeking back restarts from the nearest checkpoint
//! (a copy of the model taken every few seconds of playback, with the
//! place in the file to read on from).

use super::model::{Model, Msg};
use super::theme::Theme;
use crate::record::{Entry, Recording, SessionInfo, Stamp, Stream, StreamPosition};
use crossterm::event::KeyCode;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Paragraph, Widget};
use std::path::Path;

const CHECKPOINT_EVERY_S: f64 = 5.0;
/// Checkpoints kept at most: past this every other one goes and the
/// spacing doubles, so a replay of any length holds at most this many
/// copies of the model (and seeking back replays at most one spacing).
const MAX_CHECKPOINTS: usize = 64;
const UI_TICK_S: f64 = 0.02;
pub const SPEEDS: [f64; 10] = [0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];
pub const SEEK_S: f64 = 5.0;
/// Messages and ticks played per screen frame while seeking (some tens of
/// milliseconds in a release build).
const STEP_BUDGET: usize = 10_000;

/// A place in a source to play on from.
#[derive(Clone, Copy, Debug)]
pub enum Mark {
    Index(usize),
    Stream(StreamPosition),
}

/// Where a replay's messages come from: a recording read as a stream from
/// its file, or one held in memory.
pub trait Source {
    /// The next message to play, with its console time.
    fn next(&mut self) -> Option<(f64, Msg)>;
    /// Where the source is now.
    fn mark(&self) -> Mark;
    /// Plays on from a mark this source gave.
    fn rewind(&mut self, mark: Mark) -> Result<(), String>;
    /// Why the messages ended early, once they did.
    fn damage(&self) -> Option<String>;
}

/// The messages a replay plays (control reports, keys, gamepad events).
fn playable(stamp: Stamp) -> Option<(f64, Msg)> {
    let msg = match stamp.entry {
        Entry::Control(r) => Msg::Control(r),
        Entry::Input(i) => Msg::Input(i),
        Entry::Pad(p) => Msg::Pad(p),
        _ => return None,
    };
    Some((stamp.time_s, msg))
}

/// A recording held in memory.
struct InMemory {
    messages: Vec<(f64, Msg)>,
    at: usize,
    damage: Option<String>,
}

impl Source for InMemory {
    fn next(&mut self) -> Option<(f64, Msg)> {
        let m = self.messages.get(self.at).cloned();
        self.at += usize::from(m.is_some());
        m
    }
    fn mark(&self) -> Mark {
        Mark::Index(self.at)
    }
    fn rewind(&mut self, mark: Mark) -> Result<(), String> {
        match mark {
            Mark::Index(i) => {
                self.at = i.min(self.messages.len());
                Ok(())
            }
            Mark::Stream(_) => Err("not a mark of this recording".into()),
        }
    }
    fn damage(&self) -> Option<String> {
        self.damage.clone()
    }
}

/// A recording read from its file as it plays: one chunk in memory.
struct FromFile(Stream);

impl Source for FromFile {
    fn next(&mut self) -> Option<(f64, Msg)> {
        self.0.by_ref().find_map(playable)
    }
    fn mark(&self) -> Mark {
        Mark::Stream(self.0.position())
    }
    fn rewind(&mut self, mark: Mark) -> Result<(), String> {
        match mark {
            Mark::Stream(p) => self.0.seek(p),
            Mark::Index(_) => Err("not a mark of this recording".into()),
        }
    }
    fn damage(&self) -> Option<String> {
        self.0.damage()
    }
}

struct Checkpoint {
    time_s: f64,
    mark: Mark,
    next_tick_s: f64,
    played_s: f64,
    played: usize,
    model: Model,
}

pub struct Replay {
    source: Box<dyn Source>,
    /// The next message, read ahead, and the mark from before it.
    ahead: Option<(Mark, Option<(f64, Msg)>)>,
    start: Mark,
    fresh: Model,
    pub model: Model,
    next_tick_s: f64,
    /// Time of the last message played.
    played_s: f64,
    /// Messages played since the start of the recording.
    pub played: usize,
    /// Playback position, console time of the recording.
    pub time_s: f64,
    pub end_s: f64,
    pub speed: f64,
    pub paused: bool,
    checkpoints: Vec<Checkpoint>,
    checkpoint_every_s: f64,
    /// A seek under way, to this time.
    pub seeking: Option<f64>,
    pub damage: Option<String>,
    pub name: String,
}

impl Replay {
    /// A recording held in memory.
    pub fn new(rec: &Recording) -> Result<Replay, String> {
        let messages: Vec<(f64, Msg)> = rec.entries.iter().cloned().filter_map(playable).collect();
        let end_s = messages.last().map_or(0.0, |m| m.0);
        let source = InMemory {
            messages,
            at: 0,
            damage: rec.damage.clone(),
        };
        Replay::with(
            &rec.session,
            &rec.path,
            Box::new(source),
            end_s,
            rec.damage.clone(),
        )
    }

    /// A recording read from its file as it plays, in bounded memory: one
    /// chunk of the file and at most `MAX_CHECKPOINTS` copies of the model.
    /// The end is found first without reading the messages (from the
    /// summary of a closed file, else its chunks' headers).
    pub fn open(path: &Path) -> Result<Replay, String> {
        let mut stream = Stream::open(path)?;
        let session = stream.session.clone();
        let (end_s, closed) = stream.extent();
        let damage = (!closed).then(|| {
            format!(
                "{} was not closed (the console was killed, or the disk filled): it plays to its last whole chunk",
                path.display()
            )
        });
        Replay::with(&session, path, Box::new(FromFile(stream)), end_s, damage)
    }

    fn with(
        session: &SessionInfo,
        path: &Path,
        source: Box<dyn Source>,
        end_s: f64,
        damage: Option<String>,
    ) -> Result<Replay, String> {
        let config = session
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
            format!("REPLAY {}", session.link),
        );
        fresh.dirty = true;
        let name = path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        Ok(Replay {
            model: fresh.clone(),
            fresh,
            start: source.mark(),
            source,
            ahead: None,
            next_tick_s: 0.0,
            played_s: 0.0,
            played: 0,
            time_s: 0.0,
            end_s,
            speed: 1.0,
            paused: false,
            checkpoints: Vec::new(),
            checkpoint_every_s: CHECKPOINT_EVERY_S,
            seeking: None,
            damage,
            name,
        })
    }

    /// The time of the next message (read ahead).
    fn next_message_s(&mut self) -> f64 {
        if self.ahead.is_none() {
            let mark = self.source.mark();
            let next = self.source.next();
            if next.is_none() {
                // The messages end here (early if the file is damaged): the
                // end is the last message played, as found.
                if let Some(d) = self.source.damage() {
                    self.damage = Some(d);
                }
                self.end_s = self.played_s;
            }
            self.ahead = Some((mark, next));
        }
        match &self.ahead {
            Some((_, Some((t, _)))) => *t,
            _ => f64::INFINITY,
        }
    }

    /// Where the source stands as far as played: before the message read
    /// ahead.
    fn played_mark(&self) -> Mark {
        match &self.ahead {
            Some((mark, _)) => *mark,
            None => self.source.mark(),
        }
    }

    /// Plays every message up to `t`, with the UI ticks the console had,
    /// but at most `budget` of them (messages and ticks); true once at `t`.
    fn advance_to(&mut self, t: f64, budget: usize) -> bool {
        let t = t.min(self.end_s);
        let mut steps = 0;
        loop {
            if steps >= budget {
                self.time_s = self.played_s.max(self.time_s);
                self.model.dirty = true;
                return false;
            }
            steps += 1;
            let next_msg = self.next_message_s();
            let next = next_msg.min(self.next_tick_s);
            if next > t.min(self.end_s) {
                break;
            }
            if next_msg <= self.next_tick_s {
                if let Some((_, Some((time_s, msg)))) = self.ahead.take() {
                    self.model.update(msg, time_s);
                    self.played_s = time_s;
                    self.played += 1;
                }
            } else {
                self.model.update(Msg::Tick, self.next_tick_s);
                self.next_tick_s += UI_TICK_S;
            }
            // A recorded quit ends the session, not the replay.
            self.model.quit_done = false;
            let due = self
                .checkpoints
                .last()
                .map_or(self.checkpoint_every_s, |c| {
                    c.time_s + self.checkpoint_every_s
                });
            if next >= due {
                self.checkpoint(next);
            }
        }
        self.time_s = t.min(self.end_s);
        self.model.dirty = true;
        true
    }

    fn checkpoint(&mut self, time_s: f64) {
        self.checkpoints.push(Checkpoint {
            time_s,
            mark: self.played_mark(),
            next_tick_s: self.next_tick_s,
            played_s: self.played_s,
            played: self.played,
            model: self.model.clone(),
        });
        if self.checkpoints.len() > MAX_CHECKPOINTS {
            let mut i = 0;
            self.checkpoints.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            self.checkpoint_every_s *= 2.0;
        }
    }

    /// Moves the playback to `t` (clamped to the recording) at once.
    pub fn seek(&mut self, t: f64) {
        self.seek_toward(t, usize::MAX);
    }

    /// Moves the playback toward `t`, playing at most `budget` messages
    /// and ticks; the rest of the way is played by `elapse`, so that a
    /// long seek (an hour of recording takes seconds) never holds up the
    /// screen or the keys.
    fn seek_toward(&mut self, t: f64, budget: usize) {
        let t = t.clamp(0.0, self.end_s);
        if t < self.time_s {
            let back = self.checkpoints.iter().rposition(|c| c.time_s <= t);
            self.checkpoints.truncate(back.map_or(0, |i| i + 1));
            let (mark, tick, played_s, played, model) = match back.map(|i| &self.checkpoints[i]) {
                Some(c) => (c.mark, c.next_tick_s, c.played_s, c.played, c.model.clone()),
                None => (self.start, 0.0, 0.0, 0, self.fresh.clone()),
            };
            if let Err(e) = self.source.rewind(mark) {
                // The file changed or went away under the replay: it ends
                // where it is, and says why.
                self.damage = Some(e);
                self.end_s = self.time_s;
                return;
            }
            self.ahead = None;
            self.next_tick_s = tick;
            self.played_s = played_s;
            self.played = played;
            self.model = model;
        }
        self.seeking = (!self.advance_to(t, budget)).then_some(t);
    }

    /// Wall time passed: playback moves on at its speed unless paused.
    pub fn elapse(&mut self, wall_s: f64) {
        if let Some(t) = self.seeking {
            self.seek_toward(t, STEP_BUDGET);
        } else if !self.paused && self.time_s < self.end_s {
            self.advance_to(self.time_s + wall_s * self.speed, usize::MAX);
        }
    }

    /// A key; true to quit.
    pub fn key(&mut self, code: KeyCode) -> bool {
        // Seeks add up while one is under way.
        let at = self.seeking.unwrap_or(self.time_s);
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
            KeyCode::Right => self.seek_toward(at + SEEK_S, STEP_BUDGET),
            KeyCode::Left => self.seek_toward(at - SEEK_S, STEP_BUDGET),
            KeyCode::PageDown => self.seek_toward(at + 60.0, STEP_BUDGET),
            KeyCode::PageUp => self.seek_toward(at - 60.0, STEP_BUDGET),
            KeyCode::Home => self.seek_toward(0.0, STEP_BUDGET),
            KeyCode::End => self.seek_toward(self.end_s, STEP_BUDGET),
            _ => {}
        }
        self.model.dirty = true;
        false
    }

    pub fn status(&self) -> String {
        let seeking = self.seeking.map(|t| format!("SEEKING to {t:.1} s"));
        let state = if let Some(s) = &seeking {
            s.as_str()
        } else if self.time_s >= self.end_s {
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
    let mut replay = Replay::open(path)?;
    if let Some(d) = &replay.damage {
        eprintln!("roboevi: warning: {d}");
    }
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
            // A seek under way goes on at once, a frame's work at a time.
            let wait = if replay.seeking.is_some() {
                Duration::ZERO
            } else {
                frame
            };
            if event::poll(wait).map_err(|e| format!("terminal error: {e}"))? {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::control::{ControlLoop, OperatorCommand};
    use crate::record::{Entry, SessionInfo, Stamp};

    /// A recording of `seconds` with one control report a second.
    fn sparse(seconds: usize) -> Recording {
        let config = Config::default();
        let mut c = ControlLoop::new(&config, Box::new(crate::link::SimLink::new(&config)));
        let entries = (0..seconds)
            .map(|i| {
                let t = i as f64 + 0.5;
                let mut r = c.tick(t, &OperatorCommand::halt(t));
                r.handovers = i as u64;
                Stamp {
                    time_s: t,
                    entry: Entry::Control(Box::new(r)),
                }
            })
            .collect();
        Recording {
            path: "sparse.mcap".into(),
            session: SessionInfo::new("console", &config, "SIM"),
            entries,
            damage: None,
        }
    }

    /// However long the recording, at most `MAX_CHECKPOINTS` copies of the
    /// model are kept, and seeking back through the thinned ones lands
    /// where seeking straight there from the start does.
    #[test]
    fn checkpoints_stay_bounded_and_seeking_back_lands_alike() {
        let rec = sparse(1500);
        let mut replay = Replay::new(&rec).unwrap();
        replay.seek(f64::INFINITY);
        assert_eq!(replay.played, 1500);
        assert!(
            replay.checkpoints.len() <= MAX_CHECKPOINTS,
            "{}",
            replay.checkpoints.len()
        );
        // 1500 s at 5 s each would be 300: thinned twice at least.
        assert!(
            replay.checkpoint_every_s >= 20.0,
            "{}",
            replay.checkpoint_every_s
        );
        for t in [1400.2, 700.0, 3.0, 1499.9, 20.5, 999.0] {
            replay.seek(t);
            let mut straight = Replay::new(&rec).unwrap();
            straight.seek(t);
            assert_eq!(replay.played, straight.played, "at {t}");
            assert_eq!(replay.played, (t + 0.5).floor() as usize, "at {t}");
            assert_eq!(replay.model.report, straight.model.report, "at {t}");
        }
    }
}
