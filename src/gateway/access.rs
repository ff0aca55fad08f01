//! Who may talk to the gateway: client address rules (addresses and CIDR ranges), password hashes
//! (argon2), the failed-login lock-out, and escaping of untrusted strings for the log.

use argon2::password_hash::{rand_core::OsRng, PasswordHash, PasswordHasher, SaltString};
use argon2::{Argon2, PasswordVerifier};
use std::collections::HashMap;
use std::hash::Hash;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One allowlist entry: an address, or a CIDR range (`10.0.0.0/24`, `fd00::/8`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AddrRule {
    net: IpAddr,
    prefix: u8,
}

impl AddrRule {
    /// Parses `10.0.0.5`, `10.0.0.0/24`, `::1` or `fd00::/8`.
    pub fn parse(s: &str) -> Result<AddrRule, String> {
        let bad = || format!("must be an IP address or CIDR range (10.0.0.0/24), got {s:?}");
        let (addr, prefix) = match s.split_once('/') {
            Some((a, p)) => (a, Some(p.parse::<u8>().map_err(|_| bad())?)),
            None => (s, None),
        };
        let net: IpAddr = addr.trim().parse().map_err(|_| bad())?;
        let max = if net.is_ipv4() { 32 } else { 128 };
        let prefix = prefix.unwrap_or(max);
        if prefix > max {
            return Err(bad());
        }
        Ok(AddrRule { net, prefix })
    }

    /// Whether `ip` lies in this range (an IPv4-mapped IPv6 address counts as IPv4).
    pub fn matches(&self, ip: IpAddr) -> bool {
        let ip = match ip {
            IpAddr::V6(v6) => v6.to_ipv4_mapped().map_or(ip, IpAddr::V4),
            v4 => v4,
        };
        match (self.net, ip) {
            (IpAddr::V4(n), IpAddr::V4(a)) => {
                let mask = u32::MAX.checked_shl(32 - self.prefix as u32).unwrap_or(0);
                u32::from(n) & mask == u32::from(a) & mask
            }
            (IpAddr::V6(n), IpAddr::V6(a)) => {
                let mask = u128::MAX.checked_shl(128 - self.prefix as u32).unwrap_or(0);
                u128::from(n) & mask == u128::from(a) & mask
            }
            _ => false,
        }
    }
}

/// A list of [`AddrRule`]s.
#[derive(Debug, Clone, Default)]
pub struct AddrList(Vec<AddrRule>);

impl AddrList {
    /// Parses every entry (the configuration was validated: a bad entry is skipped).
    pub fn new(entries: &[String]) -> AddrList {
        AddrList(
            entries
                .iter()
                .filter_map(|e| AddrRule::parse(e).ok())
                .collect(),
        )
    }

    /// Whether any rule matches `ip`.
    pub fn contains(&self, ip: IpAddr) -> bool {
        self.0.iter().any(|r| r.matches(ip))
    }
}

fn argon2() -> Argon2<'static> {
    Argon2::default()
}

/// The argon2id hash (PHC string) of `password`, with a fresh random salt.
pub fn hash_password(password: &str) -> Result<String, String> {
    let salt = SaltString::generate(&mut OsRng);
    argon2()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| format!("hashing failed: {e}"))
}

/// Checks that `hash` is an argon2 PHC string (never says anything about the hash's content).
pub fn check_hash(hash: &str) -> Result<(), String> {
    match PasswordHash::new(hash.trim()) {
        Ok(h) if h.algorithm.as_str().starts_with("argon2") && h.hash.is_some() => Ok(()),
        _ => Err(
            "must be an argon2 hash ($argon2id$v=19$...) from `stictiond-gateway hash-password`"
                .into(),
        ),
    }
}

/// Whether `password` matches `hash` (constant-time comparison, argon2's cost).
pub fn verify_password(password: &str, hash: &str) -> bool {
    PasswordHash::new(hash.trim())
        .map(|h| argon2().verify_password(password.as_bytes(), &h).is_ok())
        .unwrap_or(false)
}

