//! Untrusted strings and numbers on their way to a human, fed what an attacker or a careless
//! generator of configuration files would feed them: control characters (ESC starts a terminal
//! escape sequence, a newline forges a log line), C1 controls and bidirectional overrides, values
//! of 100 000 characters, numbers such as 1e300 that `{}` writes with 301 digits, and file paths
//! that hold a newline or ESC. Every case is bounded (a few processes, no daemon, this machine).
//!
//! Asserted: a bad configuration ends with exit 78 and one line that names the key; every line
//! a human reads is one line, holds no control character and is bounded in length; numbers in it
//! are compact.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use stictiond::config::{parse, DaemonConfig, GatewayConfig, SimConfig};

const STICTIOND: &str = env!("CARGO_BIN_EXE_stictiond");
const PLANTSIM: &str = env!("CARGO_BIN_EXE_plantsim");
const GATEWAY: &str = env!("CARGO_BIN_EXE_stictiond-gateway");

/// Longest error line accepted from any of these cases, characters (the longest reason the
/// configuration has is about 200).
const MAX_LINE_CHARS: usize = 600;

/// Control characters, C1, a bidi override, a line separator, and a long tail.
fn hostile_string() -> String {
    format!(
        "A\u{1b}[31mRED\u{1b}]0;owned\u{7}\nFORGED\r\u{9b}2J\u{202e}\u{2028}{}",
        "x".repeat(100_000)
    )
}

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

/// Every leaf of `v` with its dotted path (`loop[0].auto.window`), as the configuration's errors
/// write keys.
fn leaves(v: &toml::Value, path: &str, out: &mut Vec<(String, toml::Value)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                leaves(x, &p, out);
            }
        }
        toml::Value::Array(a) if a.iter().any(|x| x.is_table()) => {
            for (i, x) in a.iter().enumerate() {
                leaves(x, &format!("{path}[{i}]"), out);
            }
        }
        other => out.push((path.to_string(), other.clone())),
    }
}

/// `doc` with the leaf at `path` set to `value`.
fn with_leaf(doc: &toml::Value, path: &str, value: toml::Value) -> toml::Value {
    let mut doc = doc.clone();
    let mut at = &mut doc;
    for part in path.split('.') {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
            None => (part, None),
        };
        at = at.get_mut(name).unwrap();
        if let Some(i) = index {
            at = at.get_mut(i).unwrap();
        }
    }
    *at = value;
    doc
}

/// The effective configuration of `text` (every default filled in), as a TOML document.
fn effective<T: serde::de::DeserializeOwned + serde::Serialize + stictiond::config::Validate>(
    text: &str,
) -> toml::Value {
    let cfg: T = parse(text, "base.toml").unwrap();
    toml::Value::try_from(&cfg).unwrap()
}

fn example(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
}

/// Parses and validates a configuration's text: `Err` with the error line.
type Check = fn(&str) -> Result<(), String>;

/// Every configuration the binaries read, with every optional part present: the daemon with a
/// fixed-compensator loop, a sinusoid loop and an auto loop; the simulator with `[hil]` and its
/// gateway client; the gateway.
fn every_config() -> Vec<(&'static str, toml::Value, Check)> {
    fn check<T: serde::de::DeserializeOwned + stictiond::config::Validate>(
        text: &str,
    ) -> Result<(), String> {
        parse::<T>(text, "c.toml").map(|_| ()).map_err(|e| {
            assert!(!e.key().is_empty(), "an error that names no key: {e}");
            e.to_string()
        })
    }
    let daemon = format!(
        "{}\n[[loop]]\nid = 2\nname = \"S2\"\ncompensator = {{ method = \"sinusoid\", amplitude = 1.0, \
         multiplier = 8.0, period = 40.0 }}\n[[loop]]\nid = 3\nname = \"A3\"\n[loop.auto]\n\
         [[loop]]\nid = 4\ncompensator = {{ method = \"sinusoid\", amplitude = 1.0, omega = 0.2 }}\n\
         enable_at_seq = 5\n",
        example("stictiond.toml")
    );
    let sim = format!(
        "{}\n[hil]\ntransport = \"opcua\"\n[hil.gateway]\nopcua_objects = [\"LOOP1\"]\n",
        example("paper.toml")
    );
    vec![
        (
            "daemon",
            effective::<DaemonConfig>(&daemon),
            check::<DaemonConfig>,
        ),
        (
            "simulator",
            effective::<SimConfig>(&sim),
            check::<SimConfig>,
        ),
        (
            "gateway",
            effective::<GatewayConfig>(&example("gateway.toml")),
            check::<GatewayConfig>,
        ),
    ]
}

