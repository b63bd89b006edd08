//! What the operator's terminal sends the console: keys with their kind,
//! focus, size, the signals the console handles, and lost input. Recorded
//! with each session, so a replay sees exactly what the console saw.

use crossterm::event::{KeyCode, KeyModifiers};

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum KeyKind {
    Press,
    Repeat,
    Release,
}

/// Input from the operator's terminal.
#[derive(
    Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum Input {
    Key {
        #[schemars(with = "key_schema::KeyCode")]
        code: KeyCode,
        #[schemars(with = "key_schema::KeyModifiers")]
        modifiers: KeyModifiers,
        kind: KeyKind,
    },
    Focus(bool),
    Resize,
    /// The terminal's size in cells (at start and on every resize).
    Size {
        cols: u16,
        rows: u16,
    },
    /// An E-STOP read by the input thread, taken in ahead of everything
    /// queued with it.
    EStop,
    /// A signal from outside (session manager, shell, `kill`).
    Signal(Signal),
    /// Terminal input was dropped while the console was far behind (a key's
    /// release may have been among it).
    Lost,
}

/// The shapes crossterm's key types take in JSON (its `serde` feature),
/// for the recordings' schemas.
mod key_schema {
    #[allow(dead_code)]
    #[derive(schemars::JsonSchema)]
    pub enum KeyCode {
        Backspace,
        Enter,
        Left,
        Right,
        Up,
        Down,
        Home,
        End,
        PageUp,
        PageDown,
        Tab,
        BackTab,
        Delete,
        Insert,
        /// A function key by number.
        F(u8),
        Char(char),
        Null,
        Esc,
        CapsLock,
        ScrollLock,
        NumLock,
        PrintScreen,
        Pause,
        Menu,
        KeypadBegin,
        /// A media key by crossterm's name (`PlayPause`, `RaiseVolume`, ...).
        Media(String),
        /// A modifier key by crossterm's name (`LeftShift`, ...).
        Modifier(String),
    }

    /// Modifier names (`SHIFT`, `CONTROL`, `ALT`, `SUPER`, `HYPER`, `META`)
    /// joined by ` | `; empty for none.
    #[derive(schemars::JsonSchema)]
    #[schemars(transparent)]
    pub struct KeyModifiers(
        #[schemars(regex(pattern = r"^([A-Z]+( \| [A-Z]+)*)?$"))]
        #[allow(dead_code)]
        String,
    );
}

/// The signals the console handles.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
pub enum Signal {
    Term,
    Hup,
    Int,
    Quit,
    /// Job control: stop (Ctrl-Z in a shell that owns the terminal, `kill -TSTP`).
    Tstp,
    /// Continued after a stop (ours or `kill -STOP`).
    Cont,
}

impl Signal {
    pub fn name(self) -> &'static str {
        match self {
            Signal::Term => "SIGTERM",
            Signal::Hup => "SIGHUP",
            Signal::Int => "SIGINT",
            Signal::Quit => "SIGQUIT",
            Signal::Tstp => "SIGTSTP",
            Signal::Cont => "SIGCONT",
        }
    }

    /// The signal's number on this system.
    pub fn number(self) -> i32 {
        match self {
            Signal::Term => 15,
            Signal::Hup => 1,
            Signal::Int => 2,
            Signal::Quit => 3,
            Signal::Tstp => 20,
            Signal::Cont => 18,
        }
    }

    /// Whether it ends the console.
    pub fn terminates(self) -> bool {
        matches!(
            self,
            Signal::Term | Signal::Hup | Signal::Int | Signal::Quit
        )
    }
}

impl Input {
    pub fn press(code: KeyCode) -> Input {
        Input::Key {
            code,
            modifiers: KeyModifiers::NONE,
            kind: KeyKind::Press,
        }
    }

    pub fn release(code: KeyCode) -> Input {
        Input::Key {
            code,
            modifiers: KeyModifiers::NONE,
            kind: KeyKind::Release,
        }
    }
}