/// A hash no password matches, checked for unknown user names so that they cost the same time.
pub const DUMMY_HASH: &str =
    "$argon2id$v=19$m=19456,t=2,p=1$c3RpY3Rpb25kLWR1bW15$Gd3HUyXOqJ2hv4hMqvuVhYwiBEvmYUM7IQXrLTQhOT0";

/// `s` as it may appear in a log line: quotes and backslashes escaped (the value goes inside a
/// quoted log field), then [`stictiond_core::text::shown`]: control characters (newline, ESC, …),
/// line separators and bidirectional-text controls escaped, at most 128 characters (then `…`).
/// Untrusted strings (user names, certificate subjects, node ids) go through this before they are
/// logged.
pub fn escape(s: &str) -> String {
    let quoted = s.replace('\\', "\\\\").replace('"', "\\\"");
    stictiond_core::text::shown(&quoted, 128)
}

/// Failed logins per key (a client address or user name): after `max_failures` within the lock-out
/// time, the key is refused for `lockout`; a success clears it. At most [`LoginGuard::CAPACITY`]
/// keys are tracked (the oldest are forgotten first), so a flood of keys costs bounded memory.
#[derive(Debug)]
pub struct LoginGuard<K> {
    max_failures: u32,
    lockout: Duration,
    keys: Mutex<HashMap<K, Failures>>,
}

#[derive(Debug, Clone, Copy)]
struct Failures {
    count: u32,
    last: Instant,
    locked_until: Option<Instant>,
}

/// What the guard says about a key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Not locked: check the credentials.
    Open,
    /// Locked for this much longer.
    Locked(Duration),
}

impl<K: Hash + Eq + Clone> LoginGuard<K> {
    /// Most keys tracked at once.
    pub const CAPACITY: usize = 4096;

