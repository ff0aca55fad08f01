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
}
