//! Configuration: serde types with `deny_unknown_fields`, loaded from TOML and validated once.
//!
//! Every error names the key (`valve.s`, `process.dead_time`, …) and the reason, on one line.

mod auto;
mod daemon;
mod hil;
mod plant;

pub use auto::*;
pub use daemon::*;
pub use hil::*;
pub use plant::*;

use serde::de::DeserializeOwned;
use thiserror::Error;

/// Exit code for a configuration error (sysexits `EX_CONFIG`); systemd units do not restart on it.
pub const EXIT_CONFIG: i32 = 78;

/// A configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read config: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        reason: String,
    },
    /// The file holds nothing but whitespace and comments.
    #[error("{path}: config is empty")]
    Empty {
        /// The file.
        path: String,
    },
    /// TOML syntax or a value of the wrong type.
    #[error("{path}:{line}: {key}: {reason}")]
    Parse {
        /// The file.
        path: String,
        /// 1-based line of the offending text (0 if unknown).
        line: usize,
        /// Dotted key path.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A value of the right type outside its range, or inconsistent with another.
    #[error("{path}: {key}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// Dotted key path.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

impl ConfigError {
    /// The dotted key the error is about (empty for I/O and empty-file errors).
    pub fn key(&self) -> &str {
        match self {
            ConfigError::Parse { key, .. } | ConfigError::Invalid { key, .. } => key,
            _ => "",
        }
    }
}

/// A validation failure: the dotted key and the reason.
pub type Invalid = (String, String);

/// Implemented by every top-level configuration: range and consistency checks after parsing.
pub trait Validate {
    /// Checks the values; `Err((key, reason))` on the first problem.
    fn validate(&self) -> Result<(), Invalid>;
}

/// Parses and validates `text`; `origin` names the source in error messages.
pub fn parse<T: DeserializeOwned + Validate>(text: &str, origin: &str) -> Result<T, ConfigError> {
    let meaningful = text.lines().any(|l| {
        let l = l.trim();
        !l.is_empty() && !l.starts_with('#')
    });
    if !meaningful {
        return Err(ConfigError::Empty {
            path: origin.to_string(),
        });
    }
    // TOML syntax first (the whole document), then the types, with serde's path to the bad value.
    let de = toml::Deserializer::parse(text).map_err(|e| {
        let at = e.span().map_or(text.len(), |s| s.start);
        ConfigError::Parse {
            path: origin.to_string(),
            line: line_of(text, at),
            key: error_key(".", ""),
            reason: shown_reason(&syntax_reason(text, at, &one_line(e.message()))),
        }
    })?;
    let cfg: T = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let reason = one_line(inner.message());
        ConfigError::Parse {
            path: origin.to_string(),
            line: inner.span().map_or(0, |s| line_of(text, s.start)),
            key: crate::text::shown(&error_key(&path, &reason), MAX_KEY_CHARS),
            reason: shown_reason(&reason),
        }
    })?;
    cfg.validate()
        .map_err(|(key, reason)| ConfigError::Invalid {
            path: origin.to_string(),
            key: crate::text::shown(&key, MAX_KEY_CHARS),
            // Also for a check that builds its tuple itself instead of calling `check`.
            reason: shown_reason(&reason),
        })?;
    Ok(cfg)
}

/// Longest key of a configuration error, characters (a key the file invented is cut here).
const MAX_KEY_CHARS: usize = 100;

/// The 1-based line of byte offset `at` in `text`.
fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// The reason of a TOML syntax error at byte `at`: what the offending line is, the line itself
/// (control characters escaped, at most 60 characters), the column and toml's `message`, e.g.
/// ``invalid table header `[valve` (column 7): unclosed table, expected `]` ``.
fn syntax_reason(text: &str, at: usize, message: &str) -> String {
    let mut at = at.min(text.len());
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    let start = text[..at].rfind('\n').map_or(0, |i| i + 1);
    let end = text[at..].find('\n').map_or(text.len(), |i| at + i);
    let column = text[start..at].chars().count() + 1;
    let line = text[start..end].trim();
    let what = if line.starts_with("[[") {
        "invalid array-of-tables header"
    } else if line.starts_with('[') {
        "invalid table header"
    } else {
        "invalid TOML"
    };
    let shown = crate::text::shown(line, 60);
    format!("{what} `{shown}` (column {column}): {message}")
}

/// Joins a possibly multi-line parser message into one line (`"a\nb"` → `"a; b"`), with any other
/// control character escaped (a string or key from the file may hold ESC, BEL, …).
fn one_line(message: &str) -> String {
    escape_controls(
        &message
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join("; "),
    )
}

/// `s` with every control character escaped (ESC as `\u{1b}`), not cut.
fn escape_controls(s: &str) -> String {
    crate::text::shown(s, usize::MAX)
}

