//! Keymaps as data: every binding names its keys, its description and the message it sends,
//! so the help overlay, the footer and the README's key table are generated from one source.
//!
//! A key spec is a space-separated sequence of chords: `"j"`, `"G"`, `"?"`, `"Space"`,
//! `"Enter"`, `"Esc"`, `"Tab"`, `"BackTab"`, `"Up"`, `"Down"`, `"Left"`, `"Right"`,
//! `"PageUp"`, `"PageDown"`, `"Home"`, `"End"`, `"Backspace"`, `"Delete"`, `"F1"`…`"F12"`,
//! `"Ctrl-d"` and `"g g"` (two chords pressed one after the other). Only chords that survive
//! ssh and tmux are used: no Alt/Meta, no Ctrl with punctuation.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use std::fmt;

/// One key press without timing: the code and whether Ctrl was held.
///
/// Shift is folded into the character (`G` is `Char('G')`), as terminals report it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Chord {
    /// The key.
    pub code: KeyCode,
    /// Ctrl held.
    pub ctrl: bool,
}

impl Chord {
    /// A plain key without Ctrl.
    pub const fn plain(code: KeyCode) -> Chord {
        Chord { code, ctrl: false }
    }

    /// The chord of a crossterm key event (Shift folded into characters, Alt ignored).
    pub fn from_event(event: &KeyEvent) -> Chord {
        let code = match event.code {
            // Some terminals report Shift-Tab as Tab with Shift.
            KeyCode::Tab if event.modifiers.contains(KeyModifiers::SHIFT) => KeyCode::BackTab,
            other => other,
        };
        Chord {
            code,
            ctrl: event.modifiers.contains(KeyModifiers::CONTROL),
        }
    }

    /// Parses one chord of a key spec (`"Ctrl-d"`, `"Space"`, `"j"`).
    pub fn parse(text: &str) -> Result<Chord, KeySpecError> {
        let (ctrl, rest) = match text.strip_prefix("Ctrl-") {
            Some(rest) => (true, rest),
            None => (false, text),
        };
        let code = match rest {
            "Space" => KeyCode::Char(' '),
            "Enter" => KeyCode::Enter,
            "Esc" => KeyCode::Esc,
            "Tab" => KeyCode::Tab,
            "BackTab" => KeyCode::BackTab,
            "Up" => KeyCode::Up,
            "Down" => KeyCode::Down,
            "Left" => KeyCode::Left,
            "Right" => KeyCode::Right,
            "PageUp" => KeyCode::PageUp,
            "PageDown" => KeyCode::PageDown,
            "Home" => KeyCode::Home,
            "End" => KeyCode::End,
            "Backspace" => KeyCode::Backspace,
            "Delete" => KeyCode::Delete,
            other => {
                let mut chars = other.chars();
                match (chars.next(), chars.next()) {
                    (Some(c), None) => KeyCode::Char(c),
                    _ => match other.strip_prefix('F').and_then(|n| n.parse::<u8>().ok()) {
                        Some(n) if (1..=12).contains(&n) => KeyCode::F(n),
                        _ => return Err(KeySpecError(text.to_string())),
                    },
                }
            }
        };
        if ctrl && !matches!(code, KeyCode::Char(c) if c.is_ascii_lowercase()) {
            // Ctrl with anything but a letter does not survive every terminal.
            return Err(KeySpecError(text.to_string()));
        }
        Ok(Chord { code, ctrl })
    }
}

impl fmt::Display for Chord {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.ctrl {
            write!(f, "Ctrl-")?;
        }
        match self.code {
            KeyCode::Char(' ') => write!(f, "Space"),
            KeyCode::Char(c) => write!(f, "{c}"),
            KeyCode::Enter => write!(f, "Enter"),
            KeyCode::Esc => write!(f, "Esc"),
            KeyCode::Tab => write!(f, "Tab"),
            KeyCode::BackTab => write!(f, "BackTab"),
            KeyCode::Up => write!(f, "Up"),
            KeyCode::Down => write!(f, "Down"),
            KeyCode::Left => write!(f, "Left"),
            KeyCode::Right => write!(f, "Right"),
            KeyCode::PageUp => write!(f, "PageUp"),
            KeyCode::PageDown => write!(f, "PageDown"),
            KeyCode::Home => write!(f, "Home"),
            KeyCode::End => write!(f, "End"),
            KeyCode::Backspace => write!(f, "Backspace"),
            KeyCode::Delete => write!(f, "Delete"),
            KeyCode::F(n) => write!(f, "F{n}"),
            other => write!(f, "{other:?}"),
        }
    }
}

/// A key spec that does not parse (a programming error in a keymap table; the keymap tests
/// parse every table).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("bad key spec `{0}`")]
pub struct KeySpecError(pub String);

