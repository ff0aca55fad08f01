//! The gateway's certificates, in async-opcua's PKI layout under `opcua.pki_dir`:
//!
//! ```text
//! own/cert.der         the server's certificate (DER), created at first start, `pki renew`
//! private/private.pem  its private key (mode 0600, directory 0700)
//! trusted/*.der        client application certificates allowed to connect
//! rejected/*.der       certificates of clients refused so far (an operator may trust them)
//! ```
//!
//! A client certificate is accepted only if the very same file is in `trusted/` (and is within
//! its validity period, with a key length fitting the policy); an unknown one is refused with
//! BadCertificateUntrusted and written to `rejected/`. `stictiond-gateway pki list|show|trust|
//! reject|renew` manage the directory; moving files by hand works as well (the server reads the
//! directory on every new session).

use super::access::escape;
use crate::config::OpcUaConfig;
use opcua::crypto::{CertificateStore, X509Data, X509};
use std::path::{Path, PathBuf};

/// The server's application URI (also the first SAN entry of its certificate).
pub const APPLICATION_URI: &str = "urn:stictiond:gateway:server";
/// The server's certificate, relative to `pki_dir`.
pub const OWN_CERT: &str = "own/cert.der";
/// The server's private key, relative to `pki_dir`.
pub const OWN_KEY: &str = "private/private.pem";

/// A PKI operation that failed.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PkiError(pub String);

fn err(s: impl Into<String>) -> PkiError {
    PkiError(s.into())
}

/// Host names and addresses for the server certificate's SAN: the listen address (unless a
/// wildcard), `opcua.host_names`; `localhost`, 127.0.0.1, ::1 and this machine's name and
/// addresses are added by the library.
fn san_addresses(cfg: &OpcUaConfig) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    if let Ok(a) = cfg.listen.parse::<std::net::SocketAddr>() {
        if !a.ip().is_unspecified() {
            out.push(a.ip().to_string());
        }
    }
    out.extend(cfg.host_names.iter().cloned());
    out
}

fn x509_data(cfg: &OpcUaConfig) -> X509Data {
    X509Data {
        key_size: 2048,
        common_name: "stictiond gateway".into(),
        organization: "stictiond".into(),
        organizational_unit: "gateway".into(),
        country: "DE".into(),
        state: "-".into(),
        alt_host_names: X509Data::alt_host_names(
            APPLICATION_URI,
            Some(san_addresses(cfg)),
            true,
            true,
            true,
        ),
        certificate_duration_days: cfg.certificate_days,
    }
}

/// Creates the directories (`private/` mode 0700).
pub fn ensure_dirs(pki: &Path) -> Result<(), PkiError> {
    use std::os::unix::fs::PermissionsExt;
    for d in ["own", "private", "trusted", "rejected"] {
        let p = pki.join(d);
        std::fs::create_dir_all(&p).map_err(|e| err(format!("{}: {e}", p.display())))?;
    }
    let private = pki.join("private");
    std::fs::set_permissions(&private, std::fs::Permissions::from_mode(0o700))
        .map_err(|e| err(format!("{}: {e}", private.display())))?;
    Ok(())
}

/// Creates the server's key and certificate (replacing any: `overwrite`), key mode 0600.
pub fn create_own(cfg: &OpcUaConfig, overwrite: bool) -> Result<X509, PkiError> {
    use std::os::unix::fs::PermissionsExt;
    let pki = Path::new(&cfg.pki_dir);
    ensure_dirs(pki)?;
    let (cert, key) = (pki.join(OWN_CERT), pki.join(OWN_KEY));
    if overwrite {
        let _ = std::fs::remove_file(&cert);
        let _ = std::fs::remove_file(&key);
    }
    let (x509, _pkey) =
        CertificateStore::create_certificate_and_key(&x509_data(cfg), overwrite, &cert, &key)
            .map_err(|e| {
                err(format!(
                    "creating the server certificate in {}: {e}",
                    pki.display()
                ))
            })?;
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600))
        .map_err(|e| err(format!("{}: {e}", key.display())))?;
    Ok(x509)
}

/// The server's certificate: read, or created if there is none yet. Returns it and whether it
/// was created now.
pub fn ensure_own(cfg: &OpcUaConfig) -> Result<(X509, bool), PkiError> {
    let pki = Path::new(&cfg.pki_dir);
    ensure_dirs(pki)?;
    let (cert, key) = (pki.join(OWN_CERT), pki.join(OWN_KEY));
    match (cert.is_file(), key.is_file()) {
        (true, true) => CertificateStore::read_cert(&cert)
            .map(|c| (c, false))
            .map_err(|e| err(format!("{}: {e}", cert.display()))),
        (false, false) => create_own(cfg, false).map(|c| (c, true)),
        _ => Err(err(format!(
            "{} and {} must both exist or both be missing (`stictiond-gateway pki renew` makes a new pair)",
            cert.display(),
            key.display()
        ))),
    }
}

/// Which list a certificate is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trust {
    /// `trusted/`.
    Trusted,
    /// `rejected/`.
    Rejected,
}

impl Trust {
    fn dir(self) -> &'static str {
        match self {
            Trust::Trusted => "trusted",
            Trust::Rejected => "rejected",
        }
    }
}

/// One certificate of the trust list.
#[derive(Debug, Clone)]
pub struct Entry {
    /// Its list.
    pub trust: Trust,
    /// Its file.
    pub path: PathBuf,
    /// SHA-1 thumbprint, hex.
    pub thumbprint: String,
    /// Subject (escaped).
    pub subject: String,
    /// Valid from, RFC 3339.
    pub not_before: String,
    /// Valid until, RFC 3339.
    pub not_after: String,
}