/// Every number of every configuration set to ±1e300, 1e-300 and f64::MAX (an integer key gets
/// them as floats): the error, if any, names a key, is one bounded line and shows the number
/// compactly. Before, `{}` wrote 1e300 with 301 digits into the reason ("got 1000…000"), and so
/// did serde's "invalid type: floating point `1000…000.0`, expected u32".
#[test]
fn every_number_in_a_config_error_is_compact() {
    let mut refused = 0;
    for (what, doc, check) in every_config() {
        let mut all = Vec::new();
        leaves(&doc, "", &mut all);
        let numbers: Vec<String> = all
            .into_iter()
            .filter(|(_, v)| v.is_float() || v.is_integer())
            .map(|(p, _)| p)
            .collect();
        assert!(numbers.len() > 10, "{what}: {} numbers", numbers.len());
        for path in &numbers {
            for x in [1e300, -1e300, 1e-300, f64::MAX] {
                let text = toml::to_string(&with_leaf(&doc, path, toml::Value::Float(x))).unwrap();
                if let Err(e) = check(&text) {
                    refused += 1;
                    assert_readable(&e, &format!("{what} {path} = {x:e}"));
                }
            }
        }
    }
    assert!(
        refused > 100,
        "only {refused} cases refused: the check checks little"
    );
}

/// Every string of every configuration set to one with ESC, BEL, a newline, C1, a bidi override
/// and 100 000 more characters: it is refused (no string a human reads may hold them), with one
/// bounded line without a control character. Before, `{:?}` of the value put all 100 000
/// characters into the line, and paths, endpoints, OPC UA object names and paper-case labels
/// were accepted (to reach logs, reports and `check-config` raw).
#[test]
fn every_string_in_a_config_error_is_escaped_and_bounded() {
    let hostile = hostile_string();
    let mut refused = 0;
    let mut accepted = Vec::new();
    for (what, doc, check) in every_config() {
        let mut all = Vec::new();
        leaves(&doc, "", &mut all);
        for (path, v) in all {
            let value = match v {
                toml::Value::String(_) => toml::Value::String(hostile.clone()),
                toml::Value::Array(a) if a.iter().all(toml::Value::is_str) => {
                    toml::Value::Array(vec![toml::Value::String(hostile.clone())])
                }
                _ => continue,
            };
            let text = toml::to_string(&with_leaf(&doc, &path, value)).unwrap();
            match check(&text) {
                Err(e) => {
                    refused += 1;
                    assert_readable(&e, &format!("{what} {path}"));
                }
                // A string taken as it is must not be one that reaches a human raw.
                Ok(()) => accepted.push(format!("{what} {path}")),
            }
        }
    }
    assert!(accepted.is_empty(), "accepted: {accepted:?}");
    assert!(refused > 10, "only {refused} cases");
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

/// A configuration file whose path holds a newline and ESC (missing, unreadable as TOML, or
/// invalid): the error line shows the path escaped. Before, the path went to stderr raw: a name
/// like `x\n2026-… ERROR forged` printed a second, forged line.
#[test]
fn a_config_path_with_control_characters_is_shown_escaped() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir
        .path()
        .join("etc\n2026-12-22T00:00:00Z ERROR forged \u{1b}[31m");
    std::fs::create_dir(&sub).unwrap();
    let cases: [(&str, Option<&str>); 3] = [
        ("missing.toml", None),
        ("syntax.toml", Some("[[loop]\n")),
        (
            "invalid.toml",
            Some("[[loop]]\nid = 1\nsample_time = -1.0\n"),
        ),
    ];
    for (file, text) in cases {
        let path = sub.join(file);
        if let Some(t) = text {
            std::fs::write(&path, t).unwrap();
        }
        for binary in [STICTIOND, PLANTSIM, GATEWAY] {
            let out = run(binary, &["check-config".as_ref(), path.as_os_str()]);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_ne!(out.status.code(), Some(0), "{binary} {file}: {err}");
            assert_eq!(err.lines().count(), 1, "{binary} {file}: {err:?}");
            assert!(err.contains("etc\\n2026"), "{binary} {file}: {err:?}");
            assert_readable(&err, &format!("{binary} {file}"));
        }
    }
}

