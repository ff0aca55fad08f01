//! The command-line tools around the daemon: `check-config` of the three binaries, `--help` with
//! examples for every subcommand, shell completions and man pages generated from the clap
//! definitions.

use crate::common::*;
use std::path::Path;

/// The visible subcommands of `binary`, read from its `--help`.
fn subcommands(binary: &str) -> Vec<String> {
    subcommands_of(binary, &[])
}

/// The subcommands `binary ARGS... --help` lists (without `help`).
fn subcommands_of(binary: &str, args: &[&str]) -> Vec<String> {
    let mut a = args.to_vec();
    a.push("--help");
    let out = run(bin(binary), &a);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let mut in_commands = false;
    let mut subs = Vec::new();
    for line in text.lines() {
        if line == "Commands:" {
            in_commands = true;
            continue;
        }
        if in_commands {
            if line.trim().is_empty() {
                break;
            }
            // Continuation lines of a wrapped description are indented further.
            if line.starts_with("   ") {
                continue;
            }
            let name = line.split_whitespace().next().unwrap().to_string();
            if name != "help" {
                subs.push(name);
            }
        }
    }
    assert!(
        !args.is_empty() || subs.len() >= 2,
        "{binary} --help lists its subcommands:\n{text}"
    );
    subs
}

#[test]
fn every_subcommand_help_has_an_example() {
    for binary in ["stictiond", "stictiond-gateway", "plantsim"] {
        let mut subs = subcommands(binary);
        subs.extend(["completions".to_string(), "man".to_string()]);
        for sub in subs {
            let out = run(bin(binary), &[&sub, "--help"]);
            assert!(out.status.success(), "{binary} {sub} --help");
            let text = String::from_utf8(out.stdout).unwrap();
            assert!(
                text.contains(&format!("Example: {binary} {sub}"))
                    || text.contains(&format!("Examples:\n  {binary} {sub}")),
                "{binary} {sub} --help needs an example:\n{text}"
            );
        }
    }
}

/// `check-config FILE` prints a valid configuration; printing that again gives the same text.
fn check_config_round_trips(binary: &str, file: &Path) {
    let out = run(bin(binary), &["check-config", file.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{binary} check-config {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let first = String::from_utf8(out.stdout).unwrap();
    assert!(first.starts_with(&format!("# {}: valid", file.display())));
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("effective.toml");
    std::fs::write(&again, &first).unwrap();
    let out = run(bin(binary), &["check-config", again.to_str().unwrap()]);
    assert!(out.status.success());
    let second = String::from_utf8(out.stdout).unwrap();
    let body = |s: &str| s.lines().skip(1).collect::<Vec<_>>().join("\n");
    assert_eq!(
        body(&first),
        body(&second),
        "{binary}: the effective configuration is a fixed point"
    );
}

#[test]
fn check_config_prints_the_effective_configuration_of_every_kind() {
    check_config_round_trips("stictiond", &root().join("config/stictiond.toml"));
    check_config_round_trips("stictiond-gateway", &root().join("config/gateway.toml"));
    for f in ["plantsim.toml", "paper.toml"] {
        check_config_round_trips("plantsim", &root().join("config").join(f));
    }
    // Defaults are filled in: a minimal plant config prints keys it did not give.
    let dir = tempfile::tempdir().unwrap();
    let minimal = dir.path().join("m.toml");
    std::fs::write(
        &minimal,
        "[controller]\nkc = 0.2\nti = 10.0\n[valve]\ns = 5.0\nj = 4.0\n[process]\ngain = 3.0\ntime_constant = 10.0\n",
    )
    .unwrap();
    let out = run(
        bin("plantsim"),
        &["check-config", minimal.to_str().unwrap()],
    );
    let text = String::from_utf8(out.stdout).unwrap();
    for key in [
        "samples = 1000",
        "model = \"choudhury\"",
        "lockstep_timeout_ms = 1000",
    ] {
        assert!(text.contains(key), "{key} in\n{text}");
    }
    // A bad one: exit 78, one line naming the key, for either binary.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[controller]\nkc = 0.2\nti = -1.0\n[valve]\ns = 5.0\nj = 4.0\n[process]\ngain = 3.0\ntime_constant = 10.0\n").unwrap();
    let out = run(bin("plantsim"), &["check-config", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(78));
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("controller.ti"), "{err}");
    std::fs::write(&bad, "[daemon]\nstale_ticks = 0\n[[loop]]\nid = 1\n").unwrap();
    let out = run(bin("stictiond"), &["check-config", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8(out.stderr)
        .unwrap()
        .contains("daemon.stale_ticks"));
}

#[test]
fn completions_know_every_subcommand() {
    for binary in ["stictiond", "stictiond-gateway", "plantsim"] {
        let subs = subcommands(binary);
        for shell in ["bash", "zsh", "fish", "elvish", "powershell"] {
            let out = run(bin(binary), &["completions", shell]);
            assert!(out.status.success(), "{binary} completions {shell}");
            let text = String::from_utf8(out.stdout).unwrap();
            for sub in &subs {
                assert!(
                    text.contains(sub.as_str()),
                    "{binary} completions {shell} lacks {sub}"
                );
            }
        }
    }
    let out = run(bin("stictiond"), &["completions", "tcsh"]);
    assert_eq!(out.status.code(), Some(2), "unknown shell is a usage error");
}

#[test]
fn man_pages_cover_every_subcommand() {
    let dir = tempfile::tempdir().unwrap();
    for binary in ["stictiond", "stictiond-gateway", "plantsim"] {
        let out = run(bin(binary), &["man", "--out", dir.path().to_str().unwrap()]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mut expected = vec![format!("{binary}.1")];
        // One page per subcommand, and one per subcommand of a subcommand (`pki list`).
        for s in subcommands(binary) {
            expected.push(format!("{binary}-{s}.1"));
            expected.extend(
                subcommands_of(binary, &[&s])
                    .iter()
                    .map(|n| format!("{binary}-{s}-{n}.1")),
            );
        }
        for page in &expected {
            let text = std::fs::read_to_string(dir.path().join(page))
                .unwrap_or_else(|e| panic!("{page}: {e}"));
            assert!(
                text.starts_with(".ie \\n(.g .ds Aq") || text.contains(".TH"),
                "{page} is roff"
            );
        }
        let listed: Vec<String> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| {
                Path::new(l)
                    .file_name()
                    .unwrap()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        let mut want = expected.clone();
        want.sort();
        assert_eq!(listed, want, "{binary} man --out lists what it wrote");
        // Without --out: the main page on stdout.
        let out = run(bin(binary), &["man"]);
        let text = String::from_utf8(out.stdout).unwrap();
        assert!(text.contains(&format!(".TH {binary} 1")), "{text}");
    }
}
