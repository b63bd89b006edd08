//! Key bindings: the actions of the console and the keys that trigger them,
//! read from the configuration. The help overlay is generated from the same
//! map, so it can never disagree with it.

use crossterm::event::{KeyCode, KeyModifiers};
use std::fmt;

/// Everything a key can do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Action {
    Insert,
    Retract,
    RotatePositive,
    RotateNegative,
    SpeedPreset,
    SpeedUp,
    SpeedDown,
    Stop,
    Hold,
    EStop,
    Reset,
    Help,
    Quit,
    Exchange,
    Reference,
    Confirm,
    Cancel,
    Zero,
    Cruise,
    RotateOnRetract,
    Wiggle,
    Spin,
    StepIn,
    StepOut,
    StepRotatePositive,
    StepRotateNegative,
    Mark,
    GoTo,
    Trial,
    Branch,
    TrialSuccess,
    TrialFailure,
}

impl Action {
    pub const ALL: [Action; 32] = [
        Action::Insert,
        Action::Retract,
        Action::RotatePositive,
        Action::RotateNegative,
        Action::SpeedPreset,
        Action::SpeedUp,
        Action::SpeedDown,
        Action::Stop,
        Action::Hold,
        Action::EStop,
        Action::Reset,
        Action::Help,
        Action::Quit,
        Action::Exchange,
        Action::Reference,
        Action::Confirm,
        Action::Cancel,
        Action::Zero,
        Action::Cruise,
        Action::RotateOnRetract,
        Action::Wiggle,
        Action::Spin,
        Action::StepIn,
        Action::StepOut,
        Action::StepRotatePositive,
        Action::StepRotateNegative,
        Action::Mark,
        Action::GoTo,
        Action::Trial,
        Action::Branch,
        Action::TrialSuccess,
        Action::TrialFailure,
    ];

    /// Key of the action in the `[keys]` table of the configuration.
    pub fn config_key(self) -> &'static str {
        match self {
            Action::Insert => "insert",
            Action::Retract => "retract",
            Action::RotatePositive => "rotate_positive",
            Action::RotateNegative => "rotate_negative",
            Action::SpeedPreset => "speed_preset",
            Action::SpeedUp => "speed_up",
            Action::SpeedDown => "speed_down",
            Action::Stop => "stop",
            Action::Hold => "hold",
            Action::EStop => "estop",
            Action::Reset => "reset",
            Action::Help => "help",
            Action::Quit => "quit",
            Action::Exchange => "exchange",
            Action::Reference => "reference",
            Action::Confirm => "confirm",
            Action::Cancel => "cancel",
            Action::Zero => "zero",
            Action::Cruise => "cruise",
            Action::RotateOnRetract => "rotate_on_retract",
            Action::Wiggle => "wiggle",
            Action::Spin => "spin",
            Action::StepIn => "step_in",
            Action::StepOut => "step_out",
            Action::StepRotatePositive => "step_rotate_positive",
            Action::StepRotateNegative => "step_rotate_negative",
            Action::Mark => "mark",
            Action::GoTo => "go_to",
            Action::Trial => "trial",
            Action::Branch => "branch",
            Action::TrialSuccess => "trial_success",
            Action::TrialFailure => "trial_failure",
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            Action::Insert => "insert (translate +)",
            Action::Retract => "retract (translate -)",
            Action::RotatePositive => "rotate +",
            Action::RotateNegative => "rotate -",
            Action::SpeedPreset => "next speed preset",
            Action::SpeedUp => "speed up one step",
            Action::SpeedDown => "speed down one step",
            Action::Stop => "stop motion (grips kept)",
            Action::Hold => "hold / resume",
            Action::EStop => "E-STOP: stop, grips kept",
            Action::Reset => "reset E-STOP",
            Action::Help => "this help",
            Action::Quit => "quit (stops motion first)",
            Action::Exchange => "instrument exchange",
            Action::Reference => "reference the carts",
            Action::Confirm => "confirm",
            Action::Cancel => "cancel exchange (re-clamp)",
            Action::Zero => "zero depth and angle",
            Action::Cruise => "assist: cruise",
            Action::RotateOnRetract => "assist: rotate on retract",
            Action::Wiggle => "assist: wiggle",
            Action::Spin => "assist: spin",
            Action::StepIn => "assist: step in",
            Action::StepOut => "assist: step out",
            Action::StepRotatePositive => "assist: step rotate +",
            Action::StepRotateNegative => "assist: step rotate -",
            Action::Mark => "mark position (then 1-4)",
            Action::GoTo => "go to position (then 1-4)",
            Action::Trial => "trial: start (then target)",
            Action::Branch => "trial: wrong branch entered",
            Action::TrialSuccess => "trial: target reached",
            Action::TrialFailure => "trial: failed",
        }
    }
}

/// A key with its modifiers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Chord {
    pub code: KeyCode,
    pub ctrl: bool,
    pub alt: bool,
}