/// `stictiond ctl --compensator` given ESC, a newline, 100 000 characters or 1e300: the usage
/// error (exit 2, before any daemon is asked) is one bounded line without a control character.
/// Before, toml's "unknown variant `…`" carried the argument into the line raw and whole.
#[test]
fn a_ctl_argument_is_echoed_escaped_and_bounded() {
    let hostile = hostile_string();
    let args = [
        format!("method = {}", toml::Value::from(hostile.as_str())),
        format!(
            "method = \"knocker\", {} = 1",
            toml::Value::from(hostile.as_str())
        ),
        "method = \"knocker\", amplitude = -1e300, pulse_width = 2, pulse_interval = 5".into(),
        "method = \"sinusoid\", amplitude = 1, omega = -1e-300".into(),
        "method = \"sinusoid\", amplitude = 1, multiplier = 1e300, period = -1e-300".into(),
        format!("method = \"knocker\"\n{}", "\u{1b}[2J".repeat(1000)),
    ];
    for a in &args {
        let out = run(
            STICTIOND,
            &[
                "ctl".as_ref(),
                "--timeout".as_ref(),
                "0.2".as_ref(),
                "--loop".as_ref(),
                "1".as_ref(),
                "--compensator".as_ref(),
                a.as_ref(),
            ],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{}: {err:?}", cut(a));
        assert_eq!(err.lines().count(), 1, "{}: {err:?}", cut(a));
        assert_readable(&err, &cut(a));
    }
}

/// `stictiond status`'s and `ctl`'s `--namespace`, `--prefix` and `--root-path` are checked as the
/// config's `[ipc]` keys are: a bad value is a usage error (exit 2) with one readable line naming
/// the flag, and a refused root path is not created. The `STICTIOND_IOX2_PREFIX` variable is
/// checked as `ipc.prefix` is. Before, the flags went to iceoryx2 unchecked: a namespace with ESC
/// or `/` or of 100 000 characters, and a relative root path (created in the working directory),
/// were taken.
#[test]
fn a_target_flag_is_checked_as_its_config_key_is() {
    let hostile = hostile_string();
    let dir = tempfile::tempdir().unwrap();
    let fresh = dir.path().join("never-created");
    let relative = "stictiond-relative-root-never-created";
    let flags: [(&str, std::ffi::OsString); 8] = [
        ("--namespace", hostile.as_str().into()),
        ("--namespace", "a/b".into()),
        ("--namespace", "".into()),
        ("--prefix", hostile.as_str().into()),
        ("--prefix", "../x".into()),
        ("--root-path", relative.into()),
        (
            "--root-path",
            format!("{}/\u{1b}[2J", fresh.display()).into(),
        ),
        ("--root-path", format!("/{}", "r".repeat(200)).into()),
    ];
    for (flag, value) in &flags {
        for command in [&["status"][..], &["ctl", "--loop", "1", "--disable"][..]] {
            let mut args: Vec<&std::ffi::OsStr> = command.iter().map(|a| a.as_ref()).collect();
            let tail: [&std::ffi::OsStr; 4] = [
                "--timeout".as_ref(),
                "0.2".as_ref(),
                flag.as_ref(),
                value.as_ref(),
            ];
            args.extend(tail);
            let out = run(STICTIOND, &args);
            let err = String::from_utf8_lossy(&out.stderr);
            let what = format!("{command:?} {flag} {}", cut(&value.to_string_lossy()));
            assert_eq!(out.status.code(), Some(2), "{what}: {err:?}");
            assert_eq!(err.lines().count(), 1, "{what}: {err:?}");
            assert!(err.contains(flag), "{what}: {err:?}");
            assert_readable(&err, &what);
        }
    }
    assert!(!fresh.exists() && !Path::new(relative).exists());
    for bad in [hostile.as_str(), "../x", "a-b"] {
        let out = Command::new(STICTIOND)
            .args(["status", "--timeout", "0.2"])
            .env("STICTIOND_IOX2_PREFIX", bad)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{}: {err:?}", cut(bad));
        assert!(
            err.contains("STICTIOND_IOX2_PREFIX"),
            "{}: {err:?}",
            cut(bad)
        );
        assert_readable(&err, &cut(bad));
    }
}

/// A simulator configuration with a clear-text OPC UA password is refused (exit 78, the key named,
/// the password not echoed), by `check-config` and by `run`: the password belongs in the file that
/// `hil.gateway.opcua_password_file` names. Before, `check-config` printed it on stdout, and the
/// config file held it in clear text.
#[test]
fn a_clear_text_opcua_password_in_the_simulator_config_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pw.toml");
    let text = format!(
        "{}\n[hil]\ntransport = \"opcua\"\n[hil.gateway]\nopcua_user = \"op\"\n\
         opcua_password = \"s3cret-pw-4711\"\n",
        example("paper.toml")
    );
    std::fs::write(&path, text).unwrap();
    for args in [
        vec!["check-config".as_ref(), path.as_os_str()],
        vec!["run".as_ref(), "--config".as_ref(), path.as_os_str()],
    ] {
        let out = run(PLANTSIM, &args);
        let (stdout, stderr) = (
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
        );
        assert_eq!(out.status.code(), Some(78), "{args:?}: {stderr}");
        // The clear-text key itself is named (not only the pairing of user and password file).
        assert!(
            stderr.contains("hil.gateway.opcua_password: a clear-text password"),
            "{stderr}"
        );
        assert!(stderr.contains("opcua_password_file"), "{stderr}");
        assert!(!stdout.contains("s3cret-pw-4711") && !stderr.contains("s3cret-pw-4711"));
    }
    // With the password in a file, check-config is valid and prints the file's name only.
    let pw = dir.path().join("op.pw");
    std::fs::write(&pw, "s3cret-pw-4711\n").unwrap();
    let text = format!(
        "{}\n[hil]\ntransport = \"opcua\"\n[hil.gateway]\nopcua_user = \"op\"\n\
         opcua_password_file = \"{}\"\n",
        example("paper.toml"),
        pw.display()
    );
    std::fs::write(&path, text).unwrap();
    let out = run(PLANTSIM, &["check-config".as_ref(), path.as_os_str()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("opcua_password_file"), "{stdout}");
    assert!(!stdout.contains("s3cret-pw-4711"), "{stdout}");
}