fn entry(trust: Trust, path: PathBuf) -> Option<Entry> {
    let c = CertificateStore::read_cert(&path).ok()?;
    Some(Entry {
        trust,
        thumbprint: c.thumbprint().as_hex_string(),
        subject: escape(&c.subject_name()),
        not_before: c
            .not_before()
            .map(|d| opcua::types::DateTime::from(d).to_rfc3339())
            .unwrap_or_else(|_| "?".into()),
        not_after: c
            .not_after()
            .map(|d| opcua::types::DateTime::from(d).to_rfc3339())
            .unwrap_or_else(|_| "?".into()),
        path,
    })
}

/// Every certificate in `trusted/` and `rejected/`, sorted by list and file name.
pub fn list(pki: &Path) -> Vec<Entry> {
    let mut out = Vec::new();
    for trust in [Trust::Trusted, Trust::Rejected] {
        let Ok(rd) = std::fs::read_dir(pki.join(trust.dir())) else {
            continue;
        };
        let mut paths: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "der"))
            .collect();
        paths.sort();
        out.extend(paths.into_iter().filter_map(|p| entry(trust, p)));
    }
    out
}

/// The one certificate whose thumbprint starts with `name`, or whose file name or subject contains
/// it (case-insensitive).
pub fn find(pki: &Path, name: &str) -> Result<Entry, PkiError> {
    let n = name.to_ascii_lowercase();
    let hits: Vec<Entry> = list(pki)
        .into_iter()
        .filter(|e| {
            e.thumbprint.to_ascii_lowercase().starts_with(&n)
                || e.path
                    .file_name()
                    .is_some_and(|f| f.to_string_lossy().to_ascii_lowercase().contains(&n))
                || e.subject.to_ascii_lowercase().contains(&n)
        })
        .collect();
    match hits.len() {
        1 => Ok(hits.into_iter().next().expect("one")),
        0 => Err(err(format!(
            "no certificate in {}/trusted or rejected matches {:?}",
            pki.display(),
            escape(name)
        ))),
        k => Err(err(format!(
            "{k} certificates match {:?}: give more of the thumbprint",
            escape(name)
        ))),
    }
}

/// Moves the certificate `name` to `to` (no-op if it is there already); returns its new entry.
pub fn move_to(pki: &Path, name: &str, to: Trust) -> Result<Entry, PkiError> {
    let e = find(pki, name)?;
    if e.trust == to {
        return Ok(e);
    }
    let file = e.path.file_name().expect("a file").to_owned();
    let dest = pki.join(to.dir()).join(file);
    std::fs::rename(&e.path, &dest)
        .map_err(|x| err(format!("{} -> {}: {x}", e.path.display(), dest.display())))?;
    Ok(Entry {
        trust: to,
        path: dest,
        ..e
    })
}

/// Adds a client certificate file (DER or PEM) to `trusted/`, under the name the library looks
/// for (`<common name> [<thumbprint>].der`); returns its entry.
pub fn add_trusted(pki: &Path, file: &Path) -> Result<Entry, PkiError> {
    ensure_dirs(pki)?;
    let bytes = std::fs::read(file).map_err(|e| err(format!("{}: {e}", file.display())))?;
    let cert = X509::from_der(&bytes)
        .or_else(|_| X509::from_pem(&bytes))
        .map_err(|e| {
            err(format!(
                "{}: not a DER or PEM certificate: {e}",
                file.display()
            ))
        })?;
    let name = CertificateStore::cert_file_name(&cert);
    let path = pki.join("trusted").join(&name);
    let der = cert
        .to_der()
        .map_err(|e| err(format!("{}: {e}", file.display())))?;
    std::fs::write(&path, der).map_err(|e| err(format!("{}: {e}", path.display())))?;
    let _ = std::fs::remove_file(pki.join("rejected").join(path.file_name().expect("a file")));
    entry(Trust::Trusted, path).ok_or_else(|| err("stored certificate unreadable"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn own_certificate_is_created_once_and_renewed_on_request() {
        let dir = std::env::temp_dir().join(format!("stictiond-pki-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = OpcUaConfig {
            pki_dir: dir.to_str().unwrap().into(),
            host_names: vec!["gw.plant.example".into()],
            ..OpcUaConfig::default()
        };
        let (c1, created) = ensure_own(&cfg).unwrap();
        assert!(created);
        c1.is_application_uri_valid(APPLICATION_URI).unwrap();
        c1.is_hostname_valid("gw.plant.example").unwrap();
        c1.is_hostname_valid("127.0.0.1").unwrap();
        let (c2, created) = ensure_own(&cfg).unwrap();
        assert!(!created);
        assert_eq!(c1.thumbprint(), c2.thumbprint());
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join(OWN_KEY))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o077, 0, "key mode {mode:o}");
        let c3 = create_own(&cfg, true).unwrap();
        assert_ne!(c1.thumbprint(), c3.thumbprint(), "renewed");
        // A trust-list round trip with the server's own certificate as a stand-in client.
        std::fs::copy(dir.join(OWN_CERT), dir.join("rejected/client.der")).unwrap();
        let e = find(&dir, "client").unwrap();
        assert_eq!(e.trust, Trust::Rejected);
        let t = move_to(&dir, &e.thumbprint[..8], Trust::Trusted).unwrap();
        assert_eq!(t.trust, Trust::Trusted);
        assert!(dir.join("trusted/client.der").is_file());
        assert_eq!(list(&dir).len(), 1);
        assert!(find(&dir, "nothing").is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
