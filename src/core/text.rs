//! Untrusted text as an error message, a log line or `stictiond status` shows it.

/// Whether `c` must not reach a terminal or a log raw: a control character (C0, DEL, C1: ESC
/// starts terminal escape sequences, a newline forges a line), a line or paragraph separator
/// (U+2028, U+2029) or a bidirectional-text control (U+061C, U+200E, U+200F, U+202A–U+202E,
/// U+2066–U+2069), which reorders what a reader sees.
pub fn is_unsafe(c: char) -> bool {
    c.is_control()
        || matches!(
            c,
            '\u{61c}'
                | '\u{200e}'
                | '\u{200f}'
                | '\u{2028}'
                | '\u{2029}'
                | '\u{202a}'..='\u{202e}'
                | '\u{2066}'..='\u{2069}'
        )
}

/// `text` with every unsafe character ([`is_unsafe`]) escaped (ESC as `\u{1b}`, a newline as
/// `\n`) and at most `max_chars` characters (then `…`), so that bytes from a file never reach a
/// terminal or a log raw. Used by the configuration's and the CSV reader's errors and by the
/// status table.
pub fn shown(text: &str, max_chars: usize) -> String {
    let mut out = String::with_capacity(text.len().min(max_chars.saturating_add(8)));
    for c in text.chars().take(max_chars) {
        if c.is_control() {
            out.extend(c.escape_debug());
        } else if is_unsafe(c) {
            out.extend(c.escape_unicode());
        } else {
            out.push(c);
        }
    }
    if text.chars().nth(max_chars).is_some() {
        out.push('…');
    }
    out
}

/// Longest path an error message shows, characters (then `…`).
pub const MAX_PATH_CHARS: usize = 300;

/// `path` as a message shows it: unsafe characters escaped (a file name may hold a newline or
/// ESC: it must not forge a line or reach the terminal raw), at most [`MAX_PATH_CHARS`].
pub fn shown_path(path: &std::path::Path) -> String {
    shown(&path.display().to_string(), MAX_PATH_CHARS)
}

/// Numbers written out in more characters than this are shown in exponent form by
/// [`compact_numbers`] (a `u64` has at most 20 digits, so integers are never touched).
pub const LONG_NUMBER_CHARS: usize = 24;

/// `message` with every number that is written out in more than [`LONG_NUMBER_CHARS`] characters
/// shown in exponent form: Rust's `{}` of an `f64` (and serde's "floating point `…`") writes 1e300
/// as 301 digits and 1e-300 as `0.000…1`, which buries the reason of a configuration error. A
/// number is a run of digits with at most one `.` that no letter, digit or `_` touches; it keeps
/// its value exactly (`1e300`, `1.7976931348623157e308`, `-` stays in front).
pub fn compact_numbers(message: &str) -> String {
    let bytes = message.as_bytes();
    let word = |b: u8| b.is_ascii_alphanumeric() || b == b'_';
    let mut out = String::with_capacity(message.len().min(256));
    let (mut i, mut copied) = (0, 0);
    while i < bytes.len() {
        if !bytes[i].is_ascii_digit() || (i > 0 && (word(bytes[i - 1]) || bytes[i - 1] == b'.')) {
            i += 1;
            continue;
        }
        let start = i;
        while i < bytes.len() && (bytes[i].is_ascii_digit() || bytes[i] == b'.') {
            i += 1;
        }
        if bytes[i - 1] == b'.' {
            i -= 1; // a full stop after the number
        }
        let run = &message[start..i];
        let touched = i < bytes.len() && word(bytes[i]);
        if run.len() > LONG_NUMBER_CHARS && !touched && run.matches('.').count() <= 1 {
            if let Ok(v) = run.parse::<f64>() {
                out.push_str(&message[copied..start]);
                out.push_str(&format!("{v:e}"));
                copied = i;
            }
        }
    }
    out.push_str(&message[copied..]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controls_are_escaped_and_long_text_is_cut() {
        assert_eq!(shown("a\u{1b}[31mb\n", 100), "a\\u{1b}[31mb\\n");
        assert_eq!(shown("abcdef", 3), "abc…");
        assert_eq!(shown("abc", 3), "abc");
        assert_eq!(shown("", 0), "");
    }

    #[test]
    fn c1_controls_separators_and_bidi_overrides_are_escaped() {
        // U+009B is CSI on a terminal that takes 8-bit controls; U+202E shows the rest of the
        // line reversed ("FIC101" would read as "101CIF"); U+2028 breaks the line in some viewers.
        assert_eq!(
            shown("a\u{9b}31m\u{202e}FIC\u{2028}x\u{7f}é", 100),
            "a\\u{9b}31m\\u{202e}FIC\\u{2028}x\\u{7f}é"
        );
        for c in ['\u{61c}', '\u{200f}', '\u{202a}', '\u{2066}', '\u{2069}'] {
            assert!(is_unsafe(c), "{c:?}");
            assert!(shown(&c.to_string(), 9).starts_with("\\u{"), "{c:?}");
        }
        for c in ['a', 'é', '€', '\u{200d}', ' ', '…'] {
            assert!(!is_unsafe(c), "{c:?}");
        }
    }

    #[test]
    fn long_numbers_are_shown_in_exponent_form() {
        let big = format!("{}", 1e300_f64);
        assert_eq!(big.len(), 301);
        assert_eq!(
            compact_numbers(&format!("must be at most 86400 s, got {big}")),
            "must be at most 86400 s, got 1e300"
        );
        assert_eq!(
            compact_numbers(&format!("floating point `{big}.0`, expected u32")),
            "floating point `1e300`, expected u32"
        );
        let tiny = format!("{}", -1e-300_f64);
        assert_eq!(compact_numbers(&format!("got {tiny}.")), "got -1e-300.");
        let max = format!("({}) and {}", f64::MAX, f64::MIN_POSITIVE);
        assert_eq!(
            compact_numbers(&max),
            "(1.7976931348623157e308) and 2.2250738585072014e-308"
        );
        // Integers, short numbers and digits inside words stay as they are.
        for s in [
            "18446744073709551615 ticks, 3600000 ms, 0.5, 1e300",
            "x123456789012345678901234567890 and 123456789012345678901234567890y",
            "1.2.3.4.5.6.7.8.9.10.11.12.13.14",
            "",
        ] {
            assert_eq!(compact_numbers(s), s);
        }
    }
}
