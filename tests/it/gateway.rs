//! Integration tests of `stictiond-gateway` as a real process between a DCS and the daemon.
//!
//! The DCS is played by clients this project did not write: pymodbus and asyncua, driven by the
//! scripts under tests/clients/ (installed by `.ci/run`). The plant simulator talks to the gateway
//! over Modbus and OPC UA for the whole chain. Loopback only.

use crate::common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Event trigger: each OP write is answered at once; 100 ms deadline ticks keep the heartbeat going.
const EVENT: &str =
    "tick_period_ms = 100\ntrigger = \"event\"\nstale_ticks = 100\nsummary_interval_s = 0";

/// A TCP port that was free a moment ago.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The Python that runs the clients: `$STICTIOND_TEST_PYTHON`, else `python3`; on first use the
/// pinned clients (tests/clients/requirements.txt) are installed if that Python lacks them — with
/// pip, or into a virtualenv under target/ when the system Python refuses — so `cargo test` needs no
/// separate set-up step on a fresh machine.
fn python() -> String {
    static PYTHON: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PYTHON
        .get_or_init(|| {
            let base = std::env::var("STICTIOND_TEST_PYTHON").unwrap_or_else(|_| "python3".into());
            let has_clients = |py: &str| {
                Command::new(py)
                    .args(["-c", "import pymodbus, asyncua, cryptography"])
                    .status()
                    .is_ok_and(|s| s.success())
            };
            if has_clients(&base) {
                return base;
            }
            let req = concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/clients/requirements.txt"
            );
            let quiet = ["--quiet", "--disable-pip-version-check"];
            let pip = |py: &str| {
                Command::new(py)
                    .args(["-m", "pip", "install"])
                    .args(quiet)
                    .args(["-r", req])
                    .status()
                    .is_ok_and(|s| s.success())
            };
            if pip(&base) && has_clients(&base) {
                return base;
            }
            let venv = concat!(env!("CARGO_MANIFEST_DIR"), "/target/py-clients");
            let venv_py = format!("{venv}/bin/python3");
            if !std::path::Path::new(&venv_py).exists() {
                let _ = Command::new(&base).args(["-m", "venv", venv]).status();
            }
            if has_clients(&venv_py) || (pip(&venv_py) && has_clients(&venv_py)) {
                return venv_py;
            }
            base
        })
        .clone()
}

fn python_clients_installed() {
    let ok = Command::new(python())
        .args(["-c", "import pymodbus, asyncua, cryptography"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} with pymodbus and asyncua is needed and could not be installed: \
         pip install -r tests/clients/requirements.txt, or set STICTIOND_TEST_PYTHON",
        python()
    );
}

/// Runs `python3 tests/clients/<script> args...` (at most 90 s) and returns its JSON; panics with
/// the script's failures unless it exited 0.
fn client(script: &str, args: &[&str]) -> Value {
    python_clients_installed();
    let mut child = Command::new(python())
        .arg(root().join("tests/clients").join(script))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let until = Instant::now() + Duration::from_secs(90);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > until {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let v: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|_| {
        panic!(
            "{script} {args:?}: no JSON (status {:?})\nstdout:\n{stdout}\nstderr:\n{stderr}",
            out.status
        )
    });
    assert!(
        out.status.success() && v["ok"] == true,
        "{script} {args:?} failed: {:#}\nstderr:\n{stderr}",
        v["failures"]
    );
    v
}

/// A client script running in the background, its output in a file; killed and reaped when
/// dropped.
struct Background(Option<Child>, PathBuf);

impl Background {
    fn start(rig: &Rig, script: &str, args: &[&str]) -> Background {
        python_clients_installed();
        let log = rig.path(&format!("{script}-{}.log", free_port()));
        let out = std::fs::File::create(&log).unwrap();
        let child = Command::new(python())
            .arg(root().join("tests/clients").join(script))
            .args(args)
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap();
        Background(Some(child), log)
    }

    /// What the script printed so far.
    fn output(&self) -> String {
        std::fs::read_to_string(&self.1).unwrap_or_default()
    }
}

