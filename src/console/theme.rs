//! Styles. No state is told by colour alone: every state has its word, and
//! the monochrome theme (`NO_COLOR`) keeps the emphasis with bold, reversed
//! and underlined text.

use super::mode::Mode;
use crate::record::events::Severity;
use crate::robot::GripState;
use ratatui::style::{Color, Modifier, Style};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Theme {
    pub color: bool,
}

impl Theme {
    pub const COLOR: Theme = Theme { color: true };
    pub const MONO: Theme = Theme { color: false };

    /// Monochrome when `NO_COLOR` is set to anything but the empty string.
    pub fn from_env() -> Theme {
        match std::env::var_os("NO_COLOR") {
            Some(v) if !v.is_empty() => Theme::MONO,
            _ => Theme::COLOR,
        }
    }

    fn pick(&self, color: Style, mono: Style) -> Style {
        if self.color { color } else { mono }
    }

    pub fn mode(&self, mode: Mode) -> Style {
        let strong = Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED);
        match mode {
            Mode::EStop => self.pick(
                Style::new()
                    .fg(Color::White)
                    .bg(Color::Red)
                    .add_modifier(Modifier::BOLD),
                strong,
            ),
            Mode::Hold | Mode::Unreferenced | Mode::Waiting => self.pick(
                Style::new()
                    .fg(Color::Black)
                    .bg(Color::Yellow)
                    .add_modifier(Modifier::BOLD),
                strong,
            ),
            Mode::Run => self.pick(
                Style::new()
                    .fg(Color::Black)
                    .bg(Color::Green)
                    .add_modifier(Modifier::BOLD),
                strong,
            ),
            Mode::Exchange | Mode::Referencing => self.pick(
                Style::new()
                    .fg(Color::White)
                    .bg(Color::Magenta)
                    .add_modifier(Modifier::BOLD),
                strong,
            ),
            Mode::Ready => self.pick(
                Style::new()
                    .fg(Color::Black)
                    .bg(Color::Cyan)
                    .add_modifier(Modifier::BOLD),
                Style::new().add_modifier(Modifier::BOLD),
            ),
        }
    }

    pub fn leader(&self) -> Style {
        self.pick(
            Style::new()
                .fg(Color::Black)
                .bg(Color::LightCyan)
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED),
        )
    }

    pub fn follower(&self) -> Style {
        Style::new()
    }

    pub fn grip(&self, g: GripState) -> Style {
        match g {
            GripState::Clamped => self.pick(
                Style::new()
                    .fg(Color::LightGreen)
                    .add_modifier(Modifier::BOLD),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            GripState::Clamping | GripState::Releasing => self.pick(
                Style::new()
                    .fg(Color::Yellow)
                    .add_modifier(Modifier::UNDERLINED),
                Style::new().add_modifier(Modifier::UNDERLINED),
            ),
            GripState::Released => self.pick(Style::new().fg(Color::Gray), Style::new()),
        }
    }

    pub fn severity(&self, s: Severity) -> Style {
        match s {
            Severity::Info => Style::new(),
            Severity::Warning => self.pick(
                Style::new().fg(Color::Yellow),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Severity::Fault => self.pick(
                Style::new()
                    .fg(Color::LightRed)
                    .add_modifier(Modifier::BOLD),
                Style::new().add_modifier(Modifier::BOLD | Modifier::UNDERLINED),
            ),
        }
    }

    /// The warning that no gripper holds the instrument, or a fault count.
    pub fn alarm(&self) -> Style {
        self.pick(
            Style::new()
                .fg(Color::White)
                .bg(Color::Red)
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED),
        )
    }

    pub fn title(&self) -> Style {
        Style::new().add_modifier(Modifier::BOLD)
    }

    pub fn dim(&self) -> Style {
        self.pick(Style::new().fg(Color::DarkGray), Style::new())
    }

    pub fn ideal(&self) -> Style {
        self.pick(Style::new().fg(Color::Gray), Style::new())
    }

    pub fn actual(&self) -> Style {
        self.pick(Style::new().fg(Color::LightCyan), Style::new())
    }

    pub fn handover(&self) -> Style {
        self.pick(
            Style::new().fg(Color::LightRed),
            Style::new().add_modifier(Modifier::BOLD),
        )
    }
}
