//! Untrusted strings and numbers on their way to a human, fed what an attacker or a careless
//! generator of configuration files would feed them: control characters (ESC starts a terminal
//! escape sequence, a newline forges a log line), C1 controls and bidirectional overrides, values
//! of 100 000 characters, numbers such as 1e300 that `{}` writes with 301 digits, and file paths
//! that hold a newline or ESC. Every case is bounded (a few processes, no daemon, this machine).
//!
//! Asserted: a bad configuration ends with exit 78 and one line that names the key; every line
//! a human reads is one line, holds no control character and is bounded in length; numbers in it
//! are compact.

use std::process::{Command, Output, Stdio};

const STICTIOND: &str = env!("CARGO_BIN_EXE_stictiond");

/// Longest error line accepted from any of these cases, characters (the longest reason the
/// configuration has is about 200).
const MAX_LINE_CHARS: usize = 600;

/// The longest run of ASCII digits in `s`.
fn longest_digit_run(s: &str) -> usize {
    s.split(|c: char| !c.is_ascii_digit())
        .map(str::len)
        .max()
        .unwrap_or(0)
}

/// `line` is what a human may read: one line, no unsafe character, bounded, compact numbers.
fn assert_readable(line: &str, what: &str) {
    let line = line.strip_suffix('\n').unwrap_or(line);
    assert!(
        !line.chars().any(stictiond::text::is_unsafe),
        "{what}: raw control character in {:?}",
        cut(line)
    );
    assert!(
        line.chars().count() <= MAX_LINE_CHARS,
        "{what}: {} characters: {:?}",
        line.chars().count(),
        cut(line)
    );
    assert!(
        longest_digit_run(line) <= 24,
        "{what}: a number of {} digits in {:?}",
        longest_digit_run(line),
        cut(line)
    );
}

/// The first 300 characters of `s` (for a failure message).
fn cut(s: &str) -> String {
    s.chars().take(300).collect()
}

/// Runs `binary args…` without stdin.
fn run(binary: &str, args: &[&std::ffi::OsStr]) -> Output {
    Command::new(binary)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// A loop name with a control character, a C1 control, a bidi override or more than 64
/// characters is refused at load, with exit 78 and one line naming `loop[0].name`; an ordinary tag
/// with a space, a slash and a non-ASCII letter is taken. Before, every one was accepted, and the
/// name reached `stictiond status`'s table raw (ESC and all).
#[test]
fn a_loop_name_that_would_reach_a_terminal_raw_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.toml");
    let write = |name: &str| {
        let text = format!("[[loop]]\nid = 1\nname = {}\n", toml::Value::from(name));
        std::fs::write(&path, text).unwrap();
    };
    write("FIC 101/A-é");
    let out = run(STICTIOND, &["check-config".as_ref(), path.as_os_str()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let long = "F".repeat(65);
    for name in [
        "A\u{1b}[31mRED",
        "A\nFORGED",
        "bell\u{7}",
        "tab\tbed",
        "c1\u{9b}2J",
        "\u{202e}101CIF",
        "del\u{7f}",
        long.as_str(),
    ] {
        write(name);
        let out = run(STICTIOND, &["check-config".as_ref(), path.as_os_str()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(78), "{name:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{name:?}: {err}");
        assert!(err.contains(": loop[0].name: "), "{name:?}: {err}");
        assert_readable(&err, &format!("{name:?}"));
    }
}