/// Parses a whole key spec (`"g g"` is two chords).
pub fn parse_keys(spec: &str) -> Result<Vec<Chord>, KeySpecError> {
    spec.split(' ')
        .filter(|part| !part.is_empty())
        .map(Chord::parse)
        .collect()
}

/// One binding: alternative key specs (`["j", "Down"]`), what it does, and the message.
#[derive(Clone, Debug)]
pub struct KeyBinding<M> {
    /// Alternative key specs, each one or more chords; the first is shown in the footer.
    pub keys: &'static [&'static str],
    /// What the binding does, for help, footer and README (short, imperative: "mark run").
    pub description: &'static str,
    /// Whether the footer shows it (the help overlay shows every binding).
    pub in_footer: bool,
    /// The message the binding sends.
    pub message: M,
}

/// How a chord sequence relates to a keymap.
#[derive(Clone, Debug, PartialEq)]
pub enum KeyMatch<M> {
    /// A binding's keys equal the sequence.
    Complete(M),
    /// The sequence is the start of a longer binding (`g` of `g g`): wait for the next chord.
    Prefix,
    /// No binding starts with the sequence.
    None,
}

/// Looks a pending chord sequence up in a keymap table. Bindings with unparsable specs never
/// match (the keymap tests catch them).
pub fn lookup<M: Clone>(bindings: &[KeyBinding<M>], pending: &[Chord]) -> KeyMatch<M> {
    let mut prefix = false;
    for binding in bindings {
        for spec in binding.keys {
            let Ok(chords) = parse_keys(spec) else {
                continue;
            };
            if chords.as_slice() == pending {
                return KeyMatch::Complete(binding.message.clone());
            }
            if chords.len() > pending.len() && chords.starts_with(pending) {
                prefix = true;
            }
        }
    }
    if prefix {
        KeyMatch::Prefix
    } else {
        KeyMatch::None
    }
}

/// A keymap table for help and documentation: context name and its bindings, message-free.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeyHelp {
    /// Where the bindings apply ("global", "history", "compare", ...).
    pub context: &'static str,
    /// (keys joined by " / ", description) per binding.
    pub entries: Vec<(String, &'static str)>,
}

/// The help rows of one table.
pub fn help_rows<M>(context: &'static str, bindings: &[KeyBinding<M>]) -> KeyHelp {
    KeyHelp {
        context,
        entries: bindings
            .iter()
            .map(|binding| {
                let keys = binding
                    .keys
                    .iter()
                    .map(|spec| spec.replace(' ', ""))
                    .collect::<Vec<_>>()
                    .join(" / ");
                (keys, binding.description)
            })
            .collect(),
    }
}

/// A key press as seen by a text field (filter, tag, note, path entry).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TextKey {
    /// A printable character.
    Char(char),
    /// Delete the character before the cursor.
    Backspace,
    /// Delete the character under the cursor.
    Delete,
    /// Move the cursor left.
    Left,
    /// Move the cursor right.
    Right,
    /// Cursor to the start.
    Home,
    /// Cursor to the end.
    End,
    /// Ask for completion (path entry).
    Tab,
    /// Accept the text.
    Submit,
    /// Abandon the edit.
    Cancel,
}

impl TextKey {
    /// The text-field meaning of a key event (`None` for keys a text field ignores).
    pub fn from_event(event: &KeyEvent) -> Option<TextKey> {
        if event.modifiers.contains(KeyModifiers::CONTROL) {
            return None;
        }
        Some(match event.code {
            KeyCode::Char(c) => TextKey::Char(c),
            KeyCode::Backspace => TextKey::Backspace,
            KeyCode::Delete => TextKey::Delete,
            KeyCode::Left => TextKey::Left,
            KeyCode::Right => TextKey::Right,
            KeyCode::Home => TextKey::Home,
            KeyCode::End => TextKey::End,
            KeyCode::Tab => TextKey::Tab,
            KeyCode::Enter => TextKey::Submit,
            KeyCode::Esc => TextKey::Cancel,
            _ => return None,
        })
    }
}

/// A single-line text field with a cursor (character index), edited by [`TextKey`]s.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TextInput {
    /// The text.
    pub text: String,
    /// Cursor position in characters (0..=len).
    pub cursor: usize,
}

/// What an edit did to a [`TextInput`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TextEdit {
    /// The text or cursor changed (or nothing happened).
    Editing,
    /// Enter: accept.
    Submitted,
    /// Esc: abandon.
    Cancelled,
    /// Tab: the owner may complete.
    CompletionRequested,
}

impl TextInput {
    /// A field holding `text` with the cursor at its end.
    pub fn with_text(text: &str) -> TextInput {
        TextInput {
            text: text.to_string(),
            cursor: text.chars().count(),
        }
    }

    fn byte_index(&self, chars: usize) -> usize {
        self.text
            .char_indices()
            .nth(chars)
            .map_or(self.text.len(), |(index, _)| index)
    }