    /// A guard locking a key out for `lockout` after `max_failures` failures.
    pub fn new(max_failures: u32, lockout: Duration) -> Self {
        LoginGuard {
            max_failures: max_failures.max(1),
            lockout,
            keys: Mutex::new(HashMap::new()),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<K, Failures>> {
        self.keys.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Whether `key` may try now.
    pub fn check(&self, key: &K, now: Instant) -> Verdict {
        match self.lock().get(key).and_then(|f| f.locked_until) {
            Some(until) if until > now => Verdict::Locked(until - now),
            _ => Verdict::Open,
        }
    }

    /// Records a failure; returns the number of failures in a row and whether `key` is locked now.
    pub fn failed(&self, key: &K, now: Instant) -> (u32, bool) {
        let mut keys = self.lock();
        if keys.len() >= Self::CAPACITY && !keys.contains_key(key) {
            keys.retain(|_, f| f.locked_until.is_some_and(|u| u > now));
            if keys.len() >= Self::CAPACITY {
                if let Some(oldest) = keys
                    .iter()
                    .min_by_key(|(_, f)| f.last)
                    .map(|(k, _)| k.clone())
                {
                    keys.remove(&oldest);
                }
            }
        }
        let f = keys.entry(key.clone()).or_insert(Failures {
            count: 0,
            last: now,
            locked_until: None,
        });
        // Failures older than the lock-out time are forgotten; so is an expired lock-out.
        if now.duration_since(f.last) > self.lockout || f.locked_until.is_some_and(|u| u <= now) {
            f.count = 0;
            f.locked_until = None;
        }
        f.count += 1;
        f.last = now;
        if f.count >= self.max_failures {
            f.locked_until = Some(now + self.lockout);
        }
        (f.count, f.locked_until.is_some())
    }

    /// Records a success: the key's failures are forgotten.
    pub fn succeeded(&self, key: &K) {
        self.lock().remove(key);
    }
}

/// Where a secret file named in a config is: as written if absolute, else in
/// `$CREDENTIALS_DIRECTORY` (systemd's `LoadCredential=`), or the working directory without one.
pub fn credential_path(file: &str) -> std::path::PathBuf {
    let p = std::path::Path::new(file);
    match std::env::var_os("CREDENTIALS_DIRECTORY") {
        Some(dir) if p.is_relative() => std::path::Path::new(&dir).join(p),
        _ => p.to_path_buf(),
    }
}

/// Whether a secret file may be read by users other than its owner (group or others), and its
/// mode; `None` if it cannot be examined.
pub fn readable_by_others(path: &std::path::Path) -> Option<(bool, u32)> {
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(path).ok()?.permissions().mode() & 0o777;
    Some((mode & 0o044 != 0, mode))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_match_addresses_and_ranges() {
        let r = AddrRule::parse("10.1.2.0/24").unwrap();
        assert!(r.matches("10.1.2.77".parse().unwrap()));
        assert!(!r.matches("10.1.3.1".parse().unwrap()));
        assert!(r.matches("::ffff:10.1.2.3".parse().unwrap()));
        let one = AddrRule::parse("127.0.0.1").unwrap();
        assert!(one.matches("127.0.0.1".parse().unwrap()));
        assert!(!one.matches("127.0.0.2".parse().unwrap()));
        assert!(AddrRule::parse("0.0.0.0/0")
            .unwrap()
            .matches("8.8.8.8".parse().unwrap()));
        assert!(AddrRule::parse("fd00::/8")
            .unwrap()
            .matches("fd12::1".parse().unwrap()));
        assert!(!AddrRule::parse("fd00::/8")
            .unwrap()
            .matches("10.0.0.1".parse().unwrap()));
        for bad in ["10.0.0.0/33", "host", "10.0.0.0/", "::1/129", ""] {
            assert!(AddrRule::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn hashes_verify_only_their_password() {
        let h = hash_password("s3cret-pw").unwrap();
        check_hash(&h).unwrap();
        assert!(h.starts_with("$argon2id$"));
        assert!(verify_password("s3cret-pw", &h));
        assert!(!verify_password("s3cret-pwx", &h));
        assert!(!verify_password("", &h));
        check_hash(DUMMY_HASH).unwrap();
        assert!(!verify_password("", DUMMY_HASH));
        assert!(check_hash("s3cret-pw").is_err());
        assert!(check_hash("$2b$12$abcdefghijklmnopqrstuv").is_err());
    }

    #[test]
    fn escape_keeps_one_line() {
        let forged = "op\n2026-01-01T00:00:00Z ERROR FORGED-LINE \u{1b}[31mred\"";
        let e = escape(forged);
        assert!(
            !e.contains('\n') && !e.contains('\u{1b}') && !e.contains("\"red"),
            "{e}"
        );
        assert!(e.contains("\\n") && e.contains("\\u{1b}"), "{e}");
        assert_eq!(escape(&"x".repeat(500)).chars().count(), 129);
        assert_eq!(escape("operator"), "operator");
        assert_eq!(escape("a\\b \"c\""), "a\\\\b \\\"c\\\"");
        // Bidirectional-text controls too: U+202E would show the rest of the line reversed.
        assert_eq!(escape("op\u{202e}x"), "op\\u{202e}x");
    }

    #[test]
    fn lockout_after_n_failures_for_t_then_open_again() {
        let g = LoginGuard::new(3, Duration::from_secs(10));
        let t0 = Instant::now();
        let (a, b) = ("a".to_string(), "b".to_string());
        assert_eq!(g.failed(&a, t0), (1, false));
        assert_eq!(g.failed(&a, t0), (2, false));
        assert_eq!(g.check(&a, t0), Verdict::Open);
        assert_eq!(g.failed(&a, t0), (3, true));
        assert!(matches!(
            g.check(&a, t0 + Duration::from_secs(9)),
            Verdict::Locked(_)
        ));
        assert_eq!(g.check(&b, t0), Verdict::Open, "other keys unaffected");
        assert_eq!(g.check(&a, t0 + Duration::from_secs(11)), Verdict::Open);
        assert_eq!(
            g.failed(&a, t0 + Duration::from_secs(11)),
            (1, false),
            "starts again"
        );
        g.succeeded(&a);
        assert_eq!(g.failed(&a, t0 + Duration::from_secs(12)), (1, false));
        for i in 0..(LoginGuard::<String>::CAPACITY + 10) {
            g.failed(&format!("k{i}"), t0);
        }
        assert!(g.lock().len() <= LoginGuard::<String>::CAPACITY);
    }
}