/// The dotted key of a parse error at serde path `path` (`"."` for the top level).
///
/// Inside an internally tagged table (`[compensator]`) serde reports an unknown field at the table's
/// path; the field's own name is only in the message, so it is appended here
/// (`compensator` + "unknown field `width`" → `compensator.width`).
fn error_key(path: &str, reason: &str) -> String {
    let field = reason
        .strip_prefix("unknown field `")
        .and_then(|r| r.split('`').next());
    let path = if path == "." { "" } else { path };
    match field {
        Some(f) if !(path == f || path.ends_with(&format!(".{f}"))) => {
            if path.is_empty() {
                f.to_string()
            } else {
                format!("{path}.{f}")
            }
        }
        _ if path.is_empty() => "(top level)".into(),
        _ => path.to_string(),
    }
}

/// Longest reason of a configuration error, characters (the longest the checks write is about
/// 200; a value quoted in it, such as a 100 000-character namespace, is cut here).
pub const MAX_REASON_CHARS: usize = 300;

/// A reason as an error line shows it: long numbers in exponent form (`{}` writes 1e300 with
/// 301 digits: [`crate::text::compact_numbers`]), unsafe characters escaped, at most
/// [`MAX_REASON_CHARS`] characters.
pub fn shown_reason(reason: &str) -> String {
    crate::text::shown(&crate::text::compact_numbers(reason), MAX_REASON_CHARS)
}

/// Helper for validation: `Err` naming `key` unless `ok` (the reason as [`shown_reason`]).
pub fn check(ok: bool, key: &str, reason: impl FnOnce() -> String) -> Result<(), Invalid> {
    if ok {
        Ok(())
    } else {
        Err((key.to_string(), shown_reason(&reason())))
    }
}

/// A string that is shown in logs and output (a path, an endpoint, a label) must hold no
/// control character, line separator or bidirectional-text control ([`crate::text::is_unsafe`]).
pub fn printable(s: &str, key: &str) -> Result<(), Invalid> {
    let unsafe_char = s.chars().find(|&c| crate::text::is_unsafe(c));
    check(unsafe_char.is_none(), key, || {
        format!(
            "must not contain control characters (it is shown in logs and output), got \"{}\" \
             with U+{:04X}",
            crate::text::shown(s, 64),
            unsafe_char.map_or(0, u32::from)
        )
    })
}

/// `v` must be finite.
pub(crate) fn finite(v: f64, key: &str) -> Result<(), Invalid> {
    check(v.is_finite(), key, || {
        format!("must be a finite number, got {v}")
    })
}

/// `v` must be finite and >= 0.
pub(crate) fn non_negative(v: f64, key: &str) -> Result<(), Invalid> {
    check(v.is_finite() && v >= 0.0, key, || {
        format!("must be >= 0, got {v}")
    })
}