const NAMED: [(&str, KeyCode); 18] = [
    ("Up", KeyCode::Up),
    ("Down", KeyCode::Down),
    ("Left", KeyCode::Left),
    ("Right", KeyCode::Right),
    ("Space", KeyCode::Char(' ')),
    ("Esc", KeyCode::Esc),
    ("Enter", KeyCode::Enter),
    ("Tab", KeyCode::Tab),
    ("Backspace", KeyCode::Backspace),
    ("Home", KeyCode::Home),
    ("End", KeyCode::End),
    ("PageUp", KeyCode::PageUp),
    ("PageDown", KeyCode::PageDown),
    ("Insert", KeyCode::Insert),
    ("Delete", KeyCode::Delete),
    ("F1", KeyCode::F(1)),
    ("F2", KeyCode::F(2)),
    ("F12", KeyCode::F(12)),
];

impl Chord {
    /// Parses "w", "Up", "Space", "ctrl+c", "alt+Left", "F1".
    pub fn parse(s: &str) -> Result<Chord, String> {
        let mut ctrl = false;
        let mut alt = false;
        let mut rest = s.trim();
        loop {
            let lower = rest.to_ascii_lowercase();
            if let Some(r) = lower.strip_prefix("ctrl+") {
                ctrl = true;
                rest = &rest[rest.len() - r.len()..];
            } else if let Some(r) = lower.strip_prefix("alt+") {
                alt = true;
                rest = &rest[rest.len() - r.len()..];
            } else {
                break;
            }
        }
        let mut chars = rest.chars();
        let code = match (chars.next(), chars.next()) {
            (Some(c), None) if !c.is_control() => KeyCode::Char(c),
            _ => match NAMED.iter().find(|(n, _)| n.eq_ignore_ascii_case(rest)) {
                Some(&(_, code)) => code,
                None => {
                    return Err(format!(
                        "unknown key \"{s}\": use one character or one of {} (with ctrl+ or alt+ if wanted)",
                        NAMED.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
                    ));
                }
            },
        };
        Ok(Chord { code, ctrl, alt })
    }

    /// Shift is not compared: terminals report shifted characters as the
    /// character itself (`?`, `+`), some with SHIFT set and some without.
    /// But Shift with a character that Shift never produces (on a US layout
    /// `]`, `/`, a digit) is a terminal reporting the base key of a shifted
    /// one (the kitty protocol without alternate keys): that key's shifted
    /// meaning is unknown, so it matches no binding rather than the base
    /// key's (Shift+`]` must never step the depth when `}` was meant).
    pub fn matches(&self, code: KeyCode, modifiers: KeyModifiers) -> bool {
        if let KeyCode::Char(c) = code {
            if modifiers.contains(KeyModifiers::SHIFT) && UNSHIFTED.contains(c) {
                return false;
            }
        }
        code == self.code
            && modifiers.contains(KeyModifiers::CONTROL) == self.ctrl
            && modifiers.contains(KeyModifiers::ALT) == self.alt
    }
}

/// Characters a US keyboard types without Shift that Shift turns into
/// another character.
const UNSHIFTED: &str = "`1234567890-=[]\\;',./";

impl fmt::Display for Chord {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.ctrl {
            f.write_str("ctrl+")?;
        }
        if self.alt {
            f.write_str("alt+")?;
        }
        match self.code {
            KeyCode::Char(' ') => f.write_str("Space"),
            KeyCode::Char(c) => write!(f, "{c}"),
            other => match NAMED.iter().find(|(_, c)| *c == other) {
                Some((n, _)) => f.write_str(n),
                None => write!(f, "{other:?}"),
            },
        }
    }
}

/// Actions and their keys, in the order of `Action::ALL`.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyMap {
    bindings: Vec<(Action, Vec<Chord>)>,
}

impl KeyMap {
    /// Builds the map from the `[keys]` table: `lookup(action)` gives that
    /// action's key names. Every problem is one line naming the key.
    pub fn from_names(lookup: impl Fn(Action) -> Vec<String>) -> Result<KeyMap, Vec<String>> {
        let mut problems = Vec::new();
        let mut bindings = Vec::new();
        for action in Action::ALL {
            let mut chords = Vec::new();
            for name in lookup(action) {
                match Chord::parse(&name) {
                    Ok(c) => chords.push(c),
                    Err(e) => problems.push(format!("keys.{}: {e}", action.config_key())),
                }
            }
            if chords.is_empty() && matches!(action, Action::EStop | Action::Quit | Action::Stop) {
                problems.push(format!(
                    "keys.{}: needs at least one key",
                    action.config_key()
                ));
            }
            bindings.push((action, chords));
        }
        for (i, (a, chords)) in bindings.iter().enumerate() {
            for c in chords {
                for (b, other) in &bindings[i + 1..] {
                    if other.contains(c) {
                        problems.push(format!(
                            "keys: \"{c}\" is bound to both {} and {}",
                            a.config_key(),
                            b.config_key()
                        ));
                    }
                }
            }
        }
        if problems.is_empty() {
            Ok(KeyMap { bindings })
        } else {
            Err(problems)
        }
    }