    /// Applies one key.
    pub fn apply(&mut self, key: TextKey) -> TextEdit {
        let len = self.text.chars().count();
        self.cursor = self.cursor.min(len);
        match key {
            TextKey::Char(c) => {
                let at = self.byte_index(self.cursor);
                self.text.insert(at, c);
                self.cursor += 1;
            }
            TextKey::Backspace => {
                if self.cursor > 0 {
                    let at = self.byte_index(self.cursor - 1);
                    self.text.remove(at);
                    self.cursor -= 1;
                }
            }
            TextKey::Delete => {
                if self.cursor < len {
                    let at = self.byte_index(self.cursor);
                    self.text.remove(at);
                }
            }
            TextKey::Left => self.cursor = self.cursor.saturating_sub(1),
            TextKey::Right => self.cursor = (self.cursor + 1).min(len),
            TextKey::Home => self.cursor = 0,
            TextKey::End => self.cursor = len,
            TextKey::Tab => return TextEdit::CompletionRequested,
            TextKey::Submit => return TextEdit::Submitted,
            TextKey::Cancel => return TextEdit::Cancelled,
        }
        TextEdit::Editing
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Debug, PartialEq)]
    enum Msg {
        Down,
        Top,
        Half,
    }

    const TABLE: &[KeyBinding<Msg>] = &[
        KeyBinding {
            keys: &["j", "Down"],
            description: "down",
            in_footer: true,
            message: Msg::Down,
        },
        KeyBinding {
            keys: &["g g", "Home"],
            description: "top",
            in_footer: false,
            message: Msg::Top,
        },
        KeyBinding {
            keys: &["Ctrl-d"],
            description: "half page down",
            in_footer: false,
            message: Msg::Half,
        },
    ];

    fn chord(c: char) -> Chord {
        Chord::plain(KeyCode::Char(c))
    }

    #[test]
    fn specs_parse_and_print_back() {
        for spec in [
            "j", "G", "?", "Space", "Enter", "Esc", "Ctrl-d", "F5", "BackTab",
        ] {
            let chords = parse_keys(spec).expect("spec parses");
            assert_eq!(chords.len(), 1);
            assert_eq!(chords[0].to_string(), spec);
        }
        assert_eq!(
            parse_keys("g g").expect("parses"),
            vec![chord('g'), chord('g')]
        );
        assert!(Chord::parse("Ctrl-Up").is_err());
        assert!(Chord::parse("Ctrl-;").is_err());
        assert!(Chord::parse("Shift-x").is_err());
        assert!(Chord::parse("F13").is_err());
    }

    #[test]
    fn lookup_finds_complete_prefix_and_none() {
        assert_eq!(lookup(TABLE, &[chord('j')]), KeyMatch::Complete(Msg::Down));
        assert_eq!(
            lookup(TABLE, &[Chord::plain(KeyCode::Down)]),
            KeyMatch::Complete(Msg::Down)
        );
        assert_eq!(lookup(TABLE, &[chord('g')]), KeyMatch::Prefix);
        assert_eq!(
            lookup(TABLE, &[chord('g'), chord('g')]),
            KeyMatch::Complete(Msg::Top)
        );
        assert_eq!(lookup(TABLE, &[chord('x')]), KeyMatch::None);
        let ctrl_d = Chord::from_event(&KeyEvent::new(KeyCode::Char('d'), KeyModifiers::CONTROL));
        assert_eq!(lookup(TABLE, &[ctrl_d]), KeyMatch::Complete(Msg::Half));
    }

    #[test]
    fn help_rows_join_alternatives() {
        let help = help_rows("test", TABLE);
        assert_eq!(help.entries[0], ("j / Down".to_string(), "down"));
        assert_eq!(help.entries[1], ("gg / Home".to_string(), "top"));
    }

    #[test]
    fn text_input_edits_at_the_cursor() {
        let mut input = TextInput::with_text("ape<0.2");
        assert_eq!(input.apply(TextKey::Left), TextEdit::Editing);
        input.apply(TextKey::Char('0'));
        assert_eq!(input.text, "ape<0.02");
        input.apply(TextKey::Home);
        input.apply(TextKey::Delete);
        assert_eq!(input.text, "pe<0.02");
        input.apply(TextKey::End);
        input.apply(TextKey::Backspace);
        assert_eq!(input.text, "pe<0.0");
        input.apply(TextKey::Char('é'));
        input.apply(TextKey::Left);
        input.apply(TextKey::Backspace);
        assert_eq!(input.text, "pe<0.é");
        assert_eq!(input.apply(TextKey::Submit), TextEdit::Submitted);
        assert_eq!(input.apply(TextKey::Cancel), TextEdit::Cancelled);
        assert_eq!(input.apply(TextKey::Tab), TextEdit::CompletionRequested);
    }
}