impl Background {
    /// Waits (at most 60 s) for the script to end; true if it succeeded.
    fn wait(&mut self) -> bool {
        let mut c = self.0.take().expect("running");
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(st) = c.try_wait().unwrap() {
                return st.success();
            }
            if Instant::now() > until {
                let _ = c.kill();
                let _ = c.wait();
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A gateway configuration in the rig's namespace and prefix, on free loopback ports.
struct GwConfig {
    path: PathBuf,
    modbus: u16,
    opcua: u16,
}

fn gateway_config(rig: &Rig, name: &str, sections: &str, loops: &str) -> GwConfig {
    let (modbus, opcua) = (free_port(), free_port());
    let text = format!(
        "[ipc]\nnamespace = \"{}\"\nprefix = \"{}\"\n\n[log]\nlevel = \"info\"\n\n{}\n\n{loops}",
        rig.namespace,
        rig.prefix,
        sections
            .replace("@MODBUS@", &format!("127.0.0.1:{modbus}"))
            .replace("@OPCUA@", &format!("127.0.0.1:{opcua}"))
            .replace("@PKI@", rig.path("pki").to_str().unwrap()),
    );
    let path = rig.path(name);
    std::fs::write(&path, text).unwrap();
    GwConfig {
        path,
        modbus,
        opcua,
    }
}

const MODBUS_ONLY: &str = "[modbus]\nlisten = \"@MODBUS@\"\n";

/// Starts `stictiond-gateway run` and waits for its "gateway ready" line.
fn start_gateway(rig: &Rig, cfg: &GwConfig) -> Proc {
    let mut p = rig.spawn(
        "stictiond-gateway",
        &["run", "--config", cfg.path.to_str().unwrap()],
    );
    let until = Instant::now() + Duration::from_secs(20);
    while !p.stderr().contains("gateway ready") {
        assert!(
            p.is_running(),
            "gateway exited during start-up:\n{}",
            p.stderr()
        );
        assert!(Instant::now() < until, "gateway not ready:\n{}", p.stderr());
        std::thread::sleep(Duration::from_millis(20));
    }
    p
}

fn port(p: u16) -> String {
    p.to_string()
}

#[test]
fn pymodbus_round_trips_the_documented_map_in_both_word_orders() {
    let rig = Rig::new("gwrt");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    for order in ["big", "little"] {
        // A fresh daemon each time: a restarted gateway's seqs start again at 1, which the daemon
        // rightly counts as one bad sample (seq going backwards).
        let _daemon = rig.start_daemon(&dcfg);
        let gcfg = gateway_config(
            &rig,
            &format!("g-{order}.toml"),
            &format!("[modbus]\nlisten = \"@MODBUS@\"\nword_order = \"{order}\"\n"),
            "[[loop]]\nid = 9\n\n[[loop]]\nid = 1\nmodbus_base = 1000\n",
        );
        let mut gw = start_gateway(&rig, &gcfg);
        let v = client(
            "modbus_client.py",
            &[
                "roundtrip",
                "--port",
                &port(gcfg.modbus),
                "--base",
                "1000",
                "--word-order",
                order,
                "--count",
                "20",
                "--method",
                "2",
            ],
        );
        assert_eq!(v["samples"].as_array().unwrap().len(), 20, "{order}");
        // The other loop (id 9, not served by the daemon) was never written: no sample, no command.
        let other = client(
            "modbus_client.py",
            &[
                "read",
                "--port",
                &port(gcfg.modbus),
                "--base",
                "0",
                "--word-order",
                order,
            ],
        );
        assert_eq!(
            (other["op_seq"].as_u64(), other["quality"].as_str()),
            (Some(0), Some("no_command"))
        );
        let s = rig.wait_status(&dcfg, Duration::from_secs(5), "21 samples", |s| {
            loop0(s)["counters"]["samples"] == 21
        });
        assert_eq!(
            loop0(&s)["counters"]["non_finite"],
            0,
            "{order}: 20 writes + one FC23, all good"
        );
        assert_eq!(
            s["engine"]["unknown_loop"], 0,
            "unwritten loops are not published"
        );
        gw.signal(libc::SIGTERM);
        assert_eq!(
            gw.wait_exit(Duration::from_secs(10)),
            Some(0),
            "clean stop on SIGTERM"
        );
    }
}

#[test]
fn asyncua_round_trips_the_loop_object_anonymously_over_none_when_asked_for() {
    let rig = Rig::new("gwua");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);

    let gcfg = gateway_config(
        &rig,
        "anon.toml",
        "[modbus]\nlisten = \"@MODBUS@\"\n[opcua]\nenabled = true\nlisten = \"@OPCUA@\"\nanonymous = true\npki_dir = \"@PKI@\"\nsecurity_policies = [\"None\"]\n",
        "[[loop]]\nid = 1\nname = \"FIC101\"\n",
    );
    let _gw = start_gateway(&rig, &gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);
    let v = client(
        "opcua_client.py",
        &[
            "roundtrip",
            "--url",
            &url,
            "--tag",
            "FIC101",
            "--method",
            "sinusoid",
        ],
    );
    assert_eq!(v["answers"].as_array().unwrap().len(), 10);
    rig.wait_status(
        &dcfg,
        Duration::from_secs(5),
        "the NaN write counted",
        |s| loop0(s)["counters"]["non_finite"] == 1,
    );
}

/// The argon2 hash of `password`, from `stictiond-gateway hash-password` reading stdin.
fn hash_of(password: &str) -> String {
    use std::io::Write;
    let mut child = Command::new(bin("stictiond-gateway"))
        .arg("hash-password")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(format!("{password}\n").as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let h = String::from_utf8(out.stdout).unwrap().trim().to_string();
    assert!(h.starts_with("$argon2id$") && !h.contains(password), "{h}");
    h
}

/// A client application certificate made by asyncua: (cert.der, key.pem).
fn client_cert(rig: &Rig, name: &str) -> (String, String) {
    let cert = rig
        .path(&format!("{name}.der"))
        .to_str()
        .unwrap()
        .to_string();
    let key = rig
        .path(&format!("{name}.pem"))
        .to_str()
        .unwrap()
        .to_string();
    client(
        "opcua_client.py",
        &["gencert", "--cert", &cert, "--key", &key, "--name", name],
    );
    (cert, key)
}

/// `stictiond-gateway pki ARGS --config CFG`; its stdout.
fn pki(cfg: &GwConfig, args: &[&str]) -> String {
    let mut a = vec!["pki"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--config", cfg.path.to_str().unwrap()]);
    let out = run(bin("stictiond-gateway"), &a);
    assert!(
        out.status.success(),
        "pki {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn der_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".der"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// OPC UA with the shipped security settings: two users (hashes), the three policies.
fn secure_opcua(rig: &Rig, name: &str, extra: &str, loops: &str) -> GwConfig {
    gateway_config(
        rig,
        name,
        &format!(
            "[modbus]\nenabled = false\n[opcua]\nenabled = true\nlisten = \"@OPCUA@\"\npki_dir = \"@PKI@\"\n{extra}\n\
             [[opcua.user]]\nuser = \"operator\"\npassword_hash = \"{}\"\n\
             [[opcua.user]]\nuser = \"dcs\"\npassword_hash = \"{}\"\n",
            hash_of("s3cret-pw"),
            hash_of("dcs-pw-123")
        ),
        loops,
    )
}

/// The security arguments of opcua_client.py.
fn sec<'a>(policy: &'a str, mode: &'a str, cert: &'a (String, String)) -> Vec<&'a str> {
    vec![
        "--policy", policy, "--mode", mode, "--cert", &cert.0, "--key", &cert.1,
    ]
}

#[test]
fn opcua_offers_sign_and_encrypt_and_trusts_only_certificates_an_operator_trusted() {
    let rig = Rig::new("gwsec");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = secure_opcua(&rig, "g.toml", "", "[[loop]]\nid = 1\nname = \"FIC101\"\n");
    let gw = start_gateway(&rig, &gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);

    // Endpoints: Sign and SignAndEncrypt for the three policies, no None; user names on each.
    let eps = client("opcua_client.py", &["endpoints", "--url", &url]);
    let mut got: Vec<(String, String)> = eps["endpoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            assert_eq!(e["tokens"], serde_json::json!(["UserName"]), "{e}");
            (
                e["policy"].as_str().unwrap().to_string(),
                e["mode"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    got.sort();
    let mut want: Vec<(String, String)> = Vec::new();
    for p in [
        "Aes128_Sha256_RsaOaep",
        "Aes256_Sha256_RsaPss",
        "Basic256Sha256",
    ] {
        for m in ["Sign", "SignAndEncrypt"] {
            want.push((p.into(), m.into()));
        }
    }
    assert_eq!(got, want, "{eps}");
    // The server certificate was created at first start, with the application URI and host names.
    assert!(rig.path("pki/own/cert.der").is_file());
    assert_eq!(
        eps["san_uris"],
        serde_json::json!(["urn:stictiond:gateway:server"])
    );
    assert!(
        eps["san_dns"]
            .as_array()
            .unwrap()
            .contains(&"localhost".into()),
        "{eps}"
    );
    assert!(
        eps["san_ips"]
            .as_array()
            .unwrap()
            .contains(&"127.0.0.1".into()),
        "{eps}"
    );

    // An unknown client certificate is refused and kept in rejected/.
    let dcs = client_cert(&rig, "dcs-client");
    let b256 = sec("Basic256Sha256", "SignAndEncrypt", &dcs);
    let mut a = vec![
        "refused",
        "--url",
        &url,
        "--user",
        "operator",
        "--password",
        "s3cret-pw",
    ];
    a.extend(&b256);
    let r = client("opcua_client.py", &a);
    assert_ne!(r["errors"][0], "accepted");
    let rejected = der_files(&rig.path("pki/rejected"));
    assert_eq!(rejected.len(), 1, "{rejected:?}");
    assert!(der_files(&rig.path("pki/trusted")).is_empty());
    let list = pki(&gcfg, &["list"]);
    assert!(
        list.starts_with("rejected") && list.contains("dcs-client"),
        "{list}"
    );

    // The operator trusts it (by the name in its subject): the same client opens a session and
    // writes OP, over each policy.
    let shown = pki(&gcfg, &["trust", "dcs-client"]);
    assert!(shown.starts_with("trusted"), "{shown}");
    assert_eq!(der_files(&rig.path("pki/trusted")).len(), 1);
    let mut a = vec![
        "roundtrip",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "operator",
        "--password",
        "s3cret-pw",
        "--count",
        "3",
    ];
    a.extend(&b256);
    let v = client("opcua_client.py", &a);
    assert_eq!(v["answers"].as_array().unwrap().len(), 3);
    for (policy, mode) in [
        ("Aes128Sha256RsaOaep", "SignAndEncrypt"),
        ("Aes256Sha256RsaPss", "Sign"),
    ] {
        let mut a = vec![
            "auth",
            "--url",
            &url,
            "--tag",
            "FIC101",
            "--user",
            "dcs",
            "--password",
            "dcs-pw-123",
        ];
        let s = sec(policy, mode, &dcs);
        a.extend(&s);
        let v = client("opcua_client.py", &a);
        assert_eq!(v["right_password"], "accepted", "{policy} {mode}: {v}");
    }
    // Rejected again: refused again.
    pki(&gcfg, &["reject", &rejected[0][..12]]);
    let mut a = vec![
        "refused",
        "--url",
        &url,
        "--user",
        "operator",
        "--password",
        "s3cret-pw",
    ];
    a.extend(&b256);
    client("opcua_client.py", &a);

    // Every write and every refusal is one audit line; no password anywhere.
    let log = gw.stderr();
    assert!(
        !log.contains("s3cret-pw") && !log.contains("dcs-pw-123"),
        "{log}"
    );
    let writes: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("OPC UA write accepted"))
        .collect();
    assert!(writes.len() >= 3, "{log}");
    for w in &writes {
        assert!(
            w.contains("protocol=\"opcua\"") || w.contains("protocol=opcua"),
            "{w}"
        );
        assert!(
            w.contains("user=operator") && w.contains("loop=FIC101"),
            "{w}"
        );
        assert!(w.contains("old=") && w.contains("new="), "{w}");
    }
    assert!(
        log.lines()
            .any(|l| l.contains("login_refused") && l.contains("wrong user name or password")),
        "{log}"
    );
    assert!(log.contains("OPC UA session activated"), "{log}");
}

#[test]
fn a_password_over_none_is_refused_even_with_none_switched_on() {
    let rig = Rig::new("gwnone");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = secure_opcua(
        &rig,
        "g.toml",
        "security_policies = [\"None\", \"Basic256Sha256\"]\n",
        "[[loop]]\nid = 1\nname = \"FIC101\"\n",
    );
    let gw = start_gateway(&rig, &gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);
    let eps = client("opcua_client.py", &["endpoints", "--url", &url]);
    let none: Vec<&Value> = eps["endpoints"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["policy"] == "None")
        .collect();
    assert_eq!(none.len(), 1, "one None endpoint: {eps}");
    assert_eq!(
        none[0]["tokens"],
        serde_json::json!([]),
        "no user names over None: {eps}"
    );
    // asyncua sends the password anyway (in clear, with no policy id) ...
    client(
        "opcua_client.py",
        &[
            "refused",
            "--url",
            &url,
            "--user",
            "operator",
            "--password",
            "s3cret-pw",
        ],
    );
    // ... and a hand-made client with the policy id the server would expect for None.
    client(
        "opcua_client.py",
        &[
            "refused",
            "--url",
            &url,
            "--user",
            "operator",
            "--password",
            "s3cret-pw",
            "--craft",
        ],
    );
    let log = gw.stderr();
    assert!(
        log.lines().any(|l| l.contains("login_refused")
            && l.contains("user name over a None endpoint")
            && l.contains("user=operator")),
        "{log}"
    );
    assert!(!log.contains("s3cret-pw"), "{log}");
    assert!(!log.contains("OPC UA session activated"), "{log}");
}

#[test]
fn fifty_wrong_passwords_lock_that_address_out_while_the_dcs_keeps_working() {
    let rig = Rig::new("gwlock");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = secure_opcua(
        &rig,
        "g.toml",
        "login_max_failures = 5\nlogin_lockout_s = 600\n",
        "[[loop]]\nid = 1\nname = \"FIC101\"\n",
    );
    let gw = start_gateway(&rig, &gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);
    let dcs = client_cert(&rig, "dcs");
    let intruder = client_cert(&rig, "intruder");
    for c in [&dcs, &intruder] {
        pki(&gcfg, &["add", &c.0]);
    }
    let dcs_sec = sec("Basic256Sha256", "SignAndEncrypt", &dcs);
    let mut a = vec![
        "hold",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "dcs",
        "--password",
        "dcs-pw-123",
        "--seconds",
        "15",
    ];
    a.extend(&dcs_sec);
    let mut dcs_client = Background::start(&rig, "opcua_client.py", &a);
    // From 127.0.0.2 (a trusted application, e.g. a compromised HMI): a log-injection attempt
    // first, a user name with a newline and ESC ...
    let forged = "x\n2026-12-17T00:00:00Z ERROR FORGED-LINE \u{1b}[31m";
    let in_sec = sec("Basic256Sha256", "SignAndEncrypt", &intruder);
    let mut a = vec![
        "refused",
        "--url",
        &url,
        "--source",
        "127.0.0.2",
        "--user",
        forged,
        "--password",
        "nope",
    ];
    a.extend(&in_sec);
    client("opcua_client.py", &a);
    // ... then 50 wrong passwords for the DCS's own user name, then the right one: refused, that
    // address is locked out.
    let mut a = vec![
        "bruteforce",
        "--url",
        &url,
        "--source",
        "127.0.0.2",
        "--tag",
        "FIC101",
        "--user",
        "dcs",
        "--password",
        "dcs-pw-123",
        "--count",
        "50",
    ];
    a.extend(&in_sec);
    let v = client("opcua_client.py", &a);
    assert_eq!(v["right_after"], "BadUserAccessDenied", "{v}");
    // The DCS, same user name, other address: its session went on, and a new one opens.
    let mut a = vec![
        "auth",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "dcs",
        "--password",
        "dcs-pw-123",
    ];
    a.extend(&dcs_sec);
    let v = client("opcua_client.py", &a);
    assert_eq!(v["right_password"], "accepted", "{v}");
    assert!(
        dcs_client.wait(),
        "the DCS was disturbed: {}",
        dcs_client.output()
    );
    let out = dcs_client.output();
    assert!(out.contains("\"ok\": true"), "{out}");
    let log = gw.stderr();
    assert!(
        !log.lines().any(|l| l.starts_with("2026-12-17T00:00:00Z")
            || l.contains("ERROR FORGED-LINE") && !l.contains("\\n")),
        "a forged line: {log}"
    );
    assert!(!log.contains('\u{1b}'), "ESC in the log");
    // Each failure one line with the peer address, the user and the certificate subject.
    let refused: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("login_refused") && l.contains("peer=127.0.0.2:"))
        .collect();
    assert_eq!(refused.len(), 52, "{log}");
    let dcs_user = refused.iter().filter(|l| l.contains("user=dcs")).count();
    assert_eq!(dcs_user, 51, "{log}");
    assert!(
        refused.iter().all(|l| l.contains("CN=intruder")),
        "{refused:?}"
    );
    let locked = refused
        .iter()
        .filter(|l| l.contains("address locked out"))
        .count();
    assert_eq!(locked, 52 - 5, "5 failures, then locked: {log}");
    assert!(
        log.lines().any(|l| l.contains("OPC UA session activated")
            && l.contains("peer=127.0.0.1:")
            && l.contains("user=dcs")
            && l.contains("CN=dcs")),
        "{log}"
    );
    assert!(
        log.lines().any(|l| l.contains("OPC UA write accepted")
            && l.contains("peer=127.0.0.1:")
            && l.contains("user=dcs")),
        "{log}"
    );
    assert!(
        !log.contains("dcs-pw-123") && !log.contains("nope"),
        "{log}"
    );
}

#[test]
fn a_dcs_that_stops_writing_makes_the_loop_stale_like_a_dead_plant() {
    let rig = Rig::new("gwst");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(KNOCKER));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(&rig, "g.toml", MODBUS_ONLY, "[[loop]]\nid = 1\n");
    let _gw = start_gateway(&rig, &gcfg);
    let p = port(gcfg.modbus);
    let mut dcs = Background::start(
        &rig,
        "modbus_client.py",
        &[
            "write",
            "--port",
            &p,
            "--count",
            "150",
            "--interval",
            "0.01",
        ],
    );
    let s = rig.wait_status(&dcfg, Duration::from_secs(10), "compensating", |s| {
        loop0(s)["quality"] == "good" && loop0(s)["counters"]["samples"].as_u64().unwrap_or(0) > 20
    });
    let stale_before = loop0(&s)["stale_events"].as_u64().unwrap();
    assert!(dcs.wait(), "the DCS script failed:\n{}", dcs.output());
    let s = rig.expect_stale(
        &dcfg,
        "stale after the DCS stopped",
        Instant::now(),
        stale_before,
    );
    assert_eq!(
        loop0(&s)["last_seq"],
        150,
        "no seq was made up after the last write"
    );
    // The DCS sees the same: stale, u = its own OP, and a daemon that is alive.
    let a = client("modbus_client.py", &["read", "--port", &p]);
    std::thread::sleep(Duration::from_millis(200));
    let b = client("modbus_client.py", &["read", "--port", &p]);
    assert_eq!(b["quality"], "stale_input");
    assert_eq!(
        (b["fk"].as_f64(), b["u"].as_f64()),
        (Some(0.0), b["op"].as_f64())
    );
    assert!(
        b["heartbeat"].as_u64() != a["heartbeat"].as_u64(),
        "the daemon still ticks"
    );
    assert_eq!(b["op_seq"], 150);
}

#[test]
fn gateway_kill9_makes_the_loop_stale_never_wrong_and_a_restart_resumes() {
    let rig = Rig::new("gwk");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(KNOCKER));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(&rig, "g.toml", MODBUS_ONLY, "[[loop]]\nid = 1\n");
    let mut gw = start_gateway(&rig, &gcfg);
    let dcs = Background::start(
        &rig,
        "modbus_client.py",
        &[
            "write",
            "--port",
            &port(gcfg.modbus),
            "--count",
            "4000",
            "--interval",
            "0.005",
            "--tolerate-errors",
        ],
    );
    let s = rig.wait_status(&dcfg, Duration::from_secs(10), "compensating", |s| {
        loop0(s)["quality"] == "good" && loop0(s)["counters"]["samples"].as_u64().unwrap_or(0) > 30
    });
    let stale_before = loop0(&s)["stale_events"].as_u64().unwrap();
    gw.kill9();
    let s = rig.expect_stale(
        &dcfg,
        "stale after gateway kill",
        Instant::now(),
        stale_before,
    );
    let samples = loop0(&s)["counters"]["samples"].as_u64().unwrap();

    // A new gateway on the same port, no cleanup: the DCS reconnects, seqs restart at 1.
    let _gw2 = start_gateway(&rig, &gcfg);
    let until = Instant::now() + Duration::from_secs(10);
    let s = loop {
        let s = rig.status(&dcfg).unwrap();
        if loop0(&s)["quality"] == "good"
            && loop0(&s)["counters"]["samples"].as_u64().unwrap_or(0) > samples + 30
        {
            break s;
        }
        assert!(
            Instant::now() < until,
            "not compensating again: {:#}\nDCS:\n{}",
            loop0(&s),
            dcs.output()
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(
        loop0(&s)["counters"]["seq_backwards"],
        1,
        "the restart is one seq going backwards"
    );
    assert_eq!(
        loop0(&s)["stale_events"].as_u64().unwrap(),
        stale_before + 1
    );
}

#[test]
fn a_dead_daemon_shows_no_command_with_a_frozen_heartbeat() {
    let rig = Rig::new("gwdd");
    let dcfg = rig.daemon_config("d.toml", TICK_10MS, &one_loop(SINUS));
    let mut daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(
        &rig,
        "g.toml",
        "[gateway]\ncommand_timeout_ms = 300\n[modbus]\nlisten = \"@MODBUS@\"\n",
        "[[loop]]\nid = 1\n",
    );
    let _gw = start_gateway(&rig, &gcfg);
    let p = port(gcfg.modbus);
    let v = client(
        "modbus_client.py",
        &["write", "--port", &p, "--count", "30"],
    );
    assert_eq!(v["last"]["quality"], "good");
    daemon.kill9();
    client(
        "modbus_client.py",
        &["write", "--port", &p, "--count", "5", "--op", "61"],
    );
    std::thread::sleep(Duration::from_millis(400));
    let a = client("modbus_client.py", &["read", "--port", &p]);
    std::thread::sleep(Duration::from_millis(300));
    let b = client("modbus_client.py", &["read", "--port", &p]);
    for r in [&a, &b] {
        assert_eq!(r["quality"], "no_command", "{r}");
        assert_eq!(r["fk"], 0.0);
        assert_eq!(
            r["u"], r["op"],
            "without a daemon the valve gets the DCS's own OP"
        );
    }
    assert_eq!(a["heartbeat"], b["heartbeat"], "the heartbeat is frozen");
    assert!(b["cmd_age_ms"].as_u64().unwrap() >= 700, "{b}");
}

#[test]
fn hostile_modbus_requests_get_exceptions_and_the_daemon_stays_safe() {
    let rig = Rig::new("gwh");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let mut daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(&rig, "g.toml", MODBUS_ONLY, "[[loop]]\nid = 1\n");
    let mut gw = start_gateway(&rig, &gcfg);
    let v = client(
        "modbus_client.py",
        &["hostile", "--port", &port(gcfg.modbus)],
    );
    let ex = &v["exceptions"];
    assert_eq!(ex["read_coils"], 1);
    assert_eq!(ex["read_outside_every_block"], 2);
    assert_eq!(ex["read_quantity_126"], 3);
    assert_eq!(ex["function_0x85"], "closed");
    assert!(gw.is_running() && daemon.is_running());
    // The status snapshot is refreshed every 100 ms: wait for it to show the last sample.
    let s = rig.wait_status(
        &dcfg,
        Duration::from_secs(5),
        "the bad samples counted",
        // The good OP before the bad ones and the one after them.
        |s| loop0(s)["counters"]["samples"].as_u64() >= Some(2),
    );
    let c = &loop0(&s)["counters"];
    assert_eq!(c["non_finite"], 3, "NaN, +Inf, -Inf counted as bad input");
    assert_eq!(c["out_of_range"], 1, "1e30 counted as out of range");
    assert_eq!(loop0(&s)["quality"], "good", "and the loop is back to good");
    assert!(!gw.stderr().contains("panicked"), "{}", gw.stderr());
}

#[test]
fn a_flood_of_requests_leaves_other_clients_served() {
    let rig = Rig::new("gwf");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let mut daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(
        &rig,
        "g.toml",
        "[modbus]\nlisten = \"@MODBUS@\"\nmax_connections = 4\n",
        "[[loop]]\nid = 1\n",
    );
    let mut gw = start_gateway(&rig, &gcfg);
    let v = client(
        "modbus_client.py",
        &[
            "flood",
            "--port",
            &port(gcfg.modbus),
            "--connections",
            "6",
            "--extra-connections",
            "4",
            "--requests",
            "200000",
            "--seconds",
            "4",
        ],
    );
    assert!(v["good_requests"].as_u64().unwrap() >= 10);
    assert_eq!(v["good_errors"], 0);
    assert!(gw.is_running() && daemon.is_running());
    // Still serving after the flood.
    let r = client("modbus_client.py", &["read", "--port", &port(gcfg.modbus)]);
    assert_eq!(r["quality"], "good");
    rig.wait_status(&dcfg, Duration::from_secs(5), "good after the flood", |s| {
        loop0(s)["quality"] == "good"
    });
    assert!(
        gw.stderr().contains("too many connections"),
        "{}",
        gw.stderr()
    );
}

#[test]
fn modbus_serves_only_the_allowlist_refuses_writes_to_read_only_loops_and_closes_trickled_frames() {
    let rig = Rig::new("gwacl");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(
        &rig,
        "g.toml",
        "[modbus]\nlisten = \"@MODBUS@\"\nallow = [\"127.0.0.1/32\"]\nframe_timeout_s = 1\nidle_timeout_s = 60\n",
        "[[loop]]\nid = 1\n\n[[loop]]\nid = 7\nread_only = true\n",
    );
    let gw = start_gateway(&rig, &gcfg);
    let p = port(gcfg.modbus);
    // 127.0.0.2 (loopback, not on the allowlist): closed, never answered.
    let r = client(
        "modbus_client.py",
        &[
            "refused",
            "--port",
            &p,
            "--source",
            "127.0.0.2",
            "--count",
            "3",
        ],
    );
    assert_eq!(r["answers"], 0);
    // A read-only loop: exception 02 on write, no sample.
    client(
        "modbus_client.py",
        &["readonly", "--port", &p, "--base", "32"],
    );
    // While 3 sockets trickle a frame of length 0xFFFF, the DCS keeps reading and writing.
    let mut dcs = Background::start(
        &rig,
        "modbus_client.py",
        &["dcs", "--port", &p, "--seconds", "6"],
    );
    let t = client(
        "modbus_client.py",
        &[
            "trickle",
            "--port",
            &p,
            "--connections",
            "3",
            "--seconds",
            "8",
        ],
    );
    for c in t["closed_after_s"].as_array().unwrap() {
        let s = c.as_f64().unwrap();
        assert!(s < 8.0, "closed after {s} s: {t}");
    }
    assert!(dcs.wait(), "the DCS was disturbed: {}", dcs.output());
    let log = gw.stderr();
    let refusals = log
        .lines()
        .filter(|l| l.contains("connection_refused") && l.contains("peer=127.0.0.2"))
        .count();
    assert_eq!(refusals, 3, "one audit line per refused connection:\n{log}");
    assert!(
        log.lines().any(|l| l.contains("Modbus write accepted")
            && l.contains("peer=127.0.0.1:")
            && l.contains("loop=LOOP1")
            && l.contains("var=\"OP\"")
            && l.contains("old=")
            && l.contains("new=")),
        "{log}"
    );
    assert!(
        !log.lines()
            .any(|l| l.contains("Modbus write accepted") && l.contains("loop=LOOP7")),
        "{log}"
    );
    assert_eq!(
        log.lines()
            .filter(|l| l.contains("frame not complete within"))
            .count(),
        3,
        "{log}"
    );
}

/// `plantsim run` of config/paper.toml with `hil` and extra keys replaced, as a file in the rig.
fn plant_over_gateway(rig: &Rig, name: &str, hil: &str) -> PathBuf {
    let text = std::fs::read_to_string(root().join("config/paper.toml")).unwrap();
    let mut doc: toml::Table = toml::from_str(&text).unwrap();
    doc.insert(
        "hil".into(),
        toml::Value::Table(toml::from_str(hil).unwrap()),
    );
    let p = rig.path(name);
    std::fs::write(&p, toml::to_string(&doc).unwrap()).unwrap();
    p
}

fn run_plant(cfg: &Path, csv: &Path, samples: &str) -> Value {
    let out = run(
        bin("plantsim"),
        &[
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
            "--samples",
            samples,
            "--format",
            "json",
        ],
    );
    assert!(
        out.status.success(),
        "plantsim run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_whole_chain_over_modbus_compensates_like_shared_memory() {
    let rig = Rig::new("gwpm");
    // The daemon ticks four times per plant sample, so (even on a loaded machine) the command read
    // at a plant tick answers the sample written at the tick before.
    let dcfg = rig.daemon_config(
        "d.toml",
        "tick_period_ms = 5\nstale_ticks = 20\nsummary_interval_s = 0",
        &paper_loops(186),
    );
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(
        &rig,
        "g.toml",
        "[modbus]\nlisten = \"@MODBUS@\"\nword_order = \"little\"\n",
        "[[loop]]\nid = 1\n[[loop]]\nid = 2\n[[loop]]\nid = 3\n[[loop]]\nid = 4\n",
    );
    let _gw = start_gateway(&rig, &gcfg);
    let pcfg = plant_over_gateway(
        &rig,
        "p.toml",
        &format!(
            "mode = \"free_running\"\ntick_ms = 20\nloops = 4\ntransport = \"modbus\"\n\
             [gateway]\nmodbus_server = \"127.0.0.1:{}\"\nword_order = \"little\"\n",
            gcfg.modbus
        ),
    );
    let csv = rig.path("mb.csv");
    let summary = run_plant(&pcfg, &csv, "700");
    for l in summary["loops"].as_array().unwrap() {
        let c = &l[1];
        assert!(c["applied"].as_u64().unwrap() > 650, "loop {}: {c}", l[0]);
    }
    let rows = |id: u32| read_csv(&rig.path(&format!("mb-{id}.csv")));
    let amp = |id: u32| amplitude(&rows(id), col::PV, 400);
    let (none, knocker, sin_slow, sin_fast) = (amp(1), amp(2), amp(3), amp(4));
    assert!(
        none > 6.0,
        "the uncompensated loop keeps its limit cycle: {none}"
    );
    assert!(knocker < 0.9 * none, "knocker {knocker} vs {none}");
    assert!(
        sin_fast < 0.6 * none,
        "sinusoid at 8*2pi/T {sin_fast} vs {none}"
    );
    assert!(
        sin_slow > none,
        "sinusoid at 2pi/T amplifies: {sin_slow} vs {none}"
    );
    for r in rows(1)
        .iter()
        .chain(rows(4).iter())
        .filter(|r| r[col::FK] == 0.0)
    {
        // The command crosses Modbus as float32: u is OP to float32 precision.
        assert!(
            (r[col::U] - r[col::OP]).abs() < 1e-4,
            "k={}: u {} op {}",
            r[col::K],
            r[col::U],
            r[col::OP]
        );
    }
}

#[test]
fn the_whole_chain_over_opcua_in_lock_step() {
    let rig = Rig::new("gwpo");
    let loops = paper_loops(186);
    let dcfg = rig.daemon_config(
        "d.toml",
        // Event trigger: every OP write wakes the daemon, and the four loops are written one by
        // one, so staleness must allow more wake-ups than loops (docs/gateway.md).
        "tick_period_ms = 1000\ntrigger = \"event\"\nstale_ticks = 20\nsummary_interval_s = 0",
        &loops,
    );
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(
        &rig,
        "g.toml",
        &format!(
            "[modbus]\nenabled = false\n[opcua]\nenabled = true\nlisten = \"@OPCUA@\"\npki_dir = \"@PKI@\"\n\
             [[opcua.user]]\nuser = \"plant\"\npassword_hash = \"{}\"\n",
            hash_of("pw-plant-1")
        ),
        "[[loop]]\nid = 1\nname = \"NONE\"\n[[loop]]\nid = 2\nname = \"KNOCK\"\n\
         [[loop]]\nid = 3\nname = \"SLOW\"\n[[loop]]\nid = 4\nname = \"FAST\"\n",
    );
    let gw = start_gateway(&rig, &gcfg);
    // The plant's password in a file of its own (mode 600), named in its config.
    let pw = rig.path("plant-opcua.pw");
    std::fs::write(&pw, "pw-plant-1\n").unwrap();
    std::fs::set_permissions(&pw, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let pcfg = plant_over_gateway(
        &rig,
        "p.toml",
        &format!(
            "mode = \"lockstep\"\nloops = 4\nlockstep_timeout_ms = 5000\ntransport = \"opcua\"\n\
             [gateway]\nopcua_endpoint = \"opc.tcp://127.0.0.1:{}/\"\n\
             opcua_objects = [\"NONE\", \"KNOCK\", \"SLOW\", \"FAST\"]\n\
             opcua_user = \"plant\"\nopcua_password_file = \"{}\"\n\
             opcua_security_policy = \"Aes256_Sha256_RsaPss\"\nopcua_security_mode = \"SignAndEncrypt\"\n\
             opcua_pki_dir = \"{}\"\n",
            gcfg.opcua,
            pw.display(),
            rig.path("pki-plant").display()
        ),
    );
    // The plant's certificate is not trusted yet: refused, and it lands in rejected/ ...
    let first = run(
        bin("plantsim"),
        &["run", "--config", pcfg.to_str().unwrap(), "--samples", "1"],
    );
    assert!(!first.status.success());
    assert_eq!(der_files(&rig.path("pki/rejected")).len(), 1);
    // ... until the operator trusts it.
    pki(&gcfg, &["trust", "plantsim"]);
    let csv = rig.path("ua.csv");
    let summary = run_plant(&pcfg, &csv, "700");
    assert!(
        gw.stderr().contains("mode=SignAndEncrypt"),
        "{}",
        gw.stderr()
    );
    for l in summary["loops"].as_array().unwrap() {
        let c = &l[1];
        assert_eq!(
            c["applied"], 700,
            "lock-step: every sample answered, loop {}: {c}",
            l[0]
        );
    }
    let amp = |id: u32| amplitude(&read_csv(&rig.path(&format!("ua-{id}.csv"))), col::PV, 400);
    let (none, sin_fast) = (amp(1), amp(4));
    assert!(none > 6.0, "{none}");
    assert!(
        sin_fast < 0.6 * none,
        "sinusoid at 8*2pi/T {sin_fast} vs {none}"
    );
    // OPC UA carries doubles: with the same OP the daemon computes the same command, so the lock-step
    // run over the gateway equals the offline simulation of the uncompensated case sample by sample.
    let sim_cfg = rig.path("sim.toml");
    let mut doc: toml::Table =
        toml::from_str(&std::fs::read_to_string(root().join("config/paper.toml")).unwrap())
            .unwrap();
    doc.remove("paper");
    doc.insert(
        "compensator".into(),
        toml::from_str::<toml::Table>("method = \"none\"")
            .unwrap()
            .into(),
    );
    std::fs::write(&sim_cfg, toml::to_string(&doc).unwrap()).unwrap();
    let sim_csv = rig.path("sim.csv");
    let out = run(
        bin("plantsim"),
        &[
            "simulate",
            "--config",
            sim_cfg.to_str().unwrap(),
            "--csv",
            sim_csv.to_str().unwrap(),
        ],
    );
    assert!(out.status.success());
    let sim = read_csv(&sim_csv);
    let hil = read_csv(&rig.path("ua-1.csv"));
    for (h, s) in hil.iter().zip(sim.iter()) {
        assert_eq!(
            h,
            s,
            "k={}: OPC UA lock-step differs from plantsim simulate",
            h[col::K]
        );
    }
}

#[test]
fn no_clear_text_passwords_check_config_hides_hashes_and_warns_about_open_secret_files() {
    use std::os::unix::fs::PermissionsExt;
    let rig = Rig::new("gwsecret");
    let base = "[modbus]\nenabled = false\n[opcua]\nenabled = true\nlisten = \"@OPCUA@\"\npki_dir = \"@PKI@\"\n";
    // A clear-text password is refused, naming the key, without echoing it.
    let clear = gateway_config(
        &rig,
        "clear.toml",
        &format!("{base}[[opcua.user]]\nuser = \"dcs\"\npassword = \"Sup3r-Secret\"\n"),
        "[[loop]]\nid = 1\n",
    );
    for cmd in [
        vec!["check-config", clear.path.to_str().unwrap()],
        vec!["run", "--config", clear.path.to_str().unwrap()],
    ] {
        let out = run(bin("stictiond-gateway"), &cmd);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(78), "{cmd:?}: {err}");
        assert!(
            err.contains("opcua.user[0].password") && err.contains("password_hash"),
            "{err}"
        );
        assert!(
            !err.contains("Sup3r-Secret")
                && !String::from_utf8_lossy(&out.stdout).contains("Sup3r-Secret")
        );
    }
    // A hash file readable by others: valid, with a warning naming the key; the hash never printed.
    let hash = hash_of("dcs-pw-123");
    let file = rig.path("opcua-dcs.hash");
    std::fs::write(&file, format!("{hash}\n")).unwrap();
    std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o644)).unwrap();
    let cfg = gateway_config(
        &rig,
        "file.toml",
        &format!(
            "{base}[[opcua.user]]\nuser = \"dcs\"\npassword_hash_file = \"{}\"\n\
             [[opcua.user]]\nuser = \"op\"\npassword_hash = \"{hash}\"\n",
            file.display()
        ),
        "[[loop]]\nid = 1\n",
    );
    std::fs::set_permissions(&cfg.path, std::fs::Permissions::from_mode(0o600)).unwrap();
    let out = run(
        bin("stictiond-gateway"),
        &["check-config", cfg.path.to_str().unwrap()],
    );
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("warning: opcua.user[0].password_hash_file") && stderr.contains("644"),
        "{stderr}"
    );
    assert!(
        !stdout.contains(&hash) && !stderr.contains(&hash),
        "{stdout}"
    );
    assert!(stdout.contains("not shown"), "{stdout}");
    std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let out = run(
        bin("stictiond-gateway"),
        &["check-config", cfg.path.to_str().unwrap()],
    );
    assert!(out.status.success());
    assert!(
        !String::from_utf8_lossy(&out.stderr).contains("warning"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A hash file that is not a hash: exit 78 naming the key.
    std::fs::write(&file, "dcs-pw-123\n").unwrap();
    let out = run(
        bin("stictiond-gateway"),
        &["check-config", cfg.path.to_str().unwrap()],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(
        err.contains("opcua.user[0].password_hash_file") && !err.contains("dcs-pw-123"),
        "{err}"
    );
}

#[test]
fn gateway_config_errors_exit_78_naming_the_key_and_a_busy_port_says_which() {
    let rig = Rig::new("gwc");
    for (sections, loops, key) in [
        (
            "[modbus]\nword_order = \"middle\"\n",
            "[[loop]]\nid = 1\n",
            "modbus.word_order",
        ),
        (
            "[modbus]\nlisten = \"localhost\"\n",
            "[[loop]]\nid = 1\n",
            "modbus.listen",
        ),
        (
            "",
            "[[loop]]\nid = 1\n[[loop]]\nid = 2\nmodbus_base = 16\n",
            "loop[1].modbus_base",
        ),
        (
            "[opcua]\nenabled = true\n",
            "[[loop]]\nid = 1\n",
            "opcua.user",
        ),
        (
            "[modbus]\nlisen = \"x\"\n",
            "[[loop]]\nid = 1\n",
            "modbus.lisen",
        ),
        ("", "", "loop"),
    ] {
        let g = gateway_config(&rig, "bad.toml", sections, loops);
        let out = run(
            bin("stictiond-gateway"),
            &["run", "--config", g.path.to_str().unwrap()],
        );
        assert_eq!(out.status.code(), Some(78), "{sections} {loops}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
        assert!(err.contains(key), "{err} must name {key}");
    }
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap();
    let g = gateway_config(
        &rig,
        "busy.toml",
        &format!("[modbus]\nlisten = \"{addr}\"\n"),
        "[[loop]]\nid = 1\n",
    );
    let out = run(
        bin("stictiond-gateway"),
        &["run", "--config", g.path.to_str().unwrap()],
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("modbus.listen") && err.contains(&addr.to_string()),
        "{err}"
    );
}

/// Starts `stictiond-gateway run` with its stderr a pipe, reads it until "gateway ready" (at most
/// 20 s), then closes the read end: from then on every log write fails (EPIPE).
fn start_gateway_then_close_stderr(cfg: &GwConfig) -> Proc {
    use std::io::Read;
    let (mut reader, writer) = std::io::pipe().unwrap();
    let child = Command::new(bin("stictiond-gateway"))
        .args(["run", "--config", cfg.path.to_str().unwrap()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(writer)
        .env_remove("NOTIFY_SOCKET")
        .env_remove("RUST_LOG")
        .spawn()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut text = Vec::new();
        let mut buf = [0u8; 4096];
        while !String::from_utf8_lossy(&text).contains("gateway ready") {
            match reader.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(k) => text.extend_from_slice(&buf[..k]),
            }
        }
        // `reader` is dropped here: nobody reads the gateway's stderr any more.
        let _ = tx.send(String::from_utf8_lossy(&text).into_owned());
    });
    let mut p = Proc {
        child: Some(child),
        stderr_path: PathBuf::from("/nonexistent/gateway-stderr-is-a-pipe"),
    };
    let text = rx
        .recv_timeout(Duration::from_secs(20))
        .expect("gateway not ready within 20 s");
    assert!(
        text.contains("gateway ready") && p.is_running(),
        "gateway did not start:\n{text}"
    );
    p
}

#[test]
fn a_closed_log_pipe_leaves_both_servers_serving() {
    let rig = Rig::new("gwlog");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let mut daemon = rig.start_daemon(&dcfg);
    let gcfg = gateway_config(
        &rig,
        "g.toml",
        &format!(
            "[modbus]\nlisten = \"@MODBUS@\"\nmax_connections = 16\n\
             [opcua]\nenabled = true\nlisten = \"@OPCUA@\"\npki_dir = \"@PKI@\"\n\
             [[opcua.user]]\nuser = \"operator\"\npassword_hash = \"{}\"\n",
            hash_of("s3cret-pw")
        ),
        "[[loop]]\nid = 1\nname = \"FIC101\"\n",
    );
    let mut gw = start_gateway_then_close_stderr(&gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);
    let dcs = client_cert(&rig, "dcs");
    pki(&gcfg, &["add", &dcs.0]);

    // Refused OPC UA logins (each logs a warning), then the right password still works.
    let mut a = vec![
        "auth",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "operator",
        "--password",
        "s3cret-pw",
    ];
    a.extend(sec("Basic256Sha256", "SignAndEncrypt", &dcs));
    let auth = client("opcua_client.py", &a);
    assert_eq!(auth["right_password"], "accepted");
    assert!(gw.is_running(), "the gateway died after refused logins");

    // 16 Modbus connections held open, a 17th refused (a warning), the 16 closed again.
    let addr = format!("127.0.0.1:{}", gcfg.modbus);
    let held: Vec<std::net::TcpStream> = (0..16)
        .map(|_| std::net::TcpStream::connect(&addr).unwrap())
        .collect();
    let mut extra = std::net::TcpStream::connect(&addr).unwrap();
    extra
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut byte = [0u8; 1];
    assert!(
        matches!(std::io::Read::read(&mut extra, &mut byte), Ok(0)),
        "the 17th connection is closed at once"
    );
    drop(extra);
    drop(held);
    assert!(
        gw.is_running(),
        "the gateway died after a refused connection"
    );

    // Both servers still serve a well-behaved client end to end.
    let v = client(
        "modbus_client.py",
        &["roundtrip", "--port", &port(gcfg.modbus), "--count", "5"],
    );
    assert_eq!(v["samples"].as_array().unwrap().len(), 5);
    let mut a = vec![
        "roundtrip",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "operator",
        "--password",
        "s3cret-pw",
        "--count",
        "3",
    ];
    a.extend(sec("Basic256Sha256", "SignAndEncrypt", &dcs));
    let v = client("opcua_client.py", &a);
    assert_eq!(v["answers"].as_array().unwrap().len(), 3);
    assert!(daemon.is_running());
    gw.signal(libc::SIGTERM);
    assert_eq!(gw.wait_exit(Duration::from_secs(10)), Some(0));
}

/// Waits (at most 20 s) until a background client printed `marker`.
fn wait_output(b: &Background, marker: &str) {
    let until = Instant::now() + Duration::from_secs(20);
    while !b.output().contains(marker) {
        assert!(Instant::now() < until, "no {marker:?}: {}", b.output());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The JSON line a background client printed last.
fn output_json(b: &Background) -> Value {
    let out = b.output();
    let line = out.lines().rev().find(|l| l.starts_with('{')).unwrap_or("");
    serde_json::from_str(line).unwrap_or_else(|_| panic!("no JSON: {out}"))
}

#[test]
fn modbus_budgets_close_silent_and_trickling_sockets_and_keep_slots_for_the_dcs() {
    let rig = Rig::new("gwmbud");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    // 7 slots, the last 2 only for the DCS (127.0.0.1); 2 per address; no complete frame for 6 s
    // or a frame incomplete 1 s after its first byte: closed. (The idle limit must outlast the
    // start of the second silent client, a Python process: with 3 s, on a loaded machine the
    // first client's sockets were closed before it connected, and it met the per-address limit
    // instead of the DCS's reserved slots.)
    let gcfg = gateway_config(
        &rig,
        "g.toml",
        "[modbus]\nlisten = \"@MODBUS@\"\nallow = [\"127.0.0.0/8\"]\nmax_connections = 7\n\
         max_connections_per_address = 2\ndcs = [\"127.0.0.1\"]\ndcs_reserved_connections = 2\n\
         idle_timeout_s = 6\nframe_timeout_s = 1\n",
        "[[loop]]\nid = 1\n",
    );
    let gw = start_gateway(&rig, &gcfg);
    let p = port(gcfg.modbus);
    let mut dcs = Background::start(
        &rig,
        "modbus_client.py",
        &["dcs", "--port", &p, "--seconds", "20"],
    );
    std::thread::sleep(Duration::from_millis(1500));
    let trickle = |source: &str, mode: &str, n: &str| -> Vec<String> {
        let seconds = if mode == "silent" { "10" } else { "8" };
        [
            "trickle",
            "--port",
            &p,
            "--mode",
            mode,
            "--connections",
            n,
            "--source",
            source,
            "--seconds",
            seconds,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let start = |args: &[String]| {
        let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        let b = Background::start(&rig, "modbus_client.py", &a);
        wait_output(&b, "opened");
        b
    };
    // Phase 1: silent sockets. The DCS holds 1 slot; 127.0.0.2 gets 2 (its third is over the
    // per-address limit), 127.0.0.5 gets 2 and its third finds only the DCS's reserved slots.
    let mut s2 = start(&trickle("127.0.0.2", "silent", "3"));
    let mut s5 = start(&trickle("127.0.0.5", "silent", "3"));
    // Now a second DCS connection: a reserved slot.
    client("modbus_client.py", &["dcs", "--port", &p, "--seconds", "1"]);
    assert!(s2.wait() && s5.wait(), "{}{}", s2.output(), s5.output());
    // Phase 2: a byte now and then that never makes a whole MBAP header (127.0.0.3), and MBAP
    // length 0xFFFF with a trickle of bytes (127.0.0.4).
    let mut b3 = start(&trickle("127.0.0.3", "byte", "1"));
    let a = trickle("127.0.0.4", "mbap", "2");
    let mbap = client(
        "modbus_client.py",
        &a.iter().map(|s| s.as_str()).collect::<Vec<_>>(),
    );
    assert!(b3.wait(), "{}", b3.output());
    let closed = |v: &Value| -> Vec<f64> {
        v["closed_after_s"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    // Each closed within its deadline (+ the client's 0.6 s polling and slack).
    for (what, v, deadline) in [
        ("silent 127.0.0.2", output_json(&s2), 6.0),
        ("silent 127.0.0.5", output_json(&s5), 6.0),
        ("byte trickle", output_json(&b3), 1.0),
        ("0xFFFF trickle", mbap, 1.0),
    ] {
        for s in closed(&v) {
            assert!(s < deadline + 1.5, "{what}: closed after {s} s: {v}");
        }
    }
    assert!(dcs.wait(), "the DCS was disturbed: {}", dcs.output());
    let log = gw.stderr();
    let refused = |peer: &str, reason: &str| {
        log.lines()
            .filter(|l| {
                l.contains("connection_refused")
                    && l.contains(&format!("peer={peer}:"))
                    && l.contains(reason)
            })
            .count()
    };
    assert_eq!(
        refused("127.0.0.2", "max_connections_per_address"),
        1,
        "{log}"
    );
    assert_eq!(refused("127.0.0.5", "reserved for modbus.dcs"), 1, "{log}");
    assert_eq!(refused("127.0.0.3", ""), 0, "{log}");
    assert_eq!(refused("127.0.0.4", ""), 0, "{log}");
    assert_eq!(refused("127.0.0.1", ""), 0, "the DCS was refused: {log}");
    assert_eq!(
        log.lines()
            .filter(|l| l.contains("frame not complete within"))
            .count(),
        3,
        "{log}"
    );
}

#[test]
fn an_unauthenticated_opcua_flood_leaves_the_dcs_reading_and_writing() {
    let rig = Rig::new("gwuaflood");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    // 8 connections, the last 3 only for the DCS (127.0.0.1), 3 per address; HELLO and
    // OpenSecureChannel each within 10 s (long enough for a Python client to start meanwhile).
    let gcfg = secure_opcua(
        &rig,
        "g.toml",
        "max_connections = 8\nmax_connections_per_address = 3\ndcs = [\"127.0.0.1\"]\n\
         dcs_reserved_connections = 3\nhandshake_timeout_s = 10\n",
        "[[loop]]\nid = 1\nname = \"FIC101\"\n",
    );
    let gw = start_gateway(&rig, &gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);
    let dcs = client_cert(&rig, "dcs");
    pki(&gcfg, &["add", &dcs.0]);
    let stranger = client_cert(&rig, "stranger");
    let dcs_sec = sec("Basic256Sha256", "SignAndEncrypt", &dcs);
    let mut a = vec![
        "hold",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "dcs",
        "--password",
        "dcs-pw-123",
        "--seconds",
        "25",
    ];
    a.extend(&dcs_sec);
    let mut dcs_client = Background::start(&rig, "opcua_client.py", &a);
    std::thread::sleep(Duration::from_millis(2500));
    // Silent sockets from 127.0.0.2 (the 4th over the per-address limit) and sockets trickling a
    // HELLO from 127.0.0.3 (the DCS holds 1 slot, 127.0.0.2 three: one left for others).
    let mut socks = Background::start(
        &rig,
        "opcua_client.py",
        &[
            "silent",
            "--url",
            &url,
            "--source",
            "127.0.0.2",
            "--connections",
            "4",
            "--group",
            "127.0.0.3:3:trickle",
            "--seconds",
            "14",
        ],
    );
    wait_output(&socks, "opened");
    // The slots for others are full: the DCS still connects (a reserved slot).
    let eps = client("opcua_client.py", &["endpoints", "--url", &url]);
    assert_eq!(eps["endpoints"].as_array().unwrap().len(), 6, "{eps}");
    assert!(socks.wait(), "{}", socks.output());
    let v = output_json(&socks);
    for c in v["closed_after_s"].as_array().unwrap() {
        let s = c.as_f64().unwrap();
        assert!(s < 11.5, "closed after {s} s (deadline 10 s): {v}");
    }
    // CreateSession without ActivateSession, 20 times, with a certificate nobody trusted.
    let st_sec = sec("Basic256Sha256", "SignAndEncrypt", &stranger);
    let mut a = vec![
        "sessionflood",
        "--url",
        &url,
        "--source",
        "127.0.0.4",
        "--count",
        "20",
    ];
    a.extend(&st_sec);
    let flood = client("opcua_client.py", &a);
    assert_eq!(flood["created"], 0, "{flood}");
    // Meanwhile the DCS opens a new session too.
    let mut a = vec![
        "auth",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "dcs",
        "--password",
        "dcs-pw-123",
    ];
    a.extend(&dcs_sec);
    let v = client("opcua_client.py", &a);
    assert_eq!(v["right_password"], "accepted", "{v}");
    assert!(
        dcs_client.wait(),
        "the DCS was disturbed: {}",
        dcs_client.output()
    );
    let log = gw.stderr();
    let lines = |peer: &str, what: &str| {
        log.lines()
            .filter(|l| l.contains(&format!("peer={peer}:")) && l.contains(what))
            .count()
    };
    assert_eq!(
        lines("127.0.0.2", "max_connections_per_address"),
        1,
        "{log}"
    );
    assert_eq!(lines("127.0.0.3", "reserved for opcua.dcs"), 2, "{log}");
    assert_eq!(lines("127.0.0.2", "HELLO not complete"), 3, "{log}");
    assert_eq!(lines("127.0.0.3", "HELLO not complete"), 1, "{log}");
    assert_eq!(lines("127.0.0.1", "connection_refused"), 0, "{log}");
    // Our own audit line for each untrusted certificate, its subject escaped.
    assert_eq!(lines("127.0.0.4", "certificate_refused"), 20, "{log}");
    assert!(
        log.lines()
            .any(|l| l.contains("certificate_refused") && l.contains("CN=stranger")),
        "{log}"
    );
}

#[test]
fn an_expired_client_certificate_is_refused_even_when_trusted() {
    let rig = Rig::new("gwexp");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = secure_opcua(&rig, "g.toml", "", "[[loop]]\nid = 1\nname = \"FIC101\"\n");
    let gw = start_gateway(&rig, &gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);
    let (cert, key) = (rig.path("old.der"), rig.path("old.pem"));
    let (cert, key) = (cert.to_str().unwrap(), key.to_str().unwrap());
    let made = client(
        "opcua_client.py",
        &[
            "gencert",
            "--cert",
            cert,
            "--key",
            key,
            "--name",
            "old-hmi",
            "--expired",
        ],
    );
    pki(&gcfg, &["add", cert]);
    let c = (cert.to_string(), key.to_string());
    let mut a = vec![
        "refused",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "dcs",
        "--password",
        "dcs-pw-123",
    ];
    let s = sec("Basic256Sha256", "SignAndEncrypt", &c);
    a.extend(&s);
    let r = client("opcua_client.py", &a);
    assert_ne!(
        r["errors"][0], "accepted",
        "{r} (not after {})",
        made["not_after"]
    );
    let log = gw.stderr();
    assert!(
        log.lines().any(|l| l.contains("certificate_refused")
            && l.contains("CN=old-hmi")
            && l.contains("expired or not yet valid")),
        "{log}"
    );
    assert!(!log.contains("OPC UA session activated"), "{log}");
}

#[test]
fn an_opcua_write_to_a_read_only_loop_is_refused_and_makes_no_sample() {
    let rig = Rig::new("gwuaro");
    let dcfg = rig.daemon_config("d.toml", EVENT, &one_loop(SINUS));
    let _daemon = rig.start_daemon(&dcfg);
    let gcfg = secure_opcua(
        &rig,
        "g.toml",
        "",
        "[[loop]]\nid = 1\nname = \"FIC101\"\nread_only = true\n",
    );
    let gw = start_gateway(&rig, &gcfg);
    let url = format!("opc.tcp://127.0.0.1:{}/", gcfg.opcua);
    let dcs = client_cert(&rig, "hmi");
    pki(&gcfg, &["add", &dcs.0]);
    let mut a = vec![
        "readonly",
        "--url",
        &url,
        "--tag",
        "FIC101",
        "--user",
        "operator",
        "--password",
        "s3cret-pw",
    ];
    let s = sec("Basic256Sha256", "SignAndEncrypt", &dcs);
    a.extend(&s);
    let v = client("opcua_client.py", &a);
    assert!(
        v["write"] == "BadUserAccessDenied" || v["write"] == "BadNotWritable",
        "{v}"
    );
    let log = gw.stderr();
    // The session is audited (peer, certificate, user); the library refuses the write itself
    // (the node is not writable), so no write line exists.
    assert!(
        log.lines().any(|l| l.contains("OPC UA session activated")
            && l.contains("peer=127.0.0.1:")
            && l.contains("CN=hmi")
            && l.contains("user=operator")),
        "{log}"
    );
    assert!(!log.contains("OPC UA write accepted"), "{log}");
}