/// `v` must be finite and > 0.
pub(crate) fn positive(v: f64, key: &str) -> Result<(), Invalid> {
    check(v.is_finite() && v > 0.0, key, || {
        format!("must be > 0, got {v}")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_error_never_echoes_a_control_character() {
        // Before: serde's "unknown variant" message and a quoted key carried the file's ESC and
        // BEL bytes into the error line raw (to the terminal, the journal).
        for text in [
            "[[loop]]\nid = 1\n[loop.auto]\napply = \"knocker\\u001b[31m\"\n",
            "[[loop]]\nid = 1\n[loop.auto]\n\"window\\u001b]0;t\\u0007\" = 1\n",
            "[[loop]]\nid = 1\nname = 5\n\"\\u001b[2J\" = 1\n",
        ] {
            let e = parse::<DaemonConfig>(text, "d.toml")
                .unwrap_err()
                .to_string();
            assert!(!e.chars().any(char::is_control), "{e:?}");
            assert!(e.contains("\\u{1b}"), "{e:?}");
        }
    }

    #[test]
    fn parser_messages_become_one_line() {
        assert_eq!(
            one_line("invalid table header\nexpected `.`, `]`\n"),
            "invalid table header; expected `.`, `]`"
        );
        assert_eq!(one_line("  plain  "), "plain");
    }

    #[test]
    fn syntax_errors_show_the_line_and_column() {
        let text = "[run]\nsamples = 1\n[valve\ns = 5.0\n";
        let r = syntax_reason(text, text.find("[valve").unwrap() + 6, "unclosed table");
        assert_eq!(
            r,
            "invalid table header `[valve` (column 7): unclosed table"
        );
        let r = syntax_reason("a = 1\na = 2", 6, "duplicate key");
        assert_eq!(r, "invalid TOML `a = 2` (column 1): duplicate key");
        let r = syntax_reason("[[loop]\n", 7, "m");
        assert!(
            r.starts_with("invalid array-of-tables header `[[loop]` (column 8)"),
            "{r}"
        );
        // At the end of the text, in a long line with a control character and a multi-byte one.
        let long = format!("k = \"\u{7}{}é", "x".repeat(70));
        let r = syntax_reason(&long, long.len(), "unclosed");
        assert!(r.starts_with("invalid TOML `k = \"\\u{7}xxx"), "{r}");
        assert!(r.ends_with("x…` (column 78): unclosed"), "{r}");
        assert_eq!(r.lines().count(), 1);
    }

    #[test]
    fn toml_syntax_and_type_errors_name_line_key_and_reason() {
        let e = parse::<DaemonConfig>("[[loop]]\nid = 1\nid = 2\n", "d.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "d.toml:3: (top level): invalid TOML `id = 2` (column 1): duplicate key"
        );
        let e = parse::<DaemonConfig>("[daemon\n[[loop]]\nid = 1\n", "d.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "d.toml:1: (top level): invalid table header `[daemon` (column 8): \
             unclosed table, expected `]`"
        );
        let e = parse::<DaemonConfig>("[[loop]]\nid = \"one\"\n", "d.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "d.toml:2: loop[0].id: invalid type: string \"one\", expected u32"
        );
    }

    #[test]
    fn toml_1_1_inline_tables_may_span_lines() {
        let text = "[[loop]]\nid = 1\ncompensator = {\n  method = \"knocker\",\n  \
                    amplitude = 2.5, pulse_width = 2, pulse_interval = 5,\n}\n";
        let cfg = parse::<DaemonConfig>(text, "d.toml").unwrap();
        let one_line = "[[loop]]\nid = 1\ncompensator = { method = \"knocker\", \
                        amplitude = 2.5, pulse_width = 2, pulse_interval = 5 }\n";
        assert_eq!(
            cfg.loops[0].compensator,
            parse::<DaemonConfig>(one_line, "d.toml").unwrap().loops[0].compensator
        );
    }

    #[test]
    fn unknown_field_inside_a_table_names_the_field() {
        let r = "unknown field `width`, expected one of `amplitude`";
        assert_eq!(error_key("compensator", r), "compensator.width");
        assert_eq!(error_key("run.width", r), "run.width");
        assert_eq!(error_key(".", r), "width");
        assert_eq!(error_key(".", "expected newline"), "(top level)");
        assert_eq!(error_key("valve.j", "invalid type: string"), "valve.j");
    }

    #[test]
    fn sim_config_errors_are_one_line_and_name_the_key() {
        let base = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper.toml"),
        )
        .unwrap();
        parse::<SimConfig>(&base, "paper.toml").unwrap();
        let cases = [
            ("[valve]", "[valve", "(top level)"),
            (
                "method = \"none\"\n",
                "method = \"none\"\nx = 1\n",
                "compensator.x",
            ),
            ("s = 5.0\n", "s = -1.0\n", "valve.s"),
        ];
        for (from, to, key) in cases {
            assert_eq!(base.matches(from).count(), 1, "{from}");
            let e = parse::<SimConfig>(&base.replacen(from, to, 1), "t.toml").unwrap_err();
            assert_eq!(e.key(), key, "{e}");
            assert_eq!(e.to_string().lines().count(), 1, "{e}");
        }
    }

    #[test]
    fn root_path_must_be_absolute_and_short_enough_for_event_sockets() {
        let base = "[[loop]]\nid = 1\n";
        let ok = format!("[ipc]\nroot_path = \"/run/stictiond\"\n{base}");
        let cfg = parse::<DaemonConfig>(&ok, "d.toml").unwrap();
        assert_eq!(
            cfg.ipc.root_path.as_deref(),
            Some(std::path::Path::new("/run/stictiond"))
        );
        for bad in ["run/stictiond", "/tmp/a|b", &format!("/{}", "x".repeat(60))] {
            let text = format!("[ipc]\nroot_path = {bad:?}\n{base}");
            let e = parse::<DaemonConfig>(&text, "d.toml").unwrap_err();
            assert_eq!(e.key(), "ipc.root_path", "{bad}: {e}");
        }
        // A longer prefix leaves less room for the root path.
        assert_eq!(root_path_max(None), 56);
        assert_eq!(root_path_max(Some(&"p".repeat(32))), 29);
        let text = format!(
            "[ipc]\nprefix = {:?}\nroot_path = {:?}\n{base}",
            "p".repeat(32),
            format!("/{}", "x".repeat(40))
        );
        assert_eq!(
            parse::<DaemonConfig>(&text, "d.toml").unwrap_err().key(),
            "ipc.root_path"
        );
    }
}