    pub fn action(&self, code: KeyCode, modifiers: KeyModifiers) -> Option<Action> {
        self.bindings
            .iter()
            .find(|(_, chords)| chords.iter().any(|c| c.matches(code, modifiers)))
            .map(|(a, _)| *a)
    }

    pub fn keys(&self, action: Action) -> &[Chord] {
        self.bindings
            .iter()
            .find(|(a, _)| *a == action)
            .map_or(&[], |(_, c)| c.as_slice())
    }

    /// "Up/w" for the footer and the help.
    pub fn label(&self, action: Action) -> String {
        let keys: Vec<String> = self.keys(action).iter().map(|c| c.to_string()).collect();
        if keys.is_empty() {
            "(unbound)".into()
        } else {
            keys.join("/")
        }
    }

    pub fn iter(&self) -> impl Iterator<Item = (Action, &[Chord])> {
        self.bindings.iter().map(|(a, c)| (*a, c.as_slice()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What a terminal reports for a chord's key: legacy terminals (repeat
    /// mode) send the character itself, SHIFT set for capitals only; kitty
    /// with alternate keys (native mode) the shifted character with SHIFT.
    fn reported(c: &Chord, shifted: bool) -> (KeyCode, KeyModifiers) {
        let mut m = KeyModifiers::NONE;
        if c.ctrl {
            m |= KeyModifiers::CONTROL;
        }
        if c.alt {
            m |= KeyModifiers::ALT;
        }
        if let KeyCode::Char(ch) = c.code {
            let needs_shift = ch.is_ascii_uppercase() || "~!@#$%^&*()_+{}|:\"<>?".contains(ch);
            if needs_shift && shifted {
                m |= KeyModifiers::SHIFT;
            }
        }
        (c.code, m)
    }

    /// The base key of a shifted character on a US layout, as the kitty
    /// protocol reports it without alternate keys.
    fn base_key(ch: char) -> Option<char> {
        let (shifted, base) = ("~!@#$%^&*()_+{}|:\"<>?", "`1234567890-=[]\\;',./");
        shifted.find(ch).and_then(|i| base.chars().nth(i))
    }

    #[test]
    fn every_binding_means_the_same_in_both_key_modes() {
        let keymap = crate::config::Config::default().keymap().unwrap();
        for (action, chords) in &keymap.bindings {
            for c in chords {
                for shifted in [false, true] {
                    let (code, m) = reported(c, shifted);
                    assert_eq!(
                        keymap.action(code, m),
                        Some(*action),
                        "{c} (shift reported: {shifted})"
                    );
                }
                // A terminal that reports only the base key and Shift: never
                // the base key's action.
                if let KeyCode::Char(ch) = c.code {
                    if let Some(base) = base_key(ch) {
                        let got = keymap.action(KeyCode::Char(base), KeyModifiers::SHIFT);
                        assert_eq!(got, None, "shift+{base} (meant {c}) did {got:?}");
                    }
                }
            }
        }
        // The cases that went wrong once.
        let shift = KeyModifiers::SHIFT;
        assert_eq!(
            keymap.action(KeyCode::Char('}'), shift),
            Some(Action::StepRotatePositive)
        );
        assert_eq!(
            keymap.action(KeyCode::Char('{'), shift),
            Some(Action::StepRotateNegative)
        );
        assert_eq!(keymap.action(KeyCode::Char('?'), shift), Some(Action::Help));
        assert_eq!(keymap.action(KeyCode::Char(']'), shift), None);
        assert_eq!(keymap.action(KeyCode::Char('['), shift), None);
        assert_eq!(keymap.action(KeyCode::Char('/'), shift), None);
    }

    #[test]
    fn parses_characters_names_and_modifiers() {
        assert_eq!(Chord::parse("w").unwrap().code, KeyCode::Char('w'));
        assert_eq!(Chord::parse("up").unwrap().code, KeyCode::Up);
        assert_eq!(Chord::parse("Space").unwrap().code, KeyCode::Char(' '));
        let c = Chord::parse("Ctrl+c").unwrap();
        assert!(c.ctrl && c.code == KeyCode::Char('c'));
        assert_eq!(c.to_string(), "ctrl+c");
        assert!(
            Chord::parse("Uup")
                .unwrap_err()
                .contains("unknown key \"Uup\"")
        );
    }

    #[test]
    fn duplicate_bindings_are_refused() {
        let e = KeyMap::from_names(|a| match a {
            Action::Insert | Action::Retract => vec!["w".into()],
            _ => vec![
                "F2".into(),
                a.config_key().chars().next().map(String::from).unwrap(),
            ],
        })
        .unwrap_err();
        assert!(
            e.iter()
                .any(|p| p.contains("\"w\" is bound to both insert and retract")),
            "{e:?}"
        );
    }
}
